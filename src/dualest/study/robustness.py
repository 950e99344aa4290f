"""The study's targets re-evaluated over independent draws of the sensor noise."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .. import pipeline
from ..data import References
from ..estimators.spec import ADAPTIVE_IDS, LABELS
from ..evaluate import metrics
from ..evaluate.scoring import ReferenceStats, estimate_errors
from ..sensors import PointSensors, noisy_measurements


def measurements(refs: References, sensors: PointSensors, std: float, seed: int, draw: int = 0) -> np.ndarray:
    """Noisy sensor readings of every reference run, each seeded by (seed, p index, ic) for
    ``draw = 0`` (the study's measurements) and by (seed, p index, ic, draw) for the extra
    noise draws of :func:`noise_draw_robustness`."""
    p = np.asarray(refs.p)
    p_index = (np.unique(p, axis=0, return_inverse=True)[1].reshape(-1) if p.ndim == 2  # a vector: its row
               else np.searchsorted(np.unique(p), p))
    ys = [
        noisy_measurements(
            refs.z(i), sensors, std,
            np.random.SeedSequence([seed, int(k), int(j)] + ([int(draw)] if draw else [])),
        )
        for i, (k, j) in enumerate(zip(p_index, refs.ic))
    ]
    return np.stack(ys)


def _p_value(p):
    """A parameter value as JSON: a float, or a list of floats (a vector parameter)."""
    a = np.asarray(p, dtype=float)
    return float(a) if a.ndim == 0 else a.tolist()


def _p_text(p, fmt: str = "g") -> str:
    """A parameter value (a float or a list) as text: ``60`` or ``(60, 0.25)``."""
    return format(p, fmt) if np.ndim(p) == 0 else "(" + ", ".join(format(v, fmt) for v in p) + ")"


def noise_draw_robustness(
    fp, specs, refs: References, sensors: PointSensors, stats: ReferenceStats, *, noise_std: float, seed: int,
    n_draws: int, test_params: Sequence[float], min_ratio: float, engine: str,
) -> dict:
    """The study's targets re-evaluated over ``n_draws`` independent draws of the sensor noise.

    Draw 0 is the study's own measurements; draws 1.. use the seeds (seed, p index, ic, draw).
    The per-draw error ratio rROM-KF / estimator (second-half time average, mean over the initial
    conditions) is one sample of a random variable: this gives its spread (min, median, max over
    draws), the fraction of draws that reach ``min_ratio``, and the *pooled* ratio (mean error over
    all draws and initial conditions), the better estimate of the expected errors' ratio.
    The errors come from ``stats`` (:func:`dualest.pipeline.reference_stats` of ``refs``: formed once
    for all draws, with the reconstruction lifts if any); the draws run on the study's engine.
    """
    p_vals = [_p_value(p) for p in test_params]
    P = np.asarray(refs.p, dtype=float).reshape(refs.n_runs, -1)
    at = [np.all(np.isclose(P, np.ravel(p)), axis=1) for p in p_vals]  # the runs at each test value
    names = ["rrom-kf", *ADAPTIVE_IDS, "known-p-kf"]
    err = {n: [] for n in names}  # per draw: (n_p,) second-half mean over ICs
    perr = {n: [] for n in ADAPTIVE_IDS}  # per draw: (n_p,) or (n_p, d) max |p_final - p| (per component)
    pcov = {n: [] for n in ADAPTIVE_IDS}  # per draw: (n_p,) second-half coverage of the 95% interval
    for d in range(n_draws):
        ys = measurements(refs, sensors, noise_std, seed, draw=d)
        estimates = pipeline.run(fp, ys, specs, p_true=refs.p, engine=engine)
        errs = estimate_errors(stats, estimates)
        for n in names:
            h = metrics.time_average(errs[n], "second_half")
            err[n].append([h[m].mean() for m in at])
        for n in ADAPTIVE_IDS:
            pf = estimates[n].p[:, -1]
            perr[n].append([np.abs(pf[m] - p).max(axis=0) for p, m in zip(p_vals, at)])
            cov = metrics.interval_coverage(estimates[n].p, estimates[n].p_var, refs.p) if P.shape[1] == 1 else \
                metrics.interval_coverage(np.moveaxis(estimates[n].p, -1, 1), np.moveaxis(estimates[n].p_var, -1, 1),
                                          P).mean(axis=1)  # a vector: the mean coverage of its components
            pcov[n].append([cov[m].mean() for m in at])
    err = {n: np.asarray(v) for n, v in err.items()}
    rob = err["rrom-kf"]
    rows = []
    for n in names[1:]:
        ratio = rob / err[n]
        pooled = rob.mean(0) / err[n].mean(0)
        for j, p in enumerate(p_vals):
            row = {
                "estimator": n,
                "label": LABELS[n],
                "p": p,
                "ratio_pooled": float(pooled[j]),
                "ratio_min": float(ratio[:, j].min()),
                "ratio_median": float(np.median(ratio[:, j])),
                "ratio_max": float(ratio[:, j].max()),
                "fraction_ratio_ok": float(np.mean(ratio[:, j] >= min_ratio)),
            }
            if n in perr:
                row["p_final_abs_error_max"] = _p_value(np.max(np.asarray(perr[n])[:, j], axis=0))
                row["p_coverage_95"] = float(np.mean(np.asarray(pcov[n])[:, j]))
            rows.append(row)
    return {"n_draws": n_draws, "rows": rows,
            "rrom_error_pooled": {_p_text(p): float(v) for p, v in zip(p_vals, rob.mean(0))},
            "p_coverage_95_pooled": {n: float(np.mean(pcov[n])) for n in ADAPTIVE_IDS}}


def robustness_markdown(rob: dict, min_ratio: float, label: str = "p") -> list[str]:
    """summary.md section for :func:`noise_draw_robustness`'s result."""
    L = ["", f"## Robustness to the noise draw ({rob['n_draws']} independent draws of the sensor noise, "
         "the study's own is draw 0)", "",
         "The targets above are judged on one draw of the noise; the ratio is a random variable. Per test "
         f"{label}: the pooled ratio (mean rROM-KF error over all draws and initial conditions / the "
         "estimator's), its range and median over draws, the fraction of draws reaching "
         f"{min_ratio:g}x, the largest final |{label}̂ - {label}| over all draws and the coverage of the 95% "
         f"interval of {label}̂ (second half, all draws). `apROM-KF (true p)` is the known-parameter ceiling.", "",
         f"| estimator | {label} | pooled ratio | min / median / max over draws | draws >= {min_ratio:g}x | "
         f"max abs {label} error | coverage |", "|---|---|---|---|---|---|---|"]
    for r in rob["rows"]:
        pe = r.get("p_final_abs_error_max")
        pe = "(known)" if pe is None else _p_text(pe, ".2f" if np.ndim(pe) == 0 else ".3g")
        cv = f"{100 * r['p_coverage_95']:.0f}%" if "p_coverage_95" in r else ""
        L.append(f"| {LABELS[r['estimator']]} | {_p_text(r['p'])} | {r['ratio_pooled']:.1f} | {r['ratio_min']:.1f} / "
                 f"{r['ratio_median']:.1f} / {r['ratio_max']:.1f} | {r['fraction_ratio_ok']:.0%} | {pe} | {cv} |")
    if "p_coverage_95_pooled" in rob:
        L += ["", "Coverage of the 95% interval pooled over the test values, initial conditions and draws: " + "; ".join(
            f"{LABELS[n]} {100 * v:.1f}%" for n, v in rob["p_coverage_95_pooled"].items()) + "."]
    return L
