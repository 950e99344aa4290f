"""Named variants of a study config, for ablations: one choice changed, the rest the study's own.

A :class:`Variant` is a name, a one-line description of what differs from the study's own config,
and ``apply(config) -> config``, a :func:`dataclasses.replace` of the config and of its
:class:`~dualest.tuning.Recipe`'s typed parts (:func:`set_rom`, :func:`set_tuning`).  Each
experiment module holds its ``VARIANTS``; :func:`dualest.experiments.ablations.run_ablation` runs
them, and :func:`config_diff` says field by field what a variant changed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any, Callable, Mapping, Sequence

from ..errors import ConfigError

BASELINE = "study"
"""The name of the study's own config in an ablation (no variant may take it)."""

_NAME = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*$")


@dataclass(frozen=True)
class Variant:
    """A named change of a study config: ``apply(config)`` returns the changed config."""

    name: str
    description: str
    apply: Callable[[Any], Any]

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name) or self.name == BASELINE:
            raise ConfigError(f"variant name must be lower-case words joined by '-' (not {BASELINE!r}), "
                              f"got {self.name!r}")
        if not isinstance(self.description, str) or not self.description.strip() or "\n" in self.description:
            raise ConfigError(f"variant {self.name!r} needs a one-line description")
        if not callable(self.apply):
            raise ConfigError(f"variant {self.name!r}: apply must be a function of the config")


@dataclass(frozen=True)
class AblationData:
    """A study's data, loaded once for an ablation.

    ``inputs(config)``: the training set, reference runs and sensors (a
    :class:`~dualest.sensors.PointSensors` or a function of the fitted models) of ``config``, which
    must describe the same data; ``sensor_text(indices)``: how the sensors a run used read in the
    table (``None``: not shown).
    """

    inputs: Callable[[Any], tuple]
    sensor_text: Callable[[Sequence[int]], str] | None = None


def variant_dict(*variants: Variant) -> dict[str, Variant]:
    """``{name: variant}`` in the given order; a repeated name is an error."""
    out: dict[str, Variant] = {}
    for v in variants:
        if v.name in out:
            raise ConfigError(f"two variants are named {v.name!r}")
        out[v.name] = v
    return out


def select(variants: Mapping[str, Variant], names: Sequence[str] | None) -> list[Variant]:
    """The variants named in ``names`` (all, in their order, for ``None``); an unknown name is a ConfigError."""
    if names is None:
        return list(variants.values())
    unknown = [n for n in names if n not in variants]
    if unknown:
        raise ConfigError(f"unknown variant{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
                          f"choose from {', '.join(variants) or '(none)'}")
    if len(set(names)) != len(names):
        raise ConfigError(f"a variant is named twice in {list(names)}")
    return [variants[n] for n in names]


def compose(*applies: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """``apply`` functions applied left to right."""

    def apply(config):
        for f in applies:
            config = f(config)
        return config

    return apply


def set_recipe(config, recipe):
    """``config`` with ``recipe`` (e.g. a preset)."""
    return replace(config, recipe=recipe)


def set_rom(config, **changes):
    """``config`` with its recipe's :class:`~dualest.tuning.RomChoice` fields replaced."""
    recipe = config.recipe
    return replace(config, recipe=replace(recipe, rom=replace(recipe.rom, **changes)))


def set_tuning(config, part: str, value=None, **changes):
    """``config`` with its tuning's ``part`` (``"process_noise"``, ``"mkf"``, ...) replaced by ``value``,
    or with that part's fields replaced by ``changes``."""
    tuning = config.recipe.tuning
    new = value if value is not None else replace(getattr(tuning, part), **changes)
    return replace(config, recipe=replace(config.recipe, tuning=replace(tuning, **{part: new})))


class _Absent:
    def __repr__(self):
        return "(absent)"


ABSENT = _Absent()
"""A field's value in :func:`config_diff` on the side whose part has no such field (its class changed)."""


def _is_part(v) -> bool:
    return is_dataclass(v) and not isinstance(v, type)


def _diff(a, b, path: str, out: dict) -> None:
    if _is_part(a) and _is_part(b):
        if type(a) is not type(b):
            out[f"{path}.type"] = (type(a).__name__, type(b).__name__)
        names = [f.name for f in fields(b)] + [f.name for f in fields(a) if f.name not in {g.name for g in fields(b)}]
        for n in names:
            _diff(getattr(a, n, ABSENT), getattr(b, n, ABSENT), f"{path}.{n}" if path else n, out)
    elif a is not b and a != b:
        out[path] = (a, b)


def config_diff(before, after) -> dict[str, tuple[Any, Any]]:
    """The fields whose values differ between two configs, ``{path: (before, after)}``: dotted paths into
    nested dataclasses, in the changed config's field order; where a part's class changed,
    ``<part>.type`` and its fields (:data:`ABSENT` for a field one class lacks); a part replaced by a
    plain value (``None``) or the reverse is one entry."""
    out: dict[str, tuple[Any, Any]] = {}
    _diff(before, after, "", out)
    return out


def diff_text(diff: Mapping[str, tuple[Any, Any]]) -> str:
    """``path = new value`` for each changed field (fields a changed part no longer has left out)."""
    return "; ".join(f"`{k}` = {v!r}" for k, (_, v) in diff.items() if v is not ABSENT)
