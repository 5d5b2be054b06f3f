"""Command line of a sweep: ``quasistatic sweep SWEEP.toml --out DIR`` and
``python -m quasistatic.sweep SWEEP.toml --out DIR``."""
from __future__ import annotations

import argparse
import os
import sys

from .execute import SweepInterrupted, run_sweep
from .figures import plot_summary
from .reduce import reduce_sweep


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``quasistatic sweep SWEEP.toml --out DIR [...]`` (handler: :func:`cmd_sweep`)."""
    s = subparsers.add_parser(
        "sweep", help="run a parameter sweep / ensemble (local processes or Dask)",
        description="Run every realization of the grid described in SWEEP.toml that is not "
                    "finished in DIR (one HDF5 file each; stop and restart at will), then "
                    "reduce them to DIR/summary.h5, DIR/summary.csv and DIR/figs/.  See "
                    "docs/scaling.md.")
    s.add_argument("spec", metavar="SWEEP.toml", help="the sweep description")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    s.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default one per core); with --dask the "
                        "workers of the local Dask cluster")
    s.add_argument("--dask", action="store_true",
                   help="run on a Dask LocalCluster started here")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="run on the Dask cluster of this scheduler")
    s.add_argument("--max-runs", type=int, default=None,
                   help="start at most N runs, leave the rest for a later call")
    s.add_argument("--realizations", metavar="FIRST[:STOP]", default=None,
                   help="run only realizations FIRST <= r < STOP (0-based; STOP omitted: to "
                        "the end), e.g. one slice per machine; the seeds stay the sweep's")
    s.add_argument("--no-reduce", action="store_true", help="do not write the summary")
    s.add_argument("--no-plot", action="store_true", help="do not write figures")
    s.add_argument("--quiet", action="store_true", help="only the final summary")
    s.set_defaults(func=cmd_sweep)
    return s


def cmd_sweep(args) -> int:
    """Handler of ``quasistatic sweep``: 0 when every run is finished, 1 when some failed
    (the others are finished), 4 when runs are left pending (``--max-runs``,
    ``--realizations``)."""
    if args.scheduler is not None and args.dask:
        raise ValueError("scheduler: give either --dask or --scheduler, not both")
    realizations = None
    if args.realizations is not None:
        lo, _, hi = args.realizations.partition(":")
        try:
            realizations = (int(lo), int(hi) if hi else None)
        except ValueError:
            raise ValueError(f"realizations: give FIRST or FIRST:STOP (integers), got "
                             f"--realizations {args.realizations!r}") from None
    try:
        rep = run_sweep(args.spec, args.out, workers=args.workers, dask=args.dask,
                        scheduler=args.scheduler, max_runs=args.max_runs,
                        realizations=realizations, verbose=not args.quiet)
    except SweepInterrupted as exc:
        if args.quiet:
            print(exc.report.summary())
        print(f"quasistatic sweep: stopped by {exc.signal}; the runs in progress saved at "
              f"their last event, {len(exc.report.pending)} runs left.\ncontinue with the "
              f"same command (finished runs are not repeated, stopped ones resume)",
              file=sys.stderr)
        return 128 + exc.signum
    if args.quiet:
        print(rep.summary())
    if not args.no_reduce and (rep.executed or rep.skipped):
        reduce_sweep(rep.out)
        print(f"wrote {os.path.join(rep.out, 'summary.h5')} and summary.csv")
        if not args.no_plot:
            for f in plot_summary(rep.out):
                print(f"wrote {f}")
    if rep.failed:
        return 1
    return 4 if rep.pending else 0


def main(argv=None) -> int:
    """``python -m quasistatic.sweep SWEEP.toml --out DIR`` (the same as ``quasistatic sweep``)."""
    p = argparse.ArgumentParser(prog="python -m quasistatic.sweep")
    sub = p.add_subparsers(dest="command")
    add_sweep_parser(sub)
    args = p.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return cmd_sweep(args)
    except ValueError as exc:
        print(f"quasistatic sweep: error: {exc}", file=sys.stderr)
        return 2
