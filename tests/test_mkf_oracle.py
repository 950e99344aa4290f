"""The modular filter (apROM-mKF) against one step written out in NumPy from its equations.

Oracle (independent of the package's filter code; the weights are the closed forms of
``_shared.closed_form_weights``), per step k with the previous posteriors
``x, P`` (state) and ``p, v`` (parameter):

1. random walk: ``v^- = v + q_p``;
2. three sigma points of the scalar p (van der Merwe, ``n = 1``): ``p, p +- sqrt((1 + lambda)(v^- + jitter))``,
   ``W^m_0 = lambda / (1 + lambda)``, ``W^c_0 = W^m_0 + 1 - alpha^2 + beta``, ``W_{1,2} = 1 / (2 (1 + lambda))``;
3. observation ``h(p_i) = H A(clip(p_i)) x`` on the reported rows (NaN = missing);
4. noise ``R_p = R + H (A(p) P A(p)^T + Q) H^T`` ("innovation", A at the predicted mean) or ``R`` ("sensor");
5. UKF update of p (``K = P_pz S^-1``, ``v^+ = v^- + jitter - K S K^T``: the sigma points represent
   ``v^- + jitter``, :func:`dualest.filters.unscented.ukf_update`), then ``p^+ = clip(p^+)``;
6. KF with ``A(p^+)``: ``x^- = A x``, ``P^- = A P A^T + Q``, update on the reported rows, Joseph form.

Both engines running the same ``estimators.dual_ukf`` spec (JAX ``estimators.mkf_step`` and the
compiled kernel) must follow it to ~1e-10 in every mean, covariance, p and var p, for both noise
models, missing sensors, softmax and linear weights, and a parameter coordinate p^a with a != 1 (log p).
"""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _shared import adaptive_params, polytopic_np, simulate_linear
from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, SoftmaxWeights

TOL = 1e-10


def explicit_mkf_step(params, weights, scheme, param_noise, x, P, p, v, y):
    """One mKF step from the equations (module docstring); returns ``(x, P, p, v, nis)``."""
    ops_Q, H, R = np.asarray(params.Q), np.asarray(params.H), np.asarray(params.R)
    lo, hi = float(params.centers[0]), float(params.centers[-1])
    alpha, beta, kappa, jitter = scheme.alpha, scheme.beta, scheme.kappa, scheme.jitter
    # 1-2: random walk and the three sigma points of p
    v_pred = v + float(params.q_p)
    lam = alpha**2 * (1.0 + kappa) - 1.0
    c = 1.0 + lam
    d = np.sqrt(c * (v_pred + jitter))
    pts = np.array([p, p + d, p - d])
    Wm = np.array([lam / c, 0.5 / c, 0.5 / c])
    Wc = Wm.copy()
    Wc[0] += 1.0 - alpha**2 + beta
    rep = np.isfinite(y)
    Hr = H[rep]
    # 4: the parameter filter's observation noise
    if param_noise == "innovation":
        Ap = polytopic_np(params, weights, p)
        R_p = R + H @ (Ap @ P @ Ap.T + ops_Q) @ H.T
    else:
        R_p = R
    # 3, 5: UKF update of p with h(p) = H A(clip(p)) x
    if rep.any():
        Z = np.stack([Hr @ polytopic_np(params, weights, pt) @ x for pt in pts])
        y_hat = Wm @ Z
        dZ = Z - y_hat
        S = (dZ * Wc[:, None]).T @ dZ + R_p[np.ix_(rep, rep)]
        P_pz = (Wc * (pts - p)) @ dZ
        K = np.linalg.solve(S, P_pz)  # S symmetric: K^T = S^-1 P_pz
        p_post = p + K @ (y[rep] - y_hat)
        v_post = v_pred + jitter - K @ S @ K  # the points' own variance is v^- + jitter (see ukf_update)
    else:
        p_post, v_post = p, v_pred
    p_post = min(max(p_post, lo), hi)
    # 6: state KF with A(p_hat), Joseph form
    A = polytopic_np(params, weights, p_post)
    x_pred = A @ x
    P_pred = A @ P @ A.T + ops_Q
    if not rep.any():
        return x_pred, P_pred, p_post, v_post, 0.0
    Rr = R[np.ix_(rep, rep)]
    S = Hr @ P_pred @ Hr.T + Rr
    Kx = P_pred @ Hr.T @ np.linalg.inv(S)
    innov = y[rep] - Hr @ x_pred
    IKH = np.eye(len(x)) - Kx @ Hr
    return x_pred + Kx @ innov, IKH @ P_pred @ IKH.T + Kx @ Rr @ Kx.T, p_post, v_post, innov @ np.linalg.solve(S, innov)


def _problem():
    """r = 3, m = 2, q = 4 positive nodes; data from the model at p = 2.2; the prior p0 = 3.6 with
    var 0.5 puts the first sigma points beyond the last node (the clip is active); sensors missing
    at some steps, none at step 6."""
    params = adaptive_params(seed=3, p0=3.6, p_var0=0.5, q_p=1e-3, q=0.05, rv=0.01)
    A = polytopic_np(params, SoftmaxWeights(0.1), 2.2)
    _, ys = simulate_linear(A, params.Q, params.H, params.R, params.m0, params.P0, T=12, n_runs=1, seed=5)
    ys = ys[0]
    ys[2, 0] = np.nan
    ys[6] = np.nan
    ys[9, 1] = np.nan
    return params, ys


CASES = [
    (SoftmaxWeights(1e-2), MerweScaledSigmaPoints()),
    (SoftmaxWeights(0.3, power=0.0), MerweScaledSigmaPoints(alpha=0.5, beta=2.0, kappa=1.0, jitter=1e-9)),
    (LinearInterpWeights(power=0.0), MerweScaledSigmaPoints(alpha=0.8, beta=1.0, kappa=0.5)),
]
IDS = ["softmax", "softmax-log", "linear-log"]


def _spec(weights, scheme, param_noise):
    return est.dual_ukf(weights, scheme, est.MKFOptions(param_noise=param_noise))


@lru_cache(maxsize=None)
def _jax_run(weights, scheme, param_noise):
    """The JAX filter over a whole sequence, returning every step's carry and output (one compilation
    per (weights, scheme, noise) for the whole module)."""
    e = est.build(_spec(weights, scheme, param_noise))

    def run(params, ys):
        def body(c, y):
            c, out = e.step(params, c, y)
            return c, (c, out)

        return jax.lax.scan(body, e.init(params), ys)[1]

    return jax.jit(run)


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    err = float(np.max(np.abs(a - b)))
    scale = max(1.0, float(np.max(np.abs(b))))
    assert err <= TOL * scale, f"{what}: max |engine - explicit| = {err:.3e}"


@pytest.mark.parametrize("param_noise", ["innovation", "sensor"])
@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_both_engines_follow_the_explicit_mkf_step(case, param_noise):
    weights, scheme = case
    params, ys = _problem()
    carries, outs = _jax_run(weights, scheme, param_noise)(params, jnp.asarray(ys))
    prep = est.engine.prepare(_spec(weights, scheme, param_noise), params, batch=1)
    # oracle, JAX and compiled each carry their own state (errors would accumulate, not cancel)
    x, P = np.asarray(params.m0), np.asarray(params.P0)
    p, v = float(params.p0), float(params.p_var0)
    fc = None
    moved = []
    for k, y in enumerate(ys):
        x, P, p_new, v, nis = explicit_mkf_step(params, weights, scheme, param_noise, x, P, p, v, y)
        moved.append(abs(p_new - p))
        p = p_new
        res = nb.run(prep, y[None, None], threads=1, carry=fc)
        fc = (res.final.mean, res.final.cov, res.final.param)
        for name, (pm, vm, xm, Pm, nm) in {
            "jax": (carries.param.mean[k, 0], carries.param.cov[k, 0, 0], carries.state.mean[k], carries.state.cov[k],
                    outs.nis[k]),
            "numba": (res.final.param[0, 0], res.final.param[0, 1], res.final.mean[0], res.final.cov[0],
                      res.estimates.nis[0, 0]),
        }.items():
            _close(pm, p, f"{name} p at step {k}")
            _close(vm, v, f"{name} var p at step {k}")
            _close(xm, x, f"{name} x at step {k}")
            _close(Pm, P, f"{name} P at step {k}")
            _close(nm, nis, f"{name} nis at step {k}")
    # the test exercises the parameter filter: p moves (not at the fully missing step 6)
    assert min(moved[:6]) > 1e-6 and moved[6] == 0.0
    assert 1.0 <= p <= 4.0


def test_the_innovation_noise_includes_the_process_noise():
    """Direct check of step 4: with P = 0 and a deterministic prior, the innovation noise is R + H Q H^T,
    so the first parameter update equals the 'sensor' update with R replaced by R + H Q H^T."""
    params, ys = _problem()
    params = params._replace(P0=jnp.zeros_like(params.P0))
    w, scheme = SoftmaxWeights(1e-2), MerweScaledSigmaPoints()
    H, Q, R = (np.asarray(a) for a in (params.H, params.Q, params.R))
    with_q = params._replace(R=jnp.asarray(R + H @ Q @ H.T))
    y = jnp.asarray(ys)  # the whole sequence (the compiled shape); step 0 is compared
    _, out_innov = _jax_run(w, scheme, "innovation")(params, y)
    _, out_sens = _jax_run(w, scheme, "sensor")(with_q, y)
    np.testing.assert_allclose(float(out_innov.p[0]), float(out_sens.p[0]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(float(out_innov.p_var[0]), float(out_sens.p_var[0]), rtol=0, atol=1e-12)
    ref = est.run(_spec(w, scheme, "innovation"), params, ys[None, :1], engine="numba", threads=1)
    np.testing.assert_allclose([ref.p[0, 0], ref.p_var[0, 0]], [float(out_sens.p[0]), float(out_sens.p_var[0])], rtol=0,
                               atol=1e-12)
