"""Data container I/O, metrics closed forms, sensors."""

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest.evaluate import metrics
from dualest.data import TrajectorySet, load_trajectories, save_trajectories
from dualest.errors import ConfigError, CorruptDataError, DataError
from dualest.sensors import PointSensors, equally_spaced, noisy_measurements


def _ts():
    rng = np.random.default_rng(0)
    return TrajectorySet(
        rng.standard_normal((3, 7, 5)), [0.0, 0.5, 1.0], 0.05, {"x": np.linspace(0, 1, 5)}, {"who": "test"}
    )


def test_roundtrip_is_exact(tmp_path):
    ts = _ts()
    path = save_trajectories(ts, tmp_path / "d.nc")
    back = load_trajectories(path)
    np.testing.assert_array_equal(back.snapshots, ts.snapshots)
    np.testing.assert_array_equal(back.params, ts.params)
    np.testing.assert_array_equal(back.coords["x"], ts.coords["x"])
    assert back.dt == ts.dt and back.provenance == {"who": "test"}
    assert [p.name for p in tmp_path.iterdir()] == ["d.nc"]  # no temporary file left


def test_corrupt_and_truncated_files_are_detected(tmp_path):
    path = save_trajectories(_ts(), tmp_path / "d.nc")
    raw = bytearray(path.read_bytes())
    (tmp_path / "trunc.nc").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorruptDataError):
        load_trajectories(tmp_path / "trunc.nc")
    # flip bytes inside the (compressed) snapshot data: either unreadable or a checksum mismatch
    import h5py

    with h5py.File(path, "r+") as f:
        data = f["snapshots"][...]
        data[1, 2, 3] += 1.0
        f["snapshots"][...] = data
    with pytest.raises(CorruptDataError, match="checksum"):
        load_trajectories(path)


def test_container_validates_shapes_and_values():
    with pytest.raises(DataError, match="shape"):
        TrajectorySet(np.zeros((7, 5)), [0.0], 0.1)
    with pytest.raises(DataError, match="params"):
        TrajectorySet(np.zeros((2, 7, 5)), [0.0], 0.1)
    with pytest.raises(DataError, match="non-finite"):
        TrajectorySet(np.full((1, 2, 2), np.inf), [0.0], 0.1)
    with pytest.raises(DataError, match="dt"):
        TrajectorySet(np.zeros((1, 2, 2)), [0.0], 0.0)


def test_relative_error_and_lower_bound_closed_forms():
    U = np.eye(4)[:, :2]
    z = np.array([[3.0, 4.0, 0.0, 0.0], [1.0, 0.0, 1.0, 0.0]])
    x = np.array([[3.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(metrics.relative_mse(z, x, U), [16 / 25, 1 / 2])
    np.testing.assert_allclose(metrics.projection_mse(z, U), [0.0, 1 / 2])
    e = np.array([1.0, 2.0, 3.0, 6.0])
    assert metrics.time_average(e) == 3.0 and metrics.time_average(e, "second_half") == 4.5


def test_convergence_time():
    p_hat = np.array([[0.5, 0.31, 0.28, 0.305, 0.301, 0.299], [0.3] * 6, [0.3, 0.3, 0.3, 0.3, 0.3, 0.5]])
    t = metrics.convergence_time(p_hat, np.array([0.3, 0.3, 0.3]), dt=0.1, tol=0.01)
    np.testing.assert_allclose(t, [0.3, 0.0, np.inf])


def test_sensors():
    s = equally_spaced(256, 4)
    assert s.indices == (0, 64, 128, 192)
    z = np.arange(256.0)[None, :].repeat(3, 0)
    np.testing.assert_array_equal(s.observe(z), [[0, 64, 128, 192]] * 3)
    U = np.random.default_rng(0).standard_normal((256, 3))
    np.testing.assert_array_equal(s.reduced(U), s.matrix @ U)
    a = noisy_measurements(z, s, 0.05, 7)
    b = noisy_measurements(z, s, 0.05, 7)
    np.testing.assert_array_equal(a, b)
    big = noisy_measurements(np.zeros((20000, 256)), s, 0.05, 1)
    assert abs(big.std() - 0.05) < 1e-3
    with pytest.raises(ConfigError, match="positive"):
        noisy_measurements(z, s, 0.0, 1)
    with pytest.raises(ConfigError, match="outside"):
        PointSensors((0, 300), 256)
    with pytest.raises(ConfigError, match="distinct"):
        PointSensors((1, 1), 256)


def test_orthonormal_shortcut_equals_the_direct_formula():
    rng = np.random.default_rng(3)
    U, _ = np.linalg.qr(rng.standard_normal((64, 5)))
    z = rng.standard_normal((3, 20, 64))
    z[0] = (z[0] @ U) @ U.T + 1e-6 * z[0]  # nearly in range(U): tiny errors
    xs = {"a": z @ U + 1e-3 * rng.standard_normal((3, 20, 5)), "b": rng.standard_normal((3, 20, 5))}
    shortcut = metrics.relative_mses_orthonormal(z, xs, U)
    for name, x in xs.items():
        np.testing.assert_allclose(shortcut[name], metrics.relative_mse(z, x, U), rtol=1e-7, atol=1e-14)
    np.testing.assert_allclose(shortcut["lower bound"], metrics.projection_mse(z, U), rtol=1e-6, atol=1e-15)
