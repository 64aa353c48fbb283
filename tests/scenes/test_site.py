"""The [site] table (scenes/site.py): parsing, refusals, the sun's position, the shadow geometry."""

from __future__ import annotations

import copy
import datetime as dt
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from facadebench.formats.targets import read_targets, write_targets
from facadebench.render.truth_files import truth_targets
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict, scene_to_toml
from facadebench.scenes.site import (
    SHADOW_STATES,
    TARGET_BLACK,
    TARGET_WHITE,
    caster_box,
    scene_azimuth_deg,
    shadowed,
    solar_position,
    target_shadows,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "site.toml"


def _doc():
    return tomllib.loads(EXAMPLE.read_text())


def test_example_site_loads_and_round_trips():
    s = load_scene(str(EXAMPLE))
    assert s.site is not None and s.site.sky == "sunsky" and s.site.caster.kind == "parapet"
    assert s.site.ground is not None and s.site.surroundings is not None
    assert s.site.texture.joints == "blocks" and s.site.texture.weathering == 0.5
    # the site's sun sets the one sun of the scene (Lighting)
    assert (s.lighting.sun_azimuth_deg, s.lighting.sun_elevation_deg) == s.site.sun.angles()
    again = parse_scene(tomllib.loads(scene_to_toml(s)), file=s.source)
    assert again == s
    json.dumps(scene_to_dict(s))  # the image set's settings fingerprint is JSON of it
    d = _doc()
    d["site"]["sun"].update(date="2026-06-21", time="10:30")  # strings read as the TOML types
    assert parse_scene(d).site.sun == s.site.sun


def test_presets_have_no_site():
    for name in ("paper", "quick"):
        s = load_scene(name)
        assert s.site is None and "site" not in scene_to_dict(s)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["site"].update(colour=1), "site.colour"),
        (lambda d: d["site"]["ground"].update(albedo=0.3), "site.ground.albedo"),
        (lambda d: d["site"]["caster"].update(kind="roof"), "site.caster.kind"),
        (lambda d: d["site"]["caster"].update(gap_m=0.2), "site.caster.gap_m"),
        (lambda d: d["site"]["sun"].update(azimuth_deg=90.0), "site.sun.date"),
        (lambda d: d["site"]["sun"].update(time=dt.time(2, 0)), "site.sun.time"),
        (lambda d: d["site"]["sun"].update(time="half past ten"), "site.sun.time"),
        (lambda d: d["site"]["sun"].update(date="2026-13-01"), "site.sun.date"),
        (lambda d: d["site"]["sun"].update(facing_azimuth_deg=340.0), "site.sun.time"),
        (lambda d: d["site"].update(wall_albedo_rgb=[0.4, 0.4]), "site.wall_albedo_rgb"),
        (lambda d: d["site"].update(wall_albedo_rgb=[0.4, 1.4, 0.4]), "site.wall_albedo_rgb"),
        (lambda d: d["site"]["surroundings"].update(distance_m=0.5), "site.surroundings.distance_m"),
        (lambda d: d["site"]["texture"].update(joints="bricks"), "site.texture.joints"),
        (lambda d: d["lighting"].update(sun_elevation_deg=30.0), "lighting.sun_elevation_deg"),
        (lambda d: d["site"].update(sky="uniform"), "site.turbidity"),
    ],
)
def test_bad_site_is_one_line_naming_the_field(edit, field):
    d = copy.deepcopy(_doc())
    edit(d)
    with pytest.raises(SceneError) as e:
        parse_scene(d, file="site.toml")
    msg = str(e.value)
    assert msg.startswith(f"site.toml: {field}: ") and "\n" not in msg, msg


def test_sun_angles_form_sets_lighting():
    d = _doc()
    d["site"]["sun"] = {"azimuth_deg": 100.0, "elevation_deg": 30.0}
    s = parse_scene(d)
    assert (s.lighting.sun_azimuth_deg, s.lighting.sun_elevation_deg) == (100.0, 30.0)


def test_solar_position_known_values():
    # equinox-like sanity: at solar noon the elevation is 90 - |latitude - declination|; on
    # 2026-06-21 the declination is 23.44 deg (the solstice), so at 48 N the noon sun stands at
    # 65.44 deg in the south. Solar noon at 0 deg longitude, UTC, is 12:00 + the equation of
    # time (-1.8 min on 21 June); the search below finds it to within a minute.
    best = max(
        (solar_position(date=dt.date(2026, 6, 21), time=dt.time(12, m), latitude_deg=48.0, longitude_deg=0.0)
         for m in range(0, 10)),
        key=lambda ae: ae[1],
    )  # fmt: skip
    # 0.02 deg: the declination at the solstice (23.436) and the algorithm's accuracy (0.01)
    assert best[1] == pytest.approx(90.0 - 48.0 + 23.436, abs=0.02)
    assert best[0] == pytest.approx(180.0, abs=1.0)  # within a minute of noon: < 1 deg of azimuth
    # morning sun in the east, afternoon in the west, southern hemisphere noon sun in the north
    am = solar_position(date=dt.date(2026, 3, 20), time=dt.time(8, 0), latitude_deg=30.0, longitude_deg=0.0)
    pm = solar_position(date=dt.date(2026, 3, 20), time=dt.time(16, 0), latitude_deg=30.0, longitude_deg=0.0)
    assert 60 < am[0] < 120 and 240 < pm[0] < 300
    south = solar_position(
        date=dt.date(2026, 6, 21), time=dt.time(12, 0), latitude_deg=-30.0, longitude_deg=0.0
    )
    assert abs(south[0] - 360.0) < 2.0 or south[0] < 2.0
    # a UTC offset moves the local clock, not the sun
    a = solar_position(date=dt.date(2026, 6, 21), time=dt.time(10, 0), latitude_deg=48.0, longitude_deg=11.0)
    b = solar_position(
        date=dt.date(2026, 6, 21),
        time=dt.time(12, 0),
        latitude_deg=48.0,
        longitude_deg=11.0,
        utc_offset_h=2.0,
    )
    assert a == pytest.approx(b, abs=1e-9)


def test_scene_azimuth_of_compass():
    # the face looks south (+Z = south): the sun in the south is straight in front (90 deg);
    # the sun in the west lies along -X (X = up x facing = east): 180 deg
    assert scene_azimuth_deg(180.0, facing_azimuth_deg=180.0) == pytest.approx(90.0)
    assert scene_azimuth_deg(270.0, facing_azimuth_deg=180.0) == pytest.approx(180.0)
    assert scene_azimuth_deg(90.0, facing_azimuth_deg=180.0) == pytest.approx(0.0)


def _vertical_parapet_scene(depth_m: float, elevation_deg: float):
    d = _doc()
    d["slope"]["slope_deg"] = 90.0
    d["site"]["caster"] = {"kind": "parapet", "depth_m": depth_m, "height_m": 0.5}
    d["site"]["sun"] = {"azimuth_deg": 90.0, "elevation_deg": elevation_deg}
    return parse_scene(d)


def test_shadow_of_a_parapet_on_a_vertical_wall_is_depth_tan_elevation():
    # sun straight in front at elevation e: the parapet's edge, depth D in front of the face,
    # shades the face down to D tan e below the top edge (exact: a line, no penumbra here)
    D, e = 0.5, 50.0
    s = _vertical_parapet_scene(D, e)
    H = s.slope.slant_height_m
    edge = H - D * math.tan(math.radians(e))
    ss = np.array([edge - 0.01, edge + 0.01, H - 0.001, 0.5])
    P = s.slope.world_from_slope(np.zeros_like(ss), ss)
    assert shadowed(P, s.lighting.sun_direction, caster_box(s)).tolist() == [False, True, True, False]


def test_target_shadow_states_follow_the_edge():
    s = _vertical_parapet_scene(0.5, 50.0)
    sh = target_shadows(s)
    H = s.slope.slant_height_m
    edge = H - 0.5 * math.tan(math.radians(50.0))
    R = 3.5 * s.targets.dot_radius_m  # ring12's ring_outer is 3.5 r
    for t, st, f, c in zip(s.targets.items, sh.state, sh.fraction, sh.centre):
        assert st in SHADOW_STATES
        assert c == (t.s_m > edge)
        if t.s_m - R > edge:
            assert st == "shadowed" and f == 1.0
        elif t.s_m + R < edge:
            assert st == "lit" and f == 0.0
        else:
            assert st == "partly" and 0 < f < 1
    # the example's grid puts a row right on the edge: move the parapet to get partly shaded
    # targets, and check that all three states can occur
    d = _doc()
    d["site"]["caster"]["depth_m"] = 0.4
    states = set(target_shadows(parse_scene(d)).state) | set(sh.state)
    assert "partly" in states and "lit" in states


def test_no_caster_no_shadow_and_truth_columns(tmp_path):
    d = _doc()
    del d["site"]["caster"]
    s = parse_scene(d)
    sh = target_shadows(s)
    assert set(sh.state) == {"lit"} and not sh.centre.any()
    # truth/targets.csv carries the shadow columns for a site, and reads back
    s2 = load_scene(str(EXAMPLE))
    p = write_targets(tmp_path / "targets.csv", truth_targets(s2))
    header = p.read_text().splitlines()[0]
    assert header.endswith(",shadow,shadow_fraction,centre_shadowed")
    back = read_targets(p)
    ref = target_shadows(s2)
    assert back.shadow.tolist() == ref.state.tolist()
    assert np.array_equal(back.shadow_fraction, ref.fraction) and np.array_equal(
        back.centre_shadowed, ref.centre
    )
    # and a scene without a site writes the file as before (no shadow columns)
    q = write_targets(tmp_path / "q.csv", truth_targets(load_scene("quick")))
    assert q.read_text().splitlines()[0] == "target_id,code,x_m,y_m,z_m,nx,ny,nz,dot_radius_m"
    assert read_targets(q).shadow is None


def test_target_colour_defaults_match_the_renderer():
    from facadebench.render import build

    assert (TARGET_WHITE, TARGET_BLACK) == (build.DECAL_WHITE, build.DECAL_BLACK)


def test_shadow_columns_are_read_strictly(tmp_path):
    from facadebench.formats.table import FormatError

    p = write_targets(tmp_path / "t.csv", truth_targets(load_scene(str(EXAMPLE))))
    lines = p.read_text().splitlines()
    bad_state = [lines[0]] + [lines[1].replace(",lit,", ",dim,")] + lines[2:]
    (tmp_path / "a.csv").write_text("\n".join(bad_state) + "\n")
    with pytest.raises(FormatError, match=r"line 2: shadow 'dim'"):
        read_targets(tmp_path / "a.csv")
    cut = [",".join(r.split(",")[:-1]) for r in lines]  # centre_shadowed missing
    (tmp_path / "b.csv").write_text("\n".join(cut) + "\n")
    with pytest.raises(FormatError, match="centre_shadowed missing"):
        read_targets(tmp_path / "b.csv")
    frac = [lines[0]] + [lines[1].replace(",lit,0.0,", ",lit,1.5,")] + lines[2:]
    (tmp_path / "c.csv").write_text("\n".join(frac) + "\n")
    with pytest.raises(FormatError, match="shadow_fraction"):
        read_targets(tmp_path / "c.csv")


def test_shadow_of_an_overhang_starts_at_its_underside():
    # an overhang gap g above the top edge, depth D: with the sun straight in front at
    # elevation e the shadow on a vertical face reaches down to H + g - D tan e
    d = _doc()
    d["slope"]["slope_deg"] = 90.0
    d["site"]["caster"] = {"kind": "overhang", "depth_m": 1.2, "gap_m": 0.3, "height_m": 0.15}
    d["site"]["sun"] = {"azimuth_deg": 90.0, "elevation_deg": 45.0}
    s = parse_scene(d)
    H = s.slope.slant_height_m
    edge = H + 0.3 - 1.2 * math.tan(math.radians(45.0))  # 0.9 m below the top edge
    ss = np.array([edge - 0.01, edge + 0.01, H - 0.01])
    P = s.slope.world_from_slope(np.zeros_like(ss), ss)
    assert shadowed(P, s.lighting.sun_direction, caster_box(s)).tolist() == [False, True, True]
    lo, hi = caster_box(s)
    assert hi[1] - lo[1] == pytest.approx(0.15) and lo[1] == pytest.approx(H + 0.3)
