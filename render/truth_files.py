"""The ground-truth files of an image set (docs/formats.md, "Image sets").

Everything here is computed from the scene alone (no rendering): the targets, the cameras
with their interior and exterior orientation, the exact image points, the surveyor's control
coordinates (truth plus seeded survey noise), the nominal camera a user knows before
calibration, the truth as a COLMAP model (text in ``colmap/``, binary in ``colmap/bin/``), and
what other tools read (``export/``: :mod:`.export_files`). Each file is written by its module of
:mod:`facadebench.formats` (docs/formats.md names the columns).

A truth-only lens (``traced``, a real lens design; docs/lenses.md) images each target centre
through its own rays: the image point is the energy centroid of the centre's image, with its
chief ray point beside it; a target whose centre lies beyond the lens's coverage is not seen
(as one outside the image).  Its nominal camera is the scene's ``nominal_model`` fitted to the
design over the sensor (:func:`facadebench.camera.lens_fit.fit_nominal`), which the prior, the
COLMAP truth model and the manifest's ``truth.nominal_fit`` use.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from facadebench.camera import LENS_MODELS, ColmapCamera, LensModel
from facadebench.camera.lens_fit import NominalFit, fit_nominal
from facadebench.formats.cameras import camera_entry, write_camera_file
from facadebench.formats.colmap import ColmapModel, ColmapModelCamera, ColmapModelImage, write_colmap_model
from facadebench.formats.control_points import ControlPoints, write_control_points
from facadebench.formats.image_points import ImagePoints, write_image_points
from facadebench.formats.targets import Targets, write_targets
from facadebench.scenes import frames
from facadebench.scenes.scene import DEFAULT_CAMERA, Camera, Scene
from facadebench.scenes.site import site_facts, target_shadows
from facadebench.scenes.truth import ImagePoints as StationPoints
from facadebench.scenes.truth import image_points

from .export_files import exports
from .imaging import image_extension

__all__ = [
    "CAMERA_ID",
    "write_truth",
    "truth_targets",
    "truth_image_points",
    "blur_radius_px",
    "cameras_document",
    "truth_colmap_model",
    "survey_control_points",
    "nominal_camera",
    "nominal_fit",
    "station_points",
    "prior_lens",
    "colmap_camera",
    "ColmapCamera",
]

CAMERA_ID = DEFAULT_CAMERA  # the default body's id; the others are named by their [cameras.NAME]


def truth_targets(scene: Scene) -> Targets:
    """``truth/targets.csv``: every target's id, code, dot centre, normal and dot radius; with a
    site also its shadow state (:func:`scenes.site.target_shadows`)."""
    items = scene.targets.items
    sh = target_shadows(scene) if scene.site is not None else None  # a site: the shadow state too
    return Targets(
        target_id=np.array([t.id for t in items], np.int64),
        code=np.array([t.code for t in items], np.int64),
        xyz_m=np.asarray(scene.target_points(), float).reshape(-1, 3),
        normal=np.asarray(scene.target_normals(), float).reshape(-1, 3),
        dot_radius_m=np.full(len(items), float(scene.targets.dot_radius_m)),
        shadow=None if sh is None else sh.state,
        shadow_fraction=None if sh is None else sh.fraction,
        centre_shadowed=None if sh is None else sh.centre,
    )


def cameras_document(scene: Scene, stations: Sequence[str]) -> dict[str, Any]:
    """``truth/cameras.json``: the true camera bodies (``cameras.cam0``, the default
    ``[camera]``, then each ``[cameras.NAME]`` as ``NAME``) and each station's exterior
    orientation and body (``images.<station>``)."""
    doc: dict[str, Any] = {"cameras": {}, "images": {}}
    for cid, cam in scene.cameras.items():  # every body (one: cam0)
        doc["cameras"][cid] = camera_entry(
            name=cam.name,
            lens=cam.lens,
            width_px=cam.width_px,
            height_px=cam.height_px,
            pixel_pitch_mm=cam.pixel_pitch_mm,
            nominal_focal_mm=cam.nominal_focal_mm,
            param_order=True,
        )
    for st in stations:
        eo = scene.orientation(st)
        o, p, k = eo.angles_deg
        doc["images"][st] = {
            "camera": scene.camera_id(st),
            "file": f"images/{st}{image_extension(scene.camera_for(st).imaging)}",
            "X0_m": [float(v) for v in eo.X0],
            "omega_deg": o,
            "phi_deg": p,
            "kappa_deg": k,
            "R_world_from_camera": eo.R_wc.tolist(),
        }
    return doc


def _truth_only(scene: Scene) -> bool:
    """Whether the scene's lens is a truth-only model (a traced design: no parametric twin)."""
    return not type(scene.camera.lens).adjustable


def station_points(
    scene: Scene, stations: Sequence[str]
) -> dict[str, tuple[StationPoints, np.ndarray | None]]:
    """Per station, the truth image points (:func:`facadebench.scenes.truth.image_points`)
    and, for a truth-only lens, the chief ray points (n, 2) px: there ``col_px, row_px`` are
    the energy centroid of each target centre's image (the lens's ``point_images``, every
    station's points at once; the dot's semi-axes and ``visible`` stay those of the outline's
    chief rays), NaN and not visible where the centre lies beyond the lens's coverage.  None
    for a parametric lens. Each station with its own camera body."""
    if scene.other_cameras:  # each body's stations on their own (the rest is per body)
        parts: dict[str, tuple[StationPoints, np.ndarray | None]] = {}
        for cid in scene.cameras:
            mine = [st for st in stations if scene.camera_id(st) == cid]
            if mine:
                parts.update(station_points(scene.body_scene(cid), mine))
        return {st: parts[st] for st in stations}
    out: dict[str, tuple[StationPoints, np.ndarray | None]] = {}
    ips = {st: image_points(scene, st) for st in stations}
    if not _truth_only(scene):
        return {st: (ip, None) for st, ip in ips.items()}
    X = scene.target_points()
    p = {}
    for st in stations:
        eo = scene.orientation(st)
        p[st] = frames.camera_from_world(X, X0=eo.X0, R_wc=eo.R_wc)
    front = {st: v[:, 2] < 0 for st, v in p.items()}
    todo = np.concatenate([p[st][front[st]] for st in stations]) if stations else np.zeros((0, 3))
    centroid_all = chief_all = np.zeros((0, 2))
    if len(todo):
        c, ch = scene.camera.lens.point_images(todo, sensor=scene.camera.sensor)
        centroid_all, chief_all = c.pixel_px, ch.pixel_px
    k = 0
    for st in stations:
        n = int(front[st].sum())
        centroid = np.full((len(X), 2), np.nan)
        chief = np.full((len(X), 2), np.nan)
        centroid[front[st]], chief[front[st]] = centroid_all[k : k + n], chief_all[k : k + n]
        k += n
        covered = np.isfinite(centroid).all(axis=1)
        ip = ips[st]
        ip = dataclasses.replace(
            ip, col_px=centroid[:, 0], row_px=centroid[:, 1], visible=np.asarray(ip.visible) & covered
        )
        out[st] = (ip, chief)
    return out


def blur_radius_px(scene: Scene, station: str, *, fit: NominalFit | None = None) -> np.ndarray:
    """Defocus blur radius (px) of every target centre seen from ``station`` (n,), the thin-lens
    circle of confusion (:func:`render.sensor.defocus_radius_px`) of the station's camera body:
    of its ``f_number`` and ``focus_distance_m`` for a parametric lens (exactly the render's
    thin lens); for a traced lens an approximation, the thin lens of the design's f-number and
    focus distance scaled by its fitted nominal camera (``fit``: :func:`nominal_fit` of the
    body when None; the traced pupil's own blur is not a disc). NaN behind the camera."""
    from .sensor import defocus_radius_px

    cam = scene.camera_for(station)
    eo = scene.orientation(station)
    p = frames.camera_from_world(scene.target_points(), X0=eo.X0, R_wc=eo.R_wc)
    if type(cam.lens).adjustable:
        return defocus_radius_px(
            cam.lens, cam.sensor, p, f_number=cam.f_number, focus_distance_m=cam.focus_distance_m
        )
    lens = cam.lens
    fit = fit or nominal_fit(cam)
    return defocus_radius_px(
        fit.lens,
        cam.sensor,
        p,
        f_number=float(lens.design.f_number()),
        focus_distance_m=float(lens.focus_distance_m),
        focal_mm=float(lens.focal_mm(cam.sensor)),
    )


def truth_image_points(
    scene: Scene,
    stations: Sequence[str],
    *,
    points: dict[str, tuple[StationPoints, np.ndarray | None]] | None = None,
    fits: dict[str, NominalFit | None] | None = None,
) -> ImagePoints:
    """``truth/image_points.csv``: per station, every target in front of the camera whose
    centre is inside the image (and, for a traced lens, within its coverage; with the chief
    ray columns; ``points``: :func:`station_points`, computed when None), with its defocus
    blur radius (:func:`blur_radius_px`; ``fits``: each body's :func:`nominal_fit` by camera
    id, computed where a traced body needs it)."""
    if points is None:
        points = station_points(scene, stations)
    fits = dict(fits or {})
    cols: dict[str, list] = {k: [] for k in ImagePoints.__dataclass_fields__}
    traced = any(_truth_only(scene.body_scene(scene.camera_id(st))) for st in stations)
    cols["blur_radius_px"] = []
    for st in stations:
        cam = scene.camera_for(st)
        W, H = cam.width_px, cam.height_px
        ip, chief = points[st]
        cid = scene.camera_id(st)
        if cid not in fits:
            fits[cid] = nominal_fit(cam)
        blur = blur_radius_px(scene, st, fit=fits[cid])
        if chief is None:  # a parametric body beside a traced one: its image is its projection
            chief = np.stack([ip.col_px, ip.row_px], axis=1)
        for i in range(len(ip.target_id)):
            c, r = ip.col_px[i], ip.row_px[i]
            if not (np.isfinite(c) and 0 <= c <= W and 0 <= r <= H):
                continue  # behind the camera, outside the image or beyond the lens's coverage
            cols["image"].append(st)
            cols["target_id"].append(int(ip.target_id[i]))
            cols["col_px"].append(float(c))
            cols["row_px"].append(float(r))
            cols["visible"].append(bool(ip.visible[i]))
            cols["incidence_deg"].append(float(ip.incidence_deg[i]))
            cols["dot_radius_px"].append(float(ip.dot_radius_px[i]))
            cols["dot_minor_px"].append(float(ip.dot_minor_px[i]))
            cols["range_m"].append(float(ip.range_m[i]))
            cols["blur_radius_px"].append(float(blur[i]))
            if traced:
                cols["chief_col_px"].append(float(chief[i, 0]))
                cols["chief_row_px"].append(float(chief[i, 1]))
    chief_cols = {k: cols.pop(k) for k in ("chief_col_px", "chief_row_px")}
    chief_cols = {k: np.array(v, float) if traced else None for k, v in chief_cols.items()}
    return ImagePoints(
        image=tuple(cols.pop("image")),
        target_id=np.array(cols.pop("target_id"), np.int64),
        visible=np.array(cols.pop("visible"), bool),
        **{k: np.array(v, float) for k, v in cols.items()},
        **chief_cols,
    )


def survey_control_points(scene: Scene, *, realization: int = 0) -> ControlPoints:
    """The surveyed control points (coordinates and σ, m): every control target of any case,
    its truth plus Gaussian survey noise of the case's σ (the smallest σ where cases share a
    target).

    Each target's noise comes from its own generator, seeded by ``(render.survey_seed, target
    id)``: a target's surveyed coordinates depend on its σ only, not on which other targets
    the control cases hold (changing one case leaves the others' control where it was).
    ``realization`` k > 0: another survey of the same targets (seeded by ``(survey_seed, id,
    k)``), for studies that average over the survey noise; 0 is the image set's own."""
    sigma: dict[int, np.ndarray] = {}
    for case in scene.control_cases:
        for tid in case.target_ids:
            s = np.asarray(case.sigma_m, float)
            sigma[tid] = np.minimum(sigma[tid], s) if tid in sigma else s
    X = {int(t.id): x for t, x in zip(scene.targets.items, scene.target_points())}
    ids = sorted(sigma)
    xyz = np.empty((len(ids), 3))
    for k, tid in enumerate(ids):
        seed = [scene.render.survey_seed, tid] + ([realization] if realization else [])
        rng = np.random.default_rng(seed)
        xyz[k] = X[tid] + rng.normal(size=3) * sigma[tid]
    return ControlPoints(
        target_id=np.array(ids, np.int64),
        xyz_m=xyz,
        sigma_m=np.array([sigma[t] for t in ids], float).reshape(-1, 3),
    )


def nominal_fit(camera: Camera) -> NominalFit | None:
    """For a truth-only lens (a traced design): its ``nominal_model`` fitted to it over the
    camera's sensor (:func:`facadebench.camera.lens_fit.fit_nominal`); None for a parametric
    lens (it is its own model).  Raises ``OpticsError`` where the lens does not cover the sensor."""
    if type(camera.lens).adjustable:
        return None
    return fit_nominal(camera.lens, camera.sensor)


def prior_lens(camera: Camera, *, fit: NominalFit | None = None) -> LensModel:
    """The lens the user knows before the adjustment (:class:`scenes.scene.PriorCalibration`).

    ``printed``: the model's ``printed_prior`` of the nominal focal length (brown and opencv:
    ``BrownLens(c = nominal focal length)``, nothing else).  ``calibrated``: the camera's own
    lens model and true parameters, off by the prior's errors (the model's ``perturbed_prior``:
    the principal distance, the principal point in photo-frame mm and the fraction
    ``distortion_error`` of every distortion coefficient).

    A truth-only lens (a traced design) has no parameters: the model is its ``nominal_model``,
    ``printed`` that model's printed prior of the nominal focal length, ``calibrated`` the
    model fitted to the design (``fit``, :func:`nominal_fit` when None) off by the prior's errors.
    """
    pr = camera.prior
    lens = camera.lens
    if not type(lens).adjustable:
        if pr.kind == "printed":
            return LENS_MODELS[lens.nominal_model].printed_prior(camera.nominal_focal_mm, camera.sensor)
        lens = (fit or nominal_fit(camera)).lens
    if pr.kind == "printed":
        return lens.printed_prior(camera.nominal_focal_mm, camera.sensor)
    return lens.perturbed_prior(
        c_error_mm=pr.c_error_mm,
        principal_point_error_mm=tuple(pr.principal_point_error_mm),
        distortion_error=pr.distortion_error,
        sensor=camera.sensor,
    )


def nominal_camera(scene: Scene, *, fit: NominalFit | None = None) -> dict[str, Any]:
    """``camera_nominal.json``: the sensor and :func:`prior_lens` of the scene's camera; for a
    traced lens also the nominal model's ``fit`` to the design (``fit``, :func:`nominal_fit`
    when None)."""
    cam = scene.camera
    if fit is None:
        fit = nominal_fit(cam)
    return camera_entry(
        name=f"{cam.name} (prior: {cam.prior.describe()})",
        lens=prior_lens(cam, fit=fit),
        width_px=cam.width_px,
        height_px=cam.height_px,
        pixel_pitch_mm=cam.pixel_pitch_mm,
        fit=None if fit is None else fit.record(),
    )


def colmap_camera(scene: Scene, *, fit: NominalFit | None = None) -> ColmapCamera:
    """The scene's camera as a COLMAP camera (the lens model's ``colmap_camera``; its ``model``
    names COLMAP's camera model: FULL_OPENCV, or OPENCV_FISHEYE for an ``opencv_fisheye`` lens).

    An ``opencv`` lens without thin prism is exact (COLMAP's principal point is ours: OpenCV's + 0.5). A
    ``brown`` correction model has no COLMAP equivalent: a FULL_OPENCV model is fitted to it
    by least squares over a 61 x 41 grid reaching the corners, and its maximum error over a
    dense grid is reported (a few hundredths of a pixel for the presets' strong distortion).
    A traced lens has none either: the export is that of its fitted nominal camera (``fit``,
    :func:`nominal_fit` when None), never exact.
    """
    cam = scene.camera
    if _truth_only(scene):
        cc = (fit or nominal_fit(cam)).lens.colmap_camera(cam.sensor)
        return dataclasses.replace(cc, exact=False)
    return cam.lens.colmap_camera(cam.sensor)


def truth_colmap_model(
    scene: Scene,
    stations: Sequence[str],
    *,
    fit: NominalFit | None = None,
    points: dict[str, tuple[StationPoints, np.ndarray | None]] | None = None,
    fits: dict[str, NominalFit | None] | None = None,
) -> tuple[ColmapModel, dict[str, ColmapCamera]]:
    """The truth as a COLMAP text model (one camera per body, :func:`colmap_camera`, numbered
    from 1 in :attr:`Scene.cameras` order; the world-to-camera poses; the visible image points
    with their targets) and each body's camera fit by body id. For a traced lens the camera
    is its fitted nominal camera's export (``fits`` by body id, or ``fit`` for ``cam0``) and
    the image points are the energy centroids (``points``: :func:`station_points`, computed
    when None)."""
    if points is None:
        points = station_points(scene, stations)
    fits = dict(fits or {})
    if fit is not None:
        fits.setdefault(CAMERA_ID, fit)
    notes, model_cameras, ccs, camera_number = [], [], {}, {}
    for k, (cid, cam) in enumerate(scene.cameras.items(), start=1):
        body = scene.body_scene(cid)
        bfit = fits.get(cid)
        if bfit is None and _truth_only(body):
            bfit = nominal_fit(cam)
        cc = colmap_camera(body, fit=bfit)
        if bfit is not None:
            f = bfit.fit
            note = (
                f"{cc.model} fitted to the {f.model} nominal camera (preset {f.ap}), itself fitted to the "
                f"traced lens {cam.lens.design.name} (RMS {f.rms_px:.4f} px, max {f.max_px:.4f} px); "
                f"COLMAP fit max error {cc.max_error_px:.4f} px"
            )
        else:
            note = (
                "exact"
                if cc.exact
                else f"{cc.model} fitted to the {cam.lens.name} lens, max error {cc.max_error_px:.4f} px"
            )
        notes.append(note if len(scene.cameras) == 1 else f"camera {k} ({cid}): {note}")
        model_cameras.append(ColmapModelCamera(k, cc.model, cam.width_px, cam.height_px, cc.params))
        ccs[cid], camera_number[cid] = cc, k
    note = "; ".join(notes)
    X = scene.target_points()
    ids = [int(i) for i in scene.targets.ids]
    tracks: dict[int, list[tuple[int, int]]] = {i: [] for i in ids}
    images = []
    for k, st in enumerate(stations, start=1):
        eo = scene.orientation(st)
        R_cw, t = frames.colmap_pose_from_photo(X0=eo.X0, R_wc=eo.R_wc)
        q = frames.quaternion_from_rotation(R_cw)
        ip, _ = points[st]
        xy, pid = [], []
        for j, tid in enumerate(ip.target_id):
            if ip.visible[j]:
                tracks[int(tid)].append((k, len(xy)))
                xy.append((float(ip.col_px[j]), float(ip.row_px[j])))
                pid.append(int(tid))
        images.append(
            ColmapModelImage(
                image_id=k,
                qvec=np.asarray(q, float),
                tvec=np.asarray(t, float),
                camera_id=camera_number[scene.camera_id(st)],
                name=f"{st}{image_extension(scene.camera_for(st).imaging)}",
                xy_px=np.array(xy, float).reshape(-1, 2),
                point3d_id=np.array(pid, np.int64),
            )
        )
    model = ColmapModel(
        cameras=tuple(model_cameras),
        images=tuple(images),
        point_id=np.array(ids, np.int64),
        xyz_m=np.asarray(X, float).reshape(-1, 3),
        rgb=np.full((len(ids), 3), 255, np.int64),
        error_px=np.zeros(len(ids)),
        tracks=tuple(tuple(tracks[i]) for i in ids),
        comment=f"facadebench truth: {note}",
    )
    return model, ccs


def write_truth(scene: Scene, stations: Sequence[str], out_dir: str | os.PathLike) -> dict[str, Any]:
    """Write the truth, survey, nominal camera, COLMAP and export files of an image set.

    ``stations``: names of the stations in the set.  Everything is computed before the first
    file is written (a lens that cannot cover the sensor raises first: nothing partial).
    Returns facts for the manifest (a traced lens: ``nominal_fit``, the fit's record).
    """
    out = Path(out_dir)
    fits = {cid: nominal_fit(cam) for cid, cam in scene.cameras.items()}
    fit = fits[CAMERA_ID]
    targets = truth_targets(scene)
    cameras = cameras_document(scene, stations)
    per_station = station_points(scene, stations)
    points = truth_image_points(scene, stations, points=per_station, fits=fits)
    control = survey_control_points(scene)
    if scene.other_cameras:  # one prior per body, and which body took which image
        nominal: dict[str, Any] = {
            "cameras": {cid: nominal_camera(scene.body_scene(cid), fit=fits[cid]) for cid in scene.cameras},
            "images": {st: {"camera": scene.camera_id(st)} for st in stations},
        }
    else:
        nominal = nominal_camera(scene, fit=fit)
    model, ccs = truth_colmap_model(scene, stations, fits=fits, points=per_station)
    # what other tools read (export/): OpenCV, Metashape, the markers, a PLY of the targets; the
    # cameras are the default body's
    export = exports(scene, colmap=ccs[CAMERA_ID], fit=fit, control=control, targets=targets)
    write_targets(out / "truth" / "targets.csv", targets)
    write_camera_file(out / "truth" / "cameras.json", cameras)
    write_image_points(out / "truth" / "image_points.csv", points)
    write_control_points(out / "survey" / "control_points.csv", control)
    write_camera_file(out / "camera_nominal.json", nominal)
    write_colmap_model(out / "colmap", model)
    write_colmap_model(out / "colmap" / "bin", model, binary=True)
    export.write(out)
    facts = {
        "colmap_comment": model.comment,
        "colmap_camera_exact": all(cc.exact for cc in ccs.values()),
        "colmap_camera_max_error_px": max(cc.max_error_px for cc in ccs.values()),
        "survey_seed": scene.render.survey_seed,
    }
    facts |= export.facts()
    if fit is not None:
        facts["nominal_fit"] = fit.record()
    others = {cid: f.record() for cid, f in fits.items() if cid != CAMERA_ID and f is not None}
    if others:
        facts["nominal_fit_cameras"] = others
    if scene.site is not None:  # the sun's position the site computed, the caster, the sky
        facts["site"] = site_facts(scene)
    return facts
