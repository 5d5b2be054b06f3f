r"""Force-dependent stochastic severing: rates, the exact Gillespie step, the event driver.

A network held at fixed shear ``gamma`` loses one bond per event.  Bond ``b`` severs at rate

    alpha_b = alpha0 * exp(c * tau_b)   if tau_b >= 0 (tension)
    alpha_b = alpha0                    if tau_b <  0 (compression)

with ``tau_b = mu (l_b - l0_b)/l0_b`` at the relaxed state.  Rates are handled as logarithms
(``log alpha_b = log alpha0 + c*max(tau_b, 0)``) and normalised by their maximum before any
``exp``, so ``|c*tau|`` of thousands neither overflows nor underflows.  Time is in units of
``1/alpha0``.  Each event: draw ``r1, r2`` (in that order, from the run's one Generator),
``dt = -ln(r1)/alpha_total`` (kept as ``log dt`` too, and ``t`` as ``log t``: at huge
``c*tau`` the rates pass 1e308 and ``dt`` underflows to 0, while its logarithm stays
exact), pick the bond where ``r2*alpha_total`` falls in the cumulative propensities,
remove it with its triplets, prune what no longer carries stress, relax warm-started from
the previous positions (re-using the solver state, which starts afresh at every checkpoint
event), record.

With ``c = 0`` every rate is ``alpha0`` and neither the event order nor the times depend on the
mechanics, so the network is relaxed only at the record points the user asks for.
"""
from __future__ import annotations

import dataclasses
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import signals as _signals
from .network import Network, check_params, check_real, check_seed, make_network
from .records import MECHANICS, RECORD_DTYPE, RECORD_FIELDS, records_to_array  # noqa: F401
from .stress import observables


# ---------------------------------------------------------------------------------------
# rates and the Gillespie step (pure functions)
# ---------------------------------------------------------------------------------------
def log_rates(tau: np.ndarray, c: float, alpha0: float = 1.0) -> np.ndarray:
    """``log alpha_b`` for tensions ``tau`` (M,): ``log alpha0 + c*max(tau, 0)``."""
    return math.log(alpha0) + c * np.maximum(tau, 0.0)


def gillespie_draw(logr: np.ndarray, rng: np.random.Generator) -> tuple[int, float, float]:
    """One exact Gillespie draw from log-propensities ``logr`` (M,), all in log space.

    Returns ``(index, log_dt, log_alpha_total)``; ``log_dt = ln(-ln r1) - log_alpha_total``
    is exact whatever the total rate (``-inf`` only when ``r1 == 1``).  ``r1`` then ``r2``
    are drawn from ``rng``.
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
    log_dt = math.log(e) - log_total if e > 0 else -math.inf
    return k, log_dt, log_total


def _exp(v: float) -> float:
    with np.errstate(over="ignore", under="ignore"):
        return float(np.exp(v))


def gillespie_step(logr: np.ndarray, rng: np.random.Generator) -> tuple[int, float, float]:
    """One exact Gillespie draw from log-propensities ``logr`` (M,).

    Returns ``(index, dt, log_alpha_total)``, the same draw as :func:`gillespie_draw` with
    ``dt = exp(log_dt)``: it underflows to 0 when ``alpha_total > ~1e308`` and is ``inf``
    only when ``alpha_total < ~1e-308`` (the driver keeps ``log_dt`` as well).
    """
    k, log_dt, log_total = gillespie_draw(logr, rng)
    return k, _exp(log_dt), log_total


# ---------------------------------------------------------------------------------------
# parameters
# ---------------------------------------------------------------------------------------
#: alpha0 only sets the unit of time; outside this range t or the rates leave float64
ALPHA0_RANGE = (1e-100, 1e100)
#: the largest event_ftol accepted [mu]
EVENT_FTOL_MAX = 1e-2
INT_FIELDS = ("W", "seed", "max_events", "record_every", "snapshot_every",
              "checkpoint_every", "local_first", "threads", "event_check")
STR_FIELDS = ("method", "preconditioner", "on_fail")


def _integer(name: str, v, lo: int, hi: int | None = None) -> int:
    """``v`` as an int in [lo, hi]: an integer, or a float with an integral value."""
    rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be an integer {rng}, got {type(v).__name__} {v!r}")
    if not (math.isfinite(v) and int(v) == v) or v < lo or (hi is not None and v > hi):
        raise ValueError(f"{name} must be an integer {rng}, got {name}={v}")
    return int(v)


@dataclass
class SeverParams:
    """All parameters of a severing run (stored as HDF5 attributes).

    Network: ``W`` (even, in [4, 2048]), ``z0`` starting connectivity in (0, 6] (must lie
    above the ``z_c(gamma)`` of interest), ``gamma`` (|gamma| <= 100) the applied strain of
    the deformation ``mode`` (``"shear"``, the default: simple shear gamma; ``"pure"``,
    ``"bulk"``, ``"uniaxial"``: the strain eps of :func:`quasistatic.deformation.
    deformation_gradient`, eps > -1; uniaxial relaxes the transverse stress to zero at every
    relaxation), ``kappa`` (units
    mu*l0^2), ``mu``, ``seed`` (integer in [0, 2**63 - 1]); ``z_convention`` where ``z0`` is
    counted (``"pruned"``: on the simulated network; ``"diluted"``: the literature's, before
    pruning; see :func:`~quasistatic.make_network`).  The ``z`` of the records is always that
    of the simulated (pruned) network.
    Kinetics: ``c`` feedback (1/mu), ``alpha0`` in [1e-100, 1e100] bare rate.
    Stop: ``z_min``, ``t_max``, ``max_events``, ``sigma_min`` (stop when the mode's stress,
    sigma_xy for shear, falls below it; checked at relaxed records), or nothing left that spans the box.
    Records (used when ``c == 0``, and with ``event_ftol > 0``; otherwise every event is
    relaxed and recorded): ``record_every`` events and/or ``record_dz`` drop in z, whichever
    comes first.
    ``event_ftol`` (units mu; 0 = off, the default; else in [ftol, 1e-2]): with c != 0 an
    event between records is relaxed only until ``max |force| <= event_ftol`` -- the rates
    of the next draw come from that state -- and is not recorded (``relaxed = 0``); records
    are relaxed on to ``ftol``.  It needs a record schedule.  It is an approximation of the
    kinetics whose error is measured, not bounded: docs/performance.md, "Session 7".
    ``event_check`` (1, the default, or 0; only with ``event_ftol > 0``): whether an event
    between records ends, like a record, at a minimum certified by the inertia test.  With 0
    it ends as soon as ``max |force| <= event_ftol``: a loose state may then lie part-way
    along a soft mechanism (negative curvature at the test's resolution), which the next
    relaxation continues; records are always tested.  A further approximation of the
    kinetics, measured: docs/performance.md, "Session 18".
    Solver: ``ftol`` (max |force|), ``method``, ``preconditioner``; ``on_fail`` is
    ``"raise"`` (stop with an error) or ``"flag"`` (record ``converged = 0`` and go on);
    ``local_first`` (integer R >= 1, Newton only; 0 = off, the default) relaxes the nodes
    within R bonds of the bonds removed since the last relaxation first, the rest frozen,
    then the whole network (:func:`quasistatic.local.relax_local_first`; measured in
    docs/performance.md, "Session 5"); ``threads`` (1, the default, or 2) for the
    factorisations and solves (:func:`quasistatic.solvers.set_threads`: one run on an idle
    machine: 0.84-0.97x the wall time per Newton step at W = 64 and 0.86x at W = 128,
    docs/performance.md, "Session 17"; the minima differ by rounding from those of one
    thread).
    Output: ``snapshot_every`` events (0 = none), ``checkpoint_every`` events (also the
    events at which the solver starts afresh, with or without a file).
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
    mode: str = "shear"
    local_first: int = 0
    event_ftol: float = 0.0
    threads: int = 1
    event_check: int = 1

    def validate(self) -> "SeverParams":
        """Check every field (TypeError for a wrong type, ValueError for a value out of
        range, each naming the field and its allowed range) and normalise the types."""
        for name in ("z0", "gamma", "kappa", "mu", "c", "alpha0", "z_min", "t_max",
                     "sigma_min", "record_dz", "ftol", "event_ftol"):
            setattr(self, name, check_real(name, getattr(self, name)))
        for name in STR_FIELDS:
            v = getattr(self, name)
            if not isinstance(v, str):
                raise TypeError(f"{name} must be a string, got {type(v).__name__} {v!r}")
        self.W = _integer("W", self.W, 4)
        check_params(W=self.W, mu=self.mu, kappa=self.kappa, gamma=self.gamma,
                     z_convention=self.z_convention)
        from .deformation import check_mode, check_strain

        check_mode(self.mode)
        if self.mode != "shear":
            check_strain(self.mode, self.gamma, "gamma")
        if not (math.isfinite(self.z0) and 0 < self.z0 <= 6):
            raise ValueError(f"z0 must lie in (0, 6], got z0={self.z0}")
        check_seed(self.seed)
        self.seed = _integer("seed", self.seed, 0, 2**63 - 1)
        lo, hi = ALPHA0_RANGE
        if not (lo <= self.alpha0 <= hi):
            raise ValueError(f"alpha0 must be a finite number in [{lo:g}, {hi:g}] (it sets "
                             f"the unit of time), got alpha0={self.alpha0}")
        if not math.isfinite(self.c):
            raise ValueError(f"c must be a finite number, got c={self.c}")
        if not (0 <= self.z_min < self.z0):
            raise ValueError(f"z_min must lie in [0, z0={self.z0}), got z_min={self.z_min}")
        if not (self.t_max > 0):
            raise ValueError(f"t_max must be > 0 (inf: no limit), got t_max={self.t_max}")
        if math.isnan(self.sigma_min):
            raise ValueError("sigma_min must be a number or -inf (no limit), got sigma_min=nan")
        for name in ("max_events", "record_every", "snapshot_every"):
            setattr(self, name, _integer(name, getattr(self, name), 0))
        self.checkpoint_every = _integer("checkpoint_every", self.checkpoint_every, 1)
        if not (self.record_dz >= 0 and math.isfinite(self.record_dz)):
            raise ValueError(f"record_dz must be a finite number >= 0, "
                             f"got record_dz={self.record_dz}")
        from .solvers.relax import METHODS, PRECONDITIONERS

        if not (math.isfinite(self.ftol) and self.ftol > 0):
            raise ValueError(f"ftol must be a finite number > 0, got ftol={self.ftol}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, "
                             f"got method={self.method!r}")
        if self.preconditioner not in PRECONDITIONERS:
            raise ValueError(f"preconditioner must be one of {', '.join(PRECONDITIONERS)}, "
                             f"got preconditioner={self.preconditioner!r}")
        self.local_first = _integer("local_first", self.local_first, 0)
        self.threads = _integer("threads", self.threads, 1, 2)
        if isinstance(self.event_check, (bool, np.bool_)):
            self.event_check = int(self.event_check)
        self.event_check = _integer("event_check", self.event_check, 0, 1)
        if self.local_first and self.method != "newton":
            raise ValueError(f"local_first (R >= 1) needs method='newton', got "
                             f"method={self.method!r}; local_first=0 turns it off")
        if not (self.event_ftol == 0 or self.ftol <= self.event_ftol <= EVENT_FTOL_MAX):
            raise ValueError(f"event_ftol must be 0 (off: every event relaxed to ftol) or lie "
                             f"in [ftol={self.ftol:g}, {EVENT_FTOL_MAX:g}], "
                             f"got event_ftol={self.event_ftol}")
        if self.event_ftol and not (self.record_every or self.record_dz):
            raise ValueError(f"event_ftol={self.event_ftol:g} relaxes only the records to "
                             f"ftol: give record_every >= 1 or record_dz > 0 (or event_ftol=0)")
        if not self.event_check and not self.event_ftol:
            raise ValueError("event_check=0 applies to the events between records that "
                             "event_ftol relaxes loosely: give event_ftol in "
                             f"[ftol={self.ftol:g}, {EVENT_FTOL_MAX:g}] (or event_check=1)")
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


class RunInterrupted(KeyboardInterrupt):
    """:func:`sever` stopped by SIGINT or SIGTERM at an event boundary, its rows saved.

    A :class:`KeyboardInterrupt`, so code that handles Ctrl-C handles it.  Attributes:
    ``signal`` (name), ``signum``, ``event`` (the last event done), ``path`` (the file),
    ``resume_event`` (the checkpoint a resume continues from; the rows after it are in the
    file and are recomputed, bit for bit, by the resume), ``n_rows`` (rows in the file).
    """

    def __init__(self, signum, event, path, resume_event, n_rows):
        self.signum = int(signum)
        self.signal = signal.Signals(signum).name
        self.event, self.path = int(event), path
        self.resume_event, self.n_rows = int(resume_event), int(n_rows)
        super().__init__(f"interrupted by {self.signal} after event {self.event}; {path!r} "
                         f"holds rows 0-{self.n_rows - 1}, resume point event "
                         f"{self.resume_event}")

    def __reduce__(self):  # picklable with its arguments (a sweep's worker sends it back)
        return (type(self), (self.signum, self.event, self.path, self.resume_event,
                             self.n_rows))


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

    def __repr__(self) -> str:  # a summary, not the arrays
        p = self.params
        mode = "" if p.mode == "shear" else f"mode={p.mode}, "
        return (f"SeverResult(W={p.W}, {mode}gamma={p.gamma:g}, kappa={p.kappa:g}, c={p.c:g}, "
                f"{len(self.records) - 1} events, stop={self.stop_reason!r}, "
                f"path={self.path!r})")


# ---------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------
class _Runner:
    """State of one run between events (kept small: it is what a checkpoint stores)."""

    def __init__(self, p: SeverParams, net: Network, rng: np.random.Generator,
                 t=0.0, event=0, log_t=-math.inf):
        from .solvers import relax  # late import: the solver module is heavy

        self._relax = relax
        self.p = p
        self.net = net
        self.rng = rng
        self.t = float(t)
        self.log_t = float(log_t)  # ln t, exact where t underflows (huge c*tau)
        self.event = int(event)
        self.solver_state = None
        self.model = None
        self.tau = None
        self.timings = dict(relax=0.0, prune=0.0, bookkeeping=0.0, io=0.0)
        self.snapshots = []  # (event, positions, active) not yet written
        #: end nodes of the bonds removed since the last relaxation (``local_first``)
        self.seeds = []

    def note_removed(self, bonds) -> None:
        """Remember the end nodes of removed bonds (lattice indices) for ``local_first``."""
        if self.p.local_first:
            self.seeds.append(self.net.lattice.bonds[np.asarray(bonds, np.int64)].ravel())

    def relax(self, cold=False, loose=False) -> dict:
        """Relax the current topology warm-started from the current positions.

        ``cold``: the start is the affine state (event 0); it is relaxed by kappa
        continuation (from larger kappa down by decades), which reaches a minimum far more
        reliably from there and defines which minimum the run starts from.
        ``loose``: an event between records (``event_ftol``): relaxed to ``p.event_ftol``
        only, and only the solver's columns (``converged``, ``nit``, ``cg_iters``, ``solver``,
        ``relax_time``) are returned: the mechanics of that state are not recorded, so they
        are not computed.
        """
        p, net = self.p, self.net
        ftol = p.event_ftol if loose else p.ftol
        t0 = time.perf_counter()
        opts = dict(kappa_continuation=True) if (cold and p.method == "newton"
                                                  and p.kappa > 0) else {}
        # event_check=0: a loose event needs small forces for its rates, not a certificate
        check = not (loose and not p.event_check)

        seeds = np.concatenate(self.seeds) if (self.seeds and not cold) else None
        self.seeds = []

        def one(m, x0):
            nonlocal seeds
            if seeds is not None and p.local_first and not opts:
                from . import local as _local

                res = _local.relax_local_first(m, x0, seeds, p.local_first,
                                               relax=self._relax, ftol=ftol,
                                               method=p.method,
                                               preconditioner=p.preconditioner,
                                               state=self.solver_state, check_minimum=check)
                seeds = None  # only the first call of a relaxation (uniaxial: the outer loop)
            else:
                res = self._relax(m, x0, ftol=ftol, method=p.method,
                                  preconditioner=p.preconditioner, state=self.solver_state,
                                  check_minimum=check, **opts)
            if not res.success and not opts and p.method == "newton" and p.kappa > 0:
                # a hard rearrangement: retry once from the same start by kappa continuation
                res2 = self._relax(m, x0, ftol=ftol, method=p.method,
                                   preconditioner=p.preconditioner, kappa_continuation=True,
                                   check_minimum=check)
                if res2.success or res2.fmax < res.fmax:
                    res2.method_used = f"{res2.method_used}+retry"
                    res = res2
            return res

        if p.mode == "uniaxial":
            from .deformation import relax_transverse

            def counted(m, x0):
                r = one(m, x0)
                self.solver_state = getattr(r, "state", None)
                return r

            res, m, n_outer, ok = relax_transverse(net, p.gamma, counted)
            self.model = m
            if res.success and not ok:  # the transverse stress did not vanish
                res.success = False
                res.message = f"transverse stress not relaxed in {n_outer} iterations"
        else:
            self.model = m = net.model()
            res = one(m, net.x.ravel())
        self.solver_state = getattr(res, "state", None)
        dt = time.perf_counter() - t0
        self.timings["relax"] += dt
        if not np.all(np.isfinite(res.x)):
            raise RelaxationError(f"event {self.event}: the relaxation returned non-finite "
                                  f"positions ({res.message})")
        if not res.success and p.on_fail == "raise":
            raise RelaxationError(
                f"event {self.event}: relaxation did not converge ({res.message}; "
                f"fmax={res.fmax:.3g}, ftol={ftol:g}); rerun with on_fail='flag' to "
                f"record it and go on")
        net.x = res.x.reshape(-1, 2).copy()
        self.tau = m.tensions(res.x)
        stats = dict(converged=int(bool(res.success)), nit=int(res.nit),
                     cg_iters=int(getattr(res, "cg_iters", 0)), solver=res.method_used,
                     relax_time=dt)
        if loose:
            return stats
        obs = observables(m, res.x, net.lattice.X)
        if p.mode == "shear":
            obs["sigma_mode"] = obs["sigma_xy"]
        else:
            from .deformation import mode_stress

            obs["sigma_mode"] = mode_stress(m, res.x, p.mode, p.gamma)
        obs["F_yy"] = float(m.box.F_matrix[1, 1])
        obs.update(relaxed=1, **stats)
        return obs

    def topology_row(self) -> dict:
        net = self.net
        return dict(event=self.event, t=self.t, log_t=self.log_t, z=net.z,
                    n_bonds=net.n_bonds, n_nodes=net.n_nodes, relaxed=0, converged=0)

    def restart_point(self) -> None:
        """Forget everything a checkpoint does not store.

        Called at every checkpoint event of a run (whether or not it writes a file) and
        when a run resumes from one, so the two continue from the identical state: the
        solver starts afresh, and the rates' tensions are recomputed from the positions
        (the relaxed state, which the checkpoint stores exactly).
        """
        self.solver_state = None
        self.seeds = []  # a resumed run has none either: the same path with or without it
        if self.p.force_dependent and self.net.n_bonds > 0:
            self.model = self.net.model()
            self.tau = self.model.tensions(self.net.x.ravel())


def _stop_reason(p: SeverParams, r: _Runner, last: dict) -> str | None:
    if r.net.n_bonds == 0:
        return "nothing left that spans the box"
    if r.net.z <= p.z_min:
        return f"z <= z_min ({r.net.z:.4f} <= {p.z_min})"
    if r.t >= p.t_max:
        return f"t >= t_max ({r.t:.4g} >= {p.t_max})"
    if r.event >= p.max_events:
        return f"max_events reached ({p.max_events})"
    key = "sigma_xy" if p.mode == "shear" else "sigma_mode"
    if last.get("relaxed") and last.get(key, math.inf) < p.sigma_min:
        return f"{key} below sigma_min ({last[key]:.3g} < {p.sigma_min})"
    return None


def _seed_streams(seed: int):
    """The two child seeds of a run's ``seed``: (the starting network's, the events')."""
    return np.random.SeedSequence(seed).spawn(2)


def initial_network(p: SeverParams) -> Network:
    """The starting network of the run ``p`` as :func:`sever` builds it: diluted and pruned
    from the first child of ``SeedSequence(p.seed)``, deformed to ``p.mode`` and ``p.gamma``,
    positions affine (not relaxed): the ``network0`` of the run file.  With the file's
    severed and pruned bonds it rebuilds the network of any record
    (``validation/replay_history.py``)."""
    net = make_network(p.W, p.z0, kappa=p.kappa, mu=p.mu,
                       gamma=p.gamma if p.mode == "shear" else 0.0,
                       rng=np.random.default_rng(_seed_streams(p.seed)[0]),
                       z_convention=p.z_convention)
    if p.mode != "shear":
        from .deformation import deformation_gradient

        net.set_deformation(deformation_gradient(p.mode, p.gamma), affine=True)
    return net


def resume_params(out, given: dict | None = None) -> SeverParams:
    """The parameters of the run stored in ``out``, with ``given`` (field -> value) applied.

    Fields that define the run (:data:`quasistatic.io.RESUME_KEYS`) must agree with the
    stored ones or are refused by name; the others (stop conditions, ``on_fail``) replace
    the stored values.  Raises ValueError/TypeError before any work.
    """
    from .io import RESUME_KEYS, read_run_params

    given = dict(given or {})
    names = {f.name for f in dataclasses.fields(SeverParams)}
    unknown = sorted(set(given) - names)
    if unknown:
        raise TypeError(f"sever: unknown parameter(s) {', '.join(unknown)}")
    stored = read_run_params(out, "resume", legacy=True)
    missing = [k for k in names if k not in stored]
    if missing:
        raise ValueError(f"resume: {os.fspath(out)!r} does not store {', '.join(missing)}")
    p = SeverParams.from_dict(stored)
    wanted = dataclasses.replace(p, **given).validate()  # types and ranges first
    for k in RESUME_KEYS:
        if k in given and getattr(wanted, k) != getattr(p, k):
            raise ValueError(f"resume: parameter {k} differs from the stored run "
                             f"({getattr(wanted, k)!r} given, {getattr(p, k)!r} stored); "
                             f"leave it out to continue the stored run")
    return wanted


#: a second signal within this time [s] of the first is the same request (see
#: :mod:`quasistatic.signals`)
SIGNAL_REPEAT_WINDOW = _signals.SIGNAL_REPEAT_WINDOW


#: a stop request (SIGINT/SIGTERM) that reached this process before a run installed its
#: handlers -- a sweep's worker records it here (``quasistatic.sweep.execute``) -- so that a
#: run started in that window still stops (saved after its initial relaxation, or after the
#: first event of a resumed run) instead of running on
PENDING_STOP = {"signum": None, "t": 0.0}


def _graceful_signals(enabled: bool):
    """While the run goes on, SIGINT and SIGTERM only set a flag (``box['signum']``); the
    driver finishes the current event, saves and raises :class:`RunInterrupted`.  A second
    signal, at least :data:`SIGNAL_REPEAT_WINDOW` after the first, acts at once
    (KeyboardInterrupt, or the default SIGTERM action); :func:`quasistatic.signals.
    two_stage_signals`."""
    box = {"signum": None, "t": 0.0}
    if (enabled and PENDING_STOP["signum"] is not None
            and threading.current_thread() is threading.main_thread()):
        box.update(PENDING_STOP)
        os.write(2, (f"\nquasistatic: {signal.Signals(box['signum']).name} was received "
                     f"before the run started: saving at its first chance\n").encode())

    def on_first(signum):
        # os.write, not print: a handler may run in the middle of another write to stderr
        os.write(2, (f"\nquasistatic: {signal.Signals(signum).name} received: finishing "
                     f"the current event and saving (send it again to stop at once)\n"
                     ).encode())

    return _signals.two_stage_signals(enabled, on_first=on_first, box=box)


def sever(params: SeverParams | None = None, *, out=None, resume: bool = False,
          callback=None, progress: bool | None = None, **kwargs) -> SeverResult:
    """Run force-dependent stochastic severing at fixed shear.

    Parameters
    ----------
    params : SeverParams, or give its fields as keyword arguments
        (``sever(W=32, z0=3.6, gamma=0.2, kappa=1e-5, c=-50)``).
    out : path of the HDF5 record (optional).  It is written atomically at every
        checkpoint, so it is readable whenever the run is killed; while the run goes on
        it holds ``<out>.lock`` and a second writer is refused.
    resume : continue the run stored in ``out`` from its last checkpoint.  Without
        ``params`` the stored parameters are used, keyword arguments may change the stop
        conditions and ``on_fail``, and must equal the stored values for the others; a
        ``params`` object must equal the stored run in those (:data:`io.RESUME_KEYS`).
    callback : ``callback(row: dict)`` for every recorded row; raising StopIteration ends
        the run cleanly with a final record.
    progress : show a progress bar (default: only when stderr is a terminal).

    Returns
    -------
    SeverResult

    Raises
    ------
    ValueError, TypeError : bad input, before any work (naming the parameter).
    RelaxationError : a relaxation failed (``on_fail='raise'``); the file keeps its rows.
    RunInterrupted : SIGINT/SIGTERM (handled only with ``out`` and in the main thread):
        the current event was finished and the rows written (see the class).
    """
    from .io import RunFile, check_output_path
    from .solvers import using_threads

    if params is not None and not isinstance(params, SeverParams):
        raise TypeError(f"params must be a SeverParams, got {type(params).__name__}")
    if not isinstance(resume, bool):
        raise TypeError(f"resume must be True or False, got {resume!r}")
    if resume and out is None:
        raise ValueError("resume=True needs out= (the file to resume from)")
    if resume and params is None:
        p = resume_params(out, kwargs)
    else:
        if params is None:
            params = SeverParams(**kwargs)
        elif kwargs:
            params = dataclasses.replace(params, **kwargs)
        p = dataclasses.replace(params).validate()  # a copy: the caller's is not changed
    if out is not None:
        out = check_output_path(out, "out")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable, got {type(callback).__name__}")

    run_file = None
    if out is not None:
        run_file = RunFile(out, p, resume=resume)  # the lock; loads the checkpoint
    try:
        with _graceful_signals(out is not None) as sig, using_threads(p.threads):
            return _run(p, run_file, out, callback, progress, sig)
    finally:
        if run_file is not None:
            run_file.close()


def _run(p, run_file, out, callback, progress, sig) -> SeverResult:
    t_start = time.perf_counter()
    rows: list[dict] = []
    pruned: list = []
    resume_event = 0  # the event of the last checkpoint on disk

    def interrupted():
        if sig["signum"] is None:
            return
        if run_file is not None:
            run_file.interrupt(rows, pruned, f"{signal.Signals(sig['signum']).name} after "
                                             f"event {r.event}")
        raise RunInterrupted(sig["signum"], r.event, out, resume_event, len(rows))

    if run_file is not None and run_file.checkpoint is not None:
        ck = run_file.checkpoint
        net, rng = ck["network"], ck["rng"]
        r = _Runner(p, net, rng, t=ck["t"], event=ck["event"], log_t=ck["log_t"])
        rows, pruned = run_file.rows, run_file.pruned
        last = rows[-1] if rows else {}
        resume_event = r.event
        r.restart_point()
    else:
        net = initial_network(p)
        ev_ss = _seed_streams(p.seed)[1]
        if net.n_bonds == 0:
            raise ValueError(f"z0={p.z0} leaves no bond after pruning (W={p.W}, seed={p.seed}):"
                             f" every node of a pruned network has >= 2 bonds, so z0 must be"
                             f" well above 2")
        r = _Runner(p, net, np.random.default_rng(ev_ss))
        net0 = net.copy()
        row = r.topology_row()
        row.update(severed=-1, n_pruned=0, dt=0.0, log_dt=-math.inf,
                   log_alpha_total=np.nan)
        row.update(r.relax(cold=True))
        rows.append(row)
        pruned.append(np.zeros(0, np.int64))
        if p.snapshot_every:
            r.snapshots.append((0, net.x.copy(), net.active.copy()))
        if run_file is not None:
            t0 = time.perf_counter()
            run_file.start(net0, rows, pruned, r)
            r.timings["io"] += time.perf_counter() - t0
        r.snapshots.clear()
        r.restart_point()  # event 0 is a checkpoint: continue as a resumed run would
        last = row
        interrupted()

    bar = _progress(p, r, progress)
    sigma_shown = next((row.get("sigma_mode", np.nan) for row in reversed(rows)
                        if row.get("relaxed")), np.nan)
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
            k, log_dt, log_total = gillespie_draw(logr, r.rng)
            dt = _exp(log_dt)
            b = int(act[k])
            tau_b = float(r.tau[k]) if p.force_dependent else np.nan
            r.t += dt
            r.log_t = float(np.logaddexp(r.log_t, log_dt))
            r.event += 1
            r.timings["bookkeeping"] += time.perf_counter() - tb
            t0 = time.perf_counter()
            gone, _ = r.net.remove_bonds([b])
            r.note_removed(np.concatenate([[b], gone]))
            r.timings["prune"] += (tp := time.perf_counter() - t0)
            row = r.topology_row()
            row.update(severed=b, tau_severed=tau_b, n_pruned=len(gone), dt=dt, log_dt=log_dt,
                       log_alpha_total=log_total, prune_time=tp)
            stop = _stop_reason(p, r, row)
            record = (stop is not None
                      or (not p.record_every and not p.record_dz)
                      or (p.record_every and r.event % p.record_every == 0)
                      or (p.record_dz and z_last_record - row["z"] >= p.record_dz - 1e-12))
            snap = bool(p.snapshot_every and r.event % p.snapshot_every == 0)
            # with c = 0 nothing between records needs the mechanics; with event_ftol the
            # events between records are relaxed only as far as the user's tolerance
            must_relax = record or snap or p.force_dependent
            loose = (must_relax and not (record or snap) and p.event_ftol > 0
                     and r.net.n_bonds > 0)
            if must_relax and r.net.n_bonds == 0:
                # nothing left: the stress has dropped to exactly zero
                row.update({k: 0.0 for k in MECHANICS}, nonaffinity=np.nan,
                           bend_fraction=np.nan, relaxed=1, converged=1, solver="none",
                           F_yy=float(r.net.F_matrix[1, 1]))
            elif must_relax:
                try:
                    # not a record: the mechanics columns stay NaN (relaxed = 0)
                    row.update(r.relax(loose=loose))
                except RelaxationError:
                    if run_file is not None:
                        run_file.fail(rows, pruned, f"relaxation failed at event {r.event}")
                    raise
                if not loose:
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
                if row.get("relaxed"):
                    sigma_shown = row.get("sigma_mode", np.nan)
                # with c = 0 most rows are not relaxed: show the last relaxed stress
                bar.set_postfix(z=f"{row['z']:.3f}", sigma_xy=f"{sigma_shown:.3g}",
                                refresh=False)
            if r.event % p.checkpoint_every == 0 or stop:
                if run_file is not None:
                    t0 = time.perf_counter()
                    run_file.flush(rows, pruned, r)
                    r.timings["io"] += time.perf_counter() - t0
                    resume_event = r.event
                r.snapshots.clear()
                # the same path with or without a file, and for a run resumed from here
                r.restart_point()
            if stop is None:
                interrupted()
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
