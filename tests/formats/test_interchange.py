"""What other tools read: the OpenCV camera YAML (read back with cv2.FileStorage and projected
with cv2.projectPoints), the Metashape calibration XML (parsed with ElementTree and projected by
the manual's formula written out here), the Metashape marker CSV and the PLY of the targets."""

import csv
import re
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from facadebench.camera import BrownLens, MetashapeLens, OpenCVLens, Sensor
from facadebench.formats import FormatError
from facadebench.formats.control_points import ControlPoints
from facadebench.formats.metashape_markers import read_marker_reference, write_marker_reference
from facadebench.formats.metashape_xml import metashape_camera_of, read_metashape_xml, write_metashape_xml
from facadebench.formats.opencv_yaml import opencv_camera_of, read_opencv_yaml, write_opencv_yaml
from facadebench.formats.ply import TargetCloud, read_ply, write_ply
from facadebench.scenes import frames
from tests.render.conftest import PITCH_MM, TEST_LENSES, H, W

SENSOR = Sensor(width_px=W, height_px=H, pixel_pitch_mm=PITCH_MM)
#: a Metashape lens OpenCV holds exactly (no B2, K4, P3, P4)
METASHAPE_EXACT = MetashapeLens(
    f_px=1000.0, cx_px=1.3, cy_px=-1.8, b1_px=0.8, k1=-0.9, k2=0.3, p1=-3e-4, p2=5e-4
)
#: a Brown lens of about 9 px in the corners (the render tests' BROWN, 30 px, takes the COLMAP and
#: Metashape fits 30 s each on a loaded machine; the fits are the same code)
BROWN = BrownLens(
    c_mm=10.0, xp_mm=0.03, yp_mm=-0.02, k1_per_mm2=3.5e-3, k2_per_mm4=-2e-5, p1_per_mm=2e-4, p2_per_mm=-1e-4,
    b1=1e-4, b2=-5e-5,
)  # fmt: skip
LENSES = {**TEST_LENSES, "brown": BROWN, "metashape_exact": METASHAPE_EXACT}
#: which test lenses an OpenCV file holds exactly
OPENCV_EXACT = {"opencv", "opencv_thin_prism", "opencv_fisheye", "metashape_exact"}
#: which a Metashape file holds exactly (its own model; an OpenCV lens without k4-k6, s1-s4)
METASHAPE_EXACTLY = {"metashape", "metashape_exact"}


def _rays(n=400, seed=0):
    """Camera-frame points (n, 3) (photo frame, z < 0) whose images fill the sensor, corners
    included: the pixels of a grid and random ones, unprojected by a distortion-free pinhole."""
    rng = np.random.default_rng(seed)
    px = np.concatenate(
        [
            np.stack(np.meshgrid(np.linspace(0, W, 9), np.linspace(0, H, 7)), -1).reshape(-1, 2),
            rng.uniform([0, 0], [W, H], size=(n, 2)),
        ]
    )
    f = 1000.0
    x, y = (px[:, 0] - W / 2) / f, (H / 2 - px[:, 1]) / f
    depth = rng.uniform(2.0, 20.0, len(px))
    return np.stack([x * depth, y * depth, -depth], -1)


def _cv_project(p_cam, K, D, fisheye):
    """OpenCV's own projection of photo-frame points, in *our* pixel convention."""
    X = frames.opencv_from_photo(p_cam).reshape(-1, 1, 3)
    if fisheye:
        uv, _ = cv2.fisheye.projectPoints(X, np.zeros(3), np.zeros(3), K, D.reshape(-1))
    else:
        uv, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D.reshape(-1))
    return frames.pixel_from_opencv_pixel(uv.reshape(-1, 2))


@pytest.mark.parametrize("name", sorted(LENSES))
def test_opencv_yaml_read_by_opencv_projects_as_the_lens(tmp_path, name):
    lens = LENSES[name]
    cam = opencv_camera_of(lens, SENSOR)
    assert cam.exact == (name in OPENCV_EXACT)
    path = write_opencv_yaml(tmp_path / "camera.yml", cam)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)  # OpenCV's own reader
    K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    model, width = fs.getNode("model").string(), int(fs.getNode("image_width").real())
    convention = fs.getNode("pixel_centre_convention").string()
    fs.release()
    assert width == W and convention == "integer" and model == type(cam.lens).name
    assert D.shape[0] in ((4,) if model == "opencv_fisheye" else (5, 8, 12))
    p = _rays()
    got = _cv_project(p, K, D, model == "opencv_fisheye")
    want = lens.project(p, sensor=SENSOR)
    err = np.linalg.norm(got - want, axis=-1).max()
    if cam.exact:
        # exact: OpenCV's own projection of the file's numbers is the lens to rounding (the
        # values round-trip with 17 digits; 1e-9 px leaves the Newton-free forward model's
        # floating-point error of ~1e-12 px a thousandfold)
        assert err < 1e-9, err
        assert cam.max_error_px == 0.0 and "fitted" not in cam.comment
    else:
        # a fit (brown: the COLMAP FULL_OPENCV fit): within the maximum error the file states
        # (measured on a denser grid than these points, so it bounds them), which is small
        # for these lenses (a few hundredths of a pixel against ~30 px of distortion)
        assert 0 < cam.max_error_px < 0.1 and err <= cam.max_error_px * 1.01 + 1e-9, (err, cam.max_error_px)
        assert f"{cam.max_error_px:.4f} px" in path.read_text()  # in the file's comment
    back = read_opencv_yaml(path)
    assert back.lens == cam.lens and back.sensor == SENSOR  # exact round trip
    assert back.exact == cam.exact and back.max_error_px == cam.max_error_px


def test_opencv_yaml_reader_errors_name_file_and_key(tmp_path):
    path = write_opencv_yaml(tmp_path / "c.yml", opencv_camera_of(TEST_LENSES["opencv"], SENSOR))
    text = path.read_text()
    cases = {
        "camera_matrix": text.replace("camera_matrix:", "camera_matrixx:"),
        "distortion_coefficients": re.sub(
            r"distortion_coefficients: !!opencv-matrix\n   rows: 8\n   cols: 1\n   dt: d\n   data: \[[^]]*\]",
            "distortion_coefficients: !!opencv-matrix\n   rows: 2\n   cols: 1\n   dt: d\n   data: [ -0.9, 0.3 ]",
            text,
        ),
        "pixel_pitch_mm": text.replace("pixel_pitch_mm:", "other_key:"),
        "model": text.replace("model: opencv", "model: brown"),
    }
    for key, bad in cases.items():
        p = tmp_path / f"bad_{key}.yml"
        p.write_text(bad)
        with pytest.raises(FormatError) as e:
            read_opencv_yaml(p)
        msg = str(e.value)
        assert str(p) in msg and key in msg and "\n" not in msg, (key, msg)
    # a file of another tool has no pitch: the caller gives it
    p = tmp_path / "foreign.yml"
    p.write_text(cases["pixel_pitch_mm"])
    assert read_opencv_yaml(p, pixel_pitch_mm=PITCH_MM).lens == TEST_LENSES["opencv"]


def _metashape_project(xml_path, p_cam):
    """The Metashape manual's frame-camera projection, from the XML's numbers (independent of
    camera/metashape.py)."""
    root = ET.parse(xml_path).getroot()

    def v(tag):
        el = root.find(tag)
        return 0.0 if el is None else float(el.text)

    w, h = v("width"), v("height")
    X, Y, Z = p_cam[:, 0], -p_cam[:, 1], -p_cam[:, 2]
    x, y = X / Z, Y / Z
    r2 = x * x + y * y
    radial = 1 + v("k1") * r2 + v("k2") * r2**2 + v("k3") * r2**3 + v("k4") * r2**4
    scale = 1 + v("p3") * r2 + v("p4") * r2**2
    xd = x * radial + (v("p1") * (r2 + 2 * x * x) + 2 * v("p2") * x * y) * scale
    yd = y * radial + (v("p2") * (r2 + 2 * y * y) + 2 * v("p1") * x * y) * scale
    u = w * 0.5 + v("cx") + xd * v("f") + xd * v("b1") + yd * v("b2")
    vv = h * 0.5 + v("cy") + yd * v("f")
    return np.stack([u, vv], -1)  # Metashape's pixel coordinates are ours


@pytest.mark.parametrize(
    "name",
    # the thin-prism lens's Metashape fit takes about 5 s (its continuation through every preset)
    [pytest.param(n, marks=pytest.mark.slow) if n == "opencv_thin_prism" else n for n in sorted(LENSES)],
)
def test_metashape_xml_projects_as_the_lens(tmp_path, name):
    lens = LENSES[name]
    cam = metashape_camera_of(lens, SENSOR)
    path = write_metashape_xml(tmp_path / "calibration.xml", cam)
    p = _rays()
    got = _metashape_project(path, p)
    # the file's numbers by the manual's formula are the metashape lens model's projection
    np.testing.assert_allclose(got, cam.lens.project(p, sensor=SENSOR), atol=1e-9)
    err = np.linalg.norm(got - lens.project(p, sensor=SENSOR), axis=-1).max()
    if name in METASHAPE_EXACTLY or (cam.exact and name in OPENCV_EXACT):
        assert cam.exact and err < 1e-9, err
    else:
        # fitted (brown, a rational or thin-prism OpenCV lens, a fisheye): within the stated
        # maximum error (a denser grid than these points), itself well below the distortion
        assert not cam.exact and 0 < cam.max_error_px < 0.5 and err <= cam.max_error_px * 1.01 + 1e-9, (
            err,
            cam.max_error_px,
        )
    back = read_metashape_xml(path)
    assert back.lens == cam.lens and (back.width_px, back.height_px) == (W, H)
    assert back.max_error_px == cam.max_error_px and back.sensor(PITCH_MM) == SENSOR


def test_metashape_xml_reader_errors(tmp_path):
    path = write_metashape_xml(tmp_path / "c.xml", metashape_camera_of(METASHAPE_EXACT, SENSOR))
    text = path.read_text()
    cases = [
        ("f", text.replace("<f>1000</f>", ""), "missing"),
        ("projection", text.replace("frame", "fisheye"), "only Metashape's frame camera"),
        ("width", text.replace(f"<width>{W}</width>", "<width>-3</width>"), "positive integer"),
        ("k1", text.replace("<k1>-0.9</k1>", "<k1>abc</k1>"), "not a number"),
        ("f", text.replace("<f>1000</f>", "<fx>1000</fx><fy>1000</fy>"), "PhotoScan's older calibration"),
    ]
    for k, (tag, bad, why) in enumerate(cases):
        p = tmp_path / f"bad_{k}.xml"
        p.write_text(bad)
        with pytest.raises(FormatError, match=f"{p}: <{tag}>: .*{why}"):
            read_metashape_xml(p)


def test_marker_reference_round_trip_and_plain_csv(tmp_path):
    rng = np.random.default_rng(3)
    pts = ControlPoints(
        target_id=np.array([3, 7, 12]),
        xyz_m=rng.normal(size=(3, 3)),
        sigma_m=np.array([[0.001, 0.001, 0.002], [0.0, 0.0, 0.0], [0.003, 0.003, 0.003]]),
    )
    path = write_marker_reference(tmp_path / "markers.csv", pts)
    lines = path.read_text().splitlines()
    assert any("coordinate system" in ln and "metres" in ln for ln in lines if ln.startswith("#"))
    rows = list(csv.DictReader(ln for ln in lines if not ln.startswith("#")))  # what Metashape imports
    assert [r["label"] for r in rows] == ["target_3", "target_7", "target_12"]
    np.testing.assert_array_equal([[float(r[k]) for k in "xyz"] for r in rows], pts.xyz_m)
    np.testing.assert_array_equal([[float(r[k]) for k in ("sx", "sy", "sz")] for r in rows], pts.sigma_m)
    back = read_marker_reference(path)
    np.testing.assert_array_equal(back.target_id, pts.target_id)
    np.testing.assert_array_equal(back.xyz_m, pts.xyz_m)
    np.testing.assert_array_equal(back.sigma_m, pts.sigma_m)
    (tmp_path / "bad.csv").write_text(path.read_text().replace("target_7", "marker 7"))
    with pytest.raises(FormatError, match="line 7: label"):
        read_marker_reference(tmp_path / "bad.csv")


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    rng = np.random.default_rng(5)
    n = rng.normal(size=(6, 3))
    cloud = TargetCloud(
        target_id=np.arange(1, 7),
        xyz_m=rng.normal(size=(6, 3)),
        normal=n / np.linalg.norm(n, axis=1)[:, None],
    )
    path = write_ply(tmp_path / "t.ply", cloud, binary=binary)
    raw = path.read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    assert b"element vertex 6" in head and (b"binary_little_endian" in head) == binary
    if binary:  # the layout read with plain numpy: 6 little-endian doubles and an int32 per vertex
        rec = np.frombuffer(body, dtype=[("v", "<f8", 6), ("id", "<i4")])
        np.testing.assert_array_equal(rec["v"][:, :3], cloud.xyz_m)
        np.testing.assert_array_equal(rec["id"], cloud.target_id)
    back = read_ply(path)
    np.testing.assert_array_equal(back.target_id, cloud.target_id)
    np.testing.assert_array_equal(back.xyz_m, cloud.xyz_m)
    np.testing.assert_array_equal(back.normal, cloud.normal)
    (tmp_path / "bad.ply").write_bytes(raw.replace(b"element vertex 6", b"element face 6"))
    with pytest.raises(FormatError, match="bad.ply: header line 4: element"):
        read_ply(tmp_path / "bad.ply")


def test_opencv_lens_class_is_what_the_yaml_reads(tmp_path):
    """The reader returns the registered model's class (a plain OpenCVLens), not a copy type."""
    cam = opencv_camera_of(BROWN, SENSOR)
    assert isinstance(read_opencv_yaml(write_opencv_yaml(tmp_path / "b.yml", cam)).lens, OpenCVLens)
