"""FIRE (Bitzek et al. 2006) and FIRE 2.0 (Guenole et al. 2020) minimisers.

Unit masses; time in units of sqrt(m l0 / mu).  The stiffest normal mode of these networks
has omega^2 <= max row sum of |H| ~ 12 mu/l0, so semi-implicit Euler is stable for dt below
~0.5; ``dtmax`` defaults to 0.5 and every step is capped at ``maxstep`` (l0) per node.

Cost per iteration: one gradient plus the vector work of the step, either one compiled
numba call (:func:`_step_py`, the default when numba is installed) or about ten numpy calls
into preallocated buffers (``compiled=False``; bit-identical to the textbook formulas).  The
solver sees only the problem: it calls ``model.gradient_into(x, out) -> out`` or
``model.energy_gradient_into(x, out) -> (E, out)`` when the model has one (writing into
buffers FIRE owns), else ``model.gradient(x)``.  validation/bench_fire.py compares the time
per iteration with a compiled C++ FIRE on the same network (docs/performance.md, FIRE).
"""
from __future__ import annotations

import math
import time

import numpy as np

from .result import MESSAGES, RelaxResult, Status

FNORMS = ("component", "node")
#: a node's step length is at most sqrt(2) times its largest component (plus rounding)
_SQRT2_UP = math.sqrt(2.0) * (1.0 + 1e-12)
#: slack on norm bounds: far above the rounding of a dot product of 2N terms
_UP = 1.0 + 1e-12
#: slack on the lower bound |g|^2/n of fmax^2: above the rounding of |g|^2 for n < 1e6
_LB_UP = 1.0 + 1e-9
_maxr, _minr = np.maximum.reduce, np.minimum.reduce


def _fmax_component(g):
    """max |g_a| in two reductions and no temporary; NaN if ``g`` holds a NaN."""
    if len(g) == 0:
        return 0.0
    hi, lo = float(_maxr(g)), float(_minr(g))
    return hi if hi >= -lo else -lo  # NaN: both are NaN, the comparison is False


def _fmax_node(g, sq, node):
    """max over nodes of sqrt(g_x^2 + g_y^2), using buffers ``sq`` (2N,) and ``node`` (N,)."""
    if len(g) == 0:
        return 0.0
    np.multiply(g, g, out=sq)
    np.add(sq[0::2], sq[1::2], out=node)
    return math.sqrt(float(_maxr(node)))  # sqrt(NaN) = NaN, sqrt(inf) = inf


def force_norm(g, free=None, fnorm="component"):
    """The force measure FIRE stops on: max |component| or max per-node Euclidean norm.

    ``g`` is a flat (2N,) gradient; ``free`` (2N,) bool masks DOFs that count (frozen DOFs
    are ignored).
    """
    g = np.asarray(g, float)
    if free is not None:
        g = np.where(free, g, 0.0)
    if fnorm == "component":
        return _fmax_component(g)
    if fnorm == "node":
        return _fmax_node(g, np.empty_like(g), np.empty(len(g) // 2))
    raise ValueError(f"fnorm must be one of {FNORMS}, got {fnorm!r}")


def _gradient_into(model):
    """The model's buffer-writing gradient ``f(x, out) -> out``, or None.

    ``gradient_into(x, out) -> out`` if the problem has it, else
    ``energy_gradient_into(x, out) -> (E, out)`` with the energy dropped; problems with
    neither are called through ``gradient(x)``.  A problem can switch its fast path off
    with a false ``fast`` attribute (then ``gradient`` is its reference path)."""
    if not getattr(model, "fast", True):
        return None
    f = getattr(model, "gradient_into", None)
    if f is not None:
        return f
    eg = getattr(model, "energy_gradient_into", None)
    if eg is not None:
        def f(x, out):
            return eg(x, out)[1]
        return f
    return None


def _cap(dx, maxstep):
    """Scale dx so that no node moves more than ``maxstep``.

    Safe for huge (even infinite) components, as FIRE's velocity can reach near a collapsing
    bond (forces ~ 1/length^2): the node lengths are taken of ``dx`` scaled by its largest
    component, and infinite components keep only their sign.  NaN stays NaN (the caller
    detects it)."""
    if len(dx) == 0:
        return dx
    a = float(np.max(np.abs(dx)))
    if a == 0.0 or np.isnan(a):
        return dx
    if np.isinf(a):
        dx = np.where(np.isinf(dx), np.sign(dx), 0.0)
        a = 1.0
    u = dx / a
    m = a * float(np.sqrt(u[0::2] ** 2 + u[1::2] ** 2).max())
    return dx * (maxstep / m) if m > maxstep else dx


# ---------------------------------------------------------------------------------------
# the compiled step (numba): everything of one FIRE iteration except the gradient
# ---------------------------------------------------------------------------------------
try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a dependency; the numpy loop stays
    _nb = None

#: True when the compiled FIRE step is available (numba installed)
COMPILED = _nb is not None

# codes returned by _step
_STEPPED, _CONVERGED, _NONFINITE, _STALLED = 0, 1, 2, 3
# st (state, float64): dt, alpha, n_pos, n_neg
# prm (float64): dtmax, dtmin, maxstep, f_inc, f_dec, alpha0, f_alpha, n_delay,
#                n_uphill_max, initial_delay, fire2, node, thr, target


def _step_py(x, xn, v, g, frozen, st, prm, it):
    """One FIRE / FIRE 2.0 iteration after the gradient ``g`` at ``x``: the stop test, the
    velocity update and mixing, the step into ``xn`` (capped).  Returns a code (_STEPPED:
    ``xn`` holds the new positions; _CONVERGED, _NONFINITE, _STALLED: nothing moved except
    what the caller discards).  The same rules, in the same order, as the numpy loop; dot
    products are sums of four interleaved partial sums, so rounding differs from BLAS."""
    n = x.shape[0]
    for a in frozen:
        g[a] = 0.0
    dt, alpha, n_pos, n_neg = st[0], st[1], st[2], st[3]
    dtmax, dtmin, maxstep, f_inc, f_dec = prm[0], prm[1], prm[2], prm[3], prm[4]
    alpha0, f_alpha, n_delay, n_uphill_max = prm[5], prm[6], prm[7], prm[8]
    initial_delay, fire2, node, thr, target = prm[9] > 0.5, prm[10] > 0.5, prm[11] > 0.5, \
        prm[12], prm[13]
    # g.v and g.g in one pass
    s0 = s1 = s2 = s3 = 0.0
    q0 = q1 = q2 = q3 = 0.0
    i = 0
    while i + 4 <= n:
        s0 += g[i] * v[i]
        s1 += g[i + 1] * v[i + 1]
        s2 += g[i + 2] * v[i + 2]
        s3 += g[i + 3] * v[i + 3]
        q0 += g[i] * g[i]
        q1 += g[i + 1] * g[i + 1]
        q2 += g[i + 2] * g[i + 2]
        q3 += g[i + 3] * g[i + 3]
        i += 4
    while i < n:
        s0 += g[i] * v[i]
        q0 += g[i] * g[i]
        i += 1
    gv = (s0 + s1) + (s2 + s3)
    gg = (q0 + q1) + (q2 + q3)
    if not (thr <= gg < math.inf):
        # the stop test proper (|g|^2 / n cannot decide it, or |g|^2 is not finite)
        fm = 0.0
        bad = False
        if node:
            for a in range(0, n - 1, 2):
                s = g[a] * g[a] + g[a + 1] * g[a + 1]
                if not s <= fm:
                    if s > fm:
                        fm = s
                    else:
                        bad = True
            fm = math.sqrt(fm)
        else:
            for a in range(n):
                s = abs(g[a])
                if not s <= fm:
                    if s > fm:
                        fm = s
                    else:
                        bad = True
        if bad or not math.isfinite(fm):
            return _NONFINITE
        if fm < target:
            return _CONVERGED
    P = -gv
    back = False
    if fire2:
        if P > 0.0:
            n_pos += 1.0
            n_neg = 0.0
            if n_pos > n_delay:
                dt = min(dt * f_inc, dtmax)
                alpha *= f_alpha
        else:
            n_pos = 0.0
            n_neg += 1.0
            if n_neg > n_uphill_max:
                st[2], st[3] = n_pos, n_neg
                return _STALLED
            if not (initial_delay and it < n_delay):
                if dt * f_dec >= dtmin:
                    dt *= f_dec
                alpha = alpha0
            h = 0.5 * dt
            for a in range(n):
                xn[a] = x[a] - h * v[a]
                v[a] = 0.0
            back = True
        # v += dt F, |v|^2 in the same pass
        q0 = q1 = q2 = q3 = 0.0
        i = 0
        while i + 4 <= n:
            w0 = v[i] - dt * g[i]
            w1 = v[i + 1] - dt * g[i + 1]
            w2 = v[i + 2] - dt * g[i + 2]
            w3 = v[i + 3] - dt * g[i + 3]
            v[i], v[i + 1], v[i + 2], v[i + 3] = w0, w1, w2, w3
            q0 += w0 * w0
            q1 += w1 * w1
            q2 += w2 * w2
            q3 += w3 * w3
            i += 4
        while i < n:
            v[i] = v[i] - dt * g[i]
            q0 += v[i] * v[i]
            i += 1
        vn = math.sqrt((q0 + q1) + (q2 + q3))
        fn = math.sqrt(gg)
        if fn > 0.0:
            c1, c2 = 1.0 - alpha, alpha * (vn / fn)
            for a in range(n):
                v[a] = c1 * v[a] - c2 * g[a]
        # |v| after mixing <= vn (a convex combination of two vectors of norm vn)
    else:
        if P > 0.0:
            q0 = q1 = q2 = q3 = 0.0
            i = 0
            while i + 4 <= n:
                q0 += v[i] * v[i]
                q1 += v[i + 1] * v[i + 1]
                q2 += v[i + 2] * v[i + 2]
                q3 += v[i + 3] * v[i + 3]
                i += 4
            while i < n:
                q0 += v[i] * v[i]
                i += 1
            vn0 = math.sqrt((q0 + q1) + (q2 + q3))
            c1, c2 = 1.0 - alpha, alpha * (vn0 / math.sqrt(gg))
            # dt and alpha change after the mixing, before v += dt F (Bitzek et al.)
            if n_pos > n_delay:
                dt = min(dt * f_inc, dtmax)
                alpha *= f_alpha
            n_pos += 1.0
            q0 = 0.0
            for a in range(n):
                w = (c1 * v[a] - c2 * g[a]) - dt * g[a]
                v[a] = w
                q0 += w * w
            vn = math.sqrt(q0)
        else:
            dt *= f_dec
            alpha = alpha0
            n_pos = 0.0
            q0 = 0.0
            for a in range(n):
                w = 0.0 - dt * g[a]
                v[a] = w
                q0 += w * w
            vn = math.sqrt(q0)
    st[0], st[1], st[2], st[3] = dt, alpha, n_pos, n_neg
    # the step dt v into xn (from x, or from xn after the half step back), capped so that
    # no node moves more than maxstep (as _cap; skipped while |dt v| < maxstep)
    scale = 1.0
    if not dt * vn * _UP < maxstep:
        amax = 0.0
        for a in range(n):
            s = abs(dt * v[a])
            if not s <= amax:
                amax = s  # NaN: stays NaN below, detected at the next gradient
        if amax != 0.0 and not math.isnan(amax):
            if math.isinf(amax):
                # infinite components keep their sign only, as in _cap
                m2 = 0.0
                for a in range(0, n - 1, 2):
                    ux = dt * v[a]
                    uy = dt * v[a + 1]
                    ux = (1.0 if ux > 0 else -1.0) if math.isinf(ux) else 0.0
                    uy = (1.0 if uy > 0 else -1.0) if math.isinf(uy) else 0.0
                    s = ux * ux + uy * uy
                    if s > m2:
                        m2 = s
                m = math.sqrt(m2)
                c = maxstep / m
                for a in range(n):
                    u = dt * v[a]
                    u = ((1.0 if u > 0 else -1.0) if math.isinf(u) else 0.0)
                    xn[a] = (xn[a] if back else x[a]) + u * c
                return _STEPPED
            m2 = 0.0
            for a in range(0, n - 1, 2):
                ux = (dt * v[a]) / amax
                uy = (dt * v[a + 1]) / amax
                s = ux * ux + uy * uy
                if s > m2:
                    m2 = s
            m = amax * math.sqrt(m2)
            if m > maxstep:
                scale = maxstep / m
    src = xn if back else x
    if scale == 1.0:
        for a in range(n):
            xn[a] = src[a] + dt * v[a]
    else:
        for a in range(n):
            xn[a] = src[a] + (dt * v[a]) * scale
    return _STEPPED


if _nb is not None:
    _step = _nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(_step_py)
else:  # pragma: no cover
    _step = None


def fire(model, x0, *, ftol=1e-10, maxiter=200_000, variant="fire2", dt=0.1, dtmax=0.5,
         dtmin=2e-3, maxstep=0.2, n_delay=20, f_inc=1.1, f_dec=0.5, alpha0=0.25,
         f_alpha=0.99, n_uphill_max=2000, initial_delay=True, stop_fmax=None,
         fnorm="component", compiled=None, callback=None, check_minimum=True,
         curvature_tol=1e-10):
    """Minimise ``model`` from ``x0`` (flat (2N,)) with FIRE or FIRE 2.0.

    ``variant="fire2"`` (default): semi-implicit Euler, velocity mixing after the velocity
    update, half a step back and ``v = 0`` when ``P = F.v <= 0``, ``dt`` bounded by
    ``[dtmin, dtmax]``, no ``dt`` growth during the first ``n_delay`` steps after a reset,
    stop after ``n_uphill_max`` consecutive uphill steps (LAMMPS defaults).
    ``variant="fire"``: the original scheme (mixing before the Euler step, ``v = 0`` and
    ``dt *= f_dec`` on ``P <= 0``).

    Stop criterion: the force measure ``fmax`` < ``ftol`` (or < ``stop_fmax``, used by the
    Newton fallback), checked before every step, or ``maxiter`` steps.  ``fnorm`` chooses
    the measure, over free DOFs only:

    * ``"component"`` (default): ``max_a |F_a|``, the largest Cartesian force component
      (what :func:`quasistatic.solvers.relax` means by ``ftol`` everywhere);
    * ``"node"``: ``max_i sqrt(F_ix^2 + F_iy^2)``, the largest per-node force norm (LAMMPS'
      ``fmax`` / ASE's ``fmax`` criterion).  It is between 1 and sqrt(2) times the component
      measure, so it is the stricter one at the same ``ftol``.

    The result's ``fmax`` is the chosen measure at the final positions and ``fnorm`` names
    it.  Returns a :class:`RelaxResult` (``fire_iters`` steps).  If a step produces a
    non-finite gradient the run stops with status NONFINITE (the message names the step)
    and returns the last positions with a finite gradient.

    ``compiled``: None (default) runs each iteration's vector work (stop test, velocity
    update and mixing, capped step) as one compiled numba call when numba is installed,
    False the numpy loop (the reference: the papers' formulas with the same floating-point
    operations as written, F = -g folded in by exact sign flips), True requires numba.  The
    two follow the same rules; the compiled step sums its dot products in another order
    than BLAS, so the trajectories agree to rounding at first and then drift apart at
    FIRE's own rate of amplifying rounding differences (~1.5x per step at dt = dtmax), to
    the same minimum (validation/bench_fire.py, tests/test_fire.py).

    The model is used only through its gradient, ``energy(x)`` once at the end and
    ``free``.  The gradient is written into FIRE's own buffers when the model offers
    ``gradient_into(x, out) -> out`` or ``energy_gradient_into(x, out) -> (E, out)``, else
    taken from ``gradient(x)``; either way the steps are the same to the last bit as long as
    the gradients are.  A callback receives a copy of ``x``.
    """
    if variant not in ("fire", "fire2"):
        raise ValueError(f"variant must be 'fire' or 'fire2', got {variant!r}")
    if fnorm not in FNORMS:
        raise ValueError(f"fnorm must be one of {FNORMS}, got {fnorm!r}")
    if compiled and not COMPILED:
        raise RuntimeError("fire(compiled=True) needs numba")
    use_kernel = COMPILED if compiled is None else bool(compiled)
    t0 = time.perf_counter()
    free = np.asarray(model.free, bool)
    frozen = np.flatnonzero(~free)
    has_frozen = len(frozen) > 0
    grad_into = _gradient_into(model)
    x = np.array(x0, dtype=float, copy=True).reshape(-1)
    n = len(x)
    # buffers: x/g double-buffered (the last finite state is kept without copying)
    xb = np.empty(n)
    v = np.zeros(n)
    tmp = np.empty(n)
    dx = np.empty(n)
    node = np.empty(n // 2)
    if grad_into is not None:
        g = grad_into(x, np.empty(n))
        gb = np.empty(n)
    else:
        g = np.ascontiguousarray(model.gradient(x), dtype=float)
        gb = None
    if has_frozen:
        g[frozen] = 0.0
    if fnorm == "component":
        def measure(gg):
            return _fmax_component(gg)
    else:
        def measure(gg):
            return _fmax_node(gg, tmp, node)
    nfev = 1
    alpha, n_pos, n_neg = alpha0, 0, 0
    target = ftol if stop_fmax is None else max(ftol, stop_fmax)
    status = Status.MAXITER
    where = ""
    it = 0
    fire2 = variant == "fire2"
    n_count = int(free.sum()) if fnorm == "component" else int((free[0::2] | free[1::2]).sum())
    inf = math.inf
    thr = n_count * target * target * _LB_UP if n_count else inf
    isfinite, sqrt = math.isfinite, math.sqrt
    multiply, subtract, add = np.multiply, np.subtract, np.add
    # (x, g): current state, finite at the top of each iteration; (xb, gb): the previous
    if use_kernel:
        st = np.array([dt, alpha0, 0.0, 0.0])
        prm = np.array([dtmax, dtmin, maxstep, f_inc, f_dec, alpha0, f_alpha, n_delay,
                        n_uphill_max, float(bool(initial_delay)), float(fire2),
                        float(fnorm == "node"), thr, target])
        frozen_k = np.ascontiguousarray(frozen, dtype=np.int64)
        for it in range(1, maxiter + 1):
            code = _step(x, xb, v, g, frozen_k, st, prm, it)
            if code != _STEPPED:
                if code == _CONVERGED:
                    status = Status.SUCCESS
                    it -= 1
                elif code == _NONFINITE:
                    status, where = Status.NONFINITE, f"gradient at FIRE step {it}"
                    if it > 1:
                        x, g = xb, gb
                else:
                    status = Status.STALLED
                break
            if grad_into is not None:
                gb = grad_into(xb, gb)
            else:
                gb = np.ascontiguousarray(model.gradient(xb), dtype=float)
            x, xb = xb, x
            g, gb = gb, g
            nfev += 1
            if callback is not None:
                if has_frozen:
                    g[frozen] = 0.0
                try:
                    callback(RelaxResult(x=x.copy(), fmax=measure(g), nit=it, fire_iters=it))
                except StopIteration:
                    status = Status.CALLBACK
                    break
    else:  # the numpy loop
        for it in range(1, maxiter + 1):
            # the stop test: |g|^2 / n is a lower bound of fmax^2 (n free components, or free
            # nodes for the node measure), so while |g|^2 >= thr the test fails for sure and
            # the (finite) |g|^2 needed below anyway replaces the pass for fmax
            gg = float(g.dot(g))
            if not thr <= gg < inf:
                fm = measure(g)
                if not isfinite(fm):
                    status, where = Status.NONFINITE, f"gradient at FIRE step {it}"
                    if it > 1:
                        x, g = xb, gb
                    break
                if fm < target:
                    status = Status.SUCCESS
                    it -= 1
                    break
            # F = -g throughout: every product with F is written as a product with g and a
            # sign flip, which is exact, so the trajectory is that of the textbook formulas
            P = -float(g.dot(v))
            back = False
            if fire2:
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
                    # x - dt/2 v, into the spare buffer (x stays the last finite state)
                    multiply(v, 0.5 * dt, out=tmp)
                    subtract(x, tmp, out=xb)
                    back = True
                    v.fill(0.0)
                multiply(g, dt, out=tmp)
                subtract(v, tmp, out=v)                     # v += dt F
                vn, fn = sqrt(float(v.dot(v))), sqrt(gg)
                if fn > 0.0:
                    multiply(v, 1.0 - alpha, out=v)         # v = (1 - a) v + a |v|/|F| F
                    multiply(g, alpha * (vn / fn), out=tmp)
                    subtract(v, tmp, out=v)
                # |v| after mixing <= vn: a convex combination of two vectors of norm vn
                vbound = vn
            else:
                if P > 0.0:
                    vn, fn = sqrt(float(v.dot(v))), sqrt(gg)
                    multiply(v, 1.0 - alpha, out=v)
                    multiply(g, alpha * (vn / fn), out=tmp)
                    subtract(v, tmp, out=v)
                    if n_pos > n_delay:
                        dt = min(dt * f_inc, dtmax)
                        alpha *= f_alpha
                    n_pos += 1
                else:
                    v.fill(0.0)
                    dt *= f_dec
                    alpha = alpha0
                    n_pos = 0
                multiply(g, dt, out=tmp)
                subtract(v, tmp, out=v)                     # v += dt F
                vbound = sqrt(float(v.dot(v)))
            multiply(v, dt, out=dx)
            # the cap: no node moves more than maxstep.  No node moves more than the whole step
            # |dt v| (the usual case near a minimum: no further pass), nor more than sqrt(2)
            # times its largest component; only if both bounds fail, the exact rule (_cap).
            # The bounds decide only whether to scale, so the step is the exact rule's.
            step = dx
            if (n and not dt * vbound * _UP < maxstep
                    and not _fmax_component(dx) * _SQRT2_UP < maxstep):
                step = _cap(dx, maxstep)
            add(xb if back else x, step, out=xb)
            if grad_into is not None:
                gb = grad_into(xb, gb)
            else:
                gb = model.gradient(xb)
            if has_frozen:
                gb[frozen] = 0.0
            x, xb = xb, x
            g, gb = gb, g
            nfev += 1
            if callback is not None:
                try:
                    callback(RelaxResult(x=x.copy(), fmax=measure(g), nit=it, fire_iters=it))
                except StopIteration:
                    status = Status.CALLBACK
                    break
    if has_frozen:
        g[frozen] = 0.0
    E = model.energy(x)
    fm = measure(g)
    res = RelaxResult(x=x, energy=E, fmax=fm, status=int(status), nit=0, fire_iters=it,
                      cg_iters=0, n_setups=0, nfev=nfev + 1, method_used=variant,
                      fnorm=fnorm,
                      time={"assembly": 0.0, "setup": 0.0, "solve": 0.0,
                            "total": time.perf_counter() - t0})
    msg = MESSAGES[status] + (f" ({where})" if where else "")
    if status == Status.SUCCESS and stop_fmax is None and check_minimum:
        from .minimum import check_minimum as _check
        chk = _check(model, x, curvature_tol=curvature_tol)
        res["min_check"] = {k: v for k, v in chk.items() if k not in ("direction", "factor")}
        if not chk["passed"]:
            status, msg = Status.SADDLE, MESSAGES[Status.SADDLE]
    res["status"] = int(status)
    res["success"] = status == Status.SUCCESS
    res["message"] = msg
    res["time"]["total"] = time.perf_counter() - t0
    return res
