"""The compiled mKF with the recurrent parameter sensitivity equals the JAX reference.

Oracle: :func:`dualest.estimators.mkf_step` with ``sensitivity="recurrent"`` (its
``A'(p)`` from ``jax.jacfwd``), run by ``lax.scan`` / ``vmap`` / the jitted step.
Means, variances, p, NIS, the final carry (sensitivity included) must agree to
~1e-9: softmax and hat weights, missing sensors, per-trajectory parameters with
threads, a parameter clipped at the range bounds and parked on a training node
(where the derivative of the weights is one-sided), the online API, the pipeline.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import online, pipeline
from dualest.errors import ConfigError, DataError
from dualest.estimators import numba as nb
from dualest.estimators.numba.weights import _dweights_into, _weights_into
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, SoftmaxWeights
from dualest.tuning import Tuning

from test_numba_equivalence import SCHEMES, TOL, assert_close, jax_run, random_problem

WEIGHTS = [SoftmaxWeights(1e-2), SoftmaxWeights(0.3), LinearInterpWeights()]
WEIGHT_IDS = ["softmax1e-2", "softmax0.3", "linear"]
FIELDS = ("x", "x_var", "p", "p_var", "nis", "n_reported")


def recurrent(weights, scheme=None, param_noise="innovation"):
    """The spec of the mKF with the recurrent sensitivity."""
    return est.dual_ukf(weights, scheme or MerweScaledSigmaPoints(),
                        est.MKFOptions(param_noise=param_noise, sensitivity="recurrent"))


def compare_recurrent(spec, params, ys, tol=TOL):
    """Compiled vs JAX on one sequence: every estimate field and the whole final carry."""
    final, ref = jax_run(spec, params, ys)
    prep = est.engine.prepare(spec, params, batch=1)
    assert prep.kind == "mkf" and prep.flags.recurrent  # the spec's option reaches the compiled kernel
    res = nb.run(prep, ys[None], threads=1)
    out = est.Estimate(*(f[0] for f in res.estimates))
    for f in FIELDS:
        assert_close(getattr(out, f), getattr(ref, f), tol, f)
    assert_close(res.final.mean[0], final.state.mean, tol, "final mean")
    assert_close(res.final.cov[0], final.state.cov, tol, "final cov")
    assert_close(res.final.param[0, :2], [final.param.mean[0], final.param.cov[0, 0]], tol, "final param")
    assert_close(res.final.sensitivity[0], final.sensitivity, tol, "final sensitivity")
    return out, ref, res, final


def paper_p(weights, params, ys, scheme=None, param_noise="innovation"):
    """p of the paper's mKF (no sensitivity) on the compiled engine."""
    spec = est.dual_ukf(weights, scheme, est.MKFOptions(param_noise=param_noise))
    return np.asarray(est.run(spec, params, ys[None], engine="numba", threads=1).p[0])


# --------------------------------------------------------------------------- the derivative of the weights


@pytest.mark.parametrize("weights", WEIGHTS, ids=WEIGHT_IDS)
def test_weight_derivative_is_what_jax_jacfwd_gives(weights):
    """Inside, outside, at both bounds (clip: 1/2) and at every training node (one-sided)."""
    centers = np.array([-1.0, 0.2, 0.9, 2.0])
    kind, eps, power = nb.weight_spec(weights)
    jw = jax.jit(jax.jacfwd(lambda p: weights(jnp.clip(p, centers[0], centers[-1]), jnp.asarray(centers), 3.0)))
    points = [-1.5, -1.0, -1.0 + 1e-12, -0.5, 0.2, 0.2 - 1e-12, 0.55, 0.9, 1.5, 2.0 - 1e-12, 2.0, 2.5]
    w, dw = np.empty(4), np.empty(4)
    for p in points:
        _weights_into(p, centers, kind, eps, power, w)
        _dweights_into(p, centers, kind, eps, power, w, dw)
        ref = np.asarray(jw(jnp.float64(p)))
        np.testing.assert_allclose(dw, ref, rtol=1e-12, atol=1e-14, err_msg=f"p = {p}")
    if isinstance(weights, LinearInterpWeights):  # the hat weights are linear up to hi: the clip halves it there
        _weights_into(2.0, centers, kind, eps, power, w)
        _dweights_into(2.0, centers, kind, eps, power, w, dw)
        np.testing.assert_allclose(dw, [0.0, 0.0, -0.5 / 1.1, 0.5 / 1.1], rtol=1e-14)


# --------------------------------------------------------------------------- single sequences


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("param_noise", ["innovation", "sensor"])
@pytest.mark.parametrize("weights", WEIGHTS, ids=WEIGHT_IDS)
def test_recurrent_mkf_equals_jax_on_random_problems(seed, param_noise, weights):
    """(a) softmax and (b) hat weights; random_problem has 15 % missing values and one empty step."""
    params, ys = random_problem(seed + 30)
    scheme = SCHEMES[seed % 2]
    out, ref, res, final = compare_recurrent(recurrent(weights, scheme, param_noise), params, ys)
    assert np.max(np.abs(out.p - paper_p(weights, params, ys, scheme, param_noise))) > 1e-2  # not the paper's mKF


@pytest.mark.parametrize("weights", WEIGHTS, ids=WEIGHT_IDS)
def test_recurrent_mkf_with_many_missing_sensor_values(weights):
    """(c) 40 % of the values NaN, and whole steps without any sensor (pure predictions)."""
    params, ys = random_problem(41, r=6, m=4, T=200, missing=0.4)
    ys[[20, 21, 22, 100]] = np.nan
    out, ref, _, _ = compare_recurrent(recurrent(weights), params, ys)
    nr = np.asarray(out.n_reported)
    assert np.all(nr[[5, 20, 21, 22, 100]] == 0) and np.any((nr > 0) & (nr < 4)) and np.any(nr == 4)
    assert np.all(np.isfinite(out.x)) and np.all(np.isfinite(out.p))


@pytest.mark.parametrize("weights", WEIGHTS, ids=WEIGHT_IDS)
def test_recurrent_mkf_at_the_clip_bounds(weights):
    """(e) p driven out of the training range is clipped; A'(p) there is JAX's (half the one-sided slope)."""
    params, ys = random_problem(3, T=300, missing=0.0)
    params = params._replace(p0=jnp.asarray(2.0), p_var0=jnp.asarray(4.0), q_p=jnp.asarray(1e-2))
    out, _, _, _ = compare_recurrent(recurrent(weights), params, ys)
    assert np.any((out.p == -1.0) | (out.p == 2.0))  # the clip was exercised


@pytest.mark.parametrize("weights", WEIGHTS[1:], ids=WEIGHT_IDS[1:])  # softmax 1e-2 is flat (~1e-40) on a node
@pytest.mark.parametrize("where", ["lower bound", "interior node", "upper bound"])
def test_recurrent_sensitivity_with_p_parked_on_a_node(weights, where):
    """A frozen parameter filter (var 1e-30, no walk) keeps p_hat exactly on a training value,
    where the weights' derivative is one-sided: the propagated sensitivity must still be JAX's."""
    params, ys = random_problem(5, T=60, missing=0.1)
    c = np.asarray(params.centers)
    p0 = {"lower bound": c[0], "interior node": c[1], "upper bound": c[-1]}[where]
    params = params._replace(p0=jnp.asarray(p0), p_var0=jnp.asarray(1e-30), q_p=jnp.asarray(0.0))
    out, _, res, _ = compare_recurrent(recurrent(weights), params, ys)
    assert np.all(np.asarray(out.p) == p0)
    assert np.max(np.abs(res.final.sensitivity)) > 1e-3


def test_continuing_from_a_final_carry_equals_one_run():
    params, ys = random_problem(8, T=120)
    prep = est.engine.prepare(recurrent(SoftmaxWeights()), params, batch=1)
    full = nb.run(prep, ys[None], threads=1)
    head = nb.run(prep, ys[None, :70], threads=1)
    carry = (head.final.mean, head.final.cov, head.final.param, head.final.sensitivity)
    tail = nb.run(prep, ys[None, 70:], threads=1, carry=carry)
    np.testing.assert_array_equal(tail.estimates.p[0], full.estimates.p[0, 70:])
    np.testing.assert_array_equal(tail.final.sensitivity, full.final.sensitivity)


# --------------------------------------------------------------------------- batches and threads


@pytest.mark.parametrize("weights", [SoftmaxWeights(), LinearInterpWeights()], ids=["softmax", "linear"])
def test_recurrent_batch_with_threads_equals_vmap(weights):
    """(d) several trajectories, per-trajectory p0 and Q: = jax.vmap; 2 threads = 1 thread, bit for bit."""
    params, ys = random_problem(7, T=80)
    B = 5
    rng = np.random.default_rng(1)
    Ys = np.stack([ys + 0.1 * rng.standard_normal(ys.shape) for _ in range(B)])
    Ys[rng.random(Ys.shape) < 0.1] = np.nan
    bp = params._replace(p0=jnp.linspace(-0.5, 1.5, B), Q=jnp.stack([params.Q * (1 + i) for i in range(B)]))
    spec = recurrent(weights)
    axes = est.AdaptiveParams(*[0 if np.ndim(leaf) > np.ndim(getattr(params, f)) else None
                                for f, leaf in zip(params._fields, bp)])
    final, ref = jax.jit(jax.vmap(lambda p, y: jax_run(spec, p, y), in_axes=(axes, 0)))(bp, jnp.asarray(Ys))
    prep = est.engine.prepare(spec, bp, batch=B)
    one = nb.run(prep, Ys, threads=1)
    two = nb.run(prep, Ys, threads=2)
    for f in FIELDS:
        assert_close(getattr(one.estimates, f), getattr(ref, f), TOL, f)
        np.testing.assert_array_equal(getattr(one.estimates, f), getattr(two.estimates, f))
    assert_close(one.final.sensitivity, final.sensitivity, TOL, "final sensitivity")
    np.testing.assert_array_equal(one.final.sensitivity, two.final.sensitivity)


def test_pipeline_tuning_recurrent_runs_compiled_and_equals_jax():
    """Tuning(mkf=MKFOptions(sensitivity="recurrent")) reaches the mKF spec and its compiled kernel, and
    pipeline.run of the tuning's estimators on the compiled engine equals it on the JAX engine."""
    params, ys = random_problem(12, T=60)
    w = SoftmaxWeights()
    specs = Tuning(mkf=est.MKFOptions(sensitivity="recurrent")).estimators(w)
    mkf = {s.id: s for s in specs}["mkf"]
    assert mkf.mkf.sensitivity == "recurrent" and est.engine.prepare(mkf, params).flags.recurrent
    paper = {s.id: s for s in Tuning().estimators(w)}["mkf"]
    assert paper.mkf.sensitivity == "none" and not est.engine.prepare(paper, params).flags.recurrent
    robust = est.KFParams(params.operators[1], params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(np.nan))
    fp = est.FilterParams(robust, params)  # the known-p KF runs on est.known_p_params(params, w, p_true)
    Y = np.stack([ys, ys[::-1]])
    p_true = np.array([0.5, 0.5])
    ref = pipeline.run(fp, Y, specs, p_true=p_true, engine="jax")
    out = pipeline.run(fp, Y, specs, p_true=p_true, engine="numba", threads=2)
    assert set(out) == set(ref) == {"rrom-kf", "jkf", "mkf", "mmkf", "known-p-kf"}
    for name in ref:
        for f in FIELDS:
            assert_close(getattr(out[name], f), getattr(ref[name], f), TOL, f"{name}.{f}")


# --------------------------------------------------------------------------- online API


@pytest.mark.parametrize("engine", ["numba", "jax"])
@pytest.mark.parametrize("weights", [SoftmaxWeights(), LinearInterpWeights()], ids=["softmax", "linear"])
def test_online_recurrent_steps_equal_the_batch_filter(engine, weights):
    params, ys = random_problem(42, r=6, m=3, T=80)
    spec = recurrent(weights)
    e = est.build(spec)
    batch = jax.jit(e.filter)(params, jnp.asarray(ys))
    jstep = jax.jit(lambda c, y: e.step(params, c, y))
    ref_carry = e.init(params)
    state = online.init(spec, params, engine=engine)
    assert state.filter.spec.kind == "mkf" and state.filter.spec.mkf.sensitivity == "recurrent"
    for k, y in enumerate(ys):
        state, out = online.step(state, y)
        ref_carry, _ = jstep(ref_carry, jnp.asarray(y))
        for f in FIELDS:
            assert_close(getattr(out, f), getattr(batch, f)[k], TOL, f"step {k} {f}")
        if engine == "numba":
            mean, cov, param, sens = (a[0] for a in state.carry)
            param = param[:2]  # [p, var p] (the drift, unused with a constant p: tests/test_numba_changes.py)
        else:
            mean, cov, sens = state.carry.state.mean, state.carry.state.cov, state.carry.sensitivity
            param = [state.carry.param.mean[0], state.carry.param.cov[0, 0]]
        assert_close(mean, ref_carry.state.mean, TOL, f"step {k} mean")
        assert_close(cov, ref_carry.state.cov, TOL, f"step {k} cov")
        assert_close(param, [ref_carry.param.mean[0], ref_carry.param.cov[0, 0]], TOL, f"step {k} param")
        assert_close(sens, ref_carry.sensitivity, TOL, f"step {k} sensitivity")


def test_online_compiled_recurrent_step_is_pure():
    params, ys = random_problem(43, T=10)
    s0 = online.init(recurrent(SoftmaxWeights()), params)
    s1, _ = online.step(s0, ys[0])
    snapshot = [a.copy() for a in s1.carry]
    _, o2 = online.step(s1, ys[1])
    _, o2b = online.step(s1, ys[1])
    for a, b in zip(snapshot, s1.carry):
        np.testing.assert_array_equal(a, b)
    assert o2.p == o2b.p
    assert np.any(s1.carry[3] != 0.0)


# --------------------------------------------------------------------------- default path and options


def test_paper_mkf_keeps_a_zero_sensitivity_and_unknown_options_are_refused():
    params, ys = random_problem(9, T=40)
    prep = est.engine.prepare(est.dual_ukf(SoftmaxWeights()), params, batch=1)
    res = nb.run(prep, ys[None], threads=1)
    np.testing.assert_array_equal(res.final.sensitivity, 0.0)
    assert not prep.flags.recurrent
    # a carry without the sensitivity (mean, cov, [p, var p]) runs, the sensitivity starting at zero
    head = nb.run(prep, ys[None, :20], threads=1)
    tail = nb.run(prep, ys[None, 20:], threads=1, carry=(head.final.mean, head.final.cov, head.final.param))
    np.testing.assert_array_equal(tail.estimates.p[0], res.estimates.p[0, 20:])
    with pytest.raises(DataError, match="nonzero sensitivity"):  # the paper's kernel would ignore it
        nb.run(prep, ys[None, 20:], threads=1,
               carry=(head.final.mean, head.final.cov, head.final.param, np.ones((1, 5))))
    with pytest.raises(ConfigError, match="sensitivity"):
        est.MKFOptions(sensitivity="total")
    with pytest.raises(ConfigError, match="sensitivity"):
        nb.prepare("mkf", params, weights=SoftmaxWeights(), scheme=MerweScaledSigmaPoints(), sensitivity="total")
