"""Reading a user's own dataset (netCDF file or zarr store with named dims) into a :class:`TrajectorySet`.

:func:`read_dataset` opens the file with xarray and hands it to
:meth:`TrajectorySet.from_xarray`; a file of the package's own layout
(``format`` attribute ``dualest.TrajectorySet/...``) is read by the
checksummed loader instead.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import CorruptDataError, DataError, MissingDependencyError
from .files import from_own_dataset, load_trajectories
from .trajectories import FORMATS, TrajectorySet

__all__ = ["read_dataset"]


def read_dataset(
    path: str | os.PathLike,
    var: str | None = None,
    param: str = "param",
    time: str = "time",
    trajectory: str = "trajectory",
) -> TrajectorySet:
    """A :class:`TrajectorySet` from a netCDF file or a zarr store (a folder) with named dims.

    A file is opened with the ``h5netcdf`` engine (netCDF-4/HDF5; a classic
    netCDF-3 file with ``scipy``), a folder as a zarr store (needs the
    ``zarr`` package).  The data variable, the parameter and the time
    coordinate are found as in :meth:`TrajectorySet.from_xarray` (same
    arguments).  A file of the package's own layout is loaded and its
    checksum verified (:func:`~dualest.data.load_trajectories`).  The file
    name is recorded in ``provenance["source"]``.

    Raises :class:`DataError` for a missing path or a dataset without what is
    needed, :class:`CorruptDataError` for a file that cannot be read,
    :class:`MissingDependencyError` for a zarr store without ``zarr``.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"no such dataset file or folder: {path}")
    if path.is_dir():
        try:
            import zarr  # noqa: F401
        except ImportError as exc:
            raise MissingDependencyError(
                f"{path} is a folder, read as a zarr store: install zarr (`pip install zarr`)"
            ) from exc
        ds = _open_zarr(path)
        with ds:
            if ds.attrs.get("format") in FORMATS:
                ds.load()
                return from_own_dataset(ds, path)
            return TrajectorySet.from_xarray(ds, var, param=param, time=time, trajectory=trajectory,
                                             provenance={"source": str(path)})
    ds = _open_netcdf(path)
    with ds:
        if ds.attrs.get("format") in FORMATS:
            ds.close()
            return load_trajectories(path)
        return TrajectorySet.from_xarray(ds, var, param=param, time=time, trajectory=trajectory,
                                         provenance={"source": str(path)})


def _open_zarr(path: Path):
    """Open with consolidated metadata when the store has it, else without (no fallback warning)."""
    import xarray as xr

    try:
        return xr.open_zarr(path, consolidated=True)
    except Exception:
        pass
    try:
        return xr.open_zarr(path, consolidated=False)
    except Exception as exc:
        raise CorruptDataError(f"cannot read the folder {path} as a zarr store: {exc}") from exc


def _open_netcdf(path: Path):
    import xarray as xr

    with open(path, "rb") as fh:
        magic = fh.read(4)
    engine = "scipy" if magic[:3] == b"CDF" else "h5netcdf"  # netCDF-3 classic / 64-bit offset
    try:
        return xr.open_dataset(path, engine=engine)
    except Exception as exc:
        kind = "netCDF-3" if engine == "scipy" else "netCDF-4/HDF5"
        raise CorruptDataError(f"cannot read {path} as a {kind} file: {exc}") from exc
