"""Where the steps of a severing run go, by force and by the energy still to be released: the
most any looser stopping rule could save (issue 10, docs/performance.md session 10).

    python validation/step_budget.py --W 32 --c 0 -50
    python validation/step_budget.py --W 64 --c -50 --max-events 600 --csv steps.csv

The scene is ``bench_severing.py``'s (z 3.6 -> 2.4, gamma 0.2, kappa 1e-5, seed 1,
ftol 1e-10; c = 0 relaxes at 100 records, c != 0 after every event).  Every relaxation gets a
callback that logs, after each LM / Newton step, max |f| (per component), the energy and the
CPU time since the previous step.  Reported per case:

* the share of the steps and of their CPU taken while max |f| was already below F
  (1e-4 ... 1e-9): what stopping at a looser force tolerance F would save (exactly: each
  relaxation stopped at its first step below F);
* an **oracle** for energy-based rules: the steps after which the energy still to be released,
  E_k - E_end, stays below r |E_end| (r = 1e-4 ... 1e-12).  No rule that looks only at the past
  can stop earlier than that point with a relative energy error below r, so this is an upper
  bound on what any energy-stagnation criterion saves at that accuracy.

The energies are the model's total energy at each accepted step, as the solver's callback
reports it (a float64 sum over ~10^4 terms: its rounding, typically ~1e-14 relative, can
reach ~1e-12 at worst, so the r = 1e-12 column is at the edge of what it resolves).  A relaxation
stopped with an energy error dE leaves the tensions uncertain by up to about
sqrt(2 mu dE) (a quadratic energy, stretching only), which is what c multiplies in the rates.
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
import time

import numpy as np

import quasistatic as qs
import quasistatic.solvers as solvers
from bench_severing import scene

F_LEVELS = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
R_LEVELS = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)


def run_logged(W, c, max_events=None, seed=1):
    """Run the bench scene with every relaxation logged.  Returns ``(steps, cpu)``: an array of
    rows ``(relaxation, step, fmax, energy, cpu_s)`` and the run's CPU time."""
    orig = solvers.relax
    rows, ncall, last = [], [0], [0.0]

    def logged(model, x0, **kw):
        k = ncall[0]
        ncall[0] += 1
        user = kw.get("callback")
        last[0] = time.process_time()

        def cb(r):
            now = time.process_time()
            rows.append((k, r.nit, r.fmax, np.nan if r.energy is None else r.energy,
                         now - last[0]))
            last[0] = now
            if user is not None:
                user(r)

        kw["callback"] = cb
        return orig(model, x0, **kw)

    kw = scene(W, c, max_events, seed)
    solvers.relax = logged
    try:
        with tempfile.TemporaryDirectory() as tmp:
            c0 = time.process_time()
            qs.sever(**kw, out=os.path.join(tmp, "t.h5"), progress=False)
            cpu = time.process_time() - c0
    finally:
        solvers.relax = orig
    return np.array(rows, dtype=float).reshape(-1, 5), cpu


def budget(steps):
    """The two tables of the module docstring from :func:`run_logged`'s rows, the cold start
    (relaxation 0) left out.  Returns a list of dicts (rule, level, steps saved, CPU saved)."""
    s = steps[steps[:, 0] > 0]
    call, f, E, t = s[:, 0], s[:, 2], s[:, 3], s[:, 4]
    n, T = len(s), t.sum()
    out = []
    groups = np.split(np.arange(n), np.flatnonzero(np.diff(call)) + 1) if n else []
    for F in F_LEVELS:
        # stopped at its first step below F: the steps after that one are saved
        sv = [g[np.argmax(f[g] <= F) + 1:] for g in groups if (f[g] <= F).any()]
        idx = np.concatenate(sv) if sv else np.array([], int)
        out.append(dict(rule="max|f| <= F", level=F, steps=n, steps_saved=len(idx),
                        cpu_s=T, cpu_saved=float(t[idx].sum())))
    for r in R_LEVELS:
        sv = []
        for g in groups:
            rem = E[g] - E[g][-1]
            bad = np.flatnonzero(~(rem <= r * abs(E[g][-1])))
            i0 = bad[-1] + 1 if len(bad) else 0
            sv.append(g[i0 + 1:])
        idx = np.concatenate(sv) if sv else np.array([], int)
        out.append(dict(rule="oracle: E_k - E_end <= r |E_end|", level=r, steps=n,
                        steps_saved=len(idx), cpu_s=T, cpu_saved=float(t[idx].sum())))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--W", type=int, nargs="+", default=[32])
    ap.add_argument("--c", type=float, nargs="+", default=[0.0, -50.0])
    ap.add_argument("--max-events", type=int, default=None)
    ap.add_argument("--csv", help="write the tables' rows here")
    a = ap.parse_args(argv)
    if any(w < 4 for w in a.W):
        ap.error(f"--W must be >= 4, got {a.W}")
    if a.max_events is not None and a.max_events < 1:
        ap.error(f"--max-events must be >= 1, got {a.max_events}")
    allrows = []
    for W in a.W:
        for c in a.c:
            steps, cpu = run_logged(W, c, a.max_events)
            rows = budget(steps)
            nrel = len(np.unique(steps[steps[:, 0] > 0, 0]))
            print(f"\nW = {W}, c = {c:g}: run {cpu:.1f} CPU s, {nrel} warm relaxations with steps, "
                  f"{rows[0]['steps']} steps, {rows[0]['cpu_s']:.1f} CPU s in them"
                  + (f" (first {a.max_events} events)" if a.max_events else ""))
            print(f"  {'rule':<34} {'level':>7} {'steps saved':>12} {'CPU saved':>10}")
            for r in rows:
                print(f"  {r['rule']:<34} {r['level']:>7.0e} "
                      f"{100 * r['steps_saved'] / max(r['steps'], 1):>11.1f}% "
                      f"{100 * r['cpu_saved'] / max(r['cpu_s'], 1e-300):>9.1f}%")
                allrows.append(dict(W=W, c=c, max_events=a.max_events or 0, run_cpu_s=cpu, **r))
    if a.csv and allrows:
        with open(a.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(allrows[0]))
            w.writeheader()
            w.writerows(allrows)


if __name__ == "__main__":
    main()
