"""The calibration network's aim offsets (study.distortion_network; docs/distortion.md, Network)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from facadebench.scenes import frames
from facadebench.scenes.scene import load_scene
from facadebench.scenes.truth import image_points
from facadebench.study.distortion_network import CORNERS, NEAR_RING_FACTOR, ROLL_DEG, calibration_network

#: the offsets the K1-K2 search measured (docs/distortion.md): a quarter of the half width, half the half height
OFFSET = (0.25, 0.5)


def test_no_offset_is_the_study_network_bit_for_bit():
    scene = load_scene("quick")
    net = calibration_network(scene)
    assert net == calibration_network(scene, aim_offset_fraction=0.0, near_aim_offset_fraction=(0.0, 0.0))
    assert all(st.aim is None for st in net.stations)  # every image aimed at the slope centre
    # the network as the study built it before the offsets: per station S, Sr90 (rolled by
    # ROLL_DEG) and Sn (NEAR_RING_FACTOR of its distance), nothing else changed
    expected = []
    for st in scene.stations:
        expected += [
            st,
            dataclasses.replace(
                st, name=f"{st.name}r90", roll_deg=(st.roll_deg + ROLL_DEG + 180.0) % 360.0 - 180.0
            ),
            dataclasses.replace(st, name=f"{st.name}n", distance_m=NEAR_RING_FACTOR * st.distance_m),
        ]
    assert net.stations == tuple(expected)
    assert net == scene.replace(stations=tuple(expected))


def test_an_offset_turns_each_view_toward_its_corner_by_the_fraction_of_the_half_sensor():
    scene = load_scene("quick")
    plain = calibration_network(scene)
    net = calibration_network(scene, aim_offset_fraction=OFFSET)
    cam = scene.camera
    half = np.array([0.5 * cam.width_px, 0.5 * cam.height_px]) / cam.focal_px  # tan of the half fields
    for i, (st, st0) in enumerate(zip(net.stations, plain.stations, strict=True)):
        assert (st.name, st.roll_deg, st.distance_m) == (st0.name, st0.roll_deg, st0.distance_m)
        eo = net.orientation(st)
        # the aim point lies on the optical axis, at the old aim's distance: the roll is still a
        # rotation about the viewing direction
        to_aim = np.asarray(st.aim) - eo.X0
        assert np.linalg.norm(to_aim) == pytest.approx(np.linalg.norm(scene.slope.centre - eo.X0), rel=1e-12)
        assert to_aim / np.linalg.norm(to_aim) == pytest.approx(eo.optical_axis, abs=1e-12)
        # the old aim (the slope centre) seen from the turned camera (x right, y up, looking
        # along -z): at -sign × fraction × the half field along each image axis, up to the
        # re-levelling of image x by the new look-at (second order: tx·ty ≈ 0.03 at these
        # fractions; up to 5 % of a component on quick): 8 % of each component
        p = frames.camera_from_world(scene.slope.centre[None, :], X0=eo.X0, R_wc=eo.R_wc)[0]
        seen = p[:2] / -p[2]
        expected = -np.asarray(CORNERS[i % 4]) * np.asarray(OFFSET) * half
        assert seen == pytest.approx(expected, rel=0.08)


def test_the_offsets_put_image_points_into_the_corners_of_the_sensor():
    scene = load_scene("quick")
    cam = scene.camera
    half_diag = 0.5 * np.hypot(cam.width_px, cam.height_px)

    def radii(net):
        r = []
        for st in net.stations:
            ip = image_points(net, st)
            ok = ip.visible
            r.append(np.hypot(ip.col_px[ok] - 0.5 * cam.width_px, ip.row_px[ok] - 0.5 * cam.height_px))
        return np.concatenate(r) / half_diag

    r0 = radii(calibration_network(scene))
    r1 = radii(calibration_network(scene, aim_offset_fraction=OFFSET))
    # centred, the wall's targets stay within 0.83 of the half diagonal (docs/distortion.md);
    # turned toward the corners they reach beyond 0.9 and twice as many lie beyond 0.7
    assert r0.max() < 0.85 < 0.9 < r1.max()
    assert np.mean(r1 > 0.7) > 1.5 * np.mean(r0 > 0.7)


def test_quick_target_grid_replaces_the_scenes_grid_and_a_listed_scene_is_refused():
    # --quick's denser wall: the same slope, margins and first id, 9 x 6 targets on the grid
    # the loader lays out (so the control rules pick from them as from any grid)
    from facadebench.study.distortion import QUICK, DistortionConfigError, with_target_grid

    base = load_scene("quick")
    dense = with_target_grid(base, QUICK["target_grid"])
    assert len(base.targets.items) == 20 and len(dense.targets.items) == 54
    assert dense.targets.grid_shape == (9, 6) and dense.targets.grid_margins_m == base.targets.grid_margins_m
    assert dense.slope == base.slope and dense.stations == base.stations
    xs = sorted({t.x_m for t in dense.targets.items})
    assert len(xs) == 9 and xs[0] == min(t.x_m for t in base.targets.items)
    listed = dense.replace(targets=dataclasses.replace(dense.targets, grid_shape=None))
    with pytest.raises(DistortionConfigError, match="lists its targets"):
        with_target_grid(listed, (3, 3))
