"""The image set of the `quick` preset end to end (render -> PNG -> truth files), its
geometry against the truth, resume, refusal to mix settings, and the bad inputs."""

import csv
import dataclasses
import errno
import json

import numpy as np
import pytest

from facadebench.camera import OpenCVLens
from facadebench.formats.metashape_markers import read_marker_reference
from facadebench.render import imageset
from facadebench.render.imageset import RenderError, render_image_set
from facadebench.render.imaging import read_png
from facadebench.scenes.io import sha256_file
from facadebench.scenes.scene import Station, load_scene
from facadebench.study.cli import main


def _noise_free(scene):
    cam = scene.camera
    return scene.replace(
        camera=dataclasses.replace(cam, imaging=dataclasses.replace(cam.imaging, noise=False))
    )


def _with_opencv_lens(scene):
    """The quick scene through an OpenCV lens with ~30 px of distortion in the corners."""
    cam = scene.camera
    f = cam.lens.c_mm / cam.pixel_pitch_mm
    lens = OpenCVLens(
        fx_px=f,
        fy_px=f,
        cx_px=cam.width_px / 2 - 0.5 + 2.1,
        cy_px=cam.height_px / 2 - 0.5 - 1.3,
        k1=-0.12,
        k2=0.05,
        p1=2e-4,
        p2=-3e-4,
    )
    return scene.replace(camera=dataclasses.replace(cam, lens=lens))


@pytest.fixture(scope="module")
def quick():
    return load_scene("quick")


@pytest.mark.slow  # two full-resolution renders of the quick set (~11 s)
@pytest.mark.parametrize("lens_name", ["brown", "opencv"])
def test_quick_image_set_dot_centres_match_truth(quick, tmp_path, rig, lens_name):
    scene = _noise_free(quick if lens_name == "brown" else _with_opencv_lens(quick))
    # ST1 and ST3 (incidence <= 40 deg): the centroid's round window fits between the dot and
    # the code ring there; at ST5's 52 deg the foreshortened ring comes too close to the dot
    res = render_image_set(scene, tmp_path / "set", stations=["ST1", "ST3"], spp=64, progress=False)
    assert rig.corner_distortion(scene.camera.lens, scene.camera.sensor) > 20.0
    rows = list(csv.DictReader(open(tmp_path / "set" / "truth" / "image_points.csv")))
    errs = []
    for st in res.stations:
        dn = read_png(tmp_path / "set" / "images" / f"{st}.png").astype(np.float64)
        c, q = rig.centroids(dn, scene, scene.station(st), scene.camera.lens, scene.camera.sensor)
        truth = {
            int(r["target_id"]): (float(r["col_px"]), float(r["row_px"]))
            for r in rows
            if r["image"] == st and r["visible"] == "1"
        }
        ids = scene.targets.ids
        ok = np.isfinite(c[:, 0])
        assert ok.sum() == len(truth) == 20
        t = np.array([truth[int(i)] for i in ids[ok]])
        np.testing.assert_allclose(t, q[ok], atol=1e-9)  # the file is the camera model's truth
        errs.append(c[ok] - t)
    e = np.concatenate(errs)
    rms = float(np.sqrt((e**2).sum(axis=1).mean()))
    bias = np.abs(e.mean(axis=0))
    # Limits of the issue: RMS < 0.05 px, bias < 0.02 px per axis. The centroid estimator of a
    # 5-9 px dot carries about 0.01 px of its own bias (perspective eccentricity r^2/f sin(2a)/2
    # <= 0.015 px here, distortion, pixelisation); 64 spp of multijitter add ~0.005 px of
    # Monte Carlo noise. A pixel-convention error (0.5 px) or a wrong distortion (tens of px)
    # exceeds the limits a hundredfold.
    assert rms < 0.05 and np.all(bias < 0.02), (rms, bias)
    print(f"quick {lens_name}: centroid - truth RMS {rms:.4f} px, bias {bias.round(4)} px")


def test_manifest_resume_and_refusal(quick, tmp_path):
    out = tmp_path / "set"
    r1 = render_image_set(quick, out, stations=["ST3"], spp=4, resolution_scale=0.25, progress=False)
    assert r1.rendered == ("ST3",) and r1.skipped == ()
    m = json.loads((out / "manifest.json").read_text())
    assert m["variant"] in ("llvm_ad_rgb", "cuda_ad_rgb")
    assert m["versions"]["mitsuba"] and m["versions"]["drjit"]
    assert m["settings"]["width_px"] == 300 and m["settings"]["spp"] == 4
    for rel, digest in m["files"].items():  # a hash of every file, and they are right
        assert sha256_file(out / rel) == digest
    assert {
        "images/ST3.png",
        "scene.toml",
        "truth/image_points.csv",
        "colmap/images.txt",
        "survey/control_points.csv",
        "camera_nominal.json",
        "export/opencv_camera.yml",
        "export/metashape_camera.xml",
        "export/metashape_markers.csv",
        "export/targets.ply",
    } <= set(m["files"])
    # the resolved scene reloads to what was rendered
    again = load_scene(str(out / "scene.toml"))
    assert again.camera.width_px == 300 and again.station_names == ("ST3",)
    before = (out / "images" / "ST3.png").read_bytes()
    r2 = render_image_set(quick, out, stations=["ST3"], spp=4, resolution_scale=0.25, progress=False)
    assert r2.rendered == () and r2.skipped == ("ST3",)
    assert (out / "images" / "ST3.png").read_bytes() == before
    with pytest.raises(RenderError, match="other settings"):
        render_image_set(quick, out, stations=["ST3"], spp=8, resolution_scale=0.25, progress=False)
    # another control survey (a case's σ): the images stay, the survey is written again
    survey_before = (out / "survey" / "control_points.csv").read_text()
    case = quick.control_cases[0]
    resurveyed = quick.replace(
        control_cases=(dataclasses.replace(case, sigma_m=(0.004, 0.004, 0.004)),)
        + tuple(quick.control_cases[1:])
    )
    r3 = render_image_set(resurveyed, out, stations=["ST3"], spp=4, resolution_scale=0.25, progress=False)
    assert r3.rendered == () and r3.survey_updated and not r2.survey_updated
    assert (out / "images" / "ST3.png").read_bytes() == before
    assert (out / "survey" / "control_points.csv").read_text() != survey_before
    # the markers are the new survey too
    assert read_marker_reference(out / "export" / "metashape_markers.csv").sigma_m.max() == 0.004
    assert load_scene(str(out / "scene.toml")).control_cases[0].sigma_m == (0.004, 0.004, 0.004)
    m = json.loads((out / "manifest.json").read_text())
    for rel, digest in m["files"].items():
        assert sha256_file(out / rel) == digest
    # an earlier calibration as the prior instead of the printed focal length: no new images
    from facadebench.scenes.scene import PriorCalibration

    calibrated = resurveyed.replace(
        camera=dataclasses.replace(
            resurveyed.camera, prior=PriorCalibration("calibrated", c_error_mm=0.02, distortion_error=0.1)
        )
    )
    r4 = render_image_set(calibrated, out, stations=["ST3"], spp=4, resolution_scale=0.25, progress=False)
    assert r4.rendered == () and r4.survey_updated
    nominal = json.loads((out / "camera_nominal.json").read_text())
    assert nominal["params"]["k1_per_mm2"] == pytest.approx(0.9 * quick.camera.lens.k1_per_mm2)


def test_interrupted_render_leaves_no_manifest_and_resumes(quick, tmp_path, monkeypatch):
    out = tmp_path / "set"
    from facadebench.render import render as render_mod

    real = render_mod.render_station
    calls = []

    def flaky(scene, station, **kw):
        calls.append(station)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(scene, station, **kw)

    monkeypatch.setattr(render_mod, "render_station", flaky)
    with pytest.raises(KeyboardInterrupt):
        render_image_set(quick, out, spp=4, resolution_scale=0.25, progress=False)
    assert not (out / "manifest.json").exists()  # unfinished: no manifest
    assert sorted(p.name for p in (out / "images").iterdir()) == ["ST1.png"]  # no partial file
    monkeypatch.setattr(render_mod, "render_station", real)
    r = render_image_set(quick, out, spp=4, resolution_scale=0.25, progress=False)
    assert r.skipped == ("ST1",) and r.rendered == ("ST3", "ST5")
    assert (out / "manifest.json").exists()


def test_full_disk_is_a_clear_error(quick, tmp_path, monkeypatch):
    from facadebench.render import imaging

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(imaging, "write_image", full)  # the image writer of every output
    with pytest.raises(RenderError, match="the disk is full") as e:
        render_image_set(
            quick, tmp_path / "set", stations=["ST1"], spp=4, resolution_scale=0.25, progress=False
        )
    assert "\n" not in str(e.value)
    assert not (tmp_path / "set" / "images" / "ST1.png").exists()
    assert not (tmp_path / "set" / "manifest.json").exists()


def test_bad_inputs(quick, tmp_path):
    # a station looking away from the slope sees no target
    away = Station(name="away", azimuth_deg=90.0, distance_m=5.0, height_m=2.0, aim=(0.0, 2.0, 30.0))
    scene = quick.replace(stations=quick.stations + (away,))
    with pytest.raises(RenderError, match="station 'away' sees no target"):
        render_image_set(scene, tmp_path / "a", stations=["away"], progress=False)
    with pytest.raises(RenderError, match="unknown station 'ST9'"):
        render_image_set(quick, tmp_path / "b", stations=["ST9"], progress=False)
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "holiday.jpg").write_bytes(b"x")
    with pytest.raises(RenderError, match="is not empty and is not an image set"):
        render_image_set(quick, tmp_path / "c", stations=["ST1"], progress=False)
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").rglob("*.png"))


def test_cli_render_and_its_errors(tmp_path, capsys):
    assert (
        main(
            [
                "render",
                "quick",
                "-o",
                str(tmp_path / "s"),
                "--stations",
                "ST1",
                "--scale",
                "0.25",
                "--spp",
                "4",
                "-q",
            ]
        )
        == 0
    )
    assert (tmp_path / "s" / "images" / "ST1.png").exists()
    assert main(["render", "nope", "-o", str(tmp_path / "t")]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert (
        main(
            [
                "render",
                "quick",
                "-o",
                str(tmp_path / "s"),
                "--stations",
                "ST1",
                "--scale",
                "0.25",
                "--spp",
                "8",
                "-q",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert "other settings" in err and "\n" not in err and "Traceback" not in err
    assert main(["render", "quick", "-o", str(tmp_path / "u"), "--variant", "scalar_rgb"]) == 2
    assert "scalar" in capsys.readouterr().err


def test_noise_seed_differs_per_station(quick):
    assert imageset.noise_seed(quick, "ST1") != imageset.noise_seed(quick, "ST3")


@pytest.mark.parametrize(
    ("code", "strerror", "fix"),
    [
        (errno.ENOSPC, "No space left on device", "the disk is full; free space and rerun"),
        (errno.EACCES, "Permission denied", "make it writable or choose another output path (-o)"),
    ],
)
def test_a_failed_write_is_the_one_os_error_line(quick, tmp_path, monkeypatch, code, strerror, fix):
    # a full disk or a refused permission while writing an image is the wording every verb
    # uses (facadebench.scenes.io.os_error_message): the image's path (not the temporary
    # file's), what the system said, the fix
    from facadebench.render import imaging
    from facadebench.scenes.io import os_error_message

    def refused(path, *a, **k):
        raise OSError(code, strerror, str(path) + ".part")

    monkeypatch.setattr(imaging, "write_image", refused)
    png = tmp_path / "set" / "images" / "ST1.png"
    with pytest.raises(RenderError) as e:
        render_image_set(
            quick, tmp_path / "set", stations=["ST1"], spp=4, resolution_scale=0.25, progress=False
        )
    assert str(e.value) == f"{png}: {strerror}; {fix}"
    assert os_error_message(OSError(code, strerror, "x"), path=png) == str(e.value)
