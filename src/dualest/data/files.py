"""Files of a :class:`~dualest.data.trajectories.TrajectorySet`: atomic, checksummed netCDF (the layout is
described in :mod:`dualest.data.trajectories`), and the atomic-write helpers every file of the package uses."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CorruptDataError, DataError
from .trajectories import _FORMAT_V1, _RESERVED, FORMAT, FORMAT_SERIES, FORMATS, TrajectorySet


def checksum(array: np.ndarray) -> str:
    """SHA-256 of the array's bytes (C order, its own dtype)."""
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _default_mode() -> int:
    return 0o666 & ~_umask()


@contextmanager
def atomic_path(path):
    """A temporary path beside ``path`` to write to: renamed onto ``path`` (with the usual permissions) when
    the block succeeds, removed when it fails, so ``path`` is either the old file or the complete new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, _default_mode())  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_dir(path, overwrite: bool = False):
    """A temporary folder beside ``path`` to write a store (e.g. zarr) into, renamed onto ``path`` when the
    block succeeds and removed when it fails: a reader finds the complete store or none (a killed write
    leaves only the hidden ``.NAME.tmp-*`` folder, never read).  An existing ``path`` is an error unless
    ``overwrite``; then it is replaced (moved aside, the new one renamed in, the old one removed)."""
    import shutil

    path = Path(path)
    if path.exists() and not overwrite:
        raise DataError(f"{path} exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp creates 0700
        if path.exists():
            old = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".old"))
            os.replace(path, old / "store")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def to_dataset(ts: TrajectorySet, dtype=np.float64):
    """The :class:`xarray.Dataset` of the file layout (see the module docstring), with its checksum."""
    import xarray as xr

    snaps = np.ascontiguousarray(ts.snapshots, dtype=dtype)
    clash = sorted(set(ts.coords) & set(_RESERVED))
    if clash:
        raise DataError(f"coordinate names {clash} are used by the file layout itself; rename them")
    if ts.space_dims:
        sdims = ts.space_dims
        data = snaps.reshape(ts.n_traj, ts.n_time, *ts.space_shape)
    else:
        sdims = ("space",)
        data = snaps
    if ts.n_params is None:
        coords: dict[str, Any] = {"param": ("trajectory", ts.params)}
    else:
        coords = {"param": (("trajectory", "parameter"), ts.params), "parameter": ("parameter", list(ts.param_names))}
    if np.all(ts.t0 == ts.t0[0]):
        coords["time"] = ("time", ts.times[0])
    else:
        coords["time"] = ("time", ts.dt * np.arange(ts.n_time), {"description": "time since t0 of the trajectory"})
        coords["t0"] = ("trajectory", ts.t0)
    for name, arr in ts.coords.items():
        arr = np.asarray(arr)
        if name in ts.coord_dims:
            dims = ts.coord_dims[name]
        elif not ts.space_dims and arr.ndim >= 1 and arr.shape[0] == ts.n_space:
            dims = ("space", *(f"{name}_dim{i}" for i in range(1, arr.ndim)))
        else:
            dims = tuple(f"{name}_dim{i}" for i in range(arr.ndim))
        coords[name] = (dims, arr)
    variables = {"snapshots": (("trajectory", "time", *sdims), data)}
    attrs = {
        "dt": float(ts.dt),
        "provenance": json.dumps(ts.provenance, sort_keys=True, default=str),
        "snapshots_sha256": checksum(snaps),
        "format": FORMAT,
    }
    if ts.param_series is not None:
        series = np.ascontiguousarray(ts.param_series, dtype=np.float64)
        variables["param_series"] = (("trajectory", "time"), series,
                                     {"description": "true parameter at every snapshot"})
        attrs["param_series_sha256"] = checksum(series)
        attrs["format"] = FORMAT_SERIES
    ds = xr.Dataset(variables, coords=coords, attrs=attrs)
    return ds, snaps


def save_trajectories(ts: TrajectorySet, path: str | os.PathLike, dtype=np.float64) -> Path:
    """Save atomically to a netCDF-4 file (compressed, chunked per trajectory)."""
    path = Path(path)
    ds, snaps = to_dataset(ts, dtype)
    encoding = {
        "snapshots": {
            "zlib": True,
            "complevel": 4,
            "chunksizes": (1, min(snaps.shape[1], 1024), *ds["snapshots"].shape[2:]),
        }
    }
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
    return path


def load_trajectories(path: str | os.PathLike) -> TrajectorySet:
    """Load a file written by :func:`save_trajectories`, verifying its checksum.

    Only files of the package's own layout (any of its versions) are accepted; a
    dataset of one's own is read with :func:`~dualest.data.read_dataset`.
    """
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise DataError(f"no such dataset file: {path}")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
    except Exception as exc:  # unreadable, truncated, not netCDF, ...
        raise CorruptDataError(f"cannot read dataset {path}: {exc}") from exc
    if ds.attrs.get("format") not in FORMATS:
        raise CorruptDataError(
            f"{path} is not a dualest trajectory file (format={ds.attrs.get('format')!r}); "
            f"to read a dataset of your own use dualest.data.read_dataset"
        )
    return from_own_dataset(ds, path)


def from_own_dataset(ds, path) -> TrajectorySet:
    """The set held by a loaded Dataset of the package's layout; checks its checksum."""
    attrs = dict(ds.attrs)
    try:
        snaps = np.asarray(ds["snapshots"].values)
        if attrs["format"] == _FORMAT_V1:
            params = ds["params"].values
            coords = {n[len("coord_"):]: ds[n].values for n in ds.data_vars if n.startswith("coord_")}
            t0, sdims, coord_dims, names = 0.0, (), {}, ()
        else:
            names = ()
            if ds["param"].ndim == 2:
                params = ds["param"].transpose("trajectory", "parameter").values
                names = tuple(str(v) for v in ds["parameter"].values)
            else:
                params = ds["param"].values
            t0 = ds["t0"].values if "t0" in ds.coords else float(ds["time"].values[0])
            sdims = tuple(str(d) for d in ds["snapshots"].dims[2:])
            if sdims == ("space",):
                sdims = ()
            coords, coord_dims = {}, {}
            for name, c in ds.coords.items():
                if name in ("param", "time", "t0", "parameter"):
                    continue
                coords[str(name)] = c.values
                if sdims and c.dims and set(c.dims) <= set(sdims):
                    coord_dims[str(name)] = tuple(str(d) for d in c.dims)
        series = None
        if attrs["format"] == FORMAT_SERIES:
            series = np.asarray(ds["param_series"].transpose("trajectory", "time").values)
        dt = float(attrs["dt"])
        provenance = json.loads(attrs.get("provenance", "{}"))
    except (KeyError, ValueError, IndexError) as exc:
        raise CorruptDataError(f"{path} does not have the {attrs.get('format')} layout: {exc!r}") from exc
    if checksum(snaps) != attrs.get("snapshots_sha256"):
        raise CorruptDataError(f"checksum mismatch in {path}: the file is corrupt")
    if series is not None and checksum(series) != attrs.get("param_series_sha256"):
        raise CorruptDataError(f"checksum mismatch of param_series in {path}: the file is corrupt")
    flat = snaps.reshape(snaps.shape[0], snaps.shape[1], -1)
    layout = {"space_dims": sdims, "space_shape": snaps.shape[2:] if sdims else (), "coord_dims": coord_dims}
    return TrajectorySet(flat, params, dt, coords, provenance, t0=t0, param_series=series, param_names=names, **layout)
