"""The true rendered surface of a scene and the signed distance of points to it (numpy, exact).

What ``render`` builds (:mod:`facadebench.render.build`): the slope, a rectangle of
``width_m`` x ``slant_height_m`` lying :data:`~facadebench.render.build.SLOPE_OFFSET_M` behind
the nominal plane, and one square decal per target (half-side ``background_radius`` x the dot
radius, :func:`~facadebench.render.build.decal_geometry`) in the nominal plane; nothing else
(the sky is an emitter, there is no ground).  Every piece is a rectangle, so the distance of a
point to the surface is the smallest of its distances to the rectangles, in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from facadebench.render.build import SLOPE_OFFSET_M, decal_geometry
from facadebench.scenes.scene import Scene

__all__ = ["Rectangles", "surface_rectangles", "surface_signed_distance_m"]


@dataclass(frozen=True, eq=False)
class Rectangles:
    """K rectangles: ``centre_m`` (K, 3), in-plane unit axes ``u`` (K, 3) and ``v`` (K, 3),
    the front normal ``n = u x v`` (K, 3, toward the cameras) and the half-sizes ``half_u_m``,
    ``half_v_m`` (K,)."""

    centre_m: np.ndarray
    u: np.ndarray
    v: np.ndarray
    n: np.ndarray
    half_u_m: np.ndarray
    half_v_m: np.ndarray


def surface_rectangles(scene: Scene) -> Rectangles:
    """The rendered surface of ``scene`` (module docstring): the slope rectangle first, then
    the target decals in the order of ``scene.targets``."""
    sl = scene.slope
    ex = np.array([1.0, 0.0, 0.0])
    ey = np.asarray(sl.up_slope, float)
    nz = np.asarray(sl.normal, float)
    centres = [np.asarray(sl.centre, float) - SLOPE_OFFSET_M * nz]
    half_u, half_v = [0.5 * sl.width_m], [0.5 * sl.slant_height_m]
    pos, _faces, _uv = decal_geometry(scene)
    if len(pos):
        corners = pos.reshape(-1, 4, 3)
        centres += list(corners.mean(axis=1))
        half = 0.5 * np.linalg.norm(corners[:, 1] - corners[:, 0], axis=1)
        half_u += list(half)
        half_v += list(half)
    k = len(centres)
    return Rectangles(
        centre_m=np.array(centres, float).reshape(k, 3),
        u=np.tile(ex, (k, 1)),
        v=np.tile(ey, (k, 1)),
        n=np.tile(nz, (k, 1)),
        half_u_m=np.array(half_u, float),
        half_v_m=np.array(half_v, float),
    )


def surface_signed_distance_m(scene: Scene, xyz_m: ArrayLike, *, chunk: int = 4096) -> np.ndarray:
    """Signed distance (n,) m of the object points ``xyz_m`` (n, 3) m to the rendered surface of
    ``scene``: the distance to the nearest of its rectangles, positive in front of it (on the
    side of its normal, toward the cameras), negative behind.  Exact (closed form per
    rectangle: the in-plane excess beyond the half-sizes and the normal offset)."""
    p = np.asarray(xyz_m, float).reshape(-1, 3)
    r = surface_rectangles(scene)
    out = np.empty(len(p))
    for a in range(0, len(p), chunk):
        d = p[a : a + chunk, None, :] - r.centre_m[None]  # (m, K, 3)
        du = np.maximum(np.abs(np.einsum("mkc,kc->mk", d, r.u)) - r.half_u_m, 0.0)
        dv = np.maximum(np.abs(np.einsum("mkc,kc->mk", d, r.v)) - r.half_v_m, 0.0)
        w = np.einsum("mkc,kc->mk", d, r.n)
        dist = np.sqrt(du * du + dv * dv + w * w)
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(k))
        out[a : a + chunk] = np.where(w[rows, k] < 0, -1.0, 1.0) * dist[rows, k]
    return out
