"""The camera JSON of an image set: ``camera_nominal.json``, ``truth/cameras.json`` (docs/formats.md).

Read by ``adjust`` and ``detect --camera`` (:func:`read_camera_file`), written by ``render``
(:func:`camera_entry` builds a camera object, :func:`write_camera_file` checks and writes a
document).

One camera is a JSON object::

    {"name": "...", "model": "brown" | "opencv", "width_px": 6000, "height_px": 4000,
     "pixel_pitch_mm": 0.00392, "params": {"c_mm": 20.0, ...}, "sigma": {"c_mm": 0.1, ...}}

``params`` names the lens model's parameters (:data:`facadebench.camera.LENS_MODELS`); the
model's ``required_params`` are required (brown: ``c_mm``; opencv: ``fx_px``, ``fy_px``,
``cx_px``, ``cy_px``), the others default to 0.  ``sigma`` (optional) holds prior σ of
parameters or groups for the adjustment.  ``nominal_focal_mm`` and ``param_order`` are
informational (the truth files write them).  A file may instead hold ``{"cameras": {name:
camera}}`` with exactly one camera (``truth/cameras.json``; its ``images`` are ignored).  Unknown keys are refused.
An image set of several camera bodies holds several (``camera_nominal.json`` and
``truth/cameras.json``, with ``images.<name>.camera`` naming each image's body): read them
with :func:`read_camera_set`; :func:`read_camera_file` refuses them (one camera to use).

A truth-only model described by its own table (``traced``: a real lens design) has no
``params``: its record sits under the model's table name (``"traced": {...}``, the lens's
``record()``, read back strictly by its ``from_record``).  ``fit`` (``camera_nominal.json`` of a
traced image set, informational): the nominal model's fit to the design, ``model``, ``ap``,
``n_params``, ``rms_px``, ``max_px``, ``grid_pixels``.

:func:`read_camera_file` and :func:`write_camera_file` raise ``ValueError`` with one line
naming the file, the field and what is wrong.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from facadebench.camera import LENS_MODELS, LensModel, Sensor, lens_from_dict
from facadebench.scenes.io import atomic_write_json, read_json

__all__ = [
    "CameraFile",
    "CameraSet",
    "SINGLE_CAMERA_ID",
    "read_camera_file",
    "read_camera_poses",
    "read_camera_set",
    "parse_camera",
    "camera_entry",
    "write_camera_file",
]

#: the id of the camera of a one-camera file (the default body of a scene, ``cam0``)
SINGLE_CAMERA_ID = "cam0"

_KEYS = (
    "name",
    "model",
    "width_px",
    "height_px",
    "pixel_pitch_mm",
    "params",
    "sigma",
    "nominal_focal_mm",
    "param_order",
    "fit",
)
_FIT_KEYS = ("model", "ap", "n_params", "rms_px", "max_px", "grid_pixels")


@dataclass(frozen=True)
class CameraFile:
    """A camera read from JSON: its ``name``, ``lens`` (a :mod:`facadebench.camera` model),
    ``sensor`` and the prior ``sigma`` by parameter or group name (read-only mapping)."""

    name: str
    lens: LensModel
    sensor: Sensor
    sigma: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))


def read_camera_file(path: str | os.PathLike) -> CameraFile:
    """Read a camera JSON file (module docstring); ``ValueError`` naming file and field."""
    p = Path(path)
    doc = read_json(p)
    if isinstance(doc, dict) and "cameras" in doc:
        extra = sorted(set(doc) - {"cameras", "images"})  # truth/cameras.json: images ignored
        if extra:
            raise ValueError(f"{p}: {extra[0]}: unknown key next to 'cameras'")
        cams = doc["cameras"]
        if not isinstance(cams, dict) or len(cams) != 1:
            names = ", ".join(sorted(cams)) if isinstance(cams, dict) else "?"
            raise ValueError(
                f"{p}: cameras: expected exactly one camera, got {len(cams) if isinstance(cams, dict) else 0}"
                f" ({names}); give a file with the one camera to use"
            )
        ((name, cam),) = cams.items()
        return parse_camera(cam, where=f"{p}: cameras.{name}", default_name=name)
    return parse_camera(doc, where=str(p))


def read_camera_poses(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The exterior orientations of ``truth/cameras.json`` (its ``images``): image name (the
    station) -> ``(X0_m (3,), R_wc (3, 3))``, the projection centre in metres and the
    world-from-camera rotation of the photogrammetric camera frame (docs/conventions.md).
    ``ValueError`` (one line naming the file and the field)."""
    p = Path(path)
    doc = read_json(p)
    images = doc.get("images") if isinstance(doc, dict) else None
    if not isinstance(images, dict):
        raise ValueError(f"{p}: images: missing; give the truth/cameras.json of an image set")
    out = {}
    for name, im in images.items():
        try:
            X0 = np.array(im["X0_m"], float).reshape(3)
            R = np.array(im["R_world_from_camera"], float).reshape(3, 3)
        except (KeyError, TypeError, ValueError):
            raise ValueError(
                f"{p}: images.{name}: needs X0_m (3 numbers) and R_world_from_camera (3 x 3)"
            ) from None
        if not (np.all(np.isfinite(X0)) and np.all(np.isfinite(R))):
            raise ValueError(f"{p}: images.{name}: X0_m and R_world_from_camera must be finite")
        out[str(name)] = (X0, R)
    return out


@dataclass(frozen=True)
class CameraSet:
    """Every camera of a camera JSON file by id (file order) and the body of each image
    (``images.<name>.camera``); an image not listed, and every image of a one-camera file,
    takes the first camera."""

    cameras: Mapping[str, CameraFile]
    image_camera: Mapping[str, str]

    def camera_of(self, image: str) -> str:
        """The id of the camera that took ``image``."""
        return self.image_camera.get(image, next(iter(self.cameras)))


def read_camera_set(path: str | os.PathLike) -> CameraSet:
    """Read a camera JSON file with one camera or several (an image set of several camera
    bodies: ``{"cameras": {id: camera}, "images": {name: {"camera": id, ...}}}``, the
    ``camera_nominal.json`` and ``truth/cameras.json`` of such a set). ``ValueError`` naming
    file and field."""
    p = Path(path)
    doc = read_json(p)
    if not (isinstance(doc, dict) and "cameras" in doc):
        return CameraSet(
            cameras=MappingProxyType({SINGLE_CAMERA_ID: parse_camera(doc, where=str(p))}), image_camera={}
        )
    extra = sorted(set(doc) - {"cameras", "images"})
    if extra:
        raise ValueError(f"{p}: {extra[0]}: unknown key next to 'cameras'")
    cams = doc["cameras"]
    if not isinstance(cams, dict) or not cams:
        raise ValueError(f"{p}: cameras: expected an object of at least one camera by id")
    parsed = {n: parse_camera(c, where=f"{p}: cameras.{n}", default_name=n) for n, c in cams.items()}
    images = doc.get("images", {})
    if not isinstance(images, dict):
        raise ValueError(f"{p}: images: expected an object of image: {{camera: id}}")
    of = {}
    for name, rec in images.items():
        cid = rec.get("camera") if isinstance(rec, dict) else None
        if cid not in parsed:
            raise ValueError(
                f"{p}: images.{name}.camera: {cid!r} is not one of the cameras ({', '.join(parsed)})"
            )
        of[str(name)] = cid
    return CameraSet(cameras=MappingProxyType(parsed), image_camera=MappingProxyType(of))


def parse_camera(doc: object, *, where: str, default_name: str = "camera") -> CameraFile:
    """A :class:`CameraFile` from a parsed JSON object; ``where`` prefixes the messages."""
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a JSON object")
    model = doc.get("model")
    own_table = LENS_MODELS[model].scene_table if model in LENS_MODELS else None
    keys = _KEYS + ((own_table,) if own_table else ())
    for k in doc:
        if k not in keys:
            raise ValueError(f"{where}: {k}: unknown key; keys are {', '.join(keys)}")
    if model not in LENS_MODELS:
        raise ValueError(f"{where}: model: must be one of {', '.join(LENS_MODELS)}, got {model!r}")
    fit = doc.get("fit")
    if fit is not None:
        if not isinstance(fit, dict) or sorted(fit) != sorted(_FIT_KEYS):
            raise ValueError(f"{where}: fit: expected an object of exactly {', '.join(_FIT_KEYS)}")
    try:
        sensor = Sensor(
            width_px=doc.get("width_px"),
            height_px=doc.get("height_px"),
            pixel_pitch_mm=doc.get("pixel_pitch_mm"),
        )
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    if own_table:
        if "params" in doc:
            raise ValueError(
                f"{where}: params: the {model} model has no parameters; it is described by {own_table!r}"
            )
        if own_table not in doc:
            raise ValueError(f"{where}: {own_table}: missing (the {model} model's record)")
        lens = LENS_MODELS[model].from_record(doc[own_table], where=f"{where}: {own_table}")
        return CameraFile(name=str(doc.get("name", default_name)), lens=lens, sensor=sensor)
    params = doc.get("params", {})
    if not isinstance(params, dict):
        raise ValueError(f"{where}: params: expected an object of parameter: number")
    cls = LENS_MODELS[model]
    for k in cls.required_params:  # what the model needs given (the rest default to 0)
        if k not in params:
            raise ValueError(f"{where}: params.{k}: missing (required for the {model} model)")
    for k in params:
        if k not in cls.param_names:
            raise ValueError(
                f"{where}: params.{k}: unknown parameter of the {model} model; parameters are "
                f"{', '.join(cls.param_names)}"
            )
    try:
        lens = lens_from_dict(model, params)  # the parameters not given take their defaults
    except ValueError as e:
        raise ValueError(f"{where}: params: {e}") from None
    fold = lens.fold_over(sensor=sensor)
    if fold:
        raise ValueError(f"{where}: params: {fold}; reduce the distortion coefficients")
    sigma = doc.get("sigma", {})
    if not isinstance(sigma, dict) or not all(
        isinstance(v, numbers.Real) and not isinstance(v, bool) and v >= 0 for v in sigma.values()
    ):
        raise ValueError(f"{where}: sigma: expected an object of parameter or group: σ >= 0")
    return CameraFile(
        name=str(doc.get("name", default_name)),
        lens=lens,
        sensor=sensor,
        sigma=MappingProxyType({str(k): float(v) for k, v in sigma.items()}),
    )


def camera_entry(
    *,
    name: str,
    lens: LensModel,
    width_px: int,
    height_px: int,
    pixel_pitch_mm: float,
    nominal_focal_mm: float | None = None,
    param_order: bool = False,
    sigma: Mapping[str, float] | None = None,
    fit: Mapping[str, object] | None = None,
) -> dict[str, Any]:
    """A camera object (module docstring) for ``lens`` (a :mod:`facadebench.camera` model) on a
    ``width_px`` x ``height_px`` sensor of ``pixel_pitch_mm``; ``nominal_focal_mm`` and
    ``param_order`` (the lens's parameter names in vector order) are informational, ``sigma``
    the prior σ by parameter or group name, ``fit`` the nominal model's fit to a traced lens
    (module docstring).  A model with its own table writes its ``record()`` there instead of
    ``params``."""
    doc: dict[str, Any] = {
        "name": name,
        "model": lens.name,
        "width_px": width_px,
        "height_px": height_px,
        "pixel_pitch_mm": pixel_pitch_mm,
    }
    if nominal_focal_mm is not None:
        doc["nominal_focal_mm"] = nominal_focal_mm
    own_table = type(lens).scene_table
    if own_table:
        doc[own_table] = lens.record()
    else:
        doc["params"] = lens.to_dict()
    if param_order and not own_table:
        doc["param_order"] = list(lens.param_names)
    if sigma:
        doc["sigma"] = {str(k): float(v) for k, v in sigma.items()}
    if fit is not None:
        doc["fit"] = dict(fit)
    return doc


def write_camera_file(path: str | os.PathLike, doc: Mapping) -> Path:
    """Write a camera document atomically: one camera object, or ``{"cameras": {name:
    camera}, "images": {...}}``. Every camera is checked with :func:`parse_camera` first,
    so that no file is written that :func:`read_camera_file` would refuse (``ValueError``
    naming the field). Returns the path."""
    p = Path(path)
    if "cameras" in doc:
        for name, cam in doc["cameras"].items():
            parse_camera(cam, where=f"{p}: cameras.{name}", default_name=name)
    else:
        parse_camera(doc, where=str(p))
    return atomic_write_json(p, dict(doc))
