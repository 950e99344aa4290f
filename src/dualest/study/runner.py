"""Running a whole estimation study: fit, select, estimate, score, and write the results folder.

A study (Burgers, cylinder, ...) supplies training trajectories, reference runs and a config with a
:class:`~dualest.tuning.Recipe`; :func:`estimate_and_score` composes the package's steps on one
engine end to end, and :func:`finish_study` writes ``results.json``, ``series.nc`` (what the figures
are drawn from) and ``summary.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .. import pipeline
from ..model import Model, fit
from ..data import References, TrajectorySet
from ..estimators import engine as eng
from ..estimators.spec import ADAPTIVE_IDS, LABELS
from ..evaluate import metrics
from ..evaluate.scoring import estimate_errors, reconstruct, reference_stats, summarize
from ..rom import lift_label
from ..sensors import PointSensors
from ..tuning import Recipe
from .io import environment, write_results
from .report import claims, model_eigen_angles
from .robustness import measurements, noise_draw_robustness


@dataclass
class StudyOutput:
    results: dict
    series: Any  # xarray.Dataset
    errors: dict | None = None  # estimator id -> (runs, time) relative MSE
    estimates: dict | None = None  # estimator id -> Estimate (runs, time, ...)


def estimate_and_score(
    train: TrajectorySet,
    refs: References,
    sensors: PointSensors | Callable[[Any], PointSensors],
    *,
    rank: int,
    recipe: Recipe,
    noise_std: float,
    seed: int,
    p_tol: float,
    engine: str = "numba",
    test_params: Sequence[float] = (),
    noise_draws: int = 1,
    min_ratio: float = 3.0,
    log: Callable[[str], None] = lambda s: None,
) -> StudyOutput:
    """Fit the ROMs of ``recipe``, choose what it leaves to the data, run its estimators on the reference
    runs' simulated sensor readings (on ``engine``, timed here) and score them.  ``sensors`` may be a
    function of the fitted models (a design on the POD basis)."""
    eng.check_engine(engine)
    design = sensors if callable(sensors) else None
    model = fit(train, rank, None if design else sensors, noise_std, recipe, seed=seed, engine=engine,
                sensor_design=design, log=log)
    return score_model(model, refs, train.params, train.dt, seed=seed, p_tol=p_tol, engine=engine,
                       test_params=test_params, noise_draws=noise_draws, min_ratio=min_ratio, log=log)


def score_model(model: Model, refs: References, train_params, dt: float, *, seed: int, p_tol: float,
                engine: str = "numba", test_params: Sequence[float] = (), noise_draws: int = 1,
                min_ratio: float = 3.0, log: Callable[[str], None] = lambda s: None) -> StudyOutput:
    """A twin experiment with a fitted ``model``: sensor readings simulated (seeded, the model's noise) from
    the reference runs' true fields, every estimator run on ``engine`` (timed here), each scored against
    the truth.  ``train_params`` and ``dt`` label the results (which p were trained on; time axis)."""
    timings = dict(model.timings)
    models, fp, lifts, sensors, recipe = model.models, model.params, model.lifts, model.sensors, model.recipe
    noise_std, rank = model.noise_std, models.robust.rank
    train_params = np.asarray(train_params, dtype=float)
    specs = recipe.estimators(models.polytopic.weights)
    ys = measurements(refs, sensors, noise_std, seed)
    timings["compile_s"] = eng.warmup(engine, specs)
    estimates, secs = {}, {}
    for s in specs:
        t0 = time.perf_counter()
        estimates |= pipeline.run(fp, ys, [s], p_true=refs.p, engine=engine)
        secs[s.id] = time.perf_counter() - t0
    timings["estimators_s"] = secs
    log("estimators run in " + ", ".join(f"{LABELS[k]} {v:.2f} s" for k, v in secs.items())
        + f" ({refs.n_runs} runs x {refs.n_steps} steps each, {engine} engine)")
    U = models.robust.U
    stats = reference_stats(refs, U, lifts)
    errs = estimate_errors(stats, estimates)
    rows = summarize(errs, estimates, refs.p, dt, p_tol, sensors.n_meas, models.polytopic.p_range)
    series = _series(refs, train_params, dt, errs, estimates, lifts, U, sensors, test_params)
    results = {
        "rows": rows,
        "timings": timings,
        "rom": {
            "rank": rank,
            "polytopic_fit": models.polytopic.fit_info,
            "singular_values": models.robust.singular_values.tolist(),
            "train_params": train_params.tolist(),
            "Q_trace_robust": float(np.trace(models.robust.Q)),
            "Q_trace_own_polytopic": float(np.trace(models.polytopic.Q)),
            "Q_trace_used_adaptive": float(np.trace(np.asarray(fp.adaptive.Q))),
            "eigen_angles": model_eigen_angles(models, fp, np.union1d(train_params, np.unique(refs.p))),
            "lift": {n: {"degree": lift.degree, "quadratic": lift.quadratic,
                         "loo_errors": {lift_label(*k): v for k, v in lift.loo_errors.items()},
                         "selection_notes": list(getattr(lift, "notes", ()))}
                     for n, lift in lifts.items()},
        },
        "sensors": list(sensors.indices),
        "identifiability": None if model.identifiability is None else model.identifiability.to_dict(),
    }
    if noise_draws > 1:
        t0 = time.perf_counter()
        results["noise_draws"] = noise_draw_robustness(
            fp, specs, refs, sensors, stats, noise_std=noise_std, seed=seed, n_draws=noise_draws,
            test_params=test_params, min_ratio=min_ratio, engine=engine,
        )
        timings["noise_draws_s"] = time.perf_counter() - t0
        log(f"{noise_draws} noise draws re-run in {timings['noise_draws_s']:.1f} s")
    return StudyOutput(results, series, errs, estimates)


def _series(refs, train_params, dt, errs, estimates, lifts, U, sensors, test_params):
    """The time series the figures are drawn from (estimators named by their display labels)."""
    import xarray as xr

    names = list(errs)
    p_vals = np.unique(refs.p)

    def by_p(a, reduce):
        return np.stack([reduce(a[refs.p == p], axis=0) for p in p_vals])

    first = [int(np.flatnonzero((refs.p == p) & (refs.ic == refs.ic.min()))[0]) for p in p_vals]
    final_est = np.stack([reconstruct(U, e.x[first, -1], e.p[first, -1], lifts.get(n)) for n, e in estimates.items()])
    tavg = {part: [np.stack([by_p(metrics.time_average(errs[n], part), f) for n in names]) for f in (np.mean, np.std)]
            for part in ("all", "second_half")}
    return xr.Dataset(
        {
            "rel_mse_mean": (("estimator", "p", "time"), np.stack([by_p(errs[n], np.mean) for n in names])),
            "rel_mse_std": (("estimator", "p", "time"), np.stack([by_p(errs[n], np.std) for n in names])),
            "p_hat_mean": (("adaptive", "p", "time"), np.stack([by_p(estimates[n].p, np.mean) for n in ADAPTIVE_IDS])),
            "p_hat_std": (("adaptive", "p", "time"), np.stack([by_p(estimates[n].p, np.std) for n in ADAPTIVE_IDS])),
            "final_truth": (("p", "space"), np.stack([refs.z(i)[-1] for i in first])),
            "final_estimate": (("filter", "p", "space"), final_est),
            "tavg_mean_all": (("estimator", "p"), tavg["all"][0]),
            "tavg_std_all": (("estimator", "p"), tavg["all"][1]),
            "tavg_mean_second_half": (("estimator", "p"), tavg["second_half"][0]),
            "tavg_std_second_half": (("estimator", "p"), tavg["second_half"][1]),
            "is_test": (("p",), np.isin(p_vals, np.asarray(test_params))),
            "is_train": (("p",), np.isin(p_vals, train_params)),
            "sensor_index": (("sensor",), np.asarray(sensors.indices)),
        },
        coords={
            "estimator": [LABELS.get(n, n) for n in names],
            "adaptive": [LABELS[n] for n in ADAPTIVE_IDS],
            "filter": [LABELS[n] for n in estimates],
            "p": p_vals,
            "time": np.arange(refs.n_steps) * dt,
        },
        attrs={"dt": dt, "n_initial_conditions": int(len(np.unique(refs.ic)))},
    )


def estimate_study(study, train: TrajectorySet, refs: References, sensors, engine: str = "numba",
                   log: Callable[[str], None] = lambda s: None) -> StudyOutput:
    """:func:`estimate_and_score` with every choice taken from a study config (``rank``, ``recipe``,
    ``noise_std``, ``seed``, ``p_tol``, ``test_params``, ``noise_draws``, ``expected_min_error_ratio``)."""
    return estimate_and_score(
        train, refs, sensors, rank=study.rank, recipe=study.recipe, noise_std=study.noise_std, seed=study.seed,
        p_tol=study.p_tol, engine=engine, test_params=study.test_params, noise_draws=study.noise_draws,
        min_ratio=study.expected_min_error_ratio, log=log,
    )


def finish_study(
    study,
    out: Path,
    res: StudyOutput,
    series,
    *,
    t_start: float,
    data_s: float,
    data_cached: bool,
    figures_fn: Callable[[Path, Path], object] | None,
    summary_fn: Callable[[dict], str],
    extra: Mapping | None = None,
    engine: str = "numba",
    log: Callable[[str], None] = print,
) -> dict:
    """The common end of every study: check the claims, write ``results.json`` and ``series.nc``,
    draw the figures from ``series.nc`` (``figures_fn(series_path, figures_dir)``, skipped when
    ``None``), then write everything again with the timings and ``summary_fn(results)``."""
    results = {
        "study": study.name,
        "config": study.to_dict(),
        "environment": environment(engine),
        **res.results,
        "claims": claims(res.results["rows"], study.test_params, study.expected_min_error_ratio,
                         study.expected_max_param_error, getattr(study, "expected_max_known_p_ratio", None)),
        **dict(extra or {}),
        "timings": {**res.results["timings"], "data_s": data_s, "data_cached": data_cached},
    }
    write_results(out, results, series, "")  # series first: figures read it
    if figures_fn is not None:
        t0 = time.perf_counter()
        figures_fn(out / "series.nc", out / "figures")
        results["timings"]["figures_s"] = time.perf_counter() - t0
    results["timings"]["total_s"] = time.perf_counter() - t_start
    write_results(out, results, series, summary_fn(results))
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results
