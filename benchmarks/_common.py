"""Shared helpers of the benchmark scripts: machine facts, repeated timing, RESULTS.md sections.

Every benchmark pins BLAS/OpenMP pools to one thread with threadpoolctl (a
loaded 2-core machine made multi-threaded BLAS several times slower) unless a
case says otherwise, repeats each measurement and reports the median and the
spread (min-max); ratios are taken between medians measured in the same
process, interleaved (A, B, A, B, ...), so a change of machine load hits both.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent


def machine() -> dict:
    import importlib.metadata as md

    def ver(pkg):
        try:
            return md.version(pkg)
        except md.PackageNotFoundError:
            return None

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "load_average_at_start": load,
        "versions": {p: ver(p) for p in ("dualest", "numpy", "scipy", "jax", "jaxlib", "numba", "filterpy",
                                          "dynamax", "pydmd", "threadpoolctl")},
        "blas": _blas_info(),
    }


def _blas_info():
    from threadpoolctl import threadpool_info

    return [{k: d.get(k) for k in ("internal_api", "version", "num_threads")} for d in threadpool_info()]


def time_it(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall seconds of ``fn()`` over ``repeats`` runs after ``warmup`` untimed runs."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def interleave(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, list[float]]:
    """Time several functions interleaved (A, B, C, A, B, C, ...), so load changes hit all alike."""
    for f in fns.values():
        for _ in range(warmup):
            f()
    out = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            out[k].append(time.perf_counter() - t0)
    return out


def stats(xs: list[float], scale: float = 1.0) -> dict:
    xs = [x * scale for x in xs]
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs), "n": len(xs), "runs": xs}


def fmt(st: dict, unit: str = "", digits: int = 3) -> str:
    """``median (min-max)`` with ``digits`` significant digits."""

    def g(x):
        return f"{x:.{digits}g}"

    return f"{g(st['median'])}{unit} ({g(st['min'])}-{g(st['max'])})"


def write_json(out_dir: Path, name: str, rec: dict) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    path.write_text(json.dumps(rec, indent=1, default=str))
    return path


def write_section(results_md: Path, key: str, body: str) -> None:
    """Replace (or append) the ``<!-- key:start --> ... <!-- key:end -->`` block of ``results_md`` only."""
    start, end = f"<!-- {key}:start -->", f"<!-- {key}:end -->"
    text = results_md.read_text() if results_md.exists() else "# Benchmark results\n"
    block = f"{start}\n{body.rstrip()}\n{end}"
    if start in text and end in text:
        pre, rest = text.split(start, 1)
        post = rest.split(end, 1)[1]
        text = pre + block + post
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    tmp = results_md.with_name(f".{results_md.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, results_md)


def run_reproduce(study: str, out: Path, cache: Path, *extra: str) -> tuple[float, dict]:
    """Wall seconds of one ``python -m dualest reproduce STUDY --out OUT --cache-dir CACHE [EXTRA]``
    in a subprocess, and the results.json it wrote; a failed run stops the benchmark with its stderr."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "dualest", "reproduce", study, "--out", str(out), "--cache-dir", str(cache), *extra]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"benchmark run failed ({' '.join(cmd)}):\n{res.stderr[-3000:]}")
    return wall, json.loads((Path(out) / "results.json").read_text())


def pin_blas(threads: int = 1):
    """Limit BLAS/OpenMP thread pools for the rest of the process (returns the limiter)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(threads)
