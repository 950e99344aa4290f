"""Scoring estimates against the truth: relative MSE per step, bounds, and the per-parameter rows.

Errors are computed from projections formed once per reference trajectory (:func:`reference_stats`),
so a full-size reconstruction is never formed (:mod:`dualest.evaluate.metrics`).
"""

from __future__ import annotations

from typing import Any, Mapping, NamedTuple

import numpy as np

from ..estimators.params import Estimate
from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS
from . import metrics


class ReferenceStats(NamedTuple):
    """What the errors of any estimate of the reference runs need, formed in one pass over them:
    ``zz = ||z||^2`` and ``zx = U^T z`` per run and step, ``zb[name] = B z`` and the Gram blocks
    ``(B B^T, B U)`` for each estimator's :class:`dualest.rom.Lift` (none when the reconstruction is
    the POD one), and the true p."""

    zz: np.ndarray  # (runs, time)
    zx: np.ndarray  # (runs, time, r)
    zb: dict  # estimator name -> (runs, time, n_features)
    p: np.ndarray  # (runs,)
    U: np.ndarray
    lifts: dict  # estimator name -> Lift
    grams: dict  # estimator name -> (B B^T, B U) of its lift


def reference_stats(refs, U: np.ndarray, lifts: Mapping[str, Any] | None = None) -> ReferenceStats:
    """:class:`ReferenceStats` of ``refs``: a :class:`dualest.data.windows.References` (windows of longer
    trajectories: each trajectory is projected once, in one product with ``U`` and every lift's
    ``B``, and the windows are sliced from it, so overlapping initial conditions cost nothing extra
    and the full-size states are never stacked) or a ``(batch, time, space)`` array (p unknown)."""
    lifts = dict(lifts or {})
    distinct = list({id(v): v for v in lifts.values()}.values())  # estimators may share a lift
    M = np.concatenate([np.asarray(U)] + [lift.B.T for lift in distinct], axis=1)
    cuts = np.cumsum([U.shape[1]] + [lift.B.shape[0] for lift in distinct])

    def project(z):
        return np.sum(z * z, axis=-1), z @ M

    if hasattr(refs, "trajectories"):
        used = np.unique(np.asarray(refs.run_traj))
        per = {int(j): project(refs.trajectories[int(j)]) for j in used}
        win = [(per[int(j)][0][s : s + refs.n_steps], per[int(j)][1][s : s + refs.n_steps])
               for j, s in zip(refs.run_traj, refs.start)]
        p = np.asarray(refs.p, dtype=float)
    else:
        win = [project(z) for z in refs]
        p = np.full(len(win), np.nan)
    zz = np.stack([w[0] for w in win])
    proj = np.stack([w[1] for w in win])
    parts = np.split(proj, cuts[:-1], axis=-1)
    slot = {id(d): i for i, d in enumerate(distinct)}
    gram = [(d.B @ d.B.T, d.B @ U) for d in distinct]
    zb = {k: parts[1 + slot[id(v)]] for k, v in lifts.items()}
    grams = {k: gram[slot[id(v)]] for k, v in lifts.items()}
    return ReferenceStats(zz, parts[0], zb, p, U, lifts, grams)


def estimate_errors(stats: ReferenceStats, estimates: Mapping[str, Estimate]) -> dict[str, np.ndarray]:
    """Per-step relative MSE (runs, time) of each estimate's reconstruction (``U x``, or
    :func:`reconstruct` with its lift at ``p_hat`` where ``stats.lifts`` has one), the POD projection's ("lower bound")
    and, with lifts, the lifted projection's at the true p ("lifted bound", the apROM lift on
    ``U^T z``: the analogue of the lower bound for a lifted estimator)."""
    out = {}
    grams = stats.grams
    for name, e in estimates.items():
        x = np.asarray(e.x)
        if name in stats.lifts:
            lift = stats.lifts[name]
            f = lift.features(x, np.asarray(e.p))
            out[name] = metrics.relative_mse_lifted(stats.zz, stats.zx, stats.zb[name], lift.reduced(x, None, f),
                                                      f, *grams[name])
        else:
            out[name] = metrics.relative_mse_projected(stats.zz, stats.zx, x)
    out["lower bound"] = metrics.projection_mse_projected(stats.zz, stats.zx)
    bound = next((k for k in ("known-p-kf", *ADAPTIVE_IDS) if k in stats.lifts), None)
    if bound is not None and np.isfinite(stats.p).all():
        lift = stats.lifts[bound]
        f = lift.features(stats.zx, stats.p[:, None])
        out["lifted bound"] = metrics.relative_mse_lifted(stats.zz, stats.zx, stats.zb[bound], stats.zx, f, *grams[bound])
    return out


def reconstruct(U: np.ndarray, x, p=None, lift=None) -> np.ndarray:
    """Full states ``(..., space)`` of reduced estimates ``x (..., r)``: ``U x``, or for a
    :class:`dualest.rom.Lift` (one of :func:`fit_lifts`, with the estimate's parameter ``p``)
    ``U lift.reduced(x, p) + lift.residual(x, p)`` - e.g. for the ``e.x``, ``e.p`` of an online step."""
    if lift is None:
        return np.asarray(x) @ np.asarray(U).T
    return lift.reduced(x, p) @ np.asarray(U).T + lift.residual(x, p)


def state_errors(refs, estimates: Mapping[str, Estimate], U: np.ndarray, lifts: Mapping[str, Any] | None = None
                 ) -> dict[str, np.ndarray]:
    """Per-step relative MSE (batch, time) for each estimator, plus the projection lower bound
    (:func:`estimate_errors` on :func:`reference_stats`)."""
    return estimate_errors(reference_stats(refs, U, lifts), estimates)


def summarize(
    errors: Mapping[str, np.ndarray],
    estimates: Mapping[str, Estimate],
    p_true: np.ndarray,
    dt: float,
    p_tol: float,
    n_meas: int,
    p_range: tuple[float, float] | None = None,
) -> list[dict]:
    """One row per (estimator, true parameter): means and stds over initial conditions.

    Filter health per row: mean NIS per degree of freedom (second half), the
    fraction of 100-step windows outside the 99.9% chi-square interval, the
    number of runs flagged as diverging, and the number of degraded steps (some
    sensor missing), see :func:`dualest.metrics.nis_health`.  For the estimators of p also the final
    error, the convergence time, the mean reported std at the last step and the coverage of the
    95% interval over the second half (:func:`dualest.evaluate.metrics.interval_coverage`) and, with the
    training range ``p_range``, the fraction of second-half steps at which p-hat sits on its end
    (:func:`dualest.evaluate.metrics.at_range_end`).
    """
    rows = []
    p_true = np.asarray(p_true)
    for name, e in errors.items():
        for p in np.unique(p_true):
            sel = p_true == p
            row = {
                "estimator": name,
                "p": float(p),
                "n_runs": int(sel.sum()),
                "rel_mse_mean_all": float(metrics.time_average(e[sel], "all").mean()),
                "rel_mse_std_all": float(metrics.time_average(e[sel], "all").std()),
                "rel_mse_mean_second_half": float(metrics.time_average(e[sel], "second_half").mean()),
                "rel_mse_std_second_half": float(metrics.time_average(e[sel], "second_half").std()),
            }
            if name in estimates:
                e_ = estimates[name]
                health = metrics.nis_health(e_.nis[sel], e_.n_reported[sel])
                row["nis_per_dof"] = float(np.mean(health["nis_per_dof"]))
                row["inconsistent_windows"] = float(np.mean(health["inconsistent_windows"]))
                row["diverging_runs"] = int(np.sum(health["diverging"]))
                row["degraded_steps"] = int(np.sum(e_.n_reported[sel] < n_meas))
            if name in estimates and (name in ADAPTIVE_IDS or name in BASELINE_IDS):
                ph = estimates[name].p[sel]
                row["p_final_mean"] = float(ph[:, -1].mean())
                row["p_final_std"] = float(ph[:, -1].std())
                row["p_final_abs_error_max"] = float(np.abs(ph[:, -1] - p).max())
                ct = metrics.convergence_time(ph, np.full(sel.sum(), p), dt, p_tol)
                row["p_convergence_time_max"] = float(ct.max())
                row["p_convergence_time_mean"] = float(ct.mean())
                pv = estimates[name].p_var[sel]
                row["p_std_final_mean"] = float(np.sqrt(np.maximum(pv[:, -1], 0.0)).mean())
                row["p_coverage_95"] = float(metrics.interval_coverage(ph, pv, np.full(sel.sum(), p)).mean())
                if p_range is not None:
                    row["p_at_range_end_fraction"] = float(
                        metrics.time_average(metrics.at_range_end(ph, p_range).astype(float), "second_half").mean())
            rows.append(row)
    return rows

