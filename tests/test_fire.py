"""FIRE / FIRE 2.0 (quasistatic.solvers.fire): the buffered loop against the textbook loop,
the per-node force criterion, the gradient fast paths.  Fast (a few seconds)."""
from __future__ import annotations

import copy

import numpy as np
import pytest

import quasistatic as q
from quasistatic.solvers import Status, fire, relax
from quasistatic.solvers.fire import COMPILED, _cap, force_norm


# ----------------------------------------------------------------------------- reference
def _reference_fire(model, x0, *, ftol=1e-10, maxiter=200_000, variant="fire2", dt=0.1,
                    dtmax=0.5, dtmin=2e-3, maxstep=0.2, n_delay=20, f_inc=1.1, f_dec=0.5,
                    alpha0=0.25, f_alpha=0.99, n_uphill_max=2000, initial_delay=True):
    """The FIRE loop as it was before the buffered rewrite, written as the papers state it
    (F = -g, temporaries everywhere, fmax = max |F| over free DOFs each step).  Returns
    (x, steps, status)."""
    free = np.asarray(model.free, bool)

    def fmax(g):
        return float(np.max(np.abs(g[free]))) if np.any(free) else 0.0

    x = np.array(x0, dtype=float, copy=True)
    v = np.zeros_like(x)
    g = model.gradient(x)
    g[~free] = 0.0
    alpha, n_pos, n_neg = alpha0, 0, 0
    status = Status.MAXITER
    it = 0
    x_ok = x.copy()
    for it in range(1, maxiter + 1):
        fm = fmax(g)
        if not np.isfinite(fm):
            status = Status.NONFINITE
            x = x_ok
            break
        x_ok[:] = x
        if fm < ftol:
            status = Status.SUCCESS
            it -= 1
            break
        F = -g
        P = float(F @ v)
        if variant == "fire2":
            if P > 0.0:
                n_pos += 1
                n_neg = 0
                if n_pos > n_delay:
                    dt = min(dt * f_inc, dtmax)
                    alpha *= f_alpha
            else:
                n_pos = 0
                n_neg += 1
                if n_neg > n_uphill_max:
                    status = Status.STALLED
                    break
                if not (initial_delay and it < n_delay):
                    if dt * f_dec >= dtmin:
                        dt *= f_dec
                    alpha = alpha0
                x -= 0.5 * dt * v
                v[:] = 0.0
            v += dt * F
            vn, fn = np.linalg.norm(v), np.linalg.norm(F)
            if fn > 0.0:
                v = (1.0 - alpha) * v + alpha * (vn / fn) * F
        else:
            if P > 0.0:
                vn, fn = np.linalg.norm(v), np.linalg.norm(F)
                v = (1.0 - alpha) * v + alpha * (vn / fn) * F
                if n_pos > n_delay:
                    dt = min(dt * f_inc, dtmax)
                    alpha *= f_alpha
                n_pos += 1
            else:
                v[:] = 0.0
                dt *= f_dec
                alpha = alpha0
                n_pos = 0
            v += dt * F
        x += _cap(dt * v, maxstep)
        g = model.gradient(x)
        g[~free] = 0.0
    return x, it, status


def _node_fmax(model, x):
    g = np.where(model.free, model.gradient(x), 0.0).reshape(-1, 2)
    return float(np.sqrt((g * g).sum(1)).max())


@pytest.fixture(scope="module")
def cut_scene():
    """A relaxed W = 12 network with one load-bearing bond cut (frozen DOFs appear)."""
    net = q.make_network(12, 3.3, kappa=1e-3, gamma=0.2, seed=4)
    m = net.model()
    r = relax(m, net.x.ravel(), ftol=1e-10)
    assert r.success
    tau = m.tensions(r.x)
    b = np.flatnonzero(net.active)[int(np.argmax(np.abs(tau)))]
    net.x[:] = r.x.reshape(-1, 2)
    net.remove_bonds([b])
    m2 = net.model()
    assert (~m2.free).any()
    return m2, r.x.copy()


class _IntoOnly:
    """A problem offering gradient_into(x, out) -> out (values: the model's gradient)."""

    def __init__(self, model):
        self.m, self.free, self.n_dof = model, model.free, model.n_dof
        self.calls = 0

    def gradient_into(self, x, out):
        self.calls += 1
        out[:] = self.m.gradient(x)
        return out

    def gradient(self, x):  # pragma: no cover - must not be used when gradient_into exists
        raise AssertionError("gradient() called although gradient_into exists")

    def energy(self, x):
        return self.m.energy(x)


class _GradientOnly:
    """A problem with gradient(x) only (the plain interface)."""

    def __init__(self, model):
        self.m, self.free, self.n_dof = model, model.free, model.n_dof

    def gradient(self, x):
        return self.m.gradient(x)

    def energy(self, x):
        return self.m.energy(x)


# ----------------------------------------------------------------------------- identity
@pytest.mark.parametrize("variant", ["fire", "fire2"])
@pytest.mark.parametrize("fast", [True, False])
def test_numpy_loop_is_bit_identical_to_reference(cut_scene, variant, fast):
    # the buffered numpy loop changed no arithmetic: F = -g folded into sign flips (exact),
    # the same dot products, the cap's scaling only where the exact rule scales.  Same
    # positions to the last bit, after a fixed number of steps and at convergence, on the
    # model's compiled gradient (energy_gradient_into) and on its numpy path (gradient)
    m, x0 = cut_scene
    m = copy.copy(m)
    m.fast = fast and getattr(m, "fast", False)
    for maxiter, ftol in ((300, 1e-10), (200_000, 1e-10)):
        xr, itr, sr = _reference_fire(m, x0, ftol=ftol, maxiter=maxiter, variant=variant)
        r = fire(m, x0, ftol=ftol, maxiter=maxiter, variant=variant, compiled=False,
                 check_minimum=False)
        assert np.array_equal(r.x, xr)
        assert r.fire_iters == itr and r.status == sr
    assert sr == Status.SUCCESS


@pytest.mark.skipif(not COMPILED, reason="numba not installed")
@pytest.mark.parametrize("variant", ["fire", "fire2"])
@pytest.mark.parametrize("fnorm", ["component", "node"])
def test_compiled_step_follows_the_reference(cut_scene, variant, fnorm):
    # the compiled step applies the same operations per element; only its dot products
    # sum in another order than BLAS.  The first 100 steps agree to 1e-12 (FIRE amplifies
    # rounding differences later, ~1.5x per step at dt = dtmax); both converge to the same
    # minimum in nearly the same number of steps
    m, x0 = cut_scene
    for k in (1, 10, 100):
        xr, _, _ = _reference_fire(m, x0, ftol=0.0, maxiter=k, variant=variant) \
            if fnorm == "component" else (fire(m, x0, ftol=0.0, maxiter=k, variant=variant,
                                               fnorm=fnorm, compiled=False).x, 0, 0)
        r = fire(m, x0, ftol=0.0, maxiter=k, variant=variant, fnorm=fnorm, compiled=True)
        assert np.abs(r.x - xr).max() < 1e-12
        assert r.fire_iters == k
    a = fire(m, x0, variant=variant, fnorm=fnorm, compiled=False, check_minimum=False)
    b = fire(m, x0, variant=variant, fnorm=fnorm, compiled=True, check_minimum=False)
    assert a.success and b.success
    assert b.energy == pytest.approx(a.energy, rel=1e-12)
    assert abs(b.fire_iters - a.fire_iters) <= 0.02 * a.fire_iters
    assert b.fmax < 1e-10 and force_norm(m.gradient(b.x), m.free, fnorm) == b.fmax


@pytest.mark.parametrize("variant", ["fire", "fire2"])
@pytest.mark.parametrize("compiled", [False, None])
def test_gradient_paths_are_bit_identical(cut_scene, variant, compiled):
    m, x0 = cut_scene
    kw = dict(ftol=1e-9, variant=variant, compiled=compiled, check_minimum=False)
    r0 = fire(m, x0, **kw)
    p = _IntoOnly(m)
    r1 = fire(p, x0, **kw)
    r2 = fire(_GradientOnly(m), x0, **kw)
    assert r0.success and p.calls == r1.nfev - 1
    for r in (r1, r2):
        assert np.array_equal(r.x, r0.x) and r.fire_iters == r0.fire_iters


def test_step_cap_matches_reference_when_active(cut_scene, monkeypatch):
    # a tiny maxstep makes the cap act on many steps: still bit-identical
    import importlib

    F = importlib.import_module("quasistatic.solvers.fire")  # the module, not the function

    m, x0 = cut_scene
    x1 = x0 + 0.05 * np.random.default_rng(3).standard_normal(len(x0)) * m.free
    scaled = []

    def counting_cap(dx, maxstep):
        out = _cap(dx, maxstep)
        scaled.append(out is not dx)
        return out

    monkeypatch.setattr(F, "_cap", counting_cap)
    for variant in ("fire", "fire2"):
        scaled.clear()
        xr, itr, _ = _reference_fire(m, x1, maxiter=400, variant=variant, maxstep=1e-3)
        r = fire(m, x1, maxiter=400, variant=variant, maxstep=1e-3, compiled=False,
                 check_minimum=False)
        assert np.array_equal(r.x, xr) and r.fire_iters == itr
        assert sum(scaled) > 50
        if COMPILED:  # the compiled step's own cap: same steps to rounding
            rc = fire(m, x1, maxiter=400, variant=variant, maxstep=1e-3, compiled=True,
                      check_minimum=False)
            # its dot products sum in another order, and FIRE amplifies rounding-level
            # differences step by step (docs/performance.md): measured 2e-13 .. 1.6e-12
            # after these 400 steps, depending on the start's last bits
            assert np.abs(rc.x - xr).max() < 1e-10


@pytest.mark.parametrize("compiled", [False, None])
def test_x0_not_modified_and_callback_gets_copies(cut_scene, compiled):
    m, x0 = cut_scene
    keep = x0.copy()
    seen = []
    fire(m, x0, maxiter=5, callback=lambda r: seen.append(r.x), compiled=compiled,
         check_minimum=False)
    assert np.array_equal(x0, keep)
    assert len(seen) == 5 and not any(np.array_equal(seen[0], s) for s in seen[1:])


# ----------------------------------------------------------------------------- criteria
@pytest.mark.parametrize("compiled", [False, None])
def test_node_criterion_stops_only_when_every_node_is_below_ftol(cut_scene, compiled):
    m, x0 = cut_scene
    ftol = 1e-8
    trace = []
    r = fire(m, x0, ftol=ftol, fnorm="node", check_minimum=False, compiled=compiled,
             callback=lambda res: trace.append(res.fmax))
    assert r.success and r.fnorm == "node"
    node = _node_fmax(m, r.x)
    assert node < ftol and r.fmax == pytest.approx(node, rel=1e-12)
    # the per-step measure it stopped on is the per-node norm: never below ftol before
    assert trace[-1] < ftol and min(trace[:-1]) >= ftol
    # the component criterion at the same ftol stops no later, on the same path: the
    # criterion changes only where the run stops
    rc = fire(m, x0, ftol=ftol, fnorm="component", check_minimum=False, compiled=compiled)
    assert rc.success and rc.fire_iters <= r.fire_iters
    assert force_norm(m.gradient(rc.x), m.free) < ftol
    rn = fire(m, x0, ftol=0.0, maxiter=rc.fire_iters, fnorm="node", check_minimum=False,
              compiled=compiled)
    assert np.array_equal(rn.x, rc.x)


def test_node_norm_is_between_one_and_sqrt2_component(cut_scene):
    m, x0 = cut_scene
    g = m.gradient(x0)
    c, n = force_norm(g, m.free, "component"), force_norm(g, m.free, "node")
    assert c <= n <= np.sqrt(2.0) * c * (1 + 1e-15)
    assert n == pytest.approx(_node_fmax(m, x0), rel=1e-14)
    assert force_norm(np.array([3.0, -4.0, 1.0, 0.0])) == 4.0
    assert force_norm(np.array([3.0, -4.0, 1.0, 0.0]), fnorm="node") == 5.0
    assert np.isnan(force_norm(np.array([np.nan, 0.0])))
    assert np.isnan(force_norm(np.array([np.nan, 0.0]), fnorm="node"))
    with pytest.raises(ValueError, match="fnorm"):
        force_norm(g, fnorm="max")


def test_bad_fnorm_raises(cut_scene):
    m, x0 = cut_scene
    with pytest.raises(ValueError, match="fnorm"):
        fire(m, x0, fnorm="l2")


@pytest.mark.parametrize("variant", ["fire", "fire2"])
@pytest.mark.parametrize("fnorm", ["component", "node"])
def test_same_minimum_from_near_start(variant, fnorm):
    net = q.make_network(12, 3.3, kappa=1e-2, gamma=0.1, seed=5)
    m = net.model()
    r0 = relax(m, net.x.ravel())
    assert r0.success
    start = r0.x + 1e-3 * np.random.default_rng(1).standard_normal(m.n_dof) * m.free
    rn = relax(m, start, method="newton")
    rf = relax(m, start, method=variant, fnorm=fnorm)
    assert rn.success and rf.success, rf.message
    assert rf.energy == pytest.approx(rn.energy, rel=1e-10)
    assert rf.fmax < 1e-10 and rf.fnorm == fnorm


@pytest.mark.parametrize("compiled", [False, None])
def test_nonfinite_gradient_returns_last_finite_state(cut_scene, compiled):
    m, x0 = cut_scene

    class Breaks(_GradientOnly):
        def __init__(self, model, after):
            super().__init__(model)
            self.n, self.after = 0, after

        def gradient(self, x):
            self.n += 1
            g = self.m.gradient(x)
            if self.n > self.after:
                g[7] = np.nan
            return g

    xr, itr, sr = _reference_fire(Breaks(m, 50), x0, maxiter=1000)
    r = fire(Breaks(m, 50), x0, maxiter=1000, compiled=compiled, check_minimum=False)
    assert sr == Status.NONFINITE and r.status == Status.NONFINITE
    assert "step 51" in r.message
    if compiled is False:
        assert np.array_equal(r.x, xr)
    else:
        assert np.abs(r.x - xr).max() < 1e-12
    assert np.isfinite(r.fmax)
    # non-finite at the start: x0 itself is returned
    r = fire(Breaks(m, 0), x0, maxiter=10, compiled=compiled, check_minimum=False)
    assert r.status == Status.NONFINITE and np.array_equal(r.x, x0)
