"""The reconstruction lift of a vector parameter (`dualest.rom.fit_lift` with ``params (n, k)``), against oracles.

* one component given as a vector is the scalar lift exactly (B, degree, leave-one-out errors, reconstruction);
* snapshots whose residual outside span(U) is an exact tensor-product polynomial in (p1, p2) times ``[x; 1]``:
  the fitted lift recovers it between the nodes, the p-independent one cannot, leave-one-out picks the degree
  of the data, and a component with two values keeps its exponent at 1;
* the feature-error moments at two components against Monte Carlo (tolerance from the sample's own spread);
* a fitted vector model: lifts of degree >= 1 that survive the model file, finite lifted states from the
  batch estimate, the estimates' fields and the online step.
"""

import warnings

import numpy as np
import pytest

from dualest.choice import LeaveOneOut
from dualest.data import TrajectorySet
from dualest.errors import DataError, IdentifiabilityWarning
from dualest.rom import LiftSystem, fit_lift
from dualest.rom.joint import monomials
from _shared import feature_error_draws


def _coords(P, lo, hi):
    return (2 * P - lo - hi) / (hi - lo)


def _synthetic(P, exps, lo=None, hi=None, n=50, r=4, T=60, seed=0):
    """``z = U0 x + V sum_a phi_a(c(p)) M_a [x; 1]``, ``phi_a`` the tensor monomials with exponents ``<= exps``
    of the coordinates scaled on ``[lo, hi]`` (default: the range of ``P``): exactly a lift of those exponents."""
    P = np.asarray(P, dtype=float)
    lo = P.min(axis=0) if lo is None else lo
    hi = P.max(axis=0) if hi is None else hi
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.standard_normal((n, r + 3)))
    U0, V = Qm[:, :r], Qm[:, r:]
    n_mono = int(np.prod([e + 1 for e in exps]))
    M = 0.05 * rng.standard_normal((n_mono, 3, r + 1))
    t = np.arange(T) * 0.3
    Z = []
    for p in P:
        w = 1.0 + 0.02 * p.sum()
        # a mean (first mode) that is no polynomial in p, so the features c^m x_1 are not those of [x; 1]'s 1
        x = np.stack([10.0 + np.cos(0.37 * t + p.sum()), np.cos(w * t), np.sin(w * t), 0.5 * np.cos(2 * w * t)], 1)
        phi = monomials(_coords(p, lo, hi), exps)
        xt = np.c_[x, np.ones(T)]
        Z.append(x @ U0.T + xt @ np.tensordot(phi, M, axes=1).T @ V.T)
    return np.stack(Z), U0


def _rel_err(lift, Z, P, U):
    num = den = 0.0
    for z, p in zip(Z, P):
        x = z @ U
        num += np.sum((z - x @ U.T - lift.residual(x, p)) ** 2)
        den += np.sum(z**2)
    return num / den


def test_one_component_vector_is_the_scalar_lift():
    p = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    Z, U = _synthetic(p[:, None], (2,))
    S = 0.01 * np.eye(4) + 0.001
    for kw in (dict(degree=LeaveOneOut(), quadratic=LeaveOneOut(), feature_cov=S),
               dict(degree=LeaveOneOut(), feature_cov=S, denoise=True), dict(degree=5, ridge=1e-12)):
        a, b = fit_lift(Z, p, U, **kw), fit_lift(Z, p[:, None], U, **kw)
        assert (b.degree, b.quadratic) == (a.degree, a.quadratic) and b.loo_errors == a.loo_errors
        np.testing.assert_array_equal(b.B, a.B)
        if a.E is not None:
            np.testing.assert_array_equal(b.E, a.E)
        assert np.ndim(a.p_lo) == 0 and a.caps == () and b.p_lo.shape == (1,) and b.caps == (5,)
        x = Z[2] @ U
        np.testing.assert_array_equal(b.residual(x, np.array([2.5])), a.residual(x, 2.5))
        np.testing.assert_array_equal(b.reduced(x, np.array([[2.5]])), a.reduced(x, 2.5))
    lf = fit_lift(Z, p[:, None], U, LeaveOneOut(), ridge=1e-14)  # degree 2 data: 2 and 3 are both exact
    assert lf.degree >= 2 and lf.loo_errors[(1, False)] > 1e4 * lf.loo_errors[(2, False)]


G1, G2 = np.array([0.0, 1 / 3, 2 / 3, 1.0]), np.array([0.2, 0.3, 0.4, 0.5])
GRID = np.array([[a, b] for a in G1 for b in G2])
OFF = np.array([[0.1, 0.45], [0.5, 0.27], [0.9, 0.33], [0.6, 0.48]])  # off every grid line


def test_lift_recovers_a_tensor_polynomial_residual_between_the_nodes():
    Z, U = _synthetic(GRID, (2, 1))  # quadratic in p1, linear in p2
    lo, hi = GRID.min(0), GRID.max(0)
    lift = fit_lift(Z, GRID, U, LeaveOneOut(), ridge=1e-14)
    # a 4 x 4 grid determines degree <= 2 in every held-out fit (an interior node leaves 3 values on its lines)
    assert set(lift.loo_errors) == {(0, False), (1, False), (2, False)}
    assert lift.degree == 2 and min(lift.loo_errors[(d, False)] for d in (0, 1)) > 1e4 * lift.loo_errors[(2, False)]
    assert lift.caps == (3, 3) and lift.exponents == (2, 2)
    np.testing.assert_array_equal(lift.p_lo, lo)
    np.testing.assert_array_equal(lift.p_hi, hi)
    Zt, _ = _synthetic(OFF, (2, 1), lo, hi)  # the same system (seed) at parameters never seen
    x = np.concatenate([z @ U for z in Zt])
    pod = np.sum((np.concatenate(Zt) - x @ U.T) ** 2) / np.sum(Zt**2)
    assert pod > 1e-6
    assert _rel_err(lift, Zt, OFF, U) < 1e-12 * pod
    lift0 = fit_lift(Z, GRID, U, 0, ridge=1e-14)
    assert _rel_err(lift0, Zt, OFF, U) > 1e-3 * pod  # one field cannot follow p
    lift1 = fit_lift(Z, GRID, U, 1, ridge=1e-14)
    assert _rel_err(lift1, Zt, OFF, U) > 1e6 * _rel_err(lift, Zt, OFF, U)
    # the features read p per component: p of the wrong length is refused, a degree-0 lift never reads it
    with pytest.raises(DataError, match=r"\(\.\.\., 2\)"):
        lift.residual(x, 0.5)
    assert np.isfinite(lift0.residual(x, np.nan)).all()


def test_a_component_with_two_values_keeps_exponent_one():
    P = np.array([[a, b] for a in (0.0, 1.0) for b in G2])
    Z, U = _synthetic(P, (1, 2), seed=2)
    lift = fit_lift(Z, P, U, LeaveOneOut(), ridge=1e-14)
    assert lift.caps == (1, 3) and set(lift.loo_errors) == {(0, False), (1, False), (2, False)}
    assert lift.degree == 2 and lift.exponents == (1, 2)
    Pt = np.array([[0.3, 0.25], [0.8, 0.45]])
    Zt, _ = _synthetic(Pt, (1, 2), P.min(0), P.max(0), seed=2)
    x = np.concatenate([z @ U for z in Zt])
    pod = np.sum((np.concatenate(Zt) - x @ U.T) ** 2) / np.sum(Zt**2)
    assert _rel_err(lift, Zt, Pt, U) < 1e-12 * pod


def test_feature_error_moments_at_two_components_are_the_gaussian_ones():
    """LiftSystem.error_moments against Monte Carlo: the mean and covariance of f(x + e) - f(x) over the
    training snapshots, e ~ N(0, S), for the tensor monomials of a 3 x 3 grid (exponents up to 2 in each
    component) and the quadratic features.  Each entry's tolerance is 6 standard errors of its own estimate
    (the spread of the centred products over the draws), and the test rejects moments 5% off."""
    P = np.array([[a, b] for a in (0.0, 0.5, 1.0) for b in (0.2, 0.3, 0.4)])
    Z, U = _synthetic(P, (1, 1), r=4, T=12, seed=4)
    U = U[:, :3]  # three modes, so the residual and the quadratic features are not trivial
    system = LiftSystem(Z, P, U, 2, True)
    assert system.exponents == (2, 2) and system.mc.shape == (9, 9) and system.mcx.shape == (9, 3)
    rng = np.random.default_rng(6)
    Lh = rng.standard_normal((3, 3)) * 0.3
    S = Lh @ Lh.T + 0.05 * np.eye(3)
    mu, C = system.error_moments(S)
    d = feature_error_draws(system, Z, P, S, 1500, rng)
    n = len(d)
    mc_mu = d.mean(0)
    dc = d - mc_mu
    mc_C = dc.T @ dc / n
    se_mu = dc.std(0) / np.sqrt(n)
    se_C = np.sqrt(np.maximum((dc**2).T @ (dc**2) / n - mc_C**2, 0.0) / n)
    floor = 1e-12 * np.abs(C).max()

    def worst(mu_, C_):
        return max(np.max(np.abs(mu_ - mc_mu) / (se_mu + floor)), np.max(np.abs(C_ - mc_C) / (se_C + floor)))

    assert worst(mu, C) < 6.0
    lin = np.arange(9 * 4)
    off = C.copy()
    off[np.ix_(lin, lin)] *= 1.05
    assert worst(mu, off) > 6.0  # the test can tell
    np.testing.assert_array_equal(system.error_moments(None)[1], 0.0)


def _vector_train(seed=7, T=500):
    """A bilinear system in (a, b) on a 4 x 3 grid, states in a 3-D subspace plus a small residual along a fourth
    direction that depends on p and on the state (what a lift of degree >= 1 can represent)."""
    rng = np.random.default_rng(seed)
    B = [0.15 * rng.standard_normal((3, 3)) for _ in range(3)]
    grid = np.array([[a, b] for a in (0.0, 1 / 3, 2 / 3, 1.0) for b in (0.2, 0.3, 0.4)])
    Q = np.linalg.qr(rng.standard_normal((12, 4)))[0]

    def A(p):
        c = (2 * p - [0.0, 0.2] - [1.0, 0.4]) / ([1.0, 0.4] - np.array([0.0, 0.2]))
        return 0.55 * np.eye(3) + c[0] * B[0] + c[1] * B[1] + c[0] * c[1] * B[2]

    def run(p, n):
        x, z = 3.0 * rng.standard_normal(3), []
        for _ in range(n):
            x = A(p) @ x + 0.3 * rng.standard_normal(3)
            z.append(Q[:, :3] @ x + Q[:, 3] * 0.2 * (0.5 + p[0] - 2 * p[1]) * x[0])
        return np.array(z)

    train = TrajectorySet(np.stack([run(p, T) for p in grid]), grid, 0.1, param_names=("a", "b"))
    return train, run


def test_a_fitted_vector_model_lifts_saves_and_estimates(tmp_path):
    from dualest import online
    from dualest.estimates_io import estimates_dataset
    from dualest.model import fit, load
    from dualest.sensors import PointSensors

    train, run = _vector_train()
    sensors = PointSensors((0, 5, 9), 12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)
        model = fit(train, 3, sensors, 0.05, "recommended")
    lift = model.lifts["jkf"]
    assert model.lifts["rrom-kf"].degree == 0 and lift is model.lifts["known-p-kf"]
    assert lift.caps == (3, 2) and lift.p_lo.shape == (2,)
    assert set(lift.loo_errors) == {(d, q) for d in (0, 1, 2) for q in (False, True)}
    back = load(model.save(tmp_path / "m.h5"))
    for k in ("jkf", "rrom-kf"):
        a, b = model.lifts[k], back.lifts[k]
        assert (b.degree, b.quadratic, b.caps) == (a.degree, a.quadratic, a.caps)
        np.testing.assert_array_equal(b.p_lo, a.p_lo)
        np.testing.assert_array_equal(b.p_hi, a.p_hi)
    rng = np.random.default_rng(9)
    p_test = np.array([0.5, 0.33])
    z = run(p_test, 300)
    ys = (z[:, list(sensors.indices)] + 0.05 * rng.standard_normal((300, 3)))[None]
    est = back.run(ys, ["jkf", "mkf", "rrom-kf"], engine="jax")
    for k, e in est.items():
        x, p = np.asarray(e.x), np.asarray(e.p)
        full = back.reconstruct(k, x, p)
        assert full.shape == (1, 300, 12) and np.isfinite(full).all()
        np.testing.assert_array_equal(full, model.reconstruct(k, x, p))  # the file's lift is the model's
    x = z @ back.models.robust.U  # the exact coordinates: the lift adds what the three modes miss
    err_lift = np.sum((z - back.reconstruct("jkf", x, np.broadcast_to(p_test, (300, 2)))) ** 2)
    assert err_lift < 0.5 * np.sum((z - x @ back.models.robust.U.T) ** 2)
    ds = estimates_dataset(back, est, field_steps=(0, -1))
    assert np.isfinite(ds["field"].values).all()
    np.testing.assert_allclose(ds["field"].sel(estimator="jkf").values[0, -1],
                               back.reconstruct("jkf", est["jkf"].x[0, -1], est["jkf"].p[0, -1]), rtol=1e-12)
    spec = back.spec("jkf")
    state = online.init(spec, back.params.adaptive, engine="jax", p_model_var=back.params.p_model_var)
    for y in ys[0, :5]:
        state, e = online.step(state, y)
    assert np.shape(e.p) == (2,) and np.isfinite(back.reconstruct("jkf", e.x, e.p)).all()
