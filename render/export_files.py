"""What other tools read, written into every image set's ``export/`` (docs/formats.md,
"Image sets"): the true camera as an OpenCV ``cv::FileStorage`` YAML (``opencv_camera.yml``)
and as an Agisoft Metashape calibration XML (``metashape_camera.xml``), the surveyed control
points as a Metashape marker reference CSV (``metashape_markers.csv``) and the true targets as
a PLY point cloud (``targets.ply``).

A format whose model cannot hold the truth lens exactly (a ``brown`` or traced truth in
OpenCV's or Metashape's model) holds a fit: the OpenCV camera is the image set's COLMAP camera
(the same fit), the Metashape camera its own fit (:func:`facadebench.formats.metashape_xml.
metashape_camera_of`); the fit's maximum error over the image is in the file's comment and in
the manifest's ``truth`` (``opencv_camera_exact``, ``opencv_camera_max_error_px``,
``metashape_camera_exact``, ``metashape_camera_max_error_px``), as for the COLMAP model.  A
traced lens's exports are those of its fitted nominal camera (never exact).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

from facadebench.camera import ColmapCamera
from facadebench.camera.lens_fit import NominalFit
from facadebench.formats.control_points import ControlPoints
from facadebench.formats.metashape_markers import write_marker_reference
from facadebench.formats.metashape_xml import MetashapeCalibration, metashape_camera_of, write_metashape_xml
from facadebench.formats.opencv_yaml import OpenCVCameraFile, opencv_camera_of, write_opencv_yaml
from facadebench.formats.ply import TargetCloud, write_ply
from facadebench.formats.targets import Targets
from facadebench.scenes.scene import Scene

__all__ = ["EXPORT_FOLDER", "EXPORT_FILES", "Exports", "exports"]

EXPORT_FOLDER = "export"
#: the files of ``export/``, by what they hold
EXPORT_FILES = {
    "opencv": "opencv_camera.yml",
    "metashape": "metashape_camera.xml",
    "markers": "metashape_markers.csv",
    "targets": "targets.ply",
}


@dataclasses.dataclass(frozen=True)
class Exports:
    """The computed content of ``export/``: the OpenCV and Metashape cameras, the control points
    and the targets; :meth:`write` writes them, :meth:`facts` are the manifest's."""

    opencv: OpenCVCameraFile
    metashape: MetashapeCalibration
    control: ControlPoints
    targets: TargetCloud

    def facts(self) -> dict[str, Any]:
        """The manifest's ``truth`` entries of the exports."""
        return {
            "opencv_camera_exact": bool(self.opencv.exact),
            "opencv_camera_max_error_px": float(self.opencv.max_error_px),
            "metashape_camera_exact": bool(self.metashape.exact),
            "metashape_camera_max_error_px": float(self.metashape.max_error_px),
        }

    def write(self, out_dir: str | os.PathLike) -> list[Path]:
        """Write the four files into ``out_dir/export/`` (each atomically); their paths."""
        folder = Path(out_dir) / EXPORT_FOLDER
        return [
            write_opencv_yaml(folder / EXPORT_FILES["opencv"], self.opencv),
            write_metashape_xml(folder / EXPORT_FILES["metashape"], self.metashape),
            write_marker_reference(folder / EXPORT_FILES["markers"], self.control),
            write_ply(folder / EXPORT_FILES["targets"], self.targets),
        ]


def exports(
    scene: Scene,
    *,
    colmap: ColmapCamera,
    fit: NominalFit | None,
    control: ControlPoints,
    targets: Targets,
) -> Exports:
    """The content of ``export/`` (module docstring), nothing written.  ``colmap``: the image
    set's COLMAP camera (reused as the OpenCV fit), ``fit``: a traced lens's nominal fit (None
    for a parametric lens), ``control``: the survey, ``targets``: the true targets."""
    cam = scene.camera
    lens = cam.lens if fit is None else fit.lens
    ocv = opencv_camera_of(lens, cam.sensor, colmap=colmap)
    ms = metashape_camera_of(lens, cam.sensor, opencv=ocv)
    if fit is not None:
        f = fit.fit
        prefix = (
            f"the {f.model} nominal camera (preset {f.ap}) fitted to the traced lens {cam.lens.design.name} "
            f"(RMS {f.rms_px:.4f} px, max {f.max_px:.4f} px), as "
        )
        ocv = dataclasses.replace(ocv, exact=False, comment=prefix + ocv.comment)
        ms = dataclasses.replace(ms, exact=False, comment=prefix + ms.comment)
    cloud = TargetCloud(target_id=targets.target_id, xyz_m=targets.xyz_m, normal=targets.normal)
    return Exports(opencv=ocv, metashape=ms, control=control, targets=cloud)
