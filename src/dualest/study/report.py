"""A study's report: the claims it checks, the model frequencies, and ``summary.md``."""

from __future__ import annotations

import json
from typing import Sequence

import numpy as np

from ..estimators.params import known_p_params
from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS, LABELS
from .robustness import robustness_markdown


def claims(rows: list[dict], test_params: Sequence[float], min_ratio: float, max_param_error: float) -> list[dict]:
    """Check, per test parameter and adaptive estimator, the study's two targets."""
    table = {(r["estimator"], r["p"]): r for r in rows}
    out = []
    for p in test_params:
        rob = table[("rrom-kf", float(p))]["rel_mse_mean_second_half"]
        for name in ADAPTIVE_IDS:
            r = table[(name, float(p))]
            ratio = rob / r["rel_mse_mean_second_half"]
            out.append(
                {
                    "estimator": name,
                    "label": LABELS[name],
                    "p": float(p),
                    "rel_mse_ratio_vs_rrom": ratio,
                    "ratio_ok": bool(ratio >= min_ratio),
                    "p_final_abs_error_max": r["p_final_abs_error_max"],
                    "param_ok": bool(r["p_final_abs_error_max"] <= max_param_error),
                }
            )
    return out


def eigen_angles(A) -> list[float]:
    """Angles (radians per step, in [0, pi], ascending) of the eigenvalues of ``A``, one per
    complex-conjugate pair: the oscillation frequencies a linear model carries."""
    lam = np.linalg.eigvals(np.asarray(A, dtype=float))
    return np.sort(np.abs(np.angle(lam[lam.imag >= 0]))).tolist()


def model_eigen_angles(models, fp, params) -> dict:
    """:func:`eigen_angles` of the robust operator and of the polytopic ``A(p)`` at each of
    ``params``, to compare with the flow's frequencies (e.g. the shedding and its harmonics)."""
    A_p = np.asarray(known_p_params(fp.adaptive, models.polytopic.weights, np.asarray(params, dtype=float)).A)
    return {"rROM": eigen_angles(models.robust.A), "apROM": {f"{p:g}": eigen_angles(A) for p, A in zip(params, A_p)}}


def fmt(x: float) -> str:
    return f"{x:.2e}" if np.isfinite(x) else str(x)


def summary_markdown(study, results: dict, *, title: str, description: str, label: str = "p",
                     bound_note: str = "") -> str:
    """summary.md of a study; ``study`` has train/test/all_params, p_tol, rank and the expected_* targets."""

    rows = results["rows"]
    table = {(r["estimator"], r["p"]): r for r in rows}
    p0 = study.all_params[0]
    baselines = [n for n in BASELINE_IDS if (n, p0) in table]  # reported beside the paper's, not judged
    names = ["rrom-kf", *ADAPTIVE_IDS, *baselines, "known-p-kf", "lower bound"]
    if any(k[0] == "lifted bound" for k in table):
        names.append("lifted bound")
    L = [f"# {title}", "", description]
    L += ["", "## Time-averaged relative MSE (second half), mean ± std over initial conditions", ""]
    L.append(f"| {label} | set | " + " | ".join(LABELS.get(n, n) for n in names) + " |")
    L.append("|---|---|" + "---|" * len(names))
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        cells = [
            f"{fmt(table[(n, p)]['rel_mse_mean_second_half'])} ± {fmt(table[(n, p)]['rel_mse_std_second_half'])}"
            for n in names
        ]
        L.append(f"| {p:g} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "## Parameter estimate at the final time (mean ± std) and time to stay within "
          f"{study.p_tol} of the truth (max over initial conditions)", ""]
    p_ids = [*ADAPTIVE_IDS, *(n for n in baselines if "p_final_mean" in table[(n, p0)])]
    L.append(f"| {label} | set | " + " | ".join(f"{LABELS[n]} {label}̂ | {LABELS[n]} time" for n in p_ids) + " |")
    L.append("|---|---|" + "---|---|" * len(p_ids))
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        cells = []
        for n in p_ids:
            r = table[(n, p)]
            cells.append(f"{r['p_final_mean']:.4f} ± {r['p_final_std']:.4f}")
            t = r["p_convergence_time_max"]
            cells.append(f"{t:.1f}" if np.isfinite(t) else "not within tol")
        L.append(f"| {p:g} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "## Targets on the test parameters", ""]
    L.append(
        f"Target: adaptive error (second half) at least {study.expected_min_error_ratio:g}x lower than "
        f"rROM-KF's, and every final p̂ within {study.expected_max_param_error} of the truth."
        + (" The targets are the paper's estimators'; " + ", ".join(LABELS[n] for n in baselines)
           + " (a baseline, in the tables above) is not judged against them." if baselines else "")
    )
    L += ["", f"| estimator | {label} | error ratio rROM/adaptive | ok | max abs p error | ok |", "|---|---|---|---|---|---|"]
    for c in results["claims"]:
        L.append(
            f"| {LABELS[c['estimator']]} | {c['p']:g} | {c['rel_mse_ratio_vs_rrom']:.2f} | {'yes' if c['ratio_ok'] else 'NO'} | "
            f"{c['p_final_abs_error_max']:.4f} | {'yes' if c['param_ok'] else 'NO'} |"
        )
    all_ok = all(c["ratio_ok"] and c["param_ok"] for c in results["claims"])
    L += ["", f"**All targets met: {'yes' if all_ok else 'no'}.**", ""]
    if "noise_draws" in results:
        L += robustness_markdown(results["noise_draws"], study.expected_min_error_ratio, label) + [""]
    w = study.recipe.rom.weights
    L += ["## Where the paper's claims hold", ""] + _observations(study, table, label, bound_note,
                                                                  getattr(w, "eps", None))
    t = results["timings"]
    L += ["", "## Recipe (every choice, as run)", "", "```", json.dumps(results["config"]["recipe"], indent=1), "```"]
    L += ["", "## Timings", ""]
    data_note = "from cache" if t["data_cached"] else "simulated in %.1f s" % t["data_s"]
    L.append(
        f"data {data_note}; ROM fit {t['fit_roms_s']:.2f} s"
        + f"; estimators ({results['environment']['engine']} engine) "
        + ", ".join(f"{LABELS.get(k, k)} {v:.2f} s" for k, v in t["estimators_s"].items())
        + f" (+ compile {t['compile_s']:.1f} s)"
        + (f"; figures {t['figures_s']:.1f} s" if "figures_s" in t else "")
        + f"; total {t['total_s']:.1f} s (compile time included)."
    )
    return "\n".join(L) + "\n"


def _observations(study, table, label: str = "p", bound_note: str = "", softmax_eps: float | None = None) -> list[str]:
    """Statements about where the claims hold, each derived from the numbers in ``table``."""
    L = []
    ratio = {
        (n, p): table[("rrom-kf", p)]["rel_mse_mean_second_half"] / table[(n, p)]["rel_mse_mean_second_half"]
        for n in ADAPTIVE_IDS
        for p in study.all_params
    }
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        parts = []
        for n in ADAPTIVE_IDS:
            r = table[(n, p)]
            ok = ratio[(n, p)] >= study.expected_min_error_ratio and r["p_final_abs_error_max"] <= study.p_tol
            parts.append(
                f"{LABELS[n]} error {ratio[(n, p)]:.2f}x lower than rROM-KF, max |{label}̂ - {label}| = "
                f"{r['p_final_abs_error_max']:.3f} ({'holds' if ok else 'does not hold'})"
            )
        L.append(f"- {label} = {p:g} ({kind}): " + "; ".join(parts) + ".")
    for n in ADAPTIVE_IDS:
        bad = [p for p in study.all_params if ratio[(n, p)] < study.expected_min_error_ratio]
        if bad:
            bound = ", ".join(
                f"{table[('rrom-kf', p)]['rel_mse_mean_second_half'] / table[('lower bound', p)]['rel_mse_mean_second_half']:.1f}x"
                for p in bad
            )
            L.append(
                f"- {LABELS[n]} does not beat rROM-KF by {study.expected_min_error_ratio:g}x at {label} = "
                + ", ".join(f"{p:g}" for p in bad)
                + f"; there even the projection lower bound of r = {study.rank} POD modes is only {bound} below "
                "rROM-KF's error" + (f" ({bound_note})" if bound_note else "")
                + (", the lifted projection at the true p " + ", ".join(
                    f"{table[('rrom-kf', p)]['rel_mse_mean_second_half'] / table[('lifted bound', p)]['rel_mse_mean_second_half']:.1f}x"
                    for p in bad) if all(("lifted bound", p) in table for p in bad) else "")
                + ", and the known-p KF on the same polytopic model (the best an adaptive filter on it can do) "
                + ", ".join(
                    f"{table[('rrom-kf', p)]['rel_mse_mean_second_half'] / table[('known-p-kf', p)]['rel_mse_mean_second_half']:.2f}x"
                    for p in bad
                )
                + "."
            )
        wander = [
            p
            for p in study.train_params
            if table[(n, p)]["p_final_abs_error_max"] > study.p_tol
            and ratio[(n, p)] >= study.expected_min_error_ratio
        ]
        if wander:
            L.append(
                f"- {LABELS[n]} at training {label} = " + ", ".join(f"{p:g}" for p in wander)
                + f": {label}̂ ends more than {study.p_tol} from the truth while the state error stays low. "
                + (f"With eps = {softmax_eps:g} the softmax weights are flat on a plateau around each training value "
                   "(A_r(p) is nearly piecewise constant), so p is identified only up to that plateau; between "
                   "training values the weights switch near the midpoint, which pins p̂ there." if softmax_eps else "")
            )
        conv = [table[(n, p)]["p_convergence_time_max"] for p in study.test_params]
        L.append(
            f"- {LABELS[n]}: time to stay within {study.p_tol} of the test {label} (max over initial conditions): "
            + ", ".join(f"{t:.1f}" for t in conv)
            + "."
        )
    return L
