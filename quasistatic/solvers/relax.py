"""``relax``: the one entry point the drivers call (validation, dispatch, warm starts)."""
from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np

from .fire import fire
from .minimum import check_minimum as _check_minimum
from .newton import newton
from .precond import available_backends
from .result import MESSAGES, RelaxResult, Status

# The Newton step cap.  Measured (docs/performance.md, session 14): after a cut in a nearly
# floppy network the state can slide along a mechanism for 1000-2000 LM steps (energy falling
# by ~1e-12 per step, max |f| ~ 1e-9) before it snaps into the minimum; a cap of 1000 stopped
# those slides short and the severing driver's retry from the start by kappa continuation then
# often ended unconverged.  Relaxations that converge within the cap are not affected.
NEWTON_MAXITER = 5000

METHODS = ("newton", "fire", "fire2", "lbfgs")
PRECONDITIONERS = ("auto", "factor", "ldl", "qdldl", "superlu", "amg", "jacobi")


def choose_preconditioner(model, preconditioner="auto"):
    """Resolve ``"auto"``: the sparse factorisation.

    Measured on these Hessians (docs/performance.md): a sparse LDL^T factorisation (qdldl
    4-5 ms at W = 64, SuperLU with a kept ordering 15 ms) costs about 10-15 PCG iterations,
    makes PCG converge in 1-3 iterations, and stays reusable across a bond cut; the
    backend is the compiled LDL^T (:mod:`.ldl`, nested-dissection ordering) with numba,
    else qdldl, else SuperLU.  Smoothed-aggregation AMG needs
    hundreds to thousands of iterations because a third of the modes are floppy (held only
    by bending, stiffness ~ kappa) and are not in its near-null space; Jacobi needs
    thousands.  So ``auto`` is ``factor`` (measured at W = 32 and 64).
    """
    return "factor" if preconditioner in ("auto", "ldl", "qdldl", "superlu") else preconditioner


def _validate(ftol, method, preconditioner, maxiter):
    if not (isinstance(ftol, (int, float, np.floating)) and np.isfinite(ftol) and ftol > 0):
        raise ValueError(f"ftol must be a finite number > 0, got ftol={ftol!r}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got method={method!r}")
    if preconditioner not in PRECONDITIONERS:
        raise ValueError(f"preconditioner must be one of {', '.join(PRECONDITIONERS)}, "
                         f"got preconditioner={preconditioner!r}")
    if preconditioner == "qdldl" and "qdldl" not in available_backends():
        raise ValueError("preconditioner='qdldl' needs the qdldl package (pip install qdldl); "
                         "'superlu' or 'factor' work without it")
    if preconditioner == "ldl" and "ldl" not in available_backends():
        raise ValueError("preconditioner='ldl' needs numba (pip install numba); "
                         "'superlu' or 'factor' work without it")
    if maxiter is not None and (not isinstance(maxiter, (int, np.integer)) or maxiter < 0):
        raise ValueError(f"maxiter must be a non-negative integer or None, got {maxiter!r}")


def with_kappa(model, kappa):
    """The same problem at another bending stiffness (dataclass models only), or None."""
    if not dataclasses.is_dataclass(model) or not hasattr(model, "kappa"):
        return None
    fields = {f.name for f in dataclasses.fields(model) if f.init}
    kw = {k: getattr(model, k) for k in fields}
    kw["kappa"] = kappa
    return type(model)(**kw)


_THREADPOOLS = []


def _one_blas_thread():
    """A context that limits BLAS to one thread (threadpoolctl; a no-op without it).

    The dense BLAS work here is tiny (dot products of vectors, one (T, 16) x (16, 36)
    product per Hessian); BLAS threads only spin on it and take the cores from parallel
    runs (measured: one benchmark at 200 % CPU on 2 cores, and a second run beside it 2.5x
    slower than alone).  The limit holds only while a relaxation runs.
    """
    if not _THREADPOOLS:
        try:
            from threadpoolctl import ThreadpoolController
            _THREADPOOLS.append(ThreadpoolController())
        except ImportError:  # pragma: no cover - threadpoolctl is a dependency
            _THREADPOOLS.append(None)
    ctl = _THREADPOOLS[0]
    return contextlib.nullcontext() if ctl is None else ctl.limit(limits=1, user_api="blas")


def relax(model, x0, *, ftol=1e-10, method="newton", preconditioner="auto", maxiter=None,
          state=None, callback=None, check_minimum=True, kappa_continuation=False,
          **options) -> RelaxResult:
    """Relax ``model`` from ``x0`` to a local energy minimum.

    Parameters
    ----------
    model : problem with ``energy``, ``energy_gradient``, ``gradient``, ``hessian``,
        ``energy_change``, ``free``, ``used``, ``n_dof`` (an ``EnergyModel``); the fast paths
        use ``term_dofs``, ``term_keys``, ``hessian_into``, ``energy_terms``, ``residuals``,
        ``residual_jtw`` when it has them (:mod:`.assembly`, :mod:`.geodesic`).
    x0 : (2N,) float, start positions (units l0), interleaved; not modified.
    ftol : converged when max |force component| over free DOFs < ftol (units mu).
    method : 'newton' (trust-region Newton-PCG, FIRE 2.0 fallback), 'fire', 'fire2', or
        'lbfgs' (scipy L-BFGS-B, a reference).
    preconditioner : 'auto' (= 'factor', see :func:`choose_preconditioner`), 'factor'
        (sparse LDL^T with the fastest backend installed: ldl, else qdldl, else SuperLU),
        'ldl', 'qdldl' or 'superlu' (that backend), 'amg', 'jacobi' (Newton only).
    maxiter : Newton iterations (default :data:`NEWTON_MAXITER` = 5000) or FIRE/L-BFGS
        steps (default 200000).
    state : :class:`SolverState` from a previous result (``res.state``) to warm-start the
        linear algebra; it is checked for compatibility and rebuilt when needed.
    callback : ``callback(intermediate_result)`` after each iteration; raising
        ``StopIteration`` stops cleanly (status CALLBACK, success False).
    check_minimum : test the final Hessian for negative curvature (success only at a
        minimum).  With False, success means only max |force| < ftol.
    kappa_continuation : for cold starts with small kappa: relax at kappa * 10^k first and
        lower it by decades to the model's kappa (requires a dataclass model).
    **options : passed to :func:`quasistatic.solvers.newton.newton` or
        :func:`quasistatic.solvers.fire.fire` (e.g. ``maxstep``, ``curvature_tol``).
        ``rescue`` (Newton, default True): a relaxation that stalls or ends at a saddle
        (status STALLED or SADDLE) is continued once from where it stopped, with its own
        ``maxiter``, with ``grad_dE=True`` (energy changes below the energy's resolution
        judged from the forces); kept when it ends better (``res.rescue`` is ``'kept'``
        or ``'tried'``), and then ``method_used`` ends in ``+rescue``.

    Returns
    -------
    RelaxResult
    """
    _validate(ftol, method, preconditioner, maxiter)
    with _one_blas_thread():
        return _relax(model, x0, ftol, method, preconditioner, maxiter, state, callback,
                      check_minimum, kappa_continuation, options)


def _rescue(model, res, ftol, kind, maxiter, callback, check_minimum, options):
    """A stalled relaxation (or one at a saddle), continued from where it stopped with
    energy changes below the energy's resolution taken from the forces (``grad_dE``,
    :mod:`.geodesic`; also in the negative-curvature line search of :mod:`.newton`).

    Measured (docs/performance.md, session 6): on large, stressed networks (W = 64,
    E ~ 1.4 at gamma = 0.2) the term-wise energy change of a step that removes a force of
    ~1e-9 is ~1e-13, at the resolution ``1e-13 |E|`` of the acceptance test, and a step
    that also moves a soft mode raises |g|: every step is rejected and the solver stalls
    at max |f| ~ 1e-8 -- 1e-6.  Kept only when it ends better (converged, or a smaller max
    |f|); relaxations that converge without it are not touched (their path is the same).
    """
    opts = {k: v for k, v in options.items() if k not in ("step", "_E0g0")}
    r = newton(model, res.x, ftol=ftol, maxiter=maxiter, preconditioner=kind,
               state=res.get("state"), callback=callback, check_minimum=check_minimum,
               grad_dE=True, **opts)
    if not (r.success or r.fmax < res.fmax):
        res["rescue"] = "tried"
        return res
    for k in _SUM:
        r[k] = r[k] + res[k]
    r["time"] = {k: r.time.get(k, 0.0) + res.time.get(k, 0.0)
                 for k in set(r.time) | set(res.time)}
    r["method_used"] = f"{res.method_used}+rescue"
    r["rescue"] = "kept"
    if "continuation_stages" in res:
        r["continuation_stages"] = res["continuation_stages"]
    return r


def _relax(model, x0, ftol, method, preconditioner, maxiter, state, callback, check_minimum,
           kappa_continuation, options):
    t0 = time.perf_counter()
    rescue = options.pop("rescue", True)
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (model.n_dof,):
        raise ValueError(f"x0 must have shape ({model.n_dof},), got {x0.shape}")
    if not np.all(np.isfinite(x0)):
        return _nonfinite_result(model, x0, "x0 contains NaN/inf", state, t0)
    free = np.asarray(model.free, bool)
    E0, g0 = model.energy_gradient(x0)
    if not (np.isfinite(E0) and np.all(np.isfinite(g0))):
        return _nonfinite_result(model, x0, "energy/gradient at x0", state, t0)
    fm0 = float(np.max(np.abs(g0[free]))) if free.any() else 0.0
    curvature_tol = options.get("curvature_tol", 1e-10)

    if method in ("fire", "fire2"):
        res = fire(model, x0, ftol=ftol, variant=method, callback=callback,
                   maxiter=200_000 if maxiter is None else maxiter,
                   check_minimum=check_minimum, **options)
        res["state"] = state
        res["time"]["total"] = time.perf_counter() - t0
        return res
    if method == "lbfgs":
        return _lbfgs(model, x0, ftol, maxiter, callback, check_minimum, curvature_tol,
                      state, t0)

    kind = choose_preconditioner(model, preconditioner)
    if kind == "factor" and preconditioner != kind and preconditioner != "auto":
        options["factor_backend"] = preconditioner  # 'ldl', 'qdldl' or 'superlu'
    maxiter = NEWTON_MAXITER if maxiter is None else maxiter
    if kappa_continuation and fm0 >= ftol and getattr(model, "kappa", 0) > 0:
        # measured: the geodesic LM phase refactorises too often on cold starts (W = 64
        # continuation 12 s vs 7 s with the trust-region step); keep the trust region there
        lm_finish = "step" not in options
        options.setdefault("step", "trust")
        res = _continuation(model, x0, ftol, kind, maxiter, state, callback,
                            check_minimum, options, lm_finish=lm_finish)
    else:
        res = newton(model, x0, ftol=ftol, maxiter=maxiter, preconditioner=kind,
                     state=state, callback=callback, check_minimum=check_minimum,
                     _E0g0=(E0, g0), **options)
    if (rescue and res.status in (Status.STALLED, Status.SADDLE) and not options.get("grad_dE")
            and np.all(np.isfinite(res.x))):
        res = _rescue(model, res, ftol, kind, maxiter, callback, check_minimum, options)
    res["nfev"] += 1
    res["time"]["total"] = time.perf_counter() - t0
    return res


def _continuation(model, x0, ftol, kind, maxiter, state, callback, check_minimum, options,
                  lm_finish=False):
    """Relax at kappa_k = kappa * 10^k, k = K..0 (kappa_K >= 1e-2), warm-starting each.

    ``lm_finish``: if the last stage (the model's own kappa) ends without a minimum
    (iteration cap or stall of the trust-region steps), finish from where it stopped with
    the default Levenberg-Marquardt-geodesic step (measured: a W = 32, z = 3.6 cold start
    whose trust-region stage hit its cap at max |f| = 1e-5 after 1195 steps).
    """
    kappa = model.kappa
    ks = []
    k = kappa
    while k < 1e-2:
        k *= 10.0
        ks.append(k)
    x = x0
    agg = None
    for kk in ks[::-1]:
        m = with_kappa(model, kk)
        if m is None:
            break
        r = newton(m, x, ftol=max(ftol, 1e-6), maxiter=maxiter, preconditioner=kind,
                   state=state, callback=callback, check_minimum=False, **options)
        state = r.state
        x = r.x
        agg = _accumulate(agg, r)
        if r.status == Status.CALLBACK or r.status == Status.NONFINITE:
            return _finish_agg(agg, r)
    r = newton(model, x, ftol=ftol, maxiter=maxiter, preconditioner=kind, state=state,
               callback=callback, check_minimum=check_minimum, **options)
    agg = _accumulate(agg, r)
    if lm_finish and r.status in (Status.MAXITER, Status.STALLED):
        opts = {k: v for k, v in options.items() if k != "step"}
        r = newton(model, r.x, ftol=ftol, maxiter=maxiter, preconditioner=kind,
                   state=r.state, callback=callback, check_minimum=check_minimum,
                   step="geodesic", **opts)
        agg = _accumulate(agg, r)
        r["continuation_finish"] = "geodesic"
    return _finish_agg(agg, r)


_SUM = ("nit", "cg_iters", "n_setups", "nfev", "fire_iters", "n_fallbacks")


def _accumulate(agg, r):
    if agg is None:
        return {k: r[k] for k in _SUM} | {"time": dict(r.time), "stages": 1}
    for k in _SUM:
        agg[k] += r[k]
    for k, v in r.time.items():
        agg["time"][k] = agg["time"].get(k, 0.0) + v
    agg["stages"] += 1
    return agg


def _finish_agg(agg, r):
    r = RelaxResult(dict(r))
    for k in _SUM:
        r[k] = agg[k]
    r["time"] = agg["time"]
    r["continuation_stages"] = agg["stages"]
    return r


def _nonfinite_result(model, x0, where, state, t0):
    return RelaxResult(x=np.array(x0, float), energy=np.nan, fmax=np.nan, success=False,
                       status=int(Status.NONFINITE),
                       message=MESSAGES[Status.NONFINITE] + f" ({where})", nit=0,
                       cg_iters=0, n_setups=0, nfev=1, fire_iters=0, method_used="none",
                       time={"assembly": 0.0, "setup": 0.0, "solve": 0.0,
                             "total": time.perf_counter() - t0},
                       min_check=None, state=state)


def _lbfgs(model, x0, ftol, maxiter, callback, check_minimum, curvature_tol, state, t0):
    """scipy's L-BFGS-B on the free DOFs (a familiar reference; no warm state)."""
    from scipy.optimize import minimize

    free = np.flatnonzero(np.asarray(model.free, bool))
    x = np.array(x0, float)
    nfev = [0]

    def fg(y):
        x[free] = y
        E, g = model.energy_gradient(x)
        nfev[0] += 1
        return E, g[free]

    stopped = [False]

    def cb(intermediate_result):
        if callback is not None:
            try:
                xx = x.copy()
                xx[free] = intermediate_result.x
                gg = model.gradient(xx)
                fm = float(np.max(np.abs(gg[free]))) if len(free) else 0.0
                callback(RelaxResult(x=xx, energy=intermediate_result.fun, fmax=fm))
            except StopIteration:
                stopped[0] = True
                raise

    r = minimize(fg, x0[free], jac=True, method="L-BFGS-B", callback=cb,
                 options=dict(gtol=ftol, ftol=0.0, maxiter=200_000 if maxiter is None else maxiter,
                              maxfun=10 ** 7, maxcor=20))
    x[free] = r.x
    E, g = model.energy_gradient(x)
    fm = float(np.max(np.abs(g[free]))) if len(free) else 0.0
    if stopped[0]:
        status = Status.CALLBACK
    elif not np.isfinite(E):
        status = Status.NONFINITE
    elif fm < ftol:
        status = Status.SUCCESS
    else:
        status = Status.MAXITER if r.status == 1 else Status.STALLED
    min_info = None
    if status == Status.SUCCESS and check_minimum:
        chk = _check_minimum(model, x, curvature_tol=curvature_tol)
        min_info = {k: v for k, v in chk.items() if k not in ("direction", "factor", "dofs", "pin")}
        if not chk["passed"]:
            status = Status.SADDLE
    return RelaxResult(x=x, energy=E, fmax=fm, success=status == Status.SUCCESS,
                       status=int(status), message=MESSAGES[status] + f" (L-BFGS-B: {r.message})",
                       nit=int(r.nit), cg_iters=0, n_setups=0, nfev=nfev[0] + 1, fire_iters=0,
                       method_used="lbfgs", min_check=min_info, state=state,
                       time={"assembly": 0.0, "setup": 0.0, "solve": 0.0,
                             "total": time.perf_counter() - t0})
