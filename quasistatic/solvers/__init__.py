"""Relaxation to the energy minimum: Newton-PCG with a trust region, FIRE, FIRE 2.0.

Public API::

    res = relax(model, x0, ftol=1e-10, method="newton", preconditioner="auto",
                maxiter=None, state=None, callback=None, check_minimum=True)

``res`` is a :class:`RelaxResult`; pass ``res.state`` (a :class:`SolverState`) to the next
call to reuse the preconditioner across severing events.  Modules: :mod:`.newton`
(trust-region Newton, Steihaug-Toint PCG), :mod:`.fire` (FIRE / FIRE 2.0),
:mod:`.precond` (sparse factors, pyamg, Jacobi), :mod:`.ldl` (the compiled LDL^T),
:mod:`.ordering` (fill-reducing orderings, METIS kept off SIGTERM's path),
:mod:`.assembly` (cached reduced Hessian assembly), :mod:`.minimum` (translation pinning,
inertia test), :mod:`.result`.
"""
from .fire import fire
from .ldl import get_threads, set_threads, using_threads
from .minimum import check_minimum, reduced_dofs
from .newton import newton, steihaug
from .relax import METHODS, PRECONDITIONERS, choose_preconditioner, relax
from .result import RelaxResult, SolverState, Status

__all__ = ["relax", "RelaxResult", "SolverState", "Status", "fire", "newton", "steihaug",
           "check_minimum", "reduced_dofs", "choose_preconditioner", "METHODS",
           "PRECONDITIONERS"]
