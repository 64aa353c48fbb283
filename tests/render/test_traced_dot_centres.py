"""Issue 11: the dot centres rendered through a traced design agree with the truth.

The quick scene's wall photographed through the traced ``wide-22mm`` design (scaled to 20 mm,
f/8, focused at 5.5 m, principal point off the centre), noise-free at 128 spp: the detector's
centres against truth/image_points.csv (the energy centroid of each dot centre's image).  The
known correction is the eccentricity of the imaged outline: the centre of the dot's outline
(its boundary circle imaged through the design, point by point, as energy centroids) is not the
image of its centre; the detector measures the former.
"""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.detect.conic import ellipse_from_conic, fit_ellipse_direct
from facadebench.detect.observations import detect_folder
from facadebench.formats.image_points import read_image_points
from facadebench.formats.observations import read_observations
from facadebench.formats.targets import read_targets
from facadebench.render.imageset import render_image_set
from facadebench.scenes.scene import load_scene, preset_path, station_orientation

CAMERA = """[camera]
name = "APS-C 1200 x 800 px, traced wide-22mm at 20 mm"
width_px = 1200
height_px = 800
pixel_pitch_mm = 0.0196
nominal_focal_mm = 20.0
lens = "traced"
[camera.traced]
design = "wide-22mm"
focal_mm = 20.0
f_number = 8.0
focus_distance_m = 5.5
sensor_offset_mm = [0.047, -0.031]
"""


def outline_centres_px(scene, station: str, targets, ids, *, n_boundary: int = 48) -> np.ndarray:
    """(n, 2) centres of the ellipses through each target's dot outline, imaged point by point
    through the scene's traced lens (energy centroids), from ``station``."""
    lens, sensor = scene.camera.lens, scene.camera.sensor
    eo = station_orientation(scene.station(station), scene.slope)
    index = {int(t): k for k, t in enumerate(targets.target_id)}
    phi = np.linspace(0.0, 2.0 * np.pi, n_boundary, endpoint=False)
    out = []
    for t in ids:
        k = index[int(t)]
        n = targets.normal[k]
        u = np.cross(n, [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        r = targets.dot_radius_m[k]
        P = targets.xyz_m[k] + r * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
        pix = lens.energy_centroid((P - eo.X0) @ eo.R_wc, sensor=sensor).pixel_px
        out.append(ellipse_from_conic(fit_ellipse_direct(pix[:, 0], pix[:, 1]))[:2])
    return np.array(out)


@pytest.mark.slow
def test_rendered_dot_centres_through_the_wide_angle_design_agree_with_the_truth(tmp_path):
    text = preset_path("quick").read_text()
    text = text[: text.index("[camera]")] + CAMERA + text[text.index("[camera.imaging]") :]
    text = text.replace("noise = true", "noise = false", 1)
    (tmp_path / "wide.toml").write_text(text)
    scene = load_scene(tmp_path / "wide.toml")
    station = "ST5"  # the most oblique view: the largest eccentricity and field
    out = tmp_path / "set"
    render_image_set(scene, out, stations=[station], spp=128, progress=False)
    detect_folder(out, progress=False)
    obs = read_observations(out / "observations.csv")
    truth = read_image_points(out / "truth" / "image_points.csv")
    row = {(im, int(t)): k for k, (im, t) in enumerate(zip(truth.image, truth.target_id))}
    j = np.array([row[(im, int(t))] for im, t in zip(obs.image, obs.target_id)])
    assert len(j) == int(np.sum(truth.visible)) == 20  # every target found
    centre = np.column_stack([truth.col_px[j], truth.row_px[j]])
    outline = outline_centres_px(scene, station, read_targets(out / "truth" / "targets.csv"), obs.target_id)
    err = np.column_stack([obs.col_px, obs.row_px]) - centre
    corrected = err - (outline - centre)

    def rms(a):
        return float(np.sqrt(np.mean(np.sum(a * a, axis=1))))

    # the bound: 0.02 px RMS after the known corrections.  Measured here 0.0156 px
    # (0.0257 px before the correction, which is 0.0214 px RMS); 0.011 px at 256 spp over all
    # three stations: what is left is the render's Monte-Carlo noise and the detector's own
    # model error (its floor, docs/conventions.md).
    assert rms(corrected) <= 0.02
    # the correction is real: the eccentricity of these 5-9 px dots seen 20-50 deg obliquely
    # is 0.01-0.03 px, and removing it brings the centres closer to the truth
    assert rms(corrected) < rms(err)
