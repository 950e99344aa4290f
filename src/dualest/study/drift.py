"""A parameter that changes while the system runs: the twin experiment, its metrics and its summary.

A drift study gives reference runs whose true p changes (:class:`~dualest.data.References` with a
``traj_param_series``), each run labelled by its :class:`Scenario` (what happens to p, and when).
:func:`score_drift` simulates the sensor readings of every run for several noise draws, runs every estimator
of the model (the known-p KF at the true p(t), and the adaptive filters once more with the constant-p model of
p, i.e. ``ParameterModel.changes`` off, as the line to beat) and measures, per scenario:

* the re-acquisition time after each jump: from the change to the last step at which ``|p_hat - p| > tol``
  before the next change (``inf`` when it never settles);
* the lag behind a ramp: the mean ``|p_hat - p|`` over the ramp's second half over its rate;
* the worst ratio of the state's relative MSE to rROM-KF's at any time ``settle`` or more after a change (the
  start of a run counts as a change: the filters start from their prior), each a mean over the runs and the
  noise draws, smoothed over ``settle / 5``;
* the coverage of the 95% interval of p outside the ``settle`` windows after the changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .. import pipeline
from ..estimators.spec import ADAPTIVE_IDS, LABELS
from ..evaluate import metrics
from ..evaluate.scoring import estimate_errors, reference_stats
from ..sensors import noisy_measurements

CONSTANT_SUFFIX = "-constant-p"
"""The adaptive filters run with the constant-p model of p (``ParameterModel.changes`` off) are keyed
``"jkf-constant-p"``, ``"mkf-constant-p"``."""


@dataclass(frozen=True)
class Scenario:
    """What p does in a run, in the run's own time (its first step is at ``dt``): ``kind`` is ``"jump"``,
    ``"ramp"``, ``"sinusoid"`` or ``"constant"``; ``changes`` the times at which p starts to change (the jumps,
    the start of a ramp or of a sinusoid); ``rate`` the ramp's slope (per time unit)."""

    name: str
    kind: str
    changes: tuple[float, ...] = ()
    rate: float | None = None


def _smooth(a: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return a
    k = np.ones(n) / n
    return np.convolve(np.pad(a, (n // 2, n - 1 - n // 2), mode="edge"), k, mode="valid")


def _label(name: str) -> str:
    if name.endswith(CONSTANT_SUFFIX):
        return LABELS[name[: -len(CONSTANT_SUFFIX)]] + " (constant-p model)"
    return LABELS.get(name, name)


def settled_mask(t: np.ndarray, changes: Sequence[float], settle: float) -> np.ndarray:
    """The times outside the settle windows ``[c, c + settle]`` after the start (``c = 0``: the filters start
    from their prior) and after each change ``c``."""
    quiet = np.ones(t.size, dtype=bool)
    for c in (0.0, *changes):
        quiet &= ~((t >= c) & (t <= c + settle))
    return quiet


def scenario_of(name: str, p: np.ndarray, dt: float) -> Scenario:
    """The :class:`Scenario` of a true series ``p (time,)`` (a user's test run): ``"constant"``; ``"jump"`` when
    p changes only in single steps, each change at the step whose value differs from the one before; otherwise
    ``"varying"``, a change at the start of each stretch of steps over which p moves (a ramp, a sinusoid)."""
    moving = np.flatnonzero(np.diff(np.asarray(p, dtype=float)) != 0) + 1
    if moving.size == 0:
        return Scenario(name, "constant")
    first = np.r_[True, np.diff(moving) > 1]
    kind = "jump" if first.all() else "varying"
    return Scenario(name, kind, tuple(float(dt * k) for k in moving[first]))


def score_drift(model, refs, scenario_index: np.ndarray, scenarios: Sequence[Scenario], dt: float, *,
                n_draws: int, seed: int, tol: float, settle: float, engine: str = "numba",
                constant_baseline: bool = True,
                log: Callable[[str], None] = lambda s: None) -> tuple[list[dict], dict]:
    """Rows of metrics (one per scenario and estimator) and the arrays the figures need (see the module
    docstring).  ``scenario_index (runs,)``: the scenario of each run of ``refs``; run ``i``, draw ``d`` is
    seeded by ``(seed, scenario, refs.ic[i], d)``.  ``constant_baseline=False`` leaves out the adaptive filters'
    second run with the constant-p model (for a model whose p is constant already)."""
    fp, sensors, lifts = model.params, model.sensors, dict(model.lifts)
    specs = model.recipe.estimators(model.models.polytopic.weights)
    R = refs.n_runs
    ys = np.concatenate([
        np.stack([noisy_measurements(refs.z(i), sensors, model.noise_std,
                                     np.random.SeedSequence([seed, int(scenario_index[i]), int(refs.ic[i]), d]))
                  for i in range(R)])
        for d in range(n_draws)])
    p_true = np.tile(refs.p_series, (n_draws, 1))
    est = pipeline.run(fp, ys, specs, p_true=p_true, engine=engine)
    const = fp._replace(adaptive=fp.adaptive._replace(p_changes=np.float64(0.0)))
    adaptive = [s for s in specs if s.id in ADAPTIVE_IDS] if constant_baseline else []
    for k, e in (pipeline.run(const, ys, adaptive, engine=engine) if adaptive else {}).items():
        est[k + CONSTANT_SUFFIX] = e
        if k in lifts:
            lifts[k + CONSTANT_SUFFIX] = lifts[k]
    estimates_p = {s.id for s in specs if s.estimates_p} | {s.id + CONSTANT_SUFFIX for s in adaptive}
    log(f"{len(est)} estimators over {R} runs x {n_draws} noise draws x {refs.n_steps} steps")
    stats = reference_stats(refs, model.models.robust.U, lifts)
    errs = {}
    for d in range(n_draws):
        part = {k: type(e)(*(None if a is None else np.asarray(a)[d * R:(d + 1) * R] for a in e))
                for k, e in est.items()}
        for k, v in estimate_errors(stats, part).items():
            if k != "lifted bound":  # a bound at one p: not one of a p that changes
                errs.setdefault(k, []).append(v)
    errs = {k: np.concatenate(v) for k, v in errs.items()}  # (draws * runs, time), draw-major like ys
    sc_all = np.tile(np.asarray(scenario_index), n_draws)
    t = dt * np.arange(refs.n_steps)  # the time of each step from the first snapshot (the prior is one step before)
    n_smooth = max(1, int(round(settle / 5 / dt)))
    rows, curves = [], {}
    for j, sc in enumerate(scenarios):
        sel = sc_all == j
        pt = p_true[sel]
        quiet = settled_mask(t, sc.changes, settle)
        base = errs["rrom-kf"][sel].mean(axis=0)
        for name, e in errs.items():
            mean = e[sel].mean(axis=0)
            row = {"scenario": sc.name, "estimator": name, "n_runs": int(sel.sum()),
                   "rel_mse_mean": float(mean.mean()),
                   "rel_mse_last_third": float(mean[-(t.size // 3):].mean())}
            if name != "rrom-kf" and name != "lower bound":
                ratio = _smooth(mean, n_smooth) / _smooth(base, n_smooth)
                row["ratio_to_rrom_max"] = float(ratio[quiet].max()) if quiet.any() else np.nan
                row["ratio_to_rrom_max_time"] = float(t[quiet][np.argmax(ratio[quiet])]) if quiet.any() else np.nan
            curves[(sc.name, name)] = mean
            if name in estimates_p:
                ph, pv = np.asarray(est[name].p)[sel], np.asarray(est[name].p_var)[sel]
                err = np.abs(ph - pt)
                row["p_final_abs_error_max"] = float(err[:, -1].max())
                inside = err <= 1.959963984540054 * np.sqrt(np.maximum(pv, 0.0))
                # nan where the settle windows cover the whole run
                row["p_abs_error_mean"] = float(err[:, quiet].mean()) if quiet.any() else np.nan
                row["p_coverage_95_quiet"] = float(inside[:, quiet].mean()) if quiet.any() else np.nan
                reacq = []
                for c, nxt in zip(sc.changes, (*sc.changes[1:], np.inf)):
                    span = (t >= c) & (t < nxt)  # inf where still off at the next change or the end
                    times = metrics.convergence_time(ph[:, span], pt[:, span], dt, tol)
                    reacq.append({"at": float(c), "max": float(times.max()), "median": float(np.median(times))})
                if sc.kind == "jump":
                    row["reacquisition"] = reacq
                if sc.kind == "ramp" and sc.rate:
                    c0 = sc.changes[0]
                    c1 = c0 + (abs(pt[0, -1] - pt[0, 0]) / abs(sc.rate))
                    second = (t > 0.5 * (c0 + c1)) & (t <= c1)
                    row["ramp_lag"] = float(err[:, second].mean() / abs(sc.rate))
                curves[(sc.name, name, "p_hat")] = ph[0]
                curves[(sc.name, name, "p_std")] = np.sqrt(np.maximum(pv[0], 0.0))
                curves[(sc.name, name, "p_abs_error")] = err.mean(axis=0)
            rows.append(row)
        curves[(sc.name, "p_true")] = pt[0]
    return rows, {"time": t, "curves": curves, "labels": {k: _label(k) for k in errs}}


def series_dataset(scenarios: Sequence[Scenario], scored: dict):
    """The figures' data as one xarray Dataset: ``rel_mse (scenario, estimator, time)``, ``p_true (scenario,
    time)`` and, for the estimators of p, ``p_hat``, ``p_std`` (the first run, first draw) and ``p_abs_error``
    (the mean over the runs)."""
    import xarray as xr

    c, t = scored["curves"], scored["time"]
    names = list(scored["labels"])
    pnames = [n for n in names if (scenarios[0].name, n, "p_hat") in c]
    sn = [s.name for s in scenarios]
    nan = np.full(t.size, np.nan)
    return xr.Dataset(
        {"rel_mse": (("scenario", "estimator", "time"), np.array([[c[(s, n)] for n in names] for s in sn])),
         "p_true": (("scenario", "time"), np.array([c[(s, "p_true")] for s in sn])),
         **{f: (("scenario", "p_estimator", "time"), np.array([[c.get((s, n, f), nan) for n in pnames] for s in sn]))
            for f in ("p_hat", "p_std", "p_abs_error")}},
        coords={"scenario": sn, "estimator": [scored["labels"][n] for n in names],
                "p_estimator": [scored["labels"][n] for n in pnames], "time": t},
    )


def drift_claims(rows: list[dict], scenarios: Sequence[Scenario], *, max_reacquisition: float, max_lag: float,
                 max_ratio: float, coverage: tuple[float, float], max_constant_ratio: float) -> list[dict]:
    """The targets, one line each, for the paper's estimators of p (:data:`ADAPTIVE_IDS`)."""
    table = {(r["scenario"], r["estimator"]): r for r in rows}
    out = []
    for sc in scenarios:
        for name in ADAPTIVE_IDS:
            r = table[(sc.name, name)]

            def claim(what, value, ok, target):
                out.append({"scenario": sc.name, "estimator": name, "what": what, "value": value, "target": target,
                            "ok": bool(ok)})

            if sc.kind == "jump":
                for q in r["reacquisition"]:
                    claim(f"re-acquired after the change at t = {q['at']:g}", q["max"], q["max"] <= max_reacquisition,
                          f"<= {max_reacquisition:g}")
            if sc.kind == "ramp":
                claim("lag behind the ramp", r["ramp_lag"], r["ramp_lag"] <= max_lag, f"<= {max_lag:g}")
            claim("state error / rROM-KF's, worst time outside the settle windows", r["ratio_to_rrom_max"],
                  r["ratio_to_rrom_max"] <= max_ratio, f"<= {max_ratio:g}")
            cov = r["p_coverage_95_quiet"]
            claim("95% interval coverage outside the settle windows", cov, coverage[0] <= cov <= coverage[1],
                  f"{coverage[0]:.0%}-{coverage[1]:.0%}")
            if sc.kind == "constant":
                c = table[(sc.name, name + CONSTANT_SUFFIX)]
                for key, what in (("p_final_abs_error_max", "final abs. p error"), ("rel_mse_mean", "relative MSE")):
                    ratio = r[key] / c[key] if c[key] > 0 else 1.0
                    claim(f"{what} / the constant-p model's", ratio, ratio <= max_constant_ratio,
                          f"<= {max_constant_ratio:g}")
    return out


def drift_markdown(title: str, description: str, rows: list[dict], claims: list[dict] | None, scenarios, labels: dict,
                   unit: str = "time units") -> str:
    """summary.md of a drift study: the targets (none for ``claims=None``), then one table per scenario."""
    lines = [f"# {title}", "", description]
    if claims is not None:
        lines += ["", f"## Targets ({sum(c['ok'] for c in claims)} of {len(claims)} met)", "",
                  "| scenario | estimator | what | value | target | met |", "|---|---|---|---|---|---|"]
    jumps = any(sc.kind == "jump" for sc in scenarios)  # the columns only where some scenario has them
    ramps = any(sc.kind == "ramp" and sc.rate for sc in scenarios)
    for c in claims or ():
        v = c["value"]
        vs = "never" if not np.isfinite(v) else f"{v:.3g}"
        lines.append(f"| {c['scenario']} | {LABELS[c['estimator']]} | {c['what']} | {vs} | {c['target']} | "
                     f"{'yes' if c['ok'] else '**no**'} |")
    for sc in scenarios:
        lines += ["", f"## {sc.name} ({sc.kind}" + (f", changes at t = {', '.join(f'{c:g}' for c in sc.changes)}"
                                                  if sc.changes else "") + ")", "",
                  "| estimator | rel. MSE (mean) | last third | worst ratio to rROM-KF | final max abs p error "
                  "| mean abs p error (settled) | 95% coverage (settled) |"
                  + (f" re-acquisition max / median ({unit}) |" if jumps else "") + (" ramp lag |" if ramps else ""),
                  "|---|---|---|---|---|---|---|" + "---|" * (jumps + ramps)]
        for r in (r for r in rows if r["scenario"] == sc.name):
            def f(k, spec=".3g"):
                v = r.get(k)
                return "" if v is None else format(v, spec)

            re_ = "; ".join(("never" if not np.isfinite(q["max"]) else f"{q['max']:.1f}") + " / "
                            + ("never" if not np.isfinite(q["median"]) else f"{q['median']:.1f}")
                            for q in r.get("reacquisition", []))
            lines.append(f"| {labels.get(r['estimator'], r['estimator'])} | {f('rel_mse_mean', '.2e')} | "
                         f"{f('rel_mse_last_third', '.2e')} | {f('ratio_to_rrom_max')} | {f('p_final_abs_error_max')} | "
                         f"{f('p_abs_error_mean')} | {f('p_coverage_95_quiet', '.1%')} |"
                         + (f" {re_} |" if jumps else "") + (f" {f('ramp_lag')} |" if ramps else ""))
    return "\n".join(lines) + "\n"


def drift_figures(series_path, folder, label: str = "p") -> list:
    """For each scenario: p-hat and its 95% interval against p(t) (first run), and the state's relative MSE
    against time (mean over the runs) for every estimator."""
    import xarray as xr

    from ..plots import _plt, _save

    plt = _plt()
    ds = xr.load_dataset(series_path, engine="h5netcdf")
    t = ds["time"].values
    paths = []
    for s in ds["scenario"].values:
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True)
        a0.plot(t, ds["p_true"].sel(scenario=s), "k", lw=1.5, label="true")
        for n in ds["p_estimator"].values:
            if "constant-p" in str(n) or "MMKF" in str(n):
                continue
            m = ds["p_hat"].sel(scenario=s, p_estimator=n).values
            sd = ds["p_std"].sel(scenario=s, p_estimator=n).values
            line, = a0.plot(t, m, lw=1, label=str(n), rasterized=True)
            a0.fill_between(t, m - 1.96 * sd, m + 1.96 * sd, color=line.get_color(), alpha=0.2, lw=0, rasterized=True)
        a0.set_ylabel(rf"$\hat{{{label}}}$ (95% interval)")
        a0.legend(fontsize=7)
        for n in ds["estimator"].values:
            a1.semilogy(t, ds["rel_mse"].sel(scenario=s, estimator=n), lw=1, label=str(n),
                        ls="--" if "constant-p" in str(n) or "bound" in str(n) else "-", rasterized=True)
        a1.set_ylabel("relative MSE (mean)")
        a1.set_xlabel("t")
        a1.legend(fontsize=6, ncol=2)
        a0.set_title(str(s))
        paths += _save(fig, folder, f"drift_{s}")
    return paths
