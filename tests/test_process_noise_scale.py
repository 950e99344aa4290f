"""The polytopic filters' process-noise scale chosen by the known-p filter's leave-one-node-out error.

Oracle: a linear system x' = A(p) x + w, w ~ N(0, s^2 I), in a 6-dimensional subspace that the POD finds exactly.
The joint fit recovers A(p) (to its degree-1 error), so the Kalman filter at p is best with Q = s^2 I, while the
robust model's residual covariance C also holds its mismatch across p: the right scale is about
tr(s^2 I) / tr(C), 1 where A does not depend on p.
"""

import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import pipeline, selection
from dualest.choice import LeaveOneOut, within_one_se
from dualest.data import TrajectorySet
from dualest.errors import ConfigError
from dualest.estimators import engine as eng
from dualest.estimators.spec import multiple_model_kf, rrom_kf
from dualest.rom import LinearInterpWeights, fit_models
from dualest.sensors import PointSensors
from dualest.tuning import (PROCESS_NOISE_SCALES, ProcessNoise, Recipe, RomChoice, StatePrior, Tuning, paper,
                            recommended)

PARAMS = np.repeat([1.0, 2.0, 3.0, 4.0, 5.0], 2)
R, N, T, S_W = 6, 40, 400, 0.01
CHOSEN = ProcessNoise(scale=LeaveOneOut(PROCESS_NOISE_SCALES, "filter"))


def _rotations(thetas, radius=0.999):
    A = np.zeros((2 * len(thetas),) * 2)
    for j, th in enumerate(thetas):
        c, s = np.cos(th), np.sin(th)
        A[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = radius * np.array([[c, -s], [s, c]])
    return A


def _case(dtheta, params=PARAMS):
    """Training data of rotations whose angles move by ``dtheta`` per unit of p, driven by white noise."""
    rng = np.random.default_rng(0)
    M, _ = np.linalg.qr(rng.standard_normal((R, R)))
    A_of_p = lambda p: M @ _rotations([0.2 + dtheta * (p - 3), 0.45 - dtheta * (p - 3), 0.8 + dtheta * (p - 3) / 2]) @ M.T
    basis, _ = np.linalg.qr(rng.standard_normal((N, R)))
    Z = []
    for p in params:
        xs = [rng.standard_normal(R)]
        for _ in range(T - 1):
            xs.append(A_of_p(p) @ xs[-1] + S_W * rng.standard_normal(R))
        Z.append(np.array(xs) @ basis.T)
    train = TrajectorySet(np.array(Z), params, 1.0)
    models = fit_models(train, R, weights=LinearInterpWeights(), local_fit="joint", ridge=LeaveOneOut())
    sensors = PointSensors((1, 7, 19, 33), N)
    tuning = Tuning(state_prior=StatePrior("training-mean"), process_noise=CHOSEN)
    fp = pipeline.filter_params(models, train, sensors, 0.05, tuning)
    rom = RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut((1e-8, 1e-4), "filter"))
    refit = selection.refit_by_filter(models, train, sensors, fp, 0.05, rom, seed=5, process_noise=CHOSEN)
    return train, models, refit, sensors, tuning


@pytest.mark.parametrize("dtheta", [0.0, 0.03], ids=["A independent of p", "A moving with p"])
def test_the_scale_is_where_the_held_out_filter_error_says_the_true_noise_is(dtheta):
    train, models, refit, sensors, tuning = _case(dtheta)
    info = refit.polytopic.fit_info
    errors, chosen = info["loo_filter_error_by_scale"], info["process_noise_scale"]
    oracle = R * S_W**2 / np.trace(np.asarray(models.robust.Q))
    best = min(errors, key=errors.get)
    if dtheta == 0.0:
        assert oracle == pytest.approx(1.0, rel=0.05)  # no mismatch: the robust residuals are the noise
        assert chosen == 1.0 and best == 1.0
    else:
        assert oracle < 0.2  # the mismatch dominates the robust residuals
        assert oracle / 3.2 <= best <= oracle * 3.2  # the criterion's minimum within a grid step of the oracle
        assert chosen in (best, min(s for s in errors if s > best))  # one-SE: the best or the next larger
        assert errors[chosen] < 0.8 * errors[1.0]  # and it does better than the robust noise itself
        assert any("largest within one standard error" in n for n in info["selection_notes"]) == (chosen != best)
    # the chosen scale reaches the filters on A(p) only: rROM-KF and the multiple-model bank keep C
    fp = pipeline.filter_params(refit, train, sensors, 0.05, tuning)
    C = np.asarray(refit.robust.Q)
    np.testing.assert_allclose(fp.adaptive.Q, chosen * C, rtol=1e-12)
    np.testing.assert_allclose(fp.robust.Q, C, rtol=1e-12)
    np.testing.assert_allclose(fp.bank_Q, C, rtol=1e-12)
    np.testing.assert_allclose(eng.params_for(multiple_model_kf(), fp).Q, C, rtol=1e-12)
    np.testing.assert_allclose(eng.params_for(rrom_kf(), fp).Q, C, rtol=1e-12)


@pytest.mark.parametrize("n_values", [3, 4])
def test_with_fewer_than_three_held_out_nodes_the_scale_stays_1(n_values):
    """Three or four training values: one or two interior nodes, whose trajectories share each node's model error;
    their errors' spread cannot show that a scale chosen there holds elsewhere in the range."""
    *_, refit, _, _ = _case(0.03, PARAMS[: 2 * n_values])
    info = refit.polytopic.fit_info
    assert min(info["loo_filter_error_by_scale"], key=info["loo_filter_error_by_scale"].get) < 1.0
    assert info["process_noise_scale"] == 1.0
    assert any(f"{n_values - 2} held-out node" in n and "1 kept" in n for n in info["selection_notes"])


def test_within_one_se_takes_the_largest_candidate_not_told_apart_from_the_best():
    e = np.array([1.0, 2.0, 3.0, 4.0])
    # 0.1 is best; the log-ratios to it decide: 0.3 is worse by 0.025 +- 0.032, 1.0 by 1 +- 0, 3.0 by 2 +- 1.7
    errors = {0.1: e, 0.3: e * np.exp([0.0, 0.1, -0.05, 0.05]), 1.0: e * np.e, 3.0: e * np.exp([5.0, -1, 5, -1])}
    d = np.array([0.0, 0.1, -0.05, 0.05])
    assert d.mean() <= d.std(ddof=1) / 2  # the oracle of the rule for 0.3: within one standard error
    assert within_one_se(errors) == (0.3, 0.1)
    assert within_one_se({1.0: e, 3.0: e * np.exp([2e-3, -1e-3, 0, 0])}) == (3.0, 1.0)
    assert within_one_se({1.0: e, 3.0: e * 1.001}) == (1.0, 1.0)  # worse on every case alike: told apart
    assert within_one_se({1.0: e, 3.0: np.full(4, np.inf)}) == (1.0, 1.0)  # diverged
    assert within_one_se({1.0: e[:1], 3.0: e[:1] * 1.1}) is None  # one case: no spread to judge by
    assert within_one_se({1.0: np.full(4, np.inf), 3.0: np.full(4, np.inf)}) is None


def test_a_chosen_scale_needs_the_filter_chosen_ridge_and_a_filter_criterion():
    with pytest.raises(ConfigError, match="needs RomChoice"):
        Recipe(paper().rom, Tuning(process_noise=CHOSEN))
    with pytest.raises(ConfigError, match="criterion='filter'"):
        ProcessNoise(scale=LeaveOneOut((1.0, 0.1), "one-step"))
    with pytest.raises(ConfigError, match="scale's grid value"):
        ProcessNoise(scale=LeaveOneOut((1.0, -0.1), "filter"))
    rec = recommended()
    assert rec.tuning.process_noise.chosen and not paper().tuning.process_noise.chosen
    assert Recipe.from_dict(rec.to_dict()) == rec


def test_a_saved_model_keeps_the_scale_and_the_banks_unscaled_noise(tmp_path):
    from dualest.model import fit, load

    train, *_ = _case(0.03)
    model = fit(train, R, PointSensors((1, 7, 19, 33), N), 0.05, "recommended")
    fp = model.params
    scale = model.models.polytopic.fit_info["process_noise_scale"]
    assert scale < 1.0
    np.testing.assert_allclose(fp.adaptive.Q, scale * np.asarray(fp.bank_Q), rtol=1e-12)
    model.save(tmp_path / "m.h5")
    again = load(tmp_path / "m.h5")
    np.testing.assert_array_equal(again.params.bank_Q, fp.bank_Q)
    np.testing.assert_array_equal(again.params.adaptive.Q, fp.adaptive.Q)
    assert again.models.polytopic.fit_info["process_noise_scale"] == scale
    ys = again.sensors.observe(train.snapshots[4:6, :100])
    a, b = again.run(ys, ["mmkf"]), model.run(ys, ["mmkf"])
    np.testing.assert_allclose(a["mmkf"].x, b["mmkf"].x, atol=1e-12)
