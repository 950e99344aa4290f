r"""Compiled weight functions of the polytopic operator and their parameter coordinate (numpy/numba only).

The kernels of :mod:`dualest.estimators.numba` evaluate ``A(p) = sum_j w_j(p) A_j`` with the
weights of :class:`dualest.rom.SoftmaxWeights` (``kind`` :data:`W_SOFTMAX`) or
:class:`dualest.rom.LinearInterpWeights` (hat functions, ``kind`` :data:`W_LINEAR`),
both in the coordinate ``g(p)`` of :func:`dualest.rom.param_coordinate` (``power``:
``1`` for p itself, ``0`` for ``log p``, ``a`` for ``sign(a) p^a``), and, for the
recurrent mKF, their derivative in p as ``jax.jacfwd`` takes it.

The parameter has d components (a scalar parameter is d = 1): ``p (d,)``, the nodes
``centers (q, d)`` and the box ``lo, hi (d,)`` of their ranges, p clipped to it component by
component.  The softmax takes the distance :math:`\| (g(p) - g(c_i)) / \Delta g \|_2`
(:math:`|g(p) - g(c_i)| / \Delta g` for d = 1), the hat functions their product over the
components, :math:`w_i = \prod_j h_{ij}(p_j)` (multilinear on a tensor grid of nodes; one hat
per node for d = 1).  The derivatives follow the JAX formulas the reference evaluates: those of
a scalar parameter (``jnp.interp``, ``|u|``) or of a vector one (the ``vector`` argument of :func:`dweights_at`: the
per-component hats and the Euclidean norm of :mod:`dualest.rom.weights`), which differ only
exactly at a node.  Every function works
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


@njit(cache=True, _nrt=False, inline="always")
def _clip(x, lo, hi):
    """``jnp.clip(x, lo, hi)`` = ``minimum(maximum(x, lo), hi)``: NaN stays NaN."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(cache=True, _nrt=False, inline="always")
def weights_at(p, centers, lo, hi, kind, eps, power, w, d):
    """``w = weights(clip(p, lo, hi), centers, hi - lo)`` for ``p (d,)``, ``centers (q, d)``: the softmax of
    the normalised distances or the product of the hat functions, in the coordinate of ``power``
    (:func:`_rising`: increasing, so the clip and the intervals are the same in p).  ``d`` is
    ``centers.shape[1]``, an argument so that a caller compiled for a constant d (the filter steps for
    d = 1) gets this code specialised: inlined."""
    q = centers.shape[0]
    if kind == W_SOFTMAX:
        mx = -np.inf
        for i in range(q):
            w[i] = 0.0
        for j in range(d):
            pj = _clip(p[j], lo[j], hi[j])
            gp = _rising(pj, power)
            rng = hi[j] - lo[j] if power == 1.0 else _rising(hi[j], power) - _rising(lo[j], power)
            for i in range(q):
                u = (gp - _rising(centers[i, j], power)) / rng
                w[i] += u * u if d > 1 else abs(u)
        for i in range(q):
            li = 1.0 / (eps + (np.sqrt(w[i]) if d > 1 else w[i]))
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
        return
    # hat functions: along component j, the grid interval [a, b] that jnp.interp takes at p_j (a the
    # largest node value <= p_j, b the next larger one; at p_j = hi the last interval), nodes at a get
    # 1 - t, nodes at b get t, the others 0
    for i in range(q):
        w[i] = 1.0
    for j in range(d):
        pj = _clip(p[j], lo[j], hi[j])
        a = -np.inf
        b = np.inf
        for i in range(q):
            c = centers[i, j]
            if c <= pj:
                if c > a:
                    a = c
            elif c < b:
                b = c
        if b == np.inf:  # p_j = hi: the last interval
            b = a
            a = -np.inf
            for i in range(q):
                c = centers[i, j]
                if c < b and c > a:
                    a = c
        ga = _rising(a, power)
        t = (_rising(pj, power) - ga) / (_rising(b, power) - ga)
        for i in range(q):
            c = centers[i, j]
            w[i] *= (1.0 - t) if c == a else (t if c == b else 0.0)


@njit(cache=True, _nrt=False)
def _dclip(p, lo, hi):
    """``d clip(p, lo, hi) / dp`` as JAX takes it: 1 inside, 0 outside, 1/2 at a bound (ties of max/min)."""
    if p > lo and p < hi:
        return 1.0
    if p == lo or p == hi:
        return 0.5
    return 0.0


@njit(cache=True, _nrt=False)
def _clipped(p, lo, hi, power):
    """``(clip(p, lo, hi), d g(clip(p)) / dp)``: the clipped component and the derivative of its coordinate."""
    dc = _dclip(p, lo, hi)
    p = _clip(p, lo, hi)
    return p, dc * _drising(p, power)


@njit(cache=True, _nrt=False)
def dweights_at(p, centers, lo, hi, kind, eps, power, vector, w, dw):
    """``dw[i, j] = d w_i / d p_j`` of :func:`weights_at` as ``jax.jacfwd`` gives it (``w`` must hold the
    weights at ``p``; ``dw (q, d)``).

    JAX's derivative rules, reproduced: ``jnp.clip`` (``minimum(maximum(p, lo), hi)``) has
    derivative 1 inside, 0 outside and 1/2 at a bound (ties of max/min split the derivative); the
    coordinate ``g`` adds the factor ``g'(p_j)``.  A scalar parameter (``vector`` False, d = 1):
    ``d|u|/du = 1`` at ``u = 0`` (``u >= 0``), so at a training node the softmax weights take the
    right-hand derivative; ``jnp.interp`` takes the interval ``[c_{j-1}, c_j]`` with
    ``j = clip(searchsorted_right(p), 1, q - 1)``, i.e. the right-hand one at an interior node and
    the end one at ``hi``.  A vector parameter: the Euclidean norm has derivative 0 at 0 (the
    softmax at a node); each hat ``clip(v, 0, 1)`` (``v`` its rising or falling side, chosen by
    ``p_j <= c``) has derivative ``v'`` inside ``(0, 1)``, ``v' / 2`` at 0 or 1 and 0 beyond, and
    ``w_i``'s derivative along j is that of its hat along j times its other hats.
    """
    q, d = centers.shape[0], centers.shape[1]
    if kind == W_SOFTMAX:
        # l_i = 1 / (eps + D_i); softmax jvp: dw = w * (dl - sum_k w_k dl_k)
        for j in range(d):
            pj = p[j]
            pj, dc = _clipped(pj, lo[j], hi[j], power)
            gp = _rising(pj, power)
            rng = hi[j] - lo[j] if power == 1.0 else _rising(hi[j], power) - _rising(lo[j], power)
            for i in range(q):
                u = gp - _rising(centers[i, j], power)
                if vector:  # D_i = |v_i|, dD_i / dp_j = v_ij / D_i * dv_ij; v_ij = u / rng
                    s = 0.0
                    for k in range(d):
                        pk = min(max(p[k], lo[k]), hi[k])
                        rk = hi[k] - lo[k] if power == 1.0 else _rising(hi[k], power) - _rising(lo[k], power)
                        vk = (_rising(pk, power) - _rising(centers[i, k], power)) / rk
                        s += vk * vk
                    if s > 0.0:
                        D = np.sqrt(s)
                        dD = (u / rng) / D * (dc / rng)
                    else:
                        D = 0.0
                        dD = 0.0
                else:
                    D = abs(u) / rng
                    dD = dc * (1.0 if u >= 0.0 else -1.0) / rng
                den = eps + D
                dw[i, j] = -dD / (den * den)
            acc = 0.0
            for i in range(q):
                acc += w[i] * dw[i, j]
            for i in range(q):
                dw[i, j] = w[i] * (dw[i, j] - acc)
        return
    if not vector:  # jnp.interp of a scalar parameter: the interval's two nodes
        pj = p[0]
        pj, dc = _clipped(pj, lo[0], hi[0], power)
        jj = _hat_interval(pj, centers)
        for i in range(q):
            dw[i, 0] = 0.0
        sl = dc / (_rising(centers[jj, 0], power) - _rising(centers[jj - 1, 0], power))
        dw[jj - 1, 0] = -sl
        dw[jj, 0] = sl
        return
    # products of the per-component hats (dualest.rom.weights._hats)
    for i in range(q):
        for j in range(d):
            dw[i, j] = 1.0
    for j in range(d):
        pj = p[j]
        pj, dc = _clipped(pj, lo[j], hi[j], power)
        x = _rising(pj, power)
        for i in range(q):
            c = centers[i, j]
            lower = -np.inf
            upper = np.inf
            for k in range(q):
                ck = centers[k, j]
                if ck < c and ck > lower:
                    lower = ck
                if ck > c and ck < upper:
                    upper = ck
            gc = _rising(c, power)
            if x <= gc:
                if lower > -np.inf:
                    gl = _rising(lower, power)
                    v = (x - gl) / (gc - gl)
                    dv = 1.0 / (gc - gl)
                else:
                    v = 1.0
                    dv = 0.0
            else:
                if upper < np.inf:
                    gu = _rising(upper, power)
                    v = (gu - x) / (gu - gc)
                    dv = -1.0 / (gu - gc)
                else:
                    v = 1.0
                    dv = 0.0
            if v > 0.0 and v < 1.0:
                h, dh = v, dv
            elif v == 0.0 or v == 1.0:
                h, dh = v, 0.5 * dv
            else:
                h, dh = (0.0 if v < 0.0 else 1.0), 0.0
            # dw[i, k] holds the product of node i's hats but along k (times, for k = j, its own derivative)
            for k in range(d):
                dw[i, k] *= (dh * dc) if k == j else h


@njit(cache=True, _nrt=False)
def _hat_interval(p, centers):
    """Index ``j`` of the interval ``[c_{j-1}, c_j]`` that ``jnp.interp`` uses at ``p`` (``centers (q, 1)``
    increasing): ``clip(searchsorted_right, 1, q - 1)``."""
    q = centers.shape[0]
    j = q - 1
    for i in range(q):
        if centers[i, 0] > p:
            j = i
            break
    return 1 if j < 1 else j


@njit(cache=True)
def _weights_into(p, centers, kind, eps, power, w):
    """:func:`weights_at` for a scalar ``p`` and increasing ``centers (q,)``."""
    q = centers.shape[0]
    c2 = centers.reshape((q, 1))
    weights_at(np.full(1, p), c2, centers[:1], centers[q - 1:], kind, eps, power, w, 1)


@njit(cache=True)
def _dweights_into(p, centers, kind, eps, power, w, dw):
    """:func:`dweights_at` of a scalar ``p`` and increasing ``centers (q,)`` into ``dw (q,)``."""
    q = centers.shape[0]
    dweights_at(np.full(1, p), centers.reshape((q, 1)), centers[:1], centers[q - 1:], kind, eps, power, False, w,
                dw.reshape((q, 1)))
