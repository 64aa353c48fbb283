"""Metashape marker reference CSV: the control points with their accuracies, importable into
Agisoft Metashape's Reference pane (Import Reference) as markers (written by ``render`` as
``export/metashape_markers.csv``).

``#`` lines first: what the file holds and its coordinate system (facadebench's object frame
of docs/conventions.md, a local right-handed Cartesian frame in metres: X along the base line
AB, Y up, Z toward the cameras; in Metashape: "Local Coordinates (m)"), then the header
``label,x,y,z,sx,sy,sz`` and one marker a row: ``label`` ``target_<id>`` (facadebench's target
id; Metashape numbers the targets it detects by its own scheme, so match markers by this
label, not Metashape's), coordinates (m), accuracies (1 σ, m; 0: held fixed in the survey).
In Metashape's import dialog: delimiter comma, skip the ``#`` lines (they start with the
comment character ``#``), columns label 1, x 2, y 3, z 4, accuracy 5-7.  Floats with ``repr``
(exact round trip); the file is replaced atomically.  :func:`read_marker_reference` reads it
back strictly (the header row and the ``target_<id>`` labels).
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import numpy as np

from facadebench.scenes.io import atomic_write_text

from .control_points import ControlPoints
from .table import FormatError, read_text

__all__ = ["COLUMNS", "LABEL_PREFIX", "write_marker_reference", "read_marker_reference"]

COLUMNS = ("label", "x", "y", "z", "sx", "sy", "sz")
LABEL_PREFIX = "target_"
HEADER_COMMENT = (
    "# facadebench control points (survey/control_points.csv) as Metashape markers",
    "# coordinate system: facadebench object frame, local Cartesian, metres (Metashape: Local Coordinates (m));",
    "#   X along the base line AB, Y up, Z horizontal toward the cameras (docs/conventions.md)",
    "# label: target_<facadebench target id>; x, y, z (m); sx, sy, sz: accuracy, 1 sigma (m; 0 = fixed)",
)


def write_marker_reference(path: str | os.PathLike, points: ControlPoints) -> Path:
    """Write ``points`` (object frame, m) as a Metashape marker reference CSV, atomically."""
    buf = io.StringIO()
    buf.write("\n".join(HEADER_COMMENT) + "\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for tid, xyz, sig in zip(points.target_id, points.xyz_m, points.sigma_m):
        w.writerow(
            [f"{LABEL_PREFIX}{int(tid)}", *(repr(float(v)) for v in xyz), *(repr(float(s)) for s in sig)]
        )
    return atomic_write_text(path, buf.getvalue())


def read_marker_reference(path: str | os.PathLike) -> ControlPoints:
    """Read a marker reference CSV written by :func:`write_marker_reference`;
    :class:`FormatError` naming the file, line and column."""
    path = Path(path)
    text = read_text(path)
    rows = [
        (i, r) for i, r in enumerate(csv.reader(text.splitlines()), start=1) if r and not r[0].startswith("#")
    ]
    if not rows or tuple(c.strip() for c in rows[0][1]) != COLUMNS:
        raise FormatError(f"{path}: header: expected {','.join(COLUMNS)}")
    ids, xyz, sig, seen = [], [], [], {}
    for i, r in rows[1:]:
        if len(r) != len(COLUMNS):
            raise FormatError(f"{path}: line {i}: expected {len(COLUMNS)} columns, got {len(r)}")
        label = r[0].strip()
        if not label.startswith(LABEL_PREFIX) or not label[len(LABEL_PREFIX) :].isdigit():
            raise FormatError(f"{path}: line {i}: label: {label!r} is not {LABEL_PREFIX}<target id>")
        tid = int(label[len(LABEL_PREFIX) :])
        if tid in seen:
            raise FormatError(f"{path}: line {i}: label: {label!r} appears twice (first on line {seen[tid]})")
        seen[tid] = i
        vals = []
        for col, s in zip(COLUMNS[1:], r[1:]):
            try:
                v = float(s)
            except ValueError:
                raise FormatError(f"{path}: line {i}: {col}: not a number: {s!r}") from None
            if not math.isfinite(v) or (col.startswith("s") and v < 0):
                raise FormatError(
                    f"{path}: line {i}: {col}: must be finite{' and >= 0' if col[0] == 's' else ''}"
                )
            vals.append(v)
        ids.append(tid)
        xyz.append(vals[:3])
        sig.append(vals[3:])
    return ControlPoints(
        target_id=np.array(ids, np.int64),
        xyz_m=np.array(xyz, float).reshape(-1, 3),
        sigma_m=np.array(sig, float).reshape(-1, 3),
    )
