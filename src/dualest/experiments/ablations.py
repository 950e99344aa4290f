"""Ablations: a study's own config and its named variants, run on the same data, in one table.

:func:`run_ablation` loads a registry entry's data once (its ``ablation_data``), runs the study's
own config and each variant (:mod:`dualest.experiments.variants`) through
:func:`dualest.study.estimate_study` on the same data, reference runs, sensor noise and seed (a
config whose sensors are designed from the fitted model gets its own design, as the study does),
and writes one markdown table (:func:`ablation_markdown`): per variant and estimator, per test
parameter, the second-half relative MSE, the ratio rROM-KF / estimator, the largest final
parameter error and the time to stay within the tolerance, and with several noise draws the
pooled ratio and the largest final parameter error over them.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Callable, Sequence

from .._version import __version__
from ..data import atomic_write_text
from ..errors import ConfigError, OutputExistsError
from ..estimators.engine import check_engine
from ..estimators.spec import ADAPTIVE_IDS, LABELS
from ..study import estimate_study
from . import REGISTRY, Entry
from .variants import BASELINE, config_diff, diff_text, select

BASELINE_DESCRIPTION = "the study's own config"


def resolve(study: str | Entry) -> tuple[str, Entry]:
    """``(name, entry)`` of a registry name or entry; an unknown name is a ConfigError."""
    if isinstance(study, Entry):
        name = next((k for k, e in REGISTRY.items() if e is study), None)
        return (name or study.full().name), study
    with_variants = sorted(k for k, e in REGISTRY.items() if e.variants)
    if study not in REGISTRY:
        raise ConfigError(f"unknown study {study!r}; choose from {', '.join(with_variants)}")
    if not REGISTRY[study].variants:
        raise ConfigError(f"study {study!r} has no ablation variants; choose from {', '.join(with_variants)}")
    return study, REGISTRY[study]


def command_line(name: str, quick: bool, variants: Sequence[str] | None, engine: str) -> str:
    """The ``dualest ablate`` command that produces this ablation (``--out``/``--cache-dir`` left out)."""
    return ("dualest ablate " + name + (" --quick" if quick else "")
            + (f" --variants {','.join(variants)}" if variants is not None else "")
            + (f" --engine {engine}" if engine != "numba" else ""))


def run_ablation(
    study: str | Entry,
    quick: bool = False,
    cache_dir: str | Path | None = None,
    out_file: str | Path | None = None,
    engine: str = "numba",
    *,
    variants: Sequence[str] | None = None,
    overwrite: bool = False,
    log: Callable[[str], None] = print,
) -> dict:
    """Run the study's own config (full or ``quick`` size) and its ``variants`` (names; default: all)
    on the same data and write the table to ``out_file`` (atomically; an existing file only with
    ``overwrite``).  ``cache_dir`` is the study's data cache (the cylinder's OpenFOAM cases).

    Returns ``{"study", "config", "engine", "command", "runs": [{"variant", "description", "changes",
    "rows", "noise_draws", "sensors", "seconds"}], "markdown"}``; ``rows`` are
    :func:`dualest.study.estimate_study`'s.  Bad input (an unknown study or variant, a variant that
    needs other data) raises :class:`~dualest.errors.ConfigError` before anything is run.
    """
    name, entry = resolve(study)
    check_engine(engine)
    if entry.ablation_data is None:
        raise ConfigError(f"study {name!r} has no ablation data loader")
    chosen = select(entry.variants, None if variants is None else list(variants))
    if out_file is not None and Path(out_file).exists() and not overwrite:
        raise OutputExistsError(f"{out_file} already exists; pass --overwrite to replace it or choose another --out")
    base = entry.quick() if quick else entry.full()
    configs = [(BASELINE, f"{BASELINE_DESCRIPTION} (recipe: the {entry.default_preset!r} preset)", base)]
    for v in chosen:
        config = v.apply(base)
        if type(config) is not type(base):
            raise ConfigError(f"variant {v.name!r} returned a {type(config).__name__}, not a {type(base).__name__}")
        configs.append((v.name, v.description, config))
    t_start = time.perf_counter()
    data = entry.ablation_data(base, cache_dir, log=log)
    runs = []
    for vname, description, config in configs:
        log(f"== {vname}: {description}")
        t0 = time.perf_counter()
        train, refs, sensors = data.inputs(config)
        res = estimate_study(config, train, refs, sensors, engine=engine, log=log).results
        runs.append({
            "variant": vname,
            "description": description,
            "changes": config_diff(base, config),
            "rows": res["rows"],
            "noise_draws": res.get("noise_draws"),
            "sensors": res["sensors"],
            "seconds": time.perf_counter() - t0,
        })
    command = command_line(name, quick, variants, engine)
    text = ablation_markdown(base, runs, label=entry.param_label, command=command, engine=engine,
                             total_s=time.perf_counter() - t_start, sensor_text=data.sensor_text)
    if out_file is not None:
        atomic_write_text(Path(out_file), text)
        log(f"ablation written to {out_file}")
    return {"study": name, "config": base.name, "engine": engine, "command": command, "runs": runs, "markdown": text}


def _num(v: float, fmt: str) -> str:
    return format(v, fmt) if math.isfinite(v) else ("never" if v == math.inf else "nan")


def ablation_markdown(base, runs: Sequence[dict], *, label: str, command: str, engine: str, total_s: float,
                      sensor_text: Callable[[Sequence[int]], str] | None = None) -> str:
    """The ablation table of ``runs`` (:func:`run_ablation`'s) on the study config ``base``."""
    tp = [float(p) for p in base.test_params]
    draws = next((r["noise_draws"]["n_draws"] for r in runs if r["noise_draws"]), 0)
    lines = [
        f"# Ablation of the `{base.name}` study",
        "",
        f"Written by `{command}` (engine {engine}, dualest {__version__}, {total_s:.0f} s). The study's own config "
        f"(row `{BASELINE}`) and each variant below run on the same data, reference runs, sensor noise "
        f"(std {base.noise_std:g}, seed {base.seed}) and test {label} = {tp} (sensors designed from the fitted "
        "model are designed for each variant from its own). Each cell lists one value per test "
        f"{label}, in that order: the relative MSE of the reconstructed state (second-half time average, mean over "
        f"the {base.n_initial_conditions} initial conditions); the ratio rROM-KF error / the estimator's (target >= "
        f"{base.expected_min_error_ratio:g}); the largest |{label}̂ - {label}| over the initial conditions at the final "
        f"time (target <= {base.expected_max_param_error:g}); the longest time after which |{label}̂ - {label}| "
        f"<= {base.p_tol:g} holds to the end"
        + (f"; and over {draws} independent noise draws (the study's own is draw 0) the pooled ratio (mean errors "
           "over all draws and initial conditions) and the largest final parameter error" if draws > 1 else "")
        + f". `{LABELS['known-p-kf']}` is the known-{label} KF on the same polytopic model: the ceiling of what an "
        "adaptive filter on that model can reach.",
        "",
    ]
    head = ["variant", "estimator", "relative MSE", "rROM-KF / estimator", f"max abs {label} error",
            f"time to stay within {base.p_tol:g}"]
    if draws > 1:
        head += [f"pooled ratio, {draws} draws", f"max abs {label} error, {draws} draws"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for run in runs:
        rows = {(r["estimator"], r["p"]): r for r in run["rows"]}
        pooled = {(r["estimator"], r["p"]): r for r in (run["noise_draws"] or {}).get("rows", [])}
        rob = [rows[("rrom-kf", p)]["rel_mse_mean_second_half"] for p in tp]
        for est in LABELS:
            if ("rrom-kf", tp[0]) not in rows or (est, tp[0]) not in rows:
                continue
            err = [rows[(est, p)]["rel_mse_mean_second_half"] for p in tp]
            cells = [f"`{run['variant']}`", LABELS[est], ", ".join(_num(e, ".3g") for e in err)]
            cells.append("—" if est == "rrom-kf" else ", ".join(_num(b / e, ".1f") for b, e in zip(rob, err)))
            if est in ADAPTIVE_IDS:
                cells.append(", ".join(_num(rows[(est, p)]["p_final_abs_error_max"], ".3g") for p in tp))
                cells.append(", ".join(_num(rows[(est, p)]["p_convergence_time_max"], ".1f") for p in tp))
            else:
                cells += ["—", "—"]
            if draws > 1:
                if (est, tp[0]) in pooled:
                    pr = [pooled[(est, p)] for p in tp]
                    cells.append(", ".join(_num(r["ratio_pooled"], ".1f") for r in pr))
                    cells.append(", ".join(_num(r["p_final_abs_error_max"], ".3g") for r in pr)
                                 if est in ADAPTIVE_IDS else "—")
                else:
                    cells += ["—", "—"]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Variants", ""]
    for run in runs:
        item = f"- `{run['variant']}`: {run['description']}"
        if run["changes"]:
            item += f". Changed: {diff_text(run['changes'])}"
        if sensor_text is not None:
            item += f". Sensors at {sensor_text(run['sensors'])}"
        lines.append(item + f". {run['seconds']:.1f} s.")
    return "\n".join(lines) + "\n"
