"""The LAMMPS export, checked against LAMMPS itself (skipped when LAMMPS is not installed).

LAMMPS's numbers are an independent implementation of the same energy: its own harmonic
bond and angle styles, its virial and its minimum-image bond vectors.  The comparison is
made at the package's minimum, where the floor LAMMPS puts on sin(theta) matters most
(forces there are zero, so any force LAMMPS reports is its error).
"""
import os
import re

import numpy as np
import pytest

import quasistatic as qs
from quasistatic.energy import turning_angle
from quasistatic.lammps import (LAMMPS_SIN_FLOOR, TABLE_POINTS, correction_table,
                                export_lammps, lammps_evaluate, open_lammps)
from quasistatic.solvers import relax

try:
    open_lammps().close()
    HAVE_LAMMPS = True
except ImportError:
    HAVE_LAMMPS = False
needs_lammps = pytest.mark.skipif(not HAVE_LAMMPS,
                                  reason="LAMMPS not installed (pip install quasistatic[lammps])")


def relaxed(W, z, kappa, gamma, seed):
    net = qs.make_network(W, z, kappa=kappa, gamma=gamma, seed=seed)
    m = net.model()
    r = relax(m, net.x.ravel(), ftol=1e-12)
    assert r.success
    net.x = r.x.reshape(-1, 2)
    return net


@pytest.fixture(scope="module")
def near_straight():
    """A minimum with triplets bent by less than asin(1e-3) (where LAMMPS floors sin)."""
    net = relaxed(16, 4.4, 1e-2, 0.05, 1)
    phi = np.abs(turning_angle(*net.model().triplet_vectors(net.x.ravel())))
    assert np.sum((phi > 1e-6) & (phi < LAMMPS_SIN_FLOOR)) >= 3  # the case under test
    return net


def package_numbers(net):
    m = net.model()
    x = net.x.ravel()
    es, eb = m.energy_parts(x)
    return dict(H_stretch=es, H_bend=eb, sigma=qs.stress_tensor(m, x),
                forces=-m.gradient(x).reshape(-1, 2)[m.used], positions=net.x[m.used])


def test_correction_cancels_the_sin_floor():
    """Emulate LAMMPS's angle force law a = -dE/dtheta / max(sin, 0.001) with linear
    interpolation of the table, on angles between the nodes: harmonic + correction must
    give the exact a = 2K(pi - theta)/sin(theta) (no LAMMPS needed)."""
    K = 0.37
    tab = correction_table(K)
    assert tab.shape == (TABLE_POINTS, 3) and np.all(tab[:, 1] == 0)
    node = np.radians(tab[:, 0])
    mdu_node = tab[:, 2] * 180 / np.pi  # per radian
    rng = np.random.default_rng(0)
    u = np.concatenate([10 ** rng.uniform(-7, -1, 2000), [1e-3, 0.999e-3, 1.001e-3]])
    theta = np.pi - u
    s = np.sin(theta)
    mdu = 2 * K * u + np.interp(theta, node, mdu_node)
    a = mdu / np.maximum(s, LAMMPS_SIN_FLOOR)
    exact = 2 * K * u / s
    # 2K * 2.5e-9 rad in the bin of the kink at asin(1e-3), rounding elsewhere
    assert np.max(np.abs(a - exact) * s) < 2 * K * 3e-9
    stock = 2 * K * u / np.maximum(s, LAMMPS_SIN_FLOOR)
    assert np.max(np.abs(stock - exact) * s) > 2 * K * 1e-4  # the error being corrected


def test_export_files_are_consistent(tmp_path, near_straight):
    net = near_straight
    f = export_lammps(net, tmp_path / "n")
    m = net.model()
    text = open(f.data).read()
    T = len(m.triplets)
    assert f"{m.used.sum()} atoms" in text and f"{2 * T} angles" in text
    script = open(f.input).read()
    # the styles must come before read_data (LAMMPS rejects coefficients without a style)
    assert script.index("bond_style") < script.index("read_data")
    assert script.index("angle_style") < script.index("read_data")
    assert "timestep" in script and "box tilt" not in script  # small tilt: not needed
    big = qs.make_network(6, 4.0, kappa=1e-2, gamma=0.7, seed=0)  # xy > Lx/2
    s_big = open(export_lammps(big, tmp_path / "b").input).read()
    assert s_big.index("box tilt large") < s_big.index("read_data")
    h = export_lammps(net, tmp_path / "h", angle="harmonic")
    assert h.table is None and f"{T} angles" in open(h.data).read()


@pytest.mark.parametrize("kw,match", [
    (dict(angle="cosine"), "angle must"), (dict(minimize="sd"), "minimize must"),
    (dict(ftol=0.0), "ftol must"), (dict(timestep=-1.0), "timestep must")])
def test_export_rejects_bad_options(tmp_path, kw, match):
    net = qs.make_network(6, 4.0, kappa=1e-2, seed=0)
    with pytest.raises(ValueError, match=match):
        export_lammps(net, tmp_path / "n", **kw)


def test_export_rejects_empty_network(tmp_path):
    net = qs.make_network(6, 4.0, seed=0)
    net.active[:] = False
    with pytest.raises(ValueError, match="no bonds"):
        export_lammps(net, tmp_path / "n")


@needs_lammps
@pytest.mark.parametrize("angle", ["exact", "harmonic"])
def test_lammps_reproduces_the_minimum(tmp_path, near_straight, angle):
    net = near_straight
    ref = package_numbers(net)
    out = lammps_evaluate(export_lammps(net, tmp_path / angle, angle=angle))
    assert np.allclose(out["positions"], ref["positions"], rtol=0, atol=1e-12)
    assert out["H_stretch"] == pytest.approx(ref["H_stretch"], rel=1e-10, abs=1e-14)
    assert out["H_bend"] == pytest.approx(ref["H_bend"], rel=1e-10, abs=1e-14)
    dsig = np.max(np.abs(out["sigma"] - ref["sigma"])) / np.abs(ref["sigma"]).max()
    err = np.max(np.abs(out["forces"] - ref["forces"]))
    if angle == "exact":
        assert dsig < 1e-10 and err < 1e-10
    else:  # the stock style's documented error: present, and within its bound (a node
        # has up to 3 triplets centred on it and 6 ending on it, each off by <= 1e-3 K)
        K = net.kappa / 2
        assert 1e-8 < err < 9 * 1e-3 * K and dsig < 1e-6


@needs_lammps
def test_lammps_large_tilt_and_no_bending(tmp_path):
    """gamma = 0.7 puts xy beyond Lx/2; kappa = 0 writes no angles at all."""
    for kappa in (1e-2, 0.0):
        net = relaxed(8, 4.2, kappa, 0.7, 2)
        ref = package_numbers(net)
        out = lammps_evaluate(export_lammps(net, tmp_path / f"k{kappa}"))
        assert out["H_stretch"] + out["H_bend"] == pytest.approx(
            ref["H_stretch"] + ref["H_bend"], rel=1e-10)
        assert np.max(np.abs(out["sigma"] - ref["sigma"])) < 1e-10 * np.abs(ref["sigma"]).max()
        assert np.max(np.abs(out["forces"] - ref["forces"])) < 1e-10


@needs_lammps
def test_lammps_minimizer_finds_the_package_minimum(tmp_path):
    """The script's own minimize, from the affine state, ends at the package's minimum."""
    net = qs.make_network(12, 3.8, kappa=1e-3, gamma=0.2, seed=1)
    ref = package_numbers(relaxed(12, 3.8, 1e-3, 0.2, 1))
    out = lammps_evaluate(export_lammps(net, tmp_path / "aff", ftol=1e-11), minimize=True)
    assert out["fmax"] < 1e-11
    H = ref["H_stretch"] + ref["H_bend"]
    assert out["H"] == pytest.approx(H, rel=1e-10)
    assert out["sigma"][0, 1] == pytest.approx(ref["sigma"][0, 1], rel=1e-7)


def lammps_executables():
    """Every ``lmp`` found: on PATH, the Debian package's, the lammps wheel's in this env."""
    import shutil
    import sys

    cands = [shutil.which("lmp"), "/usr/bin/lmp", os.path.join(sys.prefix, "bin", "lmp")]
    seen, out = set(), []
    for c in cands:
        if c and os.path.exists(c) and os.path.realpath(c) not in seen:
            seen.add(os.path.realpath(c))
            out.append(c)
    return out


def run_lmp(exe, files):
    """``lmp -in PREFIX.in`` as a user runs it: the printed quasistatic-check lines."""
    import subprocess

    r = subprocess.run([exe, "-in", os.path.basename(files.input), "-log", "none"],
                       cwd=os.path.dirname(os.path.abspath(files.input)), capture_output=True,
                       text=True, timeout=300)
    if r.returncode != 0 and "error while loading shared libraries" in r.stderr:
        pytest.skip(f"{exe} cannot start here: {r.stderr.strip()[:100]}")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    res = {}
    for line in r.stdout.splitlines():
        if line.startswith("quasistatic-check"):
            tag = line.split(":")[0].split()[1]
            vals = dict(re.findall(r"(\w+) = (\S+)", line))
            res[tag] = {k: float(v) for k, v in vals.items()}
    return res


@pytest.mark.skipif(not lammps_executables(), reason="no lmp executable")
@pytest.mark.parametrize("exe", lammps_executables() or ["none"])
def test_the_script_runs_as_written(tmp_path, exe):
    """The exported files, run by `lmp -in` of every LAMMPS installed (versions before and
    after 22Dec2022: box tilt), print the package's numbers at its minimum."""
    net = relaxed(8, 4.2, 1e-2, 0.7, 2)  # xy > Lx/2
    ref = package_numbers(net)
    files = export_lammps(net, tmp_path / "n", minimize="cg")
    out = run_lmp(exe, files)
    for tag in ("exported", "minimized"):
        o = out[tag]
        assert o["H_stretch"] == pytest.approx(ref["H_stretch"], rel=1e-10)
        assert o["H_bend"] == pytest.approx(ref["H_bend"], rel=1e-10)
        assert o["sigma_xy"] == pytest.approx(ref["sigma"][0, 1], rel=1e-10)
        assert o["sigma_xx"] == pytest.approx(ref["sigma"][0, 0], rel=1e-10)
        assert o["fmax"] < 1e-10  # LAMMPS's largest force component at the minimum


@needs_lammps
def test_export_check_command(tmp_path, capsys):
    from quasistatic.cli import main

    args = ["export", "--W", "16", "--z", "4.4", "--kappa", "1e-2", "--gamma", "0.05",
            "--seed", "1", "--relax", "--check", "--lammps"]
    assert main(args + [str(tmp_path / "e")]) == 0
    assert "agree to 1e-10" in capsys.readouterr().out
    # the stock style's force error is caught
    assert main(args + [str(tmp_path / "h"), "--angle", "harmonic"]) == 1
    assert "DIFFER" in capsys.readouterr().out
