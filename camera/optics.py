"""The optics of a real lens design: paraxial figures and a real-ray trace (docs/lenses.md).

:func:`facadebench.formats.prescription.read_design` reads a shipped design by name
(``"wide-22mm"``, :data:`DESIGN_NAMES`) or a prescription CSV into a :class:`Design`.  Lens frame: the optical axis
is z, pointing from the object to the image, origin at the vertex of the first surface, x and y
as the camera frame (x right, y up; docs/conventions.md), millimetres throughout.  The lens
frame is the photogrammetric camera frame shifted along z: ``z_lens = z_cam + entrance pupil
z``; an object in front of the lens has ``z < 0``.

* Paraxial (y-nu trace): effective focal length, back focal distance, entrance and exit pupil
  (position on the axis and diameter), the film distance for a focus distance, scaling to a
  focal length and the stop to an f-number.
* Real rays: :meth:`Design.trace` refracts rays through every spherical surface by Snell's law;
  a ray outside a clear aperture, missing a sphere or totally reflected is lost (``alive``
  false).  The arithmetic is written on separate components with ``+ - * /``, ``sqrt`` and
  masks only (a select, no data-dependent control flow), as :mod:`facadebench.camera.brown`'s
  ``*_components``, so it can run on Dr.Jit arrays in the render kernel later.
* The chief ray (through the stop centre) is found by aiming: a secant iteration on its height
  in the entrance pupil plane (:meth:`Design.chief_ray_film_height`); distortion is
  ``(h − f·tan θ) / (f·tan θ)``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import numbers
import sys
from dataclasses import dataclass
from importlib import resources

import numpy as np
from numpy.typing import ArrayLike

from .base import Components

__all__ = [
    "DESIGN_NAMES",
    "Design",
    "OpticsError",
    "ChiefRay",
    "design_names",
    "CHIEF_RAY_TOL_MM",
    "TRACED_CHIEF_ITERATIONS",
    "PointChiefRay",
    "PointImage",
    "POINT_RADIUS_NODES",
    "POINT_AZIMUTH_NODES",
]

#: The chief ray must pass the stop centre to this (mm) on the numpy path.
CHIEF_RAY_TOL_MM = 1e-9
#: Secant steps of the chief-ray aiming on a non-numpy (Dr.Jit) path: the aiming starts at the
#: paraxial solution, off by the pupil aberration (a fraction of a mm), and converges
#: superlinearly; 10 steps leave a wide margin.
TRACED_CHIEF_ITERATIONS = 10
_MAX_ITERATIONS = 60
#: Quadrature of :meth:`Design.point_image`: Gauss–Legendre nodes in radius, uniform azimuths
#: over the half pupil (tests/camera/test_point_image.py: doubling both changes the centroid by
#: < 1e-4 px on every shipped design).
POINT_RADIUS_NODES = 16
POINT_AZIMUTH_NODES = 16
_PUPIL_SCAN_STEPS = 16
_PUPIL_BISECTIONS = 36
_PUPIL_COARSE_AZIMUTHS = 32
_CORNER_BISECTIONS = 16


class OpticsError(ValueError):
    """A lens design cannot do what is asked (a focus it cannot reach, a field it cannot pass)."""


def _is_numpy(*values) -> bool:
    return all(isinstance(v, (np.ndarray, np.generic, numbers.Number)) for v in values)


def _drjit():
    """The Dr.Jit module of non-numpy components (already loaded by whoever made them; the lens
    layer does not import it)."""
    return sys.modules["drjit"]


def _sqrt(x):
    if _is_numpy(x):
        return np.sqrt(x)
    dr = _drjit()
    return dr.sqrt(x)


def _select(mask, a, b):
    if _is_numpy(mask, a, b):
        return np.where(mask, a, b)
    dr = _drjit()
    return dr.select(mask, a, b)


def _isfinite(x):
    if _is_numpy(x):
        return np.isfinite(x)
    dr = _drjit()
    return dr.isfinite(x)


def _fma(a, b, c):
    """``a * b + c``: one rounding on Dr.Jit (``dr.fma``), two on numpy."""
    if _is_numpy(a, b, c):
        return a * b + c
    dr = _drjit()
    return dr.fma(a, b, c)


def _maximum(a, b):
    return _select(a > b, a, b)


def design_names() -> tuple[str, ...]:
    """The names of the shipped designs (the CSV file names without ``.csv``), sorted."""
    folder = resources.files("facadebench.camera.designs")
    return tuple(sorted(p.name[: -len(".csv")] for p in folder.iterdir() if p.name.endswith(".csv")))


#: The shipped designs.
DESIGN_NAMES = design_names()


@dataclass(frozen=True)
class ChiefRay:
    """The chief ray of an object-space direction: ``height_mm`` on the film (lens frame y;
    positive for a ray travelling toward +y), ``aim_mm`` its height in the
    entrance pupil plane, ``alive`` whether it passes every clear aperture."""

    height_mm: Components
    aim_mm: Components
    alive: Components


@dataclass(frozen=True, eq=False)
class Design:
    """A lens design in the lens frame (module docstring), mm.

    Per surface (n,): ``radius_mm`` (0: flat), ``thickness_mm`` (to the next vertex),
    ``ior_after`` (1 after the stop), ``aperture_diameter_mm``; ``stop_index``; ``source``;
    ``name`` (the shipped name or the file).  The one record of a design: a prescription CSV
    reads into it (:func:`facadebench.formats.prescription.read_prescription`, by name or path
    :func:`~facadebench.formats.prescription.read_design`); :meth:`scaled` and
    :meth:`with_f_number` return new designs.
    """

    radius_mm: np.ndarray
    thickness_mm: np.ndarray
    ior_after: np.ndarray
    aperture_diameter_mm: np.ndarray
    stop_index: int
    source: str = ""
    name: str = ""

    # ---- geometry ----------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.radius_mm)

    @property
    def vertex_z_mm(self) -> np.ndarray:
        """(n,) z of every surface's vertex in the lens frame (the first is 0), mm."""
        return np.concatenate([[0.0], np.cumsum(self.thickness_mm)[:-1]])

    @property
    def curvature_per_mm(self) -> np.ndarray:
        """(n,) curvature 1/radius per surface (0 for a flat one), 1/mm."""
        r = self.radius_mm
        return np.where(r == 0, 0.0, 1.0 / np.where(r == 0, 1.0, r))

    @property
    def ior_before(self) -> np.ndarray:
        """(n,) refractive index before every surface (air, 1, before the first)."""
        return np.concatenate([[1.0], self.ior_after[:-1]])

    @property
    def length_mm(self) -> float:
        """Axial distance from the first to the last vertex, mm."""
        return float(self.vertex_z_mm[-1])

    # ---- paraxial ------------------------------------------------------------------------------

    def _paraxial(self, y: float, nu: float, *, start: int = 0) -> tuple[float, float]:
        """y-nu trace from the vertex plane of surface ``start`` (height ``y`` mm, reduced angle
        ``nu = n u`` in the medium before it) to the last surface: -> ``(y, u)`` there, after it."""
        c, t, n1, n2 = self.curvature_per_mm, self.thickness_mm, self.ior_before, self.ior_after
        for i in range(start, len(self)):
            nu = nu - y * (n2[i] - n1[i]) * c[i]
            if i + 1 < len(self):
                y = y + t[i] * nu / n2[i]
        return y, nu / self.ior_after[-1]

    def _paraxial_to_stop(self, y: float, nu: float) -> float:
        """Height (mm) at the stop of a paraxial ray starting at the first vertex plane."""
        c, t, n1, n2 = self.curvature_per_mm, self.thickness_mm, self.ior_before, self.ior_after
        for i in range(self.stop_index):
            nu = nu - y * (n2[i] - n1[i]) * c[i]
            y = y + t[i] * nu / n2[i]
        return y

    @property
    def efl_mm(self) -> float:
        """Paraxial effective focal length, mm."""
        _, u = self._paraxial(1.0, 0.0)
        return -1.0 / u

    @property
    def bfd_mm(self) -> float:
        """Paraxial back focal distance (last vertex to the focus of an object at infinity), mm."""
        y, u = self._paraxial(1.0, 0.0)
        return -y / u

    @property
    def stop_magnification(self) -> float:
        """Height at the stop per height in the entrance pupil (paraxial, object at infinity)."""
        return self._paraxial_to_stop(1.0, 0.0)

    @property
    def entrance_pupil_z_mm(self) -> float:
        """Paraxial entrance pupil position: z in the lens frame (from the first vertex, > 0
        behind it), mm: where an object-space ray aimed at the stop centre crosses the axis."""
        a = self._paraxial_to_stop(0.0, 1.0)
        b = self._paraxial_to_stop(1.0, 1.0) - a
        return a / b  # y0 = -a/b crosses the axis at z = -y0

    @property
    def entrance_pupil_diameter_mm(self) -> float:
        """Paraxial entrance pupil diameter (the stop's image in object space), mm."""
        return float(self.aperture_diameter_mm[self.stop_index]) / abs(self.stop_magnification)

    @property
    def exit_pupil_z_mm(self) -> float:
        """Paraxial exit pupil position (the stop's image in image space): z in the lens frame, mm."""
        if self.stop_index + 1 == len(self):
            return float(self.vertex_z_mm[self.stop_index])  # a rear stop is its own exit pupil
        # from the stop centre (no power there) to the next vertex, then through the rest
        y, u = self._paraxial(float(self.thickness_mm[self.stop_index]), 1.0, start=self.stop_index + 1)
        return self.length_mm - y / u

    @property
    def exit_pupil_diameter_mm(self) -> float:
        """Paraxial exit pupil diameter, mm: twice the height, in the exit pupil plane, of the
        marginal ray (object at infinity) through the stop's rim."""
        y, u = self._paraxial(1.0, 0.0)
        scale = 0.5 * float(self.aperture_diameter_mm[self.stop_index]) / self.stop_magnification
        return abs(2.0 * scale * (y + u * (self.exit_pupil_z_mm - self.length_mm)))

    def f_number(self) -> float:
        """EFL / entrance pupil diameter."""
        return self.efl_mm / self.entrance_pupil_diameter_mm

    def film_distance_mm(self, focus_distance_m: float) -> float:
        """Paraxial image distance from the last vertex of an axial object ``focus_distance_m``
        (m, from the entrance pupil along the axis; 0 or inf: infinity, the back focal distance).

        Raises :class:`OpticsError` when the lens cannot focus there (the object inside the
        lens or closer than the front focus: no real image behind the last surface).
        """
        d = float(focus_distance_m)
        if not d >= 0:
            raise OpticsError(f"focus_distance_m must be >= 0 (0: infinity), got {focus_distance_m!r}")
        if d == 0 or math.isinf(d):
            return self.bfd_mm
        z_obj = self.entrance_pupil_z_mm - 1000.0 * d
        if z_obj >= 0:
            raise OpticsError(
                f"focus_distance_m {d:g} puts the object behind the lens's first surface; "
                f"focus farther than {self.entrance_pupil_z_mm / 1000:g} m"
            )
        y, u = self._paraxial(-z_obj, 1.0)
        film = -y / u if u < 0 else -math.inf
        if not film > 0:
            raise OpticsError(
                f"focus_distance_m {d:g} is closer than {self.name or 'the lens'} can focus "
                f"(no real image behind the last surface); focus farther than "
                f"{self.min_focus_distance_m():.4g} m"
            )
        return film

    def min_focus_distance_m(self) -> float:
        """The closest focus distance (m from the entrance pupil) with a real image: the front
        focus (paraxial), where the image recedes to infinity."""
        # the front focal point: trace a ray parallel to the axis backwards = the reversed lens's BFD
        rev = self.reversed()
        ffd = rev.bfd_mm  # in front of the first vertex
        return (self.entrance_pupil_z_mm + ffd) / 1000.0

    # ---- derived designs ------------------------------------------------------------------------

    def reversed(self) -> Design:
        """The same lens seen from the image side (surfaces in reverse order, radii negated)."""
        n = len(self)
        ior_before = self.ior_before
        return Design(
            radius_mm=-self.radius_mm[::-1].copy(),
            thickness_mm=np.concatenate([self.thickness_mm[:-1][::-1], [0.0]]),
            ior_after=ior_before[::-1].copy(),
            aperture_diameter_mm=self.aperture_diameter_mm[::-1].copy(),
            stop_index=n - 1 - self.stop_index,
            source=self.source,
            name=f"{self.name} (reversed)",
        )

    def scaled(self, *, focal_mm: float) -> Design:
        """The design scaled (radii, thicknesses, apertures) to the effective focal length ``focal_mm``."""
        if isinstance(focal_mm, bool) or not isinstance(focal_mm, numbers.Real) or not focal_mm > 0:
            raise OpticsError(f"focal_mm must be a positive number, got {focal_mm!r}")
        s = float(focal_mm) / self.efl_mm
        return dataclasses.replace(
            self,
            radius_mm=self.radius_mm * s,
            thickness_mm=self.thickness_mm * s,
            aperture_diameter_mm=self.aperture_diameter_mm * s,
        )

    def with_f_number(self, f_number: float) -> Design:
        """The design with the stop diameter set so the paraxial entrance pupil is EFL / ``f_number``.

        Raises :class:`OpticsError` for a stop wider than the surfaces next to it can pass
        (the lens's fastest f-number is :meth:`fastest_f_number`).
        """
        if isinstance(f_number, bool) or not isinstance(f_number, numbers.Real) or not f_number > 0:
            raise OpticsError(f"f_number must be a positive number, got {f_number!r}")
        stop_d = abs(self.stop_magnification) * self.efl_mm / float(f_number)
        fastest = self.fastest_f_number()
        if float(f_number) < fastest * (1 - 1e-12):
            raise OpticsError(
                f"f_number {f_number:g}: {self.name or 'the lens'} is no faster than f/{fastest:.4g} "
                f"(a wider stop than its neighbouring clear apertures); use f_number >= {fastest:.4g}"
            )
        ap = self.aperture_diameter_mm.copy()
        ap[self.stop_index] = stop_d
        return dataclasses.replace(self, aperture_diameter_mm=ap)

    def fastest_f_number(self) -> float:
        """The smallest f-number: the stop as wide as the narrower clear aperture next to it."""
        i = self.stop_index
        neighbours = [self.aperture_diameter_mm[j] for j in (i - 1, i + 1) if 0 <= j < len(self)]
        widest_stop = min(neighbours) if neighbours else math.inf
        return self.efl_mm / (widest_stop / abs(self.stop_magnification))

    # ---- real rays --------------------------------------------------------------------------------

    def trace(
        self,
        ox: Components,
        oy: Components,
        oz: Components,
        dx: Components,
        dy: Components,
        dz: Components,
        *,
        alive: Components = True,
        film_z_mm: float | None = None,
        clip: bool = True,
    ) -> tuple[Components, ...]:
        """Trace rays through every surface, object side to image side.

        Origin ``(ox, oy, oz)`` mm and unit direction ``(dx, dy, dz)`` (``dz > 0``) in the lens
        frame, components of any (broadcastable) shape, numpy or Dr.Jit; the origin may lie
        anywhere on the ray's line in object space (also behind the first surface: the
        intersection is the sphere's root on the vertex side).  Returns ``(x, y, z, dx, dy, dz,
        alive, y_stop, x_stop)``: the point on the last surface (or on the plane ``z =
        film_z_mm`` when given), the image-space direction, whether the ray passed, and its
        height at the stop plane (for aiming).  ``clip=False``: the clear apertures are ignored
        (``alive`` then says only that the ray met every sphere and was not totally reflected).
        """
        if _is_numpy(ox, oy, oz, dx, dy, dz):
            with np.errstate(all="ignore"):  # a lost ray may divide by zero: it is masked
                return self._trace(ox, oy, oz, dx, dy, dz, alive=alive, film_z_mm=film_z_mm, clip=clip)
        return self._trace(ox, oy, oz, dx, dy, dz, alive=alive, film_z_mm=film_z_mm, clip=clip)

    def trace_lean(
        self, ox: Components, oy: Components, oz: Components, dx: Components, dy: Components, dz: Components
    ) -> tuple[Components, ...]:
        """:meth:`trace` with the clear apertures, no film plane and no stop heights, in fewer
        operations (for the render kernel of :mod:`facadebench.render.traced_sensor`, where the
        trace is most of the camera's cost).  Same arguments; returns ``(x, y, z, dx, dy, dz,
        alive)``, the same rays to the rounding of the components' precision
        (tests/camera/test_trace_lean.py).

        The same arithmetic as :meth:`trace`, rearranged: the cosine of incidence is the square
        root of the discriminant (for a unit direction and the vertex-side root, ``-n·d = b - c t
        = sqrt(b² - c cc)``), so Snell's ``1 - η²(1 - cos²)`` is ``1 - η² + η² disc``; a flat
        surface is a plane crossing; the point is kept relative to the next vertex; products are
        fused (``dr.fma``).  A ray that misses a sphere or is totally reflected gets NaN
        components (the square root of a negative number), which fail the next aperture test
        (or, after the last surface, the final ``dz == dz``): no separate masks.
        """
        c_all, t_all = self.curvature_per_mm, self.thickness_mm
        n1_all, n2_all = self.ior_before, self.ior_after
        x, y, pz = ox, oy, oz  # pz: z relative to the vertex of the surface met next
        alive = True
        with np.errstate(all="ignore") if _is_numpy(ox, oy, oz, dx, dy, dz) else contextlib.nullcontext():
            for i in range(len(self)):
                c = float(c_all[i])
                if c == 0.0:
                    t = -pz / dz
                    x, y, pz = _fma(t, dx, x), _fma(t, dy, y), 0.0 * pz
                    s, disc = dz, dz * dz  # cos_i of the normal (0, 0, -1)
                else:
                    b = dz - c * _fma(x, dx, _fma(y, dy, pz * dz))
                    cc = _fma(c, _fma(x, x, _fma(y, y, pz * pz)), -2.0 * pz)
                    disc = _fma(b, b, -c * cc)
                    s = _sqrt(disc)
                    pos = b > 0.0
                    # the root on the vertex side, in the form without cancellation (as trace)
                    t = _select(pos, cc / _select(pos, b + s, 1.0), (b - s) * (1.0 / c))
                    x, y, pz = _fma(t, dx, x), _fma(t, dy, y), _fma(t, dz, pz)
                r = 0.5 * float(self.aperture_diameter_mm[i])
                alive = alive & (_fma(x, x, y * y) <= r * r)  # false for NaN
                n1, n2 = float(n1_all[i]), float(n2_all[i])
                if n1 != n2:
                    eta = n1 / n2
                    g = eta * s - _sqrt(_fma(eta * eta, disc, 1.0 - eta * eta))
                    gc = g * c  # the normal is (c x, c y, c z - 1)
                    dx, dy, dz = _fma(eta, dx, gc * x), _fma(eta, dy, gc * y), _fma(eta, dz, _fma(gc, pz, -g))
                if i + 1 < len(self):
                    pz = pz - float(t_all[i])
            alive = alive & (dz == dz)  # a ray totally reflected at the last surface
        z = pz + float(self.vertex_z_mm[-1])
        return x, y, z, dx, dy, dz, alive

    def _trace(self, ox, oy, oz, dx, dy, dz, *, alive, film_z_mm, clip, masks=None):
        c_all, z_v = self.curvature_per_mm, self.vertex_z_mm
        n1_all, n2_all = self.ior_before, self.ior_after
        x, y, z = ox, oy, oz
        x_stop = y_stop = None
        for i in range(len(self)):
            c = float(c_all[i])
            px, py, pz = x, y, z - float(z_v[i])
            b = dz - c * (px * dx + py * dy + pz * dz)
            cc = c * (px * px + py * py + pz * pz) - 2.0 * pz
            disc = b * b - c * cc
            alive = alive & (disc >= 0.0)
            s = _sqrt(_maximum(disc, 0.0))
            if c == 0.0:
                t = cc / (b + s)
            else:
                # both forms are the root on the vertex side; pick the one without cancellation
                t = _select(b > 0.0, cc / _select(b > 0.0, b + s, 1.0), (b - s) * (1.0 / c))
            qx, qy, qz = px + t * dx, py + t * dy, pz + t * dz
            r = 0.5 * float(self.aperture_diameter_mm[i])
            if clip:
                alive = alive & (qx * qx + qy * qy <= r * r)
            if i == self.stop_index:
                x_stop, y_stop = qx, qy
            n1, n2 = float(n1_all[i]), float(n2_all[i])
            if n1 != n2:
                # unit normal toward the object side: (c x, c y, c z - 1) on the sphere
                nx, ny, nz = c * qx, c * qy, c * qz - 1.0
                cos_i = -(nx * dx + ny * dy + nz * dz)
                eta = n1 / n2
                k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
                alive = alive & (k >= 0.0)
                g = eta * cos_i - _sqrt(_maximum(k, 0.0))
                dx, dy, dz = eta * dx + g * nx, eta * dy + g * ny, eta * dz + g * nz
            x, y, z = qx, qy, qz + float(z_v[i])
            if masks is not None:  # numpy only: which surface lost a ray
                masks.append(alive)
        if film_z_mm is not None:
            t = (float(film_z_mm) - z) / dz
            x, y, z = x + t * dx, y + t * dy, z + t * dz
        return x, y, z, dx, dy, dz, alive, y_stop, x_stop

    @functools.cached_property
    def chief_aim_table(self) -> tuple[np.ndarray, np.ndarray]:
        """The starting guess of the chief-ray aiming: ``(sin θ, a)`` (m,) each, sorted by
        ``sin θ``: exact chief rays traced backward from the stop centre through the front group,
        ``a`` their height (mm) in the entrance pupil plane, each confirmed by tracing it forward
        (it passes the stop centre to 1e-6 mm) (the real pupil moves with the field,
        pupil aberration; at wide fields the paraxial guess, 0, may miss a surface).  The numpy
        path interpolates it linearly; a Dr.Jit path would gather from it."""
        n = self.stop_index
        if n == 0:
            return np.array([-1.0, 1.0]), np.array([0.0, 0.0])  # a front stop is the entrance pupil
        front = Design(
            radius_mm=self.radius_mm[: n + 1],
            thickness_mm=np.concatenate([self.thickness_mm[:n], [0.0]]),
            ior_after=self.ior_after[: n + 1],
            aperture_diameter_mm=self.aperture_diameter_mm[: n + 1],
            stop_index=n,
        ).reversed()
        z_stop = float(self.vertex_z_mm[n])
        alpha = np.radians(np.linspace(-89.0, 89.0, 3561))
        with np.errstate(all="ignore"):
            _, y, z, _, ey, ez, met, _, _ = front.trace(
                0.0 * alpha, 0.0 * alpha, 0.0 * alpha, 0.0 * alpha, np.sin(alpha), np.cos(alpha), clip=False
            )
            sin_theta = -ey  # the forward ray travels along (-ey, ez) in (y, z)
            aim = y + ((self.entrance_pupil_z_mm - (z_stop - z)) * (-ey / ez))
        ok = np.asarray(met) & np.isfinite(aim) & (np.asarray(ez) > 0)
        # the branch through the axis: continuous from alpha = 0 out to where rays are lost
        mid = len(alpha) // 2
        lo = mid - np.argmin(ok[mid::-1]) if not ok[: mid + 1].all() else 0
        hi = mid + np.argmin(ok[mid:]) if not ok[mid:].all() else len(alpha)
        sl, al = sin_theta[lo:hi], aim[lo:hi]
        # keep what the forward trace confirms: a backward ray that took an unphysical root at a
        # steep surface gives a spike in the table (wide-22mm at 21.6 deg: -7.3 mm for 0.06)
        with np.errstate(all="ignore"):
            fwd = self.trace(
                0 * sl, al, self.entrance_pupil_z_mm + 0 * sl, 0 * sl, sl, np.sqrt(1 - sl * sl), clip=False
            )
        good = np.asarray(fwd[6]) & (np.abs(fwd[7]) < 1e-6)
        sl, al = sl[good], al[good]
        order = np.argsort(sl)
        return np.ascontiguousarray(sl[order]), np.ascontiguousarray(al[order])

    def chief_ray_film_height(
        self,
        sin_theta: Components,
        cos_theta: Components,
        *,
        film_z_mm: float,
        iterations: int | None = None,
    ) -> ChiefRay:
        """The chief ray of an object at infinity at field angle θ (in the y-z plane, the ray
        travelling toward +y: the object lies toward −y, its image toward +y): aimed so that it passes the stop centre, by a secant iteration on
        its height in the entrance pupil plane, started at the paraxial solution (0).

        numpy path, ``iterations is None``: iterate until the stop height is below
        :data:`CHIEF_RAY_TOL_MM`; rays that do not converge or are vignetted get
        ``alive = False``.  Otherwise exactly ``iterations`` (default
        :data:`TRACED_CHIEF_ITERATIONS`) secant steps.  Returns a :class:`ChiefRay` with the
        film height on the plane ``z = film_z_mm`` (lens frame).
        """
        z_ep = self.entrance_pupil_z_mm
        numpy_path = _is_numpy(sin_theta, cos_theta)
        if numpy_path:
            sin_theta, cos_theta = np.broadcast_arrays(
                np.asarray(sin_theta, np.float64), np.asarray(cos_theta, np.float64)
            )

        def stop_height(a):
            out = self.trace(0.0 * a, a, z_ep + 0.0 * a, 0.0 * a, sin_theta, cos_theta, clip=False)
            return out[7], out[6]

        m = self.stop_magnification
        if not numpy_path:
            raise NotImplementedError("the chief-ray aiming on Dr.Jit arrays (a gather from chief_aim_table)")
        a0 = np.interp(sin_theta, *self.chief_aim_table, left=np.nan, right=np.nan)
        f0, _ = stop_height(a0)
        a1 = a0 - f0 * (1.0 / m)
        n = (
            _MAX_ITERATIONS
            if numpy_path and iterations is None
            else (TRACED_CHIEF_ITERATIONS if iterations is None else int(iterations))
        )
        with np.errstate(all="ignore"):
            for _ in range(n):
                f1, met = stop_height(a1)
                # a step that lost the ray (it missed a sphere or was totally reflected) is halved
                lost = ~(met & _isfinite(f1))
                den = f1 - f0
                flat = (den == 0.0) | lost
                step = _select(flat, 0.0, f1 * (a1 - a0) / _select(flat, 1.0, den))
                a_next = _select(lost, 0.5 * (a0 + a1), a1 - step)
                a0, f0 = _select(lost, a0, a1), _select(lost, f0, f1)
                step = a_next - a1
                a1 = a_next
                if numpy_path and iterations is None:
                    if np.all(np.abs(step) < 1e-13):
                        break
            x, y, z, dx, dy, dz, alive, y_stop, _ = self.trace(
                0.0 * a1, a1, z_ep + 0.0 * a1, 0.0 * a1, sin_theta, cos_theta, film_z_mm=film_z_mm
            )
            if numpy_path:
                alive = np.asarray(alive) & np.isfinite(y) & (np.abs(y_stop) < CHIEF_RAY_TOL_MM)
        return ChiefRay(height_mm=y, aim_mm=a1, alive=alive)

    def distortion(self, theta_deg: ArrayLike, *, film_z_mm: float | None = None) -> np.ndarray:
        """Chief-ray distortion ``(h − f·tan θ) / (f·tan θ)`` (a fraction, not %) at the field
        angles ``theta_deg`` (...) (object at infinity, film at ``film_z_mm``, default the
        paraxial focus; ``h`` the image height, ``f`` the EFL).  Raises :class:`OpticsError`
        where the chief ray does not pass the lens."""
        theta = np.radians(np.asarray(theta_deg, np.float64))
        film = self.length_mm + self.bfd_mm if film_z_mm is None else film_z_mm
        ray = self.chief_ray_film_height(np.sin(theta), np.cos(theta), film_z_mm=film)
        if not np.all(ray.alive):
            bad = np.degrees(theta[~np.asarray(ray.alive)]).ravel()
            raise OpticsError(
                f"{self.name or 'the lens'}: no chief ray passes at field angle {bad[0]:g} deg "
                f"(beyond the lens's coverage, {self.max_field_deg():.3g} deg); use a smaller field"
            )
        ideal = self.efl_mm * np.tan(theta)
        return (ray.height_mm - ideal) / ideal

    def max_field_deg(self, *, resolution_deg: float = 0.01) -> float:
        """The largest field angle (deg) whose chief ray passes every clear aperture (a scan
        at ``resolution_deg``, object at infinity)."""
        theta = np.radians(np.arange(0.0, 90.0, resolution_deg))
        ray = self.chief_ray_film_height(np.sin(theta), np.cos(theta), film_z_mm=self.length_mm + self.bfd_mm)
        ok = np.asarray(ray.alive)
        first_bad = np.argmin(ok) if not ok.all() else len(ok)
        return float(np.degrees(theta[max(first_bad - 1, 0)]))

    # ---- a point at a finite distance ---------------------------------------------------------

    def point_chief_ray(self, rho_mm: ArrayLike, z_mm: ArrayLike, *, film_z_mm: float) -> PointChiefRay:
        """The chief ray of object points at a finite distance: the ray from the point through
        the stop centre, aimed by a secant iteration on its height in the (paraxial) entrance
        pupil plane, started from :attr:`chief_aim_table`.

        The points (...) lie in the meridional plane at ``(0, −rho_mm, z_mm)`` in the lens frame
        (``rho_mm`` ≥ 0 their distance from the axis, ``z_mm`` < 0: in front of the first
        vertex), so their rays travel toward +y; a rotationally symmetric lens maps any point to
        this plane by a rotation about the axis.  Returns a :class:`PointChiefRay` (film height
        on the plane ``z = film_z_mm``, aim, ``alive``: it converged and passes every clear
        aperture; NaN film height where not).
        """
        rho, z = np.broadcast_arrays(np.asarray(rho_mm, np.float64), np.asarray(z_mm, np.float64))
        z_ep = self.entrance_pupil_z_mm
        front = np.isfinite(rho) & np.isfinite(z) & (z < 0)
        rho = np.where(front, rho, 0.0)
        z = np.where(front, z, -1.0)

        def ray(a, clip, film=None):
            dy, dz = a + rho, z_ep - z
            n = np.hypot(dy, dz)
            # from the aim point (far points: no cancellation in the intersections)
            return self.trace(0.0 * a, a, z_ep + 0.0 * a, 0.0 * a, dy / n, dz / n, clip=clip, film_z_mm=film)

        with np.errstate(all="ignore"):
            a0 = np.interp(rho / np.hypot(rho, z_ep - z), *self.chief_aim_table)
            out = ray(a0, False)
            f0, m0 = out[7], out[6]
            f0 = np.where(m0, f0, np.nan)
            a1 = a0 - f0 / self.stop_magnification
            for _ in range(_MAX_ITERATIONS):
                out = ray(a1, False)
                f1, met = out[7], out[6]
                lost = ~(met & np.isfinite(f1))
                den = f1 - f0
                flat = (den == 0.0) | lost | ~np.isfinite(den)
                step = np.where(flat, 0.0, f1 * (a1 - a0) / np.where(flat, 1.0, den))
                a_next = np.where(lost, 0.5 * (a0 + a1), a1 - step)
                a0, f0 = np.where(lost, a0, a1), np.where(lost, f0, f1)
                step = a_next - a1
                a1 = a_next
                if np.all(~np.isfinite(step) | (np.abs(step) < 1e-13)):
                    break
            _, y, _, _, _, _, alive, y_stop, _ = ray(a1, True, film_z_mm)
            alive = front & np.asarray(alive) & np.isfinite(y) & (np.abs(y_stop) < CHIEF_RAY_TOL_MM)
        return PointChiefRay(
            height_mm=np.where(alive, y, np.nan), aim_mm=np.where(alive, a1, np.nan), alive=alive
        )

    def lost_surface(
        self, ox: ArrayLike, oy: ArrayLike, oz: ArrayLike, dx: ArrayLike, dy: ArrayLike, dz: ArrayLike
    ) -> np.ndarray:
        """numpy only: the index of the surface where each ray (as :meth:`trace`) is lost, ``len(self)``
        for a ray that passes."""
        masks: list = []
        with np.errstate(all="ignore"):
            self._trace(ox, oy, oz, dx, dy, dz, alive=True, film_z_mm=None, clip=True, masks=masks)
        shape = np.broadcast_shapes(*(np.shape(v) for v in (ox, oy, oz, dx, dy, dz)))
        alive = np.stack([np.broadcast_to(m, shape) for m in masks])
        return np.where(alive.all(axis=0), len(self), np.argmin(alive, axis=0))

    def point_image(
        self,
        rho_mm: ArrayLike,
        z_mm: ArrayLike,
        *,
        film_z_mm: float,
        n_radius: int = POINT_RADIUS_NODES,
        n_azimuth: int = POINT_AZIMUTH_NODES,
    ) -> PointImage:
        """The image of object points (n,) at a finite distance (lens frame ``(0, −rho_mm,
        z_mm)``, as :meth:`point_chief_ray`) on the film plane ``z = film_z_mm``: its chief ray
        and the energy centroid of all its rays that pass (docs/lenses.md, "The image of a point").

        The real (vignetted) entrance pupil of each point is found in the paraxial entrance
        pupil plane, in polar coordinates about the chief ray's aim point over the half plane
        x ≥ 0 (the image is mirror-symmetric about the meridional plane): along an azimuth, the
        first radius where a ray is lost is bracketed by a scan and bisected.  Where the
        aperture that limits the pupil changes between two of :data:`_PUPIL_COARSE_AZIMUTHS`
        azimuths, the boundary has a corner; it is located by bisection in azimuth.  The
        centroid is a product quadrature: Gauss–Legendre with ``n_azimuth`` nodes on each
        azimuth interval between corners, and ``n_radius`` nodes in radius from the aim point
        to the boundary, each ray weighted by the solid angle its pupil-plane area element
        subtends at the point, ``cos α dA / s²`` (``s`` the distance from the point to the
        node, ``α`` the ray's angle to the axis): the energy of a point of uniform intensity.
        Points whose chief ray does not pass have NaN figures.
        """
        chief = self.point_chief_ray(rho_mm, z_mm, film_z_mm=film_z_mm)
        shape = np.shape(chief.alive)
        alive = np.asarray(chief.alive).ravel()
        rho, z = np.broadcast_arrays(np.asarray(rho_mm, np.float64), np.asarray(z_mm, np.float64))
        rho = np.where(alive, rho.ravel(), 0.0)
        z = np.where(alive, z.ravel(), -1.0)
        aim = np.where(alive, np.asarray(chief.aim_mm).ravel(), 0.0)
        z_ep = self.entrance_pupil_z_mm
        n = len(rho)

        def rays(k, phi, r):
            """Rays from point(s) ``k`` through the pupil-plane node at azimuth ``phi``, radius ``r``."""
            qx, qy = r * np.cos(phi), aim[k] + r * np.sin(phi)
            dx, dy, dz = qx, qy + rho[k], z_ep - z[k] + 0.0 * r
            s = np.sqrt(dx * dx + dy * dy + dz * dz)
            return (qx, qy, z_ep + 0.0 * r, dx / s, dy / s, dz / s), s

        def passes(k, phi, r):
            return np.asarray(self.trace(*rays(k, phi, r)[0])[6])

        with np.errstate(all="ignore"):
            # an outer radius where every ray is lost: the paraxial pupil's diameter, doubled as needed
            probe = -0.5 * math.pi + (np.arange(64) + 0.5) * math.pi / 64
            r_out = np.full(n, self.entrance_pupil_diameter_mm) + 2 * np.abs(aim)
            for _ in range(12):
                still = passes(np.arange(n)[:, None], probe, r_out[:, None]).any(axis=1)
                if not still.any():
                    break
                r_out = np.where(still, 2 * r_out, r_out)

            def boundary(k, phi, bisections=_PUPIL_BISECTIONS):
                """The boundary radius along azimuths ``phi`` of points ``k`` (flat arrays) and the
                surface that limits it there."""
                lo, hi = np.zeros(len(k)), r_out[k].copy()
                found = np.zeros(len(k), bool)
                for j in range(1, _PUPIL_SCAN_STEPS + 1):
                    r = r_out[k] * (j / _PUPIL_SCAN_STEPS)
                    ok = passes(k, phi, r)
                    hi = np.where(~found & ~ok, r, hi)
                    found |= ~ok
                    lo = np.where(~found, r, lo)
                for _ in range(bisections):
                    mid = 0.5 * (lo + hi)
                    ok = passes(k, phi, mid)
                    lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
                return 0.5 * (lo + hi), self.lost_surface(*rays(k, phi, hi)[0])

            # corners: where the limiting surface changes between coarse azimuths
            m0 = _PUPIL_COARSE_AZIMUTHS
            coarse = -0.5 * math.pi + np.arange(m0 + 1) * math.pi / m0
            kk = np.repeat(np.arange(n), m0 + 1)
            _, limit = boundary(kk, np.tile(coarse, n), _CORNER_BISECTIONS)
            limit = limit.reshape(n, m0 + 1)
            pk, pj = np.nonzero(limit[:, 1:] != limit[:, :-1])
            lo, hi = coarse[pj], coarse[pj + 1]
            lim_lo = limit[pk, pj]
            for _ in range(_CORNER_BISECTIONS):
                mid = 0.5 * (lo + hi)
                _, lm = boundary(pk, mid, _CORNER_BISECTIONS)
                same = lm == lim_lo
                lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
            corners = 0.5 * (lo + hi)
            n_seg = 1 + (np.bincount(pk, minlength=n).max() if len(pk) else 0)
            edges = np.full((n, n_seg + 1), 0.5 * math.pi)
            edges[:, 0] = -0.5 * math.pi
            slot = np.zeros(n, int)
            for p, c in zip(pk, corners):  # pk is sorted by point, corners by azimuth within it
                slot[p] += 1
                edges[p, slot[p]] = c
            # the product quadrature
            u, v = np.polynomial.legendre.leggauss(n_azimuth)
            u, v = 0.5 * (u + 1.0), 0.5 * v
            a, b = edges[:, :-1, None], edges[:, 1:, None]
            phi = (a + (b - a) * u).reshape(n, -1)  # (n, m)
            dphi = ((b - a) * v).reshape(n, -1)
            m = phi.shape[1]
            radius, _ = boundary(np.repeat(np.arange(n), m), phi.ravel())
            radius = radius.reshape(n, m)
            t, w = np.polynomial.legendre.leggauss(n_radius)
            t, w = 0.5 * (t + 1.0), 0.5 * w
            r = radius[..., None] * t  # (n, m, k)
            ray, s = rays(np.arange(n)[:, None, None], phi[..., None], r)
            _, fy, _, _, _, _, ok, _, _ = self.trace(*ray, film_z_mm=film_z_mm)
            ok = np.asarray(ok) & np.isfinite(fy)
            # cos α dA / s²: dA = r dr dφ (the radius times the Gauss weights)
            weight = np.where(ok, ray[5] / s**2 * radius[..., None] ** 2 * t * w * dphi[..., None], 0.0)
            total = weight.sum(axis=(1, 2))
            centroid = (weight * np.where(ok, fy, 0.0)).sum(axis=(1, 2)) / total
        nan = np.where(alive, 1.0, np.nan)
        return PointImage(
            centroid_mm=(centroid * nan).reshape(shape),
            chief=chief,
            solid_angle_sr=(2 * total * nan).reshape(shape),
            azimuth_rad=phi.reshape(shape + (m,)),
            pupil_radius_mm=(radius * nan[:, None]).reshape(shape + (m,)),
        )


@dataclass(frozen=True)
class PointChiefRay:
    """The chief ray of object points at a finite distance (:meth:`Design.point_chief_ray`):
    ``height_mm`` on the film (lens frame y, NaN where it does not pass), ``aim_mm`` its height
    in the paraxial entrance pupil plane, ``alive`` whether it passes (shape of the points)."""

    height_mm: np.ndarray
    aim_mm: np.ndarray
    alive: np.ndarray


@dataclass(frozen=True)
class PointImage:
    """The image of object points (:meth:`Design.point_image`), shape of the points:
    ``centroid_mm`` the energy centroid's film height (lens frame y; x is 0 by symmetry),
    ``chief`` the chief ray, ``solid_angle_sr`` the solid angle of the real pupil seen from the
    point, ``pupil_radius_mm`` (..., m) the real pupil's boundary radius from the chief ray's
    aim point at the azimuths ``azimuth_rad`` (m,) (from +x toward +y, x ≥ 0)."""

    centroid_mm: np.ndarray
    chief: PointChiefRay
    solid_angle_sr: np.ndarray
    azimuth_rad: np.ndarray
    pupil_radius_mm: np.ndarray
