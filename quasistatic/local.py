r"""Local-first relaxation after a cut: relax the cut's neighbourhood, then the whole network.

After a bond is cut the force imbalance is local at first.  :func:`relax_local_first` relaxes
a *sub-problem* first -- only the nodes within graph distance ``R`` (bonds of the current
network) of the cut's end nodes move, every other node is frozen at the previous minimum --
and hands the point to the global solver (Levenberg-Marquardt phase + trust-region Newton
certificate, unchanged), which does the far-field relaxation and certifies the minimum.

The sub-problem is an :class:`~quasistatic.energy.EnergyModel` of the same nodes that keeps
only the terms touching a free node (the others are constant while those nodes are frozen,
so the sub-problem's energy differs from the full one by a constant and every step it accepts
lowers the full energy by the same amount) and whose ``free`` mask is the neighbourhood.  The
solvers see an ordinary problem with fewer free DOFs; the choice of the neighbourhood (a
graph distance on the network) stays here, on the model side.

Off by default everywhere (``SeverParams(local_first=0)``): the default path is unchanged
bit for bit.  The final state passes the same certificate (max |force| < ftol over all free
DOFs, inertia or Weyl check of the full reduced Hessian); a different path may end an event
in another nearby minimum (docs/performance.md, "Session 5").
"""
from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from .energy import EnergyModel

#: the local phase stops at max |force| (over its free DOFs) below this fraction of the
#: initial max |force| of the whole network (or ftol, whichever is larger)
LOCAL_RTOL = 1e-4
#: Newton/LM steps allowed to the local phase (it only has to get the point closer)
LOCAL_MAXITER = 200
#: a neighbourhood holding more than this fraction of the nodes is not worth a local phase
MAX_FRACTION = 0.5


def check_radius(radius, name="local_first") -> int:
    """``radius`` as an int >= 1 (0 means off and is accepted by the callers, not here)."""
    if isinstance(radius, bool) or not isinstance(radius, (int, float, np.integer,
                                                            np.floating)):
        raise TypeError(f"{name} must be an integer >= 1 (graph distance in bonds), got "
                        f"{type(radius).__name__} {radius!r}")
    if not (math.isfinite(radius) and int(radius) == radius and radius >= 1):
        raise ValueError(f"{name} must be an integer >= 1 (graph distance in bonds), got "
                         f"{name}={radius}")
    return int(radius)


def bond_graph(model: EnergyModel) -> sp.csr_matrix:
    """Symmetric (N, N) adjacency of the model's bonds (image offsets ignored: periodic)."""
    b = np.asarray(model.bonds, np.int64).reshape(-1, 2)
    n = model.n_nodes
    i = np.concatenate([b[:, 0], b[:, 1]])
    j = np.concatenate([b[:, 1], b[:, 0]])
    return sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))


def neighbourhood(model: EnergyModel, seeds, radius: int, graph=None) -> np.ndarray:
    """(N,) bool: used nodes within ``radius`` bonds of any of ``seeds`` (node indices).

    Seeds that carry no term (pruned with the cut) are dropped; no seed left gives an
    all-False mask.  Breadth-first by scipy's unweighted Dijkstra (compiled, no Python
    loop over nodes).
    """
    radius = check_radius(radius, "radius")
    seeds = np.unique(np.asarray(seeds, np.int64).ravel())
    seeds = seeds[(seeds >= 0) & (seeds < model.n_nodes)]
    seeds = seeds[np.asarray(model.used, bool)[seeds]]
    if len(seeds) == 0:
        return np.zeros(model.n_nodes, bool)
    G = bond_graph(model) if graph is None else graph
    d = dijkstra(G, directed=False, indices=seeds, unweighted=True, limit=radius + 0.5,
                 min_only=True)
    return np.isfinite(d) & np.asarray(model.used, bool)


def local_model(model: EnergyModel, nodes: np.ndarray) -> EnergyModel:
    """The sub-problem in which only ``nodes`` ((N,) bool) move.

    Same nodes, box and stiffnesses; only the bonds and triplets with at least one node in
    ``nodes`` (the others are constant while those nodes are frozen); ``free`` is ``nodes``
    (on used nodes).  Positions are the full (2N,) vector, as for ``model``.
    """
    nodes = np.asarray(nodes, bool)
    kb = nodes[model.bonds].any(axis=1)
    kt = nodes[model.triplets].any(axis=1) if len(model.triplets) else np.zeros(0, bool)
    sub = EnergyModel(model.n_nodes, model.bonds[kb], model.images[kb], model.l0[kb],
                      model.triplets[kt], model.trip_images[kt], model.phi0[kt],
                      model.lbar[kt], model.box, model.mu, model.kappa)
    sub.free = np.repeat(nodes & sub.used, 2)
    sub.fast = model.fast
    return sub


def relax_local_first(model: EnergyModel, x0, seeds, radius: int, *, relax=None,
                      state=None, ftol=1e-10, grow=False, local_rtol=LOCAL_RTOL,
                      local_maxiter=LOCAL_MAXITER, **kw):
    """Relax the neighbourhood of ``seeds`` first, then the whole ``model`` from there.

    Parameters
    ----------
    model : the full problem; x0 : (2N,) start (the previous minimum after the cut)
    seeds : node indices of the cut (end nodes of the removed bonds)
    radius : R >= 1, graph distance (in bonds) of the nodes free in the local phase
    relax : the relax function to call (default :func:`quasistatic.solvers.relax`)
    state : warm :class:`~quasistatic.solvers.result.SolverState` of the *global* solver
        (the local phase starts its own; the global state is not touched by it)
    grow : if the local phase leaves a max |force| on the frozen nodes above its target,
        double R and relax again (R, 2R, 4R, ...) while the neighbourhood holds at most
        ``MAX_FRACTION`` of the nodes
    local_rtol : the local phase stops at max |f| < max(ftol, local_rtol * f0), f0 the
        initial max |force| of the whole network (units mu)
    local_maxiter : step cap of each local phase
    **kw : passed to the global call, and to the local one except ``maxiter``,
        ``callback`` and ``kappa_continuation`` (``method``, ``preconditioner``, ...)

    Returns
    -------
    The global phase's :class:`~quasistatic.solvers.result.RelaxResult` (its ``nit``,
    ``n_setups`` are the global phase's), with ``local`` = dict(radius, n_free, nit,
    n_setups, time, fmax_in, fmax_out, energy_drop, rounds) describing the local phase
    (``rounds = 0``: none was run, e.g. no seed left or the neighbourhood too large).
    """
    from .solvers import relax as _default_relax
    from .solvers.result import SolverState

    radius = check_radius(radius, "radius")
    relax = _default_relax if relax is None else relax
    t0 = time.perf_counter()
    x = np.array(x0, float)
    free_all = np.asarray(model.free, bool)
    g = model.gradient(x)
    f0 = float(np.max(np.abs(g[free_all]))) if free_all.any() else 0.0
    target = max(ftol, local_rtol * f0)
    info = dict(radius=radius, n_free=0, nit=0, n_setups=0, time=0.0, fmax_in=f0,
                fmax_out=f0, energy_drop=0.0, rounds=0)
    # the local phase takes its own step cap, no callback and no kappa continuation
    kw_local = {k: v for k, v in kw.items()
                if k not in ("maxiter", "callback", "kappa_continuation")}
    G = bond_graph(model)
    used = np.asarray(model.used, bool)
    n_used = max(int(used.sum()), 1)
    R = radius
    while f0 >= ftol:
        nodes = neighbourhood(model, seeds, R, graph=G)
        if not nodes.any() or nodes.sum() > MAX_FRACTION * n_used:
            break
        sub = local_model(model, nodes)
        # pin a frozen node of the sub-problem (a boundary node: it carries one of its
        # terms): the frozen boundary already removes the translations, and a pinned free
        # node would change the sub-problem
        frozen = np.flatnonzero(sub.used & ~nodes)
        if len(frozen) == 0:
            break
        st = SolverState(n_dof=model.n_dof, pin=int(frozen[0]))
        E_in = sub.energy(x)
        r = relax(sub, x, ftol=target, state=st, maxiter=local_maxiter, **kw_local)
        info["rounds"] += 1
        info["nit"] += int(r.nit)
        info["n_setups"] += int(r.n_setups)
        info["n_free"] = int(nodes.sum())
        info["radius"] = R
        dE = float(sub.energy_change(r.x, x)) if hasattr(sub, "energy_change") else (
            float(r.energy) - E_in)
        if np.all(np.isfinite(r.x)) and dE <= 0.0:
            x = r.x
            info["energy_drop"] -= dE
        if not grow:
            break
        g = model.gradient(x)
        out = np.repeat(~nodes, 2) & free_all
        f_out = float(np.max(np.abs(g[out]))) if out.any() else 0.0
        if f_out < target:
            break
        R *= 2
    g = model.gradient(x)
    info["fmax_out"] = float(np.max(np.abs(g[free_all]))) if free_all.any() else 0.0
    info["time"] = time.perf_counter() - t0
    res = relax(model, x, ftol=ftol, state=state, **kw)
    res["local"] = info
    res["time"]["total"] = res["time"].get("total", 0.0) + info["time"]
    return res
