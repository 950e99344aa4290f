"""ROM oracles: POD orthonormality/reconstruction, DMD vs PyDMD, projections vs explicit n x n maps."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import dualest  # noqa: F401  (float64)
from dualest.errors import ConfigError, DataError
from dualest.rom import (
    LinearInterpWeights,
    SoftmaxWeights,
    dmd,
    fit_pod,
    fit_polytopic_rom,
    fit_robust_rom,
    leave_one_out_residual_cov,
    make_weights,
    thin_svd,
)


def _linear_trajectories(rng, n=30, T=60, q=3, r_true=6):
    """Trajectories of z_{k+1} = A_i z_k with low-rank structure (oracle data for DMD)."""
    basis, _ = np.linalg.qr(rng.standard_normal((n, r_true)))
    Z = []
    for i in range(q):
        th = 0.1 + 0.05 * i
        blocks = []
        for j in range(r_true // 2):
            c, s = np.cos(th * (j + 1)), np.sin(th * (j + 1))
            blocks.append(0.99 * np.array([[c, -s], [s, c]]))
        Ar = np.zeros((r_true, r_true))
        for j, b in enumerate(blocks):
            Ar[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = b
        x = rng.standard_normal(r_true)
        xs = [x]
        for _ in range(T - 1):
            xs.append(Ar @ xs[-1])
        Z.append(np.array(xs) @ basis.T)
    return np.array(Z), basis


@settings(max_examples=25, deadline=None)
@given(
    T=st.integers(5, 40),
    n=st.integers(3, 40),
    seed=st.integers(0, 2**31 - 1),
    method=st.sampled_from(["svd", "gram"]),
)
def test_pod_orthonormal_and_reconstructs_to_truncation_error(T, n, seed, method):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((T, n))
    rank = max(1, min(T, n) // 2)
    svd = thin_svd(X, rank, method)
    np.testing.assert_allclose(svd.U.T @ svd.U, np.eye(rank), atol=1e-8)
    s_all = np.linalg.svd(X, compute_uv=False)
    np.testing.assert_allclose(svd.s, s_all[:rank], rtol=1e-7)
    # reconstruction error = energy of the discarded singular values (Eckart-Young)
    resid = X - (X @ svd.U) @ svd.U.T
    np.testing.assert_allclose(np.sum(resid**2), np.sum(s_all[rank:] ** 2), rtol=1e-6, atol=1e-9)


def test_gram_and_svd_agree_on_tall_data():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((50, 3)) @ rng.standard_normal((3, 4000)) + 1e-3 * rng.standard_normal((50, 4000))
    a, b = thin_svd(X, 3, "svd"), thin_svd(X, 3, "gram")
    np.testing.assert_allclose(a.s, b.s, rtol=1e-10)
    np.testing.assert_allclose(np.abs(a.U.T @ b.U), np.eye(3), atol=1e-8)


def test_rank_larger_than_data_is_a_clear_error():
    X = np.random.default_rng(0).standard_normal((5, 8))
    with pytest.raises(ConfigError, match="rank 6 exceeds"):
        thin_svd(X, 6)
    with pytest.raises(ConfigError, match="numerical rank"):
        thin_svd(np.outer(np.arange(1, 6), np.ones(8)), 2)


def test_dmd_eigenvalues_match_pydmd(require):
    pydmd = require("pydmd")
    rng = np.random.default_rng(3)
    Z, _ = _linear_trajectories(rng, q=1)
    Z = Z[0] + 1e-4 * rng.standard_normal(Z[0].shape)
    ours = np.sort_complex(dmd(Z, 6).eigenvalues)
    ref = pydmd.DMD(svd_rank=6, exact=True).fit(Z.T)  # PyDMD wants (space, time)
    theirs = np.sort_complex(np.asarray(ref.eigs))
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12)
    # and they are the true eigenvalues of the generating system (|lambda| = 0.99)
    np.testing.assert_allclose(np.abs(ours), 0.99, atol=1e-3)


def test_robust_and_local_operators_equal_projected_explicit_dmd():
    """A_r = U^T (Y X^+) U, with the pseudo-inverse formed explicitly at small n."""
    rng = np.random.default_rng(4)
    Z, _ = _linear_trajectories(rng, n=20, T=40, q=3)
    Z = Z + 1e-3 * rng.standard_normal(Z.shape)
    r = 6
    rob = fit_robust_rom(Z, r, "svd")
    X = np.concatenate([z[:-1] for z in Z]).T
    Y = np.concatenate([z[1:] for z in Z]).T
    Ux, sx, Vxt = np.linalg.svd(X, full_matrices=False)
    Xpinv_r = Vxt[:r].T @ np.diag(1 / sx[:r]) @ Ux[:, :r].T
    A_full = Y @ Xpinv_r
    np.testing.assert_allclose(rob.A, rob.U.T @ A_full @ rob.U, atol=1e-10)
    poly = fit_polytopic_rom(Z, [0.0, 0.5, 1.0], r, local_rank=r, basis=rob.U)
    for i, z in enumerate(Z):
        Ui, si, Vit = np.linalg.svd(z[:-1].T, full_matrices=False)
        Ai = z[1:].T @ Vit[:r].T @ np.diag(1 / si[:r]) @ Ui[:, :r].T
        np.testing.assert_allclose(poly.operators[i], rob.U.T @ Ai @ rob.U, atol=1e-10)


def test_polytopic_operator_at_training_points_is_nearly_the_local_one():
    rng = np.random.default_rng(5)
    Z, _ = _linear_trajectories(rng, n=20, T=40, q=3)
    poly = fit_polytopic_rom(Z, [0.0, 0.5, 1.0], 6)
    for i, p in enumerate([0.0, 0.5, 1.0]):
        w = np.asarray(poly.weights_at(p))
        assert w[i] > 0.99
        np.testing.assert_allclose(np.asarray(poly.operator(p)), np.tensordot(w, poly.operators, 1), atol=1e-14)


def test_leave_one_out_residuals_exceed_own_residuals():
    rng = np.random.default_rng(6)
    Z, _ = _linear_trajectories(rng, n=20, T=60, q=4)
    poly = fit_polytopic_rom(Z, [0.0, 1 / 3, 2 / 3, 1.0], 6)
    assert np.trace(leave_one_out_residual_cov(poly, Z)) > 100 * np.trace(poly.Q)


@settings(max_examples=50, deadline=None)
@given(p=st.floats(0, 1), eps=st.sampled_from([1e-2, 0.1, 1.0]), kind=st.sampled_from(["softmax", "linear"]))
def test_weights_sum_to_one_and_order_by_distance(p, eps, kind):
    """Sum to one, and at any p a closer center never gets a smaller weight.

    (Hypothesis found that the stronger reading, "w_i(p) grows as p moves towards
    p_i", is false for the paper's softmax weights once other centers lie in
    between: at p = 0.75, moving p towards p_1 = 0 lowers w_1.)
    """
    import jax.numpy as jnp

    centers = jnp.array([0.0, 0.2, 0.5, 0.8, 1.0])
    wf = make_weights(kind, **({"eps": eps} if kind == "softmax" else {}))
    w = np.asarray(wf(p, centers, 1.0))
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-12)
    d = np.abs(p - np.asarray(centers))
    # (hat functions give zero weight to non-neighbours, so ordering is a softmax property)
    for i in (range(len(d)) if kind == "softmax" else []):
        for j in range(len(d)):
            if d[i] < d[j]:
                assert w[i] >= w[j] - 1e-15
    # and between its neighbours, w_i grows as p approaches p_i
    c = np.asarray(centers)
    i = int(np.argmin(d))
    closer = p + 0.5 * (c[i] - p)
    assert np.asarray(wf(closer, centers, 1.0))[i] >= w[i] - 1e-12


def test_softmax_weights_match_the_paper_formula():
    import jax.numpy as jnp

    centers = np.array([0.2, 0.5, 0.8])
    for p in (0.0, 0.3, 0.35, 0.65, 1.0):
        l = 1.0 / (1e-2 + np.abs(p - centers) / 1.0)
        ref = np.exp(l - l.max()) / np.exp(l - l.max()).sum()
        np.testing.assert_allclose(np.asarray(SoftmaxWeights(1e-2)(p, jnp.asarray(centers), 1.0)), ref, rtol=1e-12)


def test_linear_weights_interpolate():
    import jax.numpy as jnp

    w = np.asarray(LinearInterpWeights()(0.35, jnp.array([0.2, 0.4, 0.6]), 0.4))
    np.testing.assert_allclose(w, [0.25, 0.75, 0.0], atol=1e-14)


def test_bad_training_input_is_rejected():
    rng = np.random.default_rng(0)
    Z = rng.standard_normal((3, 10, 5))
    with pytest.raises(DataError, match="finite"):
        fit_polytopic_rom(Z, [0.0, np.nan, 1.0], 2)
    with pytest.raises(DataError, match="distinct"):
        fit_polytopic_rom(Z, [1.0, 1.0, 1.0], 2)
    bad = Z.copy()
    bad[1, 3, 2] = np.nan
    with pytest.raises(DataError, match="non-finite"):
        fit_pod(bad, 2)
    with pytest.raises(DataError, match="unequal"):
        fit_pod([Z[0], Z[1][:5]], 2)
    with pytest.raises(ConfigError, match="unknown weight function"):
        make_weights("cubic")
