"""What every study config shares (a mixin for the frozen config dataclasses)."""

from __future__ import annotations

from dataclasses import asdict

from .. import __version__


class StudyConfig:
    """``all_params`` (training and test parameters, sorted) and ``to_dict`` (for results.json)."""

    @property
    def all_params(self) -> tuple[float, ...]:
        return tuple(sorted(self.train_params + self.test_params))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["version"] = __version__
        return d
