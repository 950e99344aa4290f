"""``pipeline.filter_params``: every field of both parameter pytrees against its closed form.

On a small synthetic training set (3 parameters, given out of order, range dp = 3, snapshots with
a nonzero mean so that the "zero" and "mean" priors differ):

* ``H = U[sensor rows]``, ``R = std^2 I``;
* ``m0 = 0``, ``P0 = p0_scale * E[x x^T]`` ("zero") or ``m0 = E[x]``, ``P0 = p0_scale * Cov(x)`` ("mean"),
  moments over every training snapshot's POD coefficients ``x = U^T z`` (divided by N);
* ``p0`` = mean of the training parameters, ``p_var0 = dp^2 / 12`` (a uniform prior on the range),
  ``q_p = (param_walk_std * dp)^2``; the overrides ``param_var0``, ``param_prior_mean``;
* ``Q = q_scale * C_res``: C_res the robust model's one-step residual covariance ("robust": for both
  filters) or each local operator's on its own trajectory, pooled ("own": the adaptive filter);
  residual covariances are recomputed here from the trajectories;
* the robust KF: ``A`` the robust operator, ``p = NaN``; the oracle at p: ``A = sum_i w_i(p) A_i``.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from _shared import closed_form_weights
from dualest import pipeline
from dualest.estimators import known_p_params
from dualest.rom import fit_models
from dualest.tuning import ParameterModel, ProcessNoise, StatePrior, Tuning
from dualest.data import TrajectorySet
from dualest.sensors import PointSensors

PARAMS = np.array([3.0, 2.0, 5.0])  # out of order on purpose
DP = 3.0
RANK = 3
STD = 0.07


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(11)
    n, T = 12, 40
    modes = np.linalg.qr(rng.standard_normal((n, 4)))[0]
    offset = 0.8 * rng.standard_normal(n)  # a nonzero mean state
    snaps = []
    for p in PARAMS:
        th = 0.2 + 0.05 * p
        t = np.arange(T)
        coef = np.stack([np.cos(th * t), np.sin(th * t), 0.3 * np.cos(2 * th * t), 0.1 * np.sin(3 * th * t)], axis=1)
        snaps.append(coef @ modes.T + offset + 1e-3 * rng.standard_normal((T, n)))
    train = TrajectorySet(np.array(snaps), PARAMS, dt=0.1)
    models = fit_models(train, RANK)
    sensors = PointSensors((1, 4, 7, 10), n)
    return train, models, sensors


def _residual_cov(xs, As):
    res = np.concatenate([x[1:] - x[:-1] @ A.T for x, A in zip(xs, As)])
    return res.T @ res / len(res)


def _assert(a, b, what, tol=1e-12):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, float(np.abs(b).max())), err_msg=what)


@pytest.mark.parametrize("state_prior", ["zero", "mean"])
@pytest.mark.parametrize("process_noise", ["robust", "own"])
def test_every_field_has_its_closed_form(setup, state_prior, process_noise):
    train, models, sensors = setup
    tuning = Tuning(process_noise=ProcessNoise(process_noise, scale=2.5),
                    state_prior=StatePrior("training-mean" if state_prior == "mean" else "zero", cov_scale=3.0),
                    parameter=ParameterModel(walk_std_per_step=1e-3))
    fp = pipeline.filter_params(models, train, sensors, STD, tuning)
    U = models.robust.U
    X = train.snapshots.reshape(-1, train.n_space) @ U  # every training snapshot, (N, r)
    H = U[[1, 4, 7, 10]]
    R = STD**2 * np.eye(4)
    if state_prior == "zero":
        m0, P0 = np.zeros(RANK), 3.0 * X.T @ X / len(X)
    else:
        m0 = X.mean(axis=0)
        P0 = 3.0 * (X - m0).T @ (X - m0) / len(X)
        assert np.abs(m0).max() > 0.1  # the two priors differ on this data
    order = np.argsort(PARAMS)
    xs = [z @ U for z in train.snapshots[order]]
    Q_rob = _residual_cov(xs, [np.asarray(models.robust.A)] * len(xs))
    Q_own = _residual_cov(xs, list(np.asarray(models.polytopic.operators)))
    Q_ad = Q_rob if process_noise == "robust" else Q_own
    assert np.abs(Q_rob - Q_own).max() > 1e-3 * np.abs(Q_rob).max()  # "robust" and "own" differ here

    rob, ad = fp.robust, fp.adaptive
    _assert(rob.A, models.robust.A, "robust.A")
    _assert(rob.Q, Q_rob, "robust.Q", 1e-10)  # rROM-KF's noise is never scaled (tuning.ProcessNoise)
    _assert(fp.bank_Q, Q_ad, "bank_Q", 1e-10)  # nor the multiple-model bank's
    for name, pt in (("robust", rob), ("adaptive", ad)):
        _assert(pt.H, H, f"{name}.H")
        _assert(pt.R, R, f"{name}.R")
        _assert(pt.m0, m0, f"{name}.m0")
        _assert(pt.P0, P0, f"{name}.P0", 1e-10)
    assert np.isnan(float(rob.p))
    _assert(ad.operators, models.polytopic.operators, "adaptive.operators")
    _assert(ad.centers, np.sort(PARAMS), "adaptive.centers")
    _assert(ad.Q, 2.5 * Q_ad, "adaptive.Q", 1e-10)
    _assert(ad.p0, np.mean(PARAMS), "adaptive.p0")
    _assert(ad.p_var0, DP**2 / 12.0, "adaptive.p_var0")
    _assert(ad.q_p, (1e-3 * DP) ** 2, "adaptive.q_p")

    # the known-p reference's KFParams at two true parameters
    kp = known_p_params(fp.adaptive, models.polytopic.weights, np.array([2.6, 4.2]))
    for b, p in enumerate((2.6, 4.2)):
        w = closed_form_weights(p, np.sort(PARAMS), "softmax", 1e-2)
        _assert(kp.A[b], np.tensordot(w, np.asarray(models.polytopic.operators), 1), f"oracle.A at {p}")
        _assert(kp.Q[b], 2.5 * Q_ad, "oracle.Q", 1e-10)
        _assert(kp.H[b], H, "oracle.H")
        _assert(kp.R[b], R, "oracle.R")
        _assert(kp.m0[b], m0, "oracle.m0")
        _assert(kp.P0[b], P0, "oracle.P0", 1e-10)
        _assert(kp.p[b], p, "oracle.p")


def test_the_parameter_prior_overrides(setup):
    train, models, sensors = setup
    tuning = Tuning(parameter=ParameterModel(prior_mean=4.5, prior_var=0.04, walk_std_per_step=2e-2))
    ad = pipeline.filter_params(models, train, sensors, STD, tuning).adaptive
    _assert(ad.p0, 4.5, "p0")
    _assert(ad.p_var0, 0.04, "p_var0")
    _assert(ad.q_p, (2e-2 * DP) ** 2, "q_p")
    with pytest.raises(Exception, match="outside the training range"):
        pipeline.filter_params(models, train, sensors, STD, Tuning(parameter=ParameterModel(prior_mean=5.5)))
