r"""The paper's estimators, assembled from a ROM and the generic filters.

Every estimator is a pair of pure functions over a parameter pytree
(a NamedTuple of arrays), in the style of dynamax:

* ``init(params) -> carry`` — the prior, taken to be at step ``k = -1``;
* ``step(params, carry, y_k) -> (carry, Estimate)`` — one predict/update;

and ``filter(params, ys)`` runs ``step`` over a ``(time, m)`` measurement
sequence with one ``jax.lax.scan``.  The same ``step`` serves the offline
batch (``jax.vmap`` over measurement sequences and over parameter pytrees)
and a real-time loop (call it once per new measurement).

Estimators (Mowlavi & Benosman, Sec. IV):

* ``rrom-kf`` (rROM-KF) — robust ROM :math:`x_{k+1} = A_r x_k + w_k`, linear KF.
* ``known-p-kf`` — the same KF with :math:`\bar A_r(p)` at a known p.
* ``jkf`` (apROM-jKF) — one UKF on the joint state :math:`s = [p; x]` (parameter
  first, see below) with :math:`f(p, x) = [p;\ \bar A_r(\mathrm{clip}(p)) x]`,
  process noise :math:`\mathrm{blkdiag}(q_p, Q)`.  The measurement
  :math:`y = H x + v` is linear, so the update is the exact Kalman update.

  Why p first: the sigma points of a UKF depend on the square root of the
  covariance it uses, and every choice gives an equally valid UKF (the points
  have the same mean and covariance; only their higher moments differ).  Here
  the square root is the lower Cholesky factor in state order, and with p
  first its first column is the only one with a nonzero p entry, so all
  sigma points but the two :math:`m \pm L_0` share :math:`p = m_p`: the
  transition needs :math:`\bar A_r` at three parameter values instead of
  :math:`2n + 1`, which the compiled kernel (:mod:`dualest.estimators.numba`) exploits.
  (With :math:`[x; p]` the factor's p row is full and every point has its
  own p.)  The :class:`Estimate` fields keep their meaning; the estimates
  themselves differ from those of the :math:`[x; p]` UKF (other sigma points),
  mostly while p is still uncertain.
* ``mkf`` (apROM-mKF) — modular (dual) estimation.  At step k a parameter UKF
  (random walk :math:`p_k = p_{k-1} + \eta`, observation
  :math:`y_k = H \bar A_r(p_k) \hat x_{k-1} + \nu`) updates :math:`\hat p_k`,
  then a state filter with :math:`\bar A_r(\hat p_k)` predicts and updates
  :math:`\hat x_k`.  Given :math:`\hat p_k` the state model is linear, so the
  state UKF of the paper is exactly a KF (tested: UKF = KF on linear models).
  The parameter observation noise :math:`\nu` is either the sensor noise R
  (``"sensor"``) or the state filter's predicted innovation covariance
  :math:`H(\bar A P \bar A^T + Q)H^T + R` (``"innovation"``, the default:
  it accounts for the uncertainty of :math:`\hat x_{k-1}`).

Parameter constraint: the transition always evaluates
:math:`\bar A_r(\mathrm{clip}(p, p_{min}, p_{max}))` and the posterior mean of
p is clipped to the training range after every update (rule ``"clip"``).

Missing data: a NaN entry of ``y_k`` marks a sensor that did not report; the
update uses the others, and a step with none is a pure prediction.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..errors import ConfigError
from ..filters.kalman import Gaussian, kf_predict, kf_update
from ..filters.unscented import SigmaPointScheme, ukf_predict, ukf_update
from ..rom.weights import WeightFunction
from .params import AdaptiveParams, Estimate, KFParams, polytopic_operator


def _mask(y):
    mask = jnp.isfinite(y)
    return jnp.where(mask, y, 0.0), mask


# --------------------------------------------------------------------------- linear KF


def kf_init(params: KFParams) -> Gaussian:
    return Gaussian(params.m0, params.P0)


def kf_step(params: KFParams, carry: Gaussian, y) -> tuple[Gaussian, Estimate]:
    y, mask = _mask(y)
    pred = kf_predict(carry, params.A, params.Q)
    post, info = kf_update(pred, y, params.H, params.R, mask)
    out = Estimate(post.mean, jnp.diag(post.cov), params.p, jnp.zeros(()), info.nis, mask.sum(), info.innovation)
    return post, out


# --------------------------------------------------------------------------- joint UKF


class JointCarry(NamedTuple):
    belief: Gaussian  # over s = [p; x], (r+1,): index 0 is the parameter, 1..r the reduced state


def jkf_init(params: AdaptiveParams) -> JointCarry:
    r = params.m0.shape[0]
    mean = jnp.concatenate([params.p0[None], params.m0])
    cov = jnp.zeros((r + 1, r + 1)).at[0, 0].set(params.p_var0).at[1:, 1:].set(params.P0)
    return JointCarry(Gaussian(mean, cov))


def jkf_step(
    params: AdaptiveParams,
    carry: JointCarry,
    y,
    *,
    weights: WeightFunction,
    scheme: SigmaPointScheme,
) -> tuple[JointCarry, Estimate]:
    """One joint UKF step on ``s = [p; x]`` (parameter first: see the module docstring)."""
    r = params.m0.shape[0]
    lo, hi = params.centers[0], params.centers[-1]
    y, mask = _mask(y)

    def f(s):
        return jnp.concatenate([s[:1], polytopic_operator(params, weights, s[0]) @ s[1:]])

    Qj = jnp.zeros((r + 1, r + 1)).at[0, 0].set(params.q_p).at[1:, 1:].set(params.Q)
    pred = ukf_predict(carry.belief, f, Qj, scheme)
    Hj = jnp.concatenate([jnp.zeros((params.H.shape[0], 1)), params.H], axis=1)
    post, info = kf_update(pred, y, Hj, params.R, mask)
    post = Gaussian(post.mean.at[0].set(jnp.clip(post.mean[0], lo, hi)), post.cov)
    out = Estimate(
        post.mean[1:], jnp.diag(post.cov)[1:], post.mean[0], post.cov[0, 0], info.nis, mask.sum(), info.innovation
    )
    return JointCarry(post), out


# --------------------------------------------------------------------------- modular (dual) UKF


class DualCarry(NamedTuple):
    state: Gaussian  # (r,)
    param: Gaussian  # (1,)
    sensitivity: jax.Array  # (r,) d x_hat / d p of the state posterior mean (zeros unless "recurrent")


def mkf_init(params: AdaptiveParams) -> DualCarry:
    return DualCarry(
        Gaussian(params.m0, params.P0),
        Gaussian(params.p0[None], params.p_var0[None, None]),
        jnp.zeros_like(params.m0),
    )


def mkf_step(
    params: AdaptiveParams,
    carry: DualCarry,
    y,
    *,
    weights: WeightFunction,
    scheme: SigmaPointScheme,
    param_noise: str = "innovation",
    sensitivity: str = "none",
) -> tuple[DualCarry, Estimate]:
    r"""One step of the modular dual filter: a parameter UKF, then the state KF given ``p_hat``.

    The parameter filter observes ``y_k = H A(p) x_{k-1}(p) + nu`` (the paper's eq.
    for the mKF).  ``sensitivity="none"`` (the paper) takes ``x_{k-1}(p) = x_hat_{k-1}``,
    the state filter's last posterior mean, so ``p`` is seen through one step of
    the model only.  ``sensitivity="recurrent"`` (the recurrent derivative of the
    dual extended Kalman filter, Wan & Nelson 1997) also accounts for how that
    posterior mean itself depends on ``p``: ``x_{k-1}(p) = x_hat_{k-1} + s_{k-1} (p - p_hat_{k-1})``
    with ``s_k = (I - K_k H) (A(p_hat) s_{k-1} + A'(p_hat) x_hat_{k-1})`` propagated
    through the state filter (``K_k`` its gain), so the parameter filter sees the
    accumulated effect of ``p`` on the state estimate.
    """
    lo, hi = params.centers[0], params.centers[-1]
    y, mask = _mask(y)
    x_prev, P_prev = carry.state
    p_prev = carry.param.mean[0]
    s_prev = carry.sensitivity
    # Parameter filter: random walk, then update with y_k = H A(p) x_{k-1}(p) + nu.
    p_pred = Gaussian(carry.param.mean, carry.param.cov + params.q_p)
    if param_noise == "innovation":
        A_pred = polytopic_operator(params, weights, p_pred.mean[0])
        R_p = params.R + params.H @ (A_pred @ P_prev @ A_pred.T + params.Q) @ params.H.T
    elif param_noise == "sensor":
        R_p = params.R
    else:
        raise ConfigError(f"param_noise must be 'innovation' or 'sensor', got {param_noise!r}")

    def h(p):
        return params.H @ (polytopic_operator(params, weights, p[0]) @ (x_prev + s_prev * (p[0] - p_prev)))

    p_post, _ = ukf_update(p_pred, y, h, R_p, scheme, mask)
    p_post = Gaussian(jnp.clip(p_post.mean, lo, hi), p_post.cov)
    # State filter with the current parameter estimate.
    p_hat = p_post.mean[0]
    A = polytopic_operator(params, weights, p_hat)
    if sensitivity == "recurrent":
        dA = jax.jacfwd(lambda p: polytopic_operator(params, weights, p))(p_hat)
        g = dA @ x_prev
        Q = params.Q + p_post.cov[0, 0] * jnp.outer(g, g)
    else:
        Q = params.Q
    pred = kf_predict(carry.state, A, Q)
    post, info = kf_update(pred, y, params.H, params.R, mask)
    if sensitivity == "recurrent":
        d = A @ s_prev + g
        # (I - K H) d: the posterior mean's response to a shift d of the prior mean (y fixed).
        shifted, _ = kf_update(Gaussian(pred.mean + d, pred.cov), y, params.H, params.R, mask)
        s_new = shifted.mean - post.mean
    elif sensitivity == "none":
        s_new = s_prev
    else:
        raise ConfigError(f"sensitivity must be 'none' or 'recurrent', got {sensitivity!r}")
    out = Estimate(
        post.mean, jnp.diag(post.cov), p_hat, p_post.cov[0, 0], info.nis, mask.sum(), info.innovation
    )
    return DualCarry(post, p_post, s_new), out


# --------------------------------------------------------------------------- assembly


class Estimator(NamedTuple):
    """An estimator: ``init(params) -> carry`` and ``step(params, carry, y) -> (carry, Estimate)``."""

    name: str
    init: Callable
    step: Callable

    def filter(self, params, ys) -> Estimate:
        """Run over ``ys`` (time, m); returns an :class:`Estimate` with a leading time axis."""

        def body(carry, y):
            return self.step(params, carry, y)

        _, out = jax.lax.scan(body, self.init(params), ys)
        return out
