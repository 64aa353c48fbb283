"""Command line of the detector: ``python -m facadebench.detect DIR`` (and ``facadebench detect`` once the
study CLI registers it with :func:`register`).

    python -m facadebench.detect DIR [--family ring12] [--camera FILE] [--pencil] [-o FILE] [-q]

``DIR`` is an image set (``DIR/images/*.png``) or any folder of images; the observations go
to ``DIR/observations.csv`` (or ``-o``).  ``--camera``: a camera JSON (``camera_nominal.json``
or ``truth/cameras.json`` of an image set, or ``{"model", "width_px", "height_px",
"pixel_pitch_mm", "params"}``) whose lens corrects the distortion bias.  Expected failures
are one line, ``facadebench: <what is wrong>``, exit status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from facadebench.camera import LensModel, Sensor

__all__ = ["register", "run", "main", "load_camera"]


def load_camera(path: str | os.PathLike) -> tuple[LensModel, Sensor]:
    """``(lens, sensor)`` from a camera JSON (:func:`formats.cameras.read_camera_file`)."""
    from facadebench.formats.cameras import read_camera_file

    cam = read_camera_file(path)
    return cam.lens, cam.sensor


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("folder", help="image set folder (DIR/images/*.png) or any folder of images")
    p.add_argument(
        "--family",
        help="target family: ring12, ring14, aruco:DICT_4X4_50, apriltag:36h11, ... "
        "(default: the image set's, from DIR/scene.toml; ring12 without one)",
    )
    p.add_argument("-o", "--output", help="observations file (default DIR/observations.csv)")
    p.add_argument("--camera", help="camera JSON whose lens corrects the distortion bias")
    p.add_argument(
        "--pencil",
        action="store_true",
        help="correct the eccentricity bias from the dot and the ring (no pose needed)",
    )
    p.add_argument(
        "--refinement",
        default="subpix",
        help="marker corner refinement: subpix, apriltag, contour, none (default: subpix)",
    )
    p.add_argument(
        "--skip-unreadable", action="store_true", help="skip files that are not images instead of stopping"
    )
    p.add_argument(
        "--accept-changed",
        action="store_true",
        help="use images that differ from the image set's manifest.json (knowingly)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the detect command for parsed ``args``; returns the exit status."""
    from pathlib import Path

    from rich.console import Console
    from rich.markup import escape

    from facadebench.formats.observations import read_observations
    from facadebench.scenes.codebook import RING_FAMILIES
    from facadebench.scenes.io import os_error_message
    from facadebench.scenes.loader import SceneError
    from facadebench.study.outputs import OutputError, check_output

    from .aruco import is_marker_family
    from .observations import ImageReadError, NothingDetectedError, detect_folder, image_set_family

    err = Console(stderr=True)
    try:
        if args.family is None:
            args.family = image_set_family(args.folder)
        if not is_marker_family(args.family) and args.family not in RING_FAMILIES:
            raise ValueError(
                f"unknown family {args.family!r}; known: {sorted(RING_FAMILIES)}, "
                "aruco:DICT_..., apriltag:..."
            )
        default_out = Path(args.folder) / "observations.csv"
        check_output(args.output or default_out, option="-o" if args.output else "DIR", folder=False)
        options = {}
        if is_marker_family(args.family):
            options["refinement"] = args.refinement
        else:
            options["pencil"] = bool(args.pencil)
            if args.camera:
                options["lens"], options["sensor"] = load_camera(args.camera)
        out = detect_folder(
            args.folder,
            family=args.family,
            progress=not args.quiet,
            output=args.output,
            skip_unreadable=args.skip_unreadable,
            accept_changed=args.accept_changed,
            **options,
        )
        obs = read_observations(out) if not args.quiet else None
    except (ImageReadError, NothingDetectedError, SceneError, ValueError, KeyError, OutputError) as e:
        print(f"facadebench: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"facadebench: {os_error_message(e)}", file=sys.stderr)
        return 2
    if obs is not None:
        err.print(escape(f"{out}: {len(obs)} observations in {len(set(obs.image))} images"), highlight=False)
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``detect`` verb to an argparse sub-parser collection (for the study CLI)."""
    p = subparsers.add_parser("detect", help="detect coded targets in a folder of images")
    _add_arguments(p)
    p.set_defaults(func=run)
    return p


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m facadebench.detect", description=__doc__.splitlines()[0])
    _add_arguments(p)
    return run(p.parse_args(argv))
