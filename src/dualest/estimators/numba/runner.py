"""Whole trajectories and single steps: the run kernels, their threads, and :func:`run` / :func:`step`.

The run kernels filter trajectories ``rows[0] .. rows[1] - 1`` of a batch, each from its
row of a carry with one row per trajectory, into which they write the final state (the
filter itself works on a fresh copy of the row: measured faster than working on the rows
in place, by up to 10 % for the KF at r = 20), and write the per-step estimates into an
:class:`~dualest.estimators.numba.structs.Outputs`; they release the GIL, so that threads share a
batch (each trajectory is independent, so the numbers do not depend on the threads).
The ``*_once`` kernels are one step of one trajectory called from Python, in place on a
copy of the given carry that :func:`step` makes (so that the given one is never modified).
"""

from __future__ import annotations

import os
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
from numba import njit, typeof

from .. import params as est
from ..params import Estimate
from ...errors import DataError
from .jkf import jkf_step, jkf_step1, jkf_step2, jkf_work
from .kf import kf_step, kf_work
from .mkf import mkf_step, mkf_step1, mkf_step2, mkf_work
from .mmkf import mmkf_step, mmkf_work
from .prepare import Prepared, as_carry, batch_rows, check_ys, init_carry
from .structs import Carry, JKFCarry, MKFCarry, MMKFCarry, Outputs, StepOut, adaptive_model_at, kf_model_at


class Result(NamedTuple):
    """Output of :func:`run`: ``estimates``, an :class:`dualest.estimators.Estimate` of NumPy arrays with
    leading axes ``(batch, time)`` (``innovation`` included), and ``final``, the last posterior
    (a :class:`~dualest.estimators.numba.structs.Carry`, :class:`~dualest.estimators.numba.structs.JKFCarry`,
    :class:`~dualest.estimators.numba.structs.MKFCarry` or :class:`~dualest.estimators.numba.structs.MMKFCarry`,
    one row per sequence)."""

    estimates: est.Estimate
    final: Carry | JKFCarry | MKFCarry | MMKFCarry


# =========================================================================== kernels


@njit(cache=True, _nrt=False)
def _record(out, b, t, mean, P, off, nis, k):
    """The step's x, x_var (the state entries from ``off``), nis and number of sensors into ``out``."""
    r = out.x.shape[2]
    for i in range(r):
        out.x[b, t, i] = mean[off + i]
        out.x_var[b, t, i] = P[off + i, off + i]
    out.nis[b, t] = nis
    out.n_reported[b, t] = k


@njit(cache=True)
def _put(dst, b, src):
    """``dst[b] = src`` for a C-contiguous ``src`` of ``dst[b]``'s shape, element by element: numba's array
    assignment checks the shapes and compiles, for its error message, string formatting that costs a run
    kernel seconds of its first compile (measured: about 3 s of the jKF's 18 s)."""
    row = dst[b].reshape(src.size)
    flat = src.reshape(src.size)
    for i in range(src.size):
        row[i] = flat[i]


@njit(cache=True, nogil=True)
def kf_run(rows, mdl, carry, ys, out):
    """The KF over trajectories ``rows`` of ``ys (B, T, m)``; ``mdl`` a batched :class:`KFModel`."""
    wk = kf_work(carry.mean.shape[1], ys.shape[2])
    for b in range(rows[0], rows[1]):
        mb = kf_model_at(mdl, b)
        c = Carry(carry.mean[b].copy(), carry.cov[b].copy())
        for t in range(ys.shape[1]):
            nis, k = kf_step(mb, c, ys[b, t], wk, out.innovation[b, t])
            _record(out, b, t, c.mean, c.cov, 0, nis, k)
        _put(carry.mean, b, c.mean)
        _put(carry.cov, b, c.cov)


@njit(cache=True, inline="always")
def _jkf_rows(rows, mdl, wa, sig, carry, ys, out, step):
    """The joint UKF over trajectories ``rows`` with the step ``step`` (one of d's class); ``mdl`` a batched
    :class:`AdaptiveModel`, ``carry`` a :class:`JKFCarry` over ``[p; x]``."""
    d = mdl.lo.shape[1]
    wk = jkf_work(carry.mean.shape[1] - d, ys.shape[2], mdl.ops.shape[1], d)
    for b in range(rows[0], rows[1]):
        mb = adaptive_model_at(mdl, b)
        c = JKFCarry(carry.mean[b].copy(), carry.cov[b].copy(), carry.drift[b].copy())
        for t in range(ys.shape[1]):
            nis, k = step(mb, wa, sig, c, ys[b, t], wk, out.innovation[b, t])
            _record(out, b, t, c.mean, c.cov, d, nis, k)
            for i in range(d):
                out.p[b, t, i] = c.mean[i]
                out.p_var[b, t, i] = wk.pv[2, i]  # the reported variance (jkf.JKFWork)
        _put(carry.mean, b, c.mean)
        _put(carry.cov, b, c.cov)
        _put(carry.drift, b, c.drift)


@njit(cache=True, nogil=True)
def jkf_run(rows, mdl, wa, sig, carry, ys, out):
    """The joint UKF over trajectories ``rows`` (any d; :data:`JKF_RUNS` for d = 1, 2)."""
    _jkf_rows(rows, mdl, wa, sig, carry, ys, out, jkf_step)


@njit(cache=True, nogil=True)
def jkf_run1(rows, mdl, wa, sig, carry, ys, out):
    """:func:`jkf_run` for d = 1."""
    _jkf_rows(rows, mdl, wa, sig, carry, ys, out, jkf_step1)


@njit(cache=True, nogil=True)
def jkf_run2(rows, mdl, wa, sig, carry, ys, out):
    """:func:`jkf_run` for d = 2."""
    _jkf_rows(rows, mdl, wa, sig, carry, ys, out, jkf_step2)


@njit(cache=True, _nrt=False)
def _param_out(param, rv, d, p, p_var):
    """The mKF's mean of p from its ``[p (d), cov p (d x d), drift (d)]`` into ``p (d,)``, and the variances
    its step reported, ``rv (d,)`` (mkf.MKFWork), into ``p_var (d,)``."""
    for i in range(d):
        p[i] = param[i]
        p_var[i] = rv[i]


@njit(cache=True, inline="always")
def _mkf_rows(rows, mdl, wa, sig, fl, carry, ys, out, step):
    """The mKF over trajectories ``rows`` with the step ``step`` (one of d's class); ``carry`` an :class:`MKFCarry` (its sensitivity stays as given
    unless ``fl.recurrent``)."""
    d = mdl.lo.shape[1]
    wk = mkf_work(carry.mean.shape[1], ys.shape[2], mdl.ops.shape[1], d)
    for b in range(rows[0], rows[1]):
        mb = adaptive_model_at(mdl, b)
        c = MKFCarry(carry.mean[b].copy(), carry.cov[b].copy(), carry.param[b].copy(), carry.sensitivity[b].copy())
        for t in range(ys.shape[1]):
            nis, k = step(mb, wa, sig, fl, c, ys[b, t], wk, out.innovation[b, t])
            _record(out, b, t, c.mean, c.cov, 0, nis, k)
            _param_out(c.param, wk.rv, d, out.p[b, t], out.p_var[b, t])
        _put(carry.mean, b, c.mean)
        _put(carry.cov, b, c.cov)
        _put(carry.param, b, c.param)
        _put(carry.sensitivity, b, c.sensitivity)


@njit(cache=True, nogil=True)
def mkf_run(rows, mdl, wa, sig, fl, carry, ys, out):
    """The mKF over trajectories ``rows`` (any d; :data:`MKF_RUNS` for d = 1, 2)."""
    _mkf_rows(rows, mdl, wa, sig, fl, carry, ys, out, mkf_step)


@njit(cache=True, nogil=True)
def mkf_run1(rows, mdl, wa, sig, fl, carry, ys, out):
    """:func:`mkf_run` for d = 1."""
    _mkf_rows(rows, mdl, wa, sig, fl, carry, ys, out, mkf_step1)


@njit(cache=True, nogil=True)
def mkf_run2(rows, mdl, wa, sig, fl, carry, ys, out):
    """:func:`mkf_run` for d = 2."""
    _mkf_rows(rows, mdl, wa, sig, fl, carry, ys, out, mkf_step2)


@njit(cache=True, nogil=True)
def mmkf_run(rows, mdl, args, carry, ys, out):
    """The MMKF over trajectories ``rows``; ``carry`` an :class:`MMKFCarry` (``means (B, q, r)``, ``covs``, ``logp``)."""
    wk = mmkf_work(carry.means.shape[2], ys.shape[2], mdl.ops.shape[1])
    for b in range(rows[0], rows[1]):
        mb = adaptive_model_at(mdl, b)
        c = MMKFCarry(carry.means[b].copy(), carry.covs[b].copy(), carry.logp[b].copy())
        for t in range(ys.shape[1]):
            nis, k = mmkf_step(mb, args, c, ys[b, t], wk, out.x[b, t], out.x_var[b, t], out.innovation[b, t],
                               out.p[b, t], out.p_var[b, t])
            out.nis[b, t] = nis
            out.n_reported[b, t] = k
        _put(carry.means, b, c.means)
        _put(carry.covs, b, c.covs)
        _put(carry.logp, b, c.logp)


@njit(cache=True, _nrt=False)
def _first_inf(y):
    for s in range(y.shape[0]):
        if np.isinf(y[s]):
            return s
    return -1


@njit(cache=True, _nrt=False)
def _step_out(mean, P, off, out):
    for i in range(out.x.shape[0]):
        out.x[i] = mean[off + i]
        out.x_var[i] = P[off + i, off + i]


@njit(cache=True, _nrt=False)
def kf_once(mdl, carry, y, out, wk):
    """One KF step of one trajectory in place on ``carry`` (a :class:`Carry` of one row) with the measurement
    ``y`` and the workspace ``wk``; writes ``out`` (a :class:`StepOut`, its ``p`` and ``p_var`` untouched) and
    returns ``(nis, k)``, ``k = -1 - s`` if sensor ``s`` is infinite (then nothing is computed)."""
    bad = _first_inf(y)
    if bad >= 0:
        return 0.0, -1 - bad
    c = Carry(carry.mean[0], carry.cov[0])
    nis, k = kf_step(mdl, c, y, wk, out.innovation)
    _step_out(c.mean, c.cov, 0, out)
    return nis, k


@njit(cache=True, _nrt=False, inline="always")
def _jkf_one(mdl, wa, sig, carry, y, out, wk, step):
    """One joint-UKF step of one trajectory (as :func:`kf_once`, ``carry`` a :class:`JKFCarry`; writes p and its
    variances into ``out``)."""
    bad = _first_inf(y)
    if bad >= 0:
        return 0.0, -1 - bad
    c = JKFCarry(carry.mean[0], carry.cov[0], carry.drift[0])
    nis, k = step(mdl, wa, sig, c, y, wk, out.innovation)
    d = mdl.lo.shape[0]
    _step_out(c.mean, c.cov, d, out)
    for i in range(d):
        out.p[i] = c.mean[i]
        out.p_var[i] = wk.pv[2, i]  # the reported variance (jkf.JKFWork)
    return nis, k


@njit(cache=True, _nrt=False, inline="always")
def _mkf_one(mdl, wa, sig, fl, carry, y, out, wk, step):
    """One mKF step of one trajectory (as :func:`kf_once`, ``carry`` an :class:`MKFCarry`; writes p and its
    variances into ``out``)."""
    bad = _first_inf(y)
    if bad >= 0:
        return 0.0, -1 - bad
    c = MKFCarry(carry.mean[0], carry.cov[0], carry.param[0], carry.sensitivity[0])
    nis, k = step(mdl, wa, sig, fl, c, y, wk, out.innovation)
    _step_out(c.mean, c.cov, 0, out)
    _param_out(c.param, wk.rv, mdl.lo.shape[0], out.p, out.p_var)
    return nis, k


@njit(cache=True, _nrt=False)
def jkf_once(mdl, wa, sig, carry, y, out, wk):
    """:func:`_jkf_one` with :func:`jkf_step` (any d)."""
    return _jkf_one(mdl, wa, sig, carry, y, out, wk, jkf_step)


@njit(cache=True, _nrt=False)
def jkf_once1(mdl, wa, sig, carry, y, out, wk):
    """:func:`jkf_once` for d = 1."""
    return _jkf_one(mdl, wa, sig, carry, y, out, wk, jkf_step1)


@njit(cache=True, _nrt=False)
def jkf_once2(mdl, wa, sig, carry, y, out, wk):
    """:func:`jkf_once` for d = 2."""
    return _jkf_one(mdl, wa, sig, carry, y, out, wk, jkf_step2)


@njit(cache=True, _nrt=False)
def mkf_once(mdl, wa, sig, fl, carry, y, out, wk):
    """:func:`_mkf_one` with :func:`mkf_step` (any d)."""
    return _mkf_one(mdl, wa, sig, fl, carry, y, out, wk, mkf_step)


@njit(cache=True, _nrt=False)
def mkf_once1(mdl, wa, sig, fl, carry, y, out, wk):
    """:func:`mkf_once` for d = 1."""
    return _mkf_one(mdl, wa, sig, fl, carry, y, out, wk, mkf_step1)


@njit(cache=True, _nrt=False)
def mkf_once2(mdl, wa, sig, fl, carry, y, out, wk):
    """:func:`mkf_once` for d = 2."""
    return _mkf_one(mdl, wa, sig, fl, carry, y, out, wk, mkf_step2)


@njit(cache=True, _nrt=False)
def mmkf_once(mdl, args, carry, y, out, wk):
    """One MMKF step of one trajectory (as :func:`kf_once`, ``carry`` an :class:`MMKFCarry`; writes p and its
    variances into ``out``)."""
    bad = _first_inf(y)
    if bad >= 0:
        return 0.0, -1 - bad
    c = MMKFCarry(carry.means[0], carry.covs[0], carry.logp[0])
    return mmkf_step(mdl, args, c, y, wk, out.x, out.x_var, out.innovation, out.p, out.p_var)


# =========================================================================== threads

_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """The shared worker threads (one per CPU, or ``workers`` if more), created on first use."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < workers:
            if _POOL is not None:
                _POOL.shutdown(wait=False)  # its running tasks finish; new ones go to the larger pool
            _POOL_SIZE = max(workers, os.cpu_count() or 1)
            _POOL = ThreadPoolExecutor(max_workers=_POOL_SIZE, thread_name_prefix="dualest-nb")
        return _POOL


def _launch(kernel, B: int, args: tuple, threads: int) -> None:
    """Run ``kernel(rows, *args)`` over ``range(B)``: inline, or on ``threads`` threads that take chunks of
    rows from a shared queue as they finish (robust to cores shared with other jobs)."""
    if threads <= 1 or B <= 1:
        kernel((0, B), *args)
        return
    threads = min(threads, B)
    n_chunks = min(B, 4 * threads)
    edges = np.linspace(0, B, n_chunks + 1).astype(int)
    chunks = deque((int(b0), int(b1)) for b0, b1 in zip(edges[:-1], edges[1:]) if b1 > b0)

    def worker():
        while True:
            try:
                rows = chunks.popleft()
            except IndexError:
                return
            kernel(rows, *args)

    for f in [_pool(threads).submit(worker) for _ in range(threads)]:
        f.result()


# =========================================================================== Python API


def run(prep: Prepared, ys, carry=None, threads: int | None = None) -> Result:
    """Filter every sequence of ``ys (batch, time, m)`` (NaN = missing sensor) from ``carry`` (default: the prior).

    ``carry``: a :class:`~dualest.estimators.numba.structs.Carry` / ``JKFCarry`` / ``MKFCarry`` / ``MMKFCarry``
    (or tuple of its arrays,
    see :func:`dualest.estimators.numba.prepare.as_carry`) with leading axes of 1 or batch, e.g. the
    ``final`` of a previous run; ``threads``: threads across sequences (default: one per CPU).
    """
    ys = check_ys(ys, prep.m)
    B, T = ys.shape[:2]
    if prep.batch not in (1, B):
        raise DataError(f"the parameters have a batch axis of {prep.batch}, but there are {B} sequences")
    start = prep.prior if carry is None else as_carry(prep, carry, B)
    final = start.__class__(*(batch_rows(a, B) for a in start))
    r, d = prep.r, prep.d
    out = Outputs(np.empty((B, T, r)), np.empty((B, T, r)), np.empty((B, T, d)), np.zeros((B, T, d)),
                  np.empty((B, T)), np.empty((B, T), np.int64), np.empty((B, T, prep.m)))
    threads = (os.cpu_count() or 1) if threads is None else int(threads)
    if prep.kind == "kf":
        _launch(kf_run, B, (prep.model, final, ys, out), threads)
        out.p[:] = batch_rows(prep.p, B).reshape(B, 1, d)
    elif prep.kind == "jkf":
        _launch(JKF_RUNS.get(d, jkf_run), B, (prep.model, prep.weights, prep.sigma, final, ys, out), threads)
    elif prep.kind == "mkf":
        _launch(MKF_RUNS.get(d, mkf_run), B, (prep.model, prep.weights, prep.sigma, prep.flags, final, ys, out), threads)
    else:
        _launch(mmkf_run, B, (prep.model, prep.flags, final, ys, out), threads)
    if not prep.vector:  # a scalar parameter: p and p_var (B, T)
        out = out._replace(p=out.p.reshape(B, T), p_var=out.p_var.reshape(B, T))
    return Result(est.Estimate(*out), final)


_F8 = np.dtype(np.float64)
# The jKF's and mKF's kernels for each class of d (see dualest.estimators.numba.jkf.jkf_step): a d of its own
# (d = 1, 2: d a constant in the compiled code), any other d the generic kernel; chosen here, so that a first use
# compiles one class only.
JKF_RUNS = {1: jkf_run1, 2: jkf_run2}
MKF_RUNS = {1: mkf_run1, 2: mkf_run2}
_ONCE = {("kf", 0): kf_once, ("jkf", 0): jkf_once, ("jkf", 1): jkf_once1, ("jkf", 2): jkf_once2,
         ("mkf", 0): mkf_once, ("mkf", 1): mkf_once1, ("mkf", 2): mkf_once2, ("mmkf", 0): mmkf_once}
_ENTRY: dict = {}


def _once_key(prep: Prepared) -> tuple:
    """The key of ``prep``'s one-step kernel in :data:`_ONCE`: its kind and class of d (0: any d)."""
    if prep.kind in ("jkf", "mkf") and prep.d in (1, 2):
        return prep.kind, prep.d
    return prep.kind, 0


def _settings(prep: Prepared) -> tuple:
    if prep.kind == "kf":
        return (prep.one,)
    if prep.kind == "jkf":
        return (prep.one, prep.weights, prep.sigma)
    if prep.kind == "mmkf":
        return (prep.one, prep.flags)
    return (prep.one, prep.weights, prep.sigma, prep.flags)


def _entry(prep: Prepared):
    """The compiled one-step function of ``prep.kind``, called without numba's per-call type dispatch.

    Every argument :func:`step` passes has the types of the canonical ones used here
    (:func:`step` checks the carry and the measurement, :func:`dualest.estimators.numba.prepare` builds
    the model, :func:`_workspace` the scratch), so one signature serves every call; it is
    compiled (or loaded from the disk cache) on first use.
    """
    key = _once_key(prep)
    ent = _ENTRY.get(key)
    if ent is None:
        out = StepOut(np.empty(prep.r), np.empty(prep.r), np.empty(prep.m), np.empty(prep.d), np.empty(prep.d))
        args = (*_settings(prep), init_carry(prep), np.zeros(prep.m), out, _workspace(prep))
        ent = _ONCE[key].compile(tuple(typeof(a) for a in args))
        _ENTRY[key] = ent
    return ent


_LOCAL = threading.local()


def _workspace(prep: Prepared):
    """This thread's scratch for one step of ``prep``'s kind and sizes (a step overwrites it and keeps nothing
    in it, so that reusing it across calls and carries is safe; one per thread, so that threads may step
    at the same time)."""
    cache = _LOCAL.__dict__.setdefault("work", {})
    q = 0 if prep.kind == "kf" else prep.one.ops.shape[0]
    key = (prep.kind, prep.r, prep.m, q, prep.d)
    wk = cache.get(key)
    if wk is None:
        if prep.kind == "kf":
            wk = kf_work(prep.r, prep.m)
        elif prep.kind == "mmkf":
            wk = mmkf_work(prep.r, prep.m, q)
        else:
            wk = {"jkf": jkf_work, "mkf": mkf_work}[prep.kind](prep.r, prep.m, q, prep.d)
        cache[key] = wk
    return wk


class MeasurementError(DataError):
    """A measurement given to :func:`step` that is not ``m`` finite numbers or NaN."""


_tuple_new = tuple.__new__  # builds a NamedTuple without its Python-level __new__ (a third of a microsecond each)
_S8 = (8,)


def _as_y(y, m: int) -> np.ndarray:
    try:
        y = np.ascontiguousarray(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MeasurementError(f"must be numeric ({exc})") from None
    if y.shape != (m,):
        raise MeasurementError(f"expected shape ({m},) for {m} sensors, got {y.shape}")
    return y


_nd = np.ndarray


def step(prep: Prepared, carry, y) -> tuple[Carry | JKFCarry | MKFCarry | MMKFCarry, est.Estimate]:
    """One predict/update of one sequence with the measurement ``y (m,)`` (NaN = missing sensor).

    ``prep`` must hold the parameters of one sequence (``prep.batch == 1``) and ``carry`` have
    rows of one (as :func:`dualest.estimators.numba.init_carry` gives them).  Returns a new carry (the
    given one is not modified) and the step's :class:`dualest.estimators.Estimate`:
    ``x (r,)``, ``x_var (r,)``, ``innovation (m,)``, Python scalars ``nis``, ``n_reported`` and ``p``,
    ``p_var`` (Python scalars for a scalar parameter, new ``(d,)`` arrays for a vector one).  Raises :class:`MeasurementError` (a :class:`~dualest.errors.DataError`) for a
    misshaped, non-numeric or infinite ``y``, before any computation.

    Built for a per-measurement loop: the parameters are not validated again, arrays are
    checked by type, shape and strides only (anything else goes through
    :func:`~dualest.estimators.numba.prepare.as_carry`), and the compiled step is called without
    numba's type dispatch (see :func:`_entry`).
    """
    one = prep.one
    if one is None:
        raise DataError(f"step takes the parameters of one sequence; these have a batch axis of {prep.batch}")
    if y.__class__ is not _nd or y.dtype is not _F8 or y.strides != _S8 or y.shape[0] != prep.m:
        y = _as_y(y, prep.m)
    kind = prep.kind
    prior = prep.prior
    if carry.__class__ is prior.__class__:
        mean, cov = carry[0], carry[1]
        pm, pc = prior[0], prior[1]
        ok = (mean.__class__ is _nd and cov.__class__ is _nd and mean.dtype is _F8 and cov.dtype is _F8
              and mean.shape == pm.shape and cov.shape == pc.shape and mean.strides == pm.strides
              and cov.strides == pc.strides)
        if ok and kind == "mkf":
            par, sen = carry[2], carry[3]
            pp, ps = prior[2], prior[3]
            ok = (par.__class__ is _nd and sen.__class__ is _nd and par.dtype is _F8 and sen.dtype is _F8
                  and par.shape == pp.shape and sen.shape == ps.shape and par.strides == pp.strides
                  and sen.strides == ps.strides)
        elif ok and kind in ("jkf", "mmkf"):  # the jKF's drift, the MMKF's logp
            lp, pl = carry[2], prior[2]
            ok = lp.__class__ is _nd and lp.dtype is _F8 and lp.shape == pl.shape and lp.strides == pl.strides
    else:
        ok = False
    if not ok:
        carry = as_carry(prep, carry, 1)
    last = _LOCAL.__dict__.get("last")  # (prep, entry, workspace, p and p_var scratch) of this thread's previous call
    if last is not None and last[0] is prep:
        ent, wk, pb, pvb = last[1], last[2], last[3], last[4]
    else:
        ent, wk = _entry(prep), _workspace(prep)
        pb, pvb = np.zeros(prep.d), np.zeros(prep.d)
        _LOCAL.last = (prep, ent, wk, pb, pvb)
    r = prep.r
    vector = prep.vector
    if vector:  # p and p_var are returned: new arrays
        pb, pvb = np.empty(prep.d), np.zeros(prep.d)
    x, x_var, inn = np.empty(r), np.empty(r), np.empty(prep.m)
    out = _tuple_new(StepOut, (x, x_var, inn, pb, pvb))
    if kind == "jkf":
        new = _tuple_new(JKFCarry, (carry[0].copy(), carry[1].copy(), carry[2].copy()))
        nis, k = ent(one, prep.weights, prep.sigma, new, y, out, wk)
    elif kind == "mkf":
        new = _tuple_new(MKFCarry, (carry[0].copy(), carry[1].copy(), carry[2].copy(), carry[3].copy()))
        nis, k = ent(one, prep.weights, prep.sigma, prep.flags, new, y, out, wk)
    elif kind == "mmkf":
        new = _tuple_new(MMKFCarry, (carry[0].copy(), carry[1].copy(), carry[2].copy()))
        nis, k = ent(one, prep.flags, new, y, out, wk)
    else:
        new = _tuple_new(Carry, (carry[0].copy(), carry[1].copy()))
        nis, k = ent(one, new, y, out, wk)
        if vector:
            pb[:] = prep.p[0]
        else:
            pb[0] = prep.p.item(0)
    if k < 0:
        raise MeasurementError(f"infinite value at sensor {-1 - k} (use NaN to mark a missing sensor value)")
    if vector:
        return new, _tuple_new(Estimate, (x, x_var, pb, pvb, nis, k, inn))
    return new, _tuple_new(Estimate, (x, x_var, pb.item(0), pvb.item(0), nis, k, inn))
