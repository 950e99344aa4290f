"""Can the sensors tell p apart?  A profile-likelihood diagnostic on the training data, before any estimation.

On data where the parameter barely changes what the sensors read (a system whose frequencies are set
by a forcing, a parameter acting where no sensor is), the adaptive filters still return a p, with a
small variance, and it is wrong.  :func:`profile` measures, for each interior training node
``p_i`` (a distinct training parameter with a neighbour on each side), how sharply the node's own
trajectories' simulated sensor readings pick out ``p_i``:

1. the *leave-one-parameter-out* polytopic model: the node operators fitted without any trajectory at
   ``p_i`` (joint fit: :func:`dualest.rom.fit_joint_operators` on the other trajectories with the model's
   degree, ridge and coordinate, evaluated at the other nodes, as
   :func:`dualest.selection.refit_by_filter` does; local DMD fit: the bank of the other nodes' operators),
   blended by the model's own weight function over the remaining nodes -- the model a test parameter
   between the nodes sees;
2. the Kalman filter with the estimators' ``Q``, ``H``, ``R`` and prior mean on that model at each ``p`` of
   a grid -- ``n_grid`` points per node gap over ``[p_{i-1}, p_{i+1}]``, plus every other node and
   midpoint between nodes, so that a distant competing maximum is seen -- run on the node's
   trajectories' noisy sensor readings (seeded, ``noise_std``);
3. its innovation log-likelihood over the second half of each run,
   ``sum_k -0.5 (nu_k^T S_k^-1 nu_k + log det S_k + m log 2 pi)``, summed over the node's trajectories
   (:func:`innovation_loglik`): the estimators' KF from their prior, batched over every fold and grid
   value, its gains frozen once the covariances have converged.

From each profile: the maximiser ``p_hat`` (parabolic refinement of the grid maximum), the 95 %
profile-likelihood interval (the hull of the ``p`` whose log-likelihood is within
:data:`CHI2_HALF_95` of the maximum, clipped to the grid), and the information per step: minus the
curvature at ``p_i`` over the steps summed (after ``n`` steps of readings the standard deviation of p
is about ``1 / sqrt(n I)``), taken over the node gaps (the second difference at ``p_{i-1}, p_i,
p_{i+1}``: with the paper's sharp softmax weights a finer stencil measures how steeply the weights
switch between the neighbours' operators, not what the readings carry).

The verdict: p is identifiable at ``p_i`` when the interval lies within ``p_i +- FRACTION s_i``,
``s_i = (p_{i+1} - p_{i-1}) / 2`` the local node spacing and :data:`FRACTION` = 0.25: the interval is
at most half a spacing wide and the maximiser is within a quarter spacing of ``p_i``, so the readings
put p nearer to ``p_i`` than to the midpoints towards its neighbours, by a margin.  Why the node
spacing, not the training range: the polytopic model resolves p only at the scale of its nodes
(between two nodes it is a blend of their operators), so what matters for the estimators is whether
the readings tell a node from its neighbours; a fraction of the range would be loose with many nodes
(a quarter of the range spans several of them) and harsh with three.  Why a quarter: on the paper's
Burgers data at its quick size (200 steps summed per node), the joint fit's widest interval reaches
0.16 spacings off its node; a half would pass an interval that touches the midpoints, i.e. readings
that cannot say which of two nodes' dynamics they show.  The verdict is for runs as long as the
training runs (their second halves); ``information_per_step`` scales it to other lengths.

Two ways to fail (:attr:`Identifiability.reasons`): a *flat* profile (the interval is wide: the
readings barely depend on p) and a *misplaced* maximiser (the interval is narrow but away from ``p_i``:
the held-out runs are best explained by the model at another p, so between the nodes the model's
dependence on p is off and the estimates would be biased).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .data import TrajectorySet
from .errors import DataError
from .estimators.params import FilterParams
from .rom import LinearInterpWeights, Models, SoftmaxWeights, fit_joint_operators
from .rom.joint import training_nodes
from .sensors import PointSensors, noisy_measurements

FRACTION = 0.25
"""p is identifiable at ``p_i`` when its 95 % interval lies within ``p_i +-`` this fraction of the local node
spacing ``(p_{i+1} - p_{i-1}) / 2`` (module docstring)."""

CHI2_HALF_95 = 0.5 * 3.841458820694124
"""Half the 95 % quantile of chi-square with one degree of freedom: the profile-likelihood drop of the 95 % interval."""

POINTS_PER_GAP = 8
"""Default grid points per node gap on each side of the held-out node (an even number: the midpoint is on it)."""

_SEED_STREAM = 104729  # the diagnostic's own noise stream, apart from refit_by_filter's


@dataclass(frozen=True)
class Identifiability:
    """The profile likelihood of p at each interior training node, and what it says (plain arrays and floats).

    ``nodes (k,)`` the interior nodes profiled; ``all_nodes (q,)`` every training node; ``spacing (k,)``
    the local node spacing ``(p_{i+1} - p_{i-1}) / 2`` (the verdict's scale); ``p_hat``, ``lower``,
    ``upper`` the maximiser and the 95 % interval; ``identifiable`` the verdict; ``information_per_step``
    minus the log-likelihood's second difference over the node gaps at ``p_i``, per step summed (``1/p^2``;
    not positive where the profile is not concave there); ``steps (k,)`` the steps summed at each node (second
    halves of its trajectories); ``grid``, ``loglik (k, g)`` the profiles; ``dt`` the time per step;
    ``fraction`` the verdict's :data:`FRACTION`.
    """

    nodes: np.ndarray
    all_nodes: np.ndarray
    spacing: np.ndarray
    p_hat: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    identifiable: np.ndarray
    information_per_step: np.ndarray
    steps: np.ndarray
    grid: np.ndarray
    loglik: np.ndarray
    dt: float = 1.0
    fraction: float = FRACTION

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "identifiable":
                object.__setattr__(self, f.name, np.asarray(v, dtype=bool))
            elif isinstance(f.default, float):
                object.__setattr__(self, f.name, float(v))
            else:
                object.__setattr__(self, f.name, np.asarray(v, dtype=float))

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def reach(self) -> np.ndarray:
        """How far the 95 % interval reaches from ``p_i``, in local node spacings (identifiable: <= ``fraction``)."""
        return np.maximum(self.nodes - self.lower, self.upper - self.nodes) / self.spacing

    @property
    def all_identifiable(self) -> bool:
        return bool(np.all(self.identifiable))

    def weak_ranges(self) -> list[tuple[float, float]]:
        """The parts of the training range where p is not identifiable, merged, in increasing order.

        A weak node ``p_i`` stands for its cell, from halfway to the node below to halfway to the node
        above; the first and last interior nodes' cells reach the ends of the range (an end node has
        no neighbour beyond it to be held out against, and its readings are told from the next node's
        no better than the next node's are told from it)."""
        q = self.all_nodes
        out: list[list[float]] = []
        for k, p in enumerate(self.nodes):
            if self.identifiable[k]:
                continue
            i = int(np.argmin(np.abs(q - p)))
            lo = q[0] if i == 1 else 0.5 * (q[i - 1] + q[i])
            hi = q[-1] if i == len(q) - 2 else 0.5 * (q[i] + q[i + 1])
            if out and lo <= out[-1][1]:
                out[-1][1] = max(out[-1][1], float(hi))
            else:
                out.append([float(lo), float(hi)])
        return [(a, b) for a, b in out]

    @property
    def reasons(self) -> list[str]:
        """Per node: ``"identifiable"``; ``"flat"``, the interval wider than the ``2 fraction`` spacings the verdict
        allows (the readings barely depend on p); or ``"misplaced"``, narrow but off ``p_i`` (the held-out runs are
        best explained by the model at another p: the model's dependence on p between the nodes is off, or too
        weak against its fitting errors)."""
        wide = self.width > 2 * self.fraction * self.spacing
        return ["identifiable" if ok else "flat" if w else "misplaced" for ok, w in zip(self.identifiable, wide)]

    def model_error_var(self) -> np.ndarray:
        """``(q,)`` per training node: the variance of the error in p that the model itself makes between the
        nodes, ``(p_hat_i - p_i)^2`` -- where the held-out runs at ``p_i`` are best explained by the model
        fitted without them -- at each interior node, an end node taking its neighbour's (it cannot be held
        out).  No amount of readings removes this error (it is the model's, not the noise's), so it adds to
        the filters' variance of p (:func:`model_error_variance`)."""
        # at the interior nodes their own value; np.interp holds the end values beyond them
        return np.interp(self.all_nodes, self.nodes, (self.p_hat - self.nodes) ** 2)

    def steps_to_std(self, std: float) -> np.ndarray:
        """Steps of readings after which p's standard deviation is about ``std`` at each node (inf without information)."""
        info = self.information_per_step
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(info > 0, 1.0 / (np.where(info > 0, info, 1.0) * std**2), np.inf)

    def summary(self) -> list[str]:
        """Short text lines: one per node, and the verdict."""
        lo, hi = float(self.all_nodes[0]), float(self.all_nodes[-1])
        std = 0.01 * (hi - lo)
        n = self.steps_to_std(std)
        lines = [f"identifiability of p (95% profile-likelihood intervals, each node held out; identifiable "
                 f"where the interval lies within p_i +- {self.fraction:g} node spacings):"]
        for k, p in enumerate(self.nodes):
            learn = (f"p to +-1% of the range in ~{n[k]:.3g} steps ({n[k] * self.dt:.3g} time units)"
                     if np.isfinite(n[k]) else "no curvature at p_i")
            lines.append(f"  p = {p:g}: p_hat {self.p_hat[k]:.4g}, 95% [{self.lower[k]:.4g}, {self.upper[k]:.4g}] "
                         f"(reaches {self.reach[k]:.2g} spacings off p_i); {learn}: "
                         + {"identifiable": "identifiable", "flat": "NOT identifiable (flat profile)",
                            "misplaced": "NOT identifiable (maximiser off p_i)"}[self.reasons[k]])
        weak = self.weak_ranges()
        lines.append("p is identifiable over the whole training range" if not weak else
                     "p is not identifiable for p in " + ", ".join(f"[{a:g}, {b:g}]" for a, b in weak))
        return lines

    def line(self) -> str:
        """One line for a log."""
        rel = self.reach
        head = (f"identifiability: p identifiable at all {len(self.nodes)} interior nodes" if self.all_identifiable
                else "identifiability: p NOT identifiable for p in "
                + ", ".join(f"[{a:g}, {b:g}]" for a, b in self.weak_ranges())
                + f" ({int(np.sum(~self.identifiable))} of {len(self.nodes)} interior nodes)")
        return head + (f"; the 95% intervals reach {np.min(rel):.2g}-{np.max(rel):.2g} node spacings off their node "
                       f"(identifiable: <= {self.fraction:g})")

    def warning_message(self) -> str:
        """What :func:`dualest.model.fit` warns with when p is not identifiable somewhere."""
        ranges = ", ".join(f"[{a:g}, {b:g}]" for a, b in self.weak_ranges())
        why = self.reasons
        flat = [f"{p:g} (95% interval [{a:.3g}, {b:.3g}])" for p, a, b, r
                in zip(self.nodes, self.lower, self.upper, why) if r == "flat"]
        off = [(p, h) for p, h, r in zip(self.nodes, self.p_hat, why) if r == "misplaced"]
        parts = []
        if flat:
            parts.append("the sensors barely see p there: held out, the training runs at p = " + ", ".join(flat)
                         + " are explained about as well by the model at any p of that interval (more or other "
                         "sensors, or longer runs, would help)")
        if off:
            parts.append("the model misplaces p there: held out, the training runs at p = "
                         + ", ".join(f"{p:g}" for p, _ in off) + " are best explained by the model at p = "
                         + ", ".join(f"{h:.3g}" for _, h in off) + (" respectively" if len(off) > 1 else "")
                         + ", so the estimates are confidently wrong between the nodes (the model's dependence on p "
                         "there is off, or too weak against its fitting errors: more training parameters, another "
                         "ROM fit, or more or other sensors would help)")
        return (f"the estimators' p is not trustworthy for p in {ranges}: " + "; ".join(parts)
                + " (profile likelihood of the known-p Kalman filter on the training runs' simulated sensor readings)")

    def to_dict(self) -> dict:
        """The verdicts as plain data (``Model.info``; the profiles themselves are left out)."""
        return {
            "nodes": self.nodes.tolist(),
            "p_hat": self.p_hat.tolist(),
            "interval_95": [[float(a), float(b)] for a, b in zip(self.lower, self.upper)],
            "identifiable": self.identifiable.tolist(),
            "reasons": self.reasons,
            "information_per_step": self.information_per_step.tolist(),
            "weak_ranges": [list(r) for r in self.weak_ranges()],
            "fraction_of_node_spacing": self.fraction,
        }


# --------------------------------------------------------------------------- the profile


def _grid(values: np.ndarray, i: int, n: int) -> np.ndarray:
    """``n`` points per gap over ``[p_{i-1}, p_{i+1}]`` (``p_i`` and the two midpoints on it), then every other
    node and midpoint between nodes outside it: the same number of points for every interior ``i``."""
    a, b, c = values[i - 1], values[i], values[i + 1]
    t = np.arange(n) / n
    local = np.concatenate([a + (b - a) * t, b + (c - b) * t, [c]])
    mids = 0.5 * (values[:-1] + values[1:])
    far = np.concatenate([values, mids])
    far = far[(far < a) | (far > c)]
    return np.sort(np.concatenate([local, far]))


def _weights(weights, ps: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """``w_j(clip(p))`` ``(len(ps), q)`` of :class:`~dualest.rom.SoftmaxWeights` or
    :class:`~dualest.rom.LinearInterpWeights` in NumPy (their definitions, tested equal to the JAX functions;
    an eager JAX call costs a second or two of compilation for every new number of nodes); any other
    weight function through :func:`dualest.estimators.params.polytopic_operator`'s JAX."""
    lo, hi = centers[0], centers[-1]
    p = np.clip(np.asarray(ps, dtype=float), lo, hi)
    a = float(getattr(weights, "power", 1.0))

    def rising(v):  # dualest.rom.coordinate._rising_power
        return v if a == 1.0 else (np.log(v) if a == 0.0 else np.sign(a) * v**a)

    gp, gc = rising(p), rising(centers)
    if isinstance(weights, SoftmaxWeights):
        span = hi - lo if a == 1.0 else gc[-1] - gc[0]
        logits = 1.0 / (weights.eps + np.abs(gp[:, None] - gc[None, :]) / span)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)
    if isinstance(weights, LinearInterpWeights):
        return np.stack([np.interp(gp, gc, row) for row in np.eye(len(centers))], axis=1)
    import jax

    return np.asarray(jax.vmap(lambda v: weights(v, jax.numpy.asarray(centers), hi - lo))(jax.numpy.asarray(p)))


def _operators_at(ops: np.ndarray, centers: np.ndarray, weights, ps: np.ndarray) -> np.ndarray:
    """``A(p) = sum_j w_j(clip(p)) A_j`` at each ``p`` of ``ps`` (what the filters run on, as
    :func:`dualest.estimators.params.polytopic_operator`)."""
    return np.einsum("gj,jrs->grs", _weights(weights, ps, np.asarray(centers, dtype=float)), ops)


def innovation_loglik(A, prior, ys, k0: int = 0, tol: float = 1e-10) -> np.ndarray:
    """The Kalman filter's innovation log-likelihood on each run ``b``: ``A (B, r, r)`` its model, ``prior`` a
    :class:`~dualest.estimators.params.KFParams` or :class:`~dualest.estimators.params.AdaptiveParams` whose
    ``Q``, ``H``, ``R``, ``m0``, ``P0`` every run shares, ``ys (B, T, m)`` complete readings.  Returns ``(B,)``
    the sums over the steps ``k >= k0`` of ``-0.5 (nu_k^T S_k^-1 nu_k + log det S_k + m log 2 pi)`` (``-inf``
    where not finite).

    The filter is the estimators' KF (the same predict/update steps, from ``N(m0, P0)``), batched: runs that
    share a model share its covariances, and once every model's covariance has converged (relative change
    below ``tol`` in a step) the gains are frozen, so that the rest is one matrix-vector product per step for
    all runs together.  (Starting from a steady-state covariance instead is wrong where ``Q`` is small and
    the dynamics are nearly neutral: the filter then never forgets its prior mean, and the profile measures
    that, not p.)"""
    A = np.asarray(A, dtype=float)
    ys = np.asarray(ys, dtype=float)
    if np.isnan(ys).any():
        raise DataError("innovation_loglik needs complete readings (no NaN)")
    Q, H, R, m0, P0 = (np.asarray(v, dtype=float) for v in (prior.Q, prior.H, prior.R, prior.m0, prior.P0))
    B, T, m = ys.shape
    r = A.shape[-1]
    uniq, of = np.unique(A.reshape(B, -1), axis=0, return_inverse=True)
    Au, of = uniq.reshape(-1, r, r), of.reshape(-1)
    AuT = np.swapaxes(Au, 1, 2)
    eye = np.eye(r)
    P = np.broadcast_to(P0, (len(Au), r, r)).copy()
    x = np.broadcast_to(m0, (B, r)).copy()
    ll = np.zeros(B)
    Ab = Au[of]
    settled = False
    with np.errstate(all="ignore"):
        for k in range(T):
            if not settled:
                Pp = Au @ P @ AuT + Q
                Pp = 0.5 * (Pp + np.swapaxes(Pp, 1, 2))
                S = H @ Pp @ H.T + R
                Sinv = np.linalg.inv(S)
                logdet = np.linalg.slogdet(S)[1]
                K = Pp @ H.T @ Sinv
                IKH = eye - K @ H
                Pn = IKH @ Pp @ np.swapaxes(IKH, 1, 2) + K @ R @ np.swapaxes(K, 1, 2)  # Joseph form
                Pn = 0.5 * (Pn + np.swapaxes(Pn, 1, 2))
                change = np.max(np.abs(Pn - P), axis=(1, 2)) / np.max(np.abs(Pn), axis=(1, 2))
                settled = bool(np.all(change < tol))
                P = Pn
                Sinv_b, logdet_b, K_b = Sinv[of], logdet[of], K[of]
            x = np.einsum("bij,bj->bi", Ab, x)
            nu = ys[:, k] - x @ H.T
            if k >= k0:
                ll -= 0.5 * (np.einsum("bi,bij,bj->b", nu, Sinv_b, nu) + logdet_b)
            x += np.einsum("bij,bj->bi", K_b, nu)
        ll -= 0.5 * (T - k0) * m * np.log(2 * np.pi)
    return np.where(np.isfinite(ll), ll, -np.inf)


def _refine(grid: np.ndarray, ll: np.ndarray):
    """Maximiser, maximum and 95 % interval of one profile: the maximum on the parabola through the grid's top three
    points where that raises it by less than the interval's drop, else the grid's; each end of the interval where
    the parabola through the two grid points around it and the next one inwards crosses the threshold."""
    ok = np.isfinite(ll)
    if not ok.any():
        return float("nan"), float("nan"), float(grid[0]), float(grid[-1])
    ll = np.where(ok, ll, -np.inf)
    j = int(np.argmax(ll))
    p_hat, top = float(grid[j]), float(ll[j])
    par = None
    if 0 < j < len(grid) - 1 and np.isfinite(ll[j - 1]) and np.isfinite(ll[j + 1]):
        c2, c1, c0 = np.polyfit(grid[j - 1 : j + 2] - grid[j], ll[j - 1 : j + 2], 2)
        v = float(np.clip(-c1 / (2 * c2), grid[j - 1] - grid[j], grid[j + 1] - grid[j])) if c2 < 0 else 0.0
        # trusted as a small correction only: a parabola through a cliff (a kinked profile) overshoots, and a
        # top raised above the grid by more than the interval's drop would shrink the interval to nothing
        if c2 < 0 and c1 * v + c2 * v * v <= CHI2_HALF_95:
            par = (c2, c1, c0, grid[j])
            p_hat, top = float(grid[j] + v), float(c0 + c1 * v + c2 * v * v)
    thr = top - CHI2_HALF_95
    inside = np.flatnonzero(ll >= thr)

    def crossing(k_in, k_out):
        """Where the profile crosses ``thr`` between grid points ``k_in`` (above) and ``k_out`` (below): on the parabola
        through them and the next point inwards (outwards at the grid's end; the top's parabola next to the
        maximum), else linearly."""
        if not np.isfinite(ll[k_out]):
            return float(grid[k_in])
        d = k_in - k_out
        third = k_in + d if 0 <= k_in + d < len(grid) else k_out - d  # inwards, or at the grid's end outwards
        if par is not None and {k_in, k_out} <= {j - 1, j, j + 1}:
            quad = par
        elif 0 <= third < len(grid) and np.isfinite(ll[third]):
            ks = [k_out, k_in, third]
            quad = (*np.polyfit(grid[ks] - grid[k_in], ll[ks], 2), grid[k_in])
        else:
            quad = None
        lo_, hi_ = sorted((grid[k_in], grid[k_out]))
        if quad is not None and quad[0] != 0:
            c2, c1, c0, x0 = quad
            disc = c1 * c1 - 4 * c2 * (c0 - thr)
            if disc >= 0:
                roots = x0 + (-c1 + np.array([1.0, -1.0]) * np.sqrt(disc)) / (2 * c2)
                r = [float(x) for x in roots if lo_ <= x <= hi_]
                if r:
                    return r[0] if len(r) == 1 else (min(r) if grid[k_out] < grid[k_in] else max(r))
        f = (ll[k_in] - thr) / (ll[k_in] - ll[k_out])
        return float(grid[k_in] + f * (grid[k_out] - grid[k_in]))

    a, b = int(inside[0]), int(inside[-1])
    lower = float(grid[0]) if a == 0 else crossing(a, a - 1)
    upper = float(grid[-1]) if b == len(grid) - 1 else crossing(b, b + 1)
    return p_hat, top, min(lower, p_hat), max(upper, p_hat)


def profile(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams, noise_std: float,
            seed: int = 0, n_grid: int = POINTS_PER_GAP) -> Identifiability:
    """The profile likelihood of p at each interior training node (module docstring); needs three or more
    distinct training parameters.  ``n_grid``: grid points per node gap around the held-out node (even)."""
    if not (isinstance(n_grid, (int, np.integer)) and n_grid >= 2 and n_grid % 2 == 0):
        raise DataError(f"n_grid must be an even integer >= 2, got {n_grid!r}")
    poly = models.polytopic
    info = dict(poly.fit_info or {})
    nodes = training_nodes(train.params)
    values = nodes.values
    q = len(values)
    if q < 3:
        raise DataError("the identifiability profile needs at least three distinct training parameters")
    if not np.array_equal(values, np.asarray(poly.params, dtype=float)):
        raise DataError(f"the training parameters {values.tolist()} are not the model's nodes "
                        f"{np.asarray(poly.params).tolist()}")
    Z = train.snapshots[nodes.order]
    params = np.asarray(train.params, dtype=float)[nodes.order]
    rng = np.random.default_rng([seed, _SEED_STREAM])
    ys = [sensors.observe(z) + noise_std * rng.standard_normal((len(z), sensors.n_meas)) for z in Z]
    joint = info.get("local_fit") == "joint"
    xs = [z @ models.robust.U for z in Z] if joint else None
    ad = fp.adaptive
    folds = list(range(1, q - 1))
    grids, As = [], []
    for i in folds:
        keep = np.flatnonzero(np.arange(q) != i)
        if joint:
            tr = np.flatnonzero(nodes.index != i)
            ops, _ = fit_joint_operators([xs[j] for j in tr], params[tr], int(info["degree"]), float(info["ridge"]),
                                         at=values[keep], power=poly.power)
        else:
            ops = np.asarray(poly.operators)[keep]
        g = _grid(values, i, int(n_grid))
        grids.append(g)
        As.append(_operators_at(np.asarray(ops, dtype=float), values[keep], poly.weights, g))
    grid = np.stack(grids)  # (folds, g)
    A = np.stack(As)  # (folds, g, r, r)
    nf, ng = grid.shape
    T = train.n_time
    k0 = T // 2
    # one batch: every (fold, trajectory at its node, grid value)
    runs = [(f, j, g) for f, i in enumerate(folds) for j in nodes.groups[i] for g in range(ng)]
    ll = innovation_loglik(np.stack([A[f, g] for f, _, g in runs]), ad, np.stack([ys[j] for _, j, _ in runs]), k0)
    loglik = np.zeros((nf, ng))
    for (f, _, g), v in zip(runs, ll):
        loglik[f, g] += v
    steps = np.array([(T - k0) * len(nodes.groups[i]) for i in folds], dtype=float)
    loglik[~np.isfinite(loglik)] = -np.inf  # a filter that diverged explains nothing
    p_hat, lower, upper, curv = (np.zeros(nf) for _ in range(4))
    for f, i in enumerate(folds):
        p_hat[f], _, lower[f], upper[f] = _refine(grid[f], loglik[f])
        # the second difference over the node gaps, p_{i-1}, p_i, p_{i+1} (all on the grid): a finer stencil
        # would measure how sharply the weight function blends the neighbours' operators, not the data
        x0, x1, x2 = values[i - 1 : i + 2]
        l0, l1, l2 = (loglik[f, int(np.flatnonzero(grid[f] == x)[0])] for x in (x0, x1, x2))
        with np.errstate(all="ignore"):
            curv[f] = 2.0 * ((l2 - l1) / (x2 - x1) - (l1 - l0) / (x1 - x0)) / (x2 - x0)
    inner = values[1:-1]
    spacing = 0.5 * (values[2:] - values[:-2])
    tol = FRACTION * spacing
    identifiable = (lower >= inner - tol) & (upper <= inner + tol)
    info_step = np.where(np.isfinite(curv), -curv / steps, np.nan)
    return Identifiability(nodes=inner, all_nodes=values, spacing=spacing, p_hat=p_hat, lower=lower, upper=upper,
                           identifiable=identifiable, information_per_step=info_step, steps=steps, grid=grid,
                           loglik=loglik, dt=float(train.dt))


# ------------------------------------------------------------------ per component (a vector parameter)


def negative_loglik(ad, weights):
    """``nll(p, ys)``: minus the innovation log-likelihood of the known-p KF on the polytopic model ``ad`` (an
    :class:`~dualest.estimators.params.AdaptiveParams`, scalar or vector p) over one run's readings ``ys (T, m)``,
    without the constant ``m log 2 pi`` terms (JAX, differentiable in p; :func:`innovation_loglik` is the
    batched NumPy one, tested equal)."""
    import jax
    import jax.numpy as jnp

    from .estimators.jax_engine import _mask
    from .estimators.params import polytopic_operator
    from .filters.kalman import Gaussian, kf_predict, kf_update

    def nll(p, ys):
        A = polytopic_operator(ad, weights, p)

        def body(carry, y):
            y, mask = _mask(y)
            post, info = kf_update(kf_predict(carry, A, ad.Q), y, ad.H, ad.R, mask)
            logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(jnp.linalg.cholesky(info.innovation_cov))))
            return post, 0.5 * (info.nis + logdet)

        return jnp.sum(jax.lax.scan(body, Gaussian(ad.m0, ad.P0), ys)[1])

    return nll


def fisher_information(ad, weights, p_true, ys) -> np.ndarray:
    """``(runs, d, d)`` observed Fisher information of p in each run: the Hessian of the known-p KF's negative
    log-likelihood at the true p (``p_true (runs, d)``, ``ys (runs, time, m)``).  Its inverse bounds the
    covariance of any unbiased estimate of p from those readings (Cramér-Rao) on the model: which components the
    sensors can tell apart (:func:`component_identifiability`), for a vector parameter."""
    import jax

    nll = negative_loglik(ad, weights)
    hess = jax.jit(jax.vmap(jax.hessian(nll), in_axes=(0, 0)))
    return np.asarray(hess(jax.numpy.asarray(p_true, dtype=float), jax.numpy.asarray(ys)))


def component_identifiability(info: np.ndarray, p_range) -> dict:
    """Per component, from Fisher informations ``(runs, d, d)``: the Cramér-Rao standard deviation in units of
    the component's range (median over runs) and the correlation of the two components' errors it implies."""
    cov = _floored_inverse(info)
    std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2)) / np.asarray(p_range)
    corr = cov[:, 0, 1] / np.sqrt(cov[:, 0, 0] * cov[:, 1, 1])
    return {"crb_std_over_range": np.median(std, axis=0).tolist(), "correlation": float(np.median(corr))}


def _floored_inverse(info: np.ndarray) -> np.ndarray:
    """The inverses of Fisher informations ``(runs, d, d)``; a direction the readings do not inform at all (an
    eigenvalue below 1e-12 of the largest, or negative) gets that floor, so that its component's bound comes out
    huge rather than a failed inverse."""
    w, V = np.linalg.eigh(np.asarray(info, dtype=float))
    w = np.maximum(w, 1e-12 * np.max(np.abs(w), axis=-1, keepdims=True))
    return (V / w[..., None, :]) @ np.swapaxes(V, -1, -2)


def component_verdict(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams,
                      noise_std: float, seed: int = 0) -> dict:
    """Which components of a vector parameter the sensors can tell apart, on the training data: the Fisher
    information of :func:`fisher_information` on each training trajectory's simulated readings (seeded,
    ``noise_std``) at its own node, and per component the median Cramér-Rao std over the trajectories.  A
    component is identifiable when that std is at most :data:`FRACTION` of its node spacing (the readings tell
    a node from its neighbours along it, as the one-parameter profile asks).  Returns
    ``{"crb_std": [...], "spacing": [...], "identifiable": [...], "correlation": median}``."""
    ys = noisy_measurements(train.snapshots, sensors, noise_std, np.random.SeedSequence([seed, 17]))
    info = fisher_information(fp.adaptive, models.polytopic.weights, train.params, ys)
    cov = _floored_inverse(info)
    std = np.median(np.sqrt(np.abs(np.diagonal(cov, axis1=1, axis2=2))), axis=0)
    nodes = np.asarray(models.polytopic.params, dtype=float)
    spacing = np.array([np.median(np.diff(np.unique(nodes[:, j]))) for j in range(nodes.shape[1])])
    d = nodes.shape[1]
    corr = [cov[:, i, j] / np.sqrt(cov[:, i, i] * cov[:, j, j]) for i in range(d) for j in range(i + 1, d)]
    return {"crb_std": std.tolist(), "spacing": spacing.tolist(),
            "identifiable": [bool(s <= FRACTION * h) for s, h in zip(std, spacing)],
            "correlation": float(np.median(np.concatenate(corr))) if corr else None}


def _second_half_nll(ad, weights, k0: int):
    """``nll(u, operators, ys)``: minus the known-p KF's innovation log-likelihood over the steps ``k >= k0`` of one
    run ``ys (T, m)`` (without the ``m log 2 pi`` terms), on the polytopic model of node ``operators`` with ``ad``'s
    nodes, ``Q``, ``H``, ``R`` and prior, at ``p = lo + u (hi - lo)`` (``u`` in the unit box: the optimiser's
    scale).  What :func:`innovation_loglik` sums, in JAX, differentiable in ``u``."""
    import jax
    import jax.numpy as jnp

    from .estimators.jax_engine import _mask
    from .estimators.params import p_bounds, polytopic_operator
    from .filters.kalman import Gaussian, kf_predict, kf_update

    lo, hi = (jnp.asarray(v, dtype=float) for v in p_bounds(ad))

    def nll(u, operators, ys):
        A = polytopic_operator(ad._replace(operators=operators), weights, lo + u * (hi - lo))
        steps = jnp.arange(ys.shape[0]) >= k0

        def body(carry, inp):
            y, use = inp
            y, mask = _mask(y)
            post, info = kf_update(kf_predict(carry, A, ad.Q), y, ad.H, ad.R, mask)
            logdet = 2.0 * jnp.sum(jnp.log(jnp.diag(jnp.linalg.cholesky(info.innovation_cov))))
            return post, jnp.where(use, 0.5 * (info.nis + logdet), 0.0)

        return jnp.sum(jax.lax.scan(body, Gaussian(ad.m0, ad.P0), (ys, steps))[1])

    return nll


def vector_model_error(models: Models, train: TrajectorySet, sensors: PointSensors, fp: FilterParams,
                       noise_std: float, seed: int = 0) -> dict:
    """The model's own error in each component of a vector parameter at each training node: the natural
    generalisation of :meth:`Identifiability.model_error_var` (a scalar p's), for :func:`dualest.model.fit`.

    For each node that leave-one-out holds out (:attr:`dualest.rom.joint.TrainingNodes.interior`, as
    :func:`dualest.selection.refit_by_filter` and the one-step ridge do), the joint fit without any trajectory at
    that node (the model's degree, ridge and coordinate), evaluated at every node (the held-out one included:
    the model's prediction there) and blended by the model's weights (degree one with multilinear weights:
    exactly the left-out fit's bilinear ``A(p)``, a smooth function of p); the known-p KF with the estimators'
    ``Q``, ``H``, ``R`` and prior on that model, run on the node's trajectories' simulated readings (seeded,
    ``noise_std``, the scalar profile's noise stream); ``p_hat`` the minimiser over the training box of minus its
    innovation log-likelihood over the second half of each run, summed over the node's trajectories (the best of
    a grid of :data:`POINTS_PER_GAP` points per gap of each component, refined by Nelder-Mead in the box).  The model's error variance there is ``(p_hat - p_i)^2`` per
    component; a node that is not held out (an end of a component, or any node along a component with two
    values) takes that of the nearest held-out node (distances in units of each component's range: for d = 1
    this is what ``np.interp`` does at the end nodes).

    As for a scalar p this is the error the model makes a node spacing away from its data (the left-out fit spans
    twice the spacing the full model interpolates over), so it errs on the side of wider intervals.  Needs the
    joint fit (the local DMD bank without a node is not a tensor grid for multilinear weights).  Returns
    ``{"var": (q, d), "held_out": (k,) node indices, "p_hat": (k, d), "seconds": float}``."""
    import time

    import jax
    import jax.numpy as jnp
    import scipy.optimize

    from .estimators.params import blend_weights

    t0 = time.perf_counter()
    poly = models.polytopic
    info = dict(poly.fit_info or {})
    if info.get("local_fit") != "joint":
        raise DataError("the model's error in a vector parameter is measured for the joint fit only "
                        "(RomChoice(local_fit='joint'))")
    nodes = training_nodes(train.params)
    values = nodes.values
    if values.ndim != 2:
        raise DataError("vector_model_error is for a vector parameter; a scalar one: profile(...).model_error_var()")
    if not np.array_equal(values, np.asarray(poly.params, dtype=float)):
        raise DataError("the training parameters are not the model's nodes")
    folds = [int(i) for i in nodes.interior]
    if not folds:
        raise DataError("the model's error in p needs a node to hold out (three values of a component)")
    Z = train.snapshots[nodes.order]
    params = np.asarray(train.params, dtype=float)[nodes.order]
    rng = np.random.default_rng([seed, _SEED_STREAM])
    ys = [sensors.observe(z) + noise_std * rng.standard_normal((len(z), sensors.n_meas)) for z in Z]
    xs = [z @ models.robust.U for z in Z]
    ad = fp.adaptive
    lo, hi = values.min(axis=0), values.max(axis=0)
    k0 = train.n_time // 2
    nll = _second_half_nll(ad, poly.weights, k0)
    total = jax.jit(lambda u, ops, Y: jnp.sum(jax.vmap(nll, in_axes=(None, None, 0))(u, ops, Y)))
    p_hat = np.zeros((len(folds), values.shape[1]))
    for f, i in enumerate(folds):
        tr = np.flatnonzero(nodes.index != i)
        ops, _ = fit_joint_operators([xs[j] for j in tr], params[tr], int(info["degree"]), float(info["ridge"]),
                                     at=values, power=poly.power)
        ops = jnp.asarray(ops)
        Y = jnp.asarray(np.stack([ys[j] for j in nodes.groups[i]]))
        # a grid over the box first (POINTS_PER_GAP points per gap of each component, as the scalar profile's
        # around its node): the likelihood is far from quadratic (a local search from the node can stall)
        axes = [np.unique(np.concatenate([a + (b - a) * np.arange(POINTS_PER_GAP) / POINTS_PER_GAP
                                          for a, b in zip(ax[:-1], ax[1:])] + [ax[-1:]]))
                for ax in (np.unique(values[:, j]) for j in range(values.shape[1]))]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, values.shape[1])
        A_grid = np.einsum("gq,qrs->grs", blend_weights(grid, values, poly.weights), np.asarray(ops))
        group = nodes.groups[i]
        ll = innovation_loglik(np.repeat(A_grid, len(group), axis=0), ad,
                               np.tile(np.stack([ys[j] for j in group]), (len(grid), 1, 1)), k0)
        ll = ll.reshape(len(grid), len(group)).sum(axis=1)
        u0 = (grid[int(np.argmax(ll))] - lo) / (hi - lo)

        def fun(u):
            v = float(total(jnp.asarray(u), ops, Y))
            return v if np.isfinite(v) else 1e300

        # derivative-free (the weights' hat functions have kinks at the grid lines, where JAX's one-sided
        # derivatives need not agree with the function), from a simplex of one grid step per component
        step = np.array([1.0 / (len(ax) - 1) for ax in axes])
        simplex = np.vstack([u0, u0 + np.diag(np.where(u0 + step <= 1.0, step, -step))])
        res = scipy.optimize.minimize(fun, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * len(u0),
                                      options={"initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-6,
                                               "maxiter": 400})
        u = res.x if res.fun <= fun(u0) else u0  # kept only where it improves on the grid's best
        p_hat[f] = lo + u * (hi - lo)
    var_held = (p_hat - values[folds]) ** 2
    scaled = (values - lo) / (hi - lo)
    nearest = np.argmin(np.sum((scaled[:, None, :] - scaled[folds][None]) ** 2, axis=-1), axis=1)
    return {"var": var_held[nearest], "held_out": np.asarray(folds), "p_hat": p_hat,
            "seconds": time.perf_counter() - t0}
