r"""Force-dependent stochastic severing: rates, the exact Gillespie step, the event driver.

A network held at fixed shear ``gamma`` loses one bond per event.  Bond ``b`` severs at rate

    alpha_b = alpha0 * exp(c * tau_b)   if tau_b >= 0 (tension)
    alpha_b = alpha0                    if tau_b <  0 (compression)

with ``tau_b = mu (l_b - l0_b)/l0_b`` at the relaxed state.  Rates are handled as logarithms
(``log alpha_b = log alpha0 + c*max(tau_b, 0)``) and normalised by their maximum before any
``exp``, so ``|c*tau|`` of thousands neither overflows nor underflows.  Time is in units of
``1/alpha0``.  Each event: draw ``r1, r2`` (in that order, from the run's one Generator),
``dt = -ln(r1)/alpha_total``, pick the bond where ``r2*alpha_total`` falls in the cumulative
propensities, remove it with its triplets, prune what no longer carries stress, relax
warm-started from the previous positions (re-using the solver state), record.

With ``c = 0`` every rate is ``alpha0`` and neither the event order nor the times depend on the
mechanics, so the network is relaxed only at the record points the user asks for.
"""
from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .network import Network, check_params, make_network
from .stress import observables


# ---------------------------------------------------------------------------------------
# rates and the Gillespie step (pure functions)
# ---------------------------------------------------------------------------------------
def log_rates(tau: np.ndarray, c: float, alpha0: float = 1.0) -> np.ndarray:
    """``log alpha_b`` for tensions ``tau`` (M,): ``log alpha0 + c*max(tau, 0)``."""
    return math.log(alpha0) + c * np.maximum(tau, 0.0)


def gillespie_step(logr: np.ndarray, rng: np.random.Generator) -> tuple[int, float, float]:
    """One exact Gillespie draw from log-propensities ``logr`` (M,).

    Returns ``(index, dt, log_alpha_total)``.  ``r1`` then ``r2`` are drawn from ``rng``;
    ``dt = -ln(r1)/alpha_total`` is evaluated in log space; it underflows to 0 when
    ``alpha_total > ~1e308`` and is ``inf`` only when ``alpha_total < ~1e-308``.
    """
    r1 = 1.0 - rng.random()  # in (0, 1]: -ln(r1) is finite
    r2 = rng.random()
    m = float(np.max(logr))
    with np.errstate(under="ignore"):  # a weight below 1e-308 is exactly negligible
        w = np.exp(logr - m)  # in [0, 1], the largest is 1: no overflow, total >= 1
    cum = np.cumsum(w)
    total = cum[-1]
    log_total = m + math.log(total)
    k = int(np.searchsorted(cum, r2 * total, side="right"))
    k = min(k, len(w) - 1)
    e = -math.log(r1)
    # under a huge total rate dt underflows to an exact 0, which is what it is physically
    with np.errstate(over="ignore", under="ignore"):
        dt = float(np.exp(math.log(e) - log_total)) if e > 0 else 0.0
    return k, dt, log_total


# ---------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------
@dataclass
class SeverParams:
    """All parameters of a severing run (stored as HDF5 attributes).

    Network: ``W`` (even >= 4), ``z0`` starting connectivity in (0, 6] (must lie above the
    ``z_c(gamma)`` of interest), ``gamma``, ``kappa`` (units mu*l0^2), ``mu``, ``seed``;
    ``z_convention`` where ``z0`` is counted (``"pruned"``: on the simulated network;
    ``"diluted"``: the literature's, before pruning; see :func:`~quasistatic.make_network`).
    The ``z`` of the records is always that of the simulated (pruned) network.
    Kinetics: ``c`` feedback (1/mu), ``alpha0`` > 0 bare rate.
    Stop: ``z_min``, ``t_max``, ``max_events``, ``sigma_min`` (stop when sigma_xy falls
    below it; checked at relaxed records), or nothing left that spans the box.
    Records (only used when ``c == 0``; otherwise every event is relaxed and recorded):
    ``record_every`` events and/or ``record_dz`` drop in z, whichever comes first.
    Solver: ``ftol`` (max |force|), ``method``, ``preconditioner``; ``on_fail`` is
    ``"raise"`` (stop with an error) or ``"flag"`` (record ``converged = 0`` and go on).
    Output: ``snapshot_every`` events (0 = none), ``checkpoint_every`` events.
    """

    W: int = 32
    z0: float = 3.6
    gamma: float = 0.2
    kappa: float = 1e-5
    mu: float = 1.0
    c: float = 0.0
    alpha0: float = 1.0
    seed: int = 0
    z_min: float = 2.4
    t_max: float = math.inf
    max_events: int = 10**9
    sigma_min: float = -math.inf
    record_every: int = 0
    record_dz: float = 0.0
    ftol: float = 1e-10
    method: str = "newton"
    preconditioner: str = "auto"
    on_fail: str = "raise"
    snapshot_every: int = 0
    checkpoint_every: int = 25
    z_convention: str = "pruned"

    def validate(self) -> "SeverParams":
        check_params(W=self.W, z=self.z0, mu=self.mu, kappa=self.kappa, gamma=self.gamma,
                     z_convention=self.z_convention)
        if not (math.isfinite(self.alpha0) and self.alpha0 > 0):
            raise ValueError(f"alpha0 must be a finite number > 0, got alpha0={self.alpha0}")
        if not math.isfinite(self.c):
            raise ValueError(f"c must be a finite number, got c={self.c}")
        if not (0 <= self.z_min < self.z0):
            raise ValueError(f"z_min must lie in [0, z0={self.z0}), got z_min={self.z_min}")
        if not (self.t_max > 0):
            raise ValueError(f"t_max must be > 0, got t_max={self.t_max}")
        for name in ("max_events", "record_every", "snapshot_every", "checkpoint_every"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {name}={v}")
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be an integer >= 1, got {self.checkpoint_every}")
        if not (self.record_dz >= 0 and math.isfinite(self.record_dz)):
            raise ValueError(f"record_dz must be a finite number >= 0, got {self.record_dz}")
        if not (self.ftol > 0):
            raise ValueError(f"ftol must be > 0, got ftol={self.ftol}")
        if self.on_fail not in ("raise", "flag"):
            raise ValueError(f"on_fail must be 'raise' or 'flag', got {self.on_fail!r}")
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SeverParams":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: (v.item() if hasattr(v, "item") else v)
                      for k, v in d.items() if k in names})

    @property
    def force_dependent(self) -> bool:
        return self.c != 0 and self.gamma != 0


class RelaxationError(RuntimeError):
    """A relaxation did not converge and ``on_fail='raise'``."""


# ---------------------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------------------
RECORD_FIELDS = [
    ("event", "i8"), ("t", "f8"), ("dt", "f8"), ("log_alpha_total", "f8"), ("z", "f8"),
    ("n_bonds", "i8"), ("n_nodes", "i8"), ("severed", "i8"), ("tau_severed", "f8"), ("n_pruned", "i8"),
    ("relaxed", "i1"), ("converged", "i1"),
    ("sigma_xx", "f8"), ("sigma_xy", "f8"), ("sigma_yx", "f8"), ("sigma_yy", "f8"),
    ("H_stretch", "f8"), ("H_bend", "f8"), ("H_total", "f8"), ("bend_fraction", "f8"),
    ("nonaffinity", "f8"), ("fmax", "f8"), ("solver", "S16"), ("nit", "i8"),
    ("cg_iters", "i8"), ("relax_time", "f8"), ("prune_time", "f8"),
]
RECORD_DTYPE = np.dtype(RECORD_FIELDS)
MECHANICS = ["sigma_xx", "sigma_xy", "sigma_yx", "sigma_yy", "H_stretch", "H_bend",
             "H_total", "bend_fraction", "nonaffinity", "fmax"]


def records_to_array(rows: list[dict]) -> np.ndarray:
    out = np.zeros(len(rows), dtype=RECORD_DTYPE)
    for name in RECORD_DTYPE.names:
        if name == "solver":
            out[name] = [str(r.get(name, "")).encode()[:16] for r in rows]
        else:
            out[name] = [r.get(name, np.nan if RECORD_DTYPE[name].kind == "f" else 0)
                         for r in rows]
    return out


@dataclass
class SeverResult:
    """What :func:`sever` returns.

    ``records`` is a structured array (one row per event, row 0 the initial state; the
    mechanics columns are NaN where ``relaxed == 0``, see docs/io.md); ``pruned`` the list
    of bond indices pruned with each event; ``stop_reason`` says which stop condition ended
    the run; ``network`` is the final state; ``timings`` the wall-time split.
    """

    params: SeverParams
    records: np.ndarray
    pruned: list
    stop_reason: str
    network: Network
    timings: dict = field(default_factory=dict)
    path: str | None = None

    def relaxed(self) -> np.ndarray:
        """Only the rows at which the network was relaxed (all rows when c != 0)."""
        return self.records[self.records["relaxed"] == 1]


# ---------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------
class _Runner:
    """State of one run between events (kept small: it is what a checkpoint stores)."""

    def __init__(self, p: SeverParams, net: Network, rng: np.random.Generator,
                 t=0.0, event=0):
        from .solvers import relax  # late import: the solver module is heavy

        self._relax = relax
        self.p = p
        self.net = net
        self.rng = rng
        self.t = float(t)
        self.event = int(event)
        self.solver_state = None
        self.model = None
        self.tau = None
        self.timings = dict(relax=0.0, prune=0.0, bookkeeping=0.0, io=0.0)
        self.snapshots = []  # (event, positions, active) not yet written

    def relax(self, cold=False) -> dict:
        """Relax the current topology warm-started from the current positions.

        ``cold``: the start is the affine state (event 0); it is relaxed by kappa
        continuation (from larger kappa down by decades), which reaches a minimum far more
        reliably from there and defines which minimum the run starts from.
        """
        p, net = self.p, self.net
        t0 = time.perf_counter()
        self.model = m = net.model()
        opts = dict(kappa_continuation=True) if (cold and p.method == "newton"
                                                  and p.kappa > 0) else {}
        res = self._relax(m, net.x.ravel(), ftol=p.ftol, method=p.method,
                          preconditioner=p.preconditioner, state=self.solver_state, **opts)
        if not res.success and not opts and p.method == "newton" and p.kappa > 0:
            # a hard rearrangement: retry once from the same start by kappa continuation
            res2 = self._relax(m, net.x.ravel(), ftol=p.ftol, method=p.method,
                               preconditioner=p.preconditioner, kappa_continuation=True)
            if res2.success or res2.fmax < res.fmax:
                res2.method_used = f"{res2.method_used}+retry"
                res = res2
        self.solver_state = getattr(res, "state", None)
        dt = time.perf_counter() - t0
        self.timings["relax"] += dt
        if not np.all(np.isfinite(res.x)):
            raise RelaxationError(f"event {self.event}: the relaxation returned non-finite "
                                  f"positions ({res.message})")
        if not res.success and p.on_fail == "raise":
            raise RelaxationError(
                f"event {self.event}: relaxation did not converge ({res.message}; "
                f"fmax={res.fmax:.3g}, ftol={p.ftol:g}); rerun with on_fail='flag' to "
                f"record it and go on")
        net.x = res.x.reshape(-1, 2).copy()
        self.tau = m.tensions(res.x)
        obs = observables(m, res.x, net.lattice.X)
        obs.update(relaxed=1, converged=int(bool(res.success)), nit=int(res.nit),
                   cg_iters=int(getattr(res, "cg_iters", 0)), solver=res.method_used,
                   relax_time=dt)
        return obs

    def topology_row(self) -> dict:
        net = self.net
        return dict(event=self.event, t=self.t, z=net.z, n_bonds=net.n_bonds,
                    n_nodes=net.n_nodes, relaxed=0, converged=0)


def _stop_reason(p: SeverParams, r: _Runner, last: dict) -> str | None:
    if r.net.n_bonds == 0:
        return "nothing left that spans the box"
    if r.net.z <= p.z_min:
        return f"z <= z_min ({r.net.z:.4f} <= {p.z_min})"
    if r.t >= p.t_max:
        return f"t >= t_max ({r.t:.4g} >= {p.t_max})"
    if r.event >= p.max_events:
        return f"max_events reached ({p.max_events})"
    if last.get("relaxed") and last.get("sigma_xy", math.inf) < p.sigma_min:
        return f"sigma_xy below sigma_min ({last['sigma_xy']:.3g} < {p.sigma_min})"
    return None


def sever(params: SeverParams | None = None, *, out=None, resume: bool = False,
          callback=None, progress: bool | None = None, **kwargs) -> SeverResult:
    """Run force-dependent stochastic severing at fixed shear.

    Parameters
    ----------
    params : SeverParams, or give its fields as keyword arguments
        (``sever(W=32, z0=3.6, gamma=0.2, kappa=1e-5, c=-50)``).
    out : path of the HDF5 record (optional).  It is written atomically at every
        checkpoint, so it is readable whenever the run is killed.
    resume : continue the run stored in ``out`` from its last checkpoint; the parameters
        must equal the stored ones.
    callback : ``callback(row: dict)`` for every recorded row; raising StopIteration ends
        the run cleanly with a final record.
    progress : show a progress bar (default: only when stderr is a terminal).

    Returns
    -------
    SeverResult
    """
    from .io import RunFile

    if params is None:
        params = SeverParams(**kwargs)
    elif kwargs:
        params = dataclasses.replace(params, **kwargs)
    p = params.validate()
    run_file = None
    if out is not None:
        run_file = RunFile(out, p, resume=resume)  # validates the path / stored params
    elif resume:
        raise ValueError("resume=True needs out= (the file to resume from)")

    t_start = time.perf_counter()
    rows: list[dict] = []
    pruned: list = []
    if run_file is not None and run_file.checkpoint is not None:
        ck = run_file.checkpoint
        net, rng = ck["network"], ck["rng"]
        r = _Runner(p, net, rng, t=ck["t"], event=ck["event"])
        rows, pruned = run_file.rows, run_file.pruned
        last = rows[-1] if rows else {}
        if p.force_dependent:
            # the checkpoint holds the relaxed positions: their tensions are the rates' input
            # (no relaxation here, so the solver starts afresh at the next event, as the
            # uninterrupted run does after writing this checkpoint)
            r.model = net.model()
            r.tau = r.model.tensions(net.x.ravel())
    else:
        ss = np.random.SeedSequence(p.seed)
        net_ss, ev_ss = ss.spawn(2)
        net = make_network(p.W, p.z0, kappa=p.kappa, mu=p.mu, gamma=p.gamma,
                           rng=np.random.default_rng(net_ss), z_convention=p.z_convention)
        r = _Runner(p, net, np.random.default_rng(ev_ss))
        row = r.topology_row()
        row.update(severed=-1, n_pruned=0, dt=0.0, log_alpha_total=np.nan)
        row.update(r.relax(cold=True))
        rows.append(row)
        pruned.append(np.zeros(0, np.int64))
        if run_file is not None:
            if p.snapshot_every:
                r.snapshots.append((0, net.x.copy(), net.active.copy()))
            run_file.write_initial(net)
            t0 = time.perf_counter()
            run_file.flush(rows, pruned, r)
            r.timings["io"] += time.perf_counter() - t0
        last = row

    bar = _progress(p, r, progress)
    # z of the last relaxed record: the c = 0 record schedule continues from it on resume
    z_last_record = next((row["z"] for row in reversed(rows) if row.get("relaxed")), r.net.z)
    stop = _stop_reason(p, r, last)
    try:
        while stop is None:
            tb = time.perf_counter()
            act = np.flatnonzero(r.net.active)
            if p.force_dependent:
                # tensions of the active bonds, in the order of the model's bonds
                logr = log_rates(r.tau, p.c, p.alpha0)
            else:
                logr = np.full(len(act), math.log(p.alpha0))
            k, dt, log_total = gillespie_step(logr, r.rng)
            b = int(act[k])
            tau_b = float(r.tau[k]) if p.force_dependent else np.nan
            r.t += dt
            r.event += 1
            r.timings["bookkeeping"] += time.perf_counter() - tb
            t0 = time.perf_counter()
            gone, _ = r.net.remove_bonds([b])
            r.timings["prune"] += (tp := time.perf_counter() - t0)
            row = r.topology_row()
            row.update(severed=b, tau_severed=tau_b, n_pruned=len(gone), dt=dt,
                       log_alpha_total=log_total, prune_time=tp)
            stop = _stop_reason(p, r, row)
            # with c = 0 nothing between records needs the mechanics
            must_relax = (p.force_dependent or stop is not None
                          or (not p.record_every and not p.record_dz)
                          or (p.record_every and r.event % p.record_every == 0)
                          or (p.record_dz and z_last_record - row["z"] >= p.record_dz - 1e-12))
            snap = bool(p.snapshot_every and r.event % p.snapshot_every == 0)
            must_relax = must_relax or snap
            if must_relax and r.net.n_bonds == 0:
                # nothing left: the stress has dropped to exactly zero
                row.update({k: 0.0 for k in MECHANICS}, nonaffinity=np.nan,
                           bend_fraction=np.nan, relaxed=1, converged=1, solver="none")
            elif must_relax:
                try:
                    row.update(r.relax())
                except RelaxationError:
                    if run_file is not None:
                        run_file.fail(rows, pruned, f"relaxation failed at event {r.event}")
                    raise
                z_last_record = row["z"]
                stop = stop or _stop_reason(p, r, row)
            rows.append(row)
            pruned.append(gone)
            if snap:
                r.snapshots.append((r.event, r.net.x.copy(), r.net.active.copy()))
            if callback is not None:
                try:
                    callback(dict(row))
                except StopIteration:
                    stop = "stopped by callback"
                    if not row.get("relaxed") and r.net.n_bonds > 0:
                        row.update(r.relax())  # the final record is always relaxed
            if bar is not None:
                bar.update(1)
                bar.set_postfix(z=f"{row['z']:.3f}", sigma=f"{row.get('sigma_xy', np.nan):.3g}",
                                refresh=False)
            if run_file is not None and (r.event % p.checkpoint_every == 0 or stop):
                t0 = time.perf_counter()
                run_file.flush(rows, pruned, r)
                r.timings["io"] += time.perf_counter() - t0
                # start the solver afresh after a checkpoint, as a resumed run does
                r.solver_state = None
    finally:
        if bar is not None:
            bar.close()
    if run_file is not None:
        run_file.finish(stop)
    r.timings["total"] = time.perf_counter() - t_start
    return SeverResult(p, records_to_array(rows), pruned, stop, r.net, r.timings,
                       None if out is None else os.fspath(out))


def _progress(p, r, progress):
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress:
        return None
    from tqdm import tqdm

    est = max(int(r.net.n_bonds - p.z_min * r.net.n_nodes / 2), 1)
    return tqdm(total=est, initial=r.event, desc="severing", unit="ev", dynamic_ncols=True)
