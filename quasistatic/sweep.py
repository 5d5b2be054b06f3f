r"""Parameter sweeps and ensembles: grid expansion, executors, resumable runs, reduction.

A sweep is a grid over network and kinetic parameters times ``n_seeds`` realizations per
grid point.  It is described by a TOML file (read with the stdlib :mod:`tomllib`)::

    protocol = "sever"        # key of PROTOCOLS
    seed = 20240601           # the sweep's seed: every run's seed is derived from it
    n_seeds = 8               # realizations per grid point

    [grid]                    # a scalar or a list per key; the grid is the Cartesian product
    W = [16, 32]
    z0 = 3.6
    gamma = 0.2
    kappa = [1e-5, 1e-4]
    c = [0.0, -20.0, 20.0]
    alpha0 = 1.0

    [options]                 # the protocol's other settings, the same for every run
    z_min = 2.4

    [reduce]                  # binning of the ensemble reduction (both optional)
    bins = 40                 # number of bins between the smallest and largest z recorded
    # edges = [2.4, 2.5, ...] # or explicit bin edges

or by the same content as Python arguments (:class:`Sweep`).  :func:`run_sweep` runs it on
local processes (default) or on a Dask distributed cluster, one HDF5 file per run in the
output directory ``DIR``; :func:`reduce_sweep` bins the relaxed records of every run along
``z`` and averages across realizations into ``DIR/summary.h5`` and ``DIR/summary.csv``;
:func:`plot_summary` draws them.  ``quasistatic sweep sweep.toml --out DIR`` does all three.

Reproducibility: the run of grid point ``g`` (its index in the expanded product, the keys
varying in the order of :data:`GRID_KEYS`, the last fastest) and realization ``r`` gets the
seed ``SeedSequence(entropy=seed, spawn_key=(g, r))``, so the files depend neither on the
executor nor on the number of workers nor on the order in which runs finish.  Changing the
grid renumbers its points (hence their seeds): it is a new sweep and needs a new ``DIR``;
raising ``n_seeds`` keeps every existing run and adds new ones.

Resumability: a run whose file has ``attrs['status'] == 'finished'`` is never repeated; a
run whose file holds a checkpoint (killed, or failed earlier) continues from it; anything
else starts afresh.  A run that raises is reported (``DIR/failures.json`` with its
parameters and traceback, and a summary on stdout) and does not stop the others.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import math
import os
import re
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .plots import collapse_mask

SUMMARY_FORMAT = "quasistatic.sweep_summary"
#: keys a sweep's grid may vary, in the order in which the grid is expanded (last fastest)
GRID_KEYS = ("W", "z0", "gamma", "kappa", "c", "alpha0")
#: top-level keys of a sweep description
SPEC_KEYS = ("protocol", "seed", "n_seeds", "grid", "options", "reduce")


# ---------------------------------------------------------------------------------------
# protocols
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProtocolInfo:
    """What the sweep needs to know about a protocol besides how to run it.

    ``grid_keys``: keys its grid may vary; ``option_keys``: its other settings;
    ``types``: the Python type every numeric key is cast to (names and seeds depend on
    exact values, so ``c = 0`` and ``c = 0.0`` must be the same run); ``complete``:
    ``params -> params`` filling protocol defaults that depend on the grid point;
    ``axis``: the record column the reduction bins along; ``quantities``: the record
    columns it averages; ``read_events``: ``path -> structured array`` of one finished
    run's records (default: the ``events`` table of :func:`quasistatic.io.read_run`).
    """

    grid_keys: tuple
    option_keys: tuple
    types: dict
    complete: Callable[[dict], dict] | None = None
    axis: str = "z"
    quantities: tuple = ("sigma_xy", "bend_fraction", "nonaffinity", "t")
    read_events: Callable | None = None


#: protocol name -> ``fn(params: dict, out_path: str) -> dict | None``.  ``fn`` runs one
#: realization with ``params`` (the grid point, the options and ``seed``) and writes its
#: HDF5 file at ``out_path``: the parameters as root attributes and ``attrs['status']``
#: set to ``'finished'`` when done; it resumes by itself from whatever checkpoint the file
#: holds.  It must be a module-level function (it is pickled by reference to the workers).
#: Its optional return value (e.g. ``{'resumed': True}``) is kept in the sweep report.
PROTOCOLS: dict[str, Callable] = {}
_INFO: dict[str, ProtocolInfo] = {}


def register_protocol(name: str, fn: Callable, info: ProtocolInfo) -> None:
    """Make ``fn`` available as ``protocol = name`` (see :data:`PROTOCOLS`)."""
    PROTOCOLS[name] = fn
    _INFO[name] = info


def run_status(path) -> str | None:
    """Status of a run file: ``None`` (no file), ``'finished'``, ``'unreadable'``, or the
    stored ``attrs['status']`` (``'running'``, ``'failed: ...'``)."""
    import h5py

    if not os.path.exists(path):
        return None
    try:
        with h5py.File(path, "r") as f:
            s = f.attrs.get("status", "")
    except OSError:
        return "unreadable"
    return s.decode() if isinstance(s, bytes) else str(s)


def run_sever(params: dict, out_path) -> dict:
    """The ``sever`` protocol: :func:`quasistatic.severing.sever` of one realization.

    Resumes from the checkpoint in ``out_path`` when there is one (a killed or failed
    run), otherwise starts afresh (an unreadable or checkpoint-less file is replaced).
    """
    import h5py

    from .io import RUN_FORMAT
    from .severing import SeverParams, sever

    p = SeverParams(**params).validate()  # bad values raise here, before any file is made
    resume = False
    if os.path.exists(out_path):
        try:
            with h5py.File(out_path, "r") as f:
                resume = f.attrs.get("format") == RUN_FORMAT and "checkpoint" in f
        except OSError:  # never half-written by RunFile, but a user may have left junk
            resume = False
    res = sever(p, out=out_path, resume=resume, progress=False)
    return dict(resumed=resume, stop_reason=res.stop_reason, n_events=len(res.records) - 1)


def _complete_sever(params: dict) -> dict:
    # as `quasistatic sever`: without force feedback the event order does not depend on the
    # mechanics, so relax at 100 records along z instead of after every event
    p = dict(params)
    if "record_dz" not in p and "record_every" not in p and (
            p.get("c", 0.0) == 0 or p.get("gamma", 0.2) == 0):
        from .severing import SeverParams

        d = SeverParams()
        p["record_dz"] = (p.get("z0", d.z0) - p.get("z_min", d.z_min)) / 100
    return p


def _sever_info() -> ProtocolInfo:
    from .severing import SeverParams

    fields = {f.name: f for f in dataclasses.fields(SeverParams)}
    types = {k: {"int": int, "float": float, "str": str}.get(str(f.type), float)
             for k, f in fields.items()}
    options = tuple(k for k in fields if k not in GRID_KEYS and k != "seed")
    return ProtocolInfo(grid_keys=GRID_KEYS, option_keys=options, types=types,
                        complete=_complete_sever, axis="z")


register_protocol("sever", run_sever, _sever_info())


def run_shear(params: dict, out_path) -> dict:
    """The ``shear`` protocol: :func:`quasistatic.shear.run_shear_protocol`."""
    from .shear import run_shear_protocol

    return run_shear_protocol(params, out_path)


def _read_shear(path):
    from .shear import read_shear_events

    return read_shear_events(path)


def _shear_info() -> ProtocolInfo:
    from .shear import SHEAR_PROTOCOL_DEFAULTS

    types = {k: type(v) for k, v in SHEAR_PROTOCOL_DEFAULTS.items()}
    types.update(W=int, z0=float, kappa=float)
    return ProtocolInfo(grid_keys=("W", "z0", "kappa"),
                        option_keys=tuple(k for k in SHEAR_PROTOCOL_DEFAULTS
                                          if k not in ("W", "z0", "kappa")),
                        types=types, axis="gamma",
                        quantities=("sigma_xy", "K", "bend_fraction", "diff_nonaffinity"),
                        read_events=_read_shear)


register_protocol("shear", run_shear, _shear_info())


# ---------------------------------------------------------------------------------------
# the sweep description
# ---------------------------------------------------------------------------------------
def _fmt(v) -> str:
    """Exact, short text of a parameter value for file names (repr of a float is exact)."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _cast(where: str, v, typ):
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    if typ is str:
        if not isinstance(v, str):
            raise ValueError(f"{where} must be a string, got {v!r}")
        return v
    if isinstance(v, str):
        raise ValueError(f"{where} must be a number, got {v!r}")
    out = typ(v)
    if out != v:
        raise ValueError(f"{where} must be an integer, got {v!r}")
    return out


@dataclass(frozen=True)
class Run:
    """One realization: grid point ``grid_index``, realization ``realization``, derived
    ``seed``, full ``params`` given to the protocol, file ``name`` (inside the sweep dir)."""

    grid_index: int
    realization: int
    seed: int
    params: dict
    name: str


@dataclass
class Sweep:
    """A sweep: ``grid`` (key -> value or list of values, keys in :data:`GRID_KEYS`),
    ``n_seeds`` realizations per grid point, the sweep's ``seed``, the ``protocol`` and its
    ``options``, and the ``reduce`` settings (``bins`` or ``edges``).

    Construction validates everything that can be checked without running: unknown keys,
    empty grid or grid lists, duplicate values, wrong types.  Values a run rejects (say
    ``alpha0 = -1``) are not checked here: that run fails and is reported, the others go on.
    """

    grid: dict
    n_seeds: int = 1
    seed: int = 0
    protocol: str = "sever"
    options: dict = field(default_factory=dict)
    reduce: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol: unknown protocol {self.protocol!r}; known: "
                             f"{', '.join(sorted(PROTOCOLS))}")
        if self.protocol not in _INFO:
            raise ValueError(f"protocol: {self.protocol!r} is in PROTOCOLS but was not "
                             f"registered with register_protocol(), so its grid and option "
                             f"keys are unknown")
        info = _INFO[self.protocol]
        if isinstance(self.n_seeds, bool) or not isinstance(self.n_seeds, int) or self.n_seeds < 1:
            raise ValueError(f"n_seeds must be an integer >= 1, got n_seeds={self.n_seeds!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got seed={self.seed!r}")
        if not isinstance(self.grid, dict) or not self.grid:
            raise ValueError("grid: empty; give at least one of " + ", ".join(info.grid_keys))
        grid = {}
        for k, v in self.grid.items():
            if k == "seed":
                raise ValueError("grid: key 'seed' is not a grid key; realizations are set by "
                                 "n_seeds and their seeds derived from the sweep's seed")
            if k not in info.grid_keys:
                raise ValueError(f"grid: unknown key {k!r}; the {self.protocol} grid takes "
                                 f"{', '.join(info.grid_keys)}")
            vals = list(v) if isinstance(v, (list, tuple)) else [v]
            if not vals:
                raise ValueError(f"grid.{k} is an empty list")
            vals = [_cast(f"grid.{k}", x, info.types.get(k, float)) for x in vals]
            if len(set(map(_fmt, vals))) != len(vals):
                raise ValueError(f"grid.{k} has duplicate values: {vals}")
            grid[k] = vals
        # expand in the fixed order of grid_keys: the numbering does not depend on the
        # order in which a TOML file or a dict happens to list the keys
        self.grid = {k: grid[k] for k in info.grid_keys if k in grid}
        opts = {}
        for k, v in (self.options or {}).items():
            if k in info.grid_keys:
                raise ValueError(f"options: {k!r} is a grid key; put it in the grid")
            if k == "seed":
                raise ValueError("options: 'seed' is derived per run; set the sweep's seed")
            if k not in info.option_keys:
                raise ValueError(f"options: unknown key {k!r}; the {self.protocol} protocol "
                                 f"takes {', '.join(info.option_keys)}")
            opts[k] = _cast(f"options.{k}", v, info.types.get(k, float))
            if k == "z_convention":  # refuse a bad convention before any run starts
                from .network import check_params

                check_params(z_convention=opts[k])
        self.options = opts
        red = dict(self.reduce or {})
        for k in red:
            if k not in ("bins", "edges"):
                raise ValueError(f"reduce: unknown key {k!r}; it takes 'bins' or 'edges'")
        if "bins" in red and "edges" in red:
            raise ValueError("reduce: give either 'bins' or 'edges', not both")
        if "bins" in red:
            b = red["bins"]
            if isinstance(b, bool) or not isinstance(b, int) or b < 1:
                raise ValueError(f"reduce.bins must be an integer >= 1, got {b!r}")
        if "edges" in red:
            e = np.asarray(red["edges"], dtype=float)
            if e.ndim != 1 or len(e) < 2 or not np.all(np.diff(e) > 0):
                raise ValueError("reduce.edges must be >= 2 increasing numbers")
            red["edges"] = [float(x) for x in e]
        self.reduce = red

    # -- construction -----------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict) -> "Sweep":
        """From the content of a sweep TOML file (see the module docstring)."""
        for k in d:
            if k not in SPEC_KEYS:
                raise ValueError(f"sweep: unknown key {k!r}; a sweep takes {', '.join(SPEC_KEYS)}")
        if "grid" not in d:
            raise ValueError("grid: missing; a sweep needs a [grid] table")
        return cls(**d)

    @classmethod
    def from_toml(cls, path) -> "Sweep":
        import tomllib

        if not os.path.isfile(path):
            raise ValueError(f"sweep file {os.fspath(path)!r} does not exist")
        with open(path, "rb") as f:
            try:
                d = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"sweep file {os.fspath(path)!r}: {exc}") from None
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        return dict(protocol=self.protocol, seed=self.seed, n_seeds=self.n_seeds,
                    grid=self.grid, options=self.options, reduce=self.reduce)

    @property
    def info(self) -> ProtocolInfo:
        return _INFO[self.protocol]

    # -- expansion --------------------------------------------------------------------
    def points(self) -> list[dict]:
        """The grid points, in order (``grid_index`` = position in this list)."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*self.grid.values())]

    def runs(self) -> list[Run]:
        """Every realization of every grid point, grid point major."""
        out = []
        complete = self.info.complete or (lambda p: p)
        for g, point in enumerate(self.points()):
            for r in range(self.n_seeds):
                seed = run_seed(self.seed, g, r)
                params = complete({**self.options, **point, "seed": seed})
                name = "_".join(f"{k}={_fmt(v)}" for k, v in point.items())
                out.append(Run(g, r, seed, params, f"{name}_r={r}_seed={seed}.h5"))
        return out


def run_seed(sweep_seed: int, grid_index: int, realization: int) -> int:
    """Seed of one run: 63 bits of ``SeedSequence(sweep_seed, spawn_key=(g, r))``.

    A function of the three integers only, so it cannot depend on the executor; 63 bits
    so it is stored exactly as an int64 HDF5 attribute.
    """
    ss = np.random.SeedSequence(entropy=sweep_seed, spawn_key=(grid_index, realization))
    return int(ss.generate_state(1, dtype=np.uint64)[0]) >> 1


def load_sweep(spec) -> Sweep:
    """A :class:`Sweep` from a Sweep, a dict, or the path of a TOML file."""
    if isinstance(spec, Sweep):
        return spec
    if isinstance(spec, dict):
        return Sweep.from_dict(spec)
    return Sweep.from_toml(spec)


# ---------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------
@dataclass
class SweepReport:
    """What :func:`run_sweep` did.  Lists hold run names (files inside ``out``).

    ``executed``: runs that finished in this call (``resumed`` is the subset that continued
    from a checkpoint); ``skipped``: already finished before; ``failed``: one dict per failed
    run (``name, grid_index, realization, params, error, traceback``); ``pending``: not
    started because of ``max_runs``.
    """

    out: str
    runs: list
    executed: list = field(default_factory=list)
    resumed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    pending: list = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        lines = [f"{len(self.runs)} runs in {self.out}: {len(self.executed)} done now "
                 f"({len(self.resumed)} resumed), {len(self.skipped)} already finished, "
                 f"{len(self.failed)} failed, {len(self.pending)} left for later "
                 f"[{self.wall_time:.1f} s]"]
        for f in self.failed:
            lines.append(f"  FAILED {f['name']}: {f['error']}")
        if self.failed:
            lines.append(f"  parameters and tracebacks: {os.path.join(self.out, 'failures.json')}")
        return "\n".join(lines)


def _mismatch(path, params: dict) -> str | None:
    """Which parameter of an existing run file differs from ``params`` (None if none)."""
    import h5py

    with h5py.File(path, "r") as f:
        a = f.attrs
        for k, v in params.items():
            if k not in a:
                return f"{k} is not stored"
            s = a[k]
            s = s.decode() if isinstance(s, bytes) else (s.item() if hasattr(s, "item") else s)
            if s != v and not (isinstance(v, float) and math.isnan(v) and math.isnan(s)):
                return f"{k}: {s!r} stored, {v!r} wanted"
    return None


def _execute(fn: Callable, params: dict, path: str) -> dict:
    """Run one realization in a worker; never raises (a failure is returned, so one bad
    grid point cannot take down the pool)."""
    from .io import WriterLock

    t0 = time.perf_counter()
    lock = None
    try:
        # one writer per run file, from the status check to the end of the run (the
        # protocol's own writer, e.g. the severing RunFile, takes it again inside)
        lock = WriterLock(path, "run file", shareable=True)
        status = run_status(path)
        if status not in (None, "unreadable"):
            bad = _mismatch(path, params)
            if bad:
                raise ValueError(f"{path} exists with other parameters ({bad}); it belongs to "
                                 f"another sweep: use another output directory")
        if status == "finished":
            return dict(outcome="skipped")
        info = fn(params, path) or {}
        if run_status(path) != "finished":
            raise RuntimeError(f"protocol returned but {path} is not marked finished")
        return dict(outcome="finished", info=info, wall=time.perf_counter() - t0)
    except Exception as exc:  # noqa: BLE001  (reported with its traceback, not swallowed)
        return dict(outcome="failed", error=f"{type(exc).__name__}: {exc}",
                    traceback=traceback.format_exc(), wall=time.perf_counter() - t0)
    finally:
        if lock is not None:
            lock.release()


def _check_workers(workers):
    if workers is None:
        return os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got workers={workers!r}")
    return workers


_SCHEDULER_RE = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+(:\d+)?$")


@contextmanager
def _dir_lock(out):
    """Hold ``out/.lock`` for the sweep: two sweeps writing the same files would race.
    ``flock`` is released by the kernel when the process dies, even by SIGKILL."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, documented
        yield
        return
    fh = open(os.path.join(out, ".lock"), "w")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"out: another sweep is running in {out!r}") from None
        yield
    finally:
        fh.close()


def _iter_local(tasks, workers):
    """Yield ``(run, result)`` as runs complete on a local process pool."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: the same on Linux, macOS and Windows, and no fork of a process holding
    # threads or open HDF5 handles
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx) as ex:
        futs = {ex.submit(_execute, fn, run.params, path): run for run, fn, path in tasks}
        try:
            for fut in as_completed(futs):
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001  the worker process itself died
                    res = dict(outcome="failed", error=f"{type(exc).__name__}: {exc}",
                               traceback=traceback.format_exc())
                yield futs[fut], res
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise


def _iter_dask(tasks, client):
    """Yield ``(run, result)`` as runs complete on a Dask distributed cluster."""
    from distributed import as_completed

    futs = {}
    for run, fn, path in tasks:
        # pure=False: a task is a side effect (its file), never to be deduplicated
        f = client.submit(_execute, fn, run.params, path, pure=False)
        futs[f] = run
    for fut in as_completed(list(futs)):
        try:
            res = fut.result()
        except Exception as exc:  # noqa: BLE001  e.g. KilledWorker: the worker died
            res = dict(outcome="failed", error=f"{type(exc).__name__}: {exc}",
                       traceback=traceback.format_exc())
        yield futs[fut], res
        fut.release()


@contextmanager
def _dask_client(dask, scheduler, workers, client):
    if client is not None:
        yield client
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("the Dask executor needs the 'dask' extra: "
                         "pip install 'quasistatic[dask]'") from None
    if scheduler is not None:
        c = Client(scheduler)
        try:
            yield c
        finally:
            c.close()
        return
    # one single-threaded worker process per core: a run is one Python thread
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None)
    try:
        c = Client(cluster)
        try:
            yield c
        finally:
            c.close()
    finally:
        cluster.close()


def run_sweep(spec, out, *, workers: int | None = None, dask: bool = False,
              scheduler: str | None = None, client=None, max_runs: int | None = None,
              verbose: bool = True) -> SweepReport:
    """Run every realization of a sweep not yet finished in ``out``.

    Parameters
    ----------
    spec : :class:`Sweep`, dict (the TOML content) or path of a TOML file.
    out : output directory (created); one HDF5 file per run, plus ``sweep.json`` (the
        sweep and its runs) and ``failures.json``.
    workers : local processes (default: one per core), or with ``dask=True`` the number
        of workers of the LocalCluster.
    dask : run on a Dask LocalCluster started here (127.0.0.1).
    scheduler : address ``tcp://HOST:PORT`` of a running Dask scheduler.
    client : an existing ``distributed.Client`` (e.g. of a dask-jobqueue cluster).
    max_runs : start at most this many runs (the rest stay pending; rerun to continue).
    verbose : print one line per run and the summary.

    Returns a :class:`SweepReport`.  A run that fails is reported, not raised; bad input
    raises ValueError before any run starts.
    """
    sw = load_sweep(spec)
    n_exec = sum(x is not None and x is not False for x in (scheduler, client)) + bool(dask)
    if n_exec > 1:
        raise ValueError("executor: give at most one of dask=True, scheduler=, client=")
    if scheduler is not None:
        if not isinstance(scheduler, str) or not _SCHEDULER_RE.match(scheduler):
            raise ValueError(f"scheduler must look like tcp://HOST:PORT, got {scheduler!r}")
        if workers is not None:
            raise ValueError("workers: the workers of a running scheduler are its own; "
                             "do not give workers= with scheduler=")
    workers = _check_workers(workers)
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int)
                                 or max_runs < 0):
        raise ValueError(f"max_runs must be an integer >= 0, got max_runs={max_runs!r}")
    if not out:
        raise ValueError("out: give an output directory")
    out = os.path.abspath(os.fspath(out))  # workers of a cluster need the full path
    os.makedirs(out, exist_ok=True)

    runs = sw.runs()
    t0 = time.perf_counter()
    report = SweepReport(out=out, runs=[r.name for r in runs])
    with _dir_lock(out):
        _write_manifest(sw, runs, out)
        todo = []
        for run in runs:
            path = os.path.join(out, run.name)
            # checked here too so that finished runs are not even scheduled
            if run_status(path) == "finished" and _mismatch(path, run.params) is None:
                report.skipped.append(run.name)
            else:
                todo.append((run, PROTOCOLS[sw.protocol], path))
        if max_runs is not None:
            report.pending = [r.name for r, _, _ in todo[max_runs:]]
            todo = todo[:max_runs]
        if verbose:
            print(f"sweep: {len(runs)} runs, {len(report.skipped)} already finished, "
                  f"{len(todo)} to do", flush=True)
        failures = []
        if todo:
            if dask or scheduler is not None or client is not None:
                ctx = _dask_client(dask, scheduler, workers, client)
            else:
                ctx = None
            with (ctx if ctx is not None else _nullcontext()) as cl:
                it = _iter_dask(todo, cl) if cl is not None else _iter_local(todo, workers)
                for k, (run, res) in enumerate(it, 1):
                    if res["outcome"] == "finished":
                        report.executed.append(run.name)
                        if res.get("info", {}).get("resumed"):
                            report.resumed.append(run.name)
                    elif res["outcome"] == "skipped":
                        report.skipped.append(run.name)
                    else:
                        failures.append(dict(name=run.name, grid_index=run.grid_index,
                                             realization=run.realization, seed=run.seed,
                                             params=run.params, error=res["error"],
                                             traceback=res["traceback"]))
                        # written as they come: a sweep killed later still leaves the report
                        _write_json(os.path.join(out, "failures.json"), failures)
                    if verbose:
                        tag = {"finished": "done", "skipped": "skip"}.get(res["outcome"], "FAILED")
                        print(f"[{k}/{len(todo)}] {tag:6s} {run.name}"
                              + (f"  ({res['wall']:.1f} s)" if "wall" in res else "")
                              + (f"  {res['error']}" if tag == "FAILED" else ""), flush=True)
        report.failed = failures
        _write_json(os.path.join(out, "failures.json"), failures)
    report.wall_time = time.perf_counter() - t0
    if verbose:
        print(report.summary(), flush=True)
    return report


@contextmanager
def _nullcontext():
    yield None


def _write_json(path, obj):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, default=_json_default)
        f.write("\n")
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _write_manifest(sw: Sweep, runs: list[Run], out: str) -> None:
    """``out/sweep.json``: the sweep and its runs; refuses a directory of another sweep."""
    path = os.path.join(out, "sweep.json")
    spec = sw.to_dict()
    if os.path.exists(path):
        with open(path) as f:
            old = json.load(f)["sweep"]
        for k in ("protocol", "seed", "grid", "options"):
            if json.dumps(old.get(k), sort_keys=True) != json.dumps(spec[k], sort_keys=True):
                raise ValueError(f"out: {out!r} holds a different sweep ({k} differs: "
                                 f"{old.get(k)!r} there, {spec[k]!r} here); use another "
                                 f"output directory")
    _write_json(path, dict(sweep=spec, runs=[dataclasses.asdict(r) for r in runs]))


def read_manifest(out) -> tuple[Sweep, list[Run]]:
    """The sweep and runs stored in ``out/sweep.json`` by :func:`run_sweep`."""
    path = os.path.join(out, "sweep.json")
    if not os.path.exists(path):
        raise ValueError(f"{os.fspath(out)!r} is not a sweep directory (no sweep.json)")
    with open(path) as f:
        d = json.load(f)
    return Sweep.from_dict(d["sweep"]), [Run(**r) for r in d["runs"]]


def is_sweep_dir(path) -> bool:
    """True for a directory written by :func:`run_sweep` (for ``quasistatic plot DIR``)."""
    return os.path.isdir(path) and os.path.exists(os.path.join(path, "sweep.json"))


# ---------------------------------------------------------------------------------------
# ensemble reduction
# ---------------------------------------------------------------------------------------
def bin_realizations(tables: list[np.ndarray], edges, quantities=("sigma_xy", "bend_fraction",
                     "nonaffinity", "t"), axis: str = "z") -> dict:
    """Mean and standard error per bin across realizations.

    Parameters
    ----------
    tables : one record array per realization (dtype
        :data:`~quasistatic.severing.RECORD_DTYPE` or any with the ``axis``, ``relaxed``
        and ``quantities`` fields); only rows with ``relaxed == 1`` are used, and with
        ``axis == 'z'`` not the record of a collapse (z = 0, nothing spans the box: the
        end of a run, not a state at z = 0; :func:`quasistatic.plots.collapse_mask`).
    edges : (B+1,) increasing bin edges along ``axis``; a bin is ``[e_i, e_{i+1})``, the
        last one closed; rows outside are ignored.
    Returns ``{q: {'mean': (B,), 'sem': (B,), 'n': (B,)}}``.  Each realization contributes
    one value per bin, the mean of its finite rows there (so a realization recorded more
    densely does not weigh more); ``mean`` and ``sem = std(ddof=1)/sqrt(n)`` are over the
    ``n`` realizations with a value; NaN where ``n == 0`` (mean) or ``n < 2`` (sem).
    """
    edges = np.asarray(edges, dtype=float)
    B = len(edges) - 1
    R = len(tables)
    out = {}
    per = {q: np.full((R, B), np.nan) for q in quantities}
    for i, ev in enumerate(tables):
        rel = _binnable(ev, axis)
        x = np.asarray(rel[axis], dtype=float)
        k = np.searchsorted(edges, x, side="right") - 1
        k[x == edges[-1]] = B - 1  # the last bin includes its upper edge
        inside = (k >= 0) & (k < B)
        for q in quantities:
            v = np.asarray(rel[q], dtype=float)
            ok = inside & np.isfinite(v)
            cnt = np.bincount(k[ok], minlength=B)
            s = np.bincount(k[ok], weights=v[ok], minlength=B)
            with np.errstate(invalid="ignore", divide="ignore"):
                per[q][i] = np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan)
    for q in quantities:
        a = per[q]
        n = np.sum(np.isfinite(a), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n > 0, np.nansum(a, axis=0) / np.maximum(n, 1), np.nan)
            dev = np.where(np.isfinite(a), a - mean, 0.0)
            var = np.sum(dev ** 2, axis=0) / np.maximum(n - 1, 1)
            sem = np.where(n > 1, np.sqrt(var / np.maximum(n, 1)), np.nan)
        out[q] = dict(mean=mean, sem=sem, n=n.astype(np.int64))
    return out


def _has_collapse(table) -> bool:
    return bool(collapse_mask(table).any())


def _binnable(table, axis):
    """The rows :func:`bin_realizations` uses: relaxed, and no collapse on a z axis."""
    r = table[table["relaxed"] == 1]
    return r[~collapse_mask(r)] if axis == "z" else r


def reduce_sweep(out, *, edges=None, bins: int | None = None) -> dict:
    """Bin every finished run of the sweep in ``out`` and write ``summary.h5``/``.csv``.

    Bins: ``edges``, else ``bins`` equal bins (else the sweep's ``[reduce]`` table, else
    40 bins) between the smallest and largest ``z`` of the relaxed records.  Runs not
    finished (failed, pending) are left out; ``n_realizations`` per grid point says how
    many went in, ``n_collapsed`` how many of them ended in a collapse (nothing left that
    spans the box; its record is left out of z bins and of the z range).  Returns the
    summary as :func:`read_summary` does.
    """
    import h5py

    from . import __version__
    from .io import read_run

    sw, runs = read_manifest(out)
    info = sw.info
    axis, quantities = info.axis, info.quantities
    points = sw.points()
    read = info.read_events or (lambda path: read_run(path)["events"])
    tables: list[list[np.ndarray]] = [[] for _ in points]
    for run in runs:
        path = os.path.join(out, run.name)
        if run_status(path) == "finished":
            tables[run.grid_index].append(read(path))
    if edges is None:
        edges = sw.reduce.get("edges")
    if edges is None:
        nb = bins or sw.reduce.get("bins", 40)
        xs = [_binnable(t, axis)[axis] for ts in tables for t in ts]
        xs = np.concatenate(xs) if xs else np.zeros(0)
        if len(xs) == 0:
            raise ValueError(f"{out!r}: no finished run to reduce")
        lo, hi = float(np.min(xs)), float(np.max(xs))
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, nb + 1)
    edges = np.asarray(edges, dtype=float)
    centers = 0.5 * (edges[1:] + edges[:-1])
    G, B = len(points), len(centers)
    res = {q: {s: np.full((G, B), np.nan) for s in ("mean", "sem")} for q in quantities}
    for q in quantities:
        res[q]["n"] = np.zeros((G, B), np.int64)
    for g, ts in enumerate(tables):
        if ts:
            b = bin_realizations(ts, edges, quantities, axis)
            for q in quantities:
                for s in ("mean", "sem", "n"):
                    res[q][s][g] = b[q][s]
    keys = list(sw.grid)
    grid_dtype = [("grid_index", "i8")] + [(k, "i8" if info.types.get(k) is int else "f8")
                                           for k in keys] + [("n_realizations", "i8"),
                                                             ("n_collapsed", "i8")]
    grid = np.zeros(G, dtype=grid_dtype)
    grid["grid_index"] = np.arange(G)
    for k in keys:
        grid[k] = [p[k] for p in points]
    grid["n_realizations"] = [len(t) for t in tables]
    grid["n_collapsed"] = [sum(_has_collapse(x) for x in t) for t in tables]

    h5 = os.path.join(out, "summary.h5")
    tmp = h5 + ".tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs.update(format=SUMMARY_FORMAT, format_version=1, package_version=__version__,
                       protocol=sw.protocol, axis=axis, quantities=json.dumps(list(quantities)),
                       sweep=json.dumps(sw.to_dict()), n_seeds=sw.n_seeds)
        f["edges"] = edges
        f["centers"] = centers
        f["grid"] = grid
        for q in quantities:
            g = f.create_group(q)
            for s in ("mean", "sem", "n"):
                g[s] = res[q][s]
    os.replace(tmp, h5)

    csv_path = os.path.join(out, "summary.csv")
    with open(csv_path + ".tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        cols = ["grid_index", *keys, "n_realizations", "n_collapsed", f"{axis}_lo",
                f"{axis}_hi", axis]
        for q in quantities:
            cols += [f"{q}_mean", f"{q}_sem", f"{q}_n"]
        w.writerow(cols)
        for g in range(G):
            for b in range(B):
                if not any(res[q]["n"][g, b] for q in quantities):
                    continue
                row = [g, *[points[g][k] for k in keys], int(grid["n_realizations"][g]),
                       int(grid["n_collapsed"][g]),
                       repr(float(edges[b])), repr(float(edges[b + 1])), repr(float(centers[b]))]
                for q in quantities:
                    row += [repr(float(res[q]["mean"][g, b])), repr(float(res[q]["sem"][g, b])),
                            int(res[q]["n"][g, b])]
                w.writerow(row)
    os.replace(csv_path + ".tmp", csv_path)
    return read_summary(h5)


def read_summary(path) -> dict:
    """Read ``summary.h5``: ``{'axis', 'edges', 'centers', 'grid', 'quantities',
    q: {'mean', 'sem', 'n'} (each (G, B)), 'sweep'}``."""
    import h5py

    if os.path.isdir(path):
        path = os.path.join(path, "summary.h5")
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != SUMMARY_FORMAT:
            raise ValueError(f"{os.fspath(path)!r} is not a sweep summary")
        qs = json.loads(f.attrs["quantities"])
        d = dict(axis=str(f.attrs["axis"]), edges=f["edges"][()], centers=f["centers"][()],
                 grid=f["grid"][()], quantities=qs, sweep=json.loads(f.attrs["sweep"]))
        for q in qs:
            d[q] = {s: f[q][s][()] for s in ("mean", "sem", "n")}
    return d


def plot_summary(out, fig_dir=None) -> list[str]:
    """Plot ``out/summary.h5`` (reduced first if missing): every quantity against the
    axis, mean (line) and mean +- one standard error over the realizations (band), one
    curve per grid point.  The parameters the grid keeps fixed go into the title, the ones
    it varies into the legend with the number of realizations (and of collapsed ones);
    log axes (sigma, Gamma) drop means below the rounding floor
    (:data:`quasistatic.plots.ROUNDING_FLOOR_REL`).  Writes ``summary_vs_<axis>.png`` into
    ``fig_dir`` (default ``out/figs``); returns the files."""
    from .plots import (LABELS, _outside_legend, _plt, _top, above_floor, band_legend,
                        floor_line, param_title, tex_number)

    if not os.path.exists(os.path.join(out, "summary.h5")):
        reduce_sweep(out)
    s = read_summary(out)
    plt = _plt()
    fig_dir = fig_dir or os.path.join(out, "figs")
    os.makedirs(fig_dir, exist_ok=True)
    grid, axis, qs = s["grid"], s["axis"], s["quantities"]
    keys = [k for k in grid.dtype.names
            if k not in ("grid_index", "n_realizations", "n_collapsed")]
    varying = [k for k in keys if len(np.unique(grid[k])) > 1] or keys[:1]
    fixed = {k: grid[k][0].item() for k in keys if k not in varying}
    sym = {"kappa": r"\kappa", "gamma": r"\gamma", "z0": "z_0", "alpha0": r"\alpha_0"}
    log_q = {q for q in qs if q in ("sigma_xy", "nonaffinity")}
    fig, axs = plt.subplots(len(qs), 1, figsize=(6, 2.7 * len(qs) + 1.2), sharex=True,
                            squeeze=False, layout="constrained")
    x = s["centers"]
    tops = {q: _top([s[q]["mean"]]) for q in qs}
    for g in range(len(grid)):
        n, nc = int(grid["n_realizations"][g]), (int(grid["n_collapsed"][g])
                                                 if "n_collapsed" in grid.dtype.names else 0)
        label = ", ".join(f"${sym.get(k, k)} = {tex_number(grid[k][g].item())}$"
                          for k in varying)
        label += f" ({n} runs" + (f", {nc} collapsed)" if nc else ")")
        for a, q in zip(axs[:, 0], qs):
            m, e = s[q]["mean"][g], s[q]["sem"][g]
            ok = above_floor(m, top=tops[q]) if q in log_q else np.isfinite(m)
            line, = a.plot(x[ok], m[ok], ".-", ms=3, label=label)
            lo, hi = m - np.nan_to_num(e), m + np.nan_to_num(e)
            if q in log_q:  # a band reaching below zero has no lower edge on a log axis
                lo = np.where(lo > 0, lo, np.nan)
            a.fill_between(x[ok], lo[ok], hi[ok], color=line.get_color(), alpha=0.25, lw=0)
    for a, q in zip(axs[:, 0], qs):
        a.set_ylabel(LABELS.get(q, q))
        if q in log_q:
            a.set_yscale("log")
            floor_line(a, tops[q], [s[q]["mean"]])
        if q == "bend_fraction":
            a.set_ylim(-0.03, 1.03)
    axs[-1, 0].set_xlabel(LABELS["z_decreasing"] if axis == "z" else LABELS.get(axis, axis))
    if axis == "z":
        axs[-1, 0].invert_xaxis()
    fig.suptitle(f"{s['sweep']['protocol']}: " + param_title(fixed, keys=tuple(fixed))
                 + ("\ncollapsed runs: their last record (z = 0, nothing spans) left out"
                    if axis == "z" else ""), fontsize="medium")
    band_legend(axs[0, 0])
    _outside_legend(fig, axs[:, 0], ncols=1)
    f1 = os.path.join(fig_dir, f"summary_vs_{axis}.png")
    fig.savefig(f1, dpi=120)
    plt.close(fig)
    return [f1]


# ---------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------
def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``quasistatic sweep SWEEP.toml --out DIR [...]`` (handler: :func:`cmd_sweep`)."""
    s = subparsers.add_parser(
        "sweep", help="run a parameter sweep / ensemble (local processes or Dask)",
        description="Run every realization of the grid described in SWEEP.toml that is not "
                    "finished in DIR (one HDF5 file each; stop and restart at will), then "
                    "reduce them to DIR/summary.h5, DIR/summary.csv and DIR/figs/.  See "
                    "docs/scaling.md.")
    s.add_argument("spec", metavar="SWEEP.toml", help="the sweep description")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    s.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default one per core); with --dask the "
                        "workers of the local Dask cluster")
    s.add_argument("--dask", action="store_true",
                   help="run on a Dask LocalCluster started here")
    s.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="run on the Dask cluster of this scheduler")
    s.add_argument("--max-runs", type=int, default=None,
                   help="start at most N runs, leave the rest for a later call")
    s.add_argument("--no-reduce", action="store_true", help="do not write the summary")
    s.add_argument("--no-plot", action="store_true", help="do not write figures")
    s.add_argument("--quiet", action="store_true", help="only the final summary")
    s.set_defaults(func=cmd_sweep)
    return s


def cmd_sweep(args) -> int:
    """Handler of ``quasistatic sweep``: 0 when every run is finished, 1 when some failed
    (the others are finished), 4 when runs are left pending (``--max-runs``)."""
    if args.scheduler is not None and args.dask:
        raise ValueError("scheduler: give either --dask or --scheduler, not both")
    rep = run_sweep(args.spec, args.out, workers=args.workers, dask=args.dask,
                    scheduler=args.scheduler, max_runs=args.max_runs, verbose=not args.quiet)
    if args.quiet:
        print(rep.summary())
    if not args.no_reduce and (rep.executed or rep.skipped):
        reduce_sweep(rep.out)
        print(f"wrote {os.path.join(rep.out, 'summary.h5')} and summary.csv")
        if not args.no_plot:
            for f in plot_summary(rep.out):
                print(f"wrote {f}")
    if rep.failed:
        return 1
    return 4 if rep.pending else 0


def main(argv=None) -> int:
    """``python -m quasistatic.sweep SWEEP.toml --out DIR`` (the same as ``quasistatic sweep``)."""
    p = argparse.ArgumentParser(prog="python -m quasistatic.sweep")
    sub = p.add_subparsers(dest="command")
    add_sweep_parser(sub)
    args = p.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return cmd_sweep(args)
    except ValueError as exc:
        print(f"quasistatic sweep: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
