"""The site's Mitsuba geometry and emitters (``[site]``, :mod:`scenes.site`).

:func:`add_site` turns the lab dict of :func:`render.build.mitsuba_scene_dict` into a site
(object space, metres; docs/conventions.md):

* **slope**: the lab's rectangle as two triangles (1 mm behind the nominal plane), its albedo an RGB bitmap
  (:func:`wall_albedo_rgb`: the noise texture of ``[slope]`` as a relative factor, times the
  wall's RGB albedo, times the mortar joints and the weathering of ``[site.texture]``);
* **wall**: the wall's body behind the face, a prism from the face back ``wall_thickness_m``
  (along the normal; horizontal top and bottom), its top and ends visible (no front face);
* **targets**: the decals of :func:`render.build.decal_geometry` with RGB white and black;
* **ground**: a square at Y = 0 of half-side ``ground.radius_m`` (to the horizon);
  **surroundings**: a vertical rectangle behind the wall, facing the cameras;
  **caster**: a ``cube`` over :func:`scenes.site.caster_box`. All two-sided diffuse.
* **sky**: ``uniform`` keeps the lab's ``directional`` sun and ``constant`` sky; ``sunsky``
  puts Mitsuba's sunsky model (Hosek-Wilkie sky, sun disc of 0.5358 deg; its up axis on +Y,
  the sun at ``lighting.sun_direction``, the ground's albedo as the model's ground albedo)
  in their place, scaled (:func:`sunsky_scales`) so that the sun's irradiance normal to it
  is ``lighting.sun_irradiance`` and the sky's cosine-weighted mean radiance over the upper
  hemisphere (horizontal sky irradiance / pi) is ``lighting.sky_radiance`` (luminance): the
  exposure of :mod:`render.imaging` holds as it is. ``sunsky_mode = "baked"`` (default)
  renders the model's sky from an ``envmap`` of :data:`SKY_ROWS` x 2 :data:`SKY_ROWS` texels
  evaluated from the ``sunsky`` emitter at load (:func:`baked_sunsky`) and the sun as a ``directional`` light of
  the model's sun colour (a point sun: the shadow's edge as sharp as the geometric truth);
  ``"emitter"`` renders with the ``sunsky`` emitter itself (a sun disc with its penumbra;
  about 1.5 x the render time of "baked", docs/benchmarks.md).

**indirect** (``[site] indirect``, :func:`scenes.site.site_indirect`): ``"traced"`` renders the
above with the path tracer at the scene's ``max_depth``. ``"baked"`` (the default) replaces
every surface but the face and the targets (:func:`baked_parts`) by an ``area`` emitter of its
baked radiance on a mesh whose BSDF has no lobe (:class:`EmitterOnlyBSDF`: the path integrator
samples no emitter there and ends the path) and traces to depth 2, so that the wall gets, as at
depth 3, the single-bounce radiance L1 = rho (E_sun + E_sky) / pi of what it sees: the sun's
term analytic in the kernel (:class:`BakedRadiance`: the cosine and a ray against the convex
:func:`occluders`, exact shadow edges), the sky's irradiance with its occlusion from ray tests
at the vertices of a graded grid (:func:`sky_irradiance`, linear between them). A camera ray
(any ray not leaving the face) sees L1 plus what depth 3 adds there, rho E_2 / pi, E_2 the
light of the face and the other surfaces at the vertex (:func:`second_irradiance`, Mitsuba's
path integrator). The ground is two triangles and two maps over a warped grid
(:class:`GroundWarp`): a fine ground mesh cost the render 2 x. Computed once per scene in a
process (every station shares it); docs/benchmarks.md has its checks against depth 3.

Mitsuba 3.9.1's ``sunsky`` plugin loads in ``llvm_ad_rgb`` and ``scalar_rgb`` alike (the
renderer itself runs the JIT variants only, :mod:`render.variant`); the site was rendered and
tested in ``llvm_ad_rgb`` (the mono and CUDA variants are untested here).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np

from facadebench.scenes.codebook import get_family
from facadebench.scenes.scene import Lighting, Scene
from facadebench.scenes.site import Site, caster_box, site_indirect, wall_back_m

from . import build

__all__ = [
    "BAKE_CELLS_PER_HEIGHT",
    "FACE_SLAB_M",
    "GROUND_GROWTH",
    "GROUND_WARP_SCALE",
    "SECOND_RAYS_SIDE",
    "SKY_RAYS_SIDE",
    "SKY_ROWS",
    "BakedPart",
    "GroundWarp",
    "add_site",
    "baked_parts",
    "baked_sunsky",
    "occluders",
    "second_irradiance",
    "site_height_m",
    "sky_irradiance",
    "sun_visible",
    "envmap_directions",
    "ground_square",
    "sunsky_scales",
    "wall_albedo_rgb",
    "wall_body",
]

#: the wall's body lies this far behind the nominal plane, behind the textured face (m)
BODY_OFFSET_M = 2e-3
_LUMA = np.array([0.2126, 0.7152, 0.0722])
#: rows of the baked sky's envmap (2 x as many columns: 1.4 deg texels). The sky without the
#: sun's disc is smooth: bilinear between texels it is the sunsky's radiance within 2 % in any
#: direction (median 0.4 %) and its irradiance on any plane within 0.05 % of a 512-row map's;
#: every path that ends in the sky reads it, and the site renders 4-6 % faster than with 256
#: rows (docs/benchmarks.md)
SKY_ROWS = 128
_colour_classes: dict[str, type] = {}


# ------------------------------------------------------------------------------ the wall


@functools.lru_cache(maxsize=2)
def _wall_albedo_cached(scene_slope, site: Site, texel_m: float | None) -> np.ndarray:
    slope = scene_slope
    grey = build.concrete_albedo(slope, texel_m)
    rows, cols = grey.shape
    f = grey.astype(np.float64) / float(slope.albedo)
    w, h = slope.width_m, slope.slant_height_m
    x = -0.5 * w + (np.arange(cols) + 0.5) * (w / cols)  # column centres (m)
    s = h - (np.arange(rows) + 0.5) * (h / rows)  # row centres, row 0 at the top (m)
    tx = site.texture
    if tx.joints == "blocks":
        bw, bh, jw = tx.block_width_m, tx.block_height_m, tx.joint_width_m
        course = np.floor(s / bh)
        sm = np.mod(s, bh)
        xm = np.mod(x[None, :] + 0.5 * w + 0.5 * bw * (course[:, None] % 2), bw)
        joint = (np.minimum(xm, bw - xm) < 0.5 * jw) | (np.minimum(sm, bh - sm)[:, None] < 0.5 * jw)
        f = np.where(joint, f * (1.0 - tx.joint_darkening), f)
    if tx.weathering > 0:
        rng = np.random.default_rng([int(tx.weathering_seed), 0x57EA])
        # run-off streaks: a smooth random profile along x (correlation ~0.15 m), its positive
        # part, fading down the face over a length that varies smoothly along x (0.3-2 m)
        sig = max(1.0, 0.15 / (w / cols))
        k = np.exp(-0.5 * (np.arange(-int(4 * sig), int(4 * sig) + 1) / sig) ** 2)

        def smooth():
            p = np.convolve(rng.standard_normal(cols), k, mode="same")
            return (p - p.mean()) / (p.std() or 1.0)

        prof = np.clip(smooth(), 0.0, None)
        streak = prof / (prof.max() or 1.0)
        q = smooth()
        length = 0.3 + 1.7 * (q - q.min()) / (np.ptp(q) or 1.0)
        fade = np.exp(-(h - s)[:, None] / length[None, :])
        grime = np.exp(-s / 0.25)  # splash grime at the foot
        dark = tx.weathering * (0.6 * fade * streak[None, :] + 0.3 * grime[:, None])
        f = f * (1.0 - np.clip(dark, 0.0, 0.9))
    rgb = f[:, :, None] * np.asarray(site.wall_rgb(slope), float)[None, None, :]
    a = np.clip(rgb, 0.02, 0.98).astype(np.float32)
    a.setflags(write=False)
    return a


def wall_albedo_rgb(scene: Scene, texel_m: float | None = None) -> np.ndarray:
    """The face's RGB albedo, float32 (rows, cols, 3), read-only; row 0 at the top edge
    (s = slant height), column 0 at x = -width/2, texels as :func:`render.build.concrete_albedo`.

    ``concrete_albedo / slope.albedo`` (the noise texture as a factor around 1; 1 for
    ``texture = "uniform"``) times the wall's RGB albedo; mortar joints (``joints =
    "blocks"``, running bond) times ``1 - joint_darkening``; weathering darkens by up to
    ``weathering`` x (0.6 streaks fading down from the top edge + 0.3 grime at the foot);
    clipped to [0.02, 0.98].
    """
    return _wall_albedo_cached(scene.slope, scene.site, texel_m)


def _twosided(rgb) -> dict:
    return {
        "type": "twosided",
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(c) for c in rgb]}},
    }


def _slope_face(scene: Scene, texel_m: float):
    """The face as a two-triangle mesh (the lab's rectangle, 1 mm behind the nominal plane)
    with texture coordinates (0, 0) at (x = -w/2, s = 0) and (1, 1) at (w/2, slant height)."""
    import mitsuba as mi

    slope = scene.slope
    w2, h = 0.5 * slope.width_m, slope.slant_height_m
    xs, ss = np.array([-w2, w2, w2, -w2]), np.array([0.0, 0.0, h, h])
    pos = slope.world_from_slope(xs, ss) - build.SLOPE_OFFSET_M * slope.normal
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    a = wall_albedo_rgb(scene, texel_m)
    data = np.ascontiguousarray(a[::-1, :, :])  # bitmap row 0 at uv.y = 0 (s = 0)
    refl = {
        "type": "bitmap",
        "bitmap": mi.Bitmap(data, mi.Bitmap.PixelFormat.RGB),
        "filter_type": "bilinear",
        "wrap_mode": "clamp",
        "raw": True,
    }
    faces = np.array([[0, 1, 2], [0, 2, 3]])  # counter-clockwise seen from the front: normal +n
    return _mesh("slope", pos, faces, {"type": "diffuse", "reflectance": refl}, uv=uv)


def _mesh(
    name: str,
    pos: np.ndarray,
    faces: np.ndarray,
    bsdf: dict | Any,
    *,
    uv: np.ndarray | None = None,
    emitter: Any = None,
    attributes: dict[str, np.ndarray] | None = None,
):
    """A triangle mesh (flat shaded): vertices (n, 3) m, triangles (k, 3), optional uv (n, 2),
    an optional emitter (a loaded ``area``) and per-vertex attributes (``vertex_*``: (n, c)).

    Meshes, not Mitsuba's analytic ``disk`` / ``rectangle``: on the LLVM backend an analytic
    shape is an Embree user geometry called back into the kernel: a ground ``disk`` cost 1.5 x
    the render time of the same disc in triangles (docs/benchmarks.md)."""
    import drjit as dr
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(
        name, vertex_count=len(pos), face_count=len(faces), has_vertex_normals=False,
        has_vertex_texcoords=uv is not None, props=props,
    )  # fmt: skip
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(
        mi.Point3f(*[mi.Float(pos[:, i].astype(np.float32)) for i in range(3)])
    )
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    if uv is not None:
        params["vertex_texcoords"] = mi.Float(np.asarray(uv, np.float32).ravel())
    params.update()
    for key, values in (attributes or {}).items():
        v = np.asarray(values, np.float32)
        mesh.add_attribute(key, v.shape[1], mi.Float(v.ravel()))
    return mesh


def ground_square(half_side_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The ground: a square of half-side ``half_side_m`` at Y = 0 centred on O, two triangles
    facing +Y (vertices (4, 3), triangles (2, 3)).

    Two triangles, the fewest (a fan of 64 thin ones around O rendered the whole site 4 %
    slower, within the noise). The horizon lies 5-7 km away by direction at the default size,
    below 0.03 deg from a camera 2 m up."""
    r = float(half_side_m)
    pos = np.array([[-r, 0.0, -r], [r, 0.0, -r], [r, 0.0, r], [-r, 0.0, r]])
    return pos, np.array([[0, 2, 1], [0, 3, 2]])


def wall_body(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """The wall's body: vertices (8, 3) m and triangles (8, 3) of its top, back and two ends.

    Front vertices on the face (:data:`BODY_OFFSET_M` behind it) at s = 0 and s = slant
    height, back vertices :func:`scenes.site.wall_back_m` behind them horizontally.
    """
    sl = scene.slope
    back = wall_back_m(scene)
    off = -BODY_OFFSET_M * sl.normal
    w2 = 0.5 * sl.width_m
    foot = np.array([0.0, 0.0, 0.0]) + off
    top = sl.world_from_slope(0.0, sl.slant_height_m) + off
    bz = np.array([0.0, 0.0, -back])
    prof = [foot, top, top + bz, foot + bz]  # front foot, front top, back top, back foot
    pos = np.array([[sx * w2, p[1], p[2]] for sx in (-1.0, 1.0) for p in prof])  # 0-3 left, 4-7 right
    quads = [(1, 5, 6, 2), (2, 6, 7, 3), (0, 1, 2, 3), (4, 7, 6, 5)]  # top, back, left, right
    faces = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    return pos, faces


# ------------------------------------------------------------------------------ targets


def _colour_texture_class():
    import drjit as dr
    import mitsuba as mi

    Base = build.register()

    class ColourTargetTexture(Base):
        """The analytic target texture with RGB white and black (the base's value as a mask)."""

        def configure_rgb(self, codes, family, *, white_rgb, black_rgb):
            self.configure(codes, family, white=1.0, black=0.0)
            self.white_rgb, self.black_rgb = tuple(white_rgb), tuple(black_rgb)
            self._w3 = mi.Color3f(*[dr.opaque(mi.Float, float(c)) for c in white_rgb])
            self._b3 = mi.Color3f(*[dr.opaque(mi.Float, float(c)) for c in black_rgb])
            self._wl = float(np.dot(_LUMA, white_rgb))
            self._bl = float(np.dot(_LUMA, black_rgb))
            return self

        def eval(self, si, active=True):
            m = self.value(si, active)
            if mi.is_rgb:
                return mi.UnpolarizedSpectrum(self._b3 + (self._w3 - self._b3) * m)
            return mi.UnpolarizedSpectrum(self._bl + (self._wl - self._bl) * m)

        def eval_1(self, si, active=True):
            return self._bl + (self._wl - self._bl) * self.value(si, active)

        def eval_3(self, si, active=True):
            return self._b3 + (self._w3 - self._b3) * self.value(si, active)

        def mean(self):
            return 0.5 * (self._wl + self._bl)

        def max(self):
            return self._wl

    return ColourTargetTexture


def _target_mesh(scene: Scene):
    import mitsuba as mi

    v = mi.variant()
    if v not in _colour_classes:
        _colour_classes[v] = _colour_texture_class()
    fam = get_family(scene.targets.family)
    site = scene.site
    tex = _colour_classes[v]().configure_rgb(
        [t.code for t in scene.targets.items],
        fam,
        white_rgb=site.target_white_rgb,
        black_rgb=site.target_black_rgb,
    )
    pos, faces, uv = build.decal_geometry(scene)
    mesh = _mesh("targets", pos, faces, {"type": "diffuse", "reflectance": tex}, uv=uv)
    return mesh, tex


# ------------------------------------------------------------------------------ sunsky


def _sunsky_dict(site: Site, lighting: Lighting, *, sun_scale: float, sky_scale: float) -> dict:
    import mitsuba as mi

    ground = site.ground.albedo_rgb if site.ground is not None else (0.3, 0.3, 0.3)
    return {
        "type": "sunsky",
        "sun_direction": [float(c) for c in lighting.sun_direction],
        "turbidity": float(site.turbidity),
        "albedo": {"type": "rgb", "value": [float(c) for c in ground]},
        "to_world": mi.ScalarTransform4f().rotate([1.0, 0.0, 0.0], -90.0),  # local +z (up) -> +Y
        "sun_scale": float(sun_scale),
        "sky_scale": float(sky_scale),
    }


def _eval_rgb(emitter_dict: dict, dirs: np.ndarray) -> np.ndarray:
    """Linear RGB (n, 3) of an emitter's radiance arriving from directions ``dirs`` (n, 3)
    (a mono variant: its value in every channel)."""
    import drjit as dr
    import mitsuba as mi

    em = mi.load_dict({"type": "scene", "e": emitter_dict}).emitters()[0]
    si = dr.zeros(mi.SurfaceInteraction3f, len(dirs))
    si.wi = mi.Vector3f(*[mi.Float(-dirs[:, i].astype(np.float32)) for i in range(3)])
    v = np.array(em.eval(si), dtype=np.float64)
    if v.size in (1, 3) and len(dirs) > 1:  # a constant emitter: one value for every direction
        return np.tile(np.broadcast_to(v.ravel(), (3,)), (len(dirs), 1))
    v = v.reshape(-1, len(dirs)).T if v.shape[0] != len(dirs) else v.reshape(len(dirs), -1)
    return np.repeat(v[:, :1], 3, axis=1) if v.shape[1] == 1 else v[:, :3]


def _eval_luminance(emitter_dict: dict, dirs: np.ndarray) -> np.ndarray:
    """Luminance (n,) of an emitter's radiance arriving from directions ``dirs`` (n, 3)."""
    return _eval_rgb(emitter_dict, dirs) @ _LUMA


def envmap_directions(rows: int) -> np.ndarray:
    """Directions (rows, 2 rows, 3) of the texel centres of a Mitsuba ``envmap`` (its frame:
    ``u = atan2(x, -z) / 2 pi``, ``v = acos(y) / pi``; row 0 at the zenith +Y)."""
    cols = 2 * rows
    th = (np.arange(rows) + 0.5) * (math.pi / rows)
    ph = (np.arange(cols) + 0.5) * (2 * math.pi / cols)
    T, P = np.meshgrid(th, ph, indexing="ij")
    return np.stack([np.sin(T) * np.sin(P), np.cos(T), -np.sin(T) * np.cos(P)], axis=-1)


@functools.lru_cache(maxsize=4)
def _baked(variant: str, site: Site, lighting: Lighting, rows: int) -> tuple[np.ndarray, np.ndarray]:
    k = sunsky_scales(site, lighting)
    dirs = envmap_directions(rows)
    sky = _eval_rgb(
        _sunsky_dict(site, lighting, sun_scale=0.0, sky_scale=k["sky_scale"]), dirs.reshape(-1, 3)
    )
    sky = sky.reshape(rows, 2 * rows, 3).astype(np.float32)
    sky.setflags(write=False)
    sun = _eval_rgb(
        _sunsky_dict(site, lighting, sun_scale=1.0, sky_scale=0.0),
        np.asarray(lighting.sun_direction)[None, :],
    )[0]
    colour = sun / float(sun @ _LUMA)  # the sun's colour, luminance 1
    colour.setflags(write=False)
    return sky, colour


def baked_sunsky(site: Site, lighting: Lighting, *, rows: int = SKY_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """The sunsky as ``sunsky_mode = "baked"`` renders it: the sky alone (the sun's disc left
    out), scaled by :func:`sunsky_scales`, at the texel centres of an ``envmap`` of ``rows`` x
    ``2 rows`` (:func:`envmap_directions`; float32 (rows, 2 rows, 3), read-only), and the sun's
    colour (RGB (3,) of luminance 1: the sunsky's sun radiance at the disc's centre)."""
    import mitsuba as mi

    return _baked(mi.variant(), site, lighting, int(rows))


@functools.lru_cache(maxsize=8)
def _model_irradiance(variant: str, site: Site, unit: Lighting) -> tuple[float, float]:
    s = np.asarray(unit.sun_direction, float)
    # the sun alone: its irradiance normal to it, over a cone 1.25 x the disc's half-angle
    a = np.array([1.0, 0.0, 0.0]) if abs(s[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    t1 = np.cross(s, a)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(s, t1)
    th_max = math.radians(1.25 * 0.5 * 0.5358)
    nt, nphi = 400, 64
    th = (np.arange(nt) + 0.5) * (th_max / nt)
    ph = (np.arange(nphi) + 0.5) * (2 * math.pi / nphi)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = (
        np.cos(T)[..., None] * s
        + (np.sin(T) * np.cos(P))[..., None] * t1
        + (np.sin(T) * np.sin(P))[..., None] * t2
    ).reshape(-1, 3)
    L = _eval_luminance(_sunsky_dict(site, unit, sun_scale=1.0, sky_scale=0.0), d)
    w = (np.cos(T) * np.sin(T)).ravel() * (th_max / nt) * (2 * math.pi / nphi)
    e_sun = float((L * w).sum())
    # the sky alone: horizontal irradiance over the upper hemisphere
    nt, nphi = 180, 360
    th = (np.arange(nt) + 0.5) * (0.5 * math.pi / nt)
    ph = (np.arange(nphi) + 0.5) * (2 * math.pi / nphi)
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], axis=-1).reshape(-1, 3)
    L = _eval_luminance(_sunsky_dict(site, unit, sun_scale=0.0, sky_scale=1.0), d)
    w = (np.cos(T) * np.sin(T)).ravel() * (0.5 * math.pi / nt) * (2 * math.pi / nphi)
    e_sky = float((L * w).sum())
    return e_sun, e_sky


def sunsky_scales(site: Site, lighting: Lighting) -> dict[str, float]:
    """The ``sun_scale`` and ``sky_scale`` of the sunsky (module docstring) and what they rest
    on: the model's sun irradiance normal to the sun (``model_sun_irradiance``, luminance,
    integrated over the sun's disc) and its horizontal sky irradiance (``model_sky_irradiance``,
    the sky alone over the upper hemisphere, 180 x 360 directions)."""
    import mitsuba as mi

    unit = dataclasses.replace(lighting, sun_irradiance=1.0, sky_radiance=1.0)  # the model's own scale
    e_sun, e_sky = _model_irradiance(mi.variant(), site, unit)
    return {
        "sun_scale": lighting.sun_irradiance / e_sun if lighting.sun_irradiance > 0 else 0.0,
        "sky_scale": math.pi * lighting.sky_radiance / e_sky if lighting.sky_radiance > 0 else 0.0,
        "model_sun_irradiance": e_sun,
        "model_sky_irradiance": e_sky,
    }


# ------------------------------------------------------------------------------ baked surfaces

#: the sky irradiance of a baked surface's vertex: cosine-weighted rays on a stratified grid of
#: this many x this many cells (the same directions at every vertex of a plane: no noise)
SKY_RAYS_SIDE = 16
#: the baked surfaces' vertex spacing, the site's height (the top of the wall or of its caster)
#: over this; on the ground, that at the lines of the wall's foot, back and ends and of the
#: surroundings' foot and ends, growing away from them by :data:`GROUND_GROWTH` per vertex
BAKE_CELLS_PER_HEIGHT = 16
GROUND_GROWTH = 1.3
#: the rendered ground's map (:class:`GroundWarp`): its texels' spacing grows as h |x - f| / a
#: away from a feature f, a this many h (one texel more every 1 / GROUND_WARP_SCALE ~ 0.3 of
#: the distance, as the bake's vertices)
GROUND_WARP_SCALE = 3.0
#: a point closer to the sun than this along its ray does not shade itself (m)
_SUN_EPS_M = 1e-3
#: a ray whose origin lies this close to the face's plane (and within its width) comes off the
#: face or a target (they lie within 1 mm of the plane): a bounce, not a camera ray (m)
FACE_SLAB_M = 5e-3
#: the second bounce of a baked surface (:func:`second_irradiance`): cosine-weighted paths
#: per vertex on a stratified grid of this many x this many cells
SECOND_RAYS_SIDE = 12
#: the second bounce's rays start this far off the surface (beyond :data:`FACE_SLAB_M` from the
#: face's plane at the ground's vertices along the wall's foot) (m)
_SECOND_OFFSET_M = 2e-2


@dataclasses.dataclass(frozen=True)
class BakedPart:
    """A surface of the site other than the face, as :func:`add_site` bakes it: a mesh of
    vertices ``pos`` (n, 3) m and triangles ``faces`` (k, 3) (counter-clockwise seen from the
    front), the outward normal of each vertex's plane ``normal`` (n, 3), its ``albedo_rgb``."""

    name: str
    pos: np.ndarray
    faces: np.ndarray
    normal: np.ndarray
    albedo_rgb: tuple[float, float, float]
    #: the ground: its vertices' grid, node x (nx,) and z (nz,) (pos = their product, x major),
    #: and its :class:`GroundWarp` (rendered as two triangles and a map)
    grid: tuple[np.ndarray, np.ndarray] | None = None
    warp: GroundWarp | None = None


@dataclasses.dataclass(frozen=True)
class GroundWarp:
    """Where the ground's baked map puts its texels: along each axis the map coordinate is
    ``U(x) = sum_f (a / h) asinh((x - f) / a)`` over the features f (the wall's foot, ends and back
    and the surroundings' foot and ends, merged where closer than a), so the texels lie at most
    h apart at a feature and grow away from it (about ``h |x - f| / a``); ``a`` =
    :data:`GROUND_WARP_SCALE` h. Texel centres ``U^-1`` of ``U(-r) + (i + 1/2)`` over
    ``ceil(U(r) - U(-r))`` texels."""

    r: float
    h: float
    a: float
    features_x: tuple[float, ...]
    features_z: tuple[float, ...]

    def coordinate(self, x: np.ndarray | float, features: tuple[float, ...]) -> np.ndarray:
        """The map coordinate U of positions x (m) along an axis with these features (texels)."""
        return sum((self.a / self.h) * np.arcsinh((np.asarray(x, float) - f) / self.a) for f in features)

    def texel_centres(self, features: tuple[float, ...]) -> np.ndarray:
        """The texel centres (n,) along an axis with these features (m)."""
        lo, hi = self.coordinate(-self.r, features), self.coordinate(self.r, features)
        n = max(2, math.ceil(hi - lo))
        dense = np.concatenate([-np.geomspace(self.r, 1e-3, 4000), np.geomspace(1e-3, self.r, 4000)])
        dense = np.unique(np.concatenate([dense + f for f in features] + [dense]))
        dense = dense[np.abs(dense) <= self.r]
        u = lo + (np.arange(n) + 0.5) * ((hi - lo) / n)
        return np.interp(u, self.coordinate(dense, features), dense)


def _nodes(lo: float, hi: float, h: float, breaks=()) -> np.ndarray:
    """Nodes from lo to hi at most h apart, through every break inside."""
    pts = sorted({float(lo), float(hi), *[float(b) for b in breaks if lo < b < hi]})
    out = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, math.ceil((b - a) / h - 1e-9))
        out.extend(a + (b - a) * np.arange(n) / n)
    out.append(pts[-1])
    return np.array(out)


def _graded(r: float, h: float, features) -> np.ndarray:
    """Nodes on [-r, r] through every feature inside, spaced ``max(h, (GROUND_GROWTH - 1) x
    the distance to the nearest feature)``: h at the features, growing away from them."""
    f = np.array(sorted({float(x) for x in features if -r < x < r}))
    pts = [-float(r), *f.tolist(), float(r)]
    out = []
    for a, b in zip(pts[:-1], pts[1:]):
        xs = [a]
        while xs[-1] < b:
            x = xs[-1]
            xs.append(x + max(h, (GROUND_GROWTH - 1.0) * float(np.min(np.abs(f - x))) if len(f) else h))
        xs = np.array(xs)
        xs = a + (xs - a) * ((b - a) / (xs[-1] - a))
        out.extend(xs[:-1].tolist())
    out.append(float(r))
    return np.array(out)


def _grid(P: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A grid of vertices P (nu, nv, 3) as triangles facing ``normal``: (nu nv, 3), (k, 3)."""
    nu, nv = P.shape[:2]
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, e = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, e], -1).reshape(-1, 3)])
    pos = P.reshape(-1, 3)
    t = faces[0]
    if np.dot(np.cross(pos[t[1]] - pos[t[0]], pos[t[2]] - pos[t[0]]), normal) < 0:
        faces = faces[:, [0, 2, 1]]
    return pos, faces


def _quad(corners: np.ndarray, normal, h: float) -> tuple[np.ndarray, np.ndarray]:
    """A planar quad (4, 3) (corners in order round it) as a bilinear grid at most h apart."""
    p0, p1, p2, p3 = np.asarray(corners, float)
    us = _nodes(0.0, 1.0, h / max(np.linalg.norm(p1 - p0), np.linalg.norm(p2 - p3), 1e-9))
    vs = _nodes(0.0, 1.0, h / max(np.linalg.norm(p3 - p0), np.linalg.norm(p2 - p1), 1e-9))
    U, V = (g[..., None] for g in np.meshgrid(us, vs, indexing="ij"))
    P = (1 - U) * (1 - V) * p0 + U * (1 - V) * p1 + U * V * p2 + (1 - U) * V * p3
    return _grid(P, np.asarray(normal, float))


def _join(name: str, quads, albedo_rgb) -> BakedPart:
    pos, faces, nrm, n0 = [], [], [], 0
    for (p, f), normal in quads:
        pos.append(p)
        faces.append(f + n0)
        nrm.append(np.broadcast_to(np.asarray(normal, float), p.shape))
        n0 += len(p)
    return BakedPart(
        name, np.concatenate(pos), np.concatenate(faces), np.concatenate(nrm), tuple(map(float, albedo_rgb))
    )


def _box_faces(lo: np.ndarray, hi: np.ndarray):
    """The 6 faces of an axis-aligned box as (corners (4, 3), outward normal (3,))."""
    out = []
    for axis in range(3):
        for side, v in ((-1.0, lo[axis]), (1.0, hi[axis])):
            a, b = (axis + 1) % 3, (axis + 2) % 3
            c = np.zeros((4, 3))
            c[:, axis] = v
            c[:, a] = [lo[a], hi[a], hi[a], lo[a]]
            c[:, b] = [lo[b], lo[b], hi[b], hi[b]]
            n = np.zeros(3)
            n[axis] = side
            out.append((c, n))
    return out


def site_height_m(scene: Scene) -> float:
    """The height of the site's top (the wall's top edge or its caster's top), m (at least 1)."""
    sl = scene.slope
    top = sl.slant_height_m * math.sin(math.radians(sl.slope_deg))
    box = caster_box(scene)
    return max(1.0, top, float(box[1][1]) if box is not None else 0.0)


def baked_parts(scene: Scene) -> list[BakedPart]:
    """The surfaces ``[site] indirect = "baked"`` renders as emitters (every one but the face
    and the targets): the ground, the wall's body, the surroundings' front and the caster's
    box, as meshes of vertices at most ``site_height_m / BAKE_CELLS_PER_HEIGHT`` apart (the
    ground: that along the wall's foot, back and ends and the surroundings' foot and ends,
    growing away from them to the ground's edge)."""
    site, sl = scene.site, scene.slope
    H = site_height_m(scene)
    h = H / BAKE_CELLS_PER_HEIGHT
    w2, back = 0.5 * sl.width_m, wall_back_m(scene)
    parts = []
    if site.ground is not None:
        r = float(site.ground.radius_m)
        z_far = -site.surroundings.distance_m if site.surroundings is not None else -back
        zb = [0.0, -back, z_far]
        if site.surroundings is not None:
            xb = [-w2, w2, -0.5 * site.surroundings.width_m, 0.5 * site.surroundings.width_m]
        else:
            xb = [-w2, w2]
        xs = _graded(r, h, xb)
        zs = _graded(r, h, zb)
        X, Z = np.meshgrid(xs, zs, indexing="ij")
        P = np.stack([X, np.zeros_like(X), Z], -1)
        up = np.array([0.0, 1.0, 0.0])
        a = GROUND_WARP_SCALE * h

        def merged(fs):
            out = []
            for f in sorted(fs):
                if out and f - out[-1][-1] < a:
                    out[-1].append(f)
                else:
                    out.append([f])
                continue
            return tuple(float(np.mean(c)) for c in out)

        warp = GroundWarp(r=r, h=h, a=a, features_x=merged(xb), features_z=merged(zb))
        g = _join("ground", [(_grid(P, up), up)], site.ground.albedo_rgb)
        parts.append(dataclasses.replace(g, grid=(xs, zs), warp=warp))
    if site.wall_thickness_m > 0 or site.caster is not None:
        pos, _ = wall_body(scene)
        quads = [((1, 5, 6, 2), (0, 1, 0)), ((2, 6, 7, 3), (0, 0, -1)), ((0, 1, 2, 3), (-1, 0, 0))]
        quads.append(((4, 7, 6, 5), (1, 0, 0)))
        parts.append(_join("wall", [(_quad(pos[list(q)], n, h), n) for q, n in quads], site.wall_rgb(sl)))
    if site.surroundings is not None:
        s = site.surroundings
        sw2, z = 0.5 * s.width_m, -s.distance_m
        c = np.array([[-sw2, 0.0, z], [sw2, 0.0, z], [sw2, s.height_m, z], [-sw2, s.height_m, z]])
        n = np.array([0.0, 0.0, 1.0])
        parts.append(_join("surroundings", [(_quad(c, n, 2 * h), n)], s.albedo_rgb))
    box = caster_box(scene)
    if box is not None:
        rgb = site.caster.albedo_rgb or site.wall_rgb(sl)
        parts.append(_join("caster", [(_quad(c, n, h), n) for c, n in _box_faces(*box)], rgb))
    return parts


def occluders(scene: Scene) -> list[np.ndarray]:
    """The site's solids that cast the sun's shadows on the baked surfaces, each a convex
    polytope as its planes (k, 4): ``n . x <= d`` inside for rows (n_x, n_y, n_z, d), object
    space, m: the face with the wall's body behind it (2 mm thick without one), the caster's
    box, the surroundings (10 mm thick). The ground casts none (the sun is above it)."""
    from scipy.spatial import ConvexHull

    site, sl = scene.site, scene.slope
    w2, h = 0.5 * sl.width_m, sl.slant_height_m
    face = sl.world_from_slope(np.array([-w2, w2, w2, -w2]), np.array([0.0, 0.0, h, h]))
    face = face - build.SLOPE_OFFSET_M * sl.normal
    if site.wall_thickness_m > 0 or site.caster is not None:
        body = np.concatenate([face, wall_body(scene)[0]])
    else:
        body = np.concatenate([face, face - 2e-3 * sl.normal])
    solids = [body]
    box = caster_box(scene)
    if box is not None:
        lo, hi = box
        solids.append(np.array([[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1)
                                for j in (0, 1) for k in (0, 1)]))  # fmt: skip
    if site.surroundings is not None:
        s = site.surroundings
        sw2, z = 0.5 * s.width_m, -s.distance_m
        c = np.array([[-sw2, 0.0, z], [sw2, 0.0, z], [sw2, s.height_m, z], [-sw2, s.height_m, z]])
        solids.append(np.concatenate([c, c - [0.0, 0.0, 0.01]]))
    out = []
    for pts in solids:
        eq = ConvexHull(pts).equations  # a . x + e <= 0 inside
        planes = np.unique(np.round(np.column_stack([eq[:, :3], -eq[:, 3]]), 9), axis=0)
        out.append(planes)
    return out


def sun_visible(points_m: np.ndarray, sun_direction: np.ndarray, planes: list[np.ndarray]) -> np.ndarray:
    """Whether the ray from each point (..., 3) toward the sun (unit (3,)) misses every
    polytope of :func:`occluders` (numpy; the kernel's :class:`BakedRadiance` does the same)."""
    P = np.asarray(points_m, float)
    s = np.asarray(sun_direction, float)
    lit = np.ones(P.shape[:-1], bool)
    for pl in planes:
        t_near = np.full(P.shape[:-1], -np.inf)
        t_far = np.full(P.shape[:-1], np.inf)
        miss = np.zeros(P.shape[:-1], bool)
        for nx, ny, nz, d in pl:
            ns = nx * s[0] + ny * s[1] + nz * s[2]
            npp = P @ np.array([nx, ny, nz])
            if abs(ns) < 1e-12:
                miss |= npp > d
            elif ns > 0:
                t_far = np.minimum(t_far, (d - npp) / ns)
            else:
                t_near = np.maximum(t_near, (d - npp) / ns)
        lit &= miss | (t_near >= t_far) | (t_far <= _SUN_EPS_M)
    return lit


def _define_baked_classes():
    import drjit as dr
    import mitsuba as mi

    class EmitterOnlyBSDF(mi.BSDF):
        """A BSDF with no lobe (flags 0): the path integrator does no emitter sampling at its
        surface and ends the path there (its throughput 0); the surface shows its emission."""

        def __init__(self, props=None):
            mi.BSDF.__init__(self, props if props is not None else mi.Properties())
            self.m_flags = mi.BSDFFlags.Empty

        def sample(self, ctx, si, sample1, sample2, active=True):
            return dr.zeros(mi.BSDFSample3f), mi.Spectrum(0.0)

        def eval(self, ctx, si, wo, active=True):
            return mi.Spectrum(0.0)

        def pdf(self, ctx, si, wo, active=True):
            return mi.Float(0.0)

        def eval_pdf(self, ctx, si, wo, active=True):
            return mi.Spectrum(0.0), mi.Float(0.0)

        def to_string(self):
            return "EmitterOnlyBSDF[]"

    class BakedRadiance(mi.Texture):
        """A baked surface's radiance (:func:`add_site`). Its single-bounce radiance L1: the
        vertex attribute ``vertex_sky`` (rho E_sky / pi, RGB, linear over each triangle) plus
        rho E_sun / pi times the cosine of the sun on the surface where the ray toward the sun
        misses the occluders. Seen along a ray from the face (a path's bounce off the wall or
        its targets: the ray's origin within :data:`FACE_SLAB_M` of the face's plane, on the
        face): ``from_face`` x L1; seen along any other ray (from the camera): L1 plus
        ``second`` x the vertex attribute ``vertex_second`` (rho E_2 / pi: what depth 3 adds)."""

        def __init__(self, props=None):
            mi.Texture.__init__(self, props if props is not None else mi.Properties())
            self.sky = mi.load_dict({"type": "mesh_attribute", "name": "vertex_sky"})
            self.second_attr = mi.load_dict({"type": "mesh_attribute", "name": "vertex_second"})
            self.sun_rgb = (0.0, 0.0, 0.0)
            self.sun_dir = (0.0, 1.0, 0.0)
            self.planes: list[np.ndarray] = []
            self.face = (0.0, 0.0, 1.0, 0.0, 0.0)
            self.from_face, self.second = 1.0, 1.0
            self.warp = None

        def configure(
            self, *, sun_radiance_rgb, sun_direction, planes, face, from_face=1.0, second=1.0, ground=None
        ):
            """``face``: (n_x, n_y, n_z, n . x of the face's plane, the face's half-width);
            ``ground``: (L1's sky part, the second bounce: maps of :func:`_ground_map`, the
            :class:`GroundWarp`) in place of the vertex attributes."""
            self.warp = None
            if ground is not None:
                sky_map, second_map, self.warp = ground

                def bitmap(a):
                    return mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(a), "raw": True,
                                         "filter_type": "bilinear", "wrap_mode": "clamp"})  # fmt: skip

                self.map_sky, self.map_second = bitmap(sky_map), bitmap(second_map)
                w = self.warp
                self._range = [
                    (w.coordinate(-w.r, fs), w.coordinate(w.r, fs)) for fs in (w.features_x, w.features_z)
                ]
            self.sun_rgb = tuple(float(c) for c in sun_radiance_rgb)
            self.sun_dir = tuple(float(c) for c in sun_direction)
            self.planes = [np.asarray(p, float) for p in planes]
            self.face = tuple(float(c) for c in face)
            self.from_face, self.second = float(from_face), float(second)
            self._sun3 = mi.Color3f(*[dr.opaque(mi.Float, c) for c in self.sun_rgb])
            return self

        def _lit(self, p):
            sx, sy, sz = self.sun_dir
            lit = mi.Bool(True)
            for pl in self.planes:
                t_near, t_far, miss = mi.Float(-math.inf), mi.Float(math.inf), mi.Bool(False)
                for nx, ny, nz, d in pl.tolist():
                    ns = nx * sx + ny * sy + nz * sz
                    npp = nx * p.x + ny * p.y + nz * p.z
                    if abs(ns) < 1e-12:
                        miss |= npp > d
                    elif ns > 0:
                        t_far = dr.minimum(t_far, (d - npp) * (1.0 / ns))
                    else:
                        t_near = dr.maximum(t_near, (d - npp) * (1.0 / ns))
                lit &= miss | (t_near >= t_far) | (t_far <= _SUN_EPS_M)
            return lit

        def _map_uv(self, p):
            w = self.warp
            uv = []
            for x, fs, (lo, hi) in ((p.x, w.features_x, self._range[0]), (p.z, w.features_z, self._range[1])):
                u = mi.Float(0.0)
                for f in fs:
                    u = u + (w.a / w.h) * dr.asinh((x - float(f)) * (1.0 / w.a))
                uv.append((u - float(lo)) * (1.0 / float(hi - lo)))
            return mi.Point2f(*uv)

        def eval_3(self, si, active=True):
            if self.warp is not None:
                s2 = mi.SurfaceInteraction3f(si)
                s2.uv = self._map_uv(si.p)
                L1, L2 = self.map_sky.eval_3(s2, active), self.map_second.eval_3(s2, active)
            else:
                L1, L2 = self.sky.eval_3(si, active), None
            if max(self.sun_rgb) > 0:
                sx, sy, sz = self.sun_dir
                cos = dr.maximum(si.n.x * sx + si.n.y * sy + si.n.z * sz, 0.0)
                L1 = L1 + self._sun3 * dr.select(self._lit(si.p), cos, 0.0)
            nx, ny, nz, c, w2 = self.face
            o = si.p + si.t * si.to_world(si.wi)  # the ray's origin
            from_face = (dr.abs(nx * o.x + ny * o.y + nz * o.z - c) < FACE_SLAB_M) & (dr.abs(o.x) < w2 + 0.05)
            if self.second == 0:
                other = L1
            else:
                other = L1 + self.second * (L2 if L2 is not None else self.second_attr.eval_3(si, active))
            return dr.select(from_face, self.from_face * L1, other)

        def eval(self, si, active=True):
            c = self.eval_3(si, active)
            if mi.is_rgb:
                return mi.UnpolarizedSpectrum(c)
            return mi.UnpolarizedSpectrum(mi.luminance(c))

        def eval_1(self, si, active=True):
            return mi.luminance(self.eval_3(si, active))

        def mean(self):
            return float(np.dot(_LUMA, self.sun_rgb))

        def max(self):
            return float(np.dot(_LUMA, self.sun_rgb))

        def is_spatially_varying(self):
            return True

        def to_string(self):
            return f"BakedRadiance[{len(self.planes)} occluders]"

    return EmitterOnlyBSDF, BakedRadiance


_baked_classes: dict[str, tuple[type, type]] = {}


def _baked_class_pair() -> tuple[type, type]:
    import mitsuba as mi

    v = mi.variant()
    if v not in _baked_classes:
        _baked_classes[v] = _define_baked_classes()
    return _baked_classes[v]


def _frame(n: np.ndarray) -> np.ndarray:
    """Rows t, b, n of an orthonormal frame around the unit normal n (3,)."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t = np.cross(n, a)
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(n, t), n])


def _vertex_rays(parts: list[BakedPart], side: int, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Origins and directions (sum n x side^2, 3) of the cosine-weighted rays of every vertex of
    ``parts`` (:func:`_cosine_dirs` in its plane's frame), ``offset_m`` off the surface."""
    local = _cosine_dirs(side)
    m = len(local)
    os_, ds = [], []
    for p in parts:
        normals, inverse = np.unique(np.round(p.normal, 9), axis=0, return_inverse=True)
        frames = np.stack([_frame(n / np.linalg.norm(n)) for n in normals])  # (g, 3, 3)
        dirs = np.einsum("mi,gij->gmj", local, frames)[inverse.ravel()]  # (n, m, 3)
        os_.append(np.repeat((p.pos + offset_m * p.normal)[:, None, :], m, 1).reshape(-1, 3))
        ds.append(dirs.reshape(-1, 3))
    return np.concatenate(os_), np.concatenate(ds)


def _split(parts: list[BakedPart], E: np.ndarray) -> list[np.ndarray]:
    out, n0 = [], 0
    for p in parts:
        out.append(E[n0 : n0 + len(p.pos)])
        n0 += len(p.pos)
    return out


def sky_irradiance(
    scene: Scene, parts: list[BakedPart], sky: dict | None, *, side: int = SKY_RAYS_SIDE
) -> list[np.ndarray]:
    """The sky's irradiance (RGB, (n, 3) per part) at every vertex of ``parts``, its occlusion by
    the site's geometry included: ``pi / side^2`` times the sum of the sky's radiance (the
    emitter dict ``sky``, as the render sees it) over ``side^2`` cosine-weighted directions on
    a stratified grid (cell centres) whose rays from the vertex (1 mm off the surface) meet
    nothing (Mitsuba ray tests against the face and ``parts``)."""
    import mitsuba as mi

    if sky is None or not parts:
        return [np.zeros((len(p.pos), 3)) for p in parts]
    geo = {"type": "scene", "slope": _slope_face(scene, build.texture_texel_m(scene))}
    for p in parts:
        pos, faces = ground_square(p.warp.r) if p.warp is not None else (p.pos, p.faces)
        geo[p.name] = _mesh(p.name, pos, faces, {"type": "diffuse"})
    geo_scene = mi.load_dict(geo)
    m = side * side
    o, d = _vertex_rays(parts, side, 1e-3)
    hit = np.array(geo_scene.ray_test(_rays(o, d)))
    L = _eval_rgb({**sky, "sampling_weight": 1.0}, d)  # (N m, 3)
    L[hit] = 0.0
    E = (math.pi / m) * L.reshape(-1, m, 3).sum(axis=1)
    return _split(parts, E)


def _cosine_dirs(side: int) -> np.ndarray:
    """Cosine-weighted directions (side^2, 3) of the local frame (+z the normal) at the centres of
    a stratified side x side grid of the unit square."""
    g = (np.arange(side) + 0.5) / side
    U, V = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    r, phi = np.sqrt(U), 2.0 * math.pi * V
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - U))], -1)


def _rays(o: np.ndarray, d: np.ndarray):
    import mitsuba as mi

    return mi.Ray3f(
        mi.Point3f(*[mi.Float(np.ascontiguousarray(o[:, i]).astype(np.float32)) for i in range(3)]),
        mi.Vector3f(*[mi.Float(np.ascontiguousarray(d[:, i]).astype(np.float32)) for i in range(3)]),
    )


def _face_plane(scene: Scene) -> tuple[float, float, float, float, float]:
    """The face's nominal plane and half-width: (n_x, n_y, n_z, n . x, w / 2)."""
    sl = scene.slope
    n = np.asarray(sl.normal, float)
    return (*map(float, n), float(n @ sl.world_from_slope(0.0, 0.0)), 0.5 * float(sl.width_m))


def _sun_of(d: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The RGB irradiance normal to the sun (3,) and the unit direction toward it (3,) of the
    scene dict's ``directional`` sun (zero and up without one)."""
    sun = d.get("sun")
    if sun is None:
        return np.zeros(3), np.array([0.0, 1.0, 0.0])
    e = np.broadcast_to(np.asarray(sun["irradiance"]["value"], float), (3,)).copy()
    return e, -np.asarray(sun["direction"], float)


def _baked_meshes(
    scene: Scene, parts: list[BakedPart], e_sky: list[np.ndarray], e_second: list[np.ndarray] | None,
    d: dict[str, Any], *, from_face: float, second: float,
) -> dict[str, Any]:  # fmt: skip
    """The baked parts as meshes with an ``area`` emitter of :class:`BakedRadiance` (sampling
    weight 0: reached by BSDF sampling only) and the lobe-less BSDF."""
    import mitsuba as mi

    e_sun, s_dir = _sun_of(d)
    planes = occluders(scene)
    Bsdf, Radiance = _baked_class_pair()
    bsdf = Bsdf()
    out = {}
    for k, (p, E) in enumerate(zip(parts, e_sky)):
        rho = np.asarray(p.albedo_rgb, float)
        E2 = e_second[k] if e_second is not None else np.zeros_like(E)
        sky_l, second_l = rho[None, :] * E / math.pi, rho[None, :] * E2 / math.pi
        ground = None
        if p.warp is not None:
            ground = (_ground_map(p, sky_l), _ground_map(p, second_l), p.warp)
        tex = Radiance().configure(
            sun_radiance_rgb=rho * e_sun / math.pi, sun_direction=s_dir, planes=planes,
            face=_face_plane(scene), from_face=from_face, second=second, ground=ground,
        )  # fmt: skip
        em = mi.load_dict({"type": "area", "radiance": tex, "sampling_weight": 0.0})
        if p.warp is not None:  # two triangles (a fine mesh costs the render 2 x: docs/benchmarks.md)
            pos, faces = ground_square(p.warp.r)
            out[p.name] = _mesh(p.name, pos, faces, bsdf, uv=np.zeros((4, 2)), emitter=em)
            continue
        out[p.name] = _mesh(
            p.name, p.pos, p.faces, bsdf, uv=np.zeros((len(p.pos), 2)), emitter=em,
            attributes={"vertex_sky": sky_l, "vertex_second": second_l},
        )  # fmt: skip
    return out


def _ground_map(part: BakedPart, values: np.ndarray) -> np.ndarray:
    """Values (n, 3) at the ground's bake vertices, resampled (bilinear) at the texel centres of
    its :class:`GroundWarp`: float32 (rows along z, columns along x, 3), row 0 at v = 0."""
    from scipy.interpolate import RegularGridInterpolator

    xs, zs = part.grid
    w = part.warp
    f = RegularGridInterpolator(
        (xs, zs), values.reshape(len(xs), len(zs), -1), bounds_error=False, fill_value=None
    )
    tx, tz = w.texel_centres(w.features_x), w.texel_centres(w.features_z)
    X, Z = np.meshgrid(tx, tz, indexing="xy")  # (nz, nx)
    return np.ascontiguousarray(f(np.stack([X, Z], -1)).astype(np.float32))


def second_irradiance(
    scene: Scene, parts: list[BakedPart], e_sky: list[np.ndarray], d: dict[str, Any], *,
    side: int = SECOND_RAYS_SIDE, seed: int = 0,
) -> list[np.ndarray]:  # fmt: skip
    """What the traced path at depth 3 adds to a camera ray's view of a baked surface: the
    irradiance (RGB, (n, 3) per part) at its vertices from the site's other surfaces (the face
    and the targets lit by the sun and the sky, the baked parts by their single bounce L1; the
    sky itself left out, it is in ``e_sky``), as depth 3 has it: Mitsuba's path integrator at
    depth 2 along ``side^2`` stratified cosine-weighted rays per vertex (2 cm off the surface) in a
    scene where a baked part seen from the face is black (depth 3 ends there). Monte Carlo in
    the face's bounce (seeded by ``seed``)."""
    import drjit as dr
    import mitsuba as mi

    if not parts:
        return []
    geo = {"type": "scene", "slope": _slope_face(scene, build.texture_texel_m(scene))}
    if scene.targets.items:
        geo["targets"] = _target_mesh(scene)[0]
    for key in ("sun", "sky"):
        if key in d:
            geo[key] = d[key]
    geo.update(_baked_meshes(scene, parts, e_sky, None, d, from_face=0.0, second=0.0))
    bake = mi.load_dict(geo)
    integrator = mi.load_dict({"type": "path", "max_depth": 2})
    m = side * side
    o, d = _vertex_rays(parts, side, _SECOND_OFFSET_M)
    ray = _rays(o, d)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(int(seed), len(o))
    L = integrator.sample(bake, sampler, mi.RayDifferential3f(ray))[0]
    L = dr.select(bake.ray_test(ray), L, 0.0)  # the sky is in e_sky
    dr.eval(L)  # one kernel for the three channels (each np.array would trace the integrator again)
    Ln = (
        np.stack([np.array(L[i]) for i in range(3)], -1)
        if mi.is_rgb
        else np.repeat(np.array(L)[:, None], 3, 1)
    )
    E = (math.pi / m) * Ln.reshape(-1, m, 3).sum(axis=1)
    return _split(parts, E)


_bake_cache: dict[tuple, tuple] = {}


def _bake(scene: Scene, d: dict[str, Any]) -> tuple[list[BakedPart], list[np.ndarray], list[np.ndarray]]:
    """The baked parts, their vertices' sky irradiance and second-bounce irradiance, once per
    site, slope, targets and lighting (every station of a set shares them)."""
    import mitsuba as mi

    key = (mi.variant(), scene.site, scene.slope, scene.targets, scene.lighting, SKY_ROWS)
    if key not in _bake_cache:
        if len(_bake_cache) >= 2:
            _bake_cache.pop(next(iter(_bake_cache)))
        parts = baked_parts(scene)
        e_sky = sky_irradiance(scene, parts, d.get("sky"))
        _bake_cache[key] = (parts, e_sky, second_irradiance(scene, parts, e_sky, d))
    return _bake_cache[key]


def _add_baked(d: dict[str, Any], scene: Scene) -> None:
    """Replace the site's surfaces but the face and the targets by baked emitters (module
    docstring) and trace the paths to depth 2."""
    d["integrator"] = {**d["integrator"], "max_depth": 2}
    for k in ("wall", "ground", "surroundings", "caster"):
        d.pop(k, None)
    parts, e_sky, e_second = _bake(scene, d)
    d.update(_baked_meshes(scene, parts, e_sky, e_second, d, from_face=1.0, second=1.0))


# ------------------------------------------------------------------------------ the dict


def add_site(d: dict[str, Any], scene: Scene) -> dict[str, Any]:
    """Turn the lab dict ``d`` of :func:`render.build.mitsuba_scene_dict` into the site of
    ``scene.site`` (module docstring), in place; returns it."""
    import mitsuba as mi

    site = scene.site
    d["slope"] = _slope_face(scene, build.texture_texel_m(scene))
    if scene.targets.items:
        d["targets"], _tex = _target_mesh(scene)
    if site.wall_thickness_m > 0 or site.caster is not None:
        pos, faces = wall_body(scene)
        d["wall"] = _mesh("wall", pos, faces, _twosided(site.wall_rgb(scene.slope)))
    if site.ground is not None:
        pos, faces = ground_square(site.ground.radius_m)
        d["ground"] = _mesh("ground", pos, faces, _twosided(site.ground.albedo_rgb))
    if site.surroundings is not None:
        s = site.surroundings
        w2, z = 0.5 * s.width_m, -s.distance_m
        pos = np.array([[-w2, 0.0, z], [w2, 0.0, z], [w2, s.height_m, z], [-w2, s.height_m, z]])
        d["surroundings"] = _mesh(
            "surroundings", pos, np.array([[0, 1, 2], [0, 2, 3]]), _twosided(s.albedo_rgb)
        )
    box = caster_box(scene)
    if box is not None:
        lo, hi = box
        c = 0.5 * (lo + hi)
        h = 0.5 * (hi - lo)
        rgb = site.caster.albedo_rgb or site.wall_rgb(scene.slope)
        d["caster"] = {
            "type": "cube",
            "to_world": mi.ScalarTransform4f().translate([float(v) for v in c]).scale([float(v) for v in h]),
            "bsdf": _twosided(rgb),
        }
    if site.sky == "sunsky":
        d.pop("sun", None)
        d.pop("sky", None)
        lt = scene.lighting
        if site.sunsky_mode == "emitter":
            k = sunsky_scales(site, lt)
            d["sunsky"] = _sunsky_dict(site, lt, sun_scale=k["sun_scale"], sky_scale=k["sky_scale"])
        else:
            sky, colour = baked_sunsky(site, lt, rows=SKY_ROWS)
            if lt.sky_radiance > 0:
                # as the lab's constant sky: reached by BSDF sampling only (the smooth sky, the
                # sun's disc left out, needs no emitter sampling), the sun the only sampled
                # emitter (no emitter-selection noise); with no sun the sky must stay sampled
                d["sky"] = {
                    "type": "envmap",
                    "bitmap": mi.Bitmap(np.ascontiguousarray(sky)),
                    "sampling_weight": 0.0 if lt.sun_irradiance > 0 else 1.0,
                }
            if lt.sun_irradiance > 0:
                d["sun"] = {
                    "type": "directional",
                    "direction": [float(c) for c in -np.asarray(lt.sun_direction)],
                    "irradiance": {"type": "rgb", "value": [float(lt.sun_irradiance * c) for c in colour]},
                }
    if site_indirect(scene) == "baked":
        _add_baked(d, scene)
    return d
