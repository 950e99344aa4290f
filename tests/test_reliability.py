"""Reliability: missing data, bad input, long runs, interrupted generation, corrupt caches."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import dualest  # noqa: F401
from dualest import estimators as est
from dualest import pipeline, study as st_
from dualest.evaluate import metrics
from dualest.rom import fit_models
from dualest.tuning import ParameterModel, ProcessNoise, Tuning
from dualest.data import load_trajectories
from dualest.errors import ConfigError, DataError
from dualest.experiments.burgers import BurgersStudy, load_or_generate, split
from dualest.sensors import PointSensors, equally_spaced


@pytest.fixture(scope="module")
def burgers_setup(tmp_path_factory):
    study = replace(BurgersStudy.quick(), n_steps=1500, n_initial_conditions=1, test_params=(0.3, 0.7))
    data, _ = load_or_generate(study, tmp_path_factory.mktemp("cache"), log=lambda m: None)
    train, refs = split(study, data)
    models = fit_models(train, study.rank)
    sensors = equally_spaced(study.solver.n, study.n_sensors)
    z = np.stack([refs.z(i) for i in range(refs.n_runs)])
    return study, train, z, refs.p, refs.ic, models, sensors, refs


def _run(setup, ys, tuning=None):
    study, train, z, p, ic, models, sensors, refs = setup
    tuning = tuning or study.recipe.tuning
    fp = pipeline.filter_params(models, train, sensors, study.noise_std, tuning)
    return pipeline.run(fp, ys, tuning.estimators(models.polytopic.weights), p_true=p)


def test_30_percent_missing_sensor_values(burgers_setup):
    study, train, z, p, ic, models, sensors, refs = burgers_setup
    ys = st_.measurements(refs, sensors, study.noise_std, study.seed)
    full = _run(burgers_setup, ys)
    holes = ys.copy()
    rng = np.random.default_rng(42)
    holes[rng.random(holes.shape) < 0.3] = np.nan
    part = _run(burgers_setup, holes)
    test = np.isin(p, [0.3, 0.7])
    U = models.robust.U
    for name in ("jkf", "mkf"):
        assert np.isfinite(part[name].x).all()
        assert np.all(np.abs(part[name].p[test, -1] - p[test]) < 0.01), (name, part[name].p[test, -1])
        e_full = metrics.time_average(metrics.relative_mse(z, full[name].x, U), "second_half")
        e_part = metrics.time_average(metrics.relative_mse(z, part[name].x, U), "second_half")
        assert np.all(e_part[test] < 2 * e_full[test]), (name, e_part[test], e_full[test])
        # degraded steps are recorded: some steps have fewer than all 4 sensors
        n_rep = part[name].n_reported
        assert (n_rep < 4).mean() > 0.5 and (n_rep == 0).sum() > 0


def test_bad_measurements_are_rejected_before_computation(burgers_setup):
    study, train, z, p, ic, models, sensors, refs = burgers_setup
    ys = st_.measurements(refs, sensors, study.noise_std, study.seed)
    bad = ys.copy()
    bad[1, 5, 2] = np.inf
    with pytest.raises(DataError, match=r"infinite measurement at index \(1, 5, 2\)"):
        _run(burgers_setup, bad)
    with pytest.raises(DataError, match=r"shape \(batch, time, 4\)"):
        _run(burgers_setup, ys[..., :3])
    with pytest.raises(DataError, match="p_true"):
        tuning = study.recipe.tuning
        fp = pipeline.filter_params(models, train, sensors, study.noise_std, tuning)
        pipeline.run(fp, ys, tuning.estimators(models.polytopic.weights), p_true=p[:-1])
    with pytest.raises(DataError, match="give p_true"):
        pipeline.run(fp, ys, tuning.estimators(models.polytopic.weights))
    with pytest.raises(DataError, match="different shapes"):
        pipeline.check_measurements([ys[0], ys[1][:-1]], 4)


@settings(max_examples=40, deadline=None)
@given(
    shape=st.lists(st.integers(0, 5), min_size=0, max_size=4).map(tuple),
    m=st.integers(1, 5),
)
def test_measurement_shape_validation_property(shape, m):
    ys = np.zeros(shape)
    ok = len(shape) == 3 and shape[2] == m and shape[1] >= 1
    if ok:
        assert pipeline.check_measurements(ys, m).shape == shape
    else:
        with pytest.raises(DataError, match="shape"):
            pipeline.check_measurements(ys, m)


def test_bad_config_and_tuning_are_clear_errors(burgers_setup):
    study, train, z, p, ic, models, sensors, refs = burgers_setup
    with pytest.raises(ConfigError, match="outside the training range"):
        pipeline.filter_params(models, train, sensors, 0.05, Tuning(parameter=ParameterModel(prior_mean=1.5)))
    with pytest.raises(ConfigError, match="noise_std"):
        pipeline.filter_params(models, train, sensors, 0.0, Tuning())
    with pytest.raises(ConfigError, match="noise_std"):
        pipeline.filter_params(models, train, sensors, -1.0, Tuning())
    with pytest.raises(ConfigError, match="estimator kind"):
        est.EstimatorSpec("enkf", "enkf", "robust")
    with pytest.raises(ConfigError, match="takes no sigma_points"):
        est.EstimatorSpec("kf", "kf", "robust", sigma_points=Tuning().sigma_points)
    with pytest.raises(ConfigError, match="ProcessNoise.scale"):
        ProcessNoise(scale=-1)
    with pytest.raises(ConfigError, match="ProcessNoise.source"):
        ProcessNoise("magic")
    with pytest.raises(ConfigError, match="train_params must be sorted"):
        BurgersStudy(train_params=(0.2, 0.0, 1.0))
    with pytest.raises(ConfigError, match="rank"):
        fit_models(train, 10_000)


# ------------------------------------------------------------------ long runs


def _long_run_case(setup, scenario):
    """Measurements simulated from the ROM itself: 10^4 steps from each of 20 states spread over the first 100
    snapshots of the p = 0.4 training run (every 5th: the same stretch of its limit cycle as 100 consecutive ones,
    at a fifth of the cost), batched."""
    study, train, z, p, ic, models, sensors, refs = setup
    noise = {"tiny_noise": 1e-6, "large_process_noise": 0.05, "one_sensor": 0.05}[scenario]
    tuning = replace(study.recipe.tuning, process_noise=ProcessNoise(scale=1e4 if scenario == "large_process_noise" else 1.0))
    if scenario == "one_sensor":
        sensors = PointSensors((17,), study.solver.n)
    fp = pipeline.filter_params(models, train, sensors, noise, tuning)
    K = 10_000
    A = jnp.asarray(models.polytopic.operators[2])  # true model: local ROM at p = 0.4
    x0 = jnp.asarray(train.snapshots[2, :100:5] @ models.robust.U)  # B = 20 states of the p = 0.4 training run
    B = x0.shape[0]

    def sim(x):
        def body(x, _):
            return A @ x, x
        return jax.lax.scan(body, x, None, length=K)[1]

    xs = jax.vmap(sim)(x0)  # (B, K, r)
    key = jax.random.PRNGKey(0)
    ys = jnp.einsum("mr,bkr->bkm", fp.robust.H, xs) + noise * jax.random.normal(key, (B, K, sensors.n_meas))
    return models, fp, tuning, np.asarray(ys), np.full(B, 0.4), np.asarray(xs)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["tiny_noise", "large_process_noise", "one_sensor"])
def test_long_runs_of_every_estimator_stay_finite_and_bounded(burgers_setup, scenario):
    models, fp, tuning, ys, p_true, xs = _long_run_case(burgers_setup, scenario)
    estimates = pipeline.run(fp, ys, tuning.estimators(models.polytopic.weights), p_true=p_true)
    x_max = np.abs(xs).max()
    for name, e in estimates.items():
        assert np.isfinite(e.x).all() and np.isfinite(e.x_var).all(), name
        assert (e.x_var > 0).all(), name
        assert np.abs(e.x).max() < 10 * x_max, name  # no growth beyond the physical range
        if name in ("jkf", "mkf"):
            assert np.isfinite(e.p).all() and (e.p >= 0).all() and (e.p <= 1).all(), name
            assert (e.p_var >= 0).all(), name


# ------------------------------------------------------------------ data safety


def _cli(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "dualest", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_killed_generation_leaves_no_corrupt_file_and_resumes(tmp_path, burgers_quick_reproduction):
    cache = tmp_path / "cache"
    folder = cache / "burgers"
    proc = _cli("reproduce", "burgers", "--quick", "--out", str(tmp_path / "a"), "--cache-dir", str(cache), "--no-figures")
    deadline = time.time() + 300
    while time.time() < deadline:
        if folder.exists() and len(list(folder.glob("*.nc"))) >= 2:
            break
        if proc.poll() is not None:
            pytest.fail(f"run ended before it could be killed: {proc.communicate()[1]}")
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = sorted(folder.glob("*.nc"))
    assert 2 <= len(finished) < 8, "kill must land in the middle of the generation"
    for f in finished:  # every finished file verifies
        load_trajectories(f)
    res = _cli("reproduce", "burgers", "--quick", "--out", str(tmp_path / "b"), "--cache-dir", str(cache), "--no-figures")
    _, err = res.communicate(timeout=600)
    assert res.returncode == 0, err
    assert f"{len(finished)} of 8 trajectories found" in err
    assert not list(folder.glob(".*.tmp")), "stale temporary files must be cleaned"
    # the resumed result equals an uninterrupted run's (the session's `reproduce burgers --quick` into an
    # empty cache of its own, conftest.py; figures change no row)
    _, fresh_out, _ = burgers_quick_reproduction
    rb = json.loads((tmp_path / "b" / "results.json").read_text())["rows"]
    rc = json.loads((fresh_out / "results.json").read_text())["rows"]
    assert rb == rc


def test_corrupt_cache_entry_is_recomputed_not_used(tmp_path):
    study = replace(BurgersStudy.quick(), test_params=(0.3,), n_steps=50, n_train_snapshots=60)
    logs = []
    a, cached = load_or_generate(study, tmp_path, log=logs.append)
    assert not cached
    files = sorted((tmp_path / "burgers").glob("*.nc"))
    victim = files[0]
    victim.write_bytes(victim.read_bytes()[:1000])  # truncated: a crash mid-copy, a full disk
    b, cached = load_or_generate(study, tmp_path, log=logs.append)
    assert not cached and any("failed verification" in m for m in logs)
    np.testing.assert_array_equal(a.snapshots, b.snapshots)
    load_trajectories(victim)  # rewritten, valid again
