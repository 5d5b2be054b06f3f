r"""Fits, collapse and figure for the samples of ``validation/critical_exponents.py``.

Estimators (dgamma = gamma - gamma_c with the per-realization kappa = 0 onset gamma_c):

* **f**: slope of log K against log dgamma at kappa = 0 above gamma_c, per realization, in a
  window [a, b] of dgamma (several windows reported: the sensitivity); mean +- s.e. over
  realizations (as Shivers et al. 2019 did: "a distribution of estimated f values using
  sample-specific K curves and gamma_c values").
* **phi, route 1 (below gamma_c)**: in the bending regime K = kappa |dgamma|^(f - phi)
  (their eq. 5, lambda = phi - f): slope of log(K/kappa) against log |dgamma| at the smallest
  kappa, per realization; phi = f - slope.
* **phi, route 2 (at gamma_c)**: K(gamma_c) ~ kappa^(f/phi): slope of log K(gamma_c) against
  log kappa, per realization; phi = f / slope.  Shivers et al. average the two routes.
* **phi, collapse**: with f fixed, the phi that minimises the mismatch between the curves of
  different kappa in the plane (log kappa/|dgamma|^phi, log K/|dgamma|^f), both branches,
  on the ensemble (geometric-mean) curves; also (f, phi) jointly; errors by bootstrap over
  realizations.

    python validation/critical_exponents_analysis.py [--out validation/out_exponents]
        [--figures docs/figures]
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys

import numpy as np

#: Shivers, Arzash, Sharma & MacKintosh, PRL 122, 188003 (2019), p. 3 and Figs. 2-3
#: (text of the authors' copy, assets/pdf/scaling.pdf in github.com/SArzash/SArzash.github.io):
#: triangular networks, z = 3.3, W = 140: "f = 0.73 +- 0.04", "phi = 2.26 +- 0.09"; below
#: gamma_c "K/kappa converges to a power law in |dgamma| with exponent f - phi ~ -1.5";
#: nu = 1.3 +- 0.2 from the finite-size scaling of the nonaffinity; hyperscaling f = d nu - 2.
PUBLISHED = dict(f=0.73, f_err=0.04, phi=2.26, phi_err=0.09, nu=1.3, nu_err=0.2,
                 source="Shivers et al., PRL 122, 188003 (2019)")
F_WINDOWS = [(1e-3, 0.2), (3e-3, 0.2), (1e-2, 0.2), (1e-2, 0.1), (3e-3, 3e-2), (3e-2, 0.2),
             (1e-2, 1.0), (0.1, 1.0), (0.2, 1.0)]
F_WINDOW_MAIN = (1e-2, 0.2)
BELOW_WINDOWS = [(1e-2, 0.2), (2e-2, 0.2), (1e-2, 0.1)]
BELOW_WINDOW_MAIN = (1e-2, 0.2)
#: points whose relaxation stopped at the iteration cap (``converged`` = 0) are left out of
#: every fit and mean unless ``--include-unconverged``
INCLUDE_UNCONVERGED = False


def load(out):
    with open(os.path.join(out, "critical_exponents_samples.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return [r for r in rows if "error" not in r]


def kappas_of(rows):
    ks = sorted({v["kappa"] for r in rows for k, v in r.items() if k.startswith("kappa=")})
    return ks


def slope(x, y, lo, hi):
    """Least-squares slope of log y on log x for lo <= x <= hi (finite, positive y)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x >= lo * (1 - 1e-9)) & (x <= hi * (1 + 1e-9)) & (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return math.nan
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def mean_sem(v):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return (float(v[0]) if len(v) else math.nan), math.nan, len(v)
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v))), len(v)


def kappa0_curve(r):
    """(dgamma, K, converged) at kappa = 0 above gamma_c, the main grid and, when present,
    the extension to larger strains (``critical_exponents.py --extend``)."""
    d = r["kappa0"]
    dg, K, c = list(d["dgamma"]), list(d["K"]), list(d["converged"])
    if "kappa0_high" in r:
        h = r["kappa0_high"]
        dg, K, c = dg + h["dgamma"], K + h["K"], c + h["converged"]
    return np.asarray(dg), np.asarray(K), np.asarray(c, bool)


def f_of(r, window):
    dg, K, ok = kappa0_curve(r)
    return slope(dg[ok], K[ok], *window)


def below_slope(r, kappa, window):
    d = r[f"kappa={kappa:g}"]
    dg = np.asarray(d["dgamma"])
    K = np.where(np.asarray(d["converged"], bool) | INCLUDE_UNCONVERGED, d["K"], np.nan)
    sel = dg < 0
    return slope(-dg[sel], K[sel] / kappa, *window)


def K_at_gc(r, kappas):
    out = []
    for k in kappas:
        d = r[f"kappa={k:g}"]
        dg = np.asarray(d["dgamma"])
        i = int(np.argmin(np.abs(dg)))
        ok = abs(dg[i]) < 1e-12 and (d["converged"][i] or INCLUDE_UNCONVERGED)
        out.append(d["K"][i] if ok else math.nan)
    return np.asarray(out, float)


def ensemble(rows, kappas):
    """Geometric means over realizations of K at each (kappa, dgamma): {kappa: (dg, K)},
    kappa = 0 included.  A dgamma missing in a realization (the grid below gamma_c stops at
    gamma > 0) is averaged over the realizations that have it."""
    res = {}
    for k in [0.0] + list(kappas):
        key = "kappa0" if k == 0.0 else f"kappa={k:g}"
        acc = {}
        for r in rows:
            if k == 0.0:
                dgs, Ks, cs = kappa0_curve(r)
            else:
                dgs, Ks, cs = r[key]["dgamma"], r[key]["K"], r[key]["converged"]
            for d, K, c in zip(dgs, Ks, cs):
                if not (c or INCLUDE_UNCONVERGED):
                    K = np.nan  # a relaxation stopped at the iteration cap
                acc.setdefault(round(d, 12), []).append(np.log(K) if K > 0 else np.nan)
        dg = np.array(sorted(acc))
        res[k] = (dg, np.exp(np.array([np.nanmean(acc[d]) for d in dg])))
    return res


def ensemble_mean_gc(rows, kappas):
    """The other reference point: arithmetic means over realizations of K at fixed strain
    gamma = <gamma_c> + dgamma (what Shivers et al. 2019 use for their collapse: "the mean of
    the resulting distribution, <gamma_c>, for our scaling analysis").  Each realization's
    curve is interpolated in (gamma, log K); at kappa = 0, K = 0 below its own gamma_c and
    K(gamma_c + dg_min) between gamma_c and gamma_c + dg_min (the jump of K at the onset).
    Only dgamma where every realization's curve covers the strain is kept."""
    gbar = float(np.mean([r["gamma_c"] for r in rows]))
    res = {}
    for k in [0.0] + list(kappas):
        key = "kappa0" if k == 0.0 else f"kappa={k:g}"
        grid = np.asarray(kappa0_curve(rows[0])[0] if k == 0.0 else rows[0][key]["dgamma"])
        vals = []
        for r in rows:
            if k == 0.0:
                dg, K, _ = kappa0_curve(r)
            else:
                dg, K = np.asarray(r[key]["dgamma"]), np.asarray(r[key]["K"])
            g = r["gamma_c"] + dg
            o = np.argsort(g)
            g, K = g[o], K[o]
            t = gbar + grid
            v = np.exp(np.interp(t, g, np.log(np.maximum(K, 1e-300))))
            v[(t < g[0]) | (t > g[-1])] = np.nan
            if k == 0.0:
                v[t < r["gamma_c"]] = 0.0
                v[(t >= r["gamma_c"]) & (t < g[0])] = K[0]
            vals.append(v)
        vals = np.array(vals)
        keep = np.all(np.isfinite(vals), axis=0)
        res[k] = (grid[keep], vals[:, keep].mean(axis=0))
    return res, gbar


def collapse_cost(ens, kappas, f, phi, dg_max=0.2):
    """Mean squared mismatch in log(K/|dg|^f) between pairs of kappa curves, interpolated
    in log(kappa/|dg|^phi) over their overlap, both branches (dgamma = 0 excluded)."""
    tot, n = 0.0, 0
    for sign in (+1, -1):
        curves = []
        for k in kappas:
            dg, K = ens[k]
            sel = (np.sign(dg) == sign) & (np.abs(dg) <= dg_max) & (K > 0)
            a = np.abs(dg[sel])
            u = np.log(k / a ** phi)
            v = np.log(K[sel] / a ** f)
            o = np.argsort(u)
            curves.append((u[o], v[o]))
        for i in range(len(curves)):
            for j in range(len(curves)):
                if i == j:
                    continue
                ui, vi = curves[i]
                uj, vj = curves[j]
                if len(uj) < 2:
                    continue
                m = (ui >= uj[0]) & (ui <= uj[-1])
                if m.any():
                    tot += float(np.sum((vi[m] - np.interp(ui[m], uj, vj)) ** 2))
                    n += int(m.sum())
    return tot / n if n >= 4 else math.inf


def best_phi(ens, kappas, f, grid=np.linspace(1.2, 4.0, 281)):
    c = np.array([collapse_cost(ens, kappas, f, p) for p in grid])
    i = int(np.argmin(c))
    return float(grid[i]), float(c[i])


def best_f_phi(ens, kappas, fgrid=np.linspace(0.05, 1.3, 51), pgrid=np.linspace(1.2, 4.0, 141)):
    best = (math.inf, math.nan, math.nan)
    for f in fgrid:
        for p in pgrid:
            c = collapse_cost(ens, kappas, f, p)
            if c < best[0]:
                best = (c, float(f), float(p))
    return best[1], best[2], best[0]


def analyse(rows, n_boot=200, seed=0):
    kappas = kappas_of(rows)
    res = dict(n=len(rows), kappas=kappas, W=rows[0]["W"], z_target=rows[0]["z_target"],
               z_mean=float(np.mean([r["z"] for r in rows])),
               gamma_c=mean_sem([r["gamma_c"] for r in rows]),
               seeds=[r["seed"] for r in rows],
               cpu_seconds=float(sum(r["cpu_seconds"] for r in rows)))
    res["f_windows"] = {f"{a:g}-{b:g}": mean_sem([f_of(r, (a, b)) for r in rows])
                        for a, b in F_WINDOWS}
    f_main = np.array([f_of(r, F_WINDOW_MAIN) for r in rows])
    res["f_per_sample"] = f_main.tolist()
    res["f"] = mean_sem(f_main)
    kmin = min(kappas)
    res["below_windows"] = {f"{a:g}-{b:g}": mean_sem([below_slope(r, kmin, (a, b)) for r in rows])
                            for a, b in BELOW_WINDOWS}
    res["below_by_kappa"] = {f"{k:g}": mean_sem([below_slope(r, k, BELOW_WINDOW_MAIN)
                                                 for r in rows]) for k in kappas}
    sb = np.array([below_slope(r, kmin, BELOW_WINDOW_MAIN) for r in rows])
    phi1 = f_main - sb
    res["phi_below_per_sample"] = phi1.tolist()
    res["phi_below"] = mean_sem(phi1)
    lk = np.log(kappas)
    kgc = np.array([K_at_gc(r, kappas) for r in rows])
    s_gc = np.array([slope(kappas, k, 0, np.inf) for k in kgc])
    # the two smallest-kappa decades only (closest to the kappa -> 0 limit)
    s_gc_low = np.array([slope(kappas[:3], k[:3], 0, np.inf) for k in kgc])
    res["Kgc_slope"] = mean_sem(s_gc)
    res["Kgc_slope_low"] = mean_sem(s_gc_low)
    phi2 = f_main / s_gc
    res["phi_gc_per_sample"] = phi2.tolist()
    res["phi_gc"] = mean_sem(phi2)
    res["phi_gc_low"] = mean_sem(f_main / s_gc_low)
    res["phi_two_routes"] = mean_sem(0.5 * (phi1 + phi2))
    ens = ensemble(rows, kappas)
    jump = []
    for r in rows:
        dg, K, _ = kappa0_curve(r)
        jump.append(K[np.argmin(dg)] / np.interp(0.2, dg, K))
    res["K_smallest_over_K_at_0.2"] = mean_sem(jump)
    res["f_ensemble"] = slope(ens[0.0][0], ens[0.0][1], *F_WINDOW_MAIN)
    res["phi_collapse"], res["collapse_cost"] = best_phi(ens, kappas, res["f"][0])
    res["phi_collapse_published_f"], _ = best_phi(ens, kappas, PUBLISHED["f"])
    res["collapse_cost_published"] = collapse_cost(ens, kappas, PUBLISHED["f"], PUBLISHED["phi"])
    # the same from the ensemble at fixed strain around <gamma_c>
    em, gbar = ensemble_mean_gc(rows, kappas)
    res["mean_gc"] = gbar
    res["f_mean_gc_windows"] = {f"{a:g}-{b:g}": slope(em[0.0][0], em[0.0][1], a, b)
                                for a, b in F_WINDOWS}
    fm = res["f_mean_gc_windows"][f"{F_WINDOW_MAIN[0]:g}-{F_WINDOW_MAIN[1]:g}"]
    res["f_mean_gc"] = fm
    res["phi_collapse_mean_gc"], res["collapse_cost_mean_gc"] = best_phi(em, kappas, fm)
    res["collapse_cost_mean_gc_published"] = collapse_cost(em, kappas, PUBLISHED["f"],
                                                           PUBLISHED["phi"])
    res["_ens_mean_gc"] = {str(k): (v[0].tolist(), v[1].tolist()) for k, v in em.items()}
    fj, pj, cj = best_f_phi(ens, kappas)
    res["joint_f"], res["joint_phi"], res["joint_cost"] = fj, pj, cj
    rng = np.random.default_rng(seed)
    bp, bf, bpj, bfm, bpm = [], [], [], [], []
    for _ in range(n_boot):
        idx = rng.integers(0, len(rows), len(rows))
        sub = [rows[i] for i in idx]
        e = ensemble(sub, kappas)
        fb = float(np.nanmean(f_main[idx]))
        bp.append(best_phi(e, kappas, fb)[0])
        bf.append(slope(e[0.0][0], e[0.0][1], *F_WINDOW_MAIN))
        em_b, _ = ensemble_mean_gc(sub, kappas)
        fmb = slope(em_b[0.0][0], em_b[0.0][1], *F_WINDOW_MAIN)
        bfm.append(fmb)
        bpm.append(best_phi(em_b, kappas, fmb)[0])
    res["phi_collapse_boot_sd"] = float(np.std(bp, ddof=1))
    res["f_ensemble_boot_sd"] = float(np.std(bf, ddof=1))
    res["f_mean_gc_boot_sd"] = float(np.nanstd(bfm, ddof=1))
    res["phi_collapse_mean_gc_boot_sd"] = float(np.nanstd(bpm, ddof=1))
    res["hyperscaling_nu"] = (res["f"][0] + 2) / 2  # f = d nu - 2, d = 2
    res["published"] = PUBLISHED
    res["_ens"] = {str(k): (v[0].tolist(), v[1].tolist()) for k, v in ens.items()}
    return res


def _collapse_panel(a, ens, kappas, f, phi):
    """K/|dgamma|^f against kappa/|dgamma|^phi per kappa on axes ``a`` (filled: above
    gamma_c, open: below); ``ens[kappa] = (dgamma, K)``."""
    for i, k in enumerate(kappas):
        dg, K = ens[k]
        for sign, mk in ((+1, "o"), (-1, "s")):
            sel = (np.sign(dg) == sign) & (K > 0)
            ad = np.abs(dg[sel])
            a.loglog(k / ad ** phi, K[sel] / ad ** f, mk, color=f"C{i}", ms=4,
                     mfc=f"C{i}" if sign > 0 else "none",
                     label=f"kappa = {k:g}" if sign > 0 else None)


def plot(rows, res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kappas = res["kappas"]
    ens = {float(k): (np.asarray(v[0]), np.asarray(v[1])) for k, v in res["_ens"].items()}
    fig, ax = plt.subplots(2, 3, figsize=(14, 8.5))
    a = ax[0, 0]
    for r in rows:
        a.loglog(*kappa0_curve(r)[:2], color="0.75", lw=0.8)
    dg, K = ens[0.0]
    a.loglog(dg, K, "ko-", ms=4, label="geometric mean")
    f = res["f"][0]
    lo, hi = F_WINDOW_MAIN
    sel = (dg >= lo) & (dg <= hi)
    c = np.exp(np.mean(np.log(K[sel]) - f * np.log(dg[sel])))
    xs = np.geomspace(lo, hi, 10)
    a.loglog(xs, 1.6 * c * xs ** f, "r-", label=f"slope f = {f:.2f} (fit {lo:g}-{hi:g})")
    a.loglog(xs, 0.6 * c * xs ** PUBLISHED["f"] * hi ** (f - PUBLISHED["f"]), "b--",
             label=f"slope {PUBLISHED['f']} (Shivers 2019)")
    a.set_xlabel(r"$\gamma - \gamma_c$")
    a.set_ylabel(r"$K$ ($\mu/l_0$), $\kappa = 0$")
    a.legend(fontsize=7)
    a.set_title(f"(a) kappa = 0, {res['n']} realizations, W = {res['W']}", fontsize=9)
    a = ax[0, 1]
    for i, k in enumerate(kappas):
        dg, K = ens[k]
        s = dg < 0
        a.loglog(-dg[s], K[s] / k, "o-", color=f"C{i}", ms=3, label=f"kappa = {k:g}")
    lam = res["below_by_kappa"][f"{min(kappas):g}"][0]
    xs = np.geomspace(*BELOW_WINDOW_MAIN, 10)
    dg, K = ens[min(kappas)]
    s = (dg < 0) & (-dg >= BELOW_WINDOW_MAIN[0])
    c = np.exp(np.mean(np.log(K[s] / min(kappas)) - lam * np.log(-dg[s])))
    a.loglog(xs, 2 * c * xs ** lam, "k-", lw=1, label=f"slope {lam:.2f} (= f - phi)")
    a.loglog(xs, 0.5 * c * xs ** -1.5 * BELOW_WINDOW_MAIN[1] ** (lam + 1.5), "b--", lw=1,
             label="slope -1.5 (Shivers 2019)")
    a.set_xlabel(r"$\gamma_c - \gamma$")
    a.set_ylabel(r"$K/\kappa$ below $\gamma_c$")
    a.legend(fontsize=7)
    a.set_title("(b) below gamma_c: K/kappa ~ |dgamma|^(f - phi)", fontsize=9)
    a = ax[0, 2]
    kg = np.array([K_at_gc(r, kappas) for r in rows])
    for row in kg:
        a.loglog(kappas, row, color="0.75", lw=0.8)
    gm = np.exp(np.nanmean(np.log(kg), axis=0))
    a.loglog(kappas, gm, "ko-", ms=4, label="geometric mean")
    s = res["Kgc_slope"][0]
    a.loglog(kappas, gm[0] * (np.asarray(kappas) / kappas[0]) ** s, "r-",
             label=f"slope f/phi = {s:.3f}")
    a.loglog(kappas, 0.5 * gm[0] * (np.asarray(kappas) / kappas[0]) **
             (PUBLISHED["f"] / PUBLISHED["phi"]), "b--", label="slope 0.73/2.26 = 0.323")
    a.set_xlabel(r"$\kappa$ ($\mu l_0^2$)")
    a.set_ylabel(r"$K(\gamma_c)$ ($\mu/l_0$)")
    a.legend(fontsize=7)
    a.set_title("(c) at gamma_c: K ~ kappa^(f/phi)", fontsize=9)
    for a, (f, phi, title) in zip(ax[1, :2], [
            (res["f"][0], res["phi_collapse"], "(d) collapse, this work: f = {:.2f}, phi = {:.2f}"),
            (PUBLISHED["f"], PUBLISHED["phi"], "(e) collapse, published: f = {:.2f}, phi = {:.2f}")]):
        _collapse_panel(a, ens, kappas, f, phi)
        a.set_xlabel(r"$\kappa/|\Delta\gamma|^\phi$")
        a.set_ylabel(r"$K/|\Delta\gamma|^f$")
        a.set_title(title.format(f, phi) + "\nfilled: above gamma_c, open: below", fontsize=9)
        a.legend(fontsize=7)
    a = ax[1, 2]
    labels = list(res["f_windows"])
    vals = [res["f_windows"][k] for k in labels]
    a.errorbar(range(len(labels)), [v[0] for v in vals], yerr=[v[1] for v in vals], fmt="ko",
               capsize=3)
    a.axhspan(PUBLISHED["f"] - PUBLISHED["f_err"], PUBLISHED["f"] + PUBLISHED["f_err"],
              color="b", alpha=0.2, label="Shivers 2019: 0.73 +- 0.04")
    a.set_xticks(range(len(labels)))
    a.set_xticklabels(labels, rotation=30, fontsize=7)
    a.set_xlabel(r"fit window in $\gamma - \gamma_c$")
    a.set_ylabel("f (mean +- s.e. over realizations)")
    a.legend(fontsize=7)
    a.set_title("(f) sensitivity of f to the fit window", fontsize=9)
    fig.suptitle(f"Critical exponents at nominal z = {res['z_target']} (diluted convention, "
                 f"simulated z = {res['z_mean']:.3f}), W = {res['W']}; dgamma from each "
                 f"realization's kappa = 0 onset", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_mean_gc(res, path):
    """K at kappa = 0 and the collapse for the ensemble at fixed strain around <gamma_c>."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    em = {float(k): (np.asarray(v[0]), np.asarray(v[1])) for k, v in res["_ens_mean_gc"].items()}
    kappas = res["kappas"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.6))
    dg, K = em[0.0]
    s = dg > 0
    ax[0].loglog(dg[s], K[s], "ko-", ms=4, label="kappa = 0")
    for i, k in enumerate(kappas):
        d, Kk = em[k]
        ax[0].loglog(d[d > 0], Kk[d > 0], "-", color=f"C{i}", lw=1, label=f"kappa = {k:g}")
    f = res["f_mean_gc"]
    xs = np.geomspace(*F_WINDOW_MAIN, 10)
    ax[0].loglog(xs, 1.5 * np.interp(0.2, dg[s], K[s]) * (xs / 0.2) ** f, "r-",
                 label=f"slope {f:.2f} (fit {F_WINDOW_MAIN[0]:g}-{F_WINDOW_MAIN[1]:g})")
    ax[0].set_xlabel(r"$\gamma - \langle\gamma_c\rangle$")
    ax[0].set_ylabel(r"$\langle K \rangle$ ($\mu/l_0$)")
    ax[0].legend(fontsize=7)
    ax[0].set_title(f"(a) mean K at fixed strain, <gamma_c> = {res['mean_gc']:.4f}", fontsize=9)
    for a, (f, phi, t) in zip(ax[1:], [
            (res["f_mean_gc"], res["phi_collapse_mean_gc"], "(b) best collapse: f = {:.2f}, phi = {:.2f}"),
            (PUBLISHED["f"], PUBLISHED["phi"], "(c) published: f = {:.2f}, phi = {:.2f}")]):
        _collapse_panel(a, em, kappas, f, phi)
        a.set_xlabel(r"$\kappa/|\gamma - \langle\gamma_c\rangle|^\phi$")
        a.set_ylabel(r"$\langle K\rangle/|\gamma - \langle\gamma_c\rangle|^f$")
        a.set_title(t.format(f, phi) + "; filled above, open below", fontsize=9)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--out", default="validation/out_exponents")
    ap.add_argument("--figures", default=None, help="also copy figure and CSV there")
    ap.add_argument("--boot", type=int, default=200)
    ap.add_argument("--include-unconverged", action="store_true")
    a = ap.parse_args(argv)
    global INCLUDE_UNCONVERGED
    INCLUDE_UNCONVERGED = a.include_unconverged
    rows = load(a.out)
    if len(rows) < 2:
        print("need at least 2 realizations", file=sys.stderr)
        return 1
    res = analyse(rows, n_boot=a.boot)
    dirs = [a.out] + ([a.figures] if a.figures else [])
    for d in dirs:
        os.makedirs(d, exist_ok=True)
        plot(rows, res, os.path.join(d, "critical_exponents.png"))
        plot_mean_gc(res, os.path.join(d, "critical_exponents_mean_gc.png"))
        with open(os.path.join(d, "critical_exponents_ensemble.csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["kappa", "dgamma", "K_geometric_mean", "n_realizations"])
            for k, (dg, K) in res["_ens"].items():
                for x, y in zip(dg, K):
                    w.writerow([k, f"{x:.6g}", f"{y:.6g}", res["n"]])
    with open(os.path.join(a.out, "critical_exponents.json"), "w") as f:
        json.dump({k: v for k, v in res.items() if not k.startswith("_")}, f, indent=1)
    show = {k: v for k, v in res.items() if not k.startswith("_") and "per_sample" not in k}
    print(json.dumps(show, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
