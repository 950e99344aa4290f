r"""ROM fit for data tall in space: the robust ROM and all local operators from one Gram matrix.

Produces the same :class:`dualest.rom.models.Models` as the SVD path of :func:`dualest.rom.fit.fit_models`
(robust ROM :math:`A_r = U^T Y V \Sigma^{-1}`, local operators
:math:`A_r^{(i)} = (U^T Y^{(i)} V_i) \Sigma_i^{-1} (U_i^T U)`, residual covariances),
for tall snapshot data (space >> time, e.g. CFD), where the cost of
:mod:`dualest.rom` (a Gram matrix per SVD and a product with the snapshots per
projection) is dominated by passes over the big matrix.

Method of snapshots (``method="gram"``)
---------------------------------------
With all snapshots of all trajectories as rows of :math:`Z` (time x space),
*one* symmetric rank-k update :math:`G = Z Z^T` (BLAS ``dsyrk``, :math:`n N^2` flops
for N snapshots of size n) holds every inner product the fit needs:

* global POD: :math:`G_{XX} = V \Sigma^2 V^T` (top r eigenpairs), :math:`U = X^T V \Sigma^{-1}`;
* reduced coordinates of every snapshot without another pass: :math:`Z U = G_{Z X} V \Sigma^{-1}`;
* robust operator :math:`A_r = (Y U)^T V \Sigma^{-1}`; residual covariances from :math:`Z U`;
* local SVDs from the diagonal blocks :math:`G_{X_i X_i} = V_i \Sigma_i^2 V_i^T` (node i's block:
  the X rows of all the trajectories at that parameter value), and
  :math:`U_i^T U = \Sigma_i^{-1} V_i^T (X_i U)`, so :math:`A_r^{(i)} = ((Y_i U)^T V_i \Sigma_i^{-1})(\Sigma_i^{-1} V_i^T (X_i U))`;
* each local DMD's own operator :math:`\tilde A_i = \Sigma_i^{-1} V_i^T G_{X_i Y_i} V_i \Sigma_i^{-1}`
  (PyDMD's ``Atilde``; its eigenvalues are the DMD eigenvalues).

Two passes over Z in all (the ``dsyrk`` and :math:`U = X^T V \Sigma^{-1}`).  Accuracy:
an eigenvalue :math:`\sigma_j^2` of the Gram matrix has absolute error about
:math:`\epsilon \sigma_1^2`, so :math:`\sigma_j` has relative MSE about
:math:`\epsilon \sigma_1^2 / \sigma_j^2` (measured against LAPACK's SVD by
``benchmarks/bench_rom.py``); modes below
:math:`\sigma_j / \sigma_1 \approx 10^{-6}` should not be used this way.

Randomized global POD (``method="randomized"``)
-----------------------------------------------
The global basis from a randomized range finder (Halko, Martinsson & Tropp 2011,
Alg. 4.4): :math:`k = r + p` Gaussian probes, ``power_iters`` subspace
iterations with re-orthonormalisation, then an exact SVD of the small
:math:`k \times N` projection.  Its error in :math:`\sigma_j` is governed by
:math:`(\sigma_{k+1} / \sigma_j)^{2 q + 1}`; deterministic (seeded).  Local SVDs
use each node's own Gram block (one ``dsyrk`` per node, over the snapshots of
its trajectories).  About ``2 power_iters + 3`` passes with k columns: far fewer flops
than the full Gram when :math:`k \ll N`.

Passes over the data
--------------------
The fit (:func:`fit_from_passes`) touches the snapshots only through three passes: the Gram matrix
(of all snapshots, or of one node's), :math:`X^T W` and :math:`Z Q` for thin :math:`W, Q`.
:class:`ArrayPasses` makes them on an in-memory array; :class:`dualest.rom.outofcore.DaskPasses`
makes them blockwise over chunks of space of a zarr store, so the same algebra fits data larger
than memory.

"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg
from scipy.linalg import blas

from ..choice import LeaveOneOut
from ..errors import ConfigError, DataError
from .joint import fit_joint_operators, training_nodes
from .models import LinearROM, Models, PolytopicROM, _residual_cov
from .pod import mode_signs, top_eigh


class FitInfo(NamedTuple):
    """Diagnostics of a fast fit: global singular values, local ones, each local DMD's eigenvalues."""

    method: str
    singular_values: np.ndarray  # (r,)
    local_singular_values: np.ndarray  # (q, local_rank)
    local_dmd_eigenvalues: np.ndarray  # (q, local_rank) complex, of each node's own DMD operator


def _gram(M: np.ndarray) -> np.ndarray:
    """``M M^T`` for a C-contiguous ``(N, n)`` ``M`` with one ``dsyrk`` (no copy), symmetric."""
    G = blas.dsyrk(1.0, M.T, trans=1)  # M.T is Fortran-ordered (n, N): computes (M.T)^T M.T
    iu = np.triu_indices(G.shape[0], 1)
    G[(iu[1], iu[0])] = G[iu]
    return G


class ArrayPasses:
    """The passes over the snapshots that the tall fit makes, on an in-memory ``(m, T, n)`` array.

    The fit (:func:`fit_from_passes`) touches the big matrix only through these three methods; everything
    else is algebra on ``(snapshots x snapshots)`` or ``(snapshots x rank)`` matrices.
    :class:`dualest.rom.outofcore.DaskPasses` is the same interface on a chunked (zarr/dask) store.
    """

    def __init__(self, Z: np.ndarray):
        self.Z = np.ascontiguousarray(Z, dtype=float)
        self.shape = self.Z.shape

    def gram(self, trajs=None) -> np.ndarray:
        """Gram matrix of the snapshots of trajectories ``trajs`` (all when None), row ``i*T + t``."""
        Z = self.Z if trajs is None else self.Z[np.asarray(trajs)]
        return _gram(Z.reshape(-1, self.shape[2]))

    def xt_times(self, W: np.ndarray) -> np.ndarray:
        """``X^T W = sum_i Z[i, :-1]^T W[i]`` for ``W (m, T-1, k)``: ``(n, k)``."""
        out = np.zeros((self.shape[2], W.shape[-1]))
        for i in range(self.shape[0]):
            out += self.Z[i, :-1].T @ W[i]
        return out

    def times(self, Q: np.ndarray) -> np.ndarray:
        """``Z Q`` for ``Q (n, k)``: ``(m, T, k)``."""
        return np.stack([z @ Q for z in self.Z])


def _randomized_pod(passes, rank: int, oversample: int, power_iters: int, seed: int):
    """Leading ``rank`` singular triplets of ``X`` (all but each trajectory's last snapshot) by a range finder."""
    q, T, n = passes.shape
    k = min(rank + oversample, q * (T - 1))
    rng = np.random.default_rng(seed)
    Om = rng.standard_normal((q, T - 1, k))
    Qm = np.linalg.qr(passes.xt_times(Om))[0]
    for _ in range(power_iters):
        W = passes.times(Qm)[:, :-1]
        W = np.linalg.qr(W.reshape(-1, k))[0].reshape(q, T - 1, k)
        Qm = np.linalg.qr(passes.xt_times(W))[0]
    B = passes.times(Qm)[:, :-1].reshape(-1, k)  # = (Qm^T X)^T, (N, k)
    Vb, s, Ubt = scipy.linalg.svd(B, full_matrices=False, lapack_driver="gesdd", check_finite=False)
    U = Qm @ Ubt[:rank].T
    return U, s[:rank], Vb[:, :rank]


def _check_method(method: str) -> None:
    if method not in ("gram", "randomized"):
        raise ConfigError(f"unknown tall ROM fit method {method!r}; expected 'gram' or 'randomized'")


def fit_tall(train, rank: int, *, weights, local_fit: str = "dmd", local_rank: int | None = None, degree: int = 1,
             ridge: float | LeaveOneOut = LeaveOneOut(), method: str = "gram", oversample: int = 10,
             power_iters: int = 2, seed: int = 0, return_info: bool = False):
    """Both ROMs of :func:`dualest.rom.fit.fit_models` by ``method`` "gram" or "randomized" (module docstring).

    Returns :class:`Models` (and a :class:`FitInfo` when ``return_info``).
    """
    _check_method(method)
    nodes = training_nodes(train.params)
    passes = ArrayPasses(np.asarray(train.snapshots, dtype=float)[nodes.order])
    return fit_from_passes(passes, nodes, rank, weights=weights, local_fit=local_fit, local_rank=local_rank,
                           degree=degree, ridge=ridge, method=method, oversample=oversample,
                           power_iters=power_iters, seed=seed, return_info=return_info)


def fit_from_passes(passes, nodes, rank: int, *, weights, local_fit: str = "dmd", local_rank: int | None = None,
                    degree: int = 1, ridge: float | LeaveOneOut = LeaveOneOut(), method: str = "gram",
                    oversample: int = 10, power_iters: int = 2, seed: int = 0, return_info: bool = False):
    """The tall fit (module docstring) from ``passes`` over the snapshots in node order
    (``Z[nodes.order]``: :class:`ArrayPasses` in memory, :class:`dualest.rom.outofcore.DaskPasses` chunked)."""
    _check_method(method)
    local_rank = rank if local_rank is None else local_rank
    local_dmd = local_fit == "dmd" or return_info  # the local SVDs: the paper's operators, or diagnostics
    params = np.asarray(nodes.values, dtype=float)[nodes.index]  # each trajectory's parameter, in node order
    m, T, n = passes.shape  # m trajectories at len(nodes.values) nodes
    if T < 2:
        raise DataError("each training trajectory needs at least two snapshots")
    xi = np.concatenate([np.arange(i * T, i * T + T - 1) for i in range(m)])  # rows of X in Z flattened
    if method == "gram":
        G = passes.gram()
        s, V = top_eigh(G[np.ix_(xi, xi)], rank, "the training snapshots")
        U = passes.xt_times(V.reshape(m, T - 1, rank)) / s
        ZU = (G[:, xi] @ V) / s  # reduced coordinates of every snapshot
    else:
        U, s, V = _randomized_pod(passes, rank, oversample, power_iters, seed)
        ZU = passes.times(U).reshape(m * T, rank)
    signs = mode_signs(U)
    U, V, ZU = U * signs, V * signs, ZU * signs
    xs = ZU.reshape(m, T, rank)
    YU = xs[:, 1:].reshape(-1, rank)
    A = (YU.T @ V) / s
    robust = LinearROM(U=U, A=A, Q=_residual_cov(list(xs), [A] * m), singular_values=s)
    ops, loc_s, loc_eigs = [], [], []
    for k, g in enumerate(nodes.groups if local_dmd else []):
        # the node's Gram block: the snapshots of all its trajectories, ordered trajectory by trajectory
        if method == "gram":
            rows = (g[:, None] * T + np.arange(T)).reshape(-1)
            Gk = G[np.ix_(rows, rows)]
        else:
            Gk = passes.gram(g)
        lx = (np.arange(len(g))[:, None] * T + np.arange(T - 1)).reshape(-1)  # rows of X_k in the block
        what = f"the training trajectories {nodes.order[g].tolist()} (at p = {nodes.values[k]:g})"
        sk, Vk = top_eigh(Gk[np.ix_(lx, lx)], local_rank, what)
        Xk, Yk = xs[g, :-1].reshape(-1, rank), xs[g, 1:].reshape(-1, rank)
        left = (Yk.T @ Vk) / sk  # U^T Y_k V_k S_k^-1   (r, lr)
        right = (Vk.T @ Xk) / sk[:, None]  # U_k^T U = S_k^-1 V_k^T X_k U   (lr, r)
        ops.append(left @ right)
        Atilde = (Vk.T @ Gk[np.ix_(lx, lx + 1)] @ Vk) / np.outer(sk, sk)  # U_k^T Y_k V_k S_k^-1
        loc_s.append(sk)
        loc_eigs.append(np.linalg.eigvals(Atilde))
    wf = weights
    if local_fit == "joint":
        ops, info = fit_joint_operators(list(xs), params, degree, ridge, power=wf.power)
        fit_info = {"local_fit": "joint", **info}
    else:
        ops = np.stack(ops)
        fit_info = {"local_fit": "dmd", "local_rank": int(local_rank)}
    poly = PolytopicROM(
        U=U, operators=ops, params=nodes.values, Q=_residual_cov(list(xs), [ops[k] for k in nodes.index]),
        weights=wf, fit_info=fit_info,
    )
    models = Models(robust, poly)
    if return_info:
        return models, FitInfo(method, s, np.stack(loc_s), np.stack(loc_eigs))
    return models
