"""The NamedTuples the compiled kernels take: models, sigma points, flags, filter carries, outputs.

numba compiles a NamedTuple argument to a struct of its fields, so grouping the
kernels' arguments costs nothing at run time and makes every access a named one.
The model tuples are used in two forms: with a leading batch axis of 1 (shared) or
B (one entry per trajectory) on every leaf, as built by :func:`dualest.estimators.numba.prepare`
and taken by the run kernels, and without it (one trajectory, its scalars floats), as
selected by :func:`kf_model_at` / :func:`adaptive_model_at` and taken by the steps.
Every array is float64 (but the int64 ``simplices``) and C-contiguous (one compiled signature per kernel).  The parameter has d
components throughout (a scalar parameter is laid out as d = 1: ``centers (q, 1)``, ``q_p (1,)``, ...), so
that one signature serves both.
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
    ``lam = 1 / CHANGE_WINDOW``, the weight of a step in the running mean of p's normalised corrections,
    ``limit = CHANGE_THRESHOLD sigma``, the mean above which the variance is inflated, ``max_var =
    CHANGE_MAX_STD^2``, the largest inflated variance over the prior's, and ``sigma = sqrt(lam / (2 - lam))``, the
    running mean's spread on a constant p (the reported variance, :func:`.change.reported_var`); runtime values,
    so that numba's disk cache never holds stale ones."""

    lam: float
    limit: float
    max_var: float
    sigma: float


class AdaptiveModel(NamedTuple):
    """Polytopic model of the jKF and mKF: ``A(p) = sum_j w_j(clip p) ops[j]`` (p of d components clipped to
    the box ``[lo, hi]`` of the nodes' ranges), random walk ``q_p`` of p's components, and whether p may
    change (``p_changes`` 1.0: each component's variance is inflated, up to its ``p_var0``, when its
    corrections run one way; see :mod:`dualest.estimators.numba.change`)."""

    ops: np.ndarray  # (q, r, r) local operators
    opsT: np.ndarray  # (q, r, r): each one transposed, contiguous
    centers: np.ndarray  # (q, d) the nodes (d = 1: strictly increasing training parameters)
    lo: np.ndarray  # (d,) the smallest node value of each component
    hi: np.ndarray  # (d,) the largest
    Q: np.ndarray  # (r, r)
    q_p: np.ndarray  # (batch, d) or, for one trajectory, (d,)
    H: np.ndarray  # (m, r)
    R: np.ndarray  # (m, m)
    p_var0: np.ndarray  # (batch, d) or (d,): p's prior variances, the caps of the inflation
    p_changes: np.ndarray | float  # (batch,) or a float: 1.0 p may change, 0.0 constant
    scale: np.ndarray  # (q, d) the change test's scale at each node (AdaptiveParams.change_scale), shared
    log_p_var_scale: np.ndarray  # (q, d) the log of p's variance calibration at each node (AdaptiveParams.p_var_scale)
    simplices: np.ndarray  # (s, d + 1) int64: the barycentric weights' triangulation, shared ((0, d + 1) for others)
    tinv: np.ndarray  # (batch, s, d, d) or (s, d, d): each simplex's inverse edge matrix (weights.barycentric_tinv)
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
    innovation covariance (``innovation_noise``, else R), the recurrent sensitivity (``recurrent``), and
    whether the parameter is a vector (``vector``: the weights' derivatives are those of the vector
    formulas, see :func:`dualest.estimators.numba.weights.dweights_at`)."""

    innovation_noise: bool
    recurrent: bool
    vector: bool = False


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
    """State of the jKF: ``mean (batch, n)``, ``cov (batch, n, n)`` over ``[p; x]`` (``n = d + r``, the
    parameter's d components first) and ``drift (batch, d)``, the running means of p's normalised
    corrections (as :class:`dualest.estimators.JointCarry`).  In a step kernel, one trajectory's rows
    (``drift (d,)``, written in place)."""

    mean: np.ndarray
    cov: np.ndarray
    drift: np.ndarray


class MKFCarry(NamedTuple):
    """State of the mKF: the state filter ``mean (batch, r)``, ``cov (batch, r, r)``, the parameter
    filter ``param (batch, 2d + d^2) = [p (d), cov p (d x d, row-major), drift (d)]`` (d = 1:
    ``[p, var p, drift]``; drift: the running means of p's normalised corrections, as
    :class:`dualest.estimators.DualCarry`) and ``sensitivity (batch, r d) = d x_hat / d p`` (the ``(r, d)``
    matrix row-major; zero unless the sensitivity is "recurrent").  In a step kernel, one trajectory's rows."""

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
    p: np.ndarray  # (B, T, d)
    p_var: np.ndarray  # (B, T, d)
    nis: np.ndarray  # (B, T)
    n_reported: np.ndarray  # (B, T) int64
    innovation: np.ndarray  # (B, T, m)


class StepOut(NamedTuple):
    """The array outputs of one step called from Python (nis and the number of sensors are returned)."""

    x: np.ndarray  # (r,)
    x_var: np.ndarray  # (r,)
    innovation: np.ndarray  # (m,)
    p: np.ndarray  # (d,) (untouched by the KF's step)
    p_var: np.ndarray  # (d,)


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
    """Trajectory ``b``'s :class:`AdaptiveModel` of a batched one (``p_changes`` a float)."""
    return AdaptiveModel(mdl.ops[bi(mdl.ops, b)], mdl.opsT[bi(mdl.opsT, b)], mdl.centers[bi(mdl.centers, b)],
                         mdl.lo[bi(mdl.lo, b)], mdl.hi[bi(mdl.hi, b)], mdl.Q[bi(mdl.Q, b)], mdl.q_p[bi(mdl.q_p, b)],
                         mdl.H[bi(mdl.H, b)], mdl.R[bi(mdl.R, b)], mdl.p_var0[bi(mdl.p_var0, b)],
                         mdl.p_changes[bi(mdl.p_changes, b)], mdl.scale, mdl.log_p_var_scale, mdl.simplices,
                         mdl.tinv[bi(mdl.tinv, b)],
                         mdl.change)
