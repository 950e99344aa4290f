"""The NamedTuples the compiled kernels take: models, sigma points, flags, filter carries, outputs.

numba compiles a NamedTuple argument to a struct of its fields, so grouping the
kernels' arguments costs nothing at run time and makes every access a named one.
The model tuples are used in two forms: with a leading batch axis of 1 (shared) or
B (one entry per trajectory) on every leaf, as built by :func:`dualest.estimators.numba.prepare`
and taken by the run kernels, and without it (one trajectory, its scalars floats), as
selected by :func:`kf_model_at` / :func:`adaptive_model_at` and taken by the steps.
Every array is float64 and C-contiguous (one compiled signature per kernel).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class KFModel(NamedTuple):
    """Linear model of the KFs: ``x_k = A x_{k-1} + w``, ``w ~ N(0, Q)``, ``y = H x + v``, ``v ~ N(0, R)``."""

    A: np.ndarray  # (r, r)
    AT: np.ndarray  # (r, r): A transposed, contiguous (the prediction's inner loops run along its rows)
    Q: np.ndarray  # (r, r)
    H: np.ndarray  # (m, r)
    R: np.ndarray  # (m, m)


class ChangeArgs(NamedTuple):
    """Constants of the inflation of p's variance when p changes (:data:`dualest.estimators.spec.CHANGE_WINDOW`):
    ``lam = 1 / CHANGE_WINDOW``, the weight of a step in the running mean of p's normalised corrections, and
    ``limit = CHANGE_THRESHOLD sqrt(lam / (2 - lam))``, the mean above which the variance is inflated, and
    ``max_var = CHANGE_MAX_STD^2``, the largest inflated variance over the prior's (runtime values, so that
    numba's disk cache never holds stale ones)."""

    lam: float
    limit: float
    max_var: float


class AdaptiveModel(NamedTuple):
    """Polytopic model of the jKF and mKF: ``A(p) = sum_j w_j(clip p) ops[j]``, random walk ``q_p`` of p,
    and whether p may change (``p_changes`` 1.0: p's variance is inflated, up to ``p_var0``, when its
    corrections run one way; see :mod:`dualest.estimators.numba.change`)."""

    ops: np.ndarray  # (q, r, r) local operators
    opsT: np.ndarray  # (q, r, r): each one transposed, contiguous
    centers: np.ndarray  # (q,) strictly increasing training parameters
    Q: np.ndarray  # (r, r)
    q_p: np.ndarray | float  # (batch,) or, for one trajectory, a float
    H: np.ndarray  # (m, r)
    R: np.ndarray  # (m, m)
    p_var0: np.ndarray | float  # (batch,) or a float: p's prior variance, the cap of the inflation
    p_changes: np.ndarray | float  # (batch,) or a float: 1.0 p may change, 0.0 constant
    change: ChangeArgs  # shared by all trajectories


class SigmaArgs(NamedTuple):
    """Van der Merwe points for dimension ``n``: ``c = n + lambda``, weights ``Wm, Wc`` (2n + 1 each),
    diagonal ``jitter``."""

    c: float
    Wm: np.ndarray
    Wc: np.ndarray
    jitter: float


class MKFFlags(NamedTuple):
    """Runtime options of the mKF: the parameter filter's observation noise is the state filter's predicted
    innovation covariance (``innovation_noise``, else R), and the recurrent sensitivity (``recurrent``)."""

    innovation_noise: bool
    recurrent: bool


class MMKFArgs(NamedTuple):
    """Constants of the MMKF: ``log_floor = log(MMKF_PROB_FLOOR / q)``, the floor of the model log-probabilities
    (:data:`dualest.estimators.spec.MMKF_PROB_FLOOR`; a runtime argument, so that numba's disk cache never holds
    a stale value)."""

    log_floor: float


class Carry(NamedTuple):
    """State of a KF over x: ``mean (batch, r)``, ``cov (batch, r, r)``; in a step kernel, one trajectory's rows."""

    mean: np.ndarray
    cov: np.ndarray


class JKFCarry(NamedTuple):
    """State of the jKF: ``mean (batch, n)``, ``cov (batch, n, n)`` over ``[p; x]`` (``n = r + 1``, the
    parameter first) and ``drift (batch, 1)``, the running mean of p's normalised corrections (as
    :class:`dualest.estimators.JointCarry`).  In a step kernel, one trajectory's rows (``drift (1,)``,
    written in place)."""

    mean: np.ndarray
    cov: np.ndarray
    drift: np.ndarray


class MKFCarry(NamedTuple):
    """State of the mKF: the state filter ``mean (batch, r)``, ``cov (batch, r, r)``, the parameter
    filter ``param (batch, 3) = [p, var p, drift]`` (drift: the running mean of p's normalised corrections,
    as :class:`dualest.estimators.DualCarry`) and ``sensitivity (batch, r) = d x_hat / d p`` (zero unless
    the sensitivity is "recurrent").  In a step kernel, one trajectory's rows."""

    mean: np.ndarray
    cov: np.ndarray
    param: np.ndarray
    sensitivity: np.ndarray


class MMKFCarry(NamedTuple):
    """State of the MMKF: each local model's KF ``means (batch, q, r)``, ``covs (batch, q, r, r)`` and the
    models' normalised log-probabilities ``logp (batch, q)``.  In a step kernel, one trajectory's rows."""

    means: np.ndarray
    covs: np.ndarray
    logp: np.ndarray


class Outputs(NamedTuple):
    """Per-step estimates written by the run kernels, each with leading axes ``(batch, time)``
    (the fields of :class:`dualest.estimators.Estimate`)."""

    x: np.ndarray  # (B, T, r)
    x_var: np.ndarray  # (B, T, r)
    p: np.ndarray  # (B, T)
    p_var: np.ndarray  # (B, T)
    nis: np.ndarray  # (B, T)
    n_reported: np.ndarray  # (B, T) int64
    innovation: np.ndarray  # (B, T, m)


class StepOut(NamedTuple):
    """The array outputs of one step called from Python (the scalars are returned)."""

    x: np.ndarray  # (r,)
    x_var: np.ndarray  # (r,)
    innovation: np.ndarray  # (m,)


@njit(cache=True)
def bi(arr, b):
    """Index of trajectory ``b`` along a leading batch axis of size 1 (shared) or B."""
    return np.int64(b) if arr.shape[0] > 1 else np.int64(0)


@njit(cache=True)
def kf_model_at(mdl, b):
    """Trajectory ``b``'s :class:`KFModel` of a batched one."""
    return KFModel(mdl.A[bi(mdl.A, b)], mdl.AT[bi(mdl.AT, b)], mdl.Q[bi(mdl.Q, b)], mdl.H[bi(mdl.H, b)],
                   mdl.R[bi(mdl.R, b)])


@njit(cache=True)
def adaptive_model_at(mdl, b):
    """Trajectory ``b``'s :class:`AdaptiveModel` of a batched one (``q_p``, ``p_var0``, ``p_changes`` floats)."""
    return AdaptiveModel(mdl.ops[bi(mdl.ops, b)], mdl.opsT[bi(mdl.opsT, b)], mdl.centers[bi(mdl.centers, b)],
                         mdl.Q[bi(mdl.Q, b)], mdl.q_p[bi(mdl.q_p, b)], mdl.H[bi(mdl.H, b)], mdl.R[bi(mdl.R, b)],
                         mdl.p_var0[bi(mdl.p_var0, b)], mdl.p_changes[bi(mdl.p_changes, b)], mdl.change)
