"""Per-observation 2×2 image covariances (issue 16): the adjustment whitens each residual pair
by the upper-triangular ``W`` of its observation (``Wᵀ W = Σ⁻¹``); an isotropic covariance
gives the scalar weighting's results, anisotropic noise with its right covariance gives the
right statistics and the isotropic weighting of the same noise does not; observations.csv
carries the covariance as ``sigma_minor_px, sigma_major_px`` with ``angle_deg``.

Monte-Carlo tolerances (4 standard errors, as tests/adjust/test_monte_carlo.py): σ̂0² of a run
is χ²(r)/r (SE of the mean of R runs sqrt(2 / (r R))); the runs' mean check-point NEES has SE
std / sqrt(R) around 3.
"""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.adjust.problem import Observations, unwhiten, whiten
from facadebench.adjust.solver import adjust
from facadebench.adjust.synthetic import ring_stations, synthetic_network
from facadebench.detect.sigma import (
    axis_covariance_px2,
    covariance_without_eccentricity_px2,
    load_sigma_model,
)
from facadebench.formats.observations import read_observations, write_observations
from facadebench.scenes.scene import load_scene

RUNS = 100


def _network(k: int):
    scene = load_scene("quick")
    return synthetic_network(
        scene,
        stations=ring_stations(scene, 4, az_min=60, az_max=120),
        ap=("c", "principal_point", "radial"),
        sigma_px=0.3,
        rng=np.random.default_rng([7, k]),
        control="case1",
        control_sigma_m=0.002,
        perturb=False,
    )


def test_whitening_is_the_inverse_covariance_root_and_exactly_one_over_sigma_when_isotropic():
    rng = np.random.default_rng(3)
    n = 50
    cov = axis_covariance_px2(
        sigma_minor_px=rng.uniform(0.01, 0.1, n),
        sigma_major_px=rng.uniform(0.1, 0.5, n),
        angle_deg=rng.uniform(-90, 90, n),
    )
    sig = np.sqrt(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]))
    o = Observations(np.zeros(n), np.arange(n), rng.normal(size=(n, 2)), sig, cov)
    W = o.whitening
    assert np.all(W[:, 1, 0] == 0.0)  # upper triangular
    np.testing.assert_allclose(np.einsum("nji,njk->nik", W, W), np.linalg.inv(cov), rtol=1e-10)
    v = rng.normal(size=(n, 2))
    np.testing.assert_allclose(unwhiten(W, whiten(W, v)), v, rtol=1e-12, atol=1e-15)
    # no covariance: exactly 1 / sigma (the scalar weighting, bit for bit)
    iso = Observations(np.zeros(n), np.arange(n), rng.normal(size=(n, 2)), sig)
    assert np.array_equal(iso.whitening[:, 0, 0], 1.0 / sig) and np.array_equal(
        iso.whitening[:, 1, 1], 1.0 / sig
    )
    assert np.all(iso.whitening[:, 0, 1] == 0.0)
    assert np.array_equal(whiten(iso.whitening, v), v * (1.0 / sig)[:, None])


def test_an_isotropic_covariance_gives_the_scalar_weightings_results():
    problem, _ = _network(0)
    o = problem.observations
    cov = o.sigma_px[:, None, None] ** 2 * np.eye(2)
    a = adjust(problem)
    b = adjust(problem.replace(observations=Observations(o.image, o.point, o.pixel, o.sigma_px, cov)))
    assert a.ok and b.ok
    # sqrt(sigma^2) may differ from sigma in the last bit: 1e-12 relative
    assert b.sigma0 == pytest.approx(a.sigma0, rel=1e-12)
    np.testing.assert_allclose(b.xyz, a.xyz, rtol=0, atol=1e-12 * np.abs(a.xyz).max())
    np.testing.assert_allclose(b.point_cov, a.point_cov, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.redundancy, a.redundancy, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.residual_px, a.residual_px, rtol=0, atol=1e-12)


def _monte_carlo(*, with_covariance: bool):
    """(RUNS, 4): σ0², mean check-point NEES (a-priori covariance), RMS of w per whitened
    component, of runs with anisotropic noise: 0.06 px along, 0.6 px across each dot's axis,
    the axes at 30 deg in even images and 120 deg in odd ones."""
    out = []
    for k in range(RUNS):
        problem, truth = _network(k)
        o = problem.observations
        n = len(o)
        cov = axis_covariance_px2(
            sigma_minor_px=np.full(n, 0.06),
            sigma_major_px=np.full(n, 0.6),
            angle_deg=np.where(o.image % 2 == 0, 30.0, 120.0),
        )
        L = np.linalg.cholesky(cov)
        px = truth.pixel + np.einsum("nij,nj->ni", L, np.random.default_rng([8, k]).standard_normal((n, 2)))
        sig = np.sqrt(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]))  # observations.csv's sigma_px
        obs = Observations(o.image, o.point, px, sig, cov if with_covariance else None)
        res = adjust(problem.replace(observations=obs))
        assert res.ok, res.reason
        check = ~problem.points.is_control
        e = (res.xyz - truth.xyz)[check]
        nees = np.mean(np.einsum("ki,kij,kj->k", e, np.linalg.inv(res.point_cov[check]), e))
        out.append((res.sigma0**2, nees, *np.sqrt(np.mean(res.w**2, axis=0))))
    return np.array(out), res.redundancy_total


@pytest.mark.slow
def test_anisotropic_noise_needs_its_covariance():
    right, r = _monte_carlo(with_covariance=True)
    se = np.sqrt(2.0 / (r * RUNS))
    assert abs(right[:, 0].mean() - 1.0) < 4 * se, (right[:, 0].mean(), se)
    se_nees = right[:, 1].std(ddof=1) / np.sqrt(RUNS)
    assert abs(right[:, 1].mean() - 3.0) < 4 * se_nees, (right[:, 1].mean(), se_nees)
    # the w-tests of both whitened components have unit spread (w = r / sqrt(redundancy)):
    # their mean square's SE is about sqrt(2 / (n RUNS)) < 1 %; 3 % allows the w's correlation
    np.testing.assert_allclose(right[:, 2:].mean(axis=0), 1.0, atol=0.03)
    # the same noise weighted by one sigma per observation (the RMS of the two axes): its
    # sigma0^2 is off by more than 4 standard errors (measured 0.91)
    iso, _ = _monte_carlo(with_covariance=False)
    assert abs(iso[:, 0].mean() - 1.0) > 4 * se, (iso[:, 0].mean(), se)


def test_observations_csv_carries_the_axis_sigmas(tmp_path):
    p = tmp_path / "observations.csv"
    p.write_text(
        "image,target_id,col_px,row_px,sigma_px,a_px,b_px,angle_deg,contrast,quality,sigma_minor_px,sigma_major_px\n"
        "A,1,10.5,20.5,0.0354,6,4,30,0.5,1,0.02,0.045\n"
        "A,2,30.5,20.5,0.05,6,4,30,0.5,1,,\n"
    )
    t = read_observations(p)
    cov = t.covariance_px2()
    want = axis_covariance_px2(sigma_minor_px=[0.02], sigma_major_px=[0.045], angle_deg=[30.0])[0]
    np.testing.assert_allclose(cov[0], want, rtol=1e-12)
    # the major axis at 30 deg carries the larger sigma
    u = np.array([np.cos(np.radians(30)), np.sin(np.radians(30))])
    assert u @ cov[0] @ u == pytest.approx(0.045**2, rel=1e-12)
    assert np.all(np.isnan(cov[1]))  # no axis sigmas: isotropic sigma_px
    write_observations(tmp_path / "back.csv", t)
    back = read_observations(tmp_path / "back.csv")
    np.testing.assert_array_equal(back.sigma_minor_px, t.sigma_minor_px)
    # an older file without the columns: every row isotropic
    p.write_text("image,target_id,col_px,row_px,sigma_px\nA,1,10.5,20.5,0.05\n")
    assert np.all(np.isnan(read_observations(p).covariance_px2()))


def test_an_axis_sigma_out_of_range_is_refused(tmp_path):
    p = tmp_path / "observations.csv"
    p.write_text(
        "image,target_id,col_px,row_px,sigma_px,sigma_minor_px,sigma_major_px,angle_deg\nA,1,1,1,0.05,0,0.05,0\n"
    )
    from facadebench.formats.table import FormatError

    with pytest.raises(
        FormatError, match=r"observations.csv: line 2: sigma_minor_px: 0.0 px is outside .*fix the value"
    ):
        read_observations(p)


def test_the_eccentricity_pass_takes_each_axis_term_out_along_its_axis():
    m = load_sigma_model()
    e = np.array([0.05, 0.0])
    ang = np.array([20.0, 20.0])
    noise = axis_covariance_px2(sigma_minor_px=[0.01, 0.01], sigma_major_px=[0.02, 0.02], angle_deg=ang)
    full = noise + axis_covariance_px2(
        sigma_minor_px=m.minor_eccentricity_scale * e,
        sigma_major_px=m.major_eccentricity_scale * e,
        angle_deg=ang,
    )
    got = covariance_without_eccentricity_px2(full, eccentricity_px=e, angle_deg=ang)
    np.testing.assert_allclose(got, noise, rtol=1e-9, atol=1e-15)
    # a term larger than the covariance leaves the floor, not a negative variance
    tiny = axis_covariance_px2(sigma_minor_px=[1e-4], sigma_major_px=[1e-4], angle_deg=[0.0])
    low = covariance_without_eccentricity_px2(tiny, eccentricity_px=[1.0], angle_deg=[0.0])
    np.testing.assert_allclose(np.linalg.eigvalsh(low[0]), [m.floor_px**2] * 2, rtol=1e-9)
