"""Estimator oracles: reductions to the exact KF, parameter convergence on a system with a known answer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest.filters.kalman import Gaussian, kf_predict, kf_update
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import SoftmaxWeights


def _adaptive(kind, w):
    """The JAX reference estimator of the jKF or the mKF with weights ``w``."""
    return est.build(est.joint_ukf(w) if kind == "jkf" else est.dual_ukf(w))


def rotation_bank(thetas, rho=0.995):
    """Local operators: 2x2 damped rotations with frequency theta_i (one per training p)."""
    ops = []
    for th in thetas:
        c, s = np.cos(th), np.sin(th)
        ops.append(rho * np.array([[c, -s], [s, c]]))
    return np.array(ops)


def make_problem(p_true=0.3, K=1500, seed=0, noise=0.05):
    centers = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    thetas = 0.1 + 0.3 * centers
    ops = rotation_bank(thetas, rho=1.0)
    w = SoftmaxWeights(1e-2)
    A_true = np.asarray(jnp.tensordot(w(p_true, jnp.asarray(centers), 1.0), jnp.asarray(ops), 1))
    rng = np.random.default_rng(seed)
    x = np.array([1.0, 0.0])
    xs = []
    for _ in range(K):
        xs.append(x)
        x = A_true @ x
    xs = np.array(xs)
    H = np.array([[1.0, 0.0]])
    ys = xs @ H.T + noise * rng.standard_normal((K, 1))
    params = est.AdaptiveParams(
        operators=jnp.asarray(ops),
        centers=jnp.asarray(centers),
        Q=1e-4 * jnp.eye(2),
        H=jnp.asarray(H),
        R=noise**2 * jnp.eye(1),
        m0=jnp.zeros(2),
        P0=jnp.eye(2),
        p0=jnp.asarray(0.5),
        p_var0=jnp.asarray(1 / 12),
        q_p=jnp.asarray(1e-8),
    )
    return params, w, xs, ys, A_true


def test_kf_step_equals_the_generic_filter_functions():
    params, w, xs, ys, A = make_problem()
    kp = est.KFParams(jnp.asarray(A), params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.3))
    out = est.build(est.rrom_kf()).filter(kp, jnp.asarray(ys[:50]))
    b = Gaussian(params.m0, params.P0)
    for k in range(50):
        b, _ = kf_update(kf_predict(b, jnp.asarray(A), params.Q), jnp.asarray(ys[k]), params.H, params.R)
        np.testing.assert_allclose(out.x[k], b.mean, atol=1e-12)


@pytest.mark.parametrize("make", ["jkf", "mkf"])
def test_with_a_known_parameter_the_adaptive_filters_reduce_to_the_kf(make):
    """p prior variance ~0 at a training p: the joint/dual filters must equal the KF with A_i."""
    params, w, xs, ys, _ = make_problem()
    params = params._replace(p0=jnp.asarray(0.4), p_var0=jnp.asarray(1e-14), q_p=jnp.asarray(0.0))
    A = est.polytopic_operator(params, w, 0.4)
    kp = est.KFParams(A, params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.4))
    ref = est.build(est.rrom_kf()).filter(kp, jnp.asarray(ys))
    e = _adaptive(make, w)
    out = e.filter(params, jnp.asarray(ys))
    np.testing.assert_allclose(out.x, ref.x, atol=1e-6)
    np.testing.assert_allclose(out.p, 0.4, atol=1e-6)


@pytest.mark.parametrize("p_true", [0.3, 0.5, 0.7])
@pytest.mark.parametrize("make", ["jkf", "mkf"])
def test_adaptive_filters_find_the_parameter_between_training_values(make, p_true):
    params, w, xs, ys, _ = make_problem(p_true=p_true)
    e = _adaptive(make, w)
    out = jax.jit(e.filter)(params, jnp.asarray(ys))
    assert abs(float(out.p[-1]) - p_true) < 0.01
    err = np.mean(np.sum((np.asarray(out.x[-500:]) - xs[-500:]) ** 2, axis=1))
    # the oracle: a KF that knows p; once p is found the adaptive filter is as good
    A = est.polytopic_operator(params, w, p_true)
    kp = est.KFParams(A, params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(p_true))
    ref = est.build(est.rrom_kf()).filter(kp, jnp.asarray(ys))
    err_ref = np.mean(np.sum((np.asarray(ref.x[-500:]) - xs[-500:]) ** 2, axis=1))
    assert err < 1.5 * err_ref
    # while a KF with a wrong training model (p = 0) is much worse
    kp0 = kp._replace(A=params.operators[0])
    bad = est.build(est.rrom_kf()).filter(kp0, jnp.asarray(ys))
    err_bad = np.mean(np.sum((np.asarray(bad.x[-500:]) - xs[-500:]) ** 2, axis=1))
    assert err < err_bad / 5


def test_parameter_estimate_stays_in_the_training_range():
    params, w, xs, ys, _ = make_problem(p_true=1.0)
    # a prior far outside and a huge walk: the mean is clipped to [0, 1] at every step
    params = params._replace(p0=jnp.asarray(0.5), q_p=jnp.asarray(1.0))
    for e in (_adaptive("jkf", w), _adaptive("mkf", w)):
        out = e.filter(params, jnp.asarray(ys[:300]))
        assert np.all(np.asarray(out.p) >= 0.0) and np.all(np.asarray(out.p) <= 1.0)
        assert np.isfinite(np.asarray(out.x)).all()


@pytest.mark.parametrize("make", ["kf", "jkf", "mkf"])
def test_a_step_with_no_sensor_is_a_pure_prediction(make):
    params, w, xs, ys, A = make_problem()
    ys = np.array(ys[:20])
    ys[10] = np.nan
    if make == "kf":
        kp = est.KFParams(jnp.asarray(A), params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.3))
        e, prm = est.build(est.rrom_kf()), kp
    else:
        e, prm = _adaptive(make, w), params
    carry = e.init(prm)
    outs = []
    for k in range(11):
        carry_before = carry
        carry, o = e.step(prm, carry, jnp.asarray(ys[k]))
        outs.append(o)
    assert int(outs[10].n_reported) == 0
    assert int(outs[9].n_reported) == 1
    assert np.isfinite(np.asarray(outs[10].x)).all()
    if make == "kf":
        pred = kf_predict(carry_before, jnp.asarray(A), params.Q)
        np.testing.assert_allclose(outs[10].x, pred.mean, atol=1e-14)


def test_filters_vmap_over_measurement_batches():
    params, w, xs, ys, _ = make_problem()
    batch = jnp.stack([jnp.asarray(ys[:200]), jnp.asarray(ys[:200]) + 0.01])
    e = est.build(est.joint_ukf(w, MerweScaledSigmaPoints()))
    out = jax.vmap(e.filter, in_axes=(None, 0))(params, batch)
    single = e.filter(params, batch[1])
    np.testing.assert_allclose(out.x[1], single.x, atol=1e-12)


@pytest.mark.parametrize("make", ["kf", "jkf", "mkf"])
def test_innovations_are_reported_and_match_nis(make):
    params, w, xs, ys, A = make_problem()
    if make == "kf":
        prm = est.KFParams(jnp.asarray(A), params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.3))
        e = est.build(est.rrom_kf())
    else:
        prm, e = params, _adaptive(make, w)
    out = e.filter(prm, jnp.asarray(ys[:100]))
    assert out.innovation.shape == (100, 1)
    # for a scalar measurement, NIS = v^2 / S with S >= R: so NIS <= v^2 / R
    assert np.all(np.asarray(out.nis) <= np.asarray(out.innovation[:, 0]) ** 2 / float(params.R[0, 0]) + 1e-12)
    assert np.mean(np.asarray(out.nis)) > 0.1


# --------------------------------------------------------------------------- joint UKF: state order [p; x]


def test_jkf_carry_is_ordered_parameter_first():
    params, w, xs, ys, _ = make_problem()
    carry = est.jkf_init(params)
    mean, cov = (np.asarray(a) for a in carry.belief)
    np.testing.assert_array_equal(mean, np.r_[float(params.p0), np.asarray(params.m0)])
    want = np.zeros((3, 3))
    want[0, 0] = float(params.p_var0)
    want[1:, 1:] = params.P0
    np.testing.assert_array_equal(cov, want)
    carry, out = est.build(est.joint_ukf(w)).step(params, carry, jnp.asarray(ys[0]))
    mean, cov = (np.asarray(a) for a in carry.belief)
    assert float(out.p) == mean[0] and float(out.p_var) == cov[0, 0]
    np.testing.assert_array_equal(out.x, mean[1:])
    np.testing.assert_array_equal(out.x_var, np.diag(cov)[1:])


def _explicit_jkf_step(params, w, mean, cov, y, order):
    """One joint UKF step written out in NumPy, on a belief stored as [p; x].

    The van der Merwe points (alpha 1, beta 2, kappa 0) come from the lower Cholesky
    factor of the covariance taken in the state order ``order``: "px" (p first, the
    estimator's choice) or "xp" (p last).  Returns the posterior (mean, cov) as [p; x],
    and the sigma points.
    """
    n = mean.shape[0]
    r = n - 1
    perm = np.arange(n) if order == "px" else np.r_[np.arange(1, n), 0]
    L = np.linalg.cholesky(n * cov[np.ix_(perm, perm)])  # lambda = 0: (n + lambda) P = n P
    Lpx = np.empty_like(L)
    Lpx[perm] = L  # the factor's columns expressed in the [p; x] layout
    X = np.vstack([mean, mean + Lpx.T, mean - Lpx.T])
    Wm = np.full(2 * n + 1, 0.5 / n)
    Wm[0] = 0.0
    Wc = Wm.copy()
    Wc[0] = 2.0
    ops = np.asarray(params.operators)
    FX = np.empty_like(X)
    for i, s in enumerate(X):
        A = np.asarray(est.polytopic_operator(params, w, s[0]))
        FX[i] = np.r_[s[0], A @ s[1:]]
    mp = Wm @ FX
    D = FX - mp
    P = (D * Wc[:, None]).T @ D
    P[0, 0] += float(params.q_p)
    P[1:, 1:] += np.asarray(params.Q)
    H = np.hstack([np.zeros((np.shape(params.H)[0], 1)), np.asarray(params.H)])
    S = H @ P @ H.T + np.asarray(params.R)
    K = P @ H.T @ np.linalg.inv(S)
    post_m = mp + K @ (y - H @ mp)
    post_P = P - K @ S @ K.T
    post_m[0] = np.clip(post_m[0], params.centers[0], params.centers[-1])
    return post_m, post_P, X


def test_jkf_sigma_points_come_from_the_parameter_first_cholesky_factor():
    """The JAX jKF equals the UKF written out with the [p; x] factor, and differs from the [x; p] one.

    With p first, the factor's first row is (L_00, 0, ..., 0): all sigma points but two have p = m_p.
    """
    params, w, xs, ys, _ = make_problem(p_true=0.35)
    params = params._replace(p_var0=jnp.asarray(0.05))
    e = est.build(est.joint_ukf(w))
    step = jax.jit(lambda c, y: e.step(params, c, y))
    carry = e.init(params)
    diff_xp = 0.0
    for k in range(30):
        mean, cov = (np.asarray(a) for a in carry.belief)
        ref_m, ref_P, X = _explicit_jkf_step(params, w, mean, cov, ys[k], "px")
        xp_m, _, X_xp = _explicit_jkf_step(params, w, mean, cov, ys[k], "xp")
        assert np.sum(X[:, 0] != mean[0]) == 2  # only the two points +-L_0 move p
        if k >= 2:  # once p and x are correlated (from step 2 on), the [x; p] factor's p row is full
            assert np.sum(X_xp[:, 0] != mean[0]) == 2 * 3
        carry, out = step(carry, jnp.asarray(ys[k]))
        np.testing.assert_allclose(carry.belief.mean, ref_m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(carry.belief.cov, ref_P, rtol=0, atol=1e-12)
        diff_xp = max(diff_xp, float(np.abs(xp_m - ref_m).max()))
    assert diff_xp > 1e-4  # the square root matters: the test tells the two orders apart
