r"""Observables of a network state: stress tensor, energies, tensions, nonaffinity.

Stress (sign: positive = tensile / positive shear stress for positive gamma)::

    sigma_ab = (1/A) sum_terms sum_v (dH/de_v)_a (e_v)_b

over the bond vectors ``e_v`` of every term (one per spring, two per bending triplet),
``A = Lx*Ly``.  This is ``(1/A) dH/dF_ab`` for an affine deformation ``F`` of the box and the
nodes, so it includes the three-body bending terms exactly, and ``sigma_xy`` equals
``(1/A) dH/dgamma`` along ``x -> x + dgamma*y*ex``; at a force-balanced state it also equals
``(1/A) dH/dgamma`` with the nodes held fixed.  With central forces only it reduces to the
paper's ``1/(2A) sum_ij f_ij,a u_ij,b``.

Nonaffinity (paper eq. for Gamma)::

    Gamma = < |u - u_affine - <u - u_affine>|^2 > / (l0^2 gamma^2)

over nodes that keep a bond, ``u = x - X`` with ``X`` the unsheared reference positions and
``u_affine = gamma*Y*ex``; undefined (NaN) at ``gamma = 0``.  In a general box (deformation
gradient ``F``, :mod:`quasistatic.deformation`) ``u_affine = (F - I) X`` and ``gamma^2`` is
replaced by ``|F - I|^2`` (Frobenius), which is ``gamma^2`` for simple shear.
"""
from __future__ import annotations

import numpy as np

from .energy import EnergyModel


def stress_tensor(model: EnergyModel, x) -> np.ndarray:
    """Full 2x2 stress tensor (units mu/l0 in 2D, i.e. energy per area)."""
    return model.virial(x) / model.box.area


def nonaffinity(x, X, gamma: float, mask=None) -> float:
    """Nonaffinity Gamma of positions ``x`` (N, 2) relative to reference ``X`` (N, 2)."""
    if gamma == 0:
        return float("nan")
    x = np.reshape(x, (-1, 2))
    du = x - X
    du[:, 0] -= gamma * X[:, 1]
    if mask is not None:
        du = du[mask]
    du = du - du.mean(axis=0)
    return float(np.mean(np.einsum("ij,ij->i", du, du)) / gamma**2)


def nonaffinity_F(x, X, F, mask=None) -> float:
    """Nonaffinity of positions ``x`` (N, 2) in a box deformed by ``F`` (2, 2):
    ``<|x - F X - mean|^2> / |F - I|^2`` (NaN when ``F = I``)."""
    F = np.asarray(F, dtype=float)
    n2 = float(np.sum((F - np.eye(2)) ** 2))
    if n2 == 0:
        return float("nan")
    du = np.reshape(x, (-1, 2)) - X @ F.T
    if mask is not None:
        du = du[mask]
    du = du - du.mean(axis=0)
    return float(np.mean(np.einsum("ij,ij->i", du, du)) / n2)


def observables(model: EnergyModel, x, X) -> dict:
    """All scalar observables of a state, as plain floats (JSON/HDF5 friendly).

    Parameters
    ----------
    model : the energy model (its box carries gamma); x : flat (2N,) or (N, 2) positions;
    X : (N, 2) reference positions of the lattice.
    """
    x = np.asarray(x, dtype=float).ravel()
    es, eb = model.energy_parts(x)
    sig = stress_tensor(model, x)
    g = model.gradient(x)
    bnodes = np.unique(model.bonds.ravel())
    n_nodes = len(bnodes)
    total = es + eb
    out = dict(
        gamma=model.gamma,
        sigma_xx=float(sig[0, 0]), sigma_xy=float(sig[0, 1]),
        sigma_yx=float(sig[1, 0]), sigma_yy=float(sig[1, 1]),
        H_stretch=es, H_bend=eb, H_total=total,
        bend_fraction=(eb / total) if total > 0 else float("nan"),
        nonaffinity=(nonaffinity_F(x, X, model.box.F_matrix, model.used)
                     if model.box.general else nonaffinity(x, X, model.gamma, model.used)),
        z=(2.0 * len(model.bonds) / n_nodes) if n_nodes else 0.0,
        n_bonds=int(len(model.bonds)), n_nodes=int(n_nodes),
        fmax=float(np.max(np.abs(g[model.free]))) if model.free.any() else 0.0,
    )
    bad = [k for k, v in out.items() if k not in ("nonaffinity", "bend_fraction")
           and isinstance(v, float) and not np.isfinite(v)]
    if bad:
        raise FloatingPointError(f"non-finite observables {bad}: the positions contain "
                                 f"NaN/inf or two bonded nodes coincide")
    return out
