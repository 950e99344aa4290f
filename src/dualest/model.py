"""A fitted estimation model: a recipe applied to training data and a sensor layout, in one call.

:func:`fit` runs every step a recipe asks for — the ROM fit, the filter parameters, the settings
chosen by leave-one-parameter-out with the filters in the loop (ridge and parameter coordinate),
the reconstruction lifts — and returns a :class:`Model`, whose :meth:`Model.run` estimates from
measurement sequences and :meth:`Model.reconstruct` turns an estimate into full states.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from . import model_io, pipeline, selection
from .data import TrajectorySet
from .errors import ConfigError, DataError, IdentifiabilityWarning, SelectionWarning
from .estimators.engine import params_for
from .estimators.params import Estimate, FilterParams
from .estimators.spec import EstimatorSpec
from .evaluate.scoring import reconstruct
from .identifiability import Identifiability, component_verdict, profile as profile_identifiability, vector_model_error
from .rom.joint import training_nodes
from .rom import Models
from .sensors import PointSensors
from .tuning import Recipe, for_vector, preset


@dataclass(frozen=True)
class Model:
    """What the estimators need: the ROMs, the filter parameters, the lifts and the estimator specs."""

    models: Models
    params: FilterParams
    recipe: Recipe
    sensors: PointSensors
    noise_std: float
    lifts: Mapping[str, object] = field(default_factory=dict)
    timings: Mapping[str, float] = field(default_factory=dict)
    layout: Mapping[str, object] = field(default_factory=dict)  # the training data's grid (see grid())
    identifiability: Identifiability | None = None  # can the sensors tell p apart (dualest.identifiability)

    @property
    def estimators(self) -> tuple[EstimatorSpec, ...]:
        """The recipe's estimators on this model (the known-p reference included)."""
        return self.recipe.estimators(self.models.polytopic.weights)

    def spec(self, estimator_id: str) -> EstimatorSpec:
        for s in self.estimators:
            if s.id == estimator_id:
                return s
        raise ConfigError(f"unknown estimator {estimator_id!r}; expected one of {[s.id for s in self.estimators]}")

    def run(self, ys, estimators: Sequence[str] | None = None, *, p_true=None, engine: str = "numba",
            threads: int | None = None) -> dict[str, Estimate]:
        """Estimates from ``ys (batch, time, m)`` by the estimators named (default: all but the known-p
        reference, which runs only when ``p_true`` is given)."""
        if estimators is None:
            specs = [s for s in self.estimators if s.params != "known-p" or p_true is not None]
        else:
            specs = [self.spec(e) for e in estimators]
        return pipeline.run(self.params, ys, specs, p_true=p_true, engine=engine, threads=threads)

    def grid(self) -> TrajectorySet:
        """A three-snapshot stand-in of the training data with its grid (spatial dims, coordinates), for
        :meth:`~dualest.data.TrajectorySet.unflatten` and the sensor helpers of :mod:`dualest.data.points`."""
        lay = dict(self.layout)
        n = int(self.models.robust.U.shape[0])
        lo, _ = self.models.polytopic.p_range
        return TrajectorySet(np.zeros((1, 3, n)), np.asarray(lo, dtype=float)[None], 1.0, dict(lay.get("coords", {})),
                             param_names=tuple(lay.get("param_names", ())),
                             space_dims=tuple(lay.get("space_dims", ())), space_shape=tuple(lay.get("space_shape", ())),
                             coord_dims=dict(lay.get("coord_dims", {})))

    def info(self) -> dict:
        """What is inside, as plain data (what ``dualest info`` prints)."""
        rob, poly = self.models.robust, self.models.polytopic
        lo, hi = poly.p_range
        return {
            "state_size": int(rob.U.shape[0]),
            "rank": int(rob.rank),
            "training_range": [np.asarray(lo).tolist(), np.asarray(hi).tolist()],
            "nodes": np.asarray(poly.params, dtype=float).tolist(),
            "parameter_names": list(self.layout.get("param_names", ())),
            "weights": type(poly.weights).__name__,
            "parameter_coordinate_power": poly.power,
            "polytopic_fit": {k: v for k, v in (poly.fit_info or {}).items() if not isinstance(v, dict)},
            "sensors": {"indices": list(self.sensors.indices), "noise_std": self.noise_std},
            "estimators": [s.id for s in self.estimators],
            "lifts": {k: {"degree": v.degree, "quadratic": v.quadratic,
                          "selection_notes": list(getattr(v, "notes", ()))} for k, v in self.lifts.items()},
            "recipe": self.recipe.to_dict(),
            "identifiability": None if self.identifiability is None else self.identifiability.to_dict(),
            "p_model_error_std": (None if self.params.p_model_var is None
                                  else np.sqrt(np.asarray(self.params.p_model_var, dtype=float)).tolist()),
            # where p may change, what the training runs say of a constant p at each node (selection.change_null)
            "change_test_null": np.asarray(self.params.adaptive.change_scale, dtype=float).tolist(),
            "p_var_calibration": np.asarray(self.params.adaptive.p_var_scale, dtype=float).tolist(),
        }

    def save(self, path, provenance: dict | None = None):
        """Write the model to one portable file (:mod:`dualest.model_io`); ``dualest.model.load`` reads it."""
        return model_io.save(self, path, provenance)

    def with_sensors(self, sensors: PointSensors, noise_std: float) -> "Model":
        """The model read through other sensors: ``H = C U`` and ``R = noise_std^2 I`` replaced, everything else
        kept (the settings chosen at fit time with the fit's sensors in the loop stay as chosen, and so does
        the model's error in p); what was measured of the fit's sensors' information is dropped: the
        identifiability verdict, and the calibration of p's variance (``AdaptiveParams.p_var_scale``, back to 1:
        a calibration below 1 would narrow the interval of sensors that may say less)."""
        import jax.numpy as jnp

        from dataclasses import replace

        if sensors.n_state != self.sensors.n_state:
            raise DataError(f"the sensors are declared for a state of {sensors.n_state} values, the model's has "
                            f"{self.sensors.n_state}")
        if not (np.isfinite(noise_std) and noise_std > 0):
            raise ConfigError(f"noise_std must be positive, got {noise_std}")
        H = jnp.asarray(sensors.reduced(self.models.robust.U))
        R = noise_std**2 * jnp.eye(sensors.n_meas)
        fp = self.params._replace(robust=self.params.robust._replace(H=H, R=R),
                                  adaptive=self.params.adaptive._replace(H=H, R=R, p_var_scale=np.float64(1.0)))
        # the identifiability verdict was for the fit's sensors; the model's own error in p is kept
        return replace(self, params=fp, sensors=sensors, noise_std=float(noise_std), identifiability=None)

    def estimator(self, estimator_id: str, sensors: PointSensors | None = None,
                  noise_std: float | None = None) -> "BoundEstimator":
        """One estimator of this model (``"rrom-kf"``, ``"jkf"``, ``"mkf"``), optionally through other sensors."""
        model = self
        if sensors is not None or noise_std is not None:
            model = self.with_sensors(sensors or self.sensors, self.noise_std if noise_std is None else noise_std)
        return BoundEstimator(model, model.spec(estimator_id))

    def reconstruct(self, estimator_id: str, x, p=None) -> np.ndarray:
        """Full states ``(..., space)`` of reduced estimates ``x (..., r)`` of ``estimator_id`` (at its ``p``)."""
        return reconstruct(self.models.robust.U, x, p, self.lifts.get(estimator_id))


@dataclass(frozen=True)
class BoundEstimator:
    """One estimator of a fitted model: :meth:`filter` for a batch of streams, :meth:`online` for one
    measurement at a time (the compiled engine)."""

    model: Model
    spec: EstimatorSpec

    def filter(self, ys, times=None, field_steps=(), engine: str = "numba"):
        """Estimates from ``ys (stream, time, m)`` or ``(time, m)`` as an :class:`xarray.Dataset`: ``p``, ``p_std``,
        the reduced state, NIS, sensors reported, the range-end flag, and the full field at ``field_steps``
        on the training data's grid (:func:`dualest.estimates_io.estimates_dataset`)."""
        from .estimates_io import estimates_dataset

        ys = np.asarray(ys, dtype=float)
        ys = ys[None] if ys.ndim == 2 else ys
        est = self.model.run(ys, [self.spec.id], engine=engine)
        return estimates_dataset(self.model, est, times, field_steps)

    def online(self):
        """The prior state of :mod:`dualest.online` for this estimator (then ``online.step(state, y)``)."""
        from . import online

        return online.init(self.spec, params_for(self.spec, self.model.params), engine="numba",
                           p_model_var=self.model.params.p_model_var)


def fit(train: TrajectorySet, rank: int, sensors: PointSensors, noise_std: float,
        recipe: Recipe | str = "paper", *, seed: int = 0, engine: str = "numba", sensor_design=None,
        log=lambda s: None) -> Model:
    """Fit everything ``recipe`` (a :class:`~dualest.tuning.Recipe` or a preset name) asks for.

    ``sensors`` may be ``None`` when ``sensor_design`` (a function of the fitted ROMs returning
    :class:`~dualest.sensors.PointSensors`, e.g. a D-optimal design on the POD basis) is given.
    ``seed`` seeds the simulated sensor noise of the filter-in-the-loop selections and of the
    identifiability profile (:func:`dualest.identifiability.profile`, with three or more distinct training
    parameters), which is stored in the model and raises an
    :class:`~dualest.errors.IdentifiabilityWarning` naming the part of the range where p is not identifiable.
    """
    import time
    import warnings

    from threadpoolctl import threadpool_limits

    recipe = preset(recipe) if isinstance(recipe, str) else recipe
    vector = train.n_params is not None
    if vector:  # the parameter coordinate is a scalar parameter's choice
        recipe = for_vector(recipe, train.params)
        log(f"a parameter of {train.n_params} components ({', '.join(train.param_names)}): "
            f"{type(recipe.rom.weights).__name__} in p itself; "
            "which components the sensors tell apart: dualest.identifiability.fisher_information; the model's own "
            "error per component: dualest.identifiability.vector_model_error")
    timings = {}
    t0 = time.perf_counter()
    # One BLAS thread for the SVDs: on a loaded 2-core machine, OpenBLAS's spinning
    # worker threads competing with XLA's made the fit 5-20x slower (measured).
    with threadpool_limits(1, user_api="blas"):
        models = pipeline.fit_roms(train, rank, recipe.rom)
    timings["fit_roms_s"] = time.perf_counter() - t0
    log(f"ROMs fitted in {timings['fit_roms_s']:.2f} s (r = {rank}, {len(models.polytopic.params)} local models)")
    if sensor_design is not None:
        t0 = time.perf_counter()
        sensors = sensor_design(models)
        timings["sensor_design_s"] = time.perf_counter() - t0
    if sensors is None:
        raise ConfigError("fit needs sensors (or a sensor_design)")
    tuning = recipe.tuning
    fp = pipeline.filter_params(models, train, sensors, noise_std, tuning)
    if recipe.rom.ridge_by_filter:
        t0 = time.perf_counter()
        models = selection.refit_by_filter(models, train, sensors, fp, noise_std, recipe.rom, seed, engine=engine,
                                           process_noise=tuning.process_noise)
        fp = pipeline.filter_params(models, train, sensors, noise_std, tuning)
        timings["ridge_by_filter_s"] = time.perf_counter() - t0
        info = models.polytopic.fit_info
        log(f"ridge by leave-one-out filter error: {info['ridge']:.2g} "
            f"(one-step criterion: {info['loo_one_step_ridge']:.2g}), parameter coordinate "
            f"power {models.polytopic.power:g}"
            + (f", process-noise scale {info['process_noise_scale']:.3g}" if "process_noise_scale" in info else "")
            + f" in {timings['ridge_by_filter_s']:.1f} s")
    if models.polytopic.fit_info.get("ill_conditioned"):
        warnings.warn(SelectionWarning(
            f"the joint fit of A(p) is singular to working precision at the chosen ridge "
            f"{models.polytopic.fit_info['ridge']:.2g}: the training runs do not determine how every one of the "
            f"{rank} reduced coordinates moves with p (a smaller rank, or runs that excite more of the state, would "
            "help)"), stacklevel=2)
    identifiability = None
    if vector:
        t0 = time.perf_counter()
        verdict = component_verdict(models, train, sensors, fp, noise_std, seed)
        timings["identifiability_s"] = time.perf_counter() - t0
        names = train.param_names
        log("identifiability per component (Cramér-Rao std on the training data): " + ", ".join(
            f"{n} {s:.3g} ({'identifiable' if ok else 'not identifiable'} at node spacing {h:.3g})"
            for n, s, h, ok in zip(names, verdict["crb_std"], verdict["spacing"], verdict["identifiable"])))
        blind = [n for n, ok in zip(names, verdict["identifiable"]) if not ok]
        if blind:
            warnings.warn(IdentifiabilityWarning(
                f"the sensors cannot tell {', '.join(blind)} apart through this model (Cramér-Rao std above a quarter "
                "of the node spacing on the training data): the filters will report them near their prior"),
                stacklevel=2)
        if models.polytopic.fit_info.get("local_fit") == "joint" and len(training_nodes(train.params).interior):
            err = vector_model_error(models, train, sensors, fp, noise_std, seed)
            timings["model_error_s"] = err["seconds"]
            fp = fp._replace(p_model_var=err["var"])
            log("the model's own error in p (std per component, held-out nodes): " + "; ".join(
                "(" + ", ".join(f"{v:.3g}" for v in np.sqrt(row)) + ")" for row in err["var"][err["held_out"]])
                + f" ({err['seconds']:.2f} s)")
        else:
            log("the model's own error in p: not measured (it needs the joint fit and a node to hold out)")
    elif len(models.polytopic.params) >= 3:
        t0 = time.perf_counter()
        identifiability = profile_identifiability(models, train, sensors, fp, noise_std, seed)
        timings["identifiability_s"] = time.perf_counter() - t0
        log(f"{identifiability.line()} ({timings['identifiability_s']:.2f} s)")
        if not identifiability.all_identifiable:
            warnings.warn(IdentifiabilityWarning(identifiability.warning_message()), stacklevel=2)
        fp = fp._replace(p_model_var=identifiability.model_error_var())
    else:
        log("identifiability: not profiled (it needs three or more distinct training parameters)")
    if tuning.parameter.changes:
        t0 = time.perf_counter()
        fp, line = selection.with_change_null(models, train, sensors, fp, noise_std, tuning, seed, engine)
        timings["change_scale_s"] = time.perf_counter() - t0
        log(f"{line} ({timings['change_scale_s']:.2f} s)")
    t0 = time.perf_counter()
    lifts = selection.fit_lifts(models, train, fp, tuning.reconstruction)
    if lifts:
        timings["fit_lifts_s"] = time.perf_counter() - t0
        log(f"reconstruction lifts fitted in {timings['fit_lifts_s']:.2f} s")
    layout = {"coords": {k: np.asarray(v) for k, v in train.coords.items()}, "space_dims": tuple(train.space_dims),
              "space_shape": tuple(train.space_shape), "coord_dims": dict(train.coord_dims),
              "param_names": tuple(train.param_names)}
    return Model(models, fp, recipe, sensors, float(noise_std), lifts, timings, layout, identifiability)


def load(path) -> Model:
    """The :class:`Model` saved in ``path`` (by :meth:`Model.save`), its checksum verified."""
    return Model(**model_io.load(path)[0])
