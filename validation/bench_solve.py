"""Two variants of the LDL^T triangular solve against the package's (issue 10, session 9).

    python validation/bench_solve.py                 # W = 64 and 128
    python validation/bench_solve.py --W 64 --repeat 40

The package's solve (:func:`quasistatic.solvers.ldl._solve`) is column oriented: a forward
pass that scatters each column of L into x, a pass over D, and a backward pass that
gathers each column.  Measured here against it, on the same factor and right-hand side:

* ``supernodal``: columns j, j+1, ... merged into a block when ``parent[j] = j+1`` and their
  counts differ by one (they then share the rows below the block); x is gathered once per
  block on those rows instead of once per column.  The order of every subtraction is the
  one of the column solve, so the result is bit for bit the same (checked and printed).
* ``split-sums``: the backward pass with four partial sums (the serial dependence of
  ``s -= L[p] x[Li[p]]`` broken; the result differs at round-off, printed).

Matrix: the reduced Hessian's PSD part at the affine state of the benchmark scene (W x W,
z = 3.3, kappa = 1e-5, gamma = 0.2, seed 1) plus tau/2 on the diagonal, as in
``bench_factor.py --state affine``, in the package's METIS ordering.  CPU time
(``time.process_time``; the machine is shared) of ``--repeat`` interleaved rounds of 20
solves per variant; the ratio is the median of the per-round ratios.  Session 9 measured
the supernodal solve 1.22x slower at W = 64 and even at W = 128, the split sums 0.98-0.99x
(docs/performance.md), so neither is in the package.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import quasistatic as q
from quasistatic.solvers import ldl as L
from quasistatic.solvers.assembly import HessianAssembler, add_diag
from quasistatic.solvers.minimum import curvature_shift, reduced_dofs
from quasistatic.solvers.precond import fill_ordering

jit = L._jit


@jit
def _pattern(n, Ap, Ai, Lp, parent, Li, flag, lnz):
    """Row indices of L (column j in ``Li[Lp[j]:Lp[j+1]]``, ascending) from the pattern
    alone: the traversal of :func:`quasistatic.solvers.ldl._numeric` without values."""
    for k in range(n):
        flag[k] = k
        lnz[k] = 0
    for k in range(n):
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            while flag[i] != k:
                if i != k:
                    Li[Lp[i] + lnz[i]] = k
                    lnz[i] += 1
                flag[i] = k
                i = parent[i]


@jit
def _solve_supernodal(n, Lp, Lx, D, perm, sn, rp, rows, b, out):
    x = np.empty(n)
    tmp = np.empty(n)
    for j in range(n):
        x[j] = b[perm[j]]
    ns = len(sn) - 1
    for s in range(ns):
        f, last = sn[s], sn[s + 1] - 1
        r0, nb = rp[s], rp[s + 1] - rp[s]
        for t in range(nb):
            tmp[t] = x[rows[r0 + t]]
        for j in range(f, last + 1):
            xj = x[j]
            p0 = Lp[j]
            for i in range(j + 1, last + 1):
                x[i] -= Lx[p0 + i - j - 1] * xj
            pb = p0 + last - j
            for t in range(nb):
                tmp[t] -= Lx[pb + t] * xj
        for t in range(nb):
            x[rows[r0 + t]] = tmp[t]
    for j in range(n):
        x[j] /= D[j]
    for s in range(ns - 1, -1, -1):
        f, last = sn[s], sn[s + 1] - 1
        r0, nb = rp[s], rp[s + 1] - rp[s]
        for t in range(nb):
            tmp[t] = x[rows[r0 + t]]
        for j in range(last, f - 1, -1):
            sj = x[j]
            p0 = Lp[j]
            for i in range(j + 1, last + 1):
                sj -= Lx[p0 + i - j - 1] * x[i]
            pb = p0 + last - j
            for t in range(nb):
                sj -= Lx[pb + t] * tmp[t]
            x[j] = sj
    for j in range(n):
        out[perm[j]] = x[j]
    return out


@jit
def _solve_split_sums(n, Lp, Li, Lx, D, perm, b, out):
    x = np.empty(n)
    for j in range(n):
        x[j] = b[perm[j]]
    for j in range(n):
        xj = x[j]
        for p in range(Lp[j], Lp[j + 1]):
            x[Li[p]] -= Lx[p] * xj
    for j in range(n):
        x[j] /= D[j]
    for j in range(n - 1, -1, -1):
        s0 = s1 = s2 = s3 = 0.0
        p, e = Lp[j], Lp[j + 1]
        while p + 3 < e:
            s0 += Lx[p] * x[Li[p]]
            s1 += Lx[p + 1] * x[Li[p + 1]]
            s2 += Lx[p + 2] * x[Li[p + 2]]
            s3 += Lx[p + 3] * x[Li[p + 3]]
            p += 4
        while p < e:
            s0 += Lx[p] * x[Li[p]]
            p += 1
        x[j] = x[j] - ((s0 + s1) + (s2 + s3))
    for j in range(n):
        out[perm[j]] = x[j]
    return out


def supernodes(s: L.Symbolic):
    """(sn, rp, rows, Li): block starts (n_blocks + 1,), and per block the rows below it
    (``rows[rp[b]:rp[b+1]]``); ``Li`` the full row pattern of L."""
    n, lnz, par = s.n, np.diff(s.Lp), s.parent
    Li = np.empty(s.nnz_L, np.int64)
    _pattern(n, s.Ap, s.Ai, s.Lp, par, Li, np.empty(n, np.int64), np.empty(n, np.int64))
    cont = np.zeros(n, bool)
    cont[1:] = (par[:-1] == np.arange(1, n)) & (lnz[:-1] == lnz[1:] + 1)
    starts = np.flatnonzero(~cont)
    sn = np.r_[starts, n].astype(np.int64)
    w = np.diff(sn)
    beg, end = s.Lp[starts] + (w - 1), s.Lp[starts + 1]
    nbel = end - beg
    rp = np.r_[0, np.cumsum(nbel)].astype(np.int64)
    rows = Li[np.repeat(beg - rp[:-1], nbel) + np.arange(rp[-1])]
    return sn, rp, rows, Li


def bench_matrix(W: int):
    """The benchmark matrix: the PSD part of the reduced Hessian of the W x W bench network
    (z = 3.3, kappa = 1e-5, gamma = 0.2, seed 1) at the affine state, plus tau/2."""
    net = q.make_network(W, 3.3, kappa=1e-5, gamma=0.2, seed=1)
    m = net.model()
    dofs, _ = reduced_dofs(m)
    A = HessianAssembler(m, dofs)(m, net.x.ravel(), psd=True)
    tau, _ = curvature_shift(A, 1e-10)
    return add_diag(A, 0.5 * tau)


def bench(W: int, repeat: int) -> None:
    A = bench_matrix(W)
    s = L.Symbolic(A, fill_ordering(A)[0])
    F = L.LDL(A, s)
    sn, rp, rows, Li = supernodes(s)
    w = np.diff(sn)
    lnz = np.diff(s.Lp)
    share = np.add.reduceat(lnz, sn[:-1])
    print(f"W={W}: n={s.n} nnz(L)={s.nnz_L}, {len(w)} blocks (mean width {w.mean():.2f}; "
          f"{share[w <= 3].sum() / s.nnz_L:.0%} of L in width 2-3, "
          f"{share[w >= 16].sum() / s.nnz_L:.0%} in width >= 16); "
          f"pattern from symbolic == numeric's: {np.array_equal(Li, F.Li)}")
    b = np.random.default_rng(0).standard_normal(s.n)
    args = (s.n, s.Lp, F.Li, F.Lx, F.D, s.perm, b)
    variants = {
        "column (package)": lambda: L._solve(*args, np.empty(s.n)),
        "supernodal": lambda: _solve_supernodal(s.n, s.Lp, F.Lx, F.D, s.perm, sn, rp, rows,
                                                b, np.empty(s.n)),
        "split-sums": lambda: _solve_split_sums(*args, np.empty(s.n)),
    }
    ref = variants["column (package)"]()
    for name, f in variants.items():
        y = f()
        print(f"  {name:17s} identical: {np.array_equal(y, ref)}  "
              f"rel. diff {np.linalg.norm(y - ref) / np.linalg.norm(ref):.1e}")
    t = {k: [] for k in variants}
    for _ in range(repeat):
        for k, f in variants.items():
            t0 = time.process_time()
            for _ in range(20):
                f()
            t[k].append((time.process_time() - t0) / 20)
    base = np.array(t["column (package)"])
    for k, v in t.items():
        v = np.array(v)
        print(f"  {k:17s} CPU per solve: median {1e3 * np.median(v):.3f} ms, "
              f"min {1e3 * v.min():.3f} ms; ratio to the column solve {np.median(v / base):.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--repeat", type=int, default=40)
    a = ap.parse_args(argv)
    if a.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {a.repeat}")
    for W in a.W:
        if W < 4:
            ap.error(f"--W must be >= 4, got {W}")
    for W in a.W:
        bench(W, a.repeat)


if __name__ == "__main__":
    main()
