"""End to end: `dualest reproduce burgers --quick` as a real subprocess, and CLI error handling."""

import json
import os
import subprocess
import sys

import pytest
from _shared import cli


def dualest(*args, env=None, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "dualest", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


@pytest.fixture
def quick_run(burgers_quick_reproduction):
    """``dualest reproduce burgers --quick`` into an empty cache (conftest.py's session run, which
    test_reliability.py also compares a resumed generation with): ``(base, out, cache)``."""
    return burgers_quick_reproduction


def test_quick_reproduction_writes_everything_and_adaptive_beats_robust(quick_run):
    _, out, _ = quick_run
    for name in ("results.json", "summary.md", "series.nc"):
        assert (out / name).stat().st_size > 0
    for fig in ("weights", "error_vs_time", "state_final", "param_vs_time", "error_vs_param"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000
        assert (out / "figures" / f"{fig}.pdf").exists()
    results = json.loads((out / "results.json").read_text())
    assert results["config"]["recipe"]["tuning"]["process_noise"]["source"] == "robust"
    assert results["config"]["recipe"]["rom"]["weights"]["kind"] == "SoftmaxWeights"  # the paper's preset
    assert results["environment"]["engine"] == "numba"
    for c in results["claims"]:
        assert c["rel_mse_ratio_vs_rrom"] > 3.0, c
    jkf = [c for c in results["claims"] if c["estimator"] == "jkf"]
    assert all(c["p_final_abs_error_max"] < 0.01 for c in jkf)
    summary = (out / "summary.md").read_text()
    assert "apROM-mKF" in summary and "lower bound" in summary


# Frozen numbers of the quick Burgers study (paper preset, seed 0, compiled engine): the digits that
# must not drift.  A change that moves them changes the method's results: regenerate the studies and
# update these numbers in the same commit, saying why.
FROZEN_QUICK_CLAIMS = {  # (estimator, p): (rROM-KF / estimator relative MSE, max final |p_hat - p|)
    ("jkf", 0.3): (18.6598, 0.000200),
    ("mkf", 0.3): (8.5913, 0.021646),
    ("jkf", 0.7): (18.7337, 0.001077),
    ("mkf", 0.7): (13.1641, 0.002692),
}
FROZEN_QUICK_RROM = {0.3: 0.0160842867, 0.7: 0.0173748516}  # rROM-KF second-half relative MSE
# The MMKF (a baseline, in the rows but in no claim): (second-half relative MSE, mean final p_hat).  At a
# test p its probabilities settle on one neighbouring node (0.4 for 0.3, 0.6 for 0.7): the bank has no
# model between the nodes.
FROZEN_QUICK_MMKF = {0.3: (0.0088581487, 0.3997346), 0.7: (0.0019139571, 0.6005978)}


def test_quick_study_reproduces_its_frozen_numbers(quick_run):
    _, out, _ = quick_run
    results = json.loads((out / "results.json").read_text())
    got = {(c["estimator"], c["p"]): c for c in results["claims"]}
    assert set(got) == set(FROZEN_QUICK_CLAIMS)
    for key, (ratio, p_err) in FROZEN_QUICK_CLAIMS.items():
        assert got[key]["rel_mse_ratio_vs_rrom"] == pytest.approx(ratio, rel=1e-4), key
        assert got[key]["p_final_abs_error_max"] == pytest.approx(p_err, abs=2e-6), key
    rows = {(r["estimator"], r["p"]): r for r in results["rows"]}
    for p, e in FROZEN_QUICK_RROM.items():
        assert rows[("rrom-kf", p)]["rel_mse_mean_second_half"] == pytest.approx(e, rel=1e-8), p
    for p, (e, p_hat) in FROZEN_QUICK_MMKF.items():
        assert rows[("mmkf", p)]["rel_mse_mean_second_half"] == pytest.approx(e, rel=1e-6), p
        assert rows[("mmkf", p)]["p_final_mean"] == pytest.approx(p_hat, abs=1e-6), p


def test_rerun_uses_the_cache_and_refuses_to_overwrite(quick_run):
    base, out, cache = quick_run
    again = cli("reproduce", "burgers", "--quick", "--out", str(out), "--cache-dir", str(cache))
    assert again.returncode == 2
    assert "already holds results" in again.stderr and "Traceback" not in again.stderr
    out2 = base / "out2"
    res = dualest("reproduce", "burgers", "--quick", "--out", str(out2), "--cache-dir", str(cache), "--no-figures")
    assert res.returncode == 0, res.stderr
    r1 = json.loads((out / "results.json").read_text())
    r2 = json.loads((out2 / "results.json").read_text())
    assert r2["timings"]["data_cached"] is True
    assert r1["rows"] == r2["rows"]  # same config and seed: identical numbers


def test_bad_arguments_give_one_line():
    for args in (["reproduce", "nosuchstudy"], ["frobnicate"], ["reproduce"]):
        res = cli(*args)
        assert res.returncode == 2
        lines = [l for l in res.stderr.splitlines() if l.strip()]
        assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in res.stderr, res.stderr


def test_preset_and_engine_are_chosen_and_recorded(tmp_path, quick_run):
    """``--preset recommended --engine jax`` runs the package's recipe on the JAX engine, under its own name;
    the JAX engine's numbers equal the compiled engine's to the digits the summary shows.  A preset changes the
    recipe, not the data: the run reads the quick study's cached data (conftest.py's session run)."""
    _, _, cache = quick_run
    out = tmp_path / "rec"
    res = dualest("reproduce", "burgers", "--quick", "--preset", "recommended", "--engine", "jax", "--out", str(out),
                  "--cache-dir", str(cache), "--no-figures")
    assert res.returncode == 0, res.stderr
    r = json.loads((out / "results.json").read_text())
    assert r["study"] == "burgers-quick-recommended" and r["environment"]["engine"] == "jax"
    assert r["timings"]["data_cached"] is True
    assert r["config"]["recipe"]["rom"]["local_fit"] == "joint"
    assert r["config"]["recipe"]["tuning"]["mkf"]["sensitivity"] == "recurrent"
    assert r["rom"]["polytopic_fit"]["ridge_criterion"] == "loo-filter"
    bad = cli("reproduce", "burgers", "--quick", "--preset", "best")
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def test_list():
    res = cli("list")
    assert res.returncode == 0 and "burgers" in res.stdout


def test_dense_study_meets_its_targets_off_the_midpoints_and_shows_the_paper_bias_beside(tmp_path,
                                                                                         burgers_dense_quick_cache):
    """``burgers-dense --quick``: test values off the midpoints (0.15, 0.45, 0.85). The recommended preset meets
    its targets (final |p-hat - p| within the quick tolerance, error within 1.5x the known-p KF's); the paper's
    preset beside it ends 0.04 off for the jKF (its softmax weights pin p-hat just inside the switching zone),
    and the summary carries the coverage table and the comparison."""
    out = tmp_path / "dense"
    res = dualest("reproduce", "burgers-dense", "--quick", "--out", str(out), "--cache-dir",
                  str(burgers_dense_quick_cache), "--no-figures")
    assert res.returncode == 0, res.stderr
    assert "targets met" in res.stderr
    r = json.loads((out / "results.json").read_text())
    assert r["study"] == "burgers-dense-quick" and r["config"]["recipe"]["rom"]["local_fit"] == "joint"
    got = {(c["estimator"], c["p"]): c for c in r["claims"]}
    frozen = {("jkf", 0.15): 1.0890, ("mkf", 0.15): 1.0895, ("jkf", 0.45): 1.1953, ("mkf", 0.45): 0.9472,
              ("jkf", 0.85): 1.0124, ("mkf", 0.85): 1.1464}  # error / known-p KF's (seed 0, compiled engine)
    assert r["rom"]["polytopic_fit"]["process_noise_scale"] == 0.1  # the known-p filter's choice on its 4 nodes
    assert set(got) == set(frozen)
    for key, v in frozen.items():
        assert got[key]["rel_mse_ratio_vs_known_p"] == pytest.approx(v, abs=2e-4), key
        assert got[key]["p_final_abs_error_max"] < 0.005, key
    paper = {(x["estimator"], x["p"]): x for x in r["beside"]["paper"]["rows"]}
    for p in (0.15, 0.45, 0.85):
        assert 0.03 < abs(paper[("jkf", p)]["p_final_mean"] - p) < 0.05, p
    rows = {(x["estimator"], x["p"]): x for x in r["rows"]}
    for p in (0.15, 0.45, 0.85):
        for name in ("jkf", "mkf"):
            assert 0.0 <= rows[(name, p)]["p_coverage_95"] <= 1.0 and rows[(name, p)]["p_std_final_mean"] > 0
            assert rows[(name, p)]["p_at_range_end_fraction"] == 0.0
    summary = (out / "summary.md").read_text()
    assert "## Beside: the `paper` preset" in summary and "coverage of the 95% interval" in summary
