"""``evaluate`` scores any tool's result: a COLMAP model (binary and text) perturbed by known
pose, scale and intrinsic errors gives those errors back; a model whose ids look like targets
but are permuted is refused; a feature cloud on the true surface gives its known offsets back.

The image set is the truth of the ``quick`` preset, with six stations at two heights (three
stations on one arc leave the rotation of a similarity on their centres weakly determined),
written without rendering (``write_truth`` and the scene file): everything scored here is
geometry, no image is needed.
"""

import csv
import dataclasses
import json
import shutil

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facadebench.formats.colmap import ColmapModel, read_colmap_model, write_colmap_model
from facadebench.formats.evaluation import read_evaluation_json
from facadebench.formats.observations import Observation, write_observations
from facadebench.render.build import SLOPE_OFFSET_M, decal_geometry
from facadebench.render.truth_files import write_truth
from facadebench.scenes import frames
from facadebench.scenes.io import atomic_write_text
from facadebench.scenes.scene import Station, load_scene, scene_to_toml
from facadebench.study.cli import main
from facadebench.study.evaluate import EvaluateError, evaluate, evaluate_result


@pytest.fixture(scope="module")
def image_set(tmp_path_factory):
    quick = load_scene("quick")
    stations = tuple(
        Station(f"S{k}", azimuth_deg=a, distance_m=5.5, height_m=h)
        for k, (a, h) in enumerate([(100, 1.2), (80, 1.2), (60, 1.2), (95, 2.8), (75, 2.8), (55, 2.8)], 1)
    )
    scene = dataclasses.replace(quick, stations=stations)
    d = tmp_path_factory.mktemp("set")
    write_truth(scene, scene.station_names, d)
    atomic_write_text(d / "scene.toml", scene_to_toml(scene))
    return d


def _perturbed(
    model: ColmapModel,
    *,
    scale=1.0,
    rotvec=(0.0, 0.0, 0.0),
    shift_m=(0.0, 0.0, 0.0),
    centre_noise_m=None,
    rotation_noise=None,
    focal_delta_px=0.0,
    point_ids=None,
) -> ColmapModel:
    """``model`` in another datum ``X' = scale · R0 · X + shift`` (cameras and points alike),
    each camera centre then moved by ``centre_noise_m[i]`` (m) and turned by
    ``rotation_noise[i]`` (rotation vector in the camera frame, rad), fx and fy off by
    ``focal_delta_px``, the point ids replaced by ``point_ids``."""
    R0 = Rotation.from_rotvec(rotvec).as_matrix()
    t0 = np.asarray(shift_m, float)
    images = []
    for i, im in enumerate(model.images):
        X0, R_wc = frames.photo_pose_from_colmap(R_cw=frames.rotation_from_quaternion(im.qvec), t=im.tvec)
        X0 = scale * R0 @ X0 + t0
        R_wc = R0 @ R_wc
        if centre_noise_m is not None:
            X0 = X0 + centre_noise_m[i]
        if rotation_noise is not None:
            R_wc = R_wc @ Rotation.from_rotvec(rotation_noise[i]).as_matrix()
        R_cw, t = frames.colmap_pose_from_photo(X0=X0, R_wc=R_wc)
        pid = im.point3d_id
        if point_ids is not None:
            pid = np.array(
                [point_ids[list(model.point_id).index(p)] if p >= 0 else -1 for p in pid], np.int64
            )
        images.append(
            dataclasses.replace(
                im, qvec=frames.quaternion_from_rotation(R_cw), tvec=np.asarray(t), point3d_id=pid
            )
        )
    cam = model.cameras[0]
    params = list(cam.params)
    params[0] += focal_delta_px
    params[1] += focal_delta_px
    return dataclasses.replace(
        model,
        cameras=(dataclasses.replace(cam, params=tuple(params)),),
        images=tuple(images),
        xyz_m=(scale * (R0 @ model.xyz_m.T)).T + t0,
        point_id=model.point_id if point_ids is None else np.asarray(point_ids, np.int64),
    )


def _truth_observations(d, rng, sigma_px=0.05):
    """What a perfect detector reports: the visible truth image points plus N(0, σ) noise."""
    rows = [r for r in csv.DictReader(open(d / "truth" / "image_points.csv")) if r["visible"] == "1"]
    nan = float("nan")
    obs = [
        Observation(
            r["image"],
            int(r["target_id"]),
            float(r["col_px"]) + rng.normal(0.0, sigma_px),
            float(r["row_px"]) + rng.normal(0.0, sigma_px),
            sigma_px,
            nan,
            nan,
            nan,
            nan,
            nan,
        )
        for r in rows
    ]
    write_observations(d / "observations.csv", obs)


def test_an_adjustment_scores_its_poses_and_camera(image_set, tmp_path):
    """Our own adjustment (control datum: no alignment), from the truth image points plus
    0.05 px noise: its camera poses and camera are scored besides its check points."""
    d = tmp_path / "set"
    shutil.copytree(image_set, d)
    _truth_observations(d, np.random.default_rng(3))
    assert main(["adjust", str(d), "--control", "case1", "--ap", "auto", "-o", str(d / "adj"), "-q"]) == 0
    ev = evaluate_result(d / "adj")  # the image set found from adjustment.json
    j = ev.to_json()
    assert j["kind"] == "adjustment" and j["alignment"] == "none" and j["poses"]["n_images"] == 6
    assert j["intrinsics"]["model"] == j["intrinsics"]["truth_model"] == "brown"
    adj = json.loads((d / "adj" / "adjustment.json").read_text())
    truth = json.loads((d / "truth" / "cameras.json").read_text())["images"]
    for im, row in zip(adj["images"], j["poses"]["per_image"]):
        assert row["image"] == im["image"]
        err_m = np.subtract(im["X0_m"], truth[im["image"]]["X0_m"])
        np.testing.assert_allclose(row["centre_error_mm"], 1e3 * err_m, atol=1e-9)  # read, not refitted
        # a consistent estimate: each centre coordinate within 4 of its a-posteriori σ
        assert np.all(np.abs(err_m) < 4 * np.asarray(im["sigma_X0_m"]))
    # the check points as `evaluate` scored them before (the same figures, by target id)
    before = evaluate(d / "adj")
    assert j["points"]["n"] == before.n_check and j["points"]["rmse_mm"] == pytest.approx(
        1e3 * before.rmse_3d_m
    )
    assert (d / "adj" / "evaluation.json").is_file() is False  # evaluate_result writes nothing


def test_exact_truth_model_scores_zero(image_set):
    """The image set's own binary model: poses and points exact; its camera differs from the
    truth lens by no more than the export's recorded fit error (brown has no COLMAP twin)."""
    facts_error_px = float(
        read_colmap_model(image_set / "colmap").comment.split("max error ")[1].split(" px")[0]
    )
    ev = evaluate_result(image_set / "colmap" / "bin", truth_folder=image_set)
    j = ev.to_json()
    assert j["alignment"] == "similarity_on_centres" and j["kind"] == "colmap"
    assert j["poses"]["n_images"] == 6 and j["points"]["n"] == 20
    assert j["poses"]["centre_rmse_mm"] < 1e-9 and j["poses"]["rotation_rmse_deg"] < 1e-9  # round-off
    assert abs(j["poses"]["scale_error"]) < 1e-12 and j["points"]["rmse_mm"] < 1e-9
    # the projection difference is the export's fit error (measured on a denser grid), no more
    assert j["intrinsics"]["proj_diff_max_px"] <= facts_error_px + 1e-4
    assert j["points"]["surface_distance_median_mm"] is None  # scored by target id


def test_perturbed_binary_model_reports_its_errors(image_set, tmp_path):
    """A known similarity (scale 1.02, 3°, a shift), per-image pose noise and a focal error."""
    truth = read_colmap_model(image_set / "colmap")
    rng = np.random.default_rng(13)
    n = len(truth.images)
    noise_m = rng.normal(scale=0.001, size=(n, 3))  # 1 mm per axis
    rot_noise = rng.normal(scale=np.radians(0.05), size=(n, 3))  # 0.05° per axis
    k, rotvec, shift = 1.02, np.radians([1.0, -2.0, 2.0]), np.array([0.5, -0.2, 1.0])
    model = _perturbed(
        truth,
        scale=k,
        rotvec=rotvec,
        shift_m=shift,
        centre_noise_m=noise_m,
        rotation_noise=rot_noise,
        focal_delta_px=5.0,
    )
    write_colmap_model(tmp_path / "bin", model, binary=True)

    # --no-align: the result's own datum; its centre errors are the datum change plus the noise
    raw = evaluate_result(tmp_path / "bin", truth_folder=image_set, align=False).to_json()
    assert raw["alignment"] == "none"
    R0 = Rotation.from_rotvec(rotvec).as_matrix()
    X0_true = {}
    for im in truth.images:
        X0_true[im.name], _ = frames.photo_pose_from_colmap(
            R_cw=frames.rotation_from_quaternion(im.qvec), t=im.tvec
        )
    expected = [
        k * R0 @ X0_true[im.name] + shift + noise_m[i] - X0_true[im.name] for i, im in enumerate(truth.images)
    ]
    for row, e in zip(raw["poses"]["per_image"], expected):
        np.testing.assert_allclose(row["centre_error_mm"], 1e3 * e, atol=1e-6)  # round-off of 1e-9 m
    assert raw["poses"]["centre_rmse_mm"] > 100  # the 2 % scale and the shift show, hundreds of mm
    assert raw["points"]["rmse_mm"] > 100

    # aligned on the centres: the similarity absorbs the datum and reports the scale
    ev = evaluate_result(tmp_path / "bin", truth_folder=image_set)
    j = ev.to_json()
    assert j["alignment"] == "similarity_on_centres"
    # six centres with 1 mm noise over a 4 m x 1.6 m spread: the fitted scale is off by about
    # noise / spread / sqrt(6), 1e-4
    assert abs(j["poses"]["scale_error"] - (k - 1)) < 5e-4
    # the least-squares fit cannot leave more than the injected noise (the true similarity
    # is one of its candidates): residual RMS <= noise RMS
    noise_rms_mm = 1e3 * np.sqrt(np.mean(np.sum(noise_m**2, axis=1)))
    assert 0 < j["poses"]["centre_rmse_mm"] <= noise_rms_mm + 1e-6
    # rotation: the injected per-image noise, plus the alignment's own rotation error (1 mm
    # centre noise over a 1.6 m spread: about 1 mm / 1.6 m = 0.04°)
    injected_deg = np.degrees(np.sqrt(np.mean(np.sum(rot_noise**2, axis=1))))
    assert abs(j["poses"]["rotation_rmse_deg"] - injected_deg) < 0.04
    # the focal error comes back: +5 px less the export's own fit (< 0.01 px)
    assert abs(j["intrinsics"]["focal_error_px"] - 5.0) < 0.01
    # a 5 px focal error moves the corners by about 5 px x 720 / 1038 = 3.5 px, which no
    # rotation absorbs
    assert 2.0 < j["intrinsics"]["proj_diff_max_px"] < 5.0
    # the points, aligned by the same centres' similarity: its rotation error (~0.04°) over the
    # ~5.5 m from the cameras to the wall, about 4 mm
    assert 0 < j["points"]["rmse_mm"] < 10


def test_permuted_ids_are_refused(image_set, tmp_path, capsys):
    truth = read_colmap_model(image_set / "colmap")
    perm = np.roll(truth.point_id, 7)  # every point takes another target's id
    write_colmap_model(tmp_path / "m", _perturbed(truth, point_ids=perm), binary=True)
    with pytest.raises(EvaluateError, match="look like target ids but the points do not match"):
        evaluate_result(tmp_path / "m", truth_folder=image_set)
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "m"), "--truth", str(image_set)]) == 2
    err = capsys.readouterr().err.strip()
    assert "look like target ids" in err and "\n" not in err


def _surface_samples(scene, rng, n_slope=300, n_decal=200):
    """Points on the rendered surface with known signed normal offsets (m): on the slope (1 mm
    behind the nominal plane) at least 40 mm from every decal and 10 mm inside the slope's
    edges with offsets within ±5 mm (so that no other piece is nearer), and on the decals 5 mm
    inside their edges with offsets in (−0.4, 3) mm (below −0.5 mm the wall behind is nearer)."""
    sl = scene.slope
    n = np.asarray(sl.normal)
    pos, _, _ = decal_geometry(scene)
    corners = pos.reshape(-1, 4, 3)
    centres = corners.mean(axis=1)
    half = 0.5 * np.linalg.norm(corners[:, 1] - corners[:, 0], axis=1)
    ex, ey = np.array([1.0, 0, 0]), np.asarray(sl.up_slope)

    def in_plane(p):
        d = p[:, None, :] - centres[None]
        return np.maximum(np.abs(d @ ex), np.abs(d @ ey)) - half  # Chebyshev excess over a decal

    pts, offs = [], []
    while len(pts) < n_slope:
        x = rng.uniform(-0.5 * sl.width_m + 0.01, 0.5 * sl.width_m - 0.01)
        s = rng.uniform(0.01, sl.slant_height_m - 0.01)
        p = sl.world_from_slope(x, s).reshape(1, 3) - SLOPE_OFFSET_M * n
        if np.min(in_plane(p)) > 0.04:
            d = rng.uniform(-0.005, 0.005)
            pts.append(p[0] + d * n)
            offs.append(d)
    for _ in range(n_decal):
        i = rng.integers(len(centres))
        u, v = rng.uniform(-half[i] + 0.005, half[i] - 0.005, size=2)
        d = rng.uniform(-0.0004, 0.003)
        pts.append(centres[i] + u * ex + v * ey + d * n)
        offs.append(d)
    return np.array(pts), np.array(offs)


def test_feature_cloud_gives_its_surface_offsets_back(image_set, tmp_path):
    scene = load_scene(str(image_set / "scene.toml"))
    xyz, offs = _surface_samples(scene, np.random.default_rng(5))
    truth = read_colmap_model(image_set / "colmap")
    ids = 1_000_001 + np.arange(len(xyz))  # not target ids: a feature cloud
    cloud = dataclasses.replace(
        truth,
        images=tuple(
            dataclasses.replace(im, xy_px=np.zeros((0, 2)), point3d_id=np.zeros(0, np.int64))
            for im in truth.images
        ),
        point_id=ids,
        xyz_m=xyz,
        rgb=np.full((len(xyz), 3), 128, np.int64),
        error_px=np.zeros(len(xyz)),
        tracks=tuple(() for _ in ids),
    )
    write_colmap_model(tmp_path / "cloud", cloud)
    ev = evaluate_result(tmp_path / "cloud", truth_folder=image_set)
    assert ev.surface is not None and ev.points is None
    # the poses are the truth's, so the alignment on the centres is the identity to round-off
    np.testing.assert_allclose(np.sort(ev.surface.distance_m), np.sort(offs), atol=1e-9)
    j = ev.to_json()
    a = np.abs(offs) * 1e3
    assert j["points"]["n"] == len(offs) and j["points"]["rmse_mm"] is None
    assert j["points"]["surface_distance_median_mm"] == pytest.approx(np.median(a), abs=1e-6)
    assert j["points"]["surface_distance_p95_mm"] == pytest.approx(np.percentile(a, 95), abs=1e-6)
    assert j["points"]["fraction_within_1mm"] == pytest.approx(np.mean(a <= 1.0))
    assert sum(j["points"]["surface_histogram"]["counts"]) == len(offs)  # all within ±5 mm


def test_cli_writes_evaluation_json_and_plots(image_set, tmp_path, capsys):
    truth = read_colmap_model(image_set / "colmap")
    write_colmap_model(tmp_path / "m", _perturbed(truth, scale=1.01), binary=True)
    out = tmp_path / "ev"
    assert (
        main(["evaluate", str(tmp_path / "m"), "--truth", str(image_set), "--no-align", "-o", str(out)]) == 0
    )
    text = capsys.readouterr().out
    assert "centre error RMS" in text and "mm" in text and "px" in text
    j = read_evaluation_json(out / "evaluation.json")  # every key the issue lists is there
    for key in ("n_images", "centre_rmse_mm", "rotation_rmse_deg", "scale_error"):
        assert key in j["poses"]
    for key in ("proj_diff_rms_px", "proj_diff_max_px", "focal_error_px"):
        assert key in j["intrinsics"]
    for key in ("n", "rmse_mm", "surface_distance_median_mm", "surface_distance_p95_mm"):
        assert key in j["points"]
    assert j["alignment"] == "none"
    assert j["poses"]["scale_error"] == pytest.approx(0.01, abs=1e-9)  # fitted, reported, not applied
    assert j["poses"]["centre_rmse_mm"] > 10  # 1 % of ~5.5 m camera distances shows
    assert {p.name for p in out.iterdir()} == {
        "evaluation.json",
        "evaluation_poses.png",
        "evaluation_proj_diff.png",
    }


def test_one_camera_per_image_is_scored_camera_by_camera(image_set, tmp_path):
    """COLMAP's default: a camera per image. Identical cameras count once; where they differ
    each is scored and the headline figures are the worst camera's."""
    truth = read_colmap_model(image_set / "colmap")
    cam = truth.cameras[0]
    cams, images = [], []
    for k, im in enumerate(truth.images, 1):
        params = list(cam.params)
        if k == 2:
            params[0] += 3.0  # one camera with fx off by 3 px
            params[1] += 3.0
        cams.append(dataclasses.replace(cam, camera_id=k, params=tuple(params)))
        images.append(dataclasses.replace(im, camera_id=k))
    write_colmap_model(tmp_path / "m", dataclasses.replace(truth, cameras=tuple(cams), images=tuple(images)))
    j = evaluate_result(tmp_path / "m", truth_folder=image_set).to_json()
    it = j["intrinsics"]
    assert it["n_cameras"] == 2 and len(it["per_camera"]) == 2  # five identical cameras count once
    # the worst is camera 2: +3 px less the export's own fit error (< 0.01 px)
    assert abs(it["focal_error_px"] - 3.0) < 0.01
    assert [(c["camera"], round(c["focal_error_px"])) for c in it["per_camera"]] == [
        ("camera 1", 0),
        ("camera 2", 3),
    ]
