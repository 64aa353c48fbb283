"""The compiled point loops (adjust.kernels) against dense linear algebra on random layouts.

Random sparse layouts: observations of random points in random images, each with q
camera-side columns of which some are fixed (−1) or shared between observations (a camera's
intrinsics), optional extra rows per point (a free network's Gᵀ).  The dense side builds W
(na × 3K) explicitly and uses numpy's matrix products; both are float64 sums of the same
products in different orders, so they agree to rounding (observed 1e-15 relative; the test
allows 1e-12).
"""

from __future__ import annotations

import numpy as np
import pytest

from facadebench.adjust import kernels

TOL = 1e-12


def _layout(rng, *, K=40, M=7, n_cam=2, e=0):
    """A random layout: per observation its point, image, camera-side columns (n, q)."""
    n_eo, n_in = 6, 4
    q = n_eo + n_in
    obs = [(k, m) for k in range(K) for m in rng.choice(M, size=rng.integers(2, 5), replace=False)]
    pt = np.array([k for k, _ in obs], dtype=np.int64)
    img = np.array([m for _, m in obs], dtype=np.int64)
    cam_of_img = rng.integers(0, n_cam, size=M)
    nc = M * n_eo + n_cam * n_in
    gidx = np.empty((len(obs), q), dtype=np.int64)
    gidx[:, :n_eo] = img[:, None] * n_eo + np.arange(n_eo)
    gidx[:, n_eo:] = M * n_eo + cam_of_img[img][:, None] * n_in + np.arange(n_in)
    gidx[rng.random(gidx.shape) < 0.15] = -1  # fixed unknowns
    ext = rng.normal(size=(K, e, 3))
    return pt, gidx, nc, ext


def _dense_W(Wb, gidx, pt, nc, K, ext):
    e = ext.shape[1]
    W = np.zeros((nc + e, 3 * K))
    for o in range(len(pt)):
        for j in range(gidx.shape[1]):
            if gidx[o, j] >= 0:
                W[gidx[o, j], 3 * pt[o] : 3 * pt[o] + 3] += Wb[o, j]
    for k in range(K):
        W[nc:, 3 * k : 3 * k + 3] = ext[k]
    return W


def _spd_blocks(rng, K):
    A = rng.normal(size=(K, 3, 3))
    return A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(3)


@pytest.mark.parametrize("e", [0, 7])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_schur_complement_and_back_substitution(seed, e):
    rng = np.random.default_rng(seed)
    pt, gidx, nc, ext = _layout(rng, e=e)
    K = int(pt.max()) + 1
    Wb = rng.normal(size=gidx.shape + (3,))
    Vinv = np.linalg.inv(_spd_blocks(rng, K))
    gp = rng.normal(size=(K, 3))
    ptr, order = kernels.point_csr(pt, K)
    A, h = kernels.schur_lower(Wb, gidx, ptr, order, Vinv, gp, ext, nc)
    W = _dense_W(Wb, gidx, pt, nc, K, ext)
    D = np.zeros((3 * K, 3 * K))
    for k in range(K):
        D[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = Vinv[k]
    BVB = W @ D @ W.T
    got = A + A.T - np.diag(np.diag(A))
    assert np.abs(got - BVB).max() <= TOL * np.abs(BVB).max()
    assert np.abs(h - W @ D @ gp.ravel()).max() <= TOL * np.abs(h).max()
    dc = rng.normal(size=nc)
    wt = kernels.wt_times(Wb, gidx, pt, dc, K)
    ref = (W[:nc].T @ dc).reshape(K, 3)
    assert np.abs(wt - ref).max() <= TOL * np.abs(ref).max()


@pytest.mark.parametrize("e", [0, 7])
def test_point_covariances_are_blocks_of_the_dense_inverse(e):
    """Q_pp = V⁻¹ + (B V⁻¹)ᵀ Qa (B V⁻¹) and the hat diagonal of [Jc JX] against dense products."""
    rng = np.random.default_rng(5 + e)
    pt, gidx, nc, ext = _layout(rng, e=e)
    K = int(pt.max()) + 1
    n, q = gidx.shape
    Jc = rng.normal(size=(n, 2, q)) * (gidx >= 0)[:, None, :]
    JX = rng.normal(size=(n, 2, 3))
    Wb = np.einsum("nej,nea->nja", Jc, JX)
    Vinv = np.linalg.inv(_spd_blocks(rng, K))
    na = nc + e
    Qa = rng.normal(size=(na, na))
    Qa = Qa @ Qa.T / na + np.eye(na)
    ptr, order = kernels.point_csr(pt, K)
    Qpp, hat = kernels.point_covariances(Wb, gidx, ptr, order, Vinv, ext, Qa, Jc, JX, nc)
    W = _dense_W(Wb, gidx, pt, nc, K, ext)
    D = np.zeros((3 * K, 3 * K))
    for k in range(K):
        D[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = Vinv[k]
    BD = W @ D
    Qfull_pp = D + BD.T @ Qa @ BD
    T = Qa @ BD  # Q_cp = −T[:nc]
    for k in range(K):
        ref = Qfull_pp[3 * k : 3 * k + 3, 3 * k : 3 * k + 3]
        assert np.abs(Qpp[k] - ref).max() <= TOL * np.abs(ref).max()
    for o in range(n):
        k = pt[o]
        Jo = np.zeros((2, nc))
        for j in range(q):
            if gidx[o, j] >= 0:
                Jo[:, gidx[o, j]] += Jc[o, :, j]
        cross = -T[:nc, 3 * k : 3 * k + 3]
        ref = np.einsum(
            "ea,ab,eb->e", JX[o], Qfull_pp[3 * k : 3 * k + 3, 3 * k : 3 * k + 3], JX[o]
        ) + 2.0 * np.einsum("ec,ca,ea->e", Jo, cross, JX[o])
        np.testing.assert_allclose(hat[o], ref, rtol=0, atol=TOL * max(1.0, np.abs(ref).max()))


def test_accumulate_whitens_and_sums():
    rng = np.random.default_rng(9)
    pt, gidx, nc, _ = _layout(rng)
    K = int(pt.max()) + 1
    n, q = gidx.shape
    P = q - 6
    r, JX, Jeo, Jp = (rng.normal(size=s) for s in ((n, 2), (n, 2, 3), (n, 2, 6), (n, 2, P)))
    w = rng.uniform(0.5, 2.0, size=n)
    pt_free = rng.random((K, 3)) > 0.2
    out = (
        np.empty((n, 2)),
        np.empty((n, 2, q)),
        np.empty((n, 2, 3)),
        np.empty((n, q, 3)),
        np.zeros(nc),
        np.zeros((K, 3, 3)),
        np.zeros((K, 3)),
    )
    o = np.arange(n, dtype=np.int64)
    half = n // 2  # two runs, as the solver calls it per camera and run
    W = w[:, None, None] * np.eye(2)
    kernels.accumulate(o[:half], r[:half], JX[:half], Jeo[:half], Jp[:half], W, pt, pt_free, gidx, *out)
    kernels.accumulate(o[half:], r[half:], JX[half:], Jeo[half:], Jp[half:], W, pt, pt_free, gidx, *out)
    r_all, Jc_all, JX_all, Wb, gc, V, gp = out
    rw = r * w[:, None]
    Jc = np.concatenate([Jeo, Jp], axis=2) * w[:, None, None] * (gidx >= 0)[:, None, :]
    JXw = JX * w[:, None, None] * pt_free[pt][:, None, :]
    np.testing.assert_allclose(r_all, rw, rtol=1e-15)
    np.testing.assert_allclose(Jc_all, Jc, rtol=1e-15)
    np.testing.assert_allclose(JX_all, JXw, rtol=1e-15)
    np.testing.assert_allclose(Wb, np.einsum("nej,nea->nja", Jc, JXw), rtol=1e-13, atol=1e-14)
    gref = np.zeros(nc)
    np.add.at(gref, gidx[gidx >= 0], np.einsum("nej,ne->nj", Jc, rw)[gidx >= 0])
    np.testing.assert_allclose(gc, gref, rtol=1e-12, atol=1e-13)
    Vref = np.zeros((K, 3, 3))
    np.add.at(Vref, pt, np.einsum("nea,neb->nab", JXw, JXw))
    np.testing.assert_allclose(V, Vref, rtol=1e-12, atol=1e-13)
    gpref = np.zeros((K, 3))
    np.add.at(gpref, pt, np.einsum("nea,ne->na", JXw, rw))
    np.testing.assert_allclose(gp, gpref, rtol=1e-12, atol=1e-13)


def test_accumulate_whitens_with_a_2x2_matrix():
    # issue 16: an anisotropic observation is whitened by its upper-triangular W (W^T W =
    # inverse covariance): the kernel's rows are W r, W Jc, W JX (to rounding, 1e-15 relative)
    rng = np.random.default_rng(11)
    pt, gidx, nc, _ = _layout(rng)
    K = int(pt.max()) + 1
    n, q = gidx.shape
    r, JX, Jeo, Jp = (rng.normal(size=s) for s in ((n, 2), (n, 2, 3), (n, 2, 6), (n, 2, q - 6)))
    W = np.zeros((n, 2, 2))
    W[:, 0, 0], W[:, 1, 1] = rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    W[:, 0, 1] = rng.uniform(-1.0, 1.0, n)
    pt_free = rng.random((K, 3)) > 0.2
    out = (
        np.empty((n, 2)),
        np.empty((n, 2, q)),
        np.empty((n, 2, 3)),
        np.empty((n, q, 3)),
        np.zeros(nc),
        np.zeros((K, 3, 3)),
        np.zeros((K, 3)),
    )
    kernels.accumulate(np.arange(n, dtype=np.int64), r, JX, Jeo, Jp, W, pt, pt_free, gidx, *out)
    r_all, Jc_all, JX_all, Wb, gc, V, gp = out
    rw = np.einsum("nij,nj->ni", W, r)
    Jc = np.einsum("nij,njq->niq", W, np.concatenate([Jeo, Jp], axis=2)) * (gidx >= 0)[:, None, :]
    JXw = np.einsum("nij,nja->nia", W, JX) * pt_free[pt][:, None, :]
    np.testing.assert_allclose(r_all, rw, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(Jc_all, Jc, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(JX_all, JXw, rtol=1e-14, atol=1e-15)
    Vref = np.zeros((K, 3, 3))
    np.add.at(Vref, pt, np.einsum("nea,neb->nab", JXw, JXw))
    np.testing.assert_allclose(V, Vref, rtol=1e-12, atol=1e-13)
