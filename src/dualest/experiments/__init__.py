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


def _entry(module: str, config: str, description: str, default_preset: str, param_label: str = "p",
           full: str | None = None, quick: str = "quick", run: str = "run") -> Entry:
    """The registry entry of the study in ``experiments.<module>`` (its config class ``config`` or its class
    methods ``full`` / ``quick``, ``run``, ``VARIANTS`` and ``ablation_data``)."""
    import importlib

    mod = importlib.import_module(f"{__name__}.{module}")
    cls = getattr(mod, config)
    return Entry(description, getattr(cls, full) if full else cls, getattr(cls, quick), getattr(mod, run), default_preset,
                 variants=getattr(mod, "VARIANTS", {}), ablation_data=getattr(mod, "ablation_data", None),
                 param_label=param_label)


REGISTRY: dict[str, Entry] = {
    "burgers": _entry("burgers", "BurgersStudy", "forced Burgers equation, p in [0, 1] (paper Sec. V-A)", "paper"),
    "burgers-dense": _entry("burgers", "BurgersStudy", "forced Burgers, test p every 0.05 (beyond the paper's "
                            "midpoints), recommended preset with the paper's beside it", "recommended",
                            full="dense", quick="dense_quick"),
    "burgers-2p": _entry("burgers2p", "Burgers2pStudy", "forced Burgers with the viscosity and the forcing "
                         "frequency as two independent unknown parameters (a vector p), trained on a 4 x 4 grid",
                         "recommended"),
    "cylinder-2p": _entry("cylinder2p", "Cylinder2pStudy", "the cylinder with Re and the rotation rate as two unknown parameters, trained on a 3 x 3 grid", "recommended", param_label="Re"),
    "burgers-drift": _entry("drift", "BurgersDriftStudy", "forced Burgers whose p jumps, ramps or oscillates while "
                            "it runs (the model of burgers-dense)", "changing"),
    "cylinder-drift": _entry("drift", "CylinderDriftStudy", "the cylinder whose Re jumps 60 -> 80 -> 60 while it "
                             "runs (OpenFOAM restarts; the model of cylinder)", "changing", param_label="Re",
                             run="run_cylinder"),
    "cylinder": _entry("cylinder", "CylinderStudy", "2D flow past a cylinder with OpenFOAM, Re in [50, 100] "
                       "(paper Sec. V-B)", "recommended", param_label="Re"),
}
