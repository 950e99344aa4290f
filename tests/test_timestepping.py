"""Oracle tests for the Lawson integrating-factor Runge-Kutta stepper.

Oracles: closed-form solutions (logistic / Bernoulli equation, linear ODE with
sinusoidal forcing and complex diagonal L), observed order of convergence by
step halving, exactness for pure linear problems, and agreement of
:func:`integrate` with explicit stepping.
"""

from __future__ import annotations

import dualest  # noqa: F401  (enables float64)
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dualest.systems.timestepping import (
    RK4,
    RK5_BUTCHER,
    RK5_DORMAND_PRINCE,
    TABLEAUS,
    ButcherTableau,
    get_tableau,
    integrate,
    lawson_step,
)


def _final(tableau, L, N, u0, t0, T, n):
    h = T / n
    return integrate(lawson_step(tableau, L, N, h), u0, t0, h, n, n)[-1]


def _orders(errs):
    errs = np.asarray(errs)
    return np.log2(errs[:-1] / errs[1:])


# Logistic growth u' = a u - b u^2, split L = a, N = -b u^2; closed form
# u(t) = a u0 e^{a t} / (a + b u0 (e^{a t} - 1)).  Vector of identical
# components with a diagonal L to exercise broadcasting.
A_LOG, B_LOG, U0_LOG, T_LOG = 0.5, 1.0, 0.1, 4.0


def _logistic_exact(t):
    e = np.exp(A_LOG * t)
    return A_LOG * U0_LOG * e / (A_LOG + B_LOG * U0_LOG * (e - 1.0))


def _logistic_errors(tableau, ns):
    L = jnp.full(2, A_LOG)
    u0 = jnp.full(2, U0_LOG)
    exact = _logistic_exact(T_LOG)
    return [
        float(jnp.max(jnp.abs(_final(tableau, L, lambda u, t: -B_LOG * u * u, u0, 0.0, T_LOG, n) - exact)))
        for n in ns
    ]


# Linear ODE u' = lam u + sin t with complex diagonal lam, from u(t0) = u0:
# u(t) = C e^{lam t} + alpha sin t + beta cos t, beta = -1/(1+lam^2), alpha = lam beta.
LAM = np.array([-1.0, -2.0 + 3.0j])
U0_LIN = np.array([1.0 + 0.0j, 0.5 - 0.2j])
T0_LIN, T_LIN = 0.3, 2.0


def _forced_exact(t):
    beta = -1.0 / (1.0 + LAM**2)
    alpha = LAM * beta
    C = (U0_LIN - alpha * np.sin(T0_LIN) - beta * np.cos(T0_LIN)) * np.exp(-LAM * T0_LIN)
    return C * np.exp(LAM * t) + alpha * np.sin(t) + beta * np.cos(t)


def _forced_errors(tableau, ns):
    exact = _forced_exact(T0_LIN + T_LIN)
    N = lambda u, t: jnp.sin(t) * jnp.ones_like(u)  # noqa: E731
    return [
        float(jnp.max(jnp.abs(_final(tableau, jnp.asarray(LAM), N, jnp.asarray(U0_LIN), T0_LIN, T_LIN, n) - exact)))
        for n in ns
    ]


@pytest.mark.parametrize(
    "tableau, order",
    [(RK5_DORMAND_PRINCE, 5), (RK5_BUTCHER, 5), (RK4, 4)],
    ids=lambda v: getattr(v, "name", str(v)),
)
def test_order_logistic(tableau, order):
    errs = _logistic_errors(tableau, [10, 20, 40, 80])
    assert max(errs) < 1e-4 and min(errs) > 1e-13  # asymptotic regime, above round-off
    np.testing.assert_allclose(_orders(errs), order, atol=0.3)


@pytest.mark.parametrize("tableau, order", [(RK5_DORMAND_PRINCE, 5), (RK4, 4)], ids=["rk5", "rk4"])
def test_order_forced_complex(tableau, order):
    """Time-dependent N and complex L: checks the stage times t_n + c_i h and complex factors."""
    errs = _forced_errors(tableau, [16, 32, 64])
    assert min(errs) > 1e-13
    np.testing.assert_allclose(_orders(errs), order, atol=0.3)


def test_butcher_rk5_at_least_fifth_order_on_forced_problem():
    # Butcher's RK5 happens to be 6th-order accurate on this quadrature-like problem.
    orders = _orders(_forced_errors(RK5_BUTCHER, [8, 16, 32]))
    assert np.all(orders > 4.7)


@settings(max_examples=15, deadline=None)
@given(
    re=st.lists(st.floats(-50.0, 0.0), min_size=3, max_size=3),
    im=st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3),
    h=st.floats(1e-3, 0.5),
    n=st.integers(1, 40),
)
def test_pure_linear_is_exact(re, im, h, n):
    """With N = 0 the scheme is the exact flow exp(t L) for any step size."""
    L = jnp.asarray(np.array(re) + 1j * np.array(im))
    u0 = jnp.asarray([1.0 + 0.5j, -0.3 + 0.0j, 2.0 - 1.0j])
    for tab in TABLEAUS.values():
        out = integrate(lawson_step(tab, L, lambda u, t: jnp.zeros_like(u), h), u0, 0.0, h, n, n)[-1]
        exact = jnp.exp(n * h * L) * u0
        np.testing.assert_allclose(out, exact, rtol=0, atol=1e-13 * n)


def test_integrate_matches_explicit_stepping_and_saves_u0():
    L = jnp.asarray([-1.0, -0.2 + 1.0j])
    N = lambda u, t: jnp.cos(t) * u * u  # noqa: E731
    h, t0 = 0.05, 1.25
    step = lawson_step(RK5_DORMAND_PRINCE, L, N, h)
    u0 = jnp.asarray([0.3 + 0.0j, 0.1 + 0.2j])
    saved = integrate(step, u0, t0, h, 12, 4)
    assert saved.shape == (4, 2)
    u, ref = u0, [u0]
    for q in range(12):
        u = step(u, t0 + q * h)
        if (q + 1) % 4 == 0:
            ref.append(u)
    np.testing.assert_allclose(saved, jnp.stack(ref), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(integrate(step, u0, t0, h, 12, 4, unroll=True), saved, rtol=1e-14, atol=1e-15)


def test_integrate_is_jittable_and_vmappable():
    def run(a):
        L = jnp.asarray([a])
        step = lawson_step(RK4, L, lambda u, t: -u * u, 0.1)
        return integrate(step, jnp.asarray([0.1]), 0.0, 0.1, 40, 10)[-1, 0]

    a = jnp.asarray([0.5, 1.0, -0.5])
    out = jax.jit(jax.vmap(run))(a)
    np.testing.assert_allclose(out, [float(run(x)) for x in a], rtol=1e-14)
    exact = [x * 0.1 * np.exp(4 * x) / (x + 0.1 * (np.exp(4 * x) - 1)) for x in [0.5, 1.0, -0.5]]
    np.testing.assert_allclose(out, exact, rtol=1e-4)


def test_integrate_validates_step_counts():
    step = lawson_step(RK4, jnp.asarray([0.0]), lambda u, t: u, 0.1)
    with pytest.raises(ValueError, match="n_steps"):
        integrate(step, jnp.asarray([1.0]), 0.0, 0.1, 10, 3)
    with pytest.raises(ValueError, match="save_every"):
        integrate(step, jnp.asarray([1.0]), 0.0, 0.1, 10, 0)
    assert integrate(step, jnp.asarray([1.0]), 0.0, 0.1, 0, 1).shape == (1, 1)


def test_tableaus_consistent_and_lookup():
    for name, tab in TABLEAUS.items():
        assert get_tableau(name) is tab
        assert list(tab.c) == sorted(tab.c)  # nondecreasing nodes: no amplifying factors
        np.testing.assert_allclose(sum(tab.b), 1.0, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="unknown scheme"):
        get_tableau("rk9")
    with pytest.raises(ValueError, match="c\\[1\\]"):
        ButcherTableau(a=((), (0.3,)), b=(0.5, 0.5), c=(0.0, 0.5), order=2, name="bad")
