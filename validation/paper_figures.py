"""The paper's Figures 3, 4 and 5 reproduced as ensembles (mean +- standard error).

* fig3.png -- gamma = 0.2, kappa = 1e-5, c = -50, 0, +50: (a) sigma and z against t,
  (b) sigma and H_bend/H_total against z, z decreasing to the right, with the z_c line;
* fig4.png -- c = 0: sigma and H_bend/H_total against z for gamma = 0.05, 0.1, 0.2, 0.3 at
  kappa = 1e-5 (left) and 1e-4 (right);
* fig5.png -- sigma and the nonaffinity Gamma against z for the same strains at c = -50 (left)
  and c = +50 (right), kappa = 1e-5.

The runs are shared with severing_vs_boundary.py (same directory, never repeated).

    python validation/paper_figures.py            # default: figs 3, 5 at W = 16, fig 4 at
                                                  # W = 32, 3 seeds per curve
    python validation/paper_figures.py --smoke    # seconds, for the tests
    python validation/paper_figures.py --scale 2  # 2x the seeds, W = 32 / 64
    python validation/paper_figures.py --study validation/out/feedback_runs --W 64 \\
        --out docs/figures/w64                    # from feedback_shift.py's runs, no new runs
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from severing_ensembles import ensure  # noqa: E402

from quasistatic.plots import (LABELS, _outside_legend, _top, above_floor,  # noqa: E402
                               band_legend, collapse_point, floor_line, param_title,
                               spanning)
from quasistatic.sweep import bin_realizations  # noqa: E402
from quasistatic.transition import mean_sem, transition_z  # noqa: E402


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def binned(tables, axis, edges, q):
    """Bin centres, means and standard errors of ``q`` (bins with data only); along z the
    record of a collapse is left out by :func:`bin_realizations`."""
    b = bin_realizations(tables, edges, quantities=(q,), axis=axis)[q]
    centres = 0.5 * (edges[1:] + edges[:-1])
    ok = b["n"] > 0
    return centres[ok], b["mean"][ok], np.nan_to_num(b["sem"][ok])


def band(ax, x, m, s, log=False, top=None, **kw):
    """Mean line with a +- 1 s.e. band; on log axes means below the rounding floor are
    not drawn and a band reaching below zero has no lower edge."""
    ok = above_floor(m, top=top) if log else np.isfinite(m)
    line, = ax.plot(x[ok], m[ok], **kw)
    lo = m - s
    if log:
        lo = np.where(lo > 0, lo, np.nan)
    ax.fill_between(x[ok], lo[ok], (m + s)[ok], color=line.get_color(), alpha=0.25, lw=0)
    return line


def runs_label(n, n_collapsed):
    s = f"{n} run{'s' if n != 1 else ''}"
    return s + (f", {n_collapsed} collapsed" if n_collapsed else "")


def collapse_rug(ax, tables, axis, color):
    """Small ticks at the top of a panel: where each collapsed run ended (z of its last
    spanning state, or the time of its collapse)."""
    pts = [collapse_point(t) for t in tables]
    v = [p[axis] for p in pts if p is not None and np.isfinite(p[axis])]
    if v:
        ax.plot(v, np.full(len(v), 0.98), "v", color=color, ms=5, mec="k", mew=0.4,
                transform=ax.get_xaxis_transform(), clip_on=False)


def z_c_line(boundary, W, kappa, gamma, fallback):
    k = f"W={W},kappa={kappa:g},crossover"
    v = boundary.get(k, {}).get(str(gamma), math.nan)
    return (v, "incremental shear") if np.isfinite(v) else (fallback, "c = 0 severing")


def study_tables(runs, W) -> dict:
    """{(W, gamma, kappa, c): [events]} of the finished size-``W`` runs that
    ``feedback_shift.py`` left under ``runs`` (its block directories; a run in two blocks
    counted once).  These runs are windowed: each strain starts at its own z0 and stops
    early after the stress drop (docs/validation.md section 3b)."""
    from feedback_reduce import finished_runs

    from quasistatic.io import read_run

    res = {}
    for run, path in finished_runs(runs, W):
        p = run.params
        res.setdefault((p["W"], p["gamma"], p["kappa"], p["c"]), []).append(
            read_run(path)["events"])
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=16, help="size of figs 3 and 5 (feedback runs)")
    ap.add_argument("--W4", type=int, default=32, help="size of fig 4 (c = 0 runs)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply seeds; >= 2: W = 32 for figs 3, 5 and W = 64 for fig 4")
    ap.add_argument("--gammas", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--z0", type=float, default=3.9)
    ap.add_argument("--z-min", type=float, default=2.6)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--boundary", default="validation/out/phase_boundary.json")
    ap.add_argument("--out", default="validation/out")
    ap.add_argument("--runs", default=None)
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--study", metavar="RUNS",
                    help="no new runs: draw the figures at size --W from the windowed runs "
                         "of feedback_shift.py under RUNS (its --runs directory)")
    a = ap.parse_args(argv)
    W = a.W if a.scale < 2 else max(a.W, 32)
    W4 = a.W4 if a.scale < 2 else max(a.W4, 64)
    seeds = max(1, int(round(a.seeds * a.scale)))
    gammas, kappas, fig3_gamma, fig3_kappa = a.gammas, [1e-5, 1e-4], 0.2, 1e-5
    if a.smoke:
        W, W4, seeds, gammas, kappas, fig3_kappa = 8, 8, 1, [0.2], [1e-4], 1e-4
        a.z0, a.z_min = 4.2, 3.0
    runs = a.runs or os.path.join(a.out, "severing_runs")
    os.makedirs(a.out, exist_ok=True)
    t0 = time.perf_counter()
    if a.study:
        if not os.path.isdir(a.study):
            ap.error(f"--study: no such directory {a.study!r}")
        W = W4 = a.W
        allruns = study_tables(a.study, W)
        if not allruns:
            ap.error(f"--study: no finished W = {W} run under {a.study!r}")
        gammas = sorted({k[1] for k in allruns if k[1] in gammas} or {k[1] for k in allruns})
        kappas = sorted({k[2] for k in allruns})
        fig3_kappa = min(kappas)
        zs = np.concatenate([t["z"][t["z"] > 0] for v in allruns.values() for t in v])
        a.z_min, a.z0 = float(np.floor(zs.min() * 20) / 20), float(np.ceil(zs.max() * 20) / 20)
    else:
        opts = dict(z0=a.z0, z_min=a.z_min, on_fail="flag", record_dz=0.01)
        c0 = {}
        for w in sorted({W, W4}):
            c0.update(ensure(dict(W=w, gamma=gammas, kappa=kappas, c=[0.0]), seeds, opts,
                             out=runs, workers=a.workers))
        fb = ensure(dict(W=W, gamma=gammas, kappa=[fig3_kappa], c=[-50.0, 50.0]), seeds,
                    {k: v for k, v in opts.items() if k != "record_dz"}, out=runs,
                    workers=a.workers)
        allruns = {**c0, **fb}
    boundary = {}
    if os.path.exists(a.boundary):
        with open(a.boundary) as f:
            boundary = json.load(f).get("z_c", {})
    zedges = np.linspace(a.z_min, a.z0, 40)
    # the study's runs start at their strain's z0 and stop after the stress drop
    tag = "\n(runs of the feedback-shift study, windowed per strain)" if a.study else ""
    plt = _plt()
    files = []

    def save(fig, name):
        files.append(os.path.join(a.out, name))
        fig.savefig(files[-1], dpi=120)
        plt.close(fig)

    # ---- figure 3
    fig, ax = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    tmax = 0
    g3 = fig3_gamma if fig3_gamma in gammas else gammas[0]
    for c in (-50.0, 0.0, 50.0):
        tabs = allruns.get((W, g3, fig3_kappa, c), [])
        if not tabs:
            continue
        tmax = max(tmax, max(float(t["t"][-1]) for t in tabs if np.isfinite(t["t"][-1])))
    tedges = np.linspace(0, tmax if tmax > 0 else 1, 40)
    top3 = _top([spanning(t)["sigma_xy"] for c in (-50.0, 0.0, 50.0)
                 for t in allruns.get((W, g3, fig3_kappa, c), [])])
    for c in (-50.0, 0.0, 50.0):
        tabs = allruns.get((W, g3, fig3_kappa, c), [])
        if not tabs:
            continue
        nc = sum(collapse_point(t) is not None for t in tabs)
        lab = f"$c = {c:g}$ ({runs_label(len(tabs), nc)})"
        line = band(ax[0, 0], *binned(tabs, "t", tedges, "sigma_xy"), log=True, top=top3,
                    label=lab)
        col = line.get_color()
        # z is known at every event, relaxed or not: bin all rows but the collapse record
        # (z = 0: the end of a run; it would pull one time bin down to a spike)
        zt = [np.rec.fromarrays([t["t"][t["z"] > 0], t["z"][t["z"] > 0],
                                 np.ones(int(np.sum(t["z"] > 0)), int)], names="t,z,relaxed")
              for t in tabs]
        band(ax[1, 0], *binned(zt, "t", tedges, "z"), color=col)
        band(ax[0, 1], *binned(tabs, "z", zedges, "sigma_xy"), log=True, top=top3, color=col)
        band(ax[1, 1], *binned(tabs, "z", zedges, "bend_fraction"), color=col)
        for a_, axis in ((ax[0, 0], "t"), (ax[1, 0], "t"), (ax[0, 1], "z"), (ax[1, 1], "z")):
            collapse_rug(a_, tabs, axis, col)
    zc0 = mean_sem([transition_z(t)["crossover"]
                    for t in allruns.get((W, g3, fig3_kappa, 0.0), [])])[0]
    zc, src = z_c_line(boundary, W, fig3_kappa, g3, zc0)
    for a_ in (ax[0, 1], ax[1, 1]):
        a_.axvline(zc, color="k", lw=2, label=f"$z_c$ from {src}")
        a_.invert_xaxis()
        a_.set_xlabel(LABELS["z_decreasing"])
    for a_ in (ax[0, 0], ax[0, 1]):
        a_.set_yscale("log")
        a_.set_ylabel(LABELS["sigma_xy"])
        floor_line(a_, top3, [spanning(t)["sigma_xy"] for c in (-50.0, 0.0, 50.0)
                              for t in allruns.get((W, g3, fig3_kappa, c), [])])
    ax[1, 0].set_ylabel(LABELS["z"] + " (runs still spanning the box)")
    ax[1, 0].set_xlabel(LABELS["t"])
    ax[0, 0].set_xlabel(LABELS["t"])
    ax[1, 1].set_ylabel(LABELS["bend_fraction"])
    ax[1, 1].set_ylim(-0.03, 1.03)
    ax[1, 1].plot([], [], "v", color="0.5", mec="k", mew=0.4,
                  label="end of a collapsed run (nothing spans the box)")
    band_legend(ax[1, 1])
    fig.suptitle("Fig. 3: " + param_title(dict(W=W, gamma=g3, kappa=fig3_kappa),
                                          keys=("W", "gamma", "kappa")) + tag,
                 fontsize="medium")
    _outside_legend(fig, ax, ncols=3)
    save(fig, "fig3.png")

    def vs_z(ax_col, key_of, second, title, log2=False):
        """One column: sigma (top) and ``second`` (bottom) against z for every gamma."""
        if not any(allruns.get(key_of(g)) for g in gammas):
            for a_ in ax_col:  # (a study without these runs)
                a_.text(0.5, 0.5, "not run", ha="center", va="center", transform=a_.transAxes)
            ax_col[0].set_title(title, fontsize="medium")
            return
        top = _top([spanning(t)["sigma_xy"] for g in gammas for t in allruns.get(key_of(g), [])])
        for g in gammas:
            tabs = allruns.get(key_of(g), [])
            if not tabs:
                continue
            nc = sum(collapse_point(t) is not None for t in tabs)
            lab = rf"$\gamma = {g:g}$ ({runs_label(len(tabs), nc)})"
            # one colour per strain in every column and figure (the legend is shared)
            line = band(ax_col[0], *binned(tabs, "z", zedges, "sigma_xy"), log=True, top=top,
                        label=lab, color=f"C{list(gammas).index(g) % 10}")
            band(ax_col[1], *binned(tabs, "z", zedges, second), log=log2,
                 color=line.get_color())
            for a_ in ax_col:
                collapse_rug(a_, tabs, "z", line.get_color())
        ax_col[0].set_yscale("log")
        floor_line(ax_col[0], top, [spanning(t)["sigma_xy"] for g in gammas
                                    for t in allruns.get(key_of(g), [])])
        ax_col[0].set_title(title, fontsize="medium")
        ax_col[0].set_ylabel(LABELS["sigma_xy"])
        ax_col[0].set_xlabel(LABELS["z"])
        ax_col[1].set_ylabel(LABELS[second])
        if log2:
            ax_col[1].set_yscale("log")
        else:
            ax_col[1].set_ylim(-0.03, 1.03)
        ax_col[1].set_xlabel(LABELS["z_decreasing"])
        for a_ in ax_col:
            a_.invert_xaxis()

    def legend_extras(ax):
        ax.plot([], [], "v", color="0.5", mec="k", mew=0.4,
                label="end of a collapsed run (nothing spans the box)")
        band_legend(ax)

    # ---- figure 4
    fig, ax = plt.subplots(2, len(kappas), figsize=(5 * len(kappas), 8), squeeze=False,
                           layout="constrained")
    for j, kappa in enumerate(kappas):
        vs_z(ax[:, j], lambda g: (W4, g, kappa, 0.0), "bend_fraction",
             param_title(dict(kappa=kappa), keys=("kappa",)))
    legend_extras(ax[1, 0])
    fig.suptitle("Fig. 4: " + param_title(dict(W=W4, c=0.0), keys=("W", "c")) + tag,
                 fontsize="medium")
    _outside_legend(fig, ax, ncols=3 if len(kappas) > 1 else 1)  # narrow: one column
    save(fig, "fig4.png")

    # ---- figure 5
    fig, ax = plt.subplots(2, 2, figsize=(10, 8), layout="constrained")
    for j, c in enumerate((-50.0, 50.0)):
        vs_z(ax[:, j], lambda g: (W, g, fig3_kappa, c), "nonaffinity",
             param_title(dict(c=c), keys=("c",)), log2=True)
    legend_extras(ax[1, 0])
    fig.suptitle("Fig. 5: " + param_title(dict(W=W, kappa=fig3_kappa), keys=("W", "kappa")) + tag,
                 fontsize="medium")
    _outside_legend(fig, ax, ncols=3)
    save(fig, "fig5.png")
    for f in files:
        print(f"wrote {f}")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
