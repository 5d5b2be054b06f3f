r"""Energy terms, their exact gradients and sparse Hessians.

Every term is a small pure function of *bond vectors* (never of raw positions), so that
periodicity, Lees-Edwards shear, the virial stress and the mixed derivative in gamma all
follow from one rule: a bond vector is ``d = x_j - x_i + h @ n``.

    H_stretch = mu/2 * sum_b (l_b - l0_b)^2 / l0_b
    H_bend    = kappa/2 * sum_t (phi_t - phi0_t)^2 / lbar_t,  lbar_t = (l0_b1 + l0_b2)/2

``phi`` is the signed turning angle ``atan2(e1 x e2, e1 . e2)`` from the first bond vector of
a triplet to the second; a straight fiber has ``phi = 0`` (the paper's theta = pi), a regular
point of ``atan2`` (``arccos`` of a dot product would have an infinite derivative there).

Local derivatives of each term are taken with respect to its bond vectors and mapped to the
nodes by a constant incidence matrix (one place for every term): this is where the Hessian of
the bending term lives (:func:`bend_local`).

Positions are flat arrays of length ``2N`` interleaved ``(x0, y0, x1, y1, ...)``, so the
Hessian has natural 2x2 blocks (BSR).  Energies are in units of ``mu*l0``, forces of ``mu``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import kernels as _kn
from .lattice import Box

# incidence of local bond vectors on local nodes: d = x_j - x_i ; (e1, e2) = (x_j - x_i, x_k - x_j)
_STRETCH_INC = np.array([[-1.0, 1.0]])
_BEND_INC = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0]])


# node-space blocks of the local Hessians, flat, for the numpy path of hessian_into: a bond's
# (4, 4) block [[H, -H], [-H, H]] gathered from H's 4 entries, a triplet's (6, 6) block
# P^T Hb P as one (16, 36) linear map of Hb's 16 entries
_a, _b = np.divmod(np.arange(16), 4)
_IDX_BOND = (_a % 2) * 2 + (_b % 2)
_SIGN_BOND = np.where((_a < 2) == (_b < 2), 1.0, -1.0)
del _a, _b
_P_BEND = np.kron(_BEND_INC, np.eye(2))  # (4, 6)
_Q_BEND = np.einsum("ar,bc->abrc", _P_BEND, _P_BEND).reshape(16, 36)


# ---------------------------------------------------------------------------------------
# pure local terms
# ---------------------------------------------------------------------------------------
def stretch_local(d, l0, mu, *, hessian=True, psd=False):
    """Hookean spring ``mu/2 (l - l0)^2 / l0`` as a function of its bond vector.

    Parameters
    ----------
    d : (M, 2) bond vectors; l0 : (M,) rest lengths; mu : float or (M,)
    psd : drop the (negative) geometric term of compressed bonds, giving a positive
        semi-definite local Hessian (used as preconditioner / fallback step).

    Returns
    -------
    e : (M,) energies; g : (M, 1, 2) dE/dd; H : (M, 2, 2) d2E/dd2 (or None)
    """
    l = np.sqrt(np.einsum("ij,ij->i", d, d))
    k = mu / l0
    ext = l - l0
    e = 0.5 * k * ext * ext
    n = d / l[:, None]
    g = (k * ext)[:, None] * n
    if not hessian:
        return e, g[:, None, :], None
    nn = n[:, :, None] * n[:, None, :]
    geo = 1.0 - l0 / l  # (l - l0)/l: tension over stiffness; negative when compressed
    if psd:
        geo = np.maximum(geo, 0.0)
    eye = np.eye(2)[None]
    H = k[:, None, None] * (nn + geo[:, None, None] * (eye - nn))
    return e, g[:, None, :], H


def _angle_grad(e):
    """Gradient of the polar angle of vectors ``e`` (T, 2): ``(-ey, ex)/|e|^2``."""
    r2 = np.einsum("ij,ij->i", e, e)
    return np.stack([-e[:, 1], e[:, 0]], axis=1) / r2[:, None]


def _angle_hess(e):
    """Hessian of the polar angle of vectors ``e`` (T, 2) -> (T, 2, 2)."""
    ex, ey = e[:, 0], e[:, 1]
    r4 = (ex * ex + ey * ey) ** 2
    a = 2.0 * ex * ey / r4
    b = (ey * ey - ex * ex) / r4
    return np.stack([np.stack([a, b], 1), np.stack([b, -a], 1)], 1)


def turning_angle(e1, e2):
    """Signed turning angle from ``e1`` to ``e2`` (radians in (-pi, pi]), shape (T,)."""
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    dot = np.einsum("ij,ij->i", e1, e2)
    return np.arctan2(cross, dot)


def bend_local(e1, e2, phi0, kb, *, hessian=True, psd=False):
    """Bending ``kb/2 (phi - phi0)^2`` of a triplet as a function of its two bond vectors.

    ``kb = kappa / lbar`` per triplet.  ``phi = arg(e2) - arg(e1)`` so
    ``dphi/de1 = -a(e1)``, ``dphi/de2 = a(e2)`` with ``a(e) = (-ey, ex)/|e|^2``, and
    ``d2phi = blockdiag(-A(e1), A(e2))`` with ``A`` the Hessian of the polar angle.

    ``psd`` keeps only the Gauss-Newton part ``kb J J^T``.

    Returns
    -------
    e : (T,); g : (T, 2, 2) dE/d(e1, e2); H : (T, 4, 4) in the order (e1x, e1y, e2x, e2y)
    """
    dphi = turning_angle(e1, e2) - phi0
    dphi = (dphi + np.pi) % (2.0 * np.pi) - np.pi
    e = 0.5 * kb * dphi * dphi
    J = np.concatenate([-_angle_grad(e1), _angle_grad(e2)], axis=1)  # (T, 4)
    g = (kb * dphi)[:, None] * J
    if not hessian:
        return e, g.reshape(-1, 2, 2), None
    H = kb[:, None, None] * (J[:, :, None] * J[:, None, :])
    if not psd:
        w = (kb * dphi)[:, None, None]
        H[:, 0:2, 0:2] -= w * _angle_hess(e1)
        H[:, 2:4, 2:4] += w * _angle_hess(e2)
    return e, g.reshape(-1, 2, 2), H


# ---------------------------------------------------------------------------------------
# assembly
# ---------------------------------------------------------------------------------------
def _assemble_vector(nodes, inc, g_local, n_dof):
    """Scatter local bond-vector gradients (T, V, 2) onto nodes -> flat (n_dof,)."""
    g_nodes = np.einsum("vn,tva->tna", inc, g_local)  # (T, Nn, 2)
    idx = 2 * nodes[:, :, None] + np.arange(2)[None, None, :]
    return np.bincount(idx.ravel(), weights=g_nodes.ravel(), minlength=n_dof)


def _assemble_coo(nodes, inc, H_local):
    """Map local Hessians (T, 2V, 2V) over bond vectors to node-space COO triplets."""
    T = H_local.shape[0]
    V = inc.shape[0]
    Hl = H_local.reshape(T, V, 2, V, 2)
    Hn = np.einsum("vn,wm,tvawb->tnamb", inc, inc, Hl)  # (T, Nn, 2, Nn, 2)
    Nn = inc.shape[1]
    dof = (2 * nodes[:, :, None] + np.arange(2)[None, None, :])  # (T, Nn, 2)
    rows = np.broadcast_to(dof[:, :, :, None, None], (T, Nn, 2, Nn, 2))
    cols = np.broadcast_to(dof[:, None, None, :, :], (T, Nn, 2, Nn, 2))
    return rows.ravel(), cols.ravel(), Hn.ravel()


@dataclass
class EnergyModel:
    """Stretching + bending energy of one network topology at one box (a *problem*).

    The model is what the solvers see: ``energy``, ``gradient``, ``hessian`` of flat
    positions ``x`` (2N,), plus per-term energies for accurate energy differences.
    It knows nothing of lattices or pruning; it is rebuilt (cheaply) when bonds change.

    Parameters
    ----------
    n_nodes : total number of nodes N (nodes without terms keep their DOFs; see ``free``).
    bonds : (M, 2) int, images : (M, 2) int, l0 : (M,) rest lengths.
    triplets : (T, 3) int nodes (i, j, k); trip_images : (T, 2, 2) int, the image offsets
        of bond i->j and of bond j->k; phi0 : (T,) rest turning angles; lbar : (T,).
    box : Box (carries gamma, or a general deformation gradient F); mu, kappa : stiffnesses.  ``kappa == 0`` keeps no triplets.
    """

    n_nodes: int
    bonds: np.ndarray
    images: np.ndarray
    l0: np.ndarray
    triplets: np.ndarray
    trip_images: np.ndarray
    phi0: np.ndarray
    lbar: np.ndarray
    box: Box
    mu: float = 1.0
    kappa: float = 0.0
    free: np.ndarray = field(init=False)

    def __post_init__(self):
        self.bonds = np.asarray(self.bonds, dtype=np.int64).reshape(-1, 2)
        self.images = np.asarray(self.images, dtype=np.int64).reshape(-1, 2)
        self.l0 = np.asarray(self.l0, dtype=float)
        if self.kappa == 0.0:
            # no bending scene: assemble nothing for it
            self.triplets = np.zeros((0, 3), dtype=np.int64)
            self.trip_images = np.zeros((0, 2, 2), dtype=np.int64)
            self.phi0 = np.zeros(0)
            self.lbar = np.zeros(0)
        self.triplets = np.asarray(self.triplets, dtype=np.int64).reshape(-1, 3)
        self.trip_images = np.asarray(self.trip_images, dtype=np.int64).reshape(-1, 2, 2)
        self.kb = self.kappa / np.asarray(self.lbar, dtype=float)
        used = np.zeros(self.n_nodes, dtype=bool)
        used[self.bonds.ravel()] = True
        used[self.triplets.ravel()] = True
        #: nodes that carry at least one term; the others are frozen by the solvers
        self.used = used
        self.free = np.repeat(used, 2)
        self._set_shifts()
        #: spring constants mu/l0 (M,), contiguous for the compiled kernels
        self.k = np.ascontiguousarray(np.broadcast_to(self.mu / self.l0, self.l0.shape),
                                      dtype=float)
        self.kb = np.ascontiguousarray(self.kb, dtype=float)
        self.phi0 = np.ascontiguousarray(self.phi0, dtype=float)
        #: the compiled kernels are used when numba is installed (``fast=False``: numpy)
        self.fast = _kn.AVAILABLE

    # -- geometry -------------------------------------------------------------------
    def _set_shifts(self):
        self.shift = np.ascontiguousarray(self.box.shifts(self.images), dtype=float)
        self.trip_shift = np.ascontiguousarray(
            self.box.shifts(self.trip_images.reshape(-1, 2)).reshape(-1, 2, 2), dtype=float)
        Ly = self.box.Ly
        # d(shift)/d(gamma) = (ny*Ly, 0)
        self.dshift = np.stack([self.images[:, 1] * Ly, np.zeros(len(self.images))], 1)
        ti = self.trip_images.reshape(-1, 2)
        self.trip_dshift = np.stack([ti[:, 1] * Ly, np.zeros(len(ti))], 1).reshape(-1, 2, 2)

    def with_box(self, box: Box) -> "EnergyModel":
        """The same topology in another box (e.g. another gamma)."""
        return EnergyModel(self.n_nodes, self.bonds, self.images, self.l0, self.triplets,
                           self.trip_images, self.phi0, self.lbar, box, self.mu, self.kappa)

    @property
    def n_dof(self) -> int:
        return 2 * self.n_nodes

    @property
    def gamma(self) -> float:
        return self.box.gamma

    def bond_vectors(self, x):
        """Bond vectors (M, 2) of flat or (N, 2) positions."""
        p = np.reshape(x, (-1, 2))
        return p[self.bonds[:, 1]] - p[self.bonds[:, 0]] + self.shift

    def triplet_vectors(self, x):
        """The two bond vectors (T, 2) each of every triplet."""
        p = np.reshape(x, (-1, 2))
        t = self.triplets
        e1 = p[t[:, 1]] - p[t[:, 0]] + self.trip_shift[:, 0]
        e2 = p[t[:, 2]] - p[t[:, 1]] + self.trip_shift[:, 1]
        return e1, e2

    def _terms(self, x, hessian, psd=False):
        d = self.bond_vectors(x)
        s = stretch_local(d, self.l0, self.mu, hessian=hessian, psd=psd)
        if len(self.triplets):
            e1, e2 = self.triplet_vectors(x)
            b = bend_local(e1, e2, self.phi0, self.kb, hessian=hessian, psd=psd)
            vec = np.stack([e1, e2], axis=1)
        else:
            b, vec = None, None
        return d, s, vec, b

    # -- energies -------------------------------------------------------------------
    def _pos(self, x):
        return np.ascontiguousarray(np.reshape(x, (-1, 2)), dtype=float)

    def energy_terms(self, x):
        """Per-bond stretching energies (M,) and per-triplet bending energies (T,)."""
        if self.fast:
            p = self._pos(x)
            es = _kn.stretch_energies(p, self.bonds, self.shift, self.l0, self.k,
                                      np.empty(len(self.bonds)))
            eb = _kn.bend_energies(p, self.triplets, self.trip_shift, self.phi0, self.kb,
                                   np.empty(len(self.triplets)))
            return es, eb
        _, s, _, b = self._terms(x, hessian=False)
        return s[0], (b[0] if b is not None else np.zeros(0))

    def energy_parts(self, x):
        """``(H_stretch, H_bend)``."""
        es, eb = self.energy_terms(x)
        return float(es.sum()), float(eb.sum())

    def energy(self, x) -> float:
        es, eb = self.energy_parts(x)
        return es + eb

    def energy_change(self, x_new, x_old) -> float:
        """``H(x_new) - H(x_old)`` summed term by term, keeping digits near a minimum."""
        es1, eb1 = self.energy_terms(x_new)
        es0, eb0 = self.energy_terms(x_old)
        return float(np.sum(es1 - es0) + np.sum(eb1 - eb0))

    # -- derivatives ----------------------------------------------------------------
    def gradient(self, x) -> np.ndarray:
        """dH/dx, flat (2N,) (the negative of the force)."""
        if self.fast:
            return self.energy_gradient(x)[1]
        _, s, _, b = self._terms(x, hessian=False)
        g = _assemble_vector(self.bonds, _STRETCH_INC, s[1], self.n_dof)
        if b is not None:
            g += _assemble_vector(self.triplets, _BEND_INC, b[1], self.n_dof)
        return g

    def energy_gradient(self, x):
        """``(H, dH/dx)`` from one evaluation of the terms."""
        if self.fast:
            return self.energy_gradient_into(x, np.empty(self.n_dof))
        _, s, _, b = self._terms(x, hessian=False)
        g = _assemble_vector(self.bonds, _STRETCH_INC, s[1], self.n_dof)
        e = float(s[0].sum())
        if b is not None:
            g += _assemble_vector(self.triplets, _BEND_INC, b[1], self.n_dof)
            e += float(b[0].sum())
        return e, g

    def energy_gradient_into(self, x, out):
        """``(H, out)`` with ``out`` (2N,) overwritten by dH/dx (no allocation; compiled)."""
        if not self.fast:  # numpy path (no numba, or the reference on purpose)
            e, g = self.energy_gradient(x)
            out[:] = g
            return e, out
        p = self._pos(x)
        out[:] = 0.0
        e = _kn.stretch_energy_grad(p, self.bonds, self.shift, self.l0, self.k, out)
        if len(self.triplets):
            e += _kn.bend_energy_grad(p, self.triplets, self.trip_shift, self.phi0, self.kb, out)
        return float(e), out

    # -- the problem interface of the solvers: terms, their DOFs, Hessian values -------
    def term_dofs(self):
        """DOF indices of every term, per family: ``((M, 4) bonds, (T, 6) triplets)``,
        in the local order of :meth:`hessian_into` (interleaved x, y per node)."""
        def dofs(nodes):
            return (2 * nodes[:, :, None] + np.arange(2)).reshape(len(nodes), 2 * nodes.shape[1])
        return dofs(self.bonds), dofs(self.triplets)

    def term_keys(self):
        """An int64 key per term (nodes and image offsets), per family, so that a solver
        can find the terms of a later topology (bonds cut) in its old sparsity pattern;
        ``None`` when the indices are too large to encode."""
        N = self.n_nodes
        img, timg = self.images, self.trip_images.reshape(-1, 4)
        if (img.size and np.abs(img).max() > 2) or (timg.size and np.abs(timg).max() > 2):
            return None
        if N ** 3 * 625 >= 2 ** 62:
            return None
        b, t = self.bonds, self.triplets
        bk = (b[:, 0] * N + b[:, 1]) * 25 + (img[:, 0] + 2) * 5 + (img[:, 1] + 2)
        tc = (((timg[:, 0] + 2) * 5 + timg[:, 1] + 2) * 5 + timg[:, 2] + 2) * 5 + timg[:, 3] + 2
        tk = ((t[:, 0] * N + t[:, 1]) * N + t[:, 2]) * 625 + tc
        return bk, tk

    def hessian_into(self, x, data, slots, psd=False):
        """Add the local node-space Hessians of all terms to ``data`` at ``slots``.

        ``slots`` = ``(slots_bonds (M, 16), slots_triplets (T, 36))`` int64, row-major local
        entries in the order of :meth:`term_dofs` (< 0: not stored).  ``psd`` drops the
        negative geometric term of compressed bonds and the second-order bending term.
        """
        sb, st = slots
        if self.fast:
            p = self._pos(x)
            _kn.stretch_hessian_into(p, self.bonds, self.shift, self.l0, self.k, psd, sb, data)
            if len(self.triplets):
                _kn.bend_hessian_into(p, self.triplets, self.trip_shift, self.phi0, self.kb,
                                      psd, st, data)
            return data
        Hs = stretch_local(self.bond_vectors(x), self.l0, self.mu, hessian=True, psd=psd)[2]
        vb = (Hs.reshape(-1, 4)[:, _IDX_BOND] * _SIGN_BOND).ravel()
        fb = sb.ravel()
        keep = fb >= 0
        data += np.bincount(fb[keep], weights=vb[keep], minlength=len(data))
        if len(self.triplets):
            e1, e2 = self.triplet_vectors(x)
            Hb = bend_local(e1, e2, self.phi0, self.kb, hessian=True, psd=psd)[2]
            vt = (Hb.reshape(-1, 16) @ _Q_BEND).ravel()
            ft = st.ravel()
            keep = ft >= 0
            data += np.bincount(ft[keep], weights=vt[keep], minlength=len(data))
        return data

    def residuals(self, x):
        """Least-squares residuals, ``H = sum r^2 / 2``: ``sqrt(mu/l0) (l - l0)`` per bond
        then ``sqrt(kb) (phi - phi0)`` per triplet, flat (M + T,)."""
        M = len(self.bonds)
        out = np.empty(M + len(self.triplets))
        if self.fast:
            p = self._pos(x)
            _kn.stretch_residuals(p, self.bonds, self.shift, self.l0, self.k, out[:M])
            _kn.bend_residuals(p, self.triplets, self.trip_shift, self.phi0, self.kb, out[M:])
            return out
        d = self.bond_vectors(x)
        out[:M] = np.sqrt(self.k) * (np.sqrt(np.einsum("ij,ij->i", d, d)) - self.l0)
        if len(self.triplets):
            e1, e2 = self.triplet_vectors(x)
            dphi = turning_angle(e1, e2) - self.phi0
            out[M:] = np.sqrt(self.kb) * ((dphi + np.pi) % (2.0 * np.pi) - np.pi)
        return out

    def residual_jtw(self, x, w):
        """``J^T w`` (2N,) for weights ``w`` (M + T,) on :meth:`residuals`: the gradient
        of ``sum_i w_i r_i(x)``."""
        M = len(self.bonds)
        out = np.zeros(self.n_dof)
        if self.fast:
            p = self._pos(x)
            _kn.stretch_residual_jtw(p, self.bonds, self.shift, self.k,
                                     np.ascontiguousarray(w[:M]), out)
            _kn.bend_residual_jtw(p, self.triplets, self.trip_shift, self.kb,
                                  np.ascontiguousarray(w[M:]), out)
            return out
        d = self.bond_vectors(x)
        l = np.sqrt(np.einsum("ij,ij->i", d, d))
        gb = (w[:M] * np.sqrt(self.k) / l)[:, None] * d
        out += _assemble_vector(self.bonds, _STRETCH_INC, gb[:, None, :], self.n_dof)
        if len(self.triplets):
            e1, e2 = self.triplet_vectors(x)
            J = np.concatenate([-_angle_grad(e1), _angle_grad(e2)], axis=1)
            gt = ((w[M:] * np.sqrt(self.kb))[:, None] * J).reshape(-1, 2, 2)
            out += _assemble_vector(self.triplets, _BEND_INC, gt, self.n_dof)
        return out

    def hessian(self, x, psd=False, pad_frozen=True) -> sp.csr_matrix:
        """Exact sparse Hessian d2H/dx2 (2N, 2N) as CSR.

        ``psd=True`` drops the negative geometric term of compressed bonds and the
        second-order bending term: a positive semi-definite approximation.
        ``pad_frozen`` puts 1 on the diagonal of DOFs that carry no term, so the matrix is
        regular there and keeps its size when bonds are removed.
        """
        _, s, _, b = self._terms(x, hessian=True, psd=psd)
        r, c, v = _assemble_coo(self.bonds, _STRETCH_INC, s[2])
        parts_r, parts_c, parts_v = [r], [c], [v]
        if b is not None:
            r, c, v = _assemble_coo(self.triplets, _BEND_INC, b[2])
            parts_r.append(r), parts_c.append(c), parts_v.append(v)
        if pad_frozen:
            idx = np.flatnonzero(~self.free)
            parts_r.append(idx), parts_c.append(idx), parts_v.append(np.ones(len(idx)))
        n = self.n_dof
        H = sp.coo_matrix((np.concatenate(parts_v),
                           (np.concatenate(parts_r), np.concatenate(parts_c))),
                          shape=(n, n)).tocsr()
        return H

    def mixed_gradient_gamma(self, x) -> np.ndarray:
        """d(dH/dx)/d(gamma) at fixed x, flat (2N,): minus the affine force per unit strain."""
        _, s, vec, b = self._terms(x, hessian=True)
        hs = np.einsum("mab,mb->ma", s[2], self.dshift)[:, None, :]
        g = _assemble_vector(self.bonds, _STRETCH_INC, hs, self.n_dof)
        if b is not None:
            ds = self.trip_dshift.reshape(-1, 4)
            hb = np.einsum("tab,tb->ta", b[2], ds).reshape(-1, 2, 2)
            g += _assemble_vector(self.triplets, _BEND_INC, hb, self.n_dof)
        return g

    def dH_dgamma(self, x) -> float:
        """dH/d(gamma) at fixed node positions x (only the image shifts move)."""
        _, s, vec, b = self._terms(x, hessian=False)
        val = np.einsum("mva,ma->", s[1], self.dshift)
        if b is not None:
            val += np.einsum("tva,tva->", b[1], self.trip_dshift)
        return float(val)

    def d2H_dgamma2(self, x) -> float:
        """d2H/d(gamma)2 at fixed node positions x."""
        _, s, vec, b = self._terms(x, hessian=True)
        val = np.einsum("ma,mab,mb->", self.dshift, s[2], self.dshift)
        if b is not None:
            ds = self.trip_dshift.reshape(-1, 4)
            val += np.einsum("ta,tab,tb->", ds, b[2], ds)
        return float(val)

    # -- derivatives with respect to the deformation gradient F of the box --------------
    # shift = F @ h0 @ n, so d(shift)/dF_ab = e_a (h0 @ n)_b, whatever F is; the components
    # are flattened row major, k = 2a + b: (xx, xy, yx, yy) (lattice.F_COMPONENTS).  The xy
    # component is the gamma derivative above (same dshift), computed by other sums.
    def _ref_shifts(self):
        s0 = self.box.ref_shifts(self.images)
        t0 = self.box.ref_shifts(self.trip_images.reshape(-1, 2)).reshape(-1, 2, 2)
        return s0, t0

    def dshift_F(self):
        """``d(shift)/dF_k`` for the four components: bonds (4, M, 2), triplets (4, T, 2, 2)."""
        s0, t0 = self._ref_shifts()
        ds = np.zeros((4,) + s0.shape)
        dt = np.zeros((4,) + t0.shape)
        for a in range(2):
            for b in range(2):
                ds[2 * a + b][:, a] = s0[:, b]
                dt[2 * a + b][..., a] = t0[..., b]
        return ds, dt

    def dH_dF(self, x) -> np.ndarray:
        """dH/dF at fixed node positions x, shape (2, 2) (units mu*l0): the first
        Piola-Kirchhoff stress times the reference area; at a force-balanced state it is
        also the derivative along the relaxed path."""
        _, s, _, b = self._terms(x, hessian=False)
        s0, t0 = self._ref_shifts()
        P = np.einsum("ma,mb->ab", s[1][:, 0, :], s0)
        if b is not None:
            P += np.einsum("tva,tvb->ab", b[1], t0)
        return P

    def d2H_dF2(self, x) -> np.ndarray:
        """d2H/dF_k dF_l at fixed node positions x, shape (4, 4), k = 2a + b row major."""
        _, s, _, b = self._terms(x, hessian=True)
        s0, t0 = self._ref_shifts()
        C = np.einsum("mac,mb,md->abcd", s[2], s0, s0)
        if b is not None:
            Hb = b[2].reshape(-1, 2, 2, 2, 2)  # (t, v, a, w, c): bond vector v, component a
            C += np.einsum("tvawc,tvb,twd->abcd", Hb, t0, t0)
        return C.reshape(4, 4)

    def mixed_gradient_F(self, x) -> np.ndarray:
        """d(dH/dx)/dF_k at fixed x, shape (4, 2N): minus the affine force per unit of each
        component of F."""
        _, s, _, b = self._terms(x, hessian=True)
        ds, dt = self.dshift_F()
        out = np.empty((4, self.n_dof))
        for k in range(4):
            hs = np.einsum("mab,mb->ma", s[2], ds[k])[:, None, :]
            out[k] = _assemble_vector(self.bonds, _STRETCH_INC, hs, self.n_dof)
            if b is not None:
                hb = np.einsum("tab,tb->ta", b[2], dt[k].reshape(-1, 4)).reshape(-1, 2, 2)
                out[k] += _assemble_vector(self.triplets, _BEND_INC, hb, self.n_dof)
        return out

    # -- virial -----------------------------------------------------------------------
    def virial(self, x) -> np.ndarray:
        """``sum_terms sum_v (dH/de_v) (x) e_v``, shape (2, 2); the stress times the area."""
        d, s, vec, b = self._terms(x, hessian=False)
        W = np.einsum("ma,mb->ab", s[1][:, 0, :], d)
        if b is not None:
            W += np.einsum("tva,tvb->ab", b[1], vec)
        return W

    def tensions(self, x) -> np.ndarray:
        """Bond tensions ``tau = mu (l - l0)/l0`` (M,), positive when stretched."""
        d = self.bond_vectors(x)
        l = np.sqrt(np.einsum("ij,ij->i", d, d))
        return self.mu * (l - self.l0) / self.l0
