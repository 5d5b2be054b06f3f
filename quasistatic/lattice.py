"""Periodic triangular lattice, its Lees-Edwards box, and its fibers.

Conventions (see docs/theory.md):

* ``W x W`` nodes, spacing ``l0 = 1``; node ``(i, j)`` (column ``i``, row ``j``) sits at
  ``X = i + (j % 2)/2``, ``Y = j*sqrt(3)/2``; node index ``n = j*W + i``.
* Box matrix ``h = [[Lx, gamma*Ly], [0, Ly]]`` with ``Lx = W`` and ``Ly = W*sqrt(3)/2``; in
  general ``h = F @ h0``, ``h0 = diag(Lx, Ly)``, for a 2x2 deformation gradient ``F``
  (simple shear: ``F = [[1, gamma], [0, 1]]``).
* A bond ``b`` from node ``i`` to node ``j`` carries integer image offsets ``(nx, ny)``;
  its vector is ``d_b = x_j - x_i + h @ (nx, ny)``.  Simple shear ``gamma`` enters only
  through ``h``, i.e. through the ``ny`` offsets (Lees-Edwards).  There is no
  minimum-image convention anywhere in the package.
* Bond directions: 0 along +x, 1 at +60 degrees, 2 at +120 degrees.
* A fiber is a maximal chain of collinear bonds of one direction, found by following the
  chain from bond to bond; on the periodic lattice a chain closes on itself, possibly after
  wrapping the box several times (the +-60 degree fibers wrap twice in y).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

SQRT3_2 = np.sqrt(3.0) / 2.0


def check_width(W) -> int:
    """Validate the lattice width ``W`` (even integer >= 4) and return it as ``int``."""
    if isinstance(W, bool) or not isinstance(W, (int, np.integer)):
        raise ValueError(f"W must be an even integer >= 4, got {W!r}")
    if W < 4 or W % 2:
        raise ValueError(f"W must be an even integer >= 4, got W={W}")
    return int(W)


#: index order of the four components of a deformation gradient ``F`` flattened row major:
#: ``F.ravel() = (F_xx, F_xy, F_yx, F_yy)``; ``F_xy`` is the simple shear ``gamma``
F_COMPONENTS = ("xx", "xy", "yx", "yy")


def check_deformation(F) -> np.ndarray:
    """Validate a deformation gradient (2x2, finite, ``det F > 0``) and return it as a
    float64 (2, 2) array; ValueError naming ``F`` otherwise."""
    a = np.asarray(F, dtype=float)
    if a.shape != (2, 2):
        raise ValueError(f"F (deformation gradient) must be a 2x2 matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"F (deformation gradient) must be finite, got {a.tolist()}")
    det = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    if not det > 0:
        raise ValueError(f"F (deformation gradient) must have det F > 0 (no inversion, no "
                         f"collapse), got det F = {det:g} for F = {a.tolist()}")
    return a


def affine_map(F, X) -> np.ndarray:
    """``F @ X`` for positions ``X`` (N, 2), written out component by component (no BLAS,
    so that ``1*X + gamma*Y`` is bit for bit the Lees-Edwards ``X + gamma*Y``)."""
    X = np.asarray(X, dtype=float)
    out = np.empty_like(X)
    out[:, 0] = F[0][0] * X[:, 0] + F[0][1] * X[:, 1]
    out[:, 1] = F[1][0] * X[:, 0] + F[1][1] * X[:, 1]
    return out


@dataclass(frozen=True)
class Box:
    """Periodic box ``h = F @ h0`` deformed affinely from the reference ``h0 = diag(Lx, Ly)``
    (lengths in units of l0).

    ``F`` is the 2x2 deformation gradient, a tuple of rows ``((F_xx, F_xy), (F_yx, F_yy))``;
    ``F = None`` is simple shear (Lees-Edwards), ``F = [[1, gamma], [0, 1]]``, with the
    box matrix ``h = [[Lx, gamma*Ly], [0, Ly]]`` computed as it always was.  A general box
    gives the same ``h`` at pure simple shear (``F @ h0`` adds exact zeros), so the two
    paths agree bit for bit there (tested).  With ``F`` given, ``gamma`` is ``F_xy``.
    """

    Lx: float
    Ly: float
    gamma: float = 0.0
    F: tuple | None = None

    def __post_init__(self):
        if self.F is not None:
            a = check_deformation(self.F)
            object.__setattr__(self, "F", tuple(tuple(float(v) for v in r) for r in a))
            object.__setattr__(self, "gamma", float(a[0, 1]))

    @property
    def general(self) -> bool:
        """True for a box given by a deformation gradient (not the simple-shear box)."""
        return self.F is not None

    @property
    def F_matrix(self) -> np.ndarray:
        """The deformation gradient, shape (2, 2) (``[[1, gamma], [0, 1]]`` for shear)."""
        if self.F is None:
            return np.array([[1.0, self.gamma], [0.0, 1.0]])
        return np.array(self.F, dtype=float)

    @property
    def h0(self) -> np.ndarray:
        """Reference (undeformed) box matrix ``diag(Lx, Ly)``, shape (2, 2)."""
        return np.array([[self.Lx, 0.0], [0.0, self.Ly]])

    @property
    def h(self) -> np.ndarray:
        """Box matrix, shape (2, 2): the columns are the two periodic translation vectors."""
        if self.F is None:
            return np.array([[self.Lx, self.gamma * self.Ly], [0.0, self.Ly]])
        # written out (no BLAS, no fused multiply-add): at simple shear the products with
        # exact zeros leave the entries of the Lees-Edwards matrix unchanged
        (a, b), (c, d) = self.F
        return np.array([[a * self.Lx, b * self.Ly], [c * self.Lx, d * self.Ly]])

    @property
    def area0(self) -> float:
        """Reference area ``Lx*Ly``."""
        return self.Lx * self.Ly

    @property
    def area(self) -> float:
        """Current area ``Lx*Ly*det F`` (``Lx*Ly`` under simple shear)."""
        if self.F is None:
            return self.Lx * self.Ly
        (a, b), (c, d) = self.F
        return self.Lx * self.Ly * (a * d - b * c)

    def with_gamma(self, gamma: float) -> "Box":
        if self.F is None:
            return Box(self.Lx, self.Ly, float(gamma))
        (a, _), (c, d) = self.F
        return Box(self.Lx, self.Ly, F=((a, float(gamma)), (c, d)))

    def with_F(self, F) -> "Box":
        """The general box of the same reference size at deformation gradient ``F``."""
        return Box(self.Lx, self.Ly, F=F)

    def shifts(self, images: np.ndarray) -> np.ndarray:
        """Image shift vectors ``h @ n`` for integer offsets ``images`` (M, 2) -> (M, 2)."""
        images = np.asarray(images, dtype=float)
        return images @ self.h.T

    def ref_shifts(self, images: np.ndarray) -> np.ndarray:
        """Reference image shifts ``h0 @ n`` (M, 2): ``d(shift)/dF_ab = e_a (h0 @ n)_b``."""
        images = np.asarray(images, dtype=float)
        return images @ self.h0.T

    def affine(self, X: np.ndarray, gamma: float | None = None) -> np.ndarray:
        """Affinely deformed positions of reference positions X (N, 2): ``x = X + gamma*Y*ex``
        for the shear box, ``x = F @ X`` for a general one (``gamma`` then not allowed)."""
        if self.F is not None:
            if gamma is not None:
                raise ValueError("Box.affine: gamma= is only for the simple-shear box")
            return affine_map(self.F_matrix, X)
        g = self.gamma if gamma is None else gamma
        x = np.array(X, dtype=float, copy=True)
        x[:, 0] += g * X[:, 1]
        return x


@dataclass(frozen=True)
class Lattice:
    """The undiluted periodic triangular lattice.

    Attributes
    ----------
    W : int
        Nodes per row and number of rows.
    X : (N, 2) float
        Reference (unsheared) node positions.
    bonds : (M, 2) int
        Node indices ``(i, j)``; the bond vector points from ``i`` to ``j``.
    images : (M, 2) int
        Image offsets ``(nx, ny)`` of each bond.
    direction : (M,) int
        Lattice direction 0, 1, 2 of each bond.
    next_bond : (M,) int
        The following bond on the same fiber (the bond of the same direction leaving ``j``).
    fiber : (M,) int
        Fiber label of each bond, ``0 .. n_fibers-1``.
    """

    W: int
    X: np.ndarray
    bonds: np.ndarray
    images: np.ndarray
    direction: np.ndarray
    next_bond: np.ndarray
    fiber: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.X.shape[0]

    @property
    def n_bonds(self) -> int:
        return self.bonds.shape[0]

    @property
    def n_fibers(self) -> int:
        return int(self.fiber.max()) + 1

    def box(self, gamma: float = 0.0, F=None) -> Box:
        """The simple-shear box at ``gamma``, or the general box at deformation ``F``."""
        if F is not None:
            return Box(float(self.W), self.W * SQRT3_2, F=F)
        return Box(float(self.W), self.W * SQRT3_2, float(gamma))

    def triplets(self) -> tuple[np.ndarray, np.ndarray]:
        """All consecutive bond pairs along fibers.

        Returns
        -------
        pairs : (T, 2) int
            Bond indices ``(b1, b2)`` with ``b2 = next_bond[b1]``; the triplet's nodes are
            ``i = bonds[b1, 0]``, ``j = bonds[b1, 1] = bonds[b2, 0]``, ``k = bonds[b2, 1]``.
        nodes : (T, 3) int
        """
        b1 = np.arange(self.n_bonds)
        b2 = self.next_bond
        nodes = np.stack([self.bonds[b1, 0], self.bonds[b1, 1], self.bonds[b2, 1]], axis=1)
        return np.stack([b1, b2], axis=1), nodes


def triangular_lattice(W: int) -> Lattice:
    """Build the periodic ``W x W`` triangular lattice with its fibers (spacing 1)."""
    W = check_width(W)
    j, i = np.divmod(np.arange(W * W), W)
    X = np.stack([i + 0.5 * (j % 2), j * SQRT3_2], axis=1).astype(float)

    odd = j % 2
    # Neighbour column offsets: along +x always +1; at +60 deg the upper row is shifted
    # right by 1/2, so the column index grows by 1 only from odd rows; at +120 deg it
    # shrinks by 1 only from even rows.
    dcol = [np.ones_like(i), odd, odd - 1]
    drow = [np.zeros_like(j), np.ones_like(j), np.ones_like(j)]
    bonds, images, direction = [], [], []
    for d in range(3):
        ci = i + dcol[d]
        rj = j + drow[d]
        nx, ci = np.divmod(ci, W)
        ny, rj = np.divmod(rj, W)
        bonds.append(np.stack([j * W + i, rj * W + ci], axis=1))
        images.append(np.stack([nx, ny], axis=1))
        direction.append(np.full(W * W, d))
    bonds = np.concatenate(bonds).astype(np.int64)
    images = np.concatenate(images).astype(np.int64)
    direction = np.concatenate(direction).astype(np.int64)

    # bond of direction d leaving node n is d*N + n by construction
    N = W * W
    next_bond = direction * N + bonds[:, 1]
    M = bonds.shape[0]
    graph = coo_matrix((np.ones(M), (np.arange(M), next_bond)), shape=(M, M))
    _, fiber = connected_components(graph, directed=True, connection="weak")
    return Lattice(W, X, bonds, images, direction, next_bond.astype(np.int64),
                   fiber.astype(np.int64))
