"""The calibration network of the distortion study (docs/distortion.md, Network).

A self-calibration needs what the paper's roll-free pairs lack: images rolled about their
viewing direction (to separate the principal point and the decentring terms from the exterior
orientation) and depth variation (to separate the focal length from the distance).
:func:`calibration_network` is a pure function from a scene to that network's scene.
"""

from __future__ import annotations

import dataclasses

from facadebench.scenes.scene import Scene

__all__ = ["calibration_network", "NEAR_RING_FACTOR", "ROLL_DEG"]

#: the nearer ring stands at this fraction of each station's horizontal distance from O
NEAR_RING_FACTOR = 0.6
#: the roll of the rolled copy of each station (deg, about the viewing direction)
ROLL_DEG = 90.0


def calibration_network(scene: Scene) -> Scene:
    """The scene with, for every station ``S`` (its roll kept as given): ``S`` itself, ``Sr90``
    (the same station rolled by :data:`ROLL_DEG`) and ``Sn`` (same azimuth, height and aim,
    :data:`NEAR_RING_FACTOR` times the horizontal distance: the nearer ring), in that order
    per station.  Nothing else of the scene changes."""
    out = []
    for st in scene.stations:
        out.append(st)
        out.append(
            dataclasses.replace(
                st, name=f"{st.name}r90", roll_deg=(st.roll_deg + ROLL_DEG + 180.0) % 360.0 - 180.0
            )
        )
        out.append(dataclasses.replace(st, name=f"{st.name}n", distance_m=NEAR_RING_FACTOR * st.distance_m))
    return scene.replace(stations=tuple(out))
