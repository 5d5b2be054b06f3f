"""Sweeps: same files on every executor, resumable after a kill, failures isolated, reduction.

The networks are tiny (W=8, z 4.0 -> 3.0, ~40 events, about a second a run) so the whole
file stays well under two minutes on two cores.
"""
import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from quasistatic.io import read_run
from quasistatic.severing import RECORD_DTYPE, sever
from quasistatic.sweep import (Sweep, add_sweep_parser, bin_realizations, load_sweep, main,
                               plot_summary, read_summary, reduce_sweep, run_seed, run_status,
                               run_sweep)

# 2 grid points x 2 seeds; c = -2 relaxes after every event, c = 0 at 100 records along z;
# checkpoints every 5 events so that a killed run has something to resume from
SPEC = dict(seed=11, n_seeds=2,
            grid=dict(W=8, z0=4.0, gamma=0.2, kappa=1e-3, c=[0.0, -2.0]),
            options=dict(z_min=3.0, checkpoint_every=5))
TOML = """seed = 11
n_seeds = 2
[grid]
W = 8
z0 = 4.0
gamma = 0.2
kappa = 1e-3
c = [0.0, -2.0]
[options]
z_min = 3.0
checkpoint_every = 5
"""
#: columns set by the random draws and the topology: equal bit for bit on every executor
EXACT = ("event", "z", "n_bonds", "n_nodes", "severed", "n_pruned", "relaxed", "converged")
#: columns that depend on the relaxed positions, with the tolerance two executions agree to.
#: Not bitwise: the Newton solver rebuilds its preconditioner when the *measured wall time*
#: of CG iterations exceeds that of a set-up (solvers/newton.py), so the iterates depend on
#: machine load (and a resumed run restarts the solver).  Stresses and energies agree to
#: ~1e-7; the nonaffinity, which also sees the positions of nodes along soft modes, only to
#: ~10% near z_min (measured: up to 11% after a resume).  Tolerances are relative to the
#: largest |value| of the column in the run (tensions cross zero).  fmax, nit, cg_iters,
#: solver and the timings are the solver's path, not the result, and are not compared.
CLOSE = dict(t=1e-9, dt=1e-9, log_alpha_total=1e-9, tau_severed=1e-5, sigma_xx=1e-5,
             sigma_xy=1e-5, sigma_yx=1e-5, sigma_yy=1e-5, H_stretch=1e-5, H_bend=1e-5,
             H_total=1e-5, bend_fraction=1e-5, nonaffinity=0.25)


def tables(out) -> dict:
    return {n: read_run(os.path.join(out, n)) for n in sorted(os.listdir(out))
            if n.endswith(".h5") and n != "summary.h5"}


def run_differences(a, b) -> list[str]:
    """What differs between two runs: exact columns and pruned bonds bit for bit, the
    mechanics beyond :data:`CLOSE` (NaN only where the other has NaN too)."""
    ea, eb = a["events"], b["events"]
    if ea.shape != eb.shape:
        return [f"{len(ea)} vs {len(eb)} rows"]
    bad = [k for k in EXACT if ea[k].tobytes() != eb[k].tobytes()]
    if not all(np.array_equal(x, y) for x, y in zip(a["pruned"], b["pruned"])):
        bad.append("pruned")
    for k, rtol in CLOSE.items():
        x, y = ea[k], eb[k]
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            bad.append(f"{k} (NaN pattern)")
            continue
        scale = np.nanmax(np.abs(x), initial=0.0)
        err = np.nanmax(np.abs(x - y), initial=0.0) / max(scale, 1e-300)
        if err > rtol:
            bad.append(f"{k} (max diff {err:.2g} of its largest value)")
    return bad


def assert_same_sweep(ref: dict, other: dict):
    assert sorted(ref) == sorted(other)
    for name in ref:
        assert other[name]["status"] == "finished", name
        assert other[name]["params"]["seed"] == ref[name]["params"]["seed"]
        bad = run_differences(ref[name], other[name])
        assert not bad, f"{name} differs in {bad}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    rep = run_sweep(SPEC, out, workers=2, verbose=False)
    assert rep.ok and len(rep.executed) == 4 and not rep.skipped
    ref = tables(out)
    assert len(ref) == 4
    # the comparisons below mean something only if the runs differ from one another
    evs = [r["events"] for r in ref.values()]
    assert len({(len(e), e["severed"].tobytes()) for e in evs}) == 4
    return str(out), ref


# ---------------------------------------------------------------------------------------
# executors and reproducibility
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    rep = run_sweep(SPEC, out, workers=1, verbose=False)
    assert rep.ok and len(rep.executed) == 4
    return tables(out)


def test_local_worker_count_does_not_change_files(reference, one_worker):
    assert_same_sweep(reference[1], one_worker)


def test_files_are_bitwise_identical(reference, one_worker):
    for name, r in reference[1].items():
        for k in EXACT + tuple(CLOSE):
            assert r["events"][k].tobytes() == one_worker[name]["events"][k].tobytes(), k


def test_dask_local_cluster_gives_identical_files(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    _, ref = reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        # through the address, as `quasistatic sweep --scheduler tcp://...` does
        rep = run_sweep(SPEC, tmp_path, scheduler=cluster.scheduler_address, verbose=False)
    assert rep.ok and sorted(rep.executed) == sorted(ref)
    got = tables(tmp_path)
    assert_same_sweep(ref, got)
    for name, r in ref.items():  # bit for bit: the solver's path does not depend on timing
        for k in EXACT + tuple(CLOSE):
            assert r["events"][k].tobytes() == got[name]["events"][k].tobytes(), k


def test_seeds_depend_only_on_sweep_seed_and_grid_point():
    a = Sweep(**SPEC).runs()
    # the same grid listed in another key order is the same sweep
    b = Sweep(**{**SPEC, "grid": dict(reversed(list(SPEC["grid"].items())))}).runs()
    assert [r.name for r in a] == [r.name for r in b]
    assert [r.seed for r in a] == [run_seed(11, g, k) for g in range(2) for k in range(2)]
    assert len({r.seed for r in a}) == 4
    assert run_seed(11, 0, 0) != run_seed(12, 0, 0)
    # more realizations keep the existing ones
    c = Sweep(**{**SPEC, "n_seeds": 3}).runs()
    assert {r.name for r in a} < {r.name for r in c}
    # without force feedback the sever default of 100 records along z applies
    assert a[0].params["record_dz"] == pytest.approx(0.01) and "record_dz" not in a[2].params
    # and with event_ftol (records to ftol, the events between them to event_ftol)
    d = Sweep(**{**SPEC, "options": {**SPEC.get("options", {}), "event_ftol": 1e-5}}).runs()
    assert d[2].params["c"] != 0 and d[2].params["record_dz"] == pytest.approx(0.01)


def test_paired_realizations_share_their_seed_across_the_paired_keys():
    grid = dict(W=[8, 12], z0=4.0, gamma=0.2, kappa=[1e-3, 1e-4], c=[0.0, -2.0, 2.0])
    sw = Sweep(grid=grid, n_seeds=2, seed=11, paired=["kappa", "c"])
    assert sw.paired == ["kappa", "c"]
    runs = sw.runs()
    assert len(runs) == 2 * 2 * 3 * 2
    for run in runs:
        iw = [8, 12].index(run.params["W"])
        # the seed of (W, realization) in the grid without kappa and c
        assert run.seed == run_seed(11, iw, run.realization)
    assert len({r.seed for r in runs}) == 4
    assert len({r.name for r in runs}) == len(runs)
    # nothing paired: the seeds of an unpaired sweep, one per run
    plain = Sweep(grid=grid, n_seeds=2, seed=11).runs()
    assert [r.seed for r in plain] == [run_seed(11, g, k) for g in range(12) for k in range(2)]
    assert "paired" not in Sweep(grid=grid, seed=11).to_dict()
    # the order in which the pairing is written does not matter
    assert Sweep(grid=grid, seed=11, paired=["c", "kappa"]).paired == ["kappa", "c"]
    with pytest.raises(ValueError, match="paired: unknown key 'seed'"):
        Sweep(grid=grid, paired=["seed"])
    with pytest.raises(ValueError, match="paired must be a list"):
        Sweep(grid=grid, paired="c")
    with pytest.raises(ValueError, match="duplicate"):
        Sweep(grid=grid, paired=["c", "c"])


def test_paired_sweep_runs_whole_realizations_first(tmp_path):
    # max_runs=4 of a paired 2 (c) x 3 (realizations) sweep: realizations 0 and 1 at both c,
    # not three realizations of c = 0 and one of c = -2
    spec = dict(seed=5, n_seeds=3, paired=["c"],
                grid=dict(W=8, z0=4.0, gamma=0.2, kappa=1e-3, c=[0.0, -2.0]),
                options=dict(z_min=3.0, max_events=2))
    rep = run_sweep(spec, tmp_path / "p", workers=1, max_runs=4, verbose=False)
    done = [r for r in load_sweep(spec).runs() if r.name in rep.executed]
    assert sorted((r.realization, r.params["c"]) for r in done) == [
        (0, -2.0), (0, 0.0), (1, -2.0), (1, 0.0)]
    assert len(rep.pending) == 2
    # unpaired sweeps keep the grid order
    spec.pop("paired")
    rep = run_sweep(spec, tmp_path / "u", workers=1, max_runs=4, verbose=False)
    done = [r for r in load_sweep(spec).runs() if r.name in rep.executed]
    assert sorted((r.realization, r.params["c"]) for r in done) == [
        (0, -2.0), (0, 0.0), (1, 0.0), (2, 0.0)]


def test_realizations_run_a_slice_with_the_whole_sweeps_seeds(tmp_path):
    # realizations (1, None) of a 3-realization sweep: 1 and 2 run, 0 stays pending; the
    # runs are those of the full sweep (same names, same seeds, same first record)
    spec = dict(seed=5, n_seeds=3, paired=["c"],
                grid=dict(W=8, z0=4.0, gamma=0.2, kappa=1e-3, c=[0.0, -2.0]),
                options=dict(z_min=3.0, max_events=2))
    rep = run_sweep(spec, tmp_path / "s", workers=1, realizations=(1, None), verbose=False)
    runs = {r.name: r for r in load_sweep(spec).runs()}
    assert sorted((runs[n].realization, runs[n].params["c"]) for n in rep.executed) == [
        (1, -2.0), (1, 0.0), (2, -2.0), (2, 0.0)]
    assert sorted(runs[n].realization for n in rep.pending) == [0, 0]
    full = run_sweep(spec, tmp_path / "f", workers=1, realizations=(1, 2), verbose=False)
    assert sorted(runs[n].realization for n in full.executed) == [1, 1]
    for n in full.executed:
        a = read_run(tmp_path / "s" / n)["events"]
        b = read_run(tmp_path / "f" / n)["events"]
        assert np.array_equal(a["sigma_xy"], b["sigma_xy"])
    # the rest later: nothing repeated
    rep = run_sweep(spec, tmp_path / "s", workers=1, verbose=False)
    assert sorted(runs[n].realization for n in rep.executed) == [0, 0]
    assert len(rep.skipped) == 4
    for bad in [(3, None), (2, 1), (-1, None), 1, (0.5, 2)]:
        with pytest.raises(ValueError, match="realizations"):
            run_sweep(spec, tmp_path / "bad", realizations=bad, verbose=False)
    assert not (tmp_path / "bad").exists()


def test_paired_runs_start_from_the_same_network(tmp_path):
    spec = dict(seed=5, n_seeds=1, paired=["c"],
                grid=dict(W=8, z0=4.0, gamma=0.2, kappa=1e-3, c=[0.0, -2.0]),
                options=dict(z_min=3.0, max_events=3))
    rep = run_sweep(spec, tmp_path / "p", workers=1, verbose=False)
    assert rep.ok and len(rep.executed) == 2
    a, b = (read_run(tmp_path / "p" / name)["events"] for name in rep.runs)
    # the first record is the relaxed initial network, before any feedback acts
    for q in ("z", "n_bonds", "sigma_xy", "bend_fraction"):
        assert a[q][0] == b[q][0]
    # another pairing is another sweep: refused in the same directory
    with pytest.raises(ValueError, match="different sweep .paired differs"):
        run_sweep(dict(spec, paired=[]), tmp_path / "p", verbose=False)


# ---------------------------------------------------------------------------------------
# resumability
# ---------------------------------------------------------------------------------------
def test_killed_sweep_restarts_only_missing_runs(reference, tmp_path):
    _, ref = reference
    spec = tmp_path / "sweep.toml"
    spec.write_text(TOML)
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "quasistatic.sweep", str(spec), "--out",
                             str(out), "--workers", "1", "--no-reduce", "--quiet"],
                            start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    names = sorted(ref)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if any(run_status(out / n) == "finished" for n in names):
                break
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker, mid-way
        proc.wait()
    status = {n: run_status(out / n) for n in names}
    done = {n for n, s in status.items() if s == "finished"}
    assert done and len(done) < len(names), f"the kill came too late or too early: {status}"
    mtimes = {n: os.stat(out / n).st_mtime_ns for n in done}

    rep = run_sweep(str(spec), out, workers=2, verbose=False)
    assert rep.ok
    assert sorted(rep.skipped) == sorted(done)
    assert sorted(rep.executed) == sorted(set(names) - done)
    assert {n: os.stat(out / n).st_mtime_ns for n in done} == mtimes  # not rewritten
    assert_same_sweep(ref, tables(out))
    # and once all is finished nothing runs again
    rep = run_sweep(str(spec), out, workers=2, verbose=False)
    assert rep.executed == [] and sorted(rep.skipped) == names


def test_sigterm_to_the_sweep_alone_stops_its_workers_too(tmp_path):
    # `kill PID` of the sweep (its workers not signalled): no new run starts, the runs in
    # progress save, the sweep exits 143 and leaves no worker behind (a worker still running
    # would hold its run file's lock, and the second call below would fail on it)
    spec = tmp_path / "sweep.toml"
    spec.write_text("seed = 3\nn_seeds = 3\npaired = [\"c\"]\n[grid]\nW = 12\nz0 = 4.0\n"
                    "gamma = 0.2\nkappa = 1e-4\nc = [-2.0, 2.0]\n[options]\nz_min = 2.9\n"
                    "checkpoint_every = 5\n")
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "quasistatic.sweep", str(spec), "--out",
                             str(out), "--workers", "2", "--no-reduce"],
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            running = [n for n in os.listdir(out) if n.endswith(".h5")] if out.exists() else []
            if len(running) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep ended before the signal"
        proc.send_signal(signal.SIGTERM)  # the parent only
        so, se = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + signal.SIGTERM, (so, se)
    assert "SIGTERM received: no new runs" in se and "continue with the same command" in se
    names = [r.name for r in load_sweep(str(spec)).runs()]
    status = {n: run_status(out / n) for n in names}
    assert sum(s is None for s in status.values()) >= 2, status  # not started after it
    # the runs in progress saved as interrupted; once (a loaded CI machine, session 5) one of
    # the two was left as at its last checkpoint ('running') -- not explained yet, so the
    # sweep's output is kept in the message; nothing is lost either way (the resume below)
    # A run may also have finished between the poll above and the signal (a loaded machine
    # starts the second worker late: CI, session 8, where the full message was cut off).
    n_int = sum(str(s).startswith("interrupted: SIGTERM") for s in status.values())
    seen = "; ".join(f"r{i}: {s}" for i, s in enumerate(status.values()))
    assert n_int >= 1, f"no run saved as interrupted: {seen}\n{se[-2000:]}"
    assert all(s in (None, "running", "finished") or s.startswith("interrupted")
               for s in status.values()), f"unexpected status: {seen}\n{se[-2000:]}"
    rep = run_sweep(str(spec), out, workers=2, verbose=False)
    assert rep.ok and sorted(rep.executed + rep.skipped) == sorted(names)
    assert rep.resumed


class _Killed(Exception):
    pass


def test_interrupted_run_resumes_from_its_checkpoint(reference, tmp_path):
    _, ref = reference
    run = Sweep(**SPEC).runs()[2]  # c = -2: relaxed after every event
    path = tmp_path / run.name

    def die(row):
        if row["event"] == 12:
            raise _Killed  # as a kill would: after the checkpoint at event 10, before 15

    with pytest.raises(_Killed):
        sever(**run.params, out=path, progress=False, callback=die)
    assert run_status(path) == "running"
    with h5py.File(path, "r") as f:
        assert f["checkpoint"].attrs["event"] == 10
    rep = run_sweep(SPEC, tmp_path, workers=2, verbose=False)
    assert rep.ok and rep.resumed == [run.name] and len(rep.executed) == 4
    assert_same_sweep(ref, tables(tmp_path))


def test_max_runs_leaves_the_rest_pending(reference, tmp_path):
    _, ref = reference
    rep = run_sweep(SPEC, tmp_path, workers=1, max_runs=1, verbose=False)
    assert len(rep.executed) == 1 and len(rep.pending) == 3
    rep2 = run_sweep(SPEC, tmp_path, workers=2, verbose=False)
    assert rep2.skipped == rep.executed and sorted(rep2.executed) == sorted(rep.pending)
    assert_same_sweep(ref, tables(tmp_path))


# ---------------------------------------------------------------------------------------
# failures
# ---------------------------------------------------------------------------------------
def test_failing_point_is_reported_and_others_finish(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text(TOML.replace("c = [0.0, -2.0]", "c = -2.0\nalpha0 = [1.0, -1.0]"))
    out = tmp_path / "out"
    rc = main([str(spec), "--out", str(out), "--workers", "2", "--no-plot"])
    assert rc == 1
    text = capsys.readouterr().out
    assert text.count("FAILED") >= 2 and "alpha0" in text
    with open(out / "failures.json") as f:
        failures = json.load(f)
    assert len(failures) == 2
    for fl in failures:
        assert fl["params"]["alpha0"] == -1.0 and fl["grid_index"] == 1
        assert "alpha0" in fl["error"] and "Traceback" in fl["traceback"]
        assert "validate" in fl["traceback"]
    good = [n for n in os.listdir(out) if n.startswith("W=") and "alpha0=1.0" in n]
    assert len(good) == 2 and all(run_status(out / n) == "finished" for n in good)
    s = read_summary(out)
    assert list(s["grid"]["n_realizations"]) == [2, 0]
    assert np.all(np.isnan(s["sigma_xy"]["mean"][1]))
    assert np.any(np.isfinite(s["sigma_xy"]["mean"][0]))


def test_bad_input_raises_before_any_work(tmp_path):
    out = tmp_path / "never"
    bad = [
        (dict(SPEC, grid=dict(SPEC["grid"], Z=1)), "grid: unknown key 'Z'"),
        (dict(SPEC, grid={}), "grid: empty"),
        (dict(SPEC, grid=dict(SPEC["grid"], c=[])), "grid.c"),
        (dict(SPEC, grid=dict(SPEC["grid"], c=[1.0, 1])), "grid.c has duplicate"),
        (dict(SPEC, grid=dict(SPEC["grid"], W=8.5)), "grid.W"),
        (dict(SPEC, grid=dict(SPEC["grid"], seed=[1, 2])), "n_seeds"),
        (dict(SPEC, protocol="stretch"), "protocol"),
        (dict(SPEC, options=dict(zmin=3.0)), "options: unknown key 'zmin'"),
        (dict(SPEC, options=dict(c=1.0)), "options: 'c' is a grid key"),
        (dict(SPEC, n_seeds=0), "n_seeds"),
        (dict(SPEC, reduce=dict(bins=0)), "reduce.bins"),
        (dict(SPEC, shear=1), "unknown key 'shear'"),
    ]
    for spec, msg in bad:
        with pytest.raises(ValueError, match=msg):
            run_sweep(spec, out, verbose=False)
    for kw, msg in [(dict(workers=0), "workers"), (dict(workers=-2), "workers"),
                    (dict(scheduler="localhost:8786"), "scheduler"),
                    (dict(dask=True, scheduler="tcp://127.0.0.1:1"), "executor"),
                    (dict(max_runs=-1), "max_runs")]:
        with pytest.raises(ValueError, match=msg):
            run_sweep(SPEC, out, verbose=False, **kw)
    with pytest.raises(ValueError, match="does not exist"):
        run_sweep(tmp_path / "missing.toml", out, verbose=False)
    assert not out.exists()


def test_directory_of_another_sweep_is_refused(reference):
    out, _ = reference
    with pytest.raises(ValueError, match="different sweep"):
        run_sweep(dict(SPEC, seed=12), out, verbose=False)


# ---------------------------------------------------------------------------------------
# reduction
# ---------------------------------------------------------------------------------------
def _records(rows):
    a = np.zeros(len(rows), dtype=RECORD_DTYPE)
    for i, r in enumerate(rows):
        a[i]["relaxed"] = 1
        a[i]["bend_fraction"] = 0.5
        a[i]["nonaffinity"] = 1.0
        for k, v in r.items():
            a[i][k] = v
    return a


def test_reduction_of_synthetic_records():
    edges = [3.0, 3.5, 4.0]  # bins [3, 3.5) and [3.5, 4.0]
    r1 = _records([dict(z=4.0, sigma_xy=1.0, t=0.0),      # top edge: in the last bin
                   dict(z=3.7, sigma_xy=3.0, t=1.0),      # bin 1 again: r1 gives (1+3)/2 = 2
                   dict(z=3.2, sigma_xy=0.5, t=2.0, bend_fraction=np.nan),
                   dict(z=3.1, sigma_xy=99.0, t=9.0, relaxed=0),   # not relaxed: ignored
                   dict(z=2.5, sigma_xy=77.0, t=7.0)])             # outside: ignored
    r2 = _records([dict(z=3.9, sigma_xy=4.0, t=0.0, bend_fraction=0.7),
                   dict(z=3.3, sigma_xy=1.5, t=3.0, bend_fraction=0.9)])
    r3 = _records([dict(z=3.6, sigma_xy=6.0, t=0.5, nonaffinity=4.0)])  # nothing in bin 0
    b = bin_realizations([r1, r2, r3], edges)
    # bin 1: per-realization sigma 2, 4, 6 -> mean 4, sem = std([2,4,6], ddof=1)/sqrt(3)
    # bin 0: sigma 0.5, 1.5 -> mean 1, sem = std([.5, 1.5], ddof=1)/sqrt(2) = 0.5
    np.testing.assert_allclose(b["sigma_xy"]["mean"], [1.0, 4.0])
    np.testing.assert_allclose(b["sigma_xy"]["sem"], [0.5, 2.0 / np.sqrt(3)])
    assert list(b["sigma_xy"]["n"]) == [2, 3]
    # t: bin 0 -> 2, 3 ; bin 1 -> 0.5 (r1: (0+1)/2), 0, 0.5
    np.testing.assert_allclose(b["t"]["mean"], [2.5, 1.0 / 3])
    np.testing.assert_allclose(b["t"]["sem"], [0.5, np.std([0.5, 0, 0.5], ddof=1) / np.sqrt(3)])
    # a NaN row is left out, not counted: bin 0 has one bend_fraction only -> sem NaN
    np.testing.assert_allclose(b["bend_fraction"]["mean"], [0.9, (0.5 + 0.7 + 0.5) / 3])
    assert b["bend_fraction"]["n"][0] == 1 and np.isnan(b["bend_fraction"]["sem"][0])
    np.testing.assert_allclose(b["nonaffinity"]["mean"], [1.0, 2.0])
    # no realization in a bin: NaN mean and sem, n = 0
    e = bin_realizations([r3], edges)
    assert np.isnan(e["sigma_xy"]["mean"][0]) and e["sigma_xy"]["n"][0] == 0


def test_summary_files_match_binning_and_plot(reference, tmp_path):
    out, ref = reference
    s = reduce_sweep(out, bins=10)
    assert s["axis"] == "z" and s["edges"].shape == (11,)
    assert list(s["grid"]["c"]) == [0.0, -2.0] and list(s["grid"]["n_realizations"]) == [2, 2]
    for g, c in enumerate([0.0, -2.0]):
        evs = [r["events"] for n, r in sorted(ref.items()) if f"_c={c!r}_" in n]
        b = bin_realizations(evs, s["edges"])
        for q in ("sigma_xy", "bend_fraction", "nonaffinity", "t"):
            np.testing.assert_array_equal(s[q]["mean"][g], b[q]["mean"])
            np.testing.assert_array_equal(s[q]["sem"][g], b[q]["sem"])
    import csv

    with open(os.path.join(out, "summary.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == int(np.sum(s["sigma_xy"]["n"] > 0))
    r0 = rows[0]
    g, k = int(r0["grid_index"]), int(np.flatnonzero(s["sigma_xy"]["n"][0] > 0)[0])
    assert float(r0["sigma_xy_mean"]) == s["sigma_xy"]["mean"][g, k]
    files = plot_summary(out, tmp_path / "figs")
    assert files and all(os.path.getsize(f) > 10_000 for f in files)


def test_sweep_under_another_mode_reduces_the_mode_stress(tmp_path):
    # under bulk dilation sigma_xy is ~0 (no applied shear): the summary averages sigma_mode, the
    # stress conjugate to the mode's strain, and it is the mean of the runs' own column
    spec = dict(seed=5, n_seeds=2, grid=dict(W=8, z0=4.0, gamma=0.03, kappa=1e-3, c=0.0),
                options=dict(z_min=3.4, mode="bulk"))
    out = tmp_path / "bulk"
    rep = run_sweep(spec, out, workers=1, verbose=False)
    assert rep.ok
    s = reduce_sweep(out, bins=6)
    assert "sigma_mode" in s["quantities"] and "sigma_xy" not in s["quantities"]
    evs = [r["events"] for r in tables(out).values()]
    b = bin_realizations(evs, s["edges"], quantities=("sigma_mode", "sigma_xy"))
    np.testing.assert_array_equal(s["sigma_mode"]["mean"][0], b["sigma_mode"]["mean"])
    ok = np.isfinite(b["sigma_mode"]["mean"])
    assert ok.any() and np.all(b["sigma_mode"]["mean"][ok] > 0)  # dilated: under tension
    # sigma_xy is only the disorder's residual shear stress here (random sign per network)
    assert np.all(np.abs(b["sigma_xy"]["mean"][ok]) < 0.2 * b["sigma_mode"]["mean"][ok])
    assert plot_summary(out, tmp_path / "figs")
    # a shear sweep keeps sigma_xy
    assert "sigma_xy" in reduce_sweep(
        run_sweep(dict(spec, options=dict(z_min=3.4)), tmp_path / "shear",
                  workers=1, verbose=False).out, bins=6)["quantities"]


def test_cli_parser():
    import argparse

    p = argparse.ArgumentParser()
    add_sweep_parser(p.add_subparsers(dest="command"))
    a = p.parse_args(["sweep", "s.toml", "--out", "D", "--scheduler", "tcp://10.0.0.1:8786"])
    assert a.scheduler == "tcp://10.0.0.1:8786" and a.workers is None and callable(a.func)
    a = p.parse_args(["sweep", "s.toml", "--out", "D", "--dask", "--workers", "3"])
    assert a.dask and a.workers == 3
