"""Reading the results of a finished case: snapshots, cell centres, function-object tables.

Snapshot layout (used everywhere): ``Z[k] = [u_x(cell 0..n-1), u_y(cell 0..n-1)]``,
i.e. the ``x`` block of all cells followed by the ``y`` block, in OpenFOAM's
cell order; ``cell_centres(case)[i]`` is the centre of cell ``i``.  Snapshot
arrays are ``(time, space)`` as in the rest of :mod:`dualest`.

The lift coefficient (``forceCoeffs``) and the velocity at the probe points
(``probes``) are recorded at every solver step; the tables of a continued run
(:func:`~dualest.systems.cylinder.foam.extend_case`) are concatenated.
Tables and fields are read with foamlib (with ``pandas`` for its table reader).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .foam import _foam_run, _time_dirs, require_openfoam

__all__ = [
    "cell_centres",
    "lift_coefficient",
    "mesh_cell_centres",
    "probe_velocity",
    "read_snapshots",
    "snapshot_times",
]

FloatArray = NDArray[np.float64]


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
    """Cell centres ``(ncells, 2)`` (x, y) in the order used by :func:`read_snapshots`.

    Reads ``0/C``, running ``postProcess -func writeCellCentres`` in the case
    first if it is missing (which writes ``0/C`` and its components into the
    case); :func:`mesh_cell_centres` computes them without writing anything.
    """
    from foamlib import FoamFieldFile

    case = Path(case)
    c_file = case / "0" / "C"
    if not c_file.is_file():
        require_openfoam()
        _foam_run(case, "postProcess", ["-func", "writeCellCentres", "-time", "0"], nice=nice)
    return np.asarray(FoamFieldFile(c_file).internal_field, dtype=float)[:, :2].copy()


def mesh_cell_centres(case: str | os.PathLike[str]) -> FloatArray:
    """Cell centres ``(ncells, 3)`` computed from ``constant/polyMesh``; reads only, runs nothing.

    The same construction as OpenFOAM's ``primitiveMesh`` (what
    ``writeCellCentres`` writes): a face's centre and area vector come from
    the triangles joining each edge to the mean of its points (a triangle is
    used as is); a cell's centre is the volume-weighted mean of the centroids
    of the pyramids joining each face to the mean of the cell's face centres.
    Equal to OpenFOAM's to rounding.  The mesh files (ASCII or binary) are read
    with foamlib; nothing is written into the case and OpenFOAM need not be
    installed.  Cells are in OpenFOAM order, as in :func:`read_snapshots`.
    """
    from foamlib import FoamFile

    mesh = Path(case) / "constant" / "polyMesh"
    missing = [n for n in ("points", "faces", "owner", "neighbour") if not (mesh / n).is_file()]
    if missing:
        raise FileNotFoundError(f"no {', '.join(missing)} in {mesh}")
    points = np.asarray(FoamFile(mesh / "points")[None], dtype=float).reshape(-1, 3)
    owner = np.asarray(FoamFile(mesh / "owner")[None], dtype=np.int64).ravel()
    neighbour = np.asarray(FoamFile(mesh / "neighbour")[None], dtype=np.int64).ravel()
    offsets, labels = _face_lists(FoamFile(mesh / "faces")[None])
    n_faces = offsets.size - 1
    if owner.size != n_faces:
        raise ValueError(f"{mesh}: {owner.size} owners for {n_faces} faces")

    # faces: triangles (edge, mean of the face's points); a triangle face as it is
    sizes = np.diff(offsets)
    face_of = np.repeat(np.arange(n_faces), sizes)
    p = points[labels]
    mean = np.stack([np.bincount(face_of, p[:, k], n_faces) for k in range(3)], axis=1) / sizes[:, None]
    nxt = np.arange(labels.size) + 1
    wrap = nxt == offsets[face_of + 1]
    nxt[wrap] = offsets[face_of[wrap]]
    q = points[labels[nxt]]
    m = mean[face_of]
    c = p + q + m
    n = np.cross(q - p, m - p)
    a = np.linalg.norm(n, axis=1)
    sum_n = np.stack([np.bincount(face_of, n[:, k], n_faces) for k in range(3)], axis=1)
    sum_a = np.bincount(face_of, a, n_faces)
    sum_ac = np.stack([np.bincount(face_of, a * c[:, k], n_faces) for k in range(3)], axis=1)
    tiny = sum_a < np.finfo(float).tiny ** 0.5
    f_ctr = np.where(tiny[:, None], mean, sum_ac / np.where(tiny, 1.0, sum_a)[:, None] / 3.0)
    f_area = 0.5 * sum_n
    tri = sizes == 3
    if tri.any():
        t0, t1, t2 = (points[labels[offsets[:-1][tri] + j]] for j in range(3))
        f_ctr[tri] = (t0 + t1 + t2) / 3.0
        f_area[tri] = 0.5 * np.cross(t1 - t0, t2 - t0)

    # cells: pyramids from each face to the mean of the cell's face centres
    n_cells = int(max(owner.max(initial=-1), neighbour.max(initial=-1))) + 1
    n_int = neighbour.size
    cells = np.concatenate([owner, neighbour])
    ctrs = np.concatenate([f_ctr, f_ctr[:n_int]])
    count = np.bincount(cells, minlength=n_cells)
    est = np.stack([np.bincount(cells, ctrs[:, k], n_cells) for k in range(3)], axis=1) / count[:, None]
    sign = np.concatenate([np.ones(n_faces), -np.ones(n_int)])
    areas = np.concatenate([f_area, f_area[:n_int]]) * sign[:, None]
    vol3 = np.einsum("ij,ij->i", areas, ctrs - est[cells])
    pc = 0.75 * ctrs + 0.25 * est[cells]
    vols = np.bincount(cells, vol3, n_cells)
    centres = np.stack([np.bincount(cells, vol3 * pc[:, k], n_cells) for k in range(3)], axis=1)
    ok = np.abs(vols) > np.finfo(float).tiny
    centres[ok] /= vols[ok, None]
    centres[~ok] = est[~ok]
    return centres


def _face_lists(faces: object) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``(offsets, labels)`` of a ``faces`` file as foamlib reads it (compact binary or ASCII list)."""
    if isinstance(faces, tuple) and len(faces) == 2:  # faceCompactList: offsets, then labels
        return np.asarray(faces[0], dtype=np.int64), np.asarray(faces[1], dtype=np.int64)
    arr = faces if isinstance(faces, np.ndarray) and faces.ndim == 2 else None
    if arr is not None:  # every face with the same number of points
        sizes = np.full(arr.shape[0], arr.shape[1])
        labels = arr.astype(np.int64).ravel()
    else:
        lists = [np.asarray(f, dtype=np.int64).ravel() for f in faces]  # type: ignore[union-attr]
        sizes = np.array([f.size for f in lists])
        labels = np.concatenate(lists) if lists else np.zeros(0, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), labels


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
