"""What every study config shares (a mixin for the frozen config dataclasses)."""

from __future__ import annotations

import math
from dataclasses import asdict

from .. import __version__
from ..errors import ConfigError
from ..rom import check_coordinate


def check_param_power(power, train_params) -> None:
    """``param_power`` is "loo" or a finite number; a != 1 needs positive training parameters."""
    if power == "loo":
        return
    if isinstance(power, bool) or not isinstance(power, (int, float)) or not math.isfinite(power):
        raise ConfigError(f"param_power must be 'loo' or a finite number, got {power!r}")
    check_coordinate(power, train_params)


class StudyConfig:
    """``all_params`` (training and test parameters, sorted) and ``to_dict`` (for results.json)."""

    @property
    def all_params(self) -> tuple[float, ...]:
        return tuple(sorted(self.train_params + self.test_params))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["version"] = __version__
        return d
