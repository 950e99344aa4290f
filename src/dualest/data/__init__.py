"""Data containers: trajectory sets and their atomic, checksummed files (:mod:`.trajectories`),
reference windows (:mod:`.windows`)."""

from .trajectories import (
    TrajectorySet,
    atomic_write_bytes,
    atomic_write_text,
    checksum,
    load_trajectories,
    save_trajectories,
)
from .windows import References

__all__ = ["References", "TrajectorySet", "atomic_write_bytes", "atomic_write_text", "checksum", "load_trajectories",
           "save_trajectories"]
