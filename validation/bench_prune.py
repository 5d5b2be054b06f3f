"""What pruning costs per severing event (issue 10, per-event overhead).

    python validation/bench_prune.py                 # W = 32, 64, 128
    python validation/bench_prune.py --W 64 --cuts 500

Scene: a W x W network at z0 = 3.9 (kappa = 1e-5, seed 1), then random single-bond cuts with
``Network.remove_bonds`` (which prunes after each cut, as the severing loop does) until
z <= 2.5 or ``--cuts`` cuts.  Prints the CPU time per cut (median, mean, max) and, on the
starting network, one call of the compiled biconnected components (``edge_blocks``) against
networkx's (``edge_blocks_nx``, the reference the tests compare it with), from this one run.
CPU time (``time.process_time``, single-threaded) because the machine is shared.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from quasistatic.network import make_network
from quasistatic.pruning import edge_blocks, edge_blocks_nx


def _cpu(fn, reps):
    t0 = time.process_time()
    for _ in range(reps):
        fn()
    return (time.process_time() - t0) / reps


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64, 128])
    ap.add_argument("--cuts", type=int, default=0, help="cuts per W (0: down to z = 2.5)")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    edge_blocks(3, np.array([[0, 1], [1, 2]]))  # compile (or load the cache) outside the timing
    print(f"{'W':>4} {'cuts':>5} | prune per cut, CPU ms: {'median':>7} {'mean':>7} {'max':>7} | "
          f"edge_blocks vs networkx, ms: {'compiled':>8} {'networkx':>8} {'ratio':>6}")
    for W in a.W:
        net = make_network(W, 3.9, kappa=1e-5, seed=a.seed)
        e = net.lattice.bonds[net.active]
        n = net.lattice.n_nodes
        reps = max(1, 2000 // W)
        t_c = _cpu(lambda: edge_blocks(n, e), reps)
        t_nx = _cpu(lambda: edge_blocks_nx(n, e), max(1, reps // 10))
        rng = np.random.default_rng(a.seed + 1)
        ts = []
        while net.z > 2.5 and net.n_bonds > 0 and (not a.cuts or len(ts) < a.cuts):
            b = int(rng.choice(np.flatnonzero(net.active)))
            t0 = time.process_time()
            net.remove_bonds([b])
            ts.append(time.process_time() - t0)
        ts = 1e3 * np.asarray(ts)
        print(f"{W:>4} {len(ts):>5} | {'':>22}{np.median(ts):>7.2f} {ts.mean():>7.2f} "
              f"{ts.max():>7.1f} | {'':>29}{1e3 * t_c:>8.2f} {1e3 * t_nx:>8.1f} "
              f"{t_nx / t_c:>6.0f}x", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
