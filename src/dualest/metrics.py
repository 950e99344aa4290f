r"""Estimation metrics.

* relative error :math:`e_k = \|z_k - U \hat x_k\|^2 / \|z_k\|^2` (the paper's "RMSE");
* projection lower bound :math:`b_k = \|z_k - U U^T z_k\|^2 / \|z_k\|^2`, the error
  of the best reduced state;
* time averages over the whole trajectory and over its second half;
* parameter convergence time: the first time after which :math:`|\hat p - p|`
  stays below a tolerance until the end.

Arrays follow ``(..., time, space)`` for full states and ``(..., time, r)``
for reduced states.
"""

from __future__ import annotations

import numpy as np


def relative_error(z: np.ndarray, x_hat: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``||z_k - U x_hat_k||^2 / ||z_k||^2`` per step; shape ``(..., time)``."""
    diff = z - x_hat @ U.T
    return np.sum(diff**2, axis=-1) / np.sum(z**2, axis=-1)


def projection_error(z: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``||z_k - U U^T z_k||^2 / ||z_k||^2`` per step: the lower bound of ``relative_error``."""
    return relative_error(z, z @ U, U)


def time_average(e: np.ndarray, part: str = "all") -> np.ndarray:
    """Mean over the last axis: ``part="all"`` or ``"second_half"`` (steps K//2 .. K-1)."""
    if part == "all":
        return e.mean(axis=-1)
    if part == "second_half":
        return e[..., e.shape[-1] // 2 :].mean(axis=-1)
    raise ValueError(f"part must be 'all' or 'second_half', got {part!r}")


def convergence_time(p_hat: np.ndarray, p_true, dt: float, tol: float) -> np.ndarray:
    """Time ``k*dt`` after which ``|p_hat - p_true| <= tol`` holds to the end.

    ``p_hat`` is ``(..., time)``; the result is ``(...)``, ``inf`` where the
    estimate is outside the tolerance at the final step.
    """
    p_hat = np.asarray(p_hat)
    ok = np.abs(p_hat - np.asarray(p_true)[..., None]) <= tol
    # index of the last failure + 1; suffix of all-True from there
    K = p_hat.shape[-1]
    rev_fail = np.flip(~ok, axis=-1)
    any_fail = rev_fail.any(axis=-1)
    last_fail = K - 1 - np.argmax(rev_fail, axis=-1)
    first_ok = np.where(any_fail, last_fail + 1, 0)
    return np.where(first_ok >= K, np.inf, first_ok * dt)
