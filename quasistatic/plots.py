r"""Figures of severing runs, as in the paper (matplotlib, Agg backend, PNG files).

* ``sigma_z_vs_t.png``: sigma_xy and z against t (paper Fig. 3a);
* ``vs_z.png``: sigma_xy, H_bend/H and the nonaffinity Gamma against z, with z decreasing
  to the right (paper Figs. 3b, 4, 5).

Conventions shared by every figure of the package (and validation/*.py):

* units on every axis (:data:`LABELS`): sigma in ``mu/l0`` (2D stress), t in ``1/alpha0``,
  c in ``1/mu``; z, gamma, H_bend/H and Gamma are dimensionless;
* the parameters (W, kappa, gamma, c) in the title (:func:`param_title`);
* a run that *collapses* (its last record: nothing left that spans the box, z = 0, no bonds,
  sigma = 0) keeps that record out of every z axis and z bin (it is not a state at
  z = 0 but the end of the run); the figures mark it instead (:func:`collapse_mask`);
* on log axes, values below the rounding floor (:data:`ROUNDING_FLOOR_REL` times the
  largest value of the curve, :func:`above_floor`) are not drawn: there the stress of a
  network that carries none is rounding in a sum over ~1e3 terms (measured: a plateau at
  1e-14 .. 1e-12 mu/l0 after sigma ~ 1e-2), not signal;
* legends outside the axes.
"""
from __future__ import annotations

import os

import numpy as np

#: values below this fraction of a curve's largest |value| are rounding (see module notes)
ROUNDING_FLOOR_REL = 1e-10

#: axis labels with units (matplotlib mathtext)
LABELS = {
    "sigma_xy": r"$\sigma_{xy}$ [$\mu/\ell_0$]",
    "abs_sigma_xy": r"$|\sigma_{xy}|$ [$\mu/\ell_0$]",
    "sigma_mode": r"$s = A_0^{-1}\,\mathrm{d}H/\mathrm{d}\epsilon$ [$\mu/\ell_0$]",
    "K": r"$K = \mathrm{d}\sigma_{xy}/\mathrm{d}\gamma$ [$\mu/\ell_0$]",
    "bend_fraction": r"$H_\mathrm{bend}/H$",
    "nonaffinity": r"$\Gamma$",
    "diff_nonaffinity": r"$\delta\Gamma$ (differential nonaffinity)",
    "t": r"$t$ [$1/\alpha_0$]",
    "z": r"$z$",
    "z_decreasing": r"$z$ (decreasing: time runs to the right)",
    "gamma": r"$\gamma$",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def collapse_mask(records) -> np.ndarray:
    """(R,) bool: the rows recording a collapse (no bonds left; z = 0).

    Pruning removes every bond that carries no load path across the box, so ``n_bonds ==
    0`` happens only once nothing spans it; the run then stops ("nothing left that spans
    the box").  Both marks are required where both columns exist (a table that does not
    fill ``n_bonds`` is not taken for a collapse); otherwise the one present decides.
    """
    names = records.dtype.names
    m = np.ones(len(records), dtype=bool)
    if "n_bonds" in names:
        m &= np.asarray(records["n_bonds"]) == 0
    if "z" in names:
        m &= np.asarray(records["z"], dtype=float) == 0.0
    if "n_bonds" not in names and "z" not in names:
        m[:] = False
    return m


def spanning(records) -> np.ndarray:
    """The relaxed rows of a run that are states of a spanning network (collapse left out)."""
    r = records[records["relaxed"] == 1]
    return r[~collapse_mask(r)]


def collapse_point(records) -> dict | None:
    """Where a collapsed run ended: ``{'t': time of the collapse, 'z': z of the last
    spanning state}``, or None when the run did not collapse."""
    c = collapse_mask(records)
    if not c.any():
        return None
    k = int(np.flatnonzero(c)[0])
    prev = records[:k]
    z_last = float(prev["z"][-1]) if len(prev) else float("nan")
    return dict(t=float(records["t"][k]), z=z_last)


def above_floor(y, floor_rel: float = ROUNDING_FLOOR_REL, top: float | None = None
                ) -> np.ndarray:
    """(n,) bool: finite values above the rounding floor ``floor_rel * top`` (for log axes;
    zero and negative values are below any floor).  ``top`` defaults to ``max|y|``; give
    the largest value of all curves of a panel to draw them against one floor."""
    y = np.asarray(y, dtype=float)
    fin = np.isfinite(y)
    if not fin.any():
        return fin
    if top is None:
        top = np.max(np.abs(y[fin]))
    return fin & (y > floor_rel * top)


def _top(arrays) -> float:
    v = np.abs(np.concatenate([np.asarray(a, dtype=float).ravel() for a in arrays]))
    v = v[np.isfinite(v)]
    return float(v.max()) if len(v) else 0.0


def tex_number(v) -> str:
    """``1e-05`` -> ``10^{-5}``, ``2.5e-06`` -> ``2.5 \\times 10^{-6}``, ``0.2`` -> ``0.2``
    (mathtext, without the dollars)."""
    if isinstance(v, (int, np.integer)) or not isinstance(v, (float, np.floating)):
        return str(v)
    v = float(v)
    if v == 0 or 1e-3 <= abs(v) < 1e5 or not np.isfinite(v):
        return f"{v:g}"
    mant, exp = f"{v:.4e}".split("e")
    mant = mant.rstrip("0").rstrip(".")
    e = int(exp)
    if mant in ("1", "-1"):
        return f"{mant[:-1]}10^{{{e}}}"
    return rf"{mant} \times 10^{{{e}}}"


def param_title(p: dict, *, keys=("W", "kappa", "gamma", "c"), extra: str = "") -> str:
    """``W = 32, kappa = 1e-05, gamma = 0.2, c = -50 [1/mu]`` in mathtext, from a dict."""
    sym = {"W": "W", "kappa": r"\kappa", "gamma": r"\gamma", "eps": r"\epsilon", "c": "c",
           "z0": "z_0",
           "z": "z", "mu": r"\mu", "seed": r"\mathrm{seed}"}
    unit = {"c": r" [$1/\mu$]", "kappa": r" [$\mu\ell_0^2$]"}
    parts = []
    for k in keys:
        if k in p and p[k] is not None:
            v = p[k]
            v = tex_number(v)
            parts.append(f"${sym.get(k, k)} = {v}$" + unit.get(k, ""))
    s = ", ".join(parts)
    return f"{s}{', ' if s and extra else ''}{extra}"


def _outside_legend(fig, axes, **kw):
    """One legend for the figure, below the axes (never on the data)."""
    handles, labels = [], []
    for a in np.ravel(axes):
        for h, lab in zip(*a.get_legend_handles_labels()):
            if lab not in labels and not lab.startswith("_"):
                handles.append(h)
                labels.append(lab)
    if handles:
        # long labels one per line, short ones side by side (the figures are narrow)
        ncols = kw.pop("ncols", 1 if max(map(len, labels)) > 24 else 3)
        fig.legend(handles, labels, loc="outside lower center", fontsize="small",
                   ncols=min(len(labels), ncols), frameon=False, **kw)


def floor_line(ax, top: float, arrays=None, floor_rel: float = ROUNDING_FLOOR_REL):
    """Draw the rounding floor ``floor_rel * top`` on a log axis, where it hides values
    (``arrays``: the panel's curves; the line is drawn only if one of them is masked)."""
    if top <= 0:
        return
    floor = floor_rel * top
    if arrays is not None:
        hidden = [np.any(np.isfinite(a) & (np.asarray(a, float) <= floor)) for a in arrays]
        if not any(hidden):
            return
    ax.axhline(floor, color="0.6", lw=0.8, ls="--",
               label=rf"rounding floor (${tex_number(floor_rel)}\,\max$); below: not drawn")


def band_legend(ax):
    """A legend entry that defines the shaded bands (one grey patch for all curves)."""
    ax.fill_between([], [], [], color="0.5", alpha=0.3, lw=0,
                    label=r"band: mean $\pm$ 1 standard error over realizations")


def _save(plt, fig, out_dir, name, files):
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files.append(path)


def plot_runs(runs: list[tuple[str, np.ndarray]], out_dir, *, z_c: float | None = None,
              title: str = "", stress: str = "sigma_xy") -> list[str]:
    """Write the paper's panels for one or more runs.

    Parameters
    ----------
    runs : list of ``(label, records)`` with ``records`` a record array (see
        :data:`quasistatic.severing.RECORD_DTYPE`).
    out_dir : directory for the PNG files (created).
    z_c : draw the expected transition connectivity as a vertical line.
    title : figure title (e.g. :func:`param_title` of the run's parameters).
    stress : the stress column drawn (``"sigma_mode"`` for a run under another mode than
        simple shear: its generalized stress).

    Returns the list of files written.
    """
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    files = []
    ylab = LABELS["sigma_xy"] if stress == "sigma_xy" else LABELS["sigma_mode"]
    collapse_kw = dict(color="0.4", ls=":", lw=1.2)
    top = _top([spanning(ev)[stress] for _, ev in runs])

    fig, ax = plt.subplots(2, 1, figsize=(5.5, 6.5), sharex=True, layout="constrained")
    for label, ev in runs:
        r = spanning(ev)
        ok = above_floor(r[stress], top=top)
        line, = ax[0].plot(r["t"][ok], r[stress][ok], label=label)
        live = ~collapse_mask(ev)
        ax[1].plot(ev["t"][live], ev["z"][live], color=line.get_color())
        cp = collapse_point(ev)
        if cp is not None:
            for a in ax:
                a.axvline(cp["t"], **collapse_kw, label="collapse: nothing spans the box")
    floor_line(ax[0], top, [spanning(ev)[stress] for _, ev in runs])
    ax[0].set_ylabel(ylab)
    ax[0].set_yscale("log")
    ax[1].set_ylabel(LABELS["z"])
    ax[1].set_xlabel(LABELS["t"])
    if title:
        fig.suptitle(title, fontsize="medium")
    _outside_legend(fig, ax)
    _save(plt, fig, out_dir, "sigma_z_vs_t.png", files)

    fig, ax = plt.subplots(3, 1, figsize=(5.5, 8.5), sharex=True, layout="constrained")
    for label, ev in runs:
        r = spanning(ev)
        ok = above_floor(r[stress], top=top)
        line, = ax[0].plot(r["z"][ok], r[stress][ok], ".-", ms=2, label=label)
        ax[1].plot(r["z"], r["bend_fraction"], ".-", ms=2, color=line.get_color())
        okg = above_floor(r["nonaffinity"])
        ax[2].plot(r["z"][okg], r["nonaffinity"][okg], ".-", ms=2, color=line.get_color())
        cp = collapse_point(ev)
        if cp is not None and np.isfinite(cp["z"]):
            for a in ax:
                a.axvline(cp["z"], **collapse_kw,
                          label="collapse after this $z$: nothing spans the box")
    floor_line(ax[0], top, [spanning(ev)[stress] for _, ev in runs])
    ax[0].set_ylabel(ylab)
    ax[0].set_yscale("log")
    ax[1].set_ylabel(LABELS["bend_fraction"])
    ax[1].set_ylim(-0.03, 1.03)
    ax[2].set_ylabel(LABELS["nonaffinity"])
    ax[2].set_yscale("log")
    ax[2].set_xlabel(LABELS["z_decreasing"])
    ax[2].invert_xaxis()
    if z_c is not None:
        for a in ax:
            a.axvline(z_c, color="k", lw=2, label=f"$z_c = {z_c:g}$")
    if title:
        fig.suptitle(title, fontsize="medium")
    _outside_legend(fig, ax)
    _save(plt, fig, out_dir, "vs_z.png", files)
    return files


def _records_of(run):
    """The record table of what :func:`quasistatic.io.read_run` returns."""
    for k in ("records", "events"):
        try:
            return run[k]
        except (KeyError, TypeError):
            continue
    return run.records


def plot_run_file(path, out_dir=None, z_c=None) -> list[str]:
    """Plot one severing HDF5 file; figures go next to it (``<stem>_figs/``) by default."""
    from .io import read_run

    run = read_run(path)
    p = run["params"] if isinstance(run, dict) else run.params
    p = p if isinstance(p, dict) else p.to_dict()
    if out_dir is None:
        out_dir = os.path.splitext(os.fspath(path))[0] + "_figs"
    mode = p.get("mode", "shear") or "shear"
    # the mode names the strain: gamma for simple shear, eps for the others
    keys = ("W", "kappa", "gamma", "c") if mode == "shear" else ("W", "kappa", "eps", "c")
    q = dict(p, eps=p.get("gamma"))
    title = param_title(q, keys=keys, extra=f"mode {mode}, seed {p.get('seed')}")
    rec = _records_of(run)
    stress = "sigma_xy" if mode == "shear" or "sigma_mode" not in rec.dtype.names \
        else "sigma_mode"
    return plot_runs([(f"$c = {p['c']:g}$", rec)], out_dir, z_c=z_c, title=title,
                     stress=stress)


def plot_shear(records, out_dir, params: dict | None = None) -> list[str]:
    """sigma_xy, K, H_bend/H and the differential nonaffinity against gamma.

    ``params`` (W, z, kappa, ...) go into the title.  |sigma| and |K| are drawn on log axes
    above their rounding floor; K < 0 (softening) is shown with open markers.
    """
    plt = _plt()
    os.makedirs(out_dir, exist_ok=True)
    general = "strain" in records.dtype.names  # a deform() record (any mode)
    mode = (params or {}).get("mode", "shear") if general else "shear"
    fig, ax = plt.subplots(4, 1, figsize=(5.5, 9.5), sharex=True, layout="constrained")
    g = records["strain" if general else "gamma"]
    s = np.abs(records["sigma_mode" if general else "sigma_xy"])
    ok = above_floor(s)
    ax[0].loglog(g[ok], s[ok], ".-")
    ax[0].set_ylabel(LABELS["abs_sigma_xy"] if not general else
                     r"$|s|$, $s = A_0^{-1}\,\mathrm{d}H/\mathrm{d}\epsilon$ [$\mu/\ell_0$]")
    K = np.asarray(records["modulus" if general else "K"], dtype=float)
    ok = above_floor(np.abs(K))
    ax[1].loglog(g[ok], np.abs(K[ok]), "-", color="C0", lw=0.8)
    pos, neg = ok & (K > 0), ok & (K < 0)
    ax[1].plot(g[pos], K[pos], ".", color="C0", label=r"$K > 0$")
    if neg.any():
        ax[1].plot(g[neg], -K[neg], "o", mfc="none", color="C3", ms=4,
                   label=r"$K < 0$ (shown: $|K|$)")
    if general:
        from .deformation import MODULUS_NAME

        ax[1].set_ylabel(f"|{MODULUS_NAME.get(mode, 'M')}| (modulus of the mode) "
                         r"[$\mu/\ell_0$]")
    else:
        ax[1].set_ylabel(r"$|K|$, $K = \mathrm{d}\sigma_{xy}/\mathrm{d}\gamma$ [$\mu/\ell_0$]")
    ax[2].semilogx(g, records["bend_fraction"], ".-")
    ax[2].set_ylabel(LABELS["bend_fraction"])
    ax[2].set_ylim(-0.03, 1.03)
    d = np.asarray(records["diff_nonaffinity"], dtype=float)
    ok = above_floor(d)
    ax[3].loglog(g[ok], d[ok], ".-")
    ax[3].set_ylabel(LABELS["diff_nonaffinity"])
    ax[3].set_xlabel(LABELS["gamma"] if not general else
                     rf"$\epsilon$ (strain of the {mode} mode)")
    what = "incremental shear" if not general else f"incremental deformation, mode {mode}"
    fig.suptitle(what + (": " + param_title(params, keys=("W", "z", "kappa"))
                         if params else ""), fontsize="medium")
    _outside_legend(fig, ax)
    f = os.path.join(out_dir, "shear.png" if not general else f"{mode}.png")
    fig.savefig(f, dpi=120)
    plt.close(fig)
    return [f]
