"""Weight functions of the polytopic ROM: ``A(p) = sum_i w_i(p) A_i``.

Each is a frozen dataclass called as ``weights(p, centers, p_range)`` (JAX, jit/vmap/grad
friendly).  The compiled engine evaluates the same functions in :mod:`dualest.estimators.numba.weights`
(tested equal, derivatives included).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import jax
import jax.numpy as jnp

from ..errors import ConfigError
from .coordinate import _check_power, _rising_power


class WeightFunction(Protocol):
    """Weights ``w_i(p)`` of the polytopic ROM: sum to one, increase as ``|p - p_i|`` decreases."""

    def __call__(self, p: jax.Array, centers: jax.Array, p_range: float) -> jax.Array: ...


@dataclass(frozen=True)
class SoftmaxWeights:
    r"""The paper's weights: :math:`w_i = \mathrm{softmax}_i(l)`,
    :math:`l_i(p) = 1 / (\epsilon + |p - p^{(i)}| / \Delta p)`; with ``power`` a != 1, of the
    coordinate :func:`param_coordinate` of p and of the nodes instead of p itself."""

    eps: float = 1e-2
    power: float = 1.0

    def __post_init__(self):
        if not self.eps > 0:
            raise ConfigError(f"softmax weight eps must be > 0, got {self.eps}")
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        if self.power != 1.0:
            p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
            p_range = centers[-1] - centers[0]
        logits = 1.0 / (self.eps + jnp.abs(p - centers) / p_range)
        return jax.nn.softmax(logits)


@dataclass(frozen=True)
class LinearInterpWeights:
    """Piecewise-linear (hat-function) interpolation between neighbouring training
    parameters; an extension beyond the paper (smooth in p between the nodes).
    Outside the nodes the nearest end node gets weight one.  With ``power`` a != 1 the
    interpolation is linear in the coordinate :func:`param_coordinate` of p."""

    power: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
        # w_i(p) = hat function of node i, i.e. interp(p, centers, e_i); clamped at the ends.
        return jax.vmap(lambda row: jnp.interp(p, centers, row))(jnp.eye(centers.shape[0]))


WEIGHT_FUNCTIONS = {"softmax": SoftmaxWeights, "linear": LinearInterpWeights}


def make_weights(name: str, **kwargs) -> WeightFunction:
    try:
        cls = WEIGHT_FUNCTIONS[name]
    except KeyError:
        raise ConfigError(
            f"unknown weight function {name!r}; expected one of {sorted(WEIGHT_FUNCTIONS)}"
        ) from None
    return cls(**kwargs)
