"""Every modelling and filtering choice, as small typed parts, and the named presets.

A :class:`Recipe` is the whole method: how the ROMs are fitted (:class:`RomChoice`) and how the
filters are tuned (:class:`Tuning`).  Two presets name the recipes that matter:

* ``paper`` — Mowlavi & Benosman exactly: local DMD operators blended by softmax weights
  (``eps = 1e-2``), the robust ROM's residual covariance as process noise, a zero state prior,
  ``U x`` reconstruction, the one-step parameter observation of the mKF;
* ``recommended`` — the package's best recipe (what the cylinder study uses; rationale in
  ``docs/design.md``): one joint least-squares fit of ``A(p)`` with piecewise-linear weights, its
  ridge, parameter coordinate and the polytopic filters' process-noise scale chosen by the
  leave-one-parameter-out error of the known-p Kalman filter, the training mean as state prior, a
  lifted reconstruction chosen by leave-one-out, and the mKF's recurrent sensitivity.  For a p that may change while the system runs, :func:`changing` is
  it with ``ParameterModel(changes=True)``.

Every part is a frozen dataclass; a setting that is chosen from the training data is a
:class:`~dualest.choice.LeaveOneOut`, and an option that does not apply is refused, not ignored.
"""

from __future__ import annotations

import math

import numpy as np
from dataclasses import asdict, dataclass, field, replace
from typing import Literal

from .choice import LeaveOneOut
from .errors import ConfigError
from .estimators.spec import MKFOptions, EstimatorSpec, dual_ukf, joint_ukf, known_p_kf, multiple_model_kf, rrom_kf
from .filters.unscented import MerweScaledSigmaPoints
from .rom.coordinate import POWER_GRID, check_coordinate
from .rom.joint import RIDGE_GRID
from .rom.lift import LIFT_DEGREES
from .rom.weights import BarycentricWeights, LinearInterpWeights, SoftmaxWeights, check_tensor_grid


def _positive(owner: str, name: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{owner}.{name} must be a positive number, got {v!r}")


def _one_of(owner: str, name: str, v, options) -> None:
    if v not in options:
        raise ConfigError(f"{owner}.{name} must be one of {options}, got {v!r}")


@dataclass(frozen=True)
class StatePrior:
    """The initial state estimate, the same for every estimator.

    ``start="zero"`` (the paper): ``x = 0`` with covariance ``cov_scale * E[x x^T]``, the second
    moment of the training POD coefficients.  ``"training-mean"``: their mean, with
    ``cov_scale`` times their covariance (with an uncentred POD the zero start leaves an error on the
    mean-flow mode that the closed loop removes only slowly).
    """

    start: Literal["zero", "training-mean"] = "zero"
    cov_scale: float = 1.0

    def __post_init__(self):
        _one_of("StatePrior", "start", self.start, ("zero", "training-mean"))
        _positive("StatePrior", "cov_scale", self.cov_scale)


PROCESS_NOISE_SCALES = (1.0, 0.3, 0.1)
"""The scales of the polytopic filters' process noise tried by ``ProcessNoise(scale=LeaveOneOut(...))``, not
extended beyond.  Above 1: the robust ROM's residuals bound the polytopic model's one-step error on the training
data (the joint fit holds the robust operator as its special case), so more noise than them is not what the model
lacks; on a grid up to 3 the cylinder's variant linear in Re chose 3 and its jKF did worse at every test Re.  Below
0.1: the known-p filter's error, which chooses, keeps falling on Burgers (to 0.01), but the adaptive filters pay
more for the p they do not know: on the quick ``burgers-dense`` the mKF's error at p = 0.85 is 1.15x the known-p
KF's at 0.1, 1.8x at 0.03 and 3.1x at 0.01 (``docs/design.md``)."""


@dataclass(frozen=True)
class ProcessNoise:
    """The process noise: ``Q = scale * C`` for the filters on the polytopic model at p (the jKF, the mKF and the
    known-p KF), ``Q = C`` for rROM-KF and the multiple-model bank (their models sit at fixed values of p: one for
    all, or the nodes), ``C`` a covariance of one-step residuals in the reduced coordinates.

    ``source``: ``"robust"`` (the robust ROM's residuals on all training data, the same ``C`` for
    every estimator), ``"own"`` (each model's own residuals: the polytopic model's node operators on
    their own trajectories) or ``"leave-one-out"`` (for the polytopic filters, the residuals of the
    model fitted without each interior training trajectory; :func:`dualest.rom.leave_one_out_residual_cov`).
    ``scale``: a number, or ``LeaveOneOut(grid, "filter")`` to choose it by the known-p filter's
    leave-one-node-out error (:func:`dualest.selection.refit_by_filter`; the default grid
    :data:`PROCESS_NOISE_SCALES`, 1 to 0.1).  The robust ROM's residuals are those of one operator for every p, larger than
    the polytopic model's error wherever it is better than that: on Burgers the adaptive filters' error falls
    2.3x from scale 1 to 0.1, while rROM-KF needs all of its own (``docs/design.md``, "Process noise").
    """

    source: Literal["robust", "own", "leave-one-out"] = "robust"
    scale: float | LeaveOneOut = 1.0

    def __post_init__(self):
        _one_of("ProcessNoise", "source", self.source, ("robust", "own", "leave-one-out"))
        if isinstance(self.scale, LeaveOneOut):
            if self.scale.criterion != "filter":
                raise ConfigError("ProcessNoise.scale is chosen by the known-p filter's leave-one-out error: "
                                  f"LeaveOneOut(criterion='filter'), got criterion {self.scale.criterion!r}")
            for v in self.scale.candidates(PROCESS_NOISE_SCALES):
                _positive("ProcessNoise", "scale's grid value", v)
        else:
            _positive("ProcessNoise", "scale", self.scale)

    @property
    def chosen(self) -> bool:
        return isinstance(self.scale, LeaveOneOut)


@dataclass(frozen=True)
class ParameterModel:
    """The filters' model of the unknown parameter p (a random walk, kept in the training range by clipping).

    ``prior_mean``: ``None`` is the mean of the training parameters (the paper); ``prior_var``:
    ``None`` is ``dp^2 / 12``, the variance of a uniform prior on the training range ``dp``;
    ``walk_std_per_step``: the standard deviation of p's random walk per step, as a fraction of
    ``dp`` (the variance per step is ``(walk_std_per_step * dp)^2``); ``changes``: whether p may change
    while the system runs faster than that walk (a jump, a drift): the filters then inflate p's variance when
    its corrections run one way (:data:`dualest.estimators.spec.CHANGE_WINDOW`).  On a constant p they give
    the constant-p estimates where the model's own error in p is below the filters' uncertainty, but where it
    is above it the test fires on that error and p-hat wanders (Burgers p <= 0.15): hence off by default, and
    on in the :func:`changing` preset.
    """

    prior_mean: float | None = None
    prior_var: float | None = None
    walk_std_per_step: float = 1e-4
    changes: bool = False

    def __post_init__(self):
        if not isinstance(self.changes, bool):
            raise ConfigError(f"ParameterModel.changes must be True or False, got {self.changes!r}")
        if self.prior_var is not None:
            _positive("ParameterModel", "prior_var", self.prior_var)
        if self.prior_mean is not None and not math.isfinite(self.prior_mean):
            raise ConfigError(f"ParameterModel.prior_mean must be finite, got {self.prior_mean!r}")
        _positive("ParameterModel", "walk_std_per_step", self.walk_std_per_step)


@dataclass(frozen=True)
class Reconstruction:
    """How a reduced estimate becomes a full state.

    ``kind="pod"`` (the paper): ``U x``.  ``"lifted"``: ``U x + B^T f(x, p)``, a lift to the span of
    the truncated POD modes fitted on the training snapshots (:func:`dualest.rom.fit_lift`; rROM-KF
    gets the best p-independent one); ``degree`` is its degree in p and ``quadratic`` whether it
    uses the products ``x_i x_j``, each a value or chosen by leave-one-out (the default).
    ``"denoised"``: the lifted one, and the estimate also corrected inside span(U) by the same
    regression.  ``degree``/``quadratic`` apply to the lifted kinds only.
    """

    kind: Literal["pod", "lifted", "denoised"] = "pod"
    degree: int | LeaveOneOut | None = None
    quadratic: bool | LeaveOneOut | None = None

    def __post_init__(self):
        _one_of("Reconstruction", "kind", self.kind, ("pod", "lifted", "denoised"))
        if self.kind == "pod":
            if self.degree is not None or self.quadratic is not None:
                raise ConfigError("Reconstruction(kind='pod') takes no degree or quadratic (they are the lift's)")
            return
        if self.degree is None:
            object.__setattr__(self, "degree", LeaveOneOut(LIFT_DEGREES, "reconstruction"))
        if self.quadratic is None:
            object.__setattr__(self, "quadratic", LeaveOneOut((False, True), "reconstruction"))
        d = self.degree
        if not (isinstance(d, LeaveOneOut) or (isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= 3)):
            raise ConfigError(f"Reconstruction.degree must be an integer in [1, 3] or a LeaveOneOut, got {d!r}")
        if not isinstance(self.quadratic, (bool, LeaveOneOut)):
            raise ConfigError(f"Reconstruction.quadratic must be True, False or a LeaveOneOut, got {self.quadratic!r}")


@dataclass(frozen=True)
class Tuning:
    """How the filters are tuned: every choice, each in its own typed part."""

    state_prior: StatePrior = field(default_factory=StatePrior)
    process_noise: ProcessNoise = field(default_factory=ProcessNoise)
    parameter: ParameterModel = field(default_factory=ParameterModel)
    sigma_points: MerweScaledSigmaPoints = field(default_factory=MerweScaledSigmaPoints)
    mkf: MKFOptions = field(default_factory=MKFOptions)
    reconstruction: Reconstruction = field(default_factory=Reconstruction)

    def __post_init__(self):
        for name, cls in (("state_prior", StatePrior), ("process_noise", ProcessNoise), ("parameter", ParameterModel),
                          ("sigma_points", MerweScaledSigmaPoints), ("mkf", MKFOptions),
                          ("reconstruction", Reconstruction)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"Tuning.{name} must be a {cls.__name__}, got {getattr(self, name)!r}")

    def estimators(self, weights, known_p: bool = True) -> tuple[EstimatorSpec, ...]:
        """The specs of the estimators tuned so, on a polytopic model with ``weights``: rROM-KF, the jKF,
        the mKF, the MMKF (a baseline on the same model's nodes) and, with ``known_p``, the known-p reference."""
        specs = (rrom_kf(), joint_ukf(weights, self.sigma_points), dual_ukf(weights, self.sigma_points, self.mkf),
                 multiple_model_kf())
        return specs + ((known_p_kf(weights),) if known_p else ())


@dataclass(frozen=True)
class RomChoice:
    """How the polytopic ROM is built (the robust ROM has no options beyond the POD rank).

    ``weights``: a weight function object (:class:`~dualest.rom.SoftmaxWeights` with its ``eps``, or
    :class:`~dualest.rom.LinearInterpWeights`), whose ``power`` is the parameter coordinate.
    ``local_fit``: ``"dmd"`` (the paper: each node's own DMD, truncated at ``local_rank``) or
    ``"joint"`` (one least-squares fit of ``A(p)`` of ``degree`` with ``ridge``, a number or a
    :class:`~dualest.choice.LeaveOneOut` with criterion ``"one-step"`` or ``"filter"``).
    ``coordinate``: ``None`` keeps the weights' ``power``; a ``LeaveOneOut`` (criterion ``"filter"``,
    grid of powers, default :data:`dualest.rom.POWER_GRID`) chooses it with the ridge by the known-p
    filter's leave-one-out error (needs the joint fit and a filter-chosen ridge).
    """

    weights: SoftmaxWeights | LinearInterpWeights | BarycentricWeights = field(default_factory=SoftmaxWeights)
    local_fit: Literal["dmd", "joint"] = "dmd"
    local_rank: int | None = None
    degree: int | None = None
    ridge: float | LeaveOneOut | None = None
    coordinate: LeaveOneOut | None = None

    def __post_init__(self):
        if not isinstance(self.weights, (SoftmaxWeights, LinearInterpWeights, BarycentricWeights)):
            raise ConfigError("RomChoice.weights must be SoftmaxWeights, LinearInterpWeights or BarycentricWeights, "
                              f"got {self.weights!r}")
        _one_of("RomChoice", "local_fit", self.local_fit, ("dmd", "joint"))
        if self.local_fit == "dmd":
            if self.degree is not None or self.ridge is not None or self.coordinate is not None:
                raise ConfigError("RomChoice(local_fit='dmd') takes no degree, ridge or coordinate (the joint fit's)")
            if self.local_rank is not None and not (isinstance(self.local_rank, int) and self.local_rank >= 1):
                raise ConfigError(f"RomChoice.local_rank must be a positive integer, got {self.local_rank!r}")
            return
        if self.local_rank is not None:
            raise ConfigError("RomChoice(local_fit='joint') takes no local_rank (the local DMD's truncation)")
        if self.degree is None:
            object.__setattr__(self, "degree", 1)
        if self.ridge is None:
            object.__setattr__(self, "ridge", LeaveOneOut(RIDGE_GRID, "one-step"))
        if not (isinstance(self.degree, int) and self.degree >= 0):
            raise ConfigError(f"RomChoice.degree must be a non-negative integer, got {self.degree!r}")
        r = self.ridge
        if isinstance(r, LeaveOneOut):
            _one_of("RomChoice.ridge", "criterion", r.criterion, ("one-step", "filter"))
        elif isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r >= 0):
            raise ConfigError(f"RomChoice.ridge must be a number >= 0 or a LeaveOneOut, got {r!r}")
        if self.coordinate is not None:
            if not isinstance(self.coordinate, LeaveOneOut) or self.coordinate.criterion != "filter":
                raise ConfigError("RomChoice.coordinate must be None or LeaveOneOut(criterion='filter')")
            if not (isinstance(r, LeaveOneOut) and r.criterion == "filter"):
                raise ConfigError("RomChoice.coordinate is chosen with the ridge by the known-p filter's leave-one-out "
                                  "error: it needs ridge=LeaveOneOut(criterion='filter')")

    @property
    def ridge_by_filter(self) -> bool:
        return isinstance(self.ridge, LeaveOneOut) and self.ridge.criterion == "filter"

    def check_params(self, params) -> None:
        """The coordinate ``p^a`` with ``a != 1`` needs positive parameters."""
        check_coordinate(getattr(self.weights, "power", 1.0), params)


@dataclass(frozen=True)
class Recipe:
    """The whole method: the ROM fit and the filter tuning."""

    rom: RomChoice = field(default_factory=RomChoice)
    tuning: Tuning = field(default_factory=Tuning)

    def __post_init__(self):
        if not isinstance(self.rom, RomChoice) or not isinstance(self.tuning, Tuning):
            raise ConfigError(f"Recipe takes a RomChoice and a Tuning, got {self.rom!r}, {self.tuning!r}")
        if self.tuning.process_noise.chosen and not self.rom.ridge_by_filter:
            raise ConfigError("ProcessNoise.scale is chosen with the ridge by the known-p filter's leave-one-out error: "
                              "it needs RomChoice(local_fit='joint', ridge=LeaveOneOut(criterion='filter'))")

    def estimators(self, weights, known_p: bool = True) -> tuple[EstimatorSpec, ...]:
        """:meth:`Tuning.estimators` of this recipe's tuning."""
        return self.tuning.estimators(weights, known_p)

    def to_dict(self) -> dict:
        """JSON-ready, with the weight function's kind (``asdict`` alone drops the class)."""
        d = asdict(self)
        d["rom"]["weights"] = {"kind": type(self.rom.weights).__name__, **d["rom"]["weights"]}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Recipe":
        """The inverse of :meth:`to_dict` (e.g. of a saved model's recipe); unknown fields are errors."""
        try:
            rom = dict(d["rom"])
            w = dict(rom["weights"])
            kind = w.pop("kind")
            if kind == "BarycentricWeights":  # the recipe's are untriangulated: the fit triangulates the nodes
                w = {"simplices": tuple(tuple(int(i) for i in s) for s in w.get("simplices", ()))}
            weights = {"SoftmaxWeights": SoftmaxWeights, "LinearInterpWeights": LinearInterpWeights,
                       "BarycentricWeights": BarycentricWeights}[kind](**w)
            rom["weights"] = weights
            for k in ("ridge", "coordinate"):
                if isinstance(rom.get(k), dict):
                    rom[k] = _choice(rom[k])
            t = dict(d["tuning"])
            pn = dict(t["process_noise"])
            if isinstance(pn.get("scale"), dict):
                pn["scale"] = _choice(pn["scale"])
            rec = dict(t["reconstruction"])
            for k in ("degree", "quadratic"):
                if isinstance(rec.get(k), dict):
                    rec[k] = _choice(rec[k])
            tuning = Tuning(
                state_prior=StatePrior(**t["state_prior"]), process_noise=ProcessNoise(**pn),
                parameter=ParameterModel(**t["parameter"]), sigma_points=MerweScaledSigmaPoints(**t["sigma_points"]),
                mkf=MKFOptions(**t["mkf"]), reconstruction=Reconstruction(**rec),
            )
            return cls(RomChoice(**rom), tuning)
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"not a recipe: {exc}") from None


def _choice(d: dict) -> LeaveOneOut:
    return LeaveOneOut(tuple(d.get("grid", ())), d.get("criterion", "one-step"))


def paper() -> Recipe:
    """The paper's recipe (module docstring)."""
    return Recipe()


def recommended() -> Recipe:
    """The package's best recipe (module docstring; rationale and measurements in ``docs/design.md``)."""
    return Recipe(
        rom=RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1,
                      ridge=LeaveOneOut(RIDGE_GRID, "filter"), coordinate=LeaveOneOut(POWER_GRID, "filter")),
        tuning=Tuning(state_prior=StatePrior("training-mean"),
                      process_noise=ProcessNoise(scale=LeaveOneOut(PROCESS_NOISE_SCALES, "filter")),
                      mkf=MKFOptions(sensitivity="recurrent"), reconstruction=Reconstruction("lifted")),
    )


def changing() -> Recipe:
    """:func:`recommended` with filters of p that follow a change of p (``ParameterModel(changes=True)``): for a
    system whose p may jump or drift while it runs.  Not the default: on a constant p where the model's own
    error exceeds the filters' uncertainty (Burgers p <= 0.15), the test that detects a change fires on that
    error and p-hat wanders (``docs/design.md``, "Parameters that change")."""
    rec = recommended()
    return replace(rec, tuning=replace(rec.tuning, parameter=ParameterModel(changes=True)))


def for_vector(recipe: Recipe, nodes=None) -> Recipe:
    """``recipe`` as it runs on a vector parameter: a chosen parameter coordinate becomes the parameter itself
    (the weights take one power for every component, so the coordinate is a scalar parameter's choice:
    :func:`dualest.selection.refit_by_filter`), and multilinear weights on ``nodes (q, d)`` that are not a full
    tensor grid become barycentric ones (linear on their Delaunay triangulation: on a grid both are linear
    interpolations between the nodes, and the multilinear ones are defined on a grid only).  Everything else
    applies as it is: the ridge chosen by the known-p filter's leave-one-node-out error (over
    :attr:`dualest.rom.joint.TrainingNodes.interior`), the model's own error in p per component
    (:func:`dualest.identifiability.vector_model_error`) and the reconstruction lift (for a vector parameter a
    polynomial in every component, its degree chosen by leave-one-node-out as for a scalar one:
    :func:`dualest.selection.fit_lifts`)."""
    from .errors import DataError

    rom = replace(recipe.rom, coordinate=None)
    if nodes is not None and isinstance(rom.weights, LinearInterpWeights):
        try:
            check_tensor_grid(np.unique(np.asarray(nodes, dtype=float), axis=0))
        except DataError:
            rom = replace(rom, weights=BarycentricWeights())
    return replace(recipe, rom=rom)


PRESETS = {"paper": paper, "recommended": recommended, "changing": changing}


def preset(name: str) -> Recipe:
    try:
        return PRESETS[name]()
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}") from None


def with_coordinate(rom: RomChoice, power: float) -> RomChoice:
    """``rom`` with its weights in the coordinate of ``power`` (and no coordinate left to choose)."""
    return replace(rom, weights=replace(rom.weights, power=float(power)), coordinate=None)
