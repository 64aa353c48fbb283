"""The distortion study's results.csv: written and read back exactly, NaN as ``nan``."""

import math

import pytest

from facadebench.formats import FormatError
from facadebench.formats.distortion_results import (
    DISTORTION_RESULT_COLUMNS,
    read_distortion_results,
    write_distortion_results,
)


def test_round_trip_with_nan_and_refusal(tmp_path):
    row = {c.name: 0.125 for c in DISTORTION_RESULT_COLUMNS}
    row.update(truth_lens="brown", model="brown-k1k2", n_params=5, n_images=9, n_observations=143)
    row.update(insignificant_params="k3_per_mm6 p2_per_mm", verdict="inadequate: a, b", cv_rmse_px=math.nan)
    p = write_distortion_results(tmp_path / "results.csv", [row])
    (back,) = read_distortion_results(p)
    assert math.isnan(back.pop("cv_rmse_px"))
    assert back == {k: v for k, v in row.items() if k != "cv_rmse_px"}  # floats by repr: exact
    p.write_text(p.read_text().replace("brown-k1k2,5,", "brown-k1k2,five,"))
    with pytest.raises(FormatError, match="n_params"):
        read_distortion_results(p)
