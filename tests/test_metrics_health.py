"""``metrics.nis_health`` and ``metrics.time_average`` on synthetic data with known answers.

NIS samples are drawn (seeded NumPy) from the chi-square distribution a consistent filter gives,
or from a scaled one; the second half is the steps ``K//2 .. K-1``.
"""

import numpy as np
import pytest
from scipy.stats import chi2

from dualest.evaluate import metrics


def test_nis_per_dof_is_the_second_half_value():
    """First half inconsistent (scaled by 5), second half consistent: nis_per_dof is the second
    half's sum of NIS over its sum of dof, exactly, and near 1."""
    rng = np.random.default_rng(0)
    runs, K, m = 8, 1001, 3  # odd K: the half point matters
    nis = rng.chisquare(m, (runs, K))
    nis[:, : K // 2] *= 5.0
    dof = np.full((runs, K), m)
    dof[:, 7] = 0
    nis[:, 7] = 0.0  # a step with no sensor
    dof[:, K - 3] = 1  # fewer sensors late: the dof are summed, not assumed constant
    nis[:, K - 3] = rng.chisquare(1, runs)
    h = metrics.nis_health(nis, dof)
    want = nis[:, K // 2 :].sum(-1) / dof[:, K // 2 :].sum(-1)
    np.testing.assert_allclose(h["nis_per_dof"], want, rtol=1e-14)
    assert np.all(np.abs(h["nis_per_dof"] - 1.0) < 0.15)  # chi2 mean: 1 per dof, first half excluded
    # the step K // 2 belongs to the second half: a spike there moves the value by spike / dof sum
    spiked = nis.copy()
    spiked[:, K // 2] += 1e4
    h2 = metrics.nis_health(spiked, dof)
    np.testing.assert_allclose(h2["nis_per_dof"] - h["nis_per_dof"], 1e4 / dof[:, K // 2 :].sum(-1), rtol=1e-9)
    spiked = nis.copy()
    spiked[:, K // 2 - 1] += 1e4  # ... and the step before it does not
    np.testing.assert_allclose(metrics.nis_health(spiked, dof)["nis_per_dof"], h["nis_per_dof"], rtol=1e-14)


def test_inconsistent_windows_fraction_near_zero_when_consistent_and_near_one_when_scaled():
    rng = np.random.default_rng(1)
    runs, K, m = 50, 2000, 2  # 20 windows of 100 steps per run, 1000 windows in all
    nis = rng.chisquare(m, (runs, K))
    dof = np.full((runs, K), m)
    h = metrics.nis_health(nis, dof, window=100)
    # each window is outside the two-sided 99.9% interval with probability 0.001: ~1 of 1000
    assert np.mean(h["inconsistent_windows"]) < 0.006
    assert not h["diverging"].any()
    for scale in (3.0, 1.0 / 3.0):  # over- and under-confident (two-sided)
        hs = metrics.nis_health(scale * nis, dof, window=100)
        assert np.mean(hs["inconsistent_windows"]) > 0.99, scale
    # a window with no sensor reporting is never counted as inconsistent
    nis2, dof2 = nis.copy(), dof.copy()
    nis2[:, :100], dof2[:, :100] = 0.0, 0
    assert np.mean(metrics.nis_health(nis2, dof2, window=100)["inconsistent_windows"]) < 0.006
    # the fraction is per run: one run scaled by 3 in half of its windows
    nis3 = nis.copy()
    nis3[0, :1000] *= 3.0
    frac = metrics.nis_health(nis3, dof, window=100)["inconsistent_windows"]
    assert frac[0] >= 0.5 and frac[0] <= 0.55 and np.all(frac[1:] <= 0.1)


def test_window_bounds_are_the_two_sided_chi2_quantiles():
    """One window of 100 steps with dof 2: its sum is inconsistent iff outside chi2(200)'s 0.1% / 99.9% quantiles."""
    lo, hi = chi2.ppf(0.001, 200), chi2.ppf(0.999, 200)
    dof = np.full((4, 100), 2)
    sums = np.array([lo * 0.999, lo * 1.001, hi * 0.999, hi * 1.001])
    nis = np.repeat(sums[:, None] / 100, 100, axis=1)
    np.testing.assert_array_equal(metrics.nis_health(nis, dof, window=100)["inconsistent_windows"], [1.0, 0.0, 0.0, 1.0])


def test_diverging_flags_a_blown_up_last_window_only():
    rng = np.random.default_rng(2)
    runs, K, m = 4, 1000, 2
    nis = rng.chisquare(m, (runs, K))
    dof = np.full((runs, K), m)
    nis[1, -100:] *= 1e4  # run 1 loses track at the end
    nis[2, 300:400] *= 1e4  # run 2 has a bad window but recovers
    nis[3, -1] = np.nan  # run 3 ends in NaN
    h = metrics.nis_health(nis, dof, window=100)
    np.testing.assert_array_equal(h["diverging"], [False, True, False, True])
    # the threshold: 100 times the upper 99.9% bound of the last window's NIS per dof
    bound = chi2.ppf(0.999, 200) / 200
    ok = nis[:1].copy()
    ok[0, -100:] = 0.9 * 100 * bound * m
    bad = nis[:1].copy()
    bad[0, -100:] = 1.1 * 100 * bound * m
    assert not metrics.nis_health(ok, dof[:1], window=100)["diverging"][0]
    assert metrics.nis_health(bad, dof[:1], window=100)["diverging"][0]


@pytest.mark.parametrize("K, want", [(5, (3 + 4 + 5) / 3), (6, (4 + 5 + 6) / 3), (1, 1.0), (2, 2.0)])
def test_second_half_average_starts_at_step_K_half(K, want):
    e = np.arange(1.0, K + 1.0)
    assert metrics.time_average(e, "second_half") == pytest.approx(want, rel=1e-15)
    assert metrics.time_average(e, "all") == pytest.approx((K + 1) / 2, rel=1e-15)
    batch = np.stack([e, 10 * e])  # over the last axis, per row
    np.testing.assert_allclose(metrics.time_average(batch, "second_half"), [want, 10 * want], rtol=1e-15)
    with pytest.raises(ValueError):
        metrics.time_average(e, "first_half")


def test_interval_coverage_is_95_percent_for_calibrated_gaussian_estimates_and_falls_when_overconfident():
    """Estimates drawn from N(p, s^2) with the reported variance s^2 are covered 95% of the time (binomial
    error of 4e5 draws: +-0.001); reporting a variance 4x too small (std halved) covers P(|z| < 0.98) = 67.3%;
    only the second half is counted."""
    from scipy.stats import norm

    rng = np.random.default_rng(3)
    runs, K = 40, 20000
    p = np.linspace(0.1, 0.9, runs)
    s = 0.01 * (1 + np.arange(runs) % 3)
    ph = p[:, None] + s[:, None] * rng.standard_normal((runs, K))
    var = np.broadcast_to((s**2)[:, None], ph.shape)
    cov = metrics.interval_coverage(ph, var, p)
    assert cov.shape == (runs,)
    assert abs(cov.mean() - 0.95) < 0.002
    assert abs(metrics.interval_coverage(ph, var / 4, p).mean() - (2 * norm.cdf(1.96 / 2) - 1)) < 0.003
    ph[:, : K // 2] += 1.0  # the first half is far off: not counted
    assert abs(metrics.interval_coverage(ph, var, p).mean() - 0.95) < 0.003
    assert metrics.interval_coverage(ph, var, p, part="all").mean() < 0.5
    assert metrics.interval_coverage(np.full((1, 4), 0.5), np.zeros((1, 4)), [0.5]).tolist() == [1.0]


def test_at_range_end_marks_exactly_the_clipped_estimates():
    p = np.array([0.2, 0.2 + 1e-6, 0.5, 1.0 - 1e-6, 1.0, 1.3])
    assert metrics.at_range_end(p, (0.2, 1.0)).tolist() == [True, False, False, False, True, True]


def test_a_random_walk_filter_on_a_constant_truth_covers_99_4_percent():
    """Why the adaptive filters' 95% interval over-covers a constant p: their parameter model is a random walk.
    A KF on ``p_k = p_{k-1} + w`` (variance q) seeing ``y = p + v`` (variance s^2) has, for q << s^2, the
    steady-state posterior variance P ~ sqrt(q s^2) and gain K ~ P / s^2; on a constant truth its error is
    ``e_k = (1 - K) e_{k-1} + K v_k``, of variance K s^2 / (2 - K) ~ P / 2.  The interval +-1.96 sqrt(P) then
    holds the truth with probability 2 Phi(1.96 sqrt(2)) - 1 = 99.44%, whatever q: a calibrated 95% needs
    a parameter that really moves."""
    import jax.numpy as jnp
    from scipy.stats import norm

    from dualest.estimators import KFParams
    from dualest.estimators import engine as eng
    from dualest.estimators.spec import rrom_kf

    s2 = 0.04
    want = 2 * norm.cdf(1.96 * np.sqrt(2.0)) - 1
    rng = np.random.default_rng(5)
    for q in (1e-6, 1e-5):
        kp = KFParams(jnp.eye(1), q * jnp.eye(1), jnp.eye(1), s2 * jnp.eye(1), jnp.zeros(1), 0.01 * jnp.eye(1), 0.0)
        ys = 0.3 + np.sqrt(s2) * rng.standard_normal((400, 8000, 1))
        e = eng.run(rrom_kf(), kp, ys)
        cov = metrics.interval_coverage(e.x[..., 0], e.x_var[..., 0], np.full(400, 0.3)).mean()
        assert abs(cov - want) < 0.003, (q, cov)
        assert abs(cov - 0.95) > 0.04  # and far from the nominal 95%


def test_the_parameter_metrics_take_a_true_parameter_that_changes():
    """A jump of p at step 50 tracked with a lag of 10 steps: against the series, the estimate converges at step
    60 and its interval covers exactly the steps it is within 1.96 std; against the constant initial value it
    never converges."""
    K = 100
    truth = np.where(np.arange(K) < 50, 0.3, 0.7)[None]
    p_hat = np.where(np.arange(K) < 60, 0.3, 0.7)[None]
    var = np.full((1, K), 0.01**2)
    assert metrics.convergence_time(p_hat, truth, 0.5, 0.05).tolist() == [30.0]
    assert metrics.convergence_time(p_hat, [0.3], 0.5, 0.05).tolist() == [np.inf]
    np.testing.assert_allclose(metrics.interval_coverage(p_hat, var, truth, part="all"), [0.9])
    np.testing.assert_allclose(metrics.interval_coverage(p_hat, var, [0.3], part="all"), [0.6])
