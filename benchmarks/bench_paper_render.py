"""Time and peak memory of rendering the `paper` preset's image set, and the share of the
wall time spent outside Mitsuba's render call (scene building, truth, noise, PNG, hashes).

``.venv/bin/python benchmarks/bench_paper_render.py [--scale 1.0] [--spp 64] [--stations ST1,ST2]
[--site docs/examples/site.toml] [--site-max-depth 2] [--site-sky-rows 256,128]
[--site-indirect baked,traced] [--repeat 3]
[--depth-difference] [--effects]``

Prints one line per image and a summary; the figures go to docs/benchmarks.md. Besides the
wall-clock times, the process's CPU time of each image set (every thread; the bake, the image
formation and writing included): on cores shared with other processes it moves far less with
their load. Dr.Jit's kernel
history splits the time inside the JIT into compiling kernels (code generation and the LLVM
back end; none on a cache hit) and running them: a warm image (the kernel cached, as for the
second station of a set) pays the run only.  ``--site FILE``:
renders the plain ``paper`` preset and then the paper preset with FILE's ``[site]`` table (the
sun's angles then come from the site), in the same run, and prints the ratio of their times;
``--site-max-depth N`` renders the site scene at that path depth (default: the preset's 3);
``--site-indirect baked,traced`` renders the site once for each ``[site] indirect`` (default:
the file's; every run bakes its site afresh, as an image set does once);
``--site-sky-rows R1,R2`` renders the site once for each
resolution of the baked sky's envmap (``render.site.SKY_ROWS``; before and after in one run);
``--repeat N`` alternates them N times and takes the medians (the machines are shared);
``--effects`` renders the site scene with every effect of ``[camera.imaging]`` on too
(:data:`EFFECTS`; docs/imaging.md);
``--depth-difference`` instead renders the site at one station (``--stations``, default the
first) at path depth 2 and 3 (``--spp``, default 256; ``--scale``) and prints the relative
difference of the wall's mean radiance, lit and in shadow: what depth 3 adds (the light from the
ground, the building and the parapet onto the wall), to hold against the sensor's noise.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time


def paper_with_site(site_file: str, max_depth: int | None = None):
    """The paper preset with the ``[site]`` table of ``site_file`` (its [lighting] sun angles
    dropped: the site sets the sun)."""
    import tomllib

    from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict

    d = scene_to_dict(load_scene("paper"))
    with open(site_file, "rb") as f:
        d["site"] = tomllib.load(f)["site"]
    if "sun" in d["site"]:
        del d["lighting"]["sun_azimuth_deg"], d["lighting"]["sun_elevation_deg"]
    if max_depth is not None:
        d["render"]["max_depth"] = int(max_depth)
    return parse_scene(d, file=f"paper + [site] of {site_file}")


#: ``--effects``: every effect of the camera's photograph (docs/imaging.md) on the site scene:
#: f/4 focused at 3 m, cos^4 vignetting, 1 % chromatic aberration, colour with a Bayer mosaic,
#: auto exposure, JPEG at quality 75 (bench_robustness.py's "all together" row)
EFFECTS = {
    "f_number": 4.0,
    "focus_distance_m": 3.0,
    "imaging": {
        "vignetting": "cos4",
        "vignetting_poly": [-0.3, 0.0, 0.0],
        "chromatic_aberration": [0.01, -0.01],
        "colour": True,
        "bayer": "RGGB",
        "exposure": "auto",
        "exposure_target": 0.18,
        "output": "jpeg",
        "jpeg_quality": 75,
    },
}


def with_effects(scene):
    """``scene`` with :data:`EFFECTS` on its camera (through its TOML, so every value is checked)."""
    from facadebench.scenes.scene import parse_scene, scene_to_dict

    d = scene_to_dict(scene)
    d["camera"].update({k: v for k, v in EFFECTS.items() if k != "imaging"})
    d["camera"]["imaging"].update(EFFECTS["imaging"])
    return parse_scene(d, file=f"{scene.source} + every imaging effect")


def run(scale=1.0, spp=None, stations=None, out=None, scene=None):
    import drjit as dr

    from facadebench.render.imageset import render_image_set
    from facadebench.scenes.scene import load_scene

    scene = scene if scene is not None else load_scene("paper")
    folder = out or tempfile.mkdtemp(prefix="facadebench-bench-")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # clears it
    t0, c0 = time.perf_counter(), _cpu_s()
    res = render_image_set(scene, folder, stations=stations, spp=spp, resolution_scale=scale, progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    hist = dr.kernel_history()
    compile_s = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in hist) / 1e3
    kernels_s = sum(k.get("execution_time", 0.0) for k in hist) / 1e3
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    in_render = sum(s["render_s"] for s in res.seconds.values())
    m = res.manifest["settings"]
    print(
        f"{'paper + site' if scene.site is not None else 'paper'}: {len(res.stations)} images {m['width_px']} x {m['height_px']} px, "
        f"{m['spp']} spp, {res.variant}"
    )
    for st, s in res.seconds.items():
        print(
            f"  {st}: mi.render {s['render_s']:.2f} s, load {s['load_s']:.2f} s, "
            f"image formation + PNG {s['write_s']:.2f} s"
        )
    print(
        f"total {wall:.1f} s, inside mi.render {in_render:.1f} s, outside "
        f"{100 * (wall - in_render) / wall:.1f} %, peak RSS {peak_mib:.0f} MiB; kernels: compiling "
        f"{compile_s:.2f} s, running {kernels_s:.1f} s; CPU time {cpu:.1f} s"
    )
    return wall, in_render, peak_mib, compile_s, kernels_s, cpu


def _cpu_s() -> float:
    """The process's CPU time so far (user + system, every thread), s: on shared cores the work
    done, whatever the other processes take of the cores meanwhile."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def with_indirect(scene, indirect: str):
    """``scene`` with ``[site] indirect`` set (through its TOML)."""
    from facadebench.scenes.scene import parse_scene, scene_to_dict

    d = scene_to_dict(scene)
    d["site"]["indirect"] = indirect
    return parse_scene(d, file=f"{scene.source} + indirect = {indirect}")


def depth_difference(
    scene, station: str, *, scale: float, spp: int
) -> dict[str, dict[str, tuple[int, float]]]:
    """The site's mean luminance per region against the exact path at depth 3 (``indirect =
    "traced"``): ``{"depth 2" | "baked": {region: (pixels, mean / depth-3 mean - 1)}}`` for the
    traced path at depth 2 and for ``indirect = "baked"``, and ``{"noise": {region: (pixels,
    per-pixel Monte Carlo noise of the depth-3 image, relative)}}`` and ``"noise baked"`` (the
    same of the baked image; two seeds each). Regions: the
    wall's ``lit`` and ``shadow`` pixels (the face alone hit where the whole scene is hit;
    shadow: below half the wall's median at depth 3), ``ground``, ``surroundings``."""
    import mitsuba as mi
    import numpy as np

    from facadebench.render import build

    build.ensure_variant()
    traced = with_indirect(scene, "traced")
    d = build.mitsuba_scene_dict(traced, station, resolution_scale=scale)
    aov = {"type": "aov", "aovs": "z:depth"}
    z_all = np.array(mi.render(mi.load_dict({**d, "integrator": aov}), spp=1))[..., 0]
    masks = {}
    for key in ("slope", "ground", "surroundings"):
        alone = {k: d[k] for k in ("type", "camera", key) if k in d}
        z_one = np.array(mi.render(mi.load_dict({**alone, "integrator": aov}), spp=1))[..., 0]
        masks[key] = (z_one > 0) & (np.abs(z_all - z_one) < 0.01)
    luma = np.array([0.2126, 0.7152, 0.0722])

    def render(dd, seed=7):
        return np.array(mi.render(mi.load_dict(dd), spp=spp, seed=seed))[..., :3] @ luma

    ref = render(d)
    ref2 = render(d, seed=8)
    b = build.mitsuba_scene_dict(with_indirect(scene, "baked"), station, resolution_scale=scale)
    img = {"depth 2": render({**d, "integrator": {"type": "path", "max_depth": 2}}), "baked": render(b)}
    baked2 = render(b, seed=8)
    wall = masks["slope"]
    lit = ref > 0.5 * np.median(ref[wall])
    regions = {
        "lit": wall & lit,
        "shadow": wall & ~lit,
        "ground": masks["ground"],
        "surroundings": masks["surroundings"],
    }
    out = {}
    for name, im in img.items():
        out[name] = {
            k: (int(m.sum()), float(im[m].mean() / ref[m].mean() - 1.0) if m.any() else 0.0)
            for k, m in regions.items()
        }
    for name, (a, b2) in (("noise", (ref, ref2)), ("noise baked", (img["baked"], baked2))):
        out[name] = {
            k: (int(m.sum()), float(np.std(a[m] - b2[m]) / np.sqrt(2) / a[m].mean()) if m.any() else 0.0)
            for k, m in regions.items()
        }
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--spp", type=int, default=None)
    p.add_argument("--stations", default=None)
    p.add_argument("--site", default=None, help="also render the paper preset with this file's [site]")
    p.add_argument("--site-max-depth", type=int, default=None, help="path depth of the site scene")
    p.add_argument(
        "--site-sky-rows", default=None, help="with --site: envmap rows of the baked sky, R1,R2,..."
    )
    p.add_argument(
        "--site-indirect", default=None, help="with --site: [site] indirect of each site run, baked,traced"
    )
    p.add_argument("--repeat", type=int, default=1, help="with --site: alternate plain and site this often")
    p.add_argument(
        "--effects",
        action="store_true",
        help="with --site: every effect of [camera.imaging] on the site scene",
    )
    p.add_argument(
        "--depth-difference", action="store_true", help="with --site: depth 3 against 2 on the wall"
    )
    a = p.parse_args(argv)
    stations = a.stations.split(",") if a.stations else None
    if a.depth_difference:
        scene = paper_with_site(a.site)
        st = stations[0] if stations else scene.stations[0].name
        spp = a.spp or 256
        for what, regions in depth_difference(scene, st, scale=a.scale, spp=spp).items():
            for name, (n, rel) in regions.items():
                if what.startswith("noise"):
                    which = "baked" if what == "noise baked" else "depth 3"
                    print(
                        f"{st}, {spp} spp, scale {a.scale}: {name} ({n} px): Monte Carlo noise per pixel of "
                        f"{which} {100 * rel:.2f} %"
                    )
                else:
                    print(
                        f"{st}, {spp} spp, scale {a.scale}: {name} ({n} px): {what} / depth 3 - 1 = {100 * rel:+.2f} %"
                    )
        return 0
    if not a.site:
        run(a.scale, a.spp, stations)
        return 0
    # plain and site image sets alternately, each into a fresh folder; medians of --repeat
    from facadebench.render import site as render_site

    site_scene = paper_with_site(a.site, a.site_max_depth)
    if a.effects:
        site_scene = with_effects(site_scene)
    rows = [int(r) for r in a.site_sky_rows.split(",")] if a.site_sky_rows else [render_site.SKY_ROWS]
    modes = a.site_indirect.split(",") if a.site_indirect else [site_scene.site.indirect]
    scenes = {m: with_indirect(site_scene, m) for m in modes}
    cases = [(r, m) for r in rows for m in modes]
    default_rows = render_site.SKY_ROWS
    plain, site = [], {c: [] for c in cases}
    try:
        for _ in range(a.repeat):
            plain.append(run(a.scale, a.spp, stations))
            for r, m in cases:
                render_site.SKY_ROWS = r
                render_site._bake_cache.clear()  # every image set bakes its site (once)
                print(f"(sky envmap {r} x {2 * r}, indirect = {m})")
                site[r, m].append(run(a.scale, a.spp, stations, scene=scenes[m]))
    finally:
        render_site.SKY_ROWS = default_rows
    pw, pr, _, pc, pk, pu = (statistics.median(x[i] for x in plain) for i in range(6))
    for r, m in cases:
        sw, sr, _, sc, sk, su = (statistics.median(x[i] for x in site[r, m]) for i in range(6))
        print(
            f"site ({r}-row sky, indirect = {m}) / plain (medians of {a.repeat}, alternating): wall "
            f"{sw / pw:.2f}x, inside mi.render {sr / pr:.2f}x, running kernels {sk / pk:.2f}x (compiling: "
            f"plain {pc:.2f} s, site {sc:.2f} s); per run (mi.render): "
            + ", ".join(f"{s[1] / p[1]:.2f}" for p, s in zip(plain, site[r, m]))
            + "; per run (wall): "
            + ", ".join(f"{s[0] / p[0]:.2f}" for p, s in zip(plain, site[r, m]))
            + f"; CPU time {su / pu:.2f}x, per run "
            + ", ".join(f"{s[5] / p[5]:.2f}" for p, s in zip(plain, site[r, m]))
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
