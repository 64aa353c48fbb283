"""``Design.trace_lean`` (the traced sensor's kernel trace) against ``Design.trace`` (the truth's):
the same rays and the same losses, on numpy (float64) and on Dr.Jit (float32) arrays."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.camera.optics import DESIGN_NAMES
from facadebench.formats.prescription import read_design


def _rays(d, n, seed):
    """Rays from a plane 5 mm before the first vertex, over 1.2 times its clear radius and up to
    40 deg off axis: rays that pass, rays clipped by an aperture, rays that miss a steep sphere
    or are totally reflected."""
    rng = np.random.default_rng(seed)
    r = 0.6 * float(d.aperture_diameter_mm[0])
    ox, oy = rng.uniform(-r, r, n), rng.uniform(-r, r, n)
    a, ph = rng.uniform(0.0, np.radians(40.0), n), rng.uniform(0.0, 2 * np.pi, n)
    return ox, oy, np.full(n, -5.0), np.sin(a) * np.cos(ph), np.sin(a) * np.sin(ph), np.cos(a)


@pytest.mark.parametrize("name", DESIGN_NAMES)
@pytest.mark.parametrize("backward", [False, True])
def test_lean_trace_gives_the_rays_of_trace_on_numpy(name, backward):
    d = read_design(name)
    d = d.reversed() if backward else d
    rays = _rays(d, 50_000, seed=len(name) + backward)
    ref = d.trace(*rays)
    got = d.trace_lean(*rays)
    np.testing.assert_array_equal(got[6], ref[6])
    assert min(ref[6].sum(), (~ref[6]).sum()) >= 100  # both passing and lost rays are compared
    ok = ref[6]
    for k in range(6):
        # float64 over ~100-250 mm of path: rearranged roundings differ by ~1e-13 (measured 6e-14)
        np.testing.assert_allclose(got[k][ok], ref[k][ok], atol=1e-9, rtol=0)


def test_lean_trace_is_trace_to_float32_precision_on_drjit(mitsuba_llvm):
    """The traced sensor's case: rays from film points to the rear-vertex plane of the reversed
    wide-22mm, on Dr.Jit float32 arrays, against the float64 numpy trace.  Positions agree to
    2e-5 mm and directions to 2e-6 (float32 has 7 digits: 1e-6 mm at 20 mm, accumulated over 13
    surfaces; Design.trace on float32 itself is off by as much), the masks exactly."""
    import drjit as dr

    Float = dr.llvm.ad.Float
    d = read_design("wide-22mm").reversed()
    rng = np.random.default_rng(7)
    n = 4000
    film_z = -15.0  # 15 mm behind the rear vertex (about the back focal distance)
    fx, fy = rng.uniform(-16.0, 16.0, n), rng.uniform(-11.0, 11.0, n)
    px, py = rng.uniform(-5.0, 5.0, n), rng.uniform(-5.0, 5.0, n)
    dx, dy, dz = px - fx, py - fy, np.full(n, -film_z)
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    rays = (fx, fy, np.full(n, film_z), dx / norm, dy / norm, dz / norm)
    ref = d.trace(*rays)
    got32 = d.trace_lean(*(Float(np.asarray(v, np.float32)) for v in rays))
    old32 = d.trace(*(Float(np.asarray(v, np.float32)) for v in rays))
    alive = np.asarray(got32[6])
    np.testing.assert_array_equal(alive, ref[6])
    assert min(ref[6].sum(), (~ref[6]).sum()) >= 400
    ok = ref[6]
    for k, tol in zip(range(6), (2e-5, 2e-5, 2e-5, 2e-6, 2e-6, 2e-6), strict=True):
        np.testing.assert_allclose(np.asarray(got32[k])[ok], ref[k][ok], atol=tol, rtol=0)
        np.testing.assert_allclose(np.asarray(old32[k])[ok], ref[k][ok], atol=tol, rtol=0)
