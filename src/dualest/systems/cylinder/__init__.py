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
:func:`simulate_cylinder` (on threads here or as tasks of a dask.distributed
client; each case from rest or, with ``seeds``, continued from the settled
field of a neighbouring Re; each solver serial or on ``ranks`` MPI processes); for a tensor grid of ``(Re, alpha)`` returned as
arrays, :func:`simulate_cylinder_grid`; for a Reynolds number that jumps
during the run (continued from the settled case of the first one),
:func:`simulate_cylinder_schedule`.

Rotation: a second parameter of a run is the cylinder's dimensionless
rotation rate ``alpha = Omega D / (2 U)`` (the surface speed over the free
stream, counter-clockwise positive; ``make_case(cfg, Re, path, alpha=...)``,
``simulate_cylinder(..., alpha=...)``), imposed on the cylinder wall by
OpenFOAM's ``rotatingWallVelocity``.  With ``alpha > 0`` the mean lift is
negative (towards ``-y``, the Magnus effect).  ``alpha = 0`` (the default)
is the non-rotating case: a no-slip wall and the case ``Re<Re>-<hash>``;
other values enter the cache key and the name (``Re<Re>-a<alpha>-<hash>``).
``|alpha|`` is limited to ``MAX_ROTATION_RATE = 2``
(:class:`~dualest.errors.ConfigError` beyond it or for a non-finite value):
periodic shedding stops near ``alpha = 1.8`` at ``Re = 100`` (Kang, Choi &
Lee 1999) and earlier at lower ``Re``, so near the limit there may be no
shedding cycle to settle on.  Measured on the CI mesh, with the range
recommended for a two-parameter study: ``docs/cylinder_rotation.md``.

Snapshot layout: see :mod:`.reader`; ``Z`` is ``(time, space)`` with the
``u_x`` block of all cells followed by the ``u_y`` block.  Validation of the
Strouhal number against Williamson's fit (:func:`williamson_strouhal`) on the
production mesh: ``studies/cylinder/summary.md``.

The package, one module per job (each depends only on those above it;
:mod:`.signals` on none of them):

* :mod:`.config`: :class:`CylinderConfig`, its presets and the cache hash;
* :mod:`.mesh`: the blockMesh O-grid and the initial velocity;
* :mod:`.case`: the OpenFOAM case files (:func:`make_case`);
* :mod:`.foam`: finding and running OpenFOAM (:func:`run_case`,
  :func:`extend_case`);
* :mod:`.reader`: reading snapshots, cell centres, lift and probe signals;
* :mod:`.signals`: end of the transient and Strouhal number of a signal;
* :mod:`.runs`: post-processed, cached runs (:func:`simulate_cylinder`);
* :mod:`.grid`: a cached ``(Re, alpha)`` grid as arrays (:func:`simulate_cylinder_grid`);
* :mod:`.scheduled`: cached runs whose ``Re`` follows a piecewise-constant
  :class:`~dualest.schedule.Schedule` (:func:`simulate_cylinder_schedule`).

Requirements: OpenFOAM (Debian/Ubuntu: ``apt-get install -y openfoam``, v1912;
see ``scripts/install_openfoam.sh``) and the Python package ``foamlib`` (with
``pandas`` for its table reader).  Every OpenFOAM process is started under
``nice -n 19`` by default.
"""

from ...errors import NotSettledError, OpenFOAMError, OpenFOAMNotFoundError, RunTooShortError
from .case import case_name, cylinder_velocity_bc, make_case, set_viscosity
from .config import (
    CASE_FORMAT_VERSION,
    MAX_ROTATION_RATE,
    CylinderConfig,
    check_rotation_rate,
    config_hash,
    continued_hash,
    mesh_cell_count,
)
from .foam import check_ranks, copy_restart, extend_case, install_hint, openfoam_available, require_openfoam, run_case
from .mesh import block_mesh_dict, geometric_expansion, initial_velocity
from .reader import cell_centres, lift_coefficient, probe_velocity, read_snapshots, snapshot_times
from .grid import CylinderGrid, simulate_cylinder_grid
from .runs import CaseTask, CylinderRun, continuation_plan, load_run, postprocess_case, run_key, run_point, simulate_cylinder
from .scheduled import ScheduledRun, load_scheduled_run, schedule_segments, simulate_cylinder_schedule
from .signals import settled_time, shedding_cycles, strouhal, williamson_strouhal

__all__ = [
    "CASE_FORMAT_VERSION",
    "MAX_ROTATION_RATE",
    "CaseTask",
    "CylinderConfig",
    "CylinderGrid",
    "CylinderRun",
    "OpenFOAMError",
    "NotSettledError",
    "OpenFOAMNotFoundError",
    "RunTooShortError",
    "ScheduledRun",
    "block_mesh_dict",
    "case_name",
    "cell_centres",
    "check_ranks",
    "check_rotation_rate",
    "config_hash",
    "continuation_plan",
    "continued_hash",
    "copy_restart",
    "cylinder_velocity_bc",
    "extend_case",
    "geometric_expansion",
    "initial_velocity",
    "install_hint",
    "lift_coefficient",
    "load_run",
    "load_scheduled_run",
    "make_case",
    "mesh_cell_count",
    "openfoam_available",
    "postprocess_case",
    "probe_velocity",
    "read_snapshots",
    "require_openfoam",
    "run_case",
    "run_key",
    "run_point",
    "schedule_segments",
    "set_viscosity",
    "settled_time",
    "shedding_cycles",
    "simulate_cylinder",
    "simulate_cylinder_grid",
    "simulate_cylinder_schedule",
    "snapshot_times",
    "strouhal",
    "williamson_strouhal",
]
