"""Beyond the paper: node operators from one least-squares fit over all training trajectories.

``A(p) = sum_{m <= d} c(p)^m B_m`` in the global POD coordinates, ``c`` the parameter's
coordinate (:func:`dualest.rom.coordinate.param_coordinate`) scaled to [-1, 1], ridge on
``B_{m >= 1}``.  With ``d = 1`` and piecewise-linear weights in the same coordinate the
polytopic model equals ``A(p)`` exactly between the nodes.

Several trajectories may share a parameter value (other initial conditions): the model's nodes
are the distinct parameter values (:func:`training_nodes`), every trajectory contributes its own
snapshot pairs, and leave-one-out leaves out every trajectory of a node.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple, Sequence

import numpy as np
import scipy.linalg

from ..errors import ConfigError, DataError
from ..choice import LeaveOneOut, issue, search_geometric
from .coordinate import _check_power, check_coordinate, param_coordinate

RIDGE_GRID = tuple(float(10.0**e) for e in np.arange(-10.0, -0.9, 0.5))


def is_explicit_ridge_grid(choice: LeaveOneOut) -> bool:
    """Whether a ridge :class:`~dualest.choice.LeaveOneOut` names a grid of its own (not :data:`RIDGE_GRID`)."""
    return bool(choice.grid) and tuple(float(v) for v in choice.grid) != RIDGE_GRID


class TrainingNodes(NamedTuple):
    """The nodes of a polytopic model and the trajectories at each.

    ``order`` sorts the trajectories by parameter (stable: trajectories of one node keep their
    order; a vector parameter lexicographically, first component first); ``index`` and ``groups``
    refer to the trajectories in that sorted order.
    """

    values: np.ndarray  # (q,) the distinct training parameters, increasing; (q, d) for a vector parameter
    order: np.ndarray  # (trajectories,) a stable sort of the trajectories by parameter
    index: np.ndarray  # (trajectories,) the node of each sorted trajectory
    groups: list  # q index arrays: the sorted trajectories at each node

    @property
    def interior(self) -> np.ndarray:
        """The nodes strictly inside the training range in every component with at least three values (those
        leave-one-out holds out; none if no component has three).  A component of a tensor grid with only two
        values is spanned by its two ends whichever node is held out, so it leaves every node in."""
        v = self.values if self.values.ndim == 2 else self.values[:, None]
        many = np.array([len(np.unique(v[:, j])) >= 3 for j in range(v.shape[1])])
        if not many.any():
            return np.zeros(0, dtype=int)
        v = v[:, many]
        inside = (v > v.min(axis=0)) & (v < v.max(axis=0))
        return np.flatnonzero(inside.all(axis=1))


def training_nodes(params, min_nodes: int = 2) -> TrainingNodes:
    """The distinct training parameter values (the polytopic model's nodes) and which trajectories
    lie at each; ``params`` has one finite value per trajectory, ``(trajectories,)``, or one finite
    vector, ``(trajectories, d)``, in any order, repeats allowed."""
    params = np.asarray(params, dtype=float)
    if params.ndim not in (1, 2):
        raise DataError(f"training parameters must be one value (1-D) or one vector (2-D: trajectory, component) per "
                        f"trajectory, got shape {params.shape}")
    bad = np.flatnonzero(~np.isfinite(params.reshape(len(params), -1)).all(axis=1))
    if bad.size:
        raise DataError(f"the parameter of training trajectory {bad[0]} is {params[bad[0]]}: training parameters "
                        "must be finite")
    if params.ndim == 1:
        order = np.argsort(params, kind="stable")
        values, index = np.unique(params[order], return_inverse=True)
    else:
        order = np.lexsort(params.T[::-1])  # stable; first component first
        values, index = np.unique(params[order], axis=0, return_inverse=True)
    if len(values) < min_nodes:
        raise DataError(f"need at least {min_nodes} distinct training parameter values, got {len(values)} "
                        f"({values.tolist()}) over {len(params)} trajectories")
    index = index.reshape(-1)
    return TrainingNodes(values, order, index, [np.flatnonzero(index == k) for k in range(len(values))])


def monomials(c: np.ndarray, degrees) -> np.ndarray:
    """The tensor-product monomials ``prod_j c_j^{a_j}``, each ``a_j <= degrees[j]`` (or ``<= degrees`` for every
    component), of the scaled coordinates ``c (..., d)``: ``(..., prod_j (degrees[j] + 1))``, the exponents in
    lexicographic order, first component slowest and constant first (degree 1 in two components:
    ``1, c_2, c_1, c_1 c_2``, bilinear; one component: ``c^m``, ``m = 0..degree``).  Each power is ``c_j ** m`` of
    an integer ``m`` and the products run from the first component on, so the values do not depend on the
    other components' degrees."""
    c = np.asarray(c, dtype=float)
    degrees = np.broadcast_to(np.asarray(degrees, dtype=int), c.shape[-1:])
    f = np.ones(c.shape[:-1] + (1,))
    for j, dj in enumerate(degrees):
        powers = np.stack([c[..., j] ** m for m in range(int(dj) + 1)], axis=-1)
        f = (f[..., :, None] * powers[..., None, :]).reshape(c.shape[:-1] + (-1,))
    return f


def _features(c: np.ndarray, degree: int) -> np.ndarray:
    """The joint fit's polynomial features of the scaled coordinate ``c`` (scalar, or ``(d,)``): the
    :func:`monomials` of ``degree`` in every component."""
    return monomials(np.atleast_1d(np.asarray(c, dtype=float)), degree)


def fit_joint_operators(
    xs: Sequence[np.ndarray],
    params,
    degree: int = 1,
    ridge: float | LeaveOneOut = LeaveOneOut(),
    at=None,
    power: float = 1.0,
) -> tuple[np.ndarray, dict]:
    r"""Operators :math:`A(p^{(i)})` of one least-squares model polynomial in ``p``.

    Minimises over :math:`B_0..B_d` (each ``(r, r)``)

    .. math::

        \sum_i \sum_k \| x^{(i)}_{k+1} - A(p^{(i)}) x^{(i)}_k \|^2
        + \lambda s \sum_{m \ge 1} \|B_m\|_F^2, \qquad
        A(p) = \sum_{m=0}^{d} c(p)^m B_m, \quad c(p) = \frac{2 g(p) - p_1 - p_q}{p_q - p_1},

    with ``xs[i]`` the ``(time, r)`` reduced trajectory at ``params[i]`` (several trajectories may
    share a parameter value; the sum runs over every trajectory's own snapshot pairs),
    :math:`p_1, p_q` the smallest and largest training parameter,
    :math:`s = \mathrm{tr}(\sum_i X_i^T X_i) / r` (over the trajectories fitted)
    making :math:`\lambda` scale-free, and :math:`g` the parameter coordinate
    :func:`param_coordinate` of ``power`` (1: ``g(p) = p``, the default).
    ``ridge=LeaveOneOut()`` picks :math:`\lambda` from its grid (default :data:`RIDGE_GRID`) by the mean,
    over the interior nodes (distinct training parameters), of the relative one-step error on that
    node's trajectories (pooled: squared residuals over squared states) of the model fitted without
    any of them (the error a test parameter between the nodes would see).
    When the best ridge is the smallest or largest of the grid, the grid is extended beyond that edge by
    its own geometric step until the best is interior (:func:`dualest.choice.search_geometric`, at most
    :data:`dualest.choice.MAX_EXTENSIONS` values); a best still at the edge is a
    :class:`~dualest.errors.SelectionWarning`.  What is worth knowing about the choice is in
    ``info["selection_notes"]`` (a list of sentences, empty when the best is interior and clear).
    ``d = 0`` is the robust ROM's least-squares operator on every node.

    A vector parameter (``params (trajectories, k)``): each component has its own coordinate, scaled to
    [-1, 1] on its own range, and the model is the tensor product polynomial of :func:`_features` (degree 1:
    bilinear, which equals multilinear weights on a tensor grid between the nodes); the interior nodes that
    leave-one-out holds out are those inside the range in every component (:attr:`TrainingNodes.interior`).

    Returns ``(operators (q, r, r), info)``, one operator per node (the distinct values of
    ``params``, increasing); ``info`` holds the degree, the ridge used and the leave-one-out error
    per ridge tried.  ``at`` (optional) evaluates the fitted model at these parameters instead.
    """
    nodes = training_nodes(params)
    if len(xs) != len(nodes.order):
        raise DataError(f"need one parameter per trajectory: {len(nodes.order)} parameters vs {len(xs)} trajectories")
    xs = [np.asarray(xs[j], dtype=float) for j in nodes.order]
    q = len(nodes.values)
    vector = nodes.values.ndim == 2
    # the distinct values along each component bound the degree (one component for a scalar)
    per_axis = [len(np.unique(col)) for col in (nodes.values.T if vector else nodes.values[None])]
    if not isinstance(degree, (int, np.integer)) or not 0 <= degree < min(per_axis):
        raise ConfigError(f"joint fit degree must be an integer in [0, {min(per_axis) - 1}] for "
                          f"{' x '.join(map(str, per_axis))} distinct training parameters, got {degree}")
    power = _check_power(power)
    check_coordinate(power, nodes.values)
    lo, hi = nodes.values.min(axis=0), nodes.values.max(axis=0)

    def coord(p):
        return (2.0 * param_coordinate(np.asarray(p, dtype=float), lo, hi, power) - lo - hi) / (hi - lo)

    c_nodes = coord(nodes.values)
    r = xs[0].shape[1]
    nb = len(_features(c_nodes[0], degree))
    # Per-trajectory normal equations with the polynomial features [x, c x, c^2 x, ...].
    Gs, Cs, traces = [], [], []
    for ci, x in zip(c_nodes[nodes.index], xs):
        X, Y = x[:-1], x[1:]
        XX, XY = X.T @ X, X.T @ Y
        if vector:
            phi = _features(ci, degree)
            Gs.append(np.block([[phi[m] * phi[n] * XX for n in range(nb)] for m in range(nb)]))
            Cs.append(np.concatenate([phi[m] * XY for m in range(nb)]))
        else:
            pw = ci ** np.arange(2 * degree + 1)
            Gs.append(np.block([[pw[m + n] * XX for n in range(nb)] for m in range(nb)]))
            Cs.append(np.concatenate([pw[m] * XY for m in range(nb)]))
        traces.append(np.trace(XX) / r)

    singular = []  # the ridges whose normal equations were singular to working precision

    def solve(lam, keep):
        keep = list(keep)
        G = sum(Gs[j] for j in keep)
        C = sum(Cs[j] for j in keep)
        pen = np.concatenate([np.zeros(r), np.full((nb - 1) * r, lam * sum(traces[j] for j in keep))])
        # scipy warns on every such solve (hundreds in a ridge search); the candidates are scored as they are, and
        # only the final fit's conditioning is reported (info["ill_conditioned"], True when singular).  An exactly
        # singular system (a reduced coordinate the runs never move) takes the minimum-norm least-squares solution.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", scipy.linalg.LinAlgWarning)
            try:
                B = scipy.linalg.solve(G + np.diag(pen), C, assume_a="sym").T  # (r, nb r)
            except np.linalg.LinAlgError:
                B = scipy.linalg.lstsq(G + np.diag(pen), C)[0].T
                singular.append(lam)
        if any(issubclass(w.category, scipy.linalg.LinAlgWarning) for w in caught):
            singular.append(lam)
        return B.reshape(r, nb, r).transpose(1, 0, 2)  # (nb, r, r)

    def at_(B, ci):
        if vector:
            return np.tensordot(_features(ci, degree), B, axes=1)
        return sum(ci**m * B[m] for m in range(nb))

    info: dict = {"degree": int(degree), "power": power}
    if isinstance(ridge, LeaveOneOut):
        if ridge.criterion != "one-step":
            raise ConfigError(f"the joint fit chooses its ridge by one-step error; {ridge.criterion!r} is chosen by dualest.selection")
        if not len(nodes.interior):
            raise DataError(f"choosing the ridge by leave-one-out needs at least three training parameters (distinct "
                            f"values; of at least one component of a vector parameter), got {q} nodes")
        if degree == 0:
            lam = 0.0
        else:
            def score(lam_):
                errs = []
                for i in nodes.interior:
                    A = at_(solve(lam_, np.flatnonzero(nodes.index != i)), c_nodes[i])
                    held = [xs[j] for j in nodes.groups[i]]
                    res = sum(np.sum((x[1:] - x[:-1] @ A.T) ** 2) for x in held)
                    errs.append(res / sum(np.sum(x[1:] ** 2) for x in held))
                return float(np.mean(errs))

            scores, verdict = search_geometric("ridge (leave-one-out one-step error)", ridge.candidates(RIDGE_GRID),
                                               score, explicit=is_explicit_ridge_grid(ridge))
            lam = min(scores, key=scores.get)
            info["loo_one_step_error"] = scores
            info["selection_notes"] = issue([verdict])
    else:
        try:
            lam = float(ridge)
        except (TypeError, ValueError):
            lam = float("nan")
        if not (np.isfinite(lam) and lam >= 0):
            raise ConfigError(f"ridge must be a number >= 0 or a LeaveOneOut, got {ridge!r}")
    singular.clear()
    B = solve(lam, range(len(xs)))
    info["ridge"] = float(lam)
    if singular:
        info["ill_conditioned"] = True
    c_out = c_nodes if at is None else coord(np.asarray(at, dtype=float).reshape((-1,) + nodes.values.shape[1:]))
    return np.stack([at_(B, ci) for ci in c_out]), info
