"""The traced sensor's kernel size (issue 11's speed goal, docs/benchmarks.md), as a count of
Dr.Jit operations rather than a timing (the test machines are shared): the sensor's cost is
its kernel arithmetic, most of it the trace through the design."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.camera import Sensor, TracedLens
from facadebench.formats.prescription import read_design
from facadebench.render import traced_sensor
from facadebench.render.variant import set_variant


@pytest.fixture(scope="module")
def mi():
    set_variant("llvm_ad_rgb")
    import mitsuba

    return mitsuba


def test_the_sample_kernel_of_the_13_surface_design_stays_lean(mi):
    """``sample_ray`` alone, evaluated into one kernel: 821 operations through wide-22mm (13
    surfaces, 12 of them curved): 720 for the trace and the pose, ~100 for the pupil ellipse
    (issue 12: two more gathers, the concentric map with its sine and cosine, the selects
    between box and ellipse); the same sensor with ``Design.trace`` and ``** 0.5`` (which
    Dr.Jit evaluates as ``exp2(0.5 log2 x)``, ~100 operations each) had 1242 before the
    ellipse.  The bound, 900, leaves 10 % for the surrounding Mitsuba code and none for a
    return of either."""
    import drjit as dr

    lens = TracedLens.from_settings(read_design("wide-22mm"))
    fmt = Sensor(width_px=64, height_px=48, pixel_pitch_mm=0.5)
    s = mi.load_dict(traced_sensor.sensor_dict(lens, fmt, X0=np.zeros(3), R_wc=np.eye(3), spp=1))
    n = 1000
    u = [mi.Point2f(dr.linspace(mi.Float, 0, 1, n), dr.linspace(mi.Float, 1, 0, n)) for _ in range(2)]
    dr.eval(u)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clears it
        ray, weight = s.sample_ray(mi.Float(0.0), mi.Float(0.5), u[0], u[1])
        dr.eval(ray, weight)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    kernels = [h for h in history if h.get("type") == dr.KernelType.JIT]
    assert len(kernels) == 1
    assert np.array(weight)[0].max() > 0  # rays pass: the trace is in the kernel
    assert kernels[0]["operation_count"] <= 900
