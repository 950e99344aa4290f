"""Checks of a training set: is any trajectory still in its start-up transient?

:func:`transient_report` applies the cylinder study's transient detector
(:func:`~dualest.systems.cylinder.signals.settled_time`, the cycle envelope of
an oscillating signal; its numerics unchanged) to a scalar signal of every
trajectory: by default the first POD coefficient of the trajectory, or the
readings of sensors, or any signal of one's own.  :func:`check` warns
(:class:`UserWarning`) for every trajectory that settles only after its first
snapshot or not at all, naming the trajectory and the time.

How the detector's answer is read.  ``settled_time`` needs ``n_cycles + 1``
complete cycles of evidence and returns the start of the cycle after the
first window of ``n_cycles`` envelope changes that passes its test.  When the
very first window passes, the envelope was already flat from the first
cycle: the trajectory is settled from its first snapshot (or from the first
cycle's start, if the signal took more than a cycle to reach its reference
level, i.e. drifted first).  A later answer is a start-up transient up to
that time.  A signal with too few cycles, or one that does not oscillate, is
*undetermined*: the envelope test does not apply and nothing is claimed.

Snapshots are usually sampled far more coarsely than the solver step the
detector was designed for (the lift at every step): a peak sampled up to half
a step off is up to ``1 - cos(pi dt / T)`` too low, 3% at 12 samples per
period, which alone would fail the 1% test.  The signal is therefore
interpolated by a cubic spline onto a grid ``upsample`` times finer before the
detector runs (peak error ``~(2 pi dt / T)^4 / 384``, 2e-4 at 12 samples per
period).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..errors import DataError, NotSettledError
from ..systems.cylinder.signals import settled_time, shedding_cycles
from .trajectories import TrajectorySet

__all__ = ["Settling", "check", "first_pod_coefficient", "transient_report"]


def _text(p) -> str:
    """A parameter (a number, or a list of components) for a message."""
    return f"({', '.join(f'{v:g}' for v in p)})" if isinstance(p, list) else f"{p:g}"


@dataclass(frozen=True)
class Settling:
    """How one trajectory's transient stands.

    ``status`` is ``"settled"`` (from its first snapshot), ``"transient"``
    (settled from ``settled_time`` on, snapshot ``settled_index``), ``"not
    settled"`` (not within the record) or ``"undetermined"`` (the signal has
    too few cycles or does not oscillate).  ``settled_time`` is ``None`` unless
    the status is settled or transient; ``detail`` says why.
    """

    trajectory: int
    param: float | list  # a vector parameter: its components
    status: str
    settled_time: float | None
    settled_index: int | None
    detail: str


def first_pod_coefficient(snapshots: np.ndarray) -> np.ndarray:
    """``(time,)`` coefficient of the leading POD mode of one ``(time, space)`` trajectory.

    The trajectory's temporal mean is removed first, so the leading mode is
    its largest fluctuation (the shedding of a cylinder wake, a travelling
    wave); the sign is arbitrary, which the envelope test does not see.
    """
    X = np.asarray(snapshots, dtype=float)
    X = X - X.mean(axis=0)
    if X.shape[0] <= X.shape[1]:
        w, V = np.linalg.eigh(X @ X.T)
        return V[:, -1] * math.sqrt(max(float(w[-1]), 0.0))
    w, U = np.linalg.eigh(X.T @ X)
    return X @ U[:, -1]


def _signals(ts: TrajectorySet, signal) -> np.ndarray:
    """``(trajectory, time, k)`` signals of the trajectories."""
    if isinstance(signal, str):
        if signal != "pod":
            raise DataError(f"signal must be 'pod', sensors, state indices, a callable or an array, got {signal!r}")
        return np.stack([first_pod_coefficient(z) for z in ts.snapshots])[:, :, None]
    if callable(signal):
        out = [np.asarray(signal(z), dtype=float) for z in ts.snapshots]
        out = [o[:, None] if o.ndim == 1 else o for o in out]
        if any(o.ndim != 2 or o.shape[0] != ts.n_time for o in out):
            raise DataError(f"the signal function must return ({ts.n_time},) or ({ts.n_time}, k) arrays")
        return np.stack(out)
    if hasattr(signal, "indices") and hasattr(signal, "n_state"):  # sensors.PointSensors
        if signal.n_state != ts.n_space:
            raise DataError(f"sensors read a state of {signal.n_state} entries, the snapshots have {ts.n_space}")
        signal = list(signal.indices)
    arr = np.asarray(signal)
    if arr.ndim == 1 and np.issubdtype(arr.dtype, np.integer):
        if arr.size == 0 or arr.min() < -ts.n_space or arr.max() >= ts.n_space:
            raise DataError(f"state indices {arr.tolist()} are outside the {ts.n_space} space entries")
        return ts.snapshots[:, :, arr]
    arr = np.asarray(signal, dtype=float)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[:2] != (ts.n_traj, ts.n_time):
        raise DataError(
            f"a signal array must be ({ts.n_traj}, {ts.n_time}) or ({ts.n_traj}, {ts.n_time}, k), got {arr.shape}"
        )
    return arr


def _one(t: np.ndarray, s: np.ndarray, upsample: int, opts: dict[str, Any]) -> tuple[str, float | None, str]:
    """``(status, time, detail)`` of one scalar signal."""
    from scipy.interpolate import CubicSpline

    if upsample > 1 and t.size >= 4:
        tf = np.linspace(t[0], t[-1], upsample * (t.size - 1) + 1)
        sf = CubicSpline(t, s)(tf)
    else:
        tf, sf = t, s
    n_cycles = opts["n_cycles"]
    tc, A = shedding_cycles(tf, sf)
    if len(A) < n_cycles + 1 or np.any(A <= 0):
        return "undetermined", None, (
            f"{len(A)} complete cycle(s) of the signal; the envelope test needs {n_cycles + 1} of an oscillation"
        )
    try:
        found = settled_time(tf, sf, **opts)
    except NotSettledError as exc:
        return "not settled", None, str(exc)
    if math.isclose(found, tc[n_cycles], rel_tol=0.0, abs_tol=1e-9 * max(1.0, abs(found))):
        start = t[0] if tc[0] - t[0] <= 1.1 * (tc[1] - tc[0]) else float(tc[0])
        if start == t[0]:
            return "settled", float(t[0]), "the cycle envelope is flat from the first cycle"
        return "transient", start, "the signal drifts before its first cycle; flat from then on"
    return "transient", float(found), "the cycle envelope changes until then"


def transient_report(
    ts: TrajectorySet,
    signal: str | Callable[[np.ndarray], np.ndarray] | Any = "pod",
    *,
    rel_tol: float = 0.01,
    n_cycles: int = 3,
    min_relative_amplitude: float = 0.9,
    max_ratio: float = 0.98,
    upsample: int = 8,
) -> list[Settling]:
    """Per trajectory, the time from which it is settled (a :class:`Settling` each).

    ``signal``: ``"pod"`` (the first POD coefficient of each trajectory,
    :func:`first_pod_coefficient`), a :class:`~dualest.sensors.PointSensors`
    or a sequence of state indices (each reading is tested; the trajectory is
    settled when all are), a function of one ``(time, space)`` trajectory
    returning ``(time,)`` or ``(time, k)``, or an array ``(trajectory, time)``
    or ``(trajectory, time, k)``.  ``rel_tol``, ``n_cycles``,
    ``min_relative_amplitude`` and ``max_ratio`` are those of
    :func:`~dualest.systems.cylinder.signals.settled_time`; ``upsample`` is the
    refinement of the spline the signal is interpolated on (1: none).  Times
    are those of the set (``ts.times``).
    """
    opts = dict(rel_tol=rel_tol, n_cycles=n_cycles, min_relative_amplitude=min_relative_amplitude,
                max_ratio=max_ratio)
    if ts.n_time < 4:
        raise DataError(f"the transient test needs at least 4 snapshots per trajectory, the set has {ts.n_time}")
    sig = _signals(ts, signal)
    out = []
    for i in range(ts.n_traj):
        t = ts.times[i]
        results = [_one(t, sig[i, :, j], upsample, opts) for j in range(sig.shape[2])]
        decided = [r for r in results if r[0] != "undetermined"]
        if not decided:
            status, when, detail = results[0]
        elif any(r[0] == "not settled" for r in decided):
            status, when, detail = next(r for r in decided if r[0] == "not settled")
        else:
            status, when, detail = max(decided, key=lambda r: r[1])  # settled when every reading is
        index = None
        if when is not None:
            index = min(ts.n_time - 1, max(0, math.ceil((when - t[0]) / ts.dt - 1e-9)))
        out.append(Settling(i, ts.params[i].tolist(), status, when, index, detail))
    return out


def check(ts: TrajectorySet, signal: str | Callable[[np.ndarray], np.ndarray] | Any = "pod",
          **options: Any) -> list[Settling]:
    """:func:`transient_report`, warning for every trajectory still in a transient or never settled.

    One :class:`UserWarning` per such trajectory, naming it, its parameter
    and the time it settles from (or the record it did not settle in).
    Trajectories whose signal does not oscillate are not warned about (the
    test does not apply to them).  Returns the report.
    """
    report = transient_report(ts, signal, **options)
    for r in report:
        t = ts.times[r.trajectory]
        if r.status == "transient":
            warnings.warn(
                f"trajectory {r.trajectory} (param {_text(r.param)}) is in a start-up transient until t = "
                f"{r.settled_time:g} (snapshot {r.settled_index} of {ts.n_time}): train on the snapshots "
                f"from there on ({r.detail})",
                UserWarning,
                stacklevel=2,
            )
        elif r.status == "not settled":
            warnings.warn(
                f"trajectory {r.trajectory} (param {_text(r.param)}) has not settled within its record "
                f"(t = {t[0]:g}..{t[-1]:g}): {r.detail}",
                UserWarning,
                stacklevel=2,
            )
    return report
