"""Agisoft Metashape camera calibration XML (written by ``render`` as
``export/metashape_camera.xml``; read by ``evaluate``; Metashape's Camera Calibration dialog
loads it with Load...).

The file is Metashape's own ``<calibration>`` document::

    <calibration>
      <projection>frame</projection>
      <width>1200</width> <height>800</height>
      <f>1038.2</f> <cx>1.9</cx> <cy>1.1</cy>
      <b1>0</b1> <b2>0</b2> <k1>...</k1> ... <k4>...</k4> <p1>...</p1> ... <p4>...</p4>
    </calibration>

every value as Metashape stores it and as the ``metashape`` lens model holds it
(camera/metashape.py, docs/conventions.md): ``f`` px, ``cx``, ``cy`` px *offsets from the image
centre* (u right, v down), ``b1``, ``b2`` px, k1–k4, p1–p4 (Metashape's P1, P2: Brown's order,
opposite to OpenCV's).  Metashape's pixel coordinates are ours (the top-left corner at (0, 0)).
``projection``, ``width``, ``height`` and ``f`` are required; an absent term is 0 (Metashape
leaves out the terms it did not fit); other elements (``date``) are ignored.  facadebench
writes a ``<!-- -->`` comment after the root element: the lens the file stands for and, when
Metashape's model cannot hold it exactly, the fit's maximum error over the image.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facadebench.camera import LENS_MODELS, LensModel, Sensor, lens_from_dict
from facadebench.scenes.io import atomic_write_text

from .opencv_yaml import OpenCVCameraFile
from .table import FormatError, read_text

__all__ = [
    "MODEL",
    "MetashapeCalibration",
    "metashape_camera_of",
    "read_metashape_xml",
    "write_metashape_xml",
]

#: the registered lens model of a Metashape calibration
MODEL = "metashape"
#: XML element -> the model's parameter
_ELEMENTS = {
    "f": "f_px",
    "cx": "cx_px",
    "cy": "cy_px",
    "b1": "b1_px",
    "b2": "b2_px",
    "k1": "k1",
    "k2": "k2",
    "k3": "k3",
    "k4": "k4",
    "p1": "p1",
    "p2": "p2",
    "p3": "p3",
    "p4": "p4",
}
_FIT_COLUMNS = 31


@dataclass(frozen=True)
class MetashapeCalibration:
    """One Metashape frame camera: ``lens`` (a ``metashape`` lens model), the image size (px);
    ``exact`` and ``max_error_px`` (px) how well it follows the lens it stands for, ``comment``
    one line saying so (may be empty).  The XML holds no pixel pitch: :meth:`sensor`."""

    lens: LensModel
    width_px: int
    height_px: int
    exact: bool = True
    max_error_px: float = 0.0
    comment: str = ""

    def sensor(self, pixel_pitch_mm: float) -> Sensor:
        """The sensor of this calibration with the given pixel pitch (mm)."""
        return Sensor(width_px=self.width_px, height_px=self.height_px, pixel_pitch_mm=pixel_pitch_mm)


def _dense_grid(sensor: Sensor, columns: int) -> np.ndarray:
    rows = max(3, round(columns * sensor.height_px / sensor.width_px))
    g = np.meshgrid(np.linspace(0, sensor.width_px, columns), np.linspace(0, sensor.height_px, rows))
    return np.stack(g, -1).reshape(-1, 2)


def metashape_camera_of(
    lens: LensModel, sensor: Sensor, *, opencv: OpenCVCameraFile | None = None, note: str = ""
) -> MetashapeCalibration:
    """The Metashape camera of ``lens`` on ``sensor``: the lens itself when it is a ``metashape``
    lens; the exact conversion of its exact OpenCV camera (``opencv``: :func:`~.opencv_yaml.
    opencv_camera_of`, computed when None) where Metashape's model holds it
    (``MetashapeLens.from_opencv``: no k4–k6, no thin prism); else the ``metashape`` model with
    every group free fitted to the lens's rays over a 31-column pixel grid reaching the corners
    (:func:`facadebench.camera.lens_fit.fit_continued`, noise-free), its maximum error over a
    dense 241-column grid recorded.  ``note``: the comment of a fitted camera (default: what was
    fitted)."""
    W, H = sensor.width_px, sensor.height_px
    if type(lens).name == MODEL:
        return MetashapeCalibration(lens=lens, width_px=W, height_px=H, comment="exact")
    cls = LENS_MODELS[MODEL]
    if opencv is None:
        from .opencv_yaml import opencv_camera_of

        opencv = opencv_camera_of(lens, sensor)
    if opencv.exact:
        try:
            return MetashapeCalibration(
                lens=cls.from_opencv(opencv.lens, sensor),
                width_px=W,
                height_px=H,
                comment=f"exact conversion of the {lens.name} lens",
            )
        except ValueError:
            pass  # rational or thin-prism terms: fitted below
    from facadebench.camera.lens_fit import fit_continued

    grid = _dense_grid(sensor, _FIT_COLUMNS)
    fitted, _ = fit_continued(
        MODEL,
        tuple(cls.groups),
        pixels=grid,
        rays=lens.unproject(grid, sensor=sensor),
        sensor=sensor,
        focal_mm=lens.focal_mm(sensor),
    )
    dense = _dense_grid(sensor, 241)
    with np.errstate(all="ignore"):
        err = np.linalg.norm(
            fitted.project(lens.unproject(dense, sensor=sensor), sensor=sensor, on_failure="nan") - dense,
            axis=-1,
        )
    max_err = float(np.max(err)) if np.all(np.isfinite(err)) else math.inf
    return MetashapeCalibration(
        lens=fitted,
        width_px=W,
        height_px=H,
        exact=False,
        max_error_px=max_err,
        comment=note or f"metashape model fitted to the {lens.name} lens, max error {max_err:.4f} px",
    )


def _num(v: float) -> str:
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def write_metashape_xml(path: str | os.PathLike, camera: MetashapeCalibration) -> Path:
    """Write ``camera`` as Metashape calibration XML (module docstring), atomically; floats
    with ``repr`` (exact round trip), zero terms left out as Metashape does."""
    if type(camera.lens).name != MODEL:
        raise ValueError(
            f"lens model {camera.lens.name!r}: a Metashape calibration holds a {MODEL!r} lens; "
            "convert it first (metashape_camera_of)"
        )
    d = camera.lens.to_dict()
    comment = camera.comment.replace("--", "- -")
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<calibration>",
        f"  <!-- facadebench camera: {comment or 'exact'} (max_error_px = {float(camera.max_error_px)!r}) -->",
        "  <projection>frame</projection>",
        f"  <width>{int(camera.width_px)}</width>",
        f"  <height>{int(camera.height_px)}</height>",
    ]
    for el, name in _ELEMENTS.items():
        if name in ("f_px", "cx_px", "cy_px") or float(d[name]) != 0.0:
            lines.append(f"  <{el}>{_num(d[name])}</{el}>")
    lines.append("</calibration>")
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_metashape_xml(path: str | os.PathLike) -> MetashapeCalibration:
    """Read a Metashape calibration XML strictly (module docstring); :class:`FormatError`
    naming the file and the element."""
    path = Path(path)
    text = read_text(path)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise FormatError(f"{path}: not XML ({e})") from None
    if root.tag != "calibration":
        raise FormatError(f"{path}: root element <{root.tag}>; a Metashape calibration is <calibration>")

    def value(tag: str, *, required: bool) -> float | None:
        els = root.findall(tag)
        if len(els) > 1:
            raise FormatError(f"{path}: <{tag}>: appears {len(els)} times")
        if not els:
            if required:
                raise FormatError(f"{path}: <{tag}>: missing")
            return None
        s = (els[0].text or "").strip()
        try:
            v = float(s)
        except ValueError:
            raise FormatError(f"{path}: <{tag}>: not a number: {s!r}") from None
        if not math.isfinite(v):
            raise FormatError(f"{path}: <{tag}>: must be finite, got {s!r}")
        return v

    proj = root.find("projection")
    kind = (proj.text or "").strip() if proj is not None else None
    if kind != "frame":
        raise FormatError(
            f"{path}: <projection>: {kind!r}; only Metashape's frame camera is read "
            "(fisheye, spherical and cylindrical have other models)"
        )
    if root.find("f") is None and root.find("fx") is not None:
        raise FormatError(
            f"{path}: <f>: missing; <fx>, <fy> and absolute <cx>, <cy> are PhotoScan's older calibration "
            "format: export the calibration again from Metashape 1.6 or later"
        )
    size = {}
    for tag in ("width", "height"):
        v = value(tag, required=True)
        if v <= 0 or v != int(v):
            raise FormatError(f"{path}: <{tag}>: must be a positive integer (px), got {v!r}")
        size[tag] = int(v)
    params = {}
    for el, name in _ELEMENTS.items():
        v = value(el, required=el == "f")
        if v is not None:
            params[name] = v
    try:
        lens = lens_from_dict(MODEL, params)
    except ValueError as e:
        raise FormatError(f"{path}: <f>: {e}") from None
    comment, err = "", 0.0
    m = re.search(r"<!-- facadebench camera: (.*) \(max_error_px = (\S+)\) -->", text)
    if m:
        comment, err = m.group(1), float(m.group(2))
    return MetashapeCalibration(
        lens=lens,
        width_px=size["width"],
        height_px=size["height"],
        exact=err == 0.0,
        max_error_px=err,
        comment=comment,
    )
