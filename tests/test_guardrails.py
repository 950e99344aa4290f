"""Ordinary mistakes give a clear error, or a warning where the data may still be right."""

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import pipeline
from dualest.data import TrajectorySet
from dualest.errors import ConfigError, DataError
from dualest.rom import fit_models
from dualest.sensors import PointSensors
from dualest.tuning import Tuning


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(0)
    params = np.array([1.0, 2.0, 3.0])
    basis = np.linalg.qr(rng.standard_normal((256, 4)))[0]
    Z = np.stack([np.cumsum(0.1 * rng.standard_normal((60, 4)), axis=0) @ basis.T for _ in params])
    train = TrajectorySet(Z, params, 0.1)
    return train, fit_models(train, 3)


def test_sensors_declared_for_another_state_size_are_refused(small):
    train, models = small
    with pytest.raises(DataError, match="state of 64 values, but the model's snapshots have 256"):
        pipeline.filter_params(models, train, PointSensors((0, 10), 64), 0.1, Tuning())
    with pytest.raises(ConfigError, match="outside the state of size 256"):
        PointSensors((0, 512), 256)


def test_a_fractional_sensor_index_is_refused_not_truncated():
    with pytest.raises(ConfigError, match="must be integers"):
        PointSensors((64.7, 3), 256)
    with pytest.raises(ConfigError, match="must be integers"):
        PointSensors(("a",), 256)
    assert PointSensors((64.0, 3), 256).indices == (64, 3)


def test_a_true_parameter_outside_the_training_range_is_flagged(small):
    train, models = small
    sensors = PointSensors((0, 10), 256)
    fp = pipeline.filter_params(models, train, sensors, 0.1, Tuning())
    ys = np.zeros((2, 5, 2))
    specs = Tuning().estimators(models.polytopic.weights)
    with pytest.warns(UserWarning, match=r"true p \[3.5\] \(sequences \[1\]\) outside the training range \[1, 3\]"):
        pipeline.run(fp, ys, specs, p_true=[2.0, 3.5])


def test_an_estimate_pressed_against_the_training_range_is_flagged_per_step_and_in_the_summary():
    """Data from a model beyond the last node (the operator extrapolated half a node spacing past p = 4):
    the jKF's p-hat stays near the range end and its update lands beyond it (so it is clipped onto it) at
    a third of the second half's steps, and the summary row says so; data from the interior model
    p = 2.15 (between the nodes) is never flagged."""
    from _shared import adaptive_params, simulate_linear

    from dualest.estimators import engine as eng
    from dualest.estimators.spec import joint_ukf
    from dualest.evaluate import metrics
    from dualest.evaluate.scoring import summarize
    from dualest.rom import LinearInterpWeights

    ap = adaptive_params(seed=2, q_p=1e-4, rv=0.001, q=0.002)
    ops = np.asarray(ap.operators)
    A_out = ops[-1] + 0.5 * (ops[-1] - ops[-2])
    A_out *= min(1.0, 0.97 / np.max(np.abs(np.linalg.eigvals(A_out))))
    A_in = 0.5 * (ops[1] + ops[2])  # p = 2.15 on linear weights
    ys = np.concatenate([simulate_linear(A, ap.Q, ap.H, ap.R, ap.m0, ap.P0, 600, 3, seed=1)[1] for A in (A_out, A_in)])
    spec = joint_ukf(LinearInterpWeights())
    est = eng.run(spec, ap, ys)
    flags = metrics.at_range_end(est.p, (1.0, 4.0))
    assert flags[:3, 300:].mean() > 0.2 and np.asarray(est.p)[:3, 300:].mean() > 3.9
    assert not flags[3:].any()
    p_true = np.array([4.75] * 3 + [2.15] * 3)
    rows = summarize({"jkf": np.zeros(ys.shape[:2])}, {"jkf": est}, p_true, 1.0, 0.01, 2, p_range=(1.0, 4.0))
    frac = {r["p"]: r["p_at_range_end_fraction"] for r in rows}
    assert frac[4.75] > 0.2 and frac[2.15] == 0.0
