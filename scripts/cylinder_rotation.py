"""Strouhal number and lift of the rotating cylinder on the CI mesh: the numbers of docs/cylinder_rotation.md.

    PYTHONPATH=src python scripts/cylinder_rotation.py [--cache DIR] [--alphas 0,0.25,0.5] [--json OUT]

Runs (or reads from the data cache, ``$DUALEST_CACHE_DIR/cylinder`` or
``~/.cache/dualest/cylinder``) the grid Re in {60, 100} x alpha in {0, 0.25, 0.5}
(``--alphas`` for others) with :func:`simulate_cylinder_grid`, one OpenFOAM
process at a time (about 90 s each when not cached), and prints
a markdown table: Strouhal number (lift and wake probe), mean and amplitude
(half the peak-to-peak) of the lift coefficient over the kept window, when the
transient settled, and how far the mean velocity field moved from the
non-rotating one, relative to the rms fluctuation of the non-rotating run.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from dualest.systems.cylinder import CylinderConfig, simulate_cylinder_grid

RE = (60.0, 100.0)
ALPHAS = (0.0, 0.25, 0.5)


def cache_dir() -> Path:
    if os.environ.get("DUALEST_CACHE_DIR"):
        return Path(os.environ["DUALEST_CACHE_DIR"]) / "cylinder"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dualest" / "cylinder"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=cache_dir())
    ap.add_argument("--alphas", default=",".join(f"{a:g}" for a in ALPHAS),
                    help="comma-separated rotation rates (must include 0)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = ap.parse_args()
    cfg = CylinderConfig.ci()
    alphas = [float(a) for a in args.alphas.split(",")]
    if 0.0 not in alphas:
        ap.error("--alphas must include 0 (the reference of the mean-field shift)")
    g = simulate_cylinder_grid(cfg, RE, alphas, args.cache, n_jobs=1)
    rows = []
    for i, (Re, alpha) in enumerate(g.params):
        i0 = g.index(Re, 0.0)
        Z0, Z = g.snapshots[i0], g.snapshots[i]
        fluct0 = np.sqrt(np.mean((Z0 - Z0.mean(axis=0)) ** 2))
        shift = np.sqrt(np.mean((Z.mean(axis=0) - Z0.mean(axis=0)) ** 2)) / fluct0
        run = g.runs[i]
        rows.append({
            "Re": float(Re), "alpha": float(alpha), "strouhal": float(g.strouhal[i]),
            "strouhal_probe": float(g.strouhal_probe[i]), "lift_mean": float(g.lift_mean[i]),
            "lift_amplitude": float(g.lift_amplitude[i]), "settled_time": float(g.settled_time[i]),
            "end_time": run.end_time, "mean_field_shift": float(shift), "wall_time_s": run.wall_time_s,
            "case": run.case.name,
        })
    print(f"CI mesh ({cfg.n_cells} cells), {cfg.n_snapshots} kept snapshots "
          f"({(cfg.n_snapshots - 1) * cfg.sample_interval:g} time units) per run\n")
    print("| Re | alpha | St (lift) | St (probe) | mean Cl | Cl amplitude | settled at t | "
          "mean-field shift / rms fluctuation |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['Re']:g} | {r['alpha']:g} | {r['strouhal']:.4f} | {r['strouhal_probe']:.4f} | "
              f"{r['lift_mean']:+.4f} | {r['lift_amplitude']:.4f} | {r['settled_time']:.1f} | "
              f"{r['mean_field_shift']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
