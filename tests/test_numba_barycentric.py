"""Barycentric weights (scattered nodes, Delaunay simplices) in the compiled engine equal the JAX reference.

Oracle: :class:`dualest.rom.BarycentricWeights` evaluated by JAX at ``clip(p, lo, hi)`` (as the JAX filters
call it, :func:`dualest.estimators.polytopic_operator`) and ``jax.jacfwd`` of it (the recurrent mKF's
derivative).  The compiled weights and derivatives (``dualest.estimators.numba.weights``) must agree to 1e-12
on scattered nodes at points inside simplices, outside the nodes' hull (inside and outside the box of their
ranges: the clip) and at the nodes; every compiled filter that takes weights (jKF, mKF with both parameter
noises and both sensitivities) equals the JAX engine to 1e-9 on a d = 2 problem with scattered nodes (the
helpers of tests/test_numba_vector.py), with the change inflation firing.  A deliberately wrong simplex in the
compiled model must break both comparisons.

Exactly at a node (or on an edge) several simplices hold p, their smallest coordinates all zero up to
round-off: which one ``argmax`` takes, and whether a zero coordinate's clip passes all or half of its
derivative (``jnp.clip``'s tie rule), depend on the last bit of each engine's solve (XLA's batched LU and
triangular solve; the compiled engine multiplies by each simplex's inverse edge matrix).  The weights are the
same there (continuous) and are compared at the nodes; the derivatives are compared next to each node, inside
each simplex around it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dualest import estimators as est
from dualest.estimators import numba as nb
from dualest.estimators.numba.weights import W_BARYCENTRIC, _vector_weights_into, barycentric_tinv
from dualest.estimators.spec import MKFOptions
from dualest.rom import BarycentricWeights

from test_numba_vector import G2, compare, problem

# scattered nodes on the box [0, 1] x [0.2, 0.4], each side of the box touched by one node only: p clipped to
# the box is then outside the nodes' hull (or at a node).  (Were a hull edge on the box, a p clipped onto it
# would have a barycentric coordinate that is zero up to round-off, whose sign, in either engine, decides
# whether jnp.clip passes all, half or none of its derivative: the recurrent mKF's sensitivity would depend on
# the last bit of the solve, in JAX as well.)
NODES2 = np.array([[0.0, 0.27], [0.35, 0.2], [1.0, 0.31], [0.8, 0.4], [0.45, 0.33], [0.15, 0.37], [0.7, 0.24],
                   [0.3, 0.36]])


def _jax_weights(wf, nodes):
    nodes = jnp.asarray(nodes)
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    f = lambda p: wf(jnp.clip(p, lo, hi), nodes, hi - lo)  # noqa: E731
    return jax.jit(f), jax.jit(jax.jacfwd(f))


def _compiled(p, nodes, simplices, tinv):
    q, d = nodes.shape
    w, dw = np.empty(q), np.empty((q, d))
    _vector_weights_into(np.asarray(p, float), nodes, W_BARYCENTRIC, 0.0, 1.0, True, simplices, tinv, w, dw)
    return w, dw


def _points(nodes, rng, n=150):
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    span = hi - lo
    inside = rng.uniform(lo, hi, (n, nodes.shape[1]))  # in the box: in a simplex, or outside the hull
    beyond = rng.uniform(lo - 0.3 * span, hi + 0.3 * span, (n, nodes.shape[1]))  # many outside the box (clipped)
    return inside, beyond


@pytest.mark.parametrize("d", [2, 3])
def test_weights_and_derivative_equal_jax(d):
    rng = np.random.default_rng(d)
    nodes = NODES2 if d == 2 else rng.uniform(0.0, 1.0, (12, 3))
    wf = BarycentricWeights.on(nodes)
    S = np.array(wf.simplices, dtype=np.int64)
    tinv = barycentric_tinv(nodes, S)
    jw, jdw = _jax_weights(wf, nodes)
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    kinds = {"in the hull": 0, "outside the hull": 0, "outside the box": 0}
    for pts in _points(nodes, rng):
        for p in pts:
            w, dw = _compiled(p, nodes, S, tinv)
            np.testing.assert_allclose(w, np.asarray(jw(p)), rtol=0, atol=1e-12, err_msg=f"w at {p}")
            np.testing.assert_allclose(dw, np.asarray(jdw(p)), rtol=0, atol=1e-12, err_msg=f"dw at {p}")
            assert abs(w.sum() - 1.0) < 1e-14 and (w >= 0).all() and np.count_nonzero(w) <= d + 1
            pc = np.clip(p, lo, hi)
            lam = _lams(nodes, S, pc)
            kinds["outside the box" if (pc != p).any() else
                  "in the hull" if lam.min(axis=1).max() >= 0 else "outside the hull"] += 1
    assert min(kinds.values()) >= 10, kinds  # each kind of point was tried
    # at the nodes: the weights are the node's unit vector in both engines; next to them (1e-7 of the way to a
    # simplex's centroid, in each simplex around each node) the derivatives too
    near = 0
    for i, p in enumerate(nodes):
        w, _ = _compiled(p, nodes, S, tinv)
        np.testing.assert_allclose(w, np.eye(len(nodes))[i], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(jw(p)), np.eye(len(nodes))[i], rtol=0, atol=1e-12)
        for s in S:
            if i in s:
                pn = p + 1e-7 * (nodes[s].mean(axis=0) - p)
                w, dw = _compiled(pn, nodes, S, tinv)
                np.testing.assert_allclose(w, np.asarray(jw(pn)), rtol=0, atol=1e-12, err_msg=f"w near node {i}")
                np.testing.assert_allclose(dw, np.asarray(jdw(pn)), rtol=0, atol=1e-12, err_msg=f"dw near node {i}")
                near += 1
    assert near >= 3 * len(nodes)


def _lams(nodes, S, p):
    """Barycentric coordinates of ``p`` in every simplex (NumPy)."""
    V = nodes[S]
    T = np.swapaxes(V[:, :-1] - V[:, -1:], 1, 2)
    lam = np.linalg.solve(T, (p - V[:, -1])[..., None])[..., 0]
    return np.concatenate([lam, 1.0 - lam.sum(axis=1, keepdims=True)], axis=1)


def _wrong(S):
    """The triangulation with one vertex of one simplex replaced by a node outside it."""
    S = np.array(S, dtype=np.int64)
    other = next(i for i in range(S.max() + 1) if i not in S[0])
    S[0, 0] = other
    return S


def test_a_wrong_simplex_breaks_the_weights():
    rng = np.random.default_rng(0)
    wf = BarycentricWeights.on(NODES2)
    S = _wrong(wf.simplices)
    tinv = barycentric_tinv(NODES2, S)
    jw, _ = _jax_weights(wf, NODES2)
    err = max(np.abs(_compiled(p, NODES2, S, tinv)[0] - np.asarray(jw(p))).max() for p in _points(NODES2, rng)[0])
    assert err > 1e-2


@pytest.fixture(scope="module")
def scattered():
    wf = BarycentricWeights.on(NODES2)
    params, ys, _ = problem(G2, nodes=NODES2, wf=wf)
    return params, ys, wf


MKF_CASES = [("innovation", "recurrent"), ("sensor", "recurrent"), ("innovation", "none"), ("sensor", "none")]


@pytest.mark.parametrize("case", ["jkf"] + [f"mkf-{a}-{b}" for a, b in MKF_CASES])
def test_filters_equal_jax(scattered, case):
    params, ys, wf = scattered
    if case == "jkf":
        spec = est.joint_ukf(wf)
    else:
        _, noise, sens = case.split("-")
        spec = est.dual_ukf(wf, options=MKFOptions(param_noise=noise, sensitivity=sens))
    out, _ = compare(spec, params, ys)
    fixed, _ = compare(spec, params._replace(p_changes=np.asarray(0.0)), ys)
    assert np.abs(fixed.p_var - out.p_var).max() > 1e-6  # the inflation fired
    assert out.p.shape == (2, ys.shape[1], 2)


def test_a_wrong_simplex_breaks_the_filters(scattered):
    params, ys, wf = scattered
    for spec in (est.joint_ukf(wf), est.dual_ukf(wf, options=MKFOptions(sensitivity="recurrent"))):
        ref = est.engine.run(spec, params, ys, engine="jax")
        prep = est.engine.prepare(spec, params, batch=ys.shape[0])
        S = _wrong(prep.model.simplices)
        bad = prep._replace(model=prep.model._replace(simplices=S, tinv=barycentric_tinv(NODES2, S)[None]))
        out = nb.run(bad, ys, threads=1).estimates
        assert np.abs(out.x - ref.x).max() > 1e-3, spec.id
        good = nb.run(prep, ys, threads=1).estimates
        np.testing.assert_allclose(good.x, ref.x, rtol=0, atol=1e-9)


def test_barycentric_needs_its_triangulation(scattered):
    params, _, wf = scattered
    from dualest.errors import ConfigError, DataError
    with pytest.raises(ConfigError, match="triangulation"):
        nb.prepare("jkf", params, weights=BarycentricWeights())
    with pytest.raises(DataError, match="node indices"):
        nb.prepare("jkf", params, weights=BarycentricWeights(((0, 1, 99),)))
