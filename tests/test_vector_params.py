"""A parameter of several components (vector p), against oracles.

* weights: multilinear weights reproduce every bilinear function of p exactly on a tensor grid,
  barycentric weights every linear one, softmax at d = 1 is the paper's scalar formula;
* the joint fit recovers a bilinear ``A(p) = B0 + c1 B1 + c2 B2 + c1 c2 B12`` exactly from noise-free data;
* d = 1 through the vector code equals the scalar code (ROM, jKF, mKF, MMKF);
* the jKF at d = 2 equals filterpy's UKF on ``[p; x]`` (same sigma points, the clip applied alike); with a
  prior on p of zero width both adaptive filters are the KF at that p;
* containers: ``TrajectorySet`` with ``params (n, 2)`` and names, round trip through netCDF and xarray;
* the pipeline end to end on a bilinear system: p found, the compiled engine equal to the JAX one.
"""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualest.data import TrajectorySet, load_trajectories, save_trajectories
from dualest.errors import ConfigError, DataError, IdentifiabilityWarning
from dualest.estimators import engine as eng
from dualest.estimators import jax_engine as jx
from dualest.estimators.params import AdaptiveParams, known_p_params
from dualest.estimators.spec import dual_ukf, joint_ukf, multiple_model_kf, rrom_kf
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import (BarycentricWeights, LinearInterpWeights, SoftmaxWeights, fit_joint_operators,
                         fit_polytopic_rom)
from dualest.rom.joint import training_nodes

G1, G2 = np.array([0.0, 1 / 3, 2 / 3, 1.0]), np.array([0.2, 0.3, 0.4])
GRID = np.array([[a, b] for a in G1 for b in G2])
RANGE = np.array([1.0, 0.2])
INSIDE = [np.array(v) for v in ([0.5, 0.33], [0.1, 0.21], [0.9, 0.39], [1 / 3, 0.3], [0.0, 0.25], [0.77, 0.4])]


def bilinear(p):
    return 1.0 + 2.0 * p[..., 0] - 3.0 * p[..., 1] + 5.0 * p[..., 0] * p[..., 1]


@pytest.mark.parametrize("p", INSIDE)
def test_multilinear_weights_reproduce_bilinear_functions(p):
    w = np.asarray(LinearInterpWeights()(jnp.asarray(p), jnp.asarray(GRID), jnp.asarray(RANGE)))
    assert w.min() >= 0 and w.sum() == pytest.approx(1.0, abs=1e-14)
    assert w @ bilinear(GRID) == pytest.approx(bilinear(p), abs=1e-13)
    assert np.count_nonzero(w > 1e-15) <= 4  # the corners of one cell
    np.testing.assert_allclose(w @ GRID, p, atol=1e-14)


@pytest.mark.parametrize("p", INSIDE)
def test_barycentric_weights_reproduce_linear_functions(p):
    rng = np.random.default_rng(0)
    nodes = np.vstack([GRID[[0, 2, 9, 11]], rng.uniform([0, 0.2], [1, 0.4], size=(6, 2))])  # corners + scattered
    wf = BarycentricWeights.on(nodes)
    w = np.asarray(wf(jnp.asarray(p), jnp.asarray(nodes), jnp.asarray(RANGE)))
    assert w.min() >= 0 and w.sum() == pytest.approx(1.0, abs=1e-14)
    assert np.count_nonzero(w > 1e-15) <= 3
    np.testing.assert_allclose(w @ nodes, p, atol=1e-13)
    lin = 2.0 + nodes @ np.array([1.5, -4.0])
    assert w @ lin == pytest.approx(2.0 + p @ np.array([1.5, -4.0]), abs=1e-13)


def test_softmax_vector_distance_at_one_component_is_the_scalar_formula():
    c = jnp.asarray(G1 * 50 + 50)
    for p in (50.0, 63.0, 81.0, 100.0):
        scalar = SoftmaxWeights()(jnp.asarray(p), c, 50.0)
        vector = SoftmaxWeights()(jnp.asarray([p]), c[:, None], jnp.asarray([50.0]))
        np.testing.assert_array_equal(np.asarray(scalar), np.asarray(vector))
    # two components: the distance is normalised per component (a change of units of one does nothing)
    w1 = SoftmaxWeights()(jnp.asarray([0.5, 0.33]), jnp.asarray(GRID), jnp.asarray(RANGE))
    scale = np.array([1.0, 1000.0])
    w2 = SoftmaxWeights()(jnp.asarray([0.5, 330.0]), jnp.asarray(GRID * scale), jnp.asarray(RANGE * scale))
    np.testing.assert_allclose(np.asarray(w1), np.asarray(w2), rtol=1e-12)


def test_multilinear_weights_refuse_nodes_off_a_tensor_grid():
    rng = np.random.default_rng(1)
    Z = rng.standard_normal((11, 6, 3))
    with pytest.raises(DataError, match="tensor grid"):
        fit_polytopic_rom(Z, GRID[:-1], 3, weights=LinearInterpWeights(), basis=np.eye(3))


# ------------------------------------------------------------------ the joint fit


def _bilinear_system(r=3, seed=0, scale=0.05):
    rng = np.random.default_rng(seed)
    B = [0.5 * np.eye(r)] + [scale * rng.standard_normal((r, r)) for _ in range(3)]

    def A(p):
        c1 = (2 * p[0] - G1[0] - G1[-1]) / (G1[-1] - G1[0])
        c2 = (2 * p[1] - G2[0] - G2[-1]) / (G2[-1] - G2[0])
        return B[0] + c2 * B[1] + c1 * B[2] + c1 * c2 * B[3]

    return A


def test_joint_fit_recovers_a_bilinear_model_exactly():
    A = _bilinear_system()
    rng = np.random.default_rng(2)
    xs, ps = [], []
    for p in GRID:
        for _ in range(2):  # two short trajectories per node from random states: full rank, no noise
            x = [rng.standard_normal(3)]
            for _ in range(4):
                x.append(A(p) @ x[-1])
            xs.append(np.array(x))
            ps.append(p)
    perm = rng.permutation(len(xs))
    ops, info = fit_joint_operators([xs[i] for i in perm], np.array(ps)[perm], degree=1, ridge=0.0)
    nodes = training_nodes(np.array(ps)).values
    np.testing.assert_array_equal(nodes, GRID)  # lexicographic, whatever the order of the trajectories
    for op, p in zip(ops, nodes):
        np.testing.assert_allclose(op, A(p), atol=1e-10)
    off = np.array([[0.5, 0.33], [0.1, 0.21]])
    at, _ = fit_joint_operators([xs[i] for i in perm], np.array(ps)[perm], degree=1, ridge=0.0, at=off)
    for op, p in zip(at, off):
        np.testing.assert_allclose(op, A(p), atol=1e-10)
    # the model between the nodes is the multilinear blend of the node operators: exactly the same operator
    rom = fit_polytopic_rom(np.stack([x @ np.eye(3) for x in xs]), np.array(ps), 3, weights=LinearInterpWeights(),
                            basis=np.eye(3), local_fit="joint", ridge=0.0)
    for p in off:
        np.testing.assert_allclose(np.asarray(rom.operator(jnp.asarray(p))), A(p), atol=1e-10)
    # leave-one-out of the ridge holds out the interior nodes (inside the range in every component)
    assert training_nodes(GRID).interior.tolist() == [4, 7]
    with pytest.raises(ConfigError, match="degree"):
        fit_joint_operators(xs, ps, degree=3, ridge=0.0)  # only three values of the second component


# ------------------------------------------------------------------ filters: d = 1 equals the scalar code


def _scalar_and_vector(seed=3, q=4, r=3, m=2, T=60):
    rng = np.random.default_rng(seed)
    centers = np.linspace(0.2, 0.8, q)
    ops = np.stack([0.9 * np.eye(r) + 0.2 * c * rng.standard_normal((r, r)) / np.sqrt(r) for c in centers])
    H = rng.standard_normal((m, r))
    common = dict(operators=jnp.asarray(ops), Q=0.01 * jnp.eye(r), H=jnp.asarray(H), R=0.04 * jnp.eye(m),
                  m0=jnp.zeros(r), P0=jnp.eye(r), p_changes=jnp.asarray(0.0))
    scalar = AdaptiveParams(centers=jnp.asarray(centers), p0=jnp.asarray(0.5), p_var0=jnp.asarray(0.03),
                            q_p=jnp.asarray(1e-6), **common)
    vector = AdaptiveParams(centers=jnp.asarray(centers[:, None]), p0=jnp.asarray([0.5]), p_var0=jnp.asarray([0.03]),
                            q_p=jnp.asarray([1e-6]), **common)
    x, ys = rng.standard_normal(r), []
    A = ops[1]
    for _ in range(T):
        x = A @ x + 0.1 * rng.standard_normal(r)
        ys.append(H @ x + 0.2 * rng.standard_normal(m))
    ys = np.array(ys)
    ys[5, 0] = np.nan  # a missing sensor
    return scalar, vector, jnp.asarray(ys)


RECURRENT = dataclasses.replace(dual_ukf(SoftmaxWeights()), mkf=dataclasses.replace(dual_ukf().mkf, sensitivity="recurrent"))


@pytest.mark.parametrize("spec, changes", [(joint_ukf(LinearInterpWeights()), 0.0), (joint_ukf(LinearInterpWeights()), 1.0),
                                           (joint_ukf(SoftmaxWeights()), 1.0), (dual_ukf(LinearInterpWeights()), 1.0),
                                           (multiple_model_kf(), 0.0), (RECURRENT, 0.0)],
                         ids=["jkf-linear", "jkf-linear-changes", "jkf-softmax-changes", "mkf-changes", "mmkf",
                              "mkf-recurrent"])
def test_one_component_vector_equals_the_scalar_filters(spec, changes):
    scalar, vector, ys = _scalar_and_vector()
    scalar, vector = scalar._replace(p_changes=jnp.asarray(changes)), vector._replace(p_changes=jnp.asarray(changes))
    a = eng.build(spec).filter(scalar, ys)
    b = eng.build(spec).filter(vector, ys)
    assert b.p.shape == (ys.shape[0], 1) and a.p.shape == (ys.shape[0],)
    np.testing.assert_allclose(np.asarray(b.p)[:, 0], np.asarray(a.p), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(np.asarray(b.p_var)[:, 0], np.asarray(a.p_var), rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.x_var), np.asarray(a.x_var), rtol=1e-11, atol=1e-14)


# ------------------------------------------------------------------ filters at d = 2


def _two_component(seed=4, r=3, m=3, T=80, p_true=(0.6, 0.27)):
    A = _bilinear_system(r, seed, scale=0.15)
    rng = np.random.default_rng(seed)
    H = rng.standard_normal((m, r))
    ops = np.stack([A(p) for p in GRID])
    params = AdaptiveParams(
        operators=jnp.asarray(ops), centers=jnp.asarray(GRID), Q=0.09 * jnp.eye(r), H=jnp.asarray(H),
        R=0.01 * jnp.eye(m), m0=jnp.zeros(r), P0=jnp.eye(r), p0=jnp.asarray(GRID.mean(axis=0)),
        p_var0=jnp.asarray(RANGE**2 / 12), q_p=jnp.asarray((1e-4 * RANGE) ** 2), p_changes=jnp.asarray(0.0))
    x, ys = 3.0 * rng.standard_normal(r), []
    for _ in range(T):
        x = A(np.asarray(p_true)) @ x + 0.3 * rng.standard_normal(r)
        ys.append(H @ x + 0.1 * rng.standard_normal(m))
    return params, jnp.asarray(np.array(ys))


def test_joint_ukf_at_two_components_equals_filterpy():
    from filterpy.kalman import MerweScaledSigmaPoints as FPSigma
    from filterpy.kalman import UnscentedKalmanFilter

    params, ys = _two_component()
    wf = LinearInterpWeights()
    ours = eng.build(joint_ukf(wf)).filter(params, ys)
    d, r = 2, params.m0.shape[0]
    lo, hi = GRID.min(axis=0), GRID.max(axis=0)

    def A_np(p):
        w = np.asarray(wf(jnp.asarray(np.clip(p, lo, hi)), params.centers, jnp.asarray(hi - lo)))
        return np.tensordot(w, np.asarray(params.operators), axes=1)

    n = d + r
    ukf = UnscentedKalmanFilter(n, ys.shape[1], 1.0, hx=lambda s: np.asarray(params.H) @ s[d:],
                                fx=lambda s, dt: np.concatenate([s[:d], A_np(s[:d]) @ s[d:]]),
                                points=FPSigma(n, alpha=1.0, beta=2.0, kappa=0.0))
    ukf.x = np.concatenate([np.asarray(params.p0), np.asarray(params.m0)])
    ukf.P = np.zeros((n, n))
    ukf.P[:d, :d] = np.diag(np.asarray(params.p_var0))
    ukf.P[d:, d:] = np.asarray(params.P0)
    ukf.Q = np.zeros((n, n))
    ukf.Q[:d, :d] = np.diag(np.asarray(params.q_p))
    ukf.Q[d:, d:] = np.asarray(params.Q)
    ukf.R = np.asarray(params.R)
    ps = []
    for y in np.asarray(ys):
        ukf.predict()
        ukf.update(y)
        ukf.x[:d] = np.clip(ukf.x[:d], lo, hi)
        ps.append(ukf.x[:d].copy())
    np.testing.assert_allclose(np.asarray(ours.p), np.array(ps), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(ours.x)[-1], ukf.x[d:], rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("spec", [joint_ukf(LinearInterpWeights()), dual_ukf(LinearInterpWeights())], ids=["jkf", "mkf"])
def test_a_prior_on_p_of_no_width_is_the_known_p_kf(spec):
    params, ys = _two_component()
    p = jnp.asarray([0.6, 0.27])
    # a prior of (numerically) no width and no walk: the sigma points' Cholesky factor stays defined
    pinned = params._replace(p0=p, p_var0=jnp.full(2, 1e-30), q_p=jnp.zeros(2))
    kf = eng.build(rrom_kf()).filter(jax.tree_util.tree_map(lambda a: a[0], known_p_params(params, spec.weights, p[None])),
                                     ys)
    out = eng.build(spec).filter(pinned, ys)
    np.testing.assert_allclose(np.asarray(out.x), np.asarray(kf.x), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.asarray(out.p)[-1], np.asarray(p), atol=1e-9)
    assert np.asarray(kf.p).shape == (ys.shape[0], 2)


@pytest.mark.parametrize("spec", [joint_ukf(LinearInterpWeights()), dual_ukf(LinearInterpWeights()),
                                  multiple_model_kf()], ids=["jkf", "mkf", "mmkf"])
def test_two_component_filters_find_p(spec):
    params, ys = _two_component(T=1000)
    out = eng.run(spec, params, np.asarray(ys)[None], engine="jax")
    assert out.p.shape == (1, 1000, 2) and out.p_var.shape == (1, 1000, 2)
    err = np.abs(out.p[0, -1] - np.array([0.6, 0.27]))
    if spec.kind == "mmkf":  # the bank picks the nearest node, (2/3, 0.3)
        np.testing.assert_allclose(out.p[0, -1], [2 / 3, 0.3], atol=0.005)
    else:
        assert np.all(err / RANGE < 0.06) and np.all(err < 3 * np.sqrt(out.p_var[0, -1])), err
    assert np.all(out.p_var[0, -1] < out.p_var[0, 0])


# ------------------------------------------------------------------ containers and the pipeline


def test_trajectory_set_with_a_vector_parameter_round_trips(tmp_path):
    rng = np.random.default_rng(5)
    ts = TrajectorySet(rng.standard_normal((4, 6, 3)), GRID[[0, 1, 3, 4]], 0.1, param_names=("nu", "omega"),
                       coords={"x": np.arange(3.0)})
    assert ts.n_params == 2 and ts.true_params.shape == (4, 6, 2)
    back = load_trajectories(save_trajectories(ts, tmp_path / "v.nc"))
    np.testing.assert_array_equal(back.params, ts.params)
    assert back.param_names == ("nu", "omega")
    da = ts.unflatten(ts.snapshots)
    again = TrajectorySet.from_xarray(da.to_dataset(name="u"), param=("nu", "omega"))
    np.testing.assert_array_equal(again.params, ts.params)
    assert again.param_names == ("nu", "omega") and set(again.coords) == {"x"}
    with pytest.raises(DataError, match="param_names"):
        TrajectorySet(ts.snapshots, ts.params, 0.1, param_names=("nu",))
    with pytest.raises(DataError, match=r"\(4, d\)"):
        TrajectorySet(ts.snapshots, np.zeros((4, 2, 1)), 0.1)
    with pytest.raises(DataError, match="scalar parameter"):
        TrajectorySet(ts.snapshots, ts.params, 0.1, param_series=np.zeros((4, 6)))


def test_pipeline_fits_and_runs_a_two_component_system():
    from dualest import pipeline
    from dualest.sensors import PointSensors
    from dualest.choice import LeaveOneOut
    from dualest.tuning import RomChoice, Tuning

    A = _bilinear_system(3, 6, scale=0.15)
    rng = np.random.default_rng(6)
    basis = np.linalg.qr(rng.standard_normal((12, 3)))[0]  # states in a 3-D subspace of 12 values
    snaps, ps = [], []
    for p in GRID:
        x, z = 3.0 * rng.standard_normal(3), []
        for _ in range(200):
            x = A(p) @ x + 0.3 * rng.standard_normal(3)
            z.append(basis @ x)
        snaps.append(z)
        ps.append(p)
    train = TrajectorySet(np.array(snaps), np.array(ps), 0.1, param_names=("a", "b"))
    models = pipeline.fit_roms(train, 3, RomChoice(weights=LinearInterpWeights(), local_fit="joint", degree=1,
                                                   ridge=LeaveOneOut()))
    assert models.polytopic.fit_info["ridge"] > 0  # chosen by leave-one-out over the interior nodes
    assert models.polytopic.n_params == 2 and models.polytopic.operators.shape == (12, 3, 3)
    fp = pipeline.filter_params(models, train, PointSensors((0, 5, 9), 12), 0.05, Tuning())
    assert fp.adaptive.p0.shape == (2,) and fp.adaptive.q_p.shape == (2,)
    p_true = np.array([[0.5, 0.33], [0.2, 0.25]])
    ys = []
    for p in p_true:
        x, y = 3.0 * rng.standard_normal(3), []
        for _ in range(1000):
            x = A(p) @ x + 0.3 * rng.standard_normal(3)
            y.append((basis @ x)[[0, 5, 9]] + 0.05 * rng.standard_normal(3))
        ys.append(y)
    wf = models.polytopic.weights
    specs = (joint_ukf(wf), dual_ukf(wf), rrom_kf(), dataclasses.replace(rrom_kf(), id="known-p-kf", params="known-p",
                                                                        weights=wf))
    out = pipeline.run(fp, np.array(ys), specs, p_true=p_true, engine="jax")
    assert out["known-p-kf"].p.shape == (2, 1000, 2)
    np.testing.assert_allclose(out["known-p-kf"].p[:, 0], p_true)
    for key in ("jkf", "mkf"):
        err = np.abs(out[key].p[:, -1] - p_true)
        assert np.all(err / RANGE < 0.15) and np.all(err < 3 * np.sqrt(out[key].p_var[:, -1])), (key, err)
    fast = pipeline.run(fp, np.array(ys), specs, p_true=p_true, engine="numba")  # the compiled engine: the same
    for key in out:
        for field in ("x", "p", "p_var", "nis"):
            np.testing.assert_allclose(getattr(fast[key], field), getattr(out[key], field), rtol=1e-8, atol=1e-9,
                                       err_msg=f"{key}.{field}")
    with pytest.raises(DataError, match=r"\(2, 2\)"):
        pipeline.run(fp, np.array(ys), specs, p_true=np.array([0.5, 0.2]), engine="jax")


def test_fit_warns_about_a_component_the_sensors_cannot_see():
    """A system whose second component does nothing: the fit's Fisher information names it."""
    from dualest.model import fit
    from dualest.sensors import PointSensors

    rng = np.random.default_rng(8)
    B0, B1 = 0.5 * np.eye(3), 0.15 * rng.standard_normal((3, 3))
    basis = np.linalg.qr(rng.standard_normal((12, 3)))[0]
    snaps = []
    for p in GRID:
        A = B0 + (2 * p[0] - 1) * B1  # no dependence on p[1]
        x, z = 3.0 * rng.standard_normal(3), []
        for _ in range(600):
            x = A @ x + 0.3 * rng.standard_normal(3)
            z.append(basis @ x)
        snaps.append(z)
    train = TrajectorySet(np.array(snaps), GRID, 0.1, param_names=("seen", "unseen"))
    with pytest.warns(IdentifiabilityWarning, match="cannot tell unseen apart"):  # and only it
        fit(train, 3, PointSensors((0, 5, 9), 12), 0.05, "recommended")


def test_model_file_and_cli_take_a_vector_parameter(tmp_path):
    """``dualest fit --param a,b`` -> a model file -> ``estimate``: p of two components through the whole tool."""
    import xarray as xr

    from dualest import cli
    from dualest.estimates_io import estimates_dataset
    from dualest.model import fit, load
    from dualest.sensors import PointSensors

    A = _bilinear_system(3, 7, scale=0.15)
    rng = np.random.default_rng(7)
    basis = np.linalg.qr(rng.standard_normal((12, 3)))[0]

    def run(p, n):
        x, z = 3.0 * rng.standard_normal(3), []
        for _ in range(n):
            x = A(p) @ x + 0.3 * rng.standard_normal(3)
            z.append(basis @ x)
        return np.array(z)

    train = TrajectorySet(np.stack([run(p, 600) for p in GRID]), GRID, 0.1, param_names=("a", "b"))
    sensors = PointSensors((0, 5, 9), 12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IdentifiabilityWarning)  # its verdict is tested above
        model = fit(train, 3, sensors, 0.05, "recommended")
    # the filter-chosen ridge, the model's error per component and the lift's degree in p apply to a vector p
    assert model.recipe.rom.ridge.criterion == "filter" and model.recipe.rom.coordinate is None
    assert model.models.polytopic.fit_info["ridge_criterion"] == "loo-filter"
    assert np.shape(model.params.p_model_var) == GRID.shape
    assert set(model.lifts) >= {"jkf", "mkf", "rrom-kf"} and model.lifts["rrom-kf"].degree == 0
    assert model.lifts["jkf"].degree in (1, 2)  # by leave-one-out: a 4 x 3 grid determines degrees 1 and 2
    path = model.save(tmp_path / "m.h5")
    back = load(path)
    np.testing.assert_array_equal(back.models.polytopic.params, GRID)
    np.testing.assert_array_equal(back.params.p_model_var, model.params.p_model_var)
    assert back.info()["parameter_names"] == ["a", "b"] and back.info()["training_range"] == [[0.0, 0.2], [1.0, 0.4]]
    ys = np.stack([run(np.array([0.5, 0.33]), 300)[:, [0, 5, 9]] + 0.05 * rng.standard_normal((300, 3))])
    est = back.run(ys, ["jkf", "mkf"], engine="jax")
    ds = estimates_dataset(back, est)
    assert ds["p"].dims == ("estimator", "stream", "time", "component")
    assert list(ds["component"].values) == ["a", "b"]
    # the CLI: the training set as a netCDF with one coordinate per component
    ds_train = train.unflatten(train.snapshots).to_dataset(name="u")
    ds_train.to_netcdf(tmp_path / "train.nc", engine="h5netcdf")
    rc = cli.main(["fit", str(tmp_path / "train.nc"), "-o", str(tmp_path / "cli.h5"), "--param", "a,b", "--rank", "3",
                   "--sensors", "0,5,9", "--noise-std", "0.05"])
    assert rc == 0
    np.testing.assert_allclose(load(tmp_path / "cli.h5").models.polytopic.operators, back.models.polytopic.operators,
                               rtol=1e-10, atol=1e-12)
    assert cli.main(["info", str(tmp_path / "cli.h5")]) == 0
    xr.Dataset({"y": (("stream", "time", "sensor"), ys)}).to_netcdf(tmp_path / "y.nc", engine="h5netcdf")
    rc = cli.main(["estimate", str(tmp_path / "cli.h5"), str(tmp_path / "y.nc"), "-o", str(tmp_path / "est.nc"),
                   "--estimator", "jkf", "--engine", "jax"])
    assert rc == 0
    with xr.open_dataset(tmp_path / "est.nc", engine="h5netcdf") as out:
        np.testing.assert_allclose(out["p"].sel(estimator="jkf").values[0], est["jkf"].p[0], rtol=1e-6, atol=1e-8)
