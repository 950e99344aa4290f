"""Writes that fail midway leave the target as it was (``data.save_trajectories``, ``data.atomic_write_bytes``).

The failure is made deterministic by monkeypatching the writer: ``xarray.Dataset.to_netcdf``
writes part of a file to the path it is given and raises; ``os.fsync`` or ``os.replace`` raise
after the bytes were written.  In every case: no file at the target if there was none, the old
file intact (and loadable) if there was one, and no temporary file left in the folder.
"""

import os

import numpy as np
import pytest
import xarray as xr

from dualest.data import files as data
from dualest.data import TrajectorySet, atomic_write_bytes, atomic_write_text, load_trajectories, save_trajectories


def _ts(seed):
    rng = np.random.default_rng(seed)
    return TrajectorySet(rng.standard_normal((2, 5, 7)), np.array([0.1, 0.4]), dt=0.05, coords={"x": np.arange(7.0)},
                         provenance={"seed": seed})


def _partial_to_netcdf(self, path=None, *args, **kwargs):
    with open(path, "wb") as fh:
        fh.write(b"\x89HDF\r\n\x1a\n partial")  # the start of a netCDF-4 (HDF5) file, then nothing
    raise OSError("disk full (simulated)")


def _boom(*args, **kwargs):
    raise OSError("simulated failure")


def _listing(folder):
    return sorted(os.listdir(folder))


@pytest.mark.parametrize("failure", ["to_netcdf", "replace"])
def test_a_failed_save_leaves_no_file_when_there_was_none(tmp_path, monkeypatch, failure):
    target = tmp_path / "cache" / "traj.nc"
    if failure == "to_netcdf":
        monkeypatch.setattr(xr.Dataset, "to_netcdf", _partial_to_netcdf)
    else:
        monkeypatch.setattr(os, "replace", _boom)
    with pytest.raises(OSError, match="simulated"):
        save_trajectories(_ts(0), target)
    assert not target.exists()
    assert _listing(target.parent) == []  # no temporary file behind


@pytest.mark.parametrize("failure", ["to_netcdf", "replace", "interrupt"])
def test_a_failed_save_leaves_the_old_file_intact(tmp_path, monkeypatch, failure):
    target = tmp_path / "traj.nc"
    old = _ts(1)
    save_trajectories(old, target)
    before = target.read_bytes()
    if failure == "to_netcdf":
        monkeypatch.setattr(xr.Dataset, "to_netcdf", _partial_to_netcdf)
    elif failure == "replace":
        monkeypatch.setattr(os, "replace", _boom)
    else:  # Ctrl-C while writing: a BaseException, not an Exception
        def interrupted(self, path=None, *args, **kwargs):
            with open(path, "wb") as fh:
                fh.write(b"partial")
            raise KeyboardInterrupt
        monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises((OSError, KeyboardInterrupt)):
        save_trajectories(_ts(2), target)
    monkeypatch.undo()
    assert target.read_bytes() == before
    back = load_trajectories(target)
    np.testing.assert_array_equal(back.snapshots, old.snapshots)
    assert back.provenance == {"seed": 1}
    assert _listing(tmp_path) == ["traj.nc"]


def test_a_successful_save_replaces_the_file_with_the_usual_permissions(tmp_path):
    target = tmp_path / "traj.nc"
    save_trajectories(_ts(1), target)
    save_trajectories(_ts(2), target)
    np.testing.assert_array_equal(load_trajectories(target).snapshots, _ts(2).snapshots)
    assert _listing(tmp_path) == ["traj.nc"]
    assert target.stat().st_mode & 0o777 == data._default_mode()


@pytest.mark.parametrize("failure", ["fsync", "replace", "interrupt"])
@pytest.mark.parametrize("existing", [False, True])
def test_atomic_write_bytes_failing_midway(tmp_path, monkeypatch, failure, existing):
    target = tmp_path / "sub" / "results.json"
    if existing:
        atomic_write_text(target, '{"old": true}')
        assert target.read_text() == '{"old": true}'
    if failure == "fsync":
        monkeypatch.setattr(os, "fsync", _boom)  # after the bytes were written and flushed
    elif failure == "replace":
        monkeypatch.setattr(os, "replace", _boom)
    else:
        def interrupted(fd):
            raise KeyboardInterrupt
        monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises((OSError, KeyboardInterrupt)):
        atomic_write_bytes(target, b'{"new": true, "padding": "' + b"x" * 10000 + b'"}')
    monkeypatch.undo()
    if existing:
        assert target.read_text() == '{"old": true}'
        assert _listing(target.parent) == ["results.json"]
    else:
        assert not target.exists()
        assert _listing(target.parent) == []


def test_atomic_write_bytes_writes_and_replaces(tmp_path):
    target = tmp_path / "a.bin"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert _listing(tmp_path) == ["a.bin"]
    assert target.stat().st_mode & 0o777 == data._default_mode()
