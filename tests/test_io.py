"""HDF5 exchange and LAMMPS export of networks."""
import h5py
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.io import export_lammps, load_network, save_network
from quasistatic.energy import EnergyModel
from quasistatic.lattice import Box


def test_network_round_trip(tmp_path):
    net = qs.make_network(10, 3.5, kappa=1e-3, gamma=0.17, seed=4)
    net.x = net.x + 0.01 * np.random.default_rng(0).standard_normal(net.x.shape)
    p = tmp_path / "net.h5"
    save_network(p, net)
    back = load_network(p)
    assert np.array_equal(back.active, net.active)
    assert np.array_equal(back.x, net.x)
    assert (back.gamma, back.kappa, back.mu) == (net.gamma, net.kappa, net.mu)
    assert back.model().energy(back.x.ravel()) == net.model().energy(net.x.ravel())


def test_stored_arrays_alone_reproduce_the_energy(tmp_path):
    """Another code, given only the documented datasets, computes the same energy."""
    net = qs.make_network(8, 3.8, kappa=0.1, gamma=0.3, seed=2)
    net.x = net.x + 0.02 * np.random.default_rng(1).standard_normal(net.x.shape)
    p = tmp_path / "net.h5"
    save_network(p, net)
    with h5py.File(p) as f:
        h = f["box"][()]
        x = f["positions"][()]
        b, img, l0 = f["bonds"][()], f["images"][()], f["rest_lengths"][()]
        t, timg = f["triplets"][()], f["triplet_images"][()]
        lbar, phi0, kappa = f["triplet_lbar"][()], f["triplet_phi0"][()], f.attrs["kappa"]
    d = x[b[:, 1]] - x[b[:, 0]] + img @ h.T
    l = np.linalg.norm(d, axis=1)
    Es = 0.5 * np.sum((l - l0) ** 2 / l0)
    e1 = x[t[:, 1]] - x[t[:, 0]] + timg[:, 0] @ h.T
    e2 = x[t[:, 2]] - x[t[:, 1]] + timg[:, 1] @ h.T
    cos = np.sum(e1 * e2, 1) / np.linalg.norm(e1, axis=1) / np.linalg.norm(e2, axis=1)
    theta = np.arccos(np.clip(cos, -1, 1))  # the unsigned angle suffices for the energy
    Eb = 0.5 * kappa * np.sum((theta - np.abs(phi0)) ** 2 / lbar)
    es, eb = net.model().energy_parts(net.x.ravel())
    assert Es == pytest.approx(es, rel=1e-12) and Eb == pytest.approx(eb, rel=1e-9)


def test_load_rejects_foreign_file(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not a quasistatic network"):
        load_network(p)


def test_lammps_export(tmp_path):
    net = qs.make_network(6, 4.0, kappa=1e-2, gamma=0.1, seed=0)
    data, inp, table = export_lammps(net, str(tmp_path / "net"))
    text = open(data).read()
    m = net.model()
    assert f"{m.used.sum()} atoms" in text and f"{len(m.bonds)} bonds" in text
    # angle="exact": every triplet twice, harmonic (energy) + tabulated force correction
    assert f"{2 * len(m.triplets)} angles" in text and open(table).read().count("QS_BEND") == 1
    assert "xy xz yz" in text and "read_data net.data" in open(inp).read()
    # atoms are wrapped into the cell; unwrapping with the image flags gives x back
    atoms = text.split("Atoms # angle\n\n")[1].split("\n\n")[0].splitlines()
    arr = np.array([[float(v) for v in a.split()] for a in atoms])
    h = m.box.h
    unwrapped = arr[:, 3:5] + arr[:, 6:8] @ h.T
    assert np.allclose(unwrapped, net.x[m.used], atol=1e-12)


def test_run_file_columns_carry_units_and_one_record_name(tmp_path):
    import json

    import h5py

    from quasistatic.io import read_run
    from quasistatic.records import COLUMNS, RECORD_DTYPE

    out = tmp_path / "r.h5"
    res = qs.sever(W=8, z0=4.2, z_min=3.6, gamma=0.1, kappa=1e-3, c=-5.0, seed=2, out=out,
                   progress=False)
    run = read_run(out)
    assert run["records"] is run["events"]
    assert np.array_equal(run["records"]["z"], res.records["z"])
    with h5py.File(out, "r") as f:
        units = json.loads(f["events"].attrs["units"])
        desc = json.loads(f["events"].attrs["column_descriptions"])
    assert set(units) == set(RECORD_DTYPE.names) == set(desc)
    assert units["t"] == "1/alpha0" and units["sigma_xy"] == dict(
        (c[0], c[2]) for c in COLUMNS)["sigma_xy"] != ""
