"""Running a whole estimation study and writing its results folder.

A study (Burgers, cylinder, ...) supplies training trajectories and reference
runs; :func:`estimate_and_score` fits the ROMs, simulates the sensors, runs the
four estimators and computes every metric; :func:`write_results` writes

* ``results.json`` — every number, the config and the tuning;
* ``series.nc`` — the time series the figures are drawn from (netCDF);
* ``summary.md`` — the numbers as tables, and which claims hold.

Figures are drawn by :mod:`dualest.plots` from ``series.nc`` alone.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from . import __version__, fast_rom, metrics, pipeline
from .data import TrajectorySet, atomic_write_text
from .errors import ConfigError, OutputExistsError
from .rom import POWER_GRID, lift_label
from .sensors import PointSensors, noisy_measurements

ADAPTIVE = ("apROM-jKF", "apROM-mKF")


@dataclass(frozen=True)
class References:
    """Reference runs, each a window of a longer trajectory (views, never copies).

    Run ``i`` is ``trajectories[run_traj[i], start[i] : start[i] + n_steps]``
    (time, space), at parameter ``traj_params[run_traj[i]]``, and is initial
    condition number ``ic[i]`` of that parameter.
    """

    trajectories: np.ndarray  # (n_traj, time, space)
    traj_params: np.ndarray  # (n_traj,)
    run_traj: np.ndarray  # (batch,)
    start: np.ndarray  # (batch,)
    ic: np.ndarray  # (batch,)
    n_steps: int

    def __post_init__(self):
        T = self.trajectories.shape[1]
        if np.any(np.asarray(self.start) + self.n_steps > T) or np.any(np.asarray(self.start) < 0):
            raise ValueError(f"reference windows exceed the {T} snapshots of the trajectories")

    @property
    def n_runs(self) -> int:
        return len(self.run_traj)

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.traj_params)[np.asarray(self.run_traj)]

    def z(self, i: int) -> np.ndarray:
        s = int(self.start[i])
        return self.trajectories[int(self.run_traj[i]), s : s + self.n_steps]


@dataclass
class StudyOutput:
    results: dict
    series: Any  # xarray.Dataset


def measurements(refs: References, sensors: PointSensors, std: float, seed: int, draw: int = 0) -> np.ndarray:
    """Noisy sensor readings of every reference run, each seeded by (seed, p index, ic) for
    ``draw = 0`` (the study's measurements) and by (seed, p index, ic, draw) for the extra
    noise draws of :func:`noise_draw_robustness`."""
    p_vals = np.unique(refs.p)
    ys = [
        noisy_measurements(
            refs.z(i), sensors, std,
            np.random.SeedSequence([seed, int(np.searchsorted(p_vals, p)), int(j)] + ([int(draw)] if draw else [])),
        )
        for i, (p, j) in enumerate(zip(refs.p, refs.ic))
    ]
    return np.stack(ys)


def noise_draw_robustness(
    models, fp, tuning, refs: References, sensors: PointSensors, stats: "pipeline.ReferenceStats", *,
    noise_std: float, seed: int, n_draws: int, test_params: Sequence[float], min_ratio: float,
) -> dict:
    """The study's targets re-evaluated over ``n_draws`` independent draws of the sensor noise.

    Draw 0 is the study's own measurements; draws 1.. use the seeds (seed, p index, ic, draw).
    The per-draw error ratio rROM-KF / estimator (second-half time average, mean over the initial
    conditions) is one sample of a random variable: this gives its spread (min, median, max over
    draws), the fraction of draws that reach ``min_ratio``, and the *pooled* ratio (mean error over
    all draws and initial conditions), the better estimate of the expected errors' ratio.
    The errors come from ``stats`` (:func:`dualest.pipeline.reference_stats` of ``refs``: formed once
    for all draws, with the reconstruction lifts if any); the draws run on the compiled engine (:func:`dualest.fast.run_estimators`, equal to the JAX
    estimators to ~1e-9, ``tests/test_fast.py``), several times faster than ``vmap`` here.
    """
    from . import fast

    p_vals = [float(p) for p in test_params]
    names = ["rROM-KF", *ADAPTIVE, "apROM-KF (true p)"]
    err = {n: [] for n in names}  # per draw: (n_p,) second-half mean over ICs
    perr = {n: [] for n in ADAPTIVE}  # per draw: (n_p,) max |p_final - p|
    for d in range(n_draws):
        ys = measurements(refs, sensors, noise_std, seed, draw=d)
        run = fast.run_estimators(models, fp, tuning, ys, refs.p)
        errs = pipeline.estimate_errors(stats, run.estimates)
        for n in names:
            h = metrics.time_average(errs[n], "second_half")
            err[n].append([h[refs.p == p].mean() for p in p_vals])
        for n in ADAPTIVE:
            pf = run.estimates[n].p[:, -1]
            perr[n].append([np.abs(pf[refs.p == p] - p).max() for p in p_vals])
    err = {n: np.asarray(v) for n, v in err.items()}
    rob = err["rROM-KF"]
    rows = []
    for n in names[1:]:
        ratio = rob / err[n]
        pooled = rob.mean(0) / err[n].mean(0)
        for j, p in enumerate(p_vals):
            row = {
                "estimator": n,
                "p": p,
                "ratio_pooled": float(pooled[j]),
                "ratio_min": float(ratio[:, j].min()),
                "ratio_median": float(np.median(ratio[:, j])),
                "ratio_max": float(ratio[:, j].max()),
                "fraction_ratio_ok": float(np.mean(ratio[:, j] >= min_ratio)),
            }
            if n in perr:
                row["p_final_abs_error_max"] = float(np.max(np.asarray(perr[n])[:, j]))
            rows.append(row)
    return {"n_draws": n_draws, "rows": rows,
            "rrom_error_pooled": {f"{p:g}": float(v) for p, v in zip(p_vals, rob.mean(0))}}


def robustness_markdown(rob: dict, min_ratio: float, label: str = "p") -> list[str]:
    """summary.md section for :func:`noise_draw_robustness`'s result."""
    L = ["", f"## Robustness to the noise draw ({rob['n_draws']} independent draws of the sensor noise, "
         "the study's own is draw 0)", "",
         "The targets above are judged on one draw of the noise; the ratio is a random variable. Per test "
         f"{label}: the pooled ratio (mean rROM-KF error over all draws and initial conditions / the "
         "estimator's), its range and median over draws, the fraction of draws reaching "
         f"{min_ratio:g}x, and the largest final |{label}̂ - {label}| over all draws. `apROM-KF (true p)` is the "
         "known-parameter ceiling.", "",
         f"| estimator | {label} | pooled ratio | min / median / max over draws | draws >= {min_ratio:g}x | "
         f"max abs {label} error |", "|---|---|---|---|---|---|"]
    for r in rob["rows"]:
        pe = f"{r['p_final_abs_error_max']:.2f}" if "p_final_abs_error_max" in r else "(known)"
        L.append(f"| {r['estimator']} | {r['p']:g} | {r['ratio_pooled']:.1f} | {r['ratio_min']:.1f} / "
                 f"{r['ratio_median']:.1f} / {r['ratio_max']:.1f} | {r['fraction_ratio_ok']:.0%} | {pe} |")
    return L


def estimate_and_score(
    train: TrajectorySet,
    refs: References,
    sensors: PointSensors | Callable[[Any], PointSensors],
    *,
    rank: int,
    noise_std: float,
    seed: int,
    tuning: pipeline.Tuning,
    p_tol: float,
    local_rank: int | None = None,
    weights: str = "softmax",
    weight_kwargs: Mapping | None = None,
    local_fit: str = "dmd",
    degree: int = 1,
    ridge: float | str = "loo",
    param_power: float | str = 1.0,
    test_params: Sequence[float] = (),
    noise_draws: int = 1,
    min_ratio: float = 3.0,
    log: Callable[[str], None] = lambda s: None,
) -> StudyOutput:
    import xarray as xr

    from threadpoolctl import threadpool_limits

    timings = {}
    t0 = time.perf_counter()
    if param_power == "loo" and not (local_fit == "joint" and ridge == "loo-filter"):
        raise ConfigError("param_power='loo' is chosen with the ridge by leave-one-out filter error: "
                          f"it needs local_fit='joint' and ridge='loo-filter', got {local_fit!r} and {ridge!r}")
    weight_kwargs = dict(weight_kwargs or {}) | ({} if param_power == "loo" else {"power": param_power})
    # One BLAS thread for the SVDs: on a loaded 2-core machine, OpenBLAS's spinning
    # worker threads competing with XLA's made the fit 5-20x slower (measured).
    with threadpool_limits(1, user_api="blas"):
        models = fast_rom.fit_models(
            train, rank, local_rank, weights, weight_kwargs, local_fit=local_fit, degree=degree,
            ridge="loo" if ridge == "loo-filter" else ridge,
        )
    timings["fit_roms_s"] = time.perf_counter() - t0
    log(f"ROMs fitted in {timings['fit_roms_s']:.2f} s (r = {rank}, {len(train.params)} local models)")
    if callable(sensors):  # designed from the fitted models (e.g. D-optimal on the POD basis)
        t0 = time.perf_counter()
        sensors = sensors(models)
        timings["sensor_design_s"] = time.perf_counter() - t0
    fp = pipeline.filter_params(models, train, sensors, noise_std, tuning)
    if ridge == "loo-filter" and local_fit == "joint":  # (param_power "loo" implies both)
        t0 = time.perf_counter()
        models = pipeline.refit_by_filter(models, train, sensors, fp, noise_std, seed,
                                          powers=POWER_GRID if param_power == "loo" else None)
        fp = pipeline.filter_params(models, train, sensors, noise_std, tuning)
        timings["ridge_by_filter_s"] = time.perf_counter() - t0
        log(f"ridge by leave-one-out filter error: {models.polytopic.fit_info['ridge']:.2g} "
            f"(one-step criterion: {models.polytopic.fit_info['loo_one_step_ridge']:.2g}), parameter coordinate "
            f"power {models.polytopic.power:g} in {timings['ridge_by_filter_s']:.1f} s")
    t0 = time.perf_counter()
    lifts = pipeline.fit_lifts(models, train, fp, tuning)
    if lifts:
        timings["fit_lifts_s"] = time.perf_counter() - t0
        log(f"reconstruction lifts fitted in {timings['fit_lifts_s']:.2f} s")
    ys = measurements(refs, sensors, noise_std, seed)
    t0 = time.perf_counter()
    run = pipeline.run_estimators(models, fp, tuning, ys, refs.p)
    timings["estimators_s"] = run.seconds
    timings["compile_s"] = run.compile_seconds
    log(
        "estimators run in "
        + ", ".join(f"{k} {v:.2f} s" for k, v in run.seconds.items())
        + f" ({refs.n_runs} runs x {refs.n_steps} steps each; compile "
        + f"{sum(run.compile_seconds.values()):.1f} s in all)"
    )
    U = models.robust.U
    stats = pipeline.reference_stats(refs, U, lifts)
    errs = pipeline.estimate_errors(stats, run.estimates)
    rows = pipeline.summarize(errs, run.estimates, refs.p, train.dt, p_tol, sensors.n_meas)

    # ---- time series for the figures
    names = list(errs)
    p_vals = np.unique(refs.p)
    K = refs.n_steps

    def by_p(a, reduce):
        return np.stack([reduce(a[refs.p == p], axis=0) for p in p_vals])

    err_mean = np.stack([by_p(errs[n], np.mean) for n in names])
    err_std = np.stack([by_p(errs[n], np.std) for n in names])
    ph_mean = np.stack([by_p(run.estimates[n].p, np.mean) for n in ADAPTIVE])
    ph_std = np.stack([by_p(run.estimates[n].p, np.std) for n in ADAPTIVE])
    first = [int(np.flatnonzero((refs.p == p) & (refs.ic == refs.ic.min()))[0]) for p in p_vals]
    final_truth = np.stack([refs.z(i)[-1] for i in first])
    final_est = np.stack([pipeline.reconstruct(U, e.x[first, -1], e.p[first, -1], lifts.get(n))
                          for n, e in run.estimates.items()])
    tavg = {
        part: (
            np.stack([by_p(metrics.time_average(errs[n], part), np.mean) for n in names]),
            np.stack([by_p(metrics.time_average(errs[n], part), np.std) for n in names]),
        )
        for part in ("all", "second_half")
    }
    series = xr.Dataset(
        {
            "error_mean": (("estimator", "p", "time"), err_mean),
            "error_std": (("estimator", "p", "time"), err_std),
            "p_hat_mean": (("adaptive", "p", "time"), ph_mean),
            "p_hat_std": (("adaptive", "p", "time"), ph_std),
            "final_truth": (("p", "space"), final_truth),
            "final_estimate": (("filter", "p", "space"), final_est),
            "tavg_mean_all": (("estimator", "p"), tavg["all"][0]),
            "tavg_std_all": (("estimator", "p"), tavg["all"][1]),
            "tavg_mean_second_half": (("estimator", "p"), tavg["second_half"][0]),
            "tavg_std_second_half": (("estimator", "p"), tavg["second_half"][1]),
            "is_test": (("p",), np.isin(p_vals, np.asarray(test_params))),
            "is_train": (("p",), np.isin(p_vals, train.params)),
            "sensor_index": (("sensor",), np.asarray(sensors.indices)),
        },
        coords={
            "estimator": names,
            "adaptive": list(ADAPTIVE),
            "filter": list(run.estimates),
            "p": p_vals,
            "time": np.arange(K) * train.dt,
        },
        attrs={"dt": train.dt, "n_initial_conditions": int(len(np.unique(refs.ic)))},
    )
    results = {
        "rows": rows,
        "timings": timings,
        "rom": {
            "rank": rank,
            "local_rank": local_rank if local_rank is not None else rank,
            "polytopic_fit": models.polytopic.fit_info,
            "singular_values": models.robust.singular_values.tolist(),
            "train_params": train.params.tolist(),
            "Q_trace_robust": float(np.trace(models.robust.Q)),
            "Q_trace_own_polytopic": float(np.trace(models.polytopic.Q)),
            "Q_trace_used_adaptive": float(np.trace(np.asarray(fp.adaptive.Q))),
            "eigen_angles": model_eigen_angles(models, fp, np.union1d(train.params, np.unique(refs.p))),
            "lift": {n: {"degree": lift.degree, "quadratic": lift.quadratic,
                         "loo_errors": {lift_label(*k): v for k, v in lift.loo_errors.items()}}
                     for n, lift in lifts.items()},
        },
        "sensors": list(sensors.indices),
    }
    if noise_draws > 1:
        t0 = time.perf_counter()
        results["noise_draws"] = noise_draw_robustness(
            models, fp, tuning, refs, sensors, stats, noise_std=noise_std, seed=seed, n_draws=noise_draws,
            test_params=test_params, min_ratio=min_ratio,
        )
        timings["noise_draws_s"] = time.perf_counter() - t0
        log(f"{noise_draws} noise draws re-run in {timings['noise_draws_s']:.1f} s")
    return StudyOutput(results, series)


def eigen_angles(A) -> list[float]:
    """Angles (radians per step, in [0, pi], ascending) of the eigenvalues of ``A``, one per
    complex-conjugate pair: the oscillation frequencies a linear model carries."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    return np.sort(np.abs(np.angle(lam[lam.imag >= 0]))).tolist()


def model_eigen_angles(models, fp, params) -> dict:
    """:func:`eigen_angles` of the robust operator and of the polytopic ``A(p)`` at each of
    ``params``, to compare with the flow's frequencies (e.g. the shedding and its harmonics)."""
    A_p = np.asarray(fp.oracle(np.asarray(params, dtype=float)).A)
    return {"rROM": eigen_angles(models.robust.A), "apROM": {f"{p:g}": eigen_angles(A) for p, A in zip(params, A_p)}}


def estimate_study(study, train: TrajectorySet, refs: References, sensors,
                   log: Callable[[str], None] = lambda s: None) -> StudyOutput:
    """:func:`estimate_and_score` with every model and filter choice taken from a study config
    (the fields rank, noise_std, seed, noise_draws, tuning, p_tol, local_rank, weights, eps, local_fit,
    degree, ridge, param_power and test_params of e.g. ``BurgersStudy`` / ``CylinderStudy``)."""
    return estimate_and_score(
        train,
        refs,
        sensors,
        rank=study.rank,
        noise_std=study.noise_std,
        seed=study.seed,
        tuning=study.tuning,
        p_tol=study.p_tol,
        local_rank=study.local_rank,
        weights=study.weights,
        weight_kwargs={"eps": study.eps} if study.weights == "softmax" else {},
        local_fit=study.local_fit,
        degree=study.degree,
        ridge=study.ridge,
        param_power=study.param_power,
        test_params=study.test_params,
        noise_draws=study.noise_draws,
        min_ratio=study.expected_min_error_ratio,
        log=log,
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
    log: Callable[[str], None] = print,
) -> dict:
    """The common end of every study: check the claims, write ``results.json`` and ``series.nc``,
    draw the figures from ``series.nc`` (``figures_fn(series_path, figures_dir)``, skipped when
    ``None``), then write everything again with the timings and ``summary_fn(results)``."""
    results = {
        "study": study.name,
        "config": study.to_dict(),
        "environment": environment(),
        **res.results,
        "claims": claims(res.results["rows"], study.test_params, study.expected_min_error_ratio,
                         study.expected_max_param_error),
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


def claims(rows: list[dict], test_params: Sequence[float], min_ratio: float, max_param_error: float) -> list[dict]:
    """Check, per test parameter and adaptive estimator, the study's two targets."""
    table = {(r["estimator"], r["p"]): r for r in rows}
    out = []
    for p in test_params:
        rob = table[("rROM-KF", float(p))]["error_mean_second_half"]
        for name in ADAPTIVE:
            r = table[(name, float(p))]
            ratio = rob / r["error_mean_second_half"]
            out.append(
                {
                    "estimator": name,
                    "p": float(p),
                    "error_ratio_vs_rrom": ratio,
                    "ratio_ok": bool(ratio >= min_ratio),
                    "p_final_abs_error_max": r["p_final_abs_error_max"],
                    "param_ok": bool(r["p_final_abs_error_max"] <= max_param_error),
                }
            )
    return out


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Refuse to overwrite an existing results folder unless asked to."""
    out = Path(out)
    if (out / "results.json").exists() and not overwrite:
        raise OutputExistsError(
            f"{out} already holds results (results.json); pass --overwrite to replace them or choose another --out"
        )
    (out / "figures").mkdir(parents=True, exist_ok=True)
    return out


def environment() -> dict:
    import jax

    return {
        "dualest": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }


def write_results(out: Path, results: dict, series, summary_md: str) -> None:
    """Write series.nc (an xarray Dataset), results.json and summary.md, each atomically."""
    out = Path(out)
    tmp = out / ".series.nc.tmp"
    series.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, out / "series.nc")
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=_json_default))
    atomic_write_text(out / "summary.md", summary_md)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def fmt(x: float) -> str:
    return f"{x:.2e}" if np.isfinite(x) else str(x)


def summary_markdown(study, results: dict, *, title: str, description: str, label: str = "p",
                     bound_note: str = "") -> str:
    """summary.md of a study; ``study`` has train/test/all_params, p_tol, rank and the expected_* targets."""

    rows = results["rows"]
    table = {(r["estimator"], r["p"]): r for r in rows}
    names = ["rROM-KF", *ADAPTIVE, "apROM-KF (true p)", "lower bound"]
    if any(k[0] == "lifted bound" for k in table):
        names.append("lifted bound")
    L = [f"# {title}", "", description]
    L += ["", "## Time-averaged relative error (second half), mean ± std over initial conditions", ""]
    L.append(f"| {label} | set | " + " | ".join(names) + " |")
    L.append("|---|---|" + "---|" * len(names))
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        cells = [
            f"{fmt(table[(n, p)]['error_mean_second_half'])} ± {fmt(table[(n, p)]['error_std_second_half'])}"
            for n in names
        ]
        L.append(f"| {p:g} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "## Parameter estimate at the final time (mean ± std) and time to stay within "
          f"{study.p_tol} of the truth (max over initial conditions)", ""]
    L.append(f"| {label} | set | " + " | ".join(f"{n} {label}̂ | {n} time" for n in ADAPTIVE) + " |")
    L.append("|---|---|" + "---|---|" * len(ADAPTIVE))
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        cells = []
        for n in ADAPTIVE:
            r = table[(n, p)]
            cells.append(f"{r['p_final_mean']:.4f} ± {r['p_final_std']:.4f}")
            t = r["p_convergence_time_max"]
            cells.append(f"{t:.1f}" if np.isfinite(t) else "not within tol")
        L.append(f"| {p:g} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "## Targets on the test parameters", ""]
    L.append(
        f"Target: adaptive error (second half) at least {study.expected_min_error_ratio:g}x lower than "
        f"rROM-KF's, and every final p̂ within {study.expected_max_param_error} of the truth."
    )
    L += ["", f"| estimator | {label} | error ratio rROM/adaptive | ok | max abs p error | ok |", "|---|---|---|---|---|---|"]
    for c in results["claims"]:
        L.append(
            f"| {c['estimator']} | {c['p']:g} | {c['error_ratio_vs_rrom']:.2f} | {'yes' if c['ratio_ok'] else 'NO'} | "
            f"{c['p_final_abs_error_max']:.4f} | {'yes' if c['param_ok'] else 'NO'} |"
        )
    all_ok = all(c["ratio_ok"] and c["param_ok"] for c in results["claims"])
    L += ["", f"**All targets met: {'yes' if all_ok else 'no'}.**", ""]
    if "noise_draws" in results:
        L += robustness_markdown(results["noise_draws"], study.expected_min_error_ratio, label) + [""]
    L += ["## Where the paper's claims hold", ""] + _observations(study, table, label, bound_note)
    t = results["timings"]
    L += ["", "## Tuning (every choice, as run)", "", "```", json.dumps(results["config"]["tuning"], indent=1), "```"]
    L += ["", "## Timings", ""]
    data_note = "from cache" if t["data_cached"] else "simulated in %.1f s" % t["data_s"]
    L.append(
        f"data {data_note}; ROM fit {t['fit_roms_s']:.2f} s"
        + "; estimators " + ", ".join(f"{k} {v:.2f} s" for k, v in t["estimators_s"].items())
        + f" (+ compile {sum(t['compile_s'].values()):.1f} s)"
        + (f"; figures {t['figures_s']:.1f} s" if "figures_s" in t else "")
        + f"; total {t['total_s']:.1f} s (compile time included)."
    )
    return "\n".join(L) + "\n"


def _observations(study, table, label: str = "p", bound_note: str = "") -> list[str]:
    """Statements about where the claims hold, each derived from the numbers in ``table``."""
    L = []
    ratio = {
        (n, p): table[("rROM-KF", p)]["error_mean_second_half"] / table[(n, p)]["error_mean_second_half"]
        for n in ADAPTIVE
        for p in study.all_params
    }
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        parts = []
        for n in ADAPTIVE:
            r = table[(n, p)]
            ok = ratio[(n, p)] >= study.expected_min_error_ratio and r["p_final_abs_error_max"] <= study.p_tol
            parts.append(
                f"{n} error {ratio[(n, p)]:.2f}x lower than rROM-KF, max |{label}̂ - {label}| = "
                f"{r['p_final_abs_error_max']:.3f} ({'holds' if ok else 'does not hold'})"
            )
        L.append(f"- {label} = {p:g} ({kind}): " + "; ".join(parts) + ".")
    for n in ADAPTIVE:
        bad = [p for p in study.all_params if ratio[(n, p)] < study.expected_min_error_ratio]
        if bad:
            bound = ", ".join(
                f"{table[('rROM-KF', p)]['error_mean_second_half'] / table[('lower bound', p)]['error_mean_second_half']:.1f}x"
                for p in bad
            )
            L.append(
                f"- {n} does not beat rROM-KF by {study.expected_min_error_ratio:g}x at {label} = "
                + ", ".join(f"{p:g}" for p in bad)
                + f"; there even the projection lower bound of r = {study.rank} POD modes is only {bound} below "
                "rROM-KF's error" + (f" ({bound_note})" if bound_note else "")
                + (", the lifted projection at the true p " + ", ".join(
                    f"{table[('rROM-KF', p)]['error_mean_second_half'] / table[('lifted bound', p)]['error_mean_second_half']:.1f}x"
                    for p in bad) if all(("lifted bound", p) in table for p in bad) else "")
                + ", and the known-p KF on the same polytopic model (the best an adaptive filter on it can do) "
                + ", ".join(
                    f"{table[('rROM-KF', p)]['error_mean_second_half'] / table[('apROM-KF (true p)', p)]['error_mean_second_half']:.2f}x"
                    for p in bad
                )
                + "."
            )
        wander = [
            p
            for p in study.train_params
            if table[(n, p)]["p_final_abs_error_max"] > study.p_tol
            and ratio[(n, p)] >= study.expected_min_error_ratio
        ]
        if wander:
            L.append(
                f"- {n} at training {label} = " + ", ".join(f"{p:g}" for p in wander)
                + f": {label}̂ ends more than {study.p_tol} from the truth while the state error stays low. "
                "With eps = 1e-2 the softmax weights are flat on a plateau around each training value "
                "(A_r(p) is nearly piecewise constant), so p is identified only up to that plateau; between "
                "training values the weights switch within about 0.01 of the midpoint, which pins p̂ there."
            )
        conv = [table[(n, p)]["p_convergence_time_max"] for p in study.test_params]
        L.append(
            f"- {n}: time to stay within {study.p_tol} of the test {label} (max over initial conditions): "
            + ", ".join(f"{t:.1f}" for t in conv)
            + "."
        )
    return L
