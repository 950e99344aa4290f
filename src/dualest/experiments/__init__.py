"""The experiment registry: each paper study as a named config with its runner.

``REGISTRY[name]`` has ``full()`` and ``quick()`` configs, ``run(config, out, ...)``
and a one-line ``description``.  The CLI dispatches over it and the tests run
every entry at its quick size.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Entry:
    description: str
    full: Callable[[], Any]
    quick: Callable[[], Any]
    run: Callable[..., dict]
    default_preset: str


def _burgers() -> Entry:
    from . import burgers

    return Entry(
        "forced Burgers equation, p in [0, 1] (paper Sec. V-A)",
        burgers.BurgersStudy,
        burgers.BurgersStudy.quick,
        burgers.run,
        "paper",
    )


def _cylinder() -> Entry:
    from . import cylinder

    return Entry(
        "2D flow past a cylinder with OpenFOAM, Re in [50, 100] (paper Sec. V-B)",
        cylinder.CylinderStudy,
        cylinder.CylinderStudy.quick,
        cylinder.run,
        "recommended",
    )


REGISTRY: dict[str, Entry] = {"burgers": _burgers(), "cylinder": _cylinder()}
