"""Oracle tests for the forced Burgers full-order model.

Oracles: observed temporal order 5; an independent integrator (scipy DOP853
on the numpy semi-discrete right-hand side); closed-form solutions (linear
forced heat equation, Cole-Hopf solution of unforced Burgers); exact mean
conservation; the semigroup property in time (t0 handling); vmap/batch
consistency; and input validation.
"""

from __future__ import annotations

import dataclasses
import math

import dualest  # noqa: F401  (enables float64)
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dualest.systems.burgers import (
    BurgersConfig,
    _fourier_system,
    coefficients,
    dealias_mask,
    grid,
    project,
    semidiscrete_rhs,
    simulate,
    simulate_batch,
    wavenumbers,
)

CFG = BurgersConfig()
X = grid(CFG)


def _smooth_u0(cfg: BurgersConfig = CFG) -> np.ndarray:
    x = grid(cfg)
    return 0.5 * np.sin(2 * np.pi * x) + 0.3 * np.cos(4 * np.pi * x)


def _rel(a, b) -> np.ndarray:
    """Relative L2 error per snapshot (rows)."""
    a, b = np.asarray(a), np.asarray(b)
    return np.linalg.norm(a - b, axis=-1) / np.linalg.norm(b, axis=-1)


# --------------------------------------------------------------------------- discretisation


def test_grid_modes_and_coefficients():
    assert X.shape == (256,)
    np.testing.assert_allclose(np.diff(X), 1 / 256)
    assert X[0] == 0.0 and X[-1] < 1.0
    mask = dealias_mask(CFG)
    assert mask.shape == (129,) and mask.sum() == 86 and mask[85] == 1 and mask[86] == 0 and mask[-1] == 0
    np.testing.assert_allclose(wavenumbers(CFG)[1], 2 * np.pi)
    assert coefficients(CFG, 0.0) == (0.01, 0.2 * math.pi)
    np.testing.assert_allclose(coefficients(CFG, 1.0), (0.1, 0.4 * math.pi))
    np.testing.assert_allclose(coefficients(CFG, 0.5), (0.055, 0.3 * math.pi))


def test_numpy_rhs_forcing_is_the_physical_forcing():
    for p, t in [(0.0, 0.0), (0.3, 1.7), (1.0, 12.4)]:
        _, omega = coefficients(CFG, p)
        f = semidiscrete_rhs(CFG, p)(t, np.zeros(CFG.n))
        np.testing.assert_allclose(f, 2.0 * np.sin(omega * t - 2 * np.pi * X), atol=1e-13)


def test_numpy_rhs_equals_jax_fourier_system():
    """Two codings of the semi-discrete system (numpy physical space / JAX Fourier space, exact forcing mode)."""
    rng = np.random.default_rng(1)
    u = np.asarray(project(CFG, rng.normal(size=CFG.n)))
    for p, t in [(0.0, 0.4), (0.7, 3.3)]:
        L, N = _fourier_system(CFG, p)
        uh = jnp.fft.rfft(u)
        jax_rhs = jnp.fft.irfft(L * uh + N(uh, t), CFG.n)
        np_rhs = semidiscrete_rhs(CFG, p)(t, u)
        np.testing.assert_allclose(jax_rhs, np_rhs, rtol=0, atol=1e-13 * np.abs(np_rhs).max())


def test_projection_is_idempotent_and_first_snapshot_is_projected_u0():
    rng = np.random.default_rng(2)
    u = rng.normal(size=CFG.n)
    pu = project(CFG, u)
    np.testing.assert_allclose(project(CFG, pu), pu, atol=1e-14)
    np.testing.assert_allclose(simulate(CFG, 0.5, u, 2)[0], pu, atol=1e-14)
    np.testing.assert_allclose(project(CFG, _smooth_u0()), _smooth_u0(), atol=1e-14)


# --------------------------------------------------------------------------- time accuracy


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_temporal_order_is_five(p):
    cfg = BurgersConfig(dt=0.25)  # snapshots at t = 0, 0.25, 0.5
    u0 = _smooth_u0(cfg)
    ref = simulate(dataclasses.replace(cfg, substeps=128), p, u0, 3)
    errs = np.array(
        [_rel(simulate(dataclasses.replace(cfg, substeps=s), p, u0, 3)[1:], ref[1:]).max() for s in (4, 8, 16)]
    )
    assert errs[-1] > 1e-11  # still above round-off
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > 4.5) & (orders < 5.7)), orders


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_agrees_with_scipy_dop853(p):
    """Independent integrator on the independently coded numpy rhs, 1 time unit."""
    u0 = np.asarray(project(CFG, _smooth_u0()))
    ns = 21
    t_eval = np.arange(ns) * CFG.dt
    sol = solve_ivp(semidiscrete_rhs(CFG, p), (0.0, t_eval[-1]), u0, method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=t_eval)
    assert sol.success
    err = _rel(simulate(CFG, p, u0, ns), sol.y.T)
    assert err.max() < 1e-7, err  # measured: 6e-9 (p=0), 4e-10 (p=1)


def test_default_substeps_accuracy_on_attractor():
    """The documented measurement: at p = 0 the default substeps is within 1e-8 of a 4x finer run."""
    ns = 161  # 8 time units: the trajectory reaches the attractor (transient ~5)
    u0 = np.zeros(CFG.n)
    a = simulate(CFG, 0.0, u0, ns)
    r = simulate(dataclasses.replace(CFG, substeps=4 * CFG.substeps), 0.0, u0, ns)
    assert _rel(a[1:], r[1:]).max() < 1.2e-8


# --------------------------------------------------------------------------- closed forms / physics


@pytest.mark.parametrize("t0", [0.0, 0.7])
def test_linear_forced_response_closed_form(t0):
    """Tiny forcing, u0 = 0: u solves u_t = nu u_xx + eps sin(omega t - k x) up to O(eps^2).

    Exact: u = Im(a(t) e^{-ikx}), a(t) = eps (e^{i w t} - e^{i w t0} e^{-nu k^2 (t - t0)}) / (nu k^2 + i w),
    whose periodic part is eps / sqrt(nu^2 k^4 + w^2) sin(w t - k x - atan(w / (nu k^2))).
    """
    eps = 1e-8
    cfg = dataclasses.replace(CFG, amplitude=eps)
    p, ns = 1.0, 61
    nu, w = coefficients(cfg, p)
    k = 2 * np.pi
    out = np.asarray(simulate(cfg, p, np.zeros(cfg.n), ns, t0=t0))
    t = t0 + np.arange(ns)[:, None] * cfg.dt
    a = eps * (np.exp(1j * w * t) - np.exp(1j * w * t0) * np.exp(-nu * k**2 * (t - t0))) / (nu * k**2 + 1j * w)
    exact = np.imag(a * np.exp(-1j * k * X[None, :]))
    err = _rel(out[1:], exact[1:])
    assert err.max() < 1e-6, err.max()
    # late times: the periodic amplitude/phase formula
    periodic = eps / np.hypot(nu * k**2, w) * np.sin(w * t[-1] - k * X - np.arctan2(w, nu * k**2))
    assert _rel(out[-1], periodic) < 1e-3  # transient e^{-nu k^2 * 3} ~ 7e-6 plus O(eps)


@pytest.mark.parametrize("p", [0.0, 1.0])
def test_unforced_cole_hopf_closed_form(p):
    """Nonlinear oracle: with A = 0, u = -2 nu phi_x / phi, phi = c + e^{-nu k^2 t} cos(k x)."""
    cfg = dataclasses.replace(CFG, amplitude=0.0)
    nu, _ = coefficients(cfg, p)
    k, c = 2 * np.pi, 1.2

    def exact(t):
        e = np.exp(-nu * k**2 * t)
        return 2 * nu * k * e * np.sin(k * X) / (c + e * np.cos(k * X))

    ns = 41
    out = simulate(cfg, p, exact(0.0), ns)
    ref = np.stack([exact(j * cfg.dt) for j in range(ns)])
    assert _rel(out, ref).max() < 1e-9


def test_mean_is_conserved():
    u0 = _smooth_u0() + 0.3
    out = np.asarray(simulate(CFG, 0.0, u0, 201))
    np.testing.assert_allclose(out.mean(axis=1), 0.3, rtol=0, atol=1e-13)


def test_time_shift_semigroup():
    """Restarting from snapshot 10 at t0 = 10 dt reproduces the tail (checks the forcing phase)."""
    out = simulate(CFG, 0.4, _smooth_u0(), 21)
    tail = simulate(CFG, 0.4, out[10], 11, t0=10 * CFG.dt)
    np.testing.assert_allclose(tail, out[10:], rtol=0, atol=1e-12)
    # and a wrong phase is detected: the forcing really depends on absolute time
    other = simulate(CFG, 0.4, out[10], 11, t0=0.0)
    assert _rel(other[-1], out[-1]) > 1e-3


def test_vmap_and_batch_agree_with_single_runs():
    ps = jnp.asarray([0.0, 0.35, 1.0])
    u0s = jnp.stack([jnp.zeros(CFG.n), jnp.asarray(_smooth_u0()), -jnp.asarray(_smooth_u0())])
    t0s = jnp.asarray([0.0, 0.5, 2.0])
    ns = 6
    single = jnp.stack([simulate(CFG, p, u, ns, t0=t) for p, u, t in zip(ps, u0s, t0s)])
    batch = simulate_batch(CFG, ps, u0s, ns, t0s)
    vm = jax.vmap(lambda p, u, t: simulate(CFG, p, u, ns, t0=t))(ps, u0s, t0s)
    assert batch.shape == (3, ns, CFG.n)
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-13)
    np.testing.assert_allclose(vm, single, rtol=0, atol=1e-13)
    # scalar t0s broadcast
    np.testing.assert_allclose(simulate_batch(CFG, ps, u0s, ns, 0.5)[1], single[1], rtol=0, atol=1e-13)


# --------------------------------------------------------------------------- input validation


def test_bad_inputs_raise_value_error_naming_argument():
    u0 = np.zeros(CFG.n)
    with pytest.raises(ValueError, match="u0"):
        simulate(CFG, 0.5, np.zeros(100), 3)
    with pytest.raises(ValueError, match="u0"):
        simulate(CFG, 0.5, np.full(CFG.n, np.nan), 3)
    with pytest.raises(ValueError, match="n_snapshots"):
        simulate(CFG, 0.5, u0, 0)
    with pytest.raises(ValueError, match="n_snapshots"):
        simulate(CFG, 0.5, u0, 2.0)
    with pytest.raises(ValueError, match=r"p must lie in \[0, 1\]"):
        simulate(CFG, 1.5, u0, 3)
    with pytest.raises(ValueError, match="p must be finite"):
        simulate(CFG, float("nan"), u0, 3, allow_extrapolation=True)
    with pytest.raises(ValueError, match="t0"):
        simulate(CFG, 0.5, u0, 3, t0=float("inf"))
    assert simulate(CFG, 1.05, u0, 3, allow_extrapolation=True).shape == (3, CFG.n)
    with pytest.raises(ValueError, match="ps"):
        simulate_batch(CFG, [0.1, -0.2], np.zeros((2, CFG.n)), 3)
    with pytest.raises(ValueError, match="u0s"):
        simulate_batch(CFG, [0.1, 0.2], np.zeros((3, CFG.n)), 3)
    with pytest.raises(ValueError, match="t0s"):
        simulate_batch(CFG, [0.1, 0.2], np.zeros((2, CFG.n)), 3, t0s=[0.0, 1.0, 2.0])
    for bad in [dict(n=255), dict(substeps=0), dict(dt=-0.1), dict(nu1=-1.0), dict(scheme="rk9")]:
        with pytest.raises(ValueError, match=next(iter(bad)) if "scheme" not in bad else "scheme"):
            BurgersConfig(**bad)


def test_unstable_step_raises_floating_point_error():
    cfg = BurgersConfig(dt=0.5, substeps=1)
    with pytest.raises(FloatingPointError, match="substeps"):
        simulate(cfg, 0.0, np.zeros(cfg.n), 41)
