r"""Estimation metrics.

* relative MSE :math:`e_k = \|z_k - U \hat x_k\|^2 / \|z_k\|^2` (the paper's relative mean square error);
* projection lower bound :math:`b_k = \|z_k - U U^T z_k\|^2 / \|z_k\|^2`, the error
  of the best reduced state;
* time averages over the whole trajectory and over its second half;
* parameter convergence time: the first time after which :math:`|\hat p - p|`
  stays below a tolerance until the end;
* coverage of the parameter's reported interval: how often :math:`|\hat p - p| \le 1.96\,\sigma_p`
  holds (95% for a calibrated Gaussian posterior).

Arrays follow ``(..., time, space)`` for full states and ``(..., time, r)``
for reduced states.
"""

from __future__ import annotations

import numpy as np


def relative_mse(z: np.ndarray, x_hat: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``||z_k - U x_hat_k||^2 / ||z_k||^2`` per step; shape ``(..., time)``."""
    diff = z - x_hat @ U.T
    return np.sum(diff**2, axis=-1) / np.sum(z**2, axis=-1)


def relative_mses_orthonormal(
    z: np.ndarray, x_hats: dict[str, np.ndarray], U: np.ndarray
) -> dict[str, np.ndarray]:
    r""":func:`relative_mse` for several estimates at once, for an orthonormal ``U``.

    Uses :math:`\|z - U\hat x\|^2 = \|z\|^2 - 2\hat x^T (U^T z) + \|\hat x\|^2`, so the
    full-size reconstruction ``U x_hat`` is never formed and ``U^T z`` is computed
    once; the key ``"lower bound"`` holds :func:`projection_mse`.  Absolute
    round-off is about ``1e-16 ||z||^2``, far below any error of interest.
    """
    zz = np.sum(z**2, axis=-1)
    zx = z @ U
    out = {name: relative_mse_projected(zz, zx, x) for name, x in x_hats.items()}
    out["lower bound"] = projection_mse_projected(zz, zx)
    return out


def projection_mse_projected(zz: np.ndarray, zx: np.ndarray) -> np.ndarray:
    """:func:`projection_mse` for an orthonormal ``U`` from ``zz = ||z||^2`` and ``zx = U^T z``."""
    return np.maximum(zz - np.sum(zx**2, axis=-1), 0.0) / zz


def relative_mse_projected(zz: np.ndarray, zx: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """:func:`relative_mse` for an orthonormal ``U`` from ``zz = ||z||^2`` and ``zx = U^T z``
    (formed once, reused for many estimates): ``(zz - 2 x^T zx + ||x||^2) / zz``."""
    e = zz - 2.0 * np.sum(x_hat * zx, axis=-1) + np.sum(x_hat**2, axis=-1)
    return np.maximum(e, 0.0) / zz


def relative_mse_lifted(
    zz: np.ndarray, zx: np.ndarray, zb: np.ndarray, x_hat: np.ndarray, f: np.ndarray, BB: np.ndarray, BU: np.ndarray
) -> np.ndarray:
    r""":func:`relative_mse` of the lifted reconstruction :math:`\hat z = U \hat x + B^T f`
    (:class:`dualest.rom.Lift`, features ``f``) from ``zz = ||z||^2``, ``zx = U^T z``, ``zb = B z``,
    ``BB = B B^T`` and ``BU = B U`` (each formed once): the full-size :math:`\hat z` is never formed.
    """
    e = (
        zz - 2.0 * np.sum(x_hat * zx, axis=-1) + np.sum(x_hat**2, axis=-1)
        - 2.0 * np.sum(f * zb, axis=-1)
        + np.sum((f @ BB) * f, axis=-1)
        + 2.0 * np.sum((f @ BU) * x_hat, axis=-1)
    )
    return np.maximum(e, 0.0) / zz


def projection_mse(z: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``||z_k - U U^T z_k||^2 / ||z_k||^2`` per step: the lower bound of ``relative_mse``."""
    return relative_mse(z, z @ U, U)


def time_average(e: np.ndarray, part: str = "all") -> np.ndarray:
    """Mean over the last axis: ``part="all"`` or ``"second_half"`` (steps K//2 .. K-1)."""
    if part == "all":
        return e.mean(axis=-1)
    if part == "second_half":
        return e[..., e.shape[-1] // 2 :].mean(axis=-1)
    raise ValueError(f"part must be 'all' or 'second_half', got {part!r}")


def _along_time(p_true, p_hat: np.ndarray) -> np.ndarray:
    """The true parameter against ``p_hat (..., time)``: one value per run ``(...)`` or a series ``(..., time)``
    (a parameter that changes, :attr:`dualest.data.TrajectorySet.param_series`)."""
    p_true = np.asarray(p_true, dtype=float)
    return p_true if p_true.shape == p_hat.shape else p_true[..., None]


def convergence_time(p_hat: np.ndarray, p_true, dt: float, tol: float) -> np.ndarray:
    """Time ``k*dt`` after which ``|p_hat - p_true| <= tol`` holds to the end.

    ``p_hat`` is ``(..., time)``, ``p_true`` one value per run ``(...)`` or a series like ``p_hat``; the
    result is ``(...)``, ``inf`` where the
    estimate is outside the tolerance at the final step.
    """
    p_hat = np.asarray(p_hat)
    ok = np.abs(p_hat - _along_time(p_true, p_hat)) <= tol
    # index of the last failure + 1; suffix of all-True from there
    K = p_hat.shape[-1]
    rev_fail = np.flip(~ok, axis=-1)
    any_fail = rev_fail.any(axis=-1)
    last_fail = K - 1 - np.argmax(rev_fail, axis=-1)
    first_ok = np.where(any_fail, last_fail + 1, 0)
    return np.where(first_ok >= K, np.inf, first_ok * dt)


def interval_coverage(p_hat: np.ndarray, p_var: np.ndarray, p_true, z: float = 1.959963984540054,
                      part: str = "second_half") -> np.ndarray:
    """Fraction of the steps of ``part`` (``"all"`` or ``"second_half"``) at which the interval
    ``p_hat +- z sqrt(p_var)`` holds ``p_true`` (one value per run, or a series like ``p_hat``); ``p_hat``, ``p_var``
    are ``(..., time)``, the result ``(...)``.
    The default ``z`` is the two-sided 95% point of the normal distribution.  A zero variance covers only
    an exact estimate."""
    p_hat, p_var = np.asarray(p_hat, dtype=float), np.asarray(p_var, dtype=float)
    inside = np.abs(p_hat - _along_time(p_true, p_hat)) <= z * np.sqrt(np.maximum(p_var, 0.0))
    return time_average(inside.astype(float), part)


def at_range_end(p_hat, p_range) -> np.ndarray:
    """Where an estimate of p sits on an end of the training range ``(lo, hi)``.  The adaptive filters clip
    their posterior mean to the range, so this is exactly where their update wanted a value outside it
    (the truth may be outside the range, or the model cannot explain the data inside it).  A vector parameter:
    ``lo``, ``hi`` per component, along the last axis of ``p_hat``."""
    lo, hi = (np.asarray(v, dtype=float) for v in p_range)
    p_hat = np.asarray(p_hat, dtype=float)
    tol = 1e-9 * (hi - lo)
    return (p_hat <= lo + tol) | (p_hat >= hi - tol)


def nis_health(nis: np.ndarray, dof: np.ndarray, window: int = 100, quantile: float = 0.999) -> dict:
    r"""Consistency of a filter from its normalised innovations squared (NIS).

    For a consistent filter, NIS at step k is :math:`\chi^2` with ``dof[k]``
    degrees of freedom (the sensors that reported), so the sum over a window of
    steps is :math:`\chi^2` with the summed dof.  For ``nis`` of shape
    ``(..., time)`` this returns per run (``...``):

    * ``nis_per_dof``: mean NIS / dof over the second half (1 when consistent);
    * ``inconsistent_windows``: fraction of windows whose sum lies outside the
      two-sided ``quantile`` interval of its :math:`\chi^2` distribution;
    * ``diverging``: the last window's NIS/dof exceeds the upper ``quantile`` bound
      of a window 100 times over, or is not finite — the filter has lost track.
    """
    from scipy.stats import chi2

    nis = np.asarray(nis, dtype=float)
    dof = np.broadcast_to(np.asarray(dof, dtype=float), nis.shape)
    K = nis.shape[-1]
    window = max(1, min(window, K))
    half = K // 2
    with np.errstate(invalid="ignore", divide="ignore"):
        per_dof = nis[..., half:].sum(-1) / dof[..., half:].sum(-1)
    nw = max(1, K // window)
    w_nis = nis[..., : nw * window].reshape(nis.shape[:-1] + (nw, window)).sum(-1)
    w_dof = dof[..., : nw * window].reshape(dof.shape[:-1] + (nw, window)).sum(-1)
    lo = chi2.ppf(1 - quantile, np.maximum(w_dof, 1))
    hi = chi2.ppf(quantile, np.maximum(w_dof, 1))
    outside = ((w_nis < lo) | (w_nis > hi)) & (w_dof > 0)
    last = w_nis[..., -1] / np.maximum(w_dof[..., -1], 1)
    diverging = ~np.isfinite(last) | (last > 100 * hi[..., -1] / np.maximum(w_dof[..., -1], 1))
    return {
        "nis_per_dof": per_dof,
        "inconsistent_windows": outside.mean(-1),
        "diverging": diverging,
    }
