"""The compiled engine with a vector parameter (d components) equals the JAX reference.

Oracle: :func:`dualest.estimators.engine.run` with ``engine="jax"`` (the reference's vector code, itself
tested against filterpy in tests/test_vector_params.py) on random stable polytopic ROMs whose nodes are a
tensor grid in lexicographic order, with NaN-masked sensors and a fully missing step, and a true p that
jumps mid-run (so that the change-following inflation fires when ``p_changes``).  Every estimate field
(x, x_var, p, p_var, NIS, sensors, innovations) must agree to ~1e-9 for the jKF (d = 2 and 3, softmax and
multilinear weights), the mKF (both parameter noises, both sensitivities), the MMKF and the known-p KF;
the online step equals the batch run, and a run continued from a final carry equals the whole run.
"""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import online
from dualest.errors import ConfigError, DataError
from dualest.estimators import numba as nb
from dualest.estimators.spec import MKFOptions
from dualest.rom import BarycentricWeights, LinearInterpWeights, SoftmaxWeights

TOL = 1e-9
G2 = (np.array([0.0, 0.5, 1.0]), np.array([0.2, 0.3, 0.4]))
G3 = (np.array([0.0, 1.0]), np.array([0.2, 0.3, 0.4]), np.array([1.0, 2.0]))


def grid(axes):
    """The tensor grid of ``axes``, lexicographic order, ``(q, d)``."""
    return np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(axes), -1).T


def problem(axes, m=3, T=80, B=2, p_changes=1.0, seed=0, nodes=None, wf=None):
    """AdaptiveParams on the grid of ``axes`` and ``ys (B, T, m)`` from the multilinear model at a p that
    jumps from one corner region to another at T / 3; NaN sensors at a few steps, one step all missing.
    The model: a damped rotation per component (r = 2d) whose angle grows with that component, in a
    random basis.  ``nodes (q, d)``: scattered nodes instead of the grid, ``wf`` the weight function that
    simulates the measurements (default: multilinear)."""
    rng = np.random.default_rng(seed)
    nodes = grid(axes) if nodes is None else np.asarray(nodes, dtype=float)
    d = len(axes)
    r = 2 * d
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    basis = np.linalg.qr(rng.standard_normal((r, r)))[0]
    ops = []
    for c in nodes:
        M = np.zeros((r, r))
        for j in range(d):
            a = 0.2 + 0.6 * (c[j] - lo[j]) / (hi[j] - lo[j])
            M[2 * j:2 * j + 2, 2 * j:2 * j + 2] = 0.97 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        ops.append(basis @ M @ basis.T)
    ops = np.array(ops)
    H = rng.standard_normal((m, r))
    params = est.AdaptiveParams(ops, nodes, 1e-3 * np.eye(r), H, 0.05**2 * np.eye(m), np.zeros(r), np.eye(r),
                                lo + 0.5 * (hi - lo), ((hi - lo) / 4) ** 2, 1e-6 * (hi - lo) ** 2,
                                np.asarray(p_changes),
                                # the nominal scale per node and component: the shape the change-scale test's
                                # values take, so that its JAX references reuse the other tests' compiles
                                change_scale=np.ones((len(nodes), d)))
    wf = LinearInterpWeights() if wf is None else wf
    ys = np.empty((B, T, m))
    p_true = np.empty((B, d))
    for b in range(B):
        p1, p2 = lo + (0.15 + 0.1 * b) * (hi - lo), lo + (0.9 - 0.1 * b) * (hi - lo)
        p_true[b] = p2
        A1, A2 = (np.asarray(est.polytopic_operator(params, wf, jnp.asarray(p))) for p in (p1, p2))
        x = 2.0 * rng.standard_normal(r)
        for k in range(T):
            x = (A1 if k < T // 3 else A2) @ x + 0.3 * rng.standard_normal(r)
            ys[b, k] = H @ x + 0.05 * rng.standard_normal(m)
    ys[0, 5, 1] = np.nan
    ys[1, 7, [0, 2]] = np.nan
    ys[0, 12] = np.nan  # a step with no sensor: a pure prediction
    return params, ys, p_true


def assert_close(a, b, what, tol=TOL, floor=0.0):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    scale = max(1.0, float(np.max(np.abs(b))))
    err = float(np.max(np.abs(a - b)))
    assert err <= max(tol * scale, floor), f"{what}: max |numba - jax| = {err:.3e} (scale {scale:.3e})"


@lru_cache(maxsize=None)
def _scan(spec):
    e = est.build(spec)
    return jax.jit(lambda p, ys: jax.lax.scan(lambda c, y: e.step(p, c, y), e.init(p), ys)[1])


def jax_run(spec, params, ys):
    """The reference, one sequence at a time (a plain scan compiles in about half the time of the batch's
    vmap); the known-p KF's parameters have one row per sequence."""
    outs = []
    for b in range(len(ys)):
        p = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[b] if isinstance(params, est.KFParams) else jnp.asarray(a),
                                   params)
        outs.append(_scan(spec)(p, jnp.asarray(ys[b])))
    return est.Estimate(*(np.stack([np.asarray(o[i]) for o in outs]) for i in range(len(est.Estimate._fields))))


def compare(spec, params, ys, sensitive=False):
    """Compiled vs JAX on the batch: every field; returns the compiled estimates.  ``sensitive``: the tolerance
    is at least 10 times the reference's own change when y moves by one part in 1e15 (a run whose change
    test sees p's variance drop by a few parts in 1e12 at some step amplifies round-off: there the
    reference itself is no more stable than that)."""
    ref = jax_run(spec, params, ys)
    out = est.engine.run(spec, params, ys, engine="numba", threads=1)
    moved = jax_run(spec, params, ys * (1 + 1e-15)) if sensitive else ref
    for f in est.Estimate._fields:
        floor = 100 * float(np.max(np.abs(np.asarray(getattr(moved, f), float) - getattr(ref, f)))) if sensitive else 0
        assert_close(getattr(out, f), getattr(ref, f), f"{spec.id}.{f}", floor=floor)
    return out, ref


@pytest.fixture(scope="module", autouse=True)
def _warm():
    nb.warmup(ds=(1, 2))  # the compiled kernels (the disk cache) of the classes d = 1 and d = 2


@pytest.fixture(scope="module")
def d2():
    return problem(G2)


# Each case costs a JAX compile (3-5 s on two cores): the default set covers each weight function, option and
# d = 3 once; the "slow" ones add the other combinations.
JKF_CASES = [("d2-softmax", G2, SoftmaxWeights()), ("d3-linear", G3, LinearInterpWeights()),
             pytest.param(("d2-linear", G2, LinearInterpWeights()), marks=pytest.mark.slow)]


@pytest.mark.parametrize("case", JKF_CASES, ids=["d2-softmax", "d3-linear", "d2-linear"])
def test_jkf_vector_equals_jax(case):
    _, axes, wf = case
    params, ys, _ = problem(axes)
    d = len(axes)
    spec = est.joint_ukf(wf)
    out, ref = compare(spec, params, ys)
    assert out.p.shape == (2, ys.shape[1], d) and out.x.shape == (2, ys.shape[1], 2 * d)
    fixed, _ = compare(spec, params._replace(p_changes=np.asarray(0.0)), ys)  # same shapes: no new compile
    assert np.abs(fixed.p_var - out.p_var).max() > 1e-6  # the inflation fired
    assert (out.n_reported[0, 12] == 0) and (out.n_reported[0, 5] == 2)


MKF_CASES = [(SoftmaxWeights(0.2), "innovation", "recurrent"), (LinearInterpWeights(), "sensor", "recurrent"),
             pytest.param((LinearInterpWeights(), "innovation", "recurrent"), marks=pytest.mark.slow),
             pytest.param((LinearInterpWeights(), "sensor", "none"), marks=pytest.mark.slow),
             pytest.param((SoftmaxWeights(0.2), "sensor", "none"), marks=pytest.mark.slow)]
MKF_IDS = ["softmax-innovation-recurrent", "linear-sensor-recurrent", "linear-innovation-recurrent",
           "linear-sensor-none", "softmax-sensor-none"]


@pytest.mark.parametrize("case", MKF_CASES, ids=MKF_IDS)
def test_mkf_vector_equals_jax(d2, case):
    wf, noise, sens = case
    params, ys, _ = d2
    spec = est.dual_ukf(wf, options=MKFOptions(param_noise=noise, sensitivity=sens))
    sensitive = isinstance(wf, SoftmaxWeights)  # see compare
    fixed, _ = compare(spec, params._replace(p_changes=np.asarray(0.0)), ys, sensitive)
    out, _ = compare(spec, params, ys, sensitive)
    assert np.abs(fixed.p_var - out.p_var).max() > 1e-6  # the inflation fired


def test_mmkf_and_known_p_kf_vector_equal_jax(d2):
    params, ys, p_true = d2
    out, _ = compare(est.multiple_model_kf(), params, ys)
    assert out.p.shape == out.p_var.shape == (2, ys.shape[1], 2)
    spec = est.known_p_kf(LinearInterpWeights())
    kp = est.known_p_params(params, spec.weights, p_true)
    out, _ = compare(spec, kp, ys)
    np.testing.assert_array_equal(out.p, np.broadcast_to(p_true[:, None], out.p.shape))
    np.testing.assert_array_equal(out.p_var, 0.0)


@pytest.mark.parametrize("spec", [est.joint_ukf(LinearInterpWeights()),
                                  est.dual_ukf(SoftmaxWeights(), options=MKFOptions(sensitivity="recurrent")),
                                  est.multiple_model_kf()], ids=["jkf", "mkf-recurrent", "mmkf"])
def test_online_step_and_continued_runs_equal_the_batch_run(d2, spec):
    params, ys, _ = d2
    ys0 = ys[:1]
    whole = est.engine.run(spec, params, ys0, engine="numba", threads=1)
    state = online.init(spec, params)
    for k in range(ys.shape[1]):
        state, e = online.step(state, ys0[0, k])
        assert isinstance(e.p, np.ndarray) and e.p.shape == (2,)
        for f in ("x", "x_var", "p", "p_var", "nis", "n_reported", "innovation"):
            np.testing.assert_array_equal(getattr(e, f), getattr(whole, f)[0, k], err_msg=f"step {k}: {f}")
    prep = est.engine.prepare(spec, params, batch=1)
    half = nb.run(prep, ys0[:, :30], threads=1)
    rest = nb.run(prep, ys0[:, 30:], carry=half.final, threads=1)
    for f in ("x", "p", "p_var"):
        np.testing.assert_array_equal(getattr(rest.estimates, f)[0], getattr(whole, f)[0, 30:])


def test_mkf_vector_carry_layout(d2):
    params, ys, _ = d2
    prep = est.engine.prepare(est.dual_ukf(SoftmaxWeights(), options=MKFOptions(sensitivity="recurrent")), params)
    assert prep.d == 2 and prep.vector and prep.prior.param.shape == (1, 2 + 4 + 2)
    np.testing.assert_array_equal(prep.prior.param[0, :6], np.r_[params.p0, np.diag(params.p_var0).ravel()])
    res = nb.run(prep, ys[:1], threads=1)
    c = res.final
    as3 = (c.mean, c.cov, c.param, c.sensitivity.reshape(1, 4, 2))  # the sensitivity as (batch, r, d)
    a = nb.run(prep, ys[:1, :5], carry=c, threads=1).estimates
    b = nb.run(prep, ys[:1, :5], carry=as3, threads=1).estimates
    np.testing.assert_array_equal(a.x, b.x)
    with pytest.raises(DataError, match=r"\[p \(2\), cov p \(2 x 2\), drift \(2\)\]"):
        nb.run(prep, ys[:1], carry=(c.mean, c.cov, c.param[:, :3], c.sensitivity), threads=1)
    jkf = est.engine.prepare(est.joint_ukf(SoftmaxWeights()), params)
    assert jkf.prior.mean.shape == (1, 6) and jkf.prior.drift.shape == (1, 2)
    with pytest.raises(DataError, match=r"drift must be \(1 or 1, 2\)"):
        nb.run(jkf, ys[:1], carry=(jkf.prior.mean, jkf.prior.cov, np.zeros((1, 3))), threads=1)


def test_unsupported_vector_cases_are_clear_errors(d2):
    params, ys, _ = d2
    with pytest.raises(ConfigError, match="triangulation"):  # (with one: tests/test_numba_barycentric.py)
        est.engine.prepare(est.joint_ukf(BarycentricWeights()), params)
    nodes = np.array(params.centers)
    nodes[3, 0] = 0.4  # (0.5, 0.2) moved off the grid
    off_grid = params._replace(centers=nodes)
    with pytest.raises(DataError, match="tensor grid"):
        est.engine.prepare(est.joint_ukf(LinearInterpWeights()), off_grid)
    est.engine.prepare(est.joint_ukf(SoftmaxWeights()), off_grid)  # the softmax takes scattered nodes
    with pytest.raises(DataError, match="distinct nodes"):
        est.engine.prepare(est.joint_ukf(SoftmaxWeights()), params._replace(centers=np.repeat(params.centers[:1], 9, 0)))
    with pytest.raises(DataError, match=r"p_var0 must have one entry per component"):
        est.engine.prepare(est.dual_ukf(SoftmaxWeights()), params._replace(p_var0=np.ones(3)))


def test_one_component_vector_equals_the_scalar_parameter(d2):
    """``centers (q, 1)`` and ``p0, p_var0, q_p (1,)``: the scalar parameter's numbers, with an axis of one."""
    params, ys, _ = d2
    c = np.unique(params.centers[:, 0])
    ops = params.operators[::3]  # the nodes (c, 0.2)
    vec = params._replace(operators=ops, centers=c[:, None], p0=params.p0[:1], p_var0=params.p_var0[:1],
                          q_p=params.q_p[:1], change_scale=np.float64(1.0))
    sca = vec._replace(centers=c, p0=params.p0[0], p_var0=params.p_var0[0], q_p=params.q_p[0])
    for spec in (est.joint_ukf(SoftmaxWeights()), est.dual_ukf(LinearInterpWeights()), est.multiple_model_kf()):
        a = est.engine.run(spec, vec, ys, engine="numba", threads=1)
        b = est.engine.run(spec, sca, ys, engine="numba", threads=1)
        assert a.p.shape == b.p.shape + (1,)
        np.testing.assert_allclose(a.p[..., 0], b.p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)


def test_the_change_tests_scale_per_node_and_component_equals_jax(d2):
    """``AdaptiveParams.change_scale (q, d)``: each component's threshold scaled by its own values at the nodes,
    blended by the weights at p-hat, the same in both engines (jKF and recurrent mKF with the inflation firing)."""
    params, ys, _ = d2
    q = params.centers.shape[0]
    scaled = params._replace(change_scale=1.0 + np.linspace(0.0, 2.0, 2 * q).reshape(q, 2))
    for spec in (est.joint_ukf(SoftmaxWeights()),
                 est.dual_ukf(LinearInterpWeights(), options=MKFOptions(param_noise="sensor", sensitivity="recurrent"))):
        out, _ = compare(spec, scaled, ys, sensitive=isinstance(spec.weights, SoftmaxWeights))
        nominal = est.engine.run(spec, params, ys, engine="numba", threads=1)
        assert np.abs(out.p_var - nominal.p_var).max() > 1e-9, spec.id  # the scale changed when it fires
    # and p's variance calibration (q, d) (AdaptiveParams.p_var_scale): blended geometrically per component, the
    # reported variance only
    calibrated = scaled._replace(p_var_scale=np.exp(np.linspace(-1.5, 1.5, 2 * q)).reshape(q, 2))
    for spec in (est.joint_ukf(LinearInterpWeights()), est.dual_ukf(LinearInterpWeights())):
        out, _ = compare(spec, calibrated, ys)
        plain = est.engine.run(spec, scaled, ys, engine="numba", threads=1)
        np.testing.assert_array_equal(out.p, plain.p)
        assert np.abs(out.p_var - plain.p_var).max() > 1e-9, spec.id
