"""Beyond the paper: weight function and process-noise choices on the full Burgers study.

Runs the four estimators on the full-size Burgers data (from the dualest data
cache; simulated if absent) for each combination of weight function (the
paper's softmax with eps = 1e-2, or piecewise-linear interpolation between
neighbouring local models) and process noise (robust-model residuals, the
default, or leave-one-out residuals of the polytopic model), and writes
``studies/burgers/ablation.md``.

    python scripts/burgers_ablation.py [--cache-dir DIR] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from dualest import study as st
from dualest.cli import default_cache_dir
from dualest.data import atomic_write_text
from dualest.experiments.burgers import BurgersStudy, load_or_generate, split
from dualest.sensors import equally_spaced

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache-dir", type=Path, default=default_cache_dir())
    ap.add_argument("--out", type=Path, default=ROOT / "studies" / "burgers" / "ablation.md")
    args = ap.parse_args(argv)
    base = BurgersStudy()
    data, _ = load_or_generate(base, args.cache_dir, log=lambda m: print(m, file=sys.stderr))
    train, refs = split(base, data)
    sensors = equally_spaced(base.solver.n, base.n_sensors)
    lines = [
        "# Burgers study: weight functions and process noise (beyond the paper)",
        "",
        "Full-size Burgers study (same data, sensors, noise and seed as `summary.md`); test p = "
        f"{list(base.test_params)}. Errors are time averages over the second half, averaged over the test p "
        "(max over test p in brackets); |p̂ - p| is the max over test p and initial conditions. "
        "Written by `python scripts/burgers_ablation.py`.",
        "",
        "| weights | process noise | estimator | test error | max abs p error | rROM-KF / estimator |",
        "|---|---|---|---|---|---|",
    ]
    for weights in ("softmax", "linear"):
        for noise in ("robust", "loo"):
            res = st.estimate_study(
                replace(base, weights=weights, tuning=replace(base.tuning, process_noise=noise)), train, refs, sensors
            )
            rows = {(r["estimator"], r["p"]): r for r in res.results["rows"]}
            rob = np.mean([rows[("rROM-KF", p)]["error_mean_second_half"] for p in base.test_params])
            for name in ("apROM-jKF", "apROM-mKF", "apROM-KF (true p)"):
                e = [rows[(name, p)]["error_mean_second_half"] for p in base.test_params]
                pe = [rows[(name, p)].get("p_final_abs_error_max") for p in base.test_params]
                pe_txt = f"{max(pe):.4f}" if pe[0] is not None else "(known p)"
                label = "softmax, eps = 1e-2 (paper)" if weights == "softmax" else "piecewise linear"
                lines.append(
                    f"| {label} | {noise} | {name} | {np.mean(e):.2e} ({max(e):.2e}) | {pe_txt} | {rob / np.mean(e):.0f}x |"
                )
    lines += [
        "",
        "## The mKF's parameter sensitivity (paper weights, robust Q)",
        "",
        "| mKF parameter sensitivity | test p | rROM-KF / apROM-mKF | max abs p error | time to stay within 0.01 |",
        "|---|---|---|---|---|",
    ]
    for sens in ("none", "recurrent"):
        res = st.estimate_study(replace(base, tuning=replace(base.tuning, mkf_sensitivity=sens)), train, refs, sensors)
        rows = {(r["estimator"], r["p"]): r for r in res.results["rows"]}
        label = "none (paper)" if sens == "none" else "recurrent"
        for p in base.test_params:
            r = rows[("apROM-mKF", p)]
            ratio = rows[("rROM-KF", p)]["error_mean_second_half"] / r["error_mean_second_half"]
            lines.append(
                f"| {label} | {p:g} | {ratio:.1f}x | {r['p_final_abs_error_max']:.4f} | {r['p_convergence_time_max']:.1f} |"
            )
    lines += [
        "",
        "Process noise \"robust\" is the covariance of the robust model's one-step residuals (the default, the",
        "same Q for every filter); \"loo\" the leave-one-out residuals of the polytopic model. rROM-KF always",
        "uses the robust Q. The recurrent sensitivity (`Tuning(mkf_sensitivity=\"recurrent\")`, beyond the",
        "paper) lets the mKF's parameter filter see p through the state estimate's derivative d x̂/dp as well.",
        "",
        "What this shows (measured above when written; rerun the script to check): with the leave-one-out process",
        "noise the joint filter's test error drops 3.6x (softmax) to 6x (piecewise-linear weights) below the",
        "paper-default configuration while p̂ stays within 0.002, but the modular filter then misses the 0.01",
        "target on p (0.039-0.063): its state filter, run at a point estimate of p, needs the larger robust Q to",
        "keep exploring. The recurrent sensitivity shortens the mKF's convergence at p = 0.3-0.7 (35-69 to 9-21",
        "time units) but not at 0.9 (83 to 100). The Burgers defaults stay the paper's: softmax weights, robust",
        "Q, the one-step mKF, which meet every target for both adaptive filters.",
    ]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
