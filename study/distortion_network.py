"""The calibration network of the distortion study (docs/distortion.md, Network).

A self-calibration needs what the paper's roll-free pairs lack: images rolled about their
viewing direction (to separate the principal point and the decentring terms from the exterior
orientation), depth variation (to separate the focal length from the distance) and targets in
every part of the sensor, corners included (where a model's misfit is largest).
:func:`calibration_network` is a pure function from a scene to that network's scene.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from facadebench.scenes.scene import Scene, Station

__all__ = ["calibration_network", "AIM_OFFSET_FRACTION", "CORNERS", "NEAR_RING_FACTOR", "ROLL_DEG"]

#: the nearer ring stands at this fraction of each station's horizontal distance from O
NEAR_RING_FACTOR = 0.6
#: the roll of the rolled copy of each station (deg, about the viewing direction)
ROLL_DEG = 90.0
#: how far each image's viewing direction is turned off its aim point, as a fraction of the
#: half width and half height of the sensor at the nominal focal length (0: aimed at the aim point)
AIM_OFFSET_FRACTION = 0.0
#: the signs (image x, image y) of the turn, image i of the network taking ``CORNERS[i % 4]``:
#: the target field lands in each corner of the sensor in turn
CORNERS = ((1, 1), (-1, 1), (-1, -1), (1, -1))


def _turned_aim(
    scene: Scene, st: Station, fraction: float | tuple[float, float], corner: tuple[int, int]
) -> Station:
    """``st`` with its aim point moved so that its viewing direction turns by ``fraction`` of the
    sensor's half width along its image x and of its half height along its image y (signs
    ``corner``), at the same distance from the station as its aim point."""
    fx, fy = (fraction, fraction) if isinstance(fraction, (int, float)) else fraction
    if (fx == 0.0 and fy == 0.0) or st.opk_deg is not None:
        return st
    cam = scene.camera_for(st)
    R = scene.orientation(st).R_wc  # columns: the camera's x, y, z in object space
    X0 = st.position
    aim = np.asarray(st.aim, float) if st.aim is not None else scene.slope.centre
    dist = float(np.linalg.norm(aim - X0))
    tx = fx * 0.5 * cam.width_px / cam.focal_px
    ty = fy * 0.5 * cam.height_px / cam.focal_px
    d = -R[:, 2] + corner[0] * tx * R[:, 0] + corner[1] * ty * R[:, 1]
    new = X0 + dist * d / np.linalg.norm(d)
    return dataclasses.replace(st, aim=tuple(float(v) for v in new))


def calibration_network(
    scene: Scene,
    *,
    near_ring_factor: float = NEAR_RING_FACTOR,
    aim_offset_fraction: float | tuple[float, float] = AIM_OFFSET_FRACTION,
    near_aim_offset_fraction: float | tuple[float, float] | None = None,
    near_rolled: bool = False,
) -> Scene:
    """The scene with, for every station ``S`` (its roll kept as given): ``S`` itself, ``Sr90``
    (the same station rolled by :data:`ROLL_DEG`) and ``Sn`` (same azimuth, height and aim,
    ``near_ring_factor`` times the horizontal distance: the nearer ring), in that order per
    station; image i of the result then turned off its aim point by ``aim_offset_fraction``
    (``near_aim_offset_fraction`` for the nearer ring; None: the same) of the sensor's half
    width and height toward :data:`CORNERS` ``[i % 4]`` (a pose station keeps its rotation);
    ``near_rolled``: also ``Snr90``, the nearer station rolled, after ``Sn``.
    Nothing else of the scene changes."""
    near_frac = aim_offset_fraction if near_aim_offset_fraction is None else near_aim_offset_fraction
    out: list[Station] = []
    for st in scene.stations:
        rolled = dataclasses.replace(
            st, name=f"{st.name}r90", roll_deg=(st.roll_deg + ROLL_DEG + 180.0) % 360.0 - 180.0
        )
        near = dataclasses.replace(st, name=f"{st.name}n", distance_m=near_ring_factor * st.distance_m)
        images = [(st, aim_offset_fraction), (rolled, aim_offset_fraction), (near, near_frac)]
        if near_rolled:
            images.append(
                (dataclasses.replace(rolled, name=f"{st.name}nr90", distance_m=near.distance_m), near_frac)
            )
        for s, frac in images:
            out.append(_turned_aim(scene, s, frac, CORNERS[len(out) % len(CORNERS)]))
    return scene.replace(stations=tuple(out))
