"""Preconditioners for the reduced Hessian: sparse factorisation, pyamg, Jacobi.

All preconditioners expose ``solve(r) -> z`` (approximately ``A^{-1} r``, SPD) and
``kind``.  :class:`Factor` also reports the inertia of the matrix it factorised, which is
how the solvers test for a minimum and find directions of negative curvature.
"""
from __future__ import annotations

import time
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

_SLU_OPTS = dict(SymmetricMode=True)


class Factor:
    """SuperLU factorisation ``P A P^T = L D L^T`` of a symmetric matrix ``A`` (n x n).

    With ``diag_pivot_thresh=0`` and ``SymmetricMode`` SuperLU pivots on the diagonal, so
    the row and column permutations agree and ``U = D L^T``: the signs of ``diag(U)`` give
    the inertia of ``A`` (Sylvester).  If SuperLU had to pivot off the diagonal the
    inertia is unknown (``n_neg = None``).

    ``order`` is a fill-reducing permutation kept from an earlier factorisation (the
    'symbolic' part that stays valid while the sparsity pattern only shrinks); it saves
    the minimum-degree ordering on every refactorisation.
    """

    kind = "factor"

    def __init__(self, A, order=None):
        A = A.tocsc()
        self.n = A.shape[0]
        if order is None:
            lu = sla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options=_SLU_OPTS)
            # the ordering SuperLU chose: new index k holds old index order[k]
            order = np.argsort(lu.perm_c)
            self.order = order
            self._lu, self._pre = lu, None
        else:
            self.order = order
            Ap = A[order][:, order].tocsc()
            self._lu = sla.splu(Ap, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                options=_SLU_OPTS)
            self._pre = order
        lu = self._lu
        self.symmetric = bool(np.array_equal(lu.perm_r, lu.perm_c))
        self.d = lu.U.diagonal()
        self.n_neg = int(np.sum(self.d <= 0)) if self.symmetric else None
        self.nnz = lu.L.nnz + lu.U.nnz

    @property
    def positive_definite(self) -> bool:
        return self.n_neg == 0 and bool(np.all(np.isfinite(self.d)))

    def solve(self, r):
        if self._pre is None:
            return self._lu.solve(r)
        z = np.empty_like(r)
        z[self._pre] = self._lu.solve(r[self._pre])
        return z

    def negative_direction(self):
        """A vector ``w`` with ``w^T A w = 1/D_kk < 0`` for the most negative pivot.

        With ``B = L U = L D L^T`` (B the permuted A), ``u = U^{-1} e_k`` gives
        ``u^T B u = 1/D_kk``.  ``U^{-1} e_k`` is obtained from the full solve with the
        right-hand side ``Pr^T L e_k`` (so that ``L^{-1} Pr b = e_k``).
        """
        if not self.symmetric or self.n_neg == 0:
            return None
        lu = self._lu
        # pivot index in SuperLU's internal order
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


def build(kind, A, order=None, **kw):
    """Build the preconditioner ``kind`` for the SPD(-shifted) matrix ``A``; return (P, t)."""
    t0 = time.perf_counter()
    if kind == "factor":
        P = Factor(A, order=order)
    elif kind == "amg":
        P = AMG(A, **kw)
    elif kind == "jacobi":
        P = Jacobi(A)
    else:  # pragma: no cover - validated earlier
        raise ValueError(kind)
    return P, time.perf_counter() - t0
