"""The distortion study's statistics against cases with known answers."""

import math

import numpy as np
import pytest
import scipy.stats

from facadebench.camera import LENS_MODELS, Sensor
from facadebench.scenes import frames
from facadebench.study.distortion_stats import (
    aic,
    bic,
    cv_folds,
    insignificant_params,
    max_abs_correlation,
    pattern_p,
    pattern_p_against,
    pattern_test,
    proj_diff,
    resect,
    sensor_grid,
    verdict,
)

SENSOR = Sensor(width_px=600, height_px=400, pixel_pitch_mm=0.0392)


def pinhole(c_mm=20.0):
    return LENS_MODELS["brown"].printed_prior(20.0, SENSOR).replace(c_mm=c_mm)


def test_proj_diff_of_a_lens_with_itself_is_zero_and_of_a_scaled_focal_length_is_the_scale():
    truth = pinhole()
    same = proj_diff(truth, truth, sensor=SENSOR)
    assert same.rms_px < 1e-9 and same.max_px < 1e-9
    eps = 1e-3
    d = proj_diff(
        pinhole(20.0 * (1 + eps)),
        truth,
        sensor=SENSOR,
        observed_px=[[0, 0], [300, 0], [300, 200], [0, 200]],
        implied_rotation=False,  # the raw comparison in the same camera frame
    )
    # a pinhole whose focal length is (1 + ε) times the truth's images every ray ε times
    # farther from the principal point (the sensor centre): diff = ε (q − centre), exactly
    g = sensor_grid(SENSOR)
    r = eps * np.hypot(g[:, 0] - 300, g[:, 1] - 200)
    assert d.rms_px == pytest.approx(math.sqrt(np.mean(r * r)), rel=1e-6)
    assert d.max_px == pytest.approx(eps * math.hypot(300, 200), rel=1e-6)
    # the hull (the upper-left quarter) reaches the centre at most: its maximum is the corner's
    assert d.hull_max_px == pytest.approx(eps * math.hypot(300, 200), rel=1e-6)
    assert d.hull_rms_px < d.rms_px


def test_proj_diff_sigma_is_the_propagated_focal_length_sigma():
    truth = pinhole()
    cov = np.zeros((len(truth.param_names),) * 2)
    i = truth.param_names.index("c_mm")
    s_c = 0.01  # mm
    cov[i, i] = s_c**2
    d = proj_diff(truth, truth, sensor=SENSOR, cov=cov)
    # ∂q/∂c = (q − centre) / c for a pinhole: the per-point σ is s_c |q − centre| / c
    g = sensor_grid(SENSOR)
    r = s_c / 20.0 * np.hypot(g[:, 0] - 300, g[:, 1] - 200)
    assert d.sigma_px == pytest.approx(math.sqrt(np.mean(r * r)), rel=1e-6)


def _points(n, rng):
    return np.column_stack([rng.uniform(0, SENSOR.width_px, n), rng.uniform(0, SENSOR.height_px, n)])


def test_pattern_p_is_uniform_on_white_noise():
    rng = np.random.default_rng(5)
    seeds = 200
    ps = []
    for _ in range(seeds):
        pix = _points(300, rng)
        sigma = rng.uniform(0.05, 0.2, 300)
        ps.append(pattern_p(pix, rng.normal(size=(300, 2)) * sigma[:, None], sigma, sensor=SENSOR))
    ps = np.array(ps)
    # under H0 the p-value is uniform: the count below 0.05 is Binomial(200, 0.05) (mean 10):
    # inside its two-sided 99.9 % range, and the whole distribution passes a KS test at 0.1 %
    lo, hi = scipy.stats.binom.ppf([0.0005, 0.9995], seeds, 0.05)
    assert lo <= np.sum(ps < 0.05) <= hi
    assert scipy.stats.kstest(ps, "uniform").pvalue > 1e-3


def test_pattern_p_is_uniform_when_every_sigma_is_too_small_by_a_common_factor():
    """Issue 12: the detector's σ of a traced render is 1.2-1.8 x too small (Monte Carlo render
    noise it does not model), and a test with the a-priori σ as exact rejects white noise.  The
    F test's standard errors come from the residuals' own scatter: its p-value stays uniform,
    and the noise scale it measures is the factor."""
    rng = np.random.default_rng(7)
    seeds = 200
    ps, pa, pk, k = [], [], [], []
    for _ in range(seeds):
        pix = _points(300, rng)
        sigma = rng.uniform(0.05, 0.2, 300)
        t = pattern_test(pix, 1.7 * rng.normal(size=(300, 2)) * sigma[:, None], sigma, sensor=SENSOR)
        ps.append(t.p)
        pa.append(t.p_apriori)
        k.append(t.noise_scale)
        # the study's test: the statistic against a scale measured elsewhere (here the true one)
        pk.append(pattern_p_against(t.statistic, t.rank, noise_scale=1.7, noise_dof=math.inf))
    # as test_pattern_p_is_uniform_on_white_noise: Binomial(200, 0.05) range, KS at 0.1 %
    lo, hi = scipy.stats.binom.ppf([0.0005, 0.9995], seeds, 0.05)
    for p in (np.array(ps), np.array(pk)):
        assert lo <= np.sum(p < 0.05) <= hi
        assert scipy.stats.kstest(p, "uniform").pvalue > 1e-3
    # the a-priori χ² test rejects most of them at 1 % (χ²(58) scaled by 1.7² = 2.9)
    assert np.mean(np.array(pa) < 0.01) > 0.9
    # √(W / dof) with dof ≈ 540: relative σ 1/√(2 · 540) = 3 %; the mean of 200 within 1 %
    assert np.mean(k) == pytest.approx(1.7, rel=0.01)


def test_pattern_p_finds_a_radial_pattern_of_a_third_sigma():
    rng = np.random.default_rng(6)
    n = 2000
    pix = _points(n, rng)
    sigma = 0.1
    d = pix - [300, 200]
    rad = np.hypot(d[:, 0], d[:, 1])
    rmax = math.hypot(300, 200)
    # a radial displacement growing with r³ (a missing k3-like term), 0.3 σ RMS over the points:
    # far below what a look at the residuals shows, not below what 2000 of them show
    pattern = (rad / rmax) ** 3
    pattern *= 0.3 * sigma / np.sqrt(np.mean(pattern**2))
    v = rng.normal(size=(n, 2)) * sigma + (d / rad[:, None]) * pattern[:, None]
    assert pattern_p(pix, v, sigma, sensor=SENSOR) < 1e-3


def test_information_criteria_and_folds():
    assert aic(100.0, 5) == 110.0
    assert bic(100.0, 5, 1000) == pytest.approx(100.0 + 5 * math.log(1000))
    assert cv_folds(["a", "b", "c", "d", "e"], 2) == [("a", "c", "e"), ("b", "d")]
    assert cv_folds(["a", "b"], 5) == [("a",), ("b",)]


def test_resect_recovers_a_known_orientation():
    lens = LENS_MODELS["brown"].printed_prior(20.0, SENSOR).replace(k1_per_mm2=2e-4)
    rng = np.random.default_rng(1)
    xyz = np.column_stack([rng.uniform(-1, 1, 12), rng.uniform(-1, 1, 12), rng.uniform(-0.3, 0.3, 12)])
    eo = np.array([0.2, -0.1, 5.0, 0.02, -0.03, 0.4])
    p = frames.camera_from_world(xyz, X0=eo[:3], R_wc=frames.rotation_from_opk(*eo[3:]))
    pix = lens.project(p, sensor=SENSOR)
    got = resect(
        lens, sensor=SENSOR, xyz_m=xyz, pixels_px=pix, start_eo=eo + [0.1, 0.1, -0.2, 0.01, 0.01, -0.02]
    )
    np.testing.assert_allclose(got, eo, atol=1e-8)  # exact data: the solution to solver precision
    assert np.all(np.isnan(resect(lens, sensor=SENSOR, xyz_m=xyz[:2], pixels_px=pix[:2], start_eo=eo)))


def test_correlation_significance_and_verdict():
    C = np.array([[4.0, 1.8, 0.0], [1.8, 1.0, 0.0], [0.0, 0.0, 0.0]])  # third fixed
    assert max_abs_correlation(C) == pytest.approx(0.9)
    assert math.isnan(max_abs_correlation(np.diag([1.0, 0.0])))
    names = ("c", "k1", "k2", "p1")
    got = insignificant_params(
        names, np.array([20.3, 1e-4, 1e-8, 0.0]), np.array([20.0, 0, 0, 0]), np.array([0.01, 1e-5, 1e-8, 0.0])
    )
    assert got == ("k2",)  # t = 30, 10, 1; p1 fixed (σ 0)
    kw = dict(proj_diff_sigma_px=0.01, fit_floor_rms_px=0.001, sigma_px=0.1)
    assert verdict(pattern_p=0.5, proj_diff_rms_px=0.04, **kw) == "adequate"  # below 0.5 σ
    # above 0.5 σ but within twice its predicted σ (a weak network): adequate
    assert verdict(pattern_p=0.5, proj_diff_rms_px=0.15, **{**kw, "proj_diff_sigma_px": 0.08}) == "adequate"
    v = verdict(pattern_p=1e-5, proj_diff_rms_px=0.2, **{**kw, "fit_floor_rms_px": 0.06})
    assert v.startswith("inadequate: ") and "pattern" in v and "projection" in v and "follow" in v
    assert verdict(pattern_p=0.02, proj_diff_rms_px=0.0, **kw) == "adequate"  # p at 0.01 passes


def test_proj_diff_against_a_traced_truth_is_the_noise_free_fit_error():
    from facadebench.camera import TracedLens
    from facadebench.camera.lens_fit import fit_model
    from facadebench.formats.prescription import read_design

    truth = TracedLens.from_settings(read_design("wide-22mm"), focal_mm=20.0)
    g = sensor_grid(SENSOR)
    rays = truth.unproject(g, sensor=SENSOR)
    fitted, err = fit_model("brown", ("c", "radial"), pixels=g, rays=rays, sensor=SENSOR, focal_mm=20.0)
    d = proj_diff(fitted, truth, sensor=SENSOR)
    # the same rays through the same lens: proj_diff is the fit's own error on that grid
    assert d.rms_px == pytest.approx(math.sqrt(np.mean(np.sum(err**2, axis=1))), rel=1e-9)
    assert 0 < d.rms_px < d.max_px


def _turned_fit(tilt_rad):
    """The brown truth of the quick-like SENSOR and its refit (every group) to the truth's rays
    turned by ``tilt_rad`` (a rotation about the x axis): what a self-calibration returns when
    its exterior orientation absorbed that turn (the principal point moves against it)."""
    from facadebench.camera.lens_fit import fit_model, rotate

    paper = LENS_MODELS["brown"].printed_prior(20.0, SENSOR).replace(k1_per_mm2=-2e-4, k2_per_mm4=1e-7)
    g = sensor_grid(SENSOR)
    w0 = np.array([tilt_rad, 0.0, 0.0])
    rays = rotate(paper.unproject(g, sensor=SENSOR), w0)
    groups = ("c", "principal_point", "radial", "decentering")
    fitted, err = fit_model("brown", groups, pixels=g, rays=rays, sensor=SENSOR, focal_mm=20.0)
    return paper, fitted, w0, float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def test_proj_diff_after_the_implied_rotation_does_not_count_a_turned_camera_frame():
    truth, fitted, w0, fit_rms_px = _turned_fit(math.radians(0.3))
    raw = proj_diff(fitted, truth, sensor=SENSOR, implied_rotation=False)
    d = proj_diff(fitted, truth, sensor=SENSOR)
    # 0.3° at c / pitch = 510 px is a 2.7 px shift: the raw comparison sees it (the principal
    # point took it up where the turn is a shift)
    assert raw.rms_px > 2.0
    # after the implied rotation (fitted over the whole grid: no hull given) only what the lens
    # model cannot absorb of the turn remains: at most the refit's own error, which is the
    # difference at the rotation w0 itself (least squares over the rotation can only lower it)
    assert d.rms_px <= fit_rms_px * (1 + 1e-6)
    assert d.rms_px < 0.05 * raw.rms_px
    # the fitted rotation is the turn itself (to 1 %)
    assert np.linalg.norm(np.array(d.implied_rotation_rad) - w0) < 0.01 * np.linalg.norm(w0)


def test_proj_diff_sigma_projects_out_the_rotation_directions():
    truth = pinhole()
    names = truth.param_names
    cov = np.zeros((len(names),) * 2)
    for n in ("xp_mm", "yp_mm"):
        i = names.index(n)
        cov[i, i] = 0.01**2  # mm: 0.26 px of principal point
    raw = proj_diff(truth, truth, sensor=SENSOR, cov=cov, implied_rotation=False)
    d = proj_diff(truth, truth, sensor=SENSOR, cov=cov)
    # a principal-point error shifts every pixel alike: σ = √2 · 0.01 mm / pitch, exactly
    assert raw.sigma_px == pytest.approx(math.sqrt(2) * 0.01 / SENSOR.pixel_pitch_mm, rel=1e-9)
    # a rotation shifts the image by f·δω at the centre, by f·δω / cos²θ at the field angle θ:
    # after the best rotation only that difference remains (θ ≤ 37° on this sensor at 20 mm:
    # a fraction well below a half of the shift)
    assert d.sigma_px < 0.5 * raw.sigma_px
    # a focal-length error is radial: no rotation takes any of it up over the symmetric grid
    i = names.index("c_mm")
    cov_c = np.zeros_like(cov)
    cov_c[i, i] = 0.01**2
    a = proj_diff(truth, truth, sensor=SENSOR, cov=cov_c)
    b = proj_diff(truth, truth, sensor=SENSOR, cov=cov_c, implied_rotation=False)
    assert a.sigma_px == pytest.approx(b.sigma_px, rel=1e-9)


def test_the_study_floor_is_the_lens_verbs_figure_on_a_traced_truth():
    from facadebench.camera import AP_PRESETS, TracedLens
    from facadebench.camera.lens_fit import lens_report
    from facadebench.formats.prescription import read_design
    from facadebench.scenes.scene import load_scene
    from facadebench.study.distortion import fit_floor_rms_px

    sensor = load_scene("quick").camera.sensor
    design = read_design("fisheye-10mm")
    rows = {r.ap: r for r in lens_report(design, sensor).fits}
    truth = TracedLens.from_settings(design)  # as `facadebench lens` traces it
    g = sensor_grid(sensor)
    rays = truth.unproject(g, sensor=sensor, on_failure="nan")
    ok = np.all(np.isfinite(rays), axis=1)
    for preset in ("opencv_fisheye", "opencv_full"):
        model, groups = AP_PRESETS[preset]
        floor = fit_floor_rms_px(
            model, tuple(groups), pixels=g[ok], rays=rays[ok], sensor=sensor, focal_mm=design.efl_mm
        )
        # the same continuation on the same grid: the same figure; the study's rotation
        # freedom can only lower it, and on a centred, symmetric lens it finds nothing to take
        assert floor <= rows[preset].rms_px * (1 + 1e-9)
        assert floor == pytest.approx(rows[preset].rms_px, rel=1e-6)
    # the figures themselves (docs/lenses.md): a fisheye model follows the fisheye to 1e-4 px
    assert rows["opencv_fisheye"].rms_px < 1e-3


def test_the_floor_with_the_rotation_freedom_bounds_every_lens_of_the_model():
    from facadebench.camera.lens_fit import fit_continued, fit_model, rotate
    from facadebench.study.distortion import fit_floor_rms_px

    # the paper-like Brown truth with K3 and decentering; K1–K2 cannot follow the decentering,
    # a turn of the camera frame follows much of it (a tilt is decentering-like)
    truth = (
        LENS_MODELS["brown"]
        .printed_prior(20.0, SENSOR)
        .replace(k1_per_mm2=-2e-4, k2_per_mm4=1e-7, k3_per_mm6=-1e-10, p1_per_mm=2e-5, p2_per_mm=-3e-5)
    )
    g = sensor_grid(SENSOR)
    rays = truth.unproject(g, sensor=SENSOR)
    groups = ("c", "principal_point", "k1_per_mm2", "k2_per_mm4")
    kw = dict(pixels=g, rays=rays, sensor=SENSOR, focal_mm=20.0)
    floor = fit_floor_rms_px("brown", groups, **kw)
    _, e0 = fit_continued("brown", groups, **kw)
    # the rotation can only lower the fixed-frame floor
    assert floor <= math.sqrt(np.mean(np.sum(e0**2, axis=1))) * (1 + 1e-9)
    # every K1–K2 lens, compared after its implied rotation over the whole grid (the floor's
    # grid), differs from the truth by at least the floor: lenses fitted to turned frames
    for tilt in (0.0, 0.002, -0.005):
        lens, _ = fit_model(
            "brown", groups, pixels=g, rays=rotate(rays, [tilt, 0.5 * tilt, 0]), sensor=SENSOR, focal_mm=20.0
        )
        assert floor <= proj_diff(lens, truth, sensor=SENSOR).rms_px * (1 + 1e-6)
