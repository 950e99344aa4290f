r"""A parameter that changes: the inflation of p's variance and the running mean of its corrections.

As :func:`dualest.estimators.jax_engine.change_inflation` and ``change_drift``
(:data:`dualest.estimators.spec.CHANGE_WINDOW`): each update with at least one sensor moves
:math:`\bar z \leftarrow (1 - \lambda) \bar z + \lambda z`, :math:`z = (p^+ - p^-) / \sqrt{P^- - P^+}`
(the posterior clipped to the training range; 0 for an update whose variance drop is below round-off), and,
when ``p_changes``, the next prediction multiplies p's variance by
:math:`\mathrm{clip}((\bar z / (L s))^2, 1, \max(c\, p_{var,0} / P_{pp}, 1))`, :math:`c = \text{CHANGE\_MAX\_STD}^2`,
:math:`s = \sum_i w_i(\hat p)\, \text{scale}_i` the statistic's spread on a constant p at the estimate;
with ``p_changes`` 0 the factor is 1 (the filters skip the inflation) and :math:`\bar z` is kept but unused.
When a factor exceeds 1 the reduced state's covariance is multiplied by the square root of the largest
(:func:`state_inflation`).  The variance of p the filters report is their posterior's times
:math:`\max(c_p, (\bar z / (\sigma s))^2)`, :math:`\sigma = \sqrt{\lambda / (2 - \lambda)}`, :math:`c_p` the
calibration of p's variance at the estimate (:func:`calibration`), capped at the larger of the posterior's and the
prior's (:func:`reported_var`; 1 with ``p_changes`` 0).
A vector parameter has one running mean and one factor per component (its own ``p_var0``), each from that
component's mean and variance.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, _nrt=False)
def change_scale(mdl, j, w):
    """The change test's scale for p's component ``j`` at the estimate where the model's weights are ``w (q,)``:
    ``sum_i w[i] mdl.scale[i, j]`` (:func:`dualest.estimators.params.change_scales_at`)."""
    s = 0.0
    for i in range(w.shape[0]):
        s += w[i] * mdl.scale[i, j]
    return s


@njit(cache=True, _nrt=False)
def calibration(mdl, j, w):
    """The calibration of the variance of p's component ``j`` at the estimate where the model's weights are ``w``:
    ``exp(sum_i w[i] mdl.log_p_var_scale[i, j])`` (:func:`dualest.estimators.params.change_scales_at`)."""
    s = 0.0
    for i in range(w.shape[0]):
        s += w[i] * mdl.log_p_var_scale[i, j]
    return np.exp(s)


@njit(cache=True, _nrt=False)
def change_inflation(mdl, j, drift, p_var, s):
    """The factor on the variance ``p_var`` of p's component ``j`` before a prediction, for its running mean
    ``drift`` (1 unless ``mdl.p_changes`` and ``|drift|`` exceeds ``mdl.change.limit`` times the scale ``s`` at
    the estimate, :func:`change_scale`; never beyond ``mdl.change.max_var`` times ``mdl.p_var0[j]``)."""
    if not mdl.p_changes > 0.0:
        return 1.0
    a = (drift / (mdl.change.limit * s)) ** 2
    cap = max(mdl.change.max_var * mdl.p_var0[j] / max(p_var, 1e-300), 1.0)
    return min(max(a, 1.0), cap)


@njit(cache=True, _nrt=False)
def reported_var(mdl, j, drift, p_var, s, cal):
    """The variance of p's component ``j`` the filter reports for its posterior variance ``p_var``, the running
    mean ``drift`` after the update, the scale ``s`` and the calibration ``cal`` (:func:`calibration`) at the
    estimate (:func:`dualest.estimators.jax_engine.reported_p_var`): ``p_var`` unless ``mdl.p_changes``; then
    ``p_var max(cal, (drift / (sigma s))^2)``, never beyond the larger of ``p_var`` and ``mdl.p_var0[j]``."""
    if not mdl.p_changes > 0.0:
        return p_var
    f = max((drift / (mdl.change.sigma * s)) ** 2, cal)
    return min(p_var * f, max(p_var, mdl.p_var0[j]))


@njit(cache=True, _nrt=False)
def state_inflation(amax):
    """The factor on the reduced state's covariance before a prediction, for the largest of p's factors ``amax``
    (:func:`dualest.estimators.jax_engine.state_inflation`)."""
    return np.sqrt(amax)


@njit(cache=True, _nrt=False)
def change_drift(mdl, drift, p_pred, var_pred, p_post, var_post):
    """The running mean of the normalised corrections of one component of p after an update with at least one sensor."""
    lam = mdl.change.lam
    drop = var_pred - var_post
    z = (p_post - p_pred) / np.sqrt(drop) if drop > 1e-12 * var_pred else 0.0
    return (1.0 - lam) * drift + lam * z
