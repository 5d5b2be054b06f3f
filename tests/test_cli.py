"""The command line: relax, export, info, shear, and its error messages."""
import json
import subprocess
import sys

import numpy as np
import pytest

import quasistatic as qs


def cli(*args):
    return subprocess.run([sys.executable, "-m", "quasistatic.cli", *args],
                          capture_output=True, text=True)


def test_relax_json_and_save(tmp_path):
    out, net_file = tmp_path / "obs.json", tmp_path / "net.h5"
    r = cli("relax", "--W", "8", "--z", "3.8", "--kappa", "1e-3", "--gamma", "0.1",
            "--json", str(out), "--save", str(net_file))
    assert r.returncode == 0, r.stderr
    obs = json.load(open(out))
    for k in ("sigma_xy", "sigma_xx", "H_stretch", "H_bend", "bend_fraction", "nonaffinity",
              "z", "n_bonds", "n_nodes", "fmax", "success"):
        assert k in obs
    assert obs["success"] and obs["fmax"] < 1e-10
    # the saved network gives the same observables when recomputed in the library
    net = qs.load_network(net_file)
    m = net.model()
    again = qs.observables(m, net.x.ravel(), net.lattice.X)
    assert again["sigma_xy"] == pytest.approx(obs["sigma_xy"], rel=1e-12)
    # and relaxing the loaded network again does no work
    r2 = cli("relax", "--load", str(net_file))
    assert r2.returncode == 0 and json.loads(r2.stdout)["nit"] == 0


def test_export_and_info(tmp_path):
    r = cli("export", "--W", "6", "--z", "4.0", "--lammps", str(tmp_path / "n"),
            "--h5", str(tmp_path / "n.h5"), "--relax", "--kappa", "1e-2")
    assert r.returncode == 0, r.stderr
    for ext in ("data", "in", "table"):
        assert (tmp_path / f"n.{ext}").exists()
    net = qs.load_network(tmp_path / "n.h5")  # --relax: the exported state is a minimum
    assert np.abs(net.model().gradient(net.x.ravel())).max() < 1e-10
    r = cli("info", str(tmp_path / "n.h5"))
    assert r.returncode == 0 and "lattice_active" in r.stdout


def test_shear_cli(tmp_path):
    out = tmp_path / "s.h5"
    r = cli("shear", "--W", "8", "--z", "3.8", "--kappa", "1e-4", "--gamma-min", "0.01",
            "--steps-per-decade", "3", "-o", str(out))
    assert r.returncode == 0, r.stderr
    rec = qs.io.read_shear(out)["records"]
    assert len(rec) >= 7 and np.all(np.isfinite(rec["K"]))
    assert (tmp_path / "s_figs" / "shear.png").exists()


def test_shear_cli_attrs_are_written_typed_and_checked_first(tmp_path):
    import h5py

    out = tmp_path / "a.h5"
    r = cli("shear", "--W", "8", "--z", "3.8", "--kappa", "1e-4", "--gamma-min", "0.1",
            "--gamma-max", "0.2", "--steps-per-decade", "3", "--no-plot", "-o", str(out),
            "--attr", "sample=A3", "--attr", "T=298.15", "--attr", "rep=2",
            "--attr", "pilot=true")
    assert r.returncode == 0, r.stderr
    with h5py.File(out, "r") as f:
        a = f.attrs
        assert a["sample"] == "A3" and a["T"] == 298.15 and a["rep"] == 2 and a["pilot"]
    for bad, msg in ((["--attr", "noequals"], "attr must be KEY=VALUE"),
                     (["--attr", "status=x"], "'status' is written by the protocol itself")):
        o = tmp_path / "bad.h5"
        r = cli("shear", "--W", "8", "--z", "3.8", "--no-plot", "-o", str(o), *bad)
        assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr
        assert not o.exists()


@pytest.mark.parametrize("args,name", [
    (["relax", "--W", "5"], "W must be"), (["relax", "--z", "7"], "z must"),
    (["relax", "--kappa", "-1"], "kappa must"), (["relax", "--gamma", "nan"], "gamma must"),
    (["sever", "--alpha0", "0"], "alpha0 must"), (["sever", "--z-min", "3.7"], "z_min must"),
    (["relax", "--ftol", "-1"], "ftol"),
    (["sever", "--c", "-50", "--event-ftol", "0.5"], "event_ftol must"),
    (["sever", "--c", "-50", "--no-event-check"], "event_check=0 applies"),
])
def test_bad_input_names_the_parameter(args, name):
    r = cli(*args)
    assert r.returncode == 2 and name in r.stderr and "Traceback" not in r.stderr


def test_help_for_every_command(capsys):
    # one command through the interpreter as a user types it, the others in this process
    # (a subprocess each cost ~1.4 s of imports)
    r = cli("sever", "--help")
    assert r.returncode == 0 and "usage" in r.stdout
    from quasistatic.cli import main

    for c in ("relax", "shear", "export", "plot", "sweep", "info"):
        with pytest.raises(SystemExit) as e:
            main([c, "--help"])
        assert e.value.code == 0 and "usage" in capsys.readouterr().out, c


def test_shear_cli_sigterm_keeps_the_steps_and_exits_143(tmp_path):
    import signal
    import time

    out = tmp_path / "s.h5"
    proc = subprocess.Popen([sys.executable, "-m", "quasistatic.cli", "shear", "--W", "32",
                             "--z", "3.6", "--kappa", "1e-4", "--gamma-min", "0.001",
                             "--steps-per-decade", "10", "--no-plot", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not out.exists() and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.05)  # the first checkpoint: one step done
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err and "stopped by SIGTERM after strain" in err
    d = qs.io.read_shear(out)
    assert d["params"]["status"].startswith("interrupted: SIGTERM after strain")
    n = len(d["records"])
    assert 1 <= n < 31 and f"holds its {n} steps" in err  # 30 steps in all
    assert not list(tmp_path.glob("*.lock")) and not list(tmp_path.glob("*.tmp"))
    # the command it prints continues the protocol after its last step
    import shlex

    cont = [ln for ln in err.splitlines() if ln.startswith("continue with: ")]
    assert len(cont) == 1, err
    argv = shlex.split(cont[0][len("continue with: "):])
    assert argv[0] == "quasistatic" and argv[-1] == "--resume"
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", *argv[1:], "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d2 = qs.io.read_shear(out)
    assert d2["params"]["status"] == "finished" and len(d2["records"]) > n
    g = d2["records"]["gamma"]
    assert np.all(np.diff(g) > 0) and g[-1] == 1.0
    assert np.array_equal(d2["records"][:n], d["records"])  # the rows kept, unchanged
