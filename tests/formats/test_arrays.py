"""Named arrays (``.npz``, formats/arrays.py): the distortion study's detail.npz and its
working_grid.npz cache go through one writer (atomic) and one reader (strict)."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.formats import FormatError
from facadebench.formats.arrays import read_arrays, write_arrays


@pytest.mark.parametrize("compressed", [False, True])
def test_arrays_round_trip_exactly_and_leave_no_temporary_file(tmp_path, compressed):
    rng = np.random.default_rng(7)
    arrays = {"grid_px": rng.normal(size=(61, 2)), "names": np.array(["ST1", "ST1r90"]), "key": '{"a": 1}'}
    path = write_arrays(tmp_path / "a.npz", arrays, compressed=compressed)
    back = read_arrays(path, names=("grid_px", "key"))
    assert set(back) == set(arrays)
    np.testing.assert_array_equal(back["grid_px"], arrays["grid_px"])  # bit for bit
    assert back["names"].tolist() == ["ST1", "ST1r90"] and str(back["key"]) == '{"a": 1}'
    assert [p.name for p in tmp_path.iterdir()] == ["a.npz"]


def test_a_truncated_or_incomplete_archive_is_one_line_naming_the_file(tmp_path):
    path = write_arrays(tmp_path / "detail.npz", {"grid": np.zeros((4, 2)), "diff": np.ones((4, 2))})
    data = path.read_bytes()
    # half a file (what a non-atomic write interrupted would have left): refused, not a crash
    (tmp_path / "half.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError) as e:
        read_arrays(tmp_path / "half.npz")
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'half.npz'}: not a readable .npz archive") and "\n" not in msg
    assert msg.endswith("delete it and rerun to write it again")
    with pytest.raises(FormatError, match=r"detail\.npz: no array 'residual' \(it holds grid, diff\)"):
        read_arrays(path, names=("grid", "residual"))
    with pytest.raises(OSError):  # a missing file is the caller's cache miss, not a format error
        read_arrays(tmp_path / "none.npz")
