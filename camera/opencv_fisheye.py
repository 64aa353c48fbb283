"""The ``opencv_fisheye`` lens model: OpenCV's fisheye model (Kannala–Brandt, k1–k4 on the
incidence angle), exactly ``cv2.fisheye.projectPoints`` and COLMAP's ``OPENCV_FISHEYE``.

Point -> pixel is closed form (the residual is the reprojection error, closed-form Jacobians)
and valid beyond 90° off the axis, up to the model's field (:meth:`OpenCVFisheyeLens.max_field_rad`:
where θ_d(θ) stops rising); pixel -> ray is a one-dimensional Newton iteration on θ.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .base import (
    INVERSE_TOL_PX,
    MAX_NEWTON_ITERATIONS,
    NEWTON_STEP_TOL_PX,
    TRACED_NEWTON_ITERATIONS,
    ColmapCamera,
    Components,
    LensInverseError,
    LensModel,
    OpenCVLayout,
    Sensor,
    split_pixels,
    split_points,
    stack2,
    stack_jacobian,
)
from .opencv import OpenCVLens
from .registry import register_lens_model

__all__ = ["OpenCVFisheyeLens", "sinc_cos"]

#: θ grid step (rad) of the scan for the end of the monotonic field in :meth:`max_field_rad`
_FIELD_SCAN_STEP_RAD = 1e-4


def sinc_cos(theta: Components) -> tuple[Components, Components]:
    """``(sin θ / θ, cos θ)`` for 0 <= θ <= π with ``+ − * /`` only (numpy or Dr.Jit arrays).

    Series of degree 10 / 12 at θ/16 (|θ/16| <= 0.2: truncation below 1e-17), then four
    doublings ``sinc(2t) = sinc(t) cos(t)``, ``cos(2t) = 1 − 2 (t sinc t)²``; agrees with
    ``np.sin``, ``np.cos`` to a few 1e-16.  Finite at θ = 0 (sinc 1).
    """
    t = theta * (1.0 / 16.0)
    h2 = t * t
    s = 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0 * (1.0 - h2 / 72.0 * (1.0 - h2 / 110.0))))
    c = 1.0 - h2 / 2.0 * (
        1.0 - h2 / 12.0 * (1.0 - h2 / 30.0 * (1.0 - h2 / 56.0 * (1.0 - h2 / 90.0 * (1.0 - h2 / 132.0))))
    )
    for _ in range(4):
        ts = t * s
        s, c = s * c, 1.0 - 2.0 * ts * ts
        t = 2.0 * t
    return s, c


@register_lens_model
@dataclass(frozen=True)
class OpenCVFisheyeLens(LensModel):
    """OpenCV's fisheye model, exactly ``cv2.fisheye.projectPoints`` (skew ``alpha = 0``) and
    COLMAP's ``OPENCV_FISHEYE`` (this parameter order).

    ======  ====  ==========================================================================
    name    unit  meaning
    ======  ====  ==========================================================================
    fx_px   px    focal length along image columns
    fy_px   px    focal length along image rows
    cx_px   px    principal point column, OpenCV pixel convention (``cx_ours − 0.5``)
    cy_px   px    principal point row, OpenCV pixel convention
    k1      1     θ³ coefficient of θ_d
    k2      1     θ⁵
    k3      1     θ⁷
    k4      1     θ⁹
    ======  ====  ==========================================================================

    A photo-frame point goes to OpenCV's frame ``(x, −y, −z)``; its angle off the axis is
    ``θ = atan2(ρ, z_cv)`` with ``ρ = √(x_cv² + y_cv²)`` (so θ > 90° for points with
    ``z_cv < 0``, behind the image plane), ``θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``,
    ``(a_d, b_d) = θ_d (x_cv, y_cv) / ρ``, ``col = fx a_d + cx + 0.5``,
    ``row = fy b_d + cy + 0.5``.  (OpenCV writes ``θ = atan(r)``, ``r = ρ / z_cv``: the same
    for z_cv > 0.)

    The field: :meth:`max_field_rad`, the first θ in (0, π] where ``dθ_d/dθ`` reaches 0 (π if
    none); θ_d is monotonic below it, so the inverse is unique.  :meth:`field_mask` (used by
    :meth:`project`) replaces the base class's in-front test (``z_cam < 0``) by
    ``θ < max_field_rad``: points at and beyond 90° project.

    :meth:`unproject` returns the ray scaled to ``z = −1`` where θ < 90° (the base contract)
    and the *unit* direction where θ >= 90° (no ``z = −1`` scaling exists there);
    :meth:`unproject_components` always returns the unit direction (the renderer normalises).
    :meth:`project_components` is numpy only (it needs ``atan2``; the renderer only traces
    :meth:`unproject_components`, which is ``+ − * /``).
    :meth:`residual` is ``project(p_cam) − pixel_measured`` in pixels along (col, row).
    """

    name: ClassVar[str] = "opencv_fisheye"
    #: ``cv2.fisheye``'s four coefficients
    opencv_layout: ClassVar[OpenCVLayout] = OpenCVLayout(
        terms=("k1", "k2", "k3", "k4"), lengths=(4,), written_lengths=(4,), fisheye=True
    )
    param_names: ClassVar[tuple[str, ...]] = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "k3", "k4")
    param_units: ClassVar[Mapping[str, str]] = MappingProxyType(
        {
            "fx_px": "px",
            "fy_px": "px",
            "cx_px": "px",
            "cy_px": "px",
            "k1": "1",
            "k2": "1",
            "k3": "1",
            "k4": "1",
        }
    )
    groups: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType(
        {
            "focal": ("fx_px", "fy_px"),
            "principal_point": ("cx_px", "cy_px"),
            "fisheye_radial": ("k1", "k2", "k3", "k4"),
        }
    )
    #: ``opencv_fisheye`` frees every parameter (OpenCV's ``cv2.fisheye.calibrate`` default).
    ap_presets: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType(
        {"opencv_fisheye": ("focal", "principal_point", "fisheye_radial")}
    )
    required_params: ClassVar[tuple[str, ...]] = ("fx_px", "fy_px", "cx_px", "cy_px")
    positive_params: ClassVar[tuple[str, ...]] = ("fx_px", "fy_px")
    unproject_is_iterative: ClassVar[bool] = True

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0

    # ---- the radial profile θ -> θ_d ----------------------------------------------------------

    def _poly(self, theta):
        """``(P, dθ_d/dθ)`` with ``θ_d = θ P(θ²)`` (numpy or Dr.Jit)."""
        t2 = theta * theta
        P = 1.0 + t2 * (self.k1 + t2 * (self.k2 + t2 * (self.k3 + t2 * self.k4)))
        dP = 1.0 + t2 * (3.0 * self.k1 + t2 * (5.0 * self.k2 + t2 * (7.0 * self.k3 + t2 * 9.0 * self.k4)))
        return P, dP

    def max_field_rad(self) -> float:
        """The end of the monotonic field (rad): the first θ in (0, π] where ``dθ_d/dθ <= 0``
        (on a 1e-4 rad scan), π when θ_d rises all the way."""
        theta = np.arange(0.0, math.pi + _FIELD_SCAN_STEP_RAD, _FIELD_SCAN_STEP_RAD)
        _, d = self._poly(theta)
        bad = np.nonzero(d <= 0.0)[0]
        return float(theta[bad[0]]) if bad.size else math.pi

    def field_mask(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """1 where the angle off the axis is below :meth:`max_field_rad` (beyond 90° too), NaN else."""
        theta = np.arctan2(np.hypot(x, y), -np.asarray(z, dtype=np.float64))
        return np.where(theta < self.max_field_rad(), 1.0, np.nan)

    # ---- the model -----------------------------------------------------------------------------

    # fx, fy, cx, cy are OpenCV's pixel intrinsics: the same rescaling to another sensor, focal
    # length and earlier-calibration prior (every distortion coefficient scaled)
    for_sensor = OpenCVLens.for_sensor
    focal_mm = OpenCVLens.focal_mm
    perturbed_prior = OpenCVLens.perturbed_prior

    def _angles(self, x, y, z):
        """numpy: ρ, θ and ``g = θ_d / ρ`` (its limit ``1 / z_cv`` on the axis)."""
        x, y, z = (np.asarray(v, dtype=np.float64) for v in (x, y, z))
        rho = np.hypot(x, y)
        theta = np.arctan2(rho, -z)
        P, dP = self._poly(theta)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(rho > 0, theta * P / np.where(rho > 0, rho, 1.0), -1.0 / z)
        return rho, theta, P, dP, g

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
        """numpy camera-frame components ``(x, y, z)`` (photo frame) -> pixel ``(col, row)``.

        Closed form, any angle off the axis (:meth:`project` masks the field); ``iterations``,
        ``on_failure`` accepted for a uniform interface, ignored.  numpy only (``atan2``).
        """
        _, _, _, _, g = self._angles(x, y, z)
        return self.fx_px * g * x + self.cx_px + 0.5, -self.fy_px * g * y + self.cy_px + 0.5

    def unproject_components(
        self,
        col: Components,
        row: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components, Components]:
        """Pixel components ``(col, row)`` -> the *unit* ray direction ``(dx, dy, dz)`` (photo frame).

        ``θ_d = |(a_d, b_d)|``; Newton on ``θ P(θ²) = θ_d`` from ``θ = θ_d``.  numpy input with
        ``iterations=None``: Newton safeguarded by bisection on the bracket ``[0,
        max_field_rad]`` (where θ_d rises), from ``min(θ_d, max_field_rad)``, at most
        2 x :data:`MAX_NEWTON_ITERATIONS` steps, until the step is below :data:`NEWTON_STEP_TOL_PX`, and
        checks the root (residual below :data:`INVERSE_TOL_PX`, ``0 <= θ < max_field_rad``),
        raising :class:`LensInverseError` (``on_failure="nan"``: NaN there); otherwise (Dr.Jit
        arrays, or a given count) exactly ``iterations`` steps (default
        :data:`TRACED_NEWTON_ITERATIONS`), no check.  ``+ − * /`` and ``** 0.5`` only.
        """
        if on_failure not in ("raise", "nan"):
            raise ValueError(f"on_failure must be 'raise' or 'nan', not {on_failure!r}")
        ad = (col - 0.5 - self.cx_px) / self.fx_px
        bd = (row - 0.5 - self.cy_px) / self.fy_px
        theta_d = (ad * ad + bd * bd) ** 0.5
        numpy_path = isinstance(theta_d, (np.ndarray, np.generic, float, int))
        scale = self.fx_px if isinstance(self.fx_px, float) else 1.0
        if not numpy_path or iterations is not None:
            n = TRACED_NEWTON_ITERATIONS if iterations is None else int(iterations)
            theta = theta_d
            for _ in range(n):
                P, dP = self._poly(theta)
                theta = theta - (theta * P - theta_d) / dP
        else:
            theta_d = np.asarray(theta_d, dtype=np.float64)
            finite = np.isfinite(theta_d)
            field = self.max_field_rad()
            # θ_d rises on [0, field]: the root is bracketed there; Newton steps that leave the
            # bracket are replaced by bisection (past the field's end θ_d falls again, and a θ⁹
            # term far out would take plain Newton many steps)
            lo = np.zeros_like(theta_d)
            hi = np.full_like(theta_d, field)
            theta = np.minimum(theta_d, field)
            with np.errstate(all="ignore"):
                for _ in range(2 * MAX_NEWTON_ITERATIONS):
                    P, dP = self._poly(theta)
                    f = theta * P - theta_d
                    lo = np.where(f < 0, theta, lo)
                    hi = np.where(f > 0, theta, hi)
                    new = theta - f / dP
                    new = np.where((new > lo) & (new < hi), new, 0.5 * (lo + hi))
                    step = new - theta
                    theta = new
                    if np.all(np.abs(step[finite] * scale) < NEWTON_STEP_TOL_PX):
                        break
                P, dP = self._poly(theta)
                err = np.abs(theta * P - theta_d) * scale
                good = (err < INVERSE_TOL_PX) & (theta >= 0) & (theta < field)
            bad = finite & ~good
            if np.any(bad):
                if on_failure == "raise":
                    worst = np.where(np.isfinite(err[bad]), err[bad], np.inf).max()
                    raise LensInverseError(
                        f"opencv_fisheye unproject: the iterative inverse did not converge for "
                        f"{int(np.count_nonzero(bad))} of {bad.size} points (worst residual "
                        f"{worst:.3g} px, tolerance {INVERSE_TOL_PX:g} px); these pixels lie "
                        f"beyond the model's field ({math.degrees(self.max_field_rad()):.1f}°, "
                        "where θ_d stops rising)"
                    )
                theta = np.where(bad, np.nan, theta)
            theta = np.where(finite, theta, np.nan)
        sinc, cos = sinc_cos(theta)
        P, _ = self._poly(theta)
        q = sinc / P  # sin θ / θ_d, finite on the axis
        # OpenCV frame (a_d q, b_d q, cos θ) -> photo frame (x, -y, -z)
        return ad * q, -(bd * q), -cos

    def unproject(self, pixel: ArrayLike, *, sensor: Sensor, on_failure: str = "raise") -> np.ndarray:
        """Pixels (..., 2) -> ray directions (..., 3), photo frame: scaled to ``z = −1`` where
        the ray is less than 90° off the axis (the base contract), unit length beyond."""
        col, row = split_pixels(pixel)
        d = np.stack(
            np.broadcast_arrays(*self.unproject_components(col, row, sensor=sensor, on_failure=on_failure)),
            axis=-1,
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            front = d[..., 2:] < 0
            return np.where(front, d / np.where(front, -d[..., 2:], 1.0), d)

    def pinhole_components(
        self, x: Components, y: Components, z: Components, *, sensor: Sensor
    ) -> tuple[Components, Components]:
        """The perspective pinhole with the same fx, fy and principal point -> ``(col, row)``."""
        inv_z = 1.0 / z
        return self.fx_px * (-x * inv_z) + self.cx_px + 0.5, self.fy_px * (y * inv_z) + self.cy_px + 0.5

    def residual_jacobians(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residual ``project(p_cam) − pixel_measured`` and its analytic Jacobians (float64).

        pixel_measured (..., 2) ``(col, row)``, p_cam (..., 3) photo camera frame
        (broadcastable).  Returns ``r`` (..., 2) px along (col, row), ``J_pcam`` (..., 2, 3)
        [px per unit of p_cam] and ``J_params`` (..., 2, 8) in :attr:`param_names` order.
        With ``g = θ_d / ρ``: ``col = fx g x + cx + 0.5``, ``row = −fy g y + cy + 0.5``;
        ``∂θ/∂ρ = −z / (ρ² + z²)``, ``∂θ/∂z = ρ / (ρ² + z²)``.
        """
        col, row = split_pixels(pixel_measured)
        X, Y, Z = split_points(p_cam)
        rho, theta, P, dP, g = self._angles(X, Y, Z)
        fx, fy = self.fx_px, self.fy_px
        r = stack2(fx * g * X + self.cx_px + 0.5 - col, -fy * g * Y + self.cy_px + 0.5 - row)
        shape = np.broadcast_shapes(np.shape(col), np.shape(X))
        zero = np.zeros(shape)
        rr = rho * rho + Z * Z
        with np.errstate(divide="ignore", invalid="ignore"):
            safe = np.where(rho > 0, rho, 1.0)
            # dg/dρ = (dθ_d/dθ · ∂θ/∂ρ − g) / ρ, 0 on the axis (g is even in ρ); dg/dz
            dg_drho = np.where(rho > 0, (dP * (-Z) / rr - g) / safe, 0.0)
            ux, uy = np.where(rho > 0, X / safe, 0.0), np.where(rho > 0, Y / safe, 0.0)
        dg = (dg_drho * ux, dg_drho * uy, dP / rr)
        J_pcam = stack_jacobian(
            [
                [fx * (X * dg[0] + g), fx * X * dg[1], fx * X * dg[2]],
                [-fy * Y * dg[0], -fy * (Y * dg[1] + g), -fy * Y * dg[2]],
            ]
        )
        one = zero + 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            # ∂θ_d/∂k_i = θ^(2i+1); divided by ρ (its limit on the axis: θ^(2i) / (−z))
            t_over_rho = np.where(rho > 0, theta / safe, -1.0 / Z)
        t2 = theta * theta
        cols = {
            "fx_px": (g * X, zero),
            "fy_px": (zero, -g * Y),
            "cx_px": (one, zero),
            "cy_px": (zero, one),
        }
        power = t2
        for k in ("k1", "k2", "k3", "k4"):
            cols[k] = (fx * X * t_over_rho * power, -fy * Y * t_over_rho * power)
            power = power * t2
        J_params = stack_jacobian(
            [[zero + cols[n][0] for n in self.param_names], [zero + cols[n][1] for n in self.param_names]]
        )
        return r, J_pcam, J_params

    @classmethod
    def printed_prior(cls, focal_mm: float, sensor: Sensor) -> OpenCVFisheyeLens:
        """The equidistant fisheye (k1-k4 = 0) of the printed focal length, centred."""
        f = focal_mm / sensor.pixel_pitch_mm
        return cls(fx_px=f, fy_px=f, cx_px=0.5 * sensor.width_px - 0.5, cy_px=0.5 * sensor.height_px - 0.5)

    @classmethod
    def from_colmap_camera(cls, model: str, params: Sequence[float]) -> OpenCVFisheyeLens | None:
        """COLMAP's fisheye models, exactly: OPENCV_FISHEYE (fx, fy, cx, cy, k1-k4),
        SIMPLE_RADIAL_FISHEYE (f, cx, cy, k: θ_d = θ (1 + k θ²)), RADIAL_FISHEYE (f, cx, cy,
        k1, k2); OpenCV's principal point = COLMAP's − 0.5.  None for another model; a wrong
        number of parameters raises ValueError."""
        layout = {
            "OPENCV_FISHEYE": cls.param_names,
            "SIMPLE_RADIAL_FISHEYE": ("f", "cx_px", "cy_px", "k1"),
            "RADIAL_FISHEYE": ("f", "cx_px", "cy_px", "k1", "k2"),
        }.get(model)
        return cls.from_colmap_layout(model, params, layout)

    def colmap_camera(self, sensor: Sensor) -> ColmapCamera:
        """Exact: COLMAP OPENCV_FISHEYE has these parameters in this order; its principal point
        is ours (OpenCV's + 0.5)."""
        v = self.to_vector().copy()
        v[2:4] += 0.5
        return ColmapCamera(params=tuple(map(float, v)), max_error_px=0.0, exact=True, model="OPENCV_FISHEYE")
