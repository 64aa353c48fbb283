"""The lens camera: a Python ``mi.Sensor`` that maps each film sample through the lens model.

Plugin name ``facadebench_lens`` (registered per variant by :func:`render.variant.set_variant`).
Distortion is exact at ray level: every sample's full-film pixel position goes through
``lens.unproject_components`` (:mod:`facadebench.camera`, the same arithmetic the adjustment and the
ground truth use), no pinhole image is resampled.

Per sample (see ``docs/conventions.md``):

1. ``position_sample`` is in [0, 1]^2 of the film's *crop window*; the full-film pixel is
   ``col = ps.x * crop_w + crop_offset_x``, ``row = ps.y * crop_h + crop_offset_y`` (pixel
   centres at ``i + 0.5``, origin at the top-left corner, row down).
2. ``lens.unproject_components(col, row, sensor=...)`` gives the ray direction ``(dx, dy, -1)``
   in the photogrammetric camera frame (x right, y up, z back; the camera looks along -z).
3. World: ``d_world = R_wc d``, origin ``X0`` (``x_cam = R_wc^T (X - X0)``).

Optional thin-lens defocus (``f_number > 0``): aperture radius ``A = focal_mm / (2 N)``; the
aperture disc (in the camera's xy plane through X0) is sampled with ``aperture_sample``
(concentric map); every ray of a pixel passes through the point of its chief ray at depth
``focus_distance_m`` along the optical axis, so a point in the focus plane images exactly where
the pinhole model puts it, and the blur of other points is centred on their chief ray.

Properties (all set by :func:`sensor_dict`):

=====================  ==========================================================================
``lens_model``         a registered lens model (:data:`facadebench.camera.LENS_MODELS`)
``lens_<param>``       every parameter of that model, e.g. ``lens_c_mm``, ``lens_k1``
``pixel_pitch_mm``     pixel pitch of the film (the film's size is the sensor's size in pixels)
``to_world``           Mitsuba camera-to-world transform (x left, y up, z forward):
                       ``[R_wc diag(-1, 1, -1) | X0]``
``f_number``           0: pinhole (default)
``focus_distance_m``   focus distance along the optical axis (needed when f_number > 0)
``focal_mm``           focal length for the aperture radius (default: the lens's own)
``iterations``         Newton steps of iterative lens inverses (default: the fewest that reach
                       1e-5 px over the image, ``lens.traced_iterations``)
=====================  ==========================================================================

Every number that depends on the lens or the pose is a ``dr.opaque`` value: a new lens or a
new station reuses the compiled kernel (the sensor format is a literal; a new image size is a
new kernel anyway). Ray differentials are not computed (``has_differentials = False``):
Mitsuba 3's textures do not filter by footprint, and the path integrator only scales them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import LENS_MODELS, LensModel, Sensor, lens_from_dict
from facadebench.scenes import frames

from . import variant as _variant  # noqa: F401  (configures libLLVM before drjit is imported)

__all__ = [
    "PLUGIN",
    "defocus_radius_px",
    "film_and_sampler",
    "lens_focal_mm",
    "mitsuba_to_world",
    "register",
    "register_sensor_plugin",
    "sensor_dict",
]

PLUGIN = "facadebench_lens"

_classes: dict[str, type] = {}


def lens_focal_mm(lens: LensModel, sensor: Sensor) -> float:
    """Focal length of a lens in mm (the model's ``focal_mm``: brown c; opencv the mean of fx,
    fy times the pitch)."""
    return lens.focal_mm(sensor)


def defocus_radius_px(
    lens: LensModel,
    sensor: Sensor,
    p_cam: ArrayLike,
    *,
    f_number: float,
    focus_distance_m: float,
    focal_mm: float | None = None,
) -> np.ndarray:
    """Radius (px) of the defocus blur disc (circle of confusion) of camera-frame points
    ``p_cam`` (..., 3) m (photogrammetric frame, z back) for the thin lens of this sensor:
    aperture radius ``A = focal_mm / (2 N)`` (default the lens's focal length), focus at depth
    ``F = focus_distance_m`` along the axis (0: infinity), a point at depth ``z = -z_cam``:

        r = A |1/F - 1/z| * s,

    the thin-lens formula (``r = (D/2) v |1/F - 1/z|`` with the image distance v) with the
    disc's radius in normalised image coordinates ``A |1/F - 1/z|`` taken to pixels by the
    lens model's local scale s at the point (the square root of the Jacobian determinant of
    pixel over normalised coordinates: ``c / pitch`` on the axis, the distortion's stretch off
    it). A ray of the sensor through aperture point a (the sampler's disc) and the chief ray's
    point at depth F meets the plane at depth z at normalised offset ``a (1/F - 1/z)`` from
    the chief ray: the blur disc is exactly this one, centred on the pinhole image (principal
    point offset included). 0 for ``f_number == 0`` (pinhole); NaN behind the camera.
    """
    p = np.asarray(p_cam, dtype=float)
    if f_number < 0:
        raise ValueError("f_number must be >= 0")
    out_shape = p.shape[:-1]
    if f_number == 0:
        return np.zeros(out_shape)
    f_mm = lens_focal_mm(lens, sensor) if focal_mm is None else float(focal_mm)
    A_m = f_mm / (2.0 * float(f_number)) * 1e-3
    z = -p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_F = 0.0 if focus_distance_m <= 0 else 1.0 / float(focus_distance_m)
        r_norm = A_m * np.abs(inv_F - 1.0 / z)
        xn, yn = p[..., 0] / z, p[..., 1] / z  # normalised coordinates (direction (xn, yn, -1))
    h = 1e-6
    base = np.stack([xn, yn, -np.ones_like(xn)], axis=-1)
    q0 = lens.project(base, sensor=sensor, on_failure="nan")
    qx = lens.project(base + [h, 0.0, 0.0], sensor=sensor, on_failure="nan")
    qy = lens.project(base + [0.0, h, 0.0], sensor=sensor, on_failure="nan")
    jx, jy = (qx - q0) / h, (qy - q0) / h
    scale = np.sqrt(np.abs(jx[..., 0] * jy[..., 1] - jx[..., 1] * jy[..., 0]))
    return np.where(z > 0, r_norm * scale, np.nan)


def mitsuba_to_world(X0: ArrayLike, R_wc: ArrayLike) -> np.ndarray:
    """4x4 camera-to-world matrix in Mitsuba's camera frame (x left, y up, z forward)."""
    M = np.eye(4)
    M[:3, :3] = np.asarray(R_wc, float) @ frames.MITSUBA_FROM_PHOTO  # photo_from_mitsuba = same
    M[:3, 3] = np.asarray(X0, float)
    return M


def film_and_sampler(
    sensor: Sensor,
    *,
    spp: int,
    seed: int = 0,
    sampler: str = "ldsampler",
    crop: tuple[int, int, int, int] | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``film`` and ``sampler`` entries of a sensor dict (:func:`sensor_dict`): ``hdrfilm``
    of the sensor's size with a **box** filter, ``rgb`` (``luminance`` in a mono variant)
    float32, an optional crop window ``(offset_x, offset_y, width, height)`` px; ``sampler``
    with ``spp`` samples per pixel and ``seed``."""
    import mitsuba as mi

    mono = "_mono" in (mi.variant() or "")
    film = {
        "type": "hdrfilm",
        "width": int(sensor.width_px),
        "height": int(sensor.height_px),
        "pixel_format": "luminance" if mono else "rgb",
        "component_format": "float32",
        "rfilter": {"type": "box"},
        "sample_border": False,
    }
    if crop is not None:
        ox, oy, cw, ch = (int(c) for c in crop)
        if not (
            0 <= ox
            and 0 <= oy
            and cw > 0
            and ch > 0
            and ox + cw <= sensor.width_px
            and oy + ch <= sensor.height_px
        ):
            raise ValueError(
                f"crop window {crop} does not fit the {sensor.width_px} x {sensor.height_px} film"
            )
        film.update(crop_offset_x=ox, crop_offset_y=oy, crop_width=cw, crop_height=ch)
    return film, {"type": sampler, "sample_count": int(spp), "seed": int(seed)}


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
    """A ``mi.load_dict`` entry for the lens sensor with its film and sampler.

    ``lens``: a :mod:`facadebench.camera` model with plain numbers; ``sensor``: its format (the film
    is ``width_px`` x ``height_px``); ``X0`` (3,) m and ``R_wc`` (3, 3): exterior orientation
    (photogrammetric convention). ``crop``: ``(offset_x, offset_y, width, height)`` in pixels
    of a crop window, or None for the full film. The film is ``hdrfilm`` with a **box**
    reconstruction filter, pixel format ``rgb`` (``luminance`` in a mono variant), float32; the sampler is ``sampler`` with
    ``spp`` samples per pixel and ``seed``.
    """
    if f_number < 0:
        raise ValueError("f_number must be >= 0")
    if f_number > 0 and not focus_distance_m > 0:
        raise ValueError("focus_distance_m must be > 0 when f_number > 0 (thin-lens defocus)")
    import mitsuba as mi

    film, sampler_d = film_and_sampler(sensor, spp=spp, seed=seed, sampler=sampler, crop=crop)
    d = {
        "type": PLUGIN,
        "lens_model": lens.name,
        "pixel_pitch_mm": float(sensor.pixel_pitch_mm),
        "to_world": mi.ScalarTransform4d(mitsuba_to_world(X0, R_wc)),
        "f_number": float(f_number),
        "focus_distance_m": float(focus_distance_m),
        "focal_mm": float(lens_focal_mm(lens, sensor) if focal_mm is None else focal_mm),
        "film": film,
        "sampler": sampler_d,
    }
    if iterations is None:  # the fewest Newton steps that reach 1e-5 px over this image
        iterations = lens.traced_iterations(sensor=sensor)
    d["iterations"] = int(iterations)
    for name, value in lens.to_dict().items():
        d[f"lens_{name}"] = float(value)
    return d


def _define_class():
    import drjit as dr
    import mitsuba as mi

    def opaque(v):
        return dr.opaque(mi.Float, float(v))

    class LensSensor(mi.Sensor):
        """Python sensor: film sample -> pixel -> lens model -> world ray (module docstring)."""

        def __init__(self, props):
            mi.Sensor.__init__(self, props)
            if "lens_model" not in props:
                raise ValueError(f"{PLUGIN}: property lens_model missing; known: {sorted(LENS_MODELS)}")
            model = props.get("lens_model")
            if model not in LENS_MODELS:
                raise ValueError(f"{PLUGIN}: unknown lens_model {model!r}; known: {sorted(LENS_MODELS)}")
            cls = LENS_MODELS[model]
            missing = [n for n in cls.param_names if f"lens_{n}" not in props]
            if missing:
                raise ValueError(
                    f"{PLUGIN}: lens model {model!r} needs properties "
                    + ", ".join(f"lens_{n}" for n in missing)
                )
            self.lens_plain = lens_from_dict(
                model, {n: float(props.get(f"lens_{n}")) for n in cls.param_names}
            )
            self.lens = self.lens_plain.map_params(opaque)
            size = self.film().size()
            self.format = Sensor(
                width_px=int(size[0]),
                height_px=int(size[1]),
                pixel_pitch_mm=float(props.get("pixel_pitch_mm")),
            )
            it = props.get("iterations", -1)
            self.iterations = None if int(it) < 0 else int(it)

            M = np.array(props.get("to_world", mi.ScalarTransform4f()).matrix, dtype=float)
            R = M[:3, :3] @ frames.MITSUBA_FROM_PHOTO  # R_wc (photo frame)
            self.X0_plain = M[:3, 3].copy()
            self.R_plain = R
            self.R = [[opaque(R[i, j]) for j in range(3)] for i in range(3)]
            self.X0 = [opaque(M[i, 3]) for i in range(3)]

            self.f_number = float(props.get("f_number", 0.0))
            self.focus_m = float(props.get("focus_distance_m", 0.0))
            focal_mm = float(props.get("focal_mm", lens_focal_mm(self.lens_plain, self.format)))
            self.thin_lens = self.f_number > 0
            if self.thin_lens:
                if not self.focus_m > 0:
                    raise ValueError(f"{PLUGIN}: focus_distance_m must be > 0 when f_number > 0")
                self.aperture_m = focal_mm / (2.0 * self.f_number) * 1e-3
                self.aperture_o = opaque(self.aperture_m)
                self.focus_o = opaque(self.focus_m)
            else:
                self.aperture_m = 0.0
            self.m_needs_sample_3 = self.thin_lens

        # -- helpers -----------------------------------------------------------------------

        def _rotate(self, x, y, z):
            R = self.R
            return mi.Vector3f(
                R[0][0] * x + R[0][1] * y + R[0][2] * z,
                R[1][0] * x + R[1][1] * y + R[1][2] * z,
                R[2][0] * x + R[2][1] * y + R[2][2] * z,
            )

        def pixel_from_sample(self, position_sample):
            """Full-film pixel ``(col, row)`` of a position sample in [0,1]^2 of the crop."""
            film = self.film()
            cs, co = film.crop_size(), film.crop_offset()
            col = position_sample.x * float(cs[0]) + float(co[0])
            row = position_sample.y * float(cs[1]) + float(co[1])
            return col, row

        # -- the Sensor interface ----------------------------------------------------------

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            wavelengths, weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), sample1, active)
            col, row = self.pixel_from_sample(sample2)
            dx, dy, dz = self.lens.unproject_components(
                col, row, sensor=self.format, iterations=self.iterations
            )
            if self.thin_lens:
                a = mi.warp.square_to_uniform_disk_concentric(sample3) * self.aperture_o
                # point of the chief ray at depth F along the optical axis (dz = -1)
                f = self.focus_o / (-dz)
                px, py, pz = dx * f, dy * f, dz * f
                origin = mi.Point3f(self.X0[0], self.X0[1], self.X0[2]) + self._rotate(a.x, a.y, a.x * 0.0)
                d = self._rotate(px - a.x, py - a.y, pz)
            else:
                origin = mi.Point3f(self.X0[0], self.X0[1], self.X0[2])
                d = self._rotate(dx, dy, dz)
            ray = mi.Ray3f(origin, dr.normalize(d), time, wavelengths)
            return ray, weight

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
            rd = mi.RayDifferential3f(ray)
            rd.has_differentials = False
            return rd, weight

        def bbox(self):
            p = mi.ScalarPoint3f(*[float(v) for v in self.X0_plain])
            return mi.ScalarBoundingBox3f(p)

        def to_string(self):
            return (
                f"LensSensor[lens={self.lens_plain!r}, format={self.format!r}, "
                f"X0={self.X0_plain.tolist()}, f_number={self.f_number}, "
                f"focus_distance_m={self.focus_m}]"
            )

    return LensSensor


def register_sensor_plugin(plugin: str, define: Callable[[], type], classes: dict[str, type]) -> type:
    """Register the Python sensor class ``define()`` as Mitsuba plugin ``plugin`` for the current
    variant, once per variant (``classes``: the caller's cache by variant); returns the class."""
    import mitsuba as mi

    v = mi.variant()
    if v is None or v.startswith("scalar_"):
        raise RuntimeError(f"{plugin}: set a JIT variant first (render.variant.set_variant)")
    if v not in classes:
        cls = define()
        mi.register_sensor(plugin, lambda props: cls(props))
        classes[v] = cls
    return classes[v]


def register() -> type:
    """Register ``facadebench_lens`` for the current variant (idempotent); returns the class."""
    return register_sensor_plugin(PLUGIN, _define_class, _classes)
