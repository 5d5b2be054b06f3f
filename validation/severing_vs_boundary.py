"""Does the c = 0 stress drop happen at the z_c(gamma) of the incremental-shear boundary?

1. c = 0 severing at gamma = 0.05, 0.1, 0.2, 0.3 (kappa = 1e-5 and 1e-4): the transition
   connectivity of each run by three estimators along z (stress drop, H_bend/H_total crossing
   1/2, peak of the nonaffinity), mean +- standard error over realizations;
2. set beside z_c(gamma) from ``phase_boundary.py`` (its JSON, same W and kappa, crossover
   estimator), when that file exists;
3. c = -50 and +50 at kappa = 1e-5: the shift z*(c) - z*(0), its sign and its growth with gamma.

Writes ``OUT/severing_vs_boundary.json``, ``.csv`` and ``.png``.

    python validation/severing_vs_boundary.py            # default: c = 0 at W = 16 and 32,
                                                         # c = +-50 at W = 16, 3 seeds each
    python validation/severing_vs_boundary.py --smoke    # seconds (W = 8), for the tests
    python validation/severing_vs_boundary.py --scale 2  # 2x seeds, adds W = 64 / W = 32
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from severing_ensembles import ensure, unconverged  # noqa: E402

from quasistatic.transition import mean_sem, transition_z  # noqa: E402

ESTIMATORS = ("stress_drop", "crossover", "peak_nonaffinity")


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[16, 32], help="sizes of the c = 0 runs")
    ap.add_argument("--W-feedback", type=int, nargs="+", default=[16],
                    help="sizes of the c != 0 runs (each relaxes after every event)")
    ap.add_argument("--gamma", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--kappa", type=float, nargs="+", default=[1e-5, 1e-4])
    ap.add_argument("--c", type=float, nargs="+", default=[-50.0, 50.0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply seeds; >= 2 adds W=64 (c = 0) and W=32 (feedback)")
    ap.add_argument("--z0", type=float, default=3.9)
    ap.add_argument("--z-min", type=float, default=2.6)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--boundary", default="validation/out/phase_boundary.json")
    ap.add_argument("--out", default="validation/out")
    ap.add_argument("--runs", default=None, help="run directory (default OUT/severing_runs)")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--plot-csv", metavar="CSV",
                    help="only redraw OUT/severing_vs_boundary.png from a "
                         "severing_vs_boundary.csv (e.g. docs/figures/)")
    ap.add_argument("--append", action="store_true",
                    help="keep the rows of OUT/severing_vs_boundary.json for the sizes not "
                         "run now, e.g. --W 64 --W-feedback 64 --c 0 --kappa 1e-5 --append")
    a = ap.parse_args(argv)
    if a.plot_csv:
        os.makedirs(a.out, exist_ok=True)
        plot_csv(a.plot_csv, os.path.join(a.out, "severing_vs_boundary.png"))
        print("wrote", os.path.join(a.out, "severing_vs_boundary.png"))
        return 0
    if a.smoke:
        a.W, a.gamma, a.kappa, a.c, a.seeds, a.z0, a.z_min = [8], [0.2], [1e-4], [50.0], 1, 4.2, 3.0
        a.W_feedback = [8]
    seeds = max(1, int(round(a.seeds * a.scale)))
    Ws = list(a.W) + ([64] if a.scale >= 2 and 64 not in a.W else [])
    Wf = list(a.W_feedback) + ([32] if a.scale >= 2 and 32 not in a.W_feedback else [])
    runs = a.runs or os.path.join(a.out, "severing_runs")
    os.makedirs(a.out, exist_ok=True)
    opts = dict(z0=a.z0, z_min=a.z_min, on_fail="flag", record_dz=0.01)
    cs = [0.0] + [c for c in a.c if c != 0]
    rows = []
    for W in sorted(set(Ws) | set(Wf)):
        base = ensure(dict(W=W, gamma=a.gamma, kappa=a.kappa, c=[0.0]), seeds, opts, out=runs,
                      workers=a.workers)
        fb = {}
        if len(cs) > 1 and W in Wf:
            fb = ensure(dict(W=W, gamma=a.gamma, kappa=[min(a.kappa)], c=cs[1:]), seeds,
                        {k: v for k, v in opts.items() if k != "record_dz"}, out=runs,
                        workers=a.workers)
        for key, tables in list(base.items()) + list(fb.items()):
            _, gamma, kappa, c = key
            ests = [transition_z(t) for t in tables]
            row = dict(W=W, gamma=gamma, kappa=kappa, c=c, n=len(tables),
                       unconverged_events=unconverged(tables))
            for e in ESTIMATORS:
                m, s, n = mean_sem([x[e] for x in ests])
                row[f"{e}"], row[f"{e}_sem"], row[f"{e}_n"] = m, s, n
            rows.append(row)
    jpath = os.path.join(a.out, "severing_vs_boundary.json")
    if a.append and os.path.exists(jpath):
        with open(jpath) as f:
            old = json.load(f)["rows"]
        run_now = {r["W"] for r in rows}
        rows = [r for r in old if r["W"] not in run_now] + rows
    boundary = {}
    if os.path.exists(a.boundary):
        with open(a.boundary) as f:
            boundary = json.load(f).get("z_c", {})
    for r in rows:
        k = f"W={r['W']},kappa={r['kappa']:g},crossover"
        r["z_c_boundary"] = boundary.get(k, {}).get(str(r["gamma"]), math.nan)
    # shifts relative to c = 0 at the same (W, gamma, kappa)
    for r in rows:
        ref = [q for q in rows if (q["W"], q["gamma"], q["kappa"], q["c"]) ==
               (r["W"], r["gamma"], r["kappa"], 0.0)]
        for e in ESTIMATORS:
            if ref:
                r[f"{e}_shift"] = r[e] - ref[0][e]
                r[f"{e}_shift_sem"] = math.hypot(np.nan_to_num(r[f"{e}_sem"]),
                                                 np.nan_to_num(ref[0][f"{e}_sem"]))
    rows.sort(key=lambda r: (r["W"], r["kappa"], r["c"], r["gamma"]))
    with open(os.path.join(a.out, "severing_vs_boundary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    with open(jpath, "w") as f:
        json.dump(dict(rows=rows, args=vars(a)), f, indent=1, default=float)
    plot(rows, os.path.join(a.out, "severing_vs_boundary.png"))
    print(f"\n{'W':>3} {'kappa':>6} {'c':>6} {'gamma':>6} {'z*(drop)':>15} {'z*(Hb/Ht=1/2)':>15} "
          f"{'z*(Gamma peak)':>15} {'z_c(boundary)':>13} {'unconv':>6}")
    for r in rows:
        f3 = lambda e: f"{r[e]:.3f}+-{r[e + '_sem']:.3f}"  # noqa: E731
        print(f"{r['W']:>3} {r['kappa']:>6.0e} {r['c']:>6.0f} {r['gamma']:>6.2f} "
              f"{f3('stress_drop'):>15} {f3('crossover'):>15} {f3('peak_nonaffinity'):>15} "
              f"{r['z_c_boundary']:>13.3f} {r['unconverged_events']:>6}")
    return 0


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quasistatic.plots import LABELS, _outside_legend, tex_number

    def lab(W, kappa, c=None):
        s = rf"$W = {W}$, $\kappa = {tex_number(kappa)}$"
        return s + (rf", $c = {c:g}$" if c is not None else "")

    fig, ax = plt.subplots(1, 2, figsize=(10, 5.2), layout="constrained")
    for (W, kappa, c) in sorted({(r["W"], r["kappa"], r["c"]) for r in rows}):
        sel = sorted((r for r in rows if (r["W"], r["kappa"], r["c"]) == (W, kappa, c)),
                     key=lambda r: r["gamma"])
        g = [r["gamma"] for r in sel]
        ax[0].errorbar(g, [r["crossover"] for r in sel],
                       yerr=[np.nan_to_num(r["crossover_sem"]) for r in sel], marker="o",
                       capsize=2, label="severing: " + lab(W, kappa, c))
        if c == 0 and any(np.isfinite(r["z_c_boundary"]) for r in sel):
            ls = {16: ":", 32: "--", 64: "-."}.get(W, "-")
            ax[0].plot(g, [r["z_c_boundary"] for r in sel], color="k", ls=ls, lw=1,
                       label=r"$z_c(\gamma)$ of incremental shear: " + lab(W, kappa))
        if c != 0:
            ax[1].errorbar(g, [r.get("crossover_shift", np.nan) for r in sel],
                           yerr=[r.get("crossover_shift_sem", 0) for r in sel], marker="o",
                           capsize=2, label="shift: " + lab(W, kappa, c))
    ax[0].set_xlabel(LABELS["gamma"])
    ax[0].set_ylabel(r"$z^*$ where $H_\mathrm{bend}/H = 1/2$")
    ax[0].set_title("transition connectivity: severing vs. shear", fontsize="medium")
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set_xlabel(LABELS["gamma"])
    ax[1].set_ylabel(r"$z^*(c) - z^*(0)$")
    ax[1].set_title(r"shift by force-dependent severing ($c$ in $1/\mu$)", fontsize="medium")
    fig.suptitle(r"error bars: mean $\pm$ 1 standard error over realizations",
                 fontsize="medium")
    _outside_legend(fig, ax, ncols=2)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_csv(csv_path, path):
    """Redraw the figure from a severing_vs_boundary.csv (e.g. docs/figures/)."""
    with open(csv_path) as f:
        rows = [{k: float(v) if v not in ("",) else np.nan for k, v in r.items()}
                for r in csv.DictReader(f)]
    for r in rows:
        r["W"] = int(r["W"])
    plot(rows, path)


if __name__ == "__main__":
    sys.exit(main())
