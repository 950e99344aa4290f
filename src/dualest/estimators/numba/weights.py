r"""Compiled weight functions of the polytopic operator and their parameter coordinate (numpy/numba only).

The kernels of :mod:`dualest.estimators.numba` evaluate ``A(p) = sum_j w_j(p) A_j`` with the
weights of :class:`dualest.rom.SoftmaxWeights` (``kind`` :data:`W_SOFTMAX`),
:class:`dualest.rom.LinearInterpWeights` (hat functions, ``kind`` :data:`W_LINEAR`), both in the coordinate
``g(p)`` of :func:`dualest.rom.param_coordinate` (``power``:
``1`` for p itself, ``0`` for ``log p``, ``a`` for ``sign(a) p^a``), and, for the
recurrent mKF, their derivative in p as ``jax.jacfwd`` takes it; or of
:class:`dualest.rom.BarycentricWeights` (``kind`` :data:`W_BARYCENTRIC`, a vector parameter on scattered
nodes: :func:`barycentric_at`, its simplices ``(s, d + 1)`` and their inverse edge matrices ``(s, d, d)``
in the model, :class:`~dualest.estimators.numba.structs.AdaptiveModel`).  Exactly at a node, or where p
lies on an edge of the triangulation (a p clipped onto a side of the box that a hull edge lies on), the
simplex and the derivative of a zero coordinate's clip depend on round-off in both engines.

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

W_SOFTMAX, W_LINEAR, W_BARYCENTRIC = 0, 1, 2


class WeightArgs(NamedTuple):
    """A weight function as kernel arguments: ``kind`` (:data:`W_SOFTMAX`, :data:`W_LINEAR` or
    :data:`W_BARYCENTRIC`), the softmax ``eps`` (unused by the others) and the parameter coordinate's ``power``
    (1 for the barycentric weights).  The barycentric weights' triangulation is in the model
    (:class:`~dualest.estimators.numba.structs.AdaptiveModel` ``simplices``, ``tinv``)."""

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
def weights_at(p, centers, lo, hi, kind, eps, power, w, d, simplices, tinv):
    """``w = weights(clip(p, lo, hi), centers, hi - lo)`` for ``p (d,)``, ``centers (q, d)``: the softmax of
    the normalised distances or the product of the hat functions, in the coordinate of ``power``
    (:func:`_rising`: increasing, so the clip and the intervals are the same in p).  ``d`` is
    ``centers.shape[1]``, an argument so that a caller compiled for a constant d (the filter steps for
    d = 1) gets this code specialised: inlined.  ``simplices (s, d + 1)``, ``tinv (s, d, d)``: the barycentric
    weights' triangulation (:func:`barycentric_at`; unused by the others)."""
    q = centers.shape[0]
    if kind == W_BARYCENTRIC:
        barycentric_at(p, centers, lo, hi, simplices, tinv, w, d)
        return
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
def weights1(p, centers, lo, hi, kind, eps, power, w, simplices, tinv):
    """:func:`weights_at` for d = 1 (a constant), compiled once: the filter steps of d's class 1 call it (instead
    of an inlined copy at each of their call sites, which would cost their first compile seconds each)."""
    weights_at(p, centers, lo, hi, kind, eps, power, w, 1, simplices, tinv)


@njit(cache=True, _nrt=False)
def weights2(p, centers, lo, hi, kind, eps, power, w, simplices, tinv):
    """:func:`weights_at` for d = 2 (a constant), compiled once (as :func:`weights1`)."""
    weights_at(p, centers, lo, hi, kind, eps, power, w, 2, simplices, tinv)


@njit(cache=True, _nrt=False)
def weightsd(p, centers, lo, hi, kind, eps, power, w, d, simplices, tinv):
    """:func:`weights_at` for a run-time d, compiled once (as :func:`weights1`)."""
    weights_at(p, centers, lo, hi, kind, eps, power, w, d, simplices, tinv)


@njit(cache=True, _nrt=False, inline="always")
def weights_of(p, centers, lo, hi, kind, eps, power, w, d, simplices, tinv):
    """:func:`weights_at` through :func:`weights1` / :func:`weights2` / :func:`weightsd` (by ``d``, a constant
    in the callers of classes 1 and 2: the other calls are removed)."""
    if d == 1:
        weights1(p, centers, lo, hi, kind, eps, power, w, simplices, tinv)
    elif d == 2:
        weights2(p, centers, lo, hi, kind, eps, power, w, simplices, tinv)
    else:
        weightsd(p, centers, lo, hi, kind, eps, power, w, d, simplices, tinv)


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
def dweights_at(p, centers, lo, hi, kind, eps, power, vector, w, dw, simplices, tinv):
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
    ``w_i``'s derivative along j is that of its hat along j times its other hats.  Barycentric weights:
    :func:`dbarycentric_at`.
    """
    q, d = centers.shape[0], centers.shape[1]
    if kind == W_BARYCENTRIC:
        dbarycentric_at(p, centers, lo, hi, simplices, tinv, dw)
        return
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
    weights_at(np.full(1, p), c2, centers[:1], centers[q - 1:], kind, eps, power, w, 1, np.zeros((0, 2), np.int64),
               np.zeros((0, 1, 1)))


@njit(cache=True)
def _dweights_into(p, centers, kind, eps, power, w, dw):
    """:func:`dweights_at` of a scalar ``p`` and increasing ``centers (q,)`` into ``dw (q,)``."""
    q = centers.shape[0]
    dweights_at(np.full(1, p), centers.reshape((q, 1)), centers[:1], centers[q - 1:], kind, eps, power, False, w,
                dw.reshape((q, 1)), np.zeros((0, 2), np.int64), np.zeros((0, 1, 1)))


# --------------------------------------------------------------------------- barycentric weights


def barycentric_tinv(centers, simplices) -> np.ndarray:
    """The inverse of each simplex's edge matrix, ``tinv (s, d, d)``, for :func:`barycentric_at` (NumPy, once per
    model): with ``V = centers[simplices] / (hi - lo)`` (each component in units of its range, as
    :class:`dualest.rom.BarycentricWeights`), ``T = [v_0 - v_d, ..., v_{d-1} - v_d]`` and the coordinates
    ``lam_{:d} = T^{-1} (x - v_d)``, ``lam_d = 1 - sum lam_{:d}``.  Raises ``np.linalg.LinAlgError`` for a flat
    simplex."""
    centers = np.asarray(centers, dtype=float)
    rng = centers.max(axis=0) - centers.min(axis=0)
    V = centers[np.asarray(simplices)] / rng  # (s, d + 1, d)
    T = np.swapaxes(V[:, :-1] - V[:, -1:], 1, 2)
    return np.ascontiguousarray(np.linalg.inv(T))


@njit(cache=True, _nrt=False, inline="always")
def _bary_lam(p, centers, lo, hi, simplices, tinv, s, k, d):
    """Barycentric coordinate ``k < d`` of ``clip(p)`` in simplex ``s`` (in units of each component's range)."""
    vl = simplices[s, d]
    lam = 0.0
    for j in range(d):
        rng = hi[j] - lo[j]
        u = _clip(p[j], lo[j], hi[j]) / rng - centers[vl, j] / rng
        lam += tinv[s, k, j] * u
    return lam


@njit(cache=True, _nrt=False)
def _bary_best(p, centers, lo, hi, simplices, tinv, d):
    """The simplex of :class:`dualest.rom.BarycentricWeights`: the largest smallest coordinate (``jnp.argmax``:
    the first of equal ones)."""
    best = 0
    best_min = -np.inf
    for s in range(simplices.shape[0]):
        tot = 0.0
        mn = np.inf
        for k in range(d):
            lam = _bary_lam(p, centers, lo, hi, simplices, tinv, s, k, d)
            tot += lam
            if lam < mn:
                mn = lam
        last = 1.0 - tot
        if last < mn:
            mn = last
        if mn > best_min:
            best_min = mn
            best = s
    return best


@njit(cache=True, _nrt=False)
def barycentric_at(p, centers, lo, hi, simplices, tinv, w, d):
    """:class:`dualest.rom.BarycentricWeights` at ``clip(p, lo, hi)``: the barycentric coordinates of p in the
    simplex (rows of ``simplices (s, d + 1)``, indices of nodes; ``tinv`` from :func:`barycentric_tinv`) whose
    smallest coordinate is the largest (the one containing p; outside the nodes' hull, the one p is least
    outside), clipped at zero and renormalised; zero on the other nodes."""
    for i in range(centers.shape[0]):
        w[i] = 0.0
    best = _bary_best(p, centers, lo, hi, simplices, tinv, d)
    tot = 0.0
    for k in range(d):
        lam = _bary_lam(p, centers, lo, hi, simplices, tinv, best, k, d)
        tot += lam
        w[simplices[best, k]] = lam
    w[simplices[best, d]] = 1.0 - tot
    acc = 0.0
    for k in range(d + 1):
        i = simplices[best, k]
        w[i] = _clip(w[i], 0.0, np.inf)
        acc += w[i]
    for k in range(d + 1):
        i = simplices[best, k]
        w[i] = w[i] / acc


@njit(cache=True, _nrt=False, inline="always")
def _bary_coordinate(p, centers, lo, hi, simplices, tinv, best, k, d, j, dx, tot, dtot):
    """Coordinate ``k`` of ``clip(p)`` in simplex ``best`` and its derivative along component ``j`` (``dx`` the
    clip's derivative over the range), with the running sums ``tot``, ``dtot`` of the first ``d`` (the last
    coordinate is ``1 - tot``): returns ``(lam, dlam, tot, dtot)``."""
    if k < d:
        lam = _bary_lam(p, centers, lo, hi, simplices, tinv, best, k, d)
        dlam = tinv[best, k, j] * dx
        return lam, dlam, tot + lam, dtot + dlam
    return 1.0 - tot, -dtot, tot, dtot


@njit(cache=True, _nrt=False)
def dbarycentric_at(p, centers, lo, hi, simplices, tinv, dw):
    """``dw[i, j] = d w_i / d p_j`` of :func:`barycentric_at` as ``jax.jacfwd`` takes it: in the chosen simplex
    (its choice has no derivative) ``d lam_{:d} / dp_j = T^{-1}_{:, j} clip'(p_j) / (hi_j - lo_j)``
    (``clip'`` 1 inside, 1/2 at a bound, 0 outside), ``d lam_d = -sum``; the clip at zero passes the derivative
    of a positive coordinate, half of it at zero and none below; then the quotient rule of ``b / sum b``."""
    q, d = centers.shape[0], centers.shape[1]
    for i in range(q):
        for j in range(d):
            dw[i, j] = 0.0
    best = _bary_best(p, centers, lo, hi, simplices, tinv, d)
    # the clipped coordinates b_k and their sum (as barycentric_at)
    tot = 0.0
    bsum = 0.0
    for k in range(d + 1):
        if k < d:
            lam = _bary_lam(p, centers, lo, hi, simplices, tinv, best, k, d)
            tot += lam
        else:
            lam = 1.0 - tot
        bsum += _clip(lam, 0.0, np.inf)
    for j in range(d):
        dx = _dclip(p[j], lo[j], hi[j]) / (hi[j] - lo[j])
        tot = 0.0
        dtot = 0.0
        dbsum = 0.0
        for k in range(d + 1):  # first pass: the derivative of the sum
            lam, dlam, tot, dtot = _bary_coordinate(p, centers, lo, hi, simplices, tinv, best, k, d, j, dx, tot, dtot)
            dbsum += _dpos(lam) * dlam
        tot = 0.0
        dtot = 0.0
        for k in range(d + 1):
            lam, dlam, tot, dtot = _bary_coordinate(p, centers, lo, hi, simplices, tinv, best, k, d, j, dx, tot, dtot)
            b = _clip(lam, 0.0, np.inf)
            dw[simplices[best, k], j] = _dpos(lam) * dlam / bsum - b * dbsum / (bsum * bsum)


@njit(cache=True, _nrt=False, inline="always")
def _dpos(x):
    """``d max(x, 0) / dx`` as JAX takes it: 1 above, 1/2 at 0 (a tie), 0 below."""
    if x > 0.0:
        return 1.0
    if x == 0.0:
        return 0.5
    return 0.0


@njit(cache=True)
def _vector_weights_into(p, centers, kind, eps, power, vector, simplices, tinv, w, dw):
    """:func:`weights_at` and :func:`dweights_at` of ``p (d,)`` on nodes ``centers (q, d)`` (the box of their
    ranges) into ``w (q,)`` and ``dw (q, d)``: the kernels' weights, callable from Python (tests)."""
    lo = np.empty(centers.shape[1])
    hi = np.empty(centers.shape[1])
    for j in range(centers.shape[1]):
        lo[j] = centers[:, j].min()
        hi[j] = centers[:, j].max()
    weights_at(p, centers, lo, hi, kind, eps, power, w, centers.shape[1], simplices, tinv)
    dweights_at(p, centers, lo, hi, kind, eps, power, vector, w, dw, simplices, tinv)
