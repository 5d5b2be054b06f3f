"""Time energy, gradient and Hessian assembly at W = 32, 64, 128 (and the ratio to W = 32).

    python validation/bench_assembly.py [--W 32 64 128] [--repeat 5]

Prints, per size: nodes, bonds, triplets, the best-of-`repeat` time of each assembly, and the
time per node relative to the smallest size (1.0 = exactly linear in N).  Ratios are taken
in the same run, so they are meaningful on a noisy machine; absolute times are not.
"""
import argparse
import time

import numpy as np

import quasistatic as qs


def best(f, repeat):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def main():
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--z", type=float, default=3.3)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    print(f"{'W':>5} {'nodes':>7} {'bonds':>7} {'trip':>7} {'energy_s':>9} {'grad_s':>9} "
          f"{'hess_s':>9} {'hess_psd_s':>10} {'hess/node vs first':>19}")
    ref = None
    for W in a.W:
        net = qs.make_network(W, a.z, kappa=a.kappa, gamma=0.2, seed=1)
        m = net.model()
        x = net.x.ravel() + 1e-3 * np.random.default_rng(0).standard_normal(2 * net.lattice.n_nodes)
        te = best(lambda: m.energy(x), a.repeat)
        tg = best(lambda: m.energy_gradient(x), a.repeat)
        th = best(lambda: m.hessian(x), a.repeat)
        tp = best(lambda: m.hessian(x, psd=True), a.repeat)
        per = th / net.n_nodes
        ref = ref or per
        print(f"{W:>5} {net.n_nodes:>7} {net.n_bonds:>7} {len(m.triplets):>7} {te:>9.4f} "
              f"{tg:>9.4f} {th:>9.4f} {tp:>10.4f} {per / ref:>19.2f}")


if __name__ == "__main__":
    main()
