"""dualest: dual parametric and state estimation for PDEs.

Implements Mowlavi & Benosman, "Dual Parametric and State Estimation for Partial
Differential Equations": POD/DMD reduced-order models (robust and adaptive
polytopic) combined with Kalman filters (rROM-KF, apROM-jKF, apROM-mKF).

Shape convention (everywhere in the package): snapshot arrays are
``(time, space)``; a reduced state is ``(r,)``; a batch of reduced states is
``(..., r)``.

Floating point: importing :mod:`dualest` enables JAX's 64-bit mode
(``jax_enable_x64``) exactly once, here.  This is the only global setting the
package touches; the estimators and solvers are validated in float64.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._version import __version__  # noqa: E402
