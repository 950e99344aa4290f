"""Cylinder sweeps beyond one process: continuation, dask tasks with a worker killed mid-case, MPI cases.

The plan and argument checks run without OpenFOAM.  The OpenFOAM tests use the CI mesh: a 2-rank run of
2 time units against the serial one, and a sweep on a 2-worker LocalCluster whose continued case (Re = 99,
from the session's settled Re = 100 case, ``cylinder_ci_run``) loses its worker (SIGKILL) mid-case.
Without OpenFOAM they are skipped, except under ``CI``, where they fail (as in test_cylinder.py).
"""

from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest
from _shared import kill_a_busy_worker, require_openfoam

from dualest.errors import ConfigError
from dualest.systems import cylinder as cyl
from dualest.systems.cylinder.runs import continuation_plan

CFG = cyl.CylinderConfig.ci()


# --------------------------------------------------------------------------
# The plan and the options (no OpenFOAM)
# --------------------------------------------------------------------------


def test_continuation_plan():
    pts = [(50.0, 0.0), (60.0, 0.0), (70.0, 0.0), (80.0, 0.0), (90.0, 0.0), (100.0, 0.0)]
    assert continuation_plan(pts, None) == [None] * 6
    # one seed: a chain down from the highest Re
    assert continuation_plan(pts, 1) == [1, 2, 3, 4, 5, None]
    # two seeds (100 and 90): two interleaved chains, 100 -> 80 -> 60 and 90 -> 70 -> 50
    assert continuation_plan(pts, 2) == [2, 3, 4, 5, None, None]
    # per rotation rate: a case continues only from one of its own alpha
    assert continuation_plan([(60.0, 0.0), (100.0, 0.5), (60.0, 0.5), (100.0, 0.0)], 1) == [3, None, 1, None]
    assert continuation_plan(pts[:2], 5) == [None, None]


@pytest.mark.parametrize("kw, match", [
    ({"seeds": 0}, "seeds"), ({"seeds": 1.5}, "seeds"), ({"seeds": True}, "seeds"),
    ({"ranks": 0}, "ranks"), ({"ranks": 2.0}, "ranks"),
    ({"n_jobs": 2, "client": object()}, "not both"),
])
def test_bad_sweep_options_are_refused(tmp_path, kw, match):
    with pytest.raises(ConfigError, match=match):
        cyl.simulate_cylinder(CFG, [60.0, 80.0], tmp_path / "w", progress=False, **kw)
    assert not (tmp_path / "w").exists()  # refused before anything is written


def test_repeated_points_cannot_continue(tmp_path):
    with pytest.raises(ConfigError, match="repeated"):
        cyl.simulate_cylinder(CFG, [60.0, 60.0], tmp_path, seeds=1, progress=False)


def test_a_run_that_settles_just_before_its_end_is_too_short_not_an_error(tmp_path, monkeypatch):
    """A continued case near the shedding threshold can settle a few periods before its first run ends (measured:
    Re 52.5 from 60 settled 11.6 time units before its end): that is a run to extend (RunTooShortError with the end
    time it needs), not a failed Strouhal measurement on the little signal after it."""
    from dualest.errors import RunTooShortError
    from dualest.systems.cylinder import runs

    cfg = cyl.CylinderConfig()
    t = np.arange(1030.05, 1168.0 + 1e-9, cfg.dt)
    cl = 0.03 * np.sin(2 * np.pi * 0.127 * t) * (1 - np.exp(-(t - 1030.0) / 30.0))
    monkeypatch.setattr(runs, "lift_coefficient", lambda case: (t, cl))
    monkeypatch.setattr(runs, "settled_time", lambda *a, **k: 1156.38)
    monkeypatch.setattr(runs, "probe_velocity", lambda case: (t, np.zeros((t.size, 3, 2))))  # no crossing at all
    monkeypatch.setattr(runs, "snapshot_times", lambda case: np.arange(1030.0, 1168.0 + 1e-9, cfg.sample_interval))
    with pytest.raises(RunTooShortError, match="only 47 snapshots after the transient") as info:
        runs.postprocess_case(tmp_path, cfg, 52.5)
    assert info.value.needed_end_time == pytest.approx(1156.38 + (cfg.n_snapshots + 1) * cfg.sample_interval)


def test_continued_key_and_name():
    key = cyl.config_hash(CFG, 100.0)
    name = cyl.case_name(CFG, 99.0, 0.0, (100.0, key))
    assert name == f"Re99-from100-{cyl.continued_hash(CFG, 99.0, 0.0, key)[:8]}"
    # the run from rest keeps its name and key; another source is another case
    assert cyl.case_name(CFG, 99.0) == f"Re99-{cyl.config_hash(CFG, 99.0)[:8]}"
    assert cyl.continued_hash(CFG, 99.0, 0.0, key) != cyl.continued_hash(CFG, 99.0, 0.0, cyl.config_hash(CFG, 98.0))
    assert cyl.continued_hash(CFG, 99.0, 0.0, key) != cyl.config_hash(CFG, 99.0)


# --------------------------------------------------------------------------
# MPI (OpenFOAM)
# --------------------------------------------------------------------------


def test_two_ranks_agree_with_one(tmp_path):
    """2 time units (40 solver steps) from rest on 1 and on 2 ranks: the same times written, the lift and the
    velocity equal to the linear solvers' tolerance (they differ only by the decomposition of their
    preconditioners: measured, |dCl| 7e-4 of a start-up peak |Cl| of 10, |dU| 2e-5 of |U| 1.9)."""
    require_openfoam()
    cfg = CFG.replace(end_time=2.0)
    out = {}
    for ranks in (1, 2):
        case = cyl.make_case(cfg, 100.0, tmp_path / f"r{ranks}")
        cyl.run_case(case, cfg, ranks=ranks, progress=False)
        t, cl = cyl.lift_coefficient(case)
        times, Z = cyl.read_snapshots(case, cyl.snapshot_times(case))
        out[ranks] = t, cl, times, Z
        assert not list(case.glob("processor*"))  # left in the serial layout
    (t1, cl1, s1, Z1), (t2, cl2, s2, Z2) = out[1], out[2]
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(s1, s2)
    assert len(s1) == 8  # 0.25, ..., 2
    assert np.abs(cl1 - cl2).max() < 1e-3 * np.abs(cl1).max()
    assert np.abs(Z1 - Z2).max() < 1e-4 * np.abs(Z1).max()
    assert np.abs(Z1[-1] - Z2[-1]).max() > 0  # two runs, not one read twice
    # a parallel case continues in parallel from its reconstructed restart fields
    cyl.extend_case(tmp_path / "r2", cfg, 2.5, ranks=2, progress=False)
    assert cyl.snapshot_times(tmp_path / "r2")[-1] == 2.5 and not list((tmp_path / "r2").glob("processor*"))


# --------------------------------------------------------------------------
# A dask sweep with a worker killed mid-case (OpenFOAM)
# --------------------------------------------------------------------------


def test_a_cylinder_sweep_survives_a_killed_worker(cylinder_ci_run, cylinder_quick_cache):
    """Re 100 (the session's settled case, cached) and Re 99 continued from it, on two worker processes;
    the worker running Re 99 is killed.  Afterwards both cases are complete and valid: the rerun task
    rebuilt Re 99 from scratch (its solver died with the worker, nothing it half wrote is read)."""
    from dualest.sweep import close_client, make_client

    cfg, base = cylinder_ci_run
    workdir = cylinder_quick_cache / "cylinder"
    target = workdir / cyl.case_name(cfg, 99.0, 0.0, (100.0, base.config_hash))
    client, _ = make_client(workers=2)
    try:
        pids = client.run(os.getpid)
        result = {}
        sweep = threading.Thread(target=lambda: result.update(runs=cyl.simulate_cylinder(
            cfg, [99.0, 100.0], workdir, seeds=1, client=client, progress=False)))
        sweep.start()
        # mid-case: the continued case's solver is running (its log exists, its marker does not)
        killed = kill_a_busy_worker(client, pids, settle=1.0, ready=lambda: (target / "log.pimpleFoam").exists()
                                    and not (target / cyl.config.MARKER_NAME).exists())
        sweep.join(timeout=300)
        assert killed is not None, "no worker was ever seen holding the continued case"
        assert not sweep.is_alive()
    finally:
        close_client(client)
    run99, run100 = result["runs"]
    assert run100.cached and run100.case == base.case
    assert not run99.cached and run99.case == target
    assert run99.source == base.case.name and run99.t_start == base.end_time
    assert run99.config_hash == cyl.continued_hash(cfg, 99.0, 0.0, base.config_hash)
    marker = json.loads((target / cyl.config.MARKER_NAME).read_text())
    assert marker["source"] == base.case.name and marker["source_hash"] == base.config_hash
    assert marker["t_start"] == base.end_time
    # the marker of a run from rest is laid out as before continuation existed
    assert not {"source", "source_hash", "t_start"} & set(json.loads((base.case / cyl.config.MARKER_NAME).read_text()))
    again = cyl.load_run(target, cfg, 99.0, key=run99.config_hash)
    assert again is not None and again.settled_time == run99.settled_time
    # complete: its own transient settled after the restart, n_snapshots after it, nothing else left
    assert run99.t_start < run99.settled_time <= run99.snapshot_times[0]
    times, Z = run99.snapshots()
    assert Z.shape == (cfg.n_snapshots, 2 * cfg.n_cells) and np.all(np.isfinite(Z))
    # the kept snapshots and the restart fields at the end (unless the last is kept)
    assert cfg.n_snapshots <= len(cyl.snapshot_times(target)) <= cfg.n_snapshots + 1
    assert not list(target.glob("processor*"))
    # the flow is the Re = 99 one: nu set, shedding a little slower than at Re = 100
    from foamlib import FoamFile

    assert FoamFile(target / "constant" / "transportProperties")["nu"].value == pytest.approx(1 / 99.0, rel=1e-14)
    assert 0.98 * base.strouhal < run99.strouhal < base.strouhal


@pytest.mark.parametrize("study, message", [
    # the cylinder studies take --workers: the (bad) count reaches dualest.sweep.make_client
    ("cylinder", "workers must be a positive integer"),
    ("cylinder-2p", "workers must be a positive integer"),
    # a study whose cases are not dask tasks refuses it, naming the ones that take it
    ("cylinder-drift", "cylinder-drift runs its cases on this machine"),
])
def test_reproduce_takes_workers_for_the_cylinder_studies(tmp_path, capsys, study, message):
    from dualest.cli import main

    code = main(["reproduce", study, "--quick", "--workers", "0", "--out", str(tmp_path / "out"),
                 "--cache-dir", str(tmp_path / "cache"), "--no-figures"])
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists() and not (tmp_path / "cache" / "cylinder").exists()
