"""Severing under bulk dilation: the c = 0 transition against the bulk boundary, and the
feedback shift (c = -50, +50) against the simple-shear result.

1. c = 0 severing at fixed bulk strain eps (default 0.05, W = 32, kappa = 1e-5, z0 = 3.8 down
   to z_min = 2.9; the shear study starts at 3.9 and goes to 2.6, cut here to fit the compute
   of a shared 2-core machine: z_c(0.05) = 3.46 lies well inside): the transition connectivity of each run by the three estimators the shear
   study uses (validation/severing_vs_boundary.py) -- stress drop (here of the mode's stress
   ``sigma_mode``), H_bend/H_total crossing 1/2, peak of the nonaffinity -- against z_c(eps)
   of the incremental bulk boundary (``mode_boundary.py``'s summary, crossover estimator,
   inverse linear interpolation of the mean curve);
2. c = -50 and +50 at the same eps: the shift z*(c) - z*(0) (energy crossover), set beside the
   simple-shear shift at W = 32 (docs/figures/severing_vs_boundary_w32_feedback.csv).

Runs are files ``OUT/runs/bulk_eps=..._c=..._seed=....h5``; a finished one is read back, an
unfinished one resumed.  Writes ``OUT/mode_severing.json``, ``.csv`` and ``.png``.

    python validation/mode_severing.py                    # default: 3 + 2 + 2 runs
    python validation/mode_severing.py --smoke            # seconds (W = 8)
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time

import numpy as np

from quasistatic.io import read_run
from quasistatic.severing import sever
from quasistatic.transition import mean_sem, transition_z

ESTIMATORS = ("stress_drop", "crossover", "peak_nonaffinity")


def run(a, mode, eps, c, seed):
    os.makedirs(os.path.join(a.out, "runs"), exist_ok=True)
    path = os.path.join(a.out, "runs", f"{mode}_W={a.W}_eps={eps:g}_c={c:g}_seed={seed}.h5")
    c0 = time.process_time()
    if os.path.exists(path):
        d = read_run(path)
        if d["status"] == "finished":
            return d["events"], 0.0
        res = sever(out=path, resume=True, progress=False)
        return res.records, time.process_time() - c0
    kw = dict(W=a.W, z0=a.z0, z_min=a.z_min, gamma=eps, mode=mode, kappa=a.kappa, c=c,
              seed=seed, on_fail="flag")
    if c == 0:
        kw["record_dz"] = (a.z0 - a.z_min) / 100
    res = sever(out=path, progress=False, **kw)
    return res.records, time.process_time() - c0


def boundary_zc(path, mode, W, kappa, eps):
    """z_c(eps) from mode_boundary's summary: the crossover mean curve eps_c(z), walked from
    high z down, interpolated linearly in z at eps (NaN without the file or a crossing)."""
    if not os.path.exists(path):
        return math.nan, math.nan
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["mode"] == mode and int(r["W"]) == W
                and float(r["kappa"]) == kappa and r["estimator"] == "crossover"]
    pts = sorted(((float(r["z"]), float(r["value"]), float(r["sem"] or "nan"))
                  for r in rows if np.isfinite(float(r["value"]))), reverse=True)
    for (z1, e1, s1), (z2, e2, s2) in zip(pts, pts[1:]):
        if (e1 - eps) * (e2 - eps) <= 0 and e1 != e2:
            w = (eps - e1) / (e2 - e1)
            zc = z1 + w * (z2 - z1)
            # error of z_c from the errors of eps_c, through the local slope
            slope = (e2 - e1) / (z2 - z1)
            se = math.hypot((1 - w) * s1, w * s2) / abs(slope) if slope else math.nan
            return zc, se
    return math.nan, math.nan


def shear_reference(path, gamma):
    """The simple-shear crossover shifts at W = 32 (severing_vs_boundary.py's CSV)."""
    if not os.path.exists(path):
        return {}
    out = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            if float(r["gamma"]) == gamma:
                out[float(r["c"])] = dict(W=int(r["W"]), z=float(r["crossover"]),
                                          sem=float(r["crossover_sem"]),
                                          shift=float(r["crossover_shift"]),
                                          shift_sem=float(r["crossover_shift_sem"]),
                                          n=int(r["crossover_n"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--mode", default="bulk", choices=["bulk", "pure", "uniaxial", "shear"])
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--z0", type=float, default=3.8)
    ap.add_argument("--z-min", type=float, default=2.9)
    ap.add_argument("--seeds0", type=int, default=3, help="realizations at c = 0")
    ap.add_argument("--seeds", type=int, default=2, help="realizations per c != 0")
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 50.0])
    ap.add_argument("--boundary", default="validation/out14/mode_boundary_summary.csv")
    ap.add_argument("--shear-csv", default="docs/figures/severing_vs_boundary_w32_feedback.csv")
    ap.add_argument("--shear-gamma", type=float, default=0.2)
    ap.add_argument("--out", default="validation/out14")
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args(argv)
    if a.smoke:
        a.W, a.seeds0, a.seeds, a.z_min = 8, 1, 1, 3.0
    cpu = 0.0
    per_c = {c: [] for c in [0.0] + list(a.c)}
    # c = 0 first (cheap), then the feedback runs seed-major (-50, +50 at seed 0, then seed
    # 1, ...): a study stopped early is balanced between the two signs
    jobs = [(0.0, s) for s in range(a.seeds0)] + [(c, s) for s in range(a.seeds) for c in a.c]
    for c, s in jobs:
        ev, dt = run(a, a.mode, a.eps, c, s)
        cpu += dt
        per_c[c].append(ev)
        tz = transition_z(ev, stress="sigma_mode")
        unconv = int(np.sum((ev["relaxed"] == 1) & (ev["converged"] == 0)))
        print(f"c={c:+g} seed={s}: " + " ".join(f"{k}={v:.3f}" for k, v in tz.items())
              + f"  [{len(ev) - 1} events, {unconv} unconverged, {dt:.0f} s CPU]",
              flush=True)
    rows = []
    base = {}
    for c, tabs in per_c.items():
        tz = [transition_z(t, stress="sigma_mode") for t in tabs]
        row = dict(mode=a.mode, eps=a.eps, W=a.W, kappa=a.kappa, c=c, n=len(tabs),
                   unconverged_events=int(sum(np.sum((t["relaxed"] == 1)
                                                     & (t["converged"] == 0)) for t in tabs)))
        for e in ESTIMATORS:
            m, s, k = mean_sem([t[e] for t in tz])
            row.update({e: m, f"{e}_sem": s, f"{e}_n": k})
            if c == 0:
                base[e] = (m, s)
            else:
                row[f"{e}_shift"] = m - base[e][0]
                row[f"{e}_shift_sem"] = math.hypot(s, base[e][1])
        rows.append(row)
    zc, zc_se = boundary_zc(a.boundary, a.mode, a.W, a.kappa, a.eps)
    ref = shear_reference(a.shear_csv, a.shear_gamma)
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "mode_severing.json"), "w") as f:
        json.dump(dict(rows=rows, z_c_boundary=zc, z_c_boundary_sem=zc_se,
                       shear_reference=ref, shear_gamma=a.shear_gamma,
                       cpu_seconds_this_call=cpu), f, indent=1)
    keys = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("mode", "c"), k))
    with open(os.path.join(a.out, "mode_severing.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    print(f"\nbulk boundary z_c(eps={a.eps}) = {zc:.3f} +- {zc_se:.3f} (crossover)")
    for r in rows:
        line = f"c={r['c']:+g} (n={r['n']}): " + "  ".join(
            f"{e}={r[e]:.3f}+-{r[e + '_sem']:.3f}" for e in ESTIMATORS)
        if r["c"] != 0:
            line += f"  shift(crossover)={r['crossover_shift']:+.3f}+-" \
                    f"{r['crossover_shift_sem']:.3f}"
        print(line)
    for c, v in ref.items():
        print(f"shear gamma={a.shear_gamma} W={v['W']} c={c:+g}: shift(crossover)="
              f"{v['shift']:+.3f}+-{v['shift_sem']:.3f} (n={v['n']})")
    print(f"CPU time of the runs made now: {cpu:.0f} s")
    plot(a, per_c, rows, zc, zc_se, ref)
    return 0


def plot(a, per_c, rows, zc, zc_se, ref):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(6, 7), sharex=True, layout="constrained")
    for k, (c, tabs) in enumerate(per_c.items()):
        for j, ev in enumerate(tabs):
            r = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
            kw = dict(color=f"C{k}", lw=0.8, label=f"c = {c:g}" if j == 0 else None)
            ok = r["sigma_mode"] > 1e-14
            ax[0].semilogy(r["z"][ok], r["sigma_mode"][ok], **kw)
            ax[1].plot(r["z"], r["bend_fraction"], **kw)
    for x in ax:
        if np.isfinite(zc):
            x.axvspan(zc - zc_se, zc + zc_se, color="0.8", zorder=0)
            x.axvline(zc, color="k", lw=1.5, label=rf"bulk boundary $z_c(\epsilon={a.eps:g})$")
    ax[0].set_ylabel(r"$s = A_0^{-1}\,\mathrm{d}H/\mathrm{d}\epsilon$ [$\mu/\ell_0$]")
    ax[1].set_ylabel(r"$H_\mathrm{bend}/H$")
    ax[1].set_xlabel("z (decreasing: time runs to the right)")
    ax[1].invert_xaxis()
    ax[0].legend(fontsize="small")
    fig.suptitle(f"severing under mode {a.mode}, eps = {a.eps:g}, W = {a.W}, "
                 f"kappa = {a.kappa:g}", fontsize="medium")
    fig.savefig(os.path.join(a.out, "mode_severing.png"), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
