"""Studies of a parameter that changes while the system runs (issue: the paper's stated future work).

``burgers-drift``: the forced Burgers model of :mod:`.burgers` (trained as ``burgers-dense``, constant p per
training trajectory, the ``recommended`` recipe) estimates runs in which p jumps up (0.3 -> 0.7), jumps down
(0.7 -> 0.3), ramps at 0.01 per time unit, follows a slow sinusoid, or stays constant; each scenario from
``n_initial_conditions`` points of the forcing period (as the constant-p study) x ``noise_draws`` sensor-noise
draws.  The full-order runs are simulated with the schedule p(t) (:class:`dualest.schedule.Schedule`, the forcing
phase continuous through a change) and cached like the study's other trajectories.  The metrics and the
summary: :mod:`dualest.study.drift`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .._version import __version__
from ..data import References, TrajectorySet, load_trajectories, save_trajectories
from ..errors import ConfigError, CorruptDataError
from ..schedule import Schedule
from ..study.drift import Scenario
from ..systems import burgers
from ..tuning import Recipe, changing
from .burgers import BurgersStudy
from .cylinder import CylinderStudy


class _DriftConfig:
    """``to_dict`` of a drift study's config (its base study and recipe as their own dicts)."""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["base"] = self.base.to_dict()
        d["recipe"] = self.recipe.to_dict()
        d["version"] = __version__
        return d


@dataclass(frozen=True)
class BurgersDriftStudy(_DriftConfig):
    """Config of ``burgers-drift``: the model of ``base`` (its training data, rank, sensors and noise) fitted with
    ``recipe``,
    runs of ``pre_time + post_time`` time units with the change at ``pre_time``, and the targets."""

    name: str = "burgers-drift"
    base: BurgersStudy = field(default_factory=BurgersStudy.dense)
    recipe: Recipe = field(default_factory=changing)
    low: float = 0.3
    high: float = 0.7
    ramp_rate: float = 0.01  # per time unit
    sinusoid_period: float = 100.0
    low_constant: float = 0.1  # a constant p where the model's own error exceeds the filters' uncertainty
    pre_time: float = 50.0
    post_time: float = 100.0
    n_initial_conditions: int = 5
    noise_draws: int = 5
    seed: int = 0
    p_tol: float = 0.01
    settle: float = 5.0
    # Targets
    expected_max_reacquisition: float = 10.0
    expected_max_ramp_lag: float = 5.0
    expected_max_ratio_to_rrom: float = 2.0
    expected_coverage: tuple[float, float] = (0.85, 0.99)
    expected_max_constant_ratio: float = 1.1

    def __post_init__(self):
        lo, hi = min(self.base.train_params), max(self.base.train_params)
        if not lo <= self.low < self.high <= hi:
            raise ConfigError(f"need {lo} <= low < high <= {hi}, got low={self.low}, high={self.high}")
        for k in ("pre_time", "post_time", "ramp_rate", "sinusoid_period", "settle", "p_tol"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"{k} must be positive, got {getattr(self, k)}")
        if self.n_initial_conditions < 1 or self.noise_draws < 1:
            raise ConfigError("n_initial_conditions and noise_draws must be >= 1")
        dt = self.base.solver.dt
        if abs(self.pre_time / dt - round(self.pre_time / dt)) > 1e-9:
            raise ConfigError(f"pre_time must be a multiple of the snapshot interval {dt} (the change on a snapshot)")
        if (self.high - self.low) / self.ramp_rate > self.post_time:
            raise ConfigError("the ramp does not end within post_time")

    @classmethod
    def quick(cls) -> "BurgersDriftStudy":
        """The quick size (CI): the quick training set, short runs, two initial conditions and draws."""
        return cls(name="burgers-drift-quick", base=BurgersStudy.dense_quick(), pre_time=10.0, post_time=30.0,
                   ramp_rate=0.02, sinusoid_period=40.0, n_initial_conditions=2, noise_draws=2, p_tol=0.02)

    # ----------------------------------------------------------------- derived
    @property
    def n_steps(self) -> int:
        return int(round((self.pre_time + self.post_time) / self.base.solver.dt))

    def scenarios(self) -> list[tuple[Scenario, Schedule]]:
        """Each scenario and its schedule in the run's own time (0 = the first estimated snapshot)."""
        c, lo, hi, mid = self.pre_time, self.low, self.high, 0.5 * (self.low + self.high)
        end = self.pre_time + self.post_time
        return [
            (Scenario("jump-up", "jump", (c,)), Schedule.jump(lo, hi, c)),
            (Scenario("jump-down", "jump", (c,)), Schedule.jump(hi, lo, c)),
            (Scenario("ramp", "ramp", (c,), self.ramp_rate), Schedule.ramp(lo, self.ramp_rate, c, c + (hi - lo) / self.ramp_rate)),
            (Scenario("sinusoid", "sinusoid", (c,)), Schedule.sinusoid(mid, 0.5 * (hi - lo), self.sinusoid_period, end, start=c)),
            (Scenario("constant", "constant"), Schedule.constant(mid)),
            (Scenario("constant-low", "constant"), Schedule.constant(self.low_constant)),
        ]

    def offsets(self, p: float) -> list[int]:
        """Snapshot offsets of the initial conditions: points of the forcing period at the run's first p
        (:meth:`BurgersStudy.offsets` with this study's number of initial conditions)."""
        return replace(self.base, n_initial_conditions=self.n_initial_conditions).offsets(p)



def _key(study: BurgersDriftStudy, sched: Schedule, offsets: list[int]) -> str:
    cfg = {"system": "burgers", "solver": asdict(study.base.solver), "transient_time": study.base.transient_time,
           "schedule": sched.to_dict(), "offsets": offsets, "n_steps": study.n_steps, "u0": "zeros", "format": 1}
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def scenario_runs(study: BurgersDriftStudy, scheds, cache_dir: Path | None, log=print) -> list[TrajectorySet]:
    """Per schedule, one trajectory per initial condition: ``transient_time`` at the schedule's first value, then
    the run with p(t) (its time 0 at the first kept snapshot), the true p at every snapshot in ``param_series``;
    each schedule's set cached in its own file.  The schedules not in the cache are simulated together in one
    batched call (the solver's cost per step is mostly fixed overhead at this size, so one batch of all the runs
    costs about what two of them cost alone)."""
    cfg = study.base.solver
    n_tr = int(round(study.base.transient_time / cfg.dt))
    sets: list[TrajectorySet | None] = []
    todo = []  # (index, schedule, offsets, path)
    for i, sched in enumerate(scheds):
        offs = study.offsets(float(sched(0.0)))
        path = None if cache_dir is None else Path(cache_dir) / "burgers-drift" / f"{_key(study, sched, offs)}.nc"
        ts = None
        if path is not None and path.exists():
            try:
                ts = load_trajectories(path)
            except CorruptDataError as exc:
                log(f"cache entry failed verification ({exc}); simulating it again")
        sets.append(ts)
        if ts is None:
            todo.append((i, sched, offs, path))
    if not todo:
        return sets
    starts = [[n_tr + o for o in offs] for _, _, offs, _ in todo]
    flat = [s for ss in starts for s in ss]
    shifted = [Schedule(sched.times + s * cfg.dt, sched.values) for (_, sched, _, _), ss in zip(todo, starts)
               for s in ss]
    Z = np.asarray(burgers.simulate_batch(cfg, shifted, np.zeros((len(flat), cfg.n)), max(flat) + study.n_steps))
    row = 0
    for (i, sched, offs, path), ss in zip(todo, starts):
        snaps = np.stack([Z[row + j, s: s + study.n_steps] for j, s in enumerate(ss)])
        row += len(ss)
        series = np.tile(np.asarray(sched(cfg.dt * np.arange(study.n_steps)), dtype=float), (len(ss), 1))
        ts = TrajectorySet(snapshots=snaps, params=series[:, 0], dt=cfg.dt, coords={"x": burgers.grid(cfg)},
                           param_series=series,
                           provenance={"system": "burgers", "schedule": sched.to_dict(), "offsets": offs,
                                       "t_start": study.base.transient_time, "dualest": __version__})
        if path is not None:
            save_trajectories(ts, path)
        sets[i] = ts
    return sets


def run(study: BurgersDriftStudy, out, cache_dir=None, overwrite=False, log=print, figures=True, engine="numba",
        n_jobs=None) -> dict:
    """Fit the model of ``study.base``, estimate every scenario and write ``results.json``, ``series.nc``,
    ``summary.md`` and the figures into ``out``."""
    import time

    from ..model import fit
    from ..sensors import equally_spaced
    from ..study import prepare_out_dir
    from .burgers import load_or_generate, split

    t_start = time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    b = study.base
    data, _ = load_or_generate(b, cache_dir, log)
    train, _ = split(b, data)
    model = fit(train, b.rank, equally_spaced(b.solver.n, b.n_sensors), b.noise_std, study.recipe, seed=b.seed,
                engine=engine, log=log)
    t0 = time.perf_counter()
    pairs = study.scenarios()
    sets = scenario_runs(study, [sched for _, sched in pairs], cache_dir, log)
    description = (
        f"The `{b.name}` model (forced Burgers, training p = {list(b.train_params)}, r = {b.rank}, "
        f"{b.n_sensors} sensors, noise std {b.noise_std}; the recipe's p may change: "
        f"{study.recipe.tuning.parameter.changes}) on runs of {study.pre_time + study.post_time:g} time units whose "
        f"p changes at t = {study.pre_time:g}: a jump {study.low:g} -> {study.high:g} and back, a ramp of "
        f"{study.ramp_rate:g} per time unit, a sinusoid of period {study.sinusoid_period:g} between them, and a "
        f"constant p at {0.5 * (study.low + study.high):g} and at {study.low_constant:g}; "
        f"{study.n_initial_conditions} initial conditions x {study.noise_draws} noise draws each."
    )
    return _finish(study, out, model, sets, [sc for sc, _ in pairs], b.solver.dt, time.perf_counter() - t0,
                   t_start, f"Burgers with a parameter that changes: `{study.name}`", description, "p", figures,
                   engine, log)


def _finish(study, out, model, sets, scenarios, dt, data_s, t_start, title, description, label, figures, engine,
            log) -> dict:
    """The common end of the drift studies: score ``sets`` (one TrajectorySet of runs per scenario), check the
    targets, write the results folder."""
    import time

    from ..study import environment, write_results
    from ..study.drift import drift_claims, drift_figures, drift_markdown, score_drift, series_dataset

    n = [s.n_traj for s in sets]
    refs = References(np.concatenate([s.snapshots for s in sets]), np.concatenate([s.params for s in sets]),
                      np.arange(sum(n)), np.zeros(sum(n), dtype=int), np.concatenate([np.arange(k) for k in n]),
                      sets[0].n_time, traj_param_series=np.concatenate([s.true_params for s in sets]))
    t0 = time.perf_counter()
    rows, scored = score_drift(model, refs, np.repeat(np.arange(len(sets)), n), scenarios, dt,
                               n_draws=study.noise_draws, seed=study.seed, tol=study.p_tol, settle=study.settle,
                               engine=engine, log=log)
    est_s = time.perf_counter() - t0
    claims = drift_claims(rows, scenarios, max_reacquisition=study.expected_max_reacquisition,
                          max_lag=study.expected_max_ramp_lag, max_ratio=study.expected_max_ratio_to_rrom,
                          coverage=study.expected_coverage, max_constant_ratio=study.expected_max_constant_ratio)
    series = series_dataset(scenarios, scored)
    results = {"study": study.name, "config": study.to_dict(), "environment": environment(engine),
               "scenarios": [asdict(s) for s in scenarios], "rows": rows, "claims": claims,
               "timings": {"data_s": data_s, "estimate_s": est_s, **model.timings}}
    description += (
        f"  Beside the filters: the same filters with the constant-p model of {label} "
        f"(`ParameterModel(changes=False)`, the recipe before p could change), rROM-KF and the KF at the true "
        f"{label}(t).  Re-acquired: |{label}-hat - {label}| <= {study.p_tol:g} from then to the next change; "
        f"settled: more than {study.settle:g} time units after a change (or the start)."
    )
    summary = drift_markdown(title, description, rows, claims, scenarios, scored["labels"])
    write_results(out, results, series, summary)
    if figures:
        t0 = time.perf_counter()
        drift_figures(out / "series.nc", out / "figures", label)
        results["timings"]["figures_s"] = time.perf_counter() - t0
    results["timings"]["total_s"] = time.perf_counter() - t_start
    write_results(out, results, series, summary)
    log(f"results written to {out} in {results['timings']['total_s']:.1f} s")
    return results


# ------------------------------------------------------------------ the cylinder


@dataclass(frozen=True)
class CylinderDriftStudy(_DriftConfig):
    """Config of ``cylinder-drift``: the model of the cylinder study ``base`` (its cached OpenFOAM cases, rank,
    D-optimal sensors, noise) fitted with ``recipe``, estimating one OpenFOAM run whose Re jumps ``low`` ->
    ``high`` at ``change`` and back at ``2 change``, ``3 change`` time units in all (restarted from the settled
    case at ``low``; :func:`dualest.systems.cylinder.simulate_cylinder_schedule`), over ``noise_draws`` draws."""

    name: str = "cylinder-drift"
    base: CylinderStudy = field(default_factory=CylinderStudy)
    recipe: Recipe = field(default_factory=changing)
    low: float = 60.0
    high: float = 80.0
    change: float = 30.0
    # Training runs on the way to a limit cycle: (from, to) runs at the constant Re ``to`` restarted from the
    # settled field at ``from`` (both training Re), each ``transient_time`` long, added to the training set, whose
    # limit-cycle runs are then cut into windows of that length.  None of them is the test run's path 60 <-> 80.
    transients: tuple[tuple[float, float], ...] = ((50.0, 60.0), (60.0, 70.0), (70.0, 80.0), (90.0, 80.0),
                                                   (80.0, 70.0), (70.0, 60.0))
    transient_time: float = 50.0
    noise_draws: int = 10
    seed: int = 0
    p_tol: float = 2.0
    settle: float = 5.0
    expected_max_reacquisition: float = 30.0
    expected_max_ramp_lag: float = 5.0  # (no ramp here)
    expected_max_ratio_to_rrom: float = 2.0
    expected_coverage: tuple[float, float] = (0.85, 0.99)
    expected_max_constant_ratio: float = 1.1  # (no constant scenario here)

    def __post_init__(self):
        if not isinstance(self.base, CylinderStudy):
            raise ConfigError(f"base must be a CylinderStudy, got {self.base!r}")
        lo, hi = min(self.base.train_params), max(self.base.train_params)
        if not lo <= self.low < self.high <= hi:
            raise ConfigError(f"need {lo} <= low < high <= {hi}, got low={self.low}, high={self.high}")
        if not (self.change > 0 and self.noise_draws >= 1 and self.p_tol > 0 and self.settle > 0):
            raise ConfigError("change, p_tol and settle must be positive and noise_draws >= 1")
        object.__setattr__(self, "transients", tuple((float(a), float(b)) for a, b in self.transients))
        for a, b in self.transients:
            if a == b or a not in self.base.train_params or b not in self.base.train_params:
                raise ConfigError(f"a transient (from, to) needs two different training Re "
                                  f"{list(self.base.train_params)}, got ({a:g}, {b:g})")
        if self.transients:
            dt, n_train = self.base.fom.sample_interval, self.base.fom.n_snapshots - self.base.train_start
            m = self.transient_time / dt
            if not (abs(m - round(m)) < 1e-9 and 2 <= round(m) <= n_train):
                raise ConfigError(f"transient_time must be a multiple of the snapshot interval {dt:g} between "
                                  f"{2 * dt:g} and the training runs' {n_train * dt:g}, got {self.transient_time!r}")

    @classmethod
    def quick(cls) -> "CylinderDriftStudy":
        """The CI size: the quick cylinder study's mesh and model, jumps 10 time units apart, two draws."""
        return cls(name="cylinder-drift-quick", base=CylinderStudy.quick(), change=10.0, noise_draws=2, p_tol=4.0,
                   expected_max_reacquisition=10.0, transients=((100.0, 80.0),), transient_time=10.0)

    def schedule(self) -> Schedule:
        c = self.change
        return Schedule([c, c, 2 * c, 2 * c], [self.low, self.high, self.high, self.low])


def transient_runs(study: CylinderDriftStudy, workdir: Path, n_jobs: int | None = None, progress: bool = True
                   ) -> list:
    """The OpenFOAM runs of ``study.transients`` (cached; :func:`~dualest.systems.cylinder.simulate_cylinder_schedule`
    from the settled case at ``from``), ``n_jobs`` at a time (default 2)."""
    from concurrent.futures import ThreadPoolExecutor

    from ..systems import cylinder as fom

    def one(pair):
        a, b = pair
        return fom.simulate_cylinder_schedule(study.base.fom, Schedule([0.0, 0.0], [a, b]), workdir,
                                              duration=study.transient_time, progress=progress)

    with ThreadPoolExecutor(max(1, n_jobs or 2)) as pool:
        return list(pool.map(one, study.transients))


def with_transients(study: CylinderDriftStudy, train: TrajectorySet, runs) -> TrajectorySet:
    """``train`` (the limit-cycle runs) cut into windows of ``transient_time`` and the transient ``runs``
    (:func:`transient_runs`) beside them, each at its own constant Re; ``train`` itself without transients."""
    if not study.transients:
        return train
    m = int(round(study.transient_time / train.dt))
    wins = [train.window(k * m, m) for k in range(train.n_time // m)]
    extra = [r.trajectory_set() for r in runs]
    snaps = np.concatenate([w.snapshots for w in wins] + [x.snapshots[:, :m] for x in extra])
    params = np.concatenate([w.params for w in wins] + [x.params for x in extra])
    return replace(train, snapshots=snaps, params=params, t0=0.0, param_series=None,
                   provenance={**train.provenance, "transients": [list(t) for t in study.transients],
                               "transient_time": study.transient_time})


def _transients_text(study: CylinderDriftStudy) -> str:
    if not study.transients:
        return ""
    pairs = ", ".join(f"{a:g} -> {b:g}" for a, b in study.transients)
    return (f", trained also on runs of {study.transient_time:g} time units at a constant Re restarted from another "
            f"Re's settled field ({pairs}), its limit-cycle runs cut into windows of that length")


def run_cylinder(study: CylinderDriftStudy, out, cache_dir=None, overwrite=False, log=print, figures=True,
                 engine="numba", n_jobs=None) -> dict:
    """Fit the cylinder study's model, run (or load) the OpenFOAM run with the Re schedule and write the results."""
    import time

    from ..model import fit
    from ..study import prepare_out_dir
    from ..systems import cylinder as fom
    from .cylinder import load_or_generate, sensors_for, split

    if cache_dir is None:
        raise ConfigError("the cylinder drift study needs a cache folder for its OpenFOAM cases (omit --no-cache)")
    t_start = time.perf_counter()
    out = prepare_out_dir(Path(out), overwrite)
    b = study.base
    # the model is fitted on the training cases only: the base study's test cases are not simulated
    only_train = replace(b, test_params=())
    data, runs, _ = load_or_generate(only_train, Path(cache_dir), log, n_jobs)
    train, _ = split(only_train, data, runs)
    design = sensors_for(b, data.coords["cell_centres"], train)
    if study.transients:
        t0 = time.perf_counter()
        train = with_transients(study, train, transient_runs(study, Path(cache_dir) / "cylinder", n_jobs))
        log(f"{len(study.transients)} transient runs ready in {time.perf_counter() - t0:.1f} s; training on "
            f"{train.n_traj} trajectories of {train.n_time} snapshots")
    model = fit(train, b.rank, None if callable(design) else design, b.noise_std, study.recipe, seed=b.seed,
                engine=engine, sensor_design=design if callable(design) else None, log=log)
    t0 = time.perf_counter()
    sched = fom.simulate_cylinder_schedule(b.fom, study.schedule(), Path(cache_dir) / "cylinder",
                                           duration=3 * study.change)
    ts = sched.trajectory_set()
    log(f"the run with Re {study.low:g} -> {study.high:g} -> {study.low:g} ready in {time.perf_counter() - t0:.1f} s "
        f"({ts.n_time} snapshots)")
    scenario = Scenario(f"jump-{study.low:g}-{study.high:g}-{study.low:g}", "jump", (study.change, 2 * study.change))
    description = (
        f"The `{b.name}` model (2D flow past a cylinder, OpenFOAM, training Re = {list(b.train_params)}, "
        f"r = {b.rank}, {len(model.sensors.indices) // 2} D-optimal velocity sensors, noise std {b.noise_std}; "
        f"the recipe's Re may change: {study.recipe.tuning.parameter.changes}){_transients_text(study)} on one "
        f"OpenFOAM run restarted from "
        f"the settled case at Re {study.low:g}, whose Re jumps to {study.high:g} at t = {study.change:g} and back at "
        f"t = {2 * study.change:g} ({ts.n_time} snapshots every {b.fom.sample_interval:g}), {study.noise_draws} "
        f"noise draws.  The wake takes longer than {study.change:g} time units to reach the new limit cycle after a "
        f"jump (its lift amplitude is still 8-13% off at the end of each segment, see "
        f"`dualest.systems.cylinder.scheduled`): the truth here is the physical Re, not a settled state."
    )
    return _finish(study, out, model, [ts], [scenario], b.fom.sample_interval, time.perf_counter() - t0, t_start,
                   f"The cylinder with a Reynolds number that changes: `{study.name}`", description, "Re", figures,
                   engine, log)
