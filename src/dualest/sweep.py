"""Full-order sweeps as dask.distributed tasks: one task per case, on a local cluster or a running scheduler.

A *case* is one full-order run (a Burgers trajectory, an OpenFOAM case) whose function computes it and writes
its cache entry atomically (a temporary file or folder in the same place, then a rename, as every cache of the
package does), returning something small (its path).  :func:`run_cases` submits the cases to a
``dask.distributed`` client and gathers the results in order; the client is

* the one given, or
* ``Client(scheduler)`` for a scheduler's address (a cluster of one's own), or
* a ``LocalCluster`` of ``workers`` processes (one thread each: the cases are CPU-bound and release no GIL
  worth sharing), closed afterwards.

A case may need an earlier one's result (``after``: a cylinder case continued from the settled field of
another): it is submitted with the earlier case's future as an argument, so dask starts it when that one is
done and passes it the result; the cases that do not wait keep the other workers busy meanwhile.  The same
submission runs on ``threads`` of this process instead of dask (cases that are subprocesses, as OpenFOAM's, need
no worker processes): a thread waits for its case's dependency, which was submitted, so started, before it.

What a killed worker leaves: its case's task is rescheduled by the scheduler on another worker (dask reruns
the tasks of a worker that died, up to ``distributed.scheduler.allowed-failures`` times), and whatever the case
had half written is a temporary that no reader takes for an entry (a cylinder case: a folder without a current
marker, which the rerun rebuilds).  A finished case whose result died with its worker is recomputed if a later
case still needs it, which for a cached case is a read of its cache.  The scheduling is dask's own; nothing here
keeps state.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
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


def run_cases(fn: Callable[..., Any], cases: Sequence[Any], *, after: Sequence[int | None] | None = None,
              client=None, workers: int | None = None, scheduler: str | None = None, threads: int | None = None,
              log: Callable[[str], None] = lambda s: None) -> list:
    """``[fn(case) for case in cases]``, each call a task on a dask.distributed cluster (see the module
    docstring for which) or, with ``threads``, on that many threads of this process; gathered in order; an
    exception of a case is raised here, with its case named.

    ``after[i] = j`` (``j < i``) makes case ``i`` wait for case ``j``: it is called ``fn(case_i, result_j)``
    (``after[i] = None``: ``fn(case_i)``).
    """
    cases = list(cases)
    if not cases:
        return []
    deps = [None] * len(cases) if after is None else list(after)
    if len(deps) != len(cases):
        raise ConfigError(f"after: {len(deps)} entries for {len(cases)} cases")
    for i, j in enumerate(deps):
        if j is not None and not (isinstance(j, int) and 0 <= j < i):
            raise ConfigError(f"after[{i}] = {j!r}: a case can wait only for an earlier one (an index below {i})")
    if threads is not None:
        if client is not None or workers is not None or scheduler is not None:
            raise ConfigError("give threads or a dask cluster (client, workers, scheduler), not both")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ConfigError(f"threads must be a positive integer, got {threads!r}")
        with ThreadPoolExecutor(max_workers=threads) as pool:
            return _submit_all(lambda f, *a: pool.submit(_after, f, *a), fn, cases, deps)
    owned = client is None
    if owned:
        client, owned = make_client(workers, scheduler)
    try:
        submit = lambda f, *a: client.submit(f, *a, pure=False)  # noqa: E731
        out = _submit_all(submit, fn, cases, deps,
                          lambda: log(f"{len(cases)} case(s) submitted to "
                                      f"{len(client.scheduler_info()['workers'])} worker(s)"))
        return out
    finally:
        if owned:
            close_client(client)


def _after(fn, case, dep=None):
    """``fn(case)`` or, once the future ``dep`` is done, ``fn(case, dep.result())`` (the threads' executor)."""
    return fn(case) if dep is None else fn(case, dep.result())


def _submit_all(submit, fn, cases, deps, submitted=lambda: None) -> list:
    futures: list = []
    for case, j in zip(cases, deps):
        futures.append(submit(fn, case) if j is None else submit(fn, case, futures[j]))
    submitted()
    out = []
    for case, fut in zip(cases, futures):
        try:
            out.append(fut.result())
        except Exception as exc:
            exc.add_note(f"in the sweep's case {case!r}")
            raise
    return out


def close_client(client) -> None:
    """Close a client of :func:`make_client` and the local cluster it started, if any."""
    cluster = getattr(client, "cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()
