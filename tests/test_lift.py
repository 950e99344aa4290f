"""The reconstruction lift (`dualest.rom.fit_lift`, `Reconstruction("lifted")`) and the
training-mean state prior (`StatePrior("training-mean")`)."""

import numpy as np
import pytest

from dualest import pipeline, selection
from dualest.choice import LeaveOneOut
from dualest.evaluate import metrics
from dualest.evaluate.scoring import reconstruct, state_errors
from dualest.filters.riccati import steady_state_cov
from dualest.rom import LinearInterpWeights, fit_models
from dualest.tuning import Reconstruction, StatePrior, Tuning
from dualest.errors import ConfigError, DataError
from dualest.rom import Lift, fit_lift, fit_pod
from _shared import feature_error_draws


def _synthetic(params, n=60, r=4, T=80, seed=0, basis=False, quadratic=0.0):
    """z = U0 x + V (M0 + c(p) M1) [x; 1]: the part outside span(U0) is exactly a lift of degree 1."""
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.standard_normal((n, r + 3)))
    U0, V = Qm[:, :r], Qm[:, r:]
    M0, M1 = 0.05 * rng.standard_normal((3, r + 1)), 0.05 * rng.standard_normal((3, r + 1))
    lo, hi = params[0], params[-1]
    Z = []
    for p in params:
        t = np.arange(T) * 0.3
        w = 1.0 + 0.02 * p
        x = np.stack([np.full(T, 10.0), np.cos(w * t), np.sin(w * t), 0.5 * np.cos(2 * w * t)], 1) * (1 + 0.01 * p)
        c = (2 * p - lo - hi) / (hi - lo)
        xt = np.c_[x, np.ones(T)]
        Z.append(x @ U0.T + xt @ (M0 + c * M1 + quadratic * c**2 * M1[::-1]).T @ V.T)
    return (np.stack(Z), U0) if basis else np.stack(Z)


def test_degree0_lift_only_adds_the_mean_residual():
    params = np.array([1.0, 2.0, 3.0, 4.0])
    Z = _synthetic(params)
    Zf = Z.reshape(-1, Z.shape[2])
    U = np.linalg.svd(Zf, full_matrices=False)[2][:4].T  # POD of exactly the snapshots fitted
    lift = fit_lift(Z, params, U, 0, ridge=1e-12)
    # U^T Z^T (I - U U^T) Z = 0, so B = G^-1 F^T R has every row a multiple of the mean POD
    # residual: a p-independent linear lift can only add a multiple of that one field
    rbar = (Zf - Zf @ U @ U.T).mean(0)
    out = lift.residual(Zf @ U, np.nan)
    along = np.outer(out @ rbar, rbar) / (rbar @ rbar)
    np.testing.assert_allclose(out, along, atol=1e-8 * np.abs(out).max())
    np.testing.assert_allclose(lift.B @ U, 0.0, atol=1e-10 * np.abs(lift.B).max() + 1e-14)


def test_degree1_lift_recovers_a_parametric_residual_between_the_nodes():
    params = np.array([1.0, 2.0, 3.0, 4.0])
    Z, U = _synthetic(params, basis=True)  # the lift works on any orthonormal basis
    lift = fit_lift(Z, params, U, 1, ridge=1e-14)
    # a parameter between the nodes, never seen in the fit
    zt = _synthetic(np.array([1.0, 1.6, 4.0]))[1]
    x = zt @ U
    pod = metrics.relative_mse(zt, x, U)
    lifted = np.sum((zt - x @ U.T - lift.residual(x, 1.6)) ** 2, -1) / np.sum(zt**2, -1)
    assert pod.mean() > 1e-6
    assert lifted.mean() < 1e-10 * pod.mean()
    # the p-independent lift cannot do this
    lift0 = fit_lift(Z, params, U, 0, ridge=1e-12)
    lifted0 = np.sum((zt - x @ U.T - lift0.residual(x, np.nan)) ** 2, -1) / np.sum(zt**2, -1)
    assert lifted0.mean() > 1e4 * lifted.mean()


def test_leave_one_out_picks_the_degree_of_the_data():
    params = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    Z, U = _synthetic(params, basis=True, quadratic=1.0)
    lift = fit_lift(Z, params, U, LeaveOneOut(), ridge=1e-14)
    assert set(lift.loo_errors) == {(0, False), (1, False), (2, False), (3, False)}
    assert lift.degree in (2, 3) and lift.loo_errors[(1, False)] > 100 * lift.loo_errors[(2, False)]
    Z1, _ = _synthetic(params, basis=True)
    assert fit_lift(Z1, params, U, LeaveOneOut(), ridge=1e-14).loo_errors[(1, False)] < 1e-12
    # three parameters: one interior point leaves two nodes, so only degrees 0 and 1 can be cross-validated
    assert set(fit_lift(Z[:3], params[:3], U, LeaveOneOut()).loo_errors) == {(0, False), (1, False)}
    # two parameters: nothing to hold out, so no lift in p (degree 0), and a note says it was not chosen
    two = fit_lift(Z[:2], params[:2], U, LeaveOneOut())
    assert two.degree == 0 and two.loo_errors == {}
    assert any("not chosen" in n for n in two.notes), two.notes
    with pytest.raises(ConfigError, match="LeaveOneOut"):
        fit_lift(Z, params, U, "best")


def test_feature_error_covariance_shrinks_the_map_and_is_the_expected_error():
    params = np.array([1.0, 2.0, 3.0, 4.0])
    Z = _synthetic(params)
    U = fit_pod(Z, 4).U
    norms = [np.linalg.norm(fit_lift(Z, params, U, 1, s * np.eye(4)).B[:4]) for s in (0.0, 1e-3, 1e-1, 10.0)]
    assert all(a > b for a, b in zip(norms, norms[1:]))
    # errors-in-variables: the fit minimises the expected error of the lift of x + noise, so on
    # noisy coordinates it beats the noise-free least-squares map
    rng = np.random.default_rng(1)
    S = 0.3**2 * np.eye(4)
    zt = _synthetic(np.array([1.0, 2.5, 4.0]))[1]
    x = zt @ U
    xn = x + rng.standard_normal((200,) + x.shape) * 0.3
    def err(lift):
        r = zt - x @ U.T
        return np.mean(np.sum((r - lift.residual(xn, 2.5)) ** 2, -1))
    assert err(fit_lift(Z, params, U, 1, S)) < err(fit_lift(Z, params, U, 1, None, ridge=1e-12))


def test_lifted_error_formula_equals_the_full_reconstruction():
    rng = np.random.default_rng(2)
    n, r, k, T = 50, 5, 12, 7
    U, _ = np.linalg.qr(rng.standard_normal((n, r)))
    B = rng.standard_normal((k, n))
    z, x, f = rng.standard_normal((T, n)), rng.standard_normal((T, r)), rng.standard_normal((T, k))
    direct = np.sum((z - x @ U.T - f @ B) ** 2, -1) / np.sum(z**2, -1)
    e = metrics.relative_mse_lifted(np.sum(z**2, -1), z @ U, z @ B.T, x, f, B @ B.T, B @ U)
    np.testing.assert_allclose(e, direct, rtol=1e-10)


def test_lift_input_errors():
    params = np.array([1.0, 2.0, 3.0])
    Z = _synthetic(params)
    U = fit_pod(Z, 4).U
    with pytest.raises(ConfigError, match="lift degree"):
        fit_lift(Z, params, U, 3)
    with pytest.raises(DataError, match="feature_cov"):
        fit_lift(Z, params, U, 1, np.eye(3))
    with pytest.raises(DataError, match="finite"):
        fit_lift(Z, np.array([1.0, np.nan, 3.0]), U, 1)


def test_tuning_rejects_unknown_prior_and_reconstruction():
    with pytest.raises(ConfigError, match="StatePrior.start"):
        StatePrior("previous")
    with pytest.raises(ConfigError, match="Reconstruction.kind"):
        Reconstruction("nonlinear")
    with pytest.raises(ConfigError, match="Reconstruction.degree"):
        Reconstruction("lifted", degree=0)
    with pytest.raises(ConfigError, match="takes no degree"):
        Reconstruction("pod", degree=2)
    with pytest.raises(ConfigError, match="Tuning.state_prior"):
        Tuning(state_prior="mean")


@pytest.fixture(scope="module")
def small_study():
    from dualest.data import TrajectorySet
    from dualest.sensors import PointSensors

    params = np.array([1.0, 2.0, 3.0, 4.0])
    Z = _synthetic(params, T=120)
    train = TrajectorySet(Z, params, 0.3)
    models = fit_models(train, 4, local_fit="joint", weights=LinearInterpWeights(), ridge=1e-6)
    sensors = PointSensors((3, 17, 41), Z.shape[2])
    return train, models, sensors


def test_mean_prior_is_the_training_mean_and_covariance(small_study):
    train, models, sensors = small_study
    x = train.snapshots.reshape(-1, train.n_space) @ models.robust.U
    fp = pipeline.filter_params(models, train, sensors, 0.01, Tuning(state_prior=StatePrior("training-mean")))
    np.testing.assert_allclose(np.asarray(fp.robust.m0), x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(fp.adaptive.P0), np.cov(x.T, bias=True), rtol=1e-9, atol=1e-12)
    fz = pipeline.filter_params(models, train, sensors, 0.01, Tuning())
    np.testing.assert_array_equal(np.asarray(fz.robust.m0), 0.0)
    np.testing.assert_allclose(np.asarray(fz.robust.P0), x.T @ x / len(x), rtol=1e-12)


@pytest.mark.parametrize("reconstruction", ["lifted", "denoised"])
def test_lifted_estimate_errors_equal_the_reconstructed_fields(small_study, reconstruction):
    train, models, sensors = small_study
    tuning = Tuning(reconstruction=Reconstruction(reconstruction), state_prior=StatePrior("training-mean"))
    fp = pipeline.filter_params(models, train, sensors, 0.01, tuning)
    lifts = selection.fit_lifts(models, train, fp, tuning.reconstruction)
    assert lifts["rrom-kf"].degree == 0 and lifts["jkf"].degree == 1
    assert selection.fit_lifts(models, train, fp, Reconstruction()) == {}
    ref = _synthetic(np.array([1.0, 2.5, 4.0]), T=120)[1:2]
    rng = np.random.default_rng(3)
    ys = sensors.observe(ref) + 0.01 * rng.standard_normal((1, 120, 3))
    estimates = pipeline.run(fp, ys, tuning.estimators(models.polytopic.weights), p_true=np.array([2.5]))
    U = models.robust.U
    errs = state_errors(ref, estimates, U, lifts)
    for name, e in estimates.items():
        lf = lifts[name]
        f = lf.features(e.x[0], e.p[0])
        assert (lf.E is not None) == (reconstruction == "denoised")
        z_hat = (e.x[0] + (0.0 if lf.E is None else f @ lf.E)) @ U.T + f @ lf.B
        np.testing.assert_allclose(reconstruct(U, e.x[0], e.p[0], lifts[name]), z_hat, rtol=1e-12)
        direct = np.sum((ref[0] - z_hat) ** 2, -1) / np.sum(ref[0] ** 2, -1)
        np.testing.assert_allclose(errs[name][0], direct, rtol=1e-7, atol=1e-14)
    assert "lifted bound" not in errs  # no true p for a bare array
    from dualest.data import References

    refs = References(ref, np.array([2.5]), np.array([0]), np.array([0]), np.array([0]), 120)
    with_p = state_errors(refs, estimates, U, lifts)
    np.testing.assert_allclose(with_p["jkf"], errs["jkf"], rtol=1e-12)
    # the lifted projection at the true p is below the POD projection's error (not far below: on the
    # POD basis the residual is a rational function of p, and the fit is regularised by the filter's
    # covariance; the exact recovery on the generating basis is tested above)
    assert with_p["lifted bound"].mean() < 0.7 * with_p["lower bound"].mean()


def test_steady_state_cov_is_the_riccati_fixed_point():
    rng = np.random.default_rng(4)
    A = 0.9 * np.linalg.qr(rng.standard_normal((4, 4)))[0]
    Q, H, R = 0.01 * np.eye(4), rng.standard_normal((2, 4)), 0.1 * np.eye(2)
    P = steady_state_cov(A, Q, H, R)
    Pp = A @ P @ A.T + Q
    P2 = Pp - Pp @ H.T @ np.linalg.solve(H @ Pp @ H.T + R, H @ Pp)
    np.testing.assert_allclose(P2, P, rtol=1e-9, atol=1e-14)


def _quadratic_synthetic(params, n=60, T=90, seed=5):
    """A limit cycle whose residual outside span(U0) is a quadratic function of the coordinates
    (its second harmonic, like the truncated POD modes of a shedding wake), plus a p-dependent
    linear part."""
    rng = np.random.default_rng(seed)
    Qm, _ = np.linalg.qr(rng.standard_normal((n, 6)))
    U0, V = Qm[:, :3], Qm[:, 3:]
    lo, hi = params[0], params[-1]
    Z = []
    for p in params:
        t = np.arange(T) * 0.3
        w = 1.0 + 0.05 * p
        x = np.stack([np.full(T, 5.0), 2.0 * np.cos(w * t), 2.0 * np.sin(w * t)], 1)
        c = (2 * p - lo - hi) / (hi - lo)
        res = np.stack([x[:, 1] ** 2 - x[:, 2] ** 2, 2.0 * x[:, 1] * x[:, 2], 0.1 * c * x[:, 1]], 1) * 0.05
        Z.append(x @ U0.T + res @ V.T)
    return np.stack(Z), U0


def test_quadratic_lift_recovers_a_quadratic_manifold_and_loo_chooses_it():
    params = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    Z, U = _quadratic_synthetic(params)
    lift = fit_lift(Z, params, U, LeaveOneOut(), ridge=1e-10, quadratic=LeaveOneOut())
    # every quadratic candidate is exact here (which one wins is round-off), no linear one is
    assert lift.quadratic and lift.label == f"{lift.degree}+quadratic"
    assert set(lift.loo_errors) == {(d, qd) for d in (0, 1, 2, 3) for qd in (False, True)}
    assert min(lift.loo_errors[(d, False)] for d in (1, 2, 3)) > 1e4 * max(abs(lift.loo_errors[(d, True)]) for d in (1, 2, 3))
    zt, _ = _quadratic_synthetic(np.array([1.0, 2.7, 5.0]))
    x = zt[1] @ U
    def err(lf):
        return np.mean(np.sum((zt[1] - x @ U.T - lf.residual(x, 2.7)) ** 2, -1) / np.sum(zt[1] ** 2, -1))
    linear = fit_lift(Z, params, U, 1, ridge=1e-14)
    assert err(linear) > 1e-5 and err(lift) < 1e-8 * err(linear)
    with pytest.raises(ConfigError, match="quadratic"):
        fit_lift(Z, params, U, 1, quadratic="maybe")


def test_feature_error_moments_are_the_gaussian_ones():
    """LiftSystem.error_moments against Monte Carlo: the mean and covariance of
    f(x + e) - f(x) over the training snapshots, e ~ N(0, S) (linear blocks times powers of c,
    the quadratic block, and their cross terms)."""
    from dualest.rom import LiftSystem

    params = np.array([1.0, 2.0, 3.0])
    Z, U = _quadratic_synthetic(params, T=30)
    system = LiftSystem(Z, params, U, 2, True)
    rng = np.random.default_rng(6)
    Lh = rng.standard_normal((3, 3)) * 0.3
    S = Lh @ Lh.T + 0.05 * np.eye(3)
    mu, C = system.error_moments(S)
    d = feature_error_draws(system, Z, params, S, 4000, rng)
    mc_mu, mc_C = d.mean(0), np.cov(d.T, bias=True)
    scale = np.sqrt(np.outer(np.diag(C), np.diag(C))) + 1e-12
    np.testing.assert_allclose(mu, mc_mu, atol=0.02 * np.abs(mu).max())
    assert np.max(np.abs(C - mc_C) / scale) < 0.03
    np.testing.assert_array_equal(system.error_moments(None)[1], 0.0)


def test_quadratic_errors_in_variables_fit_is_least_squares_on_noisy_copies():
    """The exact-moment fit equals (to Monte Carlo accuracy) the plain least-squares map from
    many noisy copies of the coordinates to the residuals: what errors-in-variables means."""
    params = np.array([1.0, 2.0, 3.0])
    Z, U = _quadratic_synthetic(params, T=40)
    S = 0.2**2 * np.eye(3)
    lift = fit_lift(Z, params, U, 1, S, ridge=1e-12, quadratic=True)
    rng = np.random.default_rng(7)
    X = np.concatenate([z @ U for z in Z])
    R = np.concatenate([z - (z @ U) @ U.T for z in Z])
    P = np.repeat(params, Z.shape[1])
    n_mc = 3000
    Xn = (X[None] + rng.standard_normal((n_mc,) + X.shape) * 0.2).reshape(-1, 3)
    F = lift.features(Xn, np.tile(P, n_mc))
    B_mc = np.linalg.lstsq(F, np.tile(R, (n_mc, 1)), rcond=None)[0]
    zt = R[:10]
    pred, pred_mc = lift.features(X[:10], P[:10]) @ lift.B, lift.features(X[:10], P[:10]) @ B_mc
    assert np.linalg.norm(pred - pred_mc) < 0.05 * np.linalg.norm(pred)
    assert np.linalg.norm(pred) > 0.1 * np.linalg.norm(zt)


def test_denoising_lift_is_least_squares_on_noisy_copies_and_lowers_the_error():
    """fit_lift(denoise=True): the in-span correction E equals the least-squares map from the
    features of noisy copies x + e to -e (Monte Carlo), and on noisy estimates of a held-out
    trajectory the denoised reconstruction beats the lifted one."""
    params = np.array([1.0, 2.0, 3.0, 4.0])
    Z, U = _quadratic_synthetic(params, T=40)
    sd = 0.3
    S = sd**2 * np.eye(3)
    lift = fit_lift(Z, params, U, 1, S, ridge=1e-12, quadratic=True, denoise=True)
    plain = fit_lift(Z, params, U, 1, S, ridge=1e-12, quadratic=True)
    np.testing.assert_allclose(lift.B, plain.B, rtol=1e-10, atol=1e-14)  # the out-of-span part is unchanged
    rng = np.random.default_rng(8)
    X = np.concatenate([z @ U for z in Z])
    P = np.repeat(params, Z.shape[1])
    n_mc = 2000
    e = rng.standard_normal((n_mc,) + X.shape) * sd
    F = lift.features((X[None] + e).reshape(-1, 3), np.tile(P, n_mc))
    E_mc = np.linalg.lstsq(F, -e.reshape(-1, 3), rcond=None)[0]
    f0 = lift.features(X[:20], P[:20])
    assert np.linalg.norm(f0 @ (lift.E - E_mc)) < 0.05 * np.linalg.norm(f0 @ lift.E)
    zt = _quadratic_synthetic(np.array([1.0, 2.5, 4.0]), T=40)[0][1]
    x = zt @ U
    xn = x + rng.standard_normal((300,) + x.shape) * sd
    def err(lf):
        return np.mean(np.sum((zt - reconstruct(U, xn, 2.5, lf)) ** 2, -1))
    assert err(lift) < 0.7 * err(plain)
    with pytest.raises(ConfigError, match="feature_cov"):
        fit_lift(Z, params, U, 1, None, denoise=True)
