"""The traced-lens camera: a Python ``mi.Sensor`` that traces every sample through a lens design.

Plugin name ``facadebench_traced`` (registered per variant by :func:`render.variant.set_variant`),
the sensor of a truth-only traced lens (:mod:`facadebench.camera.traced`; the lens says so with
``sensor_plugin``, :func:`render.build.mitsuba_scene_dict` asks it).  Vignetting, defocus and
every aberration come from the design itself: no thin-lens settings apply.

Per sample (frames: docs/conventions.md, docs/lenses.md; lens frame z from the object to the
film, origin at the first vertex, mm):

1. ``position_sample`` of the crop window -> the full-film pixel ``(col, row)`` -> the photo
   frame ``(px, py)`` -> the film point ``(fx, fy, film_z_mm)`` in the lens frame: the photo
   frame mirrored through the axis, ``fx = -(px - offset_x)``, ``fy = -(py - offset_y)``.
2. A point on the plane of the rear vertex, uniform in the exit-pupil bounds of the film
   radius ``r = |(fx, fy)|`` (:func:`exit_pupil_bounds`: a box ``[x0, x1] x [y0, y1]`` for a
   film point on the +x axis, one per film-radius interval, gathered from a table, or the
   ellipse inscribed in it, moving with the film radius, where that holds every passing ray: a
   stopped-down lens's round exit pupil then wastes ~2 % of the samples, not the box's ~32 %),
   rotated to the film point's azimuth.  The unit sample maps to the ellipse by the concentric map (Shirley and Chiu; the
   sampler's 2-D stratification of the pupil sample carries over).
3. The ray from the film point toward it is traced backward through every surface
   (:meth:`Design.reversed`, :meth:`Design.trace_lean`: the rays of :meth:`Design.trace` in
   fewer kernel operations; Snell's law, rays outside a clear aperture, missing a sphere or
   totally reflected are lost and get weight 0).
4. A surviving ray leaves the front surface into object space: lens frame -> camera frame
   (``z_cam = z_lens - entrance_pupil_z_mm``) -> world (mm -> m, ``R_wc``, ``X0``).

Weight (pbrt-v4's ``RealisticCamera``): ``cos⁴θ · A / (d² · K)``, θ the angle of the film-side
ray to the axis, ``A`` the area of the sampled box (1/pdf), ``d`` the axial distance from the
film to the rear-vertex plane; ``K = π sin²θ_max`` is the projected solid angle of the on-axis
film point's passing cone (θ_max its real marginal ray), so an on-axis pixel of a uniform
scene of radiance L is L, as through the ``facadebench_lens`` sensor, and the relative
illumination off axis is the design's own (cos⁴, pupil distortion, mechanical vignetting).

The design's numbers are literals of the kernel and the pose's are ``dr.opaque`` values, so a
new station of the same lens reuses the compiled kernel; the bounds table is a device array.
The lens reaches the plugin through :func:`sensor_dict`'s key (a Mitsuba property holds no
Python object).  Not modelled: dispersion (one refractive index per glass), reflections
between surfaces (ghosts, flare), diffraction, a lost ray's light; ray differentials
(``has_differentials = False``, as the lens sensor).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import LensModel, Sensor
from facadebench.camera.optics import Design
from facadebench.scenes import frames

from . import sensor as lens_sensor
from . import variant as _variant  # noqa: F401  (configures libLLVM before drjit is imported)

__all__ = [
    "PLUGIN",
    "PupilBounds",
    "backward_trace",
    "exit_pupil_bounds",
    "film_radius_max_mm",
    "on_axis_projected_solid_angle",
    "register",
    "sample_exit_pupil",
    "sensor_dict",
]

PLUGIN = "facadebench_traced"

#: film-radius intervals of the exit-pupil bounds table
N_RADII = 64

_classes: dict[str, type] = {}
#: the lenses of the sensor dicts made, by key (the newest :data:`_KEEP`; a dict is loaded soon)
_lenses: dict[str, tuple[LensModel, PupilBounds]] = {}
_KEEP = 256
_keys = itertools.count()


@dataclasses.dataclass(frozen=True)
class PupilBounds:
    """Exit-pupil bounds of one lens over a range of film radii (:func:`exit_pupil_bounds`).

    ``x0, x1, y0, y1`` (n,) mm: the box, on the plane ``z = rear_z_mm`` (lens frame), that
    holds every passing ray's crossing for a film point on the +x axis at a radius in
    ``[i, i + 1) * r_step_mm``; an empty interval (no ray passes) has a box of zero area.
    ``ellipse`` (n,) bool: where True the sampled region is the ellipse inscribed in the box
    (it holds every passing ray of the interval), else the box itself.  ``dx_dr`` (n,): the
    region of an ellipse row moves along x with the film radius as the exit pupil does, by
    ``dx_dr · (r − i · r_step_mm)`` (the box is the region at the interval's start; 0 for a box
    row).
    ``solid_angle_sr``: ``K`` of the module docstring, the on-axis normalisation."""

    r_step_mm: float
    x0: np.ndarray
    x1: np.ndarray
    y0: np.ndarray
    y1: np.ndarray
    ellipse: np.ndarray
    dx_dr: np.ndarray
    rear_z_mm: float
    solid_angle_sr: float

    @property
    def area_mm2(self) -> np.ndarray:
        """(n,) area of each sampled region (box or inscribed ellipse), mm²."""
        return (self.x1 - self.x0) * (self.y1 - self.y0) * np.where(self.ellipse, 0.25 * math.pi, 1.0)

    def inside(self, r_mm: np.ndarray, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """Whether the points ``(x_mm, y_mm)`` of the rear-vertex plane (for a film point on the
        +x axis at radius ``r_mm``; arrays of one shape) lie in their interval's region."""
        i = np.minimum((np.asarray(r_mm) / self.r_step_mm).astype(int), len(self.x0) - 1)
        shift = self.dx_dr[i] * (np.asarray(r_mm) - i * self.r_step_mm)
        x0, x1, y0, y1 = self.x0[i] + shift, self.x1[i] + shift, self.y0[i], self.y1[i]
        box = (x_mm >= x0) & (x_mm <= x1) & (y_mm >= y0) & (y_mm <= y1)
        with np.errstate(all="ignore"):
            e = ((2 * x_mm - x0 - x1) / (x1 - x0)) ** 2 + ((2 * y_mm - y0 - y1) / (y1 - y0)) ** 2
        return box & (~self.ellipse[i] | (e <= 1.0))


def _backward(design: Design, film_z_mm: float, fx, fy, px, py):
    """Trace rays from film points ``(fx, fy, film_z_mm)`` toward ``(px, py)`` on the rear-vertex
    plane backward through ``design`` (lens frame, numpy or Dr.Jit components).  Returns the
    front-surface point and the object-side direction (lens frame) and ``alive``."""
    rev = design.reversed()
    length = design.length_mm
    dx, dy, dz = px - fx, py - fy, 0.0 * fx + (length - film_z_mm)
    inv = 1.0 / _sqrt(dx * dx + dy * dy + dz * dz)
    dx, dy, dz = dx * inv, dy * inv, dz * inv
    # the reversed design's frame: z_rev = L - z (a reflection; the axial symmetry keeps x, y);
    # the ray starts where it crosses the rear-vertex plane, z_rev = 0: (px, py)
    x, y, zr, ex, ey, ez, alive = rev.trace_lean(px, py, 0.0 * px, dx, dy, -dz)
    return x, y, length - zr, ex, ey, -ez, alive


def _sqrt(v):
    """Square root of numpy or Dr.Jit values (``** 0.5`` on Dr.Jit is ``exp2(0.5 log2 v)``: about
    100 kernel operations instead of one)."""
    if isinstance(v, (np.ndarray, np.generic, float, int)):
        return np.sqrt(v)
    import drjit as dr

    return dr.sqrt(v)


def backward_trace(lens: LensModel, fx: Any, fy: Any, px: Any, py: Any) -> tuple[Any, ...]:
    """Rays of a traced lens from film points ``(fx, fy)`` (lens frame, on the film plane
    ``lens.film_z_mm``) toward ``(px, py)`` on the rear-vertex plane, traced backward through
    the design: ``(x, y, z, dx, dy, dz, alive)``, the front-surface point (lens frame, mm) and
    the unit object-side direction (``dz < 0``).  numpy or Dr.Jit components."""
    return _backward(lens.design, float(lens.film_z_mm), fx, fy, px, py)


def on_axis_projected_solid_angle(design: Design, *, film_z_mm: float) -> float:
    """``K = π sin²θ_max`` (sr): the projected solid angle of the rays from the on-axis film
    point that pass every surface (θ_max by bisection on the film-side angle to 1e-12)."""
    lo, hi = 0.0, 0.5 * math.pi - 1e-9
    length = design.length_mm
    d_axial = film_z_mm - length

    def passes(theta):
        px = np.array([d_axial * math.tan(theta)])
        alive = _backward(design, film_z_mm, np.zeros(1), np.zeros(1), px, np.zeros(1))[6]
        return bool(np.asarray(alive)[0])

    if not passes(0.0):
        raise ValueError(f"{design.name or 'the lens'}: no ray passes on axis")
    # a coarse scan first: the passing cone is the first interval of angles from the axis
    scan = np.linspace(0.0, hi, 2000)
    with np.errstate(all="ignore"):
        px = d_axial * np.tan(scan)
        ok = np.asarray(_backward(design, film_z_mm, 0 * px, 0 * px, px, 0 * px)[6])
    k = int(np.argmin(ok)) if not ok.all() else len(ok) - 1
    lo, hi = float(scan[k - 1]), float(scan[k])
    with np.errstate(all="ignore"):
        while hi - lo > 1e-12:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if passes(mid) else (lo, mid)
    return math.pi * math.sin(lo) ** 2


def film_radius_max_mm(lens: LensModel, sensor: Sensor) -> float:
    """The largest film radius (mm from the optical axis) of the image: the farthest corner
    from the principal point ``sensor_offset_mm``."""
    ox, oy = lens.sensor_offset_mm
    hx, hy = 0.5 * sensor.width_px * sensor.pixel_pitch_mm, 0.5 * sensor.height_px * sensor.pixel_pitch_mm
    return float(max(math.hypot(sx * hx - ox, sy * hy - oy) for sx in (-1, 1) for sy in (-1, 1)))


def _passing_box(design, film_z_mm, radii, x0, x1, y0, y1, grid):
    """Bounding box of the passing grid points of ``[x0, x1] x [y0, y1]`` (rear-vertex plane)
    over film points ``(r, 0)``, r in ``radii``; None if none passes; the grid cell; and the
    passing points: three (m,) arrays, ``u``, ``v`` and the index of the radius."""
    u = x0 + (np.arange(grid) + 0.5) / grid * (x1 - x0)
    v = y0 + (np.arange(grid) + 0.5) / grid * (y1 - y0)
    U, V = np.meshgrid(u, v)
    U, V = U.ravel()[None, :], V.ravel()[None, :]
    R = np.asarray(radii, float)[:, None] + 0.0 * U
    with np.errstate(all="ignore"):
        alive = np.asarray(_backward(design, film_z_mm, R, 0.0 * R, U + 0.0 * R, V + 0.0 * R)[6])
    cell = ((x1 - x0) / grid, (y1 - y0) / grid)
    if not alive.any():
        return None, cell, None
    Ua, Va = np.broadcast_to(U, alive.shape)[alive], np.broadcast_to(V, alive.shape)[alive]
    Ka = np.broadcast_to(np.arange(len(R))[:, None], alive.shape)[alive]
    return (Ua.min(), Ua.max(), Va.min(), Va.max()), cell, (Ua, Va, Ka)


#: directions from the pupil's centre along which :func:`_pupil_ellipses` finds its rim
N_RIM = 64
#: relative margin of the pupil ellipse beyond the rim points it holds
RIM_MARGIN = 0.01


def _bisect_rim(design, film_z_mm, R, cu, cv, cx, cy, reach):
    """Distances from ``(cu, cv)`` (arrays like ``R``) along the unit directions ``(cx, cy)``
    to the rim of the passing region of film points ``(R, 0)``: the first failing distance, to
    ``reach`` × 2⁻²⁴ by bisection; and a mask of the rays whose centre passes and whose
    ``reach`` fails (where the bisection means anything)."""

    def passes(length):
        with np.errstate(all="ignore"):
            return np.asarray(_backward(design, film_z_mm, R, 0.0 * R, cu + length * cx, cv + length * cy)[6])

    valid = passes(np.zeros_like(R)) & ~passes(reach + 0.0 * R)
    lo, hi = np.zeros_like(R), reach + 0.0 * R
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        ok = passes(mid)
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return hi, valid


def _pupil_ellipses(design, film_z_mm, radii, boxes, points):
    """Per film-radius interval ``j`` the region ``(cu, cv, au, av, du)`` (rear-vertex plane,
    mm) that holds the passing rays of film points ``(r, 0)``, r in ``radii[j]`` ((m, k),
    ascending): the axis-aligned ellipse of semi-axes ``au, av`` about
    ``(cu + du (r − radii[j, 0]), cv)``, its centre moving with the film radius as the exit pupil
    does; (m, 5), a row of NaN where the region is not star-shaped about its centre as far as
    the bisection can tell.  The centre of each radius's region from its rim along ±u, ±v
    (bisection from the centre of ``boxes[j]``, (m, 4) ``u0, u1, v0, v1``), a straight line in
    r fitted through them; the rim along :data:`N_RIM` directions from each radius's centre;
    the semi-axes scaled to hold every rim point and every passing grid point of ``points[j]``
    (``u, v, radius index``, each about the line's centre at its radius), plus the line's
    largest misfit, widened by :data:`RIM_MARGIN`.  All intervals in one batch of traces."""
    radii = np.asarray(radii, float)
    boxes = np.asarray(boxes, float)
    m, k = radii.shape
    reach = (2.0 * np.hypot(boxes[:, 1] - boxes[:, 0], boxes[:, 3] - boxes[:, 2]) + 1e-9)[:, None, None]
    c0u = 0.5 * (boxes[:, 0] + boxes[:, 1])[:, None, None]
    c0v = 0.5 * (boxes[:, 2] + boxes[:, 3])[:, None, None]
    dirs_u = np.array([1.0, -1.0, 0.0, 0.0])[None, None, :]
    dirs_v = np.array([0.0, 0.0, 1.0, -1.0])[None, None, :]
    shape = (m, k, 4)
    R = np.broadcast_to(radii[:, :, None], shape)
    ext, ok = _bisect_rim(
        design,
        film_z_mm,
        R.ravel(),
        np.broadcast_to(c0u, shape).ravel(),
        np.broadcast_to(c0v, shape).ravel(),
        np.broadcast_to(dirs_u, shape).ravel(),
        np.broadcast_to(dirs_v, shape).ravel(),
        np.broadcast_to(reach, shape).ravel(),
    )
    ext, ok = ext.reshape(shape), ok.reshape(shape).all(axis=(1, 2))
    mid_u = c0u[:, :, 0] + 0.5 * (ext[:, :, 0] - ext[:, :, 1])  # (m, k)
    mid_v = c0v[:, :, 0] + 0.5 * (ext[:, :, 2] - ext[:, :, 3])
    x = radii - radii[:, :1]
    xm = x.mean(axis=1, keepdims=True)
    sxx = np.sum((x - xm) ** 2, axis=1, keepdims=True)
    du = np.sum((x - xm) * (mid_u - mid_u.mean(axis=1, keepdims=True)), axis=1, keepdims=True) / sxx
    cu = mid_u.mean(axis=1, keepdims=True) - du * xm
    cv = mid_v.mean(axis=1, keepdims=True)
    centre_u = cu + du * x  # (m, k)
    misfit = np.max(np.abs(mid_u - centre_u), axis=1)
    t = np.arange(N_RIM) * (2.0 * math.pi / N_RIM)
    shape = (m, k, N_RIM)
    cx, cy = np.cos(t)[None, None, :], np.sin(t)[None, None, :]
    hi, ok2 = _bisect_rim(
        design,
        film_z_mm,
        np.broadcast_to(radii[:, :, None], shape).ravel(),
        np.broadcast_to(centre_u[:, :, None], shape).ravel(),
        np.broadcast_to(cv[:, :, None], shape).ravel(),
        np.broadcast_to(cx, shape).ravel(),
        np.broadcast_to(cy, shape).ravel(),
        np.broadcast_to(reach, shape).ravel(),
    )
    hi = hi.reshape(shape)
    ok &= ok2.reshape(shape).all(axis=(1, 2))
    pu, pv = (hi * cx).reshape(m, -1), (hi * cy).reshape(m, -1)  # about each radius's centre
    hu, hv = np.abs(pu).max(axis=1), np.abs(pv).max(axis=1)
    ok &= (hu > 0) & (hv > 0)
    out = np.full((m, 5), np.nan)
    for j in np.flatnonzero(ok):
        gu, gv, gk = points[j]
        su = (pu[j] / hu[j]) ** 2 + (pv[j] / hv[j]) ** 2
        sg = ((gu - centre_u[j, gk]) / hu[j]) ** 2 + ((gv - cv[j, 0]) / hv[j]) ** 2
        scale = math.sqrt(max(float(su.max()), float(sg.max()), 1.0))
        au = (1.0 + RIM_MARGIN) * (scale * hu[j] + misfit[j])
        av = (1.0 + RIM_MARGIN) * scale * hv[j]
        out[j] = (cu[j, 0], cv[j, 0], au, av, du[j, 0])
    return out


@functools.lru_cache(maxsize=16)
def _bounds_cached(key, design, film_z_mm, r_max_mm, n_radii, grid):
    rear_r = 0.5 * float(design.aperture_diameter_mm[-1])
    box = np.zeros((n_radii, 6))  # x0, x1, y0, y1 (at the interval's start), ellipse (1.0), dx_dr
    step = r_max_mm / n_radii
    found, radii_of, fine, points = [], [], [], []
    for i in range(n_radii):
        radii = np.linspace(i * step, (i + 1) * step, 5)
        # coarse: the rear element's bounding square, 1.5 times its radius (as pbrt)
        s = 1.5 * rear_r
        b, cell, _ = _passing_box(design, film_z_mm, radii, -s, s, -s, s, grid)
        if b is None:
            continue
        # fine: the coarse box padded by a coarse cell (by another on each side where a passing
        # point lies in the fine grid's outermost column or row: a sliver of a vignetted pupil
        # narrower than a coarse cell can reach beyond), then padded by two fine cells
        lo_u, hi_u, lo_v, hi_v = b[0] - cell[0], b[1] + cell[0], b[2] - cell[1], b[3] + cell[1]
        coarse = cell
        for _ in range(8):
            b, cell, pts = _passing_box(design, film_z_mm, radii, lo_u, hi_u, lo_v, hi_v, grid)
            grow = (
                b[0] < lo_u + cell[0],
                b[1] > hi_u - cell[0],
                b[2] < lo_v + cell[1],
                b[3] > hi_v - cell[1],
            )
            if not any(grow):
                break
            lo_u, hi_u = lo_u - coarse[0] * grow[0], hi_u + coarse[0] * grow[1]
            lo_v, hi_v = lo_v - coarse[1] * grow[2], hi_v + coarse[1] * grow[3]
        box[i, :4] = (b[0] - 2 * cell[0], b[1] + 2 * cell[0], b[2] - 2 * cell[1], b[3] + 2 * cell[1])
        found.append(i)
        radii_of.append(radii)
        fine.append(b)
        points.append(pts)
    if found:
        # or the moving ellipse through the region's rim, where that is smaller
        ell = _pupil_ellipses(design, film_z_mm, np.array(radii_of), np.array(fine), points)
        for i, e in zip(found, ell):
            if np.isfinite(e).all() and math.pi * e[2] * e[3] < (box[i, 1] - box[i, 0]) * (
                box[i, 3] - box[i, 2]
            ):
                box[i] = (e[0] - e[2], e[0] + e[2], e[1] - e[3], e[1] + e[3], 1.0, e[4])
    return box


def exit_pupil_bounds(
    lens: LensModel, *, r_max_mm: float, n_radii: int = N_RADII, grid: int = 64
) -> PupilBounds:
    """The exit-pupil bounds of a traced lens for film radii ``[0, r_max_mm]`` (pbrt-v4's
    ``BoundExitPupil``): per interval of ``r_max_mm / n_radii``, rays from film points on the +x
    axis at five radii of the interval through a ``grid`` x ``grid`` grid on the rear
    element's bounding square (1.5 times its clear radius, on the plane of the rear vertex) are
    traced; the box of the passing ones is refined on a second grid over it (widened where a
    passing point lies on its border), padded by two of its cells.  Where the ellipse through the region's rim (:func:`_pupil_ellipses`: bisected
    along 64 directions for each of the five radii, its centre moving with the radius, 1 %
    beyond the rim points and every passing grid point) is smaller than that box, the
    interval's region is the ellipse (``PupilBounds.ellipse``, ``dx_dr``; its bounding box at the
    interval's start in ``x0 .. y1``): the round exit pupil of wide-22mm at f/8 then loses 2 % of
    the samples instead of the box's 32 %, each a ray of weight 0 that adds variance.  numpy,
    float64; cached per lens and radius."""
    design, film_z = lens.design, float(lens.film_z_mm)
    key = (design.radius_mm.tobytes(), design.thickness_mm.tobytes(), design.ior_after.tobytes())
    key += (design.aperture_diameter_mm.tobytes(), design.stop_index)
    box = _bounds_cached(key, design, film_z, float(r_max_mm), int(n_radii), int(grid))
    return PupilBounds(
        r_step_mm=float(r_max_mm) / n_radii,
        x0=box[:, 0].copy(),
        x1=box[:, 1].copy(),
        y0=box[:, 2].copy(),
        y1=box[:, 3].copy(),
        ellipse=box[:, 4] > 0.5,
        dx_dr=box[:, 5].copy(),
        rear_z_mm=design.length_mm,
        solid_angle_sr=on_axis_projected_solid_angle(design, film_z_mm=film_z),
    )


def sample_exit_pupil(
    bounds: PupilBounds, fx: Any, fy: Any, u: Any, v: Any, *, gather: Callable[..., tuple] | None = None
) -> tuple[Any, Any, Any]:
    """A point of the exit-pupil bounds for film points ``(fx, fy)`` mm (lens frame) from the
    unit samples ``(u, v)``: ``(x, y)`` mm on the rear-vertex plane and the sampled region's
    area (mm², the inverse pdf): uniform in the interval's box, or in the ellipse inscribed in
    it (``bounds.ellipse``, the concentric map of ``(u, v)``).  numpy, or Dr.Jit with
    ``gather(fx, fy, r, n)`` returning the box of each sample's interval at its radius (moved by
    ``dx_dr``), its ellipse flag (bool) and the cosine and sine of its azimuth."""
    r = _sqrt(fx * fx + fy * fy)
    n = len(bounds.x0)
    if gather is None:
        idx = np.minimum((r * (1.0 / bounds.r_step_mm)).astype(np.int64), n - 1)
        shift = bounds.dx_dr[idx] * (r - idx * bounds.r_step_mm)
        x0, x1, y0, y1 = bounds.x0[idx] + shift, bounds.x1[idx] + shift, bounds.y0[idx], bounds.y1[idx]
        ell = bounds.ellipse[idx]
        pos = r > 0
        c = np.where(pos, fx / np.where(pos, r, 1.0), 1.0)
        s = np.where(pos, fy / np.where(pos, r, 1.0), 0.0)
        select = np.where
    else:
        import drjit as dr

        x0, x1, y0, y1, ell, c, s = gather(fx, fy, r, n)
        select = dr.select
    dx, dy = _concentric_disk(u, v)
    hx, hy = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    bx = select(ell, (x0 + hx) + hx * dx, x0 + u * (x1 - x0))
    by = select(ell, (y0 + hy) + hy * dy, y0 + v * (y1 - y0))
    area = (x1 - x0) * (y1 - y0) * select(ell, 0.25 * math.pi, 1.0)
    return bx * c - by * s, bx * s + by * c, area


def _concentric_disk(u, v):
    """Shirley and Chiu's concentric map of unit-square samples ``(u, v)`` to the unit disk
    (uniform, area-preserving up to π; Mitsuba's ``square_to_uniform_disk_concentric``): numpy
    or Dr.Jit values."""
    if isinstance(u, (np.ndarray, np.generic, float, int)):
        select, absolute, sin, cos = np.where, np.abs, np.sin, np.cos
    else:
        import drjit as dr

        select, absolute = dr.select, dr.abs

        def sin(p):
            return dr.sincos(p)[0]

        def cos(p):
            return dr.sincos(p)[1]

    a, b = 2.0 * u - 1.0, 2.0 * v - 1.0
    q = absolute(a) < absolute(b)
    r, rp = select(q, b, a), select(q, a, b)
    phi = rp / select(r == 0.0, 1.0, r) * (0.25 * math.pi)
    phi = select(q, 0.5 * math.pi - phi, phi)
    return r * cos(phi), r * sin(phi)


def sensor_dict(
    lens: LensModel,
    sensor: Sensor,
    *,
    X0: ArrayLike,
    R_wc: ArrayLike,
    spp: int,
    seed: int = 0,
    sampler: str = "ldsampler",
    f_number: float = 0.0,
    focus_distance_m: float = 0.0,
    focal_mm: float | None = None,
    crop: tuple[int, int, int, int] | None = None,
    iterations: int | None = None,
) -> dict[str, Any]:
    """A ``mi.load_dict`` entry for the traced sensor, with the film and sampler of
    :func:`render.sensor.sensor_dict` (same arguments).  ``lens``: a traced lens (its
    ``design``, ``film_z_mm``, ``sensor_offset_mm``); the design is already stopped and focused,
    so ``f_number`` and ``focus_distance_m`` must be 0 (the scene's thin-lens settings do not
    apply); ``focal_mm`` and ``iterations`` are ignored."""
    if f_number or focus_distance_m:
        raise ValueError(
            "camera: f_number / focus_distance_m: a traced lens is stopped and focused by its "
            "[camera.traced] table; remove the thin-lens settings"
        )
    import mitsuba as mi

    film, sampler_d = lens_sensor.film_and_sampler(sensor, spp=spp, seed=seed, sampler=sampler, crop=crop)
    bounds = exit_pupil_bounds(lens, r_max_mm=film_radius_max_mm(lens, sensor) * (1 + 1e-6))
    key = f"traced-lens-{next(_keys)}"
    _lenses[key] = (lens, bounds)
    while len(_lenses) > _KEEP:
        del _lenses[next(iter(_lenses))]
    return {
        "type": PLUGIN,
        "lens_key": key,
        "pixel_pitch_mm": float(sensor.pixel_pitch_mm),
        "to_world": mi.ScalarTransform4d(lens_sensor.mitsuba_to_world(X0, R_wc)),
        "film": film,
        "sampler": sampler_d,
    }


def _define_class():
    import drjit as dr
    import mitsuba as mi

    def opaque(v):
        return dr.opaque(mi.Float, float(v))

    class TracedSensor(mi.Sensor):
        """Python sensor: film sample -> film point -> exit pupil -> traced world ray."""

        def __init__(self, props):
            mi.Sensor.__init__(self, props)
            key = props.get("lens_key", "")
            if key not in _lenses:
                raise ValueError(f"{PLUGIN}: property lens_key {key!r} unknown; build it with sensor_dict")
            self.lens, self.bounds = _lenses[key]
            size = self.film().size()
            self.format = Sensor(
                width_px=int(size[0]),
                height_px=int(size[1]),
                pixel_pitch_mm=float(props.get("pixel_pitch_mm")),
            )
            M = np.array(props.get("to_world", mi.ScalarTransform4f()).matrix, dtype=float)
            R = M[:3, :3] @ frames.MITSUBA_FROM_PHOTO  # R_wc (photo frame)
            self.X0_plain, self.R_plain = M[:3, 3].copy(), R
            self.R = [[opaque(R[i, j]) for j in range(3)] for i in range(3)]
            self.X0 = [opaque(M[i, 3]) for i in range(3)]
            b = self.bounds
            # one row (x0, x1, y0, y1) per film-radius interval: one packet gather per sample
            self.table = mi.Float(np.stack([b.x0, b.x1, b.y0, b.y1], axis=1).astype(np.float32).ravel())
            self.ellipse = mi.Bool(np.asarray(b.ellipse, bool))
            self.dx_dr = mi.Float(np.asarray(b.dx_dr, np.float32))
            self.m_needs_sample_3 = True

        def _rotate(self, x, y, z):
            R = self.R
            return mi.Vector3f(
                R[0][0] * x + R[0][1] * y + R[0][2] * z,
                R[1][0] * x + R[1][1] * y + R[1][2] * z,
                R[2][0] * x + R[2][1] * y + R[2][2] * z,
            )

        def _gather(self, fx, fy, r, n):
            step = self.bounds.r_step_mm
            idx = mi.UInt32(dr.minimum(r * (1.0 / step), float(n - 1)))
            box = dr.gather(mi.Vector4f, self.table, idx)
            shift = dr.gather(mi.Float, self.dx_dr, idx) * (r - mi.Float(idx) * step)
            x0, x1, y0, y1 = box.x + shift, box.y + shift, box.z, box.w
            ell = dr.gather(mi.Bool, self.ellipse, idx)
            pos = r > 0.0
            inv = 1.0 / dr.select(pos, r, 1.0)
            return x0, x1, y0, y1, ell, dr.select(pos, fx * inv, 1.0), dr.select(pos, fy * inv, 0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            wavelengths, weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), sample1, active)
            film = self.film()
            cs, co = film.crop_size(), film.crop_offset()
            col = sample2.x * float(cs[0]) + float(co[0])
            row = sample2.y * float(cs[1]) + float(co[1])
            lens, b = self.lens, self.bounds
            px, py = self.format.photo_xy_from_pixel(col, row)
            ox, oy = (float(v) for v in lens.sensor_offset_mm)
            fx, fy = -(px - ox), -(py - oy)
            bx, by, area = sample_exit_pupil(b, fx, fy, sample3.x, sample3.y, gather=self._gather)
            film_z = float(lens.film_z_mm)
            x, y, z, ex, ey, ez, alive = _backward(lens.design, film_z, fx, fy, bx, by)
            alive = alive & (area > 0.0)  # a passing ray of trace_lean has finite components
            d_axial = film_z - b.rear_z_mm
            gx, gy = bx - fx, by - fy
            l2 = gx * gx + gy * gy + d_axial * d_axial
            # cos⁴θ A / (d² K) with cos θ = d / l
            w = dr.select(alive, (area * (d_axial * d_axial / b.solid_angle_sr)) / (l2 * l2), 0.0)
            zc = z - float(lens.design.entrance_pupil_z_mm)
            x, y, zc = (dr.select(alive, v, 0.0) for v in (x, y, zc))
            ex, ey = dr.select(alive, ex, 0.0), dr.select(alive, ey, 0.0)
            ez = dr.select(alive, ez, -1.0)
            origin = mi.Point3f(self.X0[0], self.X0[1], self.X0[2]) + self._rotate(x, y, zc) * 1e-3
            # normalised: after 13 refractions in float32 the direction's length is 1 ± 2.5e-6
            ray = mi.Ray3f(origin, dr.normalize(self._rotate(ex, ey, ez)), time, wavelengths)
            ray.maxt = dr.select(alive, ray.maxt, 0.0)  # a lost ray meets nothing (weight 0)
            return ray, weight * w

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
            rd = mi.RayDifferential3f(ray)
            rd.has_differentials = False
            return rd, weight

        def bbox(self):
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*[float(v) for v in self.X0_plain]))

        def to_string(self):
            return f"TracedSensor[lens={self.lens!r}, format={self.format!r}, X0={self.X0_plain.tolist()}]"

    return TracedSensor


def register() -> type:
    """Register ``facadebench_traced`` for the current variant (idempotent); returns the class."""
    from .sensor import register_sensor_plugin

    return register_sensor_plugin(PLUGIN, _define_class, _classes)
