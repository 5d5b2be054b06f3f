"""The energy model against independent references: finite differences, analytic limits,
invariants."""
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.energy import bend_local, stretch_local
from quasistatic.stress import nonaffinity, observables, stress_tensor


def perturbed(net, amp=0.05, seed=0):
    rng = np.random.default_rng(seed)
    return (net.x + amp * rng.standard_normal(net.x.shape)).ravel()


@pytest.fixture(params=[(8, 3.4, 1e-2, 0.13), (10, 3.0, 0.7, -0.3), (8, 4.5, 0.0, 0.5)],
                ids=["k1e-2", "k0.7", "kappa0"])
def case(request):
    W, z, kappa, gamma = request.param
    net = qs.make_network(W, z, kappa=kappa, gamma=gamma, seed=3)
    return net, net.model(), perturbed(net)


def test_gradient_matches_finite_differences(case):
    net, m, x = case
    g = m.gradient(x)
    h = 1e-6
    rng = np.random.default_rng(1)
    idx = rng.choice(np.flatnonzero(m.free), 40, replace=False)
    fd = np.empty(len(idx))
    for n, i in enumerate(idx):
        e = np.zeros_like(x)
        e[i] = h
        fd[n] = (m.energy(x + e) - m.energy(x - e)) / (2 * h)
    assert np.max(np.abs(fd - g[idx])) < 1e-6 * max(1.0, np.abs(g).max())
    # also along random directions (all components at once)
    for _ in range(3):
        v = rng.standard_normal(x.shape)
        fdv = (m.energy(x + h * v) - m.energy(x - h * v)) / (2 * h)
        assert abs(fdv - g @ v) < 1e-6 * max(1.0, abs(g @ v))


def test_hessian_matches_finite_differences_of_gradient(case):
    net, m, x = case
    H = m.hessian(x, pad_frozen=False)
    h = 1e-6
    rng = np.random.default_rng(2)
    for _ in range(4):
        v = rng.standard_normal(x.shape)
        fd = (m.gradient(x + h * v) - m.gradient(x - h * v)) / (2 * h)
        Hv = H @ v
        assert np.linalg.norm(fd - Hv) < 1e-6 * np.linalg.norm(Hv)


def test_hessian_symmetric_and_psd_variant(case):
    net, m, x = case
    H = m.hessian(x)
    assert abs(H - H.T).max() < 1e-12 * abs(H).max()
    P = m.hessian(x, psd=True).toarray()
    assert np.linalg.eigvalsh(P).min() > -1e-10 * np.abs(P).max()


def test_translation_invariance(case):
    net, m, x = case
    shift = np.tile([0.37, -1.3], len(x) // 2)
    assert m.energy(x + shift) == pytest.approx(m.energy(x), rel=1e-12)
    g = m.gradient(x).reshape(-1, 2)
    assert np.abs(g.sum(axis=0)).max() < 1e-10  # net force vanishes
    H = m.hessian(x, pad_frozen=False)
    t = np.zeros_like(x)
    t[0::2] = 1.0
    assert np.abs(H @ t).max() < 1e-10 * abs(H).max()


def test_mixed_derivative_matches_fd_in_gamma(case):
    net, m, x = case
    h = 1e-6
    mp, mm = m.with_box(m.box.with_gamma(m.gamma + h)), m.with_box(m.box.with_gamma(m.gamma - h))
    fd = (mp.gradient(x) - mm.gradient(x)) / (2 * h)
    mixed = m.mixed_gradient_gamma(x)
    assert np.linalg.norm(fd - mixed) < 1e-6 * max(1.0, np.linalg.norm(mixed))
    fd1 = (mp.energy(x) - mm.energy(x)) / (2 * h)
    assert m.dH_dgamma(x) == pytest.approx(fd1, rel=1e-6, abs=1e-9)
    fd2 = (mp.dH_dgamma(x) - mm.dH_dgamma(x)) / (2 * h)
    assert m.d2H_dgamma2(x) == pytest.approx(fd2, rel=1e-6, abs=1e-9)


def _energy_under(m, x, F):
    """Energy after the affine deformation F of nodes and box: every bond vector -> F e."""
    d = m.bond_vectors(x) @ F.T
    e = stretch_local(d, m.l0, m.mu, hessian=False)[0].sum()
    if len(m.triplets):
        e1, e2 = m.triplet_vectors(x)
        e += bend_local(e1 @ F.T, e2 @ F.T, m.phi0, m.kb, hessian=False)[0].sum()
    return e


def test_stress_tensor_matches_fd_of_affine_box_deformation(case):
    net, m, x = case
    sig = stress_tensor(m, x)
    h = 1e-6
    fd = np.zeros((2, 2))
    for a in range(2):
        for b in range(2):
            E = np.zeros((2, 2))
            E[a, b] = h
            fd[a, b] = (_energy_under(m, x, np.eye(2) + E)
                        - _energy_under(m, x, np.eye(2) - E)) / (2 * h * m.box.area)
    assert np.allclose(sig, fd, rtol=1e-6, atol=1e-9)
    # sigma_xy = (1/A) dH/dgamma along x -> x + dgamma*y*ex with the box sheared too
    X = x.reshape(-1, 2)

    def H_of(g):
        mg = m.with_box(m.box.with_gamma(g))
        y = X.copy()
        y[:, 0] += (g - m.gamma) * X[:, 1]
        return mg.energy(y.ravel())

    fd_xy = (H_of(m.gamma + h) - H_of(m.gamma - h)) / (2 * h * m.box.area)
    assert sig[0, 1] == pytest.approx(fd_xy, rel=1e-6, abs=1e-9)
    # the tensor is symmetric (the energy is rotation invariant)
    assert sig[0, 1] == pytest.approx(sig[1, 0], rel=1e-9, abs=1e-12)


def test_straight_fibers_give_finite_derivatives():
    """An exactly straight triplet (phi = 0, the paper's theta = pi) is a regular point."""
    e1 = np.array([[1.0, 0.0]])
    e2 = np.array([[1.0, 0.0]])
    e, g, H = bend_local(e1, e2, np.zeros(1), np.array([2.0]))
    assert e[0] == 0 and np.all(np.isfinite(g)) and np.all(np.isfinite(H))
    # curvature along a transverse displacement of the middle node equals kb * (dphi/dy)^2
    assert np.allclose(g, 0)
    J = np.array([0.0, -1.0, 0.0, 1.0])  # dphi/d(e1, e2) at the straight configuration
    assert np.allclose(H[0], 2.0 * np.outer(J, J))
    # and the undiluted lattice in its (straight) reference state has zero force
    net = qs.Network(qs.triangular_lattice(6), np.ones(3 * 36, bool), kappa=1.0)
    g = net.model().gradient(net.x.ravel())
    assert np.all(np.isfinite(g)) and np.abs(g).max() < 1e-12


def test_kappa_zero_assembles_no_bending():
    net = qs.make_network(8, 3.5, kappa=0.0, gamma=0.1, seed=1)
    m = net.model()
    assert len(m.triplets) == 0
    x = perturbed(net)
    es, eb = m.energy_parts(x)
    assert eb == 0 and es > 0
    # stretching part is the same with and without the bending term
    net_b = net.copy()
    net_b.kappa = 0.3
    mb = net_b.model()
    assert mb.energy_parts(x)[0] == pytest.approx(es, rel=1e-14)
    assert mb.energy_parts(x)[1] > 0


def test_mu_and_kappa_scale_their_terms_separately():
    net = qs.make_network(8, 3.8, kappa=1.0, gamma=0.2, seed=5)
    x = perturbed(net)
    es1, eb1 = net.model().energy_parts(x)
    net2 = net.copy()
    net2.mu, net2.kappa = 3.0, 0.25
    es2, eb2 = net2.model().energy_parts(x)
    assert es2 == pytest.approx(3.0 * es1, rel=1e-12)
    assert eb2 == pytest.approx(0.25 * eb1, rel=1e-12)


# ---------------------------------------------------------------------------------------
# analytic limit: the undiluted lattice is affine under simple shear
# ---------------------------------------------------------------------------------------
def affine_triangular_energy_density(gamma, mu=1.0):
    """Exact energy per area of the affinely sheared triangular lattice, l0 = 1.

    Bond directions at 0, 60, 120 degrees; one bond of each per node; area per node
    sqrt(3)/2.  A bond (c, s) becomes (c + gamma*s, s).
    """
    th = np.deg2rad([0.0, 60.0, 120.0])
    c, s = np.cos(th), np.sin(th)
    l = np.sqrt((c + gamma * s) ** 2 + s**2)
    return 0.5 * mu * np.sum((l - 1.0) ** 2) / (np.sqrt(3) / 2)


@pytest.mark.parametrize("gamma", [1e-3, 0.05, 0.4])
@pytest.mark.parametrize("kappa", [0.0, 1e-3])
def test_undiluted_lattice_affine_shear_against_analytic(gamma, kappa):
    W = 8
    lat = qs.triangular_lattice(W)
    net = qs.Network(lat, np.ones(lat.n_bonds, bool), gamma=gamma, kappa=kappa)
    m = net.model()
    x = net.x.ravel()
    # centrosymmetric lattice: the affine state is force balanced
    assert np.abs(m.gradient(x)).max() < 1e-12
    obs = observables(m, x, lat.X)
    assert obs["H_total"] / m.box.area == pytest.approx(
        affine_triangular_energy_density(gamma), rel=1e-12)
    assert obs["H_bend"] == pytest.approx(0.0, abs=1e-20)  # fibers stay straight
    h = 1e-5
    sxy = (affine_triangular_energy_density(gamma + h)
           - affine_triangular_energy_density(gamma - h)) / (2 * h)
    assert obs["sigma_xy"] == pytest.approx(sxy, rel=1e-7)
    assert obs["nonaffinity"] == pytest.approx(0.0, abs=1e-20)


def test_undiluted_lattice_shear_modulus_sqrt3_over_4():
    """G = sqrt(3)/4 * mu/l0 for the central-force triangular lattice (docs/theory.md)."""
    lat = qs.triangular_lattice(6)
    net = qs.Network(lat, np.ones(lat.n_bonds, bool), gamma=0.0, kappa=1e-2)
    m = net.model()
    x = net.x.ravel()
    A = m.box.area
    H = m.hessian(x, pad_frozen=False).toarray()
    Xi = m.mixed_gradient_gamma(x)  # at fixed nodes only the boundary-crossing bonds shear
    # along the affine path x(gamma) = x + gamma*Y*ex the affine force vanishes by symmetry
    v = np.zeros_like(x)
    v[0::2] = lat.X[:, 1]
    assert np.abs(H @ v + Xi).max() < 1e-12
    G_aff = (v @ H @ v + 2 * v @ Xi + m.d2H_dgamma2(x)) / A
    assert G_aff == pytest.approx(np.sqrt(3) / 4, rel=1e-12)
    # linear response from fixed-node derivatives: G = (d2H/dgamma2 - Xi^T H^+ Xi)/A
    G_lr = (m.d2H_dgamma2(x) - Xi @ np.linalg.pinv(H, rcond=1e-10) @ Xi) / A
    assert G_lr == pytest.approx(np.sqrt(3) / 4, rel=1e-9)


def test_nonaffinity_removes_translation_and_scales():
    lat = qs.triangular_lattice(6)
    X = lat.X
    x = X.copy()
    x[:, 0] += 0.1 * X[:, 1]
    assert nonaffinity(x + [3.0, -2.0], X, 0.1) == pytest.approx(0.0, abs=1e-24)
    rng = np.random.default_rng(0)
    d = rng.standard_normal(X.shape) * 1e-3
    d -= d.mean(0)
    G = nonaffinity(x + d, X, 0.1)
    assert G == pytest.approx(np.mean(np.sum(d**2, 1)) / 0.01, rel=1e-12)


def test_tensions_sign():
    net = qs.make_network(8, 3.6, gamma=0.0, seed=0)
    m = net.model()
    x = net.x.ravel().copy()
    assert np.allclose(m.tensions(x), 0)
    x2 = (net.x * 1.01).ravel()  # uniform dilation stretches every bond by 1 %
    t = m.tensions(x2)
    # bonds that wrap the box do not stretch under a dilation of the nodes alone
    inner = np.all(m.images == 0, axis=1)
    assert np.allclose(t[inner], 0.01)
