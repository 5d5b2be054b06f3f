"""The feedback-shift study's reduction: finished runs -> one row per realization (z* by each
estimator) -> points (z* and the paired shift Delta z*, mean +- s.e.) -> the tables of
docs/validation.md (the grid, the comparisons in W and kappa, the z0 scan).  No figures
(``feedback_plots.py``) and no runs (``feedback_shift.py``)."""
from __future__ import annotations

import csv
import functools
import glob
import json
import math
import os

import numpy as np

from feedback_spec import ESTIMATORS, window
from quasistatic.io import read_run
from quasistatic.lattice import triangular_lattice
from quasistatic.sweep import load_sweep, run_status
from quasistatic.transition import mean_sem, transition_z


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


def fixed_starts(summary) -> dict:
    """{(W, kappa, z0): {gamma: {c: point}}} for every start z0 run at two or more strains
    (the points of ``summary`` at that start): the shift against strain at a fixed start,
    which the grid (each strain from its own window's start) does not give.  A fixed z0 is
    not a fixed head start z0 - z*(0): z*(0) falls with strain, so the head start grows
    with it (the c = 0 row of :func:`fixed_start_markdown` gives z*(0))."""
    by = {}
    for s in summary:
        by.setdefault((s["W"], s["kappa"], s["z0"]), {}).setdefault(s["gamma"], {})[s["c"]] = s
    return {k: v for k, v in sorted(by.items()) if len(v) >= 2}


def fixed_start_markdown(summary, est="crossover") -> str:
    """Per (W, kappa) with a start run at two or more strains: a table with a row per such
    start z0 and c (c = 0: z*(0), mean ± s.e. (runs); c != 0: the paired shift as in
    :func:`shift_grid_markdown`, a cell with runs that stopped before their z* marked as
    censored) and a column per strain; "" without one."""
    fs = fixed_starts(summary)
    out = []
    for (W, k) in sorted({(W, k) for (W, k, _) in fs}):
        starts = sorted(z0 for (W_, k_, z0) in fs if (W_, k_) == (W, k))
        gammas = sorted({g for z0 in starts for g in fs[(W, k, z0)]})
        lines = [f"The shift against strain at a fixed start ({est.replace('_', ' ')}), "
                 f"W = {W}, kappa = {k:g}:", "",
                 "| z0 | c | " + " | ".join(f"gamma = {g:g}" for g in gammas) + " |",
                 "| --- | --- | " + " | ".join("---" for _ in gammas) + " |"]
        for z0 in starts:
            pts = fs[(W, k, z0)]
            x0 = start_z(W, z0)
            label = f"{z0:g}" if x0 == z0 else f"{z0:g} (starts at {x0:.3f})"
            for c in sorted({c for g in pts for c in pts[g]}):
                cells = []
                for g in gammas:
                    s = pts.get(g, {}).get(c)
                    if s is None:
                        cells.append("")
                    elif c == 0:
                        cells.append("-" if not np.isfinite(s[est]) else
                                     f"z* = {s[est]:.3f} ± {s[est + '_sem']:.3f} "
                                     f"({int(s[est + '_n'])})")
                    else:
                        t = _shift_cell(s, est)
                        if t != "-" and s[f"{est}_n"] < s["n"]:
                            t += f"; {s['n'] - s[f'{est}_n']} of {s['n']} runs censored"
                        cells.append(t)
                lines.append(f"| {label} | {c:+g} | " + " | ".join(cells) + " |")
        out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def head_start(summary, est="crossover") -> list[dict]:
    """Every point c != 0 with its c = 0 partner (same W, gamma, kappa, z0): the head start
    ``h = start_z(W, z0) - z*(0)`` (its s.e. that of z*(0)), the shift, and the shift per
    unit strain and head start ``A = Delta z* / (gamma h)`` with its s.e. (the relative
    errors of Delta z* and h in quadrature).  A z0 scan at several strains asks whether A
    depends on gamma at a given h (the grid's strains start at their own h).  Rows: W,
    gamma, kappa, z0, c, h, h_sem, shift, shift_sem, pairs, A, A_sem, censored (some runs
    stopped before their z*: the shift biased towards 0)."""
    ref = {(s["W"], s["gamma"], s["kappa"], s["z0"]): s for s in summary if s["c"] == 0}
    out = []
    for s in summary:
        s0 = ref.get((s["W"], s["gamma"], s["kappa"], s["z0"]))
        if s["c"] == 0 or s0 is None or not np.isfinite(s0[est]):
            continue
        h, he = start_z(s["W"], s["z0"]) - s0[est], s0[f"{est}_sem"]
        d, de = s[f"{est}_shift"], s[f"{est}_shift_sem"]
        A = d / (s["gamma"] * h) if h > 0 else math.nan
        Ae = abs(A) * math.hypot(de / d, he / h) if np.isfinite(A) and d != 0 else math.nan
        out.append(dict(W=s["W"], gamma=s["gamma"], kappa=s["kappa"], z0=s["z0"], c=s["c"],
                        h=h, h_sem=he, shift=d, shift_sem=de,
                        pairs=int(s[f"{est}_shift_n"]), A=A, A_sem=Ae,
                        censored=bool(s[f"{est}_n"] < s["n"])))
    out.sort(key=lambda r: (r["W"], r["kappa"], r["c"], r["h"]))
    return out


def _pm(v, e, fmt) -> str:
    """"v ± e" in format ``fmt`` (the error with as many decimals, unsigned); "v" without
    an error, "-" without a value."""
    if not np.isfinite(v):
        return "-"
    efmt = fmt.lstrip("+")
    return f"{v:{fmt}}" + (f" ± {e:{efmt}}" if np.isfinite(e) else "")


def head_start_markdown(summary, est="crossover") -> str:
    """:func:`head_start` as one table per (W, kappa) that has a z0 scan (:func:`z0_scan`):
    a row per point, by c and then h; "" without a scan."""
    scanned = {(r["W"], r["kappa"]) for r in z0_scan(summary, est)}
    rows = [r for r in head_start(summary, est) if (r["W"], r["kappa"]) in scanned]
    out = []
    for (W, k) in sorted({(r["W"], r["kappa"]) for r in rows}):
        lines = [f"The shift per unit strain and head start ({est.replace('_', ' ')}), "
                 f"W = {W}, kappa = {k:g} (h = z0 - z*(0), A = Δz* / (gamma h)):", "",
                 "| c | gamma | z0 | h | Δz* | A |", "| --- | --- | --- | --- | --- | --- |"]
        for r in (r for r in rows if (r["W"], r["kappa"]) == (W, k)):
            cen = "; censored" if r["censored"] else ""
            lines.append(f"| {r['c']:+g} | {r['gamma']:g} | {r['z0']:g} | "
                         f"{_pm(r['h'], r['h_sem'], '.3f')} | "
                         f"{_pm(r['shift'], r['shift_sem'], '+.3f')} ({r['pairs']}){cen} | "
                         f"{_pm(r['A'], r['A_sem'], '+.2f')} |")
        out.append("\n".join(lines) + "\n")
    return "\n".join(out)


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
