"""Run other tools on an image set and score them against the same truth (``facadebench
external``; docs/formats.md, "External tools").

- :func:`run_colmap`: pycolmap's own pipeline (SIFT feature extraction on the CPU, exhaustive
  matching, incremental mapping) on 8-bit copies of the image set's 16-bit images, into
  ``DIR/external/colmap/`` (``images/``, ``database.db``, ``sparse/<k>/`` binary and
  ``model/`` text of the largest reconstruction), scored by
  :func:`facadebench.study.evaluate.evaluate_result` after a similarity on the camera centres
  (its ``evaluation.json`` and plots beside the model).
- :func:`run_opencv`: ``cv2.calibrateCamera`` with the detected targets (``DIR/observations.csv``)
  that have surveyed coordinates (``DIR/survey/control_points.csv``), started at the nominal
  camera, into ``DIR/external/opencv/`` (``opencv_camera.yml``, and ``model/``: a COLMAP text
  model of the calibrated camera and the poses from ``rvecs``/``tvecs``, its 2-D observations
  without 3-D points: OpenCV estimates none), scored the same way but in its own datum (the
  survey's frame: no alignment, so its datum and scale errors show).

Both add (or replace) their row in ``DIR/external.csv`` and ``DIR/external.md``: facadebench's
own adjustment (each ``DIR/*/adjustment.json`` folder), COLMAP and OpenCV, each scored by the
same figures against the same truth (:data:`TABLE_COLUMNS`).  A tool that fails is a row with
``ok`` false and the reason.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from facadebench.scenes.io import atomic_write_text

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor
    from facadebench.formats.control_points import ControlPoints
    from facadebench.formats.observations import ObservationTable

__all__ = [
    "ExternalError",
    "ExternalResult",
    "COLMAP_CAMERA_MODELS",
    "OPENCV_FLAGS",
    "TABLE_COLUMNS",
    "run_colmap",
    "run_opencv",
    "comparison_rows",
    "write_comparison",
    "to_8bit",
    "summary_line",
    "add_row",
    "calibrate_opencv",
    "OpenCVRun",
]

EXTERNAL = "external"
#: COLMAP camera models ``--camera-model`` takes (pycolmap's names)
COLMAP_CAMERA_MODELS = (
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
    "FULL_OPENCV",
    "OPENCV_FISHEYE",
)
#: ``cv2.calibrateCamera`` flags ``--flags`` takes (``cv2.CALIB_<name>``); the intrinsic guess
#: (the nominal camera) is always used
OPENCV_FLAGS = (
    "FIX_ASPECT_RATIO",
    "FIX_PRINCIPAL_POINT",
    "ZERO_TANGENT_DIST",
    "FIX_FOCAL_LENGTH",
    "FIX_K1",
    "FIX_K2",
    "FIX_K3",
    "FIX_K4",
    "FIX_K5",
    "FIX_K6",
    "RATIONAL_MODEL",
    "THIN_PRISM_MODEL",
    "FIX_S1_S2_S3_S4",
)
#: the comparison table's figures: (column, key of evaluation.json, unit, label)
FIGURES = (
    ("n_images", "poses.n_images", "", "images scored"),
    ("centre_rmse_mm", "poses.centre_rmse_mm", "mm", "centre RMSE"),
    ("rotation_rmse_deg", "poses.rotation_rmse_deg", "deg", "rotation RMSE"),
    ("scale_error", "poses.scale_error", "", "scale error (relative)"),
    ("proj_diff_rms_px", "intrinsics.proj_diff_rms_px", "px", "camera RMS"),
    ("proj_diff_max_px", "intrinsics.proj_diff_max_px", "px", "camera max"),
    ("focal_error_px", "intrinsics.focal_error_px", "px", "focal error"),
    ("points_n", "points.n", "", "points"),
    ("points_rmse_mm", "points.rmse_mm", "mm", "target RMSE"),
    ("surface_median_mm", "points.surface_distance_median_mm", "mm", "surface median"),
    ("surface_p95_mm", "points.surface_distance_p95_mm", "mm", "surface p95"),
    ("alignment", "alignment", "", "alignment"),
)
TABLE_COLUMNS = ("tool", "result", "ok", "reason", "registered", *(f[0] for f in FIGURES), "seconds")


class ExternalError(Exception):
    """An expected failure of ``facadebench external`` with a one-line message."""


@dataclass(frozen=True)
class ExternalResult:
    """One tool's run: its ``row`` of the comparison table (:data:`TABLE_COLUMNS`), the result
    path it scored, ``evaluation`` (evaluation.json's content, empty when it failed) and
    ``details`` (what the tool reported: registered images, reprojection RMS, ...)."""

    tool: str
    result: Path | None
    row: dict[str, Any]
    evaluation: dict[str, Any] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    calibration: OpenCVRun | None = None  # OpenCV's estimate (run_opencv)


# ---- shared -----------------------------------------------------------------------------------


def _image_set(folder: str | os.PathLike) -> Path:
    d = Path(folder)
    if not (d / "manifest.json").is_file():
        raise ExternalError(
            f"{d}: manifest.json: not an image set (render one with `facadebench render SCENE -o {d}`)"
        )
    return d


def _figure(doc: Mapping[str, Any], key: str) -> Any:
    """``doc[key]`` for a dotted key, nested (``{"poses": {"n_images": 3}}``) or flat."""
    if key in doc:
        return doc[key]
    cur: Any = doc
    for part in key.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _row(
    tool: str, result: Path | None, *, ok: bool, reason: str, registered: str, evaluation, seconds
) -> dict:
    row = {"tool": tool, "result": "" if result is None else str(result), "ok": ok, "reason": reason}
    row["registered"] = registered
    for col, key, _, _ in FIGURES:
        row[col] = _figure(evaluation, key) if evaluation else None
    row["seconds"] = round(float(seconds), 1)
    return row


def _score(result: Path, truth: Path, *, align: bool) -> dict[str, Any]:
    """evaluate_result's figures of ``result`` against the image set ``truth``; its
    ``evaluation.json`` and plots are written beside the result (``facadebench evaluate``'s)."""
    from facadebench.study.evaluate import evaluate_result, evaluation_folder, write_evaluation

    ev = evaluate_result(result, truth_folder=truth, align=align)
    write_evaluation(ev, evaluation_folder(result))
    return ev.to_json()


def to_8bit(image: np.ndarray, *, white: float) -> np.ndarray:
    """A 16-bit grey image (H, W) as 8-bit: linear, ``white`` (the largest value of the set) to
    255, rounded: a copy for tools that read 8-bit images only."""
    return np.clip(np.rint(np.asarray(image, float) * (255.0 / white)), 0, 255).astype(np.uint8)


def summary_line(result: ExternalResult) -> str:
    """One line for the console: the tool, what it registered and its main figures, with units."""
    r = result.row
    if not r["ok"]:
        return f"{result.tool}: failed: {r['reason']}"
    parts = [f"{result.tool}: {r['registered']} images"]
    for col, _, unit, label in FIGURES:
        v = r.get(col)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and unit:
            parts.append(f"{label} {v:.4g} {unit}")
    return ", ".join(parts) + (f" ({r['reason']})" if r["reason"] else "")


# ---- COLMAP -----------------------------------------------------------------------------------


def _colmap_params(cc) -> str:
    return ",".join(repr(float(v)) for v in cc.params)


def _fixed_camera(d: Path, which: str):
    """The COLMAP camera the intrinsics are fixed at: ``truth`` (the image set's exported OpenCV
    camera, ``export/opencv_camera.yml``, as COLMAP's camera) or ``nominal``
    (``camera_nominal.json``'s lens as a COLMAP camera)."""
    from facadebench.formats.cameras import read_camera_file
    from facadebench.formats.opencv_yaml import read_opencv_yaml

    if which == "truth":
        path = d / "export" / "opencv_camera.yml"
        if not path.is_file():
            raise ExternalError(
                f"{path}: missing (an image set rendered before export/ existed); rerun the same "
                "`facadebench render` into the folder to write it"
            )
        cam = read_opencv_yaml(path)
        return cam.lens.colmap_camera(cam.sensor), cam.sensor
    if which == "nominal":
        cam = read_camera_file(d / "camera_nominal.json")
        return cam.lens.colmap_camera(cam.sensor), cam.sensor
    raise ExternalError(f"--fix-intrinsics: {which!r}; choose truth or nominal")


def _colmap_pipeline(pycolmap, work: Path, img_dir: Path, *, camera_model: str, fixed, threads: int) -> dict:
    """Feature extraction, exhaustive matching and incremental mapping into ``work``; the
    reconstructions by index."""
    db = work / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    if fixed is not None:
        reader.camera_params = _colmap_params(fixed)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = int(threads)
    extraction.use_gpu = False
    pycolmap.extract_features(
        db,
        img_dir,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = int(threads)
    matching.use_gpu = False
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = int(threads)
    if fixed is not None:
        opts.ba_refine_focal_length = False
        opts.ba_refine_principal_point = False
        opts.ba_refine_extra_params = False
        # COLMAP discards a camera with a distortion term beyond 1 as "bogus"; a fixed camera is
        # the truth's (a rational FULL_OPENCV fit has terms of a few units) or the nominal one
        opts.max_extra_param = 1e9
    sparse = work / "sparse"
    sparse.mkdir(parents=True, exist_ok=True)
    recs = pycolmap.incremental_mapping(db, img_dir, sparse, options=opts)
    return recs


def run_colmap(
    folder: str | os.PathLike,
    *,
    camera_model: str | None = None,
    fix_intrinsics: str | None = None,
    seed: int = 0,
    num_threads: int = 2,
    score: bool = True,
) -> ExternalResult:
    """pycolmap's pipeline on the image set ``folder`` (module docstring).

    ``camera_model``: COLMAP's camera model (default SIMPLE_RADIAL, COLMAP's own default; one
    camera for all images), its focal length started at COLMAP's default (1.2 × the larger
    image side: PNGs have no EXIF).  ``fix_intrinsics``: ``truth`` or ``nominal`` holds the
    camera at the truth's exported camera or the nominal one (its COLMAP model, FULL_OPENCV or
    OPENCV_FISHEYE; a different ``camera_model`` is refused), refining only poses and points.
    ``seed``: pycolmap's random seed (RANSAC); ``num_threads``: its threads.  The images are
    copied as 8-bit (:func:`to_8bit`, the set's largest value to 255).  ``score``: evaluate the
    largest reconstruction (:func:`facadebench.study.evaluate.evaluate_result`)."""
    import pycolmap

    from facadebench.render.imaging import read_png

    d = _image_set(folder)
    t0 = time.perf_counter()
    fixed = None
    if fix_intrinsics is not None:
        fixed, _ = _fixed_camera(d, fix_intrinsics)
        if camera_model is not None and camera_model != fixed.model:
            raise ExternalError(
                f"--camera-model {camera_model}: --fix-intrinsics {fix_intrinsics} holds the camera "
                f"as {fixed.model}; leave --camera-model out"
            )
        camera_model = fixed.model
    camera_model = camera_model or "SIMPLE_RADIAL"
    if camera_model not in COLMAP_CAMERA_MODELS:
        raise ExternalError(
            f"--camera-model: {camera_model!r}; choose one of {', '.join(COLMAP_CAMERA_MODELS)}"
        )
    pngs = sorted((d / "images").glob("*.png"))
    if not pngs:
        raise ExternalError(f"{d / 'images'}: no images")
    work = d / EXTERNAL / "colmap"
    img_dir = work / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    images = {p.name: read_png(p) for p in pngs}
    white = max(float(im.max()) for im in images.values()) or 1.0
    import cv2

    from facadebench.scenes.io import atomic_write_bytes

    for name, im in images.items():
        ok, buf = cv2.imencode(".png", to_8bit(im, white=white))
        atomic_write_bytes(img_dir / name, buf.tobytes())
    db = work / "database.db"
    for stale in (db, work / "database.db-shm", work / "database.db-wal"):
        stale.unlink(missing_ok=True)
    for stale in (work / "sparse", work / "model"):  # an earlier run's reconstructions
        shutil.rmtree(stale, ignore_errors=True)
    pycolmap.set_random_seed(int(seed))
    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2  # COLMAP's own log: errors only (it logs every step)
    try:
        recs = _colmap_pipeline(
            pycolmap, work, img_dir, camera_model=camera_model, fixed=fixed, threads=num_threads
        )
    finally:
        pycolmap.logging.minloglevel = level
    sparse = work / "sparse"
    seconds = time.perf_counter() - t0
    n_all = len(pngs)
    tool = f"COLMAP ({camera_model}{f', fixed at the {fix_intrinsics} camera' if fix_intrinsics else ''})"
    if not recs:
        reason = "COLMAP reconstructed nothing (no initial image pair)"
        row = _row(
            tool, None, ok=False, reason=reason, registered=f"0/{n_all}", evaluation={}, seconds=seconds
        )
        add_row(d, row, score_own=score)
        return ExternalResult(tool, None, row, details={"camera_model": camera_model})
    k, rec = max(recs.items(), key=lambda kv: kv[1].num_reg_images())
    model = work / "model"
    part = work / ".model.part"  # written whole, then renamed: never a half model
    shutil.rmtree(part, ignore_errors=True)
    part.mkdir(parents=True)
    rec.write_text(str(part))
    os.replace(part, model)
    n_reg = int(rec.num_reg_images())
    details = {
        "camera_model": camera_model,
        "fix_intrinsics": fix_intrinsics,
        "reconstructions": len(recs),
        "registered_images": n_reg,
        "images": n_all,
        "points3D": int(rec.num_points3D()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "seed": int(seed),
        "sparse": str(sparse / str(k)),
    }
    atomic_write_text(work / "run.json", json.dumps(details, indent=2) + "\n")
    evaluation, reason, ok = {}, "", True
    if score:
        evaluation, ok, reason = _safe_score(model, d)
    if ok and n_reg < n_all:
        reason = f"{n_all - n_reg} of {n_all} images not registered"
    row = _row(
        tool,
        model,
        ok=ok,
        reason=reason,
        registered=f"{n_reg}/{n_all}",
        evaluation=evaluation,
        seconds=seconds,
    )
    add_row(d, row, score_own=score)
    return ExternalResult(tool, model, row, evaluation=evaluation, details=details)


def _safe_score(result: Path, truth: Path, *, align: bool = True) -> tuple[dict, bool, str]:
    """(figures, ok, reason): an evaluation the evaluator refuses is a row with its reason."""
    from facadebench.study.evaluate import EvaluateError

    try:
        return _score(result, truth, align=align), True, ""
    except (EvaluateError, ValueError) as e:
        return {}, False, str(e).splitlines()[0] if str(e) else type(e).__name__


# ---- OpenCV -----------------------------------------------------------------------------------


def _flags(names: Sequence[str]) -> int:
    import cv2

    value = cv2.CALIB_USE_INTRINSIC_GUESS
    for n in names:
        key = n.upper().removeprefix("CALIB_")
        if key not in OPENCV_FLAGS:
            raise ExternalError(f"--flags: {n!r} is not one of {', '.join(OPENCV_FLAGS)}")
        value |= getattr(cv2, f"CALIB_{key}")
    return value


def run_opencv(
    folder: str | os.PathLike,
    *,
    flags: Sequence[str] = (),
    observations: str | os.PathLike | None = None,
    min_points: int = 6,
    score: bool = True,
) -> ExternalResult:
    """``cv2.calibrateCamera`` on the image set ``folder`` (module docstring).

    Per image, the observed targets (``observations``, default ``folder/observations.csv``:
    run ``facadebench detect`` first) that the survey holds (their surveyed coordinates, m,
    object frame) give the object and image points (OpenCV's pixel convention:
    ``frames.opencv_pixel_from_pixel``); an image with fewer than ``min_points`` is left out.
    The camera starts at the nominal camera's pinhole (``camera_nominal.json``: focal length,
    the image centre, no distortion; ``CALIB_USE_INTRINSIC_GUESS``, needed for a non-planar
    field and harmless for a planar one); ``flags``: :data:`OPENCV_FLAGS` names.  Writes
    ``opencv_camera.yml`` and ``model/`` (a COLMAP text model: the camera, the poses, no 3-D
    points) into ``folder/external/opencv/``; scored as for :func:`run_colmap`."""
    from facadebench.formats.cameras import read_camera_file
    from facadebench.formats.control_points import read_control_points
    from facadebench.formats.observations import read_observations

    d = _image_set(folder)
    t0 = time.perf_counter()
    flag_value = _flags(flags)
    obs_path = Path(observations) if observations is not None else d / "observations.csv"
    if not obs_path.is_file():
        raise ExternalError(
            f"{obs_path}: missing; detect the targets first (`facadebench detect {d}`), or give --observations"
        )
    obs = read_observations(obs_path)
    survey = read_control_points(d / "survey" / "control_points.csv")
    nominal = read_camera_file(d / "camera_nominal.json")
    run = calibrate_opencv(obs, survey, nominal.lens, nominal.sensor, flags=flag_value, min_points=min_points)
    seconds = time.perf_counter() - t0
    out = d / EXTERNAL / "opencv"
    run.write(out, flags=flags)
    details = run.details(flags=flags)
    atomic_write_text(out / "run.json", json.dumps(details, indent=2) + "\n")
    evaluation, ok, reason = ({}, True, "")
    if score:
        # OpenCV's poses are in the survey's frame (the object frame): scored as they are, so its
        # datum and scale errors show (evaluate --no-align)
        evaluation, ok, reason = _safe_score(out / "model", d, align=False)
    n_all = len(set(obs.image))
    tool = f"OpenCV ({' '.join(flags) or 'default flags'})"
    if ok and run.left_out:
        reason = f"left out (fewer than {min_points} surveyed targets): {', '.join(run.left_out)}"
    row = _row(
        tool,
        out / "model",
        ok=ok,
        reason=reason,
        registered=f"{len(run.images)}/{n_all}",
        evaluation=evaluation,
        seconds=seconds,
    )
    add_row(d, row, score_own=score)
    return ExternalResult(tool, out / "model", row, evaluation=evaluation, details=details, calibration=run)


@dataclass(frozen=True, eq=False)
class OpenCVRun:
    """A ``cv2.calibrateCamera`` result: ``lens`` (an ``opencv`` lens model), ``sensor``, the
    ``images`` used with their poses ``R_cw`` (n, 3, 3) and ``t_m`` (n, 3) (OpenCV's
    world-to-camera, object frame in m), the observations used per image (``target_ids``,
    ``pixels_px`` in our convention), the control points used (``point_ids``, ``xyz_m``),
    OpenCV's ``rms_px`` and the σ of the intrinsics ``sigma_intrinsics`` (OpenCV's order:
    fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, s1..s4, tau_x, tau_y) and the images
    ``left_out``."""

    lens: LensModel
    sensor: Sensor
    images: tuple[str, ...]
    R_cw: np.ndarray
    t_m: np.ndarray
    target_ids: tuple[np.ndarray, ...]
    pixels_px: tuple[np.ndarray, ...]
    point_ids: np.ndarray
    xyz_m: np.ndarray
    rms_px: float
    sigma_intrinsics: np.ndarray
    left_out: tuple[str, ...] = ()

    def details(self, *, flags: Sequence[str] = ()) -> dict[str, Any]:
        """run.json's content."""
        return {
            "flags": list(flags),
            "images": list(self.images),
            "left_out": list(self.left_out),
            "observations": int(sum(len(t) for t in self.target_ids)),
            "rms_px": self.rms_px,
            "lens": {"model": self.lens.name, **self.lens.to_dict()},
        }

    def write(self, folder: Path, *, flags: Sequence[str] = ()) -> None:
        """``opencv_camera.yml`` and the COLMAP text model ``model/`` into ``folder``."""
        from facadebench.formats.colmap import (
            ColmapModel,
            ColmapModelCamera,
            ColmapModelImage,
            write_colmap_model,
        )
        from facadebench.formats.opencv_yaml import OpenCVCameraFile, write_opencv_yaml
        from facadebench.scenes import frames

        note = f"cv2.calibrateCamera, flags {'|'.join(flags) or 'default'}, RMS {self.rms_px:.4f} px"
        write_opencv_yaml(
            folder / "opencv_camera.yml", OpenCVCameraFile(lens=self.lens, sensor=self.sensor, comment=note)
        )
        cc = self.lens.colmap_camera(self.sensor)
        images = []
        for i, name in enumerate(self.images, start=1):
            px = self.pixels_px[i - 1]
            images.append(
                ColmapModelImage(
                    image_id=i,
                    qvec=np.asarray(frames.quaternion_from_rotation(self.R_cw[i - 1]), float),
                    tvec=np.asarray(self.t_m[i - 1], float),
                    camera_id=1,
                    name=f"{name}.png",
                    xy_px=np.asarray(px, float).reshape(-1, 2),
                    # the observations, without 3-D points: OpenCV estimates none (the control
                    # points are its input, their error the survey's)
                    point3d_id=np.full(len(px), -1, np.int64),
                )
            )
        model = ColmapModel(
            cameras=(ColmapModelCamera(1, cc.model, self.sensor.width_px, self.sensor.height_px, cc.params),),
            images=tuple(images),
            point_id=np.zeros(0, np.int64),
            xyz_m=np.zeros((0, 3)),
            rgb=np.zeros((0, 3), np.int64),
            error_px=np.zeros(0),
            tracks=(),
            comment=f"facadebench external opencv: {note}"
            + ("" if cc.exact else f"; COLMAP fit max error {cc.max_error_px:.4f} px"),
        )
        write_colmap_model(folder / "model", model)


def calibrate_opencv(
    obs: ObservationTable,
    survey: ControlPoints,
    nominal_lens: LensModel,
    sensor: Sensor,
    *,
    flags: int,
    min_points: int = 6,
) -> OpenCVRun:
    """``cv2.calibrateCameraExtended`` of the observations ``obs`` (an ObservationTable) of the
    surveyed targets ``survey`` (ControlPoints), started at ``nominal_lens``'s pinhole on
    ``sensor`` with the calibration ``flags`` (``cv2.CALIB_*``, or-ed); see :func:`run_opencv`.
    Raises :class:`ExternalError` when fewer than two images have ``min_points`` targets."""
    import cv2

    from facadebench.camera import lens_from_dict
    from facadebench.scenes import frames

    xyz = {int(t): x for t, x in zip(survey.target_id, survey.xyz_m)}
    names = sorted(set(obs.image))
    obj, img, used, ids, pix, left = [], [], [], [], [], []
    for name in names:
        rows = [k for k, im in enumerate(obs.image) if im == name and int(obs.target_id[k]) in xyz]
        if len(rows) < min_points:
            left.append(name)
            continue
        t = np.array([int(obs.target_id[k]) for k in rows], np.int64)
        p = np.stack([obs.col_px[rows], obs.row_px[rows]], -1).astype(float)
        obj.append(np.array([xyz[int(i)] for i in t], np.float64).reshape(-1, 1, 3))
        img.append(frames.opencv_pixel_from_pixel(p).astype(np.float64).reshape(-1, 1, 2))
        used.append(name)
        ids.append(t)
        pix.append(p)
    if len(used) < 2:
        raise ExternalError(
            f"observations: {len(used)} image(s) with at least {min_points} surveyed targets; "
            "cv2.calibrateCamera needs two or more (survey more control points)"
        )
    f = float(nominal_lens.focal_px(sensor))
    c = frames.opencv_pixel_from_pixel([0.5 * sensor.width_px, 0.5 * sensor.height_px])
    K0 = np.array([[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]])
    n_dist = 12 if flags & cv2.CALIB_THIN_PRISM_MODEL else 8 if flags & cv2.CALIB_RATIONAL_MODEL else 5
    D0 = np.zeros(n_dist)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        rms, K, D, rvecs, tvecs, sd_int, _, _ = cv2.calibrateCameraExtended(
            obj, img, (sensor.width_px, sensor.height_px), K0, D0, flags=flags, criteria=criteria
        )
    except cv2.error as e:
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else "failed"
        raise ExternalError(f"cv2.calibrateCamera: {msg}") from None
    D = np.asarray(D, float).reshape(-1)
    names12 = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
    params = {"fx_px": K[0, 0], "fy_px": K[1, 1], "cx_px": K[0, 2], "cy_px": K[1, 2]}
    params |= dict(zip(names12, D[:12]))
    lens = lens_from_dict("opencv", {k: float(v) for k, v in params.items()})
    R = np.stack([cv2.Rodrigues(np.asarray(r, float))[0] for r in rvecs])
    t = np.stack([np.asarray(v, float).reshape(3) for v in tvecs])
    pids = np.array(sorted({int(i) for a in ids for i in a}), np.int64)
    return OpenCVRun(
        lens=lens,
        sensor=sensor,
        images=tuple(used),
        R_cw=R,
        t_m=t,
        target_ids=tuple(ids),
        pixels_px=tuple(pix),
        point_ids=pids,
        xyz_m=np.array([xyz[int(i)] for i in pids], float).reshape(-1, 3),
        rms_px=float(rms),
        sigma_intrinsics=np.asarray(sd_int, float).reshape(-1),
        left_out=tuple(left),
    )


# ---- the comparison table ---------------------------------------------------------------------


def comparison_rows(folder: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of ``folder/external.csv`` (none when absent), as written."""
    p = Path(folder) / "external.csv"
    if not p.is_file():
        return []
    with open(p, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _own_rows(d: Path, *, score: Callable[[Path, Path], dict] | None = None) -> list[dict[str, Any]]:
    """facadebench's own adjustments in ``d`` (``d/*/adjustment.json``), scored alike."""
    rows = []
    for adj in sorted(p.parent for p in d.glob("*/adjustment.json")):
        t0 = time.perf_counter()
        evaluation, ok, reason = _safe_score(adj, d)
        n = _figure(evaluation, "poses.n_images") if evaluation else None
        n_all = len(list((d / "images").glob("*.png")))
        rows.append(
            _row(
                f"facadebench ({adj.name})",
                adj,
                ok=ok,
                reason=reason,
                registered="" if n is None else f"{n}/{n_all}",
                evaluation=evaluation,
                seconds=time.perf_counter() - t0,
            )
        )
    return rows


def add_row(d: str | os.PathLike, row: Mapping[str, Any], *, score_own: bool = True) -> None:
    """Replace the tool's row in ``external.csv`` (adding it), refresh facadebench's own rows
    (scored again with ``score_own``, else kept as they are), and write both tables."""
    d = Path(d)
    kept = [
        r
        for r in comparison_rows(d)
        if r["tool"] != row["tool"] and not (score_own and r["tool"].startswith("facadebench"))
    ]
    rows = (_own_rows(d) if score_own else []) + kept + [dict(row)]
    order = {"facadebench": 0, "COLMAP": 1, "OpenCV": 2}
    rows.sort(key=lambda r: order.get(r["tool"].split(" ")[0], 3))
    write_comparison(d, rows)


def _cell(v: Any, *, digits: int | None = 4) -> str:
    """A table cell: empty for None; floats with ``digits`` significant digits (None: ``repr``,
    the CSV's exact round trip)."""
    if v is None or v == "":
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return repr(v) if digits is None else f"{v:.{digits}g}"
    return str(v)


def write_comparison(folder: str | os.PathLike, rows: Sequence[Mapping[str, Any]]) -> tuple[Path, Path]:
    """Write ``external.csv`` (:data:`TABLE_COLUMNS`) and ``external.md`` (the same figures, with
    units) into ``folder``, atomically."""
    d = Path(folder)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TABLE_COLUMNS)
    for r in rows:
        w.writerow([_cell(r.get(c), digits=None) for c in TABLE_COLUMNS])
    csv_path = atomic_write_text(d / "external.csv", buf.getvalue())
    head = (
        ["tool", "registered"] + [f"{label} [{u}]" if u else label for _, _, u, label in FIGURES] + ["note"]
    )
    lines = [
        f"# Other tools on {d.name}, scored against the same truth",
        "",
        "Each row: `facadebench evaluate RESULT --truth DIR` (docs/evaluate.md): camera poses after "
        "the alignment named (a similarity on the camera centres for a result in its own datum, "
        "none for one in the survey's), intrinsics as the projection difference over the sensor, "
        "points by target id or as distances to the true surface. Empty: not applicable.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        note = _cell(r.get("reason"))
        ok = r.get("ok")
        if ok in (False, "no", "False") and not note:
            note = "failed"
        cells = [_cell(r.get("tool")), _cell(r.get("registered"))] + [
            _cell(_num(r.get(f[0]))) for f in FIGURES
        ]
        lines.append("| " + " | ".join(cells + [note.replace("|", "/")]) + " |")
    md_path = atomic_write_text(d / "external.md", "\n".join(lines) + "\n")
    return csv_path, md_path


def _num(v: Any) -> Any:
    """A CSV cell back as a number where it is one (the rows read from external.csv are text)."""
    if isinstance(v, str):
        try:
            f = float(v)
        except ValueError:
            return v
        return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() else f
    return v
