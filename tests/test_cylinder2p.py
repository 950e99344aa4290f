"""The two-parameter cylinder study (``dualest reproduce cylinder-2p``) without OpenFOAM.

The study code runs end to end on a synthetic wake whose two parameters act as the measured ones do on the
real flow (docs/cylinder_rotation.md): Re sets the shedding frequency (Williamson's St(Re)) and amplitude,
alpha mostly deflects the mean wake.  Oracles: the true (Re, alpha) of the synthetic flow (the filters must
find both at the test points), the pooled ratio of the claims equal to the noise-draw table's, the per
component errors in absolute units, and, on a wake that alpha does not change, a Cramér-Rao bound of alpha
beyond its whole range (not identifiable) while Re's stays small.
"""

import json

import numpy as np
import pytest

from dualest.data import TrajectorySet
from dualest.errors import ConfigError
from dualest.estimators.spec import ADAPTIVE_IDS
from dualest.experiments import REGISTRY
from dualest.experiments.cylinder2p import Cylinder2pStudy, run_on_data
from dualest.systems import cylinder as fom

GRID = tuple((r, a) for r in (60.0, 80.0, 100.0) for a in (0.0, 0.5))  # the quick study's grid
TESTS = ((70.0, 0.25), (90.0, 0.125))


def _wake(p, xy, n_time, dt, alpha_effect=1.0):
    """Snapshots ``(n_time, 2 * cells)`` of a synthetic shedding wake at ``p = (Re, alpha)``."""
    Re, alpha = p
    x, y = xy[:, 0], xy[:, 1]
    g = np.exp(-0.5 * y**2)
    omega = 2 * np.pi * fom.williamson_strouhal(Re)
    amp = 0.5 + 0.01 * (Re - 80.0)
    t = np.arange(n_time)[:, None] * dt
    theta = 2 * np.pi * x / (5.0 + 0.02 * (Re - 80.0)) - omega * t  # a longer wavelength at higher Re
    a = alpha_effect * alpha
    ux = 1.0 - 0.4 * g + 0.6 * a * y * g + 0.3 * amp * y * g * np.cos(2 * theta)
    uy = -0.4 * a * g + amp * g * np.sin(theta)
    return np.concatenate([ux, uy], axis=1)


def _run(p, dt):
    """The fields of a finished case the study reads (split: the Strouhal number; summary: the rest)."""
    Re, alpha = p
    st = float(fom.williamson_strouhal(Re))
    return fom.CylinderRun(Re=Re, alpha=alpha, case="synthetic", config_hash="0", n_cells=0, settled_time=0.0,
                           strouhal=st, strouhal_probe=st, williamson=st, snapshot_times=np.zeros(1), end_time=0.0,
                           wall_time_s=0.0)


def _synthetic(study, n_time=161, alpha_effect=1.0):
    xs, ys = np.meshgrid(np.arange(1.0, 12.01, 0.5), np.arange(-2.5, 2.51, 0.5), indexing="ij")
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    dt = study.fom.sample_interval
    pts = [tuple(p) for p in study.all_params]
    snaps = np.stack([_wake(p, xy, n_time, dt, alpha_effect) for p in pts])
    data = TrajectorySet(snaps, np.asarray(pts), dt, {"cell_centres": xy}, param_names=("Re", "alpha"))
    return data, [_run(p, dt) for p in pts]


def _study(**kw):
    return Cylinder2pStudy(name="cylinder-2p-synthetic", train_params=GRID, test_params=TESTS, rank=8,
                           n_initial_conditions=2, noise_draws=2, **kw)


def test_config_refuses_what_it_cannot_run():
    with pytest.raises(ConfigError, match="tensor grid"):
        Cylinder2pStudy(train_params=GRID[:-1])
    with pytest.raises(ConfigError, match="3 values in a component"):
        Cylinder2pStudy(train_params=tuple((r, a) for r in (60.0, 100.0) for a in (0.0, 0.5)), test_params=((70, 0.2),))
    with pytest.raises(ConfigError, match="repeat"):
        Cylinder2pStudy(test_params=((80.0, 0.5),))
    with pytest.raises(ConfigError, match="inside"):
        Cylinder2pStudy(test_params=((110.0, 0.25),))
    with pytest.raises(ConfigError, match="alpha"):
        Cylinder2pStudy(test_params=((70.0, 2.5),))
    with pytest.raises(ConfigError, match="Re > 0"):
        Cylinder2pStudy(test_params=((70.0,),))
    with pytest.raises(ConfigError, match="re_tol"):
        Cylinder2pStudy(re_tol=0.0)
    s = Cylinder2pStudy()
    assert s.fom == fom.CylinderConfig.production() and len(s.all_params) == 11  # the 3 x 3 grid and 2 test points
    np.testing.assert_allclose(s.tol_over_range, [1 / 40, 0.05])  # |dRe| <= 1 of 40; 5% of alpha's range
    q = REGISTRY["cylinder-2p"].quick()
    assert q.fom == fom.CylinderConfig.ci() and q.name == "cylinder-2p-quick"
    assert len(q.train_params) == 6  # the CI mesh's 3 x 2 grid
    assert REGISTRY["cylinder-2p"].param_label == "Re"


def test_leave_one_out_holds_out_the_nodes_inside_the_range_of_a_component_with_three_values():
    from dualest.rom.joint import training_nodes

    assert training_nodes(np.array(GRID)).interior.tolist() == [2, 3]  # (80, 0) and (80, 0.5)
    assert training_nodes(np.array([[a, b] for a in (0, 1) for b in (0, 1)])).interior.size == 0
    assert training_nodes(np.array([0.0, 1.0])).interior.size == 0


def test_simulate_cylinder_checks_one_alpha_per_re_before_running(tmp_path):
    with pytest.raises(ConfigError, match="2 rotation rates for 3 Re values"):
        fom.simulate_cylinder(fom.CylinderConfig.ci(), [60.0, 80.0, 100.0], tmp_path, alpha=[0.0, 0.5])
    assert not any(tmp_path.iterdir())


def test_study_end_to_end_on_a_synthetic_wake(tmp_path):
    study = _study()
    data, runs = _synthetic(study)
    out = tmp_path / "out"
    out.mkdir()
    res = run_on_data(study, out, data, runs, t_start=0.0, data_s=0.0, data_cached=True, log=lambda s: None)
    assert json.loads((out / "results.json").read_text())["study"] == "cylinder-2p-synthetic"
    for name in ("flow_final", "error_vs_time", "param_plane", "param_vs_time"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000
    text = (out / "summary.md").read_text()
    assert "| apROM-jKF | (70, 0.25) |" in text and "Identifiability per component" in text
    # the paragraph under the per-component table states the coverage it measured and the nodes held out
    assert "of the second half in Re" in text and "can be held out ((80, 0), (80, 0.5))" in text, text
    rob = {(r["estimator"], tuple(r["p"])): r for r in res["noise_draw_robustness"]["rows"]}
    ident = {tuple(r["p"]): r for r in res["identifiability"]["per_point"]}
    assert len(res["claims"]) == len(ADAPTIVE_IDS) * len(TESTS)
    for c in res["claims"]:
        key = tuple(c["p"])
        crb = np.asarray(ident[key]["crb_std_over_range"]) * [40, 0.5]
        assert np.all((crb > 0) & (crb < [2.0, 0.01])), crb  # both components informed by the readings
        # the truth of the synthetic flow is found in both components, to within a few Cramér-Rao stds (the
        # estimates start 10 from Re and 0.125 or 0.25 from alpha)
        assert np.all(np.asarray(c["p_final_abs_error"]) < 5 * crb), (c, crb)
        np.testing.assert_allclose(c["p_final_abs_error"], np.asarray(c["p_final_error_over_range"]) * [40, 0.5])
        assert c["rel_mse_ratio_vs_rrom_pooled"] == rob[(c["estimator"], key)]["ratio_pooled"]
        assert c["ratio_ok"] == (c["rel_mse_ratio_vs_rrom_pooled"] >= 3.0)
        assert "known_p_ok" not in c  # no known-p target in this study


def test_alpha_that_changes_nothing_is_reported_unidentifiable():
    from dualest import pipeline
    from dualest.identifiability import component_identifiability as identifiability, fisher_information
    from dualest.experiments.cylinder import d_optimal_sensors, split
    from dualest.study.robustness import measurements

    study = _study()
    data, runs = _synthetic(study, alpha_effect=0.0)
    train, refs = split(study, data, runs)
    models = pipeline.fit_roms(train, study.rank, study.recipe.rom)
    sensors = d_optimal_sensors(study, data.coords["cell_centres"], train, np.asarray(models.robust.U))
    fp = pipeline.filter_params(models, train, sensors, study.noise_std, study.recipe.tuning)
    at = np.flatnonzero(np.all(np.isclose(refs.p, TESTS[0]), axis=1))
    ys = measurements(refs, sensors, study.noise_std, study.seed)[at]
    lo, hi = models.polytopic.p_range
    ident = identifiability(fisher_information(fp.adaptive, models.polytopic.weights, refs.p[at], ys), hi - lo)
    crb_re, crb_alpha = ident["crb_std_over_range"]
    assert crb_re < 0.05 and crb_alpha > 1.0  # Re told by the readings, alpha not at all
