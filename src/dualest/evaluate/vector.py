"""``dualest evaluate`` for a parameter of several components: the twin experiment's metrics per component.

:func:`dualest.study.twin.evaluate_model` scores a model whose p has d >= 2
components (or d = 1 declared as a vector) with these: sensor readings simulated from each test trajectory's true fields
(the model's sensors and noise, seeded as the scalar twin experiment seeds them), every estimator run, and per
test trajectory and estimator the second-half relative MSE of the full-state estimate and its ratio to
rROM-KF's; for the estimators of p, per component: the final estimate, its reported standard deviation
(the model's own error in p included, :func:`dualest.estimators.params.with_model_error`), the final absolute
error and in units of the component's training range, the largest error over the last 10 % of the steps, the
coverage of the 95 % interval over the second half, the convergence time to within 1 % of the range
(:func:`dualest.evaluate.metrics.convergence_time`) and the fraction of steps at an end of the range.
:func:`per_component_rows` computes them from estimates (no model needed: what the tests check against hand
computations).  Writes ``results.json``, ``series.nc`` (p-hat, its std and the relative MSE over time) and
``summary.md``; no figures (the scalar twin's figures draw one p).
"""

from __future__ import annotations

import numpy as np

from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS, LABELS
from . import metrics

P_TOL = 0.01
"""The convergence tolerance per component, as a fraction of its training range."""


def per_component_rows(estimates: dict, errors: dict, p_true: np.ndarray, lo, hi, dt: float,
                       names=None) -> list[dict]:
    """One row per (test trajectory, estimator): ``estimates`` ``{id: Estimate}`` with ``p``, ``p_var``
    ``(trajectory, time, d)``; ``errors`` ``{id: (trajectory, time)}`` relative MSE (with ``"rrom-kf"``);
    ``p_true (trajectory, d)``; ``lo``, ``hi`` the training range per component; ``dt`` the time per step.
    Lists are per component."""
    p_true = np.asarray(p_true, dtype=float)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    rng = hi - lo
    d = p_true.shape[1]
    names = list(names) if names else [f"p{j}" for j in range(d)]
    rows = []
    for i, p in enumerate(p_true):
        rob = float(metrics.time_average(errors["rrom-kf"][i], "second_half"))
        for name, est in estimates.items():
            e = float(metrics.time_average(errors[name][i], "second_half"))
            row = {"estimator": name, "label": LABELS.get(name, name), "trajectory": i, "param": p.tolist(),
                   "rel_mse_second_half": e, "ratio_vs_rrom": rob / e if e > 0 else float("inf")}
            if name in ADAPTIVE_IDS or name in BASELINE_IDS:
                ph = np.asarray(est.p[i], dtype=float)  # (time, d)
                pv = np.asarray(est.p_var[i], dtype=float)
                K = ph.shape[0]
                err = np.abs(ph - p)
                row |= {
                    "components": names,
                    "param_final": ph[-1].tolist(),
                    "param_std_final": np.sqrt(np.maximum(pv[-1], 0.0)).tolist(),
                    "param_error_final": err[-1].tolist(),
                    "param_error_final_over_range": (err[-1] / rng).tolist(),
                    "param_error_max_last10": err[K - max(1, K // 10):].max(axis=0).tolist(),
                    "param_coverage_95": metrics.interval_coverage(ph.T, pv.T, p).tolist(),
                    "param_convergence_time": [float(metrics.convergence_time(ph[:, j], p[j], dt, P_TOL * rng[j]))
                                               for j in range(d)],
                    "param_at_range_end_fraction": metrics.at_range_end(ph, (lo, hi)).mean(axis=0).tolist(),
                }
            rows.append(row)
    return rows


def by_estimator(rows: list[dict]) -> dict:
    """Per estimator of p, per component: the mean coverage of the 95 % interval, the largest final absolute error
    and the mean final reported std over the test trajectories."""
    out = {}
    for name in dict.fromkeys(r["estimator"] for r in rows if "param_final" in r):
        rs = [r for r in rows if r["estimator"] == name]
        out[name] = {"coverage_95_mean": np.mean([r["param_coverage_95"] for r in rs], axis=0).tolist(),
                     "error_final_max": np.max([r["param_error_final"] for r in rs], axis=0).tolist(),
                     "std_final_mean": np.mean([r["param_std_final"] for r in rs], axis=0).tolist()}
    return out


def summary(results: dict) -> str:
    """``summary.md`` of the vector twin experiment's results (:func:`dualest.study.twin.evaluate_model`)."""
    names = results["components"]
    lo, hi = results["training_range"]

    def vec(v, fmt=".4g"):
        return "(" + ", ".join(f"{x:{fmt}}" for x in v) + ")"

    L = ["# Twin experiment (a parameter of several components)", "",
         f"Sensor readings simulated from each test trajectory's true fields (noise std {results['noise_std']:g}, "
         f"seed {results['seed']}); p = ({', '.join(names)}), training range "
         + ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(names, lo, hi))
         + ". Second-half relative MSE of the full-state estimate and its ratio rROM-KF / estimator; for the "
         "estimators of p, per component: the final estimate ± its reported std (the model's own error in p "
         "included), the final absolute error, the coverage of the 95% interval over the second half and the "
         f"convergence time to within {P_TOL:g} of the range (inf: not within it at the end).", "",
         "| trajectory | p | estimator | relative MSE | rROM-KF / estimator | final p̂ ± std | abs error | "
         "coverage 95% | convergence time |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        if "param_final" in r:
            pe = (" | ".join([", ".join(f"{a:.4g} ± {s:.2g}" for a, s in zip(r["param_final"], r["param_std_final"])),
                              vec(r["param_error_final"], ".3g"),
                              vec([100 * c for c in r["param_coverage_95"]], ".0f") + "%",
                              vec(r["param_convergence_time"], ".3g")]))
        else:
            pe = " | | | "
        L.append(f"| {r['trajectory']} | {vec(r['param'], 'g')} | {r['label']} | {r['rel_mse_second_half']:.3e} | "
                 f"{r['ratio_vs_rrom']:.2f} | {pe} |")
    L += ["", "Per estimator and component, over the test trajectories: mean coverage of the 95% interval, "
          "largest final absolute error, mean final std.", "",
          "| estimator | component | coverage 95% | max final abs error | mean final std |", "|---|---|---|---|---|"]
    for name, b in results["by_estimator"].items():
        for j, n in enumerate(names):
            L.append(f"| {LABELS.get(name, name)} | {n} | {100 * b['coverage_95_mean'][j]:.1f}% | "
                     f"{b['error_final_max'][j]:.3g} | {b['std_final_mean'][j]:.3g} |")
    flagged = [(r, n) for r in results["rows"] for n, f in zip(names, r.get("param_at_range_end_fraction", ()))
               if f > 0.1]
    if flagged:
        L += ["", "Components that spend more than 10% of the steps at an end of the training range (the truth may "
              "lie outside it): " + ", ".join(f"{r['label']} {n} on trajectory {r['trajectory']}" for r, n in flagged)
              + "."]
    return "\n".join(L) + "\n"
