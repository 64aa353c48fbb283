"""The traced sensor (``facadebench_traced``): renders through the four shipped lens designs.

* Every render of a uniform sky has no NaN and no fully dark pixel inside the image circle
  (the pixels whose chief ray passes: ``TracedLens.unproject`` with ``on_failure="nan"``).
* Vignetting: the relative illumination of the uniform sky follows the design's own
  (``camera.lens_fit.relative_illumination``: object space, parallel rays traced forward).
* Geometry: a small glowing sphere renders where the traced lens's ``project`` puts it.
* The exit-pupil bounds hold every passing ray (a dense random check), and a scene with a
  traced lens renders through ``render_station`` with the traced sensor.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from facadebench.camera import Sensor, TracedLens
from facadebench.camera.lens_fit import relative_illumination
from facadebench.camera.optics import design_names
from facadebench.formats.prescription import read_design
from facadebench.render import traced_sensor
from facadebench.render.variant import set_variant

DESIGNS = design_names()
W, H = 64, 48


@pytest.fixture(scope="module")
def mi():
    set_variant("llvm_ad_rgb")
    import mitsuba

    return mitsuba


def _image_circle_radius_mm(lens: TracedLens) -> float:
    """The largest film height of a chief ray (the lens's coverage), mm."""
    d = lens.design
    theta = np.radians(np.linspace(0.0, d.max_field_deg(resolution_deg=0.02), 200))
    h = d.chief_ray_film_height(np.sin(theta), np.cos(theta), film_z_mm=lens.film_z_mm).height_mm
    return float(np.nanmax(h))


def _format(lens: TracedLens, *, diag_over_circle: float) -> Sensor:
    """A W x H film whose half diagonal is ``diag_over_circle`` times the image circle radius."""
    pitch = diag_over_circle * _image_circle_radius_mm(lens) / (0.5 * math.hypot(W, H))
    return Sensor(width_px=W, height_px=H, pixel_pitch_mm=pitch)


def _render(mi, lens, fmt, shapes, *, spp, seed=1):
    """Render ``shapes`` through ``lens`` at the world origin, camera frame = world, (H, W)."""
    cam = traced_sensor.sensor_dict(
        lens, fmt, X0=np.zeros(3), R_wc=np.eye(3), spp=spp, seed=seed, sampler="independent"
    )
    scene = mi.load_dict(
        {"type": "scene", "integrator": {"type": "path", "max_depth": 2}, "camera": cam, **shapes}
    )
    return np.array(mi.render(scene, spp=spp), dtype=np.float64)[..., 0]


SKY = {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}}


def _inside(lens, fmt):
    cc, rr = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    dx, _, _ = lens.unproject_components(cc, rr, sensor=fmt, on_failure="nan")
    return np.isfinite(dx)


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_a_uniform_sky_has_no_nan_and_no_dark_pixel_inside_the_image_circle(mi, name):
    lens = TracedLens.from_settings(read_design(name), sensor_offset_mm=(0.3, -0.2))
    # the film's corners reach beyond the image circle: some pixels lie outside it
    fmt = _format(lens, diag_over_circle=1.1)
    img = _render(mi, lens, fmt, SKY, spp=16)
    inside = _inside(lens, fmt)
    assert 0.8 * W * H < inside.sum() < W * H
    assert np.isfinite(img).all()
    assert (img[inside] > 0).all(), f"{(img[inside] <= 0).sum()} dark pixels inside the image circle"
    # nothing brighter than the sky seen by an on-axis pixel (1 by the normalisation) but noise:
    # a sample's weight is at most cos⁴θ A/(d² K) ~ 1.3 / pass fraction; 16 of them average
    assert img.max() < 2.0


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_vignetting_follows_the_designs_relative_illumination(mi, name):
    lens = TracedLens.from_settings(read_design(name))
    fmt = _format(lens, diag_over_circle=0.95)
    spp = 256
    img = _render(mi, lens, fmt, SKY, spp=spp)
    cc, rr = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    dx, dy, _ = lens.unproject_components(cc, rr, sensor=fmt)
    theta = np.arctan(np.hypot(dx, dy))
    # radial bins of field angle, each holding enough pixels for a mean
    edges = np.quantile(theta, np.linspace(0, 1, 9))
    t_tab = np.linspace(1e-3, theta.max(), 40)
    # the design's relative illumination (camera.lens_fit, what `facadebench lens` reports):
    # object space, parallel rays of each direction traced forward, the passing beam area
    # times cos θ and the chief ray's image-area factor sin θ f² / (h dh/dθ)
    ri_tab = relative_illumination(lens.design, np.degrees(t_tab), samples=320)
    expect = np.interp(theta, t_tab, ri_tab)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (theta >= lo) & (theta <= hi)
        resid = img[m] - expect[m]
        se = resid.std(ddof=1) / math.sqrt(m.sum())
        # Monte Carlo: 4 standard errors of the bin's mean (the scatter of the pixels about the
        # prediction, noise and in-bin slope together); systematic: 0.003 for the object-space
        # estimate (its refined grid of 320² rays over the passing beam: ~0.1 % of the area
        # along the rim; the chief ray standing for the whole beam of a direction, second order
        # in the aberrations; the pixel-area average of a smooth fall-off). Measured: within
        # 0.004 over every bin of the four designs.
        assert abs(resid.mean()) < 4 * se + 0.003, (name, lo, hi, resid.mean(), se)
    # the fall-off is there to see: the outer bin is darker than the inner one
    assert img[theta >= edges[-2]].mean() < img[theta <= edges[1]].mean() - 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name", DESIGNS)
def test_a_small_sphere_renders_where_the_lens_projects_it(mi, name):
    distance_m = 5.0
    lens = TracedLens.from_settings(read_design(name), focus_distance_m=distance_m)
    fmt = _format(lens, diag_over_circle=0.9)
    # three spheres at fields across the image (pixels -> the chief ray's direction at 5 m)
    pix = np.array([[32.3, 24.4], [12.7, 30.2], [52.6, 10.9]])
    d = lens.unproject(pix, sensor=fmt)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    centres = d * distance_m
    f_px = lens.design.efl_mm / fmt.pixel_pitch_mm
    radius_m = 1.6 * distance_m / f_px  # about 1.6 px in the image centre
    shapes = {
        f"dot{k}": {
            "type": "sphere",
            "center": [float(v) for v in c],
            "radius": radius_m,
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 1.0}},
        }
        for k, c in enumerate(centres)
    }
    img = _render(mi, lens, fmt, shapes, spp=256)
    assert np.isfinite(img).all()
    q = lens.project(centres, sensor=fmt)  # camera frame = world here (X0 = 0, R_wc = I)
    for k in range(len(q)):
        c0, r0 = int(q[k, 0]) - 5, int(q[k, 1]) - 5
        win = img[r0 : r0 + 11, c0 : c0 + 11]
        cc, rr = np.meshgrid(np.arange(c0, c0 + 11) + 0.5, np.arange(r0, r0 + 11) + 0.5)
        got = np.array([(win * cc).sum(), (win * rr).sum()]) / win.sum()
        # the energy centroid of the sphere's image against the chief ray of its centre from
        # the entrance pupil centre: pupil aberration (the real entrance pupil moves a few mm
        # with the field: < 1e-3 rad at 5 m, < 0.05 px at these focal lengths in px), coma and
        # the fall-off of illumination and scale over a 3 px disc (second order, ~0.02 px),
        # pixelisation of the centroid and Monte Carlo noise (~0.02 px at 256 spp): 0.15 px
        # (measured: at most 0.07 px over the twelve spheres of the four designs)
        assert np.linalg.norm(got - q[k]) < 0.15, (name, k, got, q[k])


@pytest.mark.slow
@pytest.mark.parametrize("f_number", [None, 8.0])
def test_the_exit_pupil_bounds_hold_every_passing_ray(f_number):
    """pbrt's bounds are a sampled estimate, and so is the rim of the pupil ellipse: a dense
    random check over the rear element's whole bounding square finds no passing ray outside the
    region (box or moving ellipse) of its film radius, as designed and stopped down to f/8."""
    rng = np.random.default_rng(3)
    for name in DESIGNS:
        lens = TracedLens.from_settings(read_design(name), f_number=f_number)
        fmt = _format(lens, diag_over_circle=1.05)
        r_max = traced_sensor.film_radius_max_mm(lens, fmt)
        b = traced_sensor.exit_pupil_bounds(lens, r_max_mm=r_max * (1 + 1e-6))
        # over the rear element's bounding square (as the coarse grid); stopped down, a small
        # pupil in that square would get few rays: over each region's box scaled by 1.5 about
        # its centre (where the interval has a region)
        s = 1.5 * 0.5 * float(lens.design.aperture_diameter_mm[-1])
        n = 200_000
        r = rng.uniform(0, r_max, n)
        u, v = rng.uniform(-s, s, n), rng.uniform(-s, s, n)
        if f_number is not None:
            i = np.minimum((r / b.r_step_mm).astype(int), len(b.x0) - 1)
            has = b.x1[i] > b.x0[i]
            cu = 0.5 * (b.x0[i] + b.x1[i]) + b.dx_dr[i] * (r - i * b.r_step_mm)
            u = np.where(has, cu + 0.75 * (b.x1[i] - b.x0[i]) * rng.uniform(-1, 1, n), u)
            v = np.where(
                has, 0.5 * (b.y0[i] + b.y1[i]) + 0.75 * (b.y1[i] - b.y0[i]) * rng.uniform(-1, 1, n), v
            )
        alive = np.asarray(traced_sensor.backward_trace(lens, r, 0 * r, u, v)[6])
        inside = b.inside(r, u, v)
        assert alive.sum() > 1000
        assert not (alive & ~inside).any(), (name, f_number, (alive & ~inside).sum())
        # the dense check near the rim: the same film radii, points within 3 % of the region's
        # rim (where a bisected rim or a grid's padding would fail first)
        i = np.minimum((r / b.r_step_mm).astype(int), len(b.x0) - 1)
        shift = b.dx_dr[i] * (r - i * b.r_step_mm)
        cu, cv = 0.5 * (b.x0[i] + b.x1[i]) + shift, 0.5 * (b.y0[i] + b.y1[i])
        t = rng.uniform(0, 2 * np.pi, n)
        rho = rng.uniform(0.97, 1.0, n)
        u2 = cu + rho * 0.5 * (b.x1[i] - b.x0[i]) * np.cos(t)
        v2 = cv + rho * 0.5 * (b.y1[i] - b.y0[i]) * np.sin(t)
        alive2 = np.asarray(traced_sensor.backward_trace(lens, r, 0 * r, u2, v2)[6])
        assert not (alive2 & ~b.inside(r, u2, v2)).any(), (name, f_number, "rim")


@pytest.mark.slow  # 3-4 s each: the bounds of each stopped-down design (1.9 s) and 100 000 traces
@pytest.mark.parametrize("name", ["wide-22mm", "dgauss-50mm", "telephoto-250mm"])
def test_a_stopped_down_pupil_wastes_few_samples(name):
    """Issue 12: a ray lost in the pupil sample has weight 0 and adds Monte Carlo variance (the
    detector's centres on a traced render at 16 spp erred 1.5 x their σ).  At f/8 on the quick
    scene's sensor (1200 x 800 px of 0.0196 mm, within each design's unvignetted field) the exit
    pupil is round and the moving ellipse holds it with a 1 % margin: at least 95 % of the
    samples pass at every film radius (the box of pbrt's bounds passed 68 % on wide-22mm: a
    circle in its padded bounding square; measured with the ellipse 97.5-98.2 %: the margin,
    the fit of the centre's line)."""
    lens = TracedLens.from_settings(read_design(name), f_number=8.0)
    fmt = Sensor(width_px=1200, height_px=800, pixel_pitch_mm=0.0196)
    r_max = traced_sensor.film_radius_max_mm(lens, fmt)
    b = traced_sensor.exit_pupil_bounds(lens, r_max_mm=r_max * (1 + 1e-6))
    assert b.ellipse.all()
    rng = np.random.default_rng(5)
    for r_mm in np.linspace(0.0, r_max, 5):
        n = 20_000
        fx = np.full(n, r_mm)
        bx, by, area = traced_sensor.sample_exit_pupil(b, fx, 0 * fx, rng.random(n), rng.random(n))
        alive = np.asarray(traced_sensor.backward_trace(lens, fx, 0 * fx, bx, by)[6])
        # binomial σ of the fraction at n = 20000: 0.0015; the bound is 0.95
        assert alive.mean() >= 0.95, (name, r_mm, alive.mean())


def test_the_sensor_refuses_thin_lens_settings(mi):
    lens = TracedLens.from_settings(read_design("dgauss-50mm"))
    fmt = Sensor(width_px=W, height_px=H, pixel_pitch_mm=0.5)
    with pytest.raises(ValueError, match=r"^camera: f_number / focus_distance_m: a traced lens .*; remove"):
        traced_sensor.sensor_dict(lens, fmt, X0=np.zeros(3), R_wc=np.eye(3), spp=1, f_number=4.0)


def test_the_kernel_traces_the_numpy_rays(mi):
    """The Dr.Jit kernel (float32) against the numpy trace (float64) of the same samples: the
    world ray leaves the front surface, through the pose; weight cos⁴θ A/(d² K)."""
    lens = TracedLens.from_settings(read_design("wide-22mm"), sensor_offset_mm=(0.4, -0.3))
    fmt = Sensor(width_px=W, height_px=H, pixel_pitch_mm=0.5)
    R = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    X0 = np.array([1.0, 2.0, 3.0])
    cam = traced_sensor.sensor_dict(lens, fmt, X0=X0, R_wc=R, spp=1)
    s = mi.load_dict(cam)
    rng = np.random.default_rng(0)
    n = 2000
    ps, ap = rng.random((n, 2)), rng.random((n, 2))
    ray, weight = s.sample_ray(
        mi.Float(0.0),
        mi.Float(0.5),
        mi.Point2f(mi.Float(ps[:, 0]), mi.Float(ps[:, 1])),
        mi.Point2f(mi.Float(ap[:, 0]), mi.Float(ap[:, 1])),
    )
    o, d, w = np.array(ray.o).T, np.array(ray.d).T, np.array(weight)[0]
    px, py = fmt.photo_xy_from_pixel(ps[:, 0] * W, ps[:, 1] * H)
    fx, fy = -(px - 0.4), -(py + 0.3)
    b = s.bounds
    bx, by, area = traced_sensor.sample_exit_pupil(b, fx, fy, ap[:, 0], ap[:, 1])
    x, y, z, ex, ey, ez, alive = traced_sensor.backward_trace(lens, fx, fy, bx, by)
    alive = np.asarray(alive)
    assert 0.3 * n < alive.sum() < n  # both kinds are tested
    ok = alive & (w > 0)
    # float32 near a clear aperture's rim may decide a ray differently: a handful at most
    assert (alive != (w > 0)).sum() <= 0.002 * n
    p_cam = np.stack([x, y, z - lens.design.entrance_pupil_z_mm], axis=1) * 1e-3
    np.testing.assert_allclose(o[ok], (X0 + p_cam @ R.T)[ok], atol=2e-6)  # m: 2 µm over ~60 mm
    dirs = np.stack([ex, ey, ez], axis=1) @ R.T
    np.testing.assert_allclose(d[ok], dirs[ok], atol=1e-5)  # float32 over 13 refractions
    L = lens.design.length_mm
    da = lens.film_z_mm - L
    l2 = (bx - fx) ** 2 + (by - fy) ** 2 + da**2
    w_np = area * da**2 / (l2 * l2) / b.solid_angle_sr
    np.testing.assert_allclose(w[ok], w_np[ok], rtol=1e-5)


def test_a_scene_with_a_traced_lens_renders_with_the_traced_sensor():
    import tomllib

    from facadebench.render import build
    from facadebench.render.imageset import resolve_scene
    from facadebench.render.render import render_station
    from facadebench.scenes.scene import parse_scene, preset_path

    data = tomllib.loads(preset_path("quick").read_text())
    del data["camera"]["params"]
    data["camera"].update(
        {"lens": "traced", "traced": {"design": "wide-22mm", "focal_mm": 20.0, "f_number": 8.0}}
    )
    sc = parse_scene(data, file="t.toml")
    assert resolve_scene(sc).camera.lens == sc.camera.lens  # no longer refused
    d = build.mitsuba_scene_dict(sc, sc.stations[0], spp=1, resolution_scale=0.05)
    assert d["camera"]["type"] == traced_sensor.PLUGIN
    r = render_station(sc, sc.stations[0], spp=2, resolution_scale=0.05)
    assert r.image.shape == (40, 60) and np.isfinite(r.image).all() and r.image.mean() > 0


def test_a_new_station_reuses_the_compiled_kernel(mi):
    """The pose enters the kernel as ``dr.opaque`` values (evaluated variables of width 1), not
    as literals: a new station changes the values the compiled kernel reads, not its code.
    (Checked on the variables, the cause: cache hits between consecutive ``mi.render`` calls
    are no deterministic observable, since Dr.Jit alternates between variants of the kernel
    whose choice depends on what the process rendered before; three hashes were seen over
    five renders.  A literal pose makes every entry below ``Literal`` and fails.)"""
    import drjit as dr

    lens = TracedLens.from_settings(read_design("telephoto-250mm"))
    fmt = _format(lens, diag_over_circle=0.9)
    for a in (0.0, 0.3, -0.5):
        c, s = math.cos(a), math.sin(a)
        R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        cam = traced_sensor.sensor_dict(lens, fmt, X0=np.array([a, 2 * a, -a]), R_wc=R, spp=4, seed=1)
        sensor = mi.load_dict(
            {"type": "scene", "integrator": {"type": "path"}, "camera": cam, **SKY}
        ).sensors()[0]
        pose = [*sensor.X0, *(v for row in sensor.R for v in row)]
        assert all(isinstance(v, mi.Float) and dr.width(v) == 1 for v in pose)
        assert all(v.state == dr.VarState.Evaluated for v in pose)
        np.testing.assert_allclose([v[0] for v in sensor.X0], [a, 2 * a, -a], atol=1e-6)
