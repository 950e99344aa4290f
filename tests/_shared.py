"""Shared test helpers: optional peers, small problem builders and closed-form oracles.

Imported by test modules (``from _shared import ...``; ``tests/`` is on ``sys.path`` under
pytest's default import mode, as ``from test_numba_equivalence import ...`` in other tests relies on) and
wrapped as fixtures in ``tests/conftest.py``.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import estimators as est
from dualest.schedule import Schedule

# --------------------------------------------------------------------------- optional peers


def in_ci() -> bool:
    """CI runs with ``CI=true`` (see the workplace's CI notes)."""
    return os.environ.get("CI", "").strip().lower() == "true"


def require_openfoam() -> None:
    """Skip the test when OpenFOAM is not installed, locally; fail it in CI (``CI=true``), where the
    install script must have put it there."""
    from dualest.systems import cylinder as cyl

    if cyl.openfoam_available():
        return
    if in_ci():
        pytest.fail("CI is set but OpenFOAM is missing: " + cyl.install_hint(), pytrace=False)
    pytest.skip("OpenFOAM not installed (" + cyl.install_hint() + ")")


def require(module_name: str):
    """Import an optional peer (filterpy, dynamax, pydmd, ...): skip the test locally when it is
    missing, fail it in CI (``CI=true``), where a missing peer means a broken install step."""
    if in_ci():
        try:
            return importlib.import_module(module_name)
        except ImportError as exc:
            pytest.fail(
                f"optional test dependency {module_name!r} is not importable in CI ({exc}); "
                "install the project's 'test' extra (pip install -e '.[test]')",
                pytrace=False,
            )
    return pytest.importorskip(module_name)


# --------------------------------------------------------------------------- problem builders


def random_stable(rng, r: int, radius: float) -> np.ndarray:
    """A random ``(r, r)`` matrix with spectral radius ``radius``."""
    M = rng.standard_normal((r, r))
    return radius * M / np.max(np.abs(np.linalg.eigvals(M)))


def random_spd(rng, n: int, scale: float, floor: float = 1.0) -> np.ndarray:
    """``scale * (G G^T / n + floor I)``: a random well-conditioned SPD matrix."""
    G = rng.standard_normal((n, n))
    return scale * (G @ G.T / n + floor * np.eye(n))


def stable_kf_params(seed: int = 0, r: int = 4, m: int = 2, radius: float = 0.9, q: float = 0.05,
                     rv: float = 0.1) -> est.KFParams:
    """A random stable linear ROM ``x' = A x + w, y = H x + v`` as :class:`dualest.estimators.KFParams`
    (correlated Q and R, prior ``N(m0, P0)``)."""
    rng = np.random.default_rng(seed)
    return est.KFParams(
        A=jnp.asarray(random_stable(rng, r, radius)),
        Q=jnp.asarray(random_spd(rng, r, q)),
        H=jnp.asarray(rng.standard_normal((m, r))),
        R=jnp.asarray(random_spd(rng, m, rv)),
        m0=jnp.asarray(0.5 * rng.standard_normal(r)),
        P0=jnp.asarray(random_spd(rng, r, 1.0)),
        p=jnp.asarray(0.0),
    )


def adaptive_params(seed: int = 0, r: int = 3, m: int = 2, centers=(1.0, 1.7, 2.6, 4.0), radius: float = 0.97,
                    q: float = 0.02, rv: float = 0.01, p0: float | None = None, p_var0: float = 0.3,
                    q_p: float = 1e-3) -> est.AdaptiveParams:
    """A random polytopic ROM with ``len(centers)`` nodes as :class:`dualest.estimators.AdaptiveParams`
    (positive centers by default, so that any parameter coordinate p^a is defined)."""
    rng = np.random.default_rng(seed)
    c = np.asarray(centers, dtype=float)
    ops = np.stack([random_stable(rng, r, radius) for _ in c])
    return est.AdaptiveParams(
        operators=jnp.asarray(ops),
        centers=jnp.asarray(c),
        Q=jnp.asarray(random_spd(rng, r, q)),
        H=jnp.asarray(rng.standard_normal((m, r))),
        R=jnp.asarray(random_spd(rng, m, rv)),
        m0=jnp.asarray(0.3 * rng.standard_normal(r)),
        P0=jnp.asarray(random_spd(rng, r, 1.0, floor=0.5)),
        p0=jnp.asarray(float(np.mean(c)) if p0 is None else p0),
        p_var0=jnp.asarray(p_var0),
        q_p=jnp.asarray(q_p),
    )


def simulate_linear(A, Q, H, R, m0, P0, T: int, n_runs: int, seed: int):
    """Exact samples of ``x_0 ~ N(m0, P0)``, ``x_k = A x_{k-1} + w``, ``y_k = H x_k + v`` (k = 1..T, the
    estimators' convention: the prior is at step -1 ... here step 0, the first measurement at step 1).

    Returns ``xs (n_runs, T, r)`` (the states measured) and ``ys (n_runs, T, m)``.
    """
    A, Q, H, R, m0, P0 = (np.asarray(a, dtype=float) for a in (A, Q, H, R, m0, P0))
    rng = np.random.default_rng(seed)
    r, m = A.shape[0], H.shape[0]
    Lq, Lr, L0 = np.linalg.cholesky(Q), np.linalg.cholesky(R), np.linalg.cholesky(P0)
    x = m0 + rng.standard_normal((n_runs, r)) @ L0.T
    xs, ys = np.empty((n_runs, T, r)), np.empty((n_runs, T, m))
    for k in range(T):
        x = x @ A.T + rng.standard_normal((n_runs, r)) @ Lq.T
        xs[:, k] = x
        ys[:, k] = x @ H.T + rng.standard_normal((n_runs, m)) @ Lr.T
    return xs, ys


def feature_error_draws(system, trajectories, params, S, n_mc: int, rng) -> np.ndarray:
    """Monte Carlo draws of a lift's feature errors ``f(x + e) - f(x)``, ``e ~ N(0, S)``: for the largest feature set
    of the :class:`dualest.rom.LiftSystem` ``system`` at every training snapshot (``x = z U``) of ``trajectories``
    (``(n_traj, time, space)``, their ``params`` one per trajectory), ``n_mc`` draws each; ``(n_mc * snapshots,
    features)``."""
    shell = system.shell(np.zeros((0, trajectories.shape[2])), system.degree, system.quadratic)
    X = np.concatenate([z @ system.U for z in trajectories])
    P = np.repeat(np.asarray(params, dtype=float), trajectories.shape[1], axis=0)
    e = rng.multivariate_normal(np.zeros(len(S)), S, size=(n_mc, len(X)))
    d = shell.features(X[None] + e, P[None]) - shell.features(X, P)[None]
    return d.reshape(-1, d.shape[-1])


# --------------------------------------------------------------------------- closed forms


def unit_coordinate(p, centers, power: float = 1.0):
    """``u(p) = (h(p) - h(p_1)) / (h(p_q) - h(p_1))`` with ``h(p) = p^a`` (``log p`` for a = 0): the
    parameter coordinate scaled to [0, 1] over the nodes (increasing for every a)."""
    c = np.asarray(centers, dtype=float)
    h = (lambda v: v) if power == 1.0 else (np.log if power == 0.0 else (lambda v: np.power(v, power)))
    hp, hc = h(np.asarray(p, dtype=float)), h(c)
    return (hp - hc[0]) / (hc[-1] - hc[0]), (hc - hc[0]) / (hc[-1] - hc[0])


def closed_form_weights(p, centers, kind: str = "softmax", eps: float = 1e-2, power: float = 1.0,
                        clip: bool = True) -> np.ndarray:
    r"""The weight functions written from their definitions, in NumPy.

    softmax: :math:`w_i = \mathrm{softmax}_i\,(1 / (\epsilon + |u(p) - u(p_i)|))`, where for a = 1
    :math:`|u(p) - u(p_i)| = |p - p_i| / (p_{max} - p_{min})`; linear: the hat functions
    ``interp(u(p), u(centers), e_i)``.  ``clip`` first clips p to the nodes' range (as the
    estimators' ``A(clip(p))``).
    """
    c = np.asarray(centers, dtype=float)
    p = float(p)
    if clip:
        p = min(max(p, c[0]), c[-1])
    u, uc = unit_coordinate(p, c, power)
    if kind == "softmax":
        logits = 1.0 / (eps + np.abs(u - uc))
        e = np.exp(logits - logits.max())
        return e / e.sum()
    if kind == "linear":
        return np.array([np.interp(u, uc, row) for row in np.eye(len(c))])
    raise ValueError(kind)


def weight_kind(weights) -> tuple[str, float, float]:
    """``(kind, eps, power)`` of a :class:`dualest.rom.SoftmaxWeights` / ``LinearInterpWeights``."""
    from dualest.rom import LinearInterpWeights, SoftmaxWeights

    if isinstance(weights, SoftmaxWeights):
        return "softmax", float(weights.eps), float(weights.power)
    if isinstance(weights, LinearInterpWeights):
        return "linear", 0.0, float(weights.power)
    raise TypeError(type(weights))


def polytopic_np(params: est.AdaptiveParams, weights, p) -> np.ndarray:
    """``A(clip(p)) = sum_i w_i A_i`` with the closed-form weights."""
    kind, eps, power = weight_kind(weights)
    w = closed_form_weights(p, np.asarray(params.centers), kind, eps, power)
    return np.tensordot(w, np.asarray(params.operators), axes=1)


def kill_a_busy_worker(client, pids: dict, ready=lambda: True, timeout: float = 120.0, settle: float = 0.0):
    """SIGKILL the first dask worker seen holding a task once ``ready()`` (after ``settle`` more seconds); returns
    its address, or ``None`` if none was seen within ``timeout`` seconds.  ``pids``: ``client.run(os.getpid)``."""
    import signal
    import time

    deadline = time.time() + timeout
    while time.time() < deadline:
        busy = [w for w, tasks in client.processing().items() if tasks and w in pids]
        if busy and ready():
            time.sleep(settle)
            os.kill(pids[busy[0]], signal.SIGKILL)
            return busy[0]
        time.sleep(0.05)
    return None


# --------------------------------------------------------------------------- the cylinder's runs with a Re schedule

#: The schedules of tests/test_cylinder_schedule.py: Re 60 held for 4 time units, and a jump 60 -> 80 at 2
#: (lasting 4: given as the duration).
SCHEDULE_FLAT = Schedule([0.0, 4.0], [60.0, 60.0])
SCHEDULE_JUMP = Schedule.jump(60.0, 80.0, at=2.0)


def schedule_test_runs(workdir):
    """The runs of tests/test_cylinder_schedule.py (CI mesh, from the settled Re 60 case): ``(flat, jump)``."""
    from dualest.systems import cylinder as cyl

    cfg = cyl.CylinderConfig.ci()
    flat = cyl.simulate_cylinder_schedule(cfg, SCHEDULE_FLAT, workdir, progress=False)
    jump = cyl.simulate_cylinder_schedule(cfg, SCHEDULE_JUMP, workdir, duration=4.0, progress=False)
    return flat, jump


def cylinder_drift_quick_run(workdir):
    """The OpenFOAM runs of ``CylinderDriftStudy.quick()`` (tests/test_changes.py), as ``run_cylinder`` makes them:
    its training transients, then the test run."""
    from dualest.experiments.drift import CylinderDriftStudy, transient_runs
    from dualest.systems import cylinder as cyl

    study = CylinderDriftStudy.quick()
    transient_runs(study, workdir, n_jobs=1, progress=False)
    return cyl.simulate_cylinder_schedule(study.base.fom, study.schedule(), workdir, duration=3 * study.change,
                                          progress=False)


#: The runs with a Re schedule that the session's background thread simulates after the quick cylinder study's
#: cases (tests/conftest.py), by the test module that reads them; each test then finds its run in the cache.
SCHEDULED_CYLINDER_RUNS = {"test_changes": cylinder_drift_quick_run, "test_cylinder_schedule": schedule_test_runs}


# --------------------------------------------------------------------------- commands run in the background

ROOT = Path(__file__).resolve().parents[1]

#: Scripts whose tests check only their outcome (the benchmark smoke runs): ``name: (test module, arguments of
#: python)``; ``{out}`` is replaced by a fresh folder.  The session's background thread runs them one after the other
#: once the cylinder's runs are done (tests/conftest.py), under ``nice``, and the tests that read them run last.
BACKGROUND_COMMANDS = {
    "bench_safeguards": ("test_bench_scripts", ["-m", "benchmarks.bench_safeguards", "--tiny", "--no-write"]),
    "bench_reproduce": ("test_bench_scripts", ["-m", "benchmarks.bench_reproduce", "--quick", "--repeats", "1",
                                               "--no-write"]),
    "bench_startup": ("test_bench_scripts", ["-m", "benchmarks.bench_startup", "--repeats", "1", "--no-write"]),
    "bench_outofcore": ("test_bench_scripts", ["-m", "benchmarks.bench_outofcore", "--tiny", "--no-write"]),
    "run_all": ("test_benchmarks_smoke", ["-m", "benchmarks.run_all", "--tiny", "--out", "{out}"]),
}


def run_background_command(name: str, out: Path, timeout: float = 900.0) -> dict:
    """Run :data:`BACKGROUND_COMMANDS` ``[name]`` from the repository's root under ``nice -n 10``; returns its
    ``returncode``, ``stdout``, ``stderr``, ``out`` folder and the text of benchmarks/RESULTS.md before and after."""
    import subprocess
    import sys

    args = [a.replace("{out}", str(out)) for a in BACKGROUND_COMMANDS[name][1]]
    results = ROOT / "benchmarks" / "RESULTS.md"
    before = results.read_text() if results.exists() else None
    res = subprocess.run(["nice", "-n", "10", sys.executable, *args], capture_output=True, text=True,
                         timeout=timeout, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    after = results.read_text() if results.exists() else None
    return {"returncode": res.returncode, "stdout": res.stdout, "stderr": res.stderr, "out": out,
            "results_before": before, "results_after": after}


def cli(*args, cwd=None) -> "subprocess.CompletedProcess":
    """``dualest ARGS`` run in this process (``dualest.cli.main``), its stdout and stderr captured: for the tests of
    the CLI's refusals, which would otherwise pay a new interpreter's imports (~4 s) per call.  The commands that do
    the work, and the entry point itself, are run as real processes elsewhere (conftest's ``reproduce burgers
    --quick``, test_cli_model's fit / estimate / evaluate).  An exception other than the CLI's own exit propagates."""
    import contextlib
    import io
    import subprocess

    from dualest.cli import main

    out, err, here = io.StringIO(), io.StringIO(), os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse's refusals
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(["dualest", *map(str, args)], code, out.getvalue(), err.getvalue())
