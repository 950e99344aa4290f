"""Unscented Kalman filter: sigma-point schemes, unscented transform, predict/update.

Pure JAX functions in the style of :mod:`dualest.filters.kalman`: beliefs are
:class:`~dualest.filters.kalman.Gaussian` pytrees, the dynamics ``f`` and the
measurement map ``h`` act on ONE state vector ``(n,) -> (n,)`` / ``(n,) -> (m,)``
and are ``vmap``-ed over the sigma points internally, so they must be
JAX-traceable. Sigma points are stored row-wise, ``(N, n)``.

The sigma-point set is a swappable strategy (:class:`SigmaPointScheme`);
:class:`MerweScaledSigmaPoints` is van der Merwe's scaled set, defined as in
filterpy (same points, same order, same weights).

Positive-definiteness safeguards: every returned covariance is symmetrised;
``ukf_update`` forms ``P^+`` as a weighted sum of squares (a Joseph-like form,
see its docstring); :class:`MerweScaledSigmaPoints` has an optional ``jitter``
added to the diagonal of ``P`` before the Cholesky factorisation (default 0).
A jitter ``j`` makes the sigma points represent ``P + j I``, so in
``ukf_predict`` it acts as a little extra process noise ``f'(m) j f'(m)^T``.
If a covariance does lose definiteness with ``jitter = 0``, the Cholesky
factor (and hence the result) becomes NaN rather than raising, as usual in JAX;
this happens when ``P`` is singular to float64 precision (e.g. ``Q / R`` around
``1e16``); a jitter well above the round-off level ``n * eps * |P|`` (say
``1e-12 * |P|``) prevents it.

When the measurement map is linear (``h(x) = H x``), ``ukf_predict`` followed
by :func:`~dualest.filters.kalman.kf_update` (Joseph form) gives the same
posterior as ``ukf_update`` (the unscented transform is exact for linear maps)
without drawing a second set of sigma points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve
from jaxtyping import Array, Bool, Float

from dualest.filters.kalman import (
    Gaussian,
    UpdateInfo,
    _mask_measurement,
    _nis,
    symmetrize,
)

__all__ = [
    "SigmaPointScheme",
    "MerweScaledSigmaPoints",
    "unscented_transform",
    "ukf_predict",
    "ukf_update",
]


@runtime_checkable
class SigmaPointScheme(Protocol):
    """A rule producing weighted sigma points for a Gaussian in ``R^n``."""

    def num_points(self, n: int) -> int:
        """Number ``N`` of sigma points for state dimension ``n``."""
        ...

    def weights(self, n: int) -> tuple[Float[Array, " N"], Float[Array, " N"]]:
        """``(Wm, Wc)``: mean and covariance weights, each of shape ``(N,)``."""
        ...

    def points(self, mean: Float[Array, " n"], cov: Float[Array, "n n"]) -> Float[Array, "N n"]:
        """Sigma points, one per row, built as one array operation."""
        ...


@jax.tree_util.register_static
@dataclass(frozen=True)
class MerweScaledSigmaPoints:
    r"""Van der Merwe's scaled sigma points (as filterpy's ``MerweScaledSigmaPoints``).

    With :math:`\lambda = \alpha^2 (n + \kappa) - n` and :math:`L` the lower
    Cholesky factor of :math:`(n + \lambda) P` (columns :math:`L_i`):

    .. math::

        \mathcal X_0 = m, \quad \mathcal X_i = m + L_i, \quad
        \mathcal X_{n+i} = m - L_i \quad (i = 1..n), \\
        W^m_0 = \frac{\lambda}{n+\lambda}, \quad
        W^c_0 = W^m_0 + 1 - \alpha^2 + \beta, \quad
        W^m_i = W^c_i = \frac{1}{2(n+\lambda)} \quad (i = 1..2n).

    filterpy factorises with the *upper* Cholesky factor ``U`` (``U^T U =
    (n+lambda) P``) and uses its rows; those are the columns of ``L = U^T``, so
    the sigma-point set and its order are identical.

    Attributes
    ----------
    alpha, beta, kappa:
        Spread, prior-knowledge and secondary scaling parameters; requires
        ``alpha > 0`` and ``n + kappa > 0``.
    jitter:
        Added to the diagonal of ``P`` before factorising (safeguard against
        a covariance that has lost definiteness by round-off). ``0.0``
        (default) reproduces filterpy exactly.

    The instance is hashable and registered as a static pytree, so it can be
    passed straight through ``jax.jit``.
    """

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0
    jitter: float = 0.0

    def __post_init__(self) -> None:
        if not self.alpha > 0:
            raise ValueError(f"alpha must be > 0, got {self.alpha}")
        if self.jitter < 0:
            raise ValueError(f"jitter must be >= 0, got {self.jitter}")

    def _lambda(self, n: int) -> float:
        if not n + self.kappa > 0:
            raise ValueError(f"need n + kappa > 0, got n={n}, kappa={self.kappa}")
        return self.alpha**2 * (n + self.kappa) - n

    def num_points(self, n: int) -> int:
        return 2 * n + 1

    def weights(self, n: int) -> tuple[Float[Array, " N"], Float[Array, " N"]]:
        lam = self._lambda(n)
        c = 0.5 / (n + lam)
        w0 = lam / (n + lam)
        Wm = jnp.full(2 * n + 1, c).at[0].set(w0)
        Wc = jnp.full(2 * n + 1, c).at[0].set(w0 + 1.0 - self.alpha**2 + self.beta)
        return Wm, Wc

    def points(self, mean: Float[Array, " n"], cov: Float[Array, "n n"]) -> Float[Array, "N n"]:
        n = mean.shape[-1]
        lam = self._lambda(n)
        if self.jitter:
            cov = cov + self.jitter * jnp.eye(n, dtype=cov.dtype)
        L = jnp.linalg.cholesky((n + lam) * cov)  # lower: L L^T = (n + lam) P
        return jnp.concatenate([mean[None, :], mean + L.T, mean - L.T], axis=0)


def unscented_transform(
    sigmas: Float[Array, "N d"],
    Wm: Float[Array, " N"],
    Wc: Float[Array, " N"],
    noise_cov: Float[Array, "d d"] | None = None,
) -> Gaussian:
    r"""Weighted mean and covariance of (transformed) sigma points.

    .. math::

        \bar y = \sum_i W^m_i \mathcal Y_i, \qquad
        P_y = \sum_i W^c_i (\mathcal Y_i - \bar y)(\mathcal Y_i - \bar y)^\top
              + \text{noise\_cov}.
    """
    mean = Wm @ sigmas
    dev = sigmas - mean
    cov = (dev * Wc[:, None]).T @ dev
    if noise_cov is not None:
        cov = cov + noise_cov
    return Gaussian(mean, cov)


def ukf_predict(
    belief: Gaussian,
    f: Callable[[Float[Array, " n"]], Float[Array, " n"]],
    Q: Float[Array, "n n"],
    scheme: SigmaPointScheme,
) -> Gaussian:
    r"""UKF time update for ``x_{k+1} = f(x_k) + w_k``, ``w_k ~ N(0, Q)``.

    .. math::

        \mathcal X = \text{points}(m, P), \quad \mathcal X^f_i = f(\mathcal X_i),
        \quad m^- = \sum_i W^m_i \mathcal X^f_i, \quad
        P^- = \sum_i W^c_i (\mathcal X^f_i - m^-)(\mathcal X^f_i - m^-)^\top + Q .

    ``f`` maps one state vector; it is ``vmap``-ed over the sigma points.
    ``P^-`` is symmetrised.
    """
    m, P = belief
    Wm, Wc = scheme.weights(m.shape[-1])
    X = scheme.points(m, P)
    FX = jax.vmap(f)(X)
    pred = unscented_transform(FX, Wm, Wc, Q)
    return Gaussian(pred.mean, symmetrize(pred.cov))


def ukf_update(
    belief: Gaussian,
    y: Float[Array, " m"],
    h: Callable[[Float[Array, " n"]], Float[Array, " m"]],
    R: Float[Array, "m m"],
    scheme: SigmaPointScheme,
    mask: Bool[Array, " m"] | None = None,
) -> tuple[Gaussian, UpdateInfo]:
    r"""UKF measurement update for ``y = h(x) + v``, ``v ~ N(0, R)``.

    Sigma points are drawn from the predicted belief ``(m^-, P^-)``
    (as filterpy does after its predict step):

    .. math::

        \mathcal Z_i &= h(\mathcal X_i), \quad \hat y = \sum_i W^m_i \mathcal Z_i, \quad
        S = \sum_i W^c_i (\mathcal Z_i - \hat y)(\mathcal Z_i - \hat y)^\top + R, \\
        P_{xz} &= \sum_i W^c_i (\mathcal X_i - m^-)(\mathcal Z_i - \hat y)^\top, \quad
        K = P_{xz} S^{-1}, \\
        m^+ &= m^- + K (y - \hat y), \qquad P^+ = P^- - K S K^\top \\
            &= \sum_i W^c_i r_i r_i^\top + K R K^\top, \quad
            r_i = (\mathcal X_i - m^-) - K (\mathcal Z_i - \hat y).

    ``K^\top = S^{-1} P_{xz}^\top`` comes from a Cholesky factorisation of ``S``
    (``cho_solve``, no explicit inverse). ``P^+`` is computed by the second,
    Joseph-like expression, which equals ``P^- - K S K^T`` for any ``h``
    (expand it using ``K S = P_xz`` and ``sum_i W^c_i dX_i dX_i^T = P^-``) but
    cancels inside the residuals ``r_i`` instead of between two covariance
    matrices, so it is a sum of squares (positive semi-definite whenever all
    ``W^c_i >= 0``) and keeps its small eigenvalues when ``R`` is tiny. Because
    it uses the sigma points' own covariance, a scheme's ``jitter`` enters
    prediction and update consistently. ``P^+`` is symmetrised. It differs
    from filterpy's ``P - K S K^T`` only by round-off.

    ``mask`` (bool ``(m,)``, ``True`` = reported) works as in
    :func:`~dualest.filters.kalman.kf_update`: masked components of the
    measurement deviations ``Z_i - y_hat`` and of the innovation are zeroed and
    their rows/columns of ``R`` replaced by the identity's, so they get zero
    gain, and the result equals the update with only the reported rows of
    ``y, h, R`` (to round-off); with every sensor masked it returns ``belief``
    exactly; ``nis`` counts only reported components.
    """
    m, P = belief
    Wm, Wc = scheme.weights(m.shape[-1])
    X = scheme.points(m, P)
    Z = jax.vmap(h)(X)  # (N, m)
    y_hat = Wm @ Z
    dZ = Z - y_hat
    if mask is not None:
        dZ = jnp.where(jnp.asarray(mask, dtype=bool)[None, :], dZ, 0.0)
    innovation, R = _mask_measurement(y, y_hat, R, mask)
    dX = X - m
    WdZ = dZ * Wc[:, None]
    S = symmetrize(WdZ.T @ dZ + R)
    Pxz = dX.T @ WdZ  # (n, m)
    chol_S = cho_factor(S, lower=True)
    K = cho_solve(chol_S, Pxz.T).T  # (n, m)
    mean = m + K @ innovation
    # Joseph-like form: sum_i Wc_i r_i r_i^T + K R K^T with r_i = dX_i - K dZ_i.
    resid = dX - dZ @ K.T  # (N, n)
    cov = symmetrize((resid * Wc[:, None]).T @ resid + K @ R @ K.T)
    if mask is not None:
        # All sensors masked: return the prior exactly (the sum-of-squares
        # form above would reproduce P only to round-off).
        cov = jnp.where(jnp.any(jnp.asarray(mask, dtype=bool)), cov, P)
    info = UpdateInfo(innovation, S, _nis(chol_S[0], innovation))
    return Gaussian(mean, cov), info
