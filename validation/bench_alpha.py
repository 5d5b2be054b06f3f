"""The geodesic step's acceptance threshold (or another constant of the LM phase) against the
step count of severing runs (issue 10, docs/performance.md "Session 11", "Session 19").

    python validation/bench_alpha.py --W 32 --c -50 --max-events 200
    python validation/bench_alpha.py --W 64 --c -50 --max-events 150 --alpha 0.5 0.6 0.75 1.0
    python validation/bench_alpha.py --W 64 --c 0 --max-events 100000 --cg-refactor 0 8

The LM phase accepts a step ``p + a/2`` when ``2 |a| / |p| <= alpha`` (0.75 by default,
:func:`quasistatic.solvers.geodesic.lm_geodesic`).  Each ``--alpha`` runs the bench scene of
``bench_severing.py`` (z 3.6 -> 2.4, gamma 0.2, kappa 1e-5, seed 1) with that threshold on
every warm relaxation (the cold start, by kappa continuation, is left as it is) and prints the
LM steps, factorisations, unconverged relaxations and CPU seconds in the relaxations, with the
ratios to the default's run of the same invocation.  The steps do not depend on the machine's
load; the CPU does.  Cost: one bench run per value (W = 32, 200 events: ~25 s each here).
``--cg-refactor N ...`` varies instead the PCG cap of the LM phase (``cg_refactor``: the
iterations a solve with a stale factor may take before the step refactorises; 0 refactorises
every step and is the default since session 22 (8 before),
:data:`quasistatic.solvers.geodesic.DEFAULT`).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import quasistatic as qs  # noqa: E402
import quasistatic.solvers as solvers  # noqa: E402
from bench_severing import scene  # noqa: E402

from quasistatic.solvers.geodesic import DEFAULT as GEO_DEFAULT  # noqa: E402
from quasistatic.transition import transition_z  # noqa: E402

DEFAULT_ALPHA = 0.75
OPTIONS = {"alpha": DEFAULT_ALPHA, "cg_refactor": GEO_DEFAULT["cg_refactor"]}


def run(W, c, max_events, alpha, seed=1, option="alpha"):
    """One bench run with the LM option ``option`` (a key of :data:`OPTIONS`) set to
    ``alpha`` on its warm relaxations (``None``: the solver untouched).

    Returns dict(alpha, events, relaxations, steps, setups, unconverged, relax_cpu_s, cpu_s,
    crossover, drop) (``alpha`` holds the option's value whichever option it is; crossover and
    drop are the run's z* by the H_bend/H_total = 1/2 crossing and by the stress drop, NaN where
    the run did not reach them: an option that changes the path may move them).
    """
    orig = solvers.relax
    tot = dict(relaxations=0, steps=0, setups=0, unconverged=0, relax_cpu_s=0.0)

    def counted(m, x0, **kw):
        if alpha is not None and not kw.get("kappa_continuation"):
            kw["geo_options"] = {**(kw.get("geo_options") or {}), option: alpha}
        c0 = time.process_time()
        r = orig(m, x0, **kw)
        tot["relax_cpu_s"] += time.process_time() - c0
        tot["relaxations"] += 1
        tot["steps"] += int(r.nit)
        tot["setups"] += int(getattr(r, "n_setups", 0))
        tot["unconverged"] += int(not r.success)
        return r

    solvers.relax = counted  # the severing driver looks it up at the start of each run
    try:
        with tempfile.TemporaryDirectory() as tmp:
            c0 = time.process_time()
            res = qs.sever(**scene(W, c, max_events, seed), out=os.path.join(tmp, "a.h5"),
                           progress=False)
            cpu = time.process_time() - c0
    finally:
        solvers.relax = orig
    tz = transition_z(res.records)
    return dict(alpha=alpha, events=len(res.records) - 1, cpu_s=cpu,
                crossover=tz["crossover"], drop=tz["stress_drop"], **tot)


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--c", type=float, default=-50.0)
    ap.add_argument("--max-events", type=int, default=200)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--alpha", type=float, nargs="+", default=[0.5, 0.6, 0.75, 1.0, 1.5])
    g.add_argument("--cg-refactor", type=int, nargs="+", metavar="N",
                   help="vary the LM phase's PCG cap instead (0 = refactorise every step)")
    a = ap.parse_args(argv)
    if a.W < 4:
        ap.error(f"--W must be >= 4, got {a.W}")
    if a.max_events < 1:
        ap.error(f"--max-events must be >= 1, got {a.max_events}")
    bad = [x for x in a.alpha if not 0.0 < x <= 10.0]
    if bad:
        ap.error(f"--alpha must be in (0, 10], got {bad}")
    option, given = "alpha", a.alpha
    if a.cg_refactor is not None:
        option, given = "cg_refactor", a.cg_refactor
        bad = [x for x in given if not 0 <= x <= 1000]
        if bad:
            ap.error(f"--cg-refactor must be in [0, 1000], got {bad}")
    values = list(dict.fromkeys([OPTIONS[option]] + list(given)))  # the reference first
    rows = []
    for x in values:
        rows.append(run(a.W, a.c, a.max_events, x, option=option))
        r = rows[-1]
        # each run as it ends (a long invocation that is cut short keeps what it measured)
        print(f"done: {option} = {x:g}: {r['events']} events, {r['steps']} steps, "
              f"{r['setups']} setups, {r['unconverged']} unconverged, relax CPU "
              f"{r['relax_cpu_s']:.1f} s, z* {r['crossover']:.4f} / {r['drop']:.4f}", flush=True)
    ref = rows[0]
    print(f"W = {a.W}, c = {a.c:g}, first {a.max_events} events of the bench scene; "
          f"ratios against {option} = {OPTIONS[option]} (the default) in this invocation")
    print(f"{option:>6} {'events':>6} {'steps':>7} {'setups':>7} {'unconv':>6} "
          f"{'relax CPU s':>11} {'steps/ref':>9} {'CPU/ref':>8} {'z* cross':>8} {'z* drop':>8}")
    for r in sorted(rows, key=lambda r: r["alpha"]):
        print(f"{r['alpha']:>6g} {r['events']:>6d} {r['steps']:>7d} {r['setups']:>7d} "
              f"{r['unconverged']:>6d} {r['relax_cpu_s']:>11.1f} "
              f"{r['steps'] / max(ref['steps'], 1):>9.3f} "
              f"{r['relax_cpu_s'] / max(ref['relax_cpu_s'], 1e-12):>8.3f} "
              f"{r['crossover']:>8.4f} {r['drop']:>8.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
