"""The files of an OpenFOAM case for one Reynolds number (no OpenFOAM process runs).

:func:`make_case` writes the mesh dictionary of :mod:`.mesh`, the solver
settings (``pimpleFoam`` or ``icoFoam``, ``backward`` time scheme, fixed
step ``cfg.dt``), ``nu = 1 / Re`` and uniform initial fields; the perturbed
initial velocity needs the mesh and is written by
:func:`~dualest.systems.cylinder.foam.run_case` after ``blockMesh``.

Boundary conditions: uniform velocity at the inlet, zero-gradient velocity and
``p = 0`` at the outlet, ``symmetryPlane`` at the lateral boundaries, no-slip on
the cylinder, or for a rotation rate ``alpha != 0`` OpenFOAM's
``rotatingWallVelocity`` about the cylinder's axis (origin ``(0 0 0)``, axis
``(0 0 1)``, ``omega = 2 U alpha / D``: surface speed ``alpha U``,
counter-clockwise for ``alpha > 0``).

Diagnostics recorded at every solver step by OpenFOAM function objects: the
force coefficients of the cylinder (``forceCoeffs``: lift ``Cl`` and drag
``Cd`` with reference ``U = 1``, ``D = 1``, span ``dz``) and the velocity at
the wake probe points (``probes``).

Velocity snapshots are written every ``sample_interval`` from ``write_start``
on; the full fields (``U``, ``p``, ``phi``) only at the end time, for restarts.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

from .config import CASE_FORMAT_VERSION, CylinderConfig, check_rotation_rate, config_hash, continued_hash
from .mesh import block_mesh_dict

__all__ = ["case_name", "cylinder_velocity_bc", "make_case", "set_viscosity"]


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


def cylinder_velocity_bc(alpha: float = 0.0) -> dict[str, object]:
    """The cylinder patch's entry in ``0/U``: no-slip, or a wall rotating at rate ``alpha``.

    ``alpha = Omega D / (2 U)`` (counter-clockwise positive); with ``U = D = 1``
    the angular velocity is ``omega = 2 alpha`` about ``+z`` through the origin.
    """
    alpha = check_rotation_rate(alpha)
    if alpha == 0.0:
        return {"type": "noSlip"}
    return {
        "type": "rotatingWallVelocity",
        "origin": [0.0, 0.0, 0.0],
        "axis": [0.0, 0.0, 1.0],
        "omega": 2.0 * alpha,  # 2 U alpha / D
        "value": [0.0, 0.0, 0.0],  # the patch value before the first update
    }


def _viscosity(Re: float):
    """``nu = U D / Re`` (``U = D = 1``) as the dimensioned entry of ``transportProperties``."""
    from foamlib import Dimensioned

    return Dimensioned(1.0 / Re, [0, 2, -1, 0, 0, 0, 0])


def set_viscosity(path: str | os.PathLike[str], Re: float) -> None:
    """Set ``nu = 1 / Re`` in the case's ``constant/transportProperties`` (a continued or scheduled run)."""
    from foamlib import FoamFile

    if not Re > 0:
        raise ValueError(f"Re must be positive, got {Re}")
    tp = FoamFile(Path(path) / "constant" / "transportProperties")
    with tp:
        tp["nu"] = _viscosity(Re)


def make_case(cfg: CylinderConfig, Re: float, path: str | os.PathLike[str],
              alpha: float = 0.0) -> Path:
    """Write a complete OpenFOAM case for ``cfg`` at Reynolds number ``Re`` into ``path``.

    Only files are written (no OpenFOAM process runs): ``system/`` (blockMeshDict,
    controlDict, fvSchemes, fvSolution), ``constant/transportProperties``
    (``nu = 1 / Re``) and ``turbulenceProperties`` (laminar), and ``0/U``,
    ``0/p`` with uniform internal fields.  The perturbed initial velocity needs
    the mesh and is written by :func:`run_case` after ``blockMesh``.  An existing
    ``path`` is replaced.  Returns ``path``.

    ``alpha`` is the cylinder's rotation rate (:func:`cylinder_velocity_bc`);
    ``alpha = 0`` writes exactly the files of a non-rotating case.  A
    non-finite ``alpha`` or ``|alpha| > MAX_ROTATION_RATE`` raises
    :class:`~dualest.errors.ConfigError`.
    """
    from foamlib import FoamFile

    if Re <= 0:
        raise ValueError(f"Re must be positive, got {Re}")
    cylinder_bc = cylinder_velocity_bc(alpha)
    alpha = check_rotation_rate(alpha)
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
    write("constant/transportProperties", {"transportModel": "Newtonian", "nu": _viscosity(Re)})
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
                "cylinder": cylinder_bc,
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
    meta: dict[str, object] = {"Re": float(Re), "config": dataclasses.asdict(cfg),
                               "hash": config_hash(cfg, Re, alpha), "format": CASE_FORMAT_VERSION}
    if alpha != 0.0:
        meta["alpha"] = alpha
    (path / "dualest-case.json").write_text(json.dumps(meta, indent=1))
    return path


def case_name(cfg: CylinderConfig, Re: float, alpha: float = 0.0, source: tuple[float, str] | None = None) -> str:
    """Directory name of the cached case for ``(cfg, Re, alpha)``.

    ``Re<Re>-<hash>`` without rotation (``alpha = 0``), ``Re<Re>-a<alpha>-<hash>`` with it; a run
    continued from the case ``source = (Re', hash')`` is ``Re<Re>[-a<alpha>]-from<Re'>-<hash>``, its hash
    the :func:`~dualest.systems.cylinder.config.continued_hash`.
    """
    alpha = check_rotation_rate(alpha)
    rot = "" if alpha == 0.0 else f"-a{alpha:g}"
    if source is None:
        return f"Re{float(Re):g}{rot}-{config_hash(cfg, Re, alpha)[:8]}"
    Re_src, h_src = source
    return f"Re{float(Re):g}{rot}-from{float(Re_src):g}-{continued_hash(cfg, Re, alpha, h_src)[:8]}"
