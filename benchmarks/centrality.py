"""How central is each shipped design? (docs/lenses.md, "How central is each design").

    OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/centrality.py [--scene quick] [DESIGN ...]

Each design as the distortion study sets it on ``--scene``'s calibration network
(:func:`facadebench.study.distortion.truth_scene`: ``NAME@scene`` scaled to the scene's focal
length, or up to cover the sensor; f/8; focused at the network's median distance).  Along the
sensor's diagonal (0 … 100 % of the half diagonal) it prints the field angle, the real entrance
pupil's axial position (:meth:`TracedLens.entrance_pupil_shift_mm`, mm from the projection
centre, < 0 toward the object), and how far the image of a point at 3.5, 6 and 10 m and at
infinity along the truth's ray of that pixel lies from the pixel (:meth:`TracedLens.project`
of the direction): the energy centroid (``truth/image_points.csv``) and, in brackets, the
chief ray point, px; and the near-far difference (3.5 m against 6 m, centroid), px: what a
central model cannot follow when it sees a point at both distances.  Deterministic; seconds.
"""

from __future__ import annotations

import argparse

import numpy as np

DESIGNS = ("wide-22mm@scene", "dgauss-50mm@scene", "fisheye-10mm", "telephoto-250mm@scene")
DISTANCES_M = (3.5, 6.0, 10.0, 1e9)


def main() -> None:
    from facadebench.scenes.scene import load_scene
    from facadebench.study.distortion import truth_scene
    from facadebench.study.distortion_network import calibration_network

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="quick")
    ap.add_argument("designs", nargs="*", default=list(DESIGNS))
    a = ap.parse_args()
    net = calibration_network(load_scene(a.scene))
    for spec in a.designs:
        sc = truth_scene(net, spec)
        lens, sensor = sc.camera.lens, sc.camera.sensor
        d = lens.design
        print(
            f"## {spec}: EFL {d.efl_mm:.2f} mm, f/{d.f_number():.2f}, focused at {lens.focus_distance_m:g} m, "
            f"{sensor.width_px} x {sensor.height_px} px of {sensor.pixel_pitch_mm:g} mm"
        )
        t = np.linspace(0.0, 1.0, 5)
        pix = np.stack([(1 + t) * sensor.width_px / 2, (1 + t) * sensor.height_px / 2], -1)
        rays = lens.unproject(pix, sensor=sensor)
        u = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        theta = np.degrees(np.arccos(-u[:, 2]))
        print(
            "| diagonal | field (deg) | pupil (mm) | "
            + " | ".join(f"{D:g} m" for D in DISTANCES_M[:-1])
            + " | inf | near-far |"
        )
        print("|---" * (4 + len(DISTANCES_M)) + "|")
        cells = {}
        for D in DISTANCES_M:
            cen, chief = lens.point_images(u * D, sensor=sensor)
            cells[D] = (cen.pixel_px - pix, chief.pixel_px - pix)
        shift = lens.entrance_pupil_shift_mm(theta)
        near_far = np.hypot(*(cells[3.5][0] - cells[6.0][0]).T)
        for i in range(len(t)):
            row = [
                f"{100 * t[i]:.0f} %",
                f"{theta[i]:.1f}",
                f"{shift[i]:+.3f}" if np.isfinite(shift[i]) else "–",
            ]
            for D in DISTANCES_M:
                c, h = (np.hypot(*v[i]) for v in cells[D])
                row.append(f"{c:.3f} ({h:.3f})")
            row.append(f"{near_far[i]:.3f}")
            print("| " + " | ".join(row) + " |")
        print()


if __name__ == "__main__":
    main()
