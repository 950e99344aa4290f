"""A fitted model through one file: identical estimates in a fresh process, corruption refused, nothing
half-written."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest.data import TrajectorySet
from dualest.errors import CorruptDataError, DataError
from dualest.model import fit, load
from dualest.sensors import PointSensors
from dualest.tuning import Recipe, paper, recommended


def _data(params=(1.0, 2.0, 3.0, 4.0), T=150, n=40, seed=0):
    """Trajectories of a linear system whose rotation speed grows with p, lifted to n values."""
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.standard_normal((n, 4)))[0]
    Z = []
    for p in params:
        th = 0.1 + 0.05 * p
        R = np.kron(np.eye(2), np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]))
        x, xs = np.array([1.0, 0.0, 0.5, 0.5]), []
        for _ in range(T):
            xs.append(x)
            x = 0.999 * R @ x
        Z.append(np.array(xs) @ basis.T + 1e-3 * rng.standard_normal((T, n)))
    return TrajectorySet(np.stack(Z), np.array(params), 0.1)


@pytest.fixture(scope="module", params=["paper", "recommended"])
def saved(request, tmp_path_factory):
    train = _data()
    sensors = PointSensors((3, 11, 29), train.n_space)
    model = fit(train, 4, sensors, 0.01, request.param)
    path = tmp_path_factory.mktemp("model") / "model.h5"
    model.save(path, provenance={"data": "synthetic"})
    ys = sensors.observe(_data((2.5,), seed=1).snapshots) + 0.01 * np.random.default_rng(2).standard_normal((1, 150, 3))
    return model, path, ys


def test_recipe_round_trips_through_its_dict():
    for r in (paper(), recommended()):
        assert Recipe.from_dict(json.loads(json.dumps(r.to_dict()))) == r


def test_loaded_model_gives_identical_estimates_in_a_fresh_process(saved, tmp_path):
    model, path, ys = saved
    np.save(tmp_path / "ys.npy", ys)
    here = model.run(ys, p_true=[2.5])
    code = (
        "import numpy as np, sys; from dualest.model import load; "
        f"m = load({str(path)!r}); e = m.run(np.load({str(tmp_path / 'ys.npy')!r}), p_true=[2.5]); "
        f"np.savez({str(tmp_path / 'out.npz')!r}, **{{k + '_x': v.x for k, v in e.items()}}, "
        "**{k + '_p': v.p for k, v in e.items()}, z=m.reconstruct('jkf', e['jkf'].x, e['jkf'].p))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    there = np.load(tmp_path / "out.npz")
    assert set(here) == {"rrom-kf", "jkf", "mkf", "mmkf", "known-p-kf"}
    for k, e in here.items():
        np.testing.assert_allclose(there[k + "_x"], e.x, rtol=0, atol=1e-12)
        if k != "rrom-kf":
            np.testing.assert_allclose(there[k + "_p"], e.p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(there["z"], model.reconstruct("jkf", here["jkf"].x, here["jkf"].p), atol=1e-12)


def test_loaded_model_equals_the_fitted_one(saved):
    model, path, _ = saved
    m = load(path)
    assert m.recipe == model.recipe and m.sensors == model.sensors and m.noise_std == model.noise_std
    np.testing.assert_array_equal(m.models.polytopic.operators, model.models.polytopic.operators)
    assert m.models.polytopic.weights == model.models.polytopic.weights
    assert set(m.lifts) == set(model.lifts)
    if m.lifts:
        assert m.lifts["jkf"] is m.lifts["mkf"]  # one shared lift stays one
        np.testing.assert_array_equal(m.lifts["jkf"].B, model.lifts["jkf"].B)
    info = m.info()
    assert info["nodes"] == [1.0, 2.0, 3.0, 4.0] and info["rank"] == 4 and info["state_size"] == 40


def test_corrupt_or_foreign_files_are_refused(saved, tmp_path):
    import h5py

    _, path, _ = saved
    bad = tmp_path / "bad.h5"
    bad.write_bytes(path.read_bytes())
    with h5py.File(bad, "r+") as f:
        f["polytopic/operators"][0, 0, 0] += 1e-9  # one flipped number
    with pytest.raises(CorruptDataError, match="checksum"):
        load(bad)
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(CorruptDataError, match="cannot read"):
        load(trunc)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.zeros(3)
    with pytest.raises(CorruptDataError, match="not a dualest model"):
        load(other)
    with pytest.raises(DataError, match="no such model file"):
        load(tmp_path / "missing.h5")


def test_a_failed_save_leaves_the_old_file_and_no_temporary(saved, tmp_path, monkeypatch):
    import os

    model, path, _ = saved
    target = tmp_path / "m.h5"
    model.save(target)
    before = target.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        model.save(target)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.h5"]


def test_bound_estimator_filters_to_a_dataset_and_streams_the_same_numbers(saved):
    from dualest import online

    model, _, ys = saved
    ds = model.estimator("jkf").filter(ys[0], field_steps=[-1])
    ref = model.run(ys, ["jkf"])["jkf"]
    np.testing.assert_array_equal(ds["p"].sel(estimator="jkf").values, ref.p)
    np.testing.assert_allclose(ds["p_std"].values[0], np.sqrt(ref.p_var), rtol=1e-12)
    assert ds["field"].shape == (1, 1, 1, 40)
    state = model.estimator("jkf").online()
    for y in ys[0, :20]:
        state, e = online.step(state, y)
    assert abs(float(e.p) - ref.p[0, 19]) < 1e-9
    # other sensors: H and R replaced, the rest kept
    other = model.estimator("mkf", sensors=PointSensors((0, 5), 40), noise_std=0.02)
    assert other.model.params.adaptive.H.shape == (2, 4) and float(other.model.params.robust.R[0, 0]) == 0.02**2
    np.testing.assert_array_equal(other.model.params.adaptive.operators, model.params.adaptive.operators)
    for name in ("p_model_var", "bank_Q"):
        a, b = getattr(other.model.params, name), getattr(model.params, name)
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), name
    # the calibration of p's variance was measured with the fit's sensors: dropped with them
    q = len(model.params.adaptive.centers)
    calibrated = replace(model, params=model.params._replace(
        adaptive=model.params.adaptive._replace(p_var_scale=np.full(q, 0.1))))
    assert calibrated.info()["p_var_calibration"] == [0.1] * q
    assert float(calibrated.with_sensors(PointSensors((0, 5), 40), 0.02).params.adaptive.p_var_scale) == 1.0
    with pytest.raises(DataError, match="state of 64 values"):
        model.estimator("jkf", sensors=PointSensors((0,), 64))
    with pytest.raises(Exception, match="unknown estimator"):
        model.estimator("enkf")
