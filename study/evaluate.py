"""Compare results with the truth of an image set, through gauge-invariant quantities
(docs/evaluate.md).

* :func:`evaluate_result`: any result (an adjustment folder, a COLMAP model text or binary, a
  points CSV: :func:`load_result`) in one :class:`Evaluation`: camera poses
  (:func:`evaluate_poses`), the camera against the truth lens (:func:`evaluate_intrinsics`),
  target points by id (:func:`evaluate_points`) or a feature cloud's distance to the rendered
  surface (:func:`evaluate_surface`), after a similarity on the camera centres or the points;
  :func:`write_evaluation` writes ``evaluation.json`` and the plots: what ``facadebench
  evaluate RESULT`` prints and writes.
* :func:`evaluate_points`: estimated object coordinates (ours or another tool's) against
  ``truth/targets.csv`` at the check points: errors per axis and in 3-D (RMSE, max), and,
  where σ are given, the normalised estimation error squared (NEES) per point and its mean
  (3 for a consistent 3-D estimate). A result in a free datum is first aligned to the truth by
  a 7-parameter similarity transform over *all* common points (then only the shape is judged).
* :func:`evaluate_observations`: image observations from any detector against
  ``truth/image_points.csv``: detection rate, wrong identities, centre error RMS and bias.
* :func:`evaluate`: a result's check-point errors in one call (the Python API's figure).

Readers (thin wrappers of :mod:`facadebench.formats`, which owns the files):
:func:`read_points_csv` (:mod:`formats.points`: ``target_id,x_m,y_m,z_m[,sigma_x_m,sigma_y_m,
sigma_z_m][,role]``), :func:`read_colmap_points` (a COLMAP model, text or binary, whose
POINT3D_ID is the target id), :func:`read_truth_targets`, :func:`read_truth_image_points`,
:func:`read_truth_camera`, :func:`read_truth_body` (one body of several), :func:`read_truth_poses`, :func:`read_truth_scene`. Each raises
:class:`EvaluateError` with a one-line message naming the file and the problem.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from facadebench.camera import LensModel, Sensor
from facadebench.formats import colmap as colmap_format
from facadebench.formats.cameras import CameraFile, read_camera_file, read_camera_set
from facadebench.formats.image_points import read_image_points
from facadebench.formats.manifest import check_image_set
from facadebench.formats.observations import read_observations
from facadebench.formats.points import PointSet, read_points
from facadebench.formats.table import FormatError
from facadebench.formats.targets import read_targets
from facadebench.scenes.scene import Scene

__all__ = [
    "EvaluateError",
    "PointSet",
    "PointEvaluation",
    "ObservationEvaluation",
    "read_points_csv",
    "read_colmap_points",
    "read_truth_targets",
    "read_truth_image_points",
    "check_truth_file",
    "similarity_transform",
    "evaluate_points",
    "evaluate_observations",
    "evaluate",
    "load_result_points",
    "image_set_of",
    "CameraComparison",
    "evaluate_camera",
    "MISMATCH_FRACTION",
    "SURFACE_HISTOGRAM_MM",
    "SURFACE_WITHIN_MM",
    "Similarity",
    "PoseScore",
    "IntrinsicsScore",
    "SurfaceScore",
    "LoadedResult",
    "Evaluation",
    "read_truth_body",
    "read_truth_camera",
    "read_truth_poses",
    "read_truth_scene",
    "evaluate_poses",
    "evaluate_intrinsics",
    "evaluate_surface",
    "ids_are_targets",
    "check_target_ids",
    "load_result",
    "evaluate_result",
    "evaluation_folder",
    "write_evaluation",
]


class EvaluateError(Exception):
    """An expected failure of evaluation (missing truth, malformed or mismatched file)."""


@dataclass(frozen=True)
class PointEvaluation:
    n_check: int
    aligned: bool  # a similarity transform was applied (free datum)
    rmse_m: tuple[float, float, float]  # per axis X, Y, Z
    rmse_3d_m: float
    max_3d_m: float
    mean_sigma_m: tuple[float, float, float] | None  # predicted, RMS over the check points
    mean_sp_m: float | None  # RMS of Sp = sqrt(Sx^2 + Sy^2 + Sz^2)
    nees: np.ndarray | None  # per check point
    mean_nees: float | None
    ids: np.ndarray
    errors_m: np.ndarray  # (n_check, 3)


@dataclass(frozen=True)
class ObservationEvaluation:
    n_truth_visible: int
    n_found: int  # observations matching a visible truth point (image, id)
    n_wrong_id: int  # observations whose (image, id) is not a truth point of that image
    detection_rate: float
    rms_px: float
    bias_px: tuple[float, float]
    max_px: float
    errors_px: np.ndarray  # (n_found, 2)


# ------------------------------------------------------------------------------ readers


def read_points_csv(path: str | os.PathLike) -> PointSet:
    """Target coordinates from a points CSV (:func:`formats.points.read_points`: ``target_id,
    x_m,y_m,z_m`` and optionally σ, covariances and ``role``); at least one point."""
    try:
        pts = read_points(path)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    if not len(pts.ids):
        raise EvaluateError(f"{path}: no points")
    return pts


def read_colmap_points(path: str | os.PathLike) -> PointSet:
    """The points of a COLMAP model, text or binary (its folder or one of its files);
    POINT3D_ID must be the target id."""
    try:
        pts = colmap_format.read_colmap_points(path)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    if not len(pts.ids):
        raise EvaluateError(f"{pts.source}: no points")
    return pts


def _truth_dir(image_set) -> Path:
    d = Path(image_set) / "truth"
    if not (d / "targets.csv").is_file():
        raise EvaluateError(
            f"{image_set}: has no truth/targets.csv; evaluate needs an image set "
            "rendered by facadebench (its truth)"
        )
    return d


def check_truth_file(image_set: str | os.PathLike, name: str, *, accept_changed: bool = False) -> None:
    """Refuse a truth file (``truth/<name>``) that differs from the image set's
    ``manifest.json`` (:class:`EvaluateError`, one line) unless ``accept_changed``."""
    try:
        check_image_set(Path(image_set), [f"truth/{name}"], accept_changed=accept_changed)
    except FormatError as e:
        raise EvaluateError(str(e)) from None


def read_truth_targets(image_set: str | os.PathLike, *, accept_changed: bool = False) -> PointSet:
    """The true targets of an image set (``truth/targets.csv``) as a :class:`PointSet`;
    checked against the manifest (:func:`check_truth_file`)."""
    path = _truth_dir(image_set) / "targets.csv"
    check_truth_file(image_set, "targets.csv", accept_changed=accept_changed)
    try:
        t = read_targets(path)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    return PointSet(ids=t.target_id, xyz_m=t.xyz_m, source=str(path))


def read_truth_image_points(
    image_set: str | os.PathLike, *, accept_changed: bool = False
) -> dict[tuple[str, int], tuple[float, float, bool]]:
    """``truth/image_points.csv``: ``(image, target_id) -> (col_px, row_px, visible)``;
    checked against the manifest (:func:`check_truth_file`)."""
    path = _truth_dir(image_set) / "image_points.csv"
    check_truth_file(image_set, "image_points.csv", accept_changed=accept_changed)
    try:
        p = read_image_points(path)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    return {
        (im, int(t)): (float(c), float(r), bool(v))
        for im, t, c, r, v in zip(p.image, p.target_id, p.col_px, p.row_px, p.visible)
    }


# ------------------------------------------------------------------------------ evaluation


def similarity_transform(src: ArrayLike, dst: ArrayLike) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991). src, dst (N, 3), N >= 3.

    Returns ``(s, R, t)``.
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(b.T @ a / len(src))
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / (a**2).sum(axis=1).mean())
    t = mu_d - s * R @ mu_s
    return s, R, t


def evaluate_points(
    est: PointSet, truth: PointSet, *, align: bool = False, check_ids: Iterable[int] | None = None
) -> PointEvaluation:
    """Check-point errors of ``est`` against ``truth`` (module docstring).

    Check points: ``check_ids`` if given, else the points whose role is ``check`` when roles
    are given, else every common point. ``align``: fit a similarity over all common points
    first (for a free-network result or another tool's datum).
    """
    t_index = {int(i): k for k, i in enumerate(truth.ids)}
    unknown = [int(i) for i in est.ids if int(i) not in t_index]
    if unknown:
        raise EvaluateError(
            f"{est.source or 'points'}: target {unknown[0]} is not in the truth "
            f"({truth.source}); is this the result of another image set?"
        )
    e_idx = np.arange(len(est.ids))
    X_t_all = truth.xyz_m[[t_index[int(i)] for i in est.ids]]
    X_e_all = est.xyz_m
    scale = 1.0
    if align:
        if len(est.ids) < 3:
            raise EvaluateError(f"{est.source}: fewer than 3 points; cannot align a similarity")
        s, R, t = similarity_transform(X_e_all, X_t_all)
        X_e_all = (s * (R @ X_e_all.T)).T + t
        scale = s
    if check_ids is not None:
        sel = np.isin(est.ids, np.asarray(list(check_ids), int))
    elif est.roles is not None:
        sel = est.roles == "check"
    else:
        sel = np.ones(len(est.ids), bool)
    if not sel.any():
        raise EvaluateError(f"{est.source or 'points'}: no check points to evaluate")
    idx = e_idx[sel]
    err = X_e_all[idx] - X_t_all[idx]
    rmse = np.sqrt((err**2).mean(axis=0))
    d3 = np.linalg.norm(err, axis=1)
    nees = mean_sigma = mean_sp = None
    if est.sigma_m is not None:
        if est.cov_m2 is not None:
            C = est.cov_m2[idx]
        else:
            C = np.stack([np.diag(s**2) for s in est.sigma_m[idx]])
        C = C * scale**2
        nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(C), err)
        sig = est.sigma_m[idx] * scale
        mean_sigma = tuple(float(v) for v in np.sqrt((sig**2).mean(axis=0)))
        mean_sp = float(np.sqrt((sig**2).sum(axis=1).mean()))
    return PointEvaluation(
        n_check=int(sel.sum()),
        aligned=align,
        rmse_m=tuple(float(v) for v in rmse),
        rmse_3d_m=float(np.sqrt((d3**2).mean())),
        max_3d_m=float(d3.max()),
        mean_sigma_m=mean_sigma,
        mean_sp_m=mean_sp,
        nees=nees,
        mean_nees=None if nees is None else float(nees.mean()),
        ids=est.ids[idx],
        errors_m=err,
    )


def evaluate_observations(
    path: str | os.PathLike,
    image_set: str | os.PathLike,
    *,
    match_px: float = 3.0,
    accept_changed: bool = False,
) -> ObservationEvaluation:
    """Observations CSV (``image,target_id,col_px,row_px``) against the truth image points.

    An observation is a wrong identity when its (image, id) is no truth point of that image,
    or when it lies more than ``match_px`` from that truth point (another target's position).
    ``accept_changed``: use truth files that differ from the manifest (:func:`check_truth_file`).
    """
    truth = read_truth_image_points(image_set, accept_changed=accept_changed)
    try:
        obs = read_observations(path, sigma_px_required=False, allow_duplicates=True)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    images = {k[0] for k in truth}
    foreign = sorted(set(obs.image) - images)
    if foreign:
        raise EvaluateError(
            f"{path}: image {foreign[0]!r} is not in the image set {image_set} "
            f"(it has {', '.join(sorted(images))})"
        )
    errs, wrong = [], 0
    for im, tid, col, row in zip(obs.image, obs.target_id, obs.col_px, obs.row_px):
        key = (im, int(tid))
        q = (float(col), float(row))
        if key not in truth:
            wrong += 1
            continue
        c, rr, _ = truth[key]
        if math.hypot(q[0] - c, q[1] - rr) > match_px:
            wrong += 1
            continue
        errs.append((q[0] - c, q[1] - rr))
    e = np.array(errs, float).reshape(-1, 2)
    n_vis = sum(1 for v in truth.values() if v[2])
    return ObservationEvaluation(
        n_truth_visible=n_vis,
        n_found=len(e),
        n_wrong_id=wrong,
        detection_rate=len(e) / n_vis if n_vis else float("nan"),
        rms_px=float(np.sqrt((e**2).sum(axis=1).mean())) if len(e) else float("nan"),
        bias_px=tuple(float(v) for v in e.mean(axis=0)) if len(e) else (float("nan"),) * 2,
        max_px=float(np.linalg.norm(e, axis=1).max()) if len(e) else float("nan"),
        errors_px=e,
    )


def load_result_points(result: str | os.PathLike, *, free: bool = False) -> tuple[PointSet, bool]:
    """Points of a result: an adjustment folder (its points.csv), a points CSV, or a COLMAP
    model, text or binary (its folder or one of its files). Returns (points, align) where align
    is true for a COLMAP model or a free-network adjustment (or when ``free``)."""
    import json

    p = Path(result)
    if p.is_dir() and (p / "points.csv").is_file():
        align = free
        try:
            meta = json.loads((p / "adjustment.json").read_text())
            align = align or meta.get("inputs", {}).get("datum") == "free" or meta.get("datum") == "free"
        except (OSError, ValueError):
            pass
        return read_points_csv(p / "points.csv"), align
    if colmap_format.colmap_model_folder(p) is not None:
        return read_colmap_points(p), True
    if p.is_file():
        return read_points_csv(p), free
    raise EvaluateError(f"{result}: neither an adjustment folder, a points CSV nor a COLMAP model")


def image_set_of(result: str | os.PathLike) -> Path:
    """The image set an adjustment folder read (``adjustment.json``: inputs.directory).

    ``adjust`` writes the path resolved.  An older file's relative
    path was relative to the folder the adjustment ran in, usually an ancestor of the
    adjustment folder: it is looked up from the working directory, then from the adjustment
    folder and each of its ancestors, and the first candidate holding ``truth/`` is taken.
    """
    import json

    p = Path(result)
    try:
        meta = json.loads((p / "adjustment.json").read_text())
        stored = Path(meta["inputs"]["directory"])
    except (OSError, ValueError, KeyError, TypeError):
        raise EvaluateError(
            f"{result}: no adjustment.json naming its image set; give --truth IMAGE_SET"
        ) from None
    return _resolve_relative_image_set(stored, p)


def _resolve_relative_image_set(stored: Path, adjustment: Path) -> Path:
    if stored.is_absolute():
        return stored
    here = adjustment.resolve()
    for base in (Path.cwd(), here, *here.parents):
        if (base / stored / "truth").is_dir():
            return base / stored
    return stored


def evaluate(
    result: str | os.PathLike,
    *,
    truth: str | os.PathLike | None = None,
    free: bool = False,
    accept_changed: bool = False,
) -> PointEvaluation:
    """A result's check-point errors against the truth (what ``facadebench evaluate`` prints).

    ``result``: an adjustment folder (its ``points.csv``; a free-datum adjustment is aligned
    by a similarity first), a points CSV or a COLMAP text model (always aligned).  ``truth``:
    the image set whose ``truth/targets.csv`` holds the exact coordinates; default the image
    set an adjustment folder read (its ``adjustment.json``).  ``free``: align the result by a
    similarity over all common points first.  Check points: the points whose role is
    ``check`` where the result gives roles, else every common point.  Errors in metres, in
    the object frame of docs/conventions.md.  Raises :class:`EvaluateError` (one line), also
    for a truth file that differs from the image set's manifest unless ``accept_changed``.
    """
    points, align = load_result_points(result, free=free)
    image_set = image_set_of(result) if truth is None else truth
    return evaluate_points(points, read_truth_targets(image_set, accept_changed=accept_changed), align=align)


@dataclass(frozen=True)
class CameraComparison:
    """Estimated camera parameters against the truth lens (only where the models match)."""

    model: str
    rows: tuple[dict, ...]  # name, treatment, truth, estimate, sigma, error, z (= error / sigma)
    max_abs_z: float  # over the free and weighted parameters


def evaluate_camera(
    adjustment_dir: str | os.PathLike,
    image_set: str | os.PathLike,
    *,
    accept_changed: bool = False,
    camera: int = 0,
) -> CameraComparison | None:
    """The adjustment's camera ``camera`` (index into ``adjustment.json``'s ``cameras``)
    against its body in ``truth/cameras.json`` (:func:`formats.cameras.read_camera_set`; the
    body's id is the adjustment's ``inputs.cameras[camera]`` for a set of several bodies, else
    the one camera; checked against the manifest, :func:`check_truth_file`).

    None when the adjustment's lens model differs from the truth's (no like-for-like
    comparison exists; compare projections instead).
    """
    import json

    try:
        doc = json.loads((Path(adjustment_dir) / "adjustment.json").read_text())
        est = doc["cameras"][camera]
        body = (doc.get("inputs") or {}).get("cameras", [None] * (camera + 1))[camera]
    except (OSError, ValueError, KeyError, IndexError):
        raise EvaluateError(f"{adjustment_dir}: no adjustment.json with a camera {camera}") from None
    tpath = _truth_dir(image_set) / "cameras.json"
    truths = _read_truth_cameras(image_set, read_camera_set, accept_changed=accept_changed).cameras
    if body is None and len(truths) != 1:
        raise EvaluateError(f"{adjustment_dir}: adjustment.json names no camera body; {tpath} has several")
    truth = (truths[body] if body is not None else next(iter(truths.values()))).lens
    if est.get("model") != truth.name:
        return None
    true_params = truth.to_dict()
    rows, zs = [], []
    for p in est["parameters"]:
        t = float(true_params[p["name"]])
        e = float(p["estimate"])
        sig = p.get("sigma")
        z = (e - t) / sig if p["treatment"] != "fixed" and sig else float("nan")
        if math.isfinite(z):
            zs.append(abs(z))
        rows.append(
            {
                "name": p["name"],
                "treatment": p["treatment"],
                "truth": t,
                "estimate": e,
                "sigma": sig,
                "error": e - t,
                "z": z,
            }
        )
    return CameraComparison(model=est["model"], rows=tuple(rows), max_abs_z=max(zs) if zs else float("nan"))


# ------------------------------------------------------------------------- any tool's result
#
# evaluate_result: poses, intrinsics and points of any result (an adjustment, a COLMAP model
# text or binary, a points CSV) against the truth of an image set, as one Evaluation.

#: A result whose ids are all target ids is refused as mismatched when the median 3-D error
#: after a similarity fitted on its points exceeds this fraction of the target field's RMS
#: extent: a reconstruction good enough to score errs far less (1 % of a 10 m field is 10 cm),
#: a permutation of the ids errs by the order of the field itself.
MISMATCH_FRACTION = 0.02
#: the edges (mm) of the surface-distance histogram's bins (signed), beyond them the tails
SURFACE_HISTOGRAM_MM = tuple(float(v) for v in np.linspace(-5.0, 5.0, 41))
#: points within this unsigned distance of the surface count as on it (mm)
SURFACE_WITHIN_MM = 1.0


@dataclass(frozen=True)
class Similarity:
    """``X_truth ≈ scale · R · X_result + t`` (object frame, metres); ``how``: ``similarity_on_
    centres``, ``similarity_on_points`` or ``none`` (the identity)."""

    scale: float
    R: np.ndarray  # (3, 3)
    t_m: np.ndarray  # (3,)
    how: str = "none"

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3), "none")

    def points(self, xyz_m: np.ndarray) -> np.ndarray:
        """``xyz_m`` (n, 3) in the result's datum -> the truth's."""
        return (self.scale * (self.R @ np.asarray(xyz_m, float).reshape(-1, 3).T)).T + self.t_m

    def rotation_deg(self) -> float:
        return float(np.degrees(_angle(self.R)))


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _fit_similarity(src: np.ndarray, dst: np.ndarray, how: str) -> Similarity | None:
    """A similarity from ≥ 3 non-collinear correspondences, else None."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if len(src) < 3:
        return None
    sv = np.linalg.svd(src - src.mean(0), compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        return None
    s, R, t = similarity_transform(src, dst)
    return Similarity(s, R, t, how)


@dataclass(frozen=True)
class PoseScore:
    """Camera poses against the truth, per common image (``names``), in the truth's frame
    after ``alignment``: ``centre_errors_m`` (n, 3) result − truth, ``rotation_errors_deg``
    (n,) the angle of ``R_truthᵀ R_result``; their RMS and maximum; ``scale_error``: the
    result's scale relative to the truth's minus 1, from a similarity fitted on the camera
    centres (fitted even where it is not applied; NaN with fewer than three non-collinear
    centres)."""

    names: tuple[str, ...]
    centre_errors_m: np.ndarray
    rotation_errors_deg: np.ndarray
    centre_rmse_m: float
    centre_max_m: float
    rotation_rmse_deg: float
    rotation_max_deg: float
    scale_error: float
    alignment: str


def _image_key(name: str, truth_names: Iterable[str]) -> str | None:
    names = set(truth_names)
    if name in names:
        return name
    stem = Path(name).stem
    return stem if stem in names else None


def evaluate_poses(
    est: dict[str, tuple[np.ndarray, np.ndarray]],
    truth: dict[str, tuple[np.ndarray, np.ndarray]],
    *,
    align: bool = True,
    transform: Similarity | None = None,
    source: str = "result",
) -> PoseScore:
    """Poses ``est`` (image name -> ``(X0_m (3,), R_wc (3, 3))``, photogrammetric frame,
    docs/conventions.md) against ``truth`` (the same, by station; a result's image name
    matches a station by itself or by its stem, ``ST1.png`` -> ``ST1``).

    ``transform``: the result-to-truth similarity to apply (e.g. one fitted on the points);
    else ``align`` fits one on the camera centres (≥ 3 images, not on a line), else the
    result's own datum is scored as it is.  An aligned rotation is ``R · R_wc``.
    :class:`EvaluateError` when no image matches.
    """
    pairs = [(n, k) for n in est if (k := _image_key(n, truth)) is not None]
    if not pairs:
        raise EvaluateError(
            f"{source}: none of its images ({', '.join(sorted(est)[:3])}, ...) is an image of the truth "
            f"({', '.join(sorted(truth))}); is this the result of another image set?"
        )
    C_e = np.array([est[n][0] for n, _ in pairs], float)
    C_t = np.array([truth[k][0] for _, k in pairs], float)
    fit = _fit_similarity(C_e, C_t, "similarity_on_centres")
    scale_error = (1.0 / fit.scale - 1.0) if fit is not None else math.nan
    if transform is None:
        if align and fit is None:
            raise EvaluateError(
                f"{source}: {len(pairs)} image(s), fewer than 3 centres off a line; cannot align "
                "a similarity on the camera centres (score it with --no-align)"
            )
        transform = fit if align else Similarity.identity()
    C_a = transform.points(C_e)
    err = C_a - C_t
    rot = np.array([np.degrees(_angle(truth[k][1].T @ (transform.R @ est[n][1]))) for n, k in pairs], float)
    d = np.linalg.norm(err, axis=1)
    return PoseScore(
        names=tuple(k for _, k in pairs),
        centre_errors_m=err,
        rotation_errors_deg=rot,
        centre_rmse_m=float(np.sqrt(np.mean(d * d))),
        centre_max_m=float(d.max()),
        rotation_rmse_deg=float(np.sqrt(np.mean(rot * rot))),
        rotation_max_deg=float(rot.max()),
        scale_error=float(scale_error),
        alignment=transform.how,
    )


@dataclass(frozen=True)
class IntrinsicsScore:
    """A result's lens against the truth lens of an image set.

    ``proj_diff_rms_px`` / ``proj_diff_max_px``: the projection difference over the whole
    sensor (:func:`facadebench.study.distortion_stats.proj_diff`: the truth's rays of a dense
    pixel grid through both lenses, after the implied rotation when ``model_rotation``);
    ``pixels`` (n, 2) and ``diff_px`` (n, 2) the grid and the difference (for the heat map);
    ``focal_error_px``: result − truth focal length; ``principal_point_error_px`` (2,): result −
    truth pixel of the optical axis (col, row)."""

    model: str
    truth_model: str
    proj_diff_rms_px: float
    proj_diff_max_px: float
    focal_error_px: float
    principal_point_error_px: tuple[float, float]
    implied_rotation_deg: float
    model_rotation: bool
    pixels: np.ndarray
    diff_px: np.ndarray


def read_truth_camera(image_set: str | os.PathLike, *, accept_changed: bool = False) -> CameraFile:
    """The truth camera of an image set (``truth/cameras.json``: a
    :class:`facadebench.formats.cameras.CameraFile`), checked against the manifest."""
    return _read_truth_cameras(image_set, read_camera_file, accept_changed=accept_changed)


def _read_truth_cameras(image_set, reader, *, accept_changed: bool):
    """``reader`` (a :mod:`facadebench.formats.cameras` reader) of the image set's
    ``truth/cameras.json``, checked against the manifest; its errors as :class:`EvaluateError`."""
    tpath = _truth_dir(image_set) / "cameras.json"
    check_truth_file(image_set, "cameras.json", accept_changed=accept_changed)
    try:
        return reader(tpath)
    except ValueError as e:
        raise EvaluateError(str(e)) from None


def read_truth_body(
    image_set: str | os.PathLike,
    *,
    sensor: Sensor,
    camera: str | None = None,
    accept_changed: bool = False,
) -> CameraFile:
    """The truth camera body of an image set (``truth/cameras.json``, checked against the
    manifest) that a result's camera on ``sensor`` is to be scored against: the named body
    ``camera``; else the only body; else the only body with ``sensor``'s size in pixels.
    :class:`EvaluateError` (one line) when the name is unknown or the choice is ambiguous."""
    tpath = _truth_dir(image_set) / "cameras.json"
    bodies = _read_truth_cameras(image_set, read_camera_set, accept_changed=accept_changed).cameras
    if camera is not None:
        if camera not in bodies:
            raise EvaluateError(f"{tpath}: no camera {camera!r}; its cameras are {', '.join(bodies)}")
        return bodies[camera]
    if len(bodies) == 1:
        return next(iter(bodies.values()))
    size = (sensor.width_px, sensor.height_px)
    same = [cid for cid, c in bodies.items() if (c.sensor.width_px, c.sensor.height_px) == size]
    if len(same) == 1:
        return bodies[same[0]]
    raise EvaluateError(
        f"{tpath}: {len(same) or 'none'} of its cameras ({', '.join(bodies)}) have a "
        f"{size[0]} x {size[1]} px sensor; name the body the result's camera is to be scored against"
    )


def read_truth_poses(
    image_set: str | os.PathLike, *, accept_changed: bool = False
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The true exterior orientations of an image set (``truth/cameras.json``): station ->
    ``(X0_m, R_wc)``; checked against the manifest."""
    from facadebench.formats.cameras import read_camera_poses

    return _read_truth_cameras(image_set, read_camera_poses, accept_changed=accept_changed)


def evaluate_intrinsics(
    lens: LensModel,
    sensor: Sensor,
    truth_folder: str | os.PathLike,
    *,
    model_rotation: bool = True,
    columns: int = 61,
    accept_changed: bool = False,
    truth_camera: str | None = None,
) -> IntrinsicsScore:
    """``lens`` (any registered model, on ``sensor``) against the truth lens of the image set
    ``truth_folder`` (parametric or traced): no conversion, both project the same rays
    (:class:`IntrinsicsScore`).  ``model_rotation``: fit the implied rotation first (a
    principal point trades against the exterior orientation's rotation; docs/evaluate.md).
    An image set of several camera bodies: ``truth_camera`` names the body (its id in
    ``truth/cameras.json``); None: the one body whose sensor has ``sensor``'s size in pixels.
    ``sensor`` must have the truth body's size (:class:`EvaluateError` else, and when several
    bodies have that size and none is named)."""
    from facadebench.study.distortion_stats import proj_diff

    truth = read_truth_body(truth_folder, sensor=sensor, camera=truth_camera, accept_changed=accept_changed)
    ts = truth.sensor
    if (sensor.width_px, sensor.height_px) != (ts.width_px, ts.height_px):
        raise EvaluateError(
            f"camera: its sensor is {sensor.width_px} x {sensor.height_px} px, the truth's "
            f"({truth_folder}) {ts.width_px} x {ts.height_px} px; give the camera of this image set"
        )
    pd = proj_diff(lens, truth.lens, sensor=ts, columns=columns, implied_rotation=model_rotation)
    pp_e = np.array(lens.pinhole_components(0.0, 0.0, -1.0, sensor=ts), float)
    pp_t = np.array(truth.lens.pinhole_components(0.0, 0.0, -1.0, sensor=ts), float)
    return IntrinsicsScore(
        model=lens.name,
        truth_model=truth.lens.name,
        proj_diff_rms_px=pd.rms_px,
        proj_diff_max_px=pd.max_px,
        focal_error_px=float(lens.focal_px(ts) - truth.lens.focal_px(ts)),
        principal_point_error_px=(float(pp_e[0] - pp_t[0]), float(pp_e[1] - pp_t[1])),
        implied_rotation_deg=float(np.degrees(np.linalg.norm(pd.implied_rotation_rad))),
        model_rotation=model_rotation,
        pixels=pd.pixels,
        diff_px=pd.diff_px,
    )


@dataclass(frozen=True)
class SurfaceScore:
    """A feature cloud against the true rendered surface (:mod:`facadebench.study.surface`):
    ``distance_m`` (n,) signed (+ in front, toward the cameras); the median and 95th
    percentile of the unsigned distance, the fraction within :data:`SURFACE_WITHIN_MM`, and a
    histogram of the signed distance (``histogram_edges_mm`` (B+1,), ``histogram_counts`` (B,),
    ``below`` / ``above``: the points beyond its ends)."""

    n: int
    distance_m: np.ndarray
    median_m: float
    p95_m: float
    fraction_within_1mm: float
    histogram_edges_mm: tuple[float, ...]
    histogram_counts: tuple[int, ...]
    below: int
    above: int


def evaluate_surface(xyz_m: ArrayLike, scene: Scene) -> SurfaceScore:
    """The points ``xyz_m`` (n, 3) m (truth frame) against the rendered surface of ``scene``."""
    from facadebench.study.surface import surface_signed_distance_m

    d = surface_signed_distance_m(scene, xyz_m)
    if not len(d):
        raise EvaluateError("feature cloud: no points")
    a = np.abs(d)
    mm = 1e3 * d
    edges = np.array(SURFACE_HISTOGRAM_MM)
    counts, _ = np.histogram(mm, bins=edges)
    return SurfaceScore(
        n=len(d),
        distance_m=d,
        median_m=float(np.median(a)),
        p95_m=float(np.percentile(a, 95)),
        fraction_within_1mm=float(np.mean(a <= SURFACE_WITHIN_MM * 1e-3)),
        histogram_edges_mm=tuple(float(v) for v in edges),
        histogram_counts=tuple(int(c) for c in counts),
        below=int(np.sum(mm < edges[0])),
        above=int(np.sum(mm > edges[-1])),
    )


def ids_are_targets(points: PointSet, truth: PointSet) -> bool:
    """Whether every id of ``points`` is a target id of ``truth`` (at least 3 points)."""
    return len(points.ids) >= 3 and bool(np.all(np.isin(points.ids, truth.ids)))


def check_target_ids(points: PointSet, truth: PointSet, *, truth_name: str = "the truth") -> None:
    """Refuse (:class:`EvaluateError`, one line) points whose ids are target ids but whose
    positions do not fit the targets: the median 3-D error after a similarity fitted on them
    beyond :data:`MISMATCH_FRACTION` of the target field's RMS extent."""
    t_index = {int(i): k for k, i in enumerate(truth.ids)}
    X_t = truth.xyz_m[[t_index[int(i)] for i in points.ids]]
    sim = _fit_similarity(points.xyz_m, X_t, "similarity_on_points")
    if sim is None:
        return
    med = float(np.median(np.linalg.norm(sim.points(points.xyz_m) - X_t, axis=1)))
    extent = float(np.sqrt(np.mean(np.sum((X_t - X_t.mean(0)) ** 2, axis=1))))
    if med > MISMATCH_FRACTION * extent:
        raise EvaluateError(
            f"{points.source or 'points'}: its point ids look like target ids but the points do not match "
            f"the targets of {truth_name} (median error {1e3 * med:.0f} mm after a similarity, "
            f"{100 * med / extent:.0f} % of the target field's extent); a feature cloud numbered from 1? "
            f"number its points above {int(truth.ids.max())} to score it as a feature cloud"
        )


@dataclass(frozen=True)
class LoadedResult:
    """A result read for evaluation: ``kind`` (``adjustment``, ``colmap``, ``points``), its
    target-id or feature ``points`` (object frame of its datum, m), ``poses`` (image name ->
    ``(X0_m, R_wc)``, photogrammetric frame; empty when it has none), its ``lens`` on ``sensor``
    (None when it has no camera), ``free``: a free-datum adjustment (aligned on its points),
    ``image_set``: the image set it names (an adjustment's); ``cameras``: every distinct camera
    ``(name, lens, sensor)`` where it has several (a COLMAP model with one camera per image,
    COLMAP's default), ``lens`` is the first."""

    kind: str
    path: Path
    points: PointSet | None
    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    lens: LensModel | None
    sensor: Sensor | None
    free: bool = False
    image_set: Path | None = None
    cameras: tuple[tuple[str, LensModel, Sensor], ...] = ()


def _load_adjustment(p: Path, *, free: bool) -> LoadedResult:
    import json

    from facadebench.camera import lens_from_dict
    from facadebench.scenes import frames

    points, align = load_result_points(p, free=free)
    try:
        meta = json.loads((p / "adjustment.json").read_text())
    except (OSError, ValueError):
        meta = {}
    lens = sensor = None
    cams = meta.get("cameras") or []
    if cams:
        c = cams[0]
        try:
            lens = lens_from_dict(c["model"], {q["name"]: float(q["estimate"]) for q in c["parameters"]})
            s = c["sensor"]
            sensor = Sensor(int(s["width_px"]), int(s["height_px"]), float(s["pixel_pitch_mm"]))
        except (KeyError, TypeError, ValueError) as e:
            raise EvaluateError(f"{p / 'adjustment.json'}: cameras[0]: not a readable camera ({e})") from None
    poses = {}
    for im in meta.get("images") or []:
        try:
            opk = np.radians(np.asarray(im["opk_deg"], float))
            poses[str(im["image"])] = (
                np.asarray(im["X0_m"], float).reshape(3),
                frames.rotation_from_opk(*opk),
            )
        except (KeyError, TypeError, ValueError):
            raise EvaluateError(f"{p / 'adjustment.json'}: images: needs image, X0_m and opk_deg") from None
    image_set = None
    try:
        image_set = image_set_of(p)
    except EvaluateError:
        pass
    return LoadedResult("adjustment", p, points, poses, lens, sensor, free=align, image_set=image_set)


def _load_colmap(folder: Path) -> LoadedResult:
    from facadebench.camera import lens_from_colmap_camera
    from facadebench.scenes import frames

    try:
        model = colmap_format.read_colmap_model(folder)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    where = colmap_format.colmap_model_folder(folder) or folder
    lenses = []
    used = {im.camera_id for im in model.images}
    for c in model.cameras:
        if used and c.camera_id not in used:
            continue
        try:
            lens = lens_from_colmap_camera(c.model, c.params)
        except ValueError as e:
            raise EvaluateError(f"{where}: cameras: camera {c.camera_id}: {e}") from None
        # COLMAP knows no pixel pitch: the lenses it holds are in pixels
        lenses.append((f"camera {c.camera_id}", lens, Sensor(c.width_px, c.height_px, 1.0)))
    distinct: dict = {}
    for n, lens, sen in lenses:  # identical cameras count once (the first names them)
        distinct.setdefault((lens.name, tuple(lens.to_vector()), sen.width_px, sen.height_px), (n, lens, sen))
    lenses = list(distinct.values())
    lens, sensor = (lenses[0][1], lenses[0][2]) if lenses else (None, None)
    poses = {}
    for im in model.images:
        X0, R_wc = frames.photo_pose_from_colmap(R_cw=frames.rotation_from_quaternion(im.qvec), t=im.tvec)
        poses[im.name] = (np.asarray(X0, float), np.asarray(R_wc, float))
    pts = PointSet(ids=model.point_id, xyz_m=model.xyz_m, source=str(where))
    return LoadedResult(
        "colmap", where, pts if len(pts.ids) else None, poses, lens, sensor, cameras=tuple(lenses)
    )


def _load_camera_file(p: Path) -> LoadedResult:
    """An OpenCV camera YAML or a Metashape calibration XML: a camera only (scored as
    intrinsics; the pitch, which neither needs for its pixels, is taken as 1 mm where the file
    has none: evaluate_intrinsics projects on the truth's sensor)."""
    from facadebench.formats.metashape_xml import read_metashape_xml
    from facadebench.formats.opencv_yaml import read_opencv_yaml

    try:
        if p.suffix.lower() == ".xml":
            cal = read_metashape_xml(p)
            return LoadedResult("metashape", p, None, {}, cal.lens, cal.sensor(1.0))
        cam = read_opencv_yaml(p, pixel_pitch_mm=1.0)
        return LoadedResult("opencv", p, None, {}, cam.lens, cam.sensor)
    except FormatError as e:
        raise EvaluateError(str(e)) from None


def load_result(result: str | os.PathLike, *, free: bool = False) -> LoadedResult:
    """Read a result for :func:`evaluate_result`: an adjustment folder (``adjustment.json``,
    ``points.csv``), a COLMAP model (text or binary: its folder or one of its files), an OpenCV
    camera YAML (``.yml``, ``.yaml``) or Metashape calibration XML (``.xml``) or a points CSV.  :class:`EvaluateError` (one line) for anything else."""
    p = Path(result)
    if p.is_dir() and (p / "points.csv").is_file():
        return _load_adjustment(p, free=free)
    if colmap_format.colmap_model_folder(p) is not None:
        return _load_colmap(p)
    if p.is_file() and p.suffix.lower() in (".yml", ".yaml", ".xml"):
        return _load_camera_file(p)
    if p.is_file():
        return LoadedResult("points", p, read_points_csv(p), {}, None, None, free=free)
    raise EvaluateError(
        f"{result}: neither an adjustment folder, a COLMAP model (cameras, images, points3D as .txt "
        "or .bin) nor a points CSV"
    )


@dataclass(frozen=True)
class Evaluation:
    """Everything :func:`evaluate_result` scored (None where a figure does not apply):
    ``alignment`` (``similarity_on_centres``, ``similarity_on_points`` or ``none``) and its
    ``transform``; ``poses``, ``intrinsics`` (of the camera farthest from the truth where the
    result has several: all in ``cameras``), ``points`` (by target id), ``surface`` (a feature
    cloud)."""

    result: str
    kind: str
    truth: str
    alignment: str
    transform: Similarity
    poses: PoseScore | None
    intrinsics: IntrinsicsScore | None
    points: PointEvaluation | None
    surface: SurfaceScore | None
    #: every camera's score where the result has several (``intrinsics``: the worst of them)
    cameras: tuple[tuple[str, IntrinsicsScore], ...] = ()

    def to_json(self) -> dict:
        """The figures as JSON (docs/evaluate.md lists the keys; null where one does not apply)."""

        def num(v, k=1.0):
            return None if v is None or not math.isfinite(float(v)) else float(v) * k

        ps, it, pt, sf = self.poses, self.intrinsics, self.points, self.surface
        return {
            "result": self.result,
            "kind": self.kind,
            "truth": self.truth,
            "alignment": self.alignment,
            "transform": {
                "scale": self.transform.scale,
                "rotation_deg": self.transform.rotation_deg(),
                "translation_m": [float(v) for v in self.transform.t_m],
            },
            "poses": {
                "n_images": None if ps is None else len(ps.names),
                "centre_rmse_mm": None if ps is None else num(ps.centre_rmse_m, 1e3),
                "centre_max_mm": None if ps is None else num(ps.centre_max_m, 1e3),
                "rotation_rmse_deg": None if ps is None else num(ps.rotation_rmse_deg),
                "rotation_max_deg": None if ps is None else num(ps.rotation_max_deg),
                "scale_error": None if ps is None else num(ps.scale_error),
                "per_image": []
                if ps is None
                else [
                    {
                        "image": n,
                        "centre_error_mm": [1e3 * float(v) for v in ps.centre_errors_m[k]],
                        "rotation_error_deg": float(ps.rotation_errors_deg[k]),
                    }
                    for k, n in enumerate(ps.names)
                ],
            },
            "intrinsics": {
                "model": None if it is None else it.model,
                "truth_model": None if it is None else it.truth_model,
                "proj_diff_rms_px": None if it is None else num(it.proj_diff_rms_px),
                "proj_diff_max_px": None if it is None else num(it.proj_diff_max_px),
                "focal_error_px": None if it is None else num(it.focal_error_px),
                "principal_point_error_px": None if it is None else list(it.principal_point_error_px),
                "implied_rotation_deg": None if it is None else num(it.implied_rotation_deg),
                "n_cameras": (len(self.cameras) or 1) if it is not None else 0,
                "per_camera": [
                    {
                        "camera": name,
                        "model": sc.model,
                        "proj_diff_rms_px": num(sc.proj_diff_rms_px),
                        "proj_diff_max_px": num(sc.proj_diff_max_px),
                        "focal_error_px": num(sc.focal_error_px),
                        "principal_point_error_px": list(sc.principal_point_error_px),
                    }
                    for name, sc in self.cameras
                ],
            },
            "points": {
                "n": pt.n_check if pt is not None else (sf.n if sf is not None else None),
                "rmse_mm": None if pt is None else num(pt.rmse_3d_m, 1e3),
                "rmse_xyz_mm": None if pt is None else [1e3 * v for v in pt.rmse_m],
                "max_mm": None if pt is None else num(pt.max_3d_m, 1e3),
                "mean_nees": None if pt is None else num(pt.mean_nees),
                "surface_distance_median_mm": None if sf is None else num(sf.median_m, 1e3),
                "surface_distance_p95_mm": None if sf is None else num(sf.p95_m, 1e3),
                "fraction_within_1mm": None if sf is None else sf.fraction_within_1mm,
                "surface_histogram": None
                if sf is None
                else {
                    "edges_mm": list(sf.histogram_edges_mm),
                    "counts": list(sf.histogram_counts),
                    "below": sf.below,
                    "above": sf.above,
                },
            },
        }


def evaluate_result(
    result_path: str | os.PathLike,
    *,
    truth_folder: str | os.PathLike | None = None,
    align: bool = True,
    free: bool = False,
    accept_changed: bool = False,
    model_rotation: bool = True,
) -> Evaluation:
    """Score any result (:func:`load_result`) against the truth of the image set
    ``truth_folder`` (default: the one an adjustment names) in the truth's object frame.

    Alignment (``align``): an adjustment as :func:`evaluate` does (a similarity on its points
    when its datum is free, else none); another result by a similarity on its camera centres
    when it has poses, else on its target points; ``align=False``: the result's own datum as it
    is (its datum and scale errors show).  Points whose ids are target ids are scored by id
    (refused when they do not match the targets, :func:`check_target_ids`); others are a
    feature cloud, scored by their signed distance to the rendered surface (the image set's
    ``scene.toml``).  The camera: :func:`evaluate_intrinsics`.  :class:`EvaluateError` (one line).
    """
    res = load_result(result_path, free=free)
    image_set = Path(truth_folder) if truth_folder is not None else res.image_set
    if image_set is None:
        raise EvaluateError(f"{result_path}: no image set recorded with it; give --truth IMAGE_SET")
    truth_pts = read_truth_targets(image_set, accept_changed=accept_changed)
    by_id = res.points is not None and (res.kind != "colmap" or ids_are_targets(res.points, truth_pts))
    if by_id and res.kind == "colmap":
        check_target_ids(res.points, truth_pts, truth_name=str(image_set))
    truth_poses = read_truth_poses(image_set, accept_changed=accept_changed) if res.poses else {}

    transform = Similarity.identity()
    points_fit = False  # evaluate_points fits the similarity on the points itself
    if align:
        if res.kind == "adjustment" or (not res.poses and by_id):
            points_fit = res.kind != "adjustment" or res.free
        elif res.poses:
            pairs = [(n, k) for n in res.poses if (k := _image_key(n, truth_poses)) is not None]
            fit = _fit_similarity(
                np.array([res.poses[n][0] for n, _ in pairs], float).reshape(-1, 3),
                np.array([truth_poses[k][0] for _, k in pairs], float).reshape(-1, 3),
                "similarity_on_centres",
            )
            if fit is None:
                raise EvaluateError(
                    f"{result_path}: {len(pairs)} image(s) of the truth, fewer than 3 centres off a line; "
                    "cannot align a similarity on the camera centres (score it with --no-align)"
                )
            transform = fit
    if points_fit:
        if res.points is None or len(res.points.ids) < 3:
            raise EvaluateError(f"{result_path}: fewer than 3 points; cannot align a similarity")
        t_index = {int(i): k for k, i in enumerate(truth_pts.ids)}
        unknown = [int(i) for i in res.points.ids if int(i) not in t_index]
        if not unknown:
            X_t = truth_pts.xyz_m[[t_index[int(i)] for i in res.points.ids]]
            transform = _fit_similarity(res.points.xyz_m, X_t, "similarity_on_points") or transform

    points = surface = None
    if res.points is not None and by_id:
        if points_fit or transform.how == "none":
            points = evaluate_points(res.points, truth_pts, align=points_fit)
        else:
            moved = _moved_points(res.points, transform)
            points = evaluate_points(moved, truth_pts)
    elif res.points is not None:
        surface = evaluate_surface(
            transform.points(res.points.xyz_m), read_truth_scene(image_set, accept_changed=accept_changed)
        )
    poses = None
    if res.poses:
        poses = evaluate_poses(
            res.poses, truth_poses, transform=transform, align=False, source=str(result_path)
        )
    per_camera = ()
    cams = res.cameras or (() if res.lens is None else (("camera", res.lens, res.sensor),))
    if cams:
        per_camera = tuple(
            (
                name,
                evaluate_intrinsics(
                    lens, sensor, image_set, model_rotation=model_rotation, accept_changed=accept_changed
                ),
            )
            for name, lens, sensor in cams
        )
    # several cameras: the headline figures are those of the camera farthest from the truth
    intrinsics = max((sc for _, sc in per_camera), key=lambda sc: sc.proj_diff_rms_px, default=None)
    return Evaluation(
        result=str(result_path),
        kind=res.kind,
        truth=str(image_set),
        alignment=transform.how,
        transform=transform,
        poses=poses,
        intrinsics=intrinsics,
        points=points,
        surface=surface,
        cameras=tuple((name, sc) for name, sc in per_camera) if len(per_camera) > 1 else (),
    )


def _moved_points(pts: PointSet, sim: Similarity) -> PointSet:
    """``pts`` in the truth's datum: positions by the similarity, covariances (where given)
    rotated and scaled."""
    cov = pts.cov_m2
    if cov is None and pts.sigma_m is not None:
        cov = np.stack([np.diag(v**2) for v in pts.sigma_m])
    if cov is not None:
        cov = sim.scale**2 * np.einsum("ij,njk,lk->nil", sim.R, cov, sim.R)
    return PointSet(
        ids=pts.ids,
        xyz_m=sim.points(pts.xyz_m),
        sigma_m=None if cov is None else np.sqrt(np.einsum("nii->ni", cov)),
        cov_m2=cov,
        roles=pts.roles,
        source=pts.source,
    )


def read_truth_scene(image_set: str | os.PathLike, *, accept_changed: bool = False) -> Scene:
    """The scene an image set was rendered from (its ``scene.toml``, checked against the
    manifest)."""
    from facadebench.scenes.scene import SceneError, load_scene

    p = Path(image_set) / "scene.toml"
    if not p.is_file():
        raise EvaluateError(
            f"{image_set}: has no scene.toml; scoring a feature cloud needs the scene of an image set "
            "rendered by facadebench"
        )
    try:
        check_image_set(Path(image_set), ["scene.toml"], accept_changed=accept_changed)
    except FormatError as e:
        raise EvaluateError(str(e)) from None
    try:
        return load_scene(str(p))
    except SceneError as e:
        raise EvaluateError(str(e)) from None


def evaluation_folder(result: str | os.PathLike) -> Path:
    """Where ``evaluation.json`` goes by default: into a result folder, beside a result file."""
    p = Path(result)
    return p.parent if p.is_file() else p


def write_evaluation(ev: Evaluation, folder: str | os.PathLike) -> list[Path]:
    """Write ``evaluation.json`` (:meth:`Evaluation.to_json`) and the plots that apply into
    ``folder``, each atomically: ``evaluation_poses.png`` (centre and rotation errors per
    image), ``evaluation_proj_diff.png`` (the projection difference's length over the sensor,
    px), ``evaluation_surface.png`` (the signed surface distances, mm).  Returns the paths."""
    from facadebench.formats.evaluation import EVALUATION_FILE, write_evaluation_json
    from facadebench.formats.figures import pyplot, write_figure

    folder = Path(folder)
    out = [write_evaluation_json(folder / EVALUATION_FILE, ev.to_json())]
    plt = pyplot()
    if ev.poses is not None:
        ps = ev.poses
        fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.2))
        x = np.arange(len(ps.names))
        a.bar(x, 1e3 * np.linalg.norm(ps.centre_errors_m, axis=1))
        a.set_ylabel("centre error [mm]")
        b.bar(x, ps.rotation_errors_deg, color="tab:orange")
        b.set_ylabel("rotation error [°]")
        for ax in (a, b):
            ax.set_xticks(x, ps.names, rotation=90, fontsize=7)
        fig.suptitle(f"camera poses against the truth (alignment: {ev.alignment})")
        out.append(write_figure(fig, folder / "evaluation_poses.png"))
    if ev.intrinsics is not None:
        it = ev.intrinsics
        g = it.pixels
        cols, rows = np.unique(g[:, 0]), np.unique(g[:, 1])
        mag = np.hypot(it.diff_px[:, 0], it.diff_px[:, 1]).reshape(len(rows), len(cols))
        fig, ax = plt.subplots(figsize=(6, 4.2))
        im = ax.imshow(mag, origin="upper", extent=(cols[0], cols[-1], rows[-1], rows[0]), cmap="viridis")
        fig.colorbar(im, ax=ax, label="|projection difference| [px]")
        ax.set_xlabel("col [px]")
        ax.set_ylabel("row [px]")
        ax.set_title(
            f"{it.model} against the truth ({it.truth_model}): RMS {it.proj_diff_rms_px:.3g} px, "
            f"max {it.proj_diff_max_px:.3g} px",
            fontsize=9,
        )
        out.append(write_figure(fig, folder / "evaluation_proj_diff.png"))
    if ev.surface is not None:
        sf = ev.surface
        fig, ax = plt.subplots(figsize=(6, 3.2))
        e = np.array(sf.histogram_edges_mm)
        ax.bar(e[:-1], sf.histogram_counts, width=np.diff(e), align="edge")
        ax.set_xlabel("signed distance to the true surface [mm] (+: in front)")
        ax.set_ylabel("points")
        ax.set_title(
            f"{sf.n} points: median |d| {1e3 * sf.median_m:.3g} mm, 95 % {1e3 * sf.p95_m:.3g} mm; "
            f"{sf.below} below, {sf.above} above the range",
            fontsize=9,
        )
        out.append(write_figure(fig, folder / "evaluation_surface.png"))
    return out
