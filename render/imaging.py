"""Image formation: linear radiance -> electrons -> digital numbers -> a 16-bit grey PNG.

All numpy; no Mitsuba. Steps (:func:`form_image`):

1. **grey**: luminance of linear RGB, ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` (Rec. 709 / sRGB
   primaries; the scene's albedos are grey, so R = G = B in practice). A (H, W) array is taken
   as grey already.
2. **exposure**: ``e = L * k`` electrons with ``k = white_fraction * full_well_e / L_white``,
   where ``L_white = (E_sun + pi * L_sky) / pi`` is the radiance of a white (albedo 1)
   Lambertian surface lit by the sun at normal incidence plus the whole sky (analytic:
   ``L = albedo (E_sun cos i + pi L_sky) / pi``). So such a surface fills ``white_fraction``
   of the full well; the slope (albedo ~0.35, oblique sun) and the targets' white
   (:data:`render.build.DECAL_WHITE`) sit below it.
3. **noise** (``imaging.noise``): photon shot noise ``Poisson(e)``, then Gaussian read noise
   ``N(0, read_noise_e)``, from one seeded ``np.random.Generator``.
4. **clipping** to ``[0, full_well_e]`` and **quantisation**
   ``DN = round(e * (2^bits - 1) / full_well_e)`` (so DN in ``[0, 2^bits - 1]``; the full well
   is the top code).

PNG scaling: the file stores the DN *as is* in a 16-bit grey PNG (a 14-bit camera's values
lie in 0..16383, like raw data in a 16-bit container; no rescaling, so no rounding twice).
To get a signal in [0, 1] divide by ``2^bits - 1`` (:func:`dn_to_unit`); the bit depth goes
into the image set's manifest. With ``imaging.noise = False`` the image is the noise-free
quantised one (exposure, clipping and quantisation only).

For tests the linear float32 radiance can be kept next to it as ``.npy``
(:func:`save_linear` / :func:`load_linear`).

**The photograph** (:func:`develop`, :func:`encode`, :func:`preview_jpeg`; docs/imaging.md):
the settings of ``[camera.imaging]`` beyond the above, all off by default (then
:func:`develop` is :func:`form_image`, bit for bit): lateral chromatic aberration (the R and B
channels resampled with the lens's distortion scaled per channel, cubic B-spline), vignetting (cos^4 of the
field angle times a polynomial in the radius), exposure (fixed or auto to a target mean, plus
stops), colour (RGB DN; else grey), a Bayer mosaic (noise per photosite, demosaiced with
``cv2.cvtColor``), and the output: ``png16`` (linear DN, as above; RGB as a 16-bit colour PNG),
``png8`` or ``jpeg`` (the tone curve of the signal in [0, 1], 8 bits). Every image also gets an
8-bit sRGB JPEG preview (:func:`preview_jpeg`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from facadebench.scenes.io import atomic_write_bytes
from facadebench.scenes.scene import Imaging, Lighting

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor

__all__ = [
    "LUMA_WEIGHTS",
    "PREVIEW_JPEG_QUALITY",
    "Developed",
    "FIELD_STEP_PX",
    "apply_chromatic_aberration",
    "chromatic_aberration_maps",
    "demosaic",
    "develop",
    "encode",
    "image_extension",
    "mosaic",
    "preview_jpeg",
    "tone_curve",
    "vignetting_factor",
    "write_image",
    "dn_to_unit",
    "electrons",
    "electrons_per_radiance",
    "form_image",
    "grey",
    "load_linear",
    "quantise",
    "read_png",
    "save_linear",
    "white_radiance",
    "write_png",
]

#: Rec. 709 luminance weights of linear R, G, B.
LUMA_WEIGHTS = np.array([0.2126, 0.7152, 0.0722])


def grey(radiance: ArrayLike) -> np.ndarray:
    """Linear grey (H, W) float32 from linear RGB (H, W, 3), RGBA (H, W, 4) or grey (H, W[, 1])."""
    a = np.asarray(radiance)
    if a.ndim == 2:
        return a.astype(np.float32, copy=False)
    if a.ndim == 3 and a.shape[2] == 1:
        return a[..., 0].astype(np.float32, copy=False)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        return (a[..., :3].astype(np.float64) @ LUMA_WEIGHTS).astype(np.float32)
    raise ValueError(f"grey: expected (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), got {a.shape}")


def white_radiance(lighting: Lighting) -> float:
    """Radiance of a white Lambertian surface facing the sun: ``(E_sun + pi L_sky) / pi``."""
    return (float(lighting.sun_irradiance) + math.pi * float(lighting.sky_radiance)) / math.pi


def electrons_per_radiance(imaging: Imaging, lighting: Lighting) -> float:
    """Exposure k (electrons per unit radiance): white surface -> white_fraction * full well."""
    lw = white_radiance(lighting)
    if not lw > 0:
        raise ValueError("no light: sun_irradiance and sky_radiance are both 0")
    return float(imaging.white_fraction) * float(imaging.full_well_e) / lw


def electrons(
    radiance: ArrayLike,
    *,
    imaging: Imaging,
    lighting: Lighting,
    rng: np.random.Generator | None = None,
    noise: bool | None = None,
    e_per_radiance: float | None = None,
) -> np.ndarray:
    """Electrons (H, W) float64 before clipping: exposure, then shot and read noise if enabled.

    ``noise`` overrides ``imaging.noise``; with noise a ``rng`` is required. ``e_per_radiance``:
    the exposure k (default :func:`electrons_per_radiance`, the fixed exposure).
    """
    L = grey(radiance).astype(np.float64)
    if not np.all(np.isfinite(L)):
        raise ValueError("radiance has NaN or infinite values")
    k = electrons_per_radiance(imaging, lighting) if e_per_radiance is None else float(e_per_radiance)
    e = np.maximum(L, 0.0) * k
    if imaging.noise if noise is None else noise:
        if rng is None:
            raise ValueError("noise needs a seeded np.random.Generator (rng=...)")
        e = rng.poisson(e).astype(np.float64)
        if imaging.read_noise_e > 0:
            e = e + rng.normal(0.0, float(imaging.read_noise_e), size=e.shape)
    return e


def quantise(e: ArrayLike, *, imaging: Imaging) -> np.ndarray:
    """Clip electrons to [0, full well], DN = round(e (2^bits - 1) / full well) as uint16."""
    bits = int(imaging.bit_depth)
    if not 1 <= bits <= 16:
        raise ValueError(f"bit_depth must be 1..16, got {bits}")
    top = (1 << bits) - 1
    fw = float(imaging.full_well_e)
    dn = np.rint(np.clip(np.asarray(e, dtype=np.float64), 0.0, fw) * (top / fw))
    return np.clip(dn, 0, top).astype(np.uint16)


def form_image(
    radiance: ArrayLike,
    *,
    imaging: Imaging,
    lighting: Lighting,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    noise: bool | None = None,
) -> np.ndarray:
    """Linear radiance (H, W[, 3]) -> DN (H, W) uint16 (module docstring).

    Noise (``imaging.noise`` unless ``noise`` is given) is drawn from ``rng`` or from
    ``np.random.default_rng(seed)``; the same seed gives the same image.
    """
    use_noise = imaging.noise if noise is None else noise
    if use_noise and rng is None:
        if seed is None:
            raise ValueError("form_image with noise needs a seed (or rng)")
        rng = np.random.default_rng(seed)
    e = electrons(radiance, imaging=imaging, lighting=lighting, rng=rng, noise=use_noise)
    return quantise(e, imaging=imaging)


def dn_to_unit(dn: ArrayLike, *, bit_depth: int) -> np.ndarray:
    """DN -> float64 signal in [0, 1] (divide by 2^bits - 1)."""
    return np.asarray(dn, dtype=np.float64) / float((1 << int(bit_depth)) - 1)


def write_png(path: str | os.PathLike, dn: ArrayLike) -> str:
    """Write DN (H, W) uint16 as a 16-bit grey PNG, atomically (temp file + rename). Returns path."""
    import cv2

    a = np.asarray(dn)
    if a.ndim != 2 or a.dtype != np.uint16:
        raise ValueError(f"write_png: expected a (H, W) uint16 array, got {a.shape} {a.dtype}")
    path = os.fspath(path)
    ok, buf = cv2.imencode(".png", a)
    if not ok:  # pragma: no cover - cv2 failure
        raise OSError(f"could not encode PNG for {path}")
    atomic_write_bytes(path, buf.tobytes())
    return path


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a 16-bit grey PNG written by :func:`write_png`: (H, W) uint16 (DN as stored)."""
    import cv2

    a = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise OSError(f"could not read image {path}")
    if a.ndim != 2 or a.dtype != np.uint16:
        raise ValueError(f"{path}: not a 16-bit grey PNG ({a.shape}, {a.dtype})")
    return a


def save_linear(path: str | os.PathLike, radiance: ArrayLike) -> str:
    """Save linear radiance as float32 ``.npy`` atomically (for tests and checks). Returns path."""
    import io

    a = np.ascontiguousarray(np.asarray(radiance, dtype=np.float32))
    path = os.fspath(path)
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_linear(path: str | os.PathLike) -> np.ndarray:
    """Load an array saved by :func:`save_linear` (float32)."""
    return np.load(os.fspath(path), allow_pickle=False)


# ------------------------------------------------------------------------- the photograph

#: JPEG quality of the previews (``previews/NAME.jpg``).
PREVIEW_JPEG_QUALITY = 90


def _pixel_centres(sensor: Sensor) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) column and row of every pixel centre (``j + 0.5``, ``i + 0.5``), float64."""
    col = np.arange(sensor.width_px, dtype=np.float64) + 0.5
    row = np.arange(sensor.height_px, dtype=np.float64) + 0.5
    return np.meshgrid(col, row)


def _on_grid(fn, sensor: Sensor, step_px: int | None) -> np.ndarray:
    """``fn(p)`` ((..., 2) pixel coordinates -> (...) values) at every pixel centre, (H, W):
    exactly (``step_px`` None) or on every ``step_px``-th pixel centre (first and last
    included) and interpolated by bicubic splines (``scipy.interpolate.RectBivariateSpline``)."""
    W, H = sensor.width_px, sensor.height_px
    allc, allr = np.arange(W) + 0.5, np.arange(H) + 0.5
    if step_px is None:
        col, row = np.meshgrid(allc, allr)
        return fn(np.stack([col, row], axis=-1))
    from scipy.interpolate import RectBivariateSpline

    nc, nr = (max(4, math.ceil((n - 1) / int(step_px)) + 1) for n in (W, H))
    cols, rows = np.linspace(0.5, W - 0.5, nc), np.linspace(0.5, H - 0.5, nr)
    pc, pr = np.meshgrid(cols, rows)
    values = fn(np.stack([pc, pr], axis=-1))
    return RectBivariateSpline(rows, cols, values, kx=3, ky=3, s=0)(allr, allc)


#: The smooth fields of the last few lenses (key: lens model, parameters, sensor, setting):
#: the stations of an image set share their camera, so each field is computed once per set.
_FIELDS: dict[tuple, np.ndarray] = {}
_FIELDS_KEPT = 4


def _cached_field(kind: str, lens: LensModel, sensor: Sensor, setting, compute) -> np.ndarray:
    """``compute()`` (an (H, W) or (2, H, W) array), remembered for the same lens and sensor."""
    key = (kind, lens.name, tuple(lens.to_dict().items()), sensor, setting)
    if key not in _FIELDS:
        while len(_FIELDS) >= _FIELDS_KEPT:
            _FIELDS.pop(next(iter(_FIELDS)))
        _FIELDS[key] = compute()
    return _FIELDS[key]


#: Grid step (px) of the smooth per-pixel fields (the vignetting's cos^4, the chromatic
#: aberration's maps) that :func:`develop` interpolates rather than computes at every pixel.
FIELD_STEP_PX = 16


def vignetting_factor(
    lens: LensModel, sensor: Sensor, *, poly: tuple[float, float, float], step_px: int | None = None
) -> np.ndarray:
    """Relative illumination (H, W) float64 of the ``cos4`` model (docs/imaging.md):
    ``cos^4(theta) (1 + v1 r^2 + v2 r^4 + v3 r^6)``, theta the angle between a pixel centre's
    ray (the lens model's exact ``unproject``) and the optical axis, r the pixel centre's
    distance from the image centre over the half diagonal (1 in the corners); clipped at 0.
    ``step_px``: cos^4 computed on a grid of every n-th pixel and interpolated (bicubic
    splines; within 1e-6 of the exact value, tested), None: at every pixel."""

    def cos4(p):
        d = lens.unproject(p, sensor=sensor)  # (..., 3), z = -1
        cos2 = 1.0 / np.einsum("...i,...i->...", d, d)  # cos^2 = z^2 / |d|^2 with z = -1
        return cos2 * cos2

    c4 = _on_grid(cos4, sensor, step_px)
    col, row = _pixel_centres(sensor)
    half_diag = 0.5 * math.hypot(sensor.width_px, sensor.height_px)
    r2 = ((col - 0.5 * sensor.width_px) ** 2 + (row - 0.5 * sensor.height_px) ** 2) / half_diag**2
    v1, v2, v3 = (float(v) for v in poly)
    return np.maximum(c4 * (1.0 + r2 * (v1 + r2 * (v2 + r2 * v3))), 0.0)


def chromatic_aberration_maps(
    lens: LensModel, sensor: Sensor, *, fraction: float, step_px: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Where a channel whose distortion is ``(1 + fraction)`` times the lens's samples the
    rendered image: ``(map_col, map_row)`` (H, W) float64 in pixel coordinates (centres at
    ``i + 0.5``), for every output pixel centre p.

    The lens model maps a pixel p to its ideal (pinhole: same principal distance and point, no
    distortion) pixel ``u(p) = pinhole(unproject(p))``; the channel's lens maps p to
    ``u_c(p) = p + (1 + fraction) (u(p) - p)`` (its distortion field scaled; for a Brown lens
    exactly every distortion coefficient times ``1 + fraction``), so it sees at p what the
    rendered (green) image shows at ``q = project(pinhole^-1(u_c(p)))``.

    ``step_px``: None computes q at every pixel (exact); n computes it on a grid of every n-th
    pixel centre (the first and last included) and interpolates the displacement ``q - p``
    with bicubic splines (``scipy.interpolate.RectBivariateSpline``): the distortion is smooth,
    so at n = 16 the maps differ from the exact ones by under 1e-4 px over the image (tested)
    at a fraction of the cost (the lens's iterative ``project`` at every pixel takes seconds
    per megapixel).
    """
    col, row = _pixel_centres(sensor)
    if step_px is None:
        return _ca_map_at(lens, sensor, np.stack([col, row], axis=-1), fraction)

    def shift(axis):
        def fn(p):
            return _ca_map_at(lens, sensor, p, fraction)[axis] - p[..., axis]

        return fn

    return col + _on_grid(shift(0), sensor, step_px), row + _on_grid(shift(1), sensor, step_px)


def _ca_map_at(
    lens: LensModel, sensor: Sensor, p: np.ndarray, fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`chromatic_aberration_maps` at the pixels ``p`` (..., 2), exactly."""
    d = lens.unproject(p, sensor=sensor)
    u = lens.project_pinhole(d, sensor=sensor)
    uc = p + (1.0 + float(fraction)) * (u - p)
    # the pinhole is affine in (dx, dy) at z = -1: invert it from three points
    e = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -1.0]])
    q0, qx, qy = lens.project_pinhole(e, sensor=sensor)
    A = np.stack([qx - q0, qy - q0], axis=-1)  # (2, 2): d(col, row) / d(dx, dy)
    dxy = np.linalg.solve(A, (uc - q0).reshape(-1, 2).T).T.reshape(uc.shape)
    ray = np.concatenate([dxy, -np.ones(dxy.shape[:-1] + (1,))], axis=-1)
    q = lens.project(ray, sensor=sensor, on_failure="nan")
    return q[..., 0], q[..., 1]


def apply_chromatic_aberration(
    rgb: ArrayLike, lens: LensModel, sensor: Sensor, *, fractions: tuple[float, float]
) -> np.ndarray:
    """Lateral chromatic aberration: linear RGB (H, W, 3) -> (H, W, 3) float32, the R and B
    channels resampled at :func:`chromatic_aberration_maps` of ``fractions = (k_R, k_B)``
    (interpolated from every :data:`FIELD_STEP_PX`-th pixel) by
    cubic B-spline interpolation (``scipy.ndimage.map_coordinates``, order 3, edges
    replicated: it reproduces cubic polynomials, so a spot's centroid moves exactly with the
    map; OpenCV's bicubic remap, a Keys kernel of a = -0.75, shifts it by up to 0.05 px); G (the
    truth's channel) as rendered."""
    from scipy import ndimage

    a = np.asarray(rgb, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] < 3 or a.shape[:2] != (sensor.height_px, sensor.width_px):
        raise ValueError(
            f"chromatic aberration: expected a ({sensor.height_px}, {sensor.width_px}, 3) RGB image, got {a.shape}"
        )
    out = np.array(a[..., :3], dtype=np.float32, copy=True)
    for ch, k in zip((0, 2), fractions):
        if k == 0.0:
            continue

        def coordinates(k=k):
            mc, mr = chromatic_aberration_maps(lens, sensor, fraction=k, step_px=FIELD_STEP_PX)
            # array index = pixel coordinate - 0.5 (pixel centres at i + 0.5); outside the lens's field: the edge
            return np.stack([np.nan_to_num(mr, nan=0.5) - 0.5, np.nan_to_num(mc, nan=0.5) - 0.5])

        coords = _cached_field("chromatic_aberration", lens, sensor, float(k), coordinates)
        out[..., ch] = ndimage.map_coordinates(a[..., ch], coords, order=3, mode="nearest")
    return out


#: Row/column offsets of R, G, G, B... in a 2 x 2 Bayer cell: pattern letter k sits at
#: ``(k // 2, k % 2)``.
_CHANNEL = {"R": 0, "G": 1, "B": 2}


def mosaic(rgb: ArrayLike, *, pattern: str) -> np.ndarray:
    """A Bayer mosaic (H, W) of RGB (H, W, 3): each photosite keeps its filter's channel;
    ``pattern`` (``"RGGB"``, ...) names the 2 x 2 cell row by row from the top-left pixel."""
    a = np.asarray(rgb)
    out = np.empty(a.shape[:2], dtype=a.dtype)
    for k, letter in enumerate(pattern):
        i, j = divmod(k, 2)
        out[i::2, j::2] = a[i::2, j::2, _CHANNEL[letter]]
    return out


def demosaic(raw: ArrayLike, *, pattern: str) -> np.ndarray:
    """Bayer mosaic (H, W) uint8 or uint16 -> RGB (H, W, 3) of the same type
    (``cv2.cvtColor`` with ``COLOR_Bayer<pattern>2RGB``, bilinear)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(raw), getattr(cv2, f"COLOR_Bayer{pattern}2RGB"))


@dataclass(frozen=True, eq=False)
class Developed:
    """An image as the camera stores it before encoding: ``dn`` (H, W) grey or (H, W, 3) RGB
    uint16 DN in ``[0, 2^bit_depth - 1]``; ``e_per_radiance`` the exposure k used (electrons
    per unit radiance)."""

    dn: np.ndarray
    bit_depth: int
    e_per_radiance: float


def develop(
    radiance: ArrayLike,
    *,
    imaging: Imaging,
    lighting: Lighting,
    lens: LensModel | None = None,
    sensor: Sensor | None = None,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
) -> Developed:
    """Linear radiance (H, W[, 3]) -> :class:`Developed`, every step of docs/imaging.md:
    chromatic aberration, vignetting (both need ``lens`` and ``sensor``, the image's full film),
    exposure, Bayer mosaic, noise, quantisation, demosaicing. With the paper's settings
    (``imaging.effects`` empty) the DN are :func:`form_image`'s, bit for bit."""
    im = imaging
    if im.noise and rng is None:
        if seed is None:
            raise ValueError("develop with noise needs a seed (or rng)")
        rng = np.random.default_rng(seed)
    a = np.asarray(radiance, dtype=np.float32)
    if a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    elif a.ndim == 3 and a.shape[2] == 1:  # a mono variant's film: grey (R = G = B)
        a = a[..., 0]
    optical = any(im.chromatic_aberration) or im.vignetting != "none"
    if optical and (lens is None or sensor is None):
        raise ValueError("develop: chromatic aberration and vignetting need the lens and the sensor")
    if any(im.chromatic_aberration):
        rgb = a if a.ndim == 3 else np.repeat(a[..., None], 3, axis=2)
        a = apply_chromatic_aberration(rgb, lens, sensor, fractions=tuple(im.chromatic_aberration))
    if im.colour:
        lin = a.astype(np.float64) if a.ndim == 3 else np.repeat(a[..., None], 3, axis=2).astype(np.float64)
    else:
        lin = grey(a).astype(np.float64)
    if not np.all(np.isfinite(lin)):
        raise ValueError("radiance has NaN or infinite values")
    if im.vignetting == "cos4":
        poly = tuple(im.vignetting_poly)
        v = _cached_field(
            "vignetting",
            lens,
            sensor,
            poly,
            lambda: vignetting_factor(lens, sensor, poly=poly, step_px=FIELD_STEP_PX),
        )
        lin = lin * (v[..., None] if lin.ndim == 3 else v)
    lin = np.maximum(lin, 0.0)
    if im.exposure == "auto":
        mean = float(np.mean(lin @ LUMA_WEIGHTS if lin.ndim == 3 else lin))
        if not mean > 0:
            raise ValueError("auto exposure: the image is black (mean radiance 0)")
        k = float(im.exposure_target) * float(im.full_well_e) / mean
    else:
        k = electrons_per_radiance(im, lighting)
    if im.exposure_ev != 0.0:
        k = k * 2.0 ** float(im.exposure_ev)
    if im.bayer != "none":
        lin = mosaic(lin, pattern=im.bayer)
    if lin.ndim == 2:
        dn = quantise(electrons(lin, imaging=im, lighting=lighting, rng=rng, e_per_radiance=k), imaging=im)
    else:
        dn = np.stack(
            [
                quantise(
                    electrons(lin[..., c], imaging=im, lighting=lighting, rng=rng, e_per_radiance=k),
                    imaging=im,
                )
                for c in range(3)
            ],
            axis=-1,
        )
    if im.bayer != "none":
        dn = demosaic(dn, pattern=im.bayer)
    return Developed(dn=dn, bit_depth=int(im.bit_depth), e_per_radiance=k)


def tone_curve(signal: ArrayLike, *, curve: str) -> np.ndarray:
    """Signal in [0, 1] (linear) -> display value in [0, 1] float64: ``"srgb"`` the sRGB
    transfer function (IEC 61966-2-1: ``12.92 v`` below 0.0031308, else ``1.055 v^(1/2.4) -
    0.055``), ``"linear"`` the identity."""
    v = np.clip(np.asarray(signal, dtype=np.float64), 0.0, 1.0)
    if curve == "linear":
        return v
    if curve == "srgb":
        return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)
    raise ValueError(f"unknown tone curve {curve!r}; choose srgb or linear")


def _eight_bit(dev: Developed, curve: str) -> np.ndarray:
    """DN -> 8-bit display values ``round(255 tone(DN / (2^bits - 1)))``, by a lookup table of
    every DN (the same numbers, computed once per code instead of once per pixel)."""
    top = (1 << int(dev.bit_depth)) - 1
    codes = np.arange(top + 1, dtype=np.float64)
    lut = np.rint(255.0 * tone_curve(dn_to_unit(codes, bit_depth=dev.bit_depth), curve=curve)).astype(
        np.uint8
    )
    return lut[np.minimum(dev.dn, top)]


def _encode_array(a: np.ndarray, ext: str, params: list[int]) -> bytes:
    import cv2

    if a.ndim == 3:
        a = np.ascontiguousarray(a[..., ::-1])  # RGB -> OpenCV's BGR
    ok, buf = cv2.imencode(ext, a, params)
    if not ok:  # pragma: no cover - cv2 failure
        raise OSError(f"could not encode {ext} image")
    return buf.tobytes()


def image_extension(imaging: Imaging) -> str:
    """File name extension of the images of ``imaging.output``: ``.png`` or ``.jpg``."""
    return ".jpg" if imaging.output == "jpeg" else ".png"


def encode(dev: Developed, *, imaging: Imaging) -> bytes:
    """The image file's bytes for ``imaging.output``: ``png16`` the DN as they are (16-bit grey
    or RGB PNG), ``png8`` the 8-bit tone-curved values as PNG, ``jpeg`` the same as JPEG of
    ``jpeg_quality`` (4:2:0 chroma for colour, OpenCV's default)."""
    import cv2

    if imaging.output == "png16":
        return _encode_array(dev.dn, ".png", [])
    v = _eight_bit(dev, imaging.tone_curve)
    if imaging.output == "png8":
        return _encode_array(v, ".png", [])
    if imaging.output == "jpeg":
        return _encode_array(v, ".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(imaging.jpeg_quality)])
    raise ValueError(f"unknown output {imaging.output!r}; choose png16, png8 or jpeg")


def preview_jpeg(dev: Developed) -> bytes:
    """An 8-bit sRGB JPEG (quality :data:`PREVIEW_JPEG_QUALITY`) of the image for viewing:
    the sRGB tone curve of DN / (2^bits - 1), whatever the output (not for measuring)."""
    import cv2

    return _encode_array(_eight_bit(dev, "srgb"), ".jpg", [cv2.IMWRITE_JPEG_QUALITY, PREVIEW_JPEG_QUALITY])


def write_image(path: str | os.PathLike, dev: Developed, *, imaging: Imaging) -> str:
    """Write :func:`encode` of ``dev`` to ``path`` atomically. Returns path."""
    path = os.fspath(path)
    atomic_write_bytes(path, encode(dev, imaging=imaging))
    return path
