"""Preconditioners for the reduced Hessian: sparse factorisation, pyamg, Jacobi.

All preconditioners expose ``solve(r) -> z`` (approximately ``A^{-1} r``, SPD) and
``kind``.  :class:`Factor` also reports the inertia of the matrix it factorised, which is
how the solvers test for a minimum and find directions of negative curvature.
"""
from __future__ import annotations

import time
import warnings
import weakref

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

_SLU_OPTS = dict(SymmetricMode=True)

try:  # a small, self-contained LDL^T (the OSQP project's QDLDL): 3x faster than SuperLU here
    import qdldl as _qdldl
except ImportError:  # pragma: no cover - qdldl is a dependency; SuperLU stays the fallback
    _qdldl = None

from . import ldl as _ldl
from .ordering import _pymetis, fill_ordering  # noqa: F401 - fill_ordering is public here

BACKENDS = ("ldl", "qdldl", "superlu")
SPLIT_UFACTOR = 100  # METIS imbalance (1/1000) of the second ordering tried for two threads


def available_backends() -> tuple:
    """The factorisation backends importable here."""
    ok = {"ldl": _ldl.AVAILABLE, "qdldl": _qdldl is not None, "superlu": True}
    return tuple(b for b in BACKENDS if ok[b])


def default_backend() -> str:
    """``"ldl"`` (compiled here, nested-dissection ordering) when numba is importable, else
    ``"qdldl"`` when that is, else ``"superlu"``.

    Measured (docs/performance.md): per factorisation of the severing Hessian the compiled
    LDL^T with METIS ordering is as fast as qdldl at W = 64 and 1.5x faster at W = 128, and
    it gives the pivots without qdldl's copy of L.
    """
    if _ldl.AVAILABLE:
        return "ldl"
    return "qdldl" if _qdldl is not None else "superlu"


class _QdldlPool:
    """The reusable 'symbolic' part of qdldl factorisations of one sparsity pattern.

    qdldl's ``update`` refactorises numerically with the ordering (AMD) and elimination
    tree of an existing solver, in about half the time of a new one; but it overwrites that
    solver.  A :class:`Factor` therefore owns its solver for as long as it lives (a factor,
    once built, never changes: side runs may share it), and hands it back here when it is
    garbage-collected; new factors of the same pattern take such spare solvers.
    """

    max_spares = 2

    def __init__(self, A):
        self.n = A.shape[0]
        self.indptr = A.indptr.copy()
        self.indices = A.indices.copy()
        rows = np.repeat(np.arange(self.n), np.diff(A.indptr))
        # A is symmetric: the lower triangle of its CSR is the upper triangle in CSC
        self.mask = A.indices <= rows
        self.upper_indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(rows[self.mask], minlength=self.n))]).astype(np.int64)
        self.upper_indices = A.indices[self.mask]
        self.spares = []

    def matches(self, A) -> bool:
        return (A.shape[0] == self.n and len(A.indices) == len(self.indices)
                and np.array_equal(A.indptr, self.indptr)
                and np.array_equal(A.indices, self.indices))

    def upper(self, A):
        return sp.csc_matrix((A.data[self.mask], self.upper_indices, self.upper_indptr),
                             shape=(self.n, self.n))

    def release(self, solver):
        if len(self.spares) < self.max_spares:
            self.spares.append(solver)


class Factor:
    """Sparse ``L D L^T`` factorisation of a symmetric matrix ``A`` (n x n), no pivoting.

    ``D``'s signs give the inertia of ``A`` (Sylvester), which is how the solvers test for
    a minimum and find directions of negative curvature; ``solve`` applies ``A^{-1}``.

    Backends (``backend=``, default :func:`default_backend`):

    * ``"qdldl"``: QDLDL (AMD ordering, elimination tree, numeric factorisation).  A matrix
      with a zero pivot cannot be factorised: ``failed`` is set, ``n_neg`` is None.
    * ``"superlu"``: scipy's SuperLU with ``diag_pivot_thresh=0`` and ``SymmetricMode``,
      so that it pivots on the diagonal, row and column permutations agree and
      ``U = D L^T``.  If SuperLU had to pivot off the diagonal the inertia is unknown
      (``n_neg = None``).

    ``symbolic`` is what an earlier factor of the same (or, for SuperLU, a shrinking)
    sparsity pattern lets this one reuse (``F.symbolic``): SuperLU's minimum-degree
    ordering, or a pool of qdldl solvers.  A stale or mismatched one is ignored.

    ``probe=True``: the caller needs the factor only if ``A`` is positive definite; the
    ``"ldl"`` backend then stops at the first negative pivot (``partial``: such a factor
    cannot solve, ``n_neg`` is a lower bound, :meth:`negative_direction` gives that pivot's
    direction).  Positive definite matrices are factorised exactly as without it; the
    other backends ignore it.
    """

    kind = "factor"
    partial = False

    def __init__(self, A, symbolic=None, backend=None, probe=False):
        backend = backend or default_backend()
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got backend={backend!r}")
        if backend == "qdldl" and _qdldl is None:
            raise ImportError("backend='qdldl' needs the qdldl package (pip install qdldl)")
        if backend == "ldl" and not _ldl.AVAILABLE:
            raise ImportError("backend='ldl' needs numba (pip install numba)")
        self.backend = backend
        self.n = A.shape[0]
        self.failed = False
        if backend == "ldl":
            self._init_ldl(A.tocsr(), symbolic, probe)
        elif backend == "qdldl":
            self._init_qdldl(A.tocsr(), symbolic)
        else:
            self._init_superlu(A.tocsc(), symbolic)
        self.symmetric = self.n_neg is not None

    def _init_ldl(self, A, sym, probe):
        threads = _ldl.get_threads()
        if not (isinstance(sym, _ldl.Symbolic) and sym.matches(A) and sym.threads == threads):
            sym = _ldl.Symbolic(A, fill_ordering(A)[0], threads=threads)
            if sym.split is not None and _pymetis is not None:
                # METIS's default bisection may leave one subtree with 60 % of the work
                # (measured at W = 64): a tighter one, if its two-thread cost is lower
                tight = _ldl.Symbolic(A, fill_ordering(A, ufactor=SPLIT_UFACTOR)[0],
                                      threads=threads)
                if tight.split is not None and tight.split_cost < sym.split_cost:
                    sym = tight
        self.symbolic = sym
        F = self._ldl = _ldl.LDL(A, sym, probe=probe)
        self.failed = F.failed
        self.partial = F.partial
        self.d = np.full(self.n, np.nan) if F.failed else F.D
        self.n_neg = F.n_neg
        self.nnz = sym.nnz_L + self.n

    def _init_qdldl(self, A, pool):
        if not (isinstance(pool, _QdldlPool) and pool.matches(A)):
            pool = _QdldlPool(A)
        self.symbolic = pool
        U = pool.upper(A)
        try:
            if pool.spares:
                solver = pool.spares.pop()
                solver.update(U, upper=True)
            else:
                solver = _qdldl.Solver(U, upper=True)
        except RuntimeError:  # a zero pivot: A is not quasi-definite in this ordering
            self._solver, self.failed = None, True
            self.d, self.n_neg, self.nnz = np.full(self.n, np.nan), None, 0
            return
        self._solver = solver
        weakref.finalize(self, pool.release, solver)
        L, d, _ = solver.factors()
        self.d = d
        self.n_neg = int(np.sum(d <= 0))
        self.nnz = L.nnz + self.n

    def _init_superlu(self, A, order):
        if order is not None and not (isinstance(order, np.ndarray) and len(order) == self.n):
            order = None
        if order is None:
            lu = sla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options=_SLU_OPTS)
            # the ordering SuperLU chose: new index k holds old index order[k]
            self.symbolic = np.argsort(lu.perm_c)
            self._lu, self._pre = lu, None
        else:
            self.symbolic = order
            Ap = A[order][:, order].tocsc()
            self._lu = sla.splu(Ap, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                options=_SLU_OPTS)
            self._pre = order
        lu = self._lu
        self.d = lu.U.diagonal()
        on_diag = bool(np.array_equal(lu.perm_r, lu.perm_c))
        self.n_neg = int(np.sum(self.d <= 0)) if on_diag else None
        self.nnz = lu.L.nnz + lu.U.nnz

    @property
    def positive_definite(self) -> bool:
        return self.n_neg == 0 and bool(np.all(np.isfinite(self.d)))

    def solve(self, r):
        if self.failed:
            raise RuntimeError("this factorisation failed (zero pivot); it cannot solve")
        if self.partial:
            raise RuntimeError("a probe factorisation of an indefinite matrix cannot solve")
        if self.backend == "ldl":
            return self._ldl.solve(r)
        if self.backend == "qdldl":
            return self._solver.solve(np.ascontiguousarray(r, dtype=float))
        if self._pre is None:
            return self._lu.solve(r)
        z = np.empty_like(r)
        z[self._pre] = self._lu.solve(r[self._pre])
        return z

    def negative_direction(self):
        """A vector ``w`` with ``w^T A w = 1/D_kk < 0`` for the most negative pivot.

        With ``B = P^T A P = L D L^T`` (L unit lower triangular), ``w = A^{-1} P L e_k
        = P L^{-T} e_k / D_kk`` (one full solve) gives ``w^T A w = 1/D_kk``.
        """
        if not self.symmetric or self.n_neg == 0:
            return None
        if self.backend == "ldl":
            return self._ldl.negative_direction()
        if self.backend == "qdldl":
            L, d, p = self._solver.factors()  # A = P (I + L) D (I + L)^T P^T, P[p[j], j] = 1
            k = int(np.argmin(d))
            v = L[:, [k]].toarray().ravel()
            v[k] += 1.0
            b = np.empty_like(v)
            b[p] = v
            return self.solve(b)
        lu = self._lu
        # SuperLU: B = L U with U = D L^T in its internal order
        k = int(np.argmin(self.d))
        Lk = lu.L[:, [k]].toarray().ravel()
        b = Lk[lu.perm_r]  # Pr b = L e_k, since (Pr b)[perm_r[i]] = b[i]
        w = lu.solve(b)
        if self._pre is not None:
            z = np.empty_like(w)
            z[self._pre] = w
            w = z
        return w


class Jacobi:
    """Diagonal preconditioner ``1/|A_ii|`` (the simple reference)."""

    kind = "jacobi"
    n_neg = None
    positive_definite = False

    def __init__(self, A, floor=1e-12):
        d = np.abs(A.diagonal())
        scale = d.max() if len(d) else 1.0
        self.dinv = 1.0 / np.maximum(d, floor * scale)
        self.nnz = len(d)

    def solve(self, r):
        return self.dinv * r

    def negative_direction(self):
        return None


class AMG:
    """pyamg smoothed-aggregation hierarchy on the PSD Hessian, used as one V-cycle.

    BSR 2x2 blocks, near-null space B = the two uniform translations (rigid rotations are
    not zero modes of a periodic box), symmetric strength with a low threshold, energy
    smoothing of the prolongator, Gauss-Seidel symmetric smoothing, ``pinv`` coarse solve
    (tolerates the floppy near-singular coarse operators).  Reused across steps and events
    while its CG counts stay low.
    """

    kind = "amg"
    n_neg = None
    positive_definite = False

    def __init__(self, A, n_extra_modes=0):
        import pyamg

        n = A.shape[0]
        B = np.zeros((n, 2))
        B[0::2, 0] = 1.0
        B[1::2, 1] = 1.0
        if n_extra_modes:
            # low-energy modes of the (shifted) matrix: a few steps of smoothing on random
            # vectors approximate the floppy near-null space the aggregation must see
            rng = np.random.default_rng(0)
            V = rng.standard_normal((n, n_extra_modes))
            Dinv = 1.0 / np.maximum(A.diagonal(), 1e-12)
            for _ in range(20):
                V = V - 0.6 * Dinv[:, None] * (A @ V)
            B = np.hstack([B, V])
        Ab = sp.bsr_matrix(A, blocksize=(2, 2)) if n % 2 == 0 else A.tocsr()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.ml = pyamg.smoothed_aggregation_solver(
                Ab, B=B, symmetry="symmetric", strength=("symmetric", {"theta": 0.0}),
                smooth=("energy", {"degree": 2}), max_coarse=500, coarse_solver="pinv",
                presmoother=("gauss_seidel", {"sweep": "symmetric"}),
                postsmoother=("gauss_seidel", {"sweep": "symmetric"}), keep=False)
        self._M = self.ml.aspreconditioner(cycle="V")
        self.nnz = int(sum(lv.A.nnz for lv in self.ml.levels))

    def solve(self, r):
        return self._M @ r

    def negative_direction(self):
        return None


def build(kind, A, symbolic=None, **kw):
    """Build the preconditioner ``kind`` for the SPD(-shifted) matrix ``A``; return (P, t)."""
    t0 = time.perf_counter()
    if kind == "factor":
        P = Factor(A, symbolic=symbolic)
    elif kind == "amg":
        P = AMG(A, **kw)
    elif kind == "jacobi":
        P = Jacobi(A)
    else:  # pragma: no cover - validated earlier
        raise ValueError(kind)
    return P, time.perf_counter() - t0
