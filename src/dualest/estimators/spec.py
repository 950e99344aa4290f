"""A declarative description of each estimator, executed by either engine.

An :class:`EstimatorSpec` says what an estimator is (its filter kind, the parameter pytree it runs
on, its weight function, sigma points and options); :mod:`dualest.estimators.engine` turns it into
the JAX reference (``init``/``step`` under ``lax.scan``) or the compiled kernels.  Nothing inspects
functions to find out what an estimator is.

Identifiers (the keys of every result): ``"rrom-kf"`` (the robust ROM's KF), ``"jkf"`` (the joint
UKF on ``[p; x]``), ``"mkf"`` (the dual filter), ``"mmkf"`` (a bank of KFs, one per local model: a
baseline beside the paper's, Tsolovikos et al. 2022), ``"known-p-kf"`` (the KF on the polytopic model at
the true p: the reference line, only when p is known).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError
from ..filters.unscented import MerweScaledSigmaPoints, SigmaPointScheme
from ..rom.weights import SoftmaxWeights, WeightFunction

LABELS = {"rrom-kf": "rROM-KF", "jkf": "apROM-jKF", "mkf": "apROM-mKF", "mmkf": "MMKF",
          "known-p-kf": "apROM-KF (true p)"}
"""How reports and figures name each estimator (the paper's names; the MMKF is not the paper's)."""

ADAPTIVE_IDS = ("jkf", "mkf")
"""The paper's estimators of p: the ones the studies' targets (claims) are about."""

BASELINE_IDS = ("mmkf",)
"""Estimators of p beside the paper's: reported, never judged against the studies' targets."""

MMKF_PROB_FLOOR = 1e-4
"""The MMKF's probability floor is ``MMKF_PROB_FLOOR / q`` (q local models).  Without a floor the bank's
Bayesian model probabilities only multiply: a model that loses once falls to ~0 and, however the data
change later (a drifting parameter, a regime switch), a product with ~0 stays ~0, so it can never come
back.  Each step's probabilities are raised to the floor and renormalised (so, after the renormalisation,
they are at least ``floor / (1 + q floor)``)."""

CHANGE_WINDOW = 50
r"""Steps over which the filters of p average their normalised corrections when p may change
(``AdaptiveParams.p_changes``): :math:`\bar z_k = (1 - \lambda) \bar z_{k-1} + \lambda z_k`,
:math:`\lambda = 1 / \text{CHANGE\_WINDOW}`, where :math:`z_k = (p_k^+ - p_k^-) / \sqrt{P_k^- - P_k^+}` is the
step's correction of p over its standard deviation (:math:`N(0, 1)` and independent from step to step while the
filter's model of p holds; :math:`\bar z` then has the standard deviation
:math:`\sigma = \sqrt{\lambda / (2 - \lambda)}`).  A run of corrections of one sign means that p has moved away
from the estimate faster than its random walk allows; the next prediction then inflates p's standard deviation
(and its covariances with the state, so that their correlations are kept) by
:math:`\max(1, |\bar z| / (\text{CHANGE\_THRESHOLD}\, \sigma))`, never beyond ``CHANGE_MAX_STD`` times p's prior
standard deviation, and multiplies the reduced state's covariance by the square root of the largest of p's
factors (``jax_engine.state_inflation``: the state was estimated with the old p).  The variance of p the
filters report is their posterior's times :math:`\max(c_p, (\bar z / \sigma)^2)` (``jax_engine.reported_p_var``:
:math:`c_p` the filters' squared error of p over their posterior variance on a constant p, measured on the training
runs; while p moves, the mean lags the truth by more).  Why this mechanism, and how it was measured against the others:
``docs/design.md``, "Parameters that change"."""

CHANGE_THRESHOLD = 3.0
"""The mean correction, in its standard deviations, above which p's variance is inflated (see :data:`CHANGE_WINDOW`)."""

CHANGE_MAX_STD = 0.25
"""The largest standard deviation of p the inflation makes, as a fraction of the prior's (a uniform prior on the
training range: 0.072 of the range).  Measured: with the whole prior's, the filters re-acquire a Burgers jump no
faster, and on the cylinder, whose wake is off every trained limit cycle for tens of time units after a jump of
Re, p wanders over the range (the jKF's state error 1.7x that of the filter with the constant-p model, against
1.03x with a quarter; ``docs/design.md``)."""

CHANGE_LAMBDA = 1.0 / CHANGE_WINDOW
CHANGE_SIGMA = math.sqrt(CHANGE_LAMBDA / (2.0 - CHANGE_LAMBDA))
CHANGE_LIMIT = CHANGE_THRESHOLD * CHANGE_SIGMA
"""The weight of a step in the running mean, the running mean's standard deviation on a constant p and the mean
above which p's variance is inflated (both engines)."""


@dataclass(frozen=True)
class MKFOptions:
    """Options of the dual filter's parameter UKF.

    ``param_noise``: its observation noise, ``"innovation"`` (the state filter's predicted innovation
    covariance ``H (A P A^T + Q) H^T + R``: accounts for the uncertainty of the last state estimate)
    or ``"sensor"`` (``R``).  ``sensitivity``: ``"none"`` (the paper: p seen through one model step
    from the last state estimate) or ``"recurrent"`` (beyond the paper: also through the state
    estimate's recurrent derivative ``d x_hat / d p``; see :func:`dualest.estimators.jax_engine.mkf_step`).
    """

    param_noise: Literal["innovation", "sensor"] = "innovation"
    sensitivity: Literal["none", "recurrent"] = "none"

    def __post_init__(self):
        if self.param_noise not in ("innovation", "sensor"):
            raise ConfigError(f"mKF param_noise must be 'innovation' or 'sensor', got {self.param_noise!r}")
        if self.sensitivity not in ("none", "recurrent"):
            raise ConfigError(f"mKF sensitivity must be 'none' or 'recurrent', got {self.sensitivity!r}")


@dataclass(frozen=True)
class EstimatorSpec:
    """What an estimator is.

    ``kind``: ``"kf"`` (linear KF), ``"jkf"`` (joint UKF on ``[p; x]``), ``"mkf"`` (dual filter) or
    ``"mmkf"`` (a bank of KFs on the local models, mixed by their Bayesian probabilities);
    ``params``: the pytree it runs on, ``"robust"`` (:class:`~dualest.estimators.params.KFParams` of the
    robust ROM), ``"adaptive"`` (:class:`~dualest.estimators.params.AdaptiveParams`) or ``"known-p"``
    (KFParams of ``A(p)`` at the true p).  ``weights`` (the estimators that evaluate ``A(p)``: all but
    the robust KF and the MMKF, which runs on the node operators only), ``sigma_points`` (the UKFs) and
    ``mkf`` (the dual filter) must be given exactly where they apply.
    """

    id: str
    kind: Literal["kf", "jkf", "mkf", "mmkf"]
    params: Literal["robust", "adaptive", "known-p"]
    weights: WeightFunction | None = None
    sigma_points: SigmaPointScheme | None = None
    mkf: MKFOptions | None = None

    def __post_init__(self):
        if self.kind not in ("kf", "jkf", "mkf", "mmkf"):
            raise ConfigError(f"estimator kind must be 'kf', 'jkf', 'mkf' or 'mmkf', got {self.kind!r}")
        want = {"kf": ("robust", "known-p"), "jkf": ("adaptive",), "mkf": ("adaptive",), "mmkf": ("adaptive",)}
        if self.params not in want[self.kind]:
            raise ConfigError(f"a {self.kind} estimator runs on {' or '.join(want[self.kind])} parameters, "
                              f"not {self.params!r}")
        needs = {"weights": self.params != "robust" and self.kind != "mmkf",
                 "sigma_points": self.kind in ("jkf", "mkf"), "mkf": self.kind == "mkf"}
        for name, needed in needs.items():
            given = getattr(self, name) is not None
            if needed and not given:
                raise ConfigError(f"estimator {self.id!r} ({self.kind}) needs {name}")
            if given and not needed:
                raise ConfigError(f"estimator {self.id!r} ({self.kind} on {self.params} parameters) takes no {name}")

    @property
    def label(self) -> str:
        return LABELS.get(self.id, self.id)

    @property
    def estimates_p(self) -> bool:
        return self.kind != "kf"


def rrom_kf() -> EstimatorSpec:
    """rROM-KF: the linear KF on the robust ROM."""
    return EstimatorSpec("rrom-kf", "kf", "robust")


def known_p_kf(weights: WeightFunction) -> EstimatorSpec:
    """The KF on the polytopic model at the true p (a reference: needs p)."""
    return EstimatorSpec("known-p-kf", "kf", "known-p", weights=weights)


def joint_ukf(weights: WeightFunction | None = None, sigma_points: SigmaPointScheme | None = None) -> EstimatorSpec:
    """apROM-jKF: one UKF on ``[p; x]``."""
    return EstimatorSpec("jkf", "jkf", "adaptive", weights or SoftmaxWeights(), sigma_points or MerweScaledSigmaPoints())


def dual_ukf(weights: WeightFunction | None = None, sigma_points: SigmaPointScheme | None = None,
             options: MKFOptions | None = None) -> EstimatorSpec:
    """apROM-mKF: a parameter UKF, then the state KF at ``p_hat``."""
    return EstimatorSpec("mkf", "mkf", "adaptive", weights or SoftmaxWeights(), sigma_points or MerweScaledSigmaPoints(),
                         options or MKFOptions())


def multiple_model_kf() -> EstimatorSpec:
    """MMKF (Tsolovikos et al. 2022 style, a baseline beside the paper's): one linear KF per local model of the
    polytopic ROM (the node operators at the training parameters), mixed by their Bayesian probabilities
    (:func:`dualest.estimators.jax_engine.mmkf_step`).  It never evaluates ``A(p)`` between the nodes, so it
    takes no weight function."""
    return EstimatorSpec("mmkf", "mmkf", "adaptive")
