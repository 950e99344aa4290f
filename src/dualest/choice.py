"""Settings chosen from the training data instead of given.

A field that may be either a value or "choose it" takes a value or a :class:`LeaveOneOut`:
an explicit object, never a sentinel string inside a typed field.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .errors import ConfigError

CRITERIA = ("one-step", "filter", "reconstruction")


@dataclass(frozen=True)
class LeaveOneOut:
    """Choose a setting from ``grid`` by leave-one-parameter-out on the training trajectories.

    For each interior training parameter, the model fitted without its trajectory is scored on
    it, and the candidate with the lowest mean score wins.  ``criterion`` says what is scored:
    ``"one-step"`` the relative one-step prediction error of the reduced model, ``"filter"`` the
    second-half relative MSE of the known-p Kalman filter on that trajectory's simulated sensor
    readings (what the estimators do), ``"reconstruction"`` the expected reconstruction error of a
    lift.  An empty ``grid`` means the default grid of the setting it is given for.
    """

    grid: tuple = ()
    criterion: Literal["one-step", "filter", "reconstruction"] = "one-step"

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ConfigError(f"LeaveOneOut criterion must be one of {CRITERIA}, got {self.criterion!r}")
        object.__setattr__(self, "grid", tuple(self.grid))

    def candidates(self, default) -> tuple:
        return self.grid or tuple(default)


def is_choice(v) -> bool:
    return isinstance(v, LeaveOneOut)
