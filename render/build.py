"""A :class:`scenes.scene.Scene` and a station -> a dict for ``mi.load_dict``.

What the dict holds (object space, metres; see docs/conventions.md):

* **slope**: a ``rectangle`` with a ``diffuse`` BSDF, covering ``width_m`` x ``slant_height_m``
  of the slope plane, moved :data:`SLOPE_OFFSET_M` (1 mm) *behind* the nominal plane (along
  -normal) so that the target decals lie exactly in the nominal plane. Its albedo is a
  procedural concrete texture (:func:`concrete_albedo`) or uniform (``slope.texture``).
* **targets**: one triangle mesh of square decals (two triangles each), each of half-side
  ``family.background_radius * dot_radius_m``, centred on the target's reference point
  (``scene.target_points()``, the dot centre) *in* the nominal plane, with the target frame
  ``u = +X`` (along AB) and ``v = slope.up_slope``; its texture coordinates are the target
  frame itself in units of the dot radius r (``uv in [-s, s]^2``). The pattern is an exact
  analytic texture (``TargetTexture``, a Python ``mi.Texture`` traced into the kernel): white
  (:data:`DECAL_WHITE`) in the dot ``rho < 1`` and in the set sectors of the code ring
  ``ring_inner <= rho < ring_outer`` (sector ``k = floor(theta N / 2 pi)``, ``theta``
  counter-clockwise from +u: :mod:`scenes.codebook`), black (:data:`DECAL_BLACK`) elsewhere.
  The code of each decal is looked up from the triangle index, so one kernel serves any
  number of targets. No texels: edges are exact, the film's box filter integrates them.
* **sun**: a ``directional`` emitter (irradiance ``sun_irradiance`` on a plane normal to it,
  travelling along ``-lighting.sun_direction``); **sky**: a ``constant`` emitter of radiance
  ``sky_radiance`` (the whole sphere; there is no ground), with emitter sampling weight 0:
  it is reached by BSDF sampling only, which is exact on the unoccluded plane, so a white
  Lambertian point has radiance ``(E_sun cos i + pi L_sky) / pi`` without Monte Carlo noise.
* **integrator**: ``path`` with ``max_depth = render.max_depth``.
* **camera**: the sensor the lens model names (``sensor_plugin``): the lens sensor
  (:mod:`render.sensor`) or, for a traced lens design, the traced sensor
  (:mod:`render.traced_sensor`), at the station's exterior orientation.

The dict holds Mitsuba objects (the mesh, the texture, the bitmap), so it is built for the
current variant: :func:`mitsuba_scene_dict` sets one with :func:`render.variant.set_variant`
when none is set.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from facadebench.scenes.codebook import get_family
from facadebench.scenes.scene import Scene, Slope, Station

from . import sensor as lens_sensor
from . import traced_sensor
from . import variant as _variant

__all__ = [
    "DECAL_BLACK",
    "DECAL_WHITE",
    "DEFAULT_SAMPLER",
    "SENSOR_DICTS",
    "SLOPE_OFFSET_M",
    "concrete_albedo",
    "decal_geometry",
    "ensure_variant",
    "mitsuba_scene_dict",
    "register",
    "texture_texel_m",
]

#: The slope surface lies this far behind the nominal plane, under the decals (m).
SLOPE_OFFSET_M = 1e-3
#: Albedo of the printed white (dot and set ring sectors) and of the black background.
DECAL_WHITE = 0.85
DECAL_BLACK = 0.03
#: Mitsuba sampler. ``multijitter`` (correlated multi-jittered, any spp): bitwise reproducible
#: with the box filter, like ``independent``, ``stratified`` and ``ldsampler``
#: (``orthogonal`` is not: two renders with one seed differ); of those it integrates the
#: pixel footprint best (dot-centre scatter against an exact reference at 64 spp:
#: multijitter 0.005 px, ldsampler 0.006, stratified 0.007, independent 0.018).
DEFAULT_SAMPLER = "multijitter"

#: the sensor-dict builder of each sensor plugin (a lens model names its own: ``sensor_plugin``)
SENSOR_DICTS = {lens_sensor.PLUGIN: lens_sensor.sensor_dict, traced_sensor.PLUGIN: traced_sensor.sensor_dict}

_texture_classes: dict[str, type] = {}


# ------------------------------------------------------------------------------ concrete


def texture_texel_m(scene: Scene, *, max_side: int = 4096, texels_per_feature: int = 48) -> float:
    """Texel size (m) of the concrete texture for ``scene``.

    The finest pixel footprint over the stations at full resolution (range to the nearest
    point of the slope / focal length in pixels), so that the texture has detail down to
    about one pixel from the nearest station; never coarser than ``texture_scale_m /
    texels_per_feature`` and never finer than ``long side / max_side``. Independent of any
    ``resolution_scale``: a scaled render shows the same surface.
    """
    slope = scene.slope
    xs = np.linspace(-0.5 * slope.width_m, 0.5 * slope.width_m, 25)
    ss = np.linspace(0.0, slope.slant_height_m, 13)
    P = slope.world_from_slope(*np.meshgrid(xs, ss)).reshape(-1, 3)

    def f_px(cam) -> float:
        return lens_sensor.lens_focal_mm(cam.lens, cam.sensor) / cam.pixel_pitch_mm

    # each station with its own camera body (one body: exactly min(range) / f_px)
    footprints = [
        np.linalg.norm(P - st.position, axis=1).min() / f_px(scene.camera_for(st)) for st in scene.stations
    ]
    footprint = min(footprints) if footprints else math.inf
    coarse = slope.texture_scale_m / texels_per_feature
    finest = max(slope.width_m, slope.slant_height_m) / max_side
    return float(min(coarse, max(footprint, finest)))


@functools.lru_cache(maxsize=4)
def concrete_albedo(slope: Slope, texel_m: float | None = None, *, max_side: int = 4096) -> np.ndarray:
    """Procedural concrete albedo of the slope, float32 array (rows, cols), read-only.

    Row 0 is the top edge of the slope (s = slant_height), column 0 its left end
    (x = -width/2); texels are square, ``texel_m`` wide (default ``texture_scale_m / 48``;
    :func:`texture_texel_m` picks it for a scene), coarser if the long side would exceed
    ``max_side`` texels.

    The pattern (seeded by ``texture_seed``, periodic, deterministic): a fractal (fBm) field
    with a flat spectrum below the feature frequency ``1 / texture_scale_m`` and amplitude
    ``~ f^-1.6`` above it (mottling of about the feature size with detail at every smaller
    scale), plus aggregate grain (white noise low-passed at about 1 mm or one texel) and
    sparse dark pores. Normalised to zero mean and unit standard deviation ``n``, the albedo
    is ``albedo * (1 + texture_contrast * n)``, clipped to [0.02, 0.98] and re-centred so that
    its mean is ``albedo`` (``texture_contrast`` is the relative standard deviation).
    ``texture = "uniform"`` gives a constant array.
    """
    import scipy.fft as sfft

    scale = float(slope.texture_scale_m)
    texel = scale / 48.0 if texel_m is None else float(texel_m)
    long_side = max(slope.width_m, slope.slant_height_m)
    if long_side / texel > max_side:
        texel = long_side / max_side
    cols = max(16, round(slope.width_m / texel))
    rows = max(16, round(slope.slant_height_m / texel))
    if slope.texture == "uniform" or slope.texture_contrast == 0:
        a = np.full((rows, cols), slope.albedo, dtype=np.float32)
        a.setflags(write=False)
        return a

    rng = np.random.default_rng([int(slope.texture_seed), 0x0C0C])
    fy = np.fft.fftfreq(rows, d=texel).astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(cols, d=texel).astype(np.float32)[None, :]
    f = np.hypot(fx, fy)

    def filtered(amp):
        w = rng.standard_normal((rows, cols), dtype=np.float32)
        out = sfft.irfft2(sfft.rfft2(w, workers=1) * amp, s=(rows, cols), workers=1)
        return out / (out.std() or 1.0)

    amp = (1.0 + (f * scale) ** 2) ** -0.8
    amp[0, 0] = 0.0
    fbm = filtered(amp)
    grain_len = max(texel, 1e-3)  # aggregate grain of about 1 mm (or one texel)
    grain = filtered(np.exp(-0.5 * (f * grain_len * 2.5) ** 2))
    n = 0.9 * fbm + 0.45 * grain
    pores = rng.random((rows, cols)) < 0.003
    n[pores] -= 3.0
    n = (n - n.mean()) / (n.std() or 1.0)
    a = slope.albedo * (1.0 + slope.texture_contrast * n.astype(np.float64))
    a = np.clip(a, 0.02, 0.98)
    a = np.clip(a * (slope.albedo / a.mean()), 0.02, 0.98)
    a = a.astype(np.float32)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------------------ targets


def decal_geometry(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices, faces and texture coordinates of the target decals (numpy, float64).

    Returns ``(positions (4N, 3) m, faces (2N, 3) int, uv (4N, 2) in units of r)``. Decal i
    has vertices ``4i .. 4i+3`` at target-frame corners ``(-s,-s), (s,-s), (s,s), (-s,s)``
    (``s = background_radius``), ``X = centre + r (u e_X + v up_slope)``, triangles
    ``(4i, 4i+1, 4i+2)`` and ``(4i, 4i+2, 4i+3)``: counter-clockwise seen from the front, so
    the face normal is ``e_X x up_slope = slope.normal`` (toward the cameras); triangle
    ``2i`` and ``2i+1`` belong to target i.
    """
    fam = get_family(scene.targets.family)
    s = fam.background_radius
    r = scene.targets.dot_radius_m
    centres = scene.target_points()
    ex = np.array([1.0, 0.0, 0.0])
    ey = scene.slope.up_slope
    corners = np.array([[-s, -s], [s, -s], [s, s], [-s, s]])
    pos = centres[:, None, :] + r * (corners[None, :, 0, None] * ex + corners[None, :, 1, None] * ey)
    n = len(centres)
    base = 4 * np.arange(n)[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(2 * n, 3)
    uv = np.tile(corners, (n, 1))
    return pos.reshape(4 * n, 3), faces, uv


def _define_texture_class():
    import drjit as dr
    import mitsuba as mi

    class TargetTexture(mi.Texture):
        """Analytic ring-coded target pattern; uv = target frame (units of r), code by triangle."""

        def __init__(self, props=None):
            mi.Texture.__init__(self, props if props is not None else mi.Properties())
            self.codes = mi.UInt32(0)
            self.n_bits = 12
            self.ring_inner = 2.25
            self.ring_outer = 3.5
            self.white = DECAL_WHITE
            self.black = DECAL_BLACK

        def configure(self, codes, family, *, white=DECAL_WHITE, black=DECAL_BLACK):
            self.codes = mi.UInt32(np.asarray(codes, dtype=np.uint32))
            dr.make_opaque(self.codes)
            self.n_bits = int(family.n_bits)
            self.ring_inner = float(family.ring_inner)
            self.ring_outer = float(family.ring_outer)
            self.white, self.black = float(white), float(black)
            self._white_o = dr.opaque(mi.Float, self.white)
            self._black_o = dr.opaque(mi.Float, self.black)
            return self

        def value(self, si, active=True):
            u, v = si.uv.x, si.uv.y
            rho2 = u * u + v * v
            two_pi = 2.0 * math.pi
            theta = dr.atan2(v, u)
            theta = dr.select(theta < 0.0, theta + two_pi, theta)
            k = mi.UInt32(dr.floor(theta * (self.n_bits / two_pi)))
            k = dr.minimum(k, self.n_bits - 1)
            code = dr.gather(mi.UInt32, self.codes, si.prim_index >> 1, active)
            bit = (code >> k) & 1
            ring = (rho2 >= self.ring_inner**2) & (rho2 < self.ring_outer**2)
            white = (rho2 < 1.0) | (ring & (bit == 1))
            return dr.select(white, self._white_o, self._black_o)

        def eval(self, si, active=True):
            return mi.UnpolarizedSpectrum(self.value(si, active))

        def eval_1(self, si, active=True):
            return self.value(si, active)

        def eval_3(self, si, active=True):
            return mi.Color3f(self.value(si, active))

        def mean(self):
            return 0.5 * (self.white + self.black)

        def max(self):
            return self.white

        def is_spatially_varying(self):
            return True

        def to_string(self):
            return f"TargetTexture[{dr.width(self.codes)} targets, N={self.n_bits}]"

    return TargetTexture


def register() -> type:
    """Define the target texture class for the current variant (idempotent); returns it."""
    import mitsuba as mi

    v = mi.variant()
    if v not in _texture_classes:
        _texture_classes[v] = _define_texture_class()
    return _texture_classes[v]


def _decal_mesh(scene: Scene):
    import drjit as dr
    import mitsuba as mi

    fam = get_family(scene.targets.family)
    pos, faces, uv = decal_geometry(scene)
    tex = register()().configure([t.code for t in scene.targets.items], fam)
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": tex})
    props = mi.Properties()
    props["bsdf"] = bsdf
    mesh = mi.Mesh(
        "targets",
        vertex_count=len(pos),
        face_count=len(faces),
        has_vertex_normals=False,
        has_vertex_texcoords=True,
        props=props,
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = dr.ravel(
        mi.Point3f(*[mi.Float(pos[:, i].astype(np.float32)) for i in range(3)])
    )
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params["vertex_texcoords"] = mi.Float(uv.astype(np.float32).ravel())
    params.update()
    return mesh, tex


# ------------------------------------------------------------------------------ the dict


def ensure_variant(variant: str | None = None) -> str:
    """Keep the current Mitsuba variant if it is supported and none is requested, else set one."""
    _variant._import_drjit()
    import mitsuba as mi

    current = mi.variant()
    if variant is None and current in _variant.SUPPORTED_VARIANTS:
        return _variant.set_variant(current)
    return _variant.set_variant(variant)


def _slope_shape(slope: Slope, texel_m: float | None = None) -> dict:
    import mitsuba as mi

    ex = np.array([1.0, 0.0, 0.0])
    ey = slope.up_slope
    nz = slope.normal
    M = np.eye(4)
    M[:3, 0] = ex * 0.5 * slope.width_m
    M[:3, 1] = ey * 0.5 * slope.slant_height_m
    M[:3, 2] = nz
    M[:3, 3] = slope.centre - SLOPE_OFFSET_M * nz
    if slope.texture == "uniform" or slope.texture_contrast == 0:
        refl = {"type": "uniform", "value": float(slope.albedo)}
    else:
        a = concrete_albedo(slope, texel_m)
        # rectangle uv: (0,0) at local (-1,-1) = (x=-w/2, s=0); bitmap row 0 is at uv.y = 0
        data = np.ascontiguousarray(a[::-1, :, None])
        refl = {
            "type": "bitmap",
            "bitmap": mi.Bitmap(data),
            "filter_type": "bilinear",
            "wrap_mode": "clamp",
            "raw": True,
        }
    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4d(M),
        "bsdf": {"type": "diffuse", "reflectance": refl},
    }


def mitsuba_scene_dict(
    scene: Scene,
    station: str | Station,
    *,
    spp: int | None = None,
    seed: int | None = None,
    resolution_scale: float = 1.0,
    crop: tuple[int, int, int, int] | None = None,
    sampler: str = DEFAULT_SAMPLER,
    variant: str | None = None,
) -> dict[str, Any]:
    """The ``mi.load_dict`` dict of ``scene`` seen from ``station`` (module docstring).

    ``spp`` / ``seed`` default to ``scene.render.spp`` / ``scene.render.seed`` (the sampler
    seed is used as given). ``resolution_scale`` renders a scaled camera
    (:meth:`scenes.scene.Camera.scaled`); ``crop`` = ``(offset_x, offset_y, width, height)`` pixels of
    a crop window. Sets a variant (:func:`ensure_variant`) if none is set.
    """
    ensure_variant(variant)
    st = scene.station(station) if isinstance(station, str) else station
    eo = scene.orientation(st)
    cam = scene.camera_for(st)
    scaled = cam.scaled(float(resolution_scale))
    lens, fmt = scaled.lens, scaled.sensor
    lt = scene.lighting
    d: dict = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": int(scene.render.max_depth)},
        "camera": SENSOR_DICTS[type(lens).sensor_plugin](
            lens,
            fmt,
            X0=eo.X0,
            R_wc=eo.R_wc,
            spp=int(scene.render.spp if spp is None else spp),
            seed=int(scene.render.seed if seed is None else seed),
            sampler=sampler,
            f_number=cam.f_number,
            focus_distance_m=cam.focus_distance_m,
            focal_mm=cam.nominal_focal_mm,
            crop=crop,
        ),
        "slope": _slope_shape(scene.slope, texture_texel_m(scene)),
    }
    if scene.targets.items:
        mesh, _tex = _decal_mesh(scene)
        d["targets"] = mesh
    if lt.sun_irradiance > 0:
        d["sun"] = {
            "type": "directional",
            "direction": [float(c) for c in -np.asarray(lt.sun_direction)],
            "irradiance": {"type": "rgb", "value": float(lt.sun_irradiance)},
        }
    if lt.sky_radiance > 0:
        # sampling_weight 0: the sky is reached by BSDF sampling only (MIS weight 1). On the
        # unoccluded plane cosine sampling of a constant sky is exact (zero variance), and the
        # sun, the only sampled emitter, is no longer picked at random (emitter selection
        # noise tripled the dot-centre scatter at 64 spp).
        # (with no sun the sky must stay sampled: Mitsuba needs a sampled emitter)
        d["sky"] = {
            "type": "constant",
            "sampling_weight": 0.0 if lt.sun_irradiance > 0 else 1.0,
            "radiance": {"type": "rgb", "value": float(lt.sky_radiance)},
        }
    if scene.site is not None:  # ground, surroundings, wall body, caster, colour, sunsky
        from . import site as _site

        _site.add_site(d, scene)
    return d
