"""Fit the ring detector's calibrated sigma model (issue 16) against the rendered truth.

    OPENBLAS_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/fit_detector_sigma.py [--work out/sigma]
        [--only render|extract|fit] [--scenes NAME,...] [--plot docs/figures/detector_sigma.png]

1. **render** every scene of :data:`FIT_SCENES` (variants of the presets that vary the imaged
   dot radius, incidence, image noise (none at all in three), contrast, blur, spp (4-64) and
   family, and of the example site ``docs/examples/site.toml`` (issue 14: colour, the
   sunsky's light, a parapet's shadow; 8-32 spp, two scales, two parapet depths); all Brown
   lenses; every scene its own seeds) into
   ``WORK/<name>`` (default ``out/sigma``; a rerun resumes);
2. **extract**: detect every image (default options: no camera, no normals, as
   ``facadebench detect`` and the paper study run it), match each detection with
   ``truth/image_points.csv`` (same image and id, within 3 px), detect again with the true
   lens and plane normal (the raw minus that centre: the detection's true eccentricity and
   distortion bias, ``ecc_col_px``, ``ecc_row_px``), and write one row per detection, what
   the detector measured (:data:`CSV_COLUMNS`; ``noise`` is the detection's
   ``image_noise``, ``flat_noise`` its ``dot_noise``, and the larger of the two over the
   contrast the model's level-noise feature; ``edge_width_px`` is kept for other model
   forms; ``spp`` only labels the checks per spp, a user's photo has none), the bias and the true error, to
   ``detect/data/sigma_fit.csv.gz`` (with
   ``--scenes``, the other scenes' rows of the table are kept);
3. **fit** the model of :mod:`detect.sigma` by maximum likelihood (:func:`fit_ml`) and write
   ``detect/data/sigma_model.json`` with the fit's date, the data's SHA-256, this command and
   the normalised spread per scene and per preset and spp; ``--plot PATH`` also writes the
   figure of docs/conventions.md.

The held-out scene of the tests (``tests/detect/data/sigma_heldout.toml``) is none of these
scenes, and the tests' draws of the presets (replicates 100+) are none of theirs.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import gzip
import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "detect" / "data"
CSV_PATH = DATA / "sigma_fit.csv.gz"
MODEL_PATH = DATA / "sigma_model.json"
SITE = str(ROOT / "docs" / "examples" / "site.toml")
COMMAND = "OPENBLAS_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/fit_detector_sigma.py"

#: Columns of sigma_fit.csv.gz: the detection's features, then its true error (px).
CSV_COLUMNS = (
    "scene",
    "image",
    "target_id",
    "sigma_fit_px",
    "a_px",
    "b_px",
    "theta_rad",
    "contrast",
    "noise",
    "edge_width_px",
    "rms_px",
    "n_edge",
    "incidence_deg",
    "focal_px",
    "flat_noise",
    "spp",
    "ecc_col_px",
    "ecc_row_px",
    "err_col_px",
    "err_row_px",
)


def edge_width_px(img: np.ndarray, det) -> float:
    """The edge's width (px): contrast / mean gradient magnitude (3 x 3 Sobel) at the edge
    points; a blurred step of Gaussian sigma s gives about s sqrt(2 pi)."""
    import cv2

    from facadebench.detect.ring import sample_bilinear

    im = np.asarray(img, np.float32)
    x0, y0 = np.floor(det.edge_points.min(axis=0)).astype(int) - 3
    x1, y1 = np.ceil(det.edge_points.max(axis=0)).astype(int) + 3
    x0, y0 = max(x0, 0), max(y0, 0)
    win = im[y0 : y1 + 1, x0 : x1 + 1]
    g = np.hypot(
        cv2.Sobel(win, cv2.CV_32F, 1, 0, ksize=3, scale=0.125),
        cv2.Sobel(win, cv2.CV_32F, 0, 1, ksize=3, scale=0.125),
    )
    v = sample_bilinear(g, det.edge_points[:, 0] - x0, det.edge_points[:, 1] - y0)
    v = v[np.isfinite(v)]
    return float(abs(det.contrast) / np.mean(v)) if len(v) and np.mean(v) > 0 else float("nan")


def dot_noise(img: np.ndarray, det) -> float:
    """Noise on the dot's flat inside (image units; :func:`detect.ring.dot_flat_noise`, the
    detector's ``dot_noise``); nan with fewer than 8 pairs."""
    from facadebench.detect.ring import dot_flat_noise

    return dot_flat_noise(img, det.ellipse)


def _scene(base: str, *, name: str, spp: int, scale: float, edit=None, replicate: int = 0):
    """A fit scene: preset ``base`` edited by ``edit(dict)`` (scenes.scene.scene_to_dict)."""
    return dict(base=base, name=name, spp=spp, scale=scale, edit=edit, replicate=replicate)


def _chain(*fs):
    def f(d):
        for g in fs:
            g(d)

    return f


def _big_dots(d):
    d["targets"]["dot_radius_m"] = 0.06


def _defocus(d):
    d["camera"]["f_number"] = 2.0
    d["camera"]["focus_distance_m"] = 3.0  # the slope at 5.5 m: a blur circle of about 1.5 px


def _steep_ring14(d):
    d["targets"]["family"] = "ring14"
    d["slope"]["slope_deg"] = 90.0
    for st, az in zip(d["stations"], (150.0, 120.0, 35.0)):
        st["azimuth_deg"] = az


def _low_light(d):
    d["camera"]["imaging"].update(full_well_e=6000.0, read_noise_e=8.0, bit_depth=12, white_fraction=0.35)
    d["slope"]["texture_contrast"] = 0.4


def _parapet_04(d):
    d["site"]["caster"]["depth_m"] = 0.4  # the shadow's edge across the top row's code rings


def _no_sensor_noise(d):
    d["camera"]["imaging"]["noise"] = False  # the render's Monte Carlo noise alone


#: The scenes of the fit: name -> settings (render at ``scale`` and ``spp``).
FIT_SCENES = [
    _scene("quick", name="quick_s16", spp=16, scale=1.0),
    _scene("quick", name="quick_s4_r1", spp=4, scale=1.0, replicate=1),
    _scene("quick", name="quick_half", spp=8, scale=0.6),
    _scene("quick", name="quick_big", spp=16, scale=1.0, edit=_big_dots),
    _scene("quick", name="quick_big_half", spp=8, scale=0.5, edit=_big_dots),
    _scene("quick", name="quick_defocus", spp=16, scale=1.0, edit=_chain(_big_dots, _defocus)),
    _scene("quick", name="quick_lowlight", spp=16, scale=1.0, edit=_chain(_big_dots, _low_light)),
    _scene("quick", name="quick_steep14", spp=16, scale=1.0, edit=_chain(_big_dots, _steep_ring14)),
    _scene("quick", name="quick_s8_r2", spp=8, scale=1.0, replicate=2),
    _scene("quick", name="quick_s8_r4", spp=8, scale=1.0, replicate=4),
    _scene("quick", name="quick_s8_r5", spp=8, scale=1.0, replicate=5),
    _scene("quick", name="quick_s8_r6", spp=8, scale=1.0, replicate=6),
    _scene("quick", name="quick_s16_r7", spp=16, scale=1.0, replicate=7),
    _scene("quick", name="quick_big_s8_r2", spp=8, scale=1.0, edit=_big_dots, replicate=2),
    _scene("quick", name="quick_steep14_half", spp=8, scale=0.6, edit=_chain(_big_dots, _steep_ring14)),
    _scene("quick", name="quick_lowlight_half", spp=8, scale=0.7, edit=_chain(_big_dots, _low_light)),
    _scene(
        "quick", name="quick_defocus_s8_r3", spp=8, scale=1.0, edit=_chain(_big_dots, _defocus), replicate=3
    ),
    _scene("paper", name="paper_half", spp=8, scale=0.5),
    _scene("paper", name="paper_08", spp=8, scale=0.8, replicate=1),
    # higher spp (the render noise falls as 1 / sqrt(spp), the sensor's does not): the
    # presets' own 32 and 64 spp and the study's 16
    _scene("quick", name="quick_s32_r8", spp=32, scale=1.0, replicate=8),
    _scene("quick", name="quick_s32_r9", spp=32, scale=1.0, replicate=9),
    _scene("quick", name="quick_s64_r10", spp=64, scale=1.0, replicate=10),
    _scene("quick", name="quick_s64_r11", spp=64, scale=1.0, replicate=11),
    _scene("quick", name="quick_half_s32_r12", spp=32, scale=0.6, replicate=12),
    _scene("quick", name="quick_big_s32_r13", spp=32, scale=1.0, edit=_big_dots, replicate=13),
    _scene("quick", name="quick_big_half_s64_r14", spp=64, scale=0.5, edit=_big_dots, replicate=14),
    _scene(
        "quick",
        name="quick_lowlight_s32_r15",
        spp=32,
        scale=1.0,
        edit=_chain(_big_dots, _low_light),
        replicate=15,
    ),
    _scene(
        "quick",
        name="quick_steep14_half_s32_r16",
        spp=32,
        scale=0.6,
        edit=_chain(_big_dots, _steep_ring14),
        replicate=16,
    ),
    _scene(
        "quick",
        name="quick_defocus_s32_r17",
        spp=32,
        scale=1.0,
        edit=_chain(_big_dots, _defocus),
        replicate=17,
    ),
    _scene("paper", name="paper_half_s16_r2", spp=16, scale=0.5, replicate=2),
    _scene("paper", name="paper_06_s32_r3", spp=32, scale=0.6, replicate=3),
    _scene("paper", name="paper_half_s64_r4", spp=64, scale=0.5, replicate=4),
    # the sensor noise relative to the dot's contrast (the term of the white and black levels,
    # docs/conventions.md): small dots in low light (2-3 x the presets' noise / contrast) and
    # the same scenes without sensor noise (the edge residual's part alone)
    _scene("quick", name="quick_lowlight_small_s16_r18", spp=16, scale=1.0, edit=_low_light, replicate=18),
    _scene("quick", name="quick_lowlight_small_half_r19", spp=16, scale=0.6, edit=_low_light, replicate=19),
    _scene(
        "quick",
        name="quick_lowlight_steep14_half_r20",
        spp=16,
        scale=0.6,
        edit=_chain(_low_light, _steep_ring14),
        replicate=20,
    ),
    _scene("paper", name="paper_lowlight_half_s16_r5", spp=16, scale=0.5, edit=_low_light, replicate=5),
    _scene("quick", name="quick_clean_s16_r21", spp=16, scale=1.0, edit=_no_sensor_noise, replicate=21),
    _scene("quick", name="quick_clean_half_s8_r22", spp=8, scale=0.6, edit=_no_sensor_noise, replicate=22),
    _scene("paper", name="paper_clean_half_s16_r6", spp=16, scale=0.5, edit=_no_sensor_noise, replicate=6),
    # the example site (issue 14): colour, the sunsky's light, a parapet's shadow on the top row
    # (wholly, and with the parapet 0.4 m deep its edge across the top row's code rings)
    _scene(SITE, name="site_s16_r23", spp=16, scale=1.0, replicate=23),
    _scene(SITE, name="site_s32_r24", spp=32, scale=1.0, replicate=24),
    _scene(SITE, name="site_half_s16_r25", spp=16, scale=0.6, replicate=25),
    _scene(SITE, name="site_deep04_s16_r26", spp=16, scale=1.0, edit=_parapet_04, replicate=26),
    _scene(SITE, name="site_s16_r27", spp=16, scale=1.0, replicate=27),
    _scene(SITE, name="site_s8_r28", spp=8, scale=1.0, replicate=28),
    _scene(SITE, name="site_half_s32_r29", spp=32, scale=0.6, replicate=29),
    _scene(SITE, name="site_deep04_s32_r30", spp=32, scale=1.0, edit=_parapet_04, replicate=30),
]


def build_scene(spec):
    """The :class:`scenes.scene.Scene` of one fit-scene spec."""
    import copy

    from facadebench.scenes.scene import load_scene, parse_scene, scene_to_dict
    from facadebench.study.paper import replicate_scene

    d = copy.deepcopy(scene_to_dict(load_scene(spec["base"])))
    d["scene"]["name"] = spec["name"]
    if spec["edit"] is not None:
        spec["edit"](d)
    return replicate_scene(parse_scene(d, file=spec["name"]), spec["replicate"])


def render(specs, work: Path) -> None:
    from facadebench.render.imageset import render_image_set

    for spec in specs:
        print(f"render {spec['name']} (scale {spec['scale']}, {spec['spp']} spp)", flush=True)
        render_image_set(
            build_scene(spec),
            work / spec["name"],
            spp=spec["spp"],
            resolution_scale=spec["scale"],
            progress=False,
        )


def true_biases(img: np.ndarray, scene, R_wc: np.ndarray) -> dict[int, np.ndarray]:
    """target id -> the raw centre minus the centre corrected with the true lens and the true
    plane normal (px, (col, row)): the eccentricity (and distortion) bias of each detection."""
    from facadebench.detect import bias
    from facadebench.detect.ring import detect_rings

    cam = scene.camera
    n_cam = bias.normal_in_camera(scene.slope.normal, R_wc)
    raw = {d.target_id: d for d in detect_rings(img, scene.targets.family)}
    cor = detect_rings(
        img, scene.targets.family, lens=cam.lens, sensor=cam.sensor, normals={t: n_cam for t in raw}
    )
    return {
        d.target_id: np.array([raw[d.target_id].col_px - d.col_px, raw[d.target_id].row_px - d.row_px])
        for d in cor
        if d.target_id in raw
    }


def extract_rows(folder: Path, *, scene_name: str, scene, spp: int) -> list[dict]:
    """Detect every image of an image set (default options) and match with its truth: one
    dict per matched detection (:data:`CSV_COLUMNS`); ``scene`` the image set's own
    (``scene.toml``: the rendered camera)."""
    from facadebench.detect.observations import list_images, read_image
    from facadebench.detect.ring import detect_rings
    from facadebench.formats.image_points import read_image_points

    family = scene.targets.family
    focal_px = scene.camera.lens.focal_px(scene.camera.sensor)
    poses = json.loads((folder / "truth" / "cameras.json").read_text())["images"]

    tp = read_image_points(folder / "truth" / "image_points.csv")
    truth = {
        (im, int(t)): (float(c), float(r), float(inc))
        for im, t, c, r, inc in zip(tp.image, tp.target_id, tp.col_px, tp.row_px, tp.incidence_deg)
    }
    rows = []
    for p in list_images(folder):
        img = read_image(p)
        ecc = true_biases(img, scene, np.array(poses[p.stem]["R_world_from_camera"], float))
        for det in detect_rings(img, family):
            t = truth.get((p.stem, det.target_id))
            if t is None:
                continue
            ec, er = det.col_px - t[0], det.row_px - t[1]
            if np.hypot(ec, er) > 3.0:
                continue
            rows.append(
                dict(
                    scene=scene_name,
                    image=p.stem,
                    target_id=det.target_id,
                    sigma_fit_px=det.sigma_px,
                    a_px=det.ellipse[2],
                    b_px=det.ellipse[3],
                    theta_rad=det.ellipse[4],
                    contrast=abs(det.contrast),
                    noise=det.image_noise,
                    edge_width_px=edge_width_px(img, det),
                    rms_px=det.rms_px,
                    n_edge=det.n_edge,
                    incidence_deg=t[2],
                    focal_px=focal_px,
                    flat_noise=dot_noise(img, det),
                    ecc_col_px=float(ecc[det.target_id][0]) if det.target_id in ecc else float("nan"),
                    ecc_row_px=float(ecc[det.target_id][1]) if det.target_id in ecc else float("nan"),
                    spp=spp,
                    err_col_px=ec,
                    err_row_px=er,
                )
            )
    return rows


def _kept_rows(specs) -> list[dict]:
    """The rows of the existing fit table whose scene is a fit scene not in ``specs`` (an
    extract of some scenes replaces theirs and keeps the rest); none from a table of other
    columns."""
    if not CSV_PATH.is_file():
        return []
    with gzip.open(CSV_PATH, "rt") as fh:
        r = csv.DictReader(fh)
        if tuple(r.fieldnames or ()) != CSV_COLUMNS:
            return []
        redo = {s["name"] for s in specs}
        known = {s["name"] for s in FIT_SCENES}
        return [row for row in r if row["scene"] in known and row["scene"] not in redo]


def extract(specs, work: Path) -> None:
    from facadebench.scenes.scene import load_scene

    kept = _kept_rows(specs)
    rows = []
    for spec in specs:
        folder = work / spec["name"]
        sc = load_scene(str(folder / "scene.toml"))
        r = extract_rows(folder, scene_name=spec["name"], scene=sc, spp=spec["spp"])
        print(f"extract {spec['name']}: {len(r)} detections", flush=True)
        rows.extend(r)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    fresh = [[f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in CSV_COLUMNS] for r in rows]
    order = {s["name"]: k for k, s in enumerate(FIT_SCENES)}
    table = fresh + [[r[c] for c in CSV_COLUMNS] for r in kept]
    table.sort(key=lambda r: order[r[0]])  # stable: the fit scenes' order, then image order
    for r in table:
        w.writerow(r)
    DATA.mkdir(parents=True, exist_ok=True)
    with open(CSV_PATH, "wb") as fh:  # mtime 0: the same data gives the same bytes
        with gzip.GzipFile(fileobj=fh, mode="wb", mtime=0) as gz:
            gz.write(buf.getvalue().encode())
    print(f"{CSV_PATH}: {len(table)} rows ({len(kept)} kept of the scenes not extracted again)")


def read_fit_table(path: Path = CSV_PATH) -> dict[str, np.ndarray]:
    """The fit table as columns (strings for scene / image, floats else)."""
    with gzip.open(path, "rt") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for c in CSV_COLUMNS:
        vals = [r[c] for r in rows]
        out[c] = np.array(vals) if c in ("scene", "image") else np.array(vals, float)
    return out


def _model(p: np.ndarray, meta=None):
    """The model of the fit's parameters (log fit_scale, radius exponent, minor and major
    axis-ratio exponents, log misfit_px, log (floor_px - MIN_FLOOR_PX), log minor and major
    level-noise scale, level-noise radius exponent, log minor and major eccentricity_scale)."""
    from facadebench.detect.sigma import SigmaModel

    return SigmaModel(
        fit_scale=float(np.exp(p[0])),
        radius_exponent=float(p[1]),
        minor_axis_ratio_exponent=float(p[2]),
        major_axis_ratio_exponent=float(p[3]),
        misfit_px=float(np.exp(p[4])),
        floor_px=float(MIN_FLOOR_PX + np.exp(p[5])),
        minor_level_noise_scale=float(np.exp(p[6])),
        major_level_noise_scale=float(np.exp(p[7])),
        level_noise_radius_exponent=float(p[8]),
        minor_eccentricity_scale=float(np.exp(p[9])),
        major_eccentricity_scale=float(np.exp(p[10])),
        meta=meta,
    )


#: Smallest floor_px the fit gives: the likelihood of the fit data alone lets it fall to 0
#: (the misfit share carries the smallest sigmas), a centre finer than this no rendered set
#: measures.
MIN_FLOOR_PX = 1e-3


def axis_unit_vectors(t: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) unit vectors (col, row) of each row's minor and of its major ellipse axis (the
    major axis at ``theta_rad`` from +col toward +row)."""
    th = t["theta_rad"]
    major = np.stack([np.cos(th), np.sin(th)], axis=1)
    minor = np.stack([-np.sin(th), np.cos(th)], axis=1)
    return minor, major


def axis_errors(t: dict[str, np.ndarray], *, corrected: bool = False) -> np.ndarray:
    """(n, 2) each row's true centre error (px) projected on its minor (column 0) and major
    axis (column 1); ``corrected``: of the bias-corrected centre (``err - ecc``)."""
    e = np.stack([t["err_col_px"], t["err_row_px"]], axis=1)
    if corrected:
        e = e - np.stack([t["ecc_col_px"], t["ecc_row_px"]], axis=1)
    minor, major = axis_unit_vectors(t)
    return np.stack([np.sum(e * minor, axis=1), np.sum(e * major, axis=1)], axis=1)


def _sigma(model, t: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 2) the model's sigma along the minor and the major axis (px)."""
    return model.axis_sigma_px(
        sigma_fit_px=t["sigma_fit_px"],
        rms_px=t["rms_px"],
        a_px=t["a_px"],
        b_px=t["b_px"],
        eccentricity_px=_eccentricity(t),
        relative_noise=relative_noise(t),
    )


def relative_noise(t: dict[str, np.ndarray]) -> np.ndarray:
    """(n,) each row's noise over its dot's contrast (the model's level-noise feature): the
    larger of the image's noise and the dot's flat noise (``flat_noise``, 0 where unknown), as
    :func:`detect.sigma.relative_noise`."""
    c = np.abs(t["contrast"])
    n = np.maximum(t["noise"], np.nan_to_num(t["flat_noise"], nan=0.0))
    return np.where(c > 0, n / np.where(c > 0, c, 1.0), 0.0)


def _noise_sigma(model, t: dict[str, np.ndarray]) -> np.ndarray:
    return model.axis_noise_sigma_px(
        sigma_fit_px=t["sigma_fit_px"],
        rms_px=t["rms_px"],
        a_px=t["a_px"],
        b_px=t["b_px"],
        relative_noise=relative_noise(t),
    )


def _eccentricity(t: dict[str, np.ndarray]) -> np.ndarray:
    from facadebench.detect.sigma import eccentricity_scale_px

    return eccentricity_scale_px(a_px=t["a_px"], b_px=t["b_px"], focal_px=t["focal_px"])


def _minimise(f, p0):
    from scipy.optimize import minimize

    r = minimize(f, p0, method="Nelder-Mead", options=dict(maxiter=40000, xatol=1e-9, fatol=1e-10))
    return minimize(f, r.x, method="BFGS").x


def _scene_weights(scene: np.ndarray) -> np.ndarray:
    """(n,) weights that give every fit scene the same total weight (mean 1): the paper
    scenes have 7 x the detections of a quick scene and would set the fit alone."""
    names, inv, counts = np.unique(scene, return_inverse=True, return_counts=True)
    w = 1.0 / counts[inv]
    return w * len(w) / w.sum()


def _nll(w: np.ndarray, e: np.ndarray, sig: np.ndarray) -> float:
    """``sum w sum_axes (log sigma + e^2 / (2 sigma^2))`` of (n, 2) errors and sigmas."""
    v = sig * sig
    return float(np.sum(w[:, None] * (0.5 * np.log(v) + 0.5 * e * e / v)))


def fit_ml(t: dict[str, np.ndarray]) -> np.ndarray:
    """Maximum likelihood of zero-mean normal errors along each dot's minor and major axis
    (independent), every scene weighted alike (:func:`_scene_weights`), in two steps: the
    noise part (log fit_scale, radius exponent, minor and major axis-ratio exponents, log
    misfit_px, log floor_px above :data:`MIN_FLOOR_PX`, log minor and major level-noise
    scale, level-noise radius exponent) on the errors of the centres corrected with the true
    camera and plane normal (``err - ecc`` projected on the axes, the rows where that
    correction exists), then the two log eccentricity scales on the raw errors with the noise
    part fixed.  Returns the eleven parameters (:func:`_model`)."""
    ok = np.isfinite(t["ecc_col_px"]) & np.isfinite(t["ecc_row_px"])
    tc = {k: v[ok] for k, v in t.items()}
    wc = _scene_weights(tc["scene"])
    ec = axis_errors(tc, corrected=True)

    def nll_noise(p):
        return _nll(wc, ec, _noise_sigma(_model(np.r_[p, 0.0, 0.0]), tc))

    pn = _minimise(
        nll_noise, np.array([0.3, 0.0, 0.0, 0.0, np.log(0.02), np.log(0.001), np.log(0.5), np.log(0.5), -0.5])
    )
    w = _scene_weights(t["scene"])
    e = axis_errors(t)

    def nll(pk):
        return _nll(w, e, _sigma(_model(np.r_[pn, pk]), t))

    pk = _minimise(nll, np.array([0.0, 0.0]))
    return np.r_[pn, pk]


def shipped_sigma(t: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 2) sigma (px) along the minor and major axis of the fit table's rows under the
    shipped model (their true focal lengths)."""
    from facadebench.detect.sigma import load_sigma_model

    return _sigma(load_sigma_model(), t)


def refit_sigma(t: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 2) sigma (px) along the minor and major axis of the fit table's rows under a fresh
    fit of that table (no file written)."""
    return _sigma(_model(fit_ml(t)), t)


def _rms_sigma(sig: np.ndarray) -> np.ndarray:
    return np.sqrt(0.5 * np.sum(sig * sig, axis=1))


def _spread(t, sig, m) -> list[float]:
    """[n, RMS of err_col / s, of err_row / s (s the RMS sigma), RMS of the minor-axis error /
    sigma_minor, of the major-axis error / sigma_major] of the rows ``m``; ``sig`` (n,) an
    isotropic sigma (used for both axes) or (n, 2) per axis."""
    sig = np.asarray(sig, float)
    if sig.ndim == 1:
        sig = np.stack([sig, sig], axis=1)
    s_iso = _rms_sigma(sig[m])
    ea = axis_errors({k: v[m] for k, v in t.items()})

    def rms(z):
        return float(np.sqrt(np.mean(z**2)))

    return [
        int(m.sum()),
        rms(t["err_col_px"][m] / s_iso),
        rms(t["err_row_px"][m] / s_iso),
        rms(ea[:, 0] / sig[m, 0]),
        rms(ea[:, 1] / sig[m, 1]),
    ]


def spread_by_scene(t, sig) -> dict[str, list[float]]:
    """Per scene: :func:`_spread`."""
    return {str(s): _spread(t, sig, t["scene"] == s) for s in dict.fromkeys(t["scene"])}


def spread_by_spp(t, sig) -> dict[str, list[float]]:
    """Per preset and spp (``quick_s32``, ...): :func:`_spread`."""
    out = {}
    base = np.array([str(s).split("_")[0] for s in t["scene"]])
    for b in dict.fromkeys(base):
        for spp in sorted(set(t["spp"][base == b])):
            out[f"{b}_s{int(spp)}"] = _spread(t, sig, (base == b) & (t["spp"] == spp))
    return out


def fit(plot: str | None = None) -> None:
    t = read_fit_table()
    p = fit_ml(t)
    sig = _sigma(_model(p), t)
    before = spread_by_scene(t, t["sigma_fit_px"])
    after = spread_by_scene(t, sig)
    by_spp = spread_by_spp(t, sig)
    meta = {
        "date": _dt.date.today().isoformat(),
        "data": "detect/data/sigma_fit.csv.gz",
        "data_sha256": hashlib.sha256(CSV_PATH.read_bytes()).hexdigest(),
        "command": COMMAND,
        "n_detections": int(len(sig)),
        "spread": "per scene: [n, RMS of err_col / sigma_px, of err_row / sigma_px (sigma_px the RMS "
        "of the two axes' sigma), of the minor-axis error / sigma_minor, of the major-axis error / "
        "sigma_major]",
        "spread_conic_fit_sigma": before,
        "spread_model_sigma": after,
        "spread_model_sigma_by_spp": by_spp,
    }
    model = _model(p, meta)
    MODEL_PATH.write_text(json.dumps(model.to_dict(), indent=1) + "\n")
    print(
        f"fit_scale {model.fit_scale:.4f}, radius_exponent {model.radius_exponent:.4f}, "
        f"axis_ratio_exponent minor {model.minor_axis_ratio_exponent:.4f} major "
        f"{model.major_axis_ratio_exponent:.4f}, misfit_px {model.misfit_px:.5f}, floor_px "
        f"{model.floor_px:.5f}, level_noise_scale minor {model.minor_level_noise_scale:.4f} major "
        f"{model.major_level_noise_scale:.4f} radius exponent {model.level_noise_radius_exponent:.4f}, "
        f"eccentricity_scale minor {model.minor_eccentricity_scale:.4f} major "
        f"{model.major_eccentricity_scale:.4f} ({len(sig)} detections)"
    )
    print(f"{'scene':20s} {'n':>5s}  conic-fit sigma col/row   model col/row/minor/major")
    for s in before:
        b, a = before[s], after[s]
        print(f"{s:20s} {b[0]:5d}  {b[1]:6.2f} {b[2]:6.2f}      " + " ".join(f"{x:6.2f}" for x in a[1:]))
    for k, v in by_spp.items():
        print(f"{k:20s} {v[0]:5d}  model col/row/minor/major " + " ".join(f"{x:6.2f}" for x in v[1:]))
    print(f"{MODEL_PATH} written")
    if plot:
        _plot(t, sig, plot)


def _plot(t, sig, path) -> None:
    """Left: |error| along each axis against that axis's model sigma; right: the RMS of
    error / sigma in 12 bins of equal count per axis, and of the conic fit's own sigma."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ea = axis_errors(t)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.2))
    for j, (lab, mk) in enumerate((("minor axis", "."), ("major axis", "+"))):
        ax[0].loglog(sig[:, j], np.abs(ea[:, j]), mk, ms=2.5, alpha=0.4, label=lab)
    lim = [1e-3, 1.0]
    ax[0].plot(lim, lim, "k-", lw=0.8)
    ax[0].set_xlabel("model sigma of the axis (px)")
    ax[0].set_ylabel("|error along the axis| (px)")
    ax[0].set_xlim(3e-3, 0.2)
    ax[0].set_ylim(5e-4, 0.3)
    ax[0].legend(fontsize=8, markerscale=4)
    # binned: RMS normalised error against predicted sigma (should be 1 everywhere)
    for j, lab in enumerate(("minor axis", "major axis")):
        for what, s_used in (("conic-fit sigma", t["sigma_fit_px"]), ("model sigma", sig[:, j])):
            bins = np.array_split(np.argsort(sig[:, j]), 12)
            x = [np.median(sig[b, j]) for b in bins]
            z = [np.sqrt(np.mean(ea[b, j] ** 2 / s_used[b] ** 2)) for b in bins]
            ax[1].semilogx(x, z, "o-" if what == "model sigma" else "x--", label=f"{lab}, {what}")
    ax[1].axhline(1.0, color="k", lw=0.8)
    ax[1].set_xlabel("model sigma of the axis (px), 12 bins of equal count")
    ax[1].set_ylabel("RMS of error / sigma along the axis")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"{path} written")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", default=str(ROOT / "out" / "sigma"), help="folder of the rendered image sets")
    p.add_argument("--only", choices=("render", "extract", "fit"), help="run one step")
    p.add_argument("--scenes", help="comma-separated subset of the fit scenes (render / extract)")
    p.add_argument("--plot", help="write the figure here (fit)")
    a = p.parse_args(argv)
    work = Path(a.work)
    specs = FIT_SCENES
    if a.scenes:
        want = set(a.scenes.split(","))
        specs = [s for s in FIT_SCENES if s["name"] in want]
    if a.only in (None, "render"):
        render(specs, work)
    if a.only in (None, "extract"):
        extract(specs, work)
    if a.only in (None, "fit"):
        fit(a.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
