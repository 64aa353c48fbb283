"""The truth files of an image set, read back independently (csv, json, pycolmap)."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from facadebench.camera import MetashapeLens, OpenCVFisheyeLens, OpenCVLens
from facadebench.render.truth_files import colmap_camera, write_truth
from facadebench.scenes.scene import load_scene
from facadebench.scenes.truth import image_points


def _read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _opencv_scene(scene):
    """The quick scene with an OpenCV lens of similar strength (about 30 px in the corners)."""
    cam = scene.camera
    f = cam.lens.c_mm / cam.pixel_pitch_mm
    lens = OpenCVLens(
        fx_px=f,
        fy_px=f * 1.0002,
        cx_px=cam.width_px / 2 - 0.5 + 2.1,
        cy_px=cam.height_px / 2 - 0.5 - 1.3,
        k1=-0.12,
        k2=0.05,
        p1=2e-4,
        p2=-3e-4,
    )
    return scene.replace(camera=dataclasses.replace(cam, lens=lens))


def _new_model_scene(scene, model):
    """The quick scene with an ``opencv_fisheye``, a thin-prism ``opencv`` or a ``metashape``
    lens of similar strength."""
    cam = scene.camera
    f = cam.lens.c_mm / cam.pixel_pitch_mm
    cx, cy = cam.width_px / 2 - 0.5 + 2.1, cam.height_px / 2 - 0.5 - 1.3
    lens = {
        "opencv_fisheye": OpenCVFisheyeLens(
            fx_px=f, fy_px=f * 1.0002, cx_px=cx, cy_px=cy, k1=-0.3, k2=0.05, k3=0.01, k4=-0.002
        ),
        "opencv_thin_prism": _opencv_scene(scene).camera.lens.replace(s1=1e-3, s2=-2e-4, s3=-8e-4, s4=1e-4),
        "metashape": MetashapeLens(
            f_px=f, cx_px=2.1, cy_px=-1.3, b1_px=0.3, b2_px=-0.2, k1=-0.12, k2=0.05, k4=0.001, p1=2e-4, p3=0.1
        ),
    }[model]
    return scene.replace(camera=dataclasses.replace(cam, lens=lens))


@pytest.fixture(scope="module")
def quick():
    return load_scene("quick")


def test_truth_files_contract(quick, tmp_path):
    write_truth(quick, quick.station_names, tmp_path)
    targets = _read_csv(tmp_path / "truth" / "targets.csv")
    assert list(targets[0]) == ["target_id", "code", "x_m", "y_m", "z_m", "nx", "ny", "nz", "dot_radius_m"]
    X = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m")] for r in targets])
    np.testing.assert_array_equal(X, quick.target_points())  # repr floats: exact round trip
    cams = json.loads((tmp_path / "truth" / "cameras.json").read_text())
    c = cams["cameras"]["cam0"]
    assert c["model"] == "brown" and c["width_px"] == 1200 and c["pixel_pitch_mm"] == 0.0196
    img = cams["images"]["ST3"]
    eo = quick.orientation("ST3")
    np.testing.assert_allclose(img["R_world_from_camera"], eo.R_wc, atol=0)
    assert img["file"] == "images/ST3.png" and img["omega_deg"] == pytest.approx(eo.angles_deg[0])
    pts = _read_csv(tmp_path / "truth" / "image_points.csv")
    assert list(pts[0])[:7] == [
        "image",
        "target_id",
        "col_px",
        "row_px",
        "visible",
        "incidence_deg",
        "dot_radius_px",
    ]
    assert len(pts) == 3 * 20  # every target in front of every camera and inside its image
    nominal = json.loads((tmp_path / "camera_nominal.json").read_text())
    assert nominal["params"]["c_mm"] == quick.camera.nominal_focal_mm
    assert all(v == 0 for k, v in nominal["params"].items() if k != "c_mm")


def test_survey_noise_matches_its_sigma(quick, tmp_path):
    write_truth(quick, quick.station_names, tmp_path)
    rows = _read_csv(tmp_path / "survey" / "control_points.csv")
    control = set().union(*(c.target_ids for c in quick.control_cases))
    assert {int(r["target_id"]) for r in rows} == control
    truth = {int(t.id): x for t, x in zip(quick.targets.items, quick.target_points())}
    z = np.array(
        [
            [
                (float(r[a + "_m"]) - truth[int(r["target_id"])][i]) / float(r[f"sigma_{a}_m"])
                for i, a in enumerate("xyz")
            ]
            for r in rows
        ]
    )
    # 3 x |control| standardised normal deviates: none beyond 4.5 sigma (p ~ 1e-4 for ~50
    # draws), and not all tiny either (the noise is really applied): RMS between 0.4 and 1.8
    assert np.abs(z).max() < 4.5
    assert 0.4 < np.sqrt(np.mean(z**2)) < 1.8
    # seeded: the same file again
    write_truth(quick, quick.station_names, tmp_path / "again")
    assert (tmp_path / "again" / "survey" / "control_points.csv").read_bytes() == (
        tmp_path / "survey" / "control_points.csv"
    ).read_bytes()
    # a target's survey does not depend on the other cases: drop the last case, the rest stay
    fewer = quick.replace(control_cases=quick.control_cases[:-1])
    write_truth(fewer, fewer.station_names, tmp_path / "fewer")
    kept = {r["target_id"]: r for r in _read_csv(tmp_path / "fewer" / "survey" / "control_points.csv")}
    sigma_of = {}  # the σ each target gets from the remaining cases (the smallest)
    for c in fewer.control_cases:
        for tid in c.target_ids:
            sigma_of[str(tid)] = min(sigma_of.get(str(tid), np.inf), c.sigma_m[0])
    same = [r for r in rows if r["target_id"] in kept and float(r["sigma_x_m"]) == sigma_of[r["target_id"]]]
    assert same and all(kept[r["target_id"]] == r for r in same)


def _reproject_colmap(folder):
    import pycolmap

    rec = pycolmap.Reconstruction(str(folder))
    out = {}
    cam = rec.cameras[1]
    for im in rec.images.values():
        pose = im.cam_from_world()
        for p2 in im.points2D:
            X = rec.points3D[p2.point3D_id].xyz
            q = cam.img_from_cam(np.asarray(pose * X)[None, :])[0]
            out[(im.name[:-4], p2.point3D_id)] = (np.asarray(q), np.asarray(p2.xy))
    return out


@pytest.mark.parametrize("model", ["opencv", "brown", "opencv_fisheye", "opencv_thin_prism", "metashape"])
def test_colmap_export_reprojects_onto_the_truth(quick, tmp_path, model):
    if model == "brown":
        scene = quick
    elif model == "opencv":
        scene = _opencv_scene(quick)
    else:
        scene = _new_model_scene(quick, model)
    facts = write_truth(scene, scene.station_names, tmp_path)
    reproj = _reproject_colmap(tmp_path / "colmap")
    truth = {}
    for st in scene.station_names:
        ip = image_points(scene, st)
        for tid, c, r, v in zip(ip.target_id, ip.col_px, ip.row_px, ip.visible):
            if v:
                truth[(st, int(tid))] = np.array([c, r])
    assert set(reproj) == set(truth)
    err = np.array([np.linalg.norm(q - truth[k]) for k, (q, _) in reproj.items()])
    stored = np.array([np.linalg.norm(xy - truth[k]) for k, (_, xy) in reproj.items()])
    assert stored.max() < 1e-9  # the observations are the truth, written with repr
    cameras_txt = (tmp_path / "colmap" / "cameras.txt").read_text()
    expected_model = "OPENCV_FISHEYE" if model == "opencv_fisheye" else "FULL_OPENCV"
    assert f"1 {expected_model} " in cameras_txt
    if model in ("opencv", "opencv_fisheye"):
        assert facts["colmap_camera_exact"] and err.max() < 1e-3  # the same model: exact
    else:
        # brown, metashape and a thin prism have no COLMAP equivalent: a fitted FULL_OPENCV,
        # as good as its recorded fit
        assert not facts["colmap_camera_exact"]
        assert err.max() <= facts["colmap_camera_max_error_px"] + 1e-6
        if model == "brown":  # the preset's strong distortion fits to a few hundredths of a pixel
            assert facts["colmap_camera_max_error_px"] < 0.05
        else:  # thin prism, P3 / B2 / K4 that FULL_OPENCV lacks: a real but recorded fit error
            assert 1e-4 < facts["colmap_camera_max_error_px"] < 1.0


def test_colmap_binary_copy_is_the_text_model(quick, tmp_path):
    """Every image set holds the truth model twice: text in colmap/, binary (COLMAP's default)
    in colmap/bin/; pycolmap reads both to the same numbers, and the camera's fit error (no
    comment in a binary file) survives in cameras.txt's header, README.txt and the manifest."""
    import pycolmap

    facts = write_truth(quick, quick.station_names, tmp_path)
    assert {p.name for p in (tmp_path / "colmap" / "bin").iterdir()} >= {
        "cameras.bin",
        "images.bin",
        "points3D.bin",
    }
    text = pycolmap.Reconstruction(str(tmp_path / "colmap"))
    binary = pycolmap.Reconstruction(str(tmp_path / "colmap" / "bin"))
    assert text.num_images() == binary.num_images() == len(quick.station_names)
    np.testing.assert_array_equal(text.cameras[1].params, binary.cameras[1].params)  # 17 digits: exact
    for i, im in text.images.items():
        a, b = im.cam_from_world(), binary.images[i].cam_from_world()
        np.testing.assert_array_equal(a.matrix(), b.matrix())
    for pid, p in text.points3D.items():
        np.testing.assert_array_equal(p.xyz, binary.points3D[pid].xyz)
    comment = facts["colmap_comment"]
    assert comment.startswith("facadebench truth: FULL_OPENCV fitted to the brown lens, max error")
    assert f"# {comment}\n" in (tmp_path / "colmap" / "cameras.txt").read_text()
    for folder in (tmp_path / "colmap", tmp_path / "colmap" / "bin"):
        assert comment in (folder / "README.txt").read_text()


def test_resolution_scale_keeps_rays(quick):
    cam = quick.camera
    half = cam.scaled(0.5)
    assert (half.width_px, half.height_px) == (600, 400)
    assert half.pixel_pitch_mm == pytest.approx(2 * cam.pixel_pitch_mm)
    for c in (cam, _opencv_scene(quick).camera):
        h = c.scaled(0.5)
        q = np.array([[10.0, 20.0], [600.0, 400.0], [1199.0, 799.0]])
        # the same ray lands on the same place in mm: pixel coordinates scale by 0.5
        d = c.lens.unproject(q, sensor=c.sensor)
        np.testing.assert_allclose(h.lens.project(d, sensor=h.sensor), q * 0.5, atol=1e-9)
        # also where the height rounds: 1200 x 800 at 0.3337 -> 400 x 267, photo mm kept
        o = c.scaled(0.3337)
        assert (o.width_px, o.height_px) == (400, 267)
        mm = c.sensor.photo_from_pixel(q)
        got = o.sensor.photo_from_pixel(o.lens.project(d, sensor=o.sensor))
        np.testing.assert_allclose(got, mm, atol=1e-9)
    assert colmap_camera(quick).max_error_px < 0.05


@pytest.mark.parametrize("model", ["brown", "opencv"])
def test_calibrated_prior_is_the_truth_off_by_its_errors(quick, model):
    """The prior of an earlier calibration: the principal point, principal distance and
    distortion of the true lens, off by exactly the stated errors (exact arithmetic on the
    parameters, so the checks are to rounding)."""
    from facadebench.camera import distortion_px
    from facadebench.render.truth_files import prior_lens
    from facadebench.scenes.scene import PriorCalibration

    scene = quick if model == "brown" else _opencv_scene(quick)
    cam = scene.camera
    exact = dataclasses.replace(cam, prior=PriorCalibration("calibrated"))
    assert prior_lens(exact) == cam.lens  # no errors: the truth itself
    pr = PriorCalibration(
        "calibrated", c_error_mm=0.03, principal_point_error_mm=(0.01, -0.02), distortion_error=0.25
    )
    lens = prior_lens(dataclasses.replace(cam, prior=pr))
    assert type(lens) is type(cam.lens)
    sensor = cam.sensor
    # the principal point moves by the error (photo frame: x right, y up); the pinhole image of
    # the optical axis is the principal point
    axis = np.array([0.0, 0.0, -1.0])
    shift = lens.project_pinhole(axis, sensor=sensor) - cam.lens.project_pinhole(axis, sensor=sensor)
    np.testing.assert_allclose(shift * cam.pixel_pitch_mm, [0.01, 0.02], atol=1e-12)  # rows point down
    # the principal distance: pinhole image scale grows by (c + δc) / c
    off = np.array([0.1, 0.05, -1.0])
    c_mm = cam.lens.c_mm if model == "brown" else cam.lens.fx_px * cam.pixel_pitch_mm
    d_true = cam.lens.project_pinhole(off, sensor=sensor) - cam.lens.project_pinhole(axis, sensor=sensor)
    d_prior = lens.project_pinhole(off, sensor=sensor) - lens.project_pinhole(axis, sensor=sensor)
    np.testing.assert_allclose(d_prior[0] / d_true[0], (c_mm + 0.03) / c_mm, rtol=1e-12)
    # a quarter of the distortion is missing: the distortion is linear in its coefficients, so
    # at the same pixel the prior's is 0.75 of the truth's, up to the shifted principal point
    # and scale (observed 0.757 brown, 0.750 opencv; bound ±0.03)
    pix = np.array([[cam.width_px * 0.3, cam.height_px * 0.3]])
    ratio = np.linalg.norm(distortion_px(lens, pix, sensor=sensor)) / np.linalg.norm(
        distortion_px(cam.lens, pix, sensor=sensor)
    )
    assert abs(ratio - 0.75) < 0.03


@pytest.mark.parametrize("model", ["brown", "opencv", "metashape"])
def test_exports_project_onto_the_truth_and_record_their_fit(quick, tmp_path, model):
    """export/: the OpenCV and Metashape cameras image the targets where the truth does (exact,
    or within the fit error recorded in the manifest's facts), the markers are the survey and
    the PLY the targets."""
    from facadebench.formats.control_points import read_control_points
    from facadebench.formats.metashape_markers import read_marker_reference
    from facadebench.formats.metashape_xml import read_metashape_xml
    from facadebench.formats.opencv_yaml import read_opencv_yaml
    from facadebench.formats.ply import read_ply
    from facadebench.scenes import frames

    scene = (
        quick
        if model == "brown"
        else _opencv_scene(quick)
        if model == "opencv"
        else _new_model_scene(quick, model)
    )
    facts = write_truth(scene, scene.station_names, tmp_path)
    ex = tmp_path / "export"
    sensor = scene.camera.sensor
    ocv = read_opencv_yaml(ex / "opencv_camera.yml")
    ms = read_metashape_xml(ex / "metashape_camera.xml")
    assert ocv.sensor == sensor and ms.sensor(sensor.pixel_pitch_mm) == sensor
    X = scene.target_points()
    for st in scene.station_names:
        eo = scene.orientation(st)
        p = frames.camera_from_world(X, X0=eo.X0, R_wc=eo.R_wc)
        truth = scene.camera.lens.project(p, sensor=sensor)
        for lens, key in ((ocv.lens, "opencv"), (ms.lens, "metashape")):
            err = np.linalg.norm(lens.project(p, sensor=sensor) - truth, axis=-1).max()
            # exact: to rounding; a fit: within its recorded maximum over a dense grid
            assert err <= facts[f"{key}_camera_max_error_px"] + 1e-9, (key, err)
    # opencv (k1, k2, p1, p2): exact in both; brown: fitted in both (the OpenCV camera is the
    # COLMAP fit, the same camera as colmap/); metashape (B2, K4, P3 set): OpenCV's model lacks
    # them (the COLMAP fit), Metashape's file holds it exactly
    assert facts["opencv_camera_exact"] == (model == "opencv")
    assert facts["metashape_camera_exact"] == (model != "brown")
    if model != "opencv":
        assert facts["opencv_camera_max_error_px"] == facts["colmap_camera_max_error_px"]
    survey = read_control_points(tmp_path / "survey" / "control_points.csv")
    markers = read_marker_reference(ex / "metashape_markers.csv")
    np.testing.assert_array_equal(markers.target_id, survey.target_id)
    np.testing.assert_array_equal(markers.xyz_m, survey.xyz_m)
    np.testing.assert_array_equal(markers.sigma_m, survey.sigma_m)
    cloud = read_ply(ex / "targets.ply")
    np.testing.assert_array_equal(cloud.xyz_m, X)
    np.testing.assert_array_equal(cloud.normal, scene.target_normals())
