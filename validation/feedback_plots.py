"""The feedback-shift study's figures, from the points of ``feedback_reduce.summarize``: the
shift against gamma, c, kappa and W (:func:`plot`), against the start z0 (:func:`plot_z0`),
against gamma at fixed starts (:func:`plot_fixed_starts`), and per unit strain against the head
start (:func:`plot_head_start`)."""
from __future__ import annotations

import os

import numpy as np

from feedback_reduce import fixed_starts, head_start, start_z, z0_scan
from feedback_spec import CS, GAMMAS, KAPPAS


#: the estimators' names on the figures
EST_NAME = {"crossover": r"$H_\mathrm{bend}/H = 1/2$", "stress_drop": "stress drop"}


def _save(plt, fig, path) -> list[str]:
    """Write ``fig`` to ``path`` (110 dpi) and close it; ``[path]``."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def _w_style(W, W0):
    """(line style, marker face) of size W in the figures: the reference size solid."""
    return ("-", None) if W == W0 else ("--", "white")


def plot(summary, out, est="crossover") -> list[str]:
    """Six panels for one estimator: (a) Delta z* against gamma per c and W (kappa = 1e-5);
    (b, c) Delta z* against c at each strain and kappa, for the reference size (W = 32 or
    the smallest) and the next one; (d) the kappa dependence at the reference size;
    (e) the shift at the larger size against the reference size's, point by point (the
    diagonal: no size dependence); (f) z*(0) itself against gamma.  Error bars: +- 1
    standard error (of the paired differences for the shifts)."""
    from quasistatic.plots import LABELS, _plt, tex_number

    plt = _plt()  # Agg, imported only when a figure is drawn

    S = [s for s in summary if s["c"] != 0]
    if not S:
        return []
    Ws = sorted({s["W"] for s in S})
    W0 = 32 if 32 in Ws else Ws[0]
    W1 = next((W for W in Ws if W > W0), None)
    k0 = min(s["kappa"] for s in S)
    name = EST_NAME[est]
    fig, ax = plt.subplots(2, 3, figsize=(15.5, 9), layout="constrained")
    col = {c: plt.cm.coolwarm((c + 50) / 100) for c in CS}
    gcol = {g: f"C{i}" for i, g in enumerate(GAMMAS)}
    gmark = {0.05: "v", 0.1: "^", 0.2: "o", 0.3: "s"}
    kls = {k: ls for k, ls in zip(KAPPAS, ("-", ":"))}

    def pick(rows, by, **match):
        """The rows whose fields equal ``match``, sorted by field ``by``."""
        return sorted((s for s in rows if all(s[f] == v for f, v in match.items())),
                      key=lambda s: s[by])

    def eb(a, x, sel, key=None, **kw):
        key = key or f"{est}_shift"
        y = np.array([s[key] for s in sel])
        e = np.nan_to_num(np.array([s[f"{key}_sem"] for s in sel]))
        kw.setdefault("marker", "o")
        a.errorbar(x, y, yerr=e, capsize=3, **kw)

    # (a) Delta z* against gamma, one curve per (c, W); the larger sizes dashed, open marks
    a = ax[0, 0]
    for W in Ws:
        for c in sorted({s["c"] for s in S}):
            sel = pick(S, "gamma", W=W, kappa=k0, c=c)
            if sel:
                n = "/".join(f"{s[f'{est}_shift_n']:.0f}" for s in sel)
                # a small offset per c and W so that the error bars do not hide each other
                eb(a, [s["gamma"] + 0.003 * c / 50 + 0.004 * (W != W0) for s in sel], sel,
                   color=col.get(c, "k"), ls=_w_style(W, W0)[0], mfc=_w_style(W, W0)[1],
                   label=f"$W = {W}$, $c = {c:g}$ (pairs: {n})")
    a.set_xlabel(LABELS["gamma"])
    a.set_title(rf"(a) against the strain, $\kappa = {tex_number(k0)}$", fontsize="medium")
    # (b), (c) Delta z* against c at fixed gamma and kappa, one panel per size
    for a, W, tag in ((ax[0, 1], W0, "b"), (ax[0, 2], W1, "c")):
        a.set_title(f"({tag}) against the feedback strength" + (f", $W = {W}$" if W else ""),
                    fontsize="medium")
        a.set_xlabel(r"$c$ [$1/\mu$]")
        if W is None:
            continue
        for g in sorted({s["gamma"] for s in S}):
            for k in sorted({s["kappa"] for s in S}):
                # with c = 0 (Delta z* = 0 by definition): without it a curve of c = +-50
                # alone would be drawn straight across c = 0, off the origin
                sel = pick(summary, "c", W=W, kappa=k, gamma=g)
                if (sum(s["c"] != 0 for s in sel) > 1
                        and any(np.isfinite(s[f"{est}_shift"]) for s in sel if s["c"] != 0)):
                    eb(a, [s["c"] + (1.0 if k != k0 else 0.0) for s in sel], sel,
                       color=gcol.get(g, "k"), ls=kls.get(k, "--"), marker=gmark.get(g, "o"),
                       label=rf"$\gamma = {g:g}$, $\kappa = {tex_number(k)}$")
    # (d) kappa: Delta z* against gamma at both kappa, every c, the reference size
    a = ax[1, 0]
    for c in sorted({s["c"] for s in S}):
        for k in sorted({s["kappa"] for s in S}):
            sel = pick(S, "gamma", W=W0, kappa=k, c=c)
            if sel:
                eb(a, [s["gamma"] + (0.003 if k != k0 else 0) for s in sel], sel,
                   color=col.get(c, "k"), ls=kls.get(k, "--"),
                   mfc=None if k == k0 else "white",
                   label=rf"$c = {c:g}$, $\kappa = {tex_number(k)}$")
    a.set_xlabel(LABELS["gamma"])
    a.set_title(rf"(d) bending stiffness, $W = {W0}$", fontsize="medium")
    # (e) finite size: the larger size's shift against the reference size's
    a = ax[1, 1]
    a.set_title("(e) system size: each point one (c, gamma, kappa)", fontsize="medium")
    if W1 is not None:
        ref = {(s["gamma"], s["kappa"], s["c"]): s for s in S if s["W"] == W0}
        seen = set()
        for s1 in S:
            g, k, c = s1["gamma"], s1["kappa"], s1["c"]
            s0 = ref.get((g, k, c))
            if s1["W"] != W1 or s0 is None:
                continue
            seen.add(g)
            a.errorbar(s0[f"{est}_shift"], s1[f"{est}_shift"],
                       xerr=np.nan_to_num(s0[f"{est}_shift_sem"]),
                       yerr=np.nan_to_num(s1[f"{est}_shift_sem"]), capsize=2,
                       marker=gmark.get(g, "o"), color=col.get(c, "k"), ls="none",
                       mfc=None if k == k0 else "white")
        for g in sorted(seen):  # the legend names the strains only (colour: c)
            a.plot([], [], marker=gmark.get(g, "o"), color="0.4", ls="none",
                   label=rf"$\gamma = {g:g}$")
        lim = [min(a.get_xlim()[0], a.get_ylim()[0]), max(a.get_xlim()[1], a.get_ylim()[1])]
        a.plot(lim, lim, color="0.5", lw=0.8, zorder=0)
        a.axhline(0, color="k", lw=0.5)
        a.axvline(0, color="k", lw=0.5)
        a.set_xlabel(rf"$\Delta z^*$ at $W = {W0}$")
        a.set_ylabel(rf"$\Delta z^*$ at $W = {W1}$")
        a.text(0.97, 0.03, "colour: c; open: $\\kappa = 10^{-4}$", ha="right", va="bottom",
               transform=a.transAxes, fontsize="small")
    else:
        a.text(0.5, 0.5, "one size only", ha="center", va="center", transform=a.transAxes)
    # (f) the reference transition z*(0) against gamma, per size and kappa
    a = ax[1, 2]
    Z = [s for s in summary if s["c"] == 0]
    for W in Ws:
        for k in sorted({s["kappa"] for s in Z}):
            sel = pick(Z, "gamma", W=W, kappa=k)
            if sel:
                eb(a, [s["gamma"] + 0.004 * (W != W0) for s in sel], sel, key=est,
                   color="k" if k == k0 else "0.5", ls=_w_style(W, W0)[0],
                   mfc=_w_style(W, W0)[1],
                   label=rf"$W = {W}$, $\kappa = {tex_number(k)}$")
    a.set_xlabel(LABELS["gamma"])
    a.set_ylabel(r"$z^*(c = 0)$")
    a.set_title("(f) the reference: z* at c = 0", fontsize="medium")
    for a in (ax[0, 0], ax[0, 1], ax[0, 2], ax[1, 0]):  # the panels of Delta z* itself
        a.axhline(0, color="k", lw=0.5)
        a.set_ylabel(r"$\Delta z^* = z^*(c) - z^*(0)$")
    for a in ax.flat:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize="x-small", ncol=2 if len(a.get_legend_handles_labels()[0]) > 6
                     else 1)
    fig.suptitle(f"feedback shift of the transition, z* by {name}; "
                 r"mean $\pm$ 1 s.e. (of paired differences for the shifts) over realizations",
                 fontsize="medium")
    return _save(plt, fig, os.path.join(out, f"feedback_shift_{est}.png"))


def plot_z0(summary, out, est="crossover") -> list[str]:
    """The z0 scan: (a) Delta z* against z0 per c, (b) z* itself against z0 per c (c = 0
    included), one pair of panels per (W, gamma, kappa) run at two or more starts; +- 1
    s.e. (of paired differences for the shifts).  Nothing without a scan."""
    keys = sorted({(r["W"], r["gamma"], r["kappa"]) for r in z0_scan(summary, est)})
    if not keys:
        return []
    from quasistatic.plots import _plt, tex_number

    plt = _plt()  # Agg, imported only when a figure is drawn
    name = EST_NAME[est]
    fig, ax = plt.subplots(len(keys), 2, figsize=(10.5, 4.2 * len(keys)), squeeze=False,
                           layout="constrained")
    for i, (W, g, k) in enumerate(keys):
        sel = [s for s in summary if (s["W"], s["gamma"], s["kappa"]) == (W, g, k)]
        for c in sorted({s["c"] for s in sel}):
            cur = sorted((s for s in sel if s["c"] == c and s[f"{est}_n"] == s["n"]),
                         key=lambda s: s["z0"])  # censored points left out, as in the slope
            col = plt.cm.coolwarm((c + 50) / 100)
            x = [start_z(W, s["z0"]) + 0.004 * c / 50 for s in cur]
            for a, key in ((ax[i, 0], f"{est}_shift"), (ax[i, 1], est)):
                if a is ax[i, 0] and c == 0:
                    continue
                a.errorbar(x, [s[key] for s in cur],
                           yerr=np.nan_to_num([s[f"{key}_sem"] for s in cur]), capsize=3,
                           marker="o", color=col if c else "k", label=f"$c = {c:g}$")
        ttl = rf"$W = {W}$, $\gamma = {g:g}$, $\kappa = {tex_number(k)}$"
        ax[i, 0].axhline(0, color="k", lw=0.5)
        ax[i, 0].set_ylabel(r"$\Delta z^* = z^*(c) - z^*(0)$")
        la, lb = (chr(ord("a") + (2 * i + j) % 26) for j in (0, 1))  # panel letters by row
        ax[i, 0].set_title(f"({la}) the shift against the start, " + ttl, fontsize="medium")
        ax[i, 1].set_ylabel(r"$z^*$")
        ax[i, 1].set_title(f"({lb}) the transition itself, " + ttl, fontsize="medium")
        for a in ax[i]:
            a.set_xlabel(r"start $z_0$")
            a.legend(fontsize="small")
    fig.suptitle(f"the feedback shift against the start z0, z* by {name}; mean "
                 r"$\pm$ 1 s.e. over realizations", fontsize="medium")
    return _save(plt, fig, os.path.join(out, f"feedback_shift_z0_{est}.png"))


def plot_fixed_starts(summary, out, est="crossover") -> list[str]:
    """The shift against strain at fixed starts (:func:`feedback_reduce.fixed_starts`): a row
    of panels per (W, kappa), a panel per c != 0, a line per start z0 (censored points left
    out, as in :func:`plot_z0`); +- 1 s.e. of the paired differences.  Nothing without a
    start run at two or more strains."""
    fs = fixed_starts(summary)
    keys = sorted({(W, k) for (W, k, _) in fs})
    if not keys:
        return []
    from quasistatic.plots import _plt, tex_number

    plt = _plt()  # Agg, imported only when a figure is drawn
    cs = sorted({c for pts in fs.values() for g in pts for c in pts[g] if c != 0})
    if not cs:
        return []
    name = EST_NAME[est]
    fig, ax = plt.subplots(len(keys), len(cs), figsize=(5.2 * len(cs), 4.2 * len(keys)),
                           squeeze=False, layout="constrained")
    z0s = sorted({z0 for (_, _, z0) in fs})
    zcol = {z0: plt.cm.viridis(i / max(1, len(z0s) - 1)) for i, z0 in enumerate(z0s)}
    for i, (W, k) in enumerate(keys):
        for j, c in enumerate(cs):
            a = ax[i, j]
            for z0 in (z for (W_, k_, z) in fs if (W_, k_) == (W, k)):
                pts = fs[(W, k, z0)]
                cur = [(g, pts[g][c]) for g in sorted(pts)
                       if c in pts[g] and pts[g][c][f"{est}_n"] == pts[g][c]["n"]]
                if not cur:
                    continue
                x0 = start_z(W, z0)
                lab = f"$z_0 = {z0:g}$" + ("" if x0 == z0 else f" (= {x0:.3f})")
                a.errorbar([g for g, _ in cur], [s[f"{est}_shift"] for _, s in cur],
                           yerr=np.nan_to_num([s[f"{est}_shift_sem"] for _, s in cur]),
                           capsize=3, marker="o", color=zcol[z0], label=lab)
            a.axhline(0, color="k", lw=0.5)
            gs = [g for (W_, k_, z) in fs if (W_, k_) == (W, k) for g in fs[(W_, k_, z)]]
            a.set_xlim(min(gs) - 0.02, max(gs) + 0.02)  # the row's strains, also where one
            a.set_xlabel(r"shear strain $\gamma$")
            a.set_ylabel(r"$\Delta z^* = z^*(c) - z^*(0)$")
            a.set_title(f"({chr(ord('a') + (i * len(cs) + j) % 26)}) $c = {c:g}$, "
                        rf"$W = {W}$, $\kappa = {tex_number(k)}$", fontsize="medium")
            if a.get_legend_handles_labels()[0]:  # a panel may have only censored points
                a.legend(fontsize="small")
    fig.suptitle(f"the feedback shift against strain at fixed starts, z* by {name}; mean "
                 r"$\pm$ 1 s.e. over realizations (censored points left out)",
                 fontsize="medium")
    return _save(plt, fig, os.path.join(out, f"feedback_shift_fixed_start_{est}.png"))


def plot_head_start(summary, out, est="crossover") -> list[str]:
    """The shift against the head start h = z0 - z*(0) (:func:`feedback_reduce.head_start`),
    a row of two panels per (W, kappa) with a z0 scan: (a) Delta z* / gamma against h,
    (b) A = Delta z* / (gamma h) against h; a marker per strain, a colour per c; censored
    points left out.  If the feedback's bias per cut were proportional to the strain
    (tensions linear in gamma, rates to first order in c times tension), A would depend on c
    and h only: the strains would fall on one curve per c.  Nothing without a scan."""
    scanned = {(r["W"], r["kappa"]) for r in z0_scan(summary, est)}
    rows = [r for r in head_start(summary, est)
            if (r["W"], r["kappa"]) in scanned and not r["censored"] and np.isfinite(r["A"])]
    keys = sorted({(r["W"], r["kappa"]) for r in rows})
    if not keys:
        return []
    from quasistatic.plots import _plt, tex_number

    plt = _plt()  # Agg, imported only when a figure is drawn
    name = EST_NAME[est]
    fig, ax = plt.subplots(len(keys), 2, figsize=(11, 4.3 * len(keys)), squeeze=False,
                           layout="constrained")
    marks = dict(zip(GAMMAS, "v^os"))
    for i, (W, k) in enumerate(keys):
        mine = [r for r in rows if (r["W"], r["kappa"]) == (W, k)]
        for c in sorted({r["c"] for r in mine}):
            col = plt.cm.coolwarm((c + 50) / 100)
            for g in sorted({r["gamma"] for r in mine if r["c"] == c}):
                cur = sorted((r for r in mine if (r["c"], r["gamma"]) == (c, g)),
                             key=lambda r: r["h"])
                h = [r["h"] for r in cur]
                kw = dict(capsize=3, marker=marks.get(g, "D"), color=col, ls="-", lw=0.8,
                          label=rf"$c = {c:g}$, $\gamma = {g:g}$")
                ax[i, 0].errorbar(h, [r["shift"] / g for r in cur],
                                  yerr=np.nan_to_num([r["shift_sem"] / g for r in cur]), **kw)
                ax[i, 1].errorbar(h, [r["A"] for r in cur],
                                  yerr=np.nan_to_num([r["A_sem"] for r in cur]), **kw)
        ttl = rf"$W = {W}$, $\kappa = {tex_number(k)}$"
        for j, (a, lab) in enumerate(((ax[i, 0], r"$\Delta z^* / \gamma$"),
                                      (ax[i, 1], r"$A = \Delta z^* / (\gamma h)$"))):
            a.axhline(0, color="k", lw=0.5)
            a.set_xlabel(r"head start $h = z_0 - z^*(0)$")
            a.set_ylabel(lab)
            a.set_title(f"({chr(ord('a') + (2 * i + j) % 26)}) " + ttl, fontsize="medium")
        ax[i, 0].set_xlim(left=0)
        ax[i, 1].legend(fontsize="x-small", ncol=2)
    fig.suptitle(f"the feedback shift per unit strain against the head start, z* by {name}; "
                 r"mean $\pm$ 1 s.e. (censored points left out)", fontsize="medium")
    return _save(plt, fig, os.path.join(out, f"feedback_shift_head_start_{est}.png"))
