"""Signal analysis of the lift or wake velocity: end of the transient and Strouhal number.

Pure functions of ``(t, signal)`` arrays (no OpenFOAM, no files):
:func:`settled_time` detects the end of the transient from the cycle envelope
(:func:`shedding_cycles`), :func:`strouhal` measures the shedding frequency,
and :func:`williamson_strouhal` is the reference it is validated against.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ...errors import NotSettledError

__all__ = [
    "NotSettledError",
    "settled_time",
    "shedding_cycles",
    "strouhal",
    "williamson_strouhal",
]

FloatArray = NDArray[np.float64]


def williamson_strouhal(Re: float | FloatArray) -> float | FloatArray:
    """Williamson's (1989) fit of the Strouhal number, parallel shedding.

    ``St = -3.3265 / Re + 0.1816 + 1.6e-4 Re`` for ``49 < Re < 178``
    (C. H. K. Williamson, J. Fluid Mech. 206, 579-627, 1989); e.g.
    ``St(60) = 0.1357``, ``St(100) = 0.1643``.
    """
    Re_arr = np.asarray(Re, dtype=float)
    st = -3.3265 / Re_arr + 0.1816 + 1.6e-4 * Re_arr
    return float(st) if st.ndim == 0 else st


def _upward_crossings(t: FloatArray, s: FloatArray) -> FloatArray:
    """Times where ``s`` crosses 0 upwards, linearly interpolated."""
    idx = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    s0, s1 = s[idx], s[idx + 1]
    return t[idx] + (t[idx + 1] - t[idx]) * (-s0) / (s1 - s0)


def _reference_level(s: FloatArray) -> float:
    """Mid-range of the last quarter of the record (the mean of a settled cycle)."""
    tail = s[-max(len(s) // 4, 2):]
    return 0.5 * (float(np.max(tail)) + float(np.min(tail)))


def shedding_cycles(t: FloatArray, signal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cycle start times ``(n + 1,)`` and peak-to-peak amplitudes ``(n,)`` of a signal.

    Cycles run between consecutive upward crossings of the signal's reference
    level (mid-range of the last quarter of the record).
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signal, dtype=float)
    if t.shape != s.shape or t.ndim != 1:
        raise ValueError("t and signal must be 1-D arrays of equal length")
    s = s - _reference_level(s)
    tc = _upward_crossings(t, s)
    amps = np.empty(max(len(tc) - 1, 0))
    for i in range(len(tc) - 1):
        m = (t >= tc[i]) & (t <= tc[i + 1])
        amps[i] = np.ptp(s[m]) if m.any() else 0.0
    return tc, amps


def _decay_ratio(g: FloatArray, max_ratio: float) -> float:
    """Per-cycle ratio of geometrically decaying log-amplitude changes ``g`` (0 if noisy)."""
    if np.any(g == 0) or not (np.all(g > 0) or np.all(g < 0)):
        return 0.0  # changes of both signs: fluctuating about the limit cycle
    a = np.abs(g)
    rho = (a[-1] / a[0]) ** (1.0 / (len(a) - 1))
    return float(np.clip(rho, 0.0, max_ratio))


def settled_time(
    t: FloatArray,
    signal: FloatArray,
    *,
    rel_tol: float = 0.01,
    n_cycles: int = 3,
    min_relative_amplitude: float = 0.9,
    max_ratio: float = 0.98,
) -> float:
    """End of the transient of an oscillating signal, by its cycle envelope.

    The signal (lift coefficient or wake transverse velocity) is cut into
    cycles between upward crossings of its reference level
    (:func:`shedding_cycles`); ``A_i`` is the peak-to-peak amplitude of cycle
    ``i`` and ``g_i = ln(A_{i+1} / A_i)`` its relative change to the next
    cycle.  The flow is settled from cycle ``k + 1`` on, for the first ``k``
    such that over the ``n_cycles`` changes ``g_{k-n_cycles+1} .. g_k``:

    1. every change is below ``rel_tol`` (the envelope changes by less than
       1% between consecutive cycles, by default);
    2. the amplitudes are at least ``min_relative_amplitude`` times that of
       the last complete cycle (rejects a slowly growing linear phase);
    3. the change still to come is below ``rel_tol``.  Near the limit cycle
       the log-amplitude obeys the linearised Landau equation, so successive
       changes decay geometrically, ``g_{i+1} = rho g_i`` with
       ``rho = exp(-2 sigma T)``; the remaining change is then
       ``|g_k| rho / (1 - rho)``, with ``rho`` fitted on the window (clipped
       to ``max_ratio``; 0 when the changes have both signs, i.e. the
       envelope only fluctuates).  Near the shedding threshold (``Re = 50``)
       ``rho`` is close to 1 and condition 1 alone would stop far too early.

    Returns the start time of cycle ``k + 1``.  Raises
    :class:`NotSettledError` (a ``ValueError``, with an extrapolated settling
    time when possible) if no such cycle exists.
    """
    tc, A = shedding_cycles(t, signal)
    if len(A) < n_cycles + 1:
        raise NotSettledError(
            f"only {len(A)} complete cycles in the record (t = {t[0]:g}..{t[-1]:g}); "
            f"need at least {n_cycles + 1} to test for a settled envelope"
        )
    if np.any(A <= 0):
        raise NotSettledError("the signal does not oscillate")
    g = np.diff(np.log(A))
    A_last = A[-1]
    remaining = np.full(len(g), np.inf)
    for k in range(n_cycles - 1, len(g)):
        w = g[k - n_cycles + 1: k + 1]
        rho = _decay_ratio(w, max_ratio)
        remaining[k] = abs(w[-1]) * rho / (1.0 - rho)
        amps = A[k - n_cycles + 1: k + 2]
        if (np.all(np.abs(w) < rel_tol) and np.all(amps >= min_relative_amplitude * A_last)
                and remaining[k] < rel_tol):
            return float(tc[k + 1])
    # extrapolate the geometric decay of the last window
    w = g[-n_cycles:]
    rho = _decay_ratio(w, max_ratio)
    period = float(np.mean(np.diff(tc[-n_cycles - 1:])))
    estimate = None
    if 0 < rho < 1 and remaining[-1] > 0:
        m = max(0.0, math.log(rel_tol / remaining[-1]) / math.log(rho))
        estimate = float(tc[-1] + (m + 1) * period)
    raise NotSettledError(
        f"the cycle envelope has not settled to {rel_tol:.1%}: last per-cycle changes "
        f"{np.array2string(np.abs(g[-4:]), precision=4)}, extrapolated remaining change "
        f"{remaining[-1]:.3g}; amplitudes {np.array2string(A[-4:], precision=4)}"
        + (f"; expected to settle near t = {estimate:.0f}" if estimate is not None else "")
        + ": run longer",
        estimate,
    )


def strouhal(t: FloatArray, signal: FloatArray, *, D: float = 1.0, U: float = 1.0) -> float:
    """Strouhal number ``St = f D / U`` of an oscillating signal (lift or wake ``v``).

    ``f`` is the inverse of the mean period between the first and last upward
    crossings of the signal's mean (linearly interpolated zero crossings), which
    is accurate to a small fraction of the sampling step for a periodic signal.
    Use a signal with one peak per shedding cycle (lift, or the transverse
    velocity on the wake centreline; the streamwise velocity oscillates at 2 f).
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signal, dtype=float)
    s = s - s.mean()
    tc = _upward_crossings(t, s)
    if len(tc) < 2:
        raise ValueError("need at least two upward zero crossings to measure a frequency")
    f = (len(tc) - 1) / (tc[-1] - tc[0])
    return float(f * D / U)
