"""Linear-Gaussian Kalman filter: predict and update as pure JAX functions.

Conventions
-----------
* A belief is a :class:`Gaussian` ``(mean (d,), cov (d, d))``; both are JAX
  arrays, and the NamedTuple is a pytree, so beliefs can be carried through
  ``jax.lax.scan``, ``jax.jit`` and ``jax.vmap`` unchanged.
* Vectors are 1-D: a state is ``(d,)``, a measurement ``(m,)``. Matrices act
  from the left: ``F`` is ``(d, d)``, ``H`` is ``(m, d)``.
* Functions never mutate their inputs and hold no state; the "filter" is the
  composition ``kf_update(kf_predict(belief, F, Q), y, H, R)``.
* Missing sensors are handled by a boolean ``mask`` of shape ``(m,)``
  (``True`` = the sensor reported), so that shapes never change inside
  ``jit``/``scan``. Masked entries of ``y`` may hold any value, NaN included.

Filter step convention
----------------------
A filter step is a pure function ``step(carry, y_k) -> (carry, out_k)``, the
signature ``jax.lax.scan`` expects: ``carry`` is usually the :class:`Gaussian`
belief (plus anything else the step needs to thread through time), ``y_k`` is
one time slice of the measurement pytree and ``out_k`` whatever should be
stacked over time (e.g. the posterior belief and its :class:`UpdateInfo`).
The same step serves an offline run over a batch (:func:`run_filter`) and a
real-time API that calls ``step`` once per incoming measurement.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve, solve_triangular
from jaxtyping import Array, Bool, Float

__all__ = [
    "Gaussian",
    "UpdateInfo",
    "symmetrize",
    "kf_predict",
    "kf_update",
    "run_filter",
]


class Gaussian(NamedTuple):
    """Gaussian belief ``N(mean, cov)``."""

    mean: Float[Array, " d"]
    cov: Float[Array, "d d"]


class UpdateInfo(NamedTuple):
    """Diagnostics of one measurement update.

    Attributes
    ----------
    innovation:
        ``v = y - y_pred`` of shape ``(m,)``; zero in masked components.
    innovation_cov:
        ``S`` of shape ``(m, m)``. With a mask, rows/columns of masked
        components are those of the identity.
    nis:
        Normalised innovation squared ``v^T S^{-1} v`` (scalar). With a mask it
        counts only the reported components, i.e. it is chi-squared with
        ``mask.sum()`` degrees of freedom for a consistent filter.
    """

    innovation: Float[Array, " m"]
    innovation_cov: Float[Array, "m m"]
    nis: Float[Array, ""]


def symmetrize(P: Float[Array, "d d"]) -> Float[Array, "d d"]:
    """Return ``(P + P^T) / 2``, the nearest symmetric matrix to ``P``."""
    return 0.5 * (P + P.T)


def kf_predict(
    belief: Gaussian, F: Float[Array, "d d"], Q: Float[Array, "d d"]
) -> Gaussian:
    r"""Kalman time update (prediction) through linear dynamics.

    .. math::

        m^- = F m, \qquad P^- = F P F^\top + Q .

    The predicted covariance is symmetrised.
    """
    mean = F @ belief.mean
    cov = symmetrize(F @ belief.cov @ F.T + Q)
    return Gaussian(mean, cov)


def _mask_measurement(
    y: Float[Array, " m"],
    y_pred: Float[Array, " m"],
    R: Float[Array, "m m"],
    mask: Bool[Array, " m"] | None,
) -> tuple[Float[Array, " m"], Float[Array, "m m"]]:
    """Innovation and noise covariance with masked (missing) components neutralised.

    For a masked component ``i`` the innovation is set to 0 and row/column
    ``i`` of ``R`` to those of the identity (``R_ii = 1``, no correlation with
    reported components). Together with zeroed rows of ``H`` (or of the
    measurement sigma-point deviations in the UKF), this gives those components
    zero gain, and the update equals one that uses only the reported rows.
    Internal helper shared by the KF and UKF updates.
    """
    if mask is None:
        return y - y_pred, R
    mask = jnp.asarray(mask, dtype=bool)
    innovation = jnp.where(mask, jnp.where(mask, y, 0.0) - y_pred, 0.0)
    both = mask[:, None] & mask[None, :]
    R_masked = jnp.where(both, R, 0.0) + jnp.diag(jnp.where(mask, 0.0, 1.0))
    return innovation, R_masked


def _nis(chol_S: Float[Array, "m m"], innovation: Float[Array, " m"]) -> Float[Array, ""]:
    """``v^T S^{-1} v`` as ``|L^{-1} v|^2`` with ``S = L L^T``."""
    w = solve_triangular(chol_S, innovation, lower=True)
    return w @ w


def kf_update(
    belief: Gaussian,
    y: Float[Array, " m"],
    H: Float[Array, "m d"],
    R: Float[Array, "m m"],
    mask: Bool[Array, " m"] | None = None,
) -> tuple[Gaussian, UpdateInfo]:
    r"""Kalman measurement update for ``y = H x + v``, ``v ~ N(0, R)``.

    .. math::

        v &= y - H m^-, \qquad S = H P^- H^\top + R, \qquad
        K = P^- H^\top S^{-1}, \\
        m^+ &= m^- + K v, \qquad
        P^+ = (I - K H) P^- (I - K H)^\top + K R K^\top \quad\text{(Joseph form)}.

    ``S^{-1}`` is never formed: ``K^\top = S^{-1} H P^-`` is obtained from a
    Cholesky factorisation of ``S`` (``cho_solve``), and ``P^+`` is
    symmetrised. The Joseph form keeps ``P^+`` positive semi-definite even
    when ``R`` is tiny compared with ``H P^- H^\top``.

    Missing sensors: ``mask`` (bool ``(m,)``, ``True`` = reported) zeroes the
    masked rows of ``H`` and innovation entries and replaces the masked rows
    and columns of ``R`` by the identity's, so masked components get zero gain.
    The result equals the update using only the reported rows of ``y, H, R``
    (to round-off); with every sensor masked it returns ``belief`` unchanged
    (a pure prediction step). ``nis`` then counts only reported components.

    Returns
    -------
    (posterior, info):
        The posterior :class:`Gaussian` and an :class:`UpdateInfo`.
    """
    m_pred, P_pred = belief
    if mask is not None:
        H = jnp.where(jnp.asarray(mask, dtype=bool)[:, None], H, 0.0)
    innovation, R = _mask_measurement(y, H @ m_pred, R, mask)
    HP = H @ P_pred  # (m, d) = (P H^T)^T
    S = symmetrize(HP @ H.T + R)
    chol_S = cho_factor(S, lower=True)
    K = cho_solve(chol_S, HP).T  # (d, m)
    mean = m_pred + K @ innovation
    I_KH = jnp.eye(P_pred.shape[0], dtype=P_pred.dtype) - K @ H
    cov = symmetrize(I_KH @ P_pred @ I_KH.T + K @ R @ K.T)
    info = UpdateInfo(innovation, S, _nis(chol_S[0], innovation))
    return Gaussian(mean, cov), info


Carry = TypeVar("Carry")


def run_filter(
    step: Callable[[Carry, Any], tuple[Carry, Any]], init_carry: Carry, ys: Any
) -> tuple[Carry, Any]:
    """Run a filter step over a batch of measurements: ``jax.lax.scan(step, init_carry, ys)``.

    ``ys`` is a pytree whose leaves have the time axis first; ``step`` follows
    the filter step convention of this module. Returns ``(final_carry,
    stacked_outputs)``. Example, a plain Kalman filter::

        def step(belief, y):
            post, info = kf_update(kf_predict(belief, F, Q), y, H, R)
            return post, (post, info)

        final, (beliefs, infos) = run_filter(step, Gaussian(m0, P0), ys)
    """
    return jax.lax.scan(step, init_carry, ys)
