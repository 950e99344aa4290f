"""The fitted reduced-order models: the robust linear ROM and the polytopic ROM."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import DataError
from .coordinate import check_coordinate
from .weights import SoftmaxWeights, WeightFunction


@dataclass(frozen=True)
class LinearROM:
    """``x_{k+1} = A x_k + w_k`` on the POD basis ``U`` (space, r).

    ``Q`` is the covariance of the one-step residuals ``x_{k+1} - A x_k`` on the
    training data (in reduced coordinates), the default process noise.
    """

    U: np.ndarray
    A: np.ndarray
    Q: np.ndarray
    singular_values: np.ndarray | None = None  # of the POD, when this model computed it

    @property
    def rank(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class PolytopicROM:
    """``x_{k+1} = sum_i w_i(p) A_i x_k + w_k`` on the global POD basis ``U``.

    ``operators`` is ``(q, r, r)``, one per node; ``params`` ``(q,)`` are the nodes, the distinct
    training parameter values in increasing order (several training trajectories may share one);
    a vector parameter of d components has ``params (q, d)``, the distinct vectors in lexicographic
    order (:func:`dualest.rom.joint.training_nodes`).  ``Q`` pools the local one-step residuals (every
    training trajectory under its node's operator).
    """

    U: np.ndarray
    operators: np.ndarray
    params: np.ndarray
    Q: np.ndarray
    weights: WeightFunction = field(default_factory=SoftmaxWeights)
    fit_info: dict | None = None  # how the operators were fitted (e.g. the chosen ridge), for the results

    def __post_init__(self):
        params = np.asarray(self.params)
        if params.ndim == 2:
            rows = [tuple(v) for v in params]
            if not np.all(np.isfinite(params)) or rows != sorted(set(rows)) or params.shape[1] < 1:
                raise DataError(f"the polytopic ROM's nodes must be distinct finite parameter vectors in "
                                f"lexicographic order, got {params.tolist()}")
            _check_vector_weights(self.weights, params)
        elif params.ndim != 1 or not np.all(np.isfinite(params)) or np.any(np.diff(params) <= 0):
            raise DataError(f"the polytopic ROM's nodes must be distinct finite parameter values in increasing "
                            f"order, got {params.tolist()}")
        if np.shape(self.operators)[:1] != params.shape[:1]:
            raise DataError(f"need one operator per node: {np.shape(self.operators)[0]} operators for "
                            f"{len(params)} nodes")
        check_coordinate(self.power, self.params)

    @property
    def power(self) -> float:
        """The power a of the model's parameter coordinate (:func:`param_coordinate`)."""
        return float(getattr(self.weights, "power", 1.0))

    @property
    def rank(self) -> int:
        return self.operators.shape[1]

    @property
    def n_params(self) -> int | None:
        """The number of components of a vector parameter; ``None`` for a scalar one."""
        return self.params.shape[1] if np.ndim(self.params) == 2 else None

    @property
    def p_range(self):
        """``(lo, hi)``: numbers for a scalar parameter, ``(d,)`` arrays (per component) for a vector."""
        if self.n_params is not None:
            return np.min(self.params, axis=0), np.max(self.params, axis=0)
        return float(self.params[0]), float(self.params[-1])

    def weights_at(self, p) -> jax.Array:
        lo, hi = self.p_range
        return self.weights(p, jnp.asarray(self.params), jnp.asarray(hi - lo))

    def operator(self, p) -> jax.Array:
        """``A_r(p) = sum_i w_i(p) A_r^(i)`` (jit/vmap friendly in ``p``)."""
        return jnp.tensordot(self.weights_at(p), jnp.asarray(self.operators), axes=1)

    def local(self, i: int) -> LinearROM:
        return LinearROM(self.U, self.operators[i], self.Q)


def _check_vector_weights(weights, nodes) -> None:
    """The weight functions' conditions on vector nodes: a tensor grid (multilinear), a triangulation of them."""
    from .weights import BarycentricWeights, LinearInterpWeights, check_tensor_grid

    if isinstance(weights, LinearInterpWeights):
        check_tensor_grid(nodes)
    elif isinstance(weights, BarycentricWeights):
        used = {i for s in weights.simplices for i in s}
        if not weights.simplices or used != set(range(len(nodes))) or any(len(s) != nodes.shape[1] + 1
                                                                          for s in weights.simplices):
            raise DataError("BarycentricWeights do not triangulate these nodes: use BarycentricWeights.on(nodes)")


def _residual_cov(xs: Sequence[np.ndarray], As: Sequence[np.ndarray]) -> np.ndarray:
    res = np.concatenate([x[1:] - x[:-1] @ A.T for x, A in zip(xs, As)])
    Q = res.T @ res / res.shape[0]
    return 0.5 * (Q + Q.T)


class Models(NamedTuple):
    """The robust and the polytopic ROM, on one POD basis."""

    robust: LinearROM
    polytopic: PolytopicROM
