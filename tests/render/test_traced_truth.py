"""The truth files of an image set through a traced lens (render/truth_files.py): the energy
centroid and chief ray columns of truth/image_points.csv, the design's record in
truth/cameras.json, the nominal model fitted to the design in camera_nominal.json, the manifest
facts and the COLMAP truth model; and the bad input refused before anything is written.
Called without Mitsuba (``write_truth`` on a scene with ``lens = "traced"``)."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pytest

from facadebench.camera import TracedLens
from facadebench.camera.lens_fit import lens_report
from facadebench.camera.optics import DESIGN_NAMES
from facadebench.formats.cameras import read_camera_file
from facadebench.formats.image_points import BLUR_COLUMNS, CHIEF_COLUMNS, COLUMNS, read_image_points
from facadebench.formats.prescription import read_design
from facadebench.render.truth_files import nominal_camera, nominal_fit, write_truth
from facadebench.scenes import frames
from facadebench.scenes.scene import PriorCalibration, parse_scene, preset_path
from facadebench.study.cli import main

#: focal lengths that cover the quick scene's APS-C sensor (the fisheye's 10 mm does not: its
#: 74.8° half field reaches 13.1 mm on the film, the corner is 14.1 mm out; 12 mm reach 15.7 mm)
FOCAL_MM = {"wide-22mm": 22.0, "dgauss-50mm": 50.0, "telephoto-250mm": 250.0, "fisheye-10mm": 12.0}


def _quick_traced(traced: dict, **camera) -> dict:
    data = tomllib.loads(preset_path("quick").read_text())
    del data["camera"]["params"]
    data["camera"].update({"lens": "traced", "traced": traced, **camera})
    return data


@pytest.fixture(scope="module")
def wide_set(tmp_path_factory):
    """The quick scene through wide-22mm at f/4, focused at 5.5 m, axis off the centre."""
    sc = parse_scene(
        _quick_traced(
            {
                "design": "wide-22mm",
                "f_number": 4.0,
                "focus_distance_m": 5.5,
                "sensor_offset_mm": [0.1, -0.05],
            }
        ),
        file="t.toml",
    )
    out = tmp_path_factory.mktemp("wide")
    facts = write_truth(sc, sc.station_names, out)
    return sc, out, facts


def test_image_points_are_energy_centroids_with_the_chief_ray_beside_them(wide_set):
    sc, out, _ = wide_set
    ip = read_image_points(out / "truth" / "image_points.csv")
    header = (out / "truth" / "image_points.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == COLUMNS + CHIEF_COLUMNS + BLUR_COLUMNS
    lens, sensor = sc.camera.lens, sc.camera.sensor
    for st in sc.station_names:
        rows = [i for i, im in enumerate(ip.image) if im == st]
        eo = sc.orientation(st)
        X = dict(zip(sc.targets.ids.tolist(), sc.target_points()))
        p = frames.camera_from_world(
            np.array([X[int(ip.target_id[i])] for i in rows]), X0=eo.X0, R_wc=eo.R_wc
        )
        centroid = lens.energy_centroid(p, sensor=sensor).pixel_px
        chief = lens.chief_ray_point(p, sensor=sensor).pixel_px
        got = np.stack([ip.col_px[rows], ip.row_px[rows]], -1)
        np.testing.assert_allclose(got, centroid, atol=1e-9, rtol=0)  # the same computation
        np.testing.assert_allclose(
            np.stack([ip.chief_col_px[rows], ip.chief_row_px[rows]], -1), chief, atol=1e-9
        )
    shift = np.hypot(ip.col_px - ip.chief_col_px, ip.row_px - ip.chief_row_px)
    # the coma shift of wide-22mm at f/4 on 19.6 µm pixels: a few hundredths to tenths of a pixel,
    # zero on the axis (measured up to 0.08 px)
    assert 0.01 < shift.max() < 0.5


def test_a_target_beyond_the_coverage_is_not_listed():
    """A station 1 m from the slope sees targets out to some 70° off the axis: those beyond
    wide-22mm's 46.7° have no image (NaN, not visible) and no row, as a target outside the
    image (the scene's lens covers the sensor, so they lie outside it too)."""
    from facadebench.render.truth_files import station_points, truth_image_points

    data = _quick_traced({"design": "wide-22mm"})
    data["stations"] = [{"name": "NEAR", "azimuth_deg": 90.0, "distance_m": 1.0, "height_m": 1.5}]
    sc = parse_scene(data, file="t.toml")
    ip, chief = station_points(sc, ["NEAR"])["NEAR"]
    eo = sc.orientation("NEAR")
    p = frames.camera_from_world(sc.target_points(), X0=eo.X0, R_wc=eo.R_wc)
    off_axis = np.degrees(np.arctan2(np.hypot(p[:, 0], p[:, 1]), -p[:, 2]))
    beyond = off_axis > sc.camera.lens.max_field_deg() + 0.1
    assert beyond.sum() >= 3 and (~beyond).sum() >= 3
    assert (
        np.isnan(ip.col_px[beyond]).all() and np.isnan(chief[beyond]).all() and not ip.visible[beyond].any()
    )
    assert np.isfinite(ip.col_px[~beyond]).all()
    listed = set(truth_image_points(sc, ["NEAR"]).target_id.tolist())
    assert not listed & set(sc.targets.ids[beyond].tolist())


def test_cameras_json_records_the_design_and_reads_back_strictly(wide_set, tmp_path):
    sc, out, _ = wide_set
    doc = json.loads((out / "truth" / "cameras.json").read_text())
    rec = doc["cameras"]["cam0"]["traced"]
    lens = sc.camera.lens
    assert doc["cameras"]["cam0"]["model"] == "traced" and "params" not in doc["cameras"]["cam0"]
    assert rec["design"] == "wide-22mm" and rec["settings"] == {
        "focal_mm": None,
        "f_number": 4.0,
        "focus_distance_m": 5.5,
        "sensor_offset_mm": [0.1, -0.05],
        "nominal_model": "brown",
    }
    assert rec["efl_mm"] == pytest.approx(22.0235, abs=1e-4)  # docs/lenses.md
    assert rec["f_number"] == pytest.approx(4.0, rel=1e-12)
    assert rec["entrance_pupil_z_mm"] == pytest.approx(12.089, abs=1e-3)
    assert rec["film_distance_mm"] == pytest.approx(lens.design.film_distance_mm(5.5), rel=1e-12)
    back = read_camera_file(out / "truth" / "cameras.json").lens
    assert back == lens and back.film_z_mm == pytest.approx(lens.film_z_mm, rel=1e-15)
    g = np.array([[10.0, 20.0], [600.0, 400.0], [1190.0, 790.0]])
    np.testing.assert_array_equal(
        back.unproject(g, sensor=sc.camera.sensor), lens.unproject(g, sensor=sc.camera.sensor)
    )
    for edit, field in (
        (lambda r: r.update(efl_mm=r["efl_mm"] * 1.001), "traced.efl_mm: "),
        (lambda r: r.update(colour="red"), "traced.colour: unknown key"),
        (lambda r: r.pop("film_distance_mm"), "traced.film_distance_mm: missing"),
        (lambda r: r["prescription"].update(stop_index=99), "traced.prescription: not a lens"),
    ):
        d = json.loads(json.dumps(doc))
        edit(d["cameras"]["cam0"]["traced"])
        (tmp_path / "c.json").write_text(json.dumps(d))
        with pytest.raises(ValueError) as e:
            read_camera_file(tmp_path / "c.json")
        assert field in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_the_nominal_camera_is_the_fitted_model_in_camera_nominal_json_and_the_manifest(wide_set):
    sc, out, facts = wide_set
    doc = json.loads((out / "camera_nominal.json").read_text())
    assert doc["fit"] == facts["nominal_fit"]
    fit = nominal_fit(sc.camera)
    assert doc["fit"] == fit.record() and fit.fit.model == "brown" and fit.fit.ap == "brown_full"
    # printed: brown's printed prior of the nominal focal length
    assert doc["model"] == "brown" and doc["params"]["c_mm"] == sc.camera.nominal_focal_mm
    assert all(v == 0 for k, v in doc["params"].items() if k != "c_mm")
    # the fitted model follows the traced lens over the sensor within its recorded error
    grid = np.stack(np.meshgrid(np.linspace(0, 1200, 13), np.linspace(0, 800, 9)), -1).reshape(-1, 2)
    rays = sc.camera.lens.unproject(grid, sensor=sc.camera.sensor)
    err = np.hypot(*(fit.lens.project(rays, sensor=sc.camera.sensor) - grid).T)
    assert err.max() <= fit.fit.max_px + 1e-9 and fit.fit.max_px < 0.01  # px
    # calibrated without errors: the fitted model itself, which is what adjust loads
    cal = dataclasses.replace(sc.camera, prior=PriorCalibration(kind="calibrated"))
    cal_doc = nominal_camera(sc.replace(camera=cal), fit=fit)
    from facadebench.adjust.io import read_camera

    (out / "cal.json").write_text(json.dumps(cal_doc))
    assert read_camera(out / "cal.json")["lens"] == fit.lens
    off = dataclasses.replace(cal, prior=PriorCalibration(kind="calibrated", c_error_mm=0.05))
    assert nominal_camera(sc.replace(camera=off), fit=fit)["params"]["c_mm"] == pytest.approx(
        fit.lens.c_mm + 0.05
    )
    colmap = (out / "colmap" / "cameras.txt").read_text()
    assert (
        "FULL_OPENCV fitted to the brown nominal camera (preset brown_full), itself fitted to the traced lens wide-22mm"
        in colmap
    )
    assert facts["colmap_camera_exact"] is False


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_each_designs_nominal_fit_is_facadebench_lens_figure(name, tmp_path):
    """Film at the infinity focus, axis at the sensor centre: the fit recorded in
    camera_nominal.json is the lens_fit.csv row of ``facadebench lens`` for that model and
    preset (the same grid and preset sequence: equal to 1e-9)."""
    sc = parse_scene(_quick_traced({"design": name, "focal_mm": FOCAL_MM[name]}), file="t.toml")
    doc = nominal_camera(sc)
    assert doc["fit"]["model"] == "brown"
    sensor = sc.camera.sensor
    report = lens_report(read_design(name).scaled(focal_mm=FOCAL_MM[name]), sensor)
    (row,) = [r for r in report.fits if r.model == "brown" and r.ap == doc["fit"]["ap"]]
    assert report.n_fitted == report.n_grid == doc["fit"]["grid_pixels"]
    assert doc["fit"]["rms_px"] == pytest.approx(row.rms_px, rel=1e-9, abs=1e-12)
    assert doc["fit"]["max_px"] == pytest.approx(row.max_px, rel=1e-9, abs=1e-12)
    rec = json.loads(json.dumps(doc))  # and the file the writer checks reads back
    (tmp_path / "n.json").write_text(json.dumps(rec))
    assert read_camera_file(tmp_path / "n.json").lens.name == "brown"
    # cameras.json of that design: its record and figures
    lens = sc.camera.lens
    assert isinstance(lens, TracedLens)
    from facadebench.render.truth_files import cameras_document

    cam = cameras_document(sc, [])["cameras"]["cam0"]["traced"]
    assert cam["efl_mm"] == pytest.approx(FOCAL_MM[name], rel=1e-12)
    assert cam["exit_pupil_diameter_mm"] == pytest.approx(lens.design.exit_pupil_diameter_mm)
    assert cam["max_field_deg"] == pytest.approx(read_design(name).max_field_deg(), abs=0.02)


@pytest.mark.parametrize(
    ("traced", "field", "what"),
    [
        (
            {"design": "wide-22mm", "focus_distance_m": 0.01},
            "camera.traced.focus_distance_m",
            "focus farther",
        ),
        ({"design": "fisheye-10mm"}, "camera.traced", "beyond the lens's coverage"),
        ({"design": "wide-23mm"}, "camera.traced.design", "unknown lens design"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, traced, field, what):
    import tomli_w

    scene = tmp_path / "s.toml"
    scene.write_text(tomli_w.dumps(_quick_traced(traced)))
    out = tmp_path / "out"
    assert main(["render", str(scene), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"facadebench: {scene}: {field}: ") and what in err, err
    assert not out.exists()
