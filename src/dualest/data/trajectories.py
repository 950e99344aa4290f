"""Trajectory containers and their on-disk format.

Shape convention: ``snapshots`` is ``(trajectory, time, space)``; one trajectory
is ``(time, space)``.  ``params[i]`` is the physical parameter of trajectory
``i`` and ``dt`` the time between consecutive snapshots.  Anything describing
the space axis (a 1-D grid, cell centres of a mesh, ...) goes in ``coords``,
a mapping of names to arrays, stored as-is.

On disk a :class:`TrajectorySet` is one netCDF-4 file (through xarray and
h5netcdf) holding the snapshots, the parameters, the coordinates and, as
attributes, ``dt``, the provenance (the JSON of the config that produced it)
and a SHA-256 checksum of the snapshot bytes.  Files are written atomically
(temporary file in the same folder, then ``os.replace``) and the checksum is
verified when they are read, so a half-written or corrupted file is never
loaded silently: :func:`load_trajectories` raises :class:`CorruptDataError`.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import CorruptDataError, DataError


@dataclass(frozen=True)
class TrajectorySet:
    """A set of trajectories of one system, labelled by a scalar parameter.

    Attributes:
        snapshots: ``(trajectory, time, space)`` array.
        params: ``(trajectory,)`` physical parameter of each trajectory.
        dt: time between consecutive snapshots.
        coords: arrays describing the space axis (e.g. ``{"x": grid}``).
        provenance: JSON-serialisable description of what produced the data.
    """

    snapshots: np.ndarray
    params: np.ndarray
    dt: float
    coords: Mapping[str, np.ndarray] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        snaps = np.asarray(self.snapshots)
        params = np.asarray(self.params, dtype=float)
        if snaps.ndim != 3:
            raise DataError(
                f"snapshots must have shape (trajectory, time, space), got shape {snaps.shape}"
            )
        if params.shape != (snaps.shape[0],):
            raise DataError(
                f"params must have shape ({snaps.shape[0]},) to match snapshots, got {params.shape}"
            )
        if not np.isfinite(snaps).all():
            bad = np.argwhere(~np.isfinite(snaps))[0]
            raise DataError(f"snapshots contain non-finite values (first at index {tuple(bad)})")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise DataError(f"dt must be a positive finite number, got {self.dt}")
        object.__setattr__(self, "snapshots", snaps)
        object.__setattr__(self, "params", params)

    @property
    def n_traj(self) -> int:
        return self.snapshots.shape[0]

    @property
    def n_time(self) -> int:
        return self.snapshots.shape[1]

    @property
    def n_space(self) -> int:
        return self.snapshots.shape[2]

    def select(self, index) -> "TrajectorySet":
        """Sub-set of trajectories (``index`` as for a NumPy array), same metadata."""
        idx = np.atleast_1d(np.arange(self.n_traj)[index])
        return TrajectorySet(self.snapshots[idx], self.params[idx], self.dt, self.coords, self.provenance)

    def window(self, start: int, length: int) -> "TrajectorySet":
        """The snapshots ``start .. start+length-1`` of every trajectory."""
        if start < 0 or length < 1 or start + length > self.n_time:
            raise DataError(
                f"window [{start}, {start + length}) is outside the {self.n_time} snapshots"
            )
        return TrajectorySet(
            self.snapshots[:, start : start + length], self.params, self.dt, self.coords, self.provenance
        )


def checksum(array: np.ndarray) -> str:
    """SHA-256 of the array's bytes (C order, its own dtype)."""
    return hashlib.sha256(np.ascontiguousarray(array).tobytes()).hexdigest()


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _default_mode())  # mkstemp creates 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def save_trajectories(ts: TrajectorySet, path: str | os.PathLike, dtype=np.float64) -> Path:
    """Save atomically to a netCDF-4 file (compressed, chunked per trajectory)."""
    import xarray as xr

    path = Path(path)
    snaps = np.ascontiguousarray(ts.snapshots, dtype=dtype)
    data_vars = {
        "snapshots": (("trajectory", "time", "space"), snaps),
        "params": (("trajectory",), ts.params),
    }
    for name, arr in ts.coords.items():
        arr = np.asarray(arr)
        dims = tuple(f"{name}_dim{i}" for i in range(arr.ndim))
        data_vars[f"coord_{name}"] = (dims, arr)
    ds = xr.Dataset(
        data_vars,
        attrs={
            "dt": float(ts.dt),
            "provenance": json.dumps(ts.provenance, sort_keys=True, default=str),
            "snapshots_sha256": checksum(snaps),
            "format": "dualest.TrajectorySet/1",
        },
    )
    encoding = {
        "snapshots": {
            "zlib": True,
            "complevel": 4,
            "chunksizes": (1, min(snaps.shape[1], 1024), snaps.shape[2]),
        }
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_trajectories(path: str | os.PathLike) -> TrajectorySet:
    """Load a file written by :func:`save_trajectories`, verifying its checksum."""
    import xarray as xr

    path = Path(path)
    if not path.exists():
        raise DataError(f"no such dataset file: {path}")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
            snaps = ds["snapshots"].values
            params = ds["params"].values
            coords = {
                name[len("coord_") :]: ds[name].values for name in ds.data_vars if name.startswith("coord_")
            }
            attrs = dict(ds.attrs)
    except Exception as exc:  # unreadable, truncated, not netCDF, ...
        raise CorruptDataError(f"cannot read dataset {path}: {exc}") from exc
    if attrs.get("format") != "dualest.TrajectorySet/1":
        raise CorruptDataError(f"{path} is not a dualest trajectory file (format={attrs.get('format')!r})")
    if checksum(snaps) != attrs.get("snapshots_sha256"):
        raise CorruptDataError(f"checksum mismatch in {path}: the file is corrupt")
    return TrajectorySet(
        snapshots=snaps,
        params=params,
        dt=float(attrs["dt"]),
        coords=coords,
        provenance=json.loads(attrs.get("provenance", "{}")),
    )
