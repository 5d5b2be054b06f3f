"""General affine box (deformation gradient F): exact derivatives, the simple-shear special
case bit for bit, the analytic moduli of the undiluted lattice, and the mode protocols."""
from __future__ import annotations

import numpy as np
import pytest

import quasistatic as qs
from quasistatic.deformation import (MODE_NORM, MODES, check_strain, deformation_gradient,
                                     mode_response, mode_stress, path_derivatives,
                                     relax_transverse, strain_response)
from quasistatic.lattice import Box, check_deformation
from quasistatic.shear import MODE_DTYPE, deform, shear
from quasistatic.solvers import relax

SQ3 = np.sqrt(3.0)


def perturbed(net, amp=0.05, seed=0):
    rng = np.random.default_rng(seed)
    return net.x.ravel() + amp * rng.standard_normal(net.x.size)


def general_net(F, kappa=1e-2, seed=1, W=8, z=3.8):
    net = qs.make_network(W, z, kappa=kappa, seed=seed)
    net.set_deformation(F)
    return net


# ---------------------------------------------------------------------------------------
# the box
# ---------------------------------------------------------------------------------------
def test_box_h_is_F_h0_and_area():
    F = np.array([[1.1, 0.2], [-0.05, 0.9]])
    b = Box(4.0, 3.0, F=F)
    assert np.allclose(b.h, F @ np.diag([4.0, 3.0]), rtol=0, atol=0)
    assert b.area == pytest.approx(12.0 * np.linalg.det(F), rel=1e-15)
    assert b.area0 == 12.0 and b.gamma == 0.2 and b.general
    assert b.with_gamma(0.3).F_matrix[0, 1] == 0.3


@pytest.mark.parametrize("gamma", [0.0, 0.137, -0.4, 2.5])
def test_general_box_at_simple_shear_is_bit_identical(gamma):
    """The general path (F = [[1, gamma], [0, 1]]) gives the shear path's numbers exactly."""
    net = qs.make_network(8, 3.8, kappa=1e-2, gamma=gamma, seed=3)
    gen = net.copy()
    gen.set_deformation(np.array([[1.0, gamma], [0.0, 1.0]]), affine=False)
    assert gen.box.general and not net.box.general
    assert np.array_equal(gen.box.h, net.box.h)
    assert gen.box.area == net.box.area
    m, mg = net.model(), gen.model()
    x = perturbed(net)
    assert np.array_equal(m.shift, mg.shift) and np.array_equal(m.trip_shift, mg.trip_shift)
    assert np.array_equal(m.dshift, mg.dshift)
    assert m.energy(x) == mg.energy(x)
    assert np.array_equal(m.gradient(x), mg.gradient(x))
    assert (m.hessian(x) != mg.hessian(x)).nnz == 0
    assert np.array_equal(m.mixed_gradient_gamma(x), mg.mixed_gradient_gamma(x))
    assert m.d2H_dgamma2(x) == mg.d2H_dgamma2(x)
    assert np.array_equal(m.virial(x), mg.virial(x))
    # the affine state of the general box is the Lees-Edwards one
    assert np.array_equal(gen.box.affine(net.lattice.X), net.box.affine(net.lattice.X))


def test_deform_shear_reproduces_shear_bit_for_bit():
    net = qs.make_network(8, 3.8, kappa=1e-3, seed=4)
    g = np.geomspace(1e-3, 0.2, 5)
    a = shear(net, g, refine=False)
    b = deform(net, "shear", g, refine=False)
    assert np.array_equal(a.network.x, b.network.x)
    for k in ("sigma_xx", "sigma_xy", "sigma_yy", "H_stretch", "H_bend", "fmax"):
        assert np.array_equal(a.records[k], b.records[k]), k
    # fixed-node dH/dgamma against the virial: equal up to the forces ftol leaves
    np.testing.assert_allclose(b.records["sigma_mode"], a.records["sigma_xy"], rtol=1e-6,
                               atol=1e-11)
    np.testing.assert_allclose(b.records["modulus"], a.records["K"], rtol=1e-9)
    np.testing.assert_allclose(b.records["nonaffinity"], a.records["nonaffinity"], rtol=1e-9)
    np.testing.assert_allclose(b.records["diff_nonaffinity"], a.records["diff_nonaffinity"],
                               rtol=1e-6)


# ---------------------------------------------------------------------------------------
# exact derivatives in F, against finite differences
# ---------------------------------------------------------------------------------------
F_TEST = np.array([[1.05, 0.1], [0.02, 0.97]])


@pytest.mark.parametrize("kappa", [0.0, 1e-2])
def test_dH_dF_against_finite_differences(kappa):
    net = general_net(F_TEST, kappa=kappa)
    m = net.model()
    x = perturbed(net)
    P, D, Xi = m.dH_dF(x), m.d2H_dF2(x), m.mixed_gradient_F(x)
    h = 1e-6
    for k in range(4):
        dF = np.zeros(4)
        dF[k] = h
        dF = dF.reshape(2, 2)
        mp, mm = m.with_box(m.box.with_F(F_TEST + dF)), m.with_box(m.box.with_F(F_TEST - dF))
        fd_e = (mp.energy(x) - mm.energy(x)) / (2 * h)
        assert P.ravel()[k] == pytest.approx(fd_e, rel=1e-7, abs=1e-9)
        fd_P = (mp.dH_dF(x) - mm.dH_dF(x)).ravel() / (2 * h)
        np.testing.assert_allclose(D[k], fd_P, rtol=1e-6, atol=1e-7 * np.abs(D).max())
        fd_g = (mp.gradient(x) - mm.gradient(x)) / (2 * h)
        np.testing.assert_allclose(Xi[k], fd_g, rtol=1e-6, atol=1e-7 * np.abs(Xi).max())
    assert np.abs(D - D.T).max() <= 1e-12 * np.abs(D).max()


def test_F_derivatives_xy_component_is_the_gamma_derivative():
    net = general_net(F_TEST)
    m = net.model()
    x = perturbed(net)
    assert m.dH_dF(x)[0, 1] == pytest.approx(m.dH_dgamma(x), rel=1e-13)
    assert m.d2H_dF2(x)[1, 1] == pytest.approx(m.d2H_dgamma2(x), rel=1e-13)
    assert np.array_equal(m.mixed_gradient_F(x)[1], m.mixed_gradient_gamma(x))


def test_virial_is_dH_dF_times_F_transposed_at_a_minimum():
    """Cauchy stress = (1/A) P F^T at force balance (the virial and the box derivative)."""
    net = general_net(F_TEST, kappa=1e-2)
    m = net.model()
    r = relax(m, net.x.ravel(), ftol=1e-12)
    assert r.success
    np.testing.assert_allclose(m.virial(r.x), m.dH_dF(r.x) @ F_TEST.T, rtol=1e-9,
                               atol=1e-11)


def test_path_derivatives_against_finite_differences():
    h = 1e-5
    for mode in MODES:
        for eps in (0.0, 0.13):
            d1, d2 = path_derivatives(mode, eps)
            Fp, F0, Fm = (deformation_gradient(mode, eps + s) for s in (h, 0.0, -h))
            if mode == "uniaxial":  # the transverse stretch is not part of the driven path
                Fp[1, 1] = Fm[1, 1] = F0[1, 1]
            np.testing.assert_allclose(d1, (Fp - Fm) / (2 * h), atol=1e-9)
            np.testing.assert_allclose(d2, (Fp - 2 * F0 + Fm) / h**2, atol=2e-5)
    assert np.linalg.det(deformation_gradient("pure", 0.37)) == pytest.approx(1.0, rel=1e-15)


# ---------------------------------------------------------------------------------------
# analytic limit: the undiluted central-force triangular lattice (docs/theory.md)
# ---------------------------------------------------------------------------------------
ANALYTIC = dict(shear=SQ3 / 4, pure=SQ3 / 4, bulk=SQ3 / 2, uniaxial=2 / SQ3)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("kappa", [0.0, 1e-2])
def test_undiluted_lattice_moduli(mode, kappa):
    """G = sqrt(3)/4, B = sqrt(3)/2, E = 4BG/(B+G) = 2/sqrt(3), nu = 1/3 (mu/l0 = 1)."""
    lat = qs.triangular_lattice(6)
    net = qs.Network(lat, np.ones(lat.n_bonds, bool), kappa=kappa)
    net.set_deformation(deformation_gradient(mode, 0.0))
    m = net.model()
    x = net.x.ravel()
    r = mode_response(m, x, mode, 0.0, lat.X)
    assert r["modulus"] == pytest.approx(ANALYTIC[mode], rel=1e-9)
    assert r["diff_nonaffinity"] < 1e-20  # affine
    if mode == "uniaxial":
        assert r["poisson"] == pytest.approx(1.0 / 3.0, rel=1e-9)
        B, G = SQ3 / 2, SQ3 / 4
        assert r["modulus"] == pytest.approx(4 * B * G / (B + G), rel=1e-9)
    # the full relaxed stiffness is isotropic: C_xxxx = 3 C_xxyy = 3 C_xyxy = 3 sqrt(3)/4
    C = strain_response(m, x, np.eye(4).reshape(4, 2, 2))[0] / m.box.area0
    c = SQ3 / 4
    expect = np.array([[3 * c, 0, 0, c], [0, c, c, 0], [0, c, c, 0], [c, 0, 0, 3 * c]])
    np.testing.assert_allclose(C, expect, atol=1e-9)


@pytest.mark.parametrize("eps", [1e-3, 0.05, 0.3])
def test_undiluted_bulk_affine_energy_and_stress(eps):
    """Every bond stretched to 1 + eps: H/A0 = sqrt(3) eps^2, s = 2 sqrt(3) eps and the
    Cauchy stress sigma_xx = sigma_yy = sqrt(3) eps / (1 + eps) (current area)."""
    lat = qs.triangular_lattice(6)
    net = qs.Network(lat, np.ones(lat.n_bonds, bool), kappa=1e-3)
    net.set_deformation(deformation_gradient("bulk", eps))
    m = net.model()
    x = net.x.ravel()
    assert np.abs(m.gradient(x)).max() < 1e-12
    assert m.energy(x) / m.box.area0 == pytest.approx(SQ3 * eps**2, rel=1e-12)
    assert mode_stress(m, x, "bulk", eps) == pytest.approx(2 * SQ3 * eps, rel=1e-12)
    sig = qs.stress.stress_tensor(m, x)
    np.testing.assert_allclose(np.diag(sig), SQ3 * eps / (1 + eps), rtol=1e-12)
    assert abs(sig[0, 1]) < 1e-14


# ---------------------------------------------------------------------------------------
# linear response of a diluted network against finite differences of relaxed stresses
# ---------------------------------------------------------------------------------------
def _relaxed(net, mode, eps):
    n = net.copy()
    if mode == "uniaxial":
        n.set_deformation(deformation_gradient(mode, eps, n.F_matrix[1, 1]))
        res, m, _, ok = relax_transverse(n, eps, lambda mm, x0: relax(mm, x0, ftol=1e-12),
                                         stol_rel=1e-12, stol_abs=1e-15)
        assert ok
    else:
        n.set_deformation(deformation_gradient(mode, eps))
        m = n.model()
        res = relax(m, n.x.ravel(), ftol=1e-12)
        assert res.success
        n.x = res.x.reshape(-1, 2)
    return n, m, res.x


@pytest.mark.parametrize("mode", MODES)
def test_mode_modulus_against_finite_differences(mode):
    net = qs.make_network(8, 3.9, kappa=1e-2, seed=11)
    eps, h = 0.05, 1e-4
    n0, m0, x0 = _relaxed(net, mode, eps)
    r = mode_response(m0, x0, mode, eps, net.lattice.X)
    sp = [mode_stress(*_relaxed(n0, mode, eps + s)[1:], mode, eps + s) for s in (h, -h)]
    fd = (sp[0] - sp[1]) / (2 * h) / MODE_NORM[mode]
    assert r["modulus"] == pytest.approx(fd, rel=2e-5)
    if mode == "uniaxial":
        lam = [_relaxed(n0, mode, eps + s)[0].F_matrix[1, 1] for s in (h, -h)]
        assert r["dlam"] == pytest.approx((lam[0] - lam[1]) / (2 * h), rel=2e-5)


# ---------------------------------------------------------------------------------------
# protocols, input checks, files
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", MODES)
def test_deform_smoke_and_file(mode, tmp_path):
    net = qs.make_network(8, 3.9, kappa=1e-3, seed=5)
    out = tmp_path / f"{mode}.h5"
    res = deform(net, mode, np.geomspace(1e-3, 0.1, 4), out=out)
    rec = res.records
    assert rec.dtype == MODE_DTYPE and np.all(rec["converged"] == 1)
    assert np.all(np.diff(rec["strain"]) > 0)
    assert np.all(rec["sigma_mode"] > 0)
    if mode == "uniaxial":
        assert np.all(np.abs(rec["sigma_yy"]) <= 1e-8 * np.abs(rec["sigma_xx"]) + 1e-12)
        assert np.all(rec["F_yy"] < 1)  # transverse contraction
    else:
        F = deformation_gradient(mode, rec["strain"][-1])
        assert rec["F_xx"][-1] == F[0, 0] and rec["F_yy"][-1] == F[1, 1]
    d = qs.io.read_shear(out)
    assert d["params"]["mode"] == mode
    np.testing.assert_array_equal(d["params"]["F"], res.network.F_matrix)
    assert d["records"].dtype == MODE_DTYPE


def test_general_network_round_trips_through_hdf5(tmp_path):
    net = general_net(F_TEST)
    qs.io.save_network(tmp_path / "n.h5", net)
    back = qs.io.load_network(tmp_path / "n.h5")
    np.testing.assert_array_equal(back.F, net.F)
    assert back.model().energy(net.x.ravel()) == net.model().energy(net.x.ravel())
    plain = qs.make_network(8, 3.8, seed=1)
    qs.io.save_network(tmp_path / "p.h5", plain)
    assert qs.io.load_network(tmp_path / "p.h5").F is None


def test_bad_deformation_input():
    with pytest.raises(ValueError, match="mode must be one of"):
        deformation_gradient("twist", 0.1)
    with pytest.raises(ValueError, match=r"strain of mode 'bulk' must .* \(-1, 100\]"):
        check_strain("bulk", -1.0)
    with pytest.raises(ValueError, match="strain of mode 'shear'"):
        check_strain("shear", float("nan"))
    with pytest.raises(ValueError, match="det F > 0"):
        check_deformation([[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(ValueError, match="2x2"):
        check_deformation([1.0, 0.0])
    net = qs.make_network(8, 3.8, seed=1)
    with pytest.raises(ValueError, match="mode must be one of"):
        deform(net, "twist", [0.1])
    with pytest.raises(ValueError, match="strictly increasing"):
        deform(net, "bulk", [0.1, 0.05])


# ---------------------------------------------------------------------------------------
# severing at fixed deformation, the CLI
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["bulk", "uniaxial"])
def test_sever_under_a_mode_records_mode_and_strain(mode, tmp_path):
    from quasistatic.severing import sever

    out = tmp_path / "run.h5"
    r = sever(W=8, z0=3.9, gamma=0.05, kappa=1e-4, c=-50, mode=mode, max_events=6, seed=2,
              out=out, checkpoint_every=3)
    rec = r.records
    assert np.all(rec["converged"] == 1)
    assert np.all(rec["sigma_mode"][rec["relaxed"] == 1] > 0)
    run = qs.io.read_run(out)
    assert run["params"]["mode"] == mode
    F0 = deformation_gradient(mode, 0.05)
    np.testing.assert_array_equal(run["params"]["F"], F0)
    if mode == "bulk":
        assert np.all(rec["F_yy"] == 1.05)
        # the mode stress at a relaxed state is (1/A0) tr(P)/...: compare with the virial
        s = (rec["sigma_xx"] + rec["sigma_yy"]) * 1.05  # (1/A0) tr P = (1 + eps) tr sigma
        np.testing.assert_allclose(rec["sigma_mode"], s, rtol=1e-7)
    else:
        assert np.all(rec["F_yy"] < 1)
        assert np.all(np.abs(rec["sigma_yy"]) <= 1e-8 * np.abs(rec["sigma_xx"]) + 1e-12)
    # resumed from the checkpoint at event 3: the same events, the same transverse stretch
    r2 = sever(W=8, z0=3.9, gamma=0.05, kappa=1e-4, c=-50, mode=mode, max_events=3, seed=2,
               out=tmp_path / "part.h5", checkpoint_every=3)
    assert len(r2.records) == 4
    r3 = sever(out=tmp_path / "part.h5", resume=True, max_events=6)
    np.testing.assert_array_equal(r3.records["severed"], rec["severed"])
    np.testing.assert_array_equal(r3.records["F_yy"], rec["F_yy"])
    np.testing.assert_array_equal(r3.records["sigma_mode"], rec["sigma_mode"])


def test_sever_mode_validation():
    from quasistatic.severing import SeverParams

    with pytest.raises(ValueError, match="mode must be one of"):
        SeverParams(mode="torsion").validate()
    with pytest.raises(ValueError, match="gamma of mode 'bulk'"):
        SeverParams(mode="bulk", gamma=-1.5).validate()


def test_cli_shear_and_sever_with_mode(tmp_path, capsys):
    from quasistatic.cli import main

    out = tmp_path / "b.h5"
    rc = main(["shear", "--mode", "pure", "--W", "8", "--z", "3.9", "--gamma-max", "0.05",
               "--steps-per-decade", "2", "-o", str(out), "--quiet"])
    assert rc == 0
    assert "mode pure" in capsys.readouterr().out
    assert qs.io.read_shear(out)["params"]["mode"] == "pure"
    assert (tmp_path / "b_figs" / "pure.png").exists()
    out2 = tmp_path / "s.h5"
    rc = main(["sever", "--mode", "bulk", "--W", "8", "--z", "3.9", "--gamma", "0.04",
               "--max-events", "3", "-o", str(out2), "--quiet", "--no-plot"])
    assert rc == 0
    assert qs.io.read_run(out2)["params"]["mode"] == "bulk"


def test_sweep_passes_the_mode_through(tmp_path):
    """The sweep needs no change: `mode` is a SeverParams field, so a sever sweep takes it
    as an option and its runs record it."""
    from quasistatic.sweep import PROTOCOLS
    from quasistatic.sweep.protocols import _sever_info

    assert "mode" in _sever_info().option_keys
    out = tmp_path / "r.h5"
    PROTOCOLS["sever"](dict(W=8, z0=3.9, gamma=0.04, kappa=1e-4, mode="bulk", max_events=2,
                            seed=0), str(out))
    assert qs.io.read_run(out)["params"]["mode"] == "bulk"


def test_lammps_export_of_a_general_box(tmp_path):
    net = qs.make_network(8, 3.9, kappa=1e-3, seed=0)
    net.set_deformation(deformation_gradient("uniaxial", 0.1, 0.95))
    qs.io.export_lammps(net, tmp_path / "n")
    text = open(tmp_path / "n.data").read()
    h = net.box.h
    assert f"0.0 {float(h[0, 0])!r} xlo xhi" in text and f"0.0 {float(h[1, 1])!r} ylo yhi" in text
    net.set_deformation([[1.0, 0.0], [0.1, 1.0]])
    with pytest.raises(ValueError, match="F_yx"):
        qs.io.export_lammps(net, tmp_path / "m")
