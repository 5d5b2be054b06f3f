"""Incremental shear: linear response against finite differences, schedule refinement."""
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.shear import differential_nonaffinity, linear_response, shear, strain_schedule
from quasistatic.transition import first_crossing


def _relaxed(net, gamma, x0):
    n = net.copy()
    n.x = x0.reshape(-1, 2).copy()
    n.set_gamma(gamma, affine=True)
    m = n.model()
    r = qs.relax(m, n.x.ravel(), ftol=1e-12)
    assert r.success, r.message
    return m, r.x


@pytest.mark.parametrize("z,kappa,gamma", [(3.6, 1e-3, 0.1), (4.5, 1e-2, 0.02), (3.3, 1e-4, 0.3)])
def test_linear_response_modulus_equals_fd_of_stress(z, kappa, gamma):
    net = qs.make_network(10, z, kappa=kappa, gamma=0.0, seed=2)
    m0, x0 = _relaxed(net, gamma, net.x.ravel())
    K, dxdg, info = linear_response(m0, x0)
    h = 1e-5 * max(gamma, 1e-2)
    net0 = net.copy()
    net0.x = x0.reshape(-1, 2)
    net0.gamma = gamma
    mp, xp = _relaxed(net0, gamma + h, x0)
    mm, xm = _relaxed(net0, gamma - h, x0)
    fd = (qs.stress_tensor(mp, xp)[0, 1] - qs.stress_tensor(mm, xm)[0, 1]) / (2 * h)
    assert K == pytest.approx(fd, rel=1e-4)
    # the same solve gives dx/dgamma: compare its nonaffine part with the FD of positions
    fd_dx = (xp - xm) / (2 * h)
    X = net.lattice.X
    dg_lr = differential_nonaffinity(m0, dxdg, X)
    dg_fd = differential_nonaffinity(m0, fd_dx, X)
    assert dg_lr == pytest.approx(dg_fd, rel=1e-3)


def test_stiffening_and_refinement_bracket_the_transition():
    net = qs.make_network(12, 3.3, kappa=1e-6, seed=4)
    base = strain_schedule(1e-2, 1.0, 5)
    res = shear(net, base, refine=True, refine_factor=3.0, max_refine=3)
    rec = res.records
    assert res.n_refined > 0 and len(rec) > len(base)
    assert np.all(np.diff(rec["gamma"]) > 0) and np.all(rec["converged"] == 1)
    # bending plateau at small strain, stretching-dominated stiff state at large strain
    assert rec["bend_fraction"][0] > 0.5 > rec["bend_fraction"][-1]
    assert rec["K"][-1] > 100 * rec["K"][0]
    gc = first_crossing(rec["gamma"], rec["bend_fraction"], 0.5, log=True)
    i = np.searchsorted(base, gc)
    inside = (rec["gamma"] > base[i - 1]) & (rec["gamma"] < base[i])
    assert inside.any()  # refined points were inserted in the base step holding gamma_c
    # K agrees with the finite difference of the recorded stress along the curve
    g, s = rec["gamma"], rec["sigma_xy"]
    fd = np.gradient(s, g)
    ok = rec["bend_fraction"] < 0.1
    assert np.allclose(rec["K"][ok][1:-1], fd[ok][1:-1], rtol=0.3)


def test_schedule_validation():
    with pytest.raises(ValueError, match="gamma_min"):
        strain_schedule(0.0, 1.0)
    with pytest.raises(ValueError, match="steps_per_decade"):
        strain_schedule(1e-3, 1.0, 0)
    g = strain_schedule(1e-3, 1.0, 10)
    assert g[0] == 1e-3 and g[-1] == pytest.approx(1.0) and len(g) == 31


def test_shear_protocol_in_a_sweep(tmp_path):
    from quasistatic.sweep import reduce_sweep, run_sweep

    spec = dict(protocol="shear", seed=1, n_seeds=2, grid=dict(W=8, z0=[3.6, 3.9], kappa=1e-4),
                options=dict(gamma_min=1e-2, steps_per_decade=3))
    rep = run_sweep(spec, tmp_path / "sw", workers=1, verbose=False)
    assert rep.ok and len(rep.executed) == 4
    again = run_sweep(spec, tmp_path / "sw", workers=1, verbose=False)
    assert len(again.executed) == 0 and len(again.skipped) == 4  # finished runs are kept
    s = reduce_sweep(tmp_path / "sw", bins=5)
    assert s["axis"] == "gamma" and s["K"]["mean"].shape[0] == 2
    # the denser network is the stiffer one at the largest strain
    assert np.nanmean(s["K"]["mean"][1, -2:]) > np.nanmean(s["K"]["mean"][0, -2:])


class _Killed(BaseException):
    """Not an Exception: the protocol's error path (``failed: ...``) is skipped, and the
    file stays as a SIGKILL leaves it (``running``)."""


def test_sweep_shear_run_resumes_an_unfinished_file(tmp_path, monkeypatch):
    """A sweep's shear run killed after two steps (the file as the protocol left it,
    ``running`` with the grid point's parameters) is resumed by the next run_sweep: the
    stored rows kept bit for bit, the rest as an uninterrupted sweep's to the force
    tolerance."""
    import quasistatic.shear as shear_mod
    from quasistatic.io import read_shear
    from quasistatic.sweep import load_sweep, run_status, run_sweep

    spec = dict(protocol="shear", seed=1, n_seeds=1, grid=dict(W=8, z0=3.9, kappa=1e-4),
                options=dict(gamma_min=1e-2, gamma_max=0.3, steps_per_decade=3))
    full = run_sweep(spec, tmp_path / "full", workers=1, verbose=False)
    run = load_sweep(spec).runs()[0]
    ref = read_shear(tmp_path / "full" / run.name)["records"]
    assert len(ref) >= 4
    path = tmp_path / "cut" / run.name
    path.parent.mkdir()
    seen, real = [], shear_mod.shear

    def die(row):
        seen.append(row)
        if len(seen) == 2:
            raise _Killed  # as a kill would: after the second step's checkpoint

    monkeypatch.setattr(shear_mod, "shear", lambda *a, **kw: real(*a, **kw, callback=die))
    with pytest.raises(_Killed):
        shear_mod.run_shear_protocol(run.params, path)
    monkeypatch.undo()
    assert run_status(path) == "running"
    kept = read_shear(path)["records"]
    assert len(kept) == 2 and full.ok
    rep = run_sweep(spec, tmp_path / "cut", workers=1, verbose=False)
    assert rep.ok and rep.resumed == [run.name] and rep.executed == [run.name]
    d = read_shear(path)
    assert d["params"]["status"] == "finished" and d["params"]["seed"] == run.seed
    rec = d["records"]
    assert len(rec) == len(ref) and np.array_equal(rec["gamma"], ref["gamma"])
    # the stored rows are not recomputed (their timings would differ)
    assert np.array_equal(rec["relax_time"][:2], kept["relax_time"])
    for k in ("sigma_xy", "H_total", "bend_fraction"):
        assert np.array_equal(rec[k][:2], kept[k]), k
        np.testing.assert_allclose(rec[k], ref[k], rtol=1e-7, atol=1e-12, err_msg=k)


def test_attrs_are_checked_before_any_work(tmp_path):
    from quasistatic.io import read_shear

    out = tmp_path / "s.h5"
    calls = []
    for attrs, msg in (({"status": "x"}, "'status' is written by the protocol itself"),
                       ({"ftol": 1e-8}, "ftol=1e-08 differs from the protocol's own"),
                       ({"kappa": 0.5}, "kappa=0.5 differs"),
                       ({"tag": [1, 2]}, "values str, bool, int or float"),
                       ("tag", "attrs must be a dict")):
        with pytest.raises(ValueError, match=msg):
            shear(_small(), [0.01, 0.02], out=str(out), attrs=attrs, callback=calls.append)
    from quasistatic.shear import deform

    with pytest.raises(ValueError, match="'mode' is written by the protocol itself"):
        deform(_small(), "pure", [0.01], out=str(out), attrs={"mode": "pure"},
               callback=calls.append)
    assert not calls and not out.exists()
    shear(_small(), [0.01, 0.02], out=str(out), attrs={"tag": "run-7", "kappa": 1e-3,
                                                        "ftol": 1e-10})
    p = read_shear(out)["params"]
    assert p["tag"] == "run-7" and p["status"] == "finished"


# ---------------------------------------------------------------------------------------
# the output file while the protocol runs: one writer, a checkpoint per step, signals
# ---------------------------------------------------------------------------------------
def _small(kappa=1e-3):
    return qs.make_network(8, 4.0, kappa=kappa, gamma=0.0, seed=3)


@pytest.mark.parametrize("mode", ["shear", "pure"])
def test_protocol_file_holds_every_accepted_step_while_it_runs(tmp_path, mode):
    from quasistatic.io import read_shear
    from quasistatic.shear import deform

    out = tmp_path / "s.h5"
    seen = []

    def cb(row):  # called after the step's checkpoint
        d = read_shear(out)
        seen.append((len(d["records"]), d["params"]["status"]))

    kw = dict(refine=False, callback=cb, out=str(out))
    res = (shear(_small(), [0.01, 0.02, 0.04], **kw) if mode == "shear"
           else deform(_small(), "pure", [0.01, 0.02, 0.04], **kw))
    assert seen == [(1, "running"), (2, "running"), (3, "running")]
    d = read_shear(out)
    assert d["params"]["status"] == "finished" and len(d["records"]) == 3
    for k in res.records.dtype.names:  # (NaN where a column does not apply to the mode)
        assert np.array_equal(d["records"][k], res.records[k],
                              equal_nan=res.records[k].dtype.kind == "f"), k
    assert not [f for f in tmp_path.iterdir() if f.name.endswith((".tmp", ".lock"))]


@pytest.mark.parametrize("mode", ["shear", "pure"])
def test_sigterm_stops_the_protocol_after_its_step_and_keeps_the_steps(tmp_path, mode):
    import os
    import signal

    from quasistatic.io import read_shear
    from quasistatic.shear import ProtocolInterrupted, deform

    out = tmp_path / "s.h5"
    before = signal.getsignal(signal.SIGTERM)

    def cb(row):
        if len(seen) == 1:  # during the second step's callback: as if a batch system stopped us
            os.kill(os.getpid(), signal.SIGTERM)
        seen.append(row)

    seen = []
    strains = [0.01, 0.02, 0.04, 0.08]
    with pytest.raises(ProtocolInterrupted) as e:
        if mode == "shear":
            shear(_small(), strains, refine=False, callback=cb, out=str(out))
        else:
            deform(_small(), "pure", strains, refine=False, callback=cb, out=str(out))
    assert (e.value.signal, e.value.strain, e.value.n_rows) == ("SIGTERM", 0.02, 2)
    assert isinstance(e.value, KeyboardInterrupt)
    d = read_shear(out)
    assert d["params"]["status"] == "interrupted: SIGTERM after strain 0.02"
    assert len(d["records"]) == 2 and len(seen) == 2
    # the steps kept are those of the uninterrupted protocol
    full = (shear(_small(), strains, refine=False) if mode == "shear"
            else deform(_small(), "pure", strains, refine=False))
    for k in ("sigma_xy", "H_total", "nonaffinity"):
        assert np.array_equal(d["records"][k], full.records[k][:2])
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored
    assert not [f for f in tmp_path.iterdir() if f.name.endswith((".tmp", ".lock"))]


def test_protocol_interrupted_pickles():
    import pickle

    from quasistatic.shear import ProtocolInterrupted

    e = pickle.loads(pickle.dumps(ProtocolInterrupted(15, 0.02, "s.h5", 2)))
    assert (e.signum, e.strain, e.path, e.n_rows) == (15, 0.02, "s.h5", 2)


def test_a_held_output_file_is_refused_before_any_work(tmp_path):
    from quasistatic.io import WriterLock

    out = tmp_path / "s.h5"
    calls = []
    with WriterLock(str(out)):
        with pytest.raises(ValueError, match="out: .* already being written"):
            shear(_small(), [0.01, 0.02], callback=calls.append, out=str(out))
    assert calls == [] and not out.exists()
    # and a bad path before any work too
    with pytest.raises(ValueError, match="out: directory"):
        shear(_small(), [0.01], callback=calls.append, out=str(tmp_path / "no" / "s.h5"))
    assert calls == []


def test_a_protocol_that_raises_keeps_its_steps_marked_failed(tmp_path):
    from quasistatic.io import read_shear

    out = tmp_path / "s.h5"

    def cb(row):  # stands for anything that raises during a step (a failed relaxation, I/O)
        if row["gamma"] >= 0.02:
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        shear(_small(), [0.01, 0.02, 0.04], refine=False, callback=cb, out=str(out))
    d = read_shear(out)
    assert d["params"]["status"] == "failed: RuntimeError: boom"
    assert list(d["records"]["gamma"]) == [0.01, 0.02]
    assert not [f for f in tmp_path.iterdir() if f.name.endswith((".tmp", ".lock"))]


@pytest.mark.parametrize("mode", ["shear", "pure", "uniaxial"])
def test_a_stopped_protocol_resumes_after_its_last_step(tmp_path, mode):
    """SIGTERM after the second strain, then the same call with resume=True: the rows kept
    are the file's, the rest agrees with an uninterrupted protocol to the force tolerance
    (the resumed step starts with a fresh solver state), and the file ends finished."""
    import os
    import signal

    from quasistatic.io import read_shear
    from quasistatic.shear import ProtocolInterrupted, deform

    def run(**kw):
        if mode == "shear":
            return shear(_small(), strains, refine=False, **kw)
        return deform(_small(), mode, strains, refine=False, **kw)

    def cb(row):
        if len(seen) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        seen.append(row)

    strains = [0.01, 0.02, 0.04, 0.08]
    out = tmp_path / "s.h5"
    seen = []
    with pytest.raises(ProtocolInterrupted):
        run(callback=cb, out=str(out))
    kept = read_shear(out)["records"]
    assert len(kept) == 2
    steps = []
    res = run(out=str(out), resume=True, callback=steps.append)
    at = "gamma" if mode == "shear" else "strain"
    assert [r[at] for r in steps] == [0.04, 0.08]  # only the steps after the stored ones
    d = read_shear(out)
    assert d["params"]["status"] == "finished" and len(d["records"]) == 4
    full = run()
    for k in ("sigma_xy", "H_total", "bend_fraction", "nonaffinity"):
        assert np.array_equal(d["records"][k][:2], kept[k]), k  # the stored rows, unchanged
        assert np.array_equal(res.records[k], d["records"][k]), k
        # a fresh solver state may end elsewhere within the force tolerance (1e-10)
        np.testing.assert_allclose(res.records[k], full.records[k], rtol=1e-7, atol=1e-12,
                                   err_msg=k)
    if mode == "uniaxial":  # the transverse stretch, relaxed at every strain
        np.testing.assert_allclose(res.records["F_yy"], full.records["F_yy"], rtol=1e-9)
    np.testing.assert_allclose(res.network.x, full.network.x, atol=1e-7)
    # a finished protocol is returned as it is, without new work
    again = run(out=str(out), resume=True, callback=steps.append)
    assert len(steps) == 2 and np.array_equal(again.records["H_total"], res.records["H_total"])


def test_resume_refuses_another_protocol_before_any_work(tmp_path):
    from quasistatic.shear import deform

    out = tmp_path / "s.h5"
    calls = []
    with pytest.raises(ValueError, match="resume=True needs out"):
        shear(_small(), [0.01, 0.02], resume=True, callback=calls.append)
    with pytest.raises(ValueError, match="does not exist"):
        shear(_small(), [0.01, 0.02], resume=True, out=str(out), callback=calls.append)
    shear(_small(), [0.01, 0.02, 0.04], refine=False, out=str(out))
    bad = [
        (lambda: shear(_small(), [0.01, 0.02, 0.04], refine=False, ftol=1e-9, out=str(out),
                       resume=True, callback=calls.append), "parameter ftol differs"),
        (lambda: shear(_small(), [0.01, 0.03, 0.04], refine=False, out=str(out), resume=True,
                       callback=calls.append), "not this schedule"),
        (lambda: shear(_small(), [0.01, 0.02, 0.04, 0.08], refine=False, out=str(out),
                       resume=True, callback=calls.append), "parameter gamma_max differs"),
        (lambda: deform(_small(), "pure", [0.01, 0.02, 0.04], refine=False, out=str(out),
                        resume=True, callback=calls.append), "mode 'shear', not this 'pure'"),
        (lambda: shear(qs.make_network(8, 3.6, kappa=1e-3, seed=5), [0.01, 0.02, 0.04],
                       refine=False, out=str(out), resume=True, callback=calls.append),
         "bonds differ"),
        (lambda: shear(_small(kappa=1e-2), [0.01, 0.02, 0.04], refine=False, out=str(out),
                       resume=True, callback=calls.append), "kappa differs"),
    ]
    for f, msg in bad:
        with pytest.raises(ValueError, match=msg):
            f()
    assert calls == []


def test_a_failed_step_leaves_the_last_accepted_state_and_resumes(tmp_path, monkeypatch):
    """A step that raises keeps the rows before it, with the network of the last accepted
    step (not the failed step's affinely sheared start); resume=True then completes it."""
    import quasistatic.solvers as solvers
    from quasistatic.io import open_h5, read_network, read_shear

    out = tmp_path / "s.h5"
    real, calls = solvers.relax, []

    def flaky(*a, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("disk on fire")
        return real(*a, **kw)

    monkeypatch.setattr(solvers, "relax", flaky)
    strains = [0.01, 0.02, 0.04, 0.08]
    with pytest.raises(RuntimeError, match="disk on fire"):
        shear(_small(), strains, refine=False, out=str(out))
    d = read_shear(out)
    assert d["params"]["status"].startswith("failed: RuntimeError") and len(d["records"]) == 2
    with open_h5(out, "out") as f:
        stored = read_network(f["network"])
    assert stored.gamma == d["records"]["gamma"][-1] == 0.02
    monkeypatch.setattr(solvers, "relax", real)
    res = shear(_small(), strains, refine=False, out=str(out), resume=True)
    full = shear(_small(), strains, refine=False)
    assert len(res.records) == 4
    np.testing.assert_allclose(res.records["sigma_xy"], full.records["sigma_xy"], rtol=1e-7)
