"""render: Mitsuba 3 renders a scene into an image set with exact ground truth (issue 3).

Modules (import nothing from here before :mod:`render.variant` has configured libLLVM; every
module of this package does that on import, and none imports drjit at import time):

* :mod:`render.variant` -- ``select_variant`` / ``set_variant``: ``cuda_ad_rgb`` on a usable
  CUDA GPU, else ``llvm_ad_rgb``; never a scalar variant.
* :mod:`render.sensor` -- the lens camera ``facadebench_lens``, a Python ``mi.Sensor`` that
  maps every film sample through ``lens.unproject_components`` (exact distortion at ray
  level, optional thin-lens defocus); ``sensor_dict``.
* :mod:`render.build` -- ``mitsuba_scene_dict(scene, station)``: the slope (procedural
  concrete, 1 mm behind the nominal plane), the target decals in the nominal plane with an
  exact analytic pattern texture, sun and sky, the path integrator, the lens sensor with a
  box-filtered ``hdrfilm`` and a seeded ``multijitter`` sampler.
* :mod:`render.render` -- ``render_station(scene, station, ...)``: linear grey radiance
  (H, W) float32 and the time of the Mitsuba call.
* :mod:`render.imaging` -- exposure, shot and read noise, quantisation, 16-bit PNG.
* :mod:`render.bench` -- ``python -m render.bench``: lens sensor vs built-in perspective.
"""
