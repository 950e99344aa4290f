"""Time-dependent parameters: the schedule p(t), the Burgers solver with p(t), the per-step truth in a TrajectorySet."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from dualest.data import TrajectorySet, load_trajectories, save_trajectories
from dualest.data.files import to_dataset
from dualest.errors import CorruptDataError, DataError
from dualest.schedule import Schedule
from dualest.systems.burgers import BurgersConfig, coefficients, grid, phase, simulate, simulate_batch

CFG = BurgersConfig()


def _u0():
    x = grid(CFG)
    return np.sin(2 * np.pi * x) + 0.3 * np.cos(4 * np.pi * x)


# ---------------------------------------------------------------------- the schedule


def test_constant_schedule():
    s = Schedule.constant(0.4)
    np.testing.assert_array_equal(s(np.array([-1e9, -1.0, 0.0, 3.0, 1e9])), 0.4)
    assert s(2.0) == 0.4 and isinstance(s(2.0), float)
    assert s.integral(-2.0, 3.0) == pytest.approx(2.0)
    assert s.is_constant


def test_jump_is_right_continuous_and_constant_outside():
    s = Schedule.jump(0.3, 0.7, at=5.0)
    t = np.array([-10.0, 4.999999, 5.0, 5.000001, 50.0])
    np.testing.assert_array_equal(s(t), [0.3, 0.3, 0.7, 0.7, 0.7])
    assert s.integral(0.0, 10.0) == pytest.approx(5 * 0.3 + 5 * 0.7, rel=1e-15)
    assert s.integral(10.0, 0.0) == pytest.approx(-(5 * 0.3 + 5 * 0.7), rel=1e-15)  # signed
    assert not s.is_constant


def test_ramp():
    s = Schedule.ramp(0.2, 0.01, start=10.0, stop=50.0)
    np.testing.assert_allclose(s(np.array([0.0, 10.0, 30.0, 50.0, 80.0])), [0.2, 0.2, 0.4, 0.6, 0.6], rtol=1e-15)
    assert s.integral(0.0, 60.0) == pytest.approx(10 * 0.2 + 40 * 0.4 + 10 * 0.6, rel=1e-14)


def test_sinusoid_is_close_to_the_sine_and_constant_outside():
    s = Schedule.sinusoid(0.5, 0.2, period=40.0, stop=80.0)
    t = np.linspace(0, 80, 1001)
    err = np.abs(s(t) - (0.5 + 0.2 * np.sin(2 * np.pi * t / 40.0))).max()
    assert err <= 0.2 * (np.pi / 256) ** 2 / 2 * 1.01
    assert s(-5.0) == 0.5
    assert s(100.0) == pytest.approx(s(80.0))


def test_schedule_rejects_bad_tables():
    with pytest.raises(ValueError, match="nondecreasing"):
        Schedule([0.0, 2.0, 1.0], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="at most two"):
        Schedule([1.0, 1.0, 1.0], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="finite"):
        Schedule([0.0, 1.0], [0.1, np.nan])
    with pytest.raises(ValueError, match="as many times"):
        Schedule([0.0, 1.0], [0.1])


def test_integral_against_fine_quadrature():
    s = Schedule([-3.0, 1.0, 2.5, 2.5, 7.0, 7.2], [0.1, 0.9, 0.4, 0.8, 0.0, 0.55])
    for a, b in ((-10.0, 20.0), (0.3, 2.6), (2.5, 7.1), (8.0, 9.0), (1.7, -4.0)):
        ref, _ = quad(s, min(a, b), max(a, b), points=s.times, limit=200)  # Gauss-Kronrod: exact per linear piece
        ref = ref if a <= b else -ref
        assert abs(s.integral(a, b) - ref) <= 1e-13 * max(1.0, abs(ref)), (a, b)


def test_forcing_phase_is_the_integral_of_omega():
    s = Schedule.jump(0.3, 0.7, at=20.0)
    t = np.array([0.0, 10.0, 20.0, 35.0])
    w0, w1 = coefficients(CFG, 0.3)[1], coefficients(CFG, 0.7)[1]
    want = np.where(t < 20, w0 * t, w0 * 20 + w1 * (t - 20))
    np.testing.assert_allclose(phase(CFG, s, t), want, rtol=1e-15, atol=1e-13)
    np.testing.assert_allclose(phase(CFG, Schedule.constant(0.4), t), phase(CFG, 0.4, t), rtol=1e-15)


# ---------------------------------------------------------------------- Burgers with p(t)


@pytest.mark.parametrize("t0", [0.0, 37.3])
def test_constant_schedule_simulates_like_the_scalar_p(t0):
    a = np.asarray(simulate(CFG, 0.4, _u0(), 101, t0=t0))
    b = np.asarray(simulate(CFG, Schedule.constant(0.4), _u0(), 101, t0=t0))
    assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()  # measured 9e-14 over 5 time units


def test_batch_of_schedules_matches_single_runs():
    scheds = [Schedule.jump(0.2, 0.6, at=1.0), 0.5, Schedule.ramp(0.1, 0.2, 0.5, 2.0)]
    u0s = np.stack([_u0(), 0.5 * _u0(), -_u0()])
    batch = np.asarray(simulate_batch(CFG, scheds, u0s, 41, t0s=[0.0, 0.3, 0.0]))
    for i, (q, t0) in enumerate(zip(scheds, (0.0, 0.3, 0.0))):
        one = np.asarray(simulate(CFG, Schedule.of(q), u0s[i], 41, t0=t0))
        np.testing.assert_allclose(batch[i], one, rtol=0, atol=1e-12)


def test_a_jump_inside_an_rk_step_warns():
    with pytest.warns(UserWarning, match="inside an RK step"):
        simulate(CFG, Schedule.jump(0.2, 0.6, 0.0013), _u0(), 3)
    with pytest.warns(UserWarning, match="schedule 1 jumps"):
        simulate_batch(CFG, [0.3, Schedule.jump(0.2, 0.6, 0.0013)], np.stack([_u0(), _u0()]), 3)


def test_schedule_values_outside_the_range_are_refused():
    with pytest.raises(ValueError, match="schedule"):
        simulate(CFG, Schedule.jump(0.5, 1.2, 1.0), _u0(), 3)


@pytest.fixture(scope="module")
def jump_run():
    """A jump 0.3 -> 0.7 at t = 20 (400 snapshots), then 20 time units more."""
    at, n = 20.0, 400
    s = Schedule.jump(0.3, 0.7, at)
    return s, at, n, np.asarray(simulate(CFG, s, _u0(), 2 * n + 1))


def test_jump_is_a_clean_switch(jump_run):
    s, at, n, u = jump_run
    before = np.asarray(simulate(CFG, 0.3, _u0(), n + 1))
    np.testing.assert_allclose(u[: n + 1], before, rtol=0, atol=1e-12 * np.abs(before).max())
    # after the jump: the p = 0.7 equation from u(20), its forcing phase continued (phi(20) = omega(0.3) 20)
    t_shift = phase(CFG, s, at) / coefficients(CFG, 0.7)[1]
    after = np.asarray(simulate(CFG, 0.7, u[n], n + 1, t0=t_shift))
    assert np.abs(after - u[n:]).max() <= 1e-11 * np.abs(u).max()  # measured 9e-14
    # so u is continuous: the p = 0.3 solution up to and at t = 20, the p = 0.7 one from that state on


def test_after_a_jump_the_attractor_of_the_new_p_is_reached(jump_run):
    """Measured: 2e-7 of max|u| 5 time units after the jump, 1e-13 from 10 on (the attractor forgets u(20))."""
    s, at, n, u = jump_run
    t_shift = phase(CFG, s, at) / coefficients(CFG, 0.7)[1]
    fresh = np.asarray(simulate(CFG, 0.7, np.zeros(CFG.n), n + 1, t0=t_shift))  # another initial condition
    err = np.abs(fresh - u[n:]).max(axis=1) / np.abs(u[n:]).max()
    assert err[0] > 0.1
    assert err[200:].max() <= 1e-9
    # without the phase offset the forcing is shifted in x, and so is the attractor: no agreement
    naive = np.asarray(simulate(CFG, 0.7, np.zeros(CFG.n), n + 1, t0=at))
    assert np.abs(naive[-1] - u[-1]).max() / np.abs(u).max() > 0.1


# ---------------------------------------------------------------------- the container


def _set(series=None, params=None, n_traj=2, n_time=6):
    rng = np.random.default_rng(0)
    snaps = rng.standard_normal((n_traj, n_time, 8))
    if params is None:
        params = series[:, 0] if series is not None else np.linspace(0.2, 0.8, n_traj)
    return TrajectorySet(snaps, params, 0.5, {"x": np.arange(8.0)}, t0=1.0, param_series=series)


def _series(n_traj=2, n_time=6):
    t = 1.0 + 0.5 * np.arange(n_time)
    return np.stack([Schedule.jump(0.3, 0.7, 2.0)(t), np.full(n_time, 0.5)])[:n_traj]


def test_series_is_validated_with_clear_messages():
    with pytest.raises(DataError, match=r"shape \(trajectory, time\) = \(2, 6\)"):
        _set(np.zeros((2, 5)), params=[0.0, 0.0])
    bad = _series()
    bad[1, 3] = np.nan
    with pytest.raises(DataError, match="trajectory 1, snapshot 3"):
        _set(bad)
    with pytest.raises(DataError, match=r"param_series\[0, 0\]"):
        _set(_series(), params=[0.7, 0.5])


def test_series_follows_select_and_window():
    ts = _set(_series())
    np.testing.assert_array_equal(ts.varying, [True, False])
    one = ts.select([1])
    np.testing.assert_array_equal(one.param_series, _series()[[1]])
    assert not one.varying.any()
    one.require_constant("the fit")
    with pytest.raises(DataError, match="trajectories 0 have a time-varying"):
        ts.require_constant("the fit")
    w = ts.window(3, 3)
    np.testing.assert_array_equal(w.param_series, _series()[:, 3:6])
    np.testing.assert_array_equal(w.params, [0.7, 0.5])  # the value at the window's first snapshot
    assert ts.params[0] == 0.3
    plain = _set()
    assert plain.param_series is None and not plain.varying.any()
    np.testing.assert_array_equal(plain.true_params, np.repeat(plain.params[:, None], 6, axis=1))
    np.testing.assert_array_equal(plain.window(2, 3).params, plain.params)


def test_series_file_round_trip(tmp_path):
    ts = _set(_series())
    path = save_trajectories(ts, tmp_path / "drift.nc")
    back = load_trajectories(path)
    np.testing.assert_array_equal(back.param_series, ts.param_series)
    np.testing.assert_array_equal(back.params, ts.params)
    ds, _ = to_dataset(ts)
    assert ds.attrs["format"] == "dualest.TrajectorySet/3"
    assert ds.attrs["param_series_sha256"]
    # a set without a series keeps the /2 layout and loads without one
    plain = _set()
    assert to_dataset(plain)[0].attrs["format"] == "dualest.TrajectorySet/2"
    assert load_trajectories(save_trajectories(plain, tmp_path / "plain.nc")).param_series is None


def test_series_checksum_is_verified(tmp_path):
    import xarray as xr

    ts = _set(_series())
    ds, _ = to_dataset(ts)
    bad = np.array(ds["param_series"].values)
    bad[0, 1] = 0.31  # corrupt the series only
    ds["param_series"] = (("trajectory", "time"), bad)
    ds.to_netcdf(tmp_path / "bad.nc", engine="h5netcdf")
    with pytest.raises(CorruptDataError, match="param_series"):
        load_trajectories(tmp_path / "bad.nc")
    assert xr  # xarray is the file layer's own dependency


def test_series_from_xarray():
    ts = _set(_series())
    ds, _ = to_dataset(ts)
    ds = ds.drop_attrs() if hasattr(ds, "drop_attrs") else ds.assign_attrs(format="mine")
    back = TrajectorySet.from_xarray(ds, "snapshots")
    np.testing.assert_array_equal(back.param_series, ts.param_series)
    assert "param_series" not in back.coords
    da = ts.unflatten(ts.snapshots)
    np.testing.assert_array_equal(da.coords["param_series"].values, ts.param_series)
    assert "param_series" not in _set().unflatten(_set().snapshots).coords
    np.testing.assert_array_equal(TrajectorySet.from_xarray(da).param_series, ts.param_series)  # and back
    no_param = ds.drop_vars("param")
    np.testing.assert_array_equal(TrajectorySet.from_xarray(no_param, "snapshots").params, [0.3, 0.5])


def test_a_simulated_jump_trajectory_carries_its_truth():
    s = Schedule.jump(0.3, 0.7, at=1.0)
    u = np.asarray(simulate(CFG, s, _u0(), 41))
    times = CFG.dt * np.arange(41)
    ts = TrajectorySet(u[None], [s(0.0)], CFG.dt, {"x": grid(CFG)}, param_series=s(times)[None],
                       provenance={"schedule": s.to_dict()})
    assert ts.varying[0] and ts.true_params[0, 19] == 0.3 and ts.true_params[0, 20] == 0.7
    assert math.isclose(ts.true_params[0, -1], 0.7)


def test_lawson_step_varying_is_exact_for_the_linear_part_and_matches_the_constant_step():
    import jax.numpy as jnp

    from dualest.systems.timestepping import RK5_DORMAND_PRINCE, integrate, lawson_step, lawson_step_varying

    lam = jnp.array([-1.0, -30.0 + 2j, 0.5])
    zero = lambda u, t: jnp.zeros_like(u)  # noqa: E731
    # L(t) = lam (1 + t): exp(lam (t + t^2 / 2)) exactly, whatever the step
    step = lawson_step_varying(RK5_DORMAND_PRINCE, lambda t, s: lam * (s + ((t + s) ** 2 - t**2) / 2), zero, 0.1)
    out = integrate(step, jnp.ones(3, dtype=complex), 0.0, 0.1, 20, 20)[-1]
    np.testing.assert_allclose(np.asarray(out), np.exp(np.asarray(lam) * (2.0 + 2.0)), rtol=1e-13)
    # constant L with a nonlinear part: the same as lawson_step to round-off
    N = lambda u, t: -(u**2) + jnp.cos(t)  # noqa: E731
    a = integrate(lawson_step(RK5_DORMAND_PRINCE, lam, N, 0.01), jnp.full(3, 0.3 + 0j), 0.2, 0.01, 50, 10)
    b = integrate(lawson_step_varying(RK5_DORMAND_PRINCE, lambda t, s: lam * s, N, 0.01), jnp.full(3, 0.3 + 0j),
                  0.2, 0.01, 50, 10)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-13, atol=1e-15)


def test_a_training_set_with_a_time_varying_parameter_is_refused_by_the_fit():
    """The ROM fit takes each trajectory as the node of its one parameter: a set whose parameter changes along a
    trajectory is refused, naming it; a series that stays constant is accepted and fits as the scalars do."""
    import pytest

    from dualest.data import TrajectorySet
    from dualest.errors import DataError
    from dualest.rom import fit_models

    rng = np.random.default_rng(0)
    Z = rng.standard_normal((3, 40, 12))
    series = np.repeat(np.array([[0.2], [0.5], [0.8]]), 40, axis=1)
    const = TrajectorySet(Z, [0.2, 0.5, 0.8], 0.1, param_series=series)
    ref = fit_models(TrajectorySet(Z, [0.2, 0.5, 0.8], 0.1), 3)
    np.testing.assert_array_equal(fit_models(const, 3).polytopic.operators, ref.polytopic.operators)
    moving = series.copy()
    moving[1, 20:] = 0.6
    with pytest.raises(DataError, match=r"trajectories 1 have a time-varying one"):
        fit_models(TrajectorySet(Z, [0.2, 0.5, 0.8], 0.1, param_series=moving), 3)
