"""Beyond the paper: which choices make the cylinder study's adaptive filters work, measured.

Runs the four estimators on the full-size cylinder data (the cached OpenFOAM cases of
``dualest reproduce cylinder``; generated if absent, ~50 min) for variants of the study config:
the paper's local DMD operators with softmax weights, the joint fit, weights, process noise, the
mKF's parameter sensitivity, and the sensor placement; writes ``studies/cylinder/ablation.md``.

    python scripts/cylinder_ablation.py [--cache-dir DIR] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from dualest import study as st
from dualest.cli import default_cache_dir
from dualest.data import TrajectorySet, atomic_write_text
from dualest.experiments.cylinder import CylinderStudy, load_or_generate, sensors_for, split
from dualest.pipeline import Tuning

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache-dir", type=Path, default=default_cache_dir())
    ap.add_argument("--out", type=Path, default=ROOT / "studies" / "cylinder" / "ablation.md")
    args = ap.parse_args(argv)
    base = CylinderStudy()
    log = lambda m: print(m, file=sys.stderr)
    data, runs, _ = load_or_generate(base, args.cache_dir, log=log)
    train, refs = split(base, data, runs)
    xy = data.coords["cell_centres"]
    paper_tuning = Tuning(process_noise="robust", mkf_sensitivity="none")
    lin = replace(base, param_power=1.0)  # the coordinate linear in Re (every default up to session 5)
    variants = [
        ("paper: local DMD, softmax", replace(lin, local_fit="dmd", weights="softmax", tuning=paper_tuning)),
        ("paper + leave-one-out Q (previous default)",
         replace(lin, local_fit="dmd", weights="softmax", tuning=Tuning(process_noise="loo"))),
        ("joint fit, softmax", replace(lin, weights="softmax")),
        ("joint fit, linear weights, paper mKF", replace(lin, tuning=replace(base.tuning, mkf_sensitivity="none"))),
        ("joint fit, linear weights, recurrent mKF, the paper's x = 0 prior and POD reconstruction (previous default)",
         replace(lin, tuning=replace(base.tuning, state_prior="zero", reconstruction="pod"))),
        ("previous default + training-mean prior",
         replace(lin, tuning=replace(base.tuning, reconstruction="pod"))),
        ("previous default + lifted reconstruction",
         replace(lin, tuning=replace(base.tuning, state_prior="zero"))),
        ("joint fit, linear weights, recurrent mKF, mean prior, lifted, linear in Re (session 5 default)", lin),
        ("the same in the coordinate chosen by leave-one-Re-out filter error, log Re (study default)", base),
        ("study default in the coordinate 1/Re (a Galerkin model's)", replace(base, param_power=-1.0)),
        ("study default with a linear lift (no quadratic features)",
         replace(base, tuning=replace(base.tuning, lift_quadratic=False))),
        ("study default, denoised reconstruction with the quadratic features (leave-one-Re-out would choose "
         "linear ones for a denoising lift)",
         replace(base, tuning=replace(base.tuning, reconstruction="denoised", lift_quadratic=True))),
        ("study default, lift degree 2 (leave-one-Re-out prefers 1)", replace(base, tuning=replace(base.tuning, lift_degree=2))),
        ("study default, leave-one-out Q", replace(base, tuning=replace(base.tuning, process_noise="loo"))),
        ("study default, the founding session's hand-picked sensors [(2, 0.6), (4, -0.6), (6, 0)]",
         replace(base, sensor_points=((2.0, 0.6), (4.0, -0.6), (6.0, 0.0)))),
        ("study default, sensors nearer the cylinder [(1.5, 0.5), (3, -0.5), (4.5, 0.5)]",
         replace(base, sensor_points=((1.5, 0.5), (3.0, -0.5), (4.5, 0.5)))),
        ("study default, sensors further downstream [(3, 0.8), (6, -0.8), (9, 0.8)]",
         replace(base, sensor_points=((3.0, 0.8), (6.0, -0.8), (9.0, 0.8)))),
    ]
    tp = list(base.test_params)
    lines = [
        "# Cylinder study: what makes the adaptive filters work (beyond the paper)",
        "",
        "Full-size cylinder data (the same OpenFOAM runs, reference windows, noise and seed as `summary.md`). "
        f"For each variant and test Re = {tp}: the errors (relative, second-half time average, mean over the 5 "
        "initial conditions, in units of 1e-5), the ratio rROM-KF error / estimator error (the target is >= 3) "
        "and the max over initial conditions "
        "of |Rê - Re| at the final time (target <= 2), for the study's noise draw and pooled over "
        f"{base.noise_draws} independent draws (mean errors over all draws and initial conditions, see "
        "`summary.md`). `true p` is the known-Re KF on the same polytopic "
        "model: the ceiling of what an adaptive filter on that model can reach. Written by "
        "`python scripts/cylinder_ablation.py`.",
        "",
        f"| variant | rROM-KF error per test Re (1e-5) | estimator | its error (1e-5) | ratio per test Re | max abs Re error per test Re | "
        f"pooled ratio over {base.noise_draws} noise draws | max abs Re error over the draws |",
        "|---|---|---|---|---|---|---|---|",
    ]
    late = TrajectorySet(train.snapshots[:, 10:], train.params, train.dt, train.coords, train.provenance)
    variants += [  # the same study on training windows that start 10 snapshots (2.5 time units) later
        ("study default, training windows from snapshot 10 (2.5 time units later)", base, late),
        ("the same later training windows, log Re, ridge by one-step error", replace(base, ridge="loo", param_power=0.0), late),
        ("the same later training windows, linear in Re (session 5 default)", lin, late),
    ]
    for label, study, *data_ in variants:
        log(f"== {label}")
        tr = data_[0] if data_ else train
        sensors = sensors_for(study, xy, tr)
        res = st.estimate_study(study, tr, refs, sensors)
        rows = {(r["estimator"], r["p"]): r for r in res.results["rows"]}
        rob = [rows[("rROM-KF", p)]["error_mean_second_half"] for p in tp]
        pooled = {(r["estimator"], r["p"]): r for r in res.results["noise_draws"]["rows"]}
        for name in ("apROM-jKF", "apROM-mKF", "apROM-KF (true p)"):
            ratio = [b / rows[(name, p)]["error_mean_second_half"] for b, p in zip(rob, tp)]
            pe = [rows[(name, p)].get("p_final_abs_error_max") for p in tp]
            pe_txt = ", ".join(f"{v:.2f}" for v in pe) if pe[0] is not None else "(known Re)"
            pr = [pooled[(name, p)] for p in tp]
            pooled_pe = (", ".join(f"{r['p_final_abs_error_max']:.2f}" for r in pr)
                         if "p_final_abs_error_max" in pr[0] else "(known Re)")
            lines.append(
                f"| {label} | " + ", ".join(f"{1e5 * v:.2g}" for v in rob)
                + f" | {name.replace('apROM-KF (true p)', 'true p')} | "
                + ", ".join(f"{1e5 * rows[(name, p)]['error_mean_second_half']:.2g}" for p in tp) + " | "
                + ", ".join(f"{v:.1f}" for v in ratio) + f" | {pe_txt} | "
                + ", ".join(f"{r['ratio_pooled']:.1f}" for r in pr) + f" | {pooled_pe} |"
            )
    lines += [
        "",
        "- *local DMD*: the paper's operators, each trajectory's own exact DMD projected on the global POD "
        "basis; *joint fit*: one least-squares fit of A(Re) = B0 + c(Re) B1 over all training Re in the POD "
        "coordinates, ridge on B1 by leave-one-Re-out (`dualest.rom.fit_joint_operators`): by default the "
        "error of the known-Re Kalman filter on the held-out run (`ridge=\"loo-filter\"`, "
        "`dualest.pipeline.refit_by_filter`), otherwise the one-step prediction error. On the study's "
        "training windows both choose the same ridge. On windows that start 2.5 time units later (the last three "
        "rows) the default keeps every target; linear in Re it misses Re 65 there, and in session 5 (linear in Re) the "
        "one-step criterion chose a 30x smaller ridge (1e-7) on them, with which the ratios at Re 65-95 fell to 0.5-3.1.",
        "- Parameter coordinate: c(Re) of the joint fit and of the weights is affine in Re^a or log Re (`param_power`, "
        "`dualest.rom.param_coordinate`); the default chooses it with the ridge by the same leave-one-Re-out filter "
        "error from a in {1, 0.5, 0, -0.5, -1, -2}: log Re (a = 0; held-out error 1.61e-5, against 3.16e-5 linear in "
        "Re and 2.22e-5 in 1/Re, results.json `rom.polytopic_fit.loo_filter_error_by_power`).",
        "- *paper mKF*: the parameter filter observes y_k = H A(Re) x̂_{k-1}; *recurrent mKF*: also through "
        "the state estimate's derivative d x̂ / d Re, with the Re variance added to the state filter's process "
        "noise (`dualest.estimators.mkf_step`).",
        "- Process noise *robust* (default): the robust ROM's one-step residual covariance for every filter; "
        "*leave-one-out*: the polytopic model's residuals at training Re it was fitted without.",
        "- *x = 0 prior* (the paper): the estimates start at zero with P0 the second moment of the training "
        "POD coordinates; *mean prior*: at their mean, with their covariance (`Tuning.state_prior`).",
        "- *POD reconstruction* (the paper): z = U x; *lifted*: z = U x + B^T f(x, Re), a map to the "
        "truncated modes' span from the features [x; 1] times powers of Re and (*quadratic*) the products "
        "x_i x_j, a quadratic manifold (degree and features by leave-one-Re-out unless given), fitted on the "
        "training snapshots as an errors-in-variables regression with the filter's steady-state covariance as "
        "the estimate's error; rROM-KF gets the best Re-independent lift (`Tuning.reconstruction`, "
        "`Tuning.lift_quadratic`, `dualest.rom.fit_lift`). The *lifted bound* column of summary.md is the "
        "lifted projection of the truth at the true Re. *Denoised*: the lifted reconstruction of x + E^T f(x, Re) "
        "instead of x, E the same errors-in-variables regression for the error of the reduced coordinates (a "
        "learned denoiser that pulls each estimate towards the training manifold; `fit_lift(denoise=True)`).",
        "- Sensors: the study's default is the greedy Bayesian D-optimal placement computed from the training "
        "data alone (`CylinderStudy(sensor_points=\"d-optimal\")`, `dualest.sensors.d_optimal_points`). It replaced "
        "the founding session's hand-picked points after this table (pooled over the noise draws) showed it "
        "better at Re 55 for both adaptive filters and worse at Re 65 for the jKF (with the previous defaults: x = 0 "
        "prior, POD reconstruction); with the current defaults it is better at every test Re pooled over the noise draws (on draw 0 the mKF is better with the hand-picked points at Re 95); "
        "the other placements show how much the paper's 3x claim "
        "depends on where the sensors are. None was tuned on the test Re.",
    ]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
