"""Renders on a Dask cluster: one task per station image, the same image sets as a local render
(an image set, and a family of them)."""

import os

import pytest

from facadebench.formats.manifest import read_manifest
from facadebench.render.imageset import render_image_set
from facadebench.scenes.scene import load_scene
from facadebench.study.family import load_family, render_family


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::facadebench.render.checks.SmallTargetWarning")  # no detection here
def test_a_render_on_two_dask_workers_is_the_local_render(tmp_path):
    import distributed

    from facadebench.study.executor import DaskExecutor

    paper = load_scene("paper")  # 600 x 400 px at scale 0.1
    opts = dict(stations=["ST1", "ST3", "ST5"], spp=2, resolution_scale=0.1, progress=False)
    local = render_image_set(paper, tmp_path / "local", **opts)
    env = {"OPENBLAS_NUM_THREADS": "1"}
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None, env=env
    ) as cluster:
        with DaskExecutor(cluster) as ex:
            dist = render_image_set(paper, tmp_path / "dask", executor=ex, **opts)
            # every image was a task on a worker process, not in this one
            assert dist.rendered == ("ST1", "ST3", "ST5")
            fam_file = tmp_path / "fam.toml"
            fam_file.write_text(
                '[family]\nname = "f"\nbase = "paper"\nscale = 0.1\nspp = 2\nstations = ["ST2", "ST6"]\n'
                "[vary]\nslope_deg = [65.0, 70.0]\n"
            )
            fam = load_family(fam_file)
            on_cluster = render_family(fam, tmp_path / "fam_dask", executor=ex, progress=False)
    here = render_family(fam, tmp_path / "fam_local", progress=False)
    assert on_cluster.rendered == here.rendered == ("f-1", "f-2")
    for s in ("f-1", "f-2"):  # every set's files bit for bit (the manifests differ only in timings)
        ma = read_manifest(tmp_path / "fam_dask" / s / "manifest.json")
        mb = read_manifest(tmp_path / "fam_local" / s / "manifest.json")
        assert ma.files == mb.files and ma.images == mb.images
    a, b = (
        read_manifest(tmp_path / "local" / "manifest.json"),
        read_manifest(tmp_path / "dask" / "manifest.json"),
    )
    # bit-identical images and files: the manifest's SHA-256 of every file the render wrote
    assert a.files == b.files and len([f for f in a.files if f.startswith("images/")]) == 3
    assert a.images == b.images
    assert local.manifest["settings"] == dist.manifest["settings"]
    assert sorted(os.listdir(tmp_path / "dask" / "images")) == ["ST1.png", "ST3.png", "ST5.png"]
