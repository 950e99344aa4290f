"""Exception types of the public API.

Every error that bad input can cause is one of these (all subclass
:class:`DualestError`, and the input ones also :class:`ValueError`), so a
caller can catch them and the CLI can print them as one line.
"""


class DualestError(Exception):
    """Base class of every error raised on purpose by dualest."""


class ConfigError(DualestError, ValueError):
    """A configuration field or argument has an invalid value."""


class DataError(DualestError, ValueError):
    """Input data (snapshots, measurements, parameters) is malformed."""


class CorruptDataError(DataError):
    """A file on disk failed to read or failed its checksum."""


class OutputExistsError(DualestError, FileExistsError):
    """An output folder already holds results and would be overwritten."""


class MissingDependencyError(DualestError, RuntimeError):
    """An external program (e.g. OpenFOAM) the command needs is not installed."""
