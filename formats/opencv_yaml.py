"""OpenCV camera files: ``cv::FileStorage`` YAML with ``camera_matrix`` and
``distortion_coefficients`` (written by ``render`` as ``export/opencv_camera.yml``, by
``facadebench external opencv``; read by ``evaluate``).

The file is written by ``cv2.FileStorage`` itself, so OpenCV reads it (``fs.getNode(
"camera_matrix").mat()``).  Keys: ``model`` (``opencv``: the pinhole model of
``cv2.projectPoints``, 4, 5, 8 or 12 ``distortion_coefficients`` in OpenCV's order k1 k2 p1 p2
[k3 [k4 k5 k6 [s1 s2 s3 s4]]]; ``opencv_fisheye``: ``cv2.fisheye``, 4 coefficients k1..k4),
``fisheye_model`` (0 | 1, as OpenCV's calibration sample writes it), ``image_width``,
``image_height`` (px), ``camera_matrix`` (3 x 3, px), ``distortion_coefficients`` (n x 1),
``pixel_centre_convention`` (``integer``: OpenCV's, the top-left pixel's centre at (0, 0); our
pixel coordinates are OpenCV's + 0.5, docs/conventions.md), and facadebench's ``pixel_pitch_mm``
(optional on reading: a file of another tool has none, the reader then takes it as an
argument), ``exact`` (0 | 1) and ``max_error_px`` (the largest image difference of this camera
from the lens it stands for: 0 when exact, else the fit's error over the image; also in the
comment).  Other keys (OpenCV's sample writes ``avg_reprojection_error`` and more) are ignored.
The reader returns a registered lens model (``opencv`` / ``opencv_fisheye``) and its sensor.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facadebench.camera import (
    LENS_MODELS,
    ColmapCamera,
    LensModel,
    OpenCVLayout,
    Sensor,
    lens_from_colmap_camera,
    lens_from_dict,
)
from facadebench.scenes.io import atomic_write_text

from .table import FormatError

__all__ = [
    "opencv_models",
    "OpenCVCameraFile",
    "opencv_camera_of",
    "read_opencv_yaml",
    "write_opencv_yaml",
]

CONVENTION = "integer"


@dataclass(frozen=True)
class OpenCVCameraFile:
    """One OpenCV camera: ``lens`` (an ``opencv`` or ``opencv_fisheye`` lens model; its
    ``cx_px``, ``cy_px`` are in OpenCV's pixel convention), ``sensor``; ``exact`` and
    ``max_error_px`` (px) say how well it follows the lens it stands for, ``comment`` why
    (one line, may be empty)."""

    lens: LensModel
    sensor: Sensor
    exact: bool = True
    max_error_px: float = 0.0
    comment: str = ""


def opencv_models() -> dict[str, OpenCVLayout]:
    """The registered lens models an OpenCV camera file holds, by name, with their layout
    (:attr:`facadebench.camera.LensModel.opencv_layout`)."""
    return {n: m.opencv_layout for n, m in LENS_MODELS.items() if m.opencv_layout is not None}


def _model_of(lens: LensModel) -> str:
    name = type(lens).name
    if type(lens).opencv_layout is None:
        raise ValueError(
            f"lens model {name!r}: an OpenCV camera file holds {' or '.join(opencv_models())}; "
            "convert the lens first (opencv_camera_of)"
        )
    return name


def opencv_camera_of(
    lens: LensModel, sensor: Sensor, *, colmap: ColmapCamera | None = None, note: str = ""
) -> OpenCVCameraFile:
    """The OpenCV camera of ``lens`` on ``sensor``: the lens itself when its model is one of
    :func:`opencv_models` (exact, thin prism included); a lens with an exact ``to_opencv(sensor)``
    conversion (``metashape`` without B2, K4, P3, P4); else the COLMAP fit ``colmap`` (the
    lens model's ``colmap_camera``, computed when None: the same camera as the image set's
    COLMAP model, FULL_OPENCV or OPENCV_FISHEYE), not exact, its maximum error over the image
    recorded.  ``note``: the comment of a fitted camera (default: what was fitted)."""
    if type(lens).opencv_layout is not None:
        return OpenCVCameraFile(lens=lens, sensor=sensor, comment="exact")
    convert = getattr(lens, "to_opencv", None)
    if convert is not None:
        try:
            return OpenCVCameraFile(
                lens=convert(sensor), sensor=sensor, comment=f"exact conversion of the {lens.name} lens"
            )
        except ValueError:
            pass  # a term OpenCV lacks: fitted below
    cc = colmap if colmap is not None else lens.colmap_camera(sensor)
    cv = lens_from_colmap_camera(cc.model, cc.params)
    exact = bool(cc.exact)
    text = note or (
        "exact" if exact else f"{cc.model} fitted to the {lens.name} lens, max error {cc.max_error_px:.4f} px"
    )
    return OpenCVCameraFile(
        lens=cv, sensor=sensor, exact=exact, max_error_px=float(cc.max_error_px), comment=text
    )


def _distortion(lens: LensModel) -> np.ndarray:
    layout = type(lens).opencv_layout
    d = lens.to_dict()
    terms = np.array([float(d[n]) for n in layout.terms])
    nonzero = np.flatnonzero(terms)
    last = int(nonzero[-1]) + 1 if len(nonzero) else 0
    return terms[: next(k for k in layout.written_lengths if k >= last)]


def write_opencv_yaml(path: str | os.PathLike, camera: OpenCVCameraFile) -> Path:
    """Write ``camera`` (module docstring) with ``cv2.FileStorage``, atomically."""
    import cv2

    model = _model_of(camera.lens)
    d = camera.lens.to_dict()
    K = np.array([[d["fx_px"], 0.0, d["cx_px"]], [0.0, d["fy_px"], d["cy_px"]], [0.0, 0.0, 1.0]])
    dist = _distortion(camera.lens).reshape(-1, 1)
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.writeComment(f"facadebench camera, lens model {model}: {camera.comment or 'exact'}")
    fs.writeComment("pixel centres at integer coordinates (OpenCV); facadebench pixel = OpenCV pixel + 0.5")
    fs.write("model", model)
    fs.write("fisheye_model", int(type(camera.lens).opencv_layout.fisheye))
    fs.write("image_width", int(camera.sensor.width_px))
    fs.write("image_height", int(camera.sensor.height_px))
    fs.write("pixel_pitch_mm", float(camera.sensor.pixel_pitch_mm))
    fs.write("pixel_centre_convention", CONVENTION)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.write("exact", int(bool(camera.exact)))
    fs.write("max_error_px", float(camera.max_error_px))
    return atomic_write_text(path, fs.releaseAndGetString())


def read_opencv_yaml(path: str | os.PathLike, *, pixel_pitch_mm: float | None = None) -> OpenCVCameraFile:
    """Read an OpenCV camera file strictly (module docstring); :class:`FormatError` naming the
    file and the key.  ``pixel_pitch_mm``: the sensor's pitch where the file has none (a file
    of another tool); a file's own pitch wins."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: no such file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "unreadable"
        raise FormatError(f"{path}: not an OpenCV FileStorage file ({msg})") from None
    try:
        if not fs.isOpened():
            raise FormatError(f"{path}: not an OpenCV FileStorage file")
        K = _mat(fs, path, "camera_matrix")
        if K.shape != (3, 3):
            raise FormatError(f"{path}: camera_matrix: must be 3 x 3, got {K.shape[0]} x {K.shape[1]}")
        dist = _mat(fs, path, "distortion_coefficients").reshape(-1)
        models = opencv_models()
        model = _string(fs, "model")
        if model is None:  # a file of another tool: OpenCV's calibration sample's flag
            fisheye = _number(fs, path, "fisheye_model") == 1
            model = next(n for n, lay in models.items() if lay.fisheye == fisheye)
        if model not in models:
            raise FormatError(f"{path}: model: {model!r} is not one of {', '.join(models)}")
        layout = models[model]
        if len(dist) not in layout.lengths:
            raise FormatError(
                f"{path}: distortion_coefficients: {len(dist)} values; the {model} model takes "
                f"{' or '.join(map(str, layout.lengths))}"
            )
        if not (K[0, 1] == 0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1):
            raise FormatError(
                f"{path}: camera_matrix: must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)"
            )
        conv = _string(fs, "pixel_centre_convention")
        if conv is not None and conv != CONVENTION:
            raise FormatError(
                f"{path}: pixel_centre_convention: {conv!r}; an OpenCV camera file has {CONVENTION!r}"
            )
        w, h = _number(fs, path, "image_width"), _number(fs, path, "image_height")
        for key, v in (("image_width", w), ("image_height", h)):
            if v is None or v <= 0 or v != int(v):
                raise FormatError(f"{path}: {key}: must be a positive integer (px)")
        pitch = _number(fs, path, "pixel_pitch_mm")
        if pitch is None:
            pitch = pixel_pitch_mm
        if pitch is None or not pitch > 0:
            raise FormatError(
                f"{path}: pixel_pitch_mm: missing (a file of another tool); give the sensor's pixel "
                "pitch (mm), e.g. the image set's camera_nominal.json"
            )
        exact = _number(fs, path, "exact")
        err = _number(fs, path, "max_error_px")
    finally:
        fs.release()
    params = {"fx_px": K[0, 0], "fy_px": K[1, 1], "cx_px": K[0, 2], "cy_px": K[1, 2]}
    params |= dict(zip(layout.terms, dist))
    try:
        lens = lens_from_dict(model, {k: float(v) for k, v in params.items()})
        sensor = Sensor(width_px=int(w), height_px=int(h), pixel_pitch_mm=float(pitch))
    except ValueError as e:
        raise FormatError(f"{path}: camera_matrix: {e}") from None
    comment = ""
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.startswith("# facadebench camera"):
            comment = line.split(": ", 1)[1] if ": " in line else ""
            break
    return OpenCVCameraFile(
        lens=lens,
        sensor=sensor,
        exact=True if exact is None else bool(exact),
        max_error_px=0.0 if err is None else float(err),
        comment=comment,
    )


def _mat(fs, path: Path, key: str) -> np.ndarray:
    node = fs.getNode(key)
    if node.isNone():
        raise FormatError(f"{path}: {key}: missing")
    try:
        m = node.mat()
    except Exception as e:  # cv2.error: a malformed opencv-matrix (rows x cols against data)
        line = str(e).strip().splitlines()[-1] if str(e).strip() else "malformed"
        raise FormatError(f"{path}: {key}: not a valid opencv-matrix ({line})") from None
    if m is None:
        raise FormatError(f"{path}: {key}: not an opencv-matrix")
    m = np.asarray(m, float)
    if not np.all(np.isfinite(m)):
        raise FormatError(f"{path}: {key}: must be finite")
    return m


def _number(fs, path: Path, key: str) -> float | None:
    node = fs.getNode(key)
    if node.isNone():
        return None
    if not (node.isInt() or node.isReal()):
        raise FormatError(f"{path}: {key}: must be a number")
    v = float(node.real())
    if not math.isfinite(v):
        raise FormatError(f"{path}: {key}: must be finite")
    return v


def _string(fs, key: str) -> str | None:
    node = fs.getNode(key)
    if node.isNone() or not node.isString():
        return None
    return node.string()
