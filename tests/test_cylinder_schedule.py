"""Cylinder runs whose Reynolds number follows a piecewise-constant schedule (simulate_cylinder_schedule).

The schedule checks run without OpenFOAM.  The runs use the CI mesh and start from its settled
Re = 60 case in the session's quick-study cache (the quick cylinder study needs that case too, so
the suite runs it once); each scheduled run lasts 4 time units.  Without OpenFOAM they are
skipped, except under ``CI``, where they fail (as in test_cylinder.py).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from _shared import SCHEDULE_FLAT, SCHEDULE_JUMP, require_openfoam, schedule_test_runs

from dualest.errors import ConfigError
from dualest.schedule import Schedule
from dualest.systems import cylinder as cyl
from dualest.systems.cylinder import scheduled

CFG = cyl.CylinderConfig.ci()
FLAT, JUMP = SCHEDULE_FLAT, SCHEDULE_JUMP  # JUMP lasts 4: given as duration
N = round(4.0 / CFG.sample_interval)


# --------------------------------------------------------------------------
# Schedules (no OpenFOAM)
# --------------------------------------------------------------------------


def test_segments_of_a_schedule():
    s = Schedule([0, 30, 30, 60, 60, 90], [60, 60, 80, 80, 60, 60])
    assert cyl.schedule_segments(s, CFG) == (60.0, [(0.0, 30.0, 60.0), (30.0, 60.0, 80.0), (60.0, 90.0, 60.0)])
    # a "jump" to the same value is no change; a jump at 0 starts from the value before it
    assert cyl.schedule_segments(Schedule([0, 2, 2, 4], [60, 60, 60, 60]), CFG) == (60.0, [(0.0, 4.0, 60.0)])
    assert cyl.schedule_segments(Schedule.jump(60, 80, 0.0), CFG, 4.0) == (60.0, [(0.0, 4.0, 80.0)])
    # a duration cuts the schedule; changes after it do not matter
    assert cyl.schedule_segments(JUMP, CFG, 1.0) == (60.0, [(0.0, 1.0, 60.0)])


@pytest.mark.parametrize("schedule, duration, match", [
    (Schedule([0, 4], [60, 80]), None, "piecewise-constant.*ramp"),
    (Schedule.ramp(60, 5.0, 1.0, 3.0), 4.0, "piecewise-constant.*ramp"),
    (Schedule([0, 2, 2, 4], [60, 60, 0, 0]), None, "Re must be positive"),
    (Schedule([0, 4], [-60, -60]), None, "Re must be positive"),
    (Schedule([0, 0.2], [60, 60]), None, "shorter than one sample interval"),
    (Schedule.constant(60), None, "shorter than one sample interval"),
    (Schedule.jump(60, 80, 1.01), 4.0, "not a multiple of the solver step"),
    (FLAT, 4.02, "multiple of the solver step"),
    (Schedule([-1, 4], [60, 60]), None, "times >= 0"),
])
def test_bad_schedules_are_refused(tmp_path, schedule, duration, match):
    with pytest.raises(ConfigError, match=match):
        cyl.simulate_cylinder_schedule(CFG, schedule, tmp_path, duration=duration, progress=False)
    assert not any(tmp_path.iterdir())  # refused before anything is written


# --------------------------------------------------------------------------
# Runs with OpenFOAM (CI mesh)
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(cylinder_quick_cache):
    require_openfoam()
    workdir = cylinder_quick_cache / "cylinder"
    flat, jump = schedule_test_runs(workdir)  # simulated in the session's background thread (conftest.py)
    return workdir, flat, jump


def test_no_change_reproduces_extend_case(runs, tmp_path):
    _, flat, _ = runs
    assert flat.segments == ((0.0, 4.0, 60.0),)
    ref = tmp_path / "ref"
    shutil.copytree(flat.base_case, ref)
    cyl.extend_case(ref, CFG, flat.t_start + 4.0, progress=False)
    _, Z_ref = cyl.read_snapshots(ref, flat.foam_times)
    times, Z = flat.snapshots()
    assert Z.shape == (N, 2 * CFG.n_cells)
    np.testing.assert_allclose(Z, Z_ref, rtol=0, atol=1e-12)
    # the first snapshot is the base case's last state
    _, Z0 = cyl.read_snapshots(flat.base_case, [flat.t_start])
    np.testing.assert_array_equal(Z[0], Z0[0])


def test_jump_changes_the_flow_and_nu(runs):
    _, flat, jump = runs
    from foamlib import FoamFile

    times, Zj = jump.snapshots()
    _, Zf = flat.snapshots()
    before = times <= 2.0 + 1e-9
    np.testing.assert_array_equal(Zj[before], Zf[before])  # same run until the jump
    diff = np.abs(Zj[~before] - Zf[~before]).max(axis=1)
    assert np.all(diff > 1e-3)  # and apart after it
    nu = FoamFile(jump.case / "constant" / "transportProperties")["nu"]
    assert nu.value == pytest.approx(1 / 80.0, rel=1e-14)


def test_true_Re_series_and_trajectory_set(runs):
    _, _, jump = runs
    np.testing.assert_allclose(jump.times, CFG.sample_interval * np.arange(N), atol=1e-12)
    np.testing.assert_array_equal(jump.Re_series, JUMP(jump.times))
    assert jump.Re_series[7] == 60.0 and jump.Re_series[8] == 80.0  # right-continuous at t = 2
    ts = jump.trajectory_set()
    assert ts.snapshots.shape == (1, N, 2 * CFG.n_cells)
    assert ts.params[0] == 60.0 and ts.varying[0]
    np.testing.assert_array_equal(ts.param_series[0], jump.Re_series)
    assert ts.dt == CFG.sample_interval and ts.t0[0] == 0.0
    np.testing.assert_array_equal(ts.coords["cell_centres"], jump.cell_centres())
    # only the kept snapshots (and 0 and the restart fields at the end) remain
    assert len(cyl.snapshot_times(jump.case)) == N + 1


def test_rerun_is_served_from_the_cache(runs, monkeypatch):
    workdir, _, jump = runs

    def no_openfoam(*args, **kwargs):
        raise AssertionError("OpenFOAM must not run for a cached schedule")

    monkeypatch.setattr(scheduled, "extend_case", no_openfoam)
    monkeypatch.setattr(scheduled, "simulate_cylinder", no_openfoam)
    monkeypatch.setenv("PATH", "/nonexistent")
    # the same schedule written another way is the same run
    again = cyl.simulate_cylinder_schedule(CFG, Schedule([0, 2, 2, 4], [60, 60, 80, 80]), workdir,
                                           progress=False)
    assert again.cached and again.case == jump.case and again.base_case == jump.base_case
    np.testing.assert_array_equal(again.Re_series, jump.Re_series)
    assert again.segments == jump.segments


def test_interrupted_run_is_rebuilt(runs):
    workdir, _, jump = runs
    _, Z = jump.snapshots()
    (jump.case / cyl.config.MARKER_NAME).unlink()  # as if killed before the marker was written
    (jump.case / "12345").mkdir()
    assert scheduled.load_scheduled_run(jump.case) is None
    again = cyl.simulate_cylinder_schedule(CFG, JUMP, workdir, duration=4.0, progress=False)
    assert not again.cached and not (jump.case / "12345").exists()
    np.testing.assert_array_equal(again.snapshots()[1], Z)
