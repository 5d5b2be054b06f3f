"""Does ``rate_tol`` keep the physics?  Paired severing runs, exact and rate-tolerant.

    python validation/rate_tol_check.py                      # W = 32, gamma 0.2, c = -50, +50, 4 seeds
    python validation/rate_tol_check.py --W 16 --seeds 12 --rate-tol 1e-3 1e-2
    python validation/rate_tol_check.py --csv out.csv

Each realization (seed) is run with ``rate_tol = 0`` (every event relaxed to ftol and recorded)
and with each given ``rate_tol`` (events between records relaxed only to rate_tol/|c|), in
the study's window (``validation/feedback_shift.py``: at gamma = 0.2, z0 = 3.9 -> z_min = 2.9,
stop at sigma_xy < 8e-6, records every 0.01 in z).  The exact run is reduced on the same
records as the rate-tolerant one (its rows at the record events), so that the two differ only
by the rates.  Per pair it prints z* by the energy crossover (H_bend/H = 1/2) and by the
stress drop, the event at which the two paths first sever different bonds, and the CPU time;
per c the mean paired difference with its standard error, and the CPU ratio (same run).

Both variants draw their events from the same random stream, so the paths agree until the
rates' error (about rate_tol in the exponent) moves one draw across a boundary between two
bonds; after that they are two realizations of (nearly) the same process, and z* differs by
the realization scatter.  A bias of rate_tol would show as a mean difference many standard
errors from zero.
"""
from __future__ import annotations

import argparse
import csv
import time

import numpy as np

import quasistatic as qs
from quasistatic.transition import first_crossing, mean_sem, stress_drop

WINDOW = {0.1: (4.1, 3.2, 4e-6), 0.2: (3.9, 2.9, 8e-6), 0.3: (3.9, 2.5, 2e-5)}


def zstar(ev) -> tuple[float, float]:
    r = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
    return (first_crossing(r["z"], r["bend_fraction"], 0.5, direction=-1),
            stress_drop(r["z"], r["sigma_xy"]))


def one(W, gamma, kappa, c, seed, rate_tol, record_dz=0.01):
    z0, z_min, sigma_min = WINDOW[gamma]
    t0 = time.process_time()
    res = qs.sever(W=W, z0=z0, z_min=z_min, sigma_min=sigma_min, gamma=gamma, kappa=kappa,
                   c=c, seed=seed, on_fail="flag", record_dz=record_dz, rate_tol=rate_tol,
                   progress=False)
    return res.records, time.process_time() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--gamma", type=float, default=0.2, choices=sorted(WINDOW))
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 50.0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--rate-tol", type=float, nargs="+", default=[1e-3])
    ap.add_argument("--csv", help="write one row per run to this CSV")
    a = ap.parse_args(argv)
    if any(c == 0 for c in a.c):
        ap.error("--c: rate_tol changes nothing at c = 0")
    rows = []
    for c in a.c:
        for s in range(a.seeds):
            seed = 1000 + s
            ex, t_ex = one(a.W, a.gamma, a.kappa, c, seed, 0.0)
            for rt in a.rate_tol:
                ev, t = one(a.W, a.gamma, a.kappa, c, seed, rt)
                # the exact run reduced on the records of the rate-tolerant one
                n = min(len(ex), len(ev))
                diff = np.flatnonzero(ex["severed"][:n] != ev["severed"][:n])
                first = int(diff[0]) if len(diff) else -1
                on = ex[np.isin(ex["event"], ev["event"][ev["relaxed"] == 1])]
                zc_e, zd_e = zstar(on)
                zc_all, _ = zstar(ex)  # on all of the exact run's rows, for reference
                zc_r, zd_r = zstar(ev)
                rows.append(dict(W=a.W, gamma=a.gamma, kappa=a.kappa, c=c, seed=seed,
                                 rate_tol=rt, events_exact=len(ex) - 1, events=len(ev) - 1,
                                 first_different_event=first,
                                 crossover_exact=zc_e, crossover=zc_r,
                                 crossover_exact_all_rows=zc_all,
                                 stress_drop_exact=zd_e, stress_drop=zd_r,
                                 cpu_exact_s=t_ex, cpu_s=t,
                                 unconverged=int(np.sum((ev["relaxed"] == 1)
                                                        & (ev["converged"] == 0)))))
                r = rows[-1]
                print(f"c={c:+g} seed={seed} rate_tol={rt:g}: z*(cross) {zc_e:.4f} -> {zc_r:.4f}, "
                      f"z*(drop) {zd_e:.4f} -> {zd_r:.4f}; paths part at event {first} of "
                      f"{len(ev) - 1}; CPU {t_ex:.1f} -> {t:.1f} s", flush=True)
    print("\n(n: pairs with both z* finite; a run whose window ends before its transition has "
          "none)")
    print(f"{'c':>5} {'rate_tol':>8} {'n':>2} | {'crossover: rate - exact':>24} | "
          f"{'stress drop: rate - exact':>26} | CPU ratio (sum)")
    for c in a.c:
        for rt in a.rate_tol:
            m = [r for r in rows if r["c"] == c and r["rate_tol"] == rt]
            dc = mean_sem([r["crossover"] - r["crossover_exact"] for r in m])
            dd = mean_sem([r["stress_drop"] - r["stress_drop_exact"] for r in m])
            ratio = sum(r["cpu_s"] for r in m) / sum(r["cpu_exact_s"] for r in m)
            print(f"{c:>+5g} {rt:>8g} {dc[2]:>2} | {dc[0]:>+13.4f} +- {dc[1]:.4f} "
                  f"({dc[0] / dc[1] if dc[1] > 1e-12 else 0:+.1f} s.e.) | {dd[0]:>+14.4f} +- "
                  f"{dd[1]:.4f} ({dd[0] / dd[1] if dd[1] > 1e-12 else 0:+.1f} s.e.) | {ratio:.2f}")
    if a.csv:
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
