"""PNG figures: the one writer of every plot the pipeline makes (matplotlib, headless).

:func:`pyplot` gives matplotlib's pyplot on the non-interactive ``Agg`` backend;
:func:`png_bytes` renders a figure to PNG bytes at the project's resolution and closes it;
:func:`write_figure` writes them atomically.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from types import ModuleType
from typing import Any

from facadebench.scenes.io import atomic_write_bytes

__all__ = ["DPI", "png_bytes", "pyplot", "write_figure"]

#: Resolution of every figure, dots per inch.
DPI = 110


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the ``Agg`` backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig: Any, *, tight: bool = True) -> bytes:
    """The PNG of a matplotlib figure at :data:`DPI` (``tight``: cropped to its content); the
    figure is closed."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight" if tight else None)
    finally:
        pyplot().close(fig)
    return buf.getvalue()


def write_figure(fig: Any, path: str | os.PathLike, *, tight: bool = True) -> Path:
    """Write a figure as a PNG to ``path`` atomically (parent folders created); returns it."""
    return atomic_write_bytes(Path(path), png_bytes(fig, tight=tight))
