r"""Incremental (quasi-static) simple shear and the linear-response shear modulus.

Protocol (:func:`shear`): a network at fixed topology is taken through a strain schedule
(log-spaced from ``gamma_min``, refined where the modulus changes fast); each step is
warm-started from the previous minimum plus the affine increment ``dgamma*Y*ex``, relaxed,
and recorded.

Differential modulus from linear response at a minimum ``x*(gamma)``::

    K = d sigma_xy / d gamma = (1/A) [ d2H/dgamma2 - Xi^T H^{-1} Xi ],   Xi = d(grad)/dgamma

with the derivatives taken at fixed node positions (only the image shifts move) and ``H``
restricted to the free DOFs with the two translations pinned.  The same solve gives the
nonaffine response ``dx/dgamma = -H^{-1} Xi``, whose non-affine part defines the
differential nonaffinity ``Gamma_diff = <|dx/dgamma - Y ex - <.>|^2>``.
"""
from __future__ import annotations

import math
import os
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .network import Network, check_params
from .stress import observables

SHEAR_FIELDS = [
    ("gamma", "f8"), ("sigma_xx", "f8"), ("sigma_xy", "f8"), ("sigma_yx", "f8"),
    ("sigma_yy", "f8"), ("K", "f8"), ("H_stretch", "f8"), ("H_bend", "f8"),
    ("H_total", "f8"), ("bend_fraction", "f8"), ("nonaffinity", "f8"),
    ("diff_nonaffinity", "f8"), ("fmax", "f8"), ("converged", "i1"), ("nit", "i8"),
    ("lr_cg_iters", "i8"), ("relax_time", "f8"), ("z", "f8"),
]
SHEAR_DTYPE = np.dtype(SHEAR_FIELDS)
#: units and meaning of every column (written with the records; docs/io.md)
SHEAR_COLUMNS = {
    "gamma": ("1", "applied simple shear strain"),
    "sigma_xx": ("mu/l0", "stress tensor xx at the minimum"),
    "sigma_xy": ("mu/l0", "shear stress at the minimum"),
    "sigma_yx": ("mu/l0", "stress tensor yx at the minimum"),
    "sigma_yy": ("mu/l0", "stress tensor yy at the minimum"),
    "K": ("mu/l0", "differential shear modulus d sigma_xy / d gamma (linear response)"),
    "H_stretch": ("mu*l0", "stretching energy"),
    "H_bend": ("mu*l0", "bending energy"),
    "H_total": ("mu*l0", "total energy"),
    "bend_fraction": ("1", "H_bend / H_total"),
    "nonaffinity": ("1", "nonaffinity Gamma"),
    "diff_nonaffinity": ("1", "differential nonaffinity dGamma"),
    "fmax": ("mu", "largest force component left by the relaxation"),
    "converged": ("1", "1 if the relaxation reached a minimum"),
    "nit": ("1", "solver iterations"),
    "lr_cg_iters": ("1", "CG iterations of the linear response"),
    "relax_time": ("s", "wall time of the relaxation"),
    "z": ("1", "connectivity"),
}


def linear_response(model, x, *, rtol=1e-10, maxiter=50):
    """Differential shear modulus and nonaffine velocity at a minimum ``x``.

    Returns ``(K, dxdg, info)``: ``K`` (units mu/l0), ``dxdg`` the flat (2N,) derivative
    of the equilibrium positions with respect to gamma (zero on frozen DOFs), and ``info``
    with the CG iterations of the refinement.  The solve is PCG on the reduced exact
    Hessian preconditioned by its sparse factorisation (:class:`solvers.precond.Factor`);
    a tiny shift (1e-13 of the spectral bound) regularises exact floppy zero modes.
    """
    from .solvers.minimum import reduced_dofs
    from .solvers.precond import Factor

    A_area = model.box.area
    d2 = model.d2H_dgamma2(x)
    Xi = model.mixed_gradient_gamma(x)
    dofs, _ = reduced_dofs(model)
    dxdg = np.zeros(model.n_dof)
    if len(dofs) == 0:
        return d2 / A_area, dxdg, dict(cg_iters=0)
    H = model.hessian(x, pad_frozen=False).tocsr()[dofs][:, dofs]
    scale = abs(H).sum(axis=1).max()
    Hs = (H + 1e-13 * scale * sp.eye(len(dofs), format="csr")).tocsc()
    F = Factor(Hs)
    b = Xi[dofs]
    u0 = F.solve(b)
    it = [0]

    def cb(_):
        it[0] += 1

    M = sla.LinearOperator(H.shape, matvec=F.solve)
    u, flag = sla.cg(H, b, x0=u0, rtol=rtol, maxiter=maxiter, M=M, callback=cb)
    if not np.all(np.isfinite(u)):
        raise FloatingPointError("linear_response: non-finite solution (singular Hessian?)")
    dxdg[dofs] = -u
    K = (d2 - b @ u) / A_area
    return float(K), dxdg, dict(cg_iters=it[0], cg_flag=int(flag))


def differential_nonaffinity(model, dxdg, X) -> float:
    """``<|dx/dgamma - Y ex - mean|^2>`` over used nodes (dimensionless)."""
    v = dxdg.reshape(-1, 2).copy()
    v[:, 0] -= X[:, 1]
    v = v[model.used]
    v -= v.mean(axis=0)
    return float(np.mean(np.einsum("ij,ij->i", v, v)))


def strain_schedule(gamma_min=1e-3, gamma_max=1.0, steps_per_decade=10) -> np.ndarray:
    """Log-spaced strains from ``gamma_min`` to ``gamma_max`` (inclusive)."""
    if not (0 < gamma_min < gamma_max) or not math.isfinite(gamma_max):
        raise ValueError(f"gamma_min, gamma_max must satisfy 0 < gamma_min < gamma_max < inf, "
                         f"got {gamma_min}, {gamma_max}")
    if steps_per_decade < 1:
        raise ValueError(f"steps_per_decade must be >= 1, got {steps_per_decade}")
    n = max(int(round(steps_per_decade * math.log10(gamma_max / gamma_min))), 1) + 1
    return np.geomspace(gamma_min, gamma_max, n)


@dataclass
class ShearResult:
    """Records (structured array :data:`SHEAR_DTYPE`, one row per strain step) and the
    network at the last strain."""

    records: np.ndarray
    network: Network
    timings: dict = field(default_factory=dict)
    n_refined: int = 0

    def __repr__(self) -> str:
        g = self.records["strain" if "strain" in self.records.dtype.names else "gamma"]
        span = f"gamma {g[0]:.3g}..{g[-1]:.3g}, " if len(g) else ""
        return (f"ShearResult({len(self.records)} steps, {span}{self.n_refined} refined, "
                f"network={self.network!r})")


def _checked_path(points, pmin, pmax, steps_per_decade, check, name, on_fail, refine_factor):
    """The strains of an incremental protocol (``points``, or the log schedule), validated
    with ``check`` each and strictly increasing, and the protocol's options; before any work."""
    if points is None:
        points = strain_schedule(pmin, pmax, steps_per_decade)
    points = np.asarray(points, dtype=float)
    for v in points:
        check(v)
    if np.any(np.diff(points) <= 0):
        raise ValueError(f"{name} must be strictly increasing")
    if on_fail not in ("raise", "flag"):
        raise ValueError(f"on_fail must be 'raise' or 'flag', got {on_fail!r}")
    if refine_factor <= 1:
        raise ValueError(f"refine_factor must be > 1, got {refine_factor}")
    return points


#: root attributes of a protocol file that only the protocol writes
_OWN_ATTRS = ("status", "format", "format_version", "mode", "F", "package_version",
              "environment", "z", "n_refined")


def _checked_attrs(attrs, options, net) -> dict:
    """``attrs`` of :func:`shear` / :func:`deform` checked before any work: str keys, plain
    values (str, bool, int, float), none of the keys the file sets itself, and where a key is
    also an option or a network parameter (``ftol``, ``kappa``, ``z_convention``, ...) the
    same value, so that no attribute is silently replaced."""
    from .io import generation_attrs

    if attrs is None:
        return {}
    if not isinstance(attrs, dict):
        raise ValueError(f"attrs must be a dict of str to str, bool, int or float, got "
                         f"{type(attrs).__name__}")
    fixed = {**options, "W": net.lattice.W, "kappa": net.kappa, "mu": net.mu,
             **generation_attrs(net)}
    for k, v in attrs.items():
        if not isinstance(k, str) or not isinstance(v, (str, bool, int, float, np.number)):
            raise ValueError(f"attrs: {k!r}: keys must be str and values str, bool, int or "
                             f"float, got {type(v).__name__}")
        if k in _OWN_ATTRS:
            raise ValueError(f"attrs: {k!r} is written by the protocol itself (reserved: "
                             f"{', '.join(_OWN_ATTRS)})")
        if k in fixed:
            f = fixed[k]
            same = (str(f) == v if isinstance(v, str) or isinstance(f, str)
                    else float(f) == float(v) or (math.isnan(float(f)) and math.isnan(float(v))))
            if not same:
                raise ValueError(f"attrs: {k}={v!r} differs from the protocol's own {k}={f!r}")
    return dict(attrs)


def _refined_path(points, step, *, key, at, save, restore, midpoint, refine, refine_factor,
                  max_refine, callback, stop=None, checkpoint=None, start=None):
    """Step along ``points`` (strains, increasing); where the modulus ``row[key]`` changes by
    more than ``refine_factor`` (or changes sign) between accepted steps, redo the step in two
    halves (``midpoint(lo, hi)``, then ``hi``) from the previous accepted state, up to
    ``max_refine`` halvings per step.  ``step(p) -> row`` (``row[at]`` is its strain),
    ``save(row) -> state`` after a step is accepted, ``restore(prev_row, state)``;
    ``checkpoint(rows, n_refined)`` after every accepted step, and ``stop()`` true ends the
    path there (a stop request).  ``start = (rows, n_refined, state)`` continues a path whose
    ``rows`` were done (a resume: ``state`` is ``save(rows[-1])`` of that run; only the points
    after the last row's strain are stepped).  Shared by :func:`shear` and :func:`deform`.
    Returns ``(rows, n_refined, stopped)``."""
    def changed_fast(a, b):
        Ka, Kb = a[key], b[key]
        if Ka <= 0 or Kb <= 0:
            return (Ka > 0) != (Kb > 0)
        return max(Ka / Kb, Kb / Ka) > refine_factor

    rows, n_refined = [], 0
    queue = [(p, 0) for p in points]
    prev = prev_state = None
    if start is not None:
        rows, n_refined, prev_state = list(start[0]), int(start[1]), start[2]
        prev = rows[-1]
        queue = [(p, 0) for p in points if p > prev[at]]
    while queue:
        p, depth = queue.pop(0)
        row = step(p)
        if refine and prev is not None and depth < max_refine and changed_fast(prev, row):
            restore(prev, prev_state)
            queue[:0] = [(midpoint(prev[at], p), depth + 1), (p, depth + 1)]
            n_refined += 1
            continue
        rows.append(row)
        prev, prev_state = row, save(row)
        if checkpoint is not None:
            checkpoint(rows, n_refined)
        if callback is not None:
            try:
                callback(dict(row))
            except StopIteration:
                break
        if stop is not None and stop() and queue:
            return rows, n_refined, True
    return rows, n_refined, False


class ProtocolInterrupted(KeyboardInterrupt):
    """:func:`shear` or :func:`deform` with ``out`` stopped by SIGINT or SIGTERM after a
    strain step; the steps done are in the file (``status = "interrupted: ..."``).

    A :class:`KeyboardInterrupt`, so code that handles Ctrl-C handles it.  Attributes:
    ``signal`` (name), ``signum``, ``strain`` (the last strain done), ``path``, ``n_rows``
    (rows in the file).  Continue it with the same call and ``resume=True``.
    """

    def __init__(self, signum, strain, path, n_rows):
        self.signum = int(signum)
        self.signal = signal.Signals(signum).name
        self.strain, self.path, self.n_rows = float(strain), path, int(n_rows)
        super().__init__(f"interrupted by {self.signal} after strain {self.strain:.6g}; "
                         f"{path!r} holds its {self.n_rows} steps")

    def __reduce__(self):
        return type(self), (self.signum, self.strain, self.path, self.n_rows)


class _Output:
    """The HDF5 file of a shear / deform protocol while it runs: the writer lock from the
    start (before any work), the records so far after every accepted step (atomically, with
    ``status = "running"``; a killed protocol keeps its steps), and SIGINT / SIGTERM turned
    into a stop after the current step (:mod:`quasistatic.signals`).  ``out = None``: none of
    it."""

    def __init__(self, out, options, dtype, at, mode=None, attrs=None):
        from .io import WriterLock, check_output_path

        self.path = None if out is None else check_output_path(out, "out")
        self.options, self.dtype, self.at, self.mode = options, dtype, at, mode
        self.attrs = dict(attrs or {})
        self.lock = None if out is None else WriterLock(self.path, "out")
        self.sig = {"signum": None, "t": 0.0}
        self.last = None  # the result last written

    def signals(self):
        from .signals import two_stage_signals

        def on_first(signum):
            os.write(2, (f"\nquasistatic: {signal.Signals(signum).name} received: finishing "
                         f"the current strain step and saving (send it again to stop at once)"
                         f"\n").encode())

        return two_stage_signals(self.path is not None, on_first=on_first, box=self.sig)

    def run(self, body, *args):
        """``body(*args, self)`` with the signals installed; a step that raises leaves the
        file as ``failed: ...``; the lock is released in every case."""
        try:
            with self.signals():
                return body(*args, self)
        except Exception as exc:
            self.failed(exc)
            raise
        finally:
            self.close()

    def stop_requested(self) -> bool:
        return self.sig["signum"] is not None

    def resume_point(self, net, points, dtype_names):
        """The protocol stored in the output file, checked against this call before any work:
        ``(rows, n_refined, network, finished)``.  The file must be a protocol of the same
        mode, options and network (same lattice, bonds, mu and kappa) whose strains are the
        schedule's up to its last row (with refinement midpoints between them)."""
        from .io import _plain, read_shear

        if self.path is None:
            raise ValueError("resume=True needs out (the file of the protocol to continue)")
        if not os.path.exists(self.path):
            raise ValueError(f"resume: out={self.path!r} does not exist (a protocol stopped "
                             f"before its first step left nothing: start it without resume)")
        d = read_shear(self.path, network=True)
        stored = {k: _plain(v) for k, v in d["params"].items()}
        rec, snet = d["records"], d["network"]
        mode = self.mode or "shear"
        smode = str(stored.get("mode", "shear"))
        if smode != mode or tuple(rec.dtype.names) != tuple(dtype_names):
            kind = "deform(mode=...)" if "strain" in rec.dtype.names else "shear()"
            raise ValueError(f"resume: {self.path!r} holds a {kind} protocol of mode "
                             f"{smode!r}, not this {mode!r} one")
        for k, v in self.options.items():
            sv = stored.get(k)
            if isinstance(v, str):
                same = str(sv) == v
            else:
                same = sv is not None and float(sv) == float(v)
            if not same:
                raise ValueError(f"resume: parameter {k} differs from the stored protocol "
                                 f"({v!r} given, {sv!r} stored)")
        for k, a, b in (("W", net.lattice.W, snet.lattice.W), ("mu", net.mu, snet.mu),
                        ("kappa", net.kappa, snet.kappa)):
            if a != b:
                raise ValueError(f"resume: the network's {k} differs from the stored "
                                 f"protocol's ({a!r} given, {b!r} stored)")
        if not np.array_equal(net.active, snet.active):
            raise ValueError(f"resume: the network's bonds differ from the stored protocol's "
                             f"({int(net.active.sum())} given, {int(snet.active.sum())} stored)")
        if len(rec) == 0:
            raise ValueError(f"resume: {self.path!r} holds no strain step")
        at = rec[self.at]
        done = points[points <= at[-1]]
        if np.any(np.diff(at) <= 0) or not np.all(np.isin(done, at)):
            raise ValueError(f"resume: the stored strains are not this schedule's up to "
                             f"{self.at}={at[-1]:.6g} (another {self.at}_min, {self.at}_max or "
                             f"steps_per_decade?)")
        rows = [{k: r[k].item() for k in rec.dtype.names} for r in rec]
        n_refined = int(stored.get("n_refined", 0))
        return rows, n_refined, snet, stored.get("status") == "finished"

    def checkpointer(self, net, timings):
        """The ``checkpoint`` of :func:`_refined_path` (the records so far, ``running``), or
        None without a file."""
        if self.path is None:
            return None
        # a copy: the live network moves on into the next step, and a step that fails
        # rewrites this result (failed()), which must hold the last accepted state
        return lambda rows, n_refined: self.write(
            self.result(rows, net.copy(), timings, n_refined), "running")

    def result(self, rows, net, timings, n_refined):
        rec = np.zeros(len(rows), dtype=self.dtype)
        for k in self.dtype.names:
            rec[k] = [r.get(k, np.nan) for r in rows]
        res = ShearResult(rec, net, timings, n_refined)
        if self.mode is not None:
            res.mode = self.mode
        return res

    def write(self, res, status):
        if self.path is None:
            return
        from .io import write_shear

        write_shear(self.path, res, {**self.attrs, **self.options, "status": status})
        self.last = res

    def failed(self, exc):
        """A step raised (a relaxation that failed with ``on_fail="raise"``, an I/O error):
        the steps written so far are kept, with ``status = "failed: ..."``."""
        if self.path is not None and self.last is not None:
            try:
                self.write(self.last, f"failed: {type(exc).__name__}: {exc}")
            except OSError:
                pass  # the disk that failed the step may fail this too: the last file stays

    def finish(self, rows, net, timings, n_refined, stopped):
        """The result; written as finished, or as interrupted (then ProtocolInterrupted)."""
        res = self.result(rows, net, timings, n_refined)
        if not stopped:
            self.write(res, "finished")
            return res
        last = float(rows[-1][self.at]) if rows else math.nan
        name = signal.Signals(self.sig["signum"]).name
        self.write(res, f"interrupted: {name} after strain {last:.6g}")
        raise ProtocolInterrupted(self.sig["signum"], last, self.path, len(rows))

    def close(self):
        if self.lock is not None:
            self.lock.release()


def shear(net: Network, gammas=None, *, gamma_min=1e-3, gamma_max=1.0, steps_per_decade=10,
          refine=True, refine_factor=2.0, max_refine=3, ftol=1e-10, method="newton",
          preconditioner="auto", on_fail="raise", callback=None, progress=None,
          out=None, resume=False, attrs=None) -> ShearResult:
    """Quasi-static shear of ``net`` through a strain schedule.

    Parameters
    ----------
    net : Network (its current positions and gamma are the start; usually gamma = 0)
    gammas : explicit increasing strains, or None for :func:`strain_schedule`
    refine : insert the geometric midpoint of a step where K changes by more than
        ``refine_factor`` (or changes sign), up to ``max_refine`` halvings per step
    ftol, method, preconditioner : passed to :func:`quasistatic.solvers.relax`
    on_fail : "raise" or "flag" for a relaxation that does not converge
    callback : ``callback(row)`` per step; StopIteration ends the protocol
    out : optional HDF5 path for the records (same conventions as severing runs: one writer,
        ``<out>.lock``, refused at once if another holds it; rewritten atomically after every
        accepted step with ``status = "running"``, at the end ``"finished"``, after a stop
        request ``"interrupted: SIGTERM after strain ..."``, after an error ``"failed: ..."``)
    resume : continue the protocol stored in ``out`` (interrupted, failed, or killed while
        ``running``) after its last step, with the same ``net`` and options (checked before
        any work: the same lattice, bonds, mu and kappa, the same schedule up to the last
        stored strain, ftol, method and preconditioner).  The rows kept are the file's; the
        next step starts from the stored positions with a fresh solver state, so its
        minimum agrees with an uninterrupted protocol's to the force tolerance, not bit for
        bit.  A ``"finished"`` file is returned as it is.  ``timings`` cover this call only.
    attrs : extra root attributes of ``out`` (str keys; str, bool, int or float values),
        written with every checkpoint, e.g. the parameters that made ``net`` (the sweep's
        ``shear`` protocol stores its grid point so that an unfinished file is recognised and
        resumed).  Keys the file sets itself (``status``, ``format``, ``mode``, ``z``, ...)
        are refused; one that is also an option or a network parameter (``ftol``,
        ``kappa``, ...) must have the same value.  Checked before any work.

    Returns
    -------
    ShearResult

    Raises
    ------
    ProtocolInterrupted : with ``out``, SIGINT or SIGTERM stopped the protocol after a step
        (a second signal stops it at once); the file holds the steps done.
    """
    gammas = _checked_path(gammas, gamma_min, gamma_max, steps_per_decade,
                           lambda g: check_params(gamma=g), "gammas", on_fail, refine_factor)
    options = dict(gamma_min=float(gammas[0]), gamma_max=float(gammas[-1]), ftol=ftol,
                   method=method, preconditioner=preconditioner)
    output = _Output(out, options, SHEAR_DTYPE, "gamma",
                     attrs=_checked_attrs(attrs, options, net))
    return output.run(_shear, net, gammas, refine, refine_factor, max_refine, ftol, method,
                      preconditioner, on_fail, callback, resume)


def _starting_point(output, net, points, dtype, resume):
    """``(start, network, finished)``: a copy of ``net`` to work on (``start`` None), or with
    ``resume`` the stored protocol's rows and network (``finished``: its result when the
    file is already finished, else None)."""
    if not resume:
        return None, net.copy(), None
    rows, n_refined, snet, finished = output.resume_point(net, points, dtype.names)
    output.last = output.result(rows, snet.copy(), {}, n_refined)
    return (rows, n_refined), snet, (output.last if finished else None)


def _shear(net, gammas, refine, refine_factor, max_refine, ftol, method, preconditioner,
           on_fail, callback, resume, output) -> ShearResult:
    from .solvers import relax

    start, net, finished = _starting_point(output, net, gammas, SHEAR_DTYPE, resume)
    if finished is not None:
        return finished
    X = net.lattice.X
    state = None
    timings = dict(relax=0.0, linear_response=0.0)

    def step(g):
        nonlocal state
        net.set_gamma(g, affine=True)
        m = net.model()
        t0 = time.perf_counter()
        res = relax(m, net.x.ravel(), ftol=ftol, method=method, preconditioner=preconditioner,
                    state=state)
        timings["relax"] += (dt := time.perf_counter() - t0)
        state = res.state
        if not res.success and on_fail == "raise":
            from .severing import RelaxationError

            raise RelaxationError(f"shear: relaxation at gamma={g:.6g} did not converge "
                                  f"({res.message}, fmax={res.fmax:.3g})")
        net.x = res.x.reshape(-1, 2).copy()
        t1 = time.perf_counter()
        K, dxdg, info = linear_response(m, res.x)
        timings["linear_response"] += time.perf_counter() - t1
        obs = observables(m, res.x, X)
        row = {k: obs[k] for k in SHEAR_DTYPE.names if k in obs}
        row.update(gamma=g, K=K, diff_nonaffinity=differential_nonaffinity(m, dxdg, X),
                   converged=int(res.success), nit=int(res.nit),
                   lr_cg_iters=int(info["cg_iters"]), relax_time=dt)
        return row

    def restore(prev, prev_x):
        net.x, net.gamma = prev_x.copy(), prev["gamma"]

    rows, n_refined, stopped = _refined_path(
        gammas, step, key="K", at="gamma", save=lambda row: net.x.copy(), restore=restore,
        midpoint=lambda lo, hi: math.sqrt(lo * hi), refine=refine, refine_factor=refine_factor,
        max_refine=max_refine, callback=callback, stop=output.stop_requested,
        checkpoint=output.checkpointer(net, timings),
        start=None if start is None else (*start, net.x.copy()))
    return output.finish(rows, net, timings, n_refined, stopped)


# ---------------------------------------------------------------------------------------
# the general modes: pure shear, bulk dilation, uniaxial extension (and shear in a general box)
# ---------------------------------------------------------------------------------------
MODE_COLUMNS = {
    "strain": ("1", "applied strain eps of the mode (F(eps): docs/theory.md)"),
    "F_xx": ("1", "deformation gradient F_xx of the box"),
    "F_xy": ("1", "deformation gradient F_xy (simple shear gamma)"),
    "F_yx": ("1", "deformation gradient F_yx"),
    "F_yy": ("1", "deformation gradient F_yy (uniaxial: the relaxed transverse stretch)"),
    "sigma_xx": ("mu/l0", "Cauchy stress xx at the minimum (current area)"),
    "sigma_xy": ("mu/l0", "Cauchy stress xy at the minimum"),
    "sigma_yx": ("mu/l0", "Cauchy stress yx at the minimum"),
    "sigma_yy": ("mu/l0", "Cauchy stress yy at the minimum"),
    "sigma_mode": ("mu/l0", "generalized stress (1/A0) dH/deps of the mode"),
    "modulus": ("mu/l0", "modulus of the mode from linear response: G (shear, pure), "
                         "B (bulk), E (uniaxial); (1/A0) d2H/deps2 / (1, 4, 4, 1)"),
    "poisson": ("1", "differential Poisson ratio -d ln F_yy / d ln F_xx (uniaxial; else NaN)"),
    "H_stretch": ("mu*l0", "stretching energy"),
    "H_bend": ("mu*l0", "bending energy"),
    "H_total": ("mu*l0", "total energy"),
    "bend_fraction": ("1", "H_bend / H_total"),
    "nonaffinity": ("1", "nonaffinity <|x - F X - mean|^2> / |F - I|^2"),
    "diff_nonaffinity": ("1", "differential nonaffinity <|dx/deps - F' X - mean|^2>"),
    "fmax": ("mu", "largest force component left by the relaxation"),
    "converged": ("1", "1 if the relaxation (and the transverse stress) converged"),
    "nit": ("1", "solver iterations (summed over the transverse iterations)"),
    "outer_iters": ("1", "relaxations at this strain (uniaxial transverse Newton loop; else 1)"),
    "lr_cg_iters": ("1", "CG iterations of the linear response"),
    "relax_time": ("s", "wall time of the relaxation(s)"),
    "cpu_time": ("s", "CPU time of the step (relaxations and linear response)"),
    "z": ("1", "connectivity"),
}
_MODE_TYPES = {"converged": "i1", "nit": "i8", "outer_iters": "i8", "lr_cg_iters": "i8"}
MODE_DTYPE = np.dtype([(k, _MODE_TYPES.get(k, "f8")) for k in MODE_COLUMNS])


def deform(net: Network, mode: str, strains=None, *, strain_min=1e-3, strain_max=1.0,
           steps_per_decade=10, refine=True, refine_factor=2.0, max_refine=3, ftol=1e-10,
           method="newton", preconditioner="auto", on_fail="raise", callback=None,
           out=None, resume=False, attrs=None) -> ShearResult:
    """Quasi-static deformation of ``net`` along ``mode`` (:data:`deformation.MODES`).

    As :func:`shear` (same schedule, warm starts with the affine increment, refinement where
    the modulus changes by more than ``refine_factor``), in a general box ``F(eps)``
    (:func:`deformation.deformation_gradient`); ``mode="shear"`` is simple shear through
    the general box (the positions, stresses and energies are those of :func:`shear` bit for
    bit; the modulus agrees to the solver tolerance).  ``uniaxial`` relaxes the transverse
    stretch at every strain (:func:`deformation.relax_transverse`), warm-started by the
    previous step's ``d lam/d eps``.

    Returns a :class:`ShearResult` whose records have :data:`MODE_DTYPE`; ``out``,
    ``resume``, ``attrs`` and the signals as in :func:`shear` (:class:`ProtocolInterrupted`;
    a resumed ``uniaxial`` protocol takes the trend of its transverse stretch from the
    linear response at the stored state).
    """
    from .deformation import check_mode, check_strain

    check_mode(mode)
    strains = _checked_path(strains, strain_min, strain_max, steps_per_decade,
                            lambda e: check_strain(mode, e), "strains", on_fail, refine_factor)
    options = dict(mode=mode, strain_min=float(strains[0]), strain_max=float(strains[-1]),
                   ftol=ftol, method=method, preconditioner=preconditioner)
    output = _Output(out, options, MODE_DTYPE, "strain", mode=mode,
                     attrs=_checked_attrs(attrs, options, net))
    return output.run(_deform, net, mode, strains, refine, refine_factor, max_refine, ftol,
                      method, preconditioner, on_fail, callback, resume)


def _deform(net, mode, strains, refine, refine_factor, max_refine, ftol, method,
            preconditioner, on_fail, callback, resume, output) -> ShearResult:
    from .deformation import deformation_gradient, mode_response, mode_stress, relax_transverse
    from .solvers import relax

    start, net, finished = _starting_point(output, net, strains, MODE_DTYPE, resume)
    if finished is not None:
        return finished
    if net.F is None:
        net.set_deformation(net.F_matrix, affine=False)  # the same box, as a general one
    X = net.lattice.X
    state = None
    timings = dict(relax=0.0, linear_response=0.0)
    trend = dict(eps=None, lam=1.0, dlam=math.nan)

    def relax_fn(m, x0):
        nonlocal state
        r = relax(m, x0, ftol=ftol, method=method, preconditioner=preconditioner,
                  state=state)
        state = r.state
        return r

    def step(eps):
        c0 = time.process_time()
        t0 = time.perf_counter()
        if mode == "uniaxial":
            lam = net.F_matrix[1, 1]
            if trend["eps"] is not None and math.isfinite(trend["dlam"]):
                lam = trend["lam"] + trend["dlam"] * (eps - trend["eps"])
                lam = lam if lam > 0 else net.F_matrix[1, 1]
            net.set_deformation(deformation_gradient(mode, eps, lam), affine=True)
            nit = [0]

            def counted(m, x0):
                r = relax_fn(m, x0)
                nit[0] += int(r.nit)
                return r

            res, m, n_outer, ok = relax_transverse(net, eps, counted)
            nit = nit[0]
        else:
            net.set_deformation(deformation_gradient(mode, eps), affine=True)
            m = net.model()
            res = relax_fn(m, net.x.ravel())
            n_outer, ok, nit = 1, bool(res.success), int(res.nit)
            net.x = res.x.reshape(-1, 2).copy()
        timings["relax"] += (dt := time.perf_counter() - t0)
        if not ok and on_fail == "raise":
            from .severing import RelaxationError

            raise RelaxationError(f"deform ({mode}): relaxation at strain={eps:.6g} did not "
                                  f"converge ({res.message}, fmax={res.fmax:.3g}, "
                                  f"{n_outer} transverse iterations)")
        t1 = time.perf_counter()
        lr = mode_response(m, res.x, mode, eps, X)
        timings["linear_response"] += time.perf_counter() - t1
        obs = observables(m, res.x, X)
        row = {k: obs[k] for k in MODE_DTYPE.names if k in obs}
        Fm = m.box.F_matrix
        row.update(strain=eps, F_xx=Fm[0, 0], F_xy=Fm[0, 1], F_yx=Fm[1, 0], F_yy=Fm[1, 1],
                   sigma_mode=mode_stress(m, res.x, mode, eps), modulus=lr["modulus"],
                   poisson=lr["poisson"], diff_nonaffinity=lr["diff_nonaffinity"],
                   converged=int(ok), nit=nit, outer_iters=n_outer,
                   lr_cg_iters=lr["cg_iters"], relax_time=dt,
                   cpu_time=time.process_time() - c0)
        return row, lr

    last_lr = {}

    def step_row(e):
        row, lr = step(e)
        last_lr.update(lr)
        return row

    def save(row):
        trend.update(eps=row["strain"], lam=row["F_yy"], dlam=last_lr["dlam"])
        return net.x.copy(), net.F.copy(), dict(trend)

    def restore(prev, state):
        net.x, net.F = state[0].copy(), state[1].copy()
        net.gamma = float(net.F[0, 1])
        trend.update(state[2])

    if start is not None:
        if mode == "uniaxial":  # the transverse stretch's trend at the stored state
            eps = start[0][-1]["strain"]
            last_lr.update(mode_response(net.model(), net.x.ravel(), mode, eps, X))
        else:
            last_lr["dlam"] = math.nan
        start = (*start, save(start[0][-1]))
    rows, n_refined, stopped = _refined_path(
        strains, step_row, key="modulus", at="strain", save=save, restore=restore,
        midpoint=lambda lo, hi: math.sqrt(lo * hi) if lo > 0 and hi > 0 else 0.5 * (lo + hi),
        refine=refine, refine_factor=refine_factor, max_refine=max_refine, callback=callback,
        stop=output.stop_requested, checkpoint=output.checkpointer(net, timings),
        start=start)
    return output.finish(rows, net, timings, n_refined, stopped)


# ---------------------------------------------------------------------------------------
# the sweep protocol "shear" (quasistatic.sweep)
# ---------------------------------------------------------------------------------------
SHEAR_PROTOCOL_DEFAULTS = dict(W=16, z0=3.3, kappa=1e-5, mu=1.0, gamma_min=1e-3,
                               gamma_max=1.0, steps_per_decade=10, refine=True, ftol=1e-10,
                               on_fail="flag", z_convention="pruned")


def run_shear_protocol(params: dict, out_path) -> dict:
    """One realization for ``quasistatic sweep`` with ``protocol = "shear"``: a network at
    ``z0`` (grid keys W, z0, kappa; options gamma_min, gamma_max, steps_per_decade, refine,
    ftol, on_fail, mu, z_convention) sheared through the schedule; the shear HDF5 file is
    written after every accepted step (``status = "running"``, the parameters as root
    attributes) and ends ``"finished"``.  An unfinished file (killed, stopped by a signal, or
    failed) is resumed after its last stored step (:func:`shear` with ``resume=True``)."""
    from .network import make_network
    from .sweep.protocols import run_status

    unknown = set(params) - set(SHEAR_PROTOCOL_DEFAULTS) - {"seed"}
    if unknown:
        raise ValueError(f"shear protocol: unknown parameters {sorted(unknown)}")
    p = {**SHEAR_PROTOCOL_DEFAULTS, **params}
    net = make_network(int(p["W"]), float(p["z0"]), kappa=float(p["kappa"]), mu=float(p["mu"]),
                       seed=int(p["seed"]), z_convention=str(p["z_convention"]))
    status = run_status(out_path)
    # the sweep has checked a stored file's parameters against these; an unreadable one
    # (junk left by a user: protocol files are replaced atomically) is started afresh
    resume = status not in (None, "unreadable", "finished")
    res = shear(net, strain_schedule(p["gamma_min"], p["gamma_max"], int(p["steps_per_decade"])),
                refine=bool(p["refine"]), ftol=float(p["ftol"]), on_fail=p["on_fail"],
                out=out_path, resume=resume, attrs={k: v for k, v in p.items() if k != "W"})
    return dict(resumed=resume, n_steps=len(res.records), n_refined=res.n_refined)


def read_shear_events(path) -> np.ndarray:
    """Records of a shear file with a ``relaxed`` column (all 1), for the sweep reduction."""
    from numpy.lib import recfunctions as rfn

    from .io import read_shear

    rec = read_shear(path)["records"]
    return rfn.append_fields(rec, "relaxed", np.ones(len(rec), np.int8), usemask=False)
