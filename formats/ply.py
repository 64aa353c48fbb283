"""PLY point cloud of the targets (written by ``render`` as ``export/targets.ply``).

One ``vertex`` element, a vertex per target: ``x``, ``y``, ``z`` (double, m, the object frame of
docs/conventions.md), ``nx``, ``ny``, ``nz`` (double, the target plane's unit normal) and
``target_id`` (int), written with numpy as ``binary_little_endian 1.0`` (default) or
``ascii 1.0``; a ``comment`` header line names the frame and units.  Open3D, CloudCompare,
MeshLab and plyfile read it (the extra ``target_id`` property is a scalar field there).

:func:`read_ply` is the one reader (no PLY library is installed): the header's ``format``
(``ascii`` | ``binary_little_endian``), the ``vertex`` element with scalar properties of the
PLY types (``char`` … ``double`` and their ``int8`` … ``float64`` names); a list property, a
big-endian file or another element is refused.  Files are replaced atomically.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facadebench.scenes.io import atomic_write_bytes

from .table import FormatError

__all__ = ["TargetCloud", "write_ply", "read_ply"]

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_PROPS = (("x", "double"), ("y", "double"), ("z", "double"), ("nx", "double"), ("ny", "double"),
          ("nz", "double"), ("target_id", "int"))  # fmt: skip
COMMENT = "facadebench targets: object frame (docs/conventions.md), metres; unit normals; target_id"


@dataclass(frozen=True, eq=False)
class TargetCloud:
    """Targets as points: ``target_id`` (n,) int64, ``xyz_m`` (n, 3) m (object frame),
    ``normal`` (n, 3) unit normals."""

    target_id: np.ndarray
    xyz_m: np.ndarray
    normal: np.ndarray


def write_ply(path: str | os.PathLike, cloud: TargetCloud, *, binary: bool = True) -> Path:
    """Write ``cloud`` as PLY (module docstring), binary little-endian or ASCII, atomically."""
    n = len(cloud.target_id)
    fmt = "binary_little_endian" if binary else "ascii"
    head = ["ply", f"format {fmt} 1.0", f"comment {COMMENT}", f"element vertex {n}"]
    head += [f"property {t} {name}" for name, t in _PROPS] + ["end_header"]
    data = np.empty(n, dtype=[(name, "<" + _TYPES[t]) for name, t in _PROPS])
    xyz, nrm = np.asarray(cloud.xyz_m, float).reshape(-1, 3), np.asarray(cloud.normal, float).reshape(-1, 3)
    for k, name in enumerate(("x", "y", "z")):
        data[name] = xyz[:, k]
        data["n" + name] = nrm[:, k]
    data["target_id"] = np.asarray(cloud.target_id, np.int64)
    header = ("\n".join(head) + "\n").encode("ascii")
    if binary:
        body = data.tobytes()
    else:
        body = "".join(
            " ".join([*(repr(float(r[name])) for name, _ in _PROPS[:-1]), str(int(r["target_id"]))]) + "\n"
            for r in data
        ).encode("ascii")
    return atomic_write_bytes(path, header + body)


def read_ply(path: str | os.PathLike) -> TargetCloud:
    """Read a PLY of targets (module docstring) strictly; :class:`FormatError` naming the file
    and the header line or property."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FormatError(f"{path}: is a folder, not a file") from None
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise FormatError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    body = raw[end + len(b"end_header\n") :]
    fmt, n, props, element = None, None, [], None
    for i, line in enumerate(lines[1:], start=2):
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "format":
            if len(w) != 3 or w[1] not in ("ascii", "binary_little_endian"):
                raise FormatError(f"{path}: header line {i}: format: {' '.join(w[1:])!r}; read are ascii and "
                                  "binary_little_endian 1.0")  # fmt: skip
            fmt = w[1]
        elif w[0] == "element":
            if len(w) != 3 or w[1] != "vertex" or element is not None:
                raise FormatError(f"{path}: header line {i}: element: only one 'vertex' element is read")
            element = w[1]
            try:
                n = int(w[2])
            except ValueError:
                raise FormatError(f"{path}: header line {i}: element vertex: not a count: {w[2]!r}") from None
        elif w[0] == "property":
            if len(w) != 3 or w[1] not in _TYPES:
                raise FormatError(f"{path}: header line {i}: property: {' '.join(w[1:])!r} is not a scalar "
                                  "property of a PLY type")  # fmt: skip
            props.append((w[2], w[1]))
        else:
            raise FormatError(f"{path}: header line {i}: unknown keyword {w[0]!r}")
    if fmt is None or n is None:
        raise FormatError(f"{path}: header: needs a 'format' and an 'element vertex' line")
    names = [p for p, _ in props]
    for need in ("x", "y", "z", "nx", "ny", "nz", "target_id"):
        if need not in names:
            raise FormatError(f"{path}: property {need}: missing from the vertex element")
    dtype = np.dtype([(name, "<" + _TYPES[t]) for name, t in props])
    if fmt == "binary_little_endian":
        if len(body) != n * dtype.itemsize:
            raise FormatError(f"{path}: vertex data: {len(body)} bytes for {n} vertices of {dtype.itemsize}")
        data = np.frombuffer(body, dtype=dtype, count=n)
    else:
        rows = body.decode("ascii", errors="replace").split("\n")
        rows = [r for r in rows if r.strip()]
        if len(rows) != n:
            raise FormatError(f"{path}: vertex data: {len(rows)} rows for {n} vertices")
        data = np.empty(n, dtype=dtype)
        for k, r in enumerate(rows):
            v = r.split()
            if len(v) != len(props):
                raise FormatError(f"{path}: vertex {k}: {len(v)} values for {len(props)} properties")
            for (name, t), s in zip(props, v):
                try:
                    data[name][k] = float(s) if _TYPES[t][0] == "f" else int(s)
                except ValueError:
                    raise FormatError(f"{path}: vertex {k}: {name}: not a number: {s!r}") from None
    xyz = np.stack([data[c].astype(float) for c in ("x", "y", "z")], -1).reshape(-1, 3)
    nrm = np.stack([data[c].astype(float) for c in ("nx", "ny", "nz")], -1).reshape(-1, 3)
    if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(nrm))):
        raise FormatError(f"{path}: vertex data: coordinates and normals must be finite")
    return TargetCloud(target_id=data["target_id"].astype(np.int64), xyz_m=xyz, normal=nrm)
