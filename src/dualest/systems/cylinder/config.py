"""Configuration of the cylinder full-order model.

:class:`CylinderConfig` (all but the Reynolds number) with its
:meth:`~CylinderConfig.production` and :meth:`~CylinderConfig.ci` presets,
:func:`mesh_cell_count` (the configuration's cell count, which
``CylinderConfig.n_cells`` needs, so it lives here rather than in
:mod:`.mesh`) and :func:`config_hash`, the key of the case cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
from dataclasses import dataclass

from ...errors import ConfigError

__all__ = [
    "CASE_FORMAT_VERSION",
    "MARKER_NAME",
    "MAX_ROTATION_RATE",
    "CylinderConfig",
    "check_rotation_rate",
    "config_hash",
    "continued_hash",
    "mesh_cell_count",
]

#: Bumped whenever the generated case changes in a way that invalidates caches.
CASE_FORMAT_VERSION = 1

#: Name of the marker file written (atomically) after a successful run.
MARKER_NAME = "dualest-run.json"

#: Largest accepted ``|alpha|`` (dimensionless rotation rate ``Omega D / (2 U)``).
#: Periodic shedding behind a rotating cylinder stops near ``alpha = 1.8``
#: at ``Re = 100`` and at lower ``alpha`` for lower ``Re`` (Kang, Choi & Lee
#: 1999; at 1.91 for ``Re = 200``, Mittal & Kumar 2003, who find a second,
#: one-sided shedding only for ``4.34 < alpha < 4.70``), so a run beyond it
#: has no shedding cycle to settle on.
MAX_ROTATION_RATE = 2.0


def check_rotation_rate(alpha: object) -> float:
    """``alpha`` as a float; :class:`ConfigError` naming it if not a finite real of ``|alpha| <= 2``."""
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real):
        raise ConfigError(f"alpha (rotation rate) must be a real number, got {alpha!r}")
    a = float(alpha)
    if not math.isfinite(a):
        raise ConfigError(f"alpha (rotation rate) must be finite, got {a!r}")
    if abs(a) > MAX_ROTATION_RATE:
        raise ConfigError(
            f"alpha = {a:g} is beyond the accepted |alpha| <= {MAX_ROTATION_RATE:g}: periodic "
            f"shedding stops near alpha = 1.8 for Re <= 100 (Kang, Choi & Lee 1999)")
    return a + 0.0  # -0.0 -> 0.0


@dataclass(frozen=True)
class CylinderConfig:
    """Immutable description of one cylinder-flow simulation (all but ``Re``).

    Lengths are in cylinder diameters, velocities in units of the free stream,
    times in ``D / U``.

    Mesh
        ``n_front``, ``n_side``, ``n_rear``: cells along the upstream quarter
        (135..225 degrees), each lateral quarter and the downstream quarter
        (-45..45 degrees) of the cylinder circumference, so
        ``n_front + 2 n_side + n_rear`` around it.  The lateral quarters see the
        fastest flow and set the largest Courant number (``dt = 0.05`` is
        fixed, and PISO becomes unstable above a Courant number of about 2.5),
        so they are the coarsest; the downstream quarter also sets the lateral
        resolution of the wake band ``|y| < ring_half_width``.
        ``n_radial``: cells across the O-ring; ``wall_cell_size``: radial size of the first cell at the
        wall (along the axes); ``ring_half_width``: half-width of the square
        that bounds the O-ring; ``n_upstream``, ``n_wake``, ``n_lateral``:
        cells from the ring to the inlet, to the outlet (wake region) and to
        each lateral boundary.  Outer gradings follow from continuity of the
        cell size (:func:`geometric_expansion`).
    Domain
        ``x_upstream < 0 < x_downstream``, ``y_half_width``; ``span``: the
        thickness of the single cell layer in ``z``.
    Solver
        ``solver`` (``"pimpleFoam"`` or ``"icoFoam"``), ``dt`` (solver step),
        ``sample_interval`` (snapshot spacing, a multiple of ``dt``),
        ``end_time`` (length of the first run; :func:`simulate_cylinder`
        continues runs whose transient needs longer), ``write_start`` (no snapshots are written before it, to
        keep the disk small), ``n_outer_correctors`` / ``n_correctors``
        (PIMPLE loop; 1 outer corrector = PISO), ``n_non_orthogonal_correctors``,
        ``convection_scheme``, ``laplacian_scheme`` (its last words also give
        the ``snGrad`` scheme).

        The defaults (2 outer correctors, 1 non-orthogonal corrector) were chosen by measurement:
        ``docs/validation.md``.
    Initial perturbation
        ``perturbation_circulation`` (counter-clockwise positive),
        ``perturbation_centre``, ``perturbation_radius``; see
        :func:`initial_velocity`.
    Post-processing
        ``probe_points``: wake points where the velocity is recorded every
        step; ``n_snapshots``: post-transient snapshots kept per run;
        ``settle_rel_tol`` / ``settle_cycles``: the transient criterion of
        :func:`settled_time`.
    """

    # mesh
    n_front: int = 24
    n_side: int = 22
    n_rear: int = 40
    n_radial: int = 36
    wall_cell_size: float = 0.02
    ring_half_width: float = 3.0
    n_upstream: int = 25
    n_wake: int = 130
    n_lateral: int = 24
    # domain
    x_upstream: float = -20.0
    x_downstream: float = 40.0
    y_half_width: float = 20.0
    span: float = 1.0
    # solver
    solver: str = "pimpleFoam"
    dt: float = 0.05
    sample_interval: float = 0.25
    end_time: float = 170.0
    write_start: float = 0.0
    n_outer_correctors: int = 2
    n_correctors: int = 2
    convection_scheme: str = "Gauss linearUpwind grad(U)"
    laplacian_scheme: str = "Gauss linear corrected"
    n_non_orthogonal_correctors: int = 1
    # initial perturbation
    perturbation_circulation: float = 3.0
    perturbation_centre: tuple[float, float] = (1.5, 0.5)
    perturbation_radius: float = 0.5
    # post-processing
    probe_points: tuple[tuple[float, float], ...] = ((3.0, 0.0), (5.0, 0.5), (10.0, 0.0))
    n_snapshots: int = 401
    settle_rel_tol: float = 0.01
    settle_cycles: int = 3

    def __post_init__(self) -> None:
        steps = self.sample_interval / self.dt
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(
                f"sample_interval ({self.sample_interval}) must be a positive "
                f"multiple of dt ({self.dt})"
            )
        if self.solver not in ("pimpleFoam", "icoFoam"):
            raise ValueError(f"solver must be 'pimpleFoam' or 'icoFoam', got {self.solver!r}")
        if not (self.x_upstream < -self.ring_half_width < self.ring_half_width < self.x_downstream):
            raise ValueError("need x_upstream < -ring_half_width < ring_half_width < x_downstream")
        if not (0.5 < self.ring_half_width < self.y_half_width):
            raise ValueError("need 0.5 < ring_half_width < y_half_width")
        for name in ("n_front", "n_side", "n_rear", "n_radial", "n_upstream", "n_wake", "n_lateral", "n_snapshots"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if not (0 < self.wall_cell_size < self.ring_half_width - 0.5):
            raise ValueError("wall_cell_size must lie in (0, ring_half_width - 0.5)")

    @property
    def steps_per_sample(self) -> int:
        """Solver steps between two snapshots."""
        return round(self.sample_interval / self.dt)

    @property
    def n_cells(self) -> int:
        """Number of cells of the mesh (see :func:`mesh_cell_count`)."""
        return mesh_cell_count(self)

    @property
    def state_dimension(self) -> int:
        """Length of one snapshot: two velocity components per cell."""
        return 2 * self.n_cells

    def replace(self, **changes: object) -> CylinderConfig:
        """Return a copy with ``changes`` applied (the config itself is frozen)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def production(cls) -> CylinderConfig:
        """The paper-size case: an O-grid of 18,184 cells (paper: 18,840).

        Snapshot dimension 36,368 (paper: 37,680); domain ``[-20, 40] x [-20, 20]``;
        401 post-transient snapshots.
        """
        return cls()

    @classmethod
    def ci(cls) -> CylinderConfig:
        """A small recipe for tests and CI (about 5,000 cells, a short run).

        Still sheds within 3% of Williamson's Strouhal number at ``Re = 100``.
        """
        return cls(
            n_front=20,
            n_side=20,
            n_rear=28,
            n_radial=22,
            wall_cell_size=0.02,
            ring_half_width=2.0,
            n_upstream=14,
            n_wake=42,
            n_lateral=14,
            x_upstream=-15.0,
            x_downstream=25.0,
            end_time=90.0,
            n_snapshots=81,
        )


def mesh_cell_count(cfg: CylinderConfig) -> int:
    """Number of cells of the blockMesh O-grid described by ``cfg``."""
    nf, ns, nb, nr = cfg.n_front, cfg.n_side, cfg.n_rear, cfg.n_radial
    nu, nw, nl = cfg.n_upstream, cfg.n_wake, cfg.n_lateral
    ring = nr * (nf + 2 * ns + nb)
    return ring + nf * nu + nb * nw + 2 * ns * nl + 2 * nl * (nu + nw)


def config_hash(cfg: CylinderConfig, Re: float | None = None, alpha: float = 0.0) -> str:
    """Stable 16-hex-digit hash of the config (and ``Re``, ``alpha``), used by the case cache.

    ``alpha = 0`` (no rotation) hashes as before the rotation rate existed, so
    the caches of non-rotating runs stay valid.
    """
    alpha = check_rotation_rate(alpha)
    payload: dict[str, object] = {
        "config": dataclasses.asdict(cfg),
        "Re": None if Re is None else float(Re),
        "format": CASE_FORMAT_VERSION,
    }
    if alpha != 0.0:
        payload["alpha"] = alpha
    blob = json.dumps(payload, sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def continued_hash(cfg: CylinderConfig, Re: float, alpha: float, source_hash: str) -> str:
    """Cache key of a run at ``(Re, alpha)`` continued from the case whose key is ``source_hash``.

    Its data differ from those of the run from rest (:func:`config_hash`), so the key covers where it
    started; a source that was itself continued carries its own start in its key, so the key covers the
    whole chain back to the run from rest.
    """
    blob = json.dumps({"case": config_hash(cfg, Re, alpha), "source": str(source_hash),
                       "kind": "continued"}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
