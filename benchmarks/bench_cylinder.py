"""Benchmark: the whole `dualest reproduce cylinder` (full size), cold and with the OpenFOAM cases cached.

Runs the real CLI in subprocesses and records wall times (median and spread over repeats) plus the
per-stage timings the run reports.  The cold run (11 OpenFOAM cases on the production mesh, about
35 minutes on 2 cores) is measured only with ``--cold``; otherwise the last recorded cold run is
kept in the record (with its date), so the two figures the issue asks for stay side by side.
Writes benchmarks/results/reproduce_cylinder.json and the matching section of RESULTS.md.

    python -m benchmarks.bench_cylinder --cache-dir DIR          # cached runs (DIR holds the cases)
    python -m benchmarks.bench_cylinder --cold --cache-dir NEW   # also a cold run into an empty NEW
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RECORD = HERE / "results" / "reproduce_cylinder.json"
from ._common import run_reproduce, write_section


def run_once(out: Path, cache: Path) -> tuple[float, dict]:
    return run_reproduce("cylinder", out, cache)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache-dir", type=Path, required=True, help="folder holding (or to hold) the OpenFOAM cases")
    ap.add_argument("--cold", action="store_true", help="first run from the (empty) cache dir: ~35 min")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    old = json.loads(RECORD.read_text()) if RECORD.exists() else {}
    load_before = os.getloadavg()
    cold = old.get("cold")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.cold:
            if (args.cache_dir / "cylinder").exists():
                raise SystemExit(f"--cold needs an empty cache dir; {args.cache_dir / 'cylinder'} exists")
            w, r = run_once(tmp / "cold", args.cache_dir)
            cold = {"date": time.strftime("%Y-%m-%d %H:%M"), "wall_s": w, "timings": r["timings"],
                    "load_average_before": load_before, "load_average_after": os.getloadavg()}
        cached, stages = [], []
        for i in range(args.repeats):
            w, r = run_once(tmp / f"warm{i}", args.cache_dir)
            if not r["timings"]["data_cached"]:
                raise SystemExit("a cached run ran OpenFOAM: the cache dir does not hold the study's cases")
            cached.append(w)
            stages.append(r["timings"])
    rec = {
        "benchmark": "reproduce cylinder",
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cached_s": cached,
        "cached_median_s": statistics.median(cached),
        "stages": stages,
        "cold": cold,
    }
    print(json.dumps({k: rec[k] for k in ("benchmark", "cached_s")} | {"cold_s": (cold or {}).get("wall_s")}, indent=1))
    if not args.no_write:
        RECORD.parent.mkdir(exist_ok=True)
        RECORD.write_text(json.dumps(rec, indent=1))
        write_section(HERE / "RESULTS.md", "reproduce_cylinder", render(rec))
    return 0


def render(rec: dict) -> str:
    s = rec["stages"][0]
    est = ", ".join(f"{k} {v:.2f}" for k, v in s["estimators_s"].items())
    cold = rec.get("cold")
    if cold:
        t = cold["timings"]
        cold_row = (f"| whole study from an empty cache (11 OpenFOAM cases + the rest) | {cold['wall_s'] / 60:.1f} min "
                    f"(OpenFOAM and reading {t['data_s'] / 60:.1f} min) | measured once, {cold['date']}"
                    + (f" ({cold['note']})" if cold.get("note") else "") + " | < 60 min |")
    else:
        cold_row = "| whole study from an empty cache | not measured | | < 60 min |"
    return "\n".join([
        "## `dualest reproduce cylinder` (full size), wall time of the CLI",
        "",
        f"Measured {rec['date']} by `python -m benchmarks.bench_cylinder` on {rec['machine']['cpus']} CPUs "
        f"({rec['machine']['platform']}, Python {rec['machine']['python']}); 1-minute load average before/after the "
        f"cached runs: {rec['load_average_before'][0]:.1f} / {rec['load_average_after'][0]:.1f}.",
        "",
        "| case | wall time | runs | target |",
        "|---|---|---|---|",
        cold_row,
        f"| OpenFOAM cases cached | {rec['cached_median_s']:.1f} s (median) | "
        + ", ".join(f"{x:.1f}" for x in rec["cached_s"]) + " | < 2 min |",
        "",
        f"Stages of the first cached run: reading the cached snapshots {s['data_s']:.1f} s, ROM fit "
        f"{s['fit_roms_s']:.1f} s, "
        + (f"sensor design {s['sensor_design_s']:.1f} s, " if "sensor_design_s" in s else "")
        + f"estimators ({est}) s, "
        + (f"the estimators again on the extra noise draws {s['noise_draws_s']:.1f} s, " if "noise_draws_s" in s else "")
        + f"figures {s.get('figures_s', float('nan')):.1f} s, "
        f"total {s['total_s']:.1f} s in the process (the rest of the wall time is interpreter start and imports).",
    ])


if __name__ == "__main__":
    sys.exit(main())
