"""Test-suite configuration.

* Hypothesis: one settings profile, loaded for every test, with ``derandomize=True`` (examples
  are derived from each test's source, so every ``@given`` test draws the same examples on every
  run and every machine) and ``deadline=None`` (JAX compiles on first call).  A test's own
  ``@settings(...)`` overrides only the values it names and inherits the rest from this profile.
* ``require``: a fixture for optional peers (filterpy, dynamax, pydmd): a skip locally when the
  package is missing, a failure in CI (``CI=true``).
* Fixtures wrapping the small problem builders of ``tests/_shared.py``.
* Session fixtures for the expensive runs that several test modules read: the quick cylinder
  study's OpenFOAM cases (simulated in the background from the session's start; the tests that read
  them run last), the dense quick Burgers data and one uninterrupted ``dualest reproduce burgers --quick``.
"""

from __future__ import annotations

import os
import subprocess
import sys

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


def pytest_collection_modifyitems(session, config, items):
    """The tests that read the quick cylinder study's OpenFOAM cases run last (in their own order), so that the
    cases, simulated in the background from the session's start (:func:`_cylinder_prefetch`), are ready by then."""
    uses = [_uses_cylinder_cases(item) for item in items]
    items[:] = [i for i, u in zip(items, uses) if not u] + [i for i, u in zip(items, uses) if u]


def _uses_cylinder_cases(item) -> bool:
    return bool(_CYLINDER_FIXTURES & set(getattr(item, "fixturenames", ())))


@pytest.fixture(scope="session", autouse=True)
def _cylinder_prefetch(tmp_path_factory, request):
    """The session's quick-cylinder cache folder, and a background thread that simulates the quick cylinder
    study's five cases into it (CI mesh, one OpenFOAM process at a time under ``nice -n 19``, so it takes the
    cycles the tests leave: the suite is mostly one busy process on two cores), then the runs with a Re schedule
    of the collected modules that read them (``_shared.SCHEDULED_CYLINDER_RUNS``); started at the session's
    start when OpenFOAM is installed and a collected test reads them, joined by :func:`cylinder_quick_cache`."""
    import threading
    from pathlib import Path

    from dualest.systems import cylinder as cyl

    cache = tmp_path_factory.mktemp("cylinder-quick-cache")
    state = {"cache": cache, "thread": None, "error": None}
    if cyl.openfoam_available() and any(_uses_cylinder_cases(i) for i in request.session.items):
        from dualest.experiments.cylinder import CylinderStudy

        study = CylinderStudy.quick()
        modules = {getattr(i.module, "__name__", "") for i in request.session.items if _uses_cylinder_cases(i)}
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

        state["thread"] = threading.Thread(target=simulate, name="cylinder-prefetch", daemon=True)
        state["thread"].start()
    return state


@pytest.fixture(scope="session")
def cylinder_quick_cache(_cylinder_prefetch):
    """One data cache for every test that runs the quick cylinder study's OpenFOAM cases (CI mesh), simulated
    in the background from the session's start (:func:`_cylinder_prefetch`; the cache is keyed by each case's
    config, so the tests read them)."""
    thread = _cylinder_prefetch["thread"]
    if thread is not None:
        thread.join()
        if _cylinder_prefetch["error"] is not None:
            raise _cylinder_prefetch["error"]
    return _cylinder_prefetch["cache"]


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
