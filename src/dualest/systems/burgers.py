r"""Forced viscous Burgers equation, pseudo-spectral in space, Lawson RK5 in time.

The PDE (paper, Sec. "Burgers equation")

.. math::

    u_t + u u_x - \nu u_{xx} = A \sin(\omega t - k x), \qquad
    x \in [0, L) \text{ periodic}, \quad k = 2\pi / L,

    \nu = \nu_1 + (\nu_2 - \nu_1) p, \qquad
    \omega = \omega_1 + (\omega_2 - \omega_1) p, \qquad p \in [0, 1],

with the paper's values :math:`L = 1`, :math:`\nu_1 = 0.01`, :math:`\nu_2 = 0.1`,
:math:`\omega_1 = 0.2\pi`, :math:`\omega_2 = 0.4\pi`, :math:`A = 2`.

Discretisation
--------------
* ``n`` collocation points :math:`x_j = j L / n`; the state is carried as the
  real-FFT coefficients :math:`\hat u_m = \sum_j u_j e^{-2\pi i m j / n}`,
  :math:`m = 0, \dots, n/2` (``jnp.fft.rfft``), wavenumbers :math:`k_m = 2\pi m / L`.
* Dealiasing by the 2/3 rule: only modes :math:`m \le \lfloor n/3 \rfloor` are
  kept (85 for ``n = 256``); every other mode, the Nyquist mode included, is
  zero in the state and in every right-hand side.  Hence the semi-discrete
  system is

  .. math::

      \frac{d\hat u_m}{dt} = -\nu k_m^2 \hat u_m
          + P_m\!\left[-\tfrac{i k_m}{2}\,\mathcal{F}\big((\mathcal{F}^{-1}\hat u)^2\big)_m
          + \hat f_m(t)\right],

  with :math:`P` the 2/3 mask.  The nonlinear term is in conservative form
  :math:`-(u^2/2)_x`, so the mean :math:`\hat u_0` is conserved exactly.
* Forcing: :math:`A\sin(\omega t - kx)` is the single mode :math:`m = 1` with
  :math:`\hat f_1(t) = \tfrac{i A n}{2} e^{-i\omega t}` (exact; its mean is zero).
* Time: Lawson integrating-factor Runge-Kutta (:mod:`dualest.systems.timestepping`)
  with :math:`L_m = -\nu k_m^2` integrated exactly; ``substeps`` RK steps per
  snapshot interval ``dt``.

:func:`semidiscrete_rhs` is the same semi-discrete system in physical space in
plain numpy, for independent integrators (``scipy.integrate.solve_ivp``).

A parameter that changes in time
--------------------------------
:func:`simulate` and :func:`simulate_batch` also take a :class:`~dualest.schedule.Schedule`
``p(t)`` (piecewise linear, jumps allowed).  Then :math:`\nu(t) = \nu(p(t))` and the forcing is
:math:`A\sin(\varphi(t) - kx)` with :math:`\varphi(t) = \int_0^t \omega(p(s))\,ds` (:func:`phase`),
continuous through a jump.  Both integrals are in closed form (trapezoid per linear piece, exact),
so the linear part is still integrated exactly: the Lawson factors between two stages are
:math:`\exp(-k_m^2 \int \nu\,ds)` over the stage interval
(:func:`~dualest.systems.timestepping.lawson_step_varying`).  Measured: a constant schedule gives the
scalar-p run to 9e-14 (relative), a ramp and a sinusoid keep the 5th order (1.5e-8 and 4e-8 at
``substeps = 26``, against 4x the substeps); a jump on the step grid too (4.6e-8), one inside an RK
step only ~1e-6 (warned).
After a jump 0.3 -> 0.7 the run agrees with a fresh p = 0.7 run (other initial condition, phase
offset to match) to 2e-7 after 5 time units and 1e-13 after 10.  Cost: 1.2x the scalar path for a
short table, 2x for a 1281-entry sinusoid (every integral sums over the table's pieces).

The solver's settings were chosen by measurement (step-size convergence, the transient, the cost):
``docs/validation.md``.  ``substeps = 26`` is the smallest value with a relative error below 1e-8
at p = 0 (the steepest fronts), below the spatial truncation there.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from dualest.schedule import Schedule, integral_arrays
from dualest.systems.timestepping import get_tableau, integrate, lawson_step, lawson_step_varying

__all__ = [
    "BurgersConfig",
    "grid",
    "wavenumbers",
    "dealias_mask",
    "coefficients",
    "phase",
    "semidiscrete_rhs",
    "project",
    "simulate",
    "simulate_batch",
]


@dataclass(frozen=True)
class BurgersConfig:
    """Immutable configuration of the forced Burgers full-order model (paper values by default).

    ``dt`` is the snapshot interval and ``substeps`` the number of RK steps per
    interval (RK step ``h = dt / substeps``).  See the module docstring for how
    the default ``substeps`` was measured.
    """

    n: int = 256
    length: float = 1.0
    nu1: float = 0.01
    nu2: float = 0.1
    omega1: float = 0.2 * math.pi
    omega2: float = 0.4 * math.pi
    amplitude: float = 2.0
    dt: float = 0.05
    substeps: int = 26
    scheme: str = "rk5"

    def __post_init__(self) -> None:
        if not (isinstance(self.n, int) and self.n >= 4 and self.n % 2 == 0):
            raise ValueError(f"n must be an even integer >= 4, got {self.n!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        for name in ("length", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("nu1", "nu2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("omega1", "omega2", "amplitude"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        get_tableau(self.scheme)  # raises ValueError for an unknown scheme


def grid(cfg: BurgersConfig) -> np.ndarray:
    """Collocation points ``x_j = j L / n``, shape ``(n,)``."""
    return np.arange(cfg.n) * (cfg.length / cfg.n)


def wavenumbers(cfg: BurgersConfig) -> np.ndarray:
    """Angular wavenumbers ``k_m = 2 pi m / L`` of the rfft modes, shape ``(n//2 + 1,)``."""
    return 2.0 * np.pi * np.arange(cfg.n // 2 + 1) / cfg.length


def dealias_mask(cfg: BurgersConfig) -> np.ndarray:
    """2/3-rule mask over rfft modes: 1.0 for ``m <= n // 3``, else 0.0 (Nyquist always 0)."""
    m = np.arange(cfg.n // 2 + 1)
    return (m <= cfg.n // 3).astype(float)


def coefficients(cfg: BurgersConfig, p):
    """``(nu, omega)`` for parameter ``p`` (linear interpolation between the endpoints).

    ``p`` is a number (the paper's: it moves both together) or a pair ``(p_nu, p_omega)``, shape ``(2,)``
    (two independent parameters, each in [0, 1]: ``nu`` from the first, ``omega`` from the second).
    Works for Python floats, numpy arrays and traced JAX scalars alike.
    """
    if np.ndim(p) == 1:
        if np.shape(p) != (2,):
            raise ValueError(f"a Burgers parameter vector is (p_nu, p_omega), got shape {np.shape(p)}")
        p_nu, p_omega = p[0], p[1]
    else:
        p_nu = p_omega = p
    nu = cfg.nu1 + (cfg.nu2 - cfg.nu1) * p_nu
    omega = cfg.omega1 + (cfg.omega2 - cfg.omega1) * p_omega
    return nu, omega


def phase(cfg: BurgersConfig, p, t):
    r"""The forcing phase :math:`\varphi(t) = \int_0^t \omega(p(s))\,ds` (numpy, vectorised over ``t``).

    ``p`` is a number (then :math:`\varphi = \omega t`) or a :class:`~dualest.schedule.Schedule`, whose
    integral is exact per linear piece (closed form), so :math:`\varphi` is exact to round-off.
    """
    if not isinstance(p, Schedule):
        return coefficients(cfg, float(p))[1] * np.asarray(t, dtype=float)
    t = np.asarray(t, dtype=float)
    return cfg.omega1 * t + (cfg.omega2 - cfg.omega1) * p.integral(np.zeros_like(t), t)


def semidiscrete_rhs(cfg: BurgersConfig, p: float):
    """The semi-discrete system in physical space, plain numpy: ``rhs(t, u) -> du/dt``.

    ``u`` has shape ``(n,)`` (collocation values).  This is exactly the system
    :func:`simulate` integrates (same mask, same forcing), written
    independently of JAX for ``scipy.integrate.solve_ivp``.  Modes outside the
    2/3 mask have zero time derivative, so a projected initial condition
    (:func:`project`) stays projected.
    """
    p = float(p)
    nu, omega = coefficients(cfg, p)
    n = cfg.n
    k = wavenumbers(cfg)
    mask = dealias_mask(cfg)
    x = grid(cfg)
    lin = -nu * k**2
    A = cfg.amplitude
    kk = 2.0 * np.pi / cfg.length

    def rhs(t: float, u: np.ndarray) -> np.ndarray:
        uh = mask * np.fft.rfft(u)
        ud = np.fft.irfft(uh, n)
        nl = -0.5j * k * np.fft.rfft(ud * ud)
        forcing = np.fft.rfft(A * np.sin(omega * t - kk * x))  # physical forcing, transformed
        return np.fft.irfft(mask * (lin * uh + nl + forcing), n)

    return rhs


def project(cfg: BurgersConfig, u: np.ndarray | jax.Array) -> jax.Array:
    """Project physical values ``(..., n)`` onto the dealiased Fourier subspace."""
    return jnp.fft.irfft(jnp.asarray(dealias_mask(cfg)) * jnp.fft.rfft(jnp.asarray(u), axis=-1), cfg.n, axis=-1)


def _fourier_system(cfg: BurgersConfig, p):
    """Return ``(L, N)`` of the Fourier-space system ``d uh/dt = L uh + N(uh, t)``."""
    nu, omega = coefficients(cfg, p)
    n = cfg.n
    k = jnp.asarray(wavenumbers(cfg))
    mask = jnp.asarray(dealias_mask(cfg))
    L = -nu * k**2
    minus_ik_half = mask * (-0.5j * k)  # d/dx of u^2/2, masked, with sign
    f1 = 0.5j * cfg.amplitude * n  # rfft coefficient of A sin(omega t - k x) at m = 1, times e^{-i omega t}
    unit1 = jnp.zeros(n // 2 + 1, dtype=complex).at[1].set(1.0)

    def N(uh: jax.Array, t: jax.Array) -> jax.Array:
        u = jnp.fft.irfft(uh, n)
        return minus_ik_half * jnp.fft.rfft(u * u) + (f1 * jnp.exp(-1j * omega * t)) * unit1

    return L, N


def _simulate_one(cfg: BurgersConfig, p: jax.Array, u0: jax.Array, n_snapshots: int, t0: jax.Array) -> jax.Array:
    mask = jnp.asarray(dealias_mask(cfg))
    L, N = _fourier_system(cfg, p)
    h = cfg.dt / cfg.substeps
    step = lawson_step(get_tableau(cfg.scheme), L, N, h)
    uh0 = mask * jnp.fft.rfft(u0)
    uh = integrate(step, uh0, t0, h, (n_snapshots - 1) * cfg.substeps, cfg.substeps)
    return jnp.fft.irfft(uh, cfg.n, axis=-1)


def _simulate_schedule_one(cfg: BurgersConfig, times: jax.Array, values: jax.Array, u0: jax.Array,
                           n_snapshots: int, t0: jax.Array) -> jax.Array:
    """:func:`_simulate_one` for ``p(t)`` given by the table ``(times, values)``.

    ``nu(p(t))`` makes the linear part time dependent: the integrating factor between two stages is
    ``exp(-k^2 int nu ds)`` (:func:`~dualest.systems.timestepping.lawson_step_varying`), with the integral
    of the piecewise-linear ``p`` in closed form; the forcing is ``A sin(phi(t) - k x)`` with
    ``phi(t) = omega1 t + (omega2 - omega1) int_0^t p ds``, continuous through a jump.
    """
    n = cfg.n
    k = jnp.asarray(wavenumbers(cfg))
    mask = jnp.asarray(dealias_mask(cfg))
    minus_k2 = -(k**2)
    minus_ik_half = mask * (-0.5j * k)
    f1 = 0.5j * cfg.amplitude * n
    unit1 = jnp.zeros(n // 2 + 1, dtype=complex).at[1].set(1.0)
    dnu, domega = cfg.nu2 - cfg.nu1, cfg.omega2 - cfg.omega1

    def lin_integral(t, s):
        return minus_k2 * (cfg.nu1 * s + dnu * integral_arrays(jnp, times, values, t, t + s))

    def N(uh, t):
        u = jnp.fft.irfft(uh, n)
        phi = cfg.omega1 * t + domega * integral_arrays(jnp, times, values, 0.0, t)
        return minus_ik_half * jnp.fft.rfft(u * u) + (f1 * jnp.exp(-1j * phi)) * unit1

    h = cfg.dt / cfg.substeps
    step = lawson_step_varying(get_tableau(cfg.scheme), lin_integral, N, h)
    uh0 = mask * jnp.fft.rfft(u0)
    uh = integrate(step, uh0, t0, h, (n_snapshots - 1) * cfg.substeps, cfg.substeps)
    return jnp.fft.irfft(uh, cfg.n, axis=-1)


_simulate_core = jax.jit(_simulate_one, static_argnums=(0, 3))
_simulate_schedule_core = jax.jit(_simulate_schedule_one, static_argnums=(0, 4))
_simulate_schedule_batch_core = jax.jit(
    jax.vmap(_simulate_schedule_one, in_axes=(None, 0, 0, 0, None, 0)), static_argnums=(0, 4)
)
_simulate_batch_core = jax.jit(
    jax.vmap(_simulate_one, in_axes=(None, 0, 0, None, 0)), static_argnums=(0, 3)
)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _check_n_snapshots(n_snapshots) -> int:
    if isinstance(n_snapshots, bool) or not isinstance(n_snapshots, (int, np.integer)) or n_snapshots < 1:
        raise ValueError(f"n_snapshots must be an integer >= 1, got {n_snapshots!r}")
    return int(n_snapshots)


def _check_p(p, allow_extrapolation: bool, name: str = "p") -> None:
    if not _is_concrete(p):
        return
    pa = np.asarray(p, dtype=float)
    if not np.all(np.isfinite(pa)):
        raise ValueError(f"{name} must be finite, got {p!r}")
    if not allow_extrapolation and (np.any(pa < 0.0) or np.any(pa > 1.0)):
        raise ValueError(
            f"{name} must lie in [0, 1] (the paper's parameter range), got {p!r}; "
            "pass allow_extrapolation=True to simulate outside it"
        )


def _check_u0(cfg: BurgersConfig, u0, shape: tuple[int, ...], name: str) -> None:
    if tuple(np.shape(u0)) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(np.shape(u0))}")
    if _is_concrete(u0) and not np.all(np.isfinite(np.asarray(u0))):
        raise ValueError(f"{name} contains non-finite values")


def _check_jumps(cfg: BurgersConfig, sched: Schedule, t0, name: str = "the schedule") -> None:
    """Warn when a jump of ``sched`` falls inside an RK step (not on ``t0 + q dt / substeps``).

    Measured (jump 0 -> 0.8, 10 time units): on the step grid the relative error at ``substeps = 26`` is
    4.6e-8, as for a constant p; 0.0013 after a snapshot time it is 1.0e-6, and halving the step only
    brings it to 7e-7 (the integrand is discontinuous inside that one step).
    """
    if not _is_concrete(t0):
        return
    t = sched.times
    jumps = t[1:][np.diff(t) == 0]
    if not jumps.size:
        return
    h = cfg.dt / cfg.substeps
    q = (jumps - float(np.asarray(t0))) / h
    off = jumps[np.abs(q - np.round(q)) > 1e-6]
    if off.size:
        warnings.warn(
            f"{name} jumps at t = {off[0]:g}, inside an RK step of the grid t0 + q dt/substeps (t0 = {float(t0):g}, "
            f"dt/substeps = {h:g}): the run is then accurate to ~1e-6 instead of ~1e-8; put jumps on snapshot times",
            UserWarning, stacklevel=3,
        )


def _check_finite_result(cfg: BurgersConfig, out: jax.Array) -> None:
    if _is_concrete(out) and not bool(jnp.all(jnp.isfinite(out))):
        raise FloatingPointError(
            f"Burgers simulation produced non-finite values: the time step dt/substeps = "
            f"{cfg.dt}/{cfg.substeps} is unstable; increase `substeps`"
        )


def simulate(
    cfg: BurgersConfig,
    p,
    u0,
    n_snapshots: int,
    t0=0.0,
    *,
    allow_extrapolation: bool = False,
) -> jax.Array:
    """Simulate the forced Burgers equation and return snapshots, shape ``(n_snapshots, n)``.

    Row ``j`` is :math:`u(x, t_0 + j\\,dt)` at the collocation points
    (:func:`grid`); row 0 is ``u0`` projected onto the dealiased subspace
    (:func:`project`), which is the initial state actually integrated.

    Args:
        cfg: configuration (static: one compilation per ``(cfg, n_snapshots)``).
        p: parameter in ``[0, 1]``; may be a traced scalar (``jax.vmap`` /
            ``jax.jit`` over ``p`` works; range checks then apply only to
            concrete values).  Or a :class:`~dualest.schedule.Schedule` ``p(t)``
            (values in ``[0, 1]``), in absolute time (snapshot ``j`` is at
            ``t0 + j dt``); the forcing phase is then
            :math:`\\int_0^t \\omega(p(s))\\,ds` (:func:`phase`), continuous
            through a jump.  One compilation per schedule length.
        u0: initial condition, shape ``(n,)``, finite.
        n_snapshots: number of saved snapshots (>= 1).
        t0: initial time (enters the forcing phase); may be traced.
        allow_extrapolation: allow ``p`` outside ``[0, 1]``.

    Raises:
        ValueError: bad ``u0`` (shape / non-finite), ``n_snapshots`` < 1, or
            ``p`` outside ``[0, 1]`` without ``allow_extrapolation``.
        FloatingPointError: the result is non-finite (unstable time step; increase ``substeps``).
    """
    n_snapshots = _check_n_snapshots(n_snapshots)
    sched = isinstance(p, Schedule)
    _check_p(p.values if sched else p, allow_extrapolation, name="the schedule's values" if sched else "p")
    _check_u0(cfg, u0, (cfg.n,), "u0")
    if _is_concrete(t0) and not np.all(np.isfinite(np.asarray(t0, dtype=float))):
        raise ValueError(f"t0 must be finite, got {t0!r}")
    if sched:
        _check_jumps(cfg, p, t0)
        out = _simulate_schedule_core(cfg, jnp.asarray(p.times), jnp.asarray(p.values), jnp.asarray(u0, dtype=float),
                                      n_snapshots, jnp.asarray(t0, dtype=float))
        _check_finite_result(cfg, out)
        return out
    out = _simulate_core(cfg, jnp.asarray(p, dtype=float), jnp.asarray(u0, dtype=float), n_snapshots,
                         jnp.asarray(t0, dtype=float))
    _check_finite_result(cfg, out)
    return out


def simulate_batch(
    cfg: BurgersConfig,
    ps,
    u0s,
    n_snapshots: int,
    t0s=0.0,
    *,
    allow_extrapolation: bool = False,
) -> jax.Array:
    """Batched :func:`simulate` (one vmapped, jit-compiled call): shape ``(b, n_snapshots, n)``.

    Args:
        ps: parameters, shape ``(b,)``, or ``(b, 2)`` pairs ``(p_nu, p_omega)`` (:func:`coefficients`); or a sequence of
            :class:`~dualest.schedule.Schedule` (numbers allowed among them, as
            constant schedules), padded to one length (one compilation per
            ``(cfg, n_snapshots, b, length)``).
        u0s: initial conditions, shape ``(b, n)``.
        t0s: initial times, shape ``(b,)`` or a scalar shared by all.

    Compiled once per ``(cfg, n_snapshots, b)``.  Raises like :func:`simulate`.
    """
    n_snapshots = _check_n_snapshots(n_snapshots)
    if not isinstance(ps, (np.ndarray, jax.Array)) and any(isinstance(q, Schedule) for q in ps):
        return _simulate_schedule_batch(cfg, list(ps), u0s, n_snapshots, t0s, allow_extrapolation)
    ps_arr = jnp.asarray(ps, dtype=float)
    if ps_arr.ndim != 1 and not (ps_arr.ndim == 2 and ps_arr.shape[1] == 2):
        raise ValueError(f"ps must be (b,) or (b, 2) pairs (p_nu, p_omega), got shape {tuple(ps_arr.shape)}")
    b = ps_arr.shape[0]
    _check_p(ps, allow_extrapolation, name="ps")
    _check_u0(cfg, u0s, (b, cfg.n), "u0s")
    t0_arr = jnp.asarray(t0s, dtype=float)
    if t0_arr.ndim == 0:
        t0_arr = jnp.full((b,), t0_arr)
    if t0_arr.shape != (b,):
        raise ValueError(f"t0s must be a scalar or have shape ({b},), got {tuple(t0_arr.shape)}")
    if _is_concrete(t0_arr) and not bool(jnp.all(jnp.isfinite(t0_arr))):
        raise ValueError("t0s must be finite")
    out = _simulate_batch_core(cfg, ps_arr, jnp.asarray(u0s, dtype=float), n_snapshots, t0_arr)
    _check_finite_result(cfg, out)
    return out


def _simulate_schedule_batch(cfg, schedules, u0s, n_snapshots, t0s, allow_extrapolation):
    scheds = [Schedule.of(q) for q in schedules]
    b = len(scheds)
    for i, q in enumerate(scheds):
        _check_p(q.values, allow_extrapolation, name=f"the values of schedule {i}")
    _check_u0(cfg, u0s, (b, cfg.n), "u0s")
    t0_arr = np.broadcast_to(np.asarray(t0s, dtype=float), (b,)) if np.ndim(t0s) == 0 else np.asarray(t0s, float)
    if t0_arr.shape != (b,):
        raise ValueError(f"t0s must be a scalar or have shape ({b},), got {tuple(t0_arr.shape)}")
    if not np.all(np.isfinite(t0_arr)):
        raise ValueError("t0s must be finite")
    for i, q in enumerate(scheds):
        _check_jumps(cfg, q, t0_arr[i], name=f"schedule {i}")
    k = max(q.times.size for q in scheds)
    tv = [q.padded(k) for q in scheds]
    times = jnp.asarray(np.stack([t for t, _ in tv]))
    values = jnp.asarray(np.stack([v for _, v in tv]))
    out = _simulate_schedule_batch_core(cfg, times, values, jnp.asarray(u0s, dtype=float), n_snapshots,
                                        jnp.asarray(t0_arr))
    _check_finite_result(cfg, out)
    return out
