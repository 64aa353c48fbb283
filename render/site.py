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
from facadebench.scenes.site import Site, caster_box, wall_back_m

from . import build

__all__ = [
    "SKY_ROWS",
    "add_site",
    "baked_sunsky",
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


def _mesh(name: str, pos: np.ndarray, faces: np.ndarray, bsdf: dict, *, uv: np.ndarray | None = None):
    """A triangle mesh (flat shaded): vertices (n, 3) m, triangles (k, 3), optional uv (n, 2).

    Meshes, not Mitsuba's analytic ``disk`` / ``rectangle``: on the LLVM backend an analytic
    shape is an Embree user geometry called back into the kernel: a ground ``disk`` cost 1.5 x
    the render time of the same disc in triangles (docs/benchmarks.md)."""
    import drjit as dr
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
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
    return d
