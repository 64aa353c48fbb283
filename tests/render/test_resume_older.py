"""A rerun resumes an image set rendered by an older version (whose ``scene.toml`` lacks keys
this version writes with their defaults, e.g. the ``[camera.imaging]`` table), and still refuses
one whose scene differs, naming the key and both values."""

import csv
import dataclasses
import json
import tomllib

import pytest
import tomli_w

from facadebench.render.imageset import RenderError, render_image_set
from facadebench.scenes.io import sha256_file
from facadebench.scenes.scene import load_scene, scene_to_dict
from facadebench.study.paper import adjust_job

SMALL = {"resolution_scale": 0.25, "spp": 4, "progress": False}
#: the imaging keys an image set's scene.toml held before the photograph's settings (exposure,
#: tone curve, output, ...) were added to ``[camera.imaging]``; the prior calibration and the
#: thin lens came later too (the quick scene has their defaults)
OLDER_IMAGING = ("noise", "full_well_e", "read_noise_e", "bit_depth", "white_fraction")


def _as_older_version(out, *, edit=lambda doc: None):
    """Make ``out`` look rendered by an older version: its scene.toml without the newer keys
    (``edit(doc)``: then changed), settings.json with another fingerprint and no scene SHA-256,
    the manifest recording that scene.toml (as the older version's did)."""
    doc = tomllib.loads((out / "scene.toml").read_text())
    cam = doc["camera"]
    cam["imaging"] = {k: v for k, v in cam["imaging"].items() if k in OLDER_IMAGING}
    for key in ("prior", "f_number", "focus_distance_m"):
        cam.pop(key, None)
    edit(doc)
    (out / "scene.toml").write_text(tomli_w.dumps(doc))
    settings = json.loads((out / "settings.json").read_text())
    settings.pop("scene_sha256", None)
    settings["render_sha256"] = "0" * 64  # the older version's hash of its own scene dict
    (out / "settings.json").write_text(json.dumps(settings))
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"]["scene.toml"] = sha256_file(out / "scene.toml")
    (out / "manifest.json").write_text(json.dumps(manifest))


def _observations_from_truth(out):
    """observations.csv: every visible truth image point, σ 0.05 px (no detection)."""
    rows = list(csv.DictReader(open(out / "truth" / "image_points.csv")))
    lines = ["image,target_id,col_px,row_px,sigma_px"]
    lines += [
        f"{r['image']},{r['target_id']},{r['col_px']},{r['row_px']},0.05" for r in rows if r["visible"] == "1"
    ]
    (out / "observations.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_a_set_of_an_older_version_resumes_and_other_values_are_refused(tmp_path):
    quick = load_scene("quick")
    out = tmp_path / "set"
    two = ["ST1", "ST3"]
    render_image_set(quick, out, stations=two, **SMALL)
    _as_older_version(out)
    older = (out / "scene.toml").read_bytes()
    assert b"tone_curve" not in older and b"prior" not in older and b"f_number" not in older
    # the older version's study had adjusted a pair of it (observations: the truth's points,
    # as detected without noise; at this scale the detector finds nothing)
    _observations_from_truth(out)
    job = {"imageset": str(out), "out": str(tmp_path / "adj"), "fixed": "ST1", "other": "ST3"}
    job.update(azimuth_difference_deg=20.0, convergence_deg=20.0, case="case1", ap="none")
    assert adjust_job(job)["ok"]
    stamp = (tmp_path / "adj" / "adjustment.json").stat().st_mtime_ns

    r = render_image_set(quick, out, stations=two, **SMALL)
    assert r.skipped == tuple(two) and r.rendered == ()
    # its scene.toml reads back as the scene: kept, so what hashed it (the adjustment) stays current
    assert (out / "scene.toml").read_bytes() == older
    assert json.loads((out / "settings.json").read_text())["scene_sha256"] == sha256_file(out / "scene.toml")
    assert adjust_job(job)["ok"] and (tmp_path / "adj" / "adjustment.json").stat().st_mtime_ns == stamp
    # and the next rerun resumes by the fingerprint alone
    assert render_image_set(quick, out, stations=two, **SMALL).skipped == tuple(two)

    # an imaging key the older file did not hold takes its default (noise on): noise off differs
    cam = quick.camera
    noiseless = quick.replace(
        camera=dataclasses.replace(cam, imaging=dataclasses.replace(cam.imaging, noise=False))
    )
    with pytest.raises(RenderError, match="other settings") as e:
        render_image_set(noiseless, out, stations=two, **SMALL)
    msg = str(e.value)
    assert "camera.imaging.noise: true in the set, false now" in msg and "\n" not in msg
    assert "delete this one" in msg

    # a key the older file holds with another value is refused, naming it and both values
    _as_older_version(out, edit=lambda doc: doc["render"].update(max_depth=5))
    with pytest.raises(RenderError, match=r"render\.max_depth: 5 in the set, 3 now"):
        render_image_set(quick, out, stations=two, **SMALL)


def test_scene_differences_name_each_key_with_both_values():
    from facadebench.render.imageset import scene_differences

    site = load_scene("docs/examples/site.toml")
    d = scene_to_dict(site)
    assert scene_differences(d, scene_to_dict(site)) == []
    other = site.replace(stations=site.stations[:2] + (dataclasses.replace(site.stations[2], height_m=2.5),))
    assert scene_differences(d, scene_to_dict(other)) == ["stations[ST5].height_m: 2.0 in the set, 2.5 now"]
    old = json.loads(json.dumps(d))
    del old["site"]["wall_thickness_m"]
    assert scene_differences(old, d) == [
        f"site.wall_thickness_m: absent in the set, {json.dumps(d['site']['wall_thickness_m'])} now"
    ]
