"""Gillespie kinetics, the severing driver, its HDF5 record, resume and the CLI."""
import math
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from scipy import stats

import quasistatic as qs
from quasistatic.io import read_run
from quasistatic.severing import SeverParams, gillespie_step, log_rates, sever

SMALL = dict(W=10, z0=3.9, gamma=0.2, kappa=1e-3, z_min=2.8, seed=3)


# --------------------------------------------------------------------------------------
# kinetics, with frozen tensions
# --------------------------------------------------------------------------------------
def _draws(logr, n, seed=0):
    rng = np.random.default_rng(seed)
    ks = np.empty(n, int)
    dts = np.empty(n)
    for i in range(n):
        ks[i], dts[i], lt = gillespie_step(logr, rng)
    return ks, dts, lt


def test_selection_follows_propensities():
    tau = np.array([-0.3, -0.01, 0.0, 0.005, 0.01, 0.02, 0.03, 0.05])
    c = 40.0
    logr = log_rates(tau, c, alpha0=2.0)
    p = np.exp(logr) / np.exp(logr).sum()
    n = 20000
    ks, dts, lt = _draws(logr, n)
    counts = np.bincount(ks, minlength=len(tau))
    chi2, pval = stats.chisquare(counts, n * p)
    assert pval > 1e-3
    # and the test can fail: the same counts are incompatible with uniform selection
    assert stats.chisquare(counts, np.full(len(tau), n / len(tau)))[1] < 1e-10
    assert lt == pytest.approx(math.log(np.exp(logr).sum()), rel=1e-12)


def test_compression_keeps_bare_rate():
    tau = np.array([-1.0, -0.5, 0.0])
    assert np.allclose(log_rates(tau, 1000.0, 3.0), math.log(3.0))
    assert np.allclose(log_rates(tau, -1000.0, 3.0), math.log(3.0))


def test_c0_selects_uniformly():
    logr = log_rates(np.linspace(-0.1, 0.1, 12), 0.0)
    n = 12000
    ks, _, _ = _draws(logr, n, seed=1)
    assert stats.chisquare(np.bincount(ks, minlength=12))[1] > 1e-3


def test_waiting_times_exponential_with_mean_one_over_total():
    tau = np.array([0.0, 0.01, 0.02, -0.1])
    logr = log_rates(tau, 30.0, alpha0=0.5)
    total = np.exp(logr).sum()
    ks, dts, _ = _draws(logr, 5000, seed=2)
    assert stats.kstest(dts, "expon", args=(0, 1 / total)).pvalue > 1e-3
    assert dts.mean() == pytest.approx(1 / total, rel=0.05)
    # a wrong rate is detected
    assert stats.kstest(dts, "expon", args=(0, 1.5 / total)).pvalue < 1e-6


@pytest.mark.parametrize("c", [1000.0, -1000.0, 1e5])
def test_extreme_feedback_no_overflow(c):
    tau = np.array([0.0, 0.5, 1.0, 2.0, -0.2])
    with np.errstate(all="raise"):
        k, dt, lt = gillespie_step(log_rates(tau, c), np.random.default_rng(0))
    assert np.isfinite(lt) and np.isfinite(dt) and dt >= 0
    if c > 0:
        assert k == 3  # the most tensed bond dominates completely


# --------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------
def test_run_basic_properties():
    res = sever(**SMALL, c=20.0)
    ev = res.records
    assert ev["severed"][0] == -1 and np.all(ev["severed"][1:] >= 0)
    assert np.all(np.diff(ev["n_bonds"]) < 0)
    # z = 2 bonds/nodes falls with every cut; it can rise only when pruning removes a part
    # less connected than the rest (a dangling chain has z = 2)
    rises = np.diff(ev["z"]) > 0
    assert np.all(ev["n_pruned"][1:][rises] > 0)
    assert rises.sum() < 0.2 * len(rises)
    assert np.all(np.diff(ev["t"]) >= 0)
    assert np.all(ev["relaxed"] == 1) and np.all(ev["converged"] == 1)
    assert np.all(ev["fmax"] < 1e-10)
    # a severed bond never comes back, and it is not among those pruned with it
    sev = ev["severed"][1:]
    assert len(set(sev)) == len(sev)
    for b, pr in zip(sev, res.pruned[1:]):
        assert b not in set(pr)
    assert res.stop_reason.startswith(("z <= z_min", "nothing left"))
    assert ev["z"][-1] <= SMALL["z_min"] < ev["z"][-2]
    mech = ["sigma_xy", "H_stretch", "H_bend", "nonaffinity", "t"]
    assert all(np.all(np.isfinite(ev[k][ev["n_bonds"] > 0])) for k in mech)


@pytest.mark.parametrize("c", [-1000.0, 1000.0])
def test_extreme_feedback_runs(c):
    res = sever(**dict(SMALL, z_min=3.3), c=c)
    ev = res.records
    for k in ("t", "sigma_xy", "H_total", "log_alpha_total"):
        assert np.all(np.isfinite(ev[k][1:])), k


def test_tension_enhanced_severs_tensed_bonds_and_suppressed_spares_them():
    """The tension of the severed bond (before the cut) is higher for c > 0 than c < 0."""
    enh = sever(**dict(SMALL, z_min=3.3, seed=5), c=200.0).records
    sup = sever(**dict(SMALL, z_min=3.3, seed=5), c=-200.0).records
    assert np.nanmean(enh["tau_severed"][1:]) > 0 > np.nanmean(sup["tau_severed"][1:]) - 1e-3
    assert np.nanmean(enh["tau_severed"][1:]) > np.nanmean(sup["tau_severed"][1:]) + 1e-3


def test_c0_sparse_records_equal_every_event_records():
    # kappa = 0.1: a stiff enough landscape that both paths end in the same minimum (at
    # kappa <~ 1e-2 a different path can end in a nearby local minimum; docs/usage.md)
    base = dict(SMALL, c=0.0, kappa=0.1)
    every = sever(**base)
    sparse = sever(**base, record_every=4)
    a, b = every.records, sparse.records
    assert np.array_equal(a["severed"], b["severed"])
    assert np.array_equal(a["t"], b["t"]) and np.array_equal(a["z"], b["z"])
    rel = b["relaxed"] == 1
    assert rel.sum() < 0.5 * len(b)  # most events were not relaxed
    assert np.all(np.isnan(b["sigma_xy"][~rel]))
    for k in ("sigma_xy", "sigma_xx", "H_stretch", "H_bend"):
        scale = np.abs(a[k][rel]).max()  # tiny values near collapse: compare to the scale
        assert np.allclose(b[k][rel], a[k][rel], rtol=1e-6, atol=1e-8 * scale), k
    # positions (hence Gamma) are fixed only up to zero-energy motions, which appear in the
    # sparse networks near collapse; compare Gamma where the network is still well connected
    well = rel & (b["z"] > 3.0)
    assert np.allclose(b["nonaffinity"][well], a["nonaffinity"][well], rtol=1e-6)


def test_event_ftol_relaxes_between_records_only_to_it():
    """With event_ftol the events between records are relaxed to event_ftol and not
    recorded; the records are relaxed to ftol; a schedule is required; c = 0 ignores it."""
    base = dict(SMALL, z_min=3.0, c=-50.0, kappa=1e-3, record_dz=0.05)
    with pytest.raises(ValueError, match=r"^event_ftol=0.0001 relaxes only the records"):
        sever(**dict(base, record_dz=0.0), event_ftol=1e-4)
    res = sever(**base, event_ftol=1e-4)
    ev = res.records
    rec, mid = ev["relaxed"] == 1, ev["relaxed"] == 0
    assert rec.sum() >= 5 and mid.sum() >= 2 * rec.sum()
    # every event was relaxed (the loose ones to event_ftol), the records to ftol
    assert np.all(ev["solver"] != b"") and np.all(ev["converged"] == 1)
    assert np.all(np.isnan(ev["sigma_xy"][mid])) and np.all(np.isfinite(ev["sigma_xy"][rec]))
    assert np.all(ev["fmax"][rec] <= 1e-10)
    # the records lie where the schedule puts them, as with c = 0
    dz = -np.diff(ev["z"][rec][:-1])
    assert np.all(dz >= 0.05 - 1e-12) and np.all(dz < 0.05 + 0.1)
    assert np.all(np.isfinite(ev["tau_severed"][1:]))
    # c = 0: event_ftol changes nothing (no relaxation between records anyway)
    a = sever(**dict(base, c=0.0)).records
    b = sever(**dict(base, c=0.0), event_ftol=1e-4).records
    assert np.array_equal(a["severed"], b["severed"])
    assert np.array_equal(a["sigma_xy"], b["sigma_xy"], equal_nan=True)


def test_event_check_0_leaves_only_the_loose_events_untested(monkeypatch, tmp_path):
    """event_check=0: the events between records end without the minimum test, the records
    keep it (every relax call's ftol and check_minimum seen); it needs event_ftol, is stored,
    and a resume must keep it."""
    import quasistatic.solvers as solvers

    base = dict(SMALL, z_min=3.0, c=-50.0, kappa=1e-3, record_dz=0.05, event_ftol=1e-4)
    with pytest.raises(ValueError, match=r"^event_check=0 applies to the events between"):
        sever(**dict(base, event_ftol=0.0), event_check=0)
    with pytest.raises(ValueError, match=r"event_check must be an integer \[0, 1\]"):
        sever(**base, event_check=2)
    calls = []
    orig = solvers.relax

    def seen(m, x0, **kw):
        calls.append((kw["ftol"], kw.get("check_minimum", True)))
        return orig(m, x0, **kw)

    monkeypatch.setattr(solvers, "relax", seen)
    res = sever(**base, event_check=False, out=tmp_path / "a.h5")
    loose = [chk for f, chk in calls if f == 1e-4]
    exact = [chk for f, chk in calls if f == 1e-10]
    assert len(loose) >= 10 and not any(loose)
    assert exact and all(exact) and len(loose) + len(exact) == len(calls)
    ev = res.records
    rec = ev["relaxed"] == 1
    assert np.all(ev["converged"][rec] == 1) and np.all(ev["fmax"][rec] <= 1e-10)
    assert read_run(tmp_path / "a.h5")["params"]["event_check"] == 0
    calls.clear()
    sever(**base)  # the default tests every relaxation
    assert calls and all(chk for _, chk in calls)
    with pytest.raises(ValueError, match="event_check differs"):
        sever(out=tmp_path / "a.h5", resume=True, event_check=1, max_events=5)


def test_gamma0_needs_no_solve():
    res = sever(**dict(SMALL, gamma=0.0, z_min=3.5), c=-50.0)
    ev = res.records
    assert np.all(ev["nit"] == 0) and np.all(ev["H_total"] < 1e-25)  # rounding only


def test_callback_stop_gives_clean_final_record():
    seen = []

    def cb(row):
        seen.append(row["event"])
        if len(seen) == 3:
            raise StopIteration

    res = sever(**SMALL, callback=cb)
    assert res.stop_reason == "stopped by callback" and len(res.records) == 4
    seen.clear()
    res = sever(**SMALL, record_every=10, callback=cb)  # c = 0: event 3 is no record point
    assert len(res.records) == 4 and res.records["relaxed"][-1] == 1
    assert np.isfinite(res.records["sigma_xy"][-1])


# --------------------------------------------------------------------------------------
# HDF5 record, resume, bad input
# --------------------------------------------------------------------------------------
def test_hdf5_round_trip(tmp_path):
    p = tmp_path / "run.h5"
    res = sever(**SMALL, c=10.0, out=p, snapshot_every=5, checkpoint_every=7)
    run = read_run(p)
    assert run["status"] == "finished" and run["stop_reason"] == res.stop_reason
    for k, v in res.params.to_dict().items():
        stored = run["params"][k]
        assert stored == v or (isinstance(v, float) and math.isinf(v) and math.isinf(stored)), k
    for k in res.records.dtype.names:
        a, b = run["events"][k], res.records[k]
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), k
    assert all(np.array_equal(a, b) for a, b in zip(run["pruned"], res.pruned))
    assert run["params"]["package_version"] == qs.__version__
    with h5py.File(p) as f:
        s = f["snapshots"]
        assert list(s["event"][()]) == list(range(0, len(res.records), 5))
        assert f["events"].chunks is not None and f["events"].maxshape == (None,)
        net0 = qs.io.read_network(f["network0"])
    assert net0.n_bonds == res.records["n_bonds"][0]


class _Abort(Exception):
    pass


@pytest.mark.parametrize("extra", [dict(c=30.0), dict(c=0.0, record_dz=0.05),
                                   dict(c=30.0, record_dz=0.05, event_ftol=1e-4)],
                         ids=["c=30", "c=0-sparse", "c=30-event_ftol"])
def test_resume_from_checkpoint_gives_same_events(tmp_path, extra):
    full = sever(**SMALL, **extra, out=tmp_path / "full.h5", checkpoint_every=5)
    part = tmp_path / "part.h5"

    def crash(row):  # an interruption without a final record, as a kill
        if row["event"] == 13:
            raise _Abort

    with pytest.raises(_Abort):
        sever(**SMALL, **extra, out=part, checkpoint_every=5, callback=crash)
    assert read_run(part)["n_checkpointed"] == 11  # rows 0..10: the checkpoint at event 10
    res = sever(**SMALL, **extra, out=part, checkpoint_every=5, resume=True)
    a, b = full.records, res.records
    assert np.array_equal(a["severed"], b["severed"])
    # the same rows were relaxed: the c = 0 record schedule continues across the resume
    assert np.array_equal(a["relaxed"], b["relaxed"])
    assert np.allclose(a["t"], b["t"], rtol=1e-12)
    # bit for bit: the solver's path does not depend on timing or on the interruption
    for k in ("sigma_xy", "H_total", "nonaffinity"):
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_continuing_a_finished_run_with_a_later_stop(tmp_path):
    """A run that stopped cleanly (max_events) can be continued; its final record was
    relaxed, so with c = 0 the continuation warm-starts from there (documented)."""
    part = tmp_path / "part.h5"
    sever(**SMALL, c=0.0, record_dz=0.05, out=part, checkpoint_every=5, max_events=12)
    # with resume=True the stored parameters apply unless given: lift max_events
    res = sever(out=part, resume=True, max_events=10**9)
    assert res.stop_reason.startswith(("z <= z_min", "nothing left"))
    assert read_run(part)["params"]["max_events"] == 10**9  # the file says what ran
    assert np.all(np.diff(res.records["event"]) == 1)


def test_resume_after_sigkill(tmp_path):
    """Kill a CLI run with SIGKILL mid-run; the file is readable and resumes exactly."""
    args = ["--W", "12", "--z0", "3.9", "--z-min", "2.6", "--gamma", "0.2", "--kappa", "1e-3",
            "--c", "20", "--seed", "9", "--checkpoint-every", "3", "--no-plot", "--quiet"]
    ref = tmp_path / "ref.h5"
    subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", *args, "-o", str(ref)],
                   check=True, capture_output=True)
    killed = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-m", "quasistatic.cli", "sever", *args, "-o",
                             str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    n = 0
    while time.time() < deadline:
        time.sleep(0.05)
        try:
            n = read_run(killed)["n_checkpointed"]
        except Exception:
            continue
        if n >= 7:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    run = read_run(killed)  # readable after the kill
    assert run["status"] == "running" and run["n_checkpointed"] >= 7
    assert run["n_checkpointed"] < len(read_run(ref)["events"])
    subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", *args, "-o", str(killed),
                    "--resume"], check=True, capture_output=True)
    a, b = read_run(ref)["events"], read_run(killed)["events"]
    assert np.array_equal(a["severed"], b["severed"])
    for k in ("t", "z", "sigma_xy", "H_total", "nonaffinity"):  # bit for bit
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.parametrize("kw,name", [
    (dict(alpha0=0.0), "alpha0"), (dict(alpha0=-1.0), "alpha0"), (dict(c=float("nan")), "c"),
    (dict(c=float("inf")), "c"), (dict(z_min=4.0), "z_min"), (dict(W=7), "W"),
    (dict(kappa=-1.0), "kappa"), (dict(gamma=float("nan")), "gamma"), (dict(on_fail="x"), "on_fail"),
    (dict(event_ftol=-1e-4, record_dz=0.1), "event_ftol"), (dict(event_ftol=0.5, record_dz=0.1), "event_ftol"),
    (dict(event_ftol=float("nan"), record_dz=0.1), "event_ftol"),
])
def test_bad_input_fails_before_work(kw, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        sever(**dict(SMALL, **kw))


def test_unwritable_output_and_mismatched_resume(tmp_path):
    with pytest.raises(ValueError, match="^out: directory"):
        sever(**SMALL, out=tmp_path / "missing" / "run.h5")
    p = tmp_path / "run.h5"
    sever(**dict(SMALL, z_min=3.6), out=p)
    with pytest.raises(ValueError, match="resume: parameter gamma differs"):
        sever(**dict(SMALL, z_min=3.6, gamma=0.3), out=p, resume=True)
    with pytest.raises(ValueError, match="resume: .* does not exist"):
        sever(**SMALL, out=tmp_path / "nope.h5", resume=True)


def test_cli_sever_writes_record_and_figures(tmp_path):
    out = tmp_path / "demo.h5"
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", "--W", "8", "--z0",
                        "4.0", "--z-min", "3.0", "-o", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    figs = tmp_path / "demo_figs"
    assert (figs / "sigma_z_vs_t.png").stat().st_size > 1000
    assert (figs / "vs_z.png").stat().st_size > 1000
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", "--W", "8", "-o",
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "exists" in r.stderr
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", "--alpha0", "-1"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "alpha0 must be" in r.stderr
    # --event-ftol with c != 0: the default record schedule (up to 100 records) applies
    loose = tmp_path / "loose.h5"
    r = subprocess.run([sys.executable, "-m", "quasistatic.cli", "sever", "--W", "8", "--z0",
                        "4.0", "--z-min", "3.0", "--c", "-50", "--event-ftol", "2e-5",
                        "--no-plot", "-o", str(loose), "--quiet"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    run = read_run(loose)
    assert run["params"]["event_ftol"] == 2e-5 and run["params"]["record_dz"] > 0
    assert 0 < int(np.sum(run["events"]["relaxed"] == 1)) < len(run["events"])


def test_stop_conditions_sigma_tmax_events():
    r = sever(**SMALL, c=10.0, sigma_min=5e-3)
    assert r.stop_reason.startswith("sigma_xy below sigma_min")
    assert r.records["sigma_xy"][-1] < 5e-3 <= r.records["sigma_xy"][-2]
    r = sever(**SMALL, t_max=0.05)
    assert r.stop_reason.startswith("t >= t_max") and r.records["t"][-2] < 0.05 <= r.records["t"][-1]
    r = sever(**SMALL, max_events=5)
    assert r.stop_reason.startswith("max_events") and len(r.records) == 6
    assert r.records["relaxed"][-1] == 1  # the final record is always relaxed
