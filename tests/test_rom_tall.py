"""The tall ROM fit (dualest.rom.tall, one Gram matrix) equals the SVD fit; local DMD eigenvalues equal PyDMD's."""

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest.rom import fit_models
from dualest.data import TrajectorySet
from dualest.errors import ConfigError


def synthetic(n=1500, q=4, T=151, K=10, noise=1e-3, seed=0):
    """Low-rank oscillations with parameter-dependent frequencies, plus noise; (q, T, n)."""
    rng = np.random.default_rng(seed)
    Phi = np.linalg.qr(rng.standard_normal((n, 2 * K)))[0]
    amp = np.exp(-np.arange(K) / 3.0)
    ps = np.linspace(0.0, 1.0, q)
    t = np.arange(T)
    Z = np.empty((q, T, n))
    for i, p in enumerate(ps):
        om = 0.05 * (1 + np.arange(K)) * (1 + 0.2 * p)
        C = np.concatenate([amp[:, None] * np.cos(om[:, None] * t), amp[:, None] * np.sin(om[:, None] * t)])
        Z[i] = (Phi @ C).T + noise * rng.standard_normal((T, n))
    return TrajectorySet(Z[::-1], ps[::-1], 1.0)  # unsorted on purpose


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.mark.parametrize("rank,local_rank", [(8, None), (10, 6)])
def test_gram_fit_equals_the_svd_fit(rank, local_rank):
    ts = synthetic()
    ref = fit_models(ts, rank, local_rank=local_rank, method="svd")
    got, info = fit_models(ts, rank, local_rank=local_rank, method="gram", return_info=True)
    assert rel(got.robust.U, ref.robust.U) < 1e-10
    assert rel(got.robust.A, ref.robust.A) < 1e-10
    assert rel(got.robust.Q, ref.robust.Q) < 1e-8
    assert rel(got.polytopic.operators, ref.polytopic.operators) < 1e-10
    assert rel(got.polytopic.Q, ref.polytopic.Q) < 1e-8
    np.testing.assert_array_equal(got.polytopic.params, ref.polytopic.params)
    np.testing.assert_allclose(info.singular_values, ref.robust.singular_values, rtol=1e-12)


def test_randomized_fit_is_close_on_low_rank_data():
    ts = synthetic(noise=1e-6)
    ref = fit_models(ts, 8, method="svd")
    got = fit_models(ts, 8, method="randomized")
    assert rel(got.robust.A, ref.robust.A) < 1e-6
    assert rel(got.polytopic.operators, ref.polytopic.operators) < 1e-6
    np.testing.assert_allclose(got.robust.singular_values, ref.robust.singular_values, rtol=1e-8)


def test_local_dmd_eigenvalues_equal_pydmd(require):
    pydmd = require("pydmd")
    ts = synthetic(n=800, q=3, T=121)
    _, info = fit_models(ts, 8, method="gram", return_info=True)
    order = np.argsort(ts.params)
    for i, j in enumerate(order):
        d = pydmd.DMD(svd_rank=8).fit(ts.snapshots[j].T)
        ours = info.local_dmd_eigenvalues[i]
        theirs = np.asarray(d.eigs)
        for lam in theirs:
            assert np.min(np.abs(ours - lam)) < 1e-8


def test_auto_uses_the_svd_fit_for_short_space_and_rejects_bad_options():
    ts = synthetic(n=40, q=3, T=101, K=4)
    ref = fit_models(ts, 6, method="svd")
    got = fit_models(ts, 6)
    np.testing.assert_array_equal(got.robust.A, ref.robust.A)
    with pytest.raises(ConfigError, match="method"):
        fit_models(ts, 6, method="qr")
    with pytest.raises(ConfigError, match="exceeds"):
        fit_models(synthetic(n=200, q=2, T=30, K=2), 40, method="gram")
