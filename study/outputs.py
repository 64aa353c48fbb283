"""Output paths checked before a command starts.

Every verb that writes (``render``, ``detect``, ``adjust``, ``study``, ``targets``) checks its
output path first with :func:`check_output`: a folder that is a file, a file that is a folder,
a path under a file, or a folder that cannot be written is refused before anything is made,
with an :class:`OutputError` of one line naming the path, the option and the fix.
:func:`facadebench.scenes.io.os_error_message` words an ``OSError`` that still happens later (a
disk that turns read-only, a permission changed meanwhile) the same way, for the CLI's last resort.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["OutputError", "check_output"]


class OutputError(ValueError):
    """An output path that cannot be written; ``str(e)`` is ``path: option: what is wrong; fix``."""


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output(path: str | os.PathLike, *, option: str, folder: bool) -> Path:
    """Refuse an output ``path`` (a folder when ``folder``, else a file) that cannot be
    written, before anything is made; returns it as a :class:`~pathlib.Path`.

    ``option`` names where the path came from (``-o``, ``DIR``) in the message.
    """
    path = Path(path)
    if path.exists():
        if folder and not path.is_dir():
            raise OutputError(f"{path}: {option}: exists and is a file, not a folder; choose a folder")
        if not folder and path.is_dir():
            raise OutputError(f"{path}: {option}: is a folder; give the path of a file")
    base = _first_existing(path if folder else path.parent)  # the folder that will hold it
    if not base.is_dir():
        raise OutputError(
            f"{path}: {option}: {base} is a file, so no folder can be made under it; choose another path"
        )
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(
            f"{path}: {option}: the folder {base} is read-only; make it writable or "
            f"choose another path with -o"
        )
    return path
