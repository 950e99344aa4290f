"""Exact dynamic mode decomposition of one or several trajectories, in their own POD basis."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import DataError
from .pod import ThinSVD, thin_svd


@dataclass(frozen=True)
class DMD:
    """Exact-DMD result for one or several trajectories, in their own POD basis.

    ``X_i Y_i`` are the trajectories' snapshot pairs (each trajectory's own, concatenated),
    ``X_i = U_i Sigma_i V_i^T``; ``operator = U_i^T Y_i V_i Sigma_i^-1`` is the ``(rank, rank)``
    reduced operator (PyDMD's ``Atilde``); ``eigenvalues`` are its eigenvalues (the DMD eigenvalues).
    """

    svd: ThinSVD
    operator: np.ndarray
    YV_over_s: np.ndarray  # (space, rank): Y V_i Sigma_i^-1, so A z = YV_over_s @ U_i^T z

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.operator)

    def project(self, basis: np.ndarray) -> np.ndarray:
        """``basis^T A basis`` for the ``(space, r)`` orthonormal ``basis``, without forming A."""
        return (basis.T @ self.YV_over_s) @ (self.svd.U.T @ basis)


def _split_xy(trajectories: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    Xs, Ys = [], []
    for i, Z in enumerate(trajectories):
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 2:
            raise DataError(f"trajectory {i} must be (time >= 2, space), got shape {Z.shape}")
        Xs.append(Z[:-1])
        Ys.append(Z[1:])
    sizes = {X.shape[1] for X in Xs}
    if len(sizes) != 1:
        raise DataError(f"trajectories have different space sizes: {sorted(sizes)}")
    return np.concatenate(Xs), np.concatenate(Ys)


def _as_trajectories(trajectories) -> list:
    """One ``(time, space)`` trajectory, or a sequence / ``(trajectory, time, space)`` array of them, as a list."""
    if isinstance(trajectories, (list, tuple)) and len(trajectories) and np.ndim(trajectories[0]) == 2:
        return list(trajectories)
    Z = np.asarray(trajectories, dtype=float)
    return list(Z) if Z.ndim == 3 else [Z]


def dmd(trajectories, rank: int, svd_method: str = "auto") -> DMD:
    """Exact DMD with a rank-``rank`` SVD of X, the snapshot pairs of one ``(time, space)`` trajectory or of
    several (a sequence of them or a ``(trajectory, time, space)`` array; never a pair across two)."""
    Xt, Yt = _split_xy(_as_trajectories(trajectories))
    svd = thin_svd(Xt, rank, svd_method)
    YV_over_s = (Yt.T @ svd.V) / svd.s
    return DMD(svd=svd, operator=svd.U.T @ YV_over_s, YV_over_s=YV_over_s)
