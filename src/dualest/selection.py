"""Settings chosen by leave-one-parameter-out on the training data, with the filters in the loop.

* :func:`refit_by_filter` — the joint fit's ridge, and optionally its parameter coordinate, by the
  known-p Kalman filter's error on each held-out training trajectory;
* :func:`fit_lifts` — the reconstruction lifts of a :class:`~dualest.tuning.Reconstruction`, with
  their degree and features chosen by leave-one-out;
* :func:`change_null` — the null of the test that p has changed and the calibration of p's variance,
  measured on the training runs.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from .choice import Assessment, LeaveOneOut, assess, assess_extended, extend_geometric, issue, within_one_se
from .data import TrajectorySet
from .errors import ConfigError, DataError
from .estimators import engine as eng
from .estimators.params import FilterParams, KFParams, known_p_params
from .estimators.jax_engine import change_statistic
from .estimators.spec import CHANGE_SIGMA, rrom_kf
from .filters.riccati import steady_state_cov
from .pipeline import process_noise_scale
from .rom import LiftSystem, Models, PolytopicROM, fit_joint_operators, fit_lift
from .rom.coordinate import check_coordinate
from .rom.joint import RIDGE_GRID, is_explicit_ridge_grid, training_nodes
from .rom.lift import LIFT_DEGREES
from .rom.models import _residual_cov
from .sensors import PointSensors, noisy_measurements
from .tuning import PROCESS_NOISE_SCALES, ProcessNoise, Reconstruction, RomChoice


MIN_SCALE_NODES = 3
"""Held-out nodes the process noise's scale is chosen over, at least (fewer keep 1).  The one-standard-error rule
needs the spread of the nodes' errors to judge a difference by: one node has none, two give it one degree of
freedom.  On a 3 x 3 grid's one node (``cylinder-2p``, its centre) the criterion's best is 0.03, with which every
test point inside the cells did worse than at 1 (``docs/design.md``)."""


def refit_by_filter(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams, noise_std: float,
                    rom: RomChoice, seed: int = 0, engine: str = "numba",
                    process_noise: ProcessNoise | None = None) -> Models:
    """The joint fit's ridge, and with ``rom.coordinate`` its parameter coordinate, chosen by leave-one-p-out
    *filter* error.

    For each candidate (coordinate power a, ridge) and each interior node (distinct training p; for a vector
    parameter the nodes :attr:`~dualest.rom.joint.TrainingNodes.interior` holds out, as the one-step criterion
    does: inside the range in every component with three or more values), the
    joint operators fitted without any trajectory at that p give ``A(p)``; the known-p Kalman filter
    with the study's ``Q``, ``H``, ``R`` and prior runs on each of that node's trajectories' noisy
    sensor readings (seeded), and its second-half relative MSE in the POD coordinates is averaged
    over all the held-out trajectories.  The one-step criterion of
    :func:`dualest.rom.fit_joint_operators` can pick a ridge for which the filters diverge; this one
    scores what the filters do.  Powers for which the training parameters are not all positive are
    skipped.  A best ridge at an edge of its grid extends the grid beyond it for every power
    (:func:`dualest.choice.extend_geometric`); a ridge still at the edge with its criterion still falling
    warns (:class:`~dualest.errors.SelectionWarning`); a power at an edge of its grid, or a choice weakly
    determined, is a note; every note is in ``fit_info["selection_notes"]``.  Returns the models with
    the polytopic operators refitted (and its weight function in the chosen coordinate).  The coordinate is
    chosen for a scalar parameter only: the weights take one power for all the components of a vector.

    With ``process_noise`` a :class:`~dualest.tuning.ProcessNoise` whose scale is a ``LeaveOneOut``, the scale of
    the polytopic filters' process noise is then chosen at that ridge and power by the same error: the largest
    scale within one standard error of the best (:func:`dualest.choice.within_one_se`), the errors paired by held-out
    node (the trajectories of one node share its model error: the node is what a choice must hold across).  The
    known-p filter's error falls as the noise shrinks towards the polytopic model's own one-step error and then
    levels off; what a larger noise buys below that level, it cannot see: the adaptive filters' honest uncertainty
    in p.  With fewer than :data:`MIN_SCALE_NODES` held-out nodes the scale stays 1: on ``cylinder-2p`` the one
    node, at the grid's centre, scores 0.03 best, while at the test points inside the cells every scale below 1
    lowers the filters' gain on rROM-KF and the coverage of Re.  The scale is stored in ``fit_info["process_noise_scale"]``, where
    :func:`dualest.pipeline.filter_params` reads it.
    """
    poly = models.polytopic
    info = dict(poly.fit_info or {})
    if info.get("local_fit") != "joint" or not rom.ridge_by_filter:
        raise ConfigError("choosing the ridge by filter error needs local_fit='joint' and "
                          "ridge=LeaveOneOut(criterion='filter')")
    nodes = training_nodes(train.params)
    Z, params = train.snapshots[nodes.order], np.asarray(train.params, dtype=float)[nodes.order]
    vector = nodes.values.ndim == 2
    folds = [int(i) for i in nodes.interior]  # the held-out nodes (a scalar p: 1 .. q-2)
    if not folds:
        raise DataError("choosing the ridge by leave-one-out needs at least three training parameters"
                        + (" (distinct values of at least one component)" if vector else ""))
    if vector and rom.coordinate is not None:
        raise ConfigError("the parameter coordinate is chosen for a scalar parameter only (the weights take one "
                          "power for every component); drop RomChoice.coordinate (dualest.tuning.for_vector)")
    if rom.coordinate is None:
        powers = [poly.power]
    else:
        powers = []
        for a in rom.coordinate.candidates(()):
            try:
                check_coordinate(a, nodes.values)
            except ConfigError:
                continue
            powers.append(float(a))
        if not powers:
            raise ConfigError("no candidate parameter coordinate is defined on the training parameters")
    ridge_grid = rom.ridge.candidates(RIDGE_GRID)
    U = models.robust.U
    xs = [z @ U for z in Z]
    rng = np.random.default_rng([seed, 7919])
    ys = [sensors.observe(z) + noise_std * rng.standard_normal((len(z), sensors.n_meas)) for z in Z]
    ad = fp.adaptive
    degree = int(info["degree"])
    held = [j for i in folds for j in nodes.groups[i]]  # their trajectories, fold by fold
    fold_of = [k for k, i in enumerate(folds) for _ in nodes.groups[i]]
    keeps = {i: np.flatnonzero(nodes.index != i) for i in folds}  # the trajectories each fold is fitted on
    x_true = np.stack([xs[j] for j in held])
    zz = np.stack([np.sum(Z[j] ** 2, axis=-1) for j in held])
    ys_folds = np.stack([ys[j] for j in held])
    kf = dataclasses.replace(rrom_kf(), id="known-p-kf")  # the KF on given operators, all folds in one batch
    scores = {a: {} for a in powers}
    choose_scale = process_noise is not None and process_noise.chosen
    Q0 = ad.Q / (process_noise_scale(models, process_noise) if process_noise is not None else 1.0)  # scale 1

    def fold_operators(a, lam):
        A = [fit_joint_operators([xs[j] for j in keeps[i]], params[keeps[i]], degree, float(lam),
                                 at=[nodes.values[i]], power=a)[0][0] for i in folds]
        return np.stack([A[k] for k in fold_of])

    def errors(A, Q):  # each held-out trajectory's second-half relative MSE (inf where the filter diverged)
        kp = KFParams(A, Q, ad.H, ad.R, ad.m0, ad.P0, params[held])
        with np.errstate(all="ignore"):
            e = np.sum((x_true - eng.run(kf, kp, ys_folds, engine=engine).x) ** 2, axis=-1) / zz
            e = e[:, e.shape[1] // 2 :].mean(axis=1)
        return np.where(np.isfinite(e), e, np.inf)

    def score(lam):  # every power at one ridge; the ridge's score is its best over the powers
        for a in powers:
            scores[a][float(lam)] = float(np.mean(errors(fold_operators(a, lam), ad.Q)))
        return min(scores[a][float(lam)] for a in powers)

    profile = {float(lam): score(lam) for lam in ridge_grid}
    added = extend_geometric(profile, score)
    best_a, best = min(((a, lam) for a in powers for lam in scores[a]), key=lambda k: scores[k[0]][k[1]])
    # the ridge is assessed on what chose and extended it: its best score over the powers
    verdicts = [assess_extended("ridge (leave-one-out filter error)", profile, best, ridge_grid, added,
                                explicit=is_explicit_ridge_grid(rom.ridge))]
    if len(powers) > 1:
        by_power = {a: min(scores[a].values()) for a in powers}
        # a note only: the powers are named coordinates (p, sqrt p, log p, 1/p, ...), not samples of a range, and
        # the end 1 is p itself, what a system near-linear in p picks (a warning there would fire on most)
        verdicts.append(assess("parameter coordinate power (leave-one-out filter error)", by_power, best_a,
                               warn_edge=False))
    scale_info = {}
    if choose_scale:
        A_best = fold_operators(best_a, best)
        # not extended beyond the grid: below its end the adaptive filters pay for a p they do not know (tuning)
        per_scale = {float(c): errors(A_best, float(c) * Q0)
                     for c in process_noise.scale.candidates(PROCESS_NOISE_SCALES)}
        by_scale = {c: float(np.mean(e)) for c, e in per_scale.items()}
        verdicts.append(assess("process-noise scale (leave-one-out filter error)", by_scale, warn_edge=False))
        node_of = np.asarray(fold_of)
        by_node = {c: np.array([e[node_of == k].mean() for k in range(len(folds))]) for c, e in per_scale.items()}
        picked = within_one_se(by_node) if len(folds) >= MIN_SCALE_NODES else None
        if picked is None:
            chosen, detail = 1.0, (f"{len(folds)} held-out node{'s' if len(folds) > 1 else ''} cannot show that a "
                                   f"scale holds across p (it needs {MIN_SCALE_NODES}): 1 kept"
                                   if len(folds) < MIN_SCALE_NODES
                                   else "the known-p filter diverged at every scale tried: 1 kept")
        else:
            chosen, lowest = picked
            detail = (f"{chosen:.3g}, the largest within one standard error of the best, {lowest:.3g}, over the "
                      f"{len(folds)} held-out nodes" if chosen != lowest else "")
        if detail:
            verdicts.append(Assessment(chosen, None, 0.0, f"process-noise scale (leave-one-out filter error): {detail}"))
        scale_info = {"process_noise_scale": chosen, "loo_filter_error_by_scale": by_scale}
        if picked is None:
            scale_info["process_noise_scale_kept"] = detail  # why 1 was kept, for the reports
    ops, new_info = fit_joint_operators(xs, params, degree, best, power=best_a)
    new_info = {"local_fit": "joint", **new_info, "ridge_criterion": "loo-filter", "loo_filter_error": scores[best_a],
                "loo_one_step_ridge": info.get("ridge"), **scale_info, "selection_notes": issue(verdicts)}
    if len(powers) > 1:
        new_info |= {"power_criterion": "loo-filter",
                     "loo_filter_error_by_power": {f"{a:g}": min(scores[a].values()) for a in powers}}
    refit = PolytopicROM(U=poly.U, operators=ops, params=poly.params,
                         Q=_residual_cov(xs, [ops[k] for k in nodes.index]), weights=(dataclasses.replace(poly.weights, power=best_a)
                                  if hasattr(poly.weights, "power") else poly.weights), fit_info=new_info)
    return Models(models.robust, refit)


def fit_lifts(models: Models, train: TrajectorySet, fp: FilterParams, reconstruction: Reconstruction) -> dict:
    """The reconstruction lifts of ``reconstruction`` (empty for ``kind="pod"``), keyed by estimator id.

    The jKF, the mKF and the known-p KF share one lift polynomial in p; rROM-KF, which has no p,
    gets the best p-independent one (``degree = 0``); both with or without the quadratic features as
    ``reconstruction`` says.  Each is fitted (:func:`dualest.rom.fit_lift`, on one
    :class:`dualest.rom.LiftSystem`) with its filter's steady-state posterior covariance as the
    feature-error covariance: the robust model's for rROM-KF, the mean over the nodes (distinct
    training p) of the known-p filter's on ``A(p)`` for the others.  Every training trajectory
    contributes; leave-one-out leaves out all the trajectories of a node together, over the nodes
    :attr:`~dualest.rom.joint.TrainingNodes.interior` holds out (a scalar p: all but the first and last).  A vector
    parameter gets the same selection: the lift's features are then tensor-product monomials of each component's
    scaled coordinate (:class:`dualest.rom.Lift`), a component's exponent at most one less than its distinct
    training values, and the degrees tried those every held-out fit determines
    (:class:`dualest.rom.lift.DegreeLimits`).
    """
    if reconstruction.kind == "pod":
        return {}
    deg, quad = reconstruction.degree, reconstruction.quadratic
    nodes = training_nodes(train.params)
    max_degree = max(deg.candidates(LIFT_DEGREES)) if isinstance(deg, LeaveOneOut) else deg
    any_quad = any(quad.candidates((False, True))) if isinstance(quad, LeaveOneOut) else quad
    system = LiftSystem(train.snapshots, train.params, models.robust.U, max_degree, any_quad)
    params = nodes.values
    rob = fp.robust
    S_rob = steady_state_cov(rob.A, rob.Q, rob.H, rob.R)
    kp = known_p_params(fp.adaptive, models.polytopic.weights, params)
    S_ad = np.mean([steady_state_cov(kp.A[i], kp.Q[i], kp.H[i], kp.R[i]) for i in range(len(params))], axis=0)
    den = reconstruction.kind == "denoised"
    lift_rob = fit_lift(system, None, None, 0, S_rob, quadratic=quad, denoise=den, label="lift of rROM-KF")
    lift_ad = fit_lift(system, None, None, deg, S_ad, quadratic=quad, denoise=den,
                       label="lift of jKF/mKF/MMKF/known-p KF")
    return {"rrom-kf": lift_rob, "jkf": lift_ad, "mkf": lift_ad, "mmkf": lift_ad, "known-p-kf": lift_ad}


def change_null(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams, noise_std: float,
                tuning, seed: int = 0, engine: str = "numba") -> tuple[np.ndarray, np.ndarray]:
    """What the filters of a p that may change take from runs where p is known not to move: per training node,
    ``(change_scale, p_var_scale)`` (``AdaptiveParams``' fields, each ``(q,)`` or ``(q, d)`` for a vector parameter).

    The jKF and the mKF of ``tuning`` (:meth:`dualest.tuning.Tuning.estimators`) with the constant-p model run on
    each training trajectory's simulated readings (seeded, ``noise_std``), and over the second half of each run:

    * ``change_scale``: the root mean square of the jKF's change statistic
      (:func:`~dualest.estimators.jax_engine.change_statistic`), pooled over the runs of a node, over its nominal
      spread.  The test (:data:`dualest.estimators.spec.CHANGE_WINDOW`) takes p's normalised corrections to be
      N(0, 1) and white while p stays put; where the model's own error in p exceeds the filter's uncertainty they
      are not (on Burgers at p = 0 the spread is 6.6 times the nominal one) and the test would fire on a constant
      p.  Values below 1 are raised to 1: the test is never made more sensitive than its nominal null.
    * ``p_var_scale``: the mean of ``(p_hat - p)^2 / P`` (the filter's squared error of p over its posterior
      variance), pooled over the runs of a node, the larger of the two filters'.  The filters' process noise is
      that of the worst node's model, so on a constant p their posterior variance of p overstates the error where
      the polytopic model fits well (on Burgers 0.05-0.3 at p >= 0.2) and understates it where it does not (25 at
      p = 0); the reported variance of a p that may change is calibrated by it
      (:func:`~dualest.estimators.jax_engine.reported_p_var`)."""
    nodes = training_nodes(train.params)
    ad = fp.adaptive._replace(p_changes=np.float64(0.0))
    if np.shape(nodes.values) != np.shape(ad.centers):
        raise DataError(f"the training set's {len(nodes.values)} parameter values are not the model's nodes "
                        f"({np.shape(ad.centers)[0]})")
    ys = noisy_measurements(train.snapshots, sensors, noise_std, np.random.SeedSequence([seed, 8191]))
    half = train.n_time // 2
    truth = np.asarray(train.params, dtype=float).reshape((train.n_traj, 1) + np.shape(ad.p0))

    def by_node(per_run):  # (trajectories,) or (.., d) -> (q,) or (q, d): the mean over each node's runs
        per_run = per_run[nodes.order]
        return np.stack([np.mean(per_run[g], axis=0) for g in nodes.groups])

    specs = {s.kind: s for s in tuning.estimators(models.polytopic.weights, known_p=False) if s.kind in ("jkf", "mkf")}
    cal = []
    for kind, spec in specs.items():
        est = eng.run(spec, ad, ys, engine=engine)
        p, v = np.asarray(est.p), np.asarray(est.p_var)
        cal.append(by_node(np.mean((p[:, half:] - truth) ** 2 / np.maximum(v[:, half:], 1e-300), axis=1)))
        if kind == "jkf":
            zbar = np.asarray(jax.vmap(change_statistic, in_axes=(0, 0, 0, None, None, None))(
                est.p, est.p_var, est.n_reported, ad.p0, ad.p_var0, ad.q_p))
            spread = np.sqrt(by_node(np.mean(zbar[:, half:] ** 2, axis=1))) / CHANGE_SIGMA
    return np.maximum(spread, 1.0), np.max(cal, axis=0)


def with_change_null(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams, noise_std: float,
                     tuning, seed: int = 0, engine: str = "numba") -> tuple[FilterParams, str]:
    """``fp`` with :func:`change_null`'s ``change_scale`` and ``p_var_scale`` in its adaptive parameters, and a line
    for the log (what every fit of a recipe whose p may change does: :func:`dualest.model.fit`, the vector studies)."""
    scale, cal = change_null(models, train, sensors, fp, noise_std, tuning, seed, engine)
    fp = fp._replace(adaptive=fp.adaptive._replace(change_scale=np.asarray(scale, dtype=float),
                                                   p_var_scale=np.asarray(cal, dtype=float)))
    return fp, ("on a constant p at the nodes, the change test's null (its spread over the nominal one, at least 1): "
                + ", ".join(f"{v:.2f}" for v in np.ravel(scale)) + "; the filters' squared error of p over their "
                "variance: " + ", ".join(f"{v:.3g}" for v in np.ravel(cal)))
