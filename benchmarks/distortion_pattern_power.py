"""What the distortion study's pattern test can see of a model's misfit, without a render (issue 12).

Builds an image set of the study's calibration network on a variant of a scene (its target
grid, its stations' distance, the sensor's resolution) with a truth lens, but instead of
rendering and detecting, writes ``observations.csv`` from the truth's image points
(``truth/image_points.csv``: the energy centroids a noise-free detector would find) plus
Gaussian noise of ``--noise`` px (seeded; 0: none), then runs the study's fit and evaluation
(:func:`facadebench.study.distortion.distortion_job`: the eccentricity pass, the floor, the
pattern test, the verdict) for each model. Noise-free (``--noise 0``, σ 0.02 px a priori), the
pattern statistic T is the non-centrality the misfit adds; ``lam@S`` rescales it to a noise σ
of S px (``--at``): λ = T (0.02 / S)². docs/distortion.md, "K1–K2 on the traced wide-angle:
what --quick can show", quotes its figures.

    .venv/bin/python benchmarks/distortion_pattern_power.py wide-22mm@14 --grid 9x6 -o /tmp/power
    .venv/bin/python benchmarks/distortion_pattern_power.py wide-22mm@14 --grid 12x8 --noise 0.0138 --seed 1 -o /tmp/power

``--offset FX,FY``, ``--near-offset``, ``--near F`` and ``--near-rolled`` build the network with
:func:`calibration_network`'s keywords (the target field turned into the sensor's corners; the
study's network without them); the first printed line says how far the image points reach:

    .venv/bin/python benchmarks/distortion_pattern_power.py wide-22mm@16 --offset 0.25,0.5 -o /tmp/power
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from facadebench.formats.image_points import read_image_points
from facadebench.formats.observations import Observation, write_observations
from facadebench.render.imageset import resolve_scene
from facadebench.render.truth_files import write_truth
from facadebench.scenes.io import atomic_write_text
from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict, scene_to_toml
from facadebench.study.distortion import (
    DistortionConfig,
    candidate,
    distortion_job,
    distortion_jobs,
    judge_rows,
    truth_scene,
)
from facadebench.study.distortion_network import calibration_network

#: the a-priori σ (px) of the noise-free observations
NOISE_FREE_SIGMA_PX = 0.02


def synthetic_image_set(
    folder: Path,
    *,
    scene: str,
    truth: str,
    grid: tuple[int, int] | None,
    distance_m: float | None,
    resolution_scale: float,
    noise_px: float,
    seed: int,
    network: dict | None = None,
) -> Path:
    """``folder``: the truth, survey and scene files of the study's network with ``truth`` and
    an ``observations.csv`` of the truth's image points plus N(0, ``noise_px``²) per coordinate
    (σ columns: ``noise_px``, or :data:`NOISE_FREE_SIGMA_PX` when 0); ``network``: keyword
    arguments of :func:`calibration_network` (None: its defaults, the study's network)."""
    d = scene_to_dict(load_scene(scene))
    if grid is not None:
        d["targets"]["grid"]["columns"], d["targets"]["grid"]["rows"] = grid
    if distance_m is not None:
        for st in d["stations"]:
            st["distance_m"] = distance_m
    net = calibration_network(parse_scene(d, file=scene), **(network or {}))
    resolved = resolve_scene(truth_scene(net, truth), resolution_scale=resolution_scale)
    folder.mkdir(parents=True)
    atomic_write_text(folder / "scene.toml", scene_to_toml(resolved))
    write_truth(resolved, resolved.station_names, folder)
    ip = read_image_points(folder / "truth" / "image_points.csv")
    rng = np.random.default_rng(seed)
    sigma = noise_px if noise_px > 0 else NOISE_FREE_SIGMA_PX
    rows = []
    for j in np.flatnonzero(ip.visible):
        e = rng.normal(0.0, noise_px, 2) if noise_px > 0 else np.zeros(2)
        rows.append(
            Observation(
                ip.image[j],
                int(ip.target_id[j]),
                float(ip.col_px[j] + e[0]),
                float(ip.row_px[j] + e[1]),
                sigma,
                float(ip.dot_radius_px[j]),
                float(ip.dot_minor_px[j]),
                0.0,
                0.15,
                1.0,
                sigma,
                sigma,
            )
        )
    write_observations(folder / "observations.csv", rows)
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth", help="a truth of the study (e.g. wide-22mm@14, fisheye-10mm)")
    ap.add_argument("--scene", default="quick")
    ap.add_argument("--grid", help="COLUMNSxROWS of the target grid (default: the scene's)")
    ap.add_argument("--distance", type=float, help="every station's distance_m (default: the scene's)")
    ap.add_argument("--scale", type=float, default=1.0, help="resolution scale of the sensor")
    ap.add_argument("--noise", type=float, default=0.0, help="Gaussian noise σ (px) per coordinate")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--near", type=float, help="the nearer ring's distance factor (default: the study's)")
    frac = lambda v: tuple(float(x) for x in v.split(",")) if "," in v else float(v)  # noqa: E731
    ap.add_argument(
        "--offset", type=frac, help="aim offset, fraction of the half sensor (default: the study's)"
    )
    ap.add_argument("--near-offset", type=frac, help="the nearer ring's aim offset (default: --offset)")
    ap.add_argument("--near-rolled", action="store_true", help="a fourth image per station: Sn rolled")
    ap.add_argument("--at", type=float, default=0.022, help="noise σ (px) that λ is rescaled to")
    ap.add_argument("--models", default="brown-k1k2,brown-full")
    ap.add_argument("--folds", type=int, default=3)
    ap.add_argument("-o", "--output", type=Path, required=True)
    a = ap.parse_args()
    grid = tuple(int(v) for v in a.grid.split("x")) if a.grid else None
    out = a.output
    if out.exists():
        shutil.rmtree(out)
    ims = synthetic_image_set(
        out / "imageset",
        scene=a.scene,
        truth=a.truth,
        grid=grid,
        distance_m=a.distance,
        resolution_scale=a.scale,
        noise_px=a.noise,
        seed=a.seed,
        network={
            k: v
            for k, v in (
                ("near_ring_factor", a.near),
                ("aim_offset_fraction", a.offset),
                ("near_aim_offset_fraction", a.near_offset),
                ("near_rolled", a.near_rolled or None),
            )
            if v is not None
        },
    )
    ip = read_image_points(ims / "truth" / "image_points.csv")
    res = resolve_scene(load_scene(ims / "scene.toml"))
    half_diag_px = 0.5 * np.hypot(res.camera.width_px, res.camera.height_px)
    r = np.hypot(ip.col_px - 0.5 * res.camera.width_px, ip.row_px - 0.5 * res.camera.height_px)[ip.visible]
    print(
        f"{int(ip.visible.sum())} image points in {len(set(ip.image))} images; radius / half diagonal: "
        f"max {r.max() / half_diag_px:.2f}, {np.mean(r > 0.7 * half_diag_px):.0%} beyond 0.7"
    )
    cfg = DistortionConfig(scene=a.scene, folds=a.folds)
    jobs = distortion_jobs(
        [(a.truth, ims)], [candidate(m) for m in a.models.split(",")], out, cfg, case="case1"
    )
    rows = judge_rows([r for r in map(distortion_job, jobs) if r.get("ok")])
    for r in rows:
        if "pattern_statistic" not in r:
            print(f"{r['model']}: {r['verdict']}")
            continue
        lam = r["pattern_statistic"] * (NOISE_FREE_SIGMA_PX / a.at) ** 2 if a.noise == 0 else float("nan")
        print(
            f"{r['model']}: {r['n_observations']} points, σ0 {r['sigma0']:.3f}, floor {r['fit_floor_rms_px']:.4f} px, "
            f"proj_diff {r['proj_diff_hull_rms_px']:.4f} (observed) / {r['proj_diff_rms_px']:.4f} px, "
            f"T {r['pattern_statistic']:.1f} (rank {r['pattern_rank']}), lam@{a.at:g} {lam:.1f}, "
            f"pattern_p {r['pattern_p']:.3g}, check {r['check_rmse_mm']:.3f} mm NEES {r['check_nees']:.2f}, "
            f"pd σ {r['proj_diff_sigma_px']:.4f} px, max|corr| {r['max_abs_correlation']:.3f}; {r['verdict']}"
        )


if __name__ == "__main__":
    main()
