r"""One step of the joint UKF (apROM-jKF) on ``s = [p; x]``, the parameter first.

The parameter has d components (a scalar one is d = 1).  The step inflates each component's row and
column of the covariance by :math:`\sqrt{\alpha_j}` (the factor of :mod:`.change`, 1 unless p may
change and that component's corrections run one way), predicts with the unscented transform below,
updates exactly on the reported sensors (:func:`.linalg.linear_update`), moves the running means of
p's normalised corrections (when a sensor reported), then clips p's posterior mean to the box of the
training ranges.

Joint UKF (apROM-jKF), transition
---------------------------------
State :math:`s = [p; x]` (the d components of p first, as :func:`dualest.estimators.jkf_step`),
:math:`n = d + r`, van der Merwe points :math:`\mathcal X_0 = m`,
:math:`\mathcal X_{\pm i} = m \pm L_i` (:math:`i = 0..n-1`) with
:math:`L L^T = (n + \lambda) P` (lower Cholesky, in state order), and
:math:`f(p, x) = [p;\ \sum_j w_j(\mathrm{clip}(p)) A_j x]`.  Because p comes first,
the factor's first d rows are :math:`[L_{pp}\ 0]` (:math:`L_{pp}` lower triangular): every sigma
point but the 2d points :math:`\mathcal X_{\pm i}, i < d` has :math:`p = m_p`.  With
:math:`l_i = L_{d:,i}` (:math:`i < d`) and :math:`A_0 = A(m_p)` the kernel evaluates the
weights at 2d + 1 parameters only (:math:`m_p, m_p \pm L_{:d,i}`: :math:`(2d+1) q` ``exp``
for the softmax instead of :math:`(2n+1) q`), forms :math:`b_j = A_j m_x`,
:math:`c_{ij} = A_j l_i`, :math:`A_0 = \sum_j w_j(m_p) A_j` (once) and
:math:`G = A_0 L_{d:,d:}` (lower-triangular factor), and then

.. math::

    f(\mathcal X_0)_x = \sum_j w_j(m_p)\, b_j, \quad
    f(\mathcal X_{\pm i})_x = \sum_j w_j(m_p \pm L_{:d,i})\,(b_j \pm c_{ij}) \ (i < d), \quad
    f(\mathcal X_{\pm i}) = f(\mathcal X_0) \pm [0; G_{:,i-d}] \ (i \ge d),

the same sigma points transformed by the same map, distributed (a node whose weight is zero at all
2d + 1 parameters, as most are with multilinear weights, is skipped).  The unscented
transform sums each pair :math:`f(\mathcal X_0) \pm D_i, i \ge d` in closed form (the
weights :math:`W_i, i \ge 1` are equal): with :math:`W' = W_0 + 2 r W_1` and
:math:`d_\bullet = f(\cdot) - \bar m`,

.. math::

    \bar m = W'^m f(\mathcal X_0) + W^m_1 \sum_{i<d} (f(\mathcal X_{+i}) + f(\mathcal X_{-i})), \quad
    P^- = W'^c d_0 d_0^T + W^c_1 \sum_{i<d} (d_{+i} d_{+i}^T + d_{-i} d_{-i}^T)
          + 2 W^c_1 \,\mathrm{blkdiag}(0, G G^T) + \mathrm{blkdiag}(\mathrm{diag}(q_p), Q).

Per step that is :math:`(2d+1) q r^2 + r^3 / 2` multiply-adds for the transition and
:math:`r^3 + (2d+1) n^2` for the covariance, against :math:`q r^2 (r+3)/2 + 2 n q r`
and :math:`(2n+1) n^2` with the :math:`[x; p]` order (whose factor has full p rows,
so that every point has its own p): a second component adds :math:`2 q r^2 + 2 n^2`, about a
third of the d = 1 transition at r = 10.  Only the order of floating-point operations
differs from the JAX reference.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .change import calibration, change_drift, change_inflation, change_scale, reported_var, state_inflation
from .linalg import UpdateWork, chol_into, linear_update, symmetrize_into, update_work
from .weights import weights_of


class JKFWork(NamedTuple):
    """Scratch of :func:`jkf_step` (``n = d + r``, ``q`` local operators, ``d`` components of p)."""

    Pj: np.ndarray  # (n, n): (n + lambda)(P + jitter I)
    L: np.ndarray  # (n, n): its lower Cholesky factor
    wts: np.ndarray  # (2d + 1, q): the weights at m_p, then m_p + L[:d, i], m_p - L[:d, i] for each i < d
    A0T: np.ndarray  # (r, r): A(m_p)^T
    Bm: np.ndarray  # (q, r): b_j = A_j m_x
    Cm: np.ndarray  # (d, q, r): c_ij = A_j l_i
    GT: np.ndarray  # (r, r): G^T, G = A(m_p) L[d:, d:]
    FX: np.ndarray  # (2d + 1, n): f at the points of wts, then their deviations from the predicted mean
    mean: np.ndarray  # (n,): the predicted mean
    pv: np.ndarray  # (4, d): p's predicted mean and variances; the change test's scale, then the reported variances;
    # the calibration of p's variance
    upd: UpdateWork


@njit(cache=True)
def jkf_work(r, m, q, d):
    """A :class:`JKFWork` for state dimension ``r``, ``m`` sensors, ``q`` local operators, ``d`` components."""
    n = r + d
    return JKFWork(Pj=np.empty((n, n)), L=np.empty((n, n)), wts=np.empty((2 * d + 1, q)), A0T=np.empty((r, r)),
                   Bm=np.empty((q, r)), Cm=np.empty((d, q, r)), GT=np.empty((r, r)), FX=np.empty((2 * d + 1, n)),
                   mean=np.empty(n), pv=np.empty((4, d)), upd=update_work(m, n, n))


@njit(cache=True, _nrt=False)
def _inactive(wts, j, npt):
    """Whether node ``j`` has weight zero at every sigma point's parameter (multilinear weights: all but
    the corners of the cells around them; its terms are then exactly zero and skipped)."""
    for s in range(npt):
        if wts[s, j] != 0.0:
            return False
    return True


@njit(cache=True, _nrt=False)
def jkf_step(mdl, wa, sig, c, y, wk, inn):
    """Joint UKF step in place on ``c = JKFCarry(mean (d + r,), cov, drift (d,))`` (see the module docstring).

    ``mdl``: one trajectory's :class:`~dualest.estimators.numba.structs.AdaptiveModel` (``opsT[j] = ops[j].T``,
    contiguous, so that every inner loop is an axpy along a row; d is ``len(mdl.lo)``); ``wa``: its
    :class:`~dualest.estimators.numba.weights.WeightArgs`; ``sig``: the
    :class:`~dualest.estimators.numba.structs.SigmaArgs` of dimension ``d + r`` (``W_i = W_1`` for every
    ``i >= 1``, used as such); ``wk``: a :class:`JKFWork`; ``inn (m,)`` receives the innovation
    ``y - H x_pred``.  Returns ``(nis, n_reported)``.

    One code for every d, compiled once per class of d (:data:`JKF_STEPS`, chosen in Python by the run
    kernels' callers, so that a first use compiles one class only): this one for any d (a run-time d),
    :func:`jkf_step1` and :func:`jkf_step2` for d = 1 and d = 2 as constants (the loops over the components
    unrolled: at d = 2, r = 10 a run-time d costs a fifth more per step, measured).
    """
    return _jkf_step(mdl, wa, sig, c, y, wk, inn, mdl.lo.shape[0])


@njit(cache=True, _nrt=False)
def jkf_step1(mdl, wa, sig, c, y, wk, inn):
    """:func:`jkf_step` for d = 1 (a scalar parameter), d a constant."""
    return _jkf_step(mdl, wa, sig, c, y, wk, inn, 1)


@njit(cache=True, _nrt=False)
def jkf_step2(mdl, wa, sig, c, y, wk, inn):
    """:func:`jkf_step` for d = 2, d a constant."""
    return _jkf_step(mdl, wa, sig, c, y, wk, inn, 2)


@njit(cache=True, _nrt=False, inline="always")
def _jkf_step(mdl, wa, sig, c, y, wk, inn, d):
    """:func:`jkf_step` for a parameter of ``d`` components."""
    ops, opsT, centers, lo, hi, Q, qp = mdl.ops, mdl.opsT, mdl.centers, mdl.lo, mdl.hi, mdl.Q, mdl.q_p
    wkind, eps, power = wa.kind, wa.eps, wa.power
    simp, tinv = mdl.simplices, mdl.tinv
    c_sig, Wm, Wc, jitter = sig.c, sig.Wm, sig.Wc, sig.jitter
    mean, P = c.mean, c.cov
    Pj, L, wts, A0T, Bm, Cm, GT, FX, mp_ = wk.Pj, wk.L, wk.wts, wk.A0T, wk.Bm, wk.Cm, wk.GT, wk.FX, wk.mean
    n = mean.shape[0]
    r = n - d
    q = ops.shape[0]
    npt = 2 * d + 1
    # the weights at m_p (all but 2d sigma points); each component's standard deviation (its row and column of
    # P) inflated when its corrections run one way
    for a in range(d):
        FX[0, a] = mean[a]
    weights_of(FX[0], centers, lo, hi, wkind, eps, power, wts[0], d, simp, tinv)
    amax = 1.0
    for i in range(d):
        wk.pv[2, i] = change_scale(mdl, i, wts[0]) if mdl.p_changes > 0.0 else 1.0
        wk.pv[3, i] = calibration(mdl, i, wts[0]) if mdl.p_changes > 0.0 else 1.0
        alpha = change_inflation(mdl, i, c.drift[i], P[i, i], wk.pv[2, i])
        if alpha > 1.0:
            amax = max(amax, alpha)
            g = np.sqrt(alpha)
            P[i, i] = P[i, i] * g * g
            for j in range(n):
                if j != i:
                    P[i, j] *= g
                    P[j, i] *= g
    # and the state's variance by state_inflation (its standard deviation by the square root of that)
    if amax > 1.0:
        g = np.sqrt(state_inflation(amax))
        for a in range(d, n):
            for j in range(n):
                P[a, j] *= g
                P[j, a] *= g
    # Square root: L L^T = (n + lambda)(P + jitter I), lower; L[:d, d:] = 0.
    for i in range(n):
        for j in range(n):
            Pj[i, j] = c_sig * (P[i, j] + (jitter if i == j else 0.0))
    chol_into(Pj, L, n)
    # The 2d + 1 parameter values of the sigma points: m_p (all but 2d points, above), m_p +- L[:d, i]
    for i in range(d):
        for a in range(d):
            FX[1 + 2 * i, a] = mean[a] + L[a, i]
            FX[2 + 2 * i, a] = mean[a] - L[a, i]
    for s in range(1, npt):
        weights_of(FX[s], centers, lo, hi, wkind, eps, power, wts[s], d, simp, tinv)
    # b_j = A_j m_x, c_ij = A_j l_i (l_i = L[d:, i]); A0T = A(m_p)^T = sum_j w_j(m_p) A_j^T
    for a in range(r):
        for b in range(r):
            A0T[a, b] = 0.0
    for j in range(q):
        if _inactive(wts, j, npt):
            continue
        for a in range(r):
            Bm[j, a] = 0.0
        for i in range(d):
            for a in range(r):
                Cm[i, j, a] = 0.0
        w0 = wts[0, j]
        for k in range(r):
            mk = mean[d + k]
            for a in range(r):
                o = opsT[j, k, a]
                Bm[j, a] += mk * o
                A0T[k, a] += w0 * o
            for i in range(d):
                lk = L[d + k, i]
                for a in range(r):
                    Cm[i, j, a] += lk * opsT[j, k, a]
    # GT[i] = A(m_p) L[d:, d + i]: the x part of f(m +- L_{d+i}) - f(m) (L[d:, d:] lower triangular)
    for i in range(r):
        for a in range(r):
            GT[i, a] = 0.0
        for k in range(i, r):
            lk = L[d + k, d + i]
            for a in range(r):
                GT[i, a] += lk * A0T[k, a]
    # FX's x part: f(m), f(m +- L_i) (i < d); f(m +- L_{d+i}) = f(m) +- [0; GT[i]]
    for s in range(npt):
        for a in range(r):
            FX[s, d + a] = 0.0
    for j in range(q):
        if _inactive(wts, j, npt):
            continue
        w0 = wts[0, j]
        for a in range(r):
            FX[0, d + a] += w0 * Bm[j, a]
        for i in range(d):
            wp = wts[1 + 2 * i, j]
            wm = wts[2 + 2 * i, j]
            for a in range(r):
                bj = Bm[j, a]
                cj = Cm[i, j, a]
                FX[1 + 2 * i, d + a] += wp * (bj + cj)
                FX[2 + 2 * i, d + a] += wm * (bj - cj)
    # Unscented transform.  The pairs f(m) +- D_i (i >= d) sum to 2 f(m) and add 2 W D_i D_i^T.
    wm0 = Wm[0] + 2 * r * Wm[1]
    wc0 = Wc[0] + 2 * r * Wc[1]
    wm1 = Wm[1]
    wc1 = Wc[1]
    for a in range(n):
        acc = FX[1, a] + FX[2, a]
        for s in range(3, npt):
            acc += FX[s, a]
        mp_[a] = wm0 * FX[0, a] + wm1 * acc
    for s in range(npt):
        for a in range(n):
            FX[s, a] -= mp_[a]
    # (full loops, symmetrised after: triangular ones do not vectorise)
    for a in range(n):
        g0 = wc0 * FX[0, a]
        for b in range(n):
            P[a, b] = g0 * FX[0, b]
        for s in range(1, npt):
            gs = wc1 * FX[s, a]
            for b in range(n):
                P[a, b] += gs * FX[s, b]
    for i in range(r):
        for a in range(r):
            g = 2.0 * wc1 * GT[i, a]
            for b in range(r):
                P[d + a, d + b] += g * GT[i, b]
    symmetrize_into(P, n)
    # + blkdiag(diag(q_p), Q) (Q symmetrised)
    for i in range(d):
        P[i, i] += qp[i]
    for a in range(r):
        for b in range(r):
            P[d + a, d + b] += 0.5 * (Q[a, b] + Q[b, a])
    for a in range(n):
        mean[a] = mp_[a]
    for i in range(d):
        wk.pv[0, i] = mean[i]
        wk.pv[1, i] = P[i, i]
    nis, k = linear_update(mean, P, d, mdl.H, mdl.R, y, wk.upd, inn)
    for i in range(d):
        # clip rule on the posterior mean of p
        if mean[i] < lo[i]:
            mean[i] = lo[i]
        if mean[i] > hi[i]:
            mean[i] = hi[i]
        if k > 0:  # the running mean of p's normalised corrections (of the clipped posterior)
            c.drift[i] = change_drift(mdl, c.drift[i], wk.pv[0, i], wk.pv[1, i], mean[i], P[i, i])
        wk.pv[2, i] = reported_var(mdl, i, c.drift[i], P[i, i], wk.pv[2, i], wk.pv[3, i])
    return nis, k
