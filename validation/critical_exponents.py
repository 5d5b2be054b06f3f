r"""Critical exponents f and phi of the strain-controlled rigidity transition at fixed z.

Near the kappa = 0 critical strain gamma_c the differential shear modulus scales as
``K ~ (gamma - gamma_c)^f`` above gamma_c (kappa = 0), and with bending the curves of all
kappa collapse as ``K / |dgamma|^f = G_pm(kappa / |dgamma|^phi)``, dgamma = gamma - gamma_c
(Shivers, Arzash, Sharma & MacKintosh, PRL 122, 188003 (2019), eq. 1; there, triangular
networks at z = 3.3, W = 140: f = 0.73 +- 0.04, phi = 2.26 +- 0.09).

Per realization (network at nominal z, ``--z-convention diluted`` by default, the one that
reproduces the published gamma_c, docs/validation.md section 1b):

1. **gamma_c** = the kappa = 0 onset (sigma_xy > 1e-9 mu/l0), taken from a phase-boundary
   study's samples (``--onsets``, resolved there to 0.2 % in gamma) and refined here by
   bisection in a +-0.2 % bracket to ``--onset-rtol`` (default 1.5e-4, i.e. ~4e-5 in gamma),
   warm-starting every bisection step from the highest floppy state found; a realization
   without a stored onset gets a full bisection first.
2. **kappa = 0 above gamma_c**: from the highest floppy state, strains gamma_c + dgamma for
   dgamma on ``--dg-points`` log-spaced values in [``--dg-min``, ``--dg-max``], each
   warm-started from the previous minimum; K by linear response
   (:func:`quasistatic.shear.linear_response`).
3. **kappa > 0** (``--kappas``) on the *same* network (the kappa = 0 pruned topology, so that
   gamma_c is that network's): from gamma_c - dg_max (relaxed from the affine state) up through
   gamma_c - dgamma (dgamma decreasing), gamma_c itself, then gamma_c + dgamma.

Each realization is appended to ``OUT/critical_exponents_samples.jsonl`` when done; ``--resume``
skips the seeds already there.  The analysis (fits, collapse, figure) is
``validation/critical_exponents_analysis.py``.

    python validation/critical_exponents.py                    # default: W = 64, z = 3.3,
                                                               # seeds 0-9 (~40 CPU-min here)
    python validation/critical_exponents.py --seeds 16 --resume   # more realizations
    python validation/critical_exponents.py --smoke --out /tmp/x  # seconds (W = 16)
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
from quasistatic.network import Z_CONVENTIONS, Network
from quasistatic.shear import linear_response
from quasistatic.transition import onset_by_bisection

THRESHOLD = 1e-9  # mu/l0, the onset threshold of validation/phase_boundary.py
FTOL = 1e-11


def _relax(net, g, x_start, g_start):
    """Relax ``net``'s topology at strain ``g`` from positions ``x_start`` held at
    ``g_start`` (plus the affine increment).  Returns (x (N,2), model, result)."""
    n = net.copy()
    n.x, n.gamma = x_start.copy(), g_start
    n.set_gamma(g, affine=True)
    m = n.model()
    r = qs.relax(m, n.x.ravel(), ftol=FTOL)
    return r.x.reshape(-1, 2), m, r


def refine_onset(net, gc0, rtol, bracket=2e-3, gmin=1e-3, gmax=1.0):
    """kappa = 0 onset of ``net`` near ``gc0`` (NaN: none): bisection in log gamma.

    Returns (gamma_c, x_floppy, g_floppy, n_relax, n_unconverged): the onset and the highest
    floppy state found (positions and its strain), the start of the rigid-side path."""
    cache = {}
    uncon = [0]

    def stress(g):
        below = [k for k in cache if k <= g]
        if below:
            k0 = max(below)
            x0, g0 = cache[k0][0], k0
        else:
            x0, g0 = net.x, net.gamma
        x, m, r = _relax(net, g, x0, g0)
        uncon[0] += int(not r.success)
        s = float(qs.stress_tensor(m, r.x)[0, 1])
        cache[g] = (x, s)
        return s

    if math.isfinite(gc0):
        lo, hi = gc0 * (1 - bracket), gc0 * (1 + bracket)
        # widen if the stored onset (other warm-start path) does not bracket this one
        for _ in range(6):
            if stress(lo) <= THRESHOLD:
                break
            lo *= 1 - 5 * bracket
        for _ in range(6):
            if stress(hi) > THRESHOLD:
                break
            hi *= 1 + 5 * bracket
        gc = onset_by_bisection(stress, lo, hi, threshold=THRESHOLD, rtol=rtol)
    else:
        gc = onset_by_bisection(stress, gmin, gmax, threshold=THRESHOLD, rtol=rtol)
    floppy = [k for k, (x, s) in cache.items() if s <= THRESHOLD and k <= gc]
    if not floppy or not math.isfinite(gc):
        return math.nan, None, None, len(cache), uncon[0]
    gf = max(floppy)
    return gc, cache[gf][0], gf, len(cache), uncon[0]


def path(net, gammas, x0, g0):
    """Relax along increasing ``gammas`` from (x0, g0); K by linear response at each."""
    K, conv, sig = [], [], []
    x, g = x0, g0
    for gg in gammas:
        x, m, r = _relax(net, gg, x, g)
        g = gg
        k, _, _ = linear_response(m, r.x)
        K.append(float(k))
        conv.append(int(r.success))
        sig.append(float(qs.stress_tensor(m, r.x)[0, 1]))
    return K, conv, sig


def realization(W, z, seed, conv, kappas, dgs, gc_stored, rtol):
    t0 = time.process_time()
    net = qs.make_network(W, z, kappa=0.0, gamma=0.0, seed=seed, z_convention=conv)
    out = dict(W=W, z_target=z, z=net.z, z_diluted=net.info["z_diluted"], seed=seed,
               z_convention=conv, gamma_c_stored=gc_stored, onset_rtol=rtol)
    gc, xf, gf, nrel, nun = refine_onset(net, gc_stored, rtol)
    out.update(gamma_c=gc, onset_relaxations=nrel, onset_unconverged=nun)
    if not math.isfinite(gc):
        out["error"] = "no onset found"
        out["cpu_seconds"] = time.process_time() - t0
        return out
    dgs = np.asarray(dgs, float)
    K0, c0, s0 = path(net, gc + dgs, xf, gf)
    out["kappa0"] = dict(dgamma=dgs.tolist(), K=K0, converged=c0, sigma_xy=s0)
    below = dgs[dgs < gc - 1e-3][::-1]  # dgamma decreasing towards gamma_c
    for kappa in kappas:
        nk = Network(net.lattice, net.active.copy(), 0.0, net.mu, float(kappa))
        signed = np.concatenate([-below, [0.0], dgs])
        Kk, ck, sk = path(nk, gc + signed, nk.x, 0.0)
        out[f"kappa={kappa:g}"] = dict(kappa=float(kappa), dgamma=signed.tolist(), K=Kk,
                                       converged=ck, sigma_xy=sk)
    out["cpu_seconds"] = time.process_time() - t0
    return out


def extend_kappa0(r, dg_hi, n_hi):
    """Add kappa = 0 strains beyond the main grid, dgamma in (dg_max, dg_hi] (``n_hi`` log-spaced
    points), to a finished realization ``r``: cold relaxation from the affine state at
    gamma_c + dg_max (its K set beside the warm-path K at the same strain: a check that the
    rigid-side minimum does not depend on the path), then warm-started upwards."""
    t0 = time.process_time()
    net = qs.make_network(r["W"], r["z_target"], kappa=0.0, gamma=0.0, seed=r["seed"],
                          z_convention=r["z_convention"])
    gc = r["gamma_c"]
    dg_max = max(r["kappa0"]["dgamma"])
    dgs = np.geomspace(dg_max, dg_hi, n_hi + 1)
    K, conv, sig = path(net, gc + dgs, net.x, 0.0)
    r["kappa0_high"] = dict(dgamma=dgs[1:].tolist(), K=K[1:], converged=conv[1:],
                            sigma_xy=sig[1:], K_cold_at_dg_max=K[0],
                            K_warm_at_dg_max=r["kappa0"]["K"][-1])
    r["cpu_seconds_extend"] = time.process_time() - t0
    return r


def stored_onsets(path_, W, z, conv):
    """{seed: onset} of the kappa = 0 samples in a phase-boundary samples.jsonl."""
    res = {}
    if path_ and os.path.exists(path_):
        with open(path_) as f:
            for line in f:
                if not line.strip():
                    continue
                r = json.loads(line)
                if (r.get("W") == W and r.get("kappa") == 0.0 and r.get("z_target") == z
                        and r.get("z_convention", "pruned") == conv and "onset" in r):
                    res[int(r["seed"])] = float(r["onset"])
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=64)
    ap.add_argument("--z", type=float, default=3.3, help="nominal connectivity")
    ap.add_argument("--z-convention", default="diluted", choices=list(Z_CONVENTIONS))
    ap.add_argument("--seeds", type=int, default=10, help="realizations: seeds 0..N-1")
    ap.add_argument("--kappas", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4, 1e-3])
    ap.add_argument("--dg-min", type=float, default=1e-3)
    ap.add_argument("--dg-max", type=float, default=0.2)
    ap.add_argument("--dg-points", type=int, default=10)
    ap.add_argument("--onset-rtol", type=float, default=1.5e-4)
    ap.add_argument("--onsets", default="validation/out_lit/phase_boundary_samples.jsonl",
                    help="phase_boundary samples with kappa = 0 onsets to start from")
    ap.add_argument("--out", default="validation/out_exponents")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--extend", type=float, default=None, metavar="DG_HI",
                    help="only add kappa = 0 strains up to gamma_c + DG_HI (e.g. 1.0) to the "
                         "realizations in OUT that lack them (see extend_kappa0)")
    ap.add_argument("--extend-points", type=int, default=4)
    ap.add_argument("--smoke", action="store_true", help="W = 16, two seeds, 2 kappas")
    a = ap.parse_args(argv)
    if a.smoke:
        a.W, a.seeds, a.kappas, a.dg_points, a.onsets = 16, 2, [1e-5, 1e-4], 4, None
        a.dg_min, a.dg_max = 3e-3, 0.1
    for name in ("dg_min", "dg_max"):
        v = getattr(a, name)
        if not (0 < v < 1):
            ap.error(f"--{name.replace('_', '-')} must lie in (0, 1), got {v}")
    if a.dg_min >= a.dg_max or a.dg_points < 2:
        ap.error("need --dg-min < --dg-max and --dg-points >= 2")
    if any(not (k > 0 and math.isfinite(k)) for k in a.kappas):
        ap.error(f"--kappas must be finite and > 0, got {a.kappas}")
    os.makedirs(a.out, exist_ok=True)
    jsonl = os.path.join(a.out, "critical_exponents_samples.jsonl")
    if a.extend is not None:
        with open(jsonl) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        for r in rows:
            if "error" not in r and "kappa0_high" not in r:
                extend_kappa0(r, a.extend, a.extend_points)
                print(f"seed {r['seed']}: K(dg_max) cold {r['kappa0_high']['K_cold_at_dg_max']:.6g}"
                      f" warm {r['kappa0_high']['K_warm_at_dg_max']:.6g}; "
                      f"{r['cpu_seconds_extend']:.0f} s CPU", flush=True)
                tmp = jsonl + ".tmp"  # rewrite atomically after every realization
                with open(tmp, "w") as f:
                    f.writelines(json.dumps(x) + "\n" for x in rows)
                os.replace(tmp, jsonl)
        return 0
    done = set()
    if os.path.exists(jsonl):
        if not a.resume:
            os.remove(jsonl)
        else:
            with open(jsonl) as f:
                done = {(r["W"], r["z_target"], r["seed"], r["z_convention"])
                        for r in map(json.loads, filter(str.strip, f))}
    onsets = stored_onsets(a.onsets, a.W, a.z, a.z_convention)
    dgs = np.geomspace(a.dg_min, a.dg_max, a.dg_points)
    for seed in range(a.seeds):
        if (a.W, a.z, seed, a.z_convention) in done:
            continue
        r = realization(a.W, a.z, seed, a.z_convention, a.kappas, dgs,
                        onsets.get(seed, math.nan), a.onset_rtol)
        with open(jsonl, "a") as f:
            f.write(json.dumps(r) + "\n")
        print(f"W={a.W} z={a.z} seed={seed}: gamma_c={r['gamma_c']:.6f} "
              f"(stored {r['gamma_c_stored']:.6f}), {r['cpu_seconds']:.0f} s CPU", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
