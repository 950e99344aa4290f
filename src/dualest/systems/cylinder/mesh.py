"""The O-grid of the cylinder case and the initial velocity on it.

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

Initial condition (documented asymmetric perturbation, see
:func:`initial_velocity`): potential flow past the cylinder plus one Gaussian
(Lamb-Oseen) vortex of circulation ``perturbation_circulation`` and core radius
``perturbation_radius`` placed off the wake centreline at
``perturbation_centre``.  Both parts are divergence free.  The vortex breaks the
up-down symmetry, so the shedding instability starts from a finite amplitude
instead of round-off, and the flow reaches the same limit cycle much sooner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from .config import CylinderConfig

__all__ = ["block_mesh_dict", "geometric_expansion", "initial_velocity"]

FloatArray = NDArray[np.float64]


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
