"""Levenberg–Marquardt / Gauss–Newton bundle adjustment with the Schur complement over points.

Model (docs/conventions.md, the paper's section 2): every image observation gives two
equations, whitened by the observation's ``W`` (``Wᵀ W = Σ⁻¹`` of its 2×2 covariance, upper
triangular; ``I / sigma_px`` without one, :attr:`Observations.whitening`).  By default (``residual="reprojection"``) they are the
reprojection error, projection through the full lens model minus measurement in px along
(col, row), with the Jacobians of the lens's ``reprojection_jacobians``: for a correction model
(``reprojection_is_iterative``, e.g. ``brown``) the projection is the lens's Newton inverse and
its Jacobian follows from the implicit function theorem, ``∂q/∂θ = −(∂f/∂q)⁻¹ ∂f/∂θ`` with
``f`` the model's residual (brown: the paper's eq. 2.3), inside the lens model
(:meth:`facadebench.camera.LensModel.reprojection_jacobians`).  With ``residual="correction"`` the equations are
the lens model's own :meth:`residual` (brown: eq. 2.3, the correction at the measured point
minus the ideal projection).  The two differ in their noise: eq. 2.3 carries the pixel noise
times ``I + ∂Δ/∂x̄`` (up to ~20 % more in the corners of the quick preset), so weighting it
with ``sigma_px`` biases σ0 (+4 % on the quick preset, 8 standard errors in 1000 Monte Carlo
runs) and the weights; the reprojection error carries exactly the pixel noise.  When the
initial values put points where the Newton inverse fails, the adjustment iterates on eq. 2.3
first (closed form, always defined) and finishes on the reprojection error.  Weighted observations of control
coordinates, of the exterior orientation and of the interior orientation add one equation
``(value − observed) / σ`` each (eqs. 2.4–2.6).  The unknowns are the exterior orientation of
each image ``(X0, Y0, Z0, ω, φ, κ)``, the free / weighted parameters of each camera and the
object points.  Analytic Jacobians come from :func:`facadebench.camera.observation_jacobians`.

Normal equations, whitened (``N = JᵀJ``, ``g = Jᵀr``), split into the camera side ``c``
(exterior orientations and camera parameters, dense) and the points ``p`` (3 × 3 blocks):

    [U  W] [Δc]   [−g_c]         S = U − W V⁻¹ Wᵀ           (reduced camera system)
    [Wᵀ V] [Δp] = [−g_p]         S Δc = −g_c + W V⁻¹ g_p,  Δp = V⁻¹ (−g_p − Wᵀ Δc)

Free network: the inner constraints ``Gᵀ (X − X_initial) = 0`` (G: 3K × 7, translation,
rotation, scale at the initial coordinates of the inner points) border the system; the Lagrange
multipliers join the camera side, so the same elimination holds with ``B = [W; Gᵀ]`` and the
bordered reduced matrix ``S_A = [[U, 0], [0, 0]] − B V⁻¹ Bᵀ`` (symmetric indefinite).

Levenberg–Marquardt damping multiplies the diagonal by ``1 + λ`` (Marquardt's scaling);
``method="gn"`` is undamped Gauss–Newton.  A trial step is linearised at once (most steps are
accepted, and the residuals come with the Jacobians); it is accepted when its cost does not
exceed the current one by more than the cost's rounding noise (``16 ε`` per pixel coordinate,
added in quadrature: near the minimum the cost cannot resolve the remaining decrease, and
rejecting such steps only raises λ).  Iterations stop when the next (barely damped) update is
below ``xtol`` times the unknown's σ (the step is then not applied: the estimates are within
``xtol`` σ of the minimum, and the state and its linearisation agree), when after an accepted
step the relative decrease of the cost is below ``ftol`` or that step was below ``xtol`` σ
(points: the conditional σ ``1/sqrt(N_kk)``, a lower bound of the marginal one, so the test is
conservative; camera side: the marginal σ from the reduced system's Cholesky factor), or fail
at ``max_iterations``.

Vectorised numpy plus compiled point loops (:mod:`adjust.kernels`, Numba): the lens models and
the collinearity chain rule run vectorised per camera; whitening, the point blocks ``V``, the
blocks of ``W``, the Schur complement, the back-substitution and the marginal point
covariances run per observation and per point in compiled loops, each point's blocks formed in
the camera-side rows it touches only; the camera block ``U`` is a BLAS Gram matrix per image.

Expected failures are results with a reason (:class:`adjust.results.AdjustmentResult`,
``ok == False``), never exceptions: a datum defect named by cause, a point seen by one image,
an image with too few points, singular normal equations (naming the undetermined parameters),
divergence, no convergence.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg

from facadebench.camera import observation_jacobians_from_rotation
from facadebench.scenes import frames

from . import kernels
from .linalg import solve_scaled
from .problem import Camera, Problem, whiten

if TYPE_CHECKING:  # the results module is imported when a result is built
    from .results import AdjustmentResult

__all__ = ["SolverOptions", "adjust", "check_problem"]

EO_NAMES = ("X0_m", "Y0_m", "Z0_m", "omega", "phi", "kappa")


@dataclass(frozen=True)
class SolverOptions:
    """Options of :func:`adjust`.

    ``method``: ``"lm"`` (Levenberg–Marquardt) or ``"gn"`` (Gauss–Newton, no damping; a rise
    of the cost is reported as divergence).  ``residual``: the image observation equation,
    ``"reprojection"`` (default: projection through the full lens model minus measurement,
    px along (col, row), whose noise is exactly the pixel noise) or ``"correction"`` (the
    lens model's own :meth:`residual`; for ``brown`` the paper's eq. 2.3, the correction at the
    measured point minus the ideal projection, whose noise is the pixel noise times
    ``I + ∂Δ/∂x̄`` — up to 20 % larger in the corners of a strongly distorted image, which
    biases σ0 and the weights; for ``opencv`` both are the same).  ``ftol``: relative decrease
    of the cost; ``xtol``: largest update relative to σ (see the module docstring);
    ``lambda_min``: damping below it is taken as none (a Gauss–Newton step).
    ``max_iterations``: cap per phase (reaching it is a failure).  ``min_points_per_image``: fewer is a failure.  ``weak``: ``"fail"``
    (default: a point seen by one image or an image with too few points fails the
    adjustment) or ``"drop"`` (they are removed, repeatedly, with a warning each).
    ``staged_fallback``: when an adjustment with free camera parameters does not converge in
    ``max_iterations``, adjust again with them fixed first, then free from there (with a
    warning).  ``critical_w``: Baarda's critical value of the w-test (3.29: α0 = 0.001 two-sided);
    ``remove_blunders``: remove the observation with the largest |w| above it and re-run, at
    most ``max_blunder_removals`` times.  ``alpha``: level of the two-sided χ² test of σ0.
    ``progress``: called as ``progress(iteration, cost, lam)`` after each accepted step.
    ``gtol``, ``check_step_sigma``, ``check_decrease``: the convergence check at the solution
    (:func:`convergence_check`): whatever stop rule fired, a run counts as converged only when
    the scaled gradient ``max |g_i| / sqrt(N_ii)`` is below ``gtol``, the undamped
    Gauss–Newton step from the solution is below ``check_step_sigma`` σ and the decrease of
    vᵀPv that step predicts is below ``check_decrease``; otherwise it is a failure with its
    cause (the stop rule, the damping history, the most correlated parameters).
    """

    method: str = "lm"
    residual: str = "reprojection"
    max_iterations: int = 50
    ftol: float = 1e-14
    xtol: float = 1e-6
    lambda_initial: float = 1e-5
    lambda_max: float = 1e12
    lambda_min: float = 1e-9
    min_points_per_image: int = 4
    weak: str = "fail"
    covariance: bool = True
    critical_w: float = 3.29
    staged_fallback: bool = True
    remove_blunders: bool = False
    max_blunder_removals: int = 10
    alpha: float = 0.05
    gtol: float = 1e-3
    check_step_sigma: float = 1e-2
    check_decrease: float = 1e-3
    progress: Callable | None = field(default=None, compare=False)

    def __post_init__(self):
        if self.method not in ("lm", "gn"):
            raise ValueError(f"SolverOptions.method: 'lm' or 'gn', got {self.method!r}")
        if self.residual not in ("reprojection", "correction"):
            raise ValueError(f"SolverOptions.residual: 'reprojection' or 'correction', got {self.residual!r}")
        if self.weak not in ("fail", "drop"):
            raise ValueError(f"SolverOptions.weak: 'fail' or 'drop', got {self.weak!r}")
        if self.max_iterations < 1:
            raise ValueError("SolverOptions.max_iterations must be >= 1")


class AdjustmentFailure(Exception):
    """Internal: an expected failure; becomes a result with this reason (and, for a run that
    did not converge, its ``cause``: :func:`failure_cause`)."""

    def __init__(self, message: str, cause: dict | None = None):
        super().__init__(message)
        self.cause = cause


class _NoConvergence(AdjustmentFailure):
    """Internal: ``max_iterations`` reached."""


class _Stalled(AdjustmentFailure):
    """Internal: a stop rule fired where the cost could still fall (the check at the solution)."""


# --------------------------------------------------------------------------------------------
# layout of the unknowns
# --------------------------------------------------------------------------------------------


class _Model:
    """What stays fixed during one adjustment: active observations, unknown layout, priors."""

    def __init__(
        self,
        problem: Problem,
        obs_keep: np.ndarray,
        img_keep: np.ndarray,
        pt_keep: np.ndarray,
        residual: str = "reprojection",
    ):
        self.problem = problem
        self.residual_kind = residual
        pr = problem
        self.free_network = pr.datum == "free"
        self.obs_index = np.flatnonzero(obs_keep)  # active observations, in problem order
        o = pr.observations
        img = o.image[self.obs_index]
        order = np.argsort(img, kind="stable")
        self.obs_index = self.obs_index[order]  # sorted by image
        self.img = o.image[self.obs_index]
        self.pt = o.point[self.obs_index]
        self.pixel = o.pixel[self.obs_index]
        # per observation its whitening W (Wᵀ W = Σ⁻¹, upper triangular; I / σ isotropic); a
        # "correction" residual with signs S per (col, row) is whitened by S W S
        self.W = np.ascontiguousarray(o.whitening[self.obs_index])
        self.img_keep = img_keep
        self.pt_keep = pt_keep
        M, K = len(pr.images), len(pr.points)
        self.M, self.K = M, K

        # exterior orientation unknowns
        eo_sig = pr.images.eo_sigma
        if self.free_network:  # EO observations are not used in a free network; fixed stays fixed
            eo_sig = np.where(eo_sig == 0, 0.0, np.inf)
        eo_free = (eo_sig != 0) & img_keep[:, None]
        self.eo_index = np.full((M, 6), -1, dtype=np.int64)
        n = int(eo_free.sum())
        self.eo_index[eo_free] = np.arange(n)
        nc = n
        # camera unknowns
        self.cam_index = []
        for cam in pr.cameras:
            free = cam.sigma != 0
            idx = np.full(len(free), -1, dtype=np.int64)
            idx[free] = nc + np.arange(int(free.sum()))
            nc += int(free.sum())
            self.cam_index.append(idx)
        self.nc = nc
        # names of the camera-side unknowns (for messages)
        names = [""] * nc
        for m in range(M):
            for k in range(6):
                if self.eo_index[m, k] >= 0:
                    names[self.eo_index[m, k]] = f"image {pr.images.names[m]!r} {EO_NAMES[k]}"
        for c, cam in enumerate(pr.cameras):
            for k, n_ in enumerate(cam.param_names):
                if self.cam_index[c][k] >= 0:
                    names[self.cam_index[c][k]] = f"camera {cam.name!r} {n_}"
        self.c_names = names

        # priors on the camera side: (global index, observed value, σ, is_angle)
        pri_idx, pri_val, pri_sig, pri_ang = [], [], [], []
        if not self.free_network:
            weighted = np.isfinite(eo_sig) & (eo_sig > 0) & img_keep[:, None]
            for m, k in zip(*np.nonzero(weighted)):
                pri_idx.append(self.eo_index[m, k])
                pri_val.append(pr.images.eo_observed[m, k])
                pri_sig.append(eo_sig[m, k])
                pri_ang.append(k >= 3)
        for c, cam in enumerate(pr.cameras):
            v0 = cam.lens.to_vector()
            for k in np.flatnonzero(np.isfinite(cam.sigma) & (cam.sigma > 0)):
                pri_idx.append(self.cam_index[c][k])
                pri_val.append(v0[k])
                pri_sig.append(cam.sigma[k])
                pri_ang.append(False)
        self.pri_idx = np.array(pri_idx, dtype=np.int64)
        self.pri_val = np.array(pri_val, dtype=float)
        self.pri_sig = np.array(pri_sig, dtype=float)
        self.pri_ang = np.array(pri_ang, dtype=bool)

        # points: free axes, control priors
        psig = pr.points.sigma
        if self.free_network:
            psig = np.full((K, 3), np.inf)
        self.pt_free = (psig != 0) & pt_keep[:, None]
        self.ctrl_w = np.isfinite(psig) & (psig > 0) & pt_keep[:, None]  # weighted control axes
        self.ctrl_obs = np.where(self.ctrl_w, pr.points.observed, 0.0)
        self.ctrl_sig = np.where(self.ctrl_w, psig, np.inf)

        # observations per camera (contiguous runs are not needed; index arrays into active obs)
        cam_of_obs = pr.images.camera[self.img]
        self.groups = []
        for c in range(len(pr.cameras)):
            sel = np.flatnonzero(cam_of_obs == c)
            if len(sel) == 0:
                continue
            gidx = np.concatenate(
                [
                    self.eo_index[self.img[sel]],
                    np.broadcast_to(self.cam_index[c], (len(sel), len(self.cam_index[c]))),
                ],
                axis=1,
            )
            self.groups.append((c, sel, gidx))
            if residual == "correction":
                sgn = np.asarray(pr.cameras[c].lens.residual_colrow_sign, dtype=np.float64)
                self.W[sel] *= sgn[None, :, None] * sgn[None, None, :]

        # global per-observation camera-side column indices (padded to the widest camera)
        self.q = 6 + max(len(ci) for ci in self.cam_index)
        self.gidx = np.full((len(self.img), self.q), -1, dtype=np.int64)
        for _cam, sel, gidx in self.groups:
            self.gidx[sel, : gidx.shape[1]] = gidx
        # the observations grouped by point (CSR), for the compiled point loops
        self.pt_ptr, self.pt_obs = kernels.point_csr(self.pt, K)

        # inner constraints (free network)
        self.G = None
        if self.free_network:
            mask = pr.inner_points if pr.inner_points is not None else np.ones(K, bool)
            mask = mask & pt_keep
            self.G = _inner_constraints(pr.points.xyz, mask)
        self.n_constraints = 0 if self.G is None else self.G.shape[1]
        # the extra rows of B = [W; Gᵀ] per point (K, 7, 3); none for a control datum
        self.ext = (
            np.zeros((K, 0, 3))
            if self.G is None
            else np.ascontiguousarray(self.G.reshape(K, 3, -1).transpose(0, 2, 1))
        )

    # -- state ---------------------------------------------------------------------------------

    def initial_state(self):
        pr = self.problem
        return _State(
            eo=pr.images.eo.copy(), cam=[c.lens.to_vector() for c in pr.cameras], X=pr.points.xyz.copy()
        )

    def lenses(self, state):
        out = []
        for c, cam in enumerate(self.problem.cameras):
            out.append(type(cam.lens).from_vector(state.cam[c]))
        return out

    def apply(self, state, dc, dp):
        eo = state.eo.copy()
        m = self.eo_index >= 0
        eo[m] += dc[self.eo_index[m]]
        cam = []
        for c, v in enumerate(state.cam):
            v = v.copy()
            idx = self.cam_index[c]
            f = idx >= 0
            v[f] += dc[idx[f]]
            cam.append(v)
        X = state.X + np.where(self.pt_free, dp, 0.0)
        return _State(eo=eo, cam=cam, X=X)

    def c_vector(self, state):
        """Current values of the camera-side unknowns (nc,)."""
        v = np.empty(self.nc)
        m = self.eo_index >= 0
        v[self.eo_index[m]] = state.eo[m]
        for c, idx in enumerate(self.cam_index):
            f = idx >= 0
            v[idx[f]] = state.cam[c][f]
        return v

    # -- residuals -----------------------------------------------------------------------------

    def prior_residuals(self, state):
        """Whitened residuals of the camera-side priors and of the weighted control."""
        if len(self.pri_idx):
            d = self.c_vector(state)[self.pri_idx] - self.pri_val
            d = np.where(self.pri_ang, _wrap(d), d)
            rc = d / self.pri_sig
        else:
            rc = np.zeros(0)
        rp = np.where(self.ctrl_w, (state.X - self.ctrl_obs) / np.where(self.ctrl_w, self.ctrl_sig, 1.0), 0.0)
        return rc, rp

    def image_residuals(self, state, lenses=None):
        """Whitened image residuals (n, 2); NaN rows where a point lies behind its camera."""
        lenses = lenses if lenses is not None else self.lenses(state)
        R = frames.rotation_from_opk(state.eo[:, 3], state.eo[:, 4], state.eo[:, 5])
        r = np.empty((len(self.img), 2))
        for c, sel, _ in self.groups:
            img, pt = self.img[sel], self.pt[sel]
            p_cam = np.einsum("nji,nj->ni", R[img], state.X[pt] - state.eo[img, :3])
            rr = _residual(
                lenses[c], self.problem.cameras[c].sensor, self.pixel[sel], p_cam, self.residual_kind
            )
            rr[p_cam[:, 2] >= 0] = np.nan
            r[sel] = whiten(self.W[sel], rr)
        return r

    def cost(self, state):
        """½ Σ r² over all whitened residuals; inf for an invalid state."""
        try:
            lenses = self.lenses(state)
        except ValueError:  # e.g. c <= 0
            return math.inf
        r = self.image_residuals(state, lenses)
        rc, rp = self.prior_residuals(state)
        c = 0.5 * (np.sum(r * r) + np.sum(rc * rc) + np.sum(rp * rp))
        return c if np.isfinite(c) else math.inf

    # -- linearisation -------------------------------------------------------------------------

    def linearize(self, state):
        """Whitened normal equations at ``state`` (undamped): a :class:`_System`.

        Per active observation (model order, sorted by image) it keeps the whitened residual
        ``r`` (n, 2), the camera-side Jacobian ``Jc`` (n, 2, q) with its global column indices
        ``gidx`` (n, q) (−1: fixed), the point Jacobian ``JX`` (n, 2, 3) and the blocks of W,
        ``Wb = Jcᵀ JX`` (n, q, 3); U (nc, nc) dense, V (K, 3, 3), gradients ``gc``, ``gp``.
        """
        nc, K = self.nc, self.K
        n_obs = len(self.img)
        lenses = self.lenses(state)
        q = self.q
        r_all = np.empty((n_obs, 2))
        Jc_all = np.empty((n_obs, 2, q))
        JX_all = np.empty((n_obs, 2, 3))
        Wb = np.empty((n_obs, q, 3))
        gc, V, gp = np.zeros(nc), np.zeros((K, 3, 3)), np.zeros((K, 3))
        U = np.zeros((nc, nc))
        # a point behind its camera: one vectorised test over all observations
        R_all = frames.rotation_from_opk(state.eo[:, 3], state.eo[:, 4], state.eo[:, 5])
        depth = np.einsum("nj,nj->n", state.X[self.pt] - state.eo[self.img, :3], R_all[self.img, :, 2])
        behind = bool(np.any(depth >= 0))
        rates_all = frames.angular_rates(
            R_all, frames.rotation_from_opk_derivatives(state.eo[:, 3], state.eo[:, 4], state.eo[:, 5])
        )
        for c, sel, gidx in self.groups:
            sensor = self.problem.cameras[c].sensor
            qc = gidx.shape[1]
            img_g = self.img[sel]
            starts = np.flatnonzero(np.r_[True, img_g[1:] != img_g[:-1]])
            ends = np.r_[starts[1:], len(img_g)]
            # one lens call per camera (in runs of at most 8192 observations), with the
            # rotations and their derivatives computed once per image; whitened and added to
            # the point side and gradients by the compiled kernel
            runs = [(a, min(a + 8192, len(img_g))) for a in range(0, len(img_g), 8192)]
            for a, b in runs:
                o = sel[a:b]
                pt = self.pt[o]
                ii = img_g[a:b]
                r, JX, Jeo, Jp = _residual_jacobians(
                    lens=lenses[c],
                    sensor=sensor,
                    pixel=self.pixel[o],
                    X=state.X[pt],
                    eo=state.eo[ii],
                    kind=self.residual_kind,
                    R=R_all[ii],
                    rates=rates_all[ii],
                )
                kernels.accumulate(
                    o,
                    _c(r),
                    _c(JX),
                    _c(Jeo),
                    _c(Jp),
                    self.W,
                    self.pt,
                    self.pt_free,
                    self.gidx,
                    r_all,
                    Jc_all,
                    JX_all,
                    Wb,
                    gc,
                    V,
                    gp,
                )
            # U: the Gram matrix of each image, scattered
            Uf = U.reshape(-1)
            for a, b in zip(starts, ends):
                A = Jc_all[sel[a:b], :, :qc].reshape(-1, qc)
                fi, vi = self._gram_index(c, a, gidx[a])
                Uf[fi] += (A.T @ A).reshape(-1)[vi]  # U[np.ix_(g[v], g[v])] += (AᵀA)[np.ix_(v, v)]
        # priors
        rc, rp = self.prior_residuals(state)
        if len(self.pri_idx):
            np.add.at(U, (self.pri_idx, self.pri_idx), 1.0 / self.pri_sig**2)
            np.add.at(gc, self.pri_idx, rc / self.pri_sig)
        inv_s = np.where(self.ctrl_w, 1.0 / np.where(self.ctrl_w, self.ctrl_sig, 1.0), 0.0)
        V[:, [0, 1, 2], [0, 1, 2]] += inv_s**2
        gp = gp + rp * inv_s
        cost = 0.5 * (np.sum(r_all**2) + np.sum(rc**2) + np.sum(rp**2))
        # rounding noise of the cost: each residual is a difference of pixel coordinates of
        # size |pixel| computed in some 16 roundings; Σ r δr with independent δr
        mag = np.maximum(np.abs(self.pixel), 1.0)
        W = self.W
        scale = np.stack(
            [mag[:, 0] * np.abs(W[:, 0, 0]) + mag[:, 1] * np.abs(W[:, 0, 1]), mag[:, 1] * np.abs(W[:, 1, 1])],
            axis=1,
        )
        cost_noise = 16.0 * np.finfo(float).eps * float(np.sqrt(np.sum((r_all * scale) ** 2)))
        return _System(
            U=U,
            V=V,
            gc=gc,
            gp=gp,
            cost=cost,
            r=r_all,
            rc=rc,
            rp=rp,
            Jc=Jc_all,
            JX=JX_all,
            Wb=Wb,
            finite=bool(np.isfinite(cost) and np.all(np.isfinite(U)) and np.all(np.isfinite(V))),
            behind=behind,
            cost_noise=cost_noise if np.isfinite(cost_noise) else 0.0,
        )

    # -- the Schur complement over the points ------------------------------------------------

    def _gram_index(self, c, a, g):
        """Flat indices ``(into U, into the q×q Gram matrix)`` of the free unknowns ``g >= 0``
        of one image (cached per camera and first observation)."""
        cache = self.__dict__.setdefault("_gram_cache", {})
        if (c, a) not in cache:
            v = np.flatnonzero(g >= 0)
            gv = g[v]
            cache[(c, a)] = ((gv[:, None] * self.nc + gv).ravel(), (v[:, None] * len(g) + v).ravel())
        return cache[(c, a)]

    def wt_times(self, Wb, dc):
        """``Wᵀ dc`` as (K, 3)."""
        return kernels.wt_times(Wb, self.gidx, self.pt, np.ascontiguousarray(dc, dtype=float), self.K)

    def reduced(self, sys, lam: float = 0.0):
        """The reduced camera system at damping ``lam``: ``(S, bc, Vinv, WVG, GVG)``.

        ``S = U − W V⁻¹ Wᵀ``, ``bc = −g_c + W V⁻¹ g_p``; for a free network also ``W V⁻¹ G``
        (nc, 7) and ``Gᵀ V⁻¹ G`` (7, 7), else None.  The undamped one is cached on ``sys``
        (its arrays must not be modified by the callers).
        """
        if lam == 0 and sys.reduced0 is not None:
            return sys.reduced0
        out = self._reduced(sys, lam)
        if lam == 0:
            sys.reduced0 = out
        return out

    def _reduced(self, sys, lam):
        U = sys.U.copy()
        V = sys.V.copy()
        if lam > 0:
            di = np.arange(self.nc)
            U[di, di] += lam * np.maximum(np.diag(sys.U), 1e-12)
            ii = np.arange(3)
            V[:, ii, ii] += lam * np.maximum(sys.V[:, ii, ii], 1e-12)
        V = self.point_block(V)
        Vinv = np.linalg.inv(V)
        Vinv = 0.5 * (Vinv + np.swapaxes(Vinv, 1, 2))
        A, h = kernels.schur_lower(
            sys.Wb, self.gidx, self.pt_ptr, self.pt_obs, Vinv, sys.gp, self.ext, self.nc
        )
        BVB = A + A.T
        BVB[np.diag_indices_from(BVB)] -= np.diag(A)  # B V⁻¹ Bᵀ
        nc = self.nc
        S = U - BVB[:nc, :nc]
        bc = -sys.gc + h[:nc]
        WVG = GVG = None
        if self.G is not None:
            WVG, GVG = BVB[:nc, nc:], BVB[nc:, nc:]
        return S, bc, Vinv, WVG, GVG

    # -- linear solve --------------------------------------------------------------------------

    def point_block(self, V):
        """V with unit diagonal on fixed / unused axes (their update is zero)."""
        V = V.copy()
        fixed = ~self.pt_free
        ii = np.arange(3)
        d = V[:, ii, ii]
        V[:, ii, ii] = np.where(fixed, 1.0, d)
        return V

    def solve(self, sys, lam):
        """Damped step ``(dc, dp)``; raises LinAlgError when the reduced system is singular."""
        S, bc, Vinv, WVG, GVG = self.reduced(sys, lam)
        k = None
        if self.G is None:
            if self.nc:
                cf = scipy.linalg.cho_factor(S, lower=True, check_finite=False)
                dc = scipy.linalg.cho_solve(cf, bc, check_finite=False)
                self._last_chol = cf
            else:
                dc = np.zeros(0)
                self._last_chol = None
        else:
            self._last_chol = None
            VG = np.einsum("kij,kjl->kil", Vinv, self.G.reshape(self.K, 3, -1)).reshape(3 * self.K, -1)
            h = np.zeros(self.G.shape[1])  # steps keep Gᵀ(X - X_initial) = 0 (it holds at the start)
            SA = np.block([[S, -WVG], [-WVG.T, -GVG]])
            rhs = np.concatenate([bc, h + VG.T @ sys.gp.ravel()])
            sol = solve_scaled(SA, rhs)
            dc, k = sol[: self.nc], sol[self.nc :]
        rhs_p = -sys.gp - self.wt_times(sys.Wb, dc)
        if k is not None:
            rhs_p = rhs_p - (self.G @ k).reshape(self.K, 3)
        dp = np.einsum("kij,kj->ki", Vinv, rhs_p)
        dp = np.where(self.pt_free, dp, 0.0)
        if not (np.all(np.isfinite(dc)) and np.all(np.isfinite(dp))):
            raise np.linalg.LinAlgError("non-finite step")
        return dc, dp

    def conditional_sigma(self, sys):
        """Conditional σ of every unknown, ``1/sqrt(N_kk)`` (camera side (nc,), points (K, 3))."""
        with np.errstate(divide="ignore"):
            sc = 1.0 / np.sqrt(np.maximum(np.diag(sys.U), 0.0))
            ii = np.arange(3)
            spp = 1.0 / np.sqrt(np.maximum(sys.V[:, ii, ii], 0.0))
        return sc, np.where(self.pt_free, spp, np.inf)


@dataclass
class _State:
    eo: np.ndarray
    cam: list
    X: np.ndarray


@dataclass
class _System:
    U: np.ndarray
    V: np.ndarray
    gc: np.ndarray
    gp: np.ndarray
    cost: float
    r: np.ndarray
    rc: np.ndarray
    rp: np.ndarray
    Jc: np.ndarray
    JX: np.ndarray
    Wb: np.ndarray
    finite: bool
    behind: bool
    cost_noise: float = 0.0  # rounding noise of ``cost`` (a rise below it is no rise)
    reduced0: tuple | None = None  # cache of Model.reduced(sys, 0.0)


def _c(a):
    """float64, C-contiguous (the compiled kernels' layout)."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _residual(lens, sensor, pixel, p_cam, kind):
    """Image residuals (n, 2) px (not whitened) of points ``p_cam`` (camera frame)."""
    with np.errstate(all="ignore"):
        if kind == "reprojection":
            return lens.reprojection_residual(pixel, p_cam, sensor=sensor)
        return lens.residual(pixel, p_cam, sensor=sensor)


def _residual_jacobians(lens, sensor, pixel, X, eo, kind, R=None, rates=None):
    """Residuals (n, 2) px and Jacobians (X: n×2×3, EO: n×2×6, lens: n×2×P), not whitened.

    ``kind == "reprojection"``: projection − measurement (col, row) with the lens's
    ``reprojection_jacobians`` (for a correction model such as brown the implicit derivative of
    its Newton inverse, NaN where the projection fails); ``"correction"``: the lens model's own
    observation equation.  ``R``, ``rates``: the rotations of ``eo`` and their angular rates
    (:func:`facadebench.scenes.frames.angular_rates`), when already computed.
    """
    eo = np.asarray(eo, float)
    if R is None:
        R = frames.rotation_from_opk(eo[..., 3], eo[..., 4], eo[..., 5])
    if rates is None:
        rates = frames.angular_rates(
            R, frames.rotation_from_opk_derivatives(eo[..., 3], eo[..., 4], eo[..., 5])
        )
    return observation_jacobians_from_rotation(
        lens,
        pixel,
        X,
        X0=eo[..., :3],
        R_wc=R,
        rates=rates,
        sensor=sensor,
        reprojection=kind == "reprojection",
    )


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _inner_constraints(X: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """G (3K, 7), orthonormal columns: translation, rotation, scale over the masked points."""
    K = len(X)
    m = mask.astype(float)
    n = max(m.sum(), 1.0)
    centre = (X * m[:, None]).sum(0) / n
    Y = (X - centre) * m[:, None]
    scale = max(np.sqrt((Y**2).sum() / n), 1e-12)
    Y = Y / scale
    G = np.zeros((K, 3, 7))
    for a in range(3):
        G[:, a, a] = m
    x, y, z = Y[:, 0], Y[:, 1], Y[:, 2]
    # small rotations: omega x X
    G[:, :, 3] = np.stack([0 * x, -z, y], axis=1)
    G[:, :, 4] = np.stack([z, 0 * x, -x], axis=1)
    G[:, :, 5] = np.stack([-y, x, 0 * x], axis=1)
    G[:, :, 6] = Y
    G = G.reshape(3 * K, 7)
    q, _ = np.linalg.qr(G)
    return q


# --------------------------------------------------------------------------------------------
# structural checks (before any iteration)
# --------------------------------------------------------------------------------------------


def _helmert_rows(X: np.ndarray, axes: np.ndarray, centre, scale) -> np.ndarray:
    """Rows of the 7-parameter similarity Jacobian for the given coordinates (axes mask)."""
    Y = (X - centre) / scale
    H = np.zeros((len(X), 3, 7))
    H[:, :, :3] = np.eye(3)
    x, y, z = Y[:, 0], Y[:, 1], Y[:, 2]
    H[:, :, 3] = np.stack([0 * x, -z, y], axis=1)
    H[:, :, 4] = np.stack([z, 0 * x, -x], axis=1)
    H[:, :, 5] = np.stack([-y, x, 0 * x], axis=1)
    H[:, :, 6] = Y
    return H[axes]


def _angle_rows(opk: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Rows for observed angles: d(ω, φ, κ) / d(small global rotation), numerically."""
    rows = []
    eps = 1e-6
    for m, a in zip(*np.nonzero(axes)):
        R = frames.rotation_from_opk(*opk[m])
        row = np.zeros(7)
        for k, rot in enumerate((frames.rot_x, frames.rot_y, frames.rot_z)):
            Rp = rot(eps) @ R
            d = np.array(frames.opk_from_rotation(Rp)) - opk[m]
            row[3 + k] = _wrap(d)[a] / eps
        rows.append(row)
    return np.array(rows).reshape(-1, 7)


def _datum_check(pr: Problem, pt_keep, img_keep) -> tuple[str | None, list[str]]:
    """Datum defect of a control-datum problem: (reason or None, warnings)."""
    warnings: list[str] = []
    sig = pr.points.sigma
    ctrl_axes = np.isfinite(sig) & pt_keep[:, None]
    eo_axes = np.isfinite(pr.images.eo_sigma) & img_keep[:, None]
    n_ctrl = int(ctrl_axes.any(axis=1).sum())
    if not ctrl_axes.any() and not eo_axes.any():
        return "datum defect: 7 (no control and no free-network option)", warnings
    obs = np.where(ctrl_axes, pr.points.observed, pr.points.xyz)
    allX = pr.points.xyz[pt_keep]
    centre = allX.mean(axis=0) if len(allX) else np.zeros(3)
    scale = float(np.sqrt(((allX - centre) ** 2).sum(axis=1).mean())) if len(allX) else 1.0
    scale = scale if scale > 0 else 1.0
    rows = [_helmert_rows(obs, ctrl_axes, centre, scale)]
    eo_obs = np.where(np.isfinite(pr.images.eo_observed), pr.images.eo_observed, pr.images.eo)
    pos_axes = eo_axes.copy()
    pos_axes[:, 3:] = False
    rows.append(_helmert_rows(eo_obs[:, :3], pos_axes[:, :3], centre, scale))
    ang_axes = eo_axes[:, 3:]
    if ang_axes.any():
        rows.append(_angle_rows(pr.images.eo[:, 3:], ang_axes))
    A = np.concatenate(rows, axis=0)
    s = np.linalg.svd(A, compute_uv=False)
    rank = int(np.sum(s > 1e-9 * s[0])) if len(s) else 0
    defect = 7 - rank
    ctrl_pts = obs[ctrl_axes.any(axis=1)]
    ctrl_sig = np.where(ctrl_axes, sig, 0.0)[ctrl_axes.any(axis=1)]
    if defect == 0 and n_ctrl >= 3 and not eo_axes.any() and ctrl_axes[ctrl_axes.any(axis=1)].all():
        # collinear within the survey's σ: the rotation about the line is not determined
        s_max = float(ctrl_sig.max()) if ctrl_sig.size else 0.0
        perp = _off_line_rms(ctrl_pts)
        if perp < 5.0 * s_max:
            return (
                f"datum defect: 1 (control points collinear: {1000 * perp:.3g} mm RMS off their line, "
                f"within 5 σ of the control coordinates)"
            ), warnings
    if defect > 0:
        if eo_axes.any():
            return (
                f"datum defect: {defect} (the control coordinates and exterior-orientation "
                "observations do not fix translation, rotation and scale)"
            ), warnings
        if n_ctrl < 3:
            return (
                f"datum defect: {defect} (too few control points: {n_ctrl}; at least 3 "
                "non-collinear are needed, or use the free-network option)"
            ), warnings
        if _collinearity(ctrl_pts) < 1e-6:
            return f"datum defect: {defect} (control points collinear)", warnings
        return (
            f"datum defect: {defect} (the control coordinates do not fix translation, "
            "rotation and scale: too few controlled axes)"
        ), warnings
    if len(ctrl_pts) >= 3 and not eo_axes.any():
        col = _collinearity(ctrl_pts)
        if col < 0.05:
            warnings.append(
                f"control points nearly collinear (spread across their line "
                f"{col:.3f} of the spread along it): weak datum"
            )
    return None, warnings


def _off_line_rms(P: np.ndarray) -> float:
    """RMS distance of points from their best-fitting line (m)."""
    if len(P) < 2:
        return 0.0
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return float(np.sqrt((s[1:] ** 2).sum() / len(P)))


def _collinearity(P: np.ndarray) -> float:
    """Second / first singular value of centred points (0: collinear)."""
    if len(P) < 2:
        return 0.0
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def check_problem(
    pr: Problem, options: SolverOptions = SolverOptions(), exclude: Iterable[int] = ()
) -> tuple[str | None, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Structural checks: ``(reason or None, warnings, obs_keep, img_keep, pt_keep)``.

    With ``options.weak == "drop"`` weak points and images are removed (repeatedly: removing
    an image can leave a point with one ray) and named in the warnings.
    """
    o = pr.observations
    M, K = len(pr.images), len(pr.points)
    names = pr.images.names
    ids = pr.points.ids
    warnings: list[str] = []
    obs_keep = np.ones(len(o), bool)
    obs_keep[np.asarray(list(exclude), dtype=np.int64)] = False
    img_keep = np.ones(M, bool)
    free = pr.datum == "free"
    controlled = np.zeros(K, bool) if free else np.isfinite(pr.points.sigma).all(axis=1)
    while True:
        img_n = np.bincount(o.image[obs_keep], minlength=M)
        pt_n = np.bincount(o.point[obs_keep], minlength=K)
        weak_img = np.flatnonzero(img_keep & (img_n < options.min_points_per_image))
        single = np.flatnonzero((pt_n == 1) & ~controlled)
        if len(weak_img) == 0 and len(single) == 0:
            break
        if options.weak == "fail":
            if len(single):
                j = single[0]
                i = o.image[obs_keep & (o.point == j)][0]
                more = f" (and {len(single) - 1} more)" if len(single) > 1 else ""
                return (
                    f"point {ids[j]} seen by one image ({names[i]}){more}; a point needs two "
                    "images (or drop such points)",
                    warnings,
                    obs_keep,
                    img_keep,
                    pt_n > 0,
                )
            m = weak_img[0]
            return (
                f"image {names[m]} has {img_n[m]} points; at least {options.min_points_per_image} are needed",
                warnings,
                obs_keep,
                img_keep,
                pt_n > 0,
            )
        for m in weak_img:
            warnings.append(
                f"image {names[m]} dropped: {img_n[m]} points (at least "
                f"{options.min_points_per_image} are needed)"
            )
            img_keep[m] = False
            obs_keep &= o.image != m
        for j in single:
            warnings.append(f"point {ids[j]} dropped: seen by one image")
            obs_keep &= o.point != j
    pt_n = np.bincount(o.point[obs_keep], minlength=K)
    pt_keep = pt_n > 0
    unobserved = np.flatnonzero(~pt_keep)
    if len(unobserved):
        warnings.append(
            f"{len(unobserved)} point(s) not observed in any image and not adjusted: "
            f"{', '.join(str(i) for i in ids[unobserved][:10])}" + (" ..." if len(unobserved) > 10 else "")
        )
    if img_keep.sum() == 0:
        return "no image with observations", warnings, obs_keep, img_keep, pt_keep
    if img_keep.sum() < 2:
        return "only one image: a bundle adjustment needs at least two", warnings, obs_keep, img_keep, pt_keep
    if not free:
        reason, w = _datum_check(pr, pt_keep, img_keep)
        warnings += w
        if reason:
            return reason, warnings, obs_keep, img_keep, pt_keep
    return None, warnings, obs_keep, img_keep, pt_keep


def _join_names(names) -> str:
    """``camera 'a' x, camera 'a' y, image 'b' z`` -> ``camera 'a' x, y; image 'b' z``."""
    groups: dict[str, list[str]] = {}
    for n in names:
        head, _, tail = n.rpartition(" ")
        groups.setdefault(head, []).append(tail)
    return "; ".join(f"{h} {', '.join(t)}" for h, t in groups.items())


def _singularity(model: _Model, sys: _System, reduced: bool = True) -> str | None:
    """Name undetermined unknowns of the (undamped) reduced system, or None when regular.

    ``reduced=False``: only the cheap tests (zero diagonals of U, singular point blocks), not
    the test of the reduced camera system."""
    nc = model.nc
    diag = np.diag(sys.U)
    zero = np.flatnonzero(diag <= 0)
    if len(zero):
        return _Singular(
            f"normal equations singular: {_join_names(model.c_names[k] for k in zero[:6])} not "
            "determined by the observations (fix it or give it a prior σ)"
            + _drop_hint(model, [int(k) for k in zero], every=True),
            model=model,
            unknowns=[int(k) for k in zero],
            every=True,
        )
    V = model.point_block(sys.V)
    ii = np.arange(3)
    dv = V[:, ii, ii]
    bad_pt = np.flatnonzero((dv <= 0).any(axis=1))
    if len(bad_pt) == 0:
        ev = np.linalg.eigvalsh(V / np.sqrt(dv[:, :, None] * dv[:, None, :]))
        bad_pt = np.flatnonzero(ev[:, 0] < 1e-12)
    if len(bad_pt):
        j = bad_pt[0]
        return f"normal equations singular: point {model.problem.points.ids[j]} not determined (its rays are parallel)"
    if nc == 0 or not reduced:
        return None
    S, _, _, WVG, GVG = model.reduced(sys, 0.0)
    if model.G is not None:
        # the inner constraints remove the 7-fold defect: test the bordered matrix instead
        SA = np.block([[S, -WVG], [-WVG.T, -GVG]])
        d = 1.0 / np.sqrt(np.abs(np.diag(SA)))
        s = np.linalg.svd(SA * d[:, None] * d[None, :], compute_uv=False)
        if s[-1] < 1e-13 * s[0]:
            return "normal equations singular in the free network (a defect beyond the 7 inner constraints)"
        return None
    d = 1.0 / np.sqrt(np.diag(S).clip(min=1e-300))
    Ss = S * d[:, None] * d[None, :]
    try:  # regular when the Cholesky pivots of the Jacobi-scaled matrix stay clear of zero
        L = np.linalg.cholesky(Ss)
        piv = np.diag(L) ** 2
        if piv.min() > 1e-12 * piv.max():
            return None
    except np.linalg.LinAlgError:
        pass
    w, vec = np.linalg.eigh(Ss)
    if w[0] > 1e-12 * w[-1]:
        return None
    v = vec[:, 0]
    top = [int(k) for k in np.argsort(-np.abs(v))[:4] if abs(v[k]) > 0.1]
    names = _join_names(model.c_names[k] for k in top)
    return _Singular(
        f"normal equations singular (reciprocal condition {max(w[0], 0) / w[-1]:.1e}): "
        f"{names} not separable by the observations (fix them or give them a prior σ)"
        + _drop_hint(model, top, every=False),
        model=model,
        unknowns=top,
        every=False,
    )


class _Singular(str):
    """A singularity message that also names the undetermined camera parameters:
    ``parameters`` ``[(camera index, parameter name), ...]``, ``every`` (True: each of them is
    undetermined on its own; False: together they are not separable)."""

    def __new__(cls, text: str, *, model, unknowns, every: bool):
        obj = super().__new__(cls, text)
        obj.parameters = _camera_parameters(model, unknowns)
        obj.every = every
        return obj


def _camera_parameters(model, unknowns) -> list[tuple[int, str]]:
    """The camera parameters among the camera-side unknowns ``unknowns`` (indices)."""
    out = []
    for c, idx in enumerate(model.cam_index):
        for k, g in enumerate(idx):
            if g >= 0 and int(g) in set(unknowns):
                out.append((c, model.problem.cameras[c].param_names[k]))
    return out


def parameters_to_drop(
    parameters: list[tuple[int, str]], cameras: Sequence[Camera], *, every: bool
) -> list[tuple[int, str]]:
    """Which of the named camera parameters to fix to remove a singularity: all of them when each
    is undetermined on its own (``every``), else the one latest in its model's parameter order
    (the models order their parameters from the basic to the higher-order terms)."""
    if every or not parameters:
        return list(parameters)
    return [max(parameters, key=lambda cp: (cp[0], cameras[cp[0]].param_names.index(cp[1])))]


def _drop_hint(model, unknowns, *, every: bool) -> str:
    """``"; drop p3_per_mm2, p4_per_mm4 (or use --ap auto)"`` for the camera parameters among
    ``unknowns``; "" when there are none (the defect is in the orientation or the points)."""
    drop = parameters_to_drop(_camera_parameters(model, unknowns), model.problem.cameras, every=every)
    if not drop:
        return ""
    return f"; drop {', '.join(n for _, n in drop)} (or use --ap auto)"


# --------------------------------------------------------------------------------------------
# the adjustment
# --------------------------------------------------------------------------------------------


def adjust(problem: Problem, options: SolverOptions = SolverOptions()) -> AdjustmentResult:
    """Run the bundle adjustment; returns a frozen :class:`adjust.results.AdjustmentResult`.

    Never raises for an expected failure: the result has ``ok == False`` and a ``reason``.
    With ``options.remove_blunders`` the observation with the largest |w| above
    ``options.critical_w`` is removed and the adjustment re-run, repeatedly (the removed
    observations, indices into ``problem.observations``, are in ``result.removed``).
    """
    t0 = time.perf_counter()
    removed: list[int] = []
    while True:
        res = _adjust_once(problem, options, t0, removed)
        if not (res.ok and options.remove_blunders) or len(removed) >= options.max_blunder_removals:
            return res
        worst = res.worst_blunder()
        if worst is None:
            return res
        removed.append(int(worst))


def _adjust_once(problem: Problem, options: SolverOptions, t0: float, removed: list[int]):
    from .results import build_result, failed_result

    reason, warnings, obs_keep, img_keep, pt_keep = check_problem(problem, options, exclude=removed)
    if removed:
        warnings = [f"{len(removed)} observation(s) removed as blunders (w-test)"] + list(warnings)
    if reason:
        return failed_result(problem, reason, warnings, time.perf_counter() - t0)
    # the reprojection residual of a correction model (e.g. brown) needs the lens's iterative
    # inverse, which fails far outside the image: iterate first on the closed-form correction
    # equation (always defined), then finish on the reprojection error from there
    phases = [options.residual]
    if options.residual == "reprojection" and any(c.lens.reprojection_is_iterative for c in problem.cameras):
        trial = _Model(problem, obs_keep, img_keep, pt_keep, residual="reprojection")
        if not np.isfinite(trial.cost(trial.initial_state())):
            phases = ["correction", "reprojection"]
    history: list[dict] = []
    try:
        try:
            model, state, sys, converged = _run_phases(
                problem, obs_keep, img_keep, pt_keep, options, phases, None, history
            )
        except _NoConvergence as e:
            # self-calibration from a poor start can crawl along a curved valley (the APs absorb
            # the initial misfit, then take many steps to give it back): adjust with the camera
            # parameters fixed first, then free them from there
            if not options.staged_fallback or not any(np.any(c.sigma != 0) for c in problem.cameras):
                raise
            warnings = list(warnings) + [
                f"the joint self-calibration {e}; adjusted again with the camera "
                "parameters fixed first, then free"
            ]
            fixed = dataclasses.replace(
                problem,
                cameras=tuple(dataclasses.replace(c, sigma=np.zeros_like(c.sigma)) for c in problem.cameras),
            )
            history = []
            _, state, _, _ = _run_phases(
                fixed, obs_keep, img_keep, pt_keep, options, phases[:1], None, history, loose=True
            )
            model, state, sys, converged = _run_phases(
                problem, obs_keep, img_keep, pt_keep, options, phases, state, history
            )
        why = _singularity(model, sys)
        if why:
            raise AdjustmentFailure(why, _singular_cause(why))
        check = convergence_check(model, sys, options)
        if not check["passed"]:
            cause = failure_cause(model, sys, history, stop_rule=converged, check=check)
            raise _Stalled(
                f"stalled, not converged: the stop rule fired ({converged}) but at the estimates "
                f"{check['failed']}; {_cause_line(cause)}",
                cause,
            )
    except AdjustmentFailure as e:
        return failed_result(
            problem, str(e), warnings, time.perf_counter() - t0, history=history, cause=e.cause
        )
    return build_result(
        problem,
        model,
        state,
        sys,
        options,
        history=history,
        convergence=converged,
        warnings=warnings,
        removed=tuple(removed),
        elapsed=time.perf_counter() - t0,
        check={k: check[k] for k in ("gradient", "step_sigma", "decrease")},
    )


def _run_phases(problem, obs_keep, img_keep, pt_keep, options, phases, state, history, *, loose=False):
    """Iterate each residual kind of ``phases`` in turn: ``(model, state, system, convergence)``.

    Every phase but the last (all of them when ``loose``) stops at a loose tolerance (xtol
    1e-2 σ, ftol 1e-8): it is only a start for the next, whose minimum is ≪ σ away."""
    for i, kind in enumerate(phases):
        model = _Model(problem, obs_keep, img_keep, pt_keep, residual=kind)
        if state is None:
            state = model.initial_state()
        opts = options
        if loose or i < len(phases) - 1:
            opts = dataclasses.replace(options, xtol=max(options.xtol, 1e-2), ftol=max(options.ftol, 1e-8))
        state, sys, converged = _iterate(model, state, opts, history, first=len(history) == 0)
    return model, state, sys, converged


def _iterate(model: _Model, state: _State, options: SolverOptions, history: list, *, first: bool):
    """Levenberg–Marquardt / Gauss–Newton from ``state``: ``(state, system, convergence)``.

    The singularity test of the reduced camera system at the start (a full Schur complement)
    runs only when the iteration fails (then its reason is the one reported); after a converged
    iteration the same test runs at the solution (:func:`_adjust_once`).
    """
    n_hist = len(history)
    try:
        return _iterate_steps(model, state, options, history, first=first)
    except AdjustmentFailure:
        if first and len(history) > n_hist:  # the start passed its other checks
            try:
                why = _singularity(model, model.linearize(state))
            except (ValueError, np.linalg.LinAlgError):
                why = None
            if why:
                raise AdjustmentFailure(why, _singular_cause(why)) from None
        raise


def _iterate_steps(model: _Model, state: _State, options: SolverOptions, history: list, *, first: bool):
    """The iteration of :func:`_iterate` (without the start's test of the reduced system)."""
    it0 = history[-1]["iteration"] if history else 0
    try:
        sys = model.linearize(state)
    except ValueError as e:  # lens model refused a value (e.g. NaN)
        raise AdjustmentFailure(f"initial values invalid: {e}") from None
    if sys.behind:
        raise AdjustmentFailure(
            "initial values: a point lies behind a camera (bad initial exterior orientation)"
        )
    if not sys.finite:
        n_bad = int(np.sum(~np.isfinite(sys.r).all(axis=1)))
        raise AdjustmentFailure(
            f"initial values: {n_bad} observation(s) cannot be computed (points "
            "projecting far outside the image); bad initial orientation?"
        )
    if first:  # the cheap tests (zero diagonals, points with parallel rays)
        why = _singularity(model, sys, reduced=False)
        if why:
            raise AdjustmentFailure(why, _singular_cause(why))
    cost = sys.cost
    history.append({"iteration": it0, "cost": cost, "lambda": 0.0, "residual": model.residual_kind})
    lam = options.lambda_initial if options.method == "lm" else 0.0
    converged = None
    flat = 0  # consecutive accepted steps that changed the cost by less than its rounding noise
    for it in range(it0 + 1, it0 + options.max_iterations + 1):
        while True:
            try:
                # damping below lambda_min is none: a Gauss–Newton step, whose (undamped) reduced
                # system is the one the covariances need at the solution
                dc, dp = model.solve(sys, lam if lam >= options.lambda_min else 0.0)
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
                dc = dp = None
            small = _step_small(model, sys, dc, dp, options.xtol) if dc is not None else (False, math.inf)
            if small[0] and lam <= options.lambda_initial:
                # the (barely damped) step is below xtol: the estimates are that close to the
                # minimum; the step is not applied, so the state and its linearisation agree
                converged = (
                    f"next update {small[1]:.2e} σ < xtol {options.xtol:g} (damping λ {lam:.0e}; not "
                    "applied: converged at the current estimates)"
                )
                break
            trial_sys = None
            trial_cost = math.inf
            if dc is not None:
                trial = model.apply(state, dc, dp)
                # linearised at once: most steps are accepted, and the residuals are a by-product
                trial_sys = _linearize_or_none(model, trial)
                trial_cost = trial_sys.cost if trial_sys is not None else math.inf
            if options.method == "gn":
                if not np.isfinite(trial_cost):
                    raise AdjustmentFailure(
                        f"diverged: Gauss-Newton step {it} gives invalid values "
                        "(a point behind a camera or non-finite residuals)"
                    )
                if trial_cost > cost * (1.0 + 1e-9) + 1e-12 + sys.cost_noise:
                    raise AdjustmentFailure(
                        f"diverged: the cost rose from {2 * cost:.6g} to "
                        f"{2 * trial_cost:.6g} at Gauss-Newton iteration {it}"
                    )
                break
            # a rise within the rounding noise of the cost is no rise (near the minimum the cost
            # cannot resolve the remaining decrease)
            if trial_cost <= cost + sys.cost_noise:
                break
            lam = max(lam * 10.0, 1e-8)
            if lam > options.lambda_max:
                raise AdjustmentFailure(
                    f"diverged: no step reduces the cost at iteration {it} "
                    f"(damping λ > {options.lambda_max:g}); bad initial values?"
                )
        if converged:
            break
        rel = (cost - trial_cost) / cost if cost > 0 else 0.0
        flat = flat + 1 if abs(cost - trial_cost) <= sys.cost_noise else 0
        noise = sys.cost_noise
        state, cost, sys = trial, trial_cost, trial_sys
        history.append(
            {
                "iteration": it,
                "cost": cost,
                "lambda": lam,
                "rel_decrease": rel,
                "max_step_sigma": small[1],
                "residual": model.residual_kind,
            }
        )
        if options.progress is not None:
            options.progress(it, cost, lam)
        if options.method == "lm":
            lam = lam / 10.0
        if abs(rel) < options.ftol:
            converged = f"relative cost decrease {rel:.2e} < ftol {options.ftol:g}"
            break
        if small[0]:
            converged = f"largest update {small[1]:.2e} σ < xtol {options.xtol:g}"
            break
        if flat >= 3:
            # an ill-conditioned system near its minimum: the steps are rounding noise, the
            # cost no longer changes beyond its own rounding
            converged = (
                f"the cost changed by less than its rounding noise ({2 * noise:.1e} in vᵀPv) in 3 "
                f"consecutive steps (an ill-conditioned system at its minimum); the last update "
                f"was {small[1]:.2e} σ"
            )
            break
    if converged is None:
        stop = f"did not converge in {options.max_iterations} iterations"
        cause = failure_cause(
            model, sys, history, stop_rule=stop, check=convergence_check(model, sys, options)
        )
        raise _NoConvergence(
            f"{stop} (last relative cost decrease {history[-1].get('rel_decrease', 0):.2e}; "
            f"{_cause_line(cause)})",
            cause,
        )
    return state, sys, converged


def _singular_cause(why) -> dict | None:
    """The cause of a singular system: ``{"singular": [[camera, parameter], ...], "every"}``
    (the camera parameters it names; None for a defect elsewhere)."""
    params = getattr(why, "parameters", None)
    if not params:
        return None
    return {"singular": [[c, n] for c, n in params], "every": bool(why.every)}


def convergence_check(model: _Model, sys: _System, options: SolverOptions) -> dict[str, Any]:
    """The test of a solution (``sys`` linearised at it): is it a minimum?

    Three measures, each against its tolerance of ``options``:

    * ``gradient``: the scaled gradient ``max_i |g_i| / sqrt(N_ii)`` over every unknown
      (whitened; the Gauss–Newton step of unknown ``i`` alone, in its conditional σ);
    * ``step_sigma``: the largest element of the undamped Gauss–Newton step from the solution,
      relative to σ (camera side: the marginal σ from the Cholesky factor of the reduced
      system; points: the conditional σ, a lower bound of the marginal one);
    * ``decrease``: the decrease of vᵀPv that step predicts, ``−gᵀΔ = Δᵀ N Δ`` (what the cost
      could still fall by).

    Returns ``{"gradient", "step_sigma", "decrease", "passed", "failed"}`` (``failed``: a
    phrase naming the measures above their tolerance, "" when passed).
    """
    sc, spp = model.conditional_sigma(sys)
    with np.errstate(invalid="ignore", divide="ignore"):
        gc = np.abs(sys.gc) * sc if model.nc else np.zeros(0)
        gp = np.where(model.pt_free, np.abs(sys.gp) * np.where(np.isfinite(spp), spp, 0.0), 0.0)
    gradient = float(max(np.nanmax(gc) if gc.size else 0.0, np.nanmax(gp) if gp.size else 0.0))
    try:
        dc, dp = model.solve(sys, 0.0)
        step = _step_sigma(model, sys, dc, dp)
        decrease = float(-(sys.gc @ dc) - np.sum(np.where(model.pt_free, sys.gp * dp, 0.0)))
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError, ValueError):
        step = decrease = math.inf
    failed = []
    if not gradient <= options.gtol:
        failed.append(f"the scaled gradient is {gradient:.2e} (> gtol {options.gtol:g})")
    if not step <= options.check_step_sigma:
        failed.append(f"the Gauss-Newton step is {step:.2e} σ (> {options.check_step_sigma:g} σ)")
    if not decrease <= options.check_decrease:
        failed.append(f"vᵀPv could still fall by {decrease:.3g} (> {options.check_decrease:g})")
    return {
        "gradient": gradient,
        "step_sigma": step,
        "decrease": decrease,
        "passed": not failed,
        "failed": ", ".join(failed),
    }


def _step_sigma(model, sys, dc, dp) -> float:
    """Largest element of the step ``(dc, dp)`` over its σ (camera side marginal when the
    reduced system's Cholesky factor is at hand, else conditional; points conditional)."""
    sc, spp = model.conditional_sigma(sys)
    cf = getattr(model, "_last_chol", None)
    if cf is not None and len(dc):
        Linv = scipy.linalg.solve_triangular(cf[0], np.eye(len(dc)), lower=True, check_finite=False)
        sc = np.sqrt(np.einsum("ij,ij->j", Linv, Linv))
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.abs(dc) / sc if len(dc) else np.zeros(1)
        b = np.where(model.pt_free, np.abs(dp) / spp, 0.0)
    return float(max(np.nanmax(a) if a.size else 0.0, np.nanmax(b) if b.size else 0.0))


def failure_cause(
    model: _Model, sys: _System, history: list[dict[str, Any]], *, stop_rule: str, check: dict[str, Any]
) -> dict[str, Any]:
    """Why a run is not converged: ``{"stop_rule", "check", "damping", "correlated"}``.

    ``damping``: λ of every accepted step (the damping history); ``correlated``: the three
    most correlated pairs of camera-side unknowns ``[name a, name b, r]`` from the reduced
    system at the last estimates (its pseudo-inverse where singular); ``correlated_camera``:
    each free camera parameter with its most correlated partner, the strongest first, as
    ``{"camera": index, "param": name, "partner": unknown's name, "r": correlation}``."""
    damping = [float(h["lambda"]) for h in history if "rel_decrease" in h]
    correlated: list = []
    camera_pairs: list = []
    try:
        S = model.reduced(sys, 0.0)[0]
        if len(S) >= 2:
            Q = np.linalg.pinv(S, hermitian=True)
            d = np.sqrt(np.abs(np.diag(Q)))
            with np.errstate(invalid="ignore", divide="ignore"):
                R = Q / d[:, None] / d[None, :]
            iu = np.triu_indices(len(S), 1)
            r = np.nan_to_num(R[iu])
            order = np.argsort(-np.abs(r), kind="stable")
            for k in order[:5]:
                correlated.append([model.c_names[iu[0][k]], model.c_names[iu[1][k]], float(r[k])])
            is_cam = np.zeros(len(S), bool)
            for idx in model.cam_index:
                is_cam[idx[idx >= 0]] = True
            # each free camera parameter with its most correlated partner, the strongest first
            Ra = np.abs(np.nan_to_num(R))
            np.fill_diagonal(Ra, 0.0)
            owner = {
                int(i): (c, model.problem.cameras[c].param_names[k])
                for c, idx in enumerate(model.cam_index)
                for k, i in enumerate(idx)
                if i >= 0
            }
            for i in sorted(np.flatnonzero(is_cam), key=lambda i: -Ra[i].max()):
                j = int(np.argmax(Ra[i]))
                c, name = owner[int(i)]
                camera_pairs.append(
                    {
                        "camera": c,
                        "param": name,
                        "partner": model.c_names[j],
                        "r": float(np.nan_to_num(R[i, j])),
                    }
                )
    except (np.linalg.LinAlgError, ValueError):
        pass
    return {
        "stop_rule": stop_rule,
        "check": {k: check[k] for k in ("gradient", "step_sigma", "decrease")},
        "damping": damping,
        "correlated": correlated,
        "correlated_camera": camera_pairs,
    }


def _cause_line(cause: dict) -> str:
    """The cause in a few words: the damping range and the most correlated pair."""
    lam = cause["damping"]
    out = f"damping λ {min(lam):.0e}..{max(lam):.0e} over {len(lam)} steps" if lam else "no step accepted"
    if cause["correlated"]:
        a, b, r = cause["correlated"][0]
        out += f"; most correlated {a} / {b} ({r:+.4f})"
    return out


def _linearize_or_none(model, state):
    """The linearisation at a trial state, or None where its cost is not finite (a lens
    parameter refused, non-finite residuals, a point behind a camera)."""
    try:
        sys = model.linearize(state)
    except ValueError:  # e.g. c <= 0
        return None
    if not sys.finite or sys.behind or not np.isfinite(sys.cost):
        return None
    return sys


def _step_small(model, sys, dc, dp, xtol):
    """Largest update relative to σ: ``(below xtol, value)``.

    σ of a point coordinate: its conditional σ ``1/sqrt(N_kk)`` (a lower bound of the marginal
    one, so the test is conservative).  σ of a camera-side unknown: the conditional σ, and when
    that test nearly passes, the marginal σ from the Cholesky factor of the (damped) reduced
    system of the step (strongly correlated self-calibration parameters have marginal σ many
    times their conditional σ).
    """
    sc, spp = model.conditional_sigma(sys)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.abs(dc) / sc if len(dc) else np.zeros(1)
        b = np.where(model.pt_free, np.abs(dp) / spp, 0.0)
    mb = float(np.nanmax(b)) if b.size else 0.0
    ma = float(np.nanmax(a)) if a.size else 0.0
    cf = getattr(model, "_last_chol", None)
    if mb < xtol and xtol <= ma < 1e4 * xtol and cf is not None and len(dc):
        Linv = scipy.linalg.solve_triangular(cf[0], np.eye(len(dc)), lower=True, check_finite=False)
        sm = np.sqrt(np.einsum("ij,ij->j", Linv, Linv))
        ma = float(np.nanmax(np.abs(dc) / sm))
    m = max(ma, mb)
    return m < xtol, m
