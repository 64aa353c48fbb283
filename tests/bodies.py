"""The second camera body the tests of several bodies share (``[cameras.tele]``): a 28 mm
Brown lens on 1000 × 800 px of 19.6 µm (the quick preset's default body is a 20 mm lens on
1200 × 800 px of the same pitch), with each test's own calibration and tables; and the quick
preset with such bodies and their stations."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from facadebench.scenes.scene import Scene, load_scene, parse_scene, scene_to_dict

#: the second body's camera table without its lens parameters (a ``[cameras.NAME]`` table)
TELE_FORMAT: dict[str, Any] = {
    "name": "second body, 28 mm",
    "width_px": 1000,
    "height_px": 800,
    "pixel_pitch_mm": 0.0196,
    "nominal_focal_mm": 28.0,
    "lens": "brown",
}


def tele_body(params: Mapping[str, float], **tables: Any) -> dict[str, Any]:
    """The second body's ``[cameras.NAME]`` table with the Brown ``params`` (mm units as the
    scene format's) and further keys or tables (``imaging``, ``prior``, ...) as given."""
    return {**TELE_FORMAT, "params": dict(params), **tables}


def quick_with_bodies(cameras: Mapping[str, Mapping[str, Any]], *, stations: Iterable[Mapping] = ()) -> Scene:
    """The quick preset with the camera bodies ``cameras`` (``{NAME: [cameras.NAME] table}``)
    and ``stations`` (``[[stations]]`` tables, naming their body) after its own."""
    d = scene_to_dict(load_scene("quick"))
    d["cameras"] = {k: dict(v) for k, v in cameras.items()}
    d["stations"] += [dict(s) for s in stations]
    return parse_scene(d)
