"""Benchmark cases 3 and 4: ROM fitting against PyDMD, and Burgers data generation.

Case 4 (data): :func:`dualest.experiments.burgers.generate` for the whole
Burgers training set (6 parameters; the first call includes JAX compilation).

Case 3 (ROM fit): POD + robust ROM + all local DMD operators
(:func:`dualest.rom.fit_models` by the SVD of each snapshot matrix, and by one Gram matrix
with the method of snapshots ``"gram"`` and the randomized global POD) against
PyDMD's ``DMD`` doing the same work on the same data: one global
``DMD(svd_rank=r).fit(X, Y)`` on the snapshot pairs of all trajectories plus one
``DMD(svd_rank=r).fit`` per trajectory.  Two sizes: the Burgers training set
(X is 256 x 12000) and a 37680 x 2400 matrix (the Navier-Stokes size;
synthetic low-rank-plus-noise data: 6 trajectories of 401 snapshots, 40
travelling modes with p-dependent frequencies and decaying amplitudes, noise
1e-3 of the leading amplitude).  Checks: the leading DMD eigenvalues of ours
equal PyDMD's; singular values against LAPACK's SVD (``scipy.linalg.svdvals``).
"""

from __future__ import annotations

import time

import numpy as np

from ._common import fmt, interleave, stats, time_it


def synthetic_ns(n: int, q: int, T: int, K: int = 20, noise: float = 1e-3, seed: int = 0):
    from dualest.data import TrajectorySet

    rng = np.random.default_rng(seed)
    Phi = np.linalg.qr(rng.standard_normal((n, 2 * K)))[0] * np.sqrt(n)
    amp = np.exp(-np.arange(K) / 4.0)
    ps = np.linspace(0.0, 1.0, q)
    t = np.arange(T)
    Z = np.empty((q, T, n))
    for i, p in enumerate(ps):
        om = 0.03 * (1 + np.arange(K)) * (1 + 0.3 * p)
        C = np.concatenate([amp[:, None] * np.cos(om[:, None] * t), amp[:, None] * np.sin(om[:, None] * t)])
        Z[i] = C.T @ Phi.T
        Z[i] += noise * rng.standard_normal((T, n))
    return TrajectorySet(Z, ps, 1.0)


def pydmd_fit_all(Z: np.ndarray, rank: int):
    """PyDMD doing our work: one global DMD on all snapshot pairs, one DMD per trajectory."""
    import pydmd

    X = np.concatenate([z[:-1] for z in Z]).T  # (space, pairs), as PyDMD wants
    Y = np.concatenate([z[1:] for z in Z]).T
    g = pydmd.DMD(svd_rank=rank).fit(X, Y)
    loc = [pydmd.DMD(svd_rank=rank).fit(z.T) for z in Z]
    return g, loc


def leading_eig_error(ours: np.ndarray, theirs: np.ndarray, k: int) -> float:
    """Max over the ``k`` largest-magnitude eigenvalues of PyDMD of the distance to the nearest of ours."""
    theirs = theirs[np.argsort(-np.abs(theirs))][:k]
    return float(max(np.min(np.abs(ours - lam)) for lam in theirs))


def rom_case(label: str, train, rank: int, repeats: int, pydmd_repeats: int, methods, log=print,
             exact_svd: bool = True) -> dict:
    import warnings

    from dualest.rom import fit_models

    Z = np.asarray(train.snapshots)
    fns = {"fit_models[svd]": lambda: fit_models(train, rank, method="svd")}
    for m in methods:
        fns[f"fit_models[{m}]"] = (lambda m=m: fit_models(train, rank, method=m))
    ts = interleave(fns, repeats, warmup=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PyDMD warns about the condition number
        t_py = time_it(lambda: pydmd_fit_all(Z, rank), pydmd_repeats, warmup=0)
        g, loc = pydmd_fit_all(Z, rank)
    res = {k: stats(v) for k, v in ts.items()}
    res["pydmd (global + local DMDs)"] = stats(t_py)
    # accuracy: eigenvalues vs PyDMD, singular values vs LAPACK
    acc = {}
    X = np.concatenate([z[:-1] for z in Z])
    sv = None
    if exact_svd:
        import scipy.linalg

        t0 = time.perf_counter()
        sv = scipy.linalg.svdvals(X, check_finite=False)[:rank]
        acc["lapack_svdvals_s"] = time.perf_counter() - t0
    for m in ["svd"] + list(methods):
        if m == "svd":
            models = fit_models(train, rank, method="svd")
            s = models.robust.singular_values
            loc_eigs = None
        else:
            models, info = fit_models(train, rank, method=m, return_info=True)
            s = info.singular_values
            loc_eigs = info.local_dmd_eigenvalues
        eig = np.linalg.eigvals(models.robust.A)
        a = {"global_eig_max_abs_diff_vs_pydmd": leading_eig_error(eig, np.asarray(g.eigs), min(rank, 10))}
        if loc_eigs is not None:
            a["local_eig_max_abs_diff_vs_pydmd"] = max(
                leading_eig_error(loc_eigs[i], np.asarray(loc[i].eigs), min(rank, 10)) for i in range(len(loc)))
        if sv is not None:
            a["singular_value_max_rel_err_vs_lapack"] = float(np.max(np.abs(s / sv - 1)))
            a["sigma_r_over_sigma_1"] = float(sv[-1] / sv[0])
        acc[m] = a
    py = res["pydmd (global + local DMDs)"]["median"]
    ratios = {k: py / v["median"] for k, v in res.items() if not k.startswith("pydmd")}
    log(f"  {label}: " + ", ".join(f"{k} {fmt(v, ' s')}" for k, v in res.items()))
    log(f"  {label}: PyDMD / ours = " + ", ".join(f"{k} {v:.1f}x" for k, v in ratios.items()))
    log(f"  {label}: accuracy {acc}")
    return {"label": label, "shape_X": [int(X.shape[1]), int(X.shape[0])], "rank": rank, "seconds": res,
            "ratios_pydmd_over": ratios, "accuracy": acc, "pydmd_repeats": pydmd_repeats}


def data_case(tiny: bool, repeats: int, log=print):
    from dataclasses import replace

    from dualest.experiments.burgers import BurgersStudy, generate

    study = BurgersStudy()
    if tiny:
        study = replace(BurgersStudy.quick(), transient_time=1.0, n_train_snapshots=41, n_steps=20,
                        n_initial_conditions=1, test_params=(0.3,))
    params = list(study.train_params)
    out = {}
    t0 = time.perf_counter()
    data = generate(study, params)
    first = time.perf_counter() - t0
    ts = time_it(lambda: generate(study, params), repeats, warmup=0)
    out = {"n_params": len(params), "n_snapshots_simulated_per_param": study.n_transient + study.n_keep,
           "n_space": study.solver.n, "first_call_s_incl_compile": first, "seconds": stats(ts)}
    log(f"  Burgers training-set generation: first call {first:.1f} s, then {fmt(out['seconds'], ' s')}")
    train = data.window(0, study.n_train_snapshots)
    return out, train, study


def run(tiny: bool, repeats: int, log=print) -> dict:
    log("case 4: Burgers training-set generation")
    data_rec, train, study = data_case(tiny, repeats, log)
    log("case 3: ROM fit vs PyDMD")
    burg = rom_case("Burgers training set", train, study.rank, repeats, repeats, [], log)
    if tiny:
        ns_train, ns_rank, py_rep = synthetic_ns(3000, 3, 81), 10, 1
    else:
        ns_train, ns_rank, py_rep = synthetic_ns(37680, 6, 401), 20, 2
    ns = rom_case("Navier-Stokes size (synthetic)", ns_train, ns_rank, repeats, py_rep, ["gram", "randomized"], log)
    return {"data": data_rec, "rom_burgers": burg, "rom_ns": ns}
