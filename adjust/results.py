"""The frozen result of a bundle adjustment: estimates, precision, statistical tests.

Covariances are *a-priori* cofactor matrices ``Q`` (σ0 = 1: the image and control σ are taken
as given); multiply by ``sigma0²`` for the a-posteriori covariance (``posterior=True`` in the
accessors).  The covariance of every point is its **marginal** 3 × 3 block of ``N⁻¹``,

    Q_pp,j = V_j⁻¹ + V_j⁻¹ W_jᵀ S⁻¹ W_j V_j⁻¹        (S = U − W V⁻¹ Wᵀ)

— not the conditional block ``V_j⁻¹`` that pycolmap's ``get_point_cov`` gives.  In a free
network ``N⁻¹`` is the top-left block of the inverse of the matrix bordered by the inner
constraints (the covariance in the inner datum).

Redundancy numbers ``r_i = 1 − (J Q Jᵀ)_ii`` (whitened) sum to the redundancy; Baarda's
w-test ``w_i = v_i / (σ_i √r_i)`` (σ0 = 1 a priori) flags an observation when ``|w| >
critical_w`` (3.29: α0 = 0.001 two-sided).  σ0² = vᵀPv / r with the two-sided χ² test of
``vᵀPv ~ χ²(r)``.  Residuals are reported in pixels along (col, row) as *projection minus
measurement* (``reprojection_px``, through the lens's exact inverse), and in the lens model's
own observation equation (``residual_px``, see facadebench.camera).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
import scipy.stats

from facadebench.scenes import frames

from . import kernels
from .linalg import inv_scaled
from .problem import unwhiten

if TYPE_CHECKING:  # the solver imports this module (lazily) to build its result
    from .problem import Problem
    from .solver import SolverOptions

__all__ = ["AdjustmentResult", "Chi2Test", "build_result", "failed_result", "CORRELATION_WARN"]

#: |correlation| above which a pair of camera parameters is warned about
CORRELATION_WARN = 0.95


def _ro(a):
    if a is None:
        return None
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Chi2Test:
    """Two-sided test of H0: σ0 = 1, i.e. ``vᵀPv ~ χ²(dof)``, at level ``alpha``."""

    statistic: float
    dof: int
    alpha: float
    lower: float
    upper: float
    p_value: float
    passed: bool

    @property
    def sigma0_interval(self) -> tuple[float, float]:
        """σ0 values that pass the test: ``sqrt(lower/dof), sqrt(upper/dof)``."""
        return math.sqrt(self.lower / self.dof), math.sqrt(self.upper / self.dof)


@dataclass(frozen=True)
class AdjustmentResult:
    """What :func:`adjust.solver.adjust` returns; immutable, arrays read-only.

    Indices follow the problem: ``eo`` (M, 6) per image (X0, Y0, Z0 m; ω, φ, κ rad), ``lenses``
    per camera, ``xyz`` (K, 3) per point (NaN for points and images that were not adjusted).
    Per active observation (``obs_index`` into ``problem.observations``): ``reprojection_px``
    (n, 2) projection − measurement (col, row) through the lens's exact inverse;
    ``residual_px`` (n, 2) the residual of the observation equation that was adjusted (the
    same as ``reprojection_px`` with ``residual="reprojection"``; the lens model's own
    residual with ``"correction"``); ``redundancy`` (n, 2) r_i; ``w`` (n, 2) Baarda's w
    along (col, row); ``flagged`` (n,) |w| > critical_w in either coordinate.  Covariances
    (``point_cov`` (K, 3, 3), ``eo_cov`` (M, 6, 6), ``camera_cov`` per camera (P, P),
    ``camera_eo_cov`` all camera-side unknowns) are a-priori cofactors (σ0 = 1).
    ``convergence_check``: the test of the solution (:func:`adjust.solver.convergence_check`:
    scaled gradient, Gauss–Newton step in σ, predicted decrease of vᵀPv); ``cause`` (a failed
    run that did not converge): the stop rule, that check, the damping history and the most
    correlated parameter pairs (:func:`adjust.solver.failure_cause`); ``ap_removals``
    (``--ap auto``, :mod:`adjust.selfcal`): each parameter removed, in order, with its reason.
    """

    ok: bool
    reason: str | None
    problem: Any
    warnings: tuple[str, ...] = ()
    elapsed_s: float = 0.0
    iterations: int = 0
    convergence: str | None = None
    history: tuple = ()
    eo: np.ndarray | None = None
    lenses: tuple = ()
    xyz: np.ndarray | None = None
    point_cov: np.ndarray | None = None
    eo_cov: np.ndarray | None = None
    camera_cov: tuple = ()
    camera_eo_cov: np.ndarray | None = None
    n_equations: int = 0
    n_unknowns: int = 0
    n_constraints: int = 0
    redundancy_total: int = 0
    sigma0: float = math.nan
    chi2: Chi2Test | None = None
    obs_index: np.ndarray | None = None
    residual_px: np.ndarray | None = None
    reprojection_px: np.ndarray | None = None
    redundancy: np.ndarray | None = None
    w: np.ndarray | None = None
    flagged: np.ndarray | None = None
    critical_w: float = 3.29
    prior_redundancy: np.ndarray | None = None
    removed: tuple[int, ...] = ()
    adjusted_points: np.ndarray | None = None
    adjusted_images: np.ndarray | None = None
    convergence_check: dict | None = None
    cause: dict | None = None
    ap_removals: tuple[dict, ...] = ()

    # ---- convenience -------------------------------------------------------------------------

    def _require_ok(self):
        if not self.ok:
            raise ValueError(f"the adjustment failed: {self.reason}")

    def point_sigma(self, posterior: bool = True) -> np.ndarray:
        """(K, 3) σ of X, Y, Z (m); a-posteriori (× σ0) by default."""
        self._require_ok()
        s = np.sqrt(np.einsum("kii->ki", self.point_cov))
        return s * (self.sigma0 if posterior and np.isfinite(self.sigma0) else 1.0)

    def point_sp(self, posterior: bool = True) -> np.ndarray:
        """(K,) Sp = sqrt(Sx² + Sy² + Sz²) (m)."""
        s = self.point_sigma(posterior)
        return np.sqrt((s * s).sum(axis=1))

    def camera_sigma(self, c: int = 0, posterior: bool = True) -> np.ndarray:
        """(P,) σ of camera ``c``'s parameters (0 for fixed ones)."""
        self._require_ok()
        s = np.sqrt(np.clip(np.diag(self.camera_cov[c]), 0, None))
        return s * (self.sigma0 if posterior and np.isfinite(self.sigma0) else 1.0)

    def camera_correlation(self, c: int = 0) -> np.ndarray:
        """(P, P) correlation matrix of camera ``c``'s parameters (NaN for fixed ones)."""
        self._require_ok()
        Q = self.camera_cov[c]
        d = np.sqrt(np.diag(Q))
        with np.errstate(invalid="ignore", divide="ignore"):
            return Q / d[:, None] / d[None, :]

    def camera_table(self, c: int = 0) -> list[dict]:
        """Per parameter of camera ``c``: name, treatment, nominal, estimate, σ (a-posteriori),
        t = (estimate − nominal)/σ with its Student-t critical value and significance."""
        self._require_ok()
        cam = self.problem.cameras[c]
        est = self.lenses[c].to_vector()
        nom = cam.lens.to_vector()
        sig = self.camera_sigma(c)
        dof = max(self.redundancy_total, 1)
        tcrit = float(scipy.stats.t.ppf(1 - 0.05 / 2, dof))
        rows = []
        for k, name in enumerate(cam.param_names):
            treat = cam.treatment[k]
            row = {"name": name, "treatment": treat, "nominal": float(nom[k]), "estimate": float(est[k])}
            if treat != "fixed":
                t = (est[k] - nom[k]) / sig[k] if sig[k] > 0 else math.nan
                row.update(
                    sigma=float(sig[k]), t=float(t), t_critical=tcrit, significant=bool(abs(t) > tcrit)
                )
            rows.append(row)
        return rows

    def high_correlations(self, threshold: float = CORRELATION_WARN) -> list[tuple[str, str, float]]:
        """Pairs of camera parameters with |corr| > threshold: (name a, name b, corr)."""
        out = []
        for c, cam in enumerate(self.problem.cameras):
            R = self.camera_correlation(c)
            P = len(cam.param_names)
            for a in range(P):
                for b in range(a + 1, P):
                    if np.isfinite(R[a, b]) and abs(R[a, b]) > threshold:
                        pre = f"{cam.name}." if len(self.problem.cameras) > 1 else ""
                        out.append((pre + cam.param_names[a], pre + cam.param_names[b], float(R[a, b])))
        return out

    def worst_blunder(self) -> int | None:
        """Index (into problem.observations) of the flagged observation with the largest |w|."""
        if self.w is None or not np.any(self.flagged):
            return None
        a = np.nanmax(np.abs(self.w), axis=1)
        a = np.where(self.flagged, a, -np.inf)
        return int(self.obs_index[int(np.argmax(a))])

    def warm_start(self, problem: Problem | None = None) -> Problem:
        """``problem`` (default: this result's own) with this result's exterior orientations and
        object points as initial values, where they are finite; orientations the problem fixes
        (σ 0) keep their values.  The cameras keep theirs: they are the a-priori values and the
        t-tests' reference.  A new problem; nothing is changed in place."""
        pr = self.problem if problem is None else problem
        im, pts = pr.images, pr.points
        eo_ok = np.all(np.isfinite(self.eo), axis=1) & np.all(im.eo_sigma != 0, axis=1)
        xyz_ok = np.all(np.isfinite(self.xyz), axis=1)
        return pr.replace(
            images=dataclasses.replace(
                im,
                X0=np.where(eo_ok[:, None], self.eo[:, :3], im.X0),
                opk=np.where(eo_ok[:, None], self.eo[:, 3:], im.opk),
            ),
            points=dataclasses.replace(pts, xyz=np.where(xyz_ok[:, None], self.xyz, pts.xyz)),
        )

    def removed_observations(self) -> list[dict]:
        """The observations removed as blunders, in removal order: image, target, pixel."""
        o, pr = self.problem.observations, self.problem
        return [
            {
                "image": pr.images.names[int(o.image[i])],
                "target_id": int(pr.points.ids[int(o.point[i])]),
                "col_px": float(o.pixel[i, 0]),
                "row_px": float(o.pixel[i, 1]),
            }
            for i in self.removed
        ]

    def summary(self) -> dict[str, Any]:
        """A JSON-ready summary (no per-point or per-observation arrays)."""
        d: dict[str, Any] = {
            "ok": self.ok,
            "reason": self.reason,
            "warnings": list(self.warnings),
            "elapsed_s": self.elapsed_s,
        }
        if self.ap_removals:
            d["ap_removals"] = [dict(r) for r in self.ap_removals]
        if not self.ok:
            if self.cause is not None:
                d["cause"] = self.cause
            return d
        d.update(
            iterations=self.iterations,
            convergence=self.convergence,
            convergence_check=self.convergence_check,
            datum=self.problem.datum,
            n_images=int(np.sum(self.adjusted_images)),
            n_points=int(np.sum(self.adjusted_points)),
            n_observations=int(len(self.obs_index)),
            n_equations=self.n_equations,
            n_unknowns=self.n_unknowns,
            n_constraints=self.n_constraints,
            redundancy=self.redundancy_total,
            sigma0=self.sigma0,
            chi2_test={
                "statistic": self.chi2.statistic,
                "dof": self.chi2.dof,
                "alpha": self.chi2.alpha,
                "lower": self.chi2.lower,
                "upper": self.chi2.upper,
                "p_value": self.chi2.p_value,
                "passed": self.chi2.passed,
            }
            if self.chi2
            else None,
            n_flagged=int(np.sum(self.flagged)) if self.flagged is not None else 0,
            critical_w=self.critical_w,
            removed_observations=self.removed_observations(),
            high_correlations=[{"a": a, "b": b, "corr": r} for a, b, r in self.high_correlations()]
            if self.camera_cov
            else [],
        )
        return d


def failed_result(
    problem: Problem,
    reason: str,
    warnings: Iterable[str],
    elapsed: float,
    history: Sequence[dict[str, Any]] = (),
    cause: dict[str, Any] | None = None,
) -> AdjustmentResult:
    """A failed adjustment: ``ok == False`` with its ``reason`` (and ``cause``, when it did not
    converge)."""
    return AdjustmentResult(
        cause=cause,
        ok=False,
        reason=reason,
        problem=problem,
        warnings=tuple(warnings),
        elapsed_s=elapsed,
        history=tuple(history),
        iterations=sum(1 for h in history if "rel_decrease" in h),
    )


# --------------------------------------------------------------------------------------------


def _covariances(model, sys):
    """Camera-side cofactor Qcc (nc, nc), marginal point cofactors (K, 3, 3), and per-observation
    hat-matrix diagonals (n, 2) (whitened; in the order of model.img).

    With ``B = W`` (control datum) or ``B = [W; Gᵀ]`` (free network, bordered), ``S_A`` the
    reduced (bordered) matrix and ``Qa = S_A⁻¹``: ``Q_pp,j = V_j⁻¹ + (B V⁻¹)_jᵀ Qa (B V⁻¹)_j``,
    ``Q_cp = −(Qa B V⁻¹)[:nc]``; the point terms per point (:func:`adjust.kernels.point_covariances`).
    """
    nc = model.nc
    S, _, Vinv, WVG, GVG = model.reduced(sys, 0.0)
    if model.G is None:
        if nc:
            L, info = scipy.linalg.lapack.dpotrf(S, lower=1)
            if info == 0:  # the inverse from the Cholesky factor (LAPACK potri: lower triangle)
                Qa, info = scipy.linalg.lapack.dpotri(L, lower=1)
            if info != 0:
                raise np.linalg.LinAlgError(
                    f"reduced normal equations not positive definite (LAPACK info {info})"
                )
            Qa = np.tril(Qa) + np.tril(Qa, -1).T
        else:
            Qa = np.zeros((0, 0))
    else:
        SA = np.block([[S, -WVG], [-WVG.T, -GVG]])
        Qa = inv_scaled(SA)
    Qa = 0.5 * (Qa + Qa.T)
    Qcc = Qa[:nc, :nc]
    fixed = ~model.pt_free
    n_obs = len(model.img)
    hat = np.zeros((n_obs, 2))
    g = np.maximum(model.gidx, 0)
    Jc, JX = sys.Jc, sys.JX
    # camera-side part of the hat diagonal: Jc Qcc Jcᵀ (zero columns where gidx = −1)
    if nc and n_obs:
        # observations are sorted by image: the observations of one image share their columns
        img = model.img
        starts = np.flatnonzero(np.r_[True, img[1:] != img[:-1]])
        ends = np.r_[starts[1:], n_obs]
        q = Jc.shape[2]
        for a, b in zip(starts, ends):
            gg = g[a]
            A = Jc[a:b].reshape(-1, q)
            hat[a:b] = np.einsum("ij,ij->i", A @ Qcc[np.ix_(gg, gg)], A).reshape(-1, 2)
    # the point terms (compiled, per point in the rows it touches): Q_pp and the hat diagonal's
    # JX Q_pp JXᵀ + 2 Jc Q_cp JXᵀ
    Qpp, hat_p = kernels.point_covariances(
        sys.Wb, model.gidx, model.pt_ptr, model.pt_obs, Vinv, model.ext, np.ascontiguousarray(Qa), Jc, JX, nc
    )
    Qpp = np.where(fixed[:, :, None] | fixed[:, None, :], 0.0, Qpp)
    hat += hat_p
    return Qcc, Qpp, hat


def build_result(
    problem: Problem,
    model: Any,
    state: Any,
    sys: Any,
    options: SolverOptions,
    *,
    history: Sequence[dict[str, Any]],
    convergence: str | None,
    warnings: Iterable[str],
    removed: Iterable[int],
    elapsed: float,
    check: dict[str, Any] | None = None,
) -> AdjustmentResult:
    """Statistics and covariances at the converged state (``sys`` linearised there).

    ``model``, ``state``, ``sys``: the solver's own (private) model, state and linear system at
    that state (:mod:`adjust.solver`); ``removed``: indices of the observations removed as
    blunders; ``elapsed`` s."""
    M = model.M
    warnings = list(warnings)
    lenses = tuple(model.lenses(state))
    n_obs = len(model.img)
    n_eq = 2 * n_obs + len(model.pri_idx) + int(model.ctrl_w.sum())
    n_unk = model.nc + int(model.pt_free.sum())
    red = n_eq - n_unk + model.n_constraints
    vtpv = 2.0 * sys.cost
    if red > 0:
        sigma0 = math.sqrt(vtpv / red)
        lo = float(scipy.stats.chi2.ppf(options.alpha / 2, red))
        hi = float(scipy.stats.chi2.ppf(1 - options.alpha / 2, red))
        cdf = float(scipy.stats.chi2.cdf(vtpv, red))
        chi2 = Chi2Test(
            statistic=vtpv,
            dof=red,
            alpha=options.alpha,
            lower=lo,
            upper=hi,
            p_value=min(1.0, 2 * min(cdf, 1 - cdf)),
            passed=bool(lo <= vtpv <= hi),
        )
        if not chi2.passed:
            warnings.append(
                f"χ² test failed: σ0 = {sigma0:.3f}, outside [{chi2.sigma0_interval[0]:.3f}, "
                f"{chi2.sigma0_interval[1]:.3f}] at α = {options.alpha:g} (a-priori σ "
                "wrong, blunders or model errors)"
            )
    else:
        sigma0, chi2 = math.nan, None
        warnings.append(f"redundancy {red}: σ0 and the χ² test are undefined")

    eo = np.where(model.img_keep[:, None], state.eo, np.nan)
    xyz = np.where(model.pt_keep[:, None], state.X, np.nan)

    # residuals in pixels
    r_model = unwhiten(model.W, sys.r)
    reproj = np.full((n_obs, 2), np.nan)
    sign = np.ones((n_obs, 2))
    R = frames.rotation_from_opk(state.eo[:, 3], state.eo[:, 4], state.eo[:, 5])
    for c, sel, _ in model.groups:
        img, pt = model.img[sel], model.pt[sel]
        p_cam = np.einsum("nji,nj->ni", R[img], state.X[pt] - state.eo[img, :3])
        reproj[sel] = (
            lenses[c].project(p_cam, sensor=problem.cameras[c].sensor, on_failure="nan") - model.pixel[sel]
        )
        if model.residual_kind == "correction":
            # the model's residual components as (col, row) "projection − measurement"
            sign[sel] = np.asarray(lenses[c].residual_colrow_sign, dtype=np.float64)

    extra: dict[str, Any] = {}
    if options.covariance:
        Qcc, Qpp, hat = _covariances(model, sys)
        rnum = 1.0 - hat
        with np.errstate(invalid="ignore", divide="ignore"):
            wtest = sign * sys.r / np.sqrt(np.where(rnum > 1e-12, rnum, np.nan))
        flagged = np.nanmax(np.abs(np.nan_to_num(wtest, nan=0.0)), axis=1) > options.critical_w
        # prior pseudo-observations' redundancy numbers
        pri_r = np.concatenate(
            [
                1.0 - np.diag(Qcc)[model.pri_idx] / model.pri_sig**2 if len(model.pri_idx) else np.zeros(0),
                (1.0 - np.einsum("kii->ki", Qpp) / np.where(model.ctrl_w, model.ctrl_sig, 1.0) ** 2)[
                    model.ctrl_w
                ],
            ]
        )
        # per image / camera covariance blocks
        eo_cov = np.full((M, 6, 6), np.nan)
        for m in range(M):
            if not model.img_keep[m]:
                continue
            idx = model.eo_index[m]
            f = idx >= 0
            blk = np.zeros((6, 6))
            blk[np.ix_(f, f)] = Qcc[np.ix_(idx[f], idx[f])]
            eo_cov[m] = blk
        cam_cov = []
        for c in range(len(problem.cameras)):
            idx = model.cam_index[c]
            f = idx >= 0
            P = len(idx)
            blk = np.zeros((P, P))
            blk[np.ix_(f, f)] = Qcc[np.ix_(idx[f], idx[f])]
            cam_cov.append(_ro(blk))
        point_cov = np.where(model.pt_keep[:, None, None], Qpp, np.nan)
        extra = dict(
            point_cov=_ro(point_cov),
            eo_cov=_ro(eo_cov),
            camera_cov=tuple(cam_cov),
            camera_eo_cov=_ro(Qcc),
            redundancy=_ro(rnum),
            w=_ro(wtest),
            flagged=_ro(flagged),
            prior_redundancy=_ro(pri_r),
        )
        n_flag = int(flagged.sum())
        if n_flag:
            warnings.append(f"{n_flag} observation(s) flagged by the w-test (|w| > {options.critical_w:g})")
    res = AdjustmentResult(
        ok=True,
        reason=None,
        problem=problem,
        warnings=tuple(warnings),
        elapsed_s=elapsed,
        iterations=sum(1 for h in history if "rel_decrease" in h),
        convergence=convergence,
        convergence_check=check,
        history=tuple(history),
        eo=_ro(eo),
        lenses=lenses,
        xyz=_ro(xyz),
        n_equations=n_eq,
        n_unknowns=n_unk,
        n_constraints=model.n_constraints,
        redundancy_total=red,
        sigma0=sigma0,
        chi2=chi2,
        obs_index=_ro(model.obs_index),
        residual_px=_ro(r_model),
        reprojection_px=_ro(reproj),
        critical_w=options.critical_w,
        removed=tuple(removed),
        adjusted_points=_ro(model.pt_keep),
        adjusted_images=_ro(model.img_keep),
        **extra,
    )
    if options.covariance:
        hc = res.high_correlations()
        if hc:
            res = _with_warnings(res, [f"high correlation {a} / {b}: {r:+.3f}" for a, b, r in hc])
    return res


def _with_warnings(res, more):
    import dataclasses

    return dataclasses.replace(res, warnings=tuple(res.warnings) + tuple(more))
