"""``--ap auto``: self-calibration that removes the parameters the images cannot determine.

:func:`adjust_auto` starts from the problem's free camera parameters (for ``ap="auto"`` the
lens model's ``auto_groups``, :func:`adjust.problem.ap_sigma`) and repeats, one removal at a
time, re-adjusting after each:

1. a singular system: the parameters the singularity check names are fixed at their nominal
   values — each of them when each is undetermined on its own (a zero column, e.g. P3, P4
   while P1 = P2 = 0), else the one latest in its model's parameter order (the higher-order
   term, :func:`adjust.solver.parameters_to_drop`); a run that did not converge (or
   stalled): of the camera parameters correlated above ``correlation_limit`` with another
   unknown at its last estimates, the one latest in that order (when none is, the most
   correlated one);
2. a converged adjustment: while a pair of free or weighted camera parameters is correlated
   above ``correlation_limit``, the less significant of such a pair (the smallest |t|); then
   the least significant parameter that is *not significant* (``|t| < t_critical``,
   t = (estimate − nominal) / σ a-posteriori, Student t, two-sided α = 0.05 with the
   redundancy's degrees of freedom: the ``t_critical`` of
   :meth:`AdjustmentResult.camera_table`).  A removed parameter is fixed at its nominal
   value.

It ends when neither applies (or nothing is left to remove).  The adjustments of the loop run
without the staged fallback (a run that does not converge has a parameter removed instead),
and after a converged one the next starts from its orientations and points (the camera from
its nominal values, the a-priori values and the t-tests' reference).  Every removal is
recorded with its reason in ``result.ap_removals`` (``{"parameter", "camera", "reason"}``), in
``adjustment.json`` and in ``report.md``.  A failure that names no camera parameter (a datum
defect, divergence, a point not determined) ends the loop with that failure.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection

import numpy as np

from .problem import Problem
from .results import AdjustmentResult
from .solver import SolverOptions, adjust, parameters_to_drop

__all__ = ["adjust_auto", "CORRELATION_LIMIT"]

#: |correlation| above which the less significant parameter of a pair is removed
CORRELATION_LIMIT = 0.95


def _fix(problem: Problem, c: int, name: str) -> Problem:
    """``problem`` with parameter ``name`` of camera ``c`` fixed at its nominal value."""
    cams = list(problem.cameras)
    cam = cams[c]
    sig = np.array(cam.sigma, copy=True)
    sig[cam.param_names.index(name)] = 0.0
    cams[c] = dataclasses.replace(cam, sigma=sig)
    return problem.replace(cameras=tuple(cams))


def _weakest(
    res: AdjustmentResult, correlation_limit: float, cameras: Collection[int] | None = None
) -> tuple[int, str, str] | None:
    """The camera parameter to remove next from a converged result: ``(camera, name, reason)``,
    or None when every remaining one is significant and none is correlated above the limit.

    Correlation first: while a pair of camera parameters is correlated above the limit, the less
    significant of such a pair (the smallest |t| over the pairs) — in an over-parametrised set
    every σ is inflated and no t-test is meaningful; then the least significant parameter below
    its critical value."""
    correlated: dict[tuple[int, str], tuple[float, str]] = {}
    insignificant: dict[tuple[int, str], tuple[float, str]] = {}
    for c, cam in enumerate(res.problem.cameras):
        if cameras is not None and c not in cameras:
            continue
        rows = {r["name"]: r for r in res.camera_table(c) if r["treatment"] != "fixed"}
        t = {n: abs(r["t"]) if math.isfinite(r["t"]) else 0.0 for n, r in rows.items()}
        for n, r in rows.items():
            if t[n] < r["t_critical"]:
                insignificant[(c, n)] = (t[n], f"not significant: |t| = {t[n]:.2f} < {r['t_critical']:.2f}")
        R = res.camera_correlation(c)
        names = list(rows)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                r = R[cam.param_names.index(a), cam.param_names.index(b)]
                if np.isfinite(r) and abs(r) > correlation_limit:
                    weak, other = (a, b) if t[a] <= t[b] else (b, a)
                    if (c, weak) not in correlated:
                        correlated[(c, weak)] = (
                            t[weak],
                            f"correlated {r:+.3f} with {other} (|r| > {correlation_limit:g}), "
                            f"the less significant (|t| = {t[weak]:.2f} < {t[other]:.2f})",
                        )
    cands = correlated or insignificant
    if not cands:
        return None
    (c, n), (_, why) = min(cands.items(), key=lambda kv: kv[1][0])
    return c, n, why


def _correlated_in_failure(
    problem: Problem, cause: dict, correlation_limit: float, cameras: Collection[int] | None = None
) -> list:
    """A run that did not converge (or stalled): ``[(camera, name, reason)]`` for the camera
    parameter to remove — of those correlated above the limit with another unknown at the last
    estimates (``cause["correlated_camera"]``), the one latest in its model's parameter order
    (the higher-order term); when none is, the most correlated one; [] when the failure names
    no camera parameter."""
    if "stop_rule" not in cause:
        return []
    rows = [
        (e["camera"], e["param"], e["partner"], e["r"])
        for e in cause.get("correlated_camera", ())
        if e["param"] in problem.cameras[e["camera"]].param_names
        and (cameras is None or e["camera"] in cameras)
    ]
    if not rows:
        return []
    above = [row for row in rows if abs(row[3]) > correlation_limit]
    if above:
        c, n, b, r = max(above, key=lambda row: problem.cameras[row[0]].param_names.index(row[1]))
    else:
        c, n, b, r = rows[0]
    other = b.removeprefix(f"camera {problem.cameras[c].name!r} ")
    how = f"|r| > {correlation_limit:g}" if abs(r) > correlation_limit else "the most correlated"
    return [(c, n, f"correlated {r:+.4f} with {other} ({how}) where the adjustment did not converge")]


def _of(removal: dict, *, several: bool) -> str:
    """A removal's parameter, with its camera where there are several (``c_mm of camera 'X'``)."""
    return f"{removal['parameter']} of camera {removal['camera']!r}" if several else removal["parameter"]


def adjust_auto(
    problem: Problem,
    options: SolverOptions | None = None,
    *,
    correlation_limit: float = CORRELATION_LIMIT,
    max_removals: int = 64,
    cameras: Collection[int] | None = None,
) -> AdjustmentResult:
    """Adjust ``problem``, removing weak camera parameters one at a time (module docstring).

    ``cameras``: the indices (into ``problem.cameras``) of the cameras whose parameters are
    searched (``--ap BODY=auto`` for some bodies of several); the others keep their choice
    (a failure that names only their parameters ends the loop with it).  Default: every camera.
    Returns the last :class:`AdjustmentResult` with ``ap_removals`` (each removal in order:
    ``{"camera", "parameter", "reason"}``) and one warning per removal.
    """
    options = options if options is not None else SolverOptions()
    searched = set(range(len(problem.cameras)) if cameras is None else (int(c) for c in cameras))
    removals: list[dict] = []
    while True:
        res = adjust(problem, dataclasses.replace(options, staged_fallback=False))
        drop: list[tuple[int, str, str]] = []
        if not res.ok:
            cause = res.cause or {}
            drop += _correlated_in_failure(problem, cause, correlation_limit, searched)
            params = [(int(c), str(n)) for c, n in cause.get("singular", ()) if int(c) in searched]
            every = bool(cause.get("every"))
            for c, n in parameters_to_drop(params, problem.cameras, every=every):
                others = ", ".join(m for k, m in params if (k, m) != (c, n))
                why = (
                    "not determined by the observations (singular normal equations)"
                    if every or not others
                    else f"not separable from {others} (singular normal equations)"
                )
                drop.append((c, n, why))
        elif options.covariance:
            w = _weakest(res, correlation_limit, searched)
            if w is not None:
                drop.append(w)
                problem = res.warm_start(problem)
        if not drop or len(removals) >= max_removals:
            break
        for c, n, why in drop:
            removals.append({"camera": problem.cameras[c].name, "parameter": n, "reason": why})
            problem = _fix(problem, c, n)
    warnings = tuple(res.warnings) + tuple(
        f"ap auto: {_of(r, several=len(problem.cameras) > 1)} removed ({r['reason']})" for r in removals
    )
    return dataclasses.replace(res, ap_removals=tuple(removals), warnings=warnings)
