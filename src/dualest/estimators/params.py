"""The parameter pytrees every engine runs on, and the per-step output of every estimator.

Plain NamedTuples of arrays (no closures), so fitted filter parameters can be saved and loaded.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..rom.weights import WeightFunction


class Estimate(NamedTuple):
    """Per-step output of every estimator (a batch/time axis is prepended by scan/vmap).  A vector parameter
    of d components has ``p (d,)`` and ``p_var (d,)`` (the variance of each component)."""

    x: jax.Array  # (r,) posterior mean of the reduced state
    x_var: jax.Array  # (r,) posterior variances (diagonal of the covariance)
    p: jax.Array  # () posterior mean of the parameter (the fixed one for KFs); (d,) for a vector parameter
    p_var: jax.Array  # () its variance (0 for KFs); (d,) the variance of each component
    nis: jax.Array  # () normalised innovation squared of the state update
    n_reported: jax.Array  # () number of sensors used at this step
    innovation: jax.Array | None = None  # (m,) y - H x_pred of the state update (0 where missing)


class KFParams(NamedTuple):
    A: jax.Array  # (r, r)
    Q: jax.Array  # (r, r)
    H: jax.Array  # (m, r)
    R: jax.Array  # (m, m)
    m0: jax.Array  # (r,)
    P0: jax.Array  # (r, r)
    p: jax.Array  # () the parameter the model stands for (reported only); (d,) a vector parameter


class AdaptiveParams(NamedTuple):
    """The polytopic model's filters' parameters.  A vector parameter of d components (``centers (q, d)``)
    has ``p0``, ``p_var0`` and ``q_p`` of shape ``(d,)``: the prior mean, the prior variance and the random
    walk's variance per step of each component (independent a priori)."""

    operators: jax.Array  # (q, r, r) local ROM operators
    centers: jax.Array  # (q,) sorted training parameters; (q, d) the nodes of a vector parameter
    Q: jax.Array  # (r, r)
    H: jax.Array  # (m, r)
    R: jax.Array  # (m, m)
    m0: jax.Array  # (r,)
    P0: jax.Array  # (r, r)
    p0: jax.Array  # () prior mean of p
    p_var0: jax.Array  # () prior variance of p
    q_p: jax.Array  # () random-walk variance of p per step
    p_changes: jax.Array = np.float64(0.0)  # () 1.0: p may change while the system runs (see spec.CHANGE_WINDOW); 0.0: constant
    # () or (q,) per node ((q, d) per node and component): the spread of the change test's statistic on a
    # constant p over its nominal one, blended at p-hat by the model's weights (see spec.CHANGE_WINDOW); 1.0: nominal
    change_scale: jax.Array = np.float64(1.0)
    # () or (q,) per node ((q, d) per node and component): the filters' mean squared error of p over their posterior
    # variance on a constant p (measured on the training runs), blended geometrically at p-hat by the model's weights;
    # the floor of the reported variance's factor when p may change (see spec.CHANGE_WINDOW); 1.0: none measured
    p_var_scale: jax.Array = np.float64(1.0)


class FilterParams(NamedTuple):
    """The parameter pytrees of a study's estimators: the robust ROM's KF and the polytopic ROM's filters
    (the known-p KF's are :func:`known_p_params` of ``adaptive`` at the true p), and ``p_model_var``, the
    variance of the model's own error in p at each node ``adaptive.centers`` (``None``: not measured;
    :meth:`dualest.identifiability.Identifiability.model_error_var`), which every estimate of p reports on
    top of its filter's variance (:func:`with_model_error`); ``bank_Q``, the process noise of the multiple-model
    bank (``None``: ``adaptive.Q``): the residual covariance unscaled, as rROM-KF's, since the bank's models sit at
    the nodes, not at p (:class:`dualest.tuning.ProcessNoise`)."""

    robust: KFParams
    adaptive: AdaptiveParams
    p_model_var: np.ndarray | None = None
    bank_Q: np.ndarray | None = None


def with_model_error(estimate: Estimate, centers, p_model_var, weights: WeightFunction | None = None) -> Estimate:
    r"""``estimate`` with the model's error variance at its ``p`` added to ``p_var``: ``p_var + v(p)``, ``v``
    piecewise linear between the nodes ``centers`` through ``p_model_var``.  A vector parameter (``centers (q, d)``,
    ``p_model_var (q, d)``, one variance per node and component): ``v(p) = sum_i w_i(clip(p)) v_i`` with the
    model's own ``weights`` (``None``: multilinear on a tensor grid of nodes, barycentric on scattered ones,
    :func:`blend_weights`), each component's variance added to that component's.

    Why on top, and not inside the filter: the filters estimate the model's parameter, the value at which the
    polytopic model best explains the readings; the physical p differs from it by the model's own error
    :math:`b(p)` between the nodes, which no amount of readings reveals (the readings cannot tell a shift of
    p from that error).  With :math:`b` independent of the readings, of variance ``v(p)``, the posterior of
    the physical p has the filter's mean and variance ``p_var + v(p)``: the exact posterior of the model
    augmented with :math:`b`.  Putting ``v`` into the filter's own covariance would instead raise its gain and
    make p-hat noisier without making it more accurate."""
    if p_model_var is None:
        return estimate
    p = np.asarray(estimate.p, dtype=float)
    if np.ndim(centers) == 2:
        extra = model_error_at(p, centers, p_model_var, weights)
    else:
        extra = np.interp(p, np.asarray(centers, dtype=float), np.asarray(p_model_var, dtype=float))
    return estimate._replace(p_var=np.asarray(estimate.p_var, dtype=float) + extra)


def model_error_at(p, centers, p_model_var, weights: WeightFunction | None = None) -> np.ndarray:
    """``v(p) (..., d)``: the model's error variance per component of a vector parameter at each ``p (..., d)``,
    the node values ``p_model_var (q, d)`` blended by ``weights`` (:func:`blend_weights`) at ``clip(p)`` to the
    nodes' box (:func:`with_model_error`)."""
    centers = np.asarray(centers, dtype=float)
    var = np.asarray(p_model_var, dtype=float)
    if var.shape != centers.shape:
        raise ValueError(f"p_model_var must have one value per node and component, shape {centers.shape}; got "
                         f"{var.shape}")
    p = np.asarray(p, dtype=float)
    return (blend_weights(p.reshape(-1, centers.shape[1]), centers, weights) @ var).reshape(p.shape)


def blend_weights(p, centers, weights: WeightFunction | None = None) -> np.ndarray:
    """``(n, q)``: the weights ``w_i(clip(p))`` of a vector parameter's model at each ``p (n, d)`` (``weights``;
    ``None``, as for an estimator that takes no weight function: multilinear on a tensor grid of nodes, computed
    in NumPy, else barycentric on the nodes' triangulation)."""
    from ..errors import DataError
    from ..rom.weights import BarycentricWeights, LinearInterpWeights, check_tensor_grid

    centers = np.asarray(centers, dtype=float)
    lo, hi = centers.min(axis=0), centers.max(axis=0)
    flat = np.clip(np.asarray(p, dtype=float).reshape(-1, centers.shape[1]), lo, hi)
    if weights is None:
        try:
            check_tensor_grid(centers)
        except DataError:
            weights = BarycentricWeights.on(centers)
    if weights is None or (isinstance(weights, LinearInterpWeights) and weights.power == 1.0):
        return _multilinear(flat, centers)
    return np.asarray(jax.vmap(lambda v: weights(v, jnp.asarray(centers), jnp.asarray(hi - lo)))(jnp.asarray(flat)))


def _multilinear(p: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """``(n, q)`` multilinear (tensor-grid hat) weights of ``p (n, d)`` in NumPy: :class:`LinearInterpWeights`'s
    definition at power 1 (tested equal), without a JAX call per use."""
    w = np.ones((len(p), len(centers)))
    for j in range(centers.shape[1]):
        c = centers[:, j]
        grid = np.unique(c)
        col = np.stack([np.interp(p[:, j], grid, (grid == v).astype(float)) for v in grid], axis=1)  # (n, g)
        w *= col[:, np.searchsorted(grid, c)]
    return w


def n_params(params: AdaptiveParams) -> int | None:
    """The number of components of a vector parameter; ``None`` for a scalar one."""
    return params.centers.shape[1] if params.centers.ndim == 2 else None


def p_bounds(params: AdaptiveParams):
    """The training range ``(lo, hi)`` of p: numbers, or ``(d,)`` arrays for a vector parameter."""
    if params.centers.ndim == 2:
        return params.centers.min(axis=0), params.centers.max(axis=0)
    return params.centers[0], params.centers[-1]


def polytopic_operator(params: AdaptiveParams, weights: WeightFunction, p) -> jax.Array:
    """``A_r(clip(p)) = sum_i w_i(clip(p)) A_r^(i)`` (a vector parameter clipped to the box of its ranges)."""
    lo, hi = p_bounds(params)
    w = weights(jnp.clip(p, lo, hi), params.centers, hi - lo)
    return jnp.tensordot(w, params.operators, axes=1)


def change_scales_at(params: AdaptiveParams, weights: WeightFunction, p) -> tuple[jax.Array, jax.Array]:
    """At ``p`` (each ``()``, or ``(d,)`` for a vector parameter), from the model's own weights at ``clip(p)``: the
    change test's scale, ``params.change_scale`` at the nodes blended as the operators are, and the calibration of
    p's variance, ``params.p_var_scale`` at the nodes blended geometrically (``exp(sum_i w_i log c_i)``: a ratio)."""
    lo, hi = p_bounds(params)
    w = weights(jnp.clip(p, lo, hi), params.centers, hi - lo)
    shape = params.centers.shape  # (q,) or (q, d)

    def at_nodes(a):
        return jnp.broadcast_to(jnp.asarray(a, dtype=w.dtype), shape)

    return (jnp.tensordot(w, at_nodes(params.change_scale), axes=1),
            jnp.exp(jnp.tensordot(w, jnp.log(at_nodes(params.p_var_scale)), axes=1)))


def known_p_params(adaptive: AdaptiveParams, weights: WeightFunction, p) -> KFParams:
    """Batched :class:`KFParams` of the KF on ``A(p_b)`` for each ``p (batch,)`` (``(batch, d)`` for a vector
    parameter): the known-p reference."""
    d = n_params(adaptive)
    p = jnp.asarray(p, dtype=float).reshape((-1,) if d is None else (-1, d))
    A = jax.vmap(lambda pb: polytopic_operator(adaptive, weights, pb))(p)
    b = p.shape[0]

    def tile(a):
        return jnp.broadcast_to(a, (b,) + a.shape)

    return KFParams(A, tile(adaptive.Q), tile(adaptive.H), tile(adaptive.R), tile(adaptive.m0), tile(adaptive.P0), p)
