"""The lens layer's common ground: the sensor format, the lens-model base class, Newton.

Frames and units (see :mod:`facadebench.scenes.frames` and docs/conventions.md):

* Camera frame (photogrammetric): x right, y up in the image, z backward; the camera looks
  along -z, so a point in front of the camera has ``z_cam < 0``.  Any length unit (the models
  only use ratios of camera coordinates).
* Pixels ``(col, row)``: origin at the top-left *corner* of the top-left pixel, pixel centres
  at ``i + 0.5``.  Photo coordinates in mm: origin at the image centre, x right, y up,
  ``x = (col - W/2) * pitch``, ``y = (H/2 - row) * pitch``.

:class:`LensModel` is the base class of every lens model (one module per model:
:mod:`facadebench.camera.brown`, :mod:`facadebench.camera.opencv`,
:mod:`facadebench.camera.opencv_fisheye`, :mod:`facadebench.camera.metashape`); its docstring lists what a
model provides.  A model owns everything that depends on it; no code outside the model's own
module tests a model's name or class.  The models are registered by name in
:data:`facadebench.camera.registry.LENS_MODELS`.

Write-once arithmetic: the core of each model is written on separate components with only
``+ - * /`` and data-independent control flow, so the same functions run on numpy arrays (the
adjustment, the ground truth) and on Dr.Jit arrays (traced into the render kernel, with the lens
fields set to ``dr.opaque(mi.Float, value)``; see :meth:`LensModel.map_params`).  The entry
points for both array types are ``lens.unproject_components`` and ``lens.project_components``;
with numpy input they iterate to convergence and check it (:func:`newton_2d`), with any other
array type they run a fixed number of Newton steps (no data-dependent control flow is possible
in a traced kernel).  Such components are annotated :data:`Components` (numpy or Dr.Jit arrays).

All numpy-facing functions take arrays with arbitrary leading axes ``(...)`` and return new
float64 arrays.  Nothing here keeps state; lens and sensor objects are frozen.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import ArrayLike

from facadebench.scenes import frames

__all__ = [
    "LensInverseError",
    "Sensor",
    "LensModel",
    "ColmapCamera",
    "Components",
    "check_fields",
    "newton_2d",
    "stack2",
    "stack_jacobian",
    "split_points",
    "split_pixels",
    "NEWTON_STEP_TOL_PX",
    "INVERSE_TOL_PX",
    "MAX_NEWTON_ITERATIONS",
    "TRACED_NEWTON_ITERATIONS",
]

#: Newton iterations of the numpy path stop once every step is below this (pixels).
NEWTON_STEP_TOL_PX = 1e-10
#: An iterative inverse must reproduce its input to this (pixels), checked by re-evaluating the
#: forward direction; otherwise :class:`LensInverseError` is raised.
INVERSE_TOL_PX = 1e-6
#: Iteration cap of the numpy path.
MAX_NEWTON_ITERATIONS = 50
#: Fixed Newton iteration count of the traced (non-numpy, e.g. Dr.Jit) path.  Newton converges
#: quadratically from the distorted point; for distortion of a few hundred pixels in the corners
#: it reaches float32 precision in 3-4 steps, 8 leaves a wide margin.
TRACED_NEWTON_ITERATIONS = 8

#: The type of the components the ``*_components`` functions take and return: numpy arrays or
#: numbers (float64; the adjustment, the ground truth) *or* Dr.Jit arrays (float32; traced into
#: the render kernel), all broadcastable.  Dr.Jit is not imported here, so this is ``Any``.
Components = Any  # numpy or Dr.Jit arrays


class LensInverseError(ValueError):
    """An iterative lens inverse did not converge to :data:`INVERSE_TOL_PX` for some points."""


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def _is_numpy(*values) -> bool:
    """True when every value is a numpy array / numpy scalar / Python number (the numpy path)."""
    return all(isinstance(v, (np.ndarray, np.generic, numbers.Number)) for v in values)


def _as_float_arrays(*values):
    """Convert numpy-path components to broadcast float64 arrays."""
    return np.broadcast_arrays(*[np.asarray(v, dtype=np.float64) for v in values])


def newton_2d(
    fun: Callable[[Components, Components], tuple[Components, ...]],
    target_a: Components,
    target_b: Components,
    *,
    scale_a: Components,
    scale_b: Components,
    iterations: int | None,
    on_failure: str,
    what: str,
) -> tuple[Components, Components]:
    """Solve ``fun(a, b)[:2] == (target_a, target_b)`` by Newton's method, starting at the target.

    ``fun(a, b) -> (fa, fb, dfa_da, dfa_db, dfb_da, dfb_db)`` (components, same array type).
    ``scale_a``, ``scale_b`` convert a difference in ``a``/``b`` to pixels (numpy path only;
    scalars, Dr.Jit ones on a lens from :meth:`LensModel.map_params`).  Returns ``(a, b)``.

    numpy path, ``iterations is None``: iterate until every step is below
    :data:`NEWTON_STEP_TOL_PX` (at most :data:`MAX_NEWTON_ITERATIONS`), then check every finite
    point by re-evaluating ``fun``: the residual must be below :data:`INVERSE_TOL_PX` and the
    Jacobian orientation-preserving, determinant and trace positive (a root on a folded branch
    of the model is no inverse).
    Failures raise :class:`LensInverseError` (``on_failure="raise"``) or become NaN
    (``on_failure="nan"``).  Non-finite targets give NaN without error.
    Otherwise (a fixed ``iterations``, or a non-numpy array type): exactly that many steps
    (:data:`TRACED_NEWTON_ITERATIONS` by default), no check.
    """
    if on_failure not in ("raise", "nan"):
        raise ValueError(f"on_failure must be 'raise' or 'nan', not {on_failure!r}")
    numpy_path = _is_numpy(target_a, target_b)
    if not numpy_path or iterations is not None:
        n = TRACED_NEWTON_ITERATIONS if iterations is None else int(iterations)
        a, b = target_a, target_b
        for _ in range(n):
            fa, fb, j11, j12, j21, j22 = fun(a, b)
            ea, eb = fa - target_a, fb - target_b
            inv_det = 1.0 / (j11 * j22 - j12 * j21)
            a = a - (j22 * ea - j12 * eb) * inv_det
            b = b - (j11 * eb - j21 * ea) * inv_det
        return a, b

    target_a, target_b = _as_float_arrays(target_a, target_b)
    finite = np.isfinite(target_a) & np.isfinite(target_b)
    a, b = target_a.copy(), target_b.copy()
    with np.errstate(all="ignore"):
        for _ in range(MAX_NEWTON_ITERATIONS):
            fa, fb, j11, j12, j21, j22 = fun(a, b)
            ea, eb = fa - target_a, fb - target_b
            det = j11 * j22 - j12 * j21
            da = (j22 * ea - j12 * eb) / det
            db = (j11 * eb - j21 * ea) / det
            a, b = a - da, b - db
            step = np.maximum(np.abs(da * scale_a), np.abs(db * scale_b))[finite]
            if np.all(step < NEWTON_STEP_TOL_PX):  # NaN (diverged) never passes
                break
        fa, fb, j11, j12, j21, j22 = fun(a, b)
        err = np.hypot((fa - target_a) * scale_a, (fb - target_b) * scale_b)
        det = j11 * j22 - j12 * j21
        # a solution where the model folds over (det <= 0) or turns the image half round
        # (trace <= 0: e.g. x̄(1 + K1 r²) with K1 < 0 beyond its maximum, on the far side) is
        # a root of the equations but not the inverse: a real lens has J close to identity
        good = (err < INVERSE_TOL_PX) & (det > 0) & (j11 + j22 > 0)
    bad = finite & ~good
    if np.any(bad):
        if on_failure == "raise":
            n_bad = int(np.count_nonzero(bad))
            worst = np.where(np.isfinite(err[bad]), err[bad], np.inf).max()
            raise LensInverseError(
                f"{what}: the iterative inverse did not converge for {n_bad} of {bad.size} "
                f"points (worst residual {worst:.3g} px, tolerance {INVERSE_TOL_PX:g} px); "
                "the distortion is too strong to invert there (the model folds over)"
            )
        a = np.where(bad, np.nan, a)
        b = np.where(bad, np.nan, b)
    a = np.where(finite, a, np.nan)
    b = np.where(finite, b, np.nan)
    return a, b


def stack2(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Stack two (...) arrays into (..., 2)."""
    return np.stack(np.broadcast_arrays(a, b), axis=-1)


def stack_jacobian(rows: Sequence[Sequence[ArrayLike]]) -> np.ndarray:
    """``rows``: list of 2 lists of P broadcastable arrays -> array (..., 2, P)."""
    flat = np.broadcast_arrays(*[np.asarray(e, dtype=np.float64) for row in rows for e in row])
    n_cols = len(rows[0])
    return np.stack(flat, axis=-1).reshape(flat[0].shape + (2, n_cols))


def split_points(p_cam: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame points (..., 3) -> float64 components ``(x, y, z)`` (...) each."""
    p = np.asarray(p_cam, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"p_cam must have shape (..., 3), got {p.shape}")
    return p[..., 0], p[..., 1], p[..., 2]


def split_pixels(pixel: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) -> float64 components ``(col, row)`` (...) each."""
    q = np.asarray(pixel, dtype=np.float64)
    if q.shape[-1:] != (2,):
        raise ValueError(f"pixel must have shape (..., 2), got {q.shape}")
    return q[..., 0], q[..., 1]


def _in_front(z):
    """numpy: NaN where a point is not in front of the camera (z_cam >= 0), else 1."""
    return np.where(np.asarray(z) < 0, 1.0, np.nan)


# --------------------------------------------------------------------------------------------
# sensor
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sensor:
    """Sensor format: ``width_px`` x ``height_px`` square pixels of ``pixel_pitch_mm``.

    Pixel ``(col, row)`` origin at the top-left corner of the top-left pixel (pixel centres at
    ``i + 0.5``); photo coordinates in mm from the image centre, x right, y up.
    """

    width_px: int
    height_px: int
    pixel_pitch_mm: float

    def __post_init__(self):
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v <= 0:
                raise ValueError(f"Sensor.{name} must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        p = self.pixel_pitch_mm
        if isinstance(p, bool) or not isinstance(p, numbers.Real) or not (p > 0 and math.isfinite(p)):
            raise ValueError(f"Sensor.pixel_pitch_mm must be a positive number, got {p!r}")
        object.__setattr__(self, "pixel_pitch_mm", float(p))

    @property
    def width_mm(self) -> float:
        """Sensor width in mm."""
        return self.width_px * self.pixel_pitch_mm

    @property
    def height_mm(self) -> float:
        """Sensor height in mm."""
        return self.height_px * self.pixel_pitch_mm

    @property
    def half_diagonal_mm(self) -> float:
        """Distance from the image centre to a corner, mm."""
        return 0.5 * math.hypot(self.width_mm, self.height_mm)

    def corner_pixels(self) -> np.ndarray:
        """The four outer image corners (4, 2) in pixels: (0,0), (W,0), (W,H), (0,H)."""
        W, H = float(self.width_px), float(self.height_px)
        return np.array([[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]])

    def photo_from_pixel(self, pixel: ArrayLike) -> np.ndarray:
        """Pixel coordinates (..., 2) ``(col, row)`` -> photo coordinates (..., 2) mm."""
        return frames.photo_from_pixel(
            pixel, width_px=self.width_px, height_px=self.height_px, pixel_pitch_mm=self.pixel_pitch_mm
        )

    def pixel_from_photo(self, photo: ArrayLike) -> np.ndarray:
        """Photo coordinates (..., 2) mm -> pixel coordinates (..., 2) ``(col, row)``."""
        return frames.pixel_from_photo(
            photo, width_px=self.width_px, height_px=self.height_px, pixel_pitch_mm=self.pixel_pitch_mm
        )

    def photo_xy_from_pixel(self, col: Components, row: Components) -> tuple[Components, Components]:
        """Component form of :meth:`photo_from_pixel` (numpy or Dr.Jit arrays): -> (x, y) mm."""
        return (col - 0.5 * self.width_px) * self.pixel_pitch_mm, (
            0.5 * self.height_px - row
        ) * self.pixel_pitch_mm

    def pixel_from_photo_xy(self, x: Components, y: Components) -> tuple[Components, Components]:
        """Component form of :meth:`pixel_from_photo` (numpy or Dr.Jit arrays): -> (col, row)."""
        inv = 1.0 / self.pixel_pitch_mm
        return x * inv + 0.5 * self.width_px, 0.5 * self.height_px - y * inv


# --------------------------------------------------------------------------------------------
# common base
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ColmapCamera:
    """A COLMAP FULL_OPENCV camera (COLMAP pixel convention) and how well it matches the lens."""

    params: tuple[float, ...]  # in the order of COLMAP's `model` (FULL_OPENCV: fx, fy, cx, cy, k1-k6 ...)
    max_error_px: float  # 0 for an exact export; the fit's maximum over the image else
    exact: bool
    model: str = "FULL_OPENCV"  # COLMAP's camera model name (e.g. OPENCV_FISHEYE)


@dataclass(frozen=True)
class OpenCVLayout:
    """How a lens model stands in an OpenCV camera file (``cv::FileStorage``:
    ``camera_matrix`` from ``fx_px, fy_px, cx_px, cy_px``, then ``distortion_coefficients``):
    ``terms`` the model's distortion parameters in OpenCV's ``distCoeffs`` order,
    ``lengths`` the numbers of coefficients a file may hold (ascending; the writer writes the
    shortest of ``written_lengths`` that holds every non-zero term), ``fisheye`` whether it is
    ``cv2.fisheye``'s model (the file's ``fisheye_model`` flag)."""

    terms: tuple[str, ...]
    lengths: tuple[int, ...]
    written_lengths: tuple[int, ...]
    fisheye: bool = False


class LensModel:
    """Base class of the lens models: a frozen dataclass of the parameters plus the model's code.

    **Writing a lens model** (a ``@dataclass(frozen=True)`` subclass, one field per parameter
    plus, for a model with fixed state, fields with ``metadata={"param": False}``;
    register it with :func:`facadebench.camera.registry.register_lens_model`).  Class
    attributes:

    ``name``
        the registry key (scene TOML ``lens = ...``, camera JSON ``"model"``).
    ``param_names``
        the parameters in vector order: exactly the dataclass fields, in field order.
    ``param_units``
        ``{parameter: unit}`` for every parameter (e.g. ``"mm"``, ``"px"``, ``"mm^-2"``, ``"1"``).
    ``groups``
        self-calibration groups ``{group: parameters}`` (the adjustment frees groups by name).
    ``ap_presets``
        named self-calibration presets ``{preset: groups}`` (``--ap NAME``); unique over all
        registered models.
    ``auto_groups``
        the groups ``--ap auto`` starts from before it removes the parameters the data cannot
        determine (:mod:`facadebench.adjust.selfcal`); default (None): every group.
    ``required_params``
        what a camera JSON, a scene file or :func:`~facadebench.camera.registry.lens_from_dict`
        must give (the others take their dataclass defaults, 0); default: the fields without a
        default value.
    ``positive_params``
        parameters that must be > 0 (checked on construction with plain numbers).
    ``unproject_is_iterative``
        True when pixel -> ray is a Newton iteration (the renderer then traces
        :meth:`traced_iterations` steps).
    ``reprojection_is_iterative``
        True when the model's :meth:`residual` is *not* the reprojection error (a correction
        model: the projection is a Newton iteration); :meth:`reprojection_jacobians` then
        differentiates the projection implicitly through :meth:`pixel_jacobian`, and an
        adjustment may start on :meth:`residual` where the projection fails.
    ``residual_colrow_sign``
        ``(s_col, s_row)``: ``s · residual`` is along (col, row) as projection − measurement
        (1, 1 for a reprojection residual).
    ``adjustable``
        False for a truth-only model (a traced lens design): an adjustment refuses it, and
        fits of parametric models to lenses (``facadebench lens``) skip it.  Default True.
    ``opencv_layout``
        None (default: the model is no OpenCV camera), or its :class:`OpenCVLayout` (an
        OpenCV camera file, :mod:`facadebench.formats.opencv_yaml`, holds it exactly).
    ``scene_table``
        None (default: a scene gives the parameters in ``[camera.params]``), or the name of the
        model's own scene table ``[camera.NAME]``, read by the classmethod
        ``from_scene_table(table, *, read_design)`` (``table`` a
        :class:`facadebench.scenes.loader.Table`; ``read_design`` the lens-design reader of
        :mod:`facadebench.formats.prescription`: the lens layer reads no files itself).  Such a
        model's camera JSON holds ``record()`` under the same name, read back by the classmethod
        ``from_record(rec, *, where)``.  A truth-only one (``adjustable`` False) also images
        camera-frame points (m) with ``point_images(p_cam_m, *, sensor)`` -> ``(energy
        centroid, chief ray point)`` and names the model fitted to it, ``nominal_model``
        (render/truth_files.py).
    ``perturbation_floor``
        ``{parameter: value}``: absolute floor (parameter unit) of the random perturbation of
        free initial values in synthetic networks (default none: 1 % of the value).

    Methods a model writes (numpy or Dr.Jit components for the ``*_components`` ones):

    ``project_components(x, y, z, *, sensor, iterations=None, on_failure="raise")``
        camera-frame components (z < 0) -> pixel ``(col, row)``; iterative ones use
        :func:`newton_2d`.
    ``unproject_components(col, row, *, sensor, iterations=None, on_failure="raise")``
        pixel -> ray direction components ``(dx, dy, dz)`` with ``dz = -1``.
    ``pinhole_components(x, y, z, *, sensor)``
        the same focal length and principal point without distortion -> ``(col, row)``.
    ``residual_jacobians(pixel_measured, p_cam, *, sensor)``
        the model's observation equation ``r`` (..., 2) px, zero at the truth, with its
        Jacobians ``J_pcam`` (..., 2, 3) and ``J_params`` (..., 2, P); for a model whose
        residual is the reprojection error, ``project(p_cam) − pixel_measured`` along (col, row).
    ``focal_mm(sensor)``
        the focal length in mm (the thin-lens aperture, the printed value).
    ``perturbed_prior(*, c_error_mm, principal_point_error_mm, distortion_error, sensor)``
        the lens off by a calibration's errors (:class:`facadebench.scenes.scene.PriorCalibration`).
    ``printed_prior(focal_mm, sensor)`` (classmethod)
        the lens a user knows from the printed focal length alone.
    ``pixel_jacobian(pixel_measured, p_cam, *, J_params, sensor)``
        only when ``reprojection_is_iterative``: ∂residual/∂(col, row) (..., 2, 2).

    and optionally ``field_mask(x, y, z)`` with ``max_field_rad()`` (where :meth:`project`
    maps points; default in front of the camera, π/2; a fisheye overrides both),
    ``for_sensor(old, new)`` (models in pixels rescale; default unchanged),
    ``residual`` (without the Jacobians), ``colmap_camera(sensor)`` (default: a least-squares
    FULL_OPENCV fit) and ``focal_px(sensor)`` (default ``focal_mm / pitch``).
    """

    name: ClassVar[str]
    param_names: ClassVar[tuple[str, ...]]
    param_units: ClassVar[Mapping[str, str]]
    groups: ClassVar[Mapping[str, tuple[str, ...]]]
    ap_presets: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType({})
    auto_groups: ClassVar[tuple[str, ...] | None] = None
    required_params: ClassVar[tuple[str, ...]]
    positive_params: ClassVar[tuple[str, ...]] = ()
    unproject_is_iterative: ClassVar[bool] = False
    reprojection_is_iterative: ClassVar[bool] = False
    residual_colrow_sign: ClassVar[tuple[float, float]] = (1.0, 1.0)
    perturbation_floor: ClassVar[Mapping[str, float]] = MappingProxyType({})
    adjustable: ClassVar[bool] = True
    scene_table: ClassVar[str | None] = None
    opencv_layout: ClassVar[OpenCVLayout | None] = None
    #: the Mitsuba sensor plugin that renders the model (render/: ``facadebench_lens`` maps a
    #: pixel through ``unproject_components``; ``facadebench_traced`` traces a lens design)
    sensor_plugin: ClassVar[str] = "facadebench_lens"

    def __post_init__(self):
        for n in self.param_names:
            v = getattr(self, n)
            if isinstance(v, bool):
                raise ValueError(f"{self.name} lens: parameter {n!r} must be a number, got {v!r}")
            if isinstance(v, numbers.Real):  # a Dr.Jit (opaque) value passes unchecked
                v = float(v)
                if not math.isfinite(v):
                    raise ValueError(f"{self.name} lens: parameter {n!r} must be finite, got {v!r}")
                if n in self.positive_params and not v > 0:
                    raise ValueError(f"{self.name} lens: parameter {n!r} must be positive, got {v!r}")
                object.__setattr__(self, n, v)

    # ---- parameter vector -------------------------------------------------------------------

    def to_vector(self) -> np.ndarray:
        """Parameters as a float64 vector (P,) in the order of :attr:`param_names`."""
        return np.array([float(getattr(self, n)) for n in self.param_names], dtype=np.float64)

    @classmethod
    def from_vector(cls, v: ArrayLike) -> Self:
        """Inverse of :meth:`to_vector`: a vector (P,) in :attr:`param_names` order -> lens."""
        v = np.asarray(v, dtype=np.float64)
        if v.shape != (len(cls.param_names),):
            raise ValueError(
                f"{cls.name} lens: expected a vector of {len(cls.param_names)} parameters "
                f"{cls.param_names}, got shape {v.shape}"
            )
        return cls(**{n: float(x) for n, x in zip(cls.param_names, v)})

    def scene_entries(self) -> dict[str, Any]:
        """What a scene's ``[camera]`` table holds of this lens beside ``lens``: by default
        ``{"params": to_dict()}``; a model with a :attr:`scene_table` writes that table."""
        return {"params": self.to_dict()}

    def to_dict(self) -> dict[str, float]:
        """Parameters as ``{name: float}`` in :attr:`param_names` order (see :func:`lens_from_dict`)."""
        return {n: float(getattr(self, n)) for n in self.param_names}

    def replace(self, **changes: float) -> Self:
        """A copy with the named parameters changed; unknown names raise ValueError."""
        for k in changes:
            if k not in self.param_names:
                raise ValueError(
                    f"{self.name} lens: unknown parameter {k!r}; parameters are {self.param_names}"
                )
        return dataclasses.replace(self, **changes)

    def map_params(self, fn: Callable[[float], Any]) -> Self:
        """A copy with ``fn(value)`` for every parameter, e.g. ``lambda v: dr.opaque(mi.Float, v)``.

        The result is meant for :meth:`unproject_components` / :meth:`project_components` on
        Dr.Jit arrays; numpy-facing methods need plain numbers.
        """
        return dataclasses.replace(self, **{n: fn(getattr(self, n)) for n in self.param_names})

    @classmethod
    def group_indices(cls, *group_names: str) -> tuple[int, ...]:
        """Indices into :attr:`param_names` of the parameters of the named groups, sorted."""
        idx = set()
        for g in group_names:
            if g not in cls.groups:
                raise ValueError(
                    f"{cls.name} lens: unknown parameter group {g!r}; groups are {tuple(cls.groups)}"
                )
            idx.update(cls.param_names.index(n) for n in cls.groups[g])
        return tuple(sorted(idx))

    # ---- numpy-facing wrappers ---------------------------------------------------------------

    def project(self, p_cam: ArrayLike, *, sensor: Sensor, on_failure: str = "raise") -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2) ``(col, row)`` through the full model.

        ``p_cam`` in the photogrammetric camera frame (x right, y up, z backward), any length
        unit; points outside the model's field (:meth:`field_mask`; by default not in front of
        the camera, ``z_cam >= 0``) give NaN.  Iterative models
        raise :class:`LensInverseError` where the inverse does not converge to
        :data:`INVERSE_TOL_PX` (``on_failure="nan"``: NaN there instead).
        """
        x, y, z = split_points(p_cam)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = self.field_mask(x, y, z)
            col, row = self.project_components(x * m, y * m, z * m, sensor=sensor, on_failure=on_failure)
        return stack2(col, row)

    def field_mask(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """numpy camera-frame components (...) -> 1 where :meth:`project` maps the point, NaN
        where it does not.  Default: the perspective field, in front of the camera
        (``z_cam < 0``, less than 90° off the axis); a model valid beyond 90° (a fisheye)
        overrides it with its own field."""
        return _in_front(z)

    def max_field_rad(self) -> float:
        """The largest angle off the optical axis that :meth:`project` maps (rad): π/2 for a
        perspective model (the default), a fisheye's own field otherwise."""
        return 0.5 * math.pi

    def unproject(self, pixel: ArrayLike, *, sensor: Sensor, on_failure: str = "raise") -> np.ndarray:
        """Pixels (..., 2) ``(col, row)`` -> ray directions (..., 3) in the camera frame.

        The direction is scaled so that ``z = -1`` (in front of the camera), hence
        ``project(unproject(q)) == q``.  Iterative models raise :class:`LensInverseError` where
        the inverse does not converge (``on_failure="nan"``: NaN there instead).
        """
        col, row = split_pixels(pixel)
        dx, dy, dz = self.unproject_components(col, row, sensor=sensor, on_failure=on_failure)
        return np.stack(np.broadcast_arrays(dx, dy, dz), axis=-1)

    def project_pinhole(self, p_cam: ArrayLike, *, sensor: Sensor) -> np.ndarray:
        """Camera-frame points (..., 3) -> pixels (..., 2) of the ideal pinhole camera.

        Same focal length and principal point as the lens, no distortion (NaN behind the camera).
        """
        x, y, z = split_points(p_cam)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = _in_front(z)
            col, row = self.pinhole_components(x * m, y * m, z * m, sensor=sensor)
        return stack2(col, row)

    def traced_iterations(self, *, sensor: Sensor, tol_px: float = 1e-5, max_iterations: int = 16) -> int:
        """Fewest fixed Newton steps of :meth:`unproject_components` that reach ``tol_px`` over
        the whole image (a 61 x 41 grid, corners included): the re-projection of the fixed-step
        ray, in float64, lands within ``tol_px`` of the pixel. 0 for a closed-form unproject.
        The renderer traces this many.

        Raises :class:`LensInverseError` when even ``max_iterations`` do not suffice.
        """
        if not self.unproject_is_iterative:
            return 0
        g = np.stack(
            np.meshgrid(np.linspace(0, sensor.width_px, 61), np.linspace(0, sensor.height_px, 41)), -1
        ).reshape(-1, 2)
        self.unproject(g, sensor=sensor)  # raises LensInverseError where no inverse exists
        for n in range(1, max_iterations + 1):
            d = np.stack(
                np.broadcast_arrays(
                    *self.unproject_components(g[:, 0], g[:, 1], sensor=sensor, iterations=n)
                ),
                axis=-1,
            )
            err = np.max(np.abs(self.project(d, sensor=sensor, on_failure="nan") - g))
            if err < tol_px:
                return n
        raise LensInverseError(
            f"{self.name} unproject: {max_iterations} Newton steps do not reach {tol_px:g} px over the image"
        )

    def fold_over(self, *, sensor: Sensor, grid: tuple[int, int] = (61, 41)) -> str | None:
        """Whether the distortion is monotonic over ``sensor``: None when it is, else one
        sentence saying where it folds over.

        Monotonic means pixel -> ray -> pixel is one-to-one and orientation-preserving on a
        ``grid`` (columns, rows) of pixels spanning the image, corners included: every pixel
        unprojects, the ray projects back onto it (both directions checked, as
        :func:`newton_2d` does, for a Jacobian with positive determinant and trace), and every
        grid cell keeps the orientation of the pinhole image.  A lens that folds over maps two
        rays onto one pixel: the renderer and the adjustment cannot use it.
        """
        nc, nr = grid
        g = np.stack(
            np.meshgrid(np.linspace(0, sensor.width_px, nc), np.linspace(0, sensor.height_px, nr)), -1
        )
        with np.errstate(all="ignore"):
            d = self.unproject(g, sensor=sensor, on_failure="nan")
            back = self.project(d, sensor=sensor, on_failure="nan")
            err = np.hypot(*np.moveaxis(back - g, -1, 0))
            bad = ~(err < 1e-3)  # NaN (no inverse either way) is bad too
            # orientation of each grid cell in ray space: the pinhole's is det < 0 (col -> +x,
            # row -> -y); a cell with the other sign (or none) lies across a fold
            ex = d[:-1, 1:, :2] - d[:-1, :-1, :2]
            ey = d[1:, :-1, :2] - d[:-1, :-1, :2]
            det = ex[..., 0] * ey[..., 1] - ex[..., 1] * ey[..., 0]
        if np.any(bad):
            j, i = np.argwhere(bad)[np.argmax(np.where(np.isfinite(err), err, np.inf)[bad])]
            col, row = g[j, i]
            return (
                f"{self.name} lens: the distortion folds over on the {sensor.width_px} x "
                f"{sensor.height_px} px sensor: pixel ({col:.0f}, {row:.0f}) has no ray that "
                "projects back onto it"
            )
        if not np.all(det < 0):
            j, i = np.argwhere(~(det < 0))[0]
            col, row = g[j, i]
            return (
                f"{self.name} lens: the distortion folds over on the {sensor.width_px} x "
                f"{sensor.height_px} px sensor near pixel ({col:.0f}, {row:.0f}): neighbouring "
                "pixels see rays in reversed order"
            )
        return None

    def for_sensor(self, old: Sensor, new: Sensor) -> LensModel:
        """The same lens on a resampled sensor of the same physical size (``new`` pixels).

        Models in mm (brown) are unchanged; models in pixels (opencv) are rescaled so that
        every ray keeps its image position in mm.
        """
        return self

    def residual(self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor) -> np.ndarray:
        """Observation equation (..., 2) in pixels, zero at the truth (see the model's docstring)."""
        return self.residual_jacobians(pixel_measured, p_cam, sensor=sensor)[0]

    # ---- what every model must write ----------------------------------------------------------

    def project_components(
        self,
        x: Components,
        y: Components,
        z: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components]:
        """Camera-frame components ``(x, y, z)`` (z < 0) -> pixel components ``(col, row)``."""
        raise NotImplementedError(f"{type(self).__name__}.project_components")

    def unproject_components(
        self,
        col: Components,
        row: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components, Components]:
        """Pixel components ``(col, row)`` -> ray direction components ``(dx, dy, dz)``, dz = −1."""
        raise NotImplementedError(f"{type(self).__name__}.unproject_components")

    def pinhole_components(
        self, x: Components, y: Components, z: Components, *, sensor: Sensor
    ) -> tuple[Components, Components]:
        """Camera-frame components -> pixel ``(col, row)`` of the lens's pinhole (no distortion)."""
        raise NotImplementedError(f"{type(self).__name__}.pinhole_components")

    def residual_jacobians(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The model's observation equation ``r`` (..., 2) px and ``J_pcam`` (..., 2, 3),
        ``J_params`` (..., 2, P) (see the class docstring)."""
        raise NotImplementedError(f"{type(self).__name__}.residual_jacobians")

    def focal_mm(self, sensor: Sensor) -> float:
        """Focal length in mm."""
        raise NotImplementedError(f"{type(self).__name__}.focal_mm")

    def perturbed_prior(
        self,
        *,
        c_error_mm: float,
        principal_point_error_mm: tuple[float, float],
        distortion_error: float,
        sensor: Sensor,
    ) -> LensModel:
        """This lens as an earlier calibration knew it: the focal length off by ``c_error_mm``,
        the principal point by ``principal_point_error_mm`` (photo frame mm, x right, y up), and
        every distortion coefficient scaled by ``1 − distortion_error``."""
        raise ValueError(f"no calibrated prior for lens model {self.name!r}")

    @classmethod
    def printed_prior(cls, focal_mm: float, sensor: Sensor) -> LensModel:
        """The lens a user knows from the printed focal length ``focal_mm`` alone."""
        raise ValueError(f"no printed prior for lens model {cls.name!r}")

    def pixel_jacobian(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, J_params: np.ndarray, sensor: Sensor
    ) -> np.ndarray:
        """∂(:meth:`residual`)/∂(col, row) (..., 2, 2) at the pixels where ``J_params`` (the
        parameter Jacobian of :meth:`residual_jacobians`) was evaluated.

        Default: ``−I``, right for a residual that is projection − measurement; a model with
        ``reprojection_is_iterative`` writes its own.
        """
        if self.reprojection_is_iterative:
            raise NotImplementedError(f"{type(self).__name__}.pixel_jacobian")
        return np.broadcast_to(-np.eye(2), np.shape(J_params)[:-2] + (2, 2))

    # ---- derived from the above -----------------------------------------------------------------

    def focal_px(self, sensor: Sensor) -> float:
        """Focal length in pixels of ``sensor``."""
        return self.focal_mm(sensor) / sensor.pixel_pitch_mm

    def reprojection_residual(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> np.ndarray:
        """Reprojection error ``project(p_cam) − pixel_measured`` (..., 2) px along (col, row);
        NaN where the (iterative) projection fails."""
        if not self.reprojection_is_iterative:
            return self.residual(pixel_measured, p_cam, sensor=sensor)
        return self.project(p_cam, sensor=sensor, on_failure="nan") - np.asarray(pixel_measured, float)

    def reprojection_jacobians(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reprojection error and its Jacobians (float64).

        pixel_measured (..., 2) ``(col, row)``, p_cam (..., 3) photo camera frame
        (broadcastable).  Returns ``r = project(p_cam) − pixel_measured`` (..., 2) px along
        (col, row), ``J_pcam`` (..., 2, 3) [px per unit of p_cam] and ``J_params`` (..., 2, P)
        in :attr:`param_names` order.  A model whose :meth:`residual` is the reprojection error
        returns :meth:`residual_jacobians`.  Otherwise (``reprojection_is_iterative``) the
        projection ``q(θ)`` solves ``f(q, θ) = residual(q, θ) = 0`` and, by the implicit
        function theorem, ``∂q/∂θ = −(∂f/∂q)⁻¹ ∂f/∂θ`` with ``∂f/∂q`` from
        :meth:`pixel_jacobian`; where the projection fails everything is NaN.
        """
        if not self.reprojection_is_iterative:
            return self.residual_jacobians(pixel_measured, p_cam, sensor=sensor)
        pixel = np.asarray(pixel_measured, dtype=np.float64)
        p = np.asarray(p_cam, dtype=np.float64)
        with np.errstate(all="ignore"):
            q = self.project(p, sensor=sensor, on_failure="nan")
        bad = ~np.all(np.isfinite(q), axis=-1)
        q = np.where(bad[..., None], pixel, q)
        _, J_p, J_params = self.residual_jacobians(q, p, sensor=sensor)
        B = self.pixel_jacobian(q, p, J_params=J_params, sensor=sensor)
        b00, b01, b10, b11 = B[..., 0, 0], B[..., 0, 1], B[..., 1, 0], B[..., 1, 1]
        det = b00 * b11 - b01 * b10
        with np.errstate(all="ignore"):
            Binv = np.stack([np.stack([b11, -b01], -1), np.stack([-b10, b00], -1)], -2) / det[..., None, None]
        Binv[bad] = np.nan
        r = q - pixel
        r[bad] = np.nan
        return r, -np.matmul(Binv, J_p), -np.matmul(Binv, J_params)

    @classmethod
    def from_colmap_camera(cls, model: str, params: Sequence[float]) -> LensModel | None:
        """The lens of this model that a COLMAP camera ``model`` (COLMAP's name, e.g.
        ``SIMPLE_RADIAL``) with ``params`` (COLMAP's order and pixel convention) is exactly, or
        None when this model cannot hold it (default: none).  ``lens_from_colmap_camera`` asks
        every registered model."""
        return None

    @classmethod
    def from_colmap_layout(
        cls, model: str, params: Sequence[float], layout: Sequence[str] | None
    ) -> LensModel | None:
        """For :meth:`from_colmap_camera`: the lens whose parameters ``layout`` names in COLMAP's
        order (``f`` for one focal length in x and y, ``cx_px``/``cy_px`` in COLMAP's pixel
        convention, shifted by −0.5 into ours); None when ``layout`` is None; ValueError for a
        wrong number of parameters."""
        if layout is None:
            return None
        if len(params) != len(layout):
            raise ValueError(
                f"COLMAP {model} camera: expected {len(layout)} parameters {tuple(layout)}, got {len(params)}"
            )
        v = dict(zip(layout, map(float, params)))
        if "f" in v:
            v["fx_px"] = v["fy_px"] = v.pop("f")
        v["cx_px"] -= 0.5
        v["cy_px"] -= 0.5
        return cls(**v)

    def colmap_camera(self, sensor: Sensor) -> ColmapCamera:
        """This lens as a COLMAP FULL_OPENCV camera: by default a least-squares fit
        (:func:`facadebench.camera.opencv.fit_full_opencv`) started at the pinhole's focal
        length and principal point, with its maximum error over the image."""
        from .opencv import fit_full_opencv

        f = self.focal_px(sensor)
        cx, cy = self.pinhole_components(0.0, 0.0, -1.0, sensor=sensor)  # the principal point
        return fit_full_opencv(self, sensor, x0=[f, f, float(cx) - 0.5, float(cy) - 0.5] + [0.0] * 8)


def check_fields(cls: type[LensModel]) -> type[LensModel]:
    """Class check: ``param_names`` must be the dataclass fields (but those with
    ``metadata={"param": False}``: a model's fixed, non-numeric state), ``param_units`` must give every
    parameter's unit, ``groups``, ``ap_presets`` and ``auto_groups`` must name parameters / groups; sets
    ``required_params`` (the fields without a default) when the class does not.  Returns ``cls``."""
    fields = [f for f in dataclasses.fields(cls) if f.metadata.get("param", True)]
    names = tuple(f.name for f in fields)
    if cls.param_names != names:
        raise TypeError(f"{cls.__name__}.param_names {cls.param_names} != its fields {names}")
    units = getattr(cls, "param_units", None)
    if units is None or set(units) != set(names):
        raise TypeError(f"{cls.__name__}.param_units must give the unit of every parameter {names}")
    for g, members in cls.groups.items():
        if not set(members) <= set(names):
            raise TypeError(f"{cls.__name__}.groups[{g!r}] names unknown parameters {members}")
    for preset, groups in cls.ap_presets.items():
        if not set(groups) <= set(cls.groups):
            raise TypeError(f"{cls.__name__}.ap_presets[{preset!r}] names unknown groups {groups}")
    if cls.auto_groups is not None and not set(cls.auto_groups) <= set(cls.groups):
        raise TypeError(f"{cls.__name__}.auto_groups names unknown groups {cls.auto_groups}")
    if "required_params" not in vars(cls):
        cls.required_params = tuple(
            f.name
            for f in fields
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        )
    if not set(cls.required_params) <= set(names):
        raise TypeError(f"{cls.__name__}.required_params names unknown parameters {cls.required_params}")
    return cls
