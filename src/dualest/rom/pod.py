"""Proper orthogonal decomposition: the truncated SVD of a ``(time, space)`` snapshot matrix.

``X = U Sigma V^T`` in the paper's notation (columns are snapshots); here the matrix is stored
with snapshots as rows, ``Xt = V diag(s) U^T``.  Three methods: LAPACK's SVD, the method of
snapshots (eigen-decomposition of the small Gram matrix, for data tall in space) and, in
:mod:`dualest.rom.tall`, a randomized range finder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg

from ..errors import ConfigError, DataError


@dataclass(frozen=True)
class ThinSVD:
    """Rank-``r`` truncated SVD of a ``(time, space)`` snapshot matrix ``Xt``.

    ``Xt = V diag(s) U^T`` (i.e. the paper's ``X = U Sigma V^T``):
    ``U`` is ``(space, r)`` (POD modes), ``s`` is ``(r,)``, ``V`` is ``(time, r)``.
    """

    U: np.ndarray
    s: np.ndarray
    V: np.ndarray


def thin_svd(Xt: np.ndarray, rank: int, method: Literal["auto", "svd", "gram"] = "auto") -> ThinSVD:
    """Leading ``rank`` singular triplets of the ``(time, space)`` matrix ``Xt``.

    ``method="svd"`` is LAPACK's divide-and-conquer economy SVD.  ``"gram"``
    eigen-decomposes the small ``(time, time)`` Gram matrix ``Xt Xt^T`` (for
    tall-in-space data, e.g. CFD snapshots with ``space >> time``) and recovers
    ``U = Xt^T V / s``; its relative accuracy on singular value ``s_j`` is about
    ``eps * s_1^2 / s_j^2``, so it is only used for modes well above round-off
    (``auto`` picks it when ``space > 4 * time``).
    """
    Xt = np.asarray(Xt, dtype=float)
    if Xt.ndim != 2:
        raise DataError(f"snapshot matrix must be 2-D (time, space), got shape {Xt.shape}")
    max_rank = min(Xt.shape)
    if not isinstance(rank, (int, np.integer)) or rank < 1:
        raise ConfigError(f"rank must be a positive integer, got {rank!r}")
    if rank > max_rank:
        raise ConfigError(f"rank {rank} exceeds what the data allows (min(time, space) = {max_rank})")
    if method == "auto":
        method = "gram" if Xt.shape[1] > 4 * Xt.shape[0] else "svd"
    if method == "svd":
        V, s, Ut = scipy.linalg.svd(Xt, full_matrices=False, lapack_driver="gesdd", check_finite=False)
        U, s, V = Ut[:rank].T, s[:rank], V[:, :rank]
    elif method == "gram":
        s, V = top_eigh(Xt @ Xt.T, rank, "the data")
        U = (Xt.T @ V) / s
    else:
        raise ConfigError(f"unknown SVD method {method!r}; expected 'auto', 'svd' or 'gram'")
    _check_numerical_rank(s, rank, "the data")
    signs = mode_signs(U)
    return ThinSVD(U=U * signs, s=s, V=V * signs)


def _check_numerical_rank(s: np.ndarray, rank: int, what: str) -> None:
    if s[-1] <= s[0] * 1e-13:
        raise ConfigError(
            f"rank {rank} exceeds the numerical rank of {what} (singular value {rank} is {s[-1]:.3e}, "
            f"leading is {s[0]:.3e})"
        )


def top_eigh(G: np.ndarray, rank: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Method of snapshots: ``(s, V)``, the leading ``rank`` singular values and right vectors of a
    matrix with Gram matrix ``G = Xt Xt^T`` (top eigenpairs of ``G``, descending)."""
    n = G.shape[0]
    if rank > n:
        raise ConfigError(f"rank {rank} exceeds the {n} snapshots of {what}")
    evals, evecs = scipy.linalg.eigh(G, subset_by_index=[n - rank, n - 1], check_finite=False)
    order = np.argsort(evals)[::-1]
    s = np.sqrt(np.clip(evals[order], 0.0, None))
    _check_numerical_rank(s, rank, what)
    return s, evecs[:, order]


def mode_signs(U: np.ndarray) -> np.ndarray:
    """The sign convention of every POD basis here: each mode's largest-magnitude entry positive."""
    signs = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])])
    signs[signs == 0] = 1.0
    return signs
