"""The ``facadebench`` command line: thin; it parses arguments and calls library functions.

Every expected failure (a bad scene file, a missing library, an output path that cannot be
written, an OS error on a file) is printed as one line
``facadebench: <file>: <field>: <what is wrong>`` and exits with status 2; no traceback.
Ctrl-C prints ``facadebench: interrupted`` and exits with 130, also when a library (Dr.Jit)
wraps the interrupt in its own exception; warnings are one line ``facadebench: warning: ...``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from rich.markup import escape

import facadebench
from facadebench.scenes.io import os_error_message
from facadebench.scenes.llvm import LLVMNotFound
from facadebench.scenes.loader import SceneError
from facadebench.study.outputs import OutputError, check_output

if TYPE_CHECKING:
    from facadebench.study.paper import StudyConfig


def _expected_errors():
    """Exception classes whose message is a one-line answer for the user (no traceback)."""
    errors = [SceneError, LLVMNotFound, CLIError, OutputError]
    try:
        from facadebench.adjust.io import AdjustError
        from facadebench.detect.observations import ImageReadError, NothingDetectedError
        from facadebench.render.imageset import RenderError
        from facadebench.render.variant import VariantError
        from facadebench.study.distortion import DistortionConfigError
        from facadebench.study.evaluate import EvaluateError
        from facadebench.study.external import ExternalError
        from facadebench.study.paper import StudyConfigError
        from facadebench.study.verify import VerifyError

        errors += [
            RenderError,
            VariantError,
            AdjustError,
            EvaluateError,
            ExternalError,
            ImageReadError,
            NothingDetectedError,
            StudyConfigError,
            DistortionConfigError,
            VerifyError,
        ]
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
    t = Table(
        title=escape(
            f"scene {summary.scene}: {summary.n_targets} targets, distortion up to "
            f"{max([summary.corner_distortion_px, *(c.corner_distortion_px for c in summary.cameras)]):.1f} "
            "px at the image border"
        )
    )
    for col in (
        "station",
        "azimuth",
        "X0 [m]",
        "omega phi kappa [deg]",
        "visible",
        "dot radius [px]",
        "incidence [deg]",
    ):
        t.add_column(escape(col), justify="right")
    several = len(summary.cameras) > 1  # a station column "camera" only then: one body's table unchanged
    if several:
        t.add_column("camera")
    for s in summary.stations:
        t.add_row(
            s.name,
            f"{s.azimuth_deg:.0f}",
            " ".join(f"{x:.2f}" for x in s.X0_m),
            " ".join(f"{a:.2f}" for a in s.opk_deg),
            str(s.n_visible),
            f"{s.dot_radius_px[0]:.1f}-{s.dot_radius_px[1]:.1f}",
            f"{s.incidence_deg[0]:.0f}-{s.incidence_deg[1]:.0f}",
            *([s.camera] if several else []),
        )
    console.print(t)
    if summary.cameras:
        n = len(summary.cameras)
        b = Table(title=f"{n} camera bod{'y' if n == 1 else 'ies'}")
        for col in ("body", "name", "lens", "focal [mm]", "c [mm]", "sensor [px]", "pixel [µm]", "stations"):
            b.add_column(escape(col), justify="right" if "[" in col else "left")
        b.add_column(escape("distortion [px]"), justify="right")
        for c in summary.cameras:
            b.add_row(
                c.id,
                escape(c.name),
                escape(c.lens),
                f"{c.nominal_focal_mm:g}",
                f"{c.principal_distance_mm:.4g}",
                f"{c.width_px} × {c.height_px}",
                f"{1000 * c.pixel_pitch_mm:.4g}",
                ", ".join(c.stations) or "-",
                f"{c.corner_distortion_px:.1f}",
            )
        console.print(b)
    if summary.pairs:
        p = Table(title=f"{len(summary.pairs)} station pairs: actual convergence angle")
        p.add_column("fixed")
        p.add_column(escape("with: convergence [deg]"))
        by_fixed: dict[str, list[str]] = {}
        for a, b, ang in summary.pairs:
            by_fixed.setdefault(a, []).append(f"{b} {ang:.1f}")
        for a, items in by_fixed.items():
            p.add_row(a, ", ".join(items))
        console.print(p)


def cmd_scene(args: argparse.Namespace) -> int:
    from facadebench.scenes.scene import load_scene
    from facadebench.study.summary import summarize_scene

    scene = load_scene(args.scene)
    _print_summary(summarize_scene(scene, min_partners=args.min_partners))
    return 0


def cmd_targets(args: argparse.Namespace) -> int:
    from facadebench.scenes.codebook import RING_FAMILIES, write_sheet_svg
    from facadebench.scenes.scene import load_scene

    if args.scene:
        scene = load_scene(args.scene)
        family = RING_FAMILIES[scene.targets.family]
        ids = [int(i) for i in scene.targets.ids]
        radius_mm = args.dot_radius_mm or 1000.0 * scene.targets.dot_radius_m
    else:
        if args.family not in RING_FAMILIES:
            raise CLIError(
                f"--family {args.family!r}: unknown; choose one of {', '.join(sorted(RING_FAMILIES))}"
            )
        family = RING_FAMILIES[args.family]
        ids = list(range(1, family.n_codes + 1))
        radius_mm = args.dot_radius_mm or 5.0
    if args.ids:
        try:
            ids = [int(v) for v in args.ids.split(",") if v]
        except ValueError:
            raise CLIError(f"--ids {args.ids!r}: give comma-separated integers") from None
    bad = [i for i in ids if not 1 <= i <= family.n_codes]
    if bad:
        raise CLIError(f"--ids: target {bad[0]} is not in family {family.name} (ids 1-{family.n_codes})")
    check_output(args.output, option="-o", folder=False)
    path = write_sheet_svg(
        args.output,
        [family.code_for_id(i) for i in ids],
        family=family,
        dot_radius_mm=radius_mm,
        columns=args.columns,
    )
    print(f"{path}: {len(ids)} {family.name} targets, dot radius {radius_mm:g} mm (print at 100 %)")
    return 0


def _stderr_line(line: str) -> None:
    print(f"facadebench: {line}", file=sys.stderr)


def cmd_render(args: argparse.Namespace) -> int:
    from rich.console import Console

    from facadebench.render.imageset import render_image_set
    from facadebench.scenes.scene import load_scene

    check_output(args.output, option="-o", folder=True)
    scene = load_scene(args.scene)
    stations = [s for s in args.stations.split(",") if s] if args.stations else None
    res = render_image_set(
        scene,
        args.output,
        stations=stations,
        spp=args.spp,
        seed=args.seed,
        resolution_scale=args.scale,
        variant=args.variant,
        progress=not args.quiet,
        say=_stderr_line,
    )
    msg = f"{res.folder}: {len(res.rendered)} rendered, {len(res.skipped)} already there ({res.variant})"
    Console(stderr=True).print(escape(msg), highlight=False) if not args.quiet else None
    return 0


def cmd_family(args: argparse.Namespace) -> int:
    from rich.console import Console

    from facadebench.study.executor import DaskExecutor
    from facadebench.study.family import load_family, render_family

    check_output(args.output, option="-o", folder=True)
    family = load_family(args.file)  # every set's scene checked before anything renders
    ex = DaskExecutor(args.scheduler) if args.scheduler else None
    try:
        res = render_family(family, args.output, executor=ex, progress=not args.quiet, say=_stderr_line)
    finally:
        if ex is not None:
            ex.close()
    msg = f"{res.index}: {len(family.sets)} sets, {len(res.rendered)} rendered, {len(res.skipped)} already there"
    Console(stderr=True).print(escape(msg), highlight=False) if not args.quiet else None
    return 0


def cmd_adjust(args: argparse.Namespace) -> int:
    from rich.console import Console

    from facadebench.adjust.io import run_adjustment
    from facadebench.adjust.solver import SolverOptions

    if args.remove_blunders < 0:
        raise CLIError(f"--remove-blunders: a count >= 0, got {args.remove_blunders}")
    if not args.critical_w > 0:
        raise CLIError(f"--critical-w: a positive number, got {args.critical_w}")
    if args.output:
        check_output(args.output, option="-o", folder=True)
    else:
        check_output(Path(args.dir) / "adjustment", option="DIR (its adjustment/ folder)", folder=True)
    options = SolverOptions(
        weak=args.weak,
        critical_w=args.critical_w,
        remove_blunders=args.remove_blunders > 0,
        max_blunder_removals=max(args.remove_blunders, 1),
    )
    console = Console(stderr=True)
    say = None if args.quiet else (lambda m: console.print(escape(m), highlight=False))
    ap_prior = _ap_sigma_arg(args.ap_sigma)
    from facadebench.adjust.plots import PLOT_FILES, write_adjustment_plots

    plots_dir = Path(args.output) if args.output else Path(args.dir) / "adjustment"
    for name in PLOT_FILES:  # an earlier run's plots are not this one's (a failure writes none)
        (plots_dir / name).unlink(missing_ok=True)
    res = run_adjustment(
        args.dir,
        images=args.images,
        control=args.control,
        control_points=args.control_points,
        ap=args.ap,
        out=args.output,
        datum=args.datum,
        options=options,
        progress=say,
        accept_changed=args.accept_changed,
        ap_sigma=ap_prior,
        eccentricity=args.eccentricity,
    )
    write_adjustment_plots(plots_dir, critical_w=args.critical_w)
    if not args.quiet:
        for r in res.removed_observations():
            console.print(
                escape(f"removed as a blunder: {r['image']} target {r['target_id']}"), highlight=False
            )
        # the σ0 line came with the progress messages; the χ² test's verdict is the last line
        ch = res.chi2
        if ch is None:
            console.print(f"χ² test undefined (redundancy {res.redundancy_total})", highlight=False)
        else:
            lo, hi = ch.sigma0_interval
            verdict = "passed" if ch.passed else "FAILED"
            console.print(
                escape(
                    f"χ² test {verdict}: σ0 = {res.sigma0:.4f}, accepted range [{lo:.3f}, {hi:.3f}] at "
                    f"α = {ch.alpha:g}, p = {ch.p_value:.3g}"
                ),
                highlight=False,
                soft_wrap=True,
            )
    return 0


def _ap_sigma_arg(text: str | None) -> dict[str, float]:
    """``--ap-sigma k1_per_mm2=1e-4,decentering=1e-5`` -> ``{name: σ}`` (CLIError on bad input)."""
    out: dict[str, float] = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, eq, value = item.partition("=")
        try:
            sigma = float(value)
        except ValueError:
            sigma = math.nan
        if not eq or not name.strip() or not sigma >= 0:
            raise CLIError(
                f"--ap-sigma: {item.strip()!r}: give NAME=σ (a parameter or group of the lens "
                "model, σ >= 0 in its unit), e.g. k1_per_mm2=1e-4"
            )
        out[name.strip()] = sigma
    return out


def cmd_evaluate(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from facadebench.study import evaluate as ev

    console = Console()
    target = args.result
    truth_dir = args.truth
    if args.observations:
        if truth_dir is None:
            raise CLIError("--observations needs --truth IMAGE_SET")
        o = ev.evaluate_observations(target, truth_dir, accept_changed=args.accept_changed)
        console.print(
            escape(
                f"{target}: {o.n_found} of {o.n_truth_visible} visible targets found "
                f"({100 * o.detection_rate:.1f} %), {o.n_wrong_id} wrong identities; centre "
                f"error RMS {o.rms_px:.4f} px, bias ({o.bias_px[0]:+.4f}, {o.bias_px[1]:+.4f}) "
                f"px, max {o.max_px:.4f} px"
            )
        )
        return 0
    if args.free and args.no_align:
        raise CLIError("--free and --no-align contradict each other; give one")
    result = ev.evaluate_result(
        target,
        truth_folder=truth_dir,
        align=not args.no_align,
        free=args.free,
        accept_changed=args.accept_changed,
    )
    truth_dir = result.truth
    console.print(_evaluation_table(result))
    r = result.points
    if r is not None:
        t = Table(
            title=escape(
                f"{target}: {r.n_check} check points against the truth of {truth_dir}"
                + (" (aligned by a similarity)" if result.alignment != "none" else "")
            )
        )
        for c in ("", "X", "Y", "Z", "3-D"):
            t.add_column(c, justify="right")
        t.add_row(
            escape("true error RMSE [mm]"), *(f"{1e3 * v:.3f}" for v in r.rmse_m), f"{1e3 * r.rmse_3d_m:.3f}"
        )
        if r.mean_sigma_m is not None:
            t.add_row(
                escape("predicted σ RMS [mm]"),
                *(f"{1e3 * v:.3f}" for v in r.mean_sigma_m),
                f"{1e3 * r.mean_sp_m:.3f}",
            )
        console.print(t)
        console.print(
            f"max 3-D error {1e3 * r.max_3d_m:.3f} mm"
            + (
                f"; mean NEES {r.mean_nees:.2f} (3 for σ that match the errors)"
                if r.mean_nees is not None
                else ""
            )
        )
    written = ev.write_evaluation(result, args.output or ev.evaluation_folder(target))
    console.print(
        escape(f"wrote {written[0]}" + (f" and {len(written) - 1} plot(s)" if len(written) > 1 else ""))
    )
    if Path(target).is_dir() and (Path(target) / "adjustment.json").is_file():
        cam = ev.evaluate_camera(target, truth_dir, accept_changed=args.accept_changed)
        if cam is None:
            console.print(
                "camera: the adjustment's lens model differs from the truth's; "
                "no parameter-by-parameter comparison"
            )
        else:
            ct = Table(title=f"camera ({cam.model}) against the truth lens")
            for c in ("parameter", "treatment", "truth", "estimate", "σ", "error / σ"):
                ct.add_column(c, justify="right")
            for row in cam.rows:
                ct.add_row(
                    row["name"],
                    row["treatment"],
                    f"{row['truth']:.6g}",
                    f"{row['estimate']:.6g}",
                    "" if not row["sigma"] else f"{row['sigma']:.3g}",
                    "" if not math.isfinite(row["z"]) else f"{row['z']:+.2f}",
                )
            console.print(ct)
    return 0


def cmd_external(args: argparse.Namespace) -> int:
    from facadebench.study import external

    if args.tool == "colmap":
        r = external.run_colmap(
            args.dir, camera_model=args.camera_model, fix_intrinsics=args.fix_intrinsics, seed=args.seed
        )
    else:
        r = external.run_opencv(args.dir, flags=args.flags, observations=args.observations)
    print(external.summary_line(r))
    print(f"table: {Path(args.dir) / 'external.md'}")
    return 0 if r.row["ok"] else 1


def _evaluation_table(e):
    """The console table of an :class:`facadebench.study.evaluate.Evaluation`: figure, value, unit."""
    from rich.table import Table

    j = e.to_json()
    t = Table(title=escape(f"{e.result} ({e.kind}) against the truth of {e.truth}; alignment: {e.alignment}"))
    for c, just in (("figure", "left"), ("value", "right"), ("unit", "left")):
        t.add_column(c, justify=just)
    rows = [
        ("similarity scale (applied)", e.transform.scale, "", ".6f"),
        ("poses: images", j["poses"]["n_images"], "", "d"),
        ("poses: centre error RMS", j["poses"]["centre_rmse_mm"], "mm", ".3f"),
        ("poses: rotation error RMS", j["poses"]["rotation_rmse_deg"], "°", ".4f"),
        ("poses: scale error", j["poses"]["scale_error"], "relative", "+.2e"),
        ("intrinsics: projection difference RMS", j["intrinsics"]["proj_diff_rms_px"], "px", ".4f"),
        ("intrinsics: projection difference max", j["intrinsics"]["proj_diff_max_px"], "px", ".4f"),
        ("intrinsics: focal length error", j["intrinsics"]["focal_error_px"], "px", "+.3f"),
        ("points", j["points"]["n"], "", "d"),
        ("points: 3-D error RMS (by target id)", j["points"]["rmse_mm"], "mm", ".3f"),
        ("points: surface distance median", j["points"]["surface_distance_median_mm"], "mm", ".3f"),
        ("points: surface distance 95 %", j["points"]["surface_distance_p95_mm"], "mm", ".3f"),
        ("points: within 1 mm of the surface", j["points"]["fraction_within_1mm"], "fraction", ".3f"),
    ]
    for name, v, unit, fmt in rows:
        t.add_row(escape(name), "–" if v is None else format(v, fmt), unit)
    return t


def cmd_verify(args: argparse.Namespace) -> int:
    from facadebench.study.verify import verify_folder

    v = verify_folder(args.dir)
    for line in v.lines:
        print(line)
    print(v.summary())
    return 0 if v.ok else 1


def cmd_design(args: argparse.Namespace) -> int:
    """``facadebench design``: search (or with --evaluate score the scene's own networks)."""
    from rich.console import Console
    from rich.table import Table

    from facadebench.scenes.io import atomic_write_text
    from facadebench.scenes.scene import load_scene, scene_to_toml
    from facadebench.study import design as dz

    if args.sigma_px is not None and not args.sigma_px > 0:
        raise CLIError(f"--sigma-px: a positive number of pixels, got {args.sigma_px}")
    if not args.evaluate:
        if args.sigma_mm is None or not args.sigma_mm > 0:
            raise CLIError("--sigma-mm: give the required check-point σ in mm (> 0), e.g. --sigma-mm 1")
        if not 0 <= args.min_redundancy < 1:
            raise CLIError(f"--min-redundancy: a number in [0, 1), got {args.min_redundancy}")
        if args.max_images < 2:
            raise CLIError(f"--max-images: at least 2 (a network needs two images), got {args.max_images}")
        if args.max_control < dz.MIN_CONTROL_PER_IMAGE:
            raise CLIError(
                f"--max-control: at least {dz.MIN_CONTROL_PER_IMAGE} (each image is first oriented by a "
                f"resection from the control), got {args.max_control}"
            )
    check_output(args.output, option="-o", folder=True)
    scene = load_scene(args.scene)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    console = Console()
    try:
        model = dz.DesignModel(scene, sigma_px=args.sigma_px, ap=args.ap)
    except ValueError as e:
        raise CLIError(f"--ap: {e}") from None
    if args.evaluate:
        rows = dz.evaluate_scene_networks(model)
        dz.write_rows(out / "networks.csv", rows, dz.NETWORK_COLUMNS)
        console.print(escape(f"{out / 'networks.csv'}: {len(rows)} networks (station pairs x control cases)"))
        return 0
    region = dz.default_region(scene)
    try:
        if args.region:
            region = dz.parse_region(args.region, base=region)
        result = dz.search_designs(
            model,
            sigma_mm=args.sigma_mm,
            region=region,
            max_images=args.max_images,
            max_control=args.max_control,
            min_redundancy=args.min_redundancy,
        )
    except dz.DesignError as e:
        raise CLIError(f"{args.scene}: {e}") from None
    rows = [p.row(sigma_mm=args.sigma_mm, min_redundancy=args.min_redundancy) for p in result.pareto]
    dz.write_rows(out / "pareto.csv", rows, dz.PARETO_COLUMNS)
    dz.plot_pareto(out / "pareto.png", result)
    t = Table(title=escape(f"{scene.name}: Pareto front of {result.n_candidates} candidate networks"))
    for col in ("images", "control", "Sp RMS [mm]", "Sp worst [mm]", "min r", "blunder [mm]", "meets"):
        t.add_column(escape(col), justify="right")
    for r in rows:
        t.add_row(
            str(r["images"]),
            str(r["control_points"]),
            f"{r['predicted_sigma_rms_mm']:.3f}",
            f"{r['predicted_sigma_max_mm']:.3f}",
            f"{r['min_redundancy']:.3g}",
            f"{r['max_blunder_object_mm']:.3g}",
            "yes" if r["meets"] else "no",
        )
    console.print(t)
    precise = [p for p in result.pareto if p.meets(sigma_mm=args.sigma_mm)]
    if result.chosen is None and precise:
        b = max(precise, key=lambda p: p.min_redundancy)
        raise CLIError(
            f"--min-redundancy {args.min_redundancy:g}: unreachable with --sigma-mm {args.sigma_mm:g}; of the "
            f"designs that meet it the most reliable has {b.min_redundancy:.3g} ({b.design.images} images, "
            f"{dz.describe_geometry(b.design)}, {b.design.control_points} control points); allow more images "
            f"(--max-images); see {out / 'pareto.csv'}"
        )
    if result.chosen is None:
        b = result.best.row()
        raise CLIError(
            f"--sigma-mm {args.sigma_mm:g}: unreachable from the region; the best reachable is "
            f"{b['predicted_sigma_max_mm']:.3g} mm (worst check point) with {b['images']} images "
            f"({dz.describe_geometry(result.best.design)}) and "
            f"{b['control_points']} control points ({b['control_rule']}); see {out / 'pareto.csv'}"
        )
    chosen = result.chosen
    dscene, notes = dz.design_scene(scene, chosen.design)
    atomic_write_text(out / "design.toml", scene_to_toml(dscene))
    for n in notes:
        console.print(escape(f"note: {n}"))
    c = chosen.row()
    console.print(
        escape(
            f"{out / 'design.toml'}: {c['images']} images, {dz.describe_geometry(chosen.design)}, "
            f"{c['control_points']} control points "
            f"({c['control_rule']}): predicted Sp {c['predicted_sigma_rms_mm']:.3f} mm RMS, "
            f"{c['predicted_sigma_max_mm']:.3f} mm worst"
        ),
        highlight=False,
    )
    if args.verify:
        try:
            vrows, sigma0 = dz.verify_design(
                dscene,
                out / "verify",
                resolution_scale=args.verify_scale,
                spp=args.verify_spp,
                ap=args.ap,
                sigma_px=args.sigma_px,
                progress=not args.quiet,
            )
        except dz.DesignError as e:
            raise CLIError(str(e)) from None
        dz.write_rows(out / "verification.csv", vrows, dz.VERIFY_COLUMNS)
        v = Table(
            title=escape(
                f"verification at scale {args.verify_scale:g}, {args.verify_spp} spp (σ0 {sigma0:.2f})"
            )
        )
        for col in ("check points, RMS", "predicted [mm]", "achieved σ [mm]", "true error [mm]"):
            v.add_column(escape(col), justify="right")
        for r in vrows:
            v.add_row(
                r["figure"],
                f"{r['predicted_mm']:.3f}",
                f"{r['achieved_sigma_mm']:.3f}",
                f"{r['true_rmse_mm']:.3f}",
            )
        console.print(v)
    return 0


STUDIES = ("paper", "distortion")
DEMO_SCALE = 0.5
DEMO_SPP = 16


def _study_summary(result, console) -> None:
    from rich.table import Table

    from facadebench.scenes.scene import load_scene
    from facadebench.study.paper import aggregate_draws
    from facadebench.study.report import conclusions, verdict_word

    scene = load_scene(str(result.folder / "imageset" / "scene.toml"))
    t = Table(title="the paper's conclusions: reproduced?")
    t.add_column("#")
    t.add_column("claim")
    t.add_column("precision")
    t.add_column("accuracy")
    for c in conclusions(scene, aggregate_draws(list(result.rows))):
        v = {label.split(" ")[0]: ok for label, ok, _ in c["verdicts"]}
        t.add_row(
            str(c["n"]),
            escape(c["claim"][:70] + ("…" if len(c["claim"]) > 70 else "")),
            verdict_word(v.get("precision")),
            verdict_word(v.get("accuracy")),
        )
    console.print(t)
    n_fail = sum(1 for r in result.rows if not r["ok"])
    console.print(
        f"{len(result.rows)} adjustments, {n_fail} failed; time "
        + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())
    )
    console.print(escape(f"report: {result.report}"), highlight=False)


def cmd_study(args: argparse.Namespace) -> int:
    from rich.console import Console

    from facadebench.study.paper import StudyConfig, run_paper_study

    args.scene = args.scene or "paper"
    if args.surveys < 1:
        raise CLIError(f"--surveys: at least 1, got {args.surveys}")
    if args.replicates < 1:
        raise CLIError(f"--replicates: at least 1, got {args.replicates}")
    check_output(args.output, option="-o", folder=True)
    cfg = StudyConfig(
        scene=args.scene,
        resolution_scale=args.scale,
        spp=args.spp,
        cases=tuple(args.cases.split(",")) if args.cases else None,
        ap_modes=tuple(a.strip() for a in args.ap.split(",") if a.strip()),
        workers=args.workers,
        scheduler=args.scheduler,
        min_partners=args.min_partners,
        surveys=args.surveys,
        replicates=args.replicates,
        eccentricity=not args.no_eccentricity,
    )
    console = Console()
    res = run_paper_study(cfg, args.output, progress=not args.quiet, reference=args.reference)
    _study_summary(res, console)
    return _study_status(res)


def cmd_study_distortion(args: argparse.Namespace) -> int:
    """``facadebench study distortion``: every truth lens × candidate model (docs/distortion.md)."""
    from rich.console import Console

    from facadebench.study.distortion import QUICK, DistortionConfig, run_distortion_study

    check_output(args.output, option="-o", folder=True)
    base = dict(QUICK) if args.quick else {}
    if args.scene:  # a scene of one's own keeps its targets (--quick: its stations, spp, folds, views)
        base["scene"] = args.scene
        base.pop("target_grid", None)
    if args.spp is not None:  # one sample count for every truth
        base["spp"] = args.spp
        base.pop("traced_spp", None)
    if args.folds is not None:
        base["folds"] = args.folds
    if args.truth:
        base["truths"] = tuple(t.strip() for t in args.truth.split(",") if t.strip())
    if args.models:
        base["models"] = tuple(m.strip() for m in args.models.split(",") if m.strip())
    if args.cases:
        if "," in args.cases:
            raise CLIError("--cases: the distortion study uses one control case; name one (e.g. case1)")
        base["control"] = args.cases
    cfg = DistortionConfig(
        **base,
        resolution_scale=args.scale,
        eccentricity=not args.no_eccentricity,
        workers=args.workers,
        scheduler=args.scheduler,
    )
    res = run_distortion_study(cfg, args.output, progress=not args.quiet)
    console = Console()
    n_ok = sum(1 for r in res.rows if r["verdict"] == "adequate")
    console.print(
        f"{len(res.rows)} fits, {n_ok} adequate; {len(res.failures)} failed; wrote {res.folder / 'results.csv'} "
        f"and {res.report}"
    )
    for f in res.failures:
        print(
            f"facadebench: failed: {f['truth_lens']} {f.get('model') or ''}: {f['reason']}", file=sys.stderr
        )
    return 1 if res.failures else 0


def _study_status(result) -> int:
    """Exit status of a study: 1 (with the count on stderr) when any combination failed."""
    n_fail = sum(1 for r in result.rows if not r["ok"])
    if n_fail:
        print(
            f"facadebench: {n_fail} of {len(result.rows)} adjustments failed (listed in {result.report})",
            file=sys.stderr,
        )
        return 1
    return 0


def demo_reference() -> Path:
    """The full-resolution run the demo's report shows beside its own figures (package data:
    ``facadebench/study/data/reference_full_resolution``, with its command in its README)."""
    from importlib import resources

    return Path(str(resources.files("facadebench.study.data") / "reference_full_resolution"))


def demo_config() -> StudyConfig:
    """The demo: the paper study on the paper preset, at a resolution that makes it quick."""
    from facadebench.study.paper import StudyConfig

    return StudyConfig(scene="paper", resolution_scale=DEMO_SCALE, spp=DEMO_SPP)


def cmd_demo(args: argparse.Namespace) -> int:
    from rich.console import Console

    from facadebench.study.paper import run_paper_study

    console = Console()
    console.print(
        f"[bold]facadebench demo[/bold]: the paper study on the embedded default "
        f"(preset 'paper') at resolution scale {DEMO_SCALE}, {DEMO_SPP} spp: render 8 "
        "stations, detect, 25 pairs × 4 control cases × with/without APs, evaluate."
    )
    check_output(args.output, option="-o", folder=True)
    res = run_paper_study(demo_config(), args.output, progress=True, reference=demo_reference())
    _study_summary(res, console)
    return _study_status(res)


def _add_accept_changed(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--accept-changed",
        action="store_true",
        help="use input files that differ from the image set's manifest (knowingly)",
    )


def _lens_sensor(text: str):
    """``--sensor``: ``WxH@PITCH`` (pixels, mm) or a scene (preset name or TOML) whose camera it is."""
    import re

    from facadebench.camera import Sensor

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*@\s*([0-9.eE+-]+)\s*(mm)?\s*", text)
    if m:
        try:
            return Sensor(int(m[1]), int(m[2]), float(m[3]))
        except ValueError as e:
            raise CLIError(f"--sensor {text}: {e}") from None
    if re.fullmatch(r"[\d\sxX@.]+", text):
        raise CLIError(f"--sensor {text}: write WIDTHxHEIGHT@PITCH_MM, e.g. 6000x4000@0.0039, or a scene")
    from facadebench.scenes.scene import load_scene

    return load_scene(text).camera.sensor


def cmd_lens(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from facadebench.camera.lens_fit import lens_report
    from facadebench.formats.prescription import read_design
    from facadebench.study.lens import write_lens_report

    sensor = _lens_sensor(args.sensor)
    try:
        design = read_design(args.design)
        report = lens_report(design, sensor)
    except ValueError as e:  # an unknown design, a malformed file, a lens that cannot image
        raise CLIError(str(e)) from None
    console = Console()
    console.print(
        f"{design.name}: EFL {report.efl_mm:.4f} mm, BFD {report.bfd_mm:.4f} mm, "
        f"f/{design.f_number():.2f}, entrance pupil {design.entrance_pupil_z_mm:.3f} mm behind the first "
        f"vertex, {design.entrance_pupil_diameter_mm:.3f} mm across; chief rays pass to "
        f"{report.max_field_deg:.1f} deg; sensor {sensor.width_px}x{sensor.height_px}@{sensor.pixel_pitch_mm:g} mm, "
        + (
            f"corner at {report.corner_field_deg:.1f} deg"
            if math.isfinite(report.corner_field_deg)
            else "corners beyond the lens's coverage"
        )
    )
    if report.n_fitted < report.n_grid:
        console.print(
            f"{report.n_grid - report.n_fitted} of {report.n_grid} grid pixels lie beyond the coverage "
            "and are left out of the fits"
        )
    t = Table(title="chief-ray distortion (object at infinity)")
    for col in ("field [deg]", "distortion [%]", "rel. illumination"):
        t.add_column(col, justify="right")
    for a, d, i in zip(report.field_deg, report.distortion_percent, report.illumination):
        t.add_row(f"{a:.0f}", f"{d:+.3f}", f"{i:.3f}")
    console.print(t)
    f = Table(title="best noise-free fit of each model over the sensor")
    for col in ("model", "ap", "n_params", "rms [px]", "max [px]"):
        f.add_column(col, justify="right")
    for r in report.fits:
        f.add_row(r.model, r.ap, str(r.n_params), f"{r.rms_px:.4g}", f"{r.max_px:.4g}")
    console.print(f)
    for p in write_lens_report(report, args.output):
        console.print(f"wrote {p}")
    return 0


def _add_study_output_and_scene(p: argparse.ArgumentParser, *, scene_help: str) -> None:
    p.add_argument("-o", "--output", required=True, help="study folder (a rerun resumes)")
    p.add_argument("--scene", help=scene_help)


def _add_study_render(p: argparse.ArgumentParser, *, cases_help: str) -> None:
    p.add_argument("--scale", type=float, default=1.0, help="resolution scale of the sensor")
    p.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    p.add_argument("--cases", help=cases_help)


def _add_study_run(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-eccentricity",
        action="store_true",
        help="adjust the raw centres once (default: correct their eccentricity from a first "
        "adjustment and adjust again)",
    )
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        help="Dask scheduler address (tcp://host:8786): run the renders (one task per image) and the sweep there",
    )


def build_parser() -> argparse.ArgumentParser:
    from facadebench.study.clihelp import finish_help

    p = argparse.ArgumentParser(prog="facadebench", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"facadebench {facadebench.__version__}")
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    s = sub.add_parser("scene", help="load a scene (preset name or TOML) and print its design figures")
    s.add_argument("scene", help="preset name (paper, quick) or path of a scene .toml")
    s.add_argument(
        "--min-partners",
        type=int,
        default=1,
        help="a fixed station needs this many partners >= 10 deg further to the side (the paper: 3)",
    )
    s.set_defaults(func=cmd_scene)
    tg = sub.add_parser("targets", help="a printable SVG sheet of coded targets (a scene's, or a family's)")
    tg.add_argument("-o", "--output", required=True, help="SVG file to write")
    tg.add_argument("--scene", help="the targets of this scene (preset or .toml), at its dot radius")
    tg.add_argument("--family", default="ring12", help="without --scene: every code of this family")
    tg.add_argument("--ids", help="comma-separated target ids (default: all)")
    tg.add_argument(
        "--dot-radius-mm", type=float, help="dot radius on paper (default: the scene's, else 5 mm)"
    )
    tg.add_argument("--columns", type=int, default=4, help="targets per row of the sheet")
    tg.set_defaults(func=cmd_targets)
    r = sub.add_parser("render", help="render a scene into an image set folder (images + exact truth)")
    r.add_argument("scene", help="preset name (paper, quick) or path of a scene .toml")
    r.add_argument("-o", "--output", required=True, help="image set folder (created; a rerun resumes)")
    r.add_argument("--stations", help="comma-separated station names (default: all)")
    r.add_argument(
        "--scale",
        type=float,
        default=1.0,
        help="resolution scale of the sensor (0.25: a quarter of the pixels across)",
    )
    r.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, help="sampler seed (default: the scene's)")
    r.add_argument("--variant", help="Mitsuba variant (default: cuda_ad_rgb with a GPU, else llvm_ad_rgb)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_render)
    fm = sub.add_parser("family", help="a benchmark family: one image set per combination of a family file")
    fm.add_argument("file", help="family .toml (docs/formats.md, Family files)")
    fm.add_argument(
        "-o", "--output", required=True, help="folder for the sets and index.csv (a rerun resumes)"
    )
    fm.add_argument(
        "--scheduler",
        help="Dask scheduler address (tcp://host:8786): render one task per station image there "
        "(workers need the same install and must see the output folder)",
    )
    fm.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    fm.set_defaults(func=cmd_family)
    from facadebench.detect.cli import register as register_detect

    register_detect(sub)
    a = sub.add_parser("adjust", help="bundle adjustment of an image set's observations.csv")
    a.add_argument("dir", help="image set folder with observations.csv, camera_nominal.json, survey/")
    a.add_argument("--images", help="comma-separated image names (default: all observed)")
    a.add_argument("--control", help="named control case of DIR/scene.toml (e.g. case1)")
    a.add_argument(
        "--control-points",
        help="control-points CSV (default: DIR/survey/control_points.csv); "
        "with --control, the case's points are taken from it",
    )
    a.add_argument(
        "--ap",
        default="brown",
        help="additional parameters: none, brown, brown_full, opencv, opencv_full, all, "
        "auto (the model's groups, weak parameters removed one at a time), or group names "
        "like c,radial (default brown); for every camera body, or per body "
        "BODY=CHOICE,... (e.g. cam0=brown,tele=none; first a choice for the bodies not named: "
        "none,tele=auto)",
    )
    a.add_argument(
        "--ap-sigma",
        metavar="NAME=SIGMA,...",
        help="weak a-priori σ on camera parameters or groups (their unit), e.g. "
        "k3_per_mm6=1e-9,decentering_ext=1e-6: weighted observations of the nominal values; "
        "BODY:NAME=SIGMA for one camera body only (e.g. tele:c_mm=0.01)",
    )
    a.add_argument(
        "--datum",
        default="control",
        choices=("control", "free"),
        help="control: fixed by the control points; free: a free network (inner constraints)",
    )
    a.add_argument(
        "--remove-blunders",
        type=int,
        default=0,
        metavar="N",
        help="remove up to N observations flagged by Baarda's w-test, the worst first, "
        "adjusting again after each (default 0: flag only)",
    )
    a.add_argument(
        "--critical-w",
        type=float,
        default=3.29,
        help="critical value of the w-test (default 3.29: α0 = 0.001 two-sided)",
    )
    a.add_argument(
        "--weak",
        default="fail",
        choices=("fail", "drop"),
        help="a point seen by one image or an image with too few points: fail, "
        "or drop it with a warning (default: fail)",
    )
    a.add_argument(
        "--eccentricity",
        action="store_true",
        help="correct each centre's eccentricity bias from the adjustment and adjust again",
    )
    a.add_argument("-o", "--output", help="output folder (default DIR/adjustment)")
    _add_accept_changed(a)
    a.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    a.set_defaults(func=cmd_adjust)
    e = sub.add_parser("evaluate", help="compare a result with the truth of its image set")
    e.add_argument(
        "result",
        help="an adjustment folder, a points CSV (target_id,x_m,y_m,z_m[,sx_m,...]), "
        "a COLMAP model (text or binary: its folder), or (with --observations) an observations CSV",
    )
    e.add_argument("--truth", help="the image set with truth/ (default: the one the adjustment read)")
    e.add_argument(
        "--free", action="store_true", help="the adjustment's datum is free: align it by a similarity first"
    )
    e.add_argument(
        "--no-align",
        action="store_true",
        help="score the result's own datum as it is (its datum and scale errors show); default: a "
        "similarity on the camera centres, else on the target points (an adjustment: as its datum)",
    )
    e.add_argument("-o", "--output", help="folder for evaluation.json and its plots (default: beside RESULT)")
    e.add_argument(
        "--observations", action="store_true", help="RESULT is an observations CSV from a detector"
    )
    _add_accept_changed(e)
    e.set_defaults(func=cmd_evaluate)
    x = sub.add_parser(
        "external", help="run COLMAP or OpenCV on an image set and score them against its truth"
    )
    xs = x.add_subparsers(dest="tool", required=True)
    xc = xs.add_parser("colmap", help="pycolmap's pipeline (SIFT, exhaustive matching, incremental mapping)")
    xc.add_argument("dir", help="the image set")
    xc.add_argument(
        "--camera-model", help="COLMAP camera model (default SIMPLE_RADIAL), e.g. OPENCV, FULL_OPENCV"
    )
    xc.add_argument(
        "--fix-intrinsics",
        choices=("truth", "nominal"),
        help="hold the camera at the truth's or the nominal one",
    )
    xc.add_argument("--seed", type=int, default=0, help="pycolmap's random seed (default 0)")
    xo = xs.add_parser("opencv", help="cv2.calibrateCamera with the detected, surveyed targets")
    xo.add_argument("dir", help="the image set (with observations.csv: run detect first)")
    xo.add_argument(
        "--flags",
        nargs="*",
        default=[],
        metavar="FLAG",
        help="cv2.CALIB_* flags without the prefix, e.g. RATIONAL_MODEL FIX_K3 ZERO_TANGENT_DIST",
    )
    xo.add_argument("--observations", help="observations CSV (default DIR/observations.csv)")
    for xp in (xc, xo):
        xp.set_defaults(func=cmd_external)
    v = sub.add_parser(
        "verify", help="check an image set (its observations, adjustments) against the recorded hashes"
    )
    v.add_argument("dir", help="an image set, a study folder, or any folder holding them")
    v.set_defaults(func=cmd_verify)
    study = sub.add_parser(
        "study", help="run a study: render, detect, adjust, evaluate, tables, plots, report"
    )
    # one parser per study, with only its options (its --help lists no other study's)
    studies = study.add_subparsers(dest="name", required=True, metavar="STUDY")
    st = studies.add_parser(
        "paper", help="the paper study: 25 station pairs x 4 control cases x with and without APs"
    )
    sd = studies.add_parser("distortion", help="the distortion-model validation study (docs/distortion.md)")
    _add_study_output_and_scene(st, scene_help="preset name or scene .toml (default paper)")
    _add_study_output_and_scene(
        sd, scene_help="preset name or scene .toml (default paper; with --quick: quick)"
    )
    sd.add_argument(
        "--truth",
        help="truth lenses, comma-separated (default brown,opencv,wide-22mm@13.6,"
        "dgauss-50mm@scene,fisheye-10mm); a traced design is set to f/8 focused on the network, "
        "NAME[@F|@scene][:fN][:focus=D|inf] overrides",
    )
    sd.add_argument("--models", help="candidate models, comma-separated (default: every named candidate)")
    sd.add_argument(
        "--quick",
        action="store_true",
        help="the quick scene with 9 x 6 targets and views turned toward the sensor's corners, 16 spp "
        "(a traced truth 64), 3 folds (about 3 minutes)",
    )
    sd.add_argument("--folds", type=int, help="folds of the cross-validation by images (default 4)")
    _add_study_render(st, cases_help="comma-separated control cases (default: all of the scene)")
    _add_study_render(sd, cases_help="the one control case (default: the scene's first)")
    st.add_argument(
        "--ap",
        default="none,auto",
        help="AP modes, comma-separated: none, auto, brown, ... (default none,auto)",
    )
    st.add_argument(
        "--min-partners",
        type=int,
        default=3,
        help="a fixed station needs this many partners >= 10 deg further to the side",
    )
    st.add_argument(
        "--surveys",
        type=int,
        default=1,
        help="control surveys per adjustment: the image set's own and N-1 other draws of the "
        "survey noise; accuracy is averaged over them (default 1)",
    )
    st.add_argument(
        "--replicates",
        type=int,
        default=1,
        help="independent image sets: the measurement again with other sampler, sensor-noise and "
        "survey seeds (rendered and detected each); accuracy is averaged over them (default 1)",
    )
    for q in (st, sd):
        _add_study_run(q)
    st.add_argument(
        "--reference",
        metavar="STUDY_DIR",
        help="a recorded study folder (e.g. a full-resolution run) shown beside this run in the report",
    )
    for q in (st, sd):
        q.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    st.set_defaults(func=cmd_study)
    sd.set_defaults(func=cmd_study_distortion)
    ln = sub.add_parser(
        "lens", help="a real lens design: figures, plots, and the best fit of every lens model"
    )
    ln.add_argument(
        "design", help="a shipped design (wide-22mm, dgauss-50mm, telephoto-250mm, fisheye-10mm) or a CSV"
    )
    ln.add_argument(
        "--sensor",
        default="quick",
        help="WIDTHxHEIGHT@PITCH_MM (e.g. 6000x4000@0.0039) or a scene (default: quick)",
    )
    ln.add_argument("-o", "--output", required=True, help="folder for lens.json, lens_fit.csv and the plots")
    ln.set_defaults(func=cmd_lens)
    dz = sub.add_parser(
        "design", help="network design: the cheapest stations and control that meet an accuracy requirement"
    )
    dz.add_argument("scene", help="preset name or scene .toml (its stations and control cases are replaced)")
    dz.add_argument("--sigma-mm", type=float, help="required σ of the worst check point (3-D Sp), mm")
    dz.add_argument("--max-images", type=int, default=6, help="most images a design may use")
    dz.add_argument("--max-control", type=int, default=12, help="most control points a design may use")
    dz.add_argument(
        "--region",
        help="where stations may stand: azimuth=MIN:MAX,distance=MIN:MAX,height=MIN:MAX (deg, m); "
        "default azimuth 20-160, 0.5-1.5 x the scene's station distance, its station heights",
    )
    dz.add_argument(
        "--sigma-px",
        type=float,
        help="image noise σ per coordinate (px); default the detector's calibrated σ at each imaged dot size",
    )
    dz.add_argument(
        "--min-redundancy",
        type=float,
        default=0.0,
        help="a design must also have no redundancy number below this (e.g. 0.05: blunders detectable)",
    )
    dz.add_argument("--ap", default="none", help="self-calibration of the adjustment (as adjust --ap)")
    dz.add_argument("-o", "--output", required=True, help="folder for pareto.csv, pareto.png, design.toml")
    dz.add_argument(
        "--evaluate",
        action="store_true",
        help="score the scene's own station pairs x control cases (networks.csv)",
    )
    dz.add_argument(
        "--verify", action="store_true", help="render, detect, adjust and evaluate the chosen design"
    )
    dz.add_argument(
        "--verify-scale", type=float, default=0.25, help="resolution scale of the verification render"
    )
    dz.add_argument("--verify-spp", type=int, default=8, help="samples per pixel of the verification render")
    dz.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    dz.set_defaults(func=cmd_design)
    d = sub.add_parser("demo", help="the main job on the embedded default (what `make demo` runs)")
    d.add_argument("-o", "--output", default="out/demo", help="study folder (default out/demo)")
    d.set_defaults(func=cmd_demo)
    finish_help(sub)
    return p


class _SigintSeen:
    """While active (main thread only): SIGINT raises KeyboardInterrupt as usual and is
    remembered, so that an interrupt a library wraps in another exception (Dr.Jit does, when it
    lands in a Python plugin during a render) is still reported as an interrupt."""

    def __init__(self) -> None:
        self.seen = False
        self._old = None

    def _handler(self, signum, frame):
        self.seen = True
        raise KeyboardInterrupt

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line ``facadebench: warning: ...`` on stderr (no source line)."""
    print(f"facadebench: warning: {message}", file=sys.stderr)


def _subparsers_of(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """``{mode: parser}`` of a parser's sub-commands (empty without any)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _other_study_option(parser: argparse.ArgumentParser, argv: Sequence[str]) -> str | None:
    """For ``study NAME ... --OPT``: the one-line refusal of an option that only another study
    has (``--truth: an option of the distortion study only; ...``), else None (argparse reports
    any other bad option)."""
    if len(argv) < 2 or argv[0] != "study":
        return None
    studies = _subparsers_of(_subparsers_of(parser).get("study", parser))
    if argv[1] not in studies:
        return None
    own = set(studies[argv[1]]._option_string_actions)
    for token in argv[2:]:
        if token == "--":
            break
        opt = token.split("=", 1)[0]
        if not opt.startswith("--") or opt in own:
            continue
        others = [n for n, p in studies.items() if n != argv[1] and opt in p._option_string_actions]
        if others:
            return (
                f"{opt}: an option of the {' and '.join(others)} stud{'y' if len(others) == 1 else 'ies'} "
                f"only; drop it or run study {others[0]}"
            )
    return None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) > 1 and argv[0] == "study" and not argv[1].startswith("-") and argv[1] not in STUDIES:
        # one line, as every bad input (argparse would print its usage text)
        print(
            f"facadebench: study {argv[1]!r}: unknown study; choose one of {', '.join(STUDIES)}",
            file=sys.stderr,
        )
        return 2
    parser = build_parser()
    wrong = _other_study_option(parser, argv)
    if wrong is not None:
        print(f"facadebench: {wrong}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    with _SigintSeen() as sigint, warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return _run(args)
        except Exception:
            if sigint.seen:
                print("facadebench: interrupted", file=sys.stderr)
                return 130
            raise


def _run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except _expected_errors() as e:
        print(f"facadebench: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("facadebench: interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # the last resort: a write refused after the checks (read-only, full)
        print(f"facadebench: {os_error_message(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
