"""Weight functions of the polytopic ROM: ``A(p) = sum_i w_i(p) A_i``.

Each is a frozen dataclass called as ``weights(p, centers, p_range)`` (JAX, jit/vmap/grad
friendly).  A scalar parameter: ``p ()``, ``centers (q,)``, ``p_range`` a number; a vector parameter
of d components: ``p (d,)``, ``centers (q, d)`` (one row per node), ``p_range (d,)`` (each
component's training range).  The compiled engine evaluates the same functions in
:mod:`dualest.estimators.numba.weights` (tested equal, derivatives included).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError, DataError
from .coordinate import _check_power, _rising_power


class WeightFunction(Protocol):
    """Weights ``w_i(p)`` of the polytopic ROM: sum to one, increase as ``|p - p_i|`` decreases."""

    def __call__(self, p: jax.Array, centers: jax.Array, p_range: float) -> jax.Array: ...


@dataclass(frozen=True)
class SoftmaxWeights:
    r"""The paper's weights: :math:`w_i = \mathrm{softmax}_i(l)`,
    :math:`l_i(p) = 1 / (\epsilon + |p - p^{(i)}| / \Delta p)`; with ``power`` a != 1, of the
    coordinate :func:`param_coordinate` of p and of the nodes instead of p itself.  A vector
    parameter takes the distance normalised per component,
    :math:`\| (p - p^{(i)}) / \Delta p \|_2` (:math:`\Delta p` each component's range): the
    same formula for d = 1."""

    eps: float = 1e-2
    power: float = 1.0

    def __post_init__(self):
        if not self.eps > 0:
            raise ConfigError(f"softmax weight eps must be > 0, got {self.eps}")
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        vector = centers.ndim == 2
        if self.power != 1.0:
            p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
            p_range = centers.max(axis=0) - centers.min(axis=0) if vector else centers[-1] - centers[0]
        dist = _norm((p - centers) / p_range) if vector else jnp.abs(p - centers) / p_range
        logits = 1.0 / (self.eps + dist)
        return jax.nn.softmax(logits)


@dataclass(frozen=True)
class LinearInterpWeights:
    """Piecewise-linear (hat-function) interpolation between neighbouring training
    parameters; an extension beyond the paper (smooth in p between the nodes).
    Outside the nodes the nearest end node gets weight one.  With ``power`` a != 1 the
    interpolation is linear in the coordinate :func:`param_coordinate` of p.  A vector parameter:
    multilinear interpolation on a tensor grid of nodes, ``w_i(p) = prod_j h_ij(p_j)`` with
    ``h_ij`` node i's hat function along component j (between the neighbouring grid values of that
    component); the nodes must be a full tensor grid (:func:`check_tensor_grid`), else see
    :class:`BarycentricWeights`."""

    power: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
        if centers.ndim == 2:
            return jnp.prod(jax.vmap(_hats, in_axes=(0, 1), out_axes=1)(p, centers), axis=1)
        # w_i(p) = hat function of node i, i.e. interp(p, centers, e_i); clamped at the ends.
        return jax.vmap(lambda row: jnp.interp(p, centers, row))(jnp.eye(centers.shape[0]))


def _norm(v):
    """Euclidean norm over the last axis with a zero (not NaN) derivative at 0."""
    s = jnp.sum(v * v, axis=-1)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _hats(x, c):
    """Each node's hat function at ``x`` along one component: ``c (q,)`` the nodes' values of that component
    (repeats allowed: a tensor grid), the hat of node i rising from the next smaller distinct value to ``c_i``
    and falling to the next larger one; weight one beyond the smallest / largest value."""
    lower = jnp.where(c[None, :] < c[:, None], c[None, :], -jnp.inf).max(axis=1)
    upper = jnp.where(c[None, :] > c[:, None], c[None, :], jnp.inf).min(axis=1)
    has_lo, has_hi = jnp.isfinite(lower), jnp.isfinite(upper)
    rise = jnp.where(has_lo, (x - lower) / jnp.where(has_lo, c - lower, 1.0), 1.0)
    fall = jnp.where(has_hi, (upper - x) / jnp.where(has_hi, upper - c, 1.0), 1.0)
    return jnp.clip(jnp.where(x <= c, rise, fall), 0.0, 1.0)


def check_tensor_grid(nodes) -> None:
    """Raise :class:`DataError` unless the rows of ``nodes (q, d)`` are every combination of their components'
    distinct values (a full tensor grid, each combination once), as multilinear weights need."""
    nodes = np.asarray(nodes, dtype=float)
    axes = [np.unique(nodes[:, j]) for j in range(nodes.shape[1])]
    want = int(np.prod([len(a) for a in axes]))
    if want != len(nodes) or len(np.unique(nodes, axis=0)) != len(nodes):
        sizes = " x ".join(str(len(a)) for a in axes)
        raise DataError(f"multilinear weights (LinearInterpWeights) need the nodes on a full tensor grid: "
                        f"{len(nodes)} distinct nodes, but their component values make a {sizes} grid of {want}; "
                        "use BarycentricWeights for scattered nodes")


@dataclass(frozen=True)
class BarycentricWeights:
    """Linear interpolation on a Delaunay triangulation of scattered nodes (vector parameters, d >= 2):
    ``w`` are the barycentric coordinates of p in the simplex that contains it (zero on the other nodes).
    Outside the nodes' convex hull, the simplex p is least outside, its coordinates clipped at zero and
    renormalised.  ``simplices`` (indices into the nodes, one tuple of d + 1 per simplex) are those of
    :meth:`on`; the triangulation is scipy's (Qhull)."""

    simplices: tuple = ()

    @classmethod
    def on(cls, nodes) -> "BarycentricWeights":
        from scipy.spatial import Delaunay

        nodes = np.asarray(nodes, dtype=float)
        if nodes.ndim != 2 or nodes.shape[1] < 2:
            raise DataError("barycentric weights are for vector parameters (nodes (q, d), d >= 2); for one "
                            "parameter use LinearInterpWeights")
        scale = nodes.max(axis=0) - nodes.min(axis=0)
        tri = Delaunay((nodes - nodes.min(axis=0)) / np.where(scale > 0, scale, 1.0))
        return cls(tuple(tuple(int(i) for i in s) for s in tri.simplices))

    def __call__(self, p, centers, p_range):
        if not self.simplices:
            raise ConfigError("BarycentricWeights need their triangulation: BarycentricWeights.on(nodes)")
        S = jnp.asarray(self.simplices)  # (s, d + 1)
        V = centers[S] / p_range  # (s, d + 1, d), in units of each component's range
        x = p / p_range
        T = jnp.swapaxes(V[:, :-1] - V[:, -1:], 1, 2)  # (s, d, d): columns v_k - v_last
        lam = jnp.linalg.solve(T, (x - V[:, -1])[..., None])[..., 0]
        lam = jnp.concatenate([lam, 1.0 - lam.sum(axis=1, keepdims=True)], axis=1)  # (s, d + 1)
        best = jnp.argmax(lam.min(axis=1))
        b = jnp.clip(lam[best], 0.0, None)
        return jnp.zeros(centers.shape[0]).at[S[best]].add(b / b.sum())


WEIGHT_FUNCTIONS = {"softmax": SoftmaxWeights, "linear": LinearInterpWeights, "barycentric": BarycentricWeights}


def make_weights(name: str, **kwargs) -> WeightFunction:
    try:
        cls = WEIGHT_FUNCTIONS[name]
    except KeyError:
        raise ConfigError(
            f"unknown weight function {name!r}; expected one of {sorted(WEIGHT_FUNCTIONS)}"
        ) from None
    return cls(**kwargs)
