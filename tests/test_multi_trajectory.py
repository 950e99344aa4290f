"""Several training trajectories at one parameter value (other initial conditions).

The polytopic model's nodes are the distinct parameter values; every trajectory contributes its own
snapshot pairs; leave-one-parameter-out leaves out every trajectory of a node.  Oracles: the numbers
of the one-trajectory-per-p fits frozen from the code before several trajectories per p were
accepted, their independence of the trajectories' order, a block system linear in p that one
trajectory per p cannot identify locally but two can, explicit leave-one-node-out refits, and
pooled least squares being blind to duplicated data.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import estimators as est
from dualest import pipeline, selection
from dualest.choice import LeaveOneOut
from dualest.data import TrajectorySet
from dualest.errors import ConfigError, DataError
from dualest.rom import (
    LinearInterpWeights,
    LiftSystem,
    PolytopicROM,
    dmd,
    fit_joint_operators,
    fit_lift,
    fit_models,
    fit_pod,
    fit_polytopic_rom,
    leave_one_out_residual_cov,
)
from dualest.sensors import PointSensors
from dualest.tuning import ProcessNoise, Reconstruction, RomChoice, StatePrior, Tuning

# --------------------------------------------------------------------------- one trajectory per p

PARAMS = np.array([1.0, 1.5, 2.5, 3.0, 4.0])
SENSORS = (2, 11, 23, 37)


def _oscillations(n=48, T=36, noise=1e-4, seed=0):
    """Snapshots ``(5, T, n)``: a p-dependent mean, three oscillations of unequal cosine and sine
    amplitudes at p-dependent frequencies, two small second harmonics (a quadratic manifold), noise."""
    rng = np.random.default_rng(seed)
    Phi = np.linalg.qr(rng.standard_normal((n, 9)))[0]
    amp = np.array([[1.0, 0.7], [0.5, 0.3], [0.2, 0.12]])
    t = np.arange(T)
    Z = []
    for p in PARAMS:
        om = 0.15 * np.array([1.0, 1.7, 2.9]) * (1 + 0.1 * p)
        ph = rng.uniform(0, 2 * np.pi, 3)
        arg = om[:, None] * t + ph[:, None]
        C = np.concatenate([np.full((1, T), 2.0 + 0.1 * p), amp[:, :1] * np.cos(arg), amp[:, 1:] * np.sin(arg),
                            0.03 * (1 + 0.2 * p) * np.stack([np.cos(2 * arg[0]), np.sin(2 * arg[0])])])
        Z.append((Phi @ C).T + noise * rng.standard_normal((T, n)))
    return np.array(Z)


def _every_fit(ts, base):
    """The results of every fit path on ``ts``; the filters' prior and noise for the filter-chosen
    settings come from ``base`` (the filter's prior is the training mean, summed in the set's order)."""
    out = {}
    lin = LinearInterpWeights()
    for method in ("svd", "gram", "randomized"):
        m = fit_models(ts, 6, method=method, local_rank=5)
        out[f"{method}/dmd/robust.A"] = m.robust.A
        out[f"{method}/dmd/robust.Q"] = m.robust.Q
        out[f"{method}/dmd/U"] = m.robust.U
        out[f"{method}/dmd/ops"] = m.polytopic.operators
        out[f"{method}/dmd/Q"] = m.polytopic.Q
        out[f"{method}/dmd/params"] = m.polytopic.params
        out[f"{method}/dmd/loo_Q"] = leave_one_out_residual_cov(m.polytopic, ts.snapshots, ts.params)
        j = fit_models(ts, 6, method=method, weights=lin, local_fit="joint", ridge=LeaveOneOut())
        out[f"{method}/joint/ops"] = j.polytopic.operators
        out[f"{method}/joint/Q"] = j.polytopic.Q
        out[f"{method}/joint/ridge"] = np.array(j.polytopic.fit_info["ridge"])
        out[f"{method}/joint/scores"] = np.array(list(j.polytopic.fit_info["loo_one_step_error"].values()))
        out[f"{method}/joint/loo_Q"] = leave_one_out_residual_cov(j.polytopic, ts.snapshots, ts.params)
    m = fit_models(ts, 6, method="svd", weights=lin, local_fit="joint", ridge=LeaveOneOut())
    U = m.robust.U
    ops, info = fit_joint_operators([z @ U for z in ts.snapshots], ts.params, 2, LeaveOneOut(), power=0.5)
    out["joint2/ops"] = ops
    out["joint2/scores"] = np.array(list(info["loo_one_step_error"].values()))
    S = 1e-4 * np.eye(6) + 1e-5 * np.ones((6, 6))
    for den in (False, True):
        lift = fit_lift(ts.snapshots, ts.params, U, LeaveOneOut(), S, quadratic=LeaveOneOut(), denoise=den)
        out[f"lift{int(den)}/B"] = lift.B
        # the degrees in p (the frozen numbers predate degree 0 among the candidates, which leaves them unchanged)
        out[f"lift{int(den)}/loo"] = np.array([lift.loo_errors[k] for k in sorted(lift.loo_errors) if k[0] > 0])
        out[f"lift{int(den)}/choice"] = np.array([lift.degree, lift.quadratic])
        if den:
            out["lift1/E"] = lift.E
    sensors = PointSensors(SENSORS, ts.n_space)
    tuning = Tuning(state_prior=StatePrior("training-mean"), process_noise=ProcessNoise("leave-one-out"),
                    reconstruction=Reconstruction("lifted"))
    out["fp/Q_adaptive"] = np.asarray(pipeline.filter_params(m, ts, sensors, 0.01, tuning).adaptive.Q)
    fp = pipeline.filter_params(m, base, sensors, 0.01, tuning)
    choice = RomChoice(lin, "joint", ridge=LeaveOneOut((1e-8, 1e-4, 1e-1), "filter"),
                       coordinate=LeaveOneOut((1.0, 0.5), "filter"))
    refit = selection.refit_by_filter(m, ts, sensors, fp, 0.01, choice, seed=3)
    fi = refit.polytopic.fit_info
    out["refit/ops"] = refit.polytopic.operators
    out["refit/Q"] = refit.polytopic.Q
    out["refit/scores"] = np.array([fi["loo_filter_error"][k] for k in sorted(fi["loo_filter_error"])])
    out["refit/by_power"] = np.array([fi["loo_filter_error_by_power"][k] for k in sorted(fi["loo_filter_error_by_power"])])
    out["refit/choice"] = np.array([fi["ridge"], refit.polytopic.power])
    lifts = selection.fit_lifts(refit, ts, fp, tuning.reconstruction)
    for k in ("rrom-kf", "jkf"):
        out[f"lifts/{k}/B"] = lifts[k].B
    return out


def _fingerprint(a):
    """``(|a|, sum_k a_k cos(0.7 k + 0.3))``: two numbers that move with any entry of ``a``."""
    a = np.asarray(a, dtype=float).ravel()
    return float(np.sqrt(np.sum(a * a))), float(np.sum(a * np.cos(np.arange(a.size) * 0.7 + 0.3)))


# The fingerprints of _every_fit on the sorted set, computed by the code that accepted one trajectory per
# parameter only (trajectories passed sorted by p there); the joint fits' entries (and what depends on them)
# since the ridge is extended beyond the edge of its grid: here the one-step ridge 0.1, the grid's top, became
# 0.316 (dualest.choice).  Tolerance relative to |a|: 1e-12, except where
# the computation amplifies rounding (a relative perturbation of 1e-15 of the snapshots moves the lift's
# leave-one-out errors by 5e-7, its maps by 2e-11; LOOSE holds 100x those).
FROZEN = {
    "svd/dmd/robust.A": (2.4171949284904235, 0.1823579890951642),
    "svd/dmd/robust.Q": (0.005165966456531909, 0.004747266568529259),
    "svd/dmd/U": (2.4494897427831797, -1.161666784661528),
    "svd/dmd/ops": (5.020373366062152, -3.0128343674294342),
    "svd/dmd/Q": (0.017538030173254532, 0.01726065697411276),
    "svd/dmd/params": (5.873670062235365, -4.7650430355278495),
    "svd/dmd/loo_Q": (0.022784872972746097, 0.02305569843868298),
    "svd/joint/ops": (5.4039359049178435, 0.9114224280642765),
    "svd/joint/Q": (0.005149577062016556, 0.004718415186773314),
    "svd/joint/ridge": (0.316227766016838, 0.3021039237505596),
    "svd/joint/scores": (0.004105179706024488, 0.001353086657002598),
    "svd/joint/loo_Q": (0.00528090762340244, 0.004868658790296639),
    "gram/dmd/robust.A": (2.41719492849043, 0.18235798909518575),
    "gram/dmd/robust.Q": (0.005165966456531996, 0.0047472665685293495),
    "gram/dmd/U": (2.449489742783183, -1.1616667846615354),
    "gram/dmd/ops": (5.020373366062168, -3.012834367429419),
    "gram/dmd/Q": (0.01753803017325485, 0.017260656974113088),
    "gram/dmd/params": (5.873670062235365, -4.7650430355278495),
    "gram/dmd/loo_Q": (0.022784872972746454, 0.023055698438683263),
    "gram/joint/ops": (5.403935904917843, 0.9114224280642821),
    "gram/joint/Q": (0.005149577062016641, 0.0047184151867733955),
    "gram/joint/ridge": (0.316227766016838, 0.3021039237505596),
    "gram/joint/scores": (0.004105179706024561, 0.0013530866570026208),
    "gram/joint/loo_Q": (0.005280907623402532, 0.004868658790296729),
    "randomized/dmd/robust.A": (2.4171949284904217, 0.18235798909516354),
    "randomized/dmd/robust.Q": (0.005165966456531902, 0.004747266568529249),
    "randomized/dmd/U": (2.4494897427831783, -1.161666784661532),
    "randomized/dmd/ops": (5.020373366062163, -3.012834367429448),
    "randomized/dmd/Q": (0.017538030173254535, 0.017260656974112734),
    "randomized/dmd/params": (5.873670062235365, -4.7650430355278495),
    "randomized/dmd/loo_Q": (0.022784872972746055, 0.023055698438682805),
    "randomized/joint/ops": (5.403935904917844, 0.9114224280642627),
    "randomized/joint/Q": (0.005149577062016547, 0.004718415186773295),
    "randomized/joint/ridge": (0.316227766016838, 0.3021039237505596),
    "randomized/joint/scores": (0.004105179706024481, 0.0013530866570025963),
    "randomized/joint/loo_Q": (0.005280907623402431, 0.004868658790296621),
    "joint2/ops": (5.403691274412486, 0.9103123682703707),
    "joint2/scores": (0.004362982920847718, 0.001170696601098188),
    "lift0/B": (0.5917318651505813, -0.5551708662745471),
    "lift0/loo": (0.01284843314459807, -0.011807616890009802),
    "lift0/choice": (2.0, 1.910672978251212),
    "lift1/B": (0.5917318651505813, -0.5551708662745471),
    "lift1/loo": (0.013154546370754562, -0.012045739934155883),
    "lift1/choice": (2.0, 1.910672978251212),
    "lift1/E": (2.5140432002638056, -2.4548351417118117),
    "fp/Q_adaptive": (0.00528090762340244, 0.004868658790296639),
    "refit/ops": (5.406002391133127, 0.9215096936006117),
    "refit/Q": (0.00512061492294382, 0.004732976576010808),
    "refit/scores": (0.003249815079594526, 0.002333847042133276),
    "refit/by_power": (0.0024988328094437498, 0.0026524283388210273),
    "refit/choice": (1.0, 0.5403023154215046),
    "lifts/rrom-kf/B": (0.029090016976893854, 0.005817789795242792),
    "lifts/jkf/B": (5.864943963514416, -8.336761304830995),
}
LOOSE = {"lift0/loo": 5e-5, "lift1/loo": 5e-5, "lift0/B": 2e-9, "lift1/B": 2e-9, "lift1/E": 2e-9,
         "lifts/rrom-kf/B": 2e-9, "lifts/jkf/B": 2e-9}


@pytest.fixture(scope="module")
def one_per_p():
    ts = TrajectorySet(_oscillations(), PARAMS, 1.0)
    return ts, _every_fit(ts, ts)


def test_one_trajectory_per_p_gives_the_frozen_numbers(one_per_p):
    _, got = one_per_p
    assert set(got) == set(FROZEN)
    for k, (norm, wsum) in FROZEN.items():
        tol = LOOSE.get(k, 1e-12) * norm
        n, w = _fingerprint(got[k])
        assert abs(n - norm) <= tol and abs(w - wsum) <= tol, (k, (n, w), (norm, wsum))
    np.testing.assert_array_equal(got["svd/dmd/params"], PARAMS)


def test_one_trajectory_per_p_does_not_depend_on_the_order(one_per_p):
    ts, got = one_per_p
    shuffled = _every_fit(ts.select([3, 0, 4, 2, 1]), ts)
    for k in got:
        np.testing.assert_array_equal(shuffled[k], got[k], err_msg=k)
    # the model's own order of nodes: one trajectory each, in the order of rom.params
    rom = fit_models(ts, 6, method="svd", local_rank=5).polytopic
    np.testing.assert_array_equal(leave_one_out_residual_cov(rom, ts.snapshots), got["svd/dmd/loo_Q"])


# --------------------------------------------------------------------------- two trajectories per p

P2 = np.array([1.0, 2.0, 3.0, 4.0, 5.0])


def _block(rng, theta):
    """A 3x3 operator: a damped rotation and a real mode, mixed by a random orthogonal map."""
    M = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    c, s = np.cos(theta), np.sin(theta)
    return M @ np.array([[0.99 * c, -0.99 * s, 0.0], [0.99 * s, 0.99 * c, 0.0], [0.0, 0.0, 0.95]]) @ M.T


def _blockdiag(a, b):
    out = np.zeros((6, 6))
    out[:3, :3], out[3:, 3:] = a, b
    return out


def _two_per_p(seed=0, n=40, T=60, poison=None):
    """``x_{k+1} = (B0 + c(p) B1) x_k`` noise-free, two block-diagonal blocks kept by every A(p): each
    trajectory starts in one block's subspace and stays there (rank 3 alone), the two at a p together
    span all six.  Trajectories in the order [(p1, a), (p1, b), (p2, a), ...]; ``poison = (i, E)``
    replaces the operator of node i's second trajectory by ``A(p_i) + E``."""
    rng = np.random.default_rng(seed)
    B0 = _blockdiag(_block(rng, 0.3), _block(rng, 0.7))
    B1 = 0.02 * _blockdiag(rng.standard_normal((3, 3)), rng.standard_normal((3, 3)))
    A_of_p = lambda p: B0 + (2 * p - P2[0] - P2[-1]) / (P2[-1] - P2[0]) * B1
    basis = np.linalg.qr(rng.standard_normal((n, 6)))[0]
    Z, ps = [], []
    for i, p in enumerate(P2):
        for k in range(2):
            A = A_of_p(p) + (poison[1] if poison is not None and poison[0] == i and k == 1 else 0.0)
            x = np.zeros(6)
            x[3 * k : 3 * k + 3] = rng.standard_normal(3)
            xs = [x]
            for _ in range(T - 1):
                xs.append(A @ xs[-1])
            Z.append(np.array(xs) @ basis.T)
            ps.append(p)
    return np.array(Z), np.array(ps), basis, A_of_p, B0, B1


def test_two_trajectories_per_p_identify_a_linear_in_p_system():
    Z, ps, basis, A_of_p, B0, B1 = _two_per_p()
    perm = np.random.default_rng(1).permutation(len(ps))
    ts = TrajectorySet(Z[perm], ps[perm], 1.0)
    with pytest.raises(ConfigError, match="numerical rank"):
        dmd(Z[0], 6)  # one trajectory alone spans three of the six dimensions
    for method in ("svd", "gram"):
        joint = fit_models(ts, 6, weights=LinearInterpWeights(), local_fit="joint", ridge=0.0, method=method)
        local = fit_models(ts, 6, local_rank=6, method=method)
        U = joint.robust.U
        red = lambda A: U.T @ basis @ A @ basis.T @ U  # a true operator in the POD coordinates
        for rom in (joint.polytopic, local.polytopic):
            np.testing.assert_array_equal(rom.params, P2)
            assert rom.operators.shape == (5, 6, 6)
            for i, p in enumerate(P2):
                np.testing.assert_allclose(rom.operators[i], red(A_of_p(p)), atol=1e-9)
            np.testing.assert_allclose(rom.Q, 0.0, atol=1e-20)  # every trajectory under its node's operator
        ops = joint.polytopic.operators
        np.testing.assert_allclose((ops[0] + ops[-1]) / 2, red(B0), atol=1e-9)
        np.testing.assert_allclose((ops[-1] - ops[0]) / 2, red(B1), atol=1e-9)
        # the model fitted without both trajectories of an interior p still predicts them exactly
        np.testing.assert_allclose(leave_one_out_residual_cov(joint.polytopic, ts.snapshots, ts.params), 0.0,
                                   atol=1e-20)
    # the local DMD of a node is the exact DMD of both its trajectories' pairs (never a pair across them)
    both = dmd([Z[2], Z[3]], 6)
    np.testing.assert_allclose(both.project(basis), A_of_p(P2[1]), atol=1e-9)
    np.testing.assert_array_equal(dmd(Z[2:4], 6).operator, both.operator)


@pytest.fixture(scope="module")
def poisoned():
    """Two trajectories per p; node 2's second one from another operator: a fold that kept it would differ."""
    rng = np.random.default_rng(7)
    E = 0.03 * _blockdiag(np.zeros((3, 3)), rng.standard_normal((3, 3)))
    Z, ps, basis, *_ = _two_per_p(seed=2, poison=(2, E))
    return Z, ps


def _pooled_error(xs, A):
    return sum(np.sum((x[1:] - x[:-1] @ A.T) ** 2) for x in xs) / sum(np.sum(x[1:] ** 2) for x in xs)


def test_leave_one_out_leaves_out_every_trajectory_of_a_node(poisoned):
    Z, ps = poisoned
    U = fit_pod(Z, 6).U
    xs = [z @ U for z in Z]
    grid = (1e-8, 1e-4, 1e-2)
    _, info = fit_joint_operators(xs, ps, 1, LeaveOneOut(grid))
    folds = P2[1:-1]
    for lam in grid:
        by_node, by_traj = [], []
        for p in folds:  # the oracle: refit without both trajectories at p, pooled error on both
            keep = np.flatnonzero(ps != p)
            A = fit_joint_operators([xs[j] for j in keep], ps[keep], 1, lam, at=[p])[0][0]
            by_node.append(_pooled_error([xs[j] for j in np.flatnonzero(ps == p)], A))
            for j in np.flatnonzero(ps == p):  # what leaving out one trajectory at a time would score
                keep = [k for k in range(len(xs)) if k != j]
                A = fit_joint_operators([xs[k] for k in keep], ps[keep], 1, lam, at=[p])[0][0]
                by_traj.append(_pooled_error([xs[j]], A))
        assert len(by_node) == 3 and len(by_traj) == 6
        np.testing.assert_allclose(info["loo_one_step_error"][lam], np.mean(by_node), rtol=1e-12)
        assert abs(np.mean(by_traj) - np.mean(by_node)) > 1e-3 * np.mean(by_node)
    # the leave-one-out process noise: both trajectories of each interior node, under the model without them
    for local_fit in ("joint", "dmd"):
        kw = {"ridge": 1e-4} if local_fit == "joint" else {}
        rom = fit_polytopic_rom(Z, ps, 6, weights=LinearInterpWeights(), local_fit=local_fit, basis=U, **kw)
        res = []
        for i, p in enumerate(folds, start=1):
            if local_fit == "joint":
                keep = np.flatnonzero(ps != p)
                A = fit_joint_operators([xs[j] for j in keep], ps[keep], 1, 1e-4, at=[p])[0][0]
            else:
                others = [k for k in range(5) if k != i]
                w = np.asarray(rom.weights(p, jnp.asarray(P2[others]), P2[-1] - P2[0]))
                A = np.tensordot(w, rom.operators[others], axes=1)
            res += [xs[j][1:] - xs[j][:-1] @ A.T for j in np.flatnonzero(ps == p)]
        res = np.concatenate(res)
        assert len(res) == 6 * (Z.shape[1] - 1)
        np.testing.assert_allclose(leave_one_out_residual_cov(rom, Z, ps), res.T @ res / len(res), rtol=1e-10,
                                   atol=1e-20)


def test_lift_leave_one_out_leaves_out_every_trajectory_of_a_node(poisoned):
    Z, ps = poisoned
    U = fit_pod(Z, 4).U  # two of the six dimensions outside the basis: the lift's target
    lift = fit_lift(Z, ps, U, LeaveOneOut((1, 2)), ridge=1e-12)
    assert set(lift.loo_errors) == {(1, False), (2, False)}
    for d in (1, 2):
        errs = []
        for p in P2[1:-1]:
            keep, held = np.flatnonzero(ps != p), np.flatnonzero(ps == p)
            sub = fit_lift(Z[keep], ps[keep], U, d, ridge=1e-12)
            num = sum(np.sum((Z[j] - Z[j] @ U @ U.T - sub.residual(Z[j] @ U, p)) ** 2) for j in held)
            errs.append(num / sum(np.sum(Z[j] ** 2) for j in held))
        np.testing.assert_allclose(lift.loo_errors[(d, False)], np.mean(errs), rtol=1e-6)
    system = LiftSystem(Z, ps, U, 2, False)
    np.testing.assert_array_equal(system.nodes, P2)
    assert [list(g) for g in system.groups] == [[2 * i, 2 * i + 1] for i in range(5)]


def test_filter_chosen_ridge_runs_the_known_p_kf_on_every_trajectory_of_the_held_out_node(poisoned):
    Z, ps = poisoned
    train = TrajectorySet(Z, ps, 1.0)  # sorted: the sensor noise is drawn trajectory by trajectory in this order
    models = fit_models(train, 6, weights=LinearInterpWeights(), local_fit="joint", ridge=LeaveOneOut())
    sensors = PointSensors((1, 7, 19, 33), Z.shape[2])
    fp = pipeline.filter_params(models, train, sensors, 0.01, Tuning(state_prior=StatePrior("training-mean")))
    grid = (1e-8, 1e-2)
    choice = RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut(grid, "filter"))
    refit = selection.refit_by_filter(models, train, sensors, fp, 0.01, choice, seed=5)
    scores = refit.polytopic.fit_info["loo_filter_error"]
    U = models.robust.U
    xs = [z @ U for z in Z]
    r = np.random.default_rng([5, 7919])
    ys = [sensors.observe(z) + 0.01 * r.standard_normal((len(z), 4)) for z in Z]
    ad = fp.adaptive
    kf = jax.jit(est.build(est.rrom_kf()).filter)  # the package's JAX Kalman filter, compiled once
    for lam in grid:
        errs = []
        for p in P2[1:-1]:
            keep = np.flatnonzero(ps != p)
            A = fit_joint_operators([xs[j] for j in keep], ps[keep], 1, lam, at=[p])[0][0]
            kp = est.KFParams(jnp.asarray(A), ad.Q, ad.H, ad.R, ad.m0, ad.P0, jnp.asarray(p))
            for j in np.flatnonzero(ps == p):
                x_hat = np.asarray(kf(kp, jnp.asarray(ys[j])).x)
                e = np.sum((xs[j] - x_hat) ** 2, -1) / np.sum(Z[j] ** 2, -1)
                errs.append(e[len(e) // 2 :].mean())
        assert len(errs) == 6
        np.testing.assert_allclose(scores[lam], np.mean(errs), rtol=1e-8)
    ridge = refit.polytopic.fit_info["ridge"]
    np.testing.assert_array_equal(refit.polytopic.params, P2)
    np.testing.assert_allclose(refit.polytopic.operators, fit_joint_operators(xs, ps, 1, ridge)[0], rtol=1e-12)


# --------------------------------------------------------------------------- duplicated data, errors


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b))


def test_each_trajectory_twice_gives_the_same_models(one_per_p):
    ts, _ = one_per_p
    twice = TrajectorySet(np.concatenate([ts.snapshots, ts.snapshots[::-1]]),
                          np.concatenate([ts.params, ts.params[::-1]]), ts.dt)
    lin = LinearInterpWeights()
    for method in ("svd", "gram"):
        for kw in ({"local_rank": 5}, {"weights": lin, "local_fit": "joint", "ridge": LeaveOneOut()}):
            a, b = fit_models(ts, 6, method=method, **kw), fit_models(twice, 6, method=method, **kw)
            assert _rel(b.robust.A, a.robust.A) < 1e-10 and _rel(b.robust.Q, a.robust.Q) < 1e-9
            assert _rel(b.polytopic.operators, a.polytopic.operators) < 1e-10
            assert _rel(b.polytopic.Q, a.polytopic.Q) < 1e-9
            np.testing.assert_array_equal(b.polytopic.params, a.polytopic.params)
            loo_a = leave_one_out_residual_cov(a.polytopic, ts.snapshots, ts.params)
            assert _rel(leave_one_out_residual_cov(b.polytopic, twice.snapshots, twice.params), loo_a) < 1e-9
            if "ridge" in kw:
                ia, ib = a.polytopic.fit_info, b.polytopic.fit_info
                assert ia["ridge"] == ib["ridge"]
                assert _rel(list(ib["loo_one_step_error"].values()), list(ia["loo_one_step_error"].values())) < 1e-9
    U = fit_models(ts, 6, method="svd").robust.U
    S = 1e-4 * np.eye(6)
    la = fit_lift(ts.snapshots, ts.params, U, LeaveOneOut(), S, quadratic=LeaveOneOut())
    lb = fit_lift(twice.snapshots, twice.params, U, LeaveOneOut(), S, quadratic=LeaveOneOut())
    assert (la.degree, la.quadratic) == (lb.degree, lb.quadratic) and la.loo_errors.keys() == lb.loo_errors.keys()
    assert _rel(lb.B, la.B) < 1e-8
    assert _rel(list(lb.loo_errors.values()), list(la.loo_errors.values())) < 1e-5


def test_parameter_errors_are_named():
    Z, ps, *_ = _two_per_p(T=20)
    with pytest.raises(DataError, match="at least 2 distinct"):
        fit_models(TrajectorySet(Z[:2], ps[:2], 1.0), 3)
    bad = ps.copy()  # the training set itself refuses a non-finite parameter, naming the trajectory
    bad[3] = np.nan
    with pytest.raises(DataError, match=r"trajectory 3 \(nan\)"):
        TrajectorySet(Z, bad, 1.0)
    bad[3], bad[7] = ps[3], np.inf
    with pytest.raises(DataError, match=r"trajectory 7 \(inf\)"):
        TrajectorySet(Z, bad, 1.0)
    with pytest.raises(DataError, match="trajectory 1 is nan"):
        fit_polytopic_rom(Z[:3], [1.0, np.nan, 2.0], 3)
    with pytest.raises(DataError, match="at least 2 distinct"):
        fit_polytopic_rom(Z[:3], [2.0, 2.0, 2.0], 3)
    U = fit_pod(Z, 6).U
    xs = [z @ U for z in Z]
    with pytest.raises(DataError, match="at least 2 distinct"):
        fit_joint_operators(xs[:2], ps[:2], degree=0, ridge=0.0)
    with pytest.raises(DataError, match="three training parameters"):
        fit_joint_operators(xs[:4], ps[:4], ridge=LeaveOneOut())  # four trajectories, two values
    with pytest.raises(DataError, match="trajectory 0 is nan"):
        fit_lift(Z[:4], [np.nan, 1.0, 2.0, 2.0], U[:, :4], 1)
    rom = fit_polytopic_rom(Z, ps, 6, local_fit="joint", ridge=0.0)
    with pytest.raises(DataError, match="not the model's nodes"):
        leave_one_out_residual_cov(rom, Z[2:], ps[2:])
    with pytest.raises(DataError, match="nodes must be distinct"):
        PolytopicROM(U=U, operators=rom.operators[:3], params=np.array([1.0, 1.0, 2.0]), Q=rom.Q)
