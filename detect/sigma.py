"""Calibrated centre uncertainty of ring-target detections (issue 16): the ``sigma_px`` that
``observations.csv`` carries.

The conic fit's own covariance (``RingDetection.sigma_px``) does not give the centre error of
a rendered dot: part of the edge residual is a misfit that does not move the centre (it stays
when the render's Monte Carlo noise falls with the spp), the noise that remains moves it more
than the fit's covariance says, and the perspective (eccentricity) bias is not corrected by
default.  The model, fitted against the truth on rendered image sets
(``benchmarks/fit_detector_sigma.py``; data ``detect/data/sigma_fit.csv.gz``, coefficients
``detect/data/sigma_model.json``), adds a noise part and the bias in quadrature, per axis of the dot's
ellipse (1-sigma along its minor and along its major axis, px; axis ``x`` = minor / major):

    sigma_x^2 = (k r^p (a / b)^q_x sigma_fit sqrt(1 - (m / rms)^2))^2 + s0^2
                + (c_x (n / C) r^w)^2 + (kappa_x (r^2 / f) sin(2 alpha) / 2)^2

The centre's 2x2 image covariance is ``R diag(sigma_major^2, sigma_minor^2) R^T`` with ``R``
the rotation by the ellipse's angle (the a axis's direction, :func:`axis_covariance_px2`);
``sigma_px`` (one number per detection, what an isotropic weighting uses) is the RMS of the
two, ``sqrt((sigma_minor^2 + sigma_major^2) / 2)``: the same mean squared error per
coordinate.

``sigma_fit`` the conic fit's sigma, ``rms`` its edge residual (px), ``m`` the misfit (px; the
square root is kept at least :data:`MIN_NOISE_FRACTION`), ``a >= b`` the dot ellipse's
semi-axes (px), ``r = sqrt(a b)`` the imaged dot radius, ``alpha = acos(b / a)`` its tilt and
``f`` the focal length in px (the lens's when it is known, an image set's
``camera_nominal.json``'s, else :data:`FOCAL_PER_WIDTH` x the image width).  ``n / C`` is the
noise over the dot's contrast, ``n`` the larger of the image's sensor noise
(``RingDetection.image_noise``) and the noise on the dot's flat inside (``dot_noise``; issue
14: on a site the render's noise of the sky's and the ground's light reaches the dots, 1.4-3.0
x the image's figure on the example site (per-scene medians), 0.9-1.4 x on the presets): the *level
noise*, the sensor noise of the pixels the edge profiles measure against the white and black
levels, which shifts the edges of neighbouring profiles together (they share pixels) and so
moves the centre without showing in the edge residual (measured on the own scene of issue 16:
its centre error along the major axis 1.17 x the model without this term, 1.00 x when
rendered without sensor noise; docs/conventions.md, "Level noise").  The eccentricity term is
dropped for a detection whose eccentricity the detector corrected (``normals``, ``pencil``).
docs/conventions.md (coded targets) gives the fit's figures and its checks.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from .ring import RingDetection

__all__ = [
    "FOCAL_PER_WIDTH",
    "MODEL_RESOURCE",
    "MIN_NOISE_FRACTION",
    "SigmaModel",
    "axis_covariance_px2",
    "calibrated_axis_sigma_px",
    "calibrated_sigma_px",
    "covariance_without_eccentricity_px2",
    "eccentricity_scale_px",
    "load_sigma_model",
    "relative_noise",
    "sigma_without_eccentricity_px",
]

#: Package resource (in ``facadebench.detect``) holding the shipped coefficients.
MODEL_RESOURCE = "data/sigma_model.json"

#: Focal length / image width assumed where no lens is given: the presets' 20 mm lens on an
#: APS-C sensor (a 69 deg horizontal field).
FOCAL_PER_WIDTH = 0.87

_KEYS = (
    "fit_scale",
    "radius_exponent",
    "minor_axis_ratio_exponent",
    "major_axis_ratio_exponent",
    "misfit_px",
    "floor_px",
    "minor_eccentricity_scale",
    "major_eccentricity_scale",
    "minor_level_noise_scale",
    "major_level_noise_scale",
    "level_noise_radius_exponent",
)
_SIGNED = (
    "radius_exponent",
    "minor_axis_ratio_exponent",
    "major_axis_ratio_exponent",
    "level_noise_radius_exponent",
)

#: Smallest share ``sqrt(1 - (m / rms)^2)`` of the conic fit's sigma the model keeps (an edge
#: residual at or below the misfit ``m``).
MIN_NOISE_FRACTION = 0.15


def eccentricity_scale_px(
    *, a_px: np.ndarray | Sequence[float], b_px: np.ndarray | Sequence[float], focal_px: float | np.ndarray
) -> np.ndarray:
    """(N,) on-axis eccentricity bias ``(r^2 / f) sin(2 alpha) / 2`` (px) of N ellipses with
    semi-axes ``a_px, b_px``: ``r^2 = a b``, ``cos alpha = b / a`` (docs/conventions.md, "The
    biases of a fitted ellipse centre"); ``focal_px`` a number or (N,)."""
    a = np.maximum(np.asarray(a_px, float), 1e-3)
    b = np.maximum(np.asarray(b_px, float), 1e-3)
    q = np.clip(np.minimum(a, b) / np.maximum(a, b), 0.0, 1.0)
    return a * b / np.asarray(focal_px, float) * q * np.sqrt(1.0 - q * q)


@dataclass(frozen=True)
class SigmaModel:
    """Per axis ``x`` of the dot's ellipse (minor, major): ``sigma_x^2 = (fit_scale
    r^radius_exponent (a / b)^x_axis_ratio_exponent sigma_fit sqrt(1 - (misfit_px / rms)^2))^2
    + floor_px^2 + (x_level_noise_scale (n / c) r^level_noise_radius_exponent)^2
    + (x_eccentricity_scale e)^2`` with ``n / c`` the image noise over the dot's contrast and
    ``e`` from :func:`eccentricity_scale_px` (module docstring); ``meta``: the fit's date,
    data hash, command and figures."""

    fit_scale: float
    radius_exponent: float
    minor_axis_ratio_exponent: float
    major_axis_ratio_exponent: float
    misfit_px: float
    floor_px: float
    minor_eccentricity_scale: float
    major_eccentricity_scale: float
    minor_level_noise_scale: float
    major_level_noise_scale: float
    level_noise_radius_exponent: float
    meta: Mapping[str, object] | None = None

    @property
    def eccentricity_scales(self) -> np.ndarray:
        """(2,) ``(minor_eccentricity_scale, major_eccentricity_scale)``."""
        return np.array([self.minor_eccentricity_scale, self.major_eccentricity_scale])

    @property
    def isotropic_eccentricity_scale(self) -> float:
        """The eccentricity scale of the RMS σ: ``sqrt((kappa_minor^2 + kappa_major^2) / 2)``."""
        return float(np.sqrt(0.5 * np.sum(self.eccentricity_scales**2)))

    def axis_noise_sigma_px(
        self,
        *,
        sigma_fit_px: np.ndarray | Sequence[float],
        rms_px: np.ndarray | Sequence[float],
        a_px: np.ndarray | Sequence[float],
        b_px: np.ndarray | Sequence[float],
        relative_noise: np.ndarray | Sequence[float] | None = None,
    ) -> np.ndarray:
        """(N, 2) the noise part (px, every term but the eccentricity bias's) along the minor
        (column 0) and the major axis (column 1) of N detections: conic-fit sigmas and edge
        residual RMS (px), semi-axes (px), ``relative_noise`` (N,) the image's noise sigma
        over the dot's contrast (unitless, :attr:`detect.ring.RingDetection.image_noise` /
        ``contrast``; None: 0, no level-noise term)."""
        a = np.maximum(np.asarray(a_px, float), 1e-3)
        b = np.maximum(np.asarray(b_px, float), 1e-3)
        r, q = np.sqrt(a * b), np.maximum(a, b) / np.minimum(a, b)
        rms = np.maximum(np.asarray(rms_px, float), 1e-12)
        share = np.sqrt(np.maximum(1.0 - (self.misfit_px / rms) ** 2, MIN_NOISE_FRACTION**2))
        base = self.fit_scale * r**self.radius_exponent * share * np.asarray(sigma_fit_px, float)
        rel = np.zeros(len(base)) if relative_noise is None else np.asarray(relative_noise, float)
        level = rel * r**self.level_noise_radius_exponent
        out = np.empty((len(base), 2))
        for j, (qx, cx) in enumerate(
            (
                (self.minor_axis_ratio_exponent, self.minor_level_noise_scale),
                (self.major_axis_ratio_exponent, self.major_level_noise_scale),
            )
        ):
            s = base * q**qx
            w = cx * level
            out[:, j] = np.sqrt(s * s + w * w + self.floor_px**2)
        return out

    def axis_sigma_px(
        self,
        *,
        sigma_fit_px: np.ndarray | Sequence[float],
        rms_px: np.ndarray | Sequence[float],
        a_px: np.ndarray | Sequence[float],
        b_px: np.ndarray | Sequence[float],
        eccentricity_px: np.ndarray | Sequence[float],
        relative_noise: np.ndarray | Sequence[float] | None = None,
    ) -> np.ndarray:
        """(N, 2) σ (px) along the minor (column 0) and the major axis (column 1):
        :meth:`axis_noise_sigma_px` (``relative_noise`` there) and each axis's share of the
        on-axis eccentricity biases ``eccentricity_px`` (N,) (px; 0 where corrected) in
        quadrature."""
        s = self.axis_noise_sigma_px(
            sigma_fit_px=sigma_fit_px, rms_px=rms_px, a_px=a_px, b_px=b_px, relative_noise=relative_noise
        )
        e = np.asarray(eccentricity_px, float)[:, None] * self.eccentricity_scales[None, :]
        return np.sqrt(s * s + e * e)

    def noise_sigma_px(
        self,
        *,
        sigma_fit_px: np.ndarray | Sequence[float],
        rms_px: np.ndarray | Sequence[float],
        a_px: np.ndarray | Sequence[float],
        b_px: np.ndarray | Sequence[float],
        relative_noise: np.ndarray | Sequence[float] | None = None,
    ) -> np.ndarray:
        """(N,) the RMS of the two axes' noise parts (:meth:`axis_noise_sigma_px`, px)."""
        s = self.axis_noise_sigma_px(
            sigma_fit_px=sigma_fit_px, rms_px=rms_px, a_px=a_px, b_px=b_px, relative_noise=relative_noise
        )
        return np.sqrt(0.5 * np.sum(s * s, axis=1))

    def sigma_px(
        self,
        *,
        sigma_fit_px: np.ndarray | Sequence[float],
        rms_px: np.ndarray | Sequence[float],
        a_px: np.ndarray | Sequence[float],
        b_px: np.ndarray | Sequence[float],
        eccentricity_px: np.ndarray | Sequence[float],
        relative_noise: np.ndarray | Sequence[float] | None = None,
    ) -> np.ndarray:
        """(N,) the isotropic σ (px): the RMS of the two axes' σ (:meth:`axis_sigma_px`)."""
        s = self.axis_sigma_px(
            sigma_fit_px=sigma_fit_px,
            rms_px=rms_px,
            a_px=a_px,
            b_px=b_px,
            eccentricity_px=eccentricity_px,
            relative_noise=relative_noise,
        )
        return np.sqrt(0.5 * np.sum(s * s, axis=1))

    def to_dict(self) -> dict:
        d = {k: float(getattr(self, k)) for k in _KEYS}
        if self.meta:
            d["meta"] = dict(self.meta)
        return d

    @classmethod
    def from_dict(cls, d: Mapping, *, source: str = "sigma model") -> SigmaModel:
        """The model of a JSON object; a missing or invalid key raises one line naming
        ``source``, the key and the fix."""
        vals = []
        for k in _KEYS:
            v = d.get(k)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or (v < 0 and k not in _SIGNED):
                what = "a number" if k in _SIGNED else "a number >= 0"
                raise ValueError(
                    f"{source}: {k}: must be {what}, got {v!r}; refit with benchmarks/fit_detector_sigma.py"
                )
            vals.append(float(v))
        return cls(*vals, meta=d.get("meta"))


@lru_cache(maxsize=1)
def load_sigma_model() -> SigmaModel:
    """The shipped model (``detect/data/sigma_model.json``)."""
    text = resources.files("facadebench.detect").joinpath(MODEL_RESOURCE).read_text()
    return SigmaModel.from_dict(json.loads(text), source=f"facadebench.detect/{MODEL_RESOURCE}")


def calibrated_axis_sigma_px(
    detections: Sequence[RingDetection],
    *,
    image_width_px: int,
    focal_px: float | None = None,
    model: SigmaModel | None = None,
) -> np.ndarray:
    """(N, 2) calibrated 1-sigma centre uncertainty (px) of ``detections`` along each dot
    ellipse's minor (column 0) and major axis (column 1; its direction ``ellipse[4]``).

    ``focal_px``: the camera's focal length in px where known; None: :data:`FOCAL_PER_WIDTH`
    x ``image_width_px``.  ``model``: default the shipped one (:func:`load_sigma_model`).  A
    detection whose eccentricity was corrected (``corrections``) has no eccentricity term.
    """
    if not detections:
        return np.zeros((0, 2))
    m = model or load_sigma_model()
    f = float(focal_px) if focal_px else FOCAL_PER_WIDTH * float(image_width_px)
    a = [d.ellipse[2] for d in detections]
    b = [d.ellipse[3] for d in detections]
    ecc = eccentricity_scale_px(a_px=a, b_px=b, focal_px=f)
    corrected = np.array([any(c.startswith("eccentricity") for c in d.corrections) for d in detections])
    ecc = np.where(corrected, 0.0, ecc)
    return m.axis_sigma_px(
        sigma_fit_px=[d.sigma_px for d in detections],
        rms_px=[d.rms_px for d in detections],
        a_px=a,
        b_px=b,
        eccentricity_px=ecc,
        relative_noise=[relative_noise(d) for d in detections],
    )


def relative_noise(detection: RingDetection) -> float:
    """The noise over the dot's contrast (unitless) of one detection: the level-noise feature
    of the model, the larger of the image's noise sigma and that on the dot's flat inside
    (``image_noise``, ``dot_noise``; issue 14: on a site the render's noise of the sky's and
    the ground's light reaches the dots where the image's own figure does not show it), over
    the contrast (0 where the contrast is not positive)."""
    c = abs(float(detection.contrast))
    n = max(float(detection.image_noise), float(detection.dot_noise))
    return n / c if c > 0 else 0.0


def calibrated_sigma_px(
    detections: Sequence[RingDetection],
    *,
    image_width_px: int,
    focal_px: float | None = None,
    model: SigmaModel | None = None,
) -> np.ndarray:
    """(N,) the isotropic σ (px) of ``detections``: the RMS of the two axes' σ of
    :func:`calibrated_axis_sigma_px` (same arguments)."""
    s = calibrated_axis_sigma_px(detections, image_width_px=image_width_px, focal_px=focal_px, model=model)
    return np.sqrt(0.5 * np.sum(s * s, axis=1))


def axis_covariance_px2(
    *,
    sigma_minor_px: np.ndarray | Sequence[float],
    sigma_major_px: np.ndarray | Sequence[float],
    angle_deg: np.ndarray | Sequence[float],
) -> np.ndarray:
    """(N, 2, 2) image covariance (px², (col, row)) of N centres with σ ``sigma_minor_px``,
    ``sigma_major_px`` (px) along the minor and the major axis of their ellipse, the major
    axis at ``angle_deg`` (degrees from +col toward +row): ``R diag(major², minor²) Rᵀ``."""
    t = np.radians(np.asarray(angle_deg, float))
    c, s = np.cos(t), np.sin(t)  # major axis (c, s), minor axis (-s, c)
    smaj2 = np.asarray(sigma_major_px, float) ** 2
    smin2 = np.asarray(sigma_minor_px, float) ** 2
    cov = np.empty((len(t), 2, 2))
    cov[:, 0, 0] = smaj2 * c * c + smin2 * s * s
    cov[:, 1, 1] = smaj2 * s * s + smin2 * c * c
    cov[:, 0, 1] = cov[:, 1, 0] = (smaj2 - smin2) * c * s
    return cov


def covariance_without_eccentricity_px2(
    covariance_px2: np.ndarray,
    *,
    eccentricity_px: np.ndarray | Sequence[float],
    angle_deg: np.ndarray | Sequence[float],
    model: SigmaModel | None = None,
) -> np.ndarray:
    """(N, 2, 2) covariance (px²) of N observations whose eccentricity bias has been
    corrected: each axis's eccentricity term ``(kappa_x e)^2`` taken out of ``covariance_px2``
    (N, 2, 2) along the minor and the major axis of the dot's ellipse (major axis at
    ``angle_deg``, degrees from +col toward +row; ``eccentricity_px``: e of
    :func:`eccentricity_scale_px`, px), every eigenvalue kept at least ``floor_px^2``.
    ``model``: default the shipped one."""
    m = model or load_sigma_model()
    e = np.asarray(eccentricity_px, float)
    term = axis_covariance_px2(
        sigma_minor_px=m.minor_eccentricity_scale * e,
        sigma_major_px=m.major_eccentricity_scale * e,
        angle_deg=angle_deg,
    )
    lam, vec = np.linalg.eigh(np.asarray(covariance_px2, float) - term)
    lam = np.maximum(lam, m.floor_px**2)
    out = np.einsum("nij,nj,nkj->nik", vec, lam, vec)
    return 0.5 * (out + out.transpose(0, 2, 1))  # exactly symmetric


def sigma_without_eccentricity_px(
    sigma_px: np.ndarray | Sequence[float],
    *,
    eccentricity_px: np.ndarray | Sequence[float],
    model: SigmaModel | None = None,
) -> np.ndarray:
    """(N,) isotropic σ (px) of N observations whose eccentricity bias has been corrected:
    the RMS σ's eccentricity term ``(isotropic_eccentricity_scale e)^2`` taken out of
    ``sigma_px^2`` in quadrature (``eccentricity_px``: e of :func:`eccentricity_scale_px`,
    px), never below the model's ``floor_px``.  ``model``: default the shipped one."""
    m = model or load_sigma_model()
    s = np.asarray(sigma_px, float)
    e = m.isotropic_eccentricity_scale * np.asarray(eccentricity_px, float)
    return np.sqrt(np.maximum(s * s - e * e, m.floor_px**2))
