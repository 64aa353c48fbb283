"""Detector robustness against the camera's photograph (issue 14): each effect alone and all together.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_robustness.py [--scene quick] [--spp 64]
        [--scale 1.0] [--csv PATH] [--plot PATH] [--timing]

The scene (default the ``quick`` preset: 20 ring12 targets, three stations, 1200 x 800 px) is
rendered once per optical setting (the paper's pinhole; the thin lens at each f-number; each
sun elevation), keeping the linear RGB radiance; every case then develops it with its
``[camera.imaging]`` settings (:func:`facadebench.render.imaging.develop`, noise seeded per
station as in an image set), encodes the image file (:func:`~facadebench.render.imaging.encode`),
reads it back as the detector does (:func:`facadebench.detect.observations.read_image`) and
detects the targets with the true lens and plane normals (the distortion and eccentricity
corrections: what remains is the effect's own error).  Against ``truth/image_points.csv``
(:func:`facadebench.render.truth_files.truth_image_points`, the visible targets):

* ``found``: detections of a visible target's id within 3 px of its truth, over the visible ones;
* ``wrong``: detections of an id the image does not show, or more than 3 px from its truth;
* ``rms_px``, ``bias_col_px``, ``bias_row_px``, ``max_px``: the found centres minus the truth;
* ``blur_px``: the truth's mean defocus blur radius (``blur_radius_px``);
* ``develop_s``: seconds per image of develop + encode (after the render).

``--timing``: the image formation's cost on the paper preset at half resolution (1500 x 1000
px), the paper camera against every effect on, on a synthetic radiance (no render).

Prints a Markdown table (docs/benchmarks.md), writes it as CSV (``--csv``) and a two-panel
plot (``--plot``: centre RMS and bias per case).  The cases are in :data:`CASES`; the rows of
then the site's (:data:`SITE_CASES`, ``--site FILE``; ``--no-site`` leaves them out): the
targets in shadow, the sun's elevation with the site's shadows, and everything together.
``in shadow: found``: of the visible targets not wholly lit (``truth/targets.csv`` ``shadow``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from facadebench.detect import bias
from facadebench.detect.observations import detect_image, read_image
from facadebench.render import imaging
from facadebench.render.imageset import noise_seed, resolve_scene
from facadebench.render.render import render_station
from facadebench.render.truth_files import truth_image_points
from facadebench.scenes.scene import Scene, load_scene

#: A case: (name, effect group, optics {f_number, focus_distance_m, sun_elevation_deg}, imaging changes).
FOCUS_M = 2.0  # the targets are 5.5 m away: f/4 blurs them by about 0.8 px, f/1.4 by about 2.4 px
CASES: tuple[tuple[str, str, dict, dict], ...] = (
    ("paper camera", "baseline", {}, {}),
    ("f/4, focus 2 m", "defocus", {"f_number": 4.0, "focus_distance_m": FOCUS_M}, {}),
    ("f/2, focus 2 m", "defocus", {"f_number": 2.0, "focus_distance_m": FOCUS_M}, {}),
    ("f/1.4, focus 2 m", "defocus", {"f_number": 1.4, "focus_distance_m": FOCUS_M}, {}),
    ("cos4, v1 = -0.3", "vignetting", {}, {"vignetting": "cos4", "vignetting_poly": (-0.3, 0.0, 0.0)}),
    ("png8 sRGB", "output", {}, {"output": "png8"}),
    ("JPEG q 95", "JPEG quality", {}, {"output": "jpeg", "jpeg_quality": 95}),
    ("JPEG q 75", "JPEG quality", {}, {"output": "jpeg", "jpeg_quality": 75}),
    ("JPEG q 40", "JPEG quality", {}, {"output": "jpeg", "jpeg_quality": 40}),
    ("CA R +1 %, B -1 %", "chromatic aberration", {}, {"chromatic_aberration": (0.01, -0.01)}),
    ("CA R +3 %, B -3 %", "chromatic aberration", {}, {"chromatic_aberration": (0.03, -0.03)}),
    ("colour, RGGB Bayer", "Bayer", {}, {"colour": True, "bayer": "RGGB"}),
    ("auto exposure 0.1", "exposure", {}, {"exposure": "auto", "exposure_target": 0.1}),
    ("sun elevation 15 deg", "sun elevation", {"sun_elevation_deg": 15.0}, {}),
    ("sun elevation 65 deg", "sun elevation", {"sun_elevation_deg": 65.0}, {}),
    (
        "all: f/4, cos4, CA 1 %, Bayer, JPEG q 75, auto",
        "all together",
        {"f_number": 4.0, "focus_distance_m": FOCUS_M},
        {
            "vignetting": "cos4",
            "vignetting_poly": (-0.3, 0.0, 0.0),
            "chromatic_aberration": (0.01, -0.01),
            "colour": True,
            "bayer": "RGGB",
            "output": "jpeg",
            "jpeg_quality": 75,
            "exposure": "auto",
            "exposure_target": 0.18,
        },
    ),
)
#: The site's cases (``--site FILE``, default docs/examples/site.toml: the quick wall with a
#: parapet whose shadow falls on the upper targets, the sunsky, colour, joints and weathering).
SITE_CASES: tuple[tuple[str, str, dict, dict], ...] = (
    ("site, its own sun (21 June 10:30)", "shadow", {}, {}),
    ("site, sun elevation 15 deg", "sun elevation (site)", {"sun_elevation_deg": 15.0}, {}),
    ("site, sun elevation 60 deg", "sun elevation (site)", {"sun_elevation_deg": 60.0}, {}),
    (
        "site + all of the last row above",
        "all together (site)",
        {"f_number": 4.0, "focus_distance_m": FOCUS_M},
        {k: v for k, v in CASES[-1][3].items()},
    ),
)
MATCH_PX = 3.0


def site_case_scene(base: Scene, optics: dict, changes: dict) -> Scene:
    """A site case: the sun at ``optics["sun_elevation_deg"]`` (its azimuth kept: the site's
    ``[site.sun]`` by angles), then :func:`case_scene`."""
    from facadebench.scenes.scene import parse_scene, scene_to_dict

    optics = dict(optics)
    if "sun_elevation_deg" in optics:
        d = scene_to_dict(base)
        d["site"]["sun"] = {
            "azimuth_deg": float(base.lighting.sun_azimuth_deg),
            "elevation_deg": float(optics.pop("sun_elevation_deg")),
        }
        base = parse_scene(d, file=f"{base.source} (sun moved)")
    return case_scene(base, optics, changes)


def case_scene(base: Scene, optics: dict, changes: dict) -> Scene:
    """The scene of one case: the thin lens and sun of ``optics``, ``changes`` to ``[camera.imaging]``."""
    cam = base.camera
    cam = dataclasses.replace(
        cam,
        f_number=float(optics.get("f_number", cam.f_number)),
        focus_distance_m=float(optics.get("focus_distance_m", cam.focus_distance_m)),
        imaging=dataclasses.replace(cam.imaging, **changes),
    )
    lt = base.lighting
    if "sun_elevation_deg" in optics:
        lt = dataclasses.replace(lt, sun_elevation_deg=float(optics["sun_elevation_deg"]))
    return base.replace(camera=cam, lighting=lt)


def evaluate_case(scene: Scene, radiance: dict[str, np.ndarray], workdir: Path) -> dict:
    """Develop, encode, read back and detect every station's image; the metrics of the module docstring."""
    im = scene.camera.imaging
    lens, sensor = scene.camera.lens, scene.camera.sensor
    truth = truth_image_points(scene, scene.station_names)
    shaded: set[int] = set()  # a site: the targets not wholly lit (truth/targets.csv shadow)
    if scene.site is not None:
        from facadebench.scenes.site import target_shadows

        state = target_shadows(scene).state
        shaded = {int(t) for t, s in zip(scene.targets.ids, state) if s != "lit"}
    n_sh = found_sh = 0
    err, wrong, n_vis, blur, dt = [], 0, 0, [], 0.0
    for st in scene.station_names:
        t0 = time.perf_counter()
        dev = imaging.develop(
            radiance[st],
            imaging=im,
            lighting=scene.lighting,
            lens=lens,
            sensor=sensor,
            seed=noise_seed(scene, st),
        )
        path = workdir / f"{st}{imaging.image_extension(im)}"
        imaging.write_image(path, dev, imaging=im)
        dt += time.perf_counter() - t0
        img = read_image(path)
        R = scene.orientation(st).R_wc
        normals = {int(t): bias.normal_in_camera(scene.slope.normal, R) for t in scene.targets.ids}
        obs = detect_image(
            img, family=scene.targets.family, name=st, lens=lens, sensor=sensor, normals=normals
        )
        rows = [i for i, name in enumerate(truth.image) if name == st and truth.visible[i]]
        where = {int(truth.target_id[i]): (truth.col_px[i], truth.row_px[i]) for i in rows}
        n_vis += len(rows)
        n_sh += sum(int(truth.target_id[i]) in shaded for i in rows)
        blur += [float(truth.blur_radius_px[i]) for i in rows]
        for o in obs:
            t = where.get(int(o.target_id))
            d = None if t is None else (o.col_px - t[0], o.row_px - t[1])
            if d is None or np.hypot(*d) > MATCH_PX:
                wrong += 1
            else:
                err.append(d)
                found_sh += int(o.target_id) in shaded
    e = np.array(err, float).reshape(-1, 2)
    dist = np.hypot(e[:, 0], e[:, 1])
    return {
        "found": len(e),
        "visible": n_vis,
        "wrong": wrong,
        "rms_px": float(np.sqrt((dist**2).mean())) if len(e) else float("nan"),
        "bias_col_px": float(e[:, 0].mean()) if len(e) else float("nan"),
        "bias_row_px": float(e[:, 1].mean()) if len(e) else float("nan"),
        "max_px": float(dist.max()) if len(e) else float("nan"),
        "blur_px": float(np.mean(blur)) if blur else 0.0,
        "develop_s": dt / max(1, len(scene.station_names)),
        "shadowed": n_sh if scene.site is not None else None,
        "shadowed_found": found_sh if scene.site is not None else None,
    }


def run(scene: Scene, *, spp: int, say=print, cases=CASES, make_scene=case_scene) -> list[dict]:
    """Every case of ``cases`` on ``scene`` (renders cached by their optics; ``make_scene``:
    :func:`case_scene`, or :func:`site_case_scene` for :data:`SITE_CASES`)."""
    renders: dict[tuple, dict[str, np.ndarray]] = {}
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, group, optics, changes in cases:
            sc = make_scene(scene, optics, changes)
            key = tuple(sorted(optics.items()))
            if key not in renders:
                t0 = time.perf_counter()
                renders[key] = {st: render_station(sc, st, spp=spp).rgb for st in sc.station_names}
                say(f"  rendered {dict(optics) or 'the paper optics'} in {time.perf_counter() - t0:.0f} s")
            row = {"case": name, "effect": group, **evaluate_case(sc, renders[key], Path(tmp))}
            out.append(row)
            say(
                f"  {name}: found {row['found']}/{row['visible']}, wrong {row['wrong']}, "
                f"RMS {row['rms_px']:.4f} px"
            )
    return out


def table(rows: list[dict]) -> str:
    """The Markdown table of docs/benchmarks.md."""
    base = rows[0]["rms_px"]  # the first row: the paper camera (or the site's own sun, --only-site)
    lines = [
        "| effect | case | found | wrong | centre RMS (px) | vs paper camera | bias col, row (px) | max (px) "
        "| blur r (px) | in shadow: found | develop (s / image) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['effect']} | {r['case']} | {r['found']}/{r['visible']} | {r['wrong']} | {r['rms_px']:.4f} | "
            f"{r['rms_px'] / base:.2f}× | {r['bias_col_px']:+.4f}, {r['bias_row_px']:+.4f} | {r['max_px']:.3f} | "
            f"{r['blur_px']:.2f} | "
            f"{'–' if r.get('shadowed') is None else str(r['shadowed_found']) + '/' + str(r['shadowed'])} | "
            f"{r['develop_s']:.2f} |"
        )
    return "\n".join(lines)


def plot(rows: list[dict], path: str) -> None:
    from facadebench.formats.figures import png_bytes, pyplot
    from facadebench.scenes.io import atomic_write_bytes

    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.5), sharey=True)
    y = np.arange(len(rows))[::-1]
    labels = [f"{r['effect']}: {r['case']}" for r in rows]
    a.barh(y, [r["rms_px"] for r in rows], color="tab:blue")
    a.axvline(rows[0]["rms_px"], color="k", lw=0.8, ls="--")
    a.set_yticks(y, labels, fontsize=8)
    a.set_xlabel("centre RMS against the truth (px)")
    b.scatter([r["bias_col_px"] for r in rows], y, label="col", marker="o")
    b.scatter([r["bias_row_px"] for r in rows], y, label="row", marker="x")
    b.axvline(0.0, color="k", lw=0.8)
    b.set_xlabel("centre bias (px)")
    b.legend()
    for r, yy in zip(rows, y):
        if r["found"] < r["visible"] or r["wrong"]:
            a.annotate(f"{r['found']}/{r['visible']}, {r['wrong']} wrong", (r["rms_px"], yy), fontsize=7)
    fig.suptitle("Detector robustness: each photographic effect alone and all together (quick preset)")
    atomic_write_bytes(path, png_bytes(fig))


def timing(repeat: int = 3) -> str:
    """Seconds per image of develop + encode on the paper preset at half resolution: the paper
    camera against every effect on (best of ``repeat``; a smooth synthetic RGB radiance)."""
    sc = resolve_scene(load_scene("paper"), resolution_scale=0.5)
    cam = sc.camera
    h, w = cam.height_px, cam.width_px
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    rgb = (0.2 + 0.1 * np.sin(20 * x) * np.cos(15 * y))[..., None].repeat(3, axis=2).astype(np.float32)
    out = []
    for name, changes in (("paper camera", {}), ("every effect", CASES[-1][3])):
        im = dataclasses.replace(cam.imaging, **changes)
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            dev = imaging.develop(
                rgb, imaging=im, lighting=sc.lighting, lens=cam.lens, sensor=cam.sensor, seed=1
            )
            imaging.encode(dev, imaging=im)
            best = min(best, time.perf_counter() - t0)
        out.append(f"| {name} | {w} × {h} | {best:.2f} |")
    return "\n".join(["| image formation | image | develop + encode (s) |", "|---|---|---|", *out]) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="quick", help="preset name or scene TOML (default quick)")
    p.add_argument(
        "--spp",
        type=int,
        default=64,
        help="samples per pixel (default 64: a power of two renders on every thread)",
    )
    p.add_argument("--scale", type=float, default=1.0, help="resolution scale (default 1)")
    p.add_argument("--csv", help="write the rows as CSV")
    p.add_argument("--plot", help="write the two-panel plot (PNG)")
    p.add_argument("--timing", action="store_true", help="also time the image formation on the paper preset")
    p.add_argument(
        "--site",
        default=str(Path(__file__).resolve().parents[1] / "docs" / "examples" / "site.toml"),
        help="scene with a [site] for the shadow rows (default docs/examples/site.toml)",
    )
    p.add_argument("--no-site", action="store_true", help="leave the site's rows out")
    p.add_argument("--only-site", action="store_true", help="only the site's rows")
    a = p.parse_args(argv)
    if a.timing:
        print(timing())
    scene = resolve_scene(load_scene(a.scene), resolution_scale=a.scale)
    t0 = time.perf_counter()
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    rows = [] if a.only_site else run(scene, spp=a.spp, say=say)
    if not a.no_site:
        site = resolve_scene(load_scene(a.site), resolution_scale=a.scale)
        rows += run(site, spp=a.spp, say=say, cases=SITE_CASES, make_scene=site_case_scene)
    print(table(rows))
    print(
        f"\n{a.scene} at scale {a.scale:g}, {a.spp} spp, {len(scene.stations)} stations; {time.perf_counter() - t0:.0f} s"
    )
    if a.csv:
        import io

        from facadebench.scenes.io import atomic_write_text

        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
        atomic_write_text(a.csv, buf.getvalue())
    if a.plot:
        plot(rows, a.plot)
    wrong = sum(r["wrong"] for r in rows)
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
