"""Network design (issue 15): the stations and control that meet an accuracy requirement,
chosen before going to the site from the a-priori covariance of the bundle adjustment.

A candidate network is a set of camera stations (exterior orientations: position on an arc
around the wall, height, convergence, roll) and a control layout (which targets, with the
scene's survey σ).  Each is scored without rendering: the normal equations of the
collinearity (the lens model's full ``reprojection_jacobians`` through
:func:`facadebench.camera.chain.observation_jacobians_from_rotation`, at the exact image
points) with the expected image noise, the control as weighted observations, the points
reduced out (Schur complement onto the ``6 M`` exterior orientations and the free camera
parameters), batched over candidates with numpy.  docs/design.md gives the method, the
search strategy and the output columns.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from facadebench.camera.chain import observation_jacobians_from_rotation
from facadebench.scenes import frames
from facadebench.scenes.scene import DEFAULT_CAMERA, ControlCase, Scene, Station, parse_scene, scene_to_dict

__all__ = [
    "DELTA0",
    "MIN_CONTROL_PER_IMAGE",
    "DesignError",
    "Region",
    "CandidateStation",
    "Design",
    "Prediction",
    "DesignModel",
    "SearchResult",
    "PARETO_COLUMNS",
    "NETWORK_COLUMNS",
    "parse_region",
    "default_region",
    "detector_axis_sigma_px",
    "detector_sigma_px",
    "FIT_SPP_RANGE",
    "control_layouts",
    "describe_geometry",
    "LAYOUTS",
    "place_stations",
    "search_designs",
    "evaluate_scene_networks",
    "design_scene",
    "write_rows",
    "verify_design",
    "VERIFY_COLUMNS",
    "plot_pareto",
]

#: Non-centrality of the largest undetectable blunder: α = 0.1 % (two-sided), β = 20 %
#: (power 80 %), Baarda's δ0 = 4.13.
DELTA0 = 4.13

#: Control points each image must see: the adjustment orients every image first by a space
#: resection from the control it sees (adjust/initial.py), which needs four.
MIN_CONTROL_PER_IMAGE = 4

#: The columns of ``pareto.csv`` (lengths in mm, angles in degrees).
PARETO_COLUMNS = (
    "images",
    "control_points",
    "predicted_sigma_rms_mm",
    "predicted_sigma_max_mm",
    "predicted_sx_rms_mm",
    "predicted_sy_rms_mm",
    "predicted_sz_rms_mm",
    "min_redundancy",
    "max_blunder_object_mm",
    "meets",
    "span_deg",
    "centre_azimuth_deg",
    "layout",
    "distance_m",
    "height_m",
    "rolls_deg",
    "control_rule",
    "control_ids",
)
#: The columns of ``networks.csv`` (``--evaluate``): one row per station pair and control case;
#: ``reason`` says why a network is not determined (empty when it is).
NETWORK_COLUMNS = ("pair", "case", *PARETO_COLUMNS[:9], "reason")


class DesignError(ValueError):
    """A design request that cannot be answered: one line naming the input and the fix."""


# ------------------------------------------------------------------------------ inputs


@dataclass(frozen=True)
class Region:
    """Where stations may stand: azimuth (deg, at the slope's origin from +X toward +Z, as
    the scene's stations), horizontal distance (m) from the origin, camera height (m)."""

    azimuth_deg: tuple[float, float]
    distance_m: tuple[float, float]
    height_m: tuple[float, float]


def parse_region(text: str, *, base: Region) -> Region:
    """``"azimuth=20:160,distance=8:20,height=1.5:4"`` (any of the three; the others from
    ``base``) -> :class:`Region`; DesignError (one line) for a malformed value."""
    vals = dataclasses.asdict(base)
    keys = {"azimuth": "azimuth_deg", "distance": "distance_m", "height": "height_m"}
    for part in (p.strip() for p in text.split(",") if p.strip()):
        name, _, rng = part.partition("=")
        name = name.strip()
        if name not in keys:
            raise DesignError(
                f"--region: unknown field {name!r}; give azimuth=MIN:MAX, distance=MIN:MAX, height=MIN:MAX"
            )
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise DesignError(f"--region: {name}: expected MIN:MAX (two numbers), got {rng!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise DesignError(f"--region: {name}: need finite MIN <= MAX, got {rng!r}")
        if name == "distance" and lo <= 0:
            raise DesignError(f"--region: distance: must be > 0 m, got {rng!r}")
        vals[keys[name]] = (lo, hi)
    return Region(**vals)


def default_region(scene: Scene) -> Region:
    """Azimuth 20-160°, half to one and a half times the scene's median station distance, the
    scene's station heights (12 m and 3.5 m without stations)."""
    d = [s.distance_m for s in scene.stations] or [12.0]
    h = [s.height_m for s in scene.stations] or [3.5]
    d0 = float(np.median(d))
    return Region(azimuth_deg=(20.0, 160.0), distance_m=(0.5 * d0, 1.5 * d0), height_m=(min(h), max(h)))


@dataclass(frozen=True)
class CandidateStation:
    """One image of a candidate network: a station position (as the scene's stations) aimed
    at ``aim`` (object coordinates, m; None: the slope centre) and a roll about the optical
    axis ``roll_deg``; ``name``: the scene station it is, where it is one ("": a candidate);
    ``camera``: the camera body that takes it (a ``[cameras.NAME]`` NAME; None: the scene's
    default ``[camera]``)."""

    azimuth_deg: float
    distance_m: float
    height_m: float
    roll_deg: float = 0.0
    aim: tuple[float, float, float] | None = None
    name: str = ""
    camera: str | None = None

    @classmethod
    def from_station(cls, st: Station) -> CandidateStation:
        """The candidate that is the scene station ``st`` (its position, aim, roll, body and
        name): what :meth:`station` gives back."""
        return cls(
            st.azimuth_deg, st.distance_m, st.height_m, st.roll_deg, st.aim, name=st.name, camera=st.camera
        )

    def station(self, name: str) -> Station:
        """The scene format's station, named ``name``."""
        return Station(
            name=name,
            azimuth_deg=float(self.azimuth_deg),
            distance_m=float(self.distance_m),
            height_m=float(self.height_m),
            aim=self.aim,
            roll_deg=float(self.roll_deg),
            camera=self.camera,
        )

    def orientation(self, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
        """``X0`` (3,) m and ``R_wc`` (3, 3) (``x_cam = R_wcᵀ (X − X0)``), rolled by roll_deg."""
        eo = scene.orientation(self.station("c"))
        return eo.X0, eo.R_wc


@dataclass(frozen=True)
class Design:
    """A candidate network: stations and control target ids (``control_rule``: how they were
    chosen, e.g. ``perimeter`` or the scene's case name).  How the search placed the stations:
    ``layout`` ``arc`` (on a circle of radius ``distance_m`` about the slope's origin) or
    ``strip`` (on a line parallel to the wall's base line, ``distance_m`` in front of it),
    evenly spread in azimuth over ``span_deg`` about ``centre_azimuth_deg``, at ``height_m``
    (NaN where the design did not come from the search)."""

    stations: tuple[CandidateStation, ...]
    control_ids: tuple[int, ...]
    control_rule: str = "ids"
    span_deg: float = float("nan")
    centre_azimuth_deg: float = float("nan")
    layout: str = ""
    distance_m: float = float("nan")
    height_m: float = float("nan")

    @property
    def images(self) -> int:
        return len(self.stations)

    @property
    def control_points(self) -> int:
        return len(self.control_ids)

    @property
    def cost(self) -> int:
        """What the survey costs: images + control points (each one unit of work)."""
        return self.images + self.control_points


@dataclass(frozen=True)
class Prediction:
    """A design's a-priori figures: σ per check point (K_check, 3) m, their RMS and worst
    3-D values (Sp = √(Sx² + Sy² + Sz²)), the per-axis RMS, the smallest redundancy number of
    any observation, the largest effect on a check point (3-D, m) of an undetectable blunder
    (:data:`DELTA0`), and ``reason`` ("" when the network is determined)."""

    design: Design
    sigma_m: np.ndarray
    sigma_rms_m: float
    sigma_max_m: float
    sigma_axis_rms_m: tuple[float, float, float]
    min_redundancy: float = float("nan")
    max_blunder_object_m: float = float("nan")
    reason: str = ""

    @property
    def ok(self) -> bool:
        return not self.reason

    def meets(self, *, sigma_mm: float, min_redundancy: float = 0.0) -> bool:
        """Worst check-point Sp at most ``sigma_mm`` and no redundancy number below ``min_redundancy``."""
        return bool(1e3 * self.sigma_max_m <= sigma_mm and self.min_redundancy >= min_redundancy)

    def row(self, *, sigma_mm: float | None = None, min_redundancy: float = 0.0) -> dict:
        """The pareto.csv row (mm, deg); ``meets`` empty without ``sigma_mm``."""
        d = self.design
        st = d.stations
        return {
            "images": d.images,
            "control_points": d.control_points,
            "predicted_sigma_rms_mm": 1e3 * self.sigma_rms_m,
            "predicted_sigma_max_mm": 1e3 * self.sigma_max_m,
            "predicted_sx_rms_mm": 1e3 * self.sigma_axis_rms_m[0],
            "predicted_sy_rms_mm": 1e3 * self.sigma_axis_rms_m[1],
            "predicted_sz_rms_mm": 1e3 * self.sigma_axis_rms_m[2],
            "min_redundancy": self.min_redundancy,
            "max_blunder_object_mm": 1e3 * self.max_blunder_object_m,
            "meets": "" if sigma_mm is None else self.meets(sigma_mm=sigma_mm, min_redundancy=min_redundancy),
            "span_deg": d.span_deg,
            "centre_azimuth_deg": d.centre_azimuth_deg,
            "layout": d.layout,
            "distance_m": d.distance_m
            if math.isfinite(d.distance_m)
            else float(np.mean([s.distance_m for s in st])),
            "height_m": d.height_m if math.isfinite(d.height_m) else float(np.mean([s.height_m for s in st])),
            "rolls_deg": " ".join(f"{s.roll_deg:g}" for s in st),
            "control_rule": d.control_rule,
            "control_ids": " ".join(str(i) for i in d.control_ids),
        }


# ------------------------------------------------------------------ detector's σ model


#: The sample counts of the detector's fit data (detect/data/sigma_fit.csv.gz, its ``spp``
#: column): the σ of :func:`detector_sigma_px` is not extrapolated beyond them.
FIT_SPP_RANGE = (4, 64)


@lru_cache(maxsize=1)
def _axis_noise_power_laws() -> tuple[tuple[float, float, float], ...]:
    """Per ellipse axis (minor, major), ``log σ_noise = a + b log r + c log spp`` (least squares)
    over the detector's fit data (detect/data/sigma_fit.csv.gz): ``σ_noise`` the shipped
    model's noise part along that axis
    (:meth:`~facadebench.detect.sigma.SigmaModel.axis_noise_sigma_px`, its level-noise term
    with each detection's image noise / contrast) of each detection, ``r``
    its imaged radius, ``spp`` its render's sample count."""
    from facadebench.detect.sigma import load_sigma_model

    raw = resources.files("facadebench.detect").joinpath("data/sigma_fit.csv.gz").read_bytes()
    rows = list(csv.DictReader(gzip.decompress(raw).decode().splitlines()))

    def col(name):
        return np.array([float(x[name]) for x in rows])

    a, b = col("a_px"), col("b_px")
    contrast = np.abs(col("contrast"))
    noise = load_sigma_model().axis_noise_sigma_px(
        sigma_fit_px=col("sigma_fit_px"),
        rms_px=col("rms_px"),
        a_px=a,
        b_px=b,
        relative_noise=np.where(contrast > 0, col("noise") / np.where(contrast > 0, contrast, 1.0), 0.0),
    )
    r, spp = np.sqrt(a * b), col("spp")
    out = []
    for j in range(2):
        keep = (r > 0) & (noise[:, j] > 0) & (spp > 0)
        A = np.stack([np.ones(keep.sum()), np.log(r[keep]), np.log(spp[keep])], axis=1)
        coef = np.linalg.lstsq(A, np.log(noise[keep, j]), rcond=None)[0]
        out.append((float(coef[0]), float(coef[1]), float(coef[2])))
    return tuple(out)


def detector_axis_sigma_px(
    *, a_px: np.ndarray, b_px: np.ndarray, focal_px: float, spp: int = 16
) -> np.ndarray:
    """(N, 2) expected centre σ (px) along the minor (column 0) and the major axis (column 1) of
    dots imaged with semi-axes ``a_px >= b_px`` (px) in a render of ``spp`` samples per pixel:
    the detector's calibrated model (:mod:`facadebench.detect.sigma`, raw centres, each axis's
    eccentricity term included), its noise part along each axis as its fit data show it at
    that imaged radius and sample count (a power law in r and spp per axis fitted to
    ``detect/data/sigma_fit.csv.gz``; spp clipped to :data:`FIT_SPP_RANGE`)."""
    from facadebench.detect.sigma import eccentricity_scale_px, load_sigma_model

    a = np.asarray(a_px, float)
    b = np.asarray(b_px, float)
    r = np.sqrt(np.maximum(a * b, 1e-6))
    n = float(np.clip(spp, *FIT_SPP_RANGE))
    noise = np.stack(
        [np.exp(c0 + c_r * np.log(r) + c_spp * math.log(n)) for c0, c_r, c_spp in _axis_noise_power_laws()],
        axis=1,
    )
    ecc = (
        eccentricity_scale_px(a_px=a, b_px=b, focal_px=focal_px)[:, None]
        * (load_sigma_model().eccentricity_scales[None, :])
    )
    return np.sqrt(noise * noise + ecc * ecc)


def detector_sigma_px(*, a_px: np.ndarray, b_px: np.ndarray, focal_px: float, spp: int = 16) -> np.ndarray:
    """(N,) the isotropic σ (px, per coordinate: the RMS of the two axes') of
    :func:`detector_axis_sigma_px`."""
    s = detector_axis_sigma_px(a_px=a_px, b_px=b_px, focal_px=focal_px, spp=spp)
    return np.sqrt(0.5 * np.sum(s * s, axis=1))


# ------------------------------------------------------------------------ the model


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverses (..., 3, 3) of symmetric 3 x 3 matrices by their adjugate."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 1], A[..., 1, 2], A[..., 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    out = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=-1).reshape(A.shape)
    return out / det[..., None, None]


@dataclass(frozen=True)
class _Blocks:
    """Per-image normal-equation blocks of S candidate images over the K targets."""

    Npp: np.ndarray  # (S, K, 3, 3)
    Nep: np.ndarray  # (S, 6, K, 3)
    Ncp: np.ndarray  # (S, P, K, 3)
    Nee: np.ndarray  # (S, 6, 6)
    Nec: np.ndarray  # (S, 6, P)
    Ncc: np.ndarray  # (S, P, P)
    vis: np.ndarray  # (S, K) bool
    minor_px: np.ndarray  # (S, K) imaged dot semi-minor axis (NaN: not in the image)
    # per observation (for reliability): whitened Jacobian rows and σ
    J_X: np.ndarray  # (S, K, 2, 3) px / m
    J_eo: np.ndarray  # (S, K, 2, 6)
    J_c: np.ndarray  # (S, K, 2, P)
    sigma_px: np.ndarray  # (S, K): 1, the rows above are whitened (WᵀW = Σ⁻¹)
    cam_cols: np.ndarray  # (S, P) bool: the camera unknowns of each image's body


class DesignModel:
    """A scene's targets, camera bodies and control σ, ready to score candidate networks.

    Each image is scored with its own body's lens and sensor (``CandidateStation.camera``;
    the search places stations of the default ``[camera]``); the free parameters of every
    body are unknowns (``P`` in all, ``cam_slices`` by body), those of a body no image of a
    network uses drop out of that network.
    ``sigma_px``: the image noise σ (px, per coordinate); None: :func:`detector_sigma_px` at
    each target's imaged size.  ``ap``: the self-calibration (as ``facadebench adjust --ap``,
    for every body or per body, ``cam0=brown,tele=none``; ``none`` holds the camera fixed).  ``control_sigma_m``: the survey σ per axis (default the
    first control case's).  ``spp``: the render's samples per pixel for the detector σ
    (default the scene's ``render.spp``).  ``observed_sigma_px``: σ (px) by ``(station name,
    target id)`` of observations already made (e.g. an image set's ``observations.csv``):
    they replace the predicted σ of those targets in the scene's own stations (the noise of a
    network that was photographed, for comparing the design with its adjustment).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        sigma_px: float | None = None,
        ap: str = "none",
        control_sigma_m: Sequence[float] | None = None,
        spp: int | None = None,
        observed_sigma_px: Mapping[tuple[str, int], float] | None = None,
    ) -> None:
        from facadebench.adjust.io import AdjustError, ap_by_body
        from facadebench.adjust.problem import ap_sigma
        from facadebench.detect.ring import RingConfig
        from facadebench.scenes.codebook import get_family

        self.scene = scene
        self.X = scene.target_points()
        self.ids = scene.targets.ids
        self.K = len(self.ids)
        cam = scene.camera  # the default body (the search's stations)
        self.lens, self.sensor = cam.lens, cam.sensor
        self.focal_px = float(cam.focal_px)
        self.sigma_px = sigma_px
        self.observed_sigma_px = dict(observed_sigma_px or {})
        self.spp = int(spp if spp is not None else scene.render.spp)
        bodies = scene.cameras
        try:
            choice = ap_by_body(ap, list(bodies))
        except AdjustError as e:
            raise ValueError(str(e).removeprefix("--ap: ")) from None
        # every body's free parameters, one after the other: body id -> (slice, indices)
        self.cam_free: dict[str, np.ndarray] = {}
        self.cam_slices: dict[str, slice] = {}
        weights = []
        for cid, body in bodies.items():
            try:
                sig = ap_sigma(body.lens, choice[cid])
            except ValueError as e:
                raise ValueError(f"body {cid!r}: {e}" if len(bodies) > 1 else str(e)) from None
            free = np.flatnonzero(sig != 0)
            start = sum(len(f) for f in self.cam_free.values())
            self.cam_free[cid], self.cam_slices[cid] = free, slice(start, start + len(free))
            s = sig[free]
            weights.append(np.where(np.isfinite(s), 1.0 / np.where(np.isfinite(s), s, 1.0) ** 2, 0.0))
        self.free = self.cam_free[DEFAULT_CAMERA]  # the default body's
        self.P = sum(len(f) for f in self.cam_free.values())
        self.P_default = len(self.free)
        self.camera_weight = np.concatenate(weights)
        if control_sigma_m is None:
            control_sigma_m = scene.control_cases[0].sigma_m if scene.control_cases else (0.001,) * 3
        self.control_sigma_m = np.asarray(control_sigma_m, float)
        ring = RingConfig()
        self.target_half_side = float(get_family(scene.targets.family).background_radius)
        self.min_minor_px, self.max_major_px = ring.min_minor_px, ring.max_major_px
        self._cache: dict = {}

    # -- per image ------------------------------------------------------------------
    def image(self, st: CandidateStation) -> dict:
        """One image's blocks (cached by station)."""
        hit = self._cache.get(st)
        if hit is not None:
            return hit
        cid = st.camera if st.camera is not None else DEFAULT_CAMERA
        if cid not in self.cam_free:
            raise DesignError(
                f"station {st.name or '(candidate)'}: camera {cid!r} is not a body of the scene "
                f"({', '.join(self.cam_free)}); add [cameras.{cid}]"
            )
        body = self.scene.cameras[cid]
        lens, sensor, focal_px = body.lens, body.sensor, float(body.focal_px)
        X0, R = st.orientation(self.scene)
        p = frames.camera_from_world(self.X, X0=X0, R_wc=R)
        K = self.K
        front = p[:, 2] < 0
        q = np.full((K, 2), np.nan)
        with np.errstate(all="ignore"):
            if front.any():
                q[front] = lens.project(p[front], sensor=sensor, on_failure="nan")
        to_cam = X0[None, :] - self.X
        cos_inc = (to_cam @ self.scene.slope.normal) / np.linalg.norm(to_cam, axis=1)
        w, h = sensor.width_px, sensor.height_px
        ok_q = front & np.isfinite(q).all(axis=1)
        qq = np.where(ok_q[:, None], q, 0.5 * np.array([w, h]))
        eo = np.array(frames.opk_from_rotation(R))
        rates = frames.angular_rates(R, frames.rotation_from_opk_derivatives(*eo))
        with np.errstate(all="ignore"):
            _, J_X, J_eo, J_c = observation_jacobians_from_rotation(
                lens, qq, self.X, X0=X0, R_wc=R, rates=rates, sensor=sensor, reprojection=True
            )
            # the imaged dot: the projection's Jacobian on the slope's plane times the dot
            # radius; its singular values are the ellipse's semi-axes (px), to first order
            E = np.stack([np.array([1.0, 0.0, 0.0]), self.scene.slope.up_slope], axis=1)  # (3, 2)
            U, ax, _ = np.linalg.svd(np.nan_to_num(J_X) @ E)  # U's columns: major, minor directions
            ax = ax * self.scene.targets.dot_radius_m
        major, minor = ax[:, 0], ax[:, 1]
        edge = self.target_half_side * major  # the whole target (its black square) in the image
        with np.errstate(invalid="ignore"):
            inside = (q[:, 0] - edge > 0) & (q[:, 0] + edge < w) & (q[:, 1] - edge > 0) & (q[:, 1] + edge < h)
        in_image = ok_q & (cos_inc > 0) & inside
        vis = in_image & (minor >= self.min_minor_px) & (major <= self.max_major_px)
        # each observation's whitening W (2 x 2, WᵀW = Σ⁻¹): the detector's σ along the imaged
        # ellipse's minor and major axes, or an isotropic σ (given, or an observation's own)
        if self.sigma_px is None:
            s_ax = detector_axis_sigma_px(
                a_px=np.maximum(major, 1e-3),
                b_px=np.maximum(minor, 1e-3),
                focal_px=focal_px,
                spp=self.spp,
            )  # (K, 2): minor, major
            Wt = np.swapaxes(U, 1, 2) / np.stack([s_ax[:, 1], s_ax[:, 0]], axis=1)[:, :, None]
        else:
            Wt = np.broadcast_to(np.eye(2) / float(self.sigma_px), (K, 2, 2)).copy()
        if st.name and self.observed_sigma_px:
            for k, t in enumerate(self.ids):
                o = self.observed_sigma_px.get((st.name, int(t)))
                if o is not None:
                    Wt[k] = np.eye(2) / float(o)
        # this body's free parameters, in their columns of all bodies' camera unknowns
        cols = np.zeros(self.P, bool)
        cols[self.cam_slices[cid]] = True
        J_all = np.zeros((*J_c.shape[:-1], self.P))
        J_all[..., self.cam_slices[cid]] = J_c[..., self.cam_free[cid]]
        J_c = J_all
        good = vis & np.isfinite(J_X).all(axis=(1, 2)) & np.isfinite(J_eo).all(axis=(1, 2))
        good &= np.isfinite(J_c).all(axis=(1, 2)) & np.isfinite(Wt).all(axis=(1, 2))
        # whitened rows: the normal equations and the reliability take unit weights
        J_X, J_eo, J_c = (np.where(good[:, None, None], np.nan_to_num(Wt) @ J, 0.0) for J in (J_X, J_eo, J_c))
        sig = np.ones(K)
        wgt = good.astype(float)[:, None, None]
        JXt = np.swapaxes(J_X, 1, 2)
        out = {
            "Npp": JXt @ (wgt * J_X),
            "Nep": np.einsum("kri,krj->ikj", J_eo, wgt * J_X),
            "Ncp": np.einsum("kri,krj->ikj", J_c, wgt * J_X),
            "Nee": np.einsum("kri,krj->ij", J_eo, wgt * J_eo),
            "Nec": np.einsum("kri,krj->ij", J_eo, wgt * J_c),
            "Ncc": np.einsum("kri,krj->ij", J_c, wgt * J_c),
            "vis": good,
            "minor_px": np.where(in_image, minor, np.nan),
            "J_X": J_X,
            "J_eo": J_eo,
            "J_c": J_c,
            "sigma_px": sig,
            "cam_cols": cols,
        }
        self._cache[st] = out
        return out

    def blocks(self, stations: Sequence[CandidateStation]) -> _Blocks:
        """The stacked blocks of ``stations`` (the pool a batch of candidates indexes)."""
        ims = [self.image(s) for s in stations]
        return _Blocks(**{k: np.stack([im[k] for im in ims]) for k in _Blocks.__dataclass_fields__})

    # -- scoring --------------------------------------------------------------------
    def score(self, blocks: _Blocks, idx: np.ndarray, control: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A-priori σ of every target for C candidates of M images each: ``idx`` (C, M) indices
        into ``blocks``, ``control`` (C, K) bool.  Returns σ (C, K, 3) m and ``ok`` (C,): every
        target seen in two images, :data:`MIN_CONTROL_PER_IMAGE` control points in each image
        and a regular reduced system (no variance inflation factor
        of the normalised reduced matrix above 1e12).

        Normal equations ``[[N_xx, N_xp], [N_px, N_pp]]`` with x the 6 M exterior
        orientations and the P free camera parameters, p the 3 K point coordinates (N_pp
        3 x 3 blocks, the control's weights on their diagonal); the points reduced out,
        ``S = N_xx − N_xp N_pp⁻¹ N_px``; the point covariance blocks
        ``Q_kk = N_kk⁻¹ + B_kᵀ S⁻¹ B_k`` with ``B_k = N_xk N_kk⁻¹``.
        """
        idx = np.asarray(idx, np.int64)
        C, M = idx.shape
        K, P = self.K, self.P
        D = 6 * M + P
        seen = blocks.vis[idx]  # (C, M, K)
        nview = seen.sum(axis=1)  # (C, K)
        covered = np.all(nview >= 2, axis=1)
        # each image is oriented first by resection from the control it sees (adjust.initial)
        covered &= np.all((seen & control[:, None, :]).sum(axis=2) >= MIN_CONTROL_PER_IMAGE, axis=1)
        Npp = blocks.Npp[idx].sum(axis=1)  # (C, K, 3, 3)
        w = 1.0 / self.control_sigma_m**2
        for i in range(3):
            Npp[..., i, i] += control * w[i]
        lost = nview < 2
        Npp[lost] = np.eye(3)
        Ninv = _inv3(Npp)
        Nxp = np.zeros((C, D, K, 3))  # N_xp, row x, point k, coordinate
        Nxx = np.zeros((C, D, D))
        for m in range(M):
            sl = slice(6 * m, 6 * m + 6)
            Nxp[:, sl] = blocks.Nep[idx[:, m]]
            Nxx[:, sl, sl] = blocks.Nee[idx[:, m]]
            if P:
                Nxx[:, sl, 6 * M :] = blocks.Nec[idx[:, m]]
                Nxx[:, 6 * M :, sl] = np.swapaxes(blocks.Nec[idx[:, m]], 1, 2)
        if P:
            Nxp[:, 6 * M :] = blocks.Ncp[idx].sum(axis=1)
            # a body no image of the candidate uses: its parameters have no observation (and
            # no bearing on the points): a unit diagonal keeps them out of the way
            absent = ~blocks.cam_cols[idx].any(axis=1)  # (C, P)
            Nxx[:, 6 * M :, 6 * M :] = blocks.Ncc[idx].sum(axis=1) + np.diag(self.camera_weight)
            Nxx[:, 6 * M :, 6 * M :] += absent[:, :, None] * np.eye(P)[None]
        Nxp *= ~lost[:, None, :, None]
        # B = N_xp N_pp⁻¹ per point: (C, D, K, 3)
        Ni = Ninv[:, None]
        B = Nxp[..., 0:1] * Ni[..., 0, :] + Nxp[..., 1:2] * Ni[..., 1, :] + Nxp[..., 2:3] * Ni[..., 2, :]
        Bt = B.reshape(C, D, 3 * K)
        S = Nxx - Bt @ np.swapaxes(Nxp.reshape(C, D, 3 * K), 1, 2)
        scale = 1.0 / np.sqrt(np.maximum(np.einsum("cii->ci", S), 1e-300))
        Sn = S * scale[:, :, None] * scale[:, None, :]
        try:
            Sni = np.linalg.inv(Sn)
            regular = np.ones(C, bool)
        except np.linalg.LinAlgError:  # an exactly singular one in the batch: one at a time
            Sni, regular = np.empty_like(Sn), np.ones(C, bool)
            for c in range(C):
                try:
                    Sni[c] = np.linalg.inv(Sn[c])
                except np.linalg.LinAlgError:
                    Sni[c], regular[c] = np.eye(D), False
        vif = np.einsum("cii->ci", Sni)
        regular &= np.all(np.isfinite(vif) & (vif > 0) & (vif < 1e12), axis=1)
        Sinv = Sni * scale[:, :, None] * scale[:, None, :]
        T = Sinv @ Bt
        var = np.einsum("ckii->cki", Ninv) + (Bt * T).sum(axis=1).reshape(C, K, 3)
        ok = covered & regular & np.all(var > 0, axis=(1, 2))
        return np.sqrt(np.maximum(var, 0.0)), ok

    def predict(self, design: Design, *, reliability: bool = True) -> Prediction:
        """The figures of one design (with the reliability of every observation when
        ``reliability``: a dense inverse of the full normal matrix)."""
        blocks = self.blocks(design.stations)
        ctrl = np.isin(self.ids, design.control_ids)
        sig, ok = self.score(blocks, np.arange(design.images)[None, :], ctrl[None, :])
        pred = self.summarise(design, sig[0], ctrl, bool(ok[0]), blocks=blocks)
        if reliability and pred.ok:
            r_min, blunder = self.reliability(blocks, ctrl)
            pred = dataclasses.replace(pred, min_redundancy=r_min, max_blunder_object_m=blunder)
        return pred

    def summarise(
        self, design: Design, sigma: np.ndarray, ctrl: np.ndarray, ok: bool, *, blocks: _Blocks | None = None
    ) -> Prediction:
        """A :class:`Prediction` from σ (K, 3) m of every target and the control mask (K,)."""
        check = ~ctrl
        s = sigma[check]
        sp2 = (s**2).sum(axis=1)
        reason = ""
        if not ok:
            reason = self.why_not(blocks, ctrl) if blocks is not None else "not determined"
        if not check.any():
            reason = reason or "no check points: every target is a control point"
        if reason:
            nan = float("nan")
            return Prediction(design, s, nan, nan, (nan, nan, nan), reason=reason)
        return Prediction(
            design=design,
            sigma_m=s,
            sigma_rms_m=float(np.sqrt(sp2.mean())),
            sigma_max_m=float(np.sqrt(sp2.max())),
            sigma_axis_rms_m=tuple(float(v) for v in np.sqrt((s**2).mean(axis=0))),
        )

    def why_not(self, blocks: _Blocks, ctrl: np.ndarray) -> str:
        """Why a network is not determined (one phrase)."""
        n = blocks.vis.sum(axis=0)
        if np.any(n < 2):
            return f"{int(np.sum(n < 2))} of {self.K} targets are seen in fewer than two images"
        nc = (blocks.vis & ctrl[None, :]).sum(axis=1)
        if np.any(nc < MIN_CONTROL_PER_IMAGE):
            return (
                f"an image sees {int(nc.min())} control points; its resection needs {MIN_CONTROL_PER_IMAGE}"
            )
        return "the datum is not determined (too few or collinear control points)"

    def reliability(self, blocks: _Blocks, ctrl: np.ndarray) -> tuple[float, float]:
        """Smallest redundancy number r_i = (Q_vv P)_ii over every observation (image
        coordinates, control coordinates, weighted camera parameters) and the largest effect on
        a check point (3-D, m) of an undetectable blunder ``δ0 σ_i / √r_i`` in one image
        coordinate (:meth:`observation_reliability`)."""
        r, effect = self.observation_reliability(blocks, ctrl)
        e3 = effect[:, ~ctrl]
        return float(r.min()), float(e3.max()) if e3.size else float("nan")

    def observation_reliability(self, blocks: _Blocks, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Redundancy numbers (n,) of every observation — first the image coordinates (image by
        image, target by target, col then row), then the control coordinates, then the
        weighted camera parameters — and (n_image_coordinates, K) the 3-D shift (m) of every
        target caused by the largest undetectable blunder of each image coordinate,
        ``Δx = Q Aᵀ P e_i ∇0_i`` with ``∇0_i = δ0 σ_i / √r_i``.  A dense inverse of the full
        normal matrix (for reported designs, not the search)."""
        present = np.flatnonzero(blocks.cam_cols.any(axis=0))  # the bodies of these images
        M, K, P = blocks.vis.shape[0], self.K, len(present)
        D = 6 * M + P
        U = D + 3 * K
        rows, sig = [], []
        for m in range(M):
            for k in np.flatnonzero(blocks.vis[m]):
                for c in range(2):
                    a = np.zeros(U)
                    a[6 * m : 6 * m + 6] = blocks.J_eo[m, k, c]
                    a[6 * M : D] = blocks.J_c[m, k, c, present]
                    a[D + 3 * k : D + 3 * k + 3] = blocks.J_X[m, k, c]
                    rows.append(a)
                    sig.append(blocks.sigma_px[m, k])
        n_img = len(rows)
        for k in np.flatnonzero(ctrl):
            for c in range(3):
                a = np.zeros(U)
                a[D + 3 * k + c] = 1.0
                rows.append(a)
                sig.append(self.control_sigma_m[c])
        for j, col in enumerate(present):
            if self.camera_weight[col] > 0:
                a = np.zeros(U)
                a[6 * M + j] = 1.0
                rows.append(a)
                sig.append(1.0 / math.sqrt(self.camera_weight[col]))
        A = np.array(rows)
        w = 1.0 / np.asarray(sig) ** 2
        Q = np.linalg.inv(A.T @ (w[:, None] * A))
        QAt = Q @ A.T  # (U, n)
        r = 1.0 - w * np.einsum("nu,un->n", A, QAt)
        grad = DELTA0 * np.asarray(sig[:n_img]) / np.sqrt(np.maximum(r[:n_img], 1e-12))
        effect = QAt[D:, :n_img] * (w[:n_img] * grad)[None, :]  # (3K, n_img) m
        return r, np.linalg.norm(effect.reshape(K, 3, n_img), axis=1).T


# ------------------------------------------------------------------------- search


@dataclass(frozen=True)
class SearchResult:
    """The search's Pareto front (best design per (images, control points), non-dominated),
    the chosen (cheapest meeting the requirement, or None), the best reachable, counts."""

    pareto: tuple[Prediction, ...]
    chosen: Prediction | None
    best: Prediction | None
    n_candidates: int
    sigma_mm: float
    notes: tuple[str, ...] = field(default_factory=tuple)


LAYOUTS = ("arc", "strip")


def place_stations(
    layout: str, centre: float, span: float, n: int, d: float, h: float, rolls: Sequence[float] = (0.0,)
) -> tuple[CandidateStation, ...]:
    """``n`` stations evenly spread in azimuth over ``span`` (deg) about ``centre``: on an arc
    of radius ``d`` (m), or on a strip ``d`` in front of the base line (horizontal distance
    ``d / sin(azimuth)``); ``h`` high, rolls cycling through ``rolls``."""
    az = centre + np.linspace(-span / 2, span / 2, n) if n > 1 else np.array([centre])
    dist = d / np.sin(np.radians(az)) if layout == "strip" else np.full(n, d)
    return tuple(
        CandidateStation(float(a), float(r), float(h), float(rolls[i % len(rolls)]))
        for i, (a, r) in enumerate(zip(az, dist))
    )


def describe_geometry(design: Design) -> str:
    """The stations' placement in words, e.g. ``a 109 deg arc of radius 17.5 m, 1.6 m high``."""
    if design.layout == "strip":
        where = f"a strip {design.distance_m:.1f} m in front of the wall over {design.span_deg:.0f} deg"
    else:
        where = f"a {design.span_deg:.0f} deg arc of radius {design.distance_m:.1f} m"
    return f"{where}, {design.height_m:.1f} m high"


def control_layouts(scene: Scene, *, max_control: int) -> list[tuple[str, tuple[int, ...]]]:
    """Candidate control layouts ``(rule, target ids)``: the scene format's rules (perimeter,
    top_bottom, diagonal, corners) at counts 4, 5, 6, 8, 10, 12, 16, ... up to ``max_control``
    (grid targets), and the scene's own control cases; duplicates removed."""
    out: dict[tuple[int, ...], str] = {}
    for c in scene.control_cases:
        if len(c.target_ids) <= max_control:
            out.setdefault(tuple(sorted(c.target_ids)), c.name)
    if scene.targets.grid_shape is not None:
        base = scene_to_dict(scene)
        counts = [n for n in (4, 5, 6, 8, 10, 12, 16, 24, 32) if n <= max_control]
        for rule in ("perimeter", "top_bottom", "diagonal", "corners"):
            for n in counts:
                d = dict(base)
                d["control"] = {"x": {"description": "", "rule": rule, "count": n, "sigma_m": [0.001] * 3}}
                try:
                    case = parse_scene(d, file="<design>").control_cases[0]
                except Exception:  # a count the rule cannot place on this grid
                    continue
                if len(case.target_ids) >= MIN_CONTROL_PER_IMAGE:
                    out.setdefault(tuple(sorted(case.target_ids)), f"{rule}_{n}")
    return [(rule, ids) for ids, rule in out.items()]


def search_designs(
    model: DesignModel,
    *,
    sigma_mm: float,
    region: Region,
    min_redundancy: float = 0.0,
    max_images: int = 6,
    max_control: int = 12,
    azimuth_step_deg: float = 5.0,
    distances: int = 4,
    heights: int = 3,
    refine_rounds: int = 3,
    chunk: int = 256,
) -> SearchResult:
    """The search (docs/design.md): an exhaustive coarse grid over the image count (2 ..
    ``max_images``), the arc's span (multiples of ``azimuth_step_deg`` within the region's
    azimuths, centred on its middle), ``distances`` distances and ``heights`` heights across
    the region, the rolls (0° only without self-calibration; 0/90° alternating too with it,
    with it)
    and the control layouts (:func:`control_layouts`); then, per (images, control points),
    a local refinement of the best design's span, distance and height (coordinate steps
    halved ``refine_rounds`` times, staying in the region).  The cost of a design is images +
    control points; it meets the requirement when its worst check point's predicted Sp is at
    most ``sigma_mm`` and its smallest redundancy number at least ``min_redundancy``."""
    scene = model.scene
    az0, az1 = region.azimuth_deg
    centre = 0.5 * (az0 + az1)
    width = az1 - az0
    spans = np.arange(azimuth_step_deg, width + 1e-9, azimuth_step_deg)
    ds = (
        np.linspace(*region.distance_m, distances)
        if region.distance_m[1] > region.distance_m[0]
        else [region.distance_m[0]]
    )
    hs = (
        np.linspace(*region.height_m, heights)
        if region.height_m[1] > region.height_m[0]
        else [region.height_m[0]]
    )
    # rolled images help self-calibration
    roll_sets = [(0.0,)] + ([(0.0, 90.0)] if model.P_default else [])  # the search's stations: [camera]
    layouts = control_layouts(scene, max_control=max_control)
    if not layouts:
        raise DesignError(
            f"--max-control {max_control}: no control layout of at least {MIN_CONTROL_PER_IMAGE} "
            "points fits; raise it"
        )
    _check_visibility(model, region)
    ctrl_masks = np.array([np.isin(model.ids, ids) for _, ids in layouts])
    best: dict[tuple[int, int], Prediction] = {}
    n_cand = 0
    for n in range(2, max_images + 1):
        params = [
            (kind, float(s), float(d), float(h), rolls)
            for kind in LAYOUTS
            for s in spans
            for d in ds
            for h in hs
            for rolls in roll_sets
            if kind == "arc" or (az0 + (width - s) / 2 > 0 and az1 - (width - s) / 2 < 180)
        ]
        geoms = [place_stations(k, centre, s, n, d, h, rolls) for k, s, d, h, rolls in params]
        pool = sorted(
            {st for g in geoms for st in g},
            key=lambda s: (s.azimuth_deg, s.distance_m, s.height_m, s.roll_deg),
        )
        where = {st: i for i, st in enumerate(pool)}
        blocks = model.blocks(pool)
        gidx = np.array([[where[st] for st in g] for g in geoms])
        G, L = len(geoms), len(layouts)
        pairs = np.array([(g, c) for g in range(G) for c in range(L)])
        n_cand += len(pairs)
        rms = np.full(len(pairs), np.inf)
        for lo in range(0, len(pairs), chunk):
            part = pairs[lo : lo + chunk]
            sig, ok = model.score(blocks, gidx[part[:, 0]], ctrl_masks[part[:, 1]])
            chk = ~ctrl_masks[part[:, 1]]
            sp2 = (sig**2).sum(axis=2)
            r = np.sqrt((sp2 * chk).sum(axis=1) / np.maximum(chk.sum(axis=1), 1))
            rms[lo : lo + chunk] = np.where(ok, r, np.inf)
        n_ctrl = ctrl_masks.sum(axis=1)[pairs[:, 1]]
        for nc in np.unique(n_ctrl):
            sel = np.flatnonzero((n_ctrl == nc) & np.isfinite(rms))
            if not len(sel):
                continue
            g, c = pairs[sel[np.argmin(rms[sel])]]
            kind, span, dist, hgt, _ = params[g]
            design = Design(
                stations=geoms[g],
                control_ids=tuple(int(i) for i in layouts[c][1]),
                control_rule=layouts[c][0],
                span_deg=span,
                centre_azimuth_deg=centre,
                layout=kind,
                distance_m=dist,
                height_m=hgt,
            )
            best[(n, int(nc))] = model.predict(design, reliability=False)
    if not best:
        raise DesignError(
            f"--region: no candidate network sees every target of {scene.name!r} in two images; "
            "widen the region (azimuth, distance) or allow more images (--max-images)"
        )
    front = _pareto(list(best.values()))
    refined = []
    for p in front:
        refined.append(
            _refine(
                model,
                p,
                region,
                rounds=refine_rounds,
                step=(azimuth_step_deg, *_steps(region, distances, heights)),
            )
        )
    front = _pareto(refined + [p for p in best.values() if all(p is not q for q in front)])
    front = tuple(model.predict(p.design) for p in front)
    meets = [p for p in front if p.meets(sigma_mm=sigma_mm, min_redundancy=min_redundancy)]
    chosen = min(meets, key=lambda p: (p.design.cost, p.sigma_max_m)) if meets else None
    best_p = min(front, key=lambda p: (p.sigma_max_m, p.design.cost))
    return SearchResult(pareto=front, chosen=chosen, best=best_p, n_candidates=n_cand, sigma_mm=sigma_mm)


def _steps(region: Region, distances: int, heights: int) -> tuple[float, float]:
    dd = (region.distance_m[1] - region.distance_m[0]) / max(distances - 1, 1)
    dh = (region.height_m[1] - region.height_m[0]) / max(heights - 1, 1)
    return dd, dh


def _pareto(preds: list[Prediction]) -> list[Prediction]:
    """The non-dominated predictions over (images, control points, σ RMS), sorted."""
    out = []
    for p in preds:
        a = (p.design.images, p.design.control_points, p.sigma_rms_m)
        dominated = any(
            (q.design.images <= a[0] and q.design.control_points <= a[1] and q.sigma_rms_m <= a[2])
            and (q.design.images, q.design.control_points, q.sigma_rms_m) != a
            for q in preds
        )
        if not dominated:
            out.append(p)
    return sorted(out, key=lambda p: (p.design.images, p.design.control_points))


def _refine(model: DesignModel, p: Prediction, region: Region, *, rounds: int, step: tuple) -> Prediction:
    """Coordinate search on (span, distance, height) around ``p``'s design, steps halved each
    round; a move is kept when it lowers the RMS σ and stays in the region."""
    d = p.design
    span, dist, hgt = d.span_deg, d.distance_m, d.height_m
    rolls = [s.roll_deg for s in d.stations]
    az0, az1 = region.azimuth_deg
    best = p
    st = list(step)
    for _ in range(rounds):
        st = [s / 2 for s in st]
        for which in range(3):
            for sgn in (-1, 1):
                v = [span, dist, hgt]
                v[which] += sgn * st[which]
                if not (0 < v[0] <= az1 - az0 + 1e-9):
                    continue
                if d.layout == "strip" and not (
                    0 < d.centre_azimuth_deg - v[0] / 2 < d.centre_azimuth_deg + v[0] / 2 < 180
                ):
                    continue
                if not (region.distance_m[0] - 1e-9 <= v[1] <= region.distance_m[1] + 1e-9):
                    continue
                if not (region.height_m[0] - 1e-9 <= v[2] <= region.height_m[1] + 1e-9):
                    continue
                cand = dataclasses.replace(
                    d,
                    stations=place_stations(
                        d.layout, d.centre_azimuth_deg, v[0], d.images, v[1], v[2], rolls
                    ),
                    span_deg=v[0],
                    distance_m=v[1],
                    height_m=v[2],
                )
                q = model.predict(cand, reliability=False)
                if q.ok and q.sigma_rms_m < best.sigma_rms_m:
                    best, (span, dist, hgt), d = q, v, cand
    return best


def _check_visibility(model: DesignModel, region: Region) -> None:
    """One line when no station of the region sees the wall, or sees its dots too small."""
    az = np.linspace(*region.azimuth_deg, 7)
    dd = np.linspace(*region.distance_m, 3)
    hh = np.linspace(*region.height_m, 3)
    seen, minor = 0, []
    for a in az:
        for d in dd:
            for h in hh:
                im = model.image(CandidateStation(float(a), float(d), float(h)))
                seen = max(seen, int(im["vis"].sum()))
                minor.append(np.nanmax(im["minor_px"]) if np.isfinite(im["minor_px"]).any() else np.nan)
    if seen >= 3:
        return
    if np.all(np.isnan(minor)):
        raise DesignError(
            f"--region {_fmt_region(region)}: the wall of {model.scene.name!r} cannot be seen from it "
            "(behind the camera, outside the image or from behind); give azimuths in front of the slope"
        )
    raise DesignError(
        f"camera {model.scene.camera.name!r}: the targets image at most {np.nanmax(minor):.1f} px "
        f"(dot semi-minor axis) from the region, below the detector's {model.min_minor_px} px; "
        "come closer (--region distance), use a longer focal length or larger dots (targets.dot_radius_m)"
    )


def _fmt_region(r: Region) -> str:
    return (
        f"azimuth={r.azimuth_deg[0]:g}:{r.azimuth_deg[1]:g},distance={r.distance_m[0]:g}:{r.distance_m[1]:g},"
        f"height={r.height_m[0]:g}:{r.height_m[1]:g}"
    )


# ------------------------------------------------------------------- the scene's own


def evaluate_scene_networks(
    model: DesignModel, *, pairs: Iterable[tuple[str, str]] | None = None, cases: Iterable[str] | None = None
) -> list[dict]:
    """``networks.csv`` rows: the scene's station pairs (default the paper study's rule,
    :func:`facadebench.study.summary.station_pairs` with its ``min_partners``) x control
    cases, each scored like a candidate."""
    from facadebench.study.paper import StudyConfig
    from facadebench.study.summary import station_pairs

    scene = model.scene
    if pairs is None:
        pairs = station_pairs(scene, min_partners=StudyConfig().min_partners)
    case_list = [scene.control_case(c) for c in cases] if cases else list(scene.control_cases)
    rows = []
    for a, b in pairs:
        sts = tuple(CandidateStation.from_station(scene.station(n)) for n in (a, b))
        for case in case_list:
            p = model.predict(
                Design(stations=sts, control_ids=tuple(case.target_ids), control_rule=case.name)
            )
            r = p.row()
            r["reason"] = p.reason
            rows.append({"pair": f"{a}-{b}", "case": case.name, **{k: r[k] for k in NETWORK_COLUMNS[2:]}})
    return rows


# -------------------------------------------------------------------------- output


def design_scene(
    scene: Scene, design: Design, *, control_sigma_m: Sequence[float] | None = None
) -> tuple[Scene, list[str]]:
    """The scene with the design's stations (``D01``, ...) and its control as case
    ``design`` (rule ``ids``); notes (a scene of several camera bodies: which body the
    design's stations use, and that the others are kept unused)."""
    notes: list[str] = []
    if scene.other_cameras:
        used = sorted({s.camera if s.camera is not None else DEFAULT_CAMERA for s in design.stations})
        unused = [c for c in scene.cameras if c not in used]
        notes.append(
            f"the design's stations use camera body {', '.join(used)} ({scene.cameras[used[0]].name}); "
            + (
                f"the scene's other bodies ({', '.join(unused)}) are kept in the file, unused"
                if unused
                else ""
            )
        )
    stations = [s.station(f"D{i + 1:02d}") for i, s in enumerate(design.stations)]
    sigma = (
        tuple(control_sigma_m)
        if control_sigma_m is not None
        else (scene.control_cases[0].sigma_m if scene.control_cases else (0.001,) * 3)
    )
    case = ControlCase(
        name="design",
        description=f"the design's control ({design.control_rule}, {design.control_points} points)",
        rule="ids",
        target_ids=tuple(design.control_ids),
        sigma_m=tuple(float(v) for v in sigma),
    )
    return scene.replace(stations=tuple(stations), control_cases=(case,)), notes


def write_rows(path: str | os.PathLike, rows: Sequence[dict], columns: Sequence[str]) -> None:
    """A CSV table (atomic) of ``rows`` with ``columns``; floats with 6 significant digits."""
    from facadebench.scenes.io import atomic_write_csv

    def fmt(v):
        return f"{v:.6g}" if isinstance(v, float) else v

    atomic_write_csv(Path(path), list(columns), [[fmt(r.get(c, "")) for c in columns] for r in rows])


def plot_pareto(path: str | os.PathLike, result: SearchResult) -> None:
    """Predicted σ (RMS and worst check point) against the images, one line per control
    count, the requirement and the chosen design marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    counts = sorted({p.design.control_points for p in result.pareto})
    for c in counts:
        ps = sorted((p for p in result.pareto if p.design.control_points == c), key=lambda p: p.design.images)
        ax.plot(
            [p.design.images for p in ps],
            [1e3 * p.sigma_max_m for p in ps],
            "o-",
            label=f"{c} control, worst",
        )
        ax.plot(
            [p.design.images for p in ps],
            [1e3 * p.sigma_rms_m for p in ps],
            "x:",
            color=ax.lines[-1].get_color(),
        )
    ax.axhline(result.sigma_mm, color="k", lw=0.8, ls="--", label=f"requirement {result.sigma_mm:g} mm")
    if result.chosen is not None:
        ax.plot(
            result.chosen.design.images,
            1e3 * result.chosen.sigma_max_m,
            "s",
            ms=12,
            mfc="none",
            mec="r",
            label="chosen",
        )
    ax.set_xlabel("images")
    ax.set_ylabel("predicted check-point Sp [mm] (o worst, x RMS)")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.yaxis.set_minor_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -------------------------------------------------------------------- verification


#: The columns of ``verification.csv``: per figure, predicted (a priori, σ0 = 1), achieved
#: precision (the adjustment's a-posteriori σ) and true error (RMSE against the truth), mm.
VERIFY_COLUMNS = ("figure", "predicted_mm", "achieved_sigma_mm", "true_rmse_mm")


def verify_design(
    scene: Scene,
    folder: str | os.PathLike,
    *,
    resolution_scale: float,
    spp: int,
    ap: str = "none",
    sigma_px: float | None = None,
    progress: bool = False,
) -> tuple[list[dict], float]:
    """Render ``scene`` (a :func:`design_scene`, control case ``design``) at
    ``resolution_scale`` and ``spp`` into ``folder/imageset``, detect, adjust
    (``folder/adjustment``) and evaluate; predict the same network at that scale.  Returns
    the rows of :data:`VERIFY_COLUMNS` (Sx, Sy, Sz RMS and Sp RMS over the check points) and
    the adjustment's σ0."""
    import facadebench
    from facadebench.adjust.solver import SolverOptions

    scaled = scene.replace(
        camera=scene.camera.scaled(resolution_scale),
        other_cameras=tuple((n, c.scaled(resolution_scale)) for n, c in scene.other_cameras),
    )
    model = DesignModel(scaled, sigma_px=sigma_px, ap=ap, spp=spp)
    case = scene.control_case("design")
    design = Design(
        stations=tuple(CandidateStation.from_station(s) for s in scene.stations),
        control_ids=tuple(case.target_ids),
    )
    pred = model.predict(design, reliability=False)
    if not pred.ok:
        raise DesignError(
            f"--verify-scale {resolution_scale:g}: the design is not determined at that scale ({pred.reason}); "
            "verify at a larger scale (1 is the design's own)"
        )
    folder = Path(folder)
    imageset = folder / "imageset"
    facadebench.render_image_set(
        scene, imageset, resolution_scale=resolution_scale, spp=spp, progress=progress
    )
    facadebench.detect_folder(imageset, progress=progress)
    res = facadebench.run_adjustment(
        imageset, control="design", ap=ap, out=folder / "adjustment", options=SolverOptions(weak="drop")
    )
    ev = facadebench.evaluate(folder / "adjustment")
    ach = list(ev.mean_sigma_m or (math.nan,) * 3) + [ev.mean_sp_m if ev.mean_sp_m is not None else math.nan]
    true = list(ev.rmse_m) + [ev.rmse_3d_m]
    predicted = list(pred.sigma_axis_rms_m) + [pred.sigma_rms_m]
    rows = [
        {"figure": f, "predicted_mm": 1e3 * p, "achieved_sigma_mm": 1e3 * a, "true_rmse_mm": 1e3 * t}
        for f, p, a, t in zip(("Sx", "Sy", "Sz", "Sp"), predicted, ach, true)
    ]
    return rows, float(res.sigma0)
