"""Fast assembly of the Hessian restricted to a fixed set of reduced DOFs.

The solvers work on the *reduced* system: the free DOFs minus the two DOFs of one pinned
node (pinning one node removes the two exact translation zero modes of the periodic box
without a projection).  :class:`HessianAssembler` builds the CSR sparsity pattern of that
reduced matrix once, with a precomputed scatter slot for every local Hessian entry, so that
each later assembly is one pass of the problem's own kernel into the CSR data (about 4x
faster than a COO -> CSR conversion per call).  The pattern is kept across problems whose
terms are a subset of the old ones (a bond cut): entries of removed terms stay as explicit
zeros, which keeps the factorisation ordering valid.

The solver knows no physics: the fast path needs only the problem interface

* ``term_dofs()``: per family of terms, a (T_k, n_k) array of the DOFs each term touches;
* ``term_keys()``: per family, an int64 key per term (or None), to find the terms of a later
  problem in this pattern;
* ``hessian_into(x, data, slots, psd)``: add each term's local (n_k, n_k) Hessian, row major,
  to ``data`` at ``slots`` (T_k, n_k^2) (entries < 0 not stored).

Any other problem falls back to slicing ``model.hessian(x, psd, pad_frozen=True)``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

_FAST_ATTRS = ("term_dofs", "term_keys", "hessian_into")


def supports_fast(model) -> bool:
    return all(hasattr(model, a) for a in _FAST_ATTRS)


def _lookup(keys, order, query):
    """Positions of ``query`` in the unsorted ``keys`` (``order`` = argsort), or None if one
    is missing."""
    if len(query) == 0:
        return np.zeros(0, dtype=np.int64)
    if len(keys) == 0:
        return None
    pos = np.minimum(np.searchsorted(keys, query, sorter=order), len(keys) - 1)
    idx = order[pos]
    return idx if np.array_equal(keys[idx], query) else None


class HessianAssembler:
    """Assemble the reduced Hessian ``H[dofs][:, dofs]`` (CSR, n x n) of one model.

    Parameters
    ----------
    model : the problem; dofs : (n,) sorted int, reduced DOFs (global indices)
    prev : a previous assembler on the same ``dofs`` whose pattern is reused when it
        contains every entry of ``model`` (bond cuts only remove entries).

    DOFs in ``dofs`` that carry no term (nodes pruned since the pattern was made) get a
    unit diagonal, like ``pad_frozen`` in ``EnergyModel.hessian``.
    """

    def __init__(self, model, dofs, prev: "HessianAssembler | None" = None):
        self.dofs = np.asarray(dofs, dtype=np.int64)
        n = len(self.dofs)
        self.n = n
        self.fast = supports_fast(model)
        red = -np.ones(model.n_dof, dtype=np.int64)
        red[self.dofs] = np.arange(n)
        self.red = red
        free = np.asarray(model.free, bool)
        self.pad = (~free[self.dofs]).astype(float)  # unit diagonal where no term acts
        self.reused = False
        if not self.fast:
            return
        keys = model.term_keys()
        fam_dofs = model.term_dofs()
        if (prev is not None and prev.fast and prev.n == n and keys is not None
                and prev.tkeys is not None and len(prev.tkeys) == len(keys)
                and np.array_equal(prev.dofs, self.dofs)):
            found = [_lookup(pk, po, k) for pk, po, k in zip(prev.tkeys, prev.torder, keys)]
            if all(f is not None for f in found):
                # every term was in the previous pattern (a bond cut only removes terms):
                # take its scatter slots, no search over the matrix entries
                self.keys, self.indptr, self.indices = prev.keys, prev.indptr, prev.indices
                self.diag_slot = prev.diag_slot
                self._set_terms([ps[f] for ps, f in zip(prev.slots, found)], keys)
                self.reused = True
                return
        flat, shapes = [], []
        for d in fam_dofs:
            rd = red[d]  # (T, v) reduced indices, -1 where removed
            v = rd.shape[1]
            r, c = np.repeat(rd, v, axis=1), np.tile(rd, (1, v))  # (T, v*v) row major
            flat.append(np.where((r >= 0) & (c >= 0), r * n + c, -1).ravel())
            shapes.append((rd.shape[0], v * v))
        allk = np.concatenate(flat) if flat else np.zeros(0, np.int64)
        kept = allk >= 0
        diag = np.arange(n, dtype=np.int64) * (n + 1)
        uniq, inv = np.unique(np.concatenate([allk[kept], diag]), return_inverse=True)
        self.keys = uniq
        slot = -np.ones(len(allk), dtype=np.int64)
        slot[kept] = inv[: int(kept.sum())]
        self.diag_slot = inv[int(kept.sum()):]
        rows = uniq // n
        self.indices = (uniq % n).astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))]).astype(np.int32)
        slots, o = [], 0
        for shp in shapes:
            slots.append(slot[o:o + shp[0] * shp[1]].reshape(shp))
            o += shp[0] * shp[1]
        self._set_terms(slots, keys)

    def _set_terms(self, slots, keys):
        """Per-family scatter slots ((T_k, n_k^2); -1 where an entry touches a removed DOF)
        and the sorted keys used to find them again."""
        self.slots = tuple(np.ascontiguousarray(s, dtype=np.int64) for s in slots)
        self.tkeys = keys
        if keys is not None:
            self.torder = [np.argsort(k) for k in keys]

    @property
    def nnz(self):
        return len(self.keys) if self.fast else None

    def __call__(self, model, x, psd=False, shift=0.0) -> sp.csr_matrix:
        """Reduced Hessian (exact, or its PSD part) plus ``shift`` on the diagonal."""
        if not self.fast:
            H = model.hessian(x, psd=psd, pad_frozen=True).tocsr()
            H = H[self.dofs][:, self.dofs]
            if shift:
                H = H + shift * sp.eye(self.n, format="csr")
            return H.tocsr()
        data = np.zeros(len(self.keys))
        model.hessian_into(x, data, self.slots, psd=psd)
        data[self.diag_slot] += self.pad + shift
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def inf_norm(A) -> float:
    """max_i sum_j |A_ij| (an upper bound of |lambda| for symmetric A)."""
    A = A.tocsr()
    if A.nnz == 0:
        return 0.0
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    return float(np.bincount(rows, weights=np.abs(A.data), minlength=A.shape[0]).max())


def add_diag(A, shift):
    """``A + shift*I`` keeping every stored entry, explicit zeros included.

    A sparse ``A + shift*eye`` drops explicit zeros; at a symmetric state (the affine start,
    straight fibers) many Hessian entries are exactly zero, and an ordering computed on
    that thinner pattern fills in four times more once the entries become non-zero.
    """
    B = A.tocsr(copy=True)
    B.setdiag(B.diagonal() + shift)
    return B
