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
