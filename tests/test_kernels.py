"""The compiled kernels (quasistatic.kernels) against the numpy reference of energy.py, and the
problem interface the solvers use (term_dofs, hessian_into, residuals) against the model's
own COO Hessian and finite differences."""
import copy

import numpy as np
import pytest

import quasistatic as qs
from quasistatic import kernels
from quasistatic.solvers.assembly import HessianAssembler
from quasistatic.solvers.minimum import reduced_dofs

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not installed")


def _scene(kappa=1e-2, gamma=0.3, seed=3):
    net = qs.make_network(8, 3.4, kappa=kappa, gamma=gamma, seed=seed)
    rng = np.random.default_rng(seed)
    x = net.x.ravel() + 0.05 * rng.standard_normal(net.x.size)
    fast = net.model()
    slow = copy.copy(fast)
    slow.fast = False
    return fast, slow, x


@pytest.mark.parametrize("kappa", [0.0, 1e-2])
def test_kernels_match_numpy(kappa):
    fast, slow, x = _scene(kappa=kappa)
    assert fast.fast and not slow.fast
    for a, b in zip(fast.energy_terms(x), slow.energy_terms(x)):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-17)
    Ef, gf = fast.energy_gradient(x)
    Es, gs = slow.energy_gradient(x)
    assert Ef == pytest.approx(Es, rel=1e-13)
    np.testing.assert_allclose(gf, gs, rtol=1e-12, atol=1e-14 * np.abs(gs).max())
    np.testing.assert_allclose(fast.residuals(x), slow.residuals(x), rtol=1e-13, atol=1e-16)
    w = np.random.default_rng(0).standard_normal(len(fast.residuals(x)))
    np.testing.assert_allclose(fast.residual_jtw(x, w), slow.residual_jtw(x, w),
                               rtol=1e-12, atol=1e-13)
    # energy = sum r^2 / 2
    assert 0.5 * np.sum(fast.residuals(x) ** 2) == pytest.approx(Ef, rel=1e-12)


@pytest.mark.parametrize("psd", [False, True])
def test_hessian_into_matches_coo_hessian(psd):
    fast, slow, x = _scene()
    dofs, _ = reduced_dofs(fast)
    ref = fast.hessian(x, psd=psd, pad_frozen=True).tocsr()[dofs][:, dofs].toarray()
    for m in (fast, slow):
        A = HessianAssembler(m, dofs)(m, x, psd=psd).toarray()
        np.testing.assert_allclose(A, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_residual_jtw_is_gradient_of_weighted_residuals():
    fast, _, x = _scene()
    w = np.random.default_rng(1).standard_normal(len(fast.residuals(x)))
    g = fast.residual_jtw(x, w)
    rng = np.random.default_rng(2)
    v = rng.standard_normal(len(x)) * fast.free
    h = 1e-6
    fd = (w @ fast.residuals(x + h * v) - w @ fast.residuals(x - h * v)) / (2 * h)
    assert g @ v == pytest.approx(fd, rel=1e-7)


def test_nonfinite_bond_gives_nan_not_exception():
    fast, _, x = _scene()
    i, j = fast.bonds[0]
    y = x.reshape(-1, 2).copy()
    y[j] = y[i] - fast.shift[0]  # zero-length bond
    E, g = fast.energy_gradient(y.ravel())
    assert not np.all(np.isfinite(g))
