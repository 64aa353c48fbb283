"""Benchmark families: one image set per combination of parameter values over a base scene.

A family file (TOML, read strictly: docs/formats.md, "Family files") names a base scene and,
in ``[vary]``, a list of values per axis: ``slope_deg``, ``lens`` (names of ``[lenses.NAME]``
tables, partial ``[camera]`` tables that replace the base lens), ``lens_design`` (shipped or
CSV traced designs), ``f_number``, ``focus_distance_m``, ``network`` (names of
``[networks.NAME]`` station lists), ``effects`` (names of ``[effects.NAME]`` partial scenes,
merged into the scene), ``seed`` (sampler) and ``noise_seed`` (sensor). The family is the
Cartesian product of the axes, in that order; set ``k`` (from 1) is ``NAME-k`` (zero-padded).
Every set's scene is built and checked (the scene loader's one-line errors, naming the set)
before anything is rendered.

:func:`render_family` renders every set into ``DIR/<set>/`` (:func:`render_image_set`, one set
after another, ``DIR/index.csv`` written after each (:mod:`facadebench.formats.family_index`);
on an executor :func:`render_image_sets`: every station image of every set one task, all at
once, the index after them). A rerun skips a set whose index row has the same
settings and whose ``manifest.json`` has the hash recorded and verifies (every file it
lists); any other set is rendered (resuming its images) or refused when its folder holds
other settings.
"""

from __future__ import annotations

import copy
import itertools
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from facadebench.formats import FormatError
from facadebench.formats.family_index import FAMILY_INDEX, read_family_index, write_family_index
from facadebench.formats.manifest import check_files, read_manifest
from facadebench.formats.table import format_repr
from facadebench.scenes.io import sha256_file
from facadebench.scenes.loader import SceneError, Table
from facadebench.scenes.scene import Scene, load_scene, parse_scene, scene_to_dict

if TYPE_CHECKING:
    from facadebench.study.executor import Executor

__all__ = ["AXES", "FamilySet", "Family", "FamilyResult", "load_family", "render_family"]

#: the axes of ``[vary]``, in the order of the product
AXES = (
    "slope_deg",
    "lens",
    "lens_design",
    "f_number",
    "focus_distance_m",
    "network",
    "effects",
    "seed",
    "noise_seed",
)
_NAMED = {"lens": "lenses", "network": "networks", "effects": "effects"}  # axis -> its tables
_INTEGER = ("seed", "noise_seed")
#: the lens model of a ``lens_design`` value (a real lens design, traced: docs/lenses.md)
DESIGN_MODEL = "traced"
#: the value of a named axis that leaves the base scene as it is
BASE = "base"


@dataclass(frozen=True)
class FamilySet:
    """One image set of a family: its name (folder), its axis values, its scene."""

    name: str
    settings: dict[str, Any]
    scene: Scene


@dataclass(frozen=True)
class Family:
    """A loaded family file: the axes given in ``[vary]`` (in :data:`AXES` order), every set,
    and the render options shared by all sets."""

    name: str
    file: str
    axes: tuple[str, ...]
    sets: tuple[FamilySet, ...]
    resolution_scale: float = 1.0
    spp: int | None = None
    stations: tuple[str, ...] | None = None
    variant: str | None = None


@dataclass(frozen=True)
class FamilyResult:
    folder: Path
    rendered: tuple[str, ...]  # sets rendered (or resumed) in this run
    skipped: tuple[str, ...]  # sets whose manifest verified: not touched
    index: Path


def _strings(t: Table, key: str) -> tuple[str, ...]:
    v = t.raw(key)
    if not isinstance(v, list) or not v or not all(isinstance(e, str) for e in v):
        raise t.error(key, f"must be a non-empty array of strings, got {v!r}")
    return tuple(v)


def _values(t: Table, axis: str) -> tuple:
    if axis in _NAMED or axis == "lens_design":
        vals: tuple = _strings(t, axis)
    elif axis in _INTEGER:
        vals = t.integers(axis)
        if any(v < 0 for v in vals):
            raise t.error(axis, "seeds must be >= 0")
    else:
        vals = t.numbers(axis)
    if not vals:
        raise t.error(axis, "must hold at least one value")
    if len(set(vals)) != len(vals):
        raise t.error(axis, "a value appears twice (two sets would be the same)")
    return vals


def _merge(dst: dict, src: dict) -> None:
    """Merge the partial TOML document ``src`` into ``dst`` (tables recursively)."""
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], v)
        else:
            dst[k] = copy.deepcopy(v)


def _own_table(model: object) -> str | None:
    """The table a lens model is described by (a traced design: ``traced``), else None."""
    from facadebench.camera import LENS_MODELS

    return LENS_MODELS[model].scene_table if model in LENS_MODELS else None


def _set_lens(d: dict, camera: dict) -> None:
    cam = d["camera"]
    for k in ("lens", "params", _own_table(cam.get("lens"))):
        cam.pop(k, None)
    if _own_table(camera.get("lens")):  # a lens design has its own stop and focus
        cam["f_number"], cam["focus_distance_m"] = 0.0, 0.0
    _merge(cam, camera)


def _apply(d: dict, axis: str, value: Any, tables: dict[str, dict]) -> None:
    """Apply one axis value to the scene document ``d`` (module docstring)."""
    cam = d["camera"]
    if axis == "slope_deg":
        d["slope"]["slope_deg"] = value
    elif axis == "lens" and value != BASE:
        _set_lens(d, tables["lenses"][value])
    elif axis == "lens_design":  # scaled to the base camera's focal length: the same field of view
        _set_lens(
            d, {"lens": DESIGN_MODEL, DESIGN_MODEL: {"design": value, "focal_mm": cam["nominal_focal_mm"]}}
        )
    elif axis in ("f_number", "focus_distance_m"):
        own = _own_table(cam.get("lens"))
        (cam.setdefault(own, {}) if own else cam)[axis] = value
    elif axis == "network" and value != BASE:
        d["stations"] = copy.deepcopy(tables["networks"][value])
    elif axis == "effects" and value != BASE:
        _merge(d, tables["effects"][value])
    elif axis == "seed":
        d["render"]["seed"] = value
    elif axis == "noise_seed":
        d["render"]["noise_seed"] = value


def _named_tables(top: Table) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for key in ("lenses", "networks", "effects"):
        t = top.table(key, {})
        out[key] = {}
        for name in t.keys():
            raw = t.raw(name)
            if name == BASE:
                raise t.error(name, f"{BASE!r} names the base scene's own; choose another name")
            if not isinstance(raw, dict):
                raise t.error(name, f"must be a table, got {raw!r}")
            if key == "networks":
                sub = t.table(name)
                st = sub.raw("stations")
                if not isinstance(st, list) or not st or not all(isinstance(e, dict) for e in st):
                    raise sub.error("stations", "must be a non-empty array of station tables ([[...]])")
                sub.done()
                raw = st
            out[key][name] = raw
        t.done()
    return out


def load_family(path: str | os.PathLike) -> Family:
    """Read a family file and build every set's scene (module docstring). Raises SceneError
    (one line: file, field, what is wrong and the fix)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SceneError(str(p), "", "no such file") from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise SceneError(str(p), "", "not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(str(p), "", f"not valid TOML: {e}") from None
    top = Table(data, file=str(p), path="")
    fam = top.table("family")
    name = fam.string("name")
    if not name or not all(c.isalnum() or c in "-_." for c in name):
        raise fam.error("name", f"{name!r}: use letters, digits, '-', '_' or '.' (it names folders)")
    base = fam.string("base")
    scale = fam.number("scale", 1.0, min=0, min_open=True)
    spp = fam.integer("spp", min=1) if fam.has("spp") else None
    stations = tuple(_strings(fam, "stations")) if fam.has("stations") else None
    variant = fam.string("variant", "") or None
    fam.done()
    base_path = p.parent / base if (base.endswith(".toml") or "/" in base) else base
    try:
        base_scene = load_scene(str(base_path) if isinstance(base_path, Path) else base_path)
    except SceneError as e:
        raise SceneError(str(p), "family.base", str(e)) from None
    vary = top.table("vary")
    axes = tuple(a for a in AXES if vary.has(a))
    values = {a: _values(vary, a) for a in axes}
    vary.done()
    if not axes:
        raise SceneError(str(p), "vary", f"no axis; give one or more of {', '.join(AXES)}")
    if "lens" in axes and "lens_design" in axes:
        raise vary.error("lens_design", "give lens or lens_design, not both (a [lenses.NAME] may be traced)")
    tables = _named_tables(top)
    top.done()
    for axis, key in _NAMED.items():
        for v in values.get(axis, ()):
            if v != BASE and v not in tables[key]:
                known = ", ".join([BASE, *sorted(tables[key])])
                raise vary.error(axis, f"unknown {axis} {v!r}; add [{key}.{v}] or use one of {known}")
    combos = list(itertools.product(*(values[a] for a in axes)))
    width = len(str(len(combos)))
    base_doc = scene_to_dict(base_scene)
    sets = []
    for k, combo in enumerate(combos, start=1):
        set_name = f"{name}-{k:0{width}d}"
        settings = dict(zip(axes, combo))
        d = copy.deepcopy(base_doc)
        for axis, v in settings.items():
            _apply(d, axis, v, tables)
        d["scene"]["name"] = set_name
        label = ", ".join(f"{a}={v}" for a, v in settings.items())
        scene = parse_scene(d, file=f"{p} (set {set_name}: {label})")
        missing = [s for s in stations or () if s not in scene.station_names]
        if missing:
            raise fam.error(
                "stations",
                f"set {set_name} ({label}) has no station {missing[0]!r}; it has "
                f"{', '.join(scene.station_names)}",
            )
        sets.append(FamilySet(name=set_name, settings=settings, scene=scene))
    return Family(
        name=name,
        file=str(p),
        axes=axes,
        sets=tuple(sets),
        resolution_scale=scale,
        spp=spp,
        stations=stations,
        variant=variant,
    )


def _cells(s: FamilySet) -> dict[str, str]:
    return {"set": s.name, **{a: format_repr(v) for a, v in s.settings.items()}}


def _verifies(folder: Path, manifest_sha256: str) -> bool:
    """The set's manifest is the one indexed and every file it lists is as it hashed it."""
    m = folder / "manifest.json"
    if not m.is_file() or sha256_file(m) != manifest_sha256:
        return False
    try:
        return not check_files(folder, read_manifest(m))
    except FormatError:
        return False


def render_family(
    family: Family,
    out_dir: str | os.PathLike,
    *,
    executor: Executor | None = None,
    progress: bool = True,
    say: Callable[[str], None] | None = None,
) -> FamilyResult:
    """Render every set of ``family`` into ``out_dir/<set>/`` and write ``out_dir/index.csv``
    (module docstring). ``executor``: where the station images render (one task each; a Dask
    executor's workers must see ``out_dir``). Raises RenderError for a set that cannot render."""
    from facadebench.render.imageset import render_image_set, render_image_sets

    out = Path(out_dir).absolute()  # a Dask worker runs in another folder
    index = out / FAMILY_INDEX
    old: dict[str, dict] = {}
    if index.is_file():
        try:
            old = {r["set"]: r for r in read_family_index(index)}
        except FormatError:
            old = {}  # unreadable: every set is checked by its render
    rows: dict[str, dict] = {}
    todo, skipped = [], []
    for s in family.sets:
        prev = old.get(s.name)
        cells = _cells(s)
        if (
            prev is not None
            and all(prev.get(a) == cells[a] for a in family.axes)
            and _verifies(out / s.name, prev.get("manifest_sha256", ""))
        ):
            skipped.append(s.name)
        else:
            todo.append(s)
    header = {"set", *family.axes, "manifest_sha256"}

    def write_index(done: list[FamilySet]) -> None:
        for s in done:
            rows[s.name] = {**_cells(s), "manifest_sha256": sha256_file(out / s.name / "manifest.json")}
        listed = [rows.get(x.name, old.get(x.name)) for x in family.sets]
        write_family_index(index, family.axes, [r for r in listed if r is not None and header <= r.keys()])

    opts = dict(
        stations=family.stations,
        spp=family.spp,
        resolution_scale=family.resolution_scale,
        variant=family.variant,
    )
    if executor is not None:  # every station image of every set to render: one task each, all at once
        render_image_sets(
            [(s.scene, out / s.name, opts) for s in todo], executor=executor, progress=progress, say=say
        )
        write_index(todo)
    else:
        for s in todo:
            render_image_set(s.scene, out / s.name, progress=progress, say=say, **opts)
            write_index([s])  # after every set: a rerun after a crash skips what is done
    if not todo:
        write_index([])
    return FamilyResult(folder=out, rendered=tuple(s.name for s in todo), skipped=tuple(skipped), index=index)
