"""The Kalman filter's steady state: the discrete algebraic Riccati equation."""

from __future__ import annotations

import numpy as np
import scipy.linalg


def steady_state_cov(A, Q, H, R) -> np.ndarray:
    """Posterior covariance of the Kalman filter on ``x' = A x + w, y = H x + v`` in steady state
    (discrete algebraic Riccati equation; iterated from ``Q`` where scipy's solver fails)."""
    A, Q, H, R = (np.asarray(a, dtype=float) for a in (A, Q, H, R))
    try:
        Pp = scipy.linalg.solve_discrete_are(A.T, H.T, Q, R)
    except (np.linalg.LinAlgError, ValueError):
        Pp = Q.copy()
        for _ in range(5000):
            S = H @ Pp @ H.T + R
            P = Pp - Pp @ H.T @ np.linalg.solve(S, H @ Pp)
            Pn = A @ P @ A.T + Q
            if np.allclose(Pn, Pp, rtol=1e-10, atol=0.0):
                break
            Pp = Pn
    S = H @ Pp @ H.T + R
    P = Pp - Pp @ H.T @ np.linalg.solve(S, H @ Pp)
    return 0.5 * (P + P.T)
