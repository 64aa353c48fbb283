"""``truth/targets.csv``: the true targets of an image set (written by ``render``, read by
``evaluate``).

Columns ``target_id,code,x_m,y_m,z_m,nx,ny,nz,dot_radius_m``: the id, its code, the object
coordinates of the dot centre (m), the unit normal of the target plane (object frame) and
the dot's radius (m). A scene with a ``[site]`` adds ``shadow,shadow_fraction,centre_shadowed``:
the target's shadow state from the sun and the site's caster (``lit``, ``partly`` or
``shadowed`` for its pattern disc of radius ``ring_outer * r``), the share of that disc in
shadow (0-1) and whether its dot centre is (``0`` / ``1``; :func:`scenes.site.target_shadows`);
the three come together or not at all. Floats are written with ``repr`` (exact round trip);
no other columns are allowed; a target twice is refused.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facadebench.scenes.site import SHADOW_STATES

from .table import Column, FormatError, format_repr, header_names, read_table, write_table

__all__ = ["COLUMNS", "Targets", "read_targets", "write_targets"]

_SPEC = (
    Column("target_id", "int"),
    Column("code", "int"),
    Column("x_m"),
    Column("y_m"),
    Column("z_m"),
    Column("nx"),
    Column("ny"),
    Column("nz"),
    Column("dot_radius_m", check="positive"),
    Column("shadow", "str", required=False),
    Column("shadow_fraction", required=False, check="nonneg"),
    Column("centre_shadowed", "flag", required=False),
)
#: Columns of targets.csv, in order (the last three only for a scene with a site).
COLUMNS = header_names(_SPEC)
_SHADOW_COLUMNS = ("shadow", "shadow_fraction", "centre_shadowed")


@dataclass(frozen=True, eq=False)
class Targets:
    """``target_id`` (n,) int64, ``code`` (n,) int64, ``xyz_m`` (n, 3) dot centres (m,
    object frame), ``normal`` (n, 3) unit normals, ``dot_radius_m`` (n,) m; for a site
    (else None): ``shadow`` (n,) str, ``shadow_fraction`` (n,) 0-1, ``centre_shadowed`` (n,) bool."""

    target_id: np.ndarray
    code: np.ndarray
    xyz_m: np.ndarray
    normal: np.ndarray
    dot_radius_m: np.ndarray
    shadow: np.ndarray | None = None
    shadow_fraction: np.ndarray | None = None
    centre_shadowed: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.target_id)


def read_targets(path: str | os.PathLike) -> Targets:
    """Read a targets file strictly (module docstring); :class:`FormatError`."""
    t = read_table(path, _SPEC, extra=False)
    v = t.values
    first: dict[int, int] = {}
    for tid, n in zip(v["target_id"], t.lines):
        if tid in first:
            raise FormatError(f"{t.path}: line {n}: target {tid} appears twice (first on line {first[tid]})")
        first[tid] = n
    have = [c for c in _SHADOW_COLUMNS if c in v]
    if have and len(have) != len(_SHADOW_COLUMNS):
        missing = next(c for c in _SHADOW_COLUMNS if c not in v)
        raise FormatError(f"{t.path}: column {missing} missing; the shadow columns come together")
    shadow = None
    if have:
        for state, n in zip(v["shadow"], t.lines):
            if state not in SHADOW_STATES:
                raise FormatError(
                    f"{t.path}: line {n}: shadow {state!r}: must be one of {', '.join(SHADOW_STATES)}"
                )
        for f, n in zip(v["shadow_fraction"], t.lines):
            if f > 1:
                raise FormatError(f"{t.path}: line {n}: shadow_fraction {f!r}: must lie in [0, 1]")
        shadow = np.array(v["shadow"], dtype=object).astype(str)
    return Targets(
        target_id=np.array(v["target_id"], np.int64),
        code=np.array(v["code"], np.int64),
        xyz_m=np.array([v["x_m"], v["y_m"], v["z_m"]], float).T.reshape(-1, 3),
        normal=np.array([v["nx"], v["ny"], v["nz"]], float).T.reshape(-1, 3),
        dot_radius_m=np.array(v["dot_radius_m"], float),
        shadow=shadow,
        shadow_fraction=np.array(v["shadow_fraction"], float) if have else None,
        centre_shadowed=np.array(v["centre_shadowed"], bool) if have else None,
    )


def write_targets(path: str | os.PathLike, targets: Targets) -> Path:
    """Write ``targets`` to ``path`` atomically."""
    t = targets
    with_shadow = t.shadow is not None
    rows = (
        [
            str(int(t.target_id[i])),
            str(int(t.code[i])),
            *(format_repr(float(x)) for x in (*t.xyz_m[i], *t.normal[i])),
            format_repr(float(t.dot_radius_m[i])),
            *(
                (
                    str(t.shadow[i]),
                    format_repr(float(t.shadow_fraction[i])),
                    str(int(bool(t.centre_shadowed[i]))),
                )
                if with_shadow
                else ()
            ),
        ]
        for i in range(len(t))
    )
    header = COLUMNS if with_shadow else tuple(c for c in COLUMNS if c not in _SHADOW_COLUMNS)
    return write_table(path, header, rows)
