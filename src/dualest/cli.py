"""Command-line interface: a thin dispatcher over the experiment registry.

    dualest list
    dualest reproduce burgers [--out DIR] [--quick] [--preset paper|recommended] [--engine numba|jax]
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
import os
import sys
from pathlib import Path

from .errors import DualestError
from .estimators.engine import ENGINES
from .tuning import PRESETS, preset


def default_cache_dir() -> Path:
    if os.environ.get("DUALEST_CACHE_DIR"):
        return Path(os.environ["DUALEST_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dualest"


def _enable_compilation_cache(cache: Path) -> None:
    import jax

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
                    help="the method's recipe: 'paper' (the paper's exactly) or 'recommended' (the package's best); "
                         "default: the study's own (burgers: paper, cylinder: recommended)")
    rp.add_argument("--engine", choices=ENGINES, default="numba",
                    help="estimator engine for the whole study (default: numba, the compiled kernels; jax: the reference)")
    rp.add_argument("--jobs", type=int, default=None, help="parallel full-order simulations (default: one per core)")
    ab = sub.add_parser("ablate", help="run a study's own config and its named variants on the same data, one table")
    ab.add_argument("study", help="study name (see `dualest list`)")
    ab.add_argument("--quick", action="store_true", help="the study's quick size")
    ab.add_argument("--out", type=Path, default=None, help="markdown file (default: results/<config name>-ablation.md)")
    ab.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    ab.add_argument("--cache-dir", type=Path, default=None, help="data cache folder")
    ab.add_argument("--engine", choices=ENGINES, default="numba", help="estimator engine (default: numba)")
    ab.add_argument("--variants", default=None, help="comma-separated variant names (default: all of the study's)")
    return ap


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

        results = entry.run(config, out, cache_dir=cache, overwrite=args.overwrite, log=log,
                            figures=not args.no_figures, engine=args.engine, n_jobs=args.jobs)
    ok = all(c["ratio_ok"] and c["param_ok"] for c in results.get("claims", []))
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
