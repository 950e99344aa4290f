"""Compiled weight functions of the polytopic operator and their parameter coordinate (numpy/numba only).

The kernels of :mod:`dualest.estimators.numba` evaluate ``A(p) = sum_j w_j(p) A_j`` with the
weights of :class:`dualest.rom.SoftmaxWeights` (``kind`` :data:`W_SOFTMAX`) or
:class:`dualest.rom.LinearInterpWeights` (hat functions, ``kind`` :data:`W_LINEAR`),
both in the coordinate ``g(p)`` of :func:`dualest.rom.param_coordinate` (``power``:
``1`` for p itself, ``0`` for ``log p``, ``a`` for ``sign(a) p^a``), and, for the
recurrent mKF, their derivative in p as ``jax.jacfwd`` takes it.  Every function works
on scalars and preallocated arrays, without allocation, so that it can run inside a
filter step (compiled without reference counting, see :mod:`dualest.estimators.numba`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

W_SOFTMAX, W_LINEAR = 0, 1


class WeightArgs(NamedTuple):
    """A weight function as kernel arguments: ``kind`` (:data:`W_SOFTMAX` or :data:`W_LINEAR`), the softmax
    ``eps`` (unused by the hat functions) and the parameter coordinate's ``power``."""

    kind: int
    eps: float
    power: float


@njit(cache=True, _nrt=False)
def _hat_interval(p, centers):
    """Index ``j`` of the interval ``[c_{j-1}, c_j]`` that ``jnp.interp`` uses at ``p``:
    ``clip(searchsorted_right, 1, q - 1)``."""
    q = centers.shape[0]
    j = q - 1
    for i in range(q):
        if centers[i] > p:
            j = i
            break
    return 1 if j < 1 else j


@njit(cache=True, _nrt=False)
def _rising(v, power):
    """:func:`dualest.rom._rising_power`: ``log v`` or ``sign(a) v^a`` (``v`` for a = 1)."""
    if power == 1.0:
        return v
    if power == 0.0:
        return np.log(v)
    return v**power if power > 0.0 else -(v**power)


@njit(cache=True, _nrt=False)
def _drising(v, power):
    """Derivative of :func:`_rising` in ``v``."""
    if power == 1.0:
        return 1.0
    if power == 0.0:
        return 1.0 / v
    return abs(power) * v ** (power - 1.0)


@njit(cache=True, _nrt=False)
def _weights_into(p, centers, kind, eps, power, w):
    """``w = weights(clip(p, c_0, c_{q-1}), centers, c_{q-1} - c_0)`` (softmax or hat functions, in the
    coordinate of ``power``, :func:`_rising`: increasing, so the clip and the interval are the same in p)."""
    q = centers.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    # jnp.clip = minimum(maximum(p, lo), hi); NaN stays NaN.
    if p < lo:
        p = lo
    if p > hi:
        p = hi
    gp = _rising(p, power)
    if kind == W_SOFTMAX:
        rng = hi - lo if power == 1.0 else _rising(hi, power) - _rising(lo, power)
        mx = -np.inf
        for i in range(q):
            li = 1.0 / (eps + abs(gp - _rising(centers[i], power)) / rng)
            w[i] = li
            if li > mx:
                mx = li
        s = 0.0
        for i in range(q):
            e = np.exp(w[i] - mx)
            w[i] = e
            s += e
        for i in range(q):
            w[i] = w[i] / s
    else:
        # jnp.interp(g(p), g(centers), e_i) for every i
        j = _hat_interval(p, centers)
        for i in range(q):
            w[i] = 0.0
        ga = _rising(centers[j - 1], power)
        t = (gp - ga) / (_rising(centers[j], power) - ga)
        w[j - 1] = 1.0 - t
        w[j] = t


@njit(cache=True, _nrt=False)
def _dweights_into(p, centers, kind, eps, power, w, dw):
    """``dw = d/dp weights(clip(p, c_0, c_{q-1}))`` as ``jax.jacfwd`` gives it; ``w`` must hold the weights at ``p``.

    JAX's derivative rules, reproduced: ``jnp.clip`` (``minimum(maximum(p, lo), hi)``)
    has derivative 1 inside, 0 outside and 1/2 at ``p = lo`` or ``p = hi`` (ties of
    max/min split the derivative); ``d|u|/du = 1`` at ``u = 0`` (``u >= 0``), so at a
    training node the softmax weights take the right-hand derivative; ``jnp.interp``
    takes the interval ``[c_{j-1}, c_j]`` with ``j = clip(searchsorted_right(p), 1, q - 1)``,
    i.e. the right-hand one at an interior node and the end one at ``hi``; the coordinate
    ``g`` adds the factor ``g'(p)``.
    """
    q = centers.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    if p > lo and p < hi:
        dc = 1.0
    elif p == lo or p == hi:
        dc = 0.5
    else:
        dc = 0.0
    if p < lo:
        p = lo
    if p > hi:
        p = hi
    dc = dc * _drising(p, power)
    gp = _rising(p, power)
    if kind == W_SOFTMAX:
        # l_i = 1 / (eps + |g - g_i| / rng); softmax jvp: dw = w * (dl - sum_j w_j dl_j)
        rng = hi - lo if power == 1.0 else _rising(hi, power) - _rising(lo, power)
        acc = 0.0
        for i in range(q):
            u = gp - _rising(centers[i], power)
            den = eps + abs(u) / rng
            dli = -(dc * (1.0 if u >= 0.0 else -1.0) / rng) / (den * den)
            dw[i] = dli
            acc += w[i] * dli
        for i in range(q):
            dw[i] = w[i] * (dw[i] - acc)
    else:
        j = _hat_interval(p, centers)
        for i in range(q):
            dw[i] = 0.0
        sl = dc / (_rising(centers[j], power) - _rising(centers[j - 1], power))
        dw[j - 1] = -sl
        dw[j] = sl
