"""The example site's adjustment statistics (issue 14): rendered, detected with the default
options and adjusted as the README runs it (``--control case1 --ap brown --eccentricity``),
σ0 lies in [0.9, 1.1] and the check points' mean NEES within its Monte-Carlo band
(:func:`tests.study.test_real_statistics.check_real_statistics`: the band and the test).

The site (``docs/examples/site.toml``) is what the σ model's first fit scenes were not: colour,
the sunsky's light and ground bounce, a parapet's shadow over the top row (5 of the 20 targets
lit by the sky only, a quarter of the contrast), mortar joints and weathering.  Before the
detector measured the light's gradient across a target and the σ model was fitted on site
scenes too (``benchmarks/fit_detector_sigma.py``, the ``site_*`` scenes), the example's σ0 was
1.25 (χ² test failed at p = 0.012); docs/benchmarks.md has the figures.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from facadebench.render.imageset import render_image_set
from facadebench.scenes.scene import load_scene
from facadebench.study.paper import replicate_scene

from .test_real_statistics import check_real_statistics

SITE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "site.toml"


@pytest.mark.slow
def test_site_example_brown_self_calibration(tmp_path):
    # two draws of the example (replicates 200 and 201, in no fit scene of the σ model) at its
    # full 1200 x 800 and 16 spp, the README's adjustment: r = 116 (58 a draw)
    scene = load_scene(str(SITE))
    folders = []
    for k in range(2):
        d = tmp_path / f"r{k}"
        render_image_set(replicate_scene(scene, 200 + k), d, spp=16, progress=False)
        folders.append(d)
    check_real_statistics(folders, control="case1", ap="brown", eccentricity=True, label="example site")
