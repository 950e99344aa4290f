"""The model's parameter coordinate g(p) (a power or the log of p, rom.param_coordinate): closed forms,
the compiled weights and their derivative against JAX, the compiled filters against the JAX ones, and
the errors for parameters it cannot map."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401  (float64)
from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.estimators.numba.weights import _dweights_into, _weights_into
from dualest.errors import ConfigError
from dualest.filters.unscented import MerweScaledSigmaPoints
from dualest.rom import LinearInterpWeights, PolytopicROM, SoftmaxWeights, fit_joint_operators, param_coordinate

from test_numba_equivalence import compare, random_problem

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
    kind, eps, power = nb.weight_spec(weights)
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
    compare(est.joint_ukf(weights, scheme), params, ys)
    compare(est.dual_ukf(weights, scheme), params, ys)
    compare(est.dual_ukf(weights, scheme, est.MKFOptions(sensitivity="recurrent")), params, ys)


def test_the_coordinate_changes_the_estimate():
    """Not a no-op: the same problem in log p and in p gives different parameter estimates."""
    params, ys = random_problem(60)
    params = _positive(params)
    p_log = est.run(est.joint_ukf(LinearInterpWeights(0.0)), params, ys[None], engine="numba").p[0]
    p_lin = est.run(est.joint_ukf(LinearInterpWeights()), params, ys[None], engine="numba").p[0]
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
        est.run(est.joint_ukf(LinearInterpWeights(0.0)), params, ys[None], engine="numba")
    with pytest.raises(ConfigError, match="power must be finite"):
        SoftmaxWeights(power=float("nan"))


def test_study_configs_check_the_coordinate():
    from dataclasses import replace

    from dualest.choice import LeaveOneOut
    from dualest.experiments.burgers import BurgersStudy
    from dualest.experiments.cylinder import CylinderStudy
    from dualest.tuning import Recipe, RomChoice, recommended

    rec = recommended()
    with pytest.raises(ConfigError, match=r"RomChoice.coordinate must be None or LeaveOneOut\(criterion='filter'\)"):
        CylinderStudy(recipe=replace(rec, rom=replace(rec.rom, coordinate="log")))
    with pytest.raises(ConfigError, match="positive training parameters"):
        BurgersStudy(recipe=Recipe(rom=RomChoice(weights=SoftmaxWeights(power=0.0))))  # p = 0 is a Burgers training value
    # the cylinder chooses its coordinate by the filter's leave-one-out error; Burgers keeps p
    cyl, bur = CylinderStudy().recipe.rom, BurgersStudy().recipe.rom
    assert isinstance(cyl.coordinate, LeaveOneOut) and cyl.coordinate.criterion == "filter"
    assert bur.coordinate is None and bur.weights.power == 1.0
    # a coordinate chosen by the filter needs the joint fit with a filter-chosen ridge
    with pytest.raises(ConfigError, match=r"needs ridge=LeaveOneOut\(criterion='filter'\)"):
        RomChoice(LinearInterpWeights(), "joint", ridge=LeaveOneOut(criterion="one-step"),
                  coordinate=LeaveOneOut(criterion="filter"))
    with pytest.raises(ConfigError, match="takes no degree, ridge or coordinate"):
        RomChoice(LinearInterpWeights(), "dmd", coordinate=LeaveOneOut(criterion="filter"))
