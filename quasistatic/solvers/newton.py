r"""Inexact Newton with a trust region (Steihaug-Toint PCG) on the reduced Hessian.

One iteration at positions ``x`` (flat (2N,), units l0):

1. assemble the exact reduced Hessian ``A`` (free DOFs minus one pinned node);
2. make sure a symmetric positive definite preconditioner ``M`` exists: the last one
   (possibly from the previous event) is reused while its cost is lower than a new set-up
   (``k - 2 > SETUP_COST_IN_CG_ITERS`` triggers a rebuild, ``k`` the last CG count; a fixed
   cost ratio, not a timing, so the path is reproducible); a new ``"factor"`` preconditioner factorises the exact ``A + tau/2 I`` and, if
   that has a negative pivot, the PSD part (compressed-bond geometric term and second-order
   bending term dropped) plus the same shift;
3. Steihaug-Toint PCG on ``A p = -g`` inside ``||p||_M <= Delta``, stopping at the
   Eisenstat-Walker tolerance ``eta_k ||g||`` (choice 2), at negative curvature (step to the
   boundary) or at the boundary;
4. cap the step to ``maxstep`` per node; accept on the ratio of the term-by-term energy
   change (``model.energy_change``) to the model decrease; on rejection backtrack along
   the step (Nocedal-Yuan) instead of solving again; update ``Delta``.

When ``max|f| < ftol`` the reduced Hessian is tested for negative curvature (see
:mod:`.minimum`); a negative-curvature direction found there is followed with a line search
(a saddle is never reported as converged).  If the energy stops decreasing for
``stall_steps`` iterations, FIRE 2.0 runs until the max force drops tenfold, then Newton
resumes.
"""
from __future__ import annotations

import time

import numpy as np

from . import precond as pc
from .assembly import HessianAssembler, add_diag, inf_norm
from .fire import _cap, fire
from .geodesic import lm_geodesic
from .minimum import check_minimum as _check_minimum, curvature_shift, reduced_dofs
from .result import MESSAGES, RelaxResult, SolverState, Status

#: cost of one factorisation in units of one preconditioned CG iteration, for the decision to
#: rebuild a stale factor.  Measured at W = 64 (13-26 ms against ~1 ms per iteration) and
#: fixed here rather than timed at run time, so that the solver's path, hence its result to
#: the last bit, does not depend on the machine's load (same seed, same records).
SETUP_COST_IN_CG_ITERS = 15.0


#: bound on an unbounded negative-curvature step in units of max(1, |p|_inf), see steihaug
S_NEGCURV_MAX = 1e8

#: a trust radius (M-norm) above this is no constraint and is treated as unbounded: the
#: radius doubles at every good capped step, and after ~500 of them delta**2 overflowed to
#: inf and the boundary step to NaN (W = 64, gamma = 0.3 runs of session 5)
DELTA_MAX = 1e100


def steihaug(A, g, msolve, delta, tol, maxiter, tol_abs=0.0):
    """Steihaug-Toint truncated PCG for ``min g.p + p.A p / 2`` s.t. ``||p||_M <= delta``.

    Stops when ``sqrt(r.M^-1 r) <= tol`` (energy norm) or ``||r||_2 <= tol_abs``.
    Returns ``p, info`` with info = dict(iters, exit in {'converged', 'boundary',
    'negcurv', 'maxiter'}, pMp = ||p||_M^2).  ``p`` is always a descent direction.
    """
    n = len(g)
    p = np.zeros(n)
    r = g.copy()
    z = msolve(r)
    d = -z
    rz = float(r @ z)
    pMp, pMd, dMd = 0.0, 0.0, rz
    if not delta < DELTA_MAX:  # (NaN too)
        delta = np.inf
    d2 = delta * delta

    def to_boundary(pMp, pMd, dMd):
        # positive root of pMp + 2 s pMd + s^2 dMd = delta^2
        disc = pMd * pMd + dMd * (d2 - pMp)
        return (-pMd + np.sqrt(max(disc, 0.0))) / dMd

    if not np.isfinite(rz) or rz <= 0.0:
        return p, dict(iters=0, exit="breakdown", pMp=0.0)
    tol = tol * np.sqrt(rz)  # relative to the initial energy-norm residual
    for j in range(1, maxiter + 1):
        Ad = A @ d
        kappa = float(d @ Ad)
        if kappa <= 0.0:
            if not np.isfinite(delta):
                # unbounded along negative curvature: a unit M-step, capped per node by the
                # caller; but at most S_NEGCURV_MAX * max(1, |p|_inf) in any component
                # (M's softest modes can make |d|_inf / |d|_M overflow: W = 128, session 3),
                # which leaves every step that did not overflow as it was
                dinf = float(np.max(np.abs(d)))
                if not (dinf > 0.0 and np.isfinite(dinf)):
                    return p, dict(iters=j, exit="breakdown", pMp=pMp)
                lim = S_NEGCURV_MAX * max(1.0, float(np.max(np.abs(p))))
                with np.errstate(divide="ignore", over="ignore"):
                    s = 1.0 / np.sqrt(dMd) * max(1.0, np.sqrt(pMp))
                if not (np.isfinite(s) and s * dinf <= lim):
                    s = lim / dinf
            else:
                s = to_boundary(pMp, pMd, dMd)
            p += s * d
            return p, dict(iters=j, exit="negcurv", pMp=pMp + 2 * s * pMd + s * s * dMd)
        alpha = rz / kappa
        pMp_new = pMp + 2 * alpha * pMd + alpha * alpha * dMd
        if pMp_new >= d2:
            s = to_boundary(pMp, pMd, dMd)
            p += s * d
            return p, dict(iters=j, exit="boundary", pMp=d2)
        p += alpha * d
        r += alpha * Ad
        pMp = pMp_new
        z = msolve(r)
        rz_new = float(r @ z)
        # stop in the energy norm sqrt(r.M^-1.r) ~ ||error||_A: it weights the floppy
        # (soft) components properly, unlike ||r||_2, which only sees the stiff ones
        if np.sqrt(max(rz_new, 0.0)) <= tol or np.linalg.norm(r) <= tol_abs:
            return p, dict(iters=j, exit="converged", pMp=pMp)
        beta = rz_new / rz
        rz = rz_new
        pMd = beta * (pMd + alpha * dMd)
        dMd = rz + beta * beta * dMd
        d = -z + beta * d
    return p, dict(iters=maxiter, exit="maxiter", pMp=pMp)


class _Timer:
    def __init__(self):
        self.t = {"assembly": 0.0, "setup": 0.0, "solve": 0.0, "eval": 0.0}

    def add(self, key, t0):
        dt = time.perf_counter() - t0
        self.t[key] += dt
        return dt


def prepare_state(model, state: SolverState | None, *, max_pad_fraction=0.1):
    """Reuse ``state`` for ``model`` when compatible and still compact, else start anew."""
    if state is not None and state.compatible(model):
        n_pad = int(np.sum(~np.asarray(model.free)[state.dofs]))
        if n_pad <= max_pad_fraction * max(len(state.dofs), 1):
            asm = HessianAssembler(model, state.dofs, prev=state.assembler)
            state.assembler = asm
            state.stats["reused"] = True
            return state
    old = state
    state = SolverState(n_dof=model.n_dof)
    if old is not None and old.n_dof == model.n_dof and old.pin >= 0 and model.used[old.pin]:
        state.dofs, state.pin = reduced_dofs(model, old.pin)
    else:
        state.dofs, state.pin = reduced_dofs(model)
    state.assembler = HessianAssembler(model, state.dofs)
    state.stats["reused"] = False
    return state


def newton(model, x0, *, ftol=1e-10, maxiter=1000, preconditioner="factor", state=None,
           callback=None, check_minimum=True, maxstep=0.3, curvature_tol=1e-10,
           eta_max=0.5, cg_maxiter=None, fire_fallback=True, stall_steps=10,
           fire_steps=5000, max_fallbacks=5, delta0=np.inf, verbose=False, refactor="auto", n_chord=3,
           step="geodesic", geo_options=None, factor_backend=None, grad_dE=False, _E0g0=None):
    """Trust-region Newton-PCG minimisation of ``model`` from ``x0`` (see module doc).

    Parameters
    ----------
    model : problem (energy_gradient, energy_change, hessian, free, used, n_dof)
    x0 : (2N,) start; ftol : target max |force component| (units mu)
    preconditioner : 'factor' | 'amg' | 'jacobi'
    state : :class:`SolverState` from an earlier call, or None
    maxstep : max displacement of any node per step (l0)
    curvature_tol : negative curvature tolerated, relative to ``||A||_inf``
    eta_max : largest Eisenstat-Walker forcing term
    cg_maxiter : CG cap per step (default: from the measured set-up/iteration cost for
        'factor', 2000 otherwise)
    fire_fallback, stall_steps, fire_steps, max_fallbacks : FIRE 2.0 fallback controls
    factor_backend : 'ldl' | 'qdldl' | 'superlu' | None (the default backend) for 'factor'
    grad_dE : when a step's energy change is below the energy's resolution (``1e-13 |E|``)
        and |g| did not fall, accept it if the change taken from the forces,
        ``(g(x) + g(x + s)) . s / 2``, is negative (both phases; the approximate Wolfe idea
        of Hager & Zhang, SIAM J. Optim. 16, 170 (2005)).  Off by default; ``relax`` uses it
        to rescue a stalled relaxation.
    """
    t_start = time.perf_counter()
    T = _Timer()
    state = prepare_state(model, state)
    asm, dofs = state.assembler, state.dofs
    free = np.asarray(model.free, bool)
    x = np.array(x0, dtype=float, copy=True)
    kind = preconditioner
    stats = state.stats
    backend = factor_backend or pc.default_backend()
    if stats.get("factor_backend", backend) != backend:
        state.precond, stats["symbolic"] = None, None
    stats["factor_backend"] = backend
    if state.precond is not None and state.precond_kind != kind:
        state.precond = None
    counts = dict(nit=0, cg=0, setups=0, nfev=0, fire=0, fallbacks=0, negcurv=0, reject=0,
                  chord=0, geo=0, lm_nit=0)
    used_fire = False

    def fmax_of(g):
        return float(np.max(np.abs(g[free]))) if free.any() else 0.0

    t0 = time.perf_counter()
    if _E0g0 is None:
        E, g = model.energy_gradient(x)
        counts["nfev"] += 1
    else:
        E, g = _E0g0
    T.add("eval", t0)
    fm = fmax_of(g)
    status, where = None, ""
    delta = delta0
    eta_prev, gn_prev = None, None
    n_bad = 0
    need_setup = state.precond is None
    min_info = None

    def setup(A, psd_A_fn, tau):
        """New SPD preconditioner for A, tagged ``exact`` (a PD factor of the exact
        ``A + tau/2``) with ``A_ref``/``shift`` for the Weyl certificate when it is one."""
        t0 = time.perf_counter()
        exact = False
        if kind == "factor":
            # probe: an indefinite one is replaced by the PSD stand-in below
            P = pc.Factor(add_diag(A, 0.5 * tau), symbolic=stats.get("symbolic"),
                          backend=backend, probe=True)
            counts["setups"] += 1
            stats["symbolic"] = P.symbolic
            if P.positive_definite:
                exact = True
            else:
                # PSD stand-in; a larger shift than the inertia test needs keeps its pivots
                # clear of round-off (it only has to precondition)
                Apsd = psd_A_fn()
                shift = 1e3 * tau
                for _ in range(4):
                    P = pc.Factor(add_diag(Apsd, shift), symbolic=stats.get("symbolic"),
                          backend=backend)
                    counts["setups"] += 1
                    if P.positive_definite:
                        break
                    shift *= 100.0
        elif kind == "amg":
            P = pc.AMG(add_diag(psd_A_fn(), 0.5 * tau))
            counts["setups"] += 1
        else:
            P = pc.Jacobi(A)
            counts["setups"] += 1
        T.add("setup", t0)
        stats["setup_seen"] = True
        P.exact = exact
        P.A_ref, P.shift = (A, 0.5 * tau) if exact else (None, None)
        return P

    if (step == "geodesic" and kind == "factor" and fm >= ftol and np.isfinite(E)
            and np.all(np.isfinite(g)) and len(dofs)):
        # Levenberg-Marquardt with geodesic acceleration; the trust-region loop below
        # then certifies the minimum (or takes over if this phase stalls)
        x, E, g, lm_info = lm_geodesic(model, x, E, g, state=state, asm=asm, dofs=dofs,
                                       ftol=ftol, maxiter=maxiter, counts=counts, timer=T,
                                       maxstep=maxstep, verbose=verbose,
                                       callback=(None if callback is None else
                                                 lambda d: callback(RelaxResult(**d))),
                                       **{"grad_dE": grad_dE, **(geo_options or {})})
        fm = fmax_of(g)
        counts["lm_nit"] = counts["nit"]
        need_setup = True
        if lm_info["reason"] == "callback":
            status = Status.CALLBACK
    while status is None:
        if not (np.isfinite(E) and np.all(np.isfinite(g))):
            status, where = Status.NONFINITE, f"energy/gradient at Newton iteration {counts['nit']}"
            break
        if fm < ftol:
            if not check_minimum:
                status = Status.SUCCESS
                break
            t0 = time.perf_counter()
            A_now = asm(model, x)
            T.add("assembly", t0)
            tau, _ = curvature_shift(A_now, curvature_tol)
            P = state.precond
            certified = False
            A_f, s_f = getattr(P, "A_ref", None), getattr(P, "shift", None)
            gap = None
            if (isinstance(P, pc.Factor) and P.positive_definite and A_f is not None
                    and s_f is not None and A_f.shape == A_now.shape):
                # Weyl: the PD factor of A_f + s_f I proves lambda_min(A_f) > -s_f, so
                # lambda_min(A_now) >= -s_f - ||A_now - A_f||_2 >= -s_f - ||A_now - A_f||_inf
                gap = s_f + inf_norm(A_now - A_f)
                certified = gap <= tau
            if certified:
                min_info = dict(passed=True, n_neg=0, lam_min_bound=-gap, tau=tau,
                                certificate="weyl", weyl_gap=gap)
                status = Status.SUCCESS
                break
            t0 = time.perf_counter()
            chk = _check_minimum(model, x, curvature_tol=curvature_tol, dofs=dofs,
                                pin=state.pin, symbolic=stats.get("symbolic"), A=A_now,
                                backend=backend)
            counts["setups"] += 1
            T.add("setup", t0)
            stats["setup_seen"] = True
            min_info = {k: v for k, v in chk.items()
                        if k not in ("direction", "factor", "dofs", "pin")}
            min_info["certificate"] = "inertia"
            min_info["weyl_gap"] = gap
            if chk["passed"]:
                if kind == "factor" and chk["factor"] is not None:
                    # exact PD factor at the minimum: the best preconditioner for the next event
                    state.precond, state.precond_kind = chk["factor"], kind
                    state.precond.exact = True
                    state.precond.A_ref, state.precond.shift = A_now, 0.5 * tau
                    stats["symbolic"] = chk["factor"].symbolic
                status = Status.SUCCESS
                break
            # not a minimum: follow the negative-curvature direction
            w = chk["direction"]
            ok, x, E, g = _negcurv_step(model, x, E, g, w, maxstep, counts, T, grad_dE=grad_dE)
            if not ok:
                status = Status.SADDLE
                break
            counts["negcurv"] += 1
            fm = fmax_of(g)
            need_setup = True
            delta = np.inf
            continue
        if counts["nit"] >= maxiter:
            status = Status.MAXITER
            break
        counts["nit"] += 1
        t0 = time.perf_counter()
        A = asm(model, x)
        T.add("assembly", t0)
        if not np.all(np.isfinite(A.data)):
            status, where = Status.NONFINITE, f"Hessian at Newton iteration {counts['nit']}"
            break
        tau, _ = curvature_shift(A, curvature_tol)
        psd_fn = lambda: asm(model, x, psd=True)  # noqa: E731
        if need_setup or state.precond is None:
            P = setup(A, psd_fn, tau)
            state.precond, state.precond_kind = P, kind
            need_setup = False
            fresh = True
        else:
            fresh = False
        gr = g[dofs]
        gn = float(np.linalg.norm(gr))
        # Eisenstat-Walker forcing term, choice 2 with safeguard
        if gn_prev is None:
            eta = eta_max
        else:
            eta = 0.9 * (gn / gn_prev) ** 2
            if eta_prev is not None and 0.9 * eta_prev ** 2 > 0.1:
                eta = max(eta, 0.9 * eta_prev ** 2)
            eta = min(eta, eta_max)
        tol, tol_abs = eta, 1e-3 * ftol
        if cg_maxiter is not None:
            cap = cg_maxiter
        elif kind == "factor" and stats.get("cg_seen"):
            cap = int(max(20, 3 * SETUP_COST_IN_CG_ITERS))
        else:
            cap = 2000
        t0 = time.perf_counter()
        p, info = steihaug(A, gr, state.precond.solve, delta, tol, cap, tol_abs)
        T.add("solve", t0)
        counts["cg"] += info["iters"]
        if info["iters"]:
            stats["cg_seen"] = True
        if (info["exit"] in ("maxiter", "breakdown")) and not fresh:
            # stale preconditioner too weak: rebuild and solve again
            P = setup(A, psd_fn, tau)
            state.precond = P
            t0 = time.perf_counter()
            p, info = steihaug(A, gr, P.solve, delta, tol, cap, tol_abs)
            T.add("solve", t0)
            counts["cg"] += info["iters"]
            if info["iters"]:
                stats["cg_seen"] = True
        # rebuild at the next step when the extra CG iterations cost more than a set-up
        if stats.get("setup_seen") and stats.get("cg_seen"):
            need_setup = info["iters"] - 2 > SETUP_COST_IN_CG_ITERS
        if refactor == "always":
            need_setup = True
        if info["exit"] == "breakdown" or not np.any(p):
            n_bad += 1
            need_setup = True
        step = np.zeros_like(x)
        step[dofs] = p
        capped = _cap(step, maxstep)
        s = 1.0 if capped is step else float(np.max(np.abs(capped)) / np.max(np.abs(step)))
        step, p = capped, p * s
        Ap = A @ p
        gp = float(gr @ p)
        pred = -(gp + 0.5 * float(p @ Ap))
        pnormM = s * np.sqrt(max(info["pMp"], 0.0))
        noise = 1e-13 * (abs(E) + 1e-300)
        t0 = time.perf_counter()
        es0, eb0 = model.energy_terms(x)

        def dE_of(xn):
            # term-by-term energy change relative to x: keeps digits near the minimum
            es1, eb1 = model.energy_terms(xn)
            counts["nfev"] += 1
            v = float(np.sum(es1 - es0) + np.sum(eb1 - eb0))
            return v if np.isfinite(v) else np.inf

        xt = x + step
        dE = dE_of(xt)
        Et, gt = None, None
        accepted, alpha, n_ch = False, 1.0, 0
        if np.isfinite(dE):
            Et, gt = model.energy_gradient(xt)
            counts["nfev"] += 1
            # chord corrections with the factor already at hand: a straight Newton step
            # along a floppy mechanism stretches bonds at second order; one back-solve
            # with the same factor pulls them back (a curvilinear step) for the price of a
            # gradient, which lets the trust region grow along curved valleys
            while n_ch < n_chord and kind == "factor" and np.all(np.isfinite(gt)):
                c = np.zeros_like(x)
                c[dofs] = -state.precond.solve(gt[dofs])
                xc = xt + _cap(c, maxstep)
                dEc = dE_of(xc)
                if not dEc < dE:
                    break
                Ec, gc = model.energy_gradient(xc)
                counts["nfev"] += 1
                n_ch += 1
                xt, dE, Et, gt = xc, dEc, Ec, gc
            counts["chord"] += n_ch
        T.add("eval", t0)
        if pred > 100 * noise:
            rho = -dE / pred
            accepted = rho > 1e-4
        else:
            rho = 1.0  # below energy resolution: judge by the gradient
            accepted = gt is not None and bool(np.all(np.isfinite(gt))) and (
                np.linalg.norm(gt[free]) < np.linalg.norm(g[free]) or dE < -noise)
            if not accepted and grad_dE and gt is not None and bool(np.all(np.isfinite(gt))) \
                    and dE <= noise:
                # the energy change from the forces (trapezoid), as in the LM phase
                accepted = 0.5 * float((g[dofs] + gt[dofs]) @ (xt[dofs] - x[dofs])) < 0.0
        if not accepted:
            counts["reject"] += 1
            # backtrack along the (descent) step rather than solving again
            alpha = 0.5
            while alpha > 1e-4:
                xt = x + alpha * step
                dE = dE_of(xt)
                if np.isfinite(dE) and -dE >= 1e-4 * alpha * max(-gp, 0.0) and dE < -noise:
                    accepted = True
                    break
                alpha *= 0.5
            if accepted:
                Et, gt = model.energy_gradient(xt)
                counts["nfev"] += 1
            delta = max(alpha, 1e-3) * pnormM if pnormM > 0 else delta
        else:
            if rho < 0.25:
                delta = 0.25 * pnormM
            elif rho > 0.75 and (info["exit"] in ("boundary", "negcurv") or s < 1.0):
                delta = 2.0 * max(delta if np.isfinite(delta) else 0.0, pnormM)
        if not delta < DELTA_MAX:
            delta = np.inf
        if verbose:
            print(f"it {counts['nit']:4d} E={E:.12e} fmax={fm:.2e} exit={info['exit']:9s} "
                  f"cg={info['iters']:4d} fresh={fresh} exact={getattr(state.precond, 'exact', None)} "
                  f"s={s:.2e} rho={rho:.3f} acc={accepted} alpha={alpha:.2e} delta={delta:.2e} ch={n_ch}")
        if accepted:
            if not (np.isfinite(Et) and np.all(np.isfinite(gt))):
                status, where = Status.NONFINITE, f"energy/gradient after Newton step {counts['nit']}"
                x = xt
                E, g = Et, gt
                break
            progress = dE < -noise or fmax_of(gt) < 0.5 * fm
            if not fresh and kind == "factor":
                # a stale factor that gave a poor interior Newton step, or a PSD stand-in
                # while no negative curvature shows up: refactorise (cheap next to the
                # extra steps a poor model of the floppy modes costs)
                weak = info["exit"] == "converged" and (
                    np.linalg.norm(gt[dofs]) > 0.5 * gn or not getattr(state.precond, "exact", False))
                need_setup = need_setup or weak
            n_bad = 0 if progress else n_bad + 1
            x, E, g = xt, Et, gt
            gn_prev, eta_prev = gn, eta
            fm = fmax_of(g)
        else:
            n_bad += 1
            need_setup = True
        if callback is not None:
            try:
                callback(RelaxResult(x=x, energy=E, fmax=fm, nit=counts["nit"],
                                     cg_iters=counts["cg"]))
            except StopIteration:
                status = Status.CALLBACK
                break
        if n_bad >= stall_steps:
            if not fire_fallback or counts["fallbacks"] >= max_fallbacks:
                status = Status.STALLED
                break
            counts["fallbacks"] += 1
            used_fire = True
            fr = fire(model, x, ftol=ftol, maxiter=fire_steps, variant="fire2",
                      stop_fmax=0.1 * fm, check_minimum=False)
            counts["fire"] += fr.fire_iters
            counts["nfev"] += fr.nfev
            if fr.status == Status.NONFINITE:
                # FIRE ran into a non-finite force (a collapsing bond); its last finite state
                # is not better than Newton's: drop it, Newton goes on from x
                counts["fire_nonfinite"] = counts.get("fire_nonfinite", 0) + 1
                n_bad, delta, need_setup = 0, np.inf, True
                continue
            t0 = time.perf_counter()
            x = fr.x
            E, g = model.energy_gradient(x)
            T.add("eval", t0)
            fm = fmax_of(g)
            n_bad, delta, need_setup = 0, np.inf, True
            gn_prev = eta_prev = None
    total = time.perf_counter() - t_start
    msg = MESSAGES[status] + (f" ({where})" if where else "")
    if status == Status.SADDLE and min_info is not None:
        msg += f"; lowest curvature {min_info['lam_min_bound']:.3e} < -{min_info['tau']:.3e}"
    res = RelaxResult(
        x=x, energy=float(E), fmax=float(fm), success=status == Status.SUCCESS,
        status=int(status), message=msg, nit=counts["nit"], cg_iters=counts["cg"],
        n_setups=counts["setups"], nfev=counts["nfev"], fire_iters=counts["fire"],
        n_fallbacks=counts["fallbacks"], n_negcurv_steps=counts["negcurv"],
        n_rejected=counts["reject"], n_chord_steps=counts["chord"],
        backtracks=counts.get("backtracks", 0),
        time=dict(T.t, total=total),
        method_used="fire2+newton" if used_fire else "newton",
        min_check=min_info, state=state, preconditioner=kind)
    return res


def _negcurv_step(model, x, E, g, w, maxstep, counts, T, grad_dE=False):
    """Line search along a negative-curvature direction ``w`` (full vector).

    With ``grad_dE``, a step whose energy change is below the resolution is accepted when
    the change taken from the forces (trapezoid) is negative: a node that buckles sideways
    in a quartic well (measured: curvature -1.7e-7, the well's bottom 4e-4 l0 away and
    7e-15 deep at E = 1.5) lowers the energy by less than ``1e-13 |E|``."""
    free = np.asarray(model.free, bool)
    w = np.where(free, w, 0.0)
    disp = np.sqrt(w[0::2] ** 2 + w[1::2] ** 2).max()
    if not np.isfinite(disp) or disp == 0.0:
        return False, x, E, g
    w = w / disp
    if float(g @ w) > 0.0:
        w = -w
    noise = 1e-13 * (abs(E) + 1e-300)
    alpha = maxstep
    while alpha > 1e-6:
        xt = x + alpha * w
        dE = model.energy_change(xt, x)
        counts["nfev"] += 1
        if np.isfinite(dE) and dE < -noise:
            Et, gt = model.energy_gradient(xt)
            counts["nfev"] += 1
            return True, xt, Et, gt
        if grad_dE and np.isfinite(dE) and dE <= noise:
            Et, gt = model.energy_gradient(xt)
            counts["nfev"] += 1
            if np.all(np.isfinite(gt)) and 0.5 * float((g + gt) @ (xt - x)) < 0.0:
                return True, xt, Et, gt
        alpha *= 0.5
    return False, x, E, g
