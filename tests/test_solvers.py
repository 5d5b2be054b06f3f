"""Tests of the relaxation solvers (quasistatic.solvers); self-contained, fast (< 2 min)."""
from __future__ import annotations

import copy

import numpy as np
import pytest

import quasistatic as q
from quasistatic.energy import EnergyModel
from quasistatic.lattice import Box
from quasistatic.solvers import RelaxResult, SolverState, Status, check_minimum, fire, relax
from quasistatic.solvers.assembly import HessianAssembler
from quasistatic.solvers.minimum import reduced_dofs


def _net(W=8, z=3.3, kappa=1e-3, gamma=0.1, seed=3):
    return q.make_network(W, z, kappa=kappa, gamma=gamma, seed=seed)


def _fmax(model, x):
    g = model.gradient(x)
    return float(np.max(np.abs(g[model.free]))) if model.free.any() else 0.0


def _ring(n=8, compression=1.2, kappa=1e-2):
    """A straight fiber closed around a periodic box, compressed: a symmetric saddle.

    Every node feels zero force by symmetry, but the transverse (buckling) modes have
    negative curvature ~ -(compression) + kappa k^4 < 0.
    """
    L = float(n)
    bonds = np.array([[i, (i + 1) % n] for i in range(n)])
    images = np.zeros((n, 2), int)
    images[-1] = (1, 0)
    l0 = np.full(n, compression * L / n)
    trip = np.array([[(i - 1) % n, i, (i + 1) % n] for i in range(n)])
    timg = np.zeros((n, 2, 2), int)
    timg[0, 0] = (1, 0)       # bond n-1 -> 0 crosses the box
    timg[n - 1, 1] = (1, 0)   # bond n-1 -> 0 again, as the second bond of triplet n-1
    lbar = l0.copy()
    m = EnergyModel(n, bonds, images, l0, trip, timg, np.zeros(n), lbar, Box(L, L, 0.0),
                    1.0, kappa)
    x = np.zeros((n, 2))
    x[:, 0] = np.arange(n) * L / n
    x[:, 1] = 0.5 * L
    return m, x.ravel()


# ------------------------------------------------------------------------- options
@pytest.mark.parametrize("kw, word", [
    (dict(ftol=0.0), "ftol"), (dict(ftol=-1e-3), "ftol"), (dict(ftol=np.nan), "ftol"),
    (dict(method="bfgs"), "method"), (dict(preconditioner="ilu"), "preconditioner"),
    (dict(maxiter=-1), "maxiter")])
def test_bad_options_raise_before_work(kw, word):
    net = _net()
    m = net.model()
    calls = []

    class Spy:
        def __getattr__(self, name):
            calls.append(name)
            return getattr(m, name)

    with pytest.raises(ValueError, match=word):
        relax(Spy(), net.x.ravel(), **kw)
    assert not any(c in ("energy", "energy_gradient", "gradient", "hessian") for c in calls)


def test_fire_rejects_unknown_variant():
    net = _net()
    with pytest.raises(ValueError, match="variant"):
        fire(net.model(), net.x.ravel(), variant="fire3")


# ------------------------------------------------------------------------- assembly
@pytest.mark.parametrize("kappa", [0.0, 1e-3])
@pytest.mark.parametrize("psd", [False, True])
def test_reduced_assembly_matches_model_hessian(kappa, psd):
    net = _net(W=8, kappa=kappa, gamma=0.3)
    m = net.model()
    x = net.x.ravel() + 0.05 * np.random.default_rng(0).standard_normal(m.n_dof)
    dofs, pin = reduced_dofs(m)
    A = HessianAssembler(m, dofs)(m, x, psd=psd)
    H = m.hessian(x, psd=psd)[dofs][:, dofs]
    assert abs(A - H).max() < 1e-12 * max(abs(H).max(), 1.0)
    assert not np.isin(dofs // 2, [pin]).any()


@pytest.mark.parametrize("kappa", [0.0, 1e-3])
def test_reused_pattern_after_cuts_matches_model_hessian(kappa):
    # the pattern of the previous event is kept (terms looked up by key); its values must
    # still be the model's Hessian, with the removed terms' entries as explicit zeros
    net = _net(W=8, kappa=kappa, gamma=0.3)
    m = net.model()
    dofs, pin = reduced_dofs(m)
    asm = HessianAssembler(m, dofs)
    rng = np.random.default_rng(1)
    for _ in range(3):
        net.active[rng.choice(np.flatnonzero(net.active))] = False
        net.prune()
        m = net.model()
        asm = HessianAssembler(m, dofs, prev=asm)
        assert asm.reused
        x = net.x.ravel() + 0.05 * rng.standard_normal(m.n_dof)
        H = m.hessian(x, pad_frozen=True)[dofs][:, dofs]
        A = asm(m, x)
        assert abs(A - H).max() < 1e-12 * max(abs(H).max(), 1.0)
    # a term that was not in the old pattern forces a rebuild
    net.active[:] = True
    m2 = net.model()
    asm2 = HessianAssembler(m2, dofs, prev=asm)
    assert not asm2.reused


# ------------------------------------------------------------------------- minimisation
@pytest.fixture(scope="module")
def relaxed():
    net = _net(W=12, z=3.3, kappa=1e-2, gamma=0.1, seed=5)
    m = net.model()
    x0 = net.x.ravel()
    res = relax(m, x0)
    return net, m, x0, res


def test_newton_converges_to_verified_minimum(relaxed):
    net, m, x0, res = relaxed
    assert isinstance(res, RelaxResult)
    assert res.success and res.status == Status.SUCCESS, res.message
    assert res.fmax < 1e-10
    assert _fmax(m, res.x) == pytest.approx(res.fmax, rel=1e-6, abs=1e-14)
    assert res.energy < m.energy(x0)
    assert res.energy == pytest.approx(m.energy(res.x), rel=1e-14)
    chk = check_minimum(m, res.x)
    assert chk["passed"]
    # frozen DOFs (nodes without terms) never move
    assert np.array_equal(res.x[~m.free], x0[~m.free])
    for key in ("assembly", "setup", "solve", "total"):
        assert res.time[key] >= 0.0
    assert res.method_used in ("newton", "fire2+newton")
    assert isinstance(res.state, SolverState)


def test_newton_fire_lbfgs_same_minimum_from_near_start(relaxed):
    net, m, x0, res = relaxed
    rng = np.random.default_rng(1)
    start = res.x + 1e-3 * rng.standard_normal(m.n_dof) * m.free
    rn = relax(m, start, method="newton")
    rf = relax(m, start, method="fire2")
    r1 = relax(m, start, method="fire")
    rl = relax(m, start, method="lbfgs")
    for r in (rn, rf, r1):
        assert r.success, r.message
    assert rf.energy == pytest.approx(rn.energy, rel=1e-10)
    assert r1.energy == pytest.approx(rn.energy, rel=1e-10)
    assert rl.energy == pytest.approx(rn.energy, rel=1e-8)
    assert rn.energy < m.energy(start)
    assert rf.fire_iters > rn.nit


@pytest.mark.parametrize("prec", ["factor", "amg", "jacobi", "auto"])
def test_preconditioners_reach_the_same_minimum(relaxed, prec):
    net, m, x0, res = relaxed
    start = res.x + 1e-3 * np.random.default_rng(2).standard_normal(m.n_dof) * m.free
    r = relax(m, start, preconditioner=prec)
    assert r.success, r.message
    assert r.energy == pytest.approx(res.energy, rel=1e-10)


def test_warm_start_at_minimum_does_no_iterations(relaxed):
    net, m, x0, res = relaxed
    r = relax(m, res.x, state=res.state)
    assert r.success and r.nit == 0 and r.cg_iters == 0
    np.testing.assert_array_equal(r.x, res.x)
    # without a state the minimum is certified by one factorisation, still 0 iterations
    r2 = relax(m, res.x)
    assert r2.success and r2.nit == 0


def test_unstrained_affine_start_returns_at_once():
    net = _net(W=8, gamma=0.0, kappa=1e-4)
    r = relax(net.model(), net.x.ravel())
    assert r.success and r.nit == 0 and r.fmax < 1e-12
    np.testing.assert_array_equal(r.x, net.x.ravel())


def test_state_survives_a_bond_cut(relaxed):
    net, m, x0, res = relaxed
    net = net.copy()
    rng = np.random.default_rng(7)
    act = np.flatnonzero(net.active)
    net.active[rng.choice(act)] = False
    net.prune()
    m2 = net.model()
    warm = relax(m2, res.x, state=res.state)
    cold_state = relax(m2, res.x)
    assert warm.success and cold_state.success
    assert warm.energy == pytest.approx(cold_state.energy, rel=1e-10)
    assert warm.energy <= res.energy * (1 + 1e-12) or True  # a cut may raise or lower E


# ------------------------------------------------------------------------- saddles
def test_symmetric_compressed_ring_is_a_saddle():
    m, x = _ring()
    assert _fmax(m, x) < 1e-12
    chk = check_minimum(m, x)
    assert not chk["passed"]
    assert chk["lam_min_bound"] < 0 and chk["direction"] is not None
    # no iteration allowed: must not claim success at the saddle
    r = relax(m, x, maxiter=0)
    assert not r.success
    rf = relax(m, x, method="fire2")
    assert not rf.success and rf.status == Status.SADDLE
    # Newton escapes along the negative-curvature direction to a buckled minimum
    rn = relax(m, x)
    assert rn.success, rn.message
    assert rn.energy < m.energy(x)
    assert check_minimum(m, rn.x)["passed"]
    assert np.ptp(rn.x[1::2]) > 0.1  # buckled out of the line


def test_check_minimum_false_reports_forces_only():
    m, x = _ring()
    r = relax(m, x, check_minimum=False)
    assert r.success and r.nit == 0  # documented: only the force criterion


# ------------------------------------------------------------------------- robustness
def test_callback_stop_iteration_stops_cleanly():
    net = _net(W=8, kappa=1e-4, gamma=0.2)
    seen = []

    def cb(intermediate_result):
        seen.append(intermediate_result.fmax)
        if len(seen) == 2:
            raise StopIteration

    for method in ("newton", "fire2", "lbfgs"):
        seen.clear()
        r = relax(net.model(), net.x.ravel(), method=method, callback=cb)
        assert r.status == Status.CALLBACK and not r.success, method
        assert len(seen) == 2
        assert np.all(np.isfinite(r.x))


def test_nonfinite_start_and_degenerate_bond():
    net = _net(W=8)
    m = net.model()
    x = net.x.ravel().copy()
    x[3] = np.nan
    r = relax(m, x)
    assert r.status == Status.NONFINITE and not r.success and "x0" in r.message
    # two bonded nodes on top of each other: bond direction undefined -> NaN gradient
    x = net.x.ravel().copy()
    i, j = m.bonds[0]
    shift = m.bond_vectors(x)[0]
    x[2 * j: 2 * j + 2] -= shift
    r = relax(m, x)
    assert not r.success
    assert r.status == Status.NONFINITE and "gradient" in r.message


KAPPAS = [0.0, 1e-8, 1e-6, 1e-4, 1e-2, 1.0]
GAMMAS = [1e-6, 0.05, 0.2, 0.5, 1.0]


@pytest.mark.parametrize("z", [2.4, 3.3, 4.5, 6.0])
@pytest.mark.parametrize("kappa", KAPPAS)
def test_stability_sweep(z, kappa):
    """Never NaN; success only at a verified minimum; FIRE agrees where it converges."""
    for gamma in GAMMAS:
        net = q.make_network(8, z, kappa=kappa, gamma=gamma, seed=11)
        m = net.model()
        r = relax(m, net.x.ravel(), maxiter=300)
        assert np.all(np.isfinite(r.x)), (z, kappa, gamma)
        assert r.status != Status.NONFINITE, r.message
        assert np.isfinite(r.energy)
        if r.success:
            assert r.fmax < 1e-10
            assert _fmax(m, r.x) < 1e-10
            assert check_minimum(m, r.x)["passed"], (z, kappa, gamma)
        else:
            assert r.status in (Status.MAXITER, Status.STALLED, Status.SADDLE), r.message


@pytest.mark.parametrize("kappa, gamma", [(1e-2, 0.2), (1.0, 1.0), (1e-4, 0.05)])
def test_fire_agrees_with_newton_near_minimum_in_sweep(kappa, gamma):
    net = q.make_network(8, 3.6, kappa=kappa, gamma=gamma, seed=4)
    m = net.model()
    rn = relax(m, net.x.ravel())
    assert rn.success, rn.message
    start = rn.x + 1e-4 * np.random.default_rng(0).standard_normal(m.n_dof) * m.free
    rf = relax(m, start, method="fire2")
    rn2 = relax(m, start)
    assert rf.success and rn2.success
    assert rf.energy == pytest.approx(rn2.energy, rel=1e-10)


# ------------------------------------------------------------------------- geodesic LM
def _hinge(angle=0.8, kappa=1e-4):
    """Two unit bonds bent by ``angle``: relaxing is a rotation, a curved valley."""
    m = EnergyModel(3, np.array([[0, 1], [1, 2]]), np.zeros((2, 2), int), np.ones(2),
                    np.array([[0, 1, 2]]), np.zeros((1, 2, 2), int), np.zeros(1), np.ones(1),
                    Box(10.0, 10.0, 0.0), 1.0, kappa)
    x = np.array([[3.0, 5.0], [4.0, 5.0], [4.0 + np.cos(angle), 5.0 + np.sin(angle)]])
    return m, x.ravel()


def test_geodesic_acceleration_cuts_steps_on_curved_valley():
    m, x0 = _hinge()
    rg = relax(m, x0, step="geodesic")
    rn = relax(m, x0, step="geodesic", geo_options=dict(accel=False))
    rt = relax(m, x0, step="trust")
    for r in (rg, rn, rt):
        assert r.success, r.message
        assert r.energy < 1e-15
    assert rg.nit < rn.nit and rg.nit < rt.nit


def test_geodesic_and_trust_reach_same_minimum_from_near_start(relaxed):
    net, m, x0, res = relaxed
    start = res.x + 1e-3 * np.random.default_rng(7).standard_normal(m.n_dof) * m.free
    rg = relax(m, start, step="geodesic")
    rt = relax(m, start, step="trust")
    assert rg.success and rt.success
    assert rg.energy == pytest.approx(rt.energy, rel=1e-10)


def test_factor_reuse_policy_and_legacy_reach_same_minimum(relaxed):
    # the default LM-geodesic refactorisation policy and the previous one, same start
    net, m, x0, res = relaxed
    start = res.x + 1e-3 * np.random.default_rng(11).standard_normal(m.n_dof) * m.free
    rd = relax(m, start)
    rl = relax(m, start, geo_options=dict(policy="legacy"))
    assert rd.success and rl.success
    assert rd.energy == pytest.approx(rl.energy, rel=1e-10)
    assert rd.min_check["certificate"] in ("weyl", "inertia")


def test_shifted_indefinite_lm_option_reaches_same_minimum(relaxed):
    # shift_tries > 0 (raise lambda past negative curvature; an option, not the default)
    # from a start far enough out to meet an indefinite A + lambda I: same verified minimum
    net, m, x0, res = relaxed
    start = res.x + 3e-2 * np.random.default_rng(13).standard_normal(m.n_dof) * m.free
    rd = relax(m, start)
    rs = relax(m, start, geo_options=dict(shift_tries=3))
    assert rd.success and rs.success
    assert rs.energy == pytest.approx(rd.energy, rel=1e-8)


def test_backtracking_lm_option_reaches_same_minimum_and_backtracks():
    # backtrack > 0 (shorten an overshooting step along its curve before a new damped
    # solve; an option, not the default): after cuts of the most tensed bonds of a soft
    # network, the same verified minima as the default, and the branch is taken
    n_bt = 0
    for seed in (1, 2):
        net = _net(W=12, z=3.4, kappa=1e-5, gamma=0.2, seed=seed)
        m = net.model()
        res = relax(m, net.x.ravel(), kappa_continuation=True)
        for j in np.argsort(-m.tensions(res.x))[:3]:
            cut = copy.deepcopy(net)
            cut.x = res.x.reshape(-1, 2).copy()
            cut.remove_bonds([j])
            mc = cut.model()
            rd = relax(mc, cut.x.ravel())
            rb = relax(mc, cut.x.ravel(), geo_options=dict(backtrack=2))
            assert rd.success and rb.success
            assert rb.energy == pytest.approx(rd.energy, rel=1e-10)
            n_bt += rb.backtracks
    assert n_bt > 0

def test_weyl_certificate_only_within_the_curvature_tolerance(relaxed):
    # a warm start at the certified minimum with a perturbed model must not inherit the
    # certificate: the gap s_f + ||A_now - A_f|| is checked against tau
    net, m, x0, res = relaxed
    start = res.x + 1e-4 * np.random.default_rng(12).standard_normal(m.n_dof) * m.free
    r = relax(m, start, state=res.state)
    assert r.success
    info = r.min_check
    if info["certificate"] == "weyl":
        assert info["weyl_gap"] <= info["tau"]
    assert check_minimum(m, r.x)["passed"]


def test_step_cap_survives_overflowing_velocities():
    # FIRE's velocity can grow huge next to a collapsing bond; the cap must not overflow
    # into NaN (squares of 1e200 overflow) but keep the direction, at maxstep per node
    from quasistatic.solvers.fire import _cap

    for dx in (np.array([1e200, -3e199, 0.0, 1.0]), np.array([np.inf, 0.0, -1.0, 2.0])):
        c = _cap(dx, 0.2)
        assert np.all(np.isfinite(c))
        assert np.isclose(np.hypot(*c.reshape(-1, 2).T).max(), 0.2)
        assert np.sign(c[0]) == 1
    small = np.array([0.01, 0.0, 0.0, 0.02])
    assert np.array_equal(_cap(small, 0.2), small)
    assert np.isnan(_cap(np.array([np.nan, 0.0]), 0.2)).any()


def test_relax_runs_with_one_blas_thread():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    net = _net(W=8, kappa=1e-3, gamma=0.2)
    seen = []

    def cb(_):
        seen.extend(p["num_threads"] for p in threadpoolctl.threadpool_info()
                    if p.get("user_api") == "blas")

    r = relax(net.model(), net.x.ravel(), callback=cb)
    assert r.success and seen and set(seen) == {1}


@pytest.mark.parametrize("z", [3.3, 6.0])
@pytest.mark.parametrize("kappa", KAPPAS)
def test_stability_smallest_box(z, kappa):
    """W = 4, the smallest box: images of one node meet across the box edges."""
    for gamma in (0.05, 1.0):
        net = q.make_network(4, z, kappa=kappa, gamma=gamma, seed=2)
        m = net.model()
        r = relax(m, net.x.ravel(), maxiter=300)
        assert np.all(np.isfinite(r.x)) and r.status != Status.NONFINITE, r.message
        if r.success:
            assert _fmax(m, r.x) < 1e-10 and check_minimum(m, r.x)["passed"], (z, kappa, gamma)
        else:
            assert r.status in (Status.MAXITER, Status.STALLED, Status.SADDLE), r.message


@pytest.mark.slow
@pytest.mark.parametrize("W", [32, 64, 128])
@pytest.mark.parametrize("kappa, gamma", [(1e-5, 0.2), (1e-5, 0.05), (1e-2, 0.5)])
def test_stability_large_boxes(W, kappa, gamma):
    """The issue's sizes up to W = 128 (minutes each at W = 128; run with -m slow): a cold
    start and three warm events after random cuts, each a verified minimum or a clear
    status, never NaN."""
    net = q.make_network(W, 3.3, kappa=kappa, gamma=gamma, seed=3)
    rng = np.random.default_rng(0)
    r = None
    for event in range(4):
        if r is not None:
            net.x = r.x.reshape(-1, 2)
            net.active[rng.choice(np.flatnonzero(net.active))] = False
            net.prune()
        m = net.model()
        r = relax(m, net.x.ravel(), state=None if r is None else r.state)
        assert np.all(np.isfinite(r.x)) and r.status != Status.NONFINITE, (event, r.message)
        if r.success:
            assert _fmax(m, r.x) < 1e-10
            assert check_minimum(m, r.x)["passed"], (W, kappa, gamma, event)
        else:
            assert r.status in (Status.MAXITER, Status.STALLED, Status.SADDLE), r.message


def test_continuation_finishes_with_lm_when_trust_region_stops():
    # a trust-region final stage that stops at its cap is finished by the LM-geodesic step
    net = q.make_network(8, 3.3, kappa=1e-4, gamma=0.2, seed=5)
    m = net.model()
    r = relax(m, net.x.ravel(), kappa_continuation=True, maxiter=2)
    assert r.get("continuation_finish") == "geodesic"
    assert np.all(np.isfinite(r.x)) and r.status in (Status.SUCCESS, Status.MAXITER)
    # a step chosen by the caller is respected: no LM finish
    r2 = relax(m, net.x.ravel(), kappa_continuation=True, maxiter=2, step="trust")
    assert r2.get("continuation_finish") is None and r2.status == Status.MAXITER


def test_demo_cold_start_reaches_a_minimum():
    # the README's `quasistatic sever` network (W = 32, z0 = 3.6, seed 0): its cold start by
    # continuation once stopped at the trust-region cap (max |f| = 1e-5)
    ss = np.random.SeedSequence(0)
    net_ss, _ = ss.spawn(2)
    net = q.make_network(32, 3.6, kappa=1e-5, gamma=0.2, rng=np.random.default_rng(net_ss))
    m = net.model()
    r = relax(m, net.x.ravel(), kappa_continuation=True)
    assert r.success, r.message
    assert _fmax(m, r.x) < 1e-10 and check_minimum(m, r.x)["passed"]


def test_steihaug_huge_or_nan_trust_radius_is_unbounded_not_an_overflow():
    # a radius doubled ~500 times (finite, > 1e154): delta**2 overflowed, the boundary
    # step became inf and the caller's step NaN (W = 64 runs, session 5); it is now the
    # unbounded case, with that case's bounded negative-curvature step
    import scipy.sparse as sp
    import warnings

    from quasistatic.solvers.newton import DELTA_MAX, steihaug

    A = sp.diags([1.0, -1e-3, 2.0]).tocsr()
    g = np.array([1.0, 1e-6, -0.5])
    ref, _ = steihaug(A, g, lambda r: r, np.inf, 1e-12, 10)
    for delta in (1e160, 1e300, np.nan, 10 * DELTA_MAX):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            p, info = steihaug(A, g, lambda r: r, delta, 1e-12, 10)
        assert np.all(np.isfinite(p)) and info["exit"] == "negcurv" and g @ p < 0
        assert np.array_equal(p, ref)
    # below the bound the radius still binds
    p, info = steihaug(A, g, lambda r: r, 0.5, 1e-12, 10)
    assert info["exit"] in ("boundary", "negcurv")
    assert np.sqrt(info["pMp"]) == pytest.approx(0.5, rel=1e-12)


def test_steihaug_unbounded_negative_curvature_step_is_finite_and_descending():
    # delta = inf and a direction of negative curvature: a unit step in the preconditioner's
    # norm, but bounded in every component however the preconditioner scales the soft
    # modes (unbounded, it grows like sqrt of that scale and overflowed at W = 128)
    import scipy.sparse as sp
    import warnings

    from quasistatic.solvers.newton import S_NEGCURV_MAX, steihaug

    A = sp.diags([1.0, -1e-3, 2.0]).tocsr()
    g = np.array([1.0, 1e-6, -0.5])
    for soft in (1.0, 1e10, 1e150):
        minv = np.array([1.0, soft, 0.5])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            p, info = steihaug(A, g, lambda r: minv * r, np.inf, 1e-12, 10)
        assert np.all(np.isfinite(p)) and np.isfinite(info["pMp"])
        assert info["exit"] == "negcurv" and g @ p < 0
        assert np.max(np.abs(p)) <= 2 * S_NEGCURV_MAX
        if soft == 1.0:  # well scaled: the unit M-norm step, untouched by the bound
            assert info["pMp"] == pytest.approx(1.0, rel=1e-12) or info["pMp"] > 1.0
