"""Severing throughput: events per second at W = 32 and 64 for c = -50, 0, +50, and the
time split (relaxation, pruning, bookkeeping, I/O).

    python validation/bench_severing.py               # a fixed number of events per case
    python validation/bench_severing.py --full        # the issue's goal runs, z 3.6 -> 2.4

Without --full each case runs ``--events`` events from z0 = 3.6 (c = 0 relaxes at records
every ``(z0 - z_min)/100`` in z, as the CLI default) and the time of a full run to z = 2.4 is
*estimated* as (cold start) + (events of a full run) / (events per second after the cold
start), the number of events of a full
run being measured cheaply from a c = 0 run at gamma = 0 (no solve).  Ratios between cases are
taken in the same run; absolute times depend on the machine's load.
"""
import argparse
import os
import tempfile
import time

import numpy as np

import quasistatic as qs


def run_case(W, c, events, full, tmp):
    out = os.path.join(tmp, f"bench_W{W}_c{c:g}.h5")
    kw = dict(W=W, z0=3.6, gamma=0.2, kappa=1e-5, c=c, z_min=2.4, seed=1, on_fail="flag")
    if c == 0:
        kw["record_dz"] = (3.6 - 2.4) / 100
    if not full:
        kw["max_events"] = events
    t0 = time.perf_counter()
    res = qs.sever(**kw, out=out, progress=False)
    wall = time.perf_counter() - t0
    n = len(res.records) - 1
    ev = res.records
    unconv = int(np.sum((ev["relaxed"] == 1) & (ev["converged"] == 0)))
    cold = float(ev["relax_time"][0])  # the initial relaxation from the affine state
    return dict(W=W, c=c, events=n, wall=wall, cold=cold, rate=n / max(wall - cold, 1e-9),
                unconverged=unconv,
                **{k: res.timings.get(k, 0.0) for k in ("relax", "prune", "bookkeeping", "io")},
                z_end=float(ev["z"][-1]))


def events_to_zmin(W):
    r = qs.sever(W=W, z0=3.6, gamma=0.0, kappa=1e-5, c=0.0, z_min=2.4, seed=1,
                 record_every=10**9, progress=False)
    return len(r.records) - 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 0.0, 50.0])
    ap.add_argument("--events", type=int, default=40, help="events per case (default 40)")
    ap.add_argument("--full", action="store_true", help="run every case to z = 2.4")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for W in a.W:
            n_full = events_to_zmin(W)
            for c in a.c:
                r = run_case(W, c, a.events, a.full, tmp)
                r["n_full"] = n_full
                r["est_full_s"] = r["wall"] if a.full else r["cold"] + n_full / r["rate"]
                rows.append(r)
                print(f"W={W} c={c:g}: {r['events']} events in {r['wall']:.1f} s", flush=True)
    print(f"\n{'W':>3} {'c':>5} {'events':>6} {'cold(s)':>8} {'ev/s':>7} {'relax%':>7} "
          f"{'prune%':>7} {'book%':>6} {'io%':>5} {'unconv':>6} {'full run (s)':>13}")
    for r in rows:
        tot = r["wall"]
        est = "" if a.full else " (est.)"
        print(f"{r['W']:>3} {r['c']:>5.0f} {r['events']:>6} {r['cold']:>8.1f} {r['rate']:>7.2f} "
              f"{100 * r['relax'] / tot:>7.1f} {100 * r['prune'] / tot:>7.1f} "
              f"{100 * r['bookkeeping'] / tot:>6.1f} {100 * r['io'] / tot:>5.1f} "
              f"{r['unconverged']:>6} {r['est_full_s']:>8.0f}{est}")
    base = {r["W"]: r for r in rows if r["c"] == 0}
    print("\nratios to c = 0 at the same W (events per second):")
    for r in rows:
        if r["c"] != 0 and r["W"] in base:
            print(f"  W={r['W']} c={r['c']:g}: {r['rate'] / base[r['W']]['rate']:.3f}")
    print("goals: W=64 c=-50 full run < 300 s; W=64 c=0 (100 records) < 60 s")


if __name__ == "__main__":
    main()
