"""Test-suite configuration.

* Hypothesis: one settings profile, loaded for every test, with ``derandomize=True`` (examples
  are derived from each test's source, so every ``@given`` test draws the same examples on every
  run and every machine) and ``deadline=None`` (JAX compiles on first call).  A test's own
  ``@settings(...)`` overrides only the values it names and inherits the rest from this profile.
* ``require``: a fixture for optional peers (filterpy, dynamax, pydmd): a skip locally when the
  package is missing, a failure in CI (``CI=true``).
* Fixtures wrapping the small problem builders of ``tests/_shared.py``.
* Session fixtures for the expensive runs that several test modules read: the quick cylinder
  study's OpenFOAM cases and the benchmark smoke runs (made by a background thread from the session's
  start; the tests that read them run last), the dense quick Burgers data and one uninterrupted
  ``dualest reproduce burgers --quick``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

# One persistent JAX compilation cache for the session, set before JAX is imported: this process and every CLI
# process a test starts (they inherit the variable, and the CLI keeps a folder given to JAX) reuse the XLA
# compiles another one has made instead of compiling the same functions again.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    import atexit
    import shutil

    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="dualest-suite-jax-")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], True)  # about 16 MB after a full run

# XLA's lowest backend optimisation level for the suite (and the CLI processes it starts): the suite compiles
# hundreds of small XLA programs and runs most of them a few times, so compiling is most of its JAX time; at
# level 0 the compiles take about 30% less (measured on the vector-parameter modules: 73 s -> 52 s, the modules'
# wall 122 s -> 107 s) and every number the tests check is the same.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import pytest
from hypothesis import settings

import _shared

settings.register_profile("dualest", derandomize=True, deadline=None)
settings.load_profile("dualest")


@pytest.fixture
def require():
    """``require("pydmd")`` -> the module; skips locally if it is missing, fails in CI."""
    return _shared.require


@pytest.fixture
def make_kf_params():
    """Builder of a random stable linear ROM with its :class:`dualest.estimators.KFParams`
    (``make_kf_params(seed, r=4, m=2, ...)``)."""
    return _shared.stable_kf_params


@pytest.fixture
def make_adaptive_params():
    """Builder of a random polytopic ROM with q nodes as :class:`dualest.estimators.AdaptiveParams`
    (``make_adaptive_params(seed, r=3, m=2, centers=(...), ...)``)."""
    return _shared.adaptive_params


_CYLINDER_FIXTURES = {"cylinder_quick_cache", "cylinder_ci_run"}


#: Modules that use neither engine's compiled kernels: they run first, while the session's background thread compiles
#: the numba kernels (:func:`_warm_numba`), so that the tests after them load the kernels instead of compiling them.
NUMBA_FREE_FIRST = ("test_burgers", "test_estimators", "test_schedule", "test_filters", "test_timestepping",
                    "test_rom_tall", "test_data_openfoam", "test_data_xarray", "test_rom", "test_atomic_writes",
                    "test_data_metrics_sensors")


def pytest_collection_modifyitems(session, config, items):
    """The modules of :data:`NUMBA_FREE_FIRST` run first; the tests that read the quick cylinder study's OpenFOAM cases
    run after the others, and the tests that read a background command's outcome run last (each group in its own
    order), so that what the session's background thread makes for them (:func:`_background`) is ready by then."""
    rank = [2 if _uses_background(i) else 1 if _uses_cylinder_cases(i) else -1 if _module(i) in NUMBA_FREE_FIRST
            else 0 for i in items]
    items[:] = [i for _, _, i in sorted(zip(rank, range(len(items)), items), key=lambda t: t[:2])]


def _uses_cylinder_cases(item) -> bool:
    return bool(_CYLINDER_FIXTURES & set(getattr(item, "fixturenames", ())))


def _uses_background(item) -> bool:
    return "background_result" in getattr(item, "fixturenames", ())


def _module(item) -> str:
    return getattr(getattr(item, "module", None), "__name__", "")


def _warm_numba():
    """Compile the compiled engine's kernels (for a parameter of one, two and any other number of components) into
    numba's disk cache, in a process of its own under ``nice -n 5``, while the main process runs the modules that do not
    use them (:data:`NUMBA_FREE_FIRST`): the tests after those load the kernels instead of compiling them."""
    code = "from dualest.estimators import numba as nb; nb.warmup(ds=(1, 2, 3))"
    subprocess.run(["nice", "-n", "5", sys.executable, "-c", code], capture_output=True, timeout=900, check=False)


@pytest.fixture(scope="session", autouse=True)
def _background(tmp_path_factory, request):
    """The session's background thread, started at its start: it uses the core the suite leaves idle (the suite is
    mostly one busy process on two cores).  First it compiles the numba kernels (:func:`_warm_numba`, when numba tests
    are collected); then, when OpenFOAM is installed and a collected test reads them, it
    simulates the quick cylinder study's five cases into the session's quick-cylinder cache (CI mesh, one OpenFOAM
    process at a time under ``nice -n 19``), then the runs with a Re schedule of the collected modules that read
    them (``_shared.SCHEDULED_CYLINDER_RUNS``); then it runs the collected modules' background commands
    (``_shared.BACKGROUND_COMMANDS``: the benchmark smoke runs, under ``nice -n 10``), after the cylinder's runs
    so that they do not delay them, and after the tests have compiled the numba kernels they load from the cache.
    :func:`cylinder_quick_cache` and :func:`background_result` wait for what they need."""
    import threading
    from pathlib import Path

    from dualest.systems import cylinder as cyl

    items = request.session.items
    cache = tmp_path_factory.mktemp("cylinder-quick-cache")
    cylinder = threading.Event()
    state = {"cache": cache, "cylinder": cylinder, "error": None, "results": {}, "done": {}}
    todo = [_warm_numba] if any(_module(i).startswith("test_numba") for i in items) else []
    if cyl.openfoam_available() and any(_uses_cylinder_cases(i) for i in items):
        from dualest.experiments.cylinder import CylinderStudy

        study = CylinderStudy.quick()
        modules = {_module(i) for i in items if _uses_cylinder_cases(i)}
        scheduled = [fn for name, fn in _shared.SCHEDULED_CYLINDER_RUNS.items() if name in modules]

        def simulate():
            try:
                workdir = Path(cache) / "cylinder"
                cyl.simulate_cylinder(study.fom, sorted(study.all_params, reverse=True), workdir, n_jobs=1,
                                      progress=False)
                for run in scheduled:  # restarted from those cases' settled Re 60
                    run(workdir)
            except BaseException as exc:  # re-raised by the first test that needs the cases
                state["error"] = exc

        todo.append(simulate)
    cylinder_done = len(todo)  # the index after which the cylinder's runs are over
    wanted = {_module(i) for i in items if _uses_background(i)}
    for name, (module, _) in _shared.BACKGROUND_COMMANDS.items():
        if module in wanted:
            state["done"][name] = threading.Event()

            def command(name=name):
                try:
                    out = tmp_path_factory.mktemp(f"background-{name}")
                    state["results"][name] = _shared.run_background_command(name, Path(out))
                except BaseException as exc:  # reported by the test that reads it
                    state["results"][name] = exc
                finally:
                    state["done"][name].set()

            todo.append(command)

    def work():
        for k, job in enumerate(todo):
            if k == cylinder_done:
                cylinder.set()
            job()
        cylinder.set()

    if cylinder_done == 0:
        cylinder.set()
    if todo:
        threading.Thread(target=work, name="suite-background", daemon=True).start()
    return state


@pytest.fixture(scope="session")
def cylinder_quick_cache(_background):
    """One data cache for every test that runs the quick cylinder study's OpenFOAM cases (CI mesh), simulated
    in the background from the session's start (:func:`_background`; the cache is keyed by each case's
    config, so the tests read them)."""
    _background["cylinder"].wait()
    if _background["error"] is not None:
        raise _background["error"]
    return _background["cache"]


@pytest.fixture
def background_result(_background):
    """``background_result(name)``: the outcome of ``_shared.BACKGROUND_COMMANDS[name]`` (a dict with
    ``returncode``, ``stdout``, ``stderr``, ``out`` and benchmarks/RESULTS.md's text before and after), run by the
    session's background thread (:func:`_background`); waits for it."""
    def result(name: str) -> dict:
        done = _background["done"].get(name)
        if done is None:
            pytest.fail(f"{name} is not a background command of a collected module (_shared.BACKGROUND_COMMANDS)")
        done.wait()
        res = _background["results"][name]
        if isinstance(res, BaseException):
            raise res
        return res

    return result


@pytest.fixture(scope="session")
def cylinder_ci_run(cylinder_quick_cache):
    """``(cfg, run)``: the CI-mesh cylinder at Re = 100 without rotation, simulated once per session
    (about 90 s of OpenFOAM) for tests/test_cylinder.py and tests/test_cylinder_rotation.py, in the session's
    quick-study cache: the quick cylinder study runs the same case (same config, same folder), so the suite
    simulates it once, in whichever test comes first; skipped without OpenFOAM locally, failed in CI."""
    from pathlib import Path

    from dualest.systems import cylinder as cyl

    _shared.require_openfoam()
    workdir = Path(cylinder_quick_cache) / "cylinder"
    cfg = cyl.CylinderConfig.ci()
    (run,) = cyl.simulate_cylinder(cfg, [100.0], workdir, progress=False)
    return cfg, run


@pytest.fixture(scope="session")
def burgers_dense_quick_cache(tmp_path_factory):
    """One data cache for the tests that run on the dense quick Burgers data (``burgers-dense --quick`` and the
    quick drift study, whose model is fitted on it): the first simulates the training runs, the others read
    them (keyed by each run's config)."""
    return tmp_path_factory.mktemp("burgers-dense-quick-cache")


@pytest.fixture(scope="session")
def burgers_quick_reproduction(tmp_path_factory):
    """One uninterrupted ``dualest reproduce burgers --quick`` (a real subprocess, figures on, its own empty
    cache), shared by the tests that read its outputs (test_cli.py) or compare another run with it
    (test_reliability.py's resumed generation).  Returns ``(base, out, cache)``."""
    base = tmp_path_factory.mktemp("burgers-quick")
    out, cache = base / "out", base / "cache"
    res = subprocess.run([sys.executable, "-m", "dualest", "reproduce", "burgers", "--quick", "--out", str(out),
                          "--cache-dir", str(cache)], capture_output=True, text=True, timeout=600,
                         env={**os.environ})
    assert res.returncode == 0, res.stderr
    return base, out, cache
