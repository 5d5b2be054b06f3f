"""Lattice, fibers, network construction and pruning."""
import networkx as nx
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.network import cut_fibers
from quasistatic.pruning import prune
from quasistatic.stress import observables
from helpers import simple_minimize


@pytest.mark.parametrize("W", [4, 6, 8, 10, 16])
def test_lattice_geometry_and_fibers(W):
    lat = qs.triangular_lattice(W)
    assert lat.n_nodes == W * W and lat.n_bonds == 3 * W * W
    box = lat.box(0.0)
    assert box.Lx == W and box.Ly == pytest.approx(W * np.sqrt(3) / 2)
    # every bond has length 1 in the reference state, with the image offsets
    d = lat.X[lat.bonds[:, 1]] - lat.X[lat.bonds[:, 0]] + box.shifts(lat.images)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    assert np.allclose(ang, 60.0 * lat.direction)
    # every node has six distinct neighbours
    deg = np.bincount(lat.bonds.ravel(), minlength=lat.n_nodes)
    assert np.all(deg == 6)
    # fibers: every bond on exactly one fiber, a fiber is a closed collinear chain
    assert lat.fiber.shape == (lat.n_bonds,)
    for f in range(lat.n_fibers):
        b = np.flatnonzero(lat.fiber == f)
        assert len(set(lat.direction[b])) == 1
        assert set(lat.next_bond[b]) == set(b)  # closed under "next"
        # chain connectivity: bond's head is the next bond's tail
        assert np.all(lat.bonds[lat.next_bond[b], 0] == lat.bonds[b, 1])
    # horizontal fibers have W bonds; the +-60 degree fibers wrap the box twice in y
    sizes = np.bincount(lat.fiber)
    per_dir = {d: sorted(set(sizes[lat.fiber[lat.direction == d]])) for d in range(3)}
    assert per_dir == {0: [W], 1: [2 * W], 2: [2 * W]}
    assert lat.n_fibers == W + W // 2 + W // 2


def test_fiber_winding_follows_the_chain():
    """Following a diagonal fiber accumulates image offsets: it winds twice in y."""
    lat = qs.triangular_lattice(8)
    f = lat.fiber[lat.direction == 1][0]
    b = np.flatnonzero(lat.fiber == f)
    assert lat.images[b, 1].sum() == 2 and lat.images[b, 0].sum() == 1


@pytest.mark.parametrize("W", [3, 5, 2, 0, -4, 7.0, "8"])
def test_bad_width(W):
    with pytest.raises(ValueError, match="W must be an even integer >= 4"):
        qs.make_network(W, 3.3)


@pytest.mark.parametrize("kw,name", [
    (dict(z=0.0), "z"), (dict(z=6.5), "z"), (dict(z=float("nan")), "z"),
    (dict(z=3.3, kappa=-1e-5), "kappa"), (dict(z=3.3, mu=-1.0), "mu"), (dict(z=3.3, mu=0.0), "mu"),
    (dict(z=3.3, gamma=float("inf")), "gamma"), (dict(z=3.3, gamma=float("nan")), "gamma"),
])
def test_bad_parameters_fail_before_work(kw, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        qs.make_network(8, **kw)


def test_cut_one_bond_per_fiber():
    lat = qs.triangular_lattice(12)
    cut = cut_fibers(lat, np.random.default_rng(0))
    assert len(cut) == lat.n_fibers
    assert sorted(lat.fiber[cut]) == list(range(lat.n_fibers))
    net = qs.make_network(12, 3.5, seed=0)
    # every fiber lost at least one bond
    lost = np.bincount(lat.fiber[~net.active], minlength=lat.n_fibers)
    assert np.all(lost >= 1)


def test_same_seed_same_network_and_different_seed_different():
    a = qs.make_network(16, 3.4, kappa=1e-4, seed=42)
    b = qs.make_network(16, 3.4, kappa=1e-4, seed=42)
    c = qs.make_network(16, 3.4, kappa=1e-4, seed=43)
    assert np.array_equal(a.active, b.active)
    assert not np.array_equal(a.active, c.active)


@pytest.mark.parametrize("z", [2.6, 3.0, 3.3, 3.9, 5.0])
def test_dilution_reaches_target(z):
    net = qs.make_network(16, z, kappa=1e-3, seed=7)
    assert net.z <= z
    assert net.z > z - 0.15  # stops at the first removal that crosses the target
    assert net.info["z_target"] == z


def test_z_counting_convention():
    lat = qs.triangular_lattice(4)
    active = np.ones(lat.n_bonds, bool)
    assert qs.connectivity(lat.bonds, active) == 6.0
    active[:] = False
    active[lat.direction == 0] = True  # only horizontal rings: every node has 2 bonds
    assert qs.connectivity(lat.bonds, active) == 2.0


# --------------------------------------------------------------------------------------
# pruning, checked with independent graph algorithms
# --------------------------------------------------------------------------------------
def _graph(lat, active):
    G = nx.MultiGraph()
    for k in np.flatnonzero(active):
        i, j = lat.bonds[k]
        G.add_edge(int(i), int(j), key=int(k))
    return G


def _cycle_y_windings(lat, active, nodes):
    """Net y image offsets around the cycles of a cycle basis of the subgraph on `nodes`."""
    sub = nx.Graph()
    for k in np.flatnonzero(active):
        i, j = map(int, lat.bonds[k])
        if i in nodes and j in nodes:
            sub.add_edge(i, j, k=int(k))
    out = []
    for cyc in nx.cycle_basis(sub):
        w = 0
        for a, b in zip(cyc, cyc[1:] + cyc[:1]):
            k = sub.edges[a, b]["k"]
            w += lat.images[k, 1] if lat.bonds[k, 0] == a else -lat.images[k, 1]
        out.append(w)
    return out


def _raw_diluted(W, z_unpruned, seed):
    lat = qs.triangular_lattice(W)
    rng = np.random.default_rng(seed)
    active = np.ones(lat.n_bonds, bool)
    active[cut_fibers(lat, rng)] = False
    order = rng.permutation(np.flatnonzero(active))
    n_remove = int(lat.n_bonds - z_unpruned * lat.n_nodes / 2)
    active[order[:n_remove]] = False
    return lat, active


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("with_triplets", [True, False])
def test_pruned_network_invariants(seed, with_triplets):
    lat, raw = _raw_diluted(12, 3.4, seed)
    trips = lat.triplets()[0] if with_triplets else None
    active, report = prune(lat.n_nodes, lat.bonds, lat.images, raw, trips)
    assert report.total == int(raw.sum() - active.sum())
    assert not np.any(active & ~raw)
    G = _graph(lat, active)
    # no dangling end
    assert all(d >= 2 for _, d in G.degree())
    # every cluster has a cycle that winds the box in y
    for comp in nx.connected_components(G):
        assert any(w != 0 for w in _cycle_y_windings(lat, active, comp))
    # no part hangs by a single node without a triplet across it and without y-winding
    simple = nx.Graph(G)
    tb = lat.triplets()[0]
    tb = tb[active[tb[:, 0]] & active[tb[:, 1]]] if with_triplets else np.zeros((0, 2), int)
    for v in nx.articulation_points(simple):
        H = simple.copy()
        H.remove_node(v)
        for comp in nx.connected_components(H):
            part = set(comp) | {v}
            inside = np.array([lat.bonds[k, 0] in part and lat.bonds[k, 1] in part
                               and (lat.bonds[k, 0] in comp or lat.bonds[k, 1] in comp)
                               for k in range(lat.n_bonds)]) & active
            at_v = tb[lat.bonds[tb[:, 0], 1] == v]
            across = np.any(inside[at_v[:, 0]] != inside[at_v[:, 1]]) if len(at_v) else False
            spans = any(w != 0 for w in _cycle_y_windings(lat, inside, part))
            assert across or spans, f"freely hinged part at node {v}"


@pytest.mark.parametrize("seed", range(3))
def test_winding_potentials_classify_clusters_like_a_cycle_basis(seed):
    """Which clusters of a raw dilution wind the box in y, by the compiled spanning-forest
    potentials, against networkx's cycle basis (both ways: rule 2 must not over-prune)."""
    from quasistatic.pruning import winding_potentials

    lat, raw = _raw_diluted(12, 2.0 + 0.2 * seed, seed)  # many small clusters, one spanning
    labels, mismatch = winding_potentials(lat.n_nodes, lat.bonds, lat.images, raw)
    comps = list(nx.connected_components(nx.Graph(_graph(lat, raw))))
    assert len(comps) > 1
    n_ref = 0
    winds = set(labels[lat.bonds[raw & (mismatch[:, 1] != 0), 0]].tolist())
    for comp in comps:
        lab = {int(labels[v]) for v in comp}
        assert len(lab) == 1  # one label per cluster
        ref = any(w != 0 for w in _cycle_y_windings(lat, raw, comp))
        assert (lab.pop() in winds) == ref
        n_ref += ref
    assert np.all(labels[np.setdiff1d(np.arange(lat.n_nodes), lat.bonds[raw].ravel())] == -1)
    assert not np.any(mismatch[~raw])
    assert 0 < n_ref < len(comps)  # both kinds of cluster were classified


def test_pruning_is_idempotent_and_removes_what_raw_dilution_leaves():
    lat, raw = _raw_diluted(16, 3.3, 11)
    trips = lat.triplets()[0]
    a1, r1 = prune(lat.n_nodes, lat.bonds, lat.images, raw, trips)
    a2, r2 = prune(lat.n_nodes, lat.bonds, lat.images, a1, trips)
    assert r1.dangling > 0 and np.array_equal(a1, a2) and r2.total == 0


@pytest.mark.parametrize("with_triplets", [True, False])
def test_pruning_one_cut_at_a_time_equals_pruning_once(with_triplets):
    """Cutting the bonds of a removal order one at a time, pruning after each cut and skipping
    bonds already pruned (what a severing run does), leaves the network that removing the
    whole prefix and pruning once leaves (what make_network does), at every tenth prefix.
    So at c = 0 a run's network at a given z is drawn from the one-shot dilution's
    ensemble, whatever connectivity the run started from (docs/validation.md, 3t)."""
    lat = qs.triangular_lattice(16)
    N, B, I = lat.n_nodes, lat.bonds, lat.images
    trips = lat.triplets()[0] if with_triplets else None
    rng = np.random.default_rng(5)
    base = np.ones(lat.n_bonds, dtype=bool)
    base[cut_fibers(lat, rng)] = False
    order = rng.permutation(np.flatnonzero(base))
    inc = prune(N, B, I, base, trips)[0]
    checked = pruned = 0
    for k, b in enumerate(order, 1):
        if inc[b]:
            inc[b] = False
            after = prune(N, B, I, inc, trips)[0]
            pruned += int(inc.sum() - after.sum())
            inc = after
        if k % 10 == 0:
            once = base.copy()
            once[order[:k]] = False
            assert np.array_equal(prune(N, B, I, once, trips)[0], inc), k
            checked += 1
        if not inc.any():
            break
    assert checked > 40 and pruned > 100  # the check ran through the pruning regime


def test_unstrainable_cluster_is_removed():
    """A horizontal ring (winds in x only) is not strained by shear: pruned."""
    lat = qs.triangular_lattice(6)
    active = lat.direction == 0
    out, rep = prune(lat.n_nodes, lat.bonds, lat.images, active, lat.triplets()[0])
    assert not out.any() and rep.unstrainable == active.sum()
    # a +60 degree fiber winds in y: kept, with its triplets
    active = lat.fiber == lat.fiber[lat.direction == 1][0]
    out, rep = prune(lat.n_nodes, lat.bonds, lat.images, active, lat.triplets()[0])
    assert np.array_equal(out, active)


@pytest.mark.parametrize("kappa", [1e-2, 0.0])
def test_pruning_does_not_change_relaxed_energy_or_stress(kappa):
    lat, raw = _raw_diluted(8, 4.4, 3)
    trips = lat.triplets()[0] if kappa > 0 else None
    pruned, rep = prune(lat.n_nodes, lat.bonds, lat.images, raw, trips)
    assert rep.total > 0
    res = []
    for act in (raw, pruned):
        net = qs.Network(lat, act, gamma=0.08, kappa=kappa)
        m = net.model()
        x, _ = simple_minimize(m, net.x.ravel())
        res.append(observables(m, x, lat.X))
    assert res[0]["H_total"] > 1e-6
    assert res[1]["H_total"] == pytest.approx(res[0]["H_total"], rel=1e-8)
    assert res[1]["sigma_xy"] == pytest.approx(res[0]["sigma_xy"], rel=1e-8)
    assert res[1]["sigma_xx"] == pytest.approx(res[0]["sigma_xx"], rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("use_triplets", [True, False])
def test_triangle_hanging_by_one_node_is_pruned(use_triplets):
    """A rigid triangle joined to a y-spanning fiber at one node, no triplet across it."""
    W = 8
    lat = qs.triangular_lattice(W)
    fib = lat.fiber == lat.fiber[lat.direction == 1][0]
    v = int(lat.bonds[np.flatnonzero(fib)[3], 0])
    N = lat.n_nodes

    def bond(i, d):
        return d * N + i  # the bond of direction d leaving node i

    a = int(lat.bonds[bond(v, 0), 1])
    # node d is v's lower-right neighbour: the +120 degree bond from d ends at v
    d = int(np.flatnonzero((lat.direction == 2) & (lat.bonds[:, 1] == v))[0])
    d = int(lat.bonds[d, 0])
    tri = [bond(v, 0), bond(d, 1), bond(d, 2)]
    assert lat.bonds[bond(d, 1), 1] == a
    active = fib.copy()
    active[tri] = True
    trips = lat.triplets()[0] if use_triplets else None
    out, rep = prune(N, lat.bonds, lat.images, active, trips)
    assert np.array_equal(out, fib) and rep.hinged == 3


@pytest.mark.parametrize("seed", range(6))
def test_edge_blocks_match_networkx(seed):
    """The fast biconnected-component finder partitions edges exactly like networkx."""
    from quasistatic.pruning import edge_blocks, edge_blocks_nx

    lat, raw = _raw_diluted(10, 2.6 + 0.3 * seed, seed)
    e = lat.bonds[raw]
    a, b = edge_blocks(lat.n_nodes, e), edge_blocks_nx(lat.n_nodes, e)
    assert np.all(a >= 0)
    # same partition: the label maps are one-to-one
    pairs = set(zip(a.tolist(), b.tolist()))
    assert len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))
