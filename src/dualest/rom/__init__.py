r"""Reduced-order models: POD, DMD, the robust ROM and the adaptive polytopic ROM.

Notation follows the paper (Mowlavi & Benosman, Sec. III) with the package's shape convention:
one trajectory is a ``(time, space)`` array whose rows are snapshots :math:`z_k`.  For trajectory
:math:`i` with snapshots :math:`z_0..z_m`, :math:`X^{(i)} = [z_0..z_{m-1}]` and
:math:`Y^{(i)} = [z_1..z_m]` (columns are snapshots in the paper's notation); :math:`X, Y` are
their concatenations over the training parameters.

* POD (:mod:`.pod`): truncated SVD :math:`X \simeq U \Sigma V^T`, reduced state :math:`x = U^T z`.
* Robust ROM: :math:`A_r = U^T Y V \Sigma^{-1}` (never forming the :math:`n \times n` matrix).
* Local DMD operators (:mod:`.dmd`): :math:`A_r^{(i)} = (U^T Y^{(i)} V_i) \Sigma_i^{-1} (U_i^T U)`.
* Polytopic ROM: :math:`\bar A_r(p) = \sum_i w_i(p) A_r^{(i)}` with a weight function
  (:mod:`.weights`) in a coordinate of the parameter (:mod:`.coordinate`).
* Beyond the paper: node operators from one joint fit over all trajectories (:mod:`.joint`), a
  fit from one Gram matrix for data tall in space (:mod:`.tall`), the same fit out of core from a
  chunked zarr store by dask (:mod:`.outofcore`), and a reconstruction lift
  beyond the POD span (:mod:`.lift`).

:func:`fit_models` is the one entry point that fits both models.
"""

from .coordinate import POWER_GRID, check_coordinate, param_coordinate
from .dmd import DMD, dmd
from .fit import (
    LOCAL_FITS,
    fit_models,
    fit_pod,
    fit_polytopic_rom,
    fit_robust_rom,
    leave_one_out_residual_cov,
)
from .joint import RIDGE_GRID, fit_joint_operators
from .lift import LIFT_DEGREES, Lift, LiftSystem, fit_lift, lift_label
from .models import LinearROM, Models, PolytopicROM
from .outofcore import SnapshotStore, fit_models_outofcore, open_snapshots, write_snapshots
from .pod import ThinSVD, thin_svd
from .weights import (WEIGHT_FUNCTIONS, BarycentricWeights, LinearInterpWeights, SoftmaxWeights, WeightFunction,
                      check_tensor_grid, make_weights)

__all__ = [
    "BarycentricWeights", "DMD", "LIFT_DEGREES", "LOCAL_FITS", "POWER_GRID", "RIDGE_GRID", "WEIGHT_FUNCTIONS", "Lift",
    "LiftSystem",
    "LinearInterpWeights", "LinearROM", "Models", "PolytopicROM", "SnapshotStore", "SoftmaxWeights", "ThinSVD",
    "WeightFunction",
    "check_coordinate", "check_tensor_grid", "dmd", "fit_joint_operators", "fit_lift", "fit_models", "fit_pod", "fit_polytopic_rom",
    "fit_models_outofcore", "fit_robust_rom", "leave_one_out_residual_cov", "lift_label", "make_weights",
    "open_snapshots", "param_coordinate", "thin_svd", "write_snapshots",
]
