"""Running a sweep: :func:`run_sweep` on local processes or Dask, one writer per run file,
one sweep per directory (``.lock``), the manifest ``sweep.json`` and ``failures.json``."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import signal
import time
import traceback
from concurrent.futures import CancelledError
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .protocols import PROTOCOLS, run_status
from .spec import Run, Sweep, load_sweep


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


class SweepInterrupted(KeyboardInterrupt):
    """:func:`run_sweep` stopped by SIGINT/SIGTERM: the runs in progress finished their
    current event and saved, none was started after the signal.  ``signum``, ``signal``
    (name) and ``report`` (the :class:`SweepReport`; the stopped and the unstarted runs are
    in ``report.pending``).  Calling :func:`run_sweep` again continues."""

    def __init__(self, signum, report):
        self.signum = int(signum)
        self.signal = signal.Signals(signum).name
        self.report = report
        left = f"{len(report.pending)} runs" if report is not None else "runs"
        super().__init__(f"sweep stopped by {self.signal}: {left} left for a later call "
                         f"(the runs in progress saved)")


#: set in a worker process once a run there was interrupted: it starts no other run (the
#: pool may already have handed it the next one)
_STOP = False


def _execute(fn: Callable, params: dict, path: str) -> dict:
    """Run one realization in a worker; never raises (a failure is returned, so one bad
    grid point cannot take down the pool), except KeyboardInterrupt (the run was stopped
    by a signal after saving; the worker then starts no further run)."""
    global _STOP
    from ..io import WriterLock

    if _STOP:
        return dict(outcome="cancelled")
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
        try:
            info = fn(params, path) or {}
        except KeyboardInterrupt:
            _STOP = True
            raise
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
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx,
                             initializer=_worker_init) as ex:
        futs = {ex.submit(_execute, fn, run.params, path): run for run, fn, path in tasks}
        with _stop_on_signals(ex, futs) as stop:
            try:
                for fut in as_completed(futs):
                    try:
                        res = fut.result()
                    except CancelledError:
                        res = dict(outcome="cancelled")
                    except KeyboardInterrupt as exc:
                        if stop["signum"] is None:  # not our signal: stop everything
                            raise
                        res = dict(outcome="interrupted", error=str(exc))
                    except Exception as exc:  # noqa: BLE001  the worker process itself died
                        res = dict(outcome="failed", error=f"{type(exc).__name__}: {exc}",
                                   traceback=traceback.format_exc())
                    yield futs[fut], res
            except BaseException:
                ex.shutdown(wait=False, cancel_futures=True)
                raise
        if stop["signum"] is not None:
            raise SweepInterrupted(stop["signum"], None)


def _worker_signal(signum, frame):
    """A pool worker's handler outside a severing run: the request is recorded, not acted
    on (the parent decides, and a signal to an idle worker would otherwise kill it and break
    the pool).  The worker starts no further run, and a severing run that began before its
    own handlers were installed saves after its initial relaxation (a resumed one after its
    first event) and stops (:data:`quasistatic.severing.PENDING_STOP`)."""
    global _STOP
    from .. import severing

    _STOP = True
    if severing.PENDING_STOP["signum"] is None:
        severing.PENDING_STOP.update(signum=int(signum), t=time.monotonic())


_worker_signal.records_only = True


def _worker_init():
    """A pool worker records SIGINT/SIGTERM between runs (:func:`_worker_signal`); a severing
    run installs its own handlers while it runs."""
    signal.signal(signal.SIGINT, _worker_signal)
    signal.signal(signal.SIGTERM, _worker_signal)


def _stop_on_signals(ex, futs):
    """In the main thread, while a local pool runs: the first SIGINT/SIGTERM cancels the
    runs not started and is passed on to the workers, whose runs then finish their event
    and save (a run's own handler, :func:`quasistatic.severing._graceful_signals`, takes a
    repeat within a second for the same signal); the sweep ends when they have.  A second
    signal stops at once (the workers are killed; every run file is as at its last
    checkpoint, written atomically).  Without this a SIGTERM to the parent alone would kill
    it and leave its workers running.  :func:`quasistatic.signals.two_stage_signals`."""
    from ..signals import two_stage_signals

    def workers():
        return [p.pid for p in list((getattr(ex, "_processes", None) or {}).values())]

    def on_first(signum):
        os.write(2, (f"\nquasistatic sweep: {signal.Signals(signum).name} received: no new "
                     f"runs; the runs in progress finish their event and save (send it again "
                     f"to stop at once)\n").encode())
        for f in futs:
            f.cancel()  # only those not started
        for pid in workers():
            _kill(pid, signum)

    def on_second(signum):
        for pid in workers():  # their files stay as at the last checkpoint
            _kill(pid, signal.SIGKILL)

    return two_stage_signals(on_first=on_first, on_second=on_second)


def _kill(pid, signum):
    try:
        os.kill(pid, signum)
    except (ProcessLookupError, PermissionError):
        pass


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
              realizations=None, verbose: bool = True) -> SweepReport:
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
    realizations : ``(first, stop)``: run only realizations ``first <= r < stop`` (0-based;
        ``stop`` None: to the end); the others stay pending.  Splits one sweep over
        machines or calls, or adds realizations to a sweep whose earlier ones are kept
        elsewhere, without repeating them; the seeds are those of the whole sweep.
    verbose : print one line per run and the summary.

    Returns a :class:`SweepReport`.  A run that fails is reported, not raised; bad input
    raises ValueError before any run starts.  On local processes SIGINT/SIGTERM start no
    new run, let the runs in progress finish their event and save, and raise
    :class:`SweepInterrupted` (its ``report`` lists them as pending); a second signal
    stops at once.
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
    r_lo, r_hi = _check_realizations(realizations, sw.n_seeds)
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
        # the slice (all realizations unless asked otherwise): the rest stays pending
        report.pending = [r.name for r, _, _ in todo if not r_lo <= r.realization < r_hi]
        todo = [t for t in todo if r_lo <= t[0].realization < r_hi]
        if sw.paired:
            # realization-major: a paired sweep stopped part-way (or limited by max_runs)
            # leaves whole realizations -- every paired value of one network -- not one
            # value of many (stable: the grid order within a realization stays)
            todo.sort(key=lambda t: t[0].realization)
        if max_runs is not None:
            report.pending += [r.name for r, _, _ in todo[max_runs:]]
            todo = todo[:max_runs]
        if verbose:
            print(f"sweep: {len(runs)} runs, {len(report.skipped)} already finished, "
                  f"{len(todo)} to do", flush=True)
        failures = []
        interrupted = None
        if todo:
            if dask or scheduler is not None or client is not None:
                ctx = _dask_client(dask, scheduler, workers, client)
            else:
                ctx = None
            with (ctx if ctx is not None else _nullcontext()) as cl:
                it = _iter_dask(todo, cl) if cl is not None else _iter_local(todo, workers)
                try:
                    for k, (run, res) in enumerate(it, 1):
                        _tally(report, failures, k, len(todo), run, res, out, verbose)
                except SweepInterrupted as exc:
                    interrupted = exc.signum
        report.failed = failures
        _write_json(os.path.join(out, "failures.json"), failures)
    report.wall_time = time.perf_counter() - t0
    if verbose:
        print(report.summary(), flush=True)
    if interrupted is not None:
        raise SweepInterrupted(interrupted, report)
    return report


def _check_realizations(realizations, n_seeds) -> tuple[int, int]:
    """``(first, stop)`` of ``realizations`` (see :func:`run_sweep`), checked against
    ``n_seeds``; ``(0, n_seeds)`` when None."""
    if realizations is None:
        return 0, n_seeds
    try:
        lo, hi = realizations
    except (TypeError, ValueError):
        raise ValueError(f"realizations must be a pair (first, stop), got "
                         f"realizations={realizations!r}") from None
    hi = n_seeds if hi is None else hi
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"realizations must be integers, got realizations="
                             f"{realizations!r}")
    if not 0 <= lo < hi <= n_seeds:
        raise ValueError(f"realizations must satisfy 0 <= first < stop <= n_seeds = "
                         f"{n_seeds}, got realizations={realizations!r}")
    return int(lo), int(hi)


def _tally(report, failures, k, n, run, res, out, verbose):
    """Book one run's result in the report (and ``failures.json``); one line if verbose."""
    oc = res["outcome"]
    if oc == "finished":
        report.executed.append(run.name)
        if res.get("info", {}).get("resumed"):
            report.resumed.append(run.name)
    elif oc == "skipped":
        report.skipped.append(run.name)
    elif oc in ("interrupted", "cancelled"):  # stopped by a signal, saved / never started
        report.pending.append(run.name)
    else:
        failures.append(dict(name=run.name, grid_index=run.grid_index,
                             realization=run.realization, seed=run.seed,
                             params=run.params, error=res["error"],
                             traceback=res["traceback"]))
        # written as they come: a sweep killed later still leaves the report
        _write_json(os.path.join(out, "failures.json"), failures)
    if verbose and oc != "cancelled":
        tag = {"finished": "done", "skipped": "skip", "interrupted": "saved"}.get(oc, "FAILED")
        print(f"[{k}/{n}] {tag:6s} {run.name}"
              + (f"  ({res['wall']:.1f} s)" if "wall" in res else "")
              + (f"  {res['error']}" if tag in ("FAILED", "saved") else ""), flush=True)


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
        for k in ("protocol", "seed", "grid", "options", "paired"):
            a, b = old.get(k), spec.get(k)
            if k == "paired":  # absent = unpaired
                a, b = a or [], b or []
            if json.dumps(a, sort_keys=True) != json.dumps(b, sort_keys=True):
                raise ValueError(f"out: {out!r} holds a different sweep ({k} differs: "
                                 f"{a!r} there, {b!r} here); use another "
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
