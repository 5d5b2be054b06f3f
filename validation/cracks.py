r"""Did a severing run lose its stress to a crack?  Where its cuts lie, tested against uniform.

A run that loses its shear stress at a connectivity far above its rigidity transition may
have cracked: its severed bonds gathered in one band that spans the periodic box, which
disconnects the network across it whatever the connectivity elsewhere.  Under simple shear
a band at fixed reference height y (or fixed reference x) is such a crack: the traction on
its plane, sigma_xy among it, must vanish.  This script takes a run's severed bonds (not the
pruned ones, which follow a cut wherever it is), their midpoints in the reference lattice,
and the angle ``theta = 2 pi y / L_y`` (and ``2 pi x / L_x``) of each on the periodic box;
the mean resultant length

    R = | mean_k exp(i theta_k) |

is 0 for cuts spread uniformly and 1 for cuts on one line.  Against uniform positions
``n R^2`` is about exponential (Rayleigh's test); the p value here is Zar's (1999, eq. 27.4)
finite-n form, doubled for the two axes tested.  The cuts tested are those of the events
before the run's stress drop (``quasistatic.transition.stress_drop``: sigma a decade below
its starting plateau), or all of them when the stress never dropped; ``late`` repeats the
test on the last half of those cuts, where a crack forms.

    python validation/cracks.py RUN.h5 [DIR ...] [--csv OUT.csv] [--profile 0.5 --plot OUT.png]

Prints one row per run: c, gamma, z0, the crossover z and the stress-drop z
(``quasistatic.transition.transition_z``), H_bend/H_total at the last relaxed record above
the drop, the number of cuts tested, R and p for the axis of largest R (all cuts and the
late half), and the band's centre.  A run counts as *localised* when either p is below 1e-3
(fixed before looking at any run: with ~100 runs, two tests each, a false alarm is expected
in about one table of five).  Then the runs pooled per point on one axis fixed in advance
(``--axis``, default y, the shear plane): ``2 sum_k n_k R_k^2`` against chi^2 with 2K degrees
of freedom, which finds a weak band that every run of a point shares.  Sensitivity: a band
holding a fraction f of the n cuts gives R ~ f, so at n = 200 a band of about a fifth of the
cuts is found at p < 1e-3 in one run; cuts spread uniformly give R ~ 0.9/sqrt(n).
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from pathlib import Path

import numpy as np

import quasistatic as qs
from quasistatic.transition import transition_z

P_LOCALISED = 1e-3


def cut_midpoints(lattice, bonds) -> np.ndarray:
    """Midpoints (n, 2) of the lattice bonds ``bonds`` (indices into ``lattice.bonds``) in
    the reference (unsheared) box, wrapped into ``[0, L_x) x [0, L_y)`` (units of l0)."""
    bonds = np.asarray(bonds, dtype=np.int64)
    box = lattice.box(0.0)
    L = np.array([box.Lx, box.Ly])
    i, j = lattice.bonds[bonds, 0], lattice.bonds[bonds, 1]
    # the far end of a bond across the boundary is its image: X_j + images * L
    d = lattice.X[j] + lattice.images[bonds] * L - lattice.X[i]
    return np.mod(lattice.X[i] + 0.5 * d, L)


def concentration(coord, L) -> tuple[float, float]:
    """Mean resultant length R of the angles ``2 pi coord / L`` (coord: (n,) positions on a
    periodic axis of length L) and the band's centre on that axis (in [0, L); NaN for n = 0)."""
    coord = np.asarray(coord, dtype=float)
    if coord.size == 0:
        return math.nan, math.nan
    m = np.mean(np.exp(2j * np.pi * coord / L))
    return float(abs(m)), float(np.mod(np.angle(m) / (2 * np.pi) * L, L))


def rayleigh_p(n: int, R: float) -> float:
    """p value of Rayleigh's test of uniformity on the circle for n angles of mean resultant
    length R (Zar, Biostatistical Analysis, 4th ed. 1999, eq. 27.4; within ~1e-3 of the
    exact tail for n >= 10), clipped to [0, 1]; NaN for n < 2."""
    if n < 2 or not math.isfinite(R):
        return math.nan
    Rn = n * R
    p = math.exp(math.sqrt(1 + 4 * n + 4 * (n * n - Rn * Rn)) - (1 + 2 * n))
    return min(1.0, max(0.0, p))


def band_test(lattice, bonds) -> dict:
    """Rayleigh's test on the cuts ``bonds`` along both reference axes; the axis of the
    larger R is reported, its p doubled (two axes tested): ``{n, axis, R, p, centre, R_y,
    R_x}`` (``R_y``, ``R_x``: each axis's R, for pooling runs on an axis fixed in advance)."""
    box = lattice.box(0.0)
    mid = cut_midpoints(lattice, bonds)
    n = len(mid)
    best, per_axis = None, {}
    for axis, L in (("y", box.Ly), ("x", box.Lx)):
        R, centre = concentration(mid[:, 0 if axis == "x" else 1], L)
        per_axis[f"R_{axis}"] = R
        if best is None or (math.isfinite(R) and R > best["R"]):
            best = dict(n=n, axis=axis, R=R, centre=centre)
    best.update(per_axis)
    p = rayleigh_p(n, best["R"])
    best["p"] = min(1.0, 2 * p) if math.isfinite(p) else p
    return best


def run_report(path) -> dict:
    """One row for the run file ``path``: parameters, the run's transition by crossover and
    stress drop, H_bend/H_total just above the drop, and the band test of its cuts before
    the drop (all, and the late half)."""
    run = qs.read_run(path)
    p = run["params"]
    ev = run["events"]
    lattice = qs.load_network(path, "network0").lattice
    tz = transition_z(ev)
    rel = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
    z_drop = float(tz["stress_drop"])
    above = rel[rel["z"] >= z_drop] if math.isfinite(z_drop) else rel
    bend_at_drop = float(above["bend_fraction"][-1]) if len(above) else math.nan
    cut = ev["severed"] >= 0
    if math.isfinite(z_drop):
        # the events down to the first one at or below the drop: the cut that dropped it
        # belongs to the crack
        first_below = np.flatnonzero(cut & (ev["z"] <= z_drop))
        stop = first_below[0] + 1 if len(first_below) else len(ev)
    else:
        stop = len(ev)
    bonds = ev["severed"][:stop][cut[:stop]]
    whole = band_test(lattice, bonds)
    late = band_test(lattice, bonds[len(bonds) // 2:])
    return dict(file=os.path.basename(os.fspath(path)), W=int(p["W"]), gamma=float(p["gamma"]),
                kappa=float(p["kappa"]), c=float(p["c"]), z0=float(p["z0"]),
                seed=int(p["seed"]), z_end=float(ev["z"][-1]), stop_reason=run["stop_reason"],
                crossover=float(tz["crossover"]), stress_drop=float(z_drop),
                bend_at_drop=bend_at_drop, n_cuts=whole["n"], axis=whole["axis"],
                R=whole["R"], p=whole["p"], centre=whole["centre"], R_y=whole["R_y"],
                R_x=whole["R_x"], R_late=late["R"],
                p_late=late["p"], axis_late=late["axis"],
                localised=bool((whole["p"] < P_LOCALISED) or (late["p"] < P_LOCALISED)))


def _pooled_p(ns, Rs) -> float:
    """Rayleigh's statistics of K independent samples pooled: ``2 sum n_k R_k^2`` against
    chi^2 with 2K degrees of freedom."""
    from scipy.stats import chi2

    Z = sum(n * R ** 2 for n, R in zip(ns, Rs))
    return float(chi2.sf(2 * Z, 2 * len(ns)))


def pooled(rows, axis: str = "y") -> list[dict]:
    """Runs pooled by (W, gamma, kappa, c, z0): Rayleigh's statistic on one ``axis`` fixed
    in advance, summed, ``Z = sum_k n_k R_k^2``; under uniform cuts ``2 Z`` is about chi^2
    with ``2 K`` degrees of freedom (K runs).  One dict per group: the key, K, the mean R on
    the axis, the number of runs localised, the number whose largest R is on ``axis``, and
    the pooled p."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["W"], r["gamma"], r["kappa"], r["c"], r["z0"]), []).append(r)
    out = []
    for key in sorted(groups):
        g = [r for r in groups[key] if r["n_cuts"] >= 2]
        if not g:
            continue
        out.append(dict(zip(("W", "gamma", "kappa", "c", "z0"), key), K=len(g),
                        mean_R=float(np.mean([r[f"R_{axis}"] for r in g])),
                        n_localised=sum(r["localised"] for r in g),
                        n_on_axis=sum(r["axis"] == axis for r in g),
                        p_pooled=_pooled_p([r["n_cuts"] for r in g],
                                           [r[f"R_{axis}"] for r in g])))
    return out


def band_profile(path, dz: float = 0.5, z_top: float = 6.0) -> list[dict]:
    """Where the cuts of the run file ``path`` lie, window by window in z: the severed bonds
    of the events with ``z_top - (k + 1) dz < z <= z_top - k dz`` (z after the event), per
    window ``{z_hi, n, R_y, R_x, p_y, sigma, bend}`` with ``p_y`` Rayleigh's p on y (one
    axis fixed in advance, not doubled), ``sigma`` the shear stress at the window's first
    relaxed record over the run's starting plateau (median of its first five) and ``bend``
    H_bend/H_total there.  Windows with fewer than two cuts are left out."""
    if not dz > 0:
        raise ValueError(f"dz must be > 0, got dz={dz}")
    run = qs.read_run(path)
    ev = run["events"]
    lattice = qs.load_network(path, "network0").lattice
    box = lattice.box(0.0)
    rel = ev[(ev["relaxed"] == 1) & (ev["n_bonds"] > 0)]
    s0 = float(np.median(rel["sigma_xy"][:5])) if len(rel) else math.nan
    cut = ev["severed"] >= 0
    out = []
    k = 0
    while len(ev) and z_top - k * dz > float(ev["z"].min()):
        # both edges from one formula: a window's lower edge is bit for bit the next one's
        # upper edge, so a cut on an edge falls in exactly one window
        hi, lo = z_top - k * dz, z_top - (k + 1) * dz
        k += 1
        m = cut & (ev["z"] <= hi) & (ev["z"] > lo)
        if m.sum() < 2:
            continue
        mid = cut_midpoints(lattice, ev["severed"][m])
        Ry, _ = concentration(mid[:, 1], box.Ly)
        Rx, _ = concentration(mid[:, 0], box.Lx)
        r = rel[rel["z"] <= hi]
        out.append(dict(z_hi=round(hi, 10), n=int(m.sum()), R_y=Ry, R_x=Rx,
                        p_y=rayleigh_p(int(m.sum()), Ry),
                        sigma=float(r["sigma_xy"][0] / s0) if len(r) else math.nan,
                        bend=float(r["bend_fraction"][0]) if len(r) else math.nan))
    return out


def pooled_profile(files, dz: float = 0.5, z_top: float = 6.0) -> list[dict]:
    """:func:`band_profile` of every run file, pooled per point (W, gamma, kappa, c, z0) and
    window on y: K runs, mean R_y, mean sigma and H_bend/H_total at the window's top, and the
    pooled p (``2 sum n R_y^2`` against chi^2 with 2K degrees of freedom)."""
    groups: dict[tuple, list[dict]] = {}
    for f in files:
        p = qs.io.read_run_params(f, "paths")
        key = (int(p["W"]), float(p["gamma"]), float(p["kappa"]), float(p["c"]),
               float(p["z0"]))
        for w in band_profile(f, dz, z_top):
            groups.setdefault(key + (w["z_hi"],), []).append(w)
    out = []
    for key in sorted(groups, key=lambda k: (k[:5], -k[5])):
        g = groups[key]
        out.append(dict(zip(("W", "gamma", "kappa", "c", "z0", "z_hi"), key), K=len(g),
                        n=int(np.mean([w["n"] for w in g])),
                        mean_R_y=float(np.mean([w["R_y"] for w in g])),
                        sigma=float(np.nanmean([w["sigma"] for w in g])),
                        bend=float(np.nanmean([w["bend"] for w in g])),
                        p_pooled=_pooled_p([w["n"] for w in g], [w["R_y"] for w in g])))
    return out


def plot_profile(rows, path) -> str:
    """Figure of :func:`pooled_profile`'s ``rows``: per point (one line each), the mean R_y of
    a window's cuts against the window's middle z, with what uniform cuts give
    (``E R = sqrt(pi / 4n)`` at the window's mean n per run, dotted), and the shear stress at
    the window's top over the run's start.  Returns the path written."""
    from quasistatic.plots import _plt

    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    pts = sorted({(r["W"], r["gamma"], r["kappa"], r["c"], r["z0"]) for r in rows})
    # a colour per c (as the study's figures), a marker and line per strain: with four
    # strains and three c a cycle of ten colours would repeat
    gammas = sorted({k[1] for k in pts})
    for key in pts:
        g = sorted((r for r in rows if (r["W"], r["gamma"], r["kappa"], r["c"], r["z0"]) == key),
                   key=lambda r: -r["z_hi"])
        dz = g[0]["z_hi"] - g[1]["z_hi"] if len(g) > 1 else 0.5
        zm = np.array([r["z_hi"] - dz / 2 for r in g])
        c = key[3]
        col = "0.45" if c == 0 else plt.cm.coolwarm(min(1.0, max(0.0, (c + 50) / 100)))
        j = gammas.index(key[1])
        mk, ls = "v^osDP"[j % 6], ("-", "--", "-.", (0, (5, 1)), (0, (1, 1)))[j % 5]
        lab = f"W={key[0]}, $\\gamma$={key[1]:g}, c={c:g}, $z_0$={key[4]:g} (K={g[0]['K']})"
        a1.plot(zm, [r["mean_R_y"] for r in g], marker=mk, ls=ls, color=col, label=lab)
        a1.plot(zm, [math.sqrt(math.pi / (4 * r["n"])) for r in g], ":", color=col, lw=0.7)
        a2.semilogy(zm, [r["sigma"] for r in g], marker=mk, ls=ls, color=col)
    for a in (a1, a2):
        a.set_xlabel(r"$z$ (window's middle; decreasing: time runs to the right)")
        a.invert_xaxis()
    a1.set_ylabel(r"mean $R_y$ of the cuts (dotted: uniform)")
    a2.set_ylabel(r"$\sigma_{xy}$ at the window's top / at the start")
    a1.legend(fontsize=6, ncol=2 if len(pts) > 6 else 1)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def run_key(row) -> tuple:
    """What makes a run the same run: size, strain, bending, feedback, start and seed."""
    return (row["W"], row["gamma"], row["kappa"], row["c"], row["z0"], row["seed"])


def distinct(rows, files):
    """One row (and file) per run: of files holding the same run (:func:`run_key`; e.g. one
    block with a lower floor, the same events carried further), the one that got furthest
    (lowest ``z_end``).  Keeps the first-seen order."""
    best: dict[tuple, int] = {}
    for i, r in enumerate(rows):
        k = run_key(r)
        if k not in best or r["z_end"] < rows[best[k]]["z_end"]:
            best[k] = i
    keep = sorted(best.values())
    return [rows[i] for i in keep], [files[i] for i in keep]


def run_files(paths) -> list[Path]:
    """The ``.h5`` run files among ``paths`` (files, or directories searched recursively)."""
    out = []
    for s in paths:
        q = Path(s)
        if q.is_dir():
            # a study's run directory may hold blocks as symbolic links
            out += sorted(Path(d) / n for d, _, names in os.walk(q, followlinks=True)
                          for n in names if n.endswith(".h5"))
        elif q.is_file():
            out.append(q)
        else:
            raise FileNotFoundError(f"paths: {s!r} is neither a run file nor a directory")
    return out


FIELDS = ["file", "W", "gamma", "kappa", "c", "z0", "seed", "z_end", "stop_reason", "crossover",
          "stress_drop", "bend_at_drop", "n_cuts", "axis", "R", "p", "centre", "R_y", "R_x",
          "R_late", "p_late", "axis_late", "localised"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("paths", nargs="+", help="run files (.h5) or directories of them")
    ap.add_argument("--csv", help="write the rows here too (with --profile, its table to "
                                  "CSV's name + _profile.csv)")
    ap.add_argument("--profile", type=float, metavar="DZ",
                    help="also the cuts window by window in z (width DZ, from z = 6 down), "
                         "pooled per point on y")
    ap.add_argument("--plot", metavar="PNG", help="with --profile: draw it here")
    ap.add_argument("--axis", choices=("y", "x"), default="y",
                    help="the axis the pooled test uses (fix it before looking; default y, "
                         "the shear plane)")
    a = ap.parse_args(argv)
    if a.plot and a.profile is None:
        ap.error("--plot needs --profile DZ")
    if a.profile is not None and not a.profile > 0:
        ap.error(f"--profile must be > 0, got {a.profile}")
    try:
        files = run_files(a.paths)
    except FileNotFoundError as e:
        ap.error(str(e))
    if not files:
        ap.error(f"paths: no .h5 run file in {' '.join(a.paths)}")
    rows, good = [], []
    for f in files:
        try:
            rows.append(run_report(f))
            good.append(f)
        except ValueError as e:        # not a severing run: say which, go on with the rest
            print(f"skipped {f}: {e}", file=sys.stderr)
    n_all = len(rows)
    rows, good = distinct(rows, good)
    if len(rows) < n_all:
        print(f"{n_all - len(rows)} file(s) hold a run found in another too: the one carried "
              f"furthest kept", file=sys.stderr)
    hdr = (f"{'W':>3} {'gamma':>5} {'c':>5} {'z0':>4} {'seed':>20} {'z_end':>6} {'cross':>6} "
           f"{'drop':>6} {'bend':>5} {'n':>4} {'ax':>2} {'R':>5} {'p':>8} {'R_late':>6} "
           f"{'p_late':>8} loc")
    print(hdr)
    for r in rows:
        print(f"{r['W']:>3} {r['gamma']:>5g} {r['c']:>5g} {r['z0']:>4g} {r['seed']:>20} "
              f"{r['z_end']:6.3f} {r['crossover']:6.3f} {r['stress_drop']:6.3f} "
              f"{r['bend_at_drop']:5.2f} {r['n_cuts']:>4} {r['axis']:>2} {r['R']:5.3f} "
              f"{r['p']:8.1e} {r['R_late']:6.3f} {r['p_late']:8.1e} "
              f"{'yes' if r['localised'] else 'no'}")
    print(f"\npooled on the {a.axis} axis (Rayleigh, 2 sum n R^2 ~ chi^2_2K):")
    print(f"{'W':>3} {'gamma':>5} {'kappa':>7} {'c':>5} {'z0':>4} {'K':>3} {'mean R':>7} "
          f"{'localised':>9} {'on axis':>7} {'p pooled':>9}")
    for g in pooled(rows, a.axis):
        print(f"{g['W']:>3} {g['gamma']:>5g} {g['kappa']:>7g} {g['c']:>5g} {g['z0']:>4g} "
              f"{g['K']:>3} {g['mean_R']:7.3f} {g['n_localised']:>9} {g['n_on_axis']:>7} "
              f"{g['p_pooled']:9.1e}")
    prof = []
    if a.profile is not None:
        print(f"\nby window of z (width {a.profile:g}), pooled on y:")
        print(f"{'W':>3} {'gamma':>5} {'c':>5} {'z0':>4} {'z in':>12} {'K':>3} {'n/run':>5} "
              f"{'mean R_y':>8} {'sigma/s0':>8} {'bend':>5} {'p pooled':>9}")
        prof = pooled_profile(good, a.profile)
        for g in prof:
            win = f"({g['z_hi'] - a.profile:.2f}, {g['z_hi']:.2f}]"
            print(f"{g['W']:>3} {g['gamma']:>5g} {g['c']:>5g} {g['z0']:>4g} {win:>12} "
                  f"{g['K']:>3} {g['n']:>5} {g['mean_R_y']:8.3f} {g['sigma']:8.2g} "
                  f"{g['bend']:5.2f} {g['p_pooled']:9.1e}")
        if a.plot:
            print(f"wrote {plot_profile(prof, a.plot)}")
    if a.csv:
        with open(a.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=FIELDS)
            w.writeheader()
            w.writerows(rows)
        if prof:
            stem = os.path.splitext(a.csv)[0]
            with open(f"{stem}_profile.csv", "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(prof[0]))
                w.writeheader()
                w.writerows(prof)
    return 0


if __name__ == "__main__":
    sys.exit(main())
