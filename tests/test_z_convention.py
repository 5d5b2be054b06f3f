"""The z-counting convention of network generation (issue 11): what it changes, that it is
recorded everywhere and read back, and that bad values are refused by name.

The checks recount z independently (networkx degrees over a MultiGraph built from the bond
list) on the diluted network rebuilt from the same seed, before and after pruning.
"""
import os
import sys

import h5py
import networkx as nx
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.io import load_network, read_shear, save_network, write_shear
from quasistatic.network import Z_CONVENTIONS, cut_fibers, diluted_connectivity
from quasistatic.pruning import prune
from quasistatic.severing import SeverParams, sever
from quasistatic.shear import run_shear_protocol


def _z_networkx(lat, active):
    """2B/N over nodes with at least one bond, counted by networkx from the bond list."""
    G = nx.MultiGraph()
    for k in np.flatnonzero(active):
        i, j = lat.bonds[k]
        G.add_edge(int(i), int(j), key=int(k))
    n = sum(1 for _, d in G.degree() if d > 0)
    return 2.0 * G.number_of_edges() / n if n else 0.0, G


def _rebuild_diluted(W, seed, k):
    """The diluted (unpruned) mask after the fiber cuts and the first k random removals,
    drawn with the same Generator calls as make_network."""
    lat = qs.triangular_lattice(W)
    rng = np.random.default_rng(seed)
    active = np.ones(lat.n_bonds, bool)
    active[cut_fibers(lat, rng)] = False
    order = rng.permutation(np.flatnonzero(active))
    before = active.copy()
    active[order[:k]] = False
    return lat, before, order, active


def test_diluted_connectivity_matches_a_recount_after_every_removal():
    lat, start, order, _ = _rebuild_diluted(6, 11, 0)
    zs = diluted_connectivity(lat.bonds, start, order, lat.n_nodes)
    assert len(zs) == len(order) + 1
    a = start.copy()
    for k in range(len(order) + 1):
        if k:
            a[order[k - 1]] = False
        assert zs[k] == pytest.approx(_z_networkx(lat, a)[0], abs=1e-12), k
    assert zs[-1] == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("z", [3.0, 3.3, 3.6])
def test_diluted_convention_meets_the_target_before_pruning(seed, z):
    W = 16
    net = qs.make_network(W, z, seed=seed, z_convention="diluted")
    k = net.info["n_removed_random"]
    lat, _, _, diluted = _rebuild_diluted(W, seed, k)
    z_dil, _ = _z_networkx(lat, diluted)
    # the target is met on the diluted network, at the first removal that reaches it
    assert z_dil <= z
    assert _z_networkx(*_rebuild_diluted(W, seed, k - 1)[::3])[0] > z
    assert net.info["z_diluted"] == pytest.approx(z_dil, abs=1e-12)
    # ... and pruned afterwards: a subset, no dangling end left, z recounted above target
    assert not np.any(net.active & ~diluted)
    assert np.array_equal(net.active, prune(lat.n_nodes, lat.bonds, lat.images, diluted)[0])
    z_pr, G = _z_networkx(lat, net.active)
    assert min(d for _, d in G.degree() if d > 0) >= 2
    assert net.z == pytest.approx(z_pr, abs=1e-12) == net.info["z_pruned"]
    assert z_pr > z  # pruning raises the count (about +0.1 here)
    assert net.info["z_convention"] == "diluted" and net.info["z_target"] == z


@pytest.mark.parametrize("seed", [0, 1])
def test_pruned_convention_meets_the_target_after_pruning(seed):
    W, z = 16, 3.3
    net = qs.make_network(W, z, seed=seed)  # the default
    assert net.info["z_convention"] == "pruned"
    k = net.info["n_removed_random"]
    lat, _, _, diluted = _rebuild_diluted(W, seed, k)
    z_pr, G = _z_networkx(lat, net.active)
    assert z_pr <= z and net.z == pytest.approx(z_pr, abs=1e-12)
    assert min(d for _, d in G.degree() if d > 0) >= 2
    # the diluted count at the stop lies below the target: the two conventions differ
    assert net.info["z_diluted"] == pytest.approx(_z_networkx(lat, diluted)[0], abs=1e-12)
    assert net.info["z_diluted"] < z - 0.05
    # same seed, other convention: fewer removals, a denser simulated network
    lit = qs.make_network(W, z, seed=seed, z_convention="diluted")
    assert lit.info["n_removed_random"] < k
    assert lit.z > net.z


def test_convention_is_recorded_and_read_back(tmp_path):
    net = qs.make_network(8, 3.4, kappa=1e-4, seed=3, z_convention="diluted")
    path = tmp_path / "net.h5"
    save_network(path, net)
    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
    assert a["z_convention"] == "diluted" and a["z_target"] == 3.4
    assert a["z"] == pytest.approx(net.z) and a["z_diluted"] == net.info["z_diluted"]
    back = load_network(path)
    for k in ("z_convention", "z_target", "z_diluted", "z_pruned"):
        assert back.info[k] == net.info[k]
    # a network not made by make_network says so
    bare = qs.Network(net.lattice, net.active)
    save_network(path, bare)
    with h5py.File(path, "r") as f:
        assert f.attrs["z_convention"] == "unknown" and np.isnan(f.attrs["z_target"])


def test_sever_and_shear_records_carry_the_convention(tmp_path):
    out = tmp_path / "run.h5"
    small = dict(W=8, z0=3.6, gamma=0.2, kappa=1e-3, z_min=3.3, seed=1, max_events=3)
    res = sever(**small, out=out, z_convention="diluted")
    with h5py.File(out, "r") as f:
        assert f.attrs["z_convention"] == "diluted" and f.attrs["z0"] == 3.6
        g = f["network0"].attrs
        assert g["z_convention"] == "diluted" and g["z_target"] == 3.6
        assert g["z_diluted"] <= 3.6 < g["z"]
        # the records count z on the simulated network
        assert f["events"]["z"][0] == pytest.approx(g["z"])
    assert res.records["z"][0] > 3.6
    # a resume takes the stored convention, and one under another convention is refused
    with pytest.raises(ValueError, match="z_convention"):
        sever(**small, out=out, resume=True, z_convention="pruned")
    sh = tmp_path / "shear.h5"
    run_shear_protocol(dict(W=8, z0=3.6, kappa=1e-4, seed=0, gamma_min=0.01, gamma_max=0.02,
                            steps_per_decade=2, z_convention="diluted"), sh)
    p = read_shear(sh)["params"]
    assert p["z_convention"] == "diluted" and p["z_target"] == 3.6 and p["z"] > 3.6


@pytest.mark.parametrize("bad", ["literature", "", None, 3])
def test_bad_convention_refused_naming_the_parameter(bad):
    with pytest.raises(ValueError, match=r"z_convention must be one of pruned, diluted"):
        qs.make_network(8, 3.3, z_convention=bad)
    with pytest.raises(ValueError, match="z_convention"):
        SeverParams(z_convention=bad).validate()


def test_bad_convention_refused_by_sweep_and_cli(tmp_path, capsys):
    from quasistatic.cli import main
    from quasistatic.sweep import Sweep

    with pytest.raises(ValueError, match="z_convention"):
        Sweep(protocol="sever", seed=1, n_seeds=1, grid=dict(W=8, z0=3.6),
              options=dict(z_convention="post-pruned"))
    with pytest.raises(SystemExit):
        main(["relax", "--W", "8", "--z-convention", "post-pruned"])
    assert "--z-convention" in capsys.readouterr().err
    assert Z_CONVENTIONS == ("pruned", "diluted")


def test_phase_boundary_sample_records_both_connectivities(tmp_path):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "validation"))
    import phase_boundary as pb

    r = pb.sample((8, 0.0, 3.6, 0, 1e-2, 2.0, 4, "diluted"))
    assert "error" not in r, r.get("error")
    assert r["z_convention"] == "diluted" and r["z_target"] == 3.6
    assert r["z_diluted"] <= 3.6 < r["z"]
    with pytest.raises(ValueError, match="z_convention"):
        pb._check_convention([r], "pruned", "samples")


def test_phase_boundary_smoke_under_the_literature_convention(tmp_path):
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "validation"))
    import csv

    import phase_boundary as pb

    assert pb.main(["--smoke", "--z-convention", "diluted", "--out", str(tmp_path),
                    "--workers", "1"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "phase_boundary.csv")))
    assert {r["z_convention"] for r in rows} == {"diluted"}
    assert all(float(r["z_diluted"]) <= float(r["z_target"]) < float(r["z"]) for r in rows)
    assert (tmp_path / "gamma_c_literature.png").stat().st_size > 1000
    # one study, one convention; the samples file lets a killed study resume
    with pytest.raises(ValueError, match="z_convention"):
        pb.main(["--smoke", "--out", str(tmp_path), "--workers", "1", "--resume"])
    n = len(open(tmp_path / "phase_boundary_samples.jsonl").readlines())
    assert pb.main(["--smoke", "--z-convention", "diluted", "--out", str(tmp_path),
                    "--workers", "1", "--resume"]) == 0
    assert len(open(tmp_path / "phase_boundary_samples.jsonl").readlines()) == n


def test_sweep_option_reaches_the_run_file(tmp_path):
    from quasistatic.sweep import Sweep, run_sweep

    sw = Sweep(protocol="sever", seed=1, n_seeds=1,
               grid=dict(W=8, z0=3.7, gamma=0.2, kappa=1e-3),
               options=dict(z_convention="diluted", z_min=3.4, max_events=3))
    run_sweep(sw, tmp_path, workers=1, verbose=False)
    (f,) = [p for p in tmp_path.glob("W=8_*.h5")]
    with h5py.File(f, "r") as h:
        assert h.attrs["z_convention"] == "diluted"
        assert h["network0"].attrs["z_target"] == 3.7 < h["network0"].attrs["z"]
