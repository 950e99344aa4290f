"""The paper's estimators: one description (:mod:`.spec`), two engines (:mod:`.engine`).

* :mod:`.params` — the parameter pytrees (:class:`KFParams`, :class:`AdaptiveParams`,
  :class:`FilterParams`) and the per-step :class:`Estimate`;
* :mod:`.spec` — :class:`EstimatorSpec`: kind, parameters, weights, sigma points, options;
* :mod:`.jax_engine` — the reference: pure ``init``/``step`` functions run by ``lax.scan``;
* :mod:`.engine` — :func:`run` a spec on ``engine="jax"`` or ``"numba"`` (the compiled kernels);
* :mod:`.streams` — :func:`run_streams`: many streams (a dask array) chunk by chunk to the compiled
  kernels, the estimates to zarr.
"""

from .params import AdaptiveParams, Estimate, FilterParams, KFParams, known_p_params, polytopic_operator
from .spec import (
    ADAPTIVE_IDS,
    BASELINE_IDS,
    LABELS,
    MMKF_PROB_FLOOR,
    EstimatorSpec,
    MKFOptions,
    dual_ukf,
    joint_ukf,
    known_p_kf,
    multiple_model_kf,
    rrom_kf,
)
from .jax_engine import (
    BankCarry,
    DualCarry,
    Estimator,
    JointCarry,
    jkf_init,
    jkf_step,
    kf_init,
    kf_step,
    mkf_init,
    mkf_step,
    mmkf_init,
    mmkf_step,
)
from .engine import ENGINES, build, params_for, run
from .streams import open_estimates, run_streams

__all__ = [
    "ADAPTIVE_IDS", "BASELINE_IDS", "ENGINES", "LABELS", "MMKF_PROB_FLOOR", "AdaptiveParams", "BankCarry", "DualCarry",
    "Estimate", "Estimator", "EstimatorSpec", "FilterParams", "JointCarry", "KFParams", "MKFOptions", "build",
    "dual_ukf", "jkf_init", "jkf_step", "joint_ukf", "kf_init", "kf_step", "known_p_kf", "known_p_params", "mkf_init",
    "mkf_step", "mmkf_init", "mmkf_step", "multiple_model_kf", "open_estimates", "params_for", "polytopic_operator",
    "rrom_kf", "run", "run_streams",
]
