"""One estimator description, two engines: ``engine="jax"`` (the reference) or ``"numba"`` (compiled).

:func:`build` turns an :class:`~dualest.estimators.spec.EstimatorSpec` into the JAX ``init``/``step``
pair; :func:`run` runs a spec over a batch of measurement sequences on either engine and returns an
:class:`~dualest.estimators.params.Estimate` of NumPy arrays with leading axes ``(batch, time)``.
The engines compute the same estimates (tested to ~1e-9): same equations, same parameter pytrees,
only the order of floating-point operations differs.
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import numpy as np

from ..errors import ConfigError, DataError
from . import jax_engine as jx
from . import numba as nb
from .params import AdaptiveParams, Estimate, FilterParams, KFParams, known_p_params
from .spec import EstimatorSpec

ENGINES = ("jax", "numba")


def check_engine(engine: str) -> str:
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {ENGINES}, got {engine!r}")
    return engine


def build(spec: EstimatorSpec) -> jx.Estimator:
    """The JAX reference estimator of ``spec``: ``init(params)`` / ``step(params, carry, y)`` / ``filter``."""
    if spec.kind == "kf":
        return jx.Estimator(spec.id, jx.kf_init, jx.kf_step)
    if spec.kind == "jkf":
        return jx.Estimator(spec.id, jx.jkf_init, partial(jx.jkf_step, weights=spec.weights, scheme=spec.sigma_points))
    if spec.kind == "mmkf":
        return jx.Estimator(spec.id, jx.mmkf_init, jx.mmkf_step)
    step = partial(jx.mkf_step, weights=spec.weights, scheme=spec.sigma_points, param_noise=spec.mkf.param_noise,
                   sensitivity=spec.mkf.sensitivity)
    return jx.Estimator(spec.id, jx.mkf_init, step)


def run_known_p_series(spec: EstimatorSpec, fp: FilterParams, p_series, ys) -> Estimate:
    """The known-p KF ``spec`` at a true p that changes, ``p_series (batch, time)``, over ``ys (batch, time, m)``
    (:func:`dualest.estimators.jax_engine.known_p_series_filter`; on the JAX engine whatever the engine asked for:
    it is a reference line, and its time-varying model is one no compiled kernel takes)."""
    f = jax.jit(jax.vmap(lambda p, y: jx.known_p_series_filter(fp.adaptive, spec.weights, p, y)))
    out = f(jax.numpy.asarray(p_series, dtype=float), jax.numpy.asarray(ys))
    return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))


def params_for(spec: EstimatorSpec, fp: FilterParams, p_true=None):
    """The parameter pytree ``spec`` runs on (the known-p KF's needs ``p_true``, one value per sequence)."""
    if spec.params == "robust":
        return fp.robust
    if spec.params == "adaptive":
        return fp.adaptive._replace(Q=fp.bank_Q) if spec.kind == "mmkf" and fp.bank_Q is not None else fp.adaptive
    if p_true is None:
        raise DataError(f"estimator {spec.id!r} runs at the true parameter: give p_true")
    return known_p_params(fp.adaptive, spec.weights, p_true)


_LEAF_NDIM = {
    KFParams: (2, 2, 2, 2, 1, 2, 0),
    AdaptiveParams: (3, 1, 2, 2, 2, 1, 2, 0, 0, 0, 0, 1, 1),
}


def _batch_axes(params):
    """vmap ``in_axes`` of a parameter pytree: 0 for a leaf with a leading batch axis, else None.  The
    parameter's leaves of a vector parameter have one axis more (its components): ``KFParams.p`` is batched
    with ``A``; an ``AdaptiveParams`` is vector when ``centers`` has two axes beyond the operators' batch."""
    nds = _LEAF_NDIM.get(type(params))
    if nds is None:
        raise ConfigError(f"params must be KFParams or AdaptiveParams, got {type(params).__name__}")
    axes = [0 if np.ndim(leaf) == nd + 1 else None for leaf, nd in zip(params, nds)]
    if isinstance(params, KFParams):
        axes[-1] = axes[0]
    elif np.ndim(params.centers) - (np.ndim(params.operators) - 3) == 2:  # a vector parameter
        # one axis more: the components
        per_component = ("centers", "p0", "p_var0", "q_p", "change_scale", "p_var_scale")
        axes = [0 if np.ndim(leaf) == nd + 1 + (name in per_component) else None
                for name, leaf, nd in zip(params._fields, params, nds)]
    return type(params)(*axes)


@lru_cache(maxsize=64)
def _jax_batch(spec: EstimatorSpec, axes):
    e = build(spec)
    return jax.jit(jax.vmap(e.filter, in_axes=(axes, 0)))


def check_measurements(ys, n_meas: int, name: str = "ys") -> np.ndarray:
    """Validate a batch of measurement sequences before any computation.

    ``ys`` is ``(batch, time, n_meas)`` (or a list of ``(time, n_meas)`` arrays of
    one length); NaN marks a sensor that did not report, infinities are errors.
    """
    if isinstance(ys, (list, tuple)):
        shapes = {np.shape(y) for y in ys}
        if len(shapes) > 1:
            raise DataError(f"{name}: measurement sequences have different shapes {sorted(shapes)}")
    try:
        ys = np.array(ys, dtype=float, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name}: measurements must be numeric arrays ({exc})") from None
    if ys.ndim != 3 or ys.shape[2] != n_meas or ys.shape[1] < 1:
        raise DataError(
            f"{name}: measurements must have shape (batch, time, {n_meas}) for {n_meas} sensors, got {ys.shape}"
        )
    if np.isinf(ys).any():
        k = tuple(int(i) for i in np.argwhere(np.isinf(ys))[0])
        raise DataError(f"{name}: infinite measurement at index {k} (use NaN to mark a missing sensor value)")
    return ys


def run(spec: EstimatorSpec, params, ys: np.ndarray, *, engine: str = "numba", threads: int | None = None) -> Estimate:
    """``spec`` over ``ys (batch, time, m)`` (validated float64; NaN = missing sensor) on ``engine``.

    ``params``: the pytree of :func:`params_for` (leaves shared, or with a leading batch axis for the
    known-p KF).  ``threads``: the compiled engine's worker threads across sequences (default: all CPUs).
    """
    check_engine(engine)
    ys = check_measurements(ys, int(np.shape(params.H)[-2]))
    if engine == "jax":
        out = _jax_batch(spec, _batch_axes(params))(params, jax.numpy.asarray(ys))
        return jax.tree_util.tree_map(np.asarray, jax.block_until_ready(out))
    prep = prepare(spec, params, batch=np.shape(ys)[0])
    return nb.run(prep, ys, threads=threads).estimates


def prepare(spec: EstimatorSpec, params, batch: int | None = None):
    """``params`` validated and laid out for the compiled kernels of ``spec`` (the same checks serve the JAX
    engine's online use); a scalar or a vector parameter (weights: softmax, multilinear or barycentric)."""
    kw = {} if spec.kind in ("kf", "mmkf") else {"weights": spec.weights, "scheme": spec.sigma_points}
    if spec.mkf is not None:
        kw |= {"param_noise": spec.mkf.param_noise, "sensitivity": spec.mkf.sensitivity}
    return nb.prepare(spec.kind, params, batch=batch, **kw)


def warmup(engine: str, specs) -> float:
    """Compile (or load from cache) what ``specs`` need on ``engine``; returns the seconds it took."""
    import time

    t0 = time.perf_counter()
    if check_engine(engine) == "numba":
        nb.warmup(tuple(sorted({s.kind for s in specs})))
    return time.perf_counter() - t0
