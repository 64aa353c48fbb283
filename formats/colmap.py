"""COLMAP models, text and binary, through pycolmap (``pycolmap.Reconstruction``): written by
``render`` as the truth of an image set, read by ``evaluate`` for another tool's reconstruction.

COLMAP's own conventions hold: poses world-to-camera (``QW QX QY QZ TX TY TZ``), pixel
coordinates with the centre of the top-left pixel at (0.5, 0.5).  :func:`write_colmap_model`
writes ``cameras``, ``images``, ``points3D`` (and pycolmap's ``rigs``, ``frames``: one trivial
rig and frame per image) as ``.txt`` or ``.bin``; a :attr:`ColmapModel.comment` goes into
``cameras.txt``'s header (pycolmap writes none of its own) and ``README.txt``.
:func:`read_colmap_model` reads a folder of either kind (binary where both are there, as
COLMAP does); :func:`read_colmap_points` takes POINT3D_ID as the id.  Every file is replaced
atomically; a bad file raises :class:`FormatError` (one line naming it).
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facadebench.scenes.io import atomic_write_bytes, atomic_write_text

from .points import PointSet
from .table import FormatError

__all__ = [
    "ColmapModelCamera",
    "ColmapModelImage",
    "ColmapModel",
    "COLMAP_FILES",
    "COMMENT_PREFIX",
    "write_colmap_model",
    "read_colmap_model",
    "read_colmap_points",
    "colmap_model_folder",
]

#: the three files of a model (each ``.txt`` or ``.bin``)
COLMAP_FILES = ("cameras", "images", "points3D")
#: a comment must start with this (``cameras.txt``'s header line is ``# <comment>``)
COMMENT_PREFIX = "facadebench"


@dataclass(frozen=True)
class ColmapModelCamera:
    """One camera: ``model`` (COLMAP's name, e.g. ``FULL_OPENCV``), sensor size (px) and the
    model's ``params`` (COLMAP's order and pixel convention)."""

    camera_id: int
    model: str
    width_px: int
    height_px: int
    params: tuple[float, ...]


@dataclass(frozen=True, eq=False)
class ColmapModelImage:
    """One image: the world-to-camera pose ``qvec`` (4,) (w, x, y, z) and ``tvec`` (3,) m
    (OpenCV camera frame), the camera, the image file ``name``, and its 2-D points ``xy_px``
    (n, 2) with the 3-D point each observes ``point3d_id`` (n,) (-1: none)."""

    image_id: int
    qvec: np.ndarray
    tvec: np.ndarray
    camera_id: int
    name: str
    xy_px: np.ndarray
    point3d_id: np.ndarray


@dataclass(frozen=True, eq=False)
class ColmapModel:
    """A model: its cameras and images (only those with a pose), the 3-D points ``point_id``
    (P,), ``xyz_m`` (P, 3), ``rgb`` (P, 3) 0–255, ``error_px`` (P,) and ``tracks`` (P tuples of
    (image_id, point2d_index) pairs); ``comment``: one line (without ``#``) that the text
    export states in ``cameras.txt``'s header and ``README.txt`` (e.g. the camera's fit error)."""

    cameras: tuple[ColmapModelCamera, ...]
    images: tuple[ColmapModelImage, ...]
    point_id: np.ndarray
    xyz_m: np.ndarray
    rgb: np.ndarray
    error_px: np.ndarray
    tracks: tuple[tuple[tuple[int, int], ...], ...]
    comment: str = ""


def _reconstruction(model: ColmapModel):
    import pycolmap

    rec = pycolmap.Reconstruction()
    for c in model.cameras:
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(
                camera_id=int(c.camera_id),
                model=c.model,
                width=int(c.width_px),
                height=int(c.height_px),
                params=[float(v) for v in c.params],
            )
        )
    for im in model.images:
        pts = pycolmap.Point2DList(
            [
                pycolmap.Point2D(np.asarray(xy, float), int(pid) if pid >= 0 else pycolmap.INVALID_POINT3D_ID)
                for xy, pid in zip(im.xy_px, im.point3d_id)
            ]
        )
        image = pycolmap.Image(
            name=im.name, points2D=pts, camera_id=int(im.camera_id), image_id=int(im.image_id)
        )
        w, x, y, z = (float(v) for v in im.qvec)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d([x, y, z, w]), np.asarray(im.tvec, float))
        rec.add_image_with_trivial_frame(image, pose)
    n2d = {int(im.image_id): len(im.xy_px) for im in model.images}
    for k, pid in enumerate(model.point_id):
        for a, b in model.tracks[k]:
            if not 0 <= int(b) < n2d.get(int(a), 0):
                raise ValueError(
                    f"COLMAP model: point {int(pid)}: its track names point {int(b)} of image {int(a)}, "
                    "which the model's images do not have"
                )
        track = pycolmap.Track([pycolmap.TrackElement(int(a), int(b)) for a, b in model.tracks[k]])
        p = pycolmap.Point3D(
            xyz=np.asarray(model.xyz_m[k], float),
            color=np.asarray(model.rgb[k], np.uint8),
            error=float(model.error_px[k]),
            track=track,
        )
        rec.add_point3D_with_id(int(pid), p)
    return rec


def write_colmap_model(folder: str | os.PathLike, model: ColmapModel, *, binary: bool = False) -> list[Path]:
    """Write ``model`` into ``folder`` through pycolmap: ``cameras``, ``images``, ``points3D``,
    ``rigs``, ``frames`` as ``.txt`` (``binary``: ``.bin``), each file replaced atomically;
    with a :attr:`ColmapModel.comment` (starting with ``facadebench``) the text export's
    ``cameras.txt`` carries it as a header line ``# <comment>`` and ``README.txt`` states it
    (beside either kind).  Returns the paths written.  ValueError (one line) for a track that
    names an image or 2-D point the model does not have."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rec = _reconstruction(model)
    out = []
    with tempfile.TemporaryDirectory(prefix=".colmap.", dir=folder) as tmp:
        (rec.write_binary if binary else rec.write_text)(tmp)
        for f in sorted(Path(tmp).iterdir()):
            data = f.read_bytes()
            if f.name == "cameras.txt" and model.comment:
                lines = data.decode("utf-8").splitlines(keepends=True)
                n = next((i for i, ln in enumerate(lines) if not ln.startswith("#")), len(lines))
                lines.insert(n, f"# {model.comment}\n")
                data = "".join(lines).encode("utf-8")
            out.append(atomic_write_bytes(folder / f.name, data))
    if model.comment:
        out.append(atomic_write_text(folder / "README.txt", _readme(model.comment, binary=binary)))
    return out


def _readme(comment: str, *, binary: bool) -> str:
    kind = "binary (.bin)" if binary else "text (.txt)"
    return (
        f"COLMAP model, {kind}, written by facadebench through pycolmap.\n"
        "Poses world-to-camera (OpenCV camera frame), pixel centre of the top-left pixel at (0.5, 0.5), metres.\n"
        f"{comment}\n"
    )


def colmap_model_folder(path: str | os.PathLike) -> Path | None:
    """The model folder ``path`` names (the folder, or one of its ``cameras``/``images``/
    ``points3D`` ``.txt``/``.bin`` files), or None when it holds no complete COLMAP model."""
    p = Path(path)
    if p.is_file() and p.stem in COLMAP_FILES and p.suffix in (".txt", ".bin"):
        p = p.parent
    if not p.is_dir():
        return None
    for ext in (".bin", ".txt"):
        if all((p / f"{n}{ext}").is_file() for n in COLMAP_FILES):
            return p
    return None


def _read(folder: Path):
    import pycolmap

    where = colmap_model_folder(folder)
    if where is None:
        raise FormatError(
            f"{folder}: no COLMAP model (cameras, images, points3D as .txt or .bin); give the model's folder"
        )
    try:
        return where, pycolmap.Reconstruction(str(where))
    except Exception as e:  # pycolmap raises its own error types with a multi-line message
        first = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise FormatError(f"{where}: not a readable COLMAP model: {first}") from None


def _comment(folder: Path) -> str:
    """The comment of ``cameras.txt``'s header, else of ``README.txt`` (a binary model's)."""
    p = folder / "cameras.txt"
    if p.is_file():
        for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
            if not line.startswith("#"):
                break
            if line[1:].strip().startswith(COMMENT_PREFIX):
                return line[1:].strip()
    p = folder / "README.txt"
    if p.is_file():
        for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith(COMMENT_PREFIX):
                return line.strip()
    return ""


def _cam_from_world(image):
    pose = image.cam_from_world
    return pose() if callable(pose) else pose


def read_colmap_model(folder: str | os.PathLike) -> ColmapModel:
    """Read a model (text or binary; ``folder`` or one of its files) through pycolmap; the
    images without a pose are left out.  :class:`FormatError` (one line)."""
    where, rec = _read(Path(folder))
    cams = tuple(
        ColmapModelCamera(
            camera_id=int(cid),
            model=c.model.name,
            width_px=int(c.width),
            height_px=int(c.height),
            params=tuple(float(v) for v in c.params),
        )
        for cid, c in sorted(rec.cameras.items())
    )
    images = []
    for iid, im in sorted(rec.images.items()):
        if not im.has_pose:
            continue
        pose = _cam_from_world(im)
        x, y, z, w = (float(v) for v in pose.rotation.quat)
        pts = im.points2D
        images.append(
            ColmapModelImage(
                image_id=int(iid),
                qvec=np.array([w, x, y, z]),
                tvec=np.asarray(pose.translation, float).copy(),
                camera_id=int(im.camera_id),
                name=im.name,
                xy_px=np.array([p.xy for p in pts], float).reshape(-1, 2),
                point3d_id=np.array([int(p.point3D_id) if p.has_point3D() else -1 for p in pts], np.int64),
            )
        )
    items = sorted(rec.points3D.items())
    return ColmapModel(
        cameras=cams,
        images=tuple(images),
        point_id=np.array([int(i) for i, _ in items], np.int64),
        xyz_m=np.array([p.xyz for _, p in items], float).reshape(-1, 3),
        rgb=np.array([p.color for _, p in items], np.int64).reshape(-1, 3),
        error_px=np.array([p.error for _, p in items], float),
        tracks=tuple(
            tuple((int(e.image_id), int(e.point2D_idx)) for e in p.track.elements) for _, p in items
        ),
        comment=_comment(where),
    )


def read_colmap_points(path: str | os.PathLike) -> PointSet:
    """The 3-D points of a model (text or binary: its folder or one of its files) as a
    :class:`PointSet` (POINT3D_ID as the id, no σ); :class:`FormatError` (one line)."""
    where, rec = _read(Path(path))
    items = sorted(rec.points3D.items())
    return PointSet(
        ids=np.array([int(i) for i, _ in items], np.int64),
        xyz_m=np.array([p.xyz for _, p in items], float).reshape(-1, 3),
        source=str(where),
    )
