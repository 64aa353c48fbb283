"""The site's baked surfaces (``[site] indirect = "baked"``, render/site.py): the ground, the
wall's body, the surroundings and the caster as emitters of their baked radiance, traced to
depth 2, give the image of the exact path at depth 3 (``indirect = "traced"``)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from facadebench.render import build
from facadebench.render import site as render_site
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import load_scene, parse_scene
from facadebench.scenes.site import site_facts, site_indirect

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "site.toml"
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _scene(**site):
    d = tomllib.loads(EXAMPLE.read_text())
    d["site"].update(site)
    return parse_scene(d)


def test_baked_is_the_default_and_traced_the_exact_path():
    import mitsuba as mi

    baked = load_scene(str(EXAMPLE))
    assert baked.site.indirect == "baked" and site_indirect(baked) == "baked"
    assert site_facts(baked)["indirect"] == "baked"
    d = build.mitsuba_scene_dict(baked, "ST1", resolution_scale=0.05)
    assert d["integrator"]["max_depth"] == 2
    for key in ("ground", "wall", "surroundings", "caster"):
        assert isinstance(d[key], mi.Mesh) and d[key].emitter() is not None, key
        assert d[key].bsdf().flags() == 0, key  # no lobe: no emitter sampling, no bounce there
        assert d[key].emitter().sampling_weight() == 0.0, key
    assert d["slope"].emitter() is None and d["targets"].emitter() is None
    traced = _scene(indirect="traced")
    t = build.mitsuba_scene_dict(traced, "ST1", resolution_scale=0.05)
    assert t["integrator"]["max_depth"] == 3 and t["caster"]["type"] == "cube"
    assert all(t[k].emitter() is None for k in ("ground", "wall", "surroundings"))
    # the sunsky's own emitter (a sun disc) renders traced; baked is refused with it
    assert _scene(sunsky_mode="emitter").site.indirect == "traced"
    with pytest.raises(SceneError, match="indirect"):
        _scene(sunsky_mode="emitter", indirect="baked")
    # the bake stands in for the third vertex of a path: another max_depth is traced
    d = tomllib.loads(EXAMPLE.read_text())
    d["render"]["max_depth"] = 4
    assert site_indirect(parse_scene(d)) == "traced"


def test_baked_sun_shadows_are_the_ray_traced_ones():
    # the baked surfaces' sun visibility is analytic (rays against the convex occluders); at
    # 20 000 random points on the baked parts it must be Mitsuba's ray test against the real
    # geometry: the shadow edges are exact, not a texel's width (points within 2 mm of an edge
    # of the occluders' shadows are left out: float32 rounding)
    import drjit as dr
    import mitsuba as mi

    scene = load_scene(str(EXAMPLE))
    build.ensure_variant()
    t = build.mitsuba_scene_dict(_scene(indirect="traced"), "ST1", resolution_scale=0.05)
    geo = mi.load_dict(
        {k: t[k] for k in ("type", "slope", "targets", "ground", "wall", "surroundings", "caster")}
    )
    s = np.asarray(scene.lighting.sun_direction, float)
    planes = render_site.occluders(scene)
    rng = np.random.default_rng(3)
    P, N = [], []
    for part in render_site.baked_parts(scene):
        tri = part.faces[rng.integers(0, len(part.faces), 5000)]
        b = rng.dirichlet([1.0, 1.0, 1.0], len(tri))
        p = np.einsum("ki,kij->kj", b, part.pos[tri])
        n = part.normal[tri[:, 0]]
        keep = n @ s > 0.05  # facing the sun
        if part.name == "ground":
            keep &= np.abs(p[:, 0]) < 12.0
            keep &= np.abs(p[:, 2] + 5.0) < 15.0
        P.append(p[keep])
        N.append(n[keep])
    P, N = np.concatenate(P), np.concatenate(N)
    ours = render_site.sun_visible(P, s, planes)
    o = P + 2e-4 * N
    ray = mi.Ray3f(
        mi.Point3f(*[mi.Float(o[:, i]) for i in range(3)]),
        mi.Vector3f(*[mi.Float(np.full(len(o), c)) for c in s]),
    )
    theirs = ~np.array(geo.ray_test(ray))
    dr.eval()
    # points within 2 mm (along their surface) of a shadow's edge: those whose state a shift
    # of 2 mm in the plane changes
    a = np.where(np.abs(N[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(N, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(N, t1)
    shifted = [render_site.sun_visible(P + sg * 2e-3 * t, s, planes) for t in (t1, t2) for sg in (-1.0, 1.0)]
    near_edge = np.any([v != ours for v in shifted], axis=0)
    assert (~ours).sum() > 500 and ours.sum() > 500  # both sides well sampled
    assert near_edge.sum() < 0.02 * len(P)
    assert np.array_equal(ours[~near_edge], theirs[~near_edge])


def _render_pair(baked, station: str, *, scale: float, spp: int = 128):
    """``baked`` and the same scene with ``indirect = "traced"`` from ``station``: luminance
    images (the exact path at depth 3, at depth 2, and baked) and the regions (the wall lit and
    in the caster's shadow, the ground, the surroundings: pixels wholly on one surface)."""
    import mitsuba as mi

    from facadebench.scenes.scene import scene_to_dict

    build.ensure_variant()
    d = scene_to_dict(baked)
    d["site"]["indirect"] = "traced"
    t = build.mitsuba_scene_dict(parse_scene(d), station, resolution_scale=scale)
    aov = {"type": "aov", "aovs": "z:depth"}
    z_all = np.array(mi.render(mi.load_dict({**t, "integrator": aov}), spp=16))[..., 0]
    regions = {}
    for key in [k for k in ("slope", "ground", "surroundings") if k in t]:
        one = {"type": "scene", "camera": t["camera"], key: t[key], "integrator": aov}
        z = np.array(mi.render(mi.load_dict(one), spp=16))[..., 0]
        regions[key] = (z > 0) & (np.abs(z_all - z) < 1e-3 * np.maximum(z, 1.0))

    def render(dd):
        return np.array(mi.render(mi.load_dict(dd), spp=spp, seed=5))[..., :3] @ LUMA

    images = {
        "depth 3": render(t),
        "depth 2": render({**t, "integrator": {"type": "path", "max_depth": 2}}),
        "baked": render(build.mitsuba_scene_dict(baked, station, resolution_scale=scale)),
    }
    ref = images["depth 3"]
    wall = regions.pop("slope")
    lit = ref > 0.5 * np.median(ref[wall])
    return images, {"lit": wall & lit, "shadow": wall & ~lit, **regions}


@pytest.fixture(scope="module")
def baked_and_traced():
    """The example site from ST1 at 0.1 scale (120 x 80 px), 128 spp (:func:`_render_pair`)."""
    return _render_pair(load_scene(str(EXAMPLE)), "ST1", scale=0.1)


@pytest.mark.slow
def test_baked_wall_ground_and_surroundings_match_depth_3(baked_and_traced):
    # What depth 3 gives the wall is the single-bounce radiance of what it sees; baked, that
    # light is the emitters' (the same sun, sky and occlusion), so the region means must agree
    # within the bake's quadrature error and the Monte Carlo error of a mean over 10^2-10^4
    # pixels at 128 spp (<= 0.3 %): 0.5 % on the lit wall, 1.5 % in the parapet's shadow (few
    # pixels, a quarter of the light), 1 % on the ground and 2 % on the surroundings (their
    # second bounce is baked with 144 paths per vertex). The sensor's shot noise per pixel is
    # 1.3 % lit and 2.6 % in shadow (docs/benchmarks.md). Depth 2 traced misses that light by
    # 6 % and 25 % (the check can fail).
    images, regions = baked_and_traced
    ref = images["depth 3"]
    tol = {"lit": 0.005, "shadow": 0.015, "ground": 0.01, "surroundings": 0.02}
    for name, m in regions.items():
        assert m.sum() > 40, name
        rel = images["baked"][m].mean() / ref[m].mean() - 1.0
        assert abs(rel) < tol[name], (name, rel)
    for name in ("lit", "shadow"):
        m = regions[name]
        assert images["depth 2"][m].mean() / ref[m].mean() - 1.0 < -3 * tol[name], name


@pytest.mark.slow
def test_baked_ground_pixels_each_match_depth_3(baked_and_traced):
    # pixel by pixel on the ground (the sun's shadows on it included): the baked image is the
    # depth-3 image up to the Monte Carlo noise of the latter at 128 spp (the baked ground has
    # none: one lookup per camera ray). The median relative difference within 2 %, and 99 % of
    # the pixels within 5 x the depth-3 image's own noise there (its lit ground's per-pixel
    # noise is 0.7 % at 128 spp; in the wall's cast shadow and at the building's foot more)
    images, regions = baked_and_traced
    m = regions["ground"]
    ref = images["depth 3"][m]
    for name, bound in (("baked", 1.0), ("depth 2", -1.0)):  # depth 2 misses 5 %: the check can fail
        rel = images[name][m] / ref - 1.0
        ok = abs(np.median(rel)) < 0.01 and np.quantile(np.abs(rel), 0.99) < 0.05
        assert ok == (bound > 0), (name, np.median(rel), np.quantile(np.abs(rel), 0.99))


@pytest.mark.slow
def test_baked_sun_shadow_on_the_ground_is_where_depth_3_has_it():
    # an overhang 3 m deep under a high sun throws its shadow onto the ground in front of the
    # wall; the baked ground's shadow (analytic, exact) must cover the same pixels as the
    # traced one's: the sunlit and shadowed ground differ by 3 x, so a threshold halfway
    # classifies every pixel but those the edge crosses (at most the pixels next to the
    # traced shadow's edge may differ; a texel-sized edge would shift it by whole pixels)
    d = tomllib.loads(EXAMPLE.read_text())
    d["site"]["caster"] = {"kind": "overhang", "depth_m": 3.0, "gap_m": 0.3, "height_m": 0.15}
    d["site"]["sun"] = {"azimuth_deg": 80.0, "elevation_deg": 75.0}
    images, regions = _render_pair(parse_scene(d), "ST1", scale=0.1, spp=64)
    m = regions["ground"]
    ref, baked = images["depth 3"], images["baked"]
    lit_level, shadow_level = np.quantile(ref[m], 0.9), np.quantile(ref[m], 0.02)
    cut = 0.5 * (lit_level + shadow_level)
    s_ref, s_baked = m & (ref < cut), m & (baked < cut)
    assert s_ref.sum() > 100 and (m & ~s_ref).sum() > 100  # the shadow is in view, and sunlit ground
    edge = np.zeros_like(s_ref)
    for ax in (0, 1):
        for sh in (-1, 1):
            edge |= s_ref != np.roll(s_ref, sh, axis=ax)
    differ = s_ref ^ s_baked
    assert differ.sum() <= 0.5 * (edge & m).sum() and not (differ & ~edge).any()


@pytest.mark.slow
def test_baked_matches_depth_3_under_the_uniform_sky_and_with_no_other_surface():
    # the lab's directional sun and constant sky (sky = "uniform") bake as the sunsky does; a
    # site with no surface but the face bakes nothing (depth 2 is then depth 3: the face sees
    # only the sky). Tolerances as above, wider for 64 spp on 96 x 64 px (the mean's Monte
    # Carlo error <= 0.5 % in the shadow's few pixels)
    d = tomllib.loads(EXAMPLE.read_text())
    d["site"]["sky"] = "uniform"
    del d["site"]["turbidity"], d["site"]["sunsky_mode"]
    images, regions = _render_pair(parse_scene(d), "ST3", scale=0.08, spp=64)
    tol = {"lit": 0.005, "shadow": 0.02, "ground": 0.01, "surroundings": 0.02}
    for name, m in regions.items():
        assert m.sum() > 20, name
        rel = images["baked"][m].mean() / images["depth 3"][m].mean() - 1.0
        assert abs(rel) < tol[name], (name, rel)
    for k in ("ground", "surroundings", "caster"):
        d["site"].pop(k)
    d["site"]["wall_thickness_m"] = 0.0
    images, regions = _render_pair(parse_scene(d), "ST3", scale=0.08, spp=64)
    m = regions["lit"]
    assert abs(images["baked"][m].mean() / images["depth 3"][m].mean() - 1.0) < 0.005
