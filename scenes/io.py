"""Atomic file writes and content hashes, shared by every stage.

A write goes to a temporary file in the destination folder, is flushed to disk, and replaces
the destination with ``os.replace``: a reader sees the old file or the new one, never half
of one, and an interrupted write leaves no file a later stage could take for finished.
:func:`os_error_message` words an ``OSError`` of a write (a full disk, a permission refused)
as one line naming the file and the fix.
"""

from __future__ import annotations

import csv
import errno
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_write_csv",
    "sha256_file",
    "os_error_message",
]


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (parent folders are created). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def atomic_write_csv(path: str | os.PathLike, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> Path:
    """Write a CSV with a header row; floats are written with ``repr`` (round-trip exact)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([repr(float(v)) if isinstance(v, float) else v for v in row])
    return atomic_write_text(path, buf.getvalue())


def read_json(path: str | os.PathLike, *, error: type[Exception] = ValueError) -> Any:
    """The parsed JSON of a file; ``error`` (one line naming the file) when it is missing,
    unreadable or not JSON. What the document must hold is the caller's to check."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise error(f"{p}: not valid JSON: {str(e).splitlines()[0]}") from None


def sha256_file(path: str | os.PathLike, *, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def os_error_message(e: OSError, *, path: str | os.PathLike | None = None) -> str:
    """One line ``file: what is wrong; fix`` for an ``OSError`` (no traceback), the one wording
    of every verb: the CLI's last resort and the render's writes. ``path``: the file being
    written, named instead of ``e.filename`` (an atomic write's temporary file)."""
    name = str(path) if path is not None else (e.filename if e.filename is not None else "")
    what = e.strerror or str(e)
    fix = {
        errno.EACCES: "make it writable or choose another output path (-o)",
        errno.EPERM: "make it writable or choose another output path (-o)",
        errno.EROFS: "the file system is read-only; choose another output path (-o)",
        errno.ENOTDIR: "a part of the path is a file, not a folder; choose another path",
        errno.EEXIST: "it exists and is a file; choose a folder",
        errno.EISDIR: "it is a folder; give a file name",
        errno.ENOSPC: "the disk is full; free space and rerun",
        errno.EDQUOT: "the disk quota is used up; free space and rerun",
        errno.ENOENT: "check the path",
    }.get(e.errno, "check the path and its permissions")
    return f"{name}: {what}; {fix}" if name else f"{what}; {fix}"
