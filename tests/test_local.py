"""Local-first relaxation (quasistatic.local, SeverParams.local_first): smoke tests.

Checked against independent facts: the hexagonal numbers 1 + 3R(R+1) of a triangular
lattice for the neighbourhood, finite differences / the full model's own gradient for the
sub-problem, and the default relaxation's minimum where it is unique (stiff bending, a
lightly diluted lattice) for the two-phase path.
"""
import dataclasses

import numpy as np
import pytest

import quasistatic as qs
from quasistatic.local import local_model, neighbourhood, relax_local_first
from quasistatic.severing import SeverParams
from quasistatic.solvers import relax


def test_neighbourhood_is_the_graph_ball_of_the_triangular_lattice():
    # every node of the undiluted triangular lattice has 6 neighbours: the ball of radius R
    # holds 1 + 3R(R+1) nodes (R < W/2, so the periodic images do not meet)
    lat = qs.triangular_lattice(16)
    net = qs.Network(lat, np.ones(lat.n_bonds, bool), kappa=1e-3)
    m = net.model()
    for R in (1, 2, 3, 5):
        assert neighbourhood(m, [37], R).sum() == 1 + 3 * R * (R + 1)
    # two seeds at distance 1 (the two end nodes of a bond): the union of two balls
    i, j = lat.bonds[0]
    one = neighbourhood(m, [i], 2) | neighbourhood(m, [j], 2)
    assert np.array_equal(neighbourhood(m, [i, j], 2), one)
    assert not neighbourhood(m, [], 2).any()


@pytest.fixture(scope="module")
def relaxed_light():
    """A lightly diluted W = 8 network, stiff bending (a unique minimum), relaxed."""
    net = qs.make_network(8, 5.4, kappa=1e-2, gamma=0.1, seed=4)
    r = relax(net.model(), net.x.ravel())
    assert r.success
    net.x = r.x.reshape(-1, 2)
    return net, r


def test_local_model_is_the_full_energy_up_to_a_constant(relaxed_light):
    net, r = relaxed_light
    m = net.model()
    nodes = neighbourhood(m, net.lattice.bonds[3], 2)
    sub = local_model(m, nodes)
    free = np.asarray(sub.free, bool)
    assert free.any() and np.array_equal(free, np.repeat(nodes & m.used, 2))
    x = r.x
    rng = np.random.default_rng(0)
    y = x.copy()
    y[free] += 0.05 * rng.standard_normal(free.sum())
    # moving only free nodes changes both energies by the same amount
    assert np.isclose(sub.energy(y) - sub.energy(x), m.energy(y) - m.energy(x),
                      rtol=1e-12, atol=1e-16)
    # and the forces on the free DOFs are the full model's
    assert np.allclose(sub.gradient(y)[free], m.gradient(y)[free], rtol=1e-12, atol=1e-15)


def test_local_first_reaches_the_default_minimum_after_a_cut(relaxed_light):
    net, r = relaxed_light
    net = net.copy()
    b = int(np.flatnonzero(net.active)[10])
    before = net.active.copy()
    net.active[b] = False
    net.prune()
    seeds = net.lattice.bonds[np.flatnonzero(before & ~net.active)].ravel()
    m = net.model()
    x0 = r.x
    ref = relax(m, x0, state=dataclasses.replace(r.state, stats=dict(r.state.stats)))
    assert ref.success
    for R, grow in ((1, False), (2, False), (1, True)):
        res = relax_local_first(m, x0, seeds, R, grow=grow,
                                state=dataclasses.replace(r.state, stats=dict(r.state.stats)))
        assert res.local["rounds"] >= 1 and res.local["nit"] > 0  # the local phase ran
        assert res.local["energy_drop"] > 0
        assert res.success and res.fmax < 1e-10 and res.min_check["passed"]
        assert abs(res.energy - ref.energy) <= 1e-10 * abs(ref.energy)
        assert np.max(np.abs(res.x - ref.x)) < 1e-6


@pytest.mark.parametrize("bad, exc", [(0, ValueError), (-2, ValueError), (2.5, ValueError),
                                      (float("nan"), ValueError), ("3", TypeError),
                                      (True, TypeError)])
def test_bad_radius_is_refused(relaxed_light, bad, exc):
    net, r = relaxed_light
    with pytest.raises(exc, match="radius"):
        relax_local_first(net.model(), r.x, [0], bad)


@pytest.mark.parametrize("bad, exc", [(-1, ValueError), (1.5, ValueError), ("8", TypeError)])
def test_bad_local_first_is_refused(bad, exc):
    with pytest.raises(exc, match="local_first"):
        SeverParams(local_first=bad).validate()
    with pytest.raises(ValueError, match="local_first"):
        SeverParams(local_first=2, method="fire2").validate()
    assert SeverParams(local_first=4.0).validate().local_first == 4


def test_sever_with_local_first_certifies_every_event(tmp_path, monkeypatch):
    import quasistatic.local as local

    calls = []
    orig = local.relax_local_first

    def counted(*a, **k):
        r = orig(*a, **k)
        calls.append(r.local["rounds"])
        return r

    monkeypatch.setattr(local, "relax_local_first", counted)
    kw = dict(W=8, z0=4.2, gamma=0.2, kappa=1e-3, c=10.0, z_min=3.4, seed=2)
    res = qs.sever(**kw, local_first=2, out=tmp_path / "run.h5", checkpoint_every=3)
    ev = res.records
    # every event after the cold start went through the local phase
    assert len(calls) == len(ev) - 1 and sum(c > 0 for c in calls) >= len(calls) // 2
    assert len(ev) > 5 and np.all(ev["converged"][ev["relaxed"] == 1] == 1)
    ref = qs.sever(**kw)
    # same kinetics while the paths agree; at least the first event's minimum is the same
    assert ev["severed"][1] == ref.records["severed"][1]
    assert np.isclose(ev["H_total"][1], ref.records["H_total"][1], rtol=1e-9)
    # the option is stored and a resume must agree with it
    again = qs.sever(out=tmp_path / "run.h5", resume=True)
    assert again.params.local_first == 2
    assert np.array_equal(again.records["severed"], ev["severed"])
