"""A failed combination is listed in the paper report's "Failed adjustments" section with its
cause, and left out of the tables and the conclusions (issue #16, item 2)."""

from __future__ import annotations

import math

import pytest

from facadebench.scenes.scene import load_scene
from facadebench.study.paper import StudyConfig, build_tables
from facadebench.study.report import conclusions, write_report


def _row(other: str, daz: float, *, ok: bool, value_m: float, reason: str = "") -> dict:
    return {
        "fixed": "ST1",
        "other": other,
        "azimuth_difference_deg": daz,
        "convergence_deg": daz,
        "case": "case1",
        "ap": "none",
        "ok": ok,
        "reason": reason,
        "sp_m": value_m,
        "rmse_3d_m": value_m,
    } | {k: value_m / math.sqrt(3) for k in ("sx_m", "sy_m", "sz_m", "rmse_x_m", "rmse_y_m", "rmse_z_m")}


pytestmark = pytest.mark.slow  # each writes the report's figures (several seconds)

REASON = "adjustment failed: stalled, not converged: the cost could still fall"


def test_a_failed_combination_is_listed_and_left_out_of_the_tables(tmp_path):
    # the failed row carries 850 mm (the stalled run of the issue): were it counted, its
    # table-2 line (azimuth difference 20°) would read 8500 (10⁻⁴ m) and count one pair
    rows = [
        _row("ST2", 10.0, ok=True, value_m=3e-4),
        _row("ST3", 20.0, ok=False, value_m=0.85, reason=REASON),
    ]
    tables = build_tables(rows, ("case1",), ("none",))
    header, lines = tables["table2_case1_mean"]
    by_daz = {ln[0]: dict(zip(header, ln)) for ln in lines}
    assert by_daz[10]["n pairs"] == 1 and by_daz[10]["rmse_noap"] == "3.000"
    assert by_daz[20]["n pairs"] == 0 and by_daz[20]["rmse_noap"] == "—" and by_daz[20]["sp_noap"] == "—"
    cells = [c for _, ls in tables.values() for ln in ls for c in ln]
    assert "8500.000" not in cells  # the failed run's 0.85 m appears in no table
    assert conclusions(load_scene("quick"), rows[1:]) == []  # no ok row: no conclusion drawn
    scene = load_scene("quick")
    report = write_report(tmp_path, scene, rows, tables, config=StudyConfig(), seconds={"adjust": 1.0})
    text = report.read_text()
    assert "## Failed adjustments" in text
    assert "1 of the 2 combinations failed" in text
    assert f"- ST1/ST3 case1 APs none: {REASON}" in text


def test_no_failure_section_when_every_combination_converged(tmp_path):
    rows = [_row("ST2", 10.0, ok=True, value_m=3e-4)]
    tables = build_tables(rows, ("case1",), ("none",))
    text = write_report(
        tmp_path, load_scene("quick"), rows, tables, config=StudyConfig(), seconds={}
    ).read_text()
    assert "## Failed adjustments" not in text and "0 of the 1 combinations failed" in text
