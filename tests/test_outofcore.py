"""Out-of-core fit (dualest.rom.outofcore) equals the in-memory fits; the zarr store is written atomically
and read back checked; many streams through dask (dualest.estimators.streams) equal the in-process batch."""

import numpy as np
import pytest

import dualest  # noqa: F401
from dualest.data import TrajectorySet
from dualest.errors import DataError
from dualest.rom import fit_models, fit_models_outofcore, open_snapshots, write_snapshots

pytest.importorskip("dask")


def low_rank(n=503, q=3, T=41, K=6, noise=1e-3, seed=0, reps=1):
    """Burgers-like travelling low-rank waves with p-dependent speed, plus noise; q nodes x reps trajectories."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ps = np.repeat(np.linspace(0.5, 1.5, q), reps)
    t = 0.1 * np.arange(T)
    Z = np.empty((len(ps), T, n))
    for i, p in enumerate(ps):
        a = rng.standard_normal(K) * np.exp(-np.arange(K) / 2.0)
        Z[i] = sum(a[k] * np.exp(-0.05 * k * t)[:, None] * np.sin((k + 1) * (x[None] - p * t[:, None]))
                   for k in range(K))
        Z[i] += noise * rng.standard_normal((T, n))
    perm = rng.permutation(len(ps))  # unsorted on purpose
    return TrajectorySet(Z[perm], ps[perm], 0.1)


def rel(a, b):
    return np.max(np.abs(a - b)) / np.max(np.abs(b))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    ts = low_rank(reps=2)
    path = write_snapshots(tmp_path_factory.mktemp("ooc") / "snaps.zarr", ts, space_chunk=97)  # 97 does not divide 503
    return ts, path


def test_a_killed_write_leaves_nothing_that_is_read(tmp_path):
    """A writer process killed (SIGKILL) mid-write leaves only its hidden temporary folder."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "s.zarr"
    code = (f"import time, numpy as np\nfrom dualest.rom import write_snapshots\n"
            f"def chunks():\n    for i in range(1000):\n        yield np.ones((1, 5, 64)), [float(i % 2)]\n"
            f"        print(i, flush=True); time.sleep(0.05)\n"
            f"write_snapshots({str(path)!r}, chunks(), dt=1.0)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=os.environ.copy())
    for _ in range(3):  # three trajectories written
        proc.stdout.readline()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(0.1)
    assert not path.exists()
    assert [p.name.startswith(".s.zarr.") for p in tmp_path.iterdir()] == [True]
    with pytest.raises(DataError, match="no snapshot store"):
        open_snapshots(path)


@pytest.mark.parametrize("method", ["gram", "randomized"])
def test_outofcore_fit_equals_the_in_memory_fit(data, method):
    ts, path = data
    ref, rinfo = fit_models(ts, 8, local_rank=6, method=method, return_info=True)
    got, info = fit_models_outofcore(path, 8, local_rank=6, method=method, block_mb=0.05, return_info=True)
    assert rel(info.singular_values, rinfo.singular_values) < 1e-10
    assert rel(info.local_singular_values, rinfo.local_singular_values) < 1e-10
    assert rel(got.robust.U, ref.robust.U) < 1e-10
    assert rel(got.robust.A, ref.robust.A) < 1e-10
    assert rel(got.polytopic.operators, ref.polytopic.operators) < 1e-10
    assert rel(got.robust.Q, ref.robust.Q) < 1e-8
    assert rel(got.polytopic.Q, ref.polytopic.Q) < 1e-8
    np.testing.assert_array_equal(got.polytopic.params, ref.polytopic.params)
    if method == "gram":  # and the SVD path of the in-memory fit
        svd = fit_models(ts, 8, local_rank=6, method="svd")
        assert rel(info.singular_values, svd.robust.singular_values) < 1e-10
        assert rel(got.robust.A, svd.robust.A) < 1e-10
        assert rel(got.polytopic.operators, svd.polytopic.operators) < 1e-10


def test_outofcore_fit_on_a_distributed_cluster_and_from_chunks(tmp_path):
    distributed = pytest.importorskip("distributed")
    ts = low_rank(n=211, q=3, T=31)
    order = np.argsort(ts.params)  # chunks of trajectories, of uneven sizes
    parts = [(ts.snapshots[order[:2]], ts.params[order[:2]]), (ts.snapshots[order[2:]], ts.params[order[2:]])]
    path = write_snapshots(tmp_path / "s.zarr", parts, dt=ts.dt, space_chunk=50)
    st = open_snapshots(path)
    assert st.snapshots.shape == ts.snapshots.shape and st.dt == ts.dt
    ref = fit_models(ts, 6, method="gram")
    with distributed.Client(distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                                     dashboard_address=":0")):
        got = fit_models_outofcore(st, 6, block_mb=0.02)
    assert rel(got.robust.A, ref.robust.A) < 1e-10
    assert rel(got.polytopic.operators, ref.polytopic.operators) < 1e-10


def test_the_store_is_written_atomically_and_checked_on_reading(tmp_path):
    ts = low_rank(n=64, q=2, T=11)
    path = tmp_path / "s.zarr"

    def failing():
        yield ts.snapshots[:1], ts.params[:1]
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="killed"):
        write_snapshots(path, failing(), dt=0.1)
    assert list(tmp_path.iterdir()) == []  # nothing half-written left, nothing to read
    with pytest.raises(DataError, match="no snapshot store"):
        open_snapshots(path)
    write_snapshots(path, ts)
    with pytest.raises(DataError, match="exists"):
        write_snapshots(path, ts)
    write_snapshots(path, ts, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.zarr"]
    bad = ts.snapshots.copy()
    bad[0, 3, 5] = np.nan
    with pytest.raises(DataError, match="non-finite"):
        write_snapshots(tmp_path / "b.zarr", [(bad, ts.params)], dt=0.1)
    with pytest.raises(DataError, match="shape"):
        write_snapshots(tmp_path / "b.zarr", [(ts.snapshots, ts.params), (ts.snapshots[:, :5], ts.params)], dt=0.1)
    import zarr

    g = zarr.open_group(str(path), mode="a")
    del g["params"]
    with pytest.raises(DataError, match="no array 'params'"):
        open_snapshots(path)
    g.create_array("params", data=np.zeros(5))
    with pytest.raises(DataError, match="params for 2 trajectories"):
        open_snapshots(path)
    with pytest.raises(DataError, match="not a zarr group"):
        open_snapshots(tmp_path)
    zarr.open_group(str(tmp_path / "o.zarr"), mode="w")
    with pytest.raises(DataError, match="not a dualest snapshot store"):
        open_snapshots(tmp_path / "o.zarr")


def stream_problem(r=4, m=3, q=4, S=23, T=40, seed=1):
    """A small polytopic ROM, its robust KF model and ``S`` measurement streams (some sensors missing)."""
    from dualest import estimators as est

    rng = np.random.default_rng(seed)
    centers = np.linspace(0.0, 1.0, q)
    basis = np.linalg.qr(rng.standard_normal((r, r)))[0]
    ops = []
    for p in centers:
        M = np.zeros((r, r))
        for j, f in enumerate(0.05 * (1 + np.arange(r // 2)) * (1 + 0.5 * p)):
            M[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = 0.99 * np.array([[np.cos(f), -np.sin(f)], [np.sin(f), np.cos(f)]])
        ops.append(basis @ M @ basis.T)
    ops = np.array(ops)
    H = rng.standard_normal((m, r)) / np.sqrt(r)
    Q, R = 1e-4 * np.eye(r), 0.05**2 * np.eye(m)
    adaptive = est.AdaptiveParams(ops, centers, Q, H, R, np.zeros(r), np.eye(r), np.asarray(0.5), np.asarray(1 / 12),
                                  np.asarray(1e-8))
    robust = est.KFParams(ops[1], Q, H, R, np.zeros(r), np.eye(r), np.asarray(0.4))
    ys = rng.standard_normal((S, T, m)) * 0.3
    ys[rng.random(ys.shape) < 0.05] = np.nan
    return est.FilterParams(robust, adaptive), ys


@pytest.mark.parametrize("which", ["jkf", "rrom-kf", "known-p-kf"])
def test_run_streams_equals_the_in_process_batched_run(tmp_path, which):
    import dask.array as da

    from dualest import estimators as est
    from dualest.rom import SoftmaxWeights

    fp, ys = stream_problem()
    spec = {"jkf": est.joint_ukf(), "rrom-kf": est.rrom_kf(), "known-p-kf": est.known_p_kf(SoftmaxWeights())}[which]
    p_true = np.linspace(0.1, 0.9, ys.shape[0]) if which == "known-p-kf" else None
    ref = est.run(spec, est.params_for(spec, fp, p_true), ys, engine="numba")
    out = est.run_streams(fp, spec, da.from_array(ys, chunks=(5, 40, 3)), tmp_path / "est.zarr", p_true=p_true)
    got = est.open_estimates(out)
    for f in got:
        np.testing.assert_array_equal(got[f][...], np.asarray(getattr(ref, f)), err_msg=f)
    assert "x" in got and "p" in got


def test_run_streams_reports_the_model_error_in_p_as_the_pipeline(tmp_path):
    import dask.array as da

    from dualest import estimators as est
    from dualest import pipeline

    fp, ys = stream_problem()
    fp = fp._replace(p_model_var=np.linspace(1e-4, 4e-4, np.size(fp.adaptive.centers)))
    spec = est.joint_ukf()
    ref = pipeline.run(fp, ys, [spec])["jkf"]
    got = est.open_estimates(est.run_streams(fp, spec, da.from_array(ys, chunks=(5, 40, 3)), tmp_path / "e.zarr"))
    np.testing.assert_array_equal(got["p_var"][...], ref.p_var)
    assert np.all(got["p_var"][...] >= 1e-4)


def test_run_streams_on_a_cluster_and_its_errors(tmp_path):
    import dask.array as da
    distributed = pytest.importorskip("distributed")

    from dualest import estimators as est
    from dualest.errors import ConfigError

    fp, ys = stream_problem(S=11, T=25)
    spec = est.joint_ukf()
    ref = est.run(spec, fp.adaptive, ys, engine="numba")
    with distributed.Client(distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                                     dashboard_address=":0")) as client:
        out = est.run_streams(fp, spec, da.from_array(ys, chunks=(4, 25, 3)), tmp_path / "e.zarr", client=client,
                              fields=["x", "p"])
    got = est.open_estimates(out)
    assert sorted(got) == ["p", "x"]
    np.testing.assert_array_equal(got["x"][...], ref.x)
    with pytest.raises(DataError, match="exists"):
        est.run_streams(fp, spec, ys, out)
    with pytest.raises(DataError, match=r"\(streams, time, m\)"):
        est.run_streams(fp, spec, ys[0], tmp_path / "f.zarr")
    with pytest.raises(DataError):  # the wrong number of sensors
        est.run_streams(fp, spec, ys[:, :, :2], tmp_path / "f.zarr")
    with pytest.raises(ConfigError, match="unknown estimate fields"):
        est.run_streams(fp, spec, ys, tmp_path / "f.zarr", fields=["x", "xx"])
    with pytest.raises(DataError, match="one value per stream"):
        est.run_streams(fp, est.known_p_kf(spec.weights), ys, tmp_path / "f.zarr", p_true=[0.5])
    assert not (tmp_path / "f.zarr").exists()
