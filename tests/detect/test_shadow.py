"""The ring detector under uneven light (issue #14): targets in a cast shadow beside a sunlit
wall, and a shadow's edge across the code ring.  Zero wrong identities always.

Figures measured when these tests were written (the pinhole scene of conftest, 32 targets,
dot radius 5-15 px, incidence 0-60 deg, 0.5 px blur, 20k e- noise; a straight shadow edge per
target between 2.2 and 2.9 dot radii (x cos incidence) from its centre, the dot wholly on one
side):
  light ratio 3 (the site's sun + sky against sky only): 18-20 of 32 identified (before: 5-6,
  and one wrong identity), centres 0.008-0.017 px RMS;
  light ratio 6: 4-5 of 32 (before: 2-3 and one wrong identity).
The rest are rejected, not misread.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from facadebench.detect import bias
from facadebench.detect.ring import detect_rings
from facadebench.detect.synth import (
    SynthTarget,
    grid_scene,
    pinhole_camera,
    render_targets,
    sensor_noise,
    smooth_texture,
    target_pose,
    true_centre_px,
)
from facadebench.scenes.codebook import get_family


def _shadow_edges(scene, *, ratio: float, seed: int, u_lo: float, u_hi: float):
    """The scene's image under a straight shadow edge per target (in the nearest target's
    cell): at ``u`` in +-[u_lo, u_hi] dot radii x cos(incidence) from its centre, random
    direction; the shadow's light is 1 / ``ratio`` of the sun's, a 0.3 px penumbra."""
    truth = scene.truth_px()
    h, w = scene.image.shape
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    near = np.argmin(
        (xx[None] - truth[:, 0, None, None]) ** 2 + (yy[None] - truth[:, 1, None, None]) ** 2, axis=0
    )
    rng = np.random.default_rng(seed)
    n = len(truth)
    a = rng.uniform(0, 2 * np.pi, n)
    u = rng.choice([-1.0, 1.0], n) * rng.uniform(u_lo, u_hi, n)
    d = u * scene.radius_px * np.cos(np.radians(scene.incidence_deg))
    s = np.cos(a)[near] * (xx - truth[near, 0]) + np.sin(a)[near] * (yy - truth[near, 1]) - d[near]
    light = 1 / ratio + (1 - 1 / ratio) * 0.5 * (1 + np.tanh(s / 0.3))
    blurred = cv2.GaussianBlur(scene.image * light, (0, 0), 0.5)
    return sensor_noise(blurred, np.random.default_rng(3), full_well_e=20000.0)


@pytest.mark.slow
@pytest.mark.parametrize("ratio", [3.0, 6.0])
def test_shadow_edge_across_the_code_ring_no_wrong_identity(pinhole_scene, ratio):
    # seed 2's edges made the plain reading (the dot's levels all round) read a wrong valid
    # code at both ratios: shadowed white sectors taken for black ones
    sc = pinhole_scene
    img = _shadow_edges(sc, ratio=ratio, seed=2, u_lo=2.2, u_hi=2.9)
    dets = detect_rings(img, K=bias.pinhole_matrix(sc.lens, sc.sensor), normals=sc.normals())
    ids = sc.ids()
    by = {d.target_id: d for d in dets}
    assert set(by) <= set(ids)  # zero wrong identities
    truth = sc.truth_px()
    e = np.array(
        [[by[t].col_px - truth[i, 0], by[t].row_px - truth[i, 1]] for i, t in enumerate(ids) if t in by]
    )
    if ratio == 3.0:
        # the site's light ratio: 18 of 32 measured (5 before the shaded reading); half at least
        assert len(by) >= 16
        # the dot wholly on one side of the edge, eccentricity corrected: its centre near what
        # it is in even light (0.006 px RMS there, 0.008 measured here; 0.03: room for noise)
        assert np.sqrt((e**2).sum(axis=1).mean()) < 0.03


def _small_dot_in_shadow(seed: int):
    """Two small targets (dot radius 4 and 5 px) in a shadow band at 1/4 of the light, 56 px
    high (their squares' 36-45 px and a few px each side), on a sunlit wall that fills the
    rest of the image (the site's top row in the parapet's shadow): the image, targets,
    camera."""
    sensor, lens = pinhole_camera(480, 320, 1000.0)
    fam = get_family("ring12")
    rng = np.random.default_rng(seed)
    targets = []
    for col, r_px, code in ((150.0, 4.0, fam.codes[5]), (330.0, 5.0, fam.codes[17])):
        d = lens.unproject(np.array([col, 90.0]), sensor=sensor)
        c = d / np.linalg.norm(d)
        eu, ev = target_pose(c, incidence_deg=20.0, tilt_azimuth_deg=rng.uniform(0, 360), rotation_deg=30.0)
        targets.append(SynthTarget(int(code), tuple(c), eu, ev, radius=r_px / 1000.0))
    bg = smooth_texture((320, 480), rng, scale_px=12.0)
    img = render_targets(sensor, lens, targets, background=bg)
    rows = np.arange(320)[:, None] + 0.5
    light = np.where(np.abs(rows - 90.0) < 28.0, 0.25, 1.0) * np.ones((1, 480))
    noisy = sensor_noise(cv2.GaussianBlur(img * light, (0, 0), 0.5), rng, full_well_e=20000.0)
    return noisy, targets, sensor, lens


def test_small_dots_in_a_shadow_beside_a_sunlit_wall_are_found():
    # the large candidate window (3.4 x 40 px) averaged the sunlit wall into the shadowed
    # dots' local mean: they fell below it and were never candidates (the site's farthest
    # shadowed targets); the small window follows the light at the target
    img, targets, sensor, lens = _small_dot_in_shadow(seed=4)
    fam = get_family("ring12")
    dets = {d.target_id: d for d in detect_rings(img)}
    ids = [fam.id_for_code(t.code) for t in targets]
    assert set(dets) == set(ids)  # both found, nothing else
    for t, tid in zip(targets, ids):
        q = true_centre_px(t, lens, sensor)
        # 4-5 px dots at a quarter of the contrast: ~0.05 px noise (sigma model), raw
        # ellipse centre (eccentricity ~0.01 px at 20 deg): 0.2 px is 4 sigma
        assert math.hypot(dets[tid].col_px - q[0], dets[tid].row_px - q[1]) < 0.2


def _edge_at(scene, *, u: float, ratio: float, seed: int):
    """The scene's image, noise-free, under a straight shadow edge per target at ``u`` dot
    radii (x cos incidence) from its centre, on the lit side of the centre for u < 0 (the dot
    lit) and beyond it for u > 0 (the dot in shadow), a random direction; 0.3 px penumbra,
    0.5 px blur.  Returns the image and the (N, 2) unit vectors toward the lit side."""
    truth = scene.truth_px()
    h, w = scene.image.shape
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    near = np.argmin(
        (xx[None] - truth[:, 0, None, None]) ** 2 + (yy[None] - truth[:, 1, None, None]) ** 2, axis=0
    )
    a = np.random.default_rng(seed).uniform(0, 2 * np.pi, len(truth))
    d = u * scene.radius_px * np.cos(np.radians(scene.incidence_deg))
    s = np.cos(a)[near] * (xx - truth[near, 0]) + np.sin(a)[near] * (yy - truth[near, 1]) - d[near]
    light = 1 / ratio + (1 - 1 / ratio) * 0.5 * (1 + np.tanh(s / 0.3))
    return cv2.GaussianBlur(scene.image * light, (0, 0), 0.5), np.column_stack([np.cos(a), np.sin(a)])


@pytest.fixture(scope="module")
def site_like_scene():
    """32 targets of the site's sizes: dot radius 5-10 px, incidence 0-50 deg, f = 1600 px,
    no noise."""
    sensor, lens = pinhole_camera(1600, 1000, 1600.0)
    configs = [(r, inc) for r in (5, 6, 8, 10) for inc in (0, 20, 35, 50)] * 2
    return grid_scene(sensor, lens, configs, seed=11, columns=8)


@pytest.mark.slow
@pytest.mark.parametrize(("u", "bound_px"), [(-1.1, 0.04), (1.4, 0.027)])
def test_a_shadow_edge_across_the_gap_does_not_pull_the_centre_toward_the_light(site_like_scene, u, bound_px):
    # the edge in the gap, 0.1 dot radii beyond a lit dot (u = -1.1) or 0.4 beyond a shadowed
    # one (1.4), light ratio 4 (the site's): the edge profiles reached into the gap, whose
    # lit part added its step to their area against a constant black: mean bias toward the
    # light +0.078 and +0.056 px measured before (10 and 17 targets found), +0.031 and
    # -0.014 with the local black and the profile stopped beyond the ramp.  Noise-free; the
    # targets' own spread about the mean (0.05 px: the edge's distance from each dot differs
    # with its ellipse) makes 2 standard errors of the mean 0.034 and 0.027 px; -1.1 bound a
    # little wider (0.04) for its fewer targets.
    sc = site_like_scene
    img, lit = _edge_at(sc, u=u, ratio=4.0, seed=2)
    K = bias.pinhole_matrix(sc.lens, sc.sensor)
    dets = {d.target_id: d for d in detect_rings(img, K=K, normals=sc.normals())}
    ids = sc.ids()
    assert set(dets) <= set(ids)  # zero wrong identities
    truth = sc.truth_px()
    toward = np.array(
        [
            (np.array([dets[t].col_px, dets[t].row_px]) - truth[i]) @ lit[i]
            for i, t in enumerate(ids)
            if t in dets
        ]
    )
    assert len(toward) >= 8
    assert abs(toward.mean()) < bound_px, toward


@pytest.mark.slow
def test_a_light_gradient_across_the_target_does_not_pull_the_centre_toward_the_brighter_side(
    site_like_scene,
):
    # the sky's light in a parapet's shadow falls off toward the parapet (the example site: a
    # few per cent per dot radius); the edge profiles take their levels beside the edge, which
    # a gradient makes wrong at the edge: 5 % per dot radius moved the centres by +0.024 px
    # toward the brighter side on average (0.016-0.034 per target) before the light's gradient was
    # measured on the dot and the code ring's white and the image normalised by it; measured
    # after: -0.0005 px (evenly lit: +0.0002).  Noise-free; 0.005 px is a fifth of the bias
    # before and above the largest mean per dot size after (0.004).
    sc = site_like_scene
    truth = sc.truth_px()
    h, w = sc.image.shape
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    near = np.argmin(
        (xx[None] - truth[:, 0, None, None]) ** 2 + (yy[None] - truth[:, 1, None, None]) ** 2, axis=0
    )
    a = np.random.default_rng(2).uniform(0, 2 * np.pi, len(truth))
    s = (np.cos(a)[near] * (xx - truth[near, 0]) + np.sin(a)[near] * (yy - truth[near, 1])) / sc.radius_px[
        near
    ]
    img = cv2.GaussianBlur(sc.image * (1.0 + 0.05 * s), (0, 0), 0.5)
    K = bias.pinhole_matrix(sc.lens, sc.sensor)
    dets = {d.target_id: d for d in detect_rings(img, K=K, normals=sc.normals())}
    ids = sc.ids()
    assert set(dets) == set(ids)
    toward = np.array(
        [
            (np.array([dets[t].col_px, dets[t].row_px]) - truth[i]) @ (math.cos(a[i]), math.sin(a[i]))
            for i, t in enumerate(ids)
        ]
    )
    assert abs(toward.mean()) < 0.005, toward
