"""Run every performance benchmark and write its sections of benchmarks/RESULTS.md.

    python -m benchmarks.run_all              # full size (minutes; writes RESULTS.md + results/*.json)
    python -m benchmarks.run_all --tiny       # CI smoke size (seconds; writes nothing unless --out)
    python -m benchmarks.run_all --tiny --out /tmp/b   # smoke size, results under /tmp/b

Cases (see bench_filters.py and bench_rom.py): (1) per-step cost of the
estimators, JAX vs compiled, single / batched / online; (2) the joint UKF in
filterpy and dynamax side by side; (3) ROM fitting vs PyDMD at the Burgers and
the Navier-Stokes sizes; (4) Burgers training-set generation.  Case (5), the
whole ``dualest reproduce burgers``, is benchmarks/benchmarks.bench_reproduce (its own
section of RESULTS.md).  BLAS/OpenMP pools are pinned to one thread
(threadpoolctl) for the whole run; the batched compiled filters use 2 threads
of their own.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

from ._common import fmt, machine, pin_blas, write_json, write_section

TARGETS = {
    "single": 50.0,  # x filterpy
    "batched": 200.0,  # x filterpy per trajectory-step
    "online_us": 50.0,
    "rom_ns": 20.0,  # x PyDMD
}


def _row_table(rows) -> list[str]:
    out = [
        "| estimator | r, m | JAX scan (1 traj) | compiled (1 traj) | JAX vmap (100) | compiled, 2 threads (100) | compiled, 1 thread (100) | online JAX | online compiled |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s, b, o = r["us_per_step"], r["us_per_trajectory_step"], r["us_per_online_call"]
        out.append(
            f"| {r['estimator']} | {r['r']}, {r['m']} | {fmt(s['jax_single'])} | {fmt(s['fast_single'])} | "
            f"{fmt(b['jax_batch'])} | {fmt(b['fast_batch_2threads'])} | {fmt(b['fast_batch_1thread'])} | "
            f"{fmt(o['jax_online'])} | {fmt(o['fast_online'])} |"
        )
    return out


def render(rec: dict) -> dict[str, str]:
    m = rec["machine"]
    f = rec.get("filters")
    r = rec.get("rom")
    head = (
        f"Measured {rec['date']} by `python -m benchmarks.run_all{' --tiny' if rec['tiny'] else ''}` "
        f"({rec['wall_s']:.0f} s) on {m['cpus']} CPUs ({m['cpu']}; {m['platform']}), Python {m['python']}; "
        + ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v)
        + f". 1-minute load average at start {m['load_average_at_start'][0]:.2f}"
        + (" (other jobs shared the machine)" if m["load_average_at_start"][0] > 1.5 else " (otherwise idle machine)")
        + ". "
        "BLAS/OpenMP pools pinned to 1 thread with threadpoolctl; the batched compiled filters run 2 threads of "
        "their own. Every figure is `median (min-max)` over repeated runs; ratios are between medians measured "
        "in the same process (the filter cases interleaved run by run; in the ROM case PyDMD's runs follow ours)."
    )
    sections = {}
    lines = ["## Performance targets", "", head, ""]
    if f:
        c2 = f["case2"]
        rt = c2["ratios"]
        on = next(x for x in f["case1"] if x["estimator"] == "apROM-jKF" and x["r"] == 10)
        on_us = max(x["us_per_online_call"]["fast_online"]["median"] for x in f["case1"] if x["r"] == 10)
        lines += [
            "| target | measured | ratio to target |",
            "|---|---|---|",
            f"| single trajectory >= 50x filterpy (joint UKF, r = 10) | {rt['filterpy / dualest_fast (single)']:.0f}x "
            f"(filterpy {fmt(c2['us_per_step']['filterpy'])} us/step, dualest compiled "
            f"{fmt(c2['us_per_step']['dualest_fast'])}) | {rt['filterpy / dualest_fast (single)'] / TARGETS['single']:.2f} |",
            f"| single trajectory faster than dynamax's UKF | {rt['dynamax / dualest_fast (single)']:.1f}x faster "
            f"(dynamax {fmt(c2['us_per_step']['dynamax'])} us/step) | {'met' if rt['dynamax / dualest_fast (single)'] > 1 else 'missed'} |",
            f"| batched 100 trajectories >= 200x filterpy per trajectory-step, 2 cores | "
            f"{rt['filterpy / dualest_fast (batched, per trajectory-step)']:.0f}x "
            f"({fmt(c2['us_per_step']['dualest_fast_batch_per_trajectory_step'])} us per trajectory-step) | "
            f"{rt['filterpy / dualest_fast (batched, per trajectory-step)'] / TARGETS['batched']:.2f} |",
            f"| online step < 50 us per call at r = 10 | worst estimator {on_us:.1f} us (apROM-jKF "
            f"{fmt(on['us_per_online_call']['fast_online'])} us; JAX step {fmt(on['us_per_online_call']['jax_online'])} us) | "
            f"{TARGETS['online_us'] / on_us:.2f} (target / measured) |",
        ]
    if r:
        ns = r["rom_ns"]
        best = max(ns["ratios_pydmd_over"].items(), key=lambda kv: kv[1])
        py = ns["seconds"]["pydmd (global + local DMDs)"]
        by_min = py["min"] / ns["seconds"][best[0]]["min"]
        lines.append(
            f"| ROM fit at the Navier-Stokes size >= 20x PyDMD | "
            + ", ".join(f"{k} {v:.1f}x" for k, v in ns["ratios_pydmd_over"].items())
            + f" (ratio of medians; PyDMD {fmt(py, ' s')}; ratio of the fastest runs {by_min:.1f}x for {best[0]}) | "
            f"{best[1] / TARGETS['rom_ns']:.2f} (medians), {by_min / TARGETS['rom_ns']:.2f} (fastest runs) |"
        )
    if f:
        fl = f["flops_jkf_r10"]
        rate = f["small_matmul_gflops_r10"]
        fast_us = f["case2"]["us_per_step"]["dualest_fast"]["median"]
        lines += [
            "",
            "**Arithmetic floor.** One apROM-jKF step at r = 10, m = 4, q = 6 (n = 11, 23 sigma points) costs "
            f"{fl['naive'] / 1e3:.1f} kflop as written in the JAX/filterpy form (a polytopic operator per sigma point) and "
            f"{fl['restructured'] / 1e3:.1f} kflop in the compiled form (state [p; x], so all but two sigma points share "
            "p = m_p: weights at 3 parameter values, A(m_p) once and applied to the factor's x rows, the +- pairs summed in "
            "closed form; Joseph update in O(n^2 m)); counts in `bench_filters.flops_jkf`. A compiled 10 x 10 matrix product, the "
            f"best case for loops of this length, ran at {rate:.1f} GFlop/s in the same run, so the floor is "
            f"{fl['restructured'] / rate / 1e3:.1f} us per step at that rate; the compiled filter took {fast_us:.1f} us "
            f"({fl['restructured'] / fast_us / 1e3:.2f} GFlop/s, {fl['restructured'] / rate / 1e3 / fast_us:.0%} of it). "
            "What limits it: vectors of length 10-11 (AVX lanes half used, remainder loops), 18 exp() calls for the "
            "softmax weights at the 3 parameter values, and sequential dependencies in the tiny Cholesky factorisations "
            "and triangular solves. filterpy spends its time in Python per sigma point "
            "(interpreter and NumPy call overhead ~100x the arithmetic); dynamax and the JAX scan in XLA's per-op "
            "overhead inside the loop body and the naive per-sigma-point operator.",
        ]
    if f and r:
        c1 = {(x["estimator"], x["r"]): x for x in f["case1"]}
        j10 = c1[("apROM-jKF", 10)]["us_per_trajectory_step"]
        one, two = j10["fast_batch_1thread"]["median"], j10["fast_batch_2threads"]["median"]
        batched = f["case2"]["ratios"]["filterpy / dualest_fast (batched, per trajectory-step)"]
        ns = r["rom_ns"]
        best = max(ns["ratios_pydmd_over"].items(), key=lambda kv: kv[1])
        loaded = m["load_average_at_start"][0] > 1.5
        lines += [
            "",
            f"**Batched** ({'met' if batched >= TARGETS['batched'] else 'missed'}): the compiled kernel runs the 100 "
            f"trajectories at {fmt(j10['fast_batch_1thread'])} us per trajectory-step on one thread and "
            f"{fmt(j10['fast_batch_2threads'])} on two ({one / two:.2f}x from the second core"
            + ("; the cores were shared with other jobs, load average above" if loaded else "")
            + "). JAX's `vmap` over 100 trajectories comes close to the compiled kernel's per-trajectory cost at "
            "r = 10 on one core (it batches the small products into larger ones), so the compiled path's gain is "
            "largest for one trajectory and for the online call.",
            "",
            f"**ROM fit** ({'met' if best[1] >= TARGETS['rom_ns'] else 'missed'}, best {best[0]} {best[1]:.1f}x): the "
            "method of snapshots costs one `dsyrk` of the 37680 x 2406 snapshot matrix (n N^2 = 2.2e11 flop) plus "
            "small eigenproblems; the randomized POD (30 probes, 2 power iterations) about 5 passes with 30 columns "
            "plus one Gram block per trajectory (q n T^2 = 3.6e10 flop) for the exact local SVDs, which dominate it. "
            "PyDMD's global fit alone costs two SVD-sized passes (`np.linalg.cond` and `np.linalg.svd`). The "
            "randomized POD's singular values and eigenvalues match LAPACK's/PyDMD's to the accuracy listed in the "
            "ROM section below.",
        ]
    lines += ["", "Whole `dualest reproduce burgers`, cold and cached: see the `reproduce_burgers` section "
              "(written by `python -m benchmarks.bench_reproduce`)."]
    sections["perf_summary"] = "\n".join(lines)

    if f:
        c2 = f["case2"]
        ag = c2["agreement"]
        lines = [
            "## Filters: per-step cost (case 1) and peers (case 2)",
            "",
            f"Synthetic ROM-like problem (`bench_filters.problem`): q = 6 local operators, softmax weights eps = 1e-2, "
            f"measurements simulated at p = 0.3; T = {f['case1'][0]['T']} steps, batch B = {f['case1'][0]['B']}. "
            "Microseconds per step (single trajectory), per trajectory-step (batch), per call (online API).",
            "",
            *_row_table(f["case1"]),
            "",
            "Compile / cache-load seconds (not included above): "
            + "; ".join(f"{x['estimator']} r={x['r']}: JAX {x['compile_s']['jax_single_and_batch']:.1f} s, "
                        f"numba {x['compile_s']['fast_numba_load_or_compile']:.2f} s" for x in f["case1"])
            + " (numba loads its on-disk cache after the first compilation on a machine).",
            "",
            f"### Case 2: apROM-jKF, r = {c2['r']}, {c2['m']} sensors, T = {c2['T']}: dualest vs filterpy vs dynamax",
            "",
            "| implementation | us per step |",
            "|---|---|",
            *[f"| {k} | {fmt(v)} |" for k, v in c2["us_per_step"].items()],
            "",
            "Ratios (same run): " + "; ".join(f"{k} = {v:.1f}" for k, v in c2["ratios"].items()) + ".",
            "",
            f"Same estimates: max |x_dualest - x_filterpy| = {ag['max_abs_x_fast_vs_filterpy']:.1e}, "
            f"|p| diff {ag['max_abs_p_fast_vs_filterpy']:.1e} (filterpy runs the same f, points and clip rule); "
            f"max |x_dualest - x_dynamax| = {ag['max_abs_x_fast_vs_dynamax']:.1e}, |p| diff "
            f"{ag['max_abs_p_fast_vs_dynamax']:.1e}, for |x| up to {ag['x_scale']:.2f}: dynamax adds 1e-9 I to the "
            "innovation covariance before its solve (`psd_solve`) and updates P as P - K S K^T, which accounts for "
            "the 1e-7 level. dynamax starts from the predicted belief at step 0 (it conditions first), so it is given "
            "our prior pushed through one UKF predict; it cannot clip the posterior p, and the clip was "
            f"{'ACTIVE (comparison invalid)' if ag['clip_active_in_ours'] else 'never active'} on this problem. "
            "dynamax sets `jax_default_matmul_precision = float32` when imported; the benchmark restores the "
            "previous value right after the import so that the other JAX timings are unaffected.",
        ]
        sections["perf_filters"] = "\n".join(lines)
        if f.get("vector"):
            from .bench_filters import render_vector

            sections["perf_vector"] = render_vector(f["vector"], rec.get("date", ""))
    if r:
        d = r["data"]
        lines = [
            "## ROM fitting vs PyDMD (case 3) and Burgers data generation (case 4)",
            "",
            f"Burgers training set: {d['n_params']} parameters x {d['n_snapshots_simulated_per_param']} snapshots of "
            f"n = {d['n_space']} (transient included) with `dualest.experiments.burgers.generate`: first call "
            f"{d['first_call_s_incl_compile']:.1f} s (JAX compilation included), then {fmt(d['seconds'], ' s')}.",
            "",
            "| data (X is space x pairs) | rank | method | seconds | PyDMD / this |",
            "|---|---|---|---|---|",
        ]
        for case in (r["rom_burgers"], r["rom_ns"]):
            for k, v in case["seconds"].items():
                ratio = case["ratios_pydmd_over"].get(k)
                lines.append(f"| {case['label']} ({case['shape_X'][0]} x {case['shape_X'][1]}) | {case['rank']} | {k} | "
                             f"{fmt(v, ' s')} | {'' if ratio is None else f'{ratio:.1f}x'} |")
        lines += ["", "PyDMD does the same work: `DMD(svd_rank=r).fit(X, Y)` on all snapshot pairs (the global POD and "
                  "robust operator) plus one `DMD(svd_rank=r).fit` per trajectory; each `fit` computes the condition "
                  "number of its input (a full SVD, `np.linalg.cond`) before its own full `np.linalg.svd`. "
                  f"PyDMD repeats at the NS size: {r['rom_ns']['pydmd_repeats']}.", "", "Accuracy:", ""]
        for case in (r["rom_burgers"], r["rom_ns"]):
            for k, a in case["accuracy"].items():
                if k == "lapack_svdvals_s":
                    continue
                lines.append(f"- {case['label']}, {k}: " + ", ".join(f"{kk} = {vv:.2e}" for kk, vv in a.items()))
        lines += ["", "The method of snapshots (`dualest.rom.fit_models(method=\"gram\")`, and "
                  "`dualest.rom.thin_svd(method=\"gram\")` for tall data) computes singular values with relative error about "
                  "eps * s_1^2 / s_j^2; above, the measured error against LAPACK's SVD at s_r / s_1 as listed. The "
                  "randomized POD (10 extra probes, 2 power iterations) has the errors listed above on this data; on "
                  "data without a gap after mode r its error grows as (s_{k+1}/s_j)^5."]
        sections["perf_rom"] = "\n".join(lines)
    return sections


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="CI smoke size (seconds, not representative)")
    ap.add_argument("--repeats", type=int, default=None, help="repeats per measurement (default 3, tiny 2)")
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for results/*.json and RESULTS.md (default: benchmarks/; with --tiny nothing is "
                         "written unless --out is given)")
    ap.add_argument("--only", choices=["filters", "rom"], default=None)
    ap.add_argument("--render-only", type=Path, default=None, metavar="JSON",
                    help="rewrite the RESULTS.md sections from a saved results JSON, measuring nothing")
    args = ap.parse_args(argv)
    if args.render_only is not None:
        import json

        rec = json.loads(args.render_only.read_text())
        out = args.out if args.out is not None else HERE
        for key, body in render(rec).items():
            write_section(out / "RESULTS.md", key, body)
        print(f"rewrote the sections of {out / 'RESULTS.md'} from {args.render_only}")
        return 0
    repeats = args.repeats or (2 if args.tiny else 3)
    pin_blas(1)
    import dualest  # noqa: F401  (float64 switch)

    t0 = time.perf_counter()
    rec = {"date": time.strftime("%Y-%m-%d %H:%M"), "tiny": args.tiny, "repeats": repeats, "machine": machine()}
    if args.only in (None, "filters"):
        from . import bench_filters

        print("== filters", flush=True)
        rec["filters"] = bench_filters.run(args.tiny, repeats, log=lambda s: print(s, flush=True))
    if args.only in (None, "rom"):
        from . import bench_rom

        print("== rom / data", flush=True)
        rec["rom"] = bench_rom.run(args.tiny, repeats, log=lambda s: print(s, flush=True))
    rec["wall_s"] = time.perf_counter() - t0
    out = args.out if args.out is not None else (None if args.tiny else HERE)
    sections = render(rec)
    if out is not None:
        suffix = "_tiny" if args.tiny else ""
        write_json(out / "results", f"perf{suffix}.json", rec)
        for key, body in sections.items():
            write_section(out / "RESULTS.md", key, body)
        print(f"wrote {out / 'RESULTS.md'} and {out / 'results' / f'perf{suffix}.json'}")
    else:
        print("\n\n".join(sections.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
