"""What a severing run costs, end to end: full runs z 3.6 -> 2.4 and the distribution of the
per-event cost (issue 10, item 1).

    python validation/bench_severing.py                        # W = 32 and 64, c = -50, 0, +50
    python validation/bench_severing.py --W 128 --c -50 --max-events 300
    python validation/bench_severing.py --W 32 --c 0 --csv out.csv --append
    python validation/bench_severing.py --W 32 --c -50 --local-first 0 8   # with and without
    python validation/bench_severing.py --W 32 --c -50 --per-event ev.csv --by-z  # cost by z
    python validation/bench_severing.py --W 32 --c -50 50 --event-ftol 0 2e-5   # exact / loose

Scene: z0 = 3.6 -> z_min = 2.4, gamma = 0.2, kappa = 1e-5, seed 1, ftol = 1e-10 (the package's
defaults otherwise); c = 0 relaxes at 100 records (every 0.012 in z), c != 0 after every
event (with ``--event-ftol`` > 0: to max |f| <= event_ftol between the same 100 records).  Every run is timed end to end (network generation, cold start, all events, HDF5
record); nothing is extrapolated, except that ``--max-events`` cuts a run short and is then
reported as such.  Per relaxation (the cold start excluded) it reports the distribution of
wall time, Newton/LM steps and factorisations (median, p90, p99, max, mean), and the share of
the run's relaxation time spent in its slowest 10 % of events: a run costs the mean event,
and the mean is set by the tail.  With several W the cost exponents in the number of nodes
(mean event, full run) are printed, from this one run.  Times depend on the machine's load;
ratios between cases of one run are comparable, and the CPU time of the process (``cpu_s``,
single-threaded) is reported beside the wall time because it is far less sensitive to other
processes on the machine.
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time

import numpy as np

import quasistatic as qs
import quasistatic.local as local
import quasistatic.severing as severing
import quasistatic.solvers as solvers
from quasistatic.transition import first_crossing


class _Recorder:
    """Wraps ``quasistatic.solvers.relax`` (and ``quasistatic.local.relax_local_first``,
    which calls it twice: the calls inside it are not counted separately) to log every
    relaxation's wall and CPU time, steps and factorisations (global phase; the local
    phase's own steps, factorisations and wall time beside them).  Each row also carries
    the event the severing loop was relaxing (``severing._Runner.relax`` is wrapped to tag
    it), so that the relax calls of one event -- a continuation retry makes two -- can be
    summed to that event's cost (:func:`per_event_rows`)."""

    def __init__(self):
        self.rows = []
        self.events = []  # the event of each row (-1: a call outside the severing loop)
        self._orig = solvers.relax
        self._orig_local = local.relax_local_first
        self._orig_runner = severing._Runner.relax

    def __enter__(self):
        depth = [0]
        current = [-1]
        orig_runner = self._orig_runner

        def runner_relax(runner, *a, **k):
            current[0] = runner.event
            try:
                return orig_runner(runner, *a, **k)
            finally:
                current[0] = -1

        def wrap(fn):
            def recorded(*a, **k):
                if depth[0]:
                    return fn(*a, **k)
                depth[0] += 1
                try:
                    t0, c0 = time.perf_counter(), time.process_time()
                    r = fn(*a, **k)
                    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                finally:
                    depth[0] -= 1
                loc = r.get("local") or {}
                self.rows.append((wall, int(r.nit), int(r.n_setups), bool(r.success), cpu,
                                  loc.get("nit", 0), loc.get("n_setups", 0),
                                  loc.get("time", 0.0)))
                self.events.append(current[0])
                return r
            return recorded

        solvers.relax = wrap(self._orig)
        local.relax_local_first = wrap(self._orig_local)
        severing._Runner.relax = runner_relax
        return self

    def __exit__(self, *exc):
        solvers.relax = self._orig
        local.relax_local_first = self._orig_local
        severing._Runner.relax = self._orig_runner


def _dist(v):
    v = np.asarray(v, float)
    if len(v) == 0:
        return dict(median=np.nan, p90=np.nan, p99=np.nan, max=np.nan, mean=np.nan)
    return dict(median=float(np.median(v)), p90=float(np.percentile(v, 90)),
                p99=float(np.percentile(v, 99)), max=float(v.max()), mean=float(v.mean()))


#: z bands of the cost-by-z table (``--by-z``): rigid, transition, floppy, far below
Z_BANDS = ((3.3, 3.7), (3.1, 3.3), (2.9, 3.1), (2.7, 2.9), (0.0, 2.7))


def per_event_rows(r):
    """One dict per relaxed event of a case (the cold start excluded): event, whether it is a
    record, z, sigma_xy, H_total, the number of relax calls (2 when a continuation retry
    followed a failed relaxation), and their summed steps, factorisations, wall and CPU s.
    sigma_xy and H_total are NaN for the loose events of ``event_ftol`` (not recorded)."""
    ev, warm, tags = r["_records"], r["_warm"], r["_events"]
    out = []
    for e in np.unique(tags[tags > 0]):
        m = tags == e
        w = warm[m]
        row = ev[e]
        out.append(dict(W=r["W"], c=r["c"], local_first=r["local_first"],
                        event_ftol=r["event_ftol"], event=int(e), record=int(row["relaxed"]),
                        z=float(row["z"]), sigma_xy=float(row["sigma_xy"]),
                        H_total=float(row["H_total"]), calls=int(m.sum()),
                        steps=int(w[:, 1].sum()), factorisations=int(w[:, 2].sum()),
                        wall_s=float(w[:, 0].sum()), cpu_s=float(w[:, 4].sum())))
    return out


def by_z_table(rows):
    """Lines of the cost-by-z table of one case's :func:`per_event_rows`."""
    cpu = np.array([r["cpu_s"] for r in rows])
    z = np.array([r["z"] for r in rows])
    st = np.array([r["steps"] for r in rows])
    s = np.array([r["sigma_xy"] for r in rows])
    lines = [f"{'z band':>12} {'events':>6} {'CPU s':>7} {'share':>6} {'steps mean':>10} "
             f"{'|sigma_xy| median':>17}"]
    for lo, hi in Z_BANDS:
        m = (z > lo) & (z <= hi)
        if not m.any():
            continue
        lines.append(f"({lo:.1f}, {hi:.1f}] {m.sum():>6} {cpu[m].sum():>7.1f} "
                     f"{100 * cpu[m].sum() / cpu.sum():>5.1f}% {st[m].mean():>10.1f} "
                     f"{np.nanmedian(np.abs(s[m])) if np.isfinite(s[m]).any() else np.nan:>17.1e}")
    return lines


def scene(W, c, max_events=0, seed=1, local_first=0, event_ftol=0.0, threads=1, event_check=1):
    """The ``sever`` keyword arguments of the bench scene (module docstring); also used by
    ``step_budget.py``."""
    kw = dict(W=W, z0=3.6, gamma=0.2, kappa=1e-5, c=c, z_min=2.4, seed=seed, on_fail="flag",
              local_first=local_first, event_ftol=event_ftol if c != 0 else 0.0,
              threads=threads)
    if kw["event_ftol"] > 0:
        kw["event_check"] = event_check
    if c == 0 or kw["event_ftol"] > 0:
        kw["record_dz"] = (3.6 - 2.4) / 100
    if max_events:
        kw["max_events"] = max_events
    return kw


def run_case(W, c, max_events, tmp, seed=1, local_first=0, event_ftol=0.0, threads=1,
             event_check=1):
    out = os.path.join(tmp, f"bench_W{W}_c{c:g}_R{local_first}_rt{event_ftol:g}_th{threads}"
                            f"_ec{event_check}.h5")
    kw = scene(W, c, max_events, seed, local_first, event_ftol, threads, event_check)
    with _Recorder() as rec:
        t0, c0 = time.perf_counter(), time.process_time()
        res = qs.sever(**kw, out=out, progress=False)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ev = res.records
    rows = rec.rows
    # the first relaxation is the cold start (affine state); a warm event that retries by
    # continuation makes two relax calls, counted here as two relaxations
    cold = rows[0][0] if rows else np.nan
    warm = np.array(rows[1:], dtype=float).reshape(-1, 8)
    tags = np.asarray(rec.events[1:], dtype=np.int64)
    t, nit, nset, tcpu = warm[:, 0], warm[:, 1], warm[:, 2], warm[:, 4]
    lnit, lset, lt = warm[:, 5], warm[:, 6], warm[:, 7]
    rel = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
    zstar = first_crossing(rel["z"], rel["bend_fraction"], 0.5, direction=-1)
    s = np.sort(t)[::-1]
    top = s[: max(1, len(s) // 10)].sum() / s.sum() if len(s) else np.nan
    unconv = int(np.sum((ev["relaxed"] == 1) & (ev["converged"] == 0)))
    return dict(W=W, c=c, local_first=local_first, event_ftol=kw["event_ftol"], threads=threads,
                event_check=kw.get("event_check", 1),
                events=len(ev) - 1, relaxations=len(t), wall_s=wall, cpu_s=cpu,
                cold_s=cold,
                relax_s=float(t.sum()), relax_cpu_s=float(tcpu.sum()),
                prune_s=float(np.nansum(ev["prune_time"])), finished=res.stop_reason.startswith("z <=")
                or res.stop_reason.startswith("nothing"), stop=res.stop_reason,
                z_end=float(ev["z"][-1]), unconverged=unconv, top10_share=float(top),
                **{f"t_{k}": v for k, v in _dist(t).items()},
                **{f"steps_{k}": v for k, v in _dist(nit).items()},
                **{f"fact_{k}": v for k, v in _dist(nset).items()},
                **{f"cpu_{k}": v for k, v in _dist(tcpu).items()},
                local_steps=float(lnit.sum()), local_fact=float(lset.sum()),
                local_wall_s=float(lt.sum()), z_star=zstar,
                H_end=float(rel["H_total"][-1]) if len(rel) else np.nan,
                n_nodes=int(res.network.lattice.n_nodes), _records=ev, _warm=warm, _events=tags)


def runs_variant(c, event_ftol, event_check, first_ftol, first_check) -> bool:
    """Whether a (c, event_ftol, event_check) variant is run: event_ftol and event_check do
    nothing at c = 0 (only the first variant runs there), and event_check applies to loose
    events only (one exact run, with the first event_check listed)."""
    if c == 0:
        return (event_ftol, event_check) == (first_ftol, first_check)
    return bool(event_ftol) or event_check == first_check


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 0.0, 50.0])
    ap.add_argument("--max-events", type=int, default=0,
                    help="stop each run after this many events (0: run to z = 2.4)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--csv", help="write (or with --append, add) the results to this CSV")
    ap.add_argument("--append", action="store_true")
    ap.add_argument("--per-event", metavar="CSV",
                    help="write one row per warm relaxation (event, z, sigma_xy, steps, "
                         "factorisations, CPU s) of every case to this CSV")
    ap.add_argument("--by-z", action="store_true",
                    help="print each case's cost by z band (rigid, transition, floppy)")
    ap.add_argument("--local-first", type=int, nargs="+", default=[0],
                    help="SeverParams.local_first values (0: off, the default; R >= 1: relax "
                         "the cut's R-neighbourhood first); each runs the same cases, ratios "
                         "against the first value are printed")
    ap.add_argument("--event-ftol", type=float, nargs="+", default=[0.0],
                    help="SeverParams.event_ftol values (0: every event relaxed to ftol, the "
                         "default; > 0: events between the 100 records relaxed to that max "
                         "|force|); ratios against the first value are printed")
    ap.add_argument("--threads", type=int, nargs="+", default=[1], choices=[1, 2],
                    help="SeverParams.threads values (1: the default; 2: the factorisations "
                         "and solves on two threads, for an otherwise idle machine: the wall "
                         "time is the measure then, not the CPU time)")
    ap.add_argument("--event-check", type=int, nargs="+", default=[1], choices=[1, 0],
                    help="SeverParams.event_check values with event_ftol > 0 (1: the default, "
                         "loose events end at a certified minimum; 0: at max |force| <= "
                         "event_ftol, untested)")
    a = ap.parse_args(argv)
    variants = [(R, rt, th, ec) for R in a.local_first for rt in a.event_ftol
                for th in a.threads for ec in a.event_check]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for W in a.W:
            for c in a.c:
                for R, rt, th, ec in variants:
                    if not runs_variant(c, rt, ec, a.event_ftol[0], a.event_check[0]):
                        continue
                    r = run_case(W, c, a.max_events, tmp, seed=a.seed, local_first=R,
                                 event_ftol=rt, threads=th, event_check=ec)
                    ev_rows = per_event_rows(r)
                    del r["_records"], r["_warm"], r["_events"]
                    rows.append(r)
                    if a.per_event:
                        new = len(rows) == 1
                        with open(a.per_event, "w" if new else "a", newline="") as f:
                            w = csv.DictWriter(f, fieldnames=list(ev_rows[0]) if ev_rows
                                               else ["W"])
                            if new:
                                w.writeheader()
                            w.writerows(ev_rows)
                    if a.by_z:
                        print("\n".join(by_z_table(ev_rows)), flush=True)
                    print(f"W={W} c={c:g} local_first={R} event_ftol={rt:g} threads={th} "
                          f"event_check={r['event_check']}: "
                          f"{r['events']} events, "
                          f"{r['relaxations']} relaxations, {r['wall_s']:.1f} s end to end, "
                          f"{r['cpu_s']:.1f} s CPU, of which warm relaxations "
                          f"{r['relax_cpu_s']:.1f} s; pruning {r['prune_s']:.1f} s wall "
                          f"({r['stop']})", flush=True)
                    if a.csv:
                        new = not (a.append or rows[:-1]) or not os.path.exists(a.csv)
                        with open(a.csv, "w" if new else "a", newline="") as f:
                            w = csv.DictWriter(f, fieldnames=list(r))
                            if new:
                                w.writeheader()
                            w.writerow(r)
    print(f"\n{'W':>4} {'c':>5} {'events':>6} {'wall s':>8} {'cpu s':>7} {'cold s':>7} | per relaxation: "
          f"{'t med':>6} {'p90':>6} {'p99':>6} {'max':>6} {'mean':>6} | steps med/p90/p99/max "
          f"| fact. med/p90/p99/max | top10%")
    for r in rows:
        print(f"{r['W']:>4} {r['c']:>5.0f} {r['events']:>6} {r['wall_s']:>8.1f} {r['cpu_s']:>7.1f} {r['cold_s']:>7.1f} |"
              f"                 {r['t_median']:>6.3f} {r['t_p90']:>6.3f} {r['t_p99']:>6.3f} "
              f"{r['t_max']:>6.2f} {r['t_mean']:>6.3f} | {r['steps_median']:.0f}/"
              f"{r['steps_p90']:.0f}/{r['steps_p99']:.0f}/{r['steps_max']:.0f} | "
              f"{r['fact_median']:.0f}/{r['fact_p90']:.0f}/{r['fact_p99']:.0f}/"
              f"{r['fact_max']:.0f} | {100 * r['top10_share']:.0f} %"
              + ("" if r["finished"] else f"  (cut short: {r['stop']})"))
    if len(variants) > 1:
        R0, rt0, th0, ec0 = variants[0]
        print(f"\nvariants (ratios against local_first={R0}, event_ftol={rt0:g}, threads={th0}, "
              f"event_check={ec0}, same run; with two threads the wall time is the measure):")
        print(f"{'W':>4} {'c':>5} {'R':>3} {'event_ftol':>8} {'th':>2} {'ec':>2} | CPU s, ratio | wall s, "
              f"ratio | wall per step ms | CPU per relaxation med/p90/max/mean | global steps "
              f"sum, fact. sum | local steps, fact., wall s | z* crossover")
        for r in rows:
            b = next(x for x in rows if x["W"] == r["W"] and x["c"] == r["c"]
                     and x["local_first"] == R0 and x["event_ftol"] == (rt0 if r["c"] else 0)
                     and x["threads"] == th0
                     and x["event_check"] == (ec0 if r["c"] and rt0 else 1))
            steps = r["steps_mean"] * r["relaxations"]
            print(f"{r['W']:>4} {r['c']:>5.0f} {r['local_first']:>3} {r['event_ftol']:>8g} "
                  f"{r['threads']:>2} {r['event_check']:>2} | {r['cpu_s']:7.1f} {r['cpu_s'] / b['cpu_s']:5.2f} | "
                  f"{r['wall_s']:7.1f} {r['wall_s'] / b['wall_s']:5.2f} | "
                  f"{1e3 * r['relax_s'] / max(steps, 1):6.2f} | "
                  f"{r['cpu_median']:.3f}/{r['cpu_p90']:.3f}/"
                  f"{r['cpu_max']:.2f}/{r['cpu_mean']:.3f} | "
                  f"{steps:.0f}, "
                  f"{r['fact_mean'] * r['relaxations']:.0f} | {r['local_steps']:.0f}, "
                  f"{r['local_fact']:.0f}, {r['local_wall_s']:.1f} | {r['z_star']:.4f}"
                  f" (diff {r['z_star'] - b['z_star']:+.4f})")
    by = {}
    for r in rows:
        if (r["local_first"], r["event_ftol"], r["threads"], r["event_check"]) != (
                variants[0][0], variants[0][1] if r["c"] else 0, variants[0][2],
                variants[0][3] if r["c"] and variants[0][1] else 1):
            continue
        by.setdefault(r["c"], []).append(r)
    for c, rs in by.items():
        rs = sorted(rs, key=lambda r: r["n_nodes"])
        for r0, r1 in zip(rs, rs[1:]):
            ln = np.log(r1["n_nodes"] / r0["n_nodes"])
            e_ev = np.log(r1["t_mean"] / r0["t_mean"]) / ln
            msg = f"c={c:g}: W {r0['W']} -> {r1['W']}: mean event ~ N^{e_ev:.2f}"
            if r0["finished"] and r1["finished"]:
                msg += f", full run ~ N^{np.log(r1['wall_s'] / r0['wall_s']) / ln:.2f}"
            print(msg)
    print("goals (issue 10): W=64 c=-50 and c=+50 full runs <= 300 s, c=0 (100 records) <= 60 s; "
          "W=128 c=-50 full run <= 3600 s")


if __name__ == "__main__":
    main()
