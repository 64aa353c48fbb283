"""Lens prescriptions: a real optical design as a CSV file, one surface a row (docs/lenses.md).

The surfaces are listed from the object side to the image side. Columns
``radius_mm,thickness_mm,ior_after,aperture_diameter_mm``: the radius of curvature (> 0: centre
of curvature on the image side; 0: flat), the axial distance to the next vertex (0 on the last
row: the film distance is not part of the design), the refractive index after the surface (1:
air; 0 marks the aperture stop, flat and in air) and the clear diameter. Lines starting with
``#`` before the header name the source. Exactly one stop; the image space is air; a surface
cannot be smaller than its clear aperture (``|radius| >= diameter / 2``). No other columns are
allowed. The file's one record is :class:`facadebench.camera.optics.Design` (the surfaces, the
stop, the source and a name): :func:`read_prescription` reads a file into one,
:func:`write_prescription` writes one, :func:`read_design` reads a shipped design by name or a
file by path.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from facadebench.camera.optics import Design

from facadebench.scenes.io import atomic_write_text

from .table import Column, FormatError, format_repr, header_names, read_table

__all__ = ["COLUMNS", "read_prescription", "write_prescription", "read_design"]

_SPEC = (
    Column("radius_mm"),
    Column("thickness_mm", check="nonneg"),
    Column("ior_after", check="nonneg"),
    Column("aperture_diameter_mm", check="positive"),
)
#: Columns of a prescription, in order.
COLUMNS = header_names(_SPEC)


def read_prescription(path: str | os.PathLike, *, name: str = "") -> Design:
    """Read a prescription strictly (module docstring) into a
    :class:`~facadebench.camera.optics.Design` named ``name``: per surface (n,) float64 arrays,
    the stop's ``ior_after`` 1 (air), the comment lines as its ``source``.
    :class:`FormatError` in one line naming the file, the line and the column."""
    from facadebench.camera.optics import Design

    t = read_table(path, _SPEC, extra=False, comments=True)
    v = t.values
    if len(t) < 2:
        raise FormatError(
            f"{t.path}: a lens needs at least one refracting surface and the stop; got {len(t)} rows"
        )
    stops = [i for i, n in enumerate(v["ior_after"]) if n == 0]
    if len(stops) != 1:
        where = ", ".join(str(t.lines[i]) for i in stops) or "none"
        raise FormatError(
            f"{t.path}: ior_after: exactly one row must be the aperture stop (ior_after 0); stops on lines {where}"
        )
    (stop,) = stops
    for i, (r, n, d, line) in enumerate(
        zip(v["radius_mm"], v["ior_after"], v["aperture_diameter_mm"], t.lines)
    ):
        if n != 0 and n < 1:
            raise FormatError(
                f"{t.path}: line {line}: ior_after: must be >= 1 (or 0 for the stop), got {n!r}"
            )
        if r != 0 and abs(r) < d / 2:
            raise FormatError(
                f"{t.path}: line {line}: aperture_diameter_mm: {d!r} is wider than the sphere of radius "
                f"{r!r}; the diameter must be at most 2 |radius_mm|"
            )
        if i == stop and r != 0:
            raise FormatError(
                f"{t.path}: line {line}: radius_mm: the aperture stop is flat; write 0, not {r!r}"
            )
    if stop > 0 and v["ior_after"][stop - 1] != 1:
        raise FormatError(
            f"{t.path}: line {t.lines[stop]}: ior_after: the stop must be in air; the surface before it "
            f"(line {t.lines[stop - 1]}) has ior_after {v['ior_after'][stop - 1]!r}"
        )
    if v["ior_after"][-1] not in (0, 1):
        raise FormatError(
            f"{t.path}: line {t.lines[-1]}: ior_after: the image space is air; the last surface needs 1, "
            f"not {v['ior_after'][-1]!r}"
        )
    if v["thickness_mm"][-1] != 0:
        raise FormatError(
            f"{t.path}: line {t.lines[-1]}: thickness_mm: the last row's thickness must be 0 (the film "
            f"distance is not part of the design), got {v['thickness_mm'][-1]!r}"
        )
    ior = np.array(v["ior_after"], float)
    ior[stop] = 1.0
    return Design(
        radius_mm=np.array(v["radius_mm"], float),
        thickness_mm=np.array(v["thickness_mm"], float),
        ior_after=ior,
        aperture_diameter_mm=np.array(v["aperture_diameter_mm"], float),
        stop_index=stop,
        source=" ".join(t.comments),
        name=name,
    )


def write_prescription(path: str | os.PathLike, design: Design) -> Path:
    """Write ``design`` (:class:`~facadebench.camera.optics.Design`) to ``path`` atomically (the
    source as a ``#`` comment line, the stop's ``ior_after`` as 0; the name is not written);
    returns the path."""
    p = design
    rows = []
    for i in range(len(p)):
        ior = 0.0 if i == p.stop_index else float(p.ior_after[i])
        rows.append(
            [
                format_repr(float(p.radius_mm[i])),
                format_repr(float(p.thickness_mm[i])),
                format_repr(ior),
                format_repr(float(p.aperture_diameter_mm[i])),
            ]
        )
    head = f"# {' '.join(p.source.splitlines())}\n" if p.source else ""
    body = "\n".join(",".join(r) for r in [list(COLUMNS), *rows]) + "\n"
    return atomic_write_text(path, head + body)


def read_design(name_or_path: str | os.PathLike) -> Design:
    """A shipped design by name (:data:`facadebench.camera.optics.DESIGN_NAMES`, e.g.
    ``"wide-22mm"``) or a prescription CSV by path (a name ending in ``.csv`` or containing a
    path separator), as a :class:`~facadebench.camera.optics.Design`.  An unknown name raises
    ``ValueError`` naming the shipped designs; a bad file raises :class:`FormatError`."""
    from facadebench.camera.optics import DESIGN_NAMES

    text = os.fspath(name_or_path)
    if text.endswith(".csv") or os.sep in text or "/" in text:
        return read_prescription(text, name=text)
    if text not in DESIGN_NAMES:
        raise ValueError(
            f"unknown lens design {text!r}; the shipped designs are {', '.join(DESIGN_NAMES)}, "
            f"or give the path of a prescription CSV (docs/lenses.md)"
        )
    with resources.as_file(resources.files("facadebench.camera.designs") / f"{text}.csv") as p:
        return read_prescription(p, name=text)
