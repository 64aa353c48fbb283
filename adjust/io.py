"""Files in, files out: the adjustment as a stage of the pipeline (``facadebench adjust``).

Inputs, in an image-set folder ``DIR`` (nothing is read from ``DIR/truth/``):

``observations.csv``
    ``image,target_id,col_px,row_px,sigma_px`` (+ any further columns, ignored): one row per
    (image, target); pixels in the convention of docs/conventions.md; ``sigma_px`` the a-priori
    σ of each coordinate.
``camera_nominal.json``
    the nominal camera, what a user knows before calibration::

        {"name": "APS-C 24 MP, 20 mm lens", "model": "brown",
         "width_px": 6000, "height_px": 4000, "pixel_pitch_mm": 0.00392,
         "params": {"c_mm": 20.0},
         "sigma": {"k1_per_mm2": 1e-4}}

    ``model``: a registered lens model of facadebench.camera (``brown``, ``opencv``, ...);
    ``params``: its parameters by name — omitted ones are 0, except the model's
    ``required_params`` (brown ``c_mm``; opencv ``fx_px``, ``fy_px``, ``cx_px``, ``cy_px``);
    ``sigma`` (optional): a prior σ per parameter or group name, making it a weighted
    observation of its nominal value (``0`` fixes it), applied after the ``ap`` choice.
``survey/control_points.csv``
    ``target_id,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m`` (old names ``sx_m,sy_m,sz_m`` still
    read): surveyed control coordinates with their σ (``0``: held fixed).
``scene.toml`` (optional)
    the resolved scene; needed only to select a *named* control case (its target ids).

Outputs, in ``OUT`` (each file atomically: temp file + ``os.replace``; a failed adjustment
writes ``adjustment.json`` only, with ``ok: false``, its reason and cause, and removes the other
files of an earlier run): ``adjustment.json`` (summary, statistics, camera parameters with σ, t-tests
and correlations, exterior orientations with σ, convergence history), ``points.csv``
(``target_id,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m,sp_m,role,cxy_m2,cxz_m2,cyz_m2``; σ
a-posteriori, i.e. scaled by σ0;
role ``control`` — its surveyed coordinates entered the adjustment — or ``check``; in a free
network every point is ``check``), ``residuals.csv`` (per observation: projection − measurement,
redundancy numbers, Baarda w, flag) and ``report.md``. Every file is read and written by its
module of :mod:`facadebench.formats`.

Every malformed input and every failed adjustment raises :class:`AdjustError` with a one-line
message naming the file (and line or field) or the cause.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from facadebench.camera import Sensor
from facadebench.formats.cameras import read_camera_file, read_camera_set
from facadebench.formats.control_points import ControlPoints, read_control_points
from facadebench.formats.observations import ObservationTable, read_observations
from facadebench.formats.points import PointSet, write_points
from facadebench.formats.residuals import Residuals, write_residuals
from facadebench.formats.table import FormatError
from facadebench.scenes.io import atomic_write_text, sha256_file

from .initial import InitialValueError, initial_values
from .problem import Camera, Images, Observations, Points, Problem, ap_sigma
from .results import AdjustmentResult
from .solver import SolverOptions, adjust

__all__ = [
    "AdjustError",
    "ap_by_body",
    "check_inputs",
    "read_camera",
    "input_hashes",
    "run_adjustment",
    "write_outputs",
    "write_failure",
]

OUTPUT_FILES = ("adjustment.json", "points.csv", "residuals.csv", "report.md")


class AdjustError(Exception):
    """An expected failure of the adjust stage, with a one-line message for the user."""


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def _observations(path: Path) -> ObservationTable:
    try:
        obs = read_observations(path)
    except FormatError as e:
        raise AdjustError(str(e)) from None
    if not len(obs):
        raise AdjustError(f"{path}: no observations")
    return obs


def _control_points(path: Path) -> ControlPoints:
    try:
        return read_control_points(path)
    except FormatError as e:
        raise AdjustError(str(e)) from None


def input_hashes(
    directory: str | os.PathLike,
    *,
    control: str | None = None,
    control_points: str | os.PathLike | None = None,
) -> dict[str, str | None]:
    """SHA-256 of the files an adjustment of ``directory`` reads (name -> hex digest):
    ``observations.csv``, ``camera_nominal.json``, the control-points file (when given) and
    ``scene.toml`` (when a named ``control`` case is used).  Recorded in ``adjustment.json``
    (``inputs.sha256``) so that a rerun can tell whether a result is still current."""
    d = Path(directory)
    files = {"observations.csv": d / "observations.csv", "camera_nominal.json": d / "camera_nominal.json"}
    if control_points is not None:
        files["control_points"] = Path(control_points)
    if control is not None:
        files["scene.toml"] = d / "scene.toml"
    return {k: sha256_file(p) if p.is_file() else None for k, p in files.items()}


def read_camera(path: str | os.PathLike) -> dict[str, Any]:
    """``camera_nominal.json`` -> ``{"name", "lens", "sensor", "sigma": {name: σ}}``
    (:func:`formats.cameras.read_camera_file`; :class:`AdjustError` on bad input)."""
    try:
        cam = read_camera_file(path)
    except ValueError as e:
        raise AdjustError(str(e)) from None
    return {"name": cam.name, "lens": cam.lens, "sensor": cam.sensor, "sigma": dict(cam.sigma)}


# --------------------------------------------------------------------------------------------
# building the problem
# --------------------------------------------------------------------------------------------


def ap_by_body(
    ap: str | Iterable[str] | Mapping[str, Any] | None,
    bodies: Sequence[str],
    *,
    known: Sequence[str] | None = None,
) -> dict[str, str | tuple[str, ...] | None]:
    """The self-calibration choice of each camera body: ``{body id: choice}`` for ``bodies``
    (the ids of the adjusted images' bodies, ``camera_nominal.json``).

    ``ap``: one choice for every body (``"brown"``, ``"auto"``, ``"c,radial"``, a list of group
    names, None), or per body: ``"cam0=brown,tele=none"`` — ``BODY=CHOICE`` items, where the
    comma-separated items without ``=`` after one continue its group list
    (``"cam0=c,principal_point,tele=none"``) and those before the first ``BODY=`` are the
    choice of every body not named (``"brown,tele=none"``) — or a mapping ``{body: choice}``.
    A per-body choice must name every body of ``bodies`` unless a choice for the others is
    given first.  ``known``: every body id of the image set (default ``bodies``); a known body
    without adjusted images may be named and is ignored.  :class:`AdjustError` (one line,
    naming ``--ap``, the body and the fix) on an unknown or repeated body or a missing choice.
    """
    known = list(known if known is not None else bodies)
    have = ", ".join(known)
    default: Any = None
    if isinstance(ap, Mapping):
        per = {str(k): v for k, v in ap.items()}
        default_given = False
    elif isinstance(ap, str) and "=" in ap:
        per, tokens, current = {}, [], None
        for item in (t.strip() for t in ap.split(",")):
            if not item:
                continue
            name, eq, value = item.partition("=")
            if eq:
                name, value = name.strip(), value.strip()
                if name in per:
                    raise AdjustError(
                        f"--ap: body {name!r} is given twice; give each body once, e.g. {name}=none"
                    )
                if not value:
                    raise AdjustError(f"--ap: body {name!r}: give a choice after '=', e.g. {name}=brown")
                per[name], current = [value], name
            elif current is None:
                tokens.append(item)
            else:
                per[current].append(item)
        per = {k: ",".join(v) for k, v in per.items()}
        default_given = bool(tokens)
        default = ",".join(tokens) if tokens else None
    else:
        one = ap if isinstance(ap, str) or ap is None else tuple(ap)  # an iterable read once
        return dict.fromkeys(bodies, one)
    for name in per:
        if name not in known:
            raise AdjustError(
                f"--ap: body {name!r} is not a camera body of these images ({have}); "
                f"name one of them, e.g. --ap {known[0]}=brown"
            )
    out: dict[str, str | tuple[str, ...] | None] = {}
    for b in bodies:
        if b in per:
            v = per[b]
            out[b] = v if isinstance(v, str) or v is None else tuple(v)
        elif default_given:
            out[b] = default
        else:
            raise AdjustError(
                f"--ap: body {b!r} has no choice; add {b}=CHOICE or give the other bodies' choice first "
                f"(e.g. --ap none,{next(iter(per), b)}=brown)"
            )
    return out


def _per_body(ap: object) -> bool:
    """Whether an ``ap`` choice is given per body (a mapping, or ``BODY=CHOICE`` items)."""
    return isinstance(ap, Mapping) or (isinstance(ap, str) and "=" in ap)


def _ap_prior_by_body(
    ap_prior: Mapping[str, float] | None, bodies: Sequence[str], *, known: Sequence[str]
) -> dict[str, dict[str, float]]:
    """``--ap-sigma``'s ``{NAME: σ}`` for every body and ``{BODY:NAME: σ}`` for one body ->
    ``{body id: {NAME: σ}}`` (the body's own entries after the common ones)."""
    common = {k: v for k, v in (ap_prior or {}).items() if ":" not in k}
    out = {b: dict(common) for b in bodies}
    for key, v in (ap_prior or {}).items():
        if ":" not in key:
            continue
        body, _, name = (t.strip() for t in key.partition(":"))
        if body not in known:
            raise AdjustError(
                f"--ap-sigma: body {body!r} (in {key!r}) is not a camera body of these images "
                f"({', '.join(known)}); use BODY:NAME=σ with one of them"
            )
        if body in out:
            out[body][name] = v
    return out


def _split_names(images) -> list[str] | None:
    if images is None:
        return None
    if isinstance(images, str):
        images = images.split(",")
    out = [s.strip() for s in images if s.strip()]
    return out or None


def _control_case_ids(directory: Path, name: str) -> list[int]:
    from facadebench.scenes.loader import SceneError
    from facadebench.scenes.scene import load_scene

    path = directory / "scene.toml"
    if not path.is_file():
        raise AdjustError(
            f"{directory}: control case {name!r} needs the image set's scene.toml (not found); "
            "give a control-points file instead"
        )
    try:
        scene = load_scene(str(path))
        case = scene.control_case(name)
    except SceneError as e:
        raise AdjustError(str(e)) from None
    except KeyError as e:
        raise AdjustError(f"{path}: {e.args[0]}") from None
    return list(case.target_ids)


def _dot_radius_m(directory: Path) -> float:
    """The targets' dot radius (m) of the image set's scene.toml (the eccentricity correction)."""
    from facadebench.scenes.loader import SceneError
    from facadebench.scenes.scene import load_scene

    path = directory / "scene.toml"
    if not path.is_file():
        raise AdjustError(
            f"{path}: not found; the eccentricity correction needs the image set's scene.toml "
            "(its targets.dot_radius_m); run without --eccentricity"
        )
    try:
        return float(load_scene(str(path)).targets.dot_radius_m)
    except SceneError as e:
        raise AdjustError(str(e)) from None


def check_inputs(
    directory: str | os.PathLike,
    *,
    sensor: Sensor | Mapping[str, Sensor],
    images: list[str],
    control: str | None = None,
    control_points: str | os.PathLike | None = None,
    accept_changed: bool = False,
) -> None:
    """Refuse inputs that break the image set's promises (:class:`AdjustError`, one line):

    * a file the adjustment reads that differs from ``manifest.json`` (``camera_nominal.json``,
      the control points, ``scene.toml``), unless ``accept_changed``;
    * observations measured in images other than the manifest's (their inputs record,
      ``observations.inputs.json``), unless ``accept_changed``;
    * an image (of ``images``) whose size (in the inputs record, else of ``images/<name>.png``)
      is not the camera's (``sensor``: width_px x height_px, or by image name for a set of
      several camera bodies), always.

    A folder without a manifest or observations without an inputs record promise nothing.
    """
    from facadebench.formats.manifest import (
        check_image_set,
        check_observation_inputs,
        png_size_px,
        read_observation_inputs,
        require_unchanged,
    )

    d = Path(directory)
    rels = ["camera_nominal.json"] + (["scene.toml"] if control is not None else [])
    if control_points is not None:
        cp = Path(control_points).resolve()
        if cp.is_relative_to(d.resolve()):
            rels.append(cp.relative_to(d.resolve()).as_posix())
    try:
        manifest = check_image_set(d, rels, accept_changed=accept_changed)
        stale = check_observation_inputs(d / "observations.csv", manifest=manifest)
        require_unchanged(d, stale, accept_changed=accept_changed, fix="run `facadebench detect` again")
        record = read_observation_inputs(d / "observations.csv")
    except FormatError as e:
        raise AdjustError(str(e)) from None

    def want_of(name: str) -> tuple[int, int]:
        sn = sensor[name] if isinstance(sensor, Mapping) else sensor
        return (int(sn.width_px), int(sn.height_px))

    if record is not None:
        sizes = record.image_sizes()
        files = {k: v["file"] for k, v in record.images.items()}
    else:  # observations of another tool: the image set's PNGs, if there are any
        files = {n: f"images/{n}.png" for n in images}
        sizes = {n: png_size_px(d / f) for n, f in files.items()}
    for name in images:
        want = want_of(name)
        if sizes.get(name) is not None and sizes[name] != want:
            w, h = sizes[name]
            raise AdjustError(
                f"{d / 'camera_nominal.json'}: the camera is {want[0]} x {want[1]} px but image {name} "
                f"({files[name]}) is {w} x {h} px; give the camera of these images"
            )


def build_problem(
    directory: str | os.PathLike,
    *,
    images: str | Sequence[str] | None = None,
    control: str | None = None,
    control_points: str | os.PathLike | None = None,
    ap: str | Iterable[str] | None = "brown",
    datum: str = "control",
    ap_prior: Mapping[str, float] | None = None,
    accept_changed: bool = False,
    camera: str | os.PathLike | None = None,
) -> tuple[Problem, dict[str, Any]]:
    """Read the inputs of ``directory`` and build the :class:`Problem` with initial values.

    ``ap``: the self-calibration choice, for every body or per body (:func:`ap_by_body`);
    ``ap_prior``: ``{parameter or group: σ}`` a-priori σ on camera parameters, applied after the
    camera file's ``sigma`` (``{"BODY:NAME": σ}``: that body's only).  ``info["ap_by_camera"]``
    is ``{body id: choice}`` of the problem's cameras, in their order.  ``camera``: a camera file to start from instead of
    ``directory/camera_nominal.json`` (e.g. another lens model's printed prior: the distortion
    study; the image set's own file is still checked).  Returns ``(problem, info)`` with ``info`` describing the inputs
    (files, control ids, initial-value log).  Raises :class:`AdjustError`; the inputs are first
    checked against the image set's records (:func:`check_inputs`; ``accept_changed`` uses
    changed files).
    """
    d = Path(directory)
    if not d.is_dir():
        raise AdjustError(f"{d}: no such folder")
    obs = _observations(d / "observations.csv")
    try:  # one camera, or one per body of a set of several (each image names its own)
        cam_set = read_camera_set(Path(camera) if camera is not None else d / "camera_nominal.json")
    except ValueError as e:
        raise AdjustError(str(e)) from None
    names = _split_names(images)
    all_names = list(dict.fromkeys(obs.image))
    if names is None:
        names = all_names
    else:
        bad = [n for n in names if n not in all_names]
        if bad:
            raise AdjustError(
                f"{d / 'observations.csv'}: no observations of image {bad[0]!r}; images are "
                f"{', '.join(all_names)}"
            )
        if len(set(names)) != len(names):
            raise AdjustError(f"images: an image is named twice: {','.join(names)}")
    body_of = [cam_set.camera_of(n) for n in names]
    bodies = [c for c in cam_set.cameras if c in body_of]  # the bodies of these images, file order
    cam_of_image = np.array([bodies.index(c) for c in body_of], np.int64)
    cams = [cam_set.cameras[c] for c in bodies]
    sel = np.isin(np.array(obs.image), names)
    img_index = {n: k for k, n in enumerate(names)}
    image = np.array([img_index[n] for n, s in zip(obs.image, sel) if s], np.int64)
    tid = obs.target_id[sel]
    ids = np.unique(tid)

    # control
    cp_path = Path(control_points) if control_points is not None else d / "survey" / "control_points.csv"
    ctrl_ids = None
    cp = None
    # a free network uses the control only for initial values (when there is a file)
    if datum == "control" or control is not None or control_points is not None or cp_path.is_file():
        cp = _control_points(cp_path)
    check_inputs(
        d,
        sensor=cams[0].sensor
        if len(cams) == 1
        else {n: cam_set.cameras[c].sensor for n, c in zip(names, body_of)},
        images=names,
        control=control,
        control_points=cp_path if cp is not None else None,
        accept_changed=accept_changed,
    )
    if cp is not None:
        if control is not None:
            ctrl_ids = _control_case_ids(d, control)
            missing = [i for i in ctrl_ids if i not in set(cp.target_id.tolist())]
            if missing:
                raise AdjustError(
                    f"{cp_path}: control case {control!r}: target {missing[0]} is not in the file"
                )
            cp = cp.select(np.isin(cp.target_id, ctrl_ids))
        ids = np.union1d(ids, cp.target_id)
    K = len(ids)
    observed = np.full((K, 3), np.nan)
    psig = np.full((K, 3), np.inf)
    if cp is not None and len(cp):
        k = np.searchsorted(ids, cp.target_id)
        observed[k] = cp.xyz_m
        psig[k] = cp.sigma_m
    point = np.searchsorted(ids, tid)
    pixel = obs.pixel_px[sel]
    sigma_px = obs.sigma_px[sel]
    cov_px2 = obs.covariance_px2()[sel]  # NaN rows: isotropic sigma_px

    # the cameras (one per body) and the self-calibration choice of each
    known = list(cam_set.cameras)
    choice = ap_by_body(ap, bodies, known=known)
    prior = _ap_prior_by_body(ap_prior, bodies, known=known)
    per_body = _per_body(ap)
    sigs = []
    for b, c in zip(bodies, cams):
        try:
            sigs.append(ap_sigma(c.lens, choice[b], weighted={**c.sigma, **prior[b]}))
        except ValueError as e:
            if per_body or len(bodies) > 1:
                raise AdjustError(f"--ap: body {b!r} ({c.lens.name} lens): {e}") from None
            raise AdjustError(f"ap: {e}") from None
    cameras = tuple(
        Camera(lens=c.lens, sensor=c.sensor, sigma=sig, name=c.name) for c, sig in zip(cams, sigs)
    )

    # initial values
    try:
        iv = initial_values(
            image=image,
            point=point,
            pixel=pixel,
            n_images=len(names),
            n_points=K,
            lens_of_image=lambda m: cams[cam_of_image[m]].lens,
            sensor_of_image=lambda m: cams[cam_of_image[m]].sensor,
            control_xyz=np.where(np.isfinite(psig).all(axis=1)[:, None], observed, np.nan),
            names=names,
            ids=ids,
        )
    except InitialValueError as e:
        # a structural fault (datum defect, a weak point or image) explains more than the
        # failed resection it causes: report it first
        from .solver import check_problem

        dummy = Problem(
            observations=Observations(image, point, pixel, sigma_px, cov_px2),
            images=Images(
                names=tuple(names),
                camera=cam_of_image,
                X0=np.zeros((len(names), 3)),
                opk=np.zeros((len(names), 3)),
            ),
            cameras=cameras,
            points=Points(
                ids=ids, xyz=np.where(np.isfinite(observed), observed, 0.0), observed=observed, sigma=psig
            ),
            datum=datum,
        )
        reason = check_problem(dummy)[0]
        if reason:
            raise AdjustError(f"adjustment failed: {reason}") from None
        raise AdjustError(f"initial values: {e}") from None
    xyz = np.where(np.isfinite(iv.xyz), iv.xyz, np.nan)
    unknown = ~np.all(np.isfinite(xyz), axis=1)
    xyz = np.where(unknown[:, None], np.nanmean(xyz, axis=0) if np.any(~unknown) else 0.0, xyz)
    problem = Problem(
        observations=Observations(image, point, pixel, sigma_px, cov_px2),
        images=Images(names=tuple(names), camera=cam_of_image, X0=iv.eo[:, :3], opk=iv.eo[:, 3:]),
        cameras=cameras,
        points=Points(ids=ids, xyz=xyz, observed=observed, sigma=psig),
        datum=datum,
    )
    info = {
        "directory": str(d.resolve()),  # resolved: evaluate finds it from any folder
        "images": names,
        "control": control,
        "control_points": str(cp_path) if cp is not None else None,
        "sha256": input_hashes(d, control=control, control_points=cp_path if cp is not None else None),
        "control_ids": [int(i) for i in ids[np.isfinite(psig).any(axis=1)]] if cp is not None else [],
        "ap": ap
        if isinstance(ap, str) or ap is None
        else (dict(ap) if isinstance(ap, Mapping) else list(ap)),
        "ap_by_camera": {b: v if isinstance(v, str) or v is None else list(v) for b, v in choice.items()},
        "ap_sigma": {k: float(v) for k, v in (ap_prior or {}).items()},
        "datum": datum,
        "initial_values": list(iv.log),
        "camera": "; ".join(c.name for c in cams),
    }
    if len(cam_set.cameras) > 1:  # a set of several bodies: the ids of the adjusted cameras, in order
        info["cameras"] = bodies
    return problem, info


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def _points(res) -> PointSet:
    """The adjusted points: coordinates, a-posteriori σ and covariances, roles."""
    pr = res.problem
    s = res.point_sigma(posterior=True)
    # control: the point's coordinates were observations of this adjustment (datum "control");
    # in a free network no point is control
    role = np.where(pr.points.is_control & (pr.datum == "control"), "control", "check")
    s0 = res.sigma0 if np.isfinite(res.sigma0) else 1.0
    C = res.point_cov * s0**2  # a-posteriori, for the off-diagonal covariance columns
    k = np.flatnonzero(res.adjusted_points)
    return PointSet(
        ids=pr.points.ids[k], xyz_m=res.xyz[k], sigma_m=s[k], cov_m2=C[k], roles=role[k].astype(str)
    )


def _residuals(res) -> Residuals:
    pr = res.problem
    o = pr.observations
    order = np.argsort(res.obs_index, kind="stable")
    i = res.obs_index[order]
    return Residuals(
        image=tuple(pr.images.names[m] for m in o.image[i]),
        target_id=pr.points.ids[o.point[i]],
        col_px=o.pixel[i, 0],
        row_px=o.pixel[i, 1],
        sigma_px=o.sigma_px[i],
        v_col_px=res.reprojection_px[order, 0],
        v_row_px=res.reprojection_px[order, 1],
        r_col=res.redundancy[order, 0],
        r_row=res.redundancy[order, 1],
        w_col=res.w[order, 0],
        w_row=res.w[order, 1],
        flagged=np.asarray(res.flagged)[order].astype(bool),
    )


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    return x


def _adjustment_json(res, info) -> str:
    pr = res.problem
    d = res.summary()
    d["inputs"] = {k: v for k, v in info.items() if k != "eccentricity"}
    d["eccentricity"] = info.get("eccentricity", {"applied": False})
    cams = []
    choices = list((info.get("ap_by_camera") or {}).items())
    for c, cam in enumerate(pr.cameras):
        free = [k for k, t in enumerate(cam.treatment) if t != "fixed"]
        R = res.camera_correlation(c)
        body, choice = choices[c] if c < len(choices) else (None, info.get("ap"))
        cams.append(
            {
                "id": body,
                "ap": choice,
                "name": cam.name,
                "model": cam.lens.name,
                "sensor": {
                    "width_px": cam.sensor.width_px,
                    "height_px": cam.sensor.height_px,
                    "pixel_pitch_mm": cam.sensor.pixel_pitch_mm,
                },
                "parameters": res.camera_table(c),
                "correlation": {
                    "parameters": [cam.param_names[k] for k in free],
                    "matrix": R[np.ix_(free, free)],
                },
            }
        )
    d["cameras"] = cams
    eos = []
    s0 = res.sigma0 if math.isfinite(res.sigma0) else 1.0
    for m, name in enumerate(pr.images.names):
        if not res.adjusted_images[m]:
            continue
        sig = np.sqrt(np.clip(np.diag(res.eo_cov[m]), 0, None)) * s0
        eos.append(
            {
                "image": name,
                "X0_m": res.eo[m, :3],
                "opk_deg": np.degrees(res.eo[m, 3:]),
                "sigma_X0_m": sig[:3],
                "sigma_opk_deg": np.degrees(sig[3:]),
            }
        )
    d["images"] = eos
    sp = res.point_sp()
    role = pr.points.is_control & (pr.datum == "control")
    adj = res.adjusted_points
    d["points"] = {
        k: {
            "n": int(np.sum(m & adj)),
            "mean_sp_m": float(np.mean(sp[m & adj])) if np.any(m & adj) else None,
            "max_sp_m": float(np.max(sp[m & adj])) if np.any(m & adj) else None,
        }
        for k, m in (("control", role), ("check", ~role))
    }
    d["history"] = list(res.history)
    d["sigma_convention"] = (
        "σ of points, cameras and exterior orientations are a-posteriori (scaled by sigma0)"
    )
    return json.dumps(_json_safe(d), indent=2, ensure_ascii=False) + "\n"


def _ap_text(ap: object) -> object:
    """The ``ap`` choice as given, a per-body mapping as its command-line form (``cam0=brown,tele=none``)."""
    if isinstance(ap, Mapping):
        return ",".join(f"{k}={v if isinstance(v, str) or v is None else ','.join(v)}" for k, v in ap.items())
    return ap


def _cameras_phrase(pr: Problem, info: Mapping[str, Any]) -> str:
    """``camera *NAME*`` (one camera: as before), ``2 camera bodies: cam0 *NAME*, tele *NAME*``."""
    if len(pr.cameras) == 1:
        return f"camera *{info['camera']}*"
    ids = list(info.get("ap_by_camera") or {})
    return f"{len(pr.cameras)} camera bodies: " + ", ".join(
        f"{cid} *{cam.name}*" for cid, cam in zip(ids, pr.cameras)
    )


def _report_md(res, info) -> str:
    pr = res.problem
    L = []
    L.append("# Bundle adjustment report\n")
    L.append(
        f"Folder `{info['directory']}`; images {', '.join(info['images'])}; datum **{pr.datum}**; "
        f"self-calibration `{_ap_text(info['ap'])}`; {_cameras_phrase(pr, info)}.\n"
    )
    ch = res.chi2
    L.append("## Summary\n")
    L.append("| quantity | value |\n|---|---|")
    L.append(
        f"| images / points / observations | {int(np.sum(res.adjusted_images))} / "
        f"{int(np.sum(res.adjusted_points))} / {len(res.obs_index)} |"
    )
    L.append(
        f"| equations / unknowns / constraints | {res.n_equations} / {res.n_unknowns} / {res.n_constraints} |"
    )
    L.append(f"| redundancy | {res.redundancy_total} |")
    L.append(f"| σ0 (a posteriori) | {res.sigma0:.4f} |")
    if ch:
        lo, hi = ch.sigma0_interval
        L.append(
            f"| χ² test (α = {ch.alpha:g}) | {'passed' if ch.passed else '**failed**'}: σ0 in "
            f"[{lo:.3f}, {hi:.3f}], p = {ch.p_value:.3g} |"
        )
    L.append(f"| iterations | {res.iterations} ({res.convergence}) |")
    ecc = info.get("eccentricity")
    if ecc:
        L.append(
            f"| eccentricity corrected | {ecc['n_corrected']} observations, RMS {ecc['rms_correction_px']:.4f} px "
            f"(max {ecc['max_correction_px']:.4f} px); σ0 {ecc['sigma0_before']:.4f} before |"
        )
    L.append(f"| flagged observations (\\|w\\| > {res.critical_w:g}) | {int(np.sum(res.flagged))} |")
    L.append(f"| time | {res.elapsed_s:.2f} s |\n")
    choices = list((info.get("ap_by_camera") or {}).items())
    for c, cam in enumerate(pr.cameras):
        L.append(f"## Camera {cam.name} ({cam.lens.name})\n")
        if len(pr.cameras) > 1 or _per_body(info.get("ap")):  # a one-body report is unchanged
            body, choice = choices[c]
            text = choice if isinstance(choice, str) or choice is None else ",".join(choice)
            L.append(f"Body `{body}`; self-calibration `{text or 'none'}`.\n")
        L.append(
            "| parameter | treatment | nominal | estimate | σ | t | significant |\n|---|---|---|---|---|---|---|"
        )
        for row in res.camera_table(c):
            if row["treatment"] == "fixed":
                L.append(f"| {row['name']} | fixed | {row['nominal']:.6g} | {row['estimate']:.6g} | | | |")
            else:
                L.append(
                    f"| {row['name']} | {row['treatment']} | {row['nominal']:.6g} | {row['estimate']:.6g} | "
                    f"{row['sigma']:.3g} | {row['t']:.2f} | {'yes' if row['significant'] else 'no'} |"
                )
        L.append("")
    hc = res.high_correlations()
    if hc:
        L.append(
            "High correlations (|r| > 0.95): " + "; ".join(f"{a} / {b} {r:+.3f}" for a, b, r in hc) + "\n"
        )
    L.append("## Object points (σ a posteriori, mm)\n")
    s = res.point_sigma() * 1000
    sp = res.point_sp() * 1000
    L.append("| role | n | mean Sx | mean Sy | mean Sz | mean Sp | max Sp |\n|---|---|---|---|---|---|---|")
    used = pr.points.is_control & (pr.datum == "control")
    for role, m in (("control", used), ("check", ~used)):
        m = m & res.adjusted_points
        if np.any(m):
            L.append(
                f"| {role} | {int(m.sum())} | {s[m, 0].mean():.3f} | {s[m, 1].mean():.3f} | {s[m, 2].mean():.3f} "
                f"| {sp[m].mean():.3f} | {sp[m].max():.3f} |"
            )
    L.append("")
    if np.any(res.flagged):
        L.append("## Flagged observations\n")
        L.append("| image | target | w_col | w_row |\n|---|---|---|---|")
        a = np.nanmax(np.abs(res.w), axis=1)
        o = pr.observations
        for n in np.argsort(-np.where(res.flagged, a, -1))[: int(min(20, np.sum(res.flagged)))]:
            i = res.obs_index[n]
            L.append(
                f"| {pr.images.names[o.image[i]]} | {int(pr.points.ids[o.point[i]])} | {res.w[n, 0]:+.2f} | "
                f"{res.w[n, 1]:+.2f} |"
            )
        L.append("")
    if res.removed:
        L.append("## Observations removed as blunders (w-test, one at a time, re-adjusted each time)\n")
        L.append("| # | image | target | col px | row px |\n|---|---|---|---|---|")
        for k, r in enumerate(res.removed_observations(), start=1):
            L.append(f"| {k} | {r['image']} | {r['target_id']} | {r['col_px']:.3f} | {r['row_px']:.3f} |")
        L.append("")
    if res.ap_removals:
        L.append("## Self-calibration `auto`: parameters removed (one at a time, re-adjusted each time)\n")
        if len(pr.cameras) > 1:  # several bodies: each removal's camera
            L.append("| # | camera | parameter | reason |\n|---|---|---|---|")
            for k, r in enumerate(res.ap_removals, start=1):
                L.append(f"| {k} | {r['camera']} | {r['parameter']} | {r['reason']} |")
        else:
            L.append("| # | parameter | reason |\n|---|---|---|")
            for k, r in enumerate(res.ap_removals, start=1):
                L.append(f"| {k} | {r['parameter']} | {r['reason']} |")
        L.append("")
    if res.warnings:
        L.append("## Warnings\n")
        L += [f"- {w}" for w in res.warnings]
        L.append("")
    L.append("## Initial values\n")
    L += [f"- {line}" for line in info["initial_values"]]
    return "\n".join(L) + "\n"


def write_outputs(res: AdjustmentResult, info: dict[str, Any], out: str | os.PathLike) -> list[Path]:
    """Write the four result files of a successful adjustment into ``out`` (atomically)."""
    if not res.ok:
        raise AdjustError(f"adjustment failed: {res.reason}")
    out = Path(out)
    summary, report = _adjustment_json(res, info), _report_md(res, info)
    points, residuals = _points(res), _residuals(res)
    out.mkdir(parents=True, exist_ok=True)
    # every file is written in a staging folder first, then all are moved into place
    staging = Path(tempfile.mkdtemp(prefix=".staging.", dir=out))
    try:
        atomic_write_text(staging / "adjustment.json", summary)
        write_points(staging / "points.csv", points)
        write_residuals(staging / "residuals.csv", residuals)
        atomic_write_text(staging / "report.md", report)
        for name in OUTPUT_FILES:
            os.replace(staging / name, out / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [out / n for n in OUTPUT_FILES]


def write_failure(res: AdjustmentResult, info: dict[str, Any], out: str | os.PathLike) -> Path:
    """Record a failed adjustment in ``out/adjustment.json`` (``ok: false``, the reason, the
    cause of a run that did not converge — stop rule, convergence check, damping history, most
    correlated parameters —, the warnings, the history and the inputs); the other result files
    of an earlier run in ``out`` are removed (they are not results of these inputs)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = res.summary()
    d["history"] = list(res.history)
    d["inputs"] = {k: v for k, v in info.items() if k != "eccentricity"}
    d["eccentricity"] = info.get("eccentricity", {"applied": False})
    for name in OUTPUT_FILES[1:]:
        (out / name).unlink(missing_ok=True)
    atomic_write_text(out / "adjustment.json", json.dumps(_json_safe(d), indent=2, ensure_ascii=False) + "\n")
    return out / "adjustment.json"


def run_adjustment(
    directory: str | os.PathLike,
    *,
    images: str | Sequence[str] | None = None,
    control: str | None = None,
    control_points: str | os.PathLike | None = None,
    ap: str | Iterable[str] | None = "brown",
    out: str | os.PathLike | None = None,
    datum: str = "control",
    options: SolverOptions | None = None,
    progress: Callable[[str], None] | None = None,
    accept_changed: bool = False,
    ap_sigma: Mapping[str, float] | None = None,
    eccentricity: bool = False,
    camera: str | os.PathLike | None = None,
) -> AdjustmentResult:
    """The ``facadebench adjust`` stage: read ``directory``, adjust, write ``out``.

    ``images``: names (a list or ``"ST1,ST3"``), default all in observations.csv.
    ``control``: a control case name of ``directory/scene.toml`` (its points, with the
    coordinates and σ of the control-points file); ``control_points``: a control-points CSV
    (default ``directory/survey/control_points.csv``; all its points, or with ``control`` the
    case's points from it, e.g. another survey of the same targets).  ``ap``: ``none``,
    ``brown``, ``brown_full``, ``opencv``, ``all``, ``auto`` (the model's ``auto_groups``,
    weak parameters removed one at a time: :func:`adjust.selfcal.adjust_auto`) or group names,
    for every camera body; or per body, ``"cam0=brown,tele=none"`` or ``{body: choice}``
    (:func:`ap_by_body`; ``BODY=auto`` searches only that body's parameters).
    ``ap_sigma``: ``{parameter or group: σ}``, weak a-priori σ on those parameters (weighted
    observations of their nominal values; after the camera file's ``sigma``); a key
    ``"BODY:NAME"`` applies to that body only.  ``datum``: ``control`` or
    ``free``.  ``out``: output folder (default ``directory/adjustment``).  ``progress``:
    called with one-line messages.  ``accept_changed``: use input files that differ from the
    image set's records (:func:`check_inputs`).  ``eccentricity``: after the adjustment, correct
    every observation's eccentricity bias from its result and adjust again
    (:func:`adjust.eccentricity.adjust_with_eccentricity`; the dot radius from
    ``directory/scene.toml``); the correction's statistics go to adjustment.json's
    ``eccentricity``.  ``camera``: the camera file to start from (:func:`build_problem`).  Returns the :class:`~adjust.results.AdjustmentResult`;
    raises :class:`AdjustError` (one line, nothing written) on malformed input or failure.
    """
    say = progress or (lambda msg: None)
    if datum not in ("control", "free"):
        raise AdjustError(f"datum: 'control' or 'free', got {datum!r}")
    say(f"reading {directory}")
    problem, info = build_problem(
        directory,
        images=images,
        control=control,
        control_points=control_points,
        ap=ap,
        datum=datum,
        accept_changed=accept_changed,
        ap_prior=ap_sigma,
        camera=camera,
    )
    for line in info["initial_values"]:
        say(line)
    opts = options or SolverOptions()
    if progress is not None and opts.progress is None:
        opts = dataclasses.replace(
            opts, progress=lambda it, cost, lam: say(f"iteration {it}: vᵀPv = {2 * cost:.6g}, λ = {lam:.1e}")
        )
    auto = [c for c, v in enumerate(info["ap_by_camera"].values()) if v == "auto"]
    if auto:  # --ap auto (for every body, or per body: only those bodies' parameters are searched)
        from .selfcal import adjust_auto

        searched = None if len(auto) == len(problem.cameras) else auto

        def solve(p):
            return adjust_auto(p, opts, cameras=searched)
    else:

        def solve(p):
            return adjust(p, opts)

    dot_radius_m = _dot_radius_m(Path(directory)) if eccentricity else None
    res = solve(problem)
    for r in res.ap_removals:
        what = f"{r['parameter']} of camera {r['camera']!r}" if len(problem.cameras) > 1 else r["parameter"]
        say(f"ap auto: {what} removed ({r['reason']})")
    out = Path(out) if out is not None else Path(directory) / "adjustment"
    if res.ok and eccentricity:
        from .eccentricity import adjust_with_eccentricity

        first = res

        def again(p: Problem) -> AdjustmentResult:
            # the parameter set the first pass chose (``--ap auto``: its removals) is kept, not searched again
            r = adjust(p, opts)
            kept = tuple(w for w in first.warnings if w.startswith("ap auto: "))
            return dataclasses.replace(r, ap_removals=first.ap_removals, warnings=tuple(r.warnings) + kept)

        second = adjust_with_eccentricity(first.problem, first, dot_radius_m=dot_radius_m, solve=again)
        info["eccentricity"] = second.summary()
        e = info["eccentricity"]
        say(
            f"eccentricity: {e['n_corrected']} observations corrected (RMS {e['rms_correction_px']:.3f} px, "
            f"max {e['max_correction_px']:.3f} px); σ0 {e['sigma0_before']:.3f} -> {e['sigma0_after']:.3f}"
        )
        res = second.result
    if not res.ok:
        write_failure(res, info, out)
        raise AdjustError(f"adjustment failed: {res.reason}")
    write_outputs(res, info, out)
    say(f"σ0 = {res.sigma0:.3f}, redundancy {res.redundancy_total}; wrote {', '.join(OUTPUT_FILES)} to {out}")
    return res
