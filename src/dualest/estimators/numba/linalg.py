r"""Small dense kernels of the filters: Cholesky, the polytopic sum, the exact (Joseph-form) masked update.

Measurement update
------------------
:math:`y = H x + v` is linear, so every state update of the compiled filters is the
exact Kalman update in Joseph form, as in :func:`dualest.filters.kalman.kf_update`; it
is computed on the reported rows only (NaN = missing), which equals the masked JAX
update (identity rows of R for the missing sensors) to round-off.  With
:math:`M = I - K H`, :math:`M P M^T + K R K^T` is evaluated as
:math:`MP - (MP\, H^T - K R) K^T` with :math:`MP = P - K (HP)`: the same product, in
:math:`O(n^2 m)` instead of :math:`O(n^3)`, formed on the transposes (P is symmetric)
so that every inner loop is an axpy along a row.

The innovation :math:`v = y - H m^-` is written out per sensor, 0 for a missing one
(as ``kf_update``'s ``info.innovation``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class UpdateWork(NamedTuple):
    """Scratch of :func:`linear_update` for ``m`` sensors and a state of dimension ``n``.

    ``HP`` and ``Kt`` may have more than ``n`` columns and ``MP`` more than ``n`` rows
    (the mKF reuses them for its parameter filter); only the leading ones are used.
    """

    idx: np.ndarray  # (m,) int64: indices of the reported sensors
    HP: np.ndarray  # (m, >= n): H_rep P
    S: np.ndarray  # (m, m): innovation covariance of the reported rows
    Ls: np.ndarray  # (m, m): its lower Cholesky factor
    Kt: np.ndarray  # (m, >= n): K^T
    v: np.ndarray  # (m,): innovation of the reported rows
    MP: np.ndarray  # (n, n): ((I - K H) P)^T
    MPH: np.ndarray  # (m, n): ((I - K H) P H^T - K R)^T


@njit(cache=True)
def update_work(m, n, cols):
    """An :class:`UpdateWork` for ``m`` sensors, state dimension ``n`` and ``cols >= n`` columns of ``HP``/``Kt``."""
    return UpdateWork(
        idx=np.empty(m, np.int64),
        HP=np.empty((m, cols)),
        S=np.empty((m, m)),
        Ls=np.empty((m, m)),
        Kt=np.empty((m, cols)),
        v=np.empty(m),
        MP=np.empty((n, n)),
        MPH=np.empty((m, n)),
    )


@njit(cache=True, _nrt=False)
def matmul_into(A, B, C, n):
    """``C = A B`` for ``n x n`` blocks, row by row (every inner loop an axpy along a row of ``B``)."""
    for i in range(n):
        for j in range(n):
            C[i, j] = 0.0
        for k in range(n):
            a_ = A[i, k]
            for j in range(n):
                C[i, j] += a_ * B[k, j]


@njit(cache=True, _nrt=False)
def symmetrize_into(S, n):
    """``S[:n, :n] = (S + S^T) / 2`` in place (the leading ``n x n`` block)."""
    for a in range(n):
        for b in range(a + 1, n):
            s_ = 0.5 * (S[a, b] + S[b, a])
            S[a, b] = s_
            S[b, a] = s_


@njit(cache=True, _nrt=False)
def chol_into(A, L, n):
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


@njit(cache=True, _nrt=False)
def mix_into(w, ops, A):
    """``A = sum_j w_j ops[j]`` (the polytopic operator for weights ``w``)."""
    q, r = ops.shape[0], ops.shape[1]
    for a in range(r):
        for b in range(r):
            A[a, b] = 0.0
    for j in range(q):
        wj = w[j]
        if wj == 0.0:  # (multilinear weights: all but a cell's corners)
            continue
        for a in range(r):
            for b in range(r):
                A[a, b] += wj * ops[j, a, b]


@njit(cache=True, _nrt=False)
def reported_into(y, idx):
    """Indices of the finite entries of ``y`` into ``idx``; returns their number."""
    k = 0
    for s in range(y.shape[0]):
        if np.isfinite(y[s]):
            idx[k] = s
            k += 1
    return k


@njit(cache=True, _nrt=False)
def linear_update(mean, P, off, H, R, y, wk, inn):
    """Exact Kalman update (Joseph form) of ``N(mean, P)`` in place, on the finite entries of ``y``.

    ``H`` is ``(m, r)`` and acts on ``mean[off:off + r]`` (the joint state ``[p; x]`` has
    ``off = 1``: measurement matrix ``[0 H]``; the KFs ``off = 0``); ``wk`` is an
    :class:`UpdateWork`; ``inn (m,)`` receives the innovation ``y - H mean`` (0 where
    ``y`` is NaN).  ``P`` must be symmetric (every caller symmetrises its predicted
    covariance exactly).  Returns ``(nis, n_reported)``.  Inner loops run along
    contiguous rows (axpy form) so that LLVM vectorises them.
    """
    idx, HP, S, Ls, Kt, v, MP, MPH = wk.idx, wk.HP, wk.S, wk.Ls, wk.Kt, wk.v, wk.MP, wk.MPH
    n = mean.shape[0]
    m = H.shape[0]
    r = H.shape[1]
    for s in range(m):
        inn[s] = 0.0
    k = reported_into(y, idx)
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
        inn[ha] = v[a]
    # S = HP H_rep^T + R_rep, symmetrised
    for a in range(k):
        for b in range(k):
            acc = 0.0
            hb = idx[b]
            for c in range(r):
                acc += HP[a, off + c] * H[hb, c]
            S[a, b] = acc + R[idx[a], hb]
    symmetrize_into(S, k)
    chol_into(S, Ls, k)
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
    symmetrize_into(P, n)
    return nis, k
