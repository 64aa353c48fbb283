"""Compare results with the truth of an image set, through gauge-invariant quantities.

* :func:`evaluate_points`: estimated object coordinates (ours or another tool's) against
  ``truth/targets.csv`` at the check points: errors per axis and in 3-D (RMSE, max), and,
  where σ are given, the normalised estimation error squared (NEES) per point and its mean
  (3 for a consistent 3-D estimate). A result in a free datum is first aligned to the truth by
  a 7-parameter similarity transform over *all* common points (then only the shape is judged).
* :func:`evaluate_observations`: image observations from any detector against
  ``truth/image_points.csv``: detection rate, wrong identities, centre error RMS and bias.
* :func:`evaluate`: a result (an adjustment folder, a points CSV or a COLMAP model) against
  the truth of its image set in one call: what ``facadebench evaluate RESULT`` prints.

Readers (thin wrappers of :mod:`facadebench.formats`, which owns the files):
:func:`read_points_csv` (:mod:`formats.points`: ``target_id,x_m,y_m,z_m[,sigma_x_m,sigma_y_m,
sigma_z_m][,role]``), :func:`read_colmap_points` (a COLMAP ``points3D.txt`` whose POINT3D_ID
is the target id), :func:`read_truth_targets`, :func:`read_truth_image_points`. Each raises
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

from facadebench.formats import colmap as colmap_format
from facadebench.formats.cameras import read_camera_set
from facadebench.formats.image_points import read_image_points
from facadebench.formats.manifest import check_image_set
from facadebench.formats.observations import read_observations
from facadebench.formats.points import PointSet, read_points
from facadebench.formats.table import FormatError
from facadebench.formats.targets import read_targets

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
    """A COLMAP text model's ``points3D.txt`` (or its folder); POINT3D_ID must be the target id."""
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
    text model (folder with points3D.txt, or the file). Returns (points, align) where align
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
    if (p.is_dir() and (p / "points3D.txt").is_file()) or p.name == "points3D.txt":
        return read_colmap_points(p), True
    if p.is_file():
        return read_points_csv(p), free
    raise EvaluateError(f"{result}: neither an adjustment folder, a points CSV nor a COLMAP text model")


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
    check_truth_file(image_set, "cameras.json", accept_changed=accept_changed)
    try:
        truths = read_camera_set(tpath).cameras
    except ValueError as e:
        raise EvaluateError(str(e)) from None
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
