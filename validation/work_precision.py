"""Work-precision study of the relaxation methods (issue 3, item 6).

For each case (W, z, kappa, gamma, start) and each method, relax with a ladder of force
tolerances and record wall time against the error of the energy H and of the shear stress
sigma_xy (virial / area) relative to a reference: the tightest converged Newton answer
from the same start (ftol = 1e-12).  Starts: 'cold' = affine state; 'warm' = a relaxed
state after one random bond cut (the severing scene).  Writes a CSV and PNG plots.

Methods: newton+factor (qdldl, the default), newton+superlu, newton+amg, newton+jacobi,
fire, fire2, lbfgs.
Different methods may end in different local minima (issue 3); their errors then plateau
at the distance between minima, which the plots show as such.

Usage (modest default grid; --full for the issue's grid, hours on 2 cores):
    python validation/work_precision.py --out validation/out/work_precision
"""
from __future__ import annotations

import argparse
import csv
import itertools
import os
import time

import numpy as np

import quasistatic as q
from quasistatic.solvers import relax

METHODS = {
    "newton+factor": dict(method="newton", preconditioner="factor"),  # qdldl (default)
    "newton+superlu": dict(method="newton", preconditioner="superlu"),
    "newton+amg": dict(method="newton", preconditioner="amg"),
    "newton+jacobi": dict(method="newton", preconditioner="jacobi"),
    "fire": dict(method="fire"),
    "fire2": dict(method="fire2"),
    "lbfgs": dict(method="lbfgs"),
}
FTOLS = [1e-4, 1e-6, 1e-8, 1e-10]


def sigma_xy(model, x):
    return float(model.virial(x)[0, 1] / model.box.area)


def start_state(W, z, kappa, gamma, start, seed):
    net = q.make_network(W, z, kappa=kappa, gamma=gamma, seed=seed)
    m = net.model()
    x0 = net.x.ravel()
    if start == "cold":
        return m, x0
    r = relax(m, x0, kappa_continuation=True)
    rng = np.random.default_rng(seed + 1)
    net.active[rng.choice(np.flatnonzero(net.active))] = False
    net.prune()
    return net.model(), r.x


def run_case(W, z, kappa, gamma, start, seed, methods, max_seconds, writer, log=print):
    m, x0 = start_state(W, z, kappa, gamma, start, seed)
    ref = relax(m, x0, ftol=1e-12)
    if not ref.success:
        ref = relax(m, x0, ftol=1e-11)
    E_ref, s_ref = ref.energy, sigma_xy(m, ref.x)
    for name in methods:
        kw = METHODS[name]
        for ftol in FTOLS:
            opts = dict(kw)
            if kw["method"] in ("fire", "fire2", "lbfgs"):
                # a wall-time budget expressed as a step cap (about 1.5 ms per step at W=64)
                opts["maxiter"] = int(max_seconds / (1.5e-3 * (W / 64) ** 2))
            else:
                opts["maxiter"] = 2000
            t = time.perf_counter()
            r = relax(m, x0, ftol=ftol, **opts)
            dt = time.perf_counter() - t
            row = dict(W=W, z=z, kappa=kappa, gamma=gamma, start=start, method=name,
                       ftol=ftol, time=dt, success=bool(r.success), fmax=r.fmax,
                       err_H=abs(r.energy - E_ref) / abs(E_ref),
                       err_sigma=abs(sigma_xy(m, r.x) - s_ref) / abs(s_ref),
                       nit=r.nit, fire_iters=r.get("fire_iters", 0), status=r.status)
            writer.writerow(row)
            log(f"{W} {z} {kappa:g} {gamma} {start:4s} {name:14s} ftol={ftol:.0e} "
                f"t={dt:7.2f}s errH={row['err_H']:.1e} errS={row['err_sigma']:.1e} "
                f"fmax={r.fmax:.1e} ok={r.success}")
            if dt > max_seconds:
                break  # tighter tolerances would only take longer


#: relative errors below this are not resolved: the reference is relaxed to ftol = 1e-12
#: and its H and sigma_xy carry rounding of a sum over ~1e4 terms
ERR_FLOOR = 1e-13


def plot(csv_path, out_prefix):
    """One figure per quantity (error of H, of sigma_xy, max |force|), one panel per case,
    one legend for all panels; errors below :data:`ERR_FLOOR` are drawn on the floor with
    open markers (not resolved), not as values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quasistatic.plots import _outside_legend, param_title

    rows = list(csv.DictReader(open(csv_path)))
    cases = sorted({(r["W"], r["z"], r["kappa"], r["gamma"], r["start"]) for r in rows})
    specs = (("err_H", r"$|H - H_\mathrm{ref}|/H_\mathrm{ref}$", True),
             ("err_sigma", r"$|\sigma_{xy} - \sigma_{xy}^\mathrm{ref}|/\sigma_{xy}^\mathrm{ref}$",
              True),
             ("fmax", r"$\max|f|$ at exit [$\mu$]", False))
    for key, label, floored in specs:
        n = len(cases)
        cols = min(2, n)
        nrows = int(np.ceil(n / cols))
        fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 3.9 * nrows + 1.0),
                                 squeeze=False, layout="constrained")
        for ax, case in zip(axes.flat, cases):
            for i, name in enumerate(METHODS):
                rr = [r for r in rows if (r["W"], r["z"], r["kappa"], r["gamma"], r["start"])
                      == case and r["method"] == name]
                if not rr:
                    continue
                t = np.array([float(r["time"]) for r in rr])
                e = np.array([float(r[key]) for r in rr])
                color = f"C{i}"
                if floored:
                    low = e < ERR_FLOOR
                    ax.loglog(t, np.maximum(e, ERR_FLOOR), "-", color=color, lw=1)
                    ax.loglog(t[~low], e[~low], "o", color=color, ms=4, label=name)
                    ax.loglog(t[low], np.full(low.sum(), ERR_FLOOR), "o", mfc="none",
                              color=color, ms=5)
                else:
                    ax.loglog(t, e, "o-", color=color, ms=4, label=name)
            if floored:
                ax.set_ylim(bottom=ERR_FLOOR / 3)
                ax.axhspan(ERR_FLOOR / 3, ERR_FLOOR, color="0.85", lw=0, zorder=0,
                           label=r"not resolved ($< 10^{-13}$; open markers: on the floor)")
            W, z, kappa, gamma, start = case
            ax.set_title(param_title(dict(W=int(W), z=float(z), kappa=float(kappa),
                                          gamma=float(gamma)), keys=("W", "z", "kappa", "gamma"))
                         + f", {start} start", fontsize="medium")
            ax.set_xlabel("wall time [s]")
            ax.set_ylabel(label)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle("work-precision of the relaxation methods (force tolerances "
                     + ", ".join(f"{f:.0e}" for f in FTOLS) + ")", fontsize="medium")
        _outside_legend(fig, axes, ncols=4)
        fig.savefig(f"{out_prefix}_{key}.png", dpi=110)
        plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="validation/out/work_precision")
    ap.add_argument("--full", action="store_true", help="the issue's full grid")
    ap.add_argument("--W", type=int, nargs="+", default=[32])
    ap.add_argument("--max-seconds", type=float, default=30.0)
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--plot-only", metavar="CSV",
                    help="only redraw OUT_{err_H,err_sigma,fmax}.png from a CSV "
                         "(e.g. docs/figures/work_precision.csv)")
    a = ap.parse_args(argv)
    if a.plot_only:
        os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
        plot(a.plot_only, a.out)
        print("wrote", a.out + "_{err_H,err_sigma,fmax}.png")
        return
    if a.full:
        grid = itertools.product([32, 64, 128], [3.3, 3.6], [1e-5, 1e-4], [0.05, 0.2],
                                 ["cold", "warm"])
    else:
        grid = itertools.product(a.W, [3.3], [1e-5], [0.2], ["cold", "warm"])
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    csv_path = a.out + ".csv"
    fields = ["W", "z", "kappa", "gamma", "start", "method", "ftol", "time", "success", "fmax",
              "err_H", "err_sigma", "nit", "fire_iters", "status"]
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for W, z, kappa, gamma, start in grid:
            run_case(W, z, kappa, gamma, start, a.seed, a.methods, a.max_seconds, w)
            f.flush()
    plot(csv_path, a.out)
    print("wrote", csv_path, "and", a.out + "_{err_H,err_sigma,fmax}.png")


if __name__ == "__main__":
    main()
