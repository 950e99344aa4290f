"""The model's parameter coordinate g(p) (a power or the log of p, rom.param_coordinate): closed forms,
the compiled weights and their derivative against JAX, the compiled filters against the JAX ones, and
the errors for parameters it cannot map."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import estimators as est
from dualest import fast
from dualest._numba.weights import _dweights_into, _weights_into
from dualest.errors import ConfigError
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, PolytopicROM, SoftmaxWeights, fit_joint_operators, param_coordinate

from test_fast import compare, random_problem

POWERS = [0.0, -1.0, 0.5, -2.0]


@pytest.mark.parametrize("power", POWERS + [1.0])
def test_coordinate_keeps_the_ends_is_increasing_and_affine_in_the_power(power):
    lo, hi = 50.0, 100.0
    p = np.linspace(lo, hi, 41)
    g = param_coordinate(p, lo, hi, power)
    assert g[0] == lo and abs(g[-1] - hi) < 1e-12 and np.all(np.diff(g) > 0)
    h = np.log(p) if power == 0.0 else p**power
    # g is the affine map of h(p) that sends [h(lo), h(hi)] to [lo, hi]
    slope = (g[-1] - g[0]) / (h[-1] - h[0])
    np.testing.assert_allclose(g, lo + slope * (h - h[0]), rtol=1e-13)
    # the JAX and numpy paths agree
    np.testing.assert_allclose(np.asarray(param_coordinate(jnp.asarray(p), lo, hi, power)), g, rtol=1e-15)


def test_log_coordinate_between_two_nodes():
    """Closed form: hat weights at 65 between nodes 60 and 70 in log Re."""
    w = np.asarray(LinearInterpWeights(0.0)(65.0, jnp.asarray([50.0, 60.0, 70.0, 100.0]), 50.0))
    t = np.log(65 / 60) / np.log(70 / 60)
    np.testing.assert_allclose(w, [0.0, 1.0 - t, t, 0.0], rtol=1e-14)
    assert t > 0.5  # log Re puts 65 past the midpoint


WEIGHTS = [SoftmaxWeights(1e-2, power=0.0), SoftmaxWeights(0.3, power=-1.0), LinearInterpWeights(0.0),
           LinearInterpWeights(-1.0), LinearInterpWeights(0.5)]
IDS = ["softmax-log", "softmax0.3-inv", "linear-log", "linear-inv", "linear-sqrt"]


@pytest.mark.parametrize("weights", WEIGHTS, ids=IDS)
def test_compiled_weights_and_derivative_are_jax(weights):
    centers = np.array([1.0, 2.2, 2.9, 4.0])
    kind, eps, power = fast.weight_spec(weights)
    assert power == weights.power
    jw = jax.jit(lambda p: weights(jnp.clip(p, centers[0], centers[-1]), jnp.asarray(centers), 3.0))
    jd = jax.jit(jax.jacfwd(lambda p: weights(jnp.clip(p, centers[0], centers[-1]), jnp.asarray(centers), 3.0)))
    w, dw = np.empty(4), np.empty(4)
    for p in [0.5, 1.0, 1.0 + 1e-12, 1.5, 2.2, 2.2 - 1e-12, 2.55, 2.9, 3.5, 4.0 - 1e-12, 4.0, 4.5]:
        _weights_into(p, centers, kind, eps, power, w)
        np.testing.assert_allclose(w, np.asarray(jw(jnp.float64(p))), rtol=1e-12, atol=1e-14, err_msg=f"p = {p}")
        _dweights_into(p, centers, kind, eps, power, w, dw)
        np.testing.assert_allclose(dw, np.asarray(jd(jnp.float64(p))), rtol=1e-11, atol=1e-14, err_msg=f"p = {p}")


def _positive(params):
    """random_problem's centers span [-1, 2]: shift them (and the prior) to [1, 4]."""
    return params._replace(centers=params.centers + 2.0, p0=params.p0 + 2.0)


@pytest.mark.parametrize("seed", range(2))
@pytest.mark.parametrize("weights", [SoftmaxWeights(0.3, power=0.0), LinearInterpWeights(-1.0)], ids=["softmax-log", "linear-inv"])
def test_compiled_filters_equal_jax_in_a_power_coordinate(seed, weights):
    params, ys = random_problem(seed + 50)
    params = _positive(params)
    scheme = MerweScaledSigmaPoints()
    compare(est.aprom_jkf(weights, scheme), params, ys)
    compare(est.aprom_mkf(weights, scheme), params, ys)
    compare(est.aprom_mkf(weights, scheme, sensitivity="recurrent"), params, ys)


def test_the_coordinate_changes_the_estimate():
    """Not a no-op: the same problem in log p and in p gives different parameter estimates."""
    params, ys = random_problem(60)
    params = _positive(params)
    p_log = np.asarray(fast.aprom_jkf(LinearInterpWeights(0.0)).filter(params, ys).p)
    p_lin = np.asarray(fast.aprom_jkf(LinearInterpWeights()).filter(params, ys).p)
    assert np.max(np.abs(p_log - p_lin)) > 1e-3


def test_non_positive_parameters_are_refused_with_a_clear_error():
    rng = np.random.default_rng(0)
    xs = [rng.standard_normal((30, 3)) for _ in range(3)]
    with pytest.raises(ConfigError, match="positive training parameters"):
        fit_joint_operators(xs, [0.0, 0.5, 1.0], 1, 0.0, power=0.0)
    with pytest.raises(ConfigError, match="positive training parameters"):
        PolytopicROM(U=np.eye(3), operators=np.zeros((3, 3, 3)), params=np.array([-1.0, 0.0, 1.0]),
                     Q=np.eye(3), weights=LinearInterpWeights(-1.0))
    params, ys = random_problem(1)  # centers from -1
    with pytest.raises(ConfigError, match="positive training parameters"):
        fast.aprom_jkf(LinearInterpWeights(0.0)).filter(params, ys)
    with pytest.raises(ConfigError, match="power must be finite"):
        SoftmaxWeights(power=float("nan"))


def test_study_configs_check_the_coordinate():
    from dualest import pipeline, study
    from dualest.experiments.burgers import BurgersStudy
    from dualest.experiments.cylinder import CylinderStudy

    with pytest.raises(ConfigError, match="param_power must be 'loo' or a finite number"):
        CylinderStudy(param_power="log")
    with pytest.raises(ConfigError, match="positive training parameters"):
        BurgersStudy(param_power=0.0)  # p = 0 is a Burgers training value
    assert CylinderStudy().param_power == "loo" and BurgersStudy().param_power == 1.0
    with pytest.raises(ConfigError, match="needs local_fit='joint' and ridge='loo-filter'"):
        study.estimate_and_score(None, None, None, rank=2, noise_std=0.1, seed=0, tuning=pipeline.Tuning(), p_tol=1.0,
                                 local_fit="joint", ridge="loo", param_power="loo")
