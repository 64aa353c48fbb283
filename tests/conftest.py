"""Shared fixtures. Dr.Jit needs a libLLVM >= 17: found by scenes.llvm before drjit loads."""

import os

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def mitsuba_llvm():
    """Mitsuba in the ``llvm_ad_rgb`` variant (fails, never skips, when LLVM is missing:
    ``make test`` installs it)."""
    from scenes import llvm

    llvm.require()
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    return mi
