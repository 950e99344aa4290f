"""Tests of the cylinder's rotation rate ``alpha`` (dualest.systems.cylinder) and the (Re, alpha) grid.

Fast tests check the case files, names, cache keys and the refusal of bad
``alpha``.  The OpenFOAM tests are short: two unsettled runs of 6 time units
(about 10 s each on the CI mesh) for the sign and growth of the Magnus lift,
and the settled non-rotating Re = 100 run that tests/test_cylinder.py also
uses (the session fixture ``cylinder_ci_run``, simulated once) for the
arrays of :func:`simulate_cylinder_grid`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest
from _shared import require_openfoam

from dualest.errors import ConfigError
from dualest.systems import cylinder as cyl
from dualest.systems.cylinder import CylinderConfig


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _legacy_hash(cfg, Re):
    """The cache key as it was computed before the rotation rate existed."""
    payload = {"config": dataclasses.asdict(cfg), "Re": float(Re), "format": cyl.CASE_FORMAT_VERSION}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=list).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------
# Case files, names and cache keys (no OpenFOAM needed)
# --------------------------------------------------------------------------


def test_alpha_zero_writes_the_same_files(tmp_path):
    cfg = CylinderConfig.ci()
    ref = _files(cyl.make_case(cfg, 80.0, tmp_path / "none"))
    for k, alpha in enumerate([0.0, 0, -0.0, np.float64(0.0)]):
        assert _files(cyl.make_case(cfg, 80.0, tmp_path / f"zero{k}", alpha=alpha)) == ref
    # the non-rotating case: no-slip on the cylinder, no alpha in the case metadata
    from foamlib import FoamFile

    assert FoamFile(tmp_path / "none/0/U")["boundaryField"]["cylinder"]["type"] == "noSlip"
    assert "alpha" not in json.loads(ref["dualest-case.json"])


@pytest.mark.parametrize("alpha", [0.5, -0.25, 2.0])
def test_rotating_wall_boundary_condition(tmp_path, alpha):
    from foamlib import FoamFile

    cfg = CylinderConfig.ci()
    plain = _files(cyl.make_case(cfg, 80.0, tmp_path / "plain"))
    case = cyl.make_case(cfg, 80.0, tmp_path / "rot", alpha=alpha)
    bc = FoamFile(case / "0/U")["boundaryField"]["cylinder"]
    assert bc["type"] == "rotatingWallVelocity"
    assert float(bc["omega"]) == pytest.approx(2.0 * alpha, abs=1e-15)  # omega = 2 U alpha / D
    np.testing.assert_array_equal(np.asarray(bc["origin"], dtype=float), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(bc["axis"], dtype=float), [0.0, 0.0, 1.0])
    meta = json.loads((case / "dualest-case.json").read_text())
    assert meta["alpha"] == alpha and meta["hash"] == cyl.config_hash(cfg, 80.0, alpha)
    # only the velocity file and the metadata differ from the non-rotating case
    rot = _files(case)
    assert rot.keys() == plain.keys()
    assert {k for k in rot if rot[k] != plain[k]} == {"0/U", "dualest-case.json"}


def test_names_and_keys():
    cfg = CylinderConfig.ci()
    for Re in (60.0, 100.0):
        # alpha = 0: today's key and name (existing caches are found)
        assert cyl.config_hash(cfg, Re) == cyl.config_hash(cfg, Re, 0.0) == _legacy_hash(cfg, Re)
        assert cyl.case_name(cfg, Re, 0.0) == cyl.case_name(cfg, Re) == f"Re{Re:g}-{_legacy_hash(cfg, Re)[:8]}"
    # the CI cases of the data cache made before the rotation rate existed
    assert cyl.case_name(cfg, 100.0) == "Re100-927ea0c3"
    assert cyl.case_name(cfg, 60.0) == "Re60-4f2596d8"
    keys = {cyl.config_hash(cfg, 100.0, a) for a in (0.0, 0.25, 0.5, -0.25, 1.0)}
    names = {cyl.case_name(cfg, 100.0, a) for a in (0.0, 0.25, 0.5, -0.25, 1.0)}
    assert len(keys) == 5 and len(names) == 5
    assert cyl.case_name(cfg, 100.0, 0.25).startswith("Re100-a0.25-")
    assert cyl.case_name(cfg, 100.0, -0.25).startswith("Re100-a-0.25-")
    assert cyl.config_hash(cfg, 60.0, 0.5) != cyl.config_hash(cfg, 100.0, 0.5)


BAD_ALPHAS = [math.nan, math.inf, -math.inf, 2.5, -2.01, 1e3, "0.5", None, True, [0.5]]


@pytest.mark.parametrize("alpha", BAD_ALPHAS, ids=repr)
def test_bad_alpha_refused(tmp_path, alpha):
    cfg = CylinderConfig.ci()
    needle = "alpha"
    calls = [
        lambda: cyl.check_rotation_rate(alpha),
        lambda: cyl.config_hash(cfg, 100.0, alpha),
        lambda: cyl.case_name(cfg, 100.0, alpha),
        lambda: cyl.make_case(cfg, 100.0, tmp_path / "case", alpha=alpha),
        # one alpha per Re is a valid list there: the bad list is a wrong number of them
        lambda: cyl.simulate_cylinder(cfg, [100.0], tmp_path / "work",
                                      alpha=[0.5, 0.5] if isinstance(alpha, list) else alpha, progress=False),
        lambda: cyl.simulate_cylinder_grid(cfg, [100.0], [0.0, alpha], tmp_path / "work", progress=False),
    ]
    for call in calls:
        with pytest.raises(ConfigError, match=needle) as info:
            call()
        assert isinstance(info.value, ValueError)
        if isinstance(alpha, float):
            assert f"{alpha:g}" in str(info.value) or repr(alpha) in str(info.value)
    assert not (tmp_path / "case").exists()  # refused before anything is written
    assert not (tmp_path / "work").exists()


def test_alpha_limit_is_inclusive():
    assert cyl.MAX_ROTATION_RATE == 2.0
    assert cyl.check_rotation_rate(2.0) == 2.0
    assert cyl.check_rotation_rate(-2.0) == -2.0
    assert cyl.check_rotation_rate(np.float32(0.25)) == 0.25
    assert math.copysign(1.0, cyl.check_rotation_rate(-0.0)) == 1.0


@pytest.mark.parametrize(
    "Re_values, alphas, match",
    [([], [0.0], "Re_values is empty"), ([100.0], [], "alphas is empty"),
     ([60.0, 60.0], [0.0], "repeated"), ([100.0], [0.5, 0.5], "repeated"),
     ([-1.0], [0.0], "positive"), ([math.nan], [0.0], "positive"), (100.0, [0.0], "sequence")],
)
def test_grid_arguments_refused(tmp_path, Re_values, alphas, match):
    with pytest.raises(ConfigError, match=match):
        cyl.simulate_cylinder_grid(CylinderConfig.ci(), Re_values, alphas, tmp_path / "work")
    assert not (tmp_path / "work").exists()


def test_marker_round_trip_keeps_alpha(tmp_path):
    from dualest.systems.cylinder.runs import _write_marker

    cfg = CylinderConfig.ci()
    common = dict(n_cells=cfg.n_cells, settled_time=50.0, strouhal=0.16, strouhal_probe=0.16,
                  williamson=0.164, snapshot_times=np.array([50.0, 50.25]), end_time=90.0, wall_time_s=1.0)
    for alpha in (0.0, 0.5):
        case = tmp_path / cyl.case_name(cfg, 100.0, alpha)
        case.mkdir()
        run = cyl.CylinderRun(Re=100.0, alpha=alpha, case=case, config_hash=cyl.config_hash(cfg, 100.0, alpha),
                              **common)
        _write_marker(run)
        marker = json.loads((case / "dualest-run.json").read_text())
        assert ("alpha" in marker) == (alpha != 0.0)  # a non-rotating marker is laid out as before
        back = cyl.load_run(case, cfg, 100.0, alpha)
        assert back is not None and back.cached and back.alpha == alpha
        # the marker of one alpha is stale for another
        assert cyl.load_run(case, cfg, 100.0, 0.25) is None


# --------------------------------------------------------------------------
# With OpenFOAM
# --------------------------------------------------------------------------


def test_rotation_gives_magnus_lift(tmp_path, cylinder_ci_run):
    """Counter-clockwise rotation in a stream along +x: the wall moves against the stream on top and
    with it below, so the pressure is higher on top and the lift points to -y (Cl < 0), growing with
    alpha.  Two unsettled runs of 6 time units against the non-rotating run over the same window."""
    require_openfoam()
    from foamlib import FoamFieldFile

    cfg_ref, ref = cylinder_ci_run
    cfg = cfg_ref.replace(end_time=6.0)
    t0, cl0 = cyl.lift_coefficient(ref.case)
    window = (t0 > 2.0) & (t0 <= 6.0 + 1e-9)
    mean0 = cl0[window].mean()
    means = {}
    for alpha in (0.5, 1.0):
        case = cyl.make_case(cfg, 100.0, tmp_path / f"a{alpha:g}", alpha=alpha)
        cyl.run_case(case, cfg, progress=False)
        t, cl = cyl.lift_coefficient(case)
        m = (t > 2.0) & (t <= 6.0 + 1e-9)
        assert m.sum() == window.sum()
        means[alpha] = cl[m].mean()
        # the wall moves at omega x r, counter-clockwise, surface speed alpha
        xy = np.asarray(FoamFieldFile(case / "0/C").boundary_field["cylinder"].value)[:, :2]
        uw = np.asarray(FoamFieldFile(case / "6/U").boundary_field["cylinder"].value)
        np.testing.assert_allclose(uw[:, :2], 2.0 * alpha * np.stack([-xy[:, 1], xy[:, 0]], axis=1), atol=1e-9)
        assert np.allclose(np.hypot(uw[:, 0], uw[:, 1]), alpha, rtol=2e-3)
    assert abs(mean0) < 0.3, mean0  # without rotation only the start-up perturbation lifts
    assert means[0.5] < mean0 - 0.8, means
    assert means[1.0] < 1.5 * means[0.5], means


def test_grid_arrays_from_the_cache(cylinder_ci_run):
    """The grid's arrays on the shared non-rotating run (a cache hit: nothing is simulated)."""
    cfg, run = cylinder_ci_run
    g = cyl.simulate_cylinder_grid(cfg, [100.0], [0.0], run.case.parent, progress=False)
    assert all(r.cached for r in g.runs) and g.runs[0].case == run.case
    T, n = cfg.n_snapshots, cfg.n_cells
    assert g.snapshots.shape == (1, T, 2 * n) and g.params.shape == (1, 2)
    assert g.param_names == ("Re", "alpha") and g.shape == (1, 1) and g.n_runs == 1
    np.testing.assert_array_equal(g.params, [[100.0, 0.0]])
    assert g.dt == cfg.sample_interval and g.lift_dt == cfg.dt
    _, Z = run.snapshots()
    np.testing.assert_array_equal(g.snapshots[0], Z)
    np.testing.assert_array_equal(g.snapshot_times[0], run.snapshot_times)
    np.testing.assert_array_equal(g.cell_centres, run.cell_centres())
    assert g.strouhal[0] == run.strouhal and g.strouhal_probe[0] == run.strouhal_probe
    assert g.settled_time[0] == run.settled_time
    # the lift over the kept window, every solver step, aligned with the snapshots
    t, cl = cyl.lift_coefficient(run.case)
    assert g.lift.shape == (1, (T - 1) * cfg.steps_per_sample + 1)
    k = np.searchsorted(t, run.snapshot_times[0] - 1e-9)
    np.testing.assert_array_equal(g.lift[0], cl[k: k + g.lift.shape[1]])
    assert abs(t[k + g.lift.shape[1] - 1] - run.snapshot_times[-1]) < 1e-6
    assert abs(g.lift_mean[0]) < 0.05 and 0.2 < g.lift_amplitude[0] < 0.5
    assert g.index(100.0, 0.0) == 0
    with pytest.raises(KeyError):
        g.index(100.0, 0.5)
    with pytest.raises(ValueError):
        g.snapshots[0, 0, 0] = 1.0  # read-only
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.dt = 1.0  # type: ignore[misc]
