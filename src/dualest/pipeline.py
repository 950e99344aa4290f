"""From trajectories to estimates and metrics: the system-independent part of a study.

``fit_models`` builds both ROMs from a training :class:`~dualest.data.TrajectorySet`;
``filter_params`` turns them, a sensor layout and a :class:`Tuning` into the
parameter pytrees of the estimators; ``run_estimators`` runs all four
estimators over a batch of reference trajectories (one vmapped, jitted call
per estimator); ``summarize`` reduces the result to the study's numbers.
Every tuning choice is a field of :class:`Tuning` and is written into results.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from . import estimators as est
from . import metrics
from .data import TrajectorySet
from .errors import ConfigError, DataError
from .filters.unscented import MerweScaledSigmaPoints
from .rom import (
    LIFT_DEGREES,
    RIDGE_GRID,
    LiftSystem,
    LinearROM,
    PolytopicROM,
    _residual_cov,
    check_coordinate,
    fit_joint_operators,
    fit_lift,
    fit_polytopic_rom,
    fit_robust_rom,
    leave_one_out_residual_cov,
    make_weights,
)
from .sensors import PointSensors

ESTIMATORS = ("rROM-KF", "apROM-jKF", "apROM-mKF", "apROM-KF (true p)")


@dataclass(frozen=True)
class Tuning:
    """Every tuning choice of the filters, with its principled default.

    Attributes:
        process_noise: which one-step residual covariance ``C_res`` (reduced
            coordinates, training data) sets the process noise ``Q = q_scale * C_res``:
            "robust" (default): the robust model's residuals on all training data,
            the same Q for every estimator, so they differ only in their dynamics
            model; "own": each model's own residuals (rROM: robust; apROM: each
            local model on its own trajectory, pooled; near zero when the local
            fits are exact, as for Burgers' periodic attractor, which makes the
            state filters over-confident); "loo": rROM robust, apROM the
            leave-one-out residuals of the polytopic model (see
            :func:`dualest.rom.leave_one_out_residual_cov`).
        q_scale: multiplies ``C_res``.
        p0_scale: multiplies the initial state covariance ``P0`` (see ``state_prior``).
        state_prior: the initial state estimate, for every estimator alike: "zero"
            (the paper: ``x = 0`` with ``P0 = p0_scale * E[x x^T]``, the second moment of
            the training POD coefficients) or "mean" (beyond the paper: their mean, with
            their covariance).  With the cylinder's uncentred POD the paper's prior puts
            variance ~1e4 on the mean-flow mode; its early, badly modelled updates then
            leave an error there that the closed loop removes with a time constant of
            thousands of steps (measured in studies/cylinder/ablation.md).
        reconstruction: how an estimate becomes a full state: "pod" (the paper,
            ``U x``) or "lifted" (beyond the paper, ``U x + B^T f(x, p)``, a map to the
            truncated POD modes' span fitted on the training snapshots, of the features
            ``[x; 1]`` times powers of p for the estimators that know or estimate p
            (p-independent for rROM-KF), optionally with the products ``x_i x_j``;
            see :func:`dualest.rom.fit_lift`) or "denoised" (the lifted one, and the
            estimate itself corrected inside span(U) by the same errors-in-variables
            regression: ``U (x + E^T f) + B^T f``, ``fit_lift(denoise=True)``).
        lift_degree: the degree in p of the apROM lift, or "loo" (default): chosen from 1-3
            by leave-one-p-out on the training trajectories.
        lift_quadratic: whether the lifts (rROM-KF's and apROM's) also use the products
            ``x_i x_j`` (a quadratic manifold), or "loo" (default): chosen by leave-one-p-out.
        param_var0: initial variance of p; ``None`` means ``dp^2 / 12``, the
            variance of a uniform prior on the training range ``dp``.
        param_walk_std: std of the random walk of p per step, as a fraction of ``dp``.
        alpha, beta, kappa: van der Merwe scaled sigma points.
        param_constraint: how p is kept in the training range ("clip": the
            transition uses ``A(clip(p))`` and the mean is clipped after each update).
        param_prior_mean: prior mean of p; ``None`` means the mean of the training
            parameters (the paper's choice).  Must lie in the training range.
        mkf_param_noise: observation noise of the mKF parameter filter,
            "innovation" (state-filter predicted innovation covariance) or "sensor" (R).
        mkf_sensitivity: how the mKF's parameter filter sees ``p``: "none" (the
            paper: through one model step from the last state estimate) or
            "recurrent" (beyond the paper: also through the state estimate's
            recurrent derivative ``d x_hat / d p``, and the state filter's process
            noise gains the parameter's variance; see :func:`dualest.estimators.mkf_step`).
    """

    process_noise: str = "robust"
    q_scale: float = 1.0
    p0_scale: float = 1.0
    state_prior: str = "zero"
    reconstruction: str = "pod"
    lift_degree: int | str = "loo"
    lift_quadratic: bool | str = "loo"
    param_var0: float | None = None
    param_prior_mean: float | None = None
    param_walk_std: float = 1e-4
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    param_constraint: str = "clip"
    mkf_param_noise: str = "innovation"
    mkf_sensitivity: str = "none"

    def __post_init__(self):
        for name in ("q_scale", "p0_scale", "param_walk_std", "alpha"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"tuning.{name} must be positive, got {v}")
        if self.param_var0 is not None and not self.param_var0 > 0:
            raise ConfigError(f"tuning.param_var0 must be positive, got {self.param_var0}")
        if self.process_noise not in ("robust", "own", "loo"):
            raise ConfigError(
                f"tuning.process_noise must be 'robust', 'own' or 'loo', got {self.process_noise!r}"
            )
        if self.state_prior not in ("zero", "mean"):
            raise ConfigError(f"tuning.state_prior must be 'zero' or 'mean', got {self.state_prior!r}")
        if self.reconstruction not in ("pod", "lifted", "denoised"):
            raise ConfigError(f"tuning.reconstruction must be 'pod', 'lifted' or 'denoised', got {self.reconstruction!r}")
        if not (self.lift_degree == "loo" or (isinstance(self.lift_degree, int) and 1 <= self.lift_degree <= 3)):
            raise ConfigError(f"tuning.lift_degree must be 'loo' or an integer in [1, 3], got {self.lift_degree!r}")
        if self.lift_quadratic not in (True, False, "loo"):
            raise ConfigError(f"tuning.lift_quadratic must be True, False or 'loo', got {self.lift_quadratic!r}")
        if self.param_constraint != "clip":
            raise ConfigError(f"tuning.param_constraint must be 'clip', got {self.param_constraint!r}")
        if self.mkf_sensitivity not in ("none", "recurrent"):
            raise ConfigError(
                f"tuning.mkf_sensitivity must be 'none' or 'recurrent', got {self.mkf_sensitivity!r}"
            )
        if self.mkf_param_noise not in ("innovation", "sensor"):
            raise ConfigError(
                f"tuning.mkf_param_noise must be 'innovation' or 'sensor', got {self.mkf_param_noise!r}"
            )


class Models(NamedTuple):
    robust: LinearROM
    polytopic: PolytopicROM


def fit_models(
    train: TrajectorySet,
    rank: int,
    local_rank: int | None = None,
    weights: str = "softmax",
    weight_kwargs: Mapping | None = None,
    svd_method: str = "auto",
    local_fit: str = "dmd",
    degree: int = 1,
    ridge: float | str = "loo",
) -> Models:
    """Robust and polytopic ROMs on one POD basis; see :func:`dualest.rom.fit_polytopic_rom`."""
    order = np.argsort(train.params)
    Z = train.snapshots[order]
    robust = fit_robust_rom(Z, rank, svd_method)
    poly = fit_polytopic_rom(
        Z,
        train.params[order],
        rank,
        local_rank=local_rank,
        weights=make_weights(weights, **dict(weight_kwargs or {})),
        svd_method=svd_method,
        basis=robust.U,
        local_fit=local_fit,
        degree=degree,
        ridge=ridge,
    )
    return Models(robust, poly)


class FilterParams(NamedTuple):
    robust: est.KFParams
    adaptive: est.AdaptiveParams
    oracle: Callable[[np.ndarray], est.KFParams]  # true p (batch,) -> batched KFParams


def filter_params(
    models: Models, train: TrajectorySet, sensors: PointSensors, noise_std: float, tuning: Tuning
) -> FilterParams:
    if not (np.isfinite(noise_std) and noise_std > 0):
        raise ConfigError(f"noise_std must be positive, got {noise_std}")
    U = models.robust.U
    r = U.shape[1]
    H = jnp.asarray(sensors.reduced(U))
    R = noise_std**2 * jnp.eye(sensors.n_meas)
    x_train = train.snapshots.reshape(-1, train.n_space) @ U
    if tuning.state_prior == "mean":
        mean = x_train.mean(axis=0)
        m0 = jnp.asarray(mean)
        d = x_train - mean
        P0 = tuning.p0_scale * (d.T @ d) / x_train.shape[0]
    else:
        m0 = jnp.zeros(r)
        P0 = tuning.p0_scale * (x_train.T @ x_train) / x_train.shape[0]
    lo, hi = models.polytopic.p_range
    dp = hi - lo
    p_var0 = tuning.param_var0 if tuning.param_var0 is not None else dp**2 / 12.0
    p0 = float(np.mean(models.polytopic.params)) if tuning.param_prior_mean is None else tuning.param_prior_mean
    if not lo <= p0 <= hi:
        raise ConfigError(f"tuning.param_prior_mean = {p0} is outside the training range [{lo}, {hi}]")
    Q_adaptive = {
        "robust": models.robust.Q,
        "own": models.polytopic.Q,
        "loo": None,
    }[tuning.process_noise]
    if Q_adaptive is None:
        order = np.argsort(train.params)
        Q_adaptive = leave_one_out_residual_cov(models.polytopic, train.snapshots[order])
    robust = est.KFParams(
        A=jnp.asarray(models.robust.A),
        Q=tuning.q_scale * jnp.asarray(models.robust.Q),
        H=H,
        R=R,
        m0=m0,
        P0=jnp.asarray(P0),
        p=jnp.asarray(np.nan),
    )
    adaptive = est.AdaptiveParams(
        operators=jnp.asarray(models.polytopic.operators),
        centers=jnp.asarray(models.polytopic.params),
        Q=tuning.q_scale * jnp.asarray(Q_adaptive),
        H=H,
        R=R,
        m0=m0,
        P0=jnp.asarray(P0),
        p0=jnp.asarray(p0),
        p_var0=jnp.asarray(p_var0),
        q_p=jnp.asarray((tuning.param_walk_std * dp) ** 2),
    )

    def oracle(p_true):
        p_true = jnp.asarray(p_true)
        A = jax.vmap(lambda p: est.polytopic_operator(adaptive, models.polytopic.weights, p))(p_true)
        b = p_true.shape[0]
        tile = lambda a: jnp.broadcast_to(a, (b,) + a.shape)
        return est.KFParams(A, tile(adaptive.Q), tile(H), tile(R), tile(m0), tile(adaptive.P0), p_true)

    return FilterParams(robust, adaptive, oracle)


def make_estimators(models: Models, tuning: Tuning) -> dict[str, est.Estimator]:
    scheme = MerweScaledSigmaPoints(alpha=tuning.alpha, beta=tuning.beta, kappa=tuning.kappa)
    w = models.polytopic.weights
    return {
        "rROM-KF": est.rrom_kf(),
        "apROM-jKF": est.aprom_jkf(w, scheme),
        "apROM-mKF": est.aprom_mkf(w, scheme, tuning.mkf_param_noise, tuning.mkf_sensitivity),
        "apROM-KF (true p)": est.oracle_kf(),
    }


def get_estimator(name: str, models: Models, tuning: Tuning) -> est.Estimator:
    """The estimator called ``name`` (one of :data:`ESTIMATORS`)."""
    ests = make_estimators(models, tuning)
    if name not in ests:
        raise ConfigError(f"unknown estimator {name!r}; expected one of {list(ests)}")
    return ests[name]


def check_measurements(ys, n_meas: int, name: str = "ys") -> np.ndarray:
    """Validate a batch of measurement sequences before any computation.

    ``ys`` is ``(batch, time, n_meas)`` (or a list of ``(time, n_meas)`` arrays of
    one length); NaN marks a sensor that did not report, infinities are errors.
    """
    if isinstance(ys, (list, tuple)):
        shapes = {np.shape(y) for y in ys}
        if len(shapes) > 1:
            raise DataError(f"{name}: measurement sequences have different shapes {sorted(shapes)}")
    try:
        ys = np.asarray(ys, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{name}: measurements must be numeric arrays ({exc})") from None
    if ys.ndim != 3 or ys.shape[2] != n_meas or ys.shape[1] < 1:
        raise DataError(
            f"{name}: measurements must have shape (batch, time, {n_meas}) for {n_meas} sensors, got {ys.shape}"
        )
    if np.isinf(ys).any():
        k = tuple(int(i) for i in np.argwhere(np.isinf(ys))[0])
        raise DataError(f"{name}: infinite measurement at index {k} (use NaN to mark a missing sensor value)")
    return ys


class RunResult(NamedTuple):
    estimates: dict[str, est.Estimate]  # each field (batch, time, ...)
    seconds: dict[str, float]  # run wall time per estimator (compiled)
    compile_seconds: dict[str, float]  # compile (or compilation-cache load) time per estimator


def run_estimators(
    models: Models, fp: FilterParams, tuning: Tuning, ys: np.ndarray, p_true: np.ndarray
) -> RunResult:
    """All four estimators over ``ys`` (batch, time, m); ``p_true`` (batch,) for the oracle."""
    ys = check_measurements(ys, fp.robust.H.shape[0])
    p_true = np.asarray(p_true, dtype=float)
    if p_true.shape != (ys.shape[0],):
        raise DataError(f"p_true must have shape ({ys.shape[0]},), one per measurement sequence; got {p_true.shape}")
    ys = jnp.asarray(ys)
    ests = make_estimators(models, tuning)
    out, secs, compile_secs = {}, {}, {}
    for name, e in ests.items():
        if name == "rROM-KF":
            args, axes = (fp.robust, ys), (None, 0)
        elif name.startswith("apROM-KF"):
            args, axes = (fp.oracle(p_true), ys), (0, 0)
        else:
            args, axes = (fp.adaptive, ys), (None, 0)
        t0 = time.perf_counter()
        fn = jax.jit(jax.vmap(e.filter, in_axes=axes)).lower(*args).compile()
        compile_secs[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = jax.block_until_ready(fn(*args))
        secs[name] = time.perf_counter() - t0
        out[name] = jax.tree_util.tree_map(np.asarray, res)
    return RunResult(out, secs, compile_secs)


class ReferenceStats(NamedTuple):
    """What the errors of any estimate of the reference runs need, formed in one pass over them:
    ``zz = ||z||^2`` and ``zx = U^T z`` per run and step, ``zb[name] = B z`` and the Gram blocks
    ``(B B^T, B U)`` for each estimator's :class:`dualest.rom.Lift` (none when the reconstruction is
    the POD one), and the true p."""

    zz: np.ndarray  # (runs, time)
    zx: np.ndarray  # (runs, time, r)
    zb: dict  # estimator name -> (runs, time, n_features)
    p: np.ndarray  # (runs,)
    U: np.ndarray
    lifts: dict  # estimator name -> Lift
    grams: dict  # estimator name -> (B B^T, B U) of its lift


def reference_stats(refs, U: np.ndarray, lifts: Mapping[str, Any] | None = None) -> ReferenceStats:
    """:class:`ReferenceStats` of ``refs``: a :class:`dualest.study.References` (windows of longer
    trajectories: each trajectory is projected once, in one product with ``U`` and every lift's
    ``B``, and the windows are sliced from it, so overlapping initial conditions cost nothing extra
    and the full-size states are never stacked) or a ``(batch, time, space)`` array (p unknown)."""
    lifts = dict(lifts or {})
    distinct = list({id(v): v for v in lifts.values()}.values())  # estimators may share a lift
    M = np.concatenate([np.asarray(U)] + [lift.B.T for lift in distinct], axis=1)
    cuts = np.cumsum([U.shape[1]] + [lift.B.shape[0] for lift in distinct])

    def project(z):
        return np.sum(z * z, axis=-1), z @ M

    if hasattr(refs, "trajectories"):
        used = np.unique(np.asarray(refs.run_traj))
        per = {int(j): project(refs.trajectories[int(j)]) for j in used}
        win = [(per[int(j)][0][s : s + refs.n_steps], per[int(j)][1][s : s + refs.n_steps])
               for j, s in zip(refs.run_traj, refs.start)]
        p = np.asarray(refs.p, dtype=float)
    else:
        win = [project(z) for z in refs]
        p = np.full(len(win), np.nan)
    zz = np.stack([w[0] for w in win])
    proj = np.stack([w[1] for w in win])
    parts = np.split(proj, cuts[:-1], axis=-1)
    slot = {id(d): i for i, d in enumerate(distinct)}
    gram = [(d.B @ d.B.T, d.B @ U) for d in distinct]
    zb = {k: parts[1 + slot[id(v)]] for k, v in lifts.items()}
    grams = {k: gram[slot[id(v)]] for k, v in lifts.items()}
    return ReferenceStats(zz, parts[0], zb, p, U, lifts, grams)


def estimate_errors(stats: ReferenceStats, estimates: Mapping[str, est.Estimate]) -> dict[str, np.ndarray]:
    """Per-step relative error (runs, time) of each estimate's reconstruction (``U x``, or
    :func:`reconstruct` with its lift at ``p_hat`` where ``stats.lifts`` has one), the POD projection's ("lower bound")
    and, with lifts, the lifted projection's at the true p ("lifted bound", the apROM lift on
    ``U^T z``: the analogue of the lower bound for a lifted estimator)."""
    out = {}
    grams = stats.grams
    for name, e in estimates.items():
        x = np.asarray(e.x)
        if name in stats.lifts:
            lift = stats.lifts[name]
            f = lift.features(x, np.asarray(e.p))
            out[name] = metrics.relative_error_lifted(stats.zz, stats.zx, stats.zb[name], lift.reduced(x, None, f),
                                                      f, *grams[name])
        else:
            out[name] = metrics.relative_error_projected(stats.zz, stats.zx, x)
    out["lower bound"] = metrics.projection_error_projected(stats.zz, stats.zx)
    bound = next((k for k in ("apROM-KF (true p)", *ESTIMATORS) if k in stats.lifts and stats.lifts[k].degree > 0), None)
    if bound is not None and np.isfinite(stats.p).all():
        lift = stats.lifts[bound]
        f = lift.features(stats.zx, stats.p[:, None])
        out["lifted bound"] = metrics.relative_error_lifted(stats.zz, stats.zx, stats.zb[bound], stats.zx, f, *grams[bound])
    return out


def reconstruct(U: np.ndarray, x, p=None, lift=None) -> np.ndarray:
    """Full states ``(..., space)`` of reduced estimates ``x (..., r)``: ``U x``, or for a
    :class:`dualest.rom.Lift` (one of :func:`fit_lifts`, with the estimate's parameter ``p``)
    ``U lift.reduced(x, p) + lift.residual(x, p)`` - e.g. for the ``e.x``, ``e.p`` of an online step."""
    if lift is None:
        return np.asarray(x) @ np.asarray(U).T
    return lift.reduced(x, p) @ np.asarray(U).T + lift.residual(x, p)


def state_errors(refs, estimates: Mapping[str, est.Estimate], U: np.ndarray, lifts: Mapping[str, Any] | None = None
                 ) -> dict[str, np.ndarray]:
    """Per-step relative error (batch, time) for each estimator, plus the projection lower bound
    (:func:`estimate_errors` on :func:`reference_stats`)."""
    return estimate_errors(reference_stats(refs, U, lifts), estimates)


def steady_state_cov(A, Q, H, R) -> np.ndarray:
    """Posterior covariance of the Kalman filter on ``x' = A x + w, y = H x + v`` in steady state
    (discrete algebraic Riccati equation; iterated from ``Q`` where scipy's solver fails)."""
    A, Q, H, R = (np.asarray(a, dtype=float) for a in (A, Q, H, R))
    try:
        Pp = scipy.linalg.solve_discrete_are(A.T, H.T, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        Pp = Q.copy()
        for _ in range(5000):
            S = H @ Pp @ H.T + R
            P = Pp - Pp @ H.T @ np.linalg.solve(S, H @ Pp)
            Pn = A @ P @ A.T + Q
            if np.allclose(Pn, Pp, rtol=1e-10, atol=0.0):
                break
            Pp = Pn
    S = H @ Pp @ H.T + R
    P = Pp - Pp @ H.T @ np.linalg.solve(S, H @ Pp)
    return 0.5 * (P + P.T)


def refit_by_filter(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams,
                    noise_std: float, seed: int = 0, ridge_grid=RIDGE_GRID, powers=None) -> Models:
    """The joint fit's ridge, and optionally its parameter coordinate, chosen by leave-one-p-out
    *filter* error (``ridge="loo-filter"``, ``param_power="loo"``).

    For each candidate (coordinate power a, ridge) and each interior training p, the joint operators
    fitted without that trajectory give ``A(p)``; the known-p Kalman filter with the study's ``Q``,
    ``H``, ``R`` and prior runs on that trajectory's noisy sensor readings (seeded), and its
    second-half relative error in the POD coordinates is averaged.  The one-step criterion of
    :func:`dualest.rom.fit_joint_operators` can pick a ridge for which the filters diverge
    (measured on the cylinder with training windows shifted by 2.5 time units); this one scores
    what the filters do.  ``powers`` (e.g. :data:`dualest.rom.POWER_GRID`) are the candidate
    coordinates :func:`dualest.rom.param_coordinate`; ``None`` keeps the model's.  Returns the models
    with the polytopic operators refitted (and its weight function in the chosen coordinate).
    """
    poly = models.polytopic
    info = dict(poly.fit_info or {})
    if info.get("local_fit") != "joint":
        raise ConfigError("ridge='loo-filter' (and param_power='loo') need local_fit='joint'")
    order = np.argsort(train.params)
    Z, params = train.snapshots[order], np.asarray(train.params, dtype=float)[order]
    q = len(params)
    if q < 3:
        raise DataError("choosing the ridge by leave-one-out needs at least three training parameters")
    powers = [poly.power] if powers is None else [float(a) for a in powers]
    for a in powers:
        check_coordinate(a, params)
    U = models.robust.U
    xs = [z @ U for z in Z]
    rng = np.random.default_rng([seed, 7919])
    ys = [sensors.observe(z) + noise_std * rng.standard_normal((len(z), sensors.n_meas)) for z in Z]
    from . import fast

    ad = fp.adaptive
    degree = int(info["degree"])
    folds = list(range(1, q - 1))
    x_true = np.stack([xs[i] for i in folds])
    zz = np.stack([np.sum(Z[i] ** 2, axis=-1) for i in folds])
    ys_folds = np.stack([ys[i] for i in folds])
    kf = fast.oracle_kf()  # the study's compiled known-p Kalman filter, all folds in one batch
    scores = {}
    for a in powers:
        scores[a] = {}
        for lam in ridge_grid:
            A = np.stack([fit_joint_operators([xs[j] for j in range(q) if j != i], np.delete(params, i), degree,
                                              float(lam), at=[params[i]], power=a)[0][0] for i in folds])
            kp = est.KFParams(A, ad.Q, ad.H, ad.R, ad.m0, ad.P0, params[folds])
            with np.errstate(all="ignore"):
                e = np.sum((x_true - kf.filter_batch(kp, ys_folds).x) ** 2, axis=-1) / zz
                score = float(e[:, e.shape[1] // 2 :].mean())
            scores[a][float(lam)] = score if np.isfinite(score) else float("inf")  # the filter diverged
    best_a, best = min(((a, lam) for a in powers for lam in scores[a]), key=lambda k: scores[k[0]][k[1]])
    ops, new_info = fit_joint_operators(xs, params, degree, best, power=best_a)
    new_info = {"local_fit": "joint", **new_info, "ridge_criterion": "loo-filter", "loo_filter_error": scores[best_a],
                "loo_one_step_ridge": info.get("ridge")}
    if len(powers) > 1:
        new_info |= {"power_criterion": "loo-filter",
                     "loo_filter_error_by_power": {f"{a:g}": min(scores[a].values()) for a in powers}}
    refit = PolytopicROM(U=poly.U, operators=ops, params=poly.params, Q=_residual_cov(xs, list(ops)),
                         weights=dataclasses.replace(poly.weights, power=best_a), fit_info=new_info)
    return Models(models.robust, refit)


def fit_lifts(models: Models, train: TrajectorySet, fp: FilterParams, tuning: Tuning) -> dict:
    """The reconstruction lifts of ``tuning.reconstruction = "lifted"`` or "denoised" (empty for "pod"), per estimator.

    apROM-jKF, apROM-mKF and the known-p KF share one lift polynomial in p (degree
    ``tuning.lift_degree``, by default chosen from 1-3 by leave-one-p-out on the training
    trajectories); rROM-KF, which has no p, gets the best p-independent one
    (``degree = 0``); both with or without the quadratic features (``tuning.lift_quadratic``).
    Each is fitted (:func:`dualest.rom.fit_lift`, on one :class:`dualest.rom.LiftSystem`) with its
    filter's steady-state posterior covariance as the feature-error covariance: the robust model's
    for rROM-KF, the mean over the training p of the known-p filter's on ``A(p)`` for the others.
    """
    if tuning.reconstruction == "pod":
        return {}
    order = np.argsort(train.params)
    params = np.asarray(train.params, dtype=float)[order]
    max_degree = max(LIFT_DEGREES) if tuning.lift_degree == "loo" else tuning.lift_degree
    system = LiftSystem(train.snapshots[order], params, models.robust.U, max_degree, tuning.lift_quadratic is not False)
    rob = fp.robust
    S_rob = steady_state_cov(rob.A, rob.Q, rob.H, rob.R)
    kp = fp.oracle(params)
    S_ad = np.mean([steady_state_cov(kp.A[i], kp.Q[i], kp.H[i], kp.R[i]) for i in range(len(params))], axis=0)
    den = tuning.reconstruction == "denoised"
    lift_rob = fit_lift(system, None, None, 0, S_rob, quadratic=tuning.lift_quadratic, denoise=den)
    lift_ad = fit_lift(system, None, None, tuning.lift_degree, S_ad, quadratic=tuning.lift_quadratic, denoise=den)
    return {"rROM-KF": lift_rob, "apROM-jKF": lift_ad, "apROM-mKF": lift_ad, "apROM-KF (true p)": lift_ad}


def summarize(
    errors: Mapping[str, np.ndarray],
    estimates: Mapping[str, est.Estimate],
    p_true: np.ndarray,
    dt: float,
    p_tol: float,
    n_meas: int,
) -> list[dict]:
    """One row per (estimator, true parameter): means and stds over initial conditions.

    Filter health per row: mean NIS per degree of freedom (second half), the
    fraction of 100-step windows outside the 99.9% chi-square interval, the
    number of runs flagged as diverging, and the number of degraded steps (some
    sensor missing), see :func:`dualest.metrics.nis_health`.
    """
    rows = []
    p_true = np.asarray(p_true)
    for name, e in errors.items():
        for p in np.unique(p_true):
            sel = p_true == p
            row = {
                "estimator": name,
                "p": float(p),
                "n_runs": int(sel.sum()),
                "error_mean_all": float(metrics.time_average(e[sel], "all").mean()),
                "error_std_all": float(metrics.time_average(e[sel], "all").std()),
                "error_mean_second_half": float(metrics.time_average(e[sel], "second_half").mean()),
                "error_std_second_half": float(metrics.time_average(e[sel], "second_half").std()),
            }
            if name in estimates:
                e_ = estimates[name]
                health = metrics.nis_health(e_.nis[sel], e_.n_reported[sel])
                row["nis_per_dof"] = float(np.mean(health["nis_per_dof"]))
                row["inconsistent_windows"] = float(np.mean(health["inconsistent_windows"]))
                row["diverging_runs"] = int(np.sum(health["diverging"]))
                row["degraded_steps"] = int(np.sum(e_.n_reported[sel] < n_meas))
            if name in estimates and name.startswith("apROM-") and "true p" not in name:
                ph = estimates[name].p[sel]
                row["p_final_mean"] = float(ph[:, -1].mean())
                row["p_final_std"] = float(ph[:, -1].std())
                row["p_final_abs_error_max"] = float(np.abs(ph[:, -1] - p).max())
                ct = metrics.convergence_time(ph, np.full(sel.sum(), p), dt, p_tol)
                row["p_convergence_time_max"] = float(ct.max())
                row["p_convergence_time_mean"] = float(ct.mean())
            rows.append(row)
    return rows

