r"""Which definition of the nonaffinity, if any, peaks at the stress drop of a severing run?

The paper (its Fig. 5) says the stress drop along a severing run aligns with a peak in the
nonaffinity; with the package's Gamma (docs/theory.md, "Nonaffinity") the maximum lies near
z = 2.8, well below the drop (docs/validation.md, section 2).  This script runs c = 0
severing (``quasistatic.sever``: W = 32, z0 = 3.6, gamma = 0.2, kappa = 1e-5, records every
dz = 0.01 down to z = 2.6) and, because a run's records hold positions only at checkpoints,
**replays** every run: the topology of each relaxed record is rebuilt exactly from the run's
``severed`` and ``pruned`` lists, relaxed warm-started from the previous record (the first
from the affine state by kappa continuation, as ``sever`` does) and then evaluated with every
definition:

``Gamma_mean``   < |du - <du>|^2 > / gamma^2 over the nodes of the pruned network (the
                 package's ``nonaffinity``; equal to the run's column, a check of the replay);
``Gamma_N``      the same sum over all W^2 lattice nodes (the paper's "N the number of
                 nodes" read as the lattice size; proportional to the total sum, and to a
                 normalisation by the initial node count);
``Gamma_nomean`` as Gamma_mean without removing the mean translation;
``Gamma_lc``     Gamma_mean / l_c^2, l_c the mean bond length of the relaxed network;
``dGamma_dz``    -d Gamma_mean / dz along the run (central differences in z);
``dG_lr``        the differential nonaffinity at fixed topology, linear response
                 < |dx/dgamma - Y ex - <.>|^2 > over the pruned nodes
                 (:func:`quasistatic.shear.differential_nonaffinity`; the PRL 122, 188003
                 definition, eq. for delta Gamma there);
``dG_lr_N``      the same summed over the pruned nodes and divided by W^2;
``K``            the linear-response differential modulus (for reference).

Normalisation by gamma^2 is a constant factor at fixed gamma and moves no peak.  The z axis:
records hold the pruned z; the literature's ("diluted") axis is the pruned one shifted by the
boundary's diluted-to-pruned offset (docs/theory.md), which moves z* and every peak alike.

Per run, the transition z* (stress drop: sigma a decade below its start; energy crossover
H_bend/H_total = 1/2) and the location of the maximum of each definition are written to
``OUT/nonaffinity_definitions.json`` with the per-record curves; ``--plot`` draws
``OUT/nonaffinity_definitions.png`` (also done at the end of a run).

    python validation/nonaffinity_definitions.py             # 4 seeds, W = 32 (~10 CPU-min)
    python validation/nonaffinity_definitions.py --seeds 8   # more
    python validation/nonaffinity_definitions.py --smoke --out /tmp/x   # seconds (W = 8)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

import quasistatic as qs
from quasistatic.network import Network
from quasistatic.severing import SeverParams, initial_network
from quasistatic.shear import differential_nonaffinity, linear_response
from quasistatic.stress import observables
from quasistatic.transition import first_crossing, peak_location, stress_drop

DEFS = ("Gamma_mean", "Gamma_N", "Gamma_nomean", "Gamma_lc", "dGamma_dz", "dG_lr", "dG_lr_N")


def replay(res, p: SeverParams) -> dict:
    """Re-relax every relaxed record of a c = 0 run and evaluate every definition."""
    net = initial_network(p)
    rec = res.records
    X = net.lattice.X
    W2 = net.lattice.n_nodes
    active = net.active.copy()
    x = net.x.copy()
    state = None
    out = {k: [] for k in ("event", "z", "sigma_xy", "sigma_run", "bend_fraction",
                           "Gamma_run", "K", "converged", *DEFS) if k != "dGamma_dz"}
    for i, row in enumerate(rec):
        if i > 0:
            if row["severed"] >= 0:
                active[row["severed"]] = False
            active[np.asarray(res.pruned[i], int)] = False
        if not row["relaxed"] or not active.any():
            continue  # not a record, or nothing left (the run's last row; no observable)
        n = Network(net.lattice, active.copy(), p.gamma, p.mu, p.kappa, x.copy())
        m = n.model()
        opts = dict(kappa_continuation=True) if (i == 0 and p.kappa > 0) else {}
        r = qs.relax(m, n.x.ravel(), ftol=p.ftol, state=state if i else None, **opts)
        state = getattr(r, "state", None)
        x = r.x.reshape(-1, 2).copy()
        obs = observables(m, r.x, X)
        du = x - X
        du[:, 0] -= p.gamma * X[:, 1]
        du = du[m.used]
        s_mean = np.einsum("ij,ij->i", du - du.mean(axis=0), du - du.mean(axis=0)).sum()
        s_raw = np.einsum("ij,ij->i", du, du).sum()
        nu = int(m.used.sum())
        lc = _mean_bond_length(m, r.x)
        K, dxdg, _ = linear_response(m, r.x)
        dg = differential_nonaffinity(m, dxdg, X)
        g2 = p.gamma ** 2
        out["event"].append(int(row["event"]))
        out["z"].append(float(row["z"]))
        out["sigma_xy"].append(float(obs["sigma_xy"]))
        out["sigma_run"].append(float(row["sigma_xy"]))
        out["bend_fraction"].append(float(obs["bend_fraction"]))
        out["Gamma_run"].append(float(row["nonaffinity"]))
        out["K"].append(float(K))
        out["converged"].append(int(r.success))
        out["Gamma_mean"].append(float(s_mean / nu / g2))
        out["Gamma_N"].append(float(s_mean / W2 / g2))
        out["Gamma_nomean"].append(float(s_raw / nu / g2))
        out["Gamma_lc"].append(float(s_mean / nu / g2 / lc ** 2))
        out["dG_lr"].append(float(dg))
        out["dG_lr_N"].append(float(dg * nu / W2))
    z = np.asarray(out["z"])
    G = np.asarray(out["Gamma_mean"])
    out["dGamma_dz"] = (-np.gradient(G, z)).tolist() if len(z) > 2 else [math.nan] * len(z)
    return out


def _mean_bond_length(m, xflat) -> float:
    """Mean length of the model's bonds at positions ``xflat`` (units l0)."""
    d = m.bond_vectors(xflat)
    return float(np.mean(np.sqrt(np.einsum("ij,ij->i", d, d))))


def locate(curves: dict) -> dict:
    """z* by the stress drop and the crossover, and the z of the maximum of each definition
    (parabolic refinement; restricted to z above the end of the run's stress, i.e. records
    with sigma_xy > 1e-12, where the definitions are meaningful)."""
    z = np.asarray(curves["z"])
    s = np.asarray(curves["sigma_xy"])
    loc = dict(z_star_drop=stress_drop(z, s),
               z_star_crossover=first_crossing(z[::-1], np.asarray(curves["bend_fraction"])[::-1],
                                               0.5, direction=-1))
    alive = s > 1e-12
    for k in DEFS:
        y = np.asarray(curves[k], float)
        loc[f"peak_{k}"] = peak_location(z[alive], y[alive])
        loc[f"peak_{k}_all"] = peak_location(z, y)
    return loc


def near_peak(curves, loc, key, half=0.1, margin=0.05, z_star="z_star_drop"):
    """A peak of ``key`` at the transition?  Returns (z of the maximum within
    ``|z - z*| <= half``, NaN when that maximum is at the window's edge, i.e. no local peak;
    the largest value within ``margin`` of z* over the median on the stretching side
    (z > z* + margin, up to z0) and over the median on the bending side
    (z* - 0.3 < z < z* - margin)).  z0 = 3.6 lies only 0.1-0.15 above z*, so the stretching
    side is short."""
    z = np.asarray(curves["z"])
    y = np.asarray(curves[key], float)
    zs = loc[z_star]
    if not math.isfinite(zs):
        return math.nan, math.nan, math.nan
    w = np.abs(z - zs) <= half
    zp = peak_location(z[w], y[w])
    c = np.abs(z - zs) <= margin
    top = float(np.nanmax(y[c])) if c.any() else math.nan
    above = y[z > zs + margin]
    below = y[(z < zs - margin) & (z > zs - 0.3)]
    r_above = top / float(np.nanmedian(above)) if len(above) else math.nan
    r_below = top / float(np.nanmedian(below)) if len(below) else math.nan
    return zp, r_above, r_below


def summarize(runs) -> list[dict]:
    """Per definition: mean +- s.e. over runs of the global maximum (z > final collapse),
    the number of runs with a local peak within 0.1 of z*, and (medians over runs) the
    peak's height over the levels on either side (:func:`near_peak`)."""
    from quasistatic.transition import mean_sem

    out = []
    zd = [r["loc"]["z_star_drop"] for r in runs]
    zc = [r["loc"]["z_star_crossover"] for r in runs]
    for k in DEFS:
        near = [near_peak(r["curves"], r["loc"], k) for r in runs]
        gl = [r["loc"][f"peak_{k}"] for r in runs]
        m, s, n = mean_sem(gl)
        nz = [x[0] for x in near]
        out.append(dict(definition=k, z_max=m, z_max_sem=s, n=n,
                        z_max_minus_zstar=mean_sem(np.asarray(gl) - np.asarray(zd))[0],
                        local_peak_at_zstar=int(np.sum(np.isfinite(nz))), runs=len(runs),
                        z_local_peak=mean_sem(nz)[0],
                        height_over_stretching_side=float(np.nanmedian([x[1] for x in near])),
                        height_over_bending_side=float(np.nanmedian([x[2] for x in near]))))
    out.append(dict(definition="z*_stress_drop", z_max=mean_sem(zd)[0], z_max_sem=mean_sem(zd)[1],
                    n=len(zd)))
    out.append(dict(definition="z*_crossover", z_max=mean_sem(zc)[0], z_max_sem=mean_sem(zc)[1],
                    n=len(zc)))
    return out


def write_summary(runs, out_dir):
    import csv

    rows = summarize(runs)
    with open(os.path.join(out_dir, "nonaffinity_definitions_summary.csv"), "w",
              newline="") as f:
        w = csv.DictWriter(f, fieldnames=sorted({k for r in rows for k in r}))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print("  ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in r.items()))
    return rows


def plot(runs, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("sigma_xy", r"$\sigma_{xy}$ ($\mu/l_0$)", True),
              ("Gamma_mean", r"$\Gamma$ (pruned nodes)", True),
              ("Gamma_N", r"$\Gamma_N$ (over $W^2$ nodes)", True),
              ("dGamma_dz", r"$-d\Gamma/dz$", False),
              ("dG_lr", r"$\delta\Gamma$ (linear response, pruned nodes)", True),
              ("dG_lr_N", r"$\delta\Gamma_N$ (over $W^2$ nodes)", True)]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    for ax, (key, label, logy) in zip(axes.ravel(), panels):
        for i, r in enumerate(runs):
            c = f"C{i}"
            z = np.asarray(r["curves"]["z"])
            y = np.asarray(r["curves"][key], float)
            if logy:
                y = np.where(y > 0, y, np.nan)
            ax.plot(z, y, color=c, lw=1, label=f"seed {r['seed']}")
            zs = r["loc"]["z_star_drop"]
            if math.isfinite(zs):
                ax.axvline(zs, color=c, ls=":", lw=1)
            pk = r["loc"].get(f"peak_{key}")
            if pk is not None and math.isfinite(pk):
                ax.plot([pk], [np.interp(pk, z[::-1], y[::-1])], "v", color=c, ms=6)
            if key != "sigma_xy":
                zl = near_peak(r["curves"], r["loc"], key)[0]
                if math.isfinite(zl):
                    ax.plot([zl], [np.interp(zl, z[::-1], y[::-1])], "o", color=c, ms=6,
                            mfc="none")
        if logy:
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.invert_xaxis() if not ax.xaxis_inverted() else None
    for ax in axes[-1]:
        ax.set_xlabel("z (pruned network)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"c = 0 severing, W = {runs[0]['W']}, gamma = {runs[0]['gamma']}, "
                 f"kappa = {runs[0]['kappa']:g}, z_convention {runs[0].get('z_convention', 'pruned')}\n"
                 f"dotted: stress drop z*; triangles: maximum over the run (before the final "
                 f"collapse); circles: local maximum within 0.1 of z*", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--gamma", type=float, default=0.2)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--z0", type=float, default=3.6)
    ap.add_argument("--z-min", type=float, default=2.6)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--z-convention", default="pruned", choices=["pruned", "diluted"])
    ap.add_argument("--out", default="validation/out_nonaffinity")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--plot", action="store_true", help="only redraw from OUT's json")
    a = ap.parse_args(argv)
    js = os.path.join(a.out, "nonaffinity_definitions.json")
    if a.plot:
        with open(js) as f:
            runs = json.load(f)["runs"]
        plot(runs, os.path.join(a.out, "nonaffinity_definitions.png"))
        write_summary(runs, a.out)
        return 0
    if a.smoke:
        a.W, a.seeds, a.z0, a.z_min, a.kappa = 8, 1, 4.0, 3.0, 1e-4
    os.makedirs(a.out, exist_ok=True)
    runs = []
    for seed in range(a.seeds):
        t0 = time.process_time()
        p = SeverParams(W=a.W, z0=a.z0, gamma=a.gamma, kappa=a.kappa, c=0.0, seed=seed,
                        z_min=a.z_min, record_dz=0.01, on_fail="flag",
                        z_convention=a.z_convention)
        res = qs.sever(p, progress=False)
        t1 = time.process_time()
        curves = replay(res, p)
        loc = locate(curves)
        s_run = np.asarray(curves["sigma_run"])
        s_rep = np.asarray(curves["sigma_xy"])
        big = np.abs(s_run) > 1e-8
        dev = float(np.max(np.abs(s_rep[big] / s_run[big] - 1))) if big.any() else math.nan
        g_run, g_rep = np.asarray(curves["Gamma_run"]), np.asarray(curves["Gamma_mean"])
        gdev = np.abs(g_rep / g_run - 1)[big & np.isfinite(g_run)]
        runs.append(dict(W=a.W, gamma=a.gamma, kappa=a.kappa, z0=a.z0, seed=seed,
                         z_convention=a.z_convention, loc=loc, curves=curves,
                         replay_max_rel_dev_sigma=dev,
                         replay_frac_Gamma_within_1em4=float(np.mean(gdev < 1e-4)),
                         n_records=len(curves["z"]),
                         n_unconverged=int(len(curves["converged"]) - sum(curves["converged"])),
                         cpu_seconds_sever=t1 - t0, cpu_seconds_replay=time.process_time() - t1))
        print(f"seed {seed}: z*_drop={loc['z_star_drop']:.3f} z*_cross="
              f"{loc['z_star_crossover']:.3f} peaks " +
              " ".join(f"{k}={loc['peak_' + k]:.3f}" for k in DEFS) +
              f" (replay dev {dev:.2g}; {t1 - t0:.0f}+{time.process_time() - t1:.0f} s CPU)",
              flush=True)
        with open(js, "w") as f:
            json.dump(dict(runs=runs), f)
    plot(runs, os.path.join(a.out, "nonaffinity_definitions.png"))
    write_summary(runs, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
