"""The statistics of the distortion study (docs/distortion.md): pure functions, each tested.

* :func:`proj_diff`: the fitted lens against the truth lens over a dense grid of rays, after
  the implied rotation between the two camera frames, over the sensor and over the
  observed region's convex hull, with its standard deviation predicted from the parameter
  covariance; compared at a working distance (:func:`truth_grid`: the truth's image of each
  grid ray's point there, as its truth files image it), since a real lens is not central;
* :func:`pattern_test`, :func:`pattern_p`: an F test of systematic residuals (cell means over
  a grid on the sensor and radial / tangential means in rings about the centre against zero,
  their scatter against the residuals' own scatter about them: robust to a common error of
  the a-priori σ), with the noise scale it measures;
* :func:`aic`, :func:`bic`: information criteria from the weighted cost vᵀPv;
* :func:`resect`, :func:`cv_folds`: the pieces of the cross-validation by images;
* :func:`max_abs_correlation`, :func:`insignificant_params`: from the camera covariance;
* :func:`verdict`: the study's adequacy rule, tied to the observation noise σ.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats

from facadebench.camera import LensModel, Sensor

__all__ = [
    "ProjDiff",
    "proj_diff",
    "GridTruth",
    "truth_grid",
    "truth_point_pixels",
    "sensor_grid",
    "pattern_p",
    "pattern_test",
    "pattern_p_against",
    "PatternTest",
    "aic",
    "bic",
    "cv_folds",
    "resect",
    "max_abs_correlation",
    "insignificant_params",
    "verdict",
    "T_MIN",
    "PATTERN_ALPHA",
    "PROJ_DIFF_FRACTION",
]

#: a free parameter with |t| below this is insignificant (about 95 % two-sided)
T_MIN = 2.0
#: the verdict's level of the pattern test
PATTERN_ALPHA = 0.01
#: the verdict's bound on proj_diff_rms_px, as a fraction of the observation noise σ
PROJ_DIFF_FRACTION = 0.5


def sensor_grid(sensor: Sensor, *, columns: int = 61) -> np.ndarray:
    """Pixels (n, 2) ``(col, row)`` of a regular grid over the whole sensor, corners included:
    ``columns`` across, rows in proportion to the aspect ratio."""
    rows = max(3, round(columns * sensor.height_px / sensor.width_px))
    g = np.meshgrid(np.linspace(0, sensor.width_px, columns), np.linspace(0, sensor.height_px, rows))
    return np.stack(g, -1).reshape(-1, 2)


def truth_point_pixels(truth: LensModel, p_cam_m: np.ndarray, *, sensor: Sensor) -> np.ndarray:
    """The truth's image (n, 2) px of camera-frame points ``p_cam_m`` (n, 3) m as an image set's
    ``truth/image_points.csv`` records it: a lens that images points through their own rays
    (a traced design's ``energy_centroid``: the energy centroid of the point's image over the
    real pupil) that way, any other (central) lens by its projection.  NaN where it cannot."""
    p = np.asarray(p_cam_m, float).reshape(-1, 3)
    centroid = getattr(truth, "energy_centroid", None)
    if centroid is not None:
        return centroid(p, sensor=sensor).pixel_px
    with np.errstate(all="ignore"):
        return truth.project(p, sensor=sensor, on_failure="nan")


@dataclass(frozen=True)
class GridTruth:
    """What :func:`proj_diff` compares a fitted lens with, on a :func:`sensor_grid`.

    ``grid_px`` (n, 2): the grid; ``points_m`` (n, 3) camera frame: the point at
    ``distance_m`` (m) along the truth's ray of each grid pixel (``unproject``, from the
    projection centre), the unit ray itself for ``distance_m`` inf (a direction); NaN where the
    truth has no ray; ``image_px`` (n, 2): the truth's image of each point
    (:func:`truth_point_pixels`; for a direction or a central truth, the grid pixel itself)."""

    grid_px: np.ndarray
    points_m: np.ndarray
    image_px: np.ndarray
    distance_m: float
    #: (n, 3) the truth's rays of the grid pixels as ``unproject`` gives them (the direction of
    #: each point: what a central model images it by); None: those of ``points_m``
    rays: np.ndarray | None = None


def truth_grid(
    truth: LensModel, *, sensor: Sensor, distance_m: float = math.inf, columns: int = 61
) -> GridTruth:
    """The :class:`GridTruth` of ``truth`` at ``distance_m`` (m; inf: directions, the truth's
    ``project``) on a :func:`sensor_grid` of ``columns``.  For a central lens the two agree (to
    rounding); for a traced design the image of a point depends on its distance (the entrance
    pupil moves with the field, and the centroid of the vignetted, defocused image moves with
    it: docs/lenses.md, "How central is each design")."""
    g = sensor_grid(sensor, columns=columns)
    rays = truth.unproject(g, sensor=sensor, on_failure="nan")
    if not math.isfinite(distance_m):
        return GridTruth(grid_px=g, points_m=rays, image_px=g.copy(), distance_m=math.inf, rays=rays)
    with np.errstate(all="ignore"):
        pts = rays / np.linalg.norm(rays, axis=1, keepdims=True) * float(distance_m)
    ok = np.all(np.isfinite(pts), axis=1)
    if getattr(truth, "energy_centroid", None) is None:
        # a central lens images the point as its direction: the grid pixel itself
        img = np.where(ok[:, None], g, np.nan)
    else:
        img = np.full_like(g, np.nan)
        img[ok] = truth_point_pixels(truth, pts[ok], sensor=sensor)
    return GridTruth(grid_px=g, points_m=pts, image_px=img, distance_m=float(distance_m), rays=rays)


@dataclass(frozen=True)
class ProjDiff:
    """The fitted projection minus the truth's on a grid of rays.

    ``pixels`` (n, 2): the grid (where the truth images each ray, or each point at
    ``distance_m``); ``diff_px`` (n, 2): fitted
    (after the implied rotation) − truth along (col, row), NaN where either lens cannot image the ray; ``rms_px`` / ``max_px``:
    of the vector lengths over the finite grid points; ``hull_*``: the same over the grid
    points inside the observations' convex hull (NaN without a hull); ``sigma_px``: the
    predicted standard deviation of the difference (the RMS over the grid of the per-point σ of
    the fitted projection from the parameter covariance, NaN without one), ``hull_sigma_px``
    the same inside the hull."""

    pixels: np.ndarray
    diff_px: np.ndarray
    rms_px: float
    max_px: float
    hull_rms_px: float
    hull_max_px: float
    sigma_px: float
    hull_sigma_px: float
    #: the implied rotation (rotation vector, rad) of the fitted camera frame against the truth's
    implied_rotation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the working distance compared at (m; inf: directions) and the compared points (n, 3)
    #: camera frame (m; unit rays at inf) of the grid
    distance_m: float = math.inf
    points_m: np.ndarray | None = None
    #: the regular grid (n, 2) px the rays were taken at (:func:`sensor_grid`; ``pixels`` where
    #: the truth images its rays' points elsewhere)
    grid_px: np.ndarray | None = None


def _inside_hull(points: np.ndarray, hull_of: np.ndarray) -> np.ndarray:
    from scipy.spatial import Delaunay, QhullError

    try:
        return Delaunay(hull_of).find_simplex(points) >= 0
    except (QhullError, ValueError):  # fewer than three points or all on a line: no hull
        return np.zeros(len(points), bool)


def _rms_max(d: np.ndarray) -> tuple[float, float]:
    n = np.hypot(d[:, 0], d[:, 1])
    n = n[np.isfinite(n)]
    if n.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean(n * n))), float(np.max(n))


def proj_diff(
    fitted: LensModel,
    truth: LensModel,
    *,
    sensor: Sensor,
    observed_px: np.ndarray | None = None,
    cov: np.ndarray | None = None,
    columns: int = 61,
    implied_rotation: bool = True,
    grid: GridTruth | None = None,
) -> ProjDiff:
    """Compare two lenses on the same object-space rays, after the implied rotation
    (docs/distortion.md, "Projection difference").

    The rays ``d`` are the truth's: ``truth.unproject`` of a :func:`sensor_grid` (``columns``
    across; any registry lens, a traced one included, projects and unprojects directions).
    ``grid``: compare at a working distance instead (:func:`truth_grid`): ``d`` the points at
    that distance along those rays, each against the truth's image of the point (a real lens
    is not central: the image of a point depends on its distance); None: the directions, each
    against its grid pixel (:func:`truth_grid` at infinity).
    A self-calibration trades the principal point against the exterior orientation's rotation
    (a shift of the one and a turn of the other image the object alike), so the fitted camera
    frame is the truth's turned by a small rotation ``R``: as mrcal's projection difference,
    ``R`` (``implied_rotation_rad``) is fitted by least squares over the grid points of the
    observed region (inside the convex hull of ``observed_px`` (m, 2); the whole grid without
    it) to align ``fitted.project(R d)`` with the truth's pixels
    (:func:`facadebench.camera.lens_fit.fit_rotation`), and ``diff_px`` is
    ``fitted.project(R d) − pixel`` (``implied_rotation=False``: ``R = I``).
    ``cov`` (P, P): the a-posteriori covariance of ``fitted``'s parameters (its
    :attr:`param_names` order, zero rows for fixed ones).  A parameter error δp moves the
    projection by ``J δp`` (J (2, P) per ray) and the fitted rotation by the least-squares
    ``δω = −(A_Hᵀ A_H)⁻¹ A_Hᵀ J_H δp`` (A (2, 3) the rotation Jacobian, H the region's
    points): the difference moves by ``J̃ δp`` with ``J̃ = J − A (A_Hᵀ A_H)⁻¹ A_Hᵀ J_H``, the
    Jacobian projected onto the complement of the rotation's directions; the per-point
    variance is ``tr(J̃ cov J̃ᵀ)``.
    """
    from facadebench.camera.lens_fit import fit_rotation, rotate

    if grid is None:
        grid = truth_grid(truth, sensor=sensor, columns=columns)
    g = np.asarray(grid.image_px, float)
    # the fitted lens is central: it images each point as its direction (the truth's ray)
    rays = np.asarray(grid.points_m if grid.rays is None else grid.rays, float)
    ok = np.all(np.isfinite(rays), axis=1) & np.all(np.isfinite(g), axis=1)
    gs = np.where(ok[:, None], g, grid.grid_px)  # where the truth cannot image: the grid, unused
    # the observed region: the grid pixels (the rays') inside the observations' hull
    inside = (
        _inside_hull(grid.grid_px, np.asarray(observed_px, float))
        if observed_px is not None
        else np.zeros(len(g), bool)
    )
    inside &= ok
    region = inside if (observed_px is not None and inside.any()) else np.ones(len(g), bool)
    w = np.zeros(3)
    if implied_rotation:
        fit_on = ok & region
        w, _ = fit_rotation(fitted, pixels=g[fit_on], rays=rays[fit_on], sensor=sensor)
    diff = np.full_like(g, np.nan)
    var = np.full(len(g), np.nan)
    with np.errstate(all="ignore"):
        rd = rotate(rays[ok], w)
        q = fitted.project(rd, sensor=sensor, on_failure="nan")
        diff[ok] = q - g[ok]
        if cov is not None:
            J = np.full((len(g), 2, len(fitted.param_names)), np.nan)
            _, _, J[ok] = fitted.reprojection_jacobians(g[ok], rd, sensor=sensor)
            if implied_rotation:
                _, A = fit_rotation(fitted, pixels=g[ok], rays=rd, sensor=sensor, iterations=0)
                Af = np.full((len(g), 2, 3), np.nan)
                Af[ok] = A
                h = ok & region & np.all(np.isfinite(Af), axis=(1, 2)) & np.all(np.isfinite(J), axis=(1, 2))
                if np.count_nonzero(h) >= 2:
                    AH, JH = Af[h].reshape(-1, 3), J[h].reshape(-1, J.shape[2])
                    M = np.linalg.lstsq(AH, JH, rcond=None)[0]  # (3, P)
                    J = J - np.einsum("nik,kp->nip", Af, M)
            var = np.einsum("nip,pq,niq->n", J, np.asarray(cov, float), J)
    rms, mx = _rms_max(diff)
    hrms, hmx = _rms_max(diff[inside])

    def sig(mask):
        v = var[mask]
        v = v[np.isfinite(v)]
        return float(np.sqrt(np.mean(v))) if v.size else math.nan

    return ProjDiff(
        pixels=gs,
        diff_px=diff,
        rms_px=rms,
        max_px=mx,
        hull_rms_px=hrms,
        hull_max_px=hmx,
        sigma_px=sig(np.ones(len(g), bool)),
        hull_sigma_px=sig(inside),
        implied_rotation_rad=tuple(float(v) for v in w),
        distance_m=float(grid.distance_m),
        points_m=rays,
        grid_px=np.asarray(grid.grid_px, float),
    )


def _design(pixels: np.ndarray, *, sensor: Sensor, grid: tuple[int, int], rings: int) -> list[np.ndarray]:
    """Rows of the linear map from the stacked residuals (col_0, row_0, col_1, ...) to the
    statistics whose means the pattern test checks: per sensor grid cell the sum of the col
    and of the row residuals; per ring about the centre the sum of the radial and of the
    tangential components."""
    n = len(pixels)
    nx, ny = grid
    cx = np.clip((pixels[:, 0] / sensor.width_px * nx).astype(int), 0, nx - 1)
    cy = np.clip((pixels[:, 1] / sensor.height_px * ny).astype(int), 0, ny - 1)
    cell = cx * ny + cy
    rows: list[np.ndarray] = []
    for c in np.unique(cell):
        m = cell == c
        for comp in (0, 1):
            r = np.zeros(2 * n)
            r[2 * np.flatnonzero(m) + comp] = 1.0
            rows.append(r)
    d = pixels - [0.5 * sensor.width_px, 0.5 * sensor.height_px]
    rad = np.hypot(d[:, 0], d[:, 1])
    half_diag = 0.5 * math.hypot(sensor.width_px, sensor.height_px)
    ring = np.clip((rad / half_diag * rings).astype(int), 0, rings - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(rad[:, None] > 0, d / rad[:, None], 0.0)
    for k in np.unique(ring):
        m = np.flatnonzero(ring == k)
        for dirs in (u, np.stack([-u[:, 1], u[:, 0]], 1)):  # radial, tangential
            r = np.zeros(2 * n)
            r[2 * m] = dirs[m, 0]
            r[2 * m + 1] = dirs[m, 1]
            rows.append(r)
    return rows


@dataclass(frozen=True)
class PatternTest:
    """The residual-pattern test of :func:`pattern_test`.

    ``p``: the F test's p-value (the verdict's ``pattern_p``); ``p_apriori``: the χ² test of the
    same statistic with the a-priori σ taken as exact (over-rejects when every σ is too small
    by a common factor); ``statistic`` = zᵀ cov(z)⁺ z (χ² units of the a-priori σ), ``rank`` its
    degrees of freedom; ``within`` the whitened residuals' sum of squares orthogonal to the
    cell statistics, ``dof`` its degrees of freedom; ``noise_scale`` = √(within / dof): the
    residuals' own scatter in units of their a-priori σ, a misfit's cell means left out."""

    p: float
    p_apriori: float
    statistic: float
    rank: int
    within: float
    dof: int
    noise_scale: float


def pattern_test(
    pixels: np.ndarray,
    residuals_px: np.ndarray,
    sigma_px: np.ndarray,
    *,
    sensor: Sensor,
    grid: tuple[int, int] = (6, 4),
    rings: int = 5,
) -> PatternTest:
    """The test of the hypothesis "no systematic residual pattern" (:func:`pattern_p_against`
    tests the same statistic against a noise scale measured elsewhere).

    ``pixels`` (n, 2): where the residuals were observed (col, row); ``residuals_px`` (n, 2);
    ``sigma_px`` (scalar, (n,) or (n, 2)): each residual's standard deviation under the
    hypothesis up to one common factor (for adjustment residuals: the observation σ ×
    √redundancy).  The statistics are the cell sums of the residuals over a ``grid``
    (columns, rows) of cells on the sensor (col and row components) and over ``rings`` rings
    about the sensor centre (radial and tangential components): ``z = B v``.  With ``y = v / σ``
    the whitened residuals and ``A = B diag(σ)``, ``T = zᵀ cov(z)⁺ z = |P y|²`` (``P`` the
    projection onto the row space of ``A``) and ``W = |y|² − T = |(I − P) y|²`` are
    independent, ``k² χ²(rank)`` and ``k² χ²(2n − rank)`` for independent Gaussian residuals of
    standard deviation ``k σ``, whatever ``k``: ``F = (T / rank) / (W / (2n − rank))`` is
    ``F(rank, 2n − rank)`` — every cell mean against zero with a standard error from the
    residuals' own scatter about the cell means, combined in one test (a one-way analysis of
    variance of the whitened residuals).  NaN fields when nothing is observed."""
    pixels = np.asarray(pixels, float).reshape(-1, 2)
    v = np.asarray(residuals_px, float).reshape(-1, 2)
    s = np.asarray(sigma_px, float)
    s = np.broadcast_to(s[:, None] if s.ndim == 1 else s, v.shape)
    ok = np.all(np.isfinite(v), 1) & np.all(np.isfinite(s), 1) & np.all(s > 0, 1)
    pixels, v, s = pixels[ok], v[ok], s[ok]
    nan = PatternTest(math.nan, math.nan, math.nan, 0, math.nan, 0, math.nan)
    if len(v) == 0:
        return nan
    B = np.array(_design(pixels, sensor=sensor, grid=grid, rings=rings))
    z = B @ v.reshape(-1)
    C = (B * (s.reshape(-1) ** 2)) @ B.T
    w, U = np.linalg.eigh(C)
    keep = w > w.max() * 1e-10
    y = (U[:, keep].T @ z) / np.sqrt(w[keep])
    rank = int(keep.sum())
    t = float(y @ y)
    total = float(np.sum((v / s) ** 2))
    dof = v.size - rank
    within = max(total - t, 0.0)
    if dof <= 0 or within <= 0:
        return dataclasses.replace(nan, p_apriori=float(scipy.stats.chi2.sf(t, rank)), statistic=t, rank=rank)
    f = (t / rank) / (within / dof)
    return PatternTest(
        p=float(scipy.stats.f.sf(f, rank, dof)),
        p_apriori=float(scipy.stats.chi2.sf(t, rank)),
        statistic=t,
        rank=rank,
        within=within,
        dof=dof,
        noise_scale=math.sqrt(within / dof),
    )


def pattern_p_against(statistic: float, rank: int, *, noise_scale: float, noise_dof: float) -> float:
    """P-value of a residual-pattern statistic ``T`` (:attr:`PatternTest.statistic`, χ² units of
    the a-priori σ, ``rank`` degrees of freedom) against a noise scale ``k`` measured elsewhere
    with ``noise_dof`` degrees of freedom (``k²`` a χ²(dof)/dof estimate, e.g. σ0² of another
    adjustment of the same observations): ``(T / rank) / k² ~ F(rank, dof)``; with
    ``noise_dof`` inf the χ²(rank) test of ``T / k²``.  NaN for a NaN statistic or scale."""
    if not (math.isfinite(statistic) and math.isfinite(noise_scale) and noise_scale > 0 and rank > 0):
        return math.nan
    if math.isinf(noise_dof):
        return float(scipy.stats.chi2.sf(statistic / noise_scale**2, rank))
    return float(scipy.stats.f.sf((statistic / rank) / noise_scale**2, rank, noise_dof))


def pattern_p(
    pixels: np.ndarray,
    residuals_px: np.ndarray,
    sigma_px: np.ndarray,
    *,
    sensor: Sensor,
    grid: tuple[int, int] = (6, 4),
    rings: int = 5,
) -> float:
    """P-value of the hypothesis "no systematic residual pattern": :func:`pattern_test`'s F
    test (same arguments; ``sigma_px`` up to a common factor)."""
    return pattern_test(pixels, residuals_px, sigma_px, sensor=sensor, grid=grid, rings=rings).p


def aic(weighted_cost: float, n_params: int) -> float:
    """Akaike's criterion ``vᵀPv + 2 k`` (``weighted_cost`` = vᵀPv, the −2 log-likelihood up to
    a constant with the observation σ given); only differences between models fitted to the
    same observations mean anything."""
    return float(weighted_cost) + 2.0 * n_params


def bic(weighted_cost: float, n_params: int, n_observations: int) -> float:
    """Schwarz's criterion ``vᵀPv + k ln n`` (``n_observations``: the observation equations)."""
    return float(weighted_cost) + n_params * math.log(max(int(n_observations), 1))


def cv_folds(names: Sequence[str], k: int) -> list[tuple[str, ...]]:
    """``k`` folds of the image names (``min(k, len(names))``, none empty): image ``i`` in fold
    ``i mod k``, so a fold holds images spread over the network (rolled, near and far alike
    when the names come in the network's order)."""
    k = max(1, min(int(k), len(names)))
    return [tuple(names[i] for i in range(f, len(names), k)) for f in range(k)]


def resect(
    lens: LensModel,
    *,
    sensor: Sensor,
    xyz_m: np.ndarray,
    pixels_px: np.ndarray,
    start_eo: np.ndarray,
) -> np.ndarray:
    """The exterior orientation (6,) ``X0, Y0, Z0`` (m), ``ω, φ, κ`` (rad) of one image from
    object points ``xyz_m`` (n, 3) imaged at ``pixels_px`` (n, 2) through the fixed ``lens``:
    least squares on the reprojection error (px), from ``start_eo`` (6,).  NaN (6,) with fewer
    than three points."""
    from scipy.optimize import least_squares

    from facadebench.scenes import frames

    xyz = np.asarray(xyz_m, float)
    pix = np.asarray(pixels_px, float)
    if len(xyz) < 3:
        return np.full(6, np.nan)

    def res(e):
        p = frames.camera_from_world(xyz, X0=e[:3], R_wc=frames.rotation_from_opk(*e[3:]))
        with np.errstate(all="ignore"):
            r = lens.project(p, sensor=sensor, on_failure="nan") - pix
        return np.nan_to_num(r, nan=1e4).reshape(-1)

    sol = least_squares(res, np.asarray(start_eo, float), method="lm", xtol=1e-12, ftol=1e-12)
    return sol.x


def max_abs_correlation(cov: np.ndarray) -> float:
    """The largest |correlation| between two different free parameters of a covariance
    (P, P) (fixed parameters: zero variance, left out); NaN with fewer than two free."""
    C = np.asarray(cov, float)
    d = np.diag(C)
    free = np.flatnonzero(d > 0)
    if len(free) < 2:
        return math.nan
    s = np.sqrt(d[free])
    R = C[np.ix_(free, free)] / s[:, None] / s[None, :]
    np.fill_diagonal(R, 0.0)
    return float(np.max(np.abs(R)))


def insignificant_params(
    names: Sequence[str],
    estimate: np.ndarray,
    nominal: np.ndarray,
    sigma: np.ndarray,
    *,
    t_min: float = T_MIN,
) -> tuple[str, ...]:
    """The free parameters (σ > 0) whose ``t = |estimate − nominal| / σ`` (σ a-posteriori;
    the nominal is the printed prior: 0 for every distortion term) is below ``t_min``: the
    images do not show them to differ from their nominal value."""
    out = []
    for n, e, m, s in zip(names, estimate, nominal, sigma):
        if s > 0 and abs(e - m) / s < t_min:
            out.append(n)
    return tuple(out)


def verdict(
    *,
    pattern_p: float,
    proj_diff_rms_px: float,
    proj_diff_sigma_px: float,
    fit_floor_rms_px: float,
    sigma_px: float,
    noncentral_floor_rms_px: float = math.nan,
    alpha: float = PATTERN_ALPHA,
    fraction: float = PROJ_DIFF_FRACTION,
) -> str:
    """The study's rule: ``"adequate"`` when (``sigma_px``: the observation noise σ, px; the
    study passes the measured noise, the detector's σ × :attr:`PatternTest.noise_scale`)

    1. the residuals show no systematic pattern at level ``alpha`` (``pattern_p ≥ alpha``),
    2. the model can follow the truth lens to within ``fraction`` of the observation noise σ
       (its noise-free best, ``fit_floor_rms_px < fraction · sigma_px``), and
    3. the fitted lens differs from the truth's by no more than the noise explains:
       ``proj_diff_rms_px ≤ max(fraction · sigma_px, 2 · proj_diff_sigma_px)`` (below half the
       noise σ, or within twice the difference's σ predicted from the parameter covariance,
       which a weak network makes larger than the noise);
    4. the truth is central at this noise: ``noncentral_floor_rms_px`` (the truth's: the
       smallest among its fits of the candidate and every orientation fitted to the network's
       noise-free truth image points; NaN: not measured, no condition) is below
       ``fraction · sigma_px`` — else no central model can follow the truth's images of the
       network's points at their several distances, and the reason says so with its size;

    else ``"inadequate: "`` and each reason that failed."""
    why = []
    if not (pattern_p >= alpha):
        why.append(f"systematic residual pattern (pattern_p {pattern_p:.2g} < {alpha:g})")
    if not (fit_floor_rms_px < fraction * sigma_px):
        why.append(
            f"cannot follow the lens (noise-free best {fit_floor_rms_px:.3g} px ≥ {fraction:g} σ = "
            f"{fraction * sigma_px:.3g} px)"
        )
    bound = (
        max(fraction * sigma_px, 2.0 * proj_diff_sigma_px)
        if math.isfinite(proj_diff_sigma_px)
        else fraction * sigma_px
    )
    if not (proj_diff_rms_px <= bound):
        why.append(
            f"projection differs from the truth by {proj_diff_rms_px:.3g} px RMS (> {bound:.3g} px: "
            f"max of {fraction:g} σ and twice its predicted σ {proj_diff_sigma_px:.3g} px)"
        )
    if math.isfinite(noncentral_floor_rms_px) and not (noncentral_floor_rms_px < fraction * sigma_px):
        why.append(
            f"the truth is not central at this noise (no central model follows its images at the "
            f"network's distances: best {noncentral_floor_rms_px:.3g} px RMS on the noise-free truth image "
            f"points ≥ {fraction:g} σ = {fraction * sigma_px:.3g} px)"
        )
    return "adequate" if not why else "inadequate: " + "; ".join(why)
