"""``observations.csv``: image observations of targets (written by ``detect``, read by
``adjust`` and ``evaluate --observations``; any detector may write it).

One row per (image, target), written sorted by image then target id:

==========  ===================================================================================
column      meaning
==========  ===================================================================================
image       the image's name: its file name without the extension (an image set's station)
target_id   ring family: the code book id (1-based); marker family: the dictionary's id
col_px      centre, pixel convention of docs/conventions.md (pixel centres at i + 0.5)
row_px
sigma_px    a-priori 1-sigma of each coordinate of the centre (px), in [1e-6, 1e6]; ring targets: the
            calibrated model (:mod:`detect.sigma`), the RMS ``sqrt((sigma_minor_px^2 +
            sigma_major_px^2) / 2)`` of the two axes' sigma; markers: empirical per refinement
            method. Without the two columns below it is the observation's isotropic sigma
a_px        ring: the dot's fitted semi-major axis; marker: half the mean of the longer pair
            of opposite sides (px)
b_px        semi-minor axis / half the mean of the shorter pair of sides (px)
angle_deg   direction of the a axis (ring) or of the marker's top side, degrees from +col
            toward +row (the image's y axis points down)
contrast    dot minus gap level (ring) or bright minus dark cells (marker), in the image's
            units normalised to [0, 1] (8-bit / 255, 16-bit / 65535)
quality     in [0, 1]: the smallest normalised decision margin of the ring reading (sectors,
            gap and outside dark), or the regularity of the marker's sides
sigma_minor_px  ring: a-priori 1-sigma of the centre along the dot ellipse's minor axis (px,
            in [1e-6, 1e6]); with ``sigma_major_px`` and ``angle_deg`` the centre's 2x2
            covariance ``R diag(sigma_major_px^2, sigma_minor_px^2) R^T``, ``R`` the
            rotation by ``angle_deg`` (:meth:`ObservationTable.covariance_px2`)
sigma_major_px  the same along the major axis (the a axis, at ``angle_deg``)
==========  ===================================================================================

The first five columns are required, the others optional (NaN when absent or empty); further
columns are ignored. A row without ``sigma_minor_px``, ``sigma_major_px`` and ``angle_deg``
(an older file, a marker) has the isotropic covariance ``sigma_px^2 I``. A target twice in one image is refused. Floats are written with
``repr`` (exact round trip), NaN as ``nan``; the file is replaced atomically.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import astuple, dataclass
from pathlib import Path

import numpy as np

from .table import Column, FormatError, format_repr, header_names, read_table, write_table

__all__ = [
    "COLUMNS",
    "REQUIRED_COLUMNS",
    "Observation",
    "ObservationTable",
    "read_observations",
    "write_observations",
]

_SPEC = (
    Column("image", "str"),
    Column("target_id", "int"),
    Column("col_px"),
    Column("row_px"),
    Column("sigma_px", check="positive"),
    Column("a_px", required=False, empty_nan=True),
    Column("b_px", required=False, empty_nan=True),
    Column("angle_deg", required=False, empty_nan=True),
    Column("contrast", required=False, empty_nan=True),
    Column("quality", required=False, empty_nan=True),
    Column("sigma_minor_px", required=False, empty_nan=True),
    Column("sigma_major_px", required=False, empty_nan=True),
)

#: Column order of observations.csv (what the writer writes).
COLUMNS = header_names(_SPEC)
#: The columns every observations file must have.
REQUIRED_COLUMNS = COLUMNS[:5]


@dataclass(frozen=True)
class Observation:
    """One row of observations.csv (module docstring); pixels and degrees as named."""

    image: str
    target_id: int
    col_px: float
    row_px: float
    sigma_px: float
    a_px: float
    b_px: float
    angle_deg: float
    contrast: float
    quality: float
    sigma_minor_px: float = math.nan
    sigma_major_px: float = math.nan


@dataclass(frozen=True, eq=False)
class ObservationTable:
    """The rows of an observations file as arrays, all of length n: ``image`` (tuple of
    names), ``target_id`` (int64), ``col_px``, ``row_px``, ``sigma_px`` and the optional
    ``a_px``, ``b_px``, ``angle_deg``, ``contrast``, ``quality``, ``sigma_minor_px``,
    ``sigma_major_px`` (float64, NaN where not given). ``lines``: the file line of each row (empty for a table not read from a file)."""

    image: tuple[str, ...]
    target_id: np.ndarray
    col_px: np.ndarray
    row_px: np.ndarray
    sigma_px: np.ndarray
    a_px: np.ndarray
    b_px: np.ndarray
    angle_deg: np.ndarray
    contrast: np.ndarray
    quality: np.ndarray
    sigma_minor_px: np.ndarray
    sigma_major_px: np.ndarray
    lines: tuple[int, ...] = ()

    def __len__(self) -> int:
        return len(self.image)

    @property
    def has_axis_sigma(self) -> np.ndarray:
        """(n,) bool: the row gives ``sigma_minor_px``, ``sigma_major_px`` and ``angle_deg``."""
        return (
            np.isfinite(self.sigma_minor_px) & np.isfinite(self.sigma_major_px) & np.isfinite(self.angle_deg)
        )

    def covariance_px2(self) -> np.ndarray:
        """(n, 2, 2) each centre's a-priori covariance (px², (col, row)): from the axis sigmas
        and ``angle_deg`` where :attr:`has_axis_sigma`, NaN elsewhere (isotropic
        ``sigma_px``)."""
        cov = np.full((len(self), 2, 2), np.nan)
        k = np.flatnonzero(self.has_axis_sigma)
        t = np.radians(self.angle_deg[k])
        u = np.stack([np.cos(t), np.sin(t)], axis=-1)  # major axis
        v = np.stack([-np.sin(t), np.cos(t)], axis=-1)
        smaj2, smin2 = self.sigma_major_px[k] ** 2, self.sigma_minor_px[k] ** 2
        cov[k, 0, 0] = smaj2 * u[:, 0] ** 2 + smin2 * v[:, 0] ** 2
        cov[k, 1, 1] = smaj2 * u[:, 1] ** 2 + smin2 * v[:, 1] ** 2
        cov[k, 0, 1] = cov[k, 1, 0] = smaj2 * u[:, 0] * u[:, 1] + smin2 * v[:, 0] * v[:, 1]
        return cov

    @property
    def pixel_px(self) -> np.ndarray:
        """(n, 2) ``col_px, row_px``."""
        return np.stack([self.col_px, self.row_px], axis=1).reshape(-1, 2)

    @classmethod
    def from_rows(cls, rows: Iterable[Observation]) -> ObservationTable:
        rows = list(rows)
        cols = list(zip(*(astuple(r) for r in rows))) if rows else [()] * len(COLUMNS)
        arrays = {name: np.array(c, float) for name, c in zip(COLUMNS[2:], cols[2:])}
        return cls(image=tuple(map(str, cols[0])), target_id=np.array(cols[1], np.int64), **arrays)

    def rows(self) -> list[Observation]:
        """One :class:`Observation` per row."""
        return [
            Observation(
                self.image[i], int(self.target_id[i]), *(float(getattr(self, c)[i]) for c in COLUMNS[2:])
            )
            for i in range(len(self))
        ]


#: the a-priori σ an observation may have (px): finer than 1e-6 px no detector measures (and
#: the weight 1/σ² of 1e-300 px overflows), coarser than 1e6 px is larger than any image
SIGMA_RANGE_PX = (1e-6, 1e6)


def _check_sigma_range(t, column: str = "sigma_px") -> None:
    lo, hi = SIGMA_RANGE_PX
    for v, n in zip(t.values[column], t.lines):
        if not lo <= v <= hi and not math.isnan(v):
            raise FormatError(
                f"{t.path}: line {n}: {column}: {v!r} px is outside [{lo:g}, {hi:g}] px "
                f"({'finer than any detector measures' if v < lo else 'larger than any image'}); "
                "fix the value"
            )


def read_observations(
    path: str | os.PathLike, *, sigma_px_required: bool = True, allow_duplicates: bool = False
) -> ObservationTable:
    """Read an observations file strictly (module docstring); :class:`FormatError` (one
    line: file, line, column) on bad input. For judging a detector (``evaluate
    --observations``), which compares positions only and counts wrong identities:
    ``sigma_px_required=False`` reads a file without the ``sigma_px`` column (NaN σ),
    ``allow_duplicates`` one with a target twice in an image."""
    spec = _SPEC
    if not sigma_px_required:
        spec = tuple(
            Column("sigma_px", required=False, check="positive") if c.name == "sigma_px" else c for c in _SPEC
        )
    t = read_table(path, spec)
    first: dict[tuple[str, int], int] = {}
    for im, tid, n in zip(t.values["image"], t.values["target_id"], t.lines):
        if (im, tid) in first and not allow_duplicates:
            raise FormatError(
                f"{t.path}: line {n}: target {tid} in image {im} appears twice (first on line {first[im, tid]})"
            )
        first[im, tid] = n
    for c in ("sigma_px", "sigma_minor_px", "sigma_major_px"):
        if t.has(c):
            _check_sigma_range(t, c)
    nan = np.full(len(t), np.nan)
    return ObservationTable(
        image=tuple(t.values["image"]),
        target_id=np.array(t.values["target_id"], np.int64),
        **{c: np.array(t.values[c], float) if t.has(c) else nan.copy() for c in COLUMNS[2:]},
        lines=tuple(t.lines),
    )


def write_observations(
    path: str | os.PathLike, observations: ObservationTable | Iterable[Observation]
) -> Path:
    """Write ``observations`` (a table or :class:`Observation` rows) to ``path`` atomically,
    sorted by image and target id, every column of :data:`COLUMNS`. Returns the path."""
    rows = observations.rows() if isinstance(observations, ObservationTable) else list(observations)
    rows.sort(key=lambda o: (o.image, o.target_id))
    return write_table(path, COLUMNS, ([format_repr(v) for v in astuple(o)] for o in rows))
