"""Filter consistency on data simulated from the filter's own model: NIS and NEES in chi-square bounds.

Model: ``x_{-1} ~ N(m0, P0)``, ``x_k = A x_{k-1} + w_k``, ``y_k = H x_k + v_k`` (seeded; r = 4, m = 2,
2000 steps, 20 runs), the estimators' convention (the prior at step -1).  For the Kalman filter on
the true model the innovations are independent, ``N(0, S_k)``, so the NIS sum over every step and
run is exactly chi-square with ``steps * runs * m`` degrees of freedom; the test asks the pooled
mean NIS per dof to lie inside the two-sided 99.9% interval of that distribution.

NEES: the errors ``e_k = x_k - x_hat_k`` are ``N(0, P_k)`` but correlated in time,
``e_{k+1} = F e_k + noise`` with ``F = (I - K H) A``; sampled every ``L`` steps with
``rho(F)^L < 1e-3`` (and after the covariance has converged, so that ``P_k`` is the filter's
final covariance, checked), the samples are independent to ~1e-6 and their pooled sum is
chi-square with ``samples * r`` dof.

The joint UKF (apROM-jKF) and the dual filter (apROM-mKF) are checked on data simulated from
``A(p_true)`` with ``p_true`` a training node, ``p0 = p_true`` and a tiny prior variance of p
(zero makes the sigma points' Cholesky factor singular; 1e-12 is far below anything that moves
the estimates, and the random walk is 0): they then are the KF on ``A(p_true)`` up to ~1e-12 and
their NIS must be consistent too.  Each check also shows its power: the same statistics of a
filter with a mis-specified sensor noise (R x 1.5) fall outside the bounds.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import chi2

from _shared import adaptive_params, simulate_linear, stable_kf_params
from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.filters.riccati import steady_state_cov
from dualest.rom import SoftmaxWeights

T, RUNS, R_DIM, M = 2000, 20, 4, 2


def chi2_bounds(dof, level=0.999):
    """Two-sided ``level`` interval of chi2(dof) / dof."""
    a = (1.0 - level) / 2
    return chi2.ppf(a, dof) / dof, chi2.ppf(1.0 - a, dof) / dof


def nis_per_dof(nis, n_reported):
    nis, n = np.asarray(nis), np.asarray(n_reported)
    assert np.all(n == M)  # no sensor missing in these runs
    return float(nis.sum() / n.sum()), int(n.sum())


def assert_inside(value, dof, what):
    lo, hi = chi2_bounds(dof)
    assert lo <= value <= hi, f"{what}: {value:.4f} outside the 99.9% interval [{lo:.4f}, {hi:.4f}] ({dof} dof)"


def assert_outside(value, dof, what):
    lo, hi = chi2_bounds(dof)
    assert not lo <= value <= hi, f"{what}: {value:.4f} inside [{lo:.4f}, {hi:.4f}]: the check has no power"


@pytest.fixture(scope="module")
def kf_data():
    kp = stable_kf_params(seed=7, r=R_DIM, m=M, radius=0.95, q=0.05, rv=0.1)
    xs, ys = simulate_linear(kp.A, kp.Q, kp.H, kp.R, kp.m0, kp.P0, T, RUNS, seed=8)
    return kp, xs, ys


def _kf_runs(kp, ys):
    e = est.build(est.rrom_kf())

    def one(y):
        final, out = jax.lax.scan(lambda c, yk: e.step(kp, c, yk), e.init(kp), y)
        return out, final.cov

    return jax.vmap(one)(ys)


_kf_runs_jit = jax.jit(_kf_runs)  # one compilation for every call of this module


def _jax_kf(kp, ys):
    out, covs = _kf_runs_jit(kp, jnp.asarray(ys))
    return np.asarray(out.x), np.asarray(out.x_var), np.asarray(out.nis), np.asarray(out.n_reported), np.asarray(covs)


def _compiled_kf(kp, ys):
    res = nb.run(est.engine.prepare(est.rrom_kf(), kp, batch=len(ys)), ys, threads=1)
    e = res.estimates
    return e.x, e.x_var, e.nis, e.n_reported, res.final.cov


def _nees_spacing(kp):
    """L with rho((I - K H) A)^L < 1e-3 for the steady-state gain."""
    A, Q, H, R = (np.asarray(a) for a in (kp.A, kp.Q, kp.H, kp.R))
    P = steady_state_cov(A, Q, H, R)  # posterior
    Pp = A @ P @ A.T + Q
    K = Pp @ H.T @ np.linalg.inv(H @ Pp @ H.T + R)
    rho = np.max(np.abs(np.linalg.eigvals((np.eye(len(A)) - K @ H) @ A)))
    return int(np.ceil(np.log(1e-3) / np.log(rho)))


@pytest.mark.parametrize("engine", ["jax", "numba"])
def test_kf_nis_and_nees_are_chi_square_consistent(kf_data, engine):
    kp, xs, ys = kf_data
    run = _jax_kf if engine == "jax" else _compiled_kf
    x, x_var, nis, n_rep, P_final = run(kp, ys)
    v, dof = nis_per_dof(nis, n_rep)
    assert_inside(v, dof, f"{engine} KF mean NIS per dof")
    # NEES at spaced steps after the covariance has converged to the final one
    L = _nees_spacing(kp)
    assert 1 <= L <= 60
    k0 = 200
    steps = np.arange(k0, T, L)
    np.testing.assert_allclose(x_var[:, k0:], np.broadcast_to(np.diagonal(P_final, axis1=1, axis2=2)[:, None],
                                                                x_var[:, k0:].shape), rtol=1e-10)
    err = xs[:, steps] - x[:, steps]  # (runs, samples, r)
    Pinv = np.linalg.inv(P_final)  # (runs, r, r): the same for every run (no data dependence)
    nees = np.einsum("bsi,bij,bsj->bs", err, Pinv, err)
    assert_inside(float(nees.mean() / R_DIM), nees.size * R_DIM, f"{engine} KF mean NEES per dof")
    # power: the same statistics of a filter that assumes R x 1.5
    bad = kp._replace(R=1.5 * kp.R)
    _, _, nis_b, n_b, _ = run(bad, ys)
    assert_outside(nis_per_dof(nis_b, n_b)[0], dof, f"{engine} KF with R x 1.5, NIS")


@pytest.fixture(scope="module")
def adaptive_data():
    w = SoftmaxWeights(1e-2)
    params = adaptive_params(seed=21, r=R_DIM, m=M, centers=(0.0, 0.4, 1.0), radius=0.95, q=0.05, rv=0.1,
                             p_var0=1e-12, q_p=0.0)
    p_true = 0.4  # a training node
    params = params._replace(p0=jnp.asarray(p_true))
    A = np.asarray(est.polytopic_operator(params, w, p_true))
    _, ys = simulate_linear(A, params.Q, params.H, params.R, params.m0, params.P0, T, RUNS, seed=22)
    return params, w, p_true, ys


@pytest.mark.parametrize("kind", ["jkf", "mkf"])
@pytest.mark.parametrize("engine", ["jax", "numba"])
def test_adaptive_filters_nis_is_consistent_at_a_known_node(adaptive_data, kind, engine):
    params, w, p_true, ys = adaptive_data
    spec = est.joint_ukf(w) if kind == "jkf" else est.dual_ukf(w)
    batch = jax.jit(jax.vmap(est.build(spec).filter, in_axes=(None, 0)))  # compiled once, run twice

    def run(pr):
        if engine == "jax":
            return jax.tree_util.tree_map(np.asarray, batch(pr, jnp.asarray(ys)))
        return est.run(spec, pr, ys, engine="numba", threads=1)

    out = run(params)
    assert np.all(np.isfinite(out.nis))
    assert np.abs(out.p - p_true).max() < 1e-5  # p stays at the node it is known to be
    v, dof = nis_per_dof(out.nis, out.n_reported)
    assert_inside(v, dof, f"{engine} {kind} mean NIS per dof")
    bad = run(params._replace(R=1.5 * params.R))
    assert_outside(nis_per_dof(bad.nis, bad.n_reported)[0], dof, f"{engine} {kind} with R x 1.5, NIS")
