"""Figures of a reduced sweep: :func:`plot_summary`."""
from __future__ import annotations

import os

import numpy as np

from .reduce import read_summary, reduce_sweep


def plot_summary(out, fig_dir=None) -> list[str]:
    """Plot ``out/summary.h5`` (reduced first if missing): every quantity against the
    axis, mean (line) and mean +- one standard error over the realizations (band), one
    curve per grid point.  The parameters the grid keeps fixed go into the title, the ones
    it varies into the legend with the number of realizations (and of collapsed ones);
    log axes (sigma, Gamma) drop means below the rounding floor
    (:data:`quasistatic.plots.ROUNDING_FLOOR_REL`).  Writes ``summary_vs_<axis>.png`` into
    ``fig_dir`` (default ``out/figs``); returns the files."""
    from ..plots import (LABELS, _outside_legend, _plt, _top, above_floor, band_legend,
                        floor_line, param_title, tex_number)

    if not os.path.exists(os.path.join(out, "summary.h5")):
        reduce_sweep(out)
    s = read_summary(out)
    plt = _plt()
    fig_dir = fig_dir or os.path.join(out, "figs")
    os.makedirs(fig_dir, exist_ok=True)
    grid, axis, qs = s["grid"], s["axis"], s["quantities"]
    keys = [k for k in grid.dtype.names
            if k not in ("grid_index", "n_realizations", "n_collapsed")]
    varying = [k for k in keys if len(np.unique(grid[k])) > 1] or keys[:1]
    fixed = {k: grid[k][0].item() for k in keys if k not in varying}
    sym = {"kappa": r"\kappa", "gamma": r"\gamma", "z0": "z_0", "alpha0": r"\alpha_0"}
    log_q = {q for q in qs if q in ("sigma_xy", "sigma_mode", "nonaffinity")}
    fig, axs = plt.subplots(len(qs), 1, figsize=(6, 2.7 * len(qs) + 1.2), sharex=True,
                            squeeze=False, layout="constrained")
    x = s["centers"]
    tops = {q: _top([s[q]["mean"]]) for q in qs}
    for g in range(len(grid)):
        n, nc = int(grid["n_realizations"][g]), (int(grid["n_collapsed"][g])
                                                 if "n_collapsed" in grid.dtype.names else 0)
        label = ", ".join(f"${sym.get(k, k)} = {tex_number(grid[k][g].item())}$"
                          for k in varying)
        label += f" ({n} runs" + (f", {nc} collapsed)" if nc else ")")
        for a, q in zip(axs[:, 0], qs):
            m, e = s[q]["mean"][g], s[q]["sem"][g]
            ok = above_floor(m, top=tops[q]) if q in log_q else np.isfinite(m)
            line, = a.plot(x[ok], m[ok], ".-", ms=3, label=label)
            lo, hi = m - np.nan_to_num(e), m + np.nan_to_num(e)
            if q in log_q:  # a band reaching below zero has no lower edge on a log axis
                lo = np.where(lo > 0, lo, np.nan)
            a.fill_between(x[ok], lo[ok], hi[ok], color=line.get_color(), alpha=0.25, lw=0)
    for a, q in zip(axs[:, 0], qs):
        a.set_ylabel(LABELS.get(q, q))
        if q in log_q:
            a.set_yscale("log")
            floor_line(a, tops[q], [s[q]["mean"]])
        if q == "bend_fraction":
            a.set_ylim(-0.03, 1.03)
    axs[-1, 0].set_xlabel(LABELS["z_decreasing"] if axis == "z" else LABELS.get(axis, axis))
    if axis == "z":
        axs[-1, 0].invert_xaxis()
    fig.suptitle(f"{s['sweep']['protocol']}: " + param_title(fixed, keys=tuple(fixed))
                 + ("\ncollapsed runs: their last record (z = 0, nothing spans) left out"
                    if axis == "z" else ""), fontsize="medium")
    band_legend(axs[0, 0])
    _outside_legend(fig, axs[:, 0], ncols=1)
    f1 = os.path.join(fig_dir, f"summary_vs_{axis}.png")
    fig.savefig(f1, dpi=120)
    plt.close(fig)
    return [f1]
