"""Network design of a scene with several camera bodies: each image scored with its own body's
lens and sensor, each body's parameters its own unknowns (per-body --ap), against the full
self-calibrating adjustment of the same network."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from facadebench.adjust.solver import adjust
from facadebench.adjust.synthetic import synthetic_network
from facadebench.study import design as dz
from tests.bodies import quick_with_bodies, tele_body

TELE = tele_body({"c_mm": 28.4, "xp_mm": -0.06, "yp_mm": 0.04, "k1_per_mm2": 1.5e-4, "k2_per_mm4": -2.0e-7})


@pytest.fixture(scope="module")
def scene():
    return quick_with_bodies(
        {"tele": TELE},
        stations=[
            {
                "name": "T1",
                "azimuth_deg": 105.0,
                "distance_m": 10.0,
                "height_m": 2.5,
                "camera": "tele",
                "roll_deg": 90.0,
            },
            {"name": "T2", "azimuth_deg": 65.0, "distance_m": 10.0, "height_m": 1.5, "camera": "tele"},
        ],
    )


def _stations(scene, names):
    return tuple(dz.CandidateStation.from_station(scene.station(n)) for n in names)


@pytest.mark.parametrize(
    "ap, fixed_bodies",
    [("none", (0, 1)), ("brown", ()), ("cam0=brown,tele=none", (1,))],
)
def test_a_priori_sigma_of_a_two_body_network_is_the_full_adjustments(scene, ap, fixed_bodies):
    """Two 20 mm and two 28 mm images: the design's a-priori point σ is the full adjustment's
    (each image through its own body's lens, each body's parameters their own unknowns). As in
    tests/study/test_design.py, the adjustment linearises at its estimate (0.05 px of noise
    moves it by ~1e-4 of the geometry): 1 % per point and axis, while scoring the 28 mm images
    with the 20 mm body (the one-body model) is off by far more."""
    names = ("ST1", "ST5", "T1", "T2")
    model = dz.DesignModel(scene, sigma_px=0.05, ap=ap)
    case = scene.control_case("case1")
    p = model.predict(
        dz.Design(stations=_stations(scene, names), control_ids=case.target_ids), reliability=False
    )
    assert p.ok, p.reason
    problem, _ = synthetic_network(
        scene,
        stations=list(names),
        control="case1",
        ap="brown",
        sigma_px=0.05,
        perturb=False,
        control_noise=False,
    )
    cams = tuple(
        dataclasses.replace(c, sigma=np.zeros_like(c.sigma)) if k in fixed_bodies else c
        for k, c in enumerate(problem.cameras)
    )
    res = adjust(problem.replace(cameras=cams))
    assert res.ok
    full = res.point_sigma(posterior=False)[~problem.points.is_control]
    np.testing.assert_allclose(p.sigma_m, full, rtol=0.01)
    # the default body for every image (what one camera would give): not the same network
    one = dz.DesignModel(
        scene.replace(other_cameras=()), sigma_px=0.05, ap=ap.split(",")[0].removeprefix("cam0=")
    )
    wrong = [
        dz.CandidateStation(s.azimuth_deg, s.distance_m, s.height_m, s.roll_deg)
        for s in _stations(scene, names)
    ]
    q = one.predict(dz.Design(stations=tuple(wrong), control_ids=case.target_ids), reliability=False)
    assert not np.allclose(q.sigma_m, full, rtol=0.05)


def test_a_network_of_one_body_leaves_the_other_bodys_parameters_out(scene):
    """Only 20 mm images: the 28 mm body's free parameters have no observation; the network is
    the one-body scene's, figure for figure (reliability included: the same redundancy)."""
    names = ("ST1", "ST3", "ST5")
    case = scene.control_case("case1")
    both = dz.DesignModel(scene, sigma_px=0.05, ap="brown")
    one = dz.DesignModel(scene.body_scene("cam0"), sigma_px=0.05, ap="brown")
    assert both.P == one.P + 8  # the tele's eight brown parameters are unknowns of the model
    a = both.predict(dz.Design(stations=_stations(scene, names), control_ids=case.target_ids))
    b = one.predict(dz.Design(stations=_stations(scene, names), control_ids=case.target_ids))
    assert a.ok and b.ok
    np.testing.assert_allclose(a.sigma_m, b.sigma_m, rtol=1e-9)
    assert a.min_redundancy == pytest.approx(b.min_redundancy, rel=1e-9)
    assert a.max_blunder_object_m == pytest.approx(b.max_blunder_object_m, rel=1e-9)


def test_evaluate_scores_each_pair_with_its_bodies(scene):
    model = dz.DesignModel(scene, sigma_px=0.05, ap="none")
    rows = dz.evaluate_scene_networks(model, pairs=[("T1", "T2")], cases=["case1"])
    tele = dz.DesignModel(scene.body_scene("tele"), sigma_px=0.05, ap="none")
    want = tele.predict(
        dz.Design(
            stations=_stations(scene.body_scene("tele"), ("T1", "T2")),
            control_ids=scene.control_case("case1").target_ids,
        )
    )
    assert rows[0]["predicted_sigma_rms_mm"] == pytest.approx(1e3 * want.sigma_rms_m, rel=1e-9)


def test_per_body_ap_errors_name_the_body(scene):
    with pytest.raises(ValueError, match=r"^body 'tele' \(brown lens\)|^body 'tele': unknown ap 'radial_x'"):
        dz.DesignModel(scene, ap="cam0=brown,tele=radial_x")
    with pytest.raises(ValueError, match=r"^body 'wide' is not a camera body of these images \(cam0, tele\)"):
        dz.DesignModel(scene, ap="wide=brown")


def test_the_designed_scene_says_which_body_its_stations_use(scene):
    # the search places stations of the default body (CandidateStation.camera None)
    design = dz.Design(
        stations=dz.place_stations("arc", 90.0, 60.0, 3, 6.0, 2.0),
        control_ids=scene.control_case("case1").target_ids,
    )
    dscene, notes = dz.design_scene(scene, design)
    assert {dscene.camera_id(s) for s in dscene.stations} == {"cam0"} and list(dscene.cameras) == [
        "cam0",
        "tele",
    ]
    assert notes == [
        "the design's stations use camera body cam0 (APS-C format at 1200 x 800 px, 20 mm lens); the scene's "
        "other bodies (tele) are kept in the file, unused"
    ]
    assert dz.design_scene(scene.body_scene("cam0"), design)[1] == []  # one body: no note, as before


def test_a_scene_station_is_a_candidate_and_back(scene):
    # the design scores a scene's own stations (--evaluate, --verify) as candidates: position,
    # aim, roll, name and body survive the round trip exactly, the 28 mm body's included
    for st in scene.stations:
        cand = dz.CandidateStation.from_station(st)
        assert cand.station(st.name) == st
    assert dz.CandidateStation.from_station(scene.station("T1")).camera == "tele"
