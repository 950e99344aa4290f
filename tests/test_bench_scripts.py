"""The reproduce and safeguard benchmark scripts still run (tiny size; not timed)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_bench_safeguards_tiny():
    res = subprocess.run([sys.executable, "-m", "benchmarks.bench_safeguards", "--tiny", "--no-write"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "kf_joseph" in res.stdout


def test_bench_reproduce_quick():
    res = subprocess.run([sys.executable, "-m", "benchmarks.bench_reproduce", "--quick", "--repeats", "1",
                          "--no-write"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "cached_s" in res.stdout


def test_bench_startup_runs():
    res = subprocess.run([sys.executable, "-m", "benchmarks.bench_startup", "--repeats", "1", "--no-write"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "first_estimate_s" in res.stdout


def test_bench_outofcore_tiny():
    pytest.importorskip("distributed")
    res = subprocess.run([sys.executable, "-m", "benchmarks.bench_outofcore", "--tiny", "--no-write"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "first_chunk_equal_bitwise\": true" in res.stdout and "workers_peak_rss_sum_sampled_bytes" in res.stdout
