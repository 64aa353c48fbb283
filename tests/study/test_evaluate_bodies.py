"""The intrinsics of an image set of several camera bodies are scored against the right body:
named, or the one whose sensor has the result camera's size; an ambiguous or unknown choice
is a one-line refusal. Written without rendering (``write_truth`` and the scene file)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from facadebench.camera import Sensor
from facadebench.render.truth_files import write_truth
from facadebench.scenes.io import atomic_write_text
from facadebench.scenes.scene import load_scene, scene_to_toml
from facadebench.study.evaluate import EvaluateError, evaluate_intrinsics

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "network.toml"


@pytest.fixture(scope="module")
def two_bodies(tmp_path_factory):
    scene = load_scene(str(EXAMPLE))
    assert len(scene.cameras) == 2
    d = tmp_path_factory.mktemp("bodies")
    write_truth(scene, scene.station_names, d)
    atomic_write_text(d / "scene.toml", scene_to_toml(scene))
    return scene, d


def test_each_body_scores_zero_against_itself_and_not_against_the_other(two_bodies):
    scene, d = two_bodies
    (a, cam_a), (b, cam_b) = scene.cameras.items()
    for cam in (cam_a, cam_b):  # chosen by sensor size: the true lens projects as itself
        sc = evaluate_intrinsics(cam.lens, cam.sensor, d)
        assert sc.proj_diff_max_px < 1e-9 and abs(sc.focal_error_px) < 1e-9
    # the other body's lens on this body's sensor, named: the focal lengths differ, so the
    # focal error is the difference of the two bodies' focal lengths in this body's pixels
    other = cam_b.lens.for_sensor(cam_b.sensor, cam_a.sensor)
    sc = evaluate_intrinsics(other, cam_a.sensor, d, truth_camera=a, model_rotation=False)
    expected = other.focal_px(cam_a.sensor) - cam_a.lens.focal_px(cam_a.sensor)
    assert abs(expected) > 1.0 and sc.focal_error_px == pytest.approx(expected, abs=1e-9)


def test_an_unknown_or_ambiguous_body_is_refused(two_bodies):
    scene, d = two_bodies
    cam = scene.camera
    with pytest.raises(EvaluateError, match="no camera 'nope'"):
        evaluate_intrinsics(cam.lens, cam.sensor, d, truth_camera="nope")
    odd = Sensor(width_px=cam.width_px + 10, height_px=cam.height_px, pixel_pitch_mm=cam.pixel_pitch_mm)
    with pytest.raises(EvaluateError, match="none of its cameras") as e:
        evaluate_intrinsics(cam.lens.for_sensor(cam.sensor, odd), odd, d)
    assert "\n" not in str(e.value)


def test_two_bodies_of_one_sensor_size_need_a_name(tmp_path):
    scene = load_scene(str(EXAMPLE))
    (a, cam_a), (b, cam_b) = scene.cameras.items()
    same = dataclasses.replace(cam_b, width_px=cam_a.width_px, height_px=cam_a.height_px)
    scene = dataclasses.replace(scene, other_cameras=((b, same),))
    write_truth(scene, scene.station_names, tmp_path)
    atomic_write_text(tmp_path / "scene.toml", scene_to_toml(scene))
    with pytest.raises(EvaluateError, match="2 of its cameras"):
        evaluate_intrinsics(cam_a.lens, cam_a.sensor, tmp_path)
    sc = evaluate_intrinsics(cam_a.lens, cam_a.sensor, tmp_path, truth_camera=a)
    assert sc.proj_diff_max_px < 1e-9
