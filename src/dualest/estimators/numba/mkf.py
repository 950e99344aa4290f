r"""One step of the modular (dual) filter apROM-mKF: a parameter UKF, then a KF at ``p_hat``.

The parameter has d components (a scalar one is d = 1).  The step scales each component's standard
deviation in p's covariance by :math:`\sqrt{\alpha_j}` (the factor of :mod:`.change`, 1 unless p may
change and that component's corrections run one way: the correlations are kept), the state's covariance by
:math:`\sqrt{\max_j \alpha_j}` (:func:`.change.state_inflation`), and adds the random
walk :math:`\mathrm{diag}(q_p)`, updates p with the d-dimensional UKF on the reported sensors, moves the
running means of p's normalised corrections (when a sensor reported), clips p to the box of the
training ranges, then runs the state KF with :math:`A(\hat p_k)`.

Modular filter (apROM-mKF)
--------------------------
As :func:`dualest.estimators.mkf_step`: parameter UKF (2d + 1 sigma points
:math:`\mathcal P_i`, random walk, observation :math:`H A(p) \hat x_{k-1}` evaluated as
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1})`, noise R or the state filter's
predicted innovation covariance), clip, then the KF with :math:`A(\hat p_k)`.

``sensitivity="recurrent"`` (the runtime flag ``MKFFlags.recurrent`` of :func:`mkf_step`;
without it the paper's arithmetic is unchanged): the carry holds also
:math:`S_{k-1} = \partial \hat x_{k-1} / \partial p` (``(r, d)``), the parameter filter observes
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1} + H A_j S_{k-1} (p - \hat p_{k-1}))`,
then with :math:`G = \partial_p (A(p) \hat x_{k-1})` at :math:`\hat p_k` (``(r, d)``, column
l :math:`\sum_j \partial_l w_j A_j \hat x_{k-1}`, the derivative ``jax.jacfwd`` takes of the clipped
weights, see :func:`dualest.estimators.numba.weights.dweights_at`) the KF uses
:math:`Q + G P_p G^T` (:math:`P_p` p's posterior covariance), and
:math:`S_k = (I - K H)(A(\hat p_k) S_{k-1} + G)` with the update's gain on the
reported rows, as :func:`dualest.estimators.mkf_step`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .change import calibration, change_drift, change_inflation, change_scale, reported_var, state_inflation
from .kf import KFWork, kf_step
from .linalg import chol_into, mix_into, reported_into, symmetrize_into, update_work
from .structs import Carry, KFModel
from .weights import dweights_at, weights_of


class RecurrentWork(NamedTuple):
    """Scratch of the recurrent sensitivity in :func:`mkf_step`."""

    Bx: np.ndarray  # (q, r): A_j x_prev
    Gs: np.ndarray  # (d, q, m): H A_j S_prev[:, l]
    dw: np.ndarray  # (q, d): d w_j / d p_l at p_hat
    g: np.ndarray  # (d, r): G^T, G = d (A(p) x_prev) / d p at p_hat
    d: np.ndarray  # (d, r): (A(p_hat) S_prev + G)^T
    M: np.ndarray  # (r, d): G P_p
    Qe: np.ndarray  # (r, r): Q + G P_p G^T


class MKFWork(NamedTuple):
    """Scratch of :func:`mkf_step`; ``kf`` (with ``AP`` of ``max(r, m)`` rows and ``HP`` of
    ``max(r, 2d + 1)`` columns) serves the parameter filter too."""

    A: np.ndarray  # (r, r): A(p), then A(p_hat)
    AT: np.ndarray  # (r, r): A(p_hat)^T
    wv: np.ndarray  # (q,): weights
    Gz: np.ndarray  # (q, m): H A_j x_prev
    Z: np.ndarray  # (2d + 1, m): the observations of the sigma points of p
    Rp: np.ndarray  # (m, m): the parameter filter's observation noise
    HA: np.ndarray  # (m, r): H A(p_pred)
    HAP: np.ndarray  # (m, r): H A(p_pred) P
    Pp: np.ndarray  # (d, d): p's predicted covariance, then (n + lambda)(Pp + jitter I)
    Lp: np.ndarray  # (d, d): its lower Cholesky factor
    Pn: np.ndarray  # (d, d): p's posterior covariance
    PT: np.ndarray  # (2d + 1, d): the sigma points of p
    DX: np.ndarray  # (2d + 1, d): their deviations from the mean
    pm: np.ndarray  # (d,): p's mean, then its posterior
    res: np.ndarray  # (d,): a residual dX_i - K dZ_i
    rv: np.ndarray  # (d,): the change test's scale, then the reported variances of p
    cv: np.ndarray  # (d,): the calibration of p's variance at the prior mean
    kf: KFWork
    rec: RecurrentWork


@njit(cache=True)
def mkf_work(r, m, q, d):
    """An :class:`MKFWork` for state dimension ``r``, ``m`` sensors, ``q`` local operators, ``d`` components."""
    npt = 2 * d + 1
    kfw = KFWork(mean=np.empty(r), AP=np.empty((max(r, m), r)), upd=update_work(m, r, max(r, npt)))
    rec = RecurrentWork(Bx=np.empty((q, r)), Gs=np.empty((d, q, m)), dw=np.empty((q, d)), g=np.empty((d, r)),
                        d=np.empty((d, r)), M=np.empty((r, d)), Qe=np.empty((r, r)))
    return MKFWork(A=np.empty((r, r)), AT=np.empty((r, r)), wv=np.empty(q), Gz=np.empty((q, m)),
                   Z=np.empty((npt, m)), Rp=np.empty((m, m)), HA=np.empty((m, r)), HAP=np.empty((m, r)),
                   Pp=np.empty((d, d)), Lp=np.empty((d, d)), Pn=np.empty((d, d)), PT=np.empty((npt, d)),
                   DX=np.empty((npt, d)), pm=np.empty(d), res=np.empty(d), rv=np.empty(d), cv=np.empty(d), kf=kfw,
                   rec=rec)


@njit(cache=True, _nrt=False)
def mkf_step(mdl, wa, sig, fl, st, y, wk, inn):
    """Modular (dual) step in place on ``st = MKFCarry(mean, cov, param = [p (d), cov p (d x d), drift (d)],
    sensitivity (r d))`` of one trajectory; returns ``(nis, n_reported)`` of the state update, whose
    innovation goes to ``inn (m,)``.

    ``mdl``: one trajectory's :class:`~dualest.estimators.numba.structs.AdaptiveModel` (d is ``len(mdl.lo)``);
    ``wa``: its :class:`~dualest.estimators.numba.weights.WeightArgs`; ``sig``: the
    :class:`~dualest.estimators.numba.structs.SigmaArgs` of dimension d; ``fl``: the
    :class:`~dualest.estimators.numba.structs.MKFFlags`; ``wk``: an :class:`MKFWork`.
    ``fl.recurrent`` False: the paper's mKF (``st.sensitivity`` and ``wk.rec`` untouched and unused).
    ``fl.recurrent`` True: the recurrent sensitivity of :func:`dualest.estimators.mkf_step`.

    One code for every d, compiled once per class of d (as :func:`dualest.estimators.numba.jkf.jkf_step`):
    this one for any d, :func:`mkf_step1` and :func:`mkf_step2` for d = 1 and d = 2 as constants.
    """
    return _mkf_step(mdl, wa, sig, fl, st, y, wk, inn, mdl.lo.shape[0])


@njit(cache=True, _nrt=False)
def mkf_step1(mdl, wa, sig, fl, st, y, wk, inn):
    """:func:`mkf_step` for d = 1 (a scalar parameter), d a constant."""
    return _mkf_step(mdl, wa, sig, fl, st, y, wk, inn, 1)


@njit(cache=True, _nrt=False)
def mkf_step2(mdl, wa, sig, fl, st, y, wk, inn):
    """:func:`mkf_step` for d = 2, d a constant."""
    return _mkf_step(mdl, wa, sig, fl, st, y, wk, inn, 2)


@njit(cache=True, _nrt=False, inline="always")
def _mkf_step(mdl, wa, sig, fl, st, y, wk, inn, d):
    """:func:`mkf_step` for a parameter of ``d`` components."""
    ops, centers, lo, hi, Q, qp, H, R = mdl.ops, mdl.centers, mdl.lo, mdl.hi, mdl.Q, mdl.q_p, mdl.H, mdl.R
    wkind, eps, power = wa.kind, wa.eps, wa.power
    simp, tinv = mdl.simplices, mdl.tinv
    cs, Wm, Wc, jitter = sig.c, sig.Wm, sig.Wc, sig.jitter
    innov, recur = fl.innovation_noise, fl.recurrent
    x, P, pstate, sens = st.mean, st.cov, st.param, st.sensitivity
    A, AT, wv, Gz, Z, Rp, HA, HAP = wk.A, wk.AT, wk.wv, wk.Gz, wk.Z, wk.Rp, wk.HA, wk.HAP
    Pp, Lp, Pn, PT, DX, pm, res = wk.Pp, wk.Lp, wk.Pn, wk.PT, wk.DX, wk.pm, wk.res
    tmp_m, AP = wk.kf.mean, wk.kf.AP
    idx, HP, S, Ls, Kt, v = wk.kf.upd.idx, wk.kf.upd.HP, wk.kf.upd.S, wk.kf.upd.Ls, wk.kf.upd.Kt, wk.kf.upd.v
    Bx, Gs, dw, GT, DT, M, Qe = wk.rec.Bx, wk.rec.Gs, wk.rec.dw, wk.rec.g, wk.rec.d, wk.rec.M, wk.rec.Qe
    r = x.shape[0]
    m = H.shape[0]
    q = ops.shape[0]
    npt = 2 * d + 1
    dd = d + d * d  # offset of the drifts in pstate
    for i in range(d):
        pm[i] = pstate[i]
    # random walk (each component's standard deviation scaled first when its corrections run one way); wv: the
    # weights at the prior mean pm
    weights_of(pm, centers, lo, hi, wkind, eps, power, wv, d, simp, tinv)
    amax = 1.0
    for i in range(d):
        wk.rv[i] = change_scale(mdl, i, wv) if mdl.p_changes > 0.0 else 1.0
        wk.cv[i] = calibration(mdl, i, wv) if mdl.p_changes > 0.0 else 1.0
        Pn[0, i] = change_inflation(mdl, i, pstate[dd + i], pstate[d + i * d + i], wk.rv[i])  # the factors, for now
        amax = max(amax, Pn[0, i])
    if amax > 1.0:  # the state's covariance by state_inflation
        f = state_inflation(amax)
        for a in range(r):
            for b in range(r):
                P[a, b] *= f
    for i in range(d):
        for j in range(d):
            cij = pstate[d + i * d + j]
            if i == j:
                Pp[i, i] = Pn[0, i] * cij + qp[i]
            else:
                Pp[i, j] = cij * np.sqrt(Pn[0, i]) * np.sqrt(Pn[0, j]) if mdl.p_changes > 0.0 else cij
    # Observation noise of the parameter filter
    if innov:
        mix_into(wv, ops, A)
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
        # Bx_j = A_j x_prev (r,), Gs_lj = H A_j S_prev[:, l] (m,):
        # h(p) = sum_j w_j(p) (G_j + sum_l (p_l - p_prev_l) Gs_lj)
        for j in range(q):
            for a in range(r):
                acc = 0.0
                for c in range(r):
                    acc += ops[j, a, c] * x[c]
                Bx[j, a] = acc
            for l in range(d):
                for a in range(r):
                    acc2 = 0.0
                    for c in range(r):
                        acc2 += ops[j, a, c] * sens[c * d + l]
                    tmp_m[a] = acc2
                for s in range(m):
                    acc = 0.0
                    for a in range(r):
                        acc += H[s, a] * tmp_m[a]
                    Gs[l, j, s] = acc
    # 2d + 1 sigma points of p (L L^T = (d + lambda)(Pp + jitter I)) and their observations
    # Z_i = sum_j w_j(P_i) (G_j + sum_l dX_il Gs_lj)
    for i in range(d):
        for j in range(d):
            Lp[i, j] = cs * (Pp[i, j] + (jitter if i == j else 0.0))
    for i in range(d):
        for j in range(d):
            Pn[i, j] = Lp[i, j]
    chol_into(Pn, Lp, d)
    k = reported_into(y, idx)
    for a in range(d):
        PT[0, a] = pm[a]
    for i in range(d):
        for a in range(d):
            PT[1 + i, a] = pm[a] + Lp[a, i]
            PT[1 + d + i, a] = pm[a] - Lp[a, i]
    for i in range(npt):
        for a in range(d):
            DX[i, a] = PT[i, a] - pm[a]
    for i in range(npt):
        weights_of(PT[i], centers, lo, hi, wkind, eps, power, wv, d, simp, tinv)
        if recur:
            for s in range(m):
                acc = 0.0
                for j in range(q):
                    inner = Gz[j, s]
                    for l in range(d):
                        inner += DX[i, l] * Gs[l, j, s]
                    acc += wv[j] * inner
                Z[i, s] = acc
        else:
            for s in range(m):
                acc = 0.0
                for j in range(q):
                    acc += wv[j] * Gz[j, s]
                Z[i, s] = acc
    for i in range(d):  # the posterior: the prediction unless a sensor reported
        for j in range(d):
            Pn[i, j] = Pp[i, j]
    if k > 0:
        # y_hat, dZ (reported rows), S = sum Wc dZ dZ^T + R_p, Pxz = sum Wc dX dZ
        for a in range(k):
            s = idx[a]
            yh = Wm[0] * Z[0, s]
            for i in range(1, npt):
                yh += Wm[i] * Z[i, s]
            v[a] = y[s] - yh
            for i in range(npt):
                HP[a, i] = Z[i, s] - yh  # dZ^T (k, 2d + 1)
        for a in range(k):
            for b in range(k):
                acc = 0.0
                for i in range(npt):
                    acc += Wc[i] * HP[a, i] * HP[b, i]
                S[a, b] = acc + Rp[idx[a], idx[b]]
        symmetrize_into(S, k)
        chol_into(S, Ls, k)
        # Pxz^T (k, d) = sum_i Wc_i dZ_i dX_i^T (dX_0 = 0) ; Kt = S^{-1} Pxz^T, column by column
        for a in range(k):
            for l in range(d):
                acc = 0.0
                for i in range(1, npt):
                    acc += Wc[i] * DX[i, l] * HP[a, i]
                Kt[a, l] = acc
        for l in range(d):
            for a in range(k):
                acc = Kt[a, l]
                for c in range(a):
                    acc -= Ls[a, c] * Kt[c, l]
                Kt[a, l] = acc / Ls[a, a]
            for a in range(k - 1, -1, -1):
                acc = Kt[a, l]
                for c in range(a + 1, k):
                    acc -= Ls[c, a] * Kt[c, l]
                Kt[a, l] = acc / Ls[a, a]
        # P+ = sum_i Wc_i (dX_i - K dZ_i)(dX_i - K dZ_i)^T + K R_p K^T, symmetrised
        for i in range(d):
            for j in range(d):
                Pn[i, j] = 0.0
        for i in range(npt):
            for l in range(d):
                kd = 0.0
                for a in range(k):
                    kd += Kt[a, l] * HP[a, i]
                res[l] = DX[i, l] - kd
            for l in range(d):
                for l2 in range(d):
                    Pn[l, l2] += Wc[i] * res[l] * res[l2]
        for l in range(d):
            for l2 in range(d):
                krk = 0.0
                for a in range(k):
                    for b in range(k):
                        krk += Kt[a, l] * Rp[idx[a], idx[b]] * Kt[b, l2]
                Pn[l, l2] += krk
        symmetrize_into(Pn, d)
        for l in range(d):
            acc = 0.0
            for a in range(k):
                acc += Kt[a, l] * v[a]
            p_post = min(max(pm[l] + acc, lo[l]), hi[l])  # clip rule on the posterior mean of p
            # the running mean of p's normalised corrections (of the clipped posterior)
            pstate[dd + l] = change_drift(mdl, pstate[dd + l], pm[l], Pp[l, l], p_post, Pn[l, l])
            pm[l] = p_post
    for l in range(d):
        if pm[l] < lo[l]:
            pm[l] = lo[l]
        if pm[l] > hi[l]:
            pm[l] = hi[l]
        pstate[l] = pm[l]
        for l2 in range(d):
            pstate[d + l * d + l2] = Pn[l, l2]
        wk.rv[l] = reported_var(mdl, l, pstate[dd + l], Pn[l, l], wk.rv[l], wk.cv[l])
    # State filter with A(p_post)
    weights_of(pm, centers, lo, hi, wkind, eps, power, wv, d, simp, tinv)
    mix_into(wv, ops, A)
    for a in range(r):
        for b in range(r):
            AT[a, b] = A[b, a]
    if not recur:
        return kf_step(KFModel(A, AT, Q, H, R), Carry(x, P), y, wk.kf, inn)
    # G = d (A(p) x_prev) / dp at p_hat, Q_eff = Q + G P_p G^T, D = A(p_hat) S_prev + G (before x is overwritten)
    dweights_at(pm, centers, lo, hi, wkind, eps, power, fl.vector, wv, dw, simp, tinv)
    for l in range(d):
        for a in range(r):
            GT[l, a] = 0.0
        for j in range(q):
            dj = dw[j, l]
            for a in range(r):
                GT[l, a] += dj * Bx[j, a]
        for a in range(r):
            acc = 0.0
            for c in range(r):
                acc += A[a, c] * sens[c * d + l]
            DT[l, a] = acc + GT[l, a]
    for a in range(r):
        for l in range(d):
            acc = 0.0
            for l2 in range(d):
                acc += GT[l2, a] * Pn[l2, l]
            M[a, l] = acc
    for a in range(r):
        for b in range(r):
            acc = 0.0
            for l in range(d):
                acc += M[a, l] * GT[l, b]
            Qe[a, b] = Q[a, b] + acc
    nis, k = kf_step(KFModel(A, AT, Qe, H, R), Carry(x, P), y, wk.kf, inn)
    # S = (I - K H) D on the reported rows (K^T in Kt[:k], their indices in idx[:k])
    for l in range(d):
        for b in range(r):
            sens[b * d + l] = DT[l, b]
        for a in range(k):
            ha = idx[a]
            acc = 0.0
            for c in range(r):
                acc += H[ha, c] * DT[l, c]
            for b in range(r):
                sens[b * d + l] -= acc * Kt[a, b]
    return nis, k
