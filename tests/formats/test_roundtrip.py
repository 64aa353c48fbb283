"""Every writer of facadebench.formats and its reader: what is written reads back to the same
record (repr floats: exactly; the adjustment's points and residuals: to 10 significant
digits, what their writer keeps)."""

from __future__ import annotations

import dataclasses
import string

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from facadebench.camera import BrownLens, OpenCVLens, Sensor
from facadebench.formats.cameras import camera_entry, read_camera_file, write_camera_file
from facadebench.formats.colmap import (
    COLMAP_FILES,
    ColmapModel,
    ColmapModelCamera,
    ColmapModelImage,
    read_colmap_model,
    read_colmap_points,
    write_colmap_model,
)
from facadebench.formats.control_points import ControlPoints, read_control_points, write_control_points
from facadebench.formats.image_points import ImagePoints, read_image_points, write_image_points
from facadebench.formats.observations import (
    Observation,
    ObservationTable,
    read_observations,
    write_observations,
)
from facadebench.formats.points import PointSet, read_points, write_points
from facadebench.formats.residuals import Residuals, read_residuals, write_residuals
from facadebench.formats.targets import Targets, read_targets, write_targets

FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
POSITIVE = st.floats(min_value=1e-6, max_value=1e3)
NAME = st.text(string.ascii_letters + string.digits + "-_.", min_size=1, max_size=8)
IDS = st.lists(st.integers(min_value=1, max_value=10**6), min_size=0, max_size=12, unique=True)


def _arr(draw, n, elements, shape=()):
    return draw(hnp.arrays(float, (n, *shape), elements=elements))


# 10 significant digits (format "%.10g"): the relative rounding is at most 5e-10
G10 = dict(rtol=5e-10, atol=0)


def _tmp(tmp_path_factory, name):
    return tmp_path_factory.mktemp("rt") / name


@given(data=st.data())
def test_observations(tmp_path_factory, data):
    keys = data.draw(st.lists(st.tuples(NAME, st.integers(0, 10**6)), max_size=12, unique=True))
    n = len(keys)
    optional = st.one_of(FINITE, st.just(float("nan")))
    rows = [
        Observation(
            im, t, *data.draw(st.tuples(FINITE, FINITE, POSITIVE)), *data.draw(st.tuples(*[optional] * 5))
        )
        for im, t in keys
    ]
    p = _tmp(tmp_path_factory, "observations.csv")
    write_observations(p, rows)
    back = read_observations(p)
    assert len(back) == n
    want = sorted(rows, key=lambda o: (o.image, o.target_id))
    got = back.rows()
    for a, b in zip(want, got):
        assert a.image == b.image and a.target_id == b.target_id
        np.testing.assert_array_equal(
            [a.col_px, a.row_px, a.sigma_px, a.a_px, a.b_px, a.angle_deg, a.contrast, a.quality],
            [b.col_px, b.row_px, b.sigma_px, b.a_px, b.b_px, b.angle_deg, b.contrast, b.quality],
        )
    # a table writes the same file as its rows
    q = p.with_name("again.csv")
    write_observations(q, ObservationTable.from_rows(rows))
    assert q.read_text() == p.read_text()


@given(ids=IDS, data=st.data())
def test_control_points(tmp_path_factory, ids, data):
    n = len(ids)
    cp = ControlPoints(
        target_id=np.array(ids, np.int64),
        xyz_m=_arr(data.draw, n, FINITE, (3,)),
        sigma_m=_arr(data.draw, n, st.floats(0, 1), (3,)),
    )
    p = _tmp(tmp_path_factory, "control_points.csv")
    write_control_points(p, cp)
    back = read_control_points(p)
    for f in ("target_id", "xyz_m", "sigma_m"):
        np.testing.assert_array_equal(getattr(back, f), getattr(cp, f))


@given(ids=IDS, data=st.data(), with_sigma=st.booleans(), with_roles=st.booleans())
def test_points(tmp_path_factory, ids, data, with_sigma, with_roles):
    n = len(ids)
    sig = _arr(data.draw, n, st.floats(1e-6, 1.0), (3,)) if with_sigma else None
    cov = None
    if with_sigma:
        r = _arr(data.draw, n, st.floats(-0.9, 0.9), (3,))  # correlations, a valid covariance
        cov = np.empty((n, 3, 3))
        for k in range(n):
            R = np.array([[1, r[k, 0], r[k, 1]], [r[k, 0], 1, r[k, 2]], [r[k, 1], r[k, 2], 1]])
            cov[k] = R * np.outer(sig[k], sig[k])
    roles = np.array(data.draw(st.lists(st.sampled_from(["control", "check"]), min_size=n, max_size=n)))
    pts = PointSet(
        ids=np.array(ids, np.int64),
        xyz_m=_arr(data.draw, n, FINITE, (3,)),
        sigma_m=sig,
        cov_m2=cov,
        roles=roles if with_roles else None,
    )
    p = _tmp(tmp_path_factory, "points.csv")
    write_points(p, pts)
    back = read_points(p)
    np.testing.assert_array_equal(back.ids, pts.ids)
    np.testing.assert_allclose(back.xyz_m, pts.xyz_m, **G10)
    assert (back.sigma_m is None) == (not with_sigma) and (back.roles is None) == (not with_roles)
    if with_sigma:
        np.testing.assert_allclose(back.sigma_m, sig, **G10)
        # the diagonal comes from the written σ: relative error up to 2 x 5e-10 of σ²
        np.testing.assert_allclose(back.cov_m2, cov, rtol=1.1e-9, atol=0)
    if with_roles:
        assert back.roles.tolist() == roles.tolist()


@given(data=st.data())
def test_residuals(tmp_path_factory, data):
    keys = data.draw(st.lists(st.tuples(NAME, st.integers(0, 10**6)), max_size=10))
    n = len(keys)
    maybe_nan = st.one_of(FINITE, st.just(float("nan")))
    r = Residuals(
        image=tuple(k[0] for k in keys),
        target_id=np.array([k[1] for k in keys], np.int64),
        col_px=_arr(data.draw, n, FINITE),
        row_px=_arr(data.draw, n, FINITE),
        sigma_px=_arr(data.draw, n, POSITIVE),
        v_col_px=_arr(data.draw, n, maybe_nan),
        v_row_px=_arr(data.draw, n, maybe_nan),
        r_col=_arr(data.draw, n, st.floats(0, 1)),
        r_row=_arr(data.draw, n, st.floats(0, 1)),
        w_col=_arr(data.draw, n, maybe_nan),
        w_row=_arr(data.draw, n, maybe_nan),
        flagged=np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool),
    )
    p = _tmp(tmp_path_factory, "residuals.csv")
    write_residuals(p, r)
    back = read_residuals(p)
    assert back.image == r.image
    np.testing.assert_array_equal(back.target_id, r.target_id)
    np.testing.assert_array_equal(back.flagged, r.flagged)
    for f in ("col_px", "row_px", "sigma_px", "v_col_px", "v_row_px", "r_col", "r_row", "w_col", "w_row"):
        np.testing.assert_allclose(getattr(back, f), getattr(r, f), **G10, equal_nan=True)


@given(ids=IDS, data=st.data())
def test_targets(tmp_path_factory, ids, data):
    n = len(ids)
    t = Targets(
        target_id=np.array(ids, np.int64),
        code=np.array(data.draw(st.lists(st.integers(0, 2**14), min_size=n, max_size=n)), np.int64),
        xyz_m=_arr(data.draw, n, FINITE, (3,)),
        normal=_arr(data.draw, n, st.floats(-1, 1), (3,)),
        dot_radius_m=_arr(data.draw, n, POSITIVE),
    )
    p = _tmp(tmp_path_factory, "targets.csv")
    write_targets(p, t)
    back = read_targets(p)
    for f in ("target_id", "code", "xyz_m", "normal", "dot_radius_m"):
        np.testing.assert_array_equal(getattr(back, f), getattr(t, f))


@given(data=st.data())
def test_image_points(tmp_path_factory, data):
    keys = data.draw(st.lists(st.tuples(NAME, st.integers(0, 10**6)), max_size=10, unique=True))
    n = len(keys)
    ip = ImagePoints(
        image=tuple(k[0] for k in keys),
        target_id=np.array([k[1] for k in keys], np.int64),
        col_px=_arr(data.draw, n, FINITE),
        row_px=_arr(data.draw, n, FINITE),
        visible=np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool),
        incidence_deg=_arr(data.draw, n, st.floats(0, 180)),
        dot_radius_px=_arr(data.draw, n, POSITIVE),
        dot_minor_px=_arr(data.draw, n, POSITIVE),
        range_m=_arr(data.draw, n, POSITIVE),
    )
    traced = data.draw(st.booleans())  # a traced lens's file adds the chief ray columns
    if traced:
        ip = dataclasses.replace(
            ip, chief_col_px=_arr(data.draw, n, FINITE), chief_row_px=_arr(data.draw, n, FINITE)
        )
    p = _tmp(tmp_path_factory, "image_points.csv")
    write_image_points(p, ip)
    back = read_image_points(p)
    assert back.image == ip.image
    for f in ("target_id", "col_px", "row_px", "visible", "incidence_deg", "dot_radius_px", "range_m"):
        np.testing.assert_array_equal(getattr(back, f), getattr(ip, f))
    if traced:
        np.testing.assert_array_equal(back.chief_col_px, ip.chief_col_px)
        np.testing.assert_array_equal(back.chief_row_px, ip.chief_row_px)
    else:
        assert back.chief_col_px is None and back.chief_row_px is None


def test_image_points_chief_columns_go_together(tmp_path):
    """One chief column without the other is refused in one line naming the file and the fix."""
    from facadebench.formats import FormatError
    from facadebench.formats.image_points import COLUMNS

    p = tmp_path / "image_points.csv"
    p.write_text(",".join((*COLUMNS, "chief_col_px")) + "\nST1,1,1.0,2.0,1,10.0,3.0,2.0,5.0,1.1\n")
    with pytest.raises(
        FormatError,
        match=r"image_points.csv: missing column 'chief_row_px'; chief_col_px and chief_row_px go together$",
    ):
        read_image_points(p)
    with pytest.raises(ValueError, match="give both or neither"):
        dataclasses.replace(_one_row(), chief_col_px=np.zeros(1))


def _one_row():
    return ImagePoints(
        image=("ST1",),
        target_id=np.array([1]),
        col_px=np.zeros(1),
        row_px=np.zeros(1),
        visible=np.array([True]),
        incidence_deg=np.zeros(1),
        dot_radius_px=np.ones(1),
        dot_minor_px=np.ones(1),
        range_m=np.ones(1),
    )


def _unit_quaternion(draw):
    """A unit quaternion (w, x, y, z), w ≥ 0 (COLMAP stores rotations so)."""
    q = draw(hnp.arrays(float, 4, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1))
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


@settings(max_examples=30)
@given(data=st.data(), binary=st.booleans())
def test_colmap(tmp_path_factory, data, binary):
    """A model written (text or binary, through pycolmap) reads back: integers and names
    exactly, numbers to the last bits (the text export writes 17 significant digits; a
    quaternion is renormalised: 1e-15 relative)."""
    ids = data.draw(IDS)
    P = len(ids)
    images, tracks = [], {i: [] for i in ids}
    for k in range(1, data.draw(st.integers(1, 4)) + 1):
        seen = data.draw(st.lists(st.sampled_from(ids), unique=True)) if ids else []
        for j, i in enumerate(seen):
            tracks[i].append((k, j))
        images.append(
            ColmapModelImage(
                image_id=k,
                qvec=_unit_quaternion(data.draw),
                tvec=_arr(data.draw, 3, FINITE),
                camera_id=1,
                name=f"{k}_" + data.draw(NAME) + ".png",
                xy_px=_arr(data.draw, len(seen), FINITE, (2,)),
                point3d_id=np.array(seen, np.int64),
            )
        )
    model = ColmapModel(
        cameras=(
            ColmapModelCamera(
                1, "FULL_OPENCV", 640, 480, tuple(data.draw(st.lists(FINITE, min_size=12, max_size=12)))
            ),
        ),
        images=tuple(images),
        point_id=np.array(ids, np.int64),
        xyz_m=_arr(data.draw, P, FINITE, (3,)),
        rgb=np.full((P, 3), 255, np.int64),
        error_px=_arr(data.draw, P, st.floats(0, 10)),
        tracks=tuple(tuple(tracks[i]) for i in ids),
        comment="facadebench test model",
    )
    folder = tmp_path_factory.mktemp("colmap")
    write_colmap_model(folder, model, binary=binary)
    assert all((folder / f"{n}.{'bin' if binary else 'txt'}").is_file() for n in COLMAP_FILES)
    back = read_colmap_model(folder)
    o = np.argsort(model.point_id)  # a model is read back in the order of the point ids
    assert back.comment == model.comment and back.tracks == tuple(model.tracks[k] for k in o)
    assert [(c.camera_id, c.model, c.width_px, c.height_px) for c in back.cameras] == [
        (1, "FULL_OPENCV", 640, 480)
    ]
    np.testing.assert_allclose(back.cameras[0].params, model.cameras[0].params, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(back.point_id, model.point_id[o])
    np.testing.assert_array_equal(back.rgb, model.rgb[o])
    np.testing.assert_allclose(back.xyz_m, model.xyz_m[o], rtol=1e-15, atol=0)
    np.testing.assert_allclose(back.error_px, model.error_px[o], rtol=1e-15, atol=0)
    assert len(back.images) == len(model.images)
    for a, b in zip(back.images, model.images):
        assert (a.image_id, a.camera_id, a.name) == (b.image_id, b.camera_id, b.name)
        np.testing.assert_allclose(a.qvec, b.qvec, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.tvec, b.tvec, rtol=1e-15, atol=0)
        np.testing.assert_allclose(a.xy_px, b.xy_px, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(a.point3d_id, b.point3d_id)
    pts = read_colmap_points(folder)
    np.testing.assert_array_equal(pts.ids, model.point_id[o])
    np.testing.assert_allclose(pts.xyz_m, model.xyz_m[o], rtol=1e-15, atol=0)


@pytest.mark.parametrize(
    "lens",
    [
        BrownLens(c_mm=20.0, xp_mm=0.01, k1_per_mm2=1e-4),
        OpenCVLens(fx_px=1000.0, fy_px=1001.0, cx_px=320.5, cy_px=240.25, k1=-0.1),
    ],
)
def test_camera_file(tmp_path, lens):
    entry = camera_entry(
        name="c", lens=lens, width_px=640, height_px=480, pixel_pitch_mm=0.005, sigma={"c_mm": 0.1}
    )
    write_camera_file(tmp_path / "cam.json", entry)
    cam = read_camera_file(tmp_path / "cam.json")
    assert cam.lens == lens and cam.sensor == Sensor(640, 480, 0.005) and dict(cam.sigma) == {"c_mm": 0.1}
    truth = {
        "cameras": {
            "cam0": camera_entry(
                name="t",
                lens=lens,
                width_px=640,
                height_px=480,
                pixel_pitch_mm=0.005,
                nominal_focal_mm=20.0,
                param_order=True,
            )
        },
        "images": {},
    }
    write_camera_file(tmp_path / "cameras.json", truth)
    assert read_camera_file(tmp_path / "cameras.json").lens == lens


def test_camera_writer_refuses_what_the_reader_would(tmp_path):
    entry = camera_entry(
        name="c", lens=BrownLens(c_mm=20.0), width_px=640, height_px=480, pixel_pitch_mm=0.005
    )
    entry["colour"] = "red"
    with pytest.raises(ValueError, match="colour: unknown key"):
        write_camera_file(tmp_path / "cam.json", entry)
    assert not (tmp_path / "cam.json").exists()


def test_observations_write_is_atomic_sorted_and_replaces(tmp_path):
    """(Moved from tests/detect.) A rewrite replaces the old file whole and leaves no
    temporary file; rows come out sorted by image, then target id."""
    p = tmp_path / "obs.csv"
    p.write_text("old content\n")
    rows = [
        Observation("b", 2, 1.5, 2.5, 0.01, 5.0, 4.0, 10.0, 0.8, 0.9, 0.008, 0.012),
        Observation("a", 7, 0.1, 0.2, 0.02, 6.0, 3.0, -5.0, 0.7, 1.0, 0.015, 0.024),
    ]
    write_observations(p, rows)
    back = read_observations(p).rows()
    assert [o.image for o in back] == ["a", "b"]
    assert back[1] == rows[0]
    assert sorted(q.name for q in tmp_path.iterdir()) == ["obs.csv"]
