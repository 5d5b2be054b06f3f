"""Factorisation backends on the reduced Hessian of the benchmark scene (issue 3).

W x W network, z = 3.3, kappa = 1e-5, gamma = 0.2; the Hessian is taken at the relaxed state
(``--state relaxed``, default for W <= 64) or its PSD part at the affine state (``--state
affine``, no relaxation needed; the default for larger W), plus tau/2 on the diagonal as in the
minimum check.  Prints the best of ``--repeat`` timings of a new factorisation, a numeric
refactorisation with the kept symbolic part, and one solve, for SuperLU and qdldl (and
CHOLMOD when scikit-sparse is installed, for comparison only), and the ratios to SuperLU.

    python validation/bench_factor.py --W 64
    python validation/bench_factor.py --W 128 --state affine

The compiled LDL^T is also timed on two threads (``ldl x2``, :func:`quasistatic.solvers.
set_threads`), with its ratios to one thread: meaningful on an otherwise idle machine only.

When ``pypardiso`` (MKL PARDISO, a PyPI wheel on x86_64; not a dependency) is installed it
is timed too, on the same matrix, one MKL thread: symmetric indefinite (``mtype = -2``),
METIS ordering, no scaling or matching (so that its inertia, ``iparm(22)/(23)``, is the
inertia of the matrix), Bunch-Kaufman pivoting, pivot perturbation 1e-14 (``iparm(10)``);
the inertia, the number of perturbed pivots and the residual are printed beside ours.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp

import quasistatic as q
from quasistatic.solvers import relax
from quasistatic.solvers.assembly import HessianAssembler, add_diag
from quasistatic.solvers.minimum import curvature_shift, reduced_dofs
from quasistatic.solvers import using_threads
from quasistatic.solvers.precond import Factor, available_backends


def best(f, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--W", type=int, default=64)
    ap.add_argument("--state", choices=("relaxed", "affine"), default=None)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    state = a.state or ("relaxed" if a.W <= 64 else "affine")
    net = q.make_network(a.W, 3.3, kappa=1e-5, gamma=0.2, seed=1)
    m = net.model()
    x = net.x.ravel()
    if state == "relaxed":
        x = relax(m, x, kappa_continuation=True).x
    dofs, _ = reduced_dofs(m)
    A = HessianAssembler(m, dofs)(m, x, psd=(state == "affine"))
    tau, _ = curvature_shift(A, 1e-10)
    A = add_diag(A, 0.5 * tau)
    b = np.random.default_rng(0).standard_normal(A.shape[0])
    print(f"W={a.W} ({state}): n={A.shape[0]} nnz={A.nnz}")
    rows = {}
    for backend in available_backends()[::-1]:
        t_new, F = best(lambda: Factor(A, backend=backend), a.repeat)
        t_re, F2 = best(lambda: Factor(A, symbolic=F.symbolic, backend=backend), a.repeat)
        t_solve, z = best(lambda: F2.solve(b), a.repeat)
        res = np.linalg.norm(A @ z - b) / np.linalg.norm(b)
        rows[backend] = (t_new, t_re, t_solve)
        print(f"  {backend:8s} new {1e3 * t_new:7.2f} ms  refactor {1e3 * t_re:7.2f} ms  "
              f"solve {1e3 * t_solve:6.3f} ms  nnz(factor) {F.nnz}  n_neg {F.n_neg}  "
              f"residual {res:.1e}")
    if "ldl" in rows:  # the same backend on two threads (quasistatic.solvers.set_threads)
        with using_threads(2):
            t_new, F = best(lambda: Factor(A, backend="ldl"), a.repeat)
            t_re, F2 = best(lambda: Factor(A, symbolic=F.symbolic, backend="ldl"), a.repeat)
            t_solve, z = best(lambda: F2.solve(b), a.repeat)
        res = np.linalg.norm(A @ z - b) / np.linalg.norm(b)
        split = F.symbolic.split
        r = [x / y for x, y in zip((t_new, t_re, t_solve), rows["ldl"])]
        print(f"  ldl x2   new {1e3 * t_new:7.2f} ms  refactor {1e3 * t_re:7.2f} ms  "
              f"solve {1e3 * t_solve:6.3f} ms  n_neg {F.n_neg}  residual {res:.1e}  "
              f"(subtrees {split[0] if split else '-'} / "
              f"{split[1] - split[0] if split else '-'}, separator "
              f"{F.n - split[1] if split else '-'}; two threads / one: new {r[0]:.2f}, "
              f"refactor {r[1]:.2f}, solve {r[2]:.2f})")
    try:
        from sksparse.cholmod import analyze
    except ImportError:
        print("  cholmod: scikit-sparse not installed (not a dependency; comparison only)")
    else:
        Ac = A.tocsc()
        for mode in ("supernodal", "simplicial"):
            an = analyze(Ac, mode=mode, ordering_method="amd")
            t_re, C = best(lambda: an.cholesky(Ac), a.repeat)
            t_solve, _ = best(lambda: C(b), a.repeat)
            print(f"  cholmod {mode:10s} numeric {1e3 * t_re:7.2f} ms  solve {1e3 * t_solve:6.3f} ms")
    _pardiso(A, b, a.repeat)
    if "qdldl" in rows and "superlu" in rows:
        r = [q_ / s_ for q_, s_ in zip(rows["qdldl"], rows["superlu"])]
        print(f"  ratio qdldl/superlu: new {r[0]:.2f}, refactor {r[1]:.2f}, solve {r[2]:.2f}")


def _pardiso(A, b, repeat):
    try:
        import mkl  # noqa: F401  (mkl-service, if present, to pin one thread)
        mkl.set_num_threads(1)
    except ImportError:
        pass
    try:
        from pypardiso.pardiso_wrapper import PyPardisoSolver
    except ImportError:
        print("  pardiso: pypardiso not installed (not a dependency; comparison only)")
        return
    U = sp.triu(A, format="csr")
    U.sort_indices()
    s = PyPardisoSolver(mtype=-2)
    for k, v in ((2, 2), (10, 14), (11, 0), (13, 0), (21, 1)):
        s.set_iparm(k, v)

    def phase(ph):
        s.set_phase(ph)
        return s._call_pardiso(U, b)

    t_new, _ = best(lambda: phase(12), repeat)
    t_re, _ = best(lambda: phase(22), repeat)
    t_solve, z = best(lambda: phase(33), repeat)
    res = np.linalg.norm(A @ z - b) / np.linalg.norm(b)
    print(f"  pardiso  new {1e3 * t_new:7.2f} ms  refactor {1e3 * t_re:7.2f} ms  "
          f"solve {1e3 * t_solve:6.3f} ms  n_neg {s.get_iparm(23)}  perturbed pivots "
          f"{s.get_iparm(14)}  residual {res:.1e}")


if __name__ == "__main__":
    main()
