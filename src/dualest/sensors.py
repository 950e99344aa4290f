"""Observation operators and measurement noise.

A sensor layout is a linear map ``C`` from the full state ``z`` (space,) to the
measurements ``y = C z + v`` (m,), ``v ~ N(0, std^2 I)``.  Point sensors sample
entries of ``z``; the reduced measurement map of a ROM with basis ``U`` is
``H = C U`` (linear, so Kalman updates on the reduced state are exact).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, DataError


@dataclass(frozen=True)
class PointSensors:
    """Point sensors reading the state entries ``indices`` of a state of size ``n_state``."""

    indices: tuple[int, ...]
    n_state: int

    def __post_init__(self):
        try:
            raw = [float(i) for i in self.indices]
        except (TypeError, ValueError):
            raise ConfigError(f"sensor indices must be integers, got {self.indices!r}") from None
        if any(not (np.isfinite(v) and v == int(v)) for v in raw):
            raise ConfigError(f"sensor indices must be integers (grid points), got {list(self.indices)}; give "
                              "coordinates through the sensor-placement helpers to pick the nearest point")
        idx = tuple(int(v) for v in raw)
        if len(idx) == 0:
            raise ConfigError("a sensor layout needs at least one sensor")
        if min(idx) < 0 or max(idx) >= self.n_state:
            raise ConfigError(f"sensor indices {idx} are outside the state of size {self.n_state}")
        if len(set(idx)) != len(idx):
            raise ConfigError(f"sensor indices must be distinct, got {idx}")
        object.__setattr__(self, "indices", idx)

    @property
    def n_meas(self) -> int:
        return len(self.indices)

    @property
    def matrix(self) -> np.ndarray:
        """``C``, the ``(m, n_state)`` selection matrix."""
        C = np.zeros((self.n_meas, self.n_state))
        C[np.arange(self.n_meas), self.indices] = 1.0
        return C

    def observe(self, z: np.ndarray) -> np.ndarray:
        """Noise-free ``C z`` for ``z`` of shape ``(..., n_state)``."""
        z = np.asarray(z)
        if z.shape[-1] != self.n_state:
            raise DataError(f"state must have last axis {self.n_state}, got shape {z.shape}")
        return z[..., list(self.indices)]

    def reduced(self, U: np.ndarray) -> np.ndarray:
        """``H = C U`` for the ``(n_state, r)`` basis ``U``."""
        return np.asarray(U)[list(self.indices), :]


def equally_spaced(n_state: int, n_sensors: int, offset: int = 0) -> PointSensors:
    """``n_sensors`` point sensors equally spaced on a periodic 1-D grid of ``n_state`` points."""
    if n_sensors < 1 or n_sensors > n_state:
        raise ConfigError(f"n_sensors must be in [1, {n_state}], got {n_sensors}")
    idx = [(offset + (j * n_state) // n_sensors) % n_state for j in range(n_sensors)]
    return PointSensors(tuple(idx), n_state)


def noisy_measurements(
    z: np.ndarray, sensors: PointSensors, std: float, seed: int | np.random.SeedSequence
) -> np.ndarray:
    """``y_k = C z_k + v_k`` for ``z`` of shape ``(..., time, n_state)``; seeded, reproducible."""
    if not (np.isfinite(std) and std > 0):
        raise ConfigError(f"noise std must be positive, got {std}")
    clean = sensors.observe(z)
    rng = np.random.default_rng(seed)
    return clean + std * rng.standard_normal(clean.shape)


def d_optimal_points(
    U: np.ndarray,
    candidates,
    k: int,
    noise_std: float,
    prior_cov: np.ndarray,
    coords: np.ndarray | None = None,
    min_dist: float = 0.0,
) -> list[int]:
    r"""Greedy Bayesian D-optimal choice of ``k`` sensor points for the reduced state.

    Each candidate point ``c`` reads the state entries ``candidates[c]`` (e.g. both velocity
    components of one cell), adding the rows ``H_c = U[candidates[c]]``; the greedy step adds
    the point that most increases
    :math:`\log\det(P_0^{-1} + H^T H / \sigma^2)`, the information about the reduced state
    ``x ~ N(0, P_0)`` from one noisy reading.  This objective is monotone submodular, so the
    greedy choice reaches at least :math:`1 - 1/e` of the best possible gain (Nemhauser et al.
    1978).  ``coords`` ``(n_candidates, d)`` with ``min_dist`` keeps chosen points apart.
    Returns the chosen candidate indices in the order chosen.  Uses only ``U`` and ``P_0``
    (training data), never a reference trajectory.
    """
    U = np.asarray(U, dtype=float)
    cands = [np.atleast_1d(np.asarray(c, dtype=int)) for c in candidates]
    if not 1 <= k <= len(cands):
        raise ConfigError(f"k must be in [1, {len(cands)}] (the number of candidate points), got {k}")
    if not (np.isfinite(noise_std) and noise_std > 0):
        raise ConfigError(f"noise std must be positive, got {noise_std}")
    r = U.shape[1]
    P0 = np.asarray(prior_cov, dtype=float)
    if P0.shape != (r, r):
        raise ConfigError(f"prior_cov must be ({r}, {r}) for a basis of {r} modes, got {P0.shape}")
    if coords is not None:
        coords = np.asarray(coords, dtype=float).reshape(len(cands), -1)
    info = np.linalg.inv(P0)
    chosen: list[int] = []
    for _ in range(k):
        best, best_v = None, -np.inf
        for j, rows in enumerate(cands):
            if j in chosen or (
                coords is not None and any(np.linalg.norm(coords[j] - coords[c]) < min_dist for c in chosen)
            ):
                continue
            H = U[rows]
            v = np.linalg.slogdet(info + H.T @ H / noise_std**2)[1]
            if v > best_v:
                best, best_v = j, v
        if best is None:
            raise ConfigError(f"only {len(chosen)} candidate points are at least {min_dist} apart; asked for {k}")
        chosen.append(best)
        H = U[cands[best]]
        info = info + H.T @ H / noise_std**2
    return chosen
