"""The detector's calibrated sigma (detect/sigma.py, issue 16): the normalised centre errors
(error / sigma_px of observations.csv, against truth/image_points.csv) have unit spread."""

from __future__ import annotations

import gzip
import hashlib
import importlib.util
import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from facadebench.detect.observations import detect_folder, detect_image
from facadebench.detect.ring import detect_rings
from facadebench.detect.sigma import SigmaModel, calibrated_sigma_px, eccentricity_scale_px, load_sigma_model
from facadebench.formats.image_points import read_image_points
from facadebench.formats.observations import read_observations
from facadebench.render.imageset import render_image_set
from facadebench.scenes.scene import load_scene
from facadebench.study.paper import replicate_scene

HELDOUT = Path(__file__).parent / "data" / "sigma_heldout.toml"
ROOT = Path(__file__).resolve().parents[2]

#: Fewest detections per check: the standard error of a spread estimated from n normal
#: samples is about 1 / sqrt(2 n) = 3.5 % at n = 400, so the +-10 % band is 2.8 standard errors.
MIN_DETECTIONS = 400


def _normalised_errors(folders, *, covariance: bool = False) -> np.ndarray:
    """(n, 4) (error_col / sigma_px, error_row / sigma_px, error along the dot's minor axis /
    sigma_minor_px, along its major axis / sigma_major_px) of every matched detection of the
    image sets ``folders`` (default detection options, as ``facadebench detect``);
    ``covariance``: the first two over the col and row sigma of the 2x2 covariance instead
    (``sqrt(C_cc)``, ``sqrt(C_rr)``, :func:`detect.sigma.axis_covariance_px2`: what the
    adjustment weights with)."""
    from facadebench.detect.sigma import axis_covariance_px2

    z = []
    for d in folders:
        fam = load_scene(str(d / "scene.toml")).targets.family
        out = detect_folder(d, family=fam, progress=False)
        obs = read_observations(out)
        tp = read_image_points(d / "truth" / "image_points.csv")
        truth = {(i, int(t)): (c, r) for i, t, c, r in zip(tp.image, tp.target_id, tp.col_px, tp.row_px)}
        t = np.radians(obs.angle_deg)
        cov = axis_covariance_px2(
            sigma_minor_px=obs.sigma_minor_px, sigma_major_px=obs.sigma_major_px, angle_deg=obs.angle_deg
        )
        for k, (im, tid) in enumerate(zip(obs.image, obs.target_id)):
            tc, tr = truth[(im, int(tid))]
            e = np.array([obs.col_px[k] - tc, obs.row_px[k] - tr])
            s = np.sqrt(np.diag(cov[k])) if covariance else np.array([obs.sigma_px[k]] * 2)
            major = np.array([np.cos(t[k]), np.sin(t[k])])
            minor = np.array([-major[1], major[0]])
            z.append(
                (
                    e[0] / s[0],
                    e[1] / s[1],
                    e @ minor / obs.sigma_minor_px[k],
                    e @ major / obs.sigma_major_px[k],
                )
            )
    return np.array(z)


def _render(scene, base: Path, *, replicates: int, spp: int, scale: float) -> list[Path]:
    out = []
    for k in range(replicates):
        d = base / f"r{k}"
        render_image_set(replicate_scene(scene, 100 + k), d, spp=spp, resolution_scale=scale, progress=False)
        out.append(d)
    return out


def _check_unit_spread(z: np.ndarray, label: str) -> None:
    assert len(z) >= MIN_DETECTIONS, (label, len(z))
    # spread: the RMS about zero (a bias counts, as it does in the adjustment's residuals); per
    # coordinate (with the isotropic sigma_px, or the covariance's: _normalised_errors), and
    # per axis of the dot's ellipse with its own
    spread = np.sqrt(np.mean(z**2, axis=0))
    print(
        f"{label}: n = {len(z)}, spread of error / sigma: col {spread[0]:.3f}, row {spread[1]:.3f}; "
        f"minor axis {spread[2]:.3f}, major axis {spread[3]:.3f}"
    )
    assert np.all((spread >= 0.9) & (spread <= 1.1)), (label, spread)


@pytest.mark.slow
def test_unit_spread_quick_preset(tmp_path):
    # 8 new draws of the quick preset (sampler and sensor noise; replicates 100-107 are in no
    # fit scene) at 8 spp: 480 detections
    z = _normalised_errors(_render(load_scene("quick"), tmp_path, replicates=8, spp=8, scale=1.0))
    _check_unit_spread(z, "quick")


@pytest.mark.slow
def test_unit_spread_paper_preset(tmp_path):
    # the paper preset at scale 0.6 (dot radius 4-9 px), 16 spp (the demo's), a new draw: 432
    # detections (at 8 spp the row spread is 1.13, over the band: docs/conventions.md, "Limits")
    z = _normalised_errors(_render(load_scene("paper"), tmp_path, replicates=1, spp=16, scale=0.6))
    _check_unit_spread(z, "paper")


def _low_light(scene):
    """``scene`` in low light: half the light on a sensor of half the full well (the image
    noise 1.5 x its share of the dots' contrast)."""
    from facadebench.scenes.scene import parse_scene, scene_to_dict

    d = scene_to_dict(scene)
    d["scene"]["name"] += "_low_light"
    d["camera"]["imaging"].update(full_well_e=6000.0, white_fraction=0.3)
    return parse_scene(d, file=d["scene"]["name"])


@pytest.mark.slow
def test_unit_spread_held_out_scene_in_low_light(tmp_path):
    # issue 16's own scene failed sigma0 <= 1.1 for this: the held-out scene in low light
    # (image noise / dot contrast 2.9 %, the held-out's 1.9 %, the presets' 0.8 %, the own
    # scene's 1.6 %) at scale 0.6 (dot radius 3-6 px),
    # 16 spp, 3 draws: 432 detections.  Without the model's level-noise term the spreads are
    # 1.15 (minor axis) and 1.34 (major; col / row 1.36 / 1.18): the sensor noise of the white
    # and black levels moves the centre and not the edge residual.  Per coordinate with the
    # covariance's sigma (what observations.csv carries and the adjustment weights with): the
    # dots' major axes lie within 45 deg of the columns here, where the isotropic sigma_px
    # understates the col error (1.11; docs/conventions.md, "Centre uncertainty")
    scene = _low_light(load_scene(str(HELDOUT)))
    z = _normalised_errors(_render(scene, tmp_path, replicates=3, spp=16, scale=0.6), covariance=True)
    _check_unit_spread(z, "held-out, low light")


@pytest.mark.slow
def test_unit_spread_held_out_scene(tmp_path):
    # another slope, camera, lens model (opencv), family (ring14) and layout than any fit scene
    z = _normalised_errors(_render(load_scene(str(HELDOUT)), tmp_path, replicates=4, spp=8, scale=1.0))
    _check_unit_spread(z, "held-out")


def test_observations_carry_the_calibrated_sigma(brown_scene):
    img = brown_scene.image
    rows = detect_image(img)
    dets = detect_rings(img)
    assert len(rows) == len(dets) >= 20
    want = calibrated_sigma_px(dets, image_width_px=img.shape[1])
    np.testing.assert_allclose([o.sigma_px for o in rows], want, rtol=1e-12)
    # it is the model's, not the conic fit's own estimate
    assert not np.allclose(want, [d.sigma_px for d in dets], rtol=0.05)


def test_shipped_model_names_its_data():
    model = load_sigma_model()
    data = resources.files("facadebench.detect").joinpath("data/sigma_fit.csv.gz").read_bytes()
    assert model.meta["data_sha256"] == hashlib.sha256(data).hexdigest()
    n_rows = len(gzip.decompress(data).decode().strip().splitlines()) - 1
    assert model.meta["n_detections"] == n_rows
    assert "fit_detector_sigma.py" in model.meta["command"]


def test_a_model_file_with_a_bad_coefficient_is_refused():
    d = load_sigma_model().to_dict()
    d["floor_px"] = -0.01
    with pytest.raises(ValueError, match=r"x.json: floor_px: must be a number >= 0, got -0.01; refit"):
        SigmaModel.from_dict(d, source="x.json")


def test_the_model_adds_the_eccentricity_bias_of_big_tilted_dots():
    # a 20 px dot tilted 45 deg (b / a = cos 45) at f = 1000 px: the on-axis bias is
    # (r^2 / f) sin(2 alpha) / 2 = 0.2 px (docs/conventions.md), far above the fit's sigma
    m = load_sigma_model()
    a, b = 20.0 / np.sqrt(np.cos(np.pi / 4)), 20.0 * np.sqrt(np.cos(np.pi / 4))
    e = eccentricity_scale_px(a_px=[a], b_px=[b], focal_px=1000.0)
    np.testing.assert_allclose(e, [0.2], rtol=1e-12)
    kw = dict(sigma_fit_px=[0.001], rms_px=[0.05], a_px=[a], b_px=[b], eccentricity_px=e)
    s = m.axis_sigma_px(**kw)[0]
    share = np.sqrt(1.0 - (m.misfit_px / 0.05) ** 2)
    for j, (qx, kappa) in enumerate(
        (
            (m.minor_axis_ratio_exponent, m.minor_eccentricity_scale),
            (m.major_axis_ratio_exponent, m.major_eccentricity_scale),
        )
    ):
        k = m.fit_scale * 20.0**m.radius_exponent * (a / b) ** qx * share
        np.testing.assert_allclose(s[j], np.sqrt((k * 0.001) ** 2 + m.floor_px**2 + (kappa * 0.2) ** 2))
    # the isotropic sigma_px is the RMS of the two axes' sigma
    np.testing.assert_allclose(m.sigma_px(**kw), [np.sqrt(0.5 * np.sum(s**2))], rtol=1e-12)


def test_the_models_noise_part_is_the_share_of_the_residual_above_the_misfit():
    # an edge residual at the misfit moves no centre: the conic-fit sigma is kept only at
    # MIN_NOISE_FRACTION; well above it, almost all of it
    from facadebench.detect.sigma import MIN_NOISE_FRACTION

    m = load_sigma_model()
    kw = dict(sigma_fit_px=[0.01, 0.01], a_px=[6.0, 6.0], b_px=[6.0, 6.0])
    s = m.noise_sigma_px(rms_px=[0.5 * m.misfit_px, 20.0 * m.misfit_px], **kw)
    k = m.fit_scale * 6.0**m.radius_exponent * 0.01
    np.testing.assert_allclose(s[0], np.hypot(MIN_NOISE_FRACTION * k, m.floor_px), rtol=1e-12)
    np.testing.assert_allclose(s[1], np.hypot(np.sqrt(1 - 1 / 400) * k, m.floor_px), rtol=1e-12)


def test_a_corrected_eccentricity_leaves_the_models_term_out(brown_scene):
    # detections corrected with the plane normal (the detector's normals) carry no
    # eccentricity term: their sigma is the model's noise part (its level-noise term included)
    from facadebench.detect.bias import pinhole_matrix

    img = brown_scene.image
    raw = {d.target_id: d for d in detect_rings(img)}
    K = pinhole_matrix(brown_scene.lens, brown_scene.sensor)
    cor = detect_rings(img, K=K, normals={t: np.array([0.0, 0.0, 1.0]) for t in raw})
    assert cor and all("eccentricity" in d.corrections for d in cor)
    from facadebench.detect.sigma import relative_noise

    m = load_sigma_model()
    got = calibrated_sigma_px(cor, image_width_px=img.shape[1])
    want = m.noise_sigma_px(
        sigma_fit_px=[d.sigma_px for d in cor],
        rms_px=[d.rms_px for d in cor],
        a_px=[d.ellipse[2] for d in cor],
        b_px=[d.ellipse[3] for d in cor],
        relative_noise=[relative_noise(d) for d in cor],
    )
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_the_level_noise_term_uses_the_image_or_the_dots_noise_over_the_dots_contrast(brown_scene):
    # the detector measures the image's noise (RingDetection.image_noise, one value per
    # image): with 0.02 of Gaussian noise added to the synthetic image it lies between 0.02 and
    # 1.1 x the hypot of 0.02 and the clean image's own value (its smooth background texture
    # counts as noise too; the MAD of 130 000 neighbour differences: 0.3 % standard error);
    # and the noise on each dot's flat inside (dot_noise): the dots are flat, so 0.02, their
    # median within 15 % (30-500 pairs a dot, about 20 % standard error for the smallest, over
    # 20+ dots); the calibrated sigma carries the model's level-noise term of the larger of
    # the two over the contrast, in quadrature, which for these 5-15 px dots adds at least 4 %
    # to the major axis's noise (4.5 % measured with the model refitted on the site scenes of
    # issue 14, whose level term falls faster with the dot's radius; 5 % before)
    from facadebench.detect.sigma import calibrated_axis_sigma_px

    n_clean = detect_rings(brown_scene.image)[0].image_noise
    rng = np.random.default_rng(5)
    noisy = (brown_scene.image + rng.normal(0.0, 0.02, brown_scene.image.shape)).astype(np.float32)
    dets = detect_rings(noisy)
    assert len(dets) >= 20
    assert len({d.image_noise for d in dets}) == 1
    assert 0.02 <= dets[0].image_noise <= 1.1 * np.hypot(0.02, n_clean), (dets[0].image_noise, n_clean)
    assert abs(np.median([d.dot_noise for d in dets]) / 0.02 - 1.0) < 0.15
    m = load_sigma_model()
    kw = dict(
        sigma_fit_px=[d.sigma_px for d in dets],
        rms_px=[d.rms_px for d in dets],
        a_px=[d.ellipse[2] for d in dets],
        b_px=[d.ellipse[3] for d in dets],
    )
    rel = np.array([max(d.image_noise, d.dot_noise) / d.contrast for d in dets])
    e = eccentricity_scale_px(a_px=kw["a_px"], b_px=kw["b_px"], focal_px=0.87 * noisy.shape[1])
    got = calibrated_axis_sigma_px(dets, image_width_px=noisy.shape[1])
    np.testing.assert_allclose(got, m.axis_sigma_px(**kw, eccentricity_px=e, relative_noise=rel), rtol=1e-12)
    with_level = m.axis_noise_sigma_px(**kw, relative_noise=rel)
    without = m.axis_noise_sigma_px(**kw)
    r = np.sqrt(np.array(kw["a_px"]) * np.array(kw["b_px"]))
    for j, c in enumerate((m.minor_level_noise_scale, m.major_level_noise_scale)):
        level = c * rel * r**m.level_noise_radius_exponent
        np.testing.assert_allclose(with_level[:, j] ** 2, without[:, j] ** 2 + level**2, rtol=1e-10)
    assert np.all(with_level[:, 1] > 1.04 * without[:, 1])


@pytest.mark.slow
def test_refit_of_the_shipped_data_gives_the_shipped_model():
    spec = importlib.util.spec_from_file_location(
        "fit_detector_sigma", ROOT / "benchmarks" / "fit_detector_sigma.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    t = mod.read_fit_table()
    sig_shipped = mod.shipped_sigma(t)
    sig_refit = mod.refit_sigma(t)
    # the same data, the same likelihood: sigmas agree within 1 % (optimizer tolerance)
    np.testing.assert_allclose(sig_refit, sig_shipped, rtol=0.01)
    assert json.loads((ROOT / "detect" / "data" / "sigma_model.json").read_text())["meta"][
        "n_detections"
    ] == len(sig_shipped)


def test_an_image_set_gives_sigma_the_focal_length_of_its_camera_file(brown_scene, tmp_path):
    # issue 16: sigma's eccentricity term scales as r^2 / f; in an image set f is the
    # camera_nominal.json's (here 2.5 x the width, far from the 0.87 x width guess), and a
    # bare folder of the same image keeps the guess
    import cv2

    from facadebench.formats.cameras import write_camera_file

    img = brown_scene.image
    h, w = img.shape
    for d in (tmp_path / "set" / "images", tmp_path / "bare"):
        d.mkdir(parents=True)
        cv2.imwrite(str(d / "ST1.png"), np.clip(img * 255.0, 0, 255).astype(np.uint8))
    f_px = 2.5 * w
    pitch = 0.01
    doc = {
        "name": "test",
        "model": "brown",
        "width_px": w,
        "height_px": h,
        "pixel_pitch_mm": pitch,
        "params": {"c_mm": f_px * pitch},
    }
    write_camera_file(tmp_path / "set" / "camera_nominal.json", doc)
    grey = cv2.imread(str(tmp_path / "bare" / "ST1.png"), cv2.IMREAD_UNCHANGED)
    dets = detect_rings(grey.astype(np.float32) / 255.0)
    by_id = {d.target_id: d for d in dets}
    for folder, focal in ((tmp_path / "set", f_px), (tmp_path / "bare", None)):
        obs = read_observations(detect_folder(folder, family="ring12", progress=False))
        want = calibrated_sigma_px([by_id[int(t)] for t in obs.target_id], image_width_px=w, focal_px=focal)
        np.testing.assert_allclose(obs.sigma_px, want, rtol=1e-6)
    # the two differ: the eccentricity term of the tilted dots is 2.9 x smaller with f = 2.5 w
    guess = calibrated_sigma_px(list(by_id.values()), image_width_px=w)
    right = calibrated_sigma_px(list(by_id.values()), image_width_px=w, focal_px=f_px)
    assert np.max(guess / right) > 1.05
