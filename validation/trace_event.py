"""Trace one relaxation of the severing benchmark: energy, max force and the lowest
curvatures of the Hessian along the solver's path (issue 10, docs/performance.md session 6).

    python validation/trace_event.py --W 32 --c -50 --event 371
    python validation/trace_event.py --W 32 --c -50 --event 371 --eig-at 60 130 200 300

The scene is ``bench_severing.py``'s (z 3.6 -> 2.4, gamma 0.2, kappa 1e-5, seed 1, ftol 1e-10).
The run is replayed up to ``--event`` (the same path, bit for bit: the same calls in the same
order), that event's relaxation is taken with its own start and warm solver state, and it is
relaxed again with a callback.  Printed: E - E_final and max |f| every few steps; how far the
nodes moved; and at the ``--eig-at`` steps (and the end) the lowest eigenvalues of the dense
reduced Hessian (free DOFs minus the pinned node) with the gradient's components on them.
Dense eigenvalues need ~n^2 * 8 bytes and n^3 work: W <= 64 only (n ~ 7400, ~1 min).
"""
from __future__ import annotations

import argparse
import copy
import os
import tempfile

import numpy as np

import quasistatic as qs
import quasistatic.solvers as solvers
from quasistatic.solvers.minimum import reduced_dofs


def capture(W, c, event, seed=1):
    """(model, x0, state) of relaxation number ``event`` (0 = the cold start) of the
    benchmark run; relaxations after event 0 are one per event when ``c != 0``."""
    orig, calls, got = solvers.relax, [0], {}

    def rec(m, x0, **kw):
        if calls[0] == event:
            # a snapshot: the run's own call goes on to update the state in place
            got["case"] = (m, np.array(x0, copy=True), copy.deepcopy(kw.get("state")))
        calls[0] += 1
        return orig(m, x0, **kw)

    solvers.relax = rec
    try:
        with tempfile.TemporaryDirectory() as tmp:
            qs.sever(W=W, z0=3.6, gamma=0.2, kappa=1e-5, c=c, z_min=2.4, seed=seed,
                     on_fail="flag", max_events=event + 1, out=os.path.join(tmp, "t.h5"),
                     progress=False)
    finally:
        solvers.relax = orig
    if "case" not in got:
        raise SystemExit(f"--event {event}: the run made only {calls[0]} relaxations")
    return got["case"]


def lowest_modes(model, x, k=6):
    """The ``k`` lowest eigenvalues of the reduced Hessian at ``x`` and |g . v| on them,
    and the number of negative eigenvalues and the largest one."""
    dofs, _ = reduced_dofs(model)
    H = model.hessian(x)
    A = (H.toarray() if hasattr(H, "toarray") else np.asarray(H))[np.ix_(dofs, dofs)]
    w, V = np.linalg.eigh(A)
    g = model.gradient(x)[dofs]
    return w[:k], np.abs(V[:, :k].T @ g), int(np.sum(w < 0)), float(w[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=32)
    ap.add_argument("--c", type=float, default=-50.0)
    ap.add_argument("--event", type=int, default=371, help="relaxation to trace (>= 1)")
    ap.add_argument("--eig-at", type=int, nargs="*", default=[],
                    help="steps at which to compute the lowest eigenvalues (the first "
                         "accepted step at or after each)")
    ap.add_argument("--every", type=int, default=0, help="print every k-th step (0: ~40 lines)")
    a = ap.parse_args(argv)
    if a.event < 1:
        ap.error(f"--event must be >= 1 (0 is the cold start), got {a.event}")
    if a.eig_at and a.W > 64:
        ap.error(f"--eig-at needs a dense Hessian: W <= 64, got W = {a.W}")
    m, x0, state = capture(a.W, a.c, a.event)
    trace, at = [], {}

    def cb(r):
        trace.append((r.nit, r.energy, r.fmax))
        # the callback sees accepted steps only: the first one at or after each request
        for k in a.eig_at:
            if r.nit >= k and not any(k == j for j, _ in at):
                at[(k, r.nit)] = (np.array(r.x, copy=True), r.energy, r.fmax)

    res = solvers.relax(m, x0, ftol=1e-10, state=state, callback=cb)
    Ef = res.energy
    d = (res.x - x0).reshape(-1, 2)[np.asarray(m.used, bool)]
    dn = np.hypot(d[:, 0], d[:, 1])
    print(f"W={a.W} c={a.c:g} relaxation {a.event}: {res.nit} steps, {res.n_setups} "
          f"factorisations, success={res.success}, E {m.energy(x0):.6e} -> {Ef:.6e}")
    print(f"displacements: max {dn.max():.3f}, rms {np.sqrt(np.mean(dn ** 2)):.3f} l0; "
          f"{int(np.sum(dn > 0.01))} of {len(dn)} nodes moved > 0.01 l0")
    every = a.every or max(1, len(trace) // 40)
    print(f"{'step':>5} {'E - E_final':>12} {'max |f|':>9}")
    for i in sorted(set(range(0, len(trace), every)) | {len(trace) - 1} if trace else []):
        n, E, fm = trace[i]
        print(f"{n:>5} {E - Ef:>12.3e} {fm:>9.2e}")
    at[("end", res.nit)] = (res.x, res.energy, res.fmax)
    for (_, key), (x, E, fm) in at.items():
        w, gv, nneg, wmax = lowest_modes(m, x)
        print(f"step {key}: E - E_final {E - Ef:.2e}, max |f| {fm:.1e}, {nneg} negative "
              f"eigenvalues, largest {wmax:.2f}; lowest {np.array2string(w, precision=2)}, "
              f"|g.v| {np.array2string(gv, precision=1)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
