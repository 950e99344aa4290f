"""The scalar-only selections for a vector parameter (issue 17), against oracles.

* ``refit_by_filter`` on a one-component vector equals the scalar refit (same folds, scores, ridge, operators);
* on a bilinear system whose ``A(p)`` the joint fit can represent exactly, the filter-chosen ridge is small;
* ``vector_model_error``: near zero for an exact model, and the injected bias where a node's trajectories were
  run at another p than their label (per component), the other nodes taking the nearest held-out node's;
* ``with_model_error`` on a vector: the multilinear blend of the node values (exact on a bilinear function), the
  NumPy weights equal to :class:`LinearInterpWeights`'s; a scalar p unchanged;
* ``dualest evaluate``'s per-component rows equal hand computations on a constructed estimate, and the CLI runs
  on a vector model.
"""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from dualest import pipeline, selection
from dualest.choice import LeaveOneOut
from dualest.data import TrajectorySet
from dualest.errors import IdentifiabilityWarning
from dualest.estimators.params import Estimate, _multilinear, model_error_at, with_model_error
from dualest.identifiability import vector_model_error
from dualest.rom import LinearInterpWeights
from dualest.rom.joint import RIDGE_GRID
from dualest.sensors import PointSensors
from dualest.tuning import RomChoice, Tuning, for_vector, recommended

G1, G2 = np.array([0.0, 1 / 3, 2 / 3, 1.0]), np.array([0.2, 0.3, 0.4])
GRID = np.array([[a, b] for a in G1 for b in G2])
SENSORS = PointSensors((0, 5, 9), 12)
ROM = RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1, ridge=LeaveOneOut(RIDGE_GRID, "filter"))


def _coefficients(seed=7):
    """``B_0, B_c2, B_c1, B_c1c2`` of ``A(p)`` (:func:`_A`): a damped rotation whose frequency moves with the first
    component and its damping with the second (both identifiable from a few sensors), a decaying third state, and
    small random couplings; spectral radius below 0.9 at every node."""
    rng = np.random.default_rng(seed)
    t = 0.5
    rot = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 0.0]])
    B0 = 0.5 * rot + np.diag([0.0, 0.0, 0.5])
    Bc1 = 0.4 * np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    Bc2 = 0.2 * np.eye(3)
    return [B0 + 0.03 * rng.standard_normal((3, 3)), Bc2 + 0.02 * rng.standard_normal((3, 3)),
            Bc1 + 0.02 * rng.standard_normal((3, 3)), 0.05 * rng.standard_normal((3, 3))]


def _random_coefficients(seed=7, scale=0.15):
    """Random ``B_m`` (test_vector_params' system; spectral radius 0.93 at the nodes for seed 7)."""
    rng = np.random.default_rng(seed)
    return [0.5 * np.eye(3)] + [scale * rng.standard_normal((3, 3)) for _ in range(3)]


def _A(B, p):
    c1 = (2 * p[0] - G1[0] - G1[-1]) / (G1[-1] - G1[0])
    c2 = (2 * p[1] - G2[0] - G2[-1]) / (G2[-1] - G2[0])
    return B[0] + c2 * B[1] + c1 * B[2] + c1 * c2 * B[3]


def _trajectories(A_of, params, n, seed):
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(np.random.default_rng(99).standard_normal((12, 3)))[0]
    out = []
    for p in params:
        x, z = 3.0 * rng.standard_normal(3), []
        for _ in range(n):
            x = A_of(p) @ x + 0.3 * rng.standard_normal(3)
            z.append(basis @ x)
        out.append(z)
    return np.array(out)


def _fit(train, rom=ROM):
    models = pipeline.fit_roms(train, 3, rom)
    return models, pipeline.filter_params(models, train, SENSORS, 0.05, Tuning())


def test_for_vector_keeps_the_filter_ridge_and_drops_only_the_coordinate():
    rec = for_vector(recommended())
    assert rec.rom.ridge_by_filter and rec.rom.coordinate is None
    assert rec.tuning.reconstruction == recommended().tuning.reconstruction


def test_vector_refit_at_one_component_equals_the_scalar_refit():
    B0, B1 = 0.5 * np.eye(3), 0.2 * np.random.default_rng(3).standard_normal((3, 3))
    ps = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    snaps = _trajectories(lambda p: B0 + (2 * float(np.ravel(p)[0]) - 1) * B1, ps, 150, 4)
    out = {}
    for key, params in (("scalar", ps), ("vector", ps[:, None])):
        train = TrajectorySet(snaps, params, 0.1, **({"param_names": ("a",)} if key == "vector" else {}))
        models, fp = _fit(train)
        out[key] = selection.refit_by_filter(models, train, SENSORS, fp, 0.05, ROM, seed=1, engine="jax").polytopic
    s, v = out["scalar"].fit_info, out["vector"].fit_info
    assert s["ridge"] == v["ridge"] and s["loo_one_step_ridge"] == v["loo_one_step_ridge"]
    assert list(s["loo_filter_error"]) == list(v["loo_filter_error"])  # the same grid, extended alike
    np.testing.assert_allclose(list(v["loo_filter_error"].values()), list(s["loo_filter_error"].values()),
                               rtol=1e-9)
    np.testing.assert_allclose(out["vector"].operators, out["scalar"].operators, rtol=1e-10, atol=1e-13)


def test_the_filter_ridge_on_an_exact_bilinear_system_is_small():
    B = _random_coefficients()
    train = TrajectorySet(_trajectories(lambda p: _A(B, p), GRID, 300, 5), GRID, 0.1, param_names=("a", "b"))
    sensors = PointSensors(tuple(range(0, 12, 2)), 12)  # six: the state well observed, the model's error shows
    models = pipeline.fit_roms(train, 3, ROM)
    fp = pipeline.filter_params(models, train, sensors, 0.05, Tuning())
    # a grid that reaches ridges large enough to flatten A(p) (on this system up to 0.1 changes the error by < 0.1%)
    rom = RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1,
                    ridge=LeaveOneOut((1e-8, 1e-6, 1e-4, 1e-2, 1.0, 100.0), "filter"))
    refit = selection.refit_by_filter(models, train, sensors, fp, 0.05, rom, seed=0, engine="jax").polytopic
    info = refit.fit_info
    scores = info["loo_filter_error"]
    assert info["ridge_criterion"] == "loo-filter" and info["ridge"] == min(scores, key=scores.get)
    # the model class holds the truth: a small ridge is chosen and the error grows towards the flattened model
    # (by under 1% at a ridge of 100 on this system: the KF's corrections carry the state, so the ridge is weakly
    # determined, but its direction is right)
    assert info["ridge"] <= 1e-4, info["ridge"]
    big = sorted(r for r in scores if r >= 1e-2)
    assert all(scores[a] < scores[b] for a, b in zip(big[:-1], big[1:])) and scores[big[0]] > scores[info["ridge"]]


@pytest.fixture(scope="module")
def error_systems():
    """The exact bilinear system, and the same with node (1/3, 0.3)'s trajectory run at (1/3, 0.3) + BIAS (the same
    noise draws: a paired comparison)."""
    B = _coefficients()
    bias = np.array([0.12, 0.08])
    held = int(np.flatnonzero(np.all(np.isclose(GRID, [1 / 3, 0.3]), axis=1))[0])
    sensors = PointSensors(tuple(range(0, 12, 2)), 12)
    out = {}
    for key in ("exact", "biased"):
        runs = GRID.copy()
        if key == "biased":
            runs[held] += bias
        train = TrajectorySet(_trajectories(lambda p: _A(B, p), runs, 1000, 8), GRID, 0.1, param_names=("a", "b"))
        models = pipeline.fit_roms(train, 3, RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1,
                                                       ridge=1e-9))
        fp = pipeline.filter_params(models, train, sensors, 0.05, Tuning())
        out[key] = vector_model_error(models, train, sensors, fp, 0.05, seed=2)
    return out, bias, held


def test_model_error_is_small_for_an_exact_model(error_systems):
    out, bias, _ = error_systems
    err = out["exact"]
    assert err["var"].shape == GRID.shape
    np.testing.assert_array_equal(err["held_out"], np.flatnonzero((GRID[:, 0] > 0) & (GRID[:, 0] < 1)
                                                                  & (GRID[:, 1] > 0.2) & (GRID[:, 1] < 0.4)))
    # what is left is the noise of one trajectory's readings and of the fit (about 0.03 of each range here)
    assert np.all(np.sqrt(err["var"]) < 0.5 * bias), np.sqrt(err["var"])


def test_model_error_finds_an_injected_bias(error_systems):
    out, bias, held = error_systems
    err, exact = out["biased"], out["exact"]
    k = list(err["held_out"]).index(held)
    # held out, the node's trajectory is best explained by the model at the p it was run at: against the exact
    # system on the same noise, p_hat moves by the bias
    np.testing.assert_allclose(err["p_hat"][k] - exact["p_hat"][k], bias, rtol=0.25)
    np.testing.assert_allclose(err["var"][held], (err["p_hat"][k] - GRID[held]) ** 2)
    assert np.all(err["var"][held] > exact["var"][held])
    # a node that is not held out takes the nearest held-out node's value
    for p in ([0.0, 0.2], [1 / 3, 0.2], [0.0, 0.4]):
        i = int(np.flatnonzero(np.all(np.isclose(GRID, p), axis=1))[0])
        np.testing.assert_array_equal(err["var"][i], err["var"][held])


def test_with_model_error_blends_the_node_values_multilinearly():
    rng = np.random.default_rng(0)
    var = np.stack([1.0 + GRID[:, 0] + 3 * GRID[:, 1] + 2 * GRID[:, 0] * GRID[:, 1], np.full(len(GRID), 0.5)], axis=1)
    p = np.array([[[0.5, 0.33], [0.1, 0.21], [1.5, 0.1]]])  # (batch, time, d), the last outside: clipped
    e = Estimate(np.zeros((1, 3, 2)), np.zeros((1, 3, 2)), p, np.full((1, 3, 2), 0.01), np.zeros((1, 3)),
                 np.zeros((1, 3)))
    got = with_model_error(e, GRID, var).p_var
    q = np.clip(p[0], GRID.min(axis=0), GRID.max(axis=0))
    want = np.stack([1.0 + q[:, 0] + 3 * q[:, 1] + 2 * q[:, 0] * q[:, 1], np.full(3, 0.5)], axis=1)
    np.testing.assert_allclose(got[0], 0.01 + want, rtol=1e-12)
    # the NumPy weights are LinearInterpWeights' (power 1), which the JAX path uses for any other weights
    pts = rng.uniform([0, 0.2], [1, 0.4], size=(20, 2))
    jaxw = np.stack([np.asarray(LinearInterpWeights()(jnp.asarray(v), jnp.asarray(GRID), jnp.asarray([1.0, 0.2])))
                     for v in pts])
    np.testing.assert_allclose(_multilinear(pts, GRID), jaxw, atol=1e-14)
    np.testing.assert_allclose(model_error_at(pts, GRID, var, LinearInterpWeights(power=1.0)),
                               model_error_at(pts, GRID, var, None), atol=1e-14)
    # a scalar p: np.interp, as before
    s = Estimate(np.zeros((1, 2, 1)), np.zeros((1, 2, 1)), np.array([[0.25, 2.0]]), np.zeros((1, 2)),
                 np.zeros((1, 2)), np.zeros((1, 2)))
    np.testing.assert_allclose(with_model_error(s, np.array([0.0, 0.5, 1.0]), np.array([1.0, 3.0, 2.0])).p_var,
                               [[2.0, 2.0]])


def test_evaluate_rows_per_component_equal_hand_computations():
    from dualest.evaluate.vector import by_estimator, per_component_rows

    T, dt = 10, 0.5
    lo, hi = np.array([0.0, 10.0]), np.array([1.0, 30.0])
    p_true = np.array([[0.5, 20.0]])
    ph = np.stack([np.linspace(0.0, 0.5, T), np.full(T, 21.0)], axis=1)[None]  # reaches p_nu at the end; 1 off in b
    pv = np.stack([np.full(T, 0.01), np.full(T, 0.36)], axis=1)[None]
    pv[0, -3:, 1] = 0.2  # the last three steps' interval on b: 1.96 * 0.447 = 0.877 < 1
    est = {"jkf": Estimate(np.zeros((1, T, 2)), np.zeros((1, T, 2)), ph, pv, np.zeros((1, T)), np.zeros((1, T))),
           "rrom-kf": Estimate(np.zeros((1, T, 2)), np.zeros((1, T, 2)), np.full((1, T), np.nan), np.zeros((1, T)),
                               np.zeros((1, T)), np.zeros((1, T)))}
    errs = {"jkf": np.full((1, T), 0.1), "rrom-kf": np.full((1, T), 0.4)}
    rows = per_component_rows(est, errs, p_true, lo, hi, dt, ("a", "b"))
    r = next(r for r in rows if r["estimator"] == "jkf")
    assert r["ratio_vs_rrom"] == pytest.approx(4.0)
    np.testing.assert_allclose(r["param_final"], [0.5, 21.0])
    np.testing.assert_allclose(r["param_std_final"], [0.1, np.sqrt(0.2)])
    np.testing.assert_allclose(r["param_error_final"], [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r["param_error_final_over_range"], [0.0, 0.05], atol=1e-15)
    # coverage over the second half (steps 5..9): a covered where |p_hat - 0.5| <= 1.96 * 0.1 (steps 6..9)
    err_a = np.abs(np.linspace(0.0, 0.5, T) - 0.5)[5:]
    assert r["param_coverage_95"][0] == pytest.approx(np.mean(err_a <= 1.959963984540054 * 0.1)) == pytest.approx(0.8)
    assert r["param_coverage_95"][1] == pytest.approx(2 / 5)  # steps 5, 6 cover (1.96 * 0.6 = 1.18 >= 1)
    # convergence to within 1% of the range: a from the last step only (|0.5 - 8/18| = 0.056 > 0.01); b never
    assert r["param_convergence_time"] == [9 * dt, float("inf")]
    np.testing.assert_allclose(r["param_at_range_end_fraction"], [0.1, 0.0])  # p_hat a = 0 at step 0
    b = by_estimator(rows)["jkf"]
    np.testing.assert_allclose(b["coverage_95_mean"], r["param_coverage_95"])


def test_cli_evaluate_takes_a_vector_model(tmp_path):
    import json

    from dualest import cli
    from dualest.model import fit

    B = _coefficients()
    train = TrajectorySet(_trajectories(lambda p: _A(B, p), GRID, 400, 9), GRID, 0.1, param_names=("a", "b"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)
        model = fit(train, 3, SENSORS, 0.05, "recommended")
    assert model.models.polytopic.fit_info["ridge_criterion"] == "loo-filter"
    model.save(tmp_path / "m.h5")
    tests = np.array([[0.5, 0.33], [0.2, 0.25]])
    test = TrajectorySet(_trajectories(lambda p: _A(B, p), tests, 300, 10), tests, 0.1, param_names=("a", "b"))
    test.unflatten(test.snapshots).to_dataset(name="u").to_netcdf(tmp_path / "test.nc", engine="h5netcdf")
    rc = cli.main(["evaluate", str(tmp_path / "m.h5"), str(tmp_path / "test.nc"), "--param", "a,b",
                   "--out", str(tmp_path / "ev")])
    assert rc == 0
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert res["components"] == ["a", "b"] and np.shape(res["p_model_error_std"]) == GRID.shape
    jkf = [r for r in res["rows"] if r["estimator"] == "jkf"]
    assert len(jkf) == 2 and all(len(r["param_coverage_95"]) == 2 for r in jkf)
    assert "coverage 95%" in (tmp_path / "ev" / "summary.md").read_text()
    # the library's entry point dispatches the same way, and test data with another parameter is refused by name
    from dualest.errors import DataError
    from dualest.study.twin import evaluate_model

    again = evaluate_model(model, test, tmp_path / "ev2")
    assert again["rows"] == res["rows"]
    scalar = TrajectorySet(test.snapshots, tests[:, 0], 0.1)
    series = np.repeat(tests[:, :1], test.n_time, axis=1)
    series[:, test.n_time // 2:] += 0.1  # a scalar p that changes: refused by the same check, not scored
    changing = TrajectorySet(test.snapshots, tests[:, 0], 0.1, param_series=series)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused in one error, without a range warning of one component against two
        for k, data in enumerate((scalar, changing)):
            with pytest.raises(DataError, match="2 component"):
                evaluate_model(model, data, tmp_path / f"ev{3 + k}")


def test_online_steps_report_the_model_error_per_component_as_the_batch_run():
    from dualest import online
    from dualest.estimators import engine as eng
    from dualest.estimators.spec import joint_ukf

    B = _coefficients()
    train = TrajectorySet(_trajectories(lambda p: _A(B, p), GRID, 200, 11), GRID, 0.1, param_names=("a", "b"))
    models, fp = _fit(train, RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1, ridge=1e-9))
    var = np.stack([0.01 + 0.02 * GRID[:, 0], 1e-4 * (1 + GRID[:, 1])], axis=1)
    fp = fp._replace(p_model_var=var)
    spec = joint_ukf(models.polytopic.weights)
    z = _trajectories(lambda p: _A(B, p), np.array([[0.5, 0.33]]), 60, 12)[0]
    ys = (z[:, list(SENSORS.indices)] + 0.05 * np.random.default_rng(13).standard_normal((60, 3)))[None]
    batch = pipeline.run(fp, ys, [spec], engine="numba")["jkf"]
    plain = pipeline.run(fp._replace(p_model_var=None), ys, [spec], engine="numba")["jkf"]
    np.testing.assert_allclose(batch.p_var - plain.p_var, model_error_at(plain.p, GRID, var), rtol=1e-12)
    state = online.init(spec, eng.params_for(spec, fp), engine="numba", p_model_var=var)
    for k in range(ys.shape[1]):
        state, e = online.step(state, ys[0, k])
        np.testing.assert_allclose(e.p_var, batch.p_var[0, k], rtol=1e-9, atol=1e-14)


def test_scattered_nodes_get_barycentric_weights_through_the_model_file(tmp_path):
    """Training nodes that are not a tensor grid: the recommended fit takes barycentric weights (multilinear ones
    are defined on a grid only) instead of refusing, and the model file keeps the triangulation: the loaded model
    gives the fitted one's estimates (the engines' agreement on barycentric weights: test_numba_barycentric.py)."""
    from dualest.model import fit, load
    from dualest.rom import BarycentricWeights

    def traj(a, b, T=200, ic=0):
        th = 0.2 + 0.1 * a + 0.05 * b
        R = (0.995 + 0.004 * b) * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        M = np.random.default_rng(1).standard_normal((10, 2))
        x, Z = np.array([1.0, 0.3 * ic]), []
        for _ in range(T):
            Z.append(M @ x)
            x = R @ x
        return np.array(Z)

    nodes = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0.4, 0.6], [0.7, 0.2]])
    assert isinstance(for_vector(recommended(), GRID).rom.weights, LinearInterpWeights)  # a grid keeps them
    train = TrajectorySet(np.stack([traj(a, b) for a, b in nodes]), nodes, 0.1, param_names=("a", "b"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)
        model = fit(train, 2, PointSensors((0, 1, 2), 10), 0.01, "recommended")
    w = model.models.polytopic.weights
    assert isinstance(w, BarycentricWeights) and len(w.simplices) >= 4
    model.save(tmp_path / "m.h5")
    again = load(tmp_path / "m.h5")
    assert again.models.polytopic.weights == w
    ys = again.sensors.observe(traj(0.5, 0.3, ic=1))[None] + 0.01 * np.random.default_rng(2).standard_normal((1, 200, 3))
    # the model's error in p is blended on the triangulation too, also for an estimator without weights (MMKF)
    pts = np.random.default_rng(3).uniform(0, 1, size=(20, 2))
    var = np.random.default_rng(4).uniform(0.1, 1.0, size=nodes.shape)
    from dualest.estimators.params import model_error_at

    c = np.asarray(again.models.polytopic.params, dtype=float)  # the nodes in the model's order
    np.testing.assert_allclose(model_error_at(pts, c, var, None), model_error_at(pts, c, var, w), atol=1e-12)
    loaded, fitted = again.run(ys), model.run(ys)
    for k in ("jkf", "mkf"):
        assert np.abs(np.asarray(loaded[k].p) - np.asarray(fitted[k].p)).max() < 1e-12
        assert np.abs(np.asarray(loaded[k].x) - np.asarray(fitted[k].x)).max() < 1e-12
        assert np.all(np.isfinite(np.asarray(loaded[k].p)))
