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
   film point on the +x axis, one per film-radius interval, gathered from a table), rotated to
   the film point's azimuth.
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
    ``solid_angle_sr``: ``K`` of the module docstring, the on-axis normalisation."""

    r_step_mm: float
    x0: np.ndarray
    x1: np.ndarray
    y0: np.ndarray
    y1: np.ndarray
    rear_z_mm: float
    solid_angle_sr: float

    @property
    def area_mm2(self) -> np.ndarray:
        """(n,) area of each box, mm²."""
        return (self.x1 - self.x0) * (self.y1 - self.y0)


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
    over film points ``(r, 0)``, r in ``radii``; None if none passes; and the grid cell."""
    u = x0 + (np.arange(grid) + 0.5) / grid * (x1 - x0)
    v = y0 + (np.arange(grid) + 0.5) / grid * (y1 - y0)
    U, V = np.meshgrid(u, v)
    U, V = U.ravel()[None, :], V.ravel()[None, :]
    R = np.asarray(radii, float)[:, None] + 0.0 * U
    with np.errstate(all="ignore"):
        alive = np.asarray(_backward(design, film_z_mm, R, 0.0 * R, U + 0.0 * R, V + 0.0 * R)[6])
    cell = ((x1 - x0) / grid, (y1 - y0) / grid)
    if not alive.any():
        return None, cell
    Ua, Va = np.broadcast_to(U, alive.shape)[alive], np.broadcast_to(V, alive.shape)[alive]
    return (Ua.min(), Ua.max(), Va.min(), Va.max()), cell


@functools.lru_cache(maxsize=16)
def _bounds_cached(key, design, film_z_mm, r_max_mm, n_radii, grid):
    rear_r = 0.5 * float(design.aperture_diameter_mm[-1])
    box = np.zeros((n_radii, 4))
    step = r_max_mm / n_radii
    for i in range(n_radii):
        radii = np.linspace(i * step, (i + 1) * step, 5)
        # coarse: the rear element's bounding square, 1.5 times its radius (as pbrt)
        s = 1.5 * rear_r
        b, cell = _passing_box(design, film_z_mm, radii, -s, s, -s, s, grid)
        if b is None:
            continue
        # fine: the coarse box padded by a coarse cell, then padded by two fine cells
        b, cell = _passing_box(
            design,
            film_z_mm,
            radii,
            b[0] - cell[0],
            b[1] + cell[0],
            b[2] - cell[1],
            b[3] + cell[1],
            grid,
        )
        box[i] = (b[0] - 2 * cell[0], b[1] + 2 * cell[0], b[2] - 2 * cell[1], b[3] + 2 * cell[1])
    return box


def exit_pupil_bounds(
    lens: LensModel, *, r_max_mm: float, n_radii: int = N_RADII, grid: int = 64
) -> PupilBounds:
    """The exit-pupil bounds of a traced lens for film radii ``[0, r_max_mm]`` (pbrt-v4's
    ``BoundExitPupil``): per interval of ``r_max_mm / n_radii``, rays from film points on the +x
    axis at five radii of the interval through a ``grid`` x ``grid`` grid on the rear
    element's bounding square (1.5 times its clear radius, on the plane of the rear vertex) are
    traced; the box of the passing ones is refined on a second grid over it, padded by two of
    its cells.  numpy, float64; cached per lens and radius."""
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
        rear_z_mm=design.length_mm,
        solid_angle_sr=on_axis_projected_solid_angle(design, film_z_mm=film_z),
    )


def sample_exit_pupil(
    bounds: PupilBounds, fx: Any, fy: Any, u: Any, v: Any, *, gather: Callable[..., tuple] | None = None
) -> tuple[Any, Any, Any]:
    """A point of the exit-pupil bounds for film points ``(fx, fy)`` mm (lens frame) from the
    unit samples ``(u, v)``: ``(x, y)`` mm on the rear-vertex plane and the box area (mm², the
    inverse pdf).  numpy, or Dr.Jit with ``gather(fx, fy, r, n)`` returning the box of each
    sample's interval and the cosine and sine of its azimuth."""
    r = _sqrt(fx * fx + fy * fy)
    n = len(bounds.x0)
    if gather is None:
        idx = np.minimum((r * (1.0 / bounds.r_step_mm)).astype(np.int64), n - 1)
        x0, x1, y0, y1 = bounds.x0[idx], bounds.x1[idx], bounds.y0[idx], bounds.y1[idx]
        pos = r > 0
        c = np.where(pos, fx / np.where(pos, r, 1.0), 1.0)
        s = np.where(pos, fy / np.where(pos, r, 1.0), 0.0)
    else:
        x0, x1, y0, y1, c, s = gather(fx, fy, r, n)
    bx = x0 + u * (x1 - x0)
    by = y0 + v * (y1 - y0)
    return bx * c - by * s, bx * s + by * c, (x1 - x0) * (y1 - y0)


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
            self.m_needs_sample_3 = True

        def _rotate(self, x, y, z):
            R = self.R
            return mi.Vector3f(
                R[0][0] * x + R[0][1] * y + R[0][2] * z,
                R[1][0] * x + R[1][1] * y + R[1][2] * z,
                R[2][0] * x + R[2][1] * y + R[2][2] * z,
            )

        def _gather(self, fx, fy, r, n):
            idx = mi.UInt32(dr.minimum(r * (1.0 / self.bounds.r_step_mm), float(n - 1)))
            box = dr.gather(mi.Vector4f, self.table, idx)
            x0, x1, y0, y1 = box.x, box.y, box.z, box.w
            pos = r > 0.0
            inv = 1.0 / dr.select(pos, r, 1.0)
            return x0, x1, y0, y1, dr.select(pos, fx * inv, 1.0), dr.select(pos, fy * inv, 0.0)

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
