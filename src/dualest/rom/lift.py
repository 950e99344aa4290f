"""Reconstruction lift: full states ``U x + B^T f(x, p)`` beyond the POD modes' span."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..choice import LeaveOneOut, assess, issue
from ..errors import ConfigError, DataError
from .fit import _check_training
from .joint import TrainingNodes, monomials, training_nodes


@dataclass(frozen=True)
class Lift:
    r"""A map from a reduced estimate to the truncated POD modes' span.

    The full state of an estimate ``x`` at parameter ``p`` is reconstructed as
    :math:`U x + B^T f(x, p)`, features :math:`f = [\phi_a(p) x;\ \phi_a(p)]_a` over the monomials
    :math:`\phi_a = \prod_j c_j^{a_j}` of the scaled coordinates
    :math:`c_j(p) = (2 p_j - lo_j - hi_j) / (hi_j - lo_j)`, every :math:`a_j \le d` (:func:`monomials`, in
    their lexicographic order; ``d = 0``: no dependence on p).  A scalar p has one coordinate, so its features
    are :math:`[c^m x;\ c^m]_{m = 0..d}`; a vector one of ``k`` components (``p_lo``, ``p_hi`` of shape
    ``(k,)``, ``p`` of shape ``(..., k)``) has the tensor-product monomials, each exponent also at most
    ``caps[j]`` (one less than the component's distinct training values: a polynomial through them).
    The monomials are followed, when ``quadratic``, by the products :math:`x_i x_j / s` (:math:`i \le j`,
    ``s = x_scale``): a quadratic manifold, which can represent the higher harmonics of a limit cycle that the
    truncated modes carry as products of the leading ones.  ``B`` is ``(n_features, space)``; its
    rows are orthogonal to ``U`` when fitted on POD residuals (:func:`fit_lift`).
    """

    B: np.ndarray
    p_lo: float | np.ndarray  # the smallest training p; (k,) per component of a vector p
    p_hi: float | np.ndarray  # the largest
    degree: int
    quadratic: bool = False
    x_scale: float = 1.0
    loo_errors: dict = field(default_factory=dict)  # (degree, quadratic) -> leave-one-p-out error
    E: np.ndarray | None = None  # (n_features, r): the in-span correction of a denoising lift
    notes: tuple = ()  # what is worth knowing about the degree / features chosen (dualest.choice.assess)
    caps: tuple = ()  # a vector p: the largest exponent of each component's coordinate; () for a scalar p

    @property
    def label(self) -> str:
        return lift_label(self.degree, self.quadratic)

    @property
    def exponents(self) -> tuple:
        """The largest exponent of each coordinate in the monomials: ``degree``, capped per component."""
        if np.ndim(self.p_lo) == 0:
            return (int(self.degree),)
        return _capped(self.degree, self.caps or (int(self.degree),) * len(self.p_lo))

    def coordinates(self, p, shape) -> np.ndarray:
        """The scaled coordinates ``c (*shape, k)`` of ``p``: broadcastable to ``shape`` for a scalar p (``k = 1``),
        to ``shape + (k,)`` for a vector one."""
        if np.ndim(self.p_lo) == 0:
            return np.broadcast_to(scaled_coordinate(p, self.p_lo, self.p_hi), shape)[..., None]
        k = len(self.p_lo)
        if np.ndim(p) == 0 or np.shape(p)[-1] != k:
            raise DataError(f"a lift of a {k}-component parameter needs p of shape (..., {k}), got {np.shape(p)}")
        return np.broadcast_to(scaled_coordinate(p, self.p_lo, self.p_hi), tuple(shape) + (k,))

    def features(self, x, p) -> np.ndarray:
        """``f(x, p)`` for ``x (..., r)`` and ``p`` broadcastable to ``x.shape[:-1]`` (a vector p: to
        ``x.shape[:-1] + (k,)``)."""
        x = np.asarray(x, dtype=float)
        f = [np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)]
        if max(self.exponents) > 0:  # for degree 0, p is not used (it may be NaN, e.g. rROM-KF's)
            phi = monomials(self.coordinates(p, x.shape[:-1]), self.exponents)
            f = [phi[..., a : a + 1] * f[0] for a in range(phi.shape[-1])]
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


LIFT_DEGREES = (0, 1, 2, 3)  # 0: a lift in p must beat the p-independent one in leave-one-out to be used


def _capped(degree: int, caps) -> tuple:
    """Each component's largest exponent in the monomials of ``degree``: the degree, at most that component's cap."""
    return tuple(min(int(degree), int(c)) for c in caps)


def scaled_coordinate(p, lo, hi) -> np.ndarray:
    """``(2 p - lo - hi) / (hi - lo)``: p scaled to [-1, 1] over the training range, per component for a vector
    (``lo``, ``hi (k,)``; a component with one training value has coordinate 0)."""
    return (2.0 * np.asarray(p, dtype=float) - lo - hi) / np.where(np.greater(hi, lo), np.subtract(hi, lo), 1.0)


class DegreeLimits:
    """What the training nodes let a lift's degree be.

    ``caps``: per component, one less than its distinct values, the largest exponent a polynomial through them
    has (a scalar p: ``q - 1``); no monomial's exponent exceeds it.  ``interior``: the nodes leave-one-out
    holds out (:attr:`~dualest.rom.joint.TrainingNodes.interior`; a scalar p: all but the ends).
    :meth:`loo_ok`: whether every leave-one-out fit of a degree is determined.  On a tensor grid it is when
    the monomials of some component ``j`` with three or more values have exponents ``<= n_j - 2``: along each
    line of the grid in that direction the held-out node leaves at least ``n_j - 1`` values, so a fit that
    vanishes on the rest vanishes on every line, and then (the other exponents within their caps) everywhere.
    As scattered nodes may not have that structure, the monomials must also be no more than the ``q - 1`` nodes
    of the fit.  For a scalar p both say ``degree <= q - 2``."""

    def __init__(self, nodes: TrainingNodes):
        v = nodes.values if nodes.values.ndim == 2 else nodes.values[:, None]
        self.counts = [len(np.unique(v[:, j])) for j in range(v.shape[1])]
        self.caps = tuple(n - 1 for n in self.counts)
        self.interior = [int(i) for i in nodes.interior]
        self.q = len(v)

    def loo_ok(self, degree: int) -> bool:
        n_mono = int(np.prod([e + 1 for e in _capped(degree, self.caps)]))
        return n_mono <= self.q - 1 and any(n >= 3 and degree <= n - 2 for n in self.counts)


class LiftSystem:
    """The lift's least-squares data on the training trajectories, for the largest feature set
    (degree ``degree``, with the quadratic features if ``quadratic``): per trajectory the
    normal matrix, ``F^T R`` and sums, plus the snapshot moments the feature-error covariance
    needs.  Every smaller candidate is a slice of it, so :func:`fit_lift` forms the full-size
    products once for all degrees and for several feature covariances (rROM-KF's and apROM's).

    ``params`` holds one parameter per trajectory, ``(trajectories,)`` or a vector ``(trajectories, k)``, in
    any order, repeats allowed; the trajectories are kept sorted by parameter (stably; a vector
    lexicographically), ``params`` then being theirs, ``nodes`` the distinct values and ``groups`` the
    trajectories at each node (what leave-one-out leaves out together).  ``limits`` (:class:`DegreeLimits`)
    says which degrees the nodes determine."""

    def __init__(self, trajectories, params, U: np.ndarray, degree: int, quadratic: bool):
        Z = _check_training(trajectories, params)
        nodes = training_nodes(params)
        Z = Z[nodes.order]
        self.params = np.asarray(params, dtype=float)[nodes.order]
        self.nodes, self.groups = nodes.values, nodes.groups
        self.vector = self.nodes.ndim == 2
        self.limits = DegreeLimits(nodes)
        self.U = np.asarray(U, dtype=float)
        r = self.U.shape[1]
        self.r, self.degree, self.quadratic = r, int(degree), bool(quadratic)
        if self.vector:
            self.lo, self.hi = self.nodes.min(axis=0), self.nodes.max(axis=0)
        else:
            self.lo, self.hi = float(self.nodes[0]), float(self.nodes[-1])
        xs = [z @ self.U for z in Z]
        self.x_scale = float(np.sqrt(np.mean([np.mean(np.sum(x * x, axis=-1)) for x in xs]))) or 1.0
        shell = self.shell(np.zeros((0, Z.shape[2])), self.degree, self.quadratic)
        self.exponents = shell.exponents  # of the largest feature set (Lift.exponents)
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
            cs.append(shell.coordinates(p, (len(z),)))
        c, X = np.concatenate(cs), np.concatenate(xs)
        # E[phi_a phi_b] as the mean of the monomial of exponent a + b (phi_a phi_b, its powers formed as the
        # features form them: one power of each component's coordinate)
        powers = np.ascontiguousarray(monomials(c, [2 * e for e in self.exponents]).T)
        mom = np.array([np.mean(m) for m in powers]).reshape([2 * e + 1 for e in self.exponents])
        a = np.array(list(itertools.product(*[range(e + 1) for e in self.exponents])))  # monomials' exponents
        self.mc = mom[tuple(np.moveaxis(a[:, None, :] + a[None, :, :], -1, 0))]  # (n_mono, n_mono): E[phi_a phi_b]
        phi = monomials(c, self.exponents)
        self.mcx = np.stack([np.mean(phi[:, k][:, None] * X, axis=0) for k in range(len(a))])  # E[phi_a x]
        self.M = X.T @ X / len(X)  # E[x x^T]
        self._monomials = a
        self._cross = None

    def shell(self, B, degree, quadratic, loo=None, E=None, notes=()) -> Lift:
        return Lift(B, self.lo, self.hi, int(degree), bool(quadratic), self.x_scale, dict(loo or {}), E, tuple(notes),
                    self.limits.caps if self.vector else ())

    def columns(self, degree: int, quadratic: bool) -> np.ndarray:
        """The features of a lift of ``degree`` (and the quadratic ones if ``quadratic``) among the system's: each
        of its monomials' ``r + 1`` columns, in the lift's own order."""
        r1 = self.r + 1
        sub = self.shell(self.U[:0].T, degree, quadratic).exponents
        mono = [k for k, a in enumerate(self._monomials) if all(a_j <= e for a_j, e in zip(a, sub))]
        lin = (r1 * np.asarray(mono, dtype=int)[:, None] + np.arange(r1)).reshape(-1)
        if not quadratic:
            return lin
        nq = self.r * (self.r + 1) // 2
        return np.concatenate([lin, r1 * len(self._monomials) + np.arange(nq)])

    def error_moments(self, S: np.ndarray | None):
        """Mean ``mu`` and covariance ``C`` of the feature errors ``f(x + e) - f(x)``, averaged over
        the training snapshots, for ``e ~ N(0, S)`` independent of ``x`` (exact Gaussian moments):
        ``phi_a (x + e) - phi_a x = phi_a e``, so the linear blocks' covariances are ``E[phi_a phi_b] S``."""
        r, r1, n_mono = self.r, self.r + 1, len(self._monomials)
        nl = r1 * n_mono
        nf = nl + (r * (r + 1) // 2 if self.quadratic else 0)
        mu, C = np.zeros(nf), np.zeros((nf, nf))
        if S is None:
            return mu, C
        for m in range(n_mono):
            for k in range(n_mono):
                C[m * r1 : m * r1 + r, k * r1 : k * r1 + r] = self.mc[m, k] * S
        if self.quadratic:
            i, j = np.triu_indices(r)
            s, M = self.x_scale, self.M
            ix = np.ix_
            mu[nl:] = S[i, j] / s
            C[nl:, nl:] = (M[ix(i, i)] * S[ix(j, j)] + M[ix(i, j)] * S[ix(j, i)] + M[ix(j, i)] * S[ix(i, j)]
                           + M[ix(j, j)] * S[ix(i, i)] + S[ix(i, i)] * S[ix(j, j)] + S[ix(i, j)] * S[ix(j, i)]) / s**2
            for m in range(n_mono):  # Cov(phi_m e_k, e_i x_j + x_i e_j + e_i e_j)
                blk = (self.mcx[m][i][:, None] * S[j, :] + self.mcx[m][j][:, None] * S[i, :]) / s
                C[nl:, m * r1 : m * r1 + r] = blk
                C[m * r1 : m * r1 + r, nl:] = blk.T
        return mu, C

    def node_sums(self, k: int):
        """The normal matrix ``G``, ``F^T R``, ``|R|^2``, snapshot count and ``|Z|^2`` summed over node k's trajectories."""
        g = self.groups[k]
        return (sum(self.G[j] for j in g), sum(self.FtR[j] for j in g), sum(self.rr[j] for j in g),
                sum(self.n[j] for j in g), sum(self.zz[j] for j in g))

    def cross(self):
        """``T T^T``, ``T F_i^T`` and ``F_i F_i^T`` (``F_i = F^T R`` summed over node i's trajectories,
        ``T`` the sum over all): every full-size product leave-one-out needs, formed once."""
        if self._cross is None:
            T = sum(self.FtR)
            Fs = [self.node_sums(k)[1] for k in range(len(self.nodes))]
            self._cross = (T @ T.T, [T @ f.T for f in Fs], [f @ f.T for f in Fs])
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


def fit_lift(trajectories, params, U: np.ndarray | None = None, degree: int | LeaveOneOut = 1,
             feature_cov: np.ndarray | None = None, ridge: float = 1e-9,
             quadratic: bool | LeaveOneOut = False, denoise: bool = False, label: str = "lift") -> Lift:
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
    ignored).  ``degree=LeaveOneOut(grid)`` (default grid :data:`LIFT_DEGREES`) and/or
    ``quadratic=LeaveOneOut()`` choose the degree in p and whether to add the quadratic features by leave-one-parameter-out: for each interior
    node (distinct training parameter; for a vector parameter those :attr:`~dualest.rom.joint.TrainingNodes.interior`
    holds out), the lift fitted without any of its trajectories reconstructs
    them, and the expected relative MSE (pooled over the node's trajectories) is averaged over the
    nodes; degrees such a fit does not determine are skipped (:class:`DegreeLimits`: a scalar p, those
    that leave fewer than ``degree + 1`` distinct parameters); with no node to hold out (a scalar p with two
    distinct values) the degree is 0, as a lift in p is taken only where it beats the p-independent one held out,
    and ``Lift.notes`` says so.  The errors per candidate are in ``Lift.loo_errors``.  ``params`` holds one parameter per trajectory, ``(trajectories,)`` or a vector
    ``(trajectories, k)`` (any order; several trajectories may share one).  A degree chosen at the edge of its
    grid, or a degree or feature set weakly determined (:func:`dualest.choice.assess`), is noted in
    ``Lift.notes`` (each note starts with ``label``), for information: the grids are small and
    categorical, so they are not extended, and the default degrees are all a
    :class:`~dualest.tuning.Reconstruction` takes.

    For ``degree = 0``, no quadratic features and ``feature_cov = None`` every row of ``B`` is a
    multiple of the mean POD residual (:math:`U^T Z^T (I - U U^T) Z = 0` for the POD basis of the
    same snapshots): a p-independent linear map can only add a multiple of that one field; a
    p-dependent or quadratic one can do more.
    """
    for name, v in (("degree", degree), ("quadratic", quadratic)):
        if isinstance(v, str):
            raise ConfigError(f"lift {name} must be a value or a LeaveOneOut, got {v!r}")
    system = trajectories if isinstance(trajectories, LiftSystem) else None
    limits = system.limits if system is not None else DegreeLimits(training_nodes(params))
    q, folds = limits.q, limits.interior
    unchosen = False
    if isinstance(degree, LeaveOneOut):
        degs = [d for d in degree.candidates(LIFT_DEGREES) if limits.loo_ok(d)] if folds else []
        # a lift in p only where it beats the p-independent one held out: with nothing to hold out, degree 0
        unchosen = not degs
        degs = degs or [0]
    else:
        degs = [degree]
    top = max(limits.caps)  # a higher degree adds no monomial
    for d in degs:
        if not isinstance(d, (int, np.integer)) or not 0 <= d <= top:
            raise ConfigError(f"lift degree must be an integer in [0, {top}], got {d}")
    quads = [bool(v) for v in quadratic.candidates((False, True))] if isinstance(quadratic, LeaveOneOut) else [bool(quadratic)]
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
    if (isinstance(degree, LeaveOneOut) or isinstance(quadratic, LeaveOneOut)) and folds:
        TT, TF, FF = system.cross()
        for d, qd in cands:
            cols = system.columns(d, qd)
            ix = np.ix_(cols, cols)
            errs = []
            for i in folds:
                keep = [j for k, g in enumerate(system.groups) if k != i for j in g]  # trajectories
                G_i, _, rr_i, n_i, zz_i = system.node_sums(i)  # the held-out node, all its trajectories
                A, L = _solve_lift(system, keep, cols, mu, C, ridge)
                # B = A^-1 L K with K = T - F_i (rows cols); the held-out error is
                # ||R_i - F~_i B||^2 + N_i tr(B^T C B) = rr - 2 tr(B^T L F_i) + tr((G~_i + N_i C) B B^T)
                KK = TT[ix] - TF[i][ix] - TF[i][ix].T + FF[i][ix]
                KF = TF[i][ix] - FF[i][ix]  # K F_i^T
                Ainv_L = np.linalg.solve(A, L)
                BBt = Ainv_L @ KK @ Ainv_L.T
                BFt = Ainv_L @ KF @ L.T  # B (L F_i)^T
                Gt = _expected_normal(G_i[ix], n_i, mu[cols], C[ix], r)
                e = rr_i - 2.0 * np.trace(BFt) + np.sum(Gt * BBt)
                if denoise:  # + E||e + E^T f~||^2 with E fitted without node i
                    Cx = C[np.ix_(cols, rr_)]
                    Ei = -np.linalg.solve(A, sum(system.n[j] for j in keep) * Cx)
                    e += n_i * np.trace(S) + 2.0 * n_i * np.sum(Ei * Cx) + np.sum(Ei * (Gt @ Ei))
                errs.append(e / zz_i)
            loo[(d, qd)] = float(np.mean(errs))
        best = min(loo, key=loo.get)
    else:
        best = cands[0]
    verdicts = []
    if loo and len(degs) > 1:
        by_degree = {d: min(v for k, v in loo.items() if k[0] == d) for d in degs}
        fewer = (f"than the {q} training parameters" if len(limits.counts) == 1 else
                 f"distinct training values per component than {' x '.join(map(str, limits.counts))}")
        cut = (f"degrees above {max(degs)} need more {fewer}"
               if max(degree.candidates(LIFT_DEGREES)) > max(degs) and best[0] == max(degs) else "")
        # a note only: the default grid is every degree a Reconstruction takes, nothing beyond it to try
        verdicts.append(assess(f"{label} degree in p (leave-one-out reconstruction error)", by_degree, best[0],
                               detail=cut, warn_edge=False))
    if loo and len(quads) > 1:
        by_quad = {qd: min(v for k, v in loo.items() if k[1] == qd) for qd in quads}
        verdicts.append(assess(f"{label} quadratic features (leave-one-out reconstruction error)", by_quad, best[1],
                               ordered=False))
    notes = issue(verdicts)
    if unchosen:
        notes.append(f"{label} degree in p: 0 (p-independent), not chosen: no training parameter can be held out "
                     "(that needs three distinct training values or more)")
    cols = system.columns(*best)
    A, L = _solve_lift(system, range(len(system.n)), cols, mu, C, ridge)
    B = scipy.linalg.solve(A, L @ sum(f[cols] for f in system.FtR), assume_a="pos")
    E = -scipy.linalg.solve(A, sum(system.n) * C[np.ix_(cols, rr_)], assume_a="pos") if denoise else None
    return system.shell(B, best[0], best[1], loo, E, notes)
