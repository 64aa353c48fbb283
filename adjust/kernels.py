"""Compiled loops of the adjustment (Numba): normal-equation assembly, the Schur complement over
the points, back-substitution and the marginal point covariances.

These are the sparse parts of the adjustment, where the work per point is a few small blocks
whose rows are scattered over the camera side.  In vectorised numpy they either waste most of
their arithmetic on zeros (a dense ``W`` chunk times its transpose) or their time on temporary
arrays; here each point's blocks are formed in the rows it touches only.

Layout (the solver's :class:`adjust.solver._Model`, in model order, observations sorted by
image): per observation ``o`` its point ``pt[o]``, the global camera-side column of each of its
``q`` camera-side Jacobian columns ``gidx[o]`` (−1: fixed, the column is skipped), the whitened
residual ``r[o]`` (2,), camera-side Jacobian ``Jc[o]`` (2, q), point Jacobian ``JX[o]`` (2, 3)
and ``W`` block ``Wb[o] = Jc[o]ᵀ JX[o]`` (q, 3).  ``pt_ptr`` (K + 1,) and ``pt_obs`` (n,): the
observations of point ``k`` are ``pt_obs[pt_ptr[k]:pt_ptr[k + 1]]`` (CSR by point).

``ext`` (K, e, 3), optional extra rows of ``B`` per point at the camera-side indices
``nc .. nc + e − 1`` (the free network's inner constraints ``Gᵀ``: ``B = [W; Gᵀ]``); ``e = 0``
for a control datum.

Every kernel but :func:`accumulate` returns new arrays and leaves its arguments alone;
``accumulate`` writes into and adds to the arrays it is given (the solver calls it once per
run of observations into one set of normal equations).  Compiled on first use and cached next
to this file (``cache=True``); :func:`warm_up` compiles them all at once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["accumulate", "schur_lower", "wt_times", "point_covariances", "point_csr", "warm_up"]


def point_csr(pt: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """``(pt_ptr (K + 1,), pt_obs (n,))``: the observations grouped by point (stable order)."""
    pt = np.asarray(pt, dtype=np.int64)
    pt_obs = np.argsort(pt, kind="stable").astype(np.int64)
    pt_ptr = np.zeros(K + 1, dtype=np.int64)
    np.cumsum(np.bincount(pt, minlength=K), out=pt_ptr[1:])
    return pt_ptr, pt_obs


@njit(cache=True, nogil=True)
def accumulate(
    o: np.ndarray,
    r: np.ndarray,
    JX: np.ndarray,
    Jeo: np.ndarray,
    Jp: np.ndarray,
    W: np.ndarray,
    pt: np.ndarray,
    pt_free: np.ndarray,
    gidx: np.ndarray,
    r_all: np.ndarray,
    Jc_all: np.ndarray,
    JX_all: np.ndarray,
    Wb: np.ndarray,
    gc: np.ndarray,
    V: np.ndarray,
    gp: np.ndarray,
) -> None:
    """Whiten one run of observations and add it to the normal equations (in place).

    ``o`` (m,): the run's observations (model order); ``r`` (m, 2) px, ``JX`` (m, 2, 3),
    ``Jeo`` (m, 2, 6), ``Jp`` (m, 2, P) its unwhitened residuals and Jacobians; ``W`` (n, 2, 2)
    each observation's whitening matrix (``Wᵀ W = Σ⁻¹``; an off-diagonal 0 is skipped, so
    ``I / σ`` gives exactly the scalar weighting), ``pt`` (n,), ``pt_free`` (K, 3) the free point axes, ``gidx`` (n, q) (−1:
    fixed or no such column, q ≥ 6 + P).  Writes rows ``o`` of ``r_all`` (n, 2), ``Jc_all``
    (n, 2, q) (fixed columns zero), ``JX_all`` (n, 2, 3) (fixed axes zero) and ``Wb`` (n, q, 3)
    ``= Jcᵀ JX``; adds ``Jcᵀ r`` to ``gc`` (nc,) and per point ``JXᵀ JX`` to ``V`` (K, 3, 3),
    ``JXᵀ r`` to ``gp`` (K, 3).  (The camera block U is a Gram matrix per image, by BLAS.)
    """
    m = len(o)
    q = gidx.shape[1]
    for t in range(m):
        oo = o[t]
        k = pt[oo]
        w00, w01, w10, w11 = W[oo, 0, 0], W[oo, 0, 1], W[oo, 1, 0], W[oo, 1, 1]
        r0 = r[t, 0] * w00
        r1 = r[t, 1] * w11
        if w01 != 0.0:
            r0 += w01 * r[t, 1]
        if w10 != 0.0:
            r1 += w10 * r[t, 0]
        r_all[oo, 0] = r0
        r_all[oo, 1] = r1
        for a in range(3):
            f = 1.0 if pt_free[k, a] else 0.0
            x0 = JX[t, 0, a] * w00
            x1 = JX[t, 1, a] * w11
            if w01 != 0.0:
                x0 += w01 * JX[t, 1, a]
            if w10 != 0.0:
                x1 += w10 * JX[t, 0, a]
            JX_all[oo, 0, a] = x0 * f
            JX_all[oo, 1, a] = x1 * f
        for a in range(3):
            xa0, xa1 = JX_all[oo, 0, a], JX_all[oo, 1, a]
            gp[k, a] += xa0 * r0 + xa1 * r1
            for b in range(3):
                V[k, a, b] += xa0 * JX_all[oo, 0, b] + xa1 * JX_all[oo, 1, b]
        for j in range(q):
            g = gidx[oo, j]
            if g < 0:
                c0 = 0.0
                c1 = 0.0
            else:
                if j < 6:
                    u0, u1 = Jeo[t, 0, j], Jeo[t, 1, j]
                else:
                    u0, u1 = Jp[t, 0, j - 6], Jp[t, 1, j - 6]
                c0 = u0 * w00
                c1 = u1 * w11
                if w01 != 0.0:
                    c0 += w01 * u1
                if w10 != 0.0:
                    c1 += w10 * u0
            Jc_all[oo, 0, j] = c0
            Jc_all[oo, 1, j] = c1
            if g >= 0:
                gc[g] += c0 * r0 + c1 * r1
            for a in range(3):
                Wb[oo, j, a] = c0 * JX_all[oo, 0, a] + c1 * JX_all[oo, 1, a]


@njit(cache=True, nogil=True)
def _point_rows(k, Wb, gidx, pt_ptr, pt_obs, ext, nc, slot, rows, Wk):
    """Gather point ``k``'s rows of ``B``: fills ``rows[:nr]`` (global indices, first use order)
    and ``Wk[:nr]`` (the summed 3-vectors); returns ``nr``.  ``slot`` (nc,) is −1 on entry and
    on exit (scratch: the local row of each global camera-side index)."""
    q = gidx.shape[1]
    nr = 0
    for t in range(pt_ptr[k], pt_ptr[k + 1]):
        o = pt_obs[t]
        for j in range(q):
            g = gidx[o, j]
            if g < 0:
                continue
            s = slot[g]
            if s < 0:
                s = nr
                slot[g] = nr
                rows[nr] = g
                Wk[nr, 0] = 0.0
                Wk[nr, 1] = 0.0
                Wk[nr, 2] = 0.0
                nr += 1
            Wk[s, 0] += Wb[o, j, 0]
            Wk[s, 1] += Wb[o, j, 1]
            Wk[s, 2] += Wb[o, j, 2]
    for i in range(nr):
        slot[rows[i]] = -1
    for j in range(ext.shape[1]):
        rows[nr] = nc + j
        Wk[nr, 0] = ext[k, j, 0]
        Wk[nr, 1] = ext[k, j, 1]
        Wk[nr, 2] = ext[k, j, 2]
        nr += 1
    return nr


def _max_rows(gidx, pt_ptr, ext):
    counts = np.diff(pt_ptr)
    return int(counts.max(initial=0)) * gidx.shape[1] + ext.shape[1]


@njit(cache=True, nogil=True)
def _schur_lower(Wb, gidx, pt_ptr, pt_obs, Vinv, gp, ext, nc, max_rows):
    K = len(pt_ptr) - 1
    na = nc + ext.shape[1]
    A = np.zeros((na, na))
    h = np.zeros(na)
    slot = -np.ones(nc, dtype=np.int64)
    rows = np.empty(max_rows, dtype=np.int64)
    Wk = np.empty((max_rows, 3))
    Yk = np.empty((max_rows, 3))
    for k in range(K):
        nr = _point_rows(k, Wb, gidx, pt_ptr, pt_obs, ext, nc, slot, rows, Wk)
        v00, v01, v02 = Vinv[k, 0, 0], Vinv[k, 0, 1], Vinv[k, 0, 2]
        v10, v11, v12 = Vinv[k, 1, 0], Vinv[k, 1, 1], Vinv[k, 1, 2]
        v20, v21, v22 = Vinv[k, 2, 0], Vinv[k, 2, 1], Vinv[k, 2, 2]
        # V⁻¹ g_p of this point
        u0 = v00 * gp[k, 0] + v01 * gp[k, 1] + v02 * gp[k, 2]
        u1 = v10 * gp[k, 0] + v11 * gp[k, 1] + v12 * gp[k, 2]
        u2 = v20 * gp[k, 0] + v21 * gp[k, 1] + v22 * gp[k, 2]
        for i in range(nr):
            w0, w1, w2 = Wk[i, 0], Wk[i, 1], Wk[i, 2]
            Yk[i, 0] = w0 * v00 + w1 * v10 + w2 * v20
            Yk[i, 1] = w0 * v01 + w1 * v11 + w2 * v21
            Yk[i, 2] = w0 * v02 + w1 * v12 + w2 * v22
            h[rows[i]] += w0 * u0 + w1 * u1 + w2 * u2
        for i in range(nr):
            ri = rows[i]
            y0, y1, y2 = Yk[i, 0], Yk[i, 1], Yk[i, 2]
            for j in range(i + 1):
                A[ri, rows[j]] += y0 * Wk[j, 0] + y1 * Wk[j, 1] + y2 * Wk[j, 2]
    return A, h


def schur_lower(
    Wb: np.ndarray,
    gidx: np.ndarray,
    pt_ptr: np.ndarray,
    pt_obs: np.ndarray,
    Vinv: np.ndarray,
    gp: np.ndarray,
    ext: np.ndarray,
    nc: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``(A, h)``: ``B V⁻¹ Bᵀ = A + Aᵀ − diag(A)`` (na, na), ``na = nc + e``, and ``h = B V⁻¹ g_p``
    (na,).  Each point adds the lower triangle of its block in its own row order, so ``A`` holds
    every product once (on either side of the diagonal)."""
    return _schur_lower(Wb, gidx, pt_ptr, pt_obs, Vinv, gp, ext, nc, _max_rows(gidx, pt_ptr, ext))


@njit(cache=True, nogil=True)
def wt_times(Wb: np.ndarray, gidx: np.ndarray, pt: np.ndarray, dc: np.ndarray, K: int) -> np.ndarray:
    """``Wᵀ dc`` (K, 3): Wb (n, q, 3), gidx (n, q), pt (n,), dc (nc,)."""
    n, q = gidx.shape
    out = np.zeros((K, 3))
    for o in range(n):
        k = pt[o]
        for j in range(q):
            g = gidx[o, j]
            if g >= 0:
                d = dc[g]
                out[k, 0] += Wb[o, j, 0] * d
                out[k, 1] += Wb[o, j, 1] * d
                out[k, 2] += Wb[o, j, 2] * d
    return out


@njit(cache=True, nogil=True)
def _point_covariances(Wb, gidx, pt_ptr, pt_obs, Vinv, ext, Qa, Jc, JX, nc, max_rows):
    K = len(pt_ptr) - 1
    n, q = gidx.shape
    Qpp = np.empty((K, 3, 3))
    hat = np.zeros((n, 2))
    slot = -np.ones(nc, dtype=np.int64)
    rows = np.empty(max_rows, dtype=np.int64)
    Wk = np.empty((max_rows, 3))
    Yk = np.empty((max_rows, 3))
    Tk = np.empty((max_rows, 3))
    for k in range(K):
        nr = _point_rows(k, Wb, gidx, pt_ptr, pt_obs, ext, nc, slot, rows, Wk)
        for i in range(nr):
            for a in range(3):
                Yk[i, a] = Wk[i, 0] * Vinv[k, 0, a] + Wk[i, 1] * Vinv[k, 1, a] + Wk[i, 2] * Vinv[k, 2, a]
        # T = Qa[rows, rows] Y: the rows of Qa B V⁻¹ that this point touches
        for i in range(nr):
            ri = rows[i]
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            for j in range(nr):
                qv = Qa[ri, rows[j]]
                t0 += qv * Yk[j, 0]
                t1 += qv * Yk[j, 1]
                t2 += qv * Yk[j, 2]
            Tk[i, 0] = t0
            Tk[i, 1] = t1
            Tk[i, 2] = t2
        for a in range(3):
            for b in range(3):
                s = Vinv[k, a, b]
                for i in range(nr):
                    s += Yk[i, a] * Tk[i, b]
                Qpp[k, a, b] = s
        for a in range(3):  # symmetric to rounding
            for b in range(a):
                m = 0.5 * (Qpp[k, a, b] + Qpp[k, b, a])
                Qpp[k, a, b] = m
                Qpp[k, b, a] = m
        # hat diagonal, point terms: JX Qpp JXᵀ − 2 Jc T[g] JXᵀ (Q_cp = −T); local rows of g
        for i in range(nr):
            if rows[i] < nc:
                slot[rows[i]] = i
        for t in range(pt_ptr[k], pt_ptr[k + 1]):
            o = pt_obs[t]
            for e in range(2):
                x0, x1, x2 = JX[o, e, 0], JX[o, e, 1], JX[o, e, 2]
                s = 0.0
                for a in range(3):
                    s += JX[o, e, a] * (Qpp[k, a, 0] * x0 + Qpp[k, a, 1] * x1 + Qpp[k, a, 2] * x2)
                c = 0.0
                for j in range(q):
                    g = gidx[o, j]
                    if g >= 0:
                        li = slot[g]
                        c += Jc[o, e, j] * (Tk[li, 0] * x0 + Tk[li, 1] * x1 + Tk[li, 2] * x2)
                hat[o, e] += s - 2.0 * c
        for i in range(nr):
            if rows[i] < nc:
                slot[rows[i]] = -1
    return Qpp, hat


def point_covariances(
    Wb: np.ndarray,
    gidx: np.ndarray,
    pt_ptr: np.ndarray,
    pt_obs: np.ndarray,
    Vinv: np.ndarray,
    ext: np.ndarray,
    Qa: np.ndarray,
    Jc: np.ndarray,
    JX: np.ndarray,
    nc: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Marginal point cofactors and the point terms of the hat-matrix diagonal.

    ``Qa`` (na, na): the inverse of the (bordered) reduced system.  Returns ``Qpp`` (K, 3, 3)
    ``= V_k⁻¹ + (B V⁻¹)_kᵀ Qa (B V⁻¹)_k`` and ``hat`` (n, 2) ``= JX Qpp JXᵀ + 2 Jc Q_cp JXᵀ``
    per residual row, with ``Q_cp = −(Qa B V⁻¹)[:nc]`` the camera–point cross cofactor (the
    camera term ``Jc Qcc Jcᵀ`` is the solver's).
    """
    return _point_covariances(
        Wb, gidx, pt_ptr, pt_obs, Vinv, ext, Qa, Jc, JX, nc, _max_rows(gidx, pt_ptr, ext)
    )


def warm_up() -> None:
    """Compile (or load from the cache) every kernel on a tiny layout: call it in a parent
    process before starting workers, so that they load the cache instead of compiling at once."""
    n, q, K, nc = 4, 8, 2, 16
    pt = np.array([0, 1, 0, 1], dtype=np.int64)
    gidx = np.tile(np.arange(q, dtype=np.int64), (n, 1))
    gidx[2:, :6] += 8
    gidx[:, 7] = -1
    r, JX = np.ones((n, 2)), np.ones((n, 2, 3))
    Jeo, Jp = np.ones((n, 2, 6)), np.ones((n, 2, q - 6))
    out = (
        np.empty((n, 2)),
        np.empty((n, 2, q)),
        np.empty((n, 2, 3)),
        np.empty((n, q, 3)),
        np.zeros(nc),
        np.zeros((K, 3, 3)),
        np.zeros((K, 3)),
    )
    W = np.tile(np.eye(2), (n, 1, 1))
    accumulate(np.arange(n, dtype=np.int64), r, JX, Jeo, Jp, W, pt, np.ones((K, 3), bool), gidx, *out)
    ptr, order = point_csr(pt, K)
    Vinv = np.tile(np.eye(3), (K, 1, 1))
    for e in (0, 7):
        ext = np.zeros((K, e, 3))
        schur_lower(out[3], gidx, ptr, order, Vinv, np.zeros((K, 3)), ext, nc)
        point_covariances(out[3], gidx, ptr, order, Vinv, ext, np.eye(nc + e), out[1], out[2], nc)
    wt_times(out[3], gidx, pt, np.zeros(nc), K)
