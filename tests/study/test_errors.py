"""Issue #17, "every error is one line": bad input found by a hostile tester gives one line
``facadebench: ...`` naming the file, field and fix on stderr, exit status 2, no traceback,
and no half-made output folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from facadebench.scenes.scene import preset_path
from facadebench.study.cli import main


def one_line_error(capsys, argv: list[str], *needles: str) -> str:
    """Run the CLI; assert exit 2 and a single ``facadebench:`` line holding every needle."""
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert err.startswith("facadebench: ") and "\n" not in err and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def quick_with(tmp_path: Path, old: str, new: str, name: str = "s.toml") -> Path:
    """The quick preset with one text replacement, written to ``tmp_path / name``."""
    text = preset_path("quick").read_text()
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1))
    return p


def opencv_quick(tmp_path: Path, k1: float) -> Path:
    """The quick preset with an OpenCV lens of radial coefficient ``k1``."""
    text = preset_path("quick").read_text()
    start, end = text.index('lens = "brown"'), text.index("[camera.imaging]")
    params = (
        'lens = "opencv"\n[camera.params]\nfx_px = 1038.0\nfy_px = 1038.0\ncx_px = 599.5\ncy_px = 399.5\n'
        f"k1 = {k1}\n" + "".join(f"{k} = 0.0\n" for k in ("k2", "p1", "p2", "k3", "k4", "k5", "k6"))
    )
    p = tmp_path / "opencv.toml"
    p.write_text(text[:start] + params + text[end:])
    return p


# ---------------------------------------------------------------------- the scene loader


@pytest.mark.parametrize("verb", ["scene", "render"])
def test_opencv_lens_that_folds_over_is_refused_by_the_loader(tmp_path, capsys, verb):
    # k1 = -1: the distorted radius r_d = r(1 - r²) peaks at 0.385 (r = 0.577), below the
    # image corner's r_d = 0.69 (f = 1038 px): the corners see no ray, the lens folds over
    scene = opencv_quick(tmp_path, -1.0)
    argv = [verb, str(scene)] + (["-o", str(tmp_path / "out")] if verb == "render" else [])
    one_line_error(capsys, argv, str(scene), "camera.params", "folds over", "reduce the distortion")
    assert not (tmp_path / "out").exists()


def test_opencv_lens_with_moderate_distortion_loads(tmp_path, capsys):
    # the same lens with k1 = -0.1 is monotonic over the image: r_d = r(1 - 0.1 r²) rises up
    # to 1.22 (r = 1.83), beyond the corner's 0.69
    assert main(["scene", str(opencv_quick(tmp_path, -0.1))]) == 0


def test_brown_lens_that_folds_over_is_refused_before_the_colmap_fit(tmp_path, capsys):
    # K1 = -0.05 mm⁻²: the correction -0.05 r² x̄ exceeds x̄ itself beyond r = 4.5 mm, well
    # inside the 14 mm half-diagonal: the tester's render left a half-made folder behind
    scene = quick_with(tmp_path, "k1_per_mm2 = 3.5e-4", "k1_per_mm2 = -0.05")
    out = tmp_path / "out"
    one_line_error(
        capsys, ["render", str(scene), "-o", str(out)], "camera.params", "brown lens", "folds over"
    )
    assert not out.exists()


def test_huge_sensor_is_refused_by_the_loader(tmp_path, capsys):
    scene = quick_with(tmp_path, "width_px = 1200", "width_px = 1000000")
    one_line_error(capsys, ["scene", str(scene)], "camera.width_px", "<= 100000", "1000000")


def test_render_that_does_not_fit_in_memory_is_refused_with_the_numbers(tmp_path, capsys, monkeypatch):
    from facadebench.render import memory

    # a machine with 1 GiB free: the quick scene at scale 4 (4800 x 3200 px) needs about
    # 0.25 + 128 B x 15.4 Mpx = 2.1 GiB (render/memory.py's calibration)
    monkeypatch.setattr(memory, "available_memory_bytes", lambda: 2**30)
    out = tmp_path / "out"
    err = one_line_error(
        capsys,
        ["render", "quick", "-o", str(out), "--scale", "4", "-q"],
        "4800 x 3200 px",
        "2.1 GiB",
        "1.0 GiB available",
        "--scale",
    )
    assert err.startswith("facadebench: ")
    assert not out.exists()


def test_memory_estimate_covers_a_measured_render():
    from facadebench.render.memory import estimate_render_bytes

    # measured peak rises (render/memory.py): 128 MiB at 1200 x 800, 364 MiB at 2400 x 1600;
    # the estimate must not fall below them, nor exceed them by more than the image formation
    # (40 B/px) and the fixed 256 MiB
    for w, h, measured in ((1200, 800, 128 * 2**20), (2400, 1600, 364 * 2**20)):
        est = estimate_render_bytes(width_px=w, height_px=h)
        assert measured <= est <= measured + 40 * w * h + 256 * 2**20


@pytest.mark.parametrize("value", ["inf", "nan", "-1", "0"])
def test_scale_must_be_finite_and_positive(tmp_path, capsys, value):
    out = tmp_path / "out"
    one_line_error(capsys, ["render", "quick", "-o", str(out), f"--scale={value}", "-q"], "scale")
    assert not out.exists()


@pytest.mark.parametrize("value", ["inf", "nan"])
def test_study_scale_must_be_finite(tmp_path, capsys, value):
    out = tmp_path / "study"
    one_line_error(
        capsys, ["study", "paper", "--scene", "quick", "-o", str(out), f"--scale={value}", "-q"], "scale"
    )
    assert not out.exists()


# ---------------------------------------------------------------------- output paths


@pytest.fixture(scope="module")
def imageset(tmp_path_factory):
    """The quick preset at half resolution, 4 spp, detected: 58 observations in 3 images."""
    from facadebench.detect.observations import detect_folder
    from facadebench.render.imageset import render_image_set
    from facadebench.scenes.scene import load_scene

    folder = tmp_path_factory.mktemp("errors") / "quick"
    render_image_set(load_scene("quick"), folder, resolution_scale=0.5, spp=4, progress=False)
    detect_folder(folder, progress=False)
    return folder


def _writers(tmp_path: Path, out: Path) -> dict[str, list[str]]:
    return {
        "render": ["render", "quick", "-o", str(out), "--scale", "0.25", "-q"],
        "adjust": ["adjust", str(tmp_path), "--control", "case1", "-o", str(out), "-q"],
        "study": ["study", "paper", "--scene", "quick", "-o", str(out), "--scale", "0.25", "-q"],
        "detect": ["detect", str(tmp_path), "-o", str(out), "-q"],
        "targets": ["targets", "-o", str(out)],
    }


@pytest.mark.parametrize("verb", ["render", "adjust", "study"])
def test_output_folder_that_is_a_file(tmp_path, capsys, verb):
    out = tmp_path / "afile"
    out.write_text("x")
    one_line_error(capsys, _writers(tmp_path, out)[verb], str(out), "-o", "is a file, not a folder")
    assert out.read_text() == "x"


@pytest.mark.parametrize("verb", ["render", "adjust", "study", "detect", "targets"])
def test_output_under_a_file(tmp_path, capsys, verb):
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "afile" / "sub"
    one_line_error(capsys, _writers(tmp_path, out)[verb], str(out), "-o", "is a file, so no folder")


@pytest.mark.parametrize("verb", ["detect", "targets"])
def test_output_file_that_is_a_folder(tmp_path, capsys, verb):
    out = tmp_path / "adir"
    out.mkdir()
    one_line_error(
        capsys, _writers(tmp_path, out)[verb], str(out), "-o", "is a folder; give the path of a file"
    )


@pytest.mark.parametrize("verb", ["render", "adjust", "detect", "targets"])
def test_read_only_output_folder_is_refused_before_starting(tmp_path, capsys, monkeypatch, verb):
    from facadebench.study import outputs

    # the tests run as root, for whom every folder is writable: the folder is made read-only
    # for the check by answering os.access as a read-only file system would
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(outputs.os, "access", lambda p, mode: Path(p) != ro)
    out = ro / "out"
    argv = _writers(ro, out)[verb]
    one_line_error(capsys, argv, f"{ro} is read-only", "make it writable or choose another path")
    assert not out.exists()


def _read_only_under(monkeypatch, folder: Path) -> None:
    """Every atomic write under ``folder`` fails as on a read-only folder (root ignores modes)."""
    import tempfile

    from facadebench.scenes import io

    real = tempfile.mkstemp

    def mkstemp(*a, dir=None, **kw):
        if dir is not None and Path(dir).resolve().is_relative_to(folder.resolve()):
            raise PermissionError(13, "Permission denied", str(Path(dir) / (kw.get("prefix", "") + "part")))
        return real(*a, dir=dir, **kw)

    monkeypatch.setattr(io.tempfile, "mkstemp", mkstemp)


@pytest.mark.slow  # renders the quick image set (~5 s)
@pytest.mark.parametrize("verb", ["detect", "adjust"])
def test_read_only_image_set_is_one_line(imageset, capsys, monkeypatch, verb):
    # detect and adjust write into the image set by default (observations.csv, adjustment/):
    # a permission refused while writing is one line naming the file and the fix
    _read_only_under(monkeypatch, imageset)
    argv = {
        "detect": ["detect", str(imageset), "-q"],
        "adjust": ["adjust", str(imageset), "--control", "case1", "-q"],
    }[verb]
    one_line_error(capsys, argv, str(imageset), "Permission denied", "make it writable or choose another")


# ---------------------------------------------------------------------- too few observations


@pytest.mark.slow  # renders the quick image set (~5 s)
@pytest.mark.parametrize("weak", ["fail", "drop"])
def test_adjust_with_too_few_observations_is_one_line(imageset, tmp_path, capsys, weak):
    import shutil

    # what `render quick --scale 0.25` gave the tester: 4 observations, two targets in each of
    # two images and none in common: no image can be resected, no pair relatively oriented
    folder = tmp_path / "few"
    shutil.copytree(imageset, folder, ignore=shutil.ignore_patterns("adjustment*"))
    lines = (folder / "observations.csv").read_text().splitlines()
    st1 = [ln for ln in lines[1:] if ln.startswith("ST1,")][:2]
    st5 = [
        ln
        for ln in lines[1:]
        if ln.startswith("ST5,") and ln.split(",")[1] not in {r.split(",")[1] for r in st1}
    ]
    (folder / "observations.csv").write_text("\n".join([lines[0], *st1, *st5[:2]]) + "\n")
    one_line_error(
        capsys, ["adjust", str(folder), "--control", "case1", "--weak", weak, "-q"], "adjustment failed"
    )
    assert not (folder / "adjustment").exists()


# ---------------------------------------------------------------------- Ctrl-C


def test_interrupt_wrapped_by_a_library_is_still_an_interrupt(tmp_path, capsys, monkeypatch):
    import signal

    from facadebench.render import render as render_module

    # Dr.Jit calls the Python sensor and texture plugins while it traces a render; a SIGINT
    # landing there comes back out of mi.render wrapped in another exception (the tester saw
    # a 28-line Dr.Jit traceback). Here the SIGINT is real, the wrapping is Dr.Jit's.
    def render_station(*a, **kw):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt as e:
            raise RuntimeError("drjit.eval(): exception in a Python callback: KeyboardInterrupt") from e
        raise AssertionError("SIGINT did not interrupt")

    monkeypatch.setattr(render_module, "render_station", render_station)
    rc = main(["render", "quick", "-o", str(tmp_path / "out"), "--scale", "0.5", "-q"])
    assert rc == 130
    assert capsys.readouterr().err.strip() == "facadebench: interrupted"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def _interrupt(argv: list[str], ready, *, timeout_s: float) -> tuple[int, str, float]:
    """Start ``facadebench argv`` in its own process group, wait until ``ready()`` (at most
    120 s), send SIGINT to the whole group (as a terminal's Ctrl-C does) and return (exit
    status, stderr, seconds from the signal to the exit)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "facadebench.study.cli", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        t0 = time.monotonic()
        while not ready() and p.poll() is None and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        assert p.poll() is None, f"finished before the interrupt: {p.stderr.read()}"
        t_sig = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=timeout_s)
        return p.returncode, err, time.monotonic() - t_sig
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.slow  # a real render interrupted (~10 s)
def test_ctrl_c_during_a_render_exits_130_with_one_line(tmp_path):
    out = tmp_path / "out"
    # the render starts once the truth is written; 64 spp at full size keeps it busy for ~10 s
    rc, err, dt = _interrupt(
        ["render", "quick", "-o", str(out), "--spp", "64", "-q"],
        lambda: (out / "colmap").exists(),
        timeout_s=60,
    )
    assert rc == 130 and err.strip() == "facadebench: interrupted", err
    assert not (out / "images" / "ST1.png").exists() or not (out / "manifest.json").exists()


@pytest.mark.slow  # a small study interrupted in its adjust stage (~15 s)
def test_ctrl_c_during_the_study_adjust_stage_does_not_hang(tmp_path):
    out = tmp_path / "study"
    # 3 pairs x 4 cases x 2 AP modes = 24 adjustments on 2 workers; the signal goes to the
    # whole process group once the first adjustment folder appears. The tester's run hung
    # > 10 min in 1 of 5 tries (workers waiting on the pool's locks): 30 s is a hang.
    argv = ["study", "paper", "--scene", "quick", "-o", str(out), "--scale", "0.5", "--spp", "4"]
    argv += ["--min-partners", "1", "--workers", "2", "-q"]
    rc, err, dt = _interrupt(argv, lambda: (out / "adjustments").exists(), timeout_s=30)
    assert rc == 130 and err.strip().splitlines()[-1] == "facadebench: interrupted", err
    assert "Traceback" not in err, err
    assert dt < 30


_POOL_SCRIPT = """
import sys, time
from pathlib import Path
from facadebench.study.executor import LocalExecutor

def slow(k):
    Path(sys.argv[1], f"started{k}").touch()
    time.sleep(60)
    return k

try:
    LocalExecutor(workers=2).map(slow, range(4), progress=False)
except KeyboardInterrupt:
    print("interrupted", file=sys.stderr)
    sys.exit(130)
"""


@pytest.mark.parametrize("to", ["parent", "group"])
def test_local_pool_stops_its_workers_on_ctrl_c(tmp_path, to):
    import os
    import signal
    import subprocess
    import sys
    import time

    # two workers each in a 60 s job: SIGINT to the parent alone (kill -INT) or to the whole
    # group (a terminal's Ctrl-C) must end everything at once, not after the jobs (60 s) or
    # never (workers killed mid-job leave the pool's queue locks held)
    p = subprocess.Popen(
        [sys.executable, "-c", _POOL_SCRIPT, str(tmp_path)],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        t0 = time.monotonic()
        while len(list(tmp_path.glob("started*"))) < 2 and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        t_sig = time.monotonic()
        os.kill(p.pid, signal.SIGINT) if to == "parent" else os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=20)
        assert p.returncode == 130 and err.strip() == "interrupted", err
        assert time.monotonic() - t_sig < 10  # the workers' 60 s jobs were not waited for
        assert len(list(tmp_path.glob("started*"))) == 2  # the 2 queued jobs never started
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


# ---------------------------------------------------------------------- scene names


def test_preset_name_beside_a_folder_of_that_name_is_the_preset(tmp_path, monkeypatch, capsys):
    from facadebench.scenes.scene import load_scene

    # `facadebench render quick -o quick` makes a folder named quick in the working directory;
    # the next `load_scene("quick")` read that folder and failed with "is a folder"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "quick").mkdir()
    assert load_scene("quick").name == "quick"
    assert main(["scene", "quick"]) == 0


def test_a_folder_that_is_no_preset_says_both(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "myscene").mkdir()
    one_line_error(
        capsys, ["scene", "myscene"], "myscene: is a folder, not a scene file", "no preset", "quick"
    )


# ---------------------------------------------------------------------- adjustment.json paths


@pytest.mark.slow  # renders the quick image set (~5 s)
def test_evaluate_finds_the_truth_from_another_folder(imageset, tmp_path, monkeypatch, capsys):
    import json

    # adjust run with a relative DIR from the image set's parent, evaluate from elsewhere: the
    # tester's evaluate found no truth (adjustment.json stored the relative folder)
    monkeypatch.chdir(imageset.parent)
    assert main(["adjust", imageset.name, "--control", "case1", "-o", str(tmp_path / "adj"), "-q"]) == 0
    meta = json.loads((tmp_path / "adj" / "adjustment.json").read_text())
    assert Path(meta["inputs"]["directory"]) == imageset.resolve()
    other = tmp_path / "elsewhere"
    other.mkdir()
    monkeypatch.chdir(other)
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "adj")]) == 0, capsys.readouterr().err


@pytest.mark.slow  # renders the quick image set (~5 s)
def test_evaluate_resolves_an_old_relative_image_set_path(imageset, tmp_path, monkeypatch, capsys):
    import json
    import shutil

    from facadebench.study.evaluate import image_set_of

    # an old adjustment.json: "directory" relative to the folder adjust ran in (here the
    # parent of the copied image set), the adjustment inside the image set
    root = tmp_path / "run"
    shutil.copytree(imageset, root / "out" / "quick", ignore=shutil.ignore_patterns("adjustment*"))
    monkeypatch.chdir(root)
    assert main(["adjust", "out/quick", "--control", "case1", "-q"]) == 0
    adj = root / "out" / "quick" / "adjustment"
    meta = json.loads((adj / "adjustment.json").read_text())
    meta["inputs"]["directory"] = "out/quick"
    (adj / "adjustment.json").write_text(json.dumps(meta))
    monkeypatch.chdir(tmp_path)  # elsewhere: out/quick is not relative to here
    assert image_set_of(adj) == root / "out" / "quick"
    capsys.readouterr()
    assert main(["evaluate", str(adj)]) == 0, capsys.readouterr().err


# ---------------------------------------------------------------------- Dask


@pytest.mark.slow  # a Dask worker process and a small study (~20 s)
def test_dask_study_with_a_relative_output_folder(tmp_path, monkeypatch, capsys):
    import csv

    from dask import distributed

    # the worker process starts in one folder, the study runs in another with a relative -o:
    # the tester's every adjustment failed (the worker looked for the image set in its own
    # working directory)
    started, run = tmp_path / "worker_cwd", tmp_path / "run"
    started.mkdir()
    run.mkdir()
    monkeypatch.chdir(started)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        monkeypatch.chdir(run)
        argv = ["study", "paper", "--scene", "quick", "-o", "st", "--scale", "0.5", "--spp", "4"]
        argv += ["--min-partners", "1", "--cases", "case1", "--ap", "brown"]
        rc = main(argv + ["--scheduler", cluster.scheduler_address, "-q"])
    assert rc == 0, capsys.readouterr().err
    with open(run / "st" / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3  # (ST1, ST3), (ST1, ST5), (ST3, ST5) with case1, brown
    assert all(r["ok"] in ("1", "True", "true") for r in rows), [r["reason"] for r in rows]


def test_a_job_whose_image_set_is_not_on_the_worker_says_what_a_worker_needs(tmp_path):
    from facadebench.study.paper import adjust_job

    job = {
        "imageset": str(tmp_path / "elsewhere" / "imageset"),
        "out": str(tmp_path / "adj"),
        "fixed": "ST1",
        "other": "ST3",
        "case": "case1",
        "ap": "brown",
        "azimuth_difference_deg": 20.0,
        "convergence_deg": 18.2,
    }
    row = adjust_job(job)
    assert not row["ok"]
    assert "not found on worker" in row["reason"] and "same file system at the same path" in row["reason"]


# ---------------------------------------------------------------------- detect


@pytest.fixture(scope="module")
def ring14_set(tmp_path_factory):
    """The quick preset with ring14 targets, rendered at half resolution, 4 spp."""
    from facadebench.render.imageset import render_image_set
    from facadebench.scenes.scene import load_scene

    d = tmp_path_factory.mktemp("ring14")
    scene = load_scene(quick_with(d, 'family = "ring12"', 'family = "ring14"'))
    return render_image_set(scene, d / "set", resolution_scale=0.5, spp=4, progress=False).folder


@pytest.mark.slow  # renders an image set (~5 s)
def test_detect_reads_the_image_sets_family_by_default(ring14_set, capsys):
    from facadebench.formats.observations import read_observations

    # the tester's detect read ring12 in a ring14 set: 0 observations and exit 0
    assert main(["detect", str(ring14_set), "-q"]) == 0, capsys.readouterr().err
    obs = read_observations(ring14_set / "observations.csv")
    # at half resolution the quick preset's 20 targets are 2.4-4.3 px dots: the ring12 set
    # gives 58 of 60 (README); a ring14 set must give most of them too
    assert len(obs) >= 50 and set(obs.target_id) <= set(range(1, 21))


def test_detect_that_finds_nothing_is_an_error(tmp_path, capsys):
    import cv2
    import numpy as np

    # two grey 16-bit images without a target: the tester's detect wrote 0 observations and
    # exited 0
    for name in ("A", "B"):
        cv2.imwrite(str(tmp_path / f"{name}.png"), np.full((200, 300), 20000, np.uint16))
    out = tmp_path / "obs.csv"
    one_line_error(
        capsys,
        ["detect", str(tmp_path), "-o", str(out), "-q"],
        str(tmp_path),
        "no ring12 target found in 2 images",
        "--family",
    )
    assert not out.exists()


def test_detect_on_a_folder_without_images_is_an_error(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("no images here")
    one_line_error(capsys, ["detect", str(tmp_path), "-q"], str(tmp_path), "no images")
    assert not (tmp_path / "observations.csv").exists()


# ---------------------------------------------------------------------- small targets


def test_render_at_a_scale_too_small_for_the_detector_warns_first(tmp_path, capsys, monkeypatch):
    from facadebench.render import render as render_module

    # the tester's study at --scale 0.25 lost 84 of 200 pairs without a warning; the warning
    # comes before the render (stopped here at the first station)
    def render_station(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(render_module, "render_station", render_station)
    assert main(["render", "quick", "-o", str(tmp_path / "out"), "--scale", "0.25", "-q"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "facadebench: interrupted"
    (warning,) = err[:-1]
    # the truth's dot radii at 0.25 (1.2-2.2 px, minor semi-axes from 0.76 px): 57 of the 60
    # target images have a minor semi-axis below the ring detector's 1.8 px
    assert warning.startswith("facadebench: warning: quick: at --scale 0.25 the dots image 1.2-2.2 px")
    assert "57 of 60 target images are below the detector's 1.8 px" in warning and "--scale 0.4" in warning


@pytest.mark.parametrize(("preset", "scale", "warns"), [("paper", 0.25, True), ("paper", 0.5, False)])
def test_small_target_warning_threshold(preset, scale, warns):
    from facadebench.render.checks import small_target_message
    from facadebench.render.imageset import resolve_scene
    from facadebench.scenes.scene import load_scene

    # the demo's half resolution finds its targets (README) and is not warned about; a
    # quarter, where 58 % of the target images are below 1.8 px, is
    resolved = resolve_scene(load_scene(preset), resolution_scale=scale)
    msg = small_target_message(resolved, resolution_scale=scale, min_minor_px=1.8)
    assert (msg is not None) == warns, msg


# ---------------------------------------------------------------------- input files


def test_truncated_png_is_our_line_only(tmp_path, capfd):
    import cv2
    import numpy as np

    # libpng writes "libpng error: ..." to file descriptor 2 itself; it belongs in our line
    rng = np.random.default_rng(1)
    ok, png = cv2.imencode(".png", rng.integers(0, 65535, (200, 300), dtype=np.uint16))
    assert ok
    (tmp_path / "ST1.png").write_bytes(png.tobytes()[: len(png) // 2])
    rc = main(["detect", str(tmp_path), "-q"])
    err = capfd.readouterr().err.strip()
    assert rc == 2
    assert err.startswith(f"facadebench: {tmp_path / 'ST1.png'}: not a readable image (libpng"), err
    assert "\n" not in err


def _observations_with(imageset: Path, tmp_path: Path, edit) -> Path:
    import shutil

    folder = tmp_path / "set"
    shutil.copytree(imageset, folder, ignore=shutil.ignore_patterns("adjustment*"))
    p = folder / "observations.csv"
    p.write_bytes(edit(p.read_bytes()))
    return folder


@pytest.mark.slow  # renders the quick image set (~5 s)
def test_absurd_sigma_is_refused_without_numpy_warnings(imageset, tmp_path, capsys):
    def tiny_sigma(data: bytes) -> bytes:
        lines = data.decode().splitlines()
        f = lines[2].split(",")
        f[4] = "1e-300"
        return "\n".join([*lines[:2], ",".join(f), *lines[3:]]).encode() + b"\n"

    folder = _observations_with(imageset, tmp_path, tiny_sigma)
    # the tester's adjust printed four numpy overflow warnings (1/σ² = 1e600) before failing
    one_line_error(
        capsys,
        ["adjust", str(folder), "--control", "case1", "-q"],
        f"{folder / 'observations.csv'}: line 3: sigma_px: 1e-300 px is outside",
        "fix the value",
    )


@pytest.mark.slow  # renders the quick image set (~5 s)
def test_observations_with_a_byte_order_mark_are_read(imageset, tmp_path, capsys):
    # spreadsheets write a UTF-8 byte-order mark; the tester's was refused as missing "image"
    folder = _observations_with(imageset, tmp_path, lambda data: b"\xef\xbb\xbf" + data)
    assert main(["adjust", str(folder), "--control", "case1", "-q"]) == 0, capsys.readouterr().err


@pytest.mark.slow  # renders the quick image set (~5 s)
@pytest.mark.parametrize("verb", ["adjust", "detect"])
def test_camera_json_whose_lens_folds_over_is_refused(imageset, tmp_path, capsys, verb):
    import json
    import shutil

    # the same check as the scene loader's, in the one camera JSON reader: K1 = -0.05 mm⁻²
    # folds over inside the image (see the brown test above); adjust failed in the resection
    # with "points behind the camera", detect went on with it
    folder = tmp_path / "set"
    shutil.copytree(imageset, folder, ignore=shutil.ignore_patterns("adjustment*"))
    cam = folder / "camera_nominal.json"
    doc = json.loads(cam.read_text())
    doc["params"]["k1_per_mm2"] = -0.05
    cam.write_text(json.dumps(doc))
    argv = {
        "adjust": ["adjust", str(folder), "--control", "case1", "-q"],
        "detect": ["detect", str(folder), "--camera", str(cam), "-o", str(tmp_path / "o.csv"), "-q"],
    }[verb]
    one_line_error(
        capsys, argv, f"{cam}: params: brown lens: the distortion folds over", "reduce the distortion"
    )
