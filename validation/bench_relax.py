"""Benchmark of the relaxation solver on the severing scene (issue 3 performance goals).

Scene: W x W network, z = 3.3, kappa = 1e-5, gamma = 0.2, ftol = 1e-10.
1. cold start from the affine state (Newton with kappa continuation; plain Newton too);
2. ``--events`` severing events: cut a random active bond, prune, rebuild the model, relax
   warm from the previous positions with the previous ``res.state``;
3. FIRE 2.0 (the package's own) from the same start on the first ``--fire-events`` events.

Prints medians and the ratios to the goals from this one run (no timing asserts).
Every variant in ``--steps`` after the first is run from the same start with a copy of the
same warm state; the first one's path is followed.
Usage: python validation/bench_relax.py --W 64 --events 15 --fire-events 3
       python validation/bench_relax.py --W 64 --events 10 --fire-events 0 --steps geodesic \
           --preconditioners auto superlu
       python validation/bench_relax.py --W 64 --events 10 --fire-events 0 \
           --steps geodesic geodesic-legacy trust
       python validation/bench_relax.py --W 32 64 --events 12 --fire-events 0 --cuts load \
           --steps geodesic --local-first 8 16 8g     # local-first relaxation (session 5)

``--local-first`` specs (R, or Rg for a growing neighbourhood R, 2R, 4R, ...) are each run
from the same starts as the followed path (``local_first`` off), with a copy of its warm
state, and reported with CPU times (``time.process_time``) and ratios against it.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

import quasistatic as q
from quasistatic.local import relax_local_first
from quasistatic.solvers import relax


# step variants: name -> relax options.  "NAME:key=val,key=val" adds geo_options overrides
# (e.g. "geodesic:cg_next=4,lam_down=0.3") for tuning the LM-geodesic policy.
VARIANTS = {
    "geodesic": dict(step="geodesic"),
    "trust": dict(step="trust"),
    "geodesic-legacy": dict(step="geodesic", geo_options=dict(policy="legacy")),
}


def variant_options(name):
    base, _, over = name.partition(":")
    opts = dict(VARIANTS[base])
    if over:
        geo = dict(opts.get("geo_options") or {})
        for kv in over.split(","):
            k, v = kv.split("=")
            geo[k] = v if k == "policy" else (v == "True" if v in ("True", "False") else float(v))
            if k in ("cg_refactor", "cg_next"):
                geo[k] = int(float(v))
        opts["geo_options"] = geo
    return opts


def copy_state(state):
    """A copy a side run can modify without changing the followed path's state (the
    preconditioner objects are shared: the solvers never modify a factor once built)."""
    if state is None:
        return None
    return dataclasses.replace(state, stats=dict(state.stats))


def cold(net, **kw):
    m = net.model()
    t = time.perf_counter()
    r = relax(m, net.x.ravel(), **kw)
    return r, time.perf_counter() - t


def pick_cut(net, x, rng, cuts="random"):
    """The bond to cut: any active bond (``random``), or one of the load-bearing bonds,
    |tension| >= 10 % of the largest (``load``: what tension-enhanced severing, c > 0, cuts)."""
    act = np.flatnonzero(net.active)
    if cuts == "load":
        tau = net.model().tensions(x)  # in the order of the active bonds
        act = act[np.abs(tau) >= 0.1 * np.abs(tau).max()]
    return int(rng.choice(act))


def local_spec(spec, step="geodesic"):
    """``"16"`` -> (16, False, options of ``step``); ``"8g"`` -> (8, True, ...) (growing
    neighbourhood); ``"16:rtol=1e-2,maxit=50"`` sets the local phase's ``local_rtol`` and
    ``local_maxiter``; other ``key=val`` override geo_options of both phases."""
    r, _, over = spec.partition(":")
    grow = r.endswith("g")
    mine = {"rtol": "local_rtol", "maxit": "local_maxiter"}
    kv = [t.split("=") for t in over.split(",")] if over else []
    geo = ",".join(f"{k}={v}" for k, v in kv if k not in mine)
    opts = variant_options(f"{step}:{geo}" if geo else step)
    for k, v in kv:
        if k in mine:
            opts[mine[k]] = int(v) if k == "maxit" else float(v)
    return int(r[:-1] if grow else r), grow, opts


def events(net, x, state, n, rng, fire_events=0, fire_maxiter=40000, log=print, steps=("geodesic",),
           preconditioner="auto", cuts="random", local_first=()):
    rows = []
    for e in range(n):
        b = pick_cut(net, x, rng, cuts)
        before = net.active.copy()
        net.active[b] = False
        net.prune()
        # the cut bond and the bonds pruned with it: their end nodes seed the neighbourhood
        seeds = net.lattice.bonds[np.flatnonzero(before & ~net.active)].ravel()
        m = net.model()
        # every step kind from the same start (the first kind's path is followed)
        extra = {}
        for k in steps[1:]:
            t = time.perf_counter()
            rk = relax(m, x, state=copy_state(state), preconditioner=preconditioner,
                       **variant_options(k))
            extra[f"t_{k}"] = time.perf_counter() - t
            extra[f"E_{k}"] = rk.energy
            extra[f"nit_{k}"] = rk.nit
            extra[f"ok_{k}"] = bool(rk.success)
            extra[f"setups_{k}"] = rk.n_setups
            extra[f"cert_{k}"] = (rk.min_check or {}).get("certificate")
        for spec in local_first:
            R, grow, opts = local_spec(spec, steps[0])
            c0 = time.process_time()
            rk = relax_local_first(m, x, seeds, R, grow=grow, state=copy_state(state),
                                   preconditioner=preconditioner, **opts)
            loc = rk["local"]
            extra.update({f"cpu_L{spec}": time.process_time() - c0, f"nit_L{spec}": rk.nit,
                          f"setups_L{spec}": rk.n_setups, f"ok_L{spec}": bool(rk.success),
                          f"lnit_L{spec}": loc["nit"], f"lsetups_L{spec}": loc["n_setups"],
                          f"lfree_L{spec}": loc["n_free"], f"lR_L{spec}": loc["radius"],
                          f"E_L{spec}": rk.energy})
        t = time.perf_counter()
        c0 = time.process_time()
        r = relax(m, x, state=state, preconditioner=preconditioner, **variant_options(steps[0]))
        dt = time.perf_counter() - t
        row = dict(event=e, t=dt, cpu=time.process_time() - c0, **extra, nit=r.nit, cg=r.cg_iters, setups=r.n_setups,
                   success=bool(r.success), method=r.method_used, energy=r.energy,
                   cert=(r.min_check or {}).get("certificate"),
                   fire_fallback_iters=r.fire_iters,
                   t_assembly=r.time["assembly"], t_setup=r.time["setup"],
                   t_solve=r.time["solve"], t_eval=r.time.get("eval", 0.0),
                   move=float(np.max(np.hypot(*(r.x - x).reshape(-1, 2).T))))
        if e < fire_events:
            t = time.perf_counter()
            rf = relax(m, x, method="fire2", maxiter=fire_maxiter)
            row.update(t_fire2=time.perf_counter() - t, fire2_iters=rf.fire_iters,
                       fire2_success=bool(rf.success), fire2_fmax=rf.fmax,
                       fire2_energy=rf.energy)
        rows.append(row)
        log(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}))
        x, state = r.x, r.state
    return rows, x, state


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--W", type=int, nargs="+", default=[64])
    ap.add_argument("--z", type=float, default=3.3)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--gamma", type=float, default=0.2)
    ap.add_argument("--events", type=int, default=15)
    ap.add_argument("--fire-events", type=int, default=3)
    ap.add_argument("--fire-maxiter", type=int, default=40000)
    ap.add_argument("--plain-cold", action="store_true", help="also time cold start without continuation")
    ap.add_argument("--cold", choices=("continuation", "plain"), default="continuation",
                    help="cold start whose minimum the events start from: kappa continuation "
                         "(trust-region steps) or the default relax (geodesic LM)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cuts", nargs="+", choices=("random", "load"), default=["random", "load"],
                    help="which bonds are cut: random active bonds, and/or load-bearing ones "
                         "(|tension| >= 10%% of the largest); each kind runs its own sequence "
                         "from the same cold start")
    ap.add_argument("--steps", nargs="+", default=["geodesic", "trust"],
                    help="Newton step kinds; the first one's path is followed, the others "
                         "are timed from the same starts")
    ap.add_argument("--local-first", nargs="*", default=[],
                    help="local-first variants timed from the same starts as the followed "
                         "path: R (fixed graph radius) or Rg (growing R, 2R, 4R, ...)")
    ap.add_argument("--preconditioners", nargs="+", default=["auto"],
                    help="run the whole scene (cold start and the same cut sequence) once per "
                         "preconditioner, e.g. 'auto superlu', and print the time ratios")
    a = ap.parse_args(argv)
    goals = {64: 0.1, 128: 0.5}
    per_prec = {}
    for prec in a.preconditioners:
        print(f"## preconditioner={prec}", flush=True)
        per_prec[prec] = scene(a, goals, prec)
    if len(a.preconditioners) > 1:
        p0 = a.preconditioners[0]
        for p in a.preconditioners[1:]:
            for W in a.W:
                s0, s1 = per_prec[p0][W], per_prec[p][W]
                r = np.array(s0["times"]) / np.array(s1["times"])
                print(f"W={W}: {p0}/{p}: cold {s0['cold'] / s1['cold']:.2f}, event median of "
                      f"ratios {np.median(r):.2f}, ratio of medians {s0['median'] / s1['median']:.2f}, "
                      f"ratio of means {s0['mean'] / s1['mean']:.2f} (same cuts; the paths may "
                      f"differ in rounding)")


def scene(a, goals, prec):
    summary = {}
    for W in a.W:
        net = q.make_network(W, a.z, kappa=a.kappa, gamma=a.gamma, seed=a.seed)
        print(f"# W={W} z={net.z:.3f} nodes={net.n_nodes} bonds={net.n_bonds}", flush=True)
        r, tc = cold(net, kappa_continuation=a.cold == "continuation", preconditioner=prec)
        print(f"cold ({a.cold}): {tc:.2f} s  nit={r.nit} setups={r.n_setups} "
              f"success={r.success} E={r.energy:.10e} fmax={r.fmax:.1e}  [goal W=64: <= 5 s]",
              flush=True)
        if a.plain_cold:
            r2, tc2 = cold(net)
            print(f"cold (plain Newton):       {tc2:.2f} s  nit={r2.nit} success={r2.success} "
                  f"E={r2.energy:.10e}", flush=True)
        net.x = r.x.reshape(-1, 2)
        for cuts in a.cuts:
            summary[(W, cuts)] = _cut_sequence(a, goals, prec, W, net.copy(), r, cuts)
    by_w = {}
    for (W, cuts), s in summary.items():
        by_w.setdefault(cuts, {})[W] = s
    for cuts, sw in by_w.items():
        _scaling(sw, cuts)
    # the first cut kind per W, for the preconditioner comparison in main()
    return {W: s for (W, cuts), s in summary.items() if cuts == a.cuts[0]}


def _cut_sequence(a, goals, prec, W, net, r, cuts):
    print(f"## W={W} cuts={cuts}", flush=True)
    rng = np.random.default_rng(a.seed + 100)
    rows, _, _ = events(net, r.x, copy_state(r.state), a.events, rng, a.fire_events,
                        a.fire_maxiter, steps=a.steps, preconditioner=prec, cuts=cuts,
                        local_first=a.local_first)
    t = np.array([row["t"] for row in rows])
    nit = np.array([row["nit"] for row in rows])
    ok = np.mean([row["success"] for row in rows])
    med = float(np.median(t))
    line = (f"W={W}: event median {med:.3f} s, mean {t.mean():.3f} s, max {t.max():.3f} s; "
            f"Newton its median {np.median(nit):.0f} mean {nit.mean():.1f} max {nit.max()}; "
            f"success {ok:.0%}")
    if W in goals:
        line += f"; goal {goals[W]} s -> ratio median/goal = {med / goals[W]:.2f}"
    print(line)
    su = np.array([row["setups"] for row in rows])
    print(f"W={W}: step={a.steps[0]} (followed): factorisations median {np.median(su):.0f} "
          f"mean {su.mean():.1f}; Weyl certificates "
          f"{sum(row['cert'] == 'weyl' for row in rows)}/{len(rows)}")
    for k in a.steps[1:]:
        tk = np.array([row[f"t_{k}"] for row in rows])
        nk = np.array([row[f"nit_{k}"] for row in rows])
        sk = np.array([row[f"setups_{k}"] for row in rows])
        print(f"W={W}: step={k} from the same starts: median {np.median(tk):.3f} s, mean "
              f"{tk.mean():.3f} s; its median {np.median(nk):.0f} mean {nk.mean():.1f}; "
              f"factorisations median {np.median(sk):.0f} mean {sk.mean():.1f}; "
              f"success {np.mean([row[f'ok_{k}'] for row in rows]):.0%}; "
              f"time ratio {a.steps[0]}/{k}: median of ratios "
              f"{np.median(t / tk):.2f}, ratio of medians {med / np.median(tk):.2f}")
    if a.local_first:
        _local_summary(W, rows, a.local_first)
    fr = [row for row in rows if "t_fire2" in row]
    if fr:
        sp_ = [row["t_fire2"] / row["t"] for row in fr]
        conv = [row["fire2_success"] for row in fr]
        print(f"W={W}: FIRE 2.0 from the same starts: times {[round(row['t_fire2'], 1) for row in fr]} s, "
              f"converged {conv}; speed-up Newton vs FIRE2 median {np.median(sp_):.0f}x "
              f"(lower bound where FIRE2 hit maxiter) [goal >= 100x]; energy diff "
              f"{[float('%.1e' % (abs(row['fire2_energy'] - row['energy']) / abs(row['energy']))) for row in fr]}")
    return dict(cold=r.time["total"], median=med, mean=float(t.mean()),
                n_nodes=net.n_nodes, times=t.tolist())


def _local_summary(W, rows, specs):
    """CPU per relaxation, factorisations and LM/Newton steps of each local-first variant
    against the followed (default) path from the same starts."""
    def d(v):
        v = np.asarray(v, float)
        return (f"mean {v.mean():.3f} median {np.median(v):.3f} p90 {np.percentile(v, 90):.3f} "
                f"max {v.max():.3f}")
    c = np.array([row["cpu"] for row in rows])
    su = np.array([row["setups"] for row in rows])
    ni = np.array([row["nit"] for row in rows])
    print(f"W={W}: default (followed), CPU s per relaxation: {d(c)}; factorisations mean "
          f"{su.mean():.1f} median {np.median(su):.0f}; steps mean {ni.mean():.1f} median "
          f"{np.median(ni):.0f}")
    for spec in specs:
        ck = np.array([row[f"cpu_L{spec}"] for row in rows])
        sk = np.array([row[f"setups_L{spec}"] for row in rows])
        nk = np.array([row[f"nit_L{spec}"] for row in rows])
        ls = np.array([row[f"lsetups_L{spec}"] for row in rows])
        ln = np.array([row[f"lnit_L{spec}"] for row in rows])
        lf = np.array([row[f"lfree_L{spec}"] for row in rows])
        dE = np.array([abs(row[f"E_L{spec}"] - row["energy"]) / abs(row["energy"]) for row in rows])
        ok = np.mean([row[f"ok_L{spec}"] for row in rows])
        print(f"W={W}: local_first={spec}: CPU s per relaxation: {d(ck)}; ratio to default: "
              f"mean {ck.mean() / c.mean():.2f}, median of ratios {np.median(ck / c):.2f}; "
              f"global factorisations mean {sk.mean():.1f} median {np.median(sk):.0f} "
              f"(default {su.mean():.1f}); global steps mean {nk.mean():.1f} median "
              f"{np.median(nk):.0f}; local phase: steps mean {ln.mean():.1f}, factorisations "
              f"mean {ls.mean():.1f}, free nodes median {np.median(lf):.0f}; success {ok:.0%}; "
              f"|E - E_default|/|E| max {dE.max():.1e} ({int(np.sum(dE > 1e-8))} events > 1e-8)")


def _scaling(summary, cuts):
    if len(summary) > 1:
        print(f"cuts={cuts}:")
        Ws = sorted(summary)
        n = np.array([summary[w]["n_nodes"] for w in Ws], float)
        m = np.array([summary[w]["median"] for w in Ws])
        c = np.array([summary[w]["cold"] for w in Ws])
        print("scaling: W, nodes, event median (s), cold (s):")
        for w, nn, mm, cc in zip(Ws, n, m, c):
            print(f"  {w:4d} {int(nn):7d} {mm:8.3f} {cc:8.2f}")
        print(f"  exponent (event median ~ nodes^p): p = {np.polyfit(np.log(n), np.log(m), 1)[0]:.2f}; "
              f"cold: p = {np.polyfit(np.log(n), np.log(c), 1)[0]:.2f}")


if __name__ == "__main__":
    main()
