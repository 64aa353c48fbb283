"""Initial values without the truth: space resection, forward intersection, relative orientation.

* :func:`resect` — exterior orientation of one image from ≥ 4 points with known coordinates:
  the measured pixels are turned into rays by the *nominal* lens (``lens.unproject``: the
  nominal distortion is removed; the direction as given, normalised: a fisheye's unit rays,
  also beyond 90 deg), OpenCV's ``solvePnP`` (SQPnP, any point layout, planar included)
  solves the pinhole problem on the normalised rays within :data:`MAX_PINHOLE_RAY_DEG` of
  the axis (the rest do not enter the pose; they are intersected like any point), the pose is converted with
  :func:`scenes.frames.photo_pose_from_colmap`, then refined by Gauss–Newton on the
  collinearity equations with the analytic Jacobians of :func:`facadebench.camera.observation_jacobians`.
* :func:`intersect` — object points by forward intersection: the linear least-squares point
  closest to all rays, ``Σ (I − d dᵀ) X = Σ (I − d dᵀ) X0`` (vectorised over points).
* :func:`relative_orientation` — a pair of images without any known points (free network):
  essential matrix and pose (OpenCV), the baseline set to ``baseline_m``.
* :func:`initial_values` — the sequence: resect every image that sees ≥ 4 known points
  (control first), intersect every point seen by ≥ 2 oriented images, repeat; without any
  control, start from a relative orientation of the best pair.

Failures raise :class:`InitialValueError` naming the image or point.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import LensModel, Sensor, observation_jacobians
from facadebench.scenes import frames

__all__ = [
    "InitialValueError",
    "resect",
    "intersect",
    "relative_orientation",
    "initial_values",
    "InitialValues",
]

MIN_RESECTION_POINTS = 4
#: common points of the first pair when no image can be resected (the five-point essential
#: matrix with RANSAC, plus one)
MIN_RELATIVE_POINTS = 6


class InitialValueError(ValueError):
    """Initial values could not be found (names the image or point)."""


#: Largest angle off the axis (deg) of a ray that :func:`_rays_cv` passes to OpenCV's
#: pinhole solvers (normalised coordinates grow as tan of the angle; a fisheye's rays at and
#: beyond 90 deg have none).
MAX_PINHOLE_RAY_DEG = 85.0


def _rays_cv(lens, sensor, pixel):
    """Normalised OpenCV image coordinates (n, 2) of measured pixels through the nominal lens;
    NaN for rays more than :data:`MAX_PINHOLE_RAY_DEG` off the axis. ``unproject``'s direction
    is used as given (z = -1 for most models, a unit ray for the fisheye, z >= 0 beyond 90
    deg): (x, -y) / (-z) in the OpenCV frame."""
    d = lens.unproject(np.asarray(pixel, float), sensor=sensor, on_failure="nan")  # photo frame
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    front = -d[:, 2] > math.cos(math.radians(MAX_PINHOLE_RAY_DEG))
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([d[:, 0], -d[:, 1]], axis=1) / -d[:, 2:3]  # OpenCV frame (x, -y, 1)
    uv[~front] = np.nan
    return uv


def resect(
    lens: LensModel,
    sensor: Sensor,
    pixel: ArrayLike,
    X: ArrayLike,
    *,
    refine: bool = True,
    iterations: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Exterior orientation ``(X0 (3,), opk (3,))`` of an image from ≥ 4 known points.

    ``pixel`` (n, 2) measured px, ``X`` (n, 3) object coordinates m.  Raises
    :class:`InitialValueError` when OpenCV finds no pose or the points lie behind the camera.
    """
    import cv2

    pixel = np.asarray(pixel, float)
    X = np.asarray(X, float)
    if len(X) < MIN_RESECTION_POINTS:
        raise InitialValueError(f"space resection needs {MIN_RESECTION_POINTS} points, got {len(X)}")
    uv = _rays_cv(lens, sensor, pixel)
    ok = np.all(np.isfinite(uv), axis=1)
    if ok.sum() < MIN_RESECTION_POINTS:
        raise InitialValueError("space resection: the nominal lens cannot invert the measured pixels")
    good, rvec, tvec = cv2.solvePnP(
        X[ok].reshape(-1, 1, 3), uv[ok].reshape(-1, 1, 2), np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP
    )
    if not good:
        raise InitialValueError("space resection: OpenCV found no pose")
    R_cw, _ = cv2.Rodrigues(rvec)
    X0, R_wc = frames.photo_pose_from_colmap(R_cw=R_cw, t=tvec.ravel())
    opk = np.array(frames.opk_from_rotation(R_wc), float)
    p = frames.camera_from_world(X[ok], X0=X0, R_wc=R_wc)  # the points whose rays were used
    if np.any(p[:, 2] >= 0):
        raise InitialValueError("space resection: points behind the camera (mirror solution)")
    if refine:
        X0, opk = _refine_eo(lens, sensor, pixel[ok], X[ok], X0, opk, iterations)
    return X0, opk


def _refine_eo(lens, sensor, pixel, X, X0, opk, iterations):
    """Gauss–Newton on the 6 EO elements (points and lens fixed), with step halving."""
    eo = np.r_[X0, opk]

    def cost_of(e):  # the residuals alone (no Jacobians)
        p = frames.camera_from_world(X, X0=e[:3], R_wc=frames.rotation_from_opk(e[3], e[4], e[5]))
        with np.errstate(all="ignore"):
            r = lens.residual(pixel, p, sensor=sensor)
        return float(np.sum(r * r)) if np.all(np.isfinite(r)) else math.inf

    cost = cost_of(eo)
    for _ in range(iterations):
        r, _, Jeo, _ = observation_jacobians(
            lens, pixel, X, X0=eo[:3], omega=eo[3], phi=eo[4], kappa=eo[5], sensor=sensor
        )
        J = Jeo.reshape(-1, 6)
        try:
            step = -np.linalg.lstsq(J, r.reshape(-1), rcond=None)[0]
        except np.linalg.LinAlgError:
            break
        t = 1.0
        while t > 1e-4:
            c = cost_of(eo + t * step)
            if c <= cost:
                break
            t *= 0.5
        else:
            break
        eo, done = eo + t * step, cost - c <= 1e-12 * max(cost, 1e-300)
        cost = c
        if done:
            break
    return eo[:3], eo[3:]


def intersect(
    rays_origin: ArrayLike, rays_dir: ArrayLike, point_index: ArrayLike, n_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """Forward intersection of rays grouped by point: ``(X (K, 3), ok (K,))``.

    ``rays_origin`` (n, 3), ``rays_dir`` (n, 3) (any length), ``point_index`` (n,) in
    [0, n_points).  A point needs ≥ 2 rays that are not parallel (``ok`` False otherwise, X NaN).
    """
    d = np.asarray(rays_dir, float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # (n, 3, 3) projector orthogonal to the ray
    b = np.einsum("nij,nj->ni", P, np.asarray(rays_origin, float))
    A = np.zeros((n_points, 9))
    B = np.zeros((n_points, 3))
    for k in range(9):
        A[:, k] = np.bincount(point_index, weights=P.reshape(-1, 9)[:, k], minlength=n_points)
    for k in range(3):
        B[:, k] = np.bincount(point_index, weights=b[:, k], minlength=n_points)
    A = A.reshape(-1, 3, 3)
    count = np.bincount(point_index, minlength=n_points)
    X = np.full((n_points, 3), np.nan)
    ok = count >= 2
    if np.any(ok):
        w = np.linalg.eigvalsh(A[ok])
        # parallel rays leave A singular along the ray: need the smallest eigenvalue clear of 0
        good = w[:, 0] > 1e-6 * np.maximum(w[:, -1], 1e-300)
        idx = np.flatnonzero(ok)[good]
        X[idx] = np.linalg.solve(A[idx], B[idx][:, :, None])[:, :, 0]
        ok = np.zeros(n_points, bool)
        ok[idx] = True
    return X, ok


def _world_rays(lens, sensor, pixel, X0, opk):
    d = lens.unproject(pixel, sensor=sensor, on_failure="nan")
    R = frames.rotation_from_opk(*opk)
    return np.broadcast_to(X0, d.shape), d @ R.T


def relative_orientation(
    lens: LensModel, sensor: Sensor, pix_a: ArrayLike, pix_b: ArrayLike, *, baseline_m: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pose of image b relative to image a (a at the origin, axes of a; |baseline| = baseline_m):
    ``(X0_b (3,), opk_b (3,))`` with image a at ``X0 = 0``, ``opk = 0``."""
    import cv2

    if len(pix_a) < MIN_RELATIVE_POINTS:
        raise InitialValueError(
            f"relative orientation needs {MIN_RELATIVE_POINTS} common points, got {len(pix_a)}"
        )
    ua = _rays_cv(lens, sensor, pix_a)
    ub = _rays_cv(lens, sensor, pix_b)
    ok = np.all(np.isfinite(ua), axis=1) & np.all(np.isfinite(ub), axis=1)
    if ok.sum() < MIN_RELATIVE_POINTS:
        raise InitialValueError(
            f"relative orientation needs {MIN_RELATIVE_POINTS} common points, got {int(ok.sum())}"
        )
    E, mask = cv2.findEssentialMat(ua[ok], ub[ok], np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=1e-3)
    if E is None or E.shape != (3, 3):
        E = E[:3] if E is not None and E.shape[0] > 3 else None
    if E is None:
        raise InitialValueError("relative orientation: no essential matrix")
    _, R, t, _ = cv2.recoverPose(E, ua[ok], ub[ok], np.eye(3))
    # camera a: R_cw = I_cv (its photo frame: R_wc = diag(1,-1,-1)); choose world = photo frame of a
    flip = frames.OPENCV_FROM_PHOTO
    R_cw_b = R @ flip  # world (= photo frame of a) -> OpenCV frame of b
    t = t.ravel() * baseline_m / max(np.linalg.norm(t), 1e-300)
    X0, R_wc = frames.photo_pose_from_colmap(R_cw=R_cw_b, t=t)
    return X0, np.array(frames.opk_from_rotation(R_wc), float)


@dataclass(frozen=True)
class InitialValues:
    """``eo`` (M, 6), ``xyz`` (K, 3) (NaN where none), ``oriented`` (M,), ``known`` (K,),
    ``log``: how each image was oriented."""

    eo: np.ndarray
    xyz: np.ndarray
    oriented: np.ndarray
    known: np.ndarray
    log: tuple[str, ...]


def initial_values(
    *,
    image: np.ndarray,
    point: np.ndarray,
    pixel: np.ndarray,
    n_images: int,
    n_points: int,
    lens_of_image: Callable[[int], LensModel],
    sensor_of_image: Callable[[int], Sensor],
    control_xyz: ArrayLike | None = None,
    names: Sequence[str] | None = None,
    ids: ArrayLike | None = None,
) -> InitialValues:
    """Initial exterior orientations and object points from observations and control.

    ``image``, ``point`` (n,) indices, ``pixel`` (n, 2); ``lens_of_image(m)`` /
    ``sensor_of_image(m)`` the nominal lens and sensor of image m; ``control_xyz`` (K, 3) with
    NaN rows for unknown points (a point is used for resection only with all 3 coordinates).
    Raises :class:`InitialValueError` when an image cannot be oriented.
    """
    names = names or [f"#{m}" for m in range(n_images)]
    ids = ids if ids is not None else np.arange(n_points)
    X = np.full((n_points, 3), np.nan) if control_xyz is None else np.array(control_xyz, float)
    known = np.all(np.isfinite(X), axis=1)
    eo = np.full((n_images, 6), np.nan)
    oriented = np.zeros(n_images, bool)
    log = []
    control_known = known.copy()
    can_resect = any(((image == m) & known[point]).sum() >= MIN_RESECTION_POINTS for m in range(n_images))
    if not can_resect:
        # no image sees 4 known points (free network, or only 3 control points): relative
        # orientation of the pair with the most common points, then (with >= 3 known points
        # in the model) a 3D similarity onto them
        X = np.full((n_points, 3), np.nan)
        known = np.zeros(n_points, bool)
        best, pair = -1, None
        sets = [set(point[image == m]) for m in range(n_images)]
        for a in range(n_images):
            for b in range(a + 1, n_images):
                n = len(sets[a] & sets[b])
                if n > best:
                    best, pair = n, (a, b)
        if pair is None:
            raise InitialValueError("no pair of images to start from")
        a, b = pair
        if best < MIN_RELATIVE_POINTS:
            raise InitialValueError(
                f"no image sees {MIN_RESECTION_POINTS} control points and no pair of images shares the "
                f"{MIN_RELATIVE_POINTS} points a relative orientation needs (best: {names[a]} and "
                f"{names[b]}, {best} common); detect more targets (a larger --scale) or add control"
            )
        common = np.array(sorted(sets[a] & sets[b]))
        pa = np.array([pixel[(image == a) & (point == j)][0] for j in common])
        pb = np.array([pixel[(image == b) & (point == j)][0] for j in common])
        X0b, opkb = relative_orientation(lens_of_image(a), sensor_of_image(a), pa, pb)
        eo[a] = 0.0
        eo[b] = np.r_[X0b, opkb]
        oriented[[a, b]] = True
        log.append(
            f"images {names[a]} and {names[b]}: relative orientation ({len(common)} common points, "
            "baseline 1 m: arbitrary datum)"
        )
    while True:
        progress = _grow(
            image, point, pixel, lens_of_image, sensor_of_image, eo, oriented, X, known, names, log
        )
        if oriented.all() or not progress:
            break
    if not can_resect and control_known.any():
        # transform the relative model onto the known points it contains (>= 3 needed)
        ctrl = np.array(control_xyz, float)
        common = control_known & known
        if common.sum() >= 3:
            s_, R_, t_ = _similarity(X[common], ctrl[common])
            X = (s_ * (R_ @ X.T)).T + t_
            X[control_known] = ctrl[control_known]
            for m in np.flatnonzero(oriented):
                eo[m, :3] = s_ * (R_ @ eo[m, :3]) + t_
                eo[m, 3:] = frames.opk_from_rotation(R_ @ frames.rotation_from_opk(*eo[m, 3:]))
            known |= control_known
            log.append(
                f"model transformed onto {int(common.sum())} control points (3D similarity, scale {s_:.4g})"
            )
    if not oriented.all():
        m = int(np.flatnonzero(~oriented)[0])
        n = int(((image == m) & known[point]).sum())
        raise InitialValueError(
            f"image {names[m]}: cannot be oriented: it sees {n} points with known "
            f"coordinates (space resection needs {MIN_RESECTION_POINTS})"
        )
    return InitialValues(eo=eo, xyz=X, oriented=oriented, known=known, log=tuple(log))


def _similarity(A: np.ndarray, B: np.ndarray):
    """Least-squares similarity ``B ≈ s R A + t`` (Umeyama): ``(s, R, t)``."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    A0, B0 = A - ca, B - cb
    U, S, Vt = np.linalg.svd(B0.T @ A0)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / max((A0**2).sum(), 1e-300))
    return s, R, cb - s * R @ ca


def _grow(image, point, pixel, lens_of_image, sensor_of_image, eo, oriented, X, known, names, log):
    """One round of intersection and resection (in place); True when something was added."""
    progress = False
    # intersect every point seen by >= 2 oriented images that has no coordinates yet
    sel = oriented[image] & ~known[point]
    if np.any(sel):
        origins, dirs = [], []
        for m in np.flatnonzero(oriented):
            s = sel & (image == m)
            if not np.any(s):
                continue
            o, d = _world_rays(lens_of_image(m), sensor_of_image(m), pixel[s], eo[m, :3], eo[m, 3:])
            origins.append(o)
            dirs.append(d)
        Xi, ok = intersect(
            np.concatenate(origins),
            np.concatenate(dirs),
            np.concatenate(
                [point[sel & (image == m)] for m in np.flatnonzero(oriented) if np.any(sel & (image == m))]
            ),
            len(X),
        )
        new = ok & ~known
        if np.any(new):
            X[new] = Xi[new]
            known |= new
            progress = True
    # resect every image that sees >= 4 known points
    for m in np.flatnonzero(~oriented):
        s = (image == m) & known[point]
        if s.sum() >= MIN_RESECTION_POINTS:
            X0, opk = resect(lens_of_image(m), sensor_of_image(m), pixel[s], X[point[s]])
            eo[m] = np.r_[X0, opk]
            oriented[m] = True
            log.append(f"image {names[m]}: space resection from {int(s.sum())} points")
            progress = True
    return progress
