"""Validation and layout of an estimator's parameters for the kernels: :func:`prepare`, carries, measurements."""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from ...errors import ConfigError, DataError
from ...filters.unscented import MerweScaledSigmaPoints
from ...rom import BarycentricWeights, LinearInterpWeights, SoftmaxWeights, check_coordinate
from ...rom.weights import check_tensor_grid
from ..spec import CHANGE_LAMBDA, CHANGE_LIMIT, CHANGE_MAX_STD, CHANGE_SIGMA, MMKF_PROB_FLOOR
from .structs import (AdaptiveModel, Carry, ChangeArgs, JKFCarry, KFModel, MKFCarry, MKFFlags, MMKFArgs, MMKFCarry,
                      SigmaArgs)
from .weights import W_BARYCENTRIC, W_LINEAR, W_SOFTMAX, WeightArgs, barycentric_tinv

KINDS = ("kf", "jkf", "mkf", "mmkf")

# Expected number of dimensions of each parameter leaf without a batch axis.
_KF_NDIM = {"A": 2, "Q": 2, "H": 2, "R": 2, "m0": 1, "P0": 2, "p": 0}
_AD_NDIM = {"operators": 3, "centers": 1, "Q": 2, "H": 2, "R": 2, "m0": 1, "P0": 2, "p0": 0, "p_var0": 0, "q_p": 0, "p_changes": 0}
# The parameter's leaves of a vector parameter have one axis more (its components).
_KF_NDIM_VEC = _KF_NDIM | {"p": 1}
_AD_NDIM_VEC = _AD_NDIM | {"centers": 2, "p0": 1, "p_var0": 1, "q_p": 1}
_PARAM_LEAVES = ("centers", "p0", "p_var0", "q_p")

_CHANGE = ChangeArgs(CHANGE_LAMBDA, CHANGE_LIMIT, CHANGE_MAX_STD**2, CHANGE_SIGMA)


class Prepared(NamedTuple):
    """An estimator's parameters, validated and laid out for the kernels (from :func:`prepare`).

    ``model`` holds every parameter leaf with a leading batch axis of 1 (shared by all
    trajectories) or ``batch``; ``one`` is the model of a single trajectory (``batch`` 1 only,
    else None), which :func:`dualest.estimators.numba.step` uses as it is; ``flags``: the mKF's
    :class:`MKFFlags` or the MMKF's :class:`MMKFArgs`; ``prior`` is the initial
    carry with a leading axis of ``batch``; ``p`` (KFs only, ``(batch,)``, ``(batch, d)`` for a vector
    parameter) the parameter the model stands for, reported as the estimate's p; ``d`` the number of
    components of the parameter (1 for a scalar one, which the kernels take as a vector of one) and
    ``vector`` whether it is a vector (then the estimates' ``p`` and ``p_var`` have an axis of d).  Plain
    arrays and NamedTuples: a Prepared pickles, and is never modified by the functions that take it.
    """

    kind: str
    r: int
    m: int
    batch: int
    model: KFModel | AdaptiveModel
    one: KFModel | AdaptiveModel | None
    weights: WeightArgs | None
    sigma: SigmaArgs | None
    flags: MKFFlags | MMKFArgs | None
    prior: Carry | JKFCarry | MKFCarry | MMKFCarry
    p: np.ndarray | None
    d: int = 1
    vector: bool = False


def _per_node(params, name: str, shape: tuple) -> np.ndarray:
    """``params.<name>`` (``change_scale``, ``p_var_scale``) as the kernels take it: ``(q, d)``, C-contiguous and
    writeable (a scalar: the same at every node; shared by all trajectories).  Writeable always: numba types a
    read-only array apart, so a read-only one (what ``broadcast_to`` gives) would compile every kernel a second
    time."""
    a = np.asarray(getattr(params, name, 1.0), dtype=float)
    q, d = shape
    try:
        a = np.broadcast_to(a.reshape(q, d) if a.size == q * d else a, (q, d))
    except ValueError:
        raise DataError(f"params.{name} must be one value, one per node ({q},) or per node and component "
                        f"({q}, {d}); got shape {a.shape}") from None
    if not (np.isfinite(a).all() and (a > 0).all()):
        raise DataError(f"params.{name} must be positive and finite")
    return np.array(a, dtype=float, order="C")


def weight_spec(weights) -> WeightArgs:
    """The kernel arguments of a supported weight function; ConfigError for any other."""
    if isinstance(weights, SoftmaxWeights):
        return WeightArgs(W_SOFTMAX, float(weights.eps), float(weights.power))
    if isinstance(weights, LinearInterpWeights):
        return WeightArgs(W_LINEAR, 0.0, float(weights.power))
    if isinstance(weights, BarycentricWeights):
        return WeightArgs(W_BARYCENTRIC, 0.0, 1.0)
    raise ConfigError(
        f"the compiled estimators support SoftmaxWeights, LinearInterpWeights and BarycentricWeights, not "
        f"{type(weights).__name__}; "
        "use the JAX engine (engine='jax', dualest.estimators) for other weight functions"
    )


def _triangulation(weights, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model's ``simplices (s, d + 1)`` (int64) and ``tinv (batch, s, d, d)`` of :class:`BarycentricWeights`
    on ``centers (batch, q, d)``; empty ones (``(0, d + 1)``, ``(1, 0, d, d)``) for any other weight function."""
    q, d = centers.shape[1:]
    if not isinstance(weights, BarycentricWeights):
        return np.zeros((0, d + 1), np.int64), np.zeros((1, 0, d, d))
    if not weights.simplices:
        raise ConfigError("BarycentricWeights need their triangulation: BarycentricWeights.on(nodes)")
    if d < 2:
        raise DataError("barycentric weights are for vector parameters (nodes (q, d), d >= 2); for one parameter "
                        "use LinearInterpWeights")
    simplices = np.array(weights.simplices, dtype=np.int64)
    if simplices.ndim != 2 or simplices.shape[1] != d + 1 or simplices.min() < 0 or simplices.max() >= q:
        raise DataError(f"BarycentricWeights' simplices must be tuples of {d + 1} node indices in [0, {q}) for "
                        f"{q} nodes of {d} components: BarycentricWeights.on(nodes)")
    try:
        tinv = np.stack([barycentric_tinv(row, simplices) for row in centers])
    except np.linalg.LinAlgError:
        raise DataError("BarycentricWeights: a simplex of the triangulation is flat on these nodes") from None
    return np.ascontiguousarray(simplices), np.ascontiguousarray(tinv)


def is_vector(params) -> bool:
    """Whether ``params`` (:class:`~dualest.estimators.KFParams` or ``AdaptiveParams``, batched or not) hold a
    vector parameter: ``centers`` with an axis of components beyond the operators' batch (``(q, d)``), or a
    KF's ``p`` with one axis less than ``A`` (``(d,)`` for ``A (r, r)``)."""
    if hasattr(params, "centers"):
        return np.ndim(params.centers) - (np.ndim(params.operators) - 3) == 2
    return np.ndim(params.A) - np.ndim(params.p) == 1


def sigma_spec(scheme, n: int) -> SigmaArgs:
    """The constants of a :class:`MerweScaledSigmaPoints` scheme for dimension ``n``; ConfigError for another scheme."""
    if type(scheme) is not MerweScaledSigmaPoints:
        raise ConfigError(
            f"the compiled estimators support MerweScaledSigmaPoints, not {type(scheme).__name__}; "
            "use dualest.estimators for other sigma-point schemes"
        )
    return _sigma_spec_cached(scheme, n)


@lru_cache(maxsize=64)
def _sigma_spec_cached(scheme, n: int) -> SigmaArgs:
    # The same float64 arithmetic as MerweScaledSigmaPoints.weights, in NumPy (no JAX dispatch per call).
    lam = scheme._lambda(n)
    c = 0.5 / (n + lam)
    w0 = lam / (n + lam)
    Wm = np.full(2 * n + 1, c)
    Wc = np.full(2 * n + 1, c)
    Wm[0] = w0
    Wc[0] = w0 + 1.0 - scheme.alpha**2 + scheme.beta
    return SigmaArgs(float(n + lam), Wm, Wc, float(scheme.jitter))


def check_options(kind: str, param_noise: str = "innovation", sensitivity: str = "none") -> None:
    """ConfigError for an unknown estimator kind or mKF option."""
    if kind not in KINDS:
        raise ConfigError(f"unknown estimator kind {kind!r} (expected one of {KINDS})")
    if kind == "mkf":
        if param_noise not in ("innovation", "sensor"):
            raise ConfigError(f"param_noise must be 'innovation' or 'sensor', got {param_noise!r}")
        if sensitivity not in ("none", "recurrent"):
            raise ConfigError(f"sensitivity must be 'none' or 'recurrent', got {sensitivity!r}")


def _batched_leaves(params, ndims: dict, B: int | None, min_centers: int = 2) -> dict:
    """Each leaf as a writable C-contiguous float64 array with a leading batch axis of size 1 or ``B``."""
    out = {}
    for name, nd in ndims.items():
        try:
            a = np.array(getattr(params, name), dtype=float, order="C")  # copy: one compiled signature
        except AttributeError:
            raise DataError(f"params has no field {name!r} (expected {sorted(ndims)})") from None
        if a.ndim == nd:
            a = a[None]
        elif a.ndim == nd + 1:
            if B is not None and a.shape[0] not in (1, B):
                raise DataError(f"params.{name} has a batch axis of {a.shape[0]}, but there are {B} sequences")
        else:
            raise DataError(f"params.{name} must have {nd} (or {nd + 1}, batched) dimensions, got shape {a.shape}")
        if not np.isfinite(a).all() and name != "p":
            raise DataError(f"params.{name} contains non-finite values")
        out[name] = a
    sizes = {a.shape[0] for a in out.values()} - {1}
    if len(sizes) > 1:
        raise DataError(f"the params' batch axes differ: {sorted(sizes)} (each must be 1 or the number of sequences)")
    r = out["m0"].shape[1]
    m = out["H"].shape[1]
    for name, shape in {"Q": (r, r), "H": (m, r), "R": (m, m), "P0": (r, r)}.items():
        if out[name].shape[1:] != shape:
            raise DataError(f"params.{name} must be {shape} for r = {r}, m = {m}; got {out[name].shape[1:]}")
    if "A" in out and out["A"].shape[1:] != (r, r):
        raise DataError(f"params.A must be {(r, r)}, got {out['A'].shape[1:]}")
    if "operators" in out:
        if out["operators"].shape[2:] != (r, r) or out["operators"].shape[1] != out["centers"].shape[1]:
            raise DataError(
                f"params.operators must be (q, {r}, {r}) with q = len(centers) = {out['centers'].shape[1]}, "
                f"got {out['operators'].shape[1:]}"
            )
        c = out["centers"]
        if c.ndim == 3:  # a vector parameter: one entry per component in p0, p_var0, q_p
            d = c.shape[2]
            for name in ("p0", "p_var0", "q_p"):
                if out[name].shape[1:] != (d,):
                    raise DataError(f"params.{name} must have one entry per component, ({d},); got "
                                    f"{out[name].shape[1:]}")
        if c.ndim == 3 and c.shape[2] > 1:  # distinct nodes
            if c.shape[1] < min_centers or any(len(np.unique(row, axis=0)) < len(row) for row in c):
                raise DataError(f"params.centers must hold at least {'two' if min_centers == 2 else 'one'} "
                                f"distinct nodes (rows of {d} components)")
        else:  # one component: increasing
            c = c.reshape(c.shape[:2])
            if c.shape[1] < min_centers or np.any(np.diff(c, axis=1) <= 0):
                raise DataError(f"params.centers must hold at least {'two' if min_centers == 2 else 'one'} "
                                "strictly increasing training parameters")
    return out


def _transposed(a: np.ndarray) -> np.ndarray:
    """Each trailing ``(r, r)`` matrix transposed, C-contiguous."""
    return np.ascontiguousarray(np.swapaxes(a, -1, -2))


def batch_rows(a: np.ndarray, B: int) -> np.ndarray:
    """``a`` with its leading axis of 1 or ``B`` repeated to ``B`` rows: a new C-contiguous float64 array."""
    return np.array(np.broadcast_to(a, (B,) + a.shape[1:]), dtype=float, order="C")


def prepare(kind: str, params, *, weights=None, scheme=None, param_noise: str = "innovation",
            sensitivity: str = "none", batch: int | None = None) -> Prepared:
    """Validate ``params`` for an estimator of ``kind`` ("kf", "jkf", "mkf" or "mmkf") and lay it out for the kernels.

    ``params``: a :class:`dualest.estimators.KFParams` ("kf") or
    :class:`~dualest.estimators.AdaptiveParams`, each leaf shared or with a leading batch
    axis (of ``batch`` when given); a scalar parameter (``centers (q,)``) or a vector one of d components
    (``centers (q, d)`` distinct nodes, a full tensor grid for multilinear weights; ``p0``, ``p_var0``, ``q_p``
    ``(d,)``; a KF's ``p (d,)``).  ``weights`` (jKF, mKF; the MMKF takes none): a
    :class:`dualest.rom.SoftmaxWeights`, :class:`~dualest.rom.LinearInterpWeights` or (a vector parameter)
    :class:`~dualest.rom.BarycentricWeights` (its simplices);
    ``scheme``: a :class:`~dualest.filters.unscented.MerweScaledSigmaPoints` (default one if
    None); ``param_noise`` / ``sensitivity``: the mKF's options, as in
    :func:`dualest.estimators.dual_ukf`.  Raises :class:`~dualest.errors.DataError` for
    malformed parameters and :class:`~dualest.errors.ConfigError` for unsupported options.
    """
    check_options(kind, param_noise, sensitivity)
    vector = is_vector(params)
    if kind == "kf":
        lv = _batched_leaves(params, _KF_NDIM_VEC if vector else _KF_NDIM, batch)
        Bp = max(a.shape[0] for a in lv.values())
        model = KFModel(lv["A"], _transposed(lv["A"]), lv["Q"], lv["H"], lv["R"])
        one = KFModel(*(a[0] for a in model)) if Bp == 1 else None
        prior = Carry(batch_rows(lv["m0"], Bp), batch_rows(lv["P0"], Bp))
        d = lv["p"].shape[1] if vector else 1
        return Prepared("kf", lv["m0"].shape[1], lv["H"].shape[1], Bp, model, one, None, None, None, prior,
                        batch_rows(lv["p"], Bp), d, vector)
    if kind == "mmkf" and (weights is not None or scheme is not None):
        raise ConfigError("the mmkf estimator runs on the node operators only: it takes no weights or sigma points")
    if kind != "mmkf" and weights is None:
        raise ConfigError(f"the {kind} estimator needs a weight function (weights=...)")
    wa = weight_spec(weights) if kind != "mmkf" else None
    scheme = MerweScaledSigmaPoints() if scheme is None else scheme
    lv = _batched_leaves(params, _AD_NDIM_VEC if vector else _AD_NDIM, batch,
                         min_centers=1 if kind == "mmkf" else 2)  # a bank of one is a KF
    if not vector:  # the kernels' layout: a parameter of one component
        for name in _PARAM_LEAVES:
            lv[name] = lv[name].reshape(lv[name].shape + (1,))
    d = lv["centers"].shape[2]
    if wa is not None:
        check_coordinate(wa.power, lv["centers"])
        if wa.kind == W_LINEAR and d > 1:
            for row in lv["centers"]:
                check_tensor_grid(row)
    r, m = lv["m0"].shape[1], lv["H"].shape[1]
    Bp = max(a.shape[0] for a in lv.values())
    lo, hi = lv["centers"].min(axis=1), lv["centers"].max(axis=1)
    scale = _per_node(params, "change_scale", lv["centers"].shape[1:])
    log_cal = np.log(_per_node(params, "p_var_scale", lv["centers"].shape[1:]))
    simplices, tinv = _triangulation(weights if kind != "mmkf" else None, lv["centers"])
    model = AdaptiveModel(lv["operators"], _transposed(lv["operators"]), lv["centers"], lo, hi, lv["Q"], lv["q_p"],
                          lv["H"], lv["R"], lv["p_var0"], lv["p_changes"], scale, log_cal, simplices, tinv,
                          _CHANGE)
    one = None
    if Bp == 1:  # as adaptive_model_at selects it: the arrays' rows, p_changes a float
        one = AdaptiveModel(*(a[0] for a in model[:-5]), scale, log_cal, simplices, tinv[0], _CHANGE)._replace(
            p_changes=float(model.p_changes[0]))
    if kind == "mmkf":
        q = lv["centers"].shape[1]
        prior = MMKFCarry(np.array(np.broadcast_to(batch_rows(lv["m0"], Bp)[:, None], (Bp, q, r)), order="C"),
                          np.array(np.broadcast_to(batch_rows(lv["P0"], Bp)[:, None], (Bp, q, r, r)), order="C"),
                          np.full((Bp, q), -np.log(q)))
        return Prepared("mmkf", r, m, Bp, model, one, None, None, MMKFArgs(float(np.log(MMKF_PROB_FLOOR / q))), prior,
                        None, d, vector)
    diag = np.arange(d)
    if kind == "jkf":
        M0 = np.zeros((Bp, d + r))
        C0 = np.zeros((Bp, d + r, d + r))
        M0[:, :d] = lv["p0"]
        M0[:, d:] = lv["m0"]
        C0[:, diag, diag] = lv["p_var0"]
        C0[:, d:, d:] = lv["P0"]
        return Prepared("jkf", r, m, Bp, model, one, wa, sigma_spec(scheme, r + d), None,
                        JKFCarry(M0, C0, np.zeros((Bp, d))), None, d, vector)
    param = np.zeros((Bp, 2 * d + d * d))  # [p (d), cov p (d x d), drift (d)]
    param[:, :d] = lv["p0"]
    param[:, d + diag * (d + 1)] = lv["p_var0"]
    prior = MKFCarry(batch_rows(lv["m0"], Bp), batch_rows(lv["P0"], Bp), param, np.zeros((Bp, r * d)))
    flags = MKFFlags(param_noise == "innovation", sensitivity == "recurrent", vector)
    return Prepared("mkf", r, m, Bp, model, one, wa, sigma_spec(scheme, d), flags, prior, None, d, vector)


def init_carry(prep: Prepared) -> Carry | JKFCarry | MKFCarry | MMKFCarry:
    """The prior (``k = -1``) as new arrays with a leading axis of ``prep.batch``, as the JAX ``init``
    (:func:`dualest.estimators.kf_init`, ``jkf_init``: ``[p; x]``, ``mkf_init``, ``mmkf_init``; drifts zero)."""
    return prep.prior.__class__(*(a.copy() for a in prep.prior))


def state_dim(prep: Prepared) -> int:
    """Dimension of the carry's mean: ``d + r`` for the jKF (``[p; x]``), ``r`` otherwise."""
    return prep.r + prep.d if prep.kind == "jkf" else prep.r


def _as_mmkf_carry(prep: Prepared, carry, B: int) -> MMKFCarry:
    q, r = prep.model.ops.shape[1], prep.r
    if len(carry) != 3:
        raise DataError(f"an MMKF carry is (means, covs, logp), got {len(carry)} arrays")
    arrs = []
    for name, a, shape in (("means", carry[0], (q, r)), ("covs", carry[1], (q, r, r)), ("logp", carry[2], (q,))):
        a = np.ascontiguousarray(a, dtype=float)
        if a.ndim == len(shape):
            a = a[None]
        if a.shape[1:] != shape or a.shape[0] not in (1, B):
            raise DataError(f"the MMKF carry's {name} must be (1 or {B}, {', '.join(map(str, shape))}) for q = {q} "
                            f"models and r = {r}, got shape {np.shape(carry[len(arrs)])}")
        arrs.append(a)
    return MMKFCarry(*arrs)


def as_carry(prep: Prepared, carry, B: int) -> Carry | JKFCarry | MKFCarry | MMKFCarry:
    """A user-given carry for ``prep``, checked: a :class:`Carry` / :class:`JKFCarry` / :class:`MKFCarry` /
    :class:`MMKFCarry` (or a plain tuple of its arrays) with leading axes of 1 or ``B``; the mKF's may omit the
    sensitivity (then zero), the jKF's and the mKF's the drift (then zero, as in the prior: a carry without
    it continues a run exactly only when p is constant, ``p_changes`` 0).

    ``(mean, cov)`` must be ``(1 or B, n)``, ``(1 or B, n, n)`` with ``n = r + 1`` for the
    jKF (state ``[p; x]``, ``n = d + r``) and ``n = r`` otherwise; the jKF's drift ``(1 or B, d)`` (or, for a
    scalar parameter, ``(1 or B,)``), the mKF's param ``[p (d), cov p (d x d), drift (d)]`` (or without the
    drift) ``(1 or B, 2d + d^2)`` (d = 1: ``[p, var p, drift]``), its sensitivity ``(1 or B, r d)`` (or
    ``(1 or B, r, d)``).  The arrays are returned as they are
    when they already are C-contiguous float64 (the kernels only read them).
    """
    if prep.kind == "mmkf":
        return _as_mmkf_carry(prep, carry, B)
    n = state_dim(prep)
    if prep.kind == "kf" and len(carry) != 2:
        raise DataError(f"a kf carry is (mean, cov), got {len(carry)} arrays")
    if prep.kind == "jkf" and len(carry) not in (2, 3):
        raise DataError(f"a jkf carry is (mean, cov) or (mean, cov, drift), got {len(carry)} arrays")
    if prep.kind == "mkf" and len(carry) not in (3, 4):
        raise DataError(f"an mKF carry is (mean, cov, [p, var p, drift], sensitivity), got {len(carry)} arrays")
    mean = np.ascontiguousarray(carry[0], dtype=float)
    cov = np.ascontiguousarray(carry[1], dtype=float)
    if mean.ndim == 1:
        mean = mean[None]
    if cov.ndim == 2:
        cov = cov[None]
    if mean.ndim != 2 or mean.shape[1] != n or cov.shape[1:] != (n, n) or cov.ndim != 3:
        raise DataError(f"the carry's mean and cov must be (batch, {n}) and (batch, {n}, {n}), "
                        f"got shapes {np.shape(carry[0])} and {np.shape(carry[1])}")
    for name, a in (("mean", mean), ("cov", cov)):
        if a.shape[0] not in (1, B):
            raise DataError(f"the carry's {name} has a batch axis of {a.shape[0]}, but there are {B} sequences")
    if prep.kind == "kf":
        return Carry(mean, cov)
    if prep.kind == "jkf":
        d = prep.d
        if len(carry) == 2:
            return JKFCarry(mean, cov, np.zeros((1, d)))
        drift = np.ascontiguousarray(carry[2], dtype=float)
        if drift.ndim < 2 and drift.size % d == 0:
            drift = drift.reshape(-1, d)
        if drift.ndim != 2 or drift.shape[1] != d or drift.shape[0] not in (1, B):
            raise DataError(f"the jKF carry's drift must be (1 or {B}, {d}), got shape {np.shape(carry[2])}")
        return JKFCarry(mean, cov, drift)
    d, r = prep.d, prep.r
    width = 2 * d + d * d
    param = np.ascontiguousarray(carry[2], dtype=float)
    if param.ndim == 1:
        param = param[None]
    if param.ndim != 2 or param.shape[1] not in (width - d, width) or param.shape[0] not in (1, B):
        what = "[p, var p, drift]" if d == 1 else f"[p ({d}), cov p ({d} x {d}), drift ({d})]"
        raise DataError(f"the mKF carry's {what} must be (1 or {B}, {width}), got shape {np.shape(carry[2])}")
    if param.shape[1] == width - d:
        param = np.concatenate([param, np.zeros((param.shape[0], d))], axis=1)
    if len(carry) == 4 and not prep.flags.recurrent and np.asarray(carry[3]).any():
        raise DataError("a nonzero sensitivity in the carry needs the mKF's sensitivity 'recurrent'")
    if len(carry) == 3:
        return MKFCarry(mean, cov, param, np.zeros((1, r * d)))
    sens = np.ascontiguousarray(carry[3], dtype=float)
    if sens.ndim == 1:
        sens = sens[None]
    if sens.ndim == 3 and sens.shape[1:] == (r, d):
        sens = np.ascontiguousarray(sens.reshape(sens.shape[0], r * d))
    if sens.ndim != 2 or sens.shape[1] != r * d:
        raise DataError(f"the mKF sensitivity must be (batch, {r * d}) (or (batch, {r}, {d})), got shape "
                        f"{np.shape(carry[3])}")
    if sens.shape[0] not in (1, B):
        raise DataError(f"the mKF sensitivity has a batch axis of {sens.shape[0]}, but there are {B} sequences")
    return MKFCarry(mean, cov, param, sens)


def check_ys(ys, m: int) -> np.ndarray:
    """Measurements ``(batch, time, m)`` as a C-contiguous float64 array; DataError if malformed or infinite."""
    try:
        ys = np.array(ys, dtype=float, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError(f"measurements must be numeric arrays ({exc})") from None
    if ys.ndim != 3 or ys.shape[2] != m or ys.shape[1] < 1:
        raise DataError(f"measurements must have shape (batch, time, {m}) for {m} sensors, got {ys.shape}")
    if np.isinf(ys).any():
        k = tuple(int(i) for i in np.argwhere(np.isinf(ys))[0])
        raise DataError(f"infinite measurement at index {k} (use NaN to mark a missing sensor value)")
    return ys
