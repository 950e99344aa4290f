"""Benchmark: the whole `dualest reproduce burgers`, from an empty cache and with the data cached.

Runs the real CLI in subprocesses, side by side in one invocation, and records
wall times (median and spread over repeats) plus the per-stage timings the run
itself reports.  Writes benchmarks/results/reproduce_burgers.json and the
matching section of benchmarks/RESULTS.md.

    python -m benchmarks.bench_reproduce            # full size (the issue's target)
    python -m benchmarks.bench_reproduce --quick    # tiny size (CI smoke check)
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
from . import _common


def run_once(out: Path, cache: Path, quick: bool) -> tuple[float, dict]:
    return _common.run_reproduce("burgers", out, cache, *(["--quick"] if quick else []))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-write", action="store_true", help="do not update RESULTS.md")
    args = ap.parse_args(argv)
    cold, cached, stages = [], [], []
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for i in range(args.repeats):
            cache = tmp / f"cache{i}"  # empty: simulation + compilation from scratch
            w, r = run_once(tmp / f"cold{i}", cache, args.quick)
            cold.append(w)
            stages.append(("cold", r["timings"]))
            w, r = run_once(tmp / f"warm{i}", cache, args.quick)
            assert r["timings"]["data_cached"], "second run did not use the cache"
            cached.append(w)
            stages.append(("cached", r["timings"]))
    rec = {
        "benchmark": "reproduce burgers" + (" --quick" if args.quick else ""),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "cold_s": cold,
        "cached_s": cached,
        "cold_median_s": statistics.median(cold),
        "cached_median_s": statistics.median(cached),
        "stages": stages,
    }
    print(json.dumps({k: rec[k] for k in ("benchmark", "cold_s", "cached_s")}, indent=1))
    if not args.no_write:
        (HERE / "results").mkdir(exist_ok=True)
        name = "reproduce_burgers_quick.json" if args.quick else "reproduce_burgers.json"
        (HERE / "results" / name).write_text(json.dumps(rec, indent=1))
        if not args.quick:
            _common.write_section(HERE / "RESULTS.md", "reproduce_burgers", render(rec))
    return 0


def render(rec: dict) -> str:
    cold_stage = next(s for k, s in rec["stages"] if k == "cold")
    warm_stage = next(s for k, s in rec["stages"] if k == "cached")

    def stage_line(s):
        est = ", ".join(f"{k} {v:.1f}" for k, v in s["estimators_s"].items())
        return (
            f"data {s['data_s']:.1f} s, ROM fit {s['fit_roms_s']:.1f} s, estimators ({est}) s, "
            f"figures {s.get('figures_s', float('nan')):.1f} s"
        )

    return "\n".join(
        [
            "## `dualest reproduce burgers` (full size), wall time of the CLI",
            "",
            f"Measured {rec['date']} by `python -m benchmarks.bench_reproduce` on {rec['machine']['cpus']} CPUs "
            f"({rec['machine']['platform']}, Python {rec['machine']['python']}); {len(rec['cold_s'])} repeats each, "
            "cold and cached runs interleaved in one invocation. 1-minute load average before/after: "
            f"{rec['load_average_before'][0]:.1f} / {rec['load_average_after'][0]:.1f} (other jobs shared the cores "
            "when it is above ~1).",
            "",
            "| case | median | runs | target |",
            "|---|---|---|---|",
            f"| empty cache (simulate + compile) | {rec['cold_median_s']:.1f} s | "
            + ", ".join(f"{x:.1f}" for x in rec["cold_s"])
            + " | < 120 s |",
            f"| data cached | {rec['cached_median_s']:.1f} s | "
            + ", ".join(f"{x:.1f}" for x in rec["cached_s"])
            + " | < 30 s |",
            "",
            f"Stages of the first cold run: {stage_line(cold_stage)}.",
            f"Stages of the first cached run: {stage_line(warm_stage)}.",
        ]
    )


if __name__ == "__main__":
    sys.exit(main())
