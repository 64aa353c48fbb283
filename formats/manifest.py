"""``manifest.json``, ``settings.json`` and ``observations.inputs.json``: what an image set
promises, and the checks every stage makes against it (docs/formats.md, "Image sets").

``manifest.json`` (written last by ``render``) records the SHA-256 of every file ``render``
wrote; :func:`check_files` compares files with it and returns the :class:`Mismatch` es.
``settings.json`` (written first) holds the fingerprints that decide whether a rerun may
resume. ``<observations>.inputs.json`` (written by ``detect`` beside its CSV) records the
SHA-256 and size of every image the observations were measured in, so that a changed image
invalidates the observations downstream. :func:`require_unchanged` is the one refusal of
every stage: one line naming the file and the fix (``--accept-changed``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from facadebench.scenes.io import atomic_write_json, sha256_file

from .table import FormatError

__all__ = [
    "ACCEPT_CHANGED_FLAG",
    "RENDER_LOG",
    "IMAGE_SET_FORMAT",
    "INPUTS_FORMAT",
    "ChangedFileError",
    "ImageRecord",
    "Manifest",
    "Mismatch",
    "ObservationInputs",
    "Settings",
    "check_files",
    "check_image_set",
    "hash_files",
    "check_observation_inputs",
    "inputs_path",
    "png_size_px",
    "read_manifest",
    "read_observation_inputs",
    "read_render_log",
    "read_settings",
    "record_describes",
    "require_unchanged",
    "write_manifest",
    "write_observation_inputs",
    "write_render_log",
    "write_settings",
]

IMAGE_SET_FORMAT = "facadebench image set 2"
INPUTS_FORMAT = "facadebench observation inputs 1"
#: the command-line flag (the same on every verb) that uses changed files knowingly
ACCEPT_CHANGED_FLAG = "--accept-changed"


class ChangedFileError(FormatError):
    """A file differs from what its record promises; the message is one line naming it and the fix."""


def _read_json(path: Path, what: str) -> dict:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise FormatError(
            f"{path}: not a readable {what} ({e.__class__.__name__}); render the set again"
        ) from None
    if not isinstance(obj, dict):
        raise FormatError(f"{path}: not a {what} (a JSON object is expected)")
    return obj


def _sha_map(obj, path: Path, key: str) -> dict[str, str]:
    if not isinstance(obj, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in obj.items()
    ):
        raise FormatError(f"{path}: {key}: must map file names to SHA-256 hex digests")
    return dict(obj)


# --------------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class Settings:
    """``settings.json``: ``render_sha256`` (the resolved scene without its survey, SHA-256
    of its canonical JSON), ``variant`` and ``facadebench`` (version) decide the images;
    ``survey_sha256`` only the survey files; ``spp`` is the sample count Mitsuba used
    (informational: it is part of the scene that ``render_sha256`` hashes); ``scene_sha256``
    the SHA-256 of the ``scene.toml`` written with it (None in a file of an older version), so
    that a rerun can compare its scene key by key with the one the images were rendered from."""

    render_sha256: str
    survey_sha256: str
    variant: str
    facadebench: str | None
    spp: int | None = None
    format: str = IMAGE_SET_FORMAT
    scene_sha256: str | None = None

    #: the fields that decide the images (a rerun that differs in one is refused)
    RENDER_FIELDS = ("format", "render_sha256", "variant", "facadebench")

    def differences(self, other: Settings) -> list[str]:
        """Names of the :data:`RENDER_FIELDS` in which ``other`` differs."""
        return [k for k in self.RENDER_FIELDS if getattr(self, k) != getattr(other, k)]

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "render_sha256": self.render_sha256,
            "survey_sha256": self.survey_sha256,
            "variant": self.variant,
            "facadebench": self.facadebench,
            "spp": self.spp,
            **({"scene_sha256": self.scene_sha256} if self.scene_sha256 is not None else {}),
        }


def read_settings(path: str | os.PathLike) -> Settings:
    """Read ``settings.json``; :class:`FormatError` (one line) when it is missing or malformed."""
    p = Path(path)
    d = _read_json(p, "settings.json")
    try:
        return Settings(
            format=str(d["format"]),
            render_sha256=str(d["render_sha256"]),
            survey_sha256=str(d.get("survey_sha256", "")),
            variant=str(d["variant"]),
            facadebench=d.get("facadebench"),
            spp=d.get("spp"),
            scene_sha256=d.get("scene_sha256"),
        )
    except KeyError as e:
        raise FormatError(f"{p}: missing key {e.args[0]!r}") from None


def write_settings(path: str | os.PathLike, settings: Settings) -> Path:
    """Write ``settings.json`` atomically."""
    return atomic_write_json(path, settings.to_dict())


# --------------------------------------------------------------------------------- manifest


@dataclass(frozen=True)
class ImageRecord:
    """One image of the manifest: the Mitsuba sampler seed, the sensor-noise seed and the
    sample count Mitsuba actually used (``spp``; None when unknown)."""

    noise_seed: int
    sampler_seed: int | None = None
    spp: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d: dict = {}
        if self.sampler_seed is not None:
            d["sampler_seed"] = self.sampler_seed
        d["noise_seed"] = self.noise_seed
        if self.spp is not None:
            d["spp"] = self.spp
        return d


@dataclass(frozen=True)
class Manifest:
    """``manifest.json`` of an image set. ``files``: path relative to the set's folder (``/``
    separated) -> SHA-256 hex digest of every file ``render`` wrote but the manifest;
    ``images``: station -> :class:`ImageRecord`; ``settings``: the render settings (``spp``
    the sample count Mitsuba used); the other fields are informational."""

    files: dict[str, str]
    images: dict[str, ImageRecord]
    settings: dict
    variant: str = ""
    scene: str = ""
    source: str = ""
    versions: dict = field(default_factory=dict)
    visible_targets: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    format: str = IMAGE_SET_FORMAT

    def image_file(self, station: str) -> str:
        """The relative path of a station's image (``images/<station>.png``, or ``.jpg`` where
        the image set's output is JPEG)."""
        jpg = f"images/{station}.jpg"
        return jpg if jpg in self.files else f"images/{station}.png"

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "versions": self.versions,
            "variant": self.variant,
            "scene": self.scene,
            "source": self.source,
            "settings": self.settings,
            "visible_targets": self.visible_targets,
            "images": {s: r.to_dict() for s, r in self.images.items()},
            "timings_s": self.timings_s,
            "truth": self.truth,
            "files": dict(sorted(self.files.items())),
        }


def read_manifest(path: str | os.PathLike) -> Manifest:
    """Read ``manifest.json`` (a path to the file or to its image set folder);
    :class:`FormatError` (one line) when it is missing or malformed."""
    p = Path(path)
    if p.is_dir():
        p = p / "manifest.json"
    d = _read_json(p, "manifest.json")
    if "files" not in d:
        raise FormatError(f"{p}: missing key 'files'")
    images = {}
    for st, r in (d.get("images") or {}).items():
        if not isinstance(r, dict):
            raise FormatError(f"{p}: images.{st}: must be an object")
        images[str(st)] = ImageRecord(
            noise_seed=int(r.get("noise_seed", 0)), sampler_seed=r.get("sampler_seed"), spp=r.get("spp")
        )
    return Manifest(
        files=_sha_map(d["files"], p, "files"),
        images=images,
        settings=dict(d.get("settings") or {}),
        variant=str(d.get("variant", "")),
        scene=str(d.get("scene", "")),
        source=str(d.get("source", "")),
        versions=dict(d.get("versions") or {}),
        visible_targets=dict(d.get("visible_targets") or {}),
        timings_s=dict(d.get("timings_s") or {}),
        truth=dict(d.get("truth") or {}),
        format=str(d.get("format", "")),
    )


def write_manifest(path: str | os.PathLike, manifest: Manifest) -> Path:
    """Write ``manifest.json`` atomically (a path to the file)."""
    return atomic_write_json(path, manifest.to_dict())


def hash_files(folder: str | os.PathLike, relpaths: Iterable[str]) -> dict[str, str]:
    """``{relpath: SHA-256}`` of files of ``folder`` (the manifest's ``files``)."""
    f = Path(folder)
    return {rel: sha256_file(f / rel) for rel in sorted(relpaths)}


# --------------------------------------------------------------------------------- checks


@dataclass(frozen=True)
class Mismatch:
    """A file that differs from its record: ``path`` (as recorded, relative to the record's
    folder), ``problem`` (``changed``, ``missing``; ``stale``: the derived file ``record`` was
    made from another version of ``path``), ``record`` (the file that promises it)."""

    path: str
    problem: str
    record: str = "manifest.json"

    def line(self, folder: str | os.PathLike) -> str:
        """One line for the user: the file, what is wrong, the fix."""
        where = Path(folder) / self.path
        if self.problem == "stale":
            return f"{Path(folder) / self.record}: measured in another version of {self.path}"
        if self.problem == "missing":
            what = f"missing (listed in {self.record})"
        else:
            what = f"changed since it was written (its SHA-256 differs from {self.record})"
        return f"{where}: {what}"


def check_files(
    folder: str | os.PathLike, manifest: Manifest, *, only: Iterable[str] | None = None
) -> list[Mismatch]:
    """The files of ``folder`` that differ from ``manifest.files`` (all of them, or the
    relative paths ``only`` among them; a path of ``only`` the manifest does not list is not
    checked). Returns one :class:`Mismatch` per file, sorted by path; empty when all match."""
    f = Path(folder)
    wanted = manifest.files if only is None else {k: manifest.files[k] for k in only if k in manifest.files}
    out = []
    for rel, digest in sorted(wanted.items()):
        p = f / rel
        if not p.is_file():
            out.append(Mismatch(rel, "missing"))
        elif sha256_file(p) != digest:
            out.append(Mismatch(rel, "changed"))
    return out


def require_unchanged(
    folder: str | os.PathLike,
    mismatches: list[Mismatch],
    *,
    accept_changed: bool = False,
    fix: str = "render the image set again (a rerun of `facadebench render` re-renders changed images)",
) -> None:
    """Raise :class:`ChangedFileError` for the first of ``mismatches`` (one line: the file,
    what is wrong, ``fix``, and the flag that accepts it) unless ``accept_changed``."""
    if mismatches and not accept_changed:
        more = f" (and {len(mismatches) - 1} more)" if len(mismatches) > 1 else ""
        raise ChangedFileError(
            f"{mismatches[0].line(folder)}{more}; {fix}, or pass {ACCEPT_CHANGED_FLAG} to use it as it is"
        )


def _is_ours(path: Path) -> bool:
    """Whether ``path`` claims to be an image set's manifest (a malformed one does too)."""
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return True  # unreadable: read_manifest says so in one line
    return not isinstance(d, dict) or str(d.get("format", "")).startswith("facadebench image set")


def check_image_set(
    folder: str | os.PathLike, relpaths: Iterable[str], *, accept_changed: bool = False
) -> Manifest | None:
    """Check the files ``relpaths`` of the image set ``folder`` against its manifest and refuse
    a mismatch (:func:`require_unchanged`); returns the manifest, or None when ``folder`` has
    none (not an image set, or an unfinished one: nothing is promised) or another tool's
    ``manifest.json`` (its ``format`` is not an image set's)."""
    f = Path(folder)
    if not (f / "manifest.json").is_file() or not _is_ours(f / "manifest.json"):
        return None
    m = read_manifest(f / "manifest.json")
    require_unchanged(f, check_files(f, m, only=list(relpaths)), accept_changed=accept_changed)
    return m


# ------------------------------------------------------------------- observation inputs


@dataclass(frozen=True)
class ObservationInputs:
    """``<observations>.inputs.json``: the SHA-256 of the observations file it describes
    (``observations_sha256``) and, per image name, the image's file (``file``, relative to the
    observations file's folder), its SHA-256 and size in pixels (``width_px``, ``height_px``)."""

    observations_sha256: str
    images: dict[str, dict]
    format: str = INPUTS_FORMAT

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": self.format,
            "observations_sha256": self.observations_sha256,
            "images": self.images,
        }

    def image_sizes(self) -> dict[str, tuple[int, int]]:
        """Image name -> ``(width_px, height_px)``."""
        return {k: (int(v["width_px"]), int(v["height_px"])) for k, v in self.images.items()}


def png_size_px(path: str | os.PathLike) -> tuple[int, int] | None:
    """``(width_px, height_px)`` of a PNG file from its header (no decoding), or None when
    the file is no PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def inputs_path(observations: str | os.PathLike) -> Path:
    """The inputs record beside an observations file: ``X.csv`` -> ``X.inputs.json``."""
    p = Path(observations)
    return p.with_name(p.stem + ".inputs.json")


def write_observation_inputs(observations: str | os.PathLike, images: Mapping[str, tuple]) -> Path:
    """Write the inputs record of the observations file ``observations`` (already written).
    ``images``: image name -> ``(path, width_px, height_px)``; the paths are hashed now."""
    obs = Path(observations)
    base = obs.parent.resolve()
    rec = {}
    for name, (path, w, h) in sorted(images.items()):
        p = Path(path).resolve()
        rel = os.path.relpath(p, base)
        rec[name] = {
            "file": Path(rel).as_posix(),
            "sha256": sha256_file(p),
            "width_px": int(w),
            "height_px": int(h),
        }
    doc = ObservationInputs(observations_sha256=sha256_file(obs), images=rec)
    return atomic_write_json(inputs_path(obs), doc.to_dict())


def read_observation_inputs(observations: str | os.PathLike) -> ObservationInputs | None:
    """The inputs record of an observations file, or None when there is none or it describes
    another file (``observations_sha256`` differs: another tool wrote the CSV since)."""
    obs = Path(observations)
    p = inputs_path(obs)
    if not p.is_file() or not obs.is_file():
        return None
    d = _read_json(p, "observations inputs record")
    try:
        rec = ObservationInputs(observations_sha256=str(d["observations_sha256"]), images=dict(d["images"]))
        rec.image_sizes()
    except (KeyError, TypeError, ValueError):
        raise FormatError(f"{p}: malformed; run `facadebench detect` again") from None
    if rec.observations_sha256 != sha256_file(obs):
        return None
    return rec


def record_describes(observations: str | os.PathLike) -> bool | None:
    """Whether the inputs record beside ``observations`` was written for the file as it is now
    (None when there is no record): False means the CSV changed since ``detect`` wrote it."""
    obs = Path(observations)
    p = inputs_path(obs)
    if not p.is_file():
        return None
    d = _read_json(p, "observations inputs record")
    return obs.is_file() and d.get("observations_sha256") == sha256_file(obs)


def check_observation_inputs(
    observations: str | os.PathLike, *, manifest: Manifest | None = None, rehash: bool = False
) -> list[Mismatch]:
    """The images whose observations in ``observations`` are no longer current: compared with
    ``manifest`` (the image set's record: cheap, no image is read) and/or, with ``rehash``,
    with the image files as they are now. Empty when there is no inputs record."""
    obs = Path(observations)
    rec = read_observation_inputs(obs)
    if rec is None:
        return []
    out = []
    for _name, r in sorted(rec.images.items()):
        rel = r["file"]
        if manifest is not None:
            # the manifest's paths are relative to the image set, the record's to the CSV
            key = Path(rel).as_posix()
            if key in manifest.files and manifest.files[key] != r["sha256"]:
                out.append(Mismatch(rel, "stale", obs.name))
                continue
        if rehash:
            p = obs.parent / rel
            if not p.is_file():
                out.append(Mismatch(rel, "missing", inputs_path(obs).name))
            elif sha256_file(p) != r["sha256"]:
                out.append(Mismatch(rel, "stale", obs.name))
    return out


# ---------------------------------------------------------------------------- render log

#: the render's log of finished images in an unfinished set (a hidden file: not in the manifest)
RENDER_LOG = ".images.json"


def read_render_log(folder: str | os.PathLike) -> dict[str, dict]:
    """Station -> ``{"sha256", "sampler_seed", "noise_seed", "spp"}`` of the images ``render``
    finished in ``folder`` (empty when there is no readable log)."""
    p = Path(folder) / RENDER_LOG
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
        return {str(k): dict(v) for k, v in d["images"].items() if isinstance(v.get("sha256"), str)}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def write_render_log(folder: str | os.PathLike, images: Mapping[str, dict]) -> Path:
    """Write the render log of ``folder`` atomically (:func:`read_render_log`)."""
    return atomic_write_json(Path(folder) / RENDER_LOG, {"format": IMAGE_SET_FORMAT, "images": dict(images)})
