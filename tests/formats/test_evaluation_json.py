"""``evaluation.json`` (formats.evaluation): written with every required key, a non-finite
figure as null, read back strictly."""

import json

import pytest

from facadebench.formats.evaluation import REQUIRED_KEYS, read_evaluation_json, write_evaluation_json
from facadebench.formats.table import FormatError


def _doc():
    doc: dict = {}
    for key in REQUIRED_KEYS:
        *parents, last = key.split(".")
        node = doc
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = None
    doc["alignment"] = "none"
    doc["poses"]["centre_rmse_mm"] = 1.25
    doc["intrinsics"]["proj_diff_rms_px"] = float("nan")
    return doc


def test_round_trip_with_null_for_a_non_finite_figure(tmp_path):
    p = write_evaluation_json(tmp_path / "evaluation.json", _doc())
    back = read_evaluation_json(p)
    assert back["poses"]["centre_rmse_mm"] == 1.25 and back["intrinsics"]["proj_diff_rms_px"] is None
    assert "NaN" not in p.read_text()  # valid JSON for any reader


def test_a_missing_key_or_alignment_is_refused_in_one_line(tmp_path):
    doc = _doc()
    del doc["points"]["surface_distance_p95_mm"]
    with pytest.raises(ValueError, match="missing key 'points.surface_distance_p95_mm'"):
        write_evaluation_json(tmp_path / "e.json", doc)
    (tmp_path / "e.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=r"e\.json: points\.surface_distance_p95_mm: missing"):
        read_evaluation_json(tmp_path / "e.json")
    doc = _doc()
    doc["alignment"] = "icp"
    (tmp_path / "e.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="alignment: 'icp' is none of"):
        read_evaluation_json(tmp_path / "e.json")
