"""Two unknown parameters of the cylinder flow at once: the Reynolds number and the rotation rate
(issue 17, ``dualest reproduce cylinder-2p``).

``p = (Re, alpha)``, ``alpha = Omega D / (2 U)`` the cylinder's rotation rate (OpenFOAM's
``rotatingWallVelocity`` on the wall, :mod:`dualest.systems.cylinder`).  On the CI mesh (measured in
``docs/cylinder_rotation.md``) alpha shows mostly in the mean lift (about -2.4 alpha, the wake's mean
deflection) and little in the Strouhal number, and shedding persists over ``0 <= alpha <= 0.5``, the range
used here.  Training on a tensor grid of both (by default Re in {60, 80, 100} x alpha in {0, 0.25, 0.5}, one
OpenFOAM case each, cached), tests at points inside the grid's cells, off every grid line (by default (70, 0.125)
and (90, 0.375), one in each of two opposite cells); each test point from ``n_initial_conditions`` phases of its
shedding cycle, as in the one-parameter study (:mod:`dualest.experiments.cylinder`, whose data loading, D-optimal
sensors and split this study shares).  On the 3 x 3 grid the ridge's leave-one-out and the model's own error in p
hold out the one interior node, (80, 0.25) (:attr:`dualest.rom.joint.TrainingNodes.interior`).  The quick study
(CI mesh) trains on the 3 x 2 grid alpha in {0, 0.5} (:data:`ALPHA_GRID_2`), where they hold out the Re = 80 nodes.

The model and filters are those of :mod:`dualest.experiments.burgers2p` (the recommended preset for a
vector parameter: multilinear weights, the bilinear joint fit, the recipe's reconstruction, the model's own error in p
per component in every reported variance of p), except the joint fit's ridge, fixed to :data:`RIDGE` (why, and
what the filter-chosen ridge does here: there), and so is the scoring
(:func:`~dualest.experiments.burgers2p.run_vector_study`).

Targets (the issue's): at every test point, for each adaptive filter, ``|Re_hat - Re| <= re_tol`` (1) and
``|alpha_hat - alpha| <= alpha_tol`` (0.05) of alpha's range at the final step (worst initial condition,
the study's own noise draw), and the relative MSE (second half) at least
``expected_min_error_ratio`` (3x) below rROM-KF's, pooled over ``noise_draws`` (10) draws of the sensor
noise.  Identifiability per component: the Cramér-Rao bound of each component from the Fisher information
of the known-p KF's likelihood at the true p, and the correlation of the two components' errors it implies.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import ConfigError
from ..choice import LeaveOneOut
from ..rom.joint import RIDGE_GRID, training_nodes
from ..systems import cylinder as fom
from ..tuning import Recipe, for_vector
from ..study.report import claim_ok
from .burgers2p import _model_error_text, _noise_text, _reconstruction_text, check_grid, run_vector_study, vector_recommended
from .cylinder import CylinderStudy, fom_markdown, fom_rows, load_or_generate, sensor_xy, sensors_for, split

#: The joint fit's ridge: the value both the known-Re filter error and the one-step error choose by leave-one-Re-out
#: on the one-parameter study's six Re nodes (alpha = 0, the same mesh; studies/cylinder/results.json).  On this
#: study's 3 x 2 grid leave-one-out can hold out only the Re = 80 nodes, refitting from Re 60 and 100 alone, and
#: both criteria then reward a flattened A(p): the one-step error chose 3.2e-3 (at (70, 0.25) the known-p KF came
#: out only 1.3x below rROM-KF, 6.9x with this ridge; the adaptive filters 1.4x, final Re errors up to 10), and the
#: known-p filter's leave-one-node-out error (what the recommended preset uses, :func:`dualest.selection.refit_by_filter`)
#: chose 3.2e-2, its score falling all the way from 2.8e-2 at 1e-10 (1.8e-3 at this ridge) to 2.2e-4 there; with it the
#: adaptive filters missed all four targets (final Re errors 10.1 / 7.2 for jKF / mKF at (70, 0.25), 8.6 / 3.5 at
#: (90, 0.25); pooled rROM-KF / estimator 0.5 to 1.0), against one of four with this ridge.  On the 3 x 3 grid (the
#: default since) the known-p filter's leave-one-node-out, holding out (80, 0.25), chooses 1e-5 and meets the same
#: two of four targets as this ridge, with larger worst errors (jKF / mKF at (70, 0.125): final Re error 1.29 / 1.58
#: against 0.75 / 0.97; the mKF's state error 2.4x below rROM-KF's against 3.0x).  Measured on the production
#: cases; ``Cylinder2pStudy(recipe=vector_recommended())`` reruns it.
RIDGE = 3.162277660168379e-06
RE_GRID = (60.0, 80.0, 100.0)
ALPHA_GRID = (0.0, 0.25, 0.5)
TEST_POINTS = ((70.0, 0.125), (90.0, 0.375))
ALPHA_GRID_2 = (0.0, 0.5)


def _ridge_chosen(recipe: Recipe) -> bool:
    r = recipe.rom.ridge
    return isinstance(r, LeaveOneOut) and len(r.candidates(RIDGE_GRID)) > 1


def with_ridge(recipe: Recipe, ridge: float) -> Recipe:
    """``recipe`` with the joint fit's ridge fixed to ``ridge``: the known-p filter's leave-one-node-out error then
    scores that ridge alone, and chooses what else the recipe leaves to it (the process noise's scale)."""
    return replace(recipe, rom=replace(recipe.rom, ridge=LeaveOneOut((float(ridge),), "filter")))


@dataclass(frozen=True)
class Cylinder2pStudy(CylinderStudy):
    """Config of the two-parameter cylinder study: ``train_params`` and ``test_params`` are ``(Re, alpha)`` pairs;
    ``re_tol`` is the target on the final |Re_hat - Re|, ``alpha_tol`` that on |alpha_hat - alpha| as a fraction of
    alpha's training range."""

    name: str = "cylinder-2p"
    train_params: tuple = tuple((r, a) for r in RE_GRID for a in ALPHA_GRID)
    test_params: tuple = TEST_POINTS
    recipe: Recipe = field(default_factory=lambda: with_ridge(vector_recommended(), RIDGE))
    re_tol: float = 1.0
    alpha_tol: float = 0.05
    expected_max_known_p_ratio: float | None = None
    model_error_in_p: bool = True  # add the model's own error in p per component to p_var (vector_model_error)
    param_names: ClassVar[tuple[str, ...]] = ("Re", "alpha")

    def __post_init__(self):
        for what in ("train_params", "test_params"):
            pts = np.asarray(getattr(self, what), dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(pts[:, 0] > 0):
                raise ConfigError(f"{what} must be (Re, alpha) pairs with Re > 0, got {getattr(self, what)}")
            for a in pts[:, 1]:
                fom.check_rotation_rate(float(a))
        check_grid(self.train_params, self.test_params, self.param_names, min3=1)
        for name in ("n_initial_conditions", "rank", "n_sensors", "noise_draws"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rank > self.fom.n_snapshots - 1 - self.train_start:
            raise ConfigError(f"rank must be in [1, {self.fom.n_snapshots - 1 - self.train_start}], got {self.rank}")
        if not self.noise_std > 0:
            raise ConfigError(f"noise_std must be positive, got {self.noise_std}")
        if not (self.re_tol > 0 and self.alpha_tol > 0):
            raise ConfigError(f"re_tol and alpha_tol must be positive, got {self.re_tol}, {self.alpha_tol}")
        if isinstance(self.sensor_points, str) and self.sensor_points != "d-optimal":
            raise ConfigError(f"sensor_points must be 'd-optimal' or a tuple of (x, y) points, got {self.sensor_points!r}")
        if not isinstance(self.recipe, Recipe):
            raise ConfigError(f"recipe must be a dualest.tuning.Recipe, got {self.recipe!r}")
        object.__setattr__(self, "recipe", for_vector(self.recipe))

    @property
    def p_range(self) -> np.ndarray:
        """``(2,)``: each component's training range (hi - lo)."""
        train = np.asarray(self.train_params, dtype=float)
        return train.max(axis=0) - train.min(axis=0)

    @property
    def tol_over_range(self) -> np.ndarray:
        """The parameter targets per component in units of its range: ``(re_tol / Re range, alpha_tol)``."""
        return np.array([self.re_tol / self.p_range[0], self.alpha_tol])

    @classmethod
    def quick(cls) -> "Cylinder2pStudy":
        """CI size: the ~5,000-cell mesh (81 snapshots a case), the 3 x 2 grid alpha in :data:`ALPHA_GRID_2`, one test
        point (the centre of a cell), short windows."""
        return cls(name="cylinder-2p-quick", fom=fom.CylinderConfig.ci(),
                   train_params=tuple((r, a) for r in RE_GRID for a in ALPHA_GRID_2), test_params=((70.0, 0.25),),
                   n_initial_conditions=2, noise_draws=2, rank=10)


def run(study: Cylinder2pStudy, out, cache_dir=None, overwrite=False, log=print, figures=True, engine="numba",
        n_jobs=None, client=None) -> dict:
    """Regenerate the two-parameter cylinder study into ``out`` (OpenFOAM cases under ``cache_dir/cylinder``, on
    ``n_jobs`` threads or as tasks of a dask ``client``)."""
    from ..study import prepare_out_dir

    if cache_dir is None:
        raise ConfigError("the cylinder study needs a cache folder for its OpenFOAM cases (omit --no-cache)")
    t_start = _time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    t0 = _time.perf_counter()
    data, runs, cached = load_or_generate(study, Path(cache_dir), log, n_jobs, client)
    return run_on_data(study, out, data, runs, t_start=t_start, data_s=_time.perf_counter() - t0,
                       data_cached=cached, log=log, figures=figures, engine=engine)


def run_on_data(study: Cylinder2pStudy, out: Path, data, runs, *, t_start: float, data_s: float, data_cached: bool,
                log=print, figures: bool = True, engine: str = "numba") -> dict:
    """The study on its data (:func:`~dualest.experiments.cylinder.load_or_generate`'s ``data`` with params
    ``(n, 2)`` and the cases ``runs`` of its trajectories, in order; anything with their fields will do)."""
    from .. import plots

    log(f"data: {data.n_traj} (Re, alpha) x {data.n_time} snapshots x {data.n_space} values")
    train, refs = split(study, data, runs)
    xy = data.coords["cell_centres"]
    rows = fom_rows(runs)
    return run_vector_study(
        study, out, train, refs, sensors_for(study, xy, train), t_start=t_start, data_s=data_s,
        data_cached=data_cached, log=log, figures=figures, tol=study.tol_over_range, engine=engine,
        summary_fn=lambda results: summary_markdown(study, results, data),
        extra=lambda sensors: {"full_order_model": rows, "sensor_points": sensor_xy(sensors.indices, xy)},
        series_extra={"cell_x": (("cell",), xy[:, 0]), "cell_y": (("cell",), xy[:, 1])},
        figures_fn=plots.cylinder_2p_figures,
    )


def _pt(p) -> str:
    return f"({p[0]:g}, {p[1]:g})"


def shortfalls(study: Cylinder2pStudy, results: dict) -> list[str]:
    """For each claim that misses a target, what was measured that says why: the Cramér-Rao std of a missed
    component against its tolerance (the sensors' information), the filter's own final std (does it know it
    missed?), and the known-p KF's ratio to rROM-KF (the model's ceiling for the state error)."""
    from ..estimators.spec import LABELS

    ident = {tuple(r["p"]): r for r in results["identifiability"]["per_point"]}
    rows = {(r["estimator"], tuple(r["p"])): r for r in results["rows"]}
    rob = {(r["estimator"], tuple(r["p"])): r for r in (results.get("noise_draw_robustness") or {}).get("rows", [])}
    rng = study.p_range
    out = []
    for c in results["claims"]:
        if claim_ok(c):
            continue
        key = tuple(c["p"])
        why = []
        if not c["param_ok"]:
            crb = np.asarray(ident[key]["crb_std_over_range"])
            std = np.asarray(rows[(c["estimator"], key)]["p_final_std_over_range_mean"])
            for j, name in enumerate(study.param_names):
                e, tol = c["p_final_error_over_range"][j], c["p_tol_over_range"][j]
                if e <= tol:
                    continue
                note = (f"{name}: final error {e * rng[j]:.3g} (> {tol * rng[j]:.3g}); Cramér-Rao std "
                        f"{crb[j] * rng[j]:.3g}")
                note += f"; the reported final std {std[j] * rng[j]:.3g}"
                if crb[j] > tol / 2:
                    note += " — the readings hold too little information on it for the target"
                else:
                    note += (f" — on the model the readings determine it, yet the estimate settles {e / std[j]:.0f} of "
                             "its own stds away: a bias of the model, not noise (the table at the training nodes shows how "
                             "much of it is there without blending between nodes)"
                             if e >= 2.5 * std[j] else " — within its reported uncertainty (it reports its miss: "
                             "the 95% interval, the model's own error in p included, holds the truth)"
                             if e <= 1.96 * std[j] else f" — just outside its reported 95% interval ({e / std[j]:.1f} of its "
                             "own stds)")
                why.append(note)
        if not c["ratio_ok"]:
            ratio = c.get("rel_mse_ratio_vs_rrom_pooled", c["rel_mse_ratio_vs_rrom"])
            known = rob.get(("known-p-kf", key), {}).get("ratio_pooled")
            why.append(f"state error only {ratio:.2f}x below rROM-KF" + (
                f"; the known-p KF (true p in the same model) reaches {known:.2f}x" if known is not None else "")
                + (" — the model's ceiling is below the target" if known is not None and known < study.expected_min_error_ratio
                   else " — the parameter estimate costs the difference" if known is not None else ""))
        out.append(f"- {LABELS[c['estimator']]} at {_pt(key)}: " + "; ".join(why) + ".")
    return out


def summary_markdown(study: Cylinder2pStudy, results: dict, data) -> str:
    """The study's summary: what was run, the targets per test point, where they are missed and why, identifiability
    per component, the noise-draw robustness and the OpenFOAM cases."""
    from ..estimators.spec import LABELS
    from ..study.robustness import robustness_markdown

    f = study.fom
    Re_ax = sorted({p[0] for p in study.train_params})
    a_ax = sorted({p[1] for p in study.train_params})
    fit = results["rom"]["polytopic_fit"]
    rng = study.p_range
    lines = [f"# Two-parameter cylinder study: `{study.name}`", "",
             f"2D flow past a rotating cylinder (OpenFOAM {f.solver}, dt = {f.dt}), {data.n_space // 2} cells, state = "
             f"both velocity components ({data.n_space} values); p = (Re, alpha), alpha = Omega D / (2 U). Training on "
             f"the {len(Re_ax)} x {len(a_ax)} grid Re = {Re_ax} x alpha = {a_ax} ({data.n_time} post-transient "
             f"snapshots every {f.sample_interval} each), test points {[_pt(p) for p in study.test_params]}; "
             f"r = {study.rank}; {len(results['sensor_points'])} wake sensors at {results['sensor_points']}"
             + (" (greedy Bayesian D-optimal design on the training POD coefficients)" if isinstance(study.sensor_points, str) else "")
             + f" measuring both components, noise std {study.noise_std}; {study.n_initial_conditions} initial "
             "conditions (phases of the shedding cycle) per test point. Model: multilinear weights, bilinear joint fit "
             f"(ridge {fit.get('ridge', float('nan')):.3g}, {'by leave-one-out' if _ridge_chosen(study.recipe) else 'fixed: the one-parameter study choice on its six Re nodes; on this grid both leave-one-out criteria choose a far larger one, with which the targets are missed by more: RIDGE in dualest.experiments.cylinder2p'}), {_noise_text(fit)}, "
             f"{_reconstruction_text(results)}; {results['environment'].get('engine', '')} engine. Estimates start at the grid's "
             "centre." + _model_error_text(results, study.param_names), "",
             f"Targets: final |Re_hat - Re| <= {study.re_tol:g} and |alpha_hat - alpha| <= {study.alpha_tol:g} of "
             f"alpha's range (= {study.alpha_tol * rng[1]:.3g}), worst initial condition, the study's noise draw; "
             f"relative MSE (second half) >= {study.expected_min_error_ratio:g}x below rROM-KF, pooled over "
             f"{study.noise_draws} noise draws.", "",
             "| estimator | test (Re, alpha) | abs Re error (worst) | abs alpha error (worst) | rROM-KF / estimator "
             "(pooled) | (draw 0) | estimator / known-p KF | met |", "|---|---|---|---|---|---|---|---|"]
    for c in results["claims"]:
        e = c["p_final_abs_error"]
        lines.append(f"| {LABELS[c['estimator']]} | {_pt(c['p'])} | {e[0]:.3g} | {e[1]:.3g} | "
                     f"{c.get('rel_mse_ratio_vs_rrom_pooled', float('nan')):.2f} | {c['rel_mse_ratio_vs_rrom']:.2f} | "
                     f"{c['rel_mse_ratio_vs_known_p']:.3f} | {'yes' if claim_ok(c) else 'NO'} |")
    met = sum(map(claim_ok, results["claims"]))
    lines += ["", f"{met} of {len(results['claims'])} targets met "
              f"(parameter: {sum(c['param_ok'] for c in results['claims'])}, state error: "
              f"{sum(c['ratio_ok'] for c in results['claims'])})."]
    short = shortfalls(study, results)
    if short:
        lines += ["", "## Where it falls short, and what was measured that says why", "", *short]
    lines += ["", "## Per component", "", "Final estimate's absolute error (worst initial condition), the final reported "
              "std (mean over the initial conditions; the model's own error in p included) and the coverage of the 95% "
              "interval over the second half (the study's noise draw, mean over the initial conditions).", "",
              "| test (Re, alpha) | estimator | Re error | alpha error | Re std | alpha std | Re coverage | alpha coverage |",
              "|---|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        if "p_final_error_over_range_max" in r:
            e = np.asarray(r["p_final_error_over_range_max"]) * rng
            s = np.asarray(r["p_final_std_over_range_mean"]) * rng
            cov = r.get("p_coverage_95", [float("nan")] * 2)
            lines.append(f"| {_pt(r['p'])} | {LABELS[r['estimator']]} | {e[0]:.3g} | {e[1]:.3g} | {s[0]:.3g} | "
                         f"{s[1]:.3g} | {100 * cov[0]:.0f}% | {100 * cov[1]:.0f}% |")
    if results["rom"].get("p_model_std") is not None:
        from ..estimators.spec import ADAPTIVE_IDS

        ad = [r for r in results["rows"] if r["estimator"] in ADAPTIVE_IDS]
        ratio = np.array([np.asarray(r["p_final_std_over_range_mean"]) / np.maximum(r["p_final_error_over_range_max"], 1e-12)
                          for r in ad])
        cov = np.array([r.get("p_coverage_95", [np.nan, np.nan]) for r in ad], dtype=float)
        nodes = training_nodes(np.asarray(study.train_params, dtype=float))
        held = ", ".join(_pt(nodes.values[i]) for i in nodes.interior)
        text = ("The reported std is " + ", ".join(
            f"{ratio[:, j].min():.2g} to {ratio[:, j].max():.2g} times the final error in {n}"
            for j, n in enumerate(study.param_names)) + " (jKF, mKF); the 95% intervals hold the truth " + ", ".join(
            f"{100 * np.nanmin(cov[:, j]):.0f}% to {100 * np.nanmax(cov[:, j]):.0f}% of the second half in {n}"
            for j, n in enumerate(study.param_names)) + ". The model's error in p is measured where a node can be held "
            f"out ({held}), from the fit without it, and taken at the other nodes from the nearest held-out one.")
        if np.nanmin(cov) < 0.85:
            text += (" Where the model's bias at a test point exceeds what the held-out nodes show, the intervals cover "
                     "less than they say: the measurement at so few nodes cannot follow how the bias varies between them.")
        elif ratio.min() > 2:
            text += (" The intervals are wide: the held-out fits interpolate over twice the full model's spacing, so "
                     "their error is larger than the error between the full model's nodes (as for a scalar p, it errs "
                     "on the side of wider intervals).")
        lines += ["", text]
    lines += ["", "## Identifiability per component", "",
              "The Cramér-Rao standard deviation of each component from the known-p KF's Fisher information at the true "
              "p over the reference window (median over the initial conditions; absolute, and in units of the range), "
              "and the correlation of the two components' errors it implies (near +-1: the sensors see one "
              "combination of Re and alpha).", "",
              "| test (Re, alpha) | Re CRB std | alpha CRB std | Re / range | alpha / range | correlation |",
              "|---|---|---|---|---|---|"]
    for r in results["identifiability"]["per_point"]:
        s = np.asarray(r["crb_std_over_range"])
        lines.append(f"| {_pt(r['p'])} | {s[0] * rng[0]:.3g} | {s[1] * rng[1]:.3g} | {s[0]:.2e} | {s[1]:.2e} | "
                     f"{r['correlation']:+.2f} |")
    if results.get("training_nodes"):
        lines += ["", "## At the training nodes", "",
                  "The same filters on the reference runs at the training nodes (5 phases each, the study's noise draw), "
                  "where the model needs no blending between nodes: rROM-KF's relative MSE over the known-p KF's (the "
                  "test points' is in the robustness table below), and the final absolute error of each component "
                  "(worst run).", "",
                  "| node (Re, alpha) | rROM-KF / known-p KF | " + " | ".join(
                      f"{LABELS[n]} Re error | {LABELS[n]} alpha error" for n in results["training_nodes"][0]["p_final_abs_error"])
                  + " |", "|---|---|" + "---|---|" * len(results["training_nodes"][0]["p_final_abs_error"])]
        for r in results["training_nodes"]:
            lines.append(f"| {_pt(r['p'])} | {r['rrom_over_known_p']:.2f} | " + " | ".join(
                f"{e[0]:.3g} | {e[1]:.3g}" for e in r["p_final_abs_error"].values()) + " |")
    if "noise_draw_robustness" in results:
        lines += robustness_markdown(results["noise_draw_robustness"], study.expected_min_error_ratio,
                                     label="p")
    t = results["timings"]
    text = "\n".join(lines) + "\n" + fom_markdown(results["full_order_model"])
    return text + (f"\nTimings: data {t['data_s']:.1f} s ({'cache' if t['data_cached'] else 'simulated'}), fit "
                   f"{t['fit_s']:.1f} s, estimators {t['estimators_s']:.1f} s, noise draws "
                   f"{t.get('noise_draws_s', 0.0):.1f} s, total {t['total_s']:.1f} s.\n")
