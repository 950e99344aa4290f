"""Benchmark cases 1 and 2: per-step cost of the estimators, and the joint UKF against filterpy and dynamax.

Case 1: apROM-jKF, apROM-mKF and rROM-KF at r = 10 with 4 sensors and at r = 20
with 6 sensors, 2000-step trajectories: one trajectory, 100 trajectories, and
the online step API, for the JAX path (:mod:`dualest.estimators`, ``lax.scan``
/ ``vmap`` / a jitted step per call) and the compiled path
(:mod:`dualest.fast`, :mod:`dualest.online`).

Case 5 (:func:`case_vector`, also ``python -m benchmarks.bench_filters`` alone): the compiled jKF and mKF
with a scalar p on 4 nodes against a two-component p on a 4 x 4 grid, same r and m, and the online step.

Case 2: the same joint UKF problem (apROM-jKF, r = 10) in filterpy's
``UnscentedKalmanFilter`` and in dynamax's ``unscented_kalman_filter``, side by
side in the same process, after checking that all of them compute the same
estimates.  All three hold the joint state in dualest's order ``[p; x]``
(parameter first), so that their Cholesky factors, hence their sigma points,
are the same.

The problem: q = 6 local operators (damped rotations with p-dependent
frequencies in a random orthonormal basis, like DMD operators of a periodic
flow) at p = 0, 0.2, ..., 1, the paper's softmax weights (eps = 1e-2), random
sensor matrix H, measurements simulated from the polytopic model at
p = 0.3 (between training values).  The cost per step does not depend on the
data, except through the weights.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ._common import fmt, interleave, stats

R_SIZES = ((10, 4), (20, 6))
Q_LOCAL = 6
P_TRUE = 0.3


def problem(r: int, m: int, T: int, B: int, seed: int = 0):
    import dualest  # noqa: F401
    from dualest import estimators as est
    from dualest.rom import SoftmaxWeights

    rng = np.random.default_rng(seed)
    centers = np.linspace(0.0, 1.0, Q_LOCAL)
    basis = np.linalg.qr(rng.standard_normal((r, r)))[0]
    base_freq = 0.02 * (1 + np.arange(r // 2))
    ops = []
    for p in centers:
        M = np.zeros((r, r))
        for j, f in enumerate(base_freq * (1 + 0.5 * p)):
            c, s = np.cos(f), np.sin(f)
            M[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = 0.999 * np.array([[c, -s], [s, c]])
        ops.append(basis @ M @ basis.T)
    ops = np.array(ops)
    H = rng.standard_normal((m, r)) / np.sqrt(r)
    Q = 1e-4 * np.eye(r)
    R = 0.05**2 * np.eye(m)
    w = SoftmaxWeights(1e-2)
    params = est.AdaptiveParams(ops, centers, Q, H, R, np.zeros(r), np.eye(r), np.asarray(0.5),
                                np.asarray(1 / 12), np.asarray(1e-8))
    A = np.asarray(est.polytopic_operator(params, w, P_TRUE))
    ys = np.empty((B, T, m))
    for b in range(B):
        x = rng.standard_normal(r)
        for k in range(T):
            x = A @ x + 1e-2 * rng.standard_normal(r)
            ys[b, k] = H @ x + 0.05 * rng.standard_normal(m)
    kparams = est.KFParams(ops[2], Q, H, R, np.zeros(r), np.eye(r), np.asarray(0.4))
    return params, kparams, w, ys


def flops_jkf(r: int, m: int, q: int) -> dict:
    """Floating-point operations of one joint UKF step (multiply and add counted separately).

    "naive": the JAX/filterpy form, a polytopic operator and softmax weights for each of
    the 2n + 1 sigma points, then the unscented transform over all of them.
    "restructured": the compiled kernel (:mod:`dualest.estimators.numba`, state ``[p; x]``): weights
    at 3 parameters, ``b_j = A_j m_x``, ``c_j = A_j l_0``, ``A(m_p)``, ``G = A(m_p) L_x``
    (triangular), and the unscented transform with the pairs summed in closed form.
    """
    n, N = r + 1, 2 * r + 3
    weights = q * 6  # |p - c|, /, +, 1/., exp (counted as 1), normalise: per parameter value
    update = 2 * m * n * r + 2 * m * m * r + 2 * 2 * m * m * n + 2 * n * n * m * 2 + 2 * n * m * m
    common = n**3 // 3 + n * n + update  # Cholesky of (n + lambda) P, the scaling, the Joseph update
    naive = common + N * weights + N * q * r * r * 2 + N * r * r * 2 + 2 * N * n + 2 * N * n * n
    ours = (common + 3 * weights + 3 * q * r * r * 2  # b_j, c_j, A(m_p)
            + (r * (r + 1) // 2) * r * 2 + 3 * q * r * 2  # G, the three transformed points
            + 2 * r * r * r + 2 * 3 * n * n + 6 * n)  # G G^T (full loops), 3 outer products, mean
    return {"naive": naive, "restructured": ours}


def small_matmul_rate(n: int = 10, calls: int = 20000) -> float:
    """GFlop/s of a compiled n x n matrix product (the kernels' ``matmul_into``): the practical rate."""
    from numba import njit

    from dualest.estimators.numba.linalg import matmul_into

    @njit(cache=False)
    def mm(K, A, B, C):
        for _ in range(K):
            matmul_into(A, B, C, n)  # the kernels' own small product
            B[0, 0] = C[1, 1] * 1e-3
        return C[0, 0]

    A, B, C = np.random.rand(n, n), np.random.rand(n, n), np.empty((n, n))
    mm(10, A, B, C)
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        mm(calls, A, B, C)
        best = min(best, (time.perf_counter() - t0) / calls)
    return 2 * n**3 / best / 1e9


def _online_latency(state, ys, n_calls, block):
    from dualest import online

    lat = []
    for k in range(n_calls):
        y = ys[k % len(ys)]
        t0 = time.perf_counter()
        state, e = online.step(state, y)
        if block:
            e.x.block_until_ready()
        lat.append(time.perf_counter() - t0)
    return lat


def case1(T: int, B: int, repeats: int, n_calls: int, sizes=R_SIZES, log=print) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from dualest import estimators as est
    from dualest import online
    from dualest.estimators import numba as nb

    rows = []
    for r, m in sizes:
        params, kparams, w, ys = problem(r, m, T, B)
        jys1, jysB = jnp.asarray(ys[0]), jnp.asarray(ys)
        for name, spec, p in (("apROM-jKF", est.joint_ukf(w), params), ("apROM-mKF", est.dual_ukf(w), params),
                              ("rROM-KF", est.rrom_kf(), kparams)):
            e = est.build(spec)
            prep1, prepB = est.engine.prepare(spec, p, batch=1), est.engine.prepare(spec, p, batch=B)
            ys1 = np.ascontiguousarray(ys[:1])
            jp = jax.tree_util.tree_map(jnp.asarray, p)
            f1 = jax.jit(e.filter)
            fB = jax.jit(jax.vmap(e.filter, in_axes=(None, 0)))
            t0 = time.perf_counter()
            f1.lower(jp, jys1).compile()
            fB.lower(jp, jysB).compile()
            jax_compile = time.perf_counter() - t0
            t0 = time.perf_counter()
            nb.warmup((spec.kind,))
            fast_compile = time.perf_counter() - t0
            ts = interleave(
                {
                    "jax_single": lambda: f1(jp, jys1).x.block_until_ready(),
                    "fast_single": lambda: nb.run(prep1, ys1, threads=1),
                    "jax_batch": lambda: fB(jp, jysB).x.block_until_ready(),
                    "fast_batch_2threads": lambda: nb.run(prepB, ys, threads=2),
                    "fast_batch_1thread": lambda: nb.run(prepB, ys, threads=1),
                },
                repeats,
            )
            lat = {"jax_online": [], "fast_online": []}
            for _ in range(2):  # alternate blocks of calls
                lat["jax_online"] += _online_latency(online.init(spec, jp, engine="jax"), ys[0], n_calls, True)
                lat["fast_online"] += _online_latency(online.init(spec, p, engine="numba"), ys[0], n_calls, False)
            for blk in lat.values():
                del blk[: min(5, len(blk) // 4)]  # first calls of a block: dispatch caches warming
            row = {
                "estimator": name, "r": r, "m": m, "T": T, "B": B,
                "compile_s": {"jax_single_and_batch": jax_compile, "fast_numba_load_or_compile": fast_compile},
                "us_per_step": {
                    "jax_single": stats(ts["jax_single"], 1e6 / T),
                    "fast_single": stats(ts["fast_single"], 1e6 / T),
                },
                "us_per_trajectory_step": {
                    k: stats(ts[k], 1e6 / (T * B)) for k in ("jax_batch", "fast_batch_2threads", "fast_batch_1thread")
                },
                "us_per_online_call": {k: stats(v, 1e6) for k, v in lat.items()},
            }
            rows.append(row)
            log(f"  {name} r={r}: jax {fmt(row['us_per_step']['jax_single'])} us/step, "
                f"fast {fmt(row['us_per_step']['fast_single'])}, batch fast "
                f"{fmt(row['us_per_trajectory_step']['fast_batch_2threads'])}, online fast "
                f"{fmt(row['us_per_online_call']['fast_online'])} us/call, jax "
                f"{fmt(row['us_per_online_call']['jax_online'])}")
    return rows


# --------------------------------------------------------------------------- case 2: peers


def filterpy_jkf(params, w, ys):
    """apROM-jKF in filterpy: state [p; x], same f (p; A(clip p) x), same Merwe points, h = [0 H], clip after update."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    ops, centers = np.asarray(params.operators), np.asarray(params.centers)
    r, m = ops.shape[1], np.shape(params.H)[0]
    lo, hi, dp = centers[0], centers[-1], centers[-1] - centers[0]

    def weights(p):
        p = min(max(p, lo), hi)
        logit = 1.0 / (w.eps + np.abs(p - centers) / dp)
        e = np.exp(logit - logit.max())
        return e / e.sum()

    def fx(s, dt):
        return np.concatenate([s[:1], np.tensordot(weights(s[0]), ops, 1) @ s[1:]])

    Hj = np.hstack([np.zeros((m, 1)), np.asarray(params.H)])

    def hx(s):
        return Hj @ s

    ukf = UnscentedKalmanFilter(r + 1, m, 1.0, hx, fx, MerweScaledSigmaPoints(r + 1, 1.0, 2.0, 0.0))
    ukf.x = np.r_[float(params.p0), np.asarray(params.m0)]
    ukf.P = np.zeros((r + 1, r + 1))
    ukf.P[0, 0] = float(params.p_var0)
    ukf.P[1:, 1:] = params.P0
    ukf.Q = np.zeros((r + 1, r + 1))
    ukf.Q[0, 0] = float(params.q_p)
    ukf.Q[1:, 1:] = params.Q
    ukf.R = np.asarray(params.R)
    xs = np.empty((len(ys), r + 1))
    for k, y in enumerate(ys):
        ukf.predict()
        ukf.update(y)
        ukf.x[0] = min(max(ukf.x[0], lo), hi)  # the clip rule
        xs[k] = ukf.x
    return xs  # (time, r + 1): [p, x]


def dynamax_jkf(params, w):
    """apROM-jKF in dynamax (state [p; x]): returns a jitted ``ys -> filtered means``.

    dynamax conditions on y_0 first (its initial belief is the *predicted* one at
    step 0), so it is given our prior pushed through one UKF predict; it cannot
    clip the posterior mean, so the comparison problem keeps p inside the range.
    """
    import jax
    import jax.numpy as jnp

    prev = jax.config.jax_default_matmul_precision
    from dynamax.nonlinear_gaussian_ssm import ParamsNLGSSM, UKFHyperParams, unscented_kalman_filter

    # dynamax sets jax_default_matmul_precision = "float32" at import (a process-wide setting);
    # restore the previous value so the other JAX timings of this process are unaffected.
    jax.config.update("jax_default_matmul_precision", prev)
    from dualest import estimators as est
    from dualest.filters.kalman import Gaussian
    from dualest.filters.unscented import MerweScaledSigmaPoints, ukf_predict

    jp = jax.tree_util.tree_map(jnp.asarray, params)
    r = jp.m0.shape[0]

    def f(s):
        return jnp.concatenate([s[:1], est.polytopic_operator(jp, w, s[0]) @ s[1:]])

    Qj = jnp.zeros((r + 1, r + 1)).at[0, 0].set(jp.q_p).at[1:, 1:].set(jp.Q)
    prior = est.jkf_init(jp).belief  # [p; x]
    pred0 = ukf_predict(prior, f, Qj, MerweScaledSigmaPoints())
    Hj = jnp.concatenate([jnp.zeros((jp.H.shape[0], 1)), jp.H], axis=1)
    dparams = ParamsNLGSSM(pred0.mean, pred0.cov, f, Qj, lambda s: Hj @ s, jp.R)
    hyper = UKFHyperParams(alpha=1.0, beta=2.0, kappa=0.0)
    fn = jax.jit(lambda ys: unscented_kalman_filter(dparams, ys, hyper, output_fields=["filtered_means"]).filtered_means)
    return fn


def case2(T: int, B: int, repeats: int, log=print) -> dict:
    import jax
    import jax.numpy as jnp

    from dualest import estimators as est
    from dualest.estimators import numba as nb

    r, m = R_SIZES[0]
    params, _, w, ys = problem(r, m, T, B)
    spec = est.joint_ukf(w)
    e = est.build(spec)
    prep1, prepB = est.engine.prepare(spec, params, batch=1), est.engine.prepare(spec, params, batch=B)
    ys1 = np.ascontiguousarray(ys[:1])
    jp = jax.tree_util.tree_map(jnp.asarray, params)
    f1 = jax.jit(e.filter)
    t0 = time.perf_counter()
    dyn = dynamax_jkf(params, w)
    dyn(jnp.asarray(ys[0])).block_until_ready()
    dyn_compile = time.perf_counter() - t0
    f1(jp, jnp.asarray(ys[0])).x.block_until_ready()
    nb.warmup(("jkf",))
    # Same estimates?
    ours = jax.tree_util.tree_map(lambda a: a[0], nb.run(prep1, ys1, threads=1).estimates)
    ref = f1(jp, jnp.asarray(ys[0]))
    fp_x = filterpy_jkf(params, w, ys[0])
    dx = np.asarray(dyn(jnp.asarray(ys[0])))
    lo, hi = float(params.centers[0]), float(params.centers[-1])
    agree = {
        "clip_active_in_ours": bool(np.any((ours.p <= lo) | (ours.p >= hi))),
        "max_abs_x_fast_vs_jax": float(np.abs(ours.x - np.asarray(ref.x)).max()),
        "max_abs_x_fast_vs_filterpy": float(np.abs(ours.x - fp_x[:, 1:]).max()),
        "max_abs_p_fast_vs_filterpy": float(np.abs(ours.p - fp_x[:, 0]).max()),
        "max_abs_x_fast_vs_dynamax": float(np.abs(ours.x - dx[:, 1:]).max()),
        "max_abs_p_fast_vs_dynamax": float(np.abs(ours.p - dx[:, 0]).max()),
        "x_scale": float(np.abs(ours.x).max()),
    }
    log(f"  agreement: {agree}")
    jy1 = jnp.asarray(ys[0])
    ts = interleave(
        {
            "filterpy": lambda: filterpy_jkf(params, w, ys[0]),
            "dynamax": lambda: dyn(jy1).block_until_ready(),
            "dualest_jax": lambda: f1(jp, jy1).x.block_until_ready(),
            "dualest_fast": lambda: nb.run(prep1, ys1, threads=1),
            "dualest_fast_batch": lambda: nb.run(prepB, ys, threads=2),
        },
        repeats,
    )
    per = {k: stats(v, 1e6 / T) for k, v in ts.items() if k != "dualest_fast_batch"}
    per["dualest_fast_batch_per_trajectory_step"] = stats(ts["dualest_fast_batch"], 1e6 / (T * B))
    fp = per["filterpy"]["median"]
    ratios = {
        "filterpy / dualest_fast (single)": fp / per["dualest_fast"]["median"],
        "filterpy / dualest_fast (batched, per trajectory-step)": fp / per["dualest_fast_batch_per_trajectory_step"]["median"],
        "dynamax / dualest_fast (single)": per["dynamax"]["median"] / per["dualest_fast"]["median"],
        "filterpy / dualest_jax (single)": fp / per["dualest_jax"]["median"],
        "dynamax / dualest_jax (single)": per["dynamax"]["median"] / per["dualest_jax"]["median"],
        "filterpy / dynamax": fp / per["dynamax"]["median"],
    }
    log(f"  peers us/step: " + ", ".join(f"{k} {fmt(v)}" for k, v in per.items()))
    return {"r": r, "m": m, "T": T, "B": B, "us_per_step": per, "ratios": ratios, "agreement": agree,
            "dynamax_compile_s": dyn_compile}


def run(tiny: bool, repeats: int, log=print) -> dict:
    T, B, n_calls = (60, 4, 30) if tiny else (2000, 100, 1000)
    log("case 1: per-step cost (JAX path vs compiled path)")
    c1 = case1(T, B, repeats, n_calls, sizes=R_SIZES[:1] if tiny else R_SIZES, log=log)
    log("case 2: joint UKF vs filterpy and dynamax")
    c2 = case2(T, B, repeats, log=log)
    r, m = R_SIZES[0]
    rate = small_matmul_rate(10)
    log("case 5: a vector parameter (compiled, d = 1 vs d = 2)")
    c5 = case_vector(T, repeats, n_calls, log=log)
    rec = {"case1": c1, "case2": c2, "vector": c5, "flops_jkf_r10": flops_jkf(r, m, Q_LOCAL),
           "flops_jkf_r20": flops_jkf(R_SIZES[1][0], R_SIZES[1][1], Q_LOCAL), "small_matmul_gflops_r10": rate}
    return rec


# --------------------------------------------------------------------------- case 5: a vector parameter

def vector_problem(d: int, nodes: int = 4, r: int = 10, m: int = 4, T: int = 2000, seed: int = 0):
    """Case 1's kind of problem with a parameter of ``d`` components: a damped rotation per pair of modes
    whose frequency grows with one component (component ``j`` drives the pairs ``j, j + d, ...``), nodes on
    the tensor grid of ``nodes`` values in [0, 1] per component (lexicographic order), measurements
    simulated at p = 0.3 in every component (between nodes).  Returns ``params, ys (1, T, m)``."""
    from dualest import estimators as est
    from dualest.rom import LinearInterpWeights

    rng = np.random.default_rng(seed)
    axis = np.linspace(0.0, 1.0, nodes)
    grid = np.array(np.meshgrid(*([axis] * d), indexing="ij")).reshape(d, -1).T
    basis = np.linalg.qr(rng.standard_normal((r, r)))[0]
    base_freq = 0.02 * (1 + np.arange(r // 2))
    ops = []
    for c in grid:
        M = np.zeros((r, r))
        for j, f in enumerate(base_freq):
            a = f * (1 + 0.5 * c[j % d])
            M[2 * j:2 * j + 2, 2 * j:2 * j + 2] = 0.999 * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        ops.append(basis @ M @ basis.T)
    ops = np.array(ops)
    H = rng.standard_normal((m, r)) / np.sqrt(r)
    one = (lambda v: np.full(d, v)) if d > 1 else (lambda v: np.asarray(v))
    params = est.AdaptiveParams(ops, grid if d > 1 else axis, 1e-4 * np.eye(r), H, 0.05**2 * np.eye(m), np.zeros(r),
                                np.eye(r), one(0.5), one(1 / 12), one(1e-8))
    A = np.asarray(est.polytopic_operator(params, LinearInterpWeights(), one(0.3)))
    ys = np.empty((1, T, m))
    x = rng.standard_normal(r)
    for k in range(T):
        x = A @ x + 1e-2 * rng.standard_normal(r)
        ys[0, k] = H @ x + 0.05 * rng.standard_normal(m)
    return params, ys


# (d, nodes per component): a scalar p on 4 and on 16 nodes, a two-component p on a 4 x 4 grid
VECTOR_CASES = {"d=1, 4 nodes": (1, 4), "d=1, 16 nodes": (1, 16), "d=2, 4 x 4 grid": (2, 4)}


def case_vector(T: int, repeats: int, n_calls: int, log=print) -> dict:
    """Compiled per-step cost (one trajectory, one thread) of the apROM-jKF and apROM-mKF at r = 10, m = 4 for the
    problems of :data:`VECTOR_CASES` (softmax and multilinear weights), all interleaved in one run; and the online
    step at d = 2 and d = 1 (4 nodes), interleaved by blocks."""
    from dualest import estimators as est
    from dualest import online
    from dualest.estimators import numba as nb
    from dualest.rom import LinearInterpWeights, SoftmaxWeights

    probs = {k: vector_problem(d, nodes, T=T) for k, (d, nodes) in VECTOR_CASES.items()}
    nb.warmup(("jkf", "mkf"), ds=(1, 2))  # the kernels of each class of d
    fns, preps = {}, {}
    for wname, wf in (("softmax", SoftmaxWeights(1e-2)), ("linear", LinearInterpWeights())):
        for name, spec in (("apROM-jKF", est.joint_ukf(wf)), ("apROM-mKF", est.dual_ukf(wf))):
            for case, (params, ys) in probs.items():
                key = f"{name} | {wname} | {case}"
                prep = est.engine.prepare(spec, params, batch=1)
                fns[key] = (lambda prep=prep, ys=ys: nb.run(prep, ys, threads=1))
                preps[key] = (spec, params, ys)
    ts = interleave(fns, repeats)
    per = {k: stats(v, 1e6 / T) for k, v in ts.items()}
    ratios = {}
    d2, d1, d1q = VECTOR_CASES
    for wname in ("softmax", "linear"):
        for name in ("apROM-jKF", "apROM-mKF"):
            a, aq, b = (per[f"{name} | {wname} | {c}"] for c in (d2, d1, d1q))
            ratios[f"{name} | {wname}"] = {"vs 4 nodes": b["median"] / a["median"],
                                           "vs 16 nodes": b["median"] / aq["median"]}
            log(f"  {name} {wname}: {fmt(a)} / {fmt(aq)} / {fmt(b)} us/step, ratios {ratios[f'{name} | {wname}']}")
    lat = {}
    for _ in range(2):  # alternate blocks of calls
        for key in (f"apROM-jKF | softmax | {d1q}", f"apROM-mKF | softmax | {d1q}", f"apROM-jKF | softmax | {d2}",
                    f"apROM-mKF | softmax | {d2}"):
            spec, params, ys = preps[key]
            blk = _online_latency(online.init(spec, params, engine="numba"), ys[0], n_calls, False)
            lat.setdefault(key, []).extend(blk[min(5, len(blk) // 4):])
    online_us = {k: stats(v, 1e6) for k, v in lat.items()}
    for k, v in online_us.items():
        log(f"  online {k}: {fmt(v)} us/call")
    return {"r": 10, "m": 4, "T": T, "cases": list(VECTOR_CASES), "us_per_step": per, "ratio_d2": ratios,
            "us_per_online_call": online_us}


_COLD = """
import os, resource, sys, time
sys.path.insert(0, {root!r})
import dualest
from dualest import estimators as est
from dualest.rom import SoftmaxWeights
from benchmarks.bench_filters import vector_problem
params, ys = vector_problem({d}, 4, T=50)
spec = est.joint_ukf(SoftmaxWeights()) if {kind!r} == "jkf" else est.dual_ukf(SoftmaxWeights())
r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
est.engine.run(spec, params, ys, engine="numba", threads=1)
t1, r1 = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF)
print(t1 - t0, r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
"""


def cold_compile(kinds=("jkf", "mkf"), ds=(1, 2), log=print) -> dict:
    """Seconds (wall and CPU) of the first compiled run of the apROM-jKF / apROM-mKF (softmax weights, paper
    options) through :func:`dualest.estimators.engine.run` for a parameter of each of ``ds`` components, each
    in a new process with an empty numba cache (``NUMBA_CACHE_DIR``): what a first use compiles."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    root = str(Path(__file__).resolve().parent.parent)
    out = {}
    for kind in kinds:
        for d in ds:
            with tempfile.TemporaryDirectory() as cache:
                env = dict(os.environ, NUMBA_CACHE_DIR=cache)
                res = subprocess.run([sys.executable, "-c", _COLD.format(root=root, d=d, kind=kind)], env=env,
                                     capture_output=True, text=True, check=True)
            wall, cpu = (float(v) for v in res.stdout.split()[-2:])
            out[f"{kind} d={d}"] = {"wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0]}
            log(f"  cold compile {kind} d={d}: {wall:.1f} s wall, {cpu:.1f} s CPU")
    return out


def _verdict(ratios: dict) -> str:
    """The target's verdict per weight function, at as many nodes per component (4): the recommended preset's
    multilinear weights (``linear``) and the paper's softmax."""
    def part(wname):
        r = {k.split(" | ")[0]: v["vs 4 nodes"] for k, v in ratios.items() if k.endswith(" | " + wname)}
        ok = all(x <= 1.5 for x in r.values())
        return ("met" if ok else "not met") + " (" + ", ".join(f"{k} {x:.2f}x" for k, x in r.items()) + ")"
    return (f"Target with the recommended preset's weights (multilinear, which the vector studies run on; the filters "
            f"with the paper's options as above): "
            f"{part('linear')}. The paper preset's softmax weights: {part('softmax')}: every one of the 4 x 4 nodes "
            "carries a weight, so the node terms are 4x those at d = 1 (below).")


def render_vector(v: dict, date: str = "") -> str:
    """The RESULTS.md section of :func:`case_vector`."""
    c41, c161, c2 = v["cases"]
    lines = [
        "## Vector parameter: compiled per-step cost at d = 1 and d = 2 (case 5)",
        "",
        f"`bench_filters.case_vector`{' (' + date + ')' if date else ''}: apROM-jKF and apROM-mKF (paper options), "
        f"r = {v['r']}, m = {v['m']}, one trajectory of T = {v['T']} steps on one thread, `bench_filters.vector_problem` "
        "(damped rotations whose frequencies grow with the components, nodes evenly spaced in [0, 1] per component). "
        "All cases interleaved in one run; `median (min-max)` microseconds per step. The issue's target: d = 2 at "
        "most 1.5x d = 1.",
        "",
        _verdict(v["ratio_d2"]),
        "",
        f"| estimator | weights | {c41} | {c161} | {c2} | d = 2 / d = 1, 4 nodes | d = 2 / d = 1, 16 nodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, rat in v["ratio_d2"].items():
        name, wname = key.split(" | ")
        cells = [fmt(v["us_per_step"][f"{key} | {c}"]) for c in (c41, c161, c2)]
        lines.append(f"| {name} | {wname} | {' | '.join(cells)} | {rat['vs 4 nodes']:.2f} | {rat['vs 16 nodes']:.2f} |")
    lines += ["", "Online step (`dualest.online.step`, compiled, softmax weights, per call; target < 20 us at d = 2): "
              + "; ".join(f"{k.replace(' | softmax | ', ', ')} {fmt(s)} us" for k, s in v["us_per_online_call"].items())
              + ".",
              "",
              "Where the cost goes: at as many nodes, d = 2 over d = 1 is the second component itself (joint state "
              "n = r + 2, weights at 5 parameter values instead of 3, the terms c_ij = A_j l_i for two columns; the "
              "mKF a 2-dimensional parameter UKF with 5 sigma points); from 4 to 16 nodes the q r^2 terms (b_j = A_j m_x, "
              "A(m_p), c_ij; the mKF's H A_j x) grow 4x with softmax weights, where every node has a weight, and hardly "
              "with multilinear ones, whose nodes with zero weight at every sigma point are skipped (2^d of them are "
              "active: 2 at d = 1, 4 at d = 2). So the softmax's d = 2 / d = 1 at 4 nodes is mostly the 4x nodes: the "
              "jKF's transition is (d + 2) q r^2 multiply-adds, 1200 at d = 1, q = 4 and 6400 at d = 2, q = 16. The "
              "kernels are compiled per class of d (d = 1 and d = 2 with d a constant, any other d generic): the d = 2 "
              "class runs the jKF about a fifth faster than the generic kernel that d = 2 ran on before (same "
              "arithmetic, the loops over the components unrolled)."]
    if v.get("cold_compile"):
        lines += ["", "Cold compile (`bench_filters.cold_compile`, `--cold`): the first `engine.run` in a new process with "
                  "an empty numba cache, which compiles the kernels of its class of d only (d = 1, d = 2, any other): "
                  + "; ".join(f"{k} {c['wall_s']:.1f} s wall, {c['cpu_s']:.1f} s CPU" for k, c in v["cold_compile"].items())
                  + "."]
    return "\n".join(lines)


def _section(rec: dict) -> str:
    m = rec["machine"]
    return render_vector(rec["vector"], rec["date"]) + (
        f"\n\nMeasured by `python -m benchmarks.bench_filters` on {m['cpus']} CPUs ({m['cpu']}); 1-minute load "
        f"average at start / end: {m['load_average_at_start'][0]:.1f} / {rec['load_average_at_end'][0]:.1f} (other "
        "jobs shared the cores when it is above ~1: compare the ratios, measured side by side).")


if __name__ == "__main__":
    import argparse
    import json
    import sys
    from pathlib import Path

    from ._common import HERE, machine, pin_blas, write_json, write_section

    ap = argparse.ArgumentParser(description="case 5 alone: the compiled filters with a vector parameter")
    ap.add_argument("--tiny", action="store_true", help="smoke size, writes nothing")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--cold", action="store_true", help="also time the cold compile (new processes, empty caches)")
    ap.add_argument("--render-only", type=Path, default=None, metavar="JSON",
                    help="rewrite the RESULTS.md section from a saved results/vector_p.json, measuring nothing")
    args = ap.parse_args()
    if args.render_only is not None:
        write_section(HERE / "RESULTS.md", "perf_vector", _section(json.loads(args.render_only.read_text())))
        sys.exit(0)
    pin_blas(1)
    import dualest  # noqa: F401

    rec = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": machine()}
    rec["vector"] = case_vector(200 if args.tiny else 2000, 2 if args.tiny else args.repeats, 50 if args.tiny else 1000)
    if args.cold:
        rec["vector"]["cold_compile"] = cold_compile()
    rec["load_average_at_end"] = os.getloadavg()
    body = _section(rec)
    print(body)
    if not args.tiny:
        write_json(HERE / "results", "vector_p.json", rec)
        write_section(HERE / "RESULTS.md", "perf_vector", body)
    sys.exit(0)
