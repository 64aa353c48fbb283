"""The ring detector on the example site's photographs: lit, partly and wholly shadowed targets.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/bench_site_shadow.py [--stations ST1,ST3,ST5]
        [--spp 16] [--depths 0.0,0.4] [--cache DIR]

Renders the stations of ``docs/examples/site.toml`` at full resolution (1200 x 800) with the
sensor noise of its ``[camera.imaging]`` (seed 5), once with the example's parapet and once per
extra parapet depth of ``--depths`` (``[site.caster] depth_m``; 0.4 m puts the shadow's edge
across the top row's code rings), detects with :func:`detect.observations.detect_image`
(defaults: raw ellipse centres, no corrections) and prints, per shadow state of the truth
(``scenes.site.target_shadows``: lit / partly / shadowed), the visible targets, those found,
the wrong identities, and the centre error against the exact image points: RMS (per point,
the 2-D distance) and mean (col, row).  ``--cache DIR`` keeps the images (``.npy``) between
runs.
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np

from facadebench.detect.observations import detect_image
from facadebench.render import imaging
from facadebench.render.render import render_station
from facadebench.scenes.scene import parse_scene
from facadebench.scenes.site import target_shadows
from facadebench.scenes.truth import image_points

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "site.toml"


def _image(scene, station: str, spp: int, cache: Path | None, key: str) -> np.ndarray:
    path = cache / f"{key}_{station}_{spp}spp.npy" if cache else None
    if path is not None and path.exists():
        return np.load(path)
    r = render_station(scene, station, spp=spp)
    dn = imaging.form_image(r.image, imaging=scene.camera.imaging, lighting=scene.lighting, seed=5)
    if path is not None:
        tmp = path.with_suffix(".tmp.npy")
        np.save(tmp, dn)
        tmp.replace(path)
    return dn


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stations", default="ST1,ST3,ST5")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--depths", default="0.0,0.4", help="parapet depths (m); 0 = the example's own")
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.cache:
        args.cache.mkdir(parents=True, exist_ok=True)
    print("| parapet | station | state | visible | found | wrong | centre RMS px | mean (col, row) px |")
    print("|---|---|---|---|---|---|---|---|")
    for depth in (float(x) for x in args.depths.split(",")):
        doc = tomllib.loads(EXAMPLE.read_text())
        if depth > 0:
            doc["site"]["caster"]["depth_m"] = depth
        scene = parse_scene(doc)
        label = "example" if depth == 0 else f"{depth:g} m deep"
        sh = target_shadows(scene)
        for st in args.stations.split(","):
            dn = _image(scene, st, args.spp, args.cache, f"depth{depth:g}")
            found = {o.target_id: o for o in detect_image(dn, name=st)}
            ip = image_points(scene, st)
            vis = {int(i): (c, r) for i, c, r, v in zip(ip.target_id, ip.col_px, ip.row_px, ip.visible) if v}
            wrong = len(set(found) - set(vis))
            for state in ("lit", "partly", "shadowed"):
                ids = [
                    int(t.id)
                    for t, s in zip(scene.targets.items, sh.state)
                    if s == state and int(t.id) in vis
                ]
                if not ids:
                    continue
                hit = [i for i in ids if i in found]
                e = np.array(
                    [[found[i].col_px - vis[i][0], found[i].row_px - vis[i][1]] for i in hit]
                ).reshape(-1, 2)
                rms = float(np.sqrt((e**2).sum(axis=1).mean())) if len(e) else float("nan")
                mean = e.mean(axis=0) if len(e) else (float("nan"),) * 2
                print(
                    f"| {label} | {st} | {state} | {len(ids)} | {len(hit)} | {wrong} | {rms:.3f} | "
                    f"({mean[0]:+.3f}, {mean[1]:+.3f}) |"
                )


if __name__ == "__main__":
    main()
