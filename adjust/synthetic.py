"""Synthetic networks for tests and benchmarks: a scene's geometry, exact image points through
the scene's lens model, Gaussian image noise of known σ from a seeded generator.

This module uses the scene's *truth* (it builds test problems); the adjustment itself never
does.  :func:`synthetic_network` returns the :class:`~adjust.problem.Problem` (initial values
perturbed away from the truth, or the truth itself) and a :class:`Truth` to compare with.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import LensModel
from facadebench.scenes import frames
from facadebench.scenes.scene import Scene, Station

from .problem import Camera, Images, Observations, Points, Problem

__all__ = ["Truth", "synthetic_network", "ring_stations"]


@dataclass(frozen=True)
class Truth:
    """Exact values: eo (M, 6), lens, xyz (K, 3), exact pixels (N, 2) of the observations;
    ``lenses``: the true lens of each of the problem's cameras (one per body; ``lens`` is the
    first's)."""

    eo: np.ndarray
    lens: LensModel
    xyz: np.ndarray
    pixel: np.ndarray
    lenses: tuple[LensModel, ...] = ()


def ring_stations(
    scene: Scene,
    n: int,
    *,
    az_min: float = 30.0,
    az_max: float = 150.0,
    distance_m: float | None = None,
    heights: Sequence[float] = (1.0, 3.0),
    rolls_deg: Sequence[float] = (0.0, 90.0),
) -> list[tuple[Station, float]]:
    """``n`` stations on an arc, alternating heights and camera rolls (for self-calibration)."""
    d = distance_m if distance_m is not None else scene.stations[0].distance_m
    az = np.linspace(az_min, az_max, n)
    out = []
    for k, a in enumerate(az):
        st = Station(
            name=f"S{k + 1:02d}",
            azimuth_deg=float(a),
            distance_m=float(d),
            height_m=float(heights[k % len(heights)]),
        )
        out.append((st, float(rolls_deg[k % len(rolls_deg)])))
    return out


def synthetic_network(
    scene: Scene,
    *,
    stations: Iterable[str | Station | tuple[Station, float]] | None = None,
    control: str | None = "case1",
    control_sigma_m: float | None = None,
    fixed_control: bool = False,
    ap: str | Iterable[str] | None = "none",
    lens: LensModel | None = None,
    sigma_px: float | np.ndarray = 0.1,
    rng: np.random.Generator | None = None,
    perturb: bool = True,
    control_noise: bool = True,
    datum: str = "control",
    points: tuple[ArrayLike, ArrayLike] | None = None,
) -> tuple[Problem, Truth]:
    """A problem from ``scene``'s targets seen from ``stations``.

    ``stations``: names of the scene's stations, or a list of ``(Station, roll_deg)``;
    default all of the scene's.  ``control``: a control case name (its σ unless
    ``control_sigma_m``; ``fixed_control`` holds them fixed), or None.  ``lens``: the true
    lens (default the scene camera's); the problem's nominal lens is the true one with the
    free parameters perturbed when ``perturb``.  ``sigma_px``: image noise σ (the same value
    is the a-priori σ).  With ``control_noise`` the weighted control coordinates are drawn
    around the truth with their σ (fixed control is exact).  ``points``: optional (K, 3)
    object points and ids instead of the scene's targets, as ``(ids, xyz)``.  A station that
    names a camera body (``Station.camera``, ``[cameras.NAME]``) is imaged by that body: the
    problem has one camera per body of the stations (in order of first use), each with ``ap``.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    if points is None:
        ids = scene.targets.ids
        X = scene.target_points()
    else:
        ids, X = points
        ids, X = np.asarray(ids), np.asarray(X, float)
    if stations is None:
        stations = [(s, 0.0) for s in scene.stations]
    st_list = []
    for s in stations:
        if isinstance(s, str):
            st_list.append((scene.station(s), 0.0))
        elif isinstance(s, Station):
            st_list.append((s, 0.0))
        else:
            st_list.append(tuple(s))
    # the camera bodies of the stations (Station.camera), in order of first use: one camera each
    body_ids = list(dict.fromkeys(scene.camera_id(st) for st, _ in st_list))
    if lens is not None and len(body_ids) > 1:
        raise ValueError(
            "synthetic_network: lens replaces the one camera's lens; these stations use several bodies"
        )
    bodies = [scene.cameras[b] for b in body_ids]
    true_lenses = [lens if lens is not None else c.lens for c in bodies]
    cam_of = np.array([body_ids.index(scene.camera_id(st)) for st, _ in st_list], np.int64)
    names, eo_true = [], []
    obs_img, obs_pt, pix = [], [], []
    for m, (st, roll) in enumerate(st_list):
        true_lens, sensor = true_lenses[cam_of[m]], bodies[cam_of[m]].sensor
        eo = scene.orientation(st)
        R = eo.R_wc @ frames.rot_z(np.radians(roll))
        om, ph, ka = frames.opk_from_rotation(R)
        names.append(st.name)
        eo_true.append([*eo.X0, om, ph, ka])
        p = frames.camera_from_world(X, X0=eo.X0, R_wc=R)
        q = np.full((len(X), 2), np.nan)
        front = p[:, 2] < 0
        q[front] = true_lens.project(p[front], sensor=sensor, on_failure="nan")
        vis = front & np.all(np.isfinite(q), axis=1)
        vis &= (q[:, 0] > 0) & (q[:, 0] < sensor.width_px) & (q[:, 1] > 0) & (q[:, 1] < sensor.height_px)
        k = np.flatnonzero(vis)
        obs_img.append(np.full(len(k), m))
        obs_pt.append(k)
        pix.append(q[k])
    eo_true = np.array(eo_true)
    obs_img = np.concatenate(obs_img)
    obs_pt = np.concatenate(obs_pt)
    exact = np.concatenate(pix)
    sig = np.broadcast_to(np.asarray(sigma_px, float), obs_img.shape)
    noisy = exact + rng.standard_normal(exact.shape) * sig[:, None]

    K = len(X)
    observed = np.full((K, 3), np.nan)
    psig = np.full((K, 3), np.inf)
    if control is not None:
        case = scene.control_case(control)
        cidx = (
            np.searchsorted(ids, np.asarray(case.target_ids))
            if points is None
            else np.flatnonzero(np.isin(ids, case.target_ids))
        )
        s = np.asarray(case.sigma_m if control_sigma_m is None else [control_sigma_m] * 3, float)
        if fixed_control:
            observed[cidx] = X[cidx]
            psig[cidx] = 0.0
        else:
            noise = rng.standard_normal((len(cidx), 3)) * s if control_noise else 0.0
            observed[cidx] = X[cidx] + noise
            psig[cidx] = s
    # initial values
    if perturb:
        eo0 = eo_true + np.concatenate(
            [rng.normal(0, 0.05, (len(eo_true), 3)), rng.normal(0, 0.01, (len(eo_true), 3))], axis=1
        )
        X0 = X + rng.normal(0, 0.02, X.shape)
    else:
        eo0, X0 = eo_true.copy(), X.copy()
    cameras = []
    for cam, true_lens in zip(bodies, true_lenses):
        camera = Camera.with_ap(true_lens, cam.sensor, ap, name=cam.name)
        if perturb:
            v = true_lens.to_vector()
            free = np.isinf(camera.sigma)
            floor = np.array([true_lens.perturbation_floor.get(n, 0.0) for n in true_lens.param_names])
            scale = np.abs(v) * 0.01 + floor
            v = np.where(free, v + scale * rng.standard_normal(len(v)), v)
            camera = Camera(
                lens=type(true_lens).from_vector(v), sensor=cam.sensor, sigma=camera.sigma, name=cam.name
            )
        cameras.append(camera)
    problem = Problem(
        observations=Observations(obs_img, obs_pt, noisy, sig),
        images=Images(names=tuple(names), camera=cam_of, X0=eo0[:, :3], opk=eo0[:, 3:]),
        cameras=tuple(cameras),
        points=Points(ids=ids, xyz=X0, observed=observed, sigma=psig),
        datum=datum,
    )
    truth = Truth(eo=eo_true, lens=true_lenses[0], xyz=X.copy(), pixel=exact, lenses=tuple(true_lenses))
    return problem, truth


def write_image_set(
    problem: Problem,
    directory: str | os.PathLike,
    *,
    nominal_lens: LensModel | Sequence[LensModel] | None = None,
    camera_name: str | None = None,
    scene_toml: str | os.PathLike | None = None,
    control_sigma: object = None,
    camera_ids: Sequence[str] | None = None,
) -> None:
    """Write ``problem`` as the adjust stage's input files (observations.csv,
    camera_nominal.json, survey/control_points.csv, optionally scene.toml) in ``directory``.

    ``nominal_lens``: the lens written as nominal (default: the problem camera's; a problem of
    several cameras: one lens per camera, or None); control points are the problem's control
    points with their observed coordinates and σ (``control_sigma`` is accepted and ignored).
    ``camera_ids``: the body id of each of the problem's cameras; with several cameras
    ``camera_nominal.json`` is the set of bodies (``{"cameras": {id: camera}, "images":
    {name: {"camera": id}}}``, docs/formats.md).
    """
    import shutil
    from pathlib import Path

    from facadebench.formats.cameras import camera_entry, write_camera_file
    from facadebench.formats.control_points import ControlPoints, write_control_points
    from facadebench.formats.observations import ObservationTable, write_observations

    d = Path(directory)
    (d / "survey").mkdir(parents=True, exist_ok=True)
    o = problem.observations
    names = problem.images.names
    ids = problem.points.ids
    n = len(o)
    nan = np.full(n, np.nan)
    write_observations(
        d / "observations.csv",
        ObservationTable(
            image=tuple(names[m] for m in o.image),
            target_id=np.asarray(ids[o.point], np.int64),
            col_px=np.asarray(o.pixel[:, 0], float),
            row_px=np.asarray(o.pixel[:, 1], float),
            sigma_px=np.asarray(o.sigma_px, float),
            a_px=nan,
            b_px=nan,
            angle_deg=nan,
            contrast=nan,
            quality=np.ones(n),
            sigma_minor_px=nan,
            sigma_major_px=nan,
        ),
    )
    if len(problem.cameras) == 1:
        cam = problem.cameras[0]
        lens = nominal_lens if nominal_lens is not None else cam.lens
        lens = lens[0] if isinstance(lens, Sequence) else lens
        write_camera_file(
            d / "camera_nominal.json",
            camera_entry(
                name=camera_name or cam.name,
                lens=lens,
                width_px=cam.sensor.width_px,
                height_px=cam.sensor.height_px,
                pixel_pitch_mm=cam.sensor.pixel_pitch_mm,
            ),
        )
    else:
        if camera_ids is None or len(camera_ids) != len(problem.cameras):
            raise ValueError("write_image_set: a problem of several cameras needs camera_ids, one per camera")
        lenses = nominal_lens if nominal_lens is not None else [c.lens for c in problem.cameras]
        doc = {
            "cameras": {
                cid: camera_entry(
                    name=cam.name,
                    lens=lens,
                    width_px=cam.sensor.width_px,
                    height_px=cam.sensor.height_px,
                    pixel_pitch_mm=cam.sensor.pixel_pitch_mm,
                )
                for cid, cam, lens in zip(camera_ids, problem.cameras, lenses)
            },
            "images": {n: {"camera": camera_ids[c]} for n, c in zip(names, problem.images.camera)},
        }
        write_camera_file(d / "camera_nominal.json", doc)
    pts = problem.points
    k = np.flatnonzero(pts.is_control)
    write_control_points(
        d / "survey" / "control_points.csv",
        ControlPoints(target_id=np.asarray(ids[k], np.int64), xyz_m=pts.observed[k], sigma_m=pts.sigma[k]),
    )
    if scene_toml is not None:
        shutil.copyfile(scene_toml, d / "scene.toml")
