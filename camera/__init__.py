"""The lens layer: one module per lens model, the closed registry, the sensor, the chain rule.

A lens model (:class:`LensModel`) owns everything that depends on it: its parameters, units,
order, self-calibration groups and presets, ``project`` / ``unproject`` with the Jacobians,
its focal length, how a prior is perturbed and its COLMAP export.  Models are registered by
name in :data:`LENS_MODELS` (``brown``: :class:`BrownLens`, ``opencv``: :class:`OpenCVLens`,
``opencv_fisheye``: :class:`OpenCVFisheyeLens`, ``metashape``: :class:`MetashapeLens`;
``traced``: :class:`TracedLens`, a real lens design, truth only);
:func:`register_lens_model` adds one.  No code outside a model's own module tests a model's
name or class.  :data:`Components` is the type hint of the numpy-or-Dr.Jit components the
``*_components`` methods take and return.  See docs/conventions.md, "Lens models".
"""

from __future__ import annotations

from .base import (
    INVERSE_TOL_PX,
    MAX_NEWTON_ITERATIONS,
    NEWTON_STEP_TOL_PX,
    TRACED_NEWTON_ITERATIONS,
    ColmapCamera,
    Components,
    LensInverseError,
    LensModel,
    OpenCVLayout,
    Sensor,
    check_fields,
    newton_2d,
    split_pixels,
    split_points,
    stack2,
    stack_jacobian,
)
from .brown import BrownLens
from .chain import distortion_px, observation_jacobians, observation_jacobians_from_rotation
from .metashape import MetashapeLens, metashape_pixel_from_pixel, pixel_from_metashape_pixel
from .opencv import FULL_OPENCV_PARAMS, OpenCVLens, fit_full_opencv
from .opencv_fisheye import OpenCVFisheyeLens
from .registry import (
    AP_PRESETS,
    LENS_MODELS,
    lens_from_colmap_camera,
    lens_from_dict,
    lens_model,
    register_lens_model,
    registered_lens_model,
    unregister_lens_model,
)
from .traced import TracedLens

__all__ = [
    "LensInverseError",
    "Sensor",
    "LensModel",
    "ColmapCamera",
    "OpenCVLayout",
    "Components",
    "BrownLens",
    "OpenCVLens",
    "OpenCVFisheyeLens",
    "MetashapeLens",
    "metashape_pixel_from_pixel",
    "pixel_from_metashape_pixel",
    "FULL_OPENCV_PARAMS",
    "TracedLens",
    "LENS_MODELS",
    "AP_PRESETS",
    "register_lens_model",
    "unregister_lens_model",
    "registered_lens_model",
    "lens_model",
    "lens_from_dict",
    "lens_from_colmap_camera",
    "fit_full_opencv",
    "observation_jacobians",
    "observation_jacobians_from_rotation",
    "distortion_px",
    "check_fields",
    "newton_2d",
    "stack2",
    "stack_jacobian",
    "split_points",
    "split_pixels",
    "NEWTON_STEP_TOL_PX",
    "INVERSE_TOL_PX",
    "MAX_NEWTON_ITERATIONS",
    "TRACED_NEWTON_ITERATIONS",
]
