"""The distortion-model validation study (``facadebench study distortion``, docs/distortion.md).

Which distortion model should be fitted to a lens, at the images' noise level, and what does
a wrong choice cost? For every truth lens the study renders the calibration network
(:func:`facadebench.study.distortion_network.calibration_network`) once
(``DIR/truths/<truth>/imageset``), detects the targets once, then runs one self-calibrating
adjustment per candidate model (``DIR/truths/<truth>/fits/<model>/``) through an executor
(local workers or Dask), evaluates it against the truth (check points, the lens itself over
the sensor, residual pattern, cross-validation by images: :mod:`.distortion_stats`) and writes
``DIR/results.csv`` (:data:`RESULT_COLUMNS`), ``DIR/report.md`` and its figures. A rerun
redoes only what is missing or changed (each fit records the SHA-256 of its inputs); a truth
that cannot be rendered or a fit that fails is listed with its reason and left out.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facadebench.formats import FormatError
from facadebench.formats.arrays import read_arrays, write_arrays
from facadebench.formats.distortion_results import DISTORTION_RESULT_COLUMNS
from facadebench.scenes.io import atomic_write_json
from facadebench.scenes.scene import Camera, Scene, load_scene, parse_scene, scene_to_dict

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor
    from facadebench.study.distortion_stats import GridTruth
    from facadebench.study.executor import Executor

__all__ = [
    "DistortionConfig",
    "DistortionResult",
    "DistortionConfigError",
    "CandidateModel",
    "CANDIDATE_MODELS",
    "DEFAULT_TRUTHS",
    "DEFAULT_MODELS",
    "QUICK",
    "RESULT_COLUMNS",
    "OPENCV_RATIONAL",
    "candidate",
    "model_prior",
    "covers",
    "truth_scene",
    "focus_distance_m",
    "TRUTH_F_NUMBER",
    "distortion_jobs",
    "distortion_job",
    "fit_floor_rms_px",
    "judge_rows",
    "NOT_CONVERGED",
    "NoncentralFloor",
    "noncentral_floor",
    "run_distortion_study",
]

#: the columns of results.csv, in order (docs/distortion.md; the format: formats/distortion_results.py)
RESULT_COLUMNS = tuple(c.name for c in DISTORTION_RESULT_COLUMNS)

#: the default truth lenses: the paper camera's Brown lens, an OpenCV rational lens, the
#: traced wide-angle scaled to 13.6 mm (its whole field on an APS-C sensor: the image circle
#: about 4 % beyond the corners) and double-Gauss scaled to the scene's focal length (``@scene``),
#: the traced fisheye at its own
DEFAULT_TRUTHS = ("brown", "opencv", "wide-22mm@13.6", "dgauss-50mm@scene", "fisheye-10mm")

#: the ``opencv`` truth: a rational lens (k4–k6) in normalised units, 168 px of distortion in
#: the corner of the quick sensor (1200 × 800 px behind 20 mm); fx, fy, cx, cy follow the
#: scene's camera
OPENCV_RATIONAL = {
    "k1": -0.1,
    "k2": 0.3,
    "k3": -0.2,
    "k4": 0.2,
    "k5": 0.4,
    "k6": -0.3,
    "p1": 1.0e-4,
    "p2": -2.0e-4,
}


@dataclass(frozen=True)
class CandidateModel:
    """A candidate: a registry lens model with these groups (or parameter names) free."""

    label: str
    model: str
    groups: tuple[str, ...]
    #: weak a-priori σ on some parameters (their unit): ``{"k4": 1.0, ...}``
    prior_sigma: tuple[tuple[str, float], ...] = ()


#: the rational terms start at 0, where ∂/∂k1 = −∂/∂k4 (and k2/k5, k3/k6) exactly: a weak
#: a-priori σ of 1 (normalised units; the opencv truth's are 0.2–0.4) keeps the normal
#: equations regular without holding them
RATIONAL_PRIOR = (("k4", 1.0), ("k5", 1.0), ("k6", 1.0))
#: Brown's P3, P4 scale P1, P2, which start at 0: no derivative at the start; a weak σ of
#: 1 mm⁻² / mm⁻⁴ (against |P3 r²| ≪ 1 over the sensor) keeps them determined
DECENTERING_EXT_PRIOR = (("p3_per_mm2", 1.0), ("p4_per_mm4", 1.0))


def _preset(label: str, preset: str, extra: tuple[str, ...] = (), prior=()) -> CandidateModel:
    from facadebench.camera import AP_PRESETS

    model, groups = AP_PRESETS[preset]
    return CandidateModel(label, model, tuple(groups) + extra, prior)


def _candidates() -> dict[str, CandidateModel]:
    out = [
        CandidateModel("brown-k1k2", "brown", ("c", "principal_point", "k1_per_mm2", "k2_per_mm4")),
        _preset("brown-k1k3p1p2", "brown"),
        _preset("brown-full", "brown_full", prior=DECENTERING_EXT_PRIOR),
        _preset("opencv-5", "opencv"),
        _preset("opencv-8", "opencv_full", prior=RATIONAL_PRIOR),
        _preset("opencv-12", "opencv_full", ("thin_prism",), prior=RATIONAL_PRIOR),
        _preset("opencv_fisheye", "opencv_fisheye"),
        _preset("metashape", "metashape"),
    ]
    return {c.label: c for c in out}


#: the named candidates (docs/distortion.md); any registry model name (all its groups) or
#: ``MODEL:group+group`` can be named as well
CANDIDATE_MODELS = _candidates()
DEFAULT_MODELS = tuple(CANDIDATE_MODELS)


class DistortionConfigError(ValueError):
    """A study configuration that cannot run: one line naming the value and the fix."""


def candidate(label: str) -> CandidateModel:
    """The candidate of a ``--models`` entry: a name of :data:`CANDIDATE_MODELS`, a registry
    model (every group free) or ``MODEL:group+group`` (groups or parameter names)."""
    from facadebench.camera import LENS_MODELS

    if label in CANDIDATE_MODELS:
        return CANDIDATE_MODELS[label]
    model, _, groups = label.partition(":")
    cls = LENS_MODELS.get(model)
    if cls is None or not cls.adjustable:
        raise DistortionConfigError(
            f"models: unknown model {label!r}; use one of {', '.join(CANDIDATE_MODELS)}, an adjustable "
            "registry model or MODEL:group+group"
        )
    gs = tuple(g for g in groups.split("+") if g) if groups else tuple(cls.groups)
    for g in gs:
        if g not in cls.groups and g not in cls.param_names:
            raise DistortionConfigError(
                f"models: {label!r}: {model} has no group or parameter {g!r}; groups are {', '.join(cls.groups)}"
            )
    return CandidateModel(label, model, gs)


@dataclass(frozen=True)
class DistortionConfig:
    """What the study runs: ``scene`` (preset or TOML; its stations make the network),
    ``truths`` and ``models`` (default :data:`DEFAULT_TRUTHS`, :data:`DEFAULT_MODELS`),
    ``control`` (a control case of the scene; default its first), ``folds`` of the
    cross-validation, the render's ``resolution_scale`` and ``spp``, the executor."""

    scene: str = "paper"
    truths: tuple[str, ...] = DEFAULT_TRUTHS
    models: tuple[str, ...] = DEFAULT_MODELS
    control: str | None = None
    folds: int = 4
    resolution_scale: float = 1.0
    spp: int | None = None
    eccentricity: bool = True
    workers: int | None = None
    scheduler: str | None = None
    aim_offset_fraction: tuple[float, float] = (0.0, 0.0)
    target_grid: tuple[int, int] | None = None
    traced_spp: int | None = None


#: ``--quick``: the quick scene (three stations: nine images) with a 9 x 6 target grid, each
#: view turned toward a corner of the sensor (a quarter of its half width, half of its half
#: height: study.distortion_network), 16 spp (64 for a traced truth), three folds
#: (docs/distortion.md, "K1–K2 on the traced wide-angle")
QUICK = {
    "scene": "quick",
    "spp": 16,
    "folds": 3,
    "target_grid": (9, 6),
    "aim_offset_fraction": (0.25, 0.5),
    "traced_spp": 64,
}


@dataclass(frozen=True)
class DistortionResult:
    folder: Path
    rows: tuple[dict, ...]
    failures: tuple[dict, ...]
    seconds: dict = field(default_factory=dict)
    report: Path | None = None


# ------------------------------------------------------------------------------- truths


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _with_lens_entries(scene: Scene, camera_entries: dict, *, nominal_focal_mm: float | None = None) -> Scene:
    d = scene_to_dict(scene)
    cam = d["camera"]
    for k in [k for k, v in cam.items() if isinstance(v, dict) and k not in ("imaging", "prior")]:
        del cam[k]  # the scene's own lens table ([camera.params] or [camera.NAME])
    cam.update(camera_entries)
    if nominal_focal_mm is not None:
        cam["nominal_focal_mm"] = float(nominal_focal_mm)
    return parse_scene(d, file=scene.source or scene.name)


def with_target_grid(scene: Scene, grid: tuple[int, int]) -> Scene:
    """``scene`` with its ``[targets.grid]`` of ``grid`` = (columns, rows) targets (margins and
    ids as the scene gives them); a scene of listed target points is refused
    (:class:`DistortionConfigError`)."""
    d = scene_to_dict(scene)
    if "grid" not in d["targets"]:
        raise DistortionConfigError(
            f"target_grid: scene {scene.name!r} lists its targets; give a scene with a [targets.grid] or no target_grid"
        )
    d["targets"]["grid"]["columns"], d["targets"]["grid"]["rows"] = int(grid[0]), int(grid[1])
    return parse_scene(d, file=scene.source or scene.name)


def _opencv_rational(cam: Camera, model: str) -> LensModel:
    """The ``opencv`` truth (a lens of the registry model ``model``) on the camera ``cam``'s
    sensor (:data:`OPENCV_RATIONAL`)."""
    f_px = cam.nominal_focal_mm / cam.pixel_pitch_mm
    return model_prior(model, focal_mm=cam.nominal_focal_mm, sensor=cam.sensor).replace(
        fx_px=f_px * 1.01,
        fy_px=f_px * 1.01,
        cx_px=0.504 * cam.width_px,
        cy_px=0.497 * cam.height_px,
        **OPENCV_RATIONAL,
    )


#: truths of a registry model other than "that model fitted to the paper lens": model name ->
#: ``(camera, model) -> lens``
NAMED_TRUTHS = {"opencv": _opencv_rational}


#: A traced truth named without a focal length that does not cover the sensor at its own is
#: scaled so that its image circle reaches this much beyond the sensor's farthest corner.
COVER_MARGIN = 1.03


def _covering_focal(design: str, sensor: Sensor, *, focal_mm: float | None = None) -> dict[str, float]:
    """``{"focal_mm": F}`` scaling ``design`` (a shipped name or a CSV path) so its image circle
    covers ``sensor``'s corners (centred axis) with :data:`COVER_MARGIN`; {} where the design
    at ``focal_mm`` (None: as designed) covers them as it is."""
    from facadebench.camera.lens_fit import covering_focal_mm
    from facadebench.formats.prescription import read_design

    f = covering_focal_mm(read_design(design), sensor, focal_mm=focal_mm, margin=COVER_MARGIN)
    return {} if f is None else {"focal_mm": f}


#: a traced truth's default aperture: a calibration is photographed stopped down (a design
#: that cannot reach it: its fastest f-number)
TRUTH_F_NUMBER = 8.0


def focus_distance_m(network: Scene) -> float:
    """The median distance (m) from the network's stations to their aim points (the slope
    centre where a station names none): where a traced truth is focused by default."""
    centre = network.slope.centre
    d = [
        float(np.linalg.norm((np.asarray(st.aim, float) if st.aim is not None else centre) - st.position))
        for st in network.stations
    ]
    return float(np.median(d))


def _traced_settings(network: Scene, design: str, spec: str, options: list[str]) -> dict[str, float]:
    """``f_number`` and ``focus_distance_m`` of a traced truth: :data:`TRUTH_F_NUMBER` (the
    design's fastest where it cannot reach it) and :func:`focus_distance_m`, or what the
    spec's options ``:fN`` (``:f8``, ``:f/5.6``) and ``:focus=D`` (m; ``:focus=inf``) set."""
    from facadebench.formats.prescription import read_design

    fastest = read_design(design).fastest_f_number()
    out = {
        "f_number": TRUTH_F_NUMBER if fastest <= TRUTH_F_NUMBER else float(fastest),
        "focus_distance_m": round(focus_distance_m(network), 3),
    }
    for opt in options:
        try:
            if opt.startswith("focus="):
                v = opt[len("focus=") :]
                out["focus_distance_m"] = 0.0 if v == "inf" else float(v)
                if v != "inf" and not out["focus_distance_m"] > 0:
                    raise ValueError
            elif opt.startswith("f"):
                out["f_number"] = float(opt[1:].lstrip("/"))
                if out["f_number"] < fastest * (1 - 1e-9):
                    raise DistortionConfigError(
                        f"truth {spec!r}: :{opt}: the design is no faster than f/{fastest:.3g}; use :f{fastest:.3g} or slower"
                    )
            else:
                raise ValueError
        except DistortionConfigError:
            raise
        except ValueError:
            raise DistortionConfigError(
                f"truth {spec!r}: option :{opt} is neither :fN (f-number, e.g. :f8) nor :focus=D (m, or :focus=inf)"
            ) from None
    return out


def truth_scene(network: Scene, spec: str) -> Scene:
    """The network scene with the truth lens ``spec`` as its camera's lens.

    ``brown``: the paper camera's Brown lens; ``opencv``: the rational lens
    :data:`OPENCV_RATIONAL` (fx = fy from the scene's nominal focal length, the principal
    point 0.4 % and −0.3 % of the width and height off the centre); any other adjustable
    registry model: that model fitted (every group) to the paper camera's Brown lens over
    the sensor; a shipped design name or a prescription CSV (``traced``, ``[camera.traced]``)
    at its own focal length, ``NAME@scene`` scaled to the scene's nominal focal length (either,
    where it does not cover the sensor's corners, scaled up until it does with 3 % to spare:
    :data:`COVER_MARGIN`), ``NAME@F`` scaled to F mm (refused where it does not cover).  Raises :class:`DistortionConfigError` (one line) for an unknown name."""
    from facadebench.camera import LENS_MODELS
    from facadebench.camera.optics import DESIGN_NAMES

    cam = network.camera
    sensor = cam.sensor
    base, *options = spec.split(":")
    name, _, focal = base.partition("@")
    if options and not (name in DESIGN_NAMES or name.endswith(".csv")):
        raise DistortionConfigError(
            f"truth {spec!r}: :{':'.join(options)} sets a traced truth's aperture or focus; {name} is no design"
        )
    if name in LENS_MODELS and LENS_MODELS[name].adjustable:
        paper = load_scene("paper").camera
        brown = paper.lens.for_sensor(paper.sensor, sensor)
        if name == brown.name:
            lens = brown
        elif name in NAMED_TRUTHS:
            lens = NAMED_TRUTHS[name](cam, name)
        else:
            from facadebench.camera.lens_fit import fit_model
            from facadebench.study.distortion_stats import sensor_grid

            g = sensor_grid(sensor)
            rays = brown.unproject(g, sensor=sensor)
            lens, _ = fit_model(
                name,
                tuple(LENS_MODELS[name].groups),
                pixels=g,
                rays=rays,
                sensor=sensor,
                focal_mm=cam.nominal_focal_mm,
            )
        return _with_lens_entries(network, {"lens": name, **lens.scene_entries()})
    if name in DESIGN_NAMES or name.endswith(".csv"):
        design = str(Path(name).resolve()) if name.endswith(".csv") else name
        table: dict[str, Any] = {"design": design, **_traced_settings(network, design, spec, options)}
        if focal and focal != "scene":
            try:
                table["focal_mm"] = float(focal)
            except ValueError:
                raise DistortionConfigError(
                    f"truth {spec!r}: @{focal} is no focal length; use NAME@20 or NAME@scene"
                ) from None
        else:
            if focal == "scene":
                table["focal_mm"] = cam.nominal_focal_mm
            table.update(_covering_focal(table["design"], sensor, focal_mm=table.get("focal_mm")))
        scene = _with_lens_entries(network, {"lens": "traced", "traced": table})
        # the printed focal length of a traced truth: its effective focal length
        return _with_lens_entries(
            network,
            {"lens": "traced", "traced": table},
            nominal_focal_mm=round(scene.camera.lens.focal_mm(sensor), 1),
        )
    raise DistortionConfigError(
        f"truth {spec!r}: unknown lens; use brown, opencv, another adjustable model, a shipped design "
        f"({', '.join(DESIGN_NAMES)}, optionally @F_MM or @scene) or a prescription CSV"
    )


def model_prior(model: str, *, focal_mm: float, sensor: Sensor) -> LensModel:
    """A lens of the registry model ``model`` that a user knows from the printed focal length
    alone: the model's printed prior when it is of the model, else (a model whose printed
    prior is another's, e.g. OpenCV's is Brown's) the model's required parameters fitted to
    that prior's distortion-free image (:func:`facadebench.camera.lens_fit.fit_model`)."""
    from facadebench.camera import LENS_MODELS
    from facadebench.camera.lens_fit import fit_model
    from facadebench.study.distortion_stats import sensor_grid

    cls = LENS_MODELS[model]
    prior = cls.printed_prior(focal_mm, sensor)
    if prior.name == model:
        return prior
    g = sensor_grid(sensor, columns=11)
    lens, _ = fit_model(
        model, (), pixels=g, rays=prior.unproject(g, sensor=sensor), sensor=sensor, focal_mm=focal_mm
    )
    return lens


def _corner_field_rad(lens: LensModel, sensor: Sensor) -> float:
    from facadebench.study.distortion_stats import sensor_grid

    with np.errstate(all="ignore"):
        d = lens.unproject(sensor_grid(sensor), sensor=sensor, on_failure="nan")
        a = np.arctan2(np.hypot(d[:, 0], d[:, 1]), -d[:, 2])
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else math.nan


def covers(model: str, truth: LensModel, sensor: Sensor) -> bool:
    """Whether the lens model ``model`` can image every ray the truth brings onto the sensor:
    its own field (:meth:`LensModel.max_field_rad`, the model says) reaches the truth's
    largest field angle on the sensor (a perspective model stops short of 90°: not fitted to
    a fisheye that sees beyond)."""
    own = model_prior(model, focal_mm=truth.focal_mm(sensor), sensor=sensor).max_field_rad()
    need = _corner_field_rad(truth, sensor)
    return bool(need < own - 1e-9) if math.isfinite(need) else False


# ------------------------------------------------------------------------------- jobs


#: the version of the fit's evaluation, part of every job's key: a rerun after a change of the
#: statistics or the verdict (2: the F test of the residual pattern, the measured noise, the
#: removals of a singular system; 3: a fit that does not converge is a row, inadequate; 4–6:
#: proj_diff and the floor at the working distance, the non-central floor) redoes the fits
#: instead of reusing their rows
EVALUATION_VERSION = 6


def _sha(path: Path) -> str | None:
    from facadebench.scenes.io import sha256_file

    return sha256_file(path) if path.is_file() else None


def _job_key(job: dict) -> str:
    d = Path(job["imageset"])
    parts = {k: v for k, v in job.items() if k not in ("out", "imageset")}
    parts["inputs"] = [_sha(d / n) for n in ("observations.csv", "scene.toml", "survey/control_points.csv")]
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def distortion_jobs(
    truths: list[tuple[str, Path]],
    models: list[CandidateModel],
    out: Path,
    config: DistortionConfig,
    *,
    case: str,
) -> list[dict]:
    """One picklable job per (truth, model); ``truths``: (label, image set); absolute paths
    (a Dask worker runs elsewhere)."""
    jobs = []
    for label, imageset in truths:
        for m in models:
            jobs.append(
                {
                    "truth_lens": label,
                    "model": m.label,
                    "lens_model": m.model,
                    "groups": list(m.groups),
                    "prior_sigma": dict(m.prior_sigma),
                    "imageset": str(Path(imageset).resolve()),
                    "out": str((out / "truths" / _safe(label) / "fits" / _safe(m.label)).resolve()),
                    "control": case,
                    "folds": int(config.folds),
                    "eccentricity": bool(config.eccentricity),
                    "evaluation": EVALUATION_VERSION,
                }
            )
    return jobs


def _fail(job: dict, reason: str) -> dict:
    return {"truth_lens": job["truth_lens"], "model": job["model"], "ok": False, "reason": reason}


def distortion_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run (or reuse) one (truth, model) fit and its evaluation; never raises for an expected
    failure (a result with ``ok`` False and the reason)."""
    out = Path(job["out"])
    key = _job_key(job)
    try:
        prev = json.loads((out / "row.json").read_text())
        if prev.get("key") == key:
            return prev["row"]
    except (OSError, ValueError, KeyError):
        pass
    from facadebench.adjust.io import AdjustError
    from facadebench.camera import LensInverseError
    from facadebench.study.evaluate import EvaluateError

    try:
        row = _evaluate_fit(job, out)
    except AdjustError as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        cause = _failure_cause(out / "adjustment")
        if str(cause.get("stop_rule", "")).startswith("did not converge"):
            # a model whose adjustment does not converge on these images is a result: a row of
            # the matrix, inadequate with that reason (docs/distortion.md, "The verdict rule")
            row = _not_converged_row(job, reason)
        else:
            row = _fail(job, reason)
    except (LensInverseError, EvaluateError, ValueError, np.linalg.LinAlgError) as e:
        # an expected failure of one fit is a result with its reason (one line)
        row = _fail(job, str(e).splitlines()[0] if str(e) else type(e).__name__)
    atomic_write_json(out / "row.json", {"key": key, "row": row})
    return row


#: the verdict of a fit whose adjustment does not converge (docs/distortion.md): its reason follows
NOT_CONVERGED = "inadequate: no convergence"


def _not_converged_row(job: dict, reason: str) -> dict:
    """The row of a (truth, model) whose adjustment does not converge (the stop rule of
    ``adjust``, its reason naming the most correlated pair): ``n_params`` the candidate's free
    set, ``n_images`` and ``n_observations`` the image points given to the adjustment,
    ``fit_floor_rms_px`` (noise-free, no adjustment needed), every other statistic NaN (none
    of the last iterate's — σ0, ``pattern_p``, the projection difference — is a solution's:
    not meaningful), the verdict :data:`NOT_CONVERGED` with the reason."""
    from facadebench.formats.observations import read_observations

    imageset = Path(job["imageset"])
    scene = load_scene(str(imageset / "scene.toml"))
    lens = model_prior(job["lens_model"], focal_mm=scene.camera.nominal_focal_mm, sensor=scene.camera.sensor)
    names = _free_names(lens, job["groups"])
    obs = read_observations(imageset / "observations.csv")
    why = reason.removeprefix("adjustment failed: ")
    row: dict[str, Any] = {c: math.nan for c in RESULT_COLUMNS}
    row.update(
        truth_lens=job["truth_lens"],
        model=job["model"],
        ok=True,
        converged=False,
        reason=reason,
        n_params=len(names),
        n_images=len(set(obs.image)),
        n_observations=len(obs.image),
        insignificant_params="—",
        # the noise-free floor needs no adjustment: whether the model could follow the truth at all
        fit_floor_rms_px=_floor_on_sensor(job["lens_model"], tuple(names), scene),
        verdict=f"{NOT_CONVERGED} ({why}; the last iterate's statistics are not a solution's)",
        ap_removals=[],
    )
    return row


def _free_names(lens: LensModel, groups: Iterable[str]) -> list[str]:
    """The parameter names of ``groups`` (group or parameter names of ``lens``'s model), each
    once, in the order given."""
    names: list[str] = []
    for g in groups:
        names += [n for n in (lens.groups[g] if g in lens.groups else (g,)) if n not in names]
    return names


def _floor_on_sensor(model: str, names: tuple[str, ...], scene: Scene) -> float:
    """:func:`fit_floor_rms_px` of ``model`` with ``names`` free against the scene's lens on the
    sensor grid of the projection difference (:func:`~.distortion_stats.sensor_grid`)."""
    from facadebench.study.distortion_stats import sensor_grid

    truth, sensor = scene.camera.lens, scene.camera.sensor
    g = sensor_grid(sensor)
    rays = truth.unproject(g, sensor=sensor, on_failure="nan")
    ok = np.all(np.isfinite(rays), axis=1)
    return fit_floor_rms_px(
        model, names, pixels=g[ok], rays=rays[ok], sensor=sensor, focal_mm=scene.camera.nominal_focal_mm
    )


def _start_camera(job: dict, imageset: Path, truth_scene_: Scene, out: Path) -> Path:
    """The candidate's start: its printed prior of the image set's nominal focal length."""
    from facadebench.formats.cameras import camera_entry, write_camera_file

    cam = truth_scene_.camera
    lens = model_prior(job["lens_model"], focal_mm=cam.nominal_focal_mm, sensor=cam.sensor)
    doc = camera_entry(
        name=f"{job['model']} (printed prior, {cam.nominal_focal_mm:g} mm)",
        lens=lens,
        width_px=cam.width_px,
        height_px=cam.height_px,
        pixel_pitch_mm=cam.pixel_pitch_mm,
    )
    return write_camera_file(out / "camera_start.json", doc)


def _evaluate_fit(job: dict, out: Path) -> dict:
    from facadebench.adjust.io import run_adjustment
    from facadebench.adjust.solver import SolverOptions
    from facadebench.study import distortion_stats as ds
    from facadebench.study.evaluate import evaluate_points, read_points_csv, read_truth_targets

    imageset = Path(job["imageset"])
    scene = load_scene(str(imageset / "scene.toml"))
    truth, sensor = scene.camera.lens, scene.camera.sensor
    out.mkdir(parents=True, exist_ok=True)
    start = _start_camera(job, imageset, scene, out)
    groups = tuple(job["groups"])
    opts = SolverOptions(weak="drop")
    # the free set: the candidate's groups, less what a singular system named (--ap auto's
    # first rule, below); the a-priori σ of a removed parameter goes with it
    free = {"ap": groups, "prior": dict(job.get("prior_sigma") or {})}

    def fit(images, folder):
        return run_adjustment(
            imageset,
            images=images,
            control=job["control"],
            ap=free["ap"],
            out=folder,
            options=opts,
            eccentricity=job["eccentricity"],
            camera=start,
            ap_sigma=free["prior"] or None,
        )

    removals = _fit_removing_singular(fit, out / "adjustment", free, job=job, scene=scene)
    res = removals.pop()
    prob = res.problem
    obs = prob.observations
    idx = res.obs_index
    fitted = res.lenses[0]
    s0 = float(res.sigma0)
    cov = np.asarray(res.camera_cov[0]) * s0**2
    pix = obs.pixel[idx]
    sigma_px = float(np.median(obs.sigma_px))  # the detector's σ of the images: the noise level

    # the lens against the truth at the network's working distance (a real lens is not
    # central: the truth's image of each grid ray's point there, as truth/image_points.csv
    # images it): sensor, observed hull, predicted σ; the noise-free floor on the same points
    grid = working_grid(imageset, truth, sensor=sensor)
    pd = ds.proj_diff(fitted, truth, sensor=sensor, observed_px=pix, cov=cov, grid=grid)
    rays = grid.points_m if grid.rays is None else grid.rays  # each point's direction
    ok = np.all(np.isfinite(rays), axis=1) & np.all(np.isfinite(grid.image_px), axis=1)
    # the noise-free floor: the continuation of `facadebench lens` (preset by preset, each from
    # the previous: a direct fit of rational / fisheye terms can stall), with the same freedom
    # as proj_diff (the implied rotation), on the same grid: floor ≤ proj_diff_rms_px
    floor = fit_floor_rms_px(
        job["lens_model"],
        tuple(free["ap"]),  # the free set as fitted (less a singular system's removals)
        pixels=grid.image_px[ok],
        rays=rays[ok],
        sensor=sensor,
        focal_mm=scene.camera.nominal_focal_mm,
    )
    # the non-central floor: the same model and every orientation fitted to the network's own
    # noise-free truth image points (what no central model can follow at several distances)
    nc = noncentral_floor(res, imageset)
    nc_floor, nc_sigma0 = nc.rms_px, nc.sigma0

    # residual pattern: each residual's σ is the observation's a-priori σ × √redundancy up to a
    # common factor, which judge_rows takes from the truth's best fit (σ0 of the fit of smallest
    # σ0; not this fit's own: a misfit that inflates σ0 would hide its own pattern)
    # (with a 2x2 covariance the redundancy is of the whitened pair W v: back through W^-1)
    W = obs.whitening[idx]
    rr = np.clip(res.redundancy, 1e-12, None)
    w01 = W[:, 0, 1] / (W[:, 0, 0] * W[:, 1, 1])
    rsig = np.sqrt(
        np.stack([rr[:, 0] / W[:, 0, 0] ** 2 + rr[:, 1] * w01**2, rr[:, 1] / W[:, 1, 1] ** 2], axis=1)
    )
    pt = ds.pattern_test(pix, res.reprojection_px, rsig, sensor=sensor)

    ev = evaluate_points(read_points_csv(out / "adjustment" / "points.csv"), read_truth_targets(imageset))
    n_params = int(np.count_nonzero(np.diag(res.camera_cov[0]) > 0))
    cost = float(res.chi2.statistic) if res.chi2 is not None else math.nan
    cam_sig = res.camera_sigma(0)
    insig = ds.insignificant_params(
        fitted.param_names, fitted.to_vector(), prob.cameras[0].lens.to_vector(), cam_sig
    )
    cv = _cross_validate(job, res, fit, out, sensor=sensor)
    row = {
        "truth_lens": job["truth_lens"],
        "model": job["model"],
        "ok": True,
        "reason": "",
        "n_params": n_params,
        "n_images": len(prob.images.names),
        "n_observations": int(len(idx)),
        "sigma0": s0,
        "chi2_p": float(res.chi2.p_value) if res.chi2 is not None else math.nan,
        "check_rmse_mm": 1e3 * ev.rmse_3d_m,
        "check_nees": ev.mean_nees,
        "proj_diff_rms_px": pd.rms_px,
        "proj_diff_max_px": pd.max_px,
        "proj_diff_hull_rms_px": pd.hull_rms_px,
        "proj_diff_hull_max_px": pd.hull_max_px,
        "fit_floor_rms_px": floor,
        "noncentral_floor_rms_px": nc_floor,
        # beside results.csv: the noise-free fit's σ0 (its share of this fit's σ0²)
        "noncentral_sigma0": nc_sigma0,
        # why the floor is NaN, where it is ("" when measured)
        "noncentral_floor_reason": nc.reason,
        # judged per truth against the truth's measured noise (judge_rows): until then, this
        # fit's own F test
        "pattern_p": pt.p,
        "aic": ds.aic(cost, n_params),
        "bic": ds.bic(cost, n_params, 2 * len(idx)),
        "cv_rmse_px": cv,
        "max_abs_correlation": ds.max_abs_correlation(cov),
        "insignificant_params": " ".join(insig) or "none",
        # beside results.csv: the parameters fixed because the system was singular with them
        "ap_removals": removals,
        "verdict": "",  # judge_rows
        # beside results.csv (row.json, the report): the noise level and the predicted σ
        "sigma_px": sigma_px,
        "redundancy": int(res.redundancy_total),
        "pattern_statistic": pt.statistic,
        "pattern_rank": pt.rank,
        "pattern_p_within": pt.p,
        "pattern_p_apriori": pt.p_apriori,
        "within_noise_scale": pt.noise_scale,
        "proj_diff_sigma_px": pd.sigma_px,
        "proj_diff_hull_sigma_px": pd.hull_sigma_px,
        "implied_rotation_deg": float(np.degrees(np.linalg.norm(pd.implied_rotation_rad))),
        "proj_diff_distance_m": pd.distance_m,
    }
    _write_detail(out, res, pd, fitted, truth, sensor)
    return row


def judge_rows(rows: list[dict]) -> list[dict]:
    """The rows with ``pattern_p``, the measured noise and the ``verdict`` of the study's rule
    (docs/distortion.md, "The verdict rule"), judged per truth lens.

    The truth's **non-centrality** (``truth_noncentral_px``, ``truth_noncentral_model``,
    ``truth_noncentral_sigma0``): the smallest ``noncentral_floor_rms_px`` among its fits (what
    no central candidate escapes on the network's noise-free truth image points) and that
    noise-free fit's σ0.  The truth's **noise** is measured by the σ0 of its best fit (the
    smallest σ0 among its fits: the residuals nearest to pure noise; ``noise_model``,
    ``noise_scale_fit``), ``noise_scale`` = that σ0, or where the truth is not central at that
    noise (``truth_noncentral_px`` ≥ :data:`PROJ_DIFF_FRACTION` × σ0 × the best fit's
    ``sigma_px``) √(σ0² − ``truth_noncentral_sigma0``²) (σ0² of a fit is about the noise's
    share plus its noise-free misfit's: the part no central model escapes is not noise), with
    the best fit's redundancy as degrees of freedom; ``noise_px`` = ``noise_scale`` × the detector's median σ.  Each fit's
    pattern statistic is tested against that scale
    (:func:`~facadebench.study.distortion_stats.pattern_p_against`), and the verdict's noise σ
    is ``noise_px``, its non-centrality the truth's.  Pure: the rows read from ``row.json`` are
    judged again on every run."""
    from facadebench.study import distortion_stats as ds
    from facadebench.study.distortion_stats import PROJ_DIFF_FRACTION

    best: dict[str, dict] = {}
    central: dict[str, dict] = {}
    for r in rows:
        t = r["truth_lens"]
        if math.isfinite(r["sigma0"]) and (t not in best or r["sigma0"] < best[t]["sigma0"]):
            best[t] = r
        nc = r.get("noncentral_floor_rms_px")
        if (
            nc is not None
            and math.isfinite(nc)
            and (t not in central or nc < central[t]["noncentral_floor_rms_px"])
        ):
            central[t] = r
    out = []
    for r in rows:
        ref = best.get(r["truth_lens"])
        r = dict(r)
        if ref is None or "pattern_statistic" not in r:
            out.append(r)
            continue
        nc_ref = central.get(r["truth_lens"])
        nc_px = float(nc_ref["noncentral_floor_rms_px"]) if nc_ref else math.nan
        nc_s0 = float(nc_ref.get("noncentral_sigma0", 0.0)) if nc_ref else 0.0
        nc_s0 = nc_s0 if math.isfinite(nc_s0) else 0.0
        k_fit, dof = float(ref["sigma0"]), float(ref.get("redundancy", math.inf))
        # where the truth is not central at the best fit's noise (condition 4 of the rule), the
        # part of σ0² no central model escapes is not noise: the noise is what remains
        noncentral = math.isfinite(nc_px) and not (
            nc_px < PROJ_DIFF_FRACTION * k_fit * float(ref["sigma_px"])
        )
        k = math.sqrt(k_fit**2 - nc_s0**2) if noncentral and k_fit > nc_s0 else k_fit
        r["noise_model"] = ref["model"]
        r["noise_scale_fit"] = k_fit
        r["noise_scale"] = k
        r["noise_px"] = k * float(r["sigma_px"])
        r["truth_noncentral_px"] = nc_px
        r["truth_noncentral_model"] = nc_ref["model"] if nc_ref else None
        r["truth_noncentral_sigma0"] = nc_s0
        r["pattern_p"] = ds.pattern_p_against(
            float(r["pattern_statistic"]), int(r["pattern_rank"]), noise_scale=k, noise_dof=dof
        )
        r["verdict"] = ds.verdict(
            pattern_p=r["pattern_p"],
            proj_diff_rms_px=r["proj_diff_rms_px"],
            proj_diff_sigma_px=r["proj_diff_sigma_px"],
            fit_floor_rms_px=r["fit_floor_rms_px"],
            sigma_px=r["noise_px"],
            noncentral_floor_rms_px=nc_px,
        )
        out.append(r)
    return out


def _failure_cause(folder: Path) -> dict:
    """The ``cause`` a failed adjustment recorded in ``folder/adjustment.json`` ({} when none)."""
    try:
        meta = json.loads((folder / "adjustment.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta.get("cause") or {} if not meta.get("ok", True) else {}


def _fit_removing_singular(
    fit: Callable[[Any, Path], Any], folder: Path, free: dict, *, job: dict, scene: Scene
) -> list:
    """Adjust with ``fit(None, folder)``; while the normal equations are singular, fix the
    camera parameters the singularity names (each when each is undetermined on its own, else
    the one latest in the model's order: :func:`adjust.solver.parameters_to_drop`, the first
    rule of ``--ap auto``), from the candidate's free set ``free`` (``{"ap": groups or
    parameter names, "prior": {name: σ}}``, updated), and adjust again.  Returns the removals
    (``{"parameter", "reason"}``) followed by the result; a failure that names no camera
    parameter (no convergence: a flat valley, its reason naming the most correlated pair)
    raises :class:`AdjustError`, with the removals made before it."""
    from facadebench.adjust.io import AdjustError
    from facadebench.adjust.solver import parameters_to_drop

    lens = model_prior(job["lens_model"], focal_mm=scene.camera.nominal_focal_mm, sensor=scene.camera.sensor)
    removals: list = []
    for _ in range(len(lens.param_names)):
        try:
            return removals + [fit(None, folder)]
        except AdjustError as e:
            cause = _failure_cause(folder)
            named = [(int(c), str(n)) for c, n in cause.get("singular") or []]
            if not named:
                # no convergence (its reason names the most correlated pair: the valley), a
                # datum defect, ...: raised, after the removals made so far (distortion_job
                # makes a non-convergence a row, inadequate: no convergence; anything else a
                # listed failure)
                if removals:
                    fixed = ", ".join(a["parameter"] for a in removals)
                    raise AdjustError(f"{str(e).splitlines()[0]} (after fixing {fixed}: singular)") from None
                raise
            drop = {n for _, n in parameters_to_drop(named, [lens], every=bool(cause.get("every")))}
            names = _free_names(lens, free["ap"])
            if not drop & set(names):
                raise
            free["ap"] = tuple(n for n in names if n not in drop)
            free["prior"] = {k: v for k, v in free["prior"].items() if k not in drop}
            why = str(e).splitlines()[0].removeprefix("adjustment failed: ")
            removals += [{"parameter": n, "reason": why} for n in sorted(drop, key=lens.param_names.index)]
    raise AdjustError(f"adjustment failed: still singular after fixing {len(removals)} parameters")


def fit_floor_rms_px(
    model: str,
    groups: tuple[str, ...],
    *,
    pixels: np.ndarray,
    rays: np.ndarray,
    sensor: Sensor,
    focal_mm: float,
) -> float:
    """``fit_floor_rms_px``: the RMS (px) over ``pixels`` (n, 2) of the noise-free fit of
    ``model`` with ``groups`` free to the truth's ``rays`` (n, 3, camera frame) imaged there,
    the camera frame free to rotate as in :func:`~facadebench.study.distortion_stats.proj_diff`
    (:func:`facadebench.camera.lens_fit.fit_continued`: the continuation of ``facadebench lens``)."""
    from facadebench.camera.lens_fit import fit_continued

    _, err = fit_continued(
        model, tuple(groups), pixels=pixels, rays=rays, sensor=sensor, focal_mm=focal_mm, rotation=True
    )
    return float(np.sqrt(np.nanmean(np.sum(err**2, axis=1))))


def working_distance_m(imageset: Path) -> float:
    """The network's working distance (m): the median distance from the projection centre
    (``range_m`` of ``truth/image_points.csv``) of the target centres ``observations.csv``
    observes, every image of the set; inf for an image set without observations."""
    from facadebench.formats.image_points import read_image_points
    from facadebench.formats.observations import read_observations
    from facadebench.study.evaluate import check_truth_file

    check_truth_file(imageset, "image_points.csv")
    ip = read_image_points(Path(imageset) / "truth" / "image_points.csv")
    obs = read_observations(Path(imageset) / "observations.csv")
    rng = {(im, int(t)): float(r) for im, t, r in zip(ip.image, ip.target_id, ip.range_m)}
    d = [rng[k] for k in zip(obs.image, (int(t) for t in obs.target_id)) if k in rng]
    return float(np.median(d)) if d else math.inf


def working_grid(imageset: Path, truth: LensModel, *, sensor: Sensor) -> GridTruth:
    """The truth's images of the proj_diff grid's points at :func:`working_distance_m`
    (:func:`facadebench.study.distortion_stats.truth_grid`), kept beside the image set
    (``<truth>/working_grid.npz``, keyed by the SHA-256 of its scene.toml, the distance and
    the grid: the energy centroids of a traced truth's 2501 points take seconds, and every fit
    of the truth compares with the same); written atomically, recomputed when the key differs."""
    from facadebench.study import distortion_stats as ds

    imageset = Path(imageset)
    dist = working_distance_m(imageset)
    key = json.dumps(
        {"scene": _sha(imageset / "scene.toml"), "distance_m": dist, "columns": 61, "version": 2}
    )
    path = imageset.parent / "working_grid.npz"
    fields = ("grid_px", "points_m", "image_px", "rays")
    try:
        z = read_arrays(path, names=("key", *fields))
        if str(z["key"]) == key:
            return ds.GridTruth(distance_m=dist, **{k: z[k] for k in fields})
    except (OSError, FormatError):
        pass  # no cache yet, or an unreadable one: computed and written again
    g = ds.truth_grid(truth, sensor=sensor, distance_m=dist, columns=61)
    write_arrays(path, {"key": key, **{k: getattr(g, k) for k in fields}})
    return g


@dataclass(frozen=True)
class NoncentralFloor:
    """:func:`noncentral_floor`'s result: ``rms_px`` (px) and ``sigma0`` of the noise-free
    adjustment, NaN with ``reason`` (one line) where it could not be made ("" when it was)."""

    rms_px: float
    sigma0: float
    reason: str = ""


def noncentral_floor(res: Any, imageset: Path) -> NoncentralFloor:
    """The non-central floor (:class:`NoncentralFloor`: ``rms_px``, ``sigma0``, ``reason``): the adjustment ``res``'s problem (its model, free set,
    a-priori σ, images and points) adjusted again, from ``res``'s solution, to the image set's
    noise-free truth image points (``truth/image_points.csv``: each observed target centre's
    image as the truth lens forms it, at its own distance) with the control points at their
    true coordinates (``truth/targets.csv``): the RMS length of its reprojection residuals (px)
    and its σ0 (the same weights and redundancy as ``res``: ``res``'s σ0² is about the noise's
    share plus this σ0²).  The best the central model can do on the network's own object points without noise: 0
    (to rounding) for a truth of the model, and for a truth that is not central the part of
    its images that no single central camera follows at the network's several distances.
    NaN, with the ``reason`` in one line, where that adjustment fails (a result: the verdict
    then has no non-centrality condition, and ``row.json`` says why)."""

    def nan(why: str) -> NoncentralFloor:
        return NoncentralFloor(math.nan, math.nan, why)

    from facadebench.adjust.solver import AdjustmentFailure, SolverOptions, adjust
    from facadebench.study.evaluate import read_truth_image_points, read_truth_targets

    prob = res.problem
    truth_ip = read_truth_image_points(imageset)
    names = prob.images.names
    ids = prob.points.ids
    o = prob.observations
    pix = np.array(
        [
            truth_ip.get((names[i], int(ids[k])), (math.nan, math.nan, False))[:2]
            for i, k in zip(o.image, o.point)
        ],
        float,
    ).reshape(-1, 2)
    keep = np.all(np.isfinite(pix), axis=1)
    tt = read_truth_targets(imageset)
    true_xyz = {int(t): x for t, x in zip(tt.ids, tt.xyz_m)}
    pts = prob.points
    observed = None
    if pts.observed is not None:
        observed = np.array(
            [
                true_xyz.get(int(t), np.full(3, np.nan)) if np.all(np.isfinite(c)) else c
                for t, c in zip(ids, pts.observed)
            ]
        )
    start_xyz = np.where(np.isfinite(res.xyz), res.xyz, pts.xyz)
    cov = None if o.covariance_px2 is None else np.asarray(o.covariance_px2)[keep]
    problem = dataclasses.replace(
        prob,
        observations=dataclasses.replace(
            o,
            image=o.image[keep],
            point=o.point[keep],
            pixel=pix[keep],
            sigma_px=o.sigma_px[keep],
            covariance_px2=cov,
        ),
        images=dataclasses.replace(prob.images, X0=res.eo[:, :3], opk=res.eo[:, 3:]),
        cameras=tuple(dataclasses.replace(c, lens=lens) for c, lens in zip(prob.cameras, res.lenses)),
        points=dataclasses.replace(pts, xyz=start_xyz, observed=observed),
    )
    if not keep.any():
        return nan("no observation of the adjustment has a truth image point (truth/image_points.csv)")
    try:
        nf = adjust(problem, SolverOptions(weak="drop"))
    except (AdjustmentFailure, ValueError, np.linalg.LinAlgError) as e:
        return nan(
            f"the noise-free adjustment failed: {str(e).splitlines()[0] if str(e) else type(e).__name__}"
        )
    if not nf.ok:
        return nan(f"the noise-free adjustment failed: {(nf.reason or 'no reason').splitlines()[0]}")
    v = np.asarray(nf.reprojection_px if nf.reprojection_px is not None else np.zeros((0, 2)), float)
    v = v[np.all(np.isfinite(v), axis=1)]
    if not len(v):
        return nan("the noise-free adjustment left no finite residual")
    return NoncentralFloor(float(np.sqrt(np.mean(np.sum(v**2, axis=1)))), float(nf.sigma0), "")


def _cross_validate(job: dict, res, fit, out: Path, *, sensor) -> float:
    """Cross-validation by images (docs/distortion.md): for each fold, adjust without its
    images; resect each held-out image from its control points only, the fold's fitted lens
    fixed; predict the held-out image's check points (their coordinates from the fold's
    adjustment) and compare with their observed positions.  RMS (px) of the prediction
    errors' lengths over every held-out check observation; NaN when none could be predicted."""
    from facadebench.adjust.io import AdjustError
    from facadebench.scenes import frames
    from facadebench.study import distortion_stats as ds

    prob = res.problem
    obs, names = prob.observations, list(prob.images.names)
    control = prob.points.observed
    is_ctrl = (
        np.all(np.isfinite(control), axis=1) if control is not None else np.zeros(len(prob.points.ids), bool)
    )
    errs = []
    for f, fold in enumerate(ds.cv_folds(names, job["folds"])):
        train = [n for n in names if n not in fold]
        if len(fold) == len(names) or not train:
            continue
        try:
            rf = fit(train, out / "cv" / f"fold{f}")
        except AdjustError:
            continue  # a fold the network cannot do without: no prediction from it
        xyz = {int(i): rf.xyz[k] for k, i in enumerate(rf.problem.points.ids)}
        for m in fold:
            i = names.index(m)
            sel = np.flatnonzero(obs.image == i)
            pts = obs.point[sel]
            c = is_ctrl[pts]
            eo = ds.resect(
                rf.lenses[0],
                sensor=sensor,
                xyz_m=control[pts[c]],
                pixels_px=obs.pixel[sel[c]],
                start_eo=res.eo[i],
            )
            if not np.all(np.isfinite(eo)):
                continue
            ids = prob.points.ids[pts[~c]]
            X = np.array([xyz.get(int(t), np.full(3, np.nan)) for t in ids]).reshape(-1, 3)
            p = frames.camera_from_world(X, X0=eo[:3], R_wc=frames.rotation_from_opk(*eo[3:]))
            with np.errstate(all="ignore"):
                q = rf.lenses[0].project(p, sensor=sensor, on_failure="nan")
            e = q - obs.pixel[sel[~c]]
            errs.append(e[np.all(np.isfinite(e), axis=1)])
    e = np.concatenate(errs) if errs else np.zeros((0, 2))
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else math.nan


def _write_detail(out: Path, res, pd, fitted, truth, sensor) -> None:
    """What the report's figures need, beside row.json: ``detail.npz``."""
    from facadebench.study.distortion_stats import sensor_grid  # noqa: F401 - documents the grid

    obs = res.problem.observations
    idx = res.obs_index
    theta = np.linspace(0.0, _corner_field_rad(truth, sensor), 60)
    diag = math.atan2(sensor.height_px, sensor.width_px)
    rays = np.stack([np.sin(theta) * math.cos(diag), -np.sin(theta) * math.sin(diag), -np.cos(theta)], -1)
    with np.errstate(all="ignore"):
        centre = truth.project(np.array([0.0, 0.0, -1.0]), sensor=sensor)
        rt = np.hypot(*(truth.project(rays, sensor=sensor, on_failure="nan") - centre).T)
        rf = np.hypot(*(fitted.project(rays, sensor=sensor, on_failure="nan") - centre).T)
    f_px = truth.focal_mm(sensor) / sensor.pixel_pitch_mm
    with np.errstate(all="ignore"):
        ideal = f_px * np.tan(theta)
    write_arrays(
        out / "detail.npz",
        compressed=True,
        arrays=dict(
            names=np.array(res.problem.images.names),
            image=obs.image[idx],
            pixel=obs.pixel[idx],
            residual=res.reprojection_px,
            grid=pd.grid_px,  # the regular grid (the map); the diff is at the truth's image of its points
            diff=pd.diff_px,
            theta_deg=np.degrees(theta),
            truth_distortion_px=rt - ideal,
            fitted_distortion_px=rf - ideal,
            width_px=sensor.width_px,
            height_px=sensor.height_px,
        ),
    )


# ------------------------------------------------------------------------------- the run


def _check(config: DistortionConfig, scene: Scene) -> tuple[list[CandidateModel], str]:
    if not config.truths:
        raise DistortionConfigError("truth: name at least one truth lens (e.g. brown,opencv)")
    if not config.models:
        raise DistortionConfigError("models: name at least one model (e.g. brown-k1k3p1p2)")
    if config.folds < 2:
        raise DistortionConfigError(f"folds: must be >= 2, got {config.folds}")
    models = [candidate(m) for m in config.models]
    cases = [c.name for c in scene.control_cases]
    case = config.control or (cases[0] if cases else None)
    if case not in cases:
        raise DistortionConfigError(
            f"{config.scene}: control case {case!r} is not in the scene; cases are {', '.join(cases) or 'none'}"
        )
    return models, case


def run_distortion_study(
    config: DistortionConfig,
    out_dir: str | os.PathLike,
    *,
    progress: bool = True,
    executor: Executor | None = None,
) -> DistortionResult:
    """Render, detect, fit every candidate, evaluate, tabulate and report (module docstring)."""
    from facadebench.detect.observations import ImageReadError, NothingDetectedError, detect_folder
    from facadebench.formats.distortion_results import write_distortion_results
    from facadebench.render.imageset import RenderError, render_image_set
    from facadebench.study.distortion_network import calibration_network
    from facadebench.study.distortion_report import write_distortion_report
    from facadebench.study.executor import DaskExecutor, make_executor
    from facadebench.study.paper import observations_current

    out = Path(out_dir).absolute()
    base = load_scene(config.scene)
    if config.target_grid is not None:
        base = with_target_grid(base, config.target_grid)
    models, case = _check(config, base)
    network = calibration_network(base, aim_offset_fraction=config.aim_offset_fraction)
    truths = [(t, truth_scene(network, t)) for t in config.truths]  # every name checked before any render
    own = executor is None
    ex = executor or make_executor(scheduler=config.scheduler, workers=config.workers)
    # a cluster renders too (one task per image); here the renders stay in this process, on every core
    render_ex = ex if isinstance(ex, DaskExecutor) else None
    seconds = {"render": 0.0, "detect": 0.0}
    failures: list[dict] = []
    ready: list[tuple[str, Path]] = []
    skipped: list[dict] = []
    fit_models: dict[str, list[CandidateModel]] = {}
    say = (lambda line: print(f"facadebench: {line}", file=sys.stderr)) if progress else (lambda line: None)
    for label, scene in truths:
        imageset = out / "truths" / _safe(label) / "imageset"
        t0 = time.perf_counter()
        try:
            render_image_set(
                scene,
                imageset,
                spp=(
                    config.traced_spp
                    if config.traced_spp is not None and not type(scene.camera.lens).adjustable
                    else config.spp
                ),
                resolution_scale=config.resolution_scale,
                progress=progress,
                executor=render_ex,
                say=say,
            )
        except RenderError as e:
            failures.append({"truth_lens": label, "model": "", "ok": False, "reason": f"render: {e}"})
            continue
        finally:
            seconds["render"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            if not observations_current(imageset):
                detect_folder(imageset, family=scene.targets.family, progress=progress)
        except (ImageReadError, NothingDetectedError) as e:
            failures.append({"truth_lens": label, "model": "", "ok": False, "reason": f"detect: {e}"})
            continue
        finally:
            seconds["detect"] += time.perf_counter() - t0
        resolved = load_scene(str(imageset / "scene.toml"))
        lens, sensor = resolved.camera.lens, resolved.camera.sensor
        fit_models[label] = []
        for m in models:
            if covers(m.model, lens, sensor):
                fit_models[label].append(m)
            else:
                skipped.append(
                    {
                        "truth_lens": label,
                        "model": m.label,
                        "reason": "the model's field does not reach the truth's",
                    }
                )
        ready.append((label, imageset))
    jobs = []
    for label, imageset in ready:
        jobs += distortion_jobs([(label, imageset)], fit_models[label], out, config, case=case)
    t0 = time.perf_counter()
    if jobs:
        from facadebench.adjust.kernels import warm_up

        warm_up()
    try:
        results = ex.map(distortion_job, jobs, label="fit", progress=progress) if jobs else []
    finally:
        if own:
            ex.close()
    seconds["fit"] = time.perf_counter() - t0
    rows = judge_rows([r for r in results if r.get("ok")])
    # each fit's record gets its judged row (pattern_p, the measured noise, the verdict); its
    # key is kept, so a rerun still reuses it and judges it again
    by_out = {(j["truth_lens"], j["model"]): Path(j["out"]) for j in jobs}
    for r in rows:
        folder = by_out.get((r["truth_lens"], r["model"]))
        if folder is not None and (folder / "row.json").is_file():
            rec = json.loads((folder / "row.json").read_text())
            if rec.get("row") != r:
                atomic_write_json(folder / "row.json", {**rec, "row": r})
    failures += [r for r in results if not r.get("ok")]
    write_distortion_results(out / "results.csv", rows)
    t0 = time.perf_counter()
    report = write_distortion_report(
        out, rows=rows, failures=failures, skipped=skipped, config=config, case=case
    )
    seconds["report"] = time.perf_counter() - t0
    atomic_write_json(
        out / "study.json",
        {
            "config": dataclasses.asdict(config),
            "control": case,
            "seconds": seconds,
            "n_fits": len(rows),
            "failures": failures,
            "skipped": skipped,
        },
    )
    return DistortionResult(
        folder=out, rows=tuple(rows), failures=tuple(failures), seconds=seconds, report=report
    )
