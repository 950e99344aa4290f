r"""Online step API: one new measurement at a time, for a running experiment.

What an embedded controller calls::

    from dualest import online
    state = online.init(estimator, params)          # prior, k = -1
    for y_k in sensor_stream:                        # (m,) per call, NaN = sensor missing
        state, e = online.step(state, y_k)           # e.x, e.x_var, e.p, e.p_var, e.nis, e.n_reported

``estimator`` is any estimator of :mod:`dualest.estimators` (or its compiled
twin from :mod:`dualest.fast`) and ``params`` the matching parameter pytree
from :func:`dualest.pipeline.filter_params` (``fp.robust`` or ``fp.oracle(p)``
leaves for the KFs as :class:`~dualest.estimators.KFParams`,
``fp.adaptive`` for apROM-jKF / apROM-mKF).  ``step`` is pure: it returns a
new state and never modifies the one it is given, so a state can be kept,
copied or replayed.  The sequence of ``step`` calls equals the batch filter
``estimator.filter(params, ys)`` step by step (tested).

The estimate is reduced (``e.x``, r values); its full state is
``dualest.pipeline.reconstruct(U, e.x, e.p, lift)`` (``lift=None`` for the paper's ``U x``, or one
of ``pipeline.fit_lifts`` for a study with ``Tuning(reconstruction="lifted")``).

Engines: ``"fast"`` (default) runs the compiled step of :mod:`dualest._numba`
(:func:`dualest._numba.step`: a few microseconds of work plus Python call overhead);
``"jax"`` calls ``jax.jit(estimator.step)`` once per measurement (the
reference, dominated by JAX dispatch: 100+ us per call on a CPU).

Input validation: ``y_k`` must have shape ``(m,)`` and hold finite numbers or
NaN (a missing sensor); anything else raises :class:`dualest.errors.DataError`
before any computation, and the state is unchanged.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from . import _numba, fast
from . import estimators as est
from .errors import ConfigError, DataError

__all__ = ["OnlineFilter", "OnlineState", "init", "step"]


class OnlineFilter(NamedTuple):
    """The immutable part of an online estimator: engine, prepared parameters, sizes."""

    name: str
    engine: str
    kind: str
    m: int
    r: int
    prepared: Any  # _numba.Prepared ("fast") or the jitted step ("jax")
    params: Any


class OnlineState(NamedTuple):
    """Filter state after ``k + 1`` measurements (``k = -1``: the prior).

    ``carry`` is, for the fast engine, a :class:`dualest._numba.Carry` ``(mean, cov)``
    (jKF: over ``[p; x]``, the parameter first, as :class:`dualest.estimators.JointCarry`)
    or, for the mKF, a :class:`dualest._numba.MKFCarry` ``(mean, cov, [p, var p], sensitivity)``
    (``sensitivity`` = ``d x_hat / d p``, zero unless the mKF's sensitivity is "recurrent"),
    NumPy arrays with a leading axis of one (a plain tuple of such arrays is accepted too);
    for the JAX engine, the estimator's JAX carry.
    """

    filter: OnlineFilter
    carry: Any
    k: int


def _as_jax_estimator(e) -> est.Estimator:
    if isinstance(e, est.Estimator):
        return e
    if isinstance(e, fast.FastEstimator):
        if e.kind == "kf":
            return est.Estimator(e.name, est.kf_init, est.kf_step)
        if e.kind == "jkf":
            return est.aprom_jkf(e.weights, e.scheme)._replace(name=e.name)
        return est.aprom_mkf(e.weights, e.scheme, e.param_noise, e.sensitivity)._replace(name=e.name)
    raise ConfigError(f"not an estimator: {type(e).__name__}")


def init(estimator, params, engine: str = "fast") -> OnlineState:
    """Validate ``params`` once, and return the prior state (no measurement used yet)."""
    if engine == "fast":
        fe = fast.from_estimator(estimator)
        prep = _numba.prepare(fe.kind, params, weights=fe.weights, scheme=fe.scheme, param_noise=fe.param_noise,
                              sensitivity=fe.sensitivity, batch=1)
        flt = OnlineFilter(fe.name, "fast", fe.kind, prep.m, prep.r, prep, params)
        return OnlineState(flt, _numba.init_carry(prep), -1)
    if engine == "jax":
        import jax

        je = _as_jax_estimator(estimator)
        fe = fast.from_estimator(je)
        fe.prepare(params, batch=1)  # same validation as the fast engine
        stepper = jax.jit(lambda carry, y: je.step(params, carry, y))
        m, r = int(np.shape(params.H)[0]), int(np.shape(params.H)[1])
        kind = fe.kind
        flt = OnlineFilter(je.name, "jax", kind, m, r, stepper, params)
        return OnlineState(flt, je.init(params), -1)
    raise ConfigError(f"engine must be 'fast' or 'jax', got {engine!r}")


def _check_y(y, m: int, k: int) -> np.ndarray:
    try:
        y = np.array(y, dtype=float).reshape(-1) if np.ndim(y) <= 1 else np.array(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataError(f"measurement {k}: must be numeric ({exc})") from None
    if y.shape != (m,):
        raise DataError(f"measurement {k}: expected shape ({m},) for {m} sensors, got {y.shape}")
    if np.isinf(y).any():
        raise DataError(
            f"measurement {k}: infinite value at sensor {int(np.argmax(np.isinf(y)))} "
            "(use NaN to mark a missing sensor value)"
        )
    return y


def step(state: OnlineState, y) -> tuple[OnlineState, est.Estimate]:
    """One predict/update with the measurement ``y (m,)``; returns the new state and its estimate.

    The estimate's fields are those of :class:`dualest.estimators.Estimate` for
    this step (``x (r,)``, ``x_var (r,)``, ``innovation (m,)``, scalars ``p, p_var, nis, n_reported``).
    """
    flt = state.filter
    k = state.k + 1
    if flt.engine == "jax":
        carry, e = flt.prepared(state.carry, _check_y(y, flt.m, k))
        return OnlineState(flt, carry, k), e
    try:  # the compiled step checks y (shape, numbers, no infinity) before it computes anything
        carry, e = _numba.step(flt.prepared, state.carry, y)
    except _numba.MeasurementError as exc:
        raise DataError(f"measurement {k}: {exc}") from None
    return OnlineState(flt, carry, k), e
