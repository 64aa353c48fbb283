"""``facadebench scene`` of a scene with several camera bodies: every body (name, lens model or
traced design, focal length, sensor, the stations that use it) and each station's body."""

from __future__ import annotations

import re

import pytest

from facadebench.scenes.scene import load_scene, scene_to_toml
from facadebench.scenes.truth import corner_distortion_px
from facadebench.study.summary import summarize_scene
from tests.bodies import quick_with_bodies, tele_body

#: a 28 mm Brown body (1000 x 800 px of 19.6 µm) and a traced wide-angle design on 12 µm pixels
TELE = tele_body({"c_mm": 28.4, "k1_per_mm2": 1.5e-4})
TRACED = {
    "name": "traced wide body",
    "width_px": 900,
    "height_px": 600,
    "pixel_pitch_mm": 0.012,
    "nominal_focal_mm": 20.0,
    "lens": "traced",
    "traced": {"design": "wide-22mm", "focal_mm": 20.0, "f_number": 8.0},
}


@pytest.fixture(scope="module")
def three_bodies():
    return quick_with_bodies(
        {"tele": TELE, "wide": TRACED},
        stations=[
            {"name": "T1", "azimuth_deg": 100.0, "distance_m": 7.7, "height_m": 2.5, "camera": "tele"},
            {"name": "T2", "azimuth_deg": 70.0, "distance_m": 7.7, "height_m": 1.5, "camera": "tele"},
            {"name": "W1", "azimuth_deg": 85.0, "distance_m": 5.0, "height_m": 2.0, "camera": "wide"},
        ],
    )


def test_describe_lists_every_body_and_its_stations(three_bodies):
    text = three_bodies.describe()
    lines = text.splitlines()
    body = {ln.split(":")[0].strip(): ln for ln in lines if re.match(r"^  (cam0|tele|wide): ", ln)}
    assert list(body) == ["cam0", "tele", "wide"], text
    # the default body: the quick preset's 20 mm Brown lens, c 20.35 mm, 1200 x 800 px of
    # 19.6 µm = 23.52 x 15.68 mm, used by the three arc stations
    assert "brown lens, 20 mm (c 20.35 mm)" in body["cam0"]
    assert "1200 × 800 px of 19.6 µm (23.52 × 15.68 mm)" in body["cam0"]
    assert body["cam0"].endswith("stations ST1, ST3, ST5")
    assert "brown lens, 28 mm (c 28.4 mm)" in body["tele"] and body["tele"].endswith("stations T1, T2")
    assert "1000 × 800 px of 19.6 µm (19.6 × 15.68 mm)" in body["tele"]
    # the traced body: its design named, its principal distance the design's (scaled to 20 mm)
    c_traced = three_bodies.cameras["wide"].lens.focal_mm(three_bodies.cameras["wide"].sensor)
    assert abs(c_traced - 20.0) < 1.0  # the design scaled to the 20 mm setting (paraxial EFL)
    assert f"traced lens (design wide-22mm), 20 mm (c {c_traced:.4g} mm)" in body["wide"]
    assert "900 × 600 px of 12 µm (10.8 × 7.2 mm)" in body["wide"] and body["wide"].endswith("stations W1")


def test_a_one_body_scene_describes_its_one_camera():
    text = load_scene("quick").describe()
    assert "1 camera body" in text and "cam0: APS-C format at 1200 x 800 px, 20 mm lens" in text


def test_summary_and_printout_name_each_station_s_body(three_bodies, tmp_path, capsys, monkeypatch):
    s = summarize_scene(three_bodies)
    assert {f.name: f.camera for f in s.stations} == {
        "ST1": "cam0",
        "ST3": "cam0",
        "ST5": "cam0",
        "T1": "tele",
        "T2": "tele",
        "W1": "wide",
    }
    # each body's distortion at its own image border (not the default body's for all)
    by_id = {c.id: c for c in s.cameras}
    for cid in ("cam0", "tele", "wide"):
        assert by_id[cid].corner_distortion_px == corner_distortion_px(three_bodies.body_scene(cid))
    assert by_id["tele"].corner_distortion_px < by_id["cam0"].corner_distortion_px  # K1 1.5e-4 < 3.5e-4

    from facadebench.study.cli import main

    path = tmp_path / "three.toml"
    path.write_text(scene_to_toml(three_bodies))
    monkeypatch.setenv("COLUMNS", "200")
    assert main(["scene", str(path)]) == 0
    out = capsys.readouterr().out
    assert "3 camera bodies" in out
    for cid, name in (("cam0", "APS-C format"), ("tele", "second body, 28 mm"), ("wide", "traced wide body")):
        assert re.search(rf"│ {cid} +│ {re.escape(name)}", out), out
    assert re.search(r"│ +W1 │ .*│ wide +│", out), out  # the station table names each station's body
