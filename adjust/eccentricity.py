"""Eccentricity correction from a first adjustment, and the adjustment again (issue 16).

The detector's default centre is the centre of the ellipse fitted to a dot, not the image of
the dot's centre (the perspective *eccentricity* bias, detect/bias.py).  After a first
adjustment the pose of every camera and the plane of every target are known well enough to
compute that bias with the normal-based formula of :mod:`facadebench.detect.bias`: the dot
(radius ``dot_radius_m``, the scene's) is projected through the adjusted camera onto its conic
in the pinhole image, and the pole of the plane's vanishing line minus the conic's centre is
the correction (distorted back into the real image).  :func:`adjust_with_eccentricity` applies
it to every observation, drops the σ model's eccentricity term from those observations' σ
(:func:`facadebench.detect.sigma.sigma_without_eccentricity_px`; of a 2x2 covariance each
axis's term along the predicted ellipse's axes,
:func:`facadebench.detect.sigma.covariance_without_eccentricity_px2`: it is corrected, no
longer an error) and adjusts again with the same solver.

Frames: object space (the scene's world frame, m); camera frame photogrammetric (x right, y up,
z backward); pixels ``(col, row)`` of the real image.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from facadebench.detect.bias import circle_centre_image, distort_points, pinhole_matrix, vanishing_line
from facadebench.detect.conic import ConicFitError, ellipse_from_conic
from facadebench.detect.sigma import (
    covariance_without_eccentricity_px2,
    eccentricity_scale_px,
    sigma_without_eccentricity_px,
)
from facadebench.scenes import frames

from .problem import Observations, Problem
from .results import AdjustmentResult

__all__ = [
    "EccentricityPass",
    "point_normals",
    "eccentricity_corrections_and_axes_px",
    "eccentricity_corrections_px",
    "adjust_with_eccentricity",
]

#: Points of a local plane fit (the point itself and its nearest adjusted neighbours).
NEIGHBOURS = 12


def point_normals(xyz_m: np.ndarray, *, neighbours: int = NEIGHBOURS) -> np.ndarray:
    """(K, 3) unit plane normal at each of K points (K, 3) m in object space: the least-squares
    plane of the point and its ``neighbours - 1`` nearest finite points (all of them where fewer);
    NaN rows where the point is NaN or fewer than 3 finite points exist.  The sign is arbitrary
    (the pole of the vanishing line does not depend on it)."""
    X = np.asarray(xyz_m, float)
    out = np.full(X.shape, np.nan)
    ok = np.all(np.isfinite(X), axis=1)
    P = X[ok]
    if len(P) < 3:
        return out
    k = min(neighbours, len(P))
    for i in np.flatnonzero(ok):
        d = np.linalg.norm(P - X[i], axis=1)
        Q = P[np.argsort(d)[:k]]
        _, _, Vt = np.linalg.svd(Q - Q.mean(axis=0), full_matrices=False)
        out[i] = Vt[-1]
    return out


def _circle_conic(
    K: np.ndarray, centre_cam: np.ndarray, normal_cam: np.ndarray, radius_m: float
) -> np.ndarray:
    """Conic (3, 3) in pinhole pixels of a circle (centre and normal in the camera frame)."""
    n = normal_cam / np.linalg.norm(normal_cam)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    H = K @ np.stack([u, v, centre_cam], axis=1)  # plane (s, t, 1) -> pinhole pixel
    Hi = np.linalg.inv(H)
    C = Hi.T @ np.diag([1.0, 1.0, -(radius_m**2)]) @ Hi
    return 0.5 * (C + C.T)


def eccentricity_corrections_px(
    problem: Problem, result: AdjustmentResult, *, dot_radius_m: float, neighbours: int = NEIGHBOURS
) -> tuple[np.ndarray, np.ndarray]:
    """Eccentricity correction of every observation of ``problem`` from ``result``'s state:
    the first two of :func:`eccentricity_corrections_and_axes_px`."""
    corr, ecc, _ = eccentricity_corrections_and_axes_px(
        problem, result, dot_radius_m=dot_radius_m, neighbours=neighbours
    )
    return corr, ecc


def eccentricity_corrections_and_axes_px(
    problem: Problem, result: AdjustmentResult, *, dot_radius_m: float, neighbours: int = NEIGHBOURS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eccentricity correction of every observation of ``problem`` from ``result``'s state.

    Returns ``(correction_px (n, 2), eccentricity_px (n,), angle_deg (n,))``: what to add to
    each observed centre (image of the dot's centre minus the centre of its imaged ellipse,
    real pixels); the σ model's on-axis eccentricity magnitude ``(r^2 / f) sin(2 alpha) / 2``
    of the predicted ellipse (px, :func:`facadebench.detect.sigma.eccentricity_scale_px`); and
    the direction of its major axis (degrees from +col toward +row, in pinhole pixels).  Rows
    of points or images the result did not adjust (or a dot behind its camera) are 0.
    """
    obs = problem.observations
    n = len(obs)
    corr = np.zeros((n, 2))
    ecc = np.zeros(n)
    angle = np.zeros(n)
    normals = point_normals(result.xyz, neighbours=neighbours)
    R = frames.rotation_from_opk(result.eo[:, 3], result.eo[:, 4], result.eo[:, 5])
    for i in range(n):
        m, j = int(obs.image[i]), int(obs.point[i])
        X, nw = result.xyz[j], normals[j]
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(nw)) and np.all(np.isfinite(result.eo[m]))):
            continue
        c = int(problem.images.camera[m])
        lens, sensor = result.lenses[c], problem.cameras[c].sensor
        K = pinhole_matrix(lens, sensor)
        p_cam = R[m].T @ (X - result.eo[m, :3])
        if p_cam[2] >= 0:
            continue
        n_cam = R[m].T @ nw
        C = _circle_conic(K, p_cam, n_cam, dot_radius_m)
        try:
            cx, cy, a, b, theta = ellipse_from_conic(C)
            centre = circle_centre_image(C, vanishing_line(n_cam, K))
        except (ConicFitError, ValueError, np.linalg.LinAlgError):
            continue
        q = distort_points(lens, sensor, np.array([[cx, cy], centre]))
        d = q[1] - q[0]
        if np.all(np.isfinite(d)):
            corr[i] = d
            ecc[i] = float(eccentricity_scale_px(a_px=[a], b_px=[b], focal_px=float(K[0, 0]))[0])
            angle[i] = math.degrees(theta)  # a >= b: the major axis
    return corr, ecc, angle


@dataclass(frozen=True)
class EccentricityPass:
    """The second pass: ``result`` (the adjustment of the corrected observations), ``first``
    (the adjustment of the raw ones), ``correction_px`` (n, 2) added to each observation,
    ``sigma_px`` (n,) the observations' σ without the eccentricity term; :meth:`summary`."""

    result: AdjustmentResult
    first: AdjustmentResult
    correction_px: np.ndarray
    sigma_px: np.ndarray

    def summary(self) -> dict[str, Any]:
        """``applied`` (True), ``n_corrected``, ``rms_correction_px`` / ``max_correction_px``
        (length of the 2-D correction over the corrected observations), ``sigma0_before`` /
        ``sigma0_after``, ``mean_sigma_px_before`` / ``mean_sigma_px_after``."""
        L = np.linalg.norm(self.correction_px, axis=1)
        nz = L > 0
        return {
            "applied": True,
            "n_corrected": int(np.sum(nz)),
            "rms_correction_px": float(np.sqrt(np.mean(L[nz] ** 2))) if np.any(nz) else 0.0,
            "max_correction_px": float(np.max(L)) if len(L) else 0.0,
            "sigma0_before": float(self.first.sigma0),
            "sigma0_after": float(self.result.sigma0),
            "mean_sigma_px_before": float(np.mean(self.first.problem.observations.sigma_px)),
            "mean_sigma_px_after": float(np.mean(self.sigma_px)),
        }


def adjust_with_eccentricity(
    problem: Problem,
    first: AdjustmentResult,
    *,
    dot_radius_m: float,
    solve: Callable[[Problem], AdjustmentResult],
    neighbours: int = NEIGHBOURS,
) -> EccentricityPass:
    """Correct every observation of ``problem`` for eccentricity from the state of ``first``
    (an ok adjustment of ``problem``), drop the eccentricity term from its σ and adjust again
    with ``solve`` (the first pass's solver and options), starting from ``first``'s
    orientations and points.  ``dot_radius_m``: the targets' dot radius (m, the scene's)."""
    if not first.ok:
        raise ValueError("adjust_with_eccentricity: the first adjustment failed; nothing to correct from")
    if not (math.isfinite(dot_radius_m) and dot_radius_m > 0):
        raise ValueError(f"adjust_with_eccentricity: dot_radius_m must be > 0, got {dot_radius_m!r}")
    corr, ecc, angle = eccentricity_corrections_and_axes_px(
        problem, first, dot_radius_m=dot_radius_m, neighbours=neighbours
    )
    o = problem.observations
    sigma = sigma_without_eccentricity_px(o.sigma_px, eccentricity_px=ecc)
    cov = None
    if o.covariance_px2 is not None:
        # each axis's eccentricity term out of the 2x2 covariance, along the predicted ellipse
        cov = o.covariance_px2.copy()
        k = np.flatnonzero(np.isfinite(cov[:, 0, 0]))
        cov[k] = covariance_without_eccentricity_px2(cov[k], eccentricity_px=ecc[k], angle_deg=angle[k])
        sigma[k] = np.sqrt(0.5 * (cov[k, 0, 0] + cov[k, 1, 1]))
    obs = Observations(o.image, o.point, o.pixel + corr, sigma, cov)
    second = solve(first.warm_start(problem).replace(observations=obs))
    return EccentricityPass(result=second, first=first, correction_px=corr, sigma_px=sigma)
