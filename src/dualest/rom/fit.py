"""Fitting the ROMs from training trajectories (``(trajectory, time, space)`` arrays).

Each trajectory has its own parameter; several may share one (other initial conditions).  The
polytopic model's nodes are the distinct parameter values, sorted
(:func:`dualest.rom.joint.training_nodes`); every trajectory contributes its own snapshot pairs
(never a pair across two trajectories), and leaving a parameter out leaves out every trajectory
at that value.  Fitting never mutates anything: ``fit_*`` return new frozen objects.
"""

from __future__ import annotations



import jax.numpy as jnp
import numpy as np

from ..choice import LeaveOneOut
from ..errors import ConfigError, DataError
from .dmd import _split_xy, dmd
from .joint import fit_joint_operators, training_nodes
from .models import LinearROM, PolytopicROM, _residual_cov
from .pod import ThinSVD, thin_svd
from .weights import BarycentricWeights, SoftmaxWeights, WeightFunction


def _check_training(trajectories: np.ndarray, params=None) -> np.ndarray:
    Z = np.asarray(trajectories, dtype=float) if not isinstance(trajectories, list) else trajectories
    if isinstance(Z, list):
        shapes = {np.shape(z) for z in Z}
        if len(shapes) != 1:
            raise DataError(f"training trajectories have unequal shapes: {sorted(shapes)}")
        Z = np.asarray(Z, dtype=float)
    if Z.ndim != 3:
        raise DataError(f"training data must be (trajectory, time, space), got shape {Z.shape}")
    if not np.isfinite(Z).all():
        raise DataError("training snapshots contain non-finite values")
    if params is not None:
        params = np.asarray(params, dtype=float)
        if params.ndim not in (1, 2) or params.shape[0] != Z.shape[0]:
            raise DataError(f"need one parameter (or parameter vector) per trajectory: {params.shape} vs "
                            f"{Z.shape[0]} trajectories")
        bad = np.flatnonzero(~np.isfinite(params.reshape(len(params), -1)).all(axis=1))
        if bad.size:
            raise DataError(f"the parameter of training trajectory {bad[0]} is {params[bad[0]]}: training "
                            "parameters must be finite")
    return Z


def fit_pod(trajectories, rank: int, svd_method: str = "auto") -> ThinSVD:
    """POD of the concatenated ``X`` matrix (all snapshots but each trajectory's last)."""
    Z = _check_training(trajectories)
    Xt, _ = _split_xy(list(Z))
    return thin_svd(Xt, rank, svd_method)


def fit_robust_rom(trajectories, rank: int, svd_method: str = "auto") -> LinearROM:
    """rROM: one DMD model for all trajectories, ``A_r = U^T Y V Sigma^-1``."""
    Z = _check_training(trajectories)
    Xt, Yt = _split_xy(list(Z))
    svd = thin_svd(Xt, rank, svd_method)
    A = (Yt @ svd.U).T @ svd.V / svd.s
    xs = [z @ svd.U for z in Z]
    return LinearROM(U=svd.U, A=A, Q=_residual_cov(xs, [A] * len(xs)), singular_values=svd.s)


LOCAL_FITS = ("dmd", "joint")


def fit_polytopic_rom(
    trajectories,
    params,
    rank: int,
    local_rank: int | None = None,
    weights: WeightFunction | None = None,
    svd_method: str = "auto",
    basis: np.ndarray | None = None,
    local_fit: str = "dmd",
    degree: int = 1,
    ridge: float | LeaveOneOut = LeaveOneOut(),
) -> PolytopicROM:
    """apROM: local operators per training parameter value, on the global POD basis.

    ``params`` holds one parameter per trajectory, in any order; several trajectories may share
    one.  The nodes are the distinct values, increasing (``PolytopicROM.params``), one operator each.
    ``local_fit="dmd"`` (the paper): each node's operator is the projection of the exact DMD of
    all that node's trajectories' snapshot pairs; ``local_rank`` is the truncation of each local
    SVD of ``X^(i)`` (default: ``rank``).  ``local_fit="joint"``: the operators
    of :func:`fit_joint_operators` (``degree``, ``ridge``) on all trajectories.
    ``basis`` reuses a POD basis already computed (e.g. the rROM's); otherwise the POD is of the
    trajectories sorted by parameter.  ``Q`` pools every trajectory's one-step residuals under its
    node's operator.
    """
    Z = _check_training(trajectories, params)
    nodes = training_nodes(params)
    if local_fit not in LOCAL_FITS:
        raise ConfigError(f"unknown local_fit {local_fit!r}; expected one of {list(LOCAL_FITS)}")
    Z = Z[nodes.order]
    params = np.asarray(params, dtype=float)[nodes.order]
    if isinstance(weights, BarycentricWeights) and not weights.simplices:
        weights = BarycentricWeights.on(nodes.values)  # the triangulation of these nodes
    U = fit_pod(Z, rank, svd_method).U if basis is None else np.asarray(basis)
    if U.shape != (Z.shape[2], rank):
        raise DataError(f"basis must be (space, rank) = {(Z.shape[2], rank)}, got {U.shape}")
    xs = [z @ U for z in Z]
    if local_fit == "dmd":
        local_rank = rank if local_rank is None else local_rank
        ops = np.stack([dmd(Z[g], local_rank, svd_method).project(U) for g in nodes.groups])
        info = {"local_fit": "dmd", "local_rank": int(local_rank)}
    else:
        ops, info = fit_joint_operators(xs, params, degree, ridge, power=getattr(weights, "power", 1.0))
        info = {"local_fit": "joint", **info}
    return PolytopicROM(
        U=U,
        operators=ops,
        params=nodes.values,
        Q=_residual_cov(xs, [ops[k] for k in nodes.index]),
        weights=weights if weights is not None else SoftmaxWeights(),
        fit_info=info,
    )


def leave_one_out_residual_cov(rom: PolytopicROM, trajectories, params=None) -> np.ndarray:
    """Covariance of one-step residuals of the polytopic model at parameters it was not fit on.

    ``params`` holds one parameter per trajectory (any order, repeats allowed; their distinct
    values must be the model's nodes); ``None``: one trajectory per node, in the order of
    ``rom.params``.  For each interior node ``p_i``, the model fitted without any trajectory at
    ``p_i`` predicts each of them one step ahead; the residuals are pooled.  For local DMD
    operators that model blends the *other* local operators (same weight function); for the joint
    fit it is the joint fit (same degree and ridge) on the other trajectories.  This measures the
    model error between training parameters (at twice the training spacing, so it is conservative).
    """
    params = rom.params if params is None else params
    Z = _check_training(trajectories, params)
    nodes = training_nodes(params)
    if not np.array_equal(nodes.values, rom.params):
        raise DataError(f"the trajectories' parameter values {nodes.values.tolist()} are not the model's nodes "
                        f"{np.asarray(rom.params).tolist()}")
    q = len(rom.params)
    if not len(nodes.interior):
        raise DataError("leave-one-out residuals need at least three training parameters (in at least one component)")
    joint = (rom.fit_info or {}).get("local_fit") == "joint"
    Z = Z[nodes.order]
    params = np.asarray(params, dtype=float)[nodes.order]
    all_xs = [z @ rom.U for z in Z]
    xs, As = [], []
    for i in nodes.interior:
        if joint:
            keep = np.flatnonzero(nodes.index != i)
            A, _ = fit_joint_operators(
                [all_xs[j] for j in keep], params[keep], rom.fit_info["degree"], float(rom.fit_info["ridge"]),
                at=[rom.params[i]], power=rom.power,
            )
            A = A[0]
        else:
            keep = np.array([j for j in range(q) if j != i])
            others = rom.params[keep]
            w = np.asarray(_without(rom.weights, others)(rom.params[i], jnp.asarray(others),
                                                          jnp.asarray(others.max(axis=0) - others.min(axis=0))))
            A = np.tensordot(w, rom.operators[keep], axes=1)
        for j in nodes.groups[i]:
            xs.append(all_xs[j])
            As.append(A)
    return _residual_cov(xs, As)


def _without(weights, nodes):
    """``weights`` for a node set with one node left out: a triangulation of the others (the tensor grid of
    multilinear weights has a hole then, so leave-one-out of a vector model with them needs the joint fit)."""
    if isinstance(weights, BarycentricWeights):
        return BarycentricWeights.on(nodes)
    if np.ndim(nodes) == 2 and not isinstance(weights, SoftmaxWeights):
        raise ConfigError("leave-one-out residuals of local DMD models of a vector parameter need softmax or "
                          "barycentric weights (a tensor grid without one node is no grid); use the joint fit")
    return weights


def fit_models(
    train,
    rank: int,
    *,
    weights: WeightFunction | None = None,
    local_fit: str = "dmd",
    local_rank: int | None = None,
    degree: int = 1,
    ridge: float | LeaveOneOut = LeaveOneOut(),
    method: str = "auto",
    return_info: bool = False,
):
    """Robust and polytopic ROMs on one POD basis from a :class:`dualest.data.TrajectorySet`.

    ``weights``: the polytopic model's weight function (default: the paper's softmax,
    ``SoftmaxWeights(eps=1e-2)``); its ``power`` is the parameter coordinate of the joint fit too.
    ``local_fit``: ``"dmd"`` (the paper: each node's own exact DMD, truncated at ``local_rank``,
    projected on the global basis) or ``"joint"`` (:func:`dualest.rom.joint.fit_joint_operators`
    of ``degree``, ``ridge``).  ``method``: ``"svd"`` (LAPACK on each snapshot matrix), ``"gram"``
    or ``"randomized"`` (:mod:`dualest.rom.tall`: one Gram matrix of all snapshots, for data tall
    in space); ``"auto"``: ``"gram"`` when there are more values per snapshot than snapshots,
    else each SVD by :func:`dualest.rom.pod.thin_svd`'s own ``"auto"``.
    ``return_info`` (tall methods) also returns their :class:`dualest.rom.tall.FitInfo`.
    """
    from .models import Models
    from .tall import fit_tall

    weights = SoftmaxWeights() if weights is None else weights
    if method not in ("auto", "svd", "gram", "randomized"):
        raise ConfigError(f"unknown ROM fit method {method!r}; expected 'auto', 'svd', 'gram' or 'randomized'")
    if local_fit not in LOCAL_FITS:
        raise ConfigError(f"unknown local_fit {local_fit!r}; expected one of {list(LOCAL_FITS)}")
    if not isinstance(rank, (int, np.integer)) or rank < 1:
        raise ConfigError(f"rank must be a positive integer, got {rank!r}")
    if getattr(train, "param_series", None) is not None:
        train.require_constant("fitting the ROMs")  # each trajectory is the node of its one parameter
    order = training_nodes(train.params).order  # the parameters are finite, with at least two distinct values
    tall = method in ("gram", "randomized") or (method == "auto" and train.n_space > train.n_time * train.n_traj)
    if tall:
        return fit_tall(train, rank, weights=weights, local_fit=local_fit, local_rank=local_rank, degree=degree,
                        ridge=ridge, method="gram" if method == "auto" else method, return_info=return_info)
    if return_info:
        raise ConfigError("return_info needs method 'gram' or 'randomized'")
    Z = train.snapshots[order]  # sorted by parameter (stably): the fit does not depend on the order of the nodes
    robust = fit_robust_rom(Z, rank, method)
    poly = fit_polytopic_rom(Z, train.params[order], rank, local_rank=local_rank, weights=weights, svd_method=method,
                             basis=robust.U, local_fit=local_fit, degree=degree, ridge=ridge)
    return Models(robust, poly)
