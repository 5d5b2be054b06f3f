"""How much of the sparse factorisation a supernodal (dense-block) code could speed up (issue 10).

On the bench matrix of ``bench_factor.py`` (W x W, z = 3.3, kappa = 1e-5, gamma = 0.2, the PSD
part of the reduced Hessian at the affine state plus tau/2, the package's nested-dissection
ordering) prints the compiled LDL^T's numeric refactorisation time (best of ``--repeat``), its
multiply-adds (sum of squared column counts) and rate, the share of those multiply-adds in
fundamental supernodes of width >= 8, 32 and 64 (columns j, j+1 merged when parent(j) = j + 1
and their counts differ by one), numpy's dense Cholesky rate at n = 64, 128, 256 (one BLAS
thread with OMP_NUM_THREADS=1), and the bound on the speed-up if the supernodes of width >= 32
ran at the dense n = 128 rate and those of width 8-31 at the n = 64 rate, at no cost for
gathering and scattering (docs/performance.md, "Session 24").

    OMP_NUM_THREADS=1 python validation/factor_structure.py --W 32 64 128
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_solve import bench_matrix, supernodes  # noqa: E402

from quasistatic.solvers.precond import Factor  # noqa: E402


def dense_rate(k, repeat=20):
    """Multiply-adds per second of numpy's dense Cholesky of an SPD k x k matrix."""
    M = np.random.default_rng(0).standard_normal((k, k))
    M = M @ M.T + k * np.eye(k)
    t = time.perf_counter()
    for _ in range(repeat):
        np.linalg.cholesky(M)
    return k ** 3 / 3 / ((time.perf_counter() - t) / repeat)


def structure(W, repeat=7):
    A = bench_matrix(W)
    F = Factor(A, backend="ldl")
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        Factor(A, symbolic=F.symbolic, backend="ldl")
        ts.append(time.perf_counter() - t)
    s = F.symbolic
    cnt = np.diff(s.Lp).astype(float)  # below-diagonal column counts of L
    n = s.n
    cuts = supernodes(s)[0]  # the fundamental supernodes, as bench_solve.py's supernodal solve
    width = np.diff(cuts)
    fl = np.add.reduceat(cnt ** 2, cuts[:-1])
    return dict(n=n, nnz=int(cnt.sum()), madds=float(np.sum(cnt ** 2)), t=min(ts),
                share={w: float(fl[width >= w].sum() / fl.sum()) for w in (8, 32, 64)},
                widest=int(width.max()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args(argv)
    if any(w < 4 for w in a.W):
        ap.error(f"--W must be >= 4, got {a.W}")
    if a.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {a.repeat}")
    r64, r128, r256 = (dense_rate(k) for k in (64, 128, 256))
    print(f"dense Cholesky: {r64 / 1e9:.2f} / {r128 / 1e9:.2f} / {r256 / 1e9:.2f} G multiply-adds/s "
          f"at n = 64 / 128 / 256")
    print(f"{'W':>4} {'n':>6} {'nnz(L)':>8} {'Mmadd':>7} {'refactor ms':>11} {'G/s':>5} "
          f"{'>=8':>5} {'>=32':>5} {'>=64':>5} {'widest':>6} {'bound':>6}")
    for W in a.W:
        r = structure(W, a.repeat)
        rate = r["madds"] / r["t"]
        s8, s32 = r["share"][8], r["share"][32]
        bound = (1 / rate) / (s32 / r128 + (s8 - s32) / r64 + (1 - s8) / rate)
        print(f"{W:>4} {r['n']:>6} {r['nnz']:>8} {r['madds'] / 1e6:>7.1f} {1e3 * r['t']:>11.2f} "
              f"{rate / 1e9:>5.2f} {s8:>5.0%} {s32:>5.0%} {r['share'][64]:>5.0%} "
              f"{r['widest']:>6} {bound:>5.2f}x", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
