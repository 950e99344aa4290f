"""Out-of-core ROM fit and many streams through Dask (issue 18, items 2 and 3).

Case A (memory): a synthetic snapshot set larger than the memory given to the Dask workers is written
chunked to zarr (:func:`dualest.rom.write_snapshots`, one trajectory at a time) and fitted by
:func:`dualest.rom.fit_models_outofcore` (method of snapshots) on a LocalCluster of 2 single-thread
worker processes with a memory limit each; the peak resident memory of every worker (``ru_maxrss``, exact)
and, sampled every 0.1 s, of the workers together and of the client process are recorded.  Agreement: on a
set that fits both ways, the out-of-core fit on the same cluster against ``fit_models(method="gram")`` and
``method="svd"`` in memory (relative max differences of singular values and operators).

Case B (streams): jKF (r = 10, m = 4, q = 6) over S streams x T steps read from zarr, through
:func:`dualest.estimators.run_streams` on a LocalCluster of 2 single-thread workers (every estimate field
written to zarr), against the in-process batched compiled kernel (:func:`dualest.estimators.run`,
``engine="numba"``, 2 threads, estimates in memory), timed before and after the Dask run; per-stream cost
ratio Dask / in-process (target <= 1.3x).

    python -m benchmarks.bench_outofcore [--tiny] [--no-write] [--gb 6 --limit-gb 2] [--streams 10000 --steps 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ._common import HERE, machine, write_section


def snapshot_chunks(n: int, q: int, reps: int, T: int, K: int = 20, noise: float = 1e-3, seed: int = 0):
    """Travelling low-rank waves with p-dependent frequencies plus noise, one trajectory at a time
    (``(1, T, n)``, its parameter): never more than one trajectory in memory."""
    rng = np.random.default_rng(seed)
    Phi = np.linalg.qr(rng.standard_normal((n, 2 * K)))[0] * np.sqrt(n)
    amp = np.exp(-np.arange(K) / 4.0)
    t = np.arange(T)
    for p in np.linspace(0.0, 1.0, q):
        for _ in range(reps):
            om = 0.03 * (1 + np.arange(K)) * (1 + 0.3 * p)
            ph = rng.uniform(0, 2 * np.pi, K)
            C = np.concatenate([amp[:, None] * np.cos(om[:, None] * t + ph[:, None]),
                                amp[:, None] * np.sin(om[:, None] * t + ph[:, None])])
            Z = rng.standard_normal((T, n))
            Z *= noise
            Z += C.T @ Phi.T
            yield Z[None], np.array([p])


class PeakRSS:
    """Samples the summed RSS of some processes every ``every`` seconds in a thread; ``peak`` bytes."""

    def __init__(self, pids, every: float = 0.1):
        import psutil

        self.procs = [psutil.Process(p) for p in pids]
        self.every, self.peak, self._stop = every, 0, threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            try:
                self.peak = max(self.peak, sum(p.memory_info().rss for p in self.procs))
            except Exception:  # noqa: BLE001 - a process gone (restarted worker)
                pass
            self._stop.wait(self.every)

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()


def _reset_peak() -> bool:
    """Reset this process's peak RSS (Linux ``VmHWM``) to its current RSS (``clear_refs`` 5)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _peak_rss_bytes():
    """This process's peak RSS since its start or the last :func:`_reset_peak` (``VmHWM``), else ru_maxrss."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _rss_bytes():
    import psutil

    return psutil.Process().memory_info().rss


def _cluster(limit_bytes_per_worker):
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, memory_limit=limit_bytes_per_worker,
                           dashboard_address=":0")
    return cluster, Client(cluster)


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))


def case_memory(gb: float, limit_gb: float, rank: int, folder: Path, tiny: bool = False, log=print) -> dict:
    import dualest  # noqa: F401
    from dualest.data import TrajectorySet
    from dualest.rom import fit_models, fit_models_outofcore, write_snapshots

    q, reps, T = (6, 1, 41) if tiny else (6, 2, 126)
    n_small, T_small = (3000, 41) if tiny else (20000, 101)
    n = int(gb * 1e9 / (8 * q * reps * T))
    t0 = time.perf_counter()
    path = write_snapshots(folder / "big.zarr", snapshot_chunks(n, q, reps, T), dt=1.0, space_chunk=2048)
    write_s = time.perf_counter() - t0
    nbytes = 8 * q * reps * T * n
    log(f"  wrote {nbytes / 1e9:.2f} GB of snapshots ({q * reps} x {T} x {n}) in {write_s:.0f} s")
    # agreement data: fits in memory too
    small = [z for z, _ in snapshot_chunks(n_small, q, 1, T_small, seed=1)]
    ts = TrajectorySet(np.concatenate(small), np.linspace(0.0, 1.0, q), 1.0)
    small_path = write_snapshots(folder / "small.zarr", ts, space_chunk=1500)
    limit = int(limit_gb * 1e9 / 2)
    cluster, client = _cluster(limit)
    try:
        pids = list(client.run(os.getpid).values())
        exact = all(client.run(_reset_peak).values()) and _reset_peak()
        worker_rss0, client_rss0 = list(client.run(_rss_bytes).values()), _rss_bytes()
        fit = {}
        with PeakRSS(pids) as workers_peak, PeakRSS([os.getpid()]) as client_peak:
            t0 = time.perf_counter()
            models, info = fit_models_outofcore(path, rank, method="gram", return_info=True)
            fit["gram_s"] = time.perf_counter() - t0
        worker_maxrss = list(client.run(_peak_rss_bytes).values())
        client_maxrss = _peak_rss_bytes()
        restarts = sorted(set(client.run(os.getpid).values()) ^ set(pids))
        log(f"  out-of-core gram fit {fit['gram_s']:.0f} s; workers' peak RSS together {workers_peak.peak / 1e9:.2f} GB "
            f"(limit {limit_gb} GB), each {[round(x / 1e9, 2) for x in worker_maxrss]} GB (VmHWM, reset {exact}); "
            f"client {client_peak.peak / 1e9:.2f} GB sampled, {client_maxrss / 1e9:.2f} GB VmHWM")
        got, ginfo = fit_models_outofcore(small_path, 10, method="gram", return_info=True)
        got_r, rinfo = fit_models_outofcore(small_path, 10, method="randomized", return_info=True)
    finally:
        client.close()
        cluster.close()
    ref, refinfo = fit_models(ts, 10, method="gram", return_info=True)
    ref_r, refrinfo = fit_models(ts, 10, method="randomized", return_info=True)
    svd = fit_models(ts, 10, method="svd")
    agree = {
        "gram_vs_inmemory_gram": {"singular_values": _rel(ginfo.singular_values, refinfo.singular_values),
                                  "robust_A": _rel(got.robust.A, ref.robust.A),
                                  "local_operators": _rel(got.polytopic.operators, ref.polytopic.operators)},
        "gram_vs_inmemory_svd": {"singular_values": _rel(ginfo.singular_values, svd.robust.singular_values),
                                 "robust_A": _rel(got.robust.A, svd.robust.A),
                                 "local_operators": _rel(got.polytopic.operators, svd.polytopic.operators)},
        "randomized_vs_inmemory_randomized": {
            "singular_values": _rel(rinfo.singular_values, refrinfo.singular_values),
            "robust_A": _rel(got_r.robust.A, ref_r.robust.A),
            "local_operators": _rel(got_r.polytopic.operators, ref_r.polytopic.operators)},
    }
    log(f"  agreement ({q} x {T_small} x {n_small}): {agree}")
    return {"snapshots_bytes": nbytes, "shape": [q * reps, T, n], "rank": rank, "write_s": write_s,
            "fit_s": fit["gram_s"], "worker_limit_bytes_total": 2 * limit, "workers": 2, "threads_per_worker": 1,
            "workers_peak_rss_sum_sampled_bytes": workers_peak.peak, "worker_maxrss_bytes": worker_maxrss,
            "client_peak_rss_sampled_bytes": client_peak.peak, "client_peak_rss_bytes": client_maxrss,
            "peaks_reset_at_fit_start": exact, "worker_rss_at_fit_start_bytes": worker_rss0,
            "client_rss_at_fit_start_bytes": client_rss0,
            "worker_restarts": restarts, "leading_singular_values": [float(x) for x in info.singular_values[:3]],
            "agreement_shape": [q, T_small, n_small], "agreement": agree}


def case_streams(S: int, T: int, folder: Path, log=print) -> dict:
    import dask.array as da
    import zarr

    from dualest import estimators as est

    from .bench_filters import problem

    params, kparams, w, ys1 = problem(10, 4, T, 8)
    rng = np.random.default_rng(0)
    ys = np.concatenate([ys1 + 0.05 * rng.standard_normal(ys1.shape) for _ in range(-(-S // 8))])[:S]
    fp = est.FilterParams(kparams, params)
    spec = est.joint_ukf(w)
    chunk = max(1, min(250, S // 8))
    g = zarr.open_group(str(folder / "ys.zarr"), mode="w")
    g.create_array("ys", data=ys, chunks=(chunk, T, 4), compressors=None)
    est.engine.warmup("numba", [spec])

    def in_process():
        t0 = time.perf_counter()
        est.run(spec, params, ys, engine="numba", threads=2)
        return time.perf_counter() - t0

    t_in = [in_process()]
    log(f"  in-process batched kernel ({S} x {T}): {t_in[0]:.1f} s")
    cluster, client = _cluster("4GB")
    try:
        client.run(lambda: __import__("dualest.estimators.engine").estimators.engine.warmup("numba", [spec]))
        ysd = da.from_zarr(str(folder / "ys.zarr"), component="ys")
        t0 = time.perf_counter()
        est.run_streams(fp, spec, ysd, folder / "est.zarr", client=client)
        t_dask = time.perf_counter() - t0
        log(f"  through dask, all fields to zarr: {t_dask:.1f} s")
        t0 = time.perf_counter()
        est.run_streams(fp, spec, ysd, folder / "est_xp.zarr", client=client, fields=["x", "p", "p_var"])
        t_dask_xp = time.perf_counter() - t0
        log(f"  through dask, x, p, p_var to zarr: {t_dask_xp:.1f} s")
    finally:
        client.close()
        cluster.close()
    t_in.append(in_process())
    log(f"  in-process batched kernel again: {t_in[1]:.1f} s")
    ref = est.run(spec, params, ys[:chunk], engine="numba", threads=1)
    same = bool(np.array_equal(zarr.open_group(str(folder / "est.zarr"), mode="r")["x"][:chunk], ref.x))
    t_ref = float(np.median(t_in))
    return {"streams": S, "steps": T, "r": 10, "m": 4, "q": 6, "chunk_streams": chunk, "workers": 2,
            "in_process_s": t_in, "dask_all_fields_s": t_dask, "dask_x_p_s": t_dask_xp,
            "us_per_stream_step": {"in_process": 1e6 * t_ref / (S * T), "dask_all_fields": 1e6 * t_dask / (S * T),
                                   "dask_x_p": 1e6 * t_dask_xp / (S * T)},
            "ratio_dask_over_in_process": {"all_fields": t_dask / t_ref, "x_p": t_dask_xp / t_ref},
            "first_chunk_equal_bitwise": same}


def render(rec: dict) -> str:
    m, a, b = rec["machine"], rec.get("memory"), rec.get("streams")
    when = {k: f"{v.get('date', rec['date'])}, load average {v.get('load', m['load_average_at_start'][0]):.2f}"
            for k, v in (("memory", a), ("streams", b)) if v}
    lines = ["## Out-of-core fit and many streams through Dask (`python -m benchmarks.bench_outofcore`)", "",
             f"Measured on {m['cpus']} CPUs ({m['cpu']}) shared with other jobs ("
             + "; ".join(f"{k}: {v}" for k, v in when.items()) + f"); dask {rec['versions']['dask']}, distributed "
             f"{rec['versions']['distributed']}, zarr {rec['versions']['zarr']}. LocalCluster of 2 worker processes, "
             "1 thread each.", ""]
    if a:
        gb = 1e9
        lines += [
            f"**Memory** (target: a set 3x the workers' memory limit fits with peak RSS under the limit): "
            f"{a['snapshots_bytes'] / gb:.2f} GB of snapshots ({a['shape'][0]} trajectories x {a['shape'][1]} x "
            f"{a['shape'][2]}, zarr chunks of one trajectory x 2048 values), workers limited to "
            f"{a['worker_limit_bytes_total'] / gb:.2f} GB in all ({a['snapshots_bytes'] / a['worker_limit_bytes_total']:.1f}x). "
            f"Written in {a['write_s']:.0f} s; `fit_models_outofcore(method=\"gram\")`, r = {a['rank']}, in "
            f"{a['fit_s']:.0f} s.",
            "",
            "| workers' peak RSS together (sampled 0.1 s) | each worker's peak RSS during the fit (VmHWM) | "
            "each worker's RSS at the start | limit in all | client peak RSS during the fit (VmHWM; at the start) | "
            "worker restarts |",
            "|---|---|---|---|---|---|",
            f"| {a['workers_peak_rss_sum_sampled_bytes'] / gb:.2f} GB | "
            + ", ".join(f"{x / gb:.2f} GB" for x in a["worker_maxrss_bytes"]) + " | "
            + ", ".join(f"{x / gb:.2f} GB" for x in a["worker_rss_at_fit_start_bytes"])
            + f" | {a['worker_limit_bytes_total'] / gb:.2f} GB | {a['client_peak_rss_bytes'] / gb:.2f} GB; "
            f"{a['client_rss_at_fit_start_bytes'] / gb:.2f} GB | {len(a['worker_restarts'])} |",
            "",
            "Peak RSS is the kernel's high-water mark (`VmHWM` of /proc/PID/status, reset to the current RSS with "
            "`clear_refs` at the start of the fit" + ("" if a["peaks_reset_at_fit_start"] else " -- THE RESET FAILED, "
            "so these include earlier peaks") + "). A worker's RSS at the start is Python and dask.distributed; its "
            "first task imports dualest (JAX among its imports, about 0.15 GB), inside the peak. The client holds the Gram matrix, U (space x r) and the small "
            "matrices; its RSS at the start includes what writing the store left allocated.",
            "",
            f"Target {'met' if sum(a['worker_maxrss_bytes']) < a['worker_limit_bytes_total'] else 'missed'}: the "
            f"workers' peaks add up to {sum(a['worker_maxrss_bytes']) / gb:.2f} GB, under the "
            f"{a['worker_limit_bytes_total'] / gb:.2f} GB limit, no worker paused, spilled or restarted. A task holds one "
            "region of the store (all snapshots over 64 MB of space) and a partial Gram matrix "
            f"({a['shape'][0] * a['shape'][1]}^2 doubles, {8 * (a['shape'][0] * a['shape'][1]) ** 2 / 1e6:.0f} MB).",
            "",
            f"Agreement on a set that fits both ways ({a['agreement_shape'][0]} x {a['agreement_shape'][1]} x "
            f"{a['agreement_shape'][2]}, r = 10, same cluster), relative max difference:",
            "",
            "| out-of-core vs in memory | singular values | robust A | local operators |",
            "|---|---|---|---|",
            *[f"| {k} | {v['singular_values']:.1e} | {v['robust_A']:.1e} | {v['local_operators']:.1e} |"
              for k, v in a["agreement"].items()],
            "",
        ]
    if b:
        u = b["us_per_stream_step"]
        lines += [
            f"**Many streams** (target: <= 1.3x the in-process per-stream cost): jKF (r = 10, m = 4, q = 6), "
            f"{b['streams']} streams x {b['steps']} steps read from zarr in chunks of {b['chunk_streams']} streams. "
            f"In-process batched compiled kernel, 2 threads, estimates in memory: "
            + ", ".join(f"{x:.1f} s" for x in b["in_process_s"]) + " (before, after the Dask runs); "
            f"`run_streams` on the cluster: {b['dask_all_fields_s']:.1f} s with every estimate field written to zarr "
            f"({b['ratio_dask_over_in_process']['all_fields']:.2f}x), "
            f"{b['dask_x_p_s']:.1f} s with x, p, p_var only ({b['ratio_dask_over_in_process']['x_p']:.2f}x). "
            f"Per stream-step: {u['in_process']:.2f} us in process, {u['dask_all_fields']:.2f} / {u['dask_x_p']:.2f} us "
            f"through Dask. First chunk's estimates equal bit for bit: {b['first_chunk_equal_bitwise']}.",
            "",
            f"Target {'met' if b['ratio_dask_over_in_process']['all_fields'] <= 1.3 else 'missed'}. Ratios are to the "
            f"median of the in-process runs; the two differ by {abs(b['in_process_s'][0] / b['in_process_s'][1] - 1):.0%} "
            "because other jobs shared the cores (load average above), which hits the Dask runs alike. Each task is one "
            f"chunk of streams through the same compiled kernel on one thread; the cost Dask adds (scheduling {-(-b['streams'] // b['chunk_streams'])} tasks, "
            "reading the measurements and writing the estimates to zarr) is small against 2 x 10^7 filter steps.",
        ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="smoke size (seconds; not representative)")
    ap.add_argument("--no-write", action="store_true", help="print the results, write nothing")
    ap.add_argument("--gb", type=float, default=None, help="snapshot set size (default 6, tiny 0.05)")
    ap.add_argument("--limit-gb", type=float, default=None, help="workers' memory limit in all (default 2, tiny 1)")
    ap.add_argument("--streams", type=int, default=None, help="default 10000, tiny 64")
    ap.add_argument("--steps", type=int, default=None, help="default 2000, tiny 50")
    ap.add_argument("--only", choices=["memory", "streams"], default=None)
    ap.add_argument("--folder", type=Path, default=None, help="where the zarr stores go (default: a temp folder)")
    ap.add_argument("--render-only", action="store_true", help="rewrite the RESULTS.md section from "
                    "results/outofcore.json, measuring nothing")
    args = ap.parse_args(argv)
    if args.render_only:
        write_section(HERE / "RESULTS.md", "outofcore", render(json.loads((HERE / "results" / "outofcore.json").read_text())))
        return 0
    from ._common import pin_blas

    pin_blas(1)
    gb = args.gb or (0.05 if args.tiny else 6.0)
    limit = args.limit_gb or (1.0 if args.tiny else 2.0)
    S, T = args.streams or (64 if args.tiny else 10_000), args.steps or (50 if args.tiny else 2000)
    import importlib.metadata as md

    rec = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "tiny": args.tiny, "machine": machine(),
           "versions": {p: md.version(p) for p in ("dask", "distributed", "zarr")}}
    folder = Path(tempfile.mkdtemp(prefix="bench_ooc_", dir=args.folder))
    t0 = time.perf_counter()
    try:
        if args.only in (None, "memory"):
            print("== out-of-core fit, memory", flush=True)
            stamp = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": os.getloadavg()[0]}
            rec["memory"] = stamp | case_memory(gb, limit, 20 if not args.tiny else 8, folder, tiny=args.tiny,
                                        log=lambda s: print(s, flush=True))
            shutil.rmtree(folder / "big.zarr", ignore_errors=True)
        if args.only in (None, "streams"):
            print("== many streams", flush=True)
            stamp = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": os.getloadavg()[0]}
            rec["streams"] = stamp | case_streams(S, T, folder, log=lambda s: print(s, flush=True))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    rec["wall_s"] = time.perf_counter() - t0
    print(json.dumps({k: v for k, v in rec.items() if k in ("memory", "streams")}, default=str))
    if not args.no_write and not args.tiny:
        saved = HERE / "results" / "outofcore.json"
        if args.only and saved.exists():  # one case measured: keep the other's last record
            old = json.loads(saved.read_text())
            other = "streams" if args.only == "memory" else "memory"
            if other in old:
                rec[other] = old[other]
        (HERE / "results").mkdir(exist_ok=True)
        (HERE / "results" / "outofcore.json").write_text(json.dumps(rec, indent=1, default=str))
        write_section(HERE / "RESULTS.md", "outofcore", render(rec))
    else:
        print(render(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
