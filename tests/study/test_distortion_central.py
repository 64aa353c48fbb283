"""A traced truth is not central: the distortion study compares lenses at the network's working
distance (issue 12 follow-up; docs/lenses.md "How central is each design", docs/distortion.md).
No renders: the truth's image points come from the traced lens itself."""

import math

import numpy as np
import pytest

from facadebench.camera import LENS_MODELS
from facadebench.scenes.scene import load_scene
from facadebench.study.distortion import fit_floor_rms_px, truth_scene
from facadebench.study.distortion_network import calibration_network
from facadebench.study.distortion_stats import proj_diff, sensor_grid, truth_grid, truth_point_pixels


def _truth(spec):
    """A traced truth exactly as the study sets it on the quick network (f/8, focused at the
    network's median distance, scaled to cover the sensor)."""
    cam = truth_scene(calibration_network(load_scene("quick")), spec).camera
    return cam.lens, cam.sensor


def _diagonal(sensor, n=7):
    t = np.linspace(0.1, 1.0, n)
    return np.stack([(1 + t) * sensor.width_px / 2, (1 + t) * sensor.height_px / 2], -1)


def test_the_chief_ray_of_a_near_point_is_the_direction_from_the_moved_entrance_pupil():
    lens, sensor = _truth("fisheye-10mm")
    pix = _diagonal(sensor)
    u = lens.unproject(pix, sensor=sensor)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for distance_m in (3.5, 6.0):
        p = u * distance_m
        chief = lens.chief_ray_point(p, sensor=sensor).pixel_px
        # the geometry of pupil aberration: the chief ray from p passes the axis where the
        # real entrance pupil of its own field lies (entrance_pupil_shift_mm, a trace from
        # infinity), so it images as the direction from there (fixed point over the field)
        q = p
        for _ in range(4):
            theta = np.degrees(np.arccos(-q[:, 2] / np.linalg.norm(q, axis=1)))
            s_m = 1e-3 * lens.entrance_pupil_shift_mm(theta)
            q = p - np.stack([0 * s_m, 0 * s_m, s_m], -1)
        predicted = lens.project(q, sensor=sensor)
        shift = np.hypot(*(chief - pix).T)
        # two independent traces (the point's chief-ray aiming, the direction's): they agree
        # to the secant iterations' tolerance, 1e-6 px against effects of 0.3–0.5 px
        assert np.max(np.hypot(*(chief - predicted).T)) < 1e-6
        # the size measured in docs/lenses.md: the pupil moves 3.4 mm toward the object at the
        # corner's 72.5° field, 0.52 px at 3.5 m and 0.30 px at 6 m (∝ 1/D, to 2 %)
        assert shift[-1] == pytest.approx(0.517 * 3.5 / distance_m, rel=0.02)
    assert lens.entrance_pupil_shift_mm(72.5) == pytest.approx(-3.40, abs=0.02)
    # the energy centroid (the truth files' image point) of the corner's point: 0.44 px from
    # the direction's projection at 3.5 m, 0.22 px at 6 m (docs/lenses.md's table), to 2 %
    corner = u[-1:]
    for distance_m, measured_px in ((3.5, 0.438), (6.0, 0.222)):
        shift = lens.point_shift_px(corner, distance_m=distance_m, sensor=sensor)
        assert np.hypot(*shift[0]) == pytest.approx(measured_px, rel=0.02)


def test_the_finite_distance_image_of_a_traced_truth_moves_and_of_a_central_lens_does_not():
    lens, sensor = _truth("fisheye-10mm")
    near = truth_grid(lens, sensor=sensor, distance_m=3.5, columns=15)
    far = truth_grid(lens, sensor=sensor, distance_m=6.0, columns=15)
    d_near = np.hypot(*(near.image_px - near.grid_px).T)
    d_far = np.hypot(*(far.image_px - far.grid_px).T)
    # the energy centroid (truth/image_points.csv) of a point at 3.5 m lies up to ~0.44 px
    # from the direction's projection in the corners, at 6 m ~0.22 px (docs/lenses.md): the
    # near and far images of one ray differ by ~10 × the fisheye set's noise (0.022 px)
    assert 0.35 < np.nanmax(d_near) < 0.55
    assert 0.15 < np.nanmax(np.hypot(*(near.image_px - far.image_px).T)) < 0.3
    assert np.nanmax(d_far) < np.nanmax(d_near)
    # a central lens (the paper camera's Brown lens on this sensor) images a point as its
    # direction at any distance: rounding only
    paper = load_scene("paper").camera
    brown = paper.lens.for_sensor(paper.sensor, sensor)
    for distance_m in (0.8, 3.5, 1e4):
        g = truth_grid(brown, sensor=sensor, distance_m=distance_m)
        assert np.max(np.hypot(*(g.image_px - g.grid_px).T)) < 1e-9
        # truth_grid takes a central lens's image of each point to be its grid pixel: the lens's
        # own projection of the points at that distance says the same (the unproject/project
        # round trip of the Brown inverse: to 1e-6 px)
        imaged = truth_point_pixels(brown, g.points_m, sensor=sensor)
        assert np.max(np.hypot(*(imaged - g.grid_px).T)) < 1e-6
        assert np.allclose(np.linalg.norm(g.points_m, axis=1), distance_m, rtol=1e-12)


def test_proj_diff_at_the_working_distance_of_a_fit_at_that_distance_is_its_floor():
    lens, sensor = _truth("fisheye-10mm")
    distance_m = 5.0
    g = truth_grid(lens, sensor=sensor, distance_m=distance_m, columns=21)
    ok = np.all(np.isfinite(g.image_px), axis=1)
    from facadebench.camera.lens_fit import fit_continued

    groups = tuple(LENS_MODELS["opencv_fisheye"].ap_presets["opencv_fisheye"])
    kw = dict(pixels=g.image_px[ok], rays=g.points_m[ok], sensor=sensor, focal_mm=11.1)
    fitted, err = fit_continued("opencv_fisheye", groups, rotation=True, **kw)
    floor = fit_floor_rms_px("opencv_fisheye", groups, **kw)
    assert floor == pytest.approx(math.sqrt(np.mean(np.sum(err**2, axis=1))), rel=1e-9)
    at = proj_diff(fitted, lens, sensor=sensor, grid=g)
    # the same points, the same images, the rotation refitted over the same (whole) grid: the
    # fit's own error (least squares over the rotation can only lower it, to the solver's 1e-6)
    assert at.distance_m == distance_m
    assert at.rms_px <= floor * (1 + 1e-6)
    assert at.rms_px == pytest.approx(floor, rel=1e-3)
    # compared on directions instead, the fitted lens differs by the distance effect: several
    # times its floor (what made proj_diff ≫ noise on the traced truths of --quick)
    direction = proj_diff(fitted, lens, sensor=sensor, columns=21)
    assert direction.rms_px > 3 * at.rms_px


def test_the_working_distance_leaves_a_central_truths_numbers_unchanged():
    sensor = load_scene("quick").camera.sensor
    truth = (
        LENS_MODELS["brown"]
        .printed_prior(20.0, sensor)
        .replace(k1_per_mm2=-2e-4, k2_per_mm4=1e-7, p1_per_mm=2e-5, p2_per_mm=-3e-5)
    )
    g = sensor_grid(sensor)
    rays = truth.unproject(g, sensor=sensor)
    groups = ("c", "principal_point", "k1_per_mm2", "k2_per_mm4")
    from facadebench.camera.lens_fit import fit_model

    fitted, _ = fit_model("brown", groups, pixels=g, rays=rays, sensor=sensor, focal_mm=20.0)
    cov = np.diag([1e-4 if n in fitted.param_names[:3] else 0.0 for n in fitted.param_names])
    observed = g[(g[:, 0] > 200) & (g[:, 0] < 900) & (g[:, 1] > 100) & (g[:, 1] < 600)]
    before = proj_diff(fitted, truth, sensor=sensor, observed_px=observed, cov=cov)
    gd = truth_grid(truth, sensor=sensor, distance_m=5.957)
    after = proj_diff(fitted, truth, sensor=sensor, observed_px=observed, cov=cov, grid=gd)
    for k in ("rms_px", "max_px", "hull_rms_px", "hull_max_px", "sigma_px", "hull_sigma_px"):
        assert getattr(after, k) == pytest.approx(getattr(before, k), abs=1e-9), k
    ok = np.all(np.isfinite(gd.image_px), axis=1)
    f0 = fit_floor_rms_px("brown", groups, pixels=g, rays=rays, sensor=sensor, focal_mm=20.0)
    f1 = fit_floor_rms_px(
        "brown", groups, pixels=gd.image_px[ok], rays=gd.points_m[ok], sensor=sensor, focal_mm=20.0
    )
    # K1–K2 cannot follow the decentering: a floor of some 0.03 px, the same at any distance
    assert f0 > 0.01
    assert f1 == pytest.approx(f0, abs=1e-9)


def test_a_truth_no_central_model_follows_is_inadequate_with_its_size_and_a_central_one_is_unchanged():
    from facadebench.study.distortion import judge_rows
    from facadebench.study.distortion_stats import verdict

    kw = dict(
        pattern_p=0.5, proj_diff_rms_px=0.004, proj_diff_sigma_px=0.003, fit_floor_rms_px=1e-4, sigma_px=0.02
    )
    assert verdict(**kw) == "adequate"
    assert verdict(**kw, noncentral_floor_rms_px=0.001) == "adequate"
    # at 0.5 σ of non-central floor no central model follows the truth: every candidate is
    # inadequate, the reason names the truth's non-centrality and its size
    v = verdict(**kw, noncentral_floor_rms_px=0.012)
    assert v.startswith("inadequate: the truth is not central at this noise") and "0.012 px" in v

    def row(model, sigma0, nc_px, nc_s0):
        return dict(
            truth_lens="t",
            model=model,
            sigma0=sigma0,
            redundancy=200,
            sigma_px=0.02,
            pattern_statistic=30.0,
            pattern_rank=30,
            proj_diff_rms_px=0.004,
            proj_diff_sigma_px=0.003,
            fit_floor_rms_px=1e-4,
            noncentral_floor_rms_px=nc_px,
            noncentral_sigma0=nc_s0,
        )

    # a central truth (the model of the truth leaves 1e-12 px noise-free), or one whose
    # non-central floor is below half the noise: the noise is the best fit's σ0, exactly as
    # before the non-central floor (the parametric truths' numbers do not change)
    for nc_px, nc_s0 in ((1e-12, 1e-12), (0.005, 0.2)):
        judged = judge_rows([row("a", 1.2, nc_px, nc_s0), row("b", 1.3, 0.03, 0.9)])
        assert all(r["noise_scale"] == 1.2 and r["truth_noncentral_model"] == "a" for r in judged)
        assert all(r["verdict"] == "adequate" for r in judged)
    # a truth no central model follows at this noise (0.02 px ≥ 0.5 × 1.3 × 0.02 px): the
    # noise-free fit's σ0 is its share of σ0² (1.3² = 1.2² + 0.5²), the measured noise what
    # remains, and every model is inadequate for it, with its size
    judged = judge_rows([row("a", 1.3, 0.02, 0.5), row("b", 1.4, 0.03, 0.9)])
    assert judged[0]["noise_scale"] == pytest.approx(1.2, rel=1e-12)
    assert judged[0]["noise_px"] == pytest.approx(0.024, rel=1e-12)
    assert all(r["truth_noncentral_px"] == 0.02 for r in judged)
    assert all("the truth is not central at this noise" in r["verdict"] for r in judged)


def test_the_noncentral_floor_of_a_central_truth_is_zero_and_a_failed_one_says_why(tmp_path, monkeypatch):
    from facadebench.adjust import solver
    from facadebench.adjust.synthetic import synthetic_network
    from facadebench.render.imageset import resolve_scene
    from facadebench.render.truth_files import write_truth
    from facadebench.study.distortion import noncentral_floor

    # the quick preset's truth files (no render) and a noisy self-calibrating adjustment of its
    # stations with the truth's own model (Brown): 0.05 px of image noise
    scene = resolve_scene(load_scene("quick"))
    write_truth(scene, scene.station_names, tmp_path)
    problem, _ = synthetic_network(
        scene, control="case1", ap="brown", sigma_px=0.05, rng=np.random.default_rng(3)
    )
    res = solver.adjust(problem)
    assert res.ok
    nc = noncentral_floor(res, tmp_path)
    # a central truth: its image points are its projections, which its own model follows
    # exactly from the noisy solution: a floor of rounding and the solver's stop rule (1e-6 σ
    # steps of 0.05 px: far below 1e-5 px), against 0.04–0.2 px of a traced truth's
    # near–far effect (docs/lenses.md)
    assert nc.reason == "" and nc.rms_px < 1e-5 and nc.sigma0 < 1e-3

    # an adjustment that cannot be made is a result with its reason, not a silent NaN
    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(solver, "adjust", singular)
    nc = noncentral_floor(res, tmp_path)
    assert math.isnan(nc.rms_px) and math.isnan(nc.sigma0)
    assert nc.reason == "the noise-free adjustment failed: Singular matrix"
