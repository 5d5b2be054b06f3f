"""Fast smoke versions of the validation scripts: they run, and their outputs have the
expected columns and finite values (the real runs are done on purpose, see docs)."""
import csv
import math
import json
import os
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "validation"))


@pytest.fixture(scope="module")
def feedback_smoke(tmp_path_factory):
    """One `feedback_shift.py --smoke` output directory, made once for the tests that only
    read it or copy it (the tests that write into it work on a copy)."""
    import feedback_shift

    out = tmp_path_factory.mktemp("feedback_smoke")
    assert feedback_shift.main(["--smoke", "--out", str(out), "--workers", "1"]) == 0
    return out


def test_phase_boundary_smoke(tmp_path):
    import phase_boundary

    assert phase_boundary.main(["--smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "phase_boundary_summary.csv")))
    assert {"W", "kappa", "z", "estimator", "gamma_c", "sem", "n"} <= set(rows[0])
    est = {r["estimator"] for r in rows}
    assert {"peak_dGamma", "crossover", "K_departure", "onset"} <= est
    # with bending, every estimator finds a finite transition strain at the denser network
    dense = [r for r in rows if float(r["kappa"]) > 0 and float(r["z"]) > 3.8]
    assert dense and all(np.isfinite(float(r["gamma_c"])) for r in dense)
    assert all(0 < float(r["gamma_c"]) < 2 for r in dense)
    js = json.load(open(tmp_path / "phase_boundary.json"))
    assert "z_c" in js and (tmp_path / "phase_boundary.png").stat().st_size > 1000
    # --append adds a size to the finished study and keeps the earlier samples
    n_before = len(list(csv.DictReader(open(tmp_path / "phase_boundary.csv"))))
    assert phase_boundary.main(["--out", str(tmp_path), "--workers", "1", "--W", "6",
                                "--z", "3.9", "--kappa", "1e-5", "--seeds", "1",
                                "--gamma-min", "1e-2", "--steps-per-decade", "4",
                                "--append"]) == 0
    samples = list(csv.DictReader(open(tmp_path / "phase_boundary.csv")))
    assert len(samples) == n_before + 1 and {r["W"] for r in samples} == {"6", "8"}
    assert any(k.startswith("W=6,") for k in json.load(open(tmp_path / "phase_boundary.json"))["z_c"])


def test_severing_vs_boundary_smoke(tmp_path):
    import severing_vs_boundary

    assert severing_vs_boundary.main(["--smoke", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "severing_vs_boundary.csv")))
    assert {"gamma", "kappa", "c", "stress_drop", "crossover", "peak_nonaffinity",
            "z_c_boundary", "unconverged_events"} <= set(rows[0])
    for r in rows:
        assert np.isfinite(float(r["crossover"])) and 2.5 < float(r["crossover"]) < 4.5
    assert (tmp_path / "severing_vs_boundary.png").stat().st_size > 1000
    # --append: another size is added, the rows of the earlier one are kept
    assert severing_vs_boundary.main(["--out", str(tmp_path), "--W", "6", "--W-feedback", "6",
                                      "--gamma", "0.2", "--kappa", "1e-4", "--c", "0",
                                      "--seeds", "1", "--z0", "4.2", "--z-min", "3.0",
                                      "--append"]) == 0
    rows2 = list(csv.DictReader(open(tmp_path / "severing_vs_boundary.csv")))
    assert {r["W"] for r in rows2} == {"6", "8"} and len(rows2) == len(rows) + 1


def test_paper_figures_smoke(tmp_path):
    import paper_figures

    assert paper_figures.main(["--smoke", "--out", str(tmp_path)]) == 0
    for f in ("fig3.png", "fig4.png", "fig5.png"):
        assert (tmp_path / f).stat().st_size > 5000


def test_bench_severing_per_event_table(tmp_path, capsys):
    import bench_severing

    out = tmp_path / "ev.csv"
    bench_severing.main(["--W", "8", "--c", "-50", "--per-event", str(out), "--by-z"])
    rows = list(csv.DictReader(open(out)))
    # one row per relaxed event (event 0, the cold start, excluded), each event once
    ev = [int(r["event"]) for r in rows]
    assert rows and ev == sorted(ev) and ev[0] >= 1 and len(set(ev)) == len(ev)
    assert all(int(r["calls"]) >= 1 and r["record"] == "1" for r in rows)  # c != 0: all relaxed
    z = np.array([float(r["z"]) for r in rows])
    assert np.all(np.isfinite(z)) and z[-1] < z[0]
    assert all(int(r["steps"]) >= 0 and float(r["cpu_s"]) >= 0 for r in rows)
    text = capsys.readouterr().out
    shares = [float(line.split()[4].rstrip("%")) for line in text.splitlines()
              if line.startswith("(") and "]" in line]
    assert shares and abs(sum(shares) - 100.0) < 0.5  # the bands cover every event here


def test_bench_severing_per_event_sums_the_calls_of_one_event():
    """A continuation retry makes two relax calls for one event: they are one event's cost."""
    import bench_severing

    rec = np.zeros(5, dtype=[("relaxed", "i8"), ("z", "f8"), ("sigma_xy", "f8"),
                             ("H_total", "f8")])
    rec["relaxed"], rec["z"] = [1, 1, 0, 1, 1], [3.6, 3.5, 3.4, 3.3, 3.2]
    # columns: wall, steps, factorisations, success, cpu, local steps, local fact., local wall
    warm = np.array([[0.1, 5, 2, 1, 0.1, 0, 0, 0],
                     [0.5, 1000, 40, 0, 0.4, 0, 0, 0],   # event 3 fails ...
                     [0.3, 60, 9, 1, 0.2, 0, 0, 0],      # ... and is retried
                     [0.2, 7, 3, 1, 0.2, 0, 0, 0]])
    r = dict(W=8, c=-50.0, local_first=0, event_ftol=0.0, _records=rec, _warm=warm,
             _events=np.array([1, 3, 3, 4]))
    rows = bench_severing.per_event_rows(r)
    assert [x["event"] for x in rows] == [1, 3, 4]
    assert [x["calls"] for x in rows] == [1, 2, 1]
    assert [x["steps"] for x in rows] == [5, 1060, 7]
    assert rows[1]["factorisations"] == 49 and abs(rows[1]["cpu_s"] - 0.6) < 1e-12
    assert [x["z"] for x in rows] == [3.5, 3.3, 3.2]


def test_bench_severing_runs_each_distinct_variant_once():
    import bench_severing

    def ran(c, ftols, checks):
        return [(f, e) for f in ftols for e in checks
                if bench_severing.runs_variant(c, f, e, ftols[0], checks[0])]

    # the exact run (event_ftol 0) once, whichever event_check and wherever 0 is listed
    assert ran(-50.0, [0.0, 2e-5], [1, 0]) == [(0.0, 1), (2e-5, 1), (2e-5, 0)]
    assert ran(-50.0, [2e-5, 0.0], [0, 1]) == [(2e-5, 0), (2e-5, 1), (0.0, 0)]
    assert ran(50.0, [2e-5], [1, 0]) == [(2e-5, 1), (2e-5, 0)]
    # c = 0: one run only
    assert ran(0.0, [2e-5, 0.0], [1, 0]) == [(2e-5, 1)]


@pytest.mark.parametrize("event_check", ["1", "0"])
def test_event_ftol_check_samples_the_rates_error(tmp_path, event_check):
    import event_ftol_check

    out = tmp_path / "err.csv"
    assert event_ftol_check.main(["--W", "16", "--c", "-50", "--sample-errors", "5",
                                  "--max-events", "40", "--event-check", event_check,
                                  "--csv", str(out)]) == 0
    rows = list(csv.DictReader(open(out)))
    assert rows and all(0 <= float(r["tv"]) <= 1 for r in rows)
    assert all(r["event_check"] == event_check for r in rows)
    # the loose states were relaxed further, so the comparison measured something
    assert all(float(r["max_c_dtau"]) >= 0 for r in rows)
    assert any(int(r["nit_on"]) > 0 for r in rows)


def test_threshold_fit_recovers_a_known_power_law():
    import phase_boundary

    zs = [3.0, 3.2, 3.4, 3.6, 3.8, 3.9]
    summary = [dict(W=32, kappa=0.0, estimator="onset", z=z, z_target=z,
                    gamma_c=0.4 * (3.95 - z) ** 1.2, sem=0.01 * 0.4 * (3.95 - z) ** 1.2)
               for z in zs]
    fit = phase_boundary.threshold_fit(summary)["W=32,kappa=0,onset"]
    assert fit["n"] == 5  # z >= 3.2 only
    assert abs(fit["z0"] - 3.95) < 1e-3 and abs(fit["b"] - 1.2) < 1e-2
    assert 0 < fit["z0_err"] < 0.05


def test_mode_boundary_and_mode_severing_smoke(tmp_path):
    import mode_boundary
    import mode_severing

    assert mode_boundary.main(["--smoke", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader(open(tmp_path / "mode_boundary_summary.csv")))
    assert {r["mode"] for r in rows} == {"bulk", "uniaxial"}
    dense = [r for r in rows if r["estimator"] == "crossover" and float(r["z"]) > 3.8]
    assert dense and all(0 < float(r["value"]) < 1 for r in dense)
    assert (tmp_path / "mode_boundary.png").stat().st_size > 1000
    assert mode_severing.main(["--smoke", "--out", str(tmp_path), "--boundary",
                               str(tmp_path / "mode_boundary_summary.csv")]) == 0
    js = json.load(open(tmp_path / "mode_severing.json"))
    assert [r["c"] for r in js["rows"]] == [0.0, -50.0, 50.0]
    assert all(np.isfinite(r["crossover"]) for r in js["rows"])
    assert (tmp_path / "mode_severing.png").stat().st_size > 1000


def test_feedback_shift_smoke(tmp_path_factory, feedback_smoke):
    """The smoke's tables (the module's one smoke output, copied: this test writes into it),
    resuming, redrawing, --prior, --first-seed and the paper's figures from its runs."""
    import shutil

    import feedback_shift
    import feedback_reduce as fr

    tmp_path = tmp_path_factory.mktemp("smoke") / "out"
    shutil.copytree(feedback_smoke, tmp_path)
    real = list(csv.DictReader(open(tmp_path / "feedback_shift_realizations.csv")))
    summ = list(csv.DictReader(open(tmp_path / "feedback_shift_summary.csv")))
    assert {"W", "gamma", "kappa", "c", "realization", "seed", "crossover", "stress_drop",
            "peak_nonaffinity", "stop_reason"} <= set(real[0])
    assert len(real) == 4 and len(summ) == 2
    # paired design: realization r has one seed at every c
    by = {(r["c"], r["realization"]): r for r in real}
    for k in ("0", "1"):
        assert by[("0.0", k)]["seed"] == by[("50.0", k)]["seed"]
    assert by[("0.0", "0")]["seed"] != by[("0.0", "1")]["seed"]
    # the paired shift is the mean of the per-realization differences
    s50 = next(s for s in summ if float(s["c"]) == 50)
    d = [float(by[("50.0", k)]["crossover"]) - float(by[("0.0", k)]["crossover"])
         for k in ("0", "1")]
    assert float(s50["crossover_shift"]) == pytest.approx(np.mean(d), abs=1e-12)
    assert float(s50["crossover_shift_sem"]) == pytest.approx(np.std(d, ddof=1) / np.sqrt(2))
    s0 = next(s for s in summ if float(s["c"]) == 0)
    assert float(s0["crossover_shift"]) == 0.0
    assert all(np.isfinite(float(r["crossover"])) for r in real)
    assert (tmp_path / "feedback_shift_crossover.png").stat().st_size > 5000
    # a second call runs nothing (resumable) and gives the same tables
    timings = open(tmp_path / "feedback_shift_timings.csv").read()
    assert feedback_shift.main(["--smoke", "--out", str(tmp_path), "--workers", "1"]) == 0
    assert open(tmp_path / "feedback_shift_timings.csv").read() == timings
    assert list(csv.DictReader(open(tmp_path / "feedback_shift_summary.csv"))) == summ
    # the figures can be redrawn from the summary alone
    fig = tmp_path / "figs"
    assert feedback_shift.main(["--plot-csv", str(tmp_path / "feedback_shift_summary.csv"),
                                "--out", str(fig)]) == 0
    assert (fig / "feedback_shift_stress_drop.png").stat().st_size > 5000
    # runs reduced once need not stay on disk: the realizations table alone (--prior), with
    # no runs, gives the same summary; a run on disk wins over its prior row
    prior = tmp_path / "prior.csv"
    prior.write_text((tmp_path / "feedback_shift_realizations.csv").read_text())
    alone = tmp_path / "alone"
    assert feedback_shift.main(["--reduce-only", "--runs", str(tmp_path / "none"),
                                "--out", str(alone), "--prior", str(prior)]) == 0
    assert list(csv.DictReader(open(alone / "feedback_shift_summary.csv"))) == summ
    # --first-seed: realization 1 alone, with the whole study's seed, and with realization 0
    # from a --prior table the same summary as the whole study
    only0 = tmp_path / "only0.csv"
    lines = (tmp_path / "feedback_shift_realizations.csv").read_text().splitlines()
    head = lines[0].split(",")
    ir = head.index("realization")
    only0.write_text("\n".join([lines[0]] + [ln for ln in lines[1:]
                                             if ln.split(",")[ir] == "0"]) + "\n")
    late = tmp_path / "late"
    assert feedback_shift.main(["--smoke", "--first-seed", "1", "--out", str(late),
                                "--workers", "1"]) == 0
    one = list(csv.DictReader(open(late / "feedback_shift_realizations.csv")))
    assert sorted((r["c"], r["realization"]) for r in one) == [("0.0", "1"), ("50.0", "1")]
    for r in one:
        assert r["seed"] == by[(r["c"], "1")]["seed"]
        assert r["crossover"] == by[(r["c"], "1")]["crossover"]  # bit for bit, one machine
    assert feedback_shift.main(["--reduce-only", "--runs", str(late / "feedback_runs"),
                                "--out", str(late / "red"), "--prior", str(only0)]) == 0
    assert list(csv.DictReader(open(late / "red" / "feedback_shift_summary.csv"))) == summ
    with pytest.raises(SystemExit):
        feedback_shift.main(["--smoke", "--first-seed", "2", "--out", str(late)])
    rows = fr.read_realizations_csv(str(prior))
    fake = [dict(r, crossover=r["crossover"] + 1.0) for r in rows]
    assert fr.merge_rows(rows, fake) == rows
    assert len(fr.merge_rows(rows[:1], fake)) == len(rows)
    with pytest.raises(SystemExit):
        feedback_shift.main(["--reduce-only", "--out", str(alone), "--prior",
                             str(tmp_path / "missing.csv")])
    # the paper's figures from the study's own runs (no new runs)
    import paper_figures

    pf = tmp_path / "paper"
    assert paper_figures.main(["--study", str(tmp_path / "feedback_runs"), "--W", "8",
                               "--out", str(pf)]) == 0
    for f in ("fig3.png", "fig4.png", "fig5.png"):
        assert (pf / f).stat().st_size > 5000
    with pytest.raises(SystemExit):
        paper_figures.main(["--study", str(tmp_path / "feedback_runs"), "--W", "16",
                            "--out", str(pf)])


def test_feedback_shift_stopped_by_a_signal_logs_its_time_and_exits_128_plus_signal(
        tmp_path, monkeypatch, capsys):
    import signal

    import feedback_shift
    from quasistatic.sweep import SweepInterrupted
    from quasistatic.sweep.execute import SweepReport

    def stopped(spec, out, **kw):
        raise SweepInterrupted(signal.SIGTERM, SweepReport(out=str(out), runs=["a", "b"],
                                                            executed=["a"], pending=["b"]))

    monkeypatch.setattr(feedback_shift, "run_sweep", stopped)
    assert feedback_shift.main(["--smoke", "--out", str(tmp_path)]) == 128 + signal.SIGTERM
    assert "stopped by SIGTERM" in capsys.readouterr().err
    rows = list(csv.DictReader(open(tmp_path / "feedback_shift_timings.csv")))
    assert len(rows) == 1 and rows[0]["executor"] == "local (stopped by SIGTERM)"
    assert rows[0]["n_runs"] == "2" and rows[0]["executed"] == "1"


def test_feedback_shift_pairing_removes_the_shared_scatter():
    """Synthetic z*: realization r has a network offset a_r shared by every c; the paired
    shift recovers the true shift with the scatter of the noise only, the unpaired one
    carries the offsets' scatter."""
    import feedback_reduce as fr

    rng = np.random.default_rng(3)
    a = rng.normal(0, 0.1, 6)      # network-to-network scatter of z*
    eps = rng.normal(0, 0.002, (2, 6))
    rows = []
    for j, (c, shift) in enumerate(((0.0, 0.0), (-50.0, -0.2))):
        for r in range(6):
            z = 3.5 + a[r] + shift + eps[j, r]
            rows.append(dict(W=32, gamma=0.2, kappa=1e-5, z0=3.9, c=c, seed=100 + r,
                             unconverged=0, crossover=z, stress_drop=z + 0.03,
                             peak_nonaffinity=math.nan))
    s = {x["c"]: x for x in fr.summarize(rows)}[-50.0]
    d = eps[1] - eps[0]
    assert s["crossover_shift"] == pytest.approx(-0.2 + d.mean(), abs=1e-12)
    assert s["crossover_shift_sem"] == pytest.approx(d.std(ddof=1) / np.sqrt(6))
    assert s["crossover_shift_sem"] < 0.01 < s["crossover_shift_unpaired_sem"]
    assert s["crossover_shift_n"] == 6
    # a realization missing at c = 0 is left out of the pairs, not of z*(c)
    s = {x["c"]: x for x in fr.summarize(rows[1:])}[-50.0]
    assert s["crossover_shift_n"] == 5 and s["crossover_n"] == 6
    assert np.isnan(s["peak_nonaffinity_shift"])


def test_critical_exponents_smoke(tmp_path):
    import critical_exponents
    import critical_exponents_analysis as cea

    assert critical_exponents.main(["--smoke", "--out", str(tmp_path)]) == 0
    rows = cea.load(str(tmp_path))
    assert len(rows) == 2
    for r in rows:
        assert 0.05 < r["gamma_c"] < 1.0
        # kappa = 0: rigid (K > 0) just above the onset, K grows with the strain on the whole
        K0 = np.asarray(r["kappa0"]["K"])
        assert np.all(K0 > 0) and K0[-1] > K0[0]
        for k in (1e-5, 1e-4):
            d = r[f"kappa={k:g}"]
            K = np.asarray(d["K"])
            # with bending: stiff everywhere, bending-dominated (K of order kappa) far below
            # gamma_c, stretching-dominated above (K of the kappa = 0 curve)
            assert np.all(K > 0) and K[0] < 100 * k and K[-1] > 0.5 * K0[-1]
    assert cea.main(["--out", str(tmp_path), "--boot", "3"]) == 0
    assert (tmp_path / "critical_exponents.png").stat().st_size > 5000
    res = json.load(open(tmp_path / "critical_exponents.json"))
    assert np.isfinite(res["f"][0]) and np.isfinite(res["phi_collapse"])


def test_collapse_recovers_known_exponents():
    """The collapse and slope estimators on synthetic data that obey the scaling form
    K = |dg|^f G(kappa/|dg|^phi) exactly, with G+(s) = 1 + s^(f/phi), G-(s) = s + s^(f/phi)."""
    import critical_exponents_analysis as cea

    f, phi = 0.8, 2.4
    dg = np.geomspace(1e-3, 0.2, 12)
    kappas = [1e-6, 1e-5, 1e-4, 1e-3]
    ens = {0.0: (dg, dg ** f)}
    for k in kappas:
        signed = np.concatenate([-dg[::-1], dg])
        a = np.abs(signed)
        s = k / a ** phi
        G = np.where(signed > 0, 1 + s ** (f / phi), s + s ** (f / phi))
        ens[k] = (signed, a ** f * G)
    assert abs(cea.slope(dg, dg ** f, 1e-2, 0.2) - f) < 1e-12
    assert cea.collapse_cost(ens, kappas, f, phi) < 1e-3
    p_best, _ = cea.best_phi(ens, kappas, f)
    assert abs(p_best - phi) < 0.05
    assert cea.collapse_cost(ens, kappas, f, phi + 0.5) > 10 * cea.collapse_cost(ens, kappas, f, phi)


def test_nonaffinity_definitions_smoke(tmp_path):
    import nonaffinity_definitions as nd

    assert nd.main(["--smoke", "--out", str(tmp_path)]) == 0
    run = json.load(open(tmp_path / "nonaffinity_definitions.json"))["runs"][0]
    c = run["curves"]
    # the replay rebuilds each record's topology from the run's severed/pruned lists and
    # re-relaxes: it must land on the run's own minima (stress and the package's Gamma)
    assert run["replay_max_rel_dev_sigma"] < 1e-4
    g_run, g_rep = np.asarray(c["Gamma_run"]), np.asarray(c["Gamma_mean"])
    ok = np.isfinite(g_run) & (np.asarray(c["sigma_run"]) > 1e-8)
    # Gamma also, except near the end, where the nearly floppy network's minimum is
    # degenerate in the zero-energy displacements (Gamma differs by ~1 %, sigma does not)
    close = np.isclose(g_rep[ok], g_run[ok], rtol=1e-4)
    assert ok.sum() > 3 and close.mean() > 0.8
    assert np.isfinite(run["loc"]["z_star_drop"])
    assert (tmp_path / "nonaffinity_definitions.png").stat().st_size > 5000


def test_bench_solve_variants_solve_the_same_system():
    # the supernodal variant claims the column solve's order of operations (bit for bit),
    # the split sums only round-off: both against the package's factor, and A x = b itself
    import bench_solve
    import quasistatic as q
    from quasistatic.solvers import ldl as L
    from quasistatic.solvers.assembly import HessianAssembler, add_diag
    from quasistatic.solvers.minimum import reduced_dofs
    from quasistatic.solvers.precond import fill_ordering

    net = q.make_network(12, 3.3, kappa=1e-3, gamma=0.1, seed=3)
    m = net.model()
    dofs, _ = reduced_dofs(m)
    A = add_diag(HessianAssembler(m, dofs)(m, net.x.ravel(), psd=True), 1e-6)
    s = L.Symbolic(A, fill_ordering(A)[0])
    F = L.LDL(A, s)
    sn, rp, rows, Li = bench_solve.supernodes(s)
    assert np.array_equal(Li, F.Li) and sn[0] == 0 and sn[-1] == s.n
    assert np.diff(sn).max() >= 2  # blocks exist, so the block path is exercised
    b = np.random.default_rng(1).standard_normal(s.n)
    ref = F.solve(b)
    assert np.linalg.norm(A @ ref - b) <= 1e-8 * np.linalg.norm(b)
    y = bench_solve._solve_supernodal(s.n, s.Lp, F.Lx, F.D, s.perm, sn, rp, rows, b,
                                      np.empty(s.n))
    assert np.array_equal(y, ref)
    y = bench_solve._solve_split_sums(s.n, s.Lp, F.Li, F.Lx, F.D, s.perm, b, np.empty(s.n))
    assert np.allclose(y, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())


def test_feedback_shift_comparisons_pair_points_that_differ_in_one_parameter():
    import feedback_reduce as fr

    def pt(W, k, c, d, e):
        return dict(W=W, gamma=0.2, kappa=k, c=c, crossover_shift=d, crossover_shift_sem=e,
                    crossover_shift_n=3)
    summ = [pt(32, 1e-5, 0.0, 0.0, 0.0), pt(32, 1e-5, 50.0, 0.10, 0.03),
            pt(32, 1e-4, 50.0, 0.14, 0.04), pt(64, 1e-5, 50.0, 0.13, 0.0),
            pt(64, 1e-4, -50.0, -0.2, 0.01)]  # no partner: left out
    rows = fr.comparisons(summ)
    by = {r["varied"]: r for r in rows}
    assert len(rows) == 2 and set(by) == {"kappa", "W"}
    k = by["kappa"]
    assert (k["W"], k["kappa"], k["to"]) == (32, 1e-5, 1e-4)
    assert k["difference"] == pytest.approx(0.04) and k["sem"] == pytest.approx(0.05)
    assert k["z"] == pytest.approx(0.8)
    w = by["W"]
    assert (w["W"], w["to"]) == (32, 64) and w["sem"] == pytest.approx(0.03)
    assert w["z"] == pytest.approx(1.0)
    md = fr.comparisons_markdown(rows)
    assert "kappa = 1e-05, W = 32 -> 64" in md and "| +0.8 |" in md


def test_step_budget_counts_the_steps_each_rule_would_save():
    # two relaxations (the cold start 0 is left out): the savings are counted by hand
    import step_budget as sb
    rows = [(0, 1, 1e-1, 5.0, 9.0)]  # cold start: ignored
    # relaxation 1: force falls below 1e-6 at its 2nd step, rises, ends at 1e-10;
    # E_end = 1: the remaining drop is 1e-3, 1e-5, 1e-7, 0 -> below 1e-6 |E_end| from step 3
    f1 = [1e-3, 1e-7, 1e-5, 1e-10]
    E1 = [1 + 1e-3, 1 + 1e-5, 1 + 1e-7, 1.0]
    rows += [(1, i + 1, f, E, 1.0) for i, (f, E) in enumerate(zip(f1, E1))]
    # relaxation 2: monotone, two steps
    rows += [(2, 1, 1e-5, 2.0 + 1e-2, 2.0), (2, 2, 1e-11, 2.0, 2.0)]
    out = {(r["rule"][:6], r["level"]): r for r in sb.budget(np.array(rows, float))}
    assert all(r["steps"] == 6 and r["cpu_s"] == 8.0 for r in out.values())
    # max|f| <= 1e-6: relaxation 1 stops after its 2nd step (2 saved), relaxation 2 at its last
    assert out[("max|f|", 1e-6)]["steps_saved"] == 2
    assert out[("max|f|", 1e-4)]["steps_saved"] == 2 + 1
    assert out[("max|f|", 1e-9)]["steps_saved"] == 0
    # oracle, r = 1e-6: relaxation 1 could stop after step 3 (1 saved); relaxation 2 only at the end
    assert out[("oracle", 1e-6)]["steps_saved"] == 1
    assert out[("oracle", 1e-4)]["steps_saved"] == 2
    assert out[("oracle", 1e-12)]["steps_saved"] == 0
    assert out[("oracle", 1e-4)]["cpu_saved"] == 2.0


def test_step_budget_smoke(capsys):
    import step_budget as sb
    sb.main(["--W", "8", "--c", "-50", "--max-events", "20"])
    text = capsys.readouterr().out
    assert "oracle" in text and "max|f| <= F" in text


def test_bench_alpha_reaches_the_solver_and_keeps_the_default_path():
    import bench_alpha as ba
    untouched = ba.run(8, -50, 30, None)
    default = ba.run(8, -50, 30, ba.DEFAULT_ALPHA)
    tight = ba.run(8, -50, 30, 0.1)
    # the explicit default is the solver's own path, step for step
    assert (default["steps"], default["setups"]) == (untouched["steps"], untouched["setups"])
    assert default["events"] == untouched["events"] == 30
    # a much tighter threshold shortens the accepted steps: more of them
    assert tight["steps"] > default["steps"]


def test_bench_alpha_varies_the_pcg_cap(capsys):
    import bench_alpha as ba
    untouched = ba.run(8, -50, 30, None)
    assert ba.OPTIONS["cg_refactor"] == 0  # the default: refactorise every LM step
    default = ba.run(8, -50, 30, ba.OPTIONS["cg_refactor"], option="cg_refactor")
    stale = ba.run(8, -50, 30, 8, option="cg_refactor")
    # the explicit default cap is the solver's own path; cap 8 reuses stale factors
    assert (default["steps"], default["setups"]) == (untouched["steps"], untouched["setups"])
    assert np.array_equal([default["crossover"], default["drop"]],
                          [untouched["crossover"], untouched["drop"]], equal_nan=True)
    assert stale["setups"] < default["setups"]
    ba.main(["--W", "8", "--max-events", "5", "--cg-refactor", "8"])
    assert "ratios against cg_refactor = 0" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        ba.main(["--cg-refactor", "-1"])
    assert "--cg-refactor must be in [0, 1000]" in capsys.readouterr().err


def test_bench_alpha_smoke_and_bad_input(capsys):
    import bench_alpha as ba
    ba.main(["--W", "8", "--max-events", "10", "--alpha", "1.0"])
    out = capsys.readouterr().out
    assert "ratios against alpha = 0.75" in out
    # each run is printed as it ends, the reference first
    done = [ln.split(":")[1].strip() for ln in out.splitlines() if ln.startswith("done: ")]
    assert done == ["alpha = 0.75", "alpha = 1"]
    lines = [ln.split() for ln in out.splitlines() if ln.strip().startswith(("0.75", "1 "))]
    assert [ln[0] for ln in lines] == ["0.75", "1"] and lines[0][-4:-2] == ["1.000", "1.000"]
    # the last two columns are the z* estimates (nan where a 10-event run reached none)
    assert all(np.isnan(float(v)) or 2.0 < float(v) < 4.5 for ln in lines for v in ln[-2:])
    with pytest.raises(SystemExit):
        ba.main(["--alpha", "0"])
    assert "--alpha must be in (0, 10]" in capsys.readouterr().err


def test_feedback_shift_size_trend_counts_the_pairs_by_hand():
    import feedback_reduce as fr

    def row(c, a, b, se, est="crossover", varied="W", n_b=3):
        # the combined s.e. split equally between the sizes
        return dict(estimator=est, varied=varied, W=32, to=64, c=c, shift_a=a, shift_b=b,
                    n_a=6, n_b=n_b, difference=b - a, sem=se, sem_a=se / 2 ** 0.5,
                    sem_b=se / 2 ** 0.5, z=(b - a) / se if se > 0 else math.nan)
    rows = [row(-50, -0.20, -0.10, 0.05),   # shrinks: z = +2, sign(c) z = -2
            row(50, 0.10, 0.16, 0.03),      # grows: z = +2, sign(c) z = +2
            row(20, 0.05, 0.02, 0.03),      # shrinks: z = -1, sign(c) z = -1
            row(-20, -0.02, -0.01, 0.0),    # no error (one realization): left out
            row(-20, -0.02, -0.01, 0.01, n_b=2),  # two realizations: left out
            row(50, 0.1, 0.2, 0.05, varied="kappa"),  # not a W pair
            row(50, 0.1, 0.4, 0.1, est="stress_drop")]
    t = {x["estimator"]: x for x in fr.size_trend(rows)}
    c = t["crossover"]
    assert (c["n"], c["larger"]) == (3, 1)
    assert c["chi2"] == pytest.approx(4 + 4 + 1)
    assert c["mean_zs"] == pytest.approx(-1 / 3) and c["mean_zs_sem"] == pytest.approx(3 ** -0.5)
    from scipy import stats
    assert c["p"] == pytest.approx(stats.chi2.sf(9.0, 3))
    s = t["stress_drop"]
    assert (s["n"], s["larger"], s["mean_zs"]) == (1, 1, pytest.approx(3.0))
    # t tails: equal s.e. from 6 and 3 pairs give Welch dof (2 v)^2 / (v^2/5 + v^2/2) = 40/7;
    # |z| = 2 under t(40/7) is as likely as |z'| = 1.67 under the normal, so chi^2 drops
    dof = 4 / (1 / 5 + 1 / 2)
    z2 = stats.norm.isf(stats.t.sf(2.0, dof))
    z1 = stats.norm.isf(stats.t.sf(1.0, dof))
    assert 1.6 < z2 < 1.75 and z1 < 1.0
    assert c["chi2_t"] == pytest.approx(2 * z2 ** 2 + z1 ** 2)
    assert c["mean_zt"] == pytest.approx((-z2 + z2 - z1) / 3)
    assert c["p_t"] == pytest.approx(stats.chi2.sf(c["chi2_t"], 3)) and c["p_t"] > c["p"]
    assert c["p_larger"] == pytest.approx(1.0)  # 1 of 3: P(<= 1) + P(>= 2) = 1/2 + 1/2
    md = fr.trend_markdown(fr.size_trend(rows))
    assert "| crossover | 32 -> 64 | 3 | 9.0" in md and "1 of 3 (p = 1)" in md


def test_feedback_shift_kappa_trend_keeps_the_sizes_apart():
    import feedback_reduce as fr

    def row(W, c, a, b, se, varied="kappa"):
        return dict(estimator="crossover", varied=varied, W=W, kappa=1e-5,
                    to=1e-4 if varied == "kappa" else 2 * W, c=c, shift_a=a, shift_b=b,
                    n_a=4, n_b=3, difference=b - a, sem=se, sem_a=se / 2 ** 0.5,
                    sem_b=se / 2 ** 0.5, z=(b - a) / se)
    rows = [row(32, -50, -0.30, -0.36, 0.03),   # larger at kappa = 1e-4: sign(c) z = +2
            row(32, 50, 0.20, 0.17, 0.03),      # smaller: sign(c) z = -1
            row(64, -50, -0.25, -0.26, 0.01),   # larger: +1
            row(32, 50, 0.1, 0.5, 0.1, varied="W")]  # a W pair: not in the kappa trend
    t = fr.kappa_trend(rows)
    assert [(x["W"], x["kappa"], x["to"], x["n"], x["larger"]) for x in t] == \
        [(32, 1e-5, 1e-4, 2, 1), (64, 1e-5, 1e-4, 1, 1)]
    assert t[0]["chi2"] == pytest.approx(4 + 1) and t[0]["mean_zs"] == pytest.approx(0.5)
    assert t[1]["mean_zs"] == pytest.approx(1.0) and all(x["varied"] == "kappa" for x in t)
    assert [x["n"] for x in fr.size_trend(rows)] == [1]
    md = fr.trend_markdown(t)
    assert "| kappa |" in md and "| crossover | 1e-05 -> 0.0001 at W = 32 | 2 | 5.0" in md
    with pytest.raises(ValueError, match="varied must be 'W' or 'kappa'"):
        fr.trend(rows, "gamma")


def test_factor_structure_smoke_and_bad_input(capsys):
    import factor_structure as fs

    r = fs.structure(8, repeat=1)
    assert 1.0 >= r["share"][8] >= r["share"][32] >= r["share"][64] >= 0.0
    assert r["madds"] > 0 and r["t"] > 0 and 1 <= r["widest"] <= r["n"]
    assert fs.main(["--W", "8", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    assert "dense Cholesky" in out and "bound" in out
    with pytest.raises(SystemExit):
        fs.main(["--W", "2"])


def test_feedback_shift_grid_table_places_each_point_in_its_cell():
    import feedback_reduce as fr

    def pt(W, kappa, gamma, c, v, e, n):
        return dict(W=W, kappa=kappa, gamma=gamma, c=c, crossover_shift=v,
                    crossover_shift_sem=e, crossover_shift_n=n)

    summ = [pt(64, 1e-5, 0.2, 0.0, 0.0, 0.0, 4), pt(64, 1e-5, 0.2, -50.0, -0.245, 0.014, 4),
            pt(64, 1e-5, 0.2, 20.0, 0.025, 0.008, 5), pt(64, 1e-4, 0.05, 20.0, 0.011, 0.012, 5),
            pt(64, 1e-4, 0.05, -50.0, -0.031, 0.008, 16), pt(64, 1e-4, 0.2, -50.0, -0.03, 0.01, 4),
            pt(32, 1e-5, 0.2, 50.0, math.nan, math.nan, 0)]
    md = fr.shift_grid_markdown(summ)
    t64 = md.split("W = 64:")[1]
    rows = {tuple(c.strip() for c in ln.strip("|").split("|")[:2]):
            [c.strip() for c in ln.strip("|").split("|")[2:]]
            for ln in t64.splitlines() if ln.startswith("| ") and "gamma" not in ln
            and "---" not in ln}
    head = next(ln for ln in t64.splitlines() if ln.startswith("| kappa"))
    assert head == "| kappa | gamma | c = -50 | c = +20 |"  # c = 0 has no column
    # bold: t test at 5 % on n - 1 dof (3.13 s.e. resolves on 5 pairs, crit 2.78; 3.0 does
    # not on 4, crit 3.18; 3.9 does on 16, crit 2.13)
    assert rows[("1e-05", "0.2")] == ["**-0.245 ± 0.014 (4)**", "**+0.025 ± 0.008 (5)**"]
    assert rows[("0.0001", "0.05")] == ["**-0.031 ± 0.008 (16)**", "+0.011 ± 0.012 (5)"]
    assert rows[("0.0001", "0.2")] == ["-0.030 ± 0.010 (4)", "-"]  # no c = +20 point there
    assert "W = 32:" in md and "| 1e-05 | 0.2 | - |" in md  # a point without a shift


def test_feedback_shift_z0_scan_slopes_and_main_start():
    """A synthetic z0 scan: the shift grows linearly with the start, z*(0) does not; the
    slopes, the chi^2 of z*(0) and the choice of one start per point are checked by hand."""
    import feedback_reduce as fr

    def pt(z0, c, z, e, d, de, n=6):
        return dict(W=32, gamma=0.2, kappa=1e-5, z0=z0, c=c, n=6, crossover=z, crossover_sem=e,
                    crossover_n=n, crossover_shift=d, crossover_shift_sem=de,
                    crossover_shift_n=n if c else 0)
    z0s = [3.8, 3.9, 4.2, 4.6]
    z_ref = [3.50, 3.48, 3.53, 3.49]          # c = 0: flat, scattered by 0.02
    d50 = [0.05 + 0.25 * (z - 3.8) for z in z0s]  # c = +50: slope 0.25 exactly
    summ = ([pt(z, 0.0, zr, 0.02, 0.0, 0.0) for z, zr in zip(z0s, z_ref)]
            + [pt(z, 50.0, zr + d, 0.02, d, 0.01) for z, zr, d in zip(z0s, z_ref, d50)])
    summ.append(dict(summ[0], gamma=0.1, z0=4.1))  # another strain, one start only
    # c = -50 at z0 = 5.0: five of six runs stopped at z_min before crossing (censored);
    # the other points lie on a line of slope -0.5
    summ += [pt(z, -50.0, zr - 0.5 * (z - 3.8), 0.02, -0.5 * (z - 3.8), 0.01)
             for z, zr in zip(z0s, z_ref)]
    summ.append(pt(5.0, -50.0, 3.3, math.nan, -0.2, math.nan, n=1))
    scan = {r["c"]: r for r in fr.z0_scan(summ)}
    assert scan[-50.0]["slope"] == pytest.approx(-0.5, abs=1e-12)
    assert scan[-50.0]["z0s"] == z0s  # the censored start left out
    del scan[-50.0]
    assert set(scan) == {0.0, 50.0}  # the single-start strain has no scan row
    assert scan[50.0]["slope"] == pytest.approx(0.25, abs=1e-12)
    x = np.array(z0s)
    assert scan[50.0]["slope_sem"] == pytest.approx(0.01 / np.sqrt(np.sum((x - x.mean()) ** 2)))
    zr = np.array(z_ref)
    assert scan[0.0]["chi2"] == pytest.approx(np.sum((zr - zr.mean()) ** 2) / 0.02 ** 2)
    assert scan[0.0]["dof"] == 3
    b = np.polyfit(x, zr, 1)[0]  # equal weights: the ordinary slope
    assert scan[0.0]["slope"] == pytest.approx(b)
    # one start per point for the grid: the window's z0 (3.9 at gamma = 0.2), and the only
    # one at gamma = 0.1
    main = fr.main_z0(summ)
    assert sorted((s["gamma"], s["z0"], s["c"]) for s in main) == [
        (0.1, 4.1, 0.0), (0.2, 3.9, -50.0), (0.2, 3.9, 0.0), (0.2, 3.9, 50.0)]
    md = fr.z0_markdown(summ)
    assert "| 4.6 | 3.490 ± 0.020 (6) | **-0.400 ± 0.010 (6)** | **+0.250 ± 0.010 (6)** |" in md
    assert "c = +50: dΔz*/dz0 = +0.250 ± " in md
    assert "| 5 | - | -0.200 (1); 5 of 6 runs stopped before it | - |" in md
    # consecutive starts: the synthetic line's slope on each, its error the two s.e. added
    # in quadrature over the step
    loc = scan[50.0]["local"]
    assert [a for a, _, _ in loc] == [(3.8, 3.9), (3.9, 4.2), (4.2, 4.6)]
    assert all(b == pytest.approx(0.25, abs=1e-9) for _, b, _ in loc)
    assert loc[1][2] == pytest.approx(np.hypot(0.01, 0.01) / 0.3)
    assert "between consecutive starts +0.25 ± 0.14 (3.8-3.9), +0.25 ± 0.05 (3.9-4.2)" in md
    # a start of 6 begins where the lattice with its fiber cuts only is (what make_network
    # builds for z0 = 6): the slopes are taken against that, so a point on the line there
    # keeps them exact
    from quasistatic.network import make_network

    top_z = make_network(32, 6.0, kappa=1e-5, seed=3).z
    assert fr.start_z(32, 6.0) == pytest.approx(top_z, abs=1e-12) and top_z < 6
    assert fr.start_z(32, 4.6) == 4.6
    d = 0.05 + 0.25 * (top_z - 3.8)
    top = [pt(6.0, 0.0, 3.50, 0.02, 0.0, 0.0), pt(6.0, 50.0, 3.50 + d, 0.02, d, 0.01)]
    scan6 = {r["c"]: r for r in fr.z0_scan(summ + top)}
    assert scan6[50.0]["slope"] == pytest.approx(0.25, abs=1e-12)
    assert scan6[50.0]["z0s"][-1] == pytest.approx(top_z, abs=1e-12)
    assert f"| 6 (starts at {top_z:.3f}) |" in fr.z0_markdown(summ + top)
    assert fr.z0_markdown(main) == "" and fr.z0_scan(main) == []


def test_feedback_shift_fixed_starts_table_and_figure(tmp_path):
    """The shift against strain at fixed starts: only starts run at two or more strains,
    a row per (start, c) and a column per strain, censored cells marked, the figure drawn."""
    import feedback_plots as fp
    import feedback_reduce as fr

    def pt(g, z0, c, d, n_est=6):
        z = 3.7 - g + d
        return dict(W=32, gamma=g, kappa=1e-5, z0=z0, c=c, n=6, crossover=z,
                    crossover_sem=0.02, crossover_n=n_est, crossover_shift=d,
                    crossover_shift_sem=0.01 if n_est > 1 else math.nan,
                    crossover_shift_n=n_est if c else 0)
    summ = [pt(0.05, 4.2, 0.0, 0.0), pt(0.05, 4.2, 50.0, 0.04)]  # 4.2 at one strain only
    for g in (0.1, 0.2):
        for z0 in (5.0, 6.0):
            summ += [pt(g, z0, 0.0, 0.0), pt(g, z0, 50.0, g * z0)]
    summ += [pt(0.3, 6.0, 0.0, 0.0), pt(0.3, 6.0, 50.0, 1.8)]
    summ.append(pt(0.2, 5.0, -50.0, -0.2, n_est=1))  # five of six runs censored
    fs = fr.fixed_starts(summ)
    assert sorted(fs) == [(32, 1e-5, 5.0), (32, 1e-5, 6.0)]
    assert sorted(fs[(32, 1e-5, 6.0)]) == [0.1, 0.2, 0.3]
    md = fr.fixed_start_markdown(summ)
    assert "| z0 | c | gamma = 0.1 | gamma = 0.2 | gamma = 0.3 |" in md
    assert "| 5 | +50 | **+0.500 ± 0.010 (6)** | **+1.000 ± 0.010 (6)** |  |" in md
    assert "| 5 | -50 |  | -0.200 (1); 5 of 6 runs censored |  |" in md
    assert "| 5 | +0 | z* = 3.600 ± 0.020 (6) | z* = 3.500 ± 0.020 (6) |  |" in md
    top = fr.start_z(32, 6.0)
    assert f"| 6 (starts at {top:.3f}) | +50 | **+0.600 ± 0.010 (6)** | " in md
    assert "gamma = 0.05" not in md
    assert fr.fixed_start_markdown(summ[:2]) == "" and fp.plot_fixed_starts(summ[:2], tmp_path) == []
    (path,) = fp.plot_fixed_starts(summ, str(tmp_path))
    assert os.path.getsize(path) > 5000


def test_feedback_shift_head_start_ratio(tmp_path):
    """A = Delta z* / (gamma h) with h = start - z*(0): shifts built as A gamma h give A back,
    its error the relative errors in quadrature; a start of 6 measured from where that
    lattice starts; points of a (W, kappa) without a z0 scan stay out of the table."""
    import feedback_plots as fp
    import feedback_reduce as fr

    def pt(W, g, z0, c, z, e, d, de, n_est=6):
        return dict(W=W, gamma=g, kappa=1e-5, z0=z0, c=c, n=6, crossover=z, crossover_sem=e,
                    crossover_n=n_est, crossover_shift=d, crossover_shift_sem=de,
                    crossover_shift_n=n_est if c else 0)
    summ = []
    for g, z_ref in ((0.1, 3.7), (0.2, 3.5)):
        for z0 in (4.0, 5.0, 6.0):
            h = fr.start_z(32, z0) - z_ref
            summ += [pt(32, g, z0, 0.0, z_ref, 0.02, 0.0, 0.0),
                     pt(32, g, z0, 50.0, z_ref + 2 * g * h, 0.02, 2 * g * h, 0.01)]
    summ.append(pt(32, 0.2, 5.0, -50.0, 3.0, 0.02, -0.5, 0.02, n_est=4))  # censored
    summ += [pt(64, 0.2, 3.9, 0.0, 3.5, 0.01, 0.0, 0.0), pt(64, 0.2, 3.9, 50.0, 3.6, 0.01, 0.1, 0.01)]
    rows = fr.head_start(summ)
    mine = [r for r in rows if r["W"] == 32 and r["c"] == 50.0]
    assert len(mine) == 6 and all(r["A"] == pytest.approx(2.0, rel=1e-12) for r in mine)
    r = next(r for r in mine if r["gamma"] == 0.1 and r["z0"] == 6.0)
    h = fr.start_z(32, 6.0) - 3.7
    assert r["h"] == pytest.approx(h) and r["h_sem"] == 0.02
    assert r["A_sem"] == pytest.approx(2.0 * np.hypot(0.01 / (0.2 * h), 0.02 / h))
    cen = next(r for r in rows if r["c"] == -50.0)
    assert cen["censored"] and cen["A"] == pytest.approx(-0.5 / (0.2 * 1.5))
    md = fr.head_start_markdown(summ)
    assert "W = 64" not in md  # one start there: no scan
    assert "| +50 | 0.2 | 4 | 0.500 ± 0.020 | +0.200 ± 0.010 (6) | +2.00 ± 0.13 |" in md
    assert "| -50 | 0.2 | 5 | 1.500 ± 0.020 | -0.500 ± 0.020 (4); censored | -1.67 ± 0.07 |" in md
    (path,) = fp.plot_head_start(summ, str(tmp_path))
    assert os.path.getsize(path) > 5000
    assert fp.plot_head_start(summ[-2:], str(tmp_path)) == [] and fr.head_start_markdown(summ[-2:]) == ""


def test_feedback_shift_z0_scan_smoke_and_bad_input(tmp_path):
    import feedback_shift

    with pytest.raises(SystemExit, match="2"):
        feedback_shift.main(["--smoke", "--z0", "3.0", "--out", str(tmp_path)])
    assert not (tmp_path / "feedback_runs").exists()  # refused before any work
    assert feedback_shift.main(["--smoke", "--z0", "4.4", "4.8", "--out", str(tmp_path),
                                "--workers", "1"]) == 0
    summ = list(csv.DictReader(open(tmp_path / "feedback_shift_summary.csv")))
    assert sorted({s["z0"] for s in summ}) == ["4.4", "4.8"] and len(summ) == 4
    tables = (tmp_path / "feedback_shift_tables.md").read_text()
    assert "The shift against the start z0 (crossover), W = 8" in tables
    assert "| W | kappa | gamma | z0 | c |" in tables  # the per-point table names z0
    assert (tmp_path / "feedback_shift_z0_crossover.png").stat().st_size > 5000


def test_feedback_shift_z_min_own_block_and_the_lower_floor_wins(tmp_path, feedback_smoke):
    """A floor other than the window's runs in a block directory of its own; a run found in
    two blocks is reduced from the one with the lower floor, which is the same run carried
    further (its events up to the higher floor's stop are those of the other, bit for bit);
    a floor at or above a start is refused before any work."""
    import shutil

    import feedback_shift
    from quasistatic.io import read_run

    for bad in (["--z-min", "-1"], ["--z-min", "4.4", "--z0", "4.4"]):
        with pytest.raises(SystemExit, match="2"):
            feedback_shift.main(["--smoke", *bad, "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad" / "feedback_runs").exists()
    out = tmp_path / "out"
    shutil.copytree(feedback_smoke, out)  # the smoke's runs with its floor z_min = 3.0
    assert feedback_shift.main(["--smoke", "--z-min", "3.6", "--out", str(out),
                                "--workers", "1"]) == 0
    runs = out / "feedback_runs"
    dirs = sorted(d.name for d in runs.iterdir())
    assert len(dirs) == 2 and dirs[1].endswith("_zmin=3.6"), dirs
    real = list(csv.DictReader(open(out / "feedback_shift_realizations.csv")))
    assert {r["z_min"] for r in real} == {"3.0"} and len(real) == 4  # the lower floor's
    high = sorted((runs / dirs[1]).glob("*.h5"))
    assert len(high) == 4
    for h in high:
        eh = read_run(h)["events"]
        el = read_run(runs / dirs[0] / h.name)["events"]  # the same run, floor 3.0
        assert el["z"][-1] < eh["z"][-1] <= 3.6
        for col in ("z", "t", "sigma_xy"):
            np.testing.assert_array_equal(eh[col], el[col][: len(eh)])


def test_replay_history_rebuilds_every_record_and_refuses_another_seed(tmp_path,
                                                                       feedback_smoke):
    """The replayed topologies give the run's own crossover from its records (the rebuilt z is
    checked at every record), the cold relaxations a finite one; a file whose seed does not
    make its starting network is refused."""
    import shutil

    import h5py

    import replay_history

    real = list(csv.DictReader(open(feedback_smoke / "feedback_shift_realizations.csv")))
    for r in real[::2]:  # one run per c (realization 0 at c = 0 and 50): half the relaxations
        out = replay_history.replay(feedback_smoke / "feedback_runs" / r["file"], 0.0, 6.0)
        assert out["warm"] == float(r["crossover"])
        assert np.isfinite(out["cold"]) and out["records"] > 10
    f = feedback_smoke / "feedback_runs" / real[0]["file"]
    bad = tmp_path / "bad.h5"
    shutil.copy(f, bad)
    with h5py.File(bad, "r+") as h:
        h.attrs["seed"] = int(h.attrs["seed"]) + 1
    with pytest.raises(ValueError, match="not the run's"):
        replay_history.replay(bad, 0.0, 6.0)
    with pytest.raises(SystemExit):
        replay_history.main([str(f), "--z-range", "3.5", "3.0"])


def test_cracks_rayleigh_p_has_its_nominal_false_alarm_rate():
    """Zar's p for Rayleigh's test against a Monte Carlo of uniform angles: the fraction of
    samples with p below 0.05 and 0.01 is the level (n = 30 and 200 cuts); no band, p near 1;
    one line, p vanishing."""
    from cracks import rayleigh_p

    rng = np.random.default_rng(3)
    for n in (30, 200):
        th = rng.uniform(0, 2 * np.pi, size=(20000, n))
        R = np.abs(np.exp(1j * th).mean(axis=1))
        p = np.array([rayleigh_p(n, r) for r in R])
        for level in (0.05, 0.01):
            frac = np.mean(p < level)
            # binomial s.e. of the fraction at 20000 samples: 0.0015 (0.05), 0.0007 (0.01)
            assert abs(frac - level) < 4 * math.sqrt(level * (1 - level) / 20000), (n, level)
    assert rayleigh_p(200, 0.0) == 1.0
    assert rayleigh_p(200, 0.9) < 1e-60
    assert math.isnan(rayleigh_p(1, 0.5))


def test_cracks_midpoints_and_band_test_on_the_lattice():
    """Every lattice bond's midpoint lies half a bond from both its ends (minimal image) and
    inside the reference box; all bonds together have no band (R = 0 on both axes, the
    lattice's symmetry); the bonds of two adjacent rows are a band on y (R near 1, p
    vanishing); a random tenth of the bonds is not one."""
    from cracks import band_test, cut_midpoints

    from quasistatic.lattice import triangular_lattice

    lat = triangular_lattice(16)
    box = lat.box(0.0)
    L = np.array([box.Lx, box.Ly])
    every = np.arange(lat.n_bonds)
    mid = cut_midpoints(lat, every)
    assert np.all((mid >= 0) & (mid < L))
    for end in (lat.bonds[:, 0], lat.bonds[:, 1]):
        d = mid - lat.X[end]
        d -= np.round(d / L) * L
        np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 0.5, atol=1e-12)
    whole = band_test(lat, every)
    assert whole["R_y"] < 1e-12 and whole["R_x"] < 1e-12 and whole["p"] == 1.0
    row = box.Ly / 16
    band = every[(mid[:, 1] > 5 * row - 1e-9) & (mid[:, 1] < 6.5 * row)]
    t = band_test(lat, band)
    assert t["axis"] == "y" and t["R"] > 0.95 and t["p"] < 1e-30
    assert 5 * row <= t["centre"] <= 6.5 * row
    rnd = np.random.default_rng(0).choice(lat.n_bonds, size=lat.n_bonds // 10, replace=False)
    assert band_test(lat, rnd)["p"] > 1e-3


def test_cracks_reads_the_smoke_runs_and_pools_them(tmp_path, feedback_smoke, capsys):
    """On the feedback smoke's run files: one row per run with the cuts before its stress
    drop (never more than the run's severing events), the run's own transition, a pooled
    line per point; a path that is no run file or directory is refused by name."""
    import cracks

    from quasistatic.io import read_run

    out = tmp_path / "cracks.csv"
    assert cracks.main([str(feedback_smoke / "feedback_runs"), "--csv", str(out)]) == 0
    rows = list(csv.DictReader(open(out)))
    files = sorted((feedback_smoke / "feedback_runs").rglob("*.h5"))
    assert len(rows) == len(files) > 0
    real = {os.path.basename(r["file"]): r
            for r in csv.DictReader(open(feedback_smoke / "feedback_shift_realizations.csv"))}
    for r in rows:
        ev = read_run(next(f for f in files if f.name == r["file"]))["events"]
        assert 0 < int(r["n_cuts"]) <= int(np.sum(ev["severed"] >= 0))
        assert 0 <= float(r["R"]) <= 1 and 0 <= float(r["p"]) <= 1
        assert float(r["crossover"]) == pytest.approx(float(real[r["file"]]["crossover"]))
    text = capsys.readouterr().out
    assert "pooled on the y axis" in text
    pooled = cracks.pooled([{**r, **{k: float(r[k]) for k in ("W", "gamma", "kappa", "c", "z0",
                                                              "R_y", "R_x")},
                             "n_cuts": int(r["n_cuts"]), "localised": r["localised"] == "True"}
                            for r in rows])
    assert sum(g["K"] for g in pooled) == len(rows)
    assert all(0 <= g["p_pooled"] <= 1 for g in pooled)
    # one window over the whole run: every cut, the same R_y as the band test of all cuts;
    # windows of 0.1 split the same cuts (those of windows with one cut are left out)
    from quasistatic.lattice import triangular_lattice

    for f in files[:2]:
        ev = read_run(f)["events"]
        cuts = ev["severed"][ev["severed"] >= 0]
        (w,) = cracks.band_profile(f, dz=10.0)
        assert w["n"] == len(cuts) and w["sigma"] == pytest.approx(1.0, rel=0.5)
        lat = triangular_lattice(int(read_run(f)["params"]["W"]))
        assert w["R_y"] == pytest.approx(cracks.band_test(lat, cuts)["R_y"], abs=1e-14)
        fine = cracks.band_profile(f, dz=0.1)
        n_windows = math.ceil((6.0 - ev["z"].min()) / 0.1) + 1
        assert len(cuts) - n_windows <= sum(x["n"] for x in fine) <= len(cuts)
        assert all(a["z_hi"] > b["z_hi"] for a, b in zip(fine, fine[1:]))
    with pytest.raises(ValueError, match="dz must be > 0"):
        cracks.band_profile(files[0], dz=0.0)
    assert cracks.main([str(files[0]), "--profile", "0.5"]) == 0
    assert "by window of z" in capsys.readouterr().out
    # the same runs under two directories count once
    import shutil

    shutil.copytree(feedback_smoke / "feedback_runs", tmp_path / "again")
    assert cracks.main([str(feedback_smoke / "feedback_runs"), str(tmp_path / "again"),
                        "--csv", str(tmp_path / "twice.csv")]) == 0
    assert len(list(csv.DictReader(open(tmp_path / "twice.csv")))) == len(files)
    assert "hold a run found in another too" in capsys.readouterr().err
    for bad, name in (([str(tmp_path / "nothing_here")], "paths"),
                      ([str(files[0]), "--profile", "-1"], "--profile must be > 0")):
        with pytest.raises(SystemExit, match="2"):
            cracks.main(bad)
        assert name in capsys.readouterr().err
