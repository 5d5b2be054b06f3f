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

With :func:`set_threads` ``(2)`` the ordering is re-listed as two subtrees of the
elimination tree and the separator above them (:func:`split_ordering`); the subtrees are
factorised and solved at the same time, the separator block last and densely.  Measured
(docs/performance.md, "Session 17"): 0.67-0.81x the time per factorisation and 0.52-0.89x
per solve at W = 64-128 on an idle machine, but many times slower when the other core is busy (each
hand-over waits for a thread that is not running): for one run at a time only.
"""
from __future__ import annotations

import contextlib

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


def _pjit(f):
    """Compiled with numba's threads: each ``prange(2)`` below runs one subtree per thread
    (numba's own pool, whose hand-over measured 3-4x cheaper than a Python thread's)."""
    if _nb is None:
        return f
    return _nb.njit(cache=True, nogil=True, parallel=True, error_model="numpy")(f)


prange = _nb.prange if _nb is not None else range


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
def _numeric(k0, k1, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, pattern, flag, lnz, stop_neg,
             halt, watch):
    """Numeric LDL^T of the upper CSC (Ap, Ai, Ax), rows ``k0..k1-1`` (all rows: 0, n);
    returns ``(n_neg, k_stop)``: the number of pivots < 0, or -1 at an exact zero (or
    non-finite) pivot, where the factorisation stops; with ``stop_neg`` it also stops at the
    first negative pivot (``k_stop``, else -1).  Rows ``k0..k_stop`` of L and
    ``D[k0:k_stop + 1]`` are then complete, and column j of L holds its first ``lnz[j]``
    entries.  A row range is closed if no row in it reaches a row below ``k0`` along the
    elimination tree: then it is factorised as if it were the whole matrix (a subtree of
    :func:`split_ordering`).  With ``stop_neg`` a negative pivot also sets ``halt[0]``; with
    ``watch`` the factorisation gives up (``k_stop = -2``) once ``halt[0]`` is set (another
    thread's probe found a negative pivot, which decides the result)."""
    n = len(D)
    n_neg = 0
    for k in range(k0, k1):
        if watch and halt[0] != 0:
            return n_neg, -2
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
                halt[0] = 1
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


# --- two subtrees on two threads (split_ordering, set_threads) ---------------------
# With the ordering [subtree A | subtree B | separator S] (a topological order of the
# elimination tree in which no row of A reaches B or the other way), the rows of A and of B
# are factorised independently (``_numeric`` on each row range), then each subtree gives
# the separator rows of its own columns of L and its part of the Schur complement
# (``_schur``), and the small dense separator block is factorised last (``_dense_ldl``).
# The same arithmetic as the up-looking algorithm, grouped by subtree, so the factor is
# that of the serial code up to rounding, and deterministic (no step depends on timing).


@_jit
def _schur(lo, hi, s0, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, pattern, flag, lnz, C):
    """Rows ``s0..n-1`` (the separator) of L in the columns ``lo..hi-1`` of one subtree,
    appended to those columns, and the subtree's part of the separator's Schur complement:
    ``C[k - s0, t - s0] += sum_i L[t, i] D_i L[k, i]`` over its columns i, t <= k (the lower
    triangle, so that row k is written contiguously).  The rows ``lo..hi-1`` must be
    factorised (``_numeric``)."""
    n = len(D)
    for k in range(s0, n):
        ks = k - s0
        top = n
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            if i < lo or i >= hi:
                continue
            y[i] += Ax[p]
            ln = 0
            while i >= lo and i < hi and flag[i] != k:
                pattern[ln] = i
                ln += 1
                flag[i] = k
                i = parent[i]
            while ln > 0:
                top -= 1
                ln -= 1
                pattern[top] = pattern[ln]
        dsum = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            p2 = Lp[i] + lnz[i]
            for p in range(Lp[i], p2):
                r = Li[p]
                if r < hi:
                    y[r] -= Lx[p] * yi
                else:
                    C[ks, r - s0] += Lx[p] * yi
            lki = yi / D[i]
            dsum += lki * yi
            Li[p2] = k
            Lx[p2] = lki
            lnz[i] += 1
        C[ks, ks] += dsum


@_jit
def _dense_ldl(M, LT, Ds, stop_neg):
    """Up-looking LDL^T without pivoting of the dense symmetric ``M`` (m, m; its upper
    triangle is read): ``LT[i, r] = L[r, i]`` (r > i; L unit lower), ``Ds`` (m,).  Returns
    ``(n_neg, k_stop)`` as :func:`_numeric`."""
    m = len(Ds)
    y = np.empty(m)
    n_neg = 0
    for k in range(m):
        for i in range(k):
            y[i] = M[i, k]
        d = M[k, k]
        for i in range(k):
            yi = y[i]
            for r in range(i + 1, k):
                y[r] -= LT[i, r] * yi
            lki = yi / Ds[i]
            d -= lki * yi
            LT[i, k] = lki
        Ds[k] = d
        if d == 0.0 or not np.isfinite(d):
            return -1, k
        if d < 0.0:
            n_neg += 1
            if stop_neg:
                return n_neg, k
    return n_neg, -1


@_jit
def _forward_part(lo, hi, s0, Lp, Li, Lx, D, x, buf):
    """Forward solve and diagonal scaling on the columns ``lo..hi-1`` of one subtree; what
    they subtract from the separator rows goes to ``buf`` (n - s0,), summed later."""
    for j in range(lo, hi):
        xj = x[j]
        for p in range(Lp[j], Lp[j + 1]):
            r = Li[p]
            if r < hi:
                x[r] -= Lx[p] * xj
            else:
                buf[r - s0] += Lx[p] * xj
    for j in range(lo, hi):
        x[j] /= D[j]


@_jit
def _backward_part(lo, hi, Lp, Lend, Li, Lx, x):
    """Backward solve on the columns ``lo..hi-1`` (the separator rows of x final)."""
    for j in range(hi - 1, lo - 1, -1):
        s = x[j]
        for p in range(Lp[j], Lend[j]):
            s -= Lx[p] * x[Li[p]]
        x[j] = s


@_jit
def _dense_solve(LT, Ds, x, unit_k):
    """``x <- (L D L^T)^{-1} x`` for the dense separator factor; with ``unit_k >= 0``
    instead ``x <- L^{-T} e_k`` (k = unit_k), for :meth:`LDL.negative_direction`."""
    m = len(Ds)
    if unit_k >= 0:
        for j in range(m):
            x[j] = 0.0
        x[unit_k] = 1.0
        top = unit_k
    else:
        for j in range(m):
            xj = x[j]
            for r in range(j + 1, m):
                x[r] -= LT[j, r] * xj
        for j in range(m):
            x[j] /= Ds[j]
        top = m
    for j in range(top - 1, -1, -1):
        s = x[j]
        for r in range(j + 1, m):
            s -= LT[j, r] * x[r]
        x[j] = s


@_pjit
def _numeric_split(nA, s0, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, patterns, flag, lnz, C,
                   res, stop_neg):
    """Subtrees A (rows 0..nA-1) and B (nA..s0-1) at the same time, each with its own stack
    (``patterns[t]``) and Schur part (``C[t]``); ``y``, ``flag`` and the counts are indexed
    by row, which the two do not share.  ``res[t] = (n_neg, k_stop)`` of subtree t."""
    halt = np.zeros(1, dtype=np.int64)
    for t in prange(2):
        lo = 0 if t == 0 else nA
        hi = nA if t == 0 else s0
        # only A's probe halts B, never the other way: a negative pivot of A decides the
        # result whatever B has done by then, so the result does not depend on timing
        r, k = _numeric(lo, hi, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, patterns[t], flag,
                        lnz, stop_neg, halt, t == 1)
        if r >= 0 and k == -1 and not (t == 1 and halt[0] != 0):
            _schur(lo, hi, s0, Ap, Ai, Ax, Lp, parent, Li, Lx, D, y, patterns[t], flag, lnz,
                   C[t])
        res[t, 0] = r
        res[t, 1] = k


@_pjit
def _backward_split(nA, s0, Lp, Lend, Li, Lx, x):
    for t in prange(2):
        if t == 0:
            _backward_part(0, nA, Lp, Lend, Li, Lx, x)
        else:
            _backward_part(nA, s0, Lp, Lend, Li, Lx, x)


@_pjit
def _solve_split(nA, s0, Lp, Li, Lx, D, LT, perm, b, out):
    """``out = A^{-1} b`` for the split factor: the subtrees' forward solves at the same
    time, the separator's dense solve, the subtrees' backward solves at the same time."""
    n = len(D)
    x = np.empty(n)
    for j in range(n):
        x[j] = b[perm[j]]
    buf = np.zeros((2, n - s0))
    for t in prange(2):
        if t == 0:
            _forward_part(0, nA, s0, Lp, Li, Lx, D, x, buf[0])
        else:
            _forward_part(nA, s0, s0, Lp, Li, Lx, D, x, buf[1])
    xs = x[s0:] - buf[0] - buf[1]
    _dense_solve(LT, D[s0:], xs, -1)
    x[s0:] = xs
    for t in prange(2):
        if t == 0:
            _backward_part(0, nA, Lp, Lp[1:], Li, Lx, x)
        else:
            _backward_part(nA, s0, Lp, Lp[1:], Li, Lx, x)
    for j in range(n):
        out[perm[j]] = x[j]
    return out


_THREADS = 1


def set_threads(n: int) -> int:
    """Threads for the factorisations and solves of this process: 1 (the default) or 2.

    With 2, a factorisation of n >= :data:`MIN_SPLIT` unknowns is split into two subtrees
    that numba's two threads do at the same time (:func:`split_ordering`), then its small
    dense separator; the results differ from those of one thread by rounding only, and do
    not depend on the threads' timing.  For a single run on an
    otherwise idle machine; a sweep that already runs one process per core gains nothing.
    Returns the previous setting.
    """
    global _THREADS
    if n not in (1, 2):
        raise ValueError(f"threads must be 1 or 2, got threads={n!r}")
    if n == 2 and _nb is not None:
        _nb.set_num_threads(min(2, _nb.config.NUMBA_NUM_THREADS))
    old, _THREADS = _THREADS, int(n)
    return old


def get_threads() -> int:
    """The setting of :func:`set_threads`."""
    return _THREADS


@contextlib.contextmanager
def using_threads(n: int):
    """A context with :func:`set_threads` ``(n)``, the previous setting restored after."""
    old = set_threads(n)
    try:
        yield
    finally:
        set_threads(old)


MIN_SPLIT = 2000
"""Below this many unknowns a factorisation is not split (the threads' hand-over costs more
than half of it)."""


def split_ordering(n, parent, lnz):
    """A two-subtree split of the elimination tree for two threads: ``(order, nA, nB)``.

    ``order`` (n,) re-lists the positions 0..n-1 of the current ordering as [subtree A |
    subtree B | separator S]: S is a chain of the tree from its roots down (at least the
    top separator of a nested dissection), A and B the subtrees hanging off it, packed by
    their work (sum over their columns of count^2 / 2, the multiply-adds of the
    factorisation) into two halves of about equal work.  The chain is extended into the
    heaviest hanging subtree while that lowers the larger half plus the chain's own work,
    the time of the split factorisation on two threads.  Every subtree keeps its relative
    order, so the fill (the pattern of L) is the same.
    """
    work = lnz.astype(float) ** 2 / 2 + lnz
    sub = work.copy()
    children = [[] for _ in range(n)]
    roots = []
    for j in range(n):  # a child precedes its parent
        p = parent[j]
        if p < 0:
            roots.append(j)
        else:
            sub[p] += sub[j]
            children[p].append(j)
    total = float(work.sum())

    def pack(hang):
        bins, members = [0.0, 0.0], ([], [])
        for h in sorted(hang, key=lambda h: -sub[h]):
            b = 0 if bins[0] <= bins[1] else 1
            bins[b] += sub[h]
            members[b].append(h)
        return bins, members

    chain, hang, chain_work = [], list(roots), 0.0
    best = None
    while hang:
        bins, members = pack(hang)
        cost = max(bins) + chain_work
        if best is None or cost < best[0]:
            best = (cost, list(chain), members)
        h = max(hang, key=lambda h: sub[h])
        if sub[h] < 0.02 * total:
            break
        hang.remove(h)
        chain.append(h)
        chain_work += work[h]
        hang.extend(children[h])
    _, chain, members = best
    part = np.full(n, 2, dtype=np.int8)
    for b in (0, 1):
        stack = list(members[b])
        while stack:
            j = stack.pop()
            part[j] = b
            stack.extend(children[j])
    order = np.concatenate([np.flatnonzero(part == 0), np.flatnonzero(part == 1),
                            np.flatnonzero(part == 2)])
    return order, int(np.sum(part == 0)), int(np.sum(part == 1))


class Symbolic:
    """The part of a factorisation that depends only on the sparsity pattern and ordering.

    ``A``: a symmetric CSR matrix (its pattern); ``perm`` (n,): the ordering.  Holds the
    upper-triangular CSC pattern of ``A[perm][:, perm]``, the gather index that fills it from
    ``A.data``, the elimination tree and the column pointers of L.

    ``threads=2`` (and n >= :data:`MIN_SPLIT`): the ordering is re-listed by
    :func:`split_ordering` as two subtrees and a separator (the same fill), which
    :class:`LDL` factorises and solves on two threads; ``split`` is then ``(nA, s0)``, the
    ends of subtree A and of subtree B (the separator is ``s0..n-1``), else None.
    """

    def __init__(self, A, perm, threads=1):
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, got threads={threads!r}")
        n = A.shape[0]
        self.n = n
        self.indptr = A.indptr.copy()
        self.indices = A.indices.copy()
        self.split = None
        self.split_cost = None  # the larger subtree's multiply-adds plus the separator's
        self.threads = threads
        lnz = self._pattern(A, perm)
        order, nA, nB = (split_ordering(n, self.parent, lnz) if threads == 2 and n >= MIN_SPLIT
                         else (None, 0, 0))
        if nA and nB:  # else nothing to share
            nnz_L = self.nnz_L
            self._pattern(A, self.perm[order])
            s0 = nA + nB
            p = self.parent
            # the subtrees must be closed: no row of A reaches B or the other way
            if (self.nnz_L != nnz_L or np.any((p[:nA] >= nA) & (p[:nA] < s0))
                    or np.any((p[nA:s0] >= 0) & (p[nA:s0] < nA))):  # pragma: no cover
                raise RuntimeError("split_ordering did not give two closed subtrees")
            self.split = (nA, s0)
            w = np.diff(self.Lp).astype(float)
            w = w ** 2 / 2 + w  # multiply-adds of each column
            self.split_cost = float(max(w[:nA].sum(), w[nA:s0].sum()) + w[s0:].sum())
            q = np.arange(self.Ap[s0], self.Ap[n])
            q = q[self.Ai[q] >= s0]  # the entries of the separator block A_SS
            col = np.repeat(np.arange(n), np.diff(self.Ap))
            self.sep = (q, self.Ai[q] - s0, col[q] - s0)

    def _pattern(self, A, perm):
        n = self.n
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
        return lnz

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
        y = np.zeros(n)
        if s.split is None:
            r, k_stop = _numeric(0, n, s.Ap, s.Ai, Ax, s.Lp, s.parent, self.Li, self.Lx,
                                 self.D, y, work_i[0], work_i[1], work_i[2], bool(probe),
                                 np.zeros(1, dtype=np.int64), False)
        else:
            r, k_stop = self._numeric_split(Ax, y, work_i, bool(probe))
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

    def _numeric_split(self, Ax, y, work_i, probe):
        s = self.sym
        n, (nA, s0) = s.n, s.split
        m = n - s0
        patterns = np.empty((2, n), dtype=np.int64)
        C = np.zeros((2, m, m))
        res = np.empty((2, 2), dtype=np.int64)
        _numeric_split(nA, s0, s.Ap, s.Ai, Ax, s.Lp, s.parent, self.Li, self.Lx, self.D, y,
                       patterns, work_i[1], work_i[2], C, res, probe)
        (rA, kA), (rB, kB) = res
        if rA < 0:
            return -1, kA
        if kA >= 0:  # A's probe stopped at a negative pivot (B may have been halted)
            return rA, kA
        if rB < 0:
            return -1, kB
        if kB >= 0:
            return rA + rB, kB
        M = -(C[0] + C[1]).T
        q, i, j = s.sep
        M[i, j] += Ax[q]
        self._LT = np.zeros((m, m))
        rS, kS = _dense_ldl(M, self._LT, self.D[s0:], probe)
        if rS < 0:
            return -1, s0 + kS
        return rA + rB + rS, (s0 + kS if kS >= 0 else -1)

    def solve(self, b):
        if self.partial:
            raise RuntimeError("a partial (probe) factorisation of an indefinite matrix "
                               "cannot solve")
        b = np.ascontiguousarray(b, dtype=float)
        s = self.sym
        if s.split is None:
            return _solve(s.n, s.Lp, self.Li, self.Lx, self.D, s.perm, b, np.empty(s.n))
        nA, s0 = s.split
        return _solve_split(nA, s0, s.Lp, self.Li, self.Lx, self.D, self._LT, s.perm, b,
                            np.empty(s.n))

    def negative_direction(self):
        """``w`` with ``w^T A w = 1/D_k < 0`` for the most negative pivot ``k`` (as
        :meth:`quasistatic.solvers.precond.Factor.negative_direction`), or None."""
        if self.failed or not self.n_neg:
            return None
        k = self.k_stop if self.partial else int(np.nanargmin(self.D))
        w = np.empty(self.sym.n)
        w[self.sym.perm] = self.unit_solve(k) / self.D[k]  # u^T B u = D_k
        return w

    def unit_solve(self, k):
        """``u = L^{-T} e_k`` (n,), in the factor's ordering (rows up to ``k`` of L are
        enough, so a partial factor can do it for its ``k_stop``)."""
        s = self.sym
        if s.split is not None and k >= s.split[1]:
            nA, s0 = s.split
            u = np.zeros(s.n)
            us = np.empty(s.n - s0)
            _dense_solve(self._LT, self.D[s0:], us, k - s0)
            u[s0:] = us
            _backward_split(nA, s0, s.Lp, self._Lend, self.Li, self.Lx, u)
            return u
        return _lt_solve_unit(s.n, s.Lp, self._Lend, self.Li, self.Lx, k, np.empty(s.n))
