"""A scene's design figures: camera bodies, stations, convergence angles, imaged target sizes,
distortion (what ``facadebench scene`` prints)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facadebench.scenes.scene import DEFAULT_CAMERA, Scene, convergence_angle_deg
from facadebench.scenes.truth import corner_distortion_px, image_points

__all__ = ["CameraFigures", "StationFigures", "SceneSummary", "summarize_scene", "station_pairs"]


@dataclass(frozen=True)
class CameraFigures:
    """A camera body: its id (``cam0``, a ``[cameras.NAME]`` NAME), name, lens in words
    (model, or traced design), nominal focal length and the lens's principal distance (mm),
    sensor (px, pitch mm), the stations that use it, its largest distortion (px) over the image
    corners and edge midpoints."""

    id: str
    name: str
    lens: str
    nominal_focal_mm: float
    principal_distance_mm: float
    width_px: int
    height_px: int
    pixel_pitch_mm: float
    stations: tuple[str, ...]
    corner_distortion_px: float


@dataclass(frozen=True)
class StationFigures:
    name: str
    azimuth_deg: float
    X0_m: tuple[float, float, float]
    opk_deg: tuple[float, float, float]
    n_visible: int
    dot_radius_px: tuple[float, float]  # min, max over the visible targets
    incidence_deg: tuple[float, float]
    camera: str = DEFAULT_CAMERA  # the id of the body it uses


@dataclass(frozen=True)
class SceneSummary:
    scene: str
    n_targets: int
    stations: tuple[StationFigures, ...]
    pairs: tuple[tuple[str, str, float], ...]  # fixed, other, convergence angle (deg)
    corner_distortion_px: float  # the default body's
    cameras: tuple[CameraFigures, ...] = ()


def station_pairs(
    scene: Scene, *, min_azimuth_step_deg: float = 10.0, min_partners: int = 1
) -> list[tuple[str, str]]:
    """The paper's pairs: each station with every station at least a step further to the side.

    Stations are ordered by decreasing azimuth (from the front toward the side). A station is
    a *fixed* station when at least ``min_partners`` stations lie ``min_azimuth_step_deg`` or
    more further to the side; it is paired with each of them. The paper's study is
    ``min_partners=3`` on the paper preset: ST.1-ST.5 with 7, 6, 5, 4, 3 partners, 25 pairs.
    Returns a list of (fixed, other) station names.
    """
    order = sorted(scene.stations, key=lambda s: -s.azimuth_deg)
    out = []
    for i, a in enumerate(order):
        partners = [b for b in order[i + 1 :] if a.azimuth_deg - b.azimuth_deg >= min_azimuth_step_deg - 1e-9]
        if len(partners) >= min_partners:
            out += [(a.name, b.name) for b in partners]
    return out


def summarize_scene(scene: Scene, *, min_partners: int = 1) -> SceneSummary:
    """The figures of ``scene``: every camera body, every station (with its body), the pairs of
    :func:`station_pairs` with their convergence angles."""
    figs = []
    for st in scene.stations:
        eo = scene.orientation(st)
        ip = image_points(scene, st)
        v = ip.visible
        figs.append(
            StationFigures(
                name=st.name,
                azimuth_deg=st.azimuth_deg,
                X0_m=tuple(float(x) for x in eo.X0),
                opk_deg=eo.angles_deg,
                n_visible=int(v.sum()),
                dot_radius_px=(float(np.min(ip.dot_radius_px[v])), float(np.max(ip.dot_radius_px[v])))
                if v.any()
                else (float("nan"), float("nan")),
                incidence_deg=(float(np.min(ip.incidence_deg[v])), float(np.max(ip.incidence_deg[v])))
                if v.any()
                else (float("nan"), float("nan")),
                camera=scene.camera_id(st),
            )
        )
    bodies = tuple(
        CameraFigures(
            id=cid,
            name=cam.name,
            lens=cam.lens_label,
            nominal_focal_mm=cam.nominal_focal_mm,
            principal_distance_mm=float(cam.lens.focal_mm(cam.sensor)),
            width_px=cam.width_px,
            height_px=cam.height_px,
            pixel_pitch_mm=cam.pixel_pitch_mm,
            stations=scene.stations_of(cid),
            corner_distortion_px=corner_distortion_px(scene.body_scene(cid)),
        )
        for cid, cam in scene.cameras.items()
    )
    pairs = tuple(
        (a, b, convergence_angle_deg(scene.orientation(a), scene.orientation(b)))
        for a, b in station_pairs(scene, min_partners=min_partners)
    )
    return SceneSummary(
        scene=scene.name,
        n_targets=len(scene.targets.items),
        stations=tuple(figs),
        pairs=pairs,
        corner_distortion_px=corner_distortion_px(scene),
        cameras=bodies,
    )
