"""Figures of severing runs, as in the paper (matplotlib, Agg backend, PNG files).

* ``sigma_z_vs_t.png``: sigma_xy and z against t (paper Fig. 3a);
* ``vs_z.png``: sigma_xy, H_bend/H_total and the nonaffinity Gamma against z, with z
  decreasing to the right (paper Figs. 3b, 4, 5).
"""
from __future__ import annotations

import os

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _relaxed(ev):
    return ev[ev["relaxed"] == 1]


def _finish(plt, fig, ax0, title, out_dir, name, files):
    """Legend, title, layout, write ``out_dir/name``, close, record the file name."""
    ax0.legend(fontsize="small")
    if title:
        ax0.set_title(title, fontsize="small")
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files.append(path)


def plot_runs(runs: list[tuple[str, np.ndarray]], out_dir, *, z_c: float | None = None,
              title: str = "") -> list[str]:
    """Write the paper's panels for one or more runs.

    Parameters
    ----------
    runs : list of ``(label, events)`` with ``events`` a record array (see
        :data:`quasistatic.severing.RECORD_DTYPE`).
    out_dir : directory for the PNG files (created).
    z_c : draw the expected transition connectivity as a vertical line.

    Returns the list of files written.
    """
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    files = []

    fig, ax = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
    for label, ev in runs:
        r = _relaxed(ev)
        ax[0].plot(r["t"], r["sigma_xy"], label=label)
        ax[1].plot(ev["t"], ev["z"], label=label)
    ax[0].set_ylabel(r"$\sigma_{xy}$ [$\mu/\ell_0$]")
    ax[0].set_yscale("symlog", linthresh=1e-6)
    ax[1].set_ylabel("$z$")
    ax[1].set_xlabel(r"$t$ [$1/\alpha_0$]")
    _finish(plt, fig, ax[0], title, out_dir, "sigma_z_vs_t.png", files)

    fig, ax = plt.subplots(3, 1, figsize=(5, 8), sharex=True)
    for label, ev in runs:
        r = _relaxed(ev)
        ax[0].plot(r["z"], r["sigma_xy"], ".-", ms=2, label=label)
        ax[1].plot(r["z"], r["bend_fraction"], ".-", ms=2, label=label)
        ax[2].plot(r["z"], r["nonaffinity"], ".-", ms=2, label=label)
    ax[0].set_ylabel(r"$\sigma_{xy}$")
    ax[0].set_yscale("log")
    ax[1].set_ylabel(r"$H_\mathrm{bend}/H_\mathrm{total}$")
    ax[2].set_ylabel(r"$\Gamma$")
    ax[2].set_yscale("log")
    ax[2].set_xlabel("$z$ (decreasing: time runs to the right)")
    ax[2].invert_xaxis()
    if z_c is not None:
        for a in ax:
            a.axvline(z_c, color="k", lw=2)
    _finish(plt, fig, ax[0], title, out_dir, "vs_z.png", files)
    return files


def plot_run_file(path, out_dir=None, z_c=None) -> list[str]:
    """Plot one severing HDF5 file; figures go next to it (``<stem>_figs/``) by default."""
    from .io import read_run

    run = read_run(path)
    p = run["params"]
    if out_dir is None:
        out_dir = os.path.splitext(os.fspath(path))[0] + "_figs"
    title = (f"W={p['W']}  gamma={p['gamma']}  kappa={p['kappa']:g}  c={p['c']:g}  "
             f"seed={p['seed']}")
    return plot_runs([(f"c={p['c']:g}", run["events"])], out_dir, z_c=z_c, title=title)


def plot_shear(records, out_dir) -> list[str]:
    """sigma_xy, K, H_bend/H_total and the differential nonaffinity against gamma."""
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    fig, ax = plt.subplots(4, 1, figsize=(5, 9), sharex=True)
    g = records["gamma"]
    ax[0].loglog(g, np.abs(records["sigma_xy"]), ".-")
    ax[0].set_ylabel(r"$|\sigma_{xy}|$")
    ax[1].loglog(g, np.abs(records["K"]), ".-")
    ax[1].set_ylabel(r"$K = d\sigma_{xy}/d\gamma$")
    ax[2].semilogx(g, records["bend_fraction"], ".-")
    ax[2].set_ylabel(r"$H_\mathrm{bend}/H_\mathrm{total}$")
    ax[3].loglog(g, records["diff_nonaffinity"], ".-")
    ax[3].set_ylabel(r"$\delta\Gamma$")
    ax[3].set_xlabel(r"$\gamma$")
    fig.tight_layout()
    f = os.path.join(out_dir, "shear.png")
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return [f]
