"""The paper study's report names each camera body where there are several (the images'
formats, the priors, the resolution and noise paragraph); a one-body report is unchanged."""

from __future__ import annotations

import math

from facadebench.scenes.scene import load_scene
from facadebench.study.explain import why_errors_differ
from facadebench.study.paper import StudyConfig, build_tables
from facadebench.study.report import camera_text, write_report
from tests.bodies import quick_with_bodies, tele_body

TELE = tele_body(
    {"c_mm": 28.4, "k1_per_mm2": 1.5e-4},
    imaging={"full_well_e": 40000.0, "read_noise_e": 2.0},
    prior={"kind": "calibrated", "c_error_mm": 0.01},
)

#: the one-body paragraph as the report wrote it before several bodies were named (quick preset,
#: no Table 1 cells, resolution scale 0.5): it must stay byte for byte
ONE_BODY_WHY = (
    "## Why the absolute errors differ from the paper's\n\nOur precision is no cell of Table 1 to compare; "
    "our true error is no cell of Table 1 to compare. The paper's columns in the tables (`paper_Sp_*`, "
    "`paper_S*`) are its precision, the standard errors of its adjustment: it had no truth. What sets ours "
    "apart:\n\n- resolution: these images are 1200 × 800 px (resolution scale 0.5), the paper camera's "
    "6000 × 4000 px (as the `paper` preset models it): a pixel covers 5.0 × as much of the facade, and a "
    "centre error of the same size in pixels is 5.0 × larger on the object;\n- samples per pixel: 32 spp; "
    "the rendering noise of the dot edges falls as 1/√spp, and the paper's photographs have none of it;\n"
    "- image noise: sensor noise on (a white surface at 20000 e⁻: SNR 141, read noise 3.5 e⁻, 14 bit), "
    "with the render's noise, sets how well a centre is measured (σ0 of the adjustment);\n- the paper's "
    "camera: it names neither the camera, nor the object's size, nor its image measurement precision "
    "(docs/paper.md): the preset's camera is a guess, so a factor remains that no setting here explains. "
    "Compare trends and ratios, not numbers.\n"
)
PRINTED = "the focal length printed on the lens, principal point at the image centre, no distortion"


def two_body_scene():
    return quick_with_bodies(
        {"tele": TELE},
        stations=[{"name": "T1", "azimuth_deg": 100.0, "distance_m": 7.7, "height_m": 2.5, "camera": "tele"}],
    )


def _report(tmp_path, scene) -> str:
    # one failed combination: the report's text without its figures (fast)
    row = {"fixed": "ST1", "other": "ST3", "azimuth_difference_deg": 20.0, "convergence_deg": 18.2}
    row |= {"case": "case1", "ap": "none", "ok": False, "reason": "adjustment failed: a test"}
    row |= {
        k: math.nan for k in ("sp_m", "sx_m", "sy_m", "sz_m", "rmse_x_m", "rmse_y_m", "rmse_z_m", "rmse_3d_m")
    }
    tables = build_tables([row], ("case1",), ("none",))
    return write_report(tmp_path, scene, [row], tables, config=StudyConfig(), seconds={}).read_text()


def test_a_one_body_report_is_unchanged(tmp_path):
    scene = load_scene("quick")
    assert camera_text(scene) == ("images 1200 × 800 px", f"the prior the user has ({PRINTED})")
    text = _report(tmp_path, scene)
    assert "1 control cases × 1 AP modes; images 1200 × 800 px (resolution scale 1), 32 spp. " in text
    assert (
        f"\nWithout APs the interior orientation is the prior the user has ({PRINTED}); with APs it is "
        "self-calibrated from there.\n"
    ) in text
    assert why_errors_differ(scene, {}, resolution_scale=0.5) == ONE_BODY_WHY
    assert ONE_BODY_WHY.replace("scale 0.5", "scale 1") in text


def test_a_report_of_two_bodies_names_each(tmp_path):
    scene = two_body_scene()
    text = _report(tmp_path, scene)
    assert (
        "images of 2 camera bodies, cam0 (APS-C format at 1200 x 800 px, 20 mm lens) 1200 × 800 px and "
        "tele (second body, 28 mm) 1000 × 800 px (resolution scale 1)"
    ) in text
    calibrated = "an earlier calibration, off by 0.01 mm in c, (0, 0) mm in the principal point and 0 % of the distortion"
    assert f"the prior the user has of each body (cam0: {PRINTED}; tele: {calibrated})" in text
    why = why_errors_differ(scene, {}, resolution_scale=1.0)
    # each body's pixel against the paper camera's 6000 px width: 6000/1200 = 5.0, 6000/1000 = 6.0
    assert "these images are of 2 camera bodies, cam0 1200 × 800 px, tele 1000 × 800 px" in why
    assert "a pixel covers 5.0 × (cam0), 6.0 × (tele) as much of the facade" in why
    # each body's own sensor noise: 0.8 x 25000 e- (SNR 141) and 0.8 x 40000 e- (SNR 179)
    assert "cam0: sensor noise on (a white surface at 20000 e⁻: SNR 141, read noise 3.5 e⁻" in why
    assert "tele: sensor noise on (a white surface at 32000 e⁻: SNR 179, read noise 2 e⁻" in why


def test_the_study_checks_its_ap_modes_against_every_body():
    import pytest

    from facadebench.study.paper import StudyConfigError, check_config

    # a second body with an OpenCV lens: the brown preset is not one of its choices
    scene = quick_with_bodies(
        {
            "cv": TELE
            | {"lens": "opencv", "params": {"fx_px": 1430.0, "fy_px": 1430.0, "cx_px": 500.0, "cy_px": 400.0}}
        }
    )
    check_config(StudyConfig(ap_modes=("none", "auto")), scene)  # every model has these
    with pytest.raises(
        StudyConfigError, match=r"^ap mode 'brown' \(camera body 'cv'\): ap 'brown' needs the 'brown'"
    ):
        check_config(StudyConfig(ap_modes=("none", "brown")), scene)
