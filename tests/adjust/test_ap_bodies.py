"""A self-calibration choice per camera body (``--ap cam0=brown,tele=none``, ``--ap-sigma
tele:c_mm=0``): a known (calibrated) body held at its values, a new one calibrated, each body's
choice recorded; unknown bodies and groups refused in one line."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.stats

from facadebench.adjust.io import AdjustError, run_adjustment
from facadebench.adjust.synthetic import ring_stations, synthetic_network, write_image_set
from facadebench.camera import BrownLens
from facadebench.scenes.scene import preset_path
from tests.bodies import quick_with_bodies, tele_body

#: a second body: a 28 mm lens with its own distortion and principal point (the quick preset's
#: first body is a 20 mm lens, c = 20.35 mm, K1 3.5e-4)
TELE = tele_body({"c_mm": 28.4, "xp_mm": -0.06, "yp_mm": 0.04, "k1_per_mm2": 1.5e-4, "k2_per_mm4": -2.0e-7})


def two_body_scene():
    return quick_with_bodies({"tele": TELE})


@pytest.fixture(scope="module")
def two_body_set(tmp_path_factory):
    """Six 20 mm stations at 5.5 m and six 28 mm stations at 7.7 m (the same image scale), each
    ring at two heights and rolled 0°/90° (a self-calibrating network for either body); image
    noise σ 0.2 px. The 20 mm body's prior is its printed focal length (a new body); the 28 mm
    body's prior is its exact calibration (a known body)."""
    scene = two_body_scene()
    wide = ring_stations(scene, 6, az_min=45, az_max=135)
    tele = [
        (dataclasses.replace(st, name=f"T{k + 1}", camera="tele"), roll)
        for k, (st, roll) in enumerate(ring_stations(scene, 6, az_min=50, az_max=130, distance_m=7.7))
    ]
    problem, truth = synthetic_network(
        scene, stations=wide + tele, control="case1", ap="brown", sigma_px=0.2, rng=np.random.default_rng(5)
    )
    assert len(problem.cameras) == 2 and problem.images.camera.tolist() == [0] * 6 + [1] * 6
    d = tmp_path_factory.mktemp("bodies")
    write_image_set(
        problem,
        d,
        nominal_lens=[BrownLens(c_mm=20.0), truth.lenses[1]],
        camera_ids=["cam0", "tele"],
        scene_toml=preset_path("quick"),
    )
    return d, problem, truth


def _free_nees(res, c: int, true_lens) -> tuple[float, int]:
    """NEES of camera ``c``'s free parameters against the true lens: eᵀ C⁻¹ e with C the
    a-posteriori covariance (σ and correlations of the result); and the number of them."""
    rows = res.camera_table(c)
    free = [k for k, r in enumerate(rows) if r["treatment"] != "fixed"]
    names = res.problem.cameras[c].param_names
    truth = true_lens.to_dict()
    e = np.array([rows[k]["estimate"] - truth[names[k]] for k in free])
    s = np.array([rows[k]["sigma"] for k in free])
    R = res.camera_correlation(c)[np.ix_(free, free)]
    C = R * np.outer(s, s)
    return float(e @ np.linalg.solve(C, e)), len(free)


def _nees_band(dof: int) -> tuple[float, float]:
    # a χ² of `dof` degrees of freedom falls outside its central 99.98 % in 1 run of 5000
    return float(scipy.stats.chi2.ppf(1e-4, dof)), float(scipy.stats.chi2.ppf(1 - 1e-4, dof))


def test_a_known_body_fixed_a_new_one_calibrated(two_body_set, tmp_path):
    d, problem, truth = two_body_set
    res = run_adjustment(d, control="case1", ap="cam0=brown,tele=none", out=tmp_path / "adj")
    assert res.ok
    # the body fixed by tele=none keeps its nominal values exactly (here: its calibration)
    tele = res.camera_table(1)
    assert all(r["treatment"] == "fixed" for r in tele)
    assert {r["name"]: r["estimate"] for r in tele} == truth.lenses[1].to_dict()
    # the new body self-calibrated from its printed 20 mm: c within 4 σ of the truth (20.35 mm;
    # a Gaussian error beyond 4 σ: 1 run in 16 000), and its free parameters' NEES in band
    c = next(r for r in res.camera_table(0) if r["name"] == "c_mm")
    assert c["treatment"] == "free" and abs(c["estimate"] - 20.35) < 4 * c["sigma"], c
    nees, dof = _free_nees(res, 0, truth.lenses[0])
    lo, hi = _nees_band(dof)
    assert lo < nees < hi, (nees, dof)
    # each body's choice recorded with its camera
    doc = json.loads((tmp_path / "adj" / "adjustment.json").read_text())
    assert [(c["id"], c["ap"]) for c in doc["cameras"]] == [("cam0", "brown"), ("tele", "none")]
    assert doc["inputs"]["ap"] == "cam0=brown,tele=none"
    report = (tmp_path / "adj" / "report.md").read_text()
    assert "self-calibration `brown`" in report and "self-calibration `none`" in report


def test_a_default_for_the_other_bodies_and_groups_per_body(two_body_set, tmp_path):
    d, problem, truth = two_body_set
    # every body brown but tele, tele by its group names (c and the principal point)
    res = run_adjustment(d, control="case1", ap="brown,tele=c,principal_point", out=tmp_path / "adj")
    treat = {r["name"]: r["treatment"] for r in res.camera_table(1)}
    assert {n for n, t in treat.items() if t != "fixed"} == {"c_mm", "xp_mm", "yp_mm"}
    assert next(r for r in res.camera_table(0) if r["name"] == "k1_per_mm2")["treatment"] == "free"
    # the known body's c, free now, within 4 σ of its truth (28.4 mm) and its NEES in band
    c = next(r for r in res.camera_table(1) if r["name"] == "c_mm")
    assert abs(c["estimate"] - 28.4) < 4 * c["sigma"], c
    nees, dof = _free_nees(res, 1, truth.lenses[1])
    lo, hi = _nees_band(dof)
    assert dof == 3 and lo < nees < hi, nees


def test_auto_per_body(two_body_set, tmp_path):
    d, problem, truth = two_body_set
    res = run_adjustment(d, control="case1", ap="cam0=auto,tele=none", out=tmp_path / "adj")
    assert res.ok
    # only the auto body's parameters are searched; the fixed body stays exactly as given
    assert res.ap_removals and {r["camera"] for r in res.ap_removals} == {problem.cameras[0].name}
    assert {r["name"]: r["estimate"] for r in res.camera_table(1)} == truth.lenses[1].to_dict()
    # the truth has k3 = p3 = p4 = b1 = b2 = 0: auto removes what is not significant, keeps c
    c = next(r for r in res.camera_table(0) if r["name"] == "c_mm")
    assert c["treatment"] == "free" and abs(c["estimate"] - 20.35) < 4 * c["sigma"], c
    doc = json.loads((tmp_path / "adj" / "adjustment.json").read_text())
    assert [c["ap"] for c in doc["cameras"]] == ["auto", "none"]
    # each removal names its camera: in the warnings and in report.md's table
    wide = problem.cameras[0].name
    first = res.ap_removals[0]
    assert f"ap auto: {first['parameter']} of camera {wide!r} removed ({first['reason']})" in res.warnings
    report = (tmp_path / "adj" / "report.md").read_text()
    assert "| # | camera | parameter | reason |" in report
    assert f"| 1 | {wide} | {first['parameter']} | {first['reason']} |" in report


def test_a_mapping_per_body(two_body_set, tmp_path):
    d, problem, truth = two_body_set
    res = run_adjustment(d, control="case1", ap={"cam0": "brown", "tele": ("c",)}, out=tmp_path / "adj")
    assert [r["name"] for r in res.camera_table(1) if r["treatment"] != "fixed"] == ["c_mm"]
    report = (tmp_path / "adj" / "report.md").read_text()
    assert "self-calibration `cam0=brown,tele=c`" in report


def test_ap_sigma_per_body(two_body_set, tmp_path):
    d, problem, truth = two_body_set
    # σ 0 on tele's c only: tele's c fixed at its nominal value, the wide body's c free
    res = run_adjustment(d, control="case1", ap="brown", ap_sigma={"tele:c_mm": 0.0}, out=tmp_path / "adj")
    tele = {r["name"]: r for r in res.camera_table(1)}
    assert tele["c_mm"]["treatment"] == "fixed" and tele["c_mm"]["estimate"] == 28.4
    assert tele["k1_per_mm2"]["treatment"] == "free"
    assert next(r for r in res.camera_table(0) if r["name"] == "c_mm")["treatment"] == "free"


@pytest.mark.parametrize(
    "ap, match",
    [
        ("wide=brown,tele=none", r"^--ap: body 'wide' is not a camera body of these images \(cam0, tele\); "),
        ("tele=none", r"^--ap: body 'cam0' has no choice; "),
        ("cam0=brown,tele=radial_x", r"^--ap: body 'tele' \(brown lens\): unknown ap 'radial_x'"),
        ("cam0=brown,tele=brown,tele=none", r"^--ap: body 'tele' is given twice"),
        ("cam0=,tele=none", r"^--ap: body 'cam0': give a choice after '='"),
    ],
)
def test_bad_per_body_choices_are_one_line_errors(two_body_set, tmp_path, ap, match):
    d, _, _ = two_body_set
    with pytest.raises(AdjustError, match=match) as e:
        run_adjustment(d, control="case1", ap=ap, out=tmp_path / "adj")
    assert "\n" not in str(e.value)


def test_cli_per_body_exit_codes(two_body_set, tmp_path, capsys):
    from facadebench.study.cli import main

    d, _, _ = two_body_set
    assert (
        main(["adjust", str(d), "--control", "case1", "--ap", "wide=brown", "-q", "-o", str(tmp_path / "a")])
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--ap" in err and "'wide'" in err and "cam0, tele" in err
    assert (
        main(
            [
                "adjust",
                str(d),
                "--control",
                "case1",
                "--ap-sigma",
                "wide:c_mm=0",
                "-q",
                "-o",
                str(tmp_path / "b"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--ap-sigma" in err and "'wide'" in err
    args = [
        "adjust",
        str(d),
        "--control",
        "case1",
        "--ap",
        "cam0=brown,tele=none",
        "-q",
        "-o",
        str(tmp_path / "c"),
    ]
    assert main(args) == 0


def test_report_and_plots_name_each_body(two_body_set, tmp_path):
    from facadebench.adjust.plots import write_adjustment_plots
    from facadebench.camera import distortion_px

    d, problem, truth = two_body_set
    run_adjustment(d, control="case1", ap="cam0=brown,tele=none", out=tmp_path / "adj")
    report = (tmp_path / "adj" / "report.md").read_text()
    assert (
        "; 2 camera bodies: cam0 *APS-C format at 1200 x 800 px, 20 mm lens*, tele *second body, 28 mm*."
        in report
    )
    plotted = write_adjustment_plots(tmp_path / "adj")
    v = plotted["distortion.png"].values
    assert set(v["distortion_px"]) == {"estimated cam0", "prior cam0", "estimated tele", "prior tele"}
    # each body's curve on its own sensor, out to its own corner: the tele's 1000 x 800 frame
    # (half diagonal of the pixel centres 499.5, 399.5), and its prior (= its calibration,
    # fixed by tele=none) the lens's own distortion there
    tele = problem.cameras[1].sensor
    assert v["radius_px_by_lens"]["prior tele"][-1] == np.hypot(499.5, 399.5)
    corner = distortion_px(truth.lenses[1], np.array([[999.5, 799.5]]), sensor=tele)
    assert v["distortion_px"]["prior tele"][-1] == np.linalg.norm(corner)
    assert v["distortion_px"]["estimated tele"][-1] == v["distortion_px"]["prior tele"][-1]
    # the residual panels frame every image in the largest body's format (1200 x 800)
    assert v["radius_px"][-1] == np.hypot(599.5, 399.5)
