"""A diluted fiber network on the triangular lattice: which bonds exist, and where nodes are.

Construction (:func:`make_network`):

1. cut one random bond on every fiber (no straight system-spanning fiber survives);
2. remove random bonds in a random order and stop at the first removal that brings the
   connectivity to or below the target ``z``; where that connectivity is counted is the
   **z-counting convention** (``z_convention``, see :data:`Z_CONVENTIONS`):

   * ``"pruned"`` (the default): over the network after pruning (:mod:`quasistatic.pruning`:
     dangling ends, unstrainable and freely hinged clusters), i.e. the network that is
     simulated.  The target is met by the simulated network itself.
   * ``"diluted"`` (the literature's, Shivers et al. PRL 122, 188003 (2019) and the same
     group's methods; see docs/theory.md): over the diluted network *before* anything is
     pruned (fiber cuts and random removals only); the network is pruned afterwards, so
     the simulated network has a higher connectivity than the nominal ``z`` (about +0.1
     at z = 3.3).

   Either way the network that comes out is pruned, and ``net.info`` records the
   convention, the nominal target, the diluted count and the simulated (pruned) count.

Connectivity ``z = 2 * (active bonds) / (nodes with at least one active bond)``.
Bending triplets are the consecutive bond pairs of a fiber whose two bonds both exist.
Everything is seeded with one ``numpy.random.Generator``: same seed, same network.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .energy import EnergyModel
from .lattice import Box, Lattice, affine_map, check_deformation, check_width, triangular_lattice
from .pruning import PruneReport, prune


def connectivity(bonds: np.ndarray, active: np.ndarray) -> float:
    """``z = 2 * n_bonds / n_nodes`` over nodes that keep at least one bond (0 if empty)."""
    b = bonds[active]
    if len(b) == 0:
        return 0.0
    return 2.0 * len(b) / np.count_nonzero(np.bincount(b.ravel()))


#: the z-counting conventions of :func:`make_network` (see the module docstring)
Z_CONVENTIONS = ("pruned", "diluted")

_UNSET = object()

#: largest lattice width accepted: N = W^2 nodes, and W = 256 already needs about 1 GB
W_MAX = 2048
#: largest |gamma| accepted: positions reach ~gamma*W, and float64 must still resolve ftol
GAMMA_MAX = 100.0
SEED_MAX = 2**63 - 1  # seeds are stored as int64 HDF5 attributes


def check_real(name: str, v) -> float:
    """``v`` as a float if it is a real number (not bool, not str); TypeError naming it."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(v).__name__} {v!r}")
    return float(v)


def check_seed(seed) -> None:
    """An integer seed must lie in [0, 2**63 - 1]; None or a numpy seed object pass."""
    if isinstance(seed, (bool, float, str, np.floating)):
        raise TypeError(f"seed must be an integer in [0, {SEED_MAX}], got "
                        f"{type(seed).__name__} {seed!r}")
    if isinstance(seed, (int, np.integer)) and not 0 <= int(seed) <= SEED_MAX:
        raise ValueError(f"seed must be an integer in [0, {SEED_MAX}], got seed={int(seed)}")


def check_params(*, W=None, z=None, mu=None, kappa=None, gamma=None, z_convention=_UNSET):
    """Validate physical parameters before any work; raise ValueError naming the parameter
    (TypeError when it is not a number at all)."""
    if z_convention is not _UNSET and not (isinstance(z_convention, str)
                                           and z_convention in Z_CONVENTIONS):
        raise ValueError(f"z_convention must be one of {', '.join(Z_CONVENTIONS)}, "
                         f"got z_convention={z_convention!r}")
    if W is not None:
        if isinstance(W, (int, np.integer)) and not isinstance(W, bool) and int(W) > W_MAX:
            raise ValueError(f"W must be an even integer in [4, {W_MAX}], got W={int(W)}")
        check_width(W)
    if z is not None:
        z = check_real("z", z)
        if not np.isfinite(z) or not (0.0 < z <= 6.0):
            raise ValueError(f"z must lie in (0, 6], got z={z}")
    if mu is not None:
        mu = check_real("mu", mu)
        if not np.isfinite(mu) or mu <= 0:
            raise ValueError(f"mu must be a finite number > 0, got mu={mu}")
    if kappa is not None:
        kappa = check_real("kappa", kappa)
        if not np.isfinite(kappa) or kappa < 0:
            raise ValueError(f"kappa must be a finite number >= 0, got kappa={kappa}")
    if gamma is not None:
        gamma = check_real("gamma", gamma)
        if not np.isfinite(gamma) or abs(gamma) > GAMMA_MAX:
            raise ValueError(f"gamma must be a finite number in [-{GAMMA_MAX:g}, "
                             f"{GAMMA_MAX:g}], got gamma={gamma}")


@dataclass
class Network:
    """Topology (active bonds) and state (positions) of one network.

    Attributes
    ----------
    lattice : Lattice
    active : (M,) bool, bonds that exist
    gamma : applied simple shear; mu, kappa : stretching and bending stiffness
    x : (N, 2) current node positions (unwrapped; the affine state is ``Box.affine(X)``)
    F : None (the simple-shear box of ``gamma``, as always) or a (2, 2) deformation gradient
        of the box (:class:`~quasistatic.lattice.Box`); with ``F``, ``gamma`` is ``F[0, 1]``
    """

    lattice: Lattice
    active: np.ndarray
    gamma: float = 0.0
    mu: float = 1.0
    kappa: float = 0.0
    x: np.ndarray = field(default=None)
    info: dict = field(default_factory=dict)
    F: np.ndarray | None = None

    def __post_init__(self):
        if self.F is not None:
            self.F = check_deformation(self.F).copy()
            self.gamma = float(self.F[0, 1])
        check_params(mu=self.mu, kappa=self.kappa, gamma=self.gamma)
        self.active = np.asarray(self.active, dtype=bool)
        if self.x is None:
            self.x = self.box.affine(self.lattice.X)

    def __repr__(self) -> str:
        # the arrays (positions, masks) are what a print should not show
        return (f"Network(W={self.lattice.W}, z={self.z:.4f}, n_bonds={self.n_bonds}, "
                f"n_nodes={self.n_nodes}, gamma={self.gamma:g}, kappa={self.kappa:g}, "
                f"mu={self.mu:g})")

    # -- derived ------------------------------------------------------------------------
    @property
    def box(self) -> Box:
        return self.lattice.box(self.gamma, self.F)

    @property
    def F_matrix(self) -> np.ndarray:
        """The current deformation gradient (2, 2) (``[[1, gamma], [0, 1]]`` for shear)."""
        return self.box.F_matrix

    @property
    def bonds(self) -> np.ndarray:
        return self.lattice.bonds

    @property
    def n_bonds(self) -> int:
        return int(self.active.sum())

    @property
    def node_mask(self) -> np.ndarray:
        m = np.zeros(self.lattice.n_nodes, dtype=bool)
        m[self.lattice.bonds[self.active].ravel()] = True
        return m

    @property
    def n_nodes(self) -> int:
        return int(self.node_mask.sum())

    @property
    def z(self) -> float:
        return connectivity(self.lattice.bonds, self.active)

    def triplet_mask(self) -> np.ndarray:
        """(M,) mask over the lattice triplets ``(b, next_bond[b])`` whose two bonds exist."""
        return self.active & self.active[self.lattice.next_bond]

    def trip_bonds(self):
        """Bond pairs (T, 2) of the lattice triplets, or None when kappa = 0."""
        if self.kappa == 0:
            return None
        return self.lattice.triplets()[0]

    def model(self, gamma: float | None = None) -> EnergyModel:
        """The energy model of the current topology (at ``gamma``, default the network's)."""
        lat = self.lattice
        box = self.box if gamma is None else self.box.with_gamma(gamma)
        act = np.flatnonzero(self.active)
        l0 = np.ones(lat.n_bonds)  # every lattice bond has rest length l0 = 1
        if self.kappa > 0:
            pairs, nodes = lat.triplets()
            t = np.flatnonzero(self.triplet_mask())
            pairs, nodes = pairs[t], nodes[t]
            timg = np.stack([lat.images[pairs[:, 0]], lat.images[pairs[:, 1]]], axis=1)
            lbar = 0.5 * (l0[pairs[:, 0]] + l0[pairs[:, 1]])
            phi0 = np.zeros(len(t))  # fibers are straight at rest
        else:
            nodes = np.zeros((0, 3), int)
            timg = np.zeros((0, 2, 2), int)
            lbar = phi0 = np.zeros(0)
        return EnergyModel(lat.n_nodes, lat.bonds[act], lat.images[act], l0[act], nodes,
                           timg, phi0, lbar, box, self.mu, self.kappa)

    def copy(self) -> "Network":
        return Network(self.lattice, self.active.copy(), self.gamma, self.mu, self.kappa,
                       self.x.copy(), dict(self.info),
                       None if self.F is None else self.F.copy())

    def set_gamma(self, gamma: float, affine: bool = True) -> None:
        """Change the applied shear; ``affine`` adds the affine increment to the positions."""
        check_params(gamma=gamma)
        if affine:
            dg = gamma - self.gamma
            self.x = self.x.copy()
            self.x[:, 0] += dg * self.lattice.X[:, 1]
        self.gamma = float(gamma)
        if self.F is not None:
            self.F = self.F.copy()
            self.F[0, 1] = self.gamma

    def set_deformation(self, F, affine: bool = True) -> None:
        """Deform the box to the deformation gradient ``F`` (2, 2) (a general box from then
        on); ``affine`` adds the affine increment ``(F - F_old) @ X`` to the positions, so
        the non-affine displacement ``x - F @ X`` is kept."""
        F = check_deformation(F).copy()
        check_params(gamma=float(F[0, 1]))
        if affine:
            dF = F - self.F_matrix
            self.x = self.x + affine_map(dF, self.lattice.X)
        self.F = F
        self.gamma = float(F[0, 1])

    def remove_bonds(self, bonds, *, prune_after=True) -> tuple[np.ndarray, PruneReport]:
        """Remove the given bond indices; prune; return (indices pruned with them, report)."""
        before = self.active.copy()
        self.active[np.asarray(bonds, dtype=np.int64)] = False
        report = PruneReport()
        if prune_after:
            self.active, report = prune(self.lattice.n_nodes, self.lattice.bonds,
                                        self.lattice.images, self.active, self.trip_bonds())
        removed = np.flatnonzero(before & ~self.active)
        return np.setdiff1d(removed, bonds), report

    def prune(self) -> PruneReport:
        self.active, report = prune(self.lattice.n_nodes, self.lattice.bonds,
                                    self.lattice.images, self.active, self.trip_bonds())
        return report


def cut_fibers(lattice: Lattice, rng: np.random.Generator) -> np.ndarray:
    """Indices (n_fibers,) of one uniformly chosen bond on every fiber."""
    key = rng.random(lattice.n_bonds)
    order = np.lexsort((key, lattice.fiber))
    first = np.ones(len(order), dtype=bool)
    f = lattice.fiber[order]
    first[1:] = f[1:] != f[:-1]
    return order[first]


def diluted_connectivity(bonds: np.ndarray, active: np.ndarray, order: np.ndarray,
                         n_nodes: int) -> np.ndarray:
    """Unpruned connectivity after each prefix of a removal sequence, exactly.

    ``bonds`` (M, 2) int, ``active`` (M,) bool the starting mask, ``order`` (R,) distinct
    active bond indices removed in that order.  Returns ``z`` (R + 1,): ``z[k]`` is
    :func:`connectivity` of ``active`` without ``order[:k]`` (``2 B / N`` over nodes with
    at least one bond; 0 when nothing is left).  Vectorised: a node drops out of the count
    at the step that removes the last of its bonds.
    """
    order = np.asarray(order, dtype=np.int64)
    R = len(order)
    pos = np.full(len(bonds), R + 1, dtype=np.int64)  # bonds never removed: after the end
    pos[order] = np.arange(1, R + 1)  # removed at step pos (1-based)
    pos[~active] = 0  # already gone at the start
    last = np.zeros(n_nodes, dtype=np.int64)  # step at which a node loses its last bond
    np.maximum.at(last, bonds[:, 0], pos)
    np.maximum.at(last, bonds[:, 1], pos)
    gone = np.bincount(np.minimum(last, R + 1), minlength=R + 2)  # nodes leaving at step k
    n = (last > 0).sum() - np.cumsum(gone[1:R + 1])
    n = np.concatenate([[int((last > 0).sum())], n])
    b = int(active.sum()) - np.arange(R + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, 2.0 * b / np.maximum(n, 1), 0.0)


def make_network(W: int, z: float, *, kappa: float = 0.0, mu: float = 1.0,
                 gamma: float = 0.0, seed=None, rng: np.random.Generator | None = None,
                 hinges: bool = True, z_convention: str = "pruned") -> Network:
    """Build a diluted, pruned network at connectivity ``z`` (at or just below the target).

    Parameters
    ----------
    W : even int >= 4, lattice width (W x W nodes)
    z : target connectivity in (0, 6] (the nominal z; where it is counted is set by
        ``z_convention``)
    kappa : bending stiffness >= 0 (units mu*l0^2); mu : stretching stiffness > 0
    gamma : applied simple shear (positions start affine)
    seed / rng : seed for ``numpy.random.default_rng`` or a Generator
    hinges : prune freely hinged clusters too (pruning rule 3)
    z_convention : ``"pruned"`` (default): the target is met by the pruned network, the one
        simulated; ``"diluted"`` (the literature's): the target is met by the diluted network
        before pruning (z = 2B/N over nodes with at least one bond), which is pruned
        afterwards.  See the module docstring and docs/theory.md.

    The connectivity of the network simulated is ``net.z``; ``net.info`` records
    ``z_convention``, ``z_target`` (nominal), ``z_diluted`` (the unpruned count at the stop),
    ``z_pruned`` (= ``net.z`` at construction) and the removal counts.  The same seed gives
    the same fiber cuts and removal order under both conventions; only the stop differs.
    """
    check_params(W=W, z=z, mu=mu, kappa=kappa, gamma=gamma, z_convention=z_convention)
    check_seed(seed)
    rng = np.random.default_rng(seed) if rng is None else rng
    lat = triangular_lattice(W)
    active = np.ones(lat.n_bonds, dtype=bool)
    active[cut_fibers(lat, rng)] = False
    trips = lat.triplets()[0] if kappa > 0 else None
    N, B, I = lat.n_nodes, lat.bonds, lat.images

    order = rng.permutation(np.flatnonzero(active))

    def pruned_after(k):
        a = active.copy()
        a[order[:k]] = False
        return prune(N, B, I, a, trips, hinges=hinges)[0]

    zd = diluted_connectivity(B, active, order, N)
    if z_convention == "diluted":
        # exact: the first removal at which the unpruned count reaches the target
        below = np.flatnonzero(zd <= z)
        hi = int(below[0]) if len(below) else len(order)
    else:
        def z_after(k):
            return connectivity(B, pruned_after(k))

        # z(k) is non-increasing in practice; bisect for the first k with z(k) <= target,
        # starting from the bracket that the unpruned count gives
        lo, hi = 0, len(order)
        if z_after(0) <= z:
            hi = 0
        else:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if z_after(mid) <= z:
                    hi = mid
                else:
                    lo = mid
    final = pruned_after(hi)
    net = Network(lat, final, gamma=gamma, mu=mu, kappa=kappa)
    net.info.update(z_convention=z_convention, z_target=float(z), z_diluted=float(zd[hi]),
                    z_pruned=float(net.z), n_removed_random=int(hi),
                    n_fiber_cuts=lat.n_fibers,
                    n_pruned=int((active.sum() - hi) - net.n_bonds))
    return net
