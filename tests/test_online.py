"""Online step API: step-by-step equality with the batch filters, purity, input validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import online
from dualest.estimators import numba as nb
from dualest.errors import ConfigError, DataError
from dualest.rom import SoftmaxWeights

from test_numba_equivalence import assert_close, random_problem

W = SoftmaxWeights(1e-2)


def cases():
    params, ys = random_problem(42, r=6, m=3, T=80)
    kp = est.KFParams(params.operators[2], params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(0.7))
    return [
        (est.rrom_kf(), kp, ys),
        (est.known_p_kf(W), kp, ys),
        (est.joint_ukf(W), params, ys),
        (est.dual_ukf(W), params, ys),
        (est.dual_ukf(W, options=est.MKFOptions(param_noise="sensor")), params, ys),
    ]


def carry_gaussian(carry, engine):
    """(mean, cov) of the state part of a carry, as NumPy."""
    if engine == "numba":
        return np.asarray(carry[0][0]), np.asarray(carry[1][0])
    if isinstance(carry, est.JointCarry):
        return np.asarray(carry.belief.mean), np.asarray(carry.belief.cov)
    if isinstance(carry, est.DualCarry):
        return np.asarray(carry.state.mean), np.asarray(carry.state.cov)
    return np.asarray(carry.mean), np.asarray(carry.cov)


@pytest.mark.parametrize("engine", ["numba", "jax"])
@pytest.mark.parametrize("case", range(5))
def test_online_steps_equal_the_batch_filter_step_by_step(case, engine):
    spec, params, ys = cases()[case]
    e = est.build(spec)
    batch = e.filter(params, jnp.asarray(ys))
    jstep = jax.jit(lambda c, y: e.step(params, c, y))
    ref_carry = e.init(params)
    state = online.init(spec, params, engine=engine)
    assert state.k == -1 and state.filter.spec == spec
    for k, y in enumerate(ys):
        state, out = online.step(state, y)
        ref_carry, _ = jstep(ref_carry, jnp.asarray(y))
        assert state.k == k
        for f in est.Estimate._fields:
            assert_close(getattr(out, f), getattr(batch, f)[k], 1e-9, f"step {k} {f}")
        mean, cov = carry_gaussian(state.carry, engine)
        rmean, rcov = carry_gaussian(ref_carry, "jax")
        assert_close(mean, rmean, 1e-9, f"step {k} mean")
        assert_close(cov, rcov, 1e-9, f"step {k} cov")


def test_step_is_pure_and_a_state_can_be_replayed():
    spec, params, ys = cases()[2]
    s0 = online.init(spec, params)
    s1, o1 = online.step(s0, ys[0])
    snapshot = [a.copy() for a in s1.carry]
    s2, o2 = online.step(s1, ys[1])
    s2b, o2b = online.step(s1, ys[1])  # replay from the same state
    for a, b in zip(snapshot, s1.carry):
        np.testing.assert_array_equal(a, b)  # s1 untouched by stepping from it
    np.testing.assert_array_equal(o2.x, o2b.x)
    assert o2.p == o2b.p


def test_missing_values_are_allowed_bad_values_are_clear_errors():
    spec, params, ys = cases()[3]
    s = online.init(spec, params)
    s, out = online.step(s, [np.nan, 0.1, np.nan])
    assert out.n_reported == 1
    s, out = online.step(s, [np.nan] * 3)  # nothing reported: a pure prediction
    assert out.n_reported == 0 and out.nis == 0.0
    with pytest.raises(DataError, match=r"expected shape \(3,\)"):
        online.step(s, [0.1, 0.2])
    with pytest.raises(DataError, match=r"expected shape \(3,\)"):
        online.step(s, np.zeros((3, 1)))
    with pytest.raises(DataError, match="infinite value at sensor 1"):
        online.step(s, [0.0, np.inf, 0.0])
    with pytest.raises(DataError, match="numeric"):
        online.step(s, ["a", "b", "c"])
    with pytest.raises(ConfigError, match="engine"):
        online.init(spec, params, engine="gpu")
    with pytest.raises(DataError, match="params.H"):
        online.init(spec, params._replace(H=jnp.ones((3, 2))))


def test_online_steps_continue_a_compiled_batch_run():
    """Stepping on from the final carry of a compiled batch run of the same spec continues that run."""
    spec, params, ys = cases()[2]
    prep = est.engine.prepare(spec, params, batch=1)
    full = nb.run(prep, ys[None], threads=1).estimates
    head = nb.run(prep, ys[None, :50], threads=1)
    state = online.init(spec, params)._replace(carry=(head.final.mean, head.final.cov), k=49)
    for k in range(50, len(ys)):
        state, out = online.step(state, ys[k])
        np.testing.assert_allclose(out.x, full.x[0, k], rtol=0, atol=1e-12)
