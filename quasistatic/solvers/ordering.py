"""Fill-reducing orderings of a sparse symmetric pattern, safe against SIGTERM during METIS.

METIS (its GKlib) installs a process-wide SIGTERM handler while it runs and longjmps out
of it to return an error.  A SIGTERM meant for a run's graceful stop is then swallowed, and
if the kernel hands it to another thread of the process (numpy's OpenBLAS threads, numba's
workers, a user's threads all qualify) the longjmp lands on the wrong stack: seen as a
deadlock in the test suite (session 18) and as uncaught errors when signals come in
quick succession.  So METIS never runs where a SIGTERM can reach GKlib's handler:

* when this is the only thread of the process that can take SIGTERM (read from
  ``/proc/self/task``), METIS runs here with SIGTERM blocked in this thread; a signal that
  arrives meanwhile waits, and is delivered to the handler in place before (Python's, or
  the default action) as soon as METIS has returned;
* otherwise METIS runs in a forked child that blocks SIGINT and SIGTERM, and the ordering
  comes back through a pipe.  A fork costs milliseconds against a severing run's
  ~30 orderings (one per sparsity pattern), and this process's own signals are handled
  as usual while it waits.

Where ``/proc`` or ``fork`` is missing (not Linux), METIS runs here as before, and a
SIGTERM it swallowed is sent again after the ordering.
"""
from __future__ import annotations

import os
import signal
import threading
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

try:  # nested-dissection orderings (METIS) for the compiled LDL^T
    import pymetis as _pymetis
except ImportError:  # pragma: no cover - pymetis is a dependency; AMD stays the fallback
    _pymetis = None

try:
    import qdldl as _qdldl
except ImportError:  # pragma: no cover - qdldl is a dependency
    _qdldl = None

_SIGTERM_BIT = 1 << (signal.SIGTERM - 1)
_CAN_GUARD = hasattr(os, "fork") and os.path.isdir("/proc/self/task")


def fill_ordering(A, ufactor=None) -> tuple[np.ndarray, str]:
    """A fill-reducing ordering of the symmetric CSR ``A``: ``(perm, name)``.

    Nested dissection (METIS through pymetis) when installed, else qdldl's AMD, else
    SuperLU's minimum degree on ``A^T + A``.  Measured on the W = 128 severing Hessian
    (n = 31k): nested dissection leaves 15 % less fill than AMD and makes the compiled
    factorisation 2.2x faster than with AMD (docs/performance.md).  Computed once per
    sparsity pattern (about 0.1 s at W = 64).  ``ufactor``: METIS's allowed imbalance of
    each bisection, in 1/1000 (None: METIS's default, 200 for nested dissection); a
    smaller one balances the two subtrees that two threads factorise (:mod:`.ldl`).
    ``perm[k]`` is the old index of new index k.
    """
    n = A.shape[0]
    if _pymetis is not None and n > 2:
        G = sp.csr_matrix((np.ones(A.nnz), A.indices.copy(), A.indptr.copy()), shape=A.shape)
        G.setdiag(0)
        G.eliminate_zeros()
        G.sort_indices()
        return np.asarray(metis_nd(G, ufactor), dtype=np.int64), "metis-nd"
    if _qdldl is not None:
        _, _, p = _qdldl.Solver(sp.triu(A, format="csc"), upper=True).factors()
        return np.asarray(p, dtype=np.int64), "amd"
    lu = sla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options=dict(SymmetricMode=True))
    return np.argsort(lu.perm_c).astype(np.int64), "mmd"


def metis_nd(G, ufactor=None) -> np.ndarray:
    """METIS's nested-dissection ordering of the graph ``G`` (CSR, no diagonal), where no
    SIGTERM can reach GKlib's handler (module docstring): here if no other thread of the
    process can take SIGTERM, else in a forked child."""
    if not _CAN_GUARD:
        return _metis_resending(G, ufactor)
    if sigterm_takers() == 0:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            return _metis_nd(G, ufactor)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    return _metis_forked(G, ufactor)


def sigterm_takers() -> int:
    """How many threads of this process other than the calling one can take a SIGTERM sent
    to the process (SIGTERM not in their blocked set, from ``/proc/self/task/*/status``).
    A thread that ends while it is read is not counted."""
    me = threading.get_native_id()
    n = 0
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == me:
            continue
        try:
            with open(f"/proc/self/task/{tid}/status") as f:
                blk = next(line for line in f if line.startswith("SigBlk:"))
        except (OSError, StopIteration):
            continue
        if not int(blk.split()[1], 16) & _SIGTERM_BIT:
            n += 1
    return n


def _metis_nd(G, ufactor):
    try:
        adj = _pymetis.CSRAdjacency(G.indptr.astype(np.int32), G.indices.astype(np.int32))
        opts = None
        if ufactor is not None:
            opts = _pymetis.Options()
            opts.ufactor = int(ufactor)
        perm, _ = _pymetis.nested_dissection(adjacency=adj, options=opts)
    except (AttributeError, TypeError):  # older pymetis: the C-like arguments
        perm, _ = _pymetis.nested_dissection(xadj=G.indptr, adjncy=G.indices)
    return perm


def _metis_forked(G, ufactor):
    n = G.shape[0]
    r, w = os.pipe()
    # the child is born with SIGINT and SIGTERM blocked (signals to the process group
    # leave it to finish); here they wait only for the fork itself
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    pid = -1
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns on fork with other threads alive: the child here only
            # runs METIS on arrays it already holds, writes to a pipe and leaves by os._exit
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    finally:
        if pid != 0:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if pid == 0:  # the child: never returns into the caller's code
        code = 1
        try:
            os.close(r)
            buf = memoryview(np.ascontiguousarray(_metis_nd(G, ufactor), dtype=np.int64)
                             .view(np.uint8))
            while len(buf):
                buf = buf[os.write(w, buf):]
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    chunks, status = [], None
    try:
        with os.fdopen(r, "rb") as f:  # reads to EOF; interrupted reads are retried (PEP 475)
            chunks.append(f.read())
        _, status = os.waitpid(pid, 0)
    finally:
        if status is None:  # this process is being stopped (KeyboardInterrupt, ...)
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass
    data = b"".join(chunks)
    if os.waitstatus_to_exitcode(status) != 0 or len(data) != 8 * n:
        raise RuntimeError(f"METIS's ordering in a child process failed (exit status "
                           f"{os.waitstatus_to_exitcode(status)}, {len(data)} of {8 * n} bytes)")
    return np.frombuffer(data, dtype=np.int64).copy()


def _metis_resending(G, ufactor):
    # Without /proc or fork: METIS here.  GKlib's longjmp out of its handler leaves SIGTERM
    # blocked in this thread (and in every process started from it), so unblock it; a METIS
    # error of its own repeats, so order again; then send the signal again, to the handler
    # back in place
    try:
        return _metis_nd(G, ufactor)
    except RuntimeError:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
        perm = _metis_nd(G, ufactor)
        os.kill(os.getpid(), signal.SIGTERM)
        return perm
