"""The critical strain of bulk dilation and uniaxial extension against z (kappa > 0).

For every (mode, z, seed) a network at connectivity z (W = 32, kappa = 1e-5 by default) is
deformed quasi-statically along the mode (:func:`quasistatic.shear.deform`: log-spaced strains,
refined where the modulus changes fast; uniaxial relaxes the transverse stress to zero at every
strain).  Estimators of eps_c per sample, the ones the shear boundary uses
(validation/phase_boundary.py): ``peak_dGamma`` (peak of the differential nonaffinity),
``crossover`` (first strain with H_bend/H_total < 1/2), ``K_departure`` (first strain where the
modulus exceeds ten times its small-strain bending plateau); with ``--kappa 0`` (bulk and pure
only) ``onset``, the smallest strain with sigma_mode > 1e-9 mu/l0 by bisection; for uniaxial
also ``nu_peak``, the
strain of the largest differential Poisson ratio (the signature Shivers, Arzash & MacKintosh,
PRL 124, 038002 (2020), arXiv:1905.09844, report at the uniaxial transition).

Per sample: one line in ``OUT/mode_boundary_samples.jsonl`` as soon as it is done
(``--resume`` skips those); then ``OUT/mode_boundary_summary.csv`` (mean, s.e.m., n per mode, z,
estimator), ``OUT/mode_boundary.json`` and ``OUT/mode_boundary.png`` (with the simple-shear
boundary of docs/figures/phase_boundary_summary.csv at the same W and kappa, when present).

    python validation/mode_boundary.py                 # default: W = 32, 3 seeds, ~12 CPU-min
    python validation/mode_boundary.py --smoke         # seconds (W = 8)
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time

import numpy as np

import quasistatic as qs
from quasistatic.shear import deform, strain_schedule
from quasistatic.transition import departure, first_crossing, mean_sem, peak_location

ESTIMATORS = ("peak_dGamma", "crossover", "K_departure", "nu_peak", "onset")
EPS_MAX = dict(bulk=0.3, uniaxial=0.6, pure=0.5, shear=1.0)


def onset_sample(mode, W, z, seed):
    """kappa = 0: the smallest strain with sigma_mode > 1e-9 mu/l0, by bisection in log eps,
    each relaxation warm-started from the nearest strain already relaxed below (as
    phase_boundary.py does for shear)."""
    from quasistatic.deformation import deformation_gradient, mode_stress
    from quasistatic.transition import onset_by_bisection

    c0 = time.process_time()
    net = qs.make_network(W, z, kappa=0.0, seed=seed)
    net.set_deformation(np.eye(2), affine=False)
    cache, unconverged = {}, []

    def stress(e):
        below = [k for k in cache if k <= e]
        n = net.copy()
        if below:
            n.x = cache[max(below)].copy()
            n.F = deformation_gradient(mode, max(below))
        n.set_deformation(deformation_gradient(mode, e), affine=True)
        m = n.model()
        rr = qs.relax(m, n.x.ravel(), ftol=1e-11)
        if not rr.success:
            unconverged.append(e)
        cache[e] = rr.x.reshape(-1, 2)
        return mode_stress(m, rr.x, mode, e)

    onset = onset_by_bisection(stress, 1e-3, EPS_MAX[mode], threshold=1e-9, rtol=2e-3)
    return dict(mode=mode, W=W, kappa=0.0, z_target=z, z=net.z, seed=seed, onset=onset,
                n_steps=len(cache), n_unconverged=len(unconverged), outer_iters=len(cache),
                cpu_seconds=time.process_time() - c0)


def sample(mode, W, kappa, z, seed, spd):
    if kappa == 0:
        if mode == "uniaxial":
            raise ValueError("kappa = 0 uniaxial: the transverse size of a floppy network is "
                             "undetermined (zero transverse stiffness); use kappa > 0")
        return onset_sample(mode, W, z, seed)
    c0 = time.process_time()
    net = qs.make_network(W, z, kappa=kappa, seed=seed)
    res = deform(net, mode, strain_schedule(1e-3, EPS_MAX[mode], spd), refine=True,
                 max_refine=2, on_fail="flag")
    r = res.records
    out = dict(mode=mode, W=W, kappa=kappa, z_target=z, z=net.z, seed=seed,
               n_steps=len(r), n_refined=res.n_refined,
               n_unconverged=int(np.sum(r["converged"] == 0)),
               outer_iters=int(r["outer_iters"].sum()),
               peak_dGamma=peak_location(r["strain"], r["diff_nonaffinity"], log=True),
               crossover=first_crossing(r["strain"], r["bend_fraction"], 0.5, log=True),
               K_departure=departure(r["strain"], r["modulus"], factor=10.0, n_plateau=3),
               modulus_small=float(r["modulus"][0]))
    if mode == "uniaxial":
        out["nu_peak"] = peak_location(r["strain"], r["poisson"], log=True)
        out["nu_max"] = float(np.nanmax(r["poisson"]))
        out["nu_small"] = float(r["poisson"][0])
    out["cpu_seconds"] = time.process_time() - c0
    return out


def summarize(rows):
    out = []
    keys = sorted({(r["mode"], r["W"], r["kappa"], r["z_target"]) for r in rows})
    for mode, W, kappa, z in keys:
        grp = [r for r in rows if (r["mode"], r["W"], r["kappa"], r["z_target"])
               == (mode, W, kappa, z)]
        for e in ESTIMATORS + ("nu_max", "nu_small", "modulus_small"):
            vals = [r.get(e, math.nan) for r in grp]
            if all(v is None or not np.isfinite(v) for v in vals):
                continue
            m, s, n = mean_sem([math.nan if v is None else v for v in vals])
            out.append(dict(mode=mode, W=W, kappa=kappa, z_target=z,
                            z=float(np.mean([r["z"] for r in grp])), estimator=e,
                            value=m, sem=s, n=n, n_samples=len(grp)))
    return out


def plot(summary, path, shear_csv=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = sorted({s["mode"] for s in summary})
    fig, axes = plt.subplots(1, len(modes), figsize=(5.2 * len(modes), 4.2), squeeze=False,
                             layout="constrained")
    shear = []
    if shear_csv and os.path.exists(shear_csv):
        with open(shear_csv) as f:
            shear = list(csv.DictReader(f))
    for ax, mode in zip(axes[0], modes):
        Ws = {s["W"] for s in summary if s["mode"] == mode}
        kap = {s["kappa"] for s in summary if s["mode"] == mode}
        for k, e in enumerate(ESTIMATORS):
            pts = sorted((s["z"], s["value"], s["sem"]) for s in summary
                         if s["mode"] == mode and s["estimator"] == e
                         and np.isfinite(s["value"]))
            if not pts:
                continue
            z, v, se = map(np.array, zip(*pts))
            ax.errorbar(z, v, yerr=np.nan_to_num(se), marker="os^Dv"[k], ms=4, capsize=2,
                        label=f"{mode}: {e}")
        sh = sorted((float(r["z"]), float(r["gamma_c"]), float(r["sem"] or "nan"))
                    for r in shear if r["estimator"] == "crossover"
                    and int(r["W"]) in Ws and float(r["kappa"]) in kap)
        if sh:
            z, v, se = map(np.array, zip(*sh))
            ax.errorbar(z, v, yerr=np.nan_to_num(se), color="0.5", ls="--", marker=".",
                        label=r"simple shear $\gamma_c$: crossover (phase_boundary.py)")
        ax.set_yscale("log")
        ax.set_xlabel("z (simulated, pruned network)")
        ax.set_ylabel(r"critical strain $\epsilon_c$ of the mode")
        ax.set_title(f"mode {mode}, W = {sorted(Ws)}, kappa = {sorted(kap)}",
                     fontsize="medium")
        ax.legend(fontsize="x-small")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--modes", nargs="+", default=["bulk", "uniaxial"],
                    choices=["shear", "pure", "bulk", "uniaxial"])
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--z", type=float, nargs="+", default=[3.2, 3.4, 3.5, 3.6, 3.7, 3.8])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps-per-decade", type=int, default=6)
    ap.add_argument("--out", default="validation/out")
    ap.add_argument("--shear-csv", default="docs/figures/phase_boundary_summary.csv")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--smoke", action="store_true")
    a = ap.parse_args(argv)
    if a.smoke:
        a.W, a.z, a.seeds, a.steps_per_decade = 8, [3.6, 3.9], 1, 3
    os.makedirs(a.out, exist_ok=True)
    jl = os.path.join(a.out, "mode_boundary_samples.jsonl")
    rows = []
    if a.resume and os.path.exists(jl):
        with open(jl) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    elif os.path.exists(jl):
        os.remove(jl)
    done = {(r["mode"], r["W"], r["kappa"], r["z_target"], r["seed"]) for r in rows}
    c0 = time.process_time()
    for seed in range(a.seeds):  # seed-major: a study stopped early is balanced
        for mode in a.modes:
            for z in a.z:
                if (mode, a.W, a.kappa, z, seed) in done:
                    continue
                r = sample(mode, a.W, a.kappa, z, seed, a.steps_per_decade)
                rows.append(r)
                with open(jl, "a") as f:
                    f.write(json.dumps(r) + "\n")
                print(f"{mode:9s} z={z:.2f} seed={seed} eps_c: "
                      + " ".join(f"{e}={r.get(e, math.nan):.4g}" for e in ESTIMATORS)
                      + f"  [{r['cpu_seconds']:.1f} s CPU, {r['outer_iters']} relaxations, "
                        f"{r['n_unconverged']} unconverged]", flush=True)
    summary = summarize(rows)
    with open(os.path.join(a.out, "mode_boundary_summary.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    with open(os.path.join(a.out, "mode_boundary.json"), "w") as f:
        json.dump(dict(summary=summary, cpu_seconds_this_call=time.process_time() - c0,
                       cpu_seconds_samples=float(sum(r["cpu_seconds"] for r in rows))), f,
                  indent=1)
    plot(summary, os.path.join(a.out, "mode_boundary.png"), a.shear_csv)
    print(f"\n{'mode':9s} {'z':>6s} {'estimator':>12s} {'eps_c':>9s} {'sem':>8s} n")
    for s in summary:
        print(f"{s['mode']:9s} {s['z']:6.3f} {s['estimator']:>12s} {s['value']:9.4f} "
              f"{s['sem']:8.4f} {s['n']}")
    print(f"CPU time of the samples: {sum(r['cpu_seconds'] for r in rows):.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
