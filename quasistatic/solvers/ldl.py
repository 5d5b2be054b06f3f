r"""A sparse ``L D L^T`` factorisation without pivoting, compiled with numba.

The up-looking algorithm of T. A. Davis, "Algorithm 849: A concise sparse Cholesky
factorization package", ACM TOMS 31, 587 (2005) (the LDL package; QDLDL follows it too),
written here from the paper's description: an elimination tree and the column counts of
``L`` from the pattern (:func:`_symbolic`, once per sparsity pattern and ordering), then
each row of ``L`` by a sparse triangular solve along the tree (:func:`_numeric`).

Why our own and not qdldl's: the inertia test needs ``D``, which qdldl hands out only with
a copy of all of ``L`` (``Solver.factors()``, measured at W = 64 as a third of the cost of
the factorisation itself), and qdldl fixes its own ordering (AMD), whereas here any fill-
reducing ordering can be used: the one of qdldl's AMD, or nested dissection from METIS
(``pymetis``) when it is installed.

The matrix is given as CSR of a symmetric matrix (both triangles), the ordering as ``perm``:
the factorised matrix is ``B = A[perm][:, perm]``.
"""
from __future__ import annotations

import numpy as np

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a dependency
    _nb = None

AVAILABLE = _nb is not None


def _jit(f):
    if _nb is None:
        return f
    return _nb.njit(cache=True, nogil=True, error_model="numpy")(f)


@_jit
def _symbolic(n, Ap, Ai, parent, lnz, flag):
    """Elimination tree ``parent`` and column counts ``lnz`` of L for the upper CSC (Ap, Ai)."""
    for k in range(n):
        parent[k] = -1
        flag[k] = k
        lnz[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            if i < k:
                while flag[i] != k:
                    if parent[i] == -1:
                        parent[i] = k
                    lnz[i] += 1
                    flag[i] = k
                    i = parent[i]


@_jit
def _numeric(n, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, pattern, flag, lnz, stop_neg):
    """Numeric LDL^T of the upper CSC (Ap, Ai, Ax); returns ``(n_neg, k_stop)``: the number
    of pivots < 0, or -1 at an exact zero (or non-finite) pivot, where the factorisation
    stops; with ``stop_neg`` it also stops at the first negative pivot (``k_stop``, else -1).
    Rows ``0..k_stop`` of L and ``D[:k_stop + 1]`` are then complete, and column j of L
    holds its first ``lnz[j]`` entries."""
    n_neg = 0
    for k in range(n):
        y[k] = 0.0
        top = n
        flag[k] = k
        lnz[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            y[i] += Ax[p]
            ln = 0
            while flag[i] != k:
                pattern[ln] = i
                ln += 1
                flag[i] = k
                i = parent[i]
            while ln > 0:
                top -= 1
                ln -= 1
                pattern[top] = pattern[ln]
        d = y[k]
        y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            p2 = Lp[i] + lnz[i]
            for p in range(Lp[i], p2):
                y[Li[p]] -= Lx[p] * yi
            lki = yi / D[i]
            d -= lki * yi
            Li[p2] = k
            Lx[p2] = lki
            lnz[i] += 1
        D[k] = d
        if d == 0.0 or not np.isfinite(d):
            return -1, k
        if d < 0.0:
            n_neg += 1
            if stop_neg:
                return n_neg, k
    return n_neg, -1


@_jit
def _solve(n, Lp, Li, Lx, D, perm, b, out):
    """``out = A^{-1} b`` for ``A[perm][:, perm] = L D L^T``."""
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
        s = x[j]
        for p in range(Lp[j], Lp[j + 1]):
            s -= Lx[p] * x[Li[p]]
        x[j] = s
    for j in range(n):
        out[perm[j]] = x[j]
    return out


@_jit
def _lt_solve_unit(n, Lp, Lend, Li, Lx, k, out):
    """``u = L^{-T} e_k`` (the columns of L below the diagonal, unit diagonal; column j
    held in ``Lp[j]:Lend[j]``, which may stop at row k)."""
    for j in range(n):
        out[j] = 0.0
    out[k] = 1.0
    for j in range(k - 1, -1, -1):
        s = 0.0
        for p in range(Lp[j], Lend[j]):
            s -= Lx[p] * out[Li[p]]
        out[j] = s
    return out


class Symbolic:
    """The part of a factorisation that depends only on the sparsity pattern and ordering.

    ``A``: a symmetric CSR matrix (its pattern); ``perm`` (n,): the ordering.  Holds the
    upper-triangular CSC pattern of ``A[perm][:, perm]``, the gather index that fills it from
    ``A.data``, the elimination tree and the column pointers of L.
    """

    def __init__(self, A, perm):
        n = A.shape[0]
        self.n = n
        self.indptr = A.indptr.copy()
        self.indices = A.indices.copy()
        self.perm = np.ascontiguousarray(perm, dtype=np.int64)
        pinv = np.empty(n, dtype=np.int64)
        pinv[self.perm] = np.arange(n)
        rows = np.repeat(np.arange(n), np.diff(A.indptr))
        r, c = pinv[rows], pinv[A.indices]
        keep = np.flatnonzero(r <= c)
        order = np.lexsort((r[keep], c[keep]))  # by column, then row
        self.src = keep[order]
        self.Ai = np.ascontiguousarray(r[self.src], dtype=np.int64)
        self.Ap = np.concatenate([[0], np.cumsum(np.bincount(c[self.src], minlength=n))]).astype(np.int64)
        self.parent = np.empty(n, dtype=np.int64)
        lnz = np.empty(n, dtype=np.int64)
        flag = np.empty(n, dtype=np.int64)
        _symbolic(n, self.Ap, self.Ai, self.parent, lnz, flag)
        self.Lp = np.concatenate([[0], np.cumsum(lnz)]).astype(np.int64)
        self.nnz_L = int(self.Lp[-1])

    def matches(self, A) -> bool:
        return (A.shape[0] == self.n and len(A.indices) == len(self.indices)
                and np.array_equal(A.indptr, self.indptr)
                and np.array_equal(A.indices, self.indices))


class LDL:
    """Numeric ``L D L^T`` of ``A`` (CSR, the pattern of ``symbolic``).

    ``n_neg``: the number of non-positive pivots (Sylvester: the negative eigenvalues of
    ``A``, zero pivots aside), or None if a pivot was exactly zero (then ``failed``).

    ``probe=True`` stops at the first negative pivot (``partial``; ``n_neg`` is then 1, a
    lower bound): a positive definite matrix is factorised completely and bit for bit as
    without it, an indefinite one costs only the rows up to its first negative pivot.
    The solvers ask for it where they only need to know whether ``A`` is positive
    definite (measured: 40 % of the factorisations of a W = 32 severing run are
    indefinite).  A partial factor cannot solve; :meth:`negative_direction` still works
    (the direction of that first negative pivot).
    """

    def __init__(self, A, symbolic: Symbolic, probe=False):
        s = self.sym = symbolic
        n = s.n
        Ax = np.ascontiguousarray(A.data[s.src], dtype=float)
        self.Li = np.empty(s.nnz_L, dtype=np.int64)
        self.Lx = np.empty(s.nnz_L)
        self.D = np.empty(n)
        work_i = np.empty((3, n), dtype=np.int64)
        r, k_stop = _numeric(n, s.Ap, s.Ai, Ax, s.Lp, s.parent, self.Li, self.Lx, self.D,
                             np.zeros(n), work_i[0], work_i[1], work_i[2], bool(probe))
        self.failed = r < 0
        self.n_neg = None if self.failed else int(r)
        self.partial = (not self.failed) and k_stop >= 0
        if self.partial:
            self.k_stop = int(k_stop)
            self.D[k_stop + 1:] = np.nan
            self._Lend = s.Lp[:-1] + work_i[2]
        else:
            self.k_stop = -1
            self._Lend = s.Lp[1:]

    def solve(self, b):
        if self.partial:
            raise RuntimeError("a partial (probe) factorisation of an indefinite matrix "
                               "cannot solve")
        b = np.ascontiguousarray(b, dtype=float)
        s = self.sym
        return _solve(s.n, s.Lp, self.Li, self.Lx, self.D, s.perm, b, np.empty(s.n))

    def negative_direction(self):
        """``w`` with ``w^T A w = 1/D_k < 0`` for the most negative pivot ``k`` (as
        :meth:`quasistatic.solvers.precond.Factor.negative_direction`), or None."""
        if self.failed or not self.n_neg:
            return None
        s = self.sym
        k = self.k_stop if self.partial else int(np.argmin(self.D))
        u = _lt_solve_unit(s.n, s.Lp, self._Lend, self.Li, self.Lx, k, np.empty(s.n))
        w = np.empty(s.n)
        w[s.perm] = u / self.D[k]  # u^T B u = D_k, so (u/D_k)^T B (u/D_k) = 1/D_k
        return w
