"""Speed and accuracy benchmark of the ring detector on synthetic images.

    .venv/bin/python benchmarks/bench_detect.py [--sizes 1200x800,2400x1600,6000x4000] [--targets 40] [--repeat 3]

For each image size: a grid of ``--targets`` ring12 targets (dot radius 5-15 px, incidence
0-60 deg) on a textured background, 0.5 px blur, shot and read noise, rendered by
:mod:`detect.synth`; it times :func:`detect.ring.detect_rings` (best of ``--repeat``) and
prints seconds per image and per megapixel, found / expected, and the centre RMS against
the exact truth (eccentricity-corrected from the known normals).  Timings are wall clock on
whatever the machine gives one process (``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from detect import bias  # noqa: E402
from detect.ring import detect_rings  # noqa: E402
from detect.synth import grid_scene, pinhole_camera, sensor_noise  # noqa: E402


def run(width: int, height: int, n_targets: int, repeat: int = 3, seed: int = 0) -> dict:
    f = 0.9 * width  # about a 60 deg horizontal field
    sensor, lens = pinhole_camera(width, height, f)
    rng = np.random.default_rng(seed)
    configs = [(float(rng.choice([5, 8, 12, 15])), float(rng.choice([0, 30, 45, 60])))
               for _ in range(n_targets)]
    sc = grid_scene(sensor, lens, configs, seed=seed, background_scale_px=12.0)
    img = sensor_noise(cv2.GaussianBlur(sc.image, (0, 0), 0.5), rng).astype(np.float32)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        dets = detect_rings(img)
        best = min(best, time.perf_counter() - t0)
    K = bias.pinhole_matrix(lens, sensor)
    cor = {d.target_id: d for d in detect_rings(img, K=K, normals=sc.normals())}
    truth = dict(zip(sc.ids(), sc.truth_px()))
    err = np.array([[cor[i].col_px - truth[i][0], cor[i].row_px - truth[i][1]]
                    for i in truth if i in cor])
    mp = width * height / 1e6
    return {"size": f"{width}x{height}", "megapixels": mp, "targets": n_targets,
            "found": len({d.target_id for d in dets} & set(truth)),
            "wrong": len({d.target_id for d in dets} - set(truth)),
            "seconds": best, "s_per_mp": best / mp,
            "rms_px": float(np.sqrt(np.mean(err**2))) if len(err) else float("nan")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m detect.benchmark", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1200x800,2400x1600,6000x4000")
    p.add_argument("--targets", type=int, default=40)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args(argv)
    print(f"{'size':>10} {'MP':>6} {'found':>7} {'wrong':>5} {'s/image':>8} {'s/MP':>7} {'RMS px':>7}")
    for size in a.sizes.split(","):
        w, h = (int(v) for v in size.lower().split("x"))
        r = run(w, h, a.targets, a.repeat)
        print(f"{r['size']:>10} {r['megapixels']:6.2f} {r['found']:>3}/{r['targets']:<3} "
              f"{r['wrong']:>5} {r['seconds']:8.3f} {r['s_per_mp']:7.3f} {r['rms_px']:7.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
