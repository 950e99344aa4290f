"""Generic Gaussian filters (Kalman, unscented), independent of PDEs and ROMs.

All functions are pure and jit-friendly; beliefs are :class:`Gaussian`
pytrees. A filter step is ``step(carry, y) -> (carry, out)``, run over time by
:func:`run_filter` (``jax.lax.scan``); see :mod:`dualest.filters.kalman`.
"""

from dualest.filters.kalman import (
    Gaussian,
    UpdateInfo,
    kf_predict,
    kf_update,
    run_filter,
    symmetrize,
)
from dualest.filters.unscented import (
    MerweScaledSigmaPoints,
    SigmaPointScheme,
    ukf_predict,
    ukf_update,
    unscented_transform,
)

__all__ = [
    "Gaussian",
    "UpdateInfo",
    "symmetrize",
    "kf_predict",
    "kf_update",
    "run_filter",
    "SigmaPointScheme",
    "MerweScaledSigmaPoints",
    "unscented_transform",
    "ukf_predict",
    "ukf_update",
]
