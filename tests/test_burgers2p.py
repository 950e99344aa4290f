"""The two-parameter Burgers study (``dualest reproduce burgers-2p``) and what it is built from.

Oracles: the two-parameter solver at ``(p, p)`` is the paper's one-parameter solver at p (to round-off);
the Fisher information (autodiff Hessian of the known-p KF's negative log-likelihood) against central
differences of the same likelihood; the quick study end to end, whose sensors tell p_omega to better than
1% of its range but not p_nu, which the filters must then report as unknown (their std near the prior's)
rather than claim.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualest.errors import ConfigError
from dualest.experiments import REGISTRY
from dualest.experiments.burgers2p import Burgers2pStudy
from dualest.identifiability import fisher_information, innovation_loglik, negative_loglik
from dualest.systems import burgers


def test_two_parameter_solver_at_equal_components_is_the_paper_solver():
    cfg = burgers.BurgersConfig()
    u0 = np.zeros((2, cfg.n))
    one = np.asarray(burgers.simulate_batch(cfg, np.array([0.3, 0.8]), u0, 60))
    two = np.asarray(burgers.simulate_batch(cfg, np.array([[0.3, 0.3], [0.8, 0.8]]), u0, 60))
    np.testing.assert_allclose(two, one, rtol=0, atol=1e-13)
    other = np.asarray(burgers.simulate_batch(cfg, np.array([[0.3, 0.8], [0.8, 0.3]]), u0, 60))
    assert np.abs(other - one).max() > 0.1  # the components act separately
    nu, omega = burgers.coefficients(cfg, np.array([0.0, 1.0]))
    assert (nu, omega) == (cfg.nu1, cfg.omega2)
    with pytest.raises(ValueError, match="p_nu, p_omega"):
        burgers.coefficients(cfg, np.array([0.1, 0.2, 0.3]))


def test_config_refuses_what_it_cannot_run():
    with pytest.raises(ConfigError, match="tensor grid"):
        Burgers2pStudy(train_params=((0, 0), (0, 1), (1, 0), (0.5, 0.5)))
    with pytest.raises(ConfigError, match=r"\[0, 1\]\^2"):
        Burgers2pStudy(test_params=((0.5, 1.5),))
    with pytest.raises(ConfigError, match="repeat"):
        Burgers2pStudy(test_params=((0.0, 0.0),))
    with pytest.raises(ConfigError, match="3 values"):
        Burgers2pStudy(train_params=tuple((a, b) for a in (0, 1) for b in (0, 1)), test_params=((0.5, 0.5),))


def test_fisher_information_is_the_hessian_of_the_likelihood():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_vector_params import _two_component

    from dualest.rom import LinearInterpWeights

    params, ys = _two_component(T=60)
    p = np.array([0.6, 0.27])
    info = fisher_information(params, LinearInterpWeights(), p[None], np.asarray(ys)[None])[0]
    nll = jax.jit(negative_loglik(params, LinearInterpWeights()))
    h = np.array([1e-3, 2e-4])
    fd = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h[i], np.eye(2)[j] * h[j]
            f = [float(nll(jnp.asarray(p + a * ei + b * ej), ys)) for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1))]
            fd[i, j] = (f[0] - f[1] - f[2] + f[3]) / (4 * h[i] * h[j])
    np.testing.assert_allclose(info, fd, rtol=2e-4)
    assert np.all(np.linalg.eigvalsh(info) > 0)
    # the likelihood itself is the batched NumPy one of the one-parameter diagnostic
    from dualest.estimators.params import polytopic_operator

    A = np.asarray(polytopic_operator(params, LinearInterpWeights(), jnp.asarray(p)))
    want = innovation_loglik(A[None], params, np.asarray(ys)[None], tol=0.0)[0]
    m = ys.shape[1]
    assert -float(nll(jnp.asarray(p), ys)) - 0.5 * ys.shape[0] * m * np.log(2 * np.pi) == pytest.approx(want, rel=1e-10)


def test_quick_study_end_to_end(tmp_path):
    entry = REGISTRY["burgers-2p"]
    study = entry.quick()
    res = entry.run(study, tmp_path / "out", cache_dir=tmp_path / "cache", log=lambda s: None)
    out = tmp_path / "out"
    assert json.loads((out / "results.json").read_text())["study"] == "burgers-2p-quick"
    for name in ("error_vs_time", "param_plane", "param_vs_time"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000
    assert "| apROM-jKF | (0.25, 0.75) |" in (out / "summary.md").read_text()
    rows = {(r["estimator"], tuple(r["p"])): r for r in res["rows"]}
    ident = {tuple(r["p"]): r for r in res["identifiability"]["per_point"]}
    for pt in study.test_params:
        pt = tuple(float(v) for v in pt)
        crb_nu, crb_omega = ident[pt]["crb_std_over_range"]
        # the sensors tell omega, nu far less in 400 steps (with the quick grid's filter-chosen ridge, 3.2e-3, nu's
        # bound is 0.07 to 0.5 of its range on the model; above 1 with the one-step ridge, 1e-6)
        assert crb_omega < 0.02 and crb_omega < 0.2 * crb_nu
        for est in ("jkf", "mkf"):
            r = rows[(est, pt)]
            assert r["p_final_error_over_range_max"][1] < 0.01  # p_omega found
            # p_nu not claimed: a wide reported std (the model's own error in p, 0.17 of the range here, included)
            # whose 95% interval holds the truth, for both components
            assert r["p_final_std_over_range_mean"][0] > 0.15
            assert min(r["p_coverage_95"]) >= 0.95
            known = rows[("known-p-kf", pt)]["rel_mse_mean_second_half"]
            assert r["rel_mse_mean_second_half"] < 1.05 * known  # the state is as good as with p known
    assert not res["timings"]["data_cached"] and len(list((tmp_path / "cache" / "burgers").glob("*.nc"))) == 11
