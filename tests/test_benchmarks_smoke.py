"""CI smoke check: the benchmark suite still runs (tiny size, results to a temp folder).

Not a timed test: it only checks that every case runs and writes its sections
and JSON.  benchmarks/RESULTS.md is never touched here.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_run_all_tiny_writes_its_sections_elsewhere(tmp_path, require):
    require("filterpy")
    require("dynamax")
    require("pydmd")
    results = ROOT / "benchmarks" / "RESULTS.md"
    before = results.read_text() if results.exists() else None
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.run_all", "--tiny", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=900, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    md = (tmp_path / "RESULTS.md").read_text()
    for key in ("perf_summary", "perf_filters", "perf_rom"):
        assert f"<!-- {key}:start -->" in md and f"<!-- {key}:end -->" in md
    rec = json.loads((tmp_path / "results" / "perf_tiny.json").read_text())
    agree = rec["filters"]["case2"]["agreement"]
    assert agree["max_abs_x_fast_vs_filterpy"] < 1e-9  # the peers compute the same estimates
    assert agree["max_abs_x_fast_vs_dynamax"] < 1e-5
    assert rec["rom"]["rom_ns"]["accuracy"]["gram"]["global_eig_max_abs_diff_vs_pydmd"] < 1e-8
    after = results.read_text() if results.exists() else None
    assert after == before  # the recorded results are left alone


def test_sections_replace_only_their_own_block(tmp_path):
    from benchmarks._common import write_section

    md = tmp_path / "RESULTS.md"
    md.write_text("# R\n\n<!-- other:start -->\nkeep me\n<!-- other:end -->\n")
    write_section(md, "mine", "first")
    write_section(md, "mine", "second")
    text = md.read_text()
    assert "keep me" in text and "second" in text and "first" not in text
    assert text.count("<!-- mine:start -->") == 1
