"""formats: one reader and one writer per file format of the pipeline; every stage calls these.

=========================  ==============================  ================================
file                       module                          record
=========================  ==============================  ================================
``observations.csv``       :mod:`.observations`            :class:`ObservationTable`
``control_points.csv``     :mod:`.control_points`          :class:`ControlPoints`
``points.csv``             :mod:`.points`                  :class:`PointSet`
``residuals.csv``          :mod:`.residuals`               :class:`Residuals`
``truth/targets.csv``      :mod:`.targets`                 :class:`Targets`
``truth/image_points.csv`` :mod:`.image_points`            :class:`ImagePoints`
camera JSON                :mod:`.cameras`                 :class:`CameraFile`
COLMAP model (text, bin)   :mod:`.colmap`                  :class:`ColmapModel`
``evaluation.json``        :mod:`.evaluation`              a JSON object (its keys checked)
OpenCV camera YAML         :mod:`.opencv_yaml`             :class:`OpenCVCameraFile`
Metashape calibration XML  :mod:`.metashape_xml`           :class:`MetashapeCalibration`
Metashape marker CSV       :mod:`.metashape_markers`       :class:`ControlPoints`
``export/targets.ply``     :mod:`.ply`                     :class:`TargetCloud`
``manifest.json``          :mod:`.manifest`                :class:`Manifest`
``settings.json``          :mod:`.manifest`                :class:`Settings`
``*.inputs.json``          :mod:`.manifest`                :class:`ObservationInputs`
plots (``*.png``)          :mod:`.figures`                 a matplotlib figure
named arrays (``*.npz``)   :mod:`.arrays`                  ``{name: array}``
=========================  ==============================  ================================

Readers are strict and raise :class:`FormatError` (a ``ValueError``) with one line naming
the file, the line and the column; old column names are still read (docs/formats.md);
writers write atomically. The CSV machinery is :mod:`.table`.
"""

from .table import FormatError

__all__ = ["FormatError"]
