r"""One step of the modular (dual) filter apROM-mKF: a scalar parameter UKF, then a KF at ``p_hat``.

The step multiplies p's variance by the factor of :mod:`.change` (1 unless p may change and its
corrections run one way) and adds its random walk, updates p with the scalar UKF on the reported
sensors, moves the running mean of p's normalised corrections (when a sensor reported), clips p,
then runs the state KF with :math:`A(\hat p_k)`.

Modular filter (apROM-mKF)
--------------------------
As :func:`dualest.estimators.mkf_step`: scalar parameter UKF (3 sigma points,
random walk, observation :math:`H A(p) \hat x_{k-1}` evaluated as
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1})`, noise R or the state filter's
predicted innovation covariance), clip, then the KF with :math:`A(\hat p_k)`.

``sensitivity="recurrent"`` (the runtime flag ``MKFFlags.recurrent`` of :func:`mkf_step`;
without it the paper's arithmetic is unchanged): the carry holds also
:math:`s_{k-1} = \partial \hat x_{k-1} / \partial p`, the parameter filter observes
:math:`\sum_j w_j(p) (H A_j \hat x_{k-1} + (p - \hat p_{k-1}) H A_j s_{k-1})`,
then with :math:`g = A'(\hat p_k) \hat x_{k-1}` (:math:`A' = \sum_j w_j' A_j`, the
derivative ``jax.jacfwd`` takes of the clipped weights, see :func:`dualest.estimators.numba.weights._dweights_into`)
the KF uses :math:`Q + \mathrm{var}(p)\, g g^T`, and
:math:`s_k = (I - K H)(A(\hat p_k) s_{k-1} + g)` with the update's gain on the
reported rows, as :func:`dualest.estimators.mkf_step`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .change import change_drift, change_inflation
from .kf import KFWork, kf_step
from .linalg import chol_into, mix_into, reported_into, symmetrize_into, update_work
from .structs import Carry, KFModel
from .weights import _dweights_into, _weights_into


class RecurrentWork(NamedTuple):
    """Scratch of the recurrent sensitivity in :func:`mkf_step`."""

    Bx: np.ndarray  # (q, r): A_j x_prev
    Gs: np.ndarray  # (q, m): H A_j s_prev
    dw: np.ndarray  # (q,): d w_j / d p at p_hat
    g: np.ndarray  # (r,): A'(p_hat) x_prev
    d: np.ndarray  # (r,): A(p_hat) s_prev + g
    Qe: np.ndarray  # (r, r): Q + var(p) g g^T


class MKFWork(NamedTuple):
    """Scratch of :func:`mkf_step`; ``kf`` (with ``AP`` of ``max(r, m)`` rows and ``HP`` of ``max(r, 3)``
    columns) serves the parameter filter too."""

    A: np.ndarray  # (r, r): A(p), then A(p_hat)
    AT: np.ndarray  # (r, r): A(p_hat)^T
    wv: np.ndarray  # (q,): weights
    Gz: np.ndarray  # (q, m): H A_j x_prev
    Z: np.ndarray  # (3, m): the observations of the three sigma points of p
    Rp: np.ndarray  # (m, m): the parameter filter's observation noise
    HA: np.ndarray  # (m, r): H A(p_pred)
    HAP: np.ndarray  # (m, r): H A(p_pred) P
    kf: KFWork
    rec: RecurrentWork


@njit(cache=True)
def mkf_work(r, m, q):
    """An :class:`MKFWork` for state dimension ``r``, ``m`` sensors and ``q`` local operators."""
    kfw = KFWork(mean=np.empty(r), AP=np.empty((max(r, m), r)), upd=update_work(m, r, max(r, 3)))
    rec = RecurrentWork(Bx=np.empty((q, r)), Gs=np.empty((q, m)), dw=np.empty(q), g=np.empty(r), d=np.empty(r),
                        Qe=np.empty((r, r)))
    return MKFWork(A=np.empty((r, r)), AT=np.empty((r, r)), wv=np.empty(q), Gz=np.empty((q, m)), Z=np.empty((3, m)),
                   Rp=np.empty((m, m)), HA=np.empty((m, r)), HAP=np.empty((m, r)), kf=kfw, rec=rec)


@njit(cache=True, _nrt=False)
def mkf_step(mdl, wa, sig, fl, st, y, wk, inn):
    """Modular (dual) step in place on ``st = MKFCarry(mean, cov, param = [p, var p, drift], sensitivity)``
    of one trajectory; returns ``(nis, n_reported)`` of the state update, whose innovation goes to ``inn (m,)``.

    ``mdl``: one trajectory's :class:`~dualest.estimators.numba.structs.AdaptiveModel`; ``wa``: its
    :class:`~dualest.estimators.numba.weights.WeightArgs`; ``sig``: the
    :class:`~dualest.estimators.numba.structs.SigmaArgs` of dimension 1; ``fl``: the
    :class:`~dualest.estimators.numba.structs.MKFFlags`; ``wk``: an :class:`MKFWork`.
    ``fl.recurrent`` False: the paper's mKF (``st.sensitivity`` and ``wk.rec`` untouched and unused).
    ``fl.recurrent`` True: the recurrent sensitivity of :func:`dualest.estimators.mkf_step`.
    """
    ops, centers, Q, qp, H, R = mdl.ops, mdl.centers, mdl.Q, mdl.q_p, mdl.H, mdl.R
    wkind, eps, power = wa.kind, wa.eps, wa.power
    c1, Wm1, Wc1, jitter = sig.c, sig.Wm, sig.Wc, sig.jitter
    innov, recur = fl.innovation_noise, fl.recurrent
    x, P, pstate, sens = st.mean, st.cov, st.param, st.sensitivity
    A, AT, wv, Gz, Z, Rp, HA, HAP = wk.A, wk.AT, wk.wv, wk.Gz, wk.Z, wk.Rp, wk.HA, wk.HAP
    tmp_m, AP = wk.kf.mean, wk.kf.AP
    idx, HP, S, Ls, Kt, v = wk.kf.upd.idx, wk.kf.upd.HP, wk.kf.upd.S, wk.kf.upd.Ls, wk.kf.upd.Kt, wk.kf.upd.v
    Bx, Gs, dw, gv, dv, Qe = wk.rec.Bx, wk.rec.Gs, wk.rec.dw, wk.rec.g, wk.rec.d, wk.rec.Qe
    r = x.shape[0]
    m = H.shape[0]
    q = ops.shape[0]
    lo = centers[0]
    hi = centers[q - 1]
    pm = pstate[0]
    # random walk (p's variance inflated first when its corrections run one way)
    pv = change_inflation(mdl, pstate[2], pstate[1]) * pstate[1] + qp
    # Observation noise of the parameter filter
    if innov:
        _weights_into(pm, centers, wkind, eps, power, wv)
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
    k = reported_into(y, idx)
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
        symmetrize_into(S, k)
        chol_into(S, Ls, k)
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
        # the running mean of p's normalised corrections (of the unclipped posterior)
        pstate[2] = change_drift(mdl, pstate[2], pm, pv, p_post, pv_post)
    if p_post < lo:
        p_post = lo
    if p_post > hi:
        p_post = hi
    pstate[0] = p_post
    pstate[1] = pv_post
    # State filter with A(p_post)
    _weights_into(p_post, centers, wkind, eps, power, wv)
    mix_into(wv, ops, A)
    for a in range(r):
        for b in range(r):
            AT[a, b] = A[b, a]
    if not recur:
        return kf_step(KFModel(A, AT, Q, H, R), Carry(x, P), y, wk.kf, inn)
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
    nis, k = kf_step(KFModel(A, AT, Qe, H, R), Carry(x, P), y, wk.kf, inn)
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
