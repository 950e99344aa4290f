"""Cached runs whose Reynolds number follows a piecewise-constant schedule: :func:`simulate_cylinder_schedule`.

A scheduled run starts from the settled case of the schedule's first Reynolds
number (:func:`~dualest.systems.cylinder.runs.simulate_cylinder`, cached): its
mesh, ``constant``, ``system``, ``0`` and last full time directory (``U``,
``p``, ``phi`` and the old-time levels) are copied into a new case
(:func:`~dualest.systems.cylinder.foam.copy_restart`, as for a continued
constant-``Re`` run), and the
solver is continued (:func:`~dualest.systems.cylinder.foam.extend_case`) one
constant segment at a time with ``nu = 1 / Re`` of that segment.  The field
is continuous across a change of ``Re``; only ``nu`` changes, so the
``backward`` scheme's old-time levels stay valid.  The wake takes longer
than 30 time units to reach the new limit cycle: on the production mesh,
30 units after a jump from Re 60 to 80 the Strouhal number (last 15 units)
is 1.2% and the lift amplitude 8% below the settled Re = 80 values, and 30
units after the jump back to 60, 1.8% and 13% above those of Re = 60.

Schedule time 0 is the base case's last time, which is the first kept
snapshot: the run keeps ``round(duration / sample_interval)`` snapshots at
``k * sample_interval``, ``k = 0, 1, ...`` (schedule time), each labelled with
the true ``Re`` there, right-continuous at a jump as
:class:`~dualest.schedule.Schedule` gives it.  Snapshot ``k`` then starts the
step run at ``Re_series[k]``, the labelling the filters use.

Cases live in ``workdir/sched-Re<first>-<hash>``; the hash covers the config,
the base ``Re`` and the (merged) constant segments, so equal schedules share
a case.  As for the constant-``Re`` cases, the marker file
(``dualest-run.json``) is written atomically only after a complete run; a
folder without a current marker is rebuilt from scratch.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigError, OpenFOAMError
from ...schedule import Schedule
from .config import CASE_FORMAT_VERSION, MARKER_NAME, CylinderConfig, mesh_cell_count
from .case import set_viscosity
from .foam import _time_dirs, copy_restart, extend_case, require_openfoam
from .reader import cell_centres, read_snapshots
from .runs import _prune, simulate_cylinder

__all__ = ["ScheduledRun", "load_scheduled_run", "schedule_hash", "schedule_segments", "simulate_cylinder_schedule"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ScheduledRun:
    """A finished scheduled run (metadata only; snapshots are read on demand).

    ``times`` are the kept snapshot times on the schedule's clock (``0, dt_s,
    ...``, ``dt_s = cfg.sample_interval``), ``Re_series`` the true ``Re`` at
    each; ``t_start`` is the OpenFOAM time of schedule time 0 (the base case's
    last time); ``segments`` the constant pieces ``(start, end, Re)`` that were
    run; ``schedule`` the same as a :class:`Schedule` (entries from 0 to the
    duration, with the base ``Re`` before a jump at 0); ``base_case`` the
    settled constant-``Re`` case it started from.
    """

    case: Path
    config_hash: str
    base_case: Path
    Re_base: float
    t_start: float
    segments: tuple[tuple[float, float, float], ...]
    times: FloatArray = field(repr=False)
    Re_series: FloatArray = field(repr=False)
    sample_interval: float
    n_cells: int
    wall_time_s: float
    cached: bool = False

    @property
    def schedule(self) -> Schedule:
        return _segments_schedule(self.Re_base, self.segments)

    @property
    def foam_times(self) -> FloatArray:
        """OpenFOAM times of the kept snapshots (``t_start + times``)."""
        return self.t_start + self.times

    def snapshots(self, dtype: type = np.float64) -> tuple[FloatArray, FloatArray]:
        """``(times, Z)``: schedule times and the snapshots (layout of :func:`read_snapshots`)."""
        _, Z = read_snapshots(self.case, self.foam_times, dtype=dtype)
        return self.times.copy(), Z

    def cell_centres(self) -> FloatArray:
        """Cell centres ``(ncells, 2)``."""
        return cell_centres(self.case)

    def trajectory_set(self, dtype: type = np.float64):
        """The run as a one-trajectory :class:`~dualest.data.TrajectorySet` with its true ``Re``.

        Laid out like the constant-``Re`` sets of the cylinder study
        (``dt = sample_interval``, ``t0 = 0``, coordinate ``cell_centres``),
        with ``params = Re_series[0]`` and ``param_series = Re_series[None]``.
        """
        from ...data import TrajectorySet

        _, Z = self.snapshots(dtype=dtype)
        return TrajectorySet(
            Z[None], [self.Re_series[0]], self.sample_interval, {"cell_centres": self.cell_centres()},
            {"schedule": self.schedule.to_dict(), "config_hash": self.config_hash,
             "base_case": self.base_case.name, "t_start": self.t_start},
            param_series=self.Re_series[None],
        )

    def to_json(self) -> dict[str, object]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["case"], d["base_case"] = str(self.case), self.base_case.name  # a sibling of case
        d["segments"] = [list(s) for s in self.segments]
        d["times"] = [float(x) for x in self.times]
        d["Re_series"] = [float(x) for x in self.Re_series]
        d.pop("cached")
        return d


def _on_grid(t: float, step: float) -> bool:
    return abs(t / step - round(t / step)) < 1e-6


def schedule_segments(schedule: Schedule, cfg: CylinderConfig, duration: float | None = None
                      ) -> tuple[float, list[tuple[float, float, float]]]:
    """``(Re_base, segments)`` of a piecewise-constant schedule; refuses any other.

    ``Re_base`` is the value before the schedule's first entry (the settled
    case the run starts from); ``segments`` are the constant pieces
    ``(start, end, Re)`` covering ``[0, duration]`` (default: the last entry's
    time), adjacent equal values merged.  Raises :class:`ConfigError` naming
    the problem for a ramp, ``Re <= 0``, an entry before time 0, a change or
    duration off the solver step, or a duration below one sample interval.
    """
    if not isinstance(schedule, Schedule):
        raise ConfigError(f"schedule must be a dualest.schedule.Schedule, got {type(schedule).__name__}")
    t, v = schedule.times, schedule.values
    if np.any(v <= 0):
        raise ConfigError(f"Re must be positive everywhere in the schedule, got {v[v <= 0][0]:g}")
    if t[0] < 0:
        raise ConfigError(f"schedule entries must be at times >= 0 (schedule time 0 is the start "
                          f"of the run), got t = {t[0]:g}")
    for i in range(t.size - 1):
        if t[i + 1] > t[i] and v[i + 1] != v[i]:
            raise ConfigError(
                f"the cylinder runs piecewise-constant schedules only: Re goes from {v[i]:g} to "
                f"{v[i + 1]:g} between t = {t[i]:g} and {t[i + 1]:g} (a ramp); make each change "
                f"a jump (two entries at the same time)")
    duration = float(t[-1] if duration is None else duration)
    if not duration >= cfg.sample_interval - 1e-9:
        raise ConfigError(f"the schedule lasts {duration:g}, shorter than one sample interval "
                          f"({cfg.sample_interval:g}): give a later last entry or a duration")
    if not _on_grid(duration, cfg.dt):
        raise ConfigError(f"the duration {duration:g} must be a multiple of the solver step dt = {cfg.dt:g}")
    cuts = sorted({0.0, duration, *(float(x) for x in t if 0 < x < duration)})
    segments: list[tuple[float, float, float]] = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        if not _on_grid(a, cfg.dt):
            raise ConfigError(f"Re changes at t = {a:g}, not a multiple of the solver step dt = {cfg.dt:g}")
        Re = float(schedule(a))
        if segments and segments[-1][2] == Re:
            segments[-1] = (segments[-1][0], b, Re)
        else:
            segments.append((a, b, Re))
    return float(v[0]), segments


def _segments_schedule(Re_base: float, segments) -> Schedule:
    times, values = [], []
    if segments[0][2] != Re_base:
        times.append(0.0)
        values.append(Re_base)
    for a, b, Re in segments:
        times += [a, b]
        values += [Re, Re]
    return Schedule(times, values)


def schedule_hash(cfg: CylinderConfig, Re_base: float, segments) -> str:
    """Stable 16-hex-digit cache key of a scheduled run (config, base Re, segments)."""
    payload = {"config": dataclasses.asdict(cfg), "Re_base": Re_base,
               "segments": [list(s) for s in segments], "format": CASE_FORMAT_VERSION, "kind": "schedule"}
    blob = json.dumps(payload, sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def load_scheduled_run(case: str | os.PathLike[str], key: str | None = None) -> ScheduledRun | None:
    """The cached :class:`ScheduledRun` of ``case``, or ``None`` if absent or stale (hash ``key``)."""
    try:
        d = json.loads((Path(case) / MARKER_NAME).read_text())
        if key is not None and d.get("config_hash") != key:
            return None
        d["case"], d["base_case"] = Path(case), Path(case).parent / d["base_case"]
        d["segments"] = tuple(tuple(s) for s in d["segments"])
        d["times"] = np.asarray(d["times"], dtype=float)
        d["Re_series"] = np.asarray(d["Re_series"], dtype=float)
        return ScheduledRun(**d, cached=True)
    except (OSError, ValueError, KeyError, TypeError):  # absent, half-written or of another layout
        return None


def simulate_cylinder_schedule(
    cfg: CylinderConfig,
    schedule: Schedule,
    workdir: str | os.PathLike[str],
    *,
    duration: float | None = None,
    nice: int | None = 19,
    progress: bool = True,
    force: bool = False,
) -> ScheduledRun:
    """Run (or load from cache) the cylinder with ``Re`` following a piecewise-constant ``schedule``.

    ``schedule`` runs from schedule time 0 to ``duration`` (default: its last
    entry's time); see the module docstring for the clock, the snapshots and
    the cache.  The base case (``simulate_cylinder(cfg, [schedule.values[0]],
    workdir)``) is reused from the cache or run first.  ``force`` reruns the
    scheduled part (not the base case).  Bad schedules raise
    :class:`ConfigError` (:func:`schedule_segments`).
    """
    Re_base, segments = schedule_segments(schedule, cfg, duration)
    workdir = Path(workdir)
    key = schedule_hash(cfg, Re_base, segments)
    path = workdir / f"sched-Re{Re_base:g}-{key[:8]}"
    if not force:
        cached = load_scheduled_run(path, key)
        if cached is not None:
            if progress:
                print(f"[{path.name}] cached", file=sys.stderr)
            return cached
    require_openfoam()
    (base,) = simulate_cylinder(cfg, [Re_base], workdir, nice=nice, progress=progress)
    t0 = _time.perf_counter()

    # a fresh copy of the base case's mesh, settings, 0 (cell centres) and restart fields
    last_t = copy_restart(base.case, path, cfg.sample_interval)
    for _, b, Re in segments:
        set_viscosity(path, Re)
        extend_case(path, cfg, last_t + b, nice=nice, progress=progress)

    n = round(segments[-1][1] / cfg.sample_interval)
    times = np.arange(n) * cfg.sample_interval
    foam_times = last_t + times
    written = np.array([t for t, p in _time_dirs(path) if (p / "U").is_file()])
    missing = [t for t in foam_times if np.min(np.abs(written - t)) > 1e-6]
    if missing:
        raise OpenFOAMError(f"{path}: no snapshot written at t = {missing[0]:g} "
                           f"({len(missing)} of {n} missing)")
    _prune(path, foam_times)
    run = ScheduledRun(
        case=path, config_hash=key, base_case=base.case, Re_base=Re_base, t_start=last_t,
        segments=tuple(segments), times=times,
        Re_series=np.asarray(_segments_schedule(Re_base, segments)(times), dtype=float).reshape(-1),
        sample_interval=cfg.sample_interval, n_cells=mesh_cell_count(cfg),
        wall_time_s=_time.perf_counter() - t0,
    )
    tmp = path / (MARKER_NAME + ".tmp")
    tmp.write_text(json.dumps(run.to_json(), indent=1))
    os.replace(tmp, path / MARKER_NAME)
    if progress:
        print(f"[{path.name}] done in {run.wall_time_s:.0f} s: {len(segments)} segments, "
              f"{n} snapshots", file=sys.stderr)
    return run
