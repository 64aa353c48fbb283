"""``truth/image_points.csv``: the exact image points of an image set's targets (written by
``render``, read by ``evaluate --observations``).

Columns ``image,target_id,col_px,row_px`` (the projected dot centre, pixel convention of
docs/conventions.md), ``visible`` (1: it faces the camera and its whole dot is inside the
image), ``incidence_deg`` (angle between the view ray and the target normal),
``dot_radius_px``, ``dot_minor_px`` (the dot image's semi-axes, px) and ``range_m`` (distance
from the projection centre, m). One row per target in front of the camera whose centre is
inside the image. Optional, together (an image set of a traced lens writes them):
``chief_col_px,chief_row_px``, where the target centre's chief ray (through the stop centre)
meets the film; ``col_px,row_px`` are then the energy centroid of the centre's image.  A
parametric lens has no separate chief ray: its files leave the two columns out.  Optional
(image sets write it): ``blur_radius_px``, the radius of the target centre's defocus blur disc
(circle of confusion, px; 0 for a pinhole camera), after the others.  Floats are written with
``repr``; no other columns are allowed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .table import Column, FormatError, format_repr, header_names, read_table, write_table

__all__ = [
    "COLUMNS",
    "CHIEF_COLUMNS",
    "BLUR_COLUMNS",
    "ImagePoints",
    "read_image_points",
    "write_image_points",
]

_SPEC = (
    Column("image", "str"),
    Column("target_id", "int"),
    Column("col_px"),
    Column("row_px"),
    Column("visible", "flag"),
    Column("incidence_deg"),
    Column("dot_radius_px"),
    Column("dot_minor_px"),
    Column("range_m"),
    Column("chief_col_px", required=False),
    Column("chief_row_px", required=False),
    Column("blur_radius_px", required=False),
)
#: Columns of image_points.csv, in order (a traced lens's file adds :data:`CHIEF_COLUMNS`).
COLUMNS = header_names(_SPEC[:-3])
#: The optional chief-ray columns, after :data:`COLUMNS`.
CHIEF_COLUMNS = header_names(_SPEC[-3:-1])
#: The optional defocus column, last.
BLUR_COLUMNS = header_names(_SPEC[-1:])
_FLOATS = ("col_px", "row_px", "incidence_deg", "dot_radius_px", "dot_minor_px", "range_m")


@dataclass(frozen=True, eq=False)
class ImagePoints:
    """n rows: ``image`` (names), ``target_id`` (int64), ``col_px``, ``row_px``,
    ``incidence_deg``, ``dot_radius_px``, ``dot_minor_px``, ``range_m`` (float64) and
    ``visible`` (bool); units as in the module docstring; ``chief_col_px``, ``chief_row_px``
    (float64, both or neither: None for a parametric lens); ``blur_radius_px`` (float64, px) or
    None where the file has no such column."""

    image: tuple[str, ...]
    target_id: np.ndarray
    col_px: np.ndarray
    row_px: np.ndarray
    visible: np.ndarray
    incidence_deg: np.ndarray
    dot_radius_px: np.ndarray
    dot_minor_px: np.ndarray
    range_m: np.ndarray
    chief_col_px: np.ndarray | None = None
    chief_row_px: np.ndarray | None = None
    blur_radius_px: np.ndarray | None = None

    def __post_init__(self):
        if (self.chief_col_px is None) != (self.chief_row_px is None):
            raise ValueError("ImagePoints: chief_col_px and chief_row_px go together; give both or neither")

    def __len__(self) -> int:
        return len(self.image)


def read_image_points(path: str | os.PathLike) -> ImagePoints:
    """Read an image-points file strictly (module docstring); :class:`FormatError`."""
    t = read_table(path, _SPEC, extra=False)
    v = t.values
    first: dict[tuple[str, int], int] = {}
    for im, tid, n in zip(v["image"], v["target_id"], t.lines):
        if (im, tid) in first:
            raise FormatError(
                f"{t.path}: line {n}: target {tid} in image {im} appears twice (first on line {first[im, tid]})"
            )
        first[im, tid] = n
    chief = [c for c in ("chief_col_px", "chief_row_px") if c in v]
    if len(chief) == 1:
        other = ({"chief_col_px", "chief_row_px"} - set(chief)).pop()
        raise FormatError(f"{t.path}: missing column {other!r}; {chief[0]} and {other} go together")
    return ImagePoints(
        image=tuple(v["image"]),
        target_id=np.array(v["target_id"], np.int64),
        visible=np.array(v["visible"], bool),
        **{c: np.array(v[c], float) for c in _FLOATS},
        **{c: np.array(v[c], float) for c in chief},
        **({"blur_radius_px": np.array(v["blur_radius_px"], float)} if "blur_radius_px" in v else {}),
    )


def write_image_points(path: str | os.PathLike, points: ImagePoints) -> Path:
    """Write ``points`` to ``path`` atomically, in the given row order."""
    p = points
    chief = p.chief_col_px is not None
    blur = p.blur_radius_px is not None
    rows = (
        [
            p.image[i],
            str(int(p.target_id[i])),
            format_repr(float(p.col_px[i])),
            format_repr(float(p.row_px[i])),
            "1" if p.visible[i] else "0",
            *(format_repr(float(getattr(p, c)[i])) for c in _FLOATS[2:]),
            *(
                (format_repr(float(p.chief_col_px[i])), format_repr(float(p.chief_row_px[i])))
                if chief
                else ()
            ),
            *((format_repr(float(p.blur_radius_px[i])),) if blur else ()),
        ]
        for i in range(len(p))
    )
    header = COLUMNS + (CHIEF_COLUMNS if chief else ()) + (BLUR_COLUMNS if blur else ())
    return write_table(path, header, rows)
