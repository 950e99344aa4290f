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
                                                     dashboard_address=None)):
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
