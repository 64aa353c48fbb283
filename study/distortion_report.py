"""``report.md`` of the distortion study and its figures (docs/distortion.md, Report).

The matrix truth × model (verdict, check-point error), the smallest adequate model per truth,
the rule, the noise level, the failures; figures per truth: the residual vector field per image
for a good and a bad model, the projection-difference map over the sensor, and the fitted
against the true distortion curve (from each fit's ``detail.npz``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from facadebench.formats import FormatError
from facadebench.formats.arrays import read_arrays
from facadebench.scenes.io import atomic_write_text
from facadebench.study.distortion_stats import PATTERN_ALPHA, PROJ_DIFF_FRACTION
from facadebench.study.markdown import md_table

__all__ = ["write_distortion_report", "smallest_adequate"]


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def smallest_adequate(rows: list[dict]) -> dict[str, str | None]:
    """Truth -> the adequate model with the fewest free parameters (ties: the lower BIC);
    None where no model is adequate."""
    out: dict[str, str | None] = {}
    for r in rows:
        out.setdefault(r["truth_lens"], None)
    for t in out:
        ok = [r for r in rows if r["truth_lens"] == t and str(r["verdict"]) == "adequate"]
        if ok:
            out[t] = min(ok, key=lambda r: (r["n_params"], r["bic"]))["model"]
    return out


def _f(v: Any, nd: int = 3) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "—"
    if not math.isfinite(x):
        return "—"
    return f"{x:.{nd}g}" if abs(x) < 1e-3 and x != 0 else f"{x:.{nd}f}"


def _figures(out: Path, truth: str, good: dict | None, bad: dict | None, rows: list[dict]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    base = out / "truths" / _safe(truth) / "fits"
    lines: list[str] = []

    def detail(model: str):
        try:
            return read_arrays(base / _safe(model) / "detail.npz")
        except (OSError, FormatError):  # none (a failed fit), or unreadable: no figure of it
            return None

    for kind, r in (("good", good), ("bad", bad)):
        if r is None:
            continue
        d = detail(r["model"])
        if d is None:
            continue
        names = list(d["names"])
        n = len(names)
        cols = min(3, n)
        rows_ = math.ceil(n / cols)
        fig, axes = plt.subplots(rows_, cols, figsize=(4 * cols, 2.9 * rows_), squeeze=False)
        res = d["residual"]
        scale = 1.0 / max(float(np.nanpercentile(np.hypot(*res.T), 95)), 1e-6) * 0.06 * float(d["width_px"])
        for k, ax in enumerate(axes.flat):
            if k >= n:
                ax.axis("off")
                continue
            m = d["image"] == k
            p, v = d["pixel"][m], res[m]
            ax.quiver(
                p[:, 0], p[:, 1], v[:, 0] * scale, v[:, 1] * scale, angles="xy", scale_units="xy", scale=1
            )
            ax.set_xlim(0, float(d["width_px"]))
            ax.set_ylim(float(d["height_px"]), 0)
            ax.set_aspect("equal")
            ax.set_title(names[k], fontsize=8)
            ax.tick_params(labelsize=6)
        fig.suptitle(f"{truth}: residuals of {r['model']} ({kind}; arrows × {scale:.0f})", fontsize=9)
        fig.tight_layout()
        name = f"residuals_{_safe(truth)}_{kind}.png"
        fig.savefig(fig_dir / name, dpi=80)
        plt.close(fig)
        lines.append(f"![residuals of {r['model']} on {truth}](figures/{name})")

    # projection difference maps of the good and the bad model
    pair = [
        (k, r) for k, r in (("good", good), ("bad", bad)) if r is not None and detail(r["model"]) is not None
    ]
    if pair:
        fig, axes = plt.subplots(1, len(pair), figsize=(5 * len(pair), 3.2), squeeze=False)
        for ax, (kind, r) in zip(axes.flat, pair):
            d = detail(r["model"])
            g, diff = d["grid"], d["diff"]
            nc = len(np.unique(g[:, 0]))
            mag = np.hypot(*diff.T).reshape(-1, nc)
            im = ax.imshow(
                mag,
                extent=(0, float(d["width_px"]), float(d["height_px"]), 0),
                cmap="viridis",
                aspect="equal",
            )
            fig.colorbar(im, ax=ax, label="px")
            ax.set_title(f"{r['model']} − truth ({kind})", fontsize=8)
        fig.tight_layout()
        name = f"proj_diff_{_safe(truth)}.png"
        fig.savefig(fig_dir / name, dpi=80)
        plt.close(fig)
        lines.append(f"![projection difference on {truth}](figures/{name})")

    # fitted against true distortion (radial, along the sensor diagonal)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6, 5.4), sharex=True)
    drawn = False
    for r in rows:
        d = detail(r["model"])
        if d is None:
            continue
        if not drawn:
            ax.plot(d["theta_deg"], d["truth_distortion_px"], "k-", lw=2.5, label=f"truth ({truth})")
            drawn = True
        ax.plot(d["theta_deg"], d["fitted_distortion_px"], lw=1, label=r["model"])
        ax2.plot(d["theta_deg"], d["fitted_distortion_px"] - d["truth_distortion_px"], lw=1, label=r["model"])
    if drawn:
        ax.set_ylabel("radial distortion (px)")
        ax.legend(fontsize=6)
        ax2.axhline(0.0, color="k", lw=0.8)
        ax2.set_ylabel("fitted − truth (px)")
        ax2.set_xlabel("field angle along the sensor diagonal (deg)")
        fig.tight_layout()
        name = f"distortion_curve_{_safe(truth)}.png"
        fig.savefig(fig_dir / name, dpi=80)
        lines.append(f"![distortion curves on {truth}](figures/{name})")
    plt.close(fig)
    return lines


def _truth_settings(out: Path, truths: list[str]) -> list[str]:
    """The "Truth lenses" section: each truth's lens as its image set's scene.toml describes it
    (a traced truth's f-number and focus distance among its settings)."""
    from facadebench.scenes.loader import SceneError
    from facadebench.scenes.scene import load_scene

    lines = []
    for t in truths:
        path = out / "truths" / _safe(t) / "imageset" / "scene.toml"
        try:
            lens = load_scene(str(path)).camera.lens
        except (OSError, SceneError, ValueError):
            continue
        parts = []
        for table, entries in lens.scene_entries().items():
            vals = ", ".join(
                f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}"
                for k, v in (entries.items() if isinstance(entries, dict) else [(table, entries)])
            )
            parts.append(f"[{table}] {vals}")
        lines.append(f"- `{t}`: `{lens.name}` lens; " + "; ".join(parts))
    if not lines:
        return []
    head = [
        "## Truth lenses",
        "",
        "A traced truth is stopped down (f/8, or the design's fastest) and focused at the median "
        "station-to-aim distance unless its name sets otherwise (`NAME:fN:focus=D`, docs/distortion.md).",
        "",
    ]
    return head + lines + [""]


def write_distortion_report(
    out: Path,
    *,
    rows: list[dict],
    failures: list[dict],
    skipped: list[dict],
    config: Any,
    case: str,
) -> Path:
    """Write ``out/report.md`` (and ``out/figures/``); returns its path."""
    truths = list(dict.fromkeys([r["truth_lens"] for r in rows] + [f["truth_lens"] for f in failures]))
    models = list(dict.fromkeys(r["model"] for r in rows))
    by = {(r["truth_lens"], r["model"]): r for r in rows}
    sig = [float(r["sigma_px"]) for r in rows if r.get("sigma_px") is not None]
    lines = ["# Distortion-model validation study", ""]
    lines += [
        f"Scene `{config.scene}` (its stations, each also rolled by 90°, and a nearer ring at 0.6× the "
        f"distance), control case `{case}`, {config.folds}-fold cross-validation by images.",
        "",
    ]
    if sig:
        lines += [
            f"**Noise level of the images**: the detector's σ of the image points, median "
            f"{np.median(sig):.4f} px (range {min(sig):.4f}–{max(sig):.4f} px over the truths); the "
            "measured noise σ_noise per truth: the detector's σ × the σ0 of the truth's best fit (the "
            "smallest σ0 of its fits):",
            "",
        ]
        for t in truths:
            rs = [r for r in rows if r["truth_lens"] == t and r.get("noise_px") is not None]
            if rs:
                r = min(rs, key=lambda r: float(r["noise_px"]))
                nc = r.get("truth_noncentral_px")
                nc_text = (
                    f"; non-central floor {float(nc):.2g} px (`{r['truth_noncentral_model']}`, its noise-free "
                    f"σ0 {float(r['truth_noncentral_sigma0']):.2g}: σ0 explained √(1 + σ0_nc²) = "
                    f"{math.sqrt(1 + float(r['truth_noncentral_sigma0']) ** 2):.4f})"
                    if nc is not None and math.isfinite(float(nc))
                    else ""
                )
                dist = r.get("proj_diff_distance_m")
                dist_text = (
                    ""
                    if dist is None
                    else f"; working distance {float(dist):.3f} m"
                    if math.isfinite(float(dist))
                    else "; no working distance (no observed target)"
                )
                lines += [
                    f"- `{t}`: σ_px {float(r['sigma_px']):.4f} px, σ_noise {float(r['noise_px']):.4f} px "
                    f"(σ0 {float(r.get('noise_scale_fit', r['noise_scale'])):.2f} of `{r['noise_model']}`)"
                    + nc_text
                    + dist_text
                ]
        lines += [""]
    lines += _truth_settings(out, truths)
    lines += [
        "## The rule",
        "",
        f"With σ_noise the truth's measured noise (above), a model is **adequate** for a truth lens when (1) its "
        f"residuals show no systematic pattern at {PATTERN_ALPHA:g} (`pattern_p` ≥ {PATTERN_ALPHA:g}: cell means "
        "on a 6 × 4 grid over the sensor and radial/tangential means in 5 rings against zero, with standard "
        "errors from the a-priori σ scaled by the truth's measured σ0, one F test), (2) it can follow the truth lens to "
        f"within {PROJ_DIFF_FRACTION:g} σ_noise (`fit_floor_rms_px` < {PROJ_DIFF_FRACTION:g} σ_noise, the "
        "noise-free best) and (3) the fitted lens differs from the truth's over the sensor, after the implied "
        "rotation of the camera frame, by no more than the noise explains (`proj_diff_rms_px` ≤ "
        f"max({PROJ_DIFF_FRACTION:g} σ_noise, 2 × its σ predicted from the parameter covariance)), both "
        "compared at the working distance (`proj_diff_distance_m`: the median distance of the observed "
        "targets; the truth's image of each grid ray's point there, as truth/image_points.csv images it), "
        f"and (4) the truth is central at this noise (its non-central floor < {PROJ_DIFF_FRACTION:g} σ_noise: "
        "the smallest `noncentral_floor_rms_px` of its fits, each model and every orientation fitted to the "
        "network's noise-free truth image points); otherwise **inadequate**, with every failed condition as "
        "the reason (docs/distortion.md). σ_noise is the best fit's σ0 less the non-central floor's share "
        "(√(σ0² − σ0_nc²)). A model whose adjustment does not converge on the images (the stop rule, with its "
        "most correlated pair) is inadequate with that reason: the last iterate is no solution, so none of its "
        "statistics (σ0, `pattern_p`, the projection difference) is meaningful and the row leaves them empty.",
        "",
        "## Verdicts (check-point RMSE in mm)",
        "",
    ]
    header = ["truth \\ model"] + models
    table = []
    for t in truths:
        line = [t]
        for m in models:
            r = by.get((t, m))
            if r is None:
                line.append("—")
            else:
                v = "adequate" if r["verdict"] == "adequate" else "**inadequate**"
                if r.get("converged") is False:
                    v += " (does not converge)"
                line.append(f"{v}, {_f(r['check_rmse_mm'])}")
        table.append(line)
    lines += [md_table(header, table), ""]
    lines += ["## Smallest adequate model per truth", ""]
    best = smallest_adequate(rows)
    lines += [f"- `{t}`: " + (f"`{m}`" if m else "none of the candidates") for t, m in best.items()]
    lines += ["", "## Every fit", ""]
    cols = [
        "truth_lens",
        "model",
        "n_params",
        "sigma0",
        "check_rmse_mm",
        "check_nees",
        "proj_diff_rms_px",
        "fit_floor_rms_px",
        "noncentral_floor_rms_px",
        "pattern_p",
        "noise_px",
        "cv_rmse_px",
        "verdict",
    ]
    lines += [
        md_table(
            cols,
            [[_f(r.get(c)) if isinstance(r.get(c), float) else r.get(c, "—") for c in cols] for r in rows],
        ),
        "",
    ]
    reduced = [r for r in rows if r.get("ap_removals")]
    if reduced:
        lines += ["## Reduced fits", ""]
        lines += [
            "The candidate's full set was singular on these images; the parameters the singularity named "
            "were fixed at their nominal values one removal at a time (the first rule of `--ap auto`), and "
            "the row is the reduced fit's:",
            "",
        ]
        for r in reduced:
            lines += [
                f"- `{r['truth_lens']}` `{r['model']}`: "
                + "; ".join(f"{a['parameter']} fixed ({a['reason']})" for a in r["ap_removals"])
            ]
        lines += [""]
    if failures or skipped:
        lines += ["## Failures and combinations not fitted", ""]
        lines += [f"- `{f['truth_lens']}` {f.get('model') or ''}: {f['reason']}" for f in failures]
        lines += [f"- `{s['truth_lens']}` {s['model']}: not fitted ({s['reason']})" for s in skipped]
        lines += [""]
    lines += ["## Figures", ""]
    for t in truths:
        # a fit that did not converge has no figures (no solution)
        rs = [r for r in rows if r["truth_lens"] == t and math.isfinite(float(r["proj_diff_rms_px"]))]
        if not rs:
            continue
        good = [r for r in rs if r["verdict"] == "adequate"]
        good_r = min(good or rs, key=lambda r: r["proj_diff_rms_px"])
        bad_r = max(rs, key=lambda r: r["proj_diff_rms_px"])
        lines += (
            [f"### {t}", ""] + _figures(out, t, good_r, bad_r if bad_r is not good_r else None, rs) + [""]
        )
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
