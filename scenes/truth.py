"""Exact ground truth of the image points: each target centre through the full camera model.

The truth of an image point is the image of the target's reference point (the centre of its
dot) through the camera's lens model, in the pixel convention of docs/conventions.md. It is
*not* the centre of the imaged ellipse: that differs by the eccentricity and distortion
biases, which the testbed reports separately (:func:`dot_ellipse`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import frames
from .scene import Scene, Station

__all__ = ["ImagePoints", "image_points", "dot_outline_px", "corner_distortion_px"]


@dataclass(frozen=True)
class ImagePoints:
    """Truth image points of one station; arrays of length N (all targets of the scene).

    ``visible``: in front of the camera, facing it, and the whole dot inside the image.
    ``incidence_deg``: angle between the target normal and the direction to the camera.
    ``dot_radius_px`` / ``dot_minor_px``: largest / smallest distance from the projected
    centre to the projected dot outline (NaN where not in front of the camera).
    """

    station: str
    target_id: np.ndarray
    col_px: np.ndarray
    row_px: np.ndarray
    visible: np.ndarray
    incidence_deg: np.ndarray
    range_m: np.ndarray
    dot_radius_px: np.ndarray
    dot_minor_px: np.ndarray


def _circle_points(scene: Scene, n: int) -> np.ndarray:
    """Points (N, n, 3) on each target's dot outline in object space."""
    u = np.array([1.0, 0.0, 0.0])
    v = scene.slope.up_slope
    a = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    r = scene.targets.dot_radius_m
    ring = r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    return scene.target_points()[:, None, :] + ring[None, :, :]


def dot_outline_px(scene: Scene, station: str | Station, *, n: int = 32) -> np.ndarray:
    """Image (N, n, 2) px of n points on each target's dot outline (NaN behind the camera)."""
    eo = scene.orientation(station)
    cam = scene.camera_for(station)
    p = frames.camera_from_world(_circle_points(scene, n), X0=eo.X0, R_wc=eo.R_wc)
    out = np.full(p.shape[:-1] + (2,), np.nan)
    front = p[..., 2] < 0
    if front.any():
        out[front] = cam.lens.project(p[front], sensor=cam.sensor, on_failure="nan")
    return out


def image_points(scene: Scene, station: str | Station) -> ImagePoints:
    """Truth image points of every target of ``scene`` seen from ``station``."""
    st = scene.station(station) if isinstance(station, str) else station
    eo = scene.orientation(st)
    cam = scene.camera_for(st)
    X = scene.target_points()
    p = frames.camera_from_world(X, X0=eo.X0, R_wc=eo.R_wc)
    n_t = len(X)
    q = np.full((n_t, 2), np.nan)
    front = p[:, 2] < 0
    if front.any():
        q[front] = cam.lens.project(p[front], sensor=cam.sensor, on_failure="nan")
    to_cam = eo.X0[None, :] - X
    rng = np.linalg.norm(to_cam, axis=1)
    cos_inc = (to_cam @ scene.slope.normal) / rng
    incidence = np.degrees(np.arccos(np.clip(cos_inc, -1.0, 1.0)))
    outline = dot_outline_px(scene, st)
    d = np.linalg.norm(outline - q[:, None, :], axis=-1)
    with np.errstate(invalid="ignore"):
        major = np.where(front, np.max(d, axis=1), np.nan)
        minor = np.where(front, np.min(d, axis=1), np.nan)
        inside = np.all(
            (outline[..., 0] >= 0)
            & (outline[..., 0] <= cam.width_px)
            & (outline[..., 1] >= 0)
            & (outline[..., 1] <= cam.height_px),
            axis=1,
        )
    visible = front & (cos_inc > 0) & inside & np.isfinite(q).all(axis=1)
    return ImagePoints(
        station=st.name,
        target_id=scene.targets.ids,
        col_px=q[:, 0],
        row_px=q[:, 1],
        visible=visible,
        incidence_deg=incidence,
        range_m=rng,
        dot_radius_px=major,
        dot_minor_px=minor,
    )


def corner_distortion_px(scene: Scene) -> float:
    """Largest distortion (px) over the image corners and edge midpoints of the scene's camera."""
    from facadebench.camera import distortion_px

    cam = scene.camera
    W, H = cam.width_px, cam.height_px
    q = np.array(
        [[0, 0], [W, 0], [0, H], [W, H], [W / 2, 0], [0, H / 2], [W, H / 2], [W / 2, H]], dtype=float
    )
    return float(np.max(np.linalg.norm(distortion_px(cam.lens, q, sensor=cam.sensor), axis=-1)))
