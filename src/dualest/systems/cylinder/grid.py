"""Cached runs on a tensor grid of ``(Re, alpha)``, as plain arrays: :func:`simulate_cylinder_grid`.

For a two-parameter study (Reynolds number and rotation rate ``alpha``):
every grid point is one constant-parameter run of
:func:`~dualest.systems.cylinder.runs.simulate_cylinder`'s machinery (same
cases, same cache, same post-processing), and :class:`CylinderGrid` holds
their kept snapshots, parameters, Strouhal numbers and lift signals as numpy
arrays, the grid flattened with ``Re`` as the slow and ``alpha`` as the fast
index (``numpy.meshgrid(..., indexing="ij")`` order).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigError, DataError
from .config import CylinderConfig, check_rotation_rate
from .reader import lift_coefficient
from .runs import CylinderRun, _simulate_points

__all__ = ["CylinderGrid", "simulate_cylinder_grid"]

FloatArray = NDArray[np.float64]


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class CylinderGrid:
    """The runs of a ``(Re, alpha)`` tensor grid as arrays (read-only).

    ``n = len(Re_values) * len(alphas)`` runs, run ``i = j * len(alphas) + k``
    at ``(Re_values[j], alphas[k])``:

    * ``snapshots`` ``(n, T, 2 * ncells)``: the ``T = cfg.n_snapshots`` kept
      post-transient snapshots of each run (layout of :func:`read_snapshots`),
      ``dt`` (``cfg.sample_interval``) apart;
    * ``params`` ``(n, 2)``: columns ``param_names = ("Re", "alpha")``;
    * ``snapshot_times`` ``(n, T)``: the OpenFOAM times of the snapshots (each
      run's kept window starts at its own settled time);
    * ``cell_centres`` ``(ncells, 2)`` (one mesh for all runs);
    * ``strouhal``, ``strouhal_probe``, ``settled_time`` ``(n,)``: as in
      :class:`CylinderRun`;
    * ``lift`` ``(n, L)``: the lift coefficient at every solver step
      (``lift_dt = cfg.dt``) over each run's kept snapshot window, so
      ``lift[i, k * cfg.steps_per_sample]`` is at ``snapshot_times[i, k]``;
    * ``runs``: the :class:`CylinderRun` of each point (cases, cache state).
    """

    Re_values: tuple[float, ...]
    alphas: tuple[float, ...]
    params: FloatArray = field(repr=False)
    snapshots: FloatArray = field(repr=False)
    snapshot_times: FloatArray = field(repr=False)
    dt: float
    cell_centres: FloatArray = field(repr=False)
    strouhal: FloatArray = field(repr=False)
    strouhal_probe: FloatArray = field(repr=False)
    settled_time: FloatArray = field(repr=False)
    lift: FloatArray = field(repr=False)
    lift_dt: float
    runs: tuple[CylinderRun, ...] = field(repr=False)
    param_names: tuple[str, str] = ("Re", "alpha")

    @property
    def shape(self) -> tuple[int, int]:
        """``(len(Re_values), len(alphas))``: reshape a per-run array ``(n,)`` to the grid with it."""
        return len(self.Re_values), len(self.alphas)

    @property
    def n_runs(self) -> int:
        return self.params.shape[0]

    @property
    def lift_mean(self) -> FloatArray:
        """Mean lift coefficient of each run over its kept window ``(n,)``."""
        return self.lift.mean(axis=1)

    @property
    def lift_amplitude(self) -> FloatArray:
        """Half the peak-to-peak lift coefficient of each run over its kept window ``(n,)``."""
        return 0.5 * np.ptp(self.lift, axis=1)

    def index(self, Re: float, alpha: float) -> int:
        """Row of the run at ``(Re, alpha)`` (exact grid values); ``KeyError`` if absent."""
        hits = np.flatnonzero((self.params[:, 0] == float(Re)) & (self.params[:, 1] == float(alpha)))
        if hits.size == 0:
            raise KeyError(f"no run at Re = {Re:g}, alpha = {alpha:g} in this grid")
        return int(hits[0])


def _axis(values: Sequence[float], name: str, check=None) -> tuple[float, ...]:
    try:
        out = tuple(float(v) if check is None else check(v) for v in values)
    except TypeError:
        raise ConfigError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if not out:
        raise ConfigError(f"{name} is empty: give at least one value")
    if len(set(out)) != len(out):
        raise ConfigError(f"{name} has repeated values: {list(out)}")
    return out


def _check_Re(Re: object) -> float:
    try:
        r = float(Re)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ConfigError(f"Re must be a number, got {Re!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise ConfigError(f"Re must be positive and finite, got {r!r}")
    return r


def simulate_cylinder_grid(
    cfg: CylinderConfig,
    Re_values: Sequence[float],
    alphas: Sequence[float],
    workdir: str | os.PathLike[str],
    *,
    n_jobs: int | None = None,
    nice: int | None = 19,
    force: bool = False,
    prune: bool = True,
    progress: bool = True,
    max_end_time: float | None = None,
    dtype: type = np.float64,
) -> CylinderGrid:
    """Run (or load from cache) every ``(Re, alpha)`` of the tensor grid; return :class:`CylinderGrid`.

    Each point is a case of :func:`simulate_cylinder` (same ``workdir`` layout
    and cache: the ``alpha = 0`` points are the non-rotating cases
    ``simulate_cylinder(cfg, Re_values, workdir)`` makes or reuses); the keyword
    arguments mean what they mean there, ``dtype`` is that of ``snapshots``.
    Empty or repeated axes, ``Re <= 0`` and bad ``alpha`` (non-finite or
    ``|alpha| > MAX_ROTATION_RATE``) raise :class:`~dualest.errors.ConfigError`
    before anything runs.
    """
    Re_axis = _axis(Re_values, "Re_values", _check_Re)
    alpha_axis = _axis(alphas, "alphas", check_rotation_rate)
    points = [(Re, a) for Re in Re_axis for a in alpha_axis]
    runs = _simulate_points(cfg, points, Path(workdir), n_jobs=n_jobs, nice=nice, force=force,
                            prune=prune, progress=progress, max_end_time=max_end_time)
    T = cfg.n_snapshots
    L = (T - 1) * cfg.steps_per_sample + 1
    snaps = np.empty((len(runs), T, 2 * cfg.n_cells), dtype=dtype)
    lift = np.empty((len(runs), L))
    for i, run in enumerate(runs):
        _, Z = run.snapshots(dtype=dtype)
        if Z.shape != snaps.shape[1:]:
            raise DataError(f"{run.case}: snapshots of shape {Z.shape}, expected {snaps.shape[1:]}")
        snaps[i] = Z
        t, cl = lift_coefficient(run.case)
        m = (t >= run.snapshot_times[0] - 1e-6) & (t <= run.snapshot_times[-1] + 1e-6)
        if m.sum() != L:
            raise DataError(f"{run.case}: {m.sum()} lift samples in the kept window, expected {L}")
        lift[i] = cl[m]
    return CylinderGrid(
        Re_values=Re_axis,
        alphas=alpha_axis,
        params=_frozen(np.array(points, dtype=float).reshape(-1, 2)),
        snapshots=_frozen(snaps),
        snapshot_times=_frozen(np.stack([r.snapshot_times for r in runs])),
        dt=float(cfg.sample_interval),
        cell_centres=_frozen(np.asarray(runs[0].cell_centres(), dtype=float)),
        strouhal=_frozen(np.array([r.strouhal for r in runs])),
        strouhal_probe=_frozen(np.array([r.strouhal_probe for r in runs])),
        settled_time=_frozen(np.array([r.settled_time for r in runs])),
        lift=_frozen(lift),
        lift_dt=float(cfg.dt),
        runs=tuple(runs),
    )
