"""The ``traced`` lens model (camera/traced.py): a real design as the truth camera, its
projection through the chief ray, its refusal as an adjustment model, and the scene's
``[camera.traced]`` table."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from facadebench.adjust import Camera as AdjustCamera
from facadebench.camera import LensInverseError, Sensor, TracedLens, lens_from_dict
from facadebench.formats.prescription import read_design
from facadebench.scenes.scene import SceneError, parse_scene, preset_path, scene_to_dict

APSC = Sensor(width_px=1200, height_px=800, pixel_pitch_mm=0.0196)


@pytest.fixture(scope="module")
def wide():
    return TracedLens.from_settings(
        read_design("wide-22mm"), f_number=4.0, focus_distance_m=5.0, sensor_offset_mm=(0.1, -0.05)
    )


def _grid(sensor, n=(13, 9)):
    g = np.meshgrid(np.linspace(0, sensor.width_px, n[0]), np.linspace(0, sensor.height_px, n[1]))
    return np.stack(g, -1).reshape(-1, 2)


def test_project_inverts_unproject_over_the_sensor(wide):
    g = _grid(APSC)
    d = wide.unproject(g, sensor=APSC)
    np.testing.assert_allclose(d[:, 2], -1.0)
    # both directions converge to 1e-9 mm on the film (5e-8 px): 1e-6 px is the lens layer's INVERSE_TOL_PX
    np.testing.assert_allclose(wide.project(d, sensor=APSC), g, atol=1e-6, rtol=0)


def test_the_optical_axis_meets_the_sensor_at_the_principal_point(wide):
    q = wide.project(np.array([0.0, 0.0, -1.0]), sensor=APSC)
    np.testing.assert_allclose(q, APSC.pixel_from_photo([0.1, -0.05]), atol=1e-9)


def test_radial_image_height_is_the_designs_distortion(wide):
    """A direction at field angle θ lands at f·tanθ·(1 + distortion) from the principal point,
    on the side of the point (the photo frame is upright); the film here is at the 5 m focus,
    so the scale is the film distance's, not the EFL's: compare with the design's own number."""
    theta = np.radians([5.0, 15.0, 25.0])
    p = np.stack([np.sin(theta) * math.cos(0.3), np.sin(theta) * math.sin(0.3), -np.cos(theta)], -1)
    photo = APSC.photo_from_pixel(wide.project(p, sensor=APSC)) - [0.1, -0.05]
    r = np.hypot(*photo.T)
    f = wide.design.efl_mm
    expected = f * np.tan(theta) * (1 + wide.design.distortion(np.degrees(theta), film_z_mm=wide.film_z_mm))
    np.testing.assert_allclose(r, expected, rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(photo[:, 1], photo[:, 0]), 0.3, atol=1e-12)


def test_a_field_beyond_the_coverage_is_one_clear_error(wide):
    far = np.array([[math.tan(math.radians(60.0)), 0.0, -1.0]])
    with pytest.raises(
        LensInverseError, match=r"traced lens wide-22mm: a direction beyond the lens's coverage"
    ):
        wide.project(far, sensor=APSC)
    assert np.isnan(wide.project(far, sensor=APSC, on_failure="nan")).all()


def test_truth_only_not_an_adjustment_model(wide):
    assert TracedLens.ap_presets == {} and TracedLens.param_names == ()
    with pytest.raises(ValueError, match=r"the traced lens model is truth only and cannot be adjusted; fit"):
        AdjustCamera.with_ap(wide, APSC, "none")
    with pytest.raises(ValueError, match=r"lens model 'traced' is truth only .*\[camera.traced\]"):
        lens_from_dict("traced", {})


def _quick_with(traced: dict, **camera) -> dict:
    data = tomllib.loads(preset_path("quick").read_text())
    del data["camera"]["params"]
    data["camera"].update({"lens": "traced", "traced": traced, **camera})
    return data


def test_scene_traced_table_reads_and_writes_back():
    sc = parse_scene(
        _quick_with(
            {
                "design": "wide-22mm",
                "focal_mm": 20.0,
                "f_number": 8.0,
                "focus_distance_m": 10.0,
                "sensor_offset_mm": [0.05, -0.02],
            }
        ),
        file="t.toml",
    )
    lens = sc.camera.lens
    assert isinstance(lens, TracedLens) and lens.nominal_model == "brown"
    assert lens.design.efl_mm == pytest.approx(20.0, rel=1e-12)
    assert lens.design.f_number() == pytest.approx(8.0, rel=1e-12)
    assert lens.film_z_mm - lens.design.length_mm == pytest.approx(lens.design.film_distance_mm(10.0))
    assert parse_scene(scene_to_dict(sc), file="t.toml") == sc


@pytest.mark.parametrize(
    "traced, camera, field, what",
    [
        ({"design": "wide-24mm"}, {}, "camera.traced.design", "unknown lens design 'wide-24mm'; the shipped"),
        ({"design": "wide-22mm", "focus_m": 3}, {}, "camera.traced.focus_m", "unknown key"),
        (
            {"design": "wide-22mm", "focus_distance_m": 0.01},
            {},
            "camera.traced.focus_distance_m",
            "focus farther",
        ),
        ({"design": "wide-22mm", "f_number": 0.5}, {}, "camera.traced.f_number", "is no faster than f/"),
        (
            {"design": "wide-22mm", "nominal_model": "traced"},
            {},
            "camera.traced.nominal_model",
            "unknown value",
        ),
        ({"design": "wide-22mm"}, {"f_number": 4.0}, "camera.f_number", "set it there"),
        ({"design": "wide-22mm"}, {"params": {}}, "camera.params", "has no parameters"),
    ],
)
def test_scene_traced_table_errors_name_the_field(traced, camera, field, what):
    with pytest.raises(SceneError) as e:
        parse_scene(_quick_with(traced, **camera), file="t.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"t.toml: {field}: ") and what in msg, msg


def test_scene_design_path_relative_to_the_scene_and_malformed_rows(tmp_path):
    (tmp_path / "lens.csv").write_text(
        "radius_mm,thickness_mm,ior_after,aperture_diameter_mm\n50,5,1.5,20\n-50,2,x,20\n0,0,0,10\n"
    )
    with pytest.raises(SceneError) as e:
        parse_scene(_quick_with({"design": "lens.csv"}), file=str(tmp_path / "s.toml"))
    msg = str(e.value)
    assert (
        "camera.traced.design" in msg and f"{tmp_path / 'lens.csv'}: line 3: ior_after: not a number" in msg
    )


@pytest.mark.parametrize("name", ["wide-22mm", "dgauss-50mm", "telephoto-250mm", "fisheye-10mm"])
def test_the_image_circle_bounds_the_sensors_a_design_covers(name):
    """``TracedLens.coverage_mm`` is the radius of the image circle: a 3:2 sensor whose corners
    lie 1 % inside it is covered, one whose corners lie 1 % outside is refused (the 400-angle
    scan resolves the circle far better than 1 %: its steps are 1/400 of the field)."""
    lens = TracedLens.from_settings(read_design(name))
    r = lens.coverage_mm
    pitch = 0.004
    for factor, covered in ((0.99, True), (1.01, False)):
        half_diag_px = factor * r / pitch
        w = int(2 * half_diag_px * 3 / math.sqrt(13))
        sensor = Sensor(width_px=w, height_px=int(w * 2 / 3), pixel_pitch_mm=pitch)
        corner = math.hypot(sensor.width_px, sensor.height_px) / 2 * pitch
        assert (corner <= r) == covered  # the sensor is where the test means it to be
        assert (lens.fold_over(sensor=sensor) is None) == covered
