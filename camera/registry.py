"""The closed registry of lens models: name -> model class, and what is gathered from the models.

:data:`LENS_MODELS` is a read-only live view; :func:`register_lens_model` adds a model (the
built-in ``brown``, ``opencv``, ``opencv_fisheye`` and ``metashape`` register themselves on
import of :mod:`facadebench.camera`),
:func:`unregister_lens_model` / :func:`registered_lens_model` take one away again (tests).
:data:`AP_PRESETS` gathers the self-calibration presets of every registered model.  No code
outside a model's own module tests a model's name or class: everything model-specific is a
method or attribute of the model (:class:`facadebench.camera.base.LensModel`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import numbers
from collections.abc import Iterator, Mapping, Sequence
from types import MappingProxyType

from .base import LensModel, check_fields

__all__ = [
    "LENS_MODELS",
    "AP_PRESETS",
    "register_lens_model",
    "unregister_lens_model",
    "registered_lens_model",
    "lens_model",
    "lens_from_dict",
    "lens_from_colmap_camera",
]

_MODELS: dict[str, type[LensModel]] = {}

#: Lens models by name (a read-only view of the registry, in registration order).
LENS_MODELS: Mapping[str, type[LensModel]] = MappingProxyType(_MODELS)


class _APPresets(Mapping):
    """Read-only live view: preset name -> ``(model name, free groups)`` over every model."""

    def _items(self) -> dict[str, tuple[str, tuple[str, ...]]]:
        return {p: (cls.name, tuple(g)) for cls in _MODELS.values() for p, g in cls.ap_presets.items()}

    def __getitem__(self, key: str) -> tuple[str, tuple[str, ...]]:
        return self._items()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())

    def __repr__(self) -> str:
        return f"AP_PRESETS({self._items()!r})"


#: Named self-calibration presets of the registered models: preset -> (model name, groups).
AP_PRESETS: Mapping[str, tuple[str, tuple[str, ...]]] = _APPresets()


def register_lens_model(cls: type[LensModel]) -> type[LensModel]:
    """Add the lens model class ``cls`` (a frozen dataclass subclass of
    :class:`~facadebench.camera.base.LensModel`) under ``cls.name``; returns ``cls`` (usable as a
    class decorator).  Checks its fields, units, groups and presets
    (:func:`~facadebench.camera.base.check_fields`); a taken name or preset name raises
    ``ValueError``."""
    if not (isinstance(cls, type) and issubclass(cls, LensModel) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r}: a lens model is a dataclass subclass of LensModel")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__}.name must be a non-empty string")
    if name in _MODELS:
        raise ValueError(f"lens model {name!r} is already registered ({_MODELS[name].__name__})")
    check_fields(cls)
    taken = set(AP_PRESETS) | {"none", "all", "auto"}
    for preset in cls.ap_presets:
        if preset in taken:
            raise ValueError(f"lens model {name!r}: ap preset {preset!r} is already taken")
    _MODELS[name] = cls
    return cls


def unregister_lens_model(name: str) -> None:
    """Remove the model ``name`` from the registry (``ValueError`` if it is not registered)."""
    if name not in _MODELS:
        raise ValueError(f"unknown lens model {name!r}; known models: {sorted(_MODELS)}")
    del _MODELS[name]


@contextlib.contextmanager
def registered_lens_model(cls: type[LensModel]) -> Iterator[type[LensModel]]:
    """Context manager: ``cls`` registered inside the block, unregistered after it."""
    register_lens_model(cls)
    try:
        yield cls
    finally:
        unregister_lens_model(cls.name)


def lens_model(name: str) -> type[LensModel]:
    """The model class registered as ``name`` (``ValueError`` naming the known models)."""
    try:
        return _MODELS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown lens model {name!r}; known models: {sorted(_MODELS)}") from None


def lens_from_colmap_camera(model: str, params: Sequence[float]) -> LensModel:
    """The registered lens model that holds a COLMAP camera ``model`` (e.g. ``SIMPLE_RADIAL``,
    ``FULL_OPENCV``, ``OPENCV_FISHEYE``) with ``params`` (COLMAP's order and pixel convention)
    exactly: the first registered model whose ``from_colmap_camera`` takes it.  ValueError
    (one line) when none does or the parameters are wrong."""
    for cls in _MODELS.values():
        lens = cls.from_colmap_camera(model, tuple(float(v) for v in params))
        if lens is not None:
            return lens
    raise ValueError(
        f"COLMAP camera model {model!r}: no registered lens model holds it; use one of COLMAP's "
        "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, OPENCV_FISHEYE, "
        "SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE"
    )


def lens_from_dict(name: str, params: Mapping[str, float]) -> LensModel:
    """Build the lens model ``name`` from ``{parameter name: number}``.

    The model's ``required_params`` must be given; any other parameter may be omitted and then
    takes its dataclass default (0 for every distortion term: a file written before a model
    gained a term still loads).  An unknown parameter, a missing required one or an unknown
    model raise ValueError naming it; values must be finite real numbers.
    """
    cls = lens_model(name)
    if not cls.adjustable:
        raise ValueError(
            f"lens model {name!r} is truth only and is not built from parameters "
            f"(a scene describes it in [camera.{cls.scene_table}]); the parametric models are "
            f"{', '.join(n for n, c in _MODELS.items() if c.adjustable)}"
        )
    for k in params:
        if k not in cls.param_names:
            raise ValueError(
                f"lens model {name!r}: unknown parameter {k!r}; parameters are {cls.param_names}"
            )
    for k in cls.required_params:
        if k not in params:
            raise ValueError(
                f"lens model {name!r}: missing parameter {k!r}; required are {cls.required_params} "
                f"(parameters are {cls.param_names})"
            )
    values = {}
    for k in cls.param_names:
        if k not in params:
            continue
        v = params[k]
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise ValueError(f"lens model {name!r}: parameter {k!r} must be a number, got {v!r}")
        values[k] = float(v)
    return cls(**values)
