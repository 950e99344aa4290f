"""A declarative description of each estimator, executed by either engine.

An :class:`EstimatorSpec` says what an estimator is (its filter kind, the parameter pytree it runs
on, its weight function, sigma points and options); :mod:`dualest.estimators.engine` turns it into
the JAX reference (``init``/``step`` under ``lax.scan``) or the compiled kernels.  Nothing inspects
functions to find out what an estimator is.

Identifiers (the keys of every result): ``"rrom-kf"`` (the robust ROM's KF), ``"jkf"`` (the joint
UKF on ``[p; x]``), ``"mkf"`` (the dual filter), ``"known-p-kf"`` (the KF on the polytopic model at
the true p: the reference line, only when p is known).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..errors import ConfigError
from ..filters.unscented import MerweScaledSigmaPoints, SigmaPointScheme
from ..rom.weights import SoftmaxWeights, WeightFunction

LABELS = {"rrom-kf": "rROM-KF", "jkf": "apROM-jKF", "mkf": "apROM-mKF", "known-p-kf": "apROM-KF (true p)"}
"""How reports and figures name each estimator (the paper's names)."""

ADAPTIVE_IDS = ("jkf", "mkf")
"""The estimators that estimate p."""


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

    ``kind``: ``"kf"`` (linear KF), ``"jkf"`` (joint UKF on ``[p; x]``) or ``"mkf"`` (dual filter);
    ``params``: the pytree it runs on, ``"robust"`` (:class:`~dualest.estimators.params.KFParams` of the
    robust ROM), ``"adaptive"`` (:class:`~dualest.estimators.params.AdaptiveParams`) or ``"known-p"``
    (KFParams of ``A(p)`` at the true p).  ``weights`` (all but the robust KF), ``sigma_points``
    (the UKFs) and ``mkf`` (the dual filter) must be given exactly where they apply.
    """

    id: str
    kind: Literal["kf", "jkf", "mkf"]
    params: Literal["robust", "adaptive", "known-p"]
    weights: WeightFunction | None = None
    sigma_points: SigmaPointScheme | None = None
    mkf: MKFOptions | None = None

    def __post_init__(self):
        if self.kind not in ("kf", "jkf", "mkf"):
            raise ConfigError(f"estimator kind must be 'kf', 'jkf' or 'mkf', got {self.kind!r}")
        want = {"kf": ("robust", "known-p"), "jkf": ("adaptive",), "mkf": ("adaptive",)}[self.kind]
        if self.params not in want:
            raise ConfigError(f"a {self.kind} estimator runs on {' or '.join(want)} parameters, not {self.params!r}")
        needs = {"weights": self.params != "robust", "sigma_points": self.kind != "kf", "mkf": self.kind == "mkf"}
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
