r"""Out-of-core POD and ROM fit: snapshots in a chunked zarr store, the passes over them by dask.array.

The training set of a large mesh need not fit in memory.  :func:`write_snapshots` stores it chunked
(one trajectory by a block of space per chunk), :func:`open_snapshots` reads it back as a dask array,
and :func:`fit_models_outofcore` fits the same :class:`dualest.rom.models.Models` as
``fit_models(..., method="gram" | "randomized")``: the algebra is :func:`dualest.rom.tall.fit_from_passes`,
here fed by :class:`DaskPasses`, which makes each pass over the data blockwise over chunks of space:

* the Gram matrix :math:`G = Z Z^T = \sum_b Z_{:,b} Z_{:,b}^T` (one ``dsyrk`` per space block, the
  ``N x N`` partial sums added pairwise);
* :math:`U = X^T W` (``W`` the small ``N x r`` matrix :math:`V \Sigma^{-1}`): one block of rows of ``U``
  per space block, no reduction;
* :math:`Z Q` (randomized POD, reduced coordinates): a product per space block, added pairwise.

A task reads one region of the store (all ``N`` snapshots over about ``block_mb`` of space) and
makes an ``N x N`` partial Gram matrix; an addition holds two partials and their sum.  Peak memory
per worker is therefore a few ``N x N`` matrices plus a block, whatever the size of the data.
The computations run on dask's current scheduler: a ``dask.distributed`` client when one is active
(e.g. ``Client(LocalCluster(...))`` or ``Client(address)``), else dask's threads.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..choice import LeaveOneOut
from ..errors import ConfigError, DataError
from .joint import training_nodes
from .tall import _check_method, _gram, fit_from_passes
from .weights import SoftmaxWeights, WeightFunction

FORMAT = "dualest-snapshots/1"
CHUNK_MB = 8.0  # default size of one stored chunk (one trajectory x a block of space)


class SnapshotStore(NamedTuple):
    """A snapshot store opened by :func:`open_snapshots`: ``snapshots`` a dask array ``(trajectory, time,
    space)`` read lazily from ``path``, ``params`` one per trajectory, ``dt`` between snapshots."""

    snapshots: object  # dask.array.Array
    params: np.ndarray
    dt: float
    path: Path


def _chunks_of(source, params, dt):
    """``(trajectories (k, T, n), params (k,))`` pairs and ``dt`` from a TrajectorySet or an iterable."""
    if hasattr(source, "snapshots") and hasattr(source, "params"):
        if params is not None:
            raise ConfigError("params come with the TrajectorySet; do not pass them too")
        if getattr(source, "param_series", None) is not None:
            source.require_constant("an out-of-core snapshot store")
        snaps, ps = source.snapshots, np.asarray(source.params, dtype=float)
        return ((snaps[i : i + 1], ps[i : i + 1]) for i in range(len(ps))), float(source.dt)
    if dt is None:
        raise ConfigError("writing a snapshot store from chunks of trajectories needs dt")
    if params is not None:
        raise ConfigError("chunks of trajectories carry their own params: give (trajectories, params) pairs")
    return iter(source), float(dt)


def write_snapshots(path, source, *, params=None, dt: float | None = None, space_chunk: int | None = None,
                    overwrite: bool = False, compressors=None) -> Path:
    """Store training snapshots chunked in zarr at ``path`` (a folder), atomically; returns ``path``.

    ``source``: a :class:`dualest.data.TrajectorySet`, or an iterable of ``(trajectories, params)`` pairs,
    ``trajectories (k, T, n)`` with ``params (k,)``, written one pair at a time (so a set larger than
    memory can be written as it is produced; then ``dt`` is required).  Chunks are one trajectory by
    ``space_chunk`` values (default: about 8 MB).  The store is written to a hidden temporary folder
    beside ``path`` and renamed onto it when complete, so a killed write leaves nothing that
    :func:`open_snapshots` reads.  ``compressors``: zarr's (default none: float snapshots compress poorly
    and the passes are bandwidth-bound).  Non-finite snapshots or parameters are refused.
    """
    import zarr

    from ..data.files import atomic_dir

    chunks, dt = _chunks_of(source, params, dt)
    path = Path(path)
    with atomic_dir(path, overwrite=overwrite) as tmp:
        g = zarr.open_group(str(tmp), mode="w")
        arr, shape, m, all_params = None, None, 0, []
        for j, (Z, p) in enumerate(chunks):
            Z = np.asarray(Z, dtype=float)
            p = np.asarray(p, dtype=float).reshape(-1)
            if Z.ndim != 3:
                raise DataError(f"chunk {j} of trajectories must be (trajectory, time, space), got shape {Z.shape}")
            if p.shape != (Z.shape[0],):
                raise DataError(f"chunk {j}: need one parameter per trajectory, {p.shape[0]} for {Z.shape[0]}")
            if not (np.isfinite(Z).all() and np.isfinite(p).all()):
                raise DataError(f"chunk {j} of trajectories has non-finite snapshots or parameters")
            if arr is None:
                shape = Z.shape[1:]
                T, n = shape
                sc = space_chunk or max(1, min(n, int(CHUNK_MB * 2**20 / (8 * T))))
                arr = g.create_array("snapshots", shape=(0, T, n), chunks=(1, T, sc), dtype="f8",
                                     compressors=compressors)
            elif Z.shape[1:] != shape:
                raise DataError(f"chunk {j} has trajectories of shape {Z.shape[1:]}, the first had {shape}")
            arr.append(Z, axis=0)
            all_params.append(p)
            m += Z.shape[0]
        if arr is None:
            raise DataError("no trajectories to write")
        g.create_array("params", data=np.concatenate(all_params))
        g.attrs.update({"format": FORMAT, "dt": dt})
    return path


def open_snapshots(path) -> SnapshotStore:
    """The store of :func:`write_snapshots` at ``path``, its snapshots a lazy dask array; checked for its
    format, its arrays and their shapes (a :class:`DataError` names what is missing or wrong)."""
    import dask.array as da
    import zarr

    path = Path(path)
    if not path.is_dir():
        raise DataError(f"no snapshot store at {path}")
    try:
        g = zarr.open_group(str(path), mode="r")
    except Exception as e:  # noqa: BLE001 - zarr raises several kinds for a folder that is no group
        raise DataError(f"{path} is not a zarr group: {e}") from None
    if g.attrs.get("format") != FORMAT:
        raise DataError(f"{path} is not a dualest snapshot store (format {g.attrs.get('format')!r}, "
                        f"expected {FORMAT!r})")
    for name in ("snapshots", "params"):
        if name not in g:
            raise DataError(f"the snapshot store {path} has no array {name!r}")
    snaps, params = g["snapshots"], np.asarray(g["params"][...], dtype=float)
    if snaps.ndim != 3:
        raise DataError(f"the snapshots of {path} must be (trajectory, time, space), got shape {snaps.shape}")
    if params.shape != (snaps.shape[0],):
        raise DataError(f"the store {path} has {params.shape} params for {snaps.shape[0]} trajectories")
    return SnapshotStore(da.from_zarr(snaps), params, float(g.attrs["dt"]), path)


def _block(b: np.ndarray, order) -> np.ndarray:
    """One block ``(m, T, nc)`` of the store, its trajectories in node order, as ``(m T, nc)`` rows."""
    b = b if order is None else b[order]
    return np.ascontiguousarray(b).reshape(-1, b.shape[2])


def _gram_block(b, order, rows=None):
    Zb = _block(b, order)
    return _gram(Zb if rows is None else Zb[rows])


def _xt_block(b, order, xi, W):
    return _block(b, order)[xi].T @ W


def _times_block(b, order, Q):
    return _block(b, order) @ Q


def _tree_sum(parts):
    """The sum of delayed arrays, added pairwise (each addition holds two partial sums and their sum)."""
    from dask import delayed

    add = delayed(np.add, pure=True)
    while len(parts) > 1:
        parts = [add(parts[i], parts[i + 1]) if i + 1 < len(parts) else parts[i] for i in range(0, len(parts), 2)]
    return parts[0]


def block_width(N: int, n: int, stored: int, block_mb: float) -> int:
    """Columns of space per task: about ``block_mb`` of all ``N`` snapshots, in whole stored chunks of
    ``stored`` columns when one fits (so a task reads whole chunks and nothing is rechunked)."""
    nc = max(1, min(n, int(block_mb * 2**20 / (8 * N))))
    return stored * (nc // stored) if stored <= nc else nc


class DaskPasses:
    """The passes of :func:`dualest.rom.tall.fit_from_passes` (see :class:`dualest.rom.tall.ArrayPasses`)
    over a dask array ``Z (m, T, n)`` in stored order, ``order`` its trajectories' node order: one task
    per block of space (all ``m T`` snapshots of about ``block_mb`` of space; a store read with
    :func:`block_width`'s chunks is read region by region, nothing rechunked), partial sums added pairwise,
    so a worker holds a block and a few ``N x N`` partial Gram matrices at most."""

    def __init__(self, Z, order=None, block_mb: float = 64.0):
        m, T, n = Z.shape
        nc = block_width(m * T, n, Z.chunks[2][0], block_mb)
        self.shape = (m, T, n)
        self.Z = Z.rechunk((m, T, nc))  # a no-op for a store read with these chunks
        self.order = None if order is None or np.array_equal(order, np.arange(m)) else np.asarray(order)
        self.blocks = list(self.Z.to_delayed().ravel())

    def _compute(self, x):
        import dask

        return dask.compute(x)[0]

    def gram(self, trajs=None) -> np.ndarray:
        from dask import delayed

        T = self.shape[1]
        rows = None if trajs is None else (np.asarray(trajs)[:, None] * T + np.arange(T)).reshape(-1)
        f = delayed(_gram_block, pure=True)
        return self._compute(_tree_sum([f(b, self.order, rows) for b in self.blocks]))

    def xt_times(self, W: np.ndarray) -> np.ndarray:
        from dask import delayed

        m, T, _ = self.shape
        xi = (np.arange(m)[:, None] * T + np.arange(T - 1)).reshape(-1)
        Wd = delayed(np.asarray(W, dtype=float).reshape(len(xi), -1), pure=True)
        f = delayed(_xt_block, pure=True)
        return np.concatenate(self._compute([f(b, self.order, xi, Wd) for b in self.blocks]))

    def times(self, Q: np.ndarray) -> np.ndarray:
        import dask.array as da
        from dask import delayed

        m, T, _ = self.shape
        Q = np.asarray(Q, dtype=float)
        Qs = da.from_array(Q, chunks=(self.Z.chunks[2], Q.shape[1])).to_delayed().ravel()
        f = delayed(_times_block, pure=True)
        return self._compute(_tree_sum([f(b, self.order, q) for b, q in zip(self.blocks, Qs)])).reshape(m, T, -1)


def fit_models_outofcore(store, rank: int, *, weights: WeightFunction | None = None, local_fit: str = "dmd",
                         local_rank: int | None = None, degree: int = 1, ridge: float | LeaveOneOut = LeaveOneOut(),
                         method: str = "gram", oversample: int = 10, power_iters: int = 2, seed: int = 0,
                         block_mb: float = 64.0, return_info: bool = False):
    """Robust and polytopic ROMs from a snapshot store (a path or :func:`open_snapshots`'s result).

    The same :class:`Models` (and, with ``return_info``, :class:`dualest.rom.tall.FitInfo`) as
    :func:`dualest.rom.fit_models` with ``method`` ``"gram"`` (method of snapshots) or ``"randomized"``
    on the data in memory (equal to round-off); the options are :func:`dualest.rom.fit_models`'s.
    ``block_mb`` bounds the snapshots one task holds (see the module docstring for peak memory).
    Passes over the store: two for ``"gram"``; for ``"randomized"`` about ``2 power_iters + 3`` plus one
    per node (each node's Gram block reads every region and keeps that node's rows), so out of core the
    method of snapshots is the cheaper one unless the Gram matrix itself is too big for a worker.
    """
    _check_method(method)
    if not isinstance(rank, (int, np.integer)) or rank < 1:
        raise ConfigError(f"rank must be a positive integer, got {rank!r}")
    if local_fit not in ("dmd", "joint"):
        raise ConfigError(f"unknown local_fit {local_fit!r}; expected 'dmd' or 'joint'")
    import dask.array as da

    if not isinstance(store, SnapshotStore):
        store = open_snapshots(store)
    nodes = training_nodes(store.params)
    m, T, n = store.snapshots.shape
    nc = block_width(m * T, n, store.snapshots.chunks[2][0], block_mb)
    Z = da.from_zarr(str(store.path), component="snapshots", chunks=(m, T, nc))  # a task reads its region
    return fit_from_passes(DaskPasses(Z, nodes.order, block_mb), nodes, rank,
                           weights=SoftmaxWeights() if weights is None else weights, local_fit=local_fit,
                           local_rank=local_rank, degree=degree, ridge=ridge, method=method, oversample=oversample,
                           power_iters=power_iters, seed=seed, return_info=return_info)
