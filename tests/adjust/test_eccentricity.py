"""The eccentricity second pass (adjust/eccentricity.py, issue 16 item 4): the corrections
against an independent construction, the σ without the eccentricity term, and on rendered
detections of the quick preset against the truth image points."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from facadebench.adjust.eccentricity import (
    adjust_with_eccentricity,
    eccentricity_corrections_px,
    point_normals,
)
from facadebench.adjust.solver import SolverOptions, adjust
from facadebench.adjust.synthetic import synthetic_network
from facadebench.detect.bias import distort_points
from facadebench.detect.conic import ellipse_from_conic, fit_ellipse_direct
from facadebench.detect.sigma import load_sigma_model, sigma_without_eccentricity_px
from facadebench.scenes import frames
from facadebench.scenes.scene import load_scene


def test_point_normals_of_a_plane_are_its_normal():
    rng = np.random.default_rng(1)
    n = np.array([0.2, -0.5, 0.8])
    n /= np.linalg.norm(n)
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    st = rng.uniform(-3, 3, (30, 2))
    X = st[:, :1] * u + st[:, 1:] * v + np.array([1.0, 2.0, 3.0])
    X[4] = np.nan
    N = point_normals(X)
    ok = np.isfinite(N).all(axis=1)
    assert not ok[4] and ok.sum() == 29
    # exact points on a plane: the fit's normal is the plane's to rounding (|cos| = 1)
    np.testing.assert_allclose(np.abs(N[ok] @ n), 1.0, atol=1e-12)


def test_sigma_without_eccentricity_removes_exactly_the_models_term():
    m = load_sigma_model()
    a, b, s_fit = np.array([6.0, 8.0, 5.0]), np.array([4.0, 3.0, 5.0]), np.array([0.01, 0.02, 0.005])
    e = np.array([0.05, 0.1, 0.0])
    rms = np.array([0.05, 0.06, 0.03])
    full = m.sigma_px(sigma_fit_px=s_fit, rms_px=rms, a_px=a, b_px=b, eccentricity_px=e)
    without = m.sigma_px(sigma_fit_px=s_fit, rms_px=rms, a_px=a, b_px=b, eccentricity_px=np.zeros(3))
    np.testing.assert_allclose(sigma_without_eccentricity_px(full, eccentricity_px=e), without, rtol=1e-12)
    # never below the model's floor (a σ smaller than the term it is said to contain)
    assert sigma_without_eccentricity_px([1e-6], eccentricity_px=[1.0])[0] == pytest.approx(m.floor_px)


def test_corrections_match_the_dense_projection_of_each_dot():
    """At the true state, each correction is the image of the dot's centre minus the centre of
    the ellipse fitted to 400 projected points of the dot's rim (pinhole image, then distorted
    like the detector's real image): an independent construction of the same quantity."""
    scene = load_scene("quick")
    problem, truth = synthetic_network(scene, sigma_px=1e-6, perturb=False, control_noise=False)
    # the state a result carries, at the truth (no adjustment: the construction is tested)
    res = SimpleNamespace(xyz=truth.xyz, eo=truth.eo, lenses=(truth.lens,))
    r_m = scene.targets.dot_radius_m
    corr, ecc = eccentricity_corrections_px(problem, res, dot_radius_m=r_m)
    # the facade is a plane: its normal from every true point
    X = truth.xyz
    _, sv, Vt = np.linalg.svd(X - X.mean(axis=0))
    assert sv[-1] < 1e-9  # planar (the precondition of taking one normal)
    n = Vt[-1]
    u = np.cross(n, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    lens, sensor = truth.lens, problem.cameras[0].sensor
    o = problem.observations
    expected = np.empty((len(o), 2))
    for i in range(len(o)):
        m, j = int(o.image[i]), int(o.point[i])
        R = frames.rotation_from_opk(*truth.eo[m, 3:])
        rim = X[j] + r_m * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
        q = lens.project_pinhole((rim - truth.eo[m, :3]) @ R, sensor=sensor)
        cx, cy, *_ = ellipse_from_conic(fit_ellipse_direct(q[:, 0], q[:, 1]))
        c = lens.project_pinhole((X[j] - truth.eo[m, :3]) @ R, sensor=sensor)
        d = distort_points(lens, sensor, np.array([[cx, cy], c]))
        expected[i] = d[1] - d[0]
    L = np.linalg.norm(expected, axis=1)
    assert 0.005 < np.sqrt(np.mean(L**2)) < 0.2  # a real correction (quick: about 0.015 px)
    # both constructions are exact: 1e-7 px is rounding of the 400-point fit, five orders
    # below the correction
    np.testing.assert_allclose(corr, expected, atol=1e-7)
    assert np.all(ecc > 0)


@pytest.mark.slow  # renders the quick preset's three stations (1200 x 800 px, 8 spp: ~10 s)
def test_on_rendered_quick_the_corrected_centres_are_closer_to_the_truth(tmp_path):
    """Real detections: the default centre carries the eccentricity bias; after the second pass
    the centres are closer to the truth image points, the bias along the correction is gone,
    and adjustment.json records the pass."""
    from facadebench.adjust.io import build_problem
    from facadebench.detect.observations import detect_folder
    from facadebench.formats.image_points import read_image_points
    from facadebench.render.imageset import render_image_set
    from facadebench.study.cli import main

    d = tmp_path / "set"
    scene = load_scene("quick")
    render_image_set(scene, d, spp=8, progress=False)
    detect_folder(d, progress=False)
    problem, _ = build_problem(d, control="case1", ap="brown")
    opts = SolverOptions(weak="drop")
    first = adjust(problem, opts)
    ep = adjust_with_eccentricity(
        problem, first, dot_radius_m=scene.targets.dot_radius_m, solve=lambda p: adjust(p, opts)
    )
    assert ep.result.ok
    tp = read_image_points(d / "truth" / "image_points.csv")
    truth = {(n, int(i)): (c, r) for n, i, c, r in zip(tp.image, tp.target_id, tp.col_px, tp.row_px)}
    o, names, ids = problem.observations, problem.images.names, problem.points.ids
    T = np.array([truth[(names[m], int(ids[j]))] for m, j in zip(o.image, o.point)])
    raw, cor = o.pixel - T, o.pixel + ep.correction_px - T
    L = np.linalg.norm(ep.correction_px, axis=1)
    rms_corr = np.sqrt(np.mean(L**2))
    unit = ep.correction_px / L[:, None]
    # the known bias: the raw centres lie on average most of a correction's length behind the
    # truth along the correction (measured -0.0116 px against an RMS correction of 0.0150 px;
    # the mean of 60 errors of ~0.025 px has a standard error of 0.0032 px); after it, less
    # than a quarter of the correction is left (measured 0.0015 px)
    assert np.mean(np.sum(raw * unit, axis=1)) < -0.5 * rms_corr
    assert abs(np.mean(np.sum(cor * unit, axis=1))) < 0.25 * rms_corr
    # and the RMS error to the truth falls (measured 0.0276 -> 0.0250 px: the bias removed in
    # quadrature from the detector's random error of about 0.024 px)
    rms = lambda e: np.sqrt(np.mean(np.sum(e**2, axis=1)))  # noqa: E731
    assert rms(cor) < rms(raw)
    # σ without the eccentricity term is smaller where a term was removed
    assert np.all(ep.sigma_px <= o.sigma_px + 1e-15) and np.mean(ep.sigma_px) < np.mean(o.sigma_px)
    # σ0 with the correct lens model (brown), at the 8 spp the σ model was fitted at: the issue's
    # [0.9, 1.1] after the second pass (measured 0.83 before, 0.98 after; redundancy ~ 60 gives
    # σ0 a sampling error of 9 %, the σ model is checked to ±10 %)
    assert first.sigma0 < ep.result.sigma0
    assert 0.9 <= ep.result.sigma0 <= 1.1

    # the stage (the CLI's --eccentricity) writes the pass's statistics
    out = tmp_path / "adj"
    assert (
        main(
            [
                "adjust",
                str(d),
                "--control",
                "case1",
                "--ap",
                "brown",
                "--weak",
                "drop",
                "--eccentricity",
                "-o",
                str(out),
                "-q",
            ]
        )
        == 0
    )
    e = json.loads((out / "adjustment.json").read_text())["eccentricity"]
    assert e["applied"] is True and e["n_corrected"] == len(o)
    assert e["rms_correction_px"] == pytest.approx(rms_corr, rel=1e-6)
    assert e["sigma0_after"] == pytest.approx(ep.result.sigma0, rel=1e-6)
    assert f"| eccentricity corrected | {len(o)} observations" in (out / "report.md").read_text()


def test_the_paper_study_corrects_by_default_and_not_with_the_flag(tmp_path):
    from facadebench.study.cli import build_parser
    from facadebench.study.paper import StudyConfig, paper_jobs

    scene = load_scene("quick")
    on = paper_jobs(
        scene,
        tmp_path / "set",
        tmp_path / "adj",
        StudyConfig(scene="quick", cases=("case1",), pairs=(("ST1", "ST3"),)),
    )
    off = paper_jobs(
        scene,
        tmp_path / "set",
        tmp_path / "adj",
        StudyConfig(scene="quick", cases=("case1",), pairs=(("ST1", "ST3"),), eccentricity=False),
    )
    assert on and all(j["eccentricity"] is True for j in on)
    assert all(j["eccentricity"] is False for j in off)
    args = build_parser().parse_args(["study", "paper", "-o", str(tmp_path / "s"), "--no-eccentricity"])
    assert args.no_eccentricity is True


def test_eccentricity_without_the_scene_file_is_one_line_naming_it(tmp_path):
    from facadebench.adjust.io import AdjustError, run_adjustment
    from facadebench.adjust.synthetic import write_image_set

    scene = load_scene("quick")
    problem, _ = synthetic_network(scene, sigma_px=0.02, rng=np.random.default_rng(3))
    d = tmp_path / "set"
    write_image_set(problem, d)  # no scene.toml: the dot radius is unknown
    with pytest.raises(AdjustError) as e:
        run_adjustment(d, ap="none", out=tmp_path / "adj", eccentricity=True)
    msg = str(e.value)
    assert "scene.toml" in msg and "--eccentricity" in msg and "\n" not in msg
    assert not (tmp_path / "adj").exists()  # nothing written
    run_adjustment(d, ap="none", out=tmp_path / "adj")  # and without the pass it adjusts
