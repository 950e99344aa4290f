"""A parameter that changes while the system runs: the filters that follow it (JAX reference), the known-p(t)
KF, the reference runs with p(t), and the drift study at its quick size."""

import json
import math
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import _shared
from dualest import pipeline
from dualest.data import References
from dualest.errors import ConfigError, DataError
from dualest.estimators import jax_engine as jx
from dualest.estimators.params import FilterParams, KFParams, change_scales_at, known_p_params, polytopic_operator
from dualest.estimators.spec import CHANGE_MAX_STD, CHANGE_THRESHOLD, CHANGE_WINDOW, dual_ukf, joint_ukf, known_p_kf, rrom_kf
from dualest.rom import LinearInterpWeights
from dualest.tuning import PRESETS, ParameterModel, changing, paper, recommended

W = LinearInterpWeights()
LAM = 1.0 / CHANGE_WINDOW
LIMIT = CHANGE_THRESHOLD * math.sqrt(LAM / (2 - LAM))


def _truth(params, p_series, seed):
    """Exact samples of the polytopic model with p changing: x_k = A(p_{k-1}) x_{k-1} + w, y_k = H x_k + v."""
    rng = np.random.default_rng(seed)
    Q, H, R = (np.asarray(a) for a in (params.Q, params.H, params.R))
    x = rng.multivariate_normal(np.asarray(params.m0), np.asarray(params.P0))
    ys, prev = [], p_series[0]
    ops = {}  # A(p) of each value p takes (a piecewise-constant series takes few): one JAX call per value
    for p in p_series:
        A = ops.get(float(prev))
        if A is None:
            A = ops[float(prev)] = np.asarray(polytopic_operator(params, W, prev))
        x = A @ x + rng.multivariate_normal(np.zeros(len(x)), Q)
        ys.append(H @ x + rng.multivariate_normal(np.zeros(H.shape[0]), R))
        prev = p
    return np.array(ys)


def _params(changes: bool):
    p = _shared.adaptive_params(3, r=3, m=2, centers=(1.0, 2.0, 3.0), radius=0.95, q=0.01, rv=0.01, p_var0=1 / 3,
                                q_p=1e-8)
    return p._replace(p_changes=jnp.asarray(float(changes)))


_FILTERS = {}  # kind -> the jitted batch filter, compiled once per kind and shape (params are an argument)


def _run(kind, params, ys):
    if kind not in _FILTERS:
        spec = joint_ukf(W) if kind == "jkf" else dual_ukf(W)
        est = {"jkf": jx.Estimator("jkf", jx.jkf_init, lambda pr, c, y: jx.jkf_step(pr, c, y, weights=W,
                                                                                     scheme=spec.sigma_points)),
               "mkf": jx.Estimator("mkf", jx.mkf_init, lambda pr, c, y: jx.mkf_step(pr, c, y, weights=W,
                                                                                    scheme=spec.sigma_points))}[kind]
        _FILTERS[kind] = jax.jit(jax.vmap(est.filter, in_axes=(None, 0)))
    return jax.tree_util.tree_map(np.asarray, _FILTERS[kind](params, jnp.asarray(ys)))


def test_inflation_closed_form():
    params = _params(True)
    var = jnp.asarray(1e-4)
    inflation = lambda drift, v=var, scale=1.0, pr=params: float(jx.change_inflation(pr, jnp.asarray(drift), v, scale))
    assert inflation(0.5 * LIMIT) == 1.0  # below the threshold
    assert inflation(-2.0 * LIMIT) == pytest.approx(4.0)
    # the threshold scaled by the null's spread at the estimate (AdaptiveParams.change_scale)
    assert inflation(-2.0 * LIMIT, scale=2.0) == 1.0 and inflation(-4.0 * LIMIT, scale=2.0) == pytest.approx(4.0)
    # never beyond CHANGE_MAX_STD of the prior's standard deviation
    cap = CHANGE_MAX_STD**2 * float(params.p_var0) / 1e-4
    assert inflation(1e3 * LIMIT) == pytest.approx(cap)
    assert inflation(1e3 * LIMIT, jnp.asarray(1.0)) == 1.0  # already wider
    assert inflation(10 * LIMIT, pr=_params(False)) == 1.0
    # the running mean: lambda z, unchanged without sensors
    d = jx.change_drift(jnp.asarray(0.0), 1.0, 0.5, 1.3, 0.41, 2)
    assert float(d) == pytest.approx(LAM * 0.3 / 0.3)
    assert float(jx.change_drift(jnp.asarray(0.2), 1.0, 0.5, 1.3, 0.41, 0)) == 0.2
    # an update that says nothing about p (its variance drop below round-off) counts as z = 0
    assert float(jx.change_drift(jnp.asarray(0.2), 1.0, 0.5, 1.3, 0.5 * (1 - 1e-15), 2)) == pytest.approx(0.2 * (1 - LAM))


@pytest.mark.parametrize("kind", ["jkf", "mkf"])
def test_when_the_test_fires_the_states_covariance_is_inflated_by_the_square_root_of_ps_factor(kind):
    """Closed form: a step whose test fires with factor alpha on p's variance equals the step of the constant-p
    filter from a carry whose covariance was scaled by hand: p's variance by alpha, the state's by sqrt(alpha)
    (the jKF's cross terms by alpha^(3/4), the correlations kept)."""
    on, off = _params(True), _params(False)
    sp = (joint_ukf(W) if kind == "jkf" else dual_ukf(W)).sigma_points
    rng = np.random.default_rng(3)
    y = jnp.asarray(rng.normal(size=2))
    r = 3
    Lx = rng.normal(size=(r + 1, r + 1)) * 0.1
    cov = Lx @ Lx.T + 0.05 * np.eye(r + 1)
    cov[0, :] *= 0.1
    cov[:, 0] *= 0.1  # p's variance well inside the cap
    mean = np.concatenate([[2.2], rng.normal(size=r)])
    var = cov[0, 0]
    drift = jnp.asarray(-3.0 * LIMIT)
    alpha = float(jx.change_inflation(on, drift, var, float(change_scales_at(on, W, 2.2)[0])))
    assert 1.5 < alpha < float(CHANGE_MAX_STD**2 * on.p_var0 / var)  # fires, below the cap

    def scaled(state):  # the filter at p_changes 0, after the scaling by hand (state: the state's factor)
        if kind == "jkf":
            g = np.r_[math.sqrt(alpha), np.full(r, math.sqrt(state))]
            c = jx.JointCarry(jx.Gaussian(jnp.asarray(mean), jnp.asarray(cov * np.outer(g, g))), drift)
            return jx.jkf_step(off, c, y, weights=W, scheme=sp)[0].belief
        c = jx.DualCarry(jx.Gaussian(jnp.asarray(mean[1:]), jnp.asarray(state * cov[1:, 1:])),
                         jx.Gaussian(jnp.asarray(mean[:1]), jnp.asarray([[alpha * var]])), jnp.zeros(r), drift)
        new = jx.mkf_step(off, c, y, weights=W, scheme=sp)[0]
        return jx.Gaussian(jnp.concatenate([new.param.mean, new.state.mean]), new.state.cov)

    if kind == "jkf":
        got = jx.jkf_step(on, jx.JointCarry(jx.Gaussian(jnp.asarray(mean), jnp.asarray(cov)), drift), y, weights=W,
                          scheme=sp)[0].belief
    else:
        c = jx.DualCarry(jx.Gaussian(jnp.asarray(mean[1:]), jnp.asarray(cov[1:, 1:])),
                         jx.Gaussian(jnp.asarray(mean[:1]), jnp.asarray([[var]])), jnp.zeros(r), drift)
        new = jx.mkf_step(on, c, y, weights=W, scheme=sp)[0]
        got = jx.Gaussian(jnp.concatenate([new.param.mean, new.state.mean]), new.state.cov)
    want = scaled(math.sqrt(alpha))
    np.testing.assert_allclose(got.mean, want.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.cov, want.cov, rtol=0, atol=1e-12)
    # the state's inflation matters: with p's alone the step differs
    assert np.abs(np.asarray(scaled(1.0).cov) - np.asarray(got.cov)).max() > 1e-6


@pytest.mark.parametrize("kind", ["jkf", "mkf"])
def test_a_jump_is_followed_only_when_p_may_change(kind):
    T, jump = 1200, 300
    p_series = np.where(np.arange(T) < jump, 1.3, 2.7)
    ys = np.stack([_truth(_params(False), p_series, s) for s in range(4)])
    on, off = _run(kind, _params(True), ys), _run(kind, _params(False), ys)
    err_on, err_off = np.abs(on.p - p_series), np.abs(off.p - p_series)
    assert err_on[:, -200:].max() < 0.1, err_on[:, -200:].max()
    assert err_off[:, -200:].min() > 0.3, err_off[:, -200:].min()  # the constant-p model stays behind
    # the variance was inflated after the jump (the filter's own never beyond the inflation's cap:
    # test_the_reported_interval_widens_while_the_mean_lags), not before it
    assert np.all(on.p_var[:, jump:jump + 200].max(axis=1) > 5 * on.p_var[:, jump - 1])
    # before the jump it is never worse (the constant-p mKF can even settle on a wrong p during its first
    # convergence, which the inflation undoes)
    assert np.all(err_on[:, 200:jump].mean(axis=1) <= err_off[:, 200:jump].mean(axis=1) + 0.02)


def _run_with_carry(kind, params, y):
    """One sequence through the JAX step, with the filter's own variance of p and its running mean after each step."""
    spec = joint_ukf(W) if kind == "jkf" else dual_ukf(W)
    init, step = (jx.jkf_init, jx.jkf_step) if kind == "jkf" else (jx.mkf_init, jx.mkf_step)

    def body(carry, yk):
        carry, est = step(params, carry, yk, weights=W, scheme=spec.sigma_points)
        own = carry.belief.cov[0, 0] if kind == "jkf" else carry.param.cov[0, 0]
        return carry, (est, own, carry.drift)

    _, (est, own, drift) = jax.jit(lambda ys: jax.lax.scan(body, init(params), ys))(jnp.asarray(y))
    return jax.tree_util.tree_map(np.asarray, est), np.asarray(own), np.asarray(drift)


@pytest.mark.parametrize("kind", ["jkf", "mkf"])
def test_the_reported_interval_widens_while_the_mean_lags(kind):
    """The variance of p a filter reports is its own times max(1, (zbar / sigma)^2) (zbar: its running mean of the
    normalised corrections, sigma that mean's spread on a constant p; the change scale here is 1), never beyond
    the larger of its own and the prior's; the filter's own variance stays within the inflation's cap.  After a
    jump the widened interval covers the truth more often than the filter's own, and on a constant-p model the
    reported variance is the filter's."""
    T, jump = 900, 300
    p_series = np.where(np.arange(T) < jump, 1.3, 2.7)
    y = _truth(_params(False), p_series, 3)
    v0 = float(_params(True).p_var0)
    est, own, drift = _run_with_carry(kind, _params(True), y)
    sigma = math.sqrt(LAM / (2 - LAM))
    expected = np.minimum(own * np.maximum((drift / sigma) ** 2, 1.0), np.maximum(own, v0))
    np.testing.assert_allclose(est.p_var, expected, rtol=1e-12)
    assert own[jump:].max() <= CHANGE_MAX_STD**2 * v0 * 1.5
    assert (est.p_var[jump:jump + 200] > 2 * own[jump:jump + 200]).mean() > 0.2  # widened while the mean lags
    err = np.abs(est.p - p_series)[jump:jump + 300]
    cover = [np.mean(err <= 1.96 * np.sqrt(v)) for v in (est.p_var[jump:jump + 300], own[jump:jump + 300])]
    assert cover[0] > cover[1] + 0.03, cover
    const, own0, _ = _run_with_carry(kind, _params(False), y)
    np.testing.assert_array_equal(const.p_var, own0)


@pytest.mark.parametrize("kind", ["jkf", "mkf"])
def test_the_reported_variance_is_the_posteriors_calibrated_on_a_constant_p(kind):
    """With a calibration of p's variance at the nodes (AdaptiveParams.p_var_scale, measured on the training runs by
    selection.change_null), the variance reported is the filter's own times max(c(p), (zbar / sigma)^2): c blended
    geometrically between the nodes at the step's prior mean of p.  The filter itself is unchanged: the same p-hat,
    the same own variance, bit for bit."""
    T, jump = 600, 300
    p_series = np.where(np.arange(T) < jump, 1.3, 2.7)
    y = _truth(_params(False), p_series, 4)
    c = np.array([4.0, 0.25, 1.0])
    est, own, drift = _run_with_carry(kind, _params(True)._replace(p_var_scale=jnp.asarray(c)), y)
    ref, own_ref, _ = _run_with_carry(kind, _params(True), y)
    np.testing.assert_array_equal(est.p, ref.p)
    np.testing.assert_array_equal(own, own_ref)
    prior = np.r_[float(_params(True).p0), est.p[:-1]]
    cal = np.exp(np.interp(prior, [1.0, 2.0, 3.0], np.log(c)))
    sigma = math.sqrt(LAM / (2 - LAM))
    v0 = float(_params(True).p_var0)
    expected = np.minimum(own * np.maximum((drift / sigma) ** 2, cal), np.maximum(own, v0))
    np.testing.assert_allclose(est.p_var, expected, rtol=1e-12)
    quiet = slice(100, jump)  # p near 1.3 (c ~ 2-3): wider than the uncalibrated interval wherever the floor is set
    assert np.mean(est.p_var[quiet] > 1.3 * ref.p_var[quiet]) > 0.2
    # on a constant-p model the calibration does not enter: the reported variance is the filter's
    const, own0, _ = _run_with_carry(kind, _params(False)._replace(p_var_scale=jnp.asarray(c)), y)
    np.testing.assert_array_equal(const.p_var, own0)


def test_the_change_tests_null_and_ps_calibration_are_measured_on_the_training_runs():
    """selection.change_null: both constant-p filters of the recipe on the training runs' simulated readings, over
    the second half of each run, pooled by node whatever the runs' order: the change statistic's rms over its
    nominal spread (at least 1) and the larger of the two filters' mean (p_hat - p)^2 / P."""
    from types import SimpleNamespace

    from dualest.data import TrajectorySet
    from dualest.estimators import engine as eng
    from dualest.estimators.spec import CHANGE_SIGMA
    from dualest.selection import change_null
    from dualest.sensors import PointSensors, noisy_measurements

    std, T = 0.1, 400
    sensors = PointSensors((0, 2), 3)
    params = _params(False)._replace(H=jnp.asarray(np.eye(3)[[0, 2]]), R=jnp.asarray(std**2 * np.eye(2)))
    order = np.array([2.0, 1.0, 3.0, 1.0, 3.0, 2.0])  # two runs per node, not in the nodes' order
    rng = np.random.default_rng(0)
    snaps = []
    for p in order:
        A, x, xs = np.asarray(polytopic_operator(params, W, p)), np.asarray(params.m0), []
        for _ in range(T):
            x = A @ x + rng.multivariate_normal(np.zeros(3), np.asarray(params.Q))
            xs.append(x)
        snaps.append(xs)
    train = TrajectorySet(np.array(snaps), order, 0.1, {}, {})
    models, tuning = SimpleNamespace(polytopic=SimpleNamespace(weights=W)), changing().tuning
    ys = noisy_measurements(train.snapshots, sensors, std, np.random.SeedSequence([5, 8191]))
    scale, cal = change_null(models, train, sensors, FilterParams(None, params), std, tuning, seed=5)
    want = []
    for spec in tuning.estimators(W, known_p=False):
        if spec.kind not in ("jkf", "mkf"):
            continue
        e = eng.run(spec, params, ys)
        p, v = np.asarray(e.p), np.asarray(e.p_var)
        nees = np.mean((p[:, T // 2:] - order[:, None]) ** 2 / v[:, T // 2:], axis=1)
        want.append([nees[order == c].mean() for c in (1.0, 2.0, 3.0)])
        if spec.kind == "jkf":
            zbar = np.asarray(jax.vmap(jx.change_statistic, in_axes=(0, 0, 0, None, None, None))(
                e.p, e.p_var, e.n_reported, params.p0, params.p_var0, params.q_p))
            ms = np.mean(zbar[:, T // 2:] ** 2, axis=1)
            spread = [np.sqrt(ms[order == c].mean()) / CHANGE_SIGMA for c in (1.0, 2.0, 3.0)]
    np.testing.assert_allclose(cal, np.max(want, axis=0), rtol=1e-10)
    np.testing.assert_allclose(scale, np.maximum(spread, 1.0), rtol=1e-10)
    assert len(want) == 2 and not np.allclose(want[0], want[1])  # both filters ran, and they differ


def test_on_a_constant_p_the_filter_is_the_constant_p_filter():
    p_series = np.full(900, 2.2)
    ys = np.stack([_truth(_params(False), p_series, 10 + s) for s in range(4)])
    on, off = _run("jkf", _params(True), ys), _run("jkf", _params(False), ys)
    # the normalised corrections are N(0, 1) while the model holds: their running mean stays inside the
    # threshold almost always, so the estimates are those of the constant-p filter
    same = np.isclose(on.p, off.p, rtol=0, atol=1e-12)
    assert same[:, 300:].mean() > 0.9
    assert np.abs(on.p[:, -1] - 2.2).max() < 1.05 * np.abs(off.p[:, -1] - 2.2).max() + 0.01


def test_known_p_series_filter_is_the_known_p_kf_when_p_is_constant_and_follows_a_change():
    params = _params(False)
    ys = np.stack([_truth(params, np.full(200, 1.6), s) for s in range(3)])
    fp = FilterParams(KFParams(*(getattr(known_p_params(params, W, 1.6), f)[0] for f in KFParams._fields)), params)
    spec = known_p_kf(W)
    ref = pipeline.run(fp, ys, [spec], p_true=np.full(3, 1.6), engine="jax")["known-p-kf"]
    for p_true in (np.full((3, 200), 1.6),):
        got = pipeline.run(fp, ys, [spec], p_true=p_true, engine="numba")["known-p-kf"]
        np.testing.assert_allclose(got.x, ref.x, rtol=1e-10, atol=1e-12)
    # a series: the KF with A(p_{k-1}) into step k, checked against an explicit loop
    series = np.where(np.arange(200) < 80, 1.2, 2.9)[None].repeat(3, 0)
    got = pipeline.run(fp, ys, [spec], p_true=series, engine="numba")["known-p-kf"]
    np.testing.assert_array_equal(got.p, series)
    carry = jx.kf_init(KFParams(None, params.Q, params.H, params.R, params.m0, params.P0, None))
    ops = {v: polytopic_operator(params, W, v) for v in np.unique(series[0])}  # A(p) of each value the series takes
    for k in range(200):
        A = ops[series[0, max(k - 1, 0)]]
        carry, out = jx.kf_step(KFParams(A, params.Q, params.H, params.R, params.m0, params.P0, series[0, k]), carry,
                                jnp.asarray(ys[0, k]))
    np.testing.assert_allclose(got.x[0, -1], np.asarray(out.x), rtol=1e-9, atol=1e-12)
    with pytest.raises(DataError, match="one per step"):
        pipeline.run(fp, ys, [spec], p_true=np.ones((3, 7)))
    with pytest.raises(DataError, match="finite"):
        pipeline.run(fp, ys, [spec], p_true=np.where(series > 2, np.nan, series))
    with pytest.warns(UserWarning, match=r"true p \(t\) \(sequences \[0, 1, 2\]\) outside the training range"):
        pipeline.run(fp, ys, [spec], p_true=series + 0.5)


def test_references_carry_the_true_p_of_every_step():
    Z = np.zeros((2, 10, 3))
    series = np.arange(20, dtype=float).reshape(2, 10)
    refs = References(Z, series[:, 0], np.array([0, 1, 1]), np.array([0, 2, 5]), np.array([0, 0, 1]), 4,
                      traj_param_series=series)
    np.testing.assert_array_equal(refs.p_series, [series[0, :4], series[1, 2:6], series[1, 5:9]])
    plain = References(Z, np.array([3.0, 4.0]), np.array([1, 0]), np.array([0, 0]), np.array([0, 0]), 4)
    np.testing.assert_array_equal(plain.p_series, [[4.0] * 4, [3.0] * 4])
    with pytest.raises(DataError, match="traj_param_series"):
        References(Z, series[:, 0], np.array([0]), np.array([0]), np.array([0]), 4, traj_param_series=series[:, :5])


def test_the_parameter_model_option_and_the_presets():
    assert changing().tuning.parameter.changes
    assert not recommended().tuning.parameter.changes and not paper().tuning.parameter.changes
    assert changing() == type(changing())(recommended().rom, changing().tuning) and PRESETS["changing"] is changing
    with pytest.raises(ConfigError, match="changes must be True or False"):
        ParameterModel(changes="yes")


def test_the_settle_windows_cover_the_start_and_each_change():
    """The drift metrics skip [c, c + settle] after the start and after each change: at t = 0 every filter is at
    its prior, so a ratio to rROM-KF's judged there would say nothing about the filter."""
    from dualest.study.drift import settled_mask

    t = 0.5 * np.arange(41)  # 0 .. 20
    quiet = settled_mask(t, (8.0,), 2.0)
    assert not quiet[t <= 2.0].any() and not quiet[(t >= 8.0) & (t <= 10.0)].any()
    np.testing.assert_array_equal(t[quiet], np.r_[2.5:8.0:0.5, 10.5:20.5:0.5])
    assert settled_mask(t, (), 2.0).sum() == 36


def test_burgers_drift_quick_end_to_end(tmp_path, burgers_dense_quick_cache):
    """The quick drift study, on the session's dense quick Burgers data cache (conftest.py: its model's training
    runs are those of ``burgers-dense --quick``, test_cli.py)."""
    import xarray as xr

    from dualest.experiments.drift import BurgersDriftStudy, run
    from dualest.study.drift import drift_figures

    cache = burgers_dense_quick_cache
    res = run(BurgersDriftStudy.quick(), tmp_path / "out", cache_dir=cache, log=lambda s: None, figures=False)
    for f in ("results.json", "series.nc", "summary.md"):
        assert (tmp_path / "out" / f).exists(), f
    # the figures (one scenario's here: each takes about 1.5 s)
    xr.load_dataset(tmp_path / "out" / "series.nc").isel(scenario=[0]).to_netcdf(tmp_path / "one.nc", engine="h5netcdf")
    drift_figures(tmp_path / "one.nc", tmp_path / "figures")
    assert (tmp_path / "figures" / "drift_jump-up.png").exists()
    rows = {(r["scenario"], r["estimator"]): r for r in res["rows"]}
    # the filters that may follow a change beat the constant-p model of p after a jump, and leave a constant p alone
    for name in ("jkf", "mkf"):
        # the mKF re-acquires the jump down more slowly: its p-hat overshoots the jump (at full size to p = 0 in every
        # run) and climbs back from where the change test's null measured on the training runs is widest (docs/design.md)
        factor = 0.5 if name == "jkf" else 1.0
        assert rows[("jump-down", name)]["p_abs_error_mean"] < factor * rows[("jump-down", name + "-constant-p")]["p_abs_error_mean"]
        assert rows[("ramp", name)]["ramp_lag"] < 0.5 * rows[("ramp", name + "-constant-p")]["ramp_lag"]
        assert rows[("constant", name)]["rel_mse_mean"] <= 1.01 * rows[("constant", name + "-constant-p")]["rel_mse_mean"]
    # at p = 0.1, where the model's own error in p exceeds the filter's uncertainty, the calibrated null keeps the
    # jKF from firing: it is the constant-p filter (with the nominal null, 30x its mean error)
    low = rows[("constant-low", "jkf")]["p_abs_error_mean"]
    assert low < 1.5 * rows[("constant-low", "jkf-constant-p")]["p_abs_error_mean"], low
    # the known-p(t) KF is the floor of the adaptive filters after the jump
    assert rows[("jump-up", "known-p-kf")]["rel_mse_last_third"] < rows[("jump-up", "rrom-kf")]["rel_mse_last_third"]
    assert {c["scenario"] for c in res["claims"]} == {"jump-up", "jump-down", "ramp", "sinusoid", "constant",
                                                      "constant-low"}
    # cached: the scenario runs are read back, not simulated again
    from dualest.experiments import drift
    from dualest.systems import burgers

    study = BurgersDriftStudy.quick()
    sched = study.scenarios()[0][1]
    (first,) = drift.scenario_runs(study, [sched], cache)
    np.testing.assert_array_equal(first.param_series[:, -1], [0.7, 0.7])
    monkey = pytest.MonkeyPatch()
    monkey.setattr(burgers, "simulate_batch", lambda *a, **k: pytest.fail("simulated again"))
    try:
        (again,) = drift.scenario_runs(study, [sched], cache)
    finally:
        monkey.undo()
    np.testing.assert_array_equal(again.snapshots, first.snapshots)


def test_cylinder_drift_trains_on_the_transients_beside_windows_of_the_limit_cycles():
    """``with_transients``: the limit-cycle runs cut into windows of ``transient_time`` (the remainder dropped), each
    transient's first ``transient_time`` snapshots beside them at its constant Re; bad pairs are refused."""
    from dualest.data import TrajectorySet
    from dualest.experiments.cylinder import CylinderStudy
    from dualest.experiments.drift import CylinderDriftStudy, with_transients

    study = CylinderDriftStudy.quick()  # transients (100 -> 80,), 10 time units = 40 snapshots of 0.25
    rng = np.random.default_rng(0)
    train = TrajectorySet(rng.normal(size=(3, 81, 6)), [60.0, 80.0, 100.0], 0.25, {"cell_centres": np.zeros((3, 2))})

    class Run:  # what with_transients reads of a ScheduledRun
        Z = rng.normal(size=(1, 41, 6))

        def trajectory_set(self):
            return TrajectorySet(self.Z, [80.0], 0.25, {"cell_centres": np.zeros((3, 2))}, param_series=np.full((1, 41), 80.0))

    aug = with_transients(study, train, [Run()])
    assert aug.n_time == 40 and aug.param_series is None
    np.testing.assert_array_equal(aug.params, [60, 80, 100, 60, 80, 100, 80])
    np.testing.assert_array_equal(aug.snapshots[:3], train.snapshots[:, :40])
    np.testing.assert_array_equal(aug.snapshots[3:6], train.snapshots[:, 40:80])
    np.testing.assert_array_equal(aug.snapshots[6], Run.Z[0, :40])
    assert aug.provenance["transients"] == [[100.0, 80.0]]
    assert with_transients(replace(study, transients=()), train, []) is train
    for bad in (((60.0, 60.0),), ((60.0, 70.0),)):  # the same Re; 70 is not a training Re of the quick study
        with pytest.raises(ConfigError, match="two different training Re"):
            replace(study, transients=bad)
    with pytest.raises(ConfigError, match="transient_time"):
        replace(study, transient_time=10.1)
    with pytest.raises(ConfigError, match="transient_time"):
        CylinderDriftStudy(base=CylinderStudy.quick(), transients=((100.0, 80.0),), transient_time=1000.0)


def test_cylinder_drift_quick_end_to_end(tmp_path, cylinder_quick_cache):
    import os

    from dualest.experiments.drift import CylinderDriftStudy, run_cylinder
    from dualest.systems import cylinder as cyl

    if not cyl.openfoam_available():
        if os.environ.get("CI"):
            pytest.fail("CI is set but OpenFOAM is missing: " + cyl.install_hint())
        pytest.skip("OpenFOAM is not installed: " + cyl.install_hint())
    study = CylinderDriftStudy.quick()
    res = run_cylinder(study, tmp_path / "out", cache_dir=cylinder_quick_cache, log=lambda s: None, figures=False)
    (sc,) = res["scenarios"]
    assert list(sc["changes"]) == [10.0, 20.0]
    assert json.loads((tmp_path / "out" / "results.json").read_text())["config"]["transients"] == [[100.0, 80.0]]
    assert "trained also on runs of 10 time units" in (tmp_path / "out" / "summary.md").read_text()
    rows = {r["estimator"]: r for r in res["rows"]}
    assert set(rows) >= {"rrom-kf", "jkf", "mkf", "known-p-kf", "jkf-constant-p", "mkf-constant-p"}
    assert len(rows["jkf"]["reacquisition"]) == 2
    assert all(np.isfinite(r["rel_mse_mean"]) for r in rows.values())
    # the truth of the run: Re 60, 80 from t = 10, 60 again from t = 20 (snapshots every 0.25)
    import xarray as xr

    p_true = xr.load_dataset(tmp_path / "out" / "series.nc")["p_true"].values[0]
    t = 0.25 * np.arange(p_true.size)
    np.testing.assert_array_equal(p_true, np.where((t >= 10) & (t < 20), 80.0, 60.0))


def test_the_scenario_of_a_users_series_names_its_changes():
    """`evaluate` labels each run by what its true p does: constant, jumps (each at the step that differs from the one
    before), or a p that moves (a change at the start of each stretch of moving steps)."""
    from dualest.study.drift import Scenario, scenario_of

    assert scenario_of("a", np.full(10, 0.3), 0.5) == Scenario("a", "constant")
    assert scenario_of("b", np.r_[np.full(4, 0.3), np.full(3, 0.7), np.full(3, 0.3)], 0.5) == Scenario("b", "jump", (2.0, 3.5))
    ramp = np.r_[np.full(4, 0.3), 0.3 + 0.1 * np.arange(1, 4), np.full(3, 0.6)]
    assert scenario_of("c", ramp, 0.5) == Scenario("c", "varying", (2.0,))
    assert scenario_of("d", np.sin(np.arange(10.0)), 1.0) == Scenario("d", "varying", (1.0,))
    assert scenario_of("e", np.r_[0.3, 0.7, 0.7, 0.8, 0.9, 0.9], 1.0) == Scenario("e", "varying", (1.0, 3.0))
