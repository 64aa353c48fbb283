"""Convergence that is checked: a run counts as converged only when, at its solution, the scaled
gradient, the Gauss–Newton step and the cost decrease it predicts all meet their tolerances.

A stop rule that measures a *damped* step (or a damped step's cost change) can fire far from
the minimum when the damping is large: the steps are tiny because λ is, not because the
estimates are at the minimum.  Such a stall is a failure with its cause (the stop rule, the
damping history, the most correlated parameters), in the result, in ``adjustment.json`` and in
the exit status; every run that does converge passes the check with the same estimates.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from facadebench.adjust.io import AdjustError, run_adjustment
from facadebench.adjust.solver import SolverOptions, adjust
from facadebench.adjust.synthetic import synthetic_network, write_image_set
from facadebench.scenes.scene import load_scene, preset_path

#: the check switched off: what the solver reported before it existed
UNCHECKED = dict(gtol=np.inf, check_step_sigma=np.inf, check_decrease=np.inf)


@pytest.fixture(scope="module")
def network():
    scene = load_scene("quick")
    return synthetic_network(
        scene,
        stations=["ST1", "ST3", "ST5"],
        control="case1",
        ap="brown",
        sigma_px=0.1,
        rng=np.random.default_rng(4),
    )


# A stop rule fired at a huge damping: (a) the "next update below xtol" rule on the first,
# damped step (λ = 1e10 makes it ~1e-10 of the Gauss-Newton step: 5e-8 σ), (b) the "relative
# cost decrease below ftol" rule after one damped step (λ = 1e4, ftol 1e-3).
STALLS = {
    "xtol-at-huge-damping": dict(lambda_initial=1e10),
    "ftol-at-huge-damping": dict(lambda_initial=1e4, ftol=1e-3),
}


@pytest.mark.parametrize("stall", list(STALLS), ids=list(STALLS))
def test_a_stop_rule_that_fires_while_the_cost_can_still_fall_is_a_failure(network, stall):
    problem, truth = network
    opts = SolverOptions(**STALLS[stall])
    # without the check the run is reported converged, σ0 far above 1 (the initial values are
    # 2 cm / 0.6° off: the stall this test is about)
    unchecked = adjust(problem, dataclasses.replace(opts, **UNCHECKED))
    assert unchecked.ok and unchecked.sigma0 > 50
    res = adjust(problem, opts)
    assert not res.ok
    assert res.reason.startswith("stalled, not converged: the stop rule fired (")
    cause = res.cause
    assert cause["stop_rule"] == unchecked.convergence
    # the cost could still fall by most of itself: vᵀPv = σ0² r with σ0 > 50, its minimum ≈ r
    assert cause["check"]["decrease"] > 0.5 * unchecked.sigma0**2 * unchecked.redundancy_total
    assert cause["check"]["gradient"] > opts.gtol and cause["check"]["step_sigma"] > opts.check_step_sigma
    assert len(cause["damping"]) == unchecked.iterations and all(lam >= 1e3 for lam in cause["damping"])
    a, b, r = cause["correlated"][0]
    assert isinstance(a, str) and isinstance(b, str) and 0 < abs(r) <= 1
    assert "most correlated" in res.reason
    # the damping of the accepted steps, or (the xtol rule on the first step) none accepted
    assert "damping λ" in res.reason and ("no step accepted" in res.reason) == (not cause["damping"])


def test_a_converged_run_passes_the_check_with_the_same_estimates(network):
    problem, truth = network
    res = adjust(problem)
    assert res.ok, res.reason
    chk = res.convergence_check
    # at a minimum the three measures are rounding noise (observed: gradient ~1e-8, step ~1e-6 σ,
    # decrease ~1e-14), decades below the tolerances (1e-3, 1e-2 σ, 1e-3)
    assert chk["gradient"] < 1e-5 and chk["step_sigma"] < 1e-3 and chk["decrease"] < 1e-8
    # the check only tests the solution: the estimates are those of the unchecked run
    unchecked = adjust(problem, SolverOptions(**UNCHECKED))
    assert np.array_equal(res.xyz, unchecked.xyz) and res.sigma0 == unchecked.sigma0
    # and the solution is the truth within its σ: 3 images, ~17 check points × 3 axes,
    # P(any |z| > 5) ≈ 3e-5
    check = ~problem.points.is_control
    z = (res.xyz[check] - truth.xyz[check]) / res.point_sigma(posterior=False)[check]
    assert np.abs(z).max() < 5


def test_no_convergence_names_its_cause(network):
    problem, _ = network
    res = adjust(problem, SolverOptions(max_iterations=2, staged_fallback=False))
    assert not res.ok and res.reason.startswith("did not converge in 2 iterations")
    assert "damping λ" in res.reason and "most correlated" in res.reason
    assert res.cause["stop_rule"] == "did not converge in 2 iterations"
    # two LM steps from 2 cm off: not yet at the minimum by the check's measure
    assert len(res.cause["damping"]) == 2 and res.cause["check"]["decrease"] > SolverOptions().check_decrease


def test_a_stalled_adjustment_is_a_failure_in_adjustment_json(network, tmp_path):
    problem, _ = network
    d = tmp_path / "set"
    write_image_set(problem, d, scene_toml=preset_path("quick"))
    out = tmp_path / "adj"
    run_adjustment(d, control="case1", out=out)  # a converged run first: its four files
    assert (out / "points.csv").is_file()
    with pytest.raises(AdjustError) as e:
        run_adjustment(d, control="case1", out=out, options=SolverOptions(lambda_initial=1e10))
    assert str(e.value).startswith("adjustment failed: stalled, not converged") and "\n" not in str(e.value)
    meta = json.loads((out / "adjustment.json").read_text())
    assert meta["ok"] is False and meta["reason"].startswith("stalled, not converged")
    assert set(meta["cause"]) == {"stop_rule", "check", "damping", "correlated", "correlated_camera"}
    assert meta["inputs"]["sha256"]["observations.csv"]
    # the earlier run's other files are not results of this one
    assert not any((out / n).exists() for n in ("points.csv", "residuals.csv", "report.md"))


@pytest.mark.slow  # renders two stations of the paper preset at half resolution (~20 s)
def test_the_issue_case_on_real_detections_is_judged_by_the_check(tmp_path, capsys):
    """The issue's case: two rendered images (paper ST6, ST8), control on one side only.  With
    the detector's earlier (understated) σ, LM raised λ to 1e8 where the Gauss-Newton step
    left the region the linearisation holds in, and the "largest update below xtol" rule fired
    on the damped step: σ0 ≈ 290, check points 0.67 m off, reported converged, exit 0.  With
    the calibrated σ (detect.sigma) the same images converge for real (σ0 ≈ 1.09).  Either
    way the check must judge it: a false convergence (σ0 > 100 unchecked) fails as stalled,
    in the file and the exit status; a true one passes with the estimates unchanged.  (The
    stall itself is reproduced deterministically by the synthetic tests above.)"""
    from facadebench.adjust.io import build_problem
    from facadebench.detect.observations import detect_folder
    from facadebench.formats.control_points import read_control_points, write_control_points
    from facadebench.render.imageset import render_image_set
    from facadebench.study.cli import main
    from facadebench.study.evaluate import read_truth_targets

    d = tmp_path / "set"
    render_image_set(
        load_scene("paper"), d, stations=["ST6", "ST8"], resolution_scale=0.5, spp=8, progress=False
    )
    detect_folder(d, progress=False)
    cp = read_control_points(d / "survey" / "control_points.csv")
    left = tmp_path / "left.csv"
    write_control_points(left, cp.select(cp.xyz_m[:, 0] < np.median(cp.xyz_m[:, 0])))

    problem, _ = build_problem(d, control_points=left, ap="brown")
    unchecked = adjust(problem, SolverOptions(weak="drop", **UNCHECKED))
    checked = adjust(problem, SolverOptions(weak="drop"))
    t = read_truth_targets(d)
    truth = dict(zip(t.ids.tolist(), t.xyz_m))
    pts = problem.points
    check = ~pts.is_control & unchecked.adjusted_points
    err = np.array([unchecked.xyz[k] - truth[int(pts.ids[k])] for k in np.flatnonzero(check)])
    rmse_m = float(np.sqrt((err**2).sum(axis=1).mean()))
    out = tmp_path / "adj"
    status = main(["adjust", str(d), "--control-points", str(left), "--weak", "drop", "-o", str(out), "-q"])
    meta = json.loads((out / "adjustment.json").read_text())
    if unchecked.ok and unchecked.sigma0 > 100:  # a false convergence: the check must catch it
        assert rmse_m > 0.2  # check points far off the truth (0.67 m in the issue)
        assert not checked.ok and checked.reason.startswith("stalled, not converged")
        assert status == 2
        err_line = capsys.readouterr().err.strip()
        assert err_line.startswith("facadebench: adjustment failed: stalled, not converged")
        assert "\n" not in err_line
        assert meta["ok"] is False and meta["cause"]["check"]["decrease"] > 1e3
        assert max(meta["cause"]["damping"]) >= 1e6  # the stall happened at huge damping
        assert not (out / "points.csv").exists()
    else:  # a true convergence: the check passes it, estimates unchanged, statistics sane
        assert unchecked.ok and checked.ok and status == 0 and meta["ok"] is True
        np.testing.assert_allclose(checked.xyz, unchecked.xyz, rtol=0, atol=1e-9)
        # σ0 with a redundancy of 57 has a sampling error of 1/sqrt(2·57) ≈ 9 %; 0.7-1.5 also
        # allows the detector σ model's ±10 % and the eccentricity left in the centres
        # (measured: 1.09)
        assert 0.7 < checked.sigma0 < 1.5
        # check points at the mm level (measured 0.64 mm RMS), three orders below the 0.67 m of
        # the false convergence
        assert rmse_m < 0.005


def test_a_warm_start_from_a_converged_result_is_that_result(network):
    """``AdjustmentResult.warm_start``: the orientations and points of a converged run as initial
    values; adjusted again, the run starts at its minimum (the same estimates to far below
    their σ, in fewer iterations), and the problem it came from is unchanged."""
    problem, _ = network
    before = problem.images.X0.copy()
    first = adjust(problem)
    assert first.ok
    warm = first.warm_start()
    assert np.array_equal(problem.images.X0, before)  # a new problem, nothing changed in place
    np.testing.assert_array_equal(warm.images.X0, first.eo[:, :3])
    np.testing.assert_array_equal(warm.points.xyz, first.xyz)
    again = adjust(warm)
    assert again.ok
    # the camera restarts from its nominal values, the rest from the minimum: the estimates
    # agree to 1e-3 of their σ (the solver's own tolerance is far below that)
    dx = np.abs(again.xyz - first.xyz) / first.point_sigma()
    assert np.nanmax(dx) < 1e-3
    assert again.iterations < first.iterations


def test_a_failure_names_its_correlated_camera_parameters_by_camera_and_name(network):
    problem, _ = network
    res = adjust(problem, SolverOptions(**STALLS["xtol-at-huge-damping"]))
    pairs = res.cause["correlated_camera"]
    assert pairs and all(set(e) == {"camera", "param", "partner", "r"} for e in pairs)
    names = problem.cameras[0].param_names
    assert all(e["camera"] == 0 and e["param"] in names and abs(e["r"]) <= 1 + 1e-9 for e in pairs)
