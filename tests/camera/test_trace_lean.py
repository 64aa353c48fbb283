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


@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_lean_trace_is_trace_to_float32_precision_on_drjit(mitsuba_llvm, name):
    """The traced sensor's case: rays from film points (the back focal distance behind the rear
    vertex, out to twice the rear clear radius) to points of the rear-vertex plane, backward
    through the design, on Dr.Jit float32 arrays, against the float64 numpy trace; the masks
    agree exactly.  Positions within 3e-5 mm and directions within 1e-5: float32 carries 7
    digits (1e-6 mm at 20 mm), accumulated over up to 13 surfaces.  Measured: positions
    5e-6 to 1.9e-5 mm, as ``Design.trace`` on float32 (8e-6 to 1.7e-5); directions 8e-7 to
    1.7e-6, but 7.2e-6 through the fisheye (``trace`` 2.9e-6), where the cosine of a grazing
    incidence, the square root of a small discriminant, loses digits."""
    import drjit as dr

    Float = dr.llvm.ad.Float
    d = read_design(name)
    film_z = -float(d.bfd_mm)
    d = d.reversed()
    rng = np.random.default_rng(7)
    n = 20_000
    r = 0.5 * float(d.aperture_diameter_mm[0])
    fx, fy = rng.uniform(-2 * r, 2 * r, n), rng.uniform(-2 * r, 2 * r, n)
    px, py = rng.uniform(-r, r, n), rng.uniform(-r, r, n)
    dx, dy, dz = px - fx, py - fy, np.full(n, -film_z)
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    rays = (fx, fy, np.full(n, film_z), dx / norm, dy / norm, dz / norm)
    ref = d.trace(*rays)
    got32 = d.trace_lean(*(Float(np.asarray(v, np.float32)) for v in rays))
    np.testing.assert_array_equal(np.asarray(got32[6]), ref[6])
    assert min(ref[6].sum(), (~ref[6]).sum()) >= 500  # both passing and lost rays are compared
    ok = ref[6]
    for k, tol in zip(range(6), (3e-5, 3e-5, 3e-5, 1e-5, 1e-5, 1e-5), strict=True):
        np.testing.assert_allclose(np.asarray(got32[k])[ok], ref[k][ok], atol=tol, rtol=0)
