"""A study's results folder: ``results.json``, ``series.nc``, ``summary.md``, each written atomically."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np

from .._version import __version__
from ..data import atomic_write_text
from ..errors import OutputExistsError


def prepare_out_dir(out: Path, overwrite: bool) -> Path:
    """Refuse to overwrite an existing results folder unless asked to."""
    out = Path(out)
    if (out / "results.json").exists() and not overwrite:
        raise OutputExistsError(
            f"{out} already holds results (results.json); pass --overwrite to replace them or choose another --out"
        )
    (out / "figures").mkdir(parents=True, exist_ok=True)
    return out


def environment(engine: str) -> dict:
    import jax

    return {
        "engine": engine,
        "dualest": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }


def write_results(out: Path, results: dict, series, summary_md: str) -> None:
    """Write series.nc (an xarray Dataset), results.json and summary.md, each atomically."""
    out = Path(out)
    tmp = out / ".series.nc.tmp"
    series.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, out / "series.nc")
    atomic_write_text(out / "results.json", json.dumps(results, indent=2, default=_json_default))
    atomic_write_text(out / "summary.md", summary_md)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
