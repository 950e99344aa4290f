"""A user's own data into a TrajectorySet: xarray objects, netCDF files, zarr stores; the guardrails.

Fields on 1-D, 2-D and 3-D grids go in through named dimensions, come back out of
``unflatten`` with their coordinates, and survive a file round trip (a user's netCDF,
a zarr store, the package's own file); every ordinary mistake gives a DataError naming
what is missing, or a warning naming the suspect trajectory.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import xarray as xr

from dualest.data import (
    TrajectorySet,
    check,
    checksum,
    load_trajectories,
    read_dataset,
    save_trajectories,
    transient_report,
    transposition_hint,
)
from dualest.errors import CorruptDataError, DataError
from dualest.sensors import PointSensors

RNG = np.random.default_rng(7)


def _field(space: dict[str, np.ndarray], params=(0.5, 0.5, 1.0), n_time=6, dt=0.25, t0=2.0,
           extra_coords=None, name="u") -> xr.DataArray:
    """A random (trajectory, time, *space) DataArray with coordinates on every dim."""
    sizes = [len(v) for v in space.values()]
    da = xr.DataArray(
        RNG.standard_normal((len(params), n_time, *sizes)),
        dims=("trajectory", "time", *space),
        coords={"param": ("trajectory", list(params)), "time": t0 + dt * np.arange(n_time), **space,
                **(extra_coords or {})},
        name=name,
    )
    return da


SPACES = {
    "1d": {"x": np.linspace(0.0, 1.0, 9)},
    "2d": {"y": np.arange(4.0), "x": np.linspace(0.0, 2.0, 5)},
    "3d": {"z": np.array([-1.0, 1.0]), "y": np.arange(3.0), "x": np.linspace(0.0, 2.0, 4)},
}


@pytest.fixture(params=sorted(SPACES))
def field(request):
    extra = {}
    if request.param == "2d":  # an auxiliary coordinate over both spatial dims
        extra = {"lat": (("y", "x"), RNG.random((4, 5)))}
    return _field(SPACES[request.param], extra_coords=extra)


def test_from_xarray_flattens_in_c_order_and_unflattens(field):
    ts = TrajectorySet.from_xarray(field.to_dataset())
    space = field.dims[2:]
    assert ts.space_dims == space
    assert ts.space_shape == tuple(field.sizes[d] for d in space)
    assert ts.snapshots.shape == (3, 6, int(np.prod(ts.space_shape)))
    np.testing.assert_array_equal(ts.snapshots[1, 2], field.values[1, 2].ravel())  # C order
    assert ts.dt == pytest.approx(0.25) and np.all(ts.t0 == 2.0)
    np.testing.assert_array_equal(ts.params, [0.5, 0.5, 1.0])
    back = ts.unflatten(ts.snapshots)
    xr.testing.assert_equal(back, field)
    # a (time, space) array (one trajectory, a reconstruction) keeps its time coordinate
    one = ts.unflatten(ts.snapshots[0])
    assert one.dims == ("time", *space)
    xr.testing.assert_equal(one, field.isel(trajectory=0).drop_vars("param"))
    # a single snapshot or a mode: the spatial dims alone
    assert ts.unflatten(ts.snapshots[0, 0]).dims == space


def test_dims_in_another_order_are_transposed_by_name(field):
    ts = TrajectorySet.from_xarray(field)
    shuffled = field.transpose(*reversed(field.dims))  # (*space reversed, time, trajectory)
    ts2 = TrajectorySet.from_xarray(shuffled)
    assert ts2.space_dims == tuple(reversed(field.dims[2:]))
    xr.testing.assert_equal(ts2.unflatten(ts2.snapshots).transpose(*field.dims), field)
    # the same snapshots once the spatial dims are put back in the same order
    np.testing.assert_array_equal(
        ts2.unflatten(ts2.snapshots).transpose(*field.dims).values.reshape(ts.snapshots.shape), ts.snapshots
    )


def test_a_square_array_in_the_wrong_order_is_not_guessed_from_shape():
    # (trajectory, space, time) with n_space == n_time: only the names tell them apart
    da = xr.DataArray(RNG.standard_normal((2, 5, 5)), dims=("trajectory", "x", "time"),
                      coords={"param": ("trajectory", [1.0, 2.0]), "time": np.arange(5.0), "x": np.arange(5.0) * 3})
    ts = TrajectorySet.from_xarray(da)
    np.testing.assert_array_equal(ts.snapshots, da.values.transpose(0, 2, 1))


@pytest.mark.parametrize("store", ["netcdf", "netcdf3", "zarr", "own"])
def test_file_round_trip_restores_the_field_with_coordinates(field, store, tmp_path):
    ds = field.to_dataset()
    if store == "netcdf":
        path = tmp_path / "user.nc"
        ds.to_netcdf(path, engine="h5netcdf")
    elif store == "netcdf3":
        path = tmp_path / "user3.nc"
        ds.to_netcdf(path, engine="scipy")
    elif store == "zarr":
        path = tmp_path / "user.zarr"
        ds.to_zarr(path, zarr_format=2)
    else:
        path = save_trajectories(TrajectorySet.from_xarray(ds), tmp_path / "own.nc")
    ts = read_dataset(path)
    xr.testing.assert_equal(ts.unflatten(ts.snapshots), field)
    if store != "own":
        assert ts.provenance["source"] == str(path) and ts.provenance["variable"] == "u"


def test_own_file_shows_the_grid_to_an_xarray_user(tmp_path):
    # a set built from a bare array: its 1-D grid becomes a coordinate of the space dim
    grid = np.linspace(0.0, 1.0, 5)
    ts = TrajectorySet(RNG.standard_normal((2, 7, 5)), [0.0, 1.0], 0.1, {"x": grid}, {"who": "test"})
    path = save_trajectories(ts, tmp_path / "d.nc")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        snaps = ds["snapshots"]
        assert snaps.dims == ("trajectory", "time", "space")
        np.testing.assert_array_equal(snaps["x"].values, grid)
        np.testing.assert_array_equal(snaps["param"].values, [0.0, 1.0])
        np.testing.assert_allclose(snaps["time"].values, 0.1 * np.arange(7))
        assert ds.attrs["format"] == "dualest.TrajectorySet/2"
    back = load_trajectories(path)
    np.testing.assert_array_equal(back.coords["x"], grid)
    assert back.space_dims == () and back.provenance == {"who": "test"}
    # a named set: the snapshot variable has the spatial dims themselves
    named = TrajectorySet.from_xarray(_field(SPACES["2d"]))
    path2 = save_trajectories(named, tmp_path / "n.nc")
    with xr.open_dataset(path2, engine="h5netcdf") as ds:
        assert ds["snapshots"].dims == ("trajectory", "time", "y", "x")
        np.testing.assert_array_equal(ds["x"].values, SPACES["2d"]["x"])


def test_own_layout_is_a_user_layout_too(tmp_path):
    """A file of the package's layout opened with xarray reads back through from_xarray as well."""
    ts = TrajectorySet.from_xarray(_field(SPACES["3d"]))
    path = save_trajectories(ts, tmp_path / "own.nc")
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        again = TrajectorySet.from_xarray(ds)
    np.testing.assert_array_equal(again.snapshots, ts.snapshots)
    assert again.space_dims == ts.space_dims and again.coord_dims == ts.coord_dims
    # the same layout in a zarr store is recognised and its checksum verified
    from dualest.data.files import to_dataset

    ds, _ = to_dataset(ts)
    ds.to_zarr(tmp_path / "own.zarr", zarr_format=2)
    back = read_dataset(tmp_path / "own.zarr")
    np.testing.assert_array_equal(back.snapshots, ts.snapshots)
    ds.attrs["snapshots_sha256"] = "0" * 64
    ds.to_zarr(tmp_path / "bad.zarr", zarr_format=2)
    with pytest.raises(CorruptDataError, match="checksum"):
        read_dataset(tmp_path / "bad.zarr")


def test_zarr_store_without_zarr_says_what_to_install(tmp_path, monkeypatch):
    import sys

    from dualest.errors import MissingDependencyError

    (tmp_path / "store.zarr").mkdir()
    monkeypatch.setitem(sys.modules, "zarr", None)  # import zarr now raises ImportError
    with pytest.raises(MissingDependencyError, match="pip install zarr"):
        read_dataset(tmp_path / "store.zarr")


def test_trajectories_with_their_own_start_times_round_trip(tmp_path):
    ts = TrajectorySet(RNG.standard_normal((3, 4, 6)), [1.0, 1.0, 2.0], 0.5, t0=[10.0, 12.5, 0.0])
    np.testing.assert_allclose(ts.times[1], 12.5 + 0.5 * np.arange(4))
    np.testing.assert_allclose(ts.window(2, 2).t0, [11.0, 13.5, 1.0])
    np.testing.assert_allclose(ts.select([2, 0]).t0, [0.0, 10.0])
    back = load_trajectories(save_trajectories(ts, tmp_path / "t.nc"))
    np.testing.assert_array_equal(back.t0, ts.t0)
    np.testing.assert_array_equal(back.snapshots, ts.snapshots)


def test_old_layout_files_still_read(tmp_path):
    """A file of the first layout (grid as data variables coord_<name> on <name>_dim0)."""
    snaps = RNG.standard_normal((2, 5, 4))
    grid = np.linspace(0, 1, 4)
    ds = xr.Dataset(
        {"snapshots": (("trajectory", "time", "space"), snaps), "params": (("trajectory",), [0.1, 0.2]),
         "coord_x": (("x_dim0",), grid)},
        attrs={"dt": 0.05, "provenance": json.dumps({"a": 1}), "snapshots_sha256": checksum(snaps),
               "format": "dualest.TrajectorySet/1"},
    )
    path = tmp_path / "old.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    for ts in (load_trajectories(path), read_dataset(path)):
        np.testing.assert_array_equal(ts.snapshots, snaps)
        np.testing.assert_array_equal(ts.coords["x"], grid)
        assert ts.dt == 0.05 and ts.provenance == {"a": 1}


def test_own_file_goes_through_the_checksum(tmp_path):
    import h5py

    path = save_trajectories(TrajectorySet.from_xarray(_field(SPACES["1d"])), tmp_path / "own.nc")
    with h5py.File(path, "r+") as f:
        data = f["snapshots"][...]
        data[0, 1, 2] += 1.0
        f["snapshots"][...] = data
    with pytest.raises(CorruptDataError, match="checksum"):
        read_dataset(path)


def test_several_trajectories_per_parameter():
    da = _field(SPACES["1d"], params=(3.0, 3.0, 3.0, 5.0))
    ts = TrajectorySet.from_xarray(da)
    assert ts.n_traj == 4
    np.testing.assert_array_equal(ts.params, [3.0, 3.0, 3.0, 5.0])
    sub = ts.select(ts.params == 3.0)
    assert sub.n_traj == 3 and sub.space_dims == ("x",)
    xr.testing.assert_equal(sub.unflatten(sub.snapshots), da.isel(trajectory=[0, 1, 2]))


def test_parameter_as_a_data_variable_and_other_names():
    da = _field(SPACES["1d"]).rename(trajectory="run", time="t").drop_vars("param")
    ds = da.to_dataset().assign(Re=("run", [60.0, 60.0, 100.0]))
    ts = TrajectorySet.from_xarray(ds, param="Re", time="t", trajectory="run")
    np.testing.assert_array_equal(ts.params, [60.0, 60.0, 100.0])
    assert ts.dt == pytest.approx(0.25)


def test_datetime_time_coordinate_counts_seconds():
    da = _field(SPACES["1d"])
    da = da.assign_coords(time=np.datetime64("2024-01-01T00:00") + np.arange(6) * np.timedelta64(30, "s"))
    ts = TrajectorySet.from_xarray(da)
    assert ts.dt == 30.0 and ts.provenance["time_origin"].startswith("2024-01-01")


# ---------------------------------------------------------------------- errors naming what is missing


def test_missing_dimensions_are_named():
    da = _field(SPACES["1d"])
    with pytest.raises(DataError, match=r"no 'trajectory' dimension.*run: 3"):
        TrajectorySet.from_xarray(da.rename(trajectory="run"))
    with pytest.raises(DataError, match=r"no 'time' dimension.*t: 6"):
        TrajectorySet.from_xarray(da.rename(time="t"))
    with pytest.raises(DataError, match="no spatial dimension"):
        TrajectorySet.from_xarray(da.isel(x=0, drop=True))


def test_variable_choice_errors_list_the_candidates():
    a, b = _field(SPACES["1d"], name="u"), _field(SPACES["1d"], name="v")
    ds = xr.Dataset({"u": a, "v": b})
    with pytest.raises(DataError, match=r"several data variables.*u, v.*var="):
        TrajectorySet.from_xarray(ds)
    assert TrajectorySet.from_xarray(ds, var="v").provenance["variable"] == "v"
    with pytest.raises(DataError, match=r"no data variable 'w'; data variables: u .*, v "):
        TrajectorySet.from_xarray(ds, var="w")
    with pytest.raises(DataError, match=r"'x' is a coordinate, not a data variable"):
        TrajectorySet.from_xarray(ds, var="x")
    lonely = xr.Dataset({"u": (("run", "x"), np.zeros((2, 3)))})
    with pytest.raises(DataError, match=r"no data variable has both a 'trajectory' and a 'time'.*u \(run: 2, x: 3\)"):
        TrajectorySet.from_xarray(lonely)
    with pytest.raises(DataError, match="expected an xarray Dataset or DataArray"):
        TrajectorySet.from_xarray(np.zeros((2, 3, 4)))


def test_missing_parameter_is_named_with_what_is_there():
    ds = _field(SPACES["1d"]).to_dataset().assign(seed=("trajectory", [1, 2, 3]))
    with pytest.raises(DataError, match=r"no parameter 'Re'.*along 'trajectory': .*param.*seed"):
        TrajectorySet.from_xarray(ds, param="Re")
    with pytest.raises(DataError, match=r"no parameter 'param'.*none"):
        TrajectorySet.from_xarray(_field(SPACES["1d"]).drop_vars("param"))


def test_time_coordinate_missing_or_not_uniform():
    da = _field(SPACES["1d"])
    with pytest.raises(DataError, match=r"dimension 'time' has no coordinate"):
        TrajectorySet.from_xarray(da.drop_vars("time"))
    t = 2.0 + 0.25 * np.arange(6)
    t[4] += 0.05  # one late snapshot
    with pytest.raises(DataError, match=r"not equally spaced: the largest deviation .* is 0\.05.*t\[3\] = 2\.75"):
        TrajectorySet.from_xarray(da.assign_coords(time=t))
    with pytest.raises(DataError, match="must increase"):
        TrajectorySet.from_xarray(da.assign_coords(time=t[::-1]))
    with pytest.raises(DataError, match="need at least 2"):
        TrajectorySet.from_xarray(da.isel(time=[0]))
    # float32 rounding is not a deviation
    ts = TrajectorySet.from_xarray(da.assign_coords(time=(1000.0 + 0.1 * np.arange(6)).astype(np.float32)))
    assert ts.dt == pytest.approx(0.1, rel=1e-4)


def test_non_finite_values_are_located_by_name():
    da = _field(SPACES["2d"])
    da[2, 3, 1, 4] = np.nan
    with pytest.raises(DataError, match=r"trajectory=2 \(param=1\), time=2\.75.*y=1\.0.*x=2\.0"):
        TrajectorySet.from_xarray(da)


def test_read_dataset_errors(tmp_path):
    with pytest.raises(DataError, match="no such dataset file or folder"):
        read_dataset(tmp_path / "nope.nc")
    (tmp_path / "junk.nc").write_bytes(b"this is not netCDF")
    with pytest.raises(CorruptDataError, match="cannot read .*junk.nc"):
        read_dataset(tmp_path / "junk.nc")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CorruptDataError, match="as a zarr store"):
        read_dataset(tmp_path / "empty")
    # a plain netCDF file is read, not refused as corrupt; the loader of own files names the reader
    path = tmp_path / "plain.nc"
    _field(SPACES["1d"]).to_dataset().to_netcdf(path, engine="h5netcdf")
    assert read_dataset(path).n_traj == 3
    with pytest.raises(CorruptDataError, match="read_dataset"):
        load_trajectories(path)
    with pytest.raises(DataError, match=r"no parameter 'Re'"):
        read_dataset(path, param="Re")


# ---------------------------------------------------------------------- guardrails


def test_non_finite_parameter_names_the_trajectory():
    with pytest.raises(DataError, match=r"trajectory 1 \(nan\)"):
        TrajectorySet(np.zeros((3, 5, 4)), [0.0, np.nan, 1.0], 0.1)
    with pytest.raises(DataError, match=r"trajectory 0 \(inf\), trajectory 2 \(-inf\)"):
        TrajectorySet(np.zeros((3, 5, 4)), [np.inf, 0.0, -np.inf], 0.1)
    da = _field(SPACES["1d"], params=(0.5, np.nan, 1.0))
    with pytest.raises(DataError, match=r"trajectory 1 \(nan\)"):
        TrajectorySet.from_xarray(da)


def test_transposed_bare_array_warns():
    # two probes over 40 steps, passed as (trajectory, space, time)
    probes = RNG.standard_normal((3, 2, 40))
    with pytest.warns(UserWarning, match=r"only 2 snapshot\(s\).*np\.swapaxes"):
        TrajectorySet(probes, [0.0, 1.0, 2.0], 0.1)
    # a 50-point grid with 7 snapshots, passed as (trajectory, space, time): the grid fits the time axis
    grid = np.linspace(0, 1, 50)
    with pytest.warns(UserWarning, match=r"coordinate 'x' has 50 points.*time axis"):
        TrajectorySet(RNG.standard_normal((2, 50, 7)), [0.0, 1.0], 0.1, {"x": grid})
    # the same data the right way round does not warn, nor do named dims with few snapshots
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TrajectorySet(RNG.standard_normal((2, 7, 50)), [0.0, 1.0], 0.1, {"x": grid})
        TrajectorySet(probes.transpose(0, 2, 1), [0.0, 1.0, 2.0], 0.1)
        TrajectorySet.from_xarray(_field(SPACES["2d"], n_time=2))
        ts = TrajectorySet(RNG.standard_normal((2, 7, 50)), [0.0, 1.0], 0.1, {"x": grid})
        ts.window(0, 1)  # a short window of a valid set is asked for, not a mistake


def test_transposition_rule_is_silent_on_the_study_sets():
    # Burgers: (8, 2500, 256) on a 256-point grid; cylinder: (11, 401, 36000) with (18000, 2) cell centres
    assert transposition_hint(2500, 256, {"x": np.zeros(256)}) is None
    assert transposition_hint(401, 36000, {"cell_centres": np.zeros((18000, 2))}) is None
    assert transposition_hint(400, 36000, {"cell_centres": np.zeros((18000, 2))}) is None
    # and fires on both transposed: the grid then fits the time axis only
    assert transposition_hint(256, 2500, {"x": np.zeros(256)}) is not None
    assert transposition_hint(36000, 401, {"cell_centres": np.zeros((18000, 2))}) is not None


def _wave(amplitude: np.ndarray, t: np.ndarray, f: float = 0.16, n: int = 40) -> np.ndarray:
    """A travelling wave of the given amplitude envelope on a mean flow, (time, space)."""
    x = np.linspace(0.0, 1.0, n, endpoint=False)
    ph = 2 * np.pi * (f * t[:, None] - x[None, :])
    return 0.3 + amplitude[:, None] * np.sin(ph)


def _startup_set(dt=0.5, n_time=400, t0=0.0):
    """Trajectory 0 settled throughout, 1 growing then saturating (Landau), 2 still decaying."""
    t = t0 + dt * np.arange(n_time)
    s = t - t0
    landau = 1.0 / np.sqrt(1.0 + (1.0 / 1e-3**2 - 1.0) * np.exp(-2 * 0.15 * s))
    Z = np.stack([_wave(np.ones_like(s), t), _wave(landau, t), _wave(np.exp(-0.002 * s), t)])
    return TrajectorySet(Z, [1.0, 2.0, 3.0], dt, t0=t0), landau


def test_transient_report_on_the_pod_coefficient():
    ts, landau = _startup_set(t0=100.0)
    rep = transient_report(ts)
    assert [r.status for r in rep] == ["settled", "transient", "not settled"]
    assert rep[0].settled_time == 100.0 and rep[0].settled_index == 0
    # the growth saturates to within 1% per cycle: after the envelope is past 98% of its limit
    t_set = rep[1].settled_time
    k = rep[1].settled_index
    assert ts.times[1, k] == pytest.approx(t_set, abs=ts.dt)
    assert landau[k] > 0.98 and t_set < ts.times[1, -1] - 3 / 0.16
    assert rep[2].settled_time is None and "run longer" in rep[2].detail


def test_transient_report_other_signals_agree():
    ts, _ = _startup_set()
    pod = transient_report(ts)
    for signal in (PointSensors((0, 13, 27), ts.n_space), [5], lambda z: z[:, 3], ts.snapshots[:, :, 11]):
        rep = transient_report(ts, signal=signal)
        assert [r.status for r in rep] == [r.status for r in pod]
        assert rep[1].settled_time == pytest.approx(pod[1].settled_time, abs=2 / 0.16)  # within two periods


def test_check_warns_naming_the_trajectory_and_time():
    ts, _ = _startup_set(t0=100.0)
    with pytest.warns(UserWarning) as record:
        rep = check(ts)
    messages = [str(w.message) for w in record]
    assert len(messages) == 2
    assert messages[0].startswith("trajectory 1 (param 2) is in a start-up transient until t = "
                                  f"{rep[1].settled_time:g}")
    assert messages[1].startswith("trajectory 2 (param 3) has not settled within its record (t = 100..299.5)")


def test_check_is_silent_on_settled_coarsely_sampled_and_non_oscillating_sets():
    for dt in (0.25, 0.5, 1.0):  # the cylinder's sampling (24 snapshots per period) down to 6
        t = dt * np.arange(401)
        ts = TrajectorySet(np.stack([_wave(np.ones_like(t), t + ph) for ph in (0.0, 1.3, 2.9)]), [1, 2, 3], dt)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert [r.status for r in check(ts)] == ["settled"] * 3
    steady = TrajectorySet(np.ones((2, 50, 8)) + np.linspace(0, 1, 50)[None, :, None], [0.0, 1.0], 0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [r.status for r in check(steady)] == ["undetermined"] * 2


def test_layout_fields_are_checked():
    z = np.zeros((1, 4, 6))
    with pytest.raises(DataError, match=r"space_shape \(2, 2\) has 4 points, the snapshots have 6"):
        TrajectorySet(z, [0.0], 0.1, space_dims=("y", "x"), space_shape=(2, 2))
    with pytest.raises(DataError, match=r"coordinate 'x' on \('x',\) must have shape \(3,\)"):
        TrajectorySet(z, [0.0], 0.1, {"x": np.arange(4.0)}, space_dims=("y", "x"), space_shape=(2, 3),
                      coord_dims={"x": ("x",)})
    with pytest.raises(DataError, match=r"need space_dims"):
        TrajectorySet(z, [0.0], 0.1, space_shape=(6,))
    ts = TrajectorySet(z, [0.0], 0.1, {"x": np.arange(3.0)}, space_dims=("y", "x"), space_shape=(2, 3),
                       coord_dims={"x": ("x",)})
    with pytest.raises(DataError, match="last axis has 6 entries"):
        ts.unflatten(np.zeros((4, 5)))
    assert ts.unflatten(np.zeros((4, 6)), dims=("step",)).dims == ("step", "y", "x")
