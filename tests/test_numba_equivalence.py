"""The compiled engine (dualest.estimators.numba) equals the JAX reference (dualest.estimators.jax_engine).

Oracle: the JAX estimators built from the same spec (:func:`dualest.estimators.build`), on the
Burgers quick ROM and on random well-posed problems, including NaN-masked sensors and fully
missing steps.  Means, variances, p, NIS, innovations and the final covariances must agree to ~1e-9.
"""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import pipeline
from dualest.errors import ConfigError, DataError
from dualest.estimators import numba as nb
from dualest.experiments.burgers import BurgersStudy, generate
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, SoftmaxWeights
from dualest.sensors import equally_spaced

TOL = 1e-9
IDS = ("rrom-kf", "jkf", "mkf", "mmkf", "known-p-kf")


def assert_close(a, b, tol=TOL, what=""):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"{what}: NaN pattern")
    a, b = np.nan_to_num(a), np.nan_to_num(b)  # the rROM's p is NaN by design
    scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
    err = float(np.max(np.abs(a - b))) if a.size else 0.0
    assert err <= tol * scale, f"{what}: max |numba - jax| = {err:.3e} (scale {scale:.3e})"


def jax_run(spec, params, ys):
    """Reference: the JAX estimator of ``spec`` by scan, returning (final carry, estimates)."""
    e = est.build(spec)
    return jax.jit(lambda p, ys: jax.lax.scan(lambda c, y: e.step(p, c, y), e.init(p), ys))(params, jnp.asarray(ys))


def numba_run(spec, params, ys, carry=None):
    """The compiled engine on one sequence ``ys (time, m)``: its :class:`~dualest.estimators.numba.Result`
    (estimates and final carry with a leading batch axis of one)."""
    return nb.run(est.engine.prepare(spec, params, batch=1), ys[None], carry=carry, threads=1)


def compare(spec, params, ys, tol=TOL):
    """Compiled vs JAX on one sequence: every estimate field and the final carry; returns both estimates."""
    final, ref = jax_run(spec, params, ys)
    res = numba_run(spec, params, ys)
    out = est.Estimate(*(f[0] for f in res.estimates))
    for f in est.Estimate._fields:
        assert_close(getattr(out, f), getattr(ref, f), tol, f"{spec.id}.{f}")
    if isinstance(final, est.JointCarry):
        mean, cov = final.belief
    elif isinstance(final, est.DualCarry):
        mean, cov = final.state
        assert_close(res.final.param[0, :2], [final.param.mean[0], final.param.cov[0, 0]], tol, "final param")
    elif isinstance(final, est.BankCarry):
        mean, cov = final.means, final.covs
        assert_close(res.final.logp[0], final.logp, tol, "final log-probabilities")
        assert_close(res.final.means[0], mean, tol, "final mean")
        assert_close(res.final.covs[0], cov, tol, "final cov")
        return out, ref
    else:
        mean, cov = final
    assert_close(res.final.mean[0], mean, tol, "final mean")
    assert_close(res.final.cov[0], cov, tol, "final cov")
    return out, ref


# --------------------------------------------------------------------------- Burgers quick ROM


@pytest.fixture(scope="module")
def burgers():
    study = replace(BurgersStudy.quick(), transient_time=5.0, n_train_snapshots=301, n_steps=400,
                    test_params=(0.5,), n_initial_conditions=1)
    data = generate(study, list(study.train_params) + [0.5])
    train = data.select(np.arange(len(study.train_params))).window(0, study.n_train_snapshots)
    models = pipeline.fit_roms(train, study.rank, study.recipe.rom)
    sensors = equally_spaced(study.solver.n, study.n_sensors)
    fp = pipeline.filter_params(models, train, sensors, study.noise_std, study.recipe.tuning)
    specs = {s.id: s for s in study.recipe.estimators(models.polytopic.weights)}
    z = data.snapshots[-1, : study.n_steps]
    rng = np.random.default_rng(0)
    ys = sensors.observe(z) + study.noise_std * rng.standard_normal((study.n_steps, sensors.n_meas))
    ys[rng.random(ys.shape) < 0.2] = np.nan  # 20% missing values
    ys[[30, 31, 200]] = np.nan  # steps with no sensor at all
    return specs, fp, ys


@pytest.mark.parametrize("name", IDS)
def test_compiled_engine_equals_jax_on_the_burgers_quick_rom(burgers, name):
    specs, fp, ys = burgers
    assert set(specs) == set(IDS)
    spec = specs[name]
    params = est.params_for(spec, fp, np.array([0.5]))
    if spec.params == "known-p":  # one sequence: the known-p KF's parameters without their batch axis
        params = jax.tree_util.tree_map(lambda a: a[0], params)
    out, ref = compare(spec, params, ys)
    assert out.n_reported[30] == 0 and out.nis[30] == 0.0
    assert np.all(np.isfinite(out.x))


def test_pipeline_run_is_the_same_on_both_engines(burgers):
    specs, fp, ys = burgers
    Y = np.stack([ys, ys[::-1]])
    p_true = np.array([0.5, 0.5])
    ref = pipeline.run(fp, Y, list(specs.values()), p_true=p_true, engine="jax")
    out = pipeline.run(fp, Y, list(specs.values()), p_true=p_true, engine="numba", threads=2)
    assert set(out) == set(ref) == set(IDS)
    for name in ref:
        for f in est.Estimate._fields:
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
def test_compiled_jkf_equals_jax_on_random_problems(seed, weights):
    params, ys = random_problem(seed)
    compare(est.joint_ukf(weights, SCHEMES[seed % 2]), params, ys)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("param_noise", ["innovation", "sensor"])
@pytest.mark.parametrize("weights", [SoftmaxWeights(1e-2), LinearInterpWeights()], ids=["softmax", "linear"])
def test_compiled_mkf_equals_jax_on_random_problems(seed, param_noise, weights):
    params, ys = random_problem(seed + 10)
    compare(est.dual_ukf(weights, SCHEMES[seed % 2], est.MKFOptions(param_noise=param_noise)), params, ys)


@pytest.mark.parametrize("seed", range(3))
def test_compiled_kf_equals_jax_on_random_problems(seed):
    params, ys = random_problem(seed + 20, r=7, m=4)
    kp = est.KFParams(params.operators[1], params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.3))
    compare(est.rrom_kf(), kp, ys)


def test_clip_rule_is_active_and_equal():
    """A parameter driven out of range: both engines clip the mean to the same bound."""
    params, ys = random_problem(3, T=300, missing=0.0)
    params = params._replace(p0=jnp.asarray(2.0), p_var0=jnp.asarray(4.0), q_p=jnp.asarray(1e-2))
    for spec in (est.joint_ukf(SoftmaxWeights()), est.dual_ukf(SoftmaxWeights())):
        out, _ = compare(spec, params, ys)
        assert np.any((out.p == -1.0) | (out.p == 2.0))  # the clip was exercised


def test_batched_parameters_and_threads_equal_vmap():
    """Per-trajectory params (leading batch axis) = jax.vmap; threaded = serial, bit for bit."""
    params, ys = random_problem(7, T=60)
    B = 5
    rng = np.random.default_rng(1)
    Ys = np.stack([ys + 0.1 * rng.standard_normal(ys.shape) for _ in range(B)])
    bp = params._replace(p0=jnp.linspace(-0.5, 1.5, B), Q=jnp.stack([params.Q * (1 + i) for i in range(B)]))
    for spec in (est.joint_ukf(SoftmaxWeights()), est.dual_ukf(SoftmaxWeights())):
        axes = est.AdaptiveParams(*[0 if np.ndim(leaf) > np.ndim(getattr(params, f)) else None
                                    for f, leaf in zip(params._fields, bp)])
        ref = jax.jit(jax.vmap(est.build(spec).filter, in_axes=(axes, 0)))(bp, jnp.asarray(Ys))
        one = est.run(spec, bp, Ys, engine="numba", threads=1)
        many = est.run(spec, bp, Ys, engine="numba", threads=3)
        for f in est.Estimate._fields:
            assert_close(getattr(one, f), getattr(ref, f), TOL, f)
            np.testing.assert_array_equal(getattr(one, f), getattr(many, f))


def test_unsupported_strategies_and_bad_input_are_clear_errors():
    params, ys = random_problem(0, T=10)

    class Odd:
        def __call__(self, p, c, rng):
            return jnp.ones_like(c) / c.shape[0]

    with pytest.raises(ConfigError, match="SoftmaxWeights"):
        est.run(est.joint_ukf(Odd()), params, ys[None], engine="numba")
    with pytest.raises(ConfigError, match="param_noise"):
        est.dual_ukf(SoftmaxWeights(), options=est.MKFOptions(param_noise="other"))
    spec = est.joint_ukf(SoftmaxWeights())
    with pytest.raises(DataError, match="shape"):
        est.run(spec, params, ys[None, :, :2], engine="numba")
    bad = ys.copy()
    bad[3, 1] = np.inf
    with pytest.raises(DataError, match="infinite measurement at index"):
        est.run(spec, params, bad[None], engine="numba")
    with pytest.raises(DataError, match="params.Q"):
        est.run(spec, params._replace(Q=jnp.eye(3)), ys[None], engine="numba")
    with pytest.raises(DataError, match="centers"):
        est.run(spec, params._replace(centers=params.centers[::-1]), ys[None], engine="numba")


def test_warmup_compiles_every_kernel():
    assert nb.warmup() >= 0.0


def test_jkf_carry_is_parameter_first_and_continues_a_run():
    """The compiled jKF's final state is [p; x] like the JAX carry; a run continued from it equals the whole run."""
    params, ys = random_problem(5, T=80)
    prep = est.engine.prepare(est.joint_ukf(SoftmaxWeights(1e-2)), params, batch=1)
    head = nb.run(prep, ys[None, :40], threads=1)
    est_ = head.estimates
    assert head.final.mean[0, 0] == est_.p[0, -1] and head.final.cov[0, 0, 0] == est_.p_var[0, -1]
    np.testing.assert_array_equal(head.final.mean[0, 1:], est_.x[0, -1])
    np.testing.assert_array_equal(np.diag(head.final.cov[0])[1:], est_.x_var[0, -1])
    prior = nb.init_carry(prep)
    assert prior[0][0, 0] == float(params.p0) and prior[1][0, 0, 0] == float(params.p_var0)
    np.testing.assert_array_equal(prior[0][0, 1:], np.asarray(params.m0))
    full = nb.run(prep, ys[None], threads=1).estimates
    tail = nb.run(prep, ys[None, 40:], threads=1, carry=(head.final.mean, head.final.cov))
    np.testing.assert_array_equal(tail.estimates.x[0], full.x[0, 40:])
    np.testing.assert_array_equal(tail.estimates.p[0], full.p[0, 40:])


def test_a_carry_of_the_wrong_shape_is_a_clear_error():
    params, ys = random_problem(6, T=10)
    r = params.m0.shape[0]
    prep = est.engine.prepare(est.joint_ukf(SoftmaxWeights()), params)
    with pytest.raises(DataError, match=rf"\(batch, {r + 1}\)"):
        nb.run(prep, ys[None], carry=(np.zeros((1, r)), np.zeros((1, r, r))))  # the state alone, no p
    with pytest.raises(DataError, match="batch axis of 2"):
        nb.run(prep, np.stack([ys] * 3), carry=(np.zeros((2, r + 1)), np.eye(r + 1)[None]))
    with pytest.raises(DataError, match=r"\(mean, cov\)"):
        nb.run(prep, ys[None], carry=(np.zeros((1, r + 1)),))
    mkf = est.engine.prepare(est.dual_ukf(SoftmaxWeights()), params)
    with pytest.raises(DataError, match=r"\[p, var p, drift\]"):
        nb.run(mkf, ys[None], carry=(np.zeros((1, r)), np.eye(r)[None], np.zeros((1, 4))))
