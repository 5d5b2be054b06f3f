"""Removal of everything that carries no stress at the energy minimum.

Three rules, applied until nothing changes (:func:`prune`):

1. **Dangling ends**, recursively: a node with a single bond (the 2-core of the graph).
2. **Unstrainable clusters**: a connected cluster none of whose cycles winds the box in y.
   Shear enters only through the ``ny`` image offsets (Lees-Edwards), so such a cluster can
   translate to a zero-energy state.  Windings are read off spanning-tree potentials: the
   winding of a fundamental cycle is the potential mismatch of its non-tree edge.
3. **Freely hinged clusters**: a part that hangs from the rest by a single node (an
   articulation point) with no bending triplet across that node and no y-winding cycle of
   its own rotates and translates freely about the node.  Found with networkx's biconnected
   components and the block-cut tree.  With ``kappa = 0`` triplets are ignored.

Rules 1 and 2 are vectorised (numpy/scipy); rule 3 uses networkx.
"""
from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components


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


def winding_potentials(n_nodes, bonds, images, active):
    """Spanning-forest potentials of the active graph.

    Returns
    -------
    labels : (N,) component label of each node (-1 for nodes without active bonds)
    mismatch : (M, 2) int winding ``(nx, ny)`` of each bond's fundamental cycle (zero on
        tree edges and on inactive bonds).  A cluster (or a block) can be strained by shear
        iff some of its bonds have ``mismatch[:, 1] != 0``.
    """
    idx = np.flatnonzero(active)
    b = bonds[idx]
    used = np.zeros(n_nodes, dtype=bool)
    used[b.ravel()] = True
    # signed edge ids (+-(k+1)) so that the tree edge's orientation can be read back
    ids = np.arange(1, len(idx) + 1)
    A = sp.csr_matrix((np.concatenate([ids, -ids]),
                       (np.concatenate([b[:, 0], b[:, 1]]), np.concatenate([b[:, 1], b[:, 0]]))),
                      shape=(n_nodes + 1, n_nodes + 1))
    ncomp, lab = connected_components(A[:n_nodes, :n_nodes], directed=False)
    labels = np.where(used, lab, -1)
    # a virtual root joined to one node of each cluster gives one BFS for the whole forest
    reps = np.unique(labels[used], return_index=True)[1]
    rep_nodes = np.flatnonzero(used)[reps]
    root = n_nodes
    R = sp.csr_matrix((np.full(len(rep_nodes), len(idx) + 1), (np.full(len(rep_nodes), root),
                       rep_nodes)), shape=(n_nodes + 1, n_nodes + 1))
    G = (A + R + R.T).tocsr()
    order, pred = breadth_first_order(G, root, directed=True, return_predecessors=True)
    pot = np.zeros((n_nodes + 1, 2), dtype=np.int64)
    step = np.zeros((n_nodes + 1, 2), dtype=np.int64)
    anc = np.full(n_nodes + 1, root)
    tree = order[1:]
    p = pred[tree]
    tree_is_edge = p != root
    te, tp = tree[tree_is_edge], p[tree_is_edge]
    sid = np.asarray(A[tp, te]).ravel()
    img = images[idx[np.abs(sid) - 1]] * np.sign(sid)[:, None]
    step[te] = img
    anc[te] = tp
    # pointer doubling: pot[v] = sum of steps from the root down to v
    pot[:] = step
    while True:
        nxt = anc[anc]
        pot_new = pot + np.where((anc != root)[:, None], pot[anc], 0)
        if np.all(anc == root):
            break
        pot = np.where((anc != root)[:, None], pot_new, pot)
        anc = np.where(anc != root, nxt, anc)
    mismatch = np.zeros((len(bonds), 2), dtype=np.int64)
    mismatch[idx] = pot[b[:, 0]] + images[idx] - pot[b[:, 1]]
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


def edge_blocks(n_nodes, edges):
    """Biconnected components of the edges of a simple graph (iterative Hopcroft-Tarjan).

    ``edges`` (m, 2) int.  Returns ``block`` (m,), the block label of every edge.  A node
    whose edges lie in two or more blocks is an articulation point.  This is the hot part of
    pruning during severing, so it runs on flat Python lists rather than a networkx graph
    (about 5x faster at W = 64); :func:`edge_blocks_nx` is the networkx reference that the
    tests compare it with.
    """
    m = len(edges)
    if m == 0:
        return np.zeros(0, np.int64)
    ends = np.concatenate([edges[:, 0], edges[:, 1]])
    other = np.concatenate([edges[:, 1], edges[:, 0]])
    eid = np.concatenate([np.arange(m), np.arange(m)])
    order = np.argsort(ends, kind="stable")
    start = np.searchsorted(ends[order], np.arange(n_nodes + 1)).tolist()
    nbr = other[order].tolist()
    nid = eid[order].tolist()
    disc = [-1] * n_nodes
    low = [0] * n_nodes
    block = [-1] * m
    nb = 0
    clock = 0
    for root in np.unique(edges).tolist():
        if disc[root] != -1:
            continue
        disc[root] = low[root] = clock
        clock += 1
        vs, pes, ks = [root], [-1], [start[root]]
        estack = []
        while vs:
            v = vs[-1]
            k = ks[-1]
            if k < start[v + 1]:
                ks[-1] = k + 1
                e = nid[k]
                if e == pes[-1]:
                    continue
                w = nbr[k]
                dw = disc[w]
                if dw == -1:
                    estack.append(e)
                    disc[w] = low[w] = clock
                    clock += 1
                    vs.append(w)
                    pes.append(e)
                    ks.append(start[w])
                elif dw < disc[v]:
                    estack.append(e)  # back edge to an ancestor
                    if dw < low[v]:
                        low[v] = dw
            else:
                vs.pop()
                pe = pes.pop()
                ks.pop()
                if vs:
                    u = vs[-1]
                    if low[v] < low[u]:
                        low[u] = low[v]
                    if low[v] >= disc[u]:  # u separates v's subtree: close a block
                        while True:
                            e2 = estack.pop()
                            block[e2] = nb
                            if e2 == pe:
                                break
                        nb += 1
    return np.asarray(block, dtype=np.int64)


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
    art = set(np.flatnonzero(art_mask).tolist())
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
    for v, k in nb_pairs[art_mask[nb_pairs[:, 0]]].tolist():
        blocks_at.setdefault(v, []).append(k)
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
            for v in set(bonds[blocks[k]].ravel().tolist()) & art:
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
