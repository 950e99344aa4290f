"""The test suite's own setup (tests/conftest.py, tests/_shared.py): derandomized hypothesis,
optional peers that skip locally and fail in CI, and the shared problem builders."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import _shared

MISSING = "dualest_no_such_module_for_tests"


def test_the_hypothesis_profile_is_derandomized_and_has_no_deadline():
    assert settings.default.derandomize is True
    assert settings.default.deadline is None
    # a test's own @settings(...) keeps what it does not name from the profile
    assert settings(max_examples=7).derandomize is True
    assert settings(max_examples=7).deadline is None


def test_given_draws_the_same_examples_on_every_run():
    def draws():
        seen = []

        @settings(max_examples=15, database=None)
        @given(st.floats(-1e3, 1e3), st.integers(0, 10**6))
        def probe(x, n):
            seen.append((x, n))

        probe()
        return seen

    first, second = draws(), draws()
    assert first == second
    assert len(set(first)) > 5  # real draws, not one repeated example


def test_require_returns_the_module(require, monkeypatch):
    monkeypatch.setenv("CI", "true")
    assert require("json") is __import__("json")


@pytest.mark.parametrize("ci", [None, "false", ""])
def test_require_skips_a_missing_peer_outside_ci(monkeypatch, ci):
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.skip.Exception):
        _shared.require(MISSING)


@pytest.mark.parametrize("ci", ["true", "TRUE"])
def test_require_fails_a_missing_peer_in_ci(require, monkeypatch, ci):
    monkeypatch.setenv("CI", ci)
    with pytest.raises(pytest.fail.Exception, match=MISSING + ".*not importable in CI"):
        require(MISSING)


def test_the_kf_builder_gives_a_stable_well_posed_model(make_kf_params):
    kp = make_kf_params(seed=1, r=5, m=3, radius=0.8)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(kp.A)))) == pytest.approx(0.8, rel=1e-12)
    for M in (kp.Q, kp.R, kp.P0):
        M = np.asarray(M)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0
    assert np.asarray(kp.H).shape == (3, 5)
    np.testing.assert_array_equal(np.asarray(make_kf_params(seed=1, r=5, m=3, radius=0.8).A), np.asarray(kp.A))


def test_the_adaptive_builder_has_q_stable_nodes(make_adaptive_params):
    ap = make_adaptive_params(seed=2, r=3, m=2, centers=(0.5, 1.0, 2.0, 4.0, 5.0), radius=0.9)
    ops = np.asarray(ap.operators)
    assert ops.shape == (5, 3, 3)
    np.testing.assert_allclose([np.max(np.abs(np.linalg.eigvals(A))) for A in ops], 0.9, rtol=1e-12)
    assert float(ap.p0) == pytest.approx(np.mean([0.5, 1.0, 2.0, 4.0, 5.0]))
    assert np.all(np.diff(np.asarray(ap.centers)) > 0)
