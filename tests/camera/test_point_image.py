"""The image of a point at a finite distance through a traced lens (camera/optics.py
``point_image``, camera/traced.py ``energy_centroid`` / ``chief_ray_point``): the quadrature's
convergence, a brute-force Monte-Carlo check, the approach to the chief ray as the lens is
stopped down, and the far-point limit of the chief ray."""

from __future__ import annotations

import math

import numpy as np
import pytest

from facadebench.camera import Sensor, TracedLens
from facadebench.camera.optics import DESIGN_NAMES
from facadebench.formats.prescription import read_design

#: a 4 µm pitch: the pixel the tolerances below are counted in
SENSOR = Sensor(width_px=6000, height_px=4000, pixel_pitch_mm=0.004)
PITCH = SENSOR.pixel_pitch_mm


def _meridional_points(design, fractions, distance_mm=5000.0):
    """Points at ``distance_mm`` from the entrance pupil at the given fractions of the design's
    coverage (lens frame meridional coordinates ``(rho, z)``)."""
    th = np.radians(np.asarray(fractions) * design.max_field_deg())
    return distance_mm * np.sin(th), design.entrance_pupil_z_mm - distance_mm * np.cos(th)


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_doubling_the_quadrature_changes_the_centroid_by_under_1e4_px(name):
    """The fields run out to 98 % of the coverage, where the pupil is vignetted by several
    apertures (a corner in its boundary: the azimuth intervals are split there)."""
    d = read_design(name)
    film = TracedLens.from_settings(d, focus_distance_m=5.0).film_z_mm
    rho, z = _meridional_points(d, [0.0, 0.3, 0.6, 0.9, 0.98])
    a = d.point_image(rho, z, film_z_mm=film)
    b = d.point_image(rho, z, film_z_mm=film, n_radius=32, n_azimuth=32)
    assert np.all(np.isfinite(a.centroid_mm))
    np.testing.assert_array_less(np.abs(b.centroid_mm - a.centroid_mm) / PITCH, 1e-4)
    # the solid angle converges as well: 1e-5 relative (measured under 1e-6) of a point's energy
    np.testing.assert_allclose(a.solid_angle_sr, b.solid_angle_sr, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "fraction"), [("wide-22mm", 0.9), ("dgauss-50mm", 0.6), ("fisheye-10mm", 0.98)]
)
def test_the_centroid_agrees_with_a_brute_force_monte_carlo_centroid(name, fraction):
    """Uniform random rays over a square of the entrance pupil plane around the chief ray's aim
    point, each weighted by the solid angle it carries (cos α / s²) where it passes: the
    weighted mean film height is within 4 standard errors of the quadrature's (a 4σ band: a
    false failure 1 in 16 000), and its standard error is far below the centroid's shift from
    the chief ray, so the check can tell the two apart."""
    d = read_design(name)
    film = TracedLens.from_settings(d, focus_distance_m=5.0).film_z_mm
    rho, z = _meridional_points(d, [fraction])
    im = d.point_image(rho, z, film_z_mm=film)
    aim = float(im.chief.aim_mm[0])
    half = 1.5 * float(np.max(im.pupil_radius_mm))  # the square holds the whole pupil (checked below)
    rng = np.random.default_rng(7)
    n = 1_000_000
    qx = rng.uniform(-half, half, n)
    qy = aim + rng.uniform(-half, half, n)
    dx, dy, dz = qx, qy + rho[0], d.entrance_pupil_z_mm - z[0]
    s = np.sqrt(dx * dx + dy * dy + dz * dz)
    _, fy, _, _, _, _, ok, _, _ = d.trace(
        qx, qy, d.entrance_pupil_z_mm + 0 * qx, dx / s, dy / s, dz / s, film_z_mm=film
    )
    ok = np.asarray(ok)
    edge = (np.abs(qx) > 0.9 * half) | (np.abs(qy - aim) > 0.9 * half)
    assert not np.any(ok & edge), "the square does not hold the whole pupil"
    w = np.where(ok, dz / s**3, 0.0)
    mean = np.sum(w * np.where(ok, fy, 0.0)) / np.sum(w)
    se = math.sqrt(np.sum(w**2 * np.where(ok, fy - mean, 0.0) ** 2)) / np.sum(w)
    shift = abs(float(im.centroid_mm[0] - im.chief.height_mm[0]))
    assert se < 0.1 * shift, (se / PITCH, shift / PITCH)
    assert abs(mean - float(im.centroid_mm[0])) < 4 * se, ((mean - im.centroid_mm[0]) / PITCH, se / PITCH)
    # and the solid angle of the real pupil (the passing area's, 4σ of a binomial count)
    omega = np.sum(w) * (2 * half) ** 2 / n
    omega_se = math.sqrt(np.sum(w**2) * (2 * half) ** 4 / n - omega**2 / n) / math.sqrt(n)
    assert abs(omega - float(im.solid_angle_sr[0])) < 4 * omega_se


def test_the_centroid_approaches_the_chief_ray_as_the_lens_is_stopped_down():
    """dgauss-50mm at 60 % of its field, 5 m: the centroid's shift from the chief ray falls with
    every stop and, from f/8 on, as 1/N² (third-order coma: the blur's first moment grows with
    the aperture squared): N²·shift stays within 3 % (measured 21.2 to 21.0 px from f/8 to f/22,
    22.0 at f/4 where the higher orders add)."""
    d = read_design("dgauss-50mm")
    th = math.radians(0.6 * d.max_field_deg())
    p = 5.0 * np.array([[math.sin(th), 0.0, -math.cos(th)]])
    shifts = []
    for n in (4.0, 5.6, 8.0, 11.0, 16.0, 22.0):
        lens = TracedLens.from_settings(d, f_number=n, focus_distance_m=5.0)
        centroid, chief = lens.point_images(p, sensor=SENSOR)
        shifts.append(float(np.hypot(*(centroid.pixel_px[0] - chief.pixel_px[0]))))
    shifts = np.array(shifts)
    assert np.all(np.diff(shifts) < 0) and shifts[0] > 1.0  # px: far above the quadrature's 1e-4
    n2 = np.array([4.0, 5.6, 8.0, 11.0, 16.0, 22.0]) ** 2 * shifts
    np.testing.assert_allclose(n2[2:], n2[2], rtol=0.03)


@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_the_chief_ray_of_a_far_point_is_the_projection_of_its_direction(name):
    """A point 100 km away: its chief ray's direction differs from the direction's chief ray by
    the aim height over the distance (< 1e-7 rad), under 1e-4 px on the film."""
    d = read_design(name)
    lens = TracedLens.from_settings(d, focus_distance_m=5.0, sensor_offset_mm=(0.1, -0.05))
    th = np.radians(np.array([0.0, 0.4, 0.8]) * d.max_field_deg())
    az = np.array([0.3, 2.0, -1.0])
    p = 1e5 * np.stack([np.sin(th) * np.cos(az), np.sin(th) * np.sin(az), -np.cos(th)], -1)
    chief = lens.chief_ray_point(p, sensor=SENSOR)
    assert chief.covered.all()
    np.testing.assert_allclose(chief.pixel_px, lens.project(p, sensor=SENSOR), atol=1e-4, rtol=0)


def test_points_beyond_the_coverage_or_behind_the_lens_are_nan_and_flagged():
    lens = TracedLens.from_settings(read_design("wide-22mm"), focus_distance_m=5.0)
    th = math.radians(60.0)  # beyond its 46.7 deg
    p = np.array(
        [[0.5, 0.2, -5.0], [5 * math.sin(th), 0.0, -5 * math.cos(th)], [0.0, 0.0, 1.0], [0, 0, -0.001]]
    )
    centroid, chief = lens.point_images(p, sensor=SENSOR)
    np.testing.assert_array_equal(centroid.covered, [True, False, False, False])
    np.testing.assert_array_equal(chief.covered, centroid.covered)
    assert np.isnan(centroid.pixel_px[1:]).all() and np.isfinite(centroid.pixel_px[0]).all()


def test_the_image_is_rotationally_symmetric_and_upright():
    """The same point rotated about the axis lands rotated by the same angle about the principal
    point (1e-9 px: the same arithmetic in another frame), on the point's side (upright)."""
    lens = TracedLens.from_settings(
        read_design("wide-22mm"), focus_distance_m=5.0, sensor_offset_mm=(0.1, -0.05)
    )
    az = np.array([0.0, 0.7, 2.5, -2.0])
    p = np.stack([1.5 * np.cos(az), 1.5 * np.sin(az), np.full(4, -4.0)], -1)
    q = lens.energy_centroid(p, sensor=SENSOR).pixel_px
    photo = SENSOR.photo_from_pixel(q) - [0.1, -0.05]
    np.testing.assert_allclose(np.arctan2(photo[:, 1], photo[:, 0]), az, atol=1e-12)
    np.testing.assert_allclose(np.hypot(*photo.T), np.hypot(*photo[0]), rtol=1e-12)


@pytest.mark.parametrize("name", DESIGN_NAMES)
def test_every_field_inside_the_coverage_has_a_chief_ray(name):
    """A dense sweep of fields (every 0.01° to 99 % of the coverage), as directions and as
    points at 3.3 m: every chief ray is found.  (The aim table once held a spike from an
    unphysical backward ray, at 21.6° in wide-22mm, where the aiming then failed.)"""
    d = read_design(name)
    lens = TracedLens.from_settings(d, focus_distance_m=5.0)
    th = np.radians(np.arange(0.0, 0.99 * d.max_field_deg(), 0.01))
    directions = np.stack([0 * th, np.sin(th), -np.cos(th)], -1)
    assert np.isfinite(lens.project(directions, sensor=SENSOR, on_failure="nan")).all()
    assert lens.chief_ray_point(3.3 * directions, sensor=SENSOR).covered.all()
