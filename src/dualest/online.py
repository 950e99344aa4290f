r"""Online step API: one new measurement at a time, for a running experiment.

What an embedded controller calls::

    from dualest import online
    state = online.init(spec, params)               # prior, k = -1
    for y_k in sensor_stream:                        # (m,) per call, NaN = sensor missing
        state, e = online.step(state, y_k)           # e.x, e.x_var, e.p, e.p_var, e.nis, e.n_reported, e.innovation

From a fitted :class:`dualest.model.Model`, ``state = model.estimator("jkf").online()`` is the prior with
everything ``model.run`` reports (the model's own error in p included in ``p_var``).  In general,
``spec`` is an :class:`~dualest.estimators.EstimatorSpec` (e.g. ``model.spec("jkf")``) and ``params`` the
parameter pytree it runs on
(:func:`dualest.estimators.params_for`; ``model.params.adaptive`` for the jKF and the mKF,
``model.params.robust`` for rROM-KF).  ``step`` is pure: it returns a new state and never
modifies the one it is given, so a state can be kept, copied or replayed.  The sequence of
``step`` calls equals the batch filter step by step (tested).

The estimate is reduced (``e.x``, r values); its full state is ``model.reconstruct(spec.id, e.x, e.p)``.

Engines: ``"numba"`` (default) runs the compiled step (a few microseconds of work plus the Python
call); ``"jax"`` calls the jitted JAX step once per measurement (the reference, dominated by JAX
dispatch: 100+ us per call on a CPU).

Input validation: ``y_k`` must have shape ``(m,)`` and hold finite numbers or NaN (a missing
sensor); anything else raises :class:`dualest.errors.DataError` before any computation, and the
state is unchanged.
"""

from __future__ import annotations

from bisect import bisect_right
from typing import Any, NamedTuple

import numpy as np

from .errors import DataError
from .estimators import engine as eng
from .estimators import numba as nb
from .estimators.numba.runner import MeasurementError
from .estimators.params import Estimate, model_error_at
from .estimators.spec import EstimatorSpec

__all__ = ["OnlineFilter", "OnlineState", "init", "step"]


class OnlineFilter(NamedTuple):
    """The immutable part of an online estimator: its spec, engine, prepared parameters, sizes."""

    spec: EstimatorSpec
    engine: str
    m: int
    r: int
    prepared: Any  # the compiled engine's Prepared ("numba") or the jitted step ("jax")
    params: Any
    model_var: tuple | None = None  # (nodes, the model's error variance in p at each) for the estimates of p


class OnlineState(NamedTuple):
    """Filter state after ``k + 1`` measurements (``k = -1``: the prior).

    ``carry`` is, for the compiled engine, its ``Carry`` ``(mean, cov)`` (the KFs), for the jKF its
    ``JKFCarry`` ``(mean, cov, drift)`` (over ``[p; x]``, the parameter first; drift: the running mean of p's
    normalised corrections), for the mKF its ``MKFCarry`` ``(mean, cov, [p, var p, drift], sensitivity)`` or,
    for the MMKF, its ``MMKFCarry`` ``(means, covs, logp)`` (one KF per local model, their log-probabilities),
    NumPy arrays with a leading axis of one; for the JAX engine, the estimator's JAX carry (``JointCarry``,
    ``DualCarry`` with their drift).
    """

    filter: OnlineFilter
    carry: Any
    k: int


def init(spec: EstimatorSpec, params, engine: str = "numba", p_model_var=None) -> OnlineState:
    """Validate ``params`` once, and return the prior state (no measurement used yet).  ``p_model_var``: the
    model's own error variance in p at each node (``model.params.p_model_var``), reported in every ``p_var``
    on top of the filter's (:func:`dualest.estimators.params.with_model_error`)."""
    eng.check_engine(engine)
    mv = None
    if p_model_var is not None and spec.estimates_p:
        nodes, var = np.asarray(params.centers, dtype=float), np.asarray(p_model_var, dtype=float)
        if var.shape != nodes.shape:
            raise DataError(f"p_model_var must have one value per node, shape {nodes.shape}; got {var.shape}")
        # a scalar p: the nodes and values as lists for _interp; a vector: the arrays and the spec's weights
        mv = (nodes.tolist(), var.tolist()) if nodes.ndim == 1 else (nodes, var, getattr(spec, "weights", None))
    if engine == "numba":
        prep = eng.prepare(spec, params, batch=1)
        return OnlineState(OnlineFilter(spec, engine, prep.m, prep.r, prep, params, mv), nb.init_carry(prep), -1)
    import jax

    m, r = (int(n) for n in np.shape(params.H))  # the JAX engine runs any weight function and sigma-point scheme
    e = eng.build(spec)
    stepper = jax.jit(lambda carry, y: e.step(params, carry, y))
    return OnlineState(OnlineFilter(spec, engine, m, r, stepper, params, mv), e.init(params), -1)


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


def step(state: OnlineState, y) -> tuple[OnlineState, Estimate]:
    """One predict/update with the measurement ``y (m,)``; returns the new state and its estimate
    (``x (r,)``, ``x_var (r,)``, ``innovation (m,)``, scalars ``p, p_var, nis, n_reported``)."""
    flt = state.filter
    k = state.k + 1
    if flt.engine == "jax":
        carry, e = flt.prepared(state.carry, _check_y(y, flt.m, k))
    else:
        try:  # the compiled step checks y (shape, numbers, no infinity) before it computes anything
            carry, e = nb.step(flt.prepared, state.carry, y)
        except MeasurementError as exc:
            raise DataError(f"measurement {k}: {exc}") from None
    if flt.model_var is not None and len(flt.model_var) == 3:  # a vector parameter: per component
        e = tuple.__new__(Estimate, (e[0], e[1], e[2], np.asarray(e[3], dtype=float) + model_error_at(e[2], *flt.model_var),
                                     *e[4:]))
    elif flt.model_var is not None:  # built without NamedTuple._replace (a microsecond per call)
        e = tuple.__new__(Estimate, (e[0], e[1], e[2], e[3] + _interp(float(e[2]), *flt.model_var), *e[4:]))
    return OnlineState(flt, carry, k), e


def _interp(p: float, nodes: list, values: list) -> float:
    """``np.interp(p, nodes, values)`` for one float on Python lists (a quarter of its cost per call)."""
    i = bisect_right(nodes, p)
    if i == 0:
        return values[0]
    if i == len(nodes):
        return values[-1]
    a, b = nodes[i - 1], nodes[i]
    return values[i - 1] + (values[i] - values[i - 1]) * (p - a) / (b - a)
