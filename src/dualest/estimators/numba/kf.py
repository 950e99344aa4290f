"""One step of the linear Kalman filter (rROM-KF, apROM-KF at a known p, and the mKF's state filter)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .linalg import UpdateWork, linear_update, matmul_into, update_work


class KFWork(NamedTuple):
    """Scratch of :func:`kf_step`."""

    mean: np.ndarray  # (r,): the predicted mean, before it replaces the carry's
    AP: np.ndarray  # (>= r, r): A P (the mKF reuses it with max(r, m) rows)
    upd: UpdateWork


@njit(cache=True)
def kf_work(r, m):
    """A :class:`KFWork` for state dimension ``r`` and ``m`` sensors."""
    return KFWork(mean=np.empty(r), AP=np.empty((r, r)), upd=update_work(m, r, r))


@njit(cache=True, _nrt=False)
def kf_step(mdl, c, y, wk, inn):
    """KF predict with :class:`~dualest.estimators.numba.structs.KFModel` ``mdl`` (``A``, its transpose ``AT``, ``Q``),
    then the exact update, in place on ``c = Carry(mean (r,), cov (r, r))``.

    ``inn (m,)`` receives the innovation; returns ``(nis, n_reported)``.
    """
    A, AT, Q = mdl.A, mdl.AT, mdl.Q
    mean, P = c.mean, c.cov
    tmp_m, AP = wk.mean, wk.AP
    r = mean.shape[0]
    for i in range(r):
        tmp_m[i] = 0.0
    for k in range(r):
        mk = mean[k]
        for i in range(r):
            tmp_m[i] += mk * AT[k, i]
    for i in range(r):
        mean[i] = tmp_m[i]
    # AP = A P ; P = sym(AP A^T + Q)
    matmul_into(A, P, AP, r)
    matmul_into(AP, AT, P, r)
    for i in range(r):
        for j in range(i, r):
            s_ = 0.5 * ((P[i, j] + Q[i, j]) + (P[j, i] + Q[j, i]))
            P[i, j] = s_
            P[j, i] = s_
    return linear_update(mean, P, 0, mdl.H, mdl.R, y, wk.upd, inn)
