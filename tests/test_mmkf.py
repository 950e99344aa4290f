"""The multiple-model KF bank (MMKF, a baseline beside the paper's estimators) on both engines.

Oracle: the bank's equations written out below in plain NumPy loops (:func:`numpy_mmkf`), independent
of both engines; then the special cases (one model = its KF, data from one node, a switch of node that
only the probability floor lets the bank follow), the online steps and the spec's validation.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import online
from dualest.errors import ConfigError, DataError
from dualest.estimators import numba as nb
from dualest.estimators.numba.structs import MMKFArgs
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import SoftmaxWeights

from _shared import adaptive_params
from test_numba_equivalence import assert_close, random_problem

SPEC = est.multiple_model_kf()


def numpy_mmkf(params, ys, floor=est.MMKF_PROB_FLOOR):
    """The MMKF's equations, one model and one step at a time: returns (x, x_var, p, p_var, nis, n, innovation)
    per step and the final (means, covs, probabilities)."""
    A = np.asarray(params.operators, dtype=float)
    c = np.asarray(params.centers, dtype=float)
    Q, H, R = (np.asarray(a, dtype=float) for a in (params.Q, params.H, params.R))
    q, r = A.shape[0], A.shape[1]
    means = [np.asarray(params.m0, dtype=float).copy() for _ in range(q)]
    covs = [np.asarray(params.P0, dtype=float).copy() for _ in range(q)]
    mu = np.full(q, 1.0 / q)
    out = []
    for y in ys:
        rep = [s for s in range(len(y)) if np.isfinite(y[s])]
        k = len(rep)
        Hk, Rk, yk = H[rep], R[np.ix_(rep, rep)], y[rep]
        loglik = np.zeros(q)
        nus, Ss = [], []
        for i in range(q):
            m = A[i] @ means[i]
            P = A[i] @ covs[i] @ A[i].T + Q
            if k:
                nu = yk - Hk @ m
                S = Hk @ P @ Hk.T + Rk
                K = P @ Hk.T @ np.linalg.inv(S)
                m = m + K @ nu
                IKH = np.eye(r) - K @ Hk
                P = IKH @ P @ IKH.T + K @ Rk @ K.T
                loglik[i] = -0.5 * (nu @ np.linalg.solve(S, nu) + np.log(np.linalg.det(S)) + k * np.log(2 * np.pi))
                nus.append(nu)
                Ss.append(S)
            means[i], covs[i] = m, P
        inn = np.zeros(len(y))
        nis = 0.0
        if k:
            nu = sum(mu[i] * nus[i] for i in range(q))
            S = sum(mu[i] * (Ss[i] + np.outer(nu - nus[i], nu - nus[i])) for i in range(q))
            nis = nu @ np.linalg.solve(S, nu)
            inn[rep] = nu
            post = mu * np.exp(loglik - loglik.max())
            post /= post.sum()
            post = np.maximum(post, floor / q)
            mu = post / post.sum()
        x = sum(mu[i] * means[i] for i in range(q))
        x_var = sum(mu[i] * (np.diag(covs[i]) + (means[i] - x) ** 2) for i in range(q))
        p = mu @ c
        out.append((x, x_var, p, mu @ (c - p) ** 2, nis, k, inn))
    fields = [np.array([o[j] for o in out]) for j in range(7)]
    return est.Estimate(*fields), (np.array(means), np.array(covs), mu)


def run_numba(params, ys, **kw):
    return nb.run(est.engine.prepare(SPEC, params, batch=1), ys[None], threads=1, **kw)


def compare(a: est.Estimate, b: est.Estimate, tol, what=""):
    for f in est.Estimate._fields:
        assert_close(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), tol, f"{what}{f}")


def simulate(params, A_seq, seed):
    """Measurements of ``x_k = A_k x_{k-1} + w``, ``y = H x + v`` with the params' Q, R."""
    rng = np.random.default_rng(seed)
    Lq, Lr = np.linalg.cholesky(np.asarray(params.Q)), np.linalg.cholesky(np.asarray(params.R))
    H = np.asarray(params.H)
    x = rng.standard_normal(H.shape[1])
    ys = []
    for A in A_seq:
        x = A @ x + Lq @ rng.standard_normal(len(x))
        ys.append(H @ x + Lr @ rng.standard_normal(H.shape[0]))
    return np.array(ys)


# --------------------------------------------------------------------------- the equations


def test_both_engines_equal_the_numpy_equations_with_missing_sensors():
    params, ys = random_problem(1, r=4, m=3, q=3, T=60)  # 15% missing values, step 5 with no sensor at all
    ref, (means, covs, mu) = numpy_mmkf(params, ys)
    jx = est.run(SPEC, params, ys[None], engine="jax")
    res = run_numba(params, ys)
    compare(est.Estimate(*(f[0] for f in jx)), ref, 1e-9, "jax ")
    compare(est.Estimate(*(f[0] for f in res.estimates)), ref, 1e-9, "numba ")
    compare(est.Estimate(*(f[0] for f in res.estimates)), est.Estimate(*(f[0] for f in jx)), 1e-9, "numba-jax ")
    assert_close(res.final.means[0], means, 1e-9, "means")
    assert_close(res.final.covs[0], covs, 1e-9, "covs")
    assert_close(np.exp(res.final.logp[0]), mu, 1e-9, "probabilities")
    assert ref.n_reported[5] == 0 and jx.nis[0, 5] == 0.0 and np.all(jx.innovation[0, 5] == 0.0)
    assert (ref.n_reported < 3).sum() > 10  # the missing-sensor path is exercised
    # and so is the floor: a model at the floor (after the renormalisation: floor / (1 + q floor) at least)
    floor = est.MMKF_PROB_FLOOR / 3
    assert floor / (1 + 3 * floor) - 1e-15 <= mu.min() <= floor


def test_batches_and_threads_equal_one_sequence_at_a_time():
    params, ys = random_problem(2, r=3, m=2, q=4, T=40)
    Ys = np.stack([ys, ys[::-1], np.where(np.isnan(ys), 0.3, np.nan)])
    one = [run_numba(params, y).estimates for y in Ys]
    many = est.run(SPEC, params, Ys, engine="numba", threads=3)
    for b in range(3):
        for f in est.Estimate._fields:
            np.testing.assert_array_equal(getattr(many, f)[b], getattr(one[b], f)[0])


def test_one_model_is_the_kalman_filter_on_that_operator():
    params, ys = random_problem(3, r=4, m=3, q=3, T=50)
    one = params._replace(operators=params.operators[1:2], centers=params.centers[1:2])
    kp = est.KFParams(params.operators[1], params.Q, params.H, params.R, params.m0, params.P0, params.centers[1])
    kf = est.run(est.rrom_kf(), kp, ys[None], engine="numba")
    for engine in ("numba", "jax"):
        bank = est.run(SPEC, one, ys[None], engine=engine)
        compare(bank, kf, 1e-12, f"{engine} ")
    # two identical models: the same KF, at the mean of their parameters
    twin = params._replace(operators=jnp.stack([params.operators[1]] * 2), centers=params.centers[1:])
    bank = est.run(SPEC, twin, ys[None], engine="numba")
    compare(bank._replace(p=kf.p, p_var=kf.p_var), kf, 1e-12, "twin ")
    np.testing.assert_allclose(bank.p, float(np.mean(params.centers[1:])), rtol=0, atol=1e-12)
    np.testing.assert_allclose(bank.p_var, float(np.var(params.centers[1:])), rtol=0, atol=1e-12)


def test_data_of_one_node_give_that_node_probability_one_and_its_parameter():
    params = adaptive_params(4, r=3, m=2)  # nodes at 1.0, 1.7, 2.6, 4.0
    ys = simulate(params, [np.asarray(params.operators[2])] * 200, seed=1)
    res = run_numba(params, ys)
    mu = np.exp(res.final.logp[0])
    assert mu[2] > 1 - 3 * est.MMKF_PROB_FLOOR / 4 - 1e-12  # every other model at the floor
    assert abs(res.estimates.p[0, -1] - 2.6) < 1e-3 and res.estimates.p_var[0, -1] < 1e-3
    # the estimate is then that node's KF
    kp = est.KFParams(params.operators[2], params.Q, params.H, params.R, params.m0, params.P0, params.centers[2])
    kf = est.run(est.rrom_kf(), kp, ys[None], engine="numba")
    np.testing.assert_allclose(res.estimates.x[0, -50:], kf.x[0, -50:], rtol=0, atol=1e-3)


def test_the_probability_floor_lets_the_bank_follow_a_switch_of_node():
    params = adaptive_params(5, r=3, m=2)
    A = np.asarray(params.operators)
    T1 = 150
    ys = simulate(params, [A[0]] * T1 + [A[2]] * 80, seed=2)
    prep = est.engine.prepare(SPEC, params, batch=1)
    assert prep.flags.log_floor == pytest.approx(math.log(est.MMKF_PROB_FLOOR / 4))
    p = nb.run(prep, ys[None], threads=1).estimates.p[0]
    assert np.all(np.abs(p[T1 - 50 : T1] - 1.0) < 0.01)  # node 0 before the switch
    near = np.abs(p[T1:] - 2.6) < 0.01
    assert near[:10].any() and near[20:].all()  # at node 2 within 10 steps, and stays there
    # without the floor the bank is stuck at node 0: it never lets node 2 come back
    stuck = nb.run(prep._replace(flags=MMKFArgs(-np.inf)), ys[None], threads=1).estimates.p[0]
    assert not (np.abs(stuck[T1 : T1 + 40] - 2.6) < 0.01).any()


# --------------------------------------------------------------------------- online steps


@pytest.mark.parametrize("engine", ["numba", "jax"])
def test_online_steps_equal_the_batch_run(engine):
    params, ys = random_problem(6, r=4, m=3, q=3, T=40)
    batch = run_numba(params, ys)
    state = online.init(SPEC, params, engine=engine)
    for k, y in enumerate(ys):
        state, e = online.step(state, y)
        for f in est.Estimate._fields:
            assert_close(getattr(e, f), getattr(batch.estimates, f)[0, k], 1e-9, f"step {k} {f}")
    carry = state.carry
    means, covs, logp = (carry.means, carry.covs, carry.logp)
    for got, want in zip((means, covs, logp), batch.final):
        assert_close(np.reshape(got, want.shape), want, 1e-9, "final carry")
    if engine == "numba":  # a batch run continued from the online carry continues it
        more = run_numba(params, ys, carry=carry)
        full = run_numba(params, np.concatenate([ys, ys]))
        np.testing.assert_allclose(more.estimates.x[0], full.estimates.x[0, len(ys):], rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- validation


def test_the_spec_and_the_prepared_parameters_are_validated():
    assert SPEC.id == "mmkf" and SPEC.label == "MMKF" and SPEC.estimates_p and SPEC.weights is None
    assert "mmkf" not in est.ADAPTIVE_IDS and "mmkf" in est.BASELINE_IDS  # reported, never judged
    for params in ("robust", "known-p"):
        with pytest.raises(ConfigError, match="adaptive parameters"):
            est.EstimatorSpec("mmkf", "mmkf", params)
    with pytest.raises(ConfigError, match="takes no weights"):
        est.EstimatorSpec("mmkf", "mmkf", "adaptive", weights=SoftmaxWeights())
    with pytest.raises(ConfigError, match="takes no sigma_points"):
        est.EstimatorSpec("mmkf", "mmkf", "adaptive", sigma_points=MerweScaledSigmaPoints())
    with pytest.raises(ConfigError, match="takes no mkf"):
        est.EstimatorSpec("mmkf", "mmkf", "adaptive", mkf=est.MKFOptions())
    with pytest.raises(ConfigError, match="'mmkf'"):
        est.EstimatorSpec("x", "bank", "adaptive")
    params, ys = random_problem(0, r=3, m=2, q=3, T=8)
    with pytest.raises(ConfigError, match="no weights"):
        nb.prepare("mmkf", params, weights=SoftmaxWeights())
    with pytest.raises(DataError, match="centers"):
        est.run(SPEC, params._replace(centers=params.centers[::-1]), ys[None], engine="numba")
    prep = est.engine.prepare(SPEC, params, batch=1)
    with pytest.raises(DataError, match=r"\(means, covs, logp\)"):
        nb.run(prep, ys[None], carry=(np.zeros((1, 3, 3)), np.zeros((1, 3, 3, 3))))
    with pytest.raises(DataError, match="logp"):
        nb.run(prep, ys[None], carry=(np.zeros((1, 3, 3)), np.zeros((1, 3, 3, 3)), np.zeros((1, 2))))
