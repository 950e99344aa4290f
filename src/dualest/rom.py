r"""Reduced-order models: POD, DMD, the robust ROM and the adaptive polytopic ROM.

Notation follows the paper (Mowlavi & Benosman, Sec. III) with the package's
shape convention: one trajectory is a ``(time, space)`` array whose rows are
snapshots :math:`z_k`.  For trajectory :math:`i` with snapshots
:math:`z_0..z_m`, :math:`X^{(i)} = [z_0..z_{m-1}]` and :math:`Y^{(i)} =
[z_1..z_m]` (columns are snapshots in the paper's notation); :math:`X, Y` are
their concatenations over the training parameters.

* POD: truncated SVD :math:`X \simeq U \Sigma V^T`, :math:`U \in R^{n\times r}`;
  reduced state :math:`x = U^T z`.
* Robust ROM (rROM): :math:`A_r = U^T Y V \Sigma^{-1}` (the projection of
  :math:`A = Y X^\dagger` without forming the :math:`n \times n` matrix).
* Local DMD operators: :math:`A^{(i)} = Y^{(i)} (X^{(i)})^\dagger` with the
  pseudo-inverse of a rank-:math:`r_\ell` truncated SVD
  :math:`X^{(i)} \simeq U_i \Sigma_i V_i^T`; projected on the global POD basis,
  :math:`A_r^{(i)} = U^T A^{(i)} U = (U^T Y^{(i)} V_i) \Sigma_i^{-1} (U_i^T U)`,
  again never forming an :math:`n \times n` matrix.
* Adaptive polytopic ROM (apROM): :math:`\bar A_r(p) = \sum_i w_i(p) A_r^{(i)}`
  with a swappable weight function (the paper's softmax weights by default).
* Beyond the paper, ``local_fit="joint"``: the node operators come from one
  ridge-regularised least-squares fit over *all* training trajectories, in the
  global POD coordinates, of an operator polynomial in p,
  :math:`A(p) = \sum_{m \le d} c(p)^m B_m`, :math:`c` the parameter's coordinate
  (:func:`param_coordinate`: p itself, or a power or the log of p, the weight function's
  ``power``) scaled to [-1, 1]; :math:`A_r^{(i)} = A(p^{(i)})`.  The ridge on :math:`B_{m \ge 1}` is chosen by
  leave-one-parameter-out one-step prediction error (:func:`fit_joint_operators`).
  With ``d = 1`` and piecewise-linear weights in the same coordinate the polytopic model
  equals :math:`A(p)` exactly between the nodes.

Fitting never mutates anything: ``fit_*`` return new frozen objects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from .errors import ConfigError, DataError

# --------------------------------------------------------------------------- POD / SVD


@dataclass(frozen=True)
class ThinSVD:
    """Rank-``r`` truncated SVD of a ``(time, space)`` snapshot matrix ``Xt``.

    ``Xt = V diag(s) U^T`` (i.e. the paper's ``X = U Sigma V^T``):
    ``U`` is ``(space, r)`` (POD modes), ``s`` is ``(r,)``, ``V`` is ``(time, r)``.
    """

    U: np.ndarray
    s: np.ndarray
    V: np.ndarray


def thin_svd(Xt: np.ndarray, rank: int, method: Literal["auto", "svd", "gram"] = "auto") -> ThinSVD:
    """Leading ``rank`` singular triplets of the ``(time, space)`` matrix ``Xt``.

    ``method="svd"`` is LAPACK's divide-and-conquer economy SVD.  ``"gram"``
    eigen-decomposes the small ``(time, time)`` Gram matrix ``Xt Xt^T`` (for
    tall-in-space data, e.g. CFD snapshots with ``space >> time``) and recovers
    ``U = Xt^T V / s``; its relative accuracy on singular value ``s_j`` is about
    ``eps * s_1^2 / s_j^2``, so it is only used for modes well above round-off
    (``auto`` picks it when ``space > 4 * time``).
    """
    Xt = np.asarray(Xt, dtype=float)
    if Xt.ndim != 2:
        raise DataError(f"snapshot matrix must be 2-D (time, space), got shape {Xt.shape}")
    max_rank = min(Xt.shape)
    if not isinstance(rank, (int, np.integer)) or rank < 1:
        raise ConfigError(f"rank must be a positive integer, got {rank!r}")
    if rank > max_rank:
        raise ConfigError(f"rank {rank} exceeds what the data allows (min(time, space) = {max_rank})")
    if method == "auto":
        method = "gram" if Xt.shape[1] > 4 * Xt.shape[0] else "svd"
    if method == "svd":
        V, s, Ut = scipy.linalg.svd(Xt, full_matrices=False, lapack_driver="gesdd", check_finite=False)
        U, s, V = Ut[:rank].T, s[:rank], V[:, :rank]
    elif method == "gram":
        G = Xt @ Xt.T
        n = G.shape[0]
        evals, evecs = scipy.linalg.eigh(G, subset_by_index=[n - rank, n - 1], check_finite=False)
        order = np.argsort(evals)[::-1]
        evals, V = evals[order], evecs[:, order]
        s = np.sqrt(np.clip(evals, 0.0, None))
        U = (Xt.T @ V) / s
    else:
        raise ConfigError(f"unknown SVD method {method!r}; expected 'auto', 'svd' or 'gram'")
    if s[-1] <= s[0] * 1e-13:
        raise ConfigError(
            f"rank {rank} exceeds the numerical rank of the data (singular value {rank} is {s[-1]:.3e}, "
            f"leading is {s[0]:.3e})"
        )
    # Fix the sign ambiguity: largest-magnitude entry of each mode positive.
    signs = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(rank)])
    signs[signs == 0] = 1.0
    return ThinSVD(U=U * signs, s=s, V=V * signs)


# --------------------------------------------------------------------------- DMD


@dataclass(frozen=True)
class DMD:
    """Exact-DMD result for one trajectory, in its own POD basis.

    ``operator = U_i^T Y V_i Sigma_i^-1`` is the ``(rank, rank)`` reduced operator
    (PyDMD's ``Atilde``); ``eigenvalues`` are its eigenvalues (the DMD eigenvalues).
    """

    svd: ThinSVD
    operator: np.ndarray
    YV_over_s: np.ndarray  # (space, rank): Y V_i Sigma_i^-1, so A z = YV_over_s @ U_i^T z

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.operator)

    def project(self, basis: np.ndarray) -> np.ndarray:
        """``basis^T A basis`` for the ``(space, r)`` orthonormal ``basis``, without forming A."""
        return (basis.T @ self.YV_over_s) @ (self.svd.U.T @ basis)


def _split_xy(trajectories: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    Xs, Ys = [], []
    for i, Z in enumerate(trajectories):
        Z = np.asarray(Z, dtype=float)
        if Z.ndim != 2 or Z.shape[0] < 2:
            raise DataError(f"trajectory {i} must be (time >= 2, space), got shape {Z.shape}")
        Xs.append(Z[:-1])
        Ys.append(Z[1:])
    sizes = {X.shape[1] for X in Xs}
    if len(sizes) != 1:
        raise DataError(f"trajectories have different space sizes: {sorted(sizes)}")
    return np.concatenate(Xs), np.concatenate(Ys)


def dmd(trajectory: np.ndarray, rank: int, svd_method: str = "auto") -> DMD:
    """Exact DMD of one ``(time, space)`` trajectory with a rank-``rank`` SVD of X."""
    Xt, Yt = _split_xy([trajectory])
    svd = thin_svd(Xt, rank, svd_method)
    YV_over_s = (Yt.T @ svd.V) / svd.s
    return DMD(svd=svd, operator=svd.U.T @ YV_over_s, YV_over_s=YV_over_s)


# --------------------------------------------------------------------------- weights


class WeightFunction(Protocol):
    """Weights ``w_i(p)`` of the polytopic ROM: sum to one, increase as ``|p - p_i|`` decreases."""

    def __call__(self, p: jax.Array, centers: jax.Array, p_range: float) -> jax.Array: ...


POWER_GRID = (1.0, 0.5, 0.0, -0.5, -1.0, -2.0)  # candidate parameter coordinates p^a (0: log p)


def param_coordinate(p, lo, hi, power: float = 1.0):
    r"""The model's coordinate of the parameter: :math:`g(p) = lo + (hi - lo)\,\frac{h(p) - h(lo)}{h(hi) - h(lo)}`
    with :math:`h(p) = p^a` (``power`` a; :math:`\log p` for ``a = 0``), so that ``g(lo) = lo``,
    ``g(hi) = hi`` and ``a = 1`` is the identity.  Beyond the paper: the flow's operator is affine in
    the viscosity :math:`1/Re` (``a = -1``) for a Galerkin model, and a DMD fit need not be affine in Re; numpy or jax arrays, ``p > 0`` unless ``a = 1``."""
    if power == 1.0:
        return p
    xp = jnp if isinstance(p, jax.Array) else np
    h = xp.log if power == 0.0 else (lambda v: v**power)
    return lo + (hi - lo) * (h(p) - h(lo)) / (h(hi) - h(lo))


def _check_power(power) -> float:
    power = float(power)
    if not np.isfinite(power):
        raise ConfigError(f"the parameter coordinate's power must be finite, got {power}")
    return power


def check_coordinate(power, params) -> None:
    """A coordinate p^a with a != 1 (log p, 1/p, ...) is defined for positive parameters only."""
    lo = float(np.min(params))
    if float(power) != 1.0 and not lo > 0:
        raise ConfigError(f"the parameter coordinate p^a with a = {float(power):g} != 1 needs positive training "
                          f"parameters, got {lo:g}")


def _rising_power(v, power: float):
    """An increasing affine image of :func:`param_coordinate`: ``log v`` or ``sign(a) v^a`` (``v`` for a = 1).
    The weights are invariant to affine maps of the coordinate, and mapping p and the nodes by the
    same elementwise function keeps ``p == p_i`` exact (the one-sided derivatives at the nodes)."""
    if power == 1.0:
        return v
    return jnp.log(v) if power == 0.0 else jnp.sign(power) * v**power


@dataclass(frozen=True)
class SoftmaxWeights:
    r"""The paper's weights: :math:`w_i = \mathrm{softmax}_i(l)`,
    :math:`l_i(p) = 1 / (\epsilon + |p - p^{(i)}| / \Delta p)`; with ``power`` a != 1, of the
    coordinate :func:`param_coordinate` of p and of the nodes instead of p itself."""

    eps: float = 1e-2
    power: float = 1.0

    def __post_init__(self):
        if not self.eps > 0:
            raise ConfigError(f"softmax weight eps must be > 0, got {self.eps}")
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        if self.power != 1.0:
            p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
            p_range = centers[-1] - centers[0]
        logits = 1.0 / (self.eps + jnp.abs(p - centers) / p_range)
        return jax.nn.softmax(logits)


@dataclass(frozen=True)
class LinearInterpWeights:
    """Piecewise-linear (hat-function) interpolation between neighbouring training
    parameters; an extension beyond the paper (smooth in p between the nodes).
    Outside the nodes the nearest end node gets weight one.  With ``power`` a != 1 the
    interpolation is linear in the coordinate :func:`param_coordinate` of p."""

    power: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "power", _check_power(self.power))

    def __call__(self, p, centers, p_range):
        p, centers = _rising_power(p, self.power), _rising_power(centers, self.power)
        # w_i(p) = hat function of node i, i.e. interp(p, centers, e_i); clamped at the ends.
        return jax.vmap(lambda row: jnp.interp(p, centers, row))(jnp.eye(centers.shape[0]))


WEIGHT_FUNCTIONS = {"softmax": SoftmaxWeights, "linear": LinearInterpWeights}


def make_weights(name: str, **kwargs) -> WeightFunction:
    try:
        cls = WEIGHT_FUNCTIONS[name]
    except KeyError:
        raise ConfigError(
            f"unknown weight function {name!r}; expected one of {sorted(WEIGHT_FUNCTIONS)}"
        ) from None
    return cls(**kwargs)


# --------------------------------------------------------------------------- ROMs


@dataclass(frozen=True)
class LinearROM:
    """``x_{k+1} = A x_k + w_k`` on the POD basis ``U`` (space, r).

    ``Q`` is the covariance of the one-step residuals ``x_{k+1} - A x_k`` on the
    training data (in reduced coordinates), the default process noise.
    """

    U: np.ndarray
    A: np.ndarray
    Q: np.ndarray
    singular_values: np.ndarray | None = None  # of the POD, when this model computed it

    @property
    def rank(self) -> int:
        return self.A.shape[0]


@dataclass(frozen=True)
class PolytopicROM:
    """``x_{k+1} = sum_i w_i(p) A_i x_k + w_k`` on the global POD basis ``U``.

    ``operators`` is ``(q, r, r)``, ``params`` the sorted training parameters
    ``(q,)``; ``Q`` pools the local one-step residuals (each local model on its
    own trajectory).
    """

    U: np.ndarray
    operators: np.ndarray
    params: np.ndarray
    Q: np.ndarray
    weights: WeightFunction = field(default_factory=SoftmaxWeights)
    fit_info: dict | None = None  # how the operators were fitted (e.g. the chosen ridge), for the results

    def __post_init__(self):
        check_coordinate(self.power, self.params)

    @property
    def power(self) -> float:
        """The power a of the model's parameter coordinate (:func:`param_coordinate`)."""
        return float(getattr(self.weights, "power", 1.0))

    @property
    def rank(self) -> int:
        return self.operators.shape[1]

    @property
    def p_range(self) -> tuple[float, float]:
        return float(self.params[0]), float(self.params[-1])

    def weights_at(self, p) -> jax.Array:
        lo, hi = self.p_range
        return self.weights(p, jnp.asarray(self.params), hi - lo)

    def operator(self, p) -> jax.Array:
        """``A_r(p) = sum_i w_i(p) A_r^(i)`` (jit/vmap friendly in ``p``)."""
        return jnp.tensordot(self.weights_at(p), jnp.asarray(self.operators), axes=1)

    def local(self, i: int) -> LinearROM:
        return LinearROM(self.U, self.operators[i], self.Q)


def _residual_cov(xs: Sequence[np.ndarray], As: Sequence[np.ndarray]) -> np.ndarray:
    res = np.concatenate([x[1:] - x[:-1] @ A.T for x, A in zip(xs, As)])
    Q = res.T @ res / res.shape[0]
    return 0.5 * (Q + Q.T)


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
        if params.shape != (Z.shape[0],):
            raise DataError(f"need one parameter per trajectory: {params.shape} vs {Z.shape[0]} trajectories")
        if np.any(np.diff(params) <= 0):
            raise DataError(f"training parameters must be strictly increasing (sorted, no duplicates): {params}")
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
RIDGE_GRID = tuple(10.0 ** e for e in np.arange(-10.0, -0.9, 0.5))


def fit_joint_operators(
    xs: Sequence[np.ndarray],
    params,
    degree: int = 1,
    ridge: float | str = "loo",
    ridge_grid: Sequence[float] = RIDGE_GRID,
    at=None,
    power: float = 1.0,
) -> tuple[np.ndarray, dict]:
    r"""Operators :math:`A(p^{(i)})` of one least-squares model polynomial in ``p``.

    Minimises over :math:`B_0..B_d` (each ``(r, r)``)

    .. math::

        \sum_i \sum_k \| x^{(i)}_{k+1} - A(p^{(i)}) x^{(i)}_k \|^2
        + \lambda s \sum_{m \ge 1} \|B_m\|_F^2, \qquad
        A(p) = \sum_{m=0}^{d} c(p)^m B_m, \quad c(p) = \frac{2 g(p) - p_1 - p_q}{p_q - p_1},

    with ``xs[i]`` the ``(time, r)`` reduced trajectory at ``params[i]`` and
    :math:`s = \mathrm{tr}(\sum_i X_i^T X_i) / r` (over the trajectories fitted)
    making :math:`\lambda` scale-free, and :math:`g` the parameter coordinate
    :func:`param_coordinate` of ``power`` (1: ``g(p) = p``, the default).
    ``ridge="loo"`` picks :math:`\lambda` from ``ridge_grid`` by the mean relative
    one-step error on each interior training parameter of the model fitted
    without it (the error a test parameter between the nodes would see).
    ``d = 0`` is the robust ROM's least-squares operator on every node.

    Returns ``(operators (q, r, r), info)``; ``info`` holds the degree, the
    ridge used and the leave-one-out error per ridge tried.  ``at`` (optional)
    evaluates the fitted model at these parameters instead of ``params``.
    """
    params = np.asarray(params, dtype=float)
    q = len(params)
    if not isinstance(degree, (int, np.integer)) or not 0 <= degree < q:
        raise ConfigError(f"joint fit degree must be an integer in [0, {q - 1}] for {q} training parameters, got {degree}")
    power = _check_power(power)
    check_coordinate(power, params)
    lo, hi = params[0], params[-1]

    def coord(p):
        return (2.0 * param_coordinate(np.asarray(p, dtype=float), lo, hi, power) - lo - hi) / (hi - lo)

    c = coord(params)
    r = xs[0].shape[1]
    nb = degree + 1
    # Per-trajectory normal equations with the polynomial features [x, c x, c^2 x, ...].
    Gs, Cs, traces = [], [], []
    for ci, x in zip(c, xs):
        X, Y = x[:-1], x[1:]
        XX, XY = X.T @ X, X.T @ Y
        pw = ci ** np.arange(2 * degree + 1)
        Gs.append(np.block([[pw[m + n] * XX for n in range(nb)] for m in range(nb)]))
        Cs.append(np.concatenate([pw[m] * XY for m in range(nb)]))
        traces.append(np.trace(XX) / r)

    def solve(lam, keep):
        keep = list(keep)
        G = sum(Gs[j] for j in keep)
        C = sum(Cs[j] for j in keep)
        pen = np.concatenate([np.zeros(r), np.full(degree * r, lam * sum(traces[j] for j in keep))])
        B = scipy.linalg.solve(G + np.diag(pen), C, assume_a="sym").T  # (r, nb r)
        return B.reshape(r, nb, r).transpose(1, 0, 2)  # (nb, r, r)

    def at_(B, ci):
        return sum(ci**m * B[m] for m in range(nb))

    info: dict = {"degree": int(degree), "power": power}
    if ridge == "loo":
        if q < 3:
            raise DataError("choosing the ridge by leave-one-out needs at least three training parameters")
        if degree == 0:
            lam = 0.0
        else:
            scores = {}
            for lam_ in ridge_grid:
                errs = []
                for i in range(1, q - 1):
                    A = at_(solve(lam_, [j for j in range(q) if j != i]), c[i])
                    X, Y = xs[i][:-1], xs[i][1:]
                    errs.append(np.sum((Y - X @ A.T) ** 2) / np.sum(Y**2))
                scores[float(lam_)] = float(np.mean(errs))
            lam = min(scores, key=scores.get)
            info["loo_one_step_error"] = scores
    else:
        try:
            lam = float(ridge)
        except (TypeError, ValueError):
            lam = float("nan")
        if not (np.isfinite(lam) and lam >= 0):
            raise ConfigError(f"ridge must be 'loo' or a number >= 0, got {ridge!r}")
    B = solve(lam, range(q))
    info["ridge"] = float(lam)
    c_out = c if at is None else coord(np.asarray(at, dtype=float).reshape(-1))
    return np.stack([at_(B, ci) for ci in c_out]), info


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
    ridge: float | str = "loo",
) -> PolytopicROM:
    """apROM: local operators per training parameter, on the global POD basis.

    ``local_fit="dmd"`` (the paper): each operator is the projection of that
    trajectory's own exact DMD; ``local_rank`` is the truncation of each local
    SVD of ``X^(i)`` (default: ``rank``).  ``local_fit="joint"``: the operators
    of :func:`fit_joint_operators` (``degree``, ``ridge``) on all trajectories.
    ``basis`` reuses a POD basis already computed (e.g. the rROM's).
    """
    Z = _check_training(trajectories, params)
    params = np.asarray(params, dtype=float)
    if len(params) < 2:
        raise DataError("the polytopic ROM needs at least two training parameters")
    if local_fit not in LOCAL_FITS:
        raise ConfigError(f"unknown local_fit {local_fit!r}; expected one of {list(LOCAL_FITS)}")
    U = fit_pod(Z, rank, svd_method).U if basis is None else np.asarray(basis)
    if U.shape != (Z.shape[2], rank):
        raise DataError(f"basis must be (space, rank) = {(Z.shape[2], rank)}, got {U.shape}")
    xs = [z @ U for z in Z]
    if local_fit == "dmd":
        local_rank = rank if local_rank is None else local_rank
        ops = np.stack([dmd(z, local_rank, svd_method).project(U) for z in Z])
        info = {"local_fit": "dmd", "local_rank": int(local_rank)}
    else:
        ops, info = fit_joint_operators(xs, params, degree, ridge, power=getattr(weights, "power", 1.0))
        info = {"local_fit": "joint", **info}
    return PolytopicROM(
        U=U,
        operators=ops,
        params=params,
        Q=_residual_cov(xs, list(ops)),
        weights=weights if weights is not None else SoftmaxWeights(),
        fit_info=info,
    )


def leave_one_out_residual_cov(rom: PolytopicROM, trajectories) -> np.ndarray:
    """Covariance of one-step residuals of the polytopic model at parameters it was not fit on.

    For each interior training parameter ``p_i``, the model fitted without
    trajectory ``i`` predicts it one step ahead; the residuals are pooled.  For
    local DMD operators that model blends the *other* local operators (same
    weight function); for the joint fit it is the joint fit (same degree and
    ridge) on the other trajectories.  This measures the model error between
    training parameters (at twice the training spacing, so it is conservative).
    """
    Z = _check_training(trajectories, rom.params)
    q = len(rom.params)
    if q < 3:
        raise DataError("leave-one-out residuals need at least three training parameters")
    joint = (rom.fit_info or {}).get("local_fit") == "joint"
    all_xs = [z @ rom.U for z in Z]
    xs, As = [], []
    for i in range(1, q - 1):
        keep = np.array([j for j in range(q) if j != i])
        if joint:
            A, _ = fit_joint_operators(
                [all_xs[j] for j in keep], rom.params[keep], rom.fit_info["degree"], rom.fit_info["ridge"],
                at=[rom.params[i]], power=rom.power,
            )
            As.append(A[0])
        else:
            lo, hi = rom.params[keep][0], rom.params[keep][-1]
            w = np.asarray(rom.weights(rom.params[i], jnp.asarray(rom.params[keep]), hi - lo))
            As.append(np.tensordot(w, rom.operators[keep], axes=1))
        xs.append(all_xs[i])
    return _residual_cov(xs, As)


# --------------------------------------------------------------------------- reconstruction lift


@dataclass(frozen=True)
class Lift:
    r"""A map from a reduced estimate to the truncated POD modes' span.

    The full state of an estimate ``x`` at parameter ``p`` is reconstructed as
    :math:`U x + B^T f(x, p)`, features :math:`f = [c^m x;\ c^m]_{m = 0..d}` with
    :math:`c(p) = (2 p - p_1 - p_q) / (p_q - p_1)` (``d = 0``: no dependence on p), followed,
    when ``quadratic``, by the products :math:`x_i x_j / s` (:math:`i \le j`, ``s = x_scale``):
    a quadratic manifold, which can represent the higher harmonics of a limit cycle that the
    truncated modes carry as products of the leading ones.  ``B`` is ``(n_features, space)``; its
    rows are orthogonal to ``U`` when fitted on POD residuals (:func:`fit_lift`).
    """

    B: np.ndarray
    p_lo: float
    p_hi: float
    degree: int
    quadratic: bool = False
    x_scale: float = 1.0
    loo_errors: dict = field(default_factory=dict)  # (degree, quadratic) -> leave-one-p-out error
    E: np.ndarray | None = None  # (n_features, r): the in-span correction of a denoising lift

    @property
    def label(self) -> str:
        return lift_label(self.degree, self.quadratic)

    def features(self, x, p) -> np.ndarray:
        """``f(x, p)`` for ``x (..., r)`` and ``p`` broadcastable to ``x.shape[:-1]``."""
        x = np.asarray(x, dtype=float)
        f = [np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)]
        if self.degree > 0:  # for degree 0, p is not used (it may be NaN, e.g. rROM-KF's)
            c = (2.0 * np.asarray(p, dtype=float) - self.p_lo - self.p_hi) / (self.p_hi - self.p_lo)
            c = np.broadcast_to(c, x.shape[:-1])[..., None]
            f = [c**m * f[0] for m in range(self.degree + 1)]
        if self.quadratic:
            i, j = np.triu_indices(x.shape[-1])
            f.append(x[..., i] * x[..., j] / self.x_scale)
        return np.concatenate(f, axis=-1)

    def residual(self, x, p) -> np.ndarray:
        """The lift's part of the reconstruction outside span(U), ``(..., space)``."""
        return self.features(x, p) @ self.B

    def reduced(self, x, p, features=None) -> np.ndarray:
        """The reduced coordinates of the reconstruction: ``x``, or ``x + E^T f(x, p)`` for a denoising
        lift (``features``: ``f(x, p)`` if already formed)."""
        x = np.asarray(x, dtype=float)
        if self.E is None:
            return x
        return x + (self.features(x, p) if features is None else features) @ self.E


def lift_label(degree: int, quadratic: bool) -> str:
    """``"1"``, ``"1+quadratic"``: how results name a lift's features."""
    return f"{degree}+quadratic" if quadratic else f"{degree}"


LIFT_DEGREES = (1, 2, 3)


class LiftSystem:
    """The lift's least-squares data on the training trajectories, for the largest feature set
    (degree ``degree``, with the quadratic features if ``quadratic``): per trajectory the
    normal matrix, ``F^T R`` and sums, plus the snapshot moments the feature-error covariance
    needs.  Every smaller candidate is a slice of it, so :func:`fit_lift` forms the full-size
    products once for all degrees and for several feature covariances (rROM-KF's and apROM's)."""

    def __init__(self, trajectories, params, U: np.ndarray, degree: int, quadratic: bool):
        Z = _check_training(trajectories, params)
        self.params = np.asarray(params, dtype=float)
        self.U = np.asarray(U, dtype=float)
        q, r = len(self.params), self.U.shape[1]
        if q < 2:
            raise DataError("the lift needs at least two training parameters")
        self.r, self.degree, self.quadratic = r, int(degree), bool(quadratic)
        self.lo, self.hi = float(self.params[0]), float(self.params[-1])
        xs = [z @ self.U for z in Z]
        self.x_scale = float(np.sqrt(np.mean([np.mean(np.sum(x * x, axis=-1)) for x in xs]))) or 1.0
        shell = self.shell(np.zeros((0, Z.shape[2])), self.degree, self.quadratic)
        self.G, self.FtR, self.rr, self.n, self.zz = [], [], [], [], []
        cs = []
        for z, x, p in zip(Z, xs, self.params):
            F = shell.features(x, p)
            res = z - x @ self.U.T
            self.G.append(F.T @ F)
            self.FtR.append(F.T @ res)
            self.rr.append(float(np.sum(res * res)))
            self.n.append(len(z))
            self.zz.append(float(np.sum(z * z)))
            cs.append(np.full(len(z), (2.0 * p - self.lo - self.hi) / (self.hi - self.lo)))
        c, X = np.concatenate(cs), np.concatenate(xs)
        D = self.degree
        self.mc = np.array([np.mean(c**m) for m in range(2 * D + 1)])  # E[c^m]
        self.mcx = np.stack([np.mean(c[:, None] ** m * X, axis=0) for m in range(D + 1)])  # E[c^m x]
        self.M = X.T @ X / len(X)  # E[x x^T]
        self._cross = None

    def shell(self, B, degree, quadratic, loo=None, E=None) -> Lift:
        return Lift(B, self.lo, self.hi, int(degree), bool(quadratic), self.x_scale, dict(loo or {}), E)

    def columns(self, degree: int, quadratic: bool) -> np.ndarray:
        r1 = self.r + 1
        lin = np.arange(r1 * (degree + 1))
        if not quadratic:
            return lin
        nq = self.r * (self.r + 1) // 2
        return np.concatenate([lin, r1 * (self.degree + 1) + np.arange(nq)])

    def error_moments(self, S: np.ndarray | None):
        """Mean ``mu`` and covariance ``C`` of the feature errors ``f(x + e) - f(x)``, averaged over
        the training snapshots, for ``e ~ N(0, S)`` independent of ``x`` (exact Gaussian moments)."""
        r, D, r1 = self.r, self.degree, self.r + 1
        nl = r1 * (D + 1)
        nf = nl + (r * (r + 1) // 2 if self.quadratic else 0)
        mu, C = np.zeros(nf), np.zeros((nf, nf))
        if S is None:
            return mu, C
        for m in range(D + 1):
            for k in range(D + 1):
                C[m * r1 : m * r1 + r, k * r1 : k * r1 + r] = self.mc[m + k] * S
        if self.quadratic:
            i, j = np.triu_indices(r)
            s, M = self.x_scale, self.M
            ix = np.ix_
            mu[nl:] = S[i, j] / s
            C[nl:, nl:] = (M[ix(i, i)] * S[ix(j, j)] + M[ix(i, j)] * S[ix(j, i)] + M[ix(j, i)] * S[ix(i, j)]
                           + M[ix(j, j)] * S[ix(i, i)] + S[ix(i, i)] * S[ix(j, j)] + S[ix(i, j)] * S[ix(j, i)]) / s**2
            for m in range(D + 1):  # Cov(c^m e_k, e_i x_j + x_i e_j + e_i e_j)
                blk = (self.mcx[m][i][:, None] * S[j, :] + self.mcx[m][j][:, None] * S[i, :]) / s
                C[nl:, m * r1 : m * r1 + r] = blk
                C[m * r1 : m * r1 + r, nl:] = blk.T
        return mu, C

    def cross(self):
        """``T T^T``, ``T F_i^T`` and ``F_i F_i^T`` (``F_i = F^T R`` of trajectory i, ``T`` their
        sum): every full-size product leave-one-out needs, formed once."""
        if self._cross is None:
            T = sum(self.FtR)
            self._cross = (T @ T.T, [T @ f.T for f in self.FtR], [f @ f.T for f in self.FtR])
        return self._cross


def _shift(mu: np.ndarray, k0: int) -> np.ndarray:
    """``L`` with ``L (F^T R) = (F + 1 mu^T)^T R``: the constant feature's row of ``F^T R`` is ``1^T R``."""
    L = np.eye(len(mu))
    L[:, k0] += mu
    return L


def _solve_lift(system: LiftSystem, idx, cols, mu, C, ridge):
    """``(A, L)`` of the errors-in-variables normal equations over trajectories ``idx``:
    ``A B = L sum_i (F_i^T R_i)[cols]``."""
    ix = np.ix_(cols, cols)
    G = sum(system.G[i][ix] for i in idx)
    A = _expected_normal(G, sum(system.n[i] for i in idx), mu[cols], C[ix], system.r)
    A += ridge * (np.trace(G) / len(G)) * np.eye(len(G))
    return A, _shift(mu[cols], system.r)


def _expected_normal(G, n, mu, C, k0):
    """``E[(F + 1 mu^T + errors)^T (...)]`` over ``n`` snapshots with normal matrix ``G = F^T F``:
    ``G + s mu^T + mu s^T + n (mu mu^T + C)``, ``s = F^T 1`` the constant feature's (index ``k0``) column."""
    s = G[:, k0]
    return G + np.outer(s, mu) + np.outer(mu, s) + n * (np.outer(mu, mu) + C)


def fit_lift(trajectories, params, U: np.ndarray | None = None, degree: int | str = 1,
             feature_cov: np.ndarray | None = None, ridge: float = 1e-9, degrees: Sequence[int] = LIFT_DEGREES,
             quadratic: bool | str = False, denoise: bool = False) -> Lift:
    r"""Fit the :class:`Lift` of the POD residuals :math:`z - U U^T z` on the training trajectories.

    Minimises the expected squared error of the lifted reconstruction from an estimate
    :math:`x + e` of the exact coordinates :math:`x = U^T z`, with :math:`e \sim N(0, S)`
    (``feature_cov``, ``(r, r)``, e.g. a Kalman filter's steady-state posterior covariance;
    ``None``: no error), summed over the training snapshots:
    :math:`\sum_{i,k} E\| (I - U U^T) z^{(i)}_k - B^T f(x^{(i)}_k + e, p^{(i)}) \|^2`, so the map
    does not amplify the estimation error more than it removes residual (the errors-in-variables
    form of ridge regression).  The feature errors' mean and covariance are exact Gaussian moments
    (:meth:`LiftSystem.error_moments`).  ``ridge`` adds :math:`\lambda s I` (:math:`s` the mean
    diagonal of the normal matrix) for conditioning.

    ``denoise=True`` (needs ``feature_cov``) also corrects the estimate inside span(U): the
    reconstruction becomes :math:`U (x + E^T f) + B^T f` with :math:`E` minimising
    :math:`\sum_k E\| e + E^T f(x_k + e, p) \|^2`, the same regression for the error of the
    reduced coordinates (a learned denoiser: it pulls an estimate towards the training manifold);
    its expected error enters the leave-one-out scores.

    ``trajectories`` may be a :class:`LiftSystem` already formed (then ``params`` and ``U`` are
    ignored).  ``degree="loo"`` and/or ``quadratic="loo"`` choose the degree in p from ``degrees``
    and whether to add the quadratic features by leave-one-parameter-out: for each interior
    training parameter, the lift fitted without its trajectory reconstructs it, and the expected
    relative error is averaged; degrees that leave fewer than ``degree + 1`` parameters in such a
    fit are skipped.  The errors per candidate are in ``Lift.loo_errors``.

    For ``degree = 0``, no quadratic features and ``feature_cov = None`` every row of ``B`` is a
    multiple of the mean POD residual (:math:`U^T Z^T (I - U U^T) Z = 0` for the POD basis of the
    same snapshots): a p-independent linear map can only add a multiple of that one field; a
    p-dependent or quadratic one can do more.
    """
    if isinstance(degree, str) and degree != "loo":
        raise ConfigError(f"lift degree must be an integer or 'loo', got {degree!r}")
    if isinstance(quadratic, str) and quadratic != "loo":
        raise ConfigError(f"lift quadratic must be True, False or 'loo', got {quadratic!r}")
    system = trajectories if isinstance(trajectories, LiftSystem) else None
    q = len(system.params if system is not None else np.asarray(params))
    if degree == "loo":
        degs = [d for d in degrees if d + 1 <= q - 1] if q >= 3 else []
        degs = degs or [1]
    else:
        degs = [degree]
    for d in degs:
        if not isinstance(d, (int, np.integer)) or not 0 <= d < q:
            raise ConfigError(f"lift degree must be an integer in [0, {q - 1}], got {d}")
    quads = [False, True] if quadratic == "loo" else [bool(quadratic)]
    if system is None:
        system = LiftSystem(trajectories, params, U, max(degs), any(quads))
    elif max(degs) > system.degree or (any(quads) and not system.quadratic):
        raise ConfigError(f"the LiftSystem (degree {system.degree}, quadratic {system.quadratic}) lacks "
                          f"features for degree {max(degs)}, quadratic {any(quads)}")
    r = system.r
    S = None
    if feature_cov is not None:
        S = np.asarray(feature_cov, dtype=float)
        if S.shape != (r, r):
            raise DataError(f"feature_cov must be ({r}, {r}), got {S.shape}")
    if denoise and S is None:
        raise ConfigError("a denoising lift needs the estimate's error covariance (feature_cov)")
    mu, C = system.error_moments(S)
    rr_ = np.arange(r)
    cands = [(int(d), qd) for d in degs for qd in quads]
    loo = {}
    if (degree == "loo" or quadratic == "loo") and q >= 3:
        TT, TF, FF = system.cross()
        for d, qd in cands:
            cols = system.columns(d, qd)
            ix = np.ix_(cols, cols)
            errs = []
            for i in range(1, q - 1):
                keep = [j for j in range(q) if j != i]
                A, L = _solve_lift(system, keep, cols, mu, C, ridge)
                # B = A^-1 L K with K = T - F_i (rows cols); the held-out error is
                # ||R_i - F~_i B||^2 + N_i tr(B^T C B) = rr - 2 tr(B^T L F_i) + tr((G~_i + N_i C) B B^T)
                KK = TT[ix] - TF[i][ix] - TF[i][ix].T + FF[i][ix]
                KF = TF[i][ix] - FF[i][ix]  # K F_i^T
                Ainv_L = np.linalg.solve(A, L)
                BBt = Ainv_L @ KK @ Ainv_L.T
                BFt = Ainv_L @ KF @ L.T  # B (L F_i)^T
                n_i = system.n[i]
                Gt = _expected_normal(system.G[i][ix], n_i, mu[cols], C[ix], r)
                e = system.rr[i] - 2.0 * np.trace(BFt) + np.sum(Gt * BBt)
                if denoise:  # + E||e + E^T f~||^2 with E fitted without trajectory i
                    Cx = C[np.ix_(cols, rr_)]
                    Ei = -np.linalg.solve(A, sum(system.n[j] for j in keep) * Cx)
                    e += n_i * np.trace(S) + 2.0 * n_i * np.sum(Ei * Cx) + np.sum(Ei * (Gt @ Ei))
                errs.append(e / system.zz[i])
            loo[(d, qd)] = float(np.mean(errs))
        best = min(loo, key=loo.get)
    else:
        best = cands[0]
    cols = system.columns(*best)
    A, L = _solve_lift(system, range(q), cols, mu, C, ridge)
    B = scipy.linalg.solve(A, L @ sum(f[cols] for f in system.FtR), assume_a="pos")
    E = -scipy.linalg.solve(A, sum(system.n) * C[np.ix_(cols, rr_)], assume_a="pos") if denoise else None
    return system.shell(B, best[0], best[1], loo, E)
