"""``facadebench external``: OpenCV's calibration recovers a truth lens it can hold within the
noise it was given; COLMAP's pipeline on the quick set registers every image and scores within
documented bounds; the comparison table."""

import dataclasses
import math

import numpy as np
import pytest

from facadebench.camera import OpenCVLens
from facadebench.formats.observations import Observation, write_observations
from facadebench.formats.opencv_yaml import read_opencv_yaml
from facadebench.render.truth_files import write_truth
from facadebench.scenes.scene import ControlCase, load_scene
from facadebench.scenes.truth import image_points
from facadebench.study import external
from facadebench.study.cli import main

#: the synthetic detector's noise (px, per coordinate): small enough that OpenCV's σ of the
#: principal point (about 0.06 px from three views of 20 targets) times 4 stays below half a
#: pixel, so a pixel-convention error (0.5 px) fails the test
SIGMA_PX = 0.005
#: the truth: OpenCV's default five-term model, about 30 px of distortion in the corners at 1200 x 800
TRUTH = OpenCVLens(
    fx_px=1038.0, fy_px=1038.2, cx_px=601.6, cy_px=398.2, k1=-0.12, k2=0.05, p1=2e-4, p2=-3e-4, k3=-0.01
)


def _synthetic_set(tmp_path, *, seed=13):
    """An image set without images: the quick scene with the OpenCV truth lens, every target
    surveyed exactly (σ 0: the survey adds no error), and observations.csv = the true image
    points plus N(0, SIGMA_PX²) (a detector of known noise)."""
    quick = load_scene("quick")
    ids = tuple(int(i) for i in quick.targets.ids)
    case = ControlCase(
        name="all", description="every target", rule="ids", target_ids=ids, sigma_m=(0.0, 0.0, 0.0)
    )
    scene = quick.replace(camera=dataclasses.replace(quick.camera, lens=TRUTH), control_cases=(case,))
    d = tmp_path / "set"
    write_truth(scene, scene.station_names, d)
    (d / "manifest.json").write_text("{}")  # the marker of an image set (its content is render's)
    rng = np.random.default_rng(seed)
    rows = []
    for st in scene.station_names:
        ip = image_points(scene, st)
        for tid, c, r, v in zip(ip.target_id, ip.col_px, ip.row_px, ip.visible):
            if v:
                e = rng.normal(scale=SIGMA_PX, size=2)
                rows.append(
                    Observation(st, int(tid), float(c + e[0]), float(r + e[1]), SIGMA_PX, *([math.nan] * 5))
                )
    write_observations(d / "observations.csv", rows)
    return scene, d


def test_opencv_recovers_the_truth_lens_within_its_noise(tmp_path):
    scene, d = _synthetic_set(tmp_path)
    r = external.run_opencv(d)
    cam = read_opencv_yaml(d / "external" / "opencv" / "opencv_camera.yml")
    run = r.calibration
    assert cam.lens == run.lens  # the file holds what OpenCV estimated
    assert r.row["registered"] == "3/3" and r.details["observations"] == 60
    # scored by evaluate in OpenCV's own datum (the survey's frame, no alignment): the camera's
    # projection difference over the sensor stays within a few noise sigma (0.005 px); a
    # pixel-convention error (0.5 px) or a wrong pose frame would show a hundredfold
    ev = r.evaluation
    assert ev["alignment"] == "none" and ev["poses"]["n_images"] == 3 and ev["points"]["n"] is None
    assert ev["intrinsics"]["proj_diff_rms_px"] < 10 * SIGMA_PX
    assert (d / "external" / "opencv" / "model" / "evaluation.json").is_file()
    assert "| OpenCV (default flags) | 3/3 | 3 |" in (d / "external.md").read_text()
    # OpenCV's reprojection RMS (of the 2-D error, per point: sqrt(2) sigma) is the noise's,
    # less the fitted share sqrt(1 - p/n), p = 9 intrinsics + 18 pose parameters, n = 120
    # coordinates; the RMS of n - p = 93 residual degrees of freedom scatters by 1/sqrt(2 * 93)
    # = 7 %: 25 % is 3.4 of those
    assert run.rms_px == pytest.approx(math.sqrt(2) * SIGMA_PX * math.sqrt(1 - 27 / 120), rel=0.25)
    # every intrinsic within 4 of OpenCV's own standard deviations (from the same noise): the
    # estimate is unbiased (the survey is exact, the model the truth's), so 4 sigma leaves a
    # false alarm of 6e-5 per parameter
    order = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3")
    est, tru = run.lens.to_dict(), TRUTH.to_dict()
    for k, name in enumerate(order):
        sd = run.sigma_intrinsics[k]
        assert 0 < sd and abs(est[name] - tru[name]) < 4 * sd, (name, est[name], tru[name], sd)
        if name in ("cx_px", "cy_px"):
            assert 4 * sd < 0.5  # the convention (OpenCV's centre = ours - 0.5) is resolved


def test_opencv_refuses_without_observations_and_bad_flags(tmp_path):
    _, d = _synthetic_set(tmp_path)
    (d / "observations.csv").unlink()
    assert main(["external", "opencv", str(d)]) == 2
    with pytest.raises(external.ExternalError, match=r"observations.csv: missing; detect the targets first"):
        external.run_opencv(d, score=False)
    with pytest.raises(external.ExternalError, match=r"--flags: 'NOPE'"):
        external.run_opencv(d, flags=["NOPE"], observations=tmp_path / "x.csv", score=False)


def test_comparison_table_replaces_a_tools_row(tmp_path):
    row = {c: None for c in external.TABLE_COLUMNS} | {"tool": "COLMAP", "ok": True, "reason": ""}
    external.write_comparison(tmp_path, [row | {"registered": "2/3"}])
    external.add_row(tmp_path, row | {"registered": "3/3", "centre_rmse_mm": 1.5})
    rows = external.comparison_rows(tmp_path)
    assert [(r["tool"], r["registered"], r["centre_rmse_mm"]) for r in rows] == [("COLMAP", "3/3", "1.5")]
    md = (tmp_path / "external.md").read_text()
    assert "centre RMSE [mm]" in md and "| COLMAP | 3/3 |" in md


@pytest.fixture(scope="module")
def quick_set(tmp_path_factory):
    """The quick preset rendered small (600 x 400 px, 4 spp: about 3 s), as in the README."""
    from facadebench.render.imageset import render_image_set

    d = tmp_path_factory.mktemp("quick") / "set"
    render_image_set(load_scene("quick"), d, spp=4, resolution_scale=0.5, progress=False)
    return d


@pytest.mark.slow
def test_colmap_with_the_truth_camera_fixed_registers_every_image(quick_set):
    """The truth's FULL_OPENCV fit of the quick set's Brown lens has rational terms of a few
    units; COLMAP's mapper discards such a camera as bogus (max_extra_param = 1) unless the
    check is lifted for a fixed camera: then all three images register."""
    r = external.run_colmap(quick_set, fix_intrinsics="truth", score=False)
    assert r.details["camera_model"] == "FULL_OPENCV"
    assert r.row["registered"] == "3/3" and r.details["reconstructions"] == 1, r.row
    with pytest.raises(external.ExternalError, match="--camera-model SIMPLE_RADIAL: --fix-intrinsics truth"):
        external.run_colmap(quick_set, fix_intrinsics="truth", camera_model="SIMPLE_RADIAL", score=False)


#: bounds of COLMAP on the quick set at 600 x 400 px: about three times what seed 0 gives
#: (centre RMSE 1.5 mm, rotation 0.18 deg, focal length -1.1 px, projection difference RMS
#: 0.44 px over the sensor (SIMPLE_RADIAL's one radial term against the Brown truth, principal
#: point held at the centre), surface distance median 3.8 mm, p95 16 mm: a ground pixel is
#: 10.6 mm at 5.5 m and 519 px, SIFT's 0.1-0.2 px give 1-2 mm across and ~4 mm in depth at a
#: base of a third of the distance)
CENTRE_MM, ROTATION_DEG, FOCAL_PX, PROJ_RMS_PX, SURFACE_MEDIAN_MM, SURFACE_P95_MM = (
    5.0,
    0.6,
    4.0,
    1.5,
    12.0,
    50.0,
)


@pytest.mark.slow
def test_colmap_on_the_quick_set_registers_every_image_and_scores_within_bounds(quick_set, capsys):
    """COLMAP's own pipeline (SIMPLE_RADIAL, focal length free) on the quick set at 600 x 400 px.

    Bounds (above): about three times what seed 0 gives here, far below what a failed or
    mis-registered reconstruction gives (metres, tens of degrees, a focal length off by 20 %:
    COLMAP starts at 1.2 x the larger side = 720 px against the true 519 px)."""
    import json

    assert main(["external", "colmap", str(quick_set)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("COLMAP (SIMPLE_RADIAL): 3/3 images") and "external.md" in out
    ev = json.loads((quick_set / "external" / "colmap" / "model" / "evaluation.json").read_text())
    assert ev["alignment"] == "similarity_on_centres" and ev["poses"]["n_images"] == 3
    assert ev["poses"]["centre_rmse_mm"] < CENTRE_MM
    assert ev["poses"]["rotation_rmse_deg"] < ROTATION_DEG
    assert abs(ev["intrinsics"]["focal_error_px"]) < FOCAL_PX
    assert ev["intrinsics"]["proj_diff_rms_px"] < PROJ_RMS_PX
    assert ev["points"]["n"] > 500 and ev["points"]["rmse_mm"] is None  # a feature cloud, no target ids
    assert abs(ev["points"]["surface_distance_median_mm"]) < SURFACE_MEDIAN_MM
    assert ev["points"]["surface_distance_p95_mm"] < SURFACE_P95_MM
    rows = external.comparison_rows(quick_set)
    row = next(r for r in rows if r["tool"] == "COLMAP (SIMPLE_RADIAL)")
    assert row["registered"] == "3/3" and float(row["centre_rmse_mm"]) == pytest.approx(
        ev["poses"]["centre_rmse_mm"]
    )
    assert "COLMAP (FULL_OPENCV, fixed at the truth camera)" in {
        r["tool"] for r in rows
    }  # the other run's row


@pytest.mark.slow  # about 5 s each (the truth files' fits, two evaluations)
@pytest.mark.parametrize("truth", ["brown", "opencv"])
def test_evaluate_scores_the_exported_cameras_to_their_recorded_fit(tmp_path, truth):
    """``evaluate`` reads the OpenCV YAML and the Metashape XML (a camera only) and finds the
    image set's own exports as far from the truth lens as the manifest records: 0 when exact
    (the OpenCV truth), the fit's maximum error (over a denser grid than evaluate's) else."""
    from facadebench.study.evaluate import evaluate_result

    quick = load_scene("quick")
    scene = quick if truth == "brown" else quick.replace(camera=dataclasses.replace(quick.camera, lens=TRUTH))
    d = tmp_path / "set"
    facts = write_truth(scene, scene.station_names, d)
    (d / "manifest.json").write_text("{}")
    for name, key, kind in (
        ("opencv_camera.yml", "opencv", "opencv"),
        ("metashape_camera.xml", "metashape", "metashape"),
    ):
        ev = evaluate_result(d / "export" / name, truth_folder=d, align=False, model_rotation=False)
        assert ev.kind == kind and ev.poses is None and ev.points is None and ev.surface is None
        # without the implied rotation evaluate's difference is the recorded one's on a 61-column
        # grid, a subset of the 241-column grid the maximum was recorded on
        assert ev.intrinsics.proj_diff_max_px <= facts[f"{key}_camera_max_error_px"] + 1e-6, (
            name,
            ev.intrinsics,
        )
        if facts[f"{key}_camera_exact"]:
            assert ev.intrinsics.proj_diff_max_px < 1e-6
