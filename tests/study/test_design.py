"""Network design (issue 15): the a-priori covariance against the full adjustment and the
paper study, the reliability figures against their definitions, the search's outputs, bad
input, and (slow) a chosen design rendered, detected, adjusted and evaluated."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from facadebench.adjust.solver import adjust
from facadebench.adjust.synthetic import synthetic_network
from facadebench.formats.observations import read_observations
from facadebench.scenes.scene import load_scene
from facadebench.study import design as dz
from facadebench.study.cli import main

REFERENCE = Path(dz.__file__).parent / "data" / "reference_full_resolution"


def _pair(scene, names):
    return tuple(
        dz.CandidateStation(s.azimuth_deg, s.distance_m, s.height_m) for s in map(scene.station, names)
    )


@pytest.mark.parametrize("ap", ["none", "brown"])
@pytest.mark.parametrize("names,case", [(("ST1", "ST3"), "case1"), (("ST2", "ST8"), "case3")])
def test_a_priori_sigma_is_the_full_adjustments_covariance(ap, names, case):
    """The design's normal equations (exact image points, the lens model's reprojection
    Jacobians, points reduced out) give the a-priori point σ of the full self-calibrating
    adjustment of the same network.  The adjustment linearises at its estimate, which 0.05 px
    of noise moves by ~1e-4 of the geometry: 1 % per point and axis is ample and still
    catches a lost term (a missing camera block changes σ by 10 % or more with brown)."""
    scene = load_scene("paper")
    model = dz.DesignModel(scene, sigma_px=0.05, ap=ap)
    c = scene.control_case(case)
    p = model.predict(dz.Design(stations=_pair(scene, names), control_ids=c.target_ids), reliability=False)
    problem, _ = synthetic_network(
        scene, stations=list(names), control=case, ap=ap, sigma_px=0.05, perturb=False, control_noise=False
    )
    res = adjust(problem)
    assert res.ok
    full = res.point_sigma(posterior=False)[~problem.points.is_control]
    np.testing.assert_allclose(p.sigma_m, full, rtol=0.01)


def test_predicted_sigma_agrees_with_the_paper_study():
    """The paper preset's 25 pairs x 4 control cases (without APs) at full resolution: σ0 of the
    reference run x the design's a-priori σ is the study's a-posteriori Sx, Sy, Sz and Sp
    (the a-posteriori covariance is σ0² times the a-priori one).  Same noise, as the issue
    asks: the design takes the σ of the reference's own detections (its observations.csv)
    for the targets they found, and its own visibility rule for which targets each image
    sees.  What is left is the linearisation point (the truth here, the estimates there; 1e-4
    of the geometry) and targets the two count differently: the issue's bound is 10 %; 2 % is
    kept here (measured 0.999-1.002), so a lost or extra target in a pair still fails."""
    scene = load_scene(str(REFERENCE / "imageset" / "scene.toml"))
    o = read_observations(REFERENCE / "imageset" / "observations.csv")
    seen = {(im, int(t)): float(s) for im, t, s in zip(o.image, o.target_id, o.sigma_px)}
    model = dz.DesignModel(scene, ap="none", spp=16, observed_sigma_px=seen)
    rows = {(r["pair"], r["case"]): r for r in dz.evaluate_scene_networks(model)}
    with open(REFERENCE / "results.csv") as f:
        ref = [r for r in csv.DictReader(f) if r["ap"] == "none"]
    assert len(ref) == 100 and len(rows) == 100
    for r in ref:
        p = rows[(f"{r['fixed']}-{r['other']}", r["case"])]
        s0 = float(r["sigma0"])
        for mine, theirs in (
            ("predicted_sx_rms_mm", "sx_m"),
            ("predicted_sy_rms_mm", "sy_m"),
            ("predicted_sz_rms_mm", "sz_m"),
            ("predicted_sigma_rms_mm", "sp_m"),
        ):
            ratio = 1e-3 * p[mine] * s0 / float(r[theirs])
            assert 0.98 <= ratio <= 1.02, (r["fixed"], r["other"], r["case"], theirs, ratio)


def _three_image_network():
    scene = load_scene("paper")
    names = ("ST1", "ST4", "ST7")
    sts = tuple(
        dz.CandidateStation(s.azimuth_deg, s.distance_m, s.height_m) for s in map(scene.station, names)
    )
    return scene, names, sts


def test_redundancy_numbers_sum_to_the_redundancy():
    """Σ r_i = n − u (trace of Q_vv P): every observation (image coordinates, control
    coordinates) against the unknowns (6 per image, 3 per target); each 0 <= r_i <= 1."""
    scene, _, sts = _three_image_network()
    model = dz.DesignModel(scene, sigma_px=0.05)
    blocks = model.blocks(sts)
    ctrl = np.isin(model.ids, scene.control_case("case1").target_ids)
    r, _ = model.observation_reliability(blocks, ctrl)
    n = 2 * int(blocks.vis.sum()) + 3 * int(ctrl.sum())
    u = 6 * len(sts) + 3 * model.K
    assert len(r) == n
    assert r.sum() == pytest.approx(n - u, rel=1e-8)
    assert r.min() >= -1e-9 and r.max() <= 1 + 1e-9


def test_undetectable_blunder_moves_the_points_as_predicted():
    """The largest undetectable blunder of one image coordinate, added to that observation,
    moves the adjusted check points by the predicted 3-D shift: the adjustment is linear over
    a blunder of a few σ (the shift of the worst point within 2 %)."""
    scene, names, sts = _three_image_network()
    model = dz.DesignModel(scene, sigma_px=0.05)
    blocks = model.blocks(sts)
    case = scene.control_case("case1")
    ctrl = np.isin(model.ids, case.target_ids)
    r, effect = model.observation_reliability(blocks, ctrl)
    i = int(np.argmax(effect[:, ~ctrl].max(axis=1)))
    problem, _ = synthetic_network(
        scene, stations=list(names), control="case1", sigma_px=0.05, perturb=False, control_noise=False
    )
    # the design orders observations image by image, target by target, col then row: so does
    # the synthetic network (its visibility is the same here: every target in every image)
    assert len(problem.observations) == int(blocks.vis.sum())
    obs, coord = divmod(i, 2)
    grad = dz.DELTA0 * 0.05 / np.sqrt(r[i])
    pix = problem.observations.pixel.copy()
    pix[obs, coord] += grad
    o = problem.observations
    bad = problem.replace(observations=type(o)(o.image, o.point, pix, o.sigma_px))
    shift = np.linalg.norm(adjust(bad).xyz - adjust(problem).xyz, axis=1)
    assert shift[~ctrl].max() == pytest.approx(effect[i, ~ctrl].max(), rel=0.02)


def test_search_writes_the_pareto_table_and_the_cheapest_design(tmp_path, capsys):
    """The CLI on the paper wall: pareto.csv with the issue's columns, non-dominated rows, the
    chosen design.toml a scene that loads with the design's stations and control, its
    predicted worst σ within the requirement, and no cheaper Pareto design that meets it."""
    out = tmp_path / "d"
    assert (
        main(
            [
                "design",
                "paper",
                "--sigma-mm",
                "0.3",
                "--max-images",
                "3",
                "--max-control",
                "8",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    with open(out / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    for col in (
        "images",
        "control_points",
        "predicted_sigma_rms_mm",
        "predicted_sigma_max_mm",
        "min_redundancy",
    ):
        assert col in rows[0]
    key = [(int(r["images"]), int(r["control_points"]), float(r["predicted_sigma_rms_mm"])) for r in rows]
    for a in key:
        assert not any(b != a and b[0] <= a[0] and b[1] <= a[1] and b[2] <= a[2] for b in key)
    assert (out / "pareto.png").stat().st_size > 1000
    scene = load_scene(str(out / "design.toml"))
    case = scene.control_case("design")
    chosen = [r for r in rows if r["control_ids"] == " ".join(map(str, case.target_ids))]
    cost = len(scene.stations) + len(case.target_ids)
    meets = [r for r in rows if float(r["predicted_sigma_max_mm"]) <= 0.3]
    assert meets and min(int(r["images"]) + int(r["control_points"]) for r in meets) == cost
    assert any(
        int(r["images"]) == len(scene.stations) and float(r["predicted_sigma_max_mm"]) <= 0.3 for r in chosen
    )
    # the written scene predicts what the table says (the same stations, read back)
    model = dz.DesignModel(scene)
    d = dz.Design(
        stations=tuple(dz.CandidateStation(s.azimuth_deg, s.distance_m, s.height_m) for s in scene.stations),
        control_ids=case.target_ids,
    )
    assert 1e3 * model.predict(d, reliability=False).sigma_max_m <= 0.3


def test_evaluate_scores_the_scenes_own_networks(tmp_path):
    out = tmp_path / "e"
    assert main(["design", "--evaluate", "paper", "-o", str(out)]) == 0
    with open(out / "networks.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 100 and rows[0]["pair"] == "ST1-ST2" and rows[0]["case"] == "case1"
    assert {"images", "control_points", "predicted_sigma_rms_mm", "min_redundancy"} <= set(rows[0])


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--sigma-mm", "0.001"], "unreachable from the region; the best reachable is"),
        (["--sigma-mm", "1", "--region", "azimuth=200:340"], "cannot be seen from it"),
        (["--sigma-mm", "1", "--region", "distance=300:400"], "below the detector's"),
        (["--sigma-mm", "1", "--region", "azimuth=20"], "--region: azimuth: expected MIN:MAX"),
        (["--sigma-mm", "1", "--region", "elevation=1:2"], "--region: unknown field 'elevation'"),
        (["--sigma-mm", "-1"], "--sigma-mm: give the required"),
        (["--sigma-mm", "1", "--max-control", "2"], "--max-control: at least 4"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, extra, words):
    assert main(["design", "quick", "--max-images", "2", "-o", str(tmp_path / "x"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("facadebench: ") and "\n" not in err and words in err, err


def test_unreachable_names_the_best_design(tmp_path, capsys):
    """The best reachable σ is the smallest worst-point σ of the Pareto table, and its
    design is named."""
    out = tmp_path / "u"
    assert main(["design", "quick", "--max-images", "2", "--sigma-mm", "0.001", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    with open(out / "pareto.csv") as f:
        best = min(float(r["predicted_sigma_max_mm"]) for r in csv.DictReader(f))
    assert f"best reachable is {best:.3g} mm" in err and "2 images" in err
    assert not (out / "design.toml").exists()


@pytest.mark.slow
def test_design_toml_renders(tmp_path):
    """The design.toml is a scene ``facadebench render`` takes (at a tiny scale)."""
    out = tmp_path / "d"
    assert main(["design", "quick", "--sigma-mm", "2", "--max-images", "2", "-o", str(out)]) == 0
    assert (
        main(
            [
                "render",
                str(out / "design.toml"),
                "-o",
                str(tmp_path / "r"),
                "--scale",
                "0.25",
                "--spp",
                "1",
                "-q",
            ]
        )
        == 0
    )
    assert len(list((tmp_path / "r" / "images").glob("*.png"))) == 2


@pytest.mark.slow
def test_verify_prediction_against_the_render(tmp_path):
    """--verify on the quick wall at full resolution (1200 x 800 px), 8 spp, self-calibrating:
    the achieved a-posteriori σ is σ0 x the predicted σ within 10 % (the prediction is the
    same normal matrix with the detector model's σ; the adjustment's own σ and geometry
    differ by the detections' actual σ, a few %); σ0 within 0.4-1.6 (the detector's σ model
    is calibrated to 0.9-1.1, and with 2 images, 20 targets, 4 control points and 10 camera
    parameters the redundancy is about 10, so σ0 itself spreads by 1/√20 = 22 %: ±2.7 of
    those); the true 3-D RMSE below 2.5 x the achieved Sp (it is 1.0 x here: self-calibrated,
    the a-posteriori σ is honest; a factor 2.5 over 16 check points is far outside chance)."""
    out = tmp_path / "v"
    argv = ["design", "quick", "--sigma-mm", "2", "--max-images", "2", "--ap", "brown", "-o", str(out)]
    assert main([*argv, "--verify", "--verify-scale", "1", "--verify-spp", "8", "-q"]) == 0
    with open(out / "verification.csv") as f:
        rows = {r["figure"]: r for r in csv.DictReader(f)}
    import json

    sigma0 = json.loads((out / "verify" / "adjustment" / "adjustment.json").read_text())["sigma0"]
    assert 0.4 < sigma0 < 1.6
    for fig in ("Sx", "Sy", "Sz", "Sp"):
        ratio = float(rows[fig]["achieved_sigma_mm"]) / (sigma0 * float(rows[fig]["predicted_mm"]))
        assert 0.9 < ratio < 1.1, (fig, ratio)
    assert float(rows["Sp"]["true_rmse_mm"]) < 2.5 * float(rows["Sp"]["achieved_sigma_mm"])


def test_strip_stations_stand_on_a_line_parallel_to_the_base_line():
    """A strip d in front of the base line AB (the X axis): every station's Z is d, its
    horizontal distance d / sin(azimuth); an arc keeps the radius."""
    strip = dz.place_stations("strip", 90.0, 100.0, 5, 12.0, 1.6)
    X = np.array([s.station("s").position for s in strip])
    np.testing.assert_allclose(X[:, 2], 12.0, rtol=1e-12)
    np.testing.assert_allclose(X[:, 1], 1.6)
    assert [round(s.azimuth_deg, 9) for s in strip] == [40.0, 65.0, 90.0, 115.0, 140.0]
    arc = dz.place_stations("arc", 90.0, 100.0, 5, 12.0, 1.6)
    np.testing.assert_allclose(np.hypot(*np.array([s.station("s").position for s in arc])[:, [0, 2]].T), 12.0)


def test_min_redundancy_asks_for_a_reliable_design(tmp_path):
    """Two images leave a blunder along the epipolar line undetectable (redundancy numbers
    near 0): with --min-redundancy 0.01 the paper wall's cheapest design has three images or
    more, and its smallest redundancy number is at least that."""
    out = tmp_path / "r"
    argv = ["design", "paper", "--sigma-mm", "1", "--max-images", "3", "--max-control", "6", "-o", str(out)]
    assert main([*argv, "--min-redundancy", "0.01"]) == 0
    scene = load_scene(str(out / "design.toml"))
    assert len(scene.stations) == 3
    with open(out / "pareto.csv") as f:
        rows = list(csv.DictReader(f))
    two = [r for r in rows if r["images"] == "2"]
    assert two and all(float(r["min_redundancy"]) < 0.01 and r["meets"] == "False" for r in two)
    chosen = [r for r in rows if r["images"] == "3" and r["meets"] == "True"]
    assert chosen and all(float(r["min_redundancy"]) >= 0.01 for r in chosen)
