"""The identifiability diagnostic (dualest.identifiability): computed by ``fit`` from the training data, it warns
where the sensors cannot tell p apart, stays quiet on the paper's Burgers problem, and travels with the model file."""

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

import dualest  # noqa: F401
from _shared import polytopic_np, simulate_linear, stable_kf_params
from dualest import identifiability as idf
from dualest.errors import IdentifiabilityWarning
from dualest.model import fit, load
from dualest.data import TrajectorySet
from dualest.sensors import PointSensors, equally_spaced

# --------------------------------------------------------------------------- a system whose p the sensors may not see

LEFT, RIGHT = (2, 9, 17), (26, 33, 41)  # sensors on the two halves of the 48-point domain


def waves(params=(1.0, 2.0, 3.0, 4.0, 5.0), onset=0.0, T=300, n=48, seed=0):
    """Two travelling waves side by side: on the left half one forced at a fixed frequency, the same for every
    p; on the right half one whose frequency is ``0.2 + 0.2 max(p - onset, 0)`` per step."""
    rng = np.random.default_rng(seed)
    x = np.arange(n) / n
    t = np.arange(T)[:, None]
    Z = []
    for p in params:
        w = 0.2 + 0.2 * max(p - onset, 0.0)
        u = np.where(x < 0.5, np.sin(4 * np.pi * x - 0.3 * t), 0.6 * np.sin(4 * np.pi * x - w * t + 0.5 * p))
        Z.append(u + 1e-3 * rng.standard_normal(u.shape))
    return TrajectorySet(np.stack(Z), np.array(params), 1.0)


def fit_caught(train, sensors, recipe="paper", rank=4, noise_std=0.05):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = fit(train, rank, sensors, noise_std, recipe)
    return model, [w for w in caught if issubclass(w.category, IdentifiabilityWarning)]


@pytest.mark.parametrize("recipe", ["paper", "recommended"])
def test_fit_warns_where_the_sensors_do_not_see_p(recipe):
    train = waves()
    model, caught = fit_caught(train, PointSensors(LEFT, train.n_space), recipe)
    ident = model.identifiability
    assert len(caught) == 1 and not ident.identifiable.any()
    assert ident.weak_ranges() == [(1.0, 5.0)]
    msg = str(caught[0].message)
    assert "not trustworthy for p in [1, 5]" in msg and "the sensors barely see p there" in msg
    assert "flat" in ident.reasons and "identifiable" not in ident.reasons


def test_the_same_data_read_where_p_acts_is_identifiable():
    train = waves()
    model, caught = fit_caught(train, PointSensors(RIGHT, train.n_space))
    ident = model.identifiability
    assert not caught and ident.all_identifiable and ident.weak_ranges() == []
    assert np.all((ident.lower <= ident.nodes) & (ident.nodes <= ident.upper))
    assert np.all(ident.width < 0.25 * ident.spacing) and np.all(ident.information_per_step > 0)


def test_a_weak_part_of_the_range_is_named():
    # p changes nothing below p = 3: the nodes 2 and 3 cannot be told from their neighbours, node 4 can
    train = waves(onset=3.0)
    model, caught = fit_caught(train, PointSensors(RIGHT, train.n_space))
    ident = model.identifiability
    assert ident.identifiable.tolist() == [False, False, True]
    assert ident.weak_ranges() == [(1.0, 3.5)]
    assert len(caught) == 1 and "p in [1, 3.5]" in str(caught[0].message)
    assert "NOT identifiable" in "\n".join(ident.summary()) and "[1, 3.5]" in ident.summary()[-1]
    assert ident.information_per_step[2] > 100 * max(ident.information_per_step[0], 0.0)


def test_a_misplaced_maximiser_is_warned_about_and_widens_the_reported_variance():
    # A(p) = B0 + p B1 fitted to rotations whose angle grows with p: held out, the node at p = 2 is best explained
    # by the model at ~1.6, and the joint UKF run between the nodes is off by as much; its filter variance is
    # small, but the model's error in p measured by the profile is reported with it, so the interval holds p
    train = waves()
    sensors = PointSensors(RIGHT, train.n_space)
    model, caught = fit_caught(train, sensors, "recommended")
    ident = model.identifiability
    assert ident.reasons[0] == "misplaced" and abs(ident.p_hat[0] - 2.0) > 0.25 and ident.width[0] < 0.5
    assert len(caught) == 1 and "the model misplaces p there" in str(caught[0].message)
    test = waves(params=(2.5,), seed=5)
    ys = sensors.observe(test.snapshots) + 0.05 * np.random.default_rng(1).standard_normal((1, 300, 3))
    e = model.run(ys, ["jkf"])["jkf"]
    from dualest import pipeline

    filter_only = pipeline.run(model.params._replace(p_model_var=None), ys, [model.spec("jkf")])["jkf"]
    assert abs(e.p[0, -1] - 2.5) > 0.25 and np.sqrt(filter_only.p_var[0, -1]) < 0.1  # measured: 2.12 +- 0.05
    np.testing.assert_array_equal(e.p, filter_only.p)
    assert abs(e.p[0, -1] - 2.5) < 1.96 * np.sqrt(e.p_var[0, -1])
    paper, caught = fit_caught(train, sensors, "paper")  # the local DMD bank has no such bias here
    assert not caught and abs(paper.run(ys, ["jkf"])["jkf"].p[0, -1] - 2.5) < 0.05


def test_two_training_parameters_are_not_profiled():
    train = waves(params=(1.0, 3.0))
    model, caught = fit_caught(train, PointSensors(RIGHT, train.n_space))
    assert model.identifiability is None and not caught and model.info()["identifiability"] is None


# --------------------------------------------------------------------------- Burgers, the paper's problem


@pytest.fixture(scope="module")
def burgers_small():
    from dualest.experiments.burgers import BurgersStudy, generate
    from dualest.systems.burgers import BurgersConfig

    study = replace(BurgersStudy.quick(), solver=BurgersConfig(n=64), transient_time=5.0, n_train_snapshots=401,
                    n_steps=50, n_initial_conditions=1)
    train = generate(study, list(study.train_params)).window(0, study.n_train_snapshots)
    return study, train, equally_spaced(study.solver.n, study.n_sensors)


@pytest.mark.parametrize("local_fit", ["dmd", "joint"])
def test_burgers_p_is_identifiable_at_every_interior_node(burgers_small, local_fit):
    from dualest.rom import LinearInterpWeights
    from dualest.tuning import Recipe, RomChoice

    study, train, sensors = burgers_small
    recipe = study.recipe if local_fit == "dmd" else Recipe(rom=RomChoice(LinearInterpWeights(), local_fit="joint"))
    model, caught = fit_caught(train, sensors, recipe, study.rank, study.noise_std)
    ident = model.identifiability
    assert not caught and ident.all_identifiable
    np.testing.assert_array_equal(ident.nodes, [0.2, 0.4, 0.6, 0.8])
    assert np.all(ident.width < 0.35 * ident.spacing)  # measured: at most 0.3 (joint, p = 0.8)
    assert np.all(np.abs(ident.p_hat - ident.nodes) < 0.05 * ident.spacing)  # measured: at most 0.02
    assert np.all((ident.lower <= ident.nodes) & (ident.nodes <= ident.upper))
    # p is learnt faster at low viscosity (sharper fronts): 30 steps to +-1% of the range at 0.2, 600 at 0.8
    assert np.all(np.diff(ident.information_per_step) < 0) and ident.information_per_step[-1] > 0


# --------------------------------------------------------------------------- the model file


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    train = waves(onset=3.0)
    model, _ = fit_caught(train, PointSensors(RIGHT, train.n_space))
    path = tmp_path_factory.mktemp("ident") / "model.h5"
    model.save(path)
    return model, path


def test_the_model_file_keeps_the_diagnostic(saved, capsys):
    from dualest import cli

    model, path = saved
    back = load(path)
    a, b = model.identifiability, back.identifiability
    for f in ("nodes", "all_nodes", "spacing", "p_hat", "lower", "upper", "identifiable", "information_per_step",
              "steps", "grid", "loglik"):
        np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f)
    assert b.identifiable.dtype == bool and b.dt == a.dt and b.fraction == a.fraction
    assert b.weak_ranges() == [(1.0, 3.5)] and b.summary() == a.summary()
    assert back.info()["identifiability"] == model.info()["identifiability"]
    assert cli.main(["info", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["identifiability"]["weak_ranges"] == [[1.0, 3.5]]
    assert info["identifiability"]["reasons"] == ["flat", "flat", "identifiable"]


def test_a_model_file_without_the_diagnostic_still_loads(saved, tmp_path):
    import shutil

    import h5py

    from dualest import model_io

    model, path = saved
    old = tmp_path / "old.h5"  # a file as written before the diagnostic existed: no group, the checksum without it
    shutil.copy(path, old)
    with h5py.File(old, "r+") as f:
        del f["identifiability"]
        f.attrs["checksum"] = model_io._checksum(f)
    m = load(old)
    assert m.identifiability is None and m.info()["identifiability"] is None
    np.testing.assert_array_equal(m.models.polytopic.operators, model.models.polytopic.operators)
    ys = np.zeros((1, 20, 3))
    np.testing.assert_array_equal(m.run(ys, ["jkf"])["jkf"].p, model.run(ys, ["jkf"])["jkf"].p)
    bad = tmp_path / "bad.h5"  # the diagnostic's arrays are under the checksum like every other
    shutil.copy(path, bad)
    with h5py.File(bad, "r+") as f:
        f["identifiability/loglik"][0, 0] += 1.0
    with pytest.raises(Exception, match="checksum"):
        load(bad)


# --------------------------------------------------------------------------- the parts


def test_interval_of_a_quadratic_profile_is_the_textbook_one():
    grid = np.linspace(0.0, 1.0, 21)
    c, sd = 0.43, 0.05
    p_hat, top, lo, hi = idf._refine(grid, -0.5 * ((grid - c) / sd) ** 2)
    assert p_hat == pytest.approx(c, abs=1e-12) and top == pytest.approx(0.0, abs=1e-12)
    assert lo == pytest.approx(c - 1.959964 * sd, abs=1e-5) and hi == pytest.approx(c + 1.959964 * sd, abs=1e-5)
    assert idf._refine(grid, np.zeros_like(grid))[2:] == (0.0, 1.0)  # flat: the whole grid
    assert idf._refine(grid, -((grid - 1.0) ** 2) * 1e4)[2:] == pytest.approx((1.0 - 0.0139, 1.0), abs=1e-3)


def test_operators_at_are_the_polytopic_operators():
    from _shared import adaptive_params
    from dualest.rom import LinearInterpWeights, SoftmaxWeights

    ad = adaptive_params(3, r=3, centers=(1.0, 1.7, 2.6, 4.0))
    ps = np.linspace(0.5, 4.5, 13)
    for w in (SoftmaxWeights(), SoftmaxWeights(0.1, power=0.0), LinearInterpWeights(), LinearInterpWeights(-1.0)):
        A = idf._operators_at(np.asarray(ad.operators), np.asarray(ad.centers), w, ps)
        ref = np.stack([polytopic_np(ad, w, p) for p in ps])
        np.testing.assert_allclose(A, ref, rtol=0, atol=1e-13)


def test_innovation_loglik_is_the_kalman_filter_of_the_engine():
    """The batched log-likelihood equals the one of the engine's KF from the prior (its NIS, and log det S from
    a plain NumPy covariance recursion), for three models and a run of readings through each; the model
    that made the data explains them best."""
    import dataclasses

    from dualest.estimators import engine as eng
    from dualest.estimators.params import KFParams
    from dualest.estimators.spec import rrom_kf

    kp = stable_kf_params(4, r=4, m=2)
    A = np.stack([np.asarray(kp.A) * f for f in (0.8, 1.0, 1.1)])
    Q, H, R, P0 = (np.asarray(v) for v in (kp.Q, kp.H, kp.R, kp.P0))
    T, k0 = 300, 50
    _, ys = simulate_linear(kp.A, kp.Q, kp.H, kp.R, kp.m0, kp.P0, T, 1, seed=1)
    ys = np.repeat(ys, 3, axis=0)  # one run's readings, through each of the three models
    ll = idf.innovation_loglik(A, kp, ys, k0=k0)
    est = eng.run(dataclasses.replace(rrom_kf(), id="kf"), KFParams(A, kp.Q, kp.H, kp.R, kp.m0, kp.P0, np.zeros(3)),
                  ys, engine="numba")
    ref = []
    for b in range(3):
        P, logdets = P0.copy(), []
        for k in range(T):
            Pp = A[b] @ P @ A[b].T + Q
            S = H @ Pp @ H.T + R
            logdets.append(np.linalg.slogdet(S)[1])
            K = Pp @ H.T @ np.linalg.inv(S)
            P = (np.eye(4) - K @ H) @ Pp
        ref.append(-0.5 * (est.nis[b, k0:].sum() + np.sum(logdets[k0:]) + (T - k0) * 2 * np.log(2 * np.pi)))
    np.testing.assert_allclose(ll, ref, rtol=1e-9)
    assert np.argmax(ll) == 1  # the model that made the data explains it best


def test_innovation_loglik_forgets_the_prior_mean_when_the_model_noise_is_tiny():
    """A neutral oscillator (a rotation) with a tiny Q, started far from the prior mean: the filter from ``P0``
    locks on within a few steps, so the second half's log-likelihood per step is that of the true model's
    innovations (-0.5 (1 + log S + log 2 pi) for one sensor), and the true frequency beats one 2% off by far.
    (A filter started at its steady-state covariance never forgets the prior mean here.)"""
    from dualest.estimators.params import KFParams

    th = 0.3

    def rot(t):
        return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])

    H, R = np.array([[1.0, 0.0]]), np.array([[1e-4]])
    prior = KFParams(rot(th), 1e-12 * np.eye(2), H, R, np.zeros(2), np.eye(2), 0.0)
    x = np.array([1.0, 0.5])
    rng = np.random.default_rng(0)
    ys = []
    for _ in range(400):
        x = rot(th) @ x
        ys.append(H @ x + 1e-2 * rng.standard_normal(1))
    ys = np.array(ys)[None].repeat(2, axis=0)
    ll = idf.innovation_loglik(np.stack([rot(th), rot(1.02 * th)]), prior, ys, k0=200)
    assert abs(ll[0] / 200 - (-0.5 * (1 + np.log(1e-4) + np.log(2 * np.pi)))) < 0.2
    assert ll[0] - ll[1] > 1e3


def test_the_model_error_in_p_is_saved_and_reported_online_as_in_the_batch(tmp_path):
    from dualest import online
    from dualest.model import load

    train = waves()
    sensors = PointSensors(RIGHT, train.n_space)
    model, _ = fit_caught(train, sensors, "recommended")
    v = model.params.p_model_var
    ident = model.identifiability
    assert v.shape == ident.all_nodes.shape and v[1] == pytest.approx((ident.p_hat[0] - 2.0) ** 2)
    assert v[0] == v[1] and v[-1] == v[-2]  # an end node takes its neighbour's
    back = load(model.save(tmp_path / "m.h5"))
    np.testing.assert_array_equal(back.params.p_model_var, v)
    test = waves(params=(2.5,), seed=5)
    ys = sensors.observe(test.snapshots) + 0.05 * np.random.default_rng(1).standard_normal((1, 300, 3))
    batch = back.run(ys, ["jkf"])["jkf"]
    state = back.estimator("jkf").online()
    for y in ys[0]:
        state, e = online.step(state, y)
    assert e.p_var == pytest.approx(float(batch.p_var[0, -1]), rel=1e-9)
    assert e.p_var > float(np.interp(e.p, ident.all_nodes, v))  # the filter's own variance on top


def test_the_online_interpolation_of_the_model_error_is_numpys():
    from dualest.online import _interp

    nodes, vals = [1.0, 1.5, 2.5, 4.0], [0.3, 0.1, 0.7, 0.2]
    for p in np.linspace(0.0, 5.0, 201).tolist() + nodes:
        assert _interp(p, nodes, vals) == pytest.approx(float(np.interp(p, nodes, vals)), rel=1e-12, abs=1e-15)


def test_info_reports_the_model_error_std_per_node():
    train = waves()
    model, _ = fit_caught(train, PointSensors(RIGHT, train.n_space), "recommended")
    info = model.info()
    np.testing.assert_allclose(info["p_model_error_std"], np.sqrt(model.params.p_model_var))
    assert len(info["p_model_error_std"]) == len(info["nodes"])
