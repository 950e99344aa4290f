"""The experiment registry: each paper study as a named config with its runner.

``REGISTRY[name]`` has ``full()`` and ``quick()`` configs, ``run(config, out, ...)``
and a one-line ``description``; for ablations, its named ``variants`` of the config,
``ablation_data(config, cache_dir, log)`` (the data loaded once, see
:class:`~dualest.experiments.variants.AblationData`) and the parameter's ``param_label``.
The CLI dispatches over it and the tests run every entry at its quick size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

from .variants import AblationData, Variant


@dataclass(frozen=True)
class Entry:
    description: str
    full: Callable[[], Any]
    quick: Callable[[], Any]
    run: Callable[..., dict]
    default_preset: str
    variants: Mapping[str, Variant] = field(default_factory=dict)
    ablation_data: Callable[..., AblationData] | None = None
    param_label: str = "p"


def _burgers() -> Entry:
    from . import burgers

    return Entry(
        "forced Burgers equation, p in [0, 1] (paper Sec. V-A)",
        burgers.BurgersStudy,
        burgers.BurgersStudy.quick,
        burgers.run,
        "paper",
        variants=burgers.VARIANTS,
        ablation_data=burgers.ablation_data,
    )


def _cylinder() -> Entry:
    from . import cylinder

    return Entry(
        "2D flow past a cylinder with OpenFOAM, Re in [50, 100] (paper Sec. V-B)",
        cylinder.CylinderStudy,
        cylinder.CylinderStudy.quick,
        cylinder.run,
        "recommended",
        variants=cylinder.VARIANTS,
        ablation_data=cylinder.ablation_data,
        param_label="Re",
    )


REGISTRY: dict[str, Entry] = {"burgers": _burgers(), "cylinder": _cylinder()}
