"""Benchmark: the cost of the covariance safeguards, measured side by side.

The filters keep covariances symmetric positive definite with the Joseph-form
update plus symmetrisation (KF), a sum-of-squares update (UKF) and an optional
sigma-point jitter.  This times, in one process and one jitted lax.scan each,
10^4 steps of a Burgers-size problem (r = 10 state + 1 parameter, 4 sensors):

* KF update, Joseph form + symmetrise (ours) vs the plain ``(I - K H) P`` form;
* apROM-jKF step with ``jitter = 0`` (default) vs ``jitter = 1e-9``.

    python -m benchmarks.bench_safeguards [--tiny]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_factor, cho_solve

import dualest  # noqa: F401
from dualest import estimators as est
from dualest.filters.kalman import Gaussian, kf_predict, kf_update
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import SoftmaxWeights

HERE = Path(__file__).resolve().parent


def plain_update(belief, y, H, R):
    m, P = belief
    S = H @ P @ H.T + R
    c = cho_factor(S, lower=True)
    K = cho_solve(c, H @ P).T
    return Gaussian(m + K @ (y - H @ m), (jnp.eye(P.shape[0]) - K @ H) @ P)


def problem(r=10, m=4, q=6, seed=0):
    rng = np.random.default_rng(seed)
    ops = []
    for i in range(q):
        Q_, _ = np.linalg.qr(rng.standard_normal((r, r)))
        ops.append(0.99 * Q_)
    H = rng.standard_normal((m, r))
    return np.array(ops), H


def timeit(fn, *args, repeats):
    jax.block_until_ready(fn(*args))  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return ts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tiny", action="store_true")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    K = 200 if args.tiny else 10_000
    repeats = 2 if args.tiny else 7
    ops, H = problem()
    r = ops.shape[1]
    A, H, Q, R = jnp.asarray(ops[0]), jnp.asarray(H), 1e-3 * jnp.eye(r), 0.05**2 * jnp.eye(H.shape[0])
    ys = jnp.asarray(np.random.default_rng(1).standard_normal((K, H.shape[0])))

    def kf_run(update):
        def body(b, y):
            b = kf_predict(b, A, Q)
            b = update(b, y)
            return b, b.mean
        return jax.jit(lambda ys: jax.lax.scan(body, Gaussian(jnp.zeros(r), jnp.eye(r)), ys)[1])

    joseph = kf_run(lambda b, y: kf_update(b, y, H, R)[0])
    plain = kf_run(lambda b, y: plain_update(b, y, H, R))
    params = est.AdaptiveParams(
        operators=jnp.asarray(ops), centers=jnp.linspace(0, 1, ops.shape[0]), Q=Q, H=H, R=R,
        m0=jnp.zeros(r), P0=jnp.eye(r), p0=jnp.asarray(0.5), p_var0=jnp.asarray(1 / 12), q_p=jnp.asarray(1e-8),
    )
    w = SoftmaxWeights()
    j0 = jax.jit(est.build(est.joint_ukf(w, MerweScaledSigmaPoints())).filter)
    j9 = jax.jit(est.build(est.joint_ukf(w, MerweScaledSigmaPoints(jitter=1e-9))).filter)
    res = {
        "kf_joseph": timeit(joseph, ys, repeats=repeats),
        "kf_plain": timeit(plain, ys, repeats=repeats),
        "jkf_jitter0": timeit(j0, params, ys, repeats=repeats),
        "jkf_jitter1e-9": timeit(j9, params, ys, repeats=repeats),
    }
    us = {k: 1e6 * statistics.median(v) / K for k, v in res.items()}
    rec = {"steps": K, "repeats": repeats, "us_per_step_median": us, "raw_s": res}
    print(json.dumps(rec["us_per_step_median"], indent=1))
    if not args.no_write and not args.tiny:
        (HERE / "results").mkdir(exist_ok=True)
        (HERE / "results" / "safeguards.json").write_text(json.dumps(rec, indent=1))
        write_section(rec)
    return 0


def write_section(rec):
    path = HERE / "RESULTS.md"
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    start, end = "<!-- safeguards:start -->", "<!-- safeguards:end -->"
    u = rec["us_per_step_median"]
    body = "\n".join([
        start,
        "## Cost of the covariance safeguards (`python -m benchmarks.bench_safeguards`)",
        "",
        f"{rec['steps']} steps in one jitted `lax.scan`, r = 10, 4 sensors, median of {rec['repeats']} runs, "
        "same process (shared 2-core machine; compare the ratios).",
        "",
        "| filter step | us / step | ratio |",
        "|---|---|---|",
        f"| KF, plain `(I-KH)P` update | {u['kf_plain']:.2f} | 1 |",
        f"| KF, Joseph form + symmetrise (ours) | {u['kf_joseph']:.2f} | {u['kf_joseph'] / u['kf_plain']:.2f} |",
        f"| apROM-jKF, jitter 0 (default) | {u['jkf_jitter0']:.2f} | 1 |",
        f"| apROM-jKF, jitter 1e-9 | {u['jkf_jitter1e-9']:.2f} | {u['jkf_jitter1e-9'] / u['jkf_jitter0']:.2f} |",
        "",
        "The 10^6-step stress tests (`tests/test_reliability.py`) pass with the defaults.",
        end,
    ])
    if start in text:
        pre, rest = text.split(start, 1)
        text = pre + body + rest.split(end, 1)[1]
    else:
        text = text.rstrip() + "\n\n" + body + "\n"
    path.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
