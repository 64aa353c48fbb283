"""Speed and accuracy benchmark of the ring detector on synthetic images.

    .venv/bin/python benchmarks/bench_detect.py [--sizes 1200x800,2400x1600,6000x4000] [--targets 40] [--repeat 3]
        [--plot PATH [--radii 4,5,6,8,10,12,15,20,25,30] [--incidences 0,15,30,45,55,65] [--images 4]]

For each image size: a grid of ``--targets`` ring12 targets (dot radius 5-15 px, incidence
0-60 deg) on a textured background, 0.5 px blur, shot and read noise, rendered by
:mod:`detect.synth`; it times :func:`detect.ring.detect_rings` (best of ``--repeat``) and
prints seconds per image and per megapixel, found / expected, the centre RMS against
the exact truth (eccentricity-corrected from the known normals), and the **anchor**: the same
detection without its second, small-window candidate pass (``RingConfig(small_dot_pass=False)``,
timed in the same loop, alternately first, best of ``--repeat``) and the ratio of the two, the cost of that pass
(issue 14), which holds better than the seconds on a loaded machine.  Timings are wall clock on
whatever the machine gives one process (``OPENBLAS_NUM_THREADS=1``).

With ``--plot PATH``: the centre error against the imaged dot radius and against the
incidence angle (:func:`accuracy`).  ``--images`` synthetic 3600 x 2400 px images (f = 3240 px,
a 58 deg horizontal field, no distortion), each with one target per (radius, incidence) pair
of ``--radii`` x ``--incidences`` at shuffled grid positions over the whole frame (random tilt
direction, sheet rotation and code), on a textured background, with a 0.5 px optical blur,
shot noise (20 000 e- full well, the white at 80 %), 3.5 e- read noise and 14-bit
quantisation.  Every image is detected twice: raw (the fitted dot ellipse's centre) and
eccentricity-corrected (the pole of the vanishing line from the known plane normal and K).
The error is the distance to the exact image of the dot centre.  Prints found / expected and
the RMS per radius and per incidence, and writes a two-panel PNG (log error axis; points:
single targets, lines: RMS per group, dashed: the on-axis bias estimate (r²/f) sin 2α / 2 of
docs/conventions.md, "The biases of a fitted ellipse centre").
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from facadebench.detect import bias
from facadebench.detect.ring import RingConfig, detect_rings
from facadebench.detect.synth import grid_scene, pinhole_camera, sensor_noise


def run(width: int, height: int, n_targets: int, repeat: int = 3, seed: int = 0) -> dict:
    f = 0.9 * width  # about a 60 deg horizontal field
    sensor, lens = pinhole_camera(width, height, f)
    rng = np.random.default_rng(seed)
    configs = [
        (float(rng.choice([5, 8, 12, 15])), float(rng.choice([0, 30, 45, 60]))) for _ in range(n_targets)
    ]
    sc = grid_scene(sensor, lens, configs, seed=seed, background_scale_px=12.0)
    img = sensor_noise(cv2.GaussianBlur(sc.image, (0, 0), 0.5), rng).astype(np.float32)
    best = anchor = float("inf")
    no_pass = RingConfig(small_dot_pass=False)
    for k in range(repeat):
        # alternate which runs first (a loaded machine favours neither)
        for which in ("pass", "anchor") if k % 2 == 0 else ("anchor", "pass"):
            t0 = time.perf_counter()
            if which == "pass":
                dets = detect_rings(img)
                best = min(best, time.perf_counter() - t0)
            else:
                detect_rings(img, config=no_pass)
                anchor = min(anchor, time.perf_counter() - t0)
    K = bias.pinhole_matrix(lens, sensor)
    cor = {d.target_id: d for d in detect_rings(img, K=K, normals=sc.normals())}
    truth = dict(zip(sc.ids(), sc.truth_px()))
    err = np.array([[cor[i].col_px - truth[i][0], cor[i].row_px - truth[i][1]] for i in truth if i in cor])
    mp = width * height / 1e6
    return {
        "size": f"{width}x{height}",
        "megapixels": mp,
        "targets": n_targets,
        "found": len({d.target_id for d in dets} & set(truth)),
        "wrong": len({d.target_id for d in dets} - set(truth)),
        "seconds": best,
        "anchor_seconds": anchor,
        "s_per_mp": best / mp,
        "rms_px": float(np.sqrt(np.mean(err**2))) if len(err) else float("nan"),
    }


def accuracy(
    radii=(4, 5, 6, 8, 10, 12, 15, 20, 25, 30),
    incidences=(0, 15, 30, 45, 55, 65),
    images: int = 4,
    width: int = 3600,
    height: int = 2400,
    seed: int = 100,
) -> dict:
    """Centre errors (raw and eccentricity-corrected) per target over ``images`` images."""
    f = 0.9 * width
    sensor, lens = pinhole_camera(width, height, f)
    K = bias.pinhole_matrix(lens, sensor)
    rows = []
    for k in range(images):
        rng = np.random.default_rng(seed + k)
        configs = [(float(r), float(a)) for r in radii for a in incidences]
        configs = [configs[i] for i in rng.permutation(len(configs))]
        sc = grid_scene(sensor, lens, configs, seed=seed + k, background_scale_px=12.0)
        img = sensor_noise(cv2.GaussianBlur(sc.image, (0, 0), 0.5), rng).astype(np.float32)
        raw = {d.target_id: d for d in detect_rings(img)}
        cor = {d.target_id: d for d in detect_rings(img, K=K, normals=sc.normals())}
        for tid, t, r, a in zip(sc.ids(), sc.truth_px(), sc.radius_px, sc.incidence_deg):
            row = {"image": k, "radius": float(r), "incidence": float(a), "found": tid in raw and tid in cor}
            if row["found"]:
                row["raw"] = (raw[tid].col_px - t[0], raw[tid].row_px - t[1])
                row["corrected"] = (cor[tid].col_px - t[0], cor[tid].row_px - t[1])
            rows.append(row)
        wrong = (set(raw) | set(cor)) - set(sc.ids())
        if wrong:
            rows.append({"image": k, "wrong": sorted(wrong)})
    return {"rows": rows, "f_px": f, "size": f"{width}x{height}"}


def _rms(e) -> float:
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def _max_dist(e) -> float:
    return float(np.hypot(e[:, 0], e[:, 1]).max()) if len(e) else float("nan")


def _group_table(rows, key, values):
    lines = []
    for v in values:
        g = [r for r in rows if r.get(key) == v]
        ok = [r for r in g if r["found"]]
        if not g:
            continue
        er = np.array([r["raw"] for r in ok]).reshape(-1, 2)
        ec = np.array([r["corrected"] for r in ok]).reshape(-1, 2)
        lines.append(
            f"{v:>6g} {len(ok):>3d}/{len(g):<3d} {_rms(er):9.4f} {_max_dist(er):8.4f} {_rms(ec):9.4f} {_max_dist(ec):8.4f}"
        )
    return lines


def report_accuracy(acc: dict, radii, incidences) -> None:
    rows = [r for r in acc["rows"] if "wrong" not in r]
    wrong = sorted({w for r in acc["rows"] for w in r.get("wrong", ())})
    ok = [r for r in rows if r["found"]]
    er = np.array([r["raw"] for r in ok])
    ec = np.array([r["corrected"] for r in ok])
    print(
        f"\nCentre accuracy: {len(rows)} targets on {len({r['image'] for r in rows})} images of "
        f"{acc['size']} px, f = {acc['f_px']:.0f} px, 0.5 px blur + shot/read noise, 14 bit; "
        f"found {len(ok)}/{len(rows)}, wrong identities {len(wrong)}"
    )
    print("  RMS per coordinate, max = largest distance, px")
    head = f"{'raw RMS':>9s} {'raw max':>8s} {'corr RMS':>9s} {'corr max':>8s}"
    print(f"  {'r px':>6s} {'found':>7s} {head}")
    for line in _group_table(rows, "radius", radii):
        print("  " + line)
    print(f"  {'inc °':>6s} {'found':>7s} {head}")
    for line in _group_table(rows, "incidence", incidences):
        print("  " + line)
    print(
        f"  all: raw RMS {np.sqrt(np.mean(er**2)):.4f} px (|mean| {np.abs(er.mean(0)).max():.4f}), "
        f"corrected RMS {np.sqrt(np.mean(ec**2)):.4f} px (|mean| {np.abs(ec.mean(0)).max():.4f}, "
        f"max {np.hypot(ec[:, 0], ec[:, 1]).max():.4f})"
    )
    missed = [(r["radius"], r["incidence"]) for r in rows if not r["found"]]
    if missed:
        print(f"  missed (radius px, incidence deg): {missed}")


def plot_accuracy(acc: dict, path: str, radii, incidences) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in acc["rows"] if "wrong" not in r and r["found"]]
    f = acc["f_px"]
    rad = np.array([r["radius"] for r in rows])
    inc = np.array([r["incidence"] for r in rows])
    e = {k: np.hypot(*np.array([r[k] for r in rows]).T) for k in ("raw", "corrected")}
    rng = np.random.default_rng(0)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), sharey=True)
    style = {"raw": ("tab:red", "raw (ellipse centre)"), "corrected": ("tab:blue", "eccentricity-corrected")}
    for ax, x, values, label in (
        (axes[0], rad, radii, "imaged dot radius (px)"),
        (axes[1], inc, incidences, "incidence angle (deg)"),
    ):
        span = (max(values) - min(values)) or 1.0
        for k, (c, name) in style.items():
            jit = rng.uniform(-0.012, 0.012, len(x)) * span
            ax.scatter(x + jit, np.maximum(e[k], 1e-5), s=8, alpha=0.35, color=c)
            g = [(v, np.sqrt(np.mean(e[k][x == v] ** 2))) for v in values if np.any(x == v)]
            ax.plot([a for a, _ in g], [b for _, b in g], "-o", color=c, ms=4, label=f"{name}, RMS distance")
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    rr = np.linspace(min(radii), max(radii), 50)
    axes[0].plot(
        rr, rr**2 / f * np.sin(np.radians(2 * 45)) / 2, "k--", lw=1, label="on-axis bias estimate, 45°"
    )
    aa = np.linspace(min(incidences), max(incidences), 50)
    for r in (10, 30):
        axes[1].plot(
            aa,
            r**2 / f * np.sin(np.radians(2 * aa)) / 2,
            "k--" if r == 30 else "k:",
            lw=1,
            label=f"on-axis bias estimate, r = {r} px",
        )
    axes[0].set_ylabel("centre error (px, distance to the exact centre)")
    axes[0].set_ylim(3e-4, 1.5 * max(e["raw"].max(), e["corrected"].max()))
    for ax in axes:
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(
        f"Ring-target centre error, {acc['size']} px, f = {f:.0f} px, realistic noise ({len(rows)} targets)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="1200x800,2400x1600,6000x4000")
    p.add_argument("--targets", type=int, default=40)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--plot", default=None, help="write the accuracy plot (PNG) here")
    p.add_argument("--radii", default="4,5,6,8,10,12,15,20,25,30")
    p.add_argument("--incidences", default="0,15,30,45,55,65")
    p.add_argument("--images", type=int, default=4, help="images of the accuracy plot")
    a = p.parse_args(argv)
    t_all = time.perf_counter()
    print(
        f"{'size':>10} {'MP':>6} {'found':>7} {'wrong':>5} {'s/image':>8} {'s/MP':>7} {'RMS px':>7} "
        f"{'anchor s':>8} {'ratio':>6}"
    )
    for size in a.sizes.split(","):
        w, h = (int(v) for v in size.lower().split("x"))
        r = run(w, h, a.targets, a.repeat)
        print(
            f"{r['size']:>10} {r['megapixels']:6.2f} {r['found']:>3}/{r['targets']:<3} "
            f"{r['wrong']:>5} {r['seconds']:8.3f} {r['s_per_mp']:7.3f} {r['rms_px']:7.4f} "
            f"{r['anchor_seconds']:8.3f} {r['seconds'] / r['anchor_seconds']:6.3f}"
        )
    if a.plot:
        radii = [float(v) for v in a.radii.split(",")]
        incs = [float(v) for v in a.incidences.split(",")]
        acc = accuracy(radii, incs, images=a.images)
        report_accuracy(acc, radii, incs)
        plot_accuracy(acc, a.plot, radii, incs)
        print(f"  plot: {a.plot}")
    print(f"total {time.perf_counter() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
