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


class OpenFOAMNotFoundError(MissingDependencyError):
    """OpenFOAM's executables are not installed / not on ``PATH`` (also a ``RuntimeError``)."""


class OpenFOAMError(DualestError, RuntimeError):
    """An OpenFOAM utility or solver failed; the message ends with its log tail."""


class NotSettledError(DualestError, ValueError):
    """The cycle envelope of a signal has not settled within the record.

    ``estimated_time`` extrapolates when it will (``None`` if unknown).
    """

    def __init__(self, message: str, estimated_time: float | None = None) -> None:
        super().__init__(message)
        self.estimated_time = estimated_time


class RunTooShortError(DualestError, ValueError):
    """The run ended before the transient settled or before enough snapshots followed it.

    ``needed_end_time`` is the end time that should suffice.
    """

    def __init__(self, message: str, needed_end_time: float) -> None:
        super().__init__(message)
        self.needed_end_time = needed_end_time


class DualestWarning(UserWarning):
    """Base class of the warnings dualest issues about results that may mislead."""


class IdentifiabilityWarning(DualestWarning):
    """The sensors cannot tell the parameter apart over part of the training range."""


class SelectionWarning(DualestWarning):
    """A setting chosen on the training data landed on the edge of its grid or is weakly determined."""
