"""The distortion study end to end on a reduced ``--quick`` (issue 12, "What must come out")."""

import csv
import json
import math

import pytest
import scipy.stats

from facadebench.formats.distortion_results import read_distortion_results
from facadebench.study.cli import main
from facadebench.study.distortion import QUICK, RESULT_COLUMNS, DistortionConfig, run_distortion_study
from facadebench.study.executor import LocalExecutor

# two parametric truths (brown: the paper camera's lens; opencv: the rational lens), the
# model of each truth and one that cannot follow the rational lens; 16 spp (--quick's), 2
# folds.  At 8 spp opencv-8 on the rational truth does not converge in 50 iterations on this
# nine-image network (k1 and k4 correlated +1.0000: the rational terms' valley), a listed
# failure with that reason; at 16 spp it converges.
# SINGULAR: K1-K2 with P3, P4 free but P1, P2 fixed at 0 (P3, P4 scale them: zero columns):
# a singular set, reduced to K1-K2 by fixing what the singularity names (--ap auto's first rule)
SINGULAR = "brown:c+principal_point+k1_per_mm2+k2_per_mm4+p3_per_mm2+p4_per_mm4"
CONFIG = DistortionConfig(
    scene="quick",
    truths=("brown", "opencv"),
    models=("brown-k1k3p1p2", "opencv-8", "brown-k1k2", SINGULAR),
    spp=16,
    folds=2,
)


def _run(tmp_path_factory, name: str, config: DistortionConfig):
    """(output folder, result) of the study ``config`` run from nothing in a new folder."""
    out = tmp_path_factory.mktemp(name)
    with LocalExecutor(2) as ex:
        res = run_distortion_study(config, out, progress=False, executor=ex)
    return out, res


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return _run(tmp_path_factory, "distortion", CONFIG)


def _rows(out):
    return read_distortion_results(out / "results.csv")


def _detail(out, truth, model):
    """The judged row of (truth, model) in its fit's row.json (the fit folder's name is the
    label made safe for a file name)."""
    for path in out.glob("truths/*/fits/*/row.json"):
        row = json.loads(path.read_text())["row"]
        if row["truth_lens"] == truth and row["model"] == model:
            return row
    raise AssertionError(f"no row.json of {truth} / {model}")


@pytest.mark.slow
def test_results_csv_has_exactly_the_columns_and_every_pair(study):
    out, res = study
    with open(out / "results.csv") as f:
        assert tuple(next(csv.reader(f))) == RESULT_COLUMNS
    rows = _rows(out)
    assert {(r["truth_lens"], r["model"]) for r in rows} == {
        (t, m) for t in CONFIG.truths for m in CONFIG.models
    }
    assert not res.failures
    report = (out / "report.md").read_text()
    assert "Noise level of the images" in report and "Smallest adequate model per truth" in report
    for t in CONFIG.truths:
        for fig in (f"residuals_{t}_good.png", f"proj_diff_{t}.png", f"distortion_curve_{t}.png"):
            assert (out / "figures" / fig).is_file()


@pytest.mark.slow
@pytest.mark.parametrize("truth,model", [("brown", "brown-k1k3p1p2"), ("opencv", "opencv-8")])
def test_a_model_on_its_own_truth_is_adequate_within_its_predicted_sigma(study, truth, model):
    out, _ = study
    r = _detail(out, truth, model)
    assert r["verdict"] == "adequate", r["verdict"]
    # the lens differs from the truth by what the noise explains: the difference's σ is the
    # parameter covariance (a-posteriori) propagated through the projection's Jacobian on the
    # grid; within twice it
    assert r["proj_diff_rms_px"] <= 2 * r["proj_diff_sigma_px"]
    # mean NEES of the check points when the covariance is right: its mean is 3 whatever the
    # correlations, its spread is not.  The check points share the datum of the same eight
    # control points, so their errors are correlated and χ²(3n)/n (independent points) is
    # far too narrow (tests/study/test_real_statistics.py measures Monte-Carlo bands of
    # 1.3-6.1 on quick); the widest case, errors common to every check point, makes it χ²(3).
    # Its two-sided 99 % band holds for any correlation between those extremes (measured
    # here: 1.37 for opencv-8, 4.05 for brown-k1k3p1p2 at 8 spp).
    lo, hi = scipy.stats.chi2.ppf([0.005, 0.995], 3)
    assert lo <= r["check_nees"] <= hi


@pytest.mark.slow
def test_a_model_that_cannot_follow_the_truth_is_inadequate_and_the_pattern_says_so(study):
    out, _ = study
    r = _detail(out, "opencv", "brown-k1k2")
    assert r["verdict"].startswith("inadequate") and "pattern" in r["verdict"]
    assert r["pattern_p"] < 0.01


@pytest.mark.slow
def test_a_singular_candidate_set_becomes_a_reduced_fit_with_its_removals(study):
    """Issue 12 (with issue 16's --ap auto): P3, P4 free while P1 = P2 = 0 are undetermined on
    their own; the fit fixes both (each named by the singularity) and is K1-K2's fit, reported
    with the removals, not a failure."""
    out, res = study
    assert not [f for f in res.failures if f.get("model") == SINGULAR]
    for truth in CONFIG.truths:
        r, k1k2 = _detail(out, truth, SINGULAR), _detail(out, truth, "brown-k1k2")
        assert [a["parameter"] for a in r["ap_removals"]] == ["p3_per_mm2", "p4_per_mm4"]
        assert all("singular" in a["reason"] for a in r["ap_removals"])
        assert r["n_params"] == k1k2["n_params"] == 5
        # the same free set on the same observations from the same start: the same adjustment
        assert r["sigma0"] == pytest.approx(k1k2["sigma0"], rel=1e-9)
        assert r["fit_floor_rms_px"] == pytest.approx(k1k2["fit_floor_rms_px"], rel=1e-6)
    assert "p3_per_mm2 fixed" in (out / "report.md").read_text()


# the traced wide-angle at its whole field (wide-22mm scaled to 13.6 mm, f/8, focused on the
# network) on --quick's network (9 x 6 targets, views turned toward the sensor's corners, the
# traced truth at 64 spp), K1-K2 and a model that follows the lens; 2 folds
WIDE = DistortionConfig(
    **{**QUICK, "folds": 2},
    truths=("wide-22mm@13.6",),
    models=("brown-k1k2", "opencv-8"),
)


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    return _run(tmp_path_factory, "distortion_wide", WIDE)


@pytest.mark.slow
def test_k1k2_on_the_traced_wide_angle_is_inadequate_and_pattern_p_says_so(wide):
    """Issue 12: "K1-K2 only on the traced wide-angle is inadequate, and pattern_p says so".
    K1-K2's misfit of the design over its whole field is 0.008 px RMS noise-free (its floor),
    most of it toward the sensor's corners: the pattern test sees it only where the images put
    targets there (the turned views), with enough points (9 x 6 targets) and little enough
    noise (64 spp: σ_noise about 0.013 px; at 16 spp 0.022-0.028 px and pattern_p 0.03-0.9,
    docs/distortion.md "K1-K2 on the traced wide-angle").  opencv-8 follows the lens
    (floor 0.002 px) and its residuals show no pattern on the same images."""
    out, res = wide
    assert not res.failures
    k1k2, o8 = _detail(out, "wide-22mm@13.6", "brown-k1k2"), _detail(out, "wide-22mm@13.6", "opencv-8")
    # the noise is the measured one (σ0 of the best fit, here opencv-8's)
    assert o8["noise_model"] == "opencv-8" and 0.9 <= o8["noise_scale"] < 1.5
    assert k1k2["fit_floor_rms_px"] > 2 * o8["fit_floor_rms_px"]
    assert k1k2["verdict"].startswith("inadequate") and "pattern" in k1k2["verdict"], k1k2["verdict"]
    assert k1k2["pattern_p"] < 0.01
    assert o8["pattern_p"] >= 0.01
    for r in (k1k2, o8):
        assert r["fit_floor_rms_px"] <= r["proj_diff_rms_px"]


@pytest.mark.slow
def test_noise_only_adds_to_the_fit_floor(study):
    out, _ = study
    for r in _rows(out):
        # the noise-free fit on the same grid is the least-squares best of the model there
        assert float(r["fit_floor_rms_px"]) <= float(r["proj_diff_rms_px"]), r


@pytest.mark.slow
@pytest.mark.parametrize("truth,model", [("brown", "brown-k1k3p1p2"), ("opencv", "opencv-8")])
def test_a_central_truth_has_no_noncentral_floor_and_is_compared_at_the_working_distance(study, truth, model):
    out, _ = study
    r = _detail(out, truth, model)
    # the model of a central truth fitted to the network's noise-free truth image points: the
    # residuals vanish but for opencv-8's weak a-priori σ of 1 on k4–k6, which holds the
    # rational terms 0.2–0.4 from 0 (measured 4e-5 px); far below the noise (0.01 px)
    assert r["noncentral_floor_rms_px"] < 1e-4
    assert r["truth_noncentral_px"] <= r["noncentral_floor_rms_px"]
    # and the noise is the best fit's σ0 itself (the truth is central at this noise)
    assert r["noise_scale"] == r["noise_scale_fit"]
    # the working distance: the median of the observed targets' distances on the quick
    # network (stations at ~6 m, the near ring at 0.6 × that)
    assert 3.0 < r["proj_diff_distance_m"] < 7.0


@pytest.mark.slow
def test_a_rerun_reuses_every_fit_and_a_truth_that_cannot_render_is_a_listed_failure(study, monkeypatch):
    out, res = study
    marks = {p: p.stat().st_mtime_ns for p in out.glob("truths/*/fits/*/adjustment/adjustment.json")}
    from facadebench.render import imageset

    real = imageset.render_image_set

    def render(scene, folder, **kw):
        if scene.camera.lens.name == "opencv":
            raise imageset.RenderError(f"{folder}: cannot render this lens here")
        return real(scene, folder, **kw)

    monkeypatch.setattr(imageset, "render_image_set", render)
    with LocalExecutor(1) as ex:
        again = run_distortion_study(CONFIG, out, progress=False, executor=ex)
    assert [f["truth_lens"] for f in again.failures] == ["opencv"]
    assert "cannot render" in again.failures[0]["reason"]
    brown = [r for r in res.rows if r["truth_lens"] == "brown"]
    assert list(again.rows) == brown  # the same rows, from the records
    for p, t in marks.items():
        assert p.stat().st_mtime_ns == t  # no fit was run again
    assert "cannot render" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--truth", "nosuchlens"], "truth 'nosuchlens': unknown lens"),
        (["--models", "brown:nosuchgroup"], "no group or parameter 'nosuchgroup'"),
        (["--folds", "1"], "folds: must be >= 2"),
        (["--cases", "case1,case2"], "one control case"),
        (["--truth", "wide-22mm@scene:f1"], "no faster than f/2.87"),
        (["--truth", "wide-22mm:focus=near"], "option :focus=near is neither"),
        (["--truth", "brown:f8"], "sets a traced truth's aperture or focus"),
    ],
)
def test_bad_study_input_is_one_line(tmp_path, capsys, args, needle):
    assert main(["study", "distortion", "-o", str(tmp_path / "o"), "--quick", "-q", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_a_traced_truth_is_stopped_down_and_focused_on_the_network():
    import numpy as np

    from facadebench.scenes.scene import load_scene
    from facadebench.study.distortion import TRUTH_F_NUMBER, focus_distance_m, truth_scene
    from facadebench.study.distortion_network import calibration_network

    net = calibration_network(load_scene("quick"))
    # quick: three stations 5.5 m from O at 1.5 m height, each rolled and at 0.6 × (the near
    # ring), all aimed at the slope centre: the median of their nine distances to it
    centre = net.slope.centre
    d = sorted(float(np.linalg.norm(centre - st.position)) for st in net.stations)
    assert focus_distance_m(net) == pytest.approx(d[4], rel=1e-12)
    lens = truth_scene(net, "wide-22mm@scene").camera.lens
    assert lens.f_number == TRUTH_F_NUMBER == 8.0
    assert lens.focus_distance_m == pytest.approx(d[4], abs=1e-3)  # written to the mm
    # focused nearer than infinity: the film moves back from the infinity focus
    inf = truth_scene(net, "wide-22mm@scene:focus=inf").camera.lens
    assert inf.focus_distance_m == 0.0 and lens.film_z_mm > inf.film_z_mm
    assert truth_scene(net, "wide-22mm@scene:f/5.6").camera.lens.f_number == 5.6


@pytest.mark.slow
def test_the_report_states_each_truth_lens(study):
    out, _ = study
    text = (out / "report.md").read_text()
    assert "## Truth lenses" in text
    # the paper camera's Brown lens, as its image set's scene.toml holds it (c = 20.35 mm)
    assert "- `brown`: `brown` lens; [params] c_mm 20.35" in text
    assert "- `opencv`: `opencv` lens; [params]" in text and "k4 0.2" in text


# the traced fisheye (fisheye-10mm as designed: 74.8° at the corners of the quick sensor, f/8,
# focused on the network), a perspective model without and with the rational terms; --quick's
# 16 spp, 2 folds
FISHEYE = DistortionConfig(
    scene="quick", truths=("fisheye-10mm",), models=("opencv-5", "opencv-8"), spp=16, folds=2
)


@pytest.fixture(scope="module")
def fisheye(tmp_path_factory):
    return _run(tmp_path_factory, "distortion_fisheye", FISHEYE)


@pytest.mark.slow
def test_a_perspective_model_on_the_fisheye_is_inadequate_and_a_fit_that_does_not_converge_is_a_row(fisheye):
    """Issue 12: "a perspective model on the fisheye is inadequate, and pattern_p says so".
    opencv-5 converges and its residual pattern says so.  opencv-8 does not converge on these
    images (k1 and k4 correlated +1.0000: the rational terms' valley; on synthetic observations
    of this network 400 iterations do not end it either): that is a result, a row of the matrix inadequate with the reason, not a listed
    failure; its last iterate is no solution, so it has no pattern_p (NaN, not a number that
    would look like a test)."""
    out, res = fisheye
    assert not res.failures
    rows = {r["model"]: r for r in _rows(out)}
    assert set(rows) == set(FISHEYE.models)
    o5 = _detail(out, "fisheye-10mm", "opencv-5")
    assert o5["verdict"].startswith("inadequate") and "pattern" in o5["verdict"]
    assert o5["pattern_p"] < 0.01
    o8 = rows["opencv-8"]
    assert o8["verdict"].startswith("inadequate: no convergence (did not converge")
    assert "k4" in o8["verdict"]
    assert math.isnan(o8["pattern_p"]) and math.isnan(o8["sigma0"]) and math.isnan(o8["proj_diff_rms_px"])
    # the noise-free floor needs no adjustment: the rational model can follow the fisheye's
    # projection over the sensor far better than opencv-5 (no rational terms) can
    assert o8["fit_floor_rms_px"] < o5["fit_floor_rms_px"]
    assert o8["n_params"] == 12 and o8["n_images"] == 9 and o8["n_observations"] > 0
    assert "inadequate** (does not converge)" in (out / "report.md").read_text()
