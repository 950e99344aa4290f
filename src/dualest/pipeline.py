"""From a training set to estimates: fit the ROMs, build the filter parameters, run the estimators.

``fit_roms(train, rank, rom)`` fits both ROMs as a :class:`~dualest.tuning.RomChoice` says (the
filter-chosen settings are then chosen by :mod:`dualest.selection`); ``filter_params`` turns the
models, a sensor layout and a :class:`~dualest.tuning.Tuning` into the estimators' parameter
pytrees (plain arrays: they can be saved); ``run`` runs a chosen set of estimators over a batch of
measurement sequences on one engine.
"""

from __future__ import annotations

import warnings
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from .data import TrajectorySet
from .errors import ConfigError, DataError, DualestWarning, SelectionWarning
from .estimators import engine as eng
from .estimators.engine import check_measurements  # noqa: F401  (part of the pipeline's API)
from .estimators.params import AdaptiveParams, Estimate, FilterParams, KFParams, with_model_error
from .estimators.spec import EstimatorSpec
from .rom import Models, fit_models, leave_one_out_residual_cov
from .rom.joint import RIDGE_GRID
from .choice import LeaveOneOut
from .sensors import PointSensors
from .tuning import RomChoice, Tuning


def fit_roms(train: TrajectorySet, rank: int, rom: RomChoice | None = None, method: str = "auto") -> Models:
    """Robust and polytopic ROMs as ``rom`` says (default: the paper's); a ridge chosen by filter error
    starts from the one-step choice, which :func:`dualest.selection.refit_by_filter` then replaces."""
    rom = RomChoice() if rom is None else rom
    rom.check_params(train.params)
    kw = {}
    if rom.local_fit == "joint":
        ridge = rom.ridge
        if isinstance(ridge, LeaveOneOut) and ridge.criterion == "filter":
            ridge = LeaveOneOut(ridge.candidates(RIDGE_GRID), "one-step")
        kw = {"degree": rom.degree, "ridge": ridge}
    else:
        kw = {"local_rank": rom.local_rank}
    with warnings.catch_warnings():
        if rom.ridge_by_filter:  # the one-step ridge is only the start: the filter's choice replaces it and warns
            warnings.simplefilter("ignore", SelectionWarning)
        return fit_models(train, rank, weights=rom.weights, local_fit=rom.local_fit, method=method, **kw)


def filter_params(models: Models, train: TrajectorySet, sensors: PointSensors, noise_std: float,
                  tuning: Tuning) -> FilterParams:
    """The estimators' parameter pytrees (:class:`~dualest.estimators.params.FilterParams`).

    ``H = C U`` (the sensors' rows of the POD basis), ``R = noise_std^2 I``; the state prior of
    ``tuning.state_prior`` from the training POD coefficients; ``Q`` of ``tuning.process_noise``
    (:func:`process_noise_scale`);
    p's prior and random walk of ``tuning.parameter`` on the training range ``[lo, hi]``.
    """
    if not (np.isfinite(noise_std) and noise_std > 0):
        raise ConfigError(f"noise_std must be positive, got {noise_std}")
    U = models.robust.U
    r = U.shape[1]
    if sensors.n_state != U.shape[0]:
        raise DataError(f"the sensors are declared for a state of {sensors.n_state} values, but the model's "
                        f"snapshots have {U.shape[0]}")
    H = jnp.asarray(sensors.reduced(U))
    R = noise_std**2 * jnp.eye(sensors.n_meas)
    x_train = train.snapshots.reshape(-1, train.n_space) @ U
    sp = tuning.state_prior
    if sp.start == "training-mean":
        mean = x_train.mean(axis=0)
        m0 = jnp.asarray(mean)
        d = x_train - mean
        P0 = sp.cov_scale * (d.T @ d) / x_train.shape[0]
    else:
        m0 = jnp.zeros(r)
        P0 = sp.cov_scale * (x_train.T @ x_train) / x_train.shape[0]
    lo, hi = models.polytopic.p_range
    dp = hi - lo
    pm = tuning.parameter
    d = models.polytopic.n_params
    p_var0 = _per_component(pm.prior_var, d, "prior_var") if pm.prior_var is not None else dp**2 / 12.0
    p0 = (np.mean(models.polytopic.params, axis=0) if d else float(np.mean(models.polytopic.params))) \
        if pm.prior_mean is None else _per_component(pm.prior_mean, d, "prior_mean")
    if not np.all((lo <= p0) & (p0 <= hi)):
        raise ConfigError(f"ParameterModel.prior_mean = {p0} is outside the training range [{lo}, {hi}]")
    pn = tuning.process_noise
    if pn.source == "robust":
        Q_adaptive = models.robust.Q
    elif pn.source == "own":
        Q_adaptive = models.polytopic.Q
    else:
        Q_adaptive = leave_one_out_residual_cov(models.polytopic, train.snapshots, train.params)
    scale = process_noise_scale(models, pn)
    robust = KFParams(
        A=jnp.asarray(models.robust.A), Q=jnp.asarray(models.robust.Q), H=H, R=R, m0=m0,
        P0=jnp.asarray(P0), p=jnp.asarray(np.nan),
    )
    adaptive = AdaptiveParams(
        operators=jnp.asarray(models.polytopic.operators), centers=jnp.asarray(models.polytopic.params),
        Q=scale * jnp.asarray(Q_adaptive), H=H, R=R, m0=m0, P0=jnp.asarray(P0), p0=jnp.asarray(p0),
        p_var0=jnp.asarray(p_var0), q_p=jnp.asarray((pm.walk_std_per_step * dp) ** 2),
        p_changes=jnp.asarray(float(pm.changes)),
    )
    return FilterParams(robust, adaptive, bank_Q=jnp.asarray(Q_adaptive))


def process_noise_scale(models: Models, process_noise) -> float:
    """The polytopic filters' process-noise scale: ``process_noise.scale``, or where it is chosen
    (:class:`~dualest.tuning.ProcessNoise` with a ``LeaveOneOut``) the one
    :func:`dualest.selection.refit_by_filter` stored in the polytopic model's ``fit_info`` (1 before that choice)."""
    if not process_noise.chosen:
        return float(process_noise.scale)
    return float((models.polytopic.fit_info or {}).get("process_noise_scale", 1.0))


def _per_component(v, d: int | None, name: str):
    """A :class:`~dualest.tuning.ParameterModel` value for a scalar parameter, or one per component of a vector."""
    if d is None:
        return v
    a = np.asarray(v, dtype=float)
    if a.shape != (d,):
        raise ConfigError(f"ParameterModel.{name} must give one value per component of the {d}-component parameter, "
                          f"got {v!r}")
    return a


def run(fp: FilterParams, ys, specs: Sequence[EstimatorSpec], *, p_true=None, engine: str = "numba",
        threads: int | None = None) -> dict[str, Estimate]:
    """The estimators ``specs`` over ``ys (batch, time, m)`` on ``engine``; returns ``{spec.id: Estimate}``,
    each field ``(batch, time, ...)``; the ``p_var`` of every estimate of p includes ``fp.p_model_var``
    (:func:`dualest.estimators.params.with_model_error`).  ``p_true`` is needed only by the known-p reference:
    ``(batch,)``, one value per sequence, or ``(batch, time)``, the true p at every step (a p that changes:
    :func:`dualest.estimators.engine.run_known_p_series`)."""
    eng.check_engine(engine)
    ys = check_measurements(ys, int(np.shape(fp.robust.H)[0]))
    series = None
    d = np.shape(fp.adaptive.centers)[1] if np.ndim(fp.adaptive.centers) == 2 else None
    if p_true is not None and d is not None:  # a vector parameter: one (d,) vector per sequence
        p_true = np.asarray(p_true, dtype=float)
        if p_true.shape != (ys.shape[0], d) or not np.isfinite(p_true).all():
            raise DataError(f"p_true must be finite with shape ({ys.shape[0]}, {d}), one {d}-component parameter per "
                            f"measurement sequence; got {p_true.shape}")
        lo, hi = np.min(fp.adaptive.centers, axis=0), np.max(fp.adaptive.centers, axis=0)
        out = np.flatnonzero(np.any((p_true < lo) | (p_true > hi), axis=1))
        if out.size and any(s.params == "known-p" for s in specs):
            warnings.warn(DualestWarning(f"true p of sequences {out.tolist()} outside the training box: the known-p "
                                         "reference runs at the clipped value"), stacklevel=2)
    elif p_true is not None:
        p_true = np.asarray(p_true, dtype=float)
        if p_true.shape == ys.shape[:2]:
            if np.all(p_true == p_true[:, :1]):
                p_true = p_true[:, 0]
            else:
                series, p_true = p_true, p_true[:, 0]
        if p_true.shape != (ys.shape[0],):
            raise DataError(f"p_true must have shape ({ys.shape[0]},), one per measurement sequence, or "
                            f"{ys.shape[:2]}, one per step; got {p_true.shape}")
        if not np.isfinite(p_true).all() or (series is not None and not np.isfinite(series).all()):
            raise DataError("p_true must be finite")
        lo, hi = float(np.min(fp.adaptive.centers)), float(np.max(fp.adaptive.centers))
        whole = p_true[:, None] if series is None else series
        out = np.flatnonzero(np.any((whole < lo) | (whole > hi), axis=1))
        if out.size and any(s.params == "known-p" for s in specs):
            what = p_true[out].tolist() if series is None else "(t)"
            warnings.warn(DualestWarning(f"true p {what} (sequences {out.tolist()}) outside the training range "
                                         f"[{lo:g}, {hi:g}]: the known-p reference runs at the clipped value"),
                          stacklevel=2)
    ids = [s.id for s in specs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"estimator identifiers must be distinct, got {ids}")
    out = {s.id: eng.run_known_p_series(s, fp, series, ys) if series is not None and s.params == "known-p"
           else eng.run(s, eng.params_for(s, fp, p_true), ys, engine=engine, threads=threads) for s in specs}
    if fp.p_model_var is not None:  # every estimate of p reports the model's own error in p too
        out = {k: with_model_error(e, fp.adaptive.centers, fp.p_model_var, getattr(s, "weights", None))
               if s.estimates_p else e
               for (k, e), s in zip(out.items(), specs)}
    return out
