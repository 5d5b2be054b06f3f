r"""The feedback shift of the transition: Delta z* = z*(c) - z*(0) against gamma, c, kappa, W.

Severing ensembles through the package's sweep machinery (:mod:`quasistatic.sweep`), one
sweep per block (W, gamma, kappa) over the feedback strengths c, reduced to the transition
connectivity z* of every realization by the package's estimators
(:mod:`quasistatic.transition`):

* ``crossover``   -- where H_bend/H_total first reaches 1/2 along decreasing z;
* ``stress_drop`` -- where sigma_xy first falls a decade below its starting plateau;
* ``peak_nonaffinity`` -- the maximum of Gamma along z (kept in the per-realization table;
  docs/validation.md section 2 shows it does not mark the transition).

**Paired design.**  Every block is a sweep with ``paired = ["c"]``: realization r has one
seed at every c, so the c = 0 run and the c != 0 runs of realization r start from the *same*
initial network with the same random stream, and Delta z*_r = z*_r(c) - z*_r(0) is a paired
difference; its mean and standard error are over r.  Since each block's grid is a single
(W, z0, gamma, kappa) point apart from c, the seed of realization r is
``run_seed(SEED, 0, r)`` in every block: blocks of the same W and z0 (gamma = 0.2 and 0.3,
both kappas) share their networks too.  The unpaired estimate (difference of the means,
errors in quadrature) is written beside it.

**Starts.**  ``--z0`` runs one block per start z0 (a scan): the grid tables, the comparisons
in W and kappa and the figures against gamma use one start per (W, gamma, kappa), the one
nearest the strain's window (:func:`main_z0`); the scan gets its own table (``z0_markdown``:
z*(0) and every shift per z0, the slope of each against z0) and figure
(``feedback_shift_z0_*.png``).  c = 0 severs at random, so z*(0) by the energy crossover
should not depend on z0 (the table gives its chi^2); the stress drop is measured against the
starting plateau and so does depend on it.  A start run at two or more strains also gets the
shift against strain at that fixed start (``fixed_start_markdown``,
``feedback_shift_fixed_start_*.png``): the grid's strains start at their own windows; and
every point of a scanned (W, kappa) the shift per unit strain and head start,
A = Delta z* / (gamma h) with h = z0 - z*(0) (``head_start_markdown``,
``feedback_shift_head_start_*.png``).

**Windows.**  Each strain has its own start and stop, chosen around its transition
(:data:`WINDOW`): z0 well above z_c(gamma) (at gamma = 0.05 the networks at z0 = 3.9 start
out bending dominated at kappa = 1e-4, so z0 = 4.2 there), z_min below the lowest z* expected
(c = -50), and a run stops early once sigma_xy < ``sigma_min`` = 1e-3 of the starting stress
at W = 32 (measured: 2.0e-3, 3.8e-3, 8.4e-3, 1.9e-2 at gamma = 0.05, 0.1, 0.2, 0.3), by
which point every run of the study that crossed over had done so (the stress after the drop
is a bending stress, H_bend/H_total ~ 1); a run stopped before its crossing would show NaN,
not a biased z*.  The expensive events below the transition (a slack
network creeping, docs/performance.md) are therefore not computed.

Resumable: each block is an ordinary sweep directory under ``--runs``; a finished run is
never repeated, raising ``--seeds``/``--scale`` adds realizations, a killed call continues.

    python validation/feedback_shift.py                  # the default scale (W = 32)
    python validation/feedback_shift.py --scale 2        # 2x realizations, adds W = 64
    python validation/feedback_shift.py --W 64 --gamma 0.2 --kappa 1e-5 --c -50 0 50 --seeds 2
    python validation/feedback_shift.py --W 64 --gamma 0.3 --c -20 20 --seeds 3 --first-seed 1
                                        # realizations 1, 2 only (0 kept elsewhere)
    python validation/feedback_shift.py --W 32 --gamma 0.2 --kappa 1e-5 --c -50 50 \
        --z0 3.8 3.9 4.2 4.6 --seeds 6 --out validation/out_z0   # the shift against the start
    python validation/feedback_shift.py --W 32 --gamma 0.2 --kappa 1e-5 --c -50 \
        --z0 4.6 --z-min 2.2 --seeds 6 --out validation/out_z0   # a lower floor: own block
    python validation/feedback_shift.py --reduce-only    # tables and figures from the runs
    python validation/feedback_shift.py --plot-csv docs/figures/feedback_shift_summary.csv
    python validation/feedback_shift.py --smoke          # seconds (W = 8), for the tests

Writes ``OUT/feedback_shift_realizations.csv`` (one row per run), ``OUT/feedback_shift_
summary.csv`` (z* and Delta z* per point, mean +- s.e.), ``OUT/feedback_shift_timings.csv``
(wall and CPU time per block call) and ``OUT/feedback_shift_*.png``.

This file runs the blocks and holds the command line; the study's grid and windows are in
``feedback_spec.py``, its reduction to z* and Delta z* (and the tables) in
``feedback_reduce.py``, its figures in ``feedback_plots.py``.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import resource
import sys
import time

from feedback_plots import plot, plot_fixed_starts, plot_head_start, plot_z0
from feedback_reduce import (_trend_span, collect, comparisons, comparisons_markdown,
                             fixed_start_markdown, head_start_markdown, kappa_trend, main_z0,
                             markdown, merge_rows, read_realizations_csv, read_summary_csv,
                             shift_grid_markdown, size_trend, summarize, trend,
                             trend_markdown, write_csv, z0_markdown)
from feedback_spec import CS, GAMMAS, KAPPAS, WINDOW, block_dir, block_spec, plan, window
from quasistatic.sweep import SweepInterrupted, run_sweep


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_blocks(specs, runs, *, workers=None, dask=False, scheduler=None, out=None,
               first_seed=0):
    """Run every block (a sweep each) not finished yet, from realization ``first_seed`` on
    (the earlier ones left as they are); log wall and CPU time per block."""
    from quasistatic.sweep.execute import _dask_client

    os.makedirs(runs, exist_ok=True)
    tpath = os.path.join(out or runs, "feedback_shift_timings.csv")
    new = not os.path.exists(tpath)
    with open(tpath, "a", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(["date", "block", "n_runs", "executed", "failed", "wall_s",
                        "cpu_children_s", "workers", "executor"])
        if dask or scheduler is not None:
            # one cluster for all blocks, and every block submitted at once (one thread per
            # block waits for its sweep): the cluster sees all runs of the study together,
            # so a block's slowest run does not hold back the next block
            from concurrent.futures import ThreadPoolExecutor

            with _dask_client(dask, scheduler, workers or (os.cpu_count() or 1), None) as cl:
                t0 = time.perf_counter()

                def one(spec):
                    rep = run_sweep(spec, block_dir(runs, spec), client=cl,
                                    realizations=(first_seed, None))
                    return spec, rep, time.perf_counter() - t0

                with ThreadPoolExecutor(max_workers=max(1, len(specs))) as ex:
                    for spec, rep, wall in ex.map(one, specs):
                        if rep.executed or rep.failed:
                            w.writerow([time.strftime("%Y-%m-%dT%H:%M:%S"),
                                        os.path.basename(block_dir(runs, spec)), len(rep.runs),
                                        len(rep.executed), len(rep.failed), f"{wall:.1f}", "",
                                        "", "dask (wall: since the start of all blocks)"])
                            fh.flush()
            return
        for spec in specs:
            t0, c0 = time.perf_counter(), _children_cpu()
            executor = "local"
            try:
                rep = run_sweep(spec, block_dir(runs, spec), workers=workers,
                                realizations=(first_seed, None))
            except SweepInterrupted as exc:
                # the time spent so far is part of the study's cost: logged, then passed on
                rep, executor = exc.report, f"local (stopped by {exc.signal})"
                if rep is None:
                    raise
                interrupted = exc
            else:
                interrupted = None
            if rep.executed or rep.failed or interrupted is not None:
                # the spawned workers are joined when run_sweep returns: their CPU is counted
                w.writerow([time.strftime("%Y-%m-%dT%H:%M:%S"),
                            os.path.basename(block_dir(runs, spec)), len(rep.runs),
                            len(rep.executed), len(rep.failed),
                            f"{time.perf_counter() - t0:.1f}", f"{_children_cpu() - c0:.1f}",
                            workers or os.cpu_count(), executor])
                fh.flush()
            if interrupted is not None:
                raise interrupted


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply the realizations (3 at gamma <= 0.1, 4 at 0.2, 0.3); "
                         ">= 2 adds W = 64, >= 4 adds W = 128")
    ap.add_argument("--W", type=int, nargs="+", help="sizes (default: by --scale)")
    ap.add_argument("--gamma", type=float, nargs="+", help=f"strains (default {GAMMAS})")
    ap.add_argument("--kappa", type=float, nargs="+", help=f"bending (default {KAPPAS})")
    ap.add_argument("--c", type=float, nargs="+", help=f"feedback (default {CS}; 0 added)")
    ap.add_argument("--z0", type=float, nargs="+",
                    help="starting connectivities, one block each (default: the strain's "
                         "window, " + ", ".join(f"{WINDOW[g][0]:g} at {g:g}" for g in GAMMAS)
                         + "); a scan separates the shift's dependence on strain from that "
                         "on the head start above z*")
    ap.add_argument("--z-min", type=float, default=None, metavar="Z",
                    help="the runs' floor: stop at z <= Z (default: the strain's window, "
                         + ", ".join(f"{WINDOW[g][1]:g} at {g:g}" for g in GAMMAS)
                         + "); lower it when runs reach the floor before their transition "
                           "(their own block directory)")
    ap.add_argument("--seeds", type=int, help="realizations per point (overrides --scale)")
    ap.add_argument("--first-seed", type=int, default=0, metavar="R",
                    help="run realizations R, R+1, ... only (0-based; the earlier ones are "
                         "elsewhere, e.g. in a --prior table, or on another machine)")
    ap.add_argument("--workers", type=int, default=None,
                    help="local worker processes (default one per core), or Dask workers")
    ap.add_argument("--dask", action="store_true", help="run on a Dask LocalCluster")
    ap.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask cluster")
    ap.add_argument("--out", default="validation/out", help="tables and figures")
    ap.add_argument("--runs", default=None, help="run directory (default OUT/feedback_runs)")
    ap.add_argument("--reduce-only", action="store_true", help="no runs: tables and figures")
    ap.add_argument("--prior", metavar="CSV", nargs="+", default=[],
                    help="earlier realizations tables to reduce with the runs (e.g. "
                         "docs/figures/feedback_shift_realizations.csv); a run on disk wins")
    ap.add_argument("--plot-csv", metavar="CSV", help="only redraw the figures from a summary")
    ap.add_argument("--smoke", action="store_true", help="seconds (W = 8), for the tests")
    a = ap.parse_args(argv)
    if a.seeds is not None and a.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {a.seeds}")
    if a.first_seed < 0:
        ap.error(f"--first-seed must be >= 0, got {a.first_seed}")
    for p in a.prior:
        if not os.path.isfile(p):
            ap.error(f"--prior: no such file {p!r}")
    if not a.scale > 0:
        ap.error(f"--scale must be > 0, got {a.scale}")
    for g in a.gamma or []:
        if not 0 < g <= 1:
            ap.error(f"--gamma must lie in (0, 1], got {g}")
    if a.z_min is not None and not (math.isfinite(a.z_min) and 0 <= a.z_min):
        ap.error(f"--z-min must lie in [0, z0) (below every start), got {a.z_min}")
    # every floor below every start
    zmin = (a.z_min if a.z_min is not None
            else max(window(g)[1] for g in (a.gamma or GAMMAS)))
    for z0 in a.z0 or []:
        if not (math.isfinite(z0) and zmin < z0 <= 6):
            ap.error(f"--z0 must lie in ({zmin:g}, 6] (above the runs' floor z_min), "
                     f"got {z0}")
    if a.z_min is not None and not a.z0:
        low = min(window(g)[0] for g in (a.gamma or GAMMAS))
        if not a.z_min < low:
            ap.error(f"--z-min must lie in [0, z0) (below every start; the lowest window "
                     f"start is {low:g}), got {a.z_min}")
    os.makedirs(a.out, exist_ok=True)
    if a.plot_csv:
        summ = read_summary_csv(a.plot_csv)
        for e in ("crossover", "stress_drop"):
            for f in (plot(main_z0(summ), a.out, e) + plot_z0(summ, a.out, e)
                      + plot_fixed_starts(summ, a.out, e) + plot_head_start(summ, a.out, e)):
                print("wrote", f)
        return 0
    runs = a.runs or os.path.join(a.out, "feedback_runs")
    if a.smoke:
        specs = [block_spec(8, 0.2, 1e-4, [0.0, 50.0], 2, z0=z0,
                            z_min=3.0 if a.z_min is None else a.z_min, sigma_min=0.0)
                 for z0 in a.z0 or [4.4]]
    else:
        specs = plan(a)
    for sp in specs:
        if a.first_seed >= sp["n_seeds"]:
            ap.error(f"--first-seed must be below the realizations per point "
                     f"({sp['n_seeds']}), got {a.first_seed}")
    if not a.reduce_only:
        try:
            run_blocks(specs, runs, workers=a.workers, dask=a.dask, scheduler=a.scheduler,
                       out=a.out, first_seed=a.first_seed)
        except SweepInterrupted as exc:
            print(f"feedback_shift: stopped by {exc.signal}; the runs in progress saved at "
                  f"their last event.  Continue with the same command (finished runs are "
                  f"not repeated, stopped ones resume); --reduce-only reduces what is "
                  f"finished.", file=sys.stderr)
            return 128 + exc.signum
    rows = collect(runs)
    for p in a.prior:
        rows = merge_rows(rows, read_realizations_csv(p))
    if not rows:
        print("no finished run under", runs)
        return 1
    summ_all = summarize(rows)
    # the grid tables, comparisons and figures against gamma: one start per point; a z0
    # scan has tables and figures of its own
    summ = main_z0(summ_all)
    write_csv(rows, os.path.join(a.out, "feedback_shift_realizations.csv"))
    write_csv(summ_all, os.path.join(a.out, "feedback_shift_summary.csv"))
    comp_by = {e: comparisons(summ, e) for e in ("crossover", "stress_drop")}
    comp = comp_by["crossover"] + comp_by["stress_drop"]
    if comp:
        write_csv(comp, os.path.join(a.out, "feedback_shift_comparisons.csv"))
    with open(os.path.join(a.out, "feedback_shift_tables.md"), "w") as fh:
        for e in ("crossover", "stress_drop"):
            fh.write(shift_grid_markdown(summ, e) + "\n")
        fh.write(markdown(summ_all))
        for e in ("crossover", "stress_drop"):
            md = z0_markdown(summ_all, e)
            if md:
                fh.write("\n" + md)
        for e in ("crossover", "stress_drop"):
            for md in (fixed_start_markdown(summ_all, e), head_start_markdown(summ_all, e)):
                if md:
                    fh.write("\n" + md)
        for rows_e in comp_by.values():
            fh.write("\n" + comparisons_markdown(rows_e))
        for kind, where in (("W", "3i"), ("kappa", "3j")):
            tr = trend(comp, kind)
            if tr:
                fh.write(f"\nThe shift against {kind} (section {where} of "
                         f"docs/validation.md):\n\n" + trend_markdown(tr))
    files = [os.path.join(a.out, f"feedback_shift_{x}") for x in
             ("realizations.csv", "summary.csv", "tables.md")
             + (("comparisons.csv",) if comp else ())]
    for e in ("crossover", "stress_drop"):
        files += (plot(summ, a.out, e) + plot_z0(summ_all, a.out, e)
                  + plot_fixed_starts(summ_all, a.out, e) + plot_head_start(summ_all, a.out, e))
    for f in files:
        print("wrote", f)
    print(f"\n{'W':>4} {'kappa':>6} {'gamma':>5} {'z0':>4} {'c':>5} {'n':>2} {'z*(Hb/H=1/2)':>15} "
          f"{'dz* paired':>16} {'dz* unpaired':>16} {'z*(drop)':>15} {'dz*(drop)':>16}")
    for s in summ_all:
        f = lambda v, e: f"{v:+.3f}+-{e:.3f}"  # noqa: E731
        print(f"{s['W']:>4} {s['kappa']:>6.0e} {s['gamma']:>5.2f} {s['z0']:>4g} {s['c']:>5.0f} "
              f"{s['n']:>2} "
              f"{f(s['crossover'], s['crossover_sem']):>15} "
              f"{f(s['crossover_shift'], s['crossover_shift_sem']):>16} "
              f"{f(s['crossover_shift_unpaired'], s['crossover_shift_unpaired_sem']):>16} "
              f"{f(s['stress_drop'], s['stress_drop_sem']):>15} "
              f"{f(s['stress_drop_shift'], s['stress_drop_shift_sem']):>16}")
    for t in size_trend(comp) + kappa_trend(comp):
        print(f"shift against {t['varied']}, {t['estimator']}, {_trend_span(t, True)}: "
              f"{t['n']} pairs, chi^2 = {t['chi2']:.1f} (p = {t['p']:.2g}; t tails "
              f"{t['chi2_t']:.1f}, p = {t['p_t']:.2g}), larger |shift| at "
              f"{t['varied']} = {t['to']:g} in {t['larger']} "
              f"(sign test p = {t['p_larger']:.2g}), "
              f"mean sign(c) z = {t['mean_zs']:+.2f} +- {t['mean_zs_sem']:.2f} "
              f"(t tails {t['mean_zt']:+.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
