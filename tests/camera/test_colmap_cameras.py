"""COLMAP cameras read into the lens registry (``lens_from_colmap_camera``): each COLMAP model
projects exactly as pycolmap's own ``img_from_cam`` does, so a COLMAP result's camera is
scored without a conversion error."""

import numpy as np
import pycolmap
import pytest

from facadebench.camera import Sensor, lens_from_colmap_camera
from facadebench.scenes import frames

SENSOR = Sensor(1200, 800, 0.004)
CAMERAS = {
    "SIMPLE_PINHOLE": [1000.0, 601.0, 399.0],
    "PINHOLE": [1000.0, 1004.0, 601.0, 399.0],
    "SIMPLE_RADIAL": [1000.0, 601.0, 399.0, -0.12],
    "RADIAL": [1000.0, 601.0, 399.0, -0.12, 0.03],
    "OPENCV": [1000.0, 1004.0, 601.0, 399.0, -0.12, 0.03, 1e-3, -5e-4],
    "FULL_OPENCV": [1000.0, 1004.0, 601.0, 399.0, -0.12, 0.03, 1e-3, -5e-4, 0.01, 0.02, -0.01, 0.005],
    "OPENCV_FISHEYE": [700.0, 702.0, 601.0, 399.0, 0.02, -0.01, 0.003, -0.001],
    "SIMPLE_RADIAL_FISHEYE": [700.0, 601.0, 399.0, 0.02],
    "RADIAL_FISHEYE": [700.0, 601.0, 399.0, 0.02, -0.01],
}


@pytest.mark.parametrize("model", sorted(CAMERAS))
def test_colmap_camera_projects_as_pycolmap(model):
    params = CAMERAS[model]
    lens = lens_from_colmap_camera(model, params)
    cam = pycolmap.Camera(model=model, width=SENSOR.width_px, height=SENSOR.height_px, params=params)
    rng = np.random.default_rng(3)
    # directions within 30° of the axis (photo frame: the camera looks along -z)
    xy = rng.uniform(-0.55, 0.55, size=(200, 2))
    p_photo = np.column_stack([xy, -np.ones(len(xy))])
    p_cv = p_photo @ frames.OPENCV_FROM_PHOTO.T
    ours = lens.project(p_photo, sensor=SENSOR)
    theirs = cam.img_from_cam(p_cv)
    np.testing.assert_allclose(ours, theirs, atol=1e-9)  # the same formula: round-off only


def test_unknown_colmap_model_and_wrong_parameter_count_are_refused():
    with pytest.raises(ValueError, match="'FOV': no registered lens model holds it"):
        lens_from_colmap_camera("FOV", [1000.0, 600.0, 400.0, 0.9])
    with pytest.raises(ValueError, match="COLMAP PINHOLE camera: expected 4 parameters"):
        lens_from_colmap_camera("PINHOLE", [1000.0, 600.0, 400.0])
