r"""Levenberg-Marquardt steps with geodesic acceleration (Transtrum & Sethna, arXiv:1201.5885).

The energy is a nonlinear least-squares sum (bond stretches, bending angles).  Along the
floppy, bending-held mechanisms of a diluted network a straight step ``p`` changes the
bond lengths at second order (``|p|^2``), so a quadratic model is only valid for
``|p| < ~sqrt(kappa)`` and a trust region collapses.  Geodesic acceleration follows the
curved valley instead: with the second directional derivative of the gradient along
``p`` by one finite difference,

    T[p, p] ~ 2/h^2 (g(x + h p) - g(x) - h A p),

the acceleration ``a = -(B + lambda I)^-1 T[p, p]`` (the *same* damped operator as the
step, one more solve) and the step ``p + a/2`` stays on the valley to second order.  By
default (``form="residual"``, Transtrum & Sethna's form) ``T[p, p]`` is replaced by
``J^T r''[p, p]``, the second difference of the problem's least-squares residuals
(``model.residuals``, ``model.residual_jtw``; the solver knows no physics).  A
step is accepted when ``2 |a| / |p| <= alpha`` (Euclidean, i.e. in displacements, the
norm of the geometric curvature) and the term-by-term energy change is negative.

The damped operator is ``B + lambda I`` with ``B`` the exact reduced Hessian when its
factor is positive definite, else its PSD part (compressed-bond geometric and
second-order bending terms dropped, ~ J^T J + tension terms).  Linear solves are PCG with
a sparse factor (:mod:`.precond`) of ``B_f + lambda_f I`` from an earlier iteration (or
event) as the preconditioner; the factor is renewed when PCG needs more than
``cg_refactor`` iterations, and is used directly (no CG) when fresh.  By default
``cg_refactor = 0``: every step refactorises (a direct solve with a fresh factor; measured
cheaper, see ``DEFAULT``).

This is a *phase*: it stops at ``max|f| < ftol`` (or when it stalls) and hands the point
to the trust-region Newton loop, which certifies the minimum (inertia), follows negative
curvature if any, and has the FIRE fallback.
"""
from __future__ import annotations

import time

import numpy as np

from . import precond as pc
from .assembly import add_diag, inf_norm


def _pcg(matvec, b, msolve, tol, maxiter):
    """Plain PCG for SPD ``matvec``; stops at ``sqrt(r.M^-1 r) <= tol * initial``.

    Returns ``x, iters, ok`` (ok False on breakdown / non-positive curvature / maxiter).
    """
    x = np.zeros_like(b)
    r = b.copy()
    z = msolve(r)
    d = z.copy()
    rz = float(r @ z)
    if not np.isfinite(rz) or rz <= 0.0:
        return x, 0, False
    stop = tol * np.sqrt(rz)
    for j in range(1, maxiter + 1):
        Ad = matvec(d)
        dAd = float(d @ Ad)
        if not np.isfinite(dAd) or dAd <= 0.0:
            return x, j, False
        al = rz / dAd
        x += al * d
        r -= al * Ad
        z = msolve(r)
        rz_new = float(r @ z)
        if np.sqrt(max(rz_new, 0.0)) <= stop:
            return x, j, True
        d = z + (rz_new / rz) * d
        rz = rz_new
    return x, maxiter, False


def residual_accel(model, x, step, h):
    """``J^T r''[p, p]`` by a central second difference of the problem's least-squares
    residuals (``model.residuals``, ``model.residual_jtw``) along ``step``."""
    r0 = model.residuals(x)
    rp = model.residuals(x + h * step)
    rm = model.residuals(x - h * step)
    return model.residual_jtw(x, (rp - 2.0 * r0 + rm) / (h * h))


# The previous policy of this phase (refactor when a PCG solve, step or acceleration,
# needed > 6 iterations at a relative tolerance of 1e-3; lambda * 0.3 per good step,
# lambda * 4 per rejection; exact-then-PSD factorisation at every refactor), kept for the
# benchmark comparison (``geo_options=dict(policy="legacy")``).
LEGACY = dict(cg_refactor=12, cg_next=6, cg_tol=1e-3, cg_tol_acc=1e-3, lam_down=0.3,
              lam_jump=0.0, sticky_psd=False, acc_counts=True, reuse_ratio=0.0,
              lam_floor_tau=0.0, exact_retry=False, shift_tries=0)

# The default policy (measured in docs/performance.md, "factor reuse"): a stale factor is
# kept as the PCG preconditioner while a step solve needs at most ``cg_next`` iterations;
# looser inner tolerances (the step is an LM step, the acceleration only a correction);
# lambda / 10 on very good steps; on a rejection lambda jumps to the Rayleigh quotient of
# the rejected step (the damping that actually shortens it); steps on the PSD stand-in
# retry the exact operator with backoff (``exact_retry``, docs/performance.md "Session 2").
# (``sticky_psd=True``, refactorising straight to the PSD part after one indefinite exact
# factor, was measured slower and stays off; so does ``shift_tries > 0``, raising lambda
# past the negative curvature before using the PSD part: fewer steps on single cuts, but
# 1.6x the factorisations and 1.3x the CPU time of a full W = 32 severing run, and a c = 0
# transition moved by up to 0.1 in z: docs/performance.md, session 3.)
# ``cg_refactor = 0`` (session 22, was 8): every LM step solves with a fresh factor, as a
# stale factor's PCG failed its cap on most steps of a severing run (a W = 64 c = 0 record:
# 51 of 70 stale solves) and the iterations were thrown away; measured on whole bench runs
# in one invocation each, relaxation CPU 0.87x (W = 64, c = -50), 0.83x (c = +50),
# 0.59-0.68x (c = 0, two invocations), 0.79-0.99x at W = 32; z* unchanged at W = 64 and
# within 0.005 at W = 32 (docs/performance.md, "Session 19").  The stale-factor machinery
# (``cg_next``, ``reuse_ratio``, the exact retry through PCG) stays for ``cg_refactor > 0``.
DEFAULT = dict(cg_refactor=0, cg_next=8, cg_tol=1e-3, cg_tol_acc=1e-3, lam_down=0.1,
               lam_jump=1.0, sticky_psd=False, acc_counts=False, reuse_ratio=0.3,
               lam_floor_tau=0.5, exact_retry=True, shift_tries=0)


def lm_geodesic(model, x, E, g, *, state, asm, dofs, ftol, maxiter, counts, timer,
                alpha=0.75, h=0.1, probe=1e-3, lam0=1e-3, lam_min=1e-12, lam_max=1e4,
                lam_up=4.0, lam_down=None, cg_refactor=None, cg_next=None, cg_tol=None,
                cg_tol_acc=None, lam_jump=None, sticky_psd=None, acc_counts=None, reuse_ratio=None,
                lam_floor_tau=None, exact_retry=None, shift_tries=None, policy="default",
                maxstep=0.3, max_reject=12, shrink_min=0.05, accel=True, form="residual",
                backtrack=0, grad_dE=False,
                callback=None, verbose=False, curvature_tol=1e-10):
    """Run LM + geodesic acceleration from ``x`` until ``max|f| < ftol``; see module doc.

    ``policy`` ('default' or 'legacy') selects the refactorisation / lambda constants
    (:data:`DEFAULT`, :data:`LEGACY`); any of them can be overridden by keyword.
    ``backtrack``: on a rejected step (energy up), try up to this many halvings along the
    step's curve ``x + t p + t^2 a / 2`` (energy evaluations only) before a new damped
    solve; 0 (default) rejects at once.  Measured (docs/performance.md, session 4): 23 %
    fewer steps on a full W = 32 c = -50 run, 8 % more on the first 150 events at W = 64.
    ``grad_dE``: see :func:`quasistatic.solvers.newton.newton`.

    Returns ``x, E, g, info`` with info = dict(reason in {'ftol', 'maxiter', 'stalled',
    'nonfinite'}).  ``counts`` (nit, cg, setups, nfev, reject, geo) and ``timer`` are
    updated in place; the last factor is left in ``state.precond``; when it factorised
    the exact reduced Hessian ``A_f`` plus ``lambda_f I`` and was positive definite it
    carries ``A_ref = A_f`` and ``shift = lambda_f`` (a Weyl certificate for the minimum
    check, see :mod:`.newton`), else ``A_ref = None``.
    """
    par = dict(LEGACY if policy == "legacy" else DEFAULT)
    for k, v in dict(cg_refactor=cg_refactor, cg_next=cg_next, cg_tol=cg_tol,
                     cg_tol_acc=cg_tol_acc, lam_down=lam_down, lam_jump=lam_jump,
                     sticky_psd=sticky_psd, acc_counts=acc_counts, reuse_ratio=reuse_ratio,
                     lam_floor_tau=lam_floor_tau, exact_retry=exact_retry,
                     shift_tries=shift_tries).items():
        if v is not None:
            par[k] = v
    cg_refactor, cg_next, cg_tol = par["cg_refactor"], par["cg_next"], par["cg_tol"]
    cg_tol_acc, lam_down, lam_jump = par["cg_tol_acc"], par["lam_down"], par["lam_jump"]
    sticky_psd, acc_counts = par["sticky_psd"], par["acc_counts"]
    reuse_ratio, lam_floor_tau = par["reuse_ratio"], par["lam_floor_tau"]
    exact_retry, shift_tries = par["exact_retry"], int(par["shift_tries"])
    if form == "residual" and not (hasattr(model, "residuals") and hasattr(model, "residual_jtw")):
        form = "full"  # a problem that is not a least-squares sum: full second difference
    free = np.asarray(model.free, bool)
    stats = state.stats
    lam = float(stats.get("lm_lambda", lam0))
    lam = min(max(lam, lam_min), lam_max)
    F = state.precond if isinstance(state.precond, pc.Factor) else None
    use_psd = False
    psd_seen = False
    psd_run, retry_at = 0, 2  # consecutive steps on the PSD operator; next exact try
    n_rej = 0
    E_noise = lambda E: 1e-13 * (abs(E) + 1e-300)  # noqa: E731

    def fmax_of(gg):
        return float(np.max(np.abs(gg[free]))) if free.any() else 0.0

    fm = fmax_of(g)
    reason = "ftol"
    lam_lo = None if lam_floor_tau else lam_min
    F_lam = getattr(F, "lam", None) if F is not None else None
    es0 = eb0 = None
    need_refactor = False
    x_A = psd_at_x = None  # the point A (and its PSD part, once needed) were assembled at

    def psd_part():
        # the PSD part at x, assembled at most once per point (a rejected step or a failed
        # factorisation retries at the same x)
        nonlocal psd_at_x
        if psd_at_x is None:
            psd_at_x = asm(model, x, psd=True)
        return psd_at_x

    while fm >= ftol:
        if counts["nit"] >= maxiter:
            reason = "maxiter"
            break
        counts["nit"] += 1
        t0 = time.perf_counter()
        if x is not x_A:  # x is rebound, never changed in place, when a step is accepted
            A, x_A, psd_at_x = asm(model, x), x, None
        # the operator of stale-factor PCG solves; with cg_refactor = 0 there are none and
        # refactor() chooses B itself
        B = psd_part() if use_psd and cg_refactor > 0 else A
        timer.add("assembly", t0)
        if not np.all(np.isfinite(A.data)):
            reason = "nonfinite"
            break
        if lam_lo is None:
            # damping below the curvature tolerance of the minimum check only makes
            # A + lam I indefinite along the softest modes (a wasted factorisation)
            lam_lo = max(lam_min, lam_floor_tau * curvature_tol * inf_norm(A))
            lam = max(lam, lam_lo)
        gr = g[dofs]

        def matvec(v):
            return B @ v + lam * v

        fresh = False

        def refactor():
            # the exact Hessian first (unless it was indefinite earlier in this phase and
            # sticky_psd is set); its PSD part when A + lam I is indefinite
            nonlocal F, F_lam, B, use_psd, fresh, psd_seen, lam
            t0 = time.perf_counter()
            F = None
            if not (sticky_psd and psd_seen):
                use_psd, B = False, A
                # probe: an indefinite A + lam I is dropped for the PSD part below, so its
                # factorisation may stop at the first negative pivot
                F = pc.Factor(add_diag(B, lam), symbolic=stats.get("symbolic"),
                               backend=stats.get("factor_backend"), probe=True)
                counts["setups"] += 1
                stats["symbolic"] = F.symbolic
                for _ in range(shift_tries):
                    # A + lam I indefinite: damp past the negative curvature instead of
                    # dropping it (the PSD stand-in walks out of a snap-through at ~20 %
                    # longer steps per iteration, measured); the pivot's direction w
                    # bounds lambda_min(A) <= w.A.w / w.w from above
                    if F.positive_definite or F.failed:
                        break
                    w = F.negative_direction()
                    if w is None:
                        break
                    rq = float(w @ (A @ w)) / float(w @ w)
                    lam_new = max(lam * lam_up, -2.0 * rq) if np.isfinite(rq) else lam * lam_up
                    if not lam_new < lam_max:
                        break
                    lam = lam_new
                    F = pc.Factor(add_diag(B, lam), symbolic=stats.get("symbolic"),
                                  backend=stats.get("factor_backend"), probe=True)
                    counts["setups"] += 1
                    counts["shifted"] = counts.get("shifted", 0) + 1
                F.A_ref, F.shift = (A, lam) if F.positive_definite else (None, None)
            if F is None or not F.positive_definite:
                psd_seen = True
                use_psd = True
                B = psd_part()
                F = pc.Factor(add_diag(B, lam), symbolic=stats.get("symbolic"),
                               backend=stats.get("factor_backend"))
                counts["setups"] += 1
                stats["symbolic"] = F.symbolic
                F.A_ref, F.shift = None, None
            timer.add("setup", t0)
            if verbose:
                print(f"   refactor lam={lam:.2e} psd={use_psd} pd={F.positive_definite}")
            fresh = True
            F.exact = False
            F.lam = F_lam = lam
            state.precond, state.precond_kind = F, "factor"
            stats["lm_factor_lambda"] = lam
            return F.positive_definite

        def solve(b, tol, cap, count_for_refactor):
            """(B + lam I)^-1 b: direct with a fresh factor, else PCG with the old one."""
            if fresh:
                return F.solve(b), True
            if cap <= 0:
                # no stale-factor iterations allowed: PCG would fail after its first
                # preconditioner application (a wasted triangular solve pair), same outcome
                return np.zeros_like(b), False
            t0 = time.perf_counter()
            y, it, ok = _pcg(matvec, b, F.solve, tol, cap)
            timer.add("solve", t0)
            if verbose:
                print(f"   pcg it={it} ok={ok} tol={tol:.0e} lam={lam:.2e} step={count_for_refactor}")
            counts["cg"] += it
            nonlocal need_refactor
            if count_for_refactor:
                need_refactor = need_refactor or it > cg_next
            return y, ok

        stale_ok = F_lam is None or lam >= reuse_ratio * F_lam
        if F is None or F.n != len(dofs) or need_refactor or not stale_ok:
            # (a factor of B_f + lam_f I with lam_f >> lam leaves the soft modes below
            # lam_f to PCG: measured, such attempts ran into the iteration cap)
            need_refactor = False
            if not refactor():
                lam *= lam_up
                continue
        psd_run = psd_run + 1 if use_psd else 0
        if (use_psd and exact_retry and not fresh and not (sticky_psd and psd_seen)
                and psd_run >= retry_at):
            # the PSD stand-in converges only linearly (measured: 80 steps at a contraction
            # of 0.94 per step after one indefinite factor); once the exact A + lam I is
            # positive definite again, near the minimum, its step is far better: try it
            # with the same factor as preconditioner, keep the PSD operator if PCG meets
            # negative curvature, and wait twice as long before the next try (a failed
            # try costs a few PCG iterations)
            B_psd, B = B, A
            p, ok = solve(-gr, cg_tol, cg_refactor, False)
            if ok:
                use_psd, psd_run, retry_at = False, 0, 2
            else:
                B, retry_at = B_psd, 2 * psd_run
                p, ok = solve(-gr, cg_tol, cg_refactor, True)
        else:
            p, ok = solve(-gr, cg_tol, cg_refactor, True)
        if not ok:
            if not refactor():
                lam *= lam_up
                continue
            p, ok = solve(-gr, cg_tol, cg_refactor, True)
        # a node moves at most maxstep: scale the step (a ~ |p|^2 follows)
        step = np.zeros_like(x)
        step[dofs] = p
        pmax = float(np.max(np.hypot(step[0::2], step[1::2])))
        if not np.isfinite(pmax) or pmax == 0.0:
            reason = "stalled"
            break
        if pmax > maxstep:
            sc = maxstep / pmax
            p, step, pmax = p * sc, step * sc, maxstep
        Ap = A @ p
        if accel:
            t0 = time.perf_counter()
            hh = max(h, probe / pmax)
            gh = model.gradient(x + hh * step) if form != "residual" else g
            counts["nfev"] += 1
            timer.add("eval", t0)
        ratio, acc = np.inf, None
        if not accel:
            acc, ratio = np.zeros_like(p), 0.0
        elif np.all(np.isfinite(gh)):
            if form == "residual":
                # Transtrum-Sethna: a = -(B + lam)^-1 J^T r''[p,p] (residual curvature only)
                Tpp = residual_accel(model, x, step, hh)[dofs]
            else:
                # full-Newton second-order correction: T[p,p] of the gradient
                Tpp = (2.0 / hh ** 2) * (gh[dofs] - gr - hh * Ap)
            # the same damped operator as p (a stale factor of another lambda would
            # amplify the soft modes by 1/lambda_f instead of 1/lambda)
            acc, ok_a = solve(-Tpp, cg_tol_acc, cg_refactor, acc_counts)
            ratio = 2.0 * float(np.linalg.norm(acc)) / float(np.linalg.norm(p))
        shrunk = False
        if np.isfinite(ratio) and ratio > alpha:
            # a ~ |p|^2: shorten the step until 2|a|/|p| = alpha/2 instead of a new solve
            sg = 0.5 * alpha / ratio
            if sg >= shrink_min:
                p, Ap, acc, ratio, shrunk = sg * p, sg * Ap, sg * sg * acc, 0.5 * alpha, True
        accepted = False
        dE = np.inf
        if np.isfinite(ratio) and ratio <= alpha:
            counts["geo"] = counts.get("geo", 0) + 1
            xt = x.copy()
            xt[dofs] += p + 0.5 * acc
            t0 = time.perf_counter()
            if es0 is None:
                es0, eb0 = model.energy_terms(x)
            es1, eb1 = model.energy_terms(xt)
            counts["nfev"] += 1
            dE = float(np.sum(es1 - es0) + np.sum(eb1 - eb0))
            if np.isfinite(dE):
                Et, gt = model.energy_gradient(xt)
                counts["nfev"] += 1
                if dE < -E_noise(E):
                    accepted = True
                elif dE <= E_noise(E) and np.all(np.isfinite(gt)) and \
                        np.linalg.norm(gt[free]) < np.linalg.norm(g[free]):
                    accepted = True  # below energy resolution: judge by the gradient
                elif grad_dE and dE <= E_noise(E) and np.all(np.isfinite(gt)):
                    # below the energy's resolution the change is taken from the forces
                    # (trapezoid along the step; the approximate Wolfe idea of Hager and
                    # Zhang): an accurate decrease that the energy cannot resolve
                    dEg = 0.5 * float((g[dofs] + gt[dofs]) @ (xt[dofs] - x[dofs]))
                    if dEg < 0.0:
                        accepted, dE = True, dEg
                        counts["grad_dE"] = counts.get("grad_dE", 0) + 1
            t_bt = 1.0
            for _ in range(backtrack if not accepted and dE > E_noise(E) else 0):
                # the step overshot along the curve x + t p + t^2 a / 2: shorten it
                # (energy evaluations only) before paying a new damped solve
                t_bt *= 0.5
                xt = x.copy()
                xt[dofs] += t_bt * p + (0.5 * t_bt * t_bt) * acc
                es1, eb1 = model.energy_terms(xt)
                counts["nfev"] += 1
                dE = float(np.sum(es1 - es0) + np.sum(eb1 - eb0))
                if np.isfinite(dE) and dE < -E_noise(E):
                    Et, gt = model.energy_gradient(xt)
                    counts["nfev"] += 1
                    accepted = shrunk = True
                    counts["backtracks"] = counts.get("backtracks", 0) + 1
                    p, Ap, acc = t_bt * p, t_bt * Ap, (t_bt * t_bt) * acc
                    break
            timer.add("eval", t0)
        pred = -(float(gr @ p) + 0.5 * float(p @ Ap))
        if verbose:
            print(f"lm {counts['nit']:4d} E={E:.12e} fmax={fm:.2e} lam={lam:.2e} fresh={fresh} "
                  f"psd={use_psd} |p|={pmax:.2e} ratio={ratio:.2e} dE={dE:.2e} "
                  f"rho={-dE / pred if pred > 0 else np.nan:.3f} acc={accepted} cg={counts['cg']}")
        if accepted:
            if not (np.isfinite(Et) and np.all(np.isfinite(gt))):
                reason = "nonfinite"
                x, E, g = xt, Et, gt
                break
            x, E, g = xt, Et, gt
            es0, eb0 = es1, eb1
            fm = fmax_of(g)
            n_rej = 0
            rho = -dE / pred if pred > 0 else 1.0
            if shrunk:
                lam = min(lam * 2.0, lam_max)
            elif rho > 0.75 and ratio < 0.5 * alpha:
                lam = max(lam * lam_down, lam_lo)
            if callback is not None:
                try:
                    callback(dict(x=x, energy=E, fmax=fm, nit=counts["nit"],
                                  cg_iters=counts["cg"]))
                except StopIteration:
                    reason = "callback"
                    break
        else:
            counts["reject"] += 1
            n_rej += 1
            lam_new = lam * lam_up
            if lam_jump > 0.0:
                # the damping that shortens this step: lambda of the order of its
                # Rayleigh quotient (raising lambda far below it leaves p unchanged)
                pp = float(p @ p)
                c = float(p @ Ap) / pp if pp > 0 else 0.0
                if np.isfinite(c) and c > 0:
                    lam_new = max(lam_new, lam_jump * c)
            lam = min(lam_new, lam_max)
            if n_rej >= max_reject or lam >= lam_max:
                reason = "stalled"
                break
    stats["lm_lambda"] = lam
    return x, E, g, dict(reason=reason)
