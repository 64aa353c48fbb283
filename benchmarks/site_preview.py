"""The preview of the example site, ``docs/figures/site_preview.png``: station ST3 of
``docs/examples/site.toml`` at 0.4 resolution (480 x 320 px), 64 spp, in colour (the film's
linear RGB, exposed so that the 99.5th percentile is white, sRGB-encoded, 8 bits).

``.venv/bin/python benchmarks/site_preview.py [--out docs/figures/site_preview.png]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "docs" / "figures" / "site_preview.png"))
    a = p.parse_args(argv)
    import cv2

    from facadebench.render import build
    from facadebench.scenes.io import atomic_write_bytes
    from facadebench.scenes.scene import load_scene

    scene = load_scene(str(ROOT / "docs" / "examples" / "site.toml"))
    build.ensure_variant()
    import mitsuba as mi

    d = build.mitsuba_scene_dict(scene, "ST3", spp=64, resolution_scale=0.4)
    rgb = np.array(mi.render(mi.load_dict(d), spp=64, seed=1), dtype=np.float64)[..., :3]
    rgb = rgb / np.percentile(rgb.mean(axis=2), 99.5)
    srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.clip(rgb, 0, None) ** (1 / 2.4) - 0.055)
    img = (np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]  # BGR for OpenCV
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    atomic_write_bytes(a.out, buf.tobytes())
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
