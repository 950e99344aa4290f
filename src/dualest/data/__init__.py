"""Data containers: trajectory sets and their atomic, checksummed files (:mod:`.trajectories`),
a user's own data read into them (:mod:`.xarray_io`: netCDF / zarr with named dims;
:mod:`.openfoam`: OpenFOAM case folders), checks of a training set (:mod:`.checks`: start-up
transients), reference windows (:mod:`.windows`)."""

from .checks import Settling, check, transient_report
from .openfoam import read_openfoam_cases
from .files import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    checksum,
    load_trajectories,
    save_trajectories,
)
from .trajectories import TrajectorySet, transposition_hint
from .windows import References
from .xarray_io import read_dataset

__all__ = ["References", "Settling", "TrajectorySet", "atomic_write_bytes", "atomic_write_text", "check", "checksum",
           "load_trajectories", "read_dataset", "read_openfoam_cases", "save_trajectories", "transient_report",
           "transposition_hint"]
