"""A parameter that changes (``AdaptiveParams.p_changes``) in the compiled jKF and mKF.

Oracle: the JAX reference (:func:`dualest.estimators.jax_engine.change_inflation`, ``change_drift``) on a
small polytopic problem whose p jumps mid-run, so that the inflation of p's variance fires; the carries'
drift continues a run exactly, is left alone by a step without sensors, and is unused when p is constant.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import online
from dualest.errors import DataError
from dualest.estimators import numba as nb
from dualest.rom import LinearInterpWeights, SoftmaxWeights

from test_numba_equivalence import SCHEMES, TOL, assert_close, compare, jax_run, numba_run

T, T_JUMP, P_BEFORE, P_AFTER = 400, 200, 0.5, 1.5


def _rot(t):
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def jump_problem(seed=0, missing=0.1):
    """r = 4, m = 3, q = 3 (two rotations per local operator, their angles in p); p jumps from 0.5 to 1.5 at
    step 200; 10 % missing values and two steps without any sensor (5 and 210).  ``p_changes`` 1."""
    rng = np.random.default_rng(seed)
    r, m, q = 4, 3, 3
    ops = np.zeros((q, r, r))
    for j in range(q):
        ops[j, :2, :2] = 0.97 * _rot(0.2 + 0.3 * j)
        ops[j, 2:, 2:] = 0.9 * _rot(0.5 - 0.2 * j)
    H = rng.standard_normal((m, r))
    params = est.AdaptiveParams(
        operators=jnp.asarray(ops), centers=jnp.asarray([0.0, 1.0, 2.0]), Q=1e-2 * jnp.eye(r), H=jnp.asarray(H),
        R=1e-3 * jnp.eye(m), m0=jnp.zeros(r), P0=jnp.eye(r), p0=jnp.asarray(1.0), p_var0=jnp.asarray(1 / 3),
        q_p=jnp.asarray(1e-6), p_changes=jnp.asarray(1.0),
    )
    A = [np.asarray(est.polytopic_operator(params, LinearInterpWeights(), p)) for p in (P_BEFORE, P_AFTER)]
    x = rng.standard_normal(r)
    ys = np.empty((T, m))
    for k in range(T):
        x = A[k >= T_JUMP] @ x + 0.1 * rng.standard_normal(r)
        ys[k] = H @ x + np.sqrt(1e-3) * rng.standard_normal(m)
    ys[rng.random(ys.shape) < missing] = np.nan
    ys[[5, T_JUMP + 10]] = np.nan
    return params, ys


SPECS = {
    "jkf": est.joint_ukf(SoftmaxWeights(1e-2)),
    "jkf-linear": est.joint_ukf(LinearInterpWeights(), SCHEMES[1]),
    "mkf": est.dual_ukf(SoftmaxWeights(1e-2)),
    "mkf-sensor": est.dual_ukf(LinearInterpWeights(), SCHEMES[1], est.MKFOptions(param_noise="sensor")),
    "mkf-recurrent": est.dual_ukf(SoftmaxWeights(1e-2), options=est.MKFOptions(sensitivity="recurrent")),
}


DRIFT_TOL = 1e-7
"""The drift divides a correction by the square root of a variance drop, which loses the digits the drop cancels
(a drop of 1e-8 of the variance: ~1e-9 absolute), so it is compared more loosely than the estimates."""


def drift_of(carry):
    """The drift of a compiled jKF / mKF carry (one row)."""
    return float(carry.drift[0, 0]) if isinstance(carry, nb.JKFCarry) else float(carry.param[0, 2])


@pytest.mark.parametrize("name", list(SPECS))
def test_compiled_filters_follow_a_jump_as_the_jax_reference(name):
    params, ys = jump_problem(seed=1)
    out, _ = compare(SPECS[name], params, ys)  # estimates and final carry to 1e-9
    final, _ = jax_run(SPECS[name], params, ys)
    assert_close(drift_of(numba_run(SPECS[name], params, ys).final), float(final.drift), DRIFT_TOL, "final drift")
    # the inflation fired: p's variance rose well above its converged value after the jump
    cap = est.spec.CHANGE_MAX_STD**2 * float(params.p_var0)  # the largest variance the inflation makes
    assert np.max(out.p_var[T_JUMP:]) > min(5 * out.p_var[T_JUMP - 1], 0.9 * cap)
    const = numba_run(SPECS[name], params._replace(p_changes=jnp.asarray(0.0)), ys).estimates
    err, err_const = np.mean(np.abs(out.p[-100:] - P_AFTER)), np.mean(np.abs(const.p[0, -100:] - P_AFTER))
    if name.startswith("jkf"):  # p followed the jump, which it does not without the inflation
        assert err < 0.1 < err_const
    else:  # the mKF sees p through one model step: with p's std capped at CHANGE_MAX_STD of the prior's it
        # stalls on this jump of half the range (docs/design.md), but is never pushed further off
        assert err <= err_const + 0.05


@pytest.mark.parametrize("name", ["jkf", "mkf-recurrent"])
def test_with_a_constant_p_the_drift_is_kept_but_unused(name):
    params, ys = jump_problem(seed=2)
    prep = est.engine.prepare(SPECS[name], params._replace(p_changes=jnp.asarray(0.0)), batch=1)
    head = nb.run(prep, ys[None, :T_JUMP + 40], threads=1)
    assert abs(drift_of(head.final)) > 0.1  # the corrections after the jump run one way
    tail = nb.run(prep, ys[None, T_JUMP + 40:], carry=head.final, threads=1)
    other = head.final._replace(drift=np.full((1, 1), 50.0)) if name == "jkf" else \
        head.final._replace(param=head.final.param * [1.0, 1.0, -50.0])
    tail2 = nb.run(prep, ys[None, T_JUMP + 40:], carry=other, threads=1)
    for f in est.Estimate._fields:
        np.testing.assert_array_equal(getattr(tail2.estimates, f), getattr(tail.estimates, f), err_msg=f)


@pytest.mark.parametrize("name", ["jkf", "mkf", "mkf-recurrent"])
def test_a_final_carry_continues_a_run_exactly(name):
    params, ys = jump_problem(seed=0)
    prep = est.engine.prepare(SPECS[name], params, batch=1)
    T1 = T_JUMP + 15  # mid-inflation: the drift matters
    full = nb.run(prep, ys[None], threads=1)
    head = nb.run(prep, ys[None, :T1], threads=1)
    tail = nb.run(prep, ys[None, T1:], carry=head.final, threads=1)
    for f in est.Estimate._fields:
        np.testing.assert_array_equal(getattr(tail.estimates, f)[0], getattr(full.estimates, f)[0, T1:], err_msg=f)
    for a, b in zip(tail.final, full.final):
        np.testing.assert_array_equal(a, b)
    # one step at a time from the same carry: the same numbers
    carry = head.final
    for k in range(T1, T1 + 30):
        carry, e = nb.step(prep, carry, ys[k])
        assert e.p == full.estimates.p[0, k] and e.p_var == full.estimates.p_var[0, k]
    # the drift is part of the state: without it (zero, as a carry of the old layout), the run differs
    zero = head.final._replace(drift=np.zeros((1, 1))) if name == "jkf" else \
        head.final._replace(param=head.final.param * [1.0, 1.0, 0.0])
    assert drift_of(head.final) != 0.0
    assert not np.array_equal(nb.run(prep, ys[None, T1:], carry=zero, threads=1).estimates.p, tail.estimates.p)


@pytest.mark.parametrize("engine", ["numba", "jax"])
@pytest.mark.parametrize("name", ["jkf", "mkf-recurrent"])
def test_online_steps_equal_the_batch_filter_when_p_changes(name, engine):
    params, ys = jump_problem(seed=3)
    ys = ys[: T_JUMP + 60]
    spec = SPECS[name]
    e = est.build(spec)
    batch = e.filter(params, jnp.asarray(ys))
    jstep = jax.jit(lambda c, y: e.step(params, c, y))
    ref = e.init(params)
    state = online.init(spec, params, engine=engine)
    for k, y in enumerate(ys):
        state, out = online.step(state, y)
        ref, _ = jstep(ref, jnp.asarray(y))
        for f in est.Estimate._fields:
            assert_close(getattr(out, f), getattr(batch, f)[k], TOL, f"step {k} {f}")
        drift = drift_of(state.carry) if engine == "numba" else float(state.carry.drift)
        assert_close(drift, float(ref.drift), DRIFT_TOL, f"step {k} drift")
    assert np.max(batch.p_var[T_JUMP:]) > 30 * batch.p_var[T_JUMP - 1]  # the inflation fired


@pytest.mark.parametrize("name", ["jkf", "mkf"])
def test_a_step_without_sensors_leaves_the_drift_alone(name):
    params, ys = jump_problem(seed=0)
    prep = est.engine.prepare(SPECS[name], params, batch=1)
    carry = nb.run(prep, ys[None, :T_JUMP + 15], threads=1).final
    d = drift_of(carry)
    assert abs(d) > 0.1
    new, e = nb.step(prep, carry, np.full(3, np.nan))
    assert e.n_reported == 0 and drift_of(new) == d
    partial = np.array([np.nan, 0.5, -0.5])  # one sensor missing: the drift moves
    new, e = nb.step(prep, carry, partial)
    assert e.n_reported == 2 and drift_of(new) != d


def test_a_carry_without_its_drift_starts_at_zero_and_a_bad_drift_is_a_clear_error():
    params, ys = jump_problem(seed=0)
    jkf = est.engine.prepare(SPECS["jkf"], params, batch=1)
    mkf = est.engine.prepare(SPECS["mkf"], params, batch=1)
    ref_j = nb.run(jkf, ys[None, :20], threads=1)
    ref_m = nb.run(mkf, ys[None, :20], threads=1)
    c = nb.init_carry(jkf)
    assert isinstance(c, nb.JKFCarry) and c.drift.shape == (1, 1) and c.drift[0, 0] == 0.0
    got = nb.run(jkf, ys[None, :20], carry=(c.mean, c.cov), threads=1)
    np.testing.assert_array_equal(got.estimates.p, ref_j.estimates.p)
    got = nb.run(jkf, ys[None, :20], carry=(c.mean, c.cov, np.zeros(1)), threads=1)
    np.testing.assert_array_equal(got.estimates.p, ref_j.estimates.p)
    cm = nb.init_carry(mkf)
    assert cm.param.shape == (1, 3) and cm.param[0, 2] == 0.0
    got = nb.run(mkf, ys[None, :20], carry=(cm.mean, cm.cov, cm.param[:, :2]), threads=1)
    np.testing.assert_array_equal(got.estimates.p, ref_m.estimates.p)
    with pytest.raises(DataError, match=r"drift must be \(1 or 1, 1\)"):
        nb.run(jkf, ys[None], carry=(c.mean, c.cov, np.zeros((1, 2))))
    with pytest.raises(DataError, match=r"\(mean, cov, drift\)"):
        nb.run(jkf, ys[None], carry=(c.mean,))
    with pytest.raises(DataError, match=r"\[p, var p, drift\]"):
        nb.run(mkf, ys[None], carry=(cm.mean, cm.cov, np.zeros((1, 4))))
    # the fast path of step() checks the drift like the other arrays: a Fortran-ordered or 1-D one is converted
    new, _ = nb.step(jkf, nb.JKFCarry(c.mean, c.cov, np.zeros(1)), ys[0])
    np.testing.assert_array_equal(new.mean[0, 0], ref_j.estimates.p[0, 0])


SCALED = (3.0, 1.0, 1.5)  # the change test's null at the three nodes (AdaptiveParams.change_scale)


@pytest.mark.parametrize("name", ["jkf", "jkf-linear", "mkf", "mkf-recurrent"])
def test_compiled_filters_take_the_change_tests_scaled_null_as_the_jax_reference(name):
    params, ys = jump_problem(seed=1)
    scaled = params._replace(change_scale=jnp.asarray(SCALED))
    out, _ = compare(SPECS[name], scaled, ys)  # estimates and final carry to 1e-9
    final, _ = jax_run(SPECS[name], scaled, ys)
    assert_close(drift_of(numba_run(SPECS[name], scaled, ys).final), float(final.drift), DRIFT_TOL, "final drift")
    nominal = numba_run(SPECS[name], params, ys).estimates
    assert not np.array_equal(out.p, nominal.p[0])  # the scale changed when the inflation fires


@pytest.mark.parametrize("name", ["jkf", "mkf-recurrent"])
def test_compiled_filters_take_the_variance_calibration_as_the_jax_reference(name):
    """``AdaptiveParams.p_var_scale`` per node: the reported variance of p is the JAX reference's, and the filter
    itself (its p-hat) is the uncalibrated one's, bit for bit."""
    params, ys = jump_problem(seed=1)
    out, _ = compare(SPECS[name], params._replace(p_var_scale=jnp.asarray(SCALED)), ys)
    nominal = numba_run(SPECS[name], params, ys).estimates
    np.testing.assert_array_equal(out.p, nominal.p[0])
    assert np.abs(out.p_var - nominal.p_var[0]).max() > 1e-6


@pytest.mark.parametrize("engine", ["numba", "jax"])
@pytest.mark.parametrize("name", ["jkf", "mkf"])
def test_a_null_wide_enough_is_the_constant_p_filter(name, engine):
    """With the threshold scaled far above the statistic the inflation never fires: the filter is the constant-p
    one, bit for bit on the compiled engine, to round-off on the JAX one."""
    params, ys = jump_problem(seed=1)
    run = (lambda p: numba_run(SPECS[name], p, ys).estimates) if engine == "numba" else \
        (lambda p: jax_run(SPECS[name], p, ys)[1])
    wide = run(params._replace(change_scale=jnp.asarray(1e6)))
    const = run(params._replace(p_changes=jnp.asarray(0.0)))
    for f in ("x", "p", "p_var"):
        np.testing.assert_allclose(np.asarray(getattr(wide, f)), np.asarray(getattr(const, f)), rtol=0, atol=1e-12,
                                   err_msg=f)
    assert not np.allclose(np.asarray(run(params).p), np.asarray(const.p), atol=1e-3)  # nominal: it fires


@pytest.mark.parametrize("name", ["jkf", "mkf-recurrent"])
def test_the_change_statistic_follows_from_the_estimates(name):
    """:func:`change_statistic` on a constant-p filter's estimates is the running mean the filter kept (its final
    carry's drift), at every step of a run with a jump and steps without sensors."""
    params, ys = jump_problem(seed=2)
    const = params._replace(p_changes=jnp.asarray(0.0))
    final, ref = jax_run(SPECS[name], const, ys)
    z = np.asarray(est.jax_engine.change_statistic(ref.p, ref.p_var, ref.n_reported, const.p0, const.p_var0,
                                                   const.q_p))
    assert_close(z[-1], float(final.drift), DRIFT_TOL, "final drift")
    head, _ = jax_run(SPECS[name], const, ys[: T_JUMP + 20])
    assert_close(z[T_JUMP + 19], float(head.drift), DRIFT_TOL, "drift after the jump")
    assert abs(z[T_JUMP + 19]) > 0.1  # it moved: the corrections after the jump run one way


def test_a_bad_change_scale_or_calibration_is_a_clear_error():
    params, ys = jump_problem(seed=0)
    for name in ("change_scale", "p_var_scale"):
        for bad in ([1.0, 2.0], [1.0, -1.0, 1.0], [1.0, np.nan, 1.0]):
            with pytest.raises(DataError, match=name):
                numba_run(SPECS["jkf"], params._replace(**{name: jnp.asarray(bad)}), ys)
