"""Tests of the OpenFOAM cylinder full-order model (dualest.systems.cylinder).

Fast tests check the signal analysis against closed forms and the generated case
files; the end-to-end test runs the CI-size recipe with OpenFOAM at Re = 100 and
checks the Strouhal number against Williamson's (1989) fit.  Without OpenFOAM
that test is skipped, except when the environment variable ``CI`` is set (CI
installs OpenFOAM with scripts/install_openfoam.sh), where it fails instead.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dualest.systems import cylinder as cyl
from dualest.systems.cylinder import (
    CylinderConfig,
    geometric_expansion,
    initial_velocity,
    settled_time,
    shedding_cycles,
    strouhal,
    williamson_strouhal,
)

# --------------------------------------------------------------------------
# Williamson's fit
# --------------------------------------------------------------------------


def test_williamson_values():
    # St = -3.3265/Re + 0.1816 + 1.6e-4 Re (Williamson 1989, 49 < Re < 178)
    assert williamson_strouhal(100.0) == pytest.approx(0.164335, abs=1e-9)
    assert williamson_strouhal(60.0) == pytest.approx(-3.3265 / 60 + 0.1816 + 0.0096, abs=1e-12)
    assert williamson_strouhal(60.0) == pytest.approx(0.135758, abs=1e-6)
    assert williamson_strouhal(50.0) == pytest.approx(0.12307, abs=1e-9)
    arr = williamson_strouhal(np.array([50.0, 100.0, 150.0]))
    assert arr.shape == (3,)
    assert np.all(np.diff(arr) > 0)  # St increases with Re in this range


# --------------------------------------------------------------------------
# Strouhal number and settled time on synthetic signals
# --------------------------------------------------------------------------


@pytest.mark.parametrize("f", [0.1234, 0.1643, 0.2])
@pytest.mark.parametrize("phase", [0.0, 1.3])
def test_strouhal_of_sine(f, phase):
    dt = 0.05
    t = np.arange(0.0, 120.0, dt)
    s = 0.3 + 0.7 * np.sin(2 * np.pi * f * t + phase)  # offset is removed
    assert strouhal(t, s) == pytest.approx(f, rel=1e-4)
    # D and U scale St = f D / U
    assert strouhal(t, s, D=2.0, U=4.0) == pytest.approx(f / 2.0, rel=1e-4)


def test_strouhal_with_noise_and_harmonic():
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 200.0, 0.05)
    f = 0.16
    s = np.sin(2 * np.pi * f * t) + 0.2 * np.sin(4 * np.pi * f * t + 0.4)
    s += 1e-3 * rng.standard_normal(t.size)
    assert strouhal(t, s) == pytest.approx(f, rel=2e-3)


def test_strouhal_needs_oscillation():
    t = np.linspace(0, 10, 100)
    with pytest.raises(ValueError):
        strouhal(t, t)


def _growing_then_saturating(t, f=0.16, sigma=0.15, t_sat=40.0, a0=1e-3):
    """Landau-like amplitude: exponential growth saturating at 1 (logistic)."""
    amp = 1.0 / np.sqrt(1.0 + (1.0 / a0**2 - 1.0) * np.exp(-2 * sigma * t))
    return amp * np.sin(2 * np.pi * f * t), amp


def test_settled_time_logistic_envelope():
    t = np.arange(0.0, 150.0, 0.05)
    s, amp = _growing_then_saturating(t)
    ts = settled_time(t, s, rel_tol=0.01, n_cycles=3)
    # at the settled time the envelope is within a few percent of saturation and
    # its growth over one period is below the 1% tolerance
    T = 1 / 0.16
    a = np.interp(ts, t, amp)
    a_next = np.interp(ts + T, t, amp)
    assert a > 0.95
    assert (a_next - a) / a_next < 0.01
    # ... and not much later than needed: within a few periods of reaching 99%
    t99 = t[np.argmax(amp > 0.99)]
    assert t99 - T < ts < t99 + 4 * T
    assert 20.0 < ts < 80.0


def test_settled_time_ignores_slow_linear_phase():
    # a tiny, almost constant oscillation (changes < 1% per cycle) before the
    # growth to the limit cycle is not "settled": the amplitude test rejects it
    t = np.arange(0.0, 300.0, 0.05)
    amp = 0.01 + 0.99 / (1.0 + np.exp(-(t - 150.0) / 5.0))
    s = amp * np.sin(2 * np.pi * 0.16 * t)
    ts = settled_time(t, s)
    assert ts > 150.0
    assert np.interp(ts, t, amp) > 0.95


def test_settled_time_near_threshold_waits_for_saturation():
    # Landau growth with a small rate (as at Re = 50): the per-cycle change drops
    # below 1% long before the envelope saturates; the extrapolated remaining
    # change must keep the transient going until it is within 1% of saturation.
    f, sigma = 0.12, 0.004
    t = np.arange(0.0, 1500.0, 0.05)
    s, amp = _growing_then_saturating(t, f=f, sigma=sigma, a0=0.3)
    per_cycle = np.log(np.interp(t + 1 / f, t, amp) / amp)
    t_naive = t[np.argmax(per_cycle < 0.01)]  # where the 1%-per-cycle test alone stops
    assert np.interp(t_naive, t, amp) < 0.9
    ts = settled_time(t, s)
    assert ts > t_naive
    assert np.interp(ts, t, amp) > 0.985


def test_settled_time_estimates_when_truncated():
    f, sigma = 0.12, 0.004
    t = np.arange(0.0, 1500.0, 0.05)
    s, amp = _growing_then_saturating(t, f=f, sigma=sigma, a0=0.3)
    ts = settled_time(t, s)
    cut = t < ts - 150.0
    with pytest.raises(cyl.NotSettledError) as info:
        settled_time(t[cut], s[cut])
    est = info.value.estimated_time
    assert est is not None and abs(est - ts) < 150.0


def test_settled_time_raises_when_not_settled():
    t = np.arange(0.0, 60.0, 0.05)
    s = np.exp(0.05 * t) * np.sin(2 * np.pi * 0.16 * t)  # growing 5% per cycle
    with pytest.raises(ValueError, match="not settled"):
        settled_time(t, s)
    with pytest.raises(ValueError, match="cycles"):
        settled_time(t[:100], s[:100])


def test_shedding_cycles_amplitudes():
    t = np.arange(0.0, 100.0, 0.01)
    s = 2.0 * np.sin(2 * np.pi * 0.2 * t) + 5.0
    tc, A = shedding_cycles(t, s)
    assert len(A) == len(tc) - 1
    assert np.allclose(A, 4.0, rtol=1e-3)
    assert np.allclose(np.diff(tc), 5.0, rtol=1e-4)


# --------------------------------------------------------------------------
# Configuration, mesh and case files (no OpenFOAM needed)
# --------------------------------------------------------------------------


def test_presets():
    prod, ci = CylinderConfig.production(), CylinderConfig.ci()
    assert 17_000 <= prod.n_cells <= 20_000  # paper: 18,840 nodes
    assert prod.state_dimension == 2 * prod.n_cells
    assert 4_000 <= ci.n_cells <= 6_500
    for cfg in (prod, ci):
        assert cfg.dt == 0.05 and cfg.sample_interval == 0.25 and cfg.steps_per_sample == 5
        assert cfg.y_half_width >= 15
    assert prod.n_snapshots == 401
    with pytest.raises(dataclasses_frozen_error()):
        prod.dt = 0.1  # type: ignore[misc]
    with pytest.raises(ValueError):
        CylinderConfig(sample_interval=0.12)
    assert cyl.config_hash(prod, 100) != cyl.config_hash(prod, 60)
    assert cyl.config_hash(prod, 100) == cyl.config_hash(CylinderConfig.production(), 100.0)
    assert cyl.config_hash(prod, 100) != cyl.config_hash(prod.replace(end_time=1.0), 100)


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


def test_geometric_expansion():
    for length, n, first in [(1.5, 44, 0.01), (38.0, 80, 0.09), (5.0, 10, 1.0), (2.0, 30, 0.2)]:
        E = geometric_expansion(length, n, first)
        q = E ** (1 / (n - 1))
        sizes = first * q ** np.arange(n)
        assert sizes.sum() == pytest.approx(length, rel=1e-9)
    assert geometric_expansion(3.0, 1, 0.5) == 1.0


def test_block_mesh_dict_structure():
    cfg = CylinderConfig.ci()
    d = cyl.block_mesh_dict(cfg)
    verts = np.array(d["vertices"])
    assert verts.shape == (40, 3)
    blocks = d["blocks"]
    assert blocks.count("hex") == 12
    ncells = sum(b[0] * b[1] * b[2] for b in blocks[2::5])
    assert ncells == cfg.n_cells
    # every block is counter-clockwise in the z = 0 plane (positive volume)
    for quad in blocks[1::5]:
        p = verts[quad[:4], :2]
        area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
        assert area > 0
    names = [name for name, _ in d["boundary"]]
    assert set(names) == {"inlet", "outlet", "top", "bottom", "cylinder", "frontAndBack"}
    faces = dict(d["boundary"])
    assert len(faces["cylinder"]["faces"]) == 4
    assert len(faces["frontAndBack"]["faces"]) == 24
    # arcs lie on the cylinder
    edges = d["edges"]
    mids = np.array(edges[3::4])
    assert np.allclose(np.hypot(mids[:, 0], mids[:, 1]), 0.5)


def test_initial_velocity_divergence_free_and_asymmetric():
    cfg = CylinderConfig.ci()
    h = 1e-5
    rng = np.random.default_rng(1)
    r = 0.6 + 5 * rng.random(200)
    th = 2 * np.pi * rng.random(200)
    xy = np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
    du_dx = (initial_velocity(cfg, xy + [h, 0])[:, 0] - initial_velocity(cfg, xy - [h, 0])[:, 0]) / (2 * h)
    dv_dy = (initial_velocity(cfg, xy + [0, h])[:, 1] - initial_velocity(cfg, xy - [0, h])[:, 1]) / (2 * h)
    assert np.max(np.abs(du_dx + dv_dy)) < 1e-6
    # no normal velocity on the cylinder without the perturbation
    cfg0 = cfg.replace(perturbation_circulation=0.0)
    ring = np.stack([0.5 * np.cos(th), 0.5 * np.sin(th)], axis=1)
    u = initial_velocity(cfg0, ring)
    assert np.allclose(np.sum(u[:, :2] * ring, axis=1), 0.0, atol=1e-12)
    # far field is the free stream
    assert np.allclose(initial_velocity(cfg0, np.array([[1e4, 3e3]])), [[1, 0, 0]], atol=1e-6)
    # the perturbation breaks the up-down symmetry v(x, -y) = -v(x, y)
    pts = np.array([[2.0, 0.5], [2.0, -0.5]])
    v = initial_velocity(cfg, pts)[:, 1]
    assert abs(v[0] + v[1]) > 0.05


def test_make_case_files(tmp_path):
    from foamlib import FoamFile

    cfg = CylinderConfig.ci()
    case = cyl.make_case(cfg, 80.0, tmp_path / "case")
    nu = FoamFile(case / "constant/transportProperties")["nu"]
    assert float(getattr(nu, "value", nu)) == pytest.approx(1 / 80)
    cd = FoamFile(case / "system/controlDict")
    assert cd["deltaT"] == pytest.approx(0.05)
    assert cd["functions"]["writeU"]["writeInterval"] == 5
    assert cd["writeFormat"] == "binary"
    assert FoamFile(case / "system/fvSchemes")["ddtSchemes"]["default"] == "backward"
    assert (case / "system/blockMeshDict").is_file()
    assert (case / "0/U").is_file() and (case / "0/p").is_file()
    # regenerating replaces the directory
    (case / "junk").write_text("x")
    cyl.make_case(cfg, 80.0, case)
    assert not (case / "junk").exists()


def test_missing_openfoam_message(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    assert not cyl.openfoam_available()
    with pytest.raises(cyl.OpenFOAMNotFoundError, match="apt-get install -y openfoam"):
        cyl.require_openfoam()
    assert "\n" not in cyl.install_hint()


# --------------------------------------------------------------------------
# End to end with OpenFOAM: the CI-size recipe at Re = 100
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ci_run(cylinder_ci_run):
    # simulated once per session in the quick-study cache (tests/conftest.py), shared with
    # tests/test_cylinder_rotation.py and the quick cylinder study
    return cylinder_ci_run


def test_ci_recipe_end_to_end(ci_run):
    cfg, run = ci_run
    # transient criterion found, inside the run, and enough snapshots after it
    assert 0 < run.settled_time < cfg.end_time - cfg.n_snapshots * cfg.sample_interval + 1e-9
    times, Z = run.snapshots()
    assert times.shape == (cfg.n_snapshots,)
    assert Z.shape == (cfg.n_snapshots, 2 * cfg.n_cells)
    assert np.isfinite(Z).all()
    assert np.allclose(np.diff(times), cfg.sample_interval, atol=1e-6)
    assert times[0] >= run.settled_time
    # the flow sheds: the transverse velocity varies in time, and the mean
    # streamwise velocity is close to the free stream far from the cylinder
    xy = run.cell_centres()
    assert xy.shape == (cfg.n_cells, 2)
    n = cfg.n_cells
    far = (xy[:, 0] < -8) & (np.abs(xy[:, 1]) < 5)
    assert np.allclose(Z[:, :n][:, far].mean(), 1.0, atol=0.05)
    wake = (xy[:, 0] > 2) & (xy[:, 0] < 6) & (np.abs(xy[:, 1]) < 1)
    assert Z[:, n:][:, wake].std(axis=0).mean() > 0.1
    # the Strouhal number matches Williamson's fit within 3% (lift and wake probe)
    st_w = williamson_strouhal(100.0)
    assert abs(run.strouhal / st_w - 1) < 0.03, (run.strouhal, st_w)
    assert abs(run.strouhal_probe / st_w - 1) < 0.03, (run.strouhal_probe, st_w)


def test_ci_recipe_cached(ci_run):
    cfg, run = ci_run
    (again,) = cyl.simulate_cylinder(cfg, [100.0], run.case.parent, progress=False)
    assert again.cached
    assert again.strouhal == run.strouhal
    np.testing.assert_array_equal(again.snapshot_times, run.snapshot_times)
    # the pruned case keeps only the kept snapshots (plus 0 and the final time)
    assert len(cyl.snapshot_times(run.case)) <= cfg.n_snapshots + 1


def test_ci_lift_signal(ci_run):
    _, run = ci_run
    t, cl = cyl.lift_coefficient(run.case)
    assert np.allclose(np.diff(t), 0.05, atol=1e-6)
    m = t >= run.settled_time
    amp = 0.5 * np.ptp(cl[m])
    assert 0.2 < amp < 0.5  # lift amplitude at Re = 100 (2D literature: about 0.33)
    assert math.isclose(strouhal(t[m], cl[m]), run.strouhal)
