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
