"""The paper's Navier-Stokes study (Sec. V-B): 2D flow past a cylinder, Re in [50, 100].

Data: one OpenFOAM run per Reynolds number (:func:`dualest.systems.cylinder.simulate_cylinder`:
O-grid, pimpleFoam with the second-order backward scheme, solver step 0.05,
snapshots of both velocity components in every cell every 0.25 time units,
the transient discarded by the measured lift-envelope criterion, 401
post-transient snapshots kept).  The snapshots of each finished case are read
once and cached as a compressed float32 netCDF file next to the case, keyed by
the case's config hash.

The ``n_initial_conditions`` reference runs at each Re start at distinct phases
of the shedding cycle: offsets ``j T / n_ic`` snapshots, ``T = 1 / (St dt)``
the measured shedding period, so each run has ``n_steps = 401 - max offset``
measurements.  Sensors: ``n_sensors`` points in the wake, each measuring both
velocity components of the nearest cell (6 measurements for 3), noise std 0.05;
``sensor_points="d-optimal"`` (default) chooses them from the training data alone by greedy
Bayesian D-optimal design on the POD coefficients (:func:`dualest.sensors.d_optimal_points`,
candidates: the cells in ``sensor_region``, at least ``sensor_min_dist`` apart), or give the
points explicitly.
"""

from __future__ import annotations

import hashlib
import time as _time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..data import TrajectorySet, load_trajectories, save_trajectories
from ._config import StudyConfig, check_recipe
from ..errors import ConfigError, CorruptDataError, MissingDependencyError
from ..choice import is_choice
from ..rom import SoftmaxWeights
from ..tuning import Recipe, recommended
from ..sensors import PointSensors
from ..systems import cylinder as fom


@dataclass(frozen=True)
class CylinderStudy(StudyConfig):
    """Config of the cylinder study; ``expected_*`` are the numbers it must reach."""

    name: str = "cylinder"
    fom: fom.CylinderConfig = field(default_factory=fom.CylinderConfig.production)
    train_params: tuple[float, ...] = (50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
    # The midpoints (the paper's test values) and one value off the midpoint in every training interval.
    test_params: tuple[float, ...] = (52.5, 55.0, 65.0, 67.5, 72.5, 75.0, 85.0, 87.5, 92.5, 95.0)
    n_initial_conditions: int = 5
    # The first snapshot of each training window (the windows run to the last snapshot); the
    # reference runs keep their own windows.
    train_start: int = 0
    rank: int = 20
    # The package's recipe (dualest.tuning.recommended; why, and what each choice is worth, in
    # docs/design.md and studies/cylinder/ablation.md): the paper's local DMD operators with softmax
    # weights lose to rROM-KF on this data.
    recipe: Recipe = field(default_factory=recommended)
    # "d-optimal": chosen from the training data (after the ROM fit, on its POD basis); pooled over
    # noise draws it beats the hand-picked wake points ((2.0, 0.6), (4.0, -0.6), (6.0, 0.0)) at every
    # test Re (studies/cylinder/ablation.md).
    sensor_points: tuple[tuple[float, float], ...] | str = "d-optimal"
    n_sensors: int = 3  # for "d-optimal"
    sensor_region: tuple[tuple[float, float], tuple[float, float]] = ((0.8, 12.0), (-2.5, 2.5))  # x, y ranges
    sensor_min_dist: float = 2.0
    noise_std: float = 0.05
    seed: int = 0
    # None: every OpenFOAM case from rest (how the committed results were made). k: the k highest Re run
    # from rest and every other case continues from the settled case k places above it
    # (dualest.systems.cylinder.simulate_cylinder's seeds): less OpenFOAM time, other cases (other keys).
    continuation_seeds: int | None = None
    # The targets are judged on draw 0 of the sensor noise; the summary re-runs the estimators on more draws.
    noise_draws: int = 10
    p_tol: float = 2.0
    expected_min_error_ratio: float = 3.0
    expected_max_param_error: float = 2.0

    def __post_init__(self):
        if list(self.train_params) != sorted(set(self.train_params)) or len(self.train_params) < 2:
            raise ConfigError(f"train_params must be >= 2 sorted distinct values, got {self.train_params}")
        if set(self.test_params) & set(self.train_params):
            raise ConfigError("test_params must not repeat training parameters")
        if any(not self.train_params[0] <= p <= self.train_params[-1] for p in self.test_params):
            raise ConfigError(f"test Re {self.test_params} must lie in the training range")
        if isinstance(self.train_start, bool) or not isinstance(self.train_start, int) or not (
                0 <= self.train_start < self.fom.n_snapshots - 1):
            raise ConfigError(f"train_start must be an integer in [0, {self.fom.n_snapshots - 2}], got {self.train_start!r}")
        if self.rank < 1 or self.rank > self.fom.n_snapshots - 1 - self.train_start:
            raise ConfigError(f"rank must be in [1, {self.fom.n_snapshots - 1 - self.train_start}], got {self.rank}")
        if not self.noise_std > 0:
            raise ConfigError(f"noise_std must be positive, got {self.noise_std}")
        if isinstance(self.sensor_points, str):
            if self.sensor_points != "d-optimal":
                raise ConfigError(f"sensor_points must be 'd-optimal' or a tuple of (x, y) points, got {self.sensor_points!r}")
            if self.n_sensors < 1:
                raise ConfigError(f"n_sensors must be >= 1, got {self.n_sensors}")
        elif len(self.sensor_points) < 1:
            raise ConfigError("at least one sensor point is needed")
        if self.noise_draws < 1:
            raise ConfigError(f"noise_draws must be >= 1, got {self.noise_draws}")
        if self.continuation_seeds is not None and (
                isinstance(self.continuation_seeds, bool) or not isinstance(self.continuation_seeds, int)
                or self.continuation_seeds < 1):
            raise ConfigError(f"continuation_seeds must be None or a positive integer, got {self.continuation_seeds!r}")
        check_recipe(self.recipe, self.train_params)

    @classmethod
    def quick(cls) -> "CylinderStudy":
        """CI size: the ~5,000-cell mesh, three training and two test Re, short runs."""
        return cls(
            name="cylinder-quick",
            fom=fom.CylinderConfig.ci(),
            train_params=(60.0, 80.0, 100.0),
            test_params=(70.0, 90.0),
            n_initial_conditions=2,
            noise_draws=2,
            rank=10,
            p_tol=4.0,
            expected_max_param_error=4.0,
        )



def _snapshot_cache(run: fom.CylinderRun) -> Path:
    key = hashlib.sha256(f"{run.config_hash}-{run.Re}-snapshots-1".encode()).hexdigest()[:16]
    return Path(run.case) / f"dualest-snapshots-{key}.nc"


def load_or_generate(study: CylinderStudy, cache_dir: Path, log=print, n_jobs: int | None = None, client=None
                     ) -> tuple[TrajectorySet, list, bool]:
    """Run (or reuse) the OpenFOAM cases and read their snapshots (cached per case).

    The cases run on ``n_jobs`` threads here, or each as a task of the ``dask.distributed`` ``client``;
    from rest, or continued as ``study.continuation_seeds`` says (:func:`dualest.systems.cylinder.simulate_cylinder`).
    A study whose ``param_names`` are ``("Re", "alpha")`` (:mod:`dualest.experiments.cylinder2p`) has
    ``(Re, alpha)`` pairs as parameters: one case per pair, and the data's params ``(n, 2)``."""
    if not fom.openfoam_available():
        raise MissingDependencyError(fom.install_hint())
    workdir = Path(cache_dir) / "cylinder"
    t0 = _time.perf_counter()
    names = getattr(study, "param_names", ("Re",))
    pts = np.asarray(study.all_params, dtype=float).reshape(len(study.all_params), len(names))
    runs = fom.simulate_cylinder(study.fom, pts[:, 0], workdir, n_jobs=n_jobs, client=client,
                                 seeds=study.continuation_seeds, alpha=pts[:, 1] if len(names) == 2 else 0.0)
    all_cached = all(r.cached for r in runs)
    log(f"OpenFOAM cases ready in {_time.perf_counter() - t0:.1f} s ({'all cached' if all_cached else 'ran'})")
    Z, xy = [], None
    for r in runs:
        path = _snapshot_cache(r)
        ts = None
        if path.exists():
            try:
                ts = load_trajectories(path)
            except CorruptDataError as exc:
                log(f"snapshot cache failed verification ({exc}); reading the case again")
        if ts is None:
            times, snaps = r.snapshots(dtype=np.float32)
            centres = r.cell_centres()
            ts = TrajectorySet(
                snaps[None], [r.Re], study.fom.sample_interval, {"cell_centres": centres},
                {"Re": r.Re, "config_hash": r.config_hash, "times": [float(t) for t in times]},
            )
            save_trajectories(ts, path, dtype=np.float32)
        Z.append(ts.snapshots[0])
        xy = ts.coords["cell_centres"] if xy is None else xy
    n = min(z.shape[0] for z in Z)
    data = TrajectorySet(
        np.stack([z[:n] for z in Z]).astype(np.float64),
        pts[:, 0] if len(names) == 1 else pts,
        study.fom.sample_interval,
        {"cell_centres": np.asarray(xy)},
        {"fom": asdict(study.fom), "params": pts.tolist() if len(names) > 1 else list(study.all_params)},
        **({"param_names": tuple(names)} if len(names) > 1 else {}),
    )
    return data, runs, all_cached


def sensors_at(points, xy: np.ndarray) -> PointSensors:
    """Both velocity components of the cell nearest to each (x, y) point."""
    n = xy.shape[0]
    idx = []
    for px, py in points:
        i = int(np.argmin((xy[:, 0] - px) ** 2 + (xy[:, 1] - py) ** 2))
        idx += [i, n + i]
    return PointSensors(tuple(idx), 2 * n)


def d_optimal_sensors(study: CylinderStudy, xy: np.ndarray, train: TrajectorySet, U: np.ndarray) -> PointSensors:
    """Greedy Bayesian D-optimal wake cells for the POD basis ``U`` (:func:`dualest.sensors.d_optimal_points`),
    prior: the training coefficients' second moment; uses the training data only."""
    from ..sensors import d_optimal_points

    n = xy.shape[0]
    (x0, x1), (y0, y1) = study.sensor_region
    cand = np.flatnonzero((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1))
    if len(cand) < study.n_sensors:
        raise ConfigError(f"sensor_region {study.sensor_region} holds {len(cand)} cells; {study.n_sensors} needed")
    coef = train.snapshots.reshape(-1, train.n_space) @ U
    chosen = d_optimal_points(U, [(c, n + c) for c in cand], study.n_sensors, study.noise_std,
                              coef.T @ coef / coef.shape[0], coords=xy[cand], min_dist=study.sensor_min_dist)
    return sensors_at([tuple(xy[cand[c]]) for c in chosen], xy)


def sensors_for(study: CylinderStudy, xy: np.ndarray, train: TrajectorySet | None = None):
    """The study's sensors: a :class:`PointSensors` for explicit points; for ``"d-optimal"`` a function of
    the fitted models (``models -> PointSensors``, designed on ``models.robust.U``), which
    :func:`dualest.study.estimate_and_score` calls after the ROM fit."""
    if isinstance(study.sensor_points, str):
        if train is None:
            raise ConfigError("d-optimal sensors need the training set")
        return lambda models: d_optimal_sensors(study, xy, train, np.asarray(models.robust.U))
    return sensors_at(study.sensor_points, xy)


def sensor_xy(sensors_indices, xy: np.ndarray) -> list[tuple[float, float]]:
    """(x, y) of the cells a study's sensor indices read (u rows; v rows are n + cell)."""
    n = xy.shape[0]
    cells = [i for i in sensors_indices if i < n]
    return [(round(float(xy[i, 0]), 2), round(float(xy[i, 1]), 2)) for i in cells]


def split(study: CylinderStudy, data: TrajectorySet, runs):
    """Training windows and reference runs: ``runs`` are the cases of ``data``'s trajectories, in order; the
    parameters a float (Re) or a tuple (Re, alpha) each."""
    from ..data import References
    from .burgers import _p_key

    p_index = {_p_key(p): i for i, p in enumerate(data.params)}
    train = data.select([p_index[_p_key(p)] for p in study.train_params])
    train = train.window(study.train_start, train.n_time - study.train_start)
    periods = {_p_key(p): 1.0 / (r.strouhal * study.fom.sample_interval) for p, r in zip(data.params, runs)}
    offsets = {
        _p_key(p): [int(round(j * periods[_p_key(p)] / study.n_initial_conditions))
                    for j in range(study.n_initial_conditions)]
        for p in study.all_params
    }
    max_off = max(max(o) for o in offsets.values())
    n_steps = data.n_time - max_off
    run_traj, starts, ics = [], [], []
    for p in study.all_params:
        for j, off in enumerate(offsets[_p_key(p)]):
            run_traj.append(p_index[_p_key(p)])
            starts.append(off)
            ics.append(j)
    return train, References(data.snapshots, data.params, np.array(run_traj), np.array(starts), np.array(ics), n_steps)


def run(study: CylinderStudy, out, cache_dir=None, overwrite=False, log=print, figures=True, engine="numba",
        n_jobs=None, client=None) -> dict:
    """Regenerate the whole cylinder study into ``out``; returns the results dict (the OpenFOAM cases on
    ``n_jobs`` threads, or as tasks of a dask ``client``: :func:`load_or_generate`)."""
    from .. import plots, study as st

    if cache_dir is None:
        raise ConfigError("the cylinder study needs a cache folder for its OpenFOAM cases (omit --no-cache)")
    t_start = _time.perf_counter()
    out = st.prepare_out_dir(Path(out), overwrite)
    t0 = _time.perf_counter()
    data, runs, cached = load_or_generate(study, Path(cache_dir), log, n_jobs, client)
    t_data = _time.perf_counter() - t0
    log(f"data: {data.n_traj} Re x {data.n_time} snapshots x {data.n_space} values")
    train, refs = split(study, data, runs)
    xy = data.coords["cell_centres"]
    sensors = sensors_for(study, xy, train)
    res = st.estimate_study(study, train, refs, sensors, engine=engine, log=log)
    points = sensor_xy(res.results["sensors"], xy)
    log(f"sensors at {points}" + (" (D-optimal from the training data)" if isinstance(study.sensor_points, str) else ""))
    series = res.series
    series["cell_x"] = (("cell",), xy[:, 0])
    series["cell_y"] = (("cell",), xy[:, 1])
    return st.finish_study(
        study, out, res, series, t_start=t_start, data_s=t_data, data_cached=cached,
        figures_fn=plots.cylinder_figures if figures else None,
        summary_fn=lambda results: summary_markdown(study, results, data),
        extra={"full_order_model": fom_rows(runs), "sensor_points": points}, engine=engine, log=log,
    )


def fom_rows(runs) -> list[dict]:
    """The results' ``full_order_model`` entries: each case's run record (no snapshot times) and St error."""
    return [{k: v for k, v in r.to_json().items() if k != "snapshot_times"} | {"strouhal_error": r.strouhal_error}
            for r in runs]


def fom_markdown(rows: list[dict]) -> str:
    """summary.md's validation table of the OpenFOAM cases (St against Williamson's fit for the fixed cylinder;
    with an alpha column where a case rotates, when the difference is the rotation's effect)."""
    rotating = any(r.get("alpha", 0.0) for r in rows)
    a_head, a_rule = ("alpha | ", "---|") if rotating else ("", "")
    lines = ["", "## Full-order model validation (Strouhal number vs Williamson 1989)", "",
             f"| Re | {a_head}St (lift) | Williamson | error | settled at t | OpenFOAM wall time |",
             f"|---|{a_rule}---|---|---|---|---|"]
    for r in rows:
        a = f"{r.get('alpha', 0.0):g} | " if rotating else ""
        lines.append(
            f"| {r['Re']:g} | {a}{r['strouhal']:.4f} | {r['williamson']:.4f} | {100 * r['strouhal_error']:+.2f}% | "
            f"{r['settled_time']:.1f} | {r['wall_time_s']:.0f} s |"
        )
    return "\n".join(lines) + "\n"


def harmonic_errors(angles, strouhal: float, sample_interval: float, n: int = 3) -> list[float]:
    """Relative error of a model's nearest eigenvalue frequency to each of the first ``n`` harmonics
    k St of the shedding (D = U = 1), from the eigenvalue ``angles`` per step of
    :func:`dualest.study.model_eigen_angles`."""
    a = np.asarray(angles, dtype=float)
    w = 2.0 * np.pi * strouhal * sample_interval
    return [float(np.min(np.abs(a - k * w)) / (k * w)) for k in range(1, n + 1)]


def frequency_markdown(results: dict, sample_interval: float) -> str:
    ang = results["rom"].get("eigen_angles")
    if not ang:
        return ""
    fom = {float(r["Re"]): r["strouhal"] for r in results.get("full_order_model", [])}
    lines = ["", "## Model frequencies vs the flow's", "",
             "Relative error of the model eigenvalue frequency nearest to each harmonic k St of the shedding (St from "
             "the OpenFOAM lift signal): the polytopic model at each Re, and the one robust model. A frequency error is a phase "
             "drift the filter must correct from the sensors, so read rROM-KF's error per Re (first table) against the robust "
             "model's columns, and the adaptive filters' against the polytopic model's.", "",
             "| Re | St | apROM St | apROM 2 St | apROM 3 St | rROM St | rROM 2 St | rROM 3 St |",
             "|---|---|---|---|---|---|---|---|"]
    for key, a in ang["apROM"].items():
        Re = float(key)
        if Re not in fom:
            continue
        e_ad = harmonic_errors(a, fom[Re], sample_interval)
        e_rob = harmonic_errors(ang["rROM"], fom[Re], sample_interval)
        lines.append(f"| {Re:g} | {fom[Re]:.4f} | " + " | ".join(f"{100 * v:.2f}%" for v in e_ad + e_rob) + " |")
    return "\n".join(lines) + "\n"


def coordinate_text(fit: dict) -> str:
    """How the joint fit's parameter coordinate c(Re) reads in the summary (from ``rom.polytopic_fit``)."""
    a = float(fit.get("power", 1.0))
    name = "Re" if a == 1.0 else ("log Re" if a == 0.0 else f"Re^{a:g}")
    text = f"; c(Re) affine in {name}"
    scores = fit.get("loo_filter_error_by_power")
    if scores:
        text += (" (the parameter coordinate Re^a chosen by the same filter error among a = "
                 + ", ".join(f"{k} ({v:.3g})" for k, v in scores.items()) + "; a = 0 is log Re)")
    return text


def _weights_name(w) -> str:
    return "softmax" if isinstance(w, SoftmaxWeights) else "linear"


def summary_markdown(study: CylinderStudy, results: dict, data: TrajectorySet) -> str:
    from ..study import summary_markdown as generic

    f = study.fom
    description = (
        f"2D flow past a cylinder (OpenFOAM {f.solver}, backward scheme, dt = {f.dt}), "
        f"{data.n_space // 2} cells, state = both velocity components ({data.n_space} values); "
        f"training Re = {list(study.train_params)}, test Re = {list(study.test_params)}; "
        f"{data.n_time} post-transient snapshots every {f.sample_interval} per Re; r = {study.rank}; "
        f"{len(results['sensor_points'])} wake sensors at {results['sensor_points']}"
        + (" (greedy Bayesian D-optimal design on the training POD coefficients, cells in x, y ranges "
           f"{list(study.sensor_region)} at least {study.sensor_min_dist} apart)" if isinstance(study.sensor_points, str) else "")
        + " measuring both components, "
        f"noise std {study.noise_std}; {study.n_initial_conditions} initial conditions (phases of the shedding "
        f"cycle) per Re. Estimates start at x = {'the training mean' if study.recipe.tuning.state_prior.start == 'training-mean' else '0'}, "
        f"Re = {np.mean(study.train_params):g}."
    )
    fit = results["rom"].get("polytopic_fit") or {}
    if fit.get("local_fit") == "joint":
        description += (
            f"\n\nPolytopic model (beyond the paper): node operators from one joint least-squares fit of "
            f"A(Re) = sum_m c(Re)^m B_m, degree {fit['degree']}, in the global POD coordinates, ridge "
            f"{fit['ridge']:.2g} chosen by leave-one-Re-out "
            + ("known-Re Kalman-filter error (the one-step error would choose "
               f"{fit['loo_one_step_ridge']:.2g})" if fit.get("ridge_criterion") == "loo-filter" else "one-step error")
            + coordinate_text(fit)
            + f"; {_weights_name(study.recipe.rom.weights)} weights in the same coordinate; mKF parameter "
            f"sensitivity '{study.recipe.tuning.mkf.sensitivity}'. The paper's local DMD operators with softmax weights, "
            "and the other choices, are compared in [ablation.md](ablation.md)."
        )
    tu = study.recipe.tuning
    mean_prior = tu.state_prior.start == "training-mean"
    if mean_prior or tu.reconstruction.kind != "pod":
        lift = (results["rom"].get("lift") or {}).get("jkf")
        description += (
            " Also beyond the paper: "
            + ("the estimates start at the training mean of the POD coordinates (the paper: at zero)" if mean_prior else "")
            + ("; " if mean_prior and lift else "")
            + (f"full states are reconstructed as U x + L(x, Re), a lift to the truncated modes' span from the "
               f"features [x; 1] times powers of Re up to {lift['degree']}"
               + (" and the products x_i x_j (a quadratic manifold)" if lift.get("quadratic") else "")
               + f" ({'chosen by leave-one-Re-out' if is_choice(tu.reconstruction.degree) or is_choice(tu.reconstruction.quadratic) else 'given'}), "
               "for rROM-KF the best Re-independent one; `lifted bound` is the lifted projection of the truth at the "
               "true Re" if lift else "")
            + "."
        )
    text = generic(study, results, title=f"Cylinder study: `{study.name}`", description=description, label="Re")
    text += frequency_markdown(results, f.sample_interval)
    return text + fom_markdown(results["full_order_model"])


# ------------------------------------------------------------------ ablation variants

from dataclasses import replace  # noqa: E402

from .variants import AblationData, Variant, compose, set_recipe, set_rom, set_tuning, variant_dict  # noqa: E402


def ablation_data(study: CylinderStudy, cache_dir: Path | None, log=print, n_jobs: int | None = None) -> AblationData:
    """The OpenFOAM data of ``study`` loaded once; its ``inputs(config)`` are what :func:`run` estimates
    on for any config with the same cases: the split and the sensors (D-optimal ones designed from
    that config's own fitted model)."""
    if cache_dir is None:
        raise ConfigError("the cylinder study needs a cache folder for its OpenFOAM cases")
    data, runs, _ = load_or_generate(study, Path(cache_dir), log, n_jobs)
    xy = data.coords["cell_centres"]

    def inputs(config: CylinderStudy):
        if (config.fom, config.all_params) != (study.fom, study.all_params):
            raise ConfigError(f"{config.name}: this config needs other OpenFOAM cases than {study.name}'s")
        train, refs = split(config, data, runs)
        return train, refs, sensors_for(config, xy, train)

    return AblationData(inputs, lambda indices: str(sensor_xy(indices, xy)))


def _coordinate(power: float):
    """The parameter coordinate fixed to ``Re^power`` (0: log Re) instead of chosen by leave-one-Re-out."""
    from ..tuning import with_coordinate

    return lambda s: replace(s, recipe=replace(s.recipe, rom=with_coordinate(s.recipe.rom, power)))


def _softmax(s: CylinderStudy) -> CylinderStudy:
    return set_rom(s, weights=SoftmaxWeights(power=s.recipe.rom.weights.power))


def _pod(s: CylinderStudy) -> CylinderStudy:
    from ..tuning import Reconstruction

    return set_tuning(s, "reconstruction", Reconstruction("pod"))


def _zero_prior(s: CylinderStudy) -> CylinderStudy:
    return set_tuning(s, "state_prior", start="zero")


def _one_step_ridge(s: CylinderStudy) -> CylinderStudy:
    """The ridge by the one-step error; the process noise's scale, which the known-Re filter chooses with the
    ridge, fixed to 1 (the value it chooses on this study)."""
    from ..choice import LeaveOneOut
    from ..rom import RIDGE_GRID

    tuning = replace(s.recipe.tuning, process_noise=replace(s.recipe.tuning.process_noise, scale=1.0))
    rom = replace(s.recipe.rom, ridge=LeaveOneOut(RIDGE_GRID, "one-step"))
    return replace(s, recipe=replace(s.recipe, rom=rom, tuning=tuning))


def _leave_one_out_q(s: CylinderStudy) -> CylinderStudy:
    return set_tuning(s, "process_noise", source="leave-one-out")


def _sensors(points):
    return lambda s: replace(s, sensor_points=points)


def _late(s: CylinderStudy) -> CylinderStudy:
    return replace(s, train_start=10)


def _later(s: CylinderStudy) -> CylinderStudy:
    return replace(s, train_start=20)


_linear_re = _coordinate(1.0)


def _paper(s: CylinderStudy) -> CylinderStudy:
    from ..tuning import paper

    return set_recipe(s, paper())


VARIANTS: dict[str, Variant] = variant_dict(
    Variant("paper", "the paper's recipe (dualest.tuning.paper): local DMD operators, softmax weights, robust "
            "process noise, the one-step mKF, x = 0 state prior, POD reconstruction U x", _paper),
    Variant("paper-leave-one-out-q", "the paper's recipe with leave-one-out process noise for the polytopic filters",
            compose(_paper, _leave_one_out_q)),
    Variant("linear-re", "the parameter coordinate fixed to Re (weights and joint fit affine in Re) instead of "
            "chosen by leave-one-Re-out", _linear_re),
    Variant("linear-re-softmax", "linear in Re, with softmax weights (eps = 1e-2) instead of piecewise-linear ones",
            compose(_linear_re, _softmax)),
    Variant("linear-re-paper-mkf", "linear in Re, with the paper's one-step mKF instead of the recurrent sensitivity",
            compose(_linear_re, lambda s: set_tuning(s, "mkf", sensitivity="none"))),
    Variant("linear-re-zero-prior-pod", "linear in Re, with the paper's x = 0 state prior and POD reconstruction U x",
            compose(_linear_re, _zero_prior, _pod)),
    Variant("linear-re-pod", "linear in Re, with the POD reconstruction U x instead of the lifted one",
            compose(_linear_re, _pod)),
    Variant("linear-re-zero-prior", "linear in Re, with the x = 0 state prior instead of the training mean",
            compose(_linear_re, _zero_prior)),
    Variant("inverse-re", "the parameter coordinate fixed to 1/Re (a Galerkin model's) instead of chosen by "
            "leave-one-Re-out", _coordinate(-1.0)),
    Variant("linear-lift", "a lift without the quadratic features x_i x_j (its degree still chosen by leave-one-Re-out)",
            lambda s: set_tuning(s, "reconstruction", quadratic=False)),
    Variant("denoised-quadratic", "the denoised reconstruction, with the quadratic features x_i x_j (its degree "
            "chosen by leave-one-Re-out)",
            lambda s: set_tuning(s, "reconstruction", kind="denoised", quadratic=True)),
    Variant("lift-degree-2", "a lift of degree 2 in Re instead of the degree chosen by leave-one-Re-out",
            lambda s: set_tuning(s, "reconstruction", degree=2)),
    Variant("leave-one-out-q", "process noise of the polytopic filters from the leave-one-out residuals of the "
            "polytopic model instead of the robust ROM's residuals", _leave_one_out_q),
    Variant("hand-picked-sensors", "sensors at (2, 0.6), (4, -0.6), (6, 0) instead of the D-optimal design",
            _sensors(((2.0, 0.6), (4.0, -0.6), (6.0, 0.0)))),
    Variant("near-sensors", "sensors nearer the cylinder, at (1.5, 0.5), (3, -0.5), (4.5, 0.5), instead of the "
            "D-optimal design", _sensors(((1.5, 0.5), (3.0, -0.5), (4.5, 0.5)))),
    Variant("far-sensors", "sensors further downstream, at (3, 0.8), (6, -0.8), (9, 0.8), instead of the D-optimal "
            "design", _sensors(((3.0, 0.8), (6.0, -0.8), (9.0, 0.8)))),
    Variant("late-windows", "training windows from snapshot 10 instead of 0 (2.5 time units later)",
            _late),
    Variant("later-windows", "training windows from snapshot 20 instead of 0 (5 time units later)", _later),
    Variant("late-windows-log-re-one-step-ridge", "training windows from snapshot 10, the coordinate fixed to log Re, "
            "the ridge chosen by the one-step prediction error instead of the known-Re filter's error",
            compose(_late, _coordinate(0.0), _one_step_ridge)),
    Variant("late-windows-linear-re", "training windows from snapshot 10, the coordinate fixed to Re",
            compose(_late, _linear_re)),
)
"""What the cylinder ablation compares with the study's own config (the recommended recipe)."""
