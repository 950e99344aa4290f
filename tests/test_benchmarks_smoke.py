"""CI smoke check: the benchmark suite still runs (tiny size, results to a temp folder).

Not a timed test: it only checks that every case runs and writes its sections
and JSON.  benchmarks/RESULTS.md is never touched here.
"""

import json


def test_run_all_tiny_writes_its_sections_elsewhere(require, background_result):
    require("filterpy")
    require("dynamax")
    require("pydmd")
    res = background_result("run_all")  # run by the session's background thread (tests/conftest.py)
    assert res["returncode"] == 0, res["stdout"][-3000:] + res["stderr"][-3000:]
    out = res["out"]
    md = (out / "RESULTS.md").read_text()
    for key in ("perf_summary", "perf_filters", "perf_rom"):
        assert f"<!-- {key}:start -->" in md and f"<!-- {key}:end -->" in md
    rec = json.loads((out / "results" / "perf_tiny.json").read_text())
    agree = rec["filters"]["case2"]["agreement"]
    assert agree["max_abs_x_fast_vs_filterpy"] < 1e-9  # the peers compute the same estimates
    assert agree["max_abs_x_fast_vs_dynamax"] < 1e-5
    assert rec["rom"]["rom_ns"]["accuracy"]["gram"]["global_eig_max_abs_diff_vs_pydmd"] < 1e-8
    assert res["results_after"] == res["results_before"]  # the recorded results are left alone


def test_sections_replace_only_their_own_block(tmp_path):
    from benchmarks._common import write_section

    md = tmp_path / "RESULTS.md"
    md.write_text("# R\n\n<!-- other:start -->\nkeep me\n<!-- other:end -->\n")
    write_section(md, "mine", "first")
    write_section(md, "mine", "second")
    text = md.read_text()
    assert "keep me" in text and "second" in text and "first" not in text
    assert text.count("<!-- mine:start -->") == 1
