r"""One step of the joint UKF (apROM-jKF) on ``s = [p; x]``, the parameter first.

The step inflates p's row and column of the covariance by :math:`\sqrt\alpha` (the factor of
:mod:`.change`, 1 unless p may change and its corrections run one way), predicts with the
unscented transform below, updates exactly on the reported sensors (:func:`.linalg.linear_update`),
moves the running mean of p's normalised corrections (when a sensor reported), then clips
p's posterior mean to the training range.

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
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .change import change_drift, change_inflation
from .linalg import UpdateWork, chol_into, linear_update, symmetrize_into, update_work
from .weights import _weights_into


class JKFWork(NamedTuple):
    """Scratch of :func:`jkf_step` (``n = r + 1``, ``q`` local operators)."""

    Pj: np.ndarray  # (n, n): (n + lambda)(P + jitter I)
    L: np.ndarray  # (n, n): its lower Cholesky factor
    wts: np.ndarray  # (3, q): the weights at m_p, m_p + L_00, m_p - L_00
    A0T: np.ndarray  # (r, r): A(m_p)^T
    Bm: np.ndarray  # (q, r): b_j = A_j m_x
    Cm: np.ndarray  # (q, r): c_j = A_j l_0
    GT: np.ndarray  # (r, r): G^T, G = A(m_p) L[1:, 1:]
    FX: np.ndarray  # (3, n): f(m), f(m + L_0), f(m - L_0), then their deviations from the predicted mean
    mean: np.ndarray  # (n,): the predicted mean
    upd: UpdateWork


@njit(cache=True)
def jkf_work(r, m, q):
    """A :class:`JKFWork` for state dimension ``r``, ``m`` sensors and ``q`` local operators."""
    n = r + 1
    return JKFWork(Pj=np.empty((n, n)), L=np.empty((n, n)), wts=np.empty((3, q)), A0T=np.empty((r, r)),
                   Bm=np.empty((q, r)), Cm=np.empty((q, r)), GT=np.empty((r, r)), FX=np.empty((3, n)),
                   mean=np.empty(n), upd=update_work(m, n, n))


@njit(cache=True, _nrt=False)
def jkf_step(mdl, wa, sig, c, y, wk, inn):
    """Joint UKF step in place on ``c = JKFCarry(mean (r + 1,), cov, drift (1,))`` (see the module docstring).

    ``mdl``: one trajectory's :class:`~dualest.estimators.numba.structs.AdaptiveModel` (``opsT[j] = ops[j].T``,
    contiguous, so that every inner loop is an axpy along a row); ``wa``: its
    :class:`~dualest.estimators.numba.weights.WeightArgs`; ``sig``: the
    :class:`~dualest.estimators.numba.structs.SigmaArgs` of dimension ``r + 1`` (``W_i = W_1`` for every
    ``i >= 1``, used as such); ``wk``: a :class:`JKFWork`; ``inn (m,)`` receives the innovation
    ``y - H x_pred``.  Returns ``(nis, n_reported)``.
    """
    ops, opsT, centers, Q, qp = mdl.ops, mdl.opsT, mdl.centers, mdl.Q, mdl.q_p
    wkind, eps, power = wa.kind, wa.eps, wa.power
    c_sig, Wm, Wc, jitter = sig.c, sig.Wm, sig.Wc, sig.jitter
    mean, P = c.mean, c.cov
    Pj, L, wts, A0T, Bm, Cm, GT, FX, mp_ = wk.Pj, wk.L, wk.wts, wk.A0T, wk.Bm, wk.Cm, wk.GT, wk.FX, wk.mean
    n = mean.shape[0]
    r = n - 1
    q = ops.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    # p's standard deviation (its row and column of P) inflated when its corrections run one way
    alpha = change_inflation(mdl, c.drift[0], P[0, 0])
    if alpha > 1.0:
        g = np.sqrt(alpha)
        P[0, 0] = P[0, 0] * g * g
        for i in range(1, n):
            P[0, i] *= g
            P[i, 0] *= g
    # Square root: L L^T = (n + lambda)(P + jitter I), lower; L[0, i] = 0 for i >= 1.
    for i in range(n):
        for j in range(n):
            Pj[i, j] = c_sig * (P[i, j] + (jitter if i == j else 0.0))
    chol_into(Pj, L, n)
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
    symmetrize_into(P, n)
    # + blkdiag(q_p, Q) (Q symmetrised)
    P[0, 0] += qp
    for a in range(r):
        for b in range(r):
            P[1 + a, 1 + b] += 0.5 * (Q[a, b] + Q[b, a])
    for a in range(n):
        mean[a] = mp_[a]
    p_pred, var_pred = mean[0], P[0, 0]
    nis, k = linear_update(mean, P, 1, mdl.H, mdl.R, y, wk.upd, inn)
    if k > 0:  # the running mean of p's normalised corrections (of the unclipped posterior)
        c.drift[0] = change_drift(mdl, c.drift[0], p_pred, var_pred, mean[0], P[0, 0])
    # clip rule on the posterior mean of p
    if mean[0] < lo:
        mean[0] = lo
    if mean[0] > hi:
        mean[0] = hi
    return nis, k
