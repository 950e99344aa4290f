"""The paper's Burgers study (Sec. V-A), as one named config with its expected numbers.

Data: for every parameter in ``train_params`` and ``test_params`` the forced
Burgers equation is integrated from ``u0 = 0`` (zero mean; the mean of u is
conserved, so every run lies on the same zero-mean attractor), the first
``transient_time`` = 20 time units are discarded, and the post-transient
trajectory is kept.  Why 20: trajectories started from seven distinct
zero-mean initial conditions agree to 1e-6 after at most 5 time units and to
round-off (1e-13) after 9.6 time units, for every training p (measured; see
:mod:`dualest.systems.burgers`); 20 doubles that.  Training uses its first ``n_train_snapshots`` snapshots for the
training parameters.  The ``n_initial_conditions`` reference trajectories for
each parameter start at distinct phases of the forcing period
``T = 2 pi / omega(p)`` (offsets ``j T / n_ic``, ``j = 0..n_ic-1``, rounded to
snapshots): the post-transient dynamics are periodic with the forcing, so
distinct initial conditions *of the reference state* are distinct points of the
limit cycle.  Each reference run has ``n_steps`` measurements.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import ClassVar

import numpy as np

from .._version import __version__
from ..data import TrajectorySet, load_trajectories, save_trajectories
from ._config import StudyConfig, check_recipe
from ..errors import ConfigError, CorruptDataError
from ..tuning import Recipe, paper, preset
from ..systems import burgers


DENSE_TEST_PARAMS = tuple(round(0.05 * k, 2) for k in range(1, 20) if k % 4)
"""Every 0.05 over [0.05, 0.95] but the training values 0.2, 0.4, 0.6, 0.8."""


@dataclass(frozen=True)
class BurgersStudy(StudyConfig):
    """Config of the Burgers study; ``expected`` holds the numbers it must reach."""

    name: str = "burgers"
    solver: burgers.BurgersConfig = field(default_factory=burgers.BurgersConfig)
    train_params: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    test_params: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9)
    transient_time: float = 20.0
    n_train_snapshots: int = 2001
    n_steps: int = 2000
    n_initial_conditions: int = 5
    rank: int = 10
    recipe: Recipe = field(default_factory=paper)
    n_sensors: int = 4
    noise_std: float = 0.05
    seed: int = 0
    noise_draws: int = 1  # > 1: also report the targets over that many sensor-noise draws
    p_tol: float = 0.01
    # Targets (the paper's claims) checked on the test parameters.
    expected_min_error_ratio: float = 5.0
    expected_max_param_error: float = 0.01
    # Optional target: the adaptive error at most this many times the known-p KF's on the same model.
    expected_max_known_p_ratio: float | None = None
    # Presets also run on the same data and sensors, reported beside the study's recipe.
    compare_presets: tuple[str, ...] = ()
    param_names: ClassVar[tuple[str, ...]] = ()  # the components of a vector parameter (burgers-2p)

    def __post_init__(self):
        all_p = list(self.train_params) + list(self.test_params)
        if len(self.train_params) < 2:
            raise ConfigError("train_params needs at least two values")
        if list(self.train_params) != sorted(set(self.train_params)):
            raise ConfigError(f"train_params must be sorted and distinct, got {self.train_params}")
        if any(not 0.0 <= p <= 1.0 for p in all_p):
            raise ConfigError(f"Burgers parameters must lie in [0, 1], got {all_p}")
        if set(self.test_params) & set(self.train_params):
            raise ConfigError("test_params must not repeat training parameters")
        for name in ("n_train_snapshots", "n_steps", "n_initial_conditions", "rank", "n_sensors", "noise_draws"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rank > self.n_train_snapshots - 1:
            raise ConfigError(f"rank {self.rank} exceeds the {self.n_train_snapshots - 1} snapshot pairs")
        check_recipe(self.recipe, self.train_params)
        if not self.transient_time >= 0:
            raise ConfigError(f"transient_time must be >= 0, got {self.transient_time}")
        if not self.noise_std > 0:
            raise ConfigError(f"noise_std must be positive, got {self.noise_std}")

    @classmethod
    def quick(cls) -> "BurgersStudy":
        """Tiny size for smoke tests: same method, shorter runs, fewer cases."""
        return cls(
            name="burgers-quick",
            test_params=(0.3, 0.7),
            n_train_snapshots=401,
            n_steps=400,
            n_initial_conditions=2,
        )

    @classmethod
    def dense(cls) -> "BurgersStudy":
        """Test values every 0.05 over [0.05, 0.95], not only the midpoints where the paper's softmax weights
        switch (the training values are reported too, apart); the recommended preset against its targets
        (final |p-hat - p| <= 0.005, error within 1.2x the known-p KF's), the paper's preset beside it."""
        from ..tuning import recommended

        return cls(
            name="burgers-dense",
            test_params=DENSE_TEST_PARAMS,
            recipe=recommended(),
            p_tol=0.005,
            expected_min_error_ratio=1.0,  # the ceiling here is the known-p KF (rROM-KF is 4.7x above it at 0.05)
            expected_max_param_error=0.005,
            expected_max_known_p_ratio=1.2,
            compare_presets=("paper",),
        )

    @classmethod
    def dense_quick(cls) -> "BurgersStudy":
        """:meth:`dense` at the quick size: three off-midpoint test values, short runs."""
        return replace(cls.dense(), name="burgers-dense-quick", test_params=(0.15, 0.45, 0.85), n_train_snapshots=401,
                       n_steps=400, n_initial_conditions=2, expected_max_param_error=0.05, p_tol=0.05,
                       expected_max_known_p_ratio=1.5)

    # ----------------------------------------------------------------- derived
    def offsets(self, p: float) -> list[int]:
        """Snapshot offsets of the reference initial conditions for parameter p."""
        _, omega = burgers.coefficients(self.solver, p)
        period = 2 * math.pi / omega / self.solver.dt
        return [int(round(j * period / self.n_initial_conditions)) for j in range(self.n_initial_conditions)]

    @property
    def n_transient(self) -> int:
        return int(round(self.transient_time / self.solver.dt))

    @property
    def n_keep(self) -> int:
        """Post-transient snapshots kept per parameter."""
        max_off = max(max(self.offsets(p)) for p in self.all_params)
        return max(self.n_train_snapshots, max_off + self.n_steps)

    def data_config(self) -> dict:
        """Everything the simulated data depends on (its cache key)."""
        return {
            "system": "burgers",
            "solver": asdict(self.solver),
            "params": list(self.all_params),
            "transient_time": self.transient_time,
            "n_keep": self.n_keep,
            "u0": "zeros",
            "format": 1,
        }



def _p_key(p):
    """A parameter as a JSON value and a dict key: a float, or a tuple of floats (a vector parameter)."""
    return tuple(float(v) for v in p) if np.ndim(p) else float(p)


def trajectory_key(study: BurgersStudy, p) -> str:
    """Cache key of the post-transient trajectory at ``p`` (hash of everything it depends on)."""
    cfg = study.data_config()
    key = _p_key(p)
    cfg = {k: v for k, v in cfg.items() if k != "params"} | {"p": list(key) if isinstance(key, tuple) else key}
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def generate(study: BurgersStudy, params=None) -> TrajectorySet:
    """Simulate the parameters ``params`` (default: all) in one batched call; drop the transient."""
    cfg = study.solver
    ps = np.array(study.all_params if params is None else params, dtype=float)
    u0s = np.zeros((len(ps), cfg.n))
    Z = burgers.simulate_batch(cfg, ps, u0s, study.n_transient + study.n_keep)
    Z = np.asarray(Z)[:, study.n_transient :]
    return TrajectorySet(
        snapshots=Z,
        params=ps,
        param_names=study.param_names,
        dt=cfg.dt,
        coords={"x": burgers.grid(cfg)},
        provenance={**study.data_config(), "params": ps.tolist(), "t_start": study.transient_time,
                    "dualest": __version__},
    )


def _simulate_and_save(task) -> list[str]:
    """One sweep case: simulate the parameters ``chunk`` (padded to the batch shape) and write each trajectory's
    cache file atomically; returns their paths."""
    study, chunk, padded, folder = task
    ts = generate(study, padded)
    paths = []
    for j, p in enumerate(chunk):
        path = Path(folder) / f"{trajectory_key(study, p)}.nc"
        save_trajectories(ts.select([j]), path)
        paths.append(str(path))
    return paths


def load_or_generate(
    study: BurgersStudy, cache_dir: Path | None, log=print, batch: int = 4, client=None
) -> tuple[TrajectorySet, bool]:
    """Data for every parameter of ``study``, one cache file per trajectory.

    Each trajectory is cached under ``<cache_dir>/burgers/<key>.nc`` (key: hash of
    its data config, see :func:`trajectory_key`), written atomically as soon as
    its batch of ``batch`` parameters is simulated.  An interrupted generation
    therefore resumes: finished trajectories are reused and only the missing
    ones are simulated (a kill loses at most one batch's work).  At this size the
    solver's cost per step is mostly fixed overhead, so a batch of 4 costs about
    1.3 times a batch of 2 (the quick study's 8 trajectories, compiled: 4.7 s in
    batches of 4, 7.1 s in batches of 2).  A cache file that fails to read or fails its checksum
    is simulated again.  With a ``dask.distributed`` ``client`` each batch is a task of
    :func:`dualest.sweep.run_cases` (a killed worker's batch is rerun elsewhere).  Returns the data and whether
    all of it came from the cache.
    """
    ps = list(study.all_params)
    if cache_dir is None:
        return generate(study), False
    folder = Path(cache_dir) / "burgers"
    for stale in folder.glob(".*.tmp"):  # left by a run killed mid-write
        stale.unlink(missing_ok=True)
    found: dict = {}
    for p in map(_p_key, ps):
        path = folder / f"{trajectory_key(study, p)}.nc"
        if not path.exists():
            continue
        try:
            ts = load_trajectories(path)
        except CorruptDataError as exc:
            log(f"cache entry failed verification ({exc}); simulating it again")
            continue
        if ts.params.tolist() == [list(p) if isinstance(p, tuple) else p] and ts.n_time == study.n_keep:
            found[p] = ts.snapshots[0]
        else:
            log(f"cache entry {path} does not match its config; simulating it again")
    missing = [p for p in map(_p_key, ps) if p not in found]
    if found:
        log(f"data cache: {len(found)} of {len(ps)} trajectories found in {folder}")
    tasks = []
    for i in range(0, len(missing), batch):
        chunk = missing[i : i + batch]
        padded = chunk + [chunk[-1]] * (batch - len(chunk))  # same batch shape: one compilation
        tasks.append((study, chunk, padded, str(folder)))
    if client is not None:
        from ..sweep import run_cases

        run_cases(_simulate_and_save, tasks, client=client, log=log)
    else:
        for k, task in enumerate(tasks):
            log(f"simulating p = {', '.join(_p_text(p) for p in task[1])} ({k + 1}/{len(tasks)} batches)")
            _simulate_and_save(task)
    for p in missing:
        found[p] = load_trajectories(folder / f"{trajectory_key(study, p)}.nc").snapshots[0]
    data = TrajectorySet(
        snapshots=np.stack([found[_p_key(p)] for p in ps]),
        params=np.array(ps, dtype=float),
        param_names=study.param_names,
        dt=study.solver.dt,
        coords={"x": burgers.grid(study.solver)},
        provenance={**study.data_config(), "t_start": study.transient_time, "dualest": __version__},
    )
    return data, not missing


def _p_text(p) -> str:
    return f"({', '.join(f'{v:.4g}' for v in p)})" if isinstance(p, tuple) else f"{p:g}"


def split(study: BurgersStudy, data: TrajectorySet):
    """Training set, and the reference runs (:class:`dualest.data.References`, windows of ``data``)."""
    from ..data import References

    p_index = {_p_key(p): i for i, p in enumerate(data.params)}
    train_idx = [p_index[_p_key(p)] for p in study.train_params]
    train = data.select(train_idx).window(0, study.n_train_snapshots)
    run_traj, starts, ics = [], [], []
    for p in study.all_params:
        for j, off in enumerate(study.offsets(p)):
            run_traj.append(p_index[_p_key(p)])
            starts.append(off)
            ics.append(j)
    refs = References(data.snapshots, data.params, np.array(run_traj), np.array(starts), np.array(ics), study.n_steps)
    return train, refs


# ------------------------------------------------------------------ the whole study

WEIGHT_DEMO_EPS = (0.5, 0.1, 0.01)
WEIGHT_DEMO_CENTERS = (0.2, 0.5, 0.8)


def weight_demo():
    """The paper's Fig. 1 data: softmax weights of the 3-point example for several eps."""
    import jax.numpy as jnp
    import xarray as xr

    from ..rom import SoftmaxWeights

    pg = np.linspace(0.0, 1.0, 501)
    c = jnp.asarray(WEIGHT_DEMO_CENTERS)
    w = np.stack([np.stack([np.asarray(SoftmaxWeights(e)(p, c, 1.0)) for p in pg]) for e in WEIGHT_DEMO_EPS])
    return xr.Dataset(
        {"weights": (("eps", "p_grid", "center"), w)},
        coords={"eps": list(WEIGHT_DEMO_EPS), "p_grid": pg, "center": list(WEIGHT_DEMO_CENTERS)},
    )


def run(study: BurgersStudy, out, cache_dir=None, overwrite=False, log=print, figures=True, engine="numba",
        n_jobs=None, client=None) -> dict:
    """Regenerate the whole Burgers study into ``out``; returns the results dict."""
    import time as _time

    from .. import plots, study as st
    from ..sensors import equally_spaced

    t_start = _time.perf_counter()
    out = st.prepare_out_dir(Path(out), overwrite)
    t0 = _time.perf_counter()
    data, cached = load_or_generate(study, cache_dir, log, client=client)
    t_data = _time.perf_counter() - t0
    log(
        f"data: {data.n_traj} trajectories x {data.n_time} snapshots "
        + ("(from cache)" if cached else f"simulated in {t_data:.1f} s")
    )
    train, refs = split(study, data)
    sensors = equally_spaced(study.solver.n, study.n_sensors)
    res = st.estimate_study(study, train, refs, sensors, engine=engine, log=log)
    beside = {}
    for name in study.compare_presets:
        log(f"the {name!r} preset on the same data")
        other = st.estimate_study(replace(study, recipe=preset(name)), train, refs, sensors, engine=engine, log=log)
        beside[name] = {"rows": other.results["rows"], "polytopic_fit": other.results["rom"]["polytopic_fit"]}
    series = res.series.merge(weight_demo())
    series["grid"] = (("space",), burgers.grid(study.solver))
    return st.finish_study(
        study, out, res, series, t_start=t_start, data_s=t_data, data_cached=cached,
        figures_fn=plots.burgers_figures if figures else None,
        summary_fn=lambda results: summary_markdown(study, results), engine=engine, log=log,
        extra={"beside": beside} if beside else None,
    )


def summary_markdown(study: BurgersStudy, results: dict) -> str:
    from ..study import summary_markdown as generic

    description = (
        f"Forced Burgers, n = {study.solver.n}, dt = {study.solver.dt}; training p = {list(study.train_params)}, "
        f"test p = {list(study.test_params)}; {study.n_train_snapshots} training snapshots per p after a "
        f"{study.transient_time:g} time-unit transient; r = {study.rank}; {study.n_sensors} point sensors, "
        f"noise std {study.noise_std}; {study.n_initial_conditions} initial conditions x {study.n_steps} steps "
        f"per p. Estimates start at x = 0, p = {np.mean(study.train_params):g}."
    )
    text = generic(
        study,
        results,
        title=f"Burgers study: `{study.name}`",
        description=description,
        label="p",
        bound_note="the steepest fronts, nu = 0.01, are poorly captured by the global basis",
    )
    from ..study.report import beside_markdown

    for name, other in results.get("beside", {}).items():
        text += "\n".join(beside_markdown(study, results["rows"], other["rows"], name)) + "\n"
    return text


# ------------------------------------------------------------------ ablation variants

from .variants import AblationData, Variant, compose, set_rom, set_tuning, variant_dict  # noqa: E402


def ablation_data(study: BurgersStudy, cache_dir: Path | None, log=print) -> AblationData:
    """The data of ``study`` loaded once; its ``inputs(config)`` are what :func:`run` estimates on
    (the split and the equally spaced sensors) for any config with the same data."""
    from ..sensors import equally_spaced

    data, _ = load_or_generate(study, cache_dir, log)
    key = study.data_config()

    def inputs(config: BurgersStudy):
        if config.data_config() != key:
            raise ConfigError(f"{config.name}: this config needs other data than {study.name}'s")
        train, refs = split(config, data)
        return train, refs, equally_spaced(config.solver.n, config.n_sensors)

    return AblationData(inputs)


def _linear_weights(s: BurgersStudy) -> BurgersStudy:
    from ..rom import LinearInterpWeights

    return set_rom(s, weights=LinearInterpWeights(power=s.recipe.rom.weights.power))


def _leave_one_out_q(s: BurgersStudy) -> BurgersStudy:
    return set_tuning(s, "process_noise", source="leave-one-out")


VARIANTS: dict[str, Variant] = variant_dict(
    Variant("leave-one-out-q", "process noise of the polytopic filters from the leave-one-out residuals of the "
            "polytopic model instead of the robust ROM's residuals", _leave_one_out_q),
    Variant("linear-weights", "piecewise-linear weights between neighbouring training p instead of softmax "
            "(eps = 1e-2)", _linear_weights),
    Variant("linear-weights-leave-one-out-q", "piecewise-linear weights and leave-one-out process noise",
            compose(_linear_weights, _leave_one_out_q)),
    Variant("recurrent-mkf", "the mKF's parameter filter also sees p through the state estimate's derivative "
            "d x_hat / d p (recurrent sensitivity)", lambda s: set_tuning(s, "mkf", sensitivity="recurrent")),
)
"""What the Burgers ablation compares with the study's own config (the paper's recipe)."""
