"""Image observations: detect targets in images and folders, and write ``observations.csv``.

The file's format (columns, units, reading and writing) is owned by
:mod:`facadebench.formats.observations`; :class:`Observation` and :func:`write_observations`
are re-exported here. Ring targets' ``sigma_px`` is the calibrated model of
:mod:`detect.sigma` (fitted against rendered truth), markers' an empirical value per
refinement method.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from facadebench.formats.manifest import check_image_set, write_observation_inputs
from facadebench.formats.observations import COLUMNS, Observation, write_observations

from .aruco import detect_markers, is_marker_family
from .ring import RingConfig, detect_rings
from .sigma import calibrated_axis_sigma_px

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor

__all__ = [
    "Observation",
    "COLUMNS",
    "IMAGE_EXTENSIONS",
    "ImageReadError",
    "NothingDetectedError",
    "image_set_family",
    "read_image",
    "detect_image",
    "detect_folder",
    "write_observations",
    "list_images",
    "check_image_size",
    "nominal_focal_px",
]

#: File name extensions :func:`detect_folder` reads (case-insensitive).
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".webp")


class ImageReadError(Exception):
    """A file could not be read as an image; the message names the file."""


class NothingDetectedError(ValueError):
    """A folder without images, or whose images hold no target of the family; one line."""


def image_set_family(folder: str | os.PathLike) -> str:
    """The target family of an image set: its ``scene.toml``'s ``targets.family``; ``ring12``
    for a folder without a scene file.  A broken scene file raises its
    :class:`~facadebench.scenes.loader.SceneError`."""
    scene_file = Path(folder) / "scene.toml"
    if not scene_file.is_file():
        return "ring12"
    from facadebench.scenes.scene import load_scene

    return load_scene(str(scene_file)).targets.family


def _check_found(folder: Path, files: list, rows: list, family: str) -> None:
    if not files:
        raise NothingDetectedError(
            f"{folder}: no images ({', '.join(IMAGE_EXTENSIONS)}) here or in {folder / 'images'}; "
            "give an image set or a folder of images"
        )
    if not rows:
        raise NothingDetectedError(
            f"{folder}: no {family} target found in {len(files)} images; check the family "
            "(--family) and that the targets are large enough in the images (a larger --scale)"
        )


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a 2-D float32 grey image normalised to [0, 1].

    8- and 16-bit, grey or colour (BGR / BGRA: converted to grey), PNG / TIFF / JPEG and
    whatever else OpenCV reads; float TIFFs are taken as they are.  Raises
    :class:`ImageReadError` (one line, naming the file) for a missing, empty or unreadable
    file or one with an unsupported layout.
    """
    p = Path(path)
    if not p.is_file():
        raise ImageReadError(f"{p}: no such file")
    if p.stat().st_size == 0:
        raise ImageReadError(f"{p}: empty file, not an image")
    data = np.fromfile(str(p), dtype=np.uint8)
    with _c_stderr_captured() as said:
        try:
            im = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        except cv2.error as e:  # pragma: no cover - OpenCV raises for some corrupt files
            raise ImageReadError(f"{p}: not a readable image ({str(e).strip().splitlines()[-1]})") from None
    if im is None:
        why = "; ".join(said) or "unknown format or corrupt data"
        raise ImageReadError(f"{p}: not a readable image ({why})")
    return _normalise(im, p)


@contextlib.contextmanager
def _c_stderr_captured():
    """Capture what C libraries write to file descriptor 2 meanwhile (libpng's "libpng error:
    ..." on a truncated PNG) into the yielded list of lines, instead of the terminal."""
    said: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (an embedding application): nothing to do
        yield said
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            said.extend(ln.strip() for ln in tmp.read().decode("utf-8", "replace").splitlines() if ln.strip())


def _normalise(im: np.ndarray, name) -> np.ndarray:
    if im.ndim == 3:
        if im.shape[2] == 1:
            im = im[:, :, 0]
        elif im.shape[2] == 3:
            im = (
                cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
                if im.dtype != np.float64
                else im.astype(np.float32) @ np.array([0.114, 0.587, 0.299], np.float32)
            )
        elif im.shape[2] == 4:
            im = (
                cv2.cvtColor(im, cv2.COLOR_BGRA2GRAY)
                if im.dtype != np.float64
                else im[:, :, :3].astype(np.float32) @ np.array([0.114, 0.587, 0.299], np.float32)
            )
        else:
            raise ImageReadError(f"{name}: unsupported image with {im.shape[2]} channels")
    if im.ndim != 2:
        raise ImageReadError(f"{name}: unsupported image shape {im.shape}")
    if im.dtype == np.uint8:
        return im.astype(np.float32) / 255.0
    if im.dtype == np.uint16:
        return im.astype(np.float32) / 65535.0
    if im.dtype in (np.int8, np.int16, np.int32):
        info = np.iinfo(im.dtype)
        return (im.astype(np.float32) - info.min) / float(info.max - info.min)
    if im.dtype in (np.float16, np.float32, np.float64):
        out = im.astype(np.float32)
        return np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    raise ImageReadError(f"{name}: unsupported pixel type {im.dtype}")


def _as_grey(image: np.ndarray) -> np.ndarray:
    im = np.asarray(image)
    if im.ndim == 3 or im.dtype in (np.uint8, np.uint16):
        return _normalise(im, "image")
    if im.ndim != 2:
        raise ValueError(f"an image must be 2-D (grey) or 3-D (colour), got shape {im.shape}")
    return im.astype(np.float32)


def detect_image(
    image: np.ndarray,
    *,
    family: str = "ring12",
    name: str = "",
    config: RingConfig | None = None,
    lens: LensModel | None = None,
    sensor: Sensor | None = None,
    K: np.ndarray | None = None,
    normals: dict[int, np.ndarray] | None = None,
    pencil: bool = False,
    refinement: str = "subpix",
    focal_px: float | None = None,
) -> list[Observation]:
    """Detect and identify the targets of ``family`` in one image; rows sorted by target id.

    ``image``: a 2-D grey array (any numeric type) or a colour array (BGR, as OpenCV reads
    it).  ``family``: a ring family (``"ring12"``, ``"ring14"``) or a marker family
    (``"aruco:DICT_4X4_50"``, ``"apriltag:36h11"``, see :mod:`detect.aruco`).  Ring options
    (see :func:`detect.ring.detect_rings`): ``lens`` + ``sensor`` correct the distortion bias,
    ``normals`` (target id -> plane normal in the camera frame) with ``K`` or a lens the
    eccentricity bias, ``pencil`` the eccentricity without a pose.  ``refinement``: the
    marker corner refinement.  ``name`` fills the ``image`` column.  A ring target's
    ``sigma_minor_px``, ``sigma_major_px`` are :func:`detect.sigma.calibrated_axis_sigma_px`
    (``sigma_px`` their RMS, :func:`detect.sigma.calibrated_sigma_px`) with the focal length (px) from
    ``lens`` + ``sensor``, else ``K``, else ``focal_px`` (what :func:`detect_folder` reads from
    an image set's ``camera_nominal.json``), else the model's guess from the image width.
    """
    grey = _as_grey(image)
    rows: list[Observation] = []
    if is_marker_family(family):
        for m in detect_markers(grey, family, refinement=refinement):
            rows.append(
                Observation(
                    name,
                    m.target_id,
                    m.col_px,
                    m.row_px,
                    m.sigma_px,
                    m.a_px,
                    m.b_px,
                    m.angle_deg,
                    m.contrast,
                    m.quality,
                )
            )
        return rows
    dets = detect_rings(grey, family, config, lens=lens, sensor=sensor, K=K, normals=normals, pencil=pencil)
    # sigma_px: the calibrated model of detect.sigma, not the conic fit's own (issue 16)
    if lens is not None and sensor is not None:
        focal_px = lens.focal_px(sensor)
    elif K is not None:
        focal_px = float(np.asarray(K, float)[0, 0])
    axis_sigma = calibrated_axis_sigma_px(dets, image_width_px=grey.shape[1], focal_px=focal_px)
    for d, (s_minor, s_major) in zip(dets, axis_sigma):
        rows.append(
            Observation(
                name,
                d.target_id,
                d.col_px,
                d.row_px,
                float(np.sqrt(0.5 * (s_minor**2 + s_major**2))),
                d.a_px,
                d.b_px,
                d.angle_deg,
                d.contrast,
                d.quality,
                float(s_minor),
                float(s_major),
            )
        )
    return rows


def nominal_focal_px(folder: str | os.PathLike, *, image: str | None = None) -> tuple[float, int] | None:
    """``(focal length (px), image width (px))`` of an image set's ``camera_nominal.json``
    (:func:`formats.cameras.read_camera_set`): of the camera body that took ``image`` (a set
    of several bodies), else of its first camera; None where the folder has no such file. A
    file that does not read raises its one-line ``ValueError``."""
    from facadebench.formats.cameras import read_camera_set

    path = Path(folder) / "camera_nominal.json"
    if not path.is_file():
        return None
    cams = read_camera_set(path)
    cam = cams.cameras[cams.camera_of(image)] if image is not None else next(iter(cams.cameras.values()))
    return float(cam.lens.focal_px(cam.sensor)), int(cam.sensor.width_px)


def _nominal_focal_by_image(folder: Path, images: list[str]) -> dict[str, tuple[float, int] | None]:
    """:func:`nominal_focal_px` of every image, the camera file read once."""
    from facadebench.formats.cameras import read_camera_set

    path = folder / "camera_nominal.json"
    if not path.is_file():
        return dict.fromkeys(images)
    cams = read_camera_set(path)
    by_id = {c: (float(v.lens.focal_px(v.sensor)), int(v.sensor.width_px)) for c, v in cams.cameras.items()}
    return {n: by_id[cams.camera_of(n)] for n in images}


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files of a folder (``folder/images/`` for an image set), sorted by name."""
    f = Path(folder)
    src = f / "images" if (f / "images").is_dir() else f
    return sorted(p for p in src.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def check_image_size(path: str | os.PathLike, image: np.ndarray, sensor: Sensor) -> None:
    """Refuse an image whose size is not the camera's (``sensor``: width_px x height_px): its
    pixel coordinates would be adjusted against the wrong format. ``image``: (H, W) array."""
    h, w = image.shape[:2]
    if (w, h) != (int(sensor.width_px), int(sensor.height_px)):
        raise ImageReadError(
            f"{path}: the image is {w} x {h} px but the camera is {sensor.width_px} x {sensor.height_px} px; "
            "give the camera file of these images (or the images of this camera)"
        )


def _checked_files(folder: Path, files: list[Path], accept_changed: bool) -> None:
    """An image set's images against its manifest (:func:`formats.manifest.check_image_set`)."""
    rels = [p.relative_to(folder).as_posix() for p in files if p.is_relative_to(folder)]
    check_image_set(folder, rels, accept_changed=accept_changed)


def detect_folder(
    path: str | os.PathLike,
    *,
    family: str | None = None,
    progress: bool = True,
    output: str | os.PathLike | None = None,
    skip_unreadable: bool = False,
    accept_changed: bool = False,
    **options: Any,
) -> Path:
    """Detect the targets in every image of a folder and write ``observations.csv``.

    ``path``: an image set (``path/images/*.png``, see docs/formats.md) or any folder of
    images (PNG, TIFF, JPEG, ...).  ``family``: default the image set's
    (:func:`image_set_family`).  Writes ``path/observations.csv`` (or ``output``)
    atomically and returns its path; a folder without images, or where no target is found,
    raises :class:`NothingDetectedError` and writes nothing.  ``progress``: a rich progress bar on the terminal.
    An unreadable file raises :class:`ImageReadError` naming it (``skip_unreadable``: skip
    it and go on).  ``options`` pass to :func:`detect_image` (``config``, ``lens``,
    ``sensor``, ``refinement``, ...); with a ``sensor``, an image of another size is refused.
    Without ``lens``, ``sensor`` or ``K``, an image set's ``camera_nominal.json`` gives the
    focal length of the ring targets' ``sigma_px`` (:func:`nominal_focal_px`; it corrects no
    centre); a bare folder of images gets the model's guess from the image width.

    In an image set, every image is first checked against ``manifest.json`` and a changed
    one refused (:class:`formats.manifest.ChangedFileError`, one line) unless
    ``accept_changed``. Beside the observations goes their inputs record
    (``observations.inputs.json``: each image's SHA-256 and size, docs/formats.md).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ImageReadError(f"{folder}: not a folder")
    files = list_images(folder)
    _checked_files(folder, files, accept_changed)
    family = family or image_set_family(folder)
    nominal: dict[str, tuple[float, int] | None] | None = None  # by image (each its camera body's)
    if not any(options.get(k) is not None for k in ("lens", "sensor", "K", "focal_px")):
        nominal = _nominal_focal_by_image(folder, [p.stem for p in files])
    rows: list[Observation] = []
    measured: dict[str, tuple] = {}

    def run(advance=None):
        for p in files:
            try:
                img = read_image(p)
            except ImageReadError:
                if not skip_unreadable:
                    raise
                if advance:
                    advance()
                continue
            if options.get("sensor") is not None:
                check_image_size(p, img, options["sensor"])
            measured[p.stem] = (p, img.shape[1], img.shape[0])
            if nominal is not None and nominal[p.stem] is not None:  # its camera's, at this image's width
                f_px, width_px = nominal[p.stem]
                options["focal_px"] = f_px * img.shape[1] / width_px
            rows.extend(detect_image(img, family=family, name=p.stem, **options))
            if advance:
                advance()

    if progress and files:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn("detect"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), transient=False
        ) as bar:
            task = bar.add_task("detect", total=len(files))
            run(lambda: bar.advance(task))
    else:
        run()
    _check_found(folder, files, rows, family)
    out = Path(output) if output is not None else folder / "observations.csv"
    write_observations(out, rows)
    write_observation_inputs(out, measured)
    return out
