"""Run files that never diverge or mix: kills and resumes, one writer per file, signals,
resume from the stored parameters, and bad input refused before any work."""
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import h5py
import numpy as np
import pytest

import quasistatic as qs
from quasistatic import cli
from quasistatic.io import RESUME_KEYS, WriterLock, read_run
from quasistatic.records import COLUMNS, RECORD_DTYPE, TIMING_COLUMNS
from quasistatic.severing import SeverParams, sever

SEVER = [sys.executable, "-m", "quasistatic.cli", "sever"]
# small and quick, but long enough (about 60 events) to be killed at chosen moments
ARGS = ["--W", "10", "--z0", "3.9", "--z-min", "2.9", "--gamma", "0.2", "--kappa", "1e-3",
        "--c", "-50", "--seed", "4", "--checkpoint-every", "6", "--no-plot", "--quiet"]
ENV = dict(os.environ, OMP_NUM_THREADS="1")


def differing_columns(a: np.ndarray, b: np.ndarray) -> list[str]:
    """Columns (all but the wall-clock ones) in which two event tables differ; NaN == NaN."""
    if len(a) != len(b):
        return ["<length>"]
    return [k for k in a.dtype.names if k not in TIMING_COLUMNS
            and not np.array_equal(a[k], b[k], equal_nan=a.dtype[k].kind == "f")]


def same_run(path_a, path_b) -> list[str]:
    a, b = read_run(path_a), read_run(path_b)
    bad = differing_columns(a["events"], b["events"])
    if len(a["pruned"]) != len(b["pruned"]) or not all(
            np.array_equal(x, y) for x, y in zip(a["pruned"], b["pruned"])):
        bad.append("<pruned>")
    return bad


def n_checkpointed(path) -> int:
    try:
        return read_run(path)["n_checkpointed"]
    except (ValueError, OSError, KeyError):
        return 0


def _read(path):
    try:
        with open(path) as f:
            return f.read().strip()
    except FileNotFoundError:
        return None


def wait_for(cond, proc, timeout=120.0, poll=0.01):
    """Poll ``cond()`` until it holds or ``proc`` ends; True if it held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if cond():
            return True
        time.sleep(poll)
    return False


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    ref = tmp_path_factory.mktemp("ref") / "ref.h5"
    subprocess.run([*SEVER, *ARGS, "-o", str(ref)], check=True, capture_output=True, env=ENV)
    return ref


# --------------------------------------------------------------------------------------
# 1. resume bit for bit from every checkpoint, event 0 included
# --------------------------------------------------------------------------------------
class _Abort(Exception):
    pass


@pytest.mark.parametrize("c,crash_at", [(-50.0, 2), (-50.0, 9), (0.0, 2)],
                         ids=["c=-50-event-0-window", "c=-50-later", "c=0-event-0-window"])
def test_resume_from_any_checkpoint_is_bit_identical(tmp_path, c, crash_at):
    """Crash before the second checkpoint (resume from event 0) and later; the resumed
    table equals the uninterrupted one in every column but wall-clock time."""
    kw = dict(W=10, z0=3.9, gamma=0.2, kappa=1e-3, z_min=3.2, seed=4, c=c,
              checkpoint_every=6)
    full = sever(**kw, out=tmp_path / "full.h5")
    part = tmp_path / "part.h5"

    def crash(row):
        if row["event"] == crash_at:
            raise _Abort

    with pytest.raises(_Abort):
        sever(**kw, out=part, callback=crash)
    assert read_run(part)["n_checkpointed"] == 1 + 6 * (crash_at // 6)
    res = sever(out=part, resume=True)
    assert differing_columns(full.records, res.records) == []
    assert same_run(tmp_path / "full.h5", part) == []
    # a run without a file follows the same path (the solver restarts at the same events)
    assert differing_columns(full.records, sever(**kw).records) == []


def test_sigkill_at_chosen_moments_resumes_identically(tmp_path, reference):
    """SIGKILL three times (in the event-0 window, later, and a resume itself); every
    time the file is readable, and the finished record equals the uninterrupted run's."""
    run = tmp_path / "run.h5"
    stages = [lambda: n_checkpointed(run) >= 1,  # the first file: the event-0 checkpoint
              lambda: n_checkpointed(run) >= 13,
              lambda: n_checkpointed(run) >= 25]
    windows = []
    for k, cond in enumerate(stages):
        cmd = [*SEVER, *ARGS, "-o", str(run)] + (["--resume"] if run.exists() else [])
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                env=ENV)
        reached = wait_for(cond, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert reached, f"kill {k}: the run ended before the moment chosen"
        windows.append(read_run(run)["n_checkpointed"])  # readable after every kill
    assert read_run(run)["status"] == "running"
    r = subprocess.run([*SEVER, *ARGS, "-o", str(run), "--resume"], capture_output=True,
                       text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    assert same_run(reference, run) == [], windows
    assert windows[0] < 13  # the first kill came before the second checkpoint (event 6)
    assert sorted(os.listdir(tmp_path)) == ["run.h5"]  # no temporary, no lock left


# --------------------------------------------------------------------------------------
# 2. resume reads the parameters from the file
# --------------------------------------------------------------------------------------
def test_resume_reads_the_stored_parameters(tmp_path):
    p = tmp_path / "run.h5"
    # a stop at a checkpoint event: continuing it retraces the uninterrupted run (a stop
    # elsewhere restarts the solver there, docs/usage.md)
    kw = dict(W=8, z0=4.0, gamma=0.15, kappa=1e-3, c=-20.0, seed=5, z_min=3.0,
              checkpoint_every=4)
    full = sever(**kw)
    sever(**kw, out=p, max_events=4)
    res = sever(out=p, resume=True, max_events=10**9)  # only the stop condition changes
    assert res.params.W == 8 and res.params.c == -20.0
    assert differing_columns(full.records, res.records) == []
    with pytest.raises(ValueError, match=r"^resume: parameter W differs from the stored run "
                                         r"\(16 given, 8 stored\)"):
        sever(out=p, resume=True, W=16)
    with pytest.raises(ValueError, match=r"\(-50\.0 given, -20\.0 stored\)"):
        sever(out=p, resume=True, c=-50)
    with pytest.raises(TypeError, match="^sever: unknown parameter"):
        sever(out=p, resume=True, bogus=1)
    # the CLI needs no flag but -o; a disagreeing flag is refused by name, plain values
    r = subprocess.run([*SEVER, "-o", str(p), "--resume", "--W", "16", "--no-plot"],
                       capture_output=True, text=True, env=ENV)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "parameter W differs from the stored run (16 given, 8 stored)" in r.stderr
    assert "np." not in r.stderr
    r = subprocess.run([*SEVER, "-o", str(p), "--resume", "--no-plot", "--quiet"],
                       capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    assert "stop: z <= z_min" in r.stdout or "nothing left" in r.stdout


def test_resume_rejects_foreign_and_corrupt_files(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError, match="^resume: .* not a readable HDF5 file"):
        sever(out=junk, resume=True)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="^resume: .* is not a quasistatic severing run"):
        sever(out=other, resume=True)
    assert sorted(os.listdir(tmp_path)) == ["junk.h5", "other.h5"]


# --------------------------------------------------------------------------------------
# 3. one writer per file
# --------------------------------------------------------------------------------------
def test_second_writer_is_refused_at_once(tmp_path):
    p = tmp_path / "run.h5"
    with WriterLock(p):  # this process plays the running writer
        r = subprocess.run([*SEVER, *ARGS, "-o", str(p), "--overwrite"], capture_output=True,
                           text=True, env=ENV)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert f"is being written by another process (pid {os.getpid()})" in r.stderr
        with pytest.raises(ValueError, match="already being written by this process"):
            sever(W=8, z0=4.0, z_min=3.5, out=p)
    assert sorted(os.listdir(tmp_path)) == []  # nothing was written, the lock file is gone


def test_concurrent_writers_never_mix(tmp_path, reference):
    """A frozen writer (SIGSTOP) keeps its lock: a second one is refused; two started
    together: each finishes or is refused, and the file is exactly one of the two runs."""
    p = tmp_path / "run.h5"
    refs = {4: reference, 5: tmp_path / "ref5.h5"}  # ARGS has seed 4
    sever(SeverParams(W=10, z0=3.9, gamma=0.2, kappa=1e-3, c=-50.0, seed=5, z_min=2.9,
                      checkpoint_every=6), out=refs[5])

    def args(seed):
        a = list(ARGS)
        a[a.index("--seed") + 1] = str(seed)
        return [*SEVER, *a, "-o", str(p), "--overwrite"]

    a = subprocess.Popen(args(4), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True, env=ENV)
    # the lock file appears at open(), the pid in it only after the flock: stopping the writer
    # between the two let the second one take the lock (a failure here, once, session 8)
    assert wait_for(lambda: _read(f"{p}.lock") == str(a.pid), a)
    a.send_signal(signal.SIGSTOP)
    try:
        b = subprocess.run(args(5), capture_output=True, text=True, env=ENV)
    finally:
        a.send_signal(signal.SIGCONT)
    assert b.returncode == 2 and "being written by another process" in b.stderr
    assert a.wait() == 0
    assert same_run(refs[4], p) == []
    procs = [subprocess.Popen(args(s), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True, env=ENV) for s in (4, 5)]
    codes = [q.wait() for q in procs]
    errs = [q.stderr.read() for q in procs]
    assert all(c in (0, 2) for c in codes) and 0 in codes, errs
    for c, e in zip(codes, errs):
        assert "Traceback" not in e and (c == 0 or "being written by another" in e)
    seed = read_run(p)["params"]["seed"]
    assert same_run(refs[seed], p) == []
    assert not [f for f in os.listdir(tmp_path) if f.endswith((".tmp", ".lock"))]


def test_sweep_run_file_held_elsewhere_is_reported(tmp_path):
    from quasistatic.sweep import _execute, run_sever

    path = str(tmp_path / "r.h5")
    held, done = threading.Event(), threading.Event()

    def holder():
        with WriterLock(path):
            held.set()
            done.wait(30)

    t = threading.Thread(target=holder)
    t.start()
    try:
        held.wait(30)
        res = _execute(run_sever, dict(W=8, z0=4.0, z_min=3.5, seed=1), path)
    finally:
        done.set()
        t.join()
    assert res["outcome"] == "failed" and "being written by this process" in res["error"]
    assert not os.path.exists(path)


# --------------------------------------------------------------------------------------
# 4. SIGINT and SIGTERM
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_saves_rows_and_says_how_to_continue(tmp_path, reference, sig, code):
    run = tmp_path / "run.h5"
    proc = subprocess.Popen([*SEVER, *ARGS, "-o", str(run)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    assert wait_for(lambda: n_checkpointed(run) >= 7, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err and f"stopped by {sig.name}" in err
    stored = read_run(run)
    assert stored["status"].startswith(f"interrupted: {sig.name}")
    assert len(stored["events"]) >= stored["n_checkpointed"] >= 7
    # the rows kept beyond the checkpoint are already those of the uninterrupted run
    ref = read_run(reference)["events"]
    assert differing_columns(stored["events"], ref[:len(stored["events"])]) == []
    cont = err.split("continue with: ")[1].strip().split()
    assert cont[:2] == ["quasistatic", "sever"] and "--resume" in cont
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", *cont[1:]],
                       capture_output=True, text=True, env=ENV)
    assert r.returncode == 0, r.stderr
    assert same_run(reference, run) == []


def test_a_stop_recorded_before_the_run_started_stops_it(tmp_path, monkeypatch):
    # a sweep worker that got SIGTERM between starting a run and the run's own handlers
    # (the window in which its signals are only recorded) must not let that run go on
    import quasistatic.sweep.execute as ex
    from quasistatic import severing
    from quasistatic.severing import RunInterrupted, sever

    monkeypatch.setattr(severing, "PENDING_STOP", {"signum": None, "t": 0.0})
    monkeypatch.setattr(ex, "_STOP", False)
    ex._worker_signal(signal.SIGTERM, None)  # as the worker's handler is called
    assert severing.PENDING_STOP["signum"] == signal.SIGTERM and ex._STOP
    run = tmp_path / "run.h5"
    with pytest.raises(RunInterrupted) as e:
        sever(W=8, z0=4.0, z_min=3.5, seed=1, out=str(run), progress=False)
    assert e.value.event == 0  # saved after the initial relaxation
    stored = read_run(run)
    assert stored["status"].startswith("interrupted: SIGTERM") and len(stored["events"]) == 1
    # and the worker starts no further run
    assert ex._execute(severing_protocol(), dict(W=8, z0=4.0, z_min=3.5, seed=2),
                       str(tmp_path / "next.h5"))["outcome"] == "cancelled"
    assert not (tmp_path / "next.h5").exists()
    # the resumed run is the uninterrupted one
    monkeypatch.setattr(severing, "PENDING_STOP", {"signum": None, "t": 0.0})
    full = sever(W=8, z0=4.0, z_min=3.5, seed=1, out=str(tmp_path / "full.h5"), progress=False)
    res = sever(out=str(run), resume=True, progress=False)
    assert len(res.records) == len(full.records)
    assert np.array_equal(res.records["severed"], full.records["severed"])


def severing_protocol():
    from quasistatic.sweep.protocols import run_sever

    return run_sever


def test_run_interrupted_pickles_for_sweep_workers():
    import pickle

    from quasistatic.severing import RunInterrupted

    e = pickle.loads(pickle.dumps(RunInterrupted(signal.SIGTERM, 9, "r.h5", 6, 10)))
    assert isinstance(e, KeyboardInterrupt) and (e.signal, e.event, e.resume_event) == (
        "SIGTERM", 9, 6)


# --------------------------------------------------------------------------------------
# 5. bad input: refused before any work, naming the parameter
# --------------------------------------------------------------------------------------
BASE = dict(W=8, z0=4.0, z_min=3.5)


@pytest.mark.parametrize("name", ["z0", "gamma", "kappa", "mu", "c", "alpha0", "ftol",
                                  "z_min", "t_max", "sigma_min", "record_dz"])
def test_api_strings_are_type_errors_naming_the_parameter(name):
    with pytest.raises(TypeError, match=rf"^{name} must be a real number, got str '1'"):
        sever(**dict(BASE, **{name: "1"}))


@pytest.mark.parametrize("kw,err,msg", [
    (dict(W=10**12), ValueError, r"^W must be an even integer in \[4, 2048\], got W=10+$"),
    (dict(W="8"), TypeError, "^W must be an integer"),
    (dict(W=8.5), ValueError, "^W must be an integer"),
    (dict(seed=-1), ValueError, r"^seed must be an integer in \[0, 9223372036854775807\]"),
    (dict(seed=2**80), ValueError, r"^seed must be an integer in \[0, "),
    (dict(seed=1.5), TypeError, "^seed must be an integer"),
    (dict(gamma=1e308), ValueError, r"^gamma must be a finite number in \[-100, 100\]"),
    (dict(ftol=math.inf), ValueError, "^ftol must be a finite number > 0"),
    (dict(method="bar"), ValueError, "^method must be one of newton, fire"),
    (dict(preconditioner="foo"), ValueError, "^preconditioner must be one of auto"),
    (dict(method=3), TypeError, "^method must be a string"),
    (dict(alpha0=1e-300), ValueError, r"^alpha0 must be a finite number in \[1e-100"),
    (dict(t_max=0.0), ValueError, "^t_max must be > 0"),
    (dict(t_max=math.nan), ValueError, "^t_max must be > 0"),
    (dict(sigma_min=math.nan), ValueError, "^sigma_min must be a number"),
    (dict(max_events=-1), ValueError, "^max_events must be an integer >= 0"),
    (dict(max_events=2.5), ValueError, "^max_events must be an integer >= 0"),
    (dict(record_every=True), TypeError, "^record_every must be an integer"),
    (dict(checkpoint_every=0), ValueError, "^checkpoint_every must be an integer >= 1"),
    (dict(z0=7.0), ValueError, r"^z0 must lie in \(0, 6\]"),
    (dict(z0=1e-12, z_min=0.0), ValueError, "^z0=1e-12 leaves no bond after pruning"),
])
def test_api_bad_values_refused_before_work(tmp_path, kw, err, msg):
    out = tmp_path / "run.h5"
    with pytest.raises(err, match=msg):
        sever(**dict(BASE, **kw), out=out)
    assert os.listdir(tmp_path) == []


def test_api_bad_paths(tmp_path):
    with pytest.raises(ValueError, match="^out: .* is a directory"):
        sever(**BASE, out=tmp_path)
    with pytest.raises(TypeError, match="^out must be a path"):
        sever(**BASE, out=3)
    with pytest.raises(ValueError, match="^resume=True needs out="):
        sever(**BASE, resume=True)
    with pytest.raises(TypeError, match="^callback must be callable"):
        sever(**BASE, callback=1)
    with pytest.raises(ValueError, match="^path: .* is a directory"):
        qs.save_network(tmp_path, qs.make_network(6, 4.0, seed=0))
    with pytest.raises(ValueError, match="^load: .* does not exist"):
        qs.load_network(tmp_path / "missing.h5")
    assert os.listdir(tmp_path) == []


def run_cli(capsys, *argv):
    """The CLI in this process (fast): exit code and stderr; an uncaught exception (a
    traceback for the user) fails the test; argparse's own refusal (usage line and a message
    naming the option, exit 2) is a SystemExit."""
    try:
        code = cli.main(list(argv))
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv,msg", [
    (["sever", "--resume", "-o", "{junk}"], "resume: '{junk}' is not a readable HDF5 file"),
    (["relax", "--load", "{junk}"], "load: '{junk}' is not a readable HDF5 file"),
    (["info", "{junk}"], "file: '{junk}' is not a readable HDF5 file"),
    (["plot", "{junk}"], "files: '{junk}' is not a readable HDF5 file"),
    (["relax", "--load", "{d}/missing.h5"], "does not exist"),
    (["shear", "--W", "8", "--out", "{d}"], "out: '{d}' is a directory"),
    (["relax", "--W", "8", "--save", "{d}"], "save: '{d}' is a directory"),
    (["relax", "--W", "8", "--json", "{d}"], "json: '{d}' is a directory"),
    (["sever", "--W", "8", "--out", "{d}", "--overwrite"], "out: '{d}' is a directory"),
    (["relax", "--W", "8", "--save", "{d}/no/x.h5"], "save: directory"),
    (["relax", "--W", "8", "--json", "{d}/no/x.json"], "json: directory"),
    (["export", "--W", "8", "--lammps", "{d}/no/x"], "lammps: directory"),
    (["sever", "--W", "8", "--seed", str(2**80), "-o", "{d}/s.h5"], "seed must be an integer"),
    (["sever", "--W", "8", "--seed", "-1", "-o", "{d}/s.h5"], "seed must be an integer"),
    (["relax", "--W", "8", "--seed", "-1"], "seed must be an integer"),
    (["relax", "--W", "8", "--gamma", "1e308"], "gamma must be a finite number in"),
    (["sever", "--W", "8", "--gamma", "1e308", "-o", "{d}/s.h5"], "gamma must be a finite"),
    (["shear", "--W", "8", "--gamma-max", "1e308", "--out", "{d}/s.h5"], "gamma_max must be"),
    (["relax", "--W", "8", "--z", "1e-12"], "z=1e-12 leaves no bond after pruning"),
    (["shear", "--W", "8", "--z", "1e-12", "--out", "{d}/s.h5"], "z=1e-12 leaves no bond"),
    (["sever", "--W", "1000000000000", "-o", "{d}/s.h5"], "W must be an even integer in"),
    (["sever", "--W", "8", "--ftol", "inf", "-o", "{d}/s.h5"], "ftol must be a finite"),
    # the CLI lists the choices (argparse): the message names the option and what it allows
    (["sever", "--W", "8", "--method", "bar", "-o", "{d}/s.h5"], "--method: invalid choice"),
    (["sever", "--W", "8", "--preconditioner", "x", "-o", "{d}/s.h5"],
     "--preconditioner: invalid choice"),
    (["relax", "--W", "8", "--preconditioner", "x"], "--preconditioner: invalid choice"),
    (["sever", "--resume", "-o", "{d}/missing.h5"], "resume: '{d}/missing.h5' does not exist"),
    (["sever", "--resume", "--overwrite", "-o", "{d}/missing.h5"], "give one of them"),
    (["sever", "--W", "8", "--t-max", "nan", "-o", "{d}/s.h5"], "t_max must be > 0"),
    (["sever", "--W", "8", "--checkpoint-every", "0", "-o", "{d}/s.h5"], "checkpoint_every"),
    (["sever", "--W", "8", "--figs", "{junk}", "-o", "{d}/s.h5"], "is not a directory"),
])
def test_cli_bad_input_exit_2_no_traceback_no_file(tmp_path, capsys, argv, msg):
    d = tmp_path / "d"
    d.mkdir()
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x00garbage")
    fmt = dict(d=str(d), junk=str(junk))
    code, err = run_cli(capsys, *[a.format(**fmt) for a in argv])
    assert code == 2, err
    assert msg.format(**fmt) in err
    assert sorted(os.listdir(tmp_path)) == ["d", "junk.h5"] and os.listdir(d) == []


def test_cli_relax_json_is_valid_json(tmp_path, capsys):
    out = tmp_path / "o.json"
    code, err = run_cli(capsys, "relax", "--W", "8", "--z", "3.8", "--gamma", "0.0",
                        "--json", str(out))
    assert code == 0, err
    json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"JSON has {c}"))


# --------------------------------------------------------------------------------------
# huge feedback: the waiting times underflow, their logarithms do not
# --------------------------------------------------------------------------------------
def test_time_in_log_space_at_huge_feedback():
    res = sever(W=8, z0=4.0, gamma=0.2, kappa=1e-3, z_min=3.3, c=1e6, seed=1)
    ev = res.records
    assert ev["t"][1] == 0 and ev["log_t"][1] < -745  # below the float64 range
    # t advances (in log space; a step e^1000 times smaller than t leaves it unchanged)
    assert np.all(np.isfinite(ev["log_t"][1:])) and np.all(np.diff(ev["log_t"][1:]) >= 0)
    assert ev["log_t"][-1] > ev["log_t"][1] + 1000 and np.all(ev["log_t"] >= ev["log_dt"])
    pos = ev["t"] > 0  # where t is representable again it agrees with log_t
    assert np.allclose(np.log(ev["t"][pos]), ev["log_t"][pos], rtol=1e-12)
    assert ev["log_t"][0] == -math.inf and ev["log_dt"][0] == -math.inf
    assert np.allclose(ev["log_t"][1:], np.logaddexp.accumulate(ev["log_dt"][1:]), rtol=1e-13)
    # where nothing underflows, log_t is the log of t
    ev = sever(W=8, z0=4.0, gamma=0.2, kappa=1e-3, z_min=3.3, c=-20.0, seed=1).records
    assert np.allclose(ev["log_t"][1:], np.log(ev["t"][1:]), rtol=1e-12, atol=1e-12)
    assert np.allclose(ev["log_dt"][1:], np.log(ev["dt"][1:]), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------
# 6. one schema, imported by the driver and by the files
# --------------------------------------------------------------------------------------
def test_record_schema_lives_in_one_module():
    from quasistatic import io, severing

    assert severing.RECORD_DTYPE is RECORD_DTYPE and io.RECORD_DTYPE is RECORD_DTYPE
    assert list(RECORD_DTYPE.names) == [c[0] for c in COLUMNS]
    assert all(len(c) == 4 and c[3] for c in COLUMNS)  # every column is described
    assert set(RESUME_KEYS) <= {f for f in SeverParams().to_dict()}
    # records imports only numpy (not the driver, not io): no import cycle is possible
    src = open(qs.records.__file__).read()
    assert "from ." not in src and "import quasistatic" not in src


def _rewrite_events(path, dtype):
    """Rewrite a run file's ``events`` in another layout ``dtype`` (an older version's)."""
    with h5py.File(path, "a") as f:
        data, attrs = f["events"][()], dict(f["events"].attrs)
        del f["events"]
        old = np.zeros(data.shape, dtype=dtype)
        for name in dtype.names:
            old[name] = data[name]
        ev = f.create_dataset("events", data=old, maxshape=(None,), chunks=(256,))
        ev.attrs.update(attrs)


def test_solver_labels_fit_and_long_ones_are_refused():
    from quasistatic.records import SOLVER_WIDTH, records_to_array

    # the longest label the driver composes: FIRE hand-over, the rescue, then the driver's retry
    label = "fire2+newton+rescue+retry"
    assert records_to_array([dict(solver=label)])["solver"][0].decode() == label
    with pytest.raises(ValueError, match="longer than the record's 32 bytes"):
        records_to_array([dict(solver="x" * (SOLVER_WIDTH + 1))])


def test_resume_widens_a_pre_session_16_file_and_refuses_other_layouts(tmp_path):
    """Files before session 16 stored ``solver`` in 16 bytes; a resume rewrites them in the
    current layout (same rows, same run) and refuses any other difference."""
    from quasistatic.records import upgradable

    kw = dict(W=10, z0=3.9, gamma=0.2, kappa=1e-3, z_min=3.2, seed=4, c=-50.0,
              checkpoint_every=6)
    full = sever(**kw)

    def crash(row):
        if row["event"] == 9:
            raise _Abort

    old16 = np.dtype([(n, "S16" if n == "solver" else RECORD_DTYPE[n])
                      for n in RECORD_DTYPE.names])
    part = tmp_path / "part.h5"
    with pytest.raises(_Abort):
        sever(**kw, out=part, callback=crash)
    _rewrite_events(part, old16)
    assert read_run(part)["events"].dtype == old16 and upgradable(old16)
    res = sever(out=part, resume=True)
    assert differing_columns(full.records, res.records) == []
    stored = read_run(part)["events"]
    assert stored.dtype == RECORD_DTYPE
    assert differing_columns(full.records, stored) == []
    with h5py.File(part, "r") as f:
        assert "32 ASCII" in json.loads(f["events"].attrs["column_descriptions"])["solver"]

    # another difference (an integer column narrowed, a column missing) is refused, untouched
    for name, dt in [("nit_i4", np.dtype([(n, "i4" if n == "nit" else RECORD_DTYPE[n])
                                          for n in RECORD_DTYPE.names])),
                     ("no_F_yy", np.dtype([(n, RECORD_DTYPE[n]) for n in RECORD_DTYPE.names
                                           if n != "F_yy"]))]:
        p = tmp_path / f"{name}.h5"
        with pytest.raises(_Abort):
            sever(**kw, out=p, callback=crash)
        _rewrite_events(p, dt)
        assert not upgradable(dt)
        with pytest.raises(ValueError, match="^resume: .* another record layout"):
            sever(out=p, resume=True)
        assert read_run(p)["events"].dtype == dt


@pytest.mark.slow
def test_twenty_random_sigkills_per_configuration(tmp_path):
    """The study of validation/kill_resume.py: 20 SIGKILLs at random moments (a quarter
    aimed at the event-0 window) per configuration, c = 0 and c = -50, W = 16; every resume
    equals the uninterrupted run (about 15 minutes)."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "validation"))
    import kill_resume

    out = tmp_path / "kills.json"
    assert kill_resume.main(["--kills", "20", "--W", "16", "--json", str(out)]) == 0
    res = json.load(open(out))
    assert [r["n_differing"] for r in res] == [0, 0]
    assert all(r["windows"]["event-0 window"] >= 1 for r in res)
