"""How much of a distortion study's check-point error is the control survey's datum (issue 12).

For one truth of a finished ``facadebench study distortion`` folder, per fit: the check points'
mean NEES as the study reports it, and again after a similarity transform of the fit's points
onto the truth (``study.evaluate.evaluate_points(align=True)``: what is left is the network's
own error); then the datum the control survey realised: the similarity (7 parameters, small
angles) that takes the control points' true coordinates to their surveyed ones, with its
standard deviations from the survey's σ and its χ²(7) against them. When the check errors'
NEES falls to near 0 after the alignment and the survey's datum is a rare draw, the check
NEES above 3 is that draw, common to every check point, not a wrong covariance.

    .venv/bin/python benchmarks/distortion_check_datum.py /work/wt/cache12/paper_brown --truth brown
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import scipy.stats

from facadebench.formats.control_points import read_control_points
from facadebench.study.evaluate import evaluate_points, read_points_csv, read_truth_targets


def survey_datum(imageset: Path, control_ids: np.ndarray) -> dict:
    """The linearised similarity (translation m, rotation rad about x, y, z, scale) from the
    true to the surveyed coordinates of the control points ``control_ids``, about their
    centroid, its σ (the survey's σ, one per point) and its χ²(7) with the p-value."""
    truth = read_truth_targets(imageset)
    survey = read_control_points(imageset / "survey" / "control_points.csv")
    t_of = {int(i): k for k, i in enumerate(truth.ids)}
    s_of = {int(i): k for k, i in enumerate(survey.target_id)}
    ids = [int(i) for i in control_ids if int(i) in s_of]
    X = np.array([truth.xyz_m[t_of[i]] for i in ids])
    E = np.array([survey.xyz_m[s_of[i]] - truth.xyz_m[t_of[i]] for i in ids])
    sigma = float(np.median(survey.sigma_m[[s_of[i] for i in ids]]))
    Xc = X - X.mean(0)
    A = np.zeros((3 * len(ids), 7))
    for k, (x, y, z) in enumerate(Xc):
        A[3 * k : 3 * k + 3, :3] = np.eye(3)
        A[3 * k : 3 * k + 3, 3:6] = [[0, z, -y], [-z, 0, x], [y, -x, 0]]
        A[3 * k : 3 * k + 3, 6] = (x, y, z)
    N = A.T @ A
    p = np.linalg.solve(N, A.T @ E.ravel())
    cov = sigma**2 * np.linalg.inv(N)
    chi2 = float(p @ np.linalg.solve(cov, p))
    return {
        "n": len(ids),
        "sigma_m": sigma,
        "params": p,
        "sigma": np.sqrt(np.diag(cov)),
        "chi2": chi2,
        "p": float(scipy.stats.chi2.sf(chi2, 7)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="a distortion study's output folder")
    ap.add_argument("--truth", default="brown", help="the truth's folder name under truths/")
    a = ap.parse_args()
    base = a.study / "truths" / a.truth
    imageset = base / "imageset"
    truth = read_truth_targets(imageset)
    control = None
    print("| fit | check RMSE (mm) | mean NEES | after the similarity: RMSE (mm) | mean NEES |")
    print("|---|---|---|---|---|")
    for fit in sorted((base / "fits").iterdir()):
        path = fit / "adjustment" / "points.csv"
        if not path.is_file():
            continue
        est = read_points_csv(path)
        if control is None and est.roles is not None:
            control = est.ids[np.asarray(est.roles) == "control"]
        raw = evaluate_points(est, truth)
        aligned = evaluate_points(est, truth, align=True)
        print(
            f"| `{fit.name}` | {1e3 * raw.rmse_3d_m:.4f} | {raw.mean_nees:.2f} | "
            f"{1e3 * aligned.rmse_3d_m:.4f} | {aligned.mean_nees:.3f} |"
        )
    if control is None:
        return
    d = survey_datum(imageset, control)
    p, s = d["params"], d["sigma"]
    print(
        f"\nThe survey's datum ({d['n']} control points, σ {1e3 * d['sigma_m']:.2f} mm): translation "
        + ", ".join(f"{1e3 * v:+.4f} ± {1e3 * e:.4f}" for v, e in zip(p[:3], s[:3]))
        + " mm; rotation "
        + ", ".join(f"{1e6 * v:+.1f} ± {1e6 * e:.1f}" for v, e in zip(p[3:6], s[3:6]))
        + f" µrad; scale {1e6 * p[6]:+.2f} ± {1e6 * s[6]:.2f} ppm; χ²(7) {d['chi2']:.2f}, p {d['p']:.3f}"
    )


if __name__ == "__main__":
    main()
