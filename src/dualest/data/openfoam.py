"""OpenFOAM case folders into a :class:`TrajectorySet`, one case per trajectory, reading only.

:func:`read_openfoam_cases` reads one field (e.g. ``U``) of every case at the
written times inside a window, through foamlib (the cylinder study's
:func:`~dualest.systems.cylinder.reader.read_snapshots` for the velocity in
the plane, its layout).  The cell centres come from the mesh files
(:func:`~dualest.systems.cylinder.reader.mesh_cell_centres`): nothing is
written into the cases and no OpenFOAM process runs.

Layout: snapshot ``k`` of case ``i`` is ``[component 0 of every cell,
component 1 of every cell, ...]`` (cells in OpenFOAM order), i.e. the spatial
dimensions ``("component", "cell")`` flattened in C order (``("cell",)`` for a
scalar field); the coordinates are ``x``, ``y``, ``z`` (cell centres) on
``cell`` and the component names on ``component``, so
:meth:`TrajectorySet.unflatten` gives a field with named dims.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import DataError
from .trajectories import TrajectorySet, uniform_step

__all__ = ["read_openfoam_cases"]

_COMPONENTS = {
    1: (),
    3: ("x", "y", "z"),
    6: ("xx", "xy", "xz", "yy", "yz", "zz"),
    9: ("xx", "xy", "xz", "yx", "yy", "yz", "zx", "zy", "zz"),
}


def _time_dirs(case: Path) -> list[tuple[float, Path]]:
    """``(time, folder)`` of the folders named by a number, sorted by time."""
    from ..systems.cylinder.foam import _time_dirs as dirs

    return dirs(case)


def _time_precision(case: Path) -> int:
    """``timePrecision`` of the case's controlDict (OpenFOAM's default, 6, if absent)."""
    from foamlib import FoamFile

    cd = case / "system" / "controlDict"
    try:
        return int(FoamFile(cd).get("timePrecision", 6))  # type: ignore[arg-type]
    except Exception:
        return 6


def _rounding(times: np.ndarray, precision: int) -> float:
    """Largest error of a time difference from folder names with ``precision`` significant digits."""
    t = np.abs(times[times != 0])
    if t.size == 0:
        return 0.0
    return float(np.max(10.0 ** (np.floor(np.log10(t)) - precision + 1)))


def _listing(times: Sequence[float], n: int = 4) -> str:
    ts = [f"{t:g}" for t in times]
    if len(ts) > 2 * n:
        ts = ts[:n] + ["..."] + ts[-n:]
    return ", ".join(ts) if ts else "none"


def _select_times(case: Path, field: str, time_window, every: int) -> tuple[np.ndarray, list[Path]]:
    dirs = _time_dirs(case)
    if time_window is None:
        chosen = [(t, p) for t, p in dirs if t > 0]
        where = "after t = 0"
    else:
        lo, hi = time_window
        tol = 1e-9 * max(1.0, abs(lo), abs(hi))
        chosen = [(t, p) for t, p in dirs if lo - tol <= t <= hi + tol]
        where = f"in the window [{lo:g}, {hi:g}]"
    if not chosen:
        raise DataError(
            f"no time directories {where} in case {case} (its time directories: {_listing([t for t, _ in dirs])})"
        )
    lacking = [t for t, p in chosen if not (p / field).is_file()]
    if lacking:
        there = sorted({f.name for _, p in chosen for f in p.iterdir() if f.is_file()})
        if len(lacking) == len(chosen):
            raise DataError(
                f"no field {field!r} in case {case} at the {len(chosen)} time(s) {where}; "
                f"fields there: {', '.join(there) or 'none'}"
            )
        raise DataError(
            f"field {field!r} is missing at {len(lacking)} of the {len(chosen)} time(s) {where} in case {case} "
            f"(t = {_listing(lacking)}); narrow the time window"
        )
    chosen = chosen[::every]
    return np.array([t for t, _ in chosen]), [p for _, p in chosen]


def _components(n_comp: int, components, field: str, case: Path) -> tuple[list[int], tuple[str, ...]]:
    names = _COMPONENTS.get(n_comp, tuple(str(i) for i in range(n_comp)))
    if components is None:
        idx = list(range(n_comp))
    else:
        idx = []
        for c in components:
            if isinstance(c, str):
                if c not in names:
                    raise DataError(f"field {field!r} of case {case} has no component {c!r} (its components: {names})")
                idx.append(names.index(c))
            else:
                if not 0 <= int(c) < n_comp:
                    raise DataError(f"component {c} is outside the {n_comp} component(s) of field {field!r}")
                idx.append(int(c))
        if not idx or len(set(idx)) != len(idx):
            raise DataError(f"components must be distinct and at least one, got {components!r}")
    return idx, (tuple(names[i] for i in idx) if names else ())


def _read_field(path: Path, n_cells: int) -> np.ndarray:
    """The internal field at one time as ``(n_cells, n_components)``."""
    from foamlib import FoamFieldFile

    try:
        a = np.asarray(FoamFieldFile(path).internal_field, dtype=float)
    except Exception as exc:
        raise DataError(f"cannot read the field {path}: {exc}") from exc
    if a.ndim == 0 or (a.ndim == 1 and a.shape[0] != n_cells):
        raise DataError(f"{path} holds a uniform field (one value for every cell), not a snapshot; "
                        f"choose a time window without it")
    a = a.reshape(a.shape[0], -1)
    if a.shape[0] != n_cells:
        raise DataError(f"{path} has {a.shape[0]} values, the mesh has {n_cells} cells")
    return a


def read_openfoam_cases(
    cases: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    params: Sequence[float] | float,
    field: str = "U",
    components: Sequence[int | str] | None = None,
    time_window: tuple[float, float] | None = None,
    every: int = 1,
    *,
    dtype: type = np.float64,
) -> TrajectorySet:
    """A :class:`TrajectorySet` from OpenFOAM case folders, one case per parameter value.

    ``cases[i]`` is run at ``params[i]`` (several cases may share a value).
    ``field`` is read at every written time ``t`` with ``t0 <= t <= t1`` for
    ``time_window=(t0, t1)`` (``None``: every time after 0), then every
    ``every``-th of them; the times must be equally spaced (``dt``; each case
    keeps its own start ``t0``) and every case must give the same number of
    snapshots on the same mesh.  ``components`` picks components of a vector
    or tensor field by index or name (``(0, 1)`` or ``("x", "y")``: the
    velocity in the plane of a 2-D case; ``None``: all).  Reads only: nothing
    is written into the cases, and OpenFOAM need not be installed.

    Raises :class:`DataError` for a missing case folder or mesh, no time
    directory in the window, a missing field, cases with different meshes or
    snapshot counts, unequal time steps.
    """
    from ..systems.cylinder.reader import mesh_cell_centres, read_snapshots

    if isinstance(cases, (str, os.PathLike)):
        cases = [cases]
    paths = [Path(c) for c in cases]
    p = np.atleast_1d(np.asarray(params, dtype=float))
    if p.shape != (len(paths),):
        raise DataError(f"need one parameter value per case: {len(paths)} case(s), {p.size} parameter value(s)")
    if not paths:
        raise DataError("no cases given")
    if int(every) != every or every < 1:
        raise DataError(f"every must be a positive integer, got {every!r}")
    if time_window is not None:
        lo, hi = (float(v) for v in time_window)
        if not lo <= hi:
            raise DataError(f"time_window must be (t0, t1) with t0 <= t1, got {time_window!r}")
        time_window = (lo, hi)
    for case in paths:
        if not case.is_dir():
            raise DataError(f"no such case folder: {case}")
        if not (case / "constant" / "polyMesh").is_dir():
            hint = " (a decomposed case? reconstruct it first)" if any(case.glob("processor*")) else ""
            raise DataError(f"case {case} has no mesh: no constant/polyMesh{hint}")

    selected = [_select_times(case, field, time_window, int(every)) for case in paths]
    counts = [len(t) for t, _ in selected]
    if len(set(counts)) > 1:
        listed = ", ".join(f"{c}: {n}" for c, n in zip(paths, counts))
        raise DataError(f"the cases give different numbers of snapshots ({listed}); choose a time window "
                        f"that gives each case the same number")
    steps = []
    for case, (t, _) in zip(paths, selected):
        if t.size < 2:
            raise DataError(f"case {case} has a single snapshot in the window (t = {t[0]:g}); need at least 2")
        steps.append(uniform_step(t, f"the written times of case {case}",
                                  atol=_rounding(t, _time_precision(case))))
    dt = steps[0]
    for case, s in zip(paths[1:], steps[1:]):
        if not math.isclose(s, dt, rel_tol=1e-6):
            raise DataError(f"case {case} is written every {s:g}, case {paths[0]} every {dt:g}: "
                            f"the time steps differ")

    centres = []
    for case in paths:
        try:
            centres.append(mesh_cell_centres(case))
        except (FileNotFoundError, ValueError) as exc:
            raise DataError(f"cannot read the mesh of case {case}: {exc}") from exc
    xyz = centres[0]
    scale = float(np.max(np.abs(xyz))) if xyz.size else 1.0
    for case, c in zip(paths[1:], centres[1:]):
        if c.shape != xyz.shape:
            raise DataError(f"case {case} has {c.shape[0]} cells, case {paths[0]} has {xyz.shape[0]}: "
                            f"the cases must share one mesh")
        gap = float(np.max(np.abs(c - xyz))) if c.size else 0.0
        if gap > 1e-9 * max(scale, 1.0):
            raise DataError(f"case {case} has the cell count of case {paths[0]} but other cell centres "
                            f"(up to {gap:g} apart): the cases must share one mesh")
    n_cells = xyz.shape[0]

    first = _read_field(selected[0][1][0] / field, n_cells)
    idx, names = _components(first.shape[1], components, field, paths[0])
    n_t = counts[0]
    Z = np.empty((len(paths), n_t, len(idx) * n_cells), dtype=dtype)
    for i, (case, (t, dirs)) in enumerate(zip(paths, selected)):
        if field == "U" and idx == [0, 1]:  # the cylinder study's own reader and layout
            try:
                _, Z[i] = read_snapshots(case, t, dtype=dtype)
            except (KeyError, FileNotFoundError, ValueError) as exc:
                raise DataError(f"cannot read U of case {case}: {exc}") from exc
            continue
        for k, d in enumerate(dirs):
            a = _read_field(d / field, n_cells)
            if a.shape[1] != first.shape[1]:
                raise DataError(f"{d / field} has {a.shape[1]} component(s), {selected[0][1][0] / field} "
                                f"has {first.shape[1]}")
            Z[i, k] = a[:, idx].T.ravel()

    if names:
        space_dims, space_shape = ("component", "cell"), (len(idx), n_cells)
        coords = {"component": np.array(names), "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
        coord_dims = {"component": ("component",), "x": ("cell",), "y": ("cell",), "z": ("cell",)}
    else:
        space_dims, space_shape = ("cell",), (n_cells,)
        coords = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
        coord_dims = {"x": ("cell",), "y": ("cell",), "z": ("cell",)}
    provenance = {
        "source": "openfoam",
        "cases": [str(c) for c in paths],
        "field": field,
        "components": list(names) if names else None,
        "time_window": list(time_window) if time_window is not None else None,
        "every": int(every),
        "times": [t.tolist() for t, _ in selected],
    }
    return TrajectorySet(
        snapshots=Z,
        params=p,
        dt=dt,
        coords=coords,
        provenance=provenance,
        t0=[t[0] for t, _ in selected],
        space_dims=space_dims,
        space_shape=space_shape,
        coord_dims=coord_dims,
    )
