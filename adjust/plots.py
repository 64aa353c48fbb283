"""The plots a photogrammetrist reads beside an adjustment's ``report.md`` (matplotlib, Agg):

- ``residuals.png``: the image residual vectors (projection − measurement) of each image on its
  image frame (px, column right, row down as in the image), magnified, with a scale arrow whose
  label gives its length in px;
- ``points.png``: the object points on the facade, in the slope's plane (x along the base AB,
  s up the slope, m; the plane fitted to the points), with their error ellipses (1 σ from the
  marginal covariance, magnified by a stated factor) and, where the truth is known, the
  true-error vectors (estimate − truth, magnified by the same factor);
- ``w_test.png``: the histogram of the normalised residuals (Baarda's w, each component once)
  with the critical value ±``critical_w`` and the N(0, 1) density;
- ``distortion.png``: the radial distortion (px) against the radius (px from the principal
  point, and in mm on the sensor) out to the sensor's half diagonal, of the estimated lens and
  of a reference lens (the prior, or the truth), from the lens models' own functions; an
  adjustment of several camera bodies: each body's curves, labelled with its id, each on its
  own sensor (residuals.png then frames every image in the largest body's format).

Each function writes one PNG and returns the numbers it plotted (:class:`Plotted`), so that a
test checks them rather than the pixels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from facadebench.camera import distortion_px
from facadebench.formats.figures import pyplot, write_figure

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor
    from facadebench.formats.points import PointSet
    from facadebench.formats.residuals import Residuals

__all__ = [
    "Plotted",
    "residual_vectors_plot",
    "point_ellipses_plot",
    "w_histogram_plot",
    "distortion_curve_plot",
    "slope_plane_axes",
    "nice_length",
    "write_adjustment_plots",
    "PLOT_FILES",
]


@dataclass
class Plotted:
    """What a plot shows: its file and the numbers drawn (plot-specific keys, units in names)."""

    path: Path
    values: dict = field(default_factory=dict)


def _save(fig, path: Path) -> Path:
    return write_figure(fig, path)


def nice_length(x: float) -> float:
    """The largest of 1, 2, 5 × 10^k not above ``x`` (> 0): a scale bar's round length."""
    if not x > 0 or not math.isfinite(x):
        return 1.0
    e = math.floor(math.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10**e <= x * (1 + 1e-12):
            return m * 10**e
    return 10.0 ** (e - 1) * 5.0  # pragma: no cover - unreachable


def residual_vectors_plot(
    residuals: Residuals, path: str | Path, *, width_px: int, height_px: int
) -> Plotted:
    """Residual vectors per image (``residuals``: :class:`facadebench.formats.residuals.Residuals`),
    one panel each on the image frame (0..width_px, 0..height_px, row down). The vectors are
    magnified by ``magnification`` (image px per residual px) so that the largest is 8 % of the
    width; the scale arrow is ``arrow_px`` residual px long (drawn ``arrow_px × magnification``).
    Values: ``magnification``, ``arrow_px``, ``arrow_drawn_px``, ``arrow_label``, ``rms_px`` per image."""
    plt = pyplot()
    images = list(dict.fromkeys(residuals.image))
    v = np.stack([residuals.v_col_px, residuals.v_row_px], axis=1)
    ok = np.isfinite(v).all(axis=1)
    vmax = float(np.abs(v[ok]).max()) if ok.any() else 1.0
    arrow_px = nice_length(0.5 * max(vmax, 1e-9))
    magnification = 0.08 * width_px / max(vmax, 1e-9)
    ncol = min(len(images), 3) or 1
    nrow = max(1, math.ceil(len(images) / ncol))
    fig, axs = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.9 * nrow), squeeze=False)
    rms = {}
    for ax in axs.flat[len(images) :]:
        ax.set_visible(False)
    image_arr = np.asarray(residuals.image)
    for ax, name in zip(axs.flat, images):
        sel = (image_arr == name) & ok
        q = np.stack([residuals.col_px[sel], residuals.row_px[sel]], axis=1)
        rms[name] = float(np.sqrt((v[sel] ** 2).sum(axis=1).mean())) if sel.any() else math.nan
        ax.quiver(
            q[:, 0],
            q[:, 1],
            v[sel, 0] * magnification,
            v[sel, 1] * magnification,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.004,
            color="C3",
        )
        ax.plot(q[:, 0], q[:, 1], ".", color="k", ms=2)
        x0, y0 = 0.05 * width_px, 0.93 * height_px
        ax.annotate(
            "",
            xy=(x0 + arrow_px * magnification, y0),
            xytext=(x0, y0),
            arrowprops={"arrowstyle": "->", "color": "C0", "lw": 1.5},
        )
        ax.text(x0, y0 - 0.03 * height_px, f"{arrow_px:g} px", color="C0", fontsize=8)
        ax.set_xlim(0, width_px)
        ax.set_ylim(height_px, 0)
        ax.set_aspect("equal")
        ax.set_xlabel("column [px]")
        ax.set_ylabel("row [px]")
        ax.set_title(f"{name}: residual RMS {rms[name]:.3f} px (vectors ×{magnification:.0f})", fontsize=9)
    p = _save(fig, Path(path))
    return Plotted(
        p,
        {
            "magnification": magnification,
            "arrow_px": arrow_px,
            "arrow_drawn_px": arrow_px * magnification,
            "arrow_label": f"{arrow_px:g} px",
            "rms_px": rms,
        },
    )


def slope_plane_axes(xyz_m: np.ndarray) -> np.ndarray:
    """(2, 3) unit rows ``(x, s)`` of the plane fitted to the points ``xyz_m`` (N, 3, object
    frame, m): x the object X axis (along AB) projected into the plane, s in the plane,
    perpendicular to x, pointing up (positive object Y)."""
    X = np.asarray(xyz_m, float)
    _, _, vt = np.linalg.svd(X - X.mean(axis=0))
    n = vt[2]
    ex = np.array([1.0, 0.0, 0.0]) - n * n[0]
    ex /= np.linalg.norm(ex)
    es = np.cross(n, ex)
    if es[1] < 0:
        es = -es
    return np.stack([ex, es])


def point_ellipses_plot(
    points: PointSet,
    path: str | Path,
    *,
    truth_xyz_m: np.ndarray | None = None,
    magnification: float | None = None,
) -> Plotted:
    """Object points (``points``: :class:`facadebench.formats.points.PointSet` with ``cov_m2``
    or ``sigma_m``) on the slope's plane (:func:`slope_plane_axes`, origin the points' mean), with
    1-σ error ellipses of the in-plane marginal covariance magnified by ``magnification``
    (default: the largest semi-axis 4 % of the facade's extent) and, with ``truth_xyz_m`` (N, 3,
    the same order), the true-error vectors magnified by the same factor. Values:
    ``magnification``, ``semi_axes_m`` (N, 2, major first), ``true_error_in_plane_m`` (N, 2) or None."""
    plt = pyplot()
    from matplotlib.patches import Ellipse

    xyz = np.asarray(points.xyz_m, float)
    axes = slope_plane_axes(xyz)
    uv = (xyz - xyz.mean(axis=0)) @ axes.T
    if points.cov_m2 is not None:
        cov = np.asarray(points.cov_m2, float)
    elif points.sigma_m is not None:
        cov = np.stack([np.diag(s**2) for s in np.asarray(points.sigma_m, float)])
    else:
        cov = np.full((len(xyz), 3, 3), np.nan)
    c2 = np.einsum("ij,njk,lk->nil", axes, cov, axes)
    semi = np.full((len(xyz), 2), np.nan)
    angle = np.zeros(len(xyz))
    for i, c in enumerate(c2):
        if np.isfinite(c).all():
            w, vec = np.linalg.eigh(c)
            semi[i] = np.sqrt(np.clip(w[::-1], 0, None))
            angle[i] = math.degrees(math.atan2(vec[1, 1], vec[0, 1]))
    extent = float(np.ptp(uv, axis=0).max()) if len(uv) > 1 else 1.0
    err = None
    if truth_xyz_m is not None:
        err = (xyz - np.asarray(truth_xyz_m, float)) @ axes.T
    if magnification is None:
        big = np.nanmax(semi) if np.isfinite(semi).any() else np.nan
        if err is not None:
            big = np.nanmax([big, float(np.abs(err).max())])
        magnification = 0.04 * extent / big if big > 0 else 1.0
    fig, ax = plt.subplots(figsize=(7, 5))
    roles = points.roles if points.roles is not None else np.array(["point"] * len(xyz))
    for i in range(len(xyz)):
        if np.isfinite(semi[i]).all():
            ax.add_patch(
                Ellipse(
                    uv[i],
                    2 * semi[i, 0] * magnification,
                    2 * semi[i, 1] * magnification,
                    angle=angle[i],
                    fill=False,
                    color="C0",
                    lw=1,
                )
            )
    ctrl = np.asarray(roles) == "control"
    ax.plot(uv[~ctrl, 0], uv[~ctrl, 1], ".", color="k", ms=3, label="points")
    if ctrl.any():
        ax.plot(uv[ctrl, 0], uv[ctrl, 1], "^", color="C2", ms=6, label="control")
    if err is not None:
        ax.quiver(
            uv[:, 0],
            uv[:, 1],
            err[:, 0] * magnification,
            err[:, 1] * magnification,
            angles="xy",
            scale_units="xy",
            scale=1,
            width=0.003,
            color="C3",
            label="true error",
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x along the base AB [m]")
    ax.set_ylabel("s up the slope [m]")
    ax.set_title(
        f"1-σ error ellipses{' and true errors' if err is not None else ''}, ×{magnification:.0f}", fontsize=9
    )
    ax.legend(fontsize=8, loc="upper right")
    ax.margins(0.08)
    p = _save(fig, Path(path))
    return Plotted(p, {"magnification": magnification, "semi_axes_m": semi, "true_error_in_plane_m": err})


def w_histogram_plot(residuals: Residuals, path: str | Path, *, critical_w: float = 3.29) -> Plotted:
    """Histogram of Baarda's w of every residual component (``w_col``, ``w_row``; NaN left out)
    as a density, with ±``critical_w`` and the N(0, 1) density. Values: ``counts`` (per bin),
    ``edges``, ``n`` (components), ``n_beyond`` (|w| > critical_w)."""
    plt = pyplot()
    w = np.concatenate([np.asarray(residuals.w_col, float), np.asarray(residuals.w_row, float)])
    w = w[np.isfinite(w)]
    lim = max(float(np.abs(w).max()) if w.size else 0.0, critical_w) * 1.1
    edges = np.linspace(-lim, lim, 41)
    counts, _ = np.histogram(w, bins=edges)
    fig, ax = plt.subplots(figsize=(6, 4))
    width = edges[1] - edges[0]
    ax.bar(edges[:-1], counts / max(w.size * width, 1e-300), width=width, align="edge", color="C0", alpha=0.6)
    x = np.linspace(-lim, lim, 400)
    ax.plot(x, np.exp(-0.5 * x**2) / math.sqrt(2 * math.pi), "k-", lw=1, label="N(0, 1)")
    for s in (-1, 1):
        ax.axvline(s * critical_w, color="C3", ls="--", lw=1)
    n_beyond = int((np.abs(w) > critical_w).sum())
    ax.set_xlabel("normalised residual w")
    ax.set_ylabel("density")
    ax.set_title(f"{w.size} residual components, {n_beyond} beyond ±{critical_w:g}", fontsize=9)
    ax.legend(fontsize=8)
    p = _save(fig, Path(path))
    return Plotted(p, {"counts": counts, "edges": edges, "n": int(w.size), "n_beyond": n_beyond})


def distortion_curve_plot(
    lenses: dict[str, LensModel],
    sensor: Sensor,
    path: str | Path,
    *,
    n: int = 200,
    sensors: Mapping[str, Sensor] | None = None,
) -> Plotted:
    """The distortion |Δ| (px, :func:`facadebench.camera.distortion_px`) along the diagonal from
    the image centre to the corner (the radius in px, and in mm with the sensor's pitch) of each
    lens in ``lenses`` (label -> model on ``sensor``; ``sensors``: label -> the sensor of that
    lens where the lenses are of several camera bodies). Values: ``radius_px`` (n,) of
    ``sensor``, ``radius_px_by_lens`` {label: (n,)}, ``distortion_px`` {label: (n,)}."""
    plt = pyplot()
    t = np.linspace(0.0, 1.0, n)

    def diagonal(sn: Sensor) -> tuple[np.ndarray, np.ndarray]:
        w, h = sn.width_px, sn.height_px
        centre = np.array([w / 2.0, h / 2.0])
        corner = np.array([w - 0.5, h - 0.5])
        return centre + t[:, None] * (corner - centre), t * float(np.linalg.norm(corner - centre))

    on = {k: (sensors or {}).get(k, sensor) for k in lenses}
    radius = diagonal(sensor)[1]
    radii, curves = {}, {}
    for k, lens in lenses.items():
        pix, radii[k] = diagonal(on[k])
        curves[k] = np.linalg.norm(distortion_px(lens, pix, sensor=on[k]), axis=1)
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, d in curves.items():
        ax.plot(radii[k], d, label=k)
    ax.set_xlabel("radius from the image centre [px]")
    ax.set_ylabel("distortion [px]")
    pitches = {getattr(sn, "pixel_pitch_mm", None) for sn in on.values()} | {
        getattr(sensor, "pixel_pitch_mm", None)
    }
    pitch = next(iter(pitches)) if len(pitches) == 1 else None  # a mm axis only for one pitch
    if pitch:
        sec = ax.secondary_xaxis("top", functions=(lambda r: r * pitch, lambda m: m / pitch))
        sec.set_xlabel("radius on the sensor [mm]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    p = _save(fig, Path(path))
    return Plotted(p, {"radius_px": radius, "radius_px_by_lens": radii, "distortion_px": curves})


#: the files :func:`write_adjustment_plots` writes (without ``prefix``)
PLOT_FILES = ("residuals.png", "points.png", "w_test.png", "distortion.png")


def _camera_lens(cam: dict, key: str, where: str):
    from facadebench.formats.cameras import parse_camera

    doc = {
        "model": cam["model"],
        **cam["sensor"],
        "params": {p["name"]: p[key] for p in cam["parameters"]},
    }
    c = parse_camera(doc, where=where)
    return c.lens, c.sensor


def write_adjustment_plots(
    adjustment_dir: str | Path,
    *,
    out: str | Path | None = None,
    prefix: str = "",
    critical_w: float = 3.29,
    truth: str | Path | None = None,
) -> dict[str, Plotted]:
    """Write the four plots (module docstring) of the adjustment in ``adjustment_dir`` (its
    ``adjustment.json``, ``points.csv``, ``residuals.csv``) into ``out`` (default: the same
    folder), named ``prefix + PLOT_FILES``. ``truth``: an image set whose ``truth/targets.csv``
    gives the true-error vectors and ``truth/cameras.json`` the true lens of the distortion
    plot (else the prior camera the adjustment started from). Returns {file name: Plotted}."""
    import json

    from facadebench.formats.cameras import read_camera_set
    from facadebench.formats.points import read_points
    from facadebench.formats.residuals import read_residuals
    from facadebench.formats.targets import read_targets

    d = Path(adjustment_dir)
    out = Path(out) if out is not None else d
    res = read_residuals(d / "residuals.csv")
    pts = read_points(d / "points.csv")
    doc = json.loads((d / "adjustment.json").read_text(encoding="utf-8"))
    # one camera per body (of several bodies: their ids in inputs.cameras, in the same order)
    bodies = (doc.get("inputs") or {}).get("cameras") or [None] * len(doc["cameras"])
    several = len(doc["cameras"]) > 1
    truth_xyz = None
    true_cams = None
    if truth is not None:
        t = read_targets(Path(truth) / "truth" / "targets.csv")
        by_id = {int(i): k for k, i in enumerate(t.target_id)}
        if all(int(i) in by_id for i in pts.ids):
            truth_xyz = np.asarray(t.xyz_m)[[by_id[int(i)] for i in pts.ids]]
        true_cams = read_camera_set(Path(truth) / "truth" / "cameras.json").cameras
    lenses, sensors = {}, {}
    for k, (cam, body) in enumerate(zip(doc["cameras"], bodies)):
        where = f"{d / 'adjustment.json'}: cameras[{k}]"
        est, sn = _camera_lens(cam, "estimate", where)
        tag = f" {body if body is not None else cam.get('name', k)}" if several else ""  # one body: as before
        lenses[f"estimated{tag}"] = est
        if true_cams is not None:
            lenses[f"truth{tag}"] = (
                true_cams[body] if body is not None else next(iter(true_cams.values()))
            ).lens
        else:
            lenses[f"prior{tag}"] = _camera_lens(cam, "nominal", where)[0]
        for label in list(lenses)[-2:]:
            sensors[label] = sn
        if k == 0:
            sensor = sn
    # the residual panels on the largest body's frame (one body: its own)
    width = max(sn.width_px for sn in sensors.values())
    height = max(sn.height_px for sn in sensors.values())
    name = {f: f"{prefix}{f}" for f in PLOT_FILES}
    return {
        name["residuals.png"]: residual_vectors_plot(
            res, out / name["residuals.png"], width_px=width, height_px=height
        ),
        name["points.png"]: point_ellipses_plot(pts, out / name["points.png"], truth_xyz_m=truth_xyz),
        name["w_test.png"]: w_histogram_plot(res, out / name["w_test.png"], critical_w=critical_w),
        name["distortion.png"]: distortion_curve_plot(
            lenses, sensor, out / name["distortion.png"], sensors=sensors if several else None
        ),
    }
