r"""Integrating-factor (Lawson) explicit Runge-Kutta time stepping.

Semi-linear ODE with a *diagonal* linear part,

.. math::

    \frac{du}{dt} = L\,u + N(u, t), \qquad L = \operatorname{diag}(\ell),

where :math:`\ell` may be complex (e.g. a Fourier-space diffusion or
dispersion operator).  Writing :math:`v(t) = e^{-(t - t_n) L} u(t)` removes the
linear part, :math:`v' = e^{-(t-t_n)L} N(e^{(t-t_n)L} v, t)`, and applying an
explicit Runge-Kutta tableau :math:`(A, b, c)` to :math:`v` gives the Lawson
scheme (Lawson 1967; Hochbruck & Ostermann 2010, Sec. 2.5):

.. math::

    U_i &= e^{c_i h L} u_n + h \sum_{j<i} a_{ij}\, e^{(c_i - c_j) h L}
           N(U_j, t_n + c_j h), \\
    u_{n+1} &= e^{h L} u_n + h \sum_j b_j\, e^{(1 - c_j) h L}
           N(U_j, t_n + c_j h).

Properties relied on (and tested):

* the linear part is integrated exactly, so ``N = 0`` is exact to round-off;
* for non-stiff problems the scheme has the classical order of the tableau;
* with nondecreasing nodes ``c`` (true for every tableau here) all the
  exponents :math:`c_i - c_j \ge 0` for :math:`j < i` and :math:`1 - c_j \ge 0`,
  so for dissipative :math:`L` (``Re(l) <= 0``) no factor ever amplifies.

The stepper is a pure function factory: :func:`lawson_step` precomputes the
exponential factors once and returns ``step(u, t) -> u_next``; :func:`integrate`
runs it with a nested :func:`jax.lax.scan` (outer loop over saved snapshots,
inner loop over sub-steps), so no Python loop runs per step.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Callable

import jax
import jax.numpy as jnp

__all__ = [
    "ButcherTableau",
    "RK4",
    "RK5_DORMAND_PRINCE",
    "RK5_BUTCHER",
    "TABLEAUS",
    "get_tableau",
    "lawson_step",
    "lawson_step_varying",
    "integrate",
]

StepFn = Callable[[jax.Array, jax.Array], jax.Array]


@dataclass(frozen=True)
class ButcherTableau:
    """Explicit Runge-Kutta tableau ``(A, b, c)``; hashable, so usable as a static jit argument.

    ``a`` is strictly lower triangular, given as a tuple of rows (row ``i`` holds
    ``a[i][0..i-1]``, i.e. row 0 is empty).  Consistency ``c_i = sum_j a_ij`` is
    checked on construction.
    """

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]
    order: int
    name: str = ""

    def __post_init__(self) -> None:
        s = len(self.b)
        if len(self.c) != s or len(self.a) != s:
            raise ValueError(f"tableau {self.name!r}: a, b, c must all have {s} stages")
        for i, row in enumerate(self.a):
            if len(row) != i:
                raise ValueError(f"tableau {self.name!r}: row {i} of a must have {i} entries (explicit RK)")
            if abs(sum(row) - self.c[i]) > 1e-14:
                raise ValueError(f"tableau {self.name!r}: c[{i}] != sum(a[{i}])")
        if abs(sum(self.b) - 1.0) > 1e-14:
            raise ValueError(f"tableau {self.name!r}: weights b must sum to 1")

    @property
    def stages(self) -> int:
        return len(self.b)


def _tableau(a, b, c, order: int, name: str) -> ButcherTableau:
    f = lambda x: float(Fraction(x))  # noqa: E731  exact rationals -> nearest double
    return ButcherTableau(
        a=tuple(tuple(f(x) for x in row) for row in a),
        b=tuple(f(x) for x in b),
        c=tuple(f(x) for x in c),
        order=order,
        name=name,
    )


#: Classical 4th-order Runge-Kutta.
RK4 = _tableau(
    a=[[], ["1/2"], [0, "1/2"], [0, 0, 1]],
    b=["1/6", "1/3", "1/3", "1/6"],
    c=[0, "1/2", "1/2", 1],
    order=4,
    name="rk4",
)

#: Dormand-Prince 5(4), 5th-order solution only.  The 7th (FSAL) stage carries
#: weight b_7 = 0 and is used only by the embedded 4th-order error estimate,
#: so it is dropped: 6 stages per step.
RK5_DORMAND_PRINCE = _tableau(
    a=[
        [],
        ["1/5"],
        ["3/40", "9/40"],
        ["44/45", "-56/15", "32/9"],
        ["19372/6561", "-25360/2187", "64448/6561", "-212/729"],
        ["9017/3168", "-355/33", "46732/5247", "49/176", "-5103/18656"],
    ],
    b=["35/384", 0, "500/1113", "125/192", "-2187/6784", "11/84"],
    c=[0, "1/5", "3/10", "4/5", "8/9", 1],
    order=5,
    name="rk5",
)

#: Butcher's 6-stage 5th-order method (Butcher 1964), an independent RK5 for cross-checks.
RK5_BUTCHER = _tableau(
    a=[
        [],
        ["1/4"],
        ["1/8", "1/8"],
        [0, "-1/2", 1],
        ["3/16", 0, 0, "9/16"],
        ["-3/7", "2/7", "12/7", "-12/7", "8/7"],
    ],
    b=["7/90", 0, "32/90", "12/90", "32/90", "7/90"],
    c=[0, "1/4", "1/4", "1/2", "3/4", 1],
    order=5,
    name="rk5-butcher",
)

#: Tableaus by name (``"rk5"`` is Dormand-Prince's 5th-order solution).
TABLEAUS: dict[str, ButcherTableau] = {
    t.name: t for t in (RK4, RK5_DORMAND_PRINCE, RK5_BUTCHER)
}


def get_tableau(name: str) -> ButcherTableau:
    """Look up a tableau by name; raises ``ValueError`` listing the known names."""
    try:
        return TABLEAUS[name]
    except KeyError:
        raise ValueError(f"unknown scheme {name!r}; known schemes: {sorted(TABLEAUS)}") from None


def lawson_step(
    tableau: ButcherTableau,
    L: jax.Array,
    N: Callable[[jax.Array, jax.Array], jax.Array],
    h: float | jax.Array,
) -> StepFn:
    """Return the Lawson (integrating-factor) RK step ``step(u, t) -> u(t + h)``.

    Args:
        tableau: explicit RK tableau (static Python floats).
        L: diagonal of the linear operator, broadcastable against ``u`` (complex allowed).
        N: nonlinear part ``N(u, t)``, same shape and dtype as ``u``.
        h: step size (may be a traced scalar).

    All exponential factors ``exp(d h L)`` for the distinct exponents ``d``
    (``c_i``, ``c_i - c_j``, ``1 - c_j``, ``1``) are computed once here, outside
    the returned function; zero entries of ``A`` and ``b`` are skipped
    statically.  The returned function is pure and jit/vmap/scan friendly.
    """
    L = jnp.asarray(L)
    a, b, c = tableau.a, tableau.b, tableau.c
    s = tableau.stages

    exps: dict[float, jax.Array] = {}

    def E(d: float) -> jax.Array | None:
        """exp(d h L), or None for d == 0 (identity)."""
        if d == 0.0:
            return None
        if d not in exps:
            exps[d] = jnp.exp((d * h) * L)
        return exps[d]

    def mul(factor: jax.Array | None, x: jax.Array) -> jax.Array:
        return x if factor is None else factor * x

    # Precompute all factors now (eagerly, once per lawson_step call).
    stage_factors = [E(c[i]) for i in range(s)]
    coupling = [[(j, a[i][j], E(c[i] - c[j])) for j in range(i) if a[i][j] != 0.0] for i in range(s)]
    final_lin = E(1.0)
    final = [(j, b[j], E(1.0 - c[j])) for j in range(s) if b[j] != 0.0]

    def step(u: jax.Array, t: jax.Array) -> jax.Array:
        k: list[jax.Array | None] = [None] * s
        needed = {j for row in coupling for j, _, _ in row} | {j for j, _, _ in final}
        for i in range(s):
            if i not in needed:
                continue
            Ui = mul(stage_factors[i], u)
            for j, aij, fac in coupling[i]:
                Ui = Ui + (h * aij) * mul(fac, k[j])
            k[i] = N(Ui, t + c[i] * h)
        out = mul(final_lin, u)
        for j, bj, fac in final:
            out = out + (h * bj) * mul(fac, k[j])
        return out

    return step


def integrate(
    step: StepFn,
    u0: jax.Array,
    t0: float | jax.Array,
    h: float | jax.Array,
    n_steps: int,
    save_every: int,
    unroll: int | bool = 1,
) -> jax.Array:
    """Run ``step`` for ``n_steps`` steps of size ``h`` and save every ``save_every``-th state.

    Returns an array of shape ``(n_steps // save_every + 1, *u0.shape)``; row
    ``m`` is the state at time ``t0 + m * save_every * h`` and row 0 is ``u0``.
    ``n_steps`` must be a non-negative multiple of ``save_every`` (both static
    Python ints).  Step ``q`` is evaluated at ``t0 + q * h`` (computed from the
    integer step index, so times do not accumulate round-off).

    Implemented as a nested :func:`jax.lax.scan`: the outer scan emits one
    snapshot per iteration, the inner scan runs ``save_every`` steps.
    ``unroll`` is passed to the inner scan (``True`` unrolls it fully): on CPU
    unrolling removes per-iteration loop overhead at the price of compile time.
    """
    n_steps, save_every = int(n_steps), int(save_every)
    if save_every < 1:
        raise ValueError(f"save_every must be >= 1, got {save_every}")
    if n_steps < 0 or n_steps % save_every:
        raise ValueError(f"n_steps ({n_steps}) must be a non-negative multiple of save_every ({save_every})")
    n_out = n_steps // save_every
    u0 = jnp.asarray(u0)
    t0 = jnp.asarray(t0, dtype=jnp.result_type(float))
    h = jnp.asarray(h, dtype=t0.dtype)

    def inner(carry, q):
        u, m = carry
        t = t0 + (m * save_every + q) * h
        return (step(u, t), m), None

    def outer(u, m):
        (u, _), _ = jax.lax.scan(inner, (u, m), jnp.arange(save_every), unroll=unroll)
        return u, u

    if n_out == 0:
        return u0[None]
    _, saved = jax.lax.scan(outer, u0, jnp.arange(n_out))
    return jnp.concatenate([u0[None], saved], axis=0)


def lawson_step_varying(
    tableau: ButcherTableau,
    lin_integral: Callable[[jax.Array, jax.Array], jax.Array],
    N: Callable[[jax.Array, jax.Array], jax.Array],
    h: float | jax.Array,
) -> StepFn:
    r"""The Lawson RK step for a diagonal linear part that varies in time, ``du/dt = L(t) u + N(u, t)``.

    ``lin_integral(t, s)`` is :math:`G(t, s) = \int_t^{t+s} L(\tau)\,d\tau` (broadcastable against ``u``).
    With :math:`v(\tau) = e^{-G(t, \tau - t)} u(\tau)` the linear part is again integrated exactly; the
    factors between stages are :math:`e^{G(t, c_i h) - G(t, c_j h)}`, computed in every step from
    integrals local to the step (no large cumulative integral is differenced).  For a constant ``L``,
    ``G(t, s) = s L`` and this is :func:`lawson_step` up to round-off.
    """
    a, b, c = tableau.a, tableau.b, tableau.c
    s = tableau.stages
    coupling = [[(j, a[i][j]) for j in range(i) if a[i][j] != 0.0] for i in range(s)]
    final = [(j, b[j]) for j in range(s) if b[j] != 0.0]
    needed = {j for row in coupling for j, _ in row} | {j for j, _ in final}
    offsets = sorted({0.0, 1.0, *c})

    def step(u: jax.Array, t: jax.Array) -> jax.Array:
        G = {d: (0.0 if d == 0.0 else lin_integral(t, d * h)) for d in offsets}

        def fac(d_to: float, d_from: float):
            return None if d_to == d_from else jnp.exp(G[d_to] - G[d_from])

        def mul(factor, x):
            return x if factor is None else factor * x

        k: list[jax.Array | None] = [None] * s
        for i in range(s):
            if i not in needed:
                continue
            Ui = mul(fac(c[i], 0.0), u)
            for j, aij in coupling[i]:
                Ui = Ui + (h * aij) * mul(fac(c[i], c[j]), k[j])
            k[i] = N(Ui, t + c[i] * h)
        out = mul(fac(1.0, 0.0), u)
        for j, bj in final:
            out = out + (h * bj) * mul(fac(1.0, c[j]), k[j])
        return out

    return step
