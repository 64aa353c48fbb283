"""The site's render (render/site.py): the lab scene untouched, the sunsky's sun where the
scene puts it and at its irradiance, the parapet's shadow where the geometry says, and the
detector on a site image."""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from facadebench.render import build, imaging
from facadebench.render import site as render_site
from facadebench.render.render import render_station
from facadebench.scenes import frames
from facadebench.scenes.scene import load_scene, parse_scene
from facadebench.scenes.site import caster_box, shadowed, solar_position, target_shadows
from facadebench.scenes.truth import image_points

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "site.toml"


def _doc():
    return tomllib.loads(EXAMPLE.read_text())


def test_lab_scene_dict_has_no_site_parts():
    # site off (the presets): the dict is the lab's, element for element (the images stay
    # bit-identical: the site code is not reached; checked against main by hash, docs/benchmarks.md)
    d = build.mitsuba_scene_dict(load_scene("quick"), "ST3", resolution_scale=0.05)
    assert set(d) == {"type", "integrator", "camera", "slope", "targets", "sun", "sky"}
    s = build.mitsuba_scene_dict(load_scene(str(EXAMPLE)), "ST3", resolution_scale=0.05)
    assert {"ground", "surroundings", "wall", "caster", "sun", "sky"} <= set(s)  # the sunsky baked
    assert s["sky"]["type"] == "envmap" and s["sun"]["type"] == "directional"
    d = _doc()
    d["site"]["sunsky_mode"] = "emitter"
    e = build.mitsuba_scene_dict(parse_scene(d), "ST3", resolution_scale=0.05)
    assert e["sunsky"]["type"] == "sunsky" and not {"sun", "sky"} & set(e)


def test_solar_position_matches_mitsubas_sunsky():
    # Mitsuba's sunsky computes the sun from a date itself (the PSA algorithm of Blanco-Muriel
    # et al., 0.008 deg); its local frame is x south, y west, z up (read off these renders'
    # emitter). Our NOAA position must agree to 0.05 deg (both algorithms' accuracy, with room)
    import mitsuba as mi

    build.ensure_variant()
    for lat, lon, tz, date, time in [
        (48.0, 11.0, 1.0, dt.date(2026, 6, 21), dt.time(9, 0)),
        (-33.9, 18.4, 2.0, dt.date(2026, 12, 1), dt.time(15, 30)),
        (35.0, -120.0, -8.0, dt.date(2026, 3, 10), dt.time(8, 15)),
    ]:
        e = mi.load_dict(
            {"type": "sunsky", "latitude": lat, "longitude": lon, "timezone": tz, "year": date.year,
             "month": date.month, "day": date.day, "hour": float(time.hour), "minute": float(time.minute),
             "second": 0.0}
        )  # fmt: skip
        v = np.array(mi.traverse(e)["sun_direction"], float).ravel()
        A, el = solar_position(date=date, time=time, latitude_deg=lat, longitude_deg=lon, utc_offset_h=tz)
        a, er = math.radians(A), math.radians(el)
        ours = np.array([-math.cos(a) * math.cos(er), -math.sin(a) * math.cos(er), math.sin(er)])
        assert math.degrees(math.acos(min(1.0, float(v @ ours) / np.linalg.norm(v)))) < 0.05


def test_sunsky_scales_give_the_lightings_irradiance():
    # after scaling, the model's sun irradiance and horizontal sky irradiance are those of
    # [lighting] (the integrals are the same code, so check them against a coarser quadrature:
    # the sun's disc at 0.5358 deg and the sky's irradiance on 90 x 180 directions, 1 %)
    s = load_scene(str(EXAMPLE))
    build.ensure_variant()
    k = render_site.sunsky_scales(s.site, s.lighting)
    assert k["sun_scale"] * k["model_sun_irradiance"] == pytest.approx(s.lighting.sun_irradiance)
    assert k["sky_scale"] * k["model_sky_irradiance"] == pytest.approx(math.pi * s.lighting.sky_radiance)
    # a sun of 0.5358 deg with ~constant radiance L: E = L * pi * (0.2679 deg)^2
    L_sun = render_site._eval_luminance(
        render_site._sunsky_dict(s.site, s.lighting, sun_scale=1.0, sky_scale=0.0),
        np.asarray(s.lighting.sun_direction, float)[None, :],
    )[0]
    disc = math.pi * math.radians(0.5 * 0.5358) ** 2
    # 5 %: the model's sun has limb darkening (its centre is brighter than its mean)
    assert k["model_sun_irradiance"] == pytest.approx(L_sun * disc, rel=0.05)


def test_baked_sky_is_the_sunsky_and_the_sun_its_colour():
    # the envmap of sunsky_mode = "baked" holds the sunsky's sky (sun left out) in Mitsuba's
    # envmap frame: its emitter returns the sunsky's radiance in directions between texel
    # centres (bilinear on a smooth sky: 3 %), away from the sun's glow and the horizon
    import mitsuba as mi

    s = load_scene(str(EXAMPLE))
    build.ensure_variant()
    sky, colour = render_site.baked_sunsky(s.site, s.lighting)
    k = render_site.sunsky_scales(s.site, s.lighting)
    rng = np.random.default_rng(4)
    v = rng.normal(size=(400, 3))
    v[:, 1] = np.abs(v[:, 1])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    keep = (v[:, 1] > 0.1) & (v @ s.lighting.sun_direction < math.cos(math.radians(20)))
    v = v[keep]
    ref = render_site._eval_rgb(
        render_site._sunsky_dict(s.site, s.lighting, sun_scale=0.0, sky_scale=k["sky_scale"]), v
    )
    env = render_site._eval_rgb({"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(sky))}, v)
    assert np.allclose(env, ref, rtol=0.03)
    # the sun's colour has luminance 1 and is warmer than the sky (R/B above the sky's)
    assert float(colour @ np.array([0.2126, 0.7152, 0.0722])) == pytest.approx(1.0)
    assert colour[0] / colour[2] > float(np.median(ref[:, 0] / ref[:, 2]))


def _sky_irradiance(sky: np.ndarray, normal: np.ndarray) -> float:
    """Luminance irradiance on a plane of unit ``normal`` from an envmap's texels (rows, 2 rows, 3)."""
    rows = sky.shape[0]
    th = (np.arange(rows) + 0.5) * math.pi / rows
    d_omega = (np.sin(th) * (math.pi / rows) * (math.pi / rows))[:, None]  # texel solid angle (sr)
    cos = np.clip(render_site.envmap_directions(rows) @ normal, 0.0, None)
    return float(((sky @ np.array([0.2126, 0.7152, 0.0722])) * cos * d_omega).sum())


def test_baked_sky_is_a_small_envmap_with_the_irradiance_of_a_fine_one():
    # issue 14's render time: every path that ends in the sky reads the envmap, and a 256-row
    # map cost 4-10 % of the site's render time over a 64- or 128-row one. The sky without the
    # sun's disc is smooth: the coarse map's irradiance on the wall, the ground and vertical
    # planes facing the sun or away from it equals a 512-row map's within 0.1 % (measured
    # 0.01-0.04 % at 128 rows; the sky is a third of the wall's light: a tenth of the shot
    # noise of 1 % at the wall's 10^4 electrons; the radiance itself is checked above)
    s = load_scene(str(EXAMPLE))
    build.ensure_variant()
    d = build.mitsuba_scene_dict(s, "ST3", resolution_scale=0.05)
    assert np.array(d["sky"]["bitmap"]).shape == (render_site.SKY_ROWS, 2 * render_site.SKY_ROWS, 3)
    assert render_site.SKY_ROWS <= 128
    coarse, _ = render_site.baked_sunsky(s.site, s.lighting)
    fine, _ = render_site.baked_sunsky(s.site, s.lighting, rows=512)
    sun = np.asarray(s.lighting.sun_direction, float)
    away = np.array([-sun[0], 0.0, -sun[2]]) / math.hypot(sun[0], sun[2])
    for n in (s.slope.normal, np.array([0.0, 1.0, 0.0]), -away, away):
        assert _sky_irradiance(coarse, n) == pytest.approx(_sky_irradiance(fine, n), rel=0.001)


@pytest.fixture(scope="module")
def shade_render():
    """The example with a plain wall (no noise texture, joints or weathering) at half scale."""
    d = _doc()
    d["slope"]["texture"] = "uniform"
    d["site"]["texture"] = {"joints": "none", "weathering": 0.0}
    s = parse_scene(d)
    r = render_station(s, "ST3", spp=16, resolution_scale=0.5)
    return s.replace(camera=r.camera), r.image


@pytest.mark.slow
def test_shadowed_targets_are_darker_and_lit_ones_at_the_expected_radiance(shade_render):
    s, img = shade_render
    ip = image_points(s, "ST3")
    sh = target_shadows(s)
    assert set(sh.state) == {"lit", "shadowed"}  # the example: the top row in shadow

    def dot(i):  # mean radiance of the white dot: 3 x 3 px around the truth centre
        c, r = int(ip.col_px[i]), int(ip.row_px[i])  # pixel (c, r) spans [c, c+1)
        return float(img[r - 1 : r + 2, c - 1 : c + 2].mean())

    lit = [dot(i) for i in range(len(ip.target_id)) if sh.state[i] == "lit" and ip.visible[i]]
    dark = [dot(i) for i in range(len(ip.target_id)) if sh.state[i] == "shadowed" and ip.visible[i]]
    # in shadow the dot sees the sky (and the ground) only: sky_radiance 0.3 against a sun of
    # 3 at cos i ~ 0.6, so at most (pi 0.3) / (3 cos i + pi 0.3) ~ 1/3 of the lit radiance
    assert max(dark) < 0.5 * min(lit)
    # a lit white dot: L = white (E_sun cos i + E_sky) / pi with the sky's irradiance on the
    # face between 0 and pi L_sky (the upper hemisphere; the ground adds a little more): the
    # sunsky's scales are right to the bounds (a scale off by 2 would fail)
    cos_i = float(np.dot(s.lighting.sun_direction, s.slope.normal))
    w = 0.85
    lo = w * s.lighting.sun_irradiance * cos_i / math.pi
    hi = w * (s.lighting.sun_irradiance * cos_i + math.pi * s.lighting.sky_radiance * 1.2) / math.pi
    assert lo < np.median(lit) < hi


@pytest.mark.slow
def test_shadow_boundary_in_the_image_is_the_geometric_one(shade_render):
    s, img = shade_render
    cam, eo = s.camera, s.orientation("ST3")
    box = caster_box(s)
    sun = s.lighting.sun_direction
    sl = s.slope
    xs, ss = np.meshgrid(np.linspace(-2.9, 2.9, 240), np.linspace(0.05, sl.slant_height_m - 0.02, 160))
    P = sl.world_from_slope(xs, ss)
    # away from the targets (their squares) and from the edge: 2 px of footprint (11 mm per px
    # at 5.5 m here), room for a penumbra (0.0094 x the 0.9 m to the caster: the emitter mode)
    tc = s.target_points()
    far = np.min(np.linalg.norm(P[..., None, :] - tc[None, None, :, :], axis=-1), axis=-1) > 0.22
    margin = 0.03
    pred = shadowed(P, sun, box)
    up = shadowed(sl.world_from_slope(xs, ss + margin), sun, box)
    down = shadowed(sl.world_from_slope(xs, ss - margin), sun, box)
    left = shadowed(sl.world_from_slope(xs - margin, ss), sun, box)
    right = shadowed(sl.world_from_slope(xs + margin, ss), sun, box)
    clear = far & (pred == up) & (pred == down) & (pred == left) & (pred == right)
    q = cam.lens.project(
        frames.camera_from_world(P[clear], X0=eo.X0, R_wc=eo.R_wc), sensor=cam.sensor, on_failure="nan"
    )
    ok = np.isfinite(q).all(axis=1) & (q[:, 0] >= 1) & (q[:, 1] >= 1)
    ok &= (q[:, 0] < cam.width_px - 1) & (q[:, 1] < cam.height_px - 1)
    v = img[q[ok, 1].astype(int), q[ok, 0].astype(int)]
    p = pred[clear][ok]
    assert p.sum() > 200 and (~p).sum() > 200  # both sides of the edge are sampled
    # lit and shadowed radiance differ ~3x; halfway between the two medians classifies each
    # pixel (16 spp noise ~10 %): the image's shadow is the geometric one on 99 % of the points
    thr = 0.5 * (np.median(v[p]) + np.median(v[~p]))
    agree = ((v < thr) == p).mean()
    assert agree > 0.99, agree


def _detect(scene, station, spp=16):
    from facadebench.detect.observations import detect_image

    r = render_station(scene, station, spp=spp)
    dn = imaging.form_image(r.image, imaging=scene.camera.imaging, lighting=scene.lighting, seed=5)
    obs = detect_image(dn, name=station)
    ip = image_points(scene, station)
    truth = {int(i): (c, rr) for i, c, rr, v in zip(ip.target_id, ip.col_px, ip.row_px, ip.visible) if v}
    return {o.target_id: o for o in obs}, truth


@pytest.fixture(scope="module")
def site_detections():
    s = load_scene(str(EXAMPLE))
    return s, *_detect(s, "ST3")


@pytest.mark.slow
def test_detector_on_the_site_finds_every_lit_target_and_no_wrong_id(site_detections):
    s, found, truth = site_detections
    sh = target_shadows(s)
    assert set(found) <= set(truth)  # zero wrong identities
    lit = {int(t.id) for t, st in zip(s.targets.items, sh.state) if st == "lit"}
    assert lit <= set(found)
    # the centres of the lit targets: 0.2 px (the noisy, textured site; 0.04 px RMS measured)
    err = np.array([[found[i].col_px - truth[i][0], found[i].row_px - truth[i][1]] for i in lit])
    assert np.sqrt((err**2).sum(axis=1).mean()) < 0.2


@pytest.mark.slow
def test_detector_on_the_site_finds_the_shadowed_targets_too(site_detections):
    # the farthest of the shadowed row (dot radius ~4 px, lit by the sky only) was lost to the
    # candidates' large local-mean window, which the sunlit wall below brightened (detect.ring)
    s, found, truth = site_detections
    assert set(truth) <= set(found)
    sh = target_shadows(s)
    dark = [int(t.id) for t, st in zip(s.targets.items, sh.state) if st == "shadowed"]
    # their centres: 0.2 px as for the lit ones (a quarter of the contrast; 0.07 px RMS measured)
    err = np.array([[found[i].col_px - truth[i][0], found[i].row_px - truth[i][1]] for i in dark])
    assert np.sqrt((err**2).sum(axis=1).mean()) < 0.2


@pytest.fixture(scope="module")
def half_shadow_detections():
    d = _doc()
    d["site"]["caster"]["depth_m"] = 0.4  # the shadow's edge across the top row's code rings
    s = parse_scene(d)
    return s, *_detect(s, "ST3")


@pytest.mark.slow
def test_detector_with_half_shadowed_targets_no_wrong_id(half_shadow_detections):
    s, found, truth = half_shadow_detections
    sh = target_shadows(s)
    assert "partly" in set(sh.state)
    assert set(found) <= set(truth)  # zero wrong identities
    assert {int(t.id) for t, st in zip(s.targets.items, sh.state) if st == "lit"} <= set(found)


@pytest.mark.slow
def test_detector_on_the_site_identifies_half_shadowed_targets(half_shadow_detections):
    # the code ring is read against the light's shading round it (detect.ring), not against
    # the shadowed dot's levels (the lit sectors read 2.7-3.3 x the dot's white)
    s, found, truth = half_shadow_detections
    assert set(truth) <= set(found)
    sh = target_shadows(s)
    part = [int(t.id) for t, st in zip(s.targets.items, sh.state) if st == "partly"]
    # the dot in shadow, the edge across the ring: the centres move ~0.1 px toward the lit side
    # (0.10 px RMS measured, docs/benchmarks.md); 0.2 px bounds it
    err = np.array([[found[i].col_px - truth[i][0], found[i].row_px - truth[i][1]] for i in part])
    assert np.sqrt((err**2).sum(axis=1).mean()) < 0.2


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::facadebench.render.checks.SmallTargetWarning")  # truth files only
def test_site_image_set_truth_and_manifest(tmp_path):
    from facadebench.formats.targets import read_targets
    from facadebench.render.imageset import render_image_set

    s = load_scene(str(EXAMPLE))
    res = render_image_set(s, tmp_path, stations=["ST3"], spp=4, resolution_scale=0.2, progress=False)
    t = read_targets(tmp_path / "truth" / "targets.csv")
    assert t.shadow.tolist() == target_shadows(s).state.tolist()
    site = res.manifest["truth"]["site"]
    assert site["sun_from"] == "date" and site["target_shadow_counts"] == {
        "lit": 15,
        "partly": 0,
        "shadowed": 5,
    }
    assert (site["sun_azimuth_deg"], site["sun_elevation_deg"]) == pytest.approx(s.site.sun.angles())
    # the set's scene.toml reads back to the same site, and a rerun resumes (nothing rendered)
    assert load_scene(str(tmp_path / "scene.toml")).site == s.site
    again = render_image_set(s, tmp_path, stations=["ST3"], spp=4, resolution_scale=0.2, progress=False)
    assert again.rendered == ()


def _plain_wall(**texture):
    d = _doc()
    d["slope"]["texture"] = "uniform"
    d["site"]["texture"] = {"joints": "none", "weathering": 0.0, **texture}
    return parse_scene(d)


def test_wall_albedo_colour_joints_and_weathering():
    s = _plain_wall()
    rgb = np.asarray(s.site.wall_albedo_rgb)
    a = render_site.wall_albedo_rgb(s, 0.01)
    assert a.shape[2] == 3 and np.allclose(a, rgb[None, None, :], atol=1e-6)  # plain: the RGB albedo
    # joints: the joint texels are the wall's x (1 - darkening), on the running bond's area share
    j = _plain_wall(joints="blocks", block_width_m=1.0, block_height_m=0.5, joint_width_m=0.04)
    b = render_site.wall_albedo_rgb(j, 0.01)
    dark = b[..., 0] < rgb[0] - 1e-6
    assert np.allclose(b[dark], rgb * 0.6, atol=1e-6)
    share = 0.04 / 0.5 + 0.04 / 1.0 - 0.04**2 / 0.5
    # 1 texel (1 cm) of rounding on each side of a 4 cm joint: +-25 % of the share
    assert dark.mean() == pytest.approx(share, rel=0.25)
    # a course is shifted by half a block: the vertical joints of two courses do not line up
    rows = b.shape[0]
    r1, r2 = int(rows * (1 - 0.25 / 3.0)), int(rows * (1 - 0.75 / 3.0))  # s = 0.25 m, 0.75 m
    assert not np.array_equal(dark[r1], dark[r2])
    # weathering: darker near the top edge (streaks) and the foot (grime) than mid-height,
    # reproducible by seed, different for another seed
    w = render_site.wall_albedo_rgb(_plain_wall(weathering=0.8), 0.01)[..., 1]
    top, mid, foot = (
        w[: rows // 20].mean(),
        w[rows // 2 - 10 : rows // 2 + 10].mean(),
        w[-rows // 40 :].mean(),
    )
    assert top < mid - 0.01 and foot < mid - 0.01 and mid == pytest.approx(rgb[1], rel=0.05)
    again = render_site.wall_albedo_rgb(_plain_wall(weathering=0.8), 0.01)[..., 1]
    other = render_site.wall_albedo_rgb(_plain_wall(weathering=0.8, weathering_seed=1), 0.01)[..., 1]
    assert np.array_equal(w, again) and not np.array_equal(w, other)
