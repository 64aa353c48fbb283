"""Named arrays (``.npz``): the distortion study's ``detail.npz`` (what a fit's figures draw)
and ``working_grid.npz`` (the truth's images of the projection-difference grid at the working
distance, a cache); docs/distortion.md.

:func:`write_arrays` writes a NumPy ``.npz`` archive atomically (a reader sees the old file or
the new one, never half of one); :func:`read_arrays` reads it back, every array loaded,
refusing (:class:`FormatError`, one line naming the file and the fix) a file that is not such
an archive (truncated, another format) or lacks a named array.
"""

from __future__ import annotations

import io
import os
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .table import FormatError

__all__ = ["read_arrays", "write_arrays"]


def write_arrays(
    path: str | os.PathLike, arrays: Mapping[str, ArrayLike], *, compressed: bool = False
) -> Path:
    """Write ``arrays`` (``{name: array}``; numbers and strings become 0-d arrays) to ``path``
    as a ``.npz`` archive, atomically (``compressed``: zlib-compressed, as
    ``np.savez_compressed``); returns the path."""
    from facadebench.scenes.io import atomic_write_bytes

    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(Path(path), buf.getvalue())


def read_arrays(path: str | os.PathLike, *, names: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` archive at ``path`` (``{name: array}``, every one loaded; no
    pickled objects).  ``names``: arrays that must be there.  ``OSError`` when the file cannot
    be opened (missing: a caller's cache miss); :class:`FormatError` when it is not such an
    archive or lacks one of ``names``."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, ValueError) as e:
        raise FormatError(
            f"{p}: not a readable .npz archive ({type(e).__name__}: {e}); delete it and rerun to write it again"
        ) from None
    missing = [n for n in names if n not in out]
    if missing:
        raise FormatError(
            f"{p}: no array {missing[0]!r} (it holds {', '.join(out) or 'none'}); delete it and rerun to write it again"
        )
    return out
