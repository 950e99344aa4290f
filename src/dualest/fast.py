"""Compiled estimators with the interface of :mod:`dualest.estimators`: an adapter over :mod:`dualest._numba`.

:class:`FastEstimator` mirrors :class:`dualest.estimators.Estimator` (``filter``,
``filter_batch``, ``init``) for the compiled engine of :mod:`dualest._numba`, which
runs the same filters (same equations, parameter pytrees, sigma points, clip rule,
missing-sensor rule and outputs, innovations included) as compiled loops;
:func:`from_estimator` gives the compiled twin of a JAX estimator and
:func:`make_estimators` / :func:`run_estimators` those of :mod:`dualest.pipeline`.
Equivalence with :mod:`dualest.estimators` is tested to ~1e-9 in
``tests/test_fast.py``.  Supported: :class:`dualest.rom.SoftmaxWeights`,
:class:`dualest.rom.LinearInterpWeights` and
:class:`dualest.filters.unscented.MerweScaledSigmaPoints`; anything else raises
:class:`~dualest.errors.ConfigError` (use the JAX estimators).
"""

from __future__ import annotations

import time
from functools import partial
from typing import NamedTuple

import numpy as np

from . import _numba
from . import estimators as est
from ._numba import Prepared
from ._numba.structs import SigmaArgs as SigmaSpec
from ._numba.weights import WeightArgs as WeightSpec
from .errors import ConfigError, DataError
from .filters.unscented import MerweScaledSigmaPoints

__all__ = [
    "FastEstimator",
    "FastResult",
    "Prepared",
    "rrom_kf",
    "oracle_kf",
    "aprom_jkf",
    "aprom_mkf",
    "from_estimator",
    "make_estimators",
    "run_estimators",
    "run_prepared",
    "warmup",
    "weight_spec",
    "sigma_spec",
    "WeightSpec",
    "SigmaSpec",
]

weight_spec = _numba.weight_spec
sigma_spec = _numba.sigma_spec
warmup = _numba.warmup


class FastResult(NamedTuple):
    """Output of a compiled run: per-step estimates and the final filter state.

    ``estimates`` is an :class:`dualest.estimators.Estimate` of NumPy arrays with
    leading axes ``(batch, time)``; ``final_mean (batch, n)`` and ``final_cov
    (batch, n, n)`` are the last posterior (``n = r + 1`` for the jKF, whose state
    is ``[p; x]``: index 0 is the parameter, as in :class:`dualest.estimators.JointCarry`);
    ``final_param (batch, 2)`` = ``[p, var p]`` and ``final_sensitivity (batch, r)`` =
    ``d x_hat / d p`` (zeros unless the mKF's sensitivity is "recurrent") for the mKF,
    None otherwise.
    """

    estimates: est.Estimate
    final_mean: np.ndarray
    final_cov: np.ndarray
    final_param: np.ndarray | None
    final_sensitivity: np.ndarray | None = None


def _fast_result(res: _numba.Result) -> FastResult:
    f = res.final
    if isinstance(f, _numba.MKFCarry):
        return FastResult(res.estimates, f.mean, f.cov, f.param, f.sensitivity)
    return FastResult(res.estimates, f.mean, f.cov, None)


class FastEstimator(NamedTuple):
    """A compiled estimator; mirrors :class:`dualest.estimators.Estimator`.

    ``kind`` is "kf", "jkf" or "mkf"; ``weights``/``scheme``/``param_noise``/``sensitivity``
    as in :func:`dualest.estimators.aprom_jkf` / :func:`~dualest.estimators.aprom_mkf`.
    """

    name: str
    kind: str
    weights: object = None
    scheme: object = None
    param_noise: str = "innovation"
    sensitivity: str = "none"

    def prepare(self, params, batch: int | None = None) -> Prepared:
        """Validate ``params`` (a ``KFParams`` / ``AdaptiveParams``) and lay it out for the kernels."""
        return _numba.prepare(self.kind, params, weights=self.weights, scheme=self.scheme,
                              param_noise=self.param_noise, sensitivity=self.sensitivity, batch=batch)

    def init(self, params):
        """The prior carry with a leading batch axis (as the JAX ``init``): a :class:`dualest._numba.Carry`
        ``(mean, cov)`` (the jKF's over ``[p; x]``) or :class:`dualest._numba.MKFCarry`
        ``(mean, cov, [p, var p], sensitivity)``."""
        return _numba.init_carry(self.prepare(params))

    def filter(self, params, ys) -> est.Estimate:
        """One measurement sequence ``ys (time, m)``; fields have a leading time axis."""
        ys = np.asarray(ys, dtype=float)
        if ys.ndim != 2:
            raise DataError(f"ys must be (time, m), got shape {ys.shape}")
        res = self.run(params, ys[None], threads=1)
        return est.Estimate(*(None if f is None else f[0] for f in res.estimates))

    def filter_batch(self, params, ys, threads: int | None = None) -> est.Estimate:
        """A batch ``ys (batch, time, m)``; every params leaf shared or with a leading batch axis."""
        return self.run(params, ys, threads=threads).estimates

    def run(self, params, ys, threads: int | None = None, carry=None) -> FastResult:
        """Like :meth:`filter_batch`, also returning the final posterior (:class:`FastResult`).

        ``carry`` (optional) replaces the prior: ``(mean, cov)`` (the jKF's over ``[p; x]``,
        as ``final_mean``/``final_cov`` of a previous run) or, for the mKF,
        ``(mean, cov, [p, var p], sensitivity)``, each with a leading batch axis of 1 or B
        (a 3-tuple without the sensitivity starts it at zero).
        ``threads``: worker threads across trajectories (default: all CPUs).
        """
        if isinstance(params, Prepared):
            prep = params
        else:
            prep = self.prepare(params, np.shape(ys)[0] if np.ndim(ys) == 3 else None)
        return _fast_result(_numba.run(prep, ys, carry, threads))


def run_prepared(prep: Prepared, ys, carry=None, threads: int = 1) -> FastResult:
    """Run the kernel of ``prep`` over ``ys (B, T, m)`` from ``carry`` (default: the prior)."""
    return _fast_result(_numba.run(prep, ys, carry, threads))


def rrom_kf() -> FastEstimator:
    return FastEstimator("rROM-KF", "kf")


def oracle_kf() -> FastEstimator:
    return FastEstimator("apROM-KF (true p)", "kf")


def aprom_jkf(weights, scheme=None) -> FastEstimator:
    scheme = scheme or MerweScaledSigmaPoints()
    weight_spec(weights), sigma_spec(scheme, 2)  # fail early on unsupported strategies
    return FastEstimator("apROM-jKF", "jkf", weights, scheme)


def aprom_mkf(weights, scheme=None, param_noise: str = "innovation", sensitivity: str = "none") -> FastEstimator:
    scheme = scheme or MerweScaledSigmaPoints()
    weight_spec(weights), sigma_spec(scheme, 1)
    _numba.check_options("mkf", param_noise, sensitivity)
    return FastEstimator("apROM-mKF", "mkf", weights, scheme, param_noise, sensitivity)


def from_estimator(e) -> FastEstimator:
    """The compiled twin of a :mod:`dualest.estimators` estimator (same name and options)."""
    if isinstance(e, FastEstimator):
        return e
    if e.step is est.kf_step:
        return FastEstimator(e.name, "kf")
    if isinstance(e.step, partial) and e.step.func in (est.jkf_step, est.mkf_step):
        kw = e.step.keywords
        if e.step.func is est.jkf_step:
            return aprom_jkf(kw["weights"], kw.get("scheme"))._replace(name=e.name)
        return aprom_mkf(
            kw["weights"], kw.get("scheme"), kw.get("param_noise", "innovation"), kw.get("sensitivity", "none")
        )._replace(name=e.name)
    raise ConfigError(f"no compiled version of estimator {e.name!r}")


def make_estimators(models, tuning) -> dict[str, FastEstimator]:
    """Compiled twins of :func:`dualest.pipeline.make_estimators` (same names, same tuning)."""
    from . import pipeline

    return {name: from_estimator(e) for name, e in pipeline.make_estimators(models, tuning).items()}


def run_estimators(models, fp, tuning, ys, p_true, threads: int | None = None):
    """Compiled twin of :func:`dualest.pipeline.run_estimators`: same inputs, same ``RunResult``."""
    from . import pipeline

    ys = pipeline.check_measurements(ys, np.shape(fp.robust.H)[0])
    p_true = np.asarray(p_true, dtype=float)
    if p_true.shape != (ys.shape[0],):
        raise DataError(f"p_true must have shape ({ys.shape[0]},), one per measurement sequence; got {p_true.shape}")
    out, secs, comp = {}, {}, {}
    for name, e in make_estimators(models, tuning).items():
        comp[name] = warmup((e.kind,))
        t0 = time.perf_counter()
        if e.kind == "kf" and name.startswith("apROM-KF"):
            params = fp.oracle(p_true)
        elif e.kind == "kf":
            params = fp.robust
        else:
            params = fp.adaptive
        out[name] = e.filter_batch(params, ys, threads=threads)
        secs[name] = time.perf_counter() - t0
    fields = {"estimates": out, "seconds": secs, "compile_seconds": comp}
    return pipeline.RunResult(**{k: v for k, v in fields.items() if k in pipeline.RunResult._fields})
