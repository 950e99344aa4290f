"""Command-line interface: a thin dispatcher over the experiment registry.

    dualest list
    dualest reproduce burgers [--out DIR] [--quick] [--preset paper|recommended|changing] [--engine numba|jax]
                              [--overwrite] [--no-cache] [--cache-dir DIR]
    dualest ablate burgers [--quick] [--out FILE] [--variants NAME,NAME] [--engine numba|jax]
                           [--overwrite] [--cache-dir DIR]

Simulated data is cached under the cache folder (``--cache-dir``, else
``$DUALEST_CACHE_DIR``, else ``$XDG_CACHE_HOME/dualest`` or ``~/.cache/dualest``),
keyed by a hash of the config that produced it, so a rerun does not simulate
again.  The CLI also points JAX's persistent compilation cache at
``<cache>/jax`` so compiled filters are reused across runs.  Errors from bad
input are printed as one line (exit code 2), never as a traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import os
import sys
import warnings
from pathlib import Path

import numpy as np

from ._version import __version__
from .errors import ConfigError, DualestError, DualestWarning, OutputExistsError
from .estimators.engine import ENGINES
from .tuning import PRESETS, preset


def default_cache_dir() -> Path:
    if os.environ.get("DUALEST_CACHE_DIR"):
        return Path(os.environ["DUALEST_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dualest"


def _enable_compilation_cache(cache: Path) -> None:
    """JAX's persistent compilation cache in ``<cache>/jax``, so that a second run skips XLA's compiles; a folder
    the user gave JAX itself (``JAX_COMPILATION_CACHE_DIR``) is kept."""
    import jax

    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", str(cache / "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _studies():
    from .experiments import REGISTRY

    return REGISTRY


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (no usage dump), exit code 2."""

    def error(self, message):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog.split()[0]} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="dualest",
        description="Dual parametric and state estimation for PDEs (Mowlavi & Benosman).",
    )
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the studies that can be reproduced")
    rp = sub.add_parser("reproduce", help="regenerate a paper study: data, ROMs, estimators, figures, tables")
    rp.add_argument("study", help="study name (see `dualest list`)")
    rp.add_argument("--out", type=Path, default=None, help="output folder (default: results/<study>)")
    rp.add_argument("--quick", action="store_true", help="tiny size, for smoke tests")
    rp.add_argument("--overwrite", action="store_true", help="replace results already in --out")
    rp.add_argument("--no-cache", action="store_true", help="do not read or write the data cache")
    rp.add_argument("--cache-dir", type=Path, default=None, help="data cache folder")
    rp.add_argument("--no-figures", action="store_true", help="skip the figures")
    rp.add_argument("--preset", choices=sorted(PRESETS), default=None,
                    help="the method's recipe: 'paper' (the paper's exactly), 'recommended' (the package's best) or "
                         "'changing' (recommended, with filters of p that follow a change of p); default: the study's "
                         "own (burgers: paper, cylinder: recommended, the drift studies: changing)")
    rp.add_argument("--engine", choices=ENGINES, default="numba",
                    help="estimator engine for the whole study (default: numba, the compiled kernels; jax: the reference)")
    rp.add_argument("--jobs", type=int, default=None, help="parallel full-order simulations (default: one per core)")
    rp.add_argument("--workers", type=int, default=None,
                    help="Burgers and cylinder studies: simulate on a local dask cluster of N worker processes "
                         "(one full-order case a task)")
    rp.add_argument("--scheduler", default=None,
                    help="Burgers and cylinder studies: simulate on the dask scheduler at ADDRESS")
    ab = sub.add_parser("ablate", help="run a study's own config and its named variants on the same data, one table")
    ab.add_argument("study", help="study name (see `dualest list`)")
    ab.add_argument("--quick", action="store_true", help="the study's quick size")
    ab.add_argument("--out", type=Path, default=None, help="markdown file (default: results/<config name>-ablation.md)")
    ab.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    ab.add_argument("--cache-dir", type=Path, default=None, help="data cache folder")
    ab.add_argument("--engine", choices=ENGINES, default="numba", help="estimator engine (default: numba)")
    ab.add_argument("--variants", default=None, help="comma-separated variant names (default: all of the study's)")
    _add_model_verbs(sub)
    ap.add_argument("--version", action="version", version=f"dualest {__version__}")
    return ap


def _add_model_verbs(sub) -> None:
    fp = sub.add_parser("fit", help="fit a model to your trajectories and save it to one file")
    fp.add_argument("data", type=Path, help="netCDF file or zarr store (a variable with dims (trajectory, time, *space), "
                                            "a parameter coordinate along trajectory), or a CSV file listing OpenFOAM "
                                            "case folders, one per row, with a header: case,<parameter name>")
    fp.add_argument("--field", default="U", help="OpenFOAM cases: the field to read (default U)")
    fp.add_argument("--components", default=None, help="OpenFOAM cases: components to read, e.g. x,y (default: all)")
    fp.add_argument("--time-window", default=None, help="OpenFOAM cases: t0:t1, the times to read (default: all > 0)")
    fp.add_argument("--snapshots", type=int, default=None,
                    help="OpenFOAM cases: read each case's first N snapshots after t = 0 (cases settled at different times)")
    fp.add_argument("-o", "--output", type=Path, required=True, help="model file to write (HDF5)")
    fp.add_argument("--var", default=None, help="the data variable (default: the only one with trajectory and time dims)")
    fp.add_argument("--param", default="param", help="the parameter coordinate along trajectory (default: param); "
                    "several, comma-separated (e.g. nu,omega), for a parameter of several components")
    fp.add_argument("--dims", default=None, help=_DIMS_HELP)
    fp.add_argument("--rank", type=int, default=10, help="POD rank (default 10)")
    fp.add_argument("--preset", choices=sorted(PRESETS), default="recommended",
                    help="'recommended' (the package's best, default), 'paper' (the paper's recipe exactly) or "
                         "'changing' (recommended, with filters of p that follow a change of p while the system runs)")
    fp.add_argument("--sensors", required=True,
                    help="grid indices (0,64,128), 1D coordinates (x=0.0,1.57), a CSV file of points with a header "
                         "naming the coordinates, or d-optimal:N[,region=x0:x1/y0:y1][,min-dist=D]")
    fp.add_argument("--noise-std", type=float, required=True, help="standard deviation of the sensor noise")
    fp.add_argument("--seed", type=int, default=0, help="seed of the simulated readings the selections use")
    fp.add_argument("--overwrite", action="store_true", help="replace an existing model file")
    ep = sub.add_parser("estimate", help="estimate state and parameter from measurements with a saved model")
    ep.add_argument("model", type=Path)
    ep.add_argument("measurements", type=Path, help="netCDF (variable y: (stream, time, sensor) or (time, sensor)) "
                                                    "or CSV (a time column and one column per sensor); NaN = missing")
    ep.add_argument("-o", "--output", type=Path, required=True, help="estimates file to write (netCDF)")
    ep.add_argument("--estimator", action="append", default=None,
                    help="estimator id (rrom-kf, jkf, mkf; repeat the option for several; default: all three)")
    ep.add_argument("--field-steps", default="", help="steps at which to write the full field, e.g. -1 or 0,100,-1")
    ep.add_argument("--engine", choices=["numba", "jax"], default="numba", help="the estimators' engine (default numba)")
    ep.add_argument("--overwrite", action="store_true")
    vp = sub.add_parser("evaluate", help="twin experiment: a saved model on held-out trajectories")
    vp.add_argument("model", type=Path)
    vp.add_argument("testdata", type=Path, help="held-out trajectories, same layout as the training data")
    vp.add_argument("--out", type=Path, required=True, help="output folder (results.json, summary.md, figures/)")
    vp.add_argument("--var", default=None)
    vp.add_argument("--param", default="param")
    vp.add_argument("--dims", default=None, help=_DIMS_HELP)
    vp.add_argument("--seed", type=int, default=0, help="seed of the simulated sensor noise")
    vp.add_argument("--no-figures", action="store_true")
    vp.add_argument("--overwrite", action="store_true")
    ip = sub.add_parser("info", help="what a saved model holds")
    ip.add_argument("model", type=Path)


def _p_text(v) -> str:
    """A parameter estimate for the terminal: a number, or ``(a, b, ..)`` for a vector."""
    return f"{v:.4g}" if np.ndim(v) == 0 else "(" + ", ".join(f"{c:.4g}" for c in v) + ")"


_DIMS_HELP = ("the names of your trajectory and time dimensions when they are not 'trajectory' and 'time', "
              "e.g. trajectory=run,time=t")


def _dims_arg(text: str | None) -> dict:
    """``--dims trajectory=run,time=t``: the keyword arguments of :func:`dualest.data.read_dataset`."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        key, sep, value = (s.strip() for s in item.partition("="))
        if not sep or key not in ("trajectory", "time") or not value:
            raise ConfigError(f"--dims takes trajectory=<dimension>,time=<dimension> (either or both), got {text!r}")
        out[key] = value
    return out


def _param_arg(text: str):
    """``--param``: one coordinate name, or a tuple of names for a parameter of several components."""
    names = tuple(n.strip() for n in text.split(","))
    return names[0] if len(names) == 1 else names


def _report(caught) -> None:
    """Warnings caught while a status line was up, after it is gone: the package's own (:class:`DualestWarning`) as
    one line each, others as usual."""
    for w in caught:
        if issubclass(w.category, DualestWarning):
            print(f"dualest: warning: {w.message}", file=sys.stderr)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def _fit(args) -> int:
    from .data.points import parse_sensors
    from .model import fit

    if args.output.exists() and not args.overwrite:
        raise OutputExistsError(f"{args.output} exists; pass --overwrite to replace it")
    data = _read_training(args)
    from .data import check

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(data)  # training runs still in their start-up transient
    for w in caught:
        print(f"dualest: warning: {w.message}", file=sys.stderr)
    sensors = parse_sensors(args.sensors, data)
    design = None if not callable(sensors) else (lambda models: sensors(models, args.noise_std))
    with _Progress(f"fitting {args.output}") as progress, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DualestWarning)
        model = fit(data, args.rank, None if design else sensors, args.noise_std, args.preset, seed=args.seed,
                    sensor_design=design, log=progress.log)
    _report(caught)
    model.save(args.output, provenance={"data": str(args.data), "data_sha256": _sha256(data.snapshots),
                                        "n_trajectories": data.n_traj, "params": data.params.tolist()})
    lo, hi = (np.round(np.asarray(v, dtype=float), 6).tolist() for v in model.models.polytopic.p_range)
    names = f" ({', '.join(data.param_names)})" if data.n_params else ""
    print(f"{args.output}: rank {args.rank}, {len(model.models.polytopic.params)} nodes in [{lo}, {hi}]{names}, "
          f"sensors {list(model.sensors.indices)}, preset {args.preset}")
    return 0


def _read_training(args):
    """The training set of ``dualest fit``: a dataset file, or the OpenFOAM cases a CSV lists."""
    from .data import read_dataset, read_openfoam_cases

    if args.data.suffix.lower() != ".csv":
        return read_dataset(args.data, var=args.var, param=_param_arg(args.param), **_dims_arg(args.dims))
    if args.dims:
        raise ConfigError("--dims names a dataset file's dimensions; a CSV list of OpenFOAM cases has none")
    import csv

    if not args.data.exists():
        raise ConfigError(f"no such case list: {args.data}")
    with open(args.data, newline="") as fh:
        rows = [r for r in csv.reader(fh) if any(c.strip() for c in r)]
    if len(rows) < 3 or len(rows[0]) != 2 or rows[0][0].strip() != "case":
        raise ConfigError(f"{args.data}: a case list needs a header 'case,<parameter name>' and at least two cases")
    try:
        cases = [(args.data.parent / r[0].strip()) for r in rows[1:]]
        params = [float(r[1]) for r in rows[1:]]
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"{args.data}: each row is a case folder and a number ({exc})") from None
    window = None
    if args.time_window:
        try:
            window = tuple(float(v) for v in args.time_window.split(":"))
        except ValueError:
            raise ConfigError(f"--time-window must be t0:t1, got {args.time_window!r}") from None
    comps = None if args.components is None else tuple(c.strip() for c in args.components.split(","))
    if args.snapshots is None:
        return read_openfoam_cases(cases, params, field=args.field, components=comps, time_window=window)
    if window is not None:
        raise ConfigError("give --time-window or --snapshots, not both")
    from dataclasses import replace

    from .systems.cylinder.reader import snapshot_times

    sets = []
    for case, p in zip(cases, params):
        t = [v for v in snapshot_times(case) if v > 0]
        if len(t) < args.snapshots:
            raise ConfigError(f"{case} holds {len(t)} snapshots after t = 0; --snapshots {args.snapshots} asked")
        sets.append(read_openfoam_cases([case], [p], field=args.field, components=comps,
                                        time_window=(t[0], t[args.snapshots - 1])))
    if len({s.dt for s in sets}) != 1 or len({s.n_space for s in sets}) != 1:
        raise ConfigError("the cases differ in their snapshot interval or their mesh")
    first = sets[0]
    return replace(first, snapshots=np.concatenate([s.snapshots for s in sets]),
                   params=np.concatenate([s.params for s in sets]), t0=np.concatenate([s.t0 for s in sets]))


class _Progress:
    """A rich status line on stderr for a verb's long work; ``log`` prints a step and updates the line."""

    def __init__(self, what: str):
        from rich.console import Console

        self.console = Console(stderr=True)
        self.what = what

    def __enter__(self):
        self.status = self.console.status(self.what)
        self.status.__enter__()
        return self

    def __exit__(self, *exc):
        return self.status.__exit__(*exc)

    def log(self, msg: str) -> None:
        self.console.log(msg)
        self.status.update(f"{self.what}: {msg}")


def _sha256(a) -> str:
    from .data import checksum

    return checksum(a)


def _estimate(args) -> int:
    from .estimates_io import estimates_dataset, read_measurements, write_dataset
    from .model import load

    if args.output.exists() and not args.overwrite:
        raise OutputExistsError(f"{args.output} exists; pass --overwrite to replace it")
    model = load(args.model)
    ys, times = read_measurements(args.measurements, model.sensors.n_meas)
    ids = args.estimator or ["rrom-kf", "jkf", "mkf"]
    est = model.run(ys, ids, engine=args.engine)
    try:
        steps = [int(v) for v in args.field_steps.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--field-steps must be integers, got {args.field_steps!r}") from None
    write_dataset(estimates_dataset(model, est, times, steps), args.output)
    last = {k: e.p[:, -1] for k, e in est.items() if model.spec(k).estimates_p}
    print(f"{args.output}: {ys.shape[0]} stream(s) x {ys.shape[1]} steps; final p per stream: "
          + "; ".join(f"{k} " + ", ".join(_p_text(v) for v in p) for k, p in last.items()))
    return 0


def _evaluate(args) -> int:
    from .data import read_dataset
    from .model import load
    from .study.twin import evaluate_model

    model = load(args.model)
    test = read_dataset(args.testdata, var=args.var, param=_param_arg(args.param), **_dims_arg(args.dims))
    vector = model.models.polytopic.n_params is not None
    with _Progress(f"evaluating {args.model} on {args.testdata}") as progress, \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DualestWarning)
        res = evaluate_model(model, test, args.out, seed=args.seed, overwrite=args.overwrite,
                             figures=not args.no_figures, log=progress.log)
    _report(caught)
    print(f"{args.out / 'summary.md'}: {len(res['rows'])} rows")
    if "runs" in res:  # a parameter that changes
        for name in dict.fromkeys(r["estimator"] for r in res["rows"] if "p_final_abs_error_max" in r):
            rs = [r for r in res["rows"] if r["estimator"] == name]
            cov = sorted({f"{r['p_coverage_95_quiet']:.0%}" for r in rs}, key=lambda c: float(c.rstrip("%")))
            times = [q["max"] for r in rs for q in r.get("reacquisition", ())]
            slowest = "" if not times else "; slowest re-acquisition after a jump " + (
                f"{max(times):.3g}" if np.isfinite(max(times)) else "never")
            print(f"{name}: largest final p error {max(r['p_final_abs_error_max'] for r in rs):.3g}; 95% interval "
                  f"coverage (settled) {cov[0] + ('-' + cov[-1] if len(cov) > 1 else '')}{slowest}")
    elif vector:
        for name, b in res["by_estimator"].items():
            print(f"{name}: coverage of the 95% interval per component "
                  + ", ".join(f"{n} {100 * c:.0f}%" for n, c in zip(res["components"], b["coverage_95_mean"]))
                  + "; largest final error " + ", ".join(f"{n} {e:.3g}" for n, e in zip(res["components"],
                                                                                         b["error_final_max"])))
    return 0


def _info(args) -> int:
    import json

    from .model_io import load as load_parts

    parts, meta = load_parts(args.model)
    from .model import Model

    info = Model(**parts).info()
    print(json.dumps({**meta, **info}, indent=1, default=str))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        if args.command == "list":
            for name, entry in _studies().items():
                print(f"{name:12s} {entry.description}")
            return 0
        if args.command == "ablate":
            return _ablate(args)
        verbs = {"fit": _fit, "estimate": _estimate, "evaluate": _evaluate, "info": _info}
        if args.command in verbs:
            return verbs[args.command](args)
        return _reproduce(args, ap)
    except DualestError as exc:
        print(f"dualest: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dualest: interrupted", file=sys.stderr)
        return 130


def _reproduce(args, ap) -> int:
    studies = _studies()
    if args.study not in studies:
        ap.error(f"unknown study {args.study!r}; choose from {', '.join(sorted(studies))}")
    entry = studies[args.study]
    config = entry.quick() if args.quick else entry.full()
    if args.preset is not None:
        config = dataclasses.replace(config, recipe=preset(args.preset))
        if args.preset != entry.default_preset:
            config = dataclasses.replace(config, name=f"{config.name}-{args.preset}")
    out = args.out or Path("results") / config.name
    cache = None if args.no_cache else (args.cache_dir or default_cache_dir())
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        _enable_compilation_cache(cache)
    from rich.console import Console

    console = Console(stderr=True)
    with console.status(f"reproducing {config.name}") as status:

        def log(msg: str) -> None:
            console.log(msg)
            status.update(f"reproducing {config.name}: {msg}")

        kw = {}
        if args.workers is not None or args.scheduler is not None:
            if "client" not in inspect.signature(entry.run).parameters:
                raise ConfigError(f"{args.study} runs its cases on this machine (--jobs); --workers and --scheduler "
                                  "are for the studies whose cases are dask tasks (burgers*, cylinder, cylinder-2p)")
            from .sweep import make_client

            client, _ = make_client(args.workers, args.scheduler)
            kw["client"] = client
        try:
            results = entry.run(config, out, cache_dir=cache, overwrite=args.overwrite, log=log,
                                figures=not args.no_figures, engine=args.engine, n_jobs=args.jobs, **kw)
        finally:
            if "client" in kw:
                from .sweep import close_client

                close_client(kw["client"])
    from .study.report import claim_ok

    ok = all(claim_ok(c) for c in results.get("claims", []))
    console.print(f"[bold]{out / 'summary.md'}[/bold]: targets {'met' if ok else 'NOT all met'}")
    return 0


def _ablate(args) -> int:
    """``dualest ablate``: :func:`dualest.experiments.ablations.run_ablation` of the named study."""
    from rich.console import Console

    from .experiments.ablations import resolve, run_ablation
    from .experiments.variants import select

    name, entry = resolve(args.study)
    variants = None if args.variants is None else [v.strip() for v in args.variants.split(",") if v.strip()]
    select(entry.variants, variants)  # bad names fail here, before any folder is made
    out = args.out or Path("results") / f"{(entry.quick() if args.quick else entry.full()).name}-ablation.md"
    cache = args.cache_dir or default_cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    _enable_compilation_cache(cache)
    console = Console(stderr=True)
    run_ablation(name, args.quick, cache, out, args.engine, variants=variants, overwrite=args.overwrite,
                 log=console.log)
    console.print(f"[bold]{out}[/bold]")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
