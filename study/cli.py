"""The ``facadebench`` command line: thin; it parses arguments and calls library functions.

Every expected failure (a bad scene file, a missing library) is printed as one line
``facadebench: <file>: <field>: <what is wrong>`` and exits with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys

from scenes.loader import SceneError
from scenes.llvm import LLVMNotFound


def _expected_errors():
    """Exception classes whose message is a one-line answer for the user (no traceback)."""
    errors = [SceneError, LLVMNotFound, CLIError]
    try:
        from render.imageset import RenderError
        from render.variant import VariantError

        errors += [RenderError, VariantError]
    except ImportError:  # pragma: no cover - a broken install shows its own error
        pass
    return tuple(errors)

__all__ = ["main", "build_parser"]


class CLIError(Exception):
    """An expected failure with a one-line message for the user."""


def _print_summary(summary, *, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    t = Table(title=f"scene {summary.scene}: {summary.n_targets} targets, distortion up to "
                    f"{summary.corner_distortion_px:.1f} px at the image border")
    for col in ("station", "azimuth", "X0 [m]", "omega phi kappa [deg]", "visible",
                "dot radius [px]", "incidence [deg]"):
        t.add_column(col, justify="right")
    for s in summary.stations:
        t.add_row(s.name, f"{s.azimuth_deg:.0f}", " ".join(f"{x:.2f}" for x in s.X0_m),
                  " ".join(f"{a:.2f}" for a in s.opk_deg), str(s.n_visible),
                  f"{s.dot_radius_px[0]:.1f}-{s.dot_radius_px[1]:.1f}",
                  f"{s.incidence_deg[0]:.0f}-{s.incidence_deg[1]:.0f}")
    console.print(t)
    if summary.pairs:
        p = Table(title=f"{len(summary.pairs)} station pairs: actual convergence angle")
        p.add_column("fixed")
        p.add_column("with: convergence [deg]")
        by_fixed: dict[str, list[str]] = {}
        for a, b, ang in summary.pairs:
            by_fixed.setdefault(a, []).append(f"{b} {ang:.1f}")
        for a, items in by_fixed.items():
            p.add_row(a, ", ".join(items))
        console.print(p)


def cmd_scene(args) -> int:
    from scenes.scene import load_scene
    from study.summary import summarize_scene

    scene = load_scene(args.scene)
    _print_summary(summarize_scene(scene, min_partners=args.min_partners))
    return 0


def cmd_render(args) -> int:
    from rich.console import Console

    from render.imageset import render_image_set
    from scenes.scene import load_scene

    scene = load_scene(args.scene)
    stations = [s for s in args.stations.split(",") if s] if args.stations else None
    res = render_image_set(scene, args.output, stations=stations, spp=args.spp, seed=args.seed,
                           resolution_scale=args.scale, variant=args.variant,
                           progress=not args.quiet)
    msg = f"{res.folder}: {len(res.rendered)} rendered, {len(res.skipped)} already there ({res.variant})"
    Console(stderr=True).print(msg) if not args.quiet else None
    return 0


def cmd_demo(args) -> int:
    from rich.console import Console

    from scenes.scene import load_scene
    from study.summary import summarize_scene

    console = Console()
    console.print("[bold]facadebench demo[/bold]: the paper study's design on the embedded "
                  "default (preset 'paper').")
    scene = load_scene("paper")
    _print_summary(summarize_scene(scene, min_partners=3), console=console)
    console.print("The render, detect, adjust and study stages are not built yet (issues 3-6); "
                  "this demo shows the geometry they will use and nothing more.")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="facadebench", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    s = sub.add_parser("scene", help="load a scene (preset name or TOML) and print its design figures")
    s.add_argument("scene", help="preset name (paper, quick) or path of a scene .toml")
    s.add_argument("--min-partners", type=int, default=1,
                   help="a fixed station needs this many partners >= 10 deg further to the side "
                        "(the paper: 3)")
    s.set_defaults(func=cmd_scene)
    r = sub.add_parser("render", help="render a scene into an image set folder (images + exact truth)")
    r.add_argument("scene", help="preset name (paper, quick) or path of a scene .toml")
    r.add_argument("-o", "--output", required=True, help="image set folder (created; a rerun resumes)")
    r.add_argument("--stations", help="comma-separated station names (default: all)")
    r.add_argument("--scale", type=float, default=1.0,
                   help="resolution scale of the sensor (0.25: a quarter of the pixels across)")
    r.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, help="sampler seed (default: the scene's)")
    r.add_argument("--variant", help="Mitsuba variant (default: cuda_ad_rgb with a GPU, else llvm_ad_rgb)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_render)
    d = sub.add_parser("demo", help="the main job on the embedded default (what `make demo` runs)")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except _expected_errors() as e:
        print(f"facadebench: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("facadebench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
