"""A study's report: the claims it checks, the model frequencies, and ``summary.md``."""

from __future__ import annotations

import json
from typing import Sequence

import numpy as np

from ..estimators.params import known_p_params
from ..estimators.spec import ADAPTIVE_IDS, BASELINE_IDS, LABELS
from .robustness import robustness_markdown


def claims(rows: list[dict], test_params: Sequence[float], min_ratio: float, max_param_error: float,
           max_known_p_ratio: float | None = None) -> list[dict]:
    """Check, per test parameter and adaptive estimator, the study's targets: the error ratio to rROM-KF,
    the final parameter error and, with ``max_known_p_ratio``, the error at most that many times the
    known-p KF's on the same model (the ceiling of an adaptive filter on it)."""
    table = {(r["estimator"], r["p"]): r for r in rows}
    out = []
    for p in test_params:
        rob = table[("rrom-kf", float(p))]["rel_mse_mean_second_half"]
        for name in ADAPTIVE_IDS:
            r = table[(name, float(p))]
            ratio = rob / r["rel_mse_mean_second_half"]
            c = {
                "estimator": name,
                "label": LABELS[name],
                "p": float(p),
                "rel_mse_ratio_vs_rrom": ratio,
                "ratio_ok": bool(ratio >= min_ratio),
                "p_final_abs_error_max": r["p_final_abs_error_max"],
                "param_ok": bool(r["p_final_abs_error_max"] <= max_param_error),
            }
            if max_known_p_ratio is not None:
                known = r["rel_mse_mean_second_half"] / table[("known-p-kf", float(p))]["rel_mse_mean_second_half"]
                c |= {"rel_mse_ratio_vs_known_p": known, "known_p_ok": bool(known <= max_known_p_ratio)}
            out.append(c)
    return out


def claim_ok(c: dict) -> bool:
    if "ok" in c:  # one target per line (the drift studies)
        return bool(c["ok"])
    return c["ratio_ok"] and c["param_ok"] and c.get("known_p_ok", True)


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
    L += _uncertainty_section(study, table, label)
    L += _identifiability_section(results.get("identifiability"), label)
    L += ["", "## Targets on the test parameters", ""]
    L.append(
        f"Target: adaptive error (second half) at least {study.expected_min_error_ratio:g}x lower than "
        f"rROM-KF's, and every final p̂ within {study.expected_max_param_error} of the truth."
        + (" The targets are the paper's estimators'; " + ", ".join(LABELS[n] for n in baselines)
           + " (a baseline, in the tables above) is not judged against them." if baselines else "")
    )
    known = getattr(study, "expected_max_known_p_ratio", None)
    if known is not None:
        L[-1] += f" The adaptive error at most {known:g}x the known-p KF's on the same model."
    head = f"| estimator | {label} | error ratio rROM/adaptive | ok | max abs p error | ok |"
    L += ["", head + (" error / known-p KF's | ok |" if known is not None else ""),
          "|---|---|---|---|---|---|" + ("---|---|" if known is not None else "")]
    for c in results["claims"]:
        L.append(
            f"| {LABELS[c['estimator']]} | {c['p']:g} | {c['rel_mse_ratio_vs_rrom']:.2f} | {'yes' if c['ratio_ok'] else 'NO'} | "
            f"{c['p_final_abs_error_max']:.4f} | {'yes' if c['param_ok'] else 'NO'} |"
            + (f" {c['rel_mse_ratio_vs_known_p']:.3f} | {'yes' if c['known_p_ok'] else 'NO'} |" if "known_p_ok" in c else "")
        )
    all_ok = all(claim_ok(c) for c in results["claims"])
    L += ["", f"**All targets met: {'yes' if all_ok else 'no'}.**", ""]
    L += _missed_parameter_targets(results["claims"], table, label)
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


def _missed_parameter_targets(claims_: list[dict], table: dict, label: str) -> list[str]:
    """Why each missed parameter target is missed: within two of the filter's own final stds (the data of a
    run do not determine p better: information-limited) or beyond them (a bias of the model)."""
    L = []
    for c in claims_:
        if c["param_ok"]:
            continue
        r = table[(c["estimator"], c["p"])]
        err, std = c["p_final_abs_error_max"], r["p_std_final_mean"]
        why = ("within two of the filter's own std at the final time: the run's data determine "
               f"{label} no better (information-limited)") if err <= 2 * std else (
            "beyond two of the filter's own std at the final time: a bias of the model, not noise")
        L.append(f"- {LABELS[c['estimator']]} at {label} = {c['p']:g}: max |{label}̂ - {label}| = {err:.4f}, "
                 f"reported std {std:.4f}; {why}.")
    return L + ([""] if L else [])


def _identifiability_section(ident: dict | None, label: str = "p") -> list[str]:
    """The fit's identifiability profile (:mod:`dualest.identifiability`): per interior node, where the held-out
    runs put p and its 95% profile-likelihood interval, and the model's own error in p that every estimate
    reports on top of its filter's variance."""
    if not ident:
        return []
    L = ["", f"## Identifiability of {label} (each interior training node held out; from the training data)", "",
         f"| {label}_i | {label}̂_i | 95% interval | verdict | model error std |", "|---|---|---|---|---|"]
    for p, ph, (a, b), why in zip(ident["nodes"], ident["p_hat"], ident["interval_95"], ident["reasons"]):
        L.append(f"| {p:g} | {ph:.4g} | [{a:.4g}, {b:.4g}] | {why} | {abs(ph - p):.2g} |")
    weak = ident["weak_ranges"]
    L += ["", (f"{label} is identifiable over the whole training range." if not weak else
               f"{label} is NOT identifiable for {label} in " + ", ".join(f"[{a:g}, {b:g}]" for a, b in weak) + ".")
          + f" The model error std |{label}̂_i - {label}_i| (interpolated between the nodes) is added to every "
          f"reported variance of {label}̂."]
    return L


def pooled_coverage(table: dict, name: str, params) -> float:
    """The 95% interval's coverage of ``name`` pooled over ``params`` (each row's second-half coverage
    weighted by its number of runs)."""
    rows = [table[(name, float(p))] for p in params]
    return float(sum(r["p_coverage_95"] * r["n_runs"] for r in rows) / sum(r["n_runs"] for r in rows))


def _uncertainty_section(study, table, label: str = "p") -> list[str]:
    """The reported uncertainty of p against the truth: the std at the final step, how often the 95%
    interval holds the truth over the second half, and how often p-hat sits on a range end."""
    names = [n for n in (*ADAPTIVE_IDS, *BASELINE_IDS) if (n, float(study.all_params[0])) in table]
    L = ["", f"## Reported uncertainty of {label}̂: std at the final time (mean over initial conditions), "
         "coverage of the 95% interval (second half) and share of second-half steps on a range end", ""]
    L.append(f"| {label} | set | " + " | ".join(f"{LABELS[n]} std | {LABELS[n]} coverage | {LABELS[n]} at end"
                                                 for n in names) + " |")
    L.append("|---|---|" + "---|---|---|" * len(names))
    for p in study.all_params:
        kind = "test" if p in study.test_params else "train"
        cells = []
        for n in names:
            r = table[(n, p)]
            cells += [f"{r['p_std_final_mean']:.2g}", f"{100 * r['p_coverage_95']:.0f}%",
                      f"{100 * r.get('p_at_range_end_fraction', 0.0):.0f}%"]
        L.append(f"| {p:g} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "Pooled over the test values: " + "; ".join(
        f"{LABELS[n]} {100 * pooled_coverage(table, n, study.test_params):.1f}%" for n in names)
        + " of second-half steps inside the 95% interval (calibrated: 95%)."]
    return L


def beside_markdown(study, rows: list[dict], other_rows: list[dict], other: str, label: str = "p") -> list[str]:
    """Another preset's rows beside the study's own, per test value: the final |p-hat - p| (max over initial
    conditions), the mean bias of the final p-hat and the error relative to the known-p KF on each's model."""
    mine = {(r["estimator"], r["p"]): r for r in rows}
    theirs = {(r["estimator"], r["p"]): r for r in other_rows}
    names = [n for n in ADAPTIVE_IDS if (n, float(study.test_params[0])) in theirs]

    def cells(table, n, p):
        r = table[(n, p)]
        ratio = r["rel_mse_mean_second_half"] / table[("known-p-kf", p)]["rel_mse_mean_second_half"]
        return [f"{r['p_final_abs_error_max']:.4f}", f"{r['p_final_mean'] - p:+.4f}", f"{ratio:.2f}"]

    L = ["", f"## Beside: the `{other}` preset on the same data and sensors", "",
         f"Per test value and estimator: max |{label}̂ - {label}| at the final time, the mean bias of the final "
         f"{label}̂, and the second-half error over the known-p KF's on the same preset's model.", ""]
    L.append(f"| {label} | " + " | ".join(f"{LABELS[n]} {k}" for n in names
                                          for k in ("error", "bias", "/ known-p", f"error ({other})",
                                                    f"bias ({other})", f"/ known-p ({other})")) + " |")
    L.append("|---|" + "---|" * (6 * len(names)))
    for p in study.test_params:
        p = float(p)
        L.append(f"| {p:g} | " + " | ".join(c for n in names for c in cells(mine, n, p) + cells(theirs, n, p)) + " |")
    for n in names:
        errs = [theirs[(n, float(p))]["p_final_abs_error_max"] for p in study.test_params]
        bias = [abs(theirs[(n, float(p))]["p_final_mean"] - float(p)) for p in study.test_params]
        L.append("")
        L.append(f"- {LABELS[n]} with `{other}`: max |{label}̂ - {label}| {min(errs):.4f} .. {max(errs):.4f} over the "
                 f"test values (mean |bias| {np.mean(bias):.4f}); with the study's recipe "
                 f"{min(mine[(n, float(p))]['p_final_abs_error_max'] for p in study.test_params):.4f} .. "
                 f"{max(mine[(n, float(p))]['p_final_abs_error_max'] for p in study.test_params):.4f}.")
    return L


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
