"""The camera's photograph (issue 14): each effect of ``[camera.imaging]`` against its physical
truth, the paper's camera unchanged bit for bit, the outputs' round trips and the truth's
defocus blur radius (docs/imaging.md)."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import cv2
import numpy as np
import pytest

from facadebench.camera import BrownLens, Sensor
from facadebench.render import imaging
from facadebench.render.sensor import defocus_radius_px
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import Imaging, Lighting, load_scene, parse_scene, scene_to_dict, scene_to_toml

from .conftest import BROWN, make_scene

LT = Lighting(sun_azimuth_deg=90.0, sun_elevation_deg=30.0, sun_irradiance=3.0, sky_radiance=0.3)
SENSOR = Sensor(width_px=480, height_px=360, pixel_pitch_mm=0.01)
#: a lens without distortion: the pinhole of c = 10 mm (1000 px), principal point off centre
PINHOLE = BrownLens(c_mm=10.0, xp_mm=0.03, yp_mm=-0.02)
QUIET = Imaging(noise=False)


def _smooth_rgb(h=360, w=480, seed=0):
    """A smooth positive linear RGB radiance (H, W, 3) float32 (no clipping at the default exposure)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    base = 0.5 + 0.3 * np.sin(6 * x + 1.0) * np.cos(4 * y)
    tint = rng.uniform(0.6, 1.0, 3)
    return (base[..., None] * tint).astype(np.float32)


# --------------------------------------------------------------------- the paper's camera


@pytest.mark.parametrize("preset", ["paper", "quick"])
def test_presets_take_no_photographic_effect(preset):
    assert load_scene(preset).camera.imaging.effects == ()


def test_default_development_is_the_old_image_bit_for_bit():
    """The paper's camera: develop == form_image (noise drawn alike) and the PNG bytes are
    write_png's, from RGB as from grey radiance."""
    rgb = _smooth_rgb()
    im = load_scene("quick").camera.imaging
    old = imaging.form_image(imaging.grey(rgb), imaging=im, lighting=LT, seed=11)
    for radiance in (rgb, imaging.grey(rgb)):
        dev = imaging.develop(radiance, imaging=im, lighting=LT, seed=11)
        assert dev.dn.dtype == np.uint16 and np.array_equal(dev.dn, old)
    ok, buf = cv2.imencode(".png", old)
    assert imaging.encode(dev, imaging=im) == buf.tobytes()


def test_a_mono_film_develops_as_grey_in_every_mode():
    """A mono variant's film (H, W, 1) is grey: colour repeats it into R = G = B."""
    g = _smooth_rgb()[..., :1]
    im = dataclasses.replace(QUIET, colour=True, chromatic_aberration=(0.01, -0.01))
    dev = imaging.develop(g, imaging=im, lighting=LT, lens=BROWN, sensor=SENSOR)
    grey = imaging.develop(g[..., 0], imaging=QUIET, lighting=LT)
    assert dev.dn.shape == (360, 480, 3) and np.array_equal(dev.dn[..., 1], grey.dn)


# ------------------------------------------------------------------------------ settings


def test_settings_round_trip_through_scene_toml():
    sc = load_scene("quick")
    im = dataclasses.replace(
        sc.camera.imaging,
        output="jpeg",
        jpeg_quality=80,
        colour=True,
        bayer="GRBG",
        vignetting="cos4",
        vignetting_poly=(-0.1, 0.02, 0.0),
        chromatic_aberration=(0.01, -0.01),
        exposure="auto",
        exposure_target=0.25,
        exposure_ev=-0.5,
        tone_curve="linear",
    )
    sc2 = sc.replace(camera=dataclasses.replace(sc.camera, imaging=im))
    back = parse_scene(tomllib.loads(scene_to_toml(sc2)))
    assert back.camera.imaging == im
    assert set(back.camera.imaging.effects) == {
        "exposure",
        "jpeg",
        "colour",
        "bayer",
        "vignetting",
        "chromatic_aberration",
    }


@pytest.mark.parametrize(
    ("changes", "field", "what"),
    [
        ({"bayer": "RGGB"}, "camera.imaging.bayer", "needs colour = true"),
        (
            {"output": "tiff"},
            "camera.imaging.output",
            "unknown value 'tiff'; choose one of jpeg, png16, png8",
        ),
        ({"jpeg_quality": 0}, "camera.imaging.jpeg_quality", "must be >= 1"),
        ({"vignetting_poly": [0.1, 0.0, 0.0]}, "camera.imaging.vignetting_poly", 'set vignetting = "cos4"'),
        ({"chromatic_aberration": [0.1]}, "camera.imaging.chromatic_aberration", "must have 2 numbers"),
        ({"chromatic_aberration": [2.0, 0.0]}, "camera.imaging.chromatic_aberration", r"in \[-1, 1\]"),
        ({"exposure_target": 0.0}, "camera.imaging.exposure_target", "must be > 0"),
        ({"gamma": 2.2}, "camera.imaging.gamma", "unknown key"),
    ],
)
def test_bad_settings_are_one_line_errors(changes, field, what):
    d = scene_to_dict(load_scene("quick"))
    d["camera"]["imaging"].update(changes)
    with pytest.raises(SceneError, match=f"^q.toml: {field}: .*{what}") as e:
        parse_scene(d, file="q.toml")
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("changes", "field"),
    [({"vignetting": "cos4"}, "vignetting"), ({"chromatic_aberration": [0.01, 0.0]}, "chromatic_aberration")],
)
def test_traced_lens_refuses_the_parametric_effects(changes, field):
    d = scene_to_dict(load_scene("quick"))
    cam = d["camera"]
    for k in ("params",):
        cam.pop(k)
    cam.update(
        lens="traced", f_number=0.0, focus_distance_m=0.0, traced={"design": "wide-22mm", "focal_mm": 20.0}
    )
    cam["imaging"].update(changes)
    with pytest.raises(SceneError, match=f"^q.toml: camera.imaging.{field}: a traced lens"):
        parse_scene(d, file="q.toml")


# ---------------------------------------------------------------------------- vignetting


def test_vignetting_of_a_uniform_scene_is_cos4_times_the_polynomial():
    """A uniform radiance through the ``cos4`` model, noise off: the signal at every pixel is
    cos^4 of its field angle (from the pinhole geometry: photo coordinates minus the principal
    point over c) times the polynomial in r (half diagonal = 1)."""
    poly = (-0.2, 0.05, 0.01)
    im = dataclasses.replace(QUIET, vignetting="cos4", vignetting_poly=poly)
    L = np.full((SENSOR.height_px, SENSOR.width_px), imaging.white_radiance(LT) * 0.9, np.float32)
    dev = imaging.develop(L, imaging=im, lighting=LT, lens=PINHOLE, sensor=SENSOR)
    flat = imaging.develop(L, imaging=QUIET, lighting=LT).dn.astype(float)
    col, row = np.meshgrid(np.arange(480) + 0.5, np.arange(360) + 0.5)
    x = (col - 240) * 0.01 - 0.03
    y = (180 - row) * 0.01 + 0.02
    cos_t = 10.0 / np.sqrt(x**2 + y**2 + 100.0)
    r2 = ((col - 240) ** 2 + (row - 180) ** 2) / (0.25 * (480**2 + 360**2))
    expect = flat * cos_t**4 * (1 + poly[0] * r2 + poly[1] * r2**2 + poly[2] * r2**3)
    # quantisation: both images are rounded to whole DN (0.5 DN each)
    assert np.abs(dev.dn - expect).max() <= 1.0 + 1e-9
    assert dev.dn[0, 0] < 0.85 * dev.dn[180, 240]  # the corner is visibly darker


# ------------------------------------------------------------------ chromatic aberration


def _spot(centre, shape=(360, 480), sigma=1.5):
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
    return np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * sigma**2))


def _centroid(img, near, half=9):
    c, r = int(near[0]), int(near[1])
    w = img[r - half : r + half + 1, c - half : c + half + 1].astype(float)
    y, x = np.mgrid[r - half : r + half + 1, c - half : c + half + 1] + 0.5
    return np.array([(w * x).sum() / w.sum(), (w * y).sum() / w.sum()])


def test_chromatic_aberration_displaces_red_and_blue_by_the_scaled_distortion_at_the_corner():
    """A point near the corner, seen through the Brown test lens (about 30 px of distortion
    there): with fractions (k_R, k_B) its red image lies where the Brown lens with every
    distortion coefficient times 1 + k_R projects it, its blue image likewise; green stays."""
    kr, kb = 0.08, -0.06  # fractional shifts of 0.2-0.8 px: where an interpolation's bias shows
    lens = BROWN
    dist = ("k1_per_mm2", "k2_per_mm4", "k3_per_mm6", "p1_per_mm", "p2_per_mm", "b1", "b2")

    def scaled(k):
        return lens.replace(**{n: getattr(lens, n) * (1 + k) for n in dist})

    ray = lens.unproject(np.array([440.0, 330.0]), sensor=SENSOR)
    g = lens.project(ray, sensor=SENSOR)
    rgb = np.repeat(_spot(g)[..., None], 3, axis=2).astype(np.float32)
    out = imaging.apply_chromatic_aberration(rgb, lens, SENSOR, fractions=(kr, kb))
    assert np.array_equal(out[..., 1], rgb[..., 1])
    for ch, k in ((0, kr), (2, kb)):
        want = scaled(k).project(ray, sensor=SENSOR)
        got = _centroid(out[..., ch], want)
        # the spot (sigma 1.5 px) resampled by cubic splines keeps its centroid on the map to
        # 1e-4 px (the map's curvature over the spot); the shift itself is 0.6-1 px
        assert np.linalg.norm(want - g) > 0.6
        assert np.linalg.norm(got - want) < 2e-3, (ch, got, want, g)


@pytest.mark.parametrize("preset_lens", [False, True])
def test_interpolated_aberration_maps_match_the_exact_ones(preset_lens):
    """The maps the resampling uses (every 16th pixel, bicubic splines) against the lens at
    every pixel: under 1e-4 px (the Brown test lens: 30 px of distortion at 480 x 360 px); the
    vignetting's cos^4 likewise within 1e-6 (0.02 DN at 14 bits)."""
    if preset_lens:
        cam = load_scene("quick").camera
        lens, sensor = cam.lens, cam.sensor
    else:
        lens, sensor = BROWN, SENSOR
    exact = imaging.chromatic_aberration_maps(lens, sensor, fraction=0.05)
    fast = imaging.chromatic_aberration_maps(lens, sensor, fraction=0.05, step_px=imaging.FIELD_STEP_PX)
    for e, f in zip(exact, fast):
        assert np.abs(e - f).max() < 1e-4
    v_exact = imaging.vignetting_factor(lens, sensor, poly=(0.1, 0.0, 0.0))
    v_fast = imaging.vignetting_factor(lens, sensor, poly=(0.1, 0.0, 0.0), step_px=imaging.FIELD_STEP_PX)
    assert np.abs(v_exact - v_fast).max() < 1e-6


# ------------------------------------------------------------------ colour, Bayer, exposure


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_bayer_mosaic_keeps_each_photosite_and_demosaics_a_flat_colour_exactly(pattern):
    rgb = np.empty((36, 48, 3), np.float32)
    rgb[...] = (0.2, 0.5, 0.35)
    im = dataclasses.replace(QUIET, colour=True)
    plain = imaging.develop(rgb, imaging=im, lighting=LT)
    bayer = imaging.develop(rgb, imaging=dataclasses.replace(im, bayer=pattern), lighting=LT)
    assert bayer.dn.shape == (36, 48, 3) and np.array_equal(bayer.dn, plain.dn)
    m = imaging.mosaic(plain.dn, pattern=pattern)
    ch = {"R": 0, "G": 1, "B": 2}
    assert m[0, 0] == plain.dn[0, 0, ch[pattern[0]]] and m[1, 1] == plain.dn[1, 1, ch[pattern[3]]]


def test_bayer_noise_is_per_photosite():
    """Shot noise on the mosaic: the demosaiced green of a flat field keeps the photosite's
    Poisson variance at the green sites (the interpolated ones average it down)."""
    rgb = np.full((200, 200, 3), 0.5 * imaging.white_radiance(LT), np.float32)
    im = Imaging(noise=True, read_noise_e=0.0, colour=True, bayer="RGGB")
    dev = imaging.develop(rgb, imaging=im, lighting=LT, seed=3)
    e_per_dn = im.full_well_e / (2**im.bit_depth - 1)
    g_sites = dev.dn[0::2, 1::2, 1].astype(float) * e_per_dn
    mean_e = 0.5 * im.white_fraction * im.full_well_e
    # 10 000 samples: the variance to ~3 % (1.4 % standard error of a variance, quantisation 1.2 e^2)
    assert g_sites.var() == pytest.approx(mean_e, rel=0.06)
    r_sites_green = dev.dn[0::2, 0::2, 1].astype(float) * e_per_dn  # interpolated (4 neighbours)
    assert r_sites_green.var() < 0.5 * mean_e


def test_auto_exposure_reaches_the_target_mean_and_ev_doubles():
    rgb = _smooth_rgb()
    im = dataclasses.replace(QUIET, exposure="auto", exposure_target=0.3)
    dev = imaging.develop(rgb, imaging=im, lighting=LT)
    unit = imaging.dn_to_unit(dev.dn, bit_depth=im.bit_depth)
    assert unit.mean() == pytest.approx(0.3, abs=1e-4)  # rounding to DN of 1/16383
    plus = imaging.develop(rgb, imaging=dataclasses.replace(im, exposure_ev=1.0), lighting=LT)
    assert plus.e_per_radiance == pytest.approx(2 * dev.e_per_radiance, rel=1e-12)
    fixed = imaging.develop(rgb, imaging=dataclasses.replace(QUIET, exposure_ev=-1.0), lighting=LT)
    assert fixed.e_per_radiance == pytest.approx(0.5 * imaging.electrons_per_radiance(QUIET, LT), rel=1e-12)


# ------------------------------------------------------------------------------- outputs


def test_srgb_tone_curve_values():
    v = imaging.tone_curve(np.array([0.0, 0.002, 0.18, 0.5, 1.0, 1.5]), curve="srgb")
    # IEC 61966-2-1: 12.92 v below 0.0031308; sRGB(0.18) = 0.4614, sRGB(0.5) = 0.7354
    assert v == pytest.approx([0.0, 0.02584, 0.46135, 0.73536, 1.0, 1.0], abs=5e-5)


@pytest.mark.parametrize("colour", [False, True])
def test_outputs_round_trip_and_the_detector_reads_them(tmp_path, colour):
    from facadebench.detect.observations import read_image

    rgb = _smooth_rgb()
    im = dataclasses.replace(QUIET, colour=colour)
    dev = imaging.develop(rgb, imaging=im, lighting=LT)
    top = 2**im.bit_depth - 1
    expect8 = np.rint(255 * imaging.tone_curve(dev.dn / top, curve="srgb"))
    p16 = imaging.write_image(tmp_path / "a.png", dev, imaging=im)
    back = cv2.imread(p16, cv2.IMREAD_UNCHANGED)
    back = back[..., ::-1] if colour else back
    assert np.array_equal(back, dev.dn)
    p8 = imaging.write_image(tmp_path / "b.png", dev, imaging=dataclasses.replace(im, output="png8"))
    b8 = cv2.imread(p8, cv2.IMREAD_UNCHANGED)
    assert b8.dtype == np.uint8 and np.array_equal(b8[..., ::-1] if colour else b8, expect8)
    pj = imaging.write_image(
        tmp_path / "c.jpg", dev, imaging=dataclasses.replace(im, output="jpeg", jpeg_quality=95)
    )
    bj = cv2.imread(pj, cv2.IMREAD_UNCHANGED).astype(float)
    bj = bj[..., ::-1] if colour else bj
    # a smooth image at quality 95: about 1 DN (of 255) of JPEG error
    assert np.abs(bj - expect8).mean() < 1.5
    for p in (p16, p8, pj):
        g = read_image(p)
        assert g.shape == (360, 480) and g.dtype == np.float32 and 0.05 < g.mean() < 0.95
    prev = cv2.imdecode(np.frombuffer(imaging.preview_jpeg(dev), np.uint8), cv2.IMREAD_UNCHANGED)
    assert prev.dtype == np.uint8 and prev.shape[:2] == (360, 480)
    # the preview is the sRGB picture: its median is that of the 8-bit image, not 5 % of 16 bits
    assert abs(np.median(prev) - np.median(expect8)) < 3


# ------------------------------------------------------------------------------- defocus


def test_defocus_radius_is_the_thin_lens_circle_of_confusion():
    """Without distortion: r = (D / 2) v |1/F - 1/z| / pitch with D = f / N and v = c (the
    thin-lens formula), zero in the focus plane, off axis too (the pinhole's scale there)."""
    N, F = 2.0, 4.0
    z = np.array([2.0, 4.0, 8.0, 1e9])
    p = np.stack([0 * z, 0 * z, -z], axis=-1)
    r = defocus_radius_px(PINHOLE, SENSOR, p, f_number=N, focus_distance_m=F)
    D_m, v_px = 10e-3 / N, 10.0 / 0.01
    assert r == pytest.approx(0.5 * D_m * v_px * np.abs(1 / F - 1 / z), rel=1e-6)
    assert r[1] == pytest.approx(0.0, abs=1e-9)
    # off axis at depth z the pinhole stretches normalised coordinates by c/pitch along both axes
    off = defocus_radius_px(PINHOLE, SENSOR, np.array([0.5, 0.3, -2.0]), f_number=N, focus_distance_m=F)
    assert off == pytest.approx(r[0], rel=1e-5)
    assert defocus_radius_px(PINHOLE, SENSOR, p, f_number=0.0, focus_distance_m=0.0) == pytest.approx(0.0)


def test_truth_records_the_blur_radius(tmp_path):
    from facadebench.formats.image_points import read_image_points
    from facadebench.render.truth_files import write_truth
    from facadebench.scenes import frames

    sc = load_scene("quick")
    sc = sc.replace(camera=dataclasses.replace(sc.camera, f_number=2.8, focus_distance_m=4.0))
    write_truth(sc, sc.station_names, tmp_path)
    ip = read_image_points(tmp_path / "truth" / "image_points.csv")
    assert ip.blur_radius_px is not None and np.all(ip.blur_radius_px > 0)
    centre = np.array([sc.camera.width_px, sc.camera.height_px]) / 2
    k = int(np.argmin(np.hypot(ip.col_px - centre[0], ip.row_px - centre[1])))
    eo = sc.orientation(ip.image[k])
    X = sc.target_points()[sc.targets.ids.tolist().index(int(ip.target_id[k]))]
    z = -frames.camera_from_world(X[None], X0=eo.X0, R_wc=eo.R_wc)[0, 2]
    A = sc.camera.lens.focal_mm(sc.camera.sensor) / (2 * 2.8) * 1e-3
    c_px = sc.camera.lens.c_mm / sc.camera.pixel_pitch_mm
    # near the image centre the lens's local stretch (distortion) is under 0.5 % of the pinhole scale
    assert ip.blur_radius_px[k] == pytest.approx(A * c_px * abs(1 / 4.0 - 1 / z), rel=0.005)


def _disc_kernel(radius_px, half):
    s = 16  # sub-samples per pixel and axis
    u = (np.arange(-half * s, (half + 1) * s) + 0.5) / s - 0.5
    x, y = np.meshgrid(u, u)
    k = (x**2 + y**2 <= radius_px**2).astype(float).reshape(2 * half + 1, s, 2 * half + 1, s).sum(axis=(1, 3))
    return k / k.sum()


@pytest.mark.slow  # three 64 x 64 px crops at 256 spp (~4 s with kernel compilation)
def test_rendered_defocus_blur_is_a_disc_of_the_truth_radius(renders, rig):
    """f/1.0 focused at 1.2 m, the target at about 5 m: the blurred crop is the sharp crop
    convolved with a disc; the radius that fits best is the truth's ``defocus_radius_px`` (less
    the fit's own pixel box, below)."""
    from facadebench.scenes import frames

    opts = {"lens_name": "brown", "spp": 256}
    scene = make_scene(BROWN, spp=256)
    lens, sensor = scene.camera.lens, scene.camera.sensor
    st = scene.stations[0]
    q = rig.truth(scene, st, lens, sensor)
    k = 17  # the centre target of the 7 x 5 grid
    ox, oy = int(q[k, 0]) - 32, int(q[k, 1]) - 32
    crop = (ox, oy, 64, 64)
    _, sharp = renders(**opts, crop=crop)
    sc_b, blurred = renders(**opts, crop=crop, f_number=1.0, focus_distance_m=1.2)
    eo = sc_b.orientation(st)
    p = frames.camera_from_world(sc_b.target_points()[k][None], X0=eo.X0, R_wc=eo.R_wc)
    truth = float(defocus_radius_px(lens, sensor, p, f_number=1.0, focus_distance_m=1.2)[0])
    assert 2.5 < truth < 4.5
    half = 6
    inner = (slice(half, -half), slice(half, -half))

    def misfit(radius):
        model = cv2.filter2D(sharp.image.astype(np.float64), -1, _disc_kernel(radius, half))
        return float(((model - blurred.image)[inner] ** 2).sum())

    radii = np.arange(0.6, 1.4001, 0.005) * truth
    best = radii[int(np.argmin([misfit(r) for r in radii]))]
    # the model convolves the pixelated sharp crop (f * box) with the pixel-averaged disc
    # (disc * box): one box more than the render (f * disc * box), whose per-axis variance
    # 1/12 px^2 the fit takes from the disc's r^2 / 4: the best fit is sqrt(r^2 - 1/3)
    expect = math.sqrt(truth**2 - 1.0 / 3.0)
    print(f"defocus: fitted disc radius {best:.3f} px, truth {truth:.3f} px, expected fit {expect:.3f} px")
    # 1.5 %: render noise at 256 spp and the slope's depth over the target (a few mm of 5 m)
    assert best == pytest.approx(expect, rel=0.015), (best, expect, truth)
    assert misfit(best) < 0.2 * misfit(0.6 * truth)
    assert math.isfinite(best)


@pytest.mark.slow  # one station of the quick set at half resolution, 16 spp (~10 s)
def test_image_set_of_a_photograph_records_its_settings_and_detects(tmp_path):
    """An image set with every effect on: a JPEG image and a preview per station, the settings
    in scene.toml and the manifest, the truth's blur radii, and the detector reads the JPEG
    (every visible target found whose dot is at least 3 px, no wrong identity)."""
    import json

    from facadebench.detect.observations import detect_folder
    from facadebench.formats.image_points import read_image_points
    from facadebench.render.imageset import render_image_set
    from facadebench.study.evaluate import evaluate_observations

    sc = load_scene("quick")
    im = dataclasses.replace(
        sc.camera.imaging,
        output="jpeg",
        jpeg_quality=90,
        colour=True,
        bayer="RGGB",
        vignetting="cos4",
        vignetting_poly=(-0.2, 0.0, 0.0),
        chromatic_aberration=(0.01, -0.01),
        exposure="auto",
    )
    sc = sc.replace(camera=dataclasses.replace(sc.camera, f_number=4.0, focus_distance_m=3.0, imaging=im))
    d = tmp_path / "set"
    render_image_set(sc, d, stations=["ST3"], spp=16, resolution_scale=0.5, progress=False)
    assert (d / "images" / "ST3.jpg").is_file() and not (d / "images" / "ST3.png").exists()
    prev = cv2.imread(str(d / "previews" / "ST3.jpg"))
    assert prev.shape == (400, 600, 3) and 40 < np.median(prev) < 220  # not black
    back = parse_scene(tomllib.loads((d / "scene.toml").read_text()))
    assert back.camera.imaging == im
    m = json.loads((d / "manifest.json").read_text())
    assert m["settings"]["imaging"]["output"] == "jpeg" and "previews/ST3.jpg" in m["files"]
    assert "images/ST3.jpg" in m["files"]
    cams = json.loads((d / "truth" / "cameras.json").read_text())
    assert cams["images"]["ST3"]["file"] == "images/ST3.jpg"
    ip = read_image_points(d / "truth" / "image_points.csv")
    assert np.all(ip.blur_radius_px > 0.1)
    detect_folder(d, progress=False)
    ev = evaluate_observations(d / "observations.csv", d)
    assert ev.n_wrong_id == 0
    found = {int(r.split(",")[1]) for r in (d / "observations.csv").read_text().splitlines()[1:]}
    must = {int(t) for t, v, r in zip(ip.target_id, ip.visible, ip.dot_radius_px) if v and r >= 3.0}
    assert must and must <= found
