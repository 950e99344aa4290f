"""Start-up of a library user's process: imports, loading a saved model, the first estimate.

Fits and saves a small model once (the tutorial's advection-diffusion system, r = 10, 4 sensors),
then, in fresh Python processes, times ``import dualest`` + ``dualest.model``, ``load``, the first
batch estimate (jKF, 1 stream x 600 steps, compiled engine), the first online step and the median of
the next 1000 online steps.  Target:
the first estimate within ~2 s of the imports.  The compiled kernels come from numba's disk cache
after the first process on a machine (the first process ever compiles them: also reported).

    python -m benchmarks.bench_startup [--repeats N] [--no-write]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from ._common import HERE, machine, write_section

CHILD = r"""
import time, json
t0 = time.perf_counter()
import numpy as np
import dualest
from dualest.model import load
from dualest import online
t1 = time.perf_counter()
m = load(PATH)
t2 = time.perf_counter()
e = m.run(np.zeros((1, 600, 4)), ["jkf"])
t3 = time.perf_counter()
s = online.init(m.spec("jkf"), m.params.adaptive)
s, est = online.step(s, np.zeros(4))
t4 = time.perf_counter()
ys = 0.01 * np.random.default_rng(0).standard_normal((1000, 4))
lat = []
for y in ys:
    a = time.perf_counter()
    s, est = online.step(s, y)
    lat.append(time.perf_counter() - a)
print(json.dumps({"imports_s": t1 - t0, "load_s": t2 - t1, "first_estimate_s": t3 - t2, "first_online_step_s": t4 - t3,
                  "online_step_us": 1e6 * float(np.median(lat[50:]))}))
"""


def _model(folder: Path) -> Path:
    import numpy as np

    from dualest.data import TrajectorySet
    from dualest.model import fit
    from dualest.sensors import PointSensors

    n, T = 128, 600
    x = np.arange(n) * 2 * np.pi / n
    k = np.fft.rfftfreq(n, 1.0 / n)
    f = np.fft.rfft(np.exp(-((x - np.pi) ** 2) / 0.3))
    t = 0.05 * np.arange(T)
    Z = []
    for c in (0.5, 0.7, 0.9, 1.1, 1.3, 1.5):
        lam = -1j * c * k - 0.02 * k**2
        a = 0.5 * f * (np.exp(1j * t[:, None]) / (1j - lam) + np.exp(-1j * t[:, None]) / (-1j - lam))
        Z.append(np.fft.irfft(a, n, axis=1))
    train = TrajectorySet(np.stack(Z), [0.5, 0.7, 0.9, 1.1, 1.3, 1.5], 0.05, {"x": x})
    path = folder / "model.h5"
    fit(train, 10, PointSensors((20, 51, 81, 112), n), 0.01, "recommended").save(path)
    return path


def run(repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as d:
        path = _model(Path(d))
        runs = []
        for _ in range(repeats):
            res = subprocess.run([sys.executable, "-c", CHILD.replace("PATH", repr(str(path)))], capture_output=True,
                                 text=True, timeout=600)
            if res.returncode != 0:
                raise SystemExit(res.stderr[-3000:])
            runs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    return {"machine": machine(), "repeats": repeats, "runs": runs, "median": med}


def render(rec: dict) -> str:
    m, med = rec["machine"], rec["median"]
    after = med["load_s"] + med["first_estimate_s"]
    return "\n".join([
        "## Start-up of a user's process (`python -m benchmarks.bench_startup`)",
        "",
        f"Fresh Python processes on {m['cpus']} CPUs (load average at start {m['load_average_at_start'][0]:.1f}), "
        f"median of {rec['repeats']}: a saved model (r = 10, 4 sensors) loaded and run (jKF, 600 steps, compiled "
        "engine, kernels from numba's disk cache).",
        "",
        "| imports | load | first estimate | first online step | load + first estimate (target ~2 s) | online step, "
        "median of 1000 (target < 8 us) |",
        "|---|---|---|---|---|---|",
        f"| {med['imports_s']:.2f} s | {med['load_s']:.3f} s | {med['first_estimate_s']:.3f} s | "
        f"{med['first_online_step_s'] * 1e3:.1f} ms | {after:.2f} s | {med['online_step_us']:.2f} us |",
        "",
        "The online step here is the call a user's loop makes in its own process (jKF, r = 10, m = 4). In "
        "`benchmarks.run_all` the same call is measured after the JAX cases in one process, where it "
        "is slower: see the filters table.",
    ])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    rec = run(args.repeats)
    print(json.dumps(rec["median"]))
    if not args.no_write:
        (HERE / "results").mkdir(exist_ok=True)
        (HERE / "results" / "startup.json").write_text(json.dumps(rec, indent=1))
        write_section(HERE / "RESULTS.md", "startup", render(rec))
    return 0


if __name__ == "__main__":
    sys.exit(main())
