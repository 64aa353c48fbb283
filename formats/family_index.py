"""A benchmark family's ``index.csv`` (written by :func:`facadebench.study.family.render_family`).

One row per image set: ``set`` (its folder under the family's folder), one column per axis of
the family's ``[vary]`` table (the set's value: a number, or the name of a lens, network or
effects table), and ``manifest_sha256`` (the SHA-256 of the set's ``manifest.json``, which
hashes every file the render wrote). Written atomically; cells are text, numbers with ``repr``.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from pathlib import Path

from facadebench.scenes.io import atomic_write_csv

from .table import Column, FormatError, read_table

__all__ = ["FAMILY_INDEX", "write_family_index", "read_family_index"]

#: the file name under the family's folder
FAMILY_INDEX = "index.csv"


def write_family_index(path: str | os.PathLike, axes: Sequence[str], rows: Sequence[dict]) -> Path:
    """Write ``index.csv``: columns ``set``, the ``axes`` in order, ``manifest_sha256``;
    ``rows``: dicts with those keys (axis values as given: numbers or names)."""
    header = ["set", *axes, "manifest_sha256"]
    return atomic_write_csv(path, header, [[r[h] for h in header] for r in rows])


def read_family_index(path: str | os.PathLike) -> list[dict[str, str]]:
    """The rows of an ``index.csv`` as dicts of text cells (``set``, the axes,
    ``manifest_sha256``). Raises :class:`~facadebench.formats.FormatError` (one line)."""
    p = Path(path)
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            header = next(csv.reader(f), [])
    except FileNotFoundError:
        raise FormatError(f"{p}: no such file") from None
    except (UnicodeDecodeError, csv.Error):
        raise FormatError(f"{p}: not a UTF-8 CSV file") from None
    axes = [h.strip() for h in header if h.strip() not in ("set", "manifest_sha256")]
    t = read_table(
        p, (Column("set", "str"), *(Column(a, "str") for a in axes), Column("manifest_sha256", "str"))
    )
    return [{name: t.values[name][i] for name in t.values} for i in range(len(t))]
