"""The compiled engine's own API (dualest.estimators.numba): innovations equal the JAX engine's, pickling,
single steps.

Oracle for the innovations: the JAX engine (:func:`dualest.estimators.build`, ``Estimate.innovation``, the
``y - H x_pred`` of the state update, 0 for a missing sensor), on random problems with
NaN-masked sensors and fully missing steps.
"""

import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dualest  # noqa: F401
from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.errors import ConfigError, DataError
from dualest.rom import LinearInterpWeights, SoftmaxWeights

from test_numba_equivalence import TOL, assert_close, random_problem

W = SoftmaxWeights(1e-2)


def kf_params(params, p=0.3):
    return est.KFParams(params.operators[1], params.Q, params.H, params.R, params.m0, params.P0, jnp.asarray(p))


# name: (the JAX reference's spec, its parameters, the options of nb.prepare for the same estimator)
CASES = {
    "kf": lambda params: (est.rrom_kf(), kf_params(params), {}),
    "jkf": lambda params: (est.joint_ukf(W), params, {"weights": W}),
    "jkf-linear": lambda params: (est.joint_ukf(LinearInterpWeights()), params, {"weights": LinearInterpWeights()}),
    "mkf": lambda params: (est.dual_ukf(W), params, {"weights": W}),
    "mkf-sensor": lambda params: (est.dual_ukf(W, options=est.MKFOptions(param_noise="sensor")), params,
                                  {"weights": W, "param_noise": "sensor"}),
    "mkf-recurrent": lambda params: (est.dual_ukf(W, options=est.MKFOptions(sensitivity="recurrent")), params,
                                     {"weights": W, "sensitivity": "recurrent"}),
}


def case(name, seed=3, **kw):
    """The JAX reference estimator, its parameters, the compiled engine's Prepared and the measurements."""
    params, ys = random_problem(seed, **kw)
    spec, p, opts = CASES[name](params)
    return est.build(spec), p, nb.prepare(name.split("-")[0], p, **opts), ys


@pytest.mark.parametrize("name", list(CASES))
def test_innovations_equal_the_jax_engine_with_missing_sensors(name):
    e, params, prep, ys = case(name, r=6, m=4, T=120, missing=0.3)
    ys[[10, 11]] = np.nan  # whole steps without a sensor
    ref = jax.jit(e.filter)(params, jnp.asarray(ys))
    out = nb.run(prep, ys[None], threads=1).estimates
    assert out.innovation.shape == (1, 120, 4)
    assert_close(out.innovation[0], ref.innovation, TOL, f"{name} innovation")
    missing = np.isnan(ys)
    assert np.all(out.innovation[0][missing] == 0.0) and missing.any()
    assert np.all(out.innovation[0][~missing] != 0.0)
    for f in ("x", "p", "nis", "n_reported"):  # and the rest still equal
        assert_close(getattr(out, f)[0], getattr(ref, f), TOL, f"{name} {f}")


@pytest.mark.parametrize("name", ["kf", "mkf", "mkf-recurrent"])
def test_the_innovation_is_y_minus_H_times_the_predicted_state(name):
    """Rebuilt from the outputs: the state filter predicts x_pred = A x_{k-1} (the mKF: A(p_hat_k))."""
    e, params, prep, ys = case(name, r=5, m=3, T=40, missing=0.2)
    ys[7] = np.nan
    res = nb.run(prep, ys[None], threads=1)
    inn, x, p = res.estimates.innovation[0], res.estimates.x[0], res.estimates.p[0]
    x_prev = np.vstack([np.asarray(params.m0)[None], x[:-1]])
    if name == "kf":
        pred = x_prev @ np.asarray(params.A).T
    else:
        pred = np.stack([np.asarray(est.polytopic_operator(params, W, pk)) @ xk for pk, xk in zip(p, x_prev)])
    mask = np.isfinite(ys)
    np.testing.assert_allclose(inn[mask], (ys - pred @ np.asarray(params.H).T)[mask], rtol=0, atol=1e-10)
    assert np.all(inn[~mask] == 0.0) and np.all(res.estimates.nis[0][[5, 7]] == 0.0)


@pytest.mark.parametrize("name", ["kf", "jkf", "mkf", "mkf-recurrent"])
def test_prepared_and_carry_round_trip_through_pickle(name):
    e, params, prep, ys = case(name, r=5, m=3, T=60)
    prep2 = pickle.loads(pickle.dumps(prep))
    assert type(prep2) is nb.Prepared and prep2.kind == prep.kind and prep2.model._fields == prep.model._fields
    a = nb.run(prep, ys[None], threads=1)
    b = nb.run(prep2, ys[None], threads=1)
    for f in est.Estimate._fields:
        np.testing.assert_array_equal(getattr(a.estimates, f), getattr(b.estimates, f))
    # a carry pickled mid-run continues the run exactly, on the unpickled Prepared, one step at a time
    head = nb.run(prep, ys[None, :30], threads=1)
    carry = pickle.loads(pickle.dumps(head.final))
    assert type(carry) is type(head.final)
    for k in range(30, 60):
        carry, out = nb.step(prep2, carry, ys[k])
        np.testing.assert_array_equal(out.x, a.estimates.x[0, k])
        np.testing.assert_array_equal(out.innovation, a.estimates.innovation[0, k])
        assert out.p == a.estimates.p[0, k] and out.nis == a.estimates.nis[0, k]
    for x, y in zip(carry, a.final):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("name", ["kf", "jkf", "mkf", "mkf-recurrent"])
def test_step_equals_run_and_leaves_its_carry_alone(name):
    e, params, prep, ys = case(name, r=5, m=3, T=50)
    ref = nb.run(prep, ys[None], threads=1)
    carry = nb.init_carry(prep)
    for k in range(len(ys)):
        before = [a.copy() for a in carry]
        new, out = nb.step(prep, carry, ys[k])
        for a, b in zip(before, carry):
            np.testing.assert_array_equal(a, b)
        for f in est.Estimate._fields:
            np.testing.assert_array_equal(getattr(out, f), getattr(ref.estimates, f)[0, k], err_msg=f)
        assert isinstance(out.p, float) and isinstance(out.n_reported, int)
        carry = new
    assert type(carry) is type(ref.final)
    for a, b in zip(carry, ref.final):
        np.testing.assert_array_equal(a, b)


def test_step_takes_other_carries_and_measurements_through_the_checked_path():
    e, params, prep, ys = case("mkf-recurrent", r=5, m=3, T=10)
    c0 = nb.init_carry(prep)
    ref, out = nb.step(prep, c0, ys[0])
    # a plain tuple, Fortran-ordered and strided arrays, a list as y: same numbers
    odd = (np.asfortranarray(c0.mean), np.asfortranarray(c0.cov), np.repeat(c0.param, 2, axis=1)[:, ::2],
           c0.sensitivity[0])
    new, out2 = nb.step(prep, odd, list(ys[0]))
    for a, b in zip(new, ref):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(out.x, out2.x)
    new, _ = nb.step(prep, c0[:3], ys[0])  # without the sensitivity: it starts at zero
    np.testing.assert_array_equal(new.mean, ref.mean)
    with pytest.raises(DataError, match=r"\(batch, 5\)"):
        nb.step(prep, nb.MKFCarry(c0.mean[:, :4], c0.cov, c0.param, c0.sensitivity), ys[0])
    with pytest.raises(DataError, match=r"expected shape \(3,\)"):
        nb.step(prep, c0, ys[0, :2])
    with pytest.raises(DataError, match="numeric"):
        nb.step(prep, c0, ["a", "b", "c"])
    bad = ys[0].copy()
    bad[2] = -np.inf
    snapshot = [a.copy() for a in c0]
    with pytest.raises(DataError, match="infinite value at sensor 2"):
        nb.step(prep, c0, bad)
    for a, b in zip(snapshot, c0):
        np.testing.assert_array_equal(a, b)
    batched = nb.prepare("mkf", params._replace(p0=jnp.asarray([0.1, 0.2])), weights=W)
    with pytest.raises(DataError, match="one sequence"):
        nb.step(batched, nb.init_carry(batched), ys[0])


def test_prepare_validates_and_init_carry_is_the_jax_prior():
    params, ys = random_problem(0, r=4, m=2, T=10)
    with pytest.raises(ConfigError, match="kind"):
        nb.prepare("ukf", params, weights=W)
    with pytest.raises(ConfigError, match="weight function"):
        nb.prepare("jkf", params)
    with pytest.raises(ConfigError, match="SoftmaxWeights"):
        nb.prepare("jkf", params, weights=object())
    with pytest.raises(ConfigError, match="MerweScaledSigmaPoints"):
        nb.prepare("mkf", params, weights=W, scheme=object())
    with pytest.raises(ConfigError, match="param_noise"):
        nb.prepare("mkf", params, weights=W, param_noise="other")
    with pytest.raises(DataError, match="params.R"):
        nb.prepare("mkf", params._replace(R=jnp.eye(3)), weights=W)
    with pytest.raises(DataError, match="batch axes differ"):
        nb.prepare("jkf", params._replace(p0=jnp.zeros(2), q_p=jnp.ones(3)), weights=W)
    prep = nb.prepare("jkf", params, weights=W)
    with pytest.raises(DataError, match="batch axis of 2"):
        nb.run(nb.prepare("jkf", params._replace(p0=jnp.zeros(2)), weights=W), np.stack([ys] * 3))
    c = nb.init_carry(prep)
    ref = est.jkf_init(params).belief
    np.testing.assert_array_equal(c.mean[0], np.asarray(ref.mean))
    np.testing.assert_array_equal(c.cov[0], np.asarray(ref.cov))
    c.mean[:] = 7.0  # a fresh copy: the Prepared's prior is untouched
    assert nb.init_carry(prep).mean[0, 0] == float(params.p0)
    m = nb.init_carry(nb.prepare("mkf", params, weights=W))
    assert isinstance(m, nb.MKFCarry) and m.param.tolist() == [[float(params.p0), float(params.p_var0), 0.0]]
    assert nb.warmup(("kf",)) >= 0.0


def test_a_kernels_disk_cache_is_stamped_with_every_file_of_the_package(tmp_path):
    """numba alone stamps a cached kernel with its own file only, so the run kernels of runner.py would be read back
    stale after an edit of jkf.py; the package's locators add the digest of all its files (numba/_cache.py)."""
    import shutil

    from dualest.estimators.numba import _cache, jkf, runner

    for kernel in (jkf.jkf_step1, runner.jkf_run1):
        locator = kernel._cache._impl._locator
        assert type(locator).__name__.startswith("PackageStamped"), type(locator)
        assert locator.get_source_stamp()[1] == _cache.source_digest()
    copy = tmp_path / "numba"
    shutil.copytree(_cache._HERE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = _cache.source_digest(str(copy))
    (copy / "notes.txt").write_text("not a source file")
    assert _cache.source_digest(str(copy)) == before
    with open(copy / "jkf.py", "a") as f:
        f.write("\n# an edit\n")
    assert _cache.source_digest(str(copy)) != before
