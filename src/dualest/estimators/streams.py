"""Many measurement streams through dask: chunks of streams to the compiled kernels, estimates to zarr.

:func:`run_streams` estimates ``ys (streams, time, m)``, a dask array (e.g. read from zarr, larger than
memory), chunk of streams by chunk of streams: each task runs the compiled engine
(:func:`dualest.estimators.engine.run`, ``engine="numba"``) on its chunk and writes the rows of every
:class:`~dualest.estimators.params.Estimate` field into a zarr store, so neither the measurements nor the
estimates are ever held whole.  Each stream is independent, so the estimates equal those of one
in-process batched run (:func:`dualest.pipeline.run`: ``p_var`` includes ``fp.p_model_var``), bit for bit.  The tasks run on the given ``dask.distributed`` client, else on
dask's current scheduler (an active client, or threads); on a cluster of several machines ``out`` must be
on storage they share.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from .engine import params_for, run
from .params import Estimate, with_model_error
from .spec import EstimatorSpec

FORMAT = "dualest-stream-estimates/1"


def _run_block(ys, *, fp, spec, p_true, path, fields, threads, block_info=None):
    """One chunk of streams: the compiled run, its rows written into the store at ``path``."""
    import zarr

    lo, hi = block_info[0]["array-location"][0]
    params = params_for(spec, fp, None if p_true is None else p_true[lo:hi])
    est = run(spec, params, ys, engine="numba", threads=threads)
    if spec.estimates_p:  # as dualest.pipeline.run: every estimate of p reports the model's own error too
        est = with_model_error(est, fp.adaptive.centers, fp.p_model_var, getattr(spec, "weights", None))
    g = zarr.open_group(path, mode="r+")
    for f in fields:
        g[f][lo:hi] = np.asarray(getattr(est, f))
    return np.zeros(hi - lo, dtype=np.int8)


def run_streams(fp, spec: EstimatorSpec, ys, out, *, p_true=None, client=None, threads: int = 1,
                fields=None, overwrite: bool = False) -> Path:
    """Estimate every stream of ``ys (streams, time, m)`` (a dask or NumPy array; NaN = missing sensor)
    with ``spec`` on the parameters ``fp`` (:class:`~dualest.estimators.params.FilterParams`), into the
    zarr store ``out``; returns ``out``.

    The store holds one array per :class:`~dualest.estimators.params.Estimate` field (``fields``: a subset,
    default all), ``(streams, time, ...)``, chunked as ``ys``'s streams; written to a temporary folder and
    renamed onto ``out`` when every chunk is done (``overwrite`` replaces an existing store).  ``p_true``
    ``(streams,)``: the true parameter of each stream, for the known-p KF.  ``client``: a
    ``dask.distributed.Client`` to run on (default: dask's current scheduler); ``threads``: the compiled
    kernel's threads within one task (1 suits one worker thread per core).
    """
    import dask.array as da
    import jax
    import zarr

    from ..data.files import atomic_dir

    if not isinstance(spec, EstimatorSpec):
        raise ConfigError(f"spec must be an EstimatorSpec, got {type(spec).__name__}")
    if not isinstance(ys, da.Array):
        ys = da.from_array(np.asarray(ys, dtype=float))
    if ys.ndim != 3:
        raise DataError(f"measurement streams must be (streams, time, m), got shape {ys.shape}")
    S, T, m = ys.shape
    fp = jax.tree_util.tree_map(np.asarray, fp)
    if p_true is not None:
        p_true = np.asarray(p_true, dtype=float).reshape(-1)
        if p_true.shape != (S,):
            raise DataError(f"p_true needs one value per stream: {p_true.shape[0]} for {S} streams")
    probe = run(spec, params_for(spec, fp, None if p_true is None else p_true[:1]), np.zeros((1, 2, m)),
                engine="numba", threads=1)  # checks the sensors' count; gives each field's shape and dtype
    have = [f for f in Estimate._fields if getattr(probe, f) is not None]
    fields = have if fields is None else list(fields)
    unknown = sorted(set(fields) - set(have))
    if unknown:
        raise ConfigError(f"unknown estimate fields {unknown}; expected some of {have}")
    c = ys.chunks[0][0]
    ys = ys.astype(float).rechunk({0: c, 1: -1, 2: -1})  # uniform chunks of streams: one zarr chunk per task
    out = Path(out)
    with atomic_dir(out, overwrite=overwrite) as tmp:
        g = zarr.open_group(str(tmp), mode="w")
        for f in fields:
            a = np.asarray(getattr(probe, f))
            g.create_array(f, shape=(S, T, *a.shape[2:]), chunks=(c, T, *a.shape[2:]), dtype=a.dtype,
                           compressors=None)
        g.attrs.update({"format": FORMAT, "estimator": spec.id, "fields": fields})
        task = ys.map_blocks(_run_block, fp=fp, spec=spec, p_true=p_true, path=str(tmp), fields=tuple(fields),
                             threads=threads, drop_axis=[1, 2], dtype=np.int8, meta=np.empty(0, dtype=np.int8))
        if client is not None:
            client.compute(task).result()
        else:
            task.compute()
    return out


def open_estimates(path) -> dict:
    """The estimates of :func:`run_streams` at ``path``: a dict field -> zarr array (read lazily)."""
    import zarr

    path = Path(path)
    if not path.is_dir():
        raise DataError(f"no stream estimates at {path}")
    g = zarr.open_group(str(path), mode="r")
    if g.attrs.get("format") != FORMAT:
        raise DataError(f"{path} is not a store of stream estimates (format {g.attrs.get('format')!r})")
    missing = [f for f in g.attrs["fields"] if f not in g]
    if missing:
        raise DataError(f"the stream estimates at {path} lack the arrays {missing}")
    return {f: g[f] for f in g.attrs["fields"]}
