"""2D incompressible flow past a circular cylinder, solved with OpenFOAM.

This is the full-order model of the paper's Navier-Stokes study (Mowlavi &
Benosman, section "Navier-Stokes equations"): a cylinder of diameter ``D = 1``
centred at the origin in a uniform stream ``U = 1`` along ``+x``, with
kinematic viscosity ``nu = U D / Re``.  The equations

    du/dt + (u . grad) u = -grad p + (1/Re) laplacian u,   div u = 0

are solved by OpenFOAM's ``pimpleFoam`` (two PIMPLE outer correctors, see
:class:`CylinderConfig`) with the second-order implicit ``backward`` time
scheme, second-order ``linearUpwind`` convection and a fixed solver step
(``dt = 0.05``), on a two-dimensional O-grid built by ``blockMesh``.
Snapshots of both velocity components in every cell are written every
``0.25`` time units.

Workflow (each step is a plain function)::

    cfg = CylinderConfig.ci()                    # or .production()
    case = make_case(cfg, Re=100, path="/tmp/cyl/Re100")   # writes files only
    run_case(case, cfg)                          # blockMesh, initial field, solver
    t, cl = lift_coefficient(case)               # every solver step
    t_settled = settled_time(t, cl)              # measured end of the transient
    times = snapshot_times(case)
    times = times[times >= t_settled][:cfg.n_snapshots]
    st = strouhal(t[t >= t_settled], cl[t >= t_settled])
    times, Z = read_snapshots(case, times)       # Z: (T, 2 * ncells)
    xy = cell_centres(case)                      # (ncells, 2)

or, for several Reynolds numbers side by side with caching,
:func:`simulate_cylinder`.

Snapshot layout (used everywhere): ``Z[k] = [u_x(cell 0..n-1), u_y(cell 0..n-1)]``,
i.e. the ``x`` block of all cells followed by the ``y`` block, in OpenFOAM's
cell order; ``cell_centres(case)[i]`` is the centre of cell ``i``.  Snapshot
arrays are ``(time, space)`` as in the rest of :mod:`dualest`.

Mesh (see :func:`block_mesh_dict`): 12 hexahedral blocks, one cell thick in
``z`` with ``empty`` front and back patches:

* an O-ring of four blocks between the cylinder (arc edges, radius ``D/2``)
  and a square of half-width ``ring_half_width``, graded radially from
  ``wall_cell_size`` at the wall, with separate azimuthal counts for the
  upstream, lateral and downstream quarters (the fixed ``dt = 0.05`` limits
  the near-wall azimuthal resolution through the Courant number, most
  strongly on the lateral quarters where the flow is fastest);
* eight outer blocks on a 3 x 3 grid out to the rectangular far field
  ``[x_upstream, x_downstream] x [-y_half_width, y_half_width]``; the block
  downstream of the ring is the wake region (``n_wake`` cells).  The outer
  gradings are computed so that cell sizes are continuous across the block
  faces.

Boundary conditions: uniform velocity at the inlet, zero-gradient velocity and
``p = 0`` at the outlet, ``symmetryPlane`` at the lateral boundaries, no-slip on
the cylinder.

Initial condition (documented asymmetric perturbation, see
:func:`initial_velocity`): potential flow past the cylinder plus one Gaussian
(Lamb-Oseen) vortex of circulation ``perturbation_circulation`` and core radius
``perturbation_radius`` placed off the wake centreline at
``perturbation_centre``.  Both parts are divergence free.  The vortex breaks the
up-down symmetry, so the shedding instability starts from a finite amplitude
instead of round-off, and the flow reaches the same limit cycle much sooner.

Diagnostics recorded at every solver step by OpenFOAM function objects: the
force coefficients of the cylinder (``forceCoeffs``: lift ``Cl`` and drag
``Cd`` with reference ``U = 1``, ``D = 1``, span ``dz``) and the velocity at
the wake probe points (``probes``).

Validation (measured with OpenFOAM v1912, Strouhal number of the lift after
the transient, against Williamson's 1989 fit :func:`williamson_strouhal`):

* production mesh (18,184 cells): ``Re = 100``: St 0.16424 vs 0.16434
  (-0.06%), lift amplitude 0.32, settled at t = 44; ``Re = 60``: St 0.13579
  vs 0.13576 (+0.02%), lift amplitude 0.12 (settled at t = 113 with the
  weaker initial vortex of an earlier version); ``Re = 50``: St 0.12337 vs
  0.12307 (+0.24%), settled at t = 225 (near the threshold the envelope
  relaxes slowly), so the run is continued to t = 326.  Cost 1.85 s of CPU
  per unit of simulated time on one core;
* CI mesh (5,520 cells): ``Re = 100``: St 0.16236 (-1.2%), settled at
  t = 51, 48 s of CPU for the whole 90-unit run; ``Re = 80``: -1.0%;
  ``Re = 50``: -0.3%, settled at t = 283.

Requirements: OpenFOAM (Debian/Ubuntu: ``apt-get install -y openfoam``, v1912;
see ``scripts/install_openfoam.sh``) and the Python package ``foamlib`` (with
``pandas`` for its table reader).  Every OpenFOAM process is started under
``nice -n 19`` by default.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import sys
import threading
import time as _time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CASE_FORMAT_VERSION",
    "CylinderConfig",
    "CylinderRun",
    "OpenFOAMError",
    "NotSettledError",
    "OpenFOAMNotFoundError",
    "RunTooShortError",
    "block_mesh_dict",
    "case_name",
    "cell_centres",
    "config_hash",
    "extend_case",
    "geometric_expansion",
    "initial_velocity",
    "install_hint",
    "lift_coefficient",
    "load_run",
    "make_case",
    "mesh_cell_count",
    "openfoam_available",
    "postprocess_case",
    "probe_velocity",
    "read_snapshots",
    "require_openfoam",
    "run_case",
    "settled_time",
    "shedding_cycles",
    "simulate_cylinder",
    "snapshot_times",
    "strouhal",
    "williamson_strouhal",
]

#: Bumped whenever the generated case changes in a way that invalidates caches.
CASE_FORMAT_VERSION = 1

#: Name of the marker file written (atomically) after a successful run.
MARKER_NAME = "dualest-run.json"

#: Default location of the OpenFOAM installation of Debian's ``openfoam`` package.
DEBIAN_WM_PROJECT_DIR = "/usr/share/openfoam"

_INSTALL_LINE = (
    "OpenFOAM not found (need blockMesh, pimpleFoam and postProcess on PATH): "
    "install it with `apt-get install -y openfoam` (Debian/Ubuntu, as root; "
    "or run scripts/install_openfoam.sh)"
)

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------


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

        Measured on the CI mesh at ``Re = 100`` (St error vs Williamson, lift
        amplitude): PISO (1 outer corrector) at ``dt = 0.05``: -2.1%, 0.40;
        2 outer correctors: -1.2%, 0.30 (for 1.7x the cost); PISO at
        ``dt = 0.01``: -1.9%, 0.32.  The defaults therefore use 2 outer
        correctors, which remove the splitting error of PISO at Courant numbers
        near 2.  One non-orthogonal corrector is needed for stability at
        ``Re = 50`` (without it the explicit non-orthogonal correction of the
        pressure equation diverges within 2 time units).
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


def config_hash(cfg: CylinderConfig, Re: float | None = None) -> str:
    """Stable 16-hex-digit hash of the config (and ``Re``), used by the case cache."""
    payload = {
        "config": dataclasses.asdict(cfg),
        "Re": None if Re is None else float(Re),
        "format": CASE_FORMAT_VERSION,
    }
    blob = json.dumps(payload, sort_keys=True, default=list).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


# --------------------------------------------------------------------------
# Mesh
# --------------------------------------------------------------------------


def geometric_expansion(length: float, n: int, first: float) -> float:
    """Expansion ratio (last / first cell size) of a geometric grading.

    Finds the common ratio ``q`` of ``n`` cells whose sizes ``first * q**i``
    sum to ``length`` and returns ``q**(n - 1)``, which is what ``blockMesh``'s
    ``simpleGrading`` expects.  ``q < 1`` (contracting) is allowed.
    """
    if n < 1 or length <= 0 or first <= 0:
        raise ValueError("need n >= 1, length > 0, first > 0")
    if n == 1:
        return 1.0

    def total(q: float) -> float:
        return n * first if abs(q - 1.0) < 1e-12 else first * (q**n - 1.0) / (q - 1.0)

    lo, hi = 1e-6, 2.0
    while total(hi) < length:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if total(mid) < length:
            lo = mid
        else:
            hi = mid
    q = 0.5 * (lo + hi)
    return float(q ** (n - 1))


def mesh_cell_count(cfg: CylinderConfig) -> int:
    """Number of cells of the blockMesh O-grid described by ``cfg``."""
    nf, ns, nb, nr = cfg.n_front, cfg.n_side, cfg.n_rear, cfg.n_radial
    nu, nw, nl = cfg.n_upstream, cfg.n_wake, cfg.n_lateral
    ring = nr * (nf + 2 * ns + nb)
    return ring + nf * nu + nb * nw + 2 * ns * nl + 2 * nl * (nu + nw)


def _gradings(cfg: CylinderConfig) -> dict[str, float]:
    """Expansion ratios of every block direction (continuous cell sizes)."""
    R, a = 0.5, cfg.ring_half_width
    radial = geometric_expansion(a - R, cfg.n_radial, cfg.wall_cell_size)
    # first outer cell = last radial cell of the ring along the axes (continuous sizes)
    q = radial ** (1.0 / max(cfg.n_radial - 1, 1))
    h_out = cfg.wall_cell_size * q ** (cfg.n_radial - 1)
    return {
        "radial": radial,
        "upstream": geometric_expansion(-cfg.x_upstream - a, cfg.n_upstream, h_out),
        "wake": geometric_expansion(cfg.x_downstream - a, cfg.n_wake, h_out),
        "lateral": geometric_expansion(cfg.y_half_width - a, cfg.n_lateral, h_out),
    }


# hex faces with outward normals (OpenFOAM's hex cell model)
_HEX_FACES = {
    "x-": (0, 4, 7, 3),
    "x+": (1, 2, 6, 5),
    "y-": (0, 1, 5, 4),
    "y+": (3, 7, 6, 2),
    "z-": (0, 3, 2, 1),
    "z+": (4, 5, 6, 7),
}


def block_mesh_dict(cfg: CylinderConfig) -> dict[str, object]:
    """Entries of ``system/blockMeshDict`` for the O-grid of ``cfg`` (foamlib data).

    Vertices in the ``z = 0`` plane: ``g(i, j) = 4 j + i`` for the 4 x 4 grid of
    points ``(X_i, Y_j)`` with ``X = (x_upstream, -a, a, x_downstream)`` and
    ``Y = (-H, -a, a, H)`` (the four inner points are the corners of the ring
    square), then ``16 + k`` for the points of the cylinder at
    ``45 + 90 k`` degrees; the ``z = span`` plane repeats them with offset 20.
    """
    R, a, H = 0.5, cfg.ring_half_width, cfg.y_half_width
    X = (cfg.x_upstream, -a, a, cfg.x_downstream)
    Y = (-H, -a, a, H)
    dz = cfg.span

    pts2d: list[tuple[float, float]] = [(X[i], Y[j]) for j in range(4) for i in range(4)]
    angles = [math.radians(45 + 90 * k) for k in range(4)]
    pts2d += [(R * math.cos(t), R * math.sin(t)) for t in angles]
    npl = len(pts2d)  # 20
    vertices = [[x, y, 0.0] for x, y in pts2d] + [[x, y, dz] for x, y in pts2d]

    def g(i: int, j: int) -> int:
        return 4 * j + i

    def c(k: int) -> int:
        return 16 + (k % 4)

    grad = _gradings(cfg)
    nr = cfg.n_radial
    # azimuthal cells of ring block k (k = 0: rear, 1: top, 2: front, 3: bottom)
    n_az = (cfg.n_rear, cfg.n_side, cfg.n_front, cfg.n_side)
    blocks: list[object] = []
    patches: dict[str, list[list[int]]] = {
        "inlet": [], "outlet": [], "top": [], "bottom": [], "cylinder": [], "frontAndBack": [],
    }

    def add_block(quad: Sequence[int], cells: tuple[int, int], grading: tuple[float, float],
                  sides: dict[str, str]) -> None:
        hexv = [*quad, *(v + npl for v in quad)]
        blocks.extend(["hex", hexv, [cells[0], cells[1], 1], "simpleGrading",
                       [grading[0], grading[1], 1]])
        for side, patch in {**sides, "z-": "frontAndBack", "z+": "frontAndBack"}.items():
            patches[patch].append([hexv[i] for i in _HEX_FACES[side]])

    # O-ring: local x = radial (outward), local y = azimuthal (counter-clockwise)
    corner = {0: g(2, 2), 1: g(1, 2), 2: g(1, 1), 3: g(2, 1)}  # square corner at 45+90k deg
    for k in range(4):
        quad = (c(k - 1), corner[(k - 1) % 4], corner[k], c(k))
        add_block(quad, (nr, n_az[k]), (grad["radial"], 1.0), {"x-": "cylinder"})

    # outer 3 x 3 grid without its centre; the middle row/column match the ring
    nx = (cfg.n_upstream, cfg.n_side, cfg.n_wake)
    ny_middle = (cfg.n_front, None, cfg.n_rear)
    gx = (1.0 / grad["upstream"], 1.0, grad["wake"])
    gy = (1.0 / grad["lateral"], 1.0, grad["lateral"])
    for j in range(3):
        for i in range(3):
            if i == 1 and j == 1:
                continue
            sides = {}
            if i == 0:
                sides["x-"] = "inlet"
            if i == 2:
                sides["x+"] = "outlet"
            if j == 0:
                sides["y-"] = "bottom"
            if j == 2:
                sides["y+"] = "top"
            quad = (g(i, j), g(i + 1, j), g(i + 1, j + 1), g(i, j + 1))
            ny = cfg.n_lateral if j != 1 else ny_middle[i]
            assert ny is not None
            add_block(quad, (nx[i], ny), (gx[i], gy[j]), sides)

    edges: list[object] = []
    for k in range(4):  # arcs c(k-1) -> c(k) through the point at 90 k degrees
        mid = (R * math.cos(math.radians(90 * k)), R * math.sin(math.radians(90 * k)))
        for off, z in ((0, 0.0), (npl, dz)):
            edges.extend(["arc", c(k - 1) + off, c(k) + off, [mid[0], mid[1], z]])

    types = {"inlet": "patch", "outlet": "patch", "top": "symmetryPlane",
             "bottom": "symmetryPlane", "cylinder": "wall", "frontAndBack": "empty"}
    boundary = [(name, {"type": types[name], "faces": faces}) for name, faces in patches.items()]
    return {
        "scale": 1,
        "vertices": vertices,
        "blocks": blocks,
        "edges": edges,
        "boundary": boundary,
        "mergePatchPairs": [],
    }


# --------------------------------------------------------------------------
# Initial condition
# --------------------------------------------------------------------------


def initial_velocity(cfg: CylinderConfig, xy: FloatArray) -> FloatArray:
    """Initial velocity ``(n, 3)`` at points ``xy`` ``(n, 2)``: potential flow + a vortex.

    Potential flow past a cylinder of radius ``R = 1/2`` in a unit stream,

        u = 1 - R^2 (x^2 - y^2) / r^4,    v = -2 R^2 x y / r^4,

    plus a Gaussian (Lamb-Oseen) vortex of circulation ``G``
    (``perturbation_circulation``), core radius ``s`` (``perturbation_radius``)
    centred at ``(x0, y0)`` (``perturbation_centre``, off the wake centreline):

        u_theta(rho) = G / (2 pi rho) * (1 - exp(-rho^2 / s^2)),

    with ``rho`` the distance to ``(x0, y0)``.  Both fields are divergence free;
    the vortex makes the start asymmetric so that shedding begins at once.
    """
    x, y = xy[:, 0], xy[:, 1]
    R2 = 0.25
    r2 = np.maximum(x**2 + y**2, R2)
    u = 1.0 - R2 * (x**2 - y**2) / r2**2
    v = -2.0 * R2 * x * y / r2**2
    x0, y0 = cfg.perturbation_centre
    dx, dy = x - x0, y - y0
    rho2 = dx**2 + dy**2
    with np.errstate(invalid="ignore", divide="ignore"):
        factor = np.where(
            rho2 > 1e-24,
            cfg.perturbation_circulation / (2 * np.pi * rho2)
            * (1.0 - np.exp(-rho2 / cfg.perturbation_radius**2)),
            cfg.perturbation_circulation / (2 * np.pi * cfg.perturbation_radius**2),
        )
    u = u - factor * dy
    v = v + factor * dx
    return np.stack([u, v, np.zeros_like(u)], axis=1)


# --------------------------------------------------------------------------
# Case files
# --------------------------------------------------------------------------


def _control_dict(cfg: CylinderConfig, end_time: float | None = None) -> dict[str, object]:
    end = cfg.end_time if end_time is None else end_time
    probe_locations = [[float(x), float(y), 0.5 * cfg.span] for x, y in cfg.probe_points]
    functions = {
        # U only, every sample_interval, from write_start on
        "writeU": {
            "type": "writeObjects",
            "libs": ['"libutilityFunctionObjects.so"'],
            "objects": ["U"],
            "writeOption": "anyWrite",
            "writeControl": "timeStep",
            "writeInterval": cfg.steps_per_sample,
            "timeStart": float(cfg.write_start),
        },
        "forceCoeffs": {
            "type": "forceCoeffs",
            "libs": ['"libforces.so"'],
            "patches": ["cylinder"],
            "rho": "rhoInf",
            "rhoInf": 1.0,
            "CofR": [0.0, 0.0, 0.0],
            "liftDir": [0.0, 1.0, 0.0],
            "dragDir": [1.0, 0.0, 0.0],
            "pitchAxis": [0.0, 0.0, 1.0],
            "magUInf": 1.0,
            "lRef": 1.0,
            "Aref": float(cfg.span),
            "writeControl": "timeStep",
            "writeInterval": 1,
            "log": False,
        },
        "probes": {
            "type": "probes",
            "libs": ['"libsampling.so"'],
            "fields": ["U"],
            "probeLocations": probe_locations,
            "writeControl": "timeStep",
            "writeInterval": 1,
        },
    }
    n_steps = round(end / cfg.dt)
    return {
        "application": cfg.solver,
        "startFrom": "startTime",
        "startTime": 0,
        "stopAt": "endTime",
        "endTime": float(end),
        "deltaT": float(cfg.dt),
        # full fields (U, p, phi) only once, at the end time
        "writeControl": "timeStep",
        "writeInterval": n_steps,
        "purgeWrite": 0,
        "writeFormat": "binary",
        "writePrecision": 10,
        "writeCompression": False,
        "timeFormat": "general",
        "timePrecision": 8,
        "runTimeModifiable": False,
        "adjustTimeStep": False,
        "functions": functions,
    }


def _words(text: str) -> str | float | tuple[str | float, ...]:
    """A multi-word OpenFOAM entry (``Gauss linear limited 0.5``) as foamlib expects it."""

    def token(w: str) -> str | float:
        try:
            return float(w)
        except ValueError:
            return w

    parts = tuple(token(w) for w in text.split())
    return parts[0] if len(parts) == 1 else parts


def _fv_schemes(cfg: CylinderConfig) -> dict[str, object]:
    return {
        "ddtSchemes": {"default": "backward"},
        "gradSchemes": {"default": _words("Gauss linear")},
        "divSchemes": {
            "default": "none",
            "div(phi,U)": _words(cfg.convection_scheme),
            "div((nuEff*dev2(T(grad(U)))))": _words("Gauss linear"),
        },
        "laplacianSchemes": {"default": _words(cfg.laplacian_scheme)},
        "interpolationSchemes": {"default": "linear"},
        "snGradSchemes": {"default": _words(cfg.laplacian_scheme.split(maxsplit=2)[2])},
    }


def _fv_solution(cfg: CylinderConfig) -> dict[str, object]:
    p_solver = {"solver": "GAMG", "smoother": "GaussSeidel", "tolerance": 1e-6, "relTol": 0.01}
    u_solver = {"solver": "smoothSolver", "smoother": "symGaussSeidel",
                "tolerance": 1e-8, "relTol": 0.0}
    algo = {
        "nOuterCorrectors": cfg.n_outer_correctors,
        "nCorrectors": cfg.n_correctors,
        "nNonOrthogonalCorrectors": cfg.n_non_orthogonal_correctors,
        "pRefCell": 0,
        "pRefValue": 0.0,
    }
    out: dict[str, object] = {
        "solvers": {
            "p": p_solver,
            "pFinal": {**p_solver, "relTol": 0.0},
            '"(U|UFinal)"': u_solver,
        },
    }
    out["PISO" if cfg.solver == "icoFoam" else "PIMPLE"] = algo
    return out


def make_case(cfg: CylinderConfig, Re: float, path: str | os.PathLike[str]) -> Path:
    """Write a complete OpenFOAM case for ``cfg`` at Reynolds number ``Re`` into ``path``.

    Only files are written (no OpenFOAM process runs): ``system/`` (blockMeshDict,
    controlDict, fvSchemes, fvSolution), ``constant/transportProperties``
    (``nu = 1 / Re``) and ``turbulenceProperties`` (laminar), and ``0/U``,
    ``0/p`` with uniform internal fields.  The perturbed initial velocity needs
    the mesh and is written by :func:`run_case` after ``blockMesh``.  An existing
    ``path`` is replaced.  Returns ``path``.
    """
    from foamlib import Dimensioned, FoamFile

    if Re <= 0:
        raise ValueError(f"Re must be positive, got {Re}")
    path = Path(path)
    if path.exists():
        shutil.rmtree(path)
    for sub in ("system", "constant", "0"):
        (path / sub).mkdir(parents=True)

    def write(rel: str, entries: dict[str, object], *, cls: str = "dictionary",
              obj: str | None = None) -> None:
        f = FoamFile(path / rel)
        with f:
            f["FoamFile"] = {
                "version": 2.0,
                "format": "ascii",
                "class": cls,
                "location": f'"{Path(rel).parent}"',
                "object": obj or Path(rel).name,
            }
            for key, value in entries.items():
                f[key] = value

    write("system/blockMeshDict", block_mesh_dict(cfg))
    write("system/controlDict", _control_dict(cfg))
    write("system/fvSchemes", _fv_schemes(cfg))
    write("system/fvSolution", _fv_solution(cfg))
    write(
        "constant/transportProperties",
        {"transportModel": "Newtonian", "nu": Dimensioned(1.0 / Re, [0, 2, -1, 0, 0, 0, 0])},
    )
    write("constant/turbulenceProperties", {"simulationType": "laminar"})

    lateral = {"type": "symmetryPlane"}
    write(
        "0/U",
        {
            "dimensions": FoamFile.DimensionSet(length=1, time=-1),
            "internalField": [1.0, 0.0, 0.0],
            "boundaryField": {
                "inlet": {"type": "fixedValue", "value": [1.0, 0.0, 0.0]},
                "outlet": {"type": "zeroGradient"},
                "top": lateral,
                "bottom": lateral,
                "cylinder": {"type": "noSlip"},
                "frontAndBack": {"type": "empty"},
            },
        },
        cls="volVectorField",
    )
    write(
        "0/p",
        {
            "dimensions": FoamFile.DimensionSet(length=2, time=-2),
            "internalField": 0.0,
            "boundaryField": {
                "inlet": {"type": "zeroGradient"},
                "outlet": {"type": "fixedValue", "value": 0.0},
                "top": lateral,
                "bottom": lateral,
                "cylinder": {"type": "zeroGradient"},
                "frontAndBack": {"type": "empty"},
            },
        },
        cls="volScalarField",
    )
    (path / "case.foam").touch()  # for ParaView
    (path / "dualest-case.json").write_text(
        json.dumps({"Re": float(Re), "config": dataclasses.asdict(cfg),
                    "hash": config_hash(cfg, Re), "format": CASE_FORMAT_VERSION}, indent=1)
    )
    return path


# --------------------------------------------------------------------------
# Running OpenFOAM
# --------------------------------------------------------------------------


class OpenFOAMNotFoundError(RuntimeError):
    """OpenFOAM's executables are not installed / not on ``PATH``."""


class OpenFOAMError(RuntimeError):
    """An OpenFOAM utility or solver failed; the message ends with its log tail."""


def install_hint() -> str:
    """The one-line message naming what to install."""
    return _INSTALL_LINE


def openfoam_available() -> bool:
    """True if ``blockMesh``, ``pimpleFoam`` and ``postProcess`` are on ``PATH``."""
    return all(shutil.which(exe) for exe in ("blockMesh", "pimpleFoam", "postProcess"))


def require_openfoam() -> None:
    """Raise :class:`OpenFOAMNotFoundError` (one line, says what to install) if missing."""
    if not openfoam_available():
        raise OpenFOAMNotFoundError(_INSTALL_LINE)
    try:
        import foamlib  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OpenFOAMNotFoundError("foamlib not found: install it with `pip install foamlib`") from exc


def _foam_env_prefix() -> list[str]:
    """``env WM_PROJECT_DIR=...`` when the user has not sourced an OpenFOAM environment."""
    if os.environ.get("WM_PROJECT_DIR"):
        return []
    return ["env", f"WM_PROJECT_DIR={DEBIAN_WM_PROJECT_DIR}"]


def _log_tail(path: Path, n: int = 30) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n:])


def _foam_run(case: Path, app: str, args: Sequence[str] = (), *, nice: int | None = 19,
              log_name: str | None = None) -> Path:
    """Run one OpenFOAM application in ``case`` through foamlib; return its log path."""
    from foamlib import CalledProcessError, FoamCase

    cmd = [*_foam_env_prefix()]
    if nice is not None:
        cmd += ["nice", "-n", str(nice)]
    cmd += [app, *args]
    log = case / (log_name or f"log.{app}")
    if log.exists():
        log.unlink()
    try:
        FoamCase(case).run(cmd, cpus=1, log=log.name, check=True)
    except CalledProcessError as exc:
        status = f"exit status {exc.returncode}"
        if exc.returncode is not None and exc.returncode < 0:
            import signal

            sig = signal.Signals(-exc.returncode).name
            status = f"killed by {sig}"
            if sig == "SIGFPE":
                status += ": the solution diverged (Courant number too large for dt?)"
        raise OpenFOAMError(
            f"{app} failed in {case} ({status}); last lines of {log}:\n{_log_tail(log)}"
        ) from None
    except FileNotFoundError as exc:
        raise OpenFOAMNotFoundError(_INSTALL_LINE) from exc
    # some OpenFOAM errors (FOAM FATAL ERROR) exit with status 0 in utilities
    tail = _log_tail(log, 60)
    if "FOAM FATAL" in tail:
        raise OpenFOAMError(f"{app} reported a fatal error in {case}; last lines of {log}:\n{tail}")
    return log


def _latest_log_time(log: Path) -> float | None:
    """Last ``Time = t`` written by a solver into ``log`` (cheap tail read)."""
    try:
        with log.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 8192))
            chunk = fh.read().decode(errors="replace")
    except OSError:
        return None
    for line in reversed(chunk.splitlines()):
        if line.startswith("Time = "):
            try:
                return float(line.split()[2])
            except (IndexError, ValueError):
                return None
    return None


def _progress_printer(label: str, end_time: float) -> Callable[[float | None, float], None]:
    def report(t: float | None, elapsed: float) -> None:
        if t is None:
            return
        frac = t / end_time if end_time > 0 else 1.0
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        print(f"[{label}] t = {t:7.2f} / {end_time:g} ({100 * frac:5.1f}%), "
              f"{elapsed:6.0f} s elapsed, ~{eta:5.0f} s left", file=sys.stderr, flush=True)
    return report


def run_case(
    case: str | os.PathLike[str],
    cfg: CylinderConfig,
    *,
    nice: int | None = 19,
    progress: bool | Callable[[float | None, float], None] = True,
    progress_interval: float = 30.0,
) -> float:
    """Mesh, initialise and solve a case written by :func:`make_case`; return wall seconds.

    Runs ``blockMesh``, ``postProcess -func writeCellCentres`` (cell centres,
    needed for the initial field), writes the perturbed initial velocity of
    :func:`initial_velocity` into ``0/U``, then the solver, each as one serial
    process under ``nice -n {nice}`` (``nice=None``: no ``nice``).  Logs go to
    ``log.<application>`` in the case.  While the solver runs, the simulated
    time reached is reported every ``progress_interval`` seconds (to stderr, or
    to ``progress(t, elapsed_s)`` if a callable is given; ``False`` disables it).

    Raises :class:`OpenFOAMNotFoundError` if OpenFOAM is missing and
    :class:`OpenFOAMError` (with the log tail) if any step fails.
    """
    from foamlib import FoamCase

    require_openfoam()
    case = Path(case)
    t0 = _time.perf_counter()
    _foam_run(case, "blockMesh", nice=nice)
    _foam_run(case, "postProcess", ["-func", "writeCellCentres", "-time", "0"], nice=nice)
    foam = FoamCase(case)
    xy = np.asarray(foam[0]["C"].internal_field, dtype=float)[:, :2]
    u0 = initial_velocity(cfg, xy)
    u_file = foam[0]["U"]
    u_file.internal_field = u0

    _run_solver(case, cfg, cfg.end_time, nice=nice, progress=progress,
                progress_interval=progress_interval, t0=t0)
    return _time.perf_counter() - t0


def _run_solver(case: Path, cfg: CylinderConfig, end_time: float, *, nice: int | None,
                progress: bool | Callable[[float | None, float], None],
                progress_interval: float, t0: float) -> None:
    """Run the solver with a progress monitor thread (reads the log's last ``Time =``)."""
    reporter: Callable[[float | None, float], None] | None
    if progress is True:
        reporter = _progress_printer(case.name, end_time)
    elif callable(progress):
        reporter = progress
    else:
        reporter = None
    stop = threading.Event()
    log_name = f"log.{cfg.solver}"
    if (case / log_name).exists():  # a continued run: keep the earlier log
        k = 1
        while (case / f"{log_name}.{k}").exists():
            k += 1
        (case / log_name).rename(case / f"{log_name}.{k}")
    log = case / log_name

    def monitor() -> None:
        while not stop.wait(progress_interval):
            assert reporter is not None
            reporter(_latest_log_time(log), _time.perf_counter() - t0)

    thread = threading.Thread(target=monitor, daemon=True) if reporter else None
    if thread:
        thread.start()
    try:
        _foam_run(case, cfg.solver, nice=nice)
    finally:
        stop.set()
        if thread:
            thread.join()
    if reporter:
        reporter(_latest_log_time(log), _time.perf_counter() - t0)


def extend_case(
    case: str | os.PathLike[str],
    cfg: CylinderConfig,
    end_time: float,
    *,
    nice: int | None = 19,
    progress: bool | Callable[[float | None, float], None] = True,
    progress_interval: float = 30.0,
) -> float:
    """Continue a finished case from its last full write to ``end_time``; return wall seconds.

    The full fields (``U``, ``p``, ``phi`` and the old-time levels the
    ``backward`` scheme needs) are written only at the end time of a run, so
    the continuation is exact.  The function-object tables of the continuation
    go to ``postProcessing/<name>/<restart time>/`` and are concatenated by the
    readers.
    """
    from foamlib import FoamFile

    require_openfoam()
    case = Path(case)
    t0 = _time.perf_counter()
    dirs = [t for t, p in _time_dirs(case) if (p / "p").is_file() and (p / "phi").is_file()]
    if not dirs or dirs[-1] <= 0:
        raise OpenFOAMError(f"{case} has no full restart fields (U, p, phi); run it first")
    if end_time <= dirs[-1] + 0.5 * cfg.dt:
        return 0.0
    cd = FoamFile(case / "system" / "controlDict")
    with cd:
        cd["startFrom"] = "latestTime"
        cd["endTime"] = float(end_time)
        cd["writeInterval"] = round(end_time / cfg.dt)
    _run_solver(case, cfg, end_time, nice=nice, progress=progress,
                progress_interval=progress_interval, t0=t0)
    return _time.perf_counter() - t0


# --------------------------------------------------------------------------
# Reading results
# --------------------------------------------------------------------------


def _time_dirs(case: Path) -> list[tuple[float, Path]]:
    out = []
    for p in case.iterdir():
        if p.is_dir():
            try:
                out.append((float(p.name), p))
            except ValueError:
                continue
    return sorted(out)


def snapshot_times(case: str | os.PathLike[str]) -> FloatArray:
    """Times ``t > 0`` at which the case holds a velocity snapshot (sorted)."""
    return np.array([t for t, p in _time_dirs(Path(case)) if t > 0 and (p / "U").is_file()])


def read_snapshots(
    case: str | os.PathLike[str],
    times: Sequence[float] | FloatArray | None = None,
    *,
    dtype: type = np.float64,
) -> tuple[FloatArray, FloatArray]:
    """Velocity snapshots of a finished case, read with foamlib.

    Returns ``(times, Z)`` with ``times`` of shape ``(T,)`` and ``Z`` of shape
    ``(T, 2 * ncells)``: row ``k`` is ``[u_x of all cells, u_y of all cells]``
    at ``times[k]`` (cells in OpenFOAM order, matching :func:`cell_centres`).
    ``times=None`` reads every snapshot with ``t > 0``; requested times are
    matched to the written ones to within ``1e-6``.
    """
    from foamlib import FoamFieldFile

    case = Path(case)
    available = _time_dirs(case)
    if times is None:
        chosen = [(t, p) for t, p in available if t > 0 and (p / "U").is_file()]
    else:
        avail_t = np.array([t for t, _ in available])
        chosen = []
        for t in np.atleast_1d(np.asarray(times, dtype=float)):
            idx = int(np.argmin(np.abs(avail_t - t))) if avail_t.size else -1
            if idx < 0 or abs(avail_t[idx] - t) > 1e-6 or not (available[idx][1] / "U").is_file():
                raise KeyError(f"no velocity snapshot at t = {t:g} in {case}")
            chosen.append(available[idx])
    if not chosen:
        raise FileNotFoundError(f"no velocity snapshots in {case}")
    out_t = np.array([t for t, _ in chosen])
    Z: FloatArray | None = None
    for k, (_, p) in enumerate(chosen):
        u = np.asarray(FoamFieldFile(p / "U").internal_field)
        if u.ndim != 2:
            raise ValueError(f"{p / 'U'} has a uniform internal field; not a snapshot")
        if Z is None:
            Z = np.empty((len(chosen), 2 * u.shape[0]), dtype=dtype)
        n = u.shape[0]
        Z[k, :n] = u[:, 0]
        Z[k, n:] = u[:, 1]
    assert Z is not None
    return out_t, Z


def cell_centres(case: str | os.PathLike[str], *, nice: int | None = 19) -> FloatArray:
    """Cell centres ``(ncells, 2)`` (x, y) in the order used by :func:`read_snapshots`."""
    from foamlib import FoamFieldFile

    case = Path(case)
    c_file = case / "0" / "C"
    if not c_file.is_file():
        require_openfoam()
        _foam_run(case, "postProcess", ["-func", "writeCellCentres", "-time", "0"], nice=nice)
    return np.asarray(FoamFieldFile(c_file).internal_field, dtype=float)[:, :2].copy()


def _read_table(path: Path) -> FloatArray:
    from foamlib.postprocessing.table_reader import read_oftable

    return read_oftable(path).to_numpy(dtype=float)


def _postprocessing_files(case: Path, name: str, filenames: Sequence[str]) -> list[Path]:
    root = case / "postProcessing" / name
    if not root.is_dir():
        raise FileNotFoundError(f"no {root}: did the solver run?")
    files = []
    for _, d in _time_dirs(root):
        for fn in filenames:
            if (d / fn).is_file():
                files.append(d / fn)
                break
    if not files:
        raise FileNotFoundError(f"none of {list(filenames)} under {root}")
    return files


def _concat_restarts(tables: list[FloatArray]) -> FloatArray:
    """Concatenate function-object tables of restarted runs (later runs win)."""
    out = tables[0]
    for tab in tables[1:]:
        out = np.concatenate([out[out[:, 0] < tab[0, 0] - 1e-9], tab])
    return out


def lift_coefficient(case: str | os.PathLike[str]) -> tuple[FloatArray, FloatArray]:
    """``(t, Cl)`` recorded at every solver step by the ``forceCoeffs`` function object."""
    from foamlib.postprocessing.table_reader import extract_column_names

    case = Path(case)
    files = _postprocessing_files(case, "forceCoeffs", ("coefficient.dat", "forceCoeffs.dat"))
    tables = []
    for f in files:
        names = extract_column_names(f) or []
        tab = _read_table(f)
        if "Cl" not in names:
            raise ValueError(f"no Cl column in {f} (columns: {names})")
        tables.append(tab[:, [0, names.index("Cl")]])
    tab = _concat_restarts(tables)
    return tab[:, 0].copy(), tab[:, 1].copy()


def probe_velocity(case: str | os.PathLike[str]) -> tuple[FloatArray, FloatArray]:
    """``(t, U)`` at the probe points, every solver step: ``U`` is ``(nt, nprobes, 2)``."""
    case = Path(case)
    files = _postprocessing_files(case, "probes", ("U",))
    tab = _concat_restarts([_read_table(f) for f in files])
    t = tab[:, 0].copy()
    u = tab[:, 1:].reshape(len(t), -1, 3)[:, :, :2].copy()
    return t, u


# --------------------------------------------------------------------------
# Signal analysis: transient and Strouhal number
# --------------------------------------------------------------------------


def williamson_strouhal(Re: float | FloatArray) -> float | FloatArray:
    """Williamson's (1989) fit of the Strouhal number, parallel shedding.

    ``St = -3.3265 / Re + 0.1816 + 1.6e-4 Re`` for ``49 < Re < 178``
    (C. H. K. Williamson, J. Fluid Mech. 206, 579-627, 1989); e.g.
    ``St(60) = 0.1357``, ``St(100) = 0.1643``.
    """
    Re_arr = np.asarray(Re, dtype=float)
    st = -3.3265 / Re_arr + 0.1816 + 1.6e-4 * Re_arr
    return float(st) if st.ndim == 0 else st


def _upward_crossings(t: FloatArray, s: FloatArray) -> FloatArray:
    """Times where ``s`` crosses 0 upwards, linearly interpolated."""
    idx = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    s0, s1 = s[idx], s[idx + 1]
    return t[idx] + (t[idx + 1] - t[idx]) * (-s0) / (s1 - s0)


def _reference_level(s: FloatArray) -> float:
    """Mid-range of the last quarter of the record (the mean of a settled cycle)."""
    tail = s[-max(len(s) // 4, 2):]
    return 0.5 * (float(np.max(tail)) + float(np.min(tail)))


def shedding_cycles(t: FloatArray, signal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cycle start times ``(n + 1,)`` and peak-to-peak amplitudes ``(n,)`` of a signal.

    Cycles run between consecutive upward crossings of the signal's reference
    level (mid-range of the last quarter of the record).
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signal, dtype=float)
    if t.shape != s.shape or t.ndim != 1:
        raise ValueError("t and signal must be 1-D arrays of equal length")
    s = s - _reference_level(s)
    tc = _upward_crossings(t, s)
    amps = np.empty(max(len(tc) - 1, 0))
    for i in range(len(tc) - 1):
        m = (t >= tc[i]) & (t <= tc[i + 1])
        amps[i] = np.ptp(s[m]) if m.any() else 0.0
    return tc, amps


class NotSettledError(ValueError):
    """The cycle envelope of a signal has not settled within the record.

    ``estimated_time`` extrapolates when it will (``None`` if unknown).
    """

    def __init__(self, message: str, estimated_time: float | None = None) -> None:
        super().__init__(message)
        self.estimated_time = estimated_time


def _decay_ratio(g: FloatArray, max_ratio: float) -> float:
    """Per-cycle ratio of geometrically decaying log-amplitude changes ``g`` (0 if noisy)."""
    if np.any(g == 0) or not (np.all(g > 0) or np.all(g < 0)):
        return 0.0  # changes of both signs: fluctuating about the limit cycle
    a = np.abs(g)
    rho = (a[-1] / a[0]) ** (1.0 / (len(a) - 1))
    return float(np.clip(rho, 0.0, max_ratio))


def settled_time(
    t: FloatArray,
    signal: FloatArray,
    *,
    rel_tol: float = 0.01,
    n_cycles: int = 3,
    min_relative_amplitude: float = 0.9,
    max_ratio: float = 0.98,
) -> float:
    """End of the transient of an oscillating signal, by its cycle envelope.

    The signal (lift coefficient or wake transverse velocity) is cut into
    cycles between upward crossings of its reference level
    (:func:`shedding_cycles`); ``A_i`` is the peak-to-peak amplitude of cycle
    ``i`` and ``g_i = ln(A_{i+1} / A_i)`` its relative change to the next
    cycle.  The flow is settled from cycle ``k + 1`` on, for the first ``k``
    such that over the ``n_cycles`` changes ``g_{k-n_cycles+1} .. g_k``:

    1. every change is below ``rel_tol`` (the envelope changes by less than
       1% between consecutive cycles, by default);
    2. the amplitudes are at least ``min_relative_amplitude`` times that of
       the last complete cycle (rejects a slowly growing linear phase);
    3. the change still to come is below ``rel_tol``.  Near the limit cycle
       the log-amplitude obeys the linearised Landau equation, so successive
       changes decay geometrically, ``g_{i+1} = rho g_i`` with
       ``rho = exp(-2 sigma T)``; the remaining change is then
       ``|g_k| rho / (1 - rho)``, with ``rho`` fitted on the window (clipped
       to ``max_ratio``; 0 when the changes have both signs, i.e. the
       envelope only fluctuates).  Near the shedding threshold (``Re = 50``)
       ``rho`` is close to 1 and condition 1 alone would stop far too early.

    Returns the start time of cycle ``k + 1``.  Raises
    :class:`NotSettledError` (a ``ValueError``, with an extrapolated settling
    time when possible) if no such cycle exists.
    """
    tc, A = shedding_cycles(t, signal)
    if len(A) < n_cycles + 1:
        raise NotSettledError(
            f"only {len(A)} complete cycles in the record (t = {t[0]:g}..{t[-1]:g}); "
            f"need at least {n_cycles + 1} to test for a settled envelope"
        )
    if np.any(A <= 0):
        raise NotSettledError("the signal does not oscillate")
    g = np.diff(np.log(A))
    A_last = A[-1]
    remaining = np.full(len(g), np.inf)
    for k in range(n_cycles - 1, len(g)):
        w = g[k - n_cycles + 1: k + 1]
        rho = _decay_ratio(w, max_ratio)
        remaining[k] = abs(w[-1]) * rho / (1.0 - rho)
        amps = A[k - n_cycles + 1: k + 2]
        if (np.all(np.abs(w) < rel_tol) and np.all(amps >= min_relative_amplitude * A_last)
                and remaining[k] < rel_tol):
            return float(tc[k + 1])
    # extrapolate the geometric decay of the last window
    w = g[-n_cycles:]
    rho = _decay_ratio(w, max_ratio)
    period = float(np.mean(np.diff(tc[-n_cycles - 1:])))
    estimate = None
    if 0 < rho < 1 and remaining[-1] > 0:
        m = max(0.0, math.log(rel_tol / remaining[-1]) / math.log(rho))
        estimate = float(tc[-1] + (m + 1) * period)
    raise NotSettledError(
        f"the cycle envelope has not settled to {rel_tol:.1%}: last per-cycle changes "
        f"{np.array2string(np.abs(g[-4:]), precision=4)}, extrapolated remaining change "
        f"{remaining[-1]:.3g}; amplitudes {np.array2string(A[-4:], precision=4)}"
        + (f"; expected to settle near t = {estimate:.0f}" if estimate is not None else "")
        + ": run longer",
        estimate,
    )


def strouhal(t: FloatArray, signal: FloatArray, *, D: float = 1.0, U: float = 1.0) -> float:
    """Strouhal number ``St = f D / U`` of an oscillating signal (lift or wake ``v``).

    ``f`` is the inverse of the mean period between the first and last upward
    crossings of the signal's mean (linearly interpolated zero crossings), which
    is accurate to a small fraction of the sampling step for a periodic signal.
    Use a signal with one peak per shedding cycle (lift, or the transverse
    velocity on the wake centreline; the streamwise velocity oscillates at 2 f).
    """
    t = np.asarray(t, dtype=float)
    s = np.asarray(signal, dtype=float)
    s = s - s.mean()
    tc = _upward_crossings(t, s)
    if len(tc) < 2:
        raise ValueError("need at least two upward zero crossings to measure a frequency")
    f = (len(tc) - 1) / (tc[-1] - tc[0])
    return float(f * D / U)


# --------------------------------------------------------------------------
# Several Reynolds numbers, cached
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class CylinderRun:
    """A finished, post-processed case (metadata only; snapshots are read on demand).

    ``snapshot_times`` are the ``n_snapshots`` post-transient sampling times
    kept; ``settled_time`` is the measured end of the transient (lift envelope,
    :func:`settled_time`); ``strouhal`` is measured on the lift after
    ``settled_time``, ``strouhal_probe`` on the transverse velocity at the first
    probe point; ``end_time`` is the time simulated (``cfg.end_time`` or more
    if the run had to be continued); ``wall_time_s`` is the wall time of the
    OpenFOAM runs.
    """

    Re: float
    case: Path
    config_hash: str
    n_cells: int
    settled_time: float
    strouhal: float
    strouhal_probe: float
    williamson: float
    snapshot_times: FloatArray = field(repr=False)
    end_time: float
    wall_time_s: float
    cached: bool = False

    @property
    def strouhal_error(self) -> float:
        """Relative error of the measured Strouhal number against Williamson's fit."""
        return self.strouhal / self.williamson - 1.0

    def snapshots(self, dtype: type = np.float64) -> tuple[FloatArray, FloatArray]:
        """``(times, Z)`` of the kept snapshots (see :func:`read_snapshots`)."""
        return read_snapshots(self.case, self.snapshot_times, dtype=dtype)

    def cell_centres(self) -> FloatArray:
        """Cell centres ``(ncells, 2)``."""
        return cell_centres(self.case)

    def to_json(self) -> dict[str, object]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["case"] = str(self.case)
        d["snapshot_times"] = [float(x) for x in self.snapshot_times]
        d.pop("cached")
        return d


class RunTooShortError(ValueError):
    """The run ended before the transient settled or before enough snapshots followed it.

    ``needed_end_time`` is the end time that should suffice.
    """

    def __init__(self, message: str, needed_end_time: float) -> None:
        super().__init__(message)
        self.needed_end_time = needed_end_time


def postprocess_case(case: str | os.PathLike[str], cfg: CylinderConfig, Re: float,
                     wall_time_s: float = float("nan")) -> CylinderRun:
    """Measure the transient and the Strouhal number; choose the kept snapshots.

    The transient ends at :func:`settled_time` of the lift coefficient; the
    Strouhal number is measured on the lift after it (and, as a check, on the
    transverse velocity at the first probe); the kept snapshots are the first
    ``cfg.n_snapshots`` written at or after it.  Raises
    :class:`RunTooShortError` (a ``ValueError``, with the end time that should
    suffice) if the envelope has not settled or too few snapshots follow.
    """
    case = Path(case)
    t, cl = lift_coefficient(case)
    try:
        t_set = settled_time(t, cl, rel_tol=cfg.settle_rel_tol, n_cycles=cfg.settle_cycles)
    except NotSettledError as exc:
        settle = exc.estimated_time if exc.estimated_time is not None else 1.5 * float(t[-1])
        need = max(settle, float(t[-1]) + 10.0) + (cfg.n_snapshots + 4) * cfg.sample_interval
        raise RunTooShortError(f"{case}: {exc}", need) from None
    m = t >= t_set
    st = strouhal(t[m], cl[m])
    tp, up = probe_velocity(case)
    mp = tp >= t_set
    st_probe = strouhal(tp[mp], up[mp, 0, 1])
    avail = snapshot_times(case)
    kept = avail[avail >= t_set - 1e-9][: cfg.n_snapshots]
    if len(kept) < cfg.n_snapshots:
        need = max(t_set, cfg.write_start) + (cfg.n_snapshots + 1) * cfg.sample_interval
        raise RunTooShortError(
            f"{case}: only {len(kept)} snapshots after the transient (settled at t = {t_set:.2f}); "
            f"need {cfg.n_snapshots}: set end_time >= {need:.0f}",
            need,
        )
    return CylinderRun(
        Re=float(Re), case=case, config_hash=config_hash(cfg, Re), n_cells=mesh_cell_count(cfg),
        settled_time=t_set, strouhal=st, strouhal_probe=st_probe,
        williamson=float(williamson_strouhal(Re)), snapshot_times=kept,
        end_time=float(t[-1]), wall_time_s=wall_time_s,
    )


def _write_marker(run: CylinderRun) -> None:
    tmp = run.case / (MARKER_NAME + ".tmp")
    tmp.write_text(json.dumps(run.to_json(), indent=1))
    os.replace(tmp, run.case / MARKER_NAME)


def load_run(case: str | os.PathLike[str], cfg: CylinderConfig | None = None,
             Re: float | None = None) -> CylinderRun | None:
    """The cached :class:`CylinderRun` of ``case``, or ``None`` if absent or stale.

    With ``cfg`` and ``Re`` given, the marker's config hash must match.
    """
    marker = Path(case) / MARKER_NAME
    try:
        d = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if cfg is not None and Re is not None and d.get("config_hash") != config_hash(cfg, Re):
        return None
    d["case"] = Path(case)
    d["snapshot_times"] = np.asarray(d["snapshot_times"], dtype=float)
    return CylinderRun(**d, cached=True)


def _prune(case: Path, keep: FloatArray) -> None:
    """Delete time directories that hold no kept snapshot (keeps 0 and the last one)."""
    dirs = _time_dirs(case)
    last = dirs[-1][0] if dirs else None
    for t, p in dirs:
        if t == 0 or t == last:
            continue
        if keep.size and np.min(np.abs(keep - t)) < 1e-6:
            continue
        shutil.rmtree(p)


def case_name(cfg: CylinderConfig, Re: float) -> str:
    """Directory name of the cached case for ``(cfg, Re)``: ``Re<Re>-<hash>``."""
    return f"Re{float(Re):g}-{config_hash(cfg, Re)[:8]}"


def simulate_cylinder(
    cfg: CylinderConfig,
    Re_values: Sequence[float],
    workdir: str | os.PathLike[str],
    *,
    n_jobs: int | None = None,
    nice: int | None = 19,
    force: bool = False,
    prune: bool = True,
    progress: bool = True,
    max_end_time: float | None = None,
) -> list[CylinderRun]:
    """Run (or load from cache) one case per Reynolds number; return them in order.

    Cases live in ``workdir/Re<Re>-<hash>``.  A case whose marker file
    (``dualest-run.json``, written atomically after a successful run and
    post-processing) carries the current config hash is reused; any other
    directory there (an interrupted or stale run) is regenerated from scratch,
    so an interrupted generation resumes where it stopped.  Independent Re
    values run side by side, one serial OpenFOAM process each, at most
    ``n_jobs`` at once (default: ``min(len(Re_values), os.cpu_count())``).
    With ``prune`` the time directories outside the kept snapshot window are
    deleted after post-processing.  ``force`` reruns cached cases.  A run
    that ends before its transient settles or before ``cfg.n_snapshots``
    snapshots follow it is continued (:func:`extend_case`) up to
    ``max_end_time`` (default ``3 * cfg.end_time``).
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    Re_values = [float(r) for r in Re_values]
    if n_jobs is None:
        n_jobs = min(len(Re_values), os.cpu_count() or 1)
    n_jobs = max(1, n_jobs)

    def one(Re: float) -> CylinderRun:
        path = workdir / case_name(cfg, Re)
        if not force:
            cached = load_run(path, cfg, Re)
            if cached is not None:
                if progress:
                    print(f"[{path.name}] cached: St = {cached.strouhal:.4f}", file=sys.stderr)
                return cached
        make_case(cfg, Re, path)
        wall = run_case(path, cfg, nice=nice, progress=progress)
        limit = max_end_time if max_end_time is not None else 3.0 * cfg.end_time
        end = cfg.end_time
        while True:
            try:
                run = postprocess_case(path, cfg, Re, wall_time_s=wall)
                break
            except RunTooShortError as exc:
                if end >= limit - 1e-9:
                    raise
                end = min(math.ceil(exc.needed_end_time), limit)
                if progress:
                    print(f"[{path.name}] {exc}; continuing to t = {end:g}", file=sys.stderr)
                wall += extend_case(path, cfg, end, nice=nice, progress=progress)
        run = dataclasses.replace(run, wall_time_s=wall)
        if prune:
            _prune(path, run.snapshot_times)
        _write_marker(run)
        if progress:
            print(f"[{path.name}] done in {wall:.0f} s: settled at t = {run.settled_time:.1f}, "
                  f"St = {run.strouhal:.4f} (Williamson {run.williamson:.4f}, "
                  f"{100 * run.strouhal_error:+.2f}%)", file=sys.stderr)
        return run

    if n_jobs == 1 or len(Re_values) == 1:
        return [one(Re) for Re in Re_values]
    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        return list(pool.map(one, Re_values))


if __name__ == "__main__":  # pragma: no cover - manual use
    import argparse

    ap = argparse.ArgumentParser(description="Run cylinder cases with OpenFOAM.")
    ap.add_argument("--preset", choices=["ci", "production"], default="ci")
    ap.add_argument("--re", type=float, nargs="+", default=[100.0])
    ap.add_argument("--workdir", default="/tmp/dualest-cylinder")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--end-time", type=float, default=None)
    ns = ap.parse_args()
    c = CylinderConfig.production() if ns.preset == "production" else CylinderConfig.ci()
    if ns.end_time is not None:
        c = c.replace(end_time=ns.end_time)
    for r in simulate_cylinder(c, ns.re, ns.workdir, n_jobs=ns.jobs):
        print(json.dumps({k: v for k, v in r.to_json().items() if k != "snapshot_times"}))
