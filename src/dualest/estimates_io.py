"""Measurements in, estimates out: the files of ``dualest estimate``.

Measurements: a netCDF file with a variable ``y`` of dims ``(stream, time, sensor)`` or ``(time, sensor)``
(NaN = a sensor that did not report), or a CSV file with a ``time`` column and one column per sensor.
Estimates: one netCDF file (written atomically) with, per estimator, the parameter estimate and its
standard deviation, the reduced state, the sensors reported, the NIS, a flag for each step where the
parameter estimate presses against the training range, and optionally the full field at chosen times
on the training data's grid.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .data import atomic_path
from .errors import DataError
from .estimators.spec import LABELS
from .evaluate.metrics import at_range_end


def read_measurements(path, n_sensors: int) -> tuple[np.ndarray, np.ndarray | None]:
    """``(ys (stream, time, sensor), times or None)`` from a netCDF or CSV file; errors name what is wrong."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"no such measurement file: {path}")
    if path.suffix.lower() == ".csv":
        with open(path, newline="") as fh:
            rows = [r for r in csv.reader(fh) if any(c.strip() for c in r)]
        if len(rows) < 2:
            raise DataError(f"{path}: a CSV of measurements needs a header and at least one row")
        head = [h.strip() for h in rows[0]]
        if "time" not in head:
            raise DataError(f"{path}: the CSV needs a 'time' column, has {head}")
        ti = head.index("time")
        cols = [j for j in range(len(head)) if j != ti]
        if len(cols) != n_sensors:
            raise DataError(f"{path}: {len(cols)} sensor columns, the model has {n_sensors} sensors")
        try:
            vals = np.array([[float(r[j]) if r[j].strip() else np.nan for j in cols] for r in rows[1:]])
            t = np.array([float(r[ti]) for r in rows[1:]])
        except (ValueError, IndexError) as exc:
            raise DataError(f"{path}: a row is not numbers ({exc})") from None
        return vals[None], t
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
    except Exception as exc:
        raise DataError(f"cannot read measurement file {path}: {exc}") from None
    if "y" not in ds:
        raise DataError(f"{path}: no variable 'y' (has {sorted(map(str, ds.data_vars))})")
    y = ds["y"]
    if y.dims == ("time", "sensor"):
        y = y.expand_dims("stream")
    if set(y.dims) != {"stream", "time", "sensor"}:
        raise DataError(f"{path}: 'y' must have dims (stream, time, sensor) or (time, sensor), has {y.dims}")
    y = y.transpose("stream", "time", "sensor")
    if y.sizes["sensor"] != n_sensors:
        raise DataError(f"{path}: 'y' has {y.sizes['sensor']} sensors, the model has {n_sensors}")
    t = np.asarray(ds["time"].values, dtype=float) if "time" in ds.coords else None
    return np.asarray(y.values, dtype=float), t


def estimates_dataset(model, estimates: dict, times=None, field_steps=()):
    """An :class:`xarray.Dataset` of the estimates (``estimator`` ids as a dim)."""
    import xarray as xr

    ids = list(estimates)
    first = estimates[ids[0]]
    S, T, r = first.x.shape
    lo, hi = model.models.polytopic.p_range
    d = model.models.polytopic.n_params
    shape = (S, T) if d is None else (S, T, d)  # a vector parameter: a component dim
    p = np.stack([np.asarray(estimates[k].p, dtype=float) if model.spec(k).estimates_p else np.full(shape, np.nan)
                  for k in ids])
    pv = np.stack([np.asarray(estimates[k].p_var, dtype=float) if model.spec(k).estimates_p else np.full(shape, np.nan)
                   for k in ids])
    pdims = ("estimator", "stream", "time") + (() if d is None else ("component",))
    at_end = at_range_end(p, (lo, hi))
    t = np.arange(T, dtype=float) if times is None else np.asarray(times, dtype=float)
    ds = xr.Dataset(
        {
            "p": (pdims, p),
            "p_std": (pdims, np.sqrt(np.maximum(pv, 0.0))),
            "reduced_state": (("estimator", "stream", "time", "mode"), np.stack([estimates[k].x for k in ids])),
            "nis": (("estimator", "stream", "time"), np.stack([estimates[k].nis for k in ids])),
            "n_reported": (("estimator", "stream", "time"), np.stack([estimates[k].n_reported for k in ids])),
            "p_at_range_end": (pdims, at_end),
        },
        coords={"estimator": ids, "label": ("estimator", [LABELS.get(k, k) for k in ids]), "time": t,
                "mode": np.arange(r),
                **({} if d is None else {"component": list(model.layout.get("param_names", ()))
                                          or [f"p{j + 1}" for j in range(d)]})},
        attrs={**({"training_range": [lo, hi]} if d is None else
                  {"training_range_low": np.asarray(lo).tolist(), "training_range_high": np.asarray(hi).tolist()}),
               "sensors": list(model.sensors.indices),
               "p_at_range_end": "the parameter estimate is at an end of the training range (the truth may be outside)"},
    )
    steps = [int(k) if k >= 0 else T + int(k) for k in field_steps]
    if steps:
        if any(not 0 <= k < T for k in steps):
            raise DataError(f"field steps {list(field_steps)} outside the {T} measurement steps")
        grid = model.grid()
        full = np.stack([model.reconstruct(k, estimates[k].x[:, steps], estimates[k].p[:, steps]) for k in ids])
        da = grid.unflatten(full, dims=("estimator", "stream", "field_time"))
        ds["field"] = da.assign_coords(field_time=t[steps]).drop_vars([c for c in da.coords if c in ("estimator",)],
                                                                       errors="ignore")
    return ds


def write_dataset(ds, path) -> Path:
    """Write ``ds`` to netCDF atomically (temporary file in the same folder, then rename)."""
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    return Path(path)
