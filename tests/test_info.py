"""``quasistatic info``: a summary of what a file holds, as text and as JSON."""
import json
import subprocess
import sys

import numpy as np

import quasistatic as qs
from quasistatic.info import describe


def cli(*args):
    return subprocess.run([sys.executable, "-m", "quasistatic.cli", *args],
                          capture_output=True, text=True)


def test_info_of_a_severing_run(tmp_path):
    out = tmp_path / "run.h5"
    res = qs.sever(W=8, z0=4.0, gamma=0.2, kappa=1e-4, c=-20.0, z_min=0.1, seed=4,
                   out=str(out), progress=False)
    d = describe(out)
    s = d["summary"]
    rec = res.records
    assert d["format"] == "quasistatic.sever" and s["status"] == "finished"
    assert s["stop_reason"] == res.stop_reason and s["rows"] == len(rec)
    assert s["relaxed_rows"] == int(np.sum(rec["relaxed"] == 1))
    assert s["parameters"]["W"] == 8 and s["parameters"]["c"] == -20.0
    collapsed = bool(np.any(rec["n_bonds"] == 0))
    assert s["collapsed"] is collapsed
    live = rec[rec["n_bonds"] > 0]
    assert s["z_range"] == [float(live["z"].max()), float(live["z"].min())]
    assert "events" in d["datasets"] and "sigma_xy" in d["datasets"]["events"]["dtype"]
    r = cli("info", "--json", str(out))
    assert r.returncode == 0, r.stderr
    j = json.loads(r.stdout)  # valid JSON: NaN is written as null
    assert j["summary"]["rows"] == len(rec)
    assert "NaN" not in r.stdout
    t = cli("info", str(out))
    assert t.returncode == 0 and "stop_reason" in t.stdout and "relaxed_rows" in t.stdout
    # the versions the numbers were computed with, as this process has them
    import scipy

    env = json.loads(d["attrs"]["environment"])
    assert env["numpy"] == np.__version__ and env["scipy"] == scipy.__version__
    assert f"numpy {np.__version__}" in t.stdout


def test_info_of_a_network(tmp_path):
    p = tmp_path / "net.h5"
    net = qs.make_network(6, 4.0, seed=0)
    qs.save_network(p, net)
    s = describe(p)["summary"]
    assert s["W"] == 6 and s["n_bonds"] == net.n_bonds and s["z"] == net.z


def test_reprs_are_short_summaries():
    net = qs.make_network(8, 3.8, kappa=1e-4, gamma=0.1, seed=0)
    r = repr(net)
    assert r.startswith("Network(W=8,") and f"n_bonds={net.n_bonds}" in r and len(r) < 200
    res = qs.sever(W=8, z0=4.0, gamma=0.2, kappa=1e-4, c=0.0, z_min=3.7, progress=False)
    r = repr(res)
    assert f"{len(res.records) - 1} events" in r and res.stop_reason in r and len(r) < 300
    from quasistatic.shear import shear

    r = repr(shear(net.copy(), [0.01, 0.02]))
    assert r.startswith("ShearResult(2 steps") and len(r) < 300


def test_network_and_shear_files_carry_units_and_descriptions(tmp_path):
    import h5py

    from quasistatic.shear import SHEAR_DTYPE, shear

    net = qs.make_network(8, 3.8, kappa=1e-4, seed=0)
    qs.save_network(tmp_path / "n.h5", net)
    with h5py.File(tmp_path / "n.h5") as f:
        for name, ds in f.items():
            assert ds.attrs["units"] and ds.attrs["description"], name
        assert f["tensions"].attrs["units"] == "mu" and f["positions"].attrs["units"] == "l0"
    shear(net.copy(), [0.01, 0.02], out=str(tmp_path / "s.h5"))
    with h5py.File(tmp_path / "s.h5") as f:
        units = json.loads(f["records"].attrs["units"])
        desc = json.loads(f["records"].attrs["column_descriptions"])
    assert set(units) == set(desc) == set(SHEAR_DTYPE.names)
    assert units["K"] == "mu/l0" and units["sigma_xy"] == "mu/l0"
