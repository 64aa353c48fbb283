"""``evaluation.json``: the figures ``facadebench evaluate`` scored (docs/evaluate.md).

:func:`write_evaluation_json` checks that the document has every key of :data:`REQUIRED_KEYS`
(``null`` where a figure does not apply) and writes it atomically; :func:`read_evaluation_json`
reads one back strictly (a comparison table of several tools reads them so).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from facadebench.scenes.io import atomic_write_text, read_json

from .table import FormatError

__all__ = ["EVALUATION_FILE", "REQUIRED_KEYS", "write_evaluation_json", "read_evaluation_json"]

#: the file's name, beside the result or in ``evaluate -o DIR``
EVALUATION_FILE = "evaluation.json"
#: the keys every evaluation.json holds (dotted paths; the value may be null)
REQUIRED_KEYS = (
    "result",
    "kind",
    "truth",
    "alignment",
    "poses.n_images",
    "poses.centre_rmse_mm",
    "poses.rotation_rmse_deg",
    "poses.scale_error",
    "intrinsics.proj_diff_rms_px",
    "intrinsics.proj_diff_max_px",
    "intrinsics.focal_error_px",
    "points.n",
    "points.rmse_mm",
    "points.surface_distance_median_mm",
    "points.surface_distance_p95_mm",
)
_ALIGNMENTS = ("similarity_on_centres", "similarity_on_points", "none")


def _missing(doc: Mapping[str, Any]) -> str | None:
    for key in REQUIRED_KEYS:
        node: Any = doc
        for part in key.split("."):
            if not isinstance(node, Mapping) or part not in node:
                return key
            node = node[part]
    return None


def _finite(x: Any) -> Any:
    """``x`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(x, Mapping):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_evaluation_json(path: str | os.PathLike, doc: Mapping[str, Any]) -> Path:
    """Write ``doc`` as ``evaluation.json`` at ``path`` atomically, a non-finite number as
    null; ValueError when it lacks a key of :data:`REQUIRED_KEYS` or names an unknown
    ``alignment`` (a writer's bug)."""
    key = _missing(doc)
    if key is not None:
        raise ValueError(f"{path}: evaluation: missing key {key!r}")
    if doc["alignment"] not in _ALIGNMENTS:
        raise ValueError(f"{path}: alignment: {doc['alignment']!r} is none of {', '.join(_ALIGNMENTS)}")
    return atomic_write_text(path, json.dumps(_finite(doc), indent=2, allow_nan=False) + "\n")


def read_evaluation_json(path: str | os.PathLike) -> dict[str, Any]:
    """Read an ``evaluation.json``; :class:`FormatError` (one line naming the file and the
    key) when it is no JSON object with every key of :data:`REQUIRED_KEYS`."""
    p = Path(path)
    doc = read_json(p, error=FormatError)
    if not isinstance(doc, dict):
        raise FormatError(f"{p}: expected a JSON object (an evaluation.json of facadebench evaluate)")
    key = _missing(doc)
    if key is not None:
        raise FormatError(f"{p}: {key}: missing; write it again with facadebench evaluate")
    if doc["alignment"] not in _ALIGNMENTS:
        raise FormatError(f"{p}: alignment: {doc['alignment']!r} is none of {', '.join(_ALIGNMENTS)}")
    return doc
