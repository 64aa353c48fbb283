"""Camera networks: the forms a ``[[stations]]`` entry may take, read into typed stations.

One entry is one of (docs/formats.md, "[[stations]]"; frames in docs/conventions.md):

* an **arc** station: ``azimuth_deg``, ``distance_m``, ``height_m`` (the paper's design);
* a **look-at** station: ``X0_m = [x, y, z]`` and an optional ``aim`` (default: the slope's
  centre), image x horizontal;
* a **pose**: ``pose = { X0_m = [x, y, z], omega_deg, phi_deg, kappa_deg }``, the rotation
  ``R_wc = R_x(ω) R_y(φ) R_z(κ)`` of :func:`facadebench.scenes.frames.rotation_from_opk`;
* a **generator** (``generator = "strip" | "grid" | "ring"``) that stands several look-at
  stations named ``NAME1``, ``NAME2``, … (zero-padded to the count's width).

Every form takes ``roll_deg`` (about the viewing direction, after the rest of the rotation)
and ``camera`` (the body it uses, see :class:`facadebench.scenes.scene.Scene`). Each entry is
read strictly: an unknown key, a mix of forms or a station behind the slope is one line naming
file, field and fix (:class:`~facadebench.scenes.loader.SceneError`). A generated station is
written back to ``scene.toml`` as the look-at station it is, so a scene file round-trips.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import TYPE_CHECKING

import numpy as np

from .loader import Table

if TYPE_CHECKING:  # scene.py imports this module from its station parser
    from .scene import Slope, Station

__all__ = ["GENERATORS", "VIEWS", "parse_station_entry", "station_to_dict"]

#: the station generators of a ``[[stations]]`` entry
GENERATORS = ("strip", "grid", "ring")
#: where generated stations look: perpendicular to the slope, at the slope's centre, at ``aim``
VIEWS = ("normal", "centre", "aim")
_FORM_KEYS = {"arc": ("azimuth_deg", "distance_m", "height_m"), "look-at": ("X0_m",), "pose": ("pose",)}


def _check_name(t: Table, name: str) -> None:
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise t.error("name", f"{name!r}: use letters, digits, '-', '_' or '.' (it names files)")


def _form(t: Table) -> str:
    """Which form an entry has, refusing a mix of forms with a one-line fix."""
    if t.has("generator"):
        given = [k for k in ("azimuth_deg", "X0_m", "pose") if t.has(k)]
        if given:
            raise t.error(given[0], "a generator entry stands its own stations; remove it or the generator")
        return "generator"
    forms = [f for f, keys in _FORM_KEYS.items() if any(t.has(k) for k in keys)]
    if len(forms) > 1:
        raise t.error(
            _FORM_KEYS[forms[1]][0],
            f"give one form of station: {forms[0]} or {forms[1]}, not both (docs/formats.md)",
        )
    if not forms:  # the arc's fields, reported as missing by the reader
        return "arc"
    return forms[0]


def _common(t: Table, camera_names: Collection[str]) -> dict:
    out: dict = {"roll_deg": t.number("roll_deg", 0.0, min=-180, max=180)}
    cam = t.string("camera", "")
    if cam:
        if cam not in camera_names:
            have = (
                f"the scene's bodies are {', '.join(sorted(camera_names))}"
                if camera_names
                else "the scene has none"
            )
            raise t.error(
                "camera", f"unknown camera {cam!r} (a [cameras.NAME] body; {have}); add [cameras.{cam}]"
            )
        out["camera"] = cam
    return out


def _check_station(t: Table, st, slope, *, field: str, what: str = "") -> None:
    """A camera behind (or inside) the slope plane cannot see its face; a vertical look-at
    direction leaves the image x axis undefined."""
    if float(np.dot(st.position, slope.normal)) <= 0.0:
        raise t.error(
            field,
            f"{what}the station stands behind or inside the slope; move it in front "
            "(larger distance, lower height or other azimuth)",
        )
    if st.opk_deg is None:
        aim = np.asarray(st.aim) if st.aim is not None else slope.centre
        if np.linalg.norm(np.cross(aim - st.position, [0.0, 1.0, 0.0])) < 1e-9:
            raise t.error(
                "aim" if st.aim is not None else field,
                f"{what}the view direction is vertical; the image x axis is undefined",
            )


def _aim_for(t: Table, view: str, X0: np.ndarray, slope) -> tuple[float, float, float] | None:
    if view == "normal":  # parallel optical axes, perpendicular to the slope's face
        return tuple(float(v) for v in X0 - slope.normal)
    if view == "centre":
        return None
    return t.numbers("aim", length=3)


def _generate(t: Table, slope, station_cls, common: dict) -> list:
    """The stations of a generator entry (look-at stations, module docstring)."""
    kind = t.string("generator", choices=GENERATORS)
    prefix = t.string("name")
    _check_name(t, prefix)
    positions: list[tuple[float, float, float]] = []
    if kind == "strip":  # a line parallel to AB, at a horizontal distance in front of it
        distance = t.number("distance_m", min=0, min_open=True)
        height = t.number("height_m")
        x_from, x_to = t.number("x_from_m"), t.number("x_to_m")
        count = t.integer("count", min=1)
        xs = np.linspace(x_from, x_to, count) if count > 1 else np.array([0.5 * (x_from + x_to)])
        positions = [(float(x), height, distance) for x in xs]
        default_view = "normal"
    elif kind == "grid":  # heights x offsets along AB, at a horizontal distance in front of it
        distance = t.number("distance_m", min=0, min_open=True)
        heights = t.numbers("heights_m")
        offsets = t.numbers("offsets_m")
        for key, v in (("heights_m", heights), ("offsets_m", offsets)):
            if not v:
                raise t.error(key, "must hold at least one number")
        positions = [(x, h, distance) for h in heights for x in offsets]
        default_view = "normal"
    else:  # ring: about the vertical through centre_m, at several heights
        cx, cz = t.numbers("centre_m", [0.0, 0.0], length=2)
        radius = t.number("radius_m", min=0, min_open=True)
        heights = t.numbers("heights_m")
        if not heights:
            raise t.error("heights_m", "must hold at least one number")
        a_from = t.number("azimuth_from_deg", min=-360, max=360)
        a_to = t.number("azimuth_to_deg", min=-360, max=360)
        count = t.integer("count", min=1)
        az = np.linspace(a_from, a_to, count) if count > 1 else np.array([a_from])
        for h in heights:
            for a in np.radians(az):
                positions.append((cx + radius * math.cos(a), h, cz + radius * math.sin(a)))
        default_view = "centre"
    view = t.string("view", default_view, choices=VIEWS)
    if view != "aim" and t.has("aim"):
        raise t.error("aim", f'is used only with view = "aim" (this generator\'s view is {view!r})')
    width = len(str(len(positions)))
    out = []
    for k, X0 in enumerate(positions, start=1):
        X0_arr = np.asarray(X0, float)
        st = station_cls.at(
            name=f"{prefix}{k:0{width}d}", X0_m=X0, aim=_aim_for(t, view, X0_arr, slope), **common
        )
        _check_station(t, st, slope, field="generator", what=f"{st.name} at {list(X0)}: ")
        out.append(st)
    return out


def parse_station_entry(t: Table, slope: Slope, camera_names: Collection[str] = ()) -> list[Station]:
    """The stations (:class:`facadebench.scenes.scene.Station`) of one ``[[stations]]`` entry:
    one for an arc, look-at or pose station, several for a generator. ``slope``: the scene's
    :class:`~facadebench.scenes.scene.Slope`; ``camera_names``: the camera bodies a station
    may name. Raises SceneError (one line naming file, field and fix)."""
    from .scene import Station

    form = _form(t)
    common = _common(t, camera_names)
    if form == "generator":
        out = _generate(t, slope, Station, common)
        t.done()
        return out
    name = t.string("name")
    _check_name(t, name)
    if form == "arc":
        st = Station(
            name=name,
            azimuth_deg=t.number("azimuth_deg", min=0, max=180),
            distance_m=t.number("distance_m", min=0, min_open=True),
            height_m=t.number("height_m"),
            aim=t.numbers("aim", None, length=3),
            **common,
        )
        field = "distance_m"
    elif form == "look-at":
        st = Station.at(
            name=name, X0_m=t.numbers("X0_m", length=3), aim=t.numbers("aim", None, length=3), **common
        )
        field = "X0_m"
    else:
        if t.has("aim"):
            raise t.error("aim", "a pose gives its rotation (omega, phi, kappa); remove aim or the pose")
        p = t.table("pose")
        X0 = p.numbers("X0_m", length=3)
        opk = (
            p.number("omega_deg", min=-360, max=360),
            p.number("phi_deg", min=-90, max=90),
            p.number("kappa_deg", min=-360, max=360),
        )
        p.done()
        st = Station.at(name=name, X0_m=X0, opk_deg=opk, **common)
        field = "pose.X0_m"
    _check_station(t, st, slope, field=field)
    t.done()
    return [st]


def station_to_dict(st: Station) -> dict:
    """The ``[[stations]]`` entry (dict) of one station, in the form it was given (a generated
    station as a look-at one); ``roll_deg`` and ``camera`` only when set, so a scene without
    them writes the file it always wrote."""
    d: dict = {"name": st.name}
    if st.opk_deg is not None:
        om, ph, ka = st.opk_deg
        d["pose"] = {"X0_m": list(st.X0_m), "omega_deg": om, "phi_deg": ph, "kappa_deg": ka}
    elif st.X0_m is not None:
        d["X0_m"] = list(st.X0_m)
    else:
        d.update({"azimuth_deg": st.azimuth_deg, "distance_m": st.distance_m, "height_m": st.height_m})
    if st.aim is not None:
        d["aim"] = list(st.aim)
    if st.roll_deg != 0.0:
        d["roll_deg"] = st.roll_deg
    if st.camera is not None:
        d["camera"] = st.camera
    return d
