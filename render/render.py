"""Render one station of a scene: linear grey radiance (H, W) float32 and the timing.

:func:`render_station` builds the Mitsuba scene (:func:`render.build.mitsuba_scene_dict`),
renders it with the lens sensor and returns a :class:`StationRender` with the linear grey
image (luminance of the film's RGB, :func:`render.imaging.grey`), the seconds of the Mitsuba
call (``mi.render`` until the pixels are on the host, kernel compilation included on a
first call) and the camera actually used (lens and sensor format after
``resolution_scale``: the ground truth of this image must use them).

Sample counts: a sampler may round the count it is given (``multijitter`` needs a product of
two near factors: 32 becomes 35); :func:`sample_count` gives the count it uses, and that is
what is rendered and reported (``StationRender.spp``).

Bitwise reproducibility: Dr.Jit's LLVM backend splits the wavefront of ``width x height x spp``
samples (the samples of one pixel adjacent) into work blocks of a power-of-two size run by a
pool of threads, and the film accumulates each pixel's samples with floating-point atomic
additions. With a power-of-two ``spp`` every pixel's samples lie in one block, added by one
thread in a fixed order; with any other count a pixel's samples straddle two blocks whose
threads add them in the order they happen to run, and the sum (and, rarely, a DN of the
image) varies between identical runs. Such counts are rendered on one thread
(:func:`deterministic_threads`): slower, but the same bits every time.

Sampler seeds: ``seed`` (default ``scene.render.seed``) is combined with the station's index
in the scene (:func:`station_seed`), so the stations of one scene get different, fixed
sample patterns; the seed that went to Mitsuba is reported.
"""

from __future__ import annotations

import contextlib
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from facadebench.scenes.scene import Camera, Scene, Station

from . import build, imaging

__all__ = ["StationRender", "deterministic_threads", "render_station", "sample_count", "station_seed"]


@dataclass(frozen=True)
class StationRender:
    """Result of :func:`render_station`."""

    station: str
    image: np.ndarray  # (H, W) float32, linear grey radiance
    render_s: float  # mi.render + transfer of the pixels
    load_s: float  # building the dict + mi.load_dict
    variant: str
    spp: int  # samples per pixel Mitsuba used (the sampler's count: it may round the one asked for)
    seed: int  # sampler seed given to Mitsuba
    camera: Camera  # the rendered camera (the station's body, scaled to resolution_scale)
    lens: object  # its lens model
    sensor: object  # its facadebench.camera.Sensor (the image format)
    resolution_scale: float = 1.0
    crop: tuple[int, int, int, int] | None = None
    rgb: np.ndarray | None = None  # (H, W, C) float32: the film as rendered (C = 3 RGB, 1 in a mono variant)


def station_seed(seed: int, station: Station | str) -> int:
    """Mitsuba sampler seed of a station: a 31-bit mix of ``seed`` and the station's name."""
    name = station if isinstance(station, str) else station.name
    return int(zlib.crc32(f"{int(seed)}:{name}".encode()) & 0x7FFFFFFF)


def sample_count(spp: int, *, sampler: str = build.DEFAULT_SAMPLER, variant: str | None = None) -> int:
    """The samples per pixel Mitsuba's ``sampler`` uses when given ``spp`` (it may round up)."""
    build.ensure_variant(variant)
    import mitsuba as mi

    return int(mi.load_dict({"type": sampler, "sample_count": int(spp)}).sample_count())


@contextlib.contextmanager
def deterministic_threads(spp: int, variant: str) -> Iterator[None]:
    """Run the block on one Dr.Jit thread when ``spp`` is not a power of two on the LLVM
    backend (module docstring: the only case in which a render's bits can vary)."""
    if not variant.startswith("llvm") or spp & (spp - 1) == 0:
        yield
        return
    import drjit as dr

    n = dr.thread_count()
    dr.set_thread_count(1)
    try:
        yield
    finally:
        dr.set_thread_count(n)


def render_station(
    scene: Scene,
    station: str | Station,
    *,
    spp: int | None = None,
    seed: int | None = None,
    resolution_scale: float = 1.0,
    variant: str | None = None,
    crop: tuple[int, int, int, int] | None = None,
    sampler: str = build.DEFAULT_SAMPLER,
    raw_seed: bool = False,
) -> StationRender:
    """Render ``station`` of ``scene``; see the module docstring.

    ``spp`` defaults to ``scene.render.spp``; ``seed`` to ``scene.render.seed`` (mixed with the
    station name unless ``raw_seed``); ``variant`` as :func:`render.variant.select_variant`
    (the current variant is kept when it is supported and none is given); ``crop``:
    ``(offset_x, offset_y, width, height)`` pixels, the image is then the crop window only.
    """
    var = build.ensure_variant(variant)
    import mitsuba as mi

    st = scene.station(station) if isinstance(station, str) else station
    n_spp = int(scene.render.spp if spp is None else spp)
    if n_spp < 1:
        raise ValueError("spp must be >= 1")
    base_seed = int(scene.render.seed if seed is None else seed)
    mseed = base_seed if raw_seed else station_seed(base_seed, st)
    t0 = time.perf_counter()
    d = build.mitsuba_scene_dict(
        scene,
        st,
        spp=n_spp,
        seed=mseed,
        resolution_scale=resolution_scale,
        crop=crop,
        sampler=sampler,
        variant=var,
    )
    m = mi.load_dict(d)
    n_spp = int(m.sensors()[0].sampler().sample_count())  # what the sampler made of it
    t1 = time.perf_counter()
    with deterministic_threads(n_spp, var):
        img = mi.render(m, spp=n_spp, seed=mseed)
        rgb = np.array(img, dtype=np.float32)
    t2 = time.perf_counter()
    cam = scene.camera_for(st).scaled(float(resolution_scale))
    return StationRender(
        station=st.name,
        image=imaging.grey(rgb),
        render_s=t2 - t1,
        load_s=t1 - t0,
        variant=var,
        spp=n_spp,
        seed=mseed,
        camera=cam,
        lens=cam.lens,
        sensor=cam.sensor,
        resolution_scale=float(resolution_scale),
        crop=None if crop is None else tuple(int(c) for c in crop),
        rgb=rgb,
    )
