"""Strict readers: every kind of bad input ends in one line naming the file, the line and the
column; files with the old column names read to the same records as with the new ones."""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.formats import FormatError
from facadebench.formats.colmap import ColmapModel, ColmapModelCamera, read_colmap_points, write_colmap_model
from facadebench.formats.control_points import ControlPoints, read_control_points, write_control_points
from facadebench.formats.image_points import read_image_points
from facadebench.formats.observations import read_observations
from facadebench.formats.points import PointSet, read_points, write_points
from facadebench.formats.residuals import read_residuals
from facadebench.formats.targets import read_targets

OBS = "image,target_id,col_px,row_px,sigma_px\n"
CTRL = "target_id,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m\n"


def _error(reader, path, text: str | bytes, *, encoding=True) -> str:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    with pytest.raises(FormatError) as e:
        reader(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: "), msg
    return msg[len(str(path)) + 2 :]


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", "empty file; expected a header image,target_id,col_px,row_px,sigma_px"),
        ("image,target_id,col_px,row_px\nA,1,2,3\n", "line 1: missing column 'sigma_px'; expected"),
        (
            OBS.replace("col_px", "col_px,col_px") + "A,1,2,2,3,0.1\n",
            "line 1: col_px: the column appears twice",
        ),
        (OBS + "A,1,2,3\n", "line 2: 4 fields, the header has 5"),
        (OBS + "A,1,2,3,0.1,9\n", "line 2: 6 fields, the header has 5"),
        (OBS + "A,x,2,3,0.1\n", "line 2: target_id: not an integer: 'x'"),
        (OBS + "A,1,2,3,0.1\nA,1,abc,3,0.1\n", "line 3: col_px: not a number: 'abc'"),
        (OBS + "A,1,inf,3,0.1\n", "line 2: col_px: must be finite, got 'inf'"),
        (OBS + "A,1,2,nan,0.1\n", "line 2: row_px: must be finite, got 'nan'"),
        (OBS + "A,1,2,3,0\n", "line 2: sigma_px: must be > 0, got '0'"),
        (OBS + ",1,2,3,0.1\n", "line 2: image: empty"),
        (OBS + "A,1,2,3,0.1\n\nA,1,4,5,0.1\n", "line 4: target 1 in image A appears twice (first on line 2)"),
        (b"image,target_id,col_px,row_px,sigma_px\nA,1,2,3,0.1\xff\n", "not a UTF-8 text file"),
    ],
)
def test_observations_errors(tmp_path, text, expected):
    assert _error(read_observations, tmp_path / "observations.csv", text).startswith(expected)


def test_missing_file_and_folder(tmp_path):
    for reader in (read_observations, read_control_points, read_points, read_residuals, read_targets):
        with pytest.raises(FormatError, match=f"^{tmp_path / 'nope.csv'}: no such file$"):
            reader(tmp_path / "nope.csv")
        with pytest.raises(FormatError, match="is a folder, not a file$"):
            reader(tmp_path)
    with pytest.raises(FormatError, match=r"no COLMAP model \(cameras, images, points3D as .txt or .bin\)"):
        read_colmap_points(tmp_path)


def test_control_point_errors(tmp_path):
    p = tmp_path / "control_points.csv"
    assert _error(read_control_points, p, CTRL + "1,0,0,0,0.001,0.001,-0.001\n") == (
        "line 2: sigma_z_m: must be >= 0, got '-0.001'"
    )
    assert _error(read_control_points, p, CTRL + "1,0,0,0,0,0,0\n1,1,1,1,0,0,0\n").startswith(
        "line 3: target 1 appears twice (first on line 2)"
    )
    # the old and the new name of one column: which to take is ambiguous
    both = "target_id,x_m,y_m,z_m,sx_m,sigma_x_m,sigma_y_m,sigma_z_m\n1,0,0,0,0,0,0,0\n"
    assert _error(read_control_points, p, both).startswith(
        "line 1: sx_m: an old name of sigma_x_m, given next to sigma_x_m; keep one"
    )


def test_point_errors(tmp_path):
    p = tmp_path / "points.csv"
    base = "target_id,x_m,y_m,z_m"
    assert _error(read_points, p, f"{base},sigma_x_m,sigma_y_m\n1,0,0,0,1,1\n").startswith(
        "line 1: missing column 'sigma_z_m'; sigma_x_m is given"
    )
    assert _error(read_points, p, f"{base},cxy_m2,cxz_m2,cyz_m2\n1,0,0,0,0,0,0\n").startswith(
        "line 1: missing column 'sigma_x_m'; covariances need the σ columns"
    )
    assert _error(read_points, p, f"{base},role\n1,0,0,0,surveyed\n") == (
        "line 2: role: must be control or check, got 'surveyed'"
    )
    assert _error(read_points, p, f"{base}\n1,0,0,0\n2,0,x,0\n") == "line 3: y_m: not a number: 'x'"


def test_truth_files_refuse_unknown_columns(tmp_path):
    t = "target_id,code,x_m,y_m,z_m,nx,ny,nz,dot_radius_m,colour\n1,1,0,0,0,0,0,1,0.01,red\n"
    assert _error(read_targets, tmp_path / "targets.csv", t).startswith("line 1: colour: unknown column")
    ip = "image,target_id,col_px,row_px,visible,incidence_deg,dot_radius_px,dot_minor_px,range_m\n"
    assert _error(read_image_points, tmp_path / "ip.csv", ip + "A,1,2,3,yes,10,3,2,5\n") == (
        "line 2: visible: must be 0 or 1, got 'yes'"
    )


def test_colmap_errors(tmp_path):
    """A malformed model is refused in one line naming its folder (pycolmap's reader)."""
    model = ColmapModel(
        cameras=(ColmapModelCamera(1, "PINHOLE", 640, 480, (500.0, 500.0, 320.0, 240.0)),),
        images=(),
        point_id=np.array([1], np.int64),
        xyz_m=np.zeros((1, 3)),
        rgb=np.full((1, 3), 255, np.int64),
        error_px=np.zeros(1),
        tracks=((),),
    )
    write_colmap_model(tmp_path, model)
    (tmp_path / "points3D.txt").write_text("1 0 y 0 255 255 255 0\n")
    with pytest.raises(FormatError) as e:
        read_colmap_points(tmp_path)
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path}: not a readable COLMAP model: ") and "\n" not in msg


def test_old_control_point_names_read_the_same(tmp_path):
    cp = ControlPoints(
        target_id=np.array([3, 1]),
        xyz_m=np.array([[1.5, 2.0, 0.25], [0.1, 0.2, 0.3]]),
        sigma_m=np.full((2, 3), 1e-3),
    )
    new = write_control_points(tmp_path / "new.csv", cp)
    old = tmp_path / "old.csv"
    text = new.read_text()
    assert text.startswith(CTRL)
    old.write_text(text.replace("sigma_x_m,sigma_y_m,sigma_z_m", "sx_m,sy_m,sz_m", 1))
    a, b = read_control_points(new), read_control_points(old)
    for f in ("target_id", "xyz_m", "sigma_m"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_old_point_names_read_the_same(tmp_path):
    pts = PointSet(
        ids=np.array([1, 2]),
        xyz_m=np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]),
        sigma_m=np.array([[1e-3, 2e-3, 3e-3], [4e-3, 5e-3, 6e-3]]),
        cov_m2=np.array([np.diag([1e-6, 4e-6, 9e-6]), np.diag([16e-6, 25e-6, 36e-6])]),
        roles=np.array(["control", "check"]),
    )
    new = write_points(tmp_path / "points.csv", pts)
    header = new.read_text().splitlines()[0]
    assert header == "target_id,x_m,y_m,z_m,sigma_x_m,sigma_y_m,sigma_z_m,sp_m,role,cxy_m2,cxz_m2,cyz_m2"
    old = tmp_path / "old.csv"  # the header facadebench wrote before the names were unified
    old.write_text(new.read_text().replace("sigma_x_m,sigma_y_m,sigma_z_m", "sx_m,sy_m,sz_m", 1))
    a, b = read_points(new), read_points(old)
    for f in ("ids", "xyz_m", "sigma_m", "cov_m2", "roles"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_a_spreadsheet_byte_order_mark_is_read(tmp_path):
    p = tmp_path / "control_points.csv"
    p.write_bytes(("\ufeff" + CTRL + "4,1.5,2.5,3.5,0.001,0.002,0.003\n").encode("utf-8"))
    cp = read_control_points(p)
    assert cp.target_id.tolist() == [4] and cp.sigma_m.tolist() == [[0.001, 0.002, 0.003]]


def test_colmap_track_without_its_image_point_is_refused(tmp_path):
    model = ColmapModel(
        cameras=(ColmapModelCamera(1, "PINHOLE", 640, 480, (500.0, 500.0, 320.0, 240.0)),),
        images=(),
        point_id=np.array([1], np.int64),
        xyz_m=np.zeros((1, 3)),
        rgb=np.full((1, 3), 255, np.int64),
        error_px=np.zeros(1),
        tracks=(((1, 0),),),
    )
    with pytest.raises(
        ValueError, match="point 1: its track names point 0 of image 1, which the model's images"
    ):
        write_colmap_model(tmp_path, model)
    assert not any(tmp_path.iterdir())  # nothing written
