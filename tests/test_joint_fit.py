"""Joint polytopic fit (A(p) polynomial in p, ridge by leave-one-parameter-out) and the mKF's
recurrent parameter sensitivity: oracles are data from a known linear-in-p system and finite
differences of the state filter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import estimators as est
from dualest import pipeline, selection
from dualest.choice import LeaveOneOut
from dualest.tuning import RomChoice, StatePrior, Tuning
from dualest.data import TrajectorySet
from dualest.errors import ConfigError, DataError
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import (
    RIDGE_GRID,
    LinearInterpWeights,
    fit_models,
    fit_joint_operators,
    fit_polytopic_rom,
    fit_robust_rom,
    leave_one_out_residual_cov,
)

PARAMS = np.array([1.0, 2.0, 3.0, 4.0, 5.0])


def _rotation_blocks(thetas, radius=1.0):
    r = 2 * len(thetas)
    A = np.zeros((r, r))
    for j, th in enumerate(thetas):
        c, s = np.cos(th), np.sin(th)
        A[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = radius * np.array([[c, -s], [s, c]])
    return A


def _linear_in_p_system(rng, r=6, h=lambda p: p):
    """A(p) = B0 + c(p) B1 with c(p) = (2 h(p) - h(p_1) - h(p_q)) / (h(p_q) - h(p_1)), mixed by a random
    orthogonal map (``h`` the identity: linear in p; ``np.log``: linear in log p, ...)."""
    M, _ = np.linalg.qr(rng.standard_normal((r, r)))
    B0 = M @ _rotation_blocks([0.2, 0.45, 0.8], 0.995) @ M.T
    B1 = 0.01 * M @ rng.standard_normal((r, r)) @ M.T
    lo, hi = h(PARAMS[0]), h(PARAMS[-1])
    c = lambda p: (2 * h(p) - lo - hi) / (hi - lo)
    return (lambda p: B0 + c(p) * B1), B0, B1


def _trajectories(rng, A_of_p, n=40, T=120, r=6):
    basis, _ = np.linalg.qr(rng.standard_normal((n, r)))
    Z = []
    for p in PARAMS:
        x = rng.standard_normal(r)
        xs = [x]
        for _ in range(T - 1):
            xs.append(A_of_p(p) @ xs[-1])
        Z.append(np.array(xs) @ basis.T)
    return np.array(Z), basis


COORDINATES = {1.0: lambda p: p, 0.0: np.log, -1.0: lambda p: 1.0 / p, 0.5: np.sqrt}


@pytest.mark.parametrize("power", list(COORDINATES), ids=["p", "log p", "1/p", "sqrt p"])
def test_joint_fit_recovers_a_linear_in_p_system_and_interpolates_it_exactly(power):
    """A system affine in the coordinate h(p) (p, log p, 1/p, sqrt p) is recovered exactly by the joint fit in
    that coordinate, and the hat weights in the same coordinate give A(p) between the nodes."""
    rng = np.random.default_rng(0)
    A_of_p, _, _ = _linear_in_p_system(rng, h=COORDINATES[power])
    Z, basis = _trajectories(rng, A_of_p)
    rom = fit_polytopic_rom(Z, PARAMS, 6, weights=LinearInterpWeights(power), local_fit="joint", degree=1, ridge=0.0)
    U = rom.U
    to_reduced = lambda A: U.T @ basis @ A @ basis.T @ U  # the true operator in the POD coordinates
    for i, p in enumerate(PARAMS):
        np.testing.assert_allclose(rom.operators[i], to_reduced(A_of_p(p)), atol=1e-8)
    # between the nodes, piecewise-linear weights of a degree-1 fit give A(p) itself
    for p in (1.3, 2.5, 4.9):
        np.testing.assert_allclose(np.asarray(rom.operator(p)), to_reduced(A_of_p(p)), atol=1e-8)
    assert rom.fit_info == {"local_fit": "joint", "degree": 1, "ridge": 0.0, "power": power}
    # ... and the model fitted without an interior parameter still predicts it exactly
    np.testing.assert_allclose(leave_one_out_residual_cov(rom, Z), 0.0, atol=1e-12)
    if power != 1.0:  # the coordinate matters: the fit linear in p misses A(p) between the nodes
        lin = fit_polytopic_rom(Z, PARAMS, 6, weights=LinearInterpWeights(), local_fit="joint", degree=1, ridge=0.0)
        assert np.max(np.abs(np.asarray(lin.operator(2.5)) - to_reduced(A_of_p(2.5)))) > 1e-4
        assert np.max(np.abs(leave_one_out_residual_cov(lin, Z))) > 1e-10


def test_degree_zero_is_the_robust_rom_on_every_node():
    rng = np.random.default_rng(1)
    A_of_p, _, _ = _linear_in_p_system(rng)
    Z, _ = _trajectories(rng, A_of_p)
    robust = fit_robust_rom(Z, 6)
    rom = fit_polytopic_rom(Z, PARAMS, 6, basis=robust.U, local_fit="joint", degree=0)
    for A in rom.operators:
        np.testing.assert_allclose(A, robust.A, atol=1e-10)


def test_ridge_by_leave_one_out_picks_the_best_grid_value():
    rng = np.random.default_rng(2)
    A_of_p, _, _ = _linear_in_p_system(rng)
    Z, _ = _trajectories(rng, A_of_p)
    xs = [z @ fit_robust_rom(Z, 6).U for z in Z]
    # noisy data: the unregularised fit over-fits, a large ridge under-fits
    xs = [x + 1e-3 * rng.standard_normal(x.shape) for x in xs]
    ops, info = fit_joint_operators(xs, PARAMS, degree=2, ridge=LeaveOneOut())
    scores = info["loo_one_step_error"]
    assert set(scores) == {float(v) for v in RIDGE_GRID}
    assert info["ridge"] == min(scores, key=scores.get)
    # the score really is the held-out one-step error: recompute it for the chosen ridge
    i = 2
    keep = [j for j in range(5) if j != i]
    A_i, _ = fit_joint_operators([xs[j] for j in keep], PARAMS[keep], 2, info["ridge"], at=[PARAMS[i]])
    x = xs[i]
    e_i = np.sum((x[1:] - x[:-1] @ A_i[0].T) ** 2) / np.sum(x[1:] ** 2)
    errs = []
    for j in range(1, 4):
        kj = [k for k in range(5) if k != j]
        A_j, _ = fit_joint_operators([xs[k] for k in kj], PARAMS[kj], 2, info["ridge"], at=[PARAMS[j]])
        errs.append(np.sum((xs[j][1:] - xs[j][:-1] @ A_j[0].T) ** 2) / np.sum(xs[j][1:] ** 2))
    assert abs(np.mean(errs) - scores[info["ridge"]]) < 1e-12 * max(1.0, scores[info["ridge"]])
    assert e_i == errs[1]
    assert min(RIDGE_GRID) < info["ridge"] < max(RIDGE_GRID)  # an interior optimum on noisy data
    assert ops.shape == (5, 6, 6)


@pytest.mark.parametrize(
    "kwargs, exc, words",
    [
        ({"degree": 5}, ConfigError, "degree"),
        ({"degree": -1}, ConfigError, "degree"),
        ({"ridge": -1.0}, ConfigError, "ridge"),
        ({"ridge": "auto"}, ConfigError, "ridge"),
    ],
)
def test_joint_fit_rejects_bad_options(kwargs, exc, words):
    rng = np.random.default_rng(3)
    xs = [rng.standard_normal((20, 4)) for _ in PARAMS]
    with pytest.raises(exc, match=words):
        fit_joint_operators(xs, PARAMS, **kwargs)


def test_loo_ridge_needs_three_parameters_and_unknown_fit_is_named():
    rng = np.random.default_rng(4)
    with pytest.raises(DataError, match="three training parameters"):
        fit_joint_operators([rng.standard_normal((20, 4)) for _ in range(2)], [1.0, 2.0], ridge=LeaveOneOut())
    Z = rng.standard_normal((3, 20, 8))
    with pytest.raises(ConfigError, match="local_fit 'spline'"):
        fit_polytopic_rom(Z, [1.0, 2.0, 3.0], 4, local_fit="spline")


def test_fast_gram_fit_equals_the_pipeline_fit_for_the_joint_fit():
    rng = np.random.default_rng(5)
    A_of_p, _, _ = _linear_in_p_system(rng)
    Z, _ = _trajectories(rng, A_of_p, n=400, T=50)
    Z = Z + 1e-4 * rng.standard_normal(Z.shape)
    ts = TrajectorySet(Z, PARAMS, 0.1)
    ref = fit_models(ts, 6, weights=LinearInterpWeights(), local_fit="joint", method="svd")
    got = fit_models(ts, 6, weights=LinearInterpWeights(), method="gram", local_fit="joint")
    assert got.polytopic.fit_info["ridge"] == ref.polytopic.fit_info["ridge"]
    # same model up to the sign convention of the modes (identical here: both use the largest entry)
    np.testing.assert_allclose(got.polytopic.operators, ref.polytopic.operators, atol=1e-7)


# --------------------------------------------------------------------------- mKF recurrent sensitivity


def _rotating_problem(T=40, m=2, seed=0):
    rng = np.random.default_rng(seed)
    centers = jnp.array([0.0, 1.0])
    ops = jnp.stack([jnp.asarray(_rotation_blocks([0.2, 0.5])), jnp.asarray(_rotation_blocks([0.3, 0.7]))])
    H = jnp.asarray(rng.standard_normal((m, 4)))
    ys = jnp.asarray(rng.standard_normal((T, m)))
    return centers, ops, H, ys


def _params(centers, ops, H, p0, p_var0):
    r = ops.shape[1]
    return est.AdaptiveParams(
        operators=ops, centers=centers, Q=0.01 * jnp.eye(r), H=H, R=0.1 * jnp.eye(H.shape[0]),
        m0=jnp.ones(r), P0=jnp.eye(r), p0=jnp.asarray(p0), p_var0=jnp.asarray(p_var0), q_p=jnp.asarray(0.0),
    )


def test_recurrent_sensitivity_is_the_frozen_gain_derivative_of_the_state_estimate():
    """Oracle (numpy, independent): run the KF at a fixed p, record its gains K_k, and
    differentiate the mean recursion m_k = (I - K_k H) A(p) m_{k-1} + K_k y_k, gains held fixed,
    by central differences; that is the recurrent derivative by definition."""
    centers, ops, H, ys = _rotating_problem()
    w = LinearInterpWeights()
    p0 = 0.4
    # dualest: a frozen parameter filter (prior variance ~0), so p_hat stays p0
    params = _params(centers, ops, H, p0, 1e-30)
    e = est.build(est.dual_ukf(w, MerweScaledSigmaPoints(), est.MKFOptions(sensitivity="recurrent")))
    carry = e.init(params)
    sens = []
    for y in ys:
        carry, _ = e.step(params, carry, y)
        sens.append(np.asarray(carry.sensitivity))
    assert abs(float(carry.param.mean[0]) - p0) < 1e-12
    # numpy oracle
    A_of = lambda p: (1 - p) * np.asarray(ops[0]) + p * np.asarray(ops[1])
    Hn, Q, R = np.asarray(H), 0.01 * np.eye(4), 0.1 * np.eye(2)
    P, gains = np.eye(4), []
    for _ in ys:
        Pm = A_of(p0) @ P @ A_of(p0).T + Q
        K = Pm @ Hn.T @ np.linalg.inv(Hn @ Pm @ Hn.T + R)
        gains.append(K)
        P = (np.eye(4) - K @ Hn) @ Pm

    def means(p):
        m, out = np.ones(4), []
        for K, y in zip(gains, np.asarray(ys)):
            m = (np.eye(4) - K @ Hn) @ A_of(p) @ m + K @ y
            out.append(m)
        return np.array(out)

    h = 1e-6
    fd = (means(p0 + h) - means(p0 - h)) / (2 * h)
    np.testing.assert_allclose(np.array(sens), fd, rtol=1e-6, atol=1e-8)
    assert np.abs(fd[-1]).max() > 1e-2  # the derivative is not trivially zero


def test_paper_mkf_keeps_zero_sensitivity_and_bad_option_is_named():
    centers, ops, H, ys = _rotating_problem()
    params = _params(centers, ops, H, 0.5, 0.05)
    e = est.build(est.dual_ukf(LinearInterpWeights(), MerweScaledSigmaPoints()))
    carry = e.init(params)
    for y in ys[:5]:
        carry, _ = e.step(params, carry, y)
    np.testing.assert_array_equal(np.asarray(carry.sensitivity), 0.0)
    with pytest.raises(ConfigError, match="sensitivity"):
        est.MKFOptions(sensitivity="total")
    with pytest.raises(ConfigError, match="Tuning.mkf"):
        Tuning(mkf="recurrent")


def test_recurrent_mkf_finds_p_where_the_one_step_mkf_is_slower():
    """On a rotation whose frequency depends on p, sensors seeing one component: the recurrent
    parameter filter ends closer to the true p than the paper's one-step filter."""
    rng = np.random.default_rng(7)
    centers = jnp.array([0.0, 1.0])
    ops = jnp.stack([jnp.asarray(_rotation_blocks([0.2])), jnp.asarray(_rotation_blocks([0.3]))])
    H = jnp.array([[1.0, 0.0]])
    p_true, T = 0.7, 300
    A = (1 - p_true) * np.asarray(ops[0]) + p_true * np.asarray(ops[1])
    x = np.array([1.0, 0.0])
    ys = []
    for _ in range(T):
        x = A @ x
        ys.append(H @ x + 0.05 * rng.standard_normal(1))
    ys = jnp.asarray(np.array(ys))
    params = est.AdaptiveParams(
        operators=ops, centers=centers, Q=1e-6 * jnp.eye(2), H=H, R=0.05**2 * jnp.eye(1),
        m0=jnp.zeros(2), P0=jnp.eye(2), p0=jnp.asarray(0.5), p_var0=jnp.asarray(1 / 12), q_p=jnp.asarray(1e-8),
    )
    errs = {}
    for sens in ("none", "recurrent"):
        e = est.build(est.dual_ukf(LinearInterpWeights(), MerweScaledSigmaPoints(), est.MKFOptions(sensitivity=sens)))
        out = jax.jit(e.filter)(params, ys)
        errs[sens] = float(np.mean(np.abs(np.asarray(out.p[-50:]) - p_true)))
    assert errs["recurrent"] < 0.01, errs
    assert errs["recurrent"] < errs["none"], errs


def test_compiled_engine_runs_the_recurrent_mkf_and_equals_jax():
    from dualest import online

    spec = est.dual_ukf(LinearInterpWeights(), MerweScaledSigmaPoints(), est.MKFOptions(sensitivity="recurrent"))
    e = est.build(spec)
    centers, ops, H, ys = _rotating_problem()
    params = _params(centers, ops, H, 0.5, 0.05)
    batch = jax.jit(e.filter)(params, ys)
    out = jax.tree_util.tree_map(lambda a: a[0], est.run(spec, params, np.asarray(ys)[None], engine="numba"))
    for f in ("x", "x_var", "p", "p_var", "nis"):
        np.testing.assert_allclose(getattr(out, f), np.asarray(getattr(batch, f)), rtol=0, atol=1e-9, err_msg=f)
    # both online engines run it, step by step equal to the batch filter
    for engine in ("numba", "jax"):
        state = online.init(spec, params, engine=engine)
        for k, y in enumerate(ys[:5]):
            state, step_out = online.step(state, np.asarray(y))
            np.testing.assert_allclose(step_out.p, np.asarray(batch.p)[k], rtol=0, atol=1e-9)


def test_ridge_by_leave_one_out_filter_error_scores_the_known_p_kalman_filter():
    """selection.refit_by_filter: the score of a ridge is the held-out known-p KF's
    second-half error (checked against the package's JAX Kalman filter on the same readings),
    the chosen ridge is the best-scoring one, and the models are refitted with it."""
    from dualest.sensors import PointSensors

    rng = np.random.default_rng(3)
    A_of_p, _, _ = _linear_in_p_system(rng)
    Z, _ = _trajectories(rng, A_of_p)
    train = TrajectorySet(Z, PARAMS, 1.0)
    models = fit_models(train, 6, weights=LinearInterpWeights(), local_fit="joint", ridge=LeaveOneOut())
    sensors = PointSensors((1, 7, 19, 33), Z.shape[2])
    tuning = Tuning(state_prior=StatePrior("training-mean"))
    fp = pipeline.filter_params(models, train, sensors, 0.01, tuning)
    grid = (1e-8, 1e-4, 1e-1)
    choice = RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut(grid, "filter"))
    refit = selection.refit_by_filter(models, train, sensors, fp, 0.01, choice, seed=5)
    info = refit.polytopic.fit_info
    scores = info["loo_filter_error"]
    assert set(scores) == set(grid) and info["ridge"] == min(scores, key=scores.get)
    assert info["ridge_criterion"] == "loo-filter" and info["loo_one_step_ridge"] == models.polytopic.fit_info["ridge"]
    ops, _ = fit_joint_operators([z @ models.robust.U for z in Z], PARAMS, 1, info["ridge"])
    np.testing.assert_allclose(refit.polytopic.operators, ops, rtol=1e-12)
    # oracle: the score of one ridge from the package's Kalman filter (estimators.kf_filter)
    U = models.robust.U
    xs = [z @ U for z in Z]
    r = np.random.default_rng([5, 7919])
    ys = [sensors.observe(z) + 0.01 * r.standard_normal((len(z), 4)) for z in Z]
    lam, errs = 1e-4, []
    for i in range(1, 4):
        keep = [j for j in range(5) if j != i]
        A, _ = fit_joint_operators([xs[j] for j in keep], PARAMS[keep], 1, lam, at=[PARAMS[i]])
        ad = fp.adaptive
        kp = est.KFParams(jnp.asarray(A[0]), ad.Q, ad.H, ad.R, ad.m0, ad.P0, jnp.asarray(PARAMS[i]))
        x_hat = np.asarray(est.build(est.rrom_kf()).filter(kp, jnp.asarray(ys[i])).x)
        e = np.sum((xs[i] - x_hat) ** 2, -1) / np.sum(Z[i] ** 2, -1)
        errs.append(e[len(e) // 2:].mean())
    np.testing.assert_allclose(scores[lam], np.mean(errs), rtol=1e-8)
    with pytest.raises(ConfigError, match="local_fit='joint'"):
        dmd = fit_models(train, 6, local_fit="dmd")
        selection.refit_by_filter(dmd, train, sensors, fp, 0.01, choice)


def test_filter_criterion_picks_the_coordinate_the_system_is_affine_in():
    """refit_by_filter(powers=...): data from a system affine in 1/p; the leave-one-p-out filter error
    is lowest for the coordinate 1/p (power -1), the models are refitted in it (operators and weights),
    and the per-power scores are reported."""
    from dualest.sensors import PointSensors

    rng = np.random.default_rng(4)
    A_of_p, _, _ = _linear_in_p_system(rng, h=lambda p: 1.0 / p)
    Z, _ = _trajectories(rng, A_of_p)
    train = TrajectorySet(Z, PARAMS, 1.0)
    models = fit_models(train, 6, weights=LinearInterpWeights(), local_fit="joint", ridge=LeaveOneOut())
    sensors = PointSensors((1, 7, 19, 33), Z.shape[2])
    fp = pipeline.filter_params(models, train, sensors, 0.01, Tuning(state_prior=StatePrior("training-mean")))
    choice = RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut((1e-8, 1e-4), "filter"),
                       coordinate=LeaveOneOut((1.0, 0.0, -1.0), "filter"))
    refit = selection.refit_by_filter(models, train, sensors, fp, 0.01, choice, seed=5)
    info = refit.polytopic.fit_info
    by_power = info["loo_filter_error_by_power"]
    assert set(by_power) == {"1", "0", "-1"} and info["power_criterion"] == "loo-filter"
    assert refit.polytopic.power == -1.0 and info["power"] == -1.0 and isinstance(refit.polytopic.weights, LinearInterpWeights)
    assert by_power["-1"] < by_power["0"] < by_power["1"]  # log p is nearer 1/p than p is
    ops, _ = fit_joint_operators([z @ models.robust.U for z in Z], PARAMS, 1, info["ridge"], power=-1.0)
    np.testing.assert_allclose(refit.polytopic.operators, ops, rtol=1e-12)
    # coordinates undefined on the training parameters (log p of p <= 0) are not candidates
    shifted = TrajectorySet(Z, PARAMS - 3.0, 1.0)
    m2 = fit_models(shifted, 6, weights=LinearInterpWeights(), local_fit="joint", ridge=LeaveOneOut())
    only_p = selection.refit_by_filter(m2, shifted, sensors, fp, 0.01, choice, seed=5)
    assert only_p.polytopic.power == 1.0 and "loo_filter_error_by_power" not in only_p.polytopic.fit_info
    with pytest.raises(ConfigError, match="no candidate parameter coordinate"):
        log_only = RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut((1e-8,), "filter"),
                             coordinate=LeaveOneOut((0.0,), "filter"))
        selection.refit_by_filter(m2, shifted, sensors, fp, 0.01, log_only)


@pytest.mark.parametrize("size", [0.0, 1e-13], ids=["exactly singular", "singular to working precision"])
def test_a_singular_joint_fit_is_reported_once_not_warned_per_solve(size):
    """A reduced coordinate that never moves makes the normal equations singular: scipy warns on every solve (a
    ridge search makes hundreds); the fit raises none of them and reports the final fit's conditioning instead
    (``model.fit`` turns it into one SelectionWarning).  A well-posed fit has no such entry, and its operators are
    those of the plain solve."""
    import warnings

    import scipy.linalg

    rng = np.random.default_rng(3)
    A_of_p, _, _ = _linear_in_p_system(rng)
    good = []
    for p in PARAMS:
        x, xs = rng.standard_normal(6), []
        for _ in range(60):
            xs.append(x)
            x = A_of_p(p) @ x
        good.append(np.array(xs))
    dead = [np.concatenate([x, size * rng.standard_normal((len(x), 1))], axis=1) for x in good]  # a 7th, ~0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, info = fit_joint_operators(dead, PARAMS, 1, LeaveOneOut())
        ops, ok = fit_joint_operators(good, PARAMS, 1, 1e-6)
    assert not [w for w in caught if issubclass(w.category, scipy.linalg.LinAlgWarning)]
    assert info["ill_conditioned"] is True
    assert "ill_conditioned" not in ok
    np.testing.assert_allclose(ops[2], A_of_p(PARAMS[2]), atol=1e-5)
