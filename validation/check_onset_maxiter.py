"""Does the Newton iteration cap near gamma_c bias the kappa = 0 onset of phase_boundary.py?

Re-runs one literature-convention sample with another cap and prints every bisection step:
    python validation/check_onset_maxiter.py W z seed maxiter
(docs/validation.md, section 1b; output of W=64 z=3.3 seed=2 maxiter=20000 in
validation/out_lit/check_maxiter_w64_seed2.log)
"""
import sys, time, json, numpy as np, quasistatic as qs
from quasistatic.transition import onset_by_bisection
W, z, seed, maxiter = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
net = qs.make_network(W, z, kappa=0.0, seed=seed, z_convention="diluted")
cache, log = {}, []
def stress(g):
    below = [k for k in cache if k <= g]; n = net.copy()
    if below:
        k0 = max(below); n.x, n.gamma = cache[k0].copy(), k0
    n.set_gamma(g, affine=True); m = n.model(); t = time.perf_counter()
    rr = qs.relax(m, n.x.ravel(), ftol=1e-11, maxiter=maxiter)
    cache[g] = rr.x.reshape(-1, 2); s = qs.stress_tensor(m, rr.x)[0, 1]
    log.append(dict(gamma=g, sigma=float(s), success=bool(rr.success), nit=int(rr.nit), fmax=float(rr.fmax), t=time.perf_counter()-t))
    print(json.dumps(log[-1]), flush=True)
    return s
t = time.perf_counter()
g = onset_by_bisection(stress, 1e-3, 1.0, threshold=1e-9, rtol=2e-3)
print(json.dumps(dict(W=W, z=z, seed=seed, maxiter=maxiter, onset=g, seconds=time.perf_counter()-t,
                      n_unconverged=sum(not r["success"] for r in log))), flush=True)
