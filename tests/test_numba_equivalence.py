"""The compiled estimators (dualest.fast) equal the JAX reference (dualest.estimators).

Oracle: the JAX estimators, on the Burgers quick ROM and on random well-posed
problems, including NaN-masked sensors and fully missing steps.  Means,
variances, p, NIS and the final covariances must agree to ~1e-9.
"""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import fast, pipeline
from dualest.errors import ConfigError, DataError
from dualest.experiments.burgers import BurgersStudy, generate
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, SoftmaxWeights
from dualest.sensors import equally_spaced

TOL = 1e-9


def assert_close(a, b, tol=TOL, what=""):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{what}: NaN pattern")
    a, b = np.nan_to_num(a), np.nan_to_num(b)  # the rROM's p is NaN by design
    scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
    err = float(np.max(np.abs(a - b))) if a.size else 0.0
    assert err <= tol * scale, f"{what}: max |fast - jax| = {err:.3e} (scale {scale:.3e})"


def jax_run(e, params, ys):
    """Reference: the JAX estimator's scan, returning (final carry, estimates)."""
    return jax.jit(lambda p, ys: jax.lax.scan(lambda c, y: e.step(p, c, y), e.init(p), ys))(params, jnp.asarray(ys))


def compare(e_jax, params, ys, tol=TOL):
    final, ref = jax_run(e_jax, params, ys)
    res = fast.from_estimator(e_jax).run(params, ys[None], threads=1)
    out = fast.FastResult(est.Estimate(*(None if f is None else f[0] for f in res.estimates)), *res[1:])
    for f in est.Estimate._fields:
        if getattr(out.estimates, f) is None:  # a field the engine does not produce
            continue
        assert_close(getattr(out.estimates, f), getattr(ref, f), tol, f"{e_jax.name}.{f}")
    if isinstance(final, est.JointCarry):
        mean, cov = final.belief
    elif isinstance(final, est.DualCarry):
        mean, cov = final.state
        assert_close(out.final_param[0], [final.param.mean[0], final.param.cov[0, 0]], tol, "final param")
    else:
        mean, cov = final
    assert_close(out.final_mean[0], mean, tol, "final mean")
    assert_close(out.final_cov[0], cov, tol, "final cov")
    return out.estimates, ref


# --------------------------------------------------------------------------- Burgers quick ROM


@pytest.fixture(scope="module")
def burgers():
    study = replace(BurgersStudy.quick(), transient_time=5.0, n_train_snapshots=301, n_steps=400,
                    test_params=(0.5,), n_initial_conditions=1)
    data = generate(study, list(study.train_params) + [0.5])
    train = data.select(np.arange(len(study.train_params))).window(0, study.n_train_snapshots)
    models = pipeline.fit_models(train, study.rank)
    sensors = equally_spaced(study.solver.n, study.n_sensors)
    fp = pipeline.filter_params(models, train, sensors, study.noise_std, study.tuning)
    z = data.snapshots[-1, : study.n_steps]
    rng = np.random.default_rng(0)
    ys = sensors.observe(z) + study.noise_std * rng.standard_normal((study.n_steps, sensors.n_meas))
    ys[rng.random(ys.shape) < 0.2] = np.nan  # 20% missing values
    ys[[30, 31, 200]] = np.nan  # steps with no sensor at all
    return study, models, fp, ys


@pytest.mark.parametrize("name", pipeline.ESTIMATORS)
def test_fast_equals_jax_on_the_burgers_quick_rom(burgers, name):
    study, models, fp, ys = burgers
    e = pipeline.make_estimators(models, study.tuning)[name]
    params = fp.oracle(np.array([0.5])) if "true p" in name else (fp.robust if name == "rROM-KF" else fp.adaptive)
    if "true p" in name:
        params = jax.tree_util.tree_map(lambda a: a[0], params)
    out, ref = compare(e, params, ys)
    assert out.n_reported[30] == 0 and out.nis[30] == 0.0
    assert np.all(np.isfinite(out.x))


def test_fast_run_estimators_matches_the_pipeline(burgers):
    study, models, fp, ys = burgers
    Y = np.stack([ys, ys[::-1]])
    p_true = np.array([0.5, 0.5])
    ref = pipeline.run_estimators(models, fp, study.tuning, Y, p_true).estimates
    out = fast.run_estimators(models, fp, study.tuning, Y, p_true, threads=2).estimates
    assert set(out) == set(ref)
    for name in ref:
        for f in est.Estimate._fields:
            if getattr(out[name], f) is None:  # a field the engine does not produce
                continue
            assert_close(getattr(out[name], f), getattr(ref[name], f), TOL, f"{name}.{f}")


# --------------------------------------------------------------------------- random well-posed problems


def random_problem(seed, r=5, m=3, q=4, T=150, missing=0.15):
    rng = np.random.default_rng(seed)
    ops = []
    for _ in range(q):
        M = rng.standard_normal((r, r))
        ops.append(0.98 * M / np.max(np.abs(np.linalg.eigvals(M))))
    centers = np.sort(rng.uniform(-1.0, 2.0, q))
    centers[0], centers[-1] = -1.0, 2.0
    G = rng.standard_normal((r, r))
    Q = 1e-3 * (G @ G.T / r + np.eye(r))
    H = rng.standard_normal((m, r))
    E = rng.standard_normal((m, m))
    R = 0.01 * (E @ E.T / m + np.eye(m))  # correlated sensor noise
    P0 = np.eye(r) + 0.1 * (G + G.T) / 4 @ ((G + G.T) / 4)
    params = est.AdaptiveParams(
        operators=jnp.asarray(np.array(ops)), centers=jnp.asarray(centers), Q=jnp.asarray(Q), H=jnp.asarray(H),
        R=jnp.asarray(R), m0=jnp.asarray(0.1 * rng.standard_normal(r)), P0=jnp.asarray(P0),
        p0=jnp.asarray(0.4), p_var0=jnp.asarray(0.5), q_p=jnp.asarray(1e-5),
    )
    # Measurements of the model itself at a parameter between training values: a well-posed problem.
    p_true = 0.5 * (centers[1] + centers[2])
    A = np.asarray(est.polytopic_operator(params, SoftmaxWeights(0.1), p_true))
    x = rng.standard_normal(r)
    ys = np.empty((T, m))
    Lq, Lr = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    for k in range(T):
        x = A @ x + Lq @ rng.standard_normal(r)
        ys[k] = H @ x + Lr @ rng.standard_normal(m)
    ys[rng.random(ys.shape) < missing] = np.nan
    ys[5] = np.nan
    return params, ys


SCHEMES = [MerweScaledSigmaPoints(), MerweScaledSigmaPoints(alpha=0.5, beta=2.0, kappa=1.0, jitter=1e-9)]


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("weights", [SoftmaxWeights(1e-2), SoftmaxWeights(0.3), LinearInterpWeights()],
                         ids=["softmax1e-2", "softmax0.3", "linear"])
def test_fast_jkf_equals_jax_on_random_problems(seed, weights):
    params, ys = random_problem(seed)
    compare(est.aprom_jkf(weights, SCHEMES[seed % 2]), params, ys)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("param_noise", ["innovation", "sensor"])
@pytest.mark.parametrize("weights", [SoftmaxWeights(1e-2), LinearInterpWeights()], ids=["softmax", "linear"])
def test_fast_mkf_equals_jax_on_random_problems(seed, param_noise, weights):
    params, ys = random_problem(seed + 10)
    compare(est.aprom_mkf(weights, SCHEMES[seed % 2], param_noise), params, ys)


@pytest.mark.parametrize("seed", range(3))
def test_fast_kf_equals_jax_on_random_problems(seed):
    params, ys = random_problem(seed + 20, r=7, m=4)
    kp = est.KFParams(params.operators[1], params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.3))
    compare(est.rrom_kf(), kp, ys)


def test_clip_rule_is_active_and_equal():
    """A parameter driven out of range: both paths clip the mean to the same bound."""
    params, ys = random_problem(3, T=300, missing=0.0)
    params = params._replace(p0=jnp.asarray(2.0), p_var0=jnp.asarray(4.0), q_p=jnp.asarray(1e-2))
    for e in (est.aprom_jkf(SoftmaxWeights()), est.aprom_mkf(SoftmaxWeights())):
        out, _ = compare(e, params, ys)
        assert np.any((out.p == -1.0) | (out.p == 2.0))  # the clip was exercised


def test_batched_parameters_and_threads_equal_vmap():
    """Per-trajectory params (leading batch axis) = jax.vmap; threaded = serial, bit for bit."""
    params, ys = random_problem(7, T=60)
    B = 5
    rng = np.random.default_rng(1)
    Ys = np.stack([ys + 0.1 * rng.standard_normal(ys.shape) for _ in range(B)])
    bp = params._replace(p0=jnp.linspace(-0.5, 1.5, B), Q=jnp.stack([params.Q * (1 + i) for i in range(B)]))
    for e in (est.aprom_jkf(SoftmaxWeights()), est.aprom_mkf(SoftmaxWeights())):
        axes = est.AdaptiveParams(*[0 if np.ndim(leaf) > np.ndim(getattr(params, f)) else None
                                    for f, leaf in zip(params._fields, bp)])
        ref = jax.jit(jax.vmap(e.filter, in_axes=(axes, 0)))(bp, jnp.asarray(Ys))
        fe = fast.from_estimator(e)
        one = fe.filter_batch(bp, Ys, threads=1)
        many = fe.filter_batch(bp, Ys, threads=3)
        for f in est.Estimate._fields:
            if getattr(one, f) is None:  # a field the engine does not produce
                continue
            assert_close(getattr(one, f), getattr(ref, f), TOL, f)
            np.testing.assert_array_equal(getattr(one, f), getattr(many, f))


def test_unsupported_strategies_and_bad_input_are_clear_errors():
    params, ys = random_problem(0, T=10)

    class Odd:
        def __call__(self, p, c, rng):
            return jnp.ones_like(c) / c.shape[0]

    with pytest.raises(ConfigError, match="SoftmaxWeights"):
        fast.aprom_jkf(Odd())
    with pytest.raises(ConfigError, match="param_noise"):
        fast.aprom_mkf(SoftmaxWeights(), param_noise="other")
    e = fast.aprom_jkf(SoftmaxWeights())
    with pytest.raises(DataError, match="shape"):
        e.filter_batch(params, ys[None, :, :2])
    bad = ys.copy()
    bad[3, 1] = np.inf
    with pytest.raises(DataError, match="infinite measurement at index"):
        e.filter(params, bad)
    with pytest.raises(DataError, match="params.Q"):
        e.filter(params._replace(Q=jnp.eye(3)), ys)
    with pytest.raises(DataError, match="centers"):
        e.filter(params._replace(centers=params.centers[::-1]), ys)


def test_warmup_compiles_every_kernel():
    assert fast.warmup() >= 0.0


def test_jkf_carry_is_parameter_first_and_continues_a_run():
    """The compiled jKF's final state is [p; x] like the JAX carry; a run continued from it equals the whole run."""
    params, ys = random_problem(5, T=80)
    e = fast.aprom_jkf(SoftmaxWeights(1e-2))
    head = e.run(params, ys[None, :40], threads=1)
    est_ = head.estimates
    assert head.final_mean[0, 0] == est_.p[0, -1] and head.final_cov[0, 0, 0] == est_.p_var[0, -1]
    np.testing.assert_array_equal(head.final_mean[0, 1:], est_.x[0, -1])
    np.testing.assert_array_equal(np.diag(head.final_cov[0])[1:], est_.x_var[0, -1])
    prior = e.init(params)
    assert prior[0][0, 0] == float(params.p0) and prior[1][0, 0, 0] == float(params.p_var0)
    np.testing.assert_array_equal(prior[0][0, 1:], np.asarray(params.m0))
    full = e.filter(params, ys)
    tail = e.run(params, ys[None, 40:], threads=1, carry=(head.final_mean, head.final_cov))
    np.testing.assert_array_equal(tail.estimates.x[0], full.x[40:])
    np.testing.assert_array_equal(tail.estimates.p[0], full.p[40:])


def test_a_carry_of_the_wrong_shape_is_a_clear_error():
    params, ys = random_problem(6, T=10)
    r = params.m0.shape[0]
    e = fast.aprom_jkf(SoftmaxWeights())
    with pytest.raises(DataError, match=rf"\(batch, {r + 1}\)"):
        e.run(params, ys[None], carry=(np.zeros((1, r)), np.zeros((1, r, r))))  # the state alone, no p
    with pytest.raises(DataError, match="batch axis of 2"):
        e.run(params, np.stack([ys] * 3), carry=(np.zeros((2, r + 1)), np.eye(r + 1)[None]))
    with pytest.raises(DataError, match=r"\(mean, cov\)"):
        e.run(params, ys[None], carry=(np.zeros((1, r + 1)),))
    m = fast.aprom_mkf(SoftmaxWeights())
    with pytest.raises(DataError, match=r"\[p, var p\]"):
        m.run(params, ys[None], carry=(np.zeros((1, r)), np.eye(r)[None], np.zeros((1, 3))))
