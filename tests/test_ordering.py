"""Fill-reducing orderings, and METIS kept off the path of SIGTERM (solvers/ordering.py).

GKlib's SIGTERM handler, installed while METIS runs, must never see a signal: a run's
graceful stop would lose it, and a handler run in another thread deadlocked the test suite
once.  The tests with real signals run in a subprocess with a timeout, so that a hang fails
instead of stopping the suite.
"""
import os
import signal
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
import scipy.sparse as sp

from quasistatic.solvers import ordering as od
from quasistatic.solvers import precond as pc

needs_guard = pytest.mark.skipif(not od._CAN_GUARD, reason="needs /proc/self/task and fork")


def _grid(n):
    """The pattern of a 2D n x n grid Laplacian (n^2 unknowns), for orderings."""
    e = np.ones(n)
    T = sp.diags([-e[:-1], 2 * e, -e[:-1]], [-1, 0, 1])
    return sp.csr_matrix(sp.kron(T, sp.eye(n)) + sp.kron(sp.eye(n), T))


def _graph(n):
    G = _grid(n)
    G.setdiag(0)
    G.eliminate_zeros()
    return G


def test_precond_exports_the_same_ordering():
    assert pc.fill_ordering is od.fill_ordering
    perm, name = pc.fill_ordering(_grid(9))
    assert name == "metis-nd" and sorted(perm) == list(range(81)) and perm.dtype == np.int64


@needs_guard
def test_the_forked_ordering_is_the_one_computed_here():
    G = _graph(40)
    here = np.asarray(od._metis_nd(G, None))
    assert np.array_equal(od._metis_forked(G, None), here)
    assert np.array_equal(od._metis_forked(G, 100), np.asarray(od._metis_nd(G, 100)))
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


@needs_guard
def test_sigterm_takers_counts_the_threads_that_do_not_block_it():
    base = od.sigterm_takers()
    go, done = threading.Event(), threading.Event()

    def blocking():
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        go.set()
        done.wait()

    t = threading.Thread(target=blocking, daemon=True)
    t.start()
    go.wait()
    assert od.sigterm_takers() == base  # it blocks SIGTERM: it cannot take one
    u = threading.Thread(target=done.wait, daemon=True)
    u.start()
    assert od.sigterm_takers() == base + 1
    done.set()
    t.join()
    u.join()


@needs_guard
def test_metis_runs_here_only_when_no_other_thread_can_take_sigterm(monkeypatch):
    G = _graph(12)
    calls = []
    real_forked = od._metis_forked
    monkeypatch.setattr(od, "_metis_forked", lambda *a: calls.append("fork") or real_forked(*a))
    real_nd = od._metis_nd

    def here(G, u):
        # the calling thread blocks SIGTERM while METIS runs (only when not forked)
        calls.append(signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, []))
        return real_nd(G, u)

    monkeypatch.setattr(od, "_metis_nd", here)
    monkeypatch.setattr(od, "sigterm_takers", lambda: 0)
    p0 = od.metis_nd(G)
    monkeypatch.setattr(od, "sigterm_takers", lambda: 2)
    p1 = od.metis_nd(G)
    assert calls == [True, "fork"]  # the child's own call is in its memory, not here
    assert np.array_equal(p0, p1)
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


@needs_guard
def test_a_child_that_fails_is_an_error(monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("METIS_ERROR")

    monkeypatch.setattr(od._pymetis, "nested_dissection", boom)
    with pytest.raises(RuntimeError, match="child process failed"):
        od._metis_forked(_graph(6), None)


def test_without_the_guard_a_swallowed_sigterm_is_sent_again(monkeypatch):
    # the fallback where /proc or fork is missing: METIS's error after a trapped SIGTERM
    # (SIGTERM left blocked) is answered by ordering again and re-sending the signal
    G = _graph(6)
    real = od._pymetis.nested_dissection
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
            raise RuntimeError("Caught an unknown exception!")
        return real(*a, **k)

    seen = []
    old = signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    try:
        monkeypatch.setattr(od._pymetis, "nested_dissection", flaky)
        perm = od._metis_resending(G, None)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert sorted(perm) == list(range(36)) and len(calls) == 2
    assert seen == [signal.SIGTERM]
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    monkeypatch.setattr(od._pymetis, "nested_dissection",
                        lambda *a, **k: (_ for _ in ()).throw(RuntimeError("METIS_ERROR")))
    with pytest.raises(RuntimeError, match="METIS_ERROR"):
        od._metis_resending(G, None)


_STORM = textwrap.dedent("""
    import os, signal, subprocess, sys, threading, time
    import numpy as np, scipy.sparse as sp
    from quasistatic.solvers import ordering as od, precond as pc
    e = np.ones(120)
    T = sp.diags([-e[:-1], 2 * e, -e[:-1]], [-1, 0, 1])
    A = sp.csr_matrix(sp.kron(T, sp.eye(120)) + sp.kron(sp.eye(120), T))
    if sys.argv[1] == "threads":
        threading.Thread(target=threading.Event().wait, daemon=True).start()
    takers = od.sigterm_takers()
    assert (takers > 0) == (sys.argv[1] == "threads"), takers
    seen = []
    signal.signal(signal.SIGTERM, lambda s, f: seen.append(s))
    killer = subprocess.Popen(["sh", "-c", "for i in $(seq 40); do sleep 0.03; "
                               f"kill -TERM {os.getpid()} 2>/dev/null || exit 0; done"])
    n = 0
    while killer.poll() is None:
        perm, name = pc.fill_ordering(A)
        assert name == "metis-nd" and np.array_equal(np.sort(perm), np.arange(A.shape[0]))
        n += 1
    time.sleep(0.1)
    blocked = signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    print(f"takers={takers} orderings={n} seen={len(seen)} blocked={blocked}")
""")


@needs_guard
@pytest.mark.parametrize("threads", ["threads", "alone"])
def test_orderings_under_a_storm_of_real_sigterms(threads):
    # 40 SIGTERMs from another process, 30 ms apart, while orderings run (most of the time
    # inside METIS): no error, no hang, Python's handler sees the signals, none left
    # blocked.  "threads": other threads can take SIGTERM (the fork path); "alone": this is
    # the only thread (OpenBLAS held to one), so METIS runs here with SIGTERM blocked.
    # Before the guard (session 18) this failed in a few seconds with METIS's uncaught
    # "Caught an unknown exception!" and death by SIGTERM, and once hung the suite.
    env = dict(os.environ)
    if threads == "alone":
        env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _STORM, threads], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    fields = dict(kv.split("=") for kv in out.stdout.split())
    assert int(fields["orderings"]) >= 2
    assert int(fields["seen"]) >= 1  # standard signals coalesce: not one per kill
    assert fields["blocked"] == "False"
