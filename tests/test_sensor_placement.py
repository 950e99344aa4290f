"""Greedy D-optimal sensor placement: against brute force and the submodularity guarantee."""

from itertools import combinations

import numpy as np
import pytest

from dualest.errors import ConfigError
from dualest.sensors import d_optimal_points


def _problem(seed=0, n=60, r=5):
    rng = np.random.default_rng(seed)
    U = np.linalg.qr(rng.standard_normal((n, r)))[0]
    P0 = np.diag(np.linspace(2.0, 0.1, r))
    cands = [(i, i + n // 2) for i in range(n // 2)]  # "cells" reading two entries each
    return U, P0, cands


def _logdet(U, P0, cands, sel, sigma):
    info = np.linalg.inv(P0)
    for c in sel:
        H = U[list(cands[c])]
        info = info + H.T @ H / sigma**2
    return np.linalg.slogdet(info)[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_matches_brute_force_for_one_point_and_the_1_minus_1_over_e_bound(seed):
    U, P0, cands = _problem(seed)
    sigma = 0.05
    base = _logdet(U, P0, cands, [], sigma)
    one = d_optimal_points(U, cands, 1, sigma, P0)
    best1 = max(range(len(cands)), key=lambda c: _logdet(U, P0, cands, [c], sigma))
    assert one == [best1]
    got = d_optimal_points(U, cands, 3, sigma, P0)
    opt = max(_logdet(U, P0, cands, s, sigma) for s in combinations(range(len(cands)), 3))
    gain = _logdet(U, P0, cands, got, sigma) - base
    assert gain >= (1 - 1 / np.e) * (opt - base) - 1e-12
    assert gain <= opt - base + 1e-12
    assert len(set(got)) == 3


def test_min_dist_is_respected_and_impossible_requests_are_named():
    U, P0, cands = _problem(3)
    coords = np.arange(len(cands), dtype=float)[:, None]  # points on a line, 1 apart
    got = d_optimal_points(U, cands, 4, 0.05, P0, coords=coords, min_dist=5.0)
    assert all(abs(coords[a, 0] - coords[b, 0]) >= 5.0 for a, b in combinations(got, 2))
    with pytest.raises(ConfigError, match="at least 20.0 apart"):
        d_optimal_points(U, cands, 3, 0.05, P0, coords=coords, min_dist=20.0)
    with pytest.raises(ConfigError, match="k must be in"):
        d_optimal_points(U, cands, 0, 0.05, P0)
    with pytest.raises(ConfigError, match="prior_cov"):
        d_optimal_points(U, cands, 1, 0.05, np.eye(3))


def test_cylinder_study_design_reads_both_components_of_separated_wake_cells():
    """`CylinderStudy(sensor_points="d-optimal")`: cells inside the region, >= min_dist apart, each read
    as (u, v), and the same choice as `d_optimal_points` on those candidates; fitted-model hook."""
    from types import SimpleNamespace

    from dualest.data import TrajectorySet
    from dualest.experiments.cylinder import CylinderStudy, d_optimal_sensors, sensors_for

    gx, gy = np.meshgrid(np.linspace(-2.0, 15.0, 35), np.linspace(-4.0, 4.0, 17))
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    n = len(xy)
    rng = np.random.default_rng(3)
    modes = rng.standard_normal((4, 2 * n))
    snaps = np.stack([rng.standard_normal((30, 4)) @ modes for _ in range(2)])
    train = TrajectorySet(snaps, np.array([50.0, 100.0]), 0.25)
    U = np.linalg.svd(snaps.reshape(-1, 2 * n).T, full_matrices=False)[0][:, :4]
    study = CylinderStudy(n_sensors=3, sensor_min_dist=2.0)
    sens = d_optimal_sensors(study, xy, train, U)
    cells = list(sens.indices[0::2])
    assert list(sens.indices[1::2]) == [c + n for c in cells] and sens.n_state == 2 * n
    (x0, x1), (y0, y1) = study.sensor_region
    assert all(x0 < xy[c, 0] < x1 and y0 < xy[c, 1] < y1 for c in cells)
    assert min(np.linalg.norm(xy[a] - xy[b]) for a, b in combinations(cells, 2)) >= 2.0
    cand = np.flatnonzero((xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1))
    coef = snaps.reshape(-1, 2 * n) @ U
    direct = d_optimal_points(U, [(c, n + c) for c in cand], 3, study.noise_std, coef.T @ coef / len(coef),
                              coords=xy[cand], min_dist=2.0)
    assert cells == [int(cand[j]) for j in direct]
    hook = sensors_for(study, xy, train)  # designed after the ROM fit, on its POD basis
    assert callable(hook) and hook(SimpleNamespace(robust=SimpleNamespace(U=U))).indices == sens.indices
    explicit = sensors_for(CylinderStudy(sensor_points=((5.0, 0.0),)), xy)
    c5 = int(np.argmin(np.hypot(xy[:, 0] - 5, xy[:, 1])))
    assert explicit.indices == (c5, c5 + n)
    with pytest.raises(ConfigError, match="sensor_region"):
        d_optimal_sensors(CylinderStudy(sensor_region=((100.0, 101.0), (0.0, 1.0))), xy, train, U)
    with pytest.raises(ConfigError, match="sensor_points"):
        CylinderStudy(sensor_points="best")
