"""The sparse LDL^T factorisation behind the default preconditioner, for each backend.

Checked against dense linear algebra: the inertia against eigenvalues, solves against
residuals, the negative-curvature direction against its quadratic form; and that reusing
the symbolic part (qdldl's solver pool) never changes a factor that is still alive.
"""
import gc

import numpy as np
import pytest
import scipy.sparse as sp

from quasistatic.solvers import precond as pc
from quasistatic.solvers import relax

BACKENDS = pc.available_backends()


def sym_sparse(n, shift, seed, density=0.15):
    """A random sparse symmetric matrix (stored diagonal) with eigenvalues shifted by ``shift``."""
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=density, random_state=rng)
    A = (M + M.T).tocsr()
    A = A + sp.diags(np.full(n, shift))
    return sp.csr_matrix(A)


def test_fast_backends_are_installed_with_the_package():
    # numba, pymetis and qdldl are dependencies in pyproject.toml: the default backend must
    # be the compiled LDL^T with the nested-dissection ordering
    assert pc.default_backend() == "ldl"
    assert set(pc.available_backends()) == {"ldl", "qdldl", "superlu"}
    assert pc.fill_ordering(sym_sparse(30, 1.0, seed=1))[1] == "metis-nd"


@pytest.mark.parametrize("seed", [0, 1])
def test_ldl_matches_dense_factorisation(seed):
    A = sym_sparse(50, -0.05, seed=seed)
    F = pc.Factor(A, backend="ldl")
    ev = np.linalg.eigvalsh(A.toarray())
    assert F.n_neg == int(np.sum(ev < 0))
    # the pivots of B = A[perm][:, perm] = L D L^T: their product is det(A)
    assert np.isclose(np.sum(np.log(np.abs(F.d))), np.sum(np.log(np.abs(ev))), rtol=1e-10)
    b = np.random.default_rng(seed).standard_normal(50)
    np.testing.assert_allclose(F.solve(b), np.linalg.solve(A.toarray(), b), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shift", [3.0, 0.3, -0.2])
def test_inertia_and_solve_match_dense(backend, shift):
    A = sym_sparse(40, shift, seed=1)
    F = pc.Factor(A, backend=backend)
    ev = np.linalg.eigvalsh(A.toarray())
    assert F.symmetric
    assert F.n_neg == int(np.sum(ev < 0))
    assert F.positive_definite == bool(ev.min() > 0)
    b = np.random.default_rng(2).standard_normal(40)
    assert np.linalg.norm(A @ F.solve(b) - b) < 1e-9 * np.linalg.norm(b) * np.abs(ev).max() / np.abs(ev).min()


@pytest.mark.parametrize("backend", BACKENDS)
def test_negative_direction_has_the_pivot_curvature(backend):
    A = sym_sparse(40, -0.2, seed=3)
    F = pc.Factor(A, backend=backend)
    assert F.n_neg > 0
    w = F.negative_direction()
    # w^T A w = 1/D_kk for the most negative pivot
    assert np.isclose(w @ (A @ w), 1.0 / F.d.min(), rtol=1e-8)
    assert pc.Factor(sym_sparse(40, 5.0, seed=3), backend=backend).negative_direction() is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ldl_probe_is_exact_when_definite_and_stops_early_otherwise(seed):
    # positive definite: the probe factor is the full factor, bit for bit
    A = sym_sparse(60, 12.0, seed=seed)
    F, P = pc.Factor(A, backend="ldl"), pc.Factor(A, backend="ldl", probe=True)
    assert F.positive_definite and P.positive_definite and not P.partial
    assert np.array_equal(F.d, P.d)
    b = np.random.default_rng(seed).standard_normal(60)
    assert np.array_equal(F.solve(b), P.solve(b))
    # indefinite: stops at its first negative pivot; that pivot is the full factor's
    # first negative one, and its direction has curvature 1/D_k < 0
    A = sym_sparse(60, -0.05, seed=seed)
    F, P = pc.Factor(A, backend="ldl"), pc.Factor(A, backend="ldl", probe=True)
    assert F.n_neg > 0 and P.partial and not P.positive_definite and P.n_neg == 1
    k = P._ldl.k_stop
    assert k == int(np.flatnonzero(F.d < 0)[0])
    assert np.array_equal(P.d[:k + 1], F.d[:k + 1]) and np.all(np.isnan(P.d[k + 1:]))
    w = P.negative_direction()
    assert np.isclose(w @ (A @ w), 1.0 / P.d[k], rtol=1e-8) and 1.0 / P.d[k] < 0
    with pytest.raises(RuntimeError, match="probe"):
        P.solve(b)


def test_backends_agree_on_inertia_and_solution():
    if len(BACKENDS) < 2:
        pytest.skip("only one backend installed")
    A = sym_sparse(60, -0.1, seed=4)
    Fq, Fs = (pc.Factor(A, backend=b) for b in ("qdldl", "superlu"))
    assert Fq.n_neg == Fs.n_neg
    b = np.ones(60)
    assert np.allclose(Fq.solve(b), Fs.solve(b), rtol=1e-8, atol=1e-10)


def test_qdldl_pool_reuse_never_changes_a_live_factor():
    A1 = sym_sparse(50, 2.0, seed=5)
    A2 = A1.copy()
    A2.data = A2.data * 1.7  # same pattern, other values
    F1 = pc.Factor(A1, backend="qdldl")
    pool = F1.symbolic
    F2 = pc.Factor(A2, symbolic=pool, backend="qdldl")
    assert F2.symbolic is pool
    b = np.arange(50.0)
    assert np.linalg.norm(A1 @ F1.solve(b) - b) < 1e-10 * np.linalg.norm(b)
    assert np.linalg.norm(A2 @ F2.solve(b) - b) < 1e-10 * np.linalg.norm(b)
    solver1 = F1._solver
    del F1
    gc.collect()
    assert pool.spares == [solver1]
    A3 = A1.copy()
    A3.data = A3.data * 0.5
    F3 = pc.Factor(A3, symbolic=pool, backend="qdldl")
    assert F3._solver is solver1 and pool.spares == []
    assert np.linalg.norm(A3 @ F3.solve(b) - b) < 1e-10 * np.linalg.norm(b)
    assert np.linalg.norm(A2 @ F2.solve(b) - b) < 1e-10 * np.linalg.norm(b)
    # a pool of another pattern is not used
    F4 = pc.Factor(sym_sparse(50, 2.0, seed=6), symbolic=pool, backend="qdldl")
    assert F4.symbolic is not pool


def test_qdldl_zero_pivot_fails_cleanly():
    A = sp.csr_matrix((np.array([0.0, 1.0, 1.0, 0.0]), np.array([0, 1, 0, 1]),
                       np.array([0, 2, 4])), shape=(2, 2))
    F = pc.Factor(A, backend="qdldl")
    assert F.failed and F.n_neg is None and not F.positive_definite and not F.symmetric
    with pytest.raises(RuntimeError, match="zero pivot"):
        F.solve(np.ones(2))


def test_unknown_backend_is_rejected():
    with pytest.raises(ValueError, match="backend"):
        pc.Factor(sym_sparse(5, 1.0, 0), backend="mumps")


def test_relax_backends_reach_the_same_minimum():
    import quasistatic as q
    net = q.make_network(12, 3.3, kappa=1e-4, gamma=0.2, seed=7)
    m = net.model()
    r0 = relax(m, net.x.ravel())
    assert r0.success
    rng = np.random.default_rng(0)
    start = r0.x + 1e-4 * rng.standard_normal(r0.x.shape) * np.asarray(m.free)
    out = {p: relax(m, start, preconditioner=p) for p in ("qdldl", "superlu")}
    for p, r in out.items():
        assert r.success, (p, r.message)
    Eq, Es = out["qdldl"].energy, out["superlu"].energy
    assert abs(Eq - Es) <= 1e-10 * abs(Es)


