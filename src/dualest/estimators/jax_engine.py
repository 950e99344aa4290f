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
* ``mmkf`` (MMKF, a baseline beside the paper's: the multiple-model KF of
  Tsolovikos et al. 2022) — one linear KF per local model :math:`A_i`
  (the node operators at the training parameters :math:`c_i`, same Q, H, R and
  prior), weighted by Bayesian model probabilities updated with each filter's
  innovation likelihood; see :func:`mmkf_step`.

A vector parameter of d components (``AdaptiveParams.centers (q, d)``): the same filters with p in
:math:`R^d`.  The jKF's joint state is :math:`[p; x]` with the d components first (the lower Cholesky
factor's first d columns are the only ones with p entries, so all sigma points but 2d share
:math:`p = m_p`); the mKF's parameter filter is a d-dimensional UKF (its recurrent sensitivity an
``(r, d)`` matrix); the MMKF's mixture means and variances are per component; the change test runs on
each component.  The code is one: a scalar parameter is the case d = 1 (:func:`_vec` / :func:`_as_model`).

Parameter constraint: the transition always evaluates
:math:`\bar A_r(\mathrm{clip}(p, p_{min}, p_{max}))` and the posterior mean of
p is clipped to the training range after every update (rule ``"clip"``).

Missing data: a NaN entry of ``y_k`` marks a sensor that did not report; the
update uses the others, and a step with none is a pure prediction.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular
from jax.scipy.special import logsumexp

from ..errors import ConfigError
from ..filters.kalman import Gaussian, kf_predict, kf_update
from ..filters.unscented import SigmaPointScheme, ukf_predict, ukf_update
from ..rom.weights import WeightFunction
from .params import AdaptiveParams, Estimate, KFParams, change_scales_at, p_bounds, polytopic_operator
from .spec import CHANGE_LAMBDA, CHANGE_LIMIT, CHANGE_MAX_STD, CHANGE_SIGMA, MMKF_PROB_FLOOR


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
    out = Estimate(post.mean, jnp.diag(post.cov), params.p, jnp.zeros_like(params.p), info.nis, mask.sum(), info.innovation)
    return post, out


def known_p_series_filter(params: AdaptiveParams, weights: WeightFunction, p_series, ys) -> Estimate:
    """The KF on the polytopic model at a known p that changes: :func:`kf_step` with ``A(p_{k-1})`` into step k
    (the value at the start of the step; ``p_{-1} = p_0``) over ``ys (time, m)`` and ``p_series (time,)``."""
    ps = jnp.asarray(p_series, dtype=float)
    before = jnp.concatenate([ps[:1], ps[:-1]])

    def body(carry, inp):
        y, p_prev, p_now = inp
        kp = KFParams(polytopic_operator(params, weights, p_prev), params.Q, params.H, params.R, params.m0,
                      params.P0, p_now)
        return kf_step(kp, carry, y)

    return jax.lax.scan(body, Gaussian(params.m0, params.P0), (ys, before, ps))[1]


# --------------------------------------------------------------------------- the parameter as a vector

def _vec(v):
    """A parameter quantity as a vector over the components: ``()`` -> ``(1,)``, ``(d,)`` unchanged."""
    return jnp.atleast_1d(v)


def _as_model(params: AdaptiveParams, v):
    """A ``(d,)`` quantity in the shape of the model's parameter: itself for a vector, its one entry for a scalar."""
    return v if params.centers.ndim == 2 else v[0]


def _dim(params: AdaptiveParams) -> int:
    return params.centers.shape[1] if params.centers.ndim == 2 else 1


# --------------------------------------------------------------------------- a parameter that changes

def change_inflation(params: AdaptiveParams, drift, p_var, scale):
    """The factor on p's variance before a prediction (:data:`dualest.estimators.spec.CHANGE_WINDOW`): 1 unless
    ``params.p_changes`` and the mean normalised correction ``drift`` exceeds the threshold times ``scale`` (the
    statistic's spread on a constant p at the estimate, :func:`~dualest.estimators.params.change_scales_at`);
    never beyond ``CHANGE_MAX_STD^2`` times the prior variance ``p_var0``."""
    a = (drift / (CHANGE_LIMIT * scale)) ** 2
    cap = jnp.maximum(CHANGE_MAX_STD**2 * params.p_var0 / jnp.maximum(p_var, 1e-300), 1.0)
    return jnp.where(params.p_changes > 0, jnp.clip(a, 1.0, cap), 1.0)


def reported_p_var(params: AdaptiveParams, drift, p_var, scale, calibration):
    """The variance of p a filter reports for its posterior variance ``p_var`` after an update that left the mean
    normalised correction at ``drift`` (:data:`dualest.estimators.spec.CHANGE_WINDOW`; ``scale`` and
    ``calibration`` at the estimate, :func:`~dualest.estimators.params.change_scales_at`): ``p_var`` unless
    ``params.p_changes``; then ``p_var`` times ``max(calibration, (drift / (sigma scale))^2)``, sigma the running
    mean's spread on a constant p, never beyond the larger of ``p_var`` and the prior's ``p_var0``.  On a constant
    p the filter's error variance is its posterior's times the calibration (measured on the training runs:
    ``AdaptiveParams.p_var_scale``); while p moves, the corrections run one way and the mean lags the truth by
    more than that says, and the interval widens by the ratio of the running mean to its spread (its standard
    deviation by ``|drift| / (sigma scale)``; measured: ``docs/design.md``, "Parameters that change").  The
    filter's own covariance is not changed."""
    f = jnp.maximum((drift / (CHANGE_SIGMA * scale)) ** 2, calibration)
    return jnp.where(params.p_changes > 0, jnp.minimum(p_var * f, jnp.maximum(p_var, params.p_var0)), p_var)


def state_inflation(alpha):
    """The factor on the reduced state's covariance before a prediction, for p's factors ``alpha`` (``()`` or
    ``(d,)``, :func:`change_inflation`): the square root of the largest.  When p has changed, the state the filter
    is sure of was estimated with the old p: without this the filter explains the new readings by that state
    rather than by p, and re-acquires a jump into a part of the range where the sensors say little about p
    several times more slowly (measured: ``docs/design.md``, "Parameters that change")."""
    return jnp.sqrt(jnp.max(alpha))


def change_drift(drift, p_pred, var_pred, p_post, var_post, k):
    """The running mean of the normalised corrections of p after one update (unchanged by a step without sensors);
    ``p_post`` is the posterior mean as the filter keeps it (clipped to the training range), so the statistic
    follows from the filter's estimates alone (:func:`change_statistic`).
    An update whose variance drop is below round-off (``<= 1e-12`` of the predicted variance: it says nothing
    about p) counts as ``z = 0``: its correction over the rounded drop would be noise without bound."""
    drop = var_pred - var_post
    informative = drop > 1e-12 * var_pred
    z = jnp.where(informative, (p_post - p_pred) / jnp.sqrt(jnp.where(informative, drop, 1.0)), 0.0)
    return jnp.where(k > 0, (1.0 - CHANGE_LAMBDA) * drift + CHANGE_LAMBDA * z, drift)


def change_statistic(p, p_var, n_reported, p0, p_var0, q_p):
    """The running mean of p's normalised corrections that a filter with the constant-p model (``p_changes`` 0)
    kept, from its estimates: ``p, p_var (T,)`` or ``(T, d)`` (posterior means and variances of each step),
    ``n_reported (T,)``, the prior ``p0, p_var0`` and the random walk ``q_p``.  With p's variance never inflated,
    each step's prediction is the last posterior with ``q_p`` added (the jKF's and the mKF's alike), so this is
    :func:`change_drift` over the steps, as the filter ran it.  Returns ``(T,)`` or ``(T, d)``."""
    p, p_var = jnp.asarray(p), jnp.asarray(p_var)
    p_prev = jnp.concatenate([jnp.broadcast_to(jnp.asarray(p0, dtype=p.dtype), p.shape[1:])[None], p[:-1]])
    v_prev = jnp.concatenate([jnp.broadcast_to(jnp.asarray(p_var0, dtype=p.dtype), p.shape[1:])[None], p_var[:-1]])

    def body(drift, xs):
        pp, vp, pq, vq, k = xs
        drift = change_drift(drift, pp, vp + q_p, pq, vq, k)
        return drift, drift

    _, out = jax.lax.scan(body, jnp.zeros(p.shape[1:], dtype=p.dtype),
                          (p_prev, v_prev, p, p_var, jnp.asarray(n_reported)))
    return out


# --------------------------------------------------------------------------- joint UKF


class JointCarry(NamedTuple):
    belief: Gaussian  # over s = [p; x], (d+r,): indices 0..d-1 the parameter (d = 1: scalar), then the reduced state
    drift: jax.Array = jnp.zeros(())  # () running mean of p's normalised corrections (see change_drift); (d,)


def jkf_init(params: AdaptiveParams) -> JointCarry:
    r, d = params.m0.shape[0], _dim(params)
    mean = jnp.concatenate([_vec(params.p0), params.m0])
    cov = jnp.zeros((r + d, r + d)).at[:d, :d].set(jnp.diag(_vec(params.p_var0))).at[d:, d:].set(params.P0)
    return JointCarry(Gaussian(mean, cov), _as_model(params, jnp.zeros(d)))


def jkf_step(
    params: AdaptiveParams,
    carry: JointCarry,
    y,
    *,
    weights: WeightFunction,
    scheme: SigmaPointScheme,
) -> tuple[JointCarry, Estimate]:
    """One joint UKF step on ``s = [p; x]`` (parameter first: see the module docstring)."""
    r, d = params.m0.shape[0], _dim(params)
    lo, hi = p_bounds(params)
    y, mask = _mask(y)

    def f(s):
        return jnp.concatenate([s[:d], polytopic_operator(params, weights, _as_model(params, s[:d])) @ s[d:]])

    Qj = jnp.zeros((r + d, r + d)).at[:d, :d].set(jnp.diag(_vec(params.q_p))).at[d:, d:].set(params.Q)
    # p's standard deviation (its rows and columns) inflated when its corrections run one way, and the state's
    # by the square root of p's largest factor (state_inflation); the correlations kept
    var = jnp.diag(carry.belief.cov)[:d]
    scale, calibration = change_scales_at(params, weights, _as_model(params, carry.belief.mean[:d]))
    alpha = _vec(change_inflation(params, carry.drift, _as_model(params, var), scale))
    g = jnp.full(r + d, jnp.sqrt(state_inflation(alpha))).at[:d].set(jnp.sqrt(alpha))
    prior = Gaussian(carry.belief.mean, carry.belief.cov * g[:, None] * g[None, :])
    pred = ukf_predict(prior, f, Qj, scheme)
    Hj = jnp.concatenate([jnp.zeros((params.H.shape[0], d)), params.H], axis=1)
    post, info = kf_update(pred, y, Hj, params.R, mask)
    p_pred, v_pred = _as_model(params, pred.mean[:d]), _as_model(params, jnp.diag(pred.cov)[:d])
    p_post = jnp.clip(_as_model(params, post.mean[:d]), lo, hi)
    v_post = _as_model(params, jnp.diag(post.cov)[:d])
    drift = change_drift(carry.drift, p_pred, v_pred, p_post, v_post, mask.sum())
    post = Gaussian(post.mean.at[:d].set(_vec(p_post)), post.cov)
    out = Estimate(post.mean[d:], jnp.diag(post.cov)[d:], _as_model(params, post.mean[:d]),
                   reported_p_var(params, drift, v_post, scale, calibration), info.nis,
                   mask.sum(), info.innovation)
    return JointCarry(post, drift), out


# --------------------------------------------------------------------------- modular (dual) UKF


class DualCarry(NamedTuple):
    state: Gaussian  # (r,)
    param: Gaussian  # (d,): d = 1 for a scalar parameter
    sensitivity: jax.Array  # (r,) d x_hat / d p of the state posterior mean (zeros unless "recurrent"); (r, d)
    drift: jax.Array = jnp.zeros(())  # () running mean of p's normalised corrections (see change_drift); (d,)


def mkf_init(params: AdaptiveParams) -> DualCarry:
    d = _dim(params)
    return DualCarry(
        Gaussian(params.m0, params.P0),
        Gaussian(_vec(params.p0), jnp.diag(_vec(params.p_var0))),
        jnp.zeros_like(params.m0) if params.centers.ndim == 1 else jnp.zeros(params.m0.shape + (d,)),
        _as_model(params, jnp.zeros(d)),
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
    lo, hi = p_bounds(params)
    vector = params.centers.ndim == 2
    y, mask = _mask(y)
    p_prev = carry.param.mean  # (d,)
    S_prev = carry.sensitivity if vector else carry.sensitivity[:, None]  # (r, d)

    def A_of(pv):  # (d,) -> A(p)
        return polytopic_operator(params, weights, _as_model(params, pv))

    # p's variance inflated when its corrections run one way, and the state's covariance by state_inflation
    scale, calibration = change_scales_at(params, weights, _as_model(params, p_prev))
    alpha = _vec(change_inflation(params, carry.drift, _as_model(params, jnp.diag(carry.param.cov)), scale))
    x_prev, P_prev = carry.state.mean, state_inflation(alpha) * carry.state.cov
    # Parameter filter: random walk, then update with y_k = H A(p) x_{k-1}(p) + nu.
    if vector:  # each component's standard deviation scaled, their correlations kept
        g = jnp.sqrt(alpha)
        p_pred = Gaussian(carry.param.mean, carry.param.cov * g[:, None] * g[None, :] + jnp.diag(_vec(params.q_p)))
    else:
        p_pred = Gaussian(carry.param.mean, alpha * carry.param.cov + params.q_p)
    if param_noise == "innovation":
        A_pred = A_of(p_pred.mean)
        R_p = params.R + params.H @ (A_pred @ P_prev @ A_pred.T + params.Q) @ params.H.T
    elif param_noise == "sensor":
        R_p = params.R
    else:
        raise ConfigError(f"param_noise must be 'innovation' or 'sensor', got {param_noise!r}")

    def h(p):
        return params.H @ (A_of(p) @ (x_prev + S_prev @ (p - p_prev)))

    p_post, _ = ukf_update(p_pred, y, h, R_p, scheme, mask)
    p_post = Gaussian(jnp.clip(p_post.mean, lo, hi), p_post.cov)
    drift = change_drift(carry.drift, _as_model(params, p_pred.mean), _as_model(params, jnp.diag(p_pred.cov)),
                         _as_model(params, p_post.mean), _as_model(params, jnp.diag(p_post.cov)), mask.sum())
    # State filter with the current parameter estimate.
    p_hat = p_post.mean
    A = A_of(p_hat)
    if sensitivity == "recurrent":
        G = jnp.einsum("ijk,j->ik", jax.jacfwd(A_of)(p_hat), x_prev)  # (r, d): d (A(p) x_prev) / d p
        Q = params.Q + (G @ p_post.cov @ G.T if vector else p_post.cov[0, 0] * jnp.outer(G[:, 0], G[:, 0]))
    else:
        Q = params.Q
    pred = kf_predict(Gaussian(x_prev, P_prev), A, Q)
    post, info = kf_update(pred, y, params.H, params.R, mask)
    if sensitivity == "recurrent":
        D = A @ S_prev + G

        def respond(dcol):  # (I - K H) d: the posterior mean's response to a shift d of the prior mean (y fixed)
            shifted, _ = kf_update(Gaussian(pred.mean + dcol, pred.cov), y, params.H, params.R, mask)
            return shifted.mean - post.mean

        S_new = jax.vmap(respond, in_axes=1, out_axes=1)(D)
    elif sensitivity == "none":
        S_new = S_prev
    else:
        raise ConfigError(f"sensitivity must be 'none' or 'recurrent', got {sensitivity!r}")
    out = Estimate(post.mean, jnp.diag(post.cov), _as_model(params, p_hat),
                   reported_p_var(params, drift, _as_model(params, jnp.diag(p_post.cov)), scale, calibration),
                   info.nis, mask.sum(), info.innovation)
    return DualCarry(post, p_post, S_new if vector else S_new[:, 0], drift), out


# --------------------------------------------------------------------------- multiple-model KF bank


class BankCarry(NamedTuple):
    means: jax.Array  # (q, r) posterior mean of each local model's KF
    covs: jax.Array  # (q, r, r) their covariances
    logp: jax.Array  # (q,) log-probabilities of the models (normalised)


def mmkf_init(params: AdaptiveParams) -> BankCarry:
    q = params.centers.shape[0]
    return BankCarry(
        jnp.broadcast_to(params.m0, (q,) + params.m0.shape),
        jnp.broadcast_to(params.P0, (q,) + params.P0.shape),
        jnp.full((q,), -math.log(q)),
    )


def _log_normalise(logp):
    return logp - logsumexp(logp)


def mmkf_step(params: AdaptiveParams, carry: BankCarry, y) -> tuple[BankCarry, Estimate]:
    r"""One step of the bank of KFs on the local models ``A_i = params.operators[i]`` (at ``c_i = params.centers[i]``).

    Each KF predicts with :math:`A_i` and Q and updates exactly on the reported sensors (k of them):
    innovation :math:`\nu_i = y - H m_i^-`, covariance :math:`S_i`, log-likelihood
    :math:`L_i = -\tfrac12(\nu_i^T S_i^{-1} \nu_i + \log\det S_i + k \log 2\pi)`.  The
    log-probabilities :math:`l_i \leftarrow l_i + L_i` are normalised (log-sum-exp), raised to the floor
    :math:`\log(\text{MMKF\_PROB\_FLOOR} / q)` (:data:`dualest.estimators.spec.MMKF_PROB_FLOOR`: without it a
    model that loses once can never come back when the data change) and normalised again.  A step with no
    sensor is a pure prediction: the probabilities are unchanged.

    Outputs, with the posterior probabilities :math:`\mu_i`: :math:`x = \sum \mu_i m_i`,
    :math:`\mathrm{x\_var} = \sum \mu_i (\mathrm{diag} P_i + (m_i - x)^2)`, :math:`p = \sum \mu_i c_i`,
    :math:`\mathrm{p\_var} = \sum \mu_i (c_i - p)^2`; the innovation and NIS are those of the
    moment-matched predicted measurement mixture under the step's prior probabilities :math:`\mu_i^-`:
    :math:`\nu = \sum \mu_i^- \nu_i`, :math:`S = \sum \mu_i^- (S_i + d_i d_i^T)` with
    :math:`d_i = \nu - \nu_i` (:math:`= H m_i^- - \sum_j \mu_j^- H m_j^-`), NIS :math:`\nu^T S^{-1} \nu`.
    """
    y, mask = _mask(y)
    q = params.centers.shape[0]
    k = mask.sum()

    def one(A, mean, cov):
        post, info = kf_update(kf_predict(Gaussian(mean, cov), A, params.Q), y, params.H, params.R, mask)
        # log det S on the reported rows (the masked ones are the identity's)
        logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(jnp.linalg.cholesky(info.innovation_cov))))
        return post, info, logdet

    post, info, logdet = jax.vmap(one)(params.operators, carry.means, carry.covs)
    loglik = -0.5 * (info.nis + logdet + k * math.log(2.0 * math.pi))
    logp = _log_normalise(carry.logp + loglik)
    logp = _log_normalise(jnp.maximum(logp, math.log(MMKF_PROB_FLOOR / q)))
    logp = jnp.where(k > 0, logp, carry.logp)
    # Moment-matched predicted measurement under the prior probabilities (0 on the missing sensors)
    mu_prior = jnp.exp(carry.logp)
    nu = mu_prior @ info.innovation
    d = nu[None, :] - info.innovation
    S = jnp.einsum("i,iab->ab", mu_prior, info.innovation_cov + d[:, :, None] * d[:, None, :])
    w = solve_triangular(jnp.linalg.cholesky(0.5 * (S + S.T)), nu, lower=True)
    # Mixture of the posteriors
    mu = jnp.exp(logp)
    x = mu @ post.mean
    x_var = mu @ (jnp.diagonal(post.cov, axis1=1, axis2=2) + (post.mean - x) ** 2)
    p = mu @ params.centers
    p_var = mu @ (params.centers - p) ** 2
    return BankCarry(post.mean, post.cov, logp), Estimate(x, x_var, p, p_var, w @ w, k, nu)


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
