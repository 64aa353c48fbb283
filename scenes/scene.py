"""The scene model: typed, immutable objects loaded from TOML, and the geometry they imply.

A scene is a sloped plane (the facade) carrying coded targets, a camera (sensor + lens
model; further bodies in ``[cameras.NAME]``), stations (on an arc around the foot of the
slope, at explicit poses or generated: :mod:`.network`), named control-point cases, lighting
and render settings. :func:`load_scene` reads a preset name or a TOML path; every invalid
value is refused with ``file: field: what is wrong`` (:class:`~scenes.loader.SceneError`).

Geometry (docs/conventions.md): object space X along the base line AB, Y up, Z toward the
cameras; the slope contains the X axis and rises at ``slope_deg`` leaning away from the
cameras, so slope coordinates ``(x_m, s_m)`` (s: slant distance up the slope) map to
``(x, s sin t, -s cos t)``. A station at azimuth a (measured at O from +X toward +Z),
horizontal distance d and height h stands at ``(d cos a, h, d sin a)``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from . import frames
from .loader import SceneError, Table
from .site import Site, check_lighting_table, parse_site, site_to_dict

if TYPE_CHECKING:  # facadebench.camera imports facadebench.scenes.frames
    from facadebench.camera import LensModel, Sensor

__all__ = [
    "Slope",
    "Target",
    "Targets",
    "Imaging",
    "IMAGING_OUTPUTS",
    "EXPOSURE_MODES",
    "TONE_CURVES",
    "BAYER_PATTERNS",
    "VIGNETTING_MODELS",
    "PriorCalibration",
    "PRIOR_KINDS",
    "DEFAULT_CAMERA",
    "Camera",
    "Station",
    "ControlCase",
    "Lighting",
    "RenderSettings",
    "Scene",
    "ExteriorOrientation",
    "load_scene",
    "parse_scene",
    "preset_names",
    "preset_path",
    "station_orientation",
    "convergence_angle_deg",
    "CONTROL_RULES",
    "SceneError",
    "scene_to_dict",
    "scene_to_toml",
]

CONTROL_RULES = ("perimeter", "top_bottom", "diagonal", "diagonals", "corners", "ids")
TEXTURES = ("concrete", "uniform")


@dataclass(frozen=True)
class Slope:
    """The sloped plane. Slope coordinates: x_m along AB (centred on O), s_m up the slope."""

    width_m: float
    slant_height_m: float
    slope_deg: float
    albedo: float = 0.35
    texture: str = "concrete"
    texture_contrast: float = 0.25
    texture_scale_m: float = 0.5
    texture_seed: int = 0

    @property
    def normal(self) -> np.ndarray:
        """Unit normal (3,) of the slope's face, pointing toward the cameras (and up)."""
        t = math.radians(self.slope_deg)
        return np.array([0.0, math.cos(t), math.sin(t)])

    @property
    def up_slope(self) -> np.ndarray:
        """Unit vector (3,) along the slope's fall line, upward: ``(0, sin t, -cos t)``."""
        t = math.radians(self.slope_deg)
        return np.array([0.0, math.sin(t), -math.cos(t)])

    def world_from_slope(self, x_m: ArrayLike, s_m: ArrayLike) -> np.ndarray:
        """Slope coordinates (...) -> object coordinates (..., 3) in m."""
        x_m, s_m = np.broadcast_arrays(np.asarray(x_m, float), np.asarray(s_m, float))
        t = math.radians(self.slope_deg)
        return np.stack([x_m, s_m * math.sin(t), -s_m * math.cos(t)], axis=-1)

    @property
    def centre(self) -> np.ndarray:
        """Object coordinates (3,) of the slope's centre (x = 0, s = slant_height / 2)."""
        return self.world_from_slope(0.0, 0.5 * self.slant_height_m)

    def contains(self, x_m: ArrayLike, s_m: ArrayLike) -> np.ndarray:
        """Whether slope coordinates lie on the slope (boolean array)."""
        x_m, s_m = np.asarray(x_m), np.asarray(s_m)
        return (np.abs(x_m) <= 0.5 * self.width_m) & (s_m >= 0) & (s_m <= self.slant_height_m)


@dataclass(frozen=True)
class Target:
    """One coded target: id (= code-book index of its code), its code, slope coordinates."""

    id: int
    code: int
    x_m: float
    s_m: float
    grid: tuple[int, int] | None = None  # (column, row) for grid layouts, row 0 at the bottom


@dataclass(frozen=True)
class Targets:
    """The coded targets on the slope. ``dot_radius_m``: radius r of the centre dot."""

    family: str
    dot_radius_m: float
    items: tuple[Target, ...]
    grid_shape: tuple[int, int] | None = None  # (columns, rows)
    grid_margins_m: tuple[float, float] | None = None  # (margin_x_m, margin_s_m)
    first_id: int = 1

    @property
    def ids(self) -> np.ndarray:
        return np.array([t.id for t in self.items], dtype=int)

    def by_id(self, target_id: int) -> Target:
        for t in self.items:
            if t.id == target_id:
                return t
        raise KeyError(target_id)


#: ``[camera.imaging]`` choices (docs/formats.md; the models in docs/imaging.md).
IMAGING_OUTPUTS = ("png16", "png8", "jpeg")
EXPOSURE_MODES = ("fixed", "auto")
TONE_CURVES = ("srgb", "linear")
BAYER_PATTERNS = ("none", "RGGB", "BGGR", "GRBG", "GBRG")
VIGNETTING_MODELS = ("none", "cos4")


@dataclass(frozen=True)
class Imaging:
    """Image formation from linear radiance (render stage; docs/imaging.md).

    The defaults are the camera of the paper: grey, 16-bit linear PNG, no vignetting, no
    chromatic aberration, fixed exposure (``white_fraction``).
    """

    noise: bool = True
    full_well_e: float = 20000.0
    read_noise_e: float = 3.0
    bit_depth: int = 14
    white_fraction: float = 0.8  # share of full well for a white surface facing the sun
    exposure: str = "fixed"  # "fixed" (white_fraction) | "auto" (image mean = exposure_target)
    exposure_target: float = 0.18  # auto: mean signal as a fraction of the full well
    exposure_ev: float = 0.0  # stops added to either exposure (factor 2**ev)
    output: str = "png16"  # "png16" (linear DN) | "png8" | "jpeg" (8-bit, tone curve)
    jpeg_quality: int = 95  # 1..100 (OpenCV's IMWRITE_JPEG_QUALITY)
    tone_curve: str = "srgb"  # 8-bit outputs: "srgb" | "linear"
    colour: bool = False  # RGB images (else grey: Rec. 709 luminance)
    bayer: str = "none"  # colour only: mosaic pattern, demosaiced with OpenCV
    vignetting: str = "none"  # "none" | "cos4" (cos^4 of the field angle times the polynomial)
    vignetting_poly: tuple[float, float, float] = (0.0, 0.0, 0.0)  # v1, v2, v3 of 1 + v1 r^2 + ...
    chromatic_aberration: tuple[float, float] = (0.0, 0.0)  # R, B: fraction of the distortion added

    @property
    def effects(self) -> tuple[str, ...]:
        """The photographic effects switched on (empty for the paper's camera)."""
        out = []
        if self.exposure != "fixed" or self.exposure_ev != 0.0:
            out.append("exposure")
        if self.output != "png16":
            out.append(self.output)
        if self.colour:
            out.append("colour")
        if self.bayer != "none":
            out.append("bayer")
        if self.vignetting != "none":
            out.append("vignetting")
        if any(self.chromatic_aberration):
            out.append("chromatic_aberration")
        return tuple(out)


@dataclass(frozen=True)
class PriorCalibration:
    """What the user knows of the camera before the adjustment (the image set's
    ``camera_nominal.json``; the adjustment's interior orientation without APs).

    ``kind = "printed"`` (default): the focal length printed on the lens, the principal point
    at the image centre, no distortion.  ``kind = "calibrated"``: an earlier calibration of
    this very lens, off the truth by ``c_error_mm`` in the principal distance,
    ``principal_point_error_mm`` (x, y; photo frame, x right, y up) and the fraction
    ``distortion_error`` of every distortion coefficient (prior = truth × (1 − fraction)).
    The errors of a printed prior must be 0.
    """

    kind: str = "printed"
    c_error_mm: float = 0.0
    principal_point_error_mm: tuple[float, float] = (0.0, 0.0)
    distortion_error: float = 0.0

    def __post_init__(self):
        if self.kind not in PRIOR_KINDS:
            raise ValueError(f"PriorCalibration.kind must be one of {PRIOR_KINDS}, got {self.kind!r}")
        if self.kind == "printed" and (
            self.c_error_mm or any(self.principal_point_error_mm) or self.distortion_error
        ):
            raise ValueError('a printed prior has no calibration errors (use kind = "calibrated")')

    def describe(self) -> str:
        """One line for reports and ``camera_nominal.json``: what the user knows of the camera."""
        if self.kind == "printed":
            return "the focal length printed on the lens, principal point at the image centre, no distortion"
        ex, ey = self.principal_point_error_mm
        return (
            f"an earlier calibration, off by {self.c_error_mm:g} mm in c, ({ex:g}, {ey:g}) mm in the "
            f"principal point and {100 * self.distortion_error:g} % of the distortion"
        )


#: the id of the default camera body (``[camera]``) in :attr:`Scene.cameras` and the truth files
DEFAULT_CAMERA = "cam0"
#: Kinds of :class:`PriorCalibration`.
PRIOR_KINDS = ("printed", "calibrated")
#: the largest sensor side a scene may give (a 100 000 px side is ten times today's largest
#: sensors; the render refuses, before it starts, an image that does not fit in memory)
MAX_SENSOR_PX = 100_000


@dataclass(frozen=True)
class Camera:
    """Sensor format + lens model. ``lens`` is a registered model of :mod:`facadebench.camera`;
    ``prior`` what the user knows of it before the adjustment."""

    name: str
    width_px: int
    height_px: int
    pixel_pitch_mm: float
    lens: LensModel
    nominal_focal_mm: float
    f_number: float = 0.0  # 0: pinhole (no defocus)
    focus_distance_m: float = 0.0
    imaging: Imaging = field(default_factory=Imaging)
    prior: PriorCalibration = field(default_factory=PriorCalibration)

    @property
    def sensor(self) -> Sensor:
        from facadebench.camera import Sensor

        return Sensor(width_px=self.width_px, height_px=self.height_px, pixel_pitch_mm=self.pixel_pitch_mm)

    @property
    def focal_px(self) -> float:
        return self.nominal_focal_mm / self.pixel_pitch_mm

    @property
    def lens_label(self) -> str:
        """The lens in words: its model, and the design a model with its own scene table
        (``[camera.traced]``) names, e.g. ``"brown lens"``, ``"traced lens (design wide-22mm)"``."""
        table = type(self.lens).scene_table
        design = self.lens.scene_entries().get(table, {}).get("design") if table else None
        return f"{self.lens.name} lens" + (f" (design {design})" if design else "")

    def describe(self) -> str:
        """One line: name, lens, nominal focal length with the lens's principal distance (mm),
        sensor (px, pitch in µm, size in mm), e.g. ``APS-C ..., brown lens, 20 mm (c 20.35 mm),
        1200 × 800 px of 19.6 µm (23.52 × 15.68 mm)``."""
        sn = self.sensor
        c_mm = self.lens.focal_mm(sn)
        return (
            f"{self.name}, {self.lens_label}, {self.nominal_focal_mm:g} mm (c {c_mm:.4g} mm), "
            f"{self.width_px} × {self.height_px} px of {1000 * self.pixel_pitch_mm:.4g} µm "
            f"({sn.width_mm:.4g} × {sn.height_mm:.4g} mm)"
        )

    def scaled(self, resolution_scale: float) -> Camera:
        """The same camera with ``resolution_scale`` times the pixels across the same sensor.

        Width and height are rounded to whole pixels; the pitch follows the width, so the
        sensor keeps its physical width (and its height to within half a pixel).
        """
        if resolution_scale <= 0:
            raise ValueError(f"resolution_scale must be > 0, got {resolution_scale}")
        if resolution_scale == 1.0:
            return self
        w = max(16, int(round(self.width_px * resolution_scale)))
        h = max(16, int(round(self.height_px * resolution_scale)))
        pitch = self.pixel_pitch_mm * self.width_px / w
        new = dataclasses.replace(self, width_px=w, height_px=h, pixel_pitch_mm=pitch)
        return dataclasses.replace(new, lens=self.lens.for_sensor(self.sensor, new.sensor))


@dataclass(frozen=True)
class Station:
    """A camera station (docs/conventions.md, Stations; the forms in :mod:`.network`).

    Arc form: azimuth (deg, at O from +X toward +Z), horizontal distance and height. Look-at
    and pose forms give the projection centre ``X0_m`` (m, object space; azimuth, distance and
    height are then derived from it, for reports); a pose also gives ``opk_deg`` (ω, φ, κ in
    deg, ``frames.rotation_from_opk``), else the camera aims at ``aim`` (default: the slope's
    centre) with its image x horizontal. ``roll_deg`` turns the camera about its viewing
    direction (positive turns the camera's x axis toward its y axis, the image content
    clockwise). ``camera``: the body it uses (``None``: the scene's default ``[camera]``)."""

    name: str
    azimuth_deg: float
    distance_m: float
    height_m: float
    aim: tuple[float, float, float] | None = None  # object coordinates; None: slope centre
    roll_deg: float = 0.0
    X0_m: tuple[float, float, float] | None = None  # look-at and pose forms
    opk_deg: tuple[float, float, float] | None = None  # pose form
    camera: str | None = None

    @classmethod
    def at(
        cls,
        *,
        name: str,
        X0_m: tuple[float, float, float],
        aim: tuple[float, float, float] | None = None,
        opk_deg: tuple[float, float, float] | None = None,
        roll_deg: float = 0.0,
        camera: str | None = None,
    ) -> Station:
        """A look-at (``opk_deg`` None) or pose station at ``X0_m`` (m); azimuth, distance and
        height derived from it."""
        x, y, z = (float(v) for v in X0_m)
        return cls(
            name=name,
            azimuth_deg=math.degrees(math.atan2(z, x)),
            distance_m=math.hypot(x, z),
            height_m=y,
            aim=None if aim is None else tuple(float(v) for v in aim),
            roll_deg=float(roll_deg),
            X0_m=(x, y, z),
            opk_deg=None if opk_deg is None else tuple(float(v) for v in opk_deg),
            camera=camera,
        )

    @property
    def position(self) -> np.ndarray:
        """Projection centre (3,) m in object space."""
        if self.X0_m is not None:
            return np.array(self.X0_m, dtype=float)
        a = math.radians(self.azimuth_deg)
        return np.array([self.distance_m * math.cos(a), self.height_m, self.distance_m * math.sin(a)])


@dataclass(frozen=True)
class ControlCase:
    """A named set of control targets with the survey's a-priori sigma per axis (m)."""

    name: str
    description: str
    rule: str
    target_ids: tuple[int, ...]
    sigma_m: tuple[float, float, float]
    count: int | None = None  # the rule's count (None for rule "ids")


@dataclass(frozen=True)
class Lighting:
    """Sun (direction by azimuth like the stations and elevation) and a uniform sky."""

    sun_azimuth_deg: float = 70.0
    sun_elevation_deg: float = 40.0
    sun_irradiance: float = 3.0
    sky_radiance: float = 0.3

    @property
    def sun_direction(self) -> np.ndarray:
        """Unit vector (3,) from the scene toward the sun."""
        a, e = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.cos(e) * math.cos(a), math.sin(e), math.cos(e) * math.sin(a)])


@dataclass(frozen=True)
class RenderSettings:
    spp: int = 64
    max_depth: int = 3
    seed: int = 1  # Mitsuba sampler seed
    noise_seed: int = 2  # sensor noise
    survey_seed: int = 3  # survey noise on the control coordinates


@dataclass(frozen=True)
class Scene:
    name: str
    description: str
    slope: Slope
    targets: Targets
    camera: Camera
    stations: tuple[Station, ...]
    control_cases: tuple[ControlCase, ...]
    lighting: Lighting
    render: RenderSettings
    source: str = ""  # file it was loaded from
    site: Site | None = None  # [site] (scenes/site.py); None: the lab target field of the paper
    #: the other camera bodies, ``[cameras.NAME]``, by name (the default body is ``camera``)
    other_cameras: tuple[tuple[str, Camera], ...] = ()

    @property
    def cameras(self) -> dict[str, Camera]:
        """Every camera body by its id: :data:`DEFAULT_CAMERA` for ``[camera]``, then the
        ``[cameras.NAME]`` bodies by NAME (the ids of ``truth/cameras.json``)."""
        return {DEFAULT_CAMERA: self.camera, **dict(self.other_cameras)}

    def camera_id(self, station: str | Station) -> str:
        """The id (:attr:`cameras`) of the body a station uses."""
        st = self.station(station) if isinstance(station, str) else station
        return DEFAULT_CAMERA if st.camera is None else st.camera

    def camera_for(self, station: str | Station) -> Camera:
        """The camera body a station uses (``Station.camera``; None: the default ``camera``)."""
        return self.cameras[self.camera_id(station)]

    def body_scene(self, camera_id: str) -> Scene:
        """The scene as one body sees it: that body as its only camera and only the stations
        that use it (their ``camera`` cleared). Single-camera code runs on it unchanged."""
        sts = tuple(
            dataclasses.replace(s, camera=None) for s in self.stations if self.camera_id(s) == camera_id
        )
        return dataclasses.replace(self, camera=self.cameras[camera_id], other_cameras=(), stations=sts)

    def stations_of(self, camera_id: str) -> tuple[str, ...]:
        """The names of the stations that use body ``camera_id`` (:attr:`cameras`), in order."""
        return tuple(s.name for s in self.stations if self.camera_id(s) == camera_id)

    def describe(self) -> str:
        """The scene in a few lines: its name and description, then every camera body (id:
        :meth:`Camera.describe`; the stations that use it), e.g.::

            quick: Slope 6 m x 3 m at 70 deg, ...
            1 camera body:
              cam0: APS-C ..., brown lens, 20 mm (c 20.35 mm), 1200 × 800 px of 19.6 µm (23.52 × 15.68 mm); stations ST1, ST3, ST5
        """
        n = len(self.cameras)
        lines = [f"{self.name}: {self.description}", f"{n} camera bod{'y' if n == 1 else 'ies'}:"]
        for cid, cam in self.cameras.items():
            used = self.stations_of(cid)
            lines.append(
                f"  {cid}: {cam.describe()}; " + (f"stations {', '.join(used)}" if used else "no station")
            )
        return "\n".join(lines)

    def station(self, name: str) -> Station:
        for s in self.stations:
            if s.name == name:
                return s
        raise KeyError(f"unknown station {name!r}; the scene has {', '.join(self.station_names)}")

    @property
    def station_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stations)

    def control_case(self, name: str) -> ControlCase:
        for c in self.control_cases:
            if c.name == name:
                return c
        raise KeyError(
            f"unknown control case {name!r}; the scene has {', '.join(c.name for c in self.control_cases)}"
        )

    def target_points(self) -> np.ndarray:
        """Object coordinates (N, 3) m of every target's reference point (dot centre)."""
        t = self.targets.items
        return self.slope.world_from_slope([e.x_m for e in t], [e.s_m for e in t])

    def target_normals(self) -> np.ndarray:
        """Unit normals (N, 3) of the targets (all lie on the slope)."""
        return np.tile(self.slope.normal, (len(self.targets.items), 1))

    def orientation(self, station: str | Station) -> ExteriorOrientation:
        st = self.station(station) if isinstance(station, str) else station
        return station_orientation(st, self.slope)

    def replace(self, **changes: Any) -> Scene:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class ExteriorOrientation:
    """Projection centre X0 (m) and world-from-camera rotation (omega, phi, kappa in rad)."""

    X0: np.ndarray
    omega: float
    phi: float
    kappa: float

    @property
    def R_wc(self) -> np.ndarray:
        return frames.rotation_from_opk(self.omega, self.phi, self.kappa)

    @property
    def optical_axis(self) -> np.ndarray:
        """Unit viewing direction (3,) in object space (= -z_cam)."""
        return -self.R_wc[:, 2]

    @property
    def angles_deg(self) -> tuple[float, float, float]:
        return tuple(math.degrees(a) for a in (self.omega, self.phi, self.kappa))


def station_orientation(station: Station, slope: Slope) -> ExteriorOrientation:
    """Exterior orientation of a station: a pose's rotation ``R_x(ω) R_y(φ) R_z(κ)``, else the
    camera aimed at its aim point with the image x horizontal (``R_look``); then rolled by
    ``station.roll_deg`` about the viewing direction: ``R_wc = R · R_z(roll)`` (a roll of 0
    leaves the rotation bit for bit as it is)."""
    X0 = station.position
    if station.opk_deg is not None:  # a pose: its rotation as given
        R = frames.rotation_from_opk(*(math.radians(a) for a in station.opk_deg))
    else:
        aim = np.asarray(station.aim, float) if station.aim is not None else slope.centre
        R = frames.look_at_rotation(X0, aim)
    if station.roll_deg != 0.0:
        R = R @ frames.rotation_from_opk(0.0, 0.0, math.radians(station.roll_deg))
    omega, phi, kappa = frames.opk_from_rotation(R)
    return ExteriorOrientation(X0=X0, omega=float(omega), phi=float(phi), kappa=float(kappa))


def convergence_angle_deg(a: ExteriorOrientation, b: ExteriorOrientation) -> float:
    """The actual angle (deg) between the optical axes of two exterior orientations."""
    c = float(np.clip(np.dot(a.optical_axis, b.optical_axis), -1.0, 1.0))
    return math.degrees(math.acos(c))


# ----------------------------------------------------------------------------- writing


def scene_to_dict(scene: Scene) -> dict:
    """The TOML document (dict) of a scene: ``parse_scene(scene_to_dict(s)) == s``."""
    sl, tg, cam = scene.slope, scene.targets, scene.camera
    targets: dict = {"family": tg.family, "dot_radius_m": tg.dot_radius_m, "first_id": tg.first_id}
    if tg.grid_shape is not None:
        targets["grid"] = {
            "columns": tg.grid_shape[0],
            "rows": tg.grid_shape[1],
            "margin_x_m": tg.grid_margins_m[0],
            "margin_s_m": tg.grid_margins_m[1],
        }
    else:
        targets["points"] = [{"id": t.id, "x_m": t.x_m, "s_m": t.s_m} for t in tg.items]
    camera = _camera_dict(cam)
    from .network import station_to_dict

    stations = [station_to_dict(st) for st in scene.stations]
    control = {}
    for c in scene.control_cases:
        d = {"description": c.description, "rule": c.rule, "sigma_m": list(c.sigma_m)}
        if c.rule == "ids":
            d["target_ids"] = list(c.target_ids)
        else:
            d["count"] = c.count
        control[c.name] = d
    lighting = dataclasses.asdict(scene.lighting)
    if scene.site is not None and scene.site.sun is not None:  # the site sets the sun's angles
        del lighting["sun_azimuth_deg"], lighting["sun_elevation_deg"]
    doc = {
        "scene": {"name": scene.name, "description": scene.description},
        "slope": dataclasses.asdict(sl),
        "targets": targets,
        "camera": camera,
        "stations": stations,
        "control": control,
        "lighting": lighting,
        "render": dataclasses.asdict(scene.render),
    }
    if scene.site is not None:
        doc["site"] = site_to_dict(scene.site)
    if scene.other_cameras:  # written only when there are: a one-body scene's file is unchanged
        doc["cameras"] = {n: _camera_dict(c) for n, c in scene.other_cameras}
    return doc


def _camera_dict(cam: Camera) -> dict:
    """The ``[camera]`` (or ``[cameras.NAME]``) table of a camera body."""
    return {
        "name": cam.name,
        "width_px": cam.width_px,
        "height_px": cam.height_px,
        "pixel_pitch_mm": cam.pixel_pitch_mm,
        "nominal_focal_mm": cam.nominal_focal_mm,
        "lens": cam.lens.name,
        "f_number": cam.f_number,
        "focus_distance_m": cam.focus_distance_m,
        **cam.lens.scene_entries(),
        "imaging": {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cam.imaging).items()
        },
        "prior": {
            "kind": cam.prior.kind,
            "c_error_mm": cam.prior.c_error_mm,
            "principal_point_error_mm": list(cam.prior.principal_point_error_mm),
            "distortion_error": cam.prior.distortion_error,
        },
    }


def scene_to_toml(scene: Scene) -> str:
    """The scene as TOML text (:func:`scene_to_dict`)."""
    import tomli_w

    return tomli_w.dumps(scene_to_dict(scene))


# ----------------------------------------------------------------------------- loading


def preset_names() -> tuple[str, ...]:
    files = resources.files("facadebench.scenes.presets")
    return tuple(sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml")))


def preset_path(name: str) -> Path:
    p = resources.files("facadebench.scenes.presets") / f"{name}.toml"
    if not p.is_file():
        raise SceneError(
            name,
            "",
            f"unknown preset; choose one of {', '.join(preset_names())} or give the path of a .toml file",
        )
    return Path(str(p))


def load_scene(scene: str | os.PathLike) -> Scene:
    """Load a scene from a preset name (``paper``, ``quick``) or a TOML file path.

    A bare name (no ``.toml``, no folder separator) that is not a file is a preset, even when a
    folder of that name is in the working directory (a folder is never a scene file).
    """
    text_path = Path(scene)
    if (
        isinstance(scene, str)
        and not scene.endswith(".toml")
        and os.sep not in scene
        and not text_path.is_file()
    ):
        if text_path.is_dir() and scene not in preset_names():
            raise SceneError(
                scene,
                "",
                "is a folder, not a scene file, and no preset has this name; give a .toml file or "
                f"one of the presets {', '.join(preset_names())}",
            )
        text_path = preset_path(scene)
    try:
        raw = text_path.read_bytes()
    except FileNotFoundError:
        raise SceneError(str(scene), "", "no such file") from None
    except IsADirectoryError:
        raise SceneError(str(scene), "", "is a folder, not a scene file") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise SceneError(str(scene), "", "not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(str(scene), "", f"not valid TOML: {e}") from None
    return parse_scene(data, file=str(scene))


def parse_scene(data: dict, *, file: str = "<scene>") -> Scene:
    """Build a :class:`Scene` from a TOML document (dict). Raises SceneError."""
    top = Table(data, file=file, path="")
    sc = top.table("scene")
    name = sc.string("name")
    description = sc.string("description", "")
    sc.done()
    slope = _parse_slope(top.table("slope"))
    targets = _parse_targets(top.table("targets"), slope)
    camera = _parse_camera(top.table("camera"))
    others = _parse_other_cameras(top.table("cameras", {}))
    stations = _parse_stations(top, slope, tuple(n for n, _ in others))
    cases = _parse_control(top.table("control"), targets)
    site = parse_site(top.table("site"), slope) if top.has("site") else None
    lighting = _parse_lighting(top.table("lighting", {}), slope, site=site)
    render = _parse_render(top.table("render", {}))
    top.done()
    return Scene(
        name=name,
        description=description,
        slope=slope,
        targets=targets,
        camera=camera,
        stations=stations,
        control_cases=cases,
        lighting=lighting,
        render=render,
        source=file,
        other_cameras=others,
        site=site,
    )


def _parse_other_cameras(t: Table) -> tuple[tuple[str, Camera], ...]:
    """``[cameras.NAME]``: further camera bodies, each a table like ``[camera]``."""
    out = []
    for name in t.keys():
        if name == DEFAULT_CAMERA or not all(c.isalnum() or c in "-_." for c in name):
            raise t.error(name, f"{name!r}: use letters, digits, '-', '_' or '.', not {DEFAULT_CAMERA!r}")
        out.append((name, _parse_camera(t.table(name))))
    t.done()
    return tuple(out)


def _parse_slope(t: Table) -> Slope:
    s = Slope(
        width_m=t.number("width_m", min=0, min_open=True),
        slant_height_m=t.number("slant_height_m", min=0, min_open=True),
        slope_deg=t.number("slope_deg", min=5, max=90),
        albedo=t.number("albedo", 0.35, min=0.01, max=1),
        texture=t.string("texture", "concrete", choices=TEXTURES),
        texture_contrast=t.number("texture_contrast", 0.25, min=0, max=1),
        texture_scale_m=t.number("texture_scale_m", 0.5, min=0, min_open=True),
        texture_seed=t.integer("texture_seed", 0, min=0),
    )
    t.done()
    return s


def _family(t: Table, key: str):
    from .codebook import RING_FAMILIES

    name = t.string(key, "ring12", choices=tuple(RING_FAMILIES))
    return name, RING_FAMILIES[name]


def _parse_targets(t: Table, slope: Slope) -> Targets:
    family_name, family = _family(t, "family")
    dot_radius_m = t.number("dot_radius_m", min=0, min_open=True)
    first_id = t.integer("first_id", 1, min=1)
    n_codes = len(family.codes)
    items: list[Target] = []
    grid_shape = None
    margins = None
    if t.has("grid") and t.has("points"):
        raise t.error("points", "give either targets.grid or [[targets.points]], not both")
    if t.has("grid"):
        g = t.table("grid")
        cols, rows = g.integer("columns", min=2), g.integer("rows", min=2)
        mx = g.number("margin_x_m", min=0)
        ms = g.number("margin_s_m", min=0)
        g.done()
        if 2 * mx >= slope.width_m:
            raise g.error("margin_x_m", f"leaves no room on a slope {slope.width_m:g} m wide")
        if 2 * ms >= slope.slant_height_m:
            raise g.error("margin_s_m", f"leaves no room on a slope {slope.slant_height_m:g} m high")
        xs = np.linspace(-0.5 * slope.width_m + mx, 0.5 * slope.width_m - mx, cols)
        ss = np.linspace(ms, slope.slant_height_m - ms, rows)
        if first_id - 1 + cols * rows > n_codes:
            raise g.error(
                "columns",
                f"{cols * rows} targets from id {first_id} exceed the "
                f"{n_codes} codes of family {family_name}",
            )
        k = first_id
        for j in range(rows):
            for i in range(cols):
                items.append(
                    Target(id=k, code=family.code_for_id(k), x_m=float(xs[i]), s_m=float(ss[j]), grid=(i, j))
                )
                k += 1
        grid_shape = (cols, rows)
        margins = (mx, ms)
    elif t.has("points"):
        seen = set()
        for p in t.tables("points"):
            tid = p.integer("id", min=1, max=n_codes)
            if tid in seen:
                raise p.error("id", f"target id {tid} appears twice")
            seen.add(tid)
            x, s = p.number("x_m"), p.number("s_m")
            if not slope.contains(x, s):
                raise p.error("x_m", f"({x:g}, {s:g}) lies outside the slope")
            items.append(Target(id=tid, code=family.code_for_id(tid), x_m=x, s_m=s))
            p.done()
    else:
        raise t.error("grid", "missing; give targets.grid or [[targets.points]]")
    t.done()
    return Targets(
        family=family_name,
        dot_radius_m=dot_radius_m,
        items=tuple(items),
        grid_shape=grid_shape,
        grid_margins_m=margins,
        first_id=first_id,
    )


def _check_lens_monotonic(
    lens, width_px: int, height_px: int, pitch_mm: float, file: str, field: str
) -> None:
    """Refuse a lens whose distortion folds over on the sensor (the lens model says where)."""
    from facadebench.camera import Sensor

    problem = lens.fold_over(sensor=Sensor(width_px=width_px, height_px=height_px, pixel_pitch_mm=pitch_mm))
    if problem:
        raise SceneError(
            file, field, f"{problem}; reduce the distortion coefficients (a real lens is one-to-one)"
        )


def _parse_camera(t: Table) -> Camera:
    from facadebench.camera import LENS_MODELS, lens_from_dict

    name = t.string("name", "camera")
    width = t.integer("width_px", min=16, max=MAX_SENSOR_PX)
    height = t.integer("height_px", min=16, max=MAX_SENSOR_PX)
    pitch = t.number("pixel_pitch_mm", min=0, min_open=True, max=0.1)
    model = t.string("lens", choices=tuple(LENS_MODELS))
    nominal = t.number("nominal_focal_mm", min=0, min_open=True)
    f_number = t.number("f_number", 0.0, min=0)
    focus = t.number("focus_distance_m", 0.0, min=0)
    if f_number > 0 and focus <= 0 and LENS_MODELS[model].scene_table is None:
        raise t.error("focus_distance_m", "must be > 0 when f_number > 0 (thin-lens defocus)")
    own_table = LENS_MODELS[model].scene_table
    if own_table is None:
        params = t.table("params")
        values = {k: params.raw(k) for k in params.keys()}
        try:
            lens = lens_from_dict(model, values)
        except (ValueError, TypeError) as e:
            raise SceneError(t.file, params.path, str(e)) from None
        _check_lens_monotonic(lens, width, height, pitch, t.file, params.path)
    else:  # a model described by its own table (a traced lens design)
        if t.has("params"):
            raise t.error("params", f"lens {model!r} has no parameters; describe it in [camera.{own_table}]")
        for key, v in (("f_number", f_number), ("focus_distance_m", focus)):
            if v:
                raise t.error(key, f"lens {model!r} takes it from [camera.{own_table}]; set it there")
        from facadebench.formats.prescription import read_design

        lens = LENS_MODELS[model].from_scene_table(t.table(own_table), read_design=read_design)
        from facadebench.camera import Sensor

        problem = lens.fold_over(sensor=Sensor(width_px=width, height_px=height, pixel_pitch_mm=pitch))
        if problem:  # a design that cannot cover the sensor
            raise t.error(own_table, problem)
    imaging = _parse_imaging(t.table("imaging", {}), traced=own_table is not None)
    pr_t = t.table("prior", {})
    kind = pr_t.string("kind", "printed", choices=PRIOR_KINDS)
    c_err = pr_t.number("c_error_mm", 0.0)
    pp_err = pr_t.numbers("principal_point_error_mm", [0.0, 0.0], length=2)
    d_err = pr_t.number("distortion_error", 0.0, min=0, max=1)
    if kind == "printed":
        for key, v in (
            ("c_error_mm", c_err),
            ("principal_point_error_mm", any(pp_err)),
            ("distortion_error", d_err),
        ):
            if v:
                raise pr_t.error(key, 'a printed prior has no calibration errors; set kind = "calibrated"')
    if abs(c_err) >= nominal:
        raise pr_t.error("c_error_mm", f"must be smaller than the focal length ({nominal} mm)")
    pr_t.done()
    t.done()
    return Camera(
        name=name,
        width_px=width,
        height_px=height,
        pixel_pitch_mm=pitch,
        lens=lens,
        nominal_focal_mm=nominal,
        f_number=f_number,
        focus_distance_m=focus,
        imaging=imaging,
        prior=PriorCalibration(
            kind=kind, c_error_mm=c_err, principal_point_error_mm=tuple(pp_err), distortion_error=d_err
        ),
    )


def _parse_imaging(im_t: Table, *, traced: bool) -> Imaging:
    """``[camera.imaging]`` (docs/formats.md); ``traced``: the lens is a traced design (it
    vignettes by its own rays and has no parametric distortion to scale per channel)."""
    d = Imaging()
    colour = im_t.boolean("colour", d.colour)
    bayer = im_t.string("bayer", d.bayer, choices=BAYER_PATTERNS)
    if bayer != "none" and not colour:
        raise im_t.error("bayer", 'a Bayer mosaic needs colour = true; set colour = true or bayer = "none"')
    vignetting = im_t.string("vignetting", d.vignetting, choices=VIGNETTING_MODELS)
    if vignetting != "none" and traced:
        raise im_t.error(
            "vignetting", 'a traced lens vignettes by its own rays (natural); set vignetting = "none"'
        )
    poly = im_t.numbers("vignetting_poly", list(d.vignetting_poly), length=3)
    if any(poly) and vignetting == "none":
        raise im_t.error("vignetting_poly", 'applies to vignetting = "cos4"; set vignetting = "cos4"')
    ca = im_t.numbers("chromatic_aberration", list(d.chromatic_aberration), length=2)
    if any(abs(k) > 1 for k in ca):
        raise im_t.error(
            "chromatic_aberration", f"fractions of the distortion must lie in [-1, 1], got {list(ca)}"
        )
    if any(ca) and traced:
        raise im_t.error(
            "chromatic_aberration",
            "a traced lens's design is traced at one wavelength; set chromatic_aberration = [0.0, 0.0]",
        )
    imaging = Imaging(
        noise=im_t.boolean("noise", d.noise),
        full_well_e=im_t.number("full_well_e", d.full_well_e, min=1),
        read_noise_e=im_t.number("read_noise_e", d.read_noise_e, min=0),
        bit_depth=im_t.integer("bit_depth", d.bit_depth, min=8, max=16),
        white_fraction=im_t.number("white_fraction", d.white_fraction, min=0.01, max=1),
        exposure=im_t.string("exposure", d.exposure, choices=EXPOSURE_MODES),
        exposure_target=im_t.number("exposure_target", d.exposure_target, min=0, min_open=True, max=1),
        exposure_ev=im_t.number("exposure_ev", d.exposure_ev, min=-10, max=10),
        output=im_t.string("output", d.output, choices=IMAGING_OUTPUTS),
        jpeg_quality=im_t.integer("jpeg_quality", d.jpeg_quality, min=1, max=100),
        tone_curve=im_t.string("tone_curve", d.tone_curve, choices=TONE_CURVES),
        colour=colour,
        bayer=bayer,
        vignetting=vignetting,
        vignetting_poly=tuple(poly),
        chromatic_aberration=tuple(ca),
    )
    im_t.done()
    return imaging


def _parse_stations(top: Table, slope: Slope, camera_names: tuple[str, ...] = ()) -> tuple[Station, ...]:
    from .network import parse_station_entry

    out: list[Station] = []
    for t in top.tables("stations"):
        for st in parse_station_entry(t, slope, camera_names):
            if any(s.name == st.name for s in out):
                raise t.error("name", f"station {st.name!r} appears twice")
            out.append(st)
    return tuple(out)


def _select_grid(targets: Targets, rule: str, count: int, t: Table) -> tuple[int, ...]:
    if targets.grid_shape is None:
        raise t.error("rule", f'rule {rule!r} needs a grid layout (targets.grid); use rule = "ids"')
    cols, rows = targets.grid_shape
    by_cell = {tg.grid: tg.id for tg in targets.items}

    def spread(cells, n):
        if n > len(cells):
            raise t.error("count", f"{n} exceeds the {len(cells)} candidate targets of rule {rule!r}")
        idx = np.round(np.linspace(0, len(cells) - 1, n)).astype(int) if n > 1 else [0]
        return [cells[i] for i in idx]

    if rule == "perimeter":
        # the four corners, then the rest spread evenly over the edges in proportion to
        # their lengths (each edge's points evenly spaced between its corners)
        if count < 4:
            raise t.error("count", "must be >= 4 for rule 'perimeter' (the four corners first)")
        xs = sorted({tg.x_m for tg in targets.items})
        ss = sorted({tg.s_m for tg in targets.items})
        w, h = xs[-1] - xs[0], ss[-1] - ss[0]
        edges = [  # (length, cells along the edge without its corners)
            (w, [(i, 0) for i in range(1, cols - 1)]),
            (h, [(cols - 1, j) for j in range(1, rows - 1)]),
            (w, [(i, rows - 1) for i in range(cols - 2, 0, -1)]),
            (h, [(0, j) for j in range(rows - 2, 0, -1)]),
        ]
        extra = count - 4
        if extra > sum(len(c) for _, c in edges):
            raise t.error(
                "count", f"{count} exceeds the {4 + sum(len(c) for _, c in edges)} targets on the perimeter"
            )
        share = [0, 0, 0, 0]
        if extra >= 4 and all(c for _, c in edges):  # around the boundary: every edge first
            share = [1, 1, 1, 1]
            extra -= 4
        for _ in range(extra):  # greedy: the edge with the longest gap gets the next point
            k = max(
                (e for e in range(4) if share[e] < len(edges[e][1])),
                key=lambda e: (edges[e][0] / (share[e] + 1), -e),
            )
            share[k] += 1
        cells = [(0, 0), (cols - 1, 0), (cols - 1, rows - 1), (0, rows - 1)]
        for (_, ec), n in zip(edges, share):
            if n:
                pos = np.linspace(0, len(ec) + 1, n + 2)[1:-1]
                cells += [ec[int(round(p)) - 1] for p in pos]
    elif rule == "top_bottom":
        if count % 2:
            raise t.error("count", "must be even for rule 'top_bottom' (half top, half bottom)")
        cells = spread([(i, 0) for i in range(cols)], count // 2) + spread(
            [(i, rows - 1) for i in range(cols)], count // 2
        )
    elif rule in ("diagonal", "diagonals"):
        n = max(cols, rows)

        def line(flip):  # grid cells along a diagonal, bottom to top (flip: right to left)
            out = []
            for k in range(n):
                i = round(k * (cols - 1) / (n - 1))
                c = (cols - 1 - i if flip else i, round(k * (rows - 1) / (n - 1)))
                if c not in out:
                    out.append(c)
            return out

        if rule == "diagonal":
            cells = spread(line(False), count)
        else:  # both diagonals (an X), half the points on each
            if count % 2:
                raise t.error("count", "must be even for rule 'diagonals' (half on each diagonal)")
            first = spread(line(False), count // 2)
            cells = first + spread([c for c in line(True) if c not in first], count // 2)
    elif rule == "corners":
        if count % 4:
            raise t.error("count", "must be a multiple of 4 for rule 'corners'")
        per = count // 4
        if per > 3:
            raise t.error("count", "at most 12 for rule 'corners' (a corner and its two neighbours)")
        cells = []
        for ci, cj, di, dj in (
            (0, 0, 1, 1),
            (cols - 1, 0, -1, 1),
            (cols - 1, rows - 1, -1, -1),
            (0, rows - 1, 1, -1),
        ):
            cells += [(ci, cj), (ci + di, cj), (ci, cj + dj)][:per]
    else:  # pragma: no cover - guarded by choices
        raise AssertionError(rule)
    ids = tuple(by_cell[c] for c in cells)
    if len(set(ids)) != len(ids):
        raise t.error("count", f"rule {rule!r} with count {count} selects a target twice")
    return ids


def _parse_control(t: Table, targets: Targets) -> tuple[ControlCase, ...]:
    out = []
    known = set(int(i) for i in targets.ids)
    for name in t.keys():
        c = t.table(name)
        rule = c.string("rule", choices=CONTROL_RULES)
        description = c.string("description", "")
        sigma = c.numbers("sigma_m", length=3)
        if any(s < 0 for s in sigma):
            raise c.error("sigma_m", "standard deviations must be >= 0")
        count = None
        if rule == "ids":
            ids = c.integers("target_ids")
            bad = [i for i in ids if i not in known]
            if bad:
                raise c.error("target_ids", f"target {bad[0]} is not in the scene")
            if len(set(ids)) != len(ids):
                raise c.error("target_ids", "a target appears twice")
        else:
            count = c.integer("count", min=1)
            ids = _select_grid(targets, rule, count, c)
        c.done()
        if len(ids) < 3:
            raise c.error(
                "target_ids" if rule == "ids" else "count", "at least 3 control points are needed for a datum"
            )
        out.append(
            ControlCase(
                name=name,
                description=description,
                rule=rule,
                target_ids=tuple(int(i) for i in ids),
                sigma_m=sigma,
                count=count,
            )
        )
    if not out:
        raise SceneError(t.file, t.path, "no control case; add at least one [control.NAME]")
    t.done()
    return tuple(out)


def _parse_lighting(t: Table, slope: Slope, *, site: Site | None = None) -> Lighting:
    sun = check_lighting_table(t, site)  # the site's sun angles, if it sets them
    lt = Lighting(
        sun_azimuth_deg=sun[0] if sun else t.number("sun_azimuth_deg", 70.0, min=0, max=360),
        sun_elevation_deg=sun[1] if sun else t.number("sun_elevation_deg", 40.0, min=0, max=90),
        sun_irradiance=t.number("sun_irradiance", 3.0, min=0),
        sky_radiance=t.number("sky_radiance", 0.3, min=0),
    )
    if lt.sun_irradiance > 0 and float(np.dot(lt.sun_direction, slope.normal)) <= 0.05:
        raise t.error(
            "sun_elevation_deg",
            "the sun is behind (or grazing) the slope's face; the targets would lie in shadow",
        )
    if lt.sun_irradiance == 0 and lt.sky_radiance == 0:
        raise t.error("sky_radiance", "no light at all: set sun_irradiance or sky_radiance > 0")
    t.done()
    return lt


def _parse_render(t: Table) -> RenderSettings:
    r = RenderSettings(
        spp=t.integer("spp", 64, min=1),
        max_depth=t.integer("max_depth", 3, min=1),
        seed=t.integer("seed", 1, min=0),
        noise_seed=t.integer("noise_seed", 2, min=0),
        survey_seed=t.integer("survey_seed", 3, min=0),
    )
    t.done()
    return r
