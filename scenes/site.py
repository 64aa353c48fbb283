"""The site around the facade (``[site]`` of a scene file): ground, surroundings, sky, sun,
shadow caster, colours and the wall's texture options, and the shadow geometry they imply.

A scene without ``[site]`` is the lab target field of the paper (``Scene.site is None``): a
textured plane under a constant sky. With ``[site]`` the renderer (:mod:`render.site`) adds
a ground reaching the horizon, a second surface behind the wall, the wall's body
(thickness, top edge and ends), a parapet or an overhang that casts a shadow onto the upper
part of the face, RGB albedos and, with ``sky = "sunsky"``, Mitsuba's Hosek-Wilkie sun and
sky. Frames and units as in :mod:`scenes.scene` (object space X along AB, Y up, Z toward the
cameras; metres; degrees).

The sun has one place, :class:`~scenes.scene.Lighting`: ``[site.sun]`` (sun angles, or date,
time and the site's latitude) only *computes* its azimuth and elevation (the scene then
refuses them in ``[lighting]``); the irradiance and sky radiance stay in ``[lighting]``.
The date form uses the NOAA solar position algorithm (:func:`solar_position`).
``indirect`` says how the light of the site's other surfaces is rendered (:data:`INDIRECT_MODES`,
:func:`site_indirect`: baked emitters at depth 2, or the path tracer as it stands).

Shadow truth (:func:`target_shadows`) is geometric: a point of the face is in shadow when the
ray from it toward the sun's centre meets the caster box (the face's body lies behind the
face, the ground below the sun, the surroundings behind the wall: none of them can shade the
face from a sun in front of it, which the scene requires).
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .loader import Table

if TYPE_CHECKING:
    from .scene import Scene, Slope

__all__ = [
    "CASTER_KINDS",
    "JOINTS",
    "SHADOW_STATES",
    "INDIRECT_MODES",
    "SKIES",
    "SUNSKY_MODES",
    "Caster",
    "Ground",
    "Site",
    "SiteSun",
    "Surroundings",
    "TargetShadows",
    "WallTexture",
    "caster_box",
    "check_lighting_table",
    "wall_back_m",
    "parse_site",
    "scene_azimuth_deg",
    "shadowed",
    "site_facts",
    "site_indirect",
    "site_to_dict",
    "solar_position",
    "target_shadows",
]

SKIES = ("uniform", "sunsky")
#: how the sunsky is rendered: its sky baked into an environment map and its sun a directional
#: light of the sun's colour, or Mitsuba's sunsky emitter itself (sun disc: penumbrae; slower)
SUNSKY_MODES = ("baked", "emitter")
#: how the light the site's other surfaces reflect onto the wall is rendered (``[site] indirect``):
#: ``"baked"``, their single-bounce radiance baked once per scene into emitters and the path
#: traced to depth 2 (render.site, docs/benchmarks.md), or ``"traced"``, the path tracer at the
#: scene's ``max_depth`` (exact, about twice the render time)
INDIRECT_MODES = ("baked", "traced")
CASTER_KINDS = ("parapet", "overhang")
JOINTS = ("none", "blocks")
#: per-target shadow states of the truth (``truth/targets.csv``, column ``shadow``)
SHADOW_STATES = ("lit", "partly", "shadowed")
#: the printed white and black of the targets (= render.build.DECAL_WHITE / DECAL_BLACK)
TARGET_WHITE = 0.85
TARGET_BLACK = 0.03


@dataclass(frozen=True)
class Ground:
    """The ground at Y = 0 (the foot of the slope), centred on O, reaching the horizon (rendered
    as a square of half-side ``radius_m``)."""

    albedo_rgb: tuple[float, float, float] = (0.22, 0.21, 0.19)
    radius_m: float = 5000.0


@dataclass(frozen=True)
class Surroundings:
    """A second surface: a vertical wall (a building front) facing the cameras, ``distance_m``
    behind the slope's foot (at Z = -distance_m), ``width_m`` wide centred on X = 0,
    ``height_m`` high from the ground."""

    distance_m: float = 25.0
    width_m: float = 60.0
    height_m: float = 6.0
    albedo_rgb: tuple[float, float, float] = (0.45, 0.42, 0.38)


@dataclass(frozen=True)
class Caster:
    """The shadow caster on the wall's top edge: an axis-aligned box spanning the wall's width
    (X), from the back of the wall's body to ``depth_m`` in front of the top edge (Z), from
    ``gap_m`` above the top edge up ``height_m`` (Y).  ``parapet``: on the top edge (gap 0);
    ``overhang``: a slab (a roof or balcony) ``gap_m`` above it."""

    kind: str = "parapet"
    depth_m: float = 0.3
    height_m: float = 0.6
    gap_m: float = 0.0
    albedo_rgb: tuple[float, float, float] | None = None  # None: the wall's albedo


@dataclass(frozen=True)
class SiteSun:
    """Where the sun is: ``azimuth_deg`` / ``elevation_deg`` (the scene frame of
    :class:`~scenes.scene.Lighting`), or a local date and time at a site (``latitude_deg``,
    ``longitude_deg`` east positive, ``utc_offset_h`` of the local time) with the compass
    azimuth ``facing_azimuth_deg`` (deg from north, clockwise) toward which the face looks
    (its horizontal normal, +Z)."""

    azimuth_deg: float | None = None
    elevation_deg: float | None = None
    date: _dt.date | None = None
    time: _dt.time | None = None
    latitude_deg: float = 0.0
    longitude_deg: float = 0.0
    utc_offset_h: float = 0.0
    facing_azimuth_deg: float = 180.0

    @property
    def from_date(self) -> bool:
        return self.date is not None

    def compass(self) -> tuple[float, float]:
        """The sun's compass azimuth (deg from north, clockwise) and elevation (deg): computed
        for a date, or from the scene-frame angles and ``facing_azimuth_deg`` (its default, 180,
        for the angles form, which has no compass)."""
        if self.from_date:
            return solar_position(
                date=self.date,
                time=self.time,
                latitude_deg=self.latitude_deg,
                longitude_deg=self.longitude_deg,
                utc_offset_h=self.utc_offset_h,
            )
        return (self.azimuth_deg - 90.0 + self.facing_azimuth_deg) % 360.0, float(self.elevation_deg)

    def angles(self) -> tuple[float, float]:
        """``(sun_azimuth_deg, sun_elevation_deg)`` in the scene frame (:class:`Lighting`)."""
        if not self.from_date:
            return float(self.azimuth_deg), float(self.elevation_deg)
        a, e = self.compass()
        return scene_azimuth_deg(a, facing_azimuth_deg=self.facing_azimuth_deg), e


@dataclass(frozen=True)
class WallTexture:
    """Texture options of the wall besides the noise texture of ``[slope]``.

    ``joints = "blocks"``: a running bond of blocks ``block_width_m`` x ``block_height_m``
    (along x and up the slope; each course shifted by half a block) with mortar joints
    ``joint_width_m`` wide whose albedo is the wall's times ``1 - joint_darkening``.
    ``weathering`` (0-1): dark run-off streaks below the top edge and grime at the foot, at
    most that fraction darker; seeded by ``weathering_seed``.
    """

    joints: str = "none"
    block_width_m: float = 1.0
    block_height_m: float = 0.5
    joint_width_m: float = 0.02
    joint_darkening: float = 0.4
    weathering: float = 0.0
    weathering_seed: int = 0


@dataclass(frozen=True)
class Site:
    """The ``[site]`` table (module docstring). ``None`` parts are off."""

    sky: str = "uniform"
    turbidity: float = 3.0
    sunsky_mode: str = "baked"
    indirect: str = "baked"
    wall_thickness_m: float = 0.3
    wall_albedo_rgb: tuple[float, float, float] | None = None  # None: the slope's grey albedo
    target_white_rgb: tuple[float, float, float] = (TARGET_WHITE,) * 3
    target_black_rgb: tuple[float, float, float] = (TARGET_BLACK,) * 3
    ground: Ground | None = None
    surroundings: Surroundings | None = None
    caster: Caster | None = None
    sun: SiteSun | None = None
    texture: WallTexture = field(default_factory=WallTexture)

    def wall_rgb(self, slope: Slope) -> tuple[float, float, float]:
        """The wall's mean RGB albedo."""
        return self.wall_albedo_rgb if self.wall_albedo_rgb is not None else (float(slope.albedo),) * 3


# ----------------------------------------------------------------------------- the sun


def _julian_day(t_utc: _dt.datetime) -> float:
    """Julian day of a naive UTC datetime."""
    epoch = _dt.datetime(1970, 1, 1)
    return 2440587.5 + (t_utc - epoch).total_seconds() / 86400.0


def solar_position(
    *, date: _dt.date, time: _dt.time, latitude_deg: float, longitude_deg: float, utc_offset_h: float = 0.0
) -> tuple[float, float]:
    """The sun's compass azimuth (deg from north, clockwise) and elevation (deg above the
    horizon) at a local date and time.

    The NOAA solar calculator's algorithm (after Meeus, *Astronomical Algorithms*: the sun's
    mean longitude and anomaly, equation of centre, apparent longitude, obliquity,
    declination and the equation of time), geometric: no atmospheric refraction.  Accuracy
    about 0.01 deg for years 1800-2100. ``longitude_deg`` east positive; ``utc_offset_h`` the
    local time's offset from UTC (e.g. +1 for CET).
    """
    local = _dt.datetime.combine(date, time)
    t_utc = local - _dt.timedelta(hours=float(utc_offset_h))
    T = (_julian_day(t_utc) - 2451545.0) / 36525.0
    L0 = (280.46646 + T * (36000.76983 + T * 0.0003032)) % 360.0
    M = 357.52911 + T * (35999.05029 - 0.0001537 * T)
    e = 0.016708634 - T * (0.000042037 + 0.0000001267 * T)
    Mr = math.radians(M)
    C = (
        math.sin(Mr) * (1.914602 - T * (0.004817 + 0.000014 * T))
        + math.sin(2 * Mr) * (0.019993 - 0.000101 * T)
        + math.sin(3 * Mr) * 0.000289
    )
    om = math.radians(125.04 - 1934.136 * T)
    lam = math.radians(L0 + C - 0.00569 - 0.00478 * math.sin(om))
    eps0 = 23.0 + (26.0 + (21.448 - T * (46.815 + T * (0.00059 - T * 0.001813))) / 60.0) / 60.0
    eps = math.radians(eps0 + 0.00256 * math.cos(om))
    decl = math.asin(math.sin(eps) * math.sin(lam))
    y = math.tan(eps / 2) ** 2
    L0r = math.radians(L0)
    eot_min = 4.0 * math.degrees(
        y * math.sin(2 * L0r)
        - 2 * e * math.sin(Mr)
        + 4 * e * y * math.sin(Mr) * math.cos(2 * L0r)
        - 0.5 * y * y * math.sin(4 * L0r)
        - 1.25 * e * e * math.sin(2 * Mr)
    )
    minutes = t_utc.hour * 60 + t_utc.minute + (t_utc.second + t_utc.microsecond * 1e-6) / 60
    true_solar_min = (minutes + eot_min + 4.0 * longitude_deg) % 1440.0
    H = math.radians(true_solar_min / 4.0 - 180.0)
    phi = math.radians(latitude_deg)
    sin_el = math.sin(phi) * math.sin(decl) + math.cos(phi) * math.cos(decl) * math.cos(H)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, sin_el))))
    azimuth = (
        math.degrees(math.atan2(math.sin(H), math.cos(H) * math.sin(phi) - math.tan(decl) * math.cos(phi)))
        + 180.0
    ) % 360.0
    return azimuth, elevation


def scene_azimuth_deg(compass_azimuth_deg: float, *, facing_azimuth_deg: float) -> float:
    """A compass azimuth (deg from north, clockwise) -> the scene azimuth (deg, at O from +X
    toward +Z) when +Z looks toward ``facing_azimuth_deg``: ``90 + A - A_facing`` (mod 360)."""
    return (90.0 + compass_azimuth_deg - facing_azimuth_deg) % 360.0


# ----------------------------------------------------------------------------- shadows


def caster_box(scene: Scene) -> tuple[np.ndarray, np.ndarray] | None:
    """The caster's axis-aligned box ``(lo (3,), hi (3,))`` in object coordinates (m), or None."""
    site = scene.site
    if site is None or site.caster is None:
        return None
    c, sl = site.caster, scene.slope
    t = math.radians(sl.slope_deg)
    y_top, z_top = sl.slant_height_m * math.sin(t), -sl.slant_height_m * math.cos(t)
    back = wall_back_m(scene)
    lo = np.array([-0.5 * sl.width_m, y_top + c.gap_m, z_top - back])
    hi = np.array([0.5 * sl.width_m, y_top + c.gap_m + c.height_m, z_top + c.depth_m])
    return lo, hi


def wall_back_m(scene: Scene) -> float:
    """Horizontal depth (m) of the wall's body behind its face: ``wall_thickness_m / sin t``
    (the thickness is measured along the face's normal), at least 5 cm under a caster."""
    site, sl = scene.site, scene.slope
    th = site.wall_thickness_m if site is not None else 0.0
    back = th / math.sin(math.radians(sl.slope_deg))
    return max(back, 0.05) if site is not None and site.caster is not None else back


def shadowed(
    points_m: np.ndarray, sun_direction: np.ndarray, box: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    """Whether the rays from ``points_m`` (..., 3) toward the sun (unit (3,), toward the sun)
    meet the box ``(lo, hi)`` at a positive distance (slab test). Boolean (...)."""
    P = np.asarray(points_m, float)
    d = np.asarray(sun_direction, float)
    lo, hi = box
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(d != 0, 1.0 / np.where(d != 0, d, 1.0), np.inf)
        t1 = (lo - P) * inv
        t2 = (hi - P) * inv
    # a zero direction component: inside the slab for all t or never
    par = d == 0
    inside = (P >= lo) & (P <= hi)
    tmin = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
    tmax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
    t_near, t_far = tmin.max(axis=-1), tmax.min(axis=-1)
    return (t_far >= np.maximum(t_near, 0.0)) & (t_far > 1e-9)


@dataclass(frozen=True)
class TargetShadows:
    """Per target (arrays of length N, the scene's target order): ``state`` one of
    :data:`SHADOW_STATES` for the pattern disc (radius ``ring_outer * r``), ``fraction`` the
    share of that disc in shadow (0-1, on a 41 x 41 grid), ``centre`` whether the dot centre
    is in shadow."""

    state: np.ndarray
    fraction: np.ndarray
    centre: np.ndarray


def target_shadows(scene: Scene) -> TargetShadows:
    """The geometric shadow state of every target (module docstring; the sun's centre, no
    penumbra: exact for the point suns of ``sunsky_mode = "baked"`` and ``sky = "uniform"``; the
    sunsky emitter's disc of 0.53 deg blurs the edge by about 9 mm per metre from the caster)."""
    from .codebook import get_family

    n = len(scene.targets.items)
    box = caster_box(scene)
    if box is None or n == 0 or scene.lighting.sun_irradiance == 0:
        return TargetShadows(state=np.full(n, "lit"), fraction=np.zeros(n), centre=np.zeros(n, bool))
    sun = scene.lighting.sun_direction
    C = scene.target_points()
    R = get_family(scene.targets.family).ring_outer * scene.targets.dot_radius_m
    g = np.linspace(-1.0, 1.0, 41)
    u, v = np.meshgrid(g, g)
    keep = u**2 + v**2 <= 1.0
    u, v = R * u[keep], R * v[keep]
    ex, ey = np.array([1.0, 0.0, 0.0]), scene.slope.up_slope
    P = C[:, None, :] + u[None, :, None] * ex + v[None, :, None] * ey
    frac = shadowed(P, sun, box).mean(axis=1)
    centre = shadowed(C, sun, box)
    state = np.where(frac <= 0.0, "lit", np.where(frac >= 1.0, "shadowed", "partly"))
    return TargetShadows(state=state, fraction=frac, centre=centre)


# ----------------------------------------------------------------------------- parsing


def _rgb(t: Table, key: str, default: Any) -> tuple[float, float, float] | None:
    v = t.numbers(key, default, length=3)
    if v is None:
        return None
    if any(not 0.0 <= c <= 1.0 for c in v):
        raise t.error(key, f"albedos must lie in [0, 1], got {list(v)}")
    return tuple(v)


def _date(t: Table) -> _dt.date:
    """``date``: a TOML local date (``2026-06-21``) or the same as a string."""
    v = t.raw("date")
    if isinstance(v, str):
        try:
            v = _dt.date.fromisoformat(v)
        except ValueError:
            pass
    if not isinstance(v, _dt.date) or isinstance(v, _dt.datetime):
        raise t.error("date", f"must be a local date like 2026-06-21, got {v!r}")
    return v


def _time(t: Table) -> _dt.time:
    """``time``: a TOML local time (``10:30:00``) or the same as a string (``"10:30"``)."""
    v = t.raw("time")
    if isinstance(v, str):
        try:
            v = _dt.time.fromisoformat(v)
        except ValueError:
            pass
    if not isinstance(v, _dt.time) or v.tzinfo is not None:
        raise t.error("time", f"must be a local time like 10:30:00 (in the zone of utc_offset_h), got {v!r}")
    return v


def _parse_sun(t: Table, slope: Slope) -> SiteSun:
    angle_keys = ("azimuth_deg", "elevation_deg")
    date_keys = ("date", "time", "latitude_deg", "longitude_deg", "utc_offset_h", "facing_azimuth_deg")
    given_a = [k for k in angle_keys if t.has(k)]
    given_d = [k for k in date_keys if t.has(k)]
    if given_a and given_d:
        raise t.error(given_d[0], f"give the sun by angles ({', '.join(angle_keys)}) or by date, not both")
    if given_a:
        sun = SiteSun(
            azimuth_deg=t.number("azimuth_deg", min=0, max=360),
            elevation_deg=t.number("elevation_deg", min=0, max=90),
        )
        what = "azimuth_deg"
    else:
        date, time = _date(t), _time(t)
        sun = SiteSun(
            date=date,
            time=time,
            latitude_deg=t.number("latitude_deg", min=-90, max=90),
            longitude_deg=t.number("longitude_deg", 0.0, min=-180, max=180),
            utc_offset_h=t.number("utc_offset_h", 0.0, min=-14, max=14),
            facing_azimuth_deg=t.number("facing_azimuth_deg", 180.0, min=0, max=360),
        )
        what = "time"
        _, el = sun.compass()
        if el <= 0.0:
            raise t.error(
                "time", f"the sun is below the horizon then (elevation {el:.1f} deg); pick a daytime"
            )
    t.done()
    az, el = sun.angles()
    a, e = math.radians(az), math.radians(el)
    d = np.array([math.cos(e) * math.cos(a), math.sin(e), math.cos(e) * math.sin(a)])
    if float(np.dot(d, slope.normal)) <= 0.05:
        raise t.error(
            what,
            f"the sun (scene azimuth {az:.1f} deg, elevation {el:.1f} deg) is behind or grazing the "
            "slope's face; the whole face would lie in shadow (change the time or facing_azimuth_deg)",
        )
    return sun


def parse_site(t: Table, slope: Slope) -> Site:
    """Read a ``[site]`` table (docs/formats.md); unknown keys refused, one-line SceneErrors."""
    sky = t.string("sky", "uniform", choices=SKIES)
    turbidity = t.number("turbidity", 3.0, min=1, max=10)
    sunsky_mode = t.string("sunsky_mode", "baked", choices=SUNSKY_MODES)
    for key in ("turbidity", "sunsky_mode"):
        if sky != "sunsky" and t.has(key):
            raise t.error(key, f'only the sunsky has a {key}; set sky = "sunsky" or remove it')
    point_sun = sky != "sunsky" or sunsky_mode == "baked"
    indirect = t.string("indirect", "baked" if point_sun else "traced", choices=INDIRECT_MODES)
    if indirect == "baked" and not point_sun:
        raise t.error(
            "indirect",
            'the baked surfaces need a point sun; with sunsky_mode = "emitter" set indirect = "traced"',
        )
    ground = surroundings = caster = sun = None
    if t.has("ground"):
        g = t.table("ground")
        ground = Ground(
            albedo_rgb=_rgb(g, "albedo_rgb", list(Ground.albedo_rgb)),
            radius_m=g.number("radius_m", Ground.radius_m, min=1, max=1e5),
        )
        g.done()
    if t.has("surroundings"):
        s = t.table("surroundings")
        surroundings = Surroundings(
            distance_m=s.number("distance_m", Surroundings.distance_m, min=0, min_open=True),
            width_m=s.number("width_m", Surroundings.width_m, min=0, min_open=True),
            height_m=s.number("height_m", Surroundings.height_m, min=0, min_open=True),
            albedo_rgb=_rgb(s, "albedo_rgb", list(Surroundings.albedo_rgb)),
        )
        s.done()
        back = slope.slant_height_m * math.cos(math.radians(slope.slope_deg))
        if surroundings.distance_m <= back:
            raise s.error(
                "distance_m",
                f"must be > {back:.3g} m: the surface would cut the slope (its top is that far back)",
            )
    thickness = t.number("wall_thickness_m", 0.3, min=0)
    if t.has("caster"):
        c = t.table("caster")
        kind = c.string("kind", choices=CASTER_KINDS)
        gap = c.number("gap_m", 0.0 if kind == "parapet" else 0.8, min=0)
        if kind == "parapet" and gap != 0:
            raise c.error("gap_m", 'a parapet sits on the top edge (gap 0); use kind = "overhang"')
        caster = Caster(
            kind=kind,
            depth_m=c.number("depth_m", 0.3 if kind == "parapet" else 1.0, min=0),
            height_m=c.number("height_m", 0.6 if kind == "parapet" else 0.15, min=0, min_open=True),
            gap_m=gap,
            albedo_rgb=_rgb(c, "albedo_rgb", None),
        )
        c.done()
    if t.has("sun"):
        sun = _parse_sun(t.table("sun"), slope)
    tx = t.table("texture", {})
    texture = WallTexture(
        joints=tx.string("joints", "none", choices=JOINTS),
        block_width_m=tx.number("block_width_m", 1.0, min=0, min_open=True),
        block_height_m=tx.number("block_height_m", 0.5, min=0, min_open=True),
        joint_width_m=tx.number("joint_width_m", 0.02, min=0, min_open=True),
        joint_darkening=tx.number("joint_darkening", 0.4, min=0, max=1),
        weathering=tx.number("weathering", 0.0, min=0, max=1),
        weathering_seed=tx.integer("weathering_seed", 0, min=0),
    )
    if texture.joint_width_m >= min(texture.block_width_m, texture.block_height_m):
        raise tx.error("joint_width_m", "must be smaller than the blocks")
    tx.done()
    site = Site(
        sky=sky,
        turbidity=turbidity,
        sunsky_mode=sunsky_mode,
        indirect=indirect,
        wall_thickness_m=thickness,
        wall_albedo_rgb=_rgb(t, "wall_albedo_rgb", None),
        target_white_rgb=_rgb(t, "target_white_rgb", [TARGET_WHITE] * 3),
        target_black_rgb=_rgb(t, "target_black_rgb", [TARGET_BLACK] * 3),
        ground=ground,
        surroundings=surroundings,
        caster=caster,
        sun=sun,
        texture=texture,
    )
    if min(site.target_white_rgb) <= max(site.target_black_rgb):
        raise t.error("target_white_rgb", "every channel of the white must be brighter than the black's")
    t.done()
    return site


def site_to_dict(site: Site) -> dict:
    """The ``[site]`` TOML table of a Site: ``parse_site`` of it gives it back."""
    d: dict = {"sky": site.sky}
    if site.sky == "sunsky":
        d["turbidity"] = site.turbidity
        d["sunsky_mode"] = site.sunsky_mode
    point_sun = site.sky != "sunsky" or site.sunsky_mode == "baked"
    d["indirect"] = site.indirect if point_sun else "traced"  # as parse_site reads it
    d["wall_thickness_m"] = site.wall_thickness_m
    if site.wall_albedo_rgb is not None:
        d["wall_albedo_rgb"] = list(site.wall_albedo_rgb)
    d["target_white_rgb"] = list(site.target_white_rgb)
    d["target_black_rgb"] = list(site.target_black_rgb)
    if site.ground is not None:
        d["ground"] = {"albedo_rgb": list(site.ground.albedo_rgb), "radius_m": site.ground.radius_m}
    if site.surroundings is not None:
        s = site.surroundings
        d["surroundings"] = {
            "distance_m": s.distance_m,
            "width_m": s.width_m,
            "height_m": s.height_m,
            "albedo_rgb": list(s.albedo_rgb),
        }
    if site.caster is not None:
        c = site.caster
        d["caster"] = {"kind": c.kind, "depth_m": c.depth_m, "height_m": c.height_m, "gap_m": c.gap_m}
        if c.albedo_rgb is not None:
            d["caster"]["albedo_rgb"] = list(c.albedo_rgb)
    if site.sun is not None:
        s = site.sun
        if s.from_date:
            d["sun"] = {
                "date": s.date.isoformat(),  # strings: the settings' JSON fingerprint takes them
                "time": s.time.isoformat(),
                "latitude_deg": s.latitude_deg,
                "longitude_deg": s.longitude_deg,
                "utc_offset_h": s.utc_offset_h,
                "facing_azimuth_deg": s.facing_azimuth_deg,
            }
        else:
            d["sun"] = {"azimuth_deg": s.azimuth_deg, "elevation_deg": s.elevation_deg}
    tx = site.texture
    d["texture"] = {
        "joints": tx.joints,
        "block_width_m": tx.block_width_m,
        "block_height_m": tx.block_height_m,
        "joint_width_m": tx.joint_width_m,
        "joint_darkening": tx.joint_darkening,
        "weathering": tx.weathering,
        "weathering_seed": tx.weathering_seed,
    }
    return d


def check_lighting_table(t: Table, site: Site | None) -> tuple[float, float] | None:
    """The sun angles the site sets for ``[lighting]`` (None: the table's own), refusing a
    ``[lighting]`` that gives them too (one place for the sun)."""
    if site is None or site.sun is None:
        return None
    for key in ("sun_azimuth_deg", "sun_elevation_deg"):
        if t.has(key):
            raise t.error(key, "the sun is set in [site.sun]; remove it here (one place for the sun)")
    return site.sun.angles()


def site_indirect(scene: Scene) -> str:
    """How the scene's site is rendered: ``"baked"`` where ``[site] indirect = "baked"`` and
    ``[render] max_depth = 3`` (what the bake stands in for: the third vertex of a path),
    else ``"traced"`` (the path tracer at the scene's ``max_depth``)."""
    site = scene.site
    if site is None or site.indirect != "baked" or scene.render.max_depth != 3:
        return "traced"
    if site.sky == "sunsky" and site.sunsky_mode != "baked":
        return "traced"  # a sun disc (parse_site refuses "baked" with it)
    return "baked"


def site_facts(scene: Scene) -> dict[str, Any]:
    """What the manifest records of the site (``truth.site``): the sun's position (scene frame
    and, where the site has a compass, compass azimuth), the caster box, the sky."""
    site = scene.site
    lt = scene.lighting
    out: dict[str, Any] = {
        "sky": site.sky,
        "indirect": site_indirect(scene),
        "sun_azimuth_deg": float(lt.sun_azimuth_deg),
        "sun_elevation_deg": float(lt.sun_elevation_deg),
        "sun_direction": [float(c) for c in lt.sun_direction],
    }
    if site.sun is not None:
        out["sun_from"] = "date" if site.sun.from_date else "angles"
        if site.sun.from_date:  # only a date has a compass (facing_azimuth_deg)
            out["sun_compass_azimuth_deg"] = float(site.sun.compass()[0])
            out["sun_algorithm"] = "NOAA solar position (after Meeus), geometric (no refraction)"
    box = caster_box(scene)
    if box is not None:
        out["caster_box_m"] = {"lo": [float(v) for v in box[0]], "hi": [float(v) for v in box[1]]}
    states = target_shadows(scene).state
    out["target_shadow_counts"] = {k: int((states == k).sum()) for k in SHADOW_STATES}
    return out
