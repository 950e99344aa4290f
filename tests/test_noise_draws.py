"""The study's targets over several draws of the sensor noise (`dualest.study.noise_draw_robustness`).

Oracles: with one draw, the robustness numbers must equal the study's own claims (computed by a
different path: full-size errors per run instead of reduced projections); extra draws must use
fresh noise on the same clean readings; the summary statistics must be ordered.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import study as st
from dualest.errors import ConfigError
from dualest.experiments.burgers import BurgersStudy, load_or_generate, split
from dualest.experiments.cylinder import CylinderStudy
from dualest.sensors import equally_spaced


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    study = replace(BurgersStudy.quick(), test_params=(0.3, 0.7), n_steps=300, n_train_snapshots=301,
                    n_initial_conditions=2)
    data, _ = load_or_generate(study, tmp_path_factory.mktemp("cache"), log=lambda s: None)
    train, refs = split(study, data)
    sensors = equally_spaced(study.solver.n, study.n_sensors)
    return study, train, refs, sensors


def test_extra_draws_are_fresh_noise_on_the_same_readings(small):
    study, _, refs, sensors = small
    y0 = st.measurements(refs, sensors, study.noise_std, study.seed)
    y0b = st.measurements(refs, sensors, study.noise_std, study.seed, draw=0)
    y1 = st.measurements(refs, sensors, study.noise_std, study.seed, draw=1)
    np.testing.assert_array_equal(y0, y0b)  # draw 0 is the study's own measurements
    d = (y1 - y0).ravel()
    # difference of two independent N(0, s^2) draws: std s * sqrt(2); clean parts cancel
    assert abs(d.std() / (study.noise_std * np.sqrt(2)) - 1) < 0.05
    assert abs(np.corrcoef(y1.ravel() - y0.ravel(), y0.ravel() - sensors.observe(
        np.stack([refs.z(i) for i in range(refs.n_runs)])).ravel())[0, 1] + 0.5 ** 0.5) < 0.05


def test_one_draw_reproduces_the_study_claims_and_more_draws_spread(small):
    study, train, refs, sensors = small
    one = st.estimate_study(replace(study, noise_draws=1), train, refs, sensors).results
    assert "noise_draws" not in one
    claims = {(c["estimator"], c["p"]): c for c in st.claims(one["rows"], study.test_params, 5.0, 0.01)}
    s1 = replace(study, noise_draws=1)
    res = st.estimate_and_score(
        train, refs, sensors, rank=s1.rank, noise_std=s1.noise_std, seed=s1.seed, recipe=s1.recipe,
        p_tol=s1.p_tol, test_params=s1.test_params, noise_draws=3,
    ).results
    rob = res["noise_draws"]
    assert rob["n_draws"] == 3
    # noise_draws=1 path through the function itself: equal to the claims of draw 0
    from dualest import pipeline, selection
    from dualest.estimators import ADAPTIVE_IDS
    from dualest.evaluate.scoring import reference_stats
    from dualest.rom import fit_models

    rom, tuning = s1.recipe.rom, s1.recipe.tuning
    models = fit_models(train, s1.rank, weights=rom.weights, local_fit=rom.local_fit)
    fp = pipeline.filter_params(models, train, sensors, s1.noise_std, tuning)
    stats = reference_stats(refs, models.robust.U, selection.fit_lifts(models, train, fp, tuning.reconstruction))
    specs = s1.recipe.estimators(models.polytopic.weights)
    r1 = st.noise_draw_robustness(fp, specs, refs, sensors, stats, noise_std=s1.noise_std, seed=s1.seed, n_draws=1,
                                  test_params=s1.test_params, min_ratio=5.0, engine="numba")
    for row in r1["rows"]:
        if row["estimator"] in ADAPTIVE_IDS:
            c = claims[(row["estimator"], row["p"])]
            np.testing.assert_allclose(row["ratio_pooled"], c["rel_mse_ratio_vs_rrom"], rtol=1e-6)
            assert row["ratio_min"] == row["ratio_max"] == row["ratio_pooled"]
            np.testing.assert_allclose(row["p_final_abs_error_max"], c["p_final_abs_error_max"], rtol=1e-9)
            assert row["fraction_ratio_ok"] == float(c["rel_mse_ratio_vs_rrom"] >= 5.0)
    for row in rob["rows"]:
        assert row["ratio_min"] <= row["ratio_median"] <= row["ratio_max"]
        assert row["ratio_min"] < row["ratio_max"]  # the draws differ
        assert 0.0 <= row["fraction_ratio_ok"] <= 1.0
    md = "\n".join(st.robustness_markdown(rob, 5.0))
    assert "3 independent draws" in md and md.count("| apROM-jKF |") == len(s1.test_params)


def test_noise_draws_must_be_positive():
    with pytest.raises(ConfigError, match="noise_draws"):
        CylinderStudy(noise_draws=0)
    with pytest.raises(ConfigError, match="noise_draws"):
        replace(BurgersStudy.quick(), noise_draws=0)
