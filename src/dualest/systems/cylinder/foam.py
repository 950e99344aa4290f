"""Finding and running OpenFOAM on a case written by :func:`~dualest.systems.cylinder.case.make_case`.

:func:`run_case` meshes, initialises and solves a case; :func:`extend_case`
continues a finished one to a later end time; :func:`copy_restart` starts a
new case from the last full time directory of a finished one.  Every OpenFOAM
process is started through foamlib under ``nice -n 19`` by default, with its
log in ``log.<application>`` in the case; the solver is one serial process, or
with ``ranks = N > 1`` an MPI run of ``N`` processes (``decomposePar`` with the
``simple`` method, ``mpirun -np N <solver> -parallel``, ``reconstructPar``, the
``processor*`` folders removed: the case is left in the serial layout the
readers read, so a case's cache does not depend on its ranks).  A failure raises
:class:`~dualest.errors.OpenFOAMError` with the log tail, a missing
installation :class:`~dualest.errors.OpenFOAMNotFoundError` with a one-line
install hint.
"""

from __future__ import annotations

import numbers
import os
import shutil
import sys
import threading
import time as _time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ...errors import ConfigError, OpenFOAMError, OpenFOAMNotFoundError
from .config import CylinderConfig
from .mesh import initial_velocity

__all__ = [
    "DEBIAN_WM_PROJECT_DIR",
    "check_ranks",
    "copy_restart",
    "extend_case",
    "install_hint",
    "openfoam_available",
    "require_openfoam",
    "run_case",
]

#: Default location of the OpenFOAM installation of Debian's ``openfoam`` package.
DEBIAN_WM_PROJECT_DIR = "/usr/share/openfoam"

_INSTALL_LINE = (
    "OpenFOAM not found (need blockMesh, pimpleFoam and postProcess on PATH): "
    "install it with `apt-get install -y openfoam` (Debian/Ubuntu, as root; "
    "or run scripts/install_openfoam.sh)"
)


def install_hint() -> str:
    """The one-line message naming what to install."""
    return _INSTALL_LINE


def openfoam_available() -> bool:
    """True if ``blockMesh``, ``pimpleFoam`` and ``postProcess`` are on ``PATH``."""
    return all(shutil.which(exe) for exe in ("blockMesh", "pimpleFoam", "postProcess"))


def require_openfoam() -> None:
    """Raise :class:`OpenFOAMNotFoundError` (one line, says what to install) if missing."""
    if not openfoam_available():
        raise OpenFOAMNotFoundError(_INSTALL_LINE)
    try:
        import foamlib  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OpenFOAMNotFoundError("foamlib not found: install it with `pip install foamlib`") from exc


def _foam_env_prefix() -> list[str]:
    """``env WM_PROJECT_DIR=...`` when the user has not sourced an OpenFOAM environment."""
    if os.environ.get("WM_PROJECT_DIR"):
        return []
    return ["env", f"WM_PROJECT_DIR={DEBIAN_WM_PROJECT_DIR}"]


def _die_with_parent() -> list[str]:
    """``setpriv --pdeathsig KILL --`` where util-linux's ``setpriv`` is found: the OpenFOAM process is
    killed when the process (thread) that started it dies, so a sweep worker killed mid-case leaves no
    solver writing on into the folder its rerun rebuilds.  (With MPI this reaches ``mpirun``, whose ranks
    abort when it is gone.)"""
    return ["setpriv", "--pdeathsig", "KILL", "--"] if shutil.which("setpriv") else []


def _log_tail(path: Path, n: int = 30) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n:])


def _foam_run(case: Path, app: str, args: Sequence[str] = (), *, nice: int | None = 19,
              log_name: str | None = None, ranks: int = 1) -> Path:
    """Run one OpenFOAM application in ``case`` through foamlib; return its log path.

    ``ranks > 1``: ``mpirun --allow-run-as-root -np ranks app -parallel`` (the case decomposed first)."""
    from foamlib import CalledProcessError, FoamCase

    cmd = [*_foam_env_prefix(), *_die_with_parent()]
    if nice is not None:
        cmd += ["nice", "-n", str(nice)]  # inherited by the MPI ranks
    if ranks > 1:
        cmd += ["mpirun", "--allow-run-as-root", "-np", str(ranks), app, "-parallel", *args]
    else:
        cmd += [app, *args]
    log = case / (log_name or f"log.{app}")
    if log.exists():
        log.unlink()
    try:
        FoamCase(case).run(cmd, cpus=ranks, log=log.name, check=True)
    except CalledProcessError as exc:
        status = f"exit status {exc.returncode}"
        if exc.returncode is not None and exc.returncode < 0:
            import signal

            sig = signal.Signals(-exc.returncode).name
            status = f"killed by {sig}"
            if sig == "SIGFPE":
                status += ": the solution diverged (Courant number too large for dt?)"
        raise OpenFOAMError(
            f"{app} failed in {case} ({status}); last lines of {log}:\n{_log_tail(log)}"
        ) from None
    except FileNotFoundError as exc:
        raise OpenFOAMNotFoundError(_INSTALL_LINE) from exc
    # some OpenFOAM errors (FOAM FATAL ERROR) exit with status 0 in utilities
    tail = _log_tail(log, 60)
    if "FOAM FATAL" in tail:
        raise OpenFOAMError(f"{app} reported a fatal error in {case}; last lines of {log}:\n{tail}")
    return log


def _latest_log_time(log: Path) -> float | None:
    """Last ``Time = t`` written by a solver into ``log`` (cheap tail read)."""
    try:
        with log.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            chunk = fh.read().decode(errors="replace")
    except OSError:
        return None
    for line in reversed(chunk.splitlines()):
        if line.startswith("Time = "):
            try:
                return float(line.split()[2])
            except (IndexError, ValueError):
                return None
    return None


def _progress_printer(label: str, end_time: float, start_time: float = 0.0
                      ) -> Callable[[float | None, float], None]:
    def report(t: float | None, elapsed: float) -> None:
        if t is None:
            return
        # the fraction of this run (a continued run starts at start_time)
        frac = (t - start_time) / (end_time - start_time) if end_time > start_time else 1.0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"[{label}] t = {t:7.2f} / {end_time:g} ({100 * frac:5.1f}%), "
              f"{elapsed:6.0f} s elapsed, ~{eta:5.0f} s left", file=sys.stderr, flush=True)
    return report


def run_case(
    case: str | os.PathLike[str],
    cfg: CylinderConfig,
    *,
    nice: int | None = 19,
    progress: bool | Callable[[float | None, float], None] = True,
    progress_interval: float = 30.0,
    ranks: int = 1,
) -> float:
    """Mesh, initialise and solve a case written by :func:`make_case`; return wall seconds.

    Runs ``blockMesh``, ``postProcess -func writeCellCentres`` (cell centres,
    needed for the initial field), writes the perturbed initial velocity of
    :func:`initial_velocity` into ``0/U``, then the solver, each as one serial
    process under ``nice -n {nice}`` (``nice=None``: no ``nice``).  Logs go to
    ``log.<application>`` in the case.  While the solver runs, the simulated
    time reached is reported every ``progress_interval`` seconds (to stderr, or
    to ``progress(t, elapsed_s)`` if a callable is given; ``False`` disables it).
    ``ranks > 1`` runs the solver on that many MPI processes (module docstring).

    Raises :class:`OpenFOAMNotFoundError` if OpenFOAM is missing and
    :class:`OpenFOAMError` (with the log tail) if any step fails.
    """
    from foamlib import FoamCase

    require_openfoam()
    ranks = check_ranks(ranks)
    case = Path(case)
    t0 = _time.perf_counter()
    _foam_run(case, "blockMesh", nice=nice)
    _foam_run(case, "postProcess", ["-func", "writeCellCentres", "-time", "0"], nice=nice)
    foam = FoamCase(case)
    xy = np.asarray(foam[0]["C"].internal_field, dtype=float)[:, :2]
    u0 = initial_velocity(cfg, xy)
    u_file = foam[0]["U"]
    u_file.internal_field = u0

    _run_solver(case, cfg, cfg.end_time, nice=nice, progress=progress,
                progress_interval=progress_interval, t0=t0, ranks=ranks)
    return _time.perf_counter() - t0


def check_ranks(ranks: object) -> int:
    """``ranks`` (MPI processes of a case's solver) as an int; :class:`ConfigError` unless an integer >= 1."""
    if isinstance(ranks, bool) or not isinstance(ranks, numbers.Integral) or ranks < 1:
        raise ConfigError(f"ranks (MPI processes per case) must be an integer >= 1, got {ranks!r}")
    return int(ranks)


def _decompose(case: Path, ranks: int, latest: bool, nice: int | None) -> None:
    """Split the case's latest time (or time 0) into ``ranks`` pieces (``simple``: equal cell counts along x)."""
    from foamlib import FoamFile

    d = FoamFile(case / "system" / "decomposeParDict")
    with d:
        d["FoamFile"] = {"version": 2.0, "format": "ascii", "class": "dictionary",
                         "location": '"system"', "object": "decomposeParDict"}
        d["numberOfSubdomains"] = ranks
        d["method"] = "simple"
        d["coeffs"] = {"n": [ranks, 1, 1]}
    _foam_run(case, "decomposePar", ["-force", *(["-latestTime"] if latest else [])], nice=nice)


def _reconstruct(case: Path, nice: int | None) -> None:
    """Gather the times the parallel run wrote into the serial layout; remove the ``processor*`` folders."""
    _foam_run(case, "reconstructPar", ["-newTimes"], nice=nice)
    for p in case.glob("processor*"):
        shutil.rmtree(p)


def _run_solver(case: Path, cfg: CylinderConfig, end_time: float, *, nice: int | None,
                progress: bool | Callable[[float | None, float], None],
                progress_interval: float, t0: float, start_time: float = 0.0, ranks: int = 1) -> None:
    """Run the solver with a progress monitor thread (reads the log's last ``Time =``); ``ranks > 1``:
    decomposed, on MPI, and reconstructed."""
    reporter: Callable[[float | None, float], None] | None
    if progress is True:
        reporter = _progress_printer(case.name, end_time, start_time)
    elif callable(progress):
        reporter = progress
    else:
        reporter = None
    stop = threading.Event()
    log_name = f"log.{cfg.solver}"
    if (case / log_name).exists():  # a continued run: keep the earlier log
        k = 1
        while (case / f"{log_name}.{k}").exists():
            k += 1
        (case / log_name).rename(case / f"{log_name}.{k}")
    log = case / log_name

    def monitor() -> None:
        while not stop.wait(progress_interval):
            assert reporter is not None
            reporter(_latest_log_time(log), _time.perf_counter() - t0)

    if ranks > 1:
        _decompose(case, ranks, latest=start_time > 0, nice=nice)
    thread = threading.Thread(target=monitor, daemon=True) if reporter else None
    if thread:
        thread.start()
    try:
        _foam_run(case, cfg.solver, nice=nice, ranks=ranks)
    finally:
        stop.set()
        if thread:
            thread.join()
    if reporter:
        reporter(_latest_log_time(log), _time.perf_counter() - t0)
    if ranks > 1:
        _reconstruct(case, nice)


def extend_case(
    case: str | os.PathLike[str],
    cfg: CylinderConfig,
    end_time: float,
    *,
    nice: int | None = 19,
    progress: bool | Callable[[float | None, float], None] = True,
    progress_interval: float = 30.0,
    ranks: int = 1,
) -> float:
    """Continue a finished case from its last full write to ``end_time``; return wall seconds.

    ``ranks`` as for :func:`run_case`.  The full fields (``U``, ``p``, ``phi`` and the old-time levels the
    ``backward`` scheme needs) are written only at the end time of a run, so
    the continuation is exact.  The function-object tables of the continuation
    go to ``postProcessing/<name>/<restart time>/`` and are concatenated by the
    readers.
    """
    from foamlib import FoamFile

    require_openfoam()
    ranks = check_ranks(ranks)
    case = Path(case)
    t0 = _time.perf_counter()
    dirs = _restart_times(case)
    if not dirs or dirs[-1] <= 0:
        raise OpenFOAMError(f"{case} has no full restart fields (U, p, phi); run it first")
    if end_time <= dirs[-1] + 0.5 * cfg.dt:
        return 0.0
    cd = FoamFile(case / "system" / "controlDict")
    with cd:
        cd["startFrom"] = "latestTime"
        cd["endTime"] = float(end_time)
        cd["writeInterval"] = round(end_time / cfg.dt)
    _run_solver(case, cfg, end_time, nice=nice, progress=progress,
                progress_interval=progress_interval, t0=t0, start_time=dirs[-1], ranks=ranks)
    return _time.perf_counter() - t0


def _restart_times(case: Path) -> list[float]:
    """Times of ``case`` with the full restart fields (``U``, ``p``, ``phi``), sorted."""
    return [t for t, p in _time_dirs(case) if (p / "U").is_file() and (p / "p").is_file()
            and (p / "phi").is_file()]


def copy_restart(source: str | os.PathLike[str], path: str | os.PathLike[str],
                 sample_interval: float | None = None) -> float:
    """A new case at ``path`` that starts where the finished case ``source`` ended; returns that time.

    ``path`` (replaced if it exists) gets ``source``'s mesh and settings (``constant``, ``system``), its
    ``0`` (cell centres) and its last full time directory (``U``, ``p``, ``phi`` and the old-time levels
    the ``backward`` scheme needs), nothing else: no snapshots, no ``postProcessing``, so the new case's
    tables start at the restart.  Continue it with :func:`extend_case` (after changing what should
    differ, e.g. :func:`~dualest.systems.cylinder.case.set_viscosity`).  With ``sample_interval`` the
    restart time must lie on the snapshot grid.  ``source`` is only read.
    """
    source, path = Path(source), Path(path)
    times = _restart_times(source) if source.is_dir() else []
    if not times or times[-1] <= 0:
        raise OpenFOAMError(f"{source} has no full restart fields (U, p, phi): not a finished case")
    last_t = times[-1]
    if sample_interval is not None and abs(last_t / sample_interval - round(last_t / sample_interval)) > 1e-6:
        raise ConfigError(f"{source} ends at t = {last_t:g}, off the snapshot grid "
                          f"(sample_interval {sample_interval:g})")
    last_dir = next(p for t, p in _time_dirs(source) if t == last_t)
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    for name in ("constant", "system", "0", last_dir.name):
        shutil.copytree(source / name, path / name)
    (path / "case.foam").touch()
    return last_t


def _time_dirs(case: Path) -> list[tuple[float, Path]]:
    """``(time, folder)`` of the folders of ``case`` named by a number, sorted by time."""
    out = []
    for p in case.iterdir():
        if p.is_dir():
            try:
                out.append((float(p.name), p))
            except ValueError:
                continue
    return sorted(out)
