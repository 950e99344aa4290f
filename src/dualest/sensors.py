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
        idx = tuple(int(i) for i in self.indices)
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
