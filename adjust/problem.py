"""The inputs of a bundle adjustment: typed, immutable, array-based.

A :class:`Problem` holds

* :class:`Observations` — image measurements: image index, point index, pixel ``(col, row)``
  (docs/conventions.md: origin at the top-left corner of the top-left pixel) and the a-priori
  standard deviation ``sigma_px`` of each coordinate, or an optional 2×2 covariance per
  observation (``covariance_px2``; the adjustment whitens by its root, :attr:`Observations.whitening`);
* :class:`Images` — per image: its camera, the initial exterior orientation
  ``X0 (m), omega, phi, kappa (rad)`` (``x_cam = R_wcᵀ (X − X0)``, ``R_wc = R_x(ω) R_y(φ) R_z(κ)``)
  and optional weighted observations of the exterior orientation (the paper's eq. 2.4);
* :class:`Camera` — a lens model of :mod:`facadebench.camera` (its values are the initial values and
  the a-priori values of the interior orientation), the sensor, and per parameter a treatment:
  free, fixed, or weighted with a prior σ (eq. 2.6);
* :class:`Points` — object points: initial coordinates and, for control points, observed
  coordinates with a σ per axis (eq. 2.5), weighted or fixed;
* the datum: ``"control"`` (from the weighted / fixed control and any exterior-orientation
  observations) or ``"free"`` (a free network with the 7 inner constraints — translation,
  rotation, scale — over the object points).

One σ convention everywhere (:data:`FREE`, :data:`FIXED`): an a-priori σ of ``inf`` means
*free* (no observation), ``0`` means *fixed* (held at its value), a finite ``σ > 0`` means
*weighted* (an observation of that value with that σ).

Structural faults that an adjustment reports as a failed result (a datum defect, a point seen
by one image, ...) are *not* refused here; malformed inputs (wrong shapes, NaN, unknown names)
raise :class:`ValueError` with a message that names the field.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import AP_PRESETS, LENS_MODELS, LensModel, Sensor

__all__ = [
    "FREE",
    "FIXED",
    "AP_PRESETS",
    "Observations",
    "Images",
    "Camera",
    "Points",
    "Problem",
    "ap_sigma",
    "unwhiten",
    "whiten",
]

#: a-priori σ of a free unknown (no observation of it)
FREE = math.inf
#: a-priori σ of a fixed unknown (held at its value)
FIXED = 0.0

# AP_PRESETS (re-exported): the named self-calibration presets, preset name -> (model name,
# groups that are free), gathered from the registered lens models' ``ap_presets`` (a read-only
# live view, :data:`facadebench.camera.AP_PRESETS`): ``brown``, ``brown_full``, ``opencv``,
# ``opencv_full`` and those of any model registered later.


def _frozen(a, dtype, shape_tail=(), *, name: str, allow_nan=False, allow_inf=False) -> np.ndarray:
    """A read-only copy of ``a`` as ``dtype`` with the given trailing shape; ValueError otherwise."""
    try:
        arr = np.array(a, dtype=dtype, copy=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: not an array of {np.dtype(dtype).name}: {e}") from None
    if arr.ndim != 1 + len(shape_tail) or tuple(arr.shape[1:]) != tuple(shape_tail):
        want = "(n" + "".join(f", {s}" for s in shape_tail) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if arr.dtype.kind == "f":
        bad = np.isnan(arr) if allow_nan else np.zeros(arr.shape, bool)
        finite_ok = np.isfinite(arr) | (np.isinf(arr) if allow_inf else False) | bad
        if not np.all(finite_ok):
            raise ValueError(f"{name}: values must be finite")
    arr.setflags(write=False)
    return arr


def _sigma_array(a, shape, *, name: str) -> np.ndarray:
    """σ array: ``inf`` free, ``0`` fixed, finite > 0 weighted; no NaN, no negatives."""
    arr = np.array(a, dtype=np.float64, copy=True)
    try:
        arr = np.broadcast_to(arr, shape).copy()
    except ValueError:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}") from None
    if np.any(np.isnan(arr)) or np.any(arr < 0):
        raise ValueError(f"{name}: a σ must be >= 0 (0 fixed, inf free), got NaN or a negative value")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Observations:
    """Image observations, one row each: ``image`` and ``point`` are indices into
    :attr:`Problem.images` and :attr:`Problem.points`; ``pixel`` (N, 2) ``(col, row)`` px;
    ``sigma_px`` (N,) the a-priori σ of each of the two coordinates (px, > 0);
    ``covariance_px2`` (N, 2, 2) optional: each observation's a-priori 2×2 covariance (px²,
    ``(col, row)``, symmetric positive definite), a NaN row (or None: all rows) meaning the
    isotropic ``sigma_px² I``.  The adjustment weights each observation by its inverse
    covariance through :attr:`whitening`."""

    image: np.ndarray
    point: np.ndarray
    pixel: np.ndarray
    sigma_px: np.ndarray
    covariance_px2: np.ndarray | None = None

    def __post_init__(self):
        image = _frozen(self.image, np.int64, name="observations.image")
        point = _frozen(self.point, np.int64, name="observations.point")
        pixel = _frozen(self.pixel, np.float64, (2,), name="observations.pixel")
        sigma = _frozen(
            np.broadcast_to(np.asarray(self.sigma_px, float), image.shape),
            np.float64,
            name="observations.sigma_px",
        )
        n = len(image)
        if not (len(point) == len(pixel) == len(sigma) == n):
            raise ValueError("observations: image, point, pixel and sigma_px must have the same length")
        if np.any(sigma <= 0):
            raise ValueError("observations.sigma_px: every σ must be > 0")
        cov = self.covariance_px2
        if cov is not None:
            cov = np.array(cov, dtype=np.float64)
            if cov.shape != (n, 2, 2):
                raise ValueError(f"observations.covariance_px2: shape must be ({n}, 2, 2), got {cov.shape}")
            given = np.all(np.isfinite(cov), axis=(1, 2))
            c = cov[given]
            if np.any(c[:, 0, 1] != c[:, 1, 0]) or np.any(
                (c[:, 0, 0] <= 0) | (c[:, 0, 0] * c[:, 1, 1] - c[:, 0, 1] ** 2 <= 0)
            ):
                raise ValueError(
                    "observations.covariance_px2: every given 2×2 covariance must be symmetric positive definite"
                )
            cov[~given] = np.nan
            if not np.any(given):
                cov = None
            else:
                cov.setflags(write=False)
        object.__setattr__(self, "image", image)
        object.__setattr__(self, "point", point)
        object.__setattr__(self, "pixel", pixel)
        object.__setattr__(self, "sigma_px", sigma)
        object.__setattr__(self, "covariance_px2", cov)

    def __len__(self) -> int:
        return len(self.image)

    @property
    def whitening(self) -> np.ndarray:
        """(N, 2, 2) upper-triangular ``W`` with ``Wᵀ W = Σ⁻¹`` per observation: the whitened
        residual ``W v`` has unit covariance, its first component the col residual given the
        row (``(v_col − ρ σ_col / σ_row v_row) / (σ_col √(1 − ρ²))``), its second ``v_row /
        σ_row``.  An isotropic row is exactly ``I / sigma_px``."""
        n = len(self)
        W = np.zeros((n, 2, 2))
        w = 1.0 / self.sigma_px
        W[:, 0, 0] = w
        W[:, 1, 1] = w
        if self.covariance_px2 is not None:
            k = np.flatnonzero(np.isfinite(self.covariance_px2[:, 0, 0]))
            c = self.covariance_px2[k]
            s_col, s_row = np.sqrt(c[:, 0, 0]), np.sqrt(c[:, 1, 1])
            rho = c[:, 0, 1] / (s_col * s_row)
            root = np.sqrt(1.0 - rho * rho)
            W[k, 0, 0] = 1.0 / (s_col * root)
            W[k, 0, 1] = -rho / (s_row * root)
            W[k, 1, 1] = 1.0 / s_row
        return W

    def subset(self, keep: ArrayLike) -> Observations:
        """The observations where the boolean mask (or index array) ``keep`` selects."""
        keep = np.asarray(keep)
        cov = None if self.covariance_px2 is None else self.covariance_px2[keep]
        return Observations(self.image[keep], self.point[keep], self.pixel[keep], self.sigma_px[keep], cov)


def whiten(W: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 2) ``W v`` per row of residuals ``v`` (n, 2) px with upper-triangular whitening
    matrices ``W`` (n, 2, 2) (:attr:`Observations.whitening`); a zero off-diagonal adds
    nothing, so ``I / σ`` gives exactly ``v / σ``."""
    z = v * W[:, [0, 1], [0, 1]]
    off = W[:, 0, 1] != 0.0
    z[off, 0] += W[off, 0, 1] * v[off, 1]
    return z


def unwhiten(W: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 2) ``W⁻¹ z``: the residuals (px) of whitened ones ``z`` (n, 2) (:func:`whiten`)."""
    v1 = z[:, 1] / W[:, 1, 1]
    v0 = z[:, 0].copy()
    off = W[:, 0, 1] != 0.0
    v0[off] -= W[off, 0, 1] * v1[off]
    return np.stack([v0 / W[:, 0, 0], v1], axis=1)


@dataclass(frozen=True)
class Images:
    """Images (M of them): ``names`` (unique), ``camera`` (M,) index into
    :attr:`Problem.cameras`, initial exterior orientation ``X0`` (M, 3) m and ``opk`` (M, 3)
    rad (omega, phi, kappa).

    Optional observations of the exterior orientation (eq. 2.4): ``eo_observed`` (M, 6) the
    observed ``(X0, Y0, Z0, omega, phi, kappa)`` (NaN where not observed) and ``eo_sigma``
    (M, 6): ``inf`` free (default), finite > 0 weighted, ``0`` fixed at the *initial* value.
    """

    names: tuple[str, ...]
    camera: np.ndarray
    X0: np.ndarray
    opk: np.ndarray
    eo_observed: np.ndarray | None = None
    eo_sigma: np.ndarray | None = None

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        if len(set(names)) != len(names):
            raise ValueError("images.names: an image name appears twice")
        camera = _frozen(self.camera, np.int64, name="images.camera")
        X0 = _frozen(self.X0, np.float64, (3,), name="images.X0")
        opk = _frozen(self.opk, np.float64, (3,), name="images.opk")
        m = len(names)
        if not (len(camera) == len(X0) == len(opk) == m):
            raise ValueError("images: names, camera, X0 and opk must have the same length")
        obs = np.full((m, 6), np.nan) if self.eo_observed is None else self.eo_observed
        obs = _frozen(obs, np.float64, (6,), name="images.eo_observed", allow_nan=True)
        sig = _sigma_array(np.inf if self.eo_sigma is None else self.eo_sigma, (m, 6), name="images.eo_sigma")
        weighted = np.isfinite(sig) & (sig > 0)
        if np.any(weighted & np.isnan(obs)):
            raise ValueError(
                "images.eo_observed: a weighted exterior-orientation element needs an observed value"
            )
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "camera", camera)
        object.__setattr__(self, "X0", X0)
        object.__setattr__(self, "opk", opk)
        object.__setattr__(self, "eo_observed", obs)
        object.__setattr__(self, "eo_sigma", sig)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def eo(self) -> np.ndarray:
        """Initial exterior orientation (M, 6): X0, Y0, Z0, omega, phi, kappa."""
        return np.concatenate([self.X0, self.opk], axis=1)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown image {name!r}; images are {', '.join(self.names)}") from None


def ap_sigma(
    lens: LensModel,
    ap: str | Iterable[str] | None = "none",
    *,
    weighted: Mapping[str, float] | None = None,
    fixed: Iterable[str] = (),
) -> np.ndarray:
    """Per-parameter a-priori σ (P,) of ``lens`` for a self-calibration choice.

    ``ap``: ``"none"`` / ``None`` (all fixed), a preset of :data:`AP_PRESETS` (it must match the
    lens model), ``"all"`` (every group free), ``"auto"`` (the model's ``auto_groups`` free:
    the start of :func:`adjust.selfcal.adjust_auto`), or an iterable of the model's group names
    (``lens.groups``) to set free.  ``weighted``: ``{parameter or group name: σ}`` turns those
    parameters into weighted observations of their current value (σ in the parameter's unit;
    ``inf`` frees, ``0`` fixes).  ``fixed``: parameter or group names to hold fixed.
    """
    names = lens.param_names
    sig = np.zeros(len(names))

    def members(key: str) -> tuple[str, ...]:
        if key in lens.groups:
            return tuple(lens.groups[key])
        if key in names:
            return (key,)
        raise ValueError(
            f"{lens.name} lens: unknown parameter or group {key!r}; groups are "
            f"{', '.join(lens.groups)}; parameters are {', '.join(names)}"
        )

    if isinstance(ap, str) and "," in ap:  # "c,principal_point,radial" (from a command line)
        ap = tuple(a.strip() for a in ap.split(",") if a.strip())
    if ap is None or ap == "none":
        groups: tuple[str, ...] = ()
    elif isinstance(ap, str):
        if ap == "all":
            groups = tuple(lens.groups)
        elif ap == "auto":  # the start of --ap auto (adjust.selfcal removes the weak ones)
            groups = tuple(lens.auto_groups if lens.auto_groups is not None else lens.groups)
        elif ap in AP_PRESETS:
            model, groups = AP_PRESETS[ap]
            if model != lens.name:
                raise ValueError(
                    f"ap {ap!r} needs the {model!r} lens model; the camera has {lens.name!r} "
                    f"(use one of: none, all, {', '.join(k for k, v in AP_PRESETS.items() if v[0] == lens.name)})"
                )
        elif ap in lens.groups:
            groups = (ap,)
        else:
            raise ValueError(
                f"unknown ap {ap!r}: use none, all, auto, "
                f"{', '.join(k for k, v in AP_PRESETS.items() if v[0] == lens.name)}, "
                f"or group names of the {lens.name} model ({', '.join(lens.groups)})"
            )
    else:
        groups = tuple(ap)
    for g in groups:
        for n in members(g):
            sig[names.index(n)] = FREE
    for key, s in (weighted or {}).items():
        s = float(s)
        if not (s >= 0):
            raise ValueError(f"weighted {key!r}: σ must be >= 0, got {s}")
        for n in members(key):
            sig[names.index(n)] = s
    for key in fixed:
        for n in members(key):
            sig[names.index(n)] = FIXED
    sig.setflags(write=False)
    return sig


@dataclass(frozen=True)
class Camera:
    """A camera: lens model (initial and a-priori values of every parameter), sensor format,
    and ``sigma`` (P,) per parameter in ``lens.param_names`` order (``inf`` free, ``0`` fixed,
    finite > 0 weighted with that prior σ around the lens's value).  Build ``sigma`` with
    :func:`ap_sigma` or use :meth:`with_ap`."""

    lens: object
    sensor: Sensor
    sigma: np.ndarray
    name: str = "camera"

    def __post_init__(self):
        if getattr(self.lens, "name", None) not in LENS_MODELS:
            raise ValueError(
                f"camera {self.name!r}: lens must be a registered model of facadebench.camera ({', '.join(LENS_MODELS)})"
            )
        if not type(self.lens).adjustable:
            raise ValueError(
                f"camera {self.name!r}: the {self.lens.name} lens model is truth only and cannot be "
                f"adjusted; fit one of the parametric models "
                f"({', '.join(n for n, c in LENS_MODELS.items() if c.adjustable)})"
            )
        if not isinstance(self.sensor, Sensor):
            raise ValueError(f"camera {self.name!r}: sensor must be a facadebench.camera.Sensor")
        sig = _sigma_array(self.sigma, (len(self.lens.param_names),), name=f"camera {self.name!r}: sigma")
        object.__setattr__(self, "sigma", sig)

    @classmethod
    def with_ap(
        cls,
        lens: LensModel,
        sensor: Sensor,
        ap: str | Iterable[str] | None = "none",
        *,
        name: str = "camera",
        weighted: Mapping[str, float] | None = None,
        fixed: Iterable[str] = (),
    ) -> Camera:
        """A camera whose parameters are set free / weighted / fixed by :func:`ap_sigma`."""
        return cls(
            lens=lens, sensor=sensor, sigma=ap_sigma(lens, ap, weighted=weighted, fixed=fixed), name=name
        )

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(self.lens.param_names)

    @property
    def treatment(self) -> tuple[str, ...]:
        """Per parameter ``"free"``, ``"fixed"`` or ``"weighted"``."""
        return tuple("free" if np.isinf(s) else "fixed" if s == 0 else "weighted" for s in self.sigma)


@dataclass(frozen=True)
class Points:
    """Object points (K): ``ids`` (unique target ids), initial coordinates ``xyz`` (K, 3) m,
    control observations ``observed`` (K, 3) m (NaN for points that are not control) and
    ``sigma`` (K, 3) m per axis: ``inf`` free, finite > 0 weighted, ``0`` fixed (held at the
    *observed* value).  A point with any finite σ is a control point."""

    ids: np.ndarray
    xyz: np.ndarray
    observed: np.ndarray | None = None
    sigma: np.ndarray | None = None

    def __post_init__(self):
        ids = _frozen(self.ids, np.int64, name="points.ids")
        if len(np.unique(ids)) != len(ids):
            raise ValueError("points.ids: a point id appears twice")
        xyz = _frozen(self.xyz, np.float64, (3,), name="points.xyz")
        k = len(ids)
        obs = np.full((k, 3), np.nan) if self.observed is None else self.observed
        obs = _frozen(obs, np.float64, (3,), name="points.observed", allow_nan=True)
        sig = _sigma_array(np.inf if self.sigma is None else self.sigma, (k, 3), name="points.sigma")
        if not (len(xyz) == len(obs) == k):
            raise ValueError("points: ids, xyz, observed and sigma must have the same length")
        if np.any(np.isfinite(sig) & np.isnan(obs)):
            raise ValueError("points.observed: a control coordinate (finite σ) needs an observed value")
        # a control point may be observed in some axes only (e.g. a height point)
        # a fixed coordinate is held at its observed value: start there
        fixed = sig == 0
        if np.any(fixed):
            xyz = np.where(fixed, obs, xyz)
            xyz.setflags(write=False)
        object.__setattr__(self, "ids", ids)
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "observed", obs)
        object.__setattr__(self, "sigma", sig)

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def is_control(self) -> np.ndarray:
        """(K,) bool: the point has at least one observed (weighted or fixed) coordinate."""
        return np.isfinite(self.sigma).any(axis=1)

    def index_of(self, ids: ArrayLike) -> np.ndarray:
        """Indices of the given target ids (ValueError naming an unknown id)."""
        ids = np.asarray(ids, dtype=np.int64)
        order = np.argsort(self.ids)
        pos = np.searchsorted(self.ids[order], ids)
        pos = np.clip(pos, 0, len(order) - 1)
        found = self.ids[order][pos] == ids if len(order) else np.zeros(ids.shape, bool)
        if not np.all(found):
            raise ValueError(f"unknown point id {int(ids[~found][0])}")
        return order[pos]


DATUMS = ("control", "free")


@dataclass(frozen=True)
class Problem:
    """A bundle adjustment problem (see the module docstring).

    ``datum``: ``"control"`` — the datum comes from the control points (weighted or fixed)
    and any exterior-orientation observations; ``"free"`` — a free network: the control
    observations and exterior-orientation observations are *not* used (the control points are
    adjusted like any other point and keep their role for reporting), and the 7 inner
    constraints (3 translations, 3 rotations, 1 scale) over ``inner_points`` (default: all
    points; a boolean mask or an index array) fix the datum at the initial coordinates.
    """

    observations: Observations
    images: Images
    cameras: tuple[Camera, ...]
    points: Points
    datum: str = "control"
    inner_points: np.ndarray | None = None

    def __post_init__(self):
        cams = tuple(self.cameras)
        if not cams or not all(isinstance(c, Camera) for c in cams):
            raise ValueError("problem.cameras: give at least one Camera")
        object.__setattr__(self, "cameras", cams)
        if self.datum not in DATUMS:
            raise ValueError(f"problem.datum: must be one of {', '.join(DATUMS)}, got {self.datum!r}")
        o, im, pts = self.observations, self.images, self.points
        if len(o) and (o.image.min() < 0 or o.image.max() >= len(im)):
            raise ValueError("observations.image: an index is outside the images")
        if len(o) and (o.point.min() < 0 or o.point.max() >= len(pts)):
            raise ValueError("observations.point: an index is outside the points")
        if len(im) and (im.camera.min() < 0 or im.camera.max() >= len(cams)):
            raise ValueError("images.camera: an index is outside the cameras")
        key = o.image * max(len(pts), 1) + o.point
        if len(np.unique(key)) != len(key):
            raise ValueError("observations: a point is observed twice in the same image")
        if self.inner_points is not None:
            ip = np.asarray(self.inner_points)
            mask = np.zeros(len(pts), bool)
            if ip.dtype == bool:
                if ip.shape != (len(pts),):
                    raise ValueError("problem.inner_points: a boolean mask must have one entry per point")
                mask = ip.copy()
            else:
                mask[ip.astype(np.int64)] = True
            mask.setflags(write=False)
            object.__setattr__(self, "inner_points", mask)

    def replace(self, **changes: Any) -> Problem:
        import dataclasses

        return dataclasses.replace(self, **changes)
