"""Stations beyond the arc (scenes/network.py): look-at, pose and generated stations."""

import math

import numpy as np
import pytest

from facadebench.scenes import frames
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict, scene_to_toml


def _with_stations(entries, preset="quick"):
    d = scene_to_dict(load_scene(preset))
    d["stations"] = entries
    return d


def test_look_at_station_is_the_arc_station_at_its_position():
    scene = load_scene("quick")
    st = scene.stations[0]
    X0 = [float(v) for v in st.position]
    look = parse_scene(_with_stations([{"name": "L", "X0_m": X0}])).stations[0]
    assert look.position.tolist() == X0  # the position as given, bit for bit
    a, b = scene.orientation(st), scene.orientation(look)
    # the same look-at computation from the same position: equal up to the atan2/hypot
    # round trip of the derived azimuth (not used by the orientation), i.e. exactly
    np.testing.assert_array_equal(a.R_wc, b.R_wc)
    assert look.azimuth_deg == pytest.approx(st.azimuth_deg, abs=1e-12)
    assert look.distance_m == pytest.approx(st.distance_m, abs=1e-12)


def test_pose_station_takes_its_rotation_as_given_and_roll_adds_to_kappa():
    d = _with_stations(
        [
            {
                "name": "P",
                "pose": {"X0_m": [1.0, 2.0, 5.0], "omega_deg": 10.0, "phi_deg": 5.0, "kappa_deg": -3.0},
            },
            {
                "name": "Q",
                "pose": {"X0_m": [1.0, 2.0, 5.0], "omega_deg": 10.0, "phi_deg": 5.0, "kappa_deg": -3.0},
                "roll_deg": 4.0,
            },
        ]
    )
    scene = parse_scene(d)
    eo = scene.orientation("P")
    R = frames.rotation_from_opk(math.radians(10.0), math.radians(5.0), math.radians(-3.0))
    np.testing.assert_allclose(eo.R_wc, R, atol=1e-15)
    assert eo.X0.tolist() == [1.0, 2.0, 5.0]
    assert eo.angles_deg == pytest.approx((10.0, 5.0, -3.0), abs=1e-12)
    # R_z(kappa) R_z(roll) = R_z(kappa + roll): a rolled pose is the pose with kappa + roll
    assert scene.orientation("Q").angles_deg == pytest.approx((10.0, 5.0, 1.0), abs=1e-12)


def test_pose_from_a_look_at_rotation_images_the_targets_where_the_look_at_station_does():
    scene = load_scene("quick")
    st = scene.stations[1]
    eo = scene.orientation(st)
    pose = {"X0_m": eo.X0.tolist(), "omega_deg": eo.angles_deg[0], "phi_deg": eo.angles_deg[1]}
    pose["kappa_deg"] = eo.angles_deg[2]
    p = parse_scene(_with_stations([{"name": "P", "pose": pose}]))
    X = scene.target_points()
    a = frames.camera_from_world(X, X0=eo.X0, R_wc=eo.R_wc)
    e2 = p.orientation("P")
    b = frames.camera_from_world(X, X0=e2.X0, R_wc=e2.R_wc)
    # degrees <-> radians round trip: ~1e-16 rad on a ~6 m range is far below 1e-12 m
    np.testing.assert_allclose(b, a, atol=1e-12)


def test_strip_generator_stands_parallel_cameras_on_a_line():
    d = _with_stations(
        [
            {
                "name": "S",
                "generator": "strip",
                "distance_m": 6.0,
                "height_m": 1.5,
                "x_from_m": -2.0,
                "x_to_m": 2.0,
                "count": 5,
                "roll_deg": 90.0,
            }
        ]
    )
    scene = parse_scene(d)
    assert scene.station_names == ("S1", "S2", "S3", "S4", "S5")
    P = np.array([s.position for s in scene.stations])
    np.testing.assert_allclose(P[:, 0], np.linspace(-2, 2, 5), atol=1e-15)
    assert np.all(P[:, 1] == 1.5) and np.all(P[:, 2] == 6.0)
    for s in scene.stations:
        eo = scene.orientation(s)
        # view "normal": the optical axis is the slope's inward normal (parallel axes)
        np.testing.assert_allclose(eo.optical_axis, -scene.slope.normal, atol=1e-12)
        assert s.roll_deg == 90.0


def test_grid_and_ring_generators():
    d = _with_stations(
        [
            {
                "name": "G",
                "generator": "grid",
                "distance_m": 7.0,
                "heights_m": [1.0, 2.5],
                "offsets_m": [-1.0, 0.0, 1.0],
                "view": "centre",
            },
            {
                "name": "R",
                "generator": "ring",
                "radius_m": 5.5,
                "heights_m": [2.0, 3.0],
                "azimuth_from_deg": 95.0,
                "azimuth_to_deg": 55.0,
                "count": 5,
            },
        ]
    )
    scene = parse_scene(d)
    names = scene.station_names
    assert names[:6] == ("G1", "G2", "G3", "G4", "G5", "G6") and len(names) == 16
    assert names[6:9] == ("R01", "R02", "R03") and names[-1] == "R10"  # padded to the count's width
    G = np.array([scene.station(n).position for n in names[:6]])
    np.testing.assert_array_equal(G, [[x, h, 7.0] for h in (1.0, 2.5) for x in (-1.0, 0.0, 1.0)])
    # the ring about O at height 2 m is the quick preset's arc: same orientations to rounding
    quick = load_scene("quick")
    for ring_name, arc in zip(("R01", "R03", "R05"), quick.stations):
        a, b = quick.orientation(arc), scene.orientation(ring_name)
        np.testing.assert_allclose(b.X0, a.X0, atol=1e-12)
        np.testing.assert_allclose(b.R_wc, a.R_wc, atol=1e-12)
    assert scene.station("R06").position[1] == 3.0


def test_every_form_round_trips_through_the_scene_file():
    d = _with_stations(
        [
            {"name": "A", "azimuth_deg": 80.0, "distance_m": 5.5, "height_m": 2.0},
            {"name": "L", "X0_m": [0.5, 1.8, 5.0], "aim": [0.0, 1.0, -0.3], "roll_deg": -30.0},
            {
                "name": "P",
                "pose": {"X0_m": [0.0, 1.5, 5.5], "omega_deg": 5.0, "phi_deg": 0.0, "kappa_deg": 0.0},
            },
            {
                "name": "S",
                "generator": "strip",
                "distance_m": 6.0,
                "height_m": 1.5,
                "x_from_m": -1.0,
                "x_to_m": 1.0,
                "count": 2,
            },
        ]
    )
    scene = parse_scene(d)
    import tomllib

    again = parse_scene(tomllib.loads(scene_to_toml(scene)))
    assert again.stations == scene.stations
    written = scene_to_dict(scene)["stations"]
    assert written[1] == {"name": "L", "X0_m": [0.5, 1.8, 5.0], "aim": [0.0, 1.0, -0.3], "roll_deg": -30.0}
    assert "pose" in written[2] and written[3]["name"] == "S1" and "X0_m" in written[3]


@pytest.mark.parametrize(
    "entry, field, fix",
    [
        (
            {
                "name": "P",
                "pose": {"X0_m": [0, 1, 5], "omega_deg": 0, "phi_deg": 0, "kappa_deg": 0, "yaw": 1},
            },
            r"stations\[0\]\.pose\.yaw",
            "unknown key",
        ),
        (
            {"name": "P", "pose": {"X0_m": [0, 1, 5], "omega_deg": 0, "phi_deg": 0}},
            r"stations\[0\]\.pose\.kappa_deg",
            "missing",
        ),
        ({"name": "X", "X0_m": [0, 1, 5], "azimuth_deg": 90.0}, r"stations\[0\]\.X0_m", "one form"),
        (
            {
                "name": "X",
                "pose": {"X0_m": [0, 1, 5], "omega_deg": 0, "phi_deg": 0, "kappa_deg": 0},
                "aim": [0, 0, 0],
            },
            r"stations\[0\]\.aim",
            "remove aim",
        ),
        ({"name": "X", "X0_m": [0, 1, -5]}, r"stations\[0\]\.X0_m", "behind or inside the slope"),
        (
            {
                "name": "S",
                "generator": "ring",
                "radius_m": 5.0,
                "heights_m": [2.0],
                "azimuth_from_deg": 0.0,
                "azimuth_to_deg": -40.0,
                "count": 3,
            },
            r"stations\[0\]\.generator",
            "S2 at .* behind",
        ),
        (
            {
                "name": "S",
                "generator": "strip",
                "distance_m": 6.0,
                "height_m": 1.5,
                "x_from_m": 0.0,
                "x_to_m": 1.0,
                "count": 2,
                "aim": [0, 0, 0],
            },
            r"stations\[0\]\.aim",
            'view = "aim"',
        ),
        (
            {"name": "S", "generator": "spiral"},
            r"stations\[0\]\.generator",
            "choose one of grid, ring, strip",
        ),
        (
            {"name": "S", "generator": "grid", "distance_m": 6.0, "heights_m": [], "offsets_m": [0.0]},
            r"stations\[0\]\.heights_m",
            "at least one",
        ),
        (
            {"name": "A", "azimuth_deg": 80.0, "distance_m": 5.5, "height_m": 2.0, "camera": "tele"},
            r"stations\[0\]\.camera",
            "unknown camera 'tele'",
        ),
    ],
)
def test_bad_station_entries_are_one_line_errors_naming_the_field(entry, field, fix):
    with pytest.raises(SceneError, match=rf"^my\.toml: {field}: .*{fix}") as e:
        parse_scene(_with_stations([entry]), file="my.toml")
    assert "\n" not in str(e.value)


def test_generated_names_may_not_collide():
    d = _with_stations(
        [
            {"name": "S1", "azimuth_deg": 80.0, "distance_m": 5.5, "height_m": 2.0},
            {
                "name": "S",
                "generator": "strip",
                "distance_m": 6.0,
                "height_m": 1.5,
                "x_from_m": -1.0,
                "x_to_m": 1.0,
                "count": 2,
            },
        ]
    )
    with pytest.raises(SceneError, match=r"stations\[1\]\.name: station 'S1' appears twice"):
        parse_scene(d, file="my.toml")


def test_the_docs_example_network_loads_and_every_station_sees_the_wall():
    from pathlib import Path

    from facadebench.scenes.truth import image_points

    path = Path(__file__).resolve().parents[2] / "docs" / "examples" / "network.toml"
    scene = load_scene(str(path))
    assert len(scene.station_names) == 16
    assert scene.camera_id("G1") == "tele" and scene.camera_id("S1") == "cam0"  # two bodies
    for st in scene.stations:
        # the example is meant to be rendered: every station images at least half the targets
        assert image_points(scene, st).visible.sum() >= 10, st.name
