"""The paper's Burgers study (Sec. V-A), as one named config with its expected numbers.

Data: for every parameter in ``train_params`` and ``test_params`` the forced
Burgers equation is integrated from ``u0 = 0`` (zero mean; the mean of u is
conserved, so every run lies on the same zero-mean attractor), the first
``transient_time`` time units are discarded, and the post-transient trajectory
is kept.  Training uses its first ``n_train_snapshots`` snapshots for the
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

import numpy as np

from .. import __version__
from ..data import TrajectorySet, load_trajectories, save_trajectories
from ..errors import ConfigError, CorruptDataError
from ..pipeline import Tuning
from ..systems import burgers


@dataclass(frozen=True)
class BurgersStudy:
    """Config of the Burgers study; ``expected`` holds the numbers it must reach."""

    name: str = "burgers"
    solver: burgers.BurgersConfig = field(default_factory=burgers.BurgersConfig)
    train_params: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    test_params: tuple[float, ...] = (0.3, 0.5, 0.7, 0.9)
    transient_time: float = 60.0
    n_train_snapshots: int = 2001
    n_steps: int = 2000
    n_initial_conditions: int = 5
    rank: int = 10
    local_rank: int | None = None
    weights: str = "softmax"
    eps: float = 1e-2
    n_sensors: int = 4
    noise_std: float = 0.05
    seed: int = 0
    p_tol: float = 0.01
    tuning: Tuning = field(default_factory=Tuning)
    # Targets (issue 2 / the paper's claims) checked on the test parameters.
    expected_min_error_ratio: float = 5.0
    expected_max_param_error: float = 0.01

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
        for name in ("n_train_snapshots", "n_steps", "n_initial_conditions", "rank", "n_sensors"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.rank > self.n_train_snapshots - 1:
            raise ConfigError(f"rank {self.rank} exceeds the {self.n_train_snapshots - 1} snapshot pairs")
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
            transient_time=60.0,
            n_train_snapshots=401,
            n_steps=400,
            n_initial_conditions=2,
        )

    # ----------------------------------------------------------------- derived
    @property
    def all_params(self) -> tuple[float, ...]:
        return tuple(sorted(self.train_params + self.test_params))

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

    def data_key(self) -> str:
        blob = json.dumps(self.data_config(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["version"] = __version__
        return d


def generate(study: BurgersStudy) -> TrajectorySet:
    """Simulate all parameters in one batched call and drop the transient."""
    cfg = study.solver
    ps = np.array(study.all_params)
    u0s = np.zeros((len(ps), cfg.n))
    Z = burgers.simulate_batch(cfg, ps, u0s, study.n_transient + study.n_keep)
    Z = np.asarray(Z)[:, study.n_transient :]
    return TrajectorySet(
        snapshots=Z,
        params=ps,
        dt=cfg.dt,
        coords={"x": burgers.grid(cfg)},
        provenance={**study.data_config(), "t_start": study.transient_time, "dualest": __version__},
    )


def load_or_generate(study: BurgersStudy, cache_dir: Path | None, log=print) -> tuple[TrajectorySet, bool]:
    """Cached data for ``study`` (by the hash of its data config), simulating if absent or corrupt.

    Returns the data and whether it came from the cache.
    """
    if cache_dir is None:
        return generate(study), False
    path = Path(cache_dir) / f"burgers-{study.data_key()}.nc"
    if path.exists():
        try:
            ts = load_trajectories(path)
            if ts.provenance.get("params") == list(study.all_params):
                return ts, True
            log(f"cache entry {path} does not match the config; regenerating")
        except CorruptDataError as exc:
            log(f"cache entry failed verification ({exc}); regenerating")
    ts = generate(study)
    save_trajectories(ts, path)
    return ts, False


def split(study: BurgersStudy, data: TrajectorySet) -> tuple[TrajectorySet, np.ndarray, np.ndarray, np.ndarray]:
    """Training set, and reference runs ``z`` (batch, n_steps, n) with their ``p`` and IC index."""
    p_index = {float(p): i for i, p in enumerate(data.params)}
    train_idx = [p_index[float(p)] for p in study.train_params]
    train = data.select(train_idx).window(0, study.n_train_snapshots)
    zs, ps, ics = [], [], []
    for p in study.all_params:
        traj = data.snapshots[p_index[float(p)]]
        for j, off in enumerate(study.offsets(p)):
            zs.append(traj[off : off + study.n_steps])
            ps.append(p)
            ics.append(j)
    return train, np.stack(zs), np.array(ps), np.array(ics)


def with_overrides(study: BurgersStudy, **kw) -> BurgersStudy:
    return replace(study, **kw)
