"""Trajectory containers and their on-disk format.

Shape convention: ``snapshots`` is ``(trajectory, time, space)``; one trajectory
is ``(time, space)``.  ``params[i]`` is the physical parameter of trajectory
``i`` (several trajectories may share one), ``dt`` the time between
consecutive snapshots and ``t0[i]`` the time of the first snapshot of
trajectory ``i`` (snapshot ``k`` is at ``t0[i] + k * dt``).  Anything
describing the space axis (a 1-D grid, cell centres of a mesh, ...) goes in
``coords``, a mapping of names to arrays, stored as-is.

Named space.  A field on a 2-D or 3-D grid is stored flattened (C order) in
the space axis.  A set built from named dimensions
(:meth:`TrajectorySet.from_xarray`, :func:`~dualest.data.read_dataset`,
:func:`~dualest.data.read_openfoam_cases`) keeps what is needed to undo the
flattening: the names ``space_dims`` and sizes ``space_shape`` of the spatial
dimensions, and, for each entry of ``coords`` that lies on them, its
dimensions in ``coord_dims``.  :meth:`TrajectorySet.unflatten` turns any
``(..., space)`` array (snapshots, a reconstruction, a POD mode) back into an
:class:`xarray.DataArray` with those dimensions and coordinates.

On disk a :class:`TrajectorySet` is one netCDF-4 file (through xarray and
h5netcdf) holding the snapshots, the parameters, the coordinates and, as
attributes, ``dt``, the provenance (the JSON of the config that produced it)
and a SHA-256 checksum of the snapshot bytes.  Files are written atomically
(temporary file in the same folder, then ``os.replace``) and the checksum is
verified when they are read, so a half-written or corrupted file is never
loaded silently: :func:`load_trajectories` raises :class:`CorruptDataError`.

The file layout (``format`` attribute ``dualest.TrajectorySet/2``) is one an
xarray user can read directly: the snapshot variable has the dimensions
``(trajectory, time, *space_dims)`` (``(trajectory, time, space)`` for a set
without named dimensions), the parameter is the coordinate ``param`` along
``trajectory``, the times are the coordinate ``time`` (with a ``t0``
coordinate along ``trajectory`` when the trajectories start at different
times; ``time`` then holds the offsets ``k * dt``) and every entry of
``coords`` is an xarray coordinate.  Files of the earlier layout
(``dualest.TrajectorySet/1``: grid arrays as data variables ``coord_<name>``)
are still read.

A parameter that changes during a trajectory.  ``param_series[i, k]`` (optional, ``(trajectory,
time)``) is the true parameter at snapshot ``k`` of trajectory ``i``; ``params[i]`` is then the
value at the trajectory's first snapshot, ``param_series[i, 0]`` (checked, and kept so by
:meth:`TrajectorySet.window`).  A set without it has a constant parameter per trajectory
(:attr:`TrajectorySet.true_params` gives the per-step truth either way).  The ROM fit takes
``params`` as the node of each training trajectory, so a training set must have constant
parameters (:meth:`TrajectorySet.require_constant`); a time-varying trajectory is a test or
reference trajectory.  On disk the series is the data variable ``param_series`` on
``(trajectory, time)`` with its own checksum; such a file has the format
``dualest.TrajectorySet/3`` (so that a reader that does not know the series refuses it instead
of dropping the truth), a set without a series is still written as ``/2``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import DataError

FORMAT = "dualest.TrajectorySet/2"
_FORMAT_V1 = "dualest.TrajectorySet/1"
FORMAT_SERIES = "dualest.TrajectorySet/3"  # /2 plus the data variable param_series
FORMATS = (FORMAT_SERIES, FORMAT, _FORMAT_V1)

# names the file layout uses itself; a coordinate of the set cannot take them
_RESERVED = ("trajectory", "time", "param", "t0", "snapshots", "space", "param_series", "parameter")


@dataclass(frozen=True)
class TrajectorySet:
    """A set of trajectories of one system, labelled by a parameter: a number, or a vector of d named
    components (``params (trajectory, d)``, ``param_names``).

    Attributes:
        snapshots: ``(trajectory, time, space)`` array.
        params: ``(trajectory,)`` physical parameter of each trajectory (finite;
            several trajectories may share a value), or ``(trajectory, d)`` for a
            parameter of d components (a vector per trajectory).
        param_names: the names of the parameter's components (``d`` distinct
            strings; default ``p1 .. pd``); for a scalar parameter empty or one name.
        dt: time between consecutive snapshots.
        coords: arrays describing the space axis (e.g. ``{"x": grid}``).
        provenance: JSON-serialisable description of what produced the data.
        t0: time of the first snapshot, one per trajectory (a scalar applies to all).
        space_dims: names of the spatial dimensions flattened (C order) into the
            space axis; empty for a set built from a bare array.
        space_shape: their sizes (product ``n_space``).
        coord_dims: for each entry of ``coords`` that lies on spatial
            dimensions, the names of those dimensions.
        param_series: ``None`` (the parameter is constant along each
            trajectory) or the true parameter at every snapshot,
            ``(trajectory, time)``, finite, with ``params == param_series[:, 0]``.

    Built from a bare array (no ``space_dims``), the set warns
    (:class:`UserWarning`) when the array looks like ``(trajectory, space,
    time)`` passed in the wrong order; see :func:`transposition_hint` for the
    rule.  A set built from named dimensions never warns: its axes were
    matched by name.
    """

    snapshots: np.ndarray
    params: np.ndarray
    dt: float
    coords: Mapping[str, np.ndarray] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)
    t0: Any = 0.0
    space_dims: tuple[str, ...] = ()
    space_shape: tuple[int, ...] = ()
    coord_dims: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    param_series: np.ndarray | None = None
    param_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        snaps = np.asarray(self.snapshots)
        if snaps.ndim != 3:
            raise DataError(
                f"snapshots must have shape (trajectory, time, space), got shape {snaps.shape}"
            )
        try:
            params = np.asarray(self.params, dtype=float)
        except (TypeError, ValueError) as exc:
            raise DataError(f"params must be numbers, got {self.params!r}") from exc
        if params.ndim not in (1, 2) or params.shape[0] != snaps.shape[0] or params.ndim == 2 and params.shape[1] < 1:
            raise DataError(
                f"params must have shape ({snaps.shape[0]},), one value per trajectory, or ({snaps.shape[0]}, d), "
                f"a vector of d components per trajectory, to match snapshots; got {params.shape}"
            )
        names = _check_names(self.param_names, params)
        bad = np.flatnonzero(~np.isfinite(params.reshape(len(params), -1)).all(axis=1))
        if bad.size:
            listed = ", ".join(f"trajectory {i} ({params[i]})" for i in bad[:5])
            raise DataError(
                f"params must be finite numbers: {listed}" + (f" and {bad.size - 5} more" if bad.size > 5 else "")
            )
        if not np.isfinite(snaps).all():
            first = np.argwhere(~np.isfinite(snaps))[0]
            raise DataError(f"snapshots contain non-finite values (first at index {tuple(int(i) for i in first)})")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise DataError(f"dt must be a positive finite number, got {self.dt}")
        try:
            t0 = np.broadcast_to(np.asarray(self.t0, dtype=float), (snaps.shape[0],)).copy()
        except (TypeError, ValueError) as exc:
            raise DataError(f"t0 must be a number or one per trajectory ({snaps.shape[0]}), got {self.t0!r}") from exc
        if not np.isfinite(t0).all():
            raise DataError(f"t0 must be finite, got {t0}")
        if params.ndim == 2 and self.param_series is not None:
            raise DataError("param_series (a parameter that changes along a trajectory) is for a scalar parameter; "
                            f"this set's parameter has {params.shape[1]} components")
        series = _check_series(self.param_series, params, snaps.shape[:2])
        space_dims, space_shape, coord_dims = _check_layout(
            snaps.shape[2], self.space_dims, self.space_shape, self.coords, self.coord_dims
        )
        object.__setattr__(self, "snapshots", snaps)
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "dt", float(self.dt))
        object.__setattr__(self, "t0", t0)
        object.__setattr__(self, "space_dims", space_dims)
        object.__setattr__(self, "space_shape", space_shape)
        object.__setattr__(self, "coord_dims", coord_dims)
        object.__setattr__(self, "param_series", series)
        object.__setattr__(self, "param_names", names)
        if not space_dims:
            hint = transposition_hint(snaps.shape[1], snaps.shape[2], self.coords)
            if hint:
                warnings.warn(hint, UserWarning, stacklevel=3)

    @property
    def n_traj(self) -> int:
        return self.snapshots.shape[0]

    @property
    def n_time(self) -> int:
        return self.snapshots.shape[1]

    @property
    def n_space(self) -> int:
        return self.snapshots.shape[2]

    @property
    def n_params(self) -> int | None:
        """The number of components of a vector parameter; ``None`` for a scalar one."""
        return self.params.shape[1] if self.params.ndim == 2 else None

    @property
    def times(self) -> np.ndarray:
        """``(trajectory, time)`` time of every snapshot, ``t0[i] + k * dt``."""
        return self.t0[:, None] + self.dt * np.arange(self.n_time)

    @property
    def true_params(self) -> np.ndarray:
        """``(trajectory, time)`` true parameter at every snapshot (``params`` repeated when constant);
        ``(trajectory, time, d)`` for a vector parameter."""
        if self.param_series is not None:
            return self.param_series
        return np.broadcast_to(self.params[:, None], (self.n_traj, self.n_time) + self.params.shape[1:])

    @property
    def varying(self) -> np.ndarray:
        """``(trajectory,)`` whether the parameter changes along each trajectory."""
        if self.param_series is None:
            return np.zeros(self.n_traj, dtype=bool)
        return np.any(self.param_series != self.param_series[:, :1], axis=1)

    def require_constant(self, what: str = "this use") -> None:
        """Raise :class:`DataError` if the parameter changes along any trajectory (e.g. a training set)."""
        bad = np.flatnonzero(self.varying)
        if bad.size:
            raise DataError(
                f"{what} needs a constant parameter along each trajectory; trajectories "
                f"{', '.join(map(str, bad[:5]))}{' ...' if bad.size > 5 else ''} have a time-varying one "
                f"(param_series): use them as test or reference trajectories"
            )

    def _derive(self, snapshots: np.ndarray, params: np.ndarray, t0: np.ndarray,
                param_series: np.ndarray | None = None) -> "TrajectorySet":
        """Same metadata, other arrays cut from this set's (valid already: not checked again)."""
        new = object.__new__(TrajectorySet)
        for f in fields(self):
            object.__setattr__(new, f.name, getattr(self, f.name))
        object.__setattr__(new, "snapshots", snapshots)
        object.__setattr__(new, "params", params)
        object.__setattr__(new, "t0", t0)
        object.__setattr__(new, "param_series", param_series)
        return new

    def select(self, index) -> "TrajectorySet":
        """Sub-set of trajectories (``index`` as for a NumPy array), same metadata."""
        idx = np.atleast_1d(np.arange(self.n_traj)[index])
        series = None if self.param_series is None else self.param_series[idx]
        return self._derive(self.snapshots[idx], self.params[idx], self.t0[idx], series)

    def window(self, start: int, length: int) -> "TrajectorySet":
        """The snapshots ``start .. start+length-1`` of every trajectory (with their ``param_series``;
        ``params`` becomes the series' value at ``start``)."""
        if start < 0 or length < 1 or start + length > self.n_time:
            raise DataError(
                f"window [{start}, {start + length}) is outside the {self.n_time} snapshots"
            )
        if self.param_series is None:
            params, series = self.params, None
        else:
            series = self.param_series[:, start : start + length]
            params = series[:, 0].copy()
        return self._derive(
            self.snapshots[:, start : start + length], params, self.t0 + start * self.dt, series
        )

    # ------------------------------------------------------------------ named dimensions

    @classmethod
    def from_xarray(
        cls,
        obj,
        var: str | None = None,
        param: str = "param",
        time: str = "time",
        trajectory: str = "trajectory",
        *,
        provenance: Mapping[str, Any] | None = None,
        param_series: str | None = "param_series",
    ) -> "TrajectorySet":
        """A set from an :class:`xarray.Dataset` or :class:`xarray.DataArray` with named dims.

        The data variable has the dimensions ``trajectory``, ``time`` and any
        number of spatial ones, in any order: it is transposed by name to
        ``(trajectory, time, *space)`` (spatial dims in the order they appear)
        and the spatial dims are flattened in C order; the names, sizes and the
        coordinates on them are kept (:meth:`unflatten`).  ``var=None`` picks
        the only data variable with both a ``trajectory`` and a ``time``
        dimension.  The parameter is the coordinate (or a data variable of a
        Dataset) ``param`` along ``trajectory``; a vector parameter is a tuple of
        names, one coordinate along ``trajectory`` per component
        (``param=("nu", "omega")``; :meth:`unflatten` writes it so), or one
        variable on ``(trajectory, <component dim>)``; the time coordinate ``time``
        must be equally spaced (numbers, or datetimes/timedeltas counted in
        seconds); ``dt`` and ``t0`` come from it.  Coordinates on other
        dimensions than the spatial ones are not kept (their names are listed
        in ``provenance["dropped_coordinates"]``); ``provenance`` adds entries
        to the recorded provenance.  A coordinate (or Dataset variable) named
        ``param_series`` on ``(trajectory, time)``, when there is one, is the
        true parameter at every snapshot (:attr:`param_series`; ``param`` may
        then be absent: it is taken as the series' first column); so is
        ``param`` itself when it lies on ``(trajectory, time)``.

        Raises :class:`DataError` naming what is missing and what is there.
        """
        import xarray as xr

        ds = None
        if isinstance(obj, xr.Dataset):
            ds = obj
            da, name = _pick_variable(ds, var, time, trajectory)
        elif isinstance(obj, xr.DataArray):
            name = obj.name if obj.name is not None else "<unnamed DataArray>"
            if var is not None and var != obj.name:
                raise DataError(f"var={var!r} was given but the DataArray is named {obj.name!r}")
            da = obj
        else:
            raise DataError(f"expected an xarray Dataset or DataArray, got {type(obj).__name__}")
        for dim, kw in ((trajectory, "trajectory"), (time, "time")):
            if dim not in da.dims:
                raise DataError(
                    f"variable {name!r} has no {dim!r} dimension (its dimensions: {_dims_text(da)}); "
                    f"name yours with {kw}=<dimension> (on the command line: --dims {kw}=<dimension>)"
                )
        space_dims = tuple(str(d) for d in da.dims if d not in (trajectory, time))
        if not space_dims:
            raise DataError(
                f"variable {name!r} has no spatial dimension besides {trajectory!r} and {time!r}; "
                f"for a single point add one, e.g. obj.expand_dims('space', axis=-1)"
            )
        if not np.issubdtype(da.dtype, np.number) or np.issubdtype(da.dtype, np.complexfloating):
            raise DataError(f"variable {name!r} must hold real numbers, its dtype is {da.dtype}")
        n_traj = da.sizes[trajectory]
        series = _series(ds, da, param_series, trajectory, time)
        if series is None and isinstance(param, str) and _dims_of(ds, da, param) == {trajectory, time}:
            series = _series(ds, da, param, trajectory, time)  # the parameter itself given at every snapshot
            params = series[:, 0].copy()
        elif series is not None and param not in da.coords and not (ds is not None and param in ds.variables):
            params = series[:, 0].copy()
        elif isinstance(param, (tuple, list)):  # a vector parameter, one coordinate per component
            names = tuple(str(n) for n in param)
            params = np.stack([_parameter(ds, da, n, trajectory, n_traj) for n in names], axis=1)
        else:
            params = _parameter(ds, da, param, trajectory, n_traj)
        if not isinstance(param, (tuple, list)):
            names = ()
            if isinstance(params, tuple):
                params, names = params
        dt, t0, time_note = _time_step(da, time)
        da = da.transpose(trajectory, time, *space_dims)
        values = np.asarray(da.values)
        bad = ~np.isfinite(values)
        if bad.any():
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            where = [f"{trajectory}={first[0]} ({param}={params[first[0]]:g})",
                     f"{time}={_coord_text(da, time, first[1])}"]
            where += [f"{d}={_coord_text(da, d, i)}" for d, i in zip(space_dims, first[2:])]
            raise DataError(
                f"variable {name!r} has {int(bad.sum())} non-finite value(s), the first at " + ", ".join(where)
            )
        coords, coord_dims, dropped = {}, {}, []
        for cname, c in da.coords.items():
            skip = tuple(param) if isinstance(param, (tuple, list)) else (param, *_component_dims(ds, da, param))
            if cname in skip or cname == time or (series is not None and cname == param_series):
                continue
            if c.dims and set(c.dims) <= set(space_dims):
                coords[str(cname)] = np.asarray(c.values)
                coord_dims[str(cname)] = tuple(str(d) for d in c.dims)
            else:
                dropped.append(str(cname))
        prov: dict[str, Any] = {"variable": str(name), "parameter": param}
        if time_note:
            prov["time_origin"] = time_note
        if dropped:
            prov["dropped_coordinates"] = sorted(dropped)
        if da.attrs:
            prov["attrs"] = _jsonable(dict(da.attrs))
        prov.update(provenance or {})
        shape = tuple(int(da.sizes[d]) for d in space_dims)
        return cls(
            snapshots=values.reshape(n_traj, da.sizes[time], -1),
            params=params,
            dt=dt,
            coords=coords,
            provenance=prov,
            t0=t0,
            space_dims=space_dims,
            space_shape=shape,
            coord_dims=coord_dims,
            param_series=series,
            param_names=names,
        )

    def unflatten(self, values, dims: Sequence[str] | None = None):
        """An :class:`xarray.DataArray` of a ``(..., space)`` array with the spatial dims restored.

        The last axis (``n_space`` long) becomes the set's spatial dimensions
        with their coordinates (``"space"`` for a set without named
        dimensions, with the 1-D entries of ``coords`` that are ``n_space``
        long).  The leading axes are named by ``dims``; by default the last one
        is ``"time"`` when it has ``n_time`` entries, the one before it
        ``"trajectory"`` when it has ``n_traj``, others ``dim_0, dim_1, ...``.
        A ``trajectory`` axis gets the ``param`` coordinate and a ``time`` axis
        with ``n_time`` entries the ``time`` coordinate (when every trajectory
        starts at the same ``t0``); both together the ``param_series``
        coordinate, when the set has one.
        """
        import xarray as xr

        v = np.asarray(values)
        if v.ndim < 1 or v.shape[-1] != self.n_space:
            raise DataError(f"unflatten needs an array whose last axis has {self.n_space} entries, got shape {v.shape}")
        lead = v.shape[:-1]
        if dims is None:
            names = [f"dim_{i}" for i in range(len(lead))]
            if lead and lead[-1] == self.n_time:
                names[-1] = "time"
                if len(lead) >= 2 and lead[-2] == self.n_traj:
                    names[-2] = "trajectory"
            dims = tuple(names)
        else:
            dims = tuple(dims)
            if len(dims) != len(lead):
                raise DataError(f"dims names {len(dims)} leading axes, the array has {len(lead)} ({v.shape})")
        sdims = self.space_dims or ("space",)
        sshape = self.space_shape or (self.n_space,)
        clash = set(dims) & set(sdims)
        if clash:
            raise DataError(f"leading dims {sorted(clash)} clash with the spatial dimensions {sdims}")
        coords: dict[str, Any] = {}
        if self.space_dims:
            for cname, cdims in self.coord_dims.items():
                coords[cname] = (cdims, np.asarray(self.coords[cname]))
        else:
            for cname, c in self.coords.items():
                c = np.asarray(c)
                if c.ndim == 1 and c.shape[0] == self.n_space:
                    coords[cname] = ("space", c)
        for d, n in zip(dims, lead):
            if d == "trajectory" and n == self.n_traj:
                if self.n_params is None:
                    coords["param"] = ("trajectory", self.params)
                else:  # one coordinate per component, named by it (read back with from_xarray(param=names))
                    clash = set(self.param_names) & (set(coords) | set(sdims) | set(dims))
                    if clash:
                        raise DataError(f"parameter names {sorted(clash)} clash with the array's own names")
                    coords.update({n: ("trajectory", self.params[:, j]) for j, n in enumerate(self.param_names)})
            if d == "time" and n == self.n_time and np.all(self.t0 == self.t0[0]):
                coords["time"] = ("time", self.times[0])
        if (self.param_series is not None and ("trajectory", self.n_traj) in zip(dims, lead)
                and ("time", self.n_time) in zip(dims, lead)):
            coords["param_series"] = (("trajectory", "time"), self.param_series)
        return xr.DataArray(v.reshape(*lead, *sshape), dims=(*dims, *sdims), coords=coords)


def _check_names(names, params) -> tuple[str, ...]:
    """The parameter's component names: ``d`` distinct non-empty strings (default ``p1 .. pd``) for a vector
    parameter, none or one for a scalar."""
    names = tuple(str(n) for n in (names or ()))
    if params.ndim == 1:
        if len(names) > 1:
            raise DataError(f"param_names names {len(names)} components, but params has one value per trajectory")
        return names
    d = params.shape[1]
    names = names or tuple(f"p{j + 1}" for j in range(d))
    if len(names) != d or len(set(names)) != d or not all(names):
        raise DataError(f"param_names must be {d} distinct non-empty names (params has {d} components), got {names}")
    return names


def _component_dims(ds, da, param) -> tuple:
    """The dimension (and coordinate) along a vector parameter's components, if ``param`` is one."""
    p = da.coords[param] if param in da.coords else (ds[param] if ds is not None and param in ds.variables else None)
    return tuple(str(d) for d in p.dims[1:]) if p is not None and p.ndim == 2 else ()


def _check_series(series, params, shape) -> np.ndarray | None:
    """Validated ``param_series`` (a float copy, read-only) or ``None``; :class:`DataError` if not."""
    if series is None:
        return None
    try:
        s = np.array(series, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DataError(f"param_series must be numbers, got {type(series).__name__}") from exc
    if s.shape != tuple(shape):
        raise DataError(
            f"param_series must have shape (trajectory, time) = {tuple(shape)} to match snapshots, got {s.shape}"
        )
    bad = ~np.isfinite(s)
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0])
        raise DataError(f"param_series must be finite: {int(bad.sum())} non-finite value(s), the first at "
                        f"trajectory {i}, snapshot {k} ({s[i, k]})")
    off = ~np.isclose(params, s[:, 0], rtol=1e-12, atol=1e-12)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise DataError(
            f"params must be the parameter at each trajectory's first snapshot when param_series is given: "
            f"trajectory {i} has params {params[i]!r} but param_series[{i}, 0] = {s[i, 0]!r}"
        )
    s.setflags(write=False)
    return s


def _check_layout(n_space, space_dims, space_shape, coords, coord_dims):
    """Validated ``(space_dims, space_shape, coord_dims)``; :class:`DataError` if inconsistent."""
    sdims = tuple(str(d) for d in space_dims)
    try:
        sshape = tuple(int(n) for n in space_shape)
    except (TypeError, ValueError) as exc:
        raise DataError(f"space_shape must be integers, got {space_shape!r}") from exc
    cdims = {str(k): tuple(str(d) for d in v) for k, v in dict(coord_dims).items()}
    if not sdims:
        if sshape or cdims:
            raise DataError("space_shape and coord_dims need space_dims (the names of the spatial dimensions)")
        return sdims, sshape, cdims
    if len(set(sdims)) != len(sdims):
        raise DataError(f"space_dims must be distinct, got {sdims}")
    if len(sshape) != len(sdims):
        raise DataError(f"space_shape {sshape} must have one size per space dim {sdims}")
    if math.prod(sshape) != n_space:
        raise DataError(f"space_shape {sshape} has {math.prod(sshape)} points, the snapshots have {n_space}")
    size = dict(zip(sdims, sshape))
    for name, dims in cdims.items():
        if name not in coords:
            raise DataError(f"coord_dims names {name!r}, which is not in coords ({sorted(coords)})")
        unknown = [d for d in dims if d not in size]
        if unknown:
            raise DataError(f"coordinate {name!r} lies on {unknown}, which are not space dims {sdims}")
        want = tuple(size[d] for d in dims)
        got = np.shape(coords[name])
        if got != want:
            raise DataError(f"coordinate {name!r} on {dims} must have shape {want}, got {got}")
    return sdims, sshape, cdims


#: Largest number of field components per mesh point that :func:`transposition_hint` allows
#: for (a symmetric tensor has 6, a full tensor 9).
MAX_COMPONENTS = 9


def transposition_hint(n_time: int, n_space: int, coords: Mapping[str, Any] = {}) -> str | None:
    """Why a bare ``(trajectory, time, space)`` array may be ``(trajectory, space, time)``; ``None`` if not.

    Shapes alone cannot tell a transposed array (the Burgers set has more
    snapshots than grid points, the cylinder set far fewer), so the rule only
    fires on evidence that the axes are swapped:

    1. fewer than 3 snapshots per trajectory but more space entries than that:
       no dynamics can be learnt from it, and the usual cause is a
       ``(trajectory, space, time)`` array of one or two sensors;
    2. a coordinate array in ``coords`` (which describes the space axis) whose
       length ``L`` does not divide the space axis but does divide the time
       axis, ``n_time = k L`` with ``k <= 9`` components per point: the grid
       fits the time axis and not the space axis.

    Neither fires on the study sets: Burgers ``(8, 2500, 256)`` with a grid of
    256 points, cylinder ``(11, 401, 36000)`` with ``(18000, 2)`` cell centres.
    """
    if n_time < 3 and n_space > n_time:
        return (
            f"only {n_time} snapshot(s) per trajectory for {n_space} space entries: if the array is "
            f"(trajectory, space, time), swap its last two axes (np.swapaxes(a, 1, 2)) or build the set "
            f"from named dimensions with TrajectorySet.from_xarray"
        )
    if n_time != n_space:
        for name, c in coords.items():
            shape = np.shape(c)
            if not shape or shape[0] < 2:
                continue
            L = shape[0]
            if n_space % L and n_time % L == 0 and n_time // L <= MAX_COMPONENTS:
                return (
                    f"coordinate {name!r} has {L} points, which fits the time axis ({n_time} snapshots) but not "
                    f"the space axis ({n_space} entries): if the array is (trajectory, space, time), swap its "
                    f"last two axes (np.swapaxes(a, 1, 2)) or build the set from named dimensions with "
                    f"TrajectorySet.from_xarray"
                )
    return None


# ---------------------------------------------------------------------- xarray helpers


def _dims_text(da) -> str:
    return "(" + ", ".join(f"{d}: {n}" for d, n in da.sizes.items()) + ")"


def _pick_variable(ds, var, time, trajectory):
    """The data variable ``var`` of ``ds`` (or the only one with both dims) and its name."""
    listing = ", ".join(f"{v} {_dims_text(ds[v])}" for v in ds.data_vars) or "none"
    if var is not None:
        if var in ds.data_vars:
            return ds[var], var
        if var in ds.coords:
            raise DataError(f"{var!r} is a coordinate, not a data variable; data variables: {listing}")
        raise DataError(f"no data variable {var!r}; data variables: {listing}")
    found = [v for v in ds.data_vars if trajectory in ds[v].dims and time in ds[v].dims]
    if len(found) == 1:
        return ds[found[0]], found[0]
    if not found:
        raise DataError(
            f"no data variable has both a {trajectory!r} and a {time!r} dimension; data variables: {listing} "
            f"(name yours with trajectory=<dimension>, time=<dimension>; on the command line: "
            f"--dims trajectory=<dimension>,time=<dimension>)"
        )
    raise DataError(
        f"several data variables have {trajectory!r} and {time!r} dimensions: {', '.join(map(str, found))}; "
        f"choose one with var="
    )


def _parameter(ds, da, param, trajectory, n_traj):
    """The ``(n_traj,)`` values of the parameter ``param`` (coordinate or Dataset variable); for one on
    ``(trajectory, <components>)``, ``((n_traj, d) values, component names)`` (the names from the components'
    coordinate, else ``<dim>0 ..``)."""
    if param in da.coords:
        p = da.coords[param]
    elif ds is not None and param in ds.variables:
        p = ds[param]
    else:
        pool = ds.variables if ds is not None else da.coords
        along = [str(k) for k, v in pool.items() if v.dims == (trajectory,)]
        raise DataError(
            f"no parameter {param!r}: variables and coordinates along {trajectory!r}: "
            f"{', '.join(along) if along else 'none'} (choose one with param=, or add one with "
            f"obj.assign_coords({param}=({trajectory!r}, values)))"
        )
    if p.dims == ():
        values = np.full(n_traj, p.values)
    elif p.dims == (trajectory,):
        values = np.asarray(p.values)
    elif p.ndim == 2 and trajectory in p.dims:
        other = next(str(d) for d in p.dims if d != trajectory)
        values = np.asarray(p.transpose(trajectory, other).values)
        if not np.issubdtype(values.dtype, np.number):
            raise DataError(f"parameter {param!r} must hold numbers, its dtype is {values.dtype}")
        src = ds if ds is not None and other in ds.coords else da
        names = ([str(v) for v in np.asarray(src.coords[other].values)] if other in src.coords
                 else [f"{other}{j}" for j in range(values.shape[1])])
        return values.astype(float), tuple(names)
    else:
        raise DataError(f"parameter {param!r} must lie along {trajectory!r} only, its dimensions are {p.dims}")
    if not np.issubdtype(values.dtype, np.number):
        raise DataError(f"parameter {param!r} must hold numbers, its dtype is {values.dtype}")
    return values.astype(float)


def _dims_of(ds, da, name) -> set | None:
    """The dimensions of the coordinate (or Dataset variable) ``name``, ``None`` if there is none."""
    if name in da.coords:
        return set(da.coords[name].dims)
    if ds is not None and name in ds.variables:
        return set(ds[name].dims)
    return None


def _series(ds, da, name, trajectory, time) -> np.ndarray | None:
    """The ``(n_traj, n_time)`` values of the variable ``name`` on ``(trajectory, time)``, or ``None``."""
    if name is None:
        return None
    if name in da.coords:
        v = da.coords[name]
    elif ds is not None and name in ds.variables:
        v = ds[name]
    else:
        return None
    if set(v.dims) != {trajectory, time}:
        raise DataError(f"{name!r} must lie along ({trajectory!r}, {time!r}), its dimensions are {v.dims}")
    values = np.asarray(v.transpose(trajectory, time).values)
    if not np.issubdtype(values.dtype, np.number):
        raise DataError(f"{name!r} must hold numbers, its dtype is {values.dtype}")
    return values.astype(float)


def _time_step(da, time) -> tuple[float, float, str | None]:
    """``(dt, t0, origin)`` from the time coordinate (``origin``: a datetime's start, else ``None``)."""
    if time not in da.coords:
        raise DataError(
            f"dimension {time!r} has no coordinate, so the time step is unknown; assign one, e.g. "
            f"obj.assign_coords({time}=t0 + dt * np.arange({da.sizes[time]}))"
        )
    tv = np.asarray(da.coords[time].values)
    origin = None
    if np.issubdtype(tv.dtype, np.datetime64):
        origin = str(tv[0])
        tv = (tv - tv[0]) / np.timedelta64(1, "s")
    elif np.issubdtype(tv.dtype, np.timedelta64):
        tv = tv / np.timedelta64(1, "s")
    elif not np.issubdtype(tv.dtype, np.number):
        raise DataError(f"coordinate {time!r} must hold numbers or datetimes, its dtype is {tv.dtype}")
    dt = uniform_step(tv, f"time coordinate {time!r}")
    return dt, float(tv[0]), origin


def uniform_step(times, what: str = "times", atol: float = 0.0) -> float:
    """The step of equally spaced ``times``; :class:`DataError` naming the largest deviation if not.

    A step may deviate from the mean step ``(t[-1] - t[0]) / (n - 1)`` by
    ``max(atol, 1e-6 dt + 4 eps |t|max)`` (``eps`` of the times' own float
    type): rounding, not a missing or extra snapshot.
    """
    raw = np.asarray(times)
    t = raw.astype(float)
    if t.ndim != 1 or t.size < 2:
        raise DataError(f"{what} has {t.size} value(s); need at least 2 equally spaced times to know the step")
    if not np.isfinite(t).all():
        raise DataError(f"{what} has non-finite values")
    d = np.diff(t)
    if np.any(d <= 0):
        k = int(np.flatnonzero(d <= 0)[0])
        raise DataError(f"{what} must increase: t[{k + 1}] = {t[k + 1]:g} comes after t[{k}] = {t[k]:g}")
    dt = (t[-1] - t[0]) / (t.size - 1)
    eps = np.finfo(raw.dtype).eps if np.issubdtype(raw.dtype, np.floating) else np.finfo(float).eps
    tol = max(atol, 1e-6 * dt + 4 * eps * float(np.max(np.abs(t))))
    dev = np.abs(d - dt)
    k = int(np.argmax(dev))
    if dev[k] > tol:
        raise DataError(
            f"{what} is not equally spaced: the largest deviation from the mean step {dt:g} is {dev[k]:g} "
            f"({dev[k] / dt:.2%} of it), between t[{k}] = {t[k]:g} and t[{k + 1}] = {t[k + 1]:g}; "
            f"resample, or keep an equally spaced part"
        )
    return float(dt)


def _coord_text(da, dim, i) -> str:
    if dim in da.coords and da.coords[dim].ndim == 1:
        return f"{da.coords[dim].values[i]!s} (index {i})"
    return str(i)


def _jsonable(obj):
    """``obj`` with NumPy scalars and arrays turned into Python numbers and lists."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# ---------------------------------------------------------------------- files
