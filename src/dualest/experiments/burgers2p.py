"""Two unknown parameters at once: the forced Burgers equation with the viscosity and the forcing
frequency independent (issue 17, ``dualest reproduce burgers-2p``).

``p = (p_nu, p_omega)`` in [0, 1]^2, ``nu = 0.01 + 0.09 p_nu`` and ``omega = (0.2 + 0.2 p_omega) pi``
(:func:`dualest.systems.burgers.coefficients`; the paper's Burgers moves both with one p).  Training
on a tensor grid of both (4 x 4 by default), tests at points inside the grid's cells, off every grid
line; each test point from ``n_initial_conditions`` phases of its limit cycle, as in the 1-parameter
study (:mod:`dualest.experiments.burgers`, whose data generation, cache and split this study shares).

The model: the polytopic ROM with multilinear weights on the tensor grid and the joint fit of degree
one in each component (bilinear: equal to the multilinear blend of the node operators), its ridge
chosen as the recommended preset chooses it, by the known-p filter's leave-one-node-out error over the
interior nodes (:func:`dualest.selection.refit_by_filter`); the recommended preset's filters
(training-mean state prior, the mKF's recurrent sensitivity); every reported variance of p includes the
model's own error in p per node and component (:func:`dualest.identifiability.vector_model_error`, blended
multilinearly: :func:`dualest.estimators.params.with_model_error`).  The preset's chosen parameter
coordinate is a scalar parameter's and is not used (p itself); the study scores the reconstruction the recipe
names (the preset's: the lift :func:`dualest.selection.fit_lifts` fits, its degree in both components chosen by
leave-one-node-out), and reports the POD reconstruction's ``U x`` errors beside it.

Targets (the issue's): at every test point, over the initial conditions, each component's final error
at most 0.01 of its range, the relative MSE (second half) at least 5x below rROM-KF's and within 1.5x of
the known-p KF's.  Identifiability per component: the Cramér-Rao bound of each component from the
Fisher information of the known-p KF's likelihood at the true p (:func:`dualest.identifiability.fisher_information`), and the
correlation of the two components' errors it implies (near +-1: the sensors see one combination).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import ConfigError
from ..tuning import Recipe, for_vector, recommended
from .burgers import BurgersStudy, load_or_generate, split

GRID = (0.0, 1 / 3, 2 / 3, 1.0)
TEST_POINTS = ((1 / 6, 1 / 6), (1 / 2, 1 / 2), (5 / 6, 5 / 6), (1 / 6, 5 / 6), (5 / 6, 1 / 6), (0.4, 0.6))


def vector_recommended() -> Recipe:
    """The recommended preset for a vector parameter (:func:`dualest.tuning.for_vector`): multilinear weights, the
    bilinear joint fit with its ridge by the known-p filter's leave-one-node-out error, p itself as the coordinate."""
    return for_vector(recommended())


def check_grid(train_params, test_params, names, min3: int = 2) -> None:
    """``train_params`` a full tensor grid of pairs (each once) with at least 3 values in ``min3`` of its components
    (an interior node for the leave-one-out ridge; :attr:`dualest.rom.joint.TrainingNodes.interior`), ``test_params``
    off it and inside its bounds; :class:`ConfigError` if not."""
    train = np.asarray(train_params, dtype=float)
    axes = [np.unique(train[:, j]) for j in range(2)]
    if len(train) != len(axes[0]) * len(axes[1]) or len({tuple(v) for v in train}) != len(train):
        raise ConfigError(f"train_params must be a full tensor grid of ({', '.join(names)}), each pair once")
    if sum(len(a) >= 3 for a in axes) < min3:
        raise ConfigError(f"the training grid needs at least 3 values in {'each component' if min3 == 2 else 'a component'} "
                          "(an interior node for the leave-one-out ridge)")
    test = np.asarray(test_params, dtype=float)
    if {tuple(v) for v in test} & {tuple(v) for v in train}:
        raise ConfigError("test_params must not repeat training parameters")
    if np.any((test < train.min(axis=0)) | (test > train.max(axis=0))):
        raise ConfigError(f"test_params {test.tolist()} must lie inside the training grid's bounds")


@dataclass(frozen=True)
class Burgers2pStudy(BurgersStudy):
    """Config of the two-parameter Burgers study: ``train_params`` and ``test_params`` are ``(p_nu, p_omega)`` pairs."""

    name: str = "burgers-2p"
    train_params: tuple = tuple((a, b) for a in GRID for b in GRID)
    test_params: tuple = TEST_POINTS
    recipe: Recipe = field(default_factory=vector_recommended)
    expected_max_known_p_ratio: float | None = 1.5
    model_error_in_p: bool = True  # add the model's own error in p per component to p_var (vector_model_error)
    param_names: ClassVar[tuple[str, ...]] = ("p_nu", "p_omega")

    def __post_init__(self):
        for what in ("train_params", "test_params"):
            pts = np.asarray(getattr(self, what), dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.all((pts >= 0) & (pts <= 1)):
                raise ConfigError(f"{what} must be (p_nu, p_omega) pairs in [0, 1]^2, got {getattr(self, what)}")
        check_grid(self.train_params, self.test_params, self.param_names)
        for name in ("n_train_snapshots", "n_steps", "n_initial_conditions", "rank", "n_sensors"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not isinstance(self.recipe, Recipe):
            raise ConfigError(f"recipe must be a dualest.tuning.Recipe, got {self.recipe!r}")
        object.__setattr__(self, "recipe", for_vector(self.recipe))
        if self.noise_draws != 1 or self.compare_presets:
            raise ConfigError("burgers-2p runs its own recipe on one noise draw")

    @classmethod
    def quick(cls) -> "Burgers2pStudy":
        """Tiny size for smoke tests: a 3 x 3 grid, two test points, short runs."""
        g = (0.0, 0.5, 1.0)
        return cls(name="burgers-2p-quick", train_params=tuple((a, b) for a in g for b in g),
                   test_params=((0.25, 0.75), (0.6, 0.3)), n_train_snapshots=401, n_steps=400,
                   n_initial_conditions=2, expected_max_param_error=0.05, p_tol=0.05)


def sensor_contrast(train, sensors, noise_std: float) -> list[float]:
    """Per component: how much the noise-free sensor readings differ between neighbouring training nodes along it
    (the rms difference over the readings, mean over the neighbour pairs), in units of the noise std.  Well above
    one, the system itself lets the sensors tell that component apart, whatever a model makes of it."""
    P = np.asarray(train.params)
    Y = train.snapshots[:, :, list(sensors.indices)]
    out = []
    for j in range(P.shape[1]):
        vals = np.unique(P[:, j])
        diffs = []
        for a, b in zip(vals[:-1], vals[1:]):
            for i in np.flatnonzero(P[:, j] == a):
                other = np.all(np.isclose(np.delete(P, j, axis=1), np.delete(P[i:i + 1], j, axis=1)), axis=1)
                k = np.flatnonzero(other & (P[:, j] == b))
                if k.size:
                    diffs.append(np.sqrt(np.mean((Y[i] - Y[k[0]]) ** 2)))
        out.append(float(np.mean(diffs) / noise_std))
    return out


def score(estimates: dict, errs: dict, p_true: np.ndarray, tests, p_range, study, tol=None,
          pooled: dict | None = None) -> tuple[list, list]:
    """Rows (estimator, test point) and the claims of the targets: each component's final error (worst run) within
    ``tol`` (per component, in units of its range; default ``study.expected_max_param_error`` for each), the
    relative MSE ratio to rROM-KF at least ``study.expected_min_error_ratio`` (the ``pooled`` ratio over noise
    draws, ``{(estimator, point): ratio}``, where given; else the study's own draw) and, where the study sets
    ``expected_max_known_p_ratio``, within that factor of the known-p KF's."""
    from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS
    from ..evaluate import metrics

    p_range = np.asarray(p_range, dtype=float)
    tol = np.full(p_range.shape, study.expected_max_param_error) if tol is None else np.asarray(tol, dtype=float)
    rows = []
    for pt in tests:
        runs = np.flatnonzero(np.all(np.isclose(p_true, pt), axis=1))
        for name, e in estimates.items():
            row = {"estimator": name, "p": [float(v) for v in pt],
                   "rel_mse_mean_second_half": float(metrics.time_average(errs[name][runs], "second_half").mean())}
            if name in ADAPTIVE_IDS + BASELINE_IDS:
                final = np.abs(e.p[runs, -1] - np.asarray(pt)) / p_range  # (runs, d)
                std = np.sqrt(e.p_var[runs, -1]) / p_range
                cover = metrics.interval_coverage(np.moveaxis(e.p[runs], -1, 0), np.moveaxis(e.p_var[runs], -1, 0),
                                                  np.asarray(pt)[:, None])  # (d, runs): second half
                row |= {"p_final_error_over_range_max": final.max(axis=0).tolist(),
                        "p_final_std_over_range_mean": std.mean(axis=0).tolist(),
                        "p_coverage_95": cover.mean(axis=1).tolist()}
            rows.append(row)
    table = {(r["estimator"], tuple(r["p"])): r for r in rows}
    claims = []
    max_known = study.expected_max_known_p_ratio
    for pt in tests:
        key = tuple(float(v) for v in pt)
        rob = table[("rrom-kf", key)]["rel_mse_mean_second_half"]
        known = table[("known-p-kf", key)]["rel_mse_mean_second_half"]
        for name in ADAPTIVE_IDS:
            r = table[(name, key)]
            per = np.asarray(r["p_final_error_over_range_max"])
            c = {"estimator": name, "p": list(key), "rel_mse_ratio_vs_rrom": rob / r["rel_mse_mean_second_half"],
                 "rel_mse_ratio_vs_known_p": r["rel_mse_mean_second_half"] / known,
                 "p_final_error_over_range_max": float(per.max()), "p_final_error_over_range": per.tolist(),
                 "p_final_abs_error": (per * p_range).tolist(), "p_tol_over_range": tol.tolist()}
            ratio = c["rel_mse_ratio_vs_rrom"]
            if pooled is not None:
                ratio = c["rel_mse_ratio_vs_rrom_pooled"] = float(pooled[(name, key)])
            c |= {"ratio_ok": bool(ratio >= study.expected_min_error_ratio), "param_ok": bool(np.all(per <= tol))}
            if max_known is not None:
                c["known_p_ok"] = bool(c["rel_mse_ratio_vs_known_p"] <= max_known)
            claims.append(c)
    return rows, claims


def run(study: Burgers2pStudy, out, cache_dir=None, overwrite=False, log=print, figures=True, engine="numba",
        n_jobs=None, client=None) -> dict:
    """Regenerate the two-parameter study into ``out``; returns the results dict."""
    from ..sensors import equally_spaced
    from ..study import prepare_out_dir

    t_start = _time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    t0 = _time.perf_counter()
    data, cached = load_or_generate(study, cache_dir, log, client=client)
    t_data = _time.perf_counter() - t0
    train, refs = split(study, data)
    return run_vector_study(study, out, train, refs, equally_spaced(study.solver.n, study.n_sensors),
                            t_start=t_start, data_s=t_data, data_cached=cached, log=log, figures=figures, engine=engine,
                            summary_fn=lambda results: summary_markdown(study, results))


def node_diagnostics(estimates: dict, errs: dict, p_true: np.ndarray, nodes) -> list[dict]:
    """At each training node (where the model needs no interpolation between nodes), from the reference runs there:
    rROM-KF's relative MSE (second half) over the known-p KF's, and each adaptive filter's final absolute error
    per component (worst run).  Set beside the test points', it tells the model's error between the nodes from
    the filters' and the readings' own limits."""
    from ..estimators.spec import ADAPTIVE_IDS
    from ..evaluate import metrics

    out = []
    for node in np.asarray(nodes, dtype=float):
        runs = np.flatnonzero(np.all(np.isclose(p_true, node), axis=1))
        if not runs.size:
            continue
        h = {n: float(metrics.time_average(errs[n][runs], "second_half").mean()) for n in ("rrom-kf", "known-p-kf")}
        out.append({"p": node.tolist(), "rrom_over_known_p": h["rrom-kf"] / h["known-p-kf"],
                    "p_final_abs_error": {n: np.abs(estimates[n].p[runs, -1] - node).max(axis=0).tolist()
                                          for n in ADAPTIVE_IDS}})
    return out


def run_vector_study(study, out: Path, train, refs, sensors, *, t_start: float, data_s: float, data_cached: bool,
                     log=print, figures: bool = True, summary_fn, tol=None, extra: dict | None = None,
                     series_extra: dict | None = None, figures_fn=None, engine: str = "numba") -> dict:
    """The body of a two-parameter study on its training set and reference runs: fit the ROMs, run the recipe's
    estimators on ``engine``, score them (:func:`score`, with ``tol``; the ratio target pooled over
    ``study.noise_draws`` draws of the sensor noise when there are more than one), the identifiability at every
    test point, ``series.nc``, the figures (:func:`dualest.plots.two_param_figures`) and ``summary_fn(results)``.
    ``sensors``: a :class:`~dualest.sensors.PointSensors` or a function of the fitted models returning one
    (a design on their POD basis); ``extra``: more entries of the results (a function of the sensors, or a dict);
    ``series_extra``: more variables of ``series.nc``; ``figures_fn(series_path, folder)`` replaces the figures."""
    import xarray as xr

    from .. import pipeline, plots, selection
    from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS, LABELS
    from ..identifiability import vector_model_error
    from ..evaluate import metrics
    from ..evaluate.scoring import estimate_errors, reconstruct, reference_stats
    from ..rom import lift_label
    from ..study.io import environment, write_results
    from ..identifiability import component_identifiability, fisher_information
    from ..study.robustness import measurements, noise_draw_robustness

    t0 = _time.perf_counter()
    models = pipeline.fit_roms(train, study.rank, study.recipe.rom)
    if callable(sensors):
        sensors = sensors(models)
    fp = pipeline.filter_params(models, train, sensors, study.noise_std, study.recipe.tuning)
    t_fit = _time.perf_counter() - t0
    selections = {}
    if study.recipe.rom.ridge_by_filter:  # the known-p filter's leave-one-node-out error chooses the ridge
        t0 = _time.perf_counter()
        one_step = models.polytopic.fit_info.get("ridge")
        models = selection.refit_by_filter(models, train, sensors, fp, study.noise_std, study.recipe.rom, study.seed,
                                           engine=engine, process_noise=study.recipe.tuning.process_noise)
        fp = pipeline.filter_params(models, train, sensors, study.noise_std, study.recipe.tuning)
        selections["ridge_by_filter_s"] = _time.perf_counter() - t0
        log(f"ridge by leave-one-out filter error: {models.polytopic.fit_info['ridge']:.3g} (one-step: "
            f"{one_step:.3g}) in {selections['ridge_by_filter_s']:.1f} s")
    if study.model_error_in_p:  # the model's own error in p per node and component, added to every p_var
        err = vector_model_error(models, train, sensors, fp, study.noise_std, study.seed)
        fp = fp._replace(p_model_var=err["var"])
        selections["model_error_s"] = err["seconds"]
        selections["p_model_std"] = np.sqrt(err["var"]).tolist()
        log("the model's own error in p (std per component) at the held-out nodes: " + "; ".join(
            "(" + ", ".join(f"{v:.3g}" for v in np.sqrt(row)) + ")" for row in err["var"][err["held_out"]])
            + f" in {err['seconds']:.1f} s")
    if study.recipe.tuning.parameter.changes:  # as model.fit: the change test's null and p's calibration
        t0 = _time.perf_counter()
        fp, line = selection.with_change_null(models, train, sensors, fp, study.noise_std, study.recipe.tuning,
                                              study.seed, engine)
        selections["change_scale_s"] = _time.perf_counter() - t0
        log(f"{line} ({selections['change_scale_s']:.2f} s)")
    t0 = _time.perf_counter()
    lifts = selection.fit_lifts(models, train, fp, study.recipe.tuning.reconstruction)
    if lifts:
        selections["fit_lifts_s"] = _time.perf_counter() - t0
        log(f"reconstruction lifts fitted in {selections['fit_lifts_s']:.2f} s: " + ", ".join(
            f"{n} degree {lf.label}" for n, lf in lifts.items()))
    t_fit += sum(v for k, v in selections.items() if k.endswith("_s"))
    weights = models.polytopic.weights
    specs = study.recipe.estimators(weights)
    ys = measurements(refs, sensors, study.noise_std, study.seed)
    t0 = _time.perf_counter()
    estimates = pipeline.run(fp, ys, specs, p_true=refs.p, engine=engine)
    t_est = _time.perf_counter() - t0
    log(f"estimators run in {t_est:.1f} s ({refs.n_runs} runs x {refs.n_steps} steps)")
    U = models.robust.U
    stats = reference_stats(refs, U, lifts)
    errs = estimate_errors(stats, estimates)
    # the POD reconstruction's errors from the same projections (the lifts' parts unused)
    errs_pod = estimate_errors(stats._replace(zb={}, lifts={}, grams={}), estimates)
    lo, hi = models.polytopic.p_range
    p_range = hi - lo
    tests = [tuple(float(v) for v in pt) for pt in study.test_params]
    robustness, pooled, t_draws = None, None, 0.0
    if study.noise_draws > 1:
        t0 = _time.perf_counter()
        robustness = noise_draw_robustness(fp, specs, refs, sensors, stats, noise_std=study.noise_std,
                                           seed=study.seed, n_draws=study.noise_draws, test_params=tests,
                                           min_ratio=study.expected_min_error_ratio, engine=engine)
        pooled = {(r["estimator"], tuple(r["p"])): r["ratio_pooled"] for r in robustness["rows"]}
        t_draws = _time.perf_counter() - t0
        log(f"{study.noise_draws} noise draws in {t_draws:.1f} s")
    rows, claims = score(estimates, errs, refs.p, tests, p_range, study, tol, pooled)
    if lifts:
        for row in rows:
            runs = np.flatnonzero(np.all(np.isclose(refs.p, row["p"]), axis=1))
            row["rel_mse_pod_mean_second_half"] = float(
                metrics.time_average(errs_pod[row["estimator"]][runs], "second_half").mean())
    nodes = node_diagnostics(estimates, errs, refs.p, models.polytopic.params)
    t0 = _time.perf_counter()
    test_runs = np.flatnonzero([tuple(float(v) for v in p) in set(tests) for p in refs.p])
    info = fisher_information(fp.adaptive, weights, refs.p[test_runs], ys[test_runs])
    ident = {"per_point": [], "sensor_contrast": sensor_contrast(train, sensors, study.noise_std), "seconds": 0.0}
    for pt in tests:
        sel = np.all(np.isclose(refs.p[test_runs], pt), axis=1)
        ident["per_point"].append({"p": list(pt), **component_identifiability(info[sel], p_range)})
    ident["seconds"] = _time.perf_counter() - t0
    log(f"identifiability (Fisher information of the known-p KF) in {ident['seconds']:.1f} s")
    # The series the figures are drawn from: means over the initial conditions per test point.
    est_ids = [s.id for s in specs]
    p_ids = [i for i in est_ids if i in ADAPTIVE_IDS + BASELINE_IDS]
    by_pt = [np.flatnonzero(np.all(np.isclose(refs.p, pt), axis=1)) for pt in tests]
    names = est_ids + [b for b in ("lower bound", "lifted bound") if b in errs]
    first = [int(r[0]) for r in by_pt]  # the first initial condition at each test point: its final state
    series = xr.Dataset(
        {
            # the final fields in single precision: drawn, not scored (a production cylinder field is 36,368 values)
            "final_truth": (("point", "space"), np.stack([refs.z(i)[-1] for i in first]).astype(np.float32)),
            "final_estimate": (("filter", "point", "space"), np.stack(
                [reconstruct(U, e.x[first, -1], e.p[first, -1], lifts.get(n)) for n, e in estimates.items()]
            ).astype(np.float32)),
            "sensor_index": (("sensor",), np.asarray(sensors.indices)),
            "rel_mse_mean": (("estimator", "point", "time"),
                             np.stack([np.stack([errs[n][r].mean(axis=0) for r in by_pt]) for n in names])),
            "p_hat": (("adaptive", "point", "ic", "time", "component"),
                      np.stack([np.stack([estimates[n].p[r] for r in by_pt]) for n in p_ids])),
            "p_std": (("adaptive", "point", "ic", "time", "component"),
                      np.stack([np.stack([np.sqrt(estimates[n].p_var[r]) for r in by_pt]) for n in p_ids])),
            "p_true": (("point", "component"), np.asarray(tests)),
            "train_params": (("node", "component"), np.asarray(models.polytopic.params)),
        },
        coords={"estimator": [LABELS.get(n, n) for n in names], "adaptive": [LABELS[n] for n in p_ids],
                "filter": [LABELS.get(n, n) for n in estimates],
                "component": list(study.param_names), "time": np.arange(refs.n_steps) * train.dt,
                "point": [f"({a:.3g}, {b:.3g})" for a, b in tests]},
    )
    results = {
        "study": study.name,
        "config": study.to_dict(),
        "environment": environment(engine),
        "rows": rows,
        "claims": claims,
        "identifiability": ident,
        "training_nodes": nodes,
        "lift": {n: {"degree": lf.degree, "quadratic": lf.quadratic,
                     "loo_errors": {lift_label(*k): v for k, v in lf.loo_errors.items()},
                     "selection_notes": list(lf.notes)} for n, lf in lifts.items()},
        "rom": {"rank": study.rank, "polytopic_fit": models.polytopic.fit_info,
                "train_params": np.asarray(models.polytopic.params).tolist(),
                "p_model_std": selections.get("p_model_std")},
        "sensors": list(sensors.indices),
        **({"noise_draw_robustness": robustness} if robustness is not None else {}),
        **((extra(sensors) if callable(extra) else extra) or {}),
        "timings": {"data_s": data_s, "data_cached": data_cached, "fit_s": t_fit, "estimators_s": t_est,
                    **{k: v for k, v in selections.items() if k.endswith("_s")},
                    **({"noise_draws_s": t_draws} if robustness is not None else {})},
    }
    for k, v in (series_extra or {}).items():
        series[k] = v
    write_results(out, results, series, "")
    if figures:
        t0 = _time.perf_counter()
        (figures_fn or plots.two_param_figures)(out / "series.nc", out / "figures")
        results["timings"]["figures_s"] = _time.perf_counter() - t0
    results["timings"]["total_s"] = _time.perf_counter() - t_start
    write_results(out, results, series, summary_fn(results))
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results


def _ridge_text(fit: dict) -> str:
    """How the joint fit's ridge was set, for a summary."""
    ridge = fit.get("ridge", float("nan"))
    if fit.get("ridge_criterion") == "loo-filter":
        return (f"ridge {ridge:.3g} by the known-p filter's leave-one-node-out error; the one-step leave-one-out "
                f"error's choice {fit.get('loo_one_step_ridge', float('nan')):.3g}")
    if "loo_one_step_error" in fit:
        return f"ridge {ridge:.3g} by the one-step leave-one-out error"
    return f"ridge {ridge:.3g}, fixed"


def _noise_text(fit: dict) -> str:
    """The polytopic filters' process-noise scale, for a summary."""
    if "process_noise_scale" not in fit:
        return "the recommended filters"
    how = fit.get("process_noise_scale_kept", "by the same error")
    return (f"the recommended filters (their process noise the robust ROM's residual covariance x "
            f"{fit['process_noise_scale']:.3g}, {how}: dualest.tuning.ProcessNoise)")


def _reconstruction_text(results: dict) -> str:
    """Which reconstruction the errors score, for a summary."""
    lifts = results.get("lift") or {}
    if not lifts:
        return "POD reconstruction"
    def what(lf):
        return f"degree {lf['degree']}" + (" with the quadratic features" if lf["quadratic"] else "")
    ad = lifts.get("jkf") or next(iter(lifts.values()))
    rob = lifts.get("rrom-kf")
    return ("lifted reconstruction (the parameter estimators' lift " + what(ad)
            + (f", rROM-KF's {what(rob)}" if rob else "") + "; the POD reconstruction's errors in results.json)")


def _model_error_text(results: dict, names) -> str:
    """The model's own error in p the reported variances include, for a summary ("" where not measured)."""
    std = results["rom"].get("p_model_std")
    if std is None:
        return " The reported variances of p are the filters' own (the model's error in p not added)."
    std = np.asarray(std)
    return (" Every reported variance of p includes the model's own error in p (the left-out fit's likelihood "
            "minimiser at each held-out node, blended multilinearly), its std at the nodes: "
            + ", ".join(f"{n} {std[:, j].min():.3g} to {std[:, j].max():.3g}" for j, n in enumerate(names)) + ".")


def summary_markdown(study: Burgers2pStudy, results: dict) -> str:
    """The study's summary: what was run, the targets per test point, identifiability per component."""
    from ..estimators.spec import LABELS
    from ..study.report import claim_ok

    def pt(p):
        return f"({p[0]:.3g}, {p[1]:.3g})"

    lines = [f"# Two-parameter Burgers study: `{study.name}`", "",
             f"Forced Burgers, n = {study.solver.n}, dt = {study.solver.dt}; p = (p_nu, p_omega) in [0, 1]^2, "
             f"nu = {study.solver.nu1:g} + {study.solver.nu2 - study.solver.nu1:g} p_nu, omega = "
             f"({study.solver.omega1 / np.pi:g} + {(study.solver.omega2 - study.solver.omega1) / np.pi:g} p_omega) pi. "
             f"Training on the {len(np.unique(np.asarray(study.train_params)[:, 0]))} x "
             f"{len(np.unique(np.asarray(study.train_params)[:, 1]))} grid of both ({study.n_train_snapshots} "
             f"snapshots each), r = {study.rank}, {study.n_sensors} point sensors, noise std {study.noise_std}; "
             f"{study.n_initial_conditions} initial conditions x {study.n_steps} steps per test point. Model: "
             f"multilinear weights, bilinear joint fit ({_ridge_text(results['rom']['polytopic_fit'])}), "
             f"{_noise_text(results['rom']['polytopic_fit'])}, {_reconstruction_text(results)}; {results['environment'].get('engine', '')} engine. Estimates "
             "start at the grid's centre." + _model_error_text(results, study.param_names), "",
             f"Targets: each component's final error <= {study.expected_max_param_error:g} of its range (worst "
             f"initial condition), relative MSE (second half) >= {study.expected_min_error_ratio:g}x below rROM-KF "
             f"and <= {study.expected_max_known_p_ratio:g}x the known-p KF's.", "",
             "| estimator | test p | final error / range (worst) | rROM-KF / estimator | rROM-KF / known-p KF "
             "(ceiling) | estimator / known-p KF | met |", "|---|---|---|---|---|---|---|"]
    for c in results["claims"]:
        ok = claim_ok(c)
        ceiling = c["rel_mse_ratio_vs_rrom"] * c["rel_mse_ratio_vs_known_p"]
        lines.append(f"| {LABELS[c['estimator']]} | {pt(c['p'])} | {c['p_final_error_over_range_max']:.4f} | "
                     f"{c['rel_mse_ratio_vs_rrom']:.2f} | {ceiling:.2f} | {c['rel_mse_ratio_vs_known_p']:.3f} | "
                     f"{'yes' if ok else 'NO'} |")
    met = sum(map(claim_ok, results["claims"]))
    lines += ["", f"{met} of {len(results['claims'])} targets met.", "",
              "Per component (jKF; mKF; MMKF): final error / range, worst initial condition, the final reported "
              "std / range (mean; the model's own error in p included) and the coverage of the 95% interval over the "
              "second half (mean over the initial conditions).", "", "| test p | estimator | p_nu error | p_omega "
              "error | p_nu std | p_omega std | p_nu coverage | p_omega coverage |", "|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        if "p_final_error_over_range_max" in r:
            e, s = r["p_final_error_over_range_max"], r["p_final_std_over_range_mean"]
            cov = r.get("p_coverage_95", [float("nan")] * 2)
            lines.append(f"| {pt(r['p'])} | {LABELS[r['estimator']]} | {e[0]:.4f} | {e[1]:.4f} | {s[0]:.4f} | "
                         f"{s[1]:.4f} | {100 * cov[0]:.0f}% | {100 * cov[1]:.0f}% |")
    lines += ["", "Identifiability per component: the Cramér-Rao standard deviation of each component from the "
              "known-p KF's Fisher information at the true p (median over the initial conditions, in units of the "
              "range), and the correlation of the two components' errors it implies.", "",
              "| test p | p_nu CRB std / range | p_omega CRB std / range | correlation |", "|---|---|---|---|"]
    for r in results["identifiability"]["per_point"]:
        s = r["crb_std_over_range"]
        lines.append(f"| {pt(r['p'])} | {s[0]:.2e} | {s[1]:.2e} | {r['correlation']:+.2f} |")
    contrast = results["identifiability"]["sensor_contrast"]
    worst = [max(r["crb_std_over_range"][j] for r in results["identifiability"]["per_point"]) for j in range(2)]
    best = [min(r["crb_std_over_range"][j] for r in results["identifiability"]["per_point"]) for j in range(2)]
    lines += ["", "What the sensors can tell: between neighbouring training nodes the noise-free readings differ by "
              f"{contrast[0]:.1f} noise stds along p_nu and {contrast[1]:.1f} along p_omega (rms). On the model, "
              f"the Cramér-Rao std of p_omega is {best[1]:.1e} to {worst[1]:.1e} of its range and that of p_nu "
              f"{best[0]:.1e} to {worst[0]:.1e}."]
    for j, name in enumerate(("p_nu", "p_omega")):
        if worst[j] > 0.1:
            stds = [r["p_final_std_over_range_mean"][j] for r in results["rows"]
                    if r["estimator"] in ("jkf", "mkf") and "p_final_std_over_range_mean" in r]
            cover = [r["p_coverage_95"][j] for r in results["rows"]
                     if r["estimator"] in ("jkf", "mkf") and "p_coverage_95" in r]
            prior = 1 / np.sqrt(12.0)
            said = ("keep its prior's std (the reported std in the table above is at least that)"
                    if min(stds) >= 0.95 * prior else
                    f"report a wide std for it ({min(stds):.2f} to {max(stds):.2f} of its range, the prior's "
                    f"{prior:.2f})")
            lines.append(f"{name} cannot be told from these readings through this model: the filters {said} instead "
                         "of claiming a value" + (f"; its 95% intervals hold the truth {100 * min(cover):.0f}% to "
                                                  f"{100 * max(cover):.0f}% of the second half" if cover else "")
                         + "."
                         + (" The system's own readings do differ along it, so the limit is the model's: a linear "
                            "ROM's one-step prediction carries nu's effect (mostly the amplitude of the limit "
                            "cycle, which a linear oscillator takes from its state, not from A) too weakly for the "
                            "filters to see it through the process noise." if contrast[j] > 1 else ""))
    t = results["timings"]
    lines += ["", f"Timings: data {t['data_s']:.1f} s ({'cache' if t['data_cached'] else 'simulated'}), fit "
              f"{t['fit_s']:.1f} s, estimators {t['estimators_s']:.1f} s, total {t['total_s']:.1f} s.", ""]
    return "\n".join(lines)
