"""The paper study: 25 station pairs x 4 control cases x with and without APs.

:func:`run_paper_study` renders the scene's stations once (``DIR/imageset``), detects the
targets (``DIR/imageset/observations.csv``), runs every adjustment through an executor
(``DIR/adjustments/<fixed>-<other>_<case>_<ap>/``), evaluates each against the truth and
writes the tables (``DIR/tables/*.csv|md``), the plots (``DIR/figures/*.png``) and the report
(``DIR/report.md``). Every step resumes: a rerun reuses the images, the observations and
every finished adjustment.

Precision is the adjustment's a-posteriori σ at the check points (RMS over the points of Sx,
Sy, Sz and Sp = sqrt(Sx² + Sy² + Sz²), as the paper's Tables 1-3); accuracy is the true error
at the same check points (RMSE per axis and in 3-D) — what the paper could not measure.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facadebench.scenes.io import atomic_write_csv, atomic_write_json, atomic_write_text
from facadebench.scenes.scene import Scene, convergence_angle_deg, load_scene
from facadebench.study.markdown import md_table

if TYPE_CHECKING:  # the executor module is imported when the sweep starts
    from facadebench.study.executor import Executor

__all__ = [
    "StudyConfig",
    "StudyResult",
    "run_paper_study",
    "observations_current",
    "paper_jobs",
    "survey_files",
    "adjust_job",
    "aggregate_draws",
    "replicate_scene",
    "read_paper_tables",
    "METRIC_COLUMNS",
    "STUDY_COLUMNS",
    "StudyConfigError",
    "check_config",
]

#: The figures of one adjustment that several draws of the noise average
#: (:func:`aggregate_draws`): ``rmse_*`` as a root mean square, the rest as a mean.
METRIC_COLUMNS = (
    "sigma0",
    "n_check",
    "sx_m",
    "sy_m",
    "sz_m",
    "sp_m",
    "rmse_x_m",
    "rmse_y_m",
    "rmse_z_m",
    "rmse_3d_m",
    "mean_nees",
    "iterations",
)

STUDY_COLUMNS = (
    "fixed",
    "other",
    "azimuth_difference_deg",
    "convergence_deg",
    "case",
    "ap",
    "ok",
    "reason",
    *METRIC_COLUMNS,
    "replicate",
    "survey",
)


@dataclass(frozen=True)
class StudyConfig:
    """What the study runs. ``scene``: preset name or TOML path."""

    scene: str = "paper"
    resolution_scale: float = 1.0
    spp: int | None = None
    cases: tuple[str, ...] | None = None  # default: every control case of the scene
    ap_modes: tuple[str, ...] = ("none", "auto")
    min_partners: int = 3  # the paper: fixed stations with >= 3 partners (ST.1-ST.5)
    pairs: tuple[tuple[str, str], ...] | None = None  # default: the paper's rule
    workers: int | None = None
    scheduler: str | None = None
    surveys: int = 1  # control surveys per adjustment: the image set's own, then other draws
    replicates: int = 1  # independent image sets: other sampler, sensor-noise and survey seeds
    eccentricity: bool = True  # correct the centres' eccentricity from a first adjustment, adjust again

    def __post_init__(self):
        if self.surveys < 1:
            raise ValueError(f"StudyConfig.surveys must be >= 1, got {self.surveys}")
        if self.replicates < 1:
            raise ValueError(f"StudyConfig.replicates must be >= 1, got {self.replicates}")


@dataclass(frozen=True)
class StudyResult:
    folder: Path
    rows: tuple[dict, ...]
    seconds: dict = field(default_factory=dict)
    report: Path | None = None


# ------------------------------------------------------------------------------- jobs


def replicate_scene(scene: Scene, k: int) -> Scene:
    """Replicate ``k`` of the measurement: the same scene with the sampler, sensor-noise and
    survey seeds moved by ``1009 k`` (0: the scene itself).  Its image set has the same truth
    and new draws of every noise: render (Monte Carlo), sensor, survey."""
    if k == 0:
        return scene
    r = scene.render
    step = 1009 * k
    return scene.replace(
        render=dataclasses.replace(
            r, seed=r.seed + step, noise_seed=r.noise_seed + step, survey_seed=r.survey_seed + step
        )
    )


def survey_files(scene: Scene, out: Path, n: int) -> list[Path | None]:
    """The control-points file of each survey realisation: None (the image set's own) for 0,
    ``out/surveys/control_points_r{k}.csv`` (written here, the study simulating the surveyor
    again: truth plus another draw of the noise) for k = 1 .. n − 1."""
    from facadebench.formats.control_points import write_control_points
    from facadebench.render.truth_files import survey_control_points

    files: list[Path | None] = [None]
    for k in range(1, n):
        path = out / "surveys" / f"control_points_r{k}.csv"
        write_control_points(path, survey_control_points(scene, realization=k))
        files.append(path)
    return files


def paper_jobs(
    scene: Scene, imageset: Path, out: Path, config: StudyConfig, surveys: list[Path | None] | None = None
) -> list[dict]:
    """One picklable job (a dict) per (pair, control case, AP mode, survey realisation);
    ``surveys``: the control-points file per realisation (:func:`survey_files`; default the
    image set's own only).  Every path in a job is absolute: a Dask worker runs in another
    working directory (and on another machine: it needs the same file system, at the same
    paths, and the same facadebench install)."""
    from facadebench.study.summary import station_pairs

    imageset, out = Path(imageset).resolve(), Path(out).resolve()
    surveys = [None if cp is None else Path(cp).resolve() for cp in (surveys or [None])]

    pairs = config.pairs or tuple(station_pairs(scene, min_partners=config.min_partners))
    cases = config.cases or tuple(c.name for c in scene.control_cases)
    jobs = []
    for a, b in pairs:
        conv = convergence_angle_deg(scene.orientation(a), scene.orientation(b))
        daz = abs(scene.station(a).azimuth_deg - scene.station(b).azimuth_deg)
        for case in cases:
            for ap in config.ap_modes:
                for k, cp in enumerate(surveys):
                    jobs.append(
                        {
                            "imageset": str(imageset),
                            "out": str(out / (f"{a}-{b}_{case}_{ap}" + (f"_r{k}" if k else ""))),
                            "fixed": a,
                            "other": b,
                            "case": case,
                            "ap": ap,
                            "survey": k,
                            "control_points": str(cp) if cp is not None else None,
                            "azimuth_difference_deg": round(daz, 6),
                            "convergence_deg": conv,
                            "eccentricity": config.eccentricity,
                        }
                    )
    return jobs


def _current(out: Path, job: dict) -> bool:
    """An earlier result in ``out`` made from the very input files there are now (their SHA-256
    recorded in ``adjustment.json``): e.g. not one from before the control survey changed."""
    from facadebench.adjust.io import input_hashes

    try:
        meta = json.loads((out / "adjustment.json").read_text())
        recorded = meta["inputs"]["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    cp = job.get("control_points") or str(Path(job["imageset"]) / "survey" / "control_points.csv")
    if meta["inputs"].get("control_points") != cp:
        return False
    # a result with the other eccentricity treatment is no result of this job
    if bool(meta.get("eccentricity", {}).get("applied", False)) != bool(job.get("eccentricity", False)):
        return False
    return recorded == input_hashes(job["imageset"], control=job["case"], control_points=cp)


def _recorded_failure(out: Path) -> str | None:
    """The reason of a failed adjustment recorded in ``out/adjustment.json`` (None when it
    succeeded)."""
    try:
        meta = json.loads((out / "adjustment.json").read_text())
    except (OSError, ValueError):
        return None
    if meta.get("ok") is False:
        return f"adjustment failed: {meta.get('reason')}"
    return None


class StudyConfigError(ValueError):
    """A study configuration that cannot run (an unknown control case or AP mode): one line."""


def check_config(config: StudyConfig, scene: Scene) -> None:
    """Refuse, before the sweep starts, control cases the scene lacks and AP modes its camera's
    lens model does not know (:class:`StudyConfigError`, one line naming the value and the
    choices)."""
    from facadebench.adjust.problem import ap_sigma

    known = [c.name for c in scene.control_cases]
    for case in config.cases or ():
        if case not in known:
            raise StudyConfigError(
                f"{config.scene}: control case {case!r} is not in the scene; cases are {', '.join(known)}"
            )
    if not config.ap_modes:
        raise StudyConfigError("ap modes: give at least one (e.g. none,auto)")
    # the prior the adjustments start from is of the same lens model; every body's (a scene of
    # several camera bodies: each mode applies to every body)
    for cid, cam in scene.cameras.items():
        for mode in config.ap_modes:
            try:
                ap_sigma(cam.lens, mode)
            except ValueError as e:
                body = f" (camera body {cid!r})" if len(scene.cameras) > 1 else ""
                raise StudyConfigError(f"ap mode {mode!r}{body}: {e}") from None


def _missing_on_worker(job: dict) -> str:
    """Why this process cannot run ``job`` ("" when it can): its image set is not here."""
    if Path(job["imageset"], "observations.csv").is_file():
        return ""
    import socket

    return (
        f"{job['imageset']}: not found on worker {socket.gethostname()}; a Dask worker needs the "
        "study folder on the same file system at the same path (and the same facadebench install)"
    )


def adjust_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run (or reuse) one adjustment and evaluate it; never raises for an expected failure."""
    from facadebench.adjust.io import AdjustError, run_adjustment
    from facadebench.adjust.solver import SolverOptions
    from facadebench.study.evaluate import evaluate_points, read_points_csv, read_truth_targets

    row = {k: job[k] for k in ("fixed", "other", "azimuth_difference_deg", "convergence_deg", "case", "ap")}
    row["survey"] = job.get("survey", 0)
    row["replicate"] = job.get("replicate", 0)
    out = Path(job["out"])
    missing = _missing_on_worker(job)
    if missing:
        return {**row, "ok": False, "reason": missing}
    failed = _recorded_failure(out) if _current(out, job) else None
    if failed is not None:
        return {**row, "ok": False, "reason": failed}
    if not _current(out, job):
        for name in ("adjustment.json", "points.csv", "residuals.csv", "report.md"):
            (out / name).unlink(missing_ok=True)  # a result of other inputs is no result
        try:
            # a point the detector found in one image only is dropped (with a warning in the
            # report), not a failure: a two-image network has nothing else to offer it
            run_adjustment(
                job["imageset"],
                images=[job["fixed"], job["other"]],
                control=job["case"],
                control_points=job.get("control_points"),
                ap=job["ap"],
                out=out,
                options=SolverOptions(weak="drop"),
                eccentricity=job.get("eccentricity", False),
            )
        except AdjustError as e:
            return {**row, "ok": False, "reason": str(e)}
    meta = json.loads((out / "adjustment.json").read_text())
    ev = evaluate_points(read_points_csv(out / "points.csv"), read_truth_targets(job["imageset"]))
    return {
        **row,
        "ok": True,
        "reason": "",
        "sigma0": meta.get("sigma0"),
        "n_check": ev.n_check,
        "sx_m": ev.mean_sigma_m[0],
        "sy_m": ev.mean_sigma_m[1],
        "sz_m": ev.mean_sigma_m[2],
        "sp_m": ev.mean_sp_m,
        "rmse_x_m": ev.rmse_m[0],
        "rmse_y_m": ev.rmse_m[1],
        "rmse_z_m": ev.rmse_m[2],
        "rmse_3d_m": ev.rmse_3d_m,
        "mean_nees": ev.mean_nees,
        "iterations": meta.get("iterations"),
    }


def aggregate_draws(rows: list[dict]) -> list[dict]:
    """One row per (pair, case, AP mode) from the rows of several draws of the noise
    (replicates of the whole measurement and/or other control surveys).

    Precision (σ), σ0, NEES and iterations: the mean; accuracy (``rmse_*``): the root mean
    square (the RMSE over the check points of every draw); ``ok`` only when every draw is.
    Each metric's per-draw values are kept as ``<metric>_draws`` (for standard errors across
    draws); ``draws``: their number.  A row of one draw comes back unchanged but for those
    additions.
    """
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["fixed"], r["other"], r["case"], r["ap"]), []).append(r)
    out = []
    for group in groups.values():
        first = dict(group[0])
        ok = [r for r in group if r.get("ok")]
        first["ok"] = len(ok) == len(group)
        if not first["ok"]:
            first["reason"] = next(r.get("reason", "") for r in group if not r.get("ok"))
        first["draws"] = len(group)
        first.pop("survey", None)
        first.pop("replicate", None)
        for m in METRIC_COLUMNS:
            vals = [float(r[m]) for r in ok if r.get(m) is not None and math.isfinite(float(r[m]))]
            first[f"{m}_draws"] = vals
            if not vals:
                first[m] = None
            elif m.startswith("rmse"):
                first[m] = float(np.sqrt(np.mean(np.square(vals))))
            else:
                first[m] = float(np.mean(vals))
        out.append(first)
    return out


# ------------------------------------------------------------------------------- paper data


def read_paper_tables() -> dict[str, list[dict]]:
    """The paper's Tables 1-3 as shipped package data (units 10⁻⁴ m)."""
    out = {}
    for name in ("table1_sp", "table2_mean_position_error", "table3_sxyz_ap_case1"):
        text = (resources.files("facadebench.study.data") / f"{name}.csv").read_text()
        out[name] = list(csv.DictReader(text.splitlines()))
    return out


# ------------------------------------------------------------------------------- tables


def _key(r):
    return (r["fixed"], int(round(float(r["azimuth_difference_deg"]))))


def _index(rows):
    return {(_key(r), r["case"], r["ap"]): r for r in rows}


def _v(r, k, scale=1e4):
    if r is None or not r.get("ok") or r.get(k) is None:
        return None
    return float(r[k]) * scale


def _fmt(v, nd=3):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def build_tables(
    rows: list[dict], cases: Sequence[str], ap_modes: Sequence[str]
) -> dict[str, tuple[list[str], list[list]]]:
    """Tables like the paper's, in 10⁻⁴ m: name -> (header, rows)."""
    paper = read_paper_tables()
    p1 = {(r["fixed_station"].replace(".", ""), int(r["convergence_deg"])): r for r in paper["table1_sp"]}
    p3 = {
        (r["fixed_station"].replace(".", ""), int(r["convergence_deg"])): r
        for r in paper["table3_sxyz_ap_case1"]
    }
    idx = _index(rows)
    keys = sorted({_key(r) for r in rows}, key=lambda k: (k[0], k[1]))
    conv = {_key(r): float(r["convergence_deg"]) for r in rows}
    tables = {}
    ap_label = {"none": "noap", "brown": "ap", "auto": "ap"}
    for metric, title in (("sp_m", "table1_precision_sp"), ("rmse_3d_m", "table1_accuracy_rmse")):
        header = ["fixed", "Δazimuth", "convergence"]
        for ap in ap_modes:
            for c in cases:
                header += [f"{ap_label.get(ap, ap)}_{c}", f"paper_Sp_{ap_label.get(ap, ap)}_{c}"]
        out = []
        for k in keys:
            line = [k[0], k[1], _fmt(conv[k], 1)]
            for ap in ap_modes:
                for c in cases:
                    line.append(_fmt(_v(idx.get((k, c, ap)), metric)))
                    pv = p1.get(k, {}).get(f"{ap_label.get(ap, ap)}_{c}")
                    line.append(_fmt(float(pv)) if pv else "—")
            out.append(line)
        tables[title] = (header, out)
    # Table 2: case 1, mean over the fixed stations per azimuth difference
    t2p = {int(r["convergence_deg"]): r for r in paper["table2_mean_position_error"]}
    header = ["Δazimuth", "n pairs"]
    for ap in ap_modes:
        header += [
            f"sp_{ap_label.get(ap, ap)}",
            f"rmse_{ap_label.get(ap, ap)}",
            f"paper_Sp_{ap_label.get(ap, ap)}",
        ]
    out = []
    for d in sorted({k[1] for k in keys}):
        line = [d]
        n = 0
        for ap in ap_modes:
            rs = [idx.get((k, cases[0], ap)) for k in keys if k[1] == d]
            sp = [v for v in (_v(r, "sp_m") for r in rs) if v is not None]
            rm = [v for v in (_v(r, "rmse_3d_m") for r in rs) if v is not None]
            n = max(n, len(sp))
            pv = t2p.get(d, {}).get(f"{ap_label.get(ap, ap)}_case1")
            line += [
                _fmt(float(np.mean(sp)) if sp else None),
                _fmt(float(np.mean(rm)) if rm else None),
                _fmt(float(pv)) if pv else "—",
            ]
        out.append([line[0], n] + line[1:])
    tables["table2_case1_mean"] = (header, out)
    # Table 3: Sx, Sy, Sz case 1 with APs (precision), the true RMSE beside, paper beside
    ap = "brown" if "brown" in ap_modes else ap_modes[-1]
    header = [
        "fixed",
        "Δazimuth",
        "sx",
        "sy",
        "sz",
        "rmse_x",
        "rmse_y",
        "rmse_z",
        "paper_Sx",
        "paper_Sy",
        "paper_Sz",
    ]
    out = []
    for k in keys:
        r = idx.get((k, cases[0], ap))
        pr = p3.get(k, {})
        out.append(
            [k[0], k[1]]
            + [_fmt(_v(r, m)) for m in ("sx_m", "sy_m", "sz_m", "rmse_x_m", "rmse_y_m", "rmse_z_m")]
            + [_fmt(float(pr[c])) if c in pr else "—" for c in ("sx", "sy", "sz")]
        )
    tables["table3_sxyz_case1_ap"] = (header, out)
    return tables


def write_tables(tables: dict[str, tuple[list[str], list[list]]], folder: Path) -> None:
    for name, (header, rows) in tables.items():
        atomic_write_csv(folder / f"{name}.csv", header, rows)
        atomic_write_text(folder / f"{name}.md", md_table(header, rows))


# ------------------------------------------------------------------------------- the run


def observations_current(imageset: Path) -> bool:
    """Whether ``imageset/observations.csv`` was detected in every image of the set as its
    ``manifest.json`` has them now (the observations' inputs record): else the study detects
    again, and the adjustments of the new observations follow (:func:`adjust_job`)."""
    from facadebench.formats import FormatError
    from facadebench.formats.manifest import check_observation_inputs, read_manifest, read_observation_inputs

    obs = Path(imageset) / "observations.csv"
    try:
        record = read_observation_inputs(obs)
        if record is None:
            return False
        manifest = read_manifest(imageset)
        if set(record.images) != set(manifest.images):
            return False
        return not check_observation_inputs(obs, manifest=manifest)
    except FormatError:
        return False


def run_paper_study(
    config: StudyConfig,
    out_dir: str | os.PathLike,
    *,
    progress: bool = True,
    executor: Executor | None = None,
    reference: str | os.PathLike | None = None,
) -> StudyResult:
    """Render, detect, adjust, evaluate, tabulate, plot and report (module docstring).
    ``reference``: a recorded study folder (e.g. a full-resolution run) whose mean figures the
    report shows beside this run's."""
    from facadebench.detect.observations import detect_folder
    from facadebench.render.imageset import render_image_set
    from facadebench.study.executor import DaskExecutor, make_executor
    from facadebench.study.report import write_report

    # absolute: the jobs' paths must name the same files on every worker (a Dask worker runs
    # in another folder)
    out = Path(out_dir).absolute()
    scene = load_scene(config.scene)
    check_config(config, scene)
    own = executor is None
    ex = executor or make_executor(scheduler=config.scheduler, workers=config.workers)
    # a cluster renders too (one task per image); here the renders stay in this process, on every core
    render_ex = ex if isinstance(ex, DaskExecutor) else None
    seconds = {"render": 0.0, "detect": 0.0}
    jobs = []
    resolved = None
    for k in range(config.replicates):
        # replicate k: the whole measurement again (sampler, sensor noise, survey), same scene
        base = out if k == 0 else out / "replicates" / f"r{k}"
        imageset = base / "imageset"
        t0 = time.perf_counter()
        render_image_set(
            replicate_scene(scene, k),
            imageset,
            spp=config.spp,
            resolution_scale=config.resolution_scale,
            progress=progress,
            executor=render_ex,
            say=lambda line: print(f"facadebench: {line}", file=sys.stderr),
        )
        seconds["render"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if not observations_current(imageset):
            detect_folder(imageset, family=scene.targets.family, progress=progress)
        seconds["detect"] += time.perf_counter() - t0
        res_k = load_scene(str(imageset / "scene.toml"))
        resolved = resolved or res_k
        for job in paper_jobs(
            res_k, imageset, base / "adjustments", config, surveys=survey_files(res_k, base, config.surveys)
        ):
            jobs.append(dict(job, replicate=k))
    t0 = time.perf_counter()
    if jobs:
        from facadebench.adjust.kernels import warm_up

        warm_up()  # compiled once here (or loaded from the cache), not by every worker at once
    try:
        rows = ex.map(adjust_job, jobs, label="adjust", progress=progress)
    finally:
        if own:
            ex.close()
    seconds["adjust"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    atomic_write_csv(
        out / "results.csv",
        list(STUDY_COLUMNS),
        [[r.get(c, "") if r.get(c) is not None else "" for c in STUDY_COLUMNS] for r in rows],
    )
    cases = config.cases or tuple(c.name for c in resolved.control_cases)
    merged = aggregate_draws(rows)
    tables = build_tables(merged, cases, config.ap_modes)
    write_tables(tables, out / "tables")
    report = write_report(out, resolved, merged, tables, config=config, seconds=seconds, reference=reference)
    seconds["report"] = time.perf_counter() - t0
    atomic_write_json(
        out / "study.json",
        {
            "config": dataclasses.asdict(config),
            "seconds": seconds,
            "n_adjustments": len(rows),
            "n_failed": sum(1 for r in rows if not r["ok"]),
        },
    )
    return StudyResult(folder=out, rows=tuple(rows), seconds=seconds, report=report)
