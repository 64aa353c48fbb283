"""The ``opencv`` lens model: OpenCV's forward model (``cv2.projectPoints``, all 12 coefficients).

Evaluated at the *ideal* normalised point, so ray -> pixel is closed form (the residual is the
reprojection error, with closed-form Jacobians) and pixel -> ray is a Newton iteration.  Also
here: :func:`fit_full_opencv`, the least-squares COLMAP FULL_OPENCV export of any other model.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .base import (
    ColmapCamera,
    Components,
    LensModel,
    OpenCVLayout,
    Sensor,
    newton_2d,
    split_pixels,
    split_points,
    stack2,
    stack_jacobian,
)
from .brown import BrownLens
from .registry import register_lens_model

__all__ = ["OpenCVLens", "fit_full_opencv", "FULL_OPENCV_PARAMS"]

#: COLMAP's FULL_OPENCV parameters in its order (the :class:`OpenCVLens` fields without s1-s4).
FULL_OPENCV_PARAMS = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def _opencv_terms(a, b, lens):
    r2 = a * a + b * b
    num = 1.0 + r2 * (lens.k1 + r2 * (lens.k2 + r2 * lens.k3))
    den = 1.0 + r2 * (lens.k4 + r2 * (lens.k5 + r2 * lens.k6))
    return r2, num, den


def _opencv_distort(a, b, lens):
    """OpenCV distortion of ideal normalised coordinates ``(a, b) = (X/Z, Y/Z)`` (OpenCV frame).

    Returns the distorted normalised coordinates ``(a_d, b_d)``; numpy or Dr.Jit components.
    """
    r2, num, den = _opencv_terms(a, b, lens)
    radial = num / den
    two_ab = 2.0 * a * b
    ad = a * radial + lens.p1 * two_ab + lens.p2 * (r2 + 2.0 * a * a) + r2 * (lens.s1 + r2 * lens.s2)
    bd = b * radial + lens.p1 * (r2 + 2.0 * b * b) + lens.p2 * two_ab + r2 * (lens.s3 + r2 * lens.s4)
    return ad, bd


def _opencv_distort_jacobian(a, b, lens):
    """``(a_d, b_d, da_d/da, da_d/db, db_d/da, db_d/db)`` of :func:`_opencv_distort`."""
    r2, num, den = _opencv_terms(a, b, lens)
    inv_den = 1.0 / den
    radial = num * inv_den
    dnum = lens.k1 + r2 * (2.0 * lens.k2 + 3.0 * r2 * lens.k3)
    dden = lens.k4 + r2 * (2.0 * lens.k5 + 3.0 * r2 * lens.k6)
    drad = (dnum - radial * dden) * inv_den  # d(radial)/d(r2)
    p1, p2 = lens.p1, lens.p2
    two_ab = 2.0 * a * b
    ad = a * radial + p1 * two_ab + p2 * (r2 + 2.0 * a * a) + r2 * (lens.s1 + r2 * lens.s2)
    bd = b * radial + p1 * (r2 + 2.0 * b * b) + p2 * two_ab + r2 * (lens.s3 + r2 * lens.s4)
    # thin prism: d(s1 r² + s2 r⁴)/d(r²) = s1 + 2 s2 r², d(r²)/da = 2a
    tx = 2.0 * (lens.s1 + 2.0 * lens.s2 * r2)
    ty = 2.0 * (lens.s3 + 2.0 * lens.s4 * r2)
    daa = radial + 2.0 * a * a * drad + 2.0 * p1 * b + 6.0 * p2 * a + tx * a
    dab = 2.0 * a * b * drad + 2.0 * p1 * a + 2.0 * p2 * b + tx * b
    dba = 2.0 * a * b * drad + 2.0 * p1 * a + 2.0 * p2 * b + ty * a
    dbb = radial + 2.0 * b * b * drad + 6.0 * p1 * b + 2.0 * p2 * a + ty * b
    return ad, bd, daa, dab, dba, dbb


@register_lens_model
@dataclass(frozen=True)
class OpenCVLens(LensModel):
    """OpenCV's *forward* model, exactly as ``cv2.projectPoints`` with 12 coefficients.

    Parameters (this order is :attr:`param_names`: fx, fy, cx, cy, then OpenCV's ``distCoeffs``
    order; the first 12 are COLMAP's FULL_OPENCV order):

    ======  ====  ==========================================================================
    name    unit  meaning
    ======  ====  ==========================================================================
    fx_px   px    focal length along image columns
    fy_px   px    focal length along image rows
    cx_px   px    principal point column in *OpenCV's* pixel convention (pixel centres on
                  integers: ``cx_opencv = cx_ours - 0.5``)
    cy_px   px    principal point row, OpenCV pixel convention
    k1      1     radial (numerator, r²)
    k2      1     radial (numerator, r⁴)
    p1      1     tangential (sits where Brown's P2 does)
    p2      1     tangential (sits where Brown's P1 does)
    k3      1     radial (numerator, r⁶)
    k4      1     rational (denominator, r²)
    k5      1     rational (denominator, r⁴)
    k6      1     rational (denominator, r⁶)
    s1      1     thin prism, a_d (r²)
    s2      1     thin prism, a_d (r⁴)
    s3      1     thin prism, b_d (r²)
    s4      1     thin prism, b_d (r⁴)
    ======  ====  ==========================================================================

    A camera-frame point (photo frame) goes to OpenCV's frame ``(x, −y, −z)``, is normalised
    ``(a, b) = (x_cv/z_cv, y_cv/z_cv)``, distorted
    ``a_d = a·R + 2 p1 a b + p2 (r² + 2a²) + s1 r² + s2 r⁴``,
    ``b_d = b·R + p1 (r² + 2b²) + 2 p2 a b + s3 r² + s4 r⁴`` with
    ``R = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)``, mapped by K
    (``fx a_d + cx``, ``fy b_d + cy``) and shifted by +0.5 to our pixel convention.
    Ray -> pixel is closed form; pixel -> ray is a Newton iteration.

    :meth:`residual` is ``project(p_cam) − pixel_measured`` in pixels along (col, row).
    """

    name: ClassVar[str] = "opencv"
    #: ``cv2.calibrateCamera``'s distCoeffs (4, 5, 8 or 12 of them; 14, with the tilted
    #: sensor's tau_x, tau_y, is no model here); OpenCV's default length is 5
    opencv_layout: ClassVar[OpenCVLayout] = OpenCVLayout(
        terms=("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4"),
        lengths=(4, 5, 8, 12),
        written_lengths=(5, 8, 12),
    )
    param_names: ClassVar[tuple[str, ...]] = (
        "fx_px",
        "fy_px",
        "cx_px",
        "cy_px",
        "k1",
        "k2",
        "p1",
        "p2",
        "k3",
        "k4",
        "k5",
        "k6",
        "s1",
        "s2",
        "s3",
        "s4",
    )
    #: the groups follow OpenCV's calibration flags: ``radial`` k1-k3 (CALIB_FIX_K1..K3),
    #: ``rational`` k4-k6 (CALIB_RATIONAL_MODEL), ``tangential`` p1 p2
    #: (CALIB_ZERO_TANGENT_DIST), ``thin_prism`` s1-s4 (CALIB_THIN_PRISM_MODEL)
    groups: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType(
        {
            "focal": ("fx_px", "fy_px"),
            "principal_point": ("cx_px", "cy_px"),
            "radial": ("k1", "k2", "k3"),
            "rational": ("k4", "k5", "k6"),
            "tangential": ("p1", "p2"),
            "thin_prism": ("s1", "s2", "s3", "s4"),
        }
    )
    param_units: ClassVar[Mapping[str, str]] = MappingProxyType(
        {"fx_px": "px", "fy_px": "px", "cx_px": "px", "cy_px": "px"}
        | {k: "1" for k in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")}
    )
    #: ``opencv`` frees focal, principal point, k1-k3, p1-p2 and keeps the rational k4-k6 fixed
    #: (they trade off against k1-k3 without wide-angle data); ``opencv_full`` frees them too;
    #: ``opencv_thin_prism`` frees the thin prism s1-s4 with the groups of ``opencv``
    #: (CALIB_THIN_PRISM_MODEL without CALIB_RATIONAL_MODEL).
    ap_presets: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType(
        {
            "opencv": ("focal", "principal_point", "radial", "tangential"),
            "opencv_full": ("focal", "principal_point", "radial", "tangential", "rational"),
            "opencv_thin_prism": ("focal", "principal_point", "radial", "tangential", "thin_prism"),
        }
    )
    #: ``--ap auto`` starts from every group and removes what the images cannot determine
    auto_groups: ClassVar[tuple[str, ...]] = ("focal", "principal_point", "radial", "tangential", "rational")
    required_params: ClassVar[tuple[str, ...]] = ("fx_px", "fy_px", "cx_px", "cy_px")
    positive_params: ClassVar[tuple[str, ...]] = ("fx_px", "fy_px")
    unproject_is_iterative: ClassVar[bool] = True

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    k5: float = 0.0
    k6: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    s3: float = 0.0
    s4: float = 0.0

    def for_sensor(self, old: Sensor, new: Sensor) -> OpenCVLens:
        """The same lens on a resampled sensor: f and c in the new pixels.

        The new pixels are square with ``new.pixel_pitch_mm``; the sensor centre stays where
        it was, so every ray keeps its photo coordinates in mm.
        """
        k = old.pixel_pitch_mm / new.pixel_pitch_mm
        return dataclasses.replace(
            self,
            fx_px=self.fx_px * k,
            fy_px=self.fy_px * k,
            cx_px=(self.cx_px + 0.5 - 0.5 * old.width_px) * k + 0.5 * new.width_px - 0.5,
            cy_px=(self.cy_px + 0.5 - 0.5 * old.height_px) * k + 0.5 * new.height_px - 0.5,
        )

    def distort(self, a: Components, b: Components) -> tuple[Components, Components]:
        """Distorted normalised coordinates ``(a_d, b_d)`` of ideal ``(a, b)`` (OpenCV frame)."""
        return _opencv_distort(a, b, self)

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
        """Camera-frame components ``(x, y, z)`` (photo frame, z < 0) -> pixel ``(col, row)``.

        Closed form (``iterations``, ``on_failure`` accepted for a uniform interface, ignored);
        numpy or Dr.Jit arrays.  ``sensor`` is not needed by this model (K is in pixels).
        """
        inv_z = 1.0 / z
        a = -x * inv_z  # x_cv / z_cv with (x_cv, y_cv, z_cv) = (x, -y, -z)
        b = y * inv_z
        ad, bd = _opencv_distort(a, b, self)
        return self.fx_px * ad + self.cx_px + 0.5, self.fy_px * bd + self.cy_px + 0.5

    def unproject_components(
        self,
        col: Components,
        row: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components, Components]:
        """Pixel components ``(col, row)`` -> ray direction components ``(dx, dy, dz)``, dz = −1.

        Newton on the distortion, started at the distorted point.  numpy input with
        ``iterations=None`` iterates to convergence and checks it (raising
        :class:`LensInverseError`, or NaN with ``on_failure="nan"``); otherwise (Dr.Jit
        arrays, or an explicit count) runs ``iterations`` steps, default
        :data:`TRACED_NEWTON_ITERATIONS`, without a check.
        """
        ad = (col - 0.5 - self.cx_px) / self.fx_px
        bd = (row - 0.5 - self.cy_px) / self.fy_px

        def fun(a, b):
            return _opencv_distort_jacobian(a, b, self)

        a, b = newton_2d(
            fun,
            ad,
            bd,
            scale_a=self.fx_px,
            scale_b=self.fy_px,
            iterations=iterations,
            on_failure=on_failure,
            what="opencv unproject",
        )
        # OpenCV frame (a, b, 1) -> photo frame (a, -b, -1)
        return a, -b, a * 0.0 - 1.0  # NaN (no inverse) stays NaN

    def pinhole_components(
        self, x: Components, y: Components, z: Components, *, sensor: Sensor
    ) -> tuple[Components, Components]:
        inv_z = 1.0 / z
        return self.fx_px * (-x * inv_z) + self.cx_px + 0.5, self.fy_px * (y * inv_z) + self.cy_px + 0.5

    def _residual_from(self, ad, bd, col, row):
        """Projection of the distorted normalised point minus the measurement, px."""
        return stack2(self.fx_px * ad + self.cx_px + 0.5 - col, self.fy_px * bd + self.cy_px + 0.5 - row)

    def residual(self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor) -> np.ndarray:
        """The residual of :meth:`residual_jacobians` without the Jacobians (..., 2) px."""
        col, row = split_pixels(pixel_measured)
        X, Y, Z = split_points(p_cam)
        inv_z = 1.0 / Z
        ad, bd = _opencv_distort(-X * inv_z, Y * inv_z, self)
        return self._residual_from(ad, bd, col, row)

    def residual_jacobians(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residual ``project(p_cam) − pixel_measured`` and its analytic Jacobians (float64).

        pixel_measured (..., 2) ``(col, row)``, p_cam (..., 3) photo camera frame
        (broadcastable).  Returns ``r`` (..., 2) px along (col, row), ``J_pcam`` (..., 2, 3)
        [px per unit of p_cam] and ``J_params`` (..., 2, 16) in :attr:`param_names` order.
        """
        col, row = split_pixels(pixel_measured)
        X, Y, Z = split_points(p_cam)
        inv_z = 1.0 / Z
        a, b = -X * inv_z, Y * inv_z
        r2, num, den = _opencv_terms(a, b, self)
        ad, bd, daa, dab, dba, dbb = _opencv_distort_jacobian(a, b, self)
        fx, fy = self.fx_px, self.fy_px
        r = self._residual_from(ad, bd, col, row)
        shape = np.broadcast_shapes(np.shape(col), np.shape(X))
        zero = np.zeros(shape)
        # d(a, b)/d(X, Y, Z)
        da = (-inv_z, zero, X * inv_z * inv_z)
        db = (zero, inv_z, -Y * inv_z * inv_z)
        J_pcam = stack_jacobian(
            [
                [fx * (daa * da[i] + dab * db[i]) for i in range(3)],
                [fy * (dba * da[i] + dbb * db[i]) for i in range(3)],
            ]
        )
        r4 = r2 * r2
        r6 = r4 * r2
        dnum_ = 1.0 / den  # d(radial)/d(k_numerator) = r^n / den
        dden_ = -num / (den * den)  # d(radial)/d(k_denominator) = -num r^n / den^2
        one = zero + 1.0
        cols = {
            "fx_px": (ad, zero),
            "fy_px": (zero, bd),
            "cx_px": (one, zero),
            "cy_px": (zero, one),
            "k1": (fx * a * r2 * dnum_, fy * b * r2 * dnum_),
            "k2": (fx * a * r4 * dnum_, fy * b * r4 * dnum_),
            "k3": (fx * a * r6 * dnum_, fy * b * r6 * dnum_),
            "k4": (fx * a * r2 * dden_, fy * b * r2 * dden_),
            "k5": (fx * a * r4 * dden_, fy * b * r4 * dden_),
            "k6": (fx * a * r6 * dden_, fy * b * r6 * dden_),
            "p1": (fx * 2.0 * a * b, fy * (r2 + 2.0 * b * b)),
            "p2": (fx * (r2 + 2.0 * a * a), fy * 2.0 * a * b),
            "s1": (fx * r2, zero),
            "s2": (fx * r4, zero),
            "s3": (zero, fy * r2),
            "s4": (zero, fy * r4),
        }
        J_params = stack_jacobian(
            [
                [zero + cols[n][0] for n in self.param_names],
                [zero + cols[n][1] for n in self.param_names],
            ]
        )
        return r, J_pcam, J_params

    def focal_mm(self, sensor: Sensor) -> float:
        """Mean of fx, fy times the pitch, mm."""
        return 0.5 * (float(self.fx_px) + float(self.fy_px)) * sensor.pixel_pitch_mm

    def perturbed_prior(
        self,
        *,
        c_error_mm: float,
        principal_point_error_mm: tuple[float, float],
        distortion_error: float,
        sensor: Sensor,
    ) -> OpenCVLens:
        """fx, fy in proportion to c = fx · pitch off by ``c_error_mm``; (cx, cy) off by the
        principal-point error in pixels (rows point down); every coefficient times
        ``1 − distortion_error``."""
        v = self.to_dict()
        ex, ey = principal_point_error_mm
        keep = 1.0 - distortion_error
        scale = 1.0 + c_error_mm / (self.fx_px * sensor.pixel_pitch_mm)  # c = fx · pitch
        geometry = {
            "fx_px": v["fx_px"] * scale,
            "fy_px": v["fy_px"] * scale,
            "cx_px": v["cx_px"] + ex / sensor.pixel_pitch_mm,
            "cy_px": v["cy_px"] - ey / sensor.pixel_pitch_mm,
        }
        return type(self)(**{k: (geometry[k] if k in geometry else val * keep) for k, val in v.items()})

    @classmethod
    def printed_prior(cls, focal_mm: float, sensor: Sensor) -> BrownLens:
        """A printed focal length is given to the photogrammetric camera: ``BrownLens(c =
        focal_mm)`` (an adjustment frees its groups, or reads a camera file of this model)."""
        return BrownLens.printed_prior(focal_mm, sensor)

    @classmethod
    def from_colmap_camera(cls, model: str, params: Sequence[float]) -> OpenCVLens | None:
        """COLMAP's perspective models, exactly: SIMPLE_PINHOLE (f, cx, cy), PINHOLE (fx, fy,
        cx, cy), SIMPLE_RADIAL (f, cx, cy, k), RADIAL (f, cx, cy, k1, k2), OPENCV (fx, fy, cx,
        cy, k1, k2, p1, p2), FULL_OPENCV (the first 12 of :attr:`param_names`); COLMAP's
        principal point is ours: OpenCV's = COLMAP's − 0.5.  None for another model; a wrong
        number of parameters raises ValueError."""
        layout = _COLMAP_LAYOUTS.get(model)
        return cls.from_colmap_layout(model, params, layout)

    def colmap_camera(self, sensor: Sensor) -> ColmapCamera:
        """Exact when s1-s4 are 0: COLMAP FULL_OPENCV has the other parameters in this order,
        its principal point is ours (OpenCV's + 0.5).  With a thin prism COLMAP has no
        equivalent: a least-squares FULL_OPENCV fit started at the 12 others, with its error."""
        v = np.array([float(getattr(self, n)) for n in FULL_OPENCV_PARAMS])
        if all(float(getattr(self, n)) == 0.0 for n in self.groups["thin_prism"]):
            v[2:4] += 0.5
            return ColmapCamera(params=tuple(map(float, v)), max_error_px=0.0, exact=True)
        return fit_full_opencv(self, sensor, x0=v)


#: COLMAP's perspective camera models: their parameters, as :class:`OpenCVLens` names them
_COLMAP_LAYOUTS = {
    "SIMPLE_PINHOLE": ("f", "cx_px", "cy_px"),
    "PINHOLE": ("fx_px", "fy_px", "cx_px", "cy_px"),
    "SIMPLE_RADIAL": ("f", "cx_px", "cy_px", "k1"),
    "RADIAL": ("f", "cx_px", "cy_px", "k1", "k2"),
    "OPENCV": ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": tuple(FULL_OPENCV_PARAMS),
}


def fit_full_opencv(lens: LensModel, sensor: Sensor, *, x0: ArrayLike) -> ColmapCamera:
    """A COLMAP FULL_OPENCV camera fitted to ``lens`` by least squares.

    The rays of a 61 x 41 pixel grid reaching the corners are projected through an
    :class:`OpenCVLens` without thin prism started at ``x0`` (the 12 :data:`FULL_OPENCV_PARAMS`,
    OpenCV pixel convention); the maximum error of the fit over a dense 241 x 161 grid is reported (px).
    """
    from scipy.optimize import least_squares

    S = sensor
    g = np.stack(np.meshgrid(np.linspace(0, S.width_px, 61), np.linspace(0, S.height_px, 41)), -1).reshape(
        -1, 2
    )
    d = lens.unproject(g, sensor=S)
    x0 = np.array(x0, dtype=np.float64)

    def full_opencv(v):
        return OpenCVLens(**dict(zip(FULL_OPENCV_PARAMS, map(float, v))))

    def res(v):
        return (full_opencv(v).project(d, sensor=S, on_failure="nan") - g).ravel()

    fit = least_squares(
        res, x0, x_scale="jac", method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=5000
    )
    fitted = full_opencv(fit.x)
    dense = np.stack(
        np.meshgrid(np.linspace(0, S.width_px, 241), np.linspace(0, S.height_px, 161)), -1
    ).reshape(-1, 2)
    err = np.linalg.norm(fitted.project(lens.unproject(dense, sensor=S), sensor=S) - dense, axis=-1)
    v = fit.x.copy()
    v[2:4] += 0.5
    return ColmapCamera(params=tuple(map(float, v)), max_error_px=float(np.max(err)), exact=False)
