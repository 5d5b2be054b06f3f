"""Two threads for the factorisations (``quasistatic.solvers.set_threads``): the split
LDL^T (two subtrees at the same time, then the dense separator) against dense linear algebra
and against the serial factor, its probe's determinism, and relaxations and severing runs
with it.  ``MIN_SPLIT`` is lowered so that the small networks of the test suite are split.
"""
import numpy as np
import pytest

import quasistatic as qs
from quasistatic.records import TIMING_COLUMNS
from quasistatic.solvers import ldl, relax, set_threads, using_threads
from quasistatic.solvers.assembly import HessianAssembler, add_diag
from quasistatic.solvers.minimum import curvature_shift, reduced_dofs
from quasistatic.solvers.precond import Factor, fill_ordering


@pytest.fixture
def small_split(monkeypatch):
    monkeypatch.setattr(ldl, "MIN_SPLIT", 50)


def hessian(W=12, shift=0.0, perturb=0.0, seed=1):
    """The reduced Hessian of a W x W network at a perturbed affine state (``perturb`` > 0:
    indefinite), or its positive semidefinite part at the affine state (``perturb = 0``),
    plus half the minimum check's shift and ``shift`` times the identity."""
    net = qs.make_network(W, 3.4, kappa=1e-3, gamma=0.2, seed=seed)
    m = net.model()
    x = net.x.ravel() + perturb * np.random.default_rng(seed).standard_normal(net.x.size)
    dofs, _ = reduced_dofs(m)
    A = HessianAssembler(m, dofs)(m, x, psd=not perturb)
    tau, _ = curvature_shift(A, 1e-10)
    A = add_diag(A, 0.5 * tau + shift).tocsr()
    return A


def split_symbolic(A):
    sym = ldl.Symbolic(A, fill_ordering(A)[0], threads=2)
    nA, s0 = sym.split
    assert 0 < nA < s0 < sym.n  # two subtrees and a separator, none empty
    return sym


def dense_L(F):
    """L (unit lower triangular) of a complete split factor, assembled densely."""
    s = F.sym
    nA, s0 = s.split
    L = np.eye(s.n)
    for j in range(s0):
        rows = F.Li[s.Lp[j]:s.Lp[j + 1]]
        L[rows, j] = F.Lx[s.Lp[j]:s.Lp[j + 1]]
    m = s.n - s0
    L[s0:, s0:] += np.tril(F._LT.T, -1)
    return L


@pytest.mark.parametrize("perturb", [0.0, 0.3])
def test_split_factor_reproduces_the_matrix_and_its_inertia(small_split, perturb):
    A = hessian(perturb=perturb, shift=-0.05 if perturb else 0.0)
    sym = split_symbolic(A)
    F = ldl.LDL(A, sym)
    B = A.toarray()[np.ix_(sym.perm, sym.perm)]
    L = dense_L(F)
    np.testing.assert_allclose(L @ np.diag(F.D) @ L.T, B, atol=1e-11 * np.abs(B).max())
    ev = np.linalg.eigvalsh(A.toarray())
    assert F.n_neg == int(np.sum(ev < 0))
    assert (F.n_neg > 0) == bool(perturb)  # both cases are covered
    b = np.random.default_rng(3).standard_normal(A.shape[0])
    x = F.solve(b)
    np.testing.assert_allclose(x, np.linalg.solve(A.toarray(), b), rtol=1e-8,
                               atol=1e-10 * np.abs(x).max())
    # the serial factor of the same ordering: the same pivots up to rounding
    serial = ldl.LDL(A, ldl.Symbolic(A, sym.perm))
    assert serial.n_neg == F.n_neg
    np.testing.assert_allclose(np.sort(F.D), np.sort(serial.D), rtol=1e-9,
                               atol=1e-12 * np.abs(F.D).max())


def test_unit_solve_in_each_part_and_negative_direction(small_split):
    A = hessian(perturb=0.3, shift=-0.05)
    sym = split_symbolic(A)
    F = ldl.LDL(A, sym)
    L = dense_L(F)
    nA, s0 = sym.split
    for k in (nA // 2, (nA + s0) // 2, s0 + (sym.n - s0) // 2, sym.n - 1):
        e = np.zeros(sym.n)
        e[k] = 1.0
        np.testing.assert_allclose(F.unit_solve(k), np.linalg.solve(L.T, e), atol=1e-9)
    w = F.negative_direction()
    assert np.isclose(w @ (A @ w), 1.0 / F.D.min(), rtol=1e-8)


def test_split_probe_is_exact_when_definite_and_deterministic_when_not(small_split):
    A = hessian(shift=0.0)
    sym = split_symbolic(A)
    F, P = ldl.LDL(A, sym), ldl.LDL(A, sym, probe=True)
    assert F.n_neg == 0 and not P.partial
    assert np.array_equal(F.D, P.D)
    b = np.random.default_rng(0).standard_normal(A.shape[0])
    assert np.array_equal(F.solve(b), P.solve(b))

    A = hessian(perturb=0.3, shift=-0.05)
    sym = split_symbolic(A)
    probes = [ldl.LDL(A, sym, probe=True) for _ in range(6)]
    assert all(p.partial and p.n_neg >= 1 for p in probes)
    assert len({p.k_stop for p in probes}) == 1  # the same pivot whatever the timing
    w = [p.negative_direction() for p in probes]
    assert all(np.array_equal(w[0], v) for v in w[1:])
    assert w[0] @ (A @ w[0]) < 0
    with pytest.raises(RuntimeError, match="cannot solve"):
        probes[0].solve(b)


def test_factor_picks_the_split_with_threads_and_not_below_min_split(monkeypatch):
    A = hessian()
    monkeypatch.setattr(ldl, "MIN_SPLIT", 50)
    with using_threads(2):
        F2 = Factor(A, backend="ldl")
    F1 = Factor(A, backend="ldl", symbolic=F2.symbolic)  # threads=1 again: not reused
    assert F2.symbolic.split is not None and F1.symbolic.split is None
    monkeypatch.setattr(ldl, "MIN_SPLIT", A.shape[0] + 1)
    with using_threads(2):
        assert Factor(A, backend="ldl").symbolic.split is None


def test_threads_setting_is_checked_and_restored():
    assert ldl.get_threads() == 1
    with pytest.raises(ValueError, match="threads must be 1 or 2"):
        set_threads(3)
    with using_threads(2):
        assert ldl.get_threads() == 2
    assert ldl.get_threads() == 1
    with pytest.raises(ValueError, match=r"threads must be an integer \[1, 2\]"):
        qs.SeverParams(threads=4).validate()


def test_relax_with_two_threads_reaches_the_same_minimum(small_split, monkeypatch):
    net = qs.make_network(16, 3.4, kappa=1e-4, gamma=0.2, seed=2)
    m = net.model()
    calls = []
    orig = ldl.LDL._numeric_split

    def spy(self, *a):
        calls.append(1)
        return orig(self, *a)

    monkeypatch.setattr(ldl.LDL, "_numeric_split", spy)
    r1 = relax(m, net.x.ravel())
    assert not calls
    with using_threads(2):
        r2 = relax(m, net.x.ravel())
    assert calls  # the split factorisation was used
    assert r1.success and r2.success
    assert np.max(np.abs(m.gradient(r2.x))) <= 1e-10
    assert abs(r2.energy - r1.energy) <= 1e-10 * abs(r1.energy)


def test_sever_with_two_threads_is_reproducible_and_records_it(small_split, tmp_path):
    kw = dict(W=12, z0=3.6, gamma=0.2, kappa=1e-4, c=-20.0, max_events=12, seed=3,
              threads=2)
    a = qs.sever(**kw, out=tmp_path / "a.h5", progress=False)
    b = qs.sever(**kw, out=tmp_path / "b.h5", progress=False)
    for k in a.records.dtype.names:  # bit for bit, whatever the threads' timing
        if k not in TIMING_COLUMNS:
            x, y = a.records[k], b.records[k]
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), k
    assert qs.read_run(tmp_path / "a.h5")["params"]["threads"] == 2
    assert ldl.get_threads() == 1  # restored after the run
    with pytest.raises(ValueError, match="threads differs"):
        qs.sever(out=tmp_path / "a.h5", resume=True, threads=1, max_events=20,
                 progress=False)


@pytest.mark.parametrize("command", ["relax", "shear", "sever"])
def test_cli_refuses_other_thread_counts_before_any_work(command, tmp_path, capsys):
    from quasistatic.cli import main

    out = tmp_path / "x.h5"
    assert main([command, "--W", "8", "--threads", "3", "-o", str(out)]) == 2
    assert "threads must be 1 or 2, got threads=3" in capsys.readouterr().err
    assert not out.exists()
