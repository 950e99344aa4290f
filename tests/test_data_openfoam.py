"""OpenFOAM case folders into a TrajectorySet (dualest.data.read_openfoam_cases), reading only.

Tiny cases of the cylinder recipe (158 cells, 20 solver steps, a second or two each) are
solved with OpenFOAM once per module; the reader is checked against the cylinder study's
own readers, the cell centres against OpenFOAM's writeCellCentres, every error message on
a case with the mistake in it, and every case folder against a hash of all its files taken
before reading.  Without OpenFOAM the module is skipped, except when the environment
variable ``CI`` is set, where it fails instead (as tests/test_cylinder.py).
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
from _shared import require_openfoam
import xarray as xr

from dualest.data import TrajectorySet, read_openfoam_cases, read_dataset, save_trajectories
from dualest.errors import DataError
from dualest.systems import cylinder as cyl
from dualest.systems.cylinder.foam import _foam_run
from dualest.systems.cylinder.reader import mesh_cell_centres

TINY = dict(n_front=4, n_side=4, n_rear=4, n_radial=4, n_upstream=3, n_wake=4, n_lateral=3,
            wall_cell_size=0.2, end_time=1.0)


def _solve(cfg, Re, path) -> Path:
    case = cyl.make_case(cfg, Re, path)
    cyl.run_case(case, cfg, progress=False)
    return case


def _tree_hash(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder`` (and the folders themselves), by relative path."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return out


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    require_openfoam()
    root = Path(tmp_path_factory.mktemp("foam"))
    cfg = cyl.CylinderConfig.ci().replace(**TINY)
    a = _solve(cfg, 80.0, root / "re80")
    b = _solve(cfg, 100.0, root / "re100")
    c = _solve(cfg, 100.0, root / "re100b")  # a second case at the same parameter
    other = _solve(cfg.replace(n_front=6), 100.0, root / "othermesh")
    # run_case writes 0/C while it sets up the initial field; the reader must not need or write it
    for case in (a, b, c, other):
        for f in (case / "0").glob("C*"):
            f.unlink()
    return cfg, a, b, c, other


def test_reads_the_cases_and_matches_the_study_reader(cases):
    cfg, a, b, c, _ = cases
    ts = read_openfoam_cases([a, b, c], [80.0, 100.0, 100.0], field="U", components=(0, 1))
    n = cfg.n_cells
    times, Z = cyl.read_snapshots(a)
    assert ts.snapshots.shape == (3, times.size, 2 * n)
    np.testing.assert_array_equal(ts.snapshots[0], Z)  # the cylinder study's layout and values
    np.testing.assert_array_equal(ts.params, [80.0, 100.0, 100.0])
    assert ts.dt == pytest.approx(cfg.sample_interval)
    np.testing.assert_allclose(ts.t0, times[0])
    assert ts.space_dims == ("component", "cell") and ts.space_shape == (2, n)
    # the same numbers by component name, and through the general reader (all three components)
    by_name = read_openfoam_cases([a], [80.0], components=("x", "y"))
    np.testing.assert_array_equal(by_name.snapshots[0], Z)
    full = read_openfoam_cases([a], [80.0])
    assert full.space_shape == (3, n)
    np.testing.assert_array_equal(full.snapshots[0, :, : 2 * n], Z)
    # unflatten: velocity on (time, component, cell) with the cell centres
    u = ts.unflatten(ts.snapshots[1])
    assert u.dims == ("time", "component", "cell")
    assert list(u["component"].values) == ["x", "y"]
    np.testing.assert_allclose(u["time"].values, times)
    xy = cyl.cell_centres(Path(shutil.copytree(a, a.parent / "copy_for_centres")))  # writes 0/C: a copy
    np.testing.assert_allclose(np.stack([u["x"].values, u["y"].values], axis=1), xy, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(u.sel(component="y").values, ts.snapshots[1][:, n:])


def test_time_window_every_and_a_scalar_field(cases):
    cfg, a, b, _, _ = cases
    times, _ = cyl.read_snapshots(a)
    ts = read_openfoam_cases([a, b], [80.0, 100.0], time_window=(times[1], times[-1]), every=2)
    np.testing.assert_allclose(ts.times[0], times[1::2])
    assert ts.dt == pytest.approx(2 * cfg.sample_interval)
    # p is written only at the end time (for restarts): a window holding just that time and the one before
    with pytest.raises(DataError, match=r"field 'p' is missing at 1 of the 2 time\(s\)"):
        read_openfoam_cases([a], [80.0], field="p", time_window=(times[-2], times[-1]))
    with pytest.raises(DataError, match="single snapshot"):
        read_openfoam_cases([a], [80.0], field="p", time_window=(times[-1], times[-1]))


def test_round_trip_through_a_file(cases, tmp_path):
    _, a, b, _, _ = cases
    ts = read_openfoam_cases([a, b], [80.0, 100.0], components=(0, 1))
    back = read_dataset(save_trajectories(ts, tmp_path / "foam.nc"))
    assert isinstance(back, TrajectorySet)
    xr.testing.assert_equal(back.unflatten(back.snapshots), ts.unflatten(ts.snapshots))
    np.testing.assert_array_equal(back.t0, ts.t0)


def test_cell_centres_equal_openfoams_ascii_and_binary(cases, tmp_path):
    _, a, _, _, _ = cases
    ref = cyl.cell_centres(shutil.copytree(a, tmp_path / "ref"))  # postProcess -func writeCellCentres
    mine = mesh_cell_centres(a)
    assert mine.shape == (ref.shape[0], 3)
    np.testing.assert_allclose(mine[:, :2], ref, rtol=0, atol=1e-12)
    # the same mesh written in ASCII (10 significant digits)
    asc = shutil.copytree(a, tmp_path / "ascii")
    cd = asc / "system" / "controlDict"
    cd.write_text(cd.read_text().replace("writeFormat binary;", "writeFormat ascii;"))
    shutil.rmtree(asc / "constant" / "polyMesh")
    _foam_run(asc, "blockMesh")
    assert b"format      ascii" in (asc / "constant" / "polyMesh" / "faces").read_bytes()
    np.testing.assert_allclose(mesh_cell_centres(asc), mine, rtol=0, atol=1e-8)


PYRAMIDS = """FoamFile { version 2.0; format ascii; class dictionary; object blockMeshDict; }
convertToMeters 1;
vertices ((0 0 0) (1 0 0) (1 1 0) (0 1 0) (0 0 1) (1 0 1) (1 1 1) (0 1 1) (0.3 0.5 2.0));
blocks (hex (0 1 2 3 4 5 6 7) (2 2 2) simpleGrading (1 1 2)
        hex (4 5 6 7 8 8 8 8) (2 2 2) simpleGrading (1 1 1));
edges ();
boundary (walls { type wall; faces ((0 3 2 1) (0 1 5 4) (1 2 6 5) (2 3 7 6) (3 0 4 7)); });
mergePatchPairs ();
"""


def test_cell_centres_of_pyramids_with_triangle_faces(cases, tmp_path):
    """A block collapsed to an apex: pyramid cells, triangle faces, a skewed mesh."""
    _, a, _, _, _ = cases
    case = tmp_path / "pyramids"
    (case / "constant").mkdir(parents=True)
    shutil.copytree(a / "system", case / "system")
    (case / "system" / "blockMeshDict").write_text(PYRAMIDS)
    (case / "0").mkdir()
    _foam_run(case, "blockMesh")
    from foamlib import FoamFieldFile, FoamFile

    from dualest.systems.cylinder.reader import _face_lists

    offsets, _ = _face_lists(FoamFile(case / "constant" / "polyMesh" / "faces")[None])
    assert sorted(set(np.diff(offsets).tolist())) == [3, 4]  # triangles and quadrilaterals
    _foam_run(case, "postProcess", ["-func", "writeCellCentres", "-time", "0"])
    ref = np.asarray(FoamFieldFile(case / "0" / "C").internal_field, dtype=float)
    assert ref.shape == (16, 3)
    np.testing.assert_allclose(mesh_cell_centres(case), ref, rtol=0, atol=1e-12)


def test_reading_leaves_every_case_file_unchanged(cases):
    _, a, b, c, _ = cases
    before = {case: _tree_hash(case) for case in (a, b, c)}
    read_openfoam_cases([a, b, c], [80.0, 100.0, 100.0], components=(0, 1))  # the study reader's path
    read_openfoam_cases([a, b], [80.0, 100.0])  # the general reader's path
    mesh_cell_centres(c)
    with pytest.raises(DataError):
        read_openfoam_cases([a], [80.0], field="p")
    for case in (a, b, c):
        assert _tree_hash(case) == before[case], f"{case} changed"
        assert not (case / "0" / "C").exists()


def test_errors_name_what_is_wrong(cases, tmp_path):
    cfg, a, b, _, other = cases
    with pytest.raises(DataError, match=r"no such case folder: .*nowhere"):
        read_openfoam_cases([a, tmp_path / "nowhere"], [80.0, 100.0])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"empty has no mesh: no constant/polyMesh"):
        read_openfoam_cases([tmp_path / "empty"], [80.0])
    with pytest.raises(DataError, match=r"one parameter value per case: 2 case\(s\), 1 parameter"):
        read_openfoam_cases([a, b], [80.0])
    with pytest.raises(DataError, match=r"no time directories in the window \[50, 60\] in case .*re80 "
                                        r"\(its time directories: 0, 0\.25"):
        read_openfoam_cases([a], [80.0], time_window=(50.0, 60.0))
    with pytest.raises(DataError, match=r"no field 'T' in case .*re80 at the \d+ time\(s\) after t = 0; "
                                        r"fields there: .*U"):
        read_openfoam_cases([a], [80.0], field="T")
    with pytest.raises(DataError, match=r"othermesh has \d+ cells, case .*re80 has 158"):
        read_openfoam_cases([a, other], [80.0, 100.0])
    uniform = _with_uniform_first(a, tmp_path)
    for comps in (None, (0, 1)):
        with pytest.raises(DataError, match=r"holds a uniform field"):
            read_openfoam_cases([uniform], [80.0], components=comps)
    with pytest.raises(DataError, match=r"no component 'w'"):
        read_openfoam_cases([a], [80.0], components=("x", "w"))
    short = shutil.copytree(b, tmp_path / "short")
    shutil.rmtree(short / f"{cyl.snapshot_times(short)[1]:g}")
    with pytest.raises(DataError, match=r"different numbers of snapshots \(.*re80: 4, .*short: 3\)"):
        read_openfoam_cases([a, short], [80.0, 100.0])
    with pytest.raises(DataError, match=r"not equally spaced.*largest deviation"):
        read_openfoam_cases([short], [100.0])
    moved = shutil.copytree(b, tmp_path / "moved")
    pts = moved / "constant" / "polyMesh" / "points"
    from foamlib import FoamFile

    with FoamFile(pts) as f:
        f[None] = np.asarray(f[None]) * 1.01
    with pytest.raises(DataError, match=r"other cell centres \(up to [\d.e-]+ apart\)"):
        read_openfoam_cases([a, moved], [80.0, 100.0])


def _with_uniform_first(case: Path, tmp_path: Path) -> Path:
    """A copy of ``case`` whose first snapshot holds a uniform velocity."""
    from foamlib import FoamFieldFile

    copy = shutil.copytree(case, tmp_path / "uniform")
    first = cyl.snapshot_times(copy)[0]
    FoamFieldFile(copy / f"{first:g}" / "U").internal_field = [1.0, 0.0, 0.0]
    return copy
