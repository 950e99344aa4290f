"""`dualest fit / estimate / evaluate / info` on a user's files: a flattened 2D field, CSV readings, and the
mistakes a user makes (each one line, exit code 2)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from _shared import cli


def dualest(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "dualest", *args], capture_output=True, text=True, timeout=600,
                          cwd=cwd, env={**os.environ})


def _field(c, nx=12, ny=10, T=300, phase=0.0):
    """A 2D wave travelling in x at speed c, modulated in y: (time, x, y)."""
    x = np.linspace(0, 2 * np.pi, nx, endpoint=False)
    y = np.linspace(-1, 1, ny)
    t = 0.1 * np.arange(T)
    u = np.sin(x[None, :, None] - c * t[:, None, None] + phase) * np.exp(-y[None, None, :] ** 2)
    u += 0.3 * np.cos(2 * (x[None, :, None] - c * t[:, None, None]) + phase) * y[None, None, :]
    return x, y, t, u


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli2d")
    speeds = [0.5, 0.75, 1.0, 1.25, 1.5]
    x, y, t, _ = _field(1.0)
    u = np.stack([_field(c, phase=ph)[3] for c in speeds for ph in (0.0, 1.0)])
    xr.Dataset({"u": (("trajectory", "time", "x", "y"), u)},
               coords={"speed": ("trajectory", np.repeat(speeds, 2)), "time": t, "x": x, "y": y}
               ).to_netcdf(d / "train.nc", engine="h5netcdf")
    test = np.stack([_field(c, phase=0.5)[3] for c in (0.6, 1.1)])
    xr.Dataset({"u": (("trajectory", "time", "x", "y"), test)},
               coords={"speed": ("trajectory", [0.6, 1.1]), "time": t, "x": x, "y": y}
               ).to_netcdf(d / "test.nc", engine="h5netcdf")
    (d / "points.csv").write_text("x,y\n0.5,0.0\n2.0,0.5\n4.0,-0.5\n")
    res = dualest("fit", str(d / "train.nc"), "-o", str(d / "model.h5"), "--param", "speed", "--rank", "4",
                  "--sensors", str(d / "points.csv"), "--noise-std", "0.01", "--preset", "paper")
    assert res.returncode == 0, res.stderr
    return d, test


def test_fit_info_estimate_evaluate_on_a_flattened_2d_field(files):
    """``fit`` as a real process (the module's fixture), the other verbs in-process (the tutorial runs every verb as
    a real process: test_tutorial.py)."""
    d, test = files
    info = json.loads(cli("info", str(d / "model.h5")).stdout)
    assert info["state_size"] == 120 and info["nodes"] == [0.5, 0.75, 1.0, 1.25, 1.5]
    idx = info["sensors"]["indices"]
    assert len(idx) == 3  # one value per point: a scalar field
    rng = np.random.default_rng(0)
    flat = test.reshape(2, 300, -1)
    ys = flat[:, :, idx] + 0.01 * rng.standard_normal((2, 300, 3))
    with open(d / "readings.csv", "w") as fh:  # the first stream as a CSV, a missing reading included
        fh.write("time,s0,s1,s2\n")
        for k, row in enumerate(ys[0]):
            cells = ["" if (k == 5 and j == 1) else f"{v:.6f}" for j, v in enumerate(row)]
            fh.write(f"{0.1 * k:.1f}," + ",".join(cells) + "\n")
    res = cli("estimate", str(d / "model.h5"), str(d / "readings.csv"), "-o", str(d / "est.nc"), "--field-steps",
                  "-1", "--estimator", "jkf")
    assert res.returncode == 0, res.stderr
    with xr.open_dataset(d / "est.nc", engine="h5netcdf") as ds:
        assert ds["field"].dims == ("estimator", "stream", "field_time", "x", "y")
        assert list(ds["estimator"].values) == ["jkf"] and int(ds["n_reported"][0, 0, 5]) == 2
        assert abs(float(ds["p"][0, 0, -1]) - 0.6) < 0.05
    res = cli("evaluate", str(d / "model.h5"), str(d / "test.nc"), "--param", "speed", "--out", str(d / "ev"))
    assert res.returncode == 0, res.stderr
    rows = json.loads((d / "ev" / "results.json").read_text())["rows"]
    keys = {"estimator", "param", "rel_mse_second_half", "ratio_vs_rrom"}
    assert all(keys <= set(r) for r in rows) and {r["estimator"] for r in rows} >= {"rrom-kf", "jkf", "mkf"}
    assert all("param_final" in r and "param_error_max_last10" in r for r in rows if r["estimator"] in ("jkf", "mkf"))
    assert (d / "ev" / "figures" / "field_final.png").stat().st_size > 5000


def test_fit_with_the_changing_preset_records_the_null_and_the_calibration(files, tmp_path):
    """``fit --preset changing`` on a user's file: the change test's null and p's variance calibration, one value per
    node, measured on the training runs and written to the model (``info``); the other presets record 1."""
    d, _ = files
    res = cli("fit", str(d / "train.nc"), "-o", str(tmp_path / "m.h5"), "--param", "speed", "--rank", "4",
              "--sensors", str(d / "points.csv"), "--noise-std", "0.01", "--preset", "changing")
    assert res.returncode == 0, res.stderr
    info = json.loads(cli("info", str(tmp_path / "m.h5")).stdout)
    assert info["recipe"]["tuning"]["parameter"]["changes"] is True
    cal, null = np.asarray(info["p_var_calibration"]), np.asarray(info["change_test_null"])
    assert cal.shape == null.shape == (5,) and np.all(cal > 0) and np.all(null >= 1.0)
    assert not np.allclose(cal, 1.0)  # measured, not the default
    assert json.loads(cli("info", str(d / "model.h5")).stdout)["p_var_calibration"] == 1.0  # the paper preset's


@pytest.mark.parametrize("args, message", [
    (["--sensors", "x=0.5"], "1D grid with coordinate 'x'"),
    (["--sensors", "0,64.5"], "must be integers"),
    (["--sensors", "0,999"], "outside the state of size 120"),
    (["--sensors", "POINTS", "--param", "nope"], "no parameter 'nope'"),
    (["--sensors", "d-optimal:three"], "d-optimal:N"),
])
def test_fit_mistakes_are_one_line(files, tmp_path, args, message):
    d, _ = files
    args = [str(d / "points.csv") if a == "POINTS" else a for a in args]
    if "--param" not in args:
        args += ["--param", "speed"]
    res = cli("fit", str(d / "train.nc"), "-o", str(tmp_path / "m.h5"), "--noise-std", "0.01", *args)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "m.h5").exists()


def test_fit_refuses_a_sensor_point_outside_the_grid(files, tmp_path):
    """Once, not in every case above (it is the same command in each)."""
    d, _ = files
    (tmp_path / "far.csv").write_text("x,y\n99.0,0.0\n")
    res = cli("fit", str(d / "train.nc"), "-o", str(tmp_path / "m.h5"), "--noise-std", "0.01", "--param", "speed",
                  "--sensors", str(tmp_path / "far.csv"))
    assert res.returncode == 2 and "outside the grid" in res.stderr


def test_estimate_mistakes_are_one_line(files, tmp_path):
    d, _ = files
    xr.Dataset({"z": (("time", "sensor"), np.zeros((5, 3)))}).to_netcdf(tmp_path / "noy.nc", engine="h5netcdf")
    xr.Dataset({"y": (("time", "sensor"), np.zeros((5, 4)))}).to_netcdf(tmp_path / "four.nc", engine="h5netcdf")
    for f, message in (("noy.nc", "no variable 'y'"), ("four.nc", "4 sensors, the model has 3")):
        res = cli("estimate", str(d / "model.h5"), str(tmp_path / f), "-o", str(tmp_path / "e.nc"))
        assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, res.stderr
    res = cli("info", str(tmp_path / "four.nc"))
    assert res.returncode == 2 and "model file" in res.stderr


def test_dims_of_other_names_are_given_with_dims(files, tmp_path):
    """A file whose trajectory and time dimensions have other names: the refusal says how to name them on the
    command line, ``--dims`` does, and a malformed ``--dims`` is one line."""
    d, _ = files
    ds = xr.open_dataset(d / "train.nc", engine="h5netcdf").rename(trajectory="run", time="t")
    ds.to_netcdf(tmp_path / "renamed.nc", engine="h5netcdf")
    args = ("fit", tmp_path / "renamed.nc", "-o", tmp_path / "m.h5", "--param", "speed", "--rank", "4",
            "--sensors", "0,40,80", "--noise-std", "0.01", "--preset", "paper")
    res = cli(*args)
    assert res.returncode == 2 and "--dims trajectory=<dimension>,time=<dimension>" in res.stderr, res.stderr
    for bad in ("run,t", "trajectory=run,times=t", "time="):
        res = cli(*args, "--dims", bad)
        assert res.returncode == 2 and "--dims takes trajectory=<dimension>,time=<dimension>" in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "m.h5").exists()
    res = cli(*args, "--dims", "trajectory=run,time=t")
    assert res.returncode == 0, res.stderr
    assert json.loads(cli("info", tmp_path / "m.h5").stdout)["provenance"]["n_trajectories"] == 10


def test_evaluate_warns_about_test_runs_outside_the_training_range(files, tmp_path):
    d, test = files
    x, y, t, _ = _field(1.0)
    xr.Dataset({"u": (("trajectory", "time", "x", "y"), np.stack([_field(c, phase=0.5)[3] for c in (1.1, 2.0)]))},
               coords={"speed": ("trajectory", [1.1, 2.0]), "time": t, "x": x, "y": y}
               ).to_netcdf(tmp_path / "far.nc", engine="h5netcdf")
    res = cli("evaluate", d / "model.h5", tmp_path / "far.nc", "--param", "speed", "--out", tmp_path / "ev",
              "--no-figures")
    assert res.returncode == 0, res.stderr
    lines = [l for l in res.stderr.splitlines() if l.startswith("dualest: warning:")]
    assert any("test runs [1] have p = [2.0], outside the model's training range [0.5, 1.5]" in l for l in lines), res.stderr
    assert "UserWarning" not in res.stderr


def _jump_file(path, high):
    """A user's test file with the speed on (trajectory, time): run 0 at 0.9, run 1 jumping 0.6 -> ``high`` at t = 15
    (its field that of 1.1 after the jump); returns the times and run 1's speed."""
    x, y, t, _ = _field(1.0)
    speed = np.where(t >= 15.0, high, 0.6)
    u = np.where(t[:, None, None] >= 15.0, _field(1.1, phase=0.5)[3], _field(0.6, phase=0.5)[3])
    xr.Dataset({"u": (("trajectory", "time", "x", "y"), np.stack([_field(0.9)[3], u]))},
               coords={"speed": (("trajectory", "time"), np.stack([np.full(t.size, 0.9), speed])), "time": t,
                       "x": x, "y": y}).to_netcdf(path, engine="h5netcdf")
    return t, speed


def test_a_parameter_given_at_every_snapshot_is_read_as_its_series_and_evaluate_scores_against_it(files, tmp_path):
    """A user's test file with the parameter on (trajectory, time) (a run whose speed jumps): read as the true p at
    every snapshot (not as a vector parameter of one component per time step); evaluate scores every estimate of p
    against the series, step by step (oracle: the coverage and the re-acquisition recomputed from series.nc)."""
    from dualest.data import read_dataset

    d, _ = files
    t, speed = _jump_file(tmp_path / "jump.nc", 1.1)
    ts = read_dataset(tmp_path / "jump.nc", param="speed")
    assert ts.n_params is None and ts.params.tolist() == [0.9, 0.6]
    np.testing.assert_array_equal(ts.param_series[1], speed)
    assert ts.varying.tolist() == [False, True]
    res = cli("evaluate", d / "model.h5", tmp_path / "jump.nc", "--param", "speed", "--out", tmp_path / "ev",
              "--no-figures")
    assert res.returncode == 0, res.stderr
    assert "jkf: largest final p error" in res.stdout and "slowest re-acquisition after a jump" in res.stdout
    out = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert [(r["kind"], r["changes"]) for r in out["runs"]] == [("constant", []), ("jump", [15.0])]
    rows = {(r["scenario"], r["estimator"]): r for r in out["rows"]}
    assert ("trajectory-1", "known-p-kf") in rows
    assert not any(k[1].endswith("constant-p") for k in rows)  # the paper preset's p is constant already
    ds = xr.load_dataset(tmp_path / "ev" / "series.nc", engine="h5netcdf")
    np.testing.assert_array_equal(ds["p_true"].sel(scenario="trajectory-1").values, speed)
    tt = ds["time"].values
    quiet = ~((tt <= out["settle"]) | ((tt >= 15.0) & (tt <= 15.0 + out["settle"])))
    for label, name in (("apROM-jKF", "jkf"), ("MMKF", "mmkf")):
        ph = ds["p_hat"].sel(scenario="trajectory-1", p_estimator=label).values
        sd = ds["p_std"].sel(scenario="trajectory-1", p_estimator=label).values
        row = rows[("trajectory-1", name)]
        inside = np.abs(ph - speed) <= 1.959963984540054 * sd
        assert row["p_coverage_95_quiet"] == pytest.approx(inside[quiet].mean(), abs=1e-12)
        off = np.flatnonzero((tt >= 15.0) & (np.abs(ph - speed) > out["p_tol"]))
        expect = 0.0 if off.size == 0 else (np.inf if off[-1] == tt.size - 1 else tt[off[-1] + 1] - 15.0)
        assert row["reacquisition"][0]["max"] == pytest.approx(expect)
        assert row["p_final_abs_error_max"] == pytest.approx(abs(ph[-1] - 1.1))
    assert "## trajectory-1 (jump, changes at t = 15)" in (tmp_path / "ev" / "summary.md").read_text()


def test_evaluate_warns_about_a_changing_parameter_that_leaves_the_training_range(files, tmp_path):
    """The range check reads the whole series of a run whose parameter changes, not its first value."""
    d, _ = files
    _jump_file(tmp_path / "far.nc", 1.9)
    res = cli("evaluate", d / "model.h5", tmp_path / "far.nc", "--param", "speed", "--out", tmp_path / "ev",
              "--no-figures")
    assert res.returncode == 0, res.stderr
    assert "test runs [1] have p = [1.9], outside the model's training range [0.5, 1.5]" in res.stderr, res.stderr
