r"""A parameter that changes in time: a piecewise-linear schedule ``p(t)``.

A :class:`Schedule` is a table of ``(times, values)``: between two entries ``p`` is the linear
interpolation, before the first entry it is the first value and after the last entry the last value.
A *jump* is two entries at the same time (the value before, then the value after); ``p`` is
right-continuous there, ``p(t_jump)`` is the value after.  At most two entries may share a time.

The systems use it for ``nu(p(t))``, ``omega(p(t))`` (the Burgers forcing phase is
:math:`\varphi(t) = \int_0^t \omega(p(s))\,ds`), the data layer to carry the true ``p(t)`` of a
trajectory.  :meth:`Schedule.integral` is exact for the piecewise-linear table (the trapezoid rule
on each segment, which is exact for a linear function), so it is exact to round-off; the same
formulas run on JAX arrays (:func:`value_arrays`, :func:`integral_arrays` take the array module),
which the Burgers solver uses inside its jit-compiled step.

This module sits in the lowest layer (numpy only) so that both :mod:`dualest.systems` and
:mod:`dualest.data` can import it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Schedule", "integral_arrays", "value_arrays"]


@dataclass(frozen=True, eq=False)
class Schedule:
    """Piecewise-linear parameter schedule ``p(t)`` (see the module docstring).

    Attributes:
        times: nondecreasing entry times, shape ``(K,)``, ``K >= 1`` (two equal times make a jump).
        values: the parameter at those times, shape ``(K,)``.
    """

    times: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        try:
            t = np.array(self.times, dtype=float).reshape(-1) if np.ndim(self.times) <= 1 else None
            v = np.array(self.values, dtype=float).reshape(-1) if np.ndim(self.values) <= 1 else None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"a schedule's times and values must be numbers: {exc}") from exc
        if t is None or v is None:
            raise ValueError("a schedule's times and values must be one-dimensional")
        if t.size < 1 or t.shape != v.shape:
            raise ValueError(f"a schedule needs as many times as values (>= 1), got {t.size} and {v.size}")
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise ValueError("a schedule's times and values must be finite")
        d = np.diff(t)
        if np.any(d < 0):
            k = int(np.flatnonzero(d < 0)[0])
            raise ValueError(f"a schedule's times must be nondecreasing: t[{k + 1}] = {t[k + 1]:g} < t[{k}] = {t[k]:g}")
        if np.any((d[:-1] == 0) & (d[1:] == 0)):
            raise ValueError("at most two schedule entries may share a time (a jump is: value before, value after)")
        t.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def constant(cls, p: float) -> "Schedule":
        return cls([0.0], [float(p)])

    @classmethod
    def jump(cls, p0: float, p1: float, at: float) -> "Schedule":
        """``p0`` before ``at``, ``p1`` from ``at`` on."""
        return cls([at, at], [p0, p1])

    @classmethod
    def ramp(cls, p0: float, rate: float, start: float, stop: float) -> "Schedule":
        """``p0`` until ``start``, then ``p0 + rate (t - start)`` until ``stop``, then constant."""
        if not stop >= start:
            raise ValueError(f"a ramp needs stop >= start, got start={start}, stop={stop}")
        return cls([start, stop], [p0, p0 + rate * (stop - start)])

    @classmethod
    def sinusoid(cls, mean: float, amplitude: float, period: float, stop: float, *, start: float = 0.0,
                 points_per_period: int = 256) -> "Schedule":
        """``mean + amplitude sin(2 pi (t - start) / period)`` on ``[start, stop]``, as a table of
        ``points_per_period`` linear pieces per period (the schedule *is* that table: its largest
        distance from the sine is ``amplitude (pi / points_per_period)^2 / 2``, 7.5e-5 amplitude at 256);
        ``mean`` before ``start``, the last table value after ``stop``."""
        if not (period > 0 and stop > start and points_per_period >= 4):
            raise ValueError("a sinusoid needs period > 0, stop > start and points_per_period >= 4")
        n = max(2, int(math.ceil((stop - start) / period * points_per_period)) + 1)
        t = np.linspace(start, stop, n)
        return cls(t, mean + amplitude * np.sin(2.0 * np.pi * (t - start) / period))

    @classmethod
    def of(cls, p) -> "Schedule":
        """``p`` itself if it is a schedule, else :meth:`constant` of the number ``p``."""
        return p if isinstance(p, Schedule) else cls.constant(float(p))

    # ------------------------------------------------------------------ evaluation

    @property
    def is_constant(self) -> bool:
        return bool(np.all(self.values == self.values[0]))

    def __call__(self, t) -> np.ndarray | float:
        """``p(t)``, vectorised over ``t`` (a float for a scalar ``t``)."""
        out = value_arrays(np, self.times, self.values, np.asarray(t, dtype=float))
        return float(out) if np.ndim(out) == 0 else out

    def integral(self, a, b) -> np.ndarray | float:
        r""":math:`\int_a^b p(s)\,ds` (signed), exact for the table to round-off, vectorised over ``a``, ``b``."""
        out = integral_arrays(np, self.times, self.values, np.asarray(a, dtype=float), np.asarray(b, dtype=float))
        return float(out) if np.ndim(out) == 0 else out

    def bounds(self) -> tuple[float, float]:
        return float(self.values.min()), float(self.values.max())

    def padded(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(times, values)`` lengthened to ``k`` entries by repeating the last (same function)."""
        extra = k - self.times.size
        if extra < 0:
            raise ValueError(f"cannot pad a schedule of {self.times.size} entries to {k}")
        return (np.concatenate([self.times, np.full(extra, self.times[-1])]),
                np.concatenate([self.values, np.full(extra, self.values[-1])]))

    def to_dict(self) -> dict:
        return {"times": self.times.tolist(), "values": self.values.tolist()}

    def __eq__(self, other) -> bool:
        return (isinstance(other, Schedule) and np.array_equal(self.times, other.times)
                and np.array_equal(self.values, other.values))

    def __hash__(self) -> int:
        return hash((self.times.tobytes(), self.values.tobytes()))

    def __repr__(self) -> str:
        return f"Schedule(times={self.times.tolist()}, values={self.values.tolist()})"


def value_arrays(xp, times, values, t):
    """``p(t)`` of the table ``(times, values)`` with the array module ``xp`` (numpy or jax.numpy).

    Right-continuous: with ``i`` the last entry with ``times[i] <= t``, ``p`` interpolates between entries
    ``i`` and ``i + 1`` (``times[i + 1] > t`` by construction, so no division by zero at a jump).
    Entries repeated at the end (:meth:`Schedule.padded`) do not change it.
    """
    k = times.shape[0]
    i = xp.searchsorted(times, t, side="right") - 1
    lo = xp.clip(i, 0, k - 1)
    hi = xp.clip(i + 1, 0, k - 1)
    t_lo, t_hi = times[lo], times[hi]
    span = xp.where(t_hi > t_lo, t_hi - t_lo, 1.0)
    w = xp.clip((t - t_lo) / span, 0.0, 1.0)
    inside = (i >= 0) & (i < k - 1)
    mid = values[lo] + w * (values[hi] - values[lo])
    return xp.where(i < 0, values[0], xp.where(inside, mid, values[k - 1]))


def integral_arrays(xp, times, values, a, b):
    r""":math:`\int_a^b p(s)\,ds` of the table with the array module ``xp`` (signed, ``a > b`` allowed).

    Sum over the pieces: the constant before ``times[0]``, each linear segment (trapezoid of the part of
    ``[a, b]`` in it: exact for a linear function) and the constant after ``times[-1]``.  Zero-length
    segments (jumps, padding) contribute nothing.
    """
    a = xp.asarray(a)[..., None]
    b = xp.asarray(b)[..., None]
    t0, t1 = times[:-1], times[1:]
    v0, v1 = values[:-1], values[1:]
    lo = xp.clip(a, t0, t1)
    hi = xp.clip(b, t0, t1)
    span = xp.where(t1 > t0, t1 - t0, 1.0)
    p_lo = v0 + (v1 - v0) * ((lo - t0) / span)
    p_hi = v0 + (v1 - v0) * ((hi - t0) / span)
    inner = xp.sum((hi - lo) * 0.5 * (p_lo + p_hi), axis=-1)
    first, last = times[0], times[-1]
    before = (xp.minimum(b[..., 0], first) - xp.minimum(a[..., 0], first)) * values[0]
    after = (xp.maximum(b[..., 0], last) - xp.maximum(a[..., 0], last)) * values[-1]
    return before + inner + after
