"""The thin CLI: one-line errors with non-zero exit codes, and the demo's real figures."""

import subprocess
import sys

import pytest

from facadebench.scenes.scene import load_scene
from facadebench.study.cli import main
from facadebench.study.summary import station_pairs, summarize_scene


def test_unknown_preset_is_one_line_and_exit_2(capsys):
    assert main(["scene", "no-such-preset"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("facadebench: no-such-preset: unknown preset") and "\n" not in err


def test_bad_scene_file_names_file_and_field(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text('[scene]\nname = "x"\ncolour = "red"\n')
    assert main(["scene", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"facadebench: {bad}: scene.colour: unknown key; check its spelling against docs/formats.md"


def test_console_script_runs_without_traceback(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "facadebench.study.cli", "scene", str(tmp_path / "x.toml")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no such file" in r.stderr


def test_paper_pairs_are_the_papers_25():
    scene = load_scene("paper")
    pairs = station_pairs(scene, min_partners=3)
    assert len(pairs) == 25
    per_fixed = {}
    for a, _ in pairs:
        per_fixed[a] = per_fixed.get(a, 0) + 1
    assert per_fixed == {"ST1": 7, "ST2": 6, "ST3": 5, "ST4": 4, "ST5": 3}
    s = summarize_scene(scene, min_partners=3)
    angles = {(a, b): ang for a, b, ang in s.pairs}
    # the actual convergence angle grows with the azimuth difference, and stays below it
    # (elevated cameras aimed at a recessed centre)
    assert 8.0 < angles[("ST1", "ST2")] < 10.0 and 60.0 < angles[("ST1", "ST8")] < 70.0


@pytest.mark.slow  # the paper study on a reduced grid, through the CLI (~25 s)
def test_demo_is_the_paper_study_and_prints_its_verdicts(capsys, tmp_path, monkeypatch):
    import dataclasses

    from facadebench.study import cli

    cfg = cli.demo_config()
    assert cfg.scene == "paper" and cfg.min_partners == 3 and cfg.ap_modes == ("none", "auto")
    # the demo's own run takes about a minute (docs/benchmarks.md); here a reduced grid of it
    monkeypatch.setattr(
        cli,
        "demo_config",
        lambda: dataclasses.replace(
            cfg, resolution_scale=0.5, spp=4, pairs=(("ST1", "ST5"), ("ST3", "ST5")), cases=("case1", "case4")
        ),
    )
    assert main(["demo", "-o", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "reproduced?" in out and "report:" in out
    report = (tmp_path / "demo" / "report.md").read_text()
    # the recorded full-resolution run beside the demo's figures: 6000 x 4000 px, 16 spp
    assert "## Beside a recorded reference run" in report and "6000 × 4000 px, 16 spp" in report


def test_unknown_study_is_one_line(capsys, tmp_path):
    assert main(["study", "nope", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "facadebench: study 'nope': unknown study; choose one of paper, distortion"


def test_targets_sheet_for_a_scene(tmp_path, capsys):
    import xml.etree.ElementTree as ET

    out = tmp_path / "sheet.svg"
    assert main(["targets", "-o", str(out), "--scene", "quick"]) == 0
    root = ET.parse(out).getroot()
    groups = [g for g in root.iter("{http://www.w3.org/2000/svg}g") if g.get("class") == "target"]
    assert sorted(int(g.get("data-id")) for g in groups) == list(range(1, 21))
    assert "dot radius 35 mm" in capsys.readouterr().out  # the scene's 0.035 m dots
    assert main(["targets", "-o", str(tmp_path / "x.svg"), "--ids", "1,999"]) == 2
    assert "target 999 is not in family ring12" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("study", "option", "owner"),
    [
        ("paper", "--truth", "distortion"),
        ("paper", "--quick", "distortion"),
        ("distortion", "--surveys", "paper"),
    ],
)
def test_another_studys_option_is_one_line_naming_it_and_the_study(capsys, tmp_path, study, option, owner):
    # each study has its own parser: an option of the other one is refused in one line that
    # names the option and the study it belongs to (not argparse's usage text)
    argv = ["study", study, "-o", str(tmp_path / "s"), option]
    if option != "--quick":
        argv.append("2" if option == "--surveys" else "brown")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"facadebench: {option}: an option of the {owner} study only; drop it or run study {owner}"
    assert not (tmp_path / "s").exists()  # refused before anything is made
