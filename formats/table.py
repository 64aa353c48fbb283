"""Strict CSV tables, shared by every CSV format of :mod:`facadebench.formats`.

A format declares its columns once, as a tuple of :class:`Column` (name, type, whether it is
required, its old names); :func:`read_table` reads a file against them and refuses what does
not fit with a :class:`FormatError` of one line, ``file: line N: column: what is wrong``:
a missing file, an empty file, a missing required column, a column given twice (also under
an old name), a row with another number of fields than the header, a bad number. Blank lines
are skipped; a UTF-8 byte-order mark (spreadsheets write one) is allowed. :func:`write_table`
writes a header and rows atomically.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import SupportsFloat

from facadebench.scenes.io import atomic_write_csv

__all__ = [
    "FormatError",
    "Column",
    "Table",
    "read_table",
    "read_text",
    "write_table",
    "format_repr",
    "format_g10",
    "header_names",
]


class FormatError(ValueError):
    """A malformed file; the message is one line naming the file (line, column) and the fix."""


#: cell types of a :class:`Column`
KINDS = ("str", "int", "float", "flag")


@dataclass(frozen=True)
class Column:
    """One column of a CSV format.

    ``kind``: ``str``, ``int``, ``float`` (finite unless ``empty_nan``) or ``flag`` (``0`` /
    ``1``). ``required``: the header must have it. ``aliases``: old names still read.
    ``check``: ``positive`` (> 0) or ``nonneg`` (>= 0) for numbers. ``empty_nan``: an empty
    cell or ``nan`` reads as NaN (floats only).
    """

    name: str
    kind: str = "float"
    required: bool = True
    aliases: tuple[str, ...] = ()
    check: str = ""
    empty_nan: bool = False

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"column {self.name}: kind must be one of {KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class Table:
    """The parsed cells of a file: ``values[name]`` is the list of a present column's values
    (one per data row; absent optional columns are not in it), ``lines[i]`` the file line of
    data row ``i``, ``path`` the file."""

    path: Path
    values: dict[str, list]
    lines: list[int]
    comments: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.lines)

    def has(self, name: str) -> bool:
        return name in self.values


def header_names(columns: Sequence[Column]) -> tuple[str, ...]:
    """The names of ``columns``, in order (the header a writer writes)."""
    return tuple(c.name for c in columns)


def _parse(path: Path, line: int, col: Column, text: str):
    if col.kind == "str":
        if not text:
            raise FormatError(f"{path}: line {line}: {col.name}: empty")
        return text
    if col.kind == "flag":
        if text not in ("0", "1"):
            raise FormatError(f"{path}: line {line}: {col.name}: must be 0 or 1, got {text!r}")
        return text == "1"
    if col.kind == "int":
        try:
            return int(text)
        except ValueError:
            raise FormatError(f"{path}: line {line}: {col.name}: not an integer: {text!r}") from None
    if col.empty_nan and text.lower() in ("", "nan"):
        return math.nan
    try:
        v = float(text)
    except ValueError:
        raise FormatError(f"{path}: line {line}: {col.name}: not a number: {text!r}") from None
    if not math.isfinite(v):
        raise FormatError(f"{path}: line {line}: {col.name}: must be finite, got {text!r}")
    if col.check == "positive" and not v > 0:
        raise FormatError(f"{path}: line {line}: {col.name}: must be > 0, got {text!r}")
    if col.check == "nonneg" and not v >= 0:
        raise FormatError(f"{path}: line {line}: {col.name}: must be >= 0, got {text!r}")
    return v


def read_text(path: str | os.PathLike, *, encoding: str = "utf-8", newline: str | None = None) -> str:
    """The whole text of ``path`` (``encoding``, ``newline`` as :func:`open` takes them);
    :class:`FormatError` in one line where it is missing, a folder or not UTF-8 text."""
    path = Path(path)
    try:
        with open(path, encoding=encoding, newline=newline) as f:
            return f.read()
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FormatError(f"{path}: is a folder, not a file") from None
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a UTF-8 text file") from None


def read_table(
    path: str | os.PathLike, columns: Sequence[Column], *, extra: bool = True, comments: bool = False
) -> Table:
    """Read the CSV ``path`` against ``columns`` (module docstring).

    ``extra``: other columns are allowed and ignored (a format any tool may write); False:
    an unknown column is refused. ``comments``: lines starting with ``#`` before the header
    are read as comments (:attr:`Table.comments`, without the ``#``). Raises :class:`FormatError`.
    """
    path = Path(path)
    required = ",".join(c.name for c in columns if c.required)
    text = read_text(path, encoding="utf-8-sig", newline="")  # -sig: a spreadsheet's BOM
    lines_of_text = text.splitlines(keepends=True)
    n_comments = 0
    if comments:
        while n_comments < len(lines_of_text) and lines_of_text[n_comments].startswith("#"):
            n_comments += 1
    comment_text = tuple(ln[1:].strip() for ln in lines_of_text[:n_comments])
    try:
        rows = list(csv.reader(io.StringIO("".join(lines_of_text[n_comments:]), newline="")))
    except csv.Error as e:
        raise FormatError(f"{path}: not a CSV file: {e}") from None
    if not rows:
        raise FormatError(f"{path}: empty file; expected a header {required}")
    header = [h.strip() for h in rows[0]]
    hl = 1 + n_comments  # the header's line
    seen: dict[str, int] = {}
    for i, h in enumerate(header):
        if h in seen:
            raise FormatError(f"{path}: line {hl}: {h}: the column appears twice; keep one")
        seen[h] = i
    index: dict[str, int] = {}
    known: set[str] = set()
    for c in columns:
        names = [n for n in (c.name, *c.aliases) if n in seen]
        known.update((c.name, *c.aliases))
        if len(names) > 1:
            raise FormatError(
                f"{path}: line {hl}: {names[1]}: an old name of {c.name}, given next to {names[0]}; keep one"
            )
        if names:
            index[c.name] = seen[names[0]]
        elif c.required:
            raise FormatError(f"{path}: line {hl}: missing column {c.name!r}; expected {required}")
    if not extra:
        unknown = [h for h in header if h not in known]
        if unknown:
            raise FormatError(
                f"{path}: line {hl}: {unknown[0]}: unknown column; the columns are "
                f"{','.join(c.name for c in columns)}"
            )
    values: dict[str, list] = {name: [] for name in index}
    lines: list[int] = []
    by_name = {c.name: c for c in columns}
    for n, row in enumerate(rows[1:], start=hl + 1):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise FormatError(f"{path}: line {n}: {len(row)} fields, the header has {len(header)}")
        for name, i in index.items():
            values[name].append(_parse(path, n, by_name[name], row[i].strip()))
        lines.append(n)
    return Table(path=path, values=values, lines=lines, comments=comment_text)


def format_repr(v: object) -> str:
    """A cell: floats with ``repr`` (exact round trip; ``nan`` for NaN), bools as 0/1, the
    rest with ``str``."""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else "nan"
    return str(v)


def format_g10(v: SupportsFloat | None) -> str:
    """A cell with 10 significant digits; empty for None or a non-finite number."""
    if v is None:
        return ""
    v = float(v)
    return f"{v:.10g}" if math.isfinite(v) else ""


def write_table(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[str]]) -> Path:
    """Write ``header`` and ``rows`` (cells already formatted as text) to ``path`` atomically
    (:func:`facadebench.scenes.io.atomic_write_csv`, which passes text cells through); returns
    the path."""
    return atomic_write_csv(path, header, rows)
