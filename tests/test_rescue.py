"""A stalled relaxation is continued with energy changes taken from the forces (``grad_dE``).

The cases that need it (docs/performance.md, session 6): a W = 64 cold start at gamma = 0.2
(E ~ 1.4) stalled at max |f| = 5.6e-7 because every step's energy change was below the
acceptance test's resolution 1e-13 |E| (the slow test below), and W = 64 events reported as
saddles: a node that buckles into a quartic well 7e-15 deep.  The fast tests check the
mechanics (the rescue runs only after a stall or a saddle, is kept only when it ends
better, lands on the same minimum) and a buckling ring whose energy is offset so that its
gain is below the resolution.
"""
import importlib

import numpy as np
import pytest

import quasistatic as q
from quasistatic.solvers import Status, relax
from quasistatic.solvers.newton import newton

# the module (``quasistatic.solvers.relax`` the attribute is the function of that name)
relax_mod = importlib.import_module("quasistatic.solvers.relax")


class Offset:
    """An EnergyModel whose energy carries a constant ``C`` (in its first stretching term):
    the same forces, an energy whose differences are resolved only to ~1e-16 C."""

    def __init__(self, m, C):
        self._m, self.C = m, C

    def __getattr__(self, k):
        return getattr(self._m, k)

    def energy(self, x):
        return self._m.energy(x) + self.C

    def energy_gradient(self, x):
        E, g = self._m.energy_gradient(x)
        return E + self.C, g

    def energy_gradient_into(self, x, out):
        E, g = self._m.energy_gradient_into(x, out)
        return E + self.C, g

    def energy_terms(self, x):
        es, eb = self._m.energy_terms(x)
        es = es.copy()
        es[0] += self.C
        return es, eb


@pytest.fixture(scope="module")
def scene():
    net = q.make_network(12, 3.3, kappa=1e-5, gamma=0.2, seed=1)
    m = net.model()
    r0 = relax(m, net.x.ravel(), kappa_continuation=True)
    assert r0.success
    x1 = r0.x + 1e-3 * np.random.default_rng(0).standard_normal(m.n_dof) * m.free
    return m, r0, x1


def test_force_based_acceptance_finds_the_same_minimum(scene):
    m, r0, x1 = scene
    for C in (0.0, 1e5):  # with C = 1e5 no energy change below 1e-8 is resolved
        r = newton(Offset(m, C), x1, grad_dE=True)
        assert r.success and r.fmax < 1e-10
        assert abs((r.energy - C) - r0.energy) < 1e-9 * r0.energy + 1e-16 * C
        np.testing.assert_allclose(r.x, relax(m, x1).x, atol=1e-7)


def test_rescue_runs_after_a_stall_only_and_is_kept_when_better(scene, monkeypatch):
    m, r0, x1 = scene
    real = relax_mod.newton
    calls = []

    def stalls_first(model, x0, **kw):
        calls.append(kw.get("grad_dE", False))
        if len(calls) == 1:  # the first call stops early and reports a stall
            r = real(model, x0, **{**kw, "maxiter": 2})
            r["status"], r["success"] = int(Status.STALLED), False
            return r
        return real(model, x0, **kw)

    monkeypatch.setattr(relax_mod, "newton", stalls_first)
    r = relax(m, x1)
    assert calls == [False, True]  # the rescue is the second call, with grad_dE
    assert r.success and r.method_used.endswith("+rescue") and r.rescue == "kept"
    assert r.nit > 2  # the stalled call's iterations are counted in
    assert abs(r.energy - r0.energy) < 1e-9 * r0.energy
    calls.clear()
    r = relax(m, x1, rescue=False)
    assert calls == [False] and r.status == Status.STALLED and not r.success
    # a relaxation that converges is never rescued (its path is untouched)
    monkeypatch.setattr(relax_mod, "newton", real)
    r = relax(m, x1)
    assert r.success and not r.method_used.endswith("+rescue") and "rescue" not in r


@pytest.mark.parametrize("compression, kappa, status", [
    (1.0001, 1e-8, Status.STALLED),     # the slide after the escape is unresolved
    (1.000001, 1e-12, Status.SADDLE)])  # the escape itself is unresolved
def test_buckling_below_the_energy_resolution_is_found(compression, kappa, status):
    # a compressed straight ring is a saddle (it buckles); with the energy offset by C the
    # energy test cannot resolve the gain, which the force-based test still sees
    from test_solvers import _ring

    m, x = _ring(n=8, compression=compression, kappa=kappa)
    ref = relax(m, x)
    assert ref.success and np.ptp(ref.x[1::2]) > 1e-3  # buckled
    C = 1e3
    r = relax(Offset(m, C), x, rescue=False)
    assert r.status == status and not r.success
    r = relax(Offset(m, C), x)
    assert r.success and r.method_used.endswith("+rescue")
    assert np.ptp(r.x[1::2]) == pytest.approx(np.ptp(ref.x[1::2]), rel=0.1)
    # the energy without the offset: the buckled minimum's, far below the straight ring's
    assert m.energy(r.x) < 0.1 * m.energy(x)
    assert m.energy(r.x) == pytest.approx(ref.energy, rel=0.3, abs=1e-15)


@pytest.mark.slow
def test_w64_cold_start_that_stalled_converges():
    # realization 3 of the W = 64 feedback-shift study (gamma = 0.2, z0 = 3.9): its cold
    # start by kappa continuation stalled at max |f| = 5.6e-7 before the rescue (~20 s)
    # the network exactly as sever() builds it from the run's seed
    net_ss, _ = np.random.SeedSequence(62370910577245203).spawn(2)
    net = q.make_network(64, 3.9, kappa=1e-5, gamma=0.2, rng=np.random.default_rng(net_ss))
    m = net.model()
    r = relax(m, net.x.ravel(), kappa_continuation=True)
    assert r.success and r.fmax < 1e-10, r.message
    assert r.method_used.endswith("+rescue")
