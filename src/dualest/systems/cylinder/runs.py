"""Finished, post-processed runs, cached per ``(Re, alpha)``: :func:`simulate_cylinder`.

:func:`postprocess_case` measures the transient and the Strouhal number of a
solved case and chooses the kept snapshots; :func:`run_point` makes, runs
(continuing runs whose transient needs longer), post-processes and caches one
case, from rest or continued from the settled field of another run;
:func:`simulate_cylinder` runs one case per Reynolds number (at one rotation
rate ``alpha``) side by side, on threads here or as tasks of a dask.distributed
client (:func:`dualest.sweep.run_cases`, the same submission for both), the
continued ones after their sources (:func:`continuation_plan`);
:func:`simulate_cylinder_grid` does the same for a tensor grid of
``(Re, alpha)`` and returns the kept snapshots as arrays (:class:`CylinderGrid`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ...errors import ConfigError, NotSettledError, RunTooShortError
from .case import case_name, make_case, set_viscosity
from .config import (MARKER_NAME, CylinderConfig, check_rotation_rate, config_hash, continued_hash,
                     mesh_cell_count)
from .foam import _time_dirs, check_ranks, copy_restart, extend_case, require_openfoam, run_case
from .reader import cell_centres, lift_coefficient, probe_velocity, read_snapshots, snapshot_times
from .signals import settled_time, strouhal, williamson_strouhal

__all__ = [
    "CaseTask",
    "CylinderRun",
    "continuation_plan",
    "RunTooShortError",
    "load_run",
    "postprocess_case",
    "run_key",
    "run_point",
    "simulate_cylinder",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CylinderRun:
    """A finished, post-processed case (metadata only; snapshots are read on demand).

    ``snapshot_times`` are the ``n_snapshots`` post-transient sampling times
    kept; ``settled_time`` is the measured end of the transient (lift envelope,
    :func:`settled_time`); ``strouhal`` is measured on the lift after
    ``settled_time``, ``strouhal_probe`` on the transverse velocity at the first
    probe point; ``end_time`` is the time simulated (``cfg.end_time`` or more
    if the run had to be continued); ``wall_time_s`` is the wall time of the
    OpenFOAM runs; ``alpha`` the cylinder's rotation rate ``Omega D / (2 U)``
    (:func:`~dualest.systems.cylinder.case.make_case`).  A run continued from
    another's settled field (:func:`run_point`) names that case (``source``, a
    folder beside it) and its key (``source_hash``) and starts at ``t_start``
    (the source's last time; 0 for a run from rest).  ``williamson`` is the
    fit for the non-rotating cylinder at ``Re`` whatever ``alpha`` is, so for
    ``alpha != 0`` :attr:`strouhal_error` measures the change the rotation makes.
    """

    Re: float
    case: Path
    config_hash: str
    n_cells: int
    settled_time: float
    strouhal: float
    strouhal_probe: float
    williamson: float
    snapshot_times: FloatArray = field(repr=False)
    end_time: float
    wall_time_s: float
    cached: bool = False
    alpha: float = 0.0
    source: str | None = None
    source_hash: str | None = None
    t_start: float = 0.0

    @property
    def strouhal_error(self) -> float:
        """Relative error of the measured Strouhal number against Williamson's fit."""
        return self.strouhal / self.williamson - 1.0

    def snapshots(self, dtype: type = np.float64) -> tuple[FloatArray, FloatArray]:
        """``(times, Z)`` of the kept snapshots (see :func:`read_snapshots`)."""
        return read_snapshots(self.case, self.snapshot_times, dtype=dtype)

    def cell_centres(self) -> FloatArray:
        """Cell centres ``(ncells, 2)``."""
        return cell_centres(self.case)

    def to_json(self) -> dict[str, object]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["case"] = str(self.case)
        d["snapshot_times"] = [float(x) for x in self.snapshot_times]
        d.pop("cached")
        if self.alpha == 0.0:  # the marker of a non-rotating run is laid out as it always was
            d.pop("alpha")
        if self.source is None:  # as is that of a run from rest
            for k in ("source", "source_hash", "t_start"):
                d.pop(k)
        return d


def postprocess_case(case: str | os.PathLike[str], cfg: CylinderConfig, Re: float,
                     wall_time_s: float = float("nan"), alpha: float = 0.0) -> CylinderRun:
    """Measure the transient and the Strouhal number; choose the kept snapshots.

    The transient ends at :func:`settled_time` of the lift coefficient; the
    Strouhal number is measured on the lift after it (and, as a check, on the
    transverse velocity at the first probe); the kept snapshots are the first
    ``cfg.n_snapshots`` written at or after it.  Raises
    :class:`RunTooShortError` (a ``ValueError``, with the end time that should
    suffice) if the envelope has not settled or too few snapshots follow.
    ``alpha`` is the rotation rate the case was made with (recorded in the run).
    """
    alpha = check_rotation_rate(alpha)
    case = Path(case)
    t, cl = lift_coefficient(case)
    try:
        t_set = settled_time(t, cl, rel_tol=cfg.settle_rel_tol, n_cycles=cfg.settle_cycles)
    except NotSettledError as exc:
        t0 = float(t[0]) - cfg.dt  # the run's start: 0 from rest, the restart time if continued
        settle = exc.estimated_time if exc.estimated_time is not None else t0 + 1.5 * (float(t[-1]) - t0)
        need = max(settle, float(t[-1]) + 10.0) + (cfg.n_snapshots + 4) * cfg.sample_interval
        raise RunTooShortError(f"{case}: {exc}", need) from None
    # the snapshots first: a run that settled just before its end has too little signal after it for a frequency
    avail = snapshot_times(case)
    kept = avail[avail >= t_set - 1e-9][: cfg.n_snapshots]
    if len(kept) < cfg.n_snapshots:
        need = max(t_set, cfg.write_start) + (cfg.n_snapshots + 1) * cfg.sample_interval
        raise RunTooShortError(
            f"{case}: only {len(kept)} snapshots after the transient (settled at t = {t_set:.2f}); "
            f"need {cfg.n_snapshots}: set end_time >= {need:.0f}",
            need,
        )
    m = t >= t_set
    st = strouhal(t[m], cl[m])
    tp, up = probe_velocity(case)
    mp = tp >= t_set
    st_probe = strouhal(tp[mp], up[mp, 0, 1])
    return CylinderRun(
        Re=float(Re), alpha=alpha, case=case, config_hash=config_hash(cfg, Re, alpha),
        n_cells=mesh_cell_count(cfg),
        settled_time=t_set, strouhal=st, strouhal_probe=st_probe,
        williamson=float(williamson_strouhal(Re)), snapshot_times=kept,
        end_time=float(t[-1]), wall_time_s=wall_time_s,
    )


def _write_marker(run: CylinderRun) -> None:
    tmp = run.case / (MARKER_NAME + ".tmp")
    tmp.write_text(json.dumps(run.to_json(), indent=1))
    os.replace(tmp, run.case / MARKER_NAME)


def run_key(cfg: CylinderConfig, run: CylinderRun) -> str:
    """The cache key ``run`` should carry as a run of ``cfg``: :func:`config_hash` from rest,
    :func:`continued_hash` of its source's key if continued."""
    if run.source_hash is None:
        return config_hash(cfg, run.Re, run.alpha)
    return continued_hash(cfg, run.Re, run.alpha, run.source_hash)


def load_run(case: str | os.PathLike[str], cfg: CylinderConfig | None = None,
             Re: float | None = None, alpha: float = 0.0, key: str | None = None) -> CylinderRun | None:
    """The cached :class:`CylinderRun` of ``case``, or ``None`` if absent or stale.

    With ``cfg`` and ``Re`` given, the marker's config hash must match ``key``
    (default: that of ``(cfg, Re, alpha)``, a run from rest).  A marker
    without ``alpha`` is a non-rotating run, one without ``source`` a run from rest.
    """
    marker = Path(case) / MARKER_NAME
    try:
        d = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if cfg is not None and Re is not None and d.get("config_hash") != (key or config_hash(cfg, Re, alpha)):
        return None
    d["case"] = Path(case)
    d["snapshot_times"] = np.asarray(d["snapshot_times"], dtype=float)
    return CylinderRun(**d, cached=True)


def _prune(case: Path, keep: FloatArray) -> None:
    """Delete time directories that hold no kept snapshot (keeps 0 and the last one)."""
    dirs = _time_dirs(case)
    last = dirs[-1][0] if dirs else None
    for t, p in dirs:
        if t == 0 or t == last:
            continue
        if keep.size and np.min(np.abs(keep - t)) < 1e-6:
            continue
        shutil.rmtree(p)


def simulate_cylinder(
    cfg: CylinderConfig,
    Re_values: Sequence[float],
    workdir: str | os.PathLike[str],
    *,
    alpha: float | Sequence[float] = 0.0,
    n_jobs: int | None = None,
    nice: int | None = 19,
    force: bool = False,
    prune: bool = True,
    progress: bool = True,
    max_end_time: float | None = None,
    seeds: int | None = None,
    client=None,
    ranks: int = 1,
) -> list[CylinderRun]:
    """Run (or load from cache) one case per Reynolds number; return them in order.

    Cases live in ``workdir/<case_name(cfg, Re, alpha)>`` (``Re<Re>-<hash>``
    without rotation).  A case whose marker file
    (``dualest-run.json``, written atomically after a successful run and
    post-processing) carries the current config hash is reused; any other
    directory there (an interrupted or stale run) is regenerated from scratch,
    so an interrupted generation resumes where it stopped.  Independent Re
    values run side by side, one OpenFOAM case each, at most
    ``n_jobs`` at once on threads of this process (default: ``min(len(Re_values), os.cpu_count())``),
    or with a ``dask.distributed`` ``client`` each case one task on its workers
    (:func:`dualest.sweep.run_cases`; a worker killed mid-case leaves a folder
    without a current marker, which the rerun task regenerates).
    With ``prune`` the time directories outside the kept snapshot window are
    deleted after post-processing.  ``force`` reruns cached cases.  A run
    that ends before its transient settles or before ``cfg.n_snapshots``
    snapshots follow it is continued (:func:`extend_case`) up to
    ``max_end_time`` (default ``3 * cfg.end_time``; for a continued case, that
    long after its start).  ``alpha`` is the
    cylinder's rotation rate, the same for every run or one per Re value
    (:func:`~dualest.systems.cylinder.case.make_case`; a bad one, or a
    sequence of another length, raises :class:`~dualest.errors.ConfigError`
    before anything runs).  ``ranks > 1`` runs each case's solver on that many
    MPI processes (:mod:`.foam`; the cache does not depend on it).

    Continuation (``seeds = k``): per rotation rate, the ``k`` highest Re run
    from rest (they settle fastest) and every other case starts from the
    settled field of the case ``k`` places above it in descending Re (its
    nearest neighbour in its chain; ``k`` chains, so ``k`` workers stay busy),
    once that one is done (:func:`continuation_plan`).  A continued case runs
    only until its own transient has settled and its ``n_snapshots`` follow
    (:func:`run_point`); its cache key and name include its source
    (:func:`~dualest.systems.cylinder.config.continued_hash`).  ``seeds=None``
    (default): every case from rest.
    """
    Re_values = [float(r) for r in Re_values]
    if isinstance(alpha, Sequence) or isinstance(alpha, np.ndarray):
        alphas = [check_rotation_rate(a) for a in alpha]
        if len(alphas) != len(Re_values):
            raise ConfigError(f"alpha: {len(alphas)} rotation rates for {len(Re_values)} Re values")
    else:
        alphas = [check_rotation_rate(alpha)] * len(Re_values)
    return _simulate_points(cfg, list(zip(Re_values, alphas)), workdir, n_jobs=n_jobs,
                            nice=nice, force=force, prune=prune, progress=progress,
                            max_end_time=max_end_time, seeds=seeds, client=client, ranks=ranks)


@dataclass(frozen=True)
class CaseTask:
    """One case of a sweep, as a task: what :func:`run_point` needs besides the run it may start from."""

    cfg: CylinderConfig
    Re: float
    alpha: float
    workdir: Path
    nice: int | None = 19
    force: bool = False
    prune: bool = True
    progress: bool = True
    max_end_time: float | None = None
    ranks: int = 1


def continuation_plan(points: Sequence[tuple[float, float]], seeds: int | None) -> list[int | None]:
    """The case each point starts from: ``None`` (from rest) or the index of another point.

    ``seeds=None``: all from rest.  ``seeds = k``: per rotation rate, the points sorted by descending
    ``Re``; the first ``k`` from rest, point ``i`` of that order from point ``i - k``.  Raises
    :class:`ConfigError` unless ``k`` is a positive integer, or for a repeated point.
    """
    if seeds is None:
        return [None] * len(points)
    if isinstance(seeds, bool) or not isinstance(seeds, numbers.Integral) or seeds < 1:
        raise ConfigError(f"seeds (cases from rest per rotation rate) must be a positive integer or None, "
                          f"got {seeds!r}")
    if len(set(points)) != len(points):
        raise ConfigError("continuation needs distinct (Re, alpha) points; got a repeated one")
    parents: list[int | None] = [None] * len(points)
    for a in sorted({p[1] for p in points}):
        order = sorted((i for i, p in enumerate(points) if p[1] == a), key=lambda i: -points[i][0])
        for k, i in enumerate(order):
            if k >= seeds:
                parents[i] = order[k - seeds]
    return parents


def _simulate_points(
    cfg: CylinderConfig,
    points: Sequence[tuple[float, float]],
    workdir: str | os.PathLike[str],
    *,
    n_jobs: int | None,
    nice: int | None,
    force: bool,
    prune: bool,
    progress: bool,
    max_end_time: float | None,
    seeds: int | None = None,
    client=None,
    ranks: int = 1,
) -> list[CylinderRun]:
    """:func:`simulate_cylinder` for a list of ``(Re, alpha)`` points (checked alphas)."""
    from ...sweep import run_cases

    workdir = Path(workdir)
    points = [(float(Re), float(a)) for Re, a in points]
    parents = continuation_plan(points, seeds)
    ranks = check_ranks(ranks)
    if client is not None and n_jobs is not None:
        raise ConfigError("give n_jobs (threads here) or a dask client, not both")
    workdir.mkdir(parents=True, exist_ok=True)
    tasks = [CaseTask(cfg, Re, a, workdir, nice, force, prune, progress, max_end_time, ranks) for Re, a in points]
    # submitted by depth (the seeds first), so each case's source is submitted before it
    depth = [_chain_length(parents, i) for i in range(len(points))]
    order = sorted(range(len(points)), key=lambda i: (depth[i], i))
    pos = {i: k for k, i in enumerate(order)}
    after = [None if parents[i] is None else pos[parents[i]] for i in order]
    if client is not None:
        out = run_cases(run_point, [tasks[i] for i in order], after=after, client=client)
    else:
        if n_jobs is None:
            n_jobs = min(len(points), os.cpu_count() or 1)
        out = run_cases(run_point, [tasks[i] for i in order], after=after, threads=max(1, n_jobs))
    runs: list[CylinderRun] = [None] * len(points)  # type: ignore[list-item]
    for k, i in enumerate(order):
        runs[i] = out[k]
    return runs


def _chain_length(parents: Sequence[int | None], i: int) -> int:
    n = 0
    while parents[i] is not None:
        i, n = parents[i], n + 1  # type: ignore[assignment]
    return n


def _max_duration(task: CaseTask) -> float:
    return task.max_end_time if task.max_end_time is not None else 3.0 * task.cfg.end_time


def run_point(task: CaseTask, source: CylinderRun | None = None) -> CylinderRun:
    """Run (or load from cache) one case: from rest, or continued from the finished run ``source``.

    From rest: :func:`make_case`, :func:`run_case` to ``cfg.end_time``.  Continued: a new case
    (:func:`copy_restart` of ``source``'s last full time, ``nu = 1 / Re``), run first for the shortest
    time that could do: ``settle_cycles + 2`` shedding periods (at ``source``'s Strouhal number), then
    ``n_snapshots`` sample intervals.  Either way the run is then extended
    (:func:`extend_case`) as far as :func:`postprocess_case` says it needs, until its transient has
    settled and ``n_snapshots`` follow; pruned, and its marker written last (atomically).  ``source``
    must be a run of the same config and rotation rate.
    """
    cfg, Re, alpha = task.cfg, task.Re, task.alpha
    if source is not None:
        if source.alpha != alpha or source.config_hash != run_key(cfg, source):
            raise ConfigError(f"{source.case} is not a run of this config at alpha = {alpha:g}: it cannot start "
                              f"Re = {Re:g}")
        key = continued_hash(cfg, Re, alpha, source.config_hash)
        path = task.workdir / case_name(cfg, Re, alpha, (source.Re, source.config_hash))
    else:
        key = config_hash(cfg, Re, alpha)
        path = task.workdir / case_name(cfg, Re, alpha)
    if not task.force:
        cached = load_run(path, cfg, Re, alpha, key=key)
        if cached is not None:
            if task.progress:
                print(f"[{path.name}] cached: St = {cached.strouhal:.4f}", file=sys.stderr)
            return cached
    run_kw = dict(nice=task.nice, progress=task.progress, ranks=task.ranks)
    if source is None:
        t_start = 0.0
        make_case(cfg, Re, path, alpha=alpha)
        wall = run_case(path, cfg, **run_kw)
        end = cfg.end_time
    else:
        require_openfoam()
        t_start = copy_restart(source.case, path, cfg.sample_interval)
        set_viscosity(path, Re)
        # the shortest run that could do: the cycles the criterion needs (at the source's period),
        # then the snapshots
        end = math.ceil(t_start + (cfg.settle_cycles + 2) / source.strouhal
                        + (cfg.n_snapshots + 1) * cfg.sample_interval)
        end = min(end, t_start + _max_duration(task))
        wall = extend_case(path, cfg, end, **run_kw)
    limit = t_start + _max_duration(task)
    while True:
        try:
            run = postprocess_case(path, cfg, Re, wall_time_s=wall, alpha=alpha)
            break
        except RunTooShortError as exc:
            if end >= limit - 1e-9:
                raise
            end = min(math.ceil(exc.needed_end_time), limit)
            if task.progress:
                print(f"[{path.name}] {exc}; continuing to t = {end:g}", file=sys.stderr)
            wall += extend_case(path, cfg, end, **run_kw)
    run = dataclasses.replace(run, wall_time_s=wall)
    if source is not None:
        run = dataclasses.replace(run, config_hash=key, source=source.case.name,
                                  source_hash=source.config_hash, t_start=t_start)
    if task.prune:
        _prune(path, run.snapshot_times)
    _write_marker(run)
    if task.progress:
        print(f"[{path.name}] done in {wall:.0f} s: settled at t = {run.settled_time:.1f}"
              + (f" ({run.settled_time - t_start:.1f} after the start from {source.case.name})" if source else "")
              + f", St = {run.strouhal:.4f} (Williamson {run.williamson:.4f}, "
              f"{100 * run.strouhal_error:+.2f}%)", file=sys.stderr)
    return run
