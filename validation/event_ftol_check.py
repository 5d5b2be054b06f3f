"""What ``event_ftol`` does to the kinetics: paired severing runs, and the rates' error.

    python validation/event_ftol_check.py                       # W = 32, gamma 0.2, c = -50, +50, 4 seeds
    python validation/event_ftol_check.py --W 16 --seeds 12 --event-ftol 2e-5 2e-4
    python validation/event_ftol_check.py --W 64 --c -50 --sample-errors 3 --max-events 300

Paired runs (default): each realization (seed) is run with ``event_ftol = 0`` (every event
relaxed to ftol and recorded) and with each given ``event_ftol`` (events between records
relaxed only to that max |force|), in the study's window (``validation/feedback_shift.py``: at
gamma = 0.2, z0 = 3.9 -> z_min = 2.9, stop at sigma_xy < 8e-6, records every 0.01 in z).  The
exact run is reduced on the same record events as the loose one.  Per pair it prints z* by
the energy crossover (H_bend/H = 1/2) and by the stress drop, the event at which the two paths
first sever different bonds, and the CPU time; per c the mean paired difference with its
standard error, and the CPU ratio (same run).  Both variants draw from the same random
stream, so the paths agree until the rates' error moves one draw across a boundary between
two bonds; after that they are two realizations, and z* differs by the realization scatter.

``--sample-errors K``: one run with the first ``event_ftol``; every K-th loosely relaxed state
is relaxed on to ftol (a copy; the run goes on from the loose state) and the rates of the two
states are compared: max_b |c (tau_b - tau_b')| (the error of the largest exponent) and the
total-variation distance between the two selection distributions, 1/2 sum_b |p_b - p_b'| --
the probability that a coupled draw severs another bond, which is what the kinetics feels.
"""
from __future__ import annotations

import argparse
import csv
import time

import numpy as np

import quasistatic as qs
import quasistatic.severing as sv
from feedback_spec import WINDOW  # the study's windows: (z0, z_min, sigma_min) per strain
from quasistatic.severing import EVENT_FTOL_MAX, SeverParams, log_rates
from quasistatic.solvers import relax
from quasistatic.transition import first_crossing, mean_sem, stress_drop


def zstar(ev) -> tuple[float, float]:
    r = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
    return (first_crossing(r["z"], r["bend_fraction"], 0.5, direction=-1),
            stress_drop(r["z"], r["sigma_xy"]))


def one(W, gamma, kappa, c, seed, event_ftol, record_dz=0.01, event_check=1):
    z0, z_min, sigma_min = WINDOW[gamma]
    t0 = time.process_time()
    res = qs.sever(W=W, z0=z0, z_min=z_min, sigma_min=sigma_min, gamma=gamma, kappa=kappa,
                   c=c, seed=seed, on_fail="flag", record_dz=record_dz, event_ftol=event_ftol,
                   event_check=event_check if event_ftol else 1, progress=False)
    return res.records, time.process_time() - t0


def _write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _tv(t1, t2, c):
    """Total-variation distance between the selection distributions of two tension sets."""
    l1, l2 = log_rates(t1, c), log_rates(t2, c)
    p1, p2 = np.exp(l1 - l1.max()), np.exp(l2 - l2.max())
    return 0.5 * float(np.abs(p1 / p1.sum() - p2 / p2.sum()).sum())


def sample_errors(a):
    c, f_ev, K = a.c[0], a.event_ftol[0], a.sample_errors
    orig = sv._Runner.relax
    rows = []

    def sampled(self, cold=False, loose=False):
        obs = orig(self, cold, loose)
        if loose and self.event % K == 0:
            m, x = self.model, self.net.x.ravel().copy()
            full = relax(m, x, ftol=self.p.ftol)
            t0, t1 = m.tensions(x), m.tensions(full.x)
            rows.append(dict(W=a.W, c=c, event_ftol=f_ev, event_check=a.event_check,
                             event=self.event, z=self.net.z,
                             max_c_dtau=abs(c) * float(np.abs(t1 - t0).max()),
                             tv=_tv(t0, t1, c), max_dx=float(np.abs(full.x - x).max()),
                             nit_loose=int(obs["nit"]), nit_on=int(full.nit)))
            r = rows[-1]
            print(f"event {r['event']:5d} z {r['z']:.3f}: max |c dtau| {r['max_c_dtau']:.2e}, "
                  f"TV {r['tv']:.2e}, max |dx| {r['max_dx']:.2e} l0, steps on to ftol "
                  f"{r['nit_on']}", flush=True)
        return obs

    sv._Runner.relax = sampled
    try:
        qs.sever(W=a.W, z0=3.6, z_min=2.4, gamma=0.2, kappa=a.kappa, c=c, seed=1,
                 on_fail="flag", record_dz=0.012, event_ftol=f_ev, max_events=a.max_events,
                 event_check=a.event_check, progress=False)
    finally:
        sv._Runner.relax = orig
    if not rows:
        print("no loose state sampled")
        return 1
    e = np.array([r["max_c_dtau"] for r in rows])
    tv = np.array([r["tv"] for r in rows])
    print(f"\nW={a.W} c={c:g} event_ftol={f_ev:g} event_check={a.event_check}: "
          f"{len(rows)} states; max |c dtau|: median "
          f"{np.median(e):.2e}, max {e.max():.2e} (|c| event_ftol = {abs(c) * f_ev:.2e}); "
          f"TV: median {np.median(tv):.2e}, max {tv.max():.2e}, sum {tv.sum():.2e} "
          f"(over the sampled states; x{K} for all events)")
    if a.csv:
        _write_csv(a.csv, rows)
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--gamma", type=float, default=0.2, choices=sorted(WINDOW))
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 50.0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--event-ftol", type=float, nargs="+", default=[2e-5])
    ap.add_argument("--csv", help="write one row per run (or sampled state) to this CSV")
    ap.add_argument("--sample-errors", type=int, default=0, metavar="K",
                    help="instead: one run of the bench's scene (z 3.6 -> 2.4, seed 1) with the "
                         "first --event-ftol and the first --c; every K-th loose state compared "
                         "with its relaxation to ftol")
    ap.add_argument("--max-events", type=int, default=300, help="with --sample-errors")
    ap.add_argument("--event-check", type=int, default=1, choices=[1, 0],
                    help="SeverParams.event_check of the loose runs (1: the default, loose "
                         "events end at a certified minimum; 0: untested)")
    a = ap.parse_args(argv)
    if a.sample_errors:
        return sample_errors(a)
    if any(c == 0 for c in a.c):
        ap.error("--c: event_ftol changes nothing at c = 0")
    ftol = SeverParams().ftol
    for f in a.event_ftol:  # checked here: the exact run of each pair comes first
        if not ftol <= f <= EVENT_FTOL_MAX:
            ap.error(f"--event-ftol must lie in [ftol = {ftol:g}, {EVENT_FTOL_MAX:g}], got {f}")
    rows = []
    for c in a.c:
        for s in range(a.seeds):
            seed = 1000 + s
            ex, t_ex = one(a.W, a.gamma, a.kappa, c, seed, 0.0)
            for rt in a.event_ftol:
                ev, t = one(a.W, a.gamma, a.kappa, c, seed, rt, event_check=a.event_check)
                # the exact run reduced on the records of the event-ftolerant one
                n = min(len(ex), len(ev))
                diff = np.flatnonzero(ex["severed"][:n] != ev["severed"][:n])
                first = int(diff[0]) if len(diff) else -1
                on = ex[np.isin(ex["event"], ev["event"][ev["relaxed"] == 1])]
                zc_e, zd_e = zstar(on)
                zc_all, _ = zstar(ex)  # on all of the exact run's rows, for reference
                zc_r, zd_r = zstar(ev)
                rows.append(dict(W=a.W, gamma=a.gamma, kappa=a.kappa, c=c, seed=seed,
                                 event_ftol=rt, event_check=a.event_check,
                                 events_exact=len(ex) - 1, events=len(ev) - 1,
                                 first_different_event=first,
                                 crossover_exact=zc_e, crossover=zc_r,
                                 crossover_exact_all_rows=zc_all,
                                 stress_drop_exact=zd_e, stress_drop=zd_r,
                                 cpu_exact_s=t_ex, cpu_s=t,
                                 unconverged=int(np.sum((ev["relaxed"] == 1)
                                                        & (ev["converged"] == 0)))))
                print(f"c={c:+g} seed={seed} event_ftol={rt:g}: z*(cross) {zc_e:.4f} -> {zc_r:.4f}, "
                      f"z*(drop) {zd_e:.4f} -> {zd_r:.4f}; paths part at event {first} of "
                      f"{len(ev) - 1}; CPU {t_ex:.1f} -> {t:.1f} s", flush=True)
    print("\n(n: pairs with both z* finite; a run whose window ends before its transition has "
          "none)")
    print(f"{'c':>5} {'event_ftol':>8} {'n':>2} | {'crossover: loose - exact':>24} | "
          f"{'stress drop: loose - exact':>26} | CPU ratio (sum)")
    for c in a.c:
        for rt in a.event_ftol:
            m = [r for r in rows if r["c"] == c and r["event_ftol"] == rt]
            dc = mean_sem([r["crossover"] - r["crossover_exact"] for r in m])
            dd = mean_sem([r["stress_drop"] - r["stress_drop_exact"] for r in m])
            ratio = sum(r["cpu_s"] for r in m) / sum(r["cpu_exact_s"] for r in m)
            print(f"{c:>+5g} {rt:>8g} {dc[2]:>2} | {dc[0]:>+13.4f} +- {dc[1]:.4f} "
                  f"({dc[0] / dc[1] if dc[1] > 1e-12 else 0:+.1f} s.e.) | {dd[0]:>+14.4f} +- "
                  f"{dd[1]:.4f} ({dd[0] / dd[1] if dd[1] > 1e-12 else 0:+.1f} s.e.) | {ratio:.2f}")
    if a.csv:
        _write_csv(a.csv, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
