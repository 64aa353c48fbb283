"""Figures and the Markdown report of the paper study: each of the paper's five conclusions
stated as reproduced or not, with the numbers that decide it, for precision (σ from the
adjustment) and for accuracy (true error at the check points).

The conclusions read the scene, not its names (docs/formats.md, "How the conclusions read
the scene"): a kind of control layout is the study's control case with that ``rule``
(``perimeter``, ``corners``); a front pair is one whose fixed station's azimuth lies less than
the scene's azimuth step (the smallest difference between two station azimuths) from 90°;
small convergence is an azimuth difference of at most two steps.  A conclusion whose kind of
case or pair the study lacks is "not applicable", with the reason.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from facadebench.formats.figures import pyplot, write_figure
from facadebench.scenes.io import atomic_write_text
from facadebench.scenes.scene import CONTROL_RULES, ControlCase, Scene
from facadebench.study.markdown import md_table

__all__ = [
    "camera_text",
    "conclusions",
    "conclusions_markdown",
    "write_figures",
    "write_report",
    "verdict_word",
    "azimuth_step_deg",
    "front_stations",
    "NOT_APPLICABLE",
    "FRONT_AZIMUTH_DEG",
    "PAPER_BEST_AZIMUTHS_DEG",
    "READING_RULES",
    "ReportConfig",
]

METRICS = (("sp_m", "precision (Sp)"), ("rmse_3d_m", "accuracy (true 3-D RMSE)"))
AXES = (
    (("sx_m", "sy_m", "sz_m", "sp_m"), "precision (Sx, Sy, Sz)"),
    (("rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m"), "accuracy (true RMSE X, Y, Z)"),
)

#: the verdict of a conclusion the study cannot test (no case or pair of the kind it needs)
NOT_APPLICABLE = "not applicable"
#: the azimuth (deg, from AB at its midpoint O) of a station straight in front of the slope
FRONT_AZIMUTH_DEG = 90.0
#: conclusion 5's station ranges, the paper's own numbers: azimuth from AB (deg)
PAPER_BEST_AZIMUTHS_DEG = ((25.0, 45.0), (75.0, 95.0))
#: small convergence (conclusion 4): azimuth difference <= this many azimuth steps ...
SMALL_STEPS = 2
#: ... plus this fraction of a step (stations placed to a fraction of a degree)
SMALL_TOLERANCE_STEPS = 0.05

#: how the conclusions read the scene, as the report states it
READING_RULES = (
    "The claims are the paper's, in its names (ST.1, case 1); under each, *In this scene* says "
    "which of this scene's cases and stations they are. The conclusions read the scene, not "
    "its names. A kind of control layout is the study's "
    "control case with that rule (the paper's case 1 = rule `perimeter`, its case 4 = rule "
    "`corners`); a conclusion needs exactly one such case. The azimuth step is the smallest "
    "difference between two station azimuths of the scene. A front pair is one whose fixed "
    f"station's azimuth lies less than one step from {FRONT_AZIMUTH_DEG:g}° (straight in front "
    "of the slope; the paper's ST.1 and ST.2); every other fixed station is from the side. "
    f"Small convergence is an azimuth difference of at most {SMALL_STEPS} steps (the paper's "
    f"10°-20° on its 10° arc; tolerance {SMALL_TOLERANCE_STEPS:g} step). Control cases are "
    "listed by rule, then count, then name. A conclusion whose case or pairs the study lacks "
    "is **not applicable**, with the reason."
)


def _ok(rows):
    return [r for r in rows if r.get("ok")]


def _mean(vals):
    vals = [float(v) for v in vals if v is not None and math.isfinite(float(v))]
    return float(np.mean(vals)) if vals else float("nan")


def _az(scene, name):
    return scene.station(name).azimuth_deg


def _by(rows, **kw):
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


def _ap_mode(rows):
    """The self-calibrating AP mode of the rows: ``brown``, else ``auto``, else the last other
    mode than ``none`` (``none`` when there is no other)."""
    modes = {r["ap"] for r in rows}
    for m in ("brown", "auto"):
        if m in modes:
            return m
    other = sorted(modes - {"none"})
    return other[-1] if other else "none"


def azimuth_step_deg(scene: Scene) -> float:
    """The scene's azimuth step (deg): the smallest difference between two distinct station
    azimuths (10° on the paper preset); NaN with fewer than two distinct azimuths."""
    az = sorted({round(s.azimuth_deg, 6) for s in scene.stations})
    steps = [b - a for a, b in zip(az, az[1:])]
    return float(min(steps)) if steps else float("nan")


def front_stations(scene: Scene) -> tuple[str, ...]:
    """The stations near the front: azimuth less than one azimuth step from
    :data:`FRONT_AZIMUTH_DEG` (ST1 at 95° and ST2 at 85° on the paper preset), by decreasing
    azimuth; none when the step is undefined (one azimuth)."""
    step = azimuth_step_deg(scene)
    if not math.isfinite(step):
        return ()
    near = [s for s in scene.stations if abs(s.azimuth_deg - FRONT_AZIMUTH_DEG) < step]
    return tuple(s.name for s in sorted(near, key=lambda s: -s.azimuth_deg))


def _case_order(scene, names):
    """The rows' control cases by rule (in :data:`CONTROL_RULES` order), count, name: an order
    that does not depend on what the user called them (a case unknown to the scene last)."""

    def key(name):
        c = _case(scene, name)
        if c is None:
            return (len(CONTROL_RULES), 0, name)
        return (CONTROL_RULES.index(c.rule), c.count or 0, name)

    return sorted(names, key=key)


def _case(scene, name) -> ControlCase | None:
    return next((c for c in scene.control_cases if c.name == name), None)


def _case_of_rule(scene, cases, rule) -> tuple[ControlCase | None, str]:
    """The one control case among ``cases`` (names) whose rule is ``rule``, or None and why."""
    found = [c for c in (_case(scene, n) for n in cases) if c is not None and c.rule == rule]
    if len(found) == 1:
        return found[0], ""
    if not found:
        return None, f"the study's control cases ({', '.join(cases)}) have none with rule {rule!r}"
    return None, (
        f"{len(found)} control cases with rule {rule!r} ({', '.join(c.name for c in found)}): "
        "the claim is about one such layout; choose one with --cases"
    )


def _named(c: ControlCase) -> str:
    return f"{c.name} ({c.description})" if c.description else c.name


def _not_applicable(c, labels, reason):
    c["verdicts"] = [(label, NOT_APPLICABLE, reason) for label in labels]
    c["reason"] = reason
    return c


def conclusions(scene: Scene, rows: list[dict]) -> list[dict]:
    """The paper's five conclusions, read in ``scene`` (module docstring), from the study's
    ``rows`` (one per pair, control case and AP mode; :func:`study.paper.aggregate_draws`).

    Each conclusion is a dict: ``n`` (1-5), ``claim`` (the paper's words, with its names: ST.1,
    case 1), ``reads`` (how it reads in this scene: which case, which stations, by their names), ``reason`` ("" or why not applicable)
    and ``verdicts``: a list of ``(label, verdict, text)`` per metric, ``verdict`` one of True,
    ``"partly"``, ``"unresolved"``, False, :data:`NOT_APPLICABLE` (:func:`verdict_word`).
    Errors in the text are in 10⁻⁴ m.  Empty when no row is ok."""
    rows = _ok(rows)
    if not rows:
        return []
    ap = _ap_mode(rows)
    cases = _case_order(scene, {r["case"] for r in rows})
    step = azimuth_step_deg(scene)
    near = set(front_stations(scene))
    mine = [r for r in rows if r["ap"] == ap]
    front = [r for r in mine if scene.station(r["fixed"]).name in near]
    side = [r for r in mine if r["fixed"] not in near]
    perim, why_perim = _case_of_rule(scene, cases, "perimeter")
    corners, why_corners = _case_of_rule(scene, cases, "corners")

    def stations(rs):
        names = {r["fixed"] for r in rs}
        return ", ".join(sorted(names, key=lambda n: (-_az(scene, n), n))) or "none"

    front_text = (
        f"front pairs: fixed {stations(front)} (azimuth less than the {step:g}° step from "
        f"{FRONT_AZIMUTH_DEG:g}°); side pairs: fixed {stations(side)}"
        if math.isfinite(step)
        else "one station azimuth: no front or side"
    )
    return [
        _conclusion_1(scene, front, cases, perim, why_perim, front_text),
        _conclusion_2(front, side, cases, corners, why_corners, front_text),
        _conclusion_3(mine, perim, why_perim),
        _conclusion_4(rows, ap, step),
        _conclusion_5(scene, mine, perim, why_perim),
    ]


def _conclusion_1(scene, front, cases, perim, why, front_text):
    c = {
        "n": 1,
        "claim": "Pairs from near the front (fixed ST.1 or ST.2): case 1 (control "
        "around the perimeter) gives the smallest object-point errors.",
        "reads": front_text + (f"; perimeter case: {_named(perim)}" if perim else ""),
        "reason": "",
        "verdicts": [],
    }
    labels = [label for _, label in METRICS]
    if perim is None:
        return _not_applicable(c, labels, why)
    if len(cases) < 2:
        return _not_applicable(c, labels, f"one control case only ({perim.name}): no layout to compare")
    if not front:
        return _not_applicable(c, labels, "no pair with a fixed station near the front")
    p = perim.name
    for m, label in METRICS:
        means = {k: _mean(r[m] for r in front if r["case"] == k) for k in cases}
        best = min(means, key=lambda k: means[k] if math.isfinite(means[k]) else np.inf)
        ok = best == p
        note = ""
        if not ok and m != "sp_m":
            # the true error is one noise realisation: is the perimeter case's excess over the
            # best case resolved? paired over the front pairs (the same images, another layout)
            t, rel, se, n, k = _paired_excess(front, m, p, best)
            over = f"paired over {n} pairs" + (
                f" and {k} draws of the noise"
                if k >= 2
                else "; one draw: the survey noise, common to all pairs, is not in this ±"
            )
            if math.isfinite(t) and t < 2.0:
                ok = "unresolved"
                note = (
                    f"; {p} exceeds {best} by {100 * rel:.0f} % ± {100 * se:.0f} % ({over}): within the noise"
                )
            elif math.isfinite(t):
                note = f"; {p} exceeds {best} by {100 * rel:.0f} % ± {100 * se:.0f} % ({over})"
        c["verdicts"].append(
            (
                label,
                ok,
                "mean over the front pairs, 10⁻⁴ m: "
                + ", ".join(f"{k} {1e4 * v:.3f}" for k, v in means.items())
                + f"; smallest: {best}"
                + note,
            )
        )
    return c


def _conclusion_2(front, side, cases, corners, why, front_text):
    c = {
        "n": 2,
        "claim": "Pairs only from the side (fixed ST.3 and beyond): the control "
        "layout matters little; case 4 (corners) is slightly better.",
        "reads": front_text + (f"; corners case: {_named(corners)}" if corners else ""),
        "reason": "",
        "verdicts": [],
    }
    labels = [label for _, label in METRICS]
    if corners is None:
        return _not_applicable(c, labels, why)
    if len(cases) < 2:
        return _not_applicable(c, labels, f"one control case only ({corners.name}): no layout to compare")
    if not side:
        return _not_applicable(c, labels, "no pair with a fixed station from the side")
    if not front:
        return _not_applicable(
            c, labels, "no pair with a fixed station near the front to compare the spread with"
        )
    for m, label in METRICS:
        ms = {k: _mean(r[m] for r in side if r["case"] == k) for k in cases}
        mf = {k: _mean(r[m] for r in front if r["case"] == k) for k in cases}
        spread_s = (max(ms.values()) - min(ms.values())) / min(ms.values())
        spread_f = (max(mf.values()) - min(mf.values())) / min(mf.values())
        best = min(ms, key=ms.get)
        ok = spread_s < spread_f and (ms.get(corners.name, np.inf) <= 1.05 * min(ms.values()))
        c["verdicts"].append(
            (
                label,
                ok,
                "side pairs, 10⁻⁴ m: "
                + ", ".join(f"{k} {1e4 * v:.3f}" for k, v in ms.items())
                + f"; spread (max-min)/min {100 * spread_s:.0f} % (front pairs {100 * spread_f:.0f} %); "
                f"smallest: {best}",
            )
        )
    return c


def _daz(r) -> int:
    return int(round(float(r["azimuth_difference_deg"])))


def _conclusion_3(mine, perim, why):
    c = {
        "n": 3,
        "claim": "Errors fall as the convergence angle grows; Sx and Sy only a little, Sz (depth) markedly.",
        "reads": f"the perimeter case {_named(perim)} with APs" if perim else "",
        "reason": "",
        "verdicts": [],
    }
    labels = [label for _, label in AXES]
    if perim is None:
        return _not_applicable(c, labels, why)
    r1 = [r for r in mine if r["case"] == perim.name]
    daz = sorted({_daz(r) for r in r1})
    if len(daz) < 3:
        return _not_applicable(
            c,
            labels,
            f"the pairs of {perim.name} span {len(daz)} azimuth difference(s); a trend needs three or more",
        )
    for axes, label in AXES:
        curves = {a: [_mean(r[a] for r in r1 if _daz(r) == d) for d in daz] for a in axes}
        ratio = {a: curves[a][0] / curves[a][-1] for a in axes}
        falls = _spearman(daz, curves[axes[3]]) < -0.5
        depth_most = ratio[axes[2]] > max(ratio[axes[0]], ratio[axes[1]])
        c["verdicts"].append(
            (
                label,
                bool(falls and depth_most),
                f"{perim.name} with APs, ratio of the error at {daz[0]}° to {daz[-1]}° "
                f"of azimuth difference: X {ratio[axes[0]]:.2f}, Y {ratio[axes[1]]:.2f}, "
                f"Z {ratio[axes[2]]:.2f}, 3-D {ratio[axes[3]]:.2f}; rank correlation "
                f"of the 3-D error with the angle {_spearman(daz, curves[axes[3]]):+.2f}",
            )
        )
    return c


def _conclusion_4(rows, ap, step):
    c = {
        "n": 4,
        "claim": "At small convergence angles (10°-20°), self-calibration (APs) "
        "improves the positional accuracy by about 47-64 %.",
        "reads": "",
        "reason": "",
        "verdicts": [],
    }
    labels = [label for _, label in METRICS]
    if not math.isfinite(step):
        return _not_applicable(c, labels, "one station azimuth: no azimuth step to scale 'small' by")
    small_deg = SMALL_STEPS * step
    c["reads"] = (
        f"small: azimuth difference ≤ {small_deg:g}° ({SMALL_STEPS} azimuth steps of {step:g}°); "
        f"APs {ap} against none"
    )
    if ap == "none" or not any(r["ap"] == "none" for r in rows):
        modes = ", ".join(sorted({r["ap"] for r in rows}))
        return _not_applicable(
            c, labels, f"the study ran one AP mode ({modes}): the claim compares with and without"
        )
    small = [
        r for r in rows if float(r["azimuth_difference_deg"]) <= small_deg + SMALL_TOLERANCE_STEPS * step
    ]
    idx = {(r["fixed"], r["other"], r["case"], r["ap"]): r for r in small}
    pairs = [(key, r) for key, r in idx.items() if key[3] == "none" and (*key[:3], ap) in idx]
    if not pairs:
        return _not_applicable(
            c, labels, f"no pair at ≤ {small_deg:g}° of azimuth difference adjusted both with and without APs"
        )
    for m, label in METRICS:
        imps = [1.0 - float(idx[(*key[:3], ap)][m]) / float(r[m]) for key, r in pairs]
        imp = float(np.median(imps))
        # reproduced: within 10 points of the paper's 47-64 %; partly: APs help, by another amount
        verdict = True if 0.37 <= imp <= 0.74 else ("partly" if imp > 0 else False)
        c["verdicts"].append(
            (
                label,
                verdict,
                f"median improvement 1 − with/without over "
                f"{len(imps)} pairs × cases at ≤ {small_deg:g}°: {100 * imp:.0f} %"
                + (
                    ""
                    if verdict is True
                    else (" (same direction, other size)" if imp > 0 else " (APs do not help here)")
                ),
            )
        )
    return c


def _conclusion_5(scene, mine, perim, why):
    (lo_a, hi_a), (lo_b, hi_b) = PAPER_BEST_AZIMUTHS_DEG
    c = {
        "n": 5,
        "claim": f"The best pairs combine a station at {lo_a:g}°-{hi_a:g}° with one at {lo_b:g}°-{hi_b:g}° "
        "from AB (convergence 30°-70°): positional error 0.30-0.47 × 10⁻⁴ m.",
        "reads": "",
        "reason": "",
        "verdicts": [],
    }
    labels = [label for _, label in METRICS]
    by_az = sorted(scene.stations, key=lambda s: (-s.azimuth_deg, s.name))  # not the file's order
    in_a = [s.name for s in by_az if lo_a <= s.azimuth_deg <= hi_a]
    in_b = [s.name for s in by_az if lo_b <= s.azimuth_deg <= hi_b]
    c["reads"] = (
        (f"the perimeter case {perim.name} with APs; " if perim else "")
        + f"stations at {lo_a:g}°-{hi_a:g}°: {', '.join(in_a) or 'none'}; "
        f"at {lo_b:g}°-{hi_b:g}°: {', '.join(in_b) or 'none'}"
    )
    if perim is None:
        return _not_applicable(c, labels, why)
    if not in_a or not in_b:
        return _not_applicable(
            c,
            labels,
            f"the scene has no station at {lo_a:g}°-{hi_a:g}° or none at {lo_b:g}°-{hi_b:g}°: "
            "no pair combines them",
        )
    r1 = [r for r in mine if r["case"] == perim.name]
    if len(r1) < 5:
        return _not_applicable(c, labels, f"{len(r1)} pair(s) of {perim.name}: the claim ranks the five best")

    def good(r):
        az = sorted((_az(scene, r["fixed"]), _az(scene, r["other"])))
        return lo_a <= az[0] <= hi_a and lo_b <= az[1] <= hi_b

    for m, label in METRICS:
        best = sorted(r1, key=lambda r: float(r[m]))[:5]
        n_good = sum(good(r) for r in best)
        c["verdicts"].append(
            (
                label,
                n_good >= 3,
                f"five best pairs ({perim.name}, APs): "
                + ", ".join(f"{r['fixed']}/{r['other']} {1e4 * float(r[m]):.3f}" for r in best)
                + f" × 10⁻⁴ m; {n_good} of 5 combine {lo_a:g}-{hi_a:g}° with {lo_b:g}-{hi_b:g}°",
            )
        )
    return c


def conclusions_markdown(concl: list[dict]) -> str:
    """The report's section "The paper's conclusions" for :func:`conclusions`' list: the
    reading rules (:data:`READING_RULES`), then per conclusion the claim, how it reads in the
    scene and one line per metric with its verdict word and numbers (or why not applicable)."""
    L = ["## The paper's conclusions\n", READING_RULES + "\n"]
    for c in concl:
        L.append(f"**{c['n']}. {c['claim']}**\n")
        if c.get("reads"):
            L.append(f"In this scene: {c['reads']}.\n")
        for label, ok, text in c["verdicts"]:
            L.append(f"- {label}: **{verdict_word(ok)}** — {text}")
        L.append("")
    return "\n".join(L)


def verdict_word(v: bool | str) -> str:
    """True -> reproduced, "partly" -> partly reproduced, "unresolved" -> not resolved (the
    difference is within the noise of one realisation), :data:`NOT_APPLICABLE` -> not
    applicable (the study has no case or pair of the kind the claim needs), False -> not
    reproduced."""
    if v == NOT_APPLICABLE:
        return NOT_APPLICABLE
    if v == "unresolved":
        return "not resolved"
    return "partly reproduced" if v == "partly" else ("reproduced" if v else "not reproduced")


def _paired_excess(rows, metric, a, b):
    """``(t, relative excess, its standard error, n pairs, n surveys)`` of ``metric`` of case
    ``a`` over case ``b``, paired by station pair.

    Rows from :func:`study.paper.aggregate_draws` carry each metric per draw of the noise
    (``<metric>_draws``: replicates of the measurement and/or control surveys).  The standard
    error adds two parts: the spread over the pairs of the per-pair difference and, with two
    or more draws, the spread over the draws of the pair-mean difference (noise common to all
    pairs of a draw, e.g. the survey).  With one draw the second part is missing and the
    standard error a lower bound."""
    by = {}
    for r in rows:
        vals = r.get(f"{metric}_draws") or ([float(r[metric])] if r.get(metric) is not None else [])
        by.setdefault((r["fixed"], r["other"]), {})[r["case"]] = [float(v) for v in vals]
    pairs = [v for v in by.values() if a in v and b in v and v[a] and v[b]]
    if len(pairs) < 3:
        return float("nan"), float("nan"), float("nan"), len(pairs), 0
    k = min(min(len(v[a]), len(v[b])) for v in pairs)
    d = np.array([[v[a][j] - v[b][j] for j in range(k)] for v in pairs])  # (pairs, surveys)
    ref = float(np.mean([np.mean(v[b][:k]) for v in pairs]))
    se2 = np.var(d.mean(axis=1), ddof=1) / len(pairs)
    if k >= 2:
        se2 += np.var(d.mean(axis=0), ddof=1) / k
    se = float(np.sqrt(se2))
    mean = float(d.mean())
    return (mean / se if se > 0 else float("inf")), mean / ref, se / ref, len(pairs), k


def _spearman(x, y) -> float:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(y)
    if ok.sum() < 3:
        return float("nan")
    rx = np.argsort(np.argsort(x[ok]))
    ry = np.argsort(np.argsort(y[ok]))
    return float(np.corrcoef(rx, ry)[0, 1])


# ------------------------------------------------------------------------------ figures


def _save(fig, path: Path) -> Path:
    return write_figure(fig, path)


def write_figures(folder: Path, scene: Scene, rows: list[dict[str, Any]]) -> dict[str, Path]:
    plt = pyplot()

    folder = Path(folder)
    good = _ok(rows)
    figs = {}
    if not good:
        return figs
    ap = _ap_mode(good)
    cases = _case_order(scene, {r["case"] for r in good})
    perim, _ = _case_of_rule(scene, cases, "perimeter")
    first_case = perim.name if perim else cases[0]  # the paper's Table 3: case 1, the perimeter
    modes = [m for m in ("none", ap) if any(r["ap"] == m for r in good)]

    def curve(rs, key):
        d = sorted({int(round(float(r["azimuth_difference_deg"]))) for r in rs})
        conv = [
            _mean(
                float(r["convergence_deg"]) for r in rs if int(round(float(r["azimuth_difference_deg"]))) == x
            )
            for x in d
        ]
        val = [_mean(r[key] for r in rs if int(round(float(r["azimuth_difference_deg"]))) == x) for x in d]
        return np.array(conv), 1e4 * np.array(val)

    # 1. Sp against convergence per control case, without / with APs
    fig, axs = plt.subplots(1, len(modes), figsize=(5.5 * len(modes), 4), sharey=True, squeeze=False)
    for ax, mode in zip(axs[0], modes):
        for k, c in enumerate(cases):
            rs = _by(good, case=c, ap=mode)
            x, y = curve(rs, "sp_m")
            ax.plot(x, y, "o-", color=f"C{k}", label=f"{c} σ (Sp)")
            x, y = curve(rs, "rmse_3d_m")
            ax.plot(x, y, "s--", color=f"C{k}", alpha=0.6, label=f"{c} true error")
        ax.set_title(f"APs: {mode}")
        ax.set_xlabel("convergence angle [deg]")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axs[0][0].set_ylabel("mean over fixed stations [10⁻⁴ m]")
    axs[0][-1].legend(fontsize=7, ncol=2)
    figs["sp_vs_convergence"] = _save(fig, folder / "sp_vs_convergence.png")
    plt.close(fig)

    # 2. Sx, Sy, Sz against convergence (the perimeter case, APs), precision and accuracy
    fig, ax = plt.subplots(figsize=(6, 4))
    rs = _by(good, case=first_case, ap=ap)
    for k, (s, e, n) in enumerate(
        (("sx_m", "rmse_x_m", "X"), ("sy_m", "rmse_y_m", "Y"), ("sz_m", "rmse_z_m", "Z"))
    ):
        x, y = curve(rs, s)
        ax.plot(x, y, "o-", color=f"C{k}", label=f"S{n.lower()} (σ)")
        x, y = curve(rs, e)
        ax.plot(x, y, "s--", color=f"C{k}", alpha=0.6, label=f"true error {n}")
    ax.set_xlabel("convergence angle [deg]")
    ax.set_ylabel("[10⁻⁴ m]")
    ax.set_yscale("log")
    ax.set_title(f"{first_case}, APs {ap}: per axis")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    figs["sxyz_vs_convergence"] = _save(fig, folder / "sxyz_vs_convergence.png")
    plt.close(fig)

    # 3. with against without APs, every pair and case
    if len(modes) == 2:
        fig, axs = plt.subplots(1, 2, figsize=(10, 4.2))
        for ax, (m, label) in zip(axs, METRICS):
            idx = {(r["fixed"], r["other"], r["case"], r["ap"]): r for r in good}
            for k, c in enumerate(cases):
                pts = [
                    (float(r[m]), float(idx[(r["fixed"], r["other"], c, ap)][m]), float(r["convergence_deg"]))
                    for r in _by(good, case=c, ap="none")
                    if (r["fixed"], r["other"], c, ap) in idx
                ]
                if pts:
                    p = 1e4 * np.array(pts)[:, :2]
                    ax.scatter(p[:, 0], p[:, 1], s=14, color=f"C{k}", label=c)
            lim = ax.get_xlim()[0], max(ax.get_xlim()[1], ax.get_ylim()[1])
            ax.plot(lim, lim, "k:", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("without APs [10⁻⁴ m]")
            ax.set_ylabel(f"with APs ({ap}) [10⁻⁴ m]")
            ax.set_title(label)
            ax.legend(fontsize=7)
        figs["ap_vs_noap"] = _save(fig, folder / "ap_vs_noap.png")
        plt.close(fig)

    # 4. map of the stations and the slope (top view), control cases on the slope
    fig = plt.figure(figsize=(11, 4.5))
    ax = fig.add_subplot(1, 2, 1)
    X = scene.target_points()
    ax.plot(X[:, 0], X[:, 2], ".", color="0.4", ms=3)
    w = scene.slope.width_m / 2
    t = math.radians(scene.slope.slope_deg)
    s = scene.slope.slant_height_m
    ax.fill([-w, w, w, -w], [0, 0, -s * math.cos(t), -s * math.cos(t)], color="0.85")
    for st in scene.stations:
        eo = scene.orientation(st)
        p = eo.X0
        a = eo.optical_axis * 3.0
        ax.plot(p[0], p[2], "^", color="C3")
        ax.annotate(
            f"{st.name} {st.azimuth_deg:.0f}°",
            (p[0], p[2]),
            fontsize=7,
            xytext=(3, 3),
            textcoords="offset points",
        )
        ax.arrow(p[0], p[2], a[0], a[2], head_width=0.2, color="C3", alpha=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("X [m] (along AB)")
    ax.set_ylabel("Z [m] (toward the cameras)")
    ax.set_title("stations (top view)")
    for k, case in enumerate(scene.control_cases[:4]):
        a2 = fig.add_subplot(2, 4, 3 + (k % 2) + 4 * (k // 2))
        xs = np.array([tg.x_m for tg in scene.targets.items])
        ss = np.array([tg.s_m for tg in scene.targets.items])
        ctrl = np.isin(scene.targets.ids, case.target_ids)
        a2.plot(xs[~ctrl], ss[~ctrl], "o", ms=3, color="0.6")
        a2.plot(xs[ctrl], ss[ctrl], "s", ms=5, color="C0")
        a2.set_title(f"{case.name}: {case.rule}", fontsize=8)
        a2.set_xticks([])
        a2.set_yticks([])
        a2.set_aspect("equal")
    figs["stations_map"] = _save(fig, folder / "stations_map.png")
    plt.close(fig)
    return figs


def residual_figure(
    adjustment_dirs: dict[str, Path], path: Path, *, width_px: int, height_px: int
) -> Path | None:
    """Image residual vectors of a few adjustments (one panel each), magnified."""
    plt = pyplot()

    from facadebench.formats.residuals import read_residuals

    items = [(k, d) for k, d in adjustment_dirs.items() if (Path(d) / "residuals.csv").is_file()]
    if not items:
        return None
    fig, axs = plt.subplots(1, len(items), figsize=(5.5 * len(items), 4), squeeze=False)
    for ax, (label, d) in zip(axs[0], items):
        res = read_residuals(Path(d) / "residuals.csv")
        q = np.stack([res.col_px, res.row_px], axis=1)
        v = np.stack([res.v_col_px, res.v_row_px], axis=1)
        rms = float(np.sqrt((v**2).sum(axis=1).mean()))
        scale = 0.05 * width_px / max(np.abs(v).max(), 1e-9)
        ax.quiver(
            q[:, 0],
            q[:, 1],
            v[:, 0] * scale,
            v[:, 1] * scale,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.004,
        )
        ax.set_xlim(0, width_px)
        ax.set_ylim(height_px, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{label}: RMS {rms:.3f} px (×{scale:.0f})", fontsize=9)
    return _save(fig, path)


# ------------------------------------------------------------------------------ report


class ReportConfig(Protocol):
    """What :func:`write_report` reads of a study's configuration (a
    :class:`study.paper.StudyConfig`; this module does not import the paper study, which imports
    it): ``resolution_scale``, and ``replicates`` and ``surveys`` where it has them (else 1)."""

    @property
    def resolution_scale(self) -> float: ...


def _adjustment_plots(out: Path, rows: list[dict[str, Any]], ap: str) -> tuple[str, list[Path]] | None:
    """The plots of :func:`facadebench.adjust.plots.write_adjustment_plots` for the first
    successful combination with APs ``ap`` (truth: the study's image set), in ``out/figures``
    named ``<pair>_<case>_<ap>_*.png``; None when there is none."""
    from facadebench.adjust.plots import write_adjustment_plots

    for r in rows:
        if not r.get("ok") or r["ap"] != ap:
            continue
        name = f"{r['fixed']}-{r['other']}_{r['case']}_{ap}"
        d = out / "adjustments" / name
        if (d / "residuals.csv").is_file():
            plotted = write_adjustment_plots(
                d, out=out / "figures", prefix=f"{name}_", truth=out / "imageset"
            )
            return name, [p.path for p in plotted.values()]
    return None


def camera_text(scene: Scene) -> tuple[str, str]:
    """The report's phrases on the camera: the images' size and what the user knows before the
    adjustment. One body: ``("images 1200 × 800 px", "the prior the user has (...)")``; several
    bodies (``[cameras.NAME]``) name each: ``("images of 2 camera bodies, cam0 (NAME) 1200 ×
    800 px and tele (NAME) 1000 × 800 px", "the prior the user has of each body (cam0: ...;
    tele: ...)")``."""
    cams = scene.cameras
    if len(cams) == 1:
        cam = scene.camera
        return (
            f"images {cam.width_px} × {cam.height_px} px",
            f"the prior the user has ({cam.prior.describe()})",
        )
    sizes = [f"{cid} ({c.name}) {c.width_px} × {c.height_px} px" for cid, c in cams.items()]
    priors = "; ".join(f"{cid}: {c.prior.describe()}" for cid, c in cams.items())
    return (
        f"images of {len(cams)} camera bodies, {', '.join(sizes[:-1])} and {sizes[-1]}",
        f"the prior the user has of each body ({priors})",
    )


def write_report(
    out: Path,
    scene: Scene,
    rows: list[dict[str, Any]],
    tables: dict[str, tuple[list[str], list[list]]],
    *,
    config: ReportConfig,
    seconds: dict[str, float],
    reference: str | os.PathLike | None = None,
) -> Path:
    """Write ``out/report.md`` (and its figures); ``reference``: a recorded study folder shown
    beside this run (:func:`facadebench.study.explain.reference_section`)."""
    from facadebench.study.explain import reference_section, why_errors_differ

    out = Path(out)
    figs = write_figures(out / "figures", scene, rows)
    ap = _ap_mode(_ok(rows)) if _ok(rows) else "brown"
    # residual vectors of the first pair and its control case, without and with APs
    first = rows[0] if rows else None
    res_fig = None
    if first is not None:
        base = f"{first['fixed']}-{first['other']}_{first['case']}"
        dirs = {f"{base} APs {m}": out / "adjustments" / f"{base}_{m}" for m in ("none", ap)}
        res_fig = residual_figure(
            dirs,
            out / "figures" / "residuals.png",
            width_px=scene.camera.width_px,
            height_px=scene.camera.height_px,
        )
    adj_plots = _adjustment_plots(out, rows, ap)
    concl = conclusions(scene, rows)
    n_fail = sum(1 for r in rows if not r.get("ok"))
    n_draws = max((int(r.get("draws", 1)) for r in rows), default=1)
    reps, surveys = getattr(config, "replicates", 1), getattr(config, "surveys", 1)
    draws = " × ".join(
        t
        for t in (
            (f"{reps} replicates of the measurement" if reps > 1 else ""),
            (f"{surveys} control surveys" if surveys > 1 else ""),
        )
        if t
    )
    images_text, prior_text = camera_text(scene)
    L = [
        f"# The paper study on `{scene.name}`\n",
        f"{len(rows) * n_draws} adjustments ({n_fail} of the {len(rows)} combinations failed): "
        f"{len({(r['fixed'], r['other']) for r in rows})} station pairs × "
        f"{len({r['case'] for r in rows})} control cases × {len({r['ap'] for r in rows})} AP modes"
        + (f" × {draws} (precision averaged, accuracy the RMS over the draws)" if n_draws > 1 else "")
        + "; "
        f"{images_text} "
        f"(resolution scale {config.resolution_scale:g}), {scene.render.spp} spp. "
        "Precision: the adjustment's a-posteriori σ at the check points (RMS of Sx, Sy, Sz, Sp). "
        "Accuracy: the true error at the same check points (RMSE). Units 10⁻⁴ m unless stated.\n",
        f"Without APs the interior orientation is {prior_text}; with APs it is self-calibrated from there.\n",
        conclusions_markdown(concl),
        why_errors_differ(scene, tables, resolution_scale=config.resolution_scale),
    ]
    if reference is not None:
        L.append(reference_section(reference, scene, rows))
    L.append("## Figures\n")
    for name, p in figs.items():
        L.append(f"![{name}](figures/{p.name})\n")
    if res_fig is not None:
        L.append("![residuals](figures/residuals.png)\n")
    if adj_plots:
        L.append(
            f"### One adjustment in detail: {adj_plots[0]}\n\nIts residual vectors, error ellipses with "
            "the true errors, w-test histogram and its distortion against the true lens.\n"
        )
        L += [f"![{p.stem}](figures/{p.name})\n" for p in adj_plots[1]]
    L.append("## Tables\n")
    L.append(
        "Our columns: precision (`sp_*`, `sx`…) and true error (`rmse_*`); the paper's columns "
        "(`paper_Sp_*`, `paper_Sx`…) are the paper's precision (Sp, Sx, Sy, Sz), beside both.\n"
    )
    for name, (header, trs) in tables.items():
        L.append(f"### {name}\n")
        L.append(md_table(header, trs))
    if n_fail:
        L.append("## Failed adjustments\n")
        L.append(
            f"{n_fail} of the {len(rows)} combinations failed (an adjustment that did not converge "
            "is a failure, with its cause); they are excluded from the tables, the figures and the "
            "conclusions.\n"
        )
        for r in rows:
            if not r.get("ok"):
                L.append(f"- {r['fixed']}/{r['other']} {r['case']} APs {r['ap']}: {r['reason']}")
        L.append("")
    L.append("## Time\n")
    L += [f"- {k}: {v:.1f} s" for k, v in seconds.items()]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L) + "\n")
    return path
