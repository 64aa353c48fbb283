"""Network design benchmark: candidate networks scored per second on the paper wall.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_design.py [--candidates 4096] [--repeat 5]

**Scored**: :meth:`facadebench.study.design.DesignModel.score` on batches of ``--candidates``
random networks of the ``paper`` preset (54 targets, 6000 x 4000 px, brown lens): M images
drawn from a pool of 48 stations (8 azimuths 25-95 deg x 3 distances x 2 heights), a control
layout of 8 random targets (σ 0.1 mm), the detector's σ model; M = 2 and 4, self-calibration
``none`` and ``brown`` (10 camera parameters free).  The per-station blocks are computed once
(as the search does) and not timed; the best of ``--repeat`` runs, batches of 256.

**Anchor** (same run, same machine load): the full adjustment's a-priori covariance of one
such network, :func:`facadebench.adjust.solver.adjust` on a noise-free
:func:`facadebench.adjust.synthetic.synthetic_network` started at the truth (the cheapest the
full solver can do it: checks, one or two iterations, covariances) — networks per second, and
the ratio.  **Search**: :func:`facadebench.study.design.search_designs` end to end on the
paper wall (``--max-images 4``, default region and grid), its candidates per second including
the station blocks and the refinement.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--candidates", type=int, default=4096)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    from facadebench.adjust.solver import adjust
    from facadebench.adjust.synthetic import synthetic_network
    from facadebench.scenes.scene import ControlCase, load_scene
    from facadebench.study import design as dz

    scene = load_scene("paper")
    print(f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', '(unset)')}, load {os.getloadavg()}")
    rng = np.random.default_rng(0)
    pool = [
        dz.CandidateStation(float(a), float(d), float(h))
        for a in range(25, 100, 10)
        for d in (9.0, 12.0, 15.0)
        for h in (1.5, 3.5)
    ]
    print("| images | APs | scored [candidates/s] | full adjustment [networks/s] | ratio |")
    print("|---|---|---|---|---|")
    for apm in ("none", "brown"):
        model = dz.DesignModel(scene, ap=apm)
        blocks = model.blocks(pool)
        for M in (2, 4):
            C = args.candidates
            idx = np.array([rng.choice(len(pool), M, replace=False) for _ in range(C)])
            ctrl = np.zeros((C, model.K), bool)
            for i in range(C):
                ctrl[i, rng.choice(model.K, 8, replace=False)] = True
            best = np.inf
            for _ in range(args.repeat):
                t = time.perf_counter()
                for lo in range(0, C, 256):
                    model.score(blocks, idx[lo : lo + 256], ctrl[lo : lo + 256])
                best = min(best, time.perf_counter() - t)
            rate = C / best
            # anchor: the full solver on the first of them that is determined
            _, ok = model.score(blocks, idx[:256], ctrl[:256])
            j = int(np.flatnonzero(ok)[0])
            sts = [pool[i].station(f"S{k}") for k, i in enumerate(idx[j])]
            case = ControlCase("x", "", "ids", tuple(int(i) for i in model.ids[ctrl[j]]), (1e-4,) * 3)
            sc = scene.replace(stations=tuple(sts), control_cases=(case,))
            problem, _ = synthetic_network(
                sc, control="x", ap=apm, perturb=False, control_noise=False, sigma_px=0.05
            )
            t_full = np.inf
            for _ in range(args.repeat):
                t = time.perf_counter()
                res = adjust(problem)
                t_full = min(t_full, time.perf_counter() - t)
            assert res.ok, res.reason
            print(f"| {M} | {apm} | {rate:.0f} | {1 / t_full:.1f} | {rate * t_full:.0f} |")
    model = dz.DesignModel(scene)
    t = time.perf_counter()
    res = dz.search_designs(model, sigma_mm=1.0, region=dz.default_region(scene), max_images=4)
    dt = time.perf_counter() - t
    print(
        f"search: {res.n_candidates} candidates in {dt:.2f} s: {res.n_candidates / dt:.0f} candidates/s end to end"
    )
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
