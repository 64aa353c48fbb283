"""Benchmark families (study/family.py, `facadebench family`): one image set per combination."""

import textwrap

import pytest

from facadebench.formats.family_index import read_family_index
from facadebench.formats.manifest import read_manifest
from facadebench.scenes.io import sha256_file
from facadebench.scenes.loader import SceneError
from facadebench.scenes.scene import load_scene
from facadebench.study.cli import main
from facadebench.study.family import load_family, render_family


def _family(tmp_path, body, name="fam.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(body), encoding="utf-8")
    return p


def test_axes_build_the_product_of_their_values(tmp_path):
    p = _family(
        tmp_path,
        """
        [family]
        name = "net"
        base = "quick"
        [vary]
        slope_deg = [60.0, 80.0]
        network = ["base", "strip"]
        effects = ["base", "low_sun"]
        seed = [4]
        [networks.strip]
        stations = [{ name = "S", generator = "strip", distance_m = 6.0, height_m = 1.5, x_from_m = -1.0, x_to_m = 1.0, count = 3 }]
        [effects.low_sun.lighting]
        sun_elevation_deg = 15.0
        """,
    )
    fam = load_family(p)
    assert fam.axes == ("slope_deg", "network", "effects", "seed")
    assert [s.name for s in fam.sets] == [f"net-{k}" for k in range(1, 9)]
    quick = load_scene("quick")
    by = {tuple(s.settings.values()): s.scene for s in fam.sets}
    s = by[(80.0, "strip", "low_sun", 4)]
    assert s.slope.slope_deg == 80.0 and s.station_names == ("S1", "S2", "S3")
    assert s.lighting.sun_elevation_deg == 15.0 and s.render.seed == 4
    b = by[(60.0, "base", "base", 4)]
    # "base": the base scene's own stations and lighting, only the varied axes changed
    assert b.stations == quick.stations and b.lighting == quick.lighting and b.camera == quick.camera
    assert b.slope.slope_deg == 60.0 and b.name == "net-1"


def test_lens_design_and_f_number_axes(tmp_path):
    p = _family(
        tmp_path,
        """
        [family]
        name = "lens"
        base = "quick"
        [vary]
        lens_design = ["wide-22mm"]
        f_number = [4.0, 8.0]
        """,
    )
    fam = load_family(p)
    cams = [s.scene.camera for s in fam.sets]
    assert all(c.lens.name == "traced" for c in cams)
    # the design scaled to the base camera's focal length; the f-number is the design's stop
    assert [s.settings["f_number"] for s in fam.sets] == [4.0, 8.0]
    assert cams[0].lens != cams[1].lens


@pytest.mark.parametrize(
    "body, match",
    [
        ("[vary]\nslope = [60.0]\n", r"^.*fam\.toml: vary\.slope: unknown key"),
        (
            '[vary]\nnetwork = ["ring"]\n',
            r"fam\.toml: vary\.network: unknown network 'ring'; add \[networks\.ring\]",
        ),
        ("[vary]\nslope_deg = [60.0, 60.0]\n", r"vary\.slope_deg: a value appears twice"),
        (
            "[vary]\nf_number = [8.0]\n",
            r"fam\.toml \(set fam-1: f_number=8\.0\): camera\.focus_distance_m: must be > 0",
        ),
        (
            '[vary]\neffects = ["e"]\n[effects.e.lighting]\nsun_elevation = 10.0\n',
            r"\(set fam-1: effects=e\): lighting\.sun_elevation: unknown key",
        ),
        ("[vary]\n", r"fam\.toml: vary: no axis"),
    ],
)
def test_bad_family_files_are_one_line_errors(tmp_path, body, match):
    p = _family(tmp_path, '[family]\nname = "fam"\nbase = "quick"\n' + body)
    with pytest.raises(SceneError, match=match) as e:
        load_family(p)
    assert "\n" not in str(e.value)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::facadebench.render.checks.SmallTargetWarning")  # no detection here
def test_family_renders_every_set_indexes_it_and_resumes(tmp_path, capsys):
    p = _family(
        tmp_path,
        """
        [family]
        name = "fam"
        base = "paper"
        scale = 0.1
        spp = 2
        stations = ["ST4"]
        [vary]
        slope_deg = [60.0, 75.0]
        """,
    )
    out = tmp_path / "out"
    assert main(["family", str(p), "-o", str(out), "-q"]) == 0
    rows = read_family_index(out / "index.csv")
    assert [(r["set"], r["slope_deg"]) for r in rows] == [("fam-1", "60.0"), ("fam-2", "75.0")]
    for r in rows:
        folder = out / r["set"]
        assert r["manifest_sha256"] == sha256_file(folder / "manifest.json")
        assert load_scene(str(folder / "scene.toml")).slope.slope_deg == float(r["slope_deg"])
        assert list(read_manifest(folder / "manifest.json").images) == ["ST4"]
    png = out / "fam-2" / "images" / "ST4.png"
    original = png.read_bytes()
    stamps = [(out / r["set"] / "manifest.json").stat().st_mtime_ns for r in rows]
    fam = load_family(p)
    again = render_family(fam, out, progress=False)
    assert again.rendered == () and again.skipped == ("fam-1", "fam-2")
    assert [(out / r["set"] / "manifest.json").stat().st_mtime_ns for r in rows] == stamps  # untouched
    files_before = read_manifest(out / "fam-2" / "manifest.json").files
    png.write_bytes(original[:-100])  # a truncated image: the set no longer verifies
    third = render_family(fam, out, progress=False)
    assert third.rendered == ("fam-2",) and third.skipped == ("fam-1",)
    assert png.read_bytes() == original  # rendered again, the same bits
    new = read_family_index(out / "index.csv")
    assert new[0] == rows[0]  # the set not rendered keeps its row
    # the re-rendered set's manifest (its timings are new) lists the same files, bit for bit
    assert new[1]["manifest_sha256"] == sha256_file(out / "fam-2" / "manifest.json")
    assert read_manifest(out / "fam-2" / "manifest.json").files == files_before


def test_the_docs_example_family_loads():
    from pathlib import Path

    fam = load_family(Path(__file__).resolve().parents[2] / "docs" / "examples" / "family.toml")
    assert len(fam.sets) == 3 * 2 * 2 * 2 and fam.resolution_scale == 0.5 and fam.spp == 16
