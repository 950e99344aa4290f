"""The model's coordinate of the parameter: ``p`` itself, a power ``p^a`` or ``log p``.

One definition (:func:`param_coordinate`) used by the joint operator fit, the weight
functions and the compiled kernels (which evaluate the same map, tested equal).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError

POWER_GRID = (1.0, 0.5, 0.0, -0.5, -1.0, -2.0)  # candidate parameter coordinates p^a (0: log p)


def param_coordinate(p, lo, hi, power: float = 1.0):
    r"""The model's coordinate of the parameter: :math:`g(p) = lo + (hi - lo)\,\frac{h(p) - h(lo)}{h(hi) - h(lo)}`
    with :math:`h(p) = p^a` (``power`` a; :math:`\log p` for ``a = 0``), so that ``g(lo) = lo``,
    ``g(hi) = hi`` and ``a = 1`` is the identity.  Beyond the paper: the flow's operator is affine in
    the viscosity :math:`1/Re` (``a = -1``) for a Galerkin model, and a DMD fit need not be affine in Re; numpy or jax arrays, ``p > 0`` unless ``a = 1``."""
    if power == 1.0:
        return p
    xp = jnp if isinstance(p, jax.Array) else np
    h = xp.log if power == 0.0 else (lambda v: v**power)
    return lo + (hi - lo) * (h(p) - h(lo)) / (h(hi) - h(lo))


def _check_power(power) -> float:
    power = float(power)
    if not np.isfinite(power):
        raise ConfigError(f"the parameter coordinate's power must be finite, got {power}")
    return power


def check_coordinate(power, params) -> None:
    """A coordinate p^a with a != 1 (log p, 1/p, ...) is defined for positive parameters only."""
    lo = float(np.min(params))
    if float(power) != 1.0 and not lo > 0:
        raise ConfigError(f"the parameter coordinate p^a with a = {float(power):g} != 1 needs positive training "
                          f"parameters, got {lo:g}")


def _rising_power(v, power: float):
    """An increasing affine image of :func:`param_coordinate`: ``log v`` or ``sign(a) v^a`` (``v`` for a = 1).
    The weights are invariant to affine maps of the coordinate, and mapping p and the nodes by the
    same elementwise function keeps ``p == p_i`` exact (the one-sided derivatives at the nodes)."""
    if power == 1.0:
        return v
    return jnp.log(v) if power == 0.0 else jnp.sign(power) * v**power
