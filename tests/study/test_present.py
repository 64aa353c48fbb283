"""What a new user reads: units in brackets survive the tables, every flag's help shows its
default, and every verb's help ends with an example command."""

import argparse

from facadebench.study.cli import build_parser, main


def test_scene_table_prints_its_units(capsys, monkeypatch):
    # rich reads "[m]" as a style tag and drops it unless escaped; wide enough not to wrap a header
    monkeypatch.setenv("COLUMNS", "200")
    assert main(["scene", "quick"]) == 0
    out = capsys.readouterr().out
    for unit in ("X0 [m]", "[deg]", "dot radius [px]"):
        assert unit in out, unit


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subparsers")


def test_every_option_with_a_default_shows_it_and_every_verb_ends_with_an_example():
    verbs = _subparsers(build_parser())
    assert {"scene", "render", "detect", "adjust", "evaluate", "study", "demo"} <= set(verbs)
    # and every sub-mode of a verb (study paper, study distortion, external colmap, ...)
    modes = {}
    for name, sub in verbs.items():
        if any(isinstance(a, argparse._SubParsersAction) for a in sub._actions):
            modes.update({f"{name} {m}": p for m, p in _subparsers(sub).items()})
    assert {"study paper", "study distortion", "external colmap", "external opencv"} <= set(modes)
    for name, sub in {**verbs, **modes}.items():
        text = sub.format_help()
        last = [line for line in text.splitlines() if line.strip()][-1].strip()
        assert last.startswith("facadebench "), (name, last)
        for action in sub._actions:
            if action.default in (None, False, argparse.SUPPRESS) or action.help == argparse.SUPPRESS:
                continue
            flat = " ".join(text.split())
            shown = f"default: {action.default}" in flat or f"default {action.default}" in flat
            assert shown, (name, action.dest)


def test_quick_presets_comment_states_its_corner_distortion():
    import re
    from importlib import resources

    from facadebench.scenes.scene import load_scene
    from facadebench.study.summary import summarize_scene

    text = resources.files("facadebench.scenes.presets").joinpath("quick.toml").read_text()
    stated = [float(m) for m in re.findall(r"about (\d+(?:\.\d+)?) px in\s*#?\s*the corners", text)]
    assert len(stated) == 1, "the quick preset's comment states its corner distortion once"
    actual = summarize_scene(load_scene("quick"), min_partners=1).corner_distortion_px
    # the comment rounds to whole pixels
    assert abs(stated[0] - actual) < 1.0, (stated, actual)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """The long (else short) option strings of a parser, without --help and -o/--output."""
    out = set()
    for action in parser._actions:
        if action.option_strings and action.dest not in ("help", "output"):
            longs = [o for o in action.option_strings if o.startswith("--")]
            out.add((longs or action.option_strings)[0])
    return out


def _readme_row(command: str) -> str:
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    (row,) = [line for line in readme.splitlines() if line.startswith(f"| `{command}")]
    return row


def test_each_study_has_its_own_options_and_the_readme_lists_them():
    import re

    studies = _subparsers(_subparsers(build_parser())["study"])
    assert set(studies) == {"paper", "distortion"}
    paper, distortion = _options(studies["paper"]), _options(studies["distortion"])
    # each study's --help lists its own options only: none labelled for the other study
    assert {"--truth", "--models", "--quick", "--folds"} <= distortion - paper
    assert {"--ap", "--min-partners", "--surveys", "--replicates", "--reference"} <= paper - distortion
    for name, sub in studies.items():
        text = sub.format_help()
        other = "paper" if name == "distortion" else "distortion"
        assert f"{other}:" not in text, (name, text)
        # the README's row of the study names exactly the options of its --help
        row = _readme_row(f"facadebench study {name} -o DIR")
        listed = set(re.findall(r"`(--?[a-z][a-z-]*)", row)) - {"-o"}
        actions = [
            a.option_strings for a in sub._actions if a.option_strings and a.dest not in ("help", "output")
        ]
        assert [o for o in actions if not listed & set(o)] == [], name  # each option in the README
        assert listed <= {o for opts in actions for o in opts}, name  # and nothing else
