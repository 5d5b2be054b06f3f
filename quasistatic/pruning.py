"""Removal of everything that carries no stress at the energy minimum.

Three rules, applied until nothing changes (:func:`prune`):

1. **Dangling ends**, recursively: a node with a single bond (the 2-core of the graph).
2. **Unstrainable clusters**: a connected cluster none of whose cycles winds the box in y.
   Shear enters only through the ``ny`` image offsets (Lees-Edwards), so such a cluster can
   translate to a zero-energy state.  Windings are read off spanning-tree potentials: the
   winding of a fundamental cycle is the potential mismatch of its non-tree edge.
3. **Freely hinged clusters**: a part that hangs from the rest by a single node (an
   articulation point) with no bending triplet across that node and no y-winding cycle of
   its own rotates and translates freely about the node.  Found with the biconnected
   components and the block-cut tree.  With ``kappa = 0`` triplets are ignored.

Rule 1 is vectorised numpy; the graph searches of rules 2 and 3 (a BFS for the spanning-forest
potentials, Hopcroft-Tarjan for the biconnected components) are compiled with numba, because
pruning runs after every severing event.  The tests check them against networkx (biconnected
components, cycle bases) on diluted lattices.
"""
from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a dependency
    _nb = None


def _jit(f):
    if _nb is None:  # pragma: no cover - numba is a dependency; the same code runs uncompiled
        return f
    return _nb.njit(cache=True, nogil=True)(f)


@dataclass
class PruneReport:
    dangling: int = 0
    unstrainable: int = 0
    hinged: int = 0

    @property
    def total(self) -> int:
        return self.dangling + self.unstrainable + self.hinged

    def __iadd__(self, other):
        self.dangling += other.dangling
        self.unstrainable += other.unstrainable
        self.hinged += other.hinged
        return self


def remove_dangling(n_nodes, bonds, active):
    """Peel degree-1 nodes until none is left.  Returns the new mask and the count removed."""
    active = active.copy()
    removed = 0
    while True:
        b = bonds[active]
        deg = np.bincount(b.ravel(), minlength=n_nodes)
        dang = (deg[bonds[:, 0]] == 1) | (deg[bonds[:, 1]] == 1)
        kill = active & dang
        k = int(kill.sum())
        if k == 0:
            return active, removed
        active &= ~kill
        removed += k


def _adjacency(n_nodes, edges):
    """CSR adjacency of an undirected edge list (m, 2) int64: ``start`` (N + 1,), and per slot
    the neighbour ``nbr`` and edge id ``nid`` (2m,); ``order`` maps slots to the stacked
    (forward, backward) half-edges."""
    m = len(edges)
    ends = np.concatenate([edges[:, 0], edges[:, 1]])
    order = np.argsort(ends, kind="stable")
    start = np.searchsorted(ends[order], np.arange(n_nodes + 1)).astype(np.int64)
    nbr = np.concatenate([edges[:, 1], edges[:, 0]])[order].astype(np.int64)
    nid = np.concatenate([np.arange(m), np.arange(m)])[order].astype(np.int64)
    return start, nbr, nid, order


@_jit
def _forest_potentials(n_nodes, start, nbr, nid, sgn, img):
    # BFS over every cluster from its lowest node: component labels (in the order of their
    # lowest node) and integer image potentials, pot[j] = pot[i] + img[e] along a tree edge
    # e = (i, j) walked from i (sgn = +1) or from j (sgn = -1)
    labels = np.full(n_nodes, -1, np.int64)
    pot = np.zeros((n_nodes, 2), np.int64)
    queue = np.empty(n_nodes, np.int64)
    ncomp = 0
    for root in range(n_nodes):
        if labels[root] != -1 or start[root] == start[root + 1]:
            continue
        labels[root] = ncomp
        head, tail = 0, 1
        queue[0] = root
        while head < tail:
            v = queue[head]
            head += 1
            for k in range(start[v], start[v + 1]):
                w = nbr[k]
                if labels[w] == -1:
                    labels[w] = ncomp
                    e = nid[k]
                    pot[w, 0] = pot[v, 0] + sgn[k] * img[e, 0]
                    pot[w, 1] = pot[v, 1] + sgn[k] * img[e, 1]
                    queue[tail] = w
                    tail += 1
        ncomp += 1
    return labels, pot


def winding_potentials(n_nodes, bonds, images, active):
    """Spanning-forest potentials of the active graph.

    Returns
    -------
    labels : (N,) component label of each node (-1 for nodes without active bonds)
    mismatch : (M, 2) int winding ``(nx, ny)`` of each bond's fundamental cycle (zero on
        tree edges and on inactive bonds).  A cluster (or a block) can be strained by shear
        iff some of its bonds have ``mismatch[:, 1] != 0``.  Which bonds are tree edges
        depends on the spanning forest (a BFS from each cluster's lowest node); whether a
        cluster or a block has a bond with ``mismatch[:, 1] != 0`` does not (the fundamental
        cycles of any spanning forest generate the cycle space, and those of a block's
        non-tree edges lie in the block).
    """
    idx = np.flatnonzero(active)
    b = bonds[idx].astype(np.int64)
    m = len(idx)
    start, nbr, nid, order = _adjacency(n_nodes, b)
    sgn = np.concatenate([np.ones(m, np.int64), -np.ones(m, np.int64)])[order]
    img = np.ascontiguousarray(images[idx], dtype=np.int64)
    labels, pot = _forest_potentials(int(n_nodes), start, nbr, nid, sgn, img)
    mismatch = np.zeros((len(bonds), 2), dtype=np.int64)
    mismatch[idx] = pot[b[:, 0]] + img - pot[b[:, 1]]
    return labels, mismatch


def remove_unstrainable(n_nodes, bonds, images, active):
    """Drop clusters without a y-winding cycle.  Returns (mask, removed, mismatch)."""
    labels, mismatch = winding_potentials(n_nodes, bonds, images, active)
    lab_b = labels[bonds[:, 0]]
    has_y = np.zeros(max(labels.max() + 1, 1), dtype=bool)
    wy = active & (mismatch[:, 1] != 0)
    has_y[lab_b[wy]] = True
    kill = active & ~has_y[np.where(active, lab_b, 0)]
    return active & ~kill, int(kill.sum()), mismatch


@_jit
def _blocks_csr(n_nodes, start, nbr, nid, m):
    # iterative Hopcroft-Tarjan over the CSR adjacency (start, nbr = neighbour, nid = edge id)
    disc = np.full(n_nodes, -1, np.int64)
    low = np.zeros(n_nodes, np.int64)
    block = np.full(m, -1, np.int64)
    vs = np.empty(n_nodes, np.int64)   # DFS stack: node, edge it was entered by, next slot
    pes = np.empty(n_nodes, np.int64)
    ks = np.empty(n_nodes, np.int64)
    estack = np.empty(m, np.int64)
    nb = 0
    clock = 0
    for root in range(n_nodes):
        # roots in increasing node order, as np.unique(edges) gave them: the same labels
        if disc[root] != -1 or start[root] == start[root + 1]:
            continue
        disc[root] = clock
        low[root] = clock
        clock += 1
        top = 0
        vs[0], pes[0], ks[0] = root, -1, start[root]
        ne = 0
        while top >= 0:
            v = vs[top]
            k = ks[top]
            if k < start[v + 1]:
                ks[top] = k + 1
                e = nid[k]
                if e == pes[top]:
                    continue
                w = nbr[k]
                dw = disc[w]
                if dw == -1:
                    estack[ne] = e
                    ne += 1
                    disc[w] = clock
                    low[w] = clock
                    clock += 1
                    top += 1
                    vs[top], pes[top], ks[top] = w, e, start[w]
                elif dw < disc[v]:
                    estack[ne] = e  # back edge to an ancestor
                    ne += 1
                    if dw < low[v]:
                        low[v] = dw
            else:
                pe = pes[top]
                top -= 1
                if top >= 0:
                    u = vs[top]
                    if low[v] < low[u]:
                        low[u] = low[v]
                    if low[v] >= disc[u]:  # u separates v's subtree: close a block
                        while True:
                            ne -= 1
                            e2 = estack[ne]
                            block[e2] = nb
                            if e2 == pe:
                                break
                        nb += 1
    return block


def edge_blocks(n_nodes, edges):
    """Biconnected components of the edges of a simple graph (iterative Hopcroft-Tarjan).

    ``edges`` (m, 2) int.  Returns ``block`` (m,), the block label of every edge.  A node
    whose edges lie in two or more blocks is an articulation point.  This is the hot part of
    pruning during severing (once per event), so it is compiled with numba: 0.6-0.9 ms instead
    of the 17 ms of the flat-list Python version it replaced, at W = 64 (one call; pruning per
    cut 30 -> 7 ms, ``validation/bench_prune.py``);
    :func:`edge_blocks_nx` is the networkx reference that the tests compare it with.
    """
    edges = np.asarray(edges, dtype=np.int64)
    m = len(edges)
    if m == 0:
        return np.zeros(0, np.int64)
    start, nbr, nid, _ = _adjacency(n_nodes, edges)
    return _blocks_csr(int(n_nodes), start, nbr, nid, m)


def edge_blocks_nx(n_nodes, edges):
    """networkx reference for :func:`edge_blocks` (same partition, other labels)."""
    G = nx.Graph()
    G.add_edges_from((int(u), int(v), {"k": k}) for k, (u, v) in enumerate(edges))
    block = np.full(len(edges), -1, dtype=np.int64)
    for n, comp in enumerate(nx.biconnected_component_edges(G)):
        block[[G.edges[e]["k"] for e in comp]] = n
    return block


def remove_hinged(n_nodes, bonds, active, mismatch, trip_bonds=None):
    """Drop parts that hang by one node with no triplet across it and no y-winding.

    ``trip_bonds`` (T, 2) are the bond pairs of triplets (only those with both bonds active
    count); None means no bending (kappa = 0).  Returns (mask, removed).
    """
    idx = np.flatnonzero(active)
    b = bonds[idx]
    blk = edge_blocks(n_nodes, b)
    # articulation points: nodes whose bonds lie in two or more blocks
    nodes = np.concatenate([b[:, 0], b[:, 1]])
    nblk = int(blk.max()) + 1
    key = np.unique(nodes * nblk + np.concatenate([blk, blk]))  # distinct (node, block)
    nb_pairs = np.stack([key // nblk, key % nblk], 1)
    cnt = np.bincount(nb_pairs[:, 0], minlength=n_nodes)
    art_mask = cnt >= 2
    if not art_mask.any():
        return active, 0
    block_of = np.full(len(bonds), -1)
    block_of[idx] = blk
    order_b = np.argsort(blk, kind="stable")
    splits = np.searchsorted(blk[order_b], np.arange(nblk + 1))
    blocks = [idx[order_b[splits[k]:splits[k + 1]]] for k in range(nblk)]
    block_y = np.zeros(nblk, dtype=bool)
    wy = idx[mismatch[idx, 1] != 0]
    block_y[block_of[wy]] = True
    # triplets across articulation points join two blocks at that node
    joins = {}
    if trip_bonds is not None and len(trip_bonds):
        tb = trip_bonds[active[trip_bonds[:, 0]] & active[trip_bonds[:, 1]]]
        centre = bonds[tb[:, 0], 1]
        bl1, bl2 = block_of[tb[:, 0]], block_of[tb[:, 1]]
        across = bl1 != bl2
        for v, p, q in zip(centre[across], bl1[across], bl2[across]):
            joins.setdefault(int(v), []).append((int(p), int(q)))
    # block-cut tree: the blocks at each articulation point
    blocks_at = {}
    arts_of = {}  # block -> its articulation points
    for v, k in nb_pairs[art_mask[nb_pairs[:, 0]]].tolist():
        blocks_at.setdefault(v, []).append(k)
        arts_of.setdefault(k, []).append(v)
    # block-cut tree, rooted in every cluster at a y-winding block (clusters without one
    # were removed by rule 2)
    visited = np.zeros(nblk, dtype=bool)
    parent_art = np.full(nblk, -1)
    parent_block = {}  # articulation point -> the block it was reached from
    children = {}  # articulation point -> child blocks hanging there
    order = []  # blocks in DFS preorder
    for root in np.flatnonzero(block_y):
        if visited[root]:
            continue
        stack = [int(root)]
        visited[root] = True
        while stack:
            k = stack.pop()
            order.append(k)
            for v in arts_of.get(k, ()):
                if v == parent_art[k]:
                    continue
                new = [c for c in blocks_at[v] if not visited[c]]
                if not new:
                    continue
                parent_block[v] = k
                children[v] = new
                visited[new] = True
                parent_art[new] = v
                stack.extend(new)
    # does the subtree below each block contain a y-winding cycle? (bottom-up)
    sub_y = block_y.copy()
    for k in reversed(order):
        v = parent_art[k]
        if v >= 0:
            sub_y[parent_block[v]] |= sub_y[k]
    # at each articulation point, group the child blocks that triplets join (to each other
    # or to the parent); a group not joined to the parent and without y-winding hangs freely
    kill_blocks = np.zeros(nblk, dtype=bool)
    for v, ch in children.items():
        pk = parent_block[v]
        uf = {c: c for c in ch + [pk]}

        def find(a):
            while uf[a] != a:
                uf[a] = uf[uf[a]]
                a = uf[a]
            return a

        for p, q in joins.get(v, []):
            if p in uf and q in uf:
                uf[find(p)] = find(q)
        groups = {}
        for c in ch:
            groups.setdefault(find(c), []).append(c)
        proot = find(pk)
        for g, members in groups.items():
            if g != proot and not sub_y[members].any():
                kill_blocks[members] = True
    if not kill_blocks.any():
        return active, 0
    # a killed block takes its whole subtree with it
    for k in order:  # preorder: parents first
        v = parent_art[k]
        if v >= 0 and kill_blocks[parent_block[v]]:
            kill_blocks[k] = True
    kill_ids = np.concatenate([np.asarray(blocks[k]) for k in np.flatnonzero(kill_blocks)])
    new = active.copy()
    new[kill_ids] = False
    return new, len(kill_ids)


def prune(n_nodes, bonds, images, active, trip_bonds=None, *, hinges=True):
    """Apply the three rules until nothing changes.

    Parameters
    ----------
    n_nodes : int; bonds, images : (M, 2) int; active : (M,) bool
    trip_bonds : (T, 2) int bond pairs of all lattice triplets, or None when kappa = 0.
    hinges : apply rule 3 (the costly one).

    Returns
    -------
    active : (M,) bool, the pruned mask; report : PruneReport (bonds removed per rule)
    """
    active = np.asarray(active, dtype=bool).copy()
    report = PruneReport()
    while True:
        active, k1 = remove_dangling(n_nodes, bonds, active)
        active, k2, mismatch = remove_unstrainable(n_nodes, bonds, images, active)
        k3 = 0
        if hinges and active.any():
            active, k3 = remove_hinged(n_nodes, bonds, active, mismatch, trip_bonds)
        report += PruneReport(k1, k2, k3)
        if k3 == 0:  # rules 1-2 leave no dangling end behind; rule 3 may
            return active, report
