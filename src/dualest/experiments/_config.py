"""What every study config shares (a mixin for the frozen config dataclasses)."""

from __future__ import annotations

from dataclasses import asdict, fields

from .._version import __version__
from ..errors import ConfigError
from ..tuning import Recipe


def check_recipe(recipe, train_params) -> None:
    """``recipe`` is a :class:`dualest.tuning.Recipe` whose coordinate is defined on ``train_params``."""
    if not isinstance(recipe, Recipe):
        raise ConfigError(f"recipe must be a dualest.tuning.Recipe, got {recipe!r}")
    recipe.rom.check_params(train_params)


class StudyConfig:
    """``all_params`` (training and test parameters, sorted) and ``to_dict`` (for results.json)."""

    @property
    def all_params(self) -> tuple[float, ...]:
        return tuple(sorted(self.train_params + self.test_params))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d = {k: (v.to_dict() if isinstance(v, Recipe) else asdict(v) if hasattr(v, "__dataclass_fields__") else v)
             for k, v in d.items()}
        d["version"] = __version__
        return d
