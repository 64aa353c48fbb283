"""``facadebench lens``: a real lens design's figures, plots and model fits, written to a folder.

The numbers come from :func:`facadebench.camera.lens_fit.lens_report`; :func:`write_lens_report`
writes ``lens.json`` and ``lens_fit.csv`` (:mod:`facadebench.formats.lens_report`) and three
plots (``distortion.png``, ``displacement.png``, ``illumination.png``), all rendered before the
first file is written (nothing partial on an error).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from facadebench.camera.lens_fit import LensReport
from facadebench.formats.figures import png_bytes, pyplot
from facadebench.formats.lens_report import write_lens_fit, write_lens_json

__all__ = ["write_lens_report"]


def _plots(report: LensReport) -> list[tuple[str, bytes]]:

    plt = pyplot()

    files = []

    def save(fig, name):
        files.append((name, png_bytes(fig, tight=False)))

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(report.field_deg, report.distortion_percent, "o-", label="radial")
    ax.plot(report.field_deg, 0 * report.field_deg, "--", label="tangential (0: a centred lens)")
    if math.isfinite(report.corner_field_deg):
        ax.axvline(report.corner_field_deg, color="gray", lw=0.8, label="sensor corner")
    ax.set_xlabel("field angle [deg]")
    ax.set_ylabel("distortion (h - f tan θ) / (f tan θ) [%]")
    ax.set_title(f"{report.design.name}: chief-ray distortion")
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "distortion.png")

    fig, ax = plt.subplots(figsize=(6, 4.5))
    g, p = report.grid_px, report.pinhole_px
    ok = np.all(np.isfinite(p), axis=-1)
    v = g[ok] - p[ok]
    ax.quiver(p[ok, 0], p[ok, 1], v[:, 0], v[:, 1], angles="xy")
    ax.set_xlim(0, report.sensor.width_px)
    ax.set_ylim(report.sensor.height_px, 0)
    ax.set_aspect("equal")
    ax.set_title(f"displacement from the pinhole image, up to {np.max(np.hypot(*v.T)):.1f} px")
    save(fig, "displacement.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(report.field_deg, report.illumination, "o-", label="traced")
    t = np.radians(report.field_deg)
    ax.plot(report.field_deg, np.cos(t) ** 4, "--", label="cos^4")
    ax.set_xlabel("field angle [deg]")
    ax.set_ylabel("relative illumination")
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.grid(alpha=0.3)
    save(fig, "illumination.png")
    return files


def write_lens_report(report: LensReport, out_dir: str | os.PathLike) -> list[Path]:
    """Write ``lens.json``, ``lens_fit.csv``, ``distortion.png``, ``displacement.png`` and
    ``illumination.png`` into ``out_dir`` (made if missing); returns the paths."""
    from facadebench.scenes.io import atomic_write_bytes

    out = Path(out_dir)
    plots = _plots(report)  # everything rendered before the first file is written
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        write_lens_json(out / "lens.json", report.figures()),
        write_lens_fit(out / "lens_fit.csv", report.fits),
    ]
    paths += [atomic_write_bytes(out / name, data) for name, data in plots]
    return paths
