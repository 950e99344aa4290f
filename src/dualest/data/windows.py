"""Reference runs as windows of longer trajectories (views, never copies)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DataError


@dataclass(frozen=True)
class References:
    """Reference runs, each a window of a longer trajectory (views, never copies).

    Run ``i`` is ``trajectories[run_traj[i], start[i] : start[i] + n_steps]``
    (time, space), at parameter ``traj_params[run_traj[i]]``, and is initial
    condition number ``ic[i]`` of that parameter.
    """

    trajectories: np.ndarray  # (n_traj, time, space)
    traj_params: np.ndarray  # (n_traj,)
    run_traj: np.ndarray  # (batch,)
    start: np.ndarray  # (batch,)
    ic: np.ndarray  # (batch,)
    n_steps: int
    traj_param_series: np.ndarray | None = None

    def __post_init__(self):
        T = self.trajectories.shape[1]
        if self.traj_param_series is not None and np.shape(self.traj_param_series) != self.trajectories.shape[:2]:
            raise DataError(f"traj_param_series must be (trajectory, time) = {self.trajectories.shape[:2]}, "
                            f"got {np.shape(self.traj_param_series)}")
        if np.any(np.asarray(self.start) + self.n_steps > T) or np.any(np.asarray(self.start) < 0):
            raise DataError(f"reference windows exceed the {T} snapshots of the trajectories")

    @property
    def n_runs(self) -> int:
        return len(self.run_traj)

    @property
    def p(self) -> np.ndarray:
        return np.asarray(self.traj_params)[np.asarray(self.run_traj)]

    @property
    def p_series(self) -> np.ndarray:
        """``(runs, n_steps)`` true parameter at every step of every run."""
        if self.traj_param_series is None:
            return np.repeat(self.p[:, None], self.n_steps, axis=1)
        return np.stack([self.traj_param_series[int(j), int(s) : int(s) + self.n_steps]
                         for j, s in zip(self.run_traj, self.start)])

    def z(self, i: int) -> np.ndarray:
        s = int(self.start[i])
        return self.trajectories[int(self.run_traj[i]), s : s + self.n_steps]
