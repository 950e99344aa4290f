r"""Compiled (numba) engine of the paper's estimators: the maths of :mod:`dualest.estimators`, faster.

:mod:`dualest.estimators` is the reference: pure JAX ``init``/``step`` pairs run
by ``lax.scan``.  This package runs *the same filters* (same equations, same
:class:`~dualest.estimators.KFParams` / :class:`~dualest.estimators.AdaptiveParams`
pytrees, same sigma points, clip rule, missing-sensor rule and outputs, the
innovations included) as explicit compiled loops, for three uses where the JAX
path is slow on a CPU:

* one trajectory (a tight loop instead of ``lax.scan``'s per-step overhead);
* many trajectories (threads across trajectories, the kernels release the GIL; ``vmap``
  gains little on a CPU);
* one step at a time from Python (:mod:`dualest.online`), where a jitted JAX
  step costs 100+ us of dispatch per call and a compiled one a few us.

Equivalence with :mod:`dualest.estimators` is tested to ~1e-9 (means,
covariances, p, innovations) in ``tests/test_numba_equivalence.py`` and
``tests/test_numba_engine.py``.  Only the order of floating-point operations
differs, through the reformulations documented in :mod:`.jkf` (the joint UKF's
transition), :mod:`.linalg` (the measurement update) and :mod:`.mkf` (the modular
filter and its recurrent sensitivity).

API (module-level functions over plain NamedTuples, all picklable)::

    prep = prepare("jkf", params, weights=SoftmaxWeights())   # validate once
    res = run(prep, ys)                        # ys (batch, time, m): res.estimates, res.final
    carry = init_carry(prep)                   # or res.final of a one-sequence run
    carry, e = step(prep, carry, y)            # one measurement y (m,) of one sequence

Modules: :mod:`.weights` (weight functions and parameter coordinate), :mod:`.linalg`
(Cholesky, the masked Joseph update), :mod:`.kf`, :mod:`.jkf`, :mod:`.mkf`, :mod:`.mmkf` (one step of
each filter and its workspace), :mod:`.structs` (the kernels' argument tuples),
:mod:`.change` (p's variance when p changes), :mod:`.prepare` (validation), :mod:`.runner` (whole
trajectories, threads, single steps).  The jKF's and mKF's kernels are compiled per class of d (1, 2, any
other: d a constant in the first two), chosen in Python, so that a first use compiles its class only.

The parameter may be a vector of d components (``AdaptiveParams.centers (q, d)``, ``KFParams.p (d,)``), as
in the JAX reference: the same kernels, which lay a scalar parameter out as d = 1 (the estimates'
``p``, ``p_var`` then without the axis of components).

Weight functions supported: :class:`dualest.rom.SoftmaxWeights`,
:class:`dualest.rom.LinearInterpWeights` (multilinear on a tensor grid for a vector parameter) and, for a
vector parameter on scattered nodes, :class:`dualest.rom.BarycentricWeights` (its simplices in the model,
:mod:`.weights`); sigma points:
:class:`dualest.filters.unscented.MerweScaledSigmaPoints` (any alpha, beta,
kappa, jitter).  Anything else raises :class:`~dualest.errors.ConfigError`
(use the JAX estimators).

Reference counting: a step and everything it calls (the functions decorated with
``njit(..., _nrt=False)``) allocate nothing and return no array, so they are compiled
without numba's reference counting, whose increment and decrement of every array taken
out of an argument tuple would otherwise cost 5-10 % of a step.  Their arrays are owned
by their callers (the run and one-step kernels of :mod:`.runner`, which allocate the
workspaces); a function that allocates or returns an array keeps the default.

Threads: a batch is cut into chunks that ``threads`` worker threads (default: one
per CPU) take as they finish.  Kernels are compiled on first use and cached on
disk (numba ``cache=True``, next to these files or under ``NUMBA_CACHE_DIR``; stamped with the contents of
every file of this package, :mod:`._cache`, so that an edit of one file recompiles the kernels that call into it);
:func:`warmup` compiles them all and returns the seconds.
"""

from __future__ import annotations

import time

import numpy as np

from . import _cache

_cache.install()  # before any kernel is defined: numba picks a kernel's cache locator when it is decorated

from .prepare import KINDS, Prepared, check_options, init_carry, prepare, sigma_spec, weight_spec  # noqa: E402
from .runner import MeasurementError, Result, run, step  # noqa: E402
from .structs import Carry, JKFCarry, MKFCarry, MMKFCarry  # noqa: E402
from .weights import WeightArgs  # noqa: E402

__all__ = [
    "prepare",
    "init_carry",
    "run",
    "step",
    "warmup",
    "Prepared",
    "Carry",
    "JKFCarry",
    "MKFCarry",
    "MMKFCarry",
    "Result",
    "MeasurementError",
    "WeightArgs",
    "weight_spec",
    "sigma_spec",
    "check_options",
    "KINDS",
]


def warmup(kinds=KINDS, ds=(1,)) -> float:
    """Compile (or load from numba's disk cache) the run and step kernels of ``kinds`` for parameters of ``ds``
    components (the jKF's and mKF's kernels are compiled per class of d: 1, 2 and any other, see
    :mod:`.jkf`); returns the seconds.

    ``"mkf"`` covers both sensitivities and both parameter noises (runtime flags).
    Compilation happens once per process (and once per machine with the disk cache);
    a call for kernels already loaded costs microseconds.
    """
    from .. import params as est
    from ...rom import SoftmaxWeights

    t0 = time.perf_counter()
    r, m, q = 2, 1, 2
    kp = est.KFParams(np.eye(r), np.eye(r), np.ones((m, r)), np.eye(m), np.zeros(r), np.eye(r), np.asarray(0.0))
    ys = np.zeros((1, 2, m))
    for d in ds:
        one = (lambda v: np.asarray(v)) if d == 1 else (lambda v: np.full(d, v))
        centers = np.array([0.0, 1.0]) if d == 1 else np.array([np.zeros(d), np.ones(d)])
        ap = est.AdaptiveParams(np.stack([np.eye(r)] * q), centers, np.eye(r), np.ones((m, r)), np.eye(m),
                                np.zeros(r), np.eye(r), one(0.5), one(0.1), one(1e-6))
        for kind in kinds:
            check_options(kind)
            if kind in ("kf", "mmkf") and d > 1:
                continue  # one kernel for every d
            if kind == "mmkf":
                prep = prepare(kind, ap)
            else:
                prep = prepare(kind, kp if kind == "kf" else ap, weights=SoftmaxWeights())
            run(prep, ys, threads=1)
            step(prep, init_carry(prep), ys[0, 0])
    return time.perf_counter() - t0
