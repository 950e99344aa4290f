"""The weight functions against their closed forms at a parameter range other than 1.

Softmax (the paper): ``w_i = softmax_i(1 / (eps + |p - p_i| / (p_max - p_min)))``; in a coordinate
p^a (a != 1; log p for a = 0) the same with ``|h(p) - h(p_i)| / |h(p_max) - h(p_min)|``.  Checked in
both engines (JAX ``SoftmaxWeights`` and the compiled ``dualest.estimators.numba.weights._weights_into``)
on nodes 50..100 (range 50), and the compiled derivative ``_dweights_into`` against ``jax.jacfwd``, itself
checked against a central difference of the closed form.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _shared import closed_form_weights
from dualest.estimators import numba as nb
from dualest.estimators.numba.weights import _dweights_into, _weights_into
from dualest.rom import LinearInterpWeights, SoftmaxWeights

CENTERS = np.array([50.0, 60.0, 75.0, 100.0])
RANGE = CENTERS[-1] - CENTERS[0]
INSIDE = [50.0, 52.5, 60.0, 63.0, 70.0, 74.0, 81.0, 99.0, 100.0]
OUTSIDE = [40.0, 120.0]


def test_the_closed_form_itself_at_range_50():
    """The helper is the paper's formula, written out once more by hand for p = 63."""
    eps = 1e-2
    d = np.abs(63.0 - CENTERS) / 50.0
    logits = 1.0 / (eps + d)
    want = np.exp(logits - logits.max()) / np.exp(logits - logits.max()).sum()
    np.testing.assert_allclose(closed_form_weights(63.0, CENTERS, "softmax", eps), want, rtol=1e-15)
    # at range 50 the weights differ strongly from those without the division: a meaningful check
    unscaled = np.exp(1 / (eps + np.abs(63.0 - CENTERS)) - 1 / (eps + 3.0))
    assert np.abs(want - unscaled / unscaled.sum()).max() > 0.1


@pytest.mark.parametrize("eps", [1e-2, 0.3])
@pytest.mark.parametrize("power", [1.0, 0.0, -1.0])
def test_jax_softmax_weights_equal_the_closed_form(eps, power):
    w = SoftmaxWeights(eps, power=power)
    for p in INSIDE:
        got = np.asarray(w(jnp.float64(p), jnp.asarray(CENTERS), RANGE))
        want = closed_form_weights(p, CENTERS, "softmax", eps, power, clip=False)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15, err_msg=f"p = {p}, power = {power}")


@pytest.mark.parametrize("power", [1.0, 0.0, -1.0])
def test_jax_linear_weights_equal_the_closed_form(power):
    w = LinearInterpWeights(power)
    for p in INSIDE:
        got = np.asarray(w(jnp.float64(p), jnp.asarray(CENTERS), RANGE))
        np.testing.assert_allclose(got, closed_form_weights(p, CENTERS, "linear", 0.0, power, clip=False),
                                   rtol=1e-12, atol=1e-15, err_msg=f"p = {p}")


WEIGHTS = [SoftmaxWeights(1e-2), SoftmaxWeights(0.3), SoftmaxWeights(1e-2, power=0.0), SoftmaxWeights(0.3, power=-1.0),
           LinearInterpWeights(), LinearInterpWeights(0.0)]
IDS = ["softmax", "softmax0.3", "softmax-log", "softmax0.3-inv", "linear", "linear-log"]


@pytest.mark.parametrize("weights", WEIGHTS, ids=IDS)
def test_compiled_weights_equal_the_closed_form_with_the_clip(weights):
    kind, eps, power = nb.weight_spec(weights)
    name = "softmax" if isinstance(weights, SoftmaxWeights) else "linear"
    w = np.empty(len(CENTERS))
    for p in INSIDE + OUTSIDE:
        _weights_into(p, CENTERS, kind, eps, power, w)
        np.testing.assert_allclose(w, closed_form_weights(p, CENTERS, name, eps, power), rtol=1e-12, atol=1e-15,
                                   err_msg=f"p = {p}")


@pytest.mark.parametrize("weights", WEIGHTS, ids=IDS)
def test_compiled_derivative_equals_jax_and_the_closed_form_at_range_50(weights):
    """``d/dp w(clip(p))``: compiled vs ``jax.jacfwd`` everywhere (nodes and ends included, where
    both take JAX's one-sided rules); jacfwd vs a central difference of the closed form between
    the nodes (where w is smooth)."""
    kind, eps, power = nb.weight_spec(weights)
    name = "softmax" if isinstance(weights, SoftmaxWeights) else "linear"
    c = jnp.asarray(CENTERS)
    jd = jax.jit(jax.jacfwd(lambda p: weights(jnp.clip(p, c[0], c[-1]), c, c[-1] - c[0])))
    w, dw = np.empty(len(CENTERS)), np.empty(len(CENTERS))
    for p in INSIDE + OUTSIDE:
        want = np.asarray(jd(jnp.float64(p)))
        _weights_into(p, CENTERS, kind, eps, power, w)
        _dweights_into(p, CENTERS, kind, eps, power, w, dw)
        np.testing.assert_allclose(dw, want, rtol=1e-11, atol=1e-13, err_msg=f"p = {p}")
    smooth = [54.0, 55.0, 67.0, 68.0, 86.0, 88.0]  # near the midpoints, where the softmax weights change
    for p in smooth:
        h = 1e-4
        fd = (closed_form_weights(p + h, CENTERS, name, eps, power) - closed_form_weights(p - h, CENTERS, name, eps, power)) / (2 * h)
        got = np.asarray(jd(jnp.float64(p)))
        np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max(), err_msg=f"p = {p}")
        assert np.abs(got).max() > 1e-3  # the derivative is not trivially zero here
