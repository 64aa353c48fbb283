"""Lens prescriptions (formats/prescription.py): the shipped designs read, a round trip is exact,
and every kind of bad row ends in one line naming the file, the line and the column."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.camera.optics import DESIGN_NAMES
from facadebench.formats import FormatError
from facadebench.formats.prescription import read_design as design
from facadebench.formats.prescription import read_prescription, write_prescription

HEAD = "# a test lens\nradius_mm,thickness_mm,ior_after,aperture_diameter_mm\n"
FRONT = "50,5,1.5,20\n-50,2,1,20\n"


def test_the_four_shipped_designs_read_with_their_sources():
    assert DESIGN_NAMES == ("dgauss-50mm", "fisheye-10mm", "telephoto-250mm", "wide-22mm")
    for name in DESIGN_NAMES:
        d = design(name)
        assert "Modern Lens Design" in d.source and d.name == name
        assert d.ior_after[d.stop_index] == 1.0  # the stop is in air


def test_round_trip_is_exact(tmp_path):
    p = design("wide-22mm")
    out = write_prescription(tmp_path / "lens.csv", p)
    q = read_prescription(out)
    for f in ("radius_mm", "thickness_mm", "ior_after", "aperture_diameter_mm"):
        np.testing.assert_array_equal(getattr(q, f), getattr(p, f))
    assert (q.stop_index, q.source) == (p.stop_index, p.source)


def _error(path, text):
    path.write_text(text)
    with pytest.raises(FormatError) as e:
        read_prescription(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    return msg[len(str(path)) + 2 :]


@pytest.mark.parametrize(
    "text, expected",
    [
        (HEAD + "50,5,1.5,20\n-50,2,x,20\n0,0,0,10\n", "line 4: ior_after: not a number: 'x'"),
        (HEAD + "50,5,1.5\n", "line 3: 3 fields, the header has 4"),
        (HEAD + "50,5,1.5,20\n-50,2,1,20\n", "ior_after: exactly one row must be the aperture stop"),
        (HEAD + "50,5,1.5,20\n0,2,0,20\n0,0,0,10\n", "ior_after: exactly one row must be the aperture stop"),
        (HEAD + "50,5,0.5,20\n-50,2,1,20\n0,0,0,10\n", "line 3: ior_after: must be >= 1"),
        (HEAD + "5,5,1.5,20\n-50,2,1,20\n0,0,0,10\n", "line 3: aperture_diameter_mm: 20.0 is wider"),
        (HEAD + "50,5,1.5,20\n-50,2,1,20\n7,0,0,10\n", "line 5: radius_mm: the aperture stop is flat"),
        (HEAD + FRONT + "0,2,0,10\n-80,0,1.5,20\n", "line 6: ior_after: the image space is air"),
        (HEAD + FRONT + "0,2,0,10\n-80,3,1,20\n", "line 6: thickness_mm: the last row's thickness"),
        (HEAD + FRONT + "0,2,0,10\n-80,0,1,-2\n", "line 6: aperture_diameter_mm: must be > 0"),
        (HEAD + "50,-5,1.5,20\n-50,2,1,20\n0,0,0,10\n", "line 3: thickness_mm: must be >= 0"),
        (HEAD + "50,5,1.5,20\n0,2,0,10\n-80,0,1,20\n", "line 4: ior_after: the stop must be in air"),
        (HEAD.replace("ior_after", "n") + "50,5,1.5,20\n", "line 2: missing column 'ior_after'"),
    ],
)
def test_bad_rows_name_file_line_and_column(tmp_path, text, expected):
    assert _error(tmp_path / "lens.csv", text).startswith(expected)


def test_unknown_design_names_the_shipped_ones():
    with pytest.raises(
        ValueError, match=r"unknown lens design 'wide-24mm'; the shipped designs are dgauss-50mm"
    ):
        design("wide-24mm")


def test_a_prescription_reads_into_the_one_record_of_a_design(tmp_path):
    # one record of a lens design's surfaces: the file reads into camera.optics.Design (no
    # second dataclass holding the same surfaces, no copy from one into the other)
    from facadebench.camera.optics import Design
    from facadebench.formats import prescription

    path = write_prescription(tmp_path / "lens.csv", design("dgauss-50mm"))
    d = read_prescription(path, name="mine")
    assert type(d) is Design and d.name == "mine"
    assert type(design(str(path))) is Design and design(str(path)).name == str(path)
    assert not hasattr(prescription, "Prescription") and not hasattr(Design, "from_prescription")
