"""Several camera bodies in one image set: each station names its body; the render, the truth,
the detector and the self-calibrating adjustment use each image's own body."""

import json

import pytest

from facadebench.adjust.io import run_adjustment
from facadebench.detect.observations import detect_folder
from facadebench.formats.cameras import read_camera_set
from facadebench.render.imageset import render_image_set
from facadebench.render.imaging import read_png
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict
from facadebench.study.evaluate import (
    evaluate_camera,
    evaluate_observations,
    evaluate_points,
    read_points_csv,
    read_truth_targets,
)
from tests.bodies import tele_body

#: a second body: a 28 mm lens with other distortion, principal point and decentering than
#: the quick preset's 20 mm (K1 3.5e-4): its own calibration, not the first body's
TELE = tele_body(
    {
        "c_mm": 28.4,
        "xp_mm": -0.06,
        "yp_mm": 0.04,
        "k1_per_mm2": 1.5e-4,
        "k2_per_mm4": -2.0e-7,
        "p1_per_mm": -6.0e-6,
        "p2_per_mm": 1.0e-5,
    },
    imaging={"full_well_e": 25000.0, "read_noise_e": 3.5},
)


def two_body_scene():
    d = scene_to_dict(load_scene("quick"))
    d["cameras"] = {"tele": TELE}
    # the tele stands farther (7.7 m = 5.5 m x 28/20: the same image scale), rolled 90° twice
    # and from the other side: its own convergent network, as the quick arc is the first's
    d["stations"] += [
        {"name": "T1", "azimuth_deg": 105.0, "distance_m": 7.7, "height_m": 2.5, "camera": "tele"},
        {
            "name": "T2",
            "azimuth_deg": 80.0,
            "distance_m": 7.7,
            "height_m": 1.5,
            "camera": "tele",
            "roll_deg": 90.0,
        },
        {"name": "T3", "azimuth_deg": 60.0, "distance_m": 7.7, "height_m": 2.5, "camera": "tele"},
        # a pose, high and to the left, tilted down and turned by -8° (not aimed at the centre)
        {
            "name": "T4",
            "pose": {"X0_m": [-2.0, 3.2, 7.2], "omega_deg": -10.0, "phi_deg": -17.0, "kappa_deg": -8.0},
            "camera": "tele",
        },
    ]
    return parse_scene(d)


def test_stations_name_their_body_and_the_scene_file_round_trips():
    scene = two_body_scene()
    assert list(scene.cameras) == ["cam0", "tele"]
    assert scene.camera_for("ST1") is scene.camera  # Scene.camera stays the default body
    assert scene.camera_for("T2").nominal_focal_mm == 28.0 and scene.camera_id("T2") == "tele"
    again = parse_scene(scene_to_dict(scene))
    assert again.cameras == scene.cameras and again.stations == scene.stations
    assert "cameras" not in scene_to_dict(load_scene("quick"))  # a one-body scene: file unchanged
    d = scene_to_dict(scene)
    d["cameras"]["tele"]["focal"] = 1.0
    with pytest.raises(SceneError, match=r"^my\.toml: cameras\.tele\.focal: unknown key"):
        parse_scene(d, file="my.toml")


@pytest.mark.slow  # renders seven 1000-1200 x 800 images at 8 spp, detects, adjusts (~30 s)
def test_two_bodies_render_detect_adjust_and_evaluate(tmp_path):
    scene = two_body_scene()
    out = tmp_path / "set"
    render_image_set(scene, out, spp=8, progress=False)
    # each image has its own body's format
    assert read_png(out / "images" / "ST1.png").shape == (800, 1200)
    assert read_png(out / "images" / "T1.png").shape == (800, 1000)
    truth = json.loads((out / "truth" / "cameras.json").read_text())
    assert sorted(truth["cameras"]) == ["cam0", "tele"]
    assert truth["cameras"]["tele"]["params"]["c_mm"] == 28.4
    assert {n: i["camera"] for n, i in truth["images"].items()} == {
        "ST1": "cam0",
        "ST3": "cam0",
        "ST5": "cam0",
        "T1": "tele",
        "T2": "tele",
        "T3": "tele",
        "T4": "tele",
    }
    nominal = read_camera_set(out / "camera_nominal.json")
    assert nominal.camera_of("T3") == "tele" and nominal.cameras["tele"].lens.c_mm == 28.0  # printed prior
    cams_txt = (out / "colmap" / "cameras.txt").read_text().splitlines()
    assert len([ln for ln in cams_txt if ln and not ln.startswith("#")]) == 2

    detect_folder(out, progress=False)
    ev = evaluate_observations(out / "observations.csv", out)
    assert ev.n_wrong_id == 0 and ev.detection_rate > 0.95
    # every image, the pose's included, rendered where its body's truth says: the detected
    # centres on the exact image points to the detector's own limit (~0.05 px at 16 spp,
    # tests/study/test_end_to_end.py; 8 spp here adds sampling noise: 0.1 px)
    assert ev.rms_px < 0.1, ev.rms_px

    res = run_adjustment(out, control="case1", ap="brown", out=tmp_path / "adj")
    assert len(res.problem.cameras) == 2
    assert res.problem.images.camera.tolist() == [0, 0, 0, 1, 1, 1, 1]
    e = evaluate_points(read_points_csv(tmp_path / "adj" / "points.csv"), read_truth_targets(out))
    assert e.n_check == 12
    # check-point NEES (3 dof per point) against the a-posteriori covariance: 3 when the
    # predicted σ is right (3.9 here). As in the one-body chain (tests/study/test_end_to_end.py),
    # the RMSE/σ ratio of 12 correlated check points scatters by tens of percent; a band of
    # 1/3 .. 3 in that ratio (NEES 3/9 .. 27) is far outside that scatter
    assert 3 / 9 < e.mean_nees < 27, e.mean_nees
    # each body calibrated to its own truth: the principal distance within 4 of its σ
    for k, c_true in ((0, 20.35), (1, 28.4)):
        cmp = evaluate_camera(tmp_path / "adj", out, camera=k)
        row = next(r for r in cmp.rows if r["name"] == "c_mm")
        assert row["truth"] == c_true and abs(row["z"]) < 4, row
