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
starting plateau and so does depend on it.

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
"""
from __future__ import annotations

import argparse
import csv
import functools
import glob
import json
import math
import os
import resource
import sys
import time

import numpy as np

from quasistatic.io import read_run
from quasistatic.lattice import triangular_lattice
from quasistatic.sweep import SweepInterrupted, load_sweep, run_status, run_sweep
from quasistatic.transition import mean_sem, transition_z

SEED = 20261215
GAMMAS = (0.05, 0.1, 0.2, 0.3)
CS = (-50.0, -20.0, 0.0, 20.0, 50.0)
KAPPAS = (1e-5, 1e-4)
#: gamma -> (z0, z_min, sigma_min): start, floor and early stop of the runs at that strain
WINDOW = {0.05: (4.2, 3.3, 2e-6), 0.1: (4.1, 3.2, 4e-6), 0.2: (3.9, 2.9, 8e-6),
          0.3: (3.9, 2.5, 2e-5)}
#: realizations per point at --scale 1: more where the shift is
SEEDS = {0.05: 3, 0.1: 3, 0.2: 4, 0.3: 4}
ESTIMATORS = ("crossover", "stress_drop", "peak_nonaffinity")


def window(gamma: float) -> tuple[float, float, float]:
    """(z0, z_min, sigma_min) of the runs at strain ``gamma`` (linear in between the
    tabulated strains; the table's ends outside)."""
    if gamma in WINDOW:
        return WINDOW[gamma]
    g = np.array(sorted(WINDOW))
    vals = np.array([WINDOW[x] for x in g])
    return tuple(float(np.interp(gamma, g, vals[:, j])) for j in range(3))


def block_spec(W, gamma, kappa, cs, n_seeds, *, z0=None, z_min=None, sigma_min=None):
    """The sweep of one block: grid (W, z0, gamma, kappa) x ``cs``, c paired."""
    wz0, wzmin, wsig = window(gamma)
    z0 = wz0 if z0 is None else z0
    opts = dict(z_min=wzmin if z_min is None else z_min,
                sigma_min=wsig if sigma_min is None else sigma_min,
                on_fail="flag", record_dz=0.01)
    return dict(protocol="sever", seed=SEED, n_seeds=int(n_seeds), paired=["c"],
                grid=dict(W=int(W), z0=float(z0), gamma=float(gamma), kappa=float(kappa),
                          c=[float(c) for c in cs]),
                options=opts)


def block_dir(runs, spec) -> str:
    g = spec["grid"]
    cs = ",".join(f"{c:g}" for c in g["c"])
    # a floor other than the window's gets its own directory (the window's keeps the name
    # it always had, so that committed run directories stay valid)
    zmin = spec["options"]["z_min"]
    tail = "" if zmin == window(g["gamma"])[1] else f"_zmin={zmin:g}"
    return os.path.join(runs, f"W={g['W']}_gamma={g['gamma']:g}_kappa={g['kappa']:g}_"
                              f"z0={g['z0']:g}_c={cs}{tail}")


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


def finished_runs(runs, W=None):
    """``(run, path)`` of every finished run in the block directories under ``runs`` (of
    size ``W`` only, if given); a run in two blocks (the same (W, z0, gamma, kappa, c,
    seed)) is given once: the one with the lowest floor z_min (a run with a lower floor
    is the same run carried further, since the floor only stops it)."""
    best = {}
    for d in sorted(glob.glob(os.path.join(runs, "W=*" if W is None else f"W={W}_*"))):
        if not os.path.exists(os.path.join(d, "sweep.json")):
            continue
        with open(os.path.join(d, "sweep.json")) as f:
            sw = load_sweep(json.load(f)["sweep"])
        for run in sw.runs():
            path = os.path.join(d, run.name)
            p = run.params
            key = (p["W"], p["z0"], p["gamma"], p["kappa"], p["c"], run.seed)
            if run_status(path) != "finished":
                continue
            if key not in best or p["z_min"] < best[key][0].params["z_min"]:
                best[key] = (run, path)
    yield from best.values()


def collect(runs) -> list[dict]:
    """One row per finished run in any block directory under ``runs`` (duplicates of the
    same (W, z0, gamma, kappa, c, seed) in two blocks are the same run: kept once)."""
    rows = []
    for run, path in finished_runs(runs):
        p = run.params
        rr = read_run(path)
        ev = rr["events"]
        rel = ev[ev["relaxed"] == 1]
        est = transition_z(ev)
        rows.append(dict(W=p["W"], gamma=p["gamma"], kappa=p["kappa"], c=p["c"],
                         z0=p["z0"], z_min=p["z_min"], sigma_min=p["sigma_min"],
                         realization=run.realization, seed=run.seed,
                         n_events=int(len(ev) - 1), n_relaxed=int(len(rel)),
                         unconverged=int(np.sum(rel["converged"] == 0)),
                         z_end=float(ev["z"][-1]),
                         stop_reason=str(rr.get("stop_reason") or ""),
                         **est, file=os.path.relpath(path, runs)))
    rows.sort(key=lambda r: (r["W"], r["kappa"], r["gamma"], r["c"], r["realization"]))
    return rows


#: integer and text columns of a realizations table; every other column is a float
_INT_COLS = ("W", "realization", "seed", "n_events", "n_relaxed", "unconverged")
_STR_COLS = ("stop_reason", "file")


def read_realizations_csv(path) -> list[dict]:
    """Rows of an earlier ``feedback_shift_realizations.csv`` (the same dicts as
    :func:`collect` returns), so that runs reduced once need not be kept on disk."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    need = {"W", "gamma", "kappa", "c", "z0", "seed", *ESTIMATORS}
    if rows and not need <= set(rows[0]):
        raise ValueError(f"--prior {path}: not a realizations table (missing columns "
                         f"{sorted(need - set(rows[0]))})")
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            if k in _STR_COLS:
                d[k] = v
            elif k in _INT_COLS:
                d[k] = int(v)
            else:
                d[k] = float(v) if v not in ("", "nan") else math.nan
        out.append(d)
    return out


def merge_rows(rows, prior) -> list[dict]:
    """``rows`` (runs on disk) plus the ``prior`` rows of points/seeds not among them; a run
    on disk wins over its earlier reduction (same (W, z0, gamma, kappa, c, seed))."""
    key = lambda r: (r["W"], r["z0"], r["gamma"], r["kappa"], r["c"], r["seed"])  # noqa: E731
    have = {key(r) for r in rows}
    out = list(rows) + [r for r in prior if key(r) not in have]
    out.sort(key=lambda r: (r["W"], r["kappa"], r["gamma"], r["c"], r["realization"]))
    return out


def summarize(rows) -> list[dict]:
    """z* per (W, gamma, kappa, c) and the shift against c = 0 of the same block: paired
    (mean and s.e. of z*_r(c) - z*_r(0) over the realizations r with both) and unpaired."""
    out = []
    pts = sorted({(r["W"], r["gamma"], r["kappa"], r["z0"], r["c"]) for r in rows})
    for (W, g, k, z0, c) in pts:
        mine = {r["seed"]: r for r in rows
                if (r["W"], r["gamma"], r["kappa"], r["z0"], r["c"]) == (W, g, k, z0, c)}
        ref = {r["seed"]: r for r in rows
               if (r["W"], r["gamma"], r["kappa"], r["z0"], r["c"]) == (W, g, k, z0, 0.0)}
        s = dict(W=W, gamma=g, kappa=k, z0=z0, c=c, n=len(mine),
                 unconverged=sum(r["unconverged"] for r in mine.values()))
        for e in ESTIMATORS:
            m, se, n = mean_sem([r[e] for r in mine.values()])
            s[f"{e}"], s[f"{e}_sem"], s[f"{e}_n"] = m, se, n
            common = sorted(set(mine) & set(ref))
            d = [mine[q][e] - ref[q][e] for q in common]
            m, se, n = mean_sem(d) if ref else (math.nan, math.nan, 0)
            s[f"{e}_shift"], s[f"{e}_shift_sem"], s[f"{e}_shift_n"] = m, se, n
            m0, se0, _ = mean_sem([r[e] for r in ref.values()]) if ref else (math.nan,) * 3
            s[f"{e}_shift_unpaired"] = s[e] - m0
            s[f"{e}_shift_unpaired_sem"] = math.hypot(s[f"{e}_sem"], se0)
        out.append(s)
    return out


def markdown(summary) -> str:
    """The summary as markdown tables (for docs/validation.md): one row per point."""
    f = lambda v, e: "-" if not np.isfinite(v) else (  # noqa: E731
        f"{v:+.3f} ± {e:.3f}" if np.isfinite(e) else f"{v:+.3f}")
    g = lambda v, e: "-" if not np.isfinite(v) else (  # noqa: E731
        f"{v:.3f} ± {e:.3f}" if np.isfinite(e) else f"{v:.3f}")
    starts = {}
    for s in summary:
        starts.setdefault((s["W"], s["gamma"], s["kappa"]), set()).add(s["z0"])
    scan = any(len(v) > 1 for v in starts.values())  # a z0 column only for a z0 scan
    lines = ["| W | kappa | gamma | " + ("z0 | " if scan else "") + "c | runs | z* crossover "
             "| Δz* crossover (paired) | Δz* unpaired | z* stress drop | Δz* stress drop "
             "(paired) |", "| --- | --- | --- | " + ("--- | " if scan else "")
             + "--- | --- | --- | --- | --- | --- | --- |"]
    for s in summary:
        lines.append(
            f"| {s['W']} | {s['kappa']:g} | {s['gamma']:g} | "
            + (f"{s['z0']:g} | " if scan else "") + f"{s['c']:g} | {s['n']} | "
            f"{g(s['crossover'], s['crossover_sem'])} | "
            f"{f(s['crossover_shift'], s['crossover_shift_sem']) if s['c'] else ''} | "
            f"{f(s['crossover_shift_unpaired'], s['crossover_shift_unpaired_sem']) if s['c'] else ''} | "
            f"{g(s['stress_drop'], s['stress_drop_sem'])} | "
            f"{f(s['stress_drop_shift'], s['stress_drop_shift_sem']) if s['c'] else ''} |")
    return "\n".join(lines) + "\n"


def main_z0(summary) -> list[dict]:
    """The points at each (W, gamma, kappa)'s main start: the z0 nearest the strain's window
    (:data:`WINDOW`), so that a z0 scan (:func:`z0_scan`) does not enter the grid tables,
    the comparisons in W and kappa or the figures against gamma as duplicate points."""
    best = {}
    for s in summary:
        key = (s["W"], s["gamma"], s["kappa"])
        d = abs(s["z0"] - window(s["gamma"])[0])
        if key not in best or d < best[key][0] - 1e-12:
            best[key] = (d, s["z0"])
    return [s for s in summary if s["z0"] == best[(s["W"], s["gamma"], s["kappa"])][1]]


def _wls_slope(x, y, e):
    """Weighted least-squares slope of ``y`` against ``x`` (weights ``1/e^2``) and its
    standard error from those weights; NaN with fewer than two finite points."""
    x, y, e = (np.asarray(v, float) for v in (x, y, e))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(e) & (e > 0)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return math.nan, math.nan
    w = 1.0 / e[ok] ** 2
    xm = np.sum(w * x[ok]) / np.sum(w)
    sxx = np.sum(w * (x[ok] - xm) ** 2)
    return float(np.sum(w * (x[ok] - xm) * y[ok]) / sxx), float(1.0 / math.sqrt(sxx))


def start_z(W, z0) -> float:
    """The connectivity a run from nominal ``z0`` starts at: ``z0`` (make_network stops at
    it or just below, at the first removal that reaches it), but at most that of the
    lattice with one bond cut on each of its fibers, where a start of 6 begins
    (``6 - 2 n_fibers / W^2``; 2W fibers on the periodic W x W lattice: 5.875 at W = 32)."""
    return min(float(z0), _fiber_cut_z(int(W)))


@functools.lru_cache(maxsize=None)
def _fiber_cut_z(W: int) -> float:
    """z of the W x W lattice with one bond cut on each fiber (built once per W)."""
    lat = triangular_lattice(W)
    return 2.0 * (lat.n_bonds - lat.n_fibers) / lat.n_nodes


def z0_scan(summary, est="crossover") -> list[dict]:
    """For every (W, gamma, kappa, c) run at two or more starts z0: the slope of the shift
    Delta z* against z0 (weighted least squares, weights 1/s.e.^2: does a longer head start
    above the transition let the feedback move it further?) and, at c = 0, the slope of z*
    itself and the chi^2 of its values about their weighted mean (c = 0 severs uniformly
    at random, so z*(0) should not depend on where the run started).  A point where some
    runs stopped before z* (at the floor z_min, with nothing left spanning the box while still
    stretching dominated, or at the early stop sigma_min) is censored and left out.  Rows: W,
    gamma, kappa, c, z0s (the starts used, as :func:`start_z`), slope, slope_sem, local
    (per pair of consecutive starts: ((z0_a, z0_b), slope, bound on its s.e.)), and for
    c = 0 chi2, dof, p."""
    from scipy import stats

    groups = {}
    for s in summary:
        groups.setdefault((s["W"], s["gamma"], s["kappa"], s["c"]), []).append(s)
    out = []
    for (W, g, k, c), sel in sorted(groups.items()):
        sel = sorted(sel, key=lambda s: s["z0"])
        if len(sel) < 2:
            continue
        key = est if c == 0 else f"{est}_shift"
        # a point where some runs stopped before reaching z* is censored (the mean of the
        # rest is biased towards z*(0)): left out of the slope
        sel = [s for s in sel if s[f"{est}_n"] == s["n"]]
        x = [start_z(W, s["z0"]) for s in sel]
        y = [s[key] for s in sel]
        e = [s[f"{key}_sem"] for s in sel]
        b, be = _wls_slope(x, y, e)
        # between consecutive starts, so that a growth that levels off shows; the error
        # adds the two s.e. in quadrature, an upper bound: a realization's runs from two
        # starts share its fiber cuts and the first removals, which correlates them
        # positively
        local = [((x[i], x[i + 1]), (y[i + 1] - y[i]) / (x[i + 1] - x[i]),
                  math.hypot(e[i], e[i + 1]) / (x[i + 1] - x[i])) for i in range(len(x) - 1)]
        row = dict(estimator=est, W=W, gamma=g, kappa=k, c=c, z0s=x, slope=b, slope_sem=be,
                   local=local)
        if c == 0:
            yy, ee = np.array(y, float), np.array(e, float)
            ok = np.isfinite(yy) & np.isfinite(ee) & (ee > 0)
            w = 1.0 / ee[ok] ** 2
            mean = np.sum(w * yy[ok]) / np.sum(w) if ok.any() else math.nan
            chi2 = float(np.sum(w * (yy[ok] - mean) ** 2))
            dof = int(ok.sum()) - 1
            row.update(chi2=chi2, dof=dof,
                       p=float(stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan)
        out.append(row)
    return out


def z0_markdown(summary, est="crossover") -> str:
    """The z0 scan as markdown: per (W, gamma, kappa) run at two or more starts, a row per
    z0 with z*(0) and the shift at every c (paired, mean ± s.e. (pairs); bold as in
    :func:`shift_grid_markdown`), then the slopes of :func:`z0_scan`; "" without a scan."""
    scan = z0_scan(summary, est)
    if not scan:
        return ""
    out = []
    for (W, g, k) in sorted({(r["W"], r["gamma"], r["kappa"]) for r in scan}):
        sel = [s for s in summary if (s["W"], s["gamma"], s["kappa"]) == (W, g, k)]
        cs = sorted({s["c"] for s in sel if s["c"] != 0})
        by = {(s["z0"], s["c"]): s for s in sel}
        lines = [f"The shift against the start z0 ({est.replace('_', ' ')}), W = {W}, "
                 f"gamma = {g:g}, kappa = {k:g}:", "",
                 "| z0 | z*(c = 0) | " + " | ".join(f"Δz*, c = {c:+g}" for c in cs) + " |",
                 "| --- | --- | " + " | ".join("---" for _ in cs) + " |"]
        for z0 in sorted({s["z0"] for s in sel}):
            s0 = by.get((z0, 0.0))
            cells = ["-" if s0 is None or not np.isfinite(s0[est]) else
                     f"{s0[est]:.3f} ± {s0[est + '_sem']:.3f} ({int(s0[est + '_n'])})"]
            for c in cs:
                s = by.get((z0, c))
                t = _shift_cell(s, est)
                if t != "-" and s[f"{est}_n"] < s["n"]:
                    # runs that stopped first (floor, collapse, early stop): the mean of the
                    # others is biased towards z*(0), so the cell is not a shift estimate
                    t += f"; {s['n'] - s[f'{est}_n']} of {s['n']} runs stopped before it"
                cells.append(t)
            x0 = start_z(W, z0)
            label = f"{z0:g}" if x0 == z0 else f"{z0:g} (starts at {x0:.3f})"
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
        for r in (r for r in scan if (r["W"], r["gamma"], r["kappa"]) == (W, g, k)):
            what = "z*" if r["c"] == 0 else "Δz*"
            extra = (f"; chi^2 of z*(0) about its mean {r['chi2']:.1f} for {r['dof']} "
                     f"(p = {r['p']:.2g})" if r["c"] == 0 and r["dof"] > 0 else "")
            slope = (f"d{what}/dz0 = {r['slope']:+.3f} ± {r['slope_sem']:.3f}"
                     if np.isfinite(r["slope"])
                     else "no slope (fewer than two uncensored starts)")
            steps = ", ".join(f"{b:+.2f} ± {be:.2f} ({a0:.3g}-{a1:.3g})"
                              for (a0, a1), b, be in r["local"])
            if len(r["local"]) > 1:
                slope += f"; between consecutive starts {steps}"
            lines.append(f"* c = {r['c']:+g}: {slope}{extra}")
        out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def plot_z0(summary, out, est="crossover") -> list[str]:
    """The z0 scan: (a) Delta z* against z0 per c, (b) z* itself against z0 per c (c = 0
    included), one pair of panels per (W, gamma, kappa) run at two or more starts; +- 1
    s.e. (of paired differences for the shifts).  Nothing without a scan."""
    keys = sorted({(r["W"], r["gamma"], r["kappa"]) for r in z0_scan(summary, est)})
    if not keys:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quasistatic.plots import tex_number

    name = {"crossover": r"$H_\mathrm{bend}/H = 1/2$", "stress_drop": "stress drop"}[est]
    fig, ax = plt.subplots(len(keys), 2, figsize=(10.5, 4.2 * len(keys)), squeeze=False,
                           layout="constrained")
    for i, (W, g, k) in enumerate(keys):
        sel = [s for s in summary if (s["W"], s["gamma"], s["kappa"]) == (W, g, k)]
        for c in sorted({s["c"] for s in sel}):
            cur = sorted((s for s in sel if s["c"] == c and s[f"{est}_n"] == s["n"]),
                         key=lambda s: s["z0"])  # censored points left out, as in the slope
            col = plt.cm.coolwarm((c + 50) / 100)
            x = [start_z(W, s["z0"]) + 0.004 * c / 50 for s in cur]
            for a, key in ((ax[i, 0], f"{est}_shift"), (ax[i, 1], est)):
                if a is ax[i, 0] and c == 0:
                    continue
                a.errorbar(x, [s[key] for s in cur],
                           yerr=np.nan_to_num([s[f"{key}_sem"] for s in cur]), capsize=3,
                           marker="o", color=col if c else "k", label=f"$c = {c:g}$")
        ttl = rf"$W = {W}$, $\gamma = {g:g}$, $\kappa = {tex_number(k)}$"
        ax[i, 0].axhline(0, color="k", lw=0.5)
        ax[i, 0].set_ylabel(r"$\Delta z^* = z^*(c) - z^*(0)$")
        la, lb = (chr(ord("a") + (2 * i + j) % 26) for j in (0, 1))  # panel letters by row
        ax[i, 0].set_title(f"({la}) the shift against the start, " + ttl, fontsize="medium")
        ax[i, 1].set_ylabel(r"$z^*$")
        ax[i, 1].set_title(f"({lb}) the transition itself, " + ttl, fontsize="medium")
        for a in ax[i]:
            a.set_xlabel(r"start $z_0$")
            a.legend(fontsize="small")
    fig.suptitle(f"the feedback shift against the start z0, z* by {name}; mean "
                 r"$\pm$ 1 s.e. over realizations", fontsize="medium")
    path = os.path.join(out, f"feedback_shift_z0_{est}.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def _shift_cell(s, est) -> str:
    """One point's paired shift as a table cell: "mean ± s.e. (pairs)", bold when a two-sided
    t test at the 5 % level on its pairs (n - 1 degrees of freedom) resolves it from zero;
    "-" without a shift (``s`` None or NaN)."""
    from scipy.stats import t as student_t

    v = math.nan if s is None else s[f"{est}_shift"]
    if not np.isfinite(v):
        return "-"
    e, n = s[f"{est}_shift_sem"], int(s[f"{est}_shift_n"])
    t = f"{v:+.3f} ± {e:.3f} ({n})" if np.isfinite(e) else f"{v:+.3f} ({n})"
    crit = student_t.ppf(0.975, n - 1) if n >= 2 else math.inf
    return f"**{t}**" if np.isfinite(e) and abs(v) >= crit * e > 0 else t


def shift_grid_markdown(summary, est="crossover") -> str:
    """The shifts Delta z* (paired, mean ± s.e. and the number of pairs) as one table per W
    and estimator: a row per (kappa, gamma), a column per c != 0 (docs/validation.md
    section 5); bold: a shift resolved from zero by a two-sided t test at the 5 % level on
    its pairs (n - 1 degrees of freedom: 3.18 s.e. for four pairs, 2.26 for ten); "-"
    where a point has none."""
    S = {(s["W"], s["kappa"], s["gamma"], s["c"]): s for s in summary if s["c"] != 0}
    out = []
    for W in sorted({k[0] for k in S}):
        cs = sorted({k[3] for k in S if k[0] == W})
        rows = sorted({(k[1], k[2]) for k in S if k[0] == W})
        lines = [f"Δz* ({est.replace('_', ' ')}, paired; pairs in brackets), W = {W}:", "",
                 "| kappa | gamma | " + " | ".join(f"c = {c:+g}" for c in cs) + " |",
                 "| --- | --- | " + " | ".join("---" for _ in cs) + " |"]
        for kappa, gamma in rows:
            cells = [_shift_cell(S.get((W, kappa, gamma, c)), est) for c in cs]
            lines.append(f"| {kappa:g} | {gamma:g} | " + " | ".join(cells) + " |")
        out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def comparisons(summary, est="crossover") -> list[dict]:
    """The shift at two points that differ in kappa only, or in W only (same gamma, c and the
    other parameter): both shifts, their difference (the second minus the first: larger
    kappa, larger W) and its standard error, the two errors combined in quadrature, and the
    difference in those errors.  Quadrature treats the two points as independent: the
    sizes are, but blocks of one W share their initial networks across kappa, a
    correlation this error leaves out (of unknown sign)."""
    S = {(s["W"], s["gamma"], s["kappa"], s["c"]): s for s in summary
         if s["c"] != 0 and np.isfinite(s[f"{est}_shift"])}
    out = []
    for (W, g, k, c), a in sorted(S.items()):
        for kind, other in (("kappa", [(W, g, k2, c) for k2 in sorted({q[2] for q in S})
                                       if k2 > k]),
                            ("W", [(W2, g, k, c) for W2 in sorted({q[0] for q in S})
                                   if W2 > W])):
            for key in other:
                b = S.get(key)
                if b is None:
                    continue
                d = b[f"{est}_shift"] - a[f"{est}_shift"]
                se = math.hypot(a[f"{est}_shift_sem"], b[f"{est}_shift_sem"])
                out.append(dict(estimator=est, varied=kind, W=W, gamma=g, kappa=k, c=c,
                                to=key[0] if kind == "W" else key[2],
                                shift_a=a[f"{est}_shift"], sem_a=a[f"{est}_shift_sem"],
                                n_a=a[f"{est}_shift_n"], shift_b=b[f"{est}_shift"],
                                sem_b=b[f"{est}_shift_sem"], n_b=b[f"{est}_shift_n"],
                                difference=d, sem=se, z=d / se if se > 0 else math.nan))
    return out


def comparisons_markdown(rows) -> str:
    """The :func:`comparisons` as markdown, one table per varied parameter."""
    lines = []
    for kind, head in (("kappa", "kappa 1e-5 -> 1e-4"), ("W", "W -> larger W")):
        sel = [r for r in rows if r["varied"] == kind]
        if not sel:
            continue
        lines += [f"| {sel[0]['estimator']}: {head} | gamma | c | Δz* (first) | Δz* (second) "
                  "| difference | in s.e. |", "| --- | --- | --- | --- | --- | --- | --- |"]
        for r in sel:
            what = (f"W = {r['W']}" if kind == "kappa" else
                    f"kappa = {r['kappa']:g}, W = {r['W']} -> {r['to']}")
            lines.append(f"| {what} | {r['gamma']:g} | {r['c']:g} | "
                         f"{r['shift_a']:+.3f} ± {r['sem_a']:.3f} ({r['n_a']:.0f}) | "
                         f"{r['shift_b']:+.3f} ± {r['sem_b']:.3f} ({r['n_b']:.0f}) | "
                         f"{r['difference']:+.3f} ± {r['sem']:.3f} | {r['z']:+.1f} |")
        lines.append("")
    return "\n".join(lines)


def size_trend(rows, min_n=3) -> list[dict]:
    """:func:`trend` in W: whether the shifts grow or shrink with the size."""
    return trend(rows, "W", min_n)


def kappa_trend(rows, min_n=3) -> list[dict]:
    """:func:`trend` in kappa at each W: whether the shifts grow or shrink with bending."""
    return trend(rows, "kappa", min_n)


def trend(rows, varied="W", min_n=3) -> list[dict]:
    """Whether the shifts grow or shrink with ``varied`` ("W" or "kappa"), over every pair of
    :func:`comparisons` rows that differ in it only (per estimator and pair of values: for W
    over both kappa, for kappa at each W), each shift from at least ``min_n`` pairs of
    realizations (a standard error from two is itself uncertain by ~70 % and would weigh the
    pair arbitrarily).  Each group also has ``varied``, ``W``, ``to`` (the larger value) and
    for kappa ``kappa`` (the smaller one).

    ``zs = sign(c) * z``: a pair's difference in combined s.e., positive when the shift is
    larger in magnitude at the larger value.  Returned per group: ``n``, ``chi2`` = sum z^2 and
    its p-value for ``n`` degrees of freedom (every difference zero), ``larger`` = how many
    pairs have the larger |shift| at the larger value (``p_larger``: two-sided sign test against
    one half), and ``mean_zs`` with the standard error
    ``1 / sqrt(n)`` it would have if the pairs were independent unit normals.  The pairs at
    one gamma share their c = 0 runs; a fluctuation of z*(0) moves ``zs`` of c < 0 and c > 0
    the opposite way, so it cancels in ``mean_zs`` rather than adding to it.

    A standard error from three or four pairs is itself uncertain, and a normal tail
    overstates how unlikely a large ``z`` is.  ``chi2_t``, ``p_t`` and ``mean_zt`` are the
    same with every ``z`` first mapped to the normal deviate of equal tail probability under
    Student's t with the Welch-Satterthwaite degrees of freedom of the two standard errors
    (``n_a - 1`` and ``n_b - 1`` each): the figures to quote when the pairs are few.
    """
    from scipy import stats

    if varied not in ("W", "kappa"):
        raise ValueError(f"varied must be 'W' or 'kappa', not {varied!r}")
    groups = {}
    for r in rows:
        if (r["varied"] != varied or not (np.isfinite(r["z"]) and r["sem"] > 0)
                or min(r["n_a"], r["n_b"]) < min_n):
            continue
        # W pairs pool both kappa; kappa pairs are kept apart by size
        first = None if varied == "W" else r["kappa"]
        groups.setdefault((r["estimator"], r["W"], first, r["to"]), []).append(r)
    out = []
    for (est, W, first, to), sel in sorted(groups.items(),
                                           key=lambda kv: (*kv[0][:2], kv[0][2] or 0.0,
                                                           kv[0][3])):
        z = np.array([r["z"] for r in sel], float)
        sgn = np.sign([r["c"] for r in sel])
        zs = sgn * z
        zt = np.array([_t_to_normal(r) for r in sel])
        larger = sum(abs(r["shift_b"]) > abs(r["shift_a"]) for r in sel)
        chi2, chi2_t = float(np.sum(z ** 2)), float(np.sum(zt ** 2))
        out.append(dict(estimator=est, varied=varied, W=W, to=to, n=len(sel), chi2=chi2,
                        **({} if first is None else dict(kappa=first)),
                        p=float(stats.chi2.sf(chi2, len(sel))), larger=int(larger),
                        mean_zs=float(zs.mean()), mean_zs_sem=1.0 / math.sqrt(len(sel)),
                        chi2_t=chi2_t, p_t=float(stats.chi2.sf(chi2_t, len(sel))),
                        mean_zt=float((sgn * zt).mean()),
                        p_larger=float(stats.binomtest(int(larger), len(sel)).pvalue)))
    return out


def _t_to_normal(r) -> float:
    """The normal deviate with the two-sided tail probability that ``r['z']`` has under
    Student's t with the Welch-Satterthwaite degrees of freedom of ``sem_a`` (from ``n_a``
    pairs) and ``sem_b`` (``n_b``); same sign as ``z``."""
    from scipy import stats

    va, vb = r["sem_a"] ** 2, r["sem_b"] ** 2
    dof = (va + vb) ** 2 / (va ** 2 / (r["n_a"] - 1) + vb ** 2 / (r["n_b"] - 1))
    tail = stats.t.sf(abs(r["z"]), dof)  # one side
    return float(math.copysign(stats.norm.isf(tail), r["z"]))


def _trend_span(t, named=False) -> str:
    """The two values a :func:`trend` group compares ("32 -> 64", "1e-05 -> 0.0001 at W =
    32"), with the parameter's name in front if ``named``."""
    W = t["varied"] == "W"
    span = (f"{t['W']} -> {t['to']}" if W else f"{t['kappa']:g} -> {t['to']:g} at W = {t['W']}")
    return f"{t['varied']} = {span}" if named else span


def trend_markdown(groups) -> str:
    """The groups of :func:`trend` (all in W or all in kappa) as a markdown table."""
    if not groups:
        return ""
    what = "W" if groups[0]["varied"] == "W" else "kappa"
    lines = [f"| estimator | {what} | pairs | chi^2 (p) | chi^2, t tails (p) | "
             rf"larger \|shift\| at the larger {what} | mean of sign(c) z | the same, t tails |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for t in groups:
        lines.append(f"| {t['estimator']} | {_trend_span(t)} | {t['n']} | "
                     f"{t['chi2']:.1f} ({t['p']:.2g}) | {t['chi2_t']:.1f} ({t['p_t']:.2g}) | "
                     f"{t['larger']} of {t['n']} (p = {t['p_larger']:.2g}) | "
                     f"{t['mean_zs']:+.2f} ± {t['mean_zs_sem']:.2f} | "
                     f"{t['mean_zt']:+.2f} ± {t['mean_zs_sem']:.2f} |")
    return "\n".join(lines) + "\n"


def write_csv(rows, path):
    cols = list(rows[0]) if rows else []
    with open(path + ".tmp", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    os.replace(path + ".tmp", path)


def read_summary_csv(path) -> list[dict]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        d = {k: float(v) if v not in ("", "nan") else math.nan for k, v in r.items()}
        for k in ("W", "n"):
            d[k] = int(d[k])
        out.append(d)
    return out


# ---------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------
def _w_style(W, W0):
    """(line style, marker face) of size W in the figures: the reference size solid."""
    return ("-", None) if W == W0 else ("--", "white")


def plot(summary, out, est="crossover") -> list[str]:
    """Six panels for one estimator: (a) Delta z* against gamma per c and W (kappa = 1e-5);
    (b, c) Delta z* against c at each strain and kappa, for the reference size (W = 32 or
    the smallest) and the next one; (d) the kappa dependence at the reference size;
    (e) the shift at the larger size against the reference size's, point by point (the
    diagonal: no size dependence); (f) z*(0) itself against gamma.  Error bars: +- 1
    standard error (of the paired differences for the shifts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quasistatic.plots import LABELS, tex_number

    S = [s for s in summary if s["c"] != 0]
    if not S:
        return []
    Ws = sorted({s["W"] for s in S})
    W0 = 32 if 32 in Ws else Ws[0]
    W1 = next((W for W in Ws if W > W0), None)
    k0 = min(s["kappa"] for s in S)
    name = {"crossover": r"$H_\mathrm{bend}/H = 1/2$", "stress_drop": "stress drop"}[est]
    fig, ax = plt.subplots(2, 3, figsize=(15.5, 9), layout="constrained")
    col = {c: plt.cm.coolwarm((c + 50) / 100) for c in CS}
    gcol = {g: f"C{i}" for i, g in enumerate(GAMMAS)}
    gmark = {0.05: "v", 0.1: "^", 0.2: "o", 0.3: "s"}
    kls = {k: ls for k, ls in zip(KAPPAS, ("-", ":"))}

    def pick(rows, by, **match):
        """The rows whose fields equal ``match``, sorted by field ``by``."""
        return sorted((s for s in rows if all(s[f] == v for f, v in match.items())),
                      key=lambda s: s[by])

    def eb(a, x, sel, key=None, **kw):
        key = key or f"{est}_shift"
        y = np.array([s[key] for s in sel])
        e = np.nan_to_num(np.array([s[f"{key}_sem"] for s in sel]))
        kw.setdefault("marker", "o")
        a.errorbar(x, y, yerr=e, capsize=3, **kw)

    # (a) Delta z* against gamma, one curve per (c, W); the larger sizes dashed, open marks
    a = ax[0, 0]
    for W in Ws:
        for c in sorted({s["c"] for s in S}):
            sel = pick(S, "gamma", W=W, kappa=k0, c=c)
            if sel:
                n = "/".join(f"{s[f'{est}_shift_n']:.0f}" for s in sel)
                # a small offset per c and W so that the error bars do not hide each other
                eb(a, [s["gamma"] + 0.003 * c / 50 + 0.004 * (W != W0) for s in sel], sel,
                   color=col.get(c, "k"), ls=_w_style(W, W0)[0], mfc=_w_style(W, W0)[1],
                   label=f"$W = {W}$, $c = {c:g}$ (pairs: {n})")
    a.set_xlabel(LABELS["gamma"])
    a.set_title(rf"(a) against the strain, $\kappa = {tex_number(k0)}$", fontsize="medium")
    # (b), (c) Delta z* against c at fixed gamma and kappa, one panel per size
    for a, W, tag in ((ax[0, 1], W0, "b"), (ax[0, 2], W1, "c")):
        a.set_title(f"({tag}) against the feedback strength" + (f", $W = {W}$" if W else ""),
                    fontsize="medium")
        a.set_xlabel(r"$c$ [$1/\mu$]")
        if W is None:
            continue
        for g in sorted({s["gamma"] for s in S}):
            for k in sorted({s["kappa"] for s in S}):
                # with c = 0 (Delta z* = 0 by definition): without it a curve of c = +-50
                # alone would be drawn straight across c = 0, off the origin
                sel = pick(summary, "c", W=W, kappa=k, gamma=g)
                if (sum(s["c"] != 0 for s in sel) > 1
                        and any(np.isfinite(s[f"{est}_shift"]) for s in sel if s["c"] != 0)):
                    eb(a, [s["c"] + (1.0 if k != k0 else 0.0) for s in sel], sel,
                       color=gcol.get(g, "k"), ls=kls.get(k, "--"), marker=gmark.get(g, "o"),
                       label=rf"$\gamma = {g:g}$, $\kappa = {tex_number(k)}$")
    # (d) kappa: Delta z* against gamma at both kappa, every c, the reference size
    a = ax[1, 0]
    for c in sorted({s["c"] for s in S}):
        for k in sorted({s["kappa"] for s in S}):
            sel = pick(S, "gamma", W=W0, kappa=k, c=c)
            if sel:
                eb(a, [s["gamma"] + (0.003 if k != k0 else 0) for s in sel], sel,
                   color=col.get(c, "k"), ls=kls.get(k, "--"),
                   mfc=None if k == k0 else "white",
                   label=rf"$c = {c:g}$, $\kappa = {tex_number(k)}$")
    a.set_xlabel(LABELS["gamma"])
    a.set_title(rf"(d) bending stiffness, $W = {W0}$", fontsize="medium")
    # (e) finite size: the larger size's shift against the reference size's
    a = ax[1, 1]
    a.set_title("(e) system size: each point one (c, gamma, kappa)", fontsize="medium")
    if W1 is not None:
        ref = {(s["gamma"], s["kappa"], s["c"]): s for s in S if s["W"] == W0}
        seen = set()
        for s1 in S:
            g, k, c = s1["gamma"], s1["kappa"], s1["c"]
            s0 = ref.get((g, k, c))
            if s1["W"] != W1 or s0 is None:
                continue
            seen.add(g)
            a.errorbar(s0[f"{est}_shift"], s1[f"{est}_shift"],
                       xerr=np.nan_to_num(s0[f"{est}_shift_sem"]),
                       yerr=np.nan_to_num(s1[f"{est}_shift_sem"]), capsize=2,
                       marker=gmark.get(g, "o"), color=col.get(c, "k"), ls="none",
                       mfc=None if k == k0 else "white")
        for g in sorted(seen):  # the legend names the strains only (colour: c)
            a.plot([], [], marker=gmark.get(g, "o"), color="0.4", ls="none",
                   label=rf"$\gamma = {g:g}$")
        lim = [min(a.get_xlim()[0], a.get_ylim()[0]), max(a.get_xlim()[1], a.get_ylim()[1])]
        a.plot(lim, lim, color="0.5", lw=0.8, zorder=0)
        a.axhline(0, color="k", lw=0.5)
        a.axvline(0, color="k", lw=0.5)
        a.set_xlabel(rf"$\Delta z^*$ at $W = {W0}$")
        a.set_ylabel(rf"$\Delta z^*$ at $W = {W1}$")
        a.text(0.97, 0.03, "colour: c; open: $\\kappa = 10^{-4}$", ha="right", va="bottom",
               transform=a.transAxes, fontsize="small")
    else:
        a.text(0.5, 0.5, "one size only", ha="center", va="center", transform=a.transAxes)
    # (f) the reference transition z*(0) against gamma, per size and kappa
    a = ax[1, 2]
    Z = [s for s in summary if s["c"] == 0]
    for W in Ws:
        for k in sorted({s["kappa"] for s in Z}):
            sel = pick(Z, "gamma", W=W, kappa=k)
            if sel:
                eb(a, [s["gamma"] + 0.004 * (W != W0) for s in sel], sel, key=est,
                   color="k" if k == k0 else "0.5", ls=_w_style(W, W0)[0],
                   mfc=_w_style(W, W0)[1],
                   label=rf"$W = {W}$, $\kappa = {tex_number(k)}$")
    a.set_xlabel(LABELS["gamma"])
    a.set_ylabel(r"$z^*(c = 0)$")
    a.set_title("(f) the reference: z* at c = 0", fontsize="medium")
    for a in (ax[0, 0], ax[0, 1], ax[0, 2], ax[1, 0]):  # the panels of Delta z* itself
        a.axhline(0, color="k", lw=0.5)
        a.set_ylabel(r"$\Delta z^* = z^*(c) - z^*(0)$")
    for a in ax.flat:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize="x-small", ncol=2 if len(a.get_legend_handles_labels()[0]) > 6
                     else 1)
    fig.suptitle(f"feedback shift of the transition, z* by {name}; "
                 r"mean $\pm$ 1 s.e. (of paired differences for the shifts) over realizations",
                 fontsize="medium")
    path = os.path.join(out, f"feedback_shift_{est}.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------
def plan(a) -> list[dict]:
    """The blocks of this call, in order of priority (kappa = 1e-5 first, then gamma =
    0.2, 0.3, 0.1, 0.05; the smallest W first)."""
    Ws = a.W or ([32] + ([64] if a.scale >= 2 else []) + ([128] if a.scale >= 4 else []))
    gammas = a.gamma or [0.2, 0.3, 0.1, 0.05]
    kappas = a.kappa or list(KAPPAS)
    cs = sorted(set([0.0] + list(a.c or CS)))
    specs = []
    for W in sorted(Ws):
        for k in kappas:
            for g in gammas:
                n = a.seeds if a.seeds else max(1, int(round(SEEDS.get(g, 3) * a.scale)))
                for z0 in a.z0 or [None]:
                    specs.append(block_spec(W, g, k, cs, n, z0=z0, z_min=a.z_min))
    return specs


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
            for f in plot(main_z0(summ), a.out, e) + plot_z0(summ, a.out, e):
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
        files += plot(summ, a.out, e) + plot_z0(summ_all, a.out, e)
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
