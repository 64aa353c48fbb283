"""Stations rolled about their viewing direction (``roll_deg``, docs/conventions.md)."""

import dataclasses
import math

import numpy as np
import pytest

from facadebench.camera import LENS_MODELS
from facadebench.scenes import frames
from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict, station_orientation
from facadebench.study.distortion_network import NEAR_RING_FACTOR, calibration_network


@pytest.mark.parametrize("preset", ["paper", "quick"])
def test_roll_zero_keeps_orientations_and_files_bit_for_bit(preset):
    scene = load_scene(preset)
    for st in scene.stations:
        eo = scene.orientation(st)
        R = frames.look_at_rotation(st.position, scene.slope.centre)
        omega, phi, kappa = frames.opk_from_rotation(R)
        # exactly the unrolled computation: the same floats, not merely close ones
        assert (eo.omega, eo.phi, eo.kappa) == (float(omega), float(phi), float(kappa))
        assert np.array_equal(eo.X0, st.position)
    assert all("roll_deg" not in d for d in scene_to_dict(scene)["stations"])  # the file is unchanged


def test_station_rolled_90_images_the_unrolled_image_turned_clockwise():
    scene = load_scene("quick")
    pinhole = LENS_MODELS["brown"].printed_prior(20.0, scene.camera.sensor)  # distortion-free
    sensor = scene.camera.sensor
    X = scene.target_points()
    st = scene.stations[0]
    rolled = dataclasses.replace(st, roll_deg=90.0)
    q = []
    for s in (st, rolled):
        eo = station_orientation(s, scene.slope)
        q.append(
            sensor.photo_from_pixel(
                pinhole.project(frames.camera_from_world(X, X0=eo.X0, R_wc=eo.R_wc), sensor=sensor)
            )
        )
    # photo frame (x right, y up, about the principal point at the centre): a roll of +90°
    # turns the image content by -90° (clockwise): (x, y) -> (y, -x); exact up to rounding
    np.testing.assert_allclose(q[1][:, 0], q[0][:, 1], atol=1e-9)
    np.testing.assert_allclose(q[1][:, 1], -q[0][:, 0], atol=1e-9)


def test_roll_round_trips_through_the_scene_file_and_is_range_checked():
    scene = load_scene("quick")
    rolled = scene.replace(
        stations=(dataclasses.replace(scene.stations[0], roll_deg=90.0),) + scene.stations[1:]
    )
    d = scene_to_dict(rolled)
    assert d["stations"][0]["roll_deg"] == 90.0
    assert parse_scene(d).stations == rolled.stations
    d["stations"][0]["roll_deg"] = 270.0
    with pytest.raises(Exception, match="roll_deg"):
        parse_scene(d)


def test_calibration_network_adds_rolled_and_nearer_stations():
    scene = load_scene("quick")
    net = calibration_network(scene)
    n = len(scene.stations)
    assert len(net.stations) == 3 * n
    by = {s.name: s for s in net.stations}
    for st in scene.stations:
        assert by[st.name] == st
        r = by[f"{st.name}r90"]
        assert (r.azimuth_deg, r.distance_m, r.height_m, r.roll_deg) == (
            st.azimuth_deg,
            st.distance_m,
            st.height_m,
            90.0,
        )
        near = by[f"{st.name}n"]
        assert near.azimuth_deg == st.azimuth_deg and near.roll_deg == 0.0
        # the nearer ring: NEAR_RING_FACTOR times the horizontal distance, same height and aim
        assert near.distance_m == NEAR_RING_FACTOR * st.distance_m
        assert (near.height_m, near.aim) == (st.height_m, st.aim)
    assert math.isclose(NEAR_RING_FACTOR, 0.6)
