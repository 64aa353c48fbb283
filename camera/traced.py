"""The ``traced`` lens model: a real lens design (:mod:`facadebench.camera.optics`) as the truth.

A :class:`TracedLens` maps a direction to the film through the design's chief ray (the ray
through the stop centre) and a film point back to that chief ray's object-space direction.  It
is truth only: it has no parameters, no groups and no presets, and an adjustment refuses it
(``adjustable = False``); the image set's nominal camera is a parametric model fitted to it.

Frames (docs/conventions.md, docs/lenses.md): the camera frame's origin, the projection centre,
is the centre of the paraxial entrance pupil; the lens frame is the camera frame shifted along
z so that the first vertex is at 0.  The film sits at ``film_z_mm`` (the paraxial image of the
focus distance); the image is inverted on it, so the photo frame is the film mirrored through
the optical axis, shifted by the principal point ``sensor_offset_mm`` (where the axis meets the
sensor, from its centre).  :meth:`TracedLens.project_components` maps a *direction* (an object
at infinity along it): for an object at a finite distance the chief ray differs by the pupil
aberration: :meth:`TracedLens.chief_ray_point` and :meth:`TracedLens.energy_centroid` image
camera-frame *points* (m) through the point's own rays (:meth:`Design.point_image`); the energy
centroid is the truth of a dot centre (truth/image_points.csv).  numpy only.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .base import ColmapCamera, Components, LensInverseError, LensModel, Sensor
from .optics import POINT_AZIMUTH_NODES, POINT_RADIUS_NODES, Design, OpticsError
from .registry import register_lens_model

__all__ = ["TracedLens", "PointPixels"]

_STATE = {"param": False}
#: points imaged per call of :meth:`Design.point_image` (some 100 MB of temporaries at most)
_POINT_CHUNK = 256


@dataclass(frozen=True)
class PointPixels:
    """The images of camera-frame points: ``pixel_px`` (n, 2) ``(col, row)``, NaN where
    ``covered`` (n,) is False: the point is not in front of the lens or its chief ray does not
    pass (beyond the lens's coverage)."""

    pixel_px: np.ndarray
    covered: np.ndarray


@register_lens_model
@dataclass(frozen=True, eq=False)
class TracedLens(LensModel):
    """A traced lens design: ``design`` (already scaled and stopped, :meth:`from_settings`),
    ``film_z_mm`` (the film plane, lens frame z, mm), ``sensor_offset_mm`` ``(x, y)`` (the
    principal point, photo frame mm), ``focus_distance_m`` (0: infinity) and, for the record,
    ``f_number`` (0: the design's own stop)."""

    design: Design = field(metadata=_STATE)  # noqa: RUF009
    film_z_mm: float = field(metadata=_STATE)
    sensor_offset_mm: tuple[float, float] = field(default=(0.0, 0.0), metadata=_STATE)
    focus_distance_m: float = field(default=0.0, metadata=_STATE)
    f_number: float = field(default=0.0, metadata=_STATE)
    nominal_model: str = field(default="brown", metadata=_STATE)
    focal_mm_setting: float = field(default=0.0, metadata=_STATE)

    name: ClassVar[str] = "traced"
    param_names: ClassVar[tuple[str, ...]] = ()
    param_units: ClassVar[Mapping[str, str]] = MappingProxyType({})
    groups: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType({})
    ap_presets: ClassVar[Mapping[str, tuple[str, ...]]] = MappingProxyType({})
    required_params: ClassVar[tuple[str, ...]] = ()
    adjustable: ClassVar[bool] = False
    scene_table: ClassVar[str | None] = "traced"
    sensor_plugin: ClassVar[str] = "facadebench_traced"

    @classmethod
    def from_scene_table(cls, table: Any, *, read_design: Callable[[str], Design]) -> TracedLens:
        """The lens of a scene's ``[camera.traced]`` table (docs/formats.md): ``design`` (a
        shipped name or a CSV path, relative to the scene file), ``focal_mm``, ``f_number``,
        ``focus_distance_m``, ``sensor_offset_mm``, ``nominal_model``; unknown keys refused.
        ``table`` is a :class:`facadebench.scenes.loader.Table` (its errors name the file and
        the field); ``read_design`` reads a design by name or path."""
        from .registry import LENS_MODELS

        name = table.string("design")
        if name.endswith(".csv") and not Path(name).is_absolute():
            name = str(Path(table.file).parent / name)
        focal = table.number("focal_mm", None) if table.has("focal_mm") else None
        if focal is not None and not focal > 0:
            raise table.error("focal_mm", f"must be > 0, got {focal:g}")
        f_number = table.number("f_number", None) if table.has("f_number") else None
        if f_number is not None and not f_number > 0:
            raise table.error("f_number", f"must be > 0, got {f_number:g}")
        focus = table.number("focus_distance_m", 0.0, min=0)
        offset = table.numbers("sensor_offset_mm", [0.0, 0.0], length=2)
        fitted = [n for n, c in LENS_MODELS.items() if c.adjustable]
        nominal = table.string("nominal_model", "brown", choices=fitted)
        table.done()
        try:
            design = read_design(name)
        except ValueError as e:  # an unknown name; a malformed file names itself
            raise table.error("design", str(e)) from None
        key = "f_number"
        try:
            d = design if focal is None else design.scaled(focal_mm=focal)
            if f_number is not None:
                d = d.with_f_number(f_number)
            key = "focus_distance_m"
            lens = cls.from_settings(d, focus_distance_m=focus, sensor_offset_mm=offset)
        except OpticsError as e:
            raise table.error(key, str(e)) from None
        return dataclasses.replace(
            lens,
            f_number=0.0 if f_number is None else f_number,
            nominal_model=nominal,
            focal_mm_setting=0.0 if focal is None else focal,
        )

    def scene_entries(self) -> dict[str, object]:
        """The ``[camera.traced]`` table that reads back to this lens."""
        t: dict[str, object] = {"design": self.design.name}
        if self.focal_mm_setting:
            t["focal_mm"] = self.focal_mm_setting
        if self.f_number:
            t["f_number"] = self.f_number
        t["focus_distance_m"] = self.focus_distance_m
        t["sensor_offset_mm"] = list(self.sensor_offset_mm)
        t["nominal_model"] = self.nominal_model
        return {"traced": t}

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TracedLens) and self.scene_entries() == other.scene_entries()

    __hash__ = None

    @classmethod
    def from_settings(
        cls,
        design: Design,
        *,
        focal_mm: float | None = None,
        f_number: float | None = None,
        focus_distance_m: float = 0.0,
        sensor_offset_mm: tuple[float, float] = (0.0, 0.0),
    ) -> TracedLens:
        """The lens of ``[camera.traced]``: ``design`` scaled to ``focal_mm`` (None: as designed),
        the stop set to ``f_number`` (None: as designed), the film at the paraxial image of
        ``focus_distance_m`` (m from the entrance pupil; 0: infinity).  Raises
        :class:`~facadebench.camera.optics.OpticsError` for what the design cannot do."""
        d = design if focal_mm is None else design.scaled(focal_mm=focal_mm)
        if f_number is not None:
            d = d.with_f_number(f_number)
        film = d.length_mm + d.film_distance_mm(focus_distance_m)
        ox, oy = (float(v) for v in sensor_offset_mm)
        return cls(
            design=d,
            film_z_mm=film,
            sensor_offset_mm=(ox, oy),
            focus_distance_m=float(focus_distance_m),
            f_number=0.0 if f_number is None else float(f_number),
            focal_mm_setting=0.0 if focal_mm is None else float(focal_mm),
        )

    def settings(self) -> dict[str, object]:
        """What a record of this lens names (truth/cameras.json later): the design and its figures."""
        d = self.design
        return {
            "design": d.name,
            "source": d.source,
            "efl_mm": float(d.efl_mm),
            "f_number": float(d.f_number()),
            "focus_distance_m": self.focus_distance_m,
            "sensor_offset_mm": list(self.sensor_offset_mm),
            "entrance_pupil_z_mm": float(d.entrance_pupil_z_mm),
            "entrance_pupil_diameter_mm": float(d.entrance_pupil_diameter_mm),
            "film_distance_mm": float(self.film_z_mm - d.length_mm),
        }

    # ---- the record (truth/cameras.json) ---------------------------------------------------

    _RECORD_KEYS: ClassVar[tuple[str, ...]] = (
        "design",
        "source",
        "prescription",
        "settings",
        "efl_mm",
        "f_number",
        "entrance_pupil_z_mm",
        "entrance_pupil_diameter_mm",
        "exit_pupil_z_mm",
        "exit_pupil_diameter_mm",
        "film_distance_mm",
        "max_field_deg",
    )
    _PRESCRIPTION_KEYS: ClassVar[tuple[str, ...]] = (
        "radius_mm",
        "thickness_mm",
        "ior_after",
        "aperture_diameter_mm",
        "stop_index",
    )
    _SETTING_KEYS: ClassVar[tuple[str, ...]] = (
        "focal_mm",
        "f_number",
        "focus_distance_m",
        "sensor_offset_mm",
        "nominal_model",
    )

    def record(self) -> dict[str, Any]:
        """The lens as ``truth/cameras.json`` records it (docs/formats.md): the design's name,
        source and prescription rows as traced (already scaled and stopped), the scene's
        settings (``focal_mm`` / ``f_number`` null: as designed), and the figures: paraxial EFL,
        f-number, entrance and exit pupil (z in the lens frame, diameter), film distance behind
        the last vertex, the half field the chief ray passes."""
        d = self.design
        return {
            "design": d.name,
            "source": d.source,
            "prescription": {
                "radius_mm": [float(v) for v in d.radius_mm],
                "thickness_mm": [float(v) for v in d.thickness_mm],
                "ior_after": [float(v) for v in d.ior_after],
                "aperture_diameter_mm": [float(v) for v in d.aperture_diameter_mm],
                "stop_index": int(d.stop_index),
            },
            "settings": {
                "focal_mm": self.focal_mm_setting or None,
                "f_number": self.f_number or None,
                "focus_distance_m": self.focus_distance_m,
                "sensor_offset_mm": list(self.sensor_offset_mm),
                "nominal_model": self.nominal_model,
            },
            "efl_mm": float(d.efl_mm),
            "f_number": float(d.f_number()),
            "entrance_pupil_z_mm": float(d.entrance_pupil_z_mm),
            "entrance_pupil_diameter_mm": float(d.entrance_pupil_diameter_mm),
            "exit_pupil_z_mm": float(d.exit_pupil_z_mm),
            "exit_pupil_diameter_mm": float(d.exit_pupil_diameter_mm),
            "film_distance_mm": float(self.film_z_mm - d.length_mm),
            "max_field_deg": float(self.max_field_deg()),
        }

    @classmethod
    def from_record(cls, rec: object, *, where: str) -> TracedLens:
        """The lens of a :meth:`record` (parsed JSON), strictly: exactly its keys, the
        prescription rebuilt and its figures recomputed, each of which must match the record to
        1e-9 (relative; a record edited by hand or of another version is refused).  Raises
        ``ValueError`` of one line starting with ``where`` and naming the field."""
        from .registry import LENS_MODELS

        def keys(obj, names, path):
            if not isinstance(obj, dict):
                raise ValueError(f"{where}{path}: expected a JSON object")
            for k in obj:
                if k not in names:
                    raise ValueError(f"{where}{path}.{k}: unknown key; keys are {', '.join(names)}")
            for k in names:
                if k not in obj:
                    raise ValueError(f"{where}{path}.{k}: missing")
            return obj

        rec = keys(rec, cls._RECORD_KEYS, "")
        pr = keys(rec["prescription"], cls._PRESCRIPTION_KEYS, ".prescription")
        st = keys(rec["settings"], cls._SETTING_KEYS, ".settings")
        try:
            rows = {k: np.array(pr[k], np.float64) for k in cls._PRESCRIPTION_KEYS[:-1]}
            n = len(rows["radius_mm"])
            if (
                n == 0
                or any(v.shape != (n,) for v in rows.values())
                or not all(np.isfinite(v).all() for v in rows.values())
            ):
                raise ValueError
            stop = pr["stop_index"]
            if isinstance(stop, bool) or not isinstance(stop, int) or not 0 <= stop < n:
                raise ValueError
            design = Design(**rows, stop_index=stop, source=str(rec["source"]), name=str(rec["design"]))
            offset = tuple(float(v) for v in st["sensor_offset_mm"])
            if len(offset) != 2:
                raise ValueError
            lens = cls(
                design=design,
                film_z_mm=design.length_mm + float(rec["film_distance_mm"]),
                sensor_offset_mm=offset,
                focus_distance_m=float(st["focus_distance_m"]),
                f_number=float(st["f_number"] or 0.0),
                nominal_model=str(st["nominal_model"]),
                focal_mm_setting=float(st["focal_mm"] or 0.0),
            )
        except (TypeError, ValueError):
            raise ValueError(
                f"{where}.prescription: not a lens (equal-length lists of finite numbers, a stop "
                f"index among them; settings numbers); write it with facadebench render"
            ) from None
        if lens.nominal_model not in LENS_MODELS or not LENS_MODELS[lens.nominal_model].adjustable:
            raise ValueError(
                f"{where}.settings.nominal_model: {lens.nominal_model!r} is not an adjustable lens model"
            )
        again = lens.record()
        for k in cls._RECORD_KEYS[4:]:
            v = rec[k]
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not np.isclose(v, again[k], rtol=1e-9, atol=1e-12)
            ):
                raise ValueError(
                    f"{where}.{k}: {v!r} is not the prescription's {again[k]!r}; the record was edited "
                    f"or written by another version: render the image set again"
                )
        return lens

    @property
    def coverage_mm(self) -> float:
        """The largest film radius (mm from the optical axis) a chief ray reaches: the radius of
        the image circle the lens covers."""
        theta, h = self._height_table
        return float(np.max(h[np.isfinite(h)]))

    def fold_over(self, *, sensor: Sensor, grid: tuple[int, int] = (61, 41)) -> str | None:
        """None when the lens covers ``sensor`` (every pixel has a chief ray and the chief ray's
        film height grows with the field angle out to the farthest corner), else one sentence
        saying what does not."""
        theta, h = self._height_table
        ok = np.isfinite(h)
        corners = sensor.photo_from_pixel(sensor.corner_pixels()) - np.asarray(self.sensor_offset_mm)
        need = float(np.max(np.hypot(corners[:, 0], corners[:, 1])))
        h_max = self.coverage_mm
        if need > h_max:
            return (
                f"traced lens {self.design.name}: the {sensor.width_px} x {sensor.height_px} px sensor's "
                f"farthest corner lies {need:.4g} mm from the optical axis, beyond the lens's coverage "
                f"({h_max:.4g} mm, {self.max_field_deg():.3g} deg half field); use a longer focal_mm or a "
                f"smaller sensor"
            )
        upto = ok & (np.concatenate([[0.0], h[:-1]]) <= need)
        if np.any(np.diff(h[upto]) <= 0):
            return (
                f"traced lens {self.design.name}: the chief ray's film height turns back before the "
                f"sensor's corner ({need:.4g} mm): two fields on one pixel; use a smaller sensor"
            )
        return None

    # ---- points at a finite distance -------------------------------------------------------

    def _meridional(self, p_cam_m: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera-frame points (n, 3) m -> ``(rho_mm, z_mm, v)``: the lens-frame meridional
        coordinates of :meth:`Design.point_chief_ray` and the unit lateral direction (n, 2) of
        each point from the axis (x right, y up; (1, 0) on the axis)."""
        p = np.asarray(p_cam_m, np.float64).reshape(-1, 3) * 1000.0
        rho = np.hypot(p[:, 0], p[:, 1])
        on_axis = rho == 0
        v = np.where(on_axis[:, None], [1.0, 0.0], p[:, :2] / np.where(on_axis, 1.0, rho)[:, None])
        return rho, p[:, 2] + self.design.entrance_pupil_z_mm, v

    def _pixels(self, h_mm: np.ndarray, v: np.ndarray, sensor: Sensor) -> PointPixels:
        # the film point is -h v (the point's rays cross the axis); the photo frame mirrors it
        covered = np.isfinite(h_mm)
        px = h_mm * v[:, 0] + self.sensor_offset_mm[0]
        py = h_mm * v[:, 1] + self.sensor_offset_mm[1]
        col, row = sensor.pixel_from_photo_xy(px, py)
        return PointPixels(pixel_px=np.stack([col, row], -1), covered=covered)

    def chief_ray_point(self, p_cam_m: ArrayLike, *, sensor: Sensor) -> PointPixels:
        """Camera-frame points (n, 3) m at a finite distance -> the pixel where each one's chief
        ray (from the point through the stop centre) meets the film."""
        rho, z, v = self._meridional(p_cam_m)
        ray = self.design.point_chief_ray(rho, z, film_z_mm=self.film_z_mm)
        return self._pixels(ray.height_mm, v, sensor)

    def point_images(
        self,
        p_cam_m: ArrayLike,
        *,
        sensor: Sensor,
        n_radius: int = POINT_RADIUS_NODES,
        n_azimuth: int = POINT_AZIMUTH_NODES,
    ) -> tuple[PointPixels, PointPixels]:
        """Camera-frame points (n, 3) m -> ``(energy centroid, chief ray point)`` pixels of each
        point's image (:meth:`energy_centroid`, :meth:`chief_ray_point`, one trace for both)."""
        rho, z, v = self._meridional(p_cam_m)
        centroid, chief = np.empty(len(rho)), np.empty(len(rho))
        for k in range(0, len(rho), _POINT_CHUNK):  # bounded memory: (chunk, azimuths, radii) rays
            sl = slice(k, k + _POINT_CHUNK)
            im = self.design.point_image(
                rho[sl], z[sl], film_z_mm=self.film_z_mm, n_radius=n_radius, n_azimuth=n_azimuth
            )
            centroid[sl], chief[sl] = im.centroid_mm, im.chief.height_mm
        return self._pixels(centroid, v, sensor), self._pixels(chief, v, sensor)

    def energy_centroid(
        self,
        p_cam_m: ArrayLike,
        *,
        sensor: Sensor,
        n_radius: int = POINT_RADIUS_NODES,
        n_azimuth: int = POINT_AZIMUTH_NODES,
    ) -> PointPixels:
        """Camera-frame points (n, 3) m at a finite distance -> the energy centroid (pixels) of
        each one's image on the film: every ray from the point through the real entrance pupil
        that passes the lens, weighted by the solid angle it carries (docs/lenses.md, "The image
        of a point"; the quadrature orders as :meth:`Design.point_image`)."""
        return self.point_images(p_cam_m, sensor=sensor, n_radius=n_radius, n_azimuth=n_azimuth)[0]

    def entrance_pupil_shift_mm(self, field_deg: ArrayLike) -> np.ndarray:
        """The real entrance pupil's axial position at the field angles ``field_deg`` (...) deg:
        where the chief ray of an object at infinity at that field (through the stop centre)
        crosses the optical axis in object space, mm along the camera frame's z from the
        projection centre (the paraxial entrance pupil; > 0 toward the film, < 0 toward the
        object).  A central lens would have 0 at every field (pupil aberration moves it:
        docs/lenses.md, "How central is each design"); NaN at 0 (the limit is the slope there)
        and beyond the lens's coverage."""
        theta = np.radians(np.asarray(field_deg, np.float64))
        ray = self.design.chief_ray_film_height(np.sin(theta), np.cos(theta), film_z_mm=self.film_z_mm)
        with np.errstate(all="ignore"):
            # the ray at height a (the paraxial pupil plane) heading toward +y at θ meets the
            # axis a / tan θ before that plane
            shift = -np.asarray(ray.aim_mm) / np.tan(theta)
        return np.where(np.asarray(ray.alive) & (theta > 0), shift, np.nan)

    def point_shift_px(self, direction: ArrayLike, *, distance_m: float, sensor: Sensor) -> np.ndarray:
        """How far (px) the image of a point differs from the image of its direction: for
        camera-frame directions ``direction`` (n, 3), the point at ``distance_m`` (m) along each
        from the projection centre imaged as the truth files image it (the energy centroid,
        :meth:`energy_centroid`) minus :meth:`project` of the direction, (n, 2) ``(col, row)``;
        NaN beyond the coverage.  0 for a central lens; here pupil aberration (the chief ray),
        coma and vignetting (the centroid) and defocus make it depend on the distance."""
        d = np.asarray(direction, np.float64).reshape(-1, 3)
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        q = self.project(u, sensor=sensor, on_failure="nan")
        return self.energy_centroid(u * float(distance_m), sensor=sensor).pixel_px - q

    # ---- the chief ray of a direction ------------------------------------------------------

    def _film_height(self, sin_theta, cos_theta):
        ray = self.design.chief_ray_film_height(sin_theta, cos_theta, film_z_mm=self.film_z_mm)
        return np.where(ray.alive, ray.height_mm, np.nan)

    @functools.cached_property
    def _height_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(θ rad, film height mm) of the chief ray over the lens's coverage (the starting guess
        of :meth:`unproject_components`)."""
        theta = np.radians(np.linspace(0.0, self.design.max_field_deg(resolution_deg=0.05), 400))
        return theta, self._film_height(np.sin(theta), np.cos(theta))

    def _fail(self, bad, on_failure: str, what: str):
        if np.any(bad) and on_failure == "raise":
            raise LensInverseError(
                f"traced lens {self.design.name}: {what} beyond the lens's coverage "
                f"({self.design.max_field_deg():.3g} deg half field): no chief ray passes there"
            )

    def project_components(
        self,
        x: Components,
        y: Components,
        z: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components]:
        """Camera-frame components (a direction: the object at infinity along it; z < 0) ->
        pixels ``(col, row)`` through the chief ray.  A field beyond the lens's coverage raises
        :class:`~facadebench.camera.LensInverseError` (``on_failure="nan"``: NaN).  numpy only."""
        x, y, z = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (x, y, z)))
        with np.errstate(all="ignore"):
            norm = np.sqrt(x * x + y * y + z * z)
            dx, dy, dz = -x / norm, -y / norm, -z / norm  # the ray from the object toward the lens
            rho = np.hypot(dx, dy)
            on_axis = rho == 0
            ux = np.where(on_axis, 1.0, dx / np.where(on_axis, 1.0, rho))
            uy = np.where(on_axis, 0.0, dy / np.where(on_axis, 1.0, rho))
            finite = np.isfinite(rho) & (dz > 0)
            h = self._film_height(np.where(finite, rho, 0.0), np.where(finite, dz, 1.0))
            h = np.where(finite, h, np.nan)
        self._fail(finite & ~np.isfinite(h), on_failure, "a direction")
        # the film (lens frame) is mirrored through the axis in the photo frame
        px = -(ux * h) + self.sensor_offset_mm[0]
        py = -(uy * h) + self.sensor_offset_mm[1]
        return sensor.pixel_from_photo_xy(px, py)

    def unproject_components(
        self,
        col: Components,
        row: Components,
        *,
        sensor: Sensor,
        iterations: int | None = None,
        on_failure: str = "raise",
    ) -> tuple[Components, Components, Components]:
        """Pixel components -> the chief ray's object-space direction ``(dx, dy, dz)``, dz = −1
        (camera frame, toward the object): a secant iteration on the field angle θ whose chief
        ray lands at the pixel's film radius, started from a table of the chief ray.  A pixel
        beyond the lens's coverage raises :class:`~facadebench.camera.LensInverseError`
        (``on_failure="nan"``: NaN).  numpy only."""
        col, row = np.broadcast_arrays(np.asarray(col, np.float64), np.asarray(row, np.float64))
        px, py = sensor.photo_xy_from_pixel(col, row)
        fx, fy = -(px - self.sensor_offset_mm[0]), -(py - self.sensor_offset_mm[1])  # film, lens frame
        r = np.hypot(fx, fy)
        theta_tab, h_tab = self._height_table
        ok_tab = np.isfinite(h_tab)
        h_max = float(np.max(h_tab[ok_tab]))
        with np.errstate(all="ignore"):
            inside = np.isfinite(r) & (r <= h_max)
            t0 = np.interp(np.where(inside, r, 0.0), h_tab[ok_tab], theta_tab[ok_tab])
            f0 = self._film_height(np.sin(t0), np.cos(t0)) - r
            t1 = t0 + 1e-6
            for _ in range(40):
                f1 = self._film_height(np.sin(t1), np.cos(t1)) - r
                den = f1 - f0
                flat = (den == 0) | ~np.isfinite(den)
                step = np.where(flat, 0.0, f1 * (t1 - t0) / np.where(flat, 1.0, den))
                t0, f0 = t1, f1
                t1 = t1 - step
                if np.all(np.abs(step[inside]) < 1e-15):
                    break
            h = self._film_height(np.sin(t1), np.cos(t1))
            good = inside & (np.abs(h - r) < 1e-9)
        self._fail(np.isfinite(r) & ~good, on_failure, "a pixel")
        tan_t = np.where(good, np.tan(t1), np.nan)
        on_axis = r == 0
        ux = np.where(on_axis, 0.0, fx / np.where(on_axis, 1.0, r))
        uy = np.where(on_axis, 0.0, fy / np.where(on_axis, 1.0, r))
        # the forward ray travels (ux sin, uy sin, cos) in the lens frame; toward the object is
        # the reverse, scaled to dz = -1
        return -ux * tan_t, -uy * tan_t, -1.0 + 0.0 * tan_t

    def pinhole_components(
        self, x: Components, y: Components, z: Components, *, sensor: Sensor
    ) -> tuple[Components, Components]:
        """The paraxial camera: the EFL as the principal distance, the same principal point."""
        c = self.design.efl_mm
        return sensor.pixel_from_photo_xy(
            c * x / -z + self.sensor_offset_mm[0], c * y / -z + self.sensor_offset_mm[1]
        )

    def residual_jacobians(
        self, pixel_measured: ArrayLike, p_cam: ArrayLike, *, sensor: Sensor
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Not an adjustment model: raises ``ValueError``."""
        raise ValueError(
            "the traced lens model is truth only; an adjustment fits a parametric model to it "
            "(nominal_model in [camera.traced])"
        )

    def focal_mm(self, sensor: Sensor) -> float:
        """The design's paraxial effective focal length, mm."""
        return self.design.efl_mm

    def colmap_camera(self, sensor: Sensor) -> ColmapCamera:
        """Not exported: a traced lens is truth only (fit a parametric model first)."""
        raise ValueError("a traced lens has no COLMAP camera; export the fitted nominal model instead")

    def max_field_deg(self) -> float:
        """The half field (deg) the chief ray passes."""
        return self.design.max_field_deg()

    def __repr__(self) -> str:
        return (
            f"TracedLens(design={self.design.name!r}, efl_mm={self.design.efl_mm:.4f}, "
            f"film_z_mm={self.film_z_mm:.4f}, sensor_offset_mm={self.sensor_offset_mm})"
        )
