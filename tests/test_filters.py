"""Oracle tests for dualest.filters (Kalman and unscented filters).

Oracles:
1. the UKF equals the KF on linear-Gaussian models (the unscented transform is
   exact for linear maps), for random problems and sigma-point parameters;
2. the sequential KF equals the closed-form batch (information-form) posterior
   of a static linear-Gaussian problem;
3. the UKF agrees with filterpy's independent ``UnscentedKalmanFilter`` on a
   nonlinear joint state-parameter problem, step by step;
4. masked (missing) sensors: all masked = identity update, partially masked =
   update with only the reported rows;
5. covariances stay symmetric positive definite over 10^4 steps with a tiny R.
"""

from __future__ import annotations

import dualest  # noqa: F401  (enables float64 in JAX)
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualest.filters import (
    Gaussian,
    MerweScaledSigmaPoints,
    SigmaPointScheme,
    UpdateInfo,
    kf_predict,
    kf_update,
    run_filter,
    symmetrize,
    ukf_predict,
    ukf_update,
    unscented_transform,
)


# --------------------------------------------------------------------- helpers
def random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.1 * np.eye(n))


def random_stable(rng: np.random.Generator, n: int, radius: float = 0.95) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return radius * A / np.max(np.abs(np.linalg.eigvals(A)))


def simulate_linear(rng, F, H, Q, R, x0, steps):
    n, m = F.shape[0], H.shape[0]
    x, ys = x0, []
    for _ in range(steps):
        x = F @ x + rng.multivariate_normal(np.zeros(n), Q)
        ys.append(H @ x + rng.multivariate_normal(np.zeros(m), R))
    return np.array(ys)


def assert_gaussians_close(actual_mean, actual_cov, ref_mean, ref_cov, rtol):
    """Elementwise relative tolerance, floored at rtol * (largest entry)."""
    actual_mean, actual_cov = np.asarray(actual_mean), np.asarray(actual_cov)
    ref_mean, ref_cov = np.asarray(ref_mean), np.asarray(ref_cov)
    np.testing.assert_allclose(
        actual_mean, ref_mean, rtol=rtol, atol=rtol * np.abs(ref_mean).max()
    )
    np.testing.assert_allclose(
        actual_cov, ref_cov, rtol=rtol, atol=rtol * np.abs(ref_cov).max()
    )


# ------------------------------------------------------- sigma points / basics
@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.3, 2.0, -2.0), (0.7, 0.5, 1.0)])
def test_merwe_points_and_weights_match_filterpy(alpha, beta, kappa):
    from filterpy.kalman import MerweScaledSigmaPoints as FPPoints

    rng = np.random.default_rng(3)
    n = 5
    m, P = rng.normal(size=n), random_spd(rng, n)
    ours = MerweScaledSigmaPoints(alpha, beta, kappa)
    ref = FPPoints(n, alpha, beta, kappa)
    assert isinstance(ours, SigmaPointScheme)
    assert ours.num_points(n) == ref.num_sigmas() == 2 * n + 1
    Wm, Wc = ours.weights(n)
    np.testing.assert_allclose(Wm, ref.Wm, rtol=1e-14)
    np.testing.assert_allclose(Wc, ref.Wc, rtol=1e-14)
    # Same SET and ORDER of points: our lower-Cholesky columns are filterpy's
    # upper-Cholesky rows.
    np.testing.assert_allclose(ours.points(jnp.asarray(m), jnp.asarray(P)),
                               ref.sigma_points(m, P), rtol=1e-13, atol=1e-13)
    # The points reproduce the mean and covariance exactly.
    ut = unscented_transform(ours.points(jnp.asarray(m), jnp.asarray(P)), Wm, Wc, None)
    assert_gaussians_close(ut.mean, ut.cov, m, P, rtol=1e-12)


def test_merwe_validation_and_static_pytree():
    with pytest.raises(ValueError):
        MerweScaledSigmaPoints(alpha=0.0)
    with pytest.raises(ValueError):
        MerweScaledSigmaPoints(jitter=-1.0)
    with pytest.raises(ValueError):
        MerweScaledSigmaPoints(kappa=-3.0).weights(3)
    # The scheme passes through jit as a static argument (hashable pytree).
    belief = Gaussian(jnp.ones(3), jnp.eye(3))
    out = jax.jit(lambda b, s: ukf_predict(b, jnp.sin, 0.1 * jnp.eye(3), s))(
        belief, MerweScaledSigmaPoints(0.5)
    )
    assert np.all(np.isfinite(out.cov))


def test_symmetrize():
    A = jnp.arange(9.0).reshape(3, 3)
    S = symmetrize(A)
    np.testing.assert_array_equal(S, S.T)
    np.testing.assert_allclose(S, (A + A.T) / 2)


# ----------------------------------------- 1. UKF == KF on linear-Gaussian models
def _linear_runs(F, H, Q, R, m0, P0, ys, scheme):
    """Run the KF and the UKF (f(x) = F x, h(x) = H x) side by side in one scan."""

    def step(carry, y):
        kf_b, ukf_b = carry
        kf_b, kf_i = kf_update(kf_predict(kf_b, F, Q), y, H, R)
        ukf_b = ukf_predict(ukf_b, lambda x: F @ x, Q, scheme)
        ukf_b, ukf_i = ukf_update(ukf_b, y, lambda x: H @ x, R, scheme)
        return (kf_b, ukf_b), ((kf_b, kf_i), (ukf_b, ukf_i))

    init = Gaussian(m0, P0)
    _, (kf, ukf) = run_filter(step, (init, init), ys)
    return kf, ukf


@settings(max_examples=6, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(5, 11),
    m=st.integers(3, 4),
    alpha=st.floats(0.3, 1.0),
    beta=st.floats(0.0, 3.0),
    kappa_rule=st.sampled_from(["zero", "three_minus_n", "one"]),
)
def test_ukf_equals_kf_on_linear_gaussian_model(seed, n, m, alpha, beta, kappa_rule):
    rng = np.random.default_rng(seed)
    kappa = {"zero": 0.0, "three_minus_n": 3.0 - n, "one": 1.0}[kappa_rule]
    F, H = random_stable(rng, n), rng.normal(size=(m, n))
    Q, R, P0 = random_spd(rng, n, 0.1), random_spd(rng, m, 0.1), random_spd(rng, n)
    m0 = rng.normal(size=n)
    ys = simulate_linear(rng, F, H, Q, R, rng.normal(size=n), steps=50)
    scheme = MerweScaledSigmaPoints(alpha, beta, kappa)
    args = [jnp.asarray(a) for a in (F, H, Q, R, m0, P0, ys)]
    (kf_b, kf_i), (ukf_b, ukf_i) = jax.jit(_linear_runs, static_argnums=7)(*args, scheme)
    assert np.all(np.isfinite(kf_b.cov))
    assert_gaussians_close(ukf_b.mean, ukf_b.cov, kf_b.mean, kf_b.cov, rtol=1e-10)
    np.testing.assert_allclose(ukf_i.nis, kf_i.nis, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ukf_i.innovation_cov, kf_i.innovation_cov, rtol=1e-10, atol=1e-12)


# ------------------------------ 2. sequential KF == closed-form batch posterior
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kf_matches_batch_information_form_posterior(seed):
    rng = np.random.default_rng(seed)
    n, m, K = 4, 2, 8
    m0, P0 = rng.normal(size=n), random_spd(rng, n)
    x_true = rng.normal(size=n)
    Hs = rng.normal(size=(K, m, n))
    Rs = np.stack([random_spd(rng, m, 0.3) for _ in range(K)])  # correlated noise
    ys = np.stack([H @ x_true + rng.multivariate_normal(np.zeros(m), R) for H, R in zip(Hs, Rs)])

    # closed form: Lambda = P0^-1 + sum H^T R^-1 H, eta = P0^-1 m0 + sum H^T R^-1 y
    Lam = np.linalg.inv(P0) + sum(H.T @ np.linalg.solve(R, H) for H, R in zip(Hs, Rs))
    eta = np.linalg.solve(P0, m0) + sum(H.T @ np.linalg.solve(R, y) for H, R, y in zip(Hs, Rs, ys))
    P_batch = np.linalg.inv(Lam)
    m_batch = P_batch @ eta

    eye, zero = jnp.eye(n), jnp.zeros((n, n))

    def step(b, data):
        y, H, R = data
        b, _ = kf_update(kf_predict(b, eye, zero), y, H, R)  # static: F = I, Q = 0
        return b, None

    post, _ = run_filter(step, Gaussian(jnp.asarray(m0), jnp.asarray(P0)),
                         (jnp.asarray(ys), jnp.asarray(Hs), jnp.asarray(Rs)))
    assert_gaussians_close(post.mean, post.cov, m_batch, P_batch, rtol=1e-10)


# ------------------------- 3. agreement with filterpy on a nonlinear joint problem
def _A_of_p(p, xp):
    """Damped rotation of (x0, x1) and decay of x2, all depending smoothly on p."""
    rho = 0.97 + 0.02 * xp.tanh(p)
    th = 0.3 + 0.2 * xp.sin(p)
    d = xp.exp(-0.1 * (1.0 + p**2))
    c, s = rho * xp.cos(th), rho * xp.sin(th)
    return xp.stack([xp.stack([c, -s, 0.0 * p]),
                     xp.stack([s, c, 0.0 * p]),
                     xp.stack([0.1 + 0.0 * p, 0.0 * p, d])])


def _joint_f(z, xp):
    x, p = z[:3], z[3]
    return xp.concatenate([_A_of_p(p, xp) @ x, z[3:]])  # p_{k+1} = p_k


H_JOINT = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


@pytest.mark.parametrize("order", ["xp", "px"])
@pytest.mark.parametrize("alpha,beta,kappa", [(1.0, 2.0, 0.0), (0.5, 2.0, 3.0 - 4), (0.8, 0.0, 1.0)])
def test_ukf_matches_filterpy_on_nonlinear_joint_estimation(alpha, beta, kappa, order):
    """Both state orders: [x; p] and [p; x] (the apROM-jKF's), whose sigma points differ."""
    from filterpy.kalman import MerweScaledSigmaPoints as FPPoints
    from filterpy.kalman import UnscentedKalmanFilter

    rng = np.random.default_rng(7)
    steps, p_true, sx, sy = 100, 0.8, 0.05, 0.05
    x = np.array([1.0, 0.0, 0.5, p_true])
    ys = []
    for _ in range(steps):
        x = _joint_f(x, np) + np.r_[sx * rng.normal(size=3), 0.0]
        ys.append(H_JOINT @ x + sy * rng.normal(size=2))
    ys = np.array(ys)

    m0 = np.array([0.5, 0.5, 0.0, 0.0])
    P0 = np.diag([1.0, 1.0, 1.0, 0.5])
    Q = np.diag([sx**2] * 3 + [1e-6])
    R = sy**2 * np.eye(2)
    # state order: s = z[perm] (z = [x; p] as simulated); "px" puts p first
    perm = np.array([0, 1, 2, 3]) if order == "xp" else np.array([3, 0, 1, 2])
    inv = np.argsort(perm)
    m0, P0, Q, Hs = m0[perm], P0[np.ix_(perm, perm)], Q[np.ix_(perm, perm)], H_JOINT[:, perm]
    ip = int(inv[3])  # index of p in the state

    def f(s, xp):
        return _joint_f(s[inv], xp)[perm]

    # filterpy reference (fx(x, dt), hx(x); mutates its attributes each call)
    ref = UnscentedKalmanFilter(dim_x=4, dim_z=2, dt=1.0,
                                hx=lambda z: Hs @ z, fx=lambda z, dt: f(z, np),
                                points=FPPoints(4, alpha, beta, kappa))
    ref.x, ref.P, ref.Q, ref.R = m0.copy(), P0.copy(), Q.copy(), R.copy()
    ref_prior, ref_post = [], []
    for y in ys:
        ref.predict()
        ref_prior.append((ref.x.copy(), ref.P.copy()))
        ref.update(y)
        ref_post.append((ref.x.copy(), ref.P.copy()))

    scheme = MerweScaledSigmaPoints(alpha, beta, kappa)
    Hj, Qj, Rj = jnp.asarray(Hs), jnp.asarray(Q), jnp.asarray(R)

    def step(b, y):
        prior = ukf_predict(b, lambda z: f(z, jnp), Qj, scheme)
        post, _ = ukf_update(prior, y, lambda z: Hj @ z, Rj, scheme)
        return post, (prior, post)

    _, (prior, post) = jax.jit(lambda ys: run_filter(step, Gaussian(jnp.asarray(m0), jnp.asarray(P0)), ys))(jnp.asarray(ys))

    for k in range(steps):
        assert_gaussians_close(prior.mean[k], prior.cov[k], *ref_prior[k], rtol=1e-8)
        assert_gaussians_close(post.mean[k], post.cov[k], *ref_post[k], rtol=1e-8)
    # the problem is genuinely nonlinear in p and informative about it
    p_hat, p_std = float(post.mean[-1, ip]), float(np.sqrt(post.cov[-1, ip, ip]))
    assert p_std < 0.5 * np.sqrt(P0[ip, ip])
    assert abs(p_hat - p_true) < 4 * p_std


# ------------------------------------------------------------------ 4. masks
def _nonlinear_h(x):
    return jnp.stack([jnp.sin(x[0]), x[1] ** 2, x[0] * x[2], jnp.tanh(x[3]), x[1] + x[2]])


def _make_update_problem(seed=0, n=4, m=5):
    rng = np.random.default_rng(seed)
    belief = Gaussian(jnp.asarray(rng.normal(size=n)), jnp.asarray(random_spd(rng, n)))
    H = jnp.asarray(rng.normal(size=(m, n)))
    R = jnp.asarray(random_spd(rng, m, 0.5))  # full (correlated) noise covariance
    y = jnp.asarray(rng.normal(size=m))
    return belief, H, R, y


SCHEME = MerweScaledSigmaPoints(alpha=0.8, beta=2.0, kappa=0.0)


@pytest.mark.parametrize("kind", ["kf", "ukf"])
def test_all_masked_update_is_identity(kind):
    belief, H, R, _ = _make_update_problem()
    y = jnp.full(H.shape[0], jnp.nan)  # missing readings may be NaN
    mask = jnp.zeros(H.shape[0], dtype=bool)
    if kind == "kf":
        upd = jax.jit(lambda b, y, mk: kf_update(b, y, H, R, mk))
    else:
        upd = jax.jit(lambda b, y, mk: ukf_update(b, y, _nonlinear_h, R, SCHEME, mk))
    post, info = upd(belief, y, mask)
    np.testing.assert_array_equal(post.mean, belief.mean)
    np.testing.assert_array_equal(post.cov, belief.cov)
    assert float(info.nis) == 0.0
    np.testing.assert_array_equal(info.innovation, 0.0)


@pytest.mark.parametrize("kind", ["kf", "ukf"])
def test_partial_mask_equals_update_with_reported_rows(kind):
    belief, H, R, y = _make_update_problem()
    mask_np = np.array([True, False, True, False, True])
    idx = np.flatnonzero(mask_np)
    y_nan = y.at[~mask_np].set(jnp.nan)
    R_sub = R[np.ix_(idx, idx)]

    @jax.jit
    def run(belief, y, y_nan, mask):
        if kind == "kf":
            masked = kf_update(belief, y_nan, H, R, mask)
            subset = kf_update(belief, y[idx], H[idx], R_sub)
            full = kf_update(belief, y, H, R)
        else:
            masked = ukf_update(belief, y_nan, _nonlinear_h, R, SCHEME, mask)
            subset = ukf_update(belief, y[idx], lambda x: _nonlinear_h(x)[idx], R_sub, SCHEME)
            full = ukf_update(belief, y, _nonlinear_h, R, SCHEME)
        return masked, subset, full[0]

    (post_m, info_m), (post_s, info_s), full = run(belief, y, y_nan, jnp.asarray(mask_np))
    # Changing the mask changes the answer (the mask is not a no-op) ...
    assert np.abs(np.asarray(full.mean - post_m.mean)).max() > 1e-3
    # ... and equals the reduced update to round-off.
    np.testing.assert_allclose(post_m.mean, post_s.mean, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(post_m.cov, post_s.cov, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(info_m.nis, info_s.nis, rtol=1e-12)
    np.testing.assert_allclose(info_m.innovation[idx], info_s.innovation, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(info_m.innovation[~mask_np], 0.0)
    np.testing.assert_allclose(info_m.innovation_cov[np.ix_(idx, idx)], info_s.innovation_cov,
                               rtol=1e-12, atol=1e-13)


def test_mask_all_true_equals_no_mask():
    belief, H, R, y = _make_update_problem()
    (a, ia), (b, ib) = jax.jit(
        lambda b, y: (kf_update(b, y, H, R, jnp.ones(5, dtype=bool)), kf_update(b, y, H, R))
    )(belief, y)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-14)
    np.testing.assert_allclose(a.mean, b.mean, rtol=1e-14)
    assert isinstance(ia, UpdateInfo)
    np.testing.assert_allclose(ia.nis, ib.nis, rtol=1e-14)


# ------------------------------------------ 5. covariance stays SPD over long runs
def _stress_system(n=6, m=3, seed=1):
    rng = np.random.default_rng(seed)
    Qr, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return jnp.asarray(0.999 * Qr), jnp.asarray(rng.normal(size=(m, n))), rng


def _long_run(path, q, jitter, steps=10_000):
    F, H, rng = _stress_system()
    n, m = H.shape[1], H.shape[0]
    Q, R = q * jnp.eye(n), 1e-12 * jnp.eye(m)
    scheme = MerweScaledSigmaPoints(1.0, 2.0, 0.0, jitter=jitter)
    f = lambda x: F @ x + 0.01 * jnp.sin(x)  # mildly nonlinear dynamics for the UKF

    def step(b, y):
        if path == "kf":
            b = kf_predict(b, F, Q)
        else:
            b = ukf_predict(b, f, Q, scheme)
        if path == "ukf":
            b, _ = ukf_update(b, y, lambda x: H @ x, R, scheme)
        else:
            b, _ = kf_update(b, y, H, R)
        P = b.cov
        return b, (jnp.linalg.eigvalsh(P), jnp.abs(P - P.T).max())

    ys = jnp.asarray(rng.normal(size=(steps, m)))
    _, (eigs, asym) = jax.jit(lambda ys: run_filter(step, Gaussian(jnp.zeros(n), jnp.eye(n)), ys))(ys)
    return np.asarray(eigs), np.asarray(asym)


@pytest.mark.parametrize("path", ["kf", "ukf", "ukf_predict+kf_update"])
def test_covariance_stays_spd_with_tiny_R_and_large_Q(path):
    # Q / R = 1e13: posterior eigenvalues span ~1e-13 .. 1e2, i.e. a condition
    # number near 1e15 (still resolvable in float64).
    eigs, asym = _long_run(path, q=10.0, jitter=0.0)
    assert np.all(np.isfinite(eigs))
    assert np.all(asym == 0.0)  # symmetrised after every step: exactly symmetric
    assert eigs.min() > 0.0


@pytest.mark.parametrize("path", ["ukf", "ukf_predict+kf_update"])
def test_jitter_keeps_ukf_alive_beyond_float64_conditioning(path):
    # Q / R = 1e16: the exact posterior is singular to float64 precision, so
    # round-off makes some eigenvalues slightly negative and a plain Cholesky
    # of P fails (NaN) after the first step. A tiny jitter keeps the sigma
    # points defined; P stays positive semi-definite to round-off.
    eigs, asym = _long_run(path, q=1e4, jitter=1e-9)
    assert np.all(np.isfinite(eigs))
    assert np.all(asym == 0.0)
    scale = np.abs(eigs).max(axis=1)
    assert np.all(eigs.min(axis=1) > -1e-14 * eigs.shape[1] * scale)
