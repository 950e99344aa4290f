"""The parameter pytrees every engine runs on, and the per-step output of every estimator.

Plain NamedTuples of arrays (no closures), so fitted filter parameters can be saved and loaded.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..rom.weights import WeightFunction


class Estimate(NamedTuple):
    """Per-step output of every estimator (a batch/time axis is prepended by scan/vmap)."""

    x: jax.Array  # (r,) posterior mean of the reduced state
    x_var: jax.Array  # (r,) posterior variances (diagonal of the covariance)
    p: jax.Array  # () posterior mean of the parameter (the fixed one for KFs)
    p_var: jax.Array  # () its variance (0 for KFs)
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
    p: jax.Array  # () the parameter the model stands for (reported only)


class AdaptiveParams(NamedTuple):
    operators: jax.Array  # (q, r, r) local ROM operators
    centers: jax.Array  # (q,) sorted training parameters
    Q: jax.Array  # (r, r)
    H: jax.Array  # (m, r)
    R: jax.Array  # (m, m)
    m0: jax.Array  # (r,)
    P0: jax.Array  # (r, r)
    p0: jax.Array  # () prior mean of p
    p_var0: jax.Array  # () prior variance of p
    q_p: jax.Array  # () random-walk variance of p per step


class FilterParams(NamedTuple):
    """The parameter pytrees of a study's estimators: the robust ROM's KF and the polytopic ROM's filters
    (the known-p KF's are :func:`known_p_params` of ``adaptive`` at the true p)."""

    robust: KFParams
    adaptive: AdaptiveParams


def polytopic_operator(params: AdaptiveParams, weights: WeightFunction, p) -> jax.Array:
    """``A_r(clip(p)) = sum_i w_i(clip(p)) A_r^(i)``."""
    lo, hi = params.centers[0], params.centers[-1]
    w = weights(jnp.clip(p, lo, hi), params.centers, hi - lo)
    return jnp.tensordot(w, params.operators, axes=1)


def known_p_params(adaptive: AdaptiveParams, weights: WeightFunction, p) -> KFParams:
    """Batched :class:`KFParams` of the KF on ``A(p_b)`` for each ``p (batch,)``: the known-p reference."""
    p = jnp.asarray(p, dtype=float).reshape(-1)
    A = jax.vmap(lambda pb: polytopic_operator(adaptive, weights, pb))(p)
    b = p.shape[0]

    def tile(a):
        return jnp.broadcast_to(a, (b,) + a.shape)

    return KFParams(A, tile(adaptive.Q), tile(adaptive.H), tile(adaptive.R), tile(adaptive.m0), tile(adaptive.P0), p)
