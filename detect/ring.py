"""Ring-coded target detection: candidate dots, sub-pixel edge points, conic fit, decoding.

Pipeline for one grey image (float, any scale; :func:`detect_rings`):

1. **Candidates.**  Threshold against a local mean (a box filter of 3.4 x the largest dot
   radius, so a dot's window always holds dark gap pixels; offset 3 noise sigma), 4-connected
   components, a filter on area and bounding box, then each component's second moments give
   an initial ellipse; a component whose area differs from its moment ellipse's is not
   elliptical.  Quick checks on that ellipse, for all candidates at once (a bright centre, a
   dark gap all round, a dark band outside the ring, both levels on the ring, the ring inside
   the image), drop most of the rest before anything costly is done.  A second pass with a
   window of 3.4 x 8 px finds the small dots whose large window the light changes across (a
   dot in a shadow beside a sunlit wall is darker than that mean); it runs after the first
   pass's targets are measured, only in the tiles where a dot's bright core is left
   unexplained (:func:`_missed_dot_tiles`).
2. **Levels.**  The white level ``W`` of the dot from samples at least 2.5 px inside its
   edge (a plane where the dot is large enough and the fitted gradient is significant at
   4 sigma, else a constant: a gradient fitted to noise tilts the levels and moves the centre,
   a constant level error does not); the black level ``B`` from the inner half of the gap
   (median), following the white plane's relative gradient (blur spills light from the white
   code sectors into one side of the gap, so the gap itself cannot give a gradient).  For
   the edge profiles of dots with room for it and edges not too blurred (the ramp's width is
   measured from the profiles), ``W`` is taken locally instead: the mean of
   each profile's inner end, smoothed round the ellipse over +-1/16 turn, which follows
   uneven light that a plane does not; and ``B`` too, just beyond the ramp (a running median
   round the ellipse), the profile integrated no further (a shadow's edge across the gap).
3. **Sub-pixel edge points.**  Profiles along the normals of the current ellipse, about 1.5
   per pixel of perimeter, sampled bilinearly every 0.2 px over up to 3 px each side of the
   edge.  The edge is located by the *area* of the normalised profile,
   ``s_e = -L_in + integral (I - B) / (W - B) ds``, the position of the ideal step with the
   same area: exact for any blur that is symmetric across the edge (a sensor's box
   integration, a Gaussian PSF, defocus), and it uses every sample, so noise averages.
   (With linear interpolation between pixel centres the integral across a box-integrated
   straight edge is exact in 1-D.)  What remains is point-symmetric about the ellipse
   centre (the curvature of the blurred edge, level errors common to all profiles) and
   changes the ellipse's size, not its centre.  Levels, profiles and fit are iterated.
4. **Conic fit.**  Direct fit (Fitzgibbon / Halir-Flusser), then a Gauss-Newton fit of the
   orthogonal distances with one round of outlier removal; its covariance gives the
   uncertainty (below).
5. **Decoding** with the *fixed* reading direction.  The dot's ellipse fixes the affine map
   of the target's front view up to a rotation and a reflection; the reflection is fixed by
   the geometry: a target seen from its front maps the sheet's (u right, v up) to the image's
   (col right, row *down*) with a negative determinant, so the map used is
   ``p = c + R(theta) diag(a, b) diag(1, -1) (cos t, sin t)`` with ``t`` counter-clockwise on
   the sheet (:class:`_SheetMap`).  The ring's radial scale is measured first (blur shrinks a
   small dot's fitted ellipse); the ring is read on three radii, densely in angle; the sector
   phase is the one whose sector centres split most decisively into two levels; every sector
   (its central 60 %, then everything but 1.5 px at its sides) must read clearly dark or
   bright against the ring's own two levels, which must agree with the dot's; the gap and the
   black square outside the ring must read dark all round; the word must be a code of the
   family.  Anything else is rejected.  Where the light round the ring is uneven (a shadow's
   edge across the target: the black beside the ring varies by more than 1.5x), the ring is
   read again with the levels scaled by that shading, and the readings must agree
   (:func:`_decode`; docs/conventions.md, "Uneven light").  Codes are canonicalised by the code book (minimum
   cyclic rotation), so the in-plane rotation does not matter; a *mirrored* print reads as
   the mirror code (for 110 of the 161 ring12 codes another valid code: that is what it is,
   a different target), never as the original.
6. **Perspective.**  Where the affine reading fails (strong perspective moves the ring
   against the dot) or is weak, or when asked for the pencil correction: sub-pixel points of
   the code ring's inner edge (bright sectors only), an ellipse through them, the concentric
   pencil of that ellipse and the dot's gives the image of the centre, its polar w.r.t. the
   dot's conic the vanishing line, and from the conic and the line a homography of the front
   view; the ring is read again through it.
7. **Light gradient.**  After decoding, the light's gradient across the target from the
   dot's and the code ring's white (:func:`_light_gradient`); where significant, the edges are
   fitted again on the image divided by it (a shadow's sky light, issue 14).

Centre: the **dot only**, the centre of the fitted ellipse (raw), or with the corrections of
:mod:`detect.bias`: distortion (``lens`` + ``sensor``), eccentricity from the plane normal
(``normals`` + ``K`` or a lens) or from the concentric pencil (``pencil=True``, no pose).

Uncertainty ``sigma_px`` (1-sigma per coordinate): from the geometric fit's covariance,
``sqrt((var_col + var_row) / 2)``, inflated by ``sqrt(M / M_eff)`` (M edge points, M_eff
the perimeter in px: edge points closer than a pixel share the same pixels' noise), with a
floor of 0.002 px added in quadrature for the residual model error (interpolation, pixel
sampling) seen on noise-free synthetic images.  On noisy synthetic images (20k e- full well)
it matches the measured RMS within about 10 %.

Pixel convention: ``(col, row)``, pixel centres at i + 0.5 (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike

from facadebench.scenes.codebook import RingFamily, get_family, word_from_bits

from . import bias
from .conic import (
    ConicFitError,
    conic_from_ellipse,
    ellipse_distance,
    ellipse_from_conic,
    fit_ellipse_direct,
    fit_ellipse_geometric,
)

__all__ = [
    "RingConfig",
    "RingDetection",
    "detect_rings",
    "dot_flat_noise",
    "sample_bilinear",
    "SIGMA_FLOOR_PX",
]

#: Length (px) of the inner end of an edge profile that gives the local white level.
_LOCAL_W_LEN_PX = 1.4

#: Length (px) of the gap just beyond an edge profile's ramp that gives the local black level;
#: the profile is integrated no further (issue 14: a shadow's edge across the gap).
_LOCAL_B_LEN_PX = 0.4

#: Model-error floor (px) added in quadrature to every sigma estimate.
SIGMA_FLOOR_PX = 0.002


@dataclass(frozen=True)
class RingConfig:
    """Detector settings (defaults suit imaged dot radii 4-30 px, incidence up to ~65 deg).

    min_minor_px / max_major_px : range of the dot's semi-axes considered (px).
    max_axis_ratio : largest a/b of the dot's ellipse (1/cos 65 deg = 2.4, plus margin).
    min_contrast : smallest dot-to-gap contrast, as a fraction of the image's robust range
        (0.5 to 99.9 percentile).
    min_snr : smallest contrast / noise (noise: MAD of neighbour differences).
    sector_margin : every sector mean must lie at least this far from the ring's middle, on
        the ring's own scale (0 = its dark level, 1 = its bright level): <= 0.3 or >= 0.7.
    dark_max : largest value allowed in the gap and outside the ring for 95 % of the
        samples, on the ring's own scale (0 = its dark level, 1 = its bright level); every
        sample must stay below the ring's middle.
    edge_iterations : profile / fit rounds.
    max_rms_px : largest RMS of the edge points about the fitted ellipse.
    small_dot_pass : run the second, small-window candidate pass (small dots in a shadow beside
        a sunlit wall, where the first pass left a dot's bright core unexplained); False
        only to time the detector without it (benchmarks/bench_detect.py's anchor).
    """

    min_minor_px: float = 1.8
    max_major_px: float = 40.0
    max_axis_ratio: float = 4.0
    min_contrast: float = 0.04
    min_snr: float = 8.0
    sector_margin: float = 0.2
    dark_max: float = 0.3
    edge_iterations: int = 2
    max_rms_px: float = 0.25
    small_dot_pass: bool = True


@dataclass
class RingDetection:
    """One identified ring-coded target.

    ``col_px, row_px``: the reported centre (after the corrections in ``corrections``);
    ``ellipse``: the dot's raw fitted ellipse ``(cx, cy, a, b, theta)`` in the real image
    (theta in radians from +col toward +row); ``conic`` its matrix; ``edge_points`` (M, 2)
    the sub-pixel edge points (real image); ``sigma_px`` the 1-sigma per-coordinate
    uncertainty; ``contrast`` the dot-minus-gap level in the image's units; ``quality`` in
    [0, 1]: the smallest normalised decision margin of the reading (sectors, gap, outside);
    ``image_noise`` the image's robust noise sigma (the image's units: the MAD of horizontal
    neighbour differences / sqrt 2, what the detector's thresholds use); ``dot_noise`` the
    same on the dot's flat inside (:func:`dot_flat_noise`; 0 where too small): the larger of
    the two over ``contrast`` is the relative noise the calibrated sigma model uses
    (detect.sigma; the render's noise of a site's sky and ground light reaches the dot's flat
    inside where the image's own figure does not show it).
    """

    target_id: int
    code: int
    family: str
    col_px: float
    row_px: float
    sigma_px: float
    ellipse: tuple[float, float, float, float, float]
    conic: np.ndarray
    contrast: float
    quality: float
    rms_px: float
    n_edge: int
    edge_points: np.ndarray = field(repr=False)
    sectors: np.ndarray = field(repr=False)
    corrections: tuple[str, ...] = ()
    ring_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    image_noise: float = 0.0
    dot_noise: float = 0.0

    @property
    def a_px(self) -> float:
        return self.ellipse[2]

    @property
    def b_px(self) -> float:
        return self.ellipse[3]

    @property
    def angle_deg(self) -> float:
        return math.degrees(self.ellipse[4])


# --------------------------------------------------------------------------------------------
# sampling
# --------------------------------------------------------------------------------------------


def sample_bilinear(img: np.ndarray, x: ArrayLike, y: ArrayLike) -> np.ndarray:
    """Bilinear interpolation of ``img`` at pixel coordinates ``(x, y) = (col, row)`` in this
    project's convention (pixel (i, j) centred at (j + 0.5, i + 0.5)).  NaN outside the
    pixel centres' hull.  ``img`` must be at least 2 x 2."""
    h, w = img.shape
    xc = np.asarray(x, float) - 0.5
    yc = np.asarray(y, float) - 0.5
    ok = (xc >= 0) & (yc >= 0) & (xc <= w - 1) & (yc <= h - 1)
    x0 = np.clip(np.floor(np.where(ok, xc, 0.0)), 0, w - 2)
    y0 = np.clip(np.floor(np.where(ok, yc, 0.0)), 0, h - 2)
    fx = np.where(ok, xc - x0, 0.0)
    fy = np.where(ok, yc - y0, 0.0)
    flat = img.reshape(-1)
    i = y0.astype(np.intp) * w + x0.astype(np.intp)
    v00 = flat[i]
    v01 = flat[i + 1]
    v10 = flat[i + w]
    v11 = flat[i + w + 1]
    top = v00 + (v01 - v00) * fx
    out = top + (v10 + (v11 - v10) * fx - top) * fy
    return np.where(ok, out, np.nan)


def dot_flat_noise(img: np.ndarray, ellipse: tuple[float, float, float, float, float]) -> float:
    """Noise sigma (the image's units) on a dot's flat inside: 1.4826 x the MAD of the
    horizontal neighbour differences of the pixels (both of a pair) within 0.7 of the dot's
    ``ellipse`` ``(cx, cy, a, b, theta)`` (px, rad), / sqrt 2; NaN with fewer than 8 pairs.
    ``img``: 2-D (H, W)."""
    im = np.asarray(img, np.float32)
    cx, cy, a, b, th = ellipse
    x0, x1 = int(max(np.floor(cx - a), 0)), int(min(np.ceil(cx + a), im.shape[1] - 2))
    y0, y1 = int(max(np.floor(cy - a), 0)), int(min(np.ceil(cy + a), im.shape[0] - 1))
    if x1 < x0 or y1 < y0:
        return float("nan")
    yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
    c, s = math.cos(th), math.sin(th)

    def inside(x):
        u = (x + 0.5 - cx) * c + (yy + 0.5 - cy) * s
        v = -(x + 0.5 - cx) * s + (yy + 0.5 - cy) * c
        return (u / a) ** 2 + (v / b) ** 2 <= 0.49

    m = inside(xx) & inside(xx + 1)
    if m.sum() < 8:
        return float("nan")
    d = im[yy[m], xx[m] + 1] - im[yy[m], xx[m]]
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def _ellipse_points(ell, rho, t):
    """Points (..., 2) at normalised radius ``rho`` and parametric angle ``t`` of ``ell``."""
    cx, cy, a, b, th = ell
    c, s = math.cos(th), math.sin(th)
    u = rho * a * np.cos(t)
    v = rho * b * np.sin(t)
    return np.stack(np.broadcast_arrays(cx + c * u - s * v, cy + s * u + c * v), axis=-1)


class _SheetMap:
    """Map from the sheet (polar ``rho`` in units of r, ``t`` counter-clockwise from +u) to
    image pixels through a homography ``H`` (sheet ``(u, v, 1)`` -> homogeneous pixels)."""

    def __init__(self, H, kind: str):
        H = np.asarray(H, float)
        self.H = H / H[2, 2] if H[2, 2] != 0 else H
        self.kind = kind

    def __call__(self, rho, t):
        rho = np.asarray(rho, float)
        t = np.asarray(t, float)
        u = rho * np.cos(t)
        v = rho * np.sin(t)
        H = self.H
        w = H[2, 0] * u + H[2, 1] * v + H[2, 2]
        x = (H[0, 0] * u + H[0, 1] * v + H[0, 2]) / w
        y = (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / w
        x, y = np.broadcast_arrays(x, y)
        out = np.stack([x, y], axis=-1)
        return np.where((w > 0)[..., None], out, np.nan)

    @classmethod
    def affine(cls, ell):
        """The front-view affine map of the dot's ellipse (see the module docstring)."""
        cx, cy, a, b, th = ell
        c, s = math.cos(th), math.sin(th)
        A = np.array([[c, -s], [s, c]]) @ np.diag([a, b]) @ np.diag([1.0, -1.0])
        H = np.eye(3)
        H[:2, :2] = A
        H[:2, 2] = (cx, cy)
        return cls(H, "affine")

    @classmethod
    def projective(cls, conic, line, ell):
        """The front-view homography that maps the unit circle to the dot's ``conic`` and the
        sheet's line at infinity to the vanishing ``line`` (up to the in-plane rotation, which
        only rotates the code).  None if the line is unusable."""
        cx, cy, a, _, _ = ell
        T = np.array([[1 / a, 0, -cx / a], [0, 1 / a, -cy / a], [0, 0, 1.0]])
        Ti = np.linalg.inv(T)
        Cn = Ti.T @ np.asarray(conic, float) @ Ti
        ln = Ti.T @ np.asarray(line, float)
        if abs(ln[2]) < 1e-12:
            return None
        ln = ln / ln[2]
        P = np.array([[1.0, 0, 0], [0, 1.0, 0], [ln[0], ln[1], 1.0]])
        Pi = np.linalg.inv(P)
        Cr = Pi.T @ Cn @ Pi
        try:
            ex, ey, ea, eb, eth = ellipse_from_conic(Cr)
        except ConicFitError:
            return None
        c, s = math.cos(eth), math.sin(eth)
        A = np.eye(3)
        A[:2, :2] = np.array([[c, -s], [s, c]]) @ np.diag([ea, eb]) @ np.diag([1.0, -1.0])
        A[:2, 2] = (ex, ey)
        H = Ti @ Pi @ A
        if H[2, 2] < 0:
            H = -H
        m = cls(H, "projective")
        # a front view maps (u right, v up) to (col right, row down): negative determinant
        e = 1e-3
        p0, pu, pv = m(np.array([0.0, e, e]), np.array([0.0, 0.0, np.pi / 2]))
        J = np.column_stack([pu - p0, pv - p0])
        if not np.all(np.isfinite(J)):
            return None
        if np.linalg.det(J) > 0:
            m = cls(H @ np.diag([1.0, -1.0, 1.0]), "projective")
        return m


class _Levels:
    """A level ``v(p) = v0 + g . (p - c)`` fitted to samples.

    The gradient ``g`` is kept only where it is significant (chi-square of the fitted
    gradient above 16, i.e. 4 sigma, with the noise taken as at least ``noise``): a
    gradient fitted to noise tilts the levels across the dot and moves the centre, a
    constant level error does not (it moves all edge points alike).
    """

    def __init__(self, pts, vals, centre, noise: float = 0.0):
        ok = np.isfinite(vals)
        pts, vals = pts[ok], vals[ok]
        self.c = np.asarray(centre, float)
        self.v0 = float(np.median(vals)) if vals.size else float("nan")
        self.g = np.zeros(2)
        if vals.size >= 8:
            A = np.column_stack([np.ones(vals.size), pts - self.c])
            coef = np.zeros(3)
            for _ in range(2):
                N = A.T @ A
                try:
                    coef = np.linalg.solve(N, A.T @ vals)
                except np.linalg.LinAlgError:
                    break
                res = vals - A @ coef
                mad = 1.4826 * float(np.median(np.abs(res))) + 1e-12
                keep = np.abs(res) <= 3.5 * mad + 1e-9
                if keep.all() or keep.sum() < 8:
                    break
                A, vals = A[keep], vals[keep]
            res = vals - A @ coef
            s2 = max(float(res @ res) / max(len(vals) - 3, 1), noise * noise, 1e-20)
            try:
                cov_g = np.linalg.inv(A.T @ A)[1:, 1:] * s2
                chi2 = float(coef[1:] @ np.linalg.solve(cov_g, coef[1:]))
            except np.linalg.LinAlgError:
                chi2 = 0.0
            if chi2 > 16.0:
                self.v0, self.g = float(coef[0]), coef[1:]
            else:
                self.v0 = float(np.mean(vals))
        self.spread = float(np.std(vals)) if vals.size else float("nan")

    def __call__(self, pts):
        return self.v0 + (np.asarray(pts) - self.c) @ self.g


# --------------------------------------------------------------------------------------------
# candidates
# --------------------------------------------------------------------------------------------


def _noise_sigma(img: np.ndarray) -> float:
    """Robust noise estimate: MAD of horizontal neighbour differences (on every 3rd row)."""
    sub = img[::3]
    if sub.shape[1] < 2:
        return 0.0
    d = np.diff(sub, axis=1).ravel()
    if d.size > 400_000:
        d = d[:: d.size // 400_000]
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def _robust_range(img: np.ndarray) -> tuple[float, float]:
    flat = img.ravel()
    step = max(1, flat.size // 300_000)
    lo, hi = np.percentile(flat[::step], [0.5, 99.9])
    return float(lo), float(hi)


#: Largest semi-axis (px) of the dots that the second, small-window candidate pass looks for.
_SMALL_DOT_PX = 8.0


def _candidates(img, cfg: RingConfig, noise: float, dyn: float):
    """The first pass's initial ellipses ``(cx, cy, a, b, theta)`` of dot-like blobs and its
    foreground mask: the local-mean threshold with a window of 3.4 x the largest dot radius
    (every dot's window holds dark gap pixels)."""
    return _candidates_at(img, cfg, noise, dyn, box=int(3.4 * cfg.max_major_px) | 1, a_max_px=None)


def _small_candidates(img, cfg: RingConfig, noise: float, dyn: float, big, fg, explained, floor: float = 0.0):
    """The second pass's initial ellipses: the local-mean threshold with a window of 3.4 x
    :data:`_SMALL_DOT_PX` for the small dots only, where the first can have missed one.

    The large window's mean is no local level where the light changes within it: a small dot
    in a shadow beside a sunlit wall is darker than that mean (the site's farthest shadowed
    targets, a quarter of the lit contrast, were lost so); the small window's mean follows the
    light at the target.  It runs only in the tiles round a bright core that neither the first
    pass's foreground ``fg`` nor a target found there (``explained``: their squares) accounts
    for (:func:`_missed_dot_tiles`); none on an evenly lit image.  A blob of a first-pass
    blob's centre and size (``big``) is the same dot and is dropped (a fragment of a dot split
    by the large window is not)."""
    if cfg.max_major_px <= _SMALL_DOT_PX or not cfg.small_dot_pass:
        return []
    h, w = img.shape
    box = int(3.4 * _SMALL_DOT_PX) | 1
    tiles = _missed_dot_tiles(img, cfg, noise, dyn, explained, floor=floor, box=box)
    if not tiles.any():
        return []
    # the blobs of each connected group of tiles, in its own window with a margin for the
    # local mean (the whole image's mean, threshold and components cost more than the rest)
    T = _MISSED_TILE_PX
    M = box // 2 + 1
    n, _, st, _ = cv2.connectedComponentsWithStats(tiles, connectivity=8, ltype=cv2.CV_32S)
    small = []
    for tx, ty, tw_, th_, _ in st[1:n]:
        x0, y0 = int(tx) * T, int(ty) * T
        x1, y1 = min(int(tx + tw_) * T, w), min(int(ty + th_) * T, h)
        X0, Y0, X1, Y1 = max(x0 - M, 0), max(y0 - M, 0), min(x1 + M, w), min(y1 + M, h)
        _, fgs = _local_mean_foreground(img[Y0:Y1, X0:X1], cfg, noise, dyn, box=box)
        small += _blobs(
            np.ascontiguousarray(fgs[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0]),
            cfg,
            a_max_px=_SMALL_DOT_PX,
            covered=fg[y0:y1, x0:x1],
            origin=(x0, y0),
        )
    if not big:
        return small
    eb = np.array(big)
    out = []
    for e in small:
        same = (np.hypot(eb[:, 0] - e[0], eb[:, 1] - e[1]) <= max(0.5, 0.25 * e[3])) & (
            np.abs(eb[:, 2] - e[2]) <= 0.25 * e[2]
        )
        if not same.any():
            out.append(e)
    return out


#: Tile (px) of the second candidate pass's search region, and the least ratio of a missed dot's
#: pixel to the small window's mean (above the image's dark level): a dot of at most
#: :data:`_SMALL_DOT_PX` covers at most a third of the 27 px window, the rest its black square
#: and gap, so its centre is 2.6-4.8 x the window's mean on the example site's shadowed dots;
#: an sRGB curve (png8, JPEG) takes 2.6 to 1.5.  Texture and light on a wall reach 1.2-1.3.
_MISSED_TILE_PX = 32
_MISSED_DOT_RATIO = 1.5


def _missed_dot_tiles(
    img, cfg: RingConfig, noise: float, dyn: float, explained, *, floor: float = 0.0, box: int = 27
) -> np.ndarray:
    """(ceil(h / T), ceil(w / T)) uint8 mask of the tiles of ``T`` = :data:`_MISSED_TILE_PX`
    px where the second, small-window candidate pass can find a dot that the first missed
    (issue 14: over the whole image it cost 20 % of the detection): those holding a dot's
    bright core (2 x 2 px at half resolution) above the small window's mean (``box`` px) that
    is not ``explained`` (the first pass's foreground and the squares of the targets it
    found) and stands out from that mean as a dot's white does (:data:`_MISSED_DOT_RATIO`,
    both above the image's dark level ``floor``), and their neighbours (which a dot crossing
    a tile's border reaches).  Found at half resolution (a quarter of the pixels: the pass's
    cost on an image where it finds nothing).  All zero where there is none (an evenly lit
    image): the pass then finds nothing."""
    h, w = img.shape
    T = _MISSED_TILE_PX
    th, tw = -(-h // T), -(-w // T)
    tiles = np.zeros((th, tw), np.uint8)
    f = 2 if min(h, w) >= 64 else 1
    im2 = cv2.resize(img, (w // f, h // f), interpolation=cv2.INTER_AREA) if f > 1 else img
    ex2 = explained[: (h // f) * f : f, : (w // f) * f : f] if f > 1 else explained
    b2 = max(3, (box // f) | 1)
    mean = cv2.boxFilter(im2, cv2.CV_32F, (b2, b2), normalize=True, borderType=cv2.BORDER_REFLECT)
    offset = max(3.0 * noise / f, 0.25 * cfg.min_contrast * dyn)
    # OpenCV's saturating uint8 arithmetic and comparisons (numpy's temporaries of a large
    # image cost more than the rest of the pass)
    seed = cv2.subtract(cv2.compare(im2, cv2.add(mean, float(offset)), cv2.CMP_GT) // 255, ex2)
    thr = cv2.addWeighted(mean, _MISSED_DOT_RATIO, mean, 0.0, (1.0 - _MISSED_DOT_RATIO) * floor)
    seed = cv2.bitwise_and(seed, cv2.compare(im2, thr, cv2.CMP_GT))  # 1 & 255 = 1
    seed = cv2.erode(seed, np.ones((2, 2) if f > 1 else (3, 3), np.uint8))  # a core, not a noise pixel
    pts = cv2.findNonZero(seed)  # the cores are few: their tiles directly
    if pts is None:
        return tiles
    pts = pts.reshape(-1, 2) * f  # (col, row) at full resolution
    tiles[np.minimum(pts[:, 1] // T, th - 1), np.minimum(pts[:, 0] // T, tw - 1)] = 1
    return cv2.dilate(tiles, np.ones((3, 3), np.uint8))


def _local_mean_foreground(img, cfg: RingConfig, noise: float, dyn: float, *, box: int):
    """The local mean of a ``box`` px window (odd) and the foreground mask (h, w) uint8 of the
    pixels above it by 3 noise sigma (at least a quarter of the contrast floor)."""
    h, w = img.shape
    box = max(15, min(box, (min(h, w) // 2) * 2 - 1)) if min(h, w) > 16 else 15
    mean = cv2.boxFilter(img, cv2.CV_32F, (box, box), normalize=True, borderType=cv2.BORDER_REFLECT)
    offset = max(3.0 * noise, 0.25 * cfg.min_contrast * dyn)
    # 0 / 1 by OpenCV's comparison (numpy's temporaries of a large image cost more)
    return mean, cv2.compare(img, cv2.add(mean, float(offset)), cv2.CMP_GT) // 255


def _candidates_at(img, cfg: RingConfig, noise: float, dyn: float, *, box: int, a_max_px: float | None):
    """The blobs of one local-mean window of ``box`` px (odd) and its foreground mask (h, w)
    uint8; ``a_max_px``: largest semi-axis kept (None: the config's)."""
    _, fg = _local_mean_foreground(img, cfg, noise, dyn, box=box)
    return _blobs(fg, cfg, a_max_px=a_max_px), fg


def _blobs(fg, cfg: RingConfig, *, a_max_px: float | None, covered=None, origin=(0, 0)):
    """Moment ellipses ``(cx, cy, a, b, theta)`` of the dot-like 4-connected blobs of the
    foreground ``fg`` (h, w) uint8, not touching its border, in the coordinates of an image
    of which ``fg`` is the window at ``origin`` (col, row); ``covered``: an earlier pass's
    foreground there: blobs lying at least 80 % in it are that pass's (dropped before their
    moments are taken; a fragment of a dot that pass split is kept)."""
    h, w = fg.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=4, ltype=cv2.CV_32S)
    if n <= 1:
        return []
    max_major = cfg.max_major_px if a_max_px is None else min(a_max_px, cfg.max_major_px)
    st = stats[1:]
    x, y, bw, bh, area = st[:, 0], st[:, 1], st[:, 2], st[:, 3], st[:, 4]
    a_min = max(6.0, 0.7 * math.pi * cfg.min_minor_px**2)
    a_max = 1.3 * math.pi * max_major**2
    dmax = 2 * max_major + 4
    keep = (
        (area >= a_min)
        & (area <= a_max)
        & (bw >= 3)
        & (bh >= 3)
        & (bw <= dmax)
        & (bh <= dmax)
        & (x > 0)
        & (y > 0)
        & (x + bw < w)
        & (y + bh < h)
        & (area >= 0.25 * bw * bh)
    )
    if covered is not None:
        # label counts over the covered pixels only (a float-weighted count over every pixel
        # was most of the second pass's time)
        seen = np.bincount(labels[covered.view(bool)], minlength=n)[1:]
        keep &= seen < 0.8 * area
    out = []
    for k in np.nonzero(keep)[0]:
        lab = k + 1
        x0, y0, ww, hh = int(x[k]), int(y[k]), int(bw[k]), int(bh[k])
        m = cv2.moments((labels[y0 : y0 + hh, x0 : x0 + ww] == lab).astype(np.uint8), binaryImage=True)
        m00 = m["m00"]
        if m00 <= 0:
            continue
        cx = origin[0] + x0 + m["m10"] / m00 + 0.5
        cy = origin[1] + y0 + m["m01"] / m00 + 0.5
        mu20, mu11, mu02 = m["mu20"] / m00, m["mu11"] / m00, m["mu02"] / m00
        tr = mu20 + mu02
        det = mu20 * mu02 - mu11 * mu11
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        l1, l2 = tr / 2 + disc, tr / 2 - disc
        if l2 <= 0:
            continue
        a, b = 2 * math.sqrt(l1), 2 * math.sqrt(l2)
        # area of a filled ellipse is pi a b (plus half a pixel of boundary for small blobs)
        ratio = m00 / (math.pi * a * b)
        if not 0.75 <= ratio <= 1.3:
            continue
        if b < 0.6 * cfg.min_minor_px or a > 1.2 * max_major or a > cfg.max_axis_ratio * 1.3 * b:
            continue
        th = 0.5 * math.atan2(2 * mu11, mu20 - mu02)
        out.append((cx, cy, a, b, th))
    return out


# --------------------------------------------------------------------------------------------
# edge points and fit
# --------------------------------------------------------------------------------------------


def _levels(img, ell, fam: RingFamily, noise: float = 0.0):
    """White (dot) and black (gap) level planes for ``ell``.

    The white plane is fitted to samples inside the dot.  The black level is the median of
    samples in the inner half of the gap, and it follows the white plane's *relative*
    gradient (both are albedo x one illumination): the gap's own samples are unusable for a
    gradient, since blur spills light from the white code sectors into the gap on one side
    only, which would tilt a fitted plane and bias the edges.
    """
    b = ell[3]
    cen = np.array(ell[:2])
    # white samples at least 2.5 px inside the edge (clear of the blurred ramp, whose pixel
    # phase effects would otherwise tilt the plane); a plane only where there is room
    rings = [r for r in (0.2, 0.4, 0.6, 0.75) if (1.0 - r) * b >= 2.5]
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    inner = np.concatenate(
        [_ellipse_points(ell, 0.0, np.zeros(1))]
        + [_ellipse_points(ell, r, t + 0.3 * i) for i, r in enumerate(rings)]
    )
    wv = sample_bilinear(img, inner[:, 0], inner[:, 1])
    if len(rings) >= 2:
        W = _Levels(inner, wv, cen, noise)
    else:
        W = _Levels(inner[:0], wv[:0], cen)
        W.v0 = float(np.nanmedian(wv)) if np.any(np.isfinite(wv)) else float("nan")
    t2 = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    g_r = 1.0 + 0.4 * (fam.ring_inner - 1.0)
    gap = _ellipse_points(ell, g_r, t2)
    gv = sample_bilinear(img, gap[:, 0], gap[:, 1])
    gv = gv[np.isfinite(gv)]
    B = _Levels(gap[:0], gv[:0], cen)
    B.v0 = float(np.median(gv)) if gv.size else float("nan")
    B.g = W.g * (B.v0 / W.v0) if W.v0 != 0 else np.zeros(2)
    B.spread = float(np.std(gv)) if gv.size else float("nan")
    return W, B


def _edge_points(img, ell, W: _Levels, B: _Levels, fam: RingFamily, blur_px=None, light=None):
    """Sub-pixel edge points (M, 2) along the normals of ``ell`` (area method).

    Returns ``(points, number of profiles, edge spread)``: the spread is the median over
    the profiles of the RMS width of the edge's ramp (px; about 0.35 for a sharp,
    box-integrated edge, plus the optical blur).  With ``blur_px`` (the spread of an earlier
    round) the white level is taken locally, at the profiles' inner ends clear of the ramp.
    ``light``: ``(centre (2,), g (2,))`` a relative light gradient (per px) across the target
    (:func:`_light_gradient`): the samples are divided by ``1 + g . (q - centre)`` first, the
    image normalised by the light, so that levels taken beside the edge hold at the edge.
    """
    cx, cy, a, b, th = ell
    perim = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    m = int(min(max(round(1.5 * perim), 40), 480))
    t = (np.arange(m) + 0.5) * (2 * np.pi / m)
    p = _ellipse_points(ell, 1.0, t)
    c, s = math.cos(th), math.sin(th)
    nu, nv = np.cos(t) / a, np.sin(t) / b
    nx, ny = c * nu - s * nv, s * nu + c * nv
    nn = np.hypot(nx, ny)
    nx, ny = nx / nn, ny / nn
    gap_px = (fam.ring_inner - 1.0) * b
    clear = None if blur_px is None else 0.5 + 2.0 * blur_px  # the ramp's reach inside
    L_in = min(3.0, 0.8 * b)
    L_out = min(3.0, 0.6 * gap_px)
    step = 0.2
    n_in = max(2, int(round(L_in / step)))
    n_out = max(2, int(round(L_out / step)))
    sgrid = np.arange(-n_in, n_out + 1) * step
    px = p[:, 0:1] + sgrid[None, :] * nx[:, None]
    py = p[:, 1:2] + sgrid[None, :] * ny[:, None]
    vals = sample_bilinear(img, px, py)
    if light is not None:
        lc, lg = light
        vals = vals / np.clip(1.0 + (px - lc[0]) * lg[0] + (py - lc[1]) * lg[1], 0.2, 5.0)
    wl = np.broadcast_to(W(p)[:, None], px.shape)
    bl = np.broadcast_to(B(p)[:, None], px.shape)
    w_len = 0.0 if clear is None else min(_LOCAL_W_LEN_PX, sgrid[0] * -1.0 - clear)
    if w_len >= 0.6:
        # the white level near the edge: the profiles' inner ends (up to 1.4 px, clear of
        # the ramp), smoothed round the ellipse over +-1/16 turn; it follows uneven light
        # that a plane does not (measured: a +-7 % light pattern of 300 px period moved
        # centres by 0.013 px RMS with the plane, 0.004 px with this).  Blurred edges (no
        # room for the window) keep the plane.
        k = max(2, int(round(w_len / step)))
        wj = np.nanmean(vals[:, :k], axis=1)
        h = max(1, m // 16)
        ker = np.ones(2 * h + 1) / (2 * h + 1)
        wpad = np.concatenate([wj[-h:], wj, wj[:h]])
        if np.all(np.isfinite(wpad)):
            wl = np.broadcast_to(np.convolve(wpad, ker, mode="valid")[:, None], px.shape)
    outer = None
    if clear is not None:
        # the black next to the edge (issue 14, a shadow's edge across the gap): the samples
        # just beyond the ramp's reach (_LOCAL_B_LEN_PX), a running median round the ellipse
        # over +-1/16 turn (it keeps the shadow's edge sharp); and nothing beyond them is
        # integrated: it is black (z = 0) whatever the light does there, where a lit part of
        # the gap would add its step to the profile's area and pull the edge toward the light
        j0 = int(np.searchsorted(sgrid, clear))
        j1 = min(len(sgrid), int(np.searchsorted(sgrid, clear + _LOCAL_B_LEN_PX)) + 1)
        if j1 - j0 >= 2:
            bj = np.nanmean(vals[:, j0:j1], axis=1)
            if np.all(np.isfinite(bj)):
                h = max(1, m // 16)
                idx = (np.arange(m)[:, None] + np.arange(-h, h + 1)[None, :]) % m
                bl = np.broadcast_to(np.median(bj[idx], axis=1)[:, None], px.shape)
            outer = j1
    z = (vals - bl) / (wl - bl)
    if outer is not None:
        z[:, outer:] = 0.0
    # trapezoid integral from -L_in to L_out
    integ = step * (z[:, 1:-1].sum(axis=1) + 0.5 * (z[:, 0] + z[:, -1]))
    se = sgrid[0] + integ
    ok = np.isfinite(se) & (se > sgrid[0] + 0.3) & (se < sgrid[-1] - 0.3)
    # spread of the ramp: second moment of the profile's (clipped) derivative about s_e
    g = np.clip(-np.diff(z, axis=1), 0.0, None)
    sm = 0.5 * (sgrid[1:] + sgrid[:-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        var = (g * (sm[None, :] - se[:, None]) ** 2).sum(axis=1) / g.sum(axis=1)
    spread = float(np.sqrt(np.nanmedian(var[ok]))) if np.any(ok) else float("nan")
    e = np.stack([p[:, 0] + se * nx, p[:, 1] + se * ny], axis=-1)
    return e[ok], m, spread


def _fit(pts, init):
    params, cov, rms = fit_ellipse_geometric(pts[:, 0], pts[:, 1], init)
    r = _dist(params, pts)
    mad = 1.4826 * np.median(np.abs(r)) + 1e-9
    keep = np.abs(r) <= max(4.0 * mad, 0.2)
    if not keep.all() and keep.sum() >= max(12, 0.7 * len(pts)):
        pts = pts[keep]
        params, cov, rms = fit_ellipse_geometric(pts[:, 0], pts[:, 1], params)
    return params, cov, rms, pts


def _dist(params, pts):
    return ellipse_distance(params, pts[:, 0], pts[:, 1])


# --------------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------------


@dataclass
class _Reading:
    code: int
    sectors: np.ndarray
    quality: float
    kappa: float
    phi: float
    bits: np.ndarray


def _ring_inner_edge(img, smap, fam: RingFamily, W: _Levels, B: _Levels, kappa: float = 1.0, reading=None):
    """Sub-pixel points (M, 2) of the code ring's inner edge (dark gap -> bright ring).

    Sheet-radial segments (straight in the image under an affine or projective map) at about
    one per pixel of arc all round, wide enough to catch the edge where perspective has moved
    it; the area method locates the step; only segments that run from dark to clearly bright
    are kept, and with a ``reading`` only those in the central 70 % of its bright sectors.
    """
    p0 = smap(np.array([0.0, fam.ring_inner * kappa]), np.array([0.0, 0.0]))
    circ = float(np.hypot(*(p0[1] - p0[0]))) * 2 * np.pi
    if not np.isfinite(circ):
        return np.zeros((0, 2))
    m = int(min(max(round(circ), 48), 720))
    t = (np.arange(m) + 0.5) * (2 * np.pi / m)
    ra = (1.0 + 0.3 * (fam.ring_inner - 1.0)) * kappa
    rb = (fam.ring_inner + 0.6 * (fam.ring_outer - fam.ring_inner)) * kappa
    Pa = smap(ra, t)
    Pb = smap(rb, t)
    d = Pb - Pa
    length = np.hypot(d[:, 0], d[:, 1])
    if not np.all(np.isfinite(length)):
        return np.zeros((0, 2))
    ns = int(min(max(np.ceil(np.max(length) / 0.2), 8), 300)) + 1
    f = np.linspace(0.0, 1.0, ns)
    px = Pa[:, 0:1] + f[None, :] * d[:, 0:1]
    py = Pa[:, 1:2] + f[None, :] * d[:, 1:2]
    vals = sample_bilinear(img, px, py)
    q = np.stack([px, py], axis=-1)
    z = (vals - B(q)) / (W(q) - B(q))
    k = max(2, ns // 5)
    inner = z[:, :k].mean(axis=1)
    outer = z[:, -k:].mean(axis=1)
    integ = (z[:, 1:-1].sum(axis=1) + 0.5 * (z[:, 0] + z[:, -1])) / (ns - 1)
    span = outer - inner
    with np.errstate(invalid="ignore", divide="ignore"):
        fe = 1.0 - (integ - inner) / span  # step from `inner` to `outer`
    ok = np.isfinite(fe) & (inner < 0.35) & (outer > 0.6) & (fe > 0.1) & (fe < 0.9)
    if reading is not None:
        pos = ((t - reading.phi) * (fam.n_bits / (2 * np.pi))) % fam.n_bits
        sector = np.minimum(pos.astype(int), fam.n_bits - 1)
        ok &= reading.bits[sector] & (np.abs(pos - sector - 0.5) <= 0.35)
    pts = Pa + fe[:, None] * d
    return pts[ok]


def _arc_coverage_ok(pts, centre, max_gap_deg: float = 170.0) -> bool:
    """Edge points spread round the centre: no angular gap above ``max_gap_deg``."""
    if len(pts) < 12:
        return False
    ang = np.sort(np.arctan2(pts[:, 1] - centre[1], pts[:, 0] - centre[0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return bool(np.degrees(gaps.max()) <= max_gap_deg)


#: Significance (chi-square of the 2-D gradient) above which a light gradient across the target
#: is taken (4 sigma; a gradient fitted to noise would move the centre by itself).
_LIGHT_CHI2 = 16.0

#: Largest edge spread (px) at which the code ring's white sectors give the light: a wider blur
#: lowers a lone bright sector's plateau more than a run's, which would read as a gradient.
_LIGHT_MAX_SPREAD_PX = 0.9


def _light_gradient(img, smap, fam: RingFamily, W: _Levels, B: _Levels, reading, ell, noise: float):
    """The light's relative gradient across a target, ``(centre (2,), g (2,))`` with ``g`` per
    px (the light ``1 + g . (q - centre)``), or None where it is not significant.

    Both prints are lit alike, so the white's level anywhere on the target measures the light:
    samples inside the dot (2 px clear of its edge) and at the centres of the code ring's bright
    sectors (the middle 40 % of the ring's width, the central half of each sector; under a
    shadow's edge across the ring only those whose shading, :func:`_ring_shading`, is within
    1.4 x of the dot's), each set with its own level (blur lowers a small ring's white) and
    one common gradient, fitted with two rounds of outlier removal (3.5 MAD).  The ring's
    radius (about 2.9 dot radii) gives the gradient about ten times the precision of the dot
    alone, which is what a light gradient of a few per cent per dot radius needs (the sky's
    light in a parapet's shadow on the example site: it moved centres by 0.02-0.04 px toward
    the brighter side)."""
    b = ell[3]
    cen = np.array(ell[:2], float)
    n = fam.n_bits
    T = n * 16
    # dot inside
    rings = [r for r in (0.0, 0.3, 0.55, 0.75) if (1.0 - r) * b >= 2.0]
    if len(rings) < 2:
        return None  # too small a dot for a plane of its white
    t16 = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    pd = np.concatenate(
        [_ellipse_points(ell, r, t16 + 0.3 * i)[: 1 if r == 0 else None] for i, r in enumerate(rings)]
    )
    # bright sectors' centres
    k = reading.kappa
    rad = (fam.ring_inner + (fam.ring_outer - fam.ring_inner) * np.array([0.3, 0.5, 0.7])) * k
    off = np.linspace(-0.25, 0.25, 5) * (2 * np.pi / n)
    tk = reading.phi + (np.nonzero(reading.bits)[0][:, None] + 0.5) * (2 * np.pi / n) + off[None, :]
    tk = tk.ravel()
    shade = _ring_shading(img, smap, fam, B.v0, T)
    if shade is not None:
        kk = np.round(tk * (T / (2 * np.pi))).astype(int) % T
        f = shade[1][kk]
        tk = tk[(f >= 1 / 1.4) & (f <= 1.4)]
    if tk.size < 10:
        return None
    pr = smap(rad[:, None], tk[None, :]).reshape(-1, 2)
    pts = np.concatenate([pd, pr])
    v = sample_bilinear(img, pts[:, 0], pts[:, 1])
    grp = np.concatenate([np.zeros(len(pd)), np.ones(len(pr))])
    ok = np.isfinite(v)
    pts, v, grp = pts[ok], v[ok], grp[ok]
    if np.count_nonzero(grp == 0) < 8 or np.count_nonzero(grp == 1) < 10:
        return None
    med = np.array([np.median(v[grp == 0]), np.median(v[grp == 1])])
    if not np.all(med > 0):
        return None
    y = v / med[grp.astype(int)]
    A = np.column_stack([grp == 0, grp == 1, pts - cen]).astype(float)
    keep = np.ones(len(y), bool)
    coef = None
    for _ in range(3):
        try:
            coef = np.linalg.lstsq(A[keep], y[keep], rcond=None)[0]
        except np.linalg.LinAlgError:
            return None
        res = y - A @ coef
        mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 1e-12
        new = np.abs(res) <= 3.5 * mad
        if new.sum() < 16 or (new == keep).all():
            break
        keep = new
    res = (y - A @ coef)[keep]
    s2 = max(float(res @ res) / max(int(keep.sum()) - 4, 1), (noise / max(float(med.min()), 1e-12)) ** 2)
    try:
        cov = np.linalg.inv(A[keep].T @ A[keep])[2:, 2:] * s2
        chi2 = float(coef[2:] @ np.linalg.solve(cov, coef[2:]))
    except np.linalg.LinAlgError:
        return None
    if not chi2 > _LIGHT_CHI2:
        return None
    g = coef[2:] / (coef[0] if coef[0] > 0 else 1.0)
    return cen, g


class _Fail(str):
    """Why a reading was rejected (falsy, so ``if not result`` works)."""

    def __bool__(self):
        return False


#: Half-width of the running median of the ring's shading, in 1/16 sectors (+-7.5 deg for ring12).
_SHADE_HALF_WINDOW = 4


#: Largest contrast of the shading along the ring (95th / 5th percentile) at which a plain
#: reading (the dot's levels) is kept when the shaded one fails (blur spill on a small target
#: reaches 1.8; a plain reading misreads shadowed white sectors from a factor 3 on).
_SHADE_PLAIN_MAX = 2.0


#: Narrowest gap (px, across the dot ellipse's minor axis) for which the shading is taken: in a
#: narrower one blur spills the dot's and the ring's white into the black by a factor 2-2.6
#: (the paper set at half resolution, dot minor semi-axis ~1.9 px).
_SHADE_MIN_GAP_PX = 3.5


def _sheet_minor_px(smap) -> float:
    """The smaller singular value (px per sheet unit, i.e. per dot radius) of ``smap`` at
    the target's centre."""
    e = 1e-3
    p = smap(np.array([0.0, e, e]), np.array([0.0, 0.0, np.pi / 2]))
    J = np.column_stack([p[1] - p[0], p[2] - p[0]]) / e
    if not np.all(np.isfinite(J)):
        return 0.0
    return float(np.linalg.svd(J, compute_uv=False)[-1])


def _ring_shading(img, smap, fam: RingFamily, b0: float, T: int):
    """The light's relative level along the code ring, ``(factor, field)``: the field ``(T,)``
    at sheet angles ``2 pi k / T``, its contrast ``factor`` (95th / 5th percentile); or None
    where the light is even.

    Both albedos of the target are lit alike, so the black level beside the ring, relative
    to the dot's gap black ``b0``, is the factor by which the light there differs from the
    light on the dot: samples in the gap (0.4 and 0.6 of the way out) and in the black square
    outside the ring (0.3 and 0.55), at every angle, a running median over +-1/4 sector (it
    keeps a shadow's edge sharp).  Used only where it is significant: its 5-95 % spread is
    over 12 of its own noise sigmas *and* a factor 1.5 (what blur spills from the white code
    sectors into the black stays well below that), with a black level clear of the noise
    (5 sigma); elsewhere the dot's levels hold as they did."""
    t = np.arange(T) * (2 * np.pi / T)
    g_r = 1.0 + (fam.ring_inner - 1.0) * np.array([0.4, 0.6])
    o_r = fam.ring_outer + (fam.background_radius - fam.ring_outer) * np.array([0.3, 0.55])
    rho = np.concatenate([g_r, o_r])
    pts = smap(rho[:, None], t[None, :])
    v = sample_bilinear(img, pts[..., 0], pts[..., 1])  # (4, T)
    if not np.isfinite(v[:2]).all() or not b0 > 0:
        return None
    h = _SHADE_HALF_WINDOW
    idx = (np.arange(T)[:, None] + np.arange(-h, h + 1)[None, :]) % T  # (T, 2h + 1)
    win = v[:, idx].transpose(1, 0, 2).reshape(T, -1)  # (T, 4 (2h + 1))
    med = np.median if np.isfinite(v).all() else np.nanmedian  # the border may cut the square
    b = med(win, axis=1)
    n_eff = np.isfinite(win).sum(axis=1)
    res = win - b[:, None]
    mad = 1.4826 * float(med(np.abs(res)))
    sig_b = 1.2533 * mad / math.sqrt(max(float(np.median(n_eff)), 1.0))  # the median's sigma
    p5, p95 = np.percentile(b, [5, 95])
    if not (p5 > 5.0 * sig_b and p95 - p5 > 12.0 * sig_b and p95 > 1.5 * p5):
        return None
    return float(p95 / p5), np.clip(b / b0, 0.05, 20.0)


def _decode(img, smap, fam: RingFamily, W: _Levels, B: _Levels, cfg: RingConfig):
    """Read the ring through ``smap`` (sheet -> image, :class:`_SheetMap`).

    Returns a :class:`_Reading` or a :class:`_Fail` naming the first check that failed.
    Values are normalised with the dot's levels, ``z = (I - B) / (W - B)``; the sectors are
    then judged against the ring's *own* dark and bright levels (blur lowers a small ring's
    contrast), which must agree with the dot's (see the module docstring, step 5).

    Where the light along the ring is uneven (:func:`_ring_shading`: a shadow's edge across
    the target; only where the gap is at least :data:`_SHADE_MIN_GAP_PX` wide) the ring is
    read a second time with the levels scaled by that shading.  Of
    the two readings: the same code, the better; different codes, neither (rejected); only
    the shaded one, that one; only the plain one, that one if the shading's contrast is below
    a factor :data:`_SHADE_PLAIN_MAX` (what blur spilling white into the black can make on a
    small target), else none: in a deeper shadow the plain reading can take shadowed white
    sectors for black ones and read a valid wrong code.
    """
    T = fam.n_bits * 16
    plain = _read_ring(img, smap, fam, W.v0, B.v0, cfg, None)
    if _sheet_minor_px(smap) * (fam.ring_inner - 1.0) < _SHADE_MIN_GAP_PX:
        return plain  # the gap too narrow: its black is the blur's spill of the whites
    shade = _ring_shading(img, smap, fam, B.v0, T)
    if shade is None:
        return plain
    factor, field = shade
    shaded = _read_ring(img, smap, fam, W.v0, B.v0, cfg, field)
    if shaded and plain:
        if shaded.code != plain.code:
            return _Fail("the plain and the shaded readings disagree")
        return shaded if shaded.quality > plain.quality else plain
    if shaded:
        return shaded
    if plain and factor < _SHADE_PLAIN_MAX:
        return plain
    return _Fail(f"uneven light (a factor {factor:.1f} along the ring) and no shaded reading: {shaded}")


def _read_ring(img, smap, fam: RingFamily, w0: float, b0: float, cfg: RingConfig, shade):
    """One reading of the ring (see :func:`_decode`) with the dot's levels ``w0``, ``b0``,
    scaled along the ring by ``shade`` ((16 n,) at sheet angles ``2 pi k / (16 n)``) or
    constant (None)."""
    n = fam.n_bits
    k_per = 16
    T = n * k_per
    t = np.arange(T) * (2 * np.pi / T)
    wid = fam.ring_outer - fam.ring_inner
    radii = fam.ring_inner + wid * np.array([0.3, 0.5, 0.7])

    # constant levels: the white plane fitted inside the dot is no model of the light out at
    # the ring (extrapolated it can do more harm than good); the ring's own levels decide

    def norm_at(rho, tt):
        pts = smap(rho, tt)
        v = sample_bilinear(img, pts[..., 0], pts[..., 1])
        if shade is None:
            return (v - b0) / (w0 - b0)
        k = np.broadcast_to(np.round(np.asarray(tt) * (T / (2 * np.pi))).astype(int) % T, v.shape)
        f = shade[k]
        return (v - b0 * f) / ((w0 - b0) * f)

    # radial scale of the ring: blur shrinks a small dot's fitted ellipse (and perspective
    # changes the ring's scale a little); measure where the bright sectors rise and fall
    rr = np.linspace(
        1.0 + 0.5 * (fam.ring_inner - 1.0),
        fam.ring_outer + 0.5 * (fam.background_radius - fam.ring_outer),
        40,
    )
    zr = norm_at(rr[:, None], t[None, :])  # (40, T)
    inside = np.all(np.isfinite(zr), axis=0)  # the black margin may be cut by the border
    if inside.mean() < 0.7 or not np.all(np.isfinite(zr[rr <= fam.ring_outer + 0.2])):
        return _Fail("ring outside the image")
    mid_ring = 0.5 * (fam.ring_inner + fam.ring_outer)
    i_mid = int(np.argmin(np.abs(rr - mid_ring)))
    bright = (zr[i_mid] >= np.percentile(zr[i_mid], 70)) & inside
    prof = zr[:, bright].mean(axis=1)
    top = float(prof[max(i_mid - 6, 0) : i_mid + 7].max())
    base_in, base_out = float(prof[0]), float(prof[-1])
    i_top = max(i_mid - 6, 0) + int(np.argmax(prof[max(i_mid - 6, 0) : i_mid + 7]))
    r_in = _crossing(rr[: i_top + 1], prof[: i_top + 1], 0.5 * (top + base_in))
    r_out = _crossing(rr[i_top:][::-1], prof[i_top:][::-1], 0.5 * (top + base_out))
    if r_in is None or r_out is None or top - max(base_in, base_out) < 0.3:
        return _Fail("no code ring at the expected radius")
    kappa = (r_in + r_out) / (fam.ring_inner + fam.ring_outer)
    if not 0.85 <= kappa <= 1.25:
        return _Fail(f"code ring at {kappa:.2f} x the expected radius")
    radii = radii * kappa
    z = norm_at(radii[:, None], t[None, :])
    if not np.all(np.isfinite(z)):
        return _Fail("ring outside the image")
    sig = z.mean(axis=0)
    # sector phase: of the k_per candidate start angles, the one that leaves the least
    # variance inside the sectors (whole sectors: a window inside each sector would not see a
    # shift smaller than its margin)
    idx = (np.arange(k_per)[:, None] + np.arange(T)[None, :]) % T  # (k_per, T): roll by j
    blocks = sig[idx].reshape(k_per, n, k_per)
    within = ((blocks - blocks.mean(axis=2, keepdims=True)) ** 2).sum(axis=(1, 2))
    best_j = int(np.argmin(within))
    if float(np.ptp(blocks[best_j].mean(axis=1))) < 0.3:
        return _Fail("ring has no contrast")
    phi = best_j * (2 * np.pi / T)  # sector k spans phi + 2 pi [k, k + 1) / n
    # sector centres, re-sampled: 60 % of each sector, three radii
    off = np.linspace(-0.3, 0.3, 5) * (2 * np.pi / n)
    tk = phi + (np.arange(n)[:, None] + 0.5) * (2 * np.pi / n) + off[None, :]  # (n, 5)
    zs = norm_at(radii[:, None, None], tk[None, :, :])  # (3, n, 5)
    if not np.all(np.isfinite(zs)):
        return _Fail("ring outside the image")
    mk = zs.mean(axis=(0, 2))
    lo, hi = _two_levels(mk)
    rc = hi - lo
    if rc < 0.45 or lo > 0.45 or hi < 0.55 or hi > 1.6 or lo < -0.4:
        return _Fail(f"ring levels {lo:.2f}..{hi:.2f} inconsistent with the dot's 0..1")
    mid = 0.5 * (lo + hi)
    bits = mk > mid
    zk = (mk - mid) / rc  # in [-0.5, 0.5] nominally
    margin = cfg.sector_margin
    if np.any(np.abs(zk) < margin):
        return _Fail("a sector is neither clearly dark nor clearly bright")
    per = (zs.transpose(1, 0, 2).reshape(n, -1) - mid) / rc
    worst = np.where(bits, per.min(axis=1), -per.max(axis=1))
    if np.any(worst < -0.1):
        return _Fail("a sector is not uniform")
    # the transitions lie on the sector boundaries: every dense sample away from a boundary
    # (by 1.5 px of arc, at least 12 % of a sector) reads as its sector
    p0 = smap(np.array([0.0, radii[1]]), np.array([0.0, np.pi / 2]))
    arc_px = max(float(np.min(np.hypot(*(p0[1:] - p0[0]).T))), 1e-6) * 2 * np.pi / n
    frac = min(max(0.12, 1.5 / arc_px), 0.3)
    mcount = int(math.ceil(frac * k_per))
    zz = (np.roll(z, -best_j, axis=1).reshape(len(radii), n, k_per)[:, :, mcount : k_per - mcount] - mid) / rc
    zmin = zz.min(axis=(0, 2))
    zmax = zz.max(axis=(0, 2))
    if np.any(np.where(bits, zmin, -zmax) < -0.1):
        return _Fail("a transition lies inside a sector")
    # the gap and the black square outside the ring: dark all round
    tt = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    g_r = 1.0 + (fam.ring_inner - 1.0) * np.array([0.4, 0.6])
    o_r = fam.ring_outer + (fam.background_radius - fam.ring_outer) * np.array([0.3, 0.55])
    zg = (norm_at(kappa * g_r[:, None], tt[None, :]) - mid) / rc
    zo = (norm_at(kappa * o_r[:, None], tt[None, :]) - mid) / rc
    if not np.all(np.isfinite(zg)) or np.isfinite(zo).mean() < 0.7:
        return _Fail("target outside the image")
    zo = zo[np.isfinite(zo)]
    lim95 = cfg.dark_max - 0.5
    for name, zz in (("gap", zg), ("outside of the ring", zo)):
        if np.percentile(zz, 95) > lim95 or zz.max() > 0.0:
            return _Fail(f"the {name} is not dark all round")
    code = fam.decode_word(word_from_bits(bits.astype(np.uint8)))
    if code is None:
        return _Fail("not a code of the family")
    q_sect = float(np.min(np.abs(zk))) * 2
    q_dark = float(-max(np.percentile(zg, 95), np.percentile(zo, 95))) * 2
    quality = max(0.0, min(1.0, q_sect, q_dark))
    return _Reading(code, mk, quality, kappa, phi, bits)


def _crossing(x, y, level):
    """First ``x`` where the sampled curve ``y(x)`` rises through ``level`` (linear
    interpolation), or None."""
    above = np.nonzero(y >= level)[0]
    if above.size == 0 or above[0] == 0:
        return None
    i = int(above[0])
    y0, y1 = y[i - 1], y[i]
    return float(x[i - 1] + (level - y0) / (y1 - y0) * (x[i] - x[i - 1]))


def _two_levels(m):
    """Dark and bright levels of values ``m`` (..., n): the two-means split, (lo, hi)."""
    m = np.sort(np.asarray(m, float), axis=-1)
    n = m.shape[-1]
    cs = np.cumsum(m, axis=-1)
    cs2 = np.cumsum(m * m, axis=-1)
    k = np.arange(1, n)  # size of the low group
    s_lo, s2_lo = cs[..., :-1], cs2[..., :-1]
    s_hi, s2_hi = cs[..., -1:] - s_lo, cs2[..., -1:] - s2_lo
    cost = (s2_lo - s_lo**2 / k) + (s2_hi - s_hi**2 / (n - k))
    i = np.argmin(cost, axis=-1)
    kk = np.take_along_axis(np.broadcast_to(k, cost.shape), i[..., None], -1)[..., 0]
    lo = np.take_along_axis(s_lo, i[..., None], -1)[..., 0] / kk
    hi = np.take_along_axis(s_hi, i[..., None], -1)[..., 0] / (n - kk)
    if np.ndim(lo) == 0:
        return float(lo), float(hi)
    return lo, hi


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------


def _quick_checks(img, ells, fam, cfg, noise, dyn) -> np.ndarray:
    """Cheap tests before the edge fit, on the moment ellipses (all candidates at once): a
    bright centre, a dark gap all round, a dark band outside the ring, both levels on the
    ring, and the ring inside the image.  Returns a boolean mask."""
    if not ells:
        return np.zeros(0, bool)
    E = np.asarray(ells, float)  # (k, 5)
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    tr = np.linspace(0, 2 * np.pi, 4 * fam.n_bits, endpoint=False)
    g = 1.0 + 0.5 * (fam.ring_inner - 1.0)
    o = 0.5 * (fam.ring_outer + fam.background_radius)
    rm = 0.5 * (fam.ring_inner + fam.ring_outer)
    rho = np.concatenate(
        [
            [0.0, 0.3, 0.3, 0.3, 0.3],
            np.full(24, g),
            np.full(24, o),
            np.full(tr.size, rm),
            np.full(24, fam.ring_outer),
        ]
    )
    ang = np.concatenate([[0, 0, 1.57, 3.14, 4.71], t, t, tr, t])
    cx, cy, a, b, th = (E[:, i : i + 1] for i in range(5))
    c, s = np.cos(th), np.sin(th)
    u = rho[None, :] * a * np.cos(ang)[None, :]
    v = rho[None, :] * b * np.sin(ang)[None, :]
    vals = sample_bilinear(img, cx + c * u - s * v, cy + s * u + c * v)  # (k, P)
    i0, i1, i2, i3 = 5, 29, 53, 53 + tr.size
    fin = np.isfinite(vals)
    # all inside but the band outside the ring, of which 3/4 (the border may cut the margin)
    inside = np.all(fin[:, :i1], axis=1) & np.all(fin[:, i2:], axis=1) & (fin[:, i1:i2].mean(axis=1) >= 0.75)
    outside_band = np.where(fin[:, i1:i2], vals[:, i1:i2], -1e30)  # off the image: dark
    vals = np.where(fin, vals, 0.0)
    wv = np.median(vals[:, :i0], axis=1)
    gv = vals[:, i0:i1]
    bv = np.median(gv, axis=1)
    con = wv - bv
    ok = inside & (con >= max(cfg.min_contrast * dyn, cfg.min_snr * noise))
    ok &= gv.max(axis=1) < bv + 0.5 * con
    ok &= np.percentile(outside_band, 75, axis=1) < bv + 0.4 * con
    n_hi = np.count_nonzero(vals[:, i2:i3] > (bv + 0.5 * con)[:, None], axis=1)
    # a code has at least min_set bright and two dark sectors; be generous (perspective)
    ok &= (n_hi >= tr.size // 8) & (tr.size - n_hi >= tr.size // 12)
    return ok


def detect_rings(
    img: np.ndarray,
    family: str | RingFamily = "ring12",
    config: RingConfig | None = None,
    *,
    lens: object | None = None,
    sensor: object | None = None,
    K: ArrayLike | None = None,
    normals: Mapping[int, ArrayLike] | Callable[[int], ArrayLike | None] | None = None,
    pencil: bool = False,
) -> list[RingDetection]:
    """Find and identify the ring-coded targets of ``family`` in a grey image.

    ``img``: 2-D array (any numeric type; scale does not matter).  ``lens`` + ``sensor``
    (:mod:`facadebench.camera`): correct the distortion bias (edge points undistorted before the
    conic fit).  ``normals``: mapping ``target_id -> plane normal in the camera frame`` (or a
    callable returning None where unknown): correct the eccentricity bias; it needs the
    pinhole matrix ``K`` (:func:`detect.bias.pinhole_matrix`; taken from the lens if given).
    ``pencil``: correct the eccentricity without a pose, from the concentric pencil of the dot
    and the code ring's inner edge (where no normal is given for the target).
    Returns detections sorted by target id (at most one per id: the best quality wins).
    """
    cfg = config or RingConfig()
    fam = get_family(family)
    im = np.asarray(img)
    if im.ndim != 2:
        raise ValueError(f"detect_rings needs a 2-D grey image, got shape {im.shape}")
    im = im.astype(np.float32, copy=False)
    if not np.all(np.isfinite(im)):
        im = np.nan_to_num(im, nan=0.0, posinf=0.0, neginf=0.0)
    if im.shape[0] < 16 or im.shape[1] < 16:
        return []
    lo, hi = _robust_range(im)
    dyn = hi - lo
    if not dyn > 0:
        return []
    noise = _noise_sigma(im)
    img64 = im  # float32 is enough for sampling
    dets: dict[int, RingDetection] = {}

    def measure(cands):
        for ell, ok in zip(cands, _quick_checks(img64, cands, fam, cfg, noise, dyn)):
            if not ok:
                continue
            det = _measure(img64, ell, fam, cfg, noise, dyn, lens, sensor, K, normals, pencil)
            if det is None:
                continue
            old = dets.get(det.target_id)
            if old is None or det.quality > old.quality:
                dets[det.target_id] = det

    big, fg = _candidates(im, cfg, noise, dyn)
    measure(big)
    # the second, small-window pass only where the first left a dot's bright core unexplained
    # (not its foreground, not the square of a target found)
    explained = fg.copy()
    h, w = im.shape
    for d in dets.values():
        half = (fam.background_radius + 2.5) * d.ellipse[2]
        x0, x1 = int(max(d.ellipse[0] - half, 0)), int(min(d.ellipse[0] + half + 1, w))
        y0, y1 = int(max(d.ellipse[1] - half, 0)), int(min(d.ellipse[1] + half + 1, h))
        explained[y0:y1, x0:x1] = 1
    measure(_small_candidates(im, cfg, noise, dyn, big, fg, explained, floor=lo))
    return [dets[k] for k in sorted(dets)]


def _ring_edge_fit(img, smap, fam, W, B, reading, ell):
    """Ring inner-edge points and their ellipse ``(points, params)``, or None where they are
    too few or do not go round."""
    kappa = reading.kappa if reading else 1.0
    pts = _ring_inner_edge(img, smap, fam, W, B, kappa, reading if reading else None)
    if not _arc_coverage_ok(pts, ell[:2]):
        return None
    try:
        C2 = fit_ellipse_direct(pts[:, 0], pts[:, 1])
        p2, _, rms2, pts = _fit(pts, ellipse_from_conic(C2))
    except (ConicFitError, np.linalg.LinAlgError, ValueError):
        return None
    if rms2 > 0.5 or not _arc_coverage_ok(pts, ell[:2]):
        return None
    return pts, p2


def _line_clear(line, smap, fam) -> bool:
    """The vanishing line must stay well clear of the target (a real one never crosses it)."""
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    pts = smap(2.0 * fam.background_radius, t)
    if not np.all(np.isfinite(pts)):
        return False
    h = np.column_stack([pts, np.ones(len(pts))]) @ line
    c = smap(np.zeros(1), np.zeros(1))[0]
    hc = float(np.array([c[0], c[1], 1.0]) @ line)
    return bool(np.all(np.sign(h) == np.sign(hc)))


def _measure(img, ell, fam, cfg, noise, dyn, lens, sensor, K, normals, pencil=False):
    try:
        pts = None
        spread = None
        params = np.array(ell, float)
        for it in range(cfg.edge_iterations):
            W, B = _levels(img, tuple(params), fam, noise)
            con = W.v0 - B.v0
            if not con > max(cfg.min_contrast * dyn, cfg.min_snr * noise):
                return None
            pts, m, spread = _edge_points(img, tuple(params), W, B, fam, blur_px=spread if it > 0 else None)
            if len(pts) < max(12, 0.6 * m):
                return None
            if not np.isfinite(spread):
                spread = None
            C = fit_ellipse_direct(pts[:, 0], pts[:, 1]) if it == 0 else None
            init = ellipse_from_conic(C) if C is not None else params
            params, cov, rms, pts = _fit(pts, init)
            if not (
                params[3] >= 0.5 * cfg.min_minor_px
                and params[2] <= 1.3 * cfg.max_major_px
                and params[2] <= cfg.max_axis_ratio * params[3]
            ):
                return None
            if rms > 1.5 * min(cfg.max_rms_px, 0.1 * params[3] + 0.05):
                return None  # not an ellipse (e.g. a code sector): stop early
    except (ConicFitError, np.linalg.LinAlgError, ValueError):
        return None
    if rms > max(cfg.max_rms_px, 0.0) or rms > 0.1 * params[3] + 0.05:
        return None
    W, B = _levels(img, tuple(params), fam, noise)
    ell = tuple(params)
    C1 = conic_from_ellipse(*params)
    smap = _SheetMap.affine(ell)
    rd = _decode(img, smap, fam, W, B, cfg)
    rd_map = smap
    # perspective: the vanishing line from the pencil of the dot and the ring's inner edge,
    # then read again through that homography; the affine reading is the fall-back
    rd_aff = rd
    need = pencil or not rd or rd.quality < 0.5
    ring_pts = _ring_edge_fit(img, smap, fam, W, B, rd_aff, ell) if need else None
    if ring_pts is not None:
        try:
            C2 = conic_from_ellipse(*ring_pts[1])
            # the pencil's centre is robust, its own degenerate member (the line) is not:
            # take the vanishing line as the polar of that centre w.r.t. the dot's conic
            pc, _ = bias.concentric_pencil(C1, C2)
            line = C1 @ np.array([pc[0], pc[1], 1.0])
            sm2 = _SheetMap.projective(C1, line, ell)
        except (ConicFitError, np.linalg.LinAlgError, ValueError):
            sm2 = None
        if sm2 is not None and _line_clear(line, smap, fam):
            rd2 = _decode(img, sm2, fam, W, B, cfg)
            if rd2:
                rp2 = _ring_edge_fit(img, sm2, fam, W, B, rd2, ell)
                if rp2 is not None:
                    ring_pts = rp2
                rd, rd_map = rd2, sm2
    if not rd:
        return None
    if rd_aff and rd.code != rd_aff.code and rd.quality <= rd_aff.quality:
        rd, rd_map = rd_aff, smap
    # a light gradient across the target (a shadow's sky light, issue 14): the edges again, on
    # the image normalised by it (the code read stays)
    light = None
    if spread is not None and spread <= _LIGHT_MAX_SPREAD_PX:
        light = _light_gradient(img, rd_map, fam, W, B, rd, ell, noise)
    if light is not None:
        try:
            pts_l, m_l, _ = _edge_points(img, ell, W, B, fam, blur_px=spread, light=light)
            if len(pts_l) >= max(12, 0.6 * m_l):
                p_l, cov_l, rms_l, pts_l = _fit(pts_l, params)
                if rms_l <= max(cfg.max_rms_px, 0.0) and rms_l <= 0.1 * p_l[3] + 0.05:
                    params, cov, rms, pts = p_l, cov_l, rms_l, pts_l
        except (ConicFitError, np.linalg.LinAlgError, ValueError):
            pass
    ring_pts = ring_pts[0] if ring_pts is not None else np.zeros((0, 2))
    code, mk, quality = rd.code, rd.sectors, rd.quality
    tid = fam.id_for_code(code)
    a, b = params[2], params[3]
    perim = math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))
    infl = math.sqrt(max(1.0, len(pts) / max(perim, 1.0)))
    sig = math.sqrt(max(0.5 * (cov[0, 0] + cov[1, 1]), 0.0)) * infl
    sig = math.sqrt(sig * sig + SIGMA_FLOOR_PX**2)
    centre = params[:2].copy()
    applied: tuple[str, ...] = ()
    normal = None
    if normals is not None:
        normal = normals(tid) if callable(normals) else normals.get(tid)
    if normal is not None and K is None and lens is None:
        normal = None  # no camera: the eccentricity correction is not possible
    use_pencil = pencil and normal is None and len(ring_pts) >= 12
    if lens is not None or normal is not None or use_pencil:
        try:
            est = bias.corrected_centre(
                pts,
                lens=lens,
                sensor=sensor,
                K=K,
                normal_cam=normal,
                ring_points=ring_pts if use_pencil else None,
            )
            centre = est.centre
            applied = est.applied
        except (ConicFitError, np.linalg.LinAlgError, ValueError):
            return None
    return RingDetection(
        target_id=tid,
        code=int(code),
        family=fam.name,
        col_px=float(centre[0]),
        row_px=float(centre[1]),
        sigma_px=float(sig),
        ellipse=tuple(float(v) for v in params),
        conic=conic_from_ellipse(*params),
        contrast=float(W.v0 - B.v0),
        quality=float(quality),
        rms_px=float(rms),
        n_edge=int(len(pts)),
        edge_points=pts,
        sectors=mk,
        corrections=applied,
        ring_points=ring_pts,
        image_noise=float(noise),
        dot_noise=float(np.nan_to_num(dot_flat_noise(img, tuple(params)), nan=0.0)),
    )
