r"""The p-first joint UKF against the [x; p]-ordered one where A(p) is affine in p: what must agree exactly.

Setting: two nodes ``c_0 < c_1`` with linear weights, so inside ``[c_0, c_1]``
:math:`A(p) = A_0 + t(p) D`, :math:`t(p) = (p - c_0)/\Delta`, :math:`D = A_1 - A_0`,
:math:`\Delta = c_1 - c_0`, and the transition :math:`f(p, x) = [p;\ A(p) x]` is *quadratic*
(bilinear in p and x).  The belief is :math:`N(m, P)` on :math:`s = [p; x]`, chosen so that every
sigma point has its p inside the nodes (the clip is inactive).

The unscented transform with any square root :math:`S S^T = cP` (:math:`c = n + \lambda`, columns
:math:`u_i`, points :math:`m \pm u_i`) gives, with :math:`\bar A = A(m_p)`,
:math:`J = \partial f / \partial s (m) = [[1, 0], [D m_x/\Delta, \bar A]]`,
:math:`a_{\pm i} = f(m \pm u_i) - f(m) = \pm J u_i + h_i`, :math:`h_i = [0;\ u_{p,i} D u_{x,i} / \Delta]`:

1. *Mean*: :math:`f(m) + W_1 \sum_{\pm i} a_{\pm i} = [m_p;\ \bar A m_x + D P_{xp}/\Delta]`, the exact mean
   of :math:`f(s)` for a Gaussian (the points match the first two moments, and a quadratic map's mean
   needs no more): **the same for both orderings**.
2. *Covariance*: with :math:`\sum_i u_i u_i^T = cP`, :math:`2 c W_1 = 1`, :math:`W^c_0 = W^m_0 + 1 - \alpha^2 + \beta`
   and :math:`b = f(m) - m^- = -[0;\ D P_{xp}/\Delta]`,

   .. math::  P^- = J P J^T + \frac{1}{c \Delta^2} [0; D]\, M(S)\, [0; D]^T + (\beta - \alpha^2)\, b b^T + Q_j,
              \qquad M(S) = \sum_i u_{p,i}^2\, u_{x,i} u_{x,i}^T,

   a fourth moment of the points, the only part that depends on the square root.  The p row
   (:math:`P^-_{pp} = P_{pp} + q_p`, :math:`P^-_{xp} = \bar A P_{xp} + D m_x P_{pp}/\Delta`) does not
   involve it: **the same for both orderings**.  With p first, only the first column of the lower
   Cholesky factor has :math:`u_p \ne 0`, :math:`u_p^2 = c P_{pp}`, :math:`u_x = c P_{xp} / u_p`, so
   :math:`M = c^2 P_{xp} P_{px}` and
   :math:`P^-_{xx} = (J P J^T)_{xx} + \frac{c + \beta - \alpha^2}{\Delta^2} D P_{xp} P_{px} D^T + Q`; with
   :math:`[x; p]` the factor's p row is full and :math:`M` differs, so the x blocks differ by
   :math:`\frac{1}{c\Delta^2} D (M_{[p;x]} - M_{[x;p]}) D^T`, exactly.
3. *Update*: the measurement :math:`y = H x + v` is linear, so both filters apply the same Kalman
   update, a function of the prediction only: equal predictions give equal posteriors.  With a
   block-diagonal prior (:math:`P_{xp} = 0`, the filters' first step) the two factors are the same
   set of columns, :math:`M = 0` for both, and the whole step agrees.

The [x; p] UKF is built here from the package's own :func:`dualest.filters.unscented.ukf_predict` on
the reordered state; the p-first one is the estimator's step (JAX and compiled), whose prediction is
its output on a step with every sensor missing (a pure prediction, exact).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.filters.kalman import Gaussian, kf_update
from dualest.filters.unscented import MerweScaledSigmaPoints, ukf_predict
from dualest.rom import LinearInterpWeights

R_DIM, M_DIM = 3, 2
N = R_DIM + 1
C0, C1 = 1.0, 3.0
DELTA = C1 - C0
W = LinearInterpWeights()
TOL = 1e-12

SCHEMES = [MerweScaledSigmaPoints(), MerweScaledSigmaPoints(alpha=0.7, beta=2.0, kappa=1.0)]


def _params():
    rng = np.random.default_rng(4)
    A0 = 0.9 * np.linalg.qr(rng.standard_normal((R_DIM, R_DIM)))[0]
    A1 = A0 + 0.3 * rng.standard_normal((R_DIM, R_DIM))
    G = rng.standard_normal((R_DIM, R_DIM))
    E = rng.standard_normal((M_DIM, M_DIM))
    return est.AdaptiveParams(
        operators=jnp.asarray(np.stack([A0, A1])), centers=jnp.asarray([C0, C1]),
        Q=jnp.asarray(0.01 * (G @ G.T / R_DIM + np.eye(R_DIM))), H=jnp.asarray(rng.standard_normal((M_DIM, R_DIM))),
        R=jnp.asarray(0.05 * (E @ E.T / M_DIM + np.eye(M_DIM))), m0=jnp.zeros(R_DIM), P0=jnp.eye(R_DIM),
        p0=jnp.asarray(2.0), p_var0=jnp.asarray(0.05), q_p=jnp.asarray(1e-4),
    )


def _belief(correlated: bool):
    """N(m, P) on [p; x]: m_p = 2.1, P_pp = 0.04 (sigma points' p within 2.1 +- 0.45 for c <= 5)."""
    rng = np.random.default_rng(9)
    G = rng.standard_normal((N, N))
    P = G @ G.T / N + 0.3 * np.eye(N)
    d = np.sqrt(np.r_[0.04 / P[0, 0], np.ones(R_DIM)])
    P = d[:, None] * P * d[None, :]
    if not correlated:
        P[0, 1:] = P[1:, 0] = 0.0
    return np.r_[2.1, rng.standard_normal(R_DIM)], P


_PERM = np.r_[np.arange(1, N), 0]  # [x; p] from [p; x]
_INV = np.argsort(_PERM)


def predict_xp(params, mean, cov, scheme):
    """The [x; p]-ordered UKF prediction, returned in the [p; x] layout."""
    def f(s):  # s = [x; p]
        return jnp.concatenate([est.polytopic_operator(params, W, s[-1]) @ s[:-1], s[-1:]])

    Qj = np.zeros((N, N))
    Qj[:R_DIM, :R_DIM] = params.Q
    Qj[R_DIM, R_DIM] = params.q_p
    pred = ukf_predict(Gaussian(jnp.asarray(mean[_PERM]), jnp.asarray(cov[np.ix_(_PERM, _PERM)])), f,
                       jnp.asarray(Qj), scheme)
    m, P = np.asarray(pred.mean), np.asarray(pred.cov)
    return m[_INV], P[np.ix_(_INV, _INV)]


def fourth_moment_xp(cov, scheme):
    """M(S) = sum_i u_p,i^2 u_x,i u_x,i^T for the [x; p] lower Cholesky factor S of c P."""
    c = scheme._lambda(N) + N
    S = np.linalg.cholesky(c * cov[np.ix_(_PERM, _PERM)])[_INV]  # columns in the [p; x] layout
    return sum(S[0, i] ** 2 * np.outer(S[1:, i], S[1:, i]) for i in range(N))


def closed_form(params, mean, cov, scheme, M):
    """Mean and covariance of the unscented prediction from the module docstring, for the fourth moment M."""
    A0, A1 = (np.asarray(a) for a in params.operators)
    D = A1 - A0
    Abar = A0 + (mean[0] - C0) / DELTA * D
    mx, Pxp, Ppp = mean[1:], cov[1:, 0], cov[0, 0]
    c = scheme._lambda(N) + N
    m_pred = np.r_[mean[0], Abar @ mx + D @ Pxp / DELTA]
    J = np.zeros((N, N))
    J[0, 0] = 1.0
    J[1:, 0] = D @ mx / DELTA
    J[1:, 1:] = Abar
    b = np.r_[0.0, -D @ Pxp / DELTA]
    P_pred = J @ cov @ J.T + (scheme.beta - scheme.alpha**2) * np.outer(b, b)
    P_pred[1:, 1:] += D @ M @ D.T / (c * DELTA**2) + np.asarray(params.Q)
    P_pred[0, 0] += float(params.q_p)
    # the p row alone, in closed form
    assert abs(P_pred[0, 0] - (Ppp + float(params.q_p))) < 1e-14
    np.testing.assert_allclose(P_pred[1:, 0], Abar @ Pxp + D @ mx * Ppp / DELTA, rtol=0, atol=1e-14)
    return m_pred, P_pred


@pytest.fixture(scope="module")
def steps():
    """The p-first estimator step, jitted once per scheme."""
    return {s: jax.jit(est.build(est.joint_ukf(W, s)).step) for s in SCHEMES}


def predict_px(steps, params, mean, cov, scheme):
    """The estimator's p-first prediction: its step with every sensor missing (JAX and compiled)."""
    nan = np.full(M_DIM, np.nan)
    carry, _ = steps[scheme](params, est.JointCarry(Gaussian(jnp.asarray(mean), jnp.asarray(cov))), jnp.asarray(nan))
    prep = est.engine.prepare(est.joint_ukf(W, scheme), params, batch=1)
    res = nb.run(prep, nan[None, None], threads=1, carry=(mean, cov))
    np.testing.assert_allclose(res.final.mean[0], carry.belief.mean, rtol=0, atol=TOL)
    np.testing.assert_allclose(res.final.cov[0], carry.belief.cov, rtol=0, atol=TOL)
    return np.asarray(carry.belief.mean), np.asarray(carry.belief.cov)


@pytest.mark.parametrize("scheme", SCHEMES, ids=["merwe", "alpha0.7-kappa1"])
def test_orderings_agree_where_the_maths_says_and_differ_by_the_fourth_moment(steps, scheme):
    params = _params()
    mean, cov = _belief(correlated=True)
    c = scheme._lambda(N) + N
    assert C0 < mean[0] - np.sqrt(c * cov[0, 0]) and mean[0] + np.sqrt(c * cov[0, 0]) < C1  # no clip
    mA, PA = predict_px(steps, params, mean, cov, scheme)
    mB, PB = predict_xp(params, mean, cov, scheme)
    Pxp = cov[1:, 0]
    m_exact, PA_exact = closed_form(params, mean, cov, scheme, c**2 * np.outer(Pxp, Pxp))
    MB = fourth_moment_xp(cov, scheme)
    _, PB_exact = closed_form(params, mean, cov, scheme, MB)
    # 1. means: equal, and the exact Gaussian mean of the bilinear map
    np.testing.assert_allclose(mA, m_exact, rtol=0, atol=TOL)
    np.testing.assert_allclose(mB, m_exact, rtol=0, atol=TOL)
    # 2. the p row of the covariance: equal; the whole covariances: their closed forms
    np.testing.assert_allclose(PA[0], PB[0], rtol=0, atol=TOL)
    np.testing.assert_allclose(PA, PA_exact, rtol=0, atol=TOL)
    np.testing.assert_allclose(PB, PB_exact, rtol=0, atol=TOL)
    # ... whose x blocks differ by D (M_[p;x] - M_[x;p]) D^T / (c Delta^2), and do differ here
    D = np.asarray(params.operators[1] - params.operators[0])
    np.testing.assert_allclose(PA[1:, 1:] - PB[1:, 1:], D @ (c**2 * np.outer(Pxp, Pxp) - MB) @ D.T / (c * DELTA**2),
                               rtol=0, atol=TOL)
    assert np.abs(PA[1:, 1:] - PB[1:, 1:]).max() > 1e-4
    # 3. the update is the same linear function of the prediction: the estimator's step with data is
    # the Kalman update of its prediction, and the [x; p] update of the same prediction is its permutation
    y = np.array([0.3, -0.2])
    carry, _ = steps[scheme](params, est.JointCarry(Gaussian(jnp.asarray(mean), jnp.asarray(cov))), jnp.asarray(y))
    Hj = np.hstack([np.zeros((M_DIM, 1)), np.asarray(params.H)])
    post, _ = kf_update(Gaussian(jnp.asarray(mA), jnp.asarray(PA)), jnp.asarray(y), jnp.asarray(Hj), params.R)
    np.testing.assert_allclose(carry.belief.mean, post.mean, rtol=0, atol=TOL)
    np.testing.assert_allclose(carry.belief.cov, post.cov, rtol=0, atol=TOL)
    post_xp, _ = kf_update(Gaussian(jnp.asarray(mA[_PERM]), jnp.asarray(PA[np.ix_(_PERM, _PERM)])), jnp.asarray(y),
                           jnp.asarray(Hj[:, _PERM]), params.R)
    np.testing.assert_allclose(np.asarray(post_xp.mean)[_INV], post.mean, rtol=0, atol=TOL)
    np.testing.assert_allclose(np.asarray(post_xp.cov)[np.ix_(_INV, _INV)], post.cov, rtol=0, atol=TOL)


@pytest.mark.parametrize("scheme", SCHEMES, ids=["merwe", "alpha0.7-kappa1"])
def test_with_a_block_diagonal_prior_the_whole_step_agrees(steps, scheme):
    """P_xp = 0 (as at jkf_init): both factors are the same columns, M = 0; prediction and update agree."""
    params = _params()
    mean, cov = _belief(correlated=False)
    mA, PA = predict_px(steps, params, mean, cov, scheme)
    mB, PB = predict_xp(params, mean, cov, scheme)
    np.testing.assert_allclose(mA, mB, rtol=0, atol=TOL)
    np.testing.assert_allclose(PA, PB, rtol=0, atol=TOL)
    np.testing.assert_allclose(fourth_moment_xp(cov, scheme), 0.0, atol=1e-15)
    y = np.array([0.3, -0.2])
    carry, _ = steps[scheme](params, est.JointCarry(Gaussian(jnp.asarray(mean), jnp.asarray(cov))), jnp.asarray(y))
    Hxp = np.hstack([np.asarray(params.H), np.zeros((M_DIM, 1))])
    post_xp, _ = kf_update(Gaussian(jnp.asarray(mB[_PERM]), jnp.asarray(PB[np.ix_(_PERM, _PERM)])), jnp.asarray(y),
                           jnp.asarray(Hxp), params.R)
    np.testing.assert_allclose(carry.belief.mean, np.asarray(post_xp.mean)[_INV], rtol=0, atol=TOL)
    np.testing.assert_allclose(carry.belief.cov, np.asarray(post_xp.cov)[np.ix_(_INV, _INV)], rtol=0, atol=TOL)
