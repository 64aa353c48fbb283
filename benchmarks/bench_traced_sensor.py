"""Speed of the traced sensor against Mitsuba's built-in ``perspective`` camera.

``.venv/bin/python benchmarks/bench_traced_sensor.py [--scene quick] [--design wide-22mm] [--width 600] [--spp 16] [--repeat 3] [--llvm-vector-width 32]``

Renders one station of a scene with the same film, sampler, integrator and scene content
through (a) the built-in ``perspective`` sensor (same pose, the horizontal field of view of the
design's EFL, no distortion), (b) the traced sensor (``facadebench_traced``) with the scene's
lens replaced by the traced ``--design`` scaled to the scene's nominal focal length at
``--f-number``, focused at the station's distance to the slope centre, and (c) the traced
sensor in an empty scene (a constant sky only), which is the sensor's own cost: the exit-pupil
gather and the trace through every surface, with next to no integrator work.
Prints the median wall time of ``mi.render`` + transfer over ``--repeat`` runs after one
warm-up render (kernel compilation excluded; the three renders interleaved), the ratio to (a) and the fraction of the traced
sensor's samples that pass the lens.  ``--llvm-vector-width``: the lanes of Dr.Jit's LLVM
kernels for every render of the run (an experiment, docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import time

import numpy as np


def _time(mi, scene_dicts, spp, repeat):
    """First and median render time of each scene; the renders interleaved (a, b, c, a, b, c,
    ...) so that the load of a shared machine falls on all of them alike."""
    scenes = [mi.load_dict(d) for d in scene_dicts]
    first, times = [], [[] for _ in scenes]
    for m in scenes:
        t0 = time.perf_counter()
        np.array(mi.render(m, spp=spp, seed=1))
        first.append(time.perf_counter() - t0)
    for k in range(repeat):
        for m, ts in zip(scenes, times, strict=True):
            t0 = time.perf_counter()
            np.array(mi.render(m, spp=spp, seed=2 + k))
            ts.append(time.perf_counter() - t0)
    return first, [statistics.median(ts) for ts in times]


def set_llvm_vector_width(width: int) -> int:
    """Set the lanes of Dr.Jit's LLVM kernels (an experiment: Dr.Jit 1.5 has no Python call for
    it, so this calls its C++ ``jit_llvm_set_target`` through ctypes, keeping the detected CPU
    and features).  Call it after the variant is set and before the first render: changing it
    after kernels have run crashes the process.  Returns the width before."""
    import ctypes
    import pathlib

    import drjit

    lib = ctypes.CDLL(str(pathlib.Path(drjit.__file__).parent / "libdrjit-core.so"))
    lib._Z21jit_llvm_vector_widthv.restype = ctypes.c_uint32
    lib._Z19jit_llvm_target_cpuv.restype = ctypes.c_char_p
    lib._Z24jit_llvm_target_featuresv.restype = ctypes.c_char_p
    before = int(lib._Z21jit_llvm_vector_widthv())
    cpu, features = lib._Z19jit_llvm_target_cpuv(), lib._Z24jit_llvm_target_featuresv()
    lib._Z19jit_llvm_set_targetPKcS0_j(
        ctypes.c_char_p(cpu), ctypes.c_char_p(features), ctypes.c_uint32(width)
    )
    if int(lib._Z21jit_llvm_vector_widthv()) != width:
        raise RuntimeError(f"--llvm-vector-width {width}: Dr.Jit kept {before} lanes; use 4, 8, 16 or 32")
    return before


def run(
    scene_name="quick",
    design="wide-22mm",
    width=600,
    spp=16,
    repeat=3,
    f_number=8.0,
    variant=None,
    llvm_vector_width=None,
):
    from facadebench.camera import TracedLens
    from facadebench.formats.prescription import read_design
    from facadebench.render import build
    from facadebench.scenes.scene import load_scene

    var = build.ensure_variant(variant)
    import mitsuba as mi

    if llvm_vector_width:
        if not var.startswith("llvm_"):
            raise ValueError(f"--llvm-vector-width: the variant {var} is not an LLVM one")
        set_llvm_vector_width(llvm_vector_width)

    scene = load_scene(scene_name)
    st = scene.stations[0]
    eo = scene.orientation(st)
    focus_m = float(
        np.linalg.norm(scene.slope.world_from_slope(0.0, 0.5 * scene.slope.slant_height_m) - eo.X0)
    )
    d = read_design(design).scaled(focal_mm=scene.camera.nominal_focal_mm).with_f_number(f_number)
    lens = TracedLens.from_settings(d, focus_distance_m=focus_m)
    traced_scene = scene.replace(camera=dataclasses.replace(scene.camera, lens=lens))
    scale = width / scene.camera.width_px
    fmt = traced_scene.camera.scaled(scale).sensor
    base = build.mitsuba_scene_dict(traced_scene, st, spp=spp, resolution_scale=scale, variant=var)
    cam = base["camera"]
    f_px = d.efl_mm / fmt.pixel_pitch_mm
    persp = dict(base)
    persp["camera"] = {
        "type": "perspective",
        "fov": math.degrees(2 * math.atan(0.5 * fmt.width_px / f_px)),
        "fov_axis": "x",
        "to_world": cam["to_world"],
        "film": cam["film"],
        "sampler": cam["sampler"],
    }
    sky = {
        "type": "scene",
        "integrator": base["integrator"],
        "camera": cam,
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
    }
    names = ("perspective (built-in)", "traced sensor", "traced sensor, sky only")
    first, med = _time(mi, (persp, base, sky), spp, repeat)
    rows = list(zip(names, first, med, strict=True))
    # the fraction of samples that pass: a sky of radiance 1 seen with weight-1 rays would be 1
    s = mi.load_dict(cam)
    rng = np.random.default_rng(0)
    n = 200_000
    u = [mi.Point2f(mi.Float(rng.random(n)), mi.Float(rng.random(n))) for _ in range(2)]
    _, w = s.sample_ray(mi.Float(0.0), mi.Float(0.5), u[0], u[1])
    passing = float((np.array(w)[0] > 0).mean())
    ref = rows[0][2]
    print(
        f"{scene_name} {st.name}: {fmt.width_px} x {fmt.height_px} px, {spp} spp, {var}, "
        f"path max_depth {scene.render.max_depth}; {design} at {d.efl_mm:.1f} mm f/{f_number:g}, "
        f"focus {focus_m:.2f} m; {passing:.0%} of the traced samples pass the lens"
        + (f"; LLVM vector width {llvm_vector_width}" if llvm_vector_width else "")
    )
    for name, first, med in rows:
        print(f"  {name:26s} first {first:6.3f} s   median {med:6.3f} s   x{med / ref:5.2f}")
    return rows, passing


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="quick")
    p.add_argument("--design", default="wide-22mm")
    p.add_argument("--width", type=int, default=600)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--f-number", type=float, default=8.0)
    p.add_argument("--variant", default=None)
    p.add_argument(
        "--llvm-vector-width",
        type=int,
        default=None,
        help="lanes of the LLVM kernels (an experiment; Dr.Jit picks 16 on AVX-512, 8 on AVX2)",
    )
    a = p.parse_args(argv)
    run(a.scene, a.design, a.width, a.spp, a.repeat, a.f_number, a.variant, a.llvm_vector_width)


if __name__ == "__main__":
    main()
