"""How well each parametric lens model can ever follow a real lens design (docs/lenses.md).

:func:`lens_report` traces the design (object at infinity, the film at the paraxial focus, the
optical axis at the sensor centre) and fits every registered *adjustable* lens model, once per
self-calibration preset of it (and ``none``: the printed focal length alone), to the chief rays
of a dense grid of pixels over the sensor, by least squares on the reprojection error
(noise-free: the remaining error is the best the model can do on that lens).
``facadebench lens`` (:mod:`facadebench.study.lens`) prints and writes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .base import LensModel, Sensor
from .optics import Design, OpticsError
from .registry import LENS_MODELS
from .traced import TracedLens

__all__ = [
    "LensFitRow",
    "LensReport",
    "NominalFit",
    "lens_report",
    "fit_model",
    "fit_continued",
    "fit_rotation",
    "rotate",
    "fit_nominal",
    "covering_focal_mm",
    "relative_illumination",
    "GRID_COLUMNS",
]

#: The pixel grid the models are fitted on: this many columns (rows in proportion), corners included.
GRID_COLUMNS = 61


@dataclass(frozen=True)
class LensFitRow:
    """One model and preset fitted to a lens: ``n_params`` free parameters, the RMS and maximum
    remaining reprojection error (px) over the grid."""

    model: str
    ap: str
    n_params: int
    rms_px: float
    max_px: float


@dataclass(frozen=True)
class LensReport:
    """What ``facadebench lens`` prints and writes: the design's figures (mm), the distortion
    table ``field_deg`` / ``distortion_percent`` (chief ray, film at the paraxial focus), the
    sensor's ``corner_field_deg`` (NaN: the corners lie beyond the lens's coverage), the fits
    (:class:`LensFitRow`) over ``n_fitted`` of the ``n_grid`` grid pixels (the others beyond the coverage),
    the relative illumination ``illumination`` (against ``field_deg``) and the grid (pixels
    (n, 2), their traced and pinhole images) for the displacement plot."""

    design: Design
    sensor: Sensor
    efl_mm: float
    bfd_mm: float
    max_field_deg: float
    corner_field_deg: float
    field_deg: np.ndarray
    distortion_percent: np.ndarray
    illumination: np.ndarray
    fits: tuple[LensFitRow, ...]
    n_grid: int
    n_fitted: int
    grid_px: np.ndarray = field(repr=False)
    pinhole_px: np.ndarray = field(repr=False)

    def figures(self) -> dict[str, object]:
        """``lens.json``'s content."""
        d = self.design
        return {
            "design": d.name,
            "source": d.source,
            "efl_mm": self.efl_mm,
            "bfd_mm": self.bfd_mm,
            "f_number": float(d.f_number()),
            "entrance_pupil_z_mm": float(d.entrance_pupil_z_mm),
            "entrance_pupil_diameter_mm": float(d.entrance_pupil_diameter_mm),
            "exit_pupil_z_mm": float(d.exit_pupil_z_mm),
            "exit_pupil_diameter_mm": float(d.exit_pupil_diameter_mm),
            "max_field_deg": self.max_field_deg,
            "sensor": {
                "width_px": self.sensor.width_px,
                "height_px": self.sensor.height_px,
                "pixel_pitch_mm": self.sensor.pixel_pitch_mm,
                "corner_field_deg": self.corner_field_deg if math.isfinite(self.corner_field_deg) else None,
                "grid_pixels": self.n_grid,
                "fitted_pixels": self.n_fitted,
            },
            "distortion": [
                {"field_deg": float(a), "distortion_percent": float(p), "relative_illumination": float(i)}
                for a, p, i in zip(self.field_deg, self.distortion_percent, self.illumination)
            ],
        }


def _passing_area(design: Design, s: float, c: float, cx: float, cy: float, hx: float, hy: float, n: int):
    """Beam area (mm², in the entrance pupil plane) of direction (0, s, c) that passes, from an
    n x n grid over the rectangle centred (cx, cy) with half sides (hx, hy); and the bounding
    box (x0, x1, y0, y1) of the passing grid points (None if none)."""
    ux = cx + ((np.arange(n) + 0.5) / n * 2 - 1) * hx
    uy = cy + ((np.arange(n) + 0.5) / n * 2 - 1) * hy
    gx, gy = (a.ravel() for a in np.meshgrid(ux, uy))
    z = design.entrance_pupil_z_mm + 0 * gx
    alive = np.asarray(design.trace(gx, gy, z, 0 * gx, s + 0 * gx, c + 0 * gx)[6])
    if not alive.any():
        return 0.0, None
    cell = (2 * hx / n) * (2 * hy / n)
    box = (gx[alive].min(), gx[alive].max(), gy[alive].min(), gy[alive].max())
    return np.count_nonzero(alive) * cell, box


def relative_illumination(design: Design, theta_deg: np.ndarray, *, samples: int = 96) -> np.ndarray:
    """Relative illumination (1 on the axis) at the field angles ``theta_deg`` (m,), object at
    infinity, film at the paraxial focus: the beam area that passes every clear aperture
    (found in the entrance pupil plane around the chief ray's aim point by a coarse grid, then
    counted on a ``samples``² grid over the passing region's bounding box; off axis the real
    pupil moves and grows, in a fisheye by many pupil diameters), projected across the beam
    (× cos θ), times the image-side area factor ``sin θ f² / (h dh/dθ)`` of the real chief ray
    height ``h(θ)`` (``cos⁴ θ`` for a distortion-free lens with an unvignetted pupil)."""
    theta = np.radians(np.asarray(theta_deg, float))
    r = 0.5 * design.entrance_pupil_diameter_mm
    film = design.length_mm + design.bfd_mm
    sin_tab, aim_tab = design.chief_aim_table
    out = np.empty(len(theta))
    area0 = None
    for k, t in enumerate(theta):
        s, c = math.sin(t), math.cos(t)
        aim = float(np.interp(s, sin_tab, aim_tab))
        half = 4 * r + abs(aim)
        _, box = _passing_area(design, s, c, 0.0, aim, half, half, 64)
        area = 0.0
        if box is not None:
            pad = 2 * half / 64
            x0, x1, y0, y1 = box[0] - pad, box[1] + pad, box[2] - pad, box[3] + pad
            area, _ = _passing_area(
                design, s, c, 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (x1 - x0), 0.5 * (y1 - y0), samples
            )
        area *= c
        if area0 is None:
            area0 = area
        if t == 0:
            factor = 1.0
        else:
            dt = 1e-5
            h = design.chief_ray_film_height(
                np.sin([t - dt, t, t + dt]), np.cos([t - dt, t, t + dt]), film_z_mm=film
            ).height_mm
            dh = (h[2] - h[0]) / (2 * dt)
            factor = s * design.efl_mm**2 / (h[1] * dh) if np.all(np.isfinite(h)) else 0.0
        out[k] = area / area0 * factor
    return out


def covering_focal_mm(
    design: Design, sensor: Sensor, *, focal_mm: float | None = None, margin: float
) -> float | None:
    """The focal length (mm) that scales ``design`` so its image circle (the traced lens's
    coverage, centred axis) reaches ``margin`` times the sensor's farthest corner; None where
    the design at ``focal_mm`` (None: as designed) covers the corners as it is."""
    lens = TracedLens.from_settings(design, focal_mm=focal_mm)
    corners = sensor.photo_from_pixel(sensor.corner_pixels())
    need = float(np.max(np.hypot(corners[:, 0], corners[:, 1])))
    if need <= lens.coverage_mm:
        return None
    return lens.focal_mm(sensor) * need / lens.coverage_mm * margin


def _grid(sensor: Sensor) -> np.ndarray:
    rows = max(3, round(GRID_COLUMNS * sensor.height_px / sensor.width_px))
    g = np.meshgrid(np.linspace(0, sensor.width_px, GRID_COLUMNS), np.linspace(0, sensor.height_px, rows))
    return np.stack(g, -1).reshape(-1, 2)


def fit_model(
    model: str,
    groups: tuple[str, ...],
    *,
    pixels: np.ndarray,
    rays: np.ndarray,
    sensor: Sensor,
    focal_mm: float,
    start: LensModel | None = None,
) -> tuple[LensModel, np.ndarray]:
    """Least-squares fit of the lens model ``model`` with the parameter ``groups`` (group or
    parameter names) free to the
    chief rays ``rays`` (n, 3) (camera frame) imaged at ``pixels`` (n, 2).  The other
    parameters stay at ``start`` (a lens of this model, e.g. the fit of a smaller preset), or
    else at the printed prior of ``focal_mm`` (principal point at the image centre, no
    distortion).  Returns the lens and its reprojection errors (n, 2) px (NaN where it cannot
    project)."""
    from scipy.optimize import least_squares

    cls = LENS_MODELS[model]
    # start: this model's own pinhole of the printed prior (a prior may be of another model):
    # the required parameters fitted to the prior's distortion-free image
    if start is not None:
        x = start.to_vector()
        req = []
    else:
        x = np.zeros(len(cls.param_names))
        for i, n in enumerate(cls.param_names):
            if n in cls.positive_params:
                x[i] = 1.0
        target = cls.printed_prior(focal_mm, sensor).project_pinhole(rays, sensor=sensor)
        req = [cls.param_names.index(n) for n in cls.required_params]

    def fun(v, free, goal):
        full = x.copy()
        full[free] = v
        lens = cls.from_vector(full)
        r, _, J = lens.reprojection_jacobians(goal, rays, sensor=sensor)
        return r.reshape(-1), J[..., free].reshape(-1, len(free))

    def solve(free, goal):
        def res(v):
            r, _ = fun(v, free, goal)
            return np.nan_to_num(r, nan=1e6)

        def jac(v):
            _, J = fun(v, free, goal)
            return np.nan_to_num(J)

        sol = least_squares(
            res, x[free], jac=jac, method="lm", x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15
        )
        x[free] = sol.x

    if req:
        solve(req, target)
    free = _free_indices(cls, tuple(groups))
    if free:
        solve(free, pixels)
    lens = cls.from_vector(x)
    err = lens.project(rays, sensor=sensor, on_failure="nan") - pixels
    return lens, err


def rotate(rays: np.ndarray, rotvec_rad: np.ndarray) -> np.ndarray:
    """``rays`` (n, 3) rotated by the rotation vector ``rotvec_rad`` (3,) (axis × angle, rad;
    Rodrigues): ``R d`` with ``R = exp([ω]×)``, the same frame in and out."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(rotvec_rad, float)).apply(np.asarray(rays, float))


def fit_rotation(
    lens: LensModel,
    *,
    pixels: np.ndarray,
    rays: np.ndarray,
    sensor: Sensor,
    iterations: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """The rotation of the camera frame that best aligns ``lens``'s image of ``rays`` (n, 3)
    with ``pixels`` (n, 2): ``ω`` (3,) rad minimising ``Σ |lens.project(R(ω) d) − pixel|²`` (Gauss–
    Newton from 0; points the lens cannot image are left out).  The *implied rotation* of a
    projection difference (docs/distortion.md): a camera's principal point trades against its
    exterior orientation's rotation, so two lenses that differ by it image the object alike.
    Returns ``ω`` and the linearised rotation Jacobian ``A`` (n, 2, 3) px/rad of every ray at
    ``ω`` (NaN where the lens cannot image it)."""
    d = np.asarray(rays, float)
    g = np.asarray(pixels, float)
    w = np.zeros(3)

    def lin(w):
        rd = rotate(d, w)
        with np.errstate(all="ignore"):
            r, J_p, _ = lens.reprojection_jacobians(g, rd, sensor=sensor)
        # left perturbation R ← exp([δ]×) R: δ(R d) = δ × (R d) = −[R d]× δ
        skew = np.zeros((len(d), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rd[:, 2], rd[:, 1], -rd[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = rd[:, 2], -rd[:, 1], rd[:, 0]
        return r, -np.einsum("nij,njk->nik", J_p, skew)

    for _ in range(iterations):
        r, A = lin(w)
        ok = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(A), axis=(1, 2))
        if np.count_nonzero(ok) < 2:
            return np.zeros(3), np.full((len(d), 2, 3), np.nan)
        step = np.linalg.lstsq(A[ok].reshape(-1, 3), -r[ok].reshape(-1), rcond=None)[0]
        w = w + step
        if np.max(np.abs(step)) < 1e-14:
            break
    _, A = lin(w)
    return w, A


def _continuation(cls, groups: tuple[str, ...]) -> list[tuple[str, ...]]:
    """The steps of :func:`fit_continued`: the model's presets (in their order) whose free
    parameters all are free in ``groups``, then ``groups`` itself where it is none of them."""

    def free(gs):
        names = [g for g in gs if g in cls.param_names]
        return set(cls.group_indices(*[g for g in gs if g not in names])) | {
            cls.param_names.index(n) for n in names
        }

    target = free(groups)
    steps = [tuple(gr) for gr in cls.ap_presets.values() if free(gr) <= target]
    if not steps or free(steps[-1]) != target:
        steps.append(tuple(groups))
    return steps


def fit_continued(
    model: str,
    groups: tuple[str, ...],
    *,
    pixels: np.ndarray,
    rays: np.ndarray,
    sensor: Sensor,
    focal_mm: float,
    rotation: bool = False,
) -> tuple[LensModel, np.ndarray]:
    """The noise-free best fit of ``model`` with ``groups`` free (:func:`fit_model`'s arguments),
    by continuation: the printed prior's pinhole first (preset ``none``), then each preset of
    the model whose free parameters are all among ``groups`` (in the model's order), each
    started from the previous fit, then ``groups`` itself: what ``facadebench lens`` fits
    (:func:`lens_report`), so a preset's result is that preset's lens_fit.csv row.  (A direct
    fit of rational or fisheye terms from the prior can stall in a local minimum.)
    ``rotation``: the camera frame may rotate as well (fitted jointly with the lens's free
    parameters, :func:`_fit_with_rotation`: the implied-rotation freedom of the study's
    projection difference).  Returns
    the lens and its reprojection errors (n, 2) px (of the rotated rays with ``rotation``)."""
    cls = LENS_MODELS[model]
    d = np.asarray(rays, float)
    fitted, err = fit_model(model, (), pixels=pixels, rays=d, sensor=sensor, focal_mm=focal_mm)
    for step in _continuation(cls, tuple(groups)):
        fitted, err = fit_model(
            model, step, pixels=pixels, rays=d, sensor=sensor, focal_mm=focal_mm, start=fitted
        )
    if rotation:
        fitted, err = _fit_with_rotation(
            fitted, _free_indices(cls, tuple(groups)), pixels=pixels, rays=d, sensor=sensor
        )
    return fitted, err


def _free_indices(cls, groups: tuple[str, ...]) -> list[int]:
    """The parameter indices ``groups`` (group or parameter names) free, sorted."""
    names = [g for g in groups if g in cls.param_names]  # a parameter name frees that parameter
    return sorted(
        set(cls.group_indices(*[g for g in groups if g not in names]))
        | {cls.param_names.index(n) for n in names}
    )


def _fit_with_rotation(
    lens: LensModel,
    free: list[int],
    *,
    pixels: np.ndarray,
    rays: np.ndarray,
    sensor: Sensor,
    iterations: int = 50,
) -> tuple[LensModel, np.ndarray]:
    """The lens's ``free`` parameters and a rotation ``R`` of the rays fitted jointly, from
    ``lens`` and ``R = I``: least squares on ``lens.project(R d) − pixel`` (Gauss–Newton on the
    parameters and a left perturbation of ``R``, step halving; a principal point and a rotation
    are nearly degenerate, which an alternation of the two would crawl along).  Returns the
    lens and its errors (n, 2) px on the rotated rays."""
    cls = type(lens)
    g = np.asarray(pixels, float)
    d = np.asarray(rays, float)
    x = lens.to_vector().astype(float)
    w = np.zeros(3)

    def residual(x, w):
        with np.errstate(all="ignore"):
            r = cls.from_vector(x).project(rotate(d, w), sensor=sensor, on_failure="nan") - g
        return r

    def cost(r):
        return float(np.sum(np.nan_to_num(r, nan=1e6) ** 2))

    c0 = cost(residual(x, w))
    for _ in range(iterations):
        cur = cls.from_vector(x)
        wn, A = fit_rotation(cur, pixels=g, rays=rotate(d, w), sensor=sensor, iterations=0)
        with np.errstate(all="ignore"):
            r, _, J = cur.reprojection_jacobians(g, rotate(d, w), sensor=sensor)
        ok = (
            np.all(np.isfinite(r), axis=1)
            & np.all(np.isfinite(A), axis=(1, 2))
            & np.all(np.isfinite(J), axis=(1, 2))
        )
        M = np.concatenate([J[ok][..., free], A[ok]], axis=2).reshape(-1, len(free) + 3)
        scale = np.linalg.norm(M, axis=0)
        scale[scale == 0] = 1.0
        step = np.linalg.lstsq(M / scale, -r[ok].reshape(-1), rcond=None)[0] / scale
        t = 1.0
        for _ in range(12):
            x1 = x.copy()
            x1[free] += t * step[: len(free)]
            w1 = _compose(t * step[len(free) :], w)
            c1 = cost(residual(x1, w1))
            if c1 < c0:
                break
            t *= 0.5
        else:
            break
        done = c0 - c1 <= 1e-14 * max(c0, 1e-300)
        x, w, c0 = x1, w1, c1
        if done:
            break
    return cls.from_vector(x), residual(x, w)


def _compose(dw: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The rotation vector of ``R(dw) R(w)``."""
    from scipy.spatial.transform import Rotation

    return (Rotation.from_rotvec(dw) * Rotation.from_rotvec(w)).as_rotvec()


def _fit_presets(name: str, *, pixels: np.ndarray, rays: np.ndarray, sensor: Sensor, focal_mm: float):
    """Yield ``(LensFitRow, lens)`` of the model ``name`` fitted to ``rays`` imaged at ``pixels``,
    once per preset (``none`` first), each preset starting from the previous one's fit (a
    model's presets free more and more)."""
    cls = LENS_MODELS[name]
    presets = {"none": (), **{p: tuple(gr) for p, gr in cls.ap_presets.items()}}
    fitted = None
    for preset, groups in presets.items():
        fitted, err = fit_model(
            name, groups, pixels=pixels, rays=rays, sensor=sensor, focal_mm=focal_mm, start=fitted
        )
        e = np.hypot(err[:, 0], err[:, 1])
        n_free = len(cls.group_indices(*groups)) if groups else 0
        row = LensFitRow(
            model=name,
            ap=preset,
            n_params=n_free,
            rms_px=float(np.sqrt(np.mean(e**2))) if np.all(np.isfinite(e)) else math.nan,
            max_px=float(np.max(e)) if np.all(np.isfinite(e)) else math.nan,
        )
        yield row, fitted


@dataclass(frozen=True)
class NominalFit:
    """The parametric model fitted to a traced lens (:func:`fit_nominal`): ``lens`` (of model
    ``fit.model``), ``fit`` the preset fitted and its noise-free RMS and maximum error (px),
    over ``n_grid`` pixels."""

    lens: LensModel
    fit: LensFitRow
    n_grid: int

    def record(self) -> dict[str, object]:
        """``camera_nominal.json``'s ``fit`` and the manifest's ``truth.nominal_fit``."""
        return {
            "model": self.fit.model,
            "ap": self.fit.ap,
            "n_params": self.fit.n_params,
            "rms_px": self.fit.rms_px,
            "max_px": self.fit.max_px,
            "grid_pixels": self.n_grid,
        }


def fit_nominal(lens: TracedLens, sensor: Sensor, *, model: str | None = None) -> NominalFit:
    """The nominal camera of a traced lens: the adjustable lens model ``model`` (default the
    lens's ``nominal_model``) fitted, noise-free, to the lens's chief rays over the grid of
    pixels :func:`lens_report` uses (the lens's own film distance and principal point), preset
    by preset as there, keeping the preset with the most free parameters (the first of those):
    the best that model can follow the design.  With the film at the infinity focus and the
    axis at the sensor centre its error is ``facadebench lens``'s lens_fit.csv row.  Raises
    :class:`~facadebench.camera.optics.OpticsError` when the lens does not cover the sensor."""
    name = lens.nominal_model if model is None else model
    problem = lens.fold_over(sensor=sensor)
    if problem:
        raise OpticsError(problem)
    grid = _grid(sensor)
    rays = lens.unproject(grid, sensor=sensor)
    best = None
    for row, fitted in _fit_presets(name, pixels=grid, rays=rays, sensor=sensor, focal_mm=lens.design.efl_mm):
        if best is None or row.n_params > best[0].n_params:
            best = (row, fitted)
    return NominalFit(lens=best[1], fit=best[0], n_grid=len(grid))


def lens_report(design: Design, sensor: Sensor, *, field_step_deg: float = 5.0) -> LensReport:
    """The report of ``design`` on ``sensor`` (module docstring).  Pixels beyond the lens's
    coverage are left out of the fits (their number is not counted as error)."""
    lens = TracedLens.from_settings(design)
    max_field = design.max_field_deg()
    corner = sensor.half_diagonal_mm
    # the corner's field angle: the chief ray's film height reaches the half diagonal
    theta_tab, h_tab = np.radians(np.linspace(0, max_field, 2000)), None
    ray = design.chief_ray_film_height(np.sin(theta_tab), np.cos(theta_tab), film_z_mm=lens.film_z_mm)
    h_tab = np.where(ray.alive, ray.height_mm, np.nan)
    ok = np.isfinite(h_tab)
    corner_field = (
        float(np.degrees(np.interp(corner, h_tab[ok], theta_tab[ok])))
        if corner <= h_tab[ok].max()
        else math.nan
    )
    field_deg = np.arange(0.0, max_field + 1e-9, field_step_deg)
    with np.errstate(all="ignore"):
        dist = (
            np.concatenate([[0.0], 100.0 * design.distortion(field_deg[1:])]) if len(field_deg) > 1 else [0.0]
        )
    illum = relative_illumination(design, field_deg)

    grid = _grid(sensor)
    rays = lens.unproject(grid, sensor=sensor, on_failure="nan")
    inside = np.all(np.isfinite(rays), axis=-1)
    g, d = grid[inside], rays[inside]
    pinhole = lens.project_pinhole(rays, sensor=sensor)
    rows = []
    for name, cls in LENS_MODELS.items():
        if cls.adjustable:
            rows += [
                row for row, _ in _fit_presets(name, pixels=g, rays=d, sensor=sensor, focal_mm=design.efl_mm)
            ]
    return LensReport(
        design=design,
        sensor=sensor,
        efl_mm=float(design.efl_mm),
        bfd_mm=float(design.bfd_mm),
        max_field_deg=float(max_field),
        corner_field_deg=corner_field,
        field_deg=field_deg,
        distortion_percent=np.asarray(dist, float),
        illumination=illum,
        fits=tuple(rows),
        n_grid=len(grid),
        n_fitted=int(np.count_nonzero(inside)),
        grid_px=grid,
        pinhole_px=pinhole,
    )
