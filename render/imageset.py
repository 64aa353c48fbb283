"""Render a scene into an image set folder (docs/formats.md, "Image sets").

The folder holds ``images/<station>.png`` (16-bit grey by default; ``.jpg`` for JPEG output,
``[camera.imaging]``), an 8-bit preview ``previews/<station>.jpg`` of each, the resolved ``scene.toml``, the
exact truth (``truth/``), the surveyor's control coordinates (``survey/``), the nominal camera
(``camera_nominal.json``), the truth as a COLMAP text model (``colmap/``), what other tools
read (``export/``: OpenCV and Metashape cameras, Metashape markers, a PLY of the targets) and
``manifest.json`` (versions, variant, seeds, settings, a hash of every file).

Every file is written atomically, ``manifest.json`` and ``settings.json`` by
:mod:`facadebench.formats.manifest`. ``settings.json`` is written first: a rerun with the
same settings skips the images already there, but only those whose SHA-256 is the one
recorded when they were written (the render log ``.images.json``, else the manifest): an
edited or truncated image is rendered again (``ImageSetResult.replaced``, and one line to
``say``). A rerun with other settings is refused, so two renders never mix in one folder,
unless the folder holds no image yet (a render that failed before its first image); where only
the scene's fingerprint differs, the set's ``scene.toml`` (read by this version: a key an older
version did not write takes its documented default) is compared key by key, so a set of an
older version resumes and a refusal names each key with both values.  The
settings are two fingerprints: of what the images depend on (the scene without its control
cases and survey seed, the variant, the version) and of the survey (control cases, survey
seed); a rerun that changes only the survey keeps the images and writes the survey files,
``scene.toml``, the truth and the manifest again (``ImageSetResult.survey_updated``).  The
resolved scene holds the sample count the sampler uses (multijitter rounds 32 up to 35).
Station lists that could not be read back (a name twice, a name starting with ``.``) are
refused before rendering. ``manifest.json`` is written last: a folder without it is
unfinished.

Each station image is one :class:`StationTask` (:func:`render_station_image` renders it with
the station's camera body and writes its PNG): here, one after another, or on an executor
(``render_image_set(executor=...)``, e.g. a Dask cluster), with the same bits.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import platform
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

from facadebench.formats import FormatError
from facadebench.formats.manifest import (
    RENDER_LOG,
    ImageRecord,
    Manifest,
    Settings,
    hash_files,
    read_manifest,
    read_render_log,
    read_settings,
    write_manifest,
    write_render_log,
    write_settings,
)
from facadebench.scenes.io import atomic_write_bytes, atomic_write_text, os_error_message, sha256_file
from facadebench.scenes.scene import Scene, scene_to_dict, scene_to_toml
from facadebench.scenes.truth import image_points

from . import imaging
from .mitsuba_log import MitsubaLog, mitsuba_warning_line
from .truth_files import write_truth

if TYPE_CHECKING:
    from facadebench.study.executor import Executor

__all__ = [
    "RenderError",
    "ImageSetResult",
    "StationTask",
    "resolve_scene",
    "render_image_set",
    "render_image_sets",
    "render_station_image",
    "noise_seed",
    "image_relpath",
    "scene_differences",
]


class RenderError(RuntimeError):
    """An expected failure of the render stage; ``str(e)`` is one line naming the cause."""


@dataclass(frozen=True)
class ImageSetResult:
    folder: Path
    stations: tuple[str, ...]
    rendered: tuple[str, ...]  # rendered in this run
    skipped: tuple[str, ...]  # already there from an earlier run with the same settings
    survey_updated: bool
    variant: str
    seconds: dict  # per station: render_s, load_s, write_s
    manifest: dict
    replaced: tuple[str, ...] = ()  # found changed (edited, truncated) and rendered again


def resolve_scene(
    scene: Scene,
    *,
    stations: Sequence[str] | None = None,
    spp: int | None = None,
    seed: int | None = None,
    resolution_scale: float = 1.0,
) -> Scene:
    """The scene as rendered: only the chosen stations, every camera body at the resolution
    scale, spp and seed overrides applied. This is what ``scene.toml`` of the image set holds."""
    if stations:
        missing = [s for s in stations if s not in scene.station_names]
        if missing:
            raise RenderError(
                f"{scene.source or scene.name}: stations: unknown station "
                f"{missing[0]!r}; the scene has {', '.join(scene.station_names)}"
            )
        sts = tuple(scene.station(s) for s in stations)
    else:
        sts = scene.stations
    render = scene.render
    if spp is not None:
        render = dataclasses.replace(render, spp=int(spp))
    if seed is not None:
        render = dataclasses.replace(render, seed=int(seed))
    if render.spp < 1:
        raise RenderError("spp: must be >= 1")
    if not (math.isfinite(resolution_scale) and resolution_scale > 0):
        raise RenderError(f"resolution scale: must be a finite number > 0, got {resolution_scale}")
    k = float(resolution_scale)
    return scene.replace(
        stations=sts,
        render=render,
        camera=scene.camera.scaled(k),
        other_cameras=tuple((n, c.scaled(k)) for n, c in scene.other_cameras),
    )


def noise_seed(scene: Scene, station: str) -> int:
    """Sensor-noise seed of one image: ``render.noise_seed`` mixed with the station's name."""
    return int(zlib.crc32(f"noise:{scene.render.noise_seed}:{station}".encode()) & 0x7FFFFFFF)


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("facadebench", "mitsuba", "drjit", "numpy", "scipy", "opencv-contrib-python-headless"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _check_views(scene: Scene) -> dict:
    counts = {}
    for st in scene.stations:
        ip = image_points(scene, st)
        n = int(ip.visible.sum())
        if n == 0:
            raise RenderError(
                f"{scene.source or scene.name}: stations: station {st.name!r} sees no "
                "target (all behind the camera, facing away or outside the image); "
                "change its azimuth, distance, height or aim"
            )
        counts[st.name] = n
    return counts


#: The settings that decide the images; ``survey_sha256`` decides only the survey files.
RENDER_SETTINGS = Settings.RENDER_FIELDS


def _sha256_json(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _split_survey(d: dict) -> tuple[dict, dict]:
    """A scene's dict (:func:`scene_to_dict`, taken apart) -> (what the images depend on: the
    scene without its control cases, survey seed and priors; what only the survey files do)."""
    survey = {
        "control": d.pop("control", None),
        "survey_seed": d["render"].pop("survey_seed", None),
        "prior": d["camera"].pop("prior", None),
    }
    if "cameras" in d:  # the other bodies' priors too (written only when there are)
        survey["priors"] = {n: c.pop("prior", None) for n, c in d["cameras"].items()}
    return d, survey


def _settings(resolved: Scene, variant: str) -> Settings:
    """``settings.json``: a fingerprint of what the images depend on (the scene without its
    control cases, survey seed and prior calibration, the variant, the version) and one of
    what the user knows beside the images (control cases, survey seed, the camera's prior
    calibration), so that a new survey or prior does not need new images."""
    d, survey = _split_survey(scene_to_dict(resolved))
    return Settings(
        render_sha256=_sha256_json(d),
        survey_sha256=_sha256_json(survey),
        variant=variant,
        facadebench=_versions()["facadebench"],
        spp=int(resolved.render.spp),
    )


def _flat_items(obj, prefix: str = ""):
    """(dotted key, value) of every leaf of a scene dict; a list of tables by its items' names
    (``stations[ST1].height_m``), else by index; a list of values is one value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _flat_items(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(obj, list) and obj and all(isinstance(x, dict) for x in obj):
        for i, x in enumerate(obj):
            yield from _flat_items(x, f"{prefix}[{x.get('name', x.get('id', i))}]")
    else:
        yield prefix, obj


def scene_differences(old: dict, new: dict) -> list[str]:
    """The keys in which two scene dicts (:func:`scene_to_dict`) differ, each as
    ``"key: OLD in the set, NEW now"`` (values as JSON; ``absent`` where one has no such key).
    Both come from the same loader, so a key an older ``scene.toml`` did not write holds its
    documented default in ``old`` and differs only when ``new`` sets another value."""
    a, b = dict(_flat_items(old)), dict(_flat_items(new))
    absent = object()

    def show(v) -> str:
        return "absent" if v is absent else json.dumps(v)

    keys = list(b) + [k for k in a if k not in b]
    pairs = [(k, a.get(k, absent), b.get(k, absent)) for k in keys]
    return [f"{k}: {show(x)} in the set, {show(y)} now" for k, x, y in pairs if x != y]


def _old_scene_dict(out: Path) -> dict | None:
    """The image set's ``scene.toml`` read by this version's loader (a key it does not hold
    takes its documented default), as :func:`scene_to_dict`; None when it cannot be read."""
    from facadebench.scenes.loader import SceneError
    from facadebench.scenes.scene import load_scene

    if not (out / "scene.toml").is_file():
        return None
    try:
        return scene_to_dict(load_scene(str(out / "scene.toml")))
    except (SceneError, OSError, ValueError):
        return None


def _scene_file_is_recorded(out: Path, old: Settings) -> bool:
    """The image set's ``scene.toml`` is the one written with ``old`` (its SHA-256 in
    ``settings.json``, else in the manifest; a folder of an older version with neither: taken
    as written)."""
    recorded = old.scene_sha256
    if recorded is None and (out / "manifest.json").is_file():
        try:
            recorded = read_manifest(out / "manifest.json").files.get("scene.toml")
        except FormatError:
            return False
    return recorded is None or sha256_file(out / "scene.toml") == recorded


def _compare_settings(
    out: Path, old: Settings | None, new: Settings, *, old_scene: dict | None, resolved: Scene
) -> tuple[list[str], bool]:
    """(what differs between the image set's settings and a rerun's, whether only its survey
    does). When the scene's fingerprint alone differs, the scenes are compared key by key
    (:func:`scene_differences`): a set rendered by an older version, whose ``scene.toml``
    lacks keys this version writes with their defaults, resumes."""
    if old is None:
        return ["unreadable settings.json"], False
    diff = old.differences(new)
    if diff != ["render_sha256"]:
        return diff, not diff and old.survey_sha256 != new.survey_sha256
    if old_scene is None or not _scene_file_is_recorded(out, old):
        return ["render_sha256 (the set's scene.toml is not the one rendered)"], False
    old_render, old_survey = _split_survey(json.loads(json.dumps(old_scene)))
    new_render, new_survey = _split_survey(scene_to_dict(resolved))
    keys = scene_differences(old_render, new_render)
    return keys, not keys and _sha256_json(old_survey) != _sha256_json(new_survey)


def _check_station_names(scene: Scene, stations: Sequence[str] | None) -> None:
    """Refuse, before anything is rendered, station lists whose image set could not be read
    back: a station named twice (``scene.toml`` would hold it twice) or a name starting with
    ``.`` (a hidden file, left out of the manifest)."""
    where = scene.source or scene.name
    if stations:
        seen = set()
        for s in stations:
            if s in seen:
                raise RenderError(f"{where}: stations: station {s!r} is named twice; name each station once")
            seen.add(s)
    for s in stations or scene.station_names:
        if s.startswith("."):
            raise RenderError(
                f"{where}: stations: station {s!r}: a name starting with '.' makes a hidden image "
                "file; rename the station"
            )


def _check_reads_back(resolved: Scene, out: Path) -> None:
    """Refuse, before rendering, a resolved scene whose ``scene.toml`` the scene loader would
    not read back (e.g. a resolution scale that makes the pixel pitch exceed its limit)."""
    import tomllib

    from facadebench.scenes.loader import SceneError
    from facadebench.scenes.scene import parse_scene

    try:
        parse_scene(tomllib.loads(scene_to_toml(resolved)), file=str(out / "scene.toml"))
    except SceneError as e:
        raise RenderError(
            f"{e} (the image set's scene.toml would not read back; change the options)"
        ) from None


def _old_settings(out: Path) -> Settings | None:
    try:
        return read_settings(out / "settings.json")
    except FormatError:
        return None


def _has_images(out: Path) -> bool:
    return (out / "images").is_dir() and any(p.suffix in (".png", ".jpg") for p in (out / "images").iterdir())


def image_relpath(scene: Scene, station: str) -> str:
    """A station's image file, relative to the image set: ``images/<station>.png``, or ``.jpg``
    where its camera body's output is JPEG (:func:`render.imaging.image_extension`)."""
    return f"images/{station}{imaging.image_extension(scene.camera_for(station).imaging)}"


def _recorded_images(out: Path) -> dict[str, str]:
    """Station -> the SHA-256 its image had when it was written (the render log of an
    unfinished set, else the manifest of a finished one)."""
    known = {}
    if (out / "manifest.json").is_file():
        try:
            m = read_manifest(out / "manifest.json")
            known = {
                os.path.splitext(rel[len("images/") :])[0]: h
                for rel, h in m.files.items()
                if rel.startswith("images/")
            }
        except FormatError:
            known = {}
    known.update({s: r["sha256"] for s, r in read_render_log(out).items()})
    return known


def _render_files(out: Path, scene: Scene, stations: Sequence[str]) -> list[str]:
    """The files render wrote, relative to ``out`` (what the manifest hashes): not what a
    later stage put into the folder (observations, adjustments)."""
    rels = ["settings.json", "scene.toml", "camera_nominal.json"]
    rels += [image_relpath(scene, s) for s in stations]
    rels += [f"previews/{s}.jpg" for s in stations]
    for sub in ("truth", "survey", "colmap", "export"):
        rels += [
            p.relative_to(out).as_posix()
            for p in (out / sub).rglob("*")
            if p.is_file() and not p.name.startswith(".")
        ]
    return [r for r in rels if (out / r).is_file()]


def check_render_memory(resolved: Scene) -> None:
    """Refuse a render whose estimated peak memory (:mod:`facadebench.render.memory`)
    exceeds what this machine has available, with the numbers and the fix."""
    from .memory import available_memory_bytes, estimate_render_bytes

    cam = max(resolved.cameras.values(), key=lambda c: c.width_px * c.height_px)  # the largest body
    need = estimate_render_bytes(width_px=cam.width_px, height_px=cam.height_px)
    have = available_memory_bytes()
    if have is not None and need > have:
        raise RenderError(
            f"{resolved.source or resolved.name}: camera.width_px: a {cam.width_px} x {cam.height_px} px "
            f"image needs about {need / 2**30:.1f} GiB to render, this machine has "
            f"{have / 2**30:.1f} GiB available; render at a smaller --scale or use a smaller sensor"
        )


def _guard_disk(fn, *args, what: str, **kw):
    """``fn(*args, **kw)``, a write of ``what``: an ``OSError`` (a full disk, a permission
    refused) becomes a :class:`RenderError` of one line naming ``what`` and the fix
    (:func:`~facadebench.scenes.io.os_error_message`, every verb's wording); a rerun resumes."""
    try:
        return fn(*args, **kw)
    except OSError as e:
        raise RenderError(os_error_message(e, path=what)) from None


@dataclass(frozen=True)
class StationTask:
    """One station image to render: the resolved scene (:func:`resolve_scene`, its spp the
    sampler's count), the station's name, the image set folder and the Mitsuba variant."""

    scene: Scene
    station: str
    out: str
    variant: str


def render_station_image(task: StationTask) -> dict:
    """Render one station of an image set and write its image (``images/<station>.png``, or
    ``.jpg``: :func:`image_relpath`) and its preview ``previews/<station>.jpg`` (atomically).

    A top-level, picklable function: an executor may run it in another process or on a Dask
    worker (which must see ``task.out``). Returns ``{"station", "seconds": {render_s, load_s,
    write_s}, "record": ImageRecord fields, "sha256": of the PNG}``."""
    from .render import render_station

    scene, st = task.scene, task.station
    r = render_station(scene, st, variant=task.variant)
    t0 = time.perf_counter()
    nseed = noise_seed(scene, st)
    im = scene.camera_for(st).imaging
    dev = imaging.develop(
        r.image if r.rgb is None or not (im.colour or any(im.chromatic_aberration)) else r.rgb,
        imaging=im,
        lighting=scene.lighting,
        lens=r.lens,
        sensor=r.sensor,
        seed=nseed,
    )
    png = Path(task.out) / image_relpath(scene, st)
    _guard_disk(imaging.write_image, png, dev, imaging=im, what=str(png))
    preview = Path(task.out) / "previews" / f"{st}.jpg"
    _guard_disk(atomic_write_bytes, preview, imaging.preview_jpeg(dev), what=str(preview))
    return {
        "station": st,
        "seconds": {"render_s": r.render_s, "load_s": r.load_s, "write_s": time.perf_counter() - t0},
        "record": ImageRecord(noise_seed=nseed, sampler_seed=r.seed, spp=r.spp).to_dict(),
        "sha256": sha256_file(png),
    }


@dataclass
class _Plan:
    """An image set between its preparation (settings, scene, truth written; the images to
    render known) and its manifest."""

    out: Path
    scene: Scene
    resolved: Scene
    resolution_scale: float
    variant: str
    settings: Settings
    visible: dict
    truth_facts: dict
    todo: list[str]
    skipped: tuple[str, ...]
    replaced: tuple[str, ...]
    survey_updated: bool
    log: dict
    seconds: dict = dataclasses.field(default_factory=dict)
    manifest_images: dict = dataclasses.field(default_factory=dict)

    @property
    def tasks(self) -> list[StationTask]:
        return [
            StationTask(scene=self.resolved, station=st, out=str(self.out), variant=self.variant)
            for st in self.todo
        ]

    def record(self, done: dict) -> None:
        """Take one finished :func:`render_station_image` (the render log is written after)."""
        st = done["station"]
        self.seconds[st] = done["seconds"]
        self.manifest_images[st] = ImageRecord(**done["record"])
        self.log[st] = {**done["record"], "sha256": done["sha256"]}

    def write_log(self) -> None:
        _guard_disk(write_render_log, self.out, self.log, what=str(self.out / RENDER_LOG))


def _prepare(
    scene: Scene,
    out_dir: str | os.PathLike,
    *,
    stations: Sequence[str] | None,
    spp: int | None,
    seed: int | None,
    resolution_scale: float,
    variant: str | None,
    progress: bool,
    say: Callable[[str], None] | None,
) -> _Plan:
    """Everything of :func:`render_image_set` before the images: checks, settings, scene,
    truth and survey files, and which images to render."""
    from . import build
    from .render import sample_count

    out = Path(out_dir)
    _check_station_names(scene, stations)
    resolved = resolve_scene(scene, stations=stations, spp=spp, seed=seed, resolution_scale=resolution_scale)
    visible = _check_views(resolved)
    check_render_memory(resolved)
    var = build.ensure_variant(variant)
    # the scene as rendered holds the sample count the sampler uses (it may round: 32 -> 35);
    # Mitsuba's own warnings: one line on stderr, none without progress (-q)
    with MitsubaLog(mitsuba_warning_line if progress else None):
        n_spp = sample_count(resolved.render.spp, variant=var)
    resolved = resolved.replace(render=dataclasses.replace(resolved.render, spp=n_spp))
    _check_reads_back(resolved, out)
    settings_path = out / "settings.json"
    if out.exists() and not out.is_dir():
        raise RenderError(f"{out}: exists and is not a folder")
    scene_text = scene_to_toml(resolved)
    old_scene = _old_scene_dict(out) if settings_path.exists() else None
    # a scene.toml that reads back as this scene is kept as it is (an older version's file too):
    # what hashed it (the adjustments' inputs, the studies' job keys) stays current
    keep_scene = old_scene is not None and old_scene == scene_to_dict(resolved)
    scene_sha256 = (
        sha256_file(out / "scene.toml")
        if keep_scene
        else hashlib.sha256(scene_text.encode("utf-8")).hexdigest()
    )
    settings = dataclasses.replace(_settings(resolved, var), scene_sha256=scene_sha256)
    survey_updated = False
    if settings_path.exists():
        old = _old_settings(out)
        diff, survey_updated = _compare_settings(out, old, settings, old_scene=old_scene, resolved=resolved)
        if diff and _has_images(out):
            shown = "; ".join(diff[:3]) + (f"; and {len(diff) - 3} more" if len(diff) > 3 else "")
            raise RenderError(
                f"{out}: holds an image set rendered with other settings ({shown}); "
                "render into another folder or delete this one"
            )
        # no image yet (a render that failed before its first image): nothing to mix, the
        # new settings replace the old. Else the same images with perhaps another control
        # survey: the survey files (and scene.toml) are written again below, the images kept
        survey_updated = survey_updated and not diff
    elif out.exists() and any(out.iterdir()):
        raise RenderError(f"{out}: is not empty and is not an image set; choose an empty folder")
    _guard_disk(write_settings, settings_path, settings, what=str(settings_path))
    if not keep_scene:
        _guard_disk(atomic_write_text, out / "scene.toml", scene_text, what=str(out / "scene.toml"))
    truth_facts = _guard_disk(write_truth, resolved, resolved.station_names, out, what=str(out / "truth"))

    recorded = _recorded_images(out)
    present = [s for s in resolved.station_names if (out / image_relpath(resolved, s)).is_file()]
    # an image is kept only when it is the one written (edited or truncated: rendered again)
    replaced = tuple(s for s in present if sha256_file(out / image_relpath(resolved, s)) != recorded.get(s))
    for st in replaced:
        if say is not None:
            say(
                f"{out / image_relpath(resolved, st)}: differs from the image rendered (SHA-256); "
                "rendering it again"
            )
    todo = [s for s in resolved.station_names if s not in present or s in replaced]
    if todo:
        from .checks import warn_small_targets

        warn_small_targets(resolved, resolution_scale=float(resolution_scale))
    skipped = tuple(s for s in resolved.station_names if s not in todo)
    log = {s: r for s, r in read_render_log(out).items() if s in skipped}
    return _Plan(
        out=out,
        scene=scene,
        resolved=resolved,
        resolution_scale=float(resolution_scale),
        variant=var,
        settings=settings,
        visible=visible,
        truth_facts=truth_facts,
        todo=todo,
        skipped=skipped,
        replaced=replaced,
        survey_updated=survey_updated,
        log=log,
    )


def _finish(plan: _Plan) -> ImageSetResult:
    """Everything of :func:`render_image_set` after the images: the manifest, written last."""
    from . import build

    out, resolved, manifest_images, log = plan.out, plan.resolved, plan.manifest_images, plan.log
    old_images: dict = {}
    if (out / "manifest.json").exists():
        try:
            old_images = read_manifest(out / "manifest.json").images
        except FormatError:
            old_images = {}
    for st in plan.skipped:
        if st in old_images:
            manifest_images[st] = old_images[st]
        elif st in log:
            r = log[st]
            manifest_images[st] = ImageRecord(
                noise_seed=int(r["noise_seed"]), sampler_seed=r.get("sampler_seed"), spp=r.get("spp")
            )
        else:
            manifest_images[st] = ImageRecord(noise_seed=noise_seed(resolved, st))
    manifest = Manifest(
        format=plan.settings.format,
        versions=_versions(),
        variant=plan.variant,
        scene=resolved.name,
        source=str(plan.scene.source),
        settings={
            "stations": list(resolved.station_names),
            "spp": resolved.render.spp,
            "max_depth": resolved.render.max_depth,
            "seed": resolved.render.seed,
            "noise_seed": resolved.render.noise_seed,
            "survey_seed": resolved.render.survey_seed,
            "width_px": resolved.camera.width_px,
            "height_px": resolved.camera.height_px,
            "resolution_scale": plan.resolution_scale,
            "rfilter": "box",
            "sampler": build.DEFAULT_SAMPLER,
            "imaging": dataclasses.asdict(resolved.camera.imaging),
            "imaging_effects": list(resolved.camera.imaging.effects),
            **(
                {"imaging_by_camera": {k: dataclasses.asdict(c.imaging) for k, c in resolved.cameras.items()}}
                if len(resolved.cameras) > 1
                else {}
            ),
        },
        visible_targets=plan.visible,
        images={s: manifest_images[s] for s in resolved.station_names},
        timings_s=plan.seconds,
        truth=plan.truth_facts,
        files=hash_files(out, _render_files(out, resolved, resolved.station_names)),
    )
    _guard_disk(write_manifest, out / "manifest.json", manifest, what=str(out / "manifest.json"))
    return ImageSetResult(
        folder=out,
        stations=resolved.station_names,
        rendered=tuple(plan.todo),
        skipped=plan.skipped,
        survey_updated=plan.survey_updated,
        variant=plan.variant,
        seconds=plan.seconds,
        manifest=manifest.to_dict(),
        replaced=plan.replaced,
    )


def render_image_set(
    scene: Scene,
    out_dir: str | os.PathLike,
    *,
    stations: Sequence[str] | None = None,
    spp: int | None = None,
    seed: int | None = None,
    resolution_scale: float = 1.0,
    variant: str | None = None,
    progress: bool = True,
    say: Callable[[str], None] | None = None,
    executor: Executor | None = None,
) -> ImageSetResult:
    """Render ``scene`` into the image set folder ``out_dir`` (module docstring). ``say``:
    called with one line for each image found changed and rendered again. ``executor``
    (:mod:`facadebench.study.executor`; None: here, one image after another): runs one
    :func:`render_station_image` task per image to render, e.g. on a Dask cluster whose
    workers have the same install and see ``out_dir``; the images are the same bits."""
    if executor is not None:
        job = dict(stations=stations, spp=spp, seed=seed, resolution_scale=resolution_scale, variant=variant)
        return render_image_sets([(scene, out_dir, job)], executor=executor, progress=progress, say=say)[0]
    plan = _prepare(
        scene,
        out_dir,
        stations=stations,
        spp=spp,
        seed=seed,
        resolution_scale=resolution_scale,
        variant=variant,
        progress=progress,
        say=say,
    )
    bar = None
    if progress and plan.todo:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        bar = Progress(
            TextColumn("render {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            transient=False,
        )
        bar.start()
        bar_task = bar.add_task(plan.resolved.name, total=len(plan.todo))
    # Mitsuba's own warnings: one line on stderr (above the bar), none without progress (-q)
    mitsuba_log = MitsubaLog(mitsuba_warning_line if progress else None)
    mitsuba_log.start()
    try:
        for task in plan.tasks:
            if bar is not None:
                bar.update(bar_task, description=f"{plan.resolved.name}: {task.station}")
            plan.record(render_station_image(task))
            plan.write_log()  # after every image: an interrupted render knows its images
            if bar is not None:
                bar.advance(bar_task)
    finally:
        mitsuba_log.stop()
        if bar is not None:
            bar.stop()
    return _finish(plan)


def render_image_sets(
    jobs: Sequence[tuple[Scene, str | os.PathLike, dict]],
    *,
    executor: Executor,
    progress: bool = True,
    say: Callable[[str], None] | None = None,
) -> list[ImageSetResult]:
    """Render several image sets at once on ``executor``: every set prepared here (settings,
    scene, truth), then every station image of every set one task (:func:`render_station_image`,
    all given to the executor together), then every manifest. ``jobs``: ``(scene, out_dir,
    options)`` with the options of :func:`render_image_set` (``stations``, ``spp``, ``seed``,
    ``resolution_scale``, ``variant``). Returns one :class:`ImageSetResult` per job, in order."""
    plans = [
        _prepare(scene, out, **{**_JOB_DEFAULTS, **opts}, progress=progress, say=say)
        for scene, out, opts in jobs
    ]
    tasks = [(k, t) for k, plan in enumerate(plans) for t in plan.tasks]
    if tasks:
        label = f"render {plans[0].resolved.name}" + (f" (+{len(plans) - 1} sets)" if len(plans) > 1 else "")
        done = executor.map(render_station_image, [t for _, t in tasks], label=label, progress=progress)
        for (k, _), d in zip(tasks, done):
            plans[k].record(d)
        for plan in plans:
            if plan.todo:
                plan.write_log()
    return [_finish(plan) for plan in plans]


_JOB_DEFAULTS = {"stations": None, "spp": None, "seed": None, "resolution_scale": 1.0, "variant": None}
