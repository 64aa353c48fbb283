"""Two sections of the study report that put its absolute numbers in context:

- :func:`why_errors_differ`: how far our precision and true error lie from the paper's figures
  and why, computed from the run's own settings (resolution against the paper camera's,
  samples per pixel, the sensor noise, the camera the paper does not name);
- :func:`reference_section`: a recorded run of the same study (e.g. at full resolution) beside
  this one (``facadebench study ... --reference DIR``).

Lengths in the text in 10⁻⁴ m, like the paper's tables.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from facadebench.formats.study_results import read_study_results
from facadebench.scenes.scene import Scene, load_scene

__all__ = ["paper_image_px", "paper_ratios", "why_errors_differ", "reference_section"]


def paper_image_px() -> tuple[int, int]:
    """The paper camera's image size ``(width, height)`` px as the ``paper`` preset models it
    (the paper gives no camera)."""
    cam = load_scene("paper").camera
    return cam.width_px, cam.height_px


def paper_ratios(tables: dict) -> dict[str, np.ndarray]:
    """Ours / the paper's, cell by cell of Table 1: ``{"precision": ..., "accuracy": ...}``
    (our Sp, resp. our true 3-D RMSE, over the paper's Sp of the same pair, case and AP mode;
    cells without both values left out)."""
    out = {}
    for key, title in (("precision", "table1_precision_sp"), ("accuracy", "table1_accuracy_rmse")):
        ratios = []
        header, rows = tables.get(title, ([], []))
        for j, name in enumerate(header):
            if not name.startswith("paper_Sp_"):
                continue
            ours = header.index(name.removeprefix("paper_Sp_"))
            for r in rows:
                try:
                    a, b = float(r[ours]), float(r[j])
                except (TypeError, ValueError):
                    continue
                if math.isfinite(a) and math.isfinite(b) and b > 0:
                    ratios.append(a / b)
        out[key] = np.asarray(ratios, float)
    return out


def why_errors_differ(scene: Scene, tables: dict, *, resolution_scale: float) -> str:
    """The report's paragraph (Markdown) on why our absolute errors differ from the paper's,
    from ``scene`` (the image set's, as rendered), the run's ``tables`` and its scale."""
    ratios = paper_ratios(tables)
    pw, ph = paper_image_px()

    def noise_of(im) -> str:
        white_e = im.white_fraction * im.full_well_e
        snr = white_e / math.sqrt(white_e + im.read_noise_e**2)
        return (
            f"sensor noise on (a white surface at {white_e:.0f} e⁻: SNR {snr:.0f}, read noise "
            f"{im.read_noise_e:g} e⁻, {im.bit_depth} bit)"
            if im.noise
            else "no sensor noise"
        )

    def spread(v):
        if v.size == 0:
            return "no cell of Table 1 to compare"
        return f"{np.median(v):.1f} × the paper's Sp (median of {v.size} cells, {v.min():.1f}–{v.max():.1f})"

    cams = scene.cameras
    if len(cams) == 1:
        w, h = scene.camera.width_px, scene.camera.height_px
        pixel_factor = pw / w  # object-space size of our pixel over the paper camera's
        noise = noise_of(scene.camera.imaging)
        resolution = (
            f"- resolution: these images are {w} × {h} px (resolution scale {resolution_scale:g}), "
            f"the paper camera's {pw} × {ph} px (as the `paper` preset models it): a pixel covers {pixel_factor:.1f} × as much of the "
            f"facade, and a centre error of the same size in pixels is {pixel_factor:.1f} × larger on "
            "the object;"
        )
    else:  # several camera bodies: each body's format and noise, named
        sizes = ", ".join(f"{cid} {c.width_px} × {c.height_px} px" for cid, c in cams.items())
        factors = ", ".join(f"{pw / c.width_px:.1f} × ({cid})" for cid, c in cams.items())
        noises = {cid: noise_of(c.imaging) for cid, c in cams.items()}
        one = len(set(noises.values())) == 1
        noise = next(iter(noises.values())) if one else "; ".join(f"{k}: {v}" for k, v in noises.items())
        resolution = (
            f"- resolution: these images are of {len(cams)} camera bodies, {sizes} (resolution scale "
            f"{resolution_scale:g}), the paper camera's {pw} × {ph} px (as the `paper` preset models it): "
            f"a pixel covers {factors} as much of the facade, and a centre "
            "error of the same size in pixels is as many times larger on the object;"
        )
    return "\n".join(
        [
            "## Why the absolute errors differ from the paper's\n",
            f"Our precision is {spread(ratios['precision'])}; our true error is "
            f"{spread(ratios['accuracy'])}. The paper's columns in the tables (`paper_Sp_*`, "
            "`paper_S*`) are its precision, the standard errors of its adjustment: it had no truth. "
            "What sets ours apart:\n",
            resolution,
            f"- samples per pixel: {scene.render.spp} spp; the rendering noise of the dot edges falls "
            "as 1/√spp, and the paper's photographs have none of it;",
            f"- image noise: {noise}, with the render's noise, sets how well a centre is measured "
            "(σ0 of the adjustment);",
            "- the paper's camera: it names neither the camera, nor the object's size, nor its image "
            "measurement precision (docs/paper.md): the preset's camera is a guess, so a factor "
            "remains that no setting here explains. Compare trends and ratios, not numbers.\n",
        ]
    )


def _means(rows: list[dict]) -> dict[tuple[str, str], tuple[float, float, int]]:
    """``(case, ap) -> (mean Sp, mean true 3-D RMSE, n)`` over the successful rows, in metres."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r.get("ok"):
            groups.setdefault((r["case"], r["ap"]), []).append(r)
    out = {}
    for k, rs in groups.items():
        sp = [float(r["sp_m"]) for r in rs if math.isfinite(float(r["sp_m"]))]
        rm = [float(r["rmse_3d_m"]) for r in rs if math.isfinite(float(r["rmse_3d_m"]))]
        out[k] = (float(np.mean(sp)) if sp else math.nan, float(np.mean(rm)) if rm else math.nan, len(rs))
    return out


def _formats(scene: Scene) -> str:
    """``"1200 × 800 px"`` (one body), ``"cam0 1200 × 800 px, tele 1000 × 800 px"`` (several)."""
    cams = scene.cameras
    if len(cams) == 1:
        return f"{scene.camera.width_px} × {scene.camera.height_px} px"
    return ", ".join(f"{cid} {c.width_px} × {c.height_px} px" for cid, c in cams.items())


def reference_section(reference: str | Path, scene: Scene, rows: list[dict]) -> str:
    """The report's section (Markdown) comparing this run's mean Sp and true 3-D RMSE per control
    case and AP mode with those of the recorded study folder ``reference`` (its ``results.csv``
    and ``imageset/scene.toml``). Raises FormatError / SceneError naming the reference's file."""
    ref = Path(reference)
    ref_rows = read_study_results(ref / "results.csv")
    ref_scene = load_scene(str(ref / "imageset" / "scene.toml"))
    ours, theirs = _means(rows), _means(ref_rows)

    def f(v):
        return "—" if not math.isfinite(v) else f"{1e4 * v:.3f}"

    head = (
        "| case | APs | Sp here | Sp reference | RMSE here | RMSE reference |\n|---|---|---:|---:|---:|---:|"
    )
    lines = [
        "## Beside a recorded reference run\n",
        f"This run: {_formats(scene)}, {scene.render.spp} spp; "
        f"the reference `{ref}`: {_formats(ref_scene)}, "
        f"{ref_scene.render.spp} spp. Means over the pairs, 10⁻⁴ m.\n",
        head,
    ]
    for key in sorted(set(ours) | set(theirs)):
        a = ours.get(key, (math.nan, math.nan, 0))
        b = theirs.get(key, (math.nan, math.nan, 0))
        lines.append(f"| {key[0]} | {key[1]} | {f(a[0])} | {f(b[0])} | {f(a[1])} | {f(b[1])} |")
    return "\n".join(lines) + "\n"
