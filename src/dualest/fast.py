r"""Compiled (numba) kernels of the paper's estimators: the maths of :mod:`dualest.estimators`, faster.

:mod:`dualest.estimators` is the reference: pure JAX ``init``/``step`` pairs run
by ``lax.scan``.  This module runs *the same filters* (same equations, same
:class:`~dualest.estimators.KFParams` / :class:`~dualest.estimators.AdaptiveParams`
pytrees, same sigma points, clip rule, missing-sensor rule and outputs) as
explicit compiled loops, for three uses where the JAX path is slow on a CPU:

* one trajectory (a tight loop instead of ``lax.scan``'s per-step overhead);
* many trajectories (threads across trajectories, the kernels release the GIL; ``vmap``
  gains little on a CPU);
* one step at a time from Python (:mod:`dualest.online`), where a jitted JAX
  step costs 100+ us of dispatch per call and a numba call a few us.

Equivalence with :mod:`dualest.estimators` is tested to ~1e-9 (means,
covariances, p) in ``tests/test_fast.py``.  Only the order of floating-point
operations differs, through the reformulations below.

Joint UKF (apROM-jKF), transition
---------------------------------
State :math:`s = [p; x]` (parameter first, as :func:`dualest.estimators.jkf_step`),
:math:`n = r + 1`, van der Merwe points :math:`\mathcal X_0 = m`,
:math:`\mathcal X_{\pm i} = m \pm L_i` (:math:`i = 0..r`) with
:math:`L L^T = (n + \lambda) P` (lower Cholesky, in state order), and
:math:`f(p, x) = [p;\ \sum_j w_j(\mathrm{clip}(p)) A_j x]`.  Because p comes first,
the factor's first row is :math:`(L_{00}, 0, \dots, 0)`: every sigma point but
:math:`\mathcal X_{\pm 0}` has :math:`p = m_p`.  With :math:`l_0 = L_{1:,0}` and
:math:`A_0 = A(m_p)` the kernel evaluates the weights at three parameters only
(:math:`m_p, m_p \pm L_{00}`: :math:`3q` ``exp`` for the softmax instead of
:math:`(2n+1) q`), forms :math:`b_j = A_j m_x`, :math:`c_j = A_j l_0`,
:math:`A_0 = \sum_j w_j(m_p) A_j` and :math:`G = A_0 L_{1:,1:}` (lower-triangular
factor), and then

.. math::

    f(\mathcal X_0)_x = \sum_j w_j(m_p)\, b_j, \quad
    f(\mathcal X_{\pm 0})_x = \sum_j w_j(m_p \pm L_{00})\,(b_j \pm c_j), \quad
    f(\mathcal X_{\pm i}) = f(\mathcal X_0) \pm [0; G_{:,i}] \ (i \ge 1),

the same sigma points transformed by the same map, distributed.  The unscented
transform sums each pair :math:`f(\mathcal X_0) \pm D_i` in closed form (the
weights :math:`W_i, i \ge 1` are equal): with :math:`W' = W_0 + 2 r W_1` and
:math:`d_\bullet = f(\cdot) - \bar m`,

.. math::

    \bar m = W'^m f(\mathcal X_0) + W^m_1 (f(\mathcal X_{+0}) + f(\mathcal X_{-0})), \quad
    P^- = W'^c d_0 d_0^T + W^c_1 (d_{+0} d_{+0}^T + d_{-0} d_{-0}^T)
          + 2 W^c_1 \,\mathrm{blkdiag}(0, G G^T) + \mathrm{blkdiag}(q_p, Q).

Per step that is :math:`3 q r^2 + r^3 / 2` multiply-adds for the transition and
:math:`r^3 + 3 n^2` for the covariance, against :math:`q r^2 (r+3)/2 + 2 n q r`
and :math:`(2n+1) n^2` with the :math:`[x; p]` order (whose factor has a full p row,
so that every point has its own p).  Only the order of floating-point operations
differs from the JAX reference.

Measurement update (all filters)
--------------------------------
:math:`y = H x + v` is linear, so every state update is the exact Kalman update
in Joseph form, as in :func:`dualest.filters.kalman.kf_update`; it is computed
on the reported rows only (NaN = missing), which equals the masked JAX update
(identity rows of R for the missing sensors) to round-off.  With
:math:`M = I - K H`, :math:`M P M^T + K R K^T` is evaluated as
:math:`MP - (MP\, H^T - K R) K^T` with :math:`MP = P - K (HP)`: the same product, in
:math:`O(n^2 m)` instead of :math:`O(n^3)`, formed on the transposes (P is
symmetric) so that every inner loop is an axpy along a row.

Modular filter (apROM-mKF)
--------------------------
As :func:`dualest.estimators.mkf_step`: scalar parameter UKF (3 sigma points,
random walk, observation :math:`H A(p) \hat x_{k-1}` evaluated as
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1})`, noise R or the state filter's
predicted innovation covariance), clip, then the KF with :math:`A(\hat p_k)`.

``sensitivity="recurrent"`` (a runtime flag of the step :func:`_mkf_step` and the
kernel :func:`_mkf_run`; without it the paper's arithmetic is unchanged): the carry holds also
:math:`s_{k-1} = \partial \hat x_{k-1} / \partial p`, the parameter filter observes
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1} + (p - \hat p_{k-1}) H A_j s_{k-1})`,
then with :math:`g = A'(\hat p_k) \hat x_{k-1}` (:math:`A' = \sum_j w_j' A_j`, the
derivative ``jax.jacfwd`` takes of the clipped weights, see :func:`_dweights_into`)
the KF uses :math:`Q + \mathrm{var}(p)\, g g^T`, and
:math:`s_k = (I - K H)(A(\hat p_k) s_{k-1} + g)` with the update's gain on the
reported rows, as :func:`dualest.estimators.mkf_step`.

Weight functions supported: :class:`dualest.rom.SoftmaxWeights` and
:class:`dualest.rom.LinearInterpWeights`; sigma points:
:class:`dualest.filters.unscented.MerweScaledSigmaPoints` (any alpha, beta,
kappa, jitter).  Anything else raises :class:`~dualest.errors.ConfigError`
(use the JAX estimators).

Threads: the kernels release the GIL; a batch is cut into chunks that a
thread pool (default: one thread per CPU) hands out dynamically.  Kernels are compiled on
first use and cached on disk (numba ``cache=True``, next to this file or under
``NUMBA_CACHE_DIR``); :func:`warmup` compiles them all and returns the seconds.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache, partial
from typing import NamedTuple

import numpy as np
from numba import njit

from . import estimators as est
from .errors import ConfigError, DataError
from .filters.unscented import MerweScaledSigmaPoints
from .rom import LinearInterpWeights, SoftmaxWeights, check_coordinate

__all__ = [
    "FastEstimator",
    "rrom_kf",
    "oracle_kf",
    "aprom_jkf",
    "aprom_mkf",
    "from_estimator",
    "make_estimators",
    "run_estimators",
    "warmup",
    "WeightSpec",
    "SigmaSpec",
]

_KIND_KF, _KIND_JKF, _KIND_MKF = 0, 1, 2
_W_SOFTMAX, _W_LINEAR = 0, 1

# =========================================================================== small dense kernels


@njit(cache=True)
def _hat_interval(p, centers):
    """Index ``j`` of the interval ``[c_{j-1}, c_j]`` that ``jnp.interp`` uses at ``p``: ``clip(searchsorted_right, 1, q - 1)``."""
    q = centers.shape[0]
    j = q - 1
    for i in range(q):
        if centers[i] > p:
            j = i
            break
    return 1 if j < 1 else j


@njit(cache=True)
def _rising(v, power):
    """:func:`dualest.rom._rising_power`: ``log v`` or ``sign(a) v^a`` (``v`` for a = 1)."""
    if power == 1.0:
        return v
    if power == 0.0:
        return np.log(v)
    return v**power if power > 0.0 else -(v**power)


@njit(cache=True)
def _drising(v, power):
    if power == 1.0:
        return 1.0
    if power == 0.0:
        return 1.0 / v
    return abs(power) * v ** (power - 1.0)


@njit(cache=True)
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
    if kind == _W_SOFTMAX:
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


@njit(cache=True)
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
    if kind == _W_SOFTMAX:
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


@njit(cache=True)
def _chol_into(A, L, n):
    """Lower Cholesky factor of the leading ``n x n`` block of ``A`` into ``L``; NaN if not PD (as JAX)."""
    for j in range(n):
        for i in range(j):
            L[i, j] = 0.0
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        d = np.sqrt(s) if s > 0.0 else np.nan
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d


@njit(cache=True)
def _mix_into(w, ops, A):
    """``A = sum_j w_j ops[j]`` (the polytopic operator for weights ``w``)."""
    q, r = ops.shape[0], ops.shape[1]
    for a in range(r):
        for b in range(r):
            A[a, b] = 0.0
    for j in range(q):
        wj = w[j]
        for a in range(r):
            for b in range(r):
                A[a, b] += wj * ops[j, a, b]


@njit(cache=True)
def _linear_update(mean, P, n, off, H, R, y, idx, HP, S, Ls, Kt, v, MP, MPH):
    """Exact Kalman update (Joseph form) of ``N(mean, P)`` (dimension ``n``) in place.

    ``H`` is ``(m, r)`` with ``off + r <= n``: it acts on ``mean[off:off + r]`` (the
    joint state ``[p; x]`` has ``off = 1``: measurement matrix ``[0 H]``; the KFs
    ``off = 0``).  Only the finite entries of ``y`` are used.  ``P`` must be symmetric
    (every caller symmetrises its predicted covariance exactly).
    Returns ``(nis, n_reported)``.  Inner loops run along contiguous rows (axpy
    form) so that LLVM vectorises them.
    """
    m = H.shape[0]
    r = H.shape[1]
    k = 0
    for s in range(m):
        if np.isfinite(y[s]):
            idx[k] = s
            k += 1
    if k == 0:
        return 0.0, 0
    # HP = H_rep P  (k, n);  v = y_rep - H_rep mean
    for a in range(k):
        ha = idx[a]
        for b in range(n):
            HP[a, b] = 0.0
        acc = 0.0
        for c in range(r):
            h = H[ha, c]
            acc += h * mean[off + c]
            for b in range(n):
                HP[a, b] += h * P[off + c, b]
        v[a] = y[ha] - acc
    # S = HP H_rep^T + R_rep, symmetrised
    for a in range(k):
        for b in range(k):
            acc = 0.0
            hb = idx[b]
            for c in range(r):
                acc += HP[a, off + c] * H[hb, c]
            S[a, b] = acc + R[idx[a], hb]
    for a in range(k):
        for b in range(a + 1, k):
            s_ = 0.5 * (S[a, b] + S[b, a])
            S[a, b] = s_
            S[b, a] = s_
    _chol_into(S, Ls, k)
    # Kt = S^{-1} HP: forward then backward substitution on whole rows
    for a in range(k):
        for b in range(n):
            Kt[a, b] = HP[a, b]
        for c in range(a):
            l_ = Ls[a, c]
            for b in range(n):
                Kt[a, b] -= l_ * Kt[c, b]
        d = Ls[a, a]
        for b in range(n):
            Kt[a, b] /= d
    for a in range(k - 1, -1, -1):
        for c in range(a + 1, k):
            l_ = Ls[c, a]
            for b in range(n):
                Kt[a, b] -= l_ * Kt[c, b]
        d = Ls[a, a]
        for b in range(n):
            Kt[a, b] /= d
    # nis = |Ls^{-1} v|^2 (the whitened innovation is stored in S's first row, S is no longer needed)
    nis = 0.0
    for a in range(k):
        acc = v[a]
        for c in range(a):
            acc -= Ls[a, c] * S[0, c]
        wa = acc / Ls[a, a]
        S[0, a] = wa
        nis += wa * wa
    # mean += K v
    for a in range(k):
        va = v[a]
        for b in range(n):
            mean[b] += va * Kt[a, b]
    # Everything below on transposes, so that every inner loop is an axpy along a row (P is
    # symmetric): MPt = ((I - K H) P)^T = P - HP^T K^T, row j = P[j] - sum_a HP[a, j] Kt[a]
    for j in range(n):
        for i in range(n):
            MP[j, i] = P[j, i]
        for a in range(k):
            hj = HP[a, j]
            for i in range(n):
                MP[j, i] -= hj * Kt[a, i]
    # MPH[a] = ((I - K H) P H_rep^T - K R_rep)^T[a] = H_a MPt[off:off + r] - sum_b R[b, a] Kt[b]   (k, n)
    for a in range(k):
        ha = idx[a]
        for i in range(n):
            MPH[a, i] = 0.0
        for c in range(r):
            h = H[ha, c]
            for i in range(n):
                MPH[a, i] += h * MP[off + c, i]
        for b in range(k):
            rb = R[idx[b], ha]
            for i in range(n):
                MPH[a, i] -= rb * Kt[b, i]
    # P+ = (I - K H) P (I - K H)^T + K R K^T = MP - (MP H^T - K R) K^T, evaluated transposed
    # (row i = MPt[i] - sum_a Kt[a, i] MPH[a]), then symmetrised
    for i in range(n):
        for j in range(n):
            P[i, j] = MP[i, j]
        for a in range(k):
            g = Kt[a, i]
            for j in range(n):
                P[i, j] -= g * MPH[a, j]
    for i in range(n):
        for j in range(i + 1, n):
            s_ = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = s_
            P[j, i] = s_
    return nis, k


# =========================================================================== one step of each filter


@njit(cache=True)
def _kf_step(A, AT, Q, H, R, mean, P, y, wk):
    """KF predict (``A``, its transpose ``AT``, ``Q``) + exact update, in place; returns ``(nis, n_reported)``."""
    tmp_m, AP, idx, HP, S, Ls, Kt, v, MP, MPH = wk
    r = mean.shape[0]
    for i in range(r):
        tmp_m[i] = 0.0
    for c in range(r):
        mc = mean[c]
        for i in range(r):
            tmp_m[i] += mc * AT[c, i]
    for i in range(r):
        mean[i] = tmp_m[i]
    # AP = A P ; P = sym(AP A^T + Q)
    for i in range(r):
        for j in range(r):
            AP[i, j] = 0.0
        for c in range(r):
            a_ = A[i, c]
            for j in range(r):
                AP[i, j] += a_ * P[c, j]
    for i in range(r):
        for j in range(r):
            P[i, j] = 0.0
        for c in range(r):
            a_ = AP[i, c]
            for j in range(r):
                P[i, j] += a_ * AT[c, j]
    for i in range(r):
        for j in range(i, r):
            s_ = 0.5 * ((P[i, j] + Q[i, j]) + (P[j, i] + Q[j, i]))
            P[i, j] = s_
            P[j, i] = s_
    return _linear_update(mean, P, r, 0, H, R, y, idx, HP, S, Ls, Kt, v, MP, MPH)


def _kf_work(r, m):
    return (
        np.empty(r),
        np.empty((r, r)),
        np.empty(m, np.int64),
        np.empty((m, r)),
        np.empty((m, m)),
        np.empty((m, m)),
        np.empty((m, r)),
        np.empty(m),
        np.empty((r, r)),
        np.empty((m, r)),
    )


_kf_work_nb = njit(cache=True)(_kf_work)


@njit(cache=True)
def _jkf_step(ops, opsT, centers, wkind, eps, power, Q, qp, H, R, c_sig, Wm, Wc, jitter, mean, P, y, wk):
    """Joint UKF step on ``s = [p; x]`` in place (see the module docstring); returns ``(nis, n_reported)``.

    ``opsT[j] = ops[j].T`` (contiguous), so that every inner loop is an axpy along a row.
    ``Wm, Wc``: van der Merwe weights (``W_i = W_1`` for every ``i >= 1``, used as such).
    """
    (Pj, L, wts, A0T, Bm, Cm, GT, FX, mp_, idx, HP, S, Ls, Kt, v, MP, MPH) = wk
    n = mean.shape[0]
    r = n - 1
    q = ops.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    # Square root: L L^T = (n + lambda)(P + jitter I), lower; L[0, i] = 0 for i >= 1.
    for i in range(n):
        for j in range(n):
            Pj[i, j] = c_sig * (P[i, j] + (jitter if i == j else 0.0))
    _chol_into(Pj, L, n)
    pm = mean[0]
    l00 = L[0, 0]
    # The three parameter values of the sigma points: m_p (all but two points), m_p +- L_00.
    _weights_into(pm, centers, wkind, eps, power, wts[0])
    _weights_into(pm + l00, centers, wkind, eps, power, wts[1])
    _weights_into(pm - l00, centers, wkind, eps, power, wts[2])
    # b_j = A_j m_x, c_j = A_j l_0 (l_0 = L[1:, 0]); A0T = A(m_p)^T = sum_j w_j(m_p) A_j^T
    for a in range(r):
        for b in range(r):
            A0T[a, b] = 0.0
    for j in range(q):
        for a in range(r):
            Bm[j, a] = 0.0
            Cm[j, a] = 0.0
        w0 = wts[0, j]
        for k in range(r):
            mk = mean[1 + k]
            lk = L[1 + k, 0]
            for a in range(r):
                o = opsT[j, k, a]
                Bm[j, a] += mk * o
                Cm[j, a] += lk * o
                A0T[k, a] += w0 * o
    # GT[i] = A(m_p) L[1:, 1 + i]: the x part of f(m +- L_{1+i}) - f(m) (L[1:, 1:] lower triangular)
    for i in range(r):
        for a in range(r):
            GT[i, a] = 0.0
        for k in range(i, r):
            lk = L[1 + k, 1 + i]
            for a in range(r):
                GT[i, a] += lk * A0T[k, a]
    # FX: f(m), f(m + L_0), f(m - L_0); f(m +- L_{1+i}) = f(m) +- [0; GT[i]]
    FX[0, 0] = pm
    FX[1, 0] = pm + l00
    FX[2, 0] = pm - l00
    for i in range(3):
        for a in range(r):
            FX[i, 1 + a] = 0.0
    for j in range(q):
        w0 = wts[0, j]
        wp = wts[1, j]
        wm = wts[2, j]
        for a in range(r):
            bj = Bm[j, a]
            cj = Cm[j, a]
            FX[0, 1 + a] += w0 * bj
            FX[1, 1 + a] += wp * (bj + cj)
            FX[2, 1 + a] += wm * (bj - cj)
    # Unscented transform.  The pairs f(m) +- D_i (i >= 1) sum to 2 f(m) and add 2 W D_i D_i^T.
    wm0 = Wm[0] + 2 * r * Wm[1]
    wc0 = Wc[0] + 2 * r * Wc[1]
    wm1 = Wm[1]
    wc1 = Wc[1]
    for a in range(n):
        mp_[a] = wm0 * FX[0, a] + wm1 * (FX[1, a] + FX[2, a])
    for i in range(3):
        for a in range(n):
            FX[i, a] -= mp_[a]
    # (full loops, symmetrised after: triangular ones do not vectorise)
    for a in range(n):
        g0 = wc0 * FX[0, a]
        g1 = wc1 * FX[1, a]
        g2 = wc1 * FX[2, a]
        for b in range(n):
            P[a, b] = g0 * FX[0, b] + g1 * FX[1, b] + g2 * FX[2, b]
    for i in range(r):
        for a in range(r):
            g = 2.0 * wc1 * GT[i, a]
            for b in range(r):
                P[1 + a, 1 + b] += g * GT[i, b]
    for a in range(n):
        for b in range(a + 1, n):
            s_ = 0.5 * (P[a, b] + P[b, a])
            P[a, b] = s_
            P[b, a] = s_
    # + blkdiag(q_p, Q) (Q symmetrised)
    P[0, 0] += qp
    for a in range(r):
        for b in range(r):
            P[1 + a, 1 + b] += 0.5 * (Q[a, b] + Q[b, a])
    for a in range(n):
        mean[a] = mp_[a]
    nis, k = _linear_update(mean, P, n, 1, H, R, y, idx, HP, S, Ls, Kt, v, MP, MPH)
    # clip rule on the posterior mean of p
    if mean[0] < lo:
        mean[0] = lo
    if mean[0] > hi:
        mean[0] = hi
    return nis, k


def _jkf_work(r, m, q):
    n = r + 1
    return (
        np.empty((n, n)),
        np.empty((n, n)),
        np.empty((3, q)),
        np.empty((r, r)),
        np.empty((q, r)),
        np.empty((q, r)),
        np.empty((r, r)),
        np.empty((3, n)),
        np.empty(n),
        np.empty(m, np.int64),
        np.empty((m, n)),
        np.empty((m, m)),
        np.empty((m, m)),
        np.empty((m, n)),
        np.empty(m),
        np.empty((n, n)),
        np.empty((m, n)),
    )


_jkf_work_nb = njit(cache=True)(_jkf_work)


@njit(cache=True)
def _mkf_step(ops, opsT, centers, wkind, eps, power, Q, qp, H, R, c1, Wm1, Wc1, jitter, innov, recur, x, P, pstate, sens,
              y, wk, wr):
    """Modular (dual) step in place on ``x, P``, ``pstate = [p_mean, p_var]`` and ``sens``; returns ``(nis, n_reported)``.

    ``recur`` False: the paper's mKF (``sens`` and ``wr`` untouched and unused, any arrays of the right types).
    ``recur`` True: the recurrent sensitivity of :func:`dualest.estimators.mkf_step`
    (``wr`` from :func:`_mkf_rwork`).
    """
    (A, AT, wv, Gz, Z, Rp, HA, HAP, tmp_m, AP, idx, HP, S, Ls, Kt, v, MP, MPH) = wk
    (Bx, Gs, dw, gv, dv, Qe) = wr
    r = x.shape[0]
    m = H.shape[0]
    q = ops.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    pm = pstate[0]
    pv = pstate[1] + qp  # random walk
    # Observation noise of the parameter filter
    if innov:
        _weights_into(pm, centers, wkind, eps, power, wv)
        _mix_into(wv, ops, A)
        # HA = H A_pred ; R_p = R + HA P HA^T + H Q H^T
        for s in range(m):
            for b in range(r):
                acc = 0.0
                for c in range(r):
                    acc += H[s, c] * A[c, b]
                HA[s, b] = acc
        for s in range(m):
            for b in range(r):
                acc1 = 0.0
                acc2 = 0.0
                for c in range(r):
                    acc1 += HA[s, c] * P[c, b]
                    acc2 += H[s, c] * Q[c, b]
                HAP[s, b] = acc1
                AP[s, b] = acc2  # H Q (AP is (r, r) >= (m, r) used as scratch)
        for s in range(m):
            for t in range(m):
                acc = 0.0
                for c in range(r):
                    acc += HAP[s, c] * HA[t, c] + AP[s, c] * H[t, c]
                Rp[s, t] = R[s, t] + acc
    else:
        for s in range(m):
            for t in range(m):
                Rp[s, t] = R[s, t]
    # G_j = H A_j x_prev (q, m)
    for j in range(q):
        for a in range(r):
            acc = 0.0
            for c in range(r):
                acc += ops[j, a, c] * x[c]
            tmp_m[a] = acc
        for s in range(m):
            acc = 0.0
            for a in range(r):
                acc += H[s, a] * tmp_m[a]
            Gz[j, s] = acc
    if recur:
        # Bx_j = A_j x_prev (r,), Gs_j = H A_j s_prev (m,): h(p) = sum_j w_j(p) (G_j + (p - p_prev) Gs_j)
        for j in range(q):
            for a in range(r):
                acc = 0.0
                acc2 = 0.0
                for c in range(r):
                    acc += ops[j, a, c] * x[c]
                    acc2 += ops[j, a, c] * sens[c]
                Bx[j, a] = acc
                tmp_m[a] = acc2
            for s in range(m):
                acc = 0.0
                for a in range(r):
                    acc += H[s, a] * tmp_m[a]
                Gs[j, s] = acc
    # 3 sigma points of the scalar p and their observations Z_i = sum_j w_j(p_i) G_j
    sq = np.sqrt(c1 * (pv + jitter)) if c1 * (pv + jitter) > 0.0 else np.nan
    k = 0
    for s in range(m):
        if np.isfinite(y[s]):
            idx[k] = s
            k += 1
    pts0 = pm
    pts1 = pm + sq
    pts2 = pm - sq
    for i in range(3):
        pi = pts0 if i == 0 else (pts1 if i == 1 else pts2)
        _weights_into(pi, centers, wkind, eps, power, wv)
        if recur:
            dpi = pi - pm
            for s in range(m):
                acc = 0.0
                for j in range(q):
                    acc += wv[j] * (Gz[j, s] + dpi * Gs[j, s])
                Z[i, s] = acc
        else:
            for s in range(m):
                acc = 0.0
                for j in range(q):
                    acc += wv[j] * Gz[j, s]
                Z[i, s] = acc
    p_post = pm
    pv_post = pv
    if k > 0:
        # y_hat, dZ (reported rows), S = sum Wc dZ dZ^T + R_p, Pxz = sum Wc dX dZ
        dX1 = pts1 - pm
        dX2 = pts2 - pm
        for a in range(k):
            s = idx[a]
            yh = Wm1[0] * Z[0, s] + Wm1[1] * Z[1, s] + Wm1[2] * Z[2, s]
            v[a] = y[s] - yh
            for i in range(3):
                HP[a, i] = Z[i, s] - yh  # dZ^T (k, 3)
        for a in range(k):
            for b in range(k):
                acc = 0.0
                for i in range(3):
                    acc += Wc1[i] * HP[a, i] * HP[b, i]
                S[a, b] = acc + Rp[idx[a], idx[b]]
        for a in range(k):
            for b in range(a + 1, k):
                s_ = 0.5 * (S[a, b] + S[b, a])
                S[a, b] = s_
                S[b, a] = s_
        _chol_into(S, Ls, k)
        # Pxz (k,) = sum_i Wc_i dX_i dZ_i ; Kt = S^{-1} Pxz
        for a in range(k):
            Kt[a, 0] = Wc1[1] * dX1 * HP[a, 1] + Wc1[2] * dX2 * HP[a, 2]  # dX_0 = 0
        for a in range(k):
            acc = Kt[a, 0]
            for c in range(a):
                acc -= Ls[a, c] * Kt[c, 0]
            Kt[a, 0] = acc / Ls[a, a]
        for a in range(k - 1, -1, -1):
            acc = Kt[a, 0]
            for c in range(a + 1, k):
                acc -= Ls[c, a] * Kt[c, 0]
            Kt[a, 0] = acc / Ls[a, a]
        acc = 0.0
        for a in range(k):
            acc += Kt[a, 0] * v[a]
        p_post = pm + acc
        # P+ = sum_i Wc_i (dX_i - K dZ_i)^2 + K R_p K^T
        cov = 0.0
        for i in range(3):
            dxi = 0.0 if i == 0 else (dX1 if i == 1 else dX2)
            kd = 0.0
            for a in range(k):
                kd += Kt[a, 0] * HP[a, i]
            cov += Wc1[i] * (dxi - kd) * (dxi - kd)
        krk = 0.0
        for a in range(k):
            for b in range(k):
                krk += Kt[a, 0] * Rp[idx[a], idx[b]] * Kt[b, 0]
        pv_post = cov + krk
    if p_post < lo:
        p_post = lo
    if p_post > hi:
        p_post = hi
    pstate[0] = p_post
    pstate[1] = pv_post
    # State filter with A(p_post)
    _weights_into(p_post, centers, wkind, eps, power, wv)
    _mix_into(wv, ops, A)
    for a in range(r):
        for b in range(r):
            AT[a, b] = A[b, a]
    if not recur:
        return _kf_step(A, AT, Q, H, R, x, P, y, (tmp_m, AP, idx, HP, S, Ls, Kt, v, MP, MPH))
    # g = A'(p_hat) x_prev, Q_eff = Q + var(p) g g^T, d = A(p_hat) s_prev + g (before x is overwritten)
    _dweights_into(p_post, centers, wkind, eps, power, wv, dw)
    for a in range(r):
        gv[a] = 0.0
    for j in range(q):
        dj = dw[j]
        for a in range(r):
            gv[a] += dj * Bx[j, a]
    for a in range(r):
        acc = 0.0
        for c in range(r):
            acc += A[a, c] * sens[c]
        dv[a] = acc + gv[a]
    for a in range(r):
        ga = pv_post * gv[a]
        for b in range(r):
            Qe[a, b] = Q[a, b] + ga * gv[b]
    nis, k = _kf_step(A, AT, Qe, H, R, x, P, y, (tmp_m, AP, idx, HP, S, Ls, Kt, v, MP, MPH))
    # s = (I - K H) d on the reported rows (K^T in Kt[:k], their indices in idx[:k])
    for a in range(r):
        sens[a] = dv[a]
    for a in range(k):
        ha = idx[a]
        acc = 0.0
        for c in range(r):
            acc += H[ha, c] * dv[c]
        for b in range(r):
            sens[b] -= acc * Kt[a, b]
    return nis, k


def _mkf_work(r, m, q):
    return (
        np.empty((r, r)),
        np.empty((r, r)),
        np.empty(q),
        np.empty((q, m)),
        np.empty((3, m)),
        np.empty((m, m)),
        np.empty((m, r)),
        np.empty((m, r)),
        np.empty(r),
        np.empty((max(r, m), r)),
        np.empty(m, np.int64),
        np.empty((m, max(r, 3))),
        np.empty((m, m)),
        np.empty((m, m)),
        np.empty((m, r)),
        np.empty(m),
        np.empty((r, r)),
        np.empty((m, r)),
    )


_mkf_work_nb = njit(cache=True)(_mkf_work)


def _mkf_rwork(r, m, q):
    """Scratch of the recurrent sensitivity (``Bx, Gs, dw, g, d, Q_eff``)."""
    return (np.empty((q, r)), np.empty((q, m)), np.empty(q), np.empty(r), np.empty(r), np.empty((r, r)))


_mkf_rwork_nb = njit(cache=True)(_mkf_rwork)

# =========================================================================== whole trajectories
# Every parameter array has a leading batch axis of size 1 (shared) or B (one per trajectory);
# the kernels run trajectories b0..b1-1 and release the GIL, so threads can share a batch.


@njit(cache=True)
def _transpose_ops(ops):
    out = np.empty_like(ops)
    for j in range(ops.shape[0]):
        out[j] = ops[j].T
    return out


@njit(cache=True)
def _bi(arr, b):
    return np.int64(b) if arr.shape[0] > 1 else np.int64(0)


@njit(cache=True, nogil=True)
def _kf_run(b0, b1, A, Q, H, R, M0, C0, ys, X, XV, NIS, NR, XF, PF):
    r = M0.shape[1]
    m = H.shape[1]
    wk = _kf_work_nb(r, m)
    for b in range(b0, b1):
        mean = M0[_bi(M0, b)].copy()
        P = C0[_bi(C0, b)].copy()
        Ab, Qb, Hb, Rb = A[_bi(A, b)], Q[_bi(Q, b)], H[_bi(H, b)], R[_bi(R, b)]
        ATb = Ab.T.copy()
        for t in range(ys.shape[1]):
            nis, k = _kf_step(Ab, ATb, Qb, Hb, Rb, mean, P, ys[b, t], wk)
            for i in range(r):
                X[b, t, i] = mean[i]
                XV[b, t, i] = P[i, i]
            NIS[b, t] = nis
            NR[b, t] = k
        XF[b] = mean
        PF[b] = P


@njit(cache=True, nogil=True)
def _jkf_run(b0, b1, ops, centers, wkind, eps, power, Q, qp, H, R, M0, C0, c_sig, Wm, Wc, jitter,
             ys, X, XV, PP, PV, NIS, NR, XF, PF):
    n = M0.shape[1]
    r = n - 1
    m = H.shape[1]
    q = ops.shape[1]
    wk = _jkf_work_nb(r, m, q)
    for b in range(b0, b1):
        mean = M0[_bi(M0, b)].copy()
        P = C0[_bi(C0, b)].copy()
        opsb, cb, Qb, Hb, Rb = ops[_bi(ops, b)], centers[_bi(centers, b)], Q[_bi(Q, b)], H[_bi(H, b)], R[_bi(R, b)]
        qpb = qp[_bi(qp, b)]
        opsT = _transpose_ops(opsb)
        for t in range(ys.shape[1]):
            nis, k = _jkf_step(opsb, opsT, cb, wkind, eps, power, Qb, qpb, Hb, Rb, c_sig, Wm, Wc, jitter, mean, P,
                               ys[b, t], wk)
            for i in range(r):
                X[b, t, i] = mean[1 + i]
                XV[b, t, i] = P[1 + i, 1 + i]
            PP[b, t] = mean[0]
            PV[b, t] = P[0, 0]
            NIS[b, t] = nis
            NR[b, t] = k
        XF[b] = mean
        PF[b] = P


@njit(cache=True, nogil=True)
def _mkf_run(b0, b1, ops, centers, wkind, eps, power, Q, qp, H, R, M0, C0, S0, D0, c1, Wm1, Wc1, jitter, innov, recur,
             ys, X, XV, PP, PV, NIS, NR, XF, PF, SF, DF):
    """The mKF; carries ``D0 -> DF``, d x_hat / d p (batch, r), which stays as given unless ``recur``
    (sensitivity "recurrent")."""
    r = M0.shape[1]
    m = H.shape[1]
    q = ops.shape[1]
    wk = _mkf_work_nb(r, m, q)
    wr = _mkf_rwork_nb(r, m, q)
    for b in range(b0, b1):
        x = M0[_bi(M0, b)].copy()
        P = C0[_bi(C0, b)].copy()
        ps = S0[_bi(S0, b)].copy()
        sv = D0[_bi(D0, b)].copy()
        opsb, cb, Qb, Hb, Rb = ops[_bi(ops, b)], centers[_bi(centers, b)], Q[_bi(Q, b)], H[_bi(H, b)], R[_bi(R, b)]
        qpb = qp[_bi(qp, b)]
        opsT = _transpose_ops(opsb)
        for t in range(ys.shape[1]):
            nis, k = _mkf_step(opsb, opsT, cb, wkind, eps, power, Qb, qpb, Hb, Rb, c1, Wm1, Wc1, jitter, innov, recur,
                               x, P, ps, sv, ys[b, t], wk, wr)
            for i in range(r):
                X[b, t, i] = x[i]
                XV[b, t, i] = P[i, i]
            PP[b, t] = ps[0]
            PV[b, t] = ps[1]
            NIS[b, t] = nis
            NR[b, t] = k
        XF[b] = x
        PF[b] = P
        SF[b] = ps
        DF[b] = sv


_KERNELS = {"kf": _kf_run, "jkf": _jkf_run, "mkf": _mkf_run}

# =========================================================================== Python-facing API


class WeightSpec(NamedTuple):
    """A supported weight function as kernel arguments: ``kind`` (0 softmax, 1 hat), softmax ``eps`` and the
    parameter coordinate's ``power`` (:func:`dualest.rom.param_coordinate`)."""

    kind: int
    eps: float
    power: float


class SigmaSpec(NamedTuple):
    """Van der Merwe points for dimension ``n``: ``c = n + lambda``, weights ``Wm, Wc``, diagonal ``jitter``."""

    c: float
    Wm: np.ndarray
    Wc: np.ndarray
    jitter: float


def weight_spec(weights) -> WeightSpec:
    if isinstance(weights, SoftmaxWeights):
        return WeightSpec(_W_SOFTMAX, float(weights.eps), float(weights.power))
    if isinstance(weights, LinearInterpWeights):
        return WeightSpec(_W_LINEAR, 0.0, float(weights.power))
    raise ConfigError(
        f"the compiled estimators support SoftmaxWeights and LinearInterpWeights, not {type(weights).__name__}; "
        "use dualest.estimators for other weight functions"
    )


def sigma_spec(scheme, n: int) -> SigmaSpec:
    """The scheme's constants for dimension ``n``, computed as :class:`MerweScaledSigmaPoints` does."""
    if type(scheme) is not MerweScaledSigmaPoints:
        raise ConfigError(
            f"the compiled estimators support MerweScaledSigmaPoints, not {type(scheme).__name__}; "
            "use dualest.estimators for other sigma-point schemes"
        )
    return _sigma_spec_cached(scheme, n)


@lru_cache(maxsize=64)
def _sigma_spec_cached(scheme, n: int) -> SigmaSpec:
    # The same float64 arithmetic as MerweScaledSigmaPoints.weights, in NumPy (no JAX dispatch per call).
    lam = scheme._lambda(n)
    c = 0.5 / (n + lam)
    w0 = lam / (n + lam)
    Wm = np.full(2 * n + 1, c)
    Wc = np.full(2 * n + 1, c)
    Wm[0] = w0
    Wc[0] = w0 + 1.0 - scheme.alpha**2 + scheme.beta
    return SigmaSpec(float(n + lam), Wm, Wc, float(scheme.jitter))


# Expected number of dimensions of each parameter leaf without a batch axis.
_KF_NDIM = {"A": 2, "Q": 2, "H": 2, "R": 2, "m0": 1, "P0": 2, "p": 0}
_AD_NDIM = {"operators": 3, "centers": 1, "Q": 2, "H": 2, "R": 2, "m0": 1, "P0": 2, "p0": 0, "p_var0": 0, "q_p": 0}


def _batched_leaves(params, ndims: dict, B: int | None) -> dict:
    """Each leaf as a writable C-contiguous float64 array with a leading batch axis of size 1 or ``B``."""
    out = {}
    for name, nd in ndims.items():
        try:
            a = np.array(getattr(params, name), dtype=float, order="C")  # copy: one compiled signature
        except AttributeError:
            raise DataError(f"params has no field {name!r} (expected {sorted(ndims)})") from None
        if a.ndim == nd:
            a = a[None]
        elif a.ndim == nd + 1:
            if B is not None and a.shape[0] not in (1, B):
                raise DataError(f"params.{name} has a batch axis of {a.shape[0]}, but there are {B} sequences")
        else:
            raise DataError(f"params.{name} must have {nd} (or {nd + 1}, batched) dimensions, got shape {a.shape}")
        if not np.isfinite(a).all() and name != "p":
            raise DataError(f"params.{name} contains non-finite values")
        out[name] = a
    r = out["m0"].shape[1]
    m = out["H"].shape[1]
    for name, shape in {"Q": (r, r), "H": (m, r), "R": (m, m), "P0": (r, r)}.items():
        if out[name].shape[1:] != shape:
            raise DataError(f"params.{name} must be {shape} for r = {r}, m = {m}; got {out[name].shape[1:]}")
    if "A" in out and out["A"].shape[1:] != (r, r):
        raise DataError(f"params.A must be {(r, r)}, got {out['A'].shape[1:]}")
    if "operators" in out:
        if out["operators"].shape[2:] != (r, r) or out["operators"].shape[1] != out["centers"].shape[1]:
            raise DataError(
                f"params.operators must be (q, {r}, {r}) with q = len(centers) = {out['centers'].shape[1]}, "
                f"got {out['operators'].shape[1:]}"
            )
        if out["centers"].shape[1] < 2 or np.any(np.diff(out["centers"], axis=1) <= 0):
            raise DataError("params.centers must hold at least two strictly increasing training parameters")
    return out


def _check_ys(ys, m: int) -> np.ndarray:
    try:
        ys = np.array(ys, dtype=float, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError(f"measurements must be numeric arrays ({exc})") from None
    if ys.ndim != 3 or ys.shape[2] != m or ys.shape[1] < 1:
        raise DataError(f"measurements must have shape (batch, time, {m}) for {m} sensors, got {ys.shape}")
    if np.isinf(ys).any():
        k = tuple(int(i) for i in np.argwhere(np.isinf(ys))[0])
        raise DataError(f"infinite measurement at index {k} (use NaN to mark a missing sensor value)")
    return ys


class FastResult(NamedTuple):
    """Output of a compiled run: per-step estimates and the final filter state.

    ``estimates`` is an :class:`dualest.estimators.Estimate` of NumPy arrays with
    leading axes ``(batch, time)``; ``final_mean (batch, n)`` and ``final_cov
    (batch, n, n)`` are the last posterior (``n = r + 1`` for the jKF, whose state
    is ``[p; x]``: index 0 is the parameter, as in :class:`dualest.estimators.JointCarry`);
    ``final_param (batch, 2)`` = ``[p, var p]`` and ``final_sensitivity (batch, r)`` =
    ``d x_hat / d p`` (zeros unless the mKF's sensitivity is "recurrent") for the mKF,
    None otherwise.
    """

    estimates: est.Estimate
    final_mean: np.ndarray
    final_cov: np.ndarray
    final_param: np.ndarray | None
    final_sensitivity: np.ndarray | None = None


class Prepared(NamedTuple):
    """Kernel-ready parameters of one estimator (from :meth:`FastEstimator.prepare`)."""

    kind: str
    leaves: dict
    args: tuple  # kernel arguments between (b0, b1) and the initial carry
    tail: tuple  # kernel arguments between the initial carry and ys
    r: int
    m: int


def _init_carry(prep: Prepared):
    """The prior as batched arrays (``k = -1``), as :func:`dualest.estimators.kf_init` / ``jkf_init`` / ``mkf_init``."""
    lv = prep.leaves
    if prep.kind == "kf" or prep.kind == "mkf":
        carry = (lv["m0"].copy(), lv["P0"].copy())
        if prep.kind == "mkf":
            B = max(lv["p0"].shape[0], lv["p_var0"].shape[0])
            S0 = np.empty((B, 2))
            S0[:, 0] = lv["p0"]
            S0[:, 1] = lv["p_var0"]
            carry = carry + (S0, np.zeros((1, prep.r)))  # sensitivity d x_hat / d p, as mkf_init
        return carry
    r = prep.r
    B = max(lv["m0"].shape[0], lv["P0"].shape[0], lv["p0"].shape[0], lv["p_var0"].shape[0])
    M0 = np.zeros((B, r + 1))
    C0 = np.zeros((B, r + 1, r + 1))
    M0[:, 0] = lv["p0"]
    M0[:, 1:] = lv["m0"]
    C0[:, 0, 0] = lv["p_var0"]
    C0[:, 1:, 1:] = lv["P0"]
    return M0, C0


_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix="dualest-fast")
    return _POOL


def _launch(kernel, B: int, args_fn, threads: int) -> None:
    """Run ``kernel(b0, b1, ...)`` over ``range(B)``: inline, or in chunks handed out to ``threads`` threads."""
    if threads <= 1 or B <= 1:
        kernel(0, B, *args_fn())
        return
    args = args_fn()
    n_chunks = min(B, 4 * threads)  # dynamic hand-out: robust to cores shared with other jobs
    edges = np.linspace(0, B, n_chunks + 1).astype(int)
    futs = [_pool().submit(kernel, int(b0), int(b1), *args) for b0, b1 in zip(edges[:-1], edges[1:]) if b1 > b0]
    for f in futs:
        f.result()


class FastEstimator(NamedTuple):
    """A compiled estimator; mirrors :class:`dualest.estimators.Estimator`.

    ``kind`` is "kf", "jkf" or "mkf"; ``weights``/``scheme``/``param_noise``/``sensitivity``
    as in :func:`dualest.estimators.aprom_jkf` / :func:`~dualest.estimators.aprom_mkf`.
    """

    name: str
    kind: str
    weights: object = None
    scheme: object = None
    param_noise: str = "innovation"
    sensitivity: str = "none"

    def prepare(self, params, batch: int | None = None) -> Prepared:
        """Validate ``params`` (a ``KFParams`` / ``AdaptiveParams``) and lay it out for the kernels."""
        if self.kind == "kf":
            lv = _batched_leaves(params, _KF_NDIM, batch)
            return Prepared("kf", lv, (lv["A"], lv["Q"], lv["H"], lv["R"]), (), lv["m0"].shape[1], lv["H"].shape[1])
        lv = _batched_leaves(params, _AD_NDIM, batch)
        r, m = lv["m0"].shape[1], lv["H"].shape[1]
        w = weight_spec(self.weights)
        check_coordinate(w.power, lv["centers"])
        scheme = self.scheme or MerweScaledSigmaPoints()
        args = (lv["operators"], lv["centers"], w.kind, w.eps, w.power, lv["Q"], lv["q_p"], lv["H"], lv["R"])
        if self.kind == "jkf":
            s = sigma_spec(scheme, r + 1)
            return Prepared("jkf", lv, args, (s.c, s.Wm, s.Wc, s.jitter), r, m)
        if self.kind == "mkf":
            if self.param_noise not in ("innovation", "sensor"):
                raise ConfigError(f"param_noise must be 'innovation' or 'sensor', got {self.param_noise!r}")
            if self.sensitivity not in ("none", "recurrent"):
                raise ConfigError(f"sensitivity must be 'none' or 'recurrent', got {self.sensitivity!r}")
            s = sigma_spec(scheme, 1)
            tail = (s.c, s.Wm, s.Wc, s.jitter, self.param_noise == "innovation", self.sensitivity == "recurrent")
            return Prepared("mkf", lv, args, tail, r, m)
        raise ConfigError(f"unknown estimator kind {self.kind!r}")

    def init(self, params) -> tuple:
        """The prior carry ``(mean, cov[, param, sensitivity])`` with a leading batch axis (as the JAX ``init``)."""
        return _init_carry(self.prepare(params))

    def filter(self, params, ys) -> est.Estimate:
        """One measurement sequence ``ys (time, m)``; fields have a leading time axis."""
        ys = np.asarray(ys, dtype=float)
        if ys.ndim != 2:
            raise DataError(f"ys must be (time, m), got shape {ys.shape}")
        res = self.run(params, ys[None], threads=1)
        return est.Estimate(*(None if f is None else f[0] for f in res.estimates))

    def filter_batch(self, params, ys, threads: int | None = None) -> est.Estimate:
        """A batch ``ys (batch, time, m)``; every params leaf shared or with a leading batch axis."""
        return self.run(params, ys, threads=threads).estimates

    def run(self, params, ys, threads: int | None = None, carry=None) -> FastResult:
        """Like :meth:`filter_batch`, also returning the final posterior (:class:`FastResult`).

        ``carry`` (optional) replaces the prior: ``(mean, cov)`` (the jKF's over ``[p; x]``,
        as ``final_mean``/``final_cov`` of a previous run) or, for the mKF,
        ``(mean, cov, [p, var p], sensitivity)``, each with a leading batch axis of 1 or B
        (a 3-tuple without the sensitivity starts it at zero).
        ``threads``: worker threads across trajectories (default: all CPUs).
        """
        prep = params if isinstance(params, Prepared) else self.prepare(params, np.shape(ys)[0] if np.ndim(ys) == 3 else None)
        ys = _check_ys(ys, prep.m)
        return run_prepared(prep, ys, carry, os.cpu_count() or 1 if threads is None else threads)


def run_prepared(prep: Prepared, ys: np.ndarray, carry=None, threads: int = 1) -> FastResult:
    """Run the kernel of ``prep`` over a validated ``(B, T, m)`` float64 C-contiguous ``ys``."""
    B, T = ys.shape[:2]
    r = prep.r
    carry = _init_carry(prep) if carry is None else _check_carry(prep, carry, B)
    X, XV = np.empty((B, T, r)), np.empty((B, T, r))
    NIS, NR = np.empty((B, T)), np.empty((B, T), np.int64)
    kernel = _KERNELS[prep.kind]
    if prep.kind == "kf":
        XF, PF = np.empty((B, r)), np.empty((B, r, r))
        _launch(kernel, B, lambda: (*prep.args, *carry, ys, X, XV, NIS, NR, XF, PF), threads)
        p = np.broadcast_to(prep.leaves["p"].reshape(-1, 1), (B, T)).copy()
        return FastResult(est.Estimate(X, XV, p, np.zeros((B, T)), NIS, NR), XF, PF, None)
    PP, PV = np.empty((B, T)), np.empty((B, T))
    if prep.kind == "jkf":
        XF, PF, SF = np.empty((B, r + 1)), np.empty((B, r + 1, r + 1)), None
        _launch(kernel, B, lambda: (*prep.args, *carry, *prep.tail, ys, X, XV, PP, PV, NIS, NR, XF, PF), threads)
        DF = None
    else:
        XF, PF, SF, DF = np.empty((B, r)), np.empty((B, r, r)), np.empty((B, 2)), np.empty((B, r))
        _launch(kernel, B, lambda: (*prep.args, *carry, *prep.tail, ys, X, XV, PP, PV, NIS, NR, XF, PF, SF, DF),
                threads)
    return FastResult(est.Estimate(X, XV, PP, PV, NIS, NR), XF, PF, SF, DF)


def _check_carry(prep: Prepared, carry, B: int) -> tuple:
    """A user-given carry for ``prep``'s kernel, checked for shape; the mKF's may omit the sensitivity (then zero).

    ``(mean, cov)`` must be ``(1 or B, n)``, ``(1 or B, n, n)`` with ``n = r + 1`` for the
    jKF (state ``[p; x]``) and ``n = r`` otherwise.
    """
    n = prep.r + 1 if prep.kind == "jkf" else prep.r
    if prep.kind != "mkf" and len(carry) != 2:
        raise DataError(f"a {prep.kind} carry is (mean, cov), got {len(carry)} arrays")
    if prep.kind == "mkf" and len(carry) not in (3, 4):
        raise DataError(f"an mKF carry is (mean, cov, [p, var p], sensitivity), got {len(carry)} arrays")
    mean = np.array(carry[0], dtype=float, order="C")
    cov = np.array(carry[1], dtype=float, order="C")
    if mean.ndim == 1:
        mean = mean[None]
    if cov.ndim == 2:
        cov = cov[None]
    if mean.ndim != 2 or mean.shape[1] != n or cov.shape[1:] != (n, n) or cov.ndim != 3:
        raise DataError(f"the carry's mean and cov must be (batch, {n}) and (batch, {n}, {n}), "
                        f"got shapes {np.shape(carry[0])} and {np.shape(carry[1])}")
    for name, a in (("mean", mean), ("cov", cov)):
        if a.shape[0] not in (1, B):
            raise DataError(f"the carry's {name} has a batch axis of {a.shape[0]}, but there are {B} sequences")
    if prep.kind != "mkf":
        return mean, cov
    param = np.array(carry[2], dtype=float, order="C")
    if param.ndim == 1:
        param = param[None]
    if param.ndim != 2 or param.shape[1] != 2 or param.shape[0] not in (1, B):
        raise DataError(f"the mKF carry's [p, var p] must be (1 or {B}, 2), got shape {np.shape(carry[2])}")
    recurrent = prep.tail[-1]  # the kernel's last flag
    if len(carry) == 4 and not recurrent and np.asarray(carry[3]).any():
        raise DataError("a nonzero sensitivity in the carry needs the mKF's sensitivity 'recurrent'")
    if len(carry) == 3:
        return (mean, cov, param, np.zeros((1, prep.r)))
    sens = np.asarray(carry[3], dtype=float)
    if sens.ndim == 1:
        sens = sens[None]
    if sens.ndim != 2 or sens.shape[1] != prep.r:
        raise DataError(f"the mKF sensitivity must be (batch, {prep.r}), got shape {np.shape(carry[3])}")
    if sens.shape[0] not in (1, B):
        raise DataError(f"the mKF sensitivity has a batch axis of {sens.shape[0]}, but there are {B} sequences")
    return (mean, cov, param, np.ascontiguousarray(sens))


def rrom_kf() -> FastEstimator:
    return FastEstimator("rROM-KF", "kf")


def oracle_kf() -> FastEstimator:
    return FastEstimator("apROM-KF (true p)", "kf")


def aprom_jkf(weights, scheme=None) -> FastEstimator:
    scheme = scheme or MerweScaledSigmaPoints()
    weight_spec(weights), sigma_spec(scheme, 2)  # fail early on unsupported strategies
    return FastEstimator("apROM-jKF", "jkf", weights, scheme)


def aprom_mkf(weights, scheme=None, param_noise: str = "innovation", sensitivity: str = "none") -> FastEstimator:
    scheme = scheme or MerweScaledSigmaPoints()
    weight_spec(weights), sigma_spec(scheme, 1)
    if param_noise not in ("innovation", "sensor"):
        raise ConfigError(f"param_noise must be 'innovation' or 'sensor', got {param_noise!r}")
    if sensitivity not in ("none", "recurrent"):
        raise ConfigError(f"sensitivity must be 'none' or 'recurrent', got {sensitivity!r}")
    return FastEstimator("apROM-mKF", "mkf", weights, scheme, param_noise, sensitivity)


def from_estimator(e) -> FastEstimator:
    """The compiled twin of a :mod:`dualest.estimators` estimator (same name and options)."""
    if isinstance(e, FastEstimator):
        return e
    if e.step is est.kf_step:
        return FastEstimator(e.name, "kf")
    if isinstance(e.step, partial) and e.step.func in (est.jkf_step, est.mkf_step):
        kw = e.step.keywords
        if e.step.func is est.jkf_step:
            return aprom_jkf(kw["weights"], kw.get("scheme"))._replace(name=e.name)
        return aprom_mkf(
            kw["weights"], kw.get("scheme"), kw.get("param_noise", "innovation"), kw.get("sensitivity", "none")
        )._replace(name=e.name)
    raise ConfigError(f"no compiled version of estimator {e.name!r}")


def make_estimators(models, tuning) -> dict[str, FastEstimator]:
    """Compiled twins of :func:`dualest.pipeline.make_estimators` (same names, same tuning)."""
    from . import pipeline

    return {name: from_estimator(e) for name, e in pipeline.make_estimators(models, tuning).items()}


def run_estimators(models, fp, tuning, ys, p_true, threads: int | None = None):
    """Compiled twin of :func:`dualest.pipeline.run_estimators`: same inputs, same ``RunResult``."""
    from . import pipeline

    ys = pipeline.check_measurements(ys, np.shape(fp.robust.H)[0])
    p_true = np.asarray(p_true, dtype=float)
    if p_true.shape != (ys.shape[0],):
        raise DataError(f"p_true must have shape ({ys.shape[0]},), one per measurement sequence; got {p_true.shape}")
    out, secs, comp = {}, {}, {}
    for name, e in make_estimators(models, tuning).items():
        comp[name] = warmup((e.kind,))
        t0 = time.perf_counter()
        if e.kind == "kf" and name.startswith("apROM-KF"):
            params = fp.oracle(p_true)
        elif e.kind == "kf":
            params = fp.robust
        else:
            params = fp.adaptive
        out[name] = e.filter_batch(params, ys, threads=threads)
        secs[name] = time.perf_counter() - t0
    fields = {"estimates": out, "seconds": secs, "compile_seconds": comp}
    return pipeline.RunResult(**{k: v for k, v in fields.items() if k in pipeline.RunResult._fields})


def warmup(kinds=("kf", "jkf", "mkf")) -> float:
    """Compile (or load from numba's disk cache) the kernels of ``kinds``; returns the seconds it took.

    ``"mkf"`` compiles the one mKF kernel (both sensitivities: a runtime flag).

    Compilation happens once per process (and once per machine with the disk cache);
    a call for kernels already loaded costs microseconds.
    """
    t0 = time.perf_counter()
    r, m, q, T = 2, 1, 2, 2
    kp = est.KFParams(np.eye(r), np.eye(r), np.ones((m, r)), np.eye(m), np.zeros(r), np.eye(r), np.asarray(0.0))
    ap = est.AdaptiveParams(np.stack([np.eye(r)] * q), np.array([0.0, 1.0]), np.eye(r), np.ones((m, r)), np.eye(m),
                            np.zeros(r), np.eye(r), np.asarray(0.5), np.asarray(0.1), np.asarray(1e-6))
    ys = np.zeros((1, T, m))
    if "kf" in kinds:
        rrom_kf().run(kp, ys, threads=1)
    if "jkf" in kinds:
        aprom_jkf(SoftmaxWeights()).run(ap, ys, threads=1)
    if "mkf" in kinds:
        aprom_mkf(SoftmaxWeights()).run(ap, ys, threads=1)
    return time.perf_counter() - t0
