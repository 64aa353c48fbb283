"""Initial values without the truth: resection, intersection, relative orientation."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.adjust.initial import (
    InitialValueError,
    initial_values,
    intersect,
    relative_orientation,
    resect,
)
from facadebench.adjust.synthetic import ring_stations, synthetic_network
from facadebench.camera import BrownLens
from facadebench.scenes import frames
from facadebench.scenes.scene import load_scene


@pytest.fixture(scope="module")
def net():
    scene = load_scene("quick")
    problem, truth = synthetic_network(
        scene,
        stations=ring_stations(scene, 5, az_min=55, az_max=125),
        control="case1",
        sigma_px=0.2,
        rng=np.random.default_rng(1),
    )
    return scene, problem, truth


def test_resection_with_the_true_lens_is_exact(net):
    scene, problem, truth = net
    m = 1
    sel = problem.observations.image == m
    pix = truth.pixel[sel]
    X = truth.xyz[problem.observations.point[sel]]
    X0, opk = resect(truth.lens, scene.camera.sensor, pix, X)
    # exact pixels, the true lens: the refinement converges to the truth (float64 rounding)
    np.testing.assert_allclose(X0, truth.eo[m, :3], atol=1e-7)
    np.testing.assert_allclose(opk, truth.eo[m, 3:], atol=1e-9)


def test_resection_with_a_nominal_lens_is_close(net):
    scene, problem, truth = net
    m = 3
    sel = problem.observations.image == m
    X0, opk = resect(
        BrownLens(c_mm=20.0),
        scene.camera.sensor,
        problem.observations.pixel[sel],
        truth.xyz[problem.observations.point[sel]],
    )
    # 2 % error in c and ~35 px of uncorrected distortion: decimetres and ~1 degree
    assert np.linalg.norm(X0 - truth.eo[m, :3]) < 0.3
    assert np.abs(opk - truth.eo[m, 3:]).max() < 0.03


def test_intersection_of_exact_rays_and_parallel_rays():
    X = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, -5.0]])
    origins = np.array([[0.0, 0, 10], [5, 0, 10], [0, 0, 10], [0, 1, 10]])
    dirs = np.array([X[0] - origins[0], X[0] - origins[1], X[1] - origins[2], X[1] - origins[2]])
    Xi, ok = intersect(origins, dirs, np.array([0, 0, 1, 1]), 3)
    np.testing.assert_allclose(Xi[0], X[0], atol=1e-12)
    assert ok.tolist() == [True, False, False]  # point 1: parallel rays; point 2: no rays


def test_relative_orientation_recovers_the_relative_pose(net):
    scene, problem, truth = net
    o = problem.observations
    a, b = 0, 2
    common = np.intersect1d(o.point[o.image == a], o.point[o.image == b])
    pa = np.array([truth.pixel[(o.image == a) & (o.point == j)][0] for j in common])
    pb = np.array([truth.pixel[(o.image == b) & (o.point == j)][0] for j in common])
    X0, opk = relative_orientation(truth.lens, scene.camera.sensor, pa, pb)
    Ra, Rb = (frames.rotation_from_opk(*truth.eo[k, 3:]) for k in (a, b))
    R_rel = Ra.T @ Rb  # b's axes in a's frame
    np.testing.assert_allclose(frames.rotation_from_opk(*opk), R_rel, atol=1e-6)
    base = Ra.T @ (truth.eo[b, :3] - truth.eo[a, :3])
    np.testing.assert_allclose(X0, base / np.linalg.norm(base), atol=1e-6)


def test_three_control_points_give_a_relative_model_on_the_control(net):
    scene, problem, truth = net
    o = problem.observations
    ctrl = np.full((len(truth.xyz), 3), np.nan)
    ctrl[[0, 4, 17]] = truth.xyz[[0, 4, 17]]  # three: no resection; relative orientation + similarity
    iv = initial_values(
        image=o.image,
        point=o.point,
        pixel=o.pixel,
        n_images=len(problem.images),
        n_points=len(truth.xyz),
        lens_of_image=lambda m: truth.lens,
        sensor_of_image=lambda m: scene.camera.sensor,
        control_xyz=ctrl,
        names=problem.images.names,
    )
    assert any("3D similarity" in line for line in iv.log)
    # 0.2 px noise on ~1000 px focal length, three control points: centimetres
    assert np.abs(iv.xyz - truth.xyz).max() < 0.05
    assert np.abs(iv.eo[:, :3] - truth.eo[:, :3]).max() < 0.1


def test_initial_values_need_enough_known_points(net):
    scene, problem, truth = net
    o = problem.observations
    ctrl = np.where(problem.points.is_control[:, None], truth.xyz, np.nan)
    # image 4 keeps three observations: it can never be resected
    idx = np.flatnonzero(o.image == 4)
    keep = (o.image != 4) | np.isin(np.arange(len(o)), idx[:3])
    o = o.subset(keep)
    with pytest.raises(InitialValueError, match="S05: cannot be oriented: it sees 3 points"):
        initial_values(
            image=o.image,
            point=o.point,
            pixel=o.pixel,
            n_images=len(problem.images),
            n_points=len(truth.xyz),
            lens_of_image=lambda m: truth.lens,
            sensor_of_image=lambda m: scene.camera.sensor,
            control_xyz=ctrl,
            names=problem.images.names,
        )


def test_resection_and_intersection_with_a_fisheye_beyond_90_degrees():
    # issue 16: unproject of the opencv_fisheye model gives unit rays (z = -1 only for the
    # other models), and rays at or beyond 90 deg have z >= 0. A camera at the origin looking
    # down -Z (photo frame = world frame), 16 points from 10 to 100 deg off the axis; exact
    # pixels of the true lens must give back the true pose and the points.
    from facadebench.adjust.initial import intersect
    from facadebench.camera import Sensor
    from facadebench.camera.opencv_fisheye import OpenCVFisheyeLens

    sensor = Sensor(1600, 1600, 0.005)
    lens = OpenCVFisheyeLens(fx_px=480.0, fy_px=480.0, cx_px=800.0, cy_px=800.0, k1=0.02, k2=-0.003)
    th = np.radians(np.linspace(10.0, 100.0, 16))
    az = np.linspace(0.0, 2 * np.pi, 16, endpoint=False) * 1.37
    dist = np.linspace(3.0, 5.0, 16)
    p_cam = dist[:, None] * np.stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), -np.cos(th)], axis=1)
    assert np.sum(p_cam[:, 2] >= 0) >= 2  # points at and beyond 90 deg
    X0_true, opk_true = np.array([0.3, -0.2, 0.1]), np.array([0.05, -0.04, 0.3])
    R = frames.rotation_from_opk(*opk_true)
    X = X0_true + p_cam @ R.T
    pix = lens.project(frames.camera_from_world(X, X0=X0_true, R_wc=R), sensor=sensor)
    assert np.all(np.isfinite(pix))
    X0, opk = resect(lens, sensor, pix, X)
    # exact pixels, the true lens: the refinement converges to the truth (float64 rounding)
    np.testing.assert_allclose(X0, X0_true, atol=1e-7)
    np.testing.assert_allclose(opk, opk_true, atol=1e-9)
    # rays beyond 90 deg as given: a second camera 1 m aside intersects every point
    X0_b = X0_true + np.array([1.0, 0.0, 0.0])
    pix_b = lens.project(frames.camera_from_world(X, X0=X0_b, R_wc=R), sensor=sensor)
    d = np.concatenate([lens.unproject(p, sensor=sensor) @ R.T for p in (pix, pix_b)])
    o = np.concatenate([np.broadcast_to(X0_true, X.shape), np.broadcast_to(X0_b, X.shape)])
    ok_b = np.all(np.isfinite(pix_b), axis=1)
    idx = np.r_[np.arange(16), np.where(ok_b, np.arange(16), -1)]
    keep = idx >= 0
    Xi, ok = intersect(o[keep], d[keep], idx[keep], 16)
    np.testing.assert_allclose(Xi[ok], X[ok], atol=1e-6)
    assert ok[p_cam[:, 2] >= 0].any()
