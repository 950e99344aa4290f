"""Full-order sweeps as dask.distributed tasks: one task per case, on a local cluster or a running scheduler.

A *case* is one full-order run (a Burgers trajectory, an OpenFOAM case) whose function computes it and writes
its cache entry atomically (a temporary file or folder in the same place, then a rename, as every cache of the
package does), returning something small (its path).  :func:`run_cases` submits the cases to a
``dask.distributed`` client and gathers the results in order; the client is

* the one given, or
* ``Client(scheduler)`` for a scheduler's address (a cluster of one's own), or
* a ``LocalCluster`` of ``workers`` processes (one thread each: the cases are CPU-bound and release no GIL
  worth sharing), closed afterwards.

What a killed worker leaves: its case's task is rescheduled by the scheduler on another worker (dask reruns
the tasks of a worker that died, up to ``distributed.scheduler.allowed-failures`` times), and whatever the case
had half written is a temporary that no reader takes for an entry.  The scheduling is dask's own; nothing here
keeps state.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from .errors import ConfigError


def make_client(workers: int | None = None, scheduler: str | None = None):
    """A ``dask.distributed`` client: of the scheduler at ``scheduler`` (an address), else of a new
    ``LocalCluster`` of ``workers`` single-threaded worker processes (default 2).  Returns ``(client, owned)``:
    ``owned`` is whether the caller should close it (and its cluster)."""
    from distributed import Client, LocalCluster

    if scheduler is not None and workers is not None:
        raise ConfigError("give either a scheduler address or a number of local workers, not both")
    if scheduler is not None:
        return Client(scheduler), True
    n = 2 if workers is None else workers
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"workers must be a positive integer, got {workers!r}")
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), True


def run_cases(fn: Callable[[Any], Any], cases: Sequence[Any], *, client=None, workers: int | None = None,
              scheduler: str | None = None, log: Callable[[str], None] = lambda s: None) -> list:
    """``[fn(case) for case in cases]``, each call a task on a dask.distributed cluster (see the module
    docstring for which), gathered in order; an exception of a case is raised here, with its case named."""
    cases = list(cases)
    if not cases:
        return []
    owned = client is None
    if owned:
        client, owned = make_client(workers, scheduler)
    try:
        futures = client.map(fn, cases, pure=False)
        log(f"{len(cases)} case(s) submitted to {len(client.scheduler_info()['workers'])} worker(s)")
        out = []
        for case, fut in zip(cases, futures):
            try:
                out.append(fut.result())
            except Exception as exc:
                exc.add_note(f"in the sweep's case {case!r}")
                raise
        return out
    finally:
        if owned:
            close_client(client)


def close_client(client) -> None:
    """Close a client of :func:`make_client` and the local cluster it started, if any."""
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()
