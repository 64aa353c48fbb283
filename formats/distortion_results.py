"""The distortion study's ``results.csv`` (docs/distortion.md): one row per (truth lens,
model) fit, written by :func:`facadebench.study.distortion.run_distortion_study`. Lengths of
the check points in mm, projection differences in px; a statistic that could not be computed
is ``nan``."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .table import Column, read_table

__all__ = ["DISTORTION_RESULT_COLUMNS", "read_distortion_results", "write_distortion_results"]

_STR = ("truth_lens", "model", "insignificant_params", "verdict")
_INT = ("n_params", "n_images", "n_observations")

#: the columns, in the file's order
DISTORTION_RESULT_COLUMNS = tuple(
    Column(n, "str") if n in _STR else Column(n, "int") if n in _INT else Column(n, empty_nan=True)
    for n in (
        "truth_lens",
        "model",
        "n_params",
        "n_images",
        "n_observations",
        "sigma0",
        "chi2_p",
        "check_rmse_mm",
        "check_nees",
        "proj_diff_rms_px",
        "proj_diff_max_px",
        "proj_diff_hull_rms_px",
        "proj_diff_hull_max_px",
        "fit_floor_rms_px",
        "noncentral_floor_rms_px",
        "proj_diff_distance_m",
        "pattern_p",
        "aic",
        "bic",
        "cv_rmse_px",
        "max_abs_correlation",
        "insignificant_params",
        "verdict",
    )
)


def _cell(v: Any) -> Any:
    if v is None:
        return "nan"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return v


def write_distortion_results(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write the rows (dicts with at least the columns' keys) atomically; returns the path."""
    from facadebench.scenes.io import atomic_write_csv

    names = [c.name for c in DISTORTION_RESULT_COLUMNS]
    return atomic_write_csv(Path(path), names, [[_cell(r.get(n)) for n in names] for r in rows])


def read_distortion_results(path: str | os.PathLike) -> list[dict]:
    """The rows of a distortion study's ``results.csv`` as dicts keyed by the column names
    (numbers as int / float, NaN where not computed). Raises
    :class:`~facadebench.formats.FormatError` naming the file and the field."""
    t = read_table(path, DISTORTION_RESULT_COLUMNS)
    return [{name: t.values[name][i] for name in t.values} for i in range(len(t))]
