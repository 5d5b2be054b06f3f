"""The incremental-shear phase boundary gamma_c(z) and its inverse z_c(gamma).

For every (W, kappa, z, seed) a network is built at connectivity z and sheared quasi-statically
(log-spaced strains, refined where K changes fast).  Estimators of gamma_c per sample:

* kappa > 0: ``peak_dGamma`` (peak of the differential nonaffinity), ``crossover`` (first
  strain where H_bend/H_total falls below 1/2), ``K_departure`` (first strain where K exceeds
  ten times its small-strain bending plateau);
* kappa = 0: ``onset`` (smallest strain with sigma_xy > 1e-9 mu/l0, by bisection in log gamma).

Means and standard errors over seeds, per W (finite-size effects show as a W dependence), are
written to ``OUT/phase_boundary.csv`` (per sample), ``OUT/phase_boundary_summary.csv``,
``OUT/phase_boundary.json`` (also z_c(gamma) by inverse interpolation of the mean curve) and
``OUT/phase_boundary.png``.

    python validation/phase_boundary.py              # default scale (see --help)
    python validation/phase_boundary.py --smoke      # seconds: W=8, two z, one seed
    python validation/phase_boundary.py --scale 2    # 2x the seeds, adds W=64
    python validation/phase_boundary.py --z-convention diluted --kappa 0 --W 64 \
        --z 3.0 3.2 3.3 3.4 3.6 3.8 --seeds 16 --out validation/out_lit   # the literature's z

``--z-convention`` (``pruned``, the default, or ``diluted``, the literature's) is the z-counting
convention of :func:`quasistatic.make_network`; one study (one ``OUT``) uses one convention.
Every sample records its nominal ``z_target``, the diluted count ``z_diluted`` and the
connectivity ``z`` of the network actually sheared (pruned).  Each sample is appended to
``OUT/phase_boundary_samples.jsonl`` as soon as it is done, so a killed study loses nothing;
``--resume`` skips the samples already there.  Jobs run seed-major (every z at seed 0, then
every z at seed 1, ...), so a study stopped early has the same number of seeds at every z.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import quasistatic as qs
from quasistatic.network import Z_CONVENTIONS
from quasistatic.shear import shear, strain_schedule
from quasistatic.transition import (departure, first_crossing, mean_sem, onset_by_bisection,
                                    peak_location)

ESTIMATORS_K = ("peak_dGamma", "crossover", "K_departure")
#: the published kappa = 0 critical strain at z = 3.3 (triangular lattice, W = 140, 50
#: realizations): Shivers, Arzash, Sharma & MacKintosh, PRL 122, 188003 (2019), Fig. 2(a)
#: inset, read off the figure's vector graphics (docs/validation.md, section 1b): the mean
#: line at 0.2426; the plotted histogram (counts 2, 5, 17, 18, 6, 2) has standard deviation
#: 0.0082, i.e. a standard error of the mean of 0.0012.
PUBLISHED = dict(z=3.3, gamma_c=0.243, sd=0.0082, sem=0.0012, W=140, n=50,
                 source="Shivers et al., PRL 122, 188003 (2019), Fig. 2(a) inset")
GAMMAS_OF_INTEREST = (0.05, 0.1, 0.2, 0.3)


def sample(job):
    """One realization; an error is recorded (NaN estimates), it does not stop the study."""
    t0 = time.perf_counter()
    try:
        return _sample(job, t0)
    except Exception as exc:  # noqa: BLE001  (reported in the CSV and the log)
        W, kappa, z, seed = job[:4]
        return dict(W=W, kappa=kappa, z_target=z, z=math.nan, seed=seed,
                    z_convention=job[7] if len(job) > 7 else "pruned",
                    error=f"{type(exc).__name__}: {exc}", seconds=time.perf_counter() - t0)


def _sample(job, t0):
    W, kappa, z, seed, gmin, gmax, spd = job[:7]
    conv = job[7] if len(job) > 7 else "pruned"
    net = qs.make_network(W, z, kappa=kappa, gamma=0.0, seed=seed, z_convention=conv)
    out = dict(W=W, kappa=kappa, z_target=z, z=net.z, seed=seed, z_convention=conv,
               z_diluted=net.info["z_diluted"], gamma_max=gmax)
    if kappa > 0:
        res = shear(net, strain_schedule(gmin, gmax, spd), refine=True, refine_factor=2.0,
                    max_refine=2, on_fail="flag")
        r = res.records
        out["peak_dGamma"] = peak_location(r["gamma"], r["diff_nonaffinity"], log=True)
        out["crossover"] = first_crossing(r["gamma"], r["bend_fraction"], 0.5, log=True)
        out["K_departure"] = departure(r["gamma"], r["K"], factor=10.0, n_plateau=3)
        out["n_steps"] = len(r)
        out["all_converged"] = bool(np.all(r["converged"] == 1))
    else:
        cache = {}
        unconverged = []

        def stress(g):
            # warm start from the nearest strain already relaxed below g
            below = [k for k in cache if k <= g]
            n = net.copy()
            if below:
                k0 = max(below)
                n.x, n.gamma = cache[k0].copy(), k0
            n.set_gamma(g, affine=True)
            m = n.model()
            rr = qs.relax(m, n.x.ravel(), ftol=1e-11)
            if not rr.success:  # near gamma_c relaxations slow down critically
                unconverged.append(g)
            cache[g] = rr.x.reshape(-1, 2)
            return qs.stress_tensor(m, rr.x)[0, 1]

        out["onset"] = onset_by_bisection(stress, gmin, gmax, threshold=1e-9, rtol=2e-3)
        out["n_steps"] = len(cache)
        out["n_unconverged"] = len(unconverged)
    out["seconds"] = time.perf_counter() - t0
    return out


def summarize(rows):
    keys = sorted({(r["W"], r["kappa"], r["z_target"]) for r in rows})
    summary = []
    for W, kappa, z in keys:
        sel = [r for r in rows if (r["W"], r["kappa"], r["z_target"]) == (W, kappa, z)
               and "error" not in r]
        if not sel:
            continue
        ests = ESTIMATORS_K if kappa > 0 else ("onset",)
        for e in ests:
            m, s, n = mean_sem([r.get(e, math.nan) for r in sel])
            zd = [r.get("z_diluted", math.nan) for r in sel]
            summary.append(dict(W=W, kappa=kappa, z=float(np.mean([r["z"] for r in sel])),
                                z_target=z, estimator=e, gamma_c=m, sem=s, n=n,
                                n_samples=len(sel),
                                z_convention=sel[0].get("z_convention", "pruned"),
                                z_diluted=float(np.mean(zd))))
    return summary


def invert(summary, gammas=GAMMAS_OF_INTEREST):
    """z_c(gamma) by linear interpolation of the mean gamma_c(z): the first crossing of
    gamma walking down from the highest z (noisy curves can cross again at low z)."""
    out = {}
    for W, kappa, e in sorted({(s["W"], s["kappa"], s["estimator"]) for s in summary}):
        pts = sorted((s["z"], s["gamma_c"]) for s in summary
                     if (s["W"], s["kappa"], s["estimator"]) == (W, kappa, e)
                     and np.isfinite(s["gamma_c"]))
        pts = pts[::-1]  # from high z down: gamma_c grows as z falls from isostaticity
        zc = {}
        for g in gammas:
            val = math.nan
            for (z1, g1), (z2, g2) in zip(pts, pts[1:]):
                if (g1 - g) * (g2 - g) <= 0 and g1 != g2:
                    val = z1 + (g - g1) * (z2 - z1) / (g2 - g1)
                    break
            zc[str(g)] = val
        out[f"W={W},kappa={kappa:g},{e}"] = zc
    return out


def threshold_fit(summary, z_from=3.2):
    """Fit gamma_c = a (z0 - z)^b to the mean curve at z >= ``z_from`` (weighted by the
    standard errors) per (W, kappa, estimator): ``z0`` is where the strain threshold
    extrapolates to zero, to be set beside the central-force isostatic point z = 2d = 4
    (Maxwell) and the rigidity-percolation threshold of the generic bond-diluted triangular
    lattice, p_c = 0.6602, i.e. z = 6 p_c = 3.961 (Jacobs & Thorpe, PRL 75, 4051 (1995)).
    Returns {key: dict(a, z0, z0_err, b, b_err, n)} (NaN where the fit fails)."""
    from scipy.optimize import curve_fit

    out = {}
    for W, kappa, e in sorted({(s["W"], s["kappa"], s["estimator"]) for s in summary}):
        pts = sorted((s["z"], s["gamma_c"], s["sem"]) for s in summary
                     if (s["W"], s["kappa"], s["estimator"]) == (W, kappa, e)
                     and s["z_target"] >= z_from and np.isfinite(s["gamma_c"])
                     and s["gamma_c"] > 0)
        res = dict(a=math.nan, z0=math.nan, z0_err=math.nan, b=math.nan, b_err=math.nan,
                   n=len(pts))
        if len(pts) >= 4:
            z, g, err = (np.array(v, float) for v in zip(*pts))
            err = np.where(np.isfinite(err) & (err > 0), err, 0.1 * g)

            def model(z, a, z0, b):
                return a * np.clip(z0 - z, 1e-9, None) ** b

            try:
                p, C = curve_fit(model, z, g, p0=(0.5, 4.0, 1.0), sigma=err,
                                 absolute_sigma=True, maxfev=20000)
                sd = np.sqrt(np.diag(C))
                res.update(a=float(p[0]), z0=float(p[1]), z0_err=float(sd[1]), b=float(p[2]),
                           b_err=float(sd[2]))
            except (RuntimeError, ValueError):
                pass
        out[f"W={W},kappa={kappa:g},{e}"] = res
    return out


#: readable names of the estimators (figure legends)
ESTIMATOR_NAMES = {
    "peak_dGamma": r"peak of $\delta\Gamma$",
    "crossover": r"$H_\mathrm{bend}/H = 1/2$",
    "K_departure": r"$K$ leaves its bending plateau ($10\times$)",
    "onset": r"onset: $\sigma_{xy} > 10^{-9}\,\mu/\ell_0$",
}


def plot(summary, path):
    """One panel per kappa; colour = estimator, marker and line style = W."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quasistatic.plots import LABELS, _outside_legend, param_title

    kappas = sorted({s["kappa"] for s in summary})
    Ws = sorted({s["W"] for s in summary})
    ests = list(ESTIMATORS_K) + ["onset"]
    colors = dict(zip(ests, ("C0", "C1", "C2", "C3")))
    markers = dict(zip(Ws, "os^Dv"))
    styles = dict(zip(Ws, ("-", "--", ":", "-.", "-")))
    fig, axes = plt.subplots(1, len(kappas), figsize=(4.2 * len(kappas), 4.8), sharey=True,
                             squeeze=False, layout="constrained")
    for ax, kappa in zip(axes[0], kappas):
        for W, e in sorted({(s["W"], s["estimator"]) for s in summary if s["kappa"] == kappa}):
            pts = sorted((s for s in summary if (s["W"], s["kappa"], s["estimator"]) ==
                          (W, kappa, e)), key=lambda s: s["z"])
            err = [0 if not np.isfinite(s["sem"]) else s["sem"] for s in pts]
            ax.errorbar([s["z"] for s in pts], [s["gamma_c"] for s in pts], yerr=err,
                        marker=markers.get(W, "o"), ls=styles.get(W, "-"), ms=3, capsize=2,
                        color=colors.get(e, "k"), label=f"{ESTIMATOR_NAMES.get(e, e)}, W = {W}")
        ax.set_title(param_title(dict(kappa=kappa), keys=("kappa",)), fontsize="medium")
        ax.set_xlabel(LABELS["z"])
        ax.set_yscale("log")
    axes[0][0].set_ylabel(r"$\gamma_c$ (strain at the rigidity transition)")
    fig.suptitle("incremental-shear phase boundary; error bars: mean $\\pm$ 1 standard "
                 "error over realizations", fontsize="medium")
    _outside_legend(fig, axes, ncols=3)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_literature(summary, path, reference=None):
    """kappa = 0 onset under the literature's convention against the published point.

    Filled markers: gamma_c against the nominal z (the literature's axis, ``z_target``); open
    markers: the same samples against the z of the network simulated (pruned).  ``reference``:
    optional summary rows of a study under the "pruned" convention (drawn on the simulated
    axis, where both conventions must agree)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 4.2))
    rows = [s for s in summary if s["kappa"] == 0 and s["estimator"] == "onset"]
    for k, W in enumerate(sorted({s["W"] for s in rows})):
        pts = sorted((s for s in rows if s["W"] == W), key=lambda s: s["z_target"])
        err = [0 if not np.isfinite(s["sem"]) else s["sem"] for s in pts]
        c = f"C{k}"
        n = "/".join(sorted({str(s["n"]) for s in pts}))
        ax.errorbar([s["z_target"] for s in pts], [s["gamma_c"] for s in pts], yerr=err,
                    marker="os^"[k % 3], color=c, capsize=2, ms=4,
                    label=f"W={W}, n={n}: vs nominal z (diluted count)")
        ax.errorbar([s["z"] for s in pts], [s["gamma_c"] for s in pts], yerr=err,
                    marker="os^"[k % 3], mfc="none", ls=":", color=c, capsize=2, ms=4,
                    label=f"W={W}: same, vs z simulated (pruned)")
    if reference:
        ref = sorted((s for s in reference if s["kappa"] == 0 and s["estimator"] == "onset"),
                     key=lambda s: s["z"])
        for W in sorted({s["W"] for s in ref}):
            pts = [s for s in ref if s["W"] == W]
            ax.errorbar([s["z"] for s in pts], [s["gamma_c"] for s in pts],
                        yerr=[s["sem"] for s in pts], color="0.5", lw=0.8, capsize=2,
                        label=f"'pruned' convention, W={int(W)} (docs/figures)")
    P = PUBLISHED
    ax.errorbar([P["z"]], [P["gamma_c"]], yerr=[P["sd"]], marker="*", ms=11, color="k",
                capsize=3, ls="none", label=f"published, W={P['W']}, n={P['n']} (bar: s.d.)")
    ax.set_xlabel("z")
    ax.set_ylabel(r"$\gamma_c$ (kappa = 0 onset)")
    ax.set_title("critical strain, literature's z convention", fontsize="medium")
    ax.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--z", type=float, nargs="+",
                    default=[2.8, 3.0, 3.2, 3.4, 3.6, 3.8, 3.9])
    ap.add_argument("--kappa", type=float, nargs="+", default=[0.0, 1e-6, 1e-5])
    ap.add_argument("--seeds", type=int, default=3, help="realizations per point (default 3)")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply the seeds; >= 2 also adds W=64, >= 8 W=128")
    ap.add_argument("--gamma-min", type=float, default=1e-3)
    ap.add_argument("--gamma-max", type=float, default=2.0)
    ap.add_argument("--steps-per-decade", type=int, default=8)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="validation/out")
    ap.add_argument("--smoke", action="store_true", help="tiny run for the test suite")
    ap.add_argument("--plot-summary", metavar="SUMMARY.csv",
                    help="only redraw the figure from a phase_boundary_summary.csv "
                         "(e.g. docs/figures/) into OUT/phase_boundary.png")
    ap.add_argument("--z-convention", default="pruned", choices=list(Z_CONVENTIONS),
                    help="where the target z is counted: 'pruned' (the simulated network, "
                         "default) or 'diluted' (before pruning, the literature's)")
    ap.add_argument("--resume", action="store_true",
                    help="skip samples already in OUT/phase_boundary_samples.jsonl")
    ap.add_argument("--resummarize", action="store_true",
                    help="recompute summary, z_c and figure from OUT/phase_boundary.csv")
    ap.add_argument("--append", action="store_true",
                    help="keep the samples already in OUT/phase_boundary.csv and add these "
                         "(a sample with the same W, kappa, z, seed is replaced), e.g. "
                         "--W 64 --kappa 1e-5 --append to add a size to a finished study")
    a = ap.parse_args(argv)
    if a.plot_summary:
        with open(a.plot_summary) as f:
            summ = [{k: (v if k == "estimator" else float(v)) for k, v in r.items()}
                    for r in csv.DictReader(f)]
        for r in summ:
            r["W"] = int(r["W"])
        os.makedirs(a.out, exist_ok=True)
        plot(summ, os.path.join(a.out, "phase_boundary.png"))
        print("wrote", os.path.join(a.out, "phase_boundary.png"))
        return 0
    if a.resummarize:
        jsonl = os.path.join(a.out, "phase_boundary_samples.jsonl")
        if os.path.exists(jsonl):  # every sample written so far (also of a killed study)
            with open(jsonl) as f:
                rows = [json.loads(line) for line in f if line.strip()]
        else:
            rows = _read_rows(a.out)
        return _write_outputs(a, rows, seconds=None)
    if a.smoke:
        a.W, a.z, a.kappa, a.seeds, a.steps_per_decade = [8], [3.4, 3.9], [0.0, 1e-5], 1, 4
        a.gamma_min = 1e-2
    seeds = max(1, int(round(a.seeds * a.scale)))
    Ws = list(a.W) + [w for w, s in ((64, 2), (128, 8)) if a.scale >= s and w not in a.W]
    os.makedirs(a.out, exist_ok=True)
    jobs = [(W, k, z, s, a.gamma_min, a.gamma_max, a.steps_per_decade, a.z_convention)
            for s in range(seeds) for W in Ws for k in a.kappa for z in a.z]
    jsonl = os.path.join(a.out, "phase_boundary_samples.jsonl")
    done = []
    if a.resume and os.path.exists(jsonl):
        with open(jsonl) as f:
            done = [json.loads(line) for line in f if line.strip()]
        _check_convention(done, a.z_convention, jsonl)
        have = {(r["W"], r["kappa"], r["z_target"], r["seed"]) for r in done}
        jobs = [j for j in jobs if (j[0], j[1], j[2], j[3]) not in have]
    elif os.path.exists(jsonl) and not a.append:
        os.remove(jsonl)  # a fresh study
    t0 = time.perf_counter()
    rows = list(done)

    def report(r):
        rows.append(r)
        with open(jsonl, "a") as f:  # incremental: a killed study keeps its samples
            f.write(json.dumps(r, default=float) + "\n")
        print(f"W={r['W']} kappa={r['kappa']:g} z={r['z']:.3f} seed={r['seed']}: "
              + " ".join(f"{e}={r[e]:.4g}" for e in ESTIMATORS_K + ("onset",) if e in r)
              + (f" ERROR {r['error']}" if "error" in r else "")
              + f"  ({r['seconds']:.1f} s)", flush=True)

    old, old_seconds = [], 0.0
    if a.append and os.path.exists(os.path.join(a.out, "phase_boundary.csv")):
        old = _read_rows(a.out)
        _check_convention(old, a.z_convention, "OUT/phase_boundary.csv")
        jpath = os.path.join(a.out, "phase_boundary.json")
        if os.path.exists(jpath):
            with open(jpath) as f:
                old_seconds = json.load(f).get("seconds") or 0.0
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            for r in ex.map(sample, jobs):
                report(r)
    else:
        for j in jobs:
            report(sample(j))
    new_keys = {(r["W"], r["kappa"], r["z_target"], r["seed"]) for r in rows}
    kept = [r for r in old if (r["W"], r["kappa"], r["z_target"], r["seed"]) not in new_keys]
    return _write_outputs(a, kept + rows, seconds=old_seconds + time.perf_counter() - t0)


def _check_convention(rows, conv, where):
    other = {r.get("z_convention") or "pruned" for r in rows} - {conv}
    if other:
        raise ValueError(f"z_convention: {where} holds samples with z_convention="
                         f"{sorted(other)}, this run uses {conv!r}; one study, one convention "
                         f"(use another --out)")


def _read_rows(out):
    with open(os.path.join(out, "phase_boundary.csv")) as f:
        rows = [{k: (float(v) if k not in ("error", "all_converged", "z_convention")
                     and v not in ("",)
                     else v) for k, v in r.items()} for r in csv.DictReader(f)]
    for r in rows:
        r["W"], r["seed"] = int(r["W"]), int(r["seed"])
        for k in list(r):
            if r[k] == "" and k != "error":
                r[k] = math.nan
        if r.get("error") in ("", None):
            r.pop("error", None)
    return rows


def _write_outputs(a, rows, seconds):
    summary = summarize(rows)
    fields = sorted({k for r in rows for k in r})
    with open(os.path.join(a.out, "phase_boundary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(a.out, "phase_boundary_summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    zc = invert(summary)
    jpath = os.path.join(a.out, "phase_boundary.json")
    if seconds is None and os.path.exists(jpath):  # resummarized: keep the run's time
        with open(jpath) as f:
            seconds = json.load(f).get("seconds")
    fits = threshold_fit(summary)
    with open(jpath, "w") as f:
        json.dump(dict(summary=summary, z_c=zc, threshold_fit=fits, seconds=seconds,
                       args=vars(a)), f, indent=1, default=float)
    plot(summary, os.path.join(a.out, "phase_boundary.png"))
    if any(s.get("z_convention") == "diluted" and s["kappa"] == 0 for s in summary):
        ref = None
        ref_path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs",
                                "figures", "phase_boundary_summary.csv")
        if os.path.exists(ref_path):
            with open(ref_path) as f:
                ref = [{k: (float(v) if k not in ("estimator", "z_convention") else v)
                        for k, v in r.items()} for r in csv.DictReader(f)]
            ref = [r for r in ref if r["W"] == 32]
        plot_literature(summary, os.path.join(a.out, "gamma_c_literature.png"), ref)
    print(f"\n{'W':>4} {'kappa':>7} {'z':>6} {'estimator':>12} {'gamma_c':>9} {'sem':>8} n")
    for s in summary:
        print(f"{s['W']:>4} {s['kappa']:>7.0e} {s['z']:6.3f} {s['estimator']:>12} "
              f"{s['gamma_c']:9.4f} {s['sem']:8.4f} {s['n']}")
    print("\nz_c(gamma):")
    for k, v in zc.items():
        print(f"  {k}: " + "  ".join(f"gamma={g}: {z:.3f}" for g, z in v.items()))
    print("\nzero-strain threshold, gamma_c = a (z0 - z)^b fitted at z >= 3.2:")
    for k, v in fits.items():
        print(f"  {k}: z0 = {v['z0']:.3f} +- {v['z0_err']:.3f}, b = {v['b']:.2f} +- "
              f"{v['b_err']:.2f} ({v['n']} points)")
    if seconds:
        print(f"\ntotal {seconds:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
