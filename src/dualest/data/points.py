"""Where the values of a flattened state are: grid points with coordinates, and components per point.

A state of ``n_space`` values is laid out as points (each with coordinates) times components (a
vector field's components, read together by a sensor at that point).  :func:`grid_points` derives
the layout from a :class:`~dualest.data.TrajectorySet`, and :func:`parse_sensors` turns the CLI's
``--sensors`` text into point sensors or a sensor design on that layout.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DataError
from .trajectories import TrajectorySet


@dataclass(frozen=True)
class GridPoints:
    """``coords (n_points, d)`` named ``names``; ``index (n_points, n_components)``: the state entries of each
    point (one per component)."""

    names: tuple[str, ...]
    coords: np.ndarray
    index: np.ndarray

    def nearest(self, point) -> int:
        """The point nearest ``point`` (one value per coordinate name); an error outside the grid's extent."""
        q = np.asarray(point, dtype=float)
        if q.shape != (len(self.names),):
            raise ConfigError(f"a sensor point needs {len(self.names)} coordinates ({', '.join(self.names)}), got {point}")
        lo, hi = self.coords.min(axis=0), self.coords.max(axis=0)
        span = np.where(hi > lo, hi - lo, 1.0)
        out = (q < lo - 1e-9 * span) | (q > hi + 1e-9 * span)
        if out.any():
            bad = ", ".join(f"{n} = {v:g} not in [{a:g}, {b:g}]" for n, v, a, b, o in zip(self.names, q, lo, hi, out) if o)
            raise ConfigError(f"sensor point {tuple(q)} is outside the grid: {bad}")
        return int(np.argmin(np.sum((self.coords - q) ** 2, axis=1)))


def grid_points(ts: TrajectorySet) -> GridPoints:
    """The layout of ``ts``'s state: from its named spatial dims (dims with coordinates are point dims, a dim
    without numeric coordinates, such as ``component``, holds the components), or, for a set without named
    dims, from a coordinate array of ``n_points`` rows with ``n_space = k n_points`` (``k`` components stored
    one after the other, e.g. ``[u of all cells, v of all cells]``)."""
    n = ts.n_space
    if ts.space_dims:
        dims, shape = ts.space_dims, ts.space_shape
        on = {d: [c for c, cd in ts.coord_dims.items() if cd == (d,) and np.issubdtype(np.asarray(ts.coords[c]).dtype, np.number)]
              for d in dims}
        point_dims = [d for d in dims if on[d] or any(d in cd and len(cd) > 1 for cd in ts.coord_dims.values())]
        point_dims = point_dims or list(dims)
        comp_dims = [d for d in dims if d not in point_dims]
        flat = np.arange(n).reshape(shape)
        order = [dims.index(d) for d in point_dims] + [dims.index(d) for d in comp_dims]
        arr = flat.transpose(order)
        n_pts = int(np.prod([shape[dims.index(d)] for d in point_dims]))
        index = arr.reshape(n_pts, -1)
        names, cols = [], []
        grids = np.meshgrid(*[np.arange(shape[dims.index(d)]) for d in point_dims], indexing="ij")
        for d, g in zip(point_dims, grids):
            g = g.reshape(-1)
            for c in on[d]:
                names.append(c)
                cols.append(np.asarray(ts.coords[c], dtype=float)[g])
            if not on[d]:
                for c, cd in ts.coord_dims.items():
                    if cd == (d,):
                        continue
            if not on[d] and not any(d in cd for cd in ts.coord_dims.values()):
                names.append(d)
                cols.append(g.astype(float))
        for c, cd in ts.coord_dims.items():  # coordinates over several point dims (curvilinear grids)
            if len(cd) > 1 and set(cd) <= set(point_dims):
                a = np.asarray(ts.coords[c], dtype=float).transpose([cd.index(d) for d in point_dims if d in cd])
                names.append(c)
                cols.append(a.reshape(-1))
        return GridPoints(tuple(names), np.stack(cols, axis=1), index)
    for c, a in ts.coords.items():
        a = np.asarray(a, dtype=float) if np.issubdtype(np.asarray(a).dtype, np.number) else None
        if a is None:
            continue
        a = a.reshape(len(a), -1)
        if len(a) and n % len(a) == 0:
            k = n // len(a)
            names = (c,) if a.shape[1] == 1 else tuple(f"{c}[{j}]" for j in range(a.shape[1]))
            if c == "cell_centres" and a.shape[1] in (2, 3):
                names = ("x", "y", "z")[: a.shape[1]]
            index = np.arange(n).reshape(k, len(a)).T
            return GridPoints(names, a, index)
    return GridPoints(("index",), np.arange(n, dtype=float)[:, None], np.arange(n)[:, None])


def parse_sensors(spec: str, ts: TrajectorySet):
    """The sensors of a ``--sensors`` text: a :class:`~dualest.sensors.PointSensors`, or for ``d-optimal:...`` a
    function of the fitted ROMs returning one (the design needs the POD basis).

    * ``0,64,128``: state indices;
    * ``x=0.0,1.57``: points on a 1D grid by coordinate (the nearest grid point, every component);
    * ``points.csv``: one point per row, a header naming the coordinates (e.g. ``x,y``);
    * ``d-optimal:N`` with optional ``,region=x0:x1/y0:y1`` (ranges of the leading coordinates, ``/``-separated) and
      ``,min-dist=D``: greedy Bayesian D-optimal design of N points on the training POD coefficients.
    """
    from ..sensors import PointSensors

    spec = spec.strip()
    if not spec:
        raise ConfigError("--sensors is empty")
    if spec.startswith("d-optimal"):
        return _design(spec, ts)
    if spec.endswith(".csv"):
        path = Path(spec)
        if not path.exists():
            raise ConfigError(f"sensor file {path} does not exist")
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        if len(rows) < 2:
            raise ConfigError(f"sensor file {path} needs a header and at least one point")
        grid = grid_points(ts)
        header = [h.strip() for h in rows[0]]
        if set(header) != set(grid.names):
            raise ConfigError(f"sensor file {path} names {header}; the data's coordinates are {list(grid.names)}")
        try:
            pts = [[float(r[header.index(n)]) for n in grid.names] for r in rows[1:] if any(c.strip() for c in r)]
        except (ValueError, IndexError) as exc:
            raise ConfigError(f"sensor file {path}: a row is not numbers ({exc})") from None
        return _at_points(grid, pts)
    if "=" in spec:
        name, _, vals = spec.partition("=")
        grid = grid_points(ts)
        if grid.names != (name.strip(),):
            raise ConfigError(f"sensor coordinates by name need a 1D grid with coordinate {name.strip()!r}; the "
                              f"data's coordinates are {list(grid.names)} (give a CSV file of points instead)")
        try:
            pts = [[float(v)] for v in vals.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"--sensors {spec!r}: coordinates must be numbers") from None
        return _at_points(grid, pts)
    try:
        idx = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--sensors {spec!r}: expected indices (0,64,128), coordinates (x=0.0,1.5), a CSV file of "
                          "points or d-optimal:N") from None
    return PointSensors(tuple(idx), ts.n_space)


def _at_points(grid: GridPoints, pts):
    from ..sensors import PointSensors

    cells = [grid.nearest(p) for p in pts]
    if len(set(cells)) != len(cells):
        raise ConfigError(f"two sensor points fall on the same grid point ({pts})")
    return PointSensors(tuple(int(i) for c in cells for i in grid.index[c]), int(grid.index.size))


def _design(spec: str, ts: TrajectorySet):
    from ..sensors import PointSensors, d_optimal_points

    head, *opts = spec.split(",")
    try:
        k = int(head.split(":", 1)[1])
    except (IndexError, ValueError):
        raise ConfigError(f"--sensors {spec!r}: write d-optimal:N (N points)") from None
    grid = grid_points(ts)
    keep = np.ones(len(grid.coords), dtype=bool)
    min_dist = 0.0
    for o in opts:
        key, _, val = o.partition("=")
        key = key.strip()
        if key == "region":
            boxes = val.split("/")
            if len(boxes) > len(grid.names):
                raise ConfigError(f"region has {len(boxes)} ranges; the data's coordinates are {', '.join(grid.names)}")
            for j, b in enumerate(boxes):
                try:
                    a, c = (float(v) for v in b.split(":"))
                except ValueError:
                    raise ConfigError(f"region range {b!r} must be lo:hi") from None
                keep &= (grid.coords[:, j] >= a) & (grid.coords[:, j] <= c)
        elif key == "min-dist":
            min_dist = float(val)
        else:
            raise ConfigError(f"unknown d-optimal option {key!r} (region=..., min-dist=...)")
    cand = np.flatnonzero(keep)
    if len(cand) < k:
        raise ConfigError(f"the sensor region holds {len(cand)} grid points; {k} needed")

    def design(models, noise_std):
        U = np.asarray(models.robust.U)
        coef = ts.snapshots.reshape(-1, ts.n_space) @ U
        chosen = d_optimal_points(U, [grid.index[c] for c in cand], k, noise_std, coef.T @ coef / len(coef),
                                  coords=grid.coords[cand], min_dist=min_dist)
        return PointSensors(tuple(int(i) for c in chosen for i in grid.index[cand[c]]), ts.n_space)

    return design
