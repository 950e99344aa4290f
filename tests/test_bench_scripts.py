"""The reproduce and safeguard benchmark scripts still run (tiny size; not timed).  The session's background thread
runs them (tests/conftest.py, ``_shared.BACKGROUND_COMMANDS``); the tests check what they printed."""

import pytest


def test_bench_safeguards_tiny(background_result):
    res = background_result("bench_safeguards")
    assert res["returncode"] == 0, res["stderr"]
    assert "kf_joseph" in res["stdout"]


def test_bench_reproduce_quick(background_result):
    res = background_result("bench_reproduce")
    assert res["returncode"] == 0, res["stderr"]
    assert "cached_s" in res["stdout"]


def test_bench_startup_runs(background_result):
    res = background_result("bench_startup")
    assert res["returncode"] == 0, res["stderr"]
    assert "first_estimate_s" in res["stdout"]


def test_bench_outofcore_tiny(background_result):
    pytest.importorskip("distributed")
    res = background_result("bench_outofcore")
    assert res["returncode"] == 0, res["stderr"][-3000:]
    assert "first_chunk_equal_bitwise\": true" in res["stdout"] and "workers_peak_rss_sum_sampled_bytes" in res["stdout"]
