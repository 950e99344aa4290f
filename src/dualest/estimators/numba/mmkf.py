r"""One step of the multiple-model KF bank (MMKF): a KF per local model, mixed by Bayesian model probabilities.

Multiple-model KF (MMKF)
------------------------
As :func:`dualest.estimators.mmkf_step`: the q local models :math:`A_i` (the node operators at the
training parameters :math:`c_i`) each run the KF of :func:`dualest.estimators.numba.kf.kf_step`
(same Q, H, R, one workspace used by each in turn).  Right after model i's update the workspace still
holds what its log-likelihood and the mixture need: the reported sensors' indices, the Cholesky factor
of :math:`S_i` (:math:`\log\det S_i = 2 \sum \log L_{aa}`), :math:`H P_i^-` on the reported rows (from
which :math:`S_i = H P_i^- H^T + R` is formed again, the same products as in the update) and the
innovation, written to the row i of a ``(q, m)`` scratch.  Then, with the step's prior probabilities
:math:`\mu_i^-`, :math:`\nu = \sum \mu_i^- \nu_i`, :math:`S = \sum \mu_i^- (S_i + d_i d_i^T)`,
:math:`d_i = \nu - \nu_i`, NIS :math:`|L_S^{-1} \nu|^2`; the log-probabilities get
:math:`L_i = -\tfrac12(\nu_i^T S_i^{-1} \nu_i + \log\det S_i + k \log 2\pi)`, are normalised
(log-sum-exp), floored at ``log_floor`` (:class:`~dualest.estimators.numba.structs.MMKFArgs`) and
normalised again; a step with no sensor leaves them as they are.  p's mean and variances are those of
the nodes under the posterior probabilities, component by component (d of them, a scalar parameter d = 1).  Only the order of floating-point
operations differs from the JAX reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from .kf import KFWork, kf_step, kf_work
from .linalg import chol_into, symmetrize_into
from .structs import Carry, KFModel

LOG_2PI = math.log(2.0 * math.pi)


class MMKFWork(NamedTuple):
    """Scratch of :func:`mmkf_step` (``q`` local models, ``m`` sensors)."""

    kf: KFWork  # one KF step, used by each model in turn
    V: np.ndarray  # (q, m): each model's innovation (0 where missing)
    mu: np.ndarray  # (q,): the step's prior model probabilities, then the posterior ones
    S: np.ndarray  # (m, m): the mixture's innovation covariance on the reported rows
    L: np.ndarray  # (m, m): its lower Cholesky factor
    w: np.ndarray  # (m,): the whitened mixture innovation


@njit(cache=True)
def mmkf_work(r, m, q):
    """An :class:`MMKFWork` for state dimension ``r``, ``m`` sensors and ``q`` local models."""
    return MMKFWork(kf=kf_work(r, m), V=np.empty((q, m)), mu=np.empty(q), S=np.empty((m, m)), L=np.empty((m, m)),
                    w=np.empty(m))


@njit(cache=True, _nrt=False)
def _log_normalise(logp):
    """``logp -= logsumexp(logp)`` in place."""
    q = logp.shape[0]
    mx = logp[0]
    for i in range(1, q):
        if logp[i] > mx:
            mx = logp[i]
    acc = 0.0
    for i in range(q):
        acc += np.exp(logp[i] - mx)
    lse = mx + np.log(acc)
    for i in range(q):
        logp[i] -= lse


@njit(cache=True, _nrt=False)
def mmkf_step(mdl, args, c, y, wk, x, x_var, inn, p, p_var):
    """MMKF step in place on ``c = MMKFCarry(means (q, r), covs (q, r, r), logp (q,))`` of one trajectory.

    ``mdl``: one trajectory's :class:`~dualest.estimators.numba.structs.AdaptiveModel` (its ``ops``, ``opsT``,
    ``centers (q, d)``, ``Q``, ``H``, ``R``; the weights and ``q_p`` are not used); ``args``: the
    :class:`~dualest.estimators.numba.structs.MMKFArgs`; ``wk``: an :class:`MMKFWork`.  Writes the mixture's
    ``x (r,)``, ``x_var (r,)``, innovation ``inn (m,)``, and p's mixture mean ``p (d,)`` and the variance of
    each component ``p_var (d,)``; returns ``(nis, n_reported)``.
    """
    ops, opsT, centers, Q, H, R = mdl.ops, mdl.opsT, mdl.centers, mdl.Q, mdl.H, mdl.R
    means, covs, logp = c.means, c.covs, c.logp
    V, mu, S, L, w = wk.V, wk.mu, wk.S, wk.L, wk.w
    idx, HP, Ls = wk.kf.upd.idx, wk.kf.upd.HP, wk.kf.upd.Ls
    q = ops.shape[0]
    r = means.shape[1]
    m = H.shape[0]
    for i in range(q):
        mu[i] = np.exp(logp[i])
    for a in range(m):
        for b in range(m):
            S[a, b] = 0.0
    k = 0
    for i in range(q):
        nis_i, k = kf_step(KFModel(ops[i], opsT[i], Q, H, R), Carry(means[i], covs[i]), y, wk.kf, V[i])
        if k == 0:
            continue
        # log-likelihood of the innovation: log det S_i from the update's Cholesky factor
        logdet = 0.0
        for a in range(k):
            logdet += np.log(Ls[a, a])
        logp[i] += -0.5 * (nis_i + 2.0 * logdet + k * LOG_2PI)
        # S += mu_i^- S_i, S_i = H_rep P^- H_rep^T + R_rep from the update's H_rep P^-
        wi = mu[i]
        for a in range(k):
            ha = idx[a]
            for b in range(k):
                hb = idx[b]
                acc = 0.0
                for cc in range(r):
                    acc += HP[a, cc] * H[hb, cc]
                S[a, b] += wi * (acc + R[ha, hb])
    nis = 0.0
    if k == 0:  # a pure prediction: the probabilities are unchanged
        for s in range(m):
            inn[s] = 0.0
    else:
        # the mixture's innovation nu = sum mu_i^- nu_i (0 where missing) and S += sum mu_i^- d_i d_i^T
        for s in range(m):
            acc = 0.0
            for i in range(q):
                acc += mu[i] * V[i, s]
            inn[s] = acc
        for i in range(q):
            wi = mu[i]
            for a in range(k):
                da = inn[idx[a]] - V[i, idx[a]]
                g = wi * da
                for b in range(k):
                    S[a, b] += g * (inn[idx[b]] - V[i, idx[b]])
        symmetrize_into(S, k)
        chol_into(S, L, k)
        for a in range(k):
            acc = inn[idx[a]]
            for cc in range(a):
                acc -= L[a, cc] * w[cc]
            w[a] = acc / L[a, a]
            nis += w[a] * w[a]
        # normalise, floor, normalise
        _log_normalise(logp)
        lf = args.log_floor
        for i in range(q):
            if logp[i] < lf:
                logp[i] = lf
        _log_normalise(logp)
    # the mixture of the posteriors
    for i in range(q):
        mu[i] = np.exp(logp[i])
    for j in range(r):
        acc = 0.0
        for i in range(q):
            acc += mu[i] * means[i, j]
        x[j] = acc
    for j in range(r):
        acc = 0.0
        xj = x[j]
        for i in range(q):
            dj = means[i, j] - xj
            acc += mu[i] * (covs[i, j, j] + dj * dj)
        x_var[j] = acc
    for j in range(centers.shape[1]):
        acc = 0.0
        for i in range(q):
            acc += mu[i] * centers[i, j]
        p[j] = acc
        acc = 0.0
        for i in range(q):
            dj = centers[i, j] - p[j]
            acc += mu[i] * dj * dj
        p_var[j] = acc
    return nis, k
