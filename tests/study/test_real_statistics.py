"""Issue 16's "Done when": on real detections (rendered, detected with the default options,
adjusted with the scene's own lens model and self-calibration), σ0 lies in [0.9, 1.1] and the
check points' mean NEES lies within its Monte-Carlo band, on the quick preset, a reduced
paper pair and a scene of this project's own design (tests/data/own_scene.toml).

**The Monte-Carlo band.** The check points' NEES are correlated (every check point shares the
datum of the same few control points), so ``chi2(3 n_check) / n_check`` is too narrow. The band
is measured instead on the adjustment itself: the same problem (observations, their σ,
control, parameter set, initial values) with the observed pixels replaced by the true pixels
plus N(0, Σ_i) (each observation's 2×2 covariance; σ_i² I where it has none) and the control coordinates by the truth plus N(0, σ_c²),
adjusted :data:`MC_RUNS` times; the band is the 2.5-97.5 % range of those runs' mean NEES,
computed exactly as ``facadebench evaluate`` does it (a-posteriori covariances: × σ0²). Where
the detector's σ and the adjustment's model are right the real run is one more draw of that
distribution, so it falls outside with probability 5 % (and the band's own percentiles, from
:data:`MC_RUNS` = 200 runs, are good to a few per cent of its width).

**The σ0 band [0.9, 1.1]** is the issue's: it is about 1.6 standard errors of σ0 (1 / sqrt(2 r)
with r = 100-200) plus the calibration's own ±5 % at most; each case below has r >= 100.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from facadebench.adjust.io import run_adjustment
from facadebench.adjust.problem import Observations, Points, unwhiten
from facadebench.adjust.solver import SolverOptions, adjust
from facadebench.detect.observations import detect_folder
from facadebench.render.imageset import render_image_set
from facadebench.scenes.scene import load_scene
from facadebench.study.evaluate import evaluate, read_truth_image_points, read_truth_targets
from facadebench.study.paper import replicate_scene

OWN_SCENE = Path(__file__).resolve().parents[1] / "data" / "own_scene.toml"

#: Runs of the Monte-Carlo band (see the module docstring).
MC_RUNS = 200


def mean_nees(res, truth_xyz: np.ndarray) -> float:
    """Mean NEES of the check points of an adjustment result (a-posteriori, as evaluate)."""
    check = ~res.problem.points.is_control
    e = (res.xyz - truth_xyz)[check]
    C = res.point_cov[check] * res.sigma0**2
    return float(np.mean(np.einsum("ki,kij,kj->k", e, np.linalg.inv(C), e)))


def monte_carlo_nees(
    res, folder: Path, *, runs: int = MC_RUNS, seed: int = 0, options: SolverOptions | None = None
) -> np.ndarray:
    """(runs,) the check points' mean NEES of ``runs`` adjustments of ``res.problem`` with
    simulated noise of the stated σ (module docstring), against the truth of ``folder``."""
    pr = res.problem
    tp = read_truth_image_points(folder)
    names = pr.images.names
    obs = pr.observations
    true_px = np.array(
        [tp[(names[i], int(pr.points.ids[p]))][:2] for i, p in zip(obs.image, obs.point)], float
    )
    xyz = _truth_xyz(folder, pr.points.ids)
    has = np.isfinite(pr.points.observed)  # control coordinates: weighted (σ > 0) or fixed (σ = 0)
    sig_c = np.where(has, pr.points.sigma, 0.0)
    rng = np.random.default_rng(seed)
    out = []
    W = obs.whitening  # W^T W = the inverse covariance: W^-1 z has each observation's covariance
    for _ in range(runs):
        px = true_px + unwhiten(W, rng.standard_normal(true_px.shape))
        observed = np.where(has, xyz + sig_c * rng.standard_normal(xyz.shape), np.nan)
        p = pr.replace(
            observations=Observations(obs.image, obs.point, px, obs.sigma_px, obs.covariance_px2),
            points=Points(pr.points.ids, pr.points.xyz, observed, pr.points.sigma),
        )
        r = adjust(p, options or SolverOptions())
        assert r.ok, r.reason
        out.append(mean_nees(r, xyz))
    return np.array(out)


def _truth_xyz(folder: Path, ids) -> np.ndarray:
    tt = read_truth_targets(folder)
    t_index = {int(i): k for k, i in enumerate(tt.ids)}
    return tt.xyz_m[[t_index[int(i)] for i in ids]]


def check_real_statistics(
    folders: list[Path],
    *,
    control: str,
    ap: str,
    eccentricity: bool,
    label: str,
    options: SolverOptions | None = None,
) -> tuple[float, float, tuple[float, float]]:
    """Detect, adjust and evaluate each image set of ``folders`` (independent draws of one
    scene); assert the pooled σ0 (sqrt of the summed vᵀPv over the summed redundancy) in
    [0.9, 1.1] and the draws' average mean NEES within the 2.5-97.5 % band of the same
    average over the Monte-Carlo runs (each draw's own, module docstring); returns (σ0, NEES,
    band)."""
    vpv = red = 0.0
    nees, mc = [], []
    for k, folder in enumerate(folders):
        detect_folder(folder, progress=False)
        res = run_adjustment(
            folder, control=control, ap=ap, out=folder / "adj", eccentricity=eccentricity, options=options
        )
        assert res.ok, res.reason
        ev = evaluate(folder / "adj")
        n = mean_nees(res, _truth_xyz(folder, res.problem.points.ids))
        assert abs(n - ev.mean_nees) < 1e-6 * max(n, 1.0)  # the same figure as evaluate's
        print(
            f"{label} draw {k}: sigma0 {res.sigma0:.3f} (r = {res.redundancy_total}), mean NEES {n:.2f} "
            f"over {ev.n_check} check points, 3-D RMSE {1e3 * ev.rmse_3d_m:.3f} mm"
        )
        vpv += res.sigma0**2 * res.redundancy_total
        red += res.redundancy_total
        nees.append(n)
        mc.append(monte_carlo_nees(res, folder, seed=k, options=options))
    sigma0 = float(np.sqrt(vpv / red))
    m = float(np.mean(nees))
    lo, hi = np.percentile(np.mean(mc, axis=0), [2.5, 97.5])
    print(
        f"{label}: pooled sigma0 {sigma0:.3f} (r = {red:.0f}), mean NEES {m:.2f}, band [{lo:.2f}, {hi:.2f}]"
    )
    assert red >= 100, red
    assert 0.9 <= sigma0 <= 1.1, (label, sigma0)
    assert lo <= m <= hi, (label, m, (lo, hi))
    return sigma0, m, (float(lo), float(hi))


def _draws(scene, base: Path, *, n: int, spp: int, scale: float = 1.0, stations=None) -> list[Path]:
    """``n`` independent image sets of ``scene`` (replicates 200+, in no fit scene of the σ
    model), rendered at ``spp`` and ``scale``."""
    out = []
    for k in range(n):
        d = base / f"r{k}"
        render_image_set(
            replicate_scene(scene, 200 + k),
            d,
            spp=spp,
            resolution_scale=scale,
            stations=stations,
            progress=False,
        )
        out.append(d)
    return out


@pytest.mark.slow
# Failed (sigma0 1.15) until the sigma model carried the level noise (detect/sigma.py): the
# scene is darker than the presets (the image noise 1.6 % of the dots' contrast, 0.8 % on the
# presets), and the sensor noise of the white and black levels moves its small dots' centres
# (most along the major axis) without showing in the edge residual; measured 1.07 (r = 258)
# with it (docs/conventions.md, "Level noise").
def test_own_scene_metashape_self_calibration(tmp_path):
    # the scene of this project's design (another slope, camera, lens model, family and layout
    # than the presets): rendered at half size (dot radius 5-7 px), 16 spp, a metashape lens
    # self-calibrated with Metashape's default set (f, cx, cy, k1-k3, p1, p2) from its
    # calibrated prior of the same model (camera_nominal.json is a metashape camera); two
    # draws: r = 258
    folders = _draws(load_scene(str(OWN_SCENE)), tmp_path, n=2, spp=16, scale=0.5)
    check_real_statistics(folders, control="case1", ap="metashape", eccentricity=True, label="own scene")


@pytest.mark.slow
@pytest.mark.parametrize("spp", [16, 32])
def test_quick_preset_brown_self_calibration(tmp_path, spp):
    # the README's first run (quick at its 32 spp, --ap brown, case1) and the study's 16 spp,
    # with the eccentricity second pass; two draws: r = 116
    folders = _draws(load_scene("quick"), tmp_path, n=2, spp=spp)
    check_real_statistics(folders, control="case1", ap="brown", eccentricity=True, label=f"quick {spp} spp")


@pytest.mark.slow
def test_paper_pair_brown_self_calibration(tmp_path):
    # a reduced paper pair: ST3 and ST5 (20 deg convergence) at resolution scale 0.4 (dot
    # radius 3-6 px) and 16 spp, case1, --ap auto and points seen once dropped, as the
    # study; two draws
    folders = _draws(load_scene("paper"), tmp_path, n=2, spp=16, scale=0.4, stations=("ST3", "ST5"))
    check_real_statistics(
        folders,
        control="case1",
        ap="auto",
        eccentricity=True,
        label="paper pair",
        options=SolverOptions(weak="drop"),
    )
