"""Benchmark: one cylinder case's solver on 1 MPI rank against N ranks (the paper-size mesh), interleaved.

The case is the production mesh (18,184 cells) at Re = 100, started either from rest (meshed and initialised
once) or, with ``--source``, from the last full time of a finished case (e.g. a settled case of the cache,
which is only read): the shedding flow the sweeps spend their time on.  Each repeat runs ``--steps`` solver
steps from that same start on 1 rank and on each of ``--ranks`` ranks, in turn (1, N, 1, N, ...), so a change
of machine load hits both.  Reported: the wall time of the whole run as :func:`extend_case` does it
(``decomposePar``, ``mpirun``, ``reconstructPar`` for N > 1) and the solver's own ``ClockTime`` (from its
log), medians and spread, and the speedups of the medians.  Writes benchmarks/results/mpi.json and the
``mpi`` section of RESULTS.md (unless ``--no-write``).

    python -m benchmarks.bench_mpi                                  # 300 steps, 1 vs 2 ranks, 3 repeats
    python -m benchmarks.bench_mpi --source ~/.cache/dualest/cylinder/Re100-a105bef2
    python -m benchmarks.bench_mpi --quick --no-write               # the CI mesh, a few steps: a check
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from ._common import HERE, machine, stats, write_json, write_section


def _clock_time(case: Path) -> float:
    """The solver's last ``ClockTime`` in its log (wall seconds of the solver process)."""
    last = None
    for line in (case / "log.pimpleFoam").read_text(errors="replace").splitlines():
        if line.startswith("ExecutionTime"):
            last = line
    if last is None:
        raise SystemExit(f"no ExecutionTime line in {case / 'log.pimpleFoam'}")
    return float(re.search(r"ClockTime = ([\d.e+]+)", last).group(1))


def run(quick: bool, steps: int, ranks: list[int], repeats: int, source: Path | None, log=print) -> dict:
    from dualest.systems import cylinder as cyl

    cfg = cyl.CylinderConfig.ci() if quick else cyl.CylinderConfig.production()
    facts = machine()  # with the load average before the runs
    with tempfile.TemporaryDirectory(prefix="bench-mpi-") as tmp:
        tmp = Path(tmp)
        start = tmp / "start"
        if source is not None:
            t0 = cyl.copy_restart(source, start, cfg.sample_interval)
        else:  # from rest: mesh and initial field once, the solver for one step (a restart time to share)
            c1 = cfg.replace(end_time=cfg.dt)
            cyl.make_case(c1, 100.0, start)
            cyl.run_case(start, c1, progress=False)
            t0 = cfg.dt
        wall = {r: [] for r in [1, *ranks]}
        solver = {r: [] for r in wall}
        for i in range(repeats):
            for r in wall:
                case = tmp / f"r{r}"
                if case.exists():
                    shutil.rmtree(case)
                cyl.copy_restart(start, case)
                w = cyl.extend_case(case, cfg, t0 + steps * cfg.dt, ranks=r, progress=False)
                wall[r].append(w)
                solver[r].append(_clock_time(case))
                log(f"repeat {i}: {r} rank(s) {w:.1f} s (solver {solver[r][-1]:.0f} s), load {os.getloadavg()[0]:.2f}")
    base_w, base_s = statistics.median(wall[1]), statistics.median(solver[1])
    return {
        "benchmark": "mpi",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": facts,
        "load_average_after": os.getloadavg(),
        "mesh": "ci" if quick else "production",
        "n_cells": cfg.n_cells,
        "steps": steps,
        "start": str(source) if source is not None else "rest",
        "wall_s": {str(r): stats(v) for r, v in wall.items()},
        "solver_s": {str(r): stats(v) for r, v in solver.items()},
        "speedup_wall": {str(r): base_w / statistics.median(wall[r]) for r in ranks},
        "speedup_solver": {str(r): base_s / statistics.median(solver[r]) for r in ranks},
    }


def render(rec: dict) -> str:
    m = rec["machine"]
    lines = [
        "## One cylinder case on MPI ranks (`python -m benchmarks.bench_mpi`)",
        "",
        f"Measured {rec['date']} on {m['cpus']} CPUs ({m['cpu']}); 1-minute load average at start / end: "
        f"{m['load_average_at_start'][0]:.2f} / {rec['load_average_after'][0]:.2f}. {rec['n_cells']:,} cells "
        f"({rec['mesh']} mesh), {rec['steps']} solver steps from {rec['start']}, ranks interleaved "
        f"({rec['wall_s']['1']['n']} repeats).",
        "",
        "| ranks | wall time (decompose + solve + reconstruct) | solver's ClockTime | speedup (wall) | speedup (solver) |",
        "|---|---|---|---|---|",
    ]
    for r, w in rec["wall_s"].items():
        s = rec["solver_s"][r]
        sw = rec["speedup_wall"].get(r, 1.0)
        ss = rec["speedup_solver"].get(r, 1.0)
        lines.append(f"| {r} | {w['median']:.1f} s ({w['min']:.1f}-{w['max']:.1f}) | {s['median']:.0f} s "
                     f"({s['min']:.0f}-{s['max']:.0f}) | {sw:.2f} | {ss:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=300, help="solver steps per run (default 300)")
    ap.add_argument("--ranks", default="2", help="comma-separated rank counts to compare with 1 (default 2)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--source", type=Path, default=None, help="start from this finished case's last time (read only)")
    ap.add_argument("--quick", action="store_true", help="the CI mesh: a check that the benchmark runs")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    ranks = [int(r) for r in args.ranks.split(",") if r.strip()]
    if not ranks or any(r < 2 for r in ranks) or args.steps < 1 or args.repeats < 1:
        raise SystemExit("--ranks needs counts >= 2, --steps and --repeats positive integers")
    rec = run(args.quick, args.steps, ranks, args.repeats, args.source, log=lambda s: print(s, flush=True))
    print(render(rec))
    if not args.no_write:
        write_json(HERE / "results", "mpi.json", rec)
        write_section(HERE / "RESULTS.md", "mpi", render(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
