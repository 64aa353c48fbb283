"""Choose and set the Mitsuba variant: ``cuda_ad_rgb`` on a usable CUDA GPU, else ``llvm_ad_rgb``.

Never a scalar variant: the camera is a Python ``mi.Sensor``; in a JIT variant its
``sample_ray`` is traced once into the render kernel, in a scalar variant it would be called
from C++ once per sample (orders of magnitude slower).

Dr.Jit 1.5 aborts the whole process when its LLVM backend loads libLLVM 14-16, so this module
calls :func:`scenes.llvm.configure` / :func:`scenes.llvm.require` *before* it imports drjit;
import it (or call :func:`select_variant`) before anything else imports drjit or mitsuba.

``select_variant(requested)`` only chooses (and checks) a name; :func:`set_variant` also calls
``mi.set_variant`` and registers this package's plugins (the lens sensor; the target texture
class) for that variant. ``FACADEBENCH_VARIANT`` in the environment acts as a request.
"""

from __future__ import annotations

import os
import sys

from facadebench.scenes import llvm

__all__ = ["SUPPORTED_VARIANTS", "VariantError", "cuda_available", "select_variant", "set_variant"]

#: Variants this renderer accepts (the image formation needs RGB or mono radiance).
SUPPORTED_VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "cuda_ad_mono", "llvm_ad_mono")

#: Environment variable that forces a variant (same rules as ``requested``).
ENV_VARIANT = "FACADEBENCH_VARIANT"


# Importing this module points DRJIT_LIBLLVM_PATH at a usable libLLVM (if any) before anything
# can import drjit; it never imports drjit itself and never raises here.
llvm.configure()


class VariantError(RuntimeError):
    """A requested Mitsuba variant cannot be used (the message says why, in one line)."""


def _import_drjit():
    """Import drjit after making sure a usable libLLVM is configured (never raises for it)."""
    if "drjit" not in sys.modules:
        llvm.configure()
    import drjit as dr

    return dr


def cuda_available() -> bool:
    """Whether Dr.Jit's CUDA backend can run here (a GPU, a driver, libcuda)."""
    try:
        dr = _import_drjit()
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001  # pragma: no cover - any failure: no CUDA here
        return False


def _check_llvm(name: str) -> None:
    try:
        llvm.require()
    except llvm.LLVMNotFound as e:
        raise VariantError(f"variant {name!r} needs Dr.Jit's LLVM backend: {e}") from None


def select_variant(requested: str | None = None) -> str:
    """The Mitsuba variant to render with.

    ``requested`` (or, when None, the environment variable ``FACADEBENCH_VARIANT``) is honoured
    if it is one of :data:`SUPPORTED_VARIANTS` and usable here, else :class:`VariantError`
    with a one-line reason. With nothing requested: ``cuda_ad_rgb`` where a CUDA GPU is usable,
    else ``llvm_ad_rgb`` (which needs libLLVM >= 17: :class:`VariantError` naming the fix).
    """
    if requested is None:
        requested = os.environ.get(ENV_VARIANT) or None
    if requested is None:
        if cuda_available():
            return "cuda_ad_rgb"
        _check_llvm("llvm_ad_rgb")
        return "llvm_ad_rgb"

    name = str(requested).strip()
    if name.startswith("scalar_"):
        raise VariantError(
            f"variant {name!r} refused: a scalar variant calls the Python lens sensor once per "
            f"sample; use one of {', '.join(SUPPORTED_VARIANTS)}"
        )
    if name not in SUPPORTED_VARIANTS:
        raise VariantError(
            f"variant {name!r} refused: not supported by this renderer; use one of "
            f"{', '.join(SUPPORTED_VARIANTS)}"
        )
    if name.startswith("cuda_"):
        if not cuda_available():
            raise VariantError(
                f"variant {name!r} refused: no usable CUDA GPU (Dr.Jit's CUDA "
                "backend is unavailable here); use llvm_ad_rgb"
            )
    else:
        _check_llvm(name)
    _import_drjit()
    import mitsuba as mi

    if name not in mi.variants():  # pragma: no cover - depends on the mitsuba build
        raise VariantError(
            f"variant {name!r} refused: this mitsuba build lacks it (it has {', '.join(mi.variants())})"
        )
    return name


_registered: set[str] = set()


def set_variant(requested: str | None = None) -> str:
    """:func:`select_variant`, then ``mi.set_variant`` and register the plugins. Returns the name.

    Registers (once per variant) the sensor plugins ``facadebench_lens`` (:mod:`render.sensor`)
    and ``facadebench_traced`` (:mod:`render.traced_sensor`) and defines the target texture class of :mod:`render.build` for that variant.
    """
    name = select_variant(requested)
    import mitsuba as mi

    if mi.variant() != name:
        mi.set_variant(name)
    if name not in _registered:
        from . import build, sensor, traced_sensor

        sensor.register()
        traced_sensor.register()
        build.register()
        _registered.add(name)
    return name
