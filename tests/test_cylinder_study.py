"""`dualest reproduce cylinder --quick` end to end: OpenFOAM (CI mesh), ROMs on three Re, estimators, figures."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from dualest.experiments import cylinder as cyl_study
from dualest.systems import cylinder as cyl


@pytest.fixture(scope="module")
def quick_cylinder(tmp_path_factory, cylinder_quick_cache):
    if not cyl.openfoam_available():
        if os.environ.get("CI"):
            pytest.fail("CI is set but OpenFOAM is missing: " + cyl.install_hint())
        pytest.skip("OpenFOAM is not installed: " + cyl.install_hint())
    base = tmp_path_factory.mktemp("cyl")
    out = base / "out"
    res = subprocess.run(
        [sys.executable, "-m", "dualest", "reproduce", "cylinder", "--quick", "--out", str(out),
         "--cache-dir", str(cylinder_quick_cache)],
        capture_output=True, text=True, timeout=3000,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return out, json.loads((out / "results.json").read_text())


def test_outputs_and_full_order_model_validation(quick_cylinder):
    out, results = quick_cylinder
    for fig in ("flow_final", "error_vs_time", "param_vs_time", "error_vs_param"):
        assert (out / "figures" / f"{fig}.png").stat().st_size > 10_000
    assert "Strouhal" in (out / "summary.md").read_text()
    fom = {r["Re"]: r for r in results["full_order_model"]}
    assert sorted(fom) == [60.0, 70.0, 80.0, 90.0, 100.0]
    assert abs(fom[100.0]["strouhal_error"]) < 0.03  # CI mesh sheds within 3% of Williamson at Re = 100
    assert all(abs(r["strouhal_error"]) < 0.03 for r in fom.values())


def test_estimators_run_and_find_re(quick_cylinder):
    _, results = quick_cylinder
    rows = {(r["estimator"], r["p"]): r for r in results["rows"]}
    for p in (70.0, 90.0):
        lb = rows[("lower bound", p)]["rel_mse_mean_second_half"]
        # the study reconstructs lifted states: the lifted projection at the true Re is below the POD
        # projection, and it is what the estimates approach (rROM-KF's Re-independent lift, linear or
        # quadratic, does no better than the Re-dependent one at the true Re)
        llb = rows[("lifted bound", p)]["rel_mse_mean_second_half"]
        assert llb < lb
        for name in ("rrom-kf", "jkf", "mkf", "known-p-kf"):
            e = rows[(name, p)]["rel_mse_mean_second_half"]
            assert 0.9 * llb <= e < 0.05, (name, p, e, llb)
        # the joint filter locates the test Re between its neighbours 60/80/100 (measured: 0.8 and 0.3 off)
        assert abs(rows[("jkf", p)]["p_final_mean"] - p) < 4.0
        assert 60.0 <= rows[("mkf", p)]["p_final_mean"] <= 100.0


def test_parameter_coordinate_is_chosen_by_filter_error_and_reported(quick_cylinder):
    from dualest.rom import POWER_GRID

    out, results = quick_cylinder
    fit = results["rom"]["polytopic_fit"]
    scores = fit["loo_filter_error_by_power"]
    assert set(scores) == {f"{a:g}" for a in POWER_GRID} and fit["power_criterion"] == "loo-filter"
    assert scores[f"{fit['power']:g}"] == min(scores.values()) == min(fit["loo_filter_error"].values())
    assert cyl_study.coordinate_text(fit).split(" (")[0] in (out / "summary.md").read_text()


def test_model_frequencies_are_reported_against_the_shedding(quick_cylinder):
    out, results = quick_cylinder
    ang = results["rom"]["eigen_angles"]
    assert set(ang["apROM"]) == {f"{p:g}" for p in (60.0, 70.0, 80.0, 90.0, 100.0)}
    text = (out / "summary.md").read_text()
    assert "## Model frequencies vs the flow's" in text
    # the polytopic model carries the shedding frequency at its training Re (the quick study fits 60/80/100)
    st = {r["Re"]: r["strouhal"] for r in results["full_order_model"]}
    for p in (60.0, 80.0, 100.0):
        assert cyl_study.harmonic_errors(ang["apROM"][f"{p:g}"], st[p], 0.25)[0] < 0.02


def test_harmonic_errors_is_the_nearest_eigenfrequency():
    w = 2 * np.pi * 0.15 * 0.25
    angles = [0.0, w * 1.01, 2 * w, 3 * w * 0.97, 2.9]
    np.testing.assert_allclose(cyl_study.harmonic_errors(angles, 0.15, 0.25), [0.01, 0.0, 0.03], atol=1e-12)


def test_eigen_angles_are_the_rotation_frequencies():
    from scipy.linalg import block_diag

    from dualest.study import eigen_angles

    def rot(w, r=1.0):
        return r * np.array([[np.cos(w), -np.sin(w)], [np.sin(w), np.cos(w)]])

    A = block_diag([[1.0]], rot(0.3, 0.99), rot(0.6), rot(2.0, 0.5))
    Q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((7, 7)))
    np.testing.assert_allclose(eigen_angles(Q @ A @ Q.T), [0.0, 0.3, 0.6, 2.0], atol=1e-12)


# Frozen numbers of the quick cylinder study (recommended recipe, CI mesh, seed 0, compiled engine): the
# digits that must not drift.  A change that moves them changes the method's results or the full-order
# model: regenerate the studies and update these numbers in the same commit, saying why.
FROZEN_QUICK_CLAIMS = {  # (estimator, Re): (rROM-KF / estimator relative MSE, max final |Re_hat - Re|)
    ("jkf", 70.0): (4.298, 1.020),
    ("mkf", 70.0): (4.714, 0.813),
    ("jkf", 90.0): (2.150, 0.412),
    ("mkf", 90.0): (1.992, 0.444),
}


def test_quick_study_reproduces_its_frozen_numbers(quick_cylinder):
    _, results = quick_cylinder
    got = {(c["estimator"], c["p"]): c for c in results["claims"]}
    assert set(got) == set(FROZEN_QUICK_CLAIMS)
    for key, (ratio, re_err) in FROZEN_QUICK_CLAIMS.items():
        assert got[key]["rel_mse_ratio_vs_rrom"] == pytest.approx(ratio, rel=2e-3), key
        assert got[key]["p_final_abs_error_max"] == pytest.approx(re_err, abs=2e-3), key
    fit = results["rom"]["polytopic_fit"]
    assert fit["power"] == 1.0 and fit["ridge"] == pytest.approx(3.162e-8, rel=1e-3)
