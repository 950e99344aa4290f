"""Evaluating a fitted model on held-out trajectories: a twin experiment with simulated sensor readings.

:func:`evaluate_model` simulates the model's sensors (with its noise, seeded) on each test
trajectory's true fields, runs every estimator, and writes ``results.json`` (one row per test
trajectory and estimator), ``series.nc``, ``summary.md`` and the figures into a folder.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from ..data import References, TrajectorySet
from ..errors import DataError, DualestWarning
from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS, LABELS
from ..evaluate import metrics
from .io import environment, prepare_out_dir, write_results
from .runner import score_model


def _refs(test: TrajectorySet) -> References:
    """The test trajectories as references, numbered by their parameter (scalar or vector; a scalar one's series
    where it changes along them)."""
    p = np.asarray(test.params, dtype=float)
    rows = p.reshape(len(p), -1)
    ic = np.zeros(test.n_traj, dtype=int)
    for v in np.unique(rows, axis=0):
        sel = np.flatnonzero(np.all(rows == v, axis=1))
        ic[sel] = np.arange(len(sel))
    return References(test.snapshots, p, np.arange(test.n_traj), np.zeros(test.n_traj, dtype=int), ic, test.n_time,
                      traj_param_series=test.param_series)


def _warn_outside(model, test: TrajectorySet) -> None:
    """A :class:`DualestWarning` naming the test runs whose parameter (any component) is outside the training range."""
    if (test.n_params or 1) != (model.models.polytopic.n_params or 1):
        return  # another parameter: refused by the evaluation, not compared with this range
    lo, hi = (np.asarray(v, dtype=float) for v in model.models.polytopic.p_range)
    p = np.asarray(test.params, dtype=float).reshape(test.n_traj, -1)
    if test.param_series is not None and lo.size == 1:  # a p that changes: its lowest value where below the range, else its highest
        s = np.asarray(test.param_series, dtype=float)
        p = np.where(s.min(axis=1) < lo.item(), s.min(axis=1), s.max(axis=1))[:, None]
    outside = np.flatnonzero(np.any((p < lo.reshape(-1)) | (p > hi.reshape(-1)), axis=1))
    if outside.size:
        shown = np.round(p[outside, 0] if p.shape[1] == 1 else p[outside], 6).tolist()
        box = (f"[{lo.item():g}, {hi.item():g}]" if lo.size == 1
               else " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo.ravel(), hi.ravel())))
        warnings.warn(DualestWarning(
            f"test runs {outside.tolist()} have p = {shown}, outside the model's training range {box}: the "
            "estimators keep p-hat inside it, so their p error there is at least the distance to the range"),
            stacklevel=3)


def evaluate_model(model, test: TrajectorySet, out, *, seed: int = 0, engine: str = "numba", overwrite: bool = False,
                   figures: bool = True, log=lambda s: None) -> dict:
    """The twin experiment of ``model`` on ``test`` into the folder ``out``; returns the results dict.  A vector
    parameter is scored per component (:mod:`dualest.evaluate.vector`; no figures); test runs whose parameter
    changes along them (``test.param_series``) against p(t) at every step (:func:`_evaluate_changing`)."""
    from ..data.points import grid_points
    from ..plots import twin_figures

    if test.n_space != model.sensors.n_state:
        raise DataError(f"the test data has {test.n_space} values per snapshot, the model {model.sensors.n_state}")
    _warn_outside(model, test)
    if model.models.polytopic.n_params is not None or test.n_params is not None:
        # per component, without figures (these draw one p); a p that changes is a scalar one
        return _evaluate_vector(model, test, out, seed=seed, engine=engine, overwrite=overwrite, log=log)
    if test.varying.any():  # scored against p(t) at every step
        return _evaluate_changing(model, test, out, seed=seed, engine=engine, overwrite=overwrite, figures=figures,
                                  log=log)
    t_start = time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    lo, hi = model.models.polytopic.p_range
    res = score_model(model, _refs(test), model.models.polytopic.params, test.dt, seed=seed, p_tol=0.01 * (hi - lo),
                      engine=engine, test_params=np.unique(test.params), log=log)
    errs, est = res.errors, res.estimates
    rows = []
    K = test.n_time
    for i, p in enumerate(test.params):
        rob = metrics.time_average(errs["rrom-kf"][i], "second_half")
        for name in est:
            e = float(metrics.time_average(errs[name][i], "second_half"))
            row = {"estimator": name, "label": LABELS[name], "trajectory": i, "param": float(p),
                   "rel_mse_second_half": e, "ratio_vs_rrom": float(rob / e) if e > 0 else float("inf")}
            if name in ADAPTIVE_IDS or name in BASELINE_IDS:
                ph = est[name].p[i]
                row["param_final"] = float(ph[-1])
                row["param_std_final"] = float(np.sqrt(max(est[name].p_var[i, -1], 0.0)))
                row["param_error_max_last10"] = float(np.max(np.abs(ph[K - max(1, K // 10):] - p)))
                row["param_at_range_end_fraction"] = float(np.mean((ph <= lo) | (ph >= hi)))
            rows.append(row)
    series = res.series
    grid = grid_points(test)
    for j, name in enumerate(grid.names):
        series[f"point_coord_{name}"] = (("point",), grid.coords[:, j])
    series["point_index"] = (("point", "component"), grid.index)
    results = {"kind": "twin experiment", "environment": environment(engine), "rows": rows,
               "by_parameter": res.results["rows"], "rom": res.results["rom"], "sensors": res.results["sensors"],
               "noise_std": model.noise_std, "seed": seed, "recipe": model.recipe.to_dict(),
               "timings": res.results["timings"]}
    write_results(out, results, series, "")
    if figures:
        twin_figures(out / "series.nc", out / "figures")
    results["timings"]["total_s"] = time.perf_counter() - t_start
    write_results(out, results, series, _summary(results, lo, hi))
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results


def _summary(results: dict, lo: float, hi: float) -> str:
    L = ["# Twin experiment", "",
         f"Sensor readings simulated from each test trajectory's true fields (noise std {results['noise_std']:g}, "
         f"seed {results['seed']}); the model's training range is [{lo:g}, {hi:g}]. Second-half relative MSE of "
         "the full-state estimate, and its ratio rROM-KF / estimator; for the adaptive filters the final parameter "
         "estimate, its standard deviation, and the largest error over the last 10% of the steps.", "",
         "| trajectory | p | estimator | relative MSE | rROM-KF / estimator | final p̂ ± std | max abs p error (last 10%) |",
         "|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        pe = (f"{r['param_final']:.4g} ± {r['param_std_final']:.2g} | {r['param_error_max_last10']:.3g}"
              if "param_final" in r else "| ")
        L.append(f"| {r['trajectory']} | {r['param']:g} | {r['label']} | {r['rel_mse_second_half']:.3e} | "
                 f"{r['ratio_vs_rrom']:.2f} | {pe} |")
    flagged = [r for r in results["rows"] if r.get("param_at_range_end_fraction", 0) > 0.1]
    if flagged:
        L += ["", "Parameter estimates that spend more than 10% of the steps at an end of the training range (the "
              "truth may lie outside it): " + ", ".join(f"{r['label']} on trajectory {r['trajectory']}" for r in flagged)
              + "."]
    return "\n".join(L) + "\n"


def _evaluate_vector(model, test, out, *, seed: int = 0, engine: str = "numba", overwrite: bool = False,
                     log=lambda s: None) -> dict:
    """The twin experiment of a vector-parameter ``model`` on ``test`` into the folder ``out``, per component
    (:mod:`dualest.evaluate.vector`)."""
    import xarray as xr

    from ..evaluate.scoring import estimate_errors, reference_stats
    from ..evaluate.vector import by_estimator, per_component_rows, summary
    from .robustness import measurements

    poly = model.models.polytopic
    d = poly.n_params
    if test.n_space != model.sensors.n_state:
        raise DataError(f"the test data has {test.n_space} values per snapshot, the model {model.sensors.n_state}")
    if d is None or test.n_params != d:
        raise DataError(f"the model's parameter has {d or 1} component(s), the test data's {test.n_params or 1}: "
                        "evaluate needs the same parameter")
    t_start = time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    refs = _refs(test)
    ys = measurements(refs, model.sensors, model.noise_std, seed)
    t0 = time.perf_counter()
    est = model.run(ys, p_true=refs.p, engine=engine)
    t_est = time.perf_counter() - t0
    log(f"estimators run in {t_est:.1f} s ({refs.n_runs} trajectories x {refs.n_steps} steps)")
    errs = estimate_errors(reference_stats(refs, model.models.robust.U, model.lifts), est)
    lo, hi = poly.p_range
    names = list(test.param_names) or list(model.layout.get("param_names", ())) or None
    rows = per_component_rows(est, errs, refs.p, lo, hi, test.dt, names)
    names = rows[0].get("components") or next(r["components"] for r in rows if "components" in r)
    p_ids = [k for k in est if k in ADAPTIVE_IDS or k in BASELINE_IDS]
    series = xr.Dataset(
        {"p_hat": (("estimator", "trajectory", "time", "component"), np.stack([np.asarray(est[k].p) for k in p_ids])),
         "p_std": (("estimator", "trajectory", "time", "component"),
                   np.stack([np.sqrt(np.maximum(np.asarray(est[k].p_var), 0.0)) for k in p_ids])),
         "p_true": (("trajectory", "component"), np.asarray(refs.p)),
         "rel_mse": (("filter", "trajectory", "time"), np.stack([errs[k] for k in est]))},
        coords={"estimator": p_ids, "filter": list(est), "component": names,
                "time": np.arange(refs.n_steps) * test.dt})
    results = {"kind": "twin experiment", "environment": environment(engine), "rows": rows,
               "by_estimator": by_estimator(rows), "components": names,
               "training_range": [np.asarray(lo).tolist(), np.asarray(hi).tolist()],
               "p_model_error_std": (None if model.params.p_model_var is None
                                     else np.sqrt(np.asarray(model.params.p_model_var)).tolist()),
               "noise_std": model.noise_std, "seed": seed, "recipe": model.recipe.to_dict(),
               "timings": {"estimators_s": t_est}}
    results["timings"]["total_s"] = time.perf_counter() - t_start
    write_results(out, results, series, summary(results))
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results


def _evaluate_changing(model, test: TrajectorySet, out, *, seed: int = 0, engine: str = "numba",
                       overwrite: bool = False, figures: bool = True, log=lambda s: None) -> dict:
    """The twin experiment of ``model`` on test runs whose parameter changes along them (``test.param_series``),
    scored against p(t) at every step by :func:`dualest.study.drift.score_drift`, each run its own scenario
    (:func:`dualest.study.drift.scenario_of`: constant, jumps, or a p that moves), with the known-p KF at the
    true p(t) and, for a model whose p may change, the adaptive filters with the constant-p model beside it.
    A run is settled one tenth of its duration after its start and after each change."""
    from .drift import drift_figures, drift_markdown, scenario_of, score_drift, series_dataset

    t_start = time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    n, refs = test.n_traj, _refs(test)
    scenarios = [scenario_of(f"trajectory-{i}", test.param_series[i], test.dt) for i in range(n)]
    lo, hi = model.models.polytopic.p_range
    tol, settle = 0.01 * (hi - lo), 0.1 * test.n_time * test.dt
    changes = bool(np.any(np.asarray(model.params.adaptive.p_changes)))
    rows, scored = score_drift(model, refs, np.arange(n), scenarios, test.dt, n_draws=1, seed=seed, tol=tol,
                               settle=settle, engine=engine, constant_baseline=changes, log=log)
    series = series_dataset(scenarios, scored)
    runs = [{"trajectory": i, "scenario": sc.name, "kind": sc.kind, "changes": list(sc.changes),
             "param_start": float(test.param_series[i, 0]), "param_end": float(test.param_series[i, -1])}
            for i, sc in enumerate(scenarios)]
    results = {"kind": "twin experiment (changing parameter)", "environment": environment(engine), "rows": rows,
               "runs": runs, "p_tol": tol, "settle": settle, "noise_std": model.noise_std, "seed": seed,
               "recipe": model.recipe.to_dict(), "timings": {}}
    description = (
        f"Sensor readings simulated from each test trajectory's true fields (noise std {model.noise_std:g}, seed "
        f"{seed}), the parameter changing along some of them; every estimate of p is scored against the true p at "
        f"each step, the known-p KF runs at the true p(t)"
        + (", and the adaptive filters run once more with the constant-p model of p (`changing` off)" if changes
           else "; the model's filters take p for constant (fit with `--preset changing` for a p that changes)")
        + f". The model's training range is [{lo:g}, {hi:g}]. Re-acquisition: the time from a jump to the last step "
        f"at which |p-hat - p| > {tol:.3g} (0.01 of the range) before the next change. Settled: more than "
        f"{settle:g} time units (a tenth of a run) after the start and after each change. "
        + "; ".join(f"{r['scenario']}: {r['kind']}, p {r['param_start']:g} -> {r['param_end']:g}"
                    + (f" (changes at t = {', '.join(f'{c:g}' for c in r['changes'][:5])}"
                       + (" ...)" if len(r["changes"]) > 5 else ")") if r["changes"] else "")
                    for r in runs) + ".")
    summary = drift_markdown("Twin experiment: a parameter that changes", description, rows, None, scenarios,
                             scored["labels"])
    write_results(out, results, series, "")
    if figures:
        drift_figures(out / "series.nc", out / "figures")
    results["timings"]["total_s"] = time.perf_counter() - t_start
    write_results(out, results, series, summary)
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results
