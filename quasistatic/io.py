"""HDF5 exchange of networks (and, in :mod:`quasistatic.record`, of severing runs).

Network layout (one HDF5 group, by default the file root; see docs/io.md)::

    attrs   format="quasistatic.network", format_version=1, package_version,
            W, Lx, Ly, gamma, mu, kappa, z, n_bonds, n_nodes,
            z_convention, z_target, z_diluted, z_pruned   (how the network was generated:
            the z-counting convention, the nominal z, the unpruned and the pruned count at
            generation; "unknown"/NaN for a network not made by make_network)
    reference_positions   (N, 2) float64   unsheared lattice positions X
    positions             (N, 2) float64   current positions x (unwrapped)
    lattice_active        (3N,) bool       which lattice bonds exist (exact reconstruction)
    bonds                 (M, 2) int64     node indices (i, j) of the existing bonds
    images                (M, 2) int64     image offsets (nx, ny):  d = x_j - x_i + h @ (nx, ny)
    rest_lengths          (M,)   float64
    tensions              (M,)   float64   mu (l - l0)/l0 at the stored positions
    triplets              (T, 3) int64     nodes (i, j, k) of bending triplets (empty if kappa=0)
    triplet_images        (T, 2, 2) int64  images of bond i->j and of bond j->k
    triplet_lbar          (T,)   float64   (l0_ij + l0_jk)/2
    triplet_phi0          (T,)   float64   rest turning angle (0 = straight)
    box                   (2, 2) float64   h = [[Lx, gamma*Ly], [0, Ly]]  (in general h = F @ h0)

A network in a general box (deformation gradient ``F``) also has the attribute ``F`` (2, 2)
float64; without it the box is the simple-shear box of ``gamma``.

Everything another code needs to recompute the energy is in the arrays; ``lattice_active``
lets :func:`load_network` rebuild the exact :class:`~quasistatic.network.Network`.
"""
from __future__ import annotations

import functools
import glob
import json
import os
import re
import threading

import h5py
import numpy as np

from . import __version__
from .lattice import triangular_lattice
from .network import Network
from .records import RECORD_DTYPE, array_to_rows, records_to_array, upgradable

NETWORK_FORMAT = "quasistatic.network"

#: units and description of every dataset of a network group (stored as their attributes)
NETWORK_DATASETS = {
    "reference_positions": ("l0", "unsheared lattice positions X, shape (N, 2)"),
    "positions": ("l0", "current node positions x (unwrapped), shape (N, 2)"),
    "lattice_active": ("1", "which lattice bonds exist, shape (3N,)"),
    "bonds": ("1", "node indices (i, j) of the existing bonds, shape (M, 2)"),
    "images": ("1", "image offsets (nx, ny) of each bond: d = x_j - x_i + h @ (nx, ny)"),
    "rest_lengths": ("l0", "rest length l0 of each bond, shape (M,)"),
    "tensions": ("mu", "bond tension mu (l - l0)/l0 at the stored positions, shape (M,)"),
    "triplets": ("1", "nodes (i, j, k) of the bending triplets, shape (T, 3)"),
    "triplet_images": ("1", "image offsets of bond i->j and of bond j->k, shape (T, 2, 2)"),
    "triplet_lbar": ("l0", "(l0_ij + l0_jk)/2 of each triplet, shape (T,)"),
    "triplet_phi0": ("rad", "rest turning angle of each triplet (0 = straight), shape (T,)"),
    "box": ("l0", "box matrix h = [[Lx, gamma*Ly], [0, Ly]], shape (2, 2)"),
}


@functools.lru_cache(maxsize=1)
def environment() -> str:
    """JSON of what a run's numbers depend on beyond its parameters: the Python, numpy,
    scipy, pyamg, networkx, h5py, numba, qdldl and pymetis versions (None: not installed,
    the fallback used), the machine, the CPU, numpy's SIMD generation and the BLAS kernel.

    Another build of any of them can change the last bits of a relaxation; with
    ``c != 0`` the rates see the tensions, so such bits can steer a run onto another
    sequence of events (docs/scaling.md, "Reproducibility"): a run is reproduced bit for bit
    in the same environment only."""
    import platform
    from importlib import metadata

    import networkx
    import pyamg
    import scipy

    env = dict(python=platform.python_version(), numpy=np.__version__,
               scipy=scipy.__version__, pyamg=pyamg.__version__,
               networkx=networkx.__version__, h5py=h5py.__version__,
               machine=platform.machine(), system=platform.system(), cpu=_cpu_name())
    for dist in ("numba", "qdldl", "pymetis"):  # optional back ends (docs/performance.md)
        try:
            env[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            env[dist] = None
    try:  # the SIMD kernels numpy dispatches to (private, hence guarded): they set the bits
        from numpy._core._multiarray_umath import __cpu_features__

        # numpy lists its features oldest first: the last one found names the generation
        found = [k for k, v in __cpu_features__.items() if v]
        env["numpy_simd"] = found[-1] if found else ""
    except Exception:  # noqa: BLE001 -- provenance only, never fatal
        pass
    try:  # the BLAS and the CPU kernel it picked (threadpoolctl, where installed)
        import threadpoolctl

        env["blas"] = "; ".join(f"{i.get('internal_api')} {i.get('version')} "
                                f"{i.get('architecture', '')}".strip()
                                for i in threadpoolctl.threadpool_info()
                                if i.get("user_api") == "blas")
    except Exception:  # noqa: BLE001
        pass
    return json.dumps(env)


def _cpu_name() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo), else what ``platform`` knows."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def write_network(group: h5py.Group, net: Network) -> None:
    """Write ``net`` into an open HDF5 group (datasets are replaced if present)."""
    m = net.model()
    x = net.x
    data = {
        "reference_positions": net.lattice.X,
        "positions": x,
        "lattice_active": net.active,
        "bonds": m.bonds,
        "images": m.images,
        "rest_lengths": m.l0,
        "tensions": m.tensions(x.ravel()),
        "triplets": m.triplets,
        "triplet_images": m.trip_images,
        "triplet_lbar": m.lbar,
        "triplet_phi0": m.phi0,
        "box": m.box.h,
    }
    for k, v in data.items():
        if k in group:
            del group[k]
        ds = group.create_dataset(k, data=np.asarray(v))
        ds.attrs["units"], ds.attrs["description"] = NETWORK_DATASETS[k]
    group.attrs.update(dict(format=NETWORK_FORMAT, format_version=1,
                            package_version=__version__, W=net.lattice.W,
                            Lx=m.box.Lx, Ly=m.box.Ly, gamma=net.gamma, mu=net.mu,
                            kappa=net.kappa, z=net.z, n_bonds=net.n_bonds,
                            n_nodes=net.n_nodes, **generation_attrs(net)))
    if net.F is not None:
        group.attrs["F"] = np.asarray(net.F, dtype=float)
    elif "F" in group.attrs:
        del group.attrs["F"]


#: the generation record of :func:`quasistatic.make_network` kept with every network
GENERATION_KEYS = ("z_convention", "z_target", "z_diluted", "z_pruned")


def generation_attrs(net: Network) -> dict:
    """``z_convention``, ``z_target`` (nominal), ``z_diluted``, ``z_pruned`` from
    ``net.info`` ("unknown"/NaN when the network was not made by make_network)."""
    info = net.info or {}
    return {k: (str(info.get(k, "unknown")) if k == "z_convention"
                else float(info.get(k, np.nan))) for k in GENERATION_KEYS}


def read_network(group: h5py.Group) -> Network:
    """Rebuild the :class:`Network` stored by :func:`write_network`."""
    a = group.attrs
    if a.get("format") != NETWORK_FORMAT:
        raise ValueError(f"{group.file.filename}:{group.name} is not a quasistatic network "
                         f"(format attribute {a.get('format')!r})")
    lat = triangular_lattice(int(a["W"]))
    active = np.asarray(group["lattice_active"][()], dtype=bool)
    net = Network(lat, active, gamma=float(a["gamma"]), mu=float(a["mu"]),
                  kappa=float(a["kappa"]), x=np.asarray(group["positions"][()], dtype=float),
                  F=np.asarray(a["F"], dtype=float) if "F" in a else None)
    for k in GENERATION_KEYS:  # files written before the convention was recorded lack them
        if k in a:
            v = a[k]
            net.info[k] = v.decode() if isinstance(v, bytes) else (
                str(v) if k == "z_convention" else float(v))
    if not np.array_equal(net.model().bonds, group["bonds"][()]):
        raise ValueError("stored bonds do not match the lattice mask: file is inconsistent")
    return net


def save_network(path, net: Network) -> None:
    """Write ``net`` to a new HDF5 file at ``path`` (written to a temporary, then renamed)."""
    check_output_path(path, "path")
    tmp = tmp_name(path)
    try:
        with h5py.File(tmp, "w") as f:
            write_network(f, net)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def load_network(path, group: str = "/") -> Network:
    with open_h5(path, "load") as f:
        if group not in f:
            raise ValueError(f"load: {os.fspath(path)!r} has no group {group!r}")
        return read_network(f[group])


# ---------------------------------------------------------------------------------------
# paths: checks before any work, unique temporaries, one writer per file
# ---------------------------------------------------------------------------------------
def check_output_path(path, what: str = "out") -> str:
    """Refuse, before any work, an output path that cannot be written: a directory, a
    missing or read-only parent directory, a read-only file.  ``what`` names the parameter
    in the message.  Returns the path as ``str``."""
    if path is None or (isinstance(path, str) and not path):
        raise ValueError(f"{what}: give a file name")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{what} must be a path (str or os.PathLike), got "
                        f"{type(path).__name__} {path!r}")
    path = os.fspath(path)
    if os.path.isdir(path):
        raise ValueError(f"{what}: {path!r} is a directory; give a file name")
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d):
        raise ValueError(f"{what}: directory {d!r} does not exist")
    if not os.access(d, os.W_OK):
        raise ValueError(f"{what}: directory {d!r} is not writable")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ValueError(f"{what}: file {path!r} is not writable")
    return path


def tmp_name(path) -> str:
    """A temporary name next to ``path`` that no other process uses: ``<path>.<pid>.tmp``
    (the same directory, so that ``os.replace`` onto ``path`` is atomic)."""
    return f"{os.fspath(path)}.{os.getpid()}.tmp"


def open_h5(path, what: str):
    """Open an existing HDF5 file read-only, or raise ValueError saying what is wrong with
    it (missing, a directory, not HDF5 or corrupt), with ``what`` naming the parameter."""
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{what} must be a path (str or os.PathLike), got "
                        f"{type(path).__name__} {path!r}")
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{what}: {path!r} does not exist")
    if os.path.isdir(path):
        raise ValueError(f"{what}: {path!r} is a directory, not an HDF5 file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{what}: {path!r} is not a readable HDF5 file (corrupt or another "
                         f"format: {exc})") from None


_HELD: dict = {}  # (lock path, thread id) -> [file handle, depth]
_HELD_GUARD = threading.Lock()


class WriterLock:
    """The one-writer rule of an output file: an exclusive ``flock`` on ``<path>.lock``,
    held until :meth:`release` (or until the process dies: the kernel drops the lock even
    on SIGKILL; the empty lock file may stay and is reused).

    A second process, or another thread or another writer of this one, asking for the same
    file is refused at once with ValueError naming the holder.  Only a lock taken with
    ``shareable=True`` lets the same thread take it again (a sweep worker holds the lock of
    its run file while the run, inside, takes it as its writer).  The lock cannot sit on
    ``path`` itself: every checkpoint replaces that file by another inode.
    """

    def __init__(self, path, what: str = "out", *, shareable: bool = False):
        self.path = os.fspath(path)
        self.lock_path = self.path + ".lock"
        self._key = (os.path.realpath(self.lock_path), threading.get_ident())
        with _HELD_GUARD:
            entry = _HELD.get(self._key)
            if entry is not None and entry[2]:
                entry[1] += 1
                entry[2] = shareable
                return
            if entry is not None or any(k[0] == self._key[0] for k in _HELD):
                self._key = None
                raise ValueError(f"{what}: {self.path!r} is already being written by this "
                                 f"process (pid {os.getpid()})")
            _HELD[self._key] = [self._acquire(what), 1, shareable]

    def _acquire(self, what):
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock (documented in docs/usage.md)
            return None
        while True:
            fh = open(self.lock_path, "a+")  # "a": never truncates a holder's pid
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.seek(0)
                holder = fh.read().strip() or "unknown"
                fh.close()
                raise ValueError(f"{what}: {self.path!r} is being written by another process "
                                 f"(pid {holder}); wait for it to end, or write another "
                                 f"file") from None
            # a holder that finished between our open and our flock unlinked the file we
            # locked: then someone else may lock a new one, so start again on the new one
            try:
                st = os.stat(self.lock_path)
            except FileNotFoundError:
                fh.close()
                continue
            fs = os.fstat(fh.fileno())
            if (st.st_ino, st.st_dev) != (fs.st_ino, fs.st_dev):
                fh.close()
                continue
            fh.truncate(0)
            fh.write(f"{os.getpid()}\n")
            fh.flush()
            return fh

    def release(self) -> None:
        with _HELD_GUARD:
            entry = _HELD.get(self._key) if self._key is not None else None
            if entry is None:
                return
            self._key, key = None, self._key
            entry[1] -= 1
            if entry[1] > 0:
                entry[2] = True  # the outer, shareable holder again
                return
            del _HELD[key]
            fh = entry[0]
            if fh is not None:
                try:
                    os.remove(self.lock_path)  # while still holding it (see _acquire)
                except FileNotFoundError:
                    pass
                fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def remove_stale_temporaries(path) -> None:
    """Remove ``<path>.<pid>.tmp`` (and the older ``<path>.tmp``) left by killed writers.
    Call only while holding the :class:`WriterLock` of ``path``."""
    path = os.fspath(path)
    pat = re.compile(re.escape(os.path.basename(path)) + r"(\.\d+)?\.tmp$")
    for f in glob.glob(glob.escape(path) + "*.tmp"):
        if pat.fullmatch(os.path.basename(f)):
            try:
                os.remove(f)
            except OSError:
                pass


# ---------------------------------------------------------------------------------------
# LAMMPS export: in quasistatic.lammps (re-exported here, where it used to live)
# ---------------------------------------------------------------------------------------
from .lammps import LammpsFiles, export_lammps  # noqa: E402,F401


# ---------------------------------------------------------------------------------------
# severing-run record
# ---------------------------------------------------------------------------------------
RUN_FORMAT = "quasistatic.sever"
#: parameters a resumed run must share with the stored one (stop conditions may change)
RESUME_KEYS = ("W", "z0", "gamma", "kappa", "mu", "c", "alpha0", "seed", "ftol", "method",
               "preconditioner", "record_every", "record_dz", "checkpoint_every",
               "snapshot_every", "z_convention", "mode", "local_first", "event_ftol",
               "threads", "event_check")


def _plain(v):
    """An HDF5 attribute as a plain Python value (str, int, float, bool)."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray) and v.size != 1:  # e.g. the deformation gradient F
        return v.tolist()
    return v.item() if hasattr(v, "item") else v


#: the value of each run parameter added after files were first written: what a file
#: without it ran with (z_convention: the "pruned" count; mode: shear; the options: off)
LEGACY_PARAMS = dict(z_convention="pruned", mode="shear", local_first=0, event_ftol=0.0,
                     threads=1, event_check=1)


def read_run_params(path, what: str = "resume", legacy: bool = False) -> dict:
    """The parameters stored in a severing run file (root attributes, plain values).

    Raises ValueError (naming ``what``) when the file is missing, not HDF5, corrupt or not
    a severing run.  ``legacy``: parameters the file predates get :data:`LEGACY_PARAMS`."""
    with open_h5(path, what) as f:
        if _plain(f.attrs.get("format")) != RUN_FORMAT:
            raise ValueError(f"{what}: {os.fspath(path)!r} is not a quasistatic severing run")
        stored = {k: _plain(v) for k, v in f.attrs.items()}
    return {**LEGACY_PARAMS, **stored} if legacy else stored


class RunFile:
    """The HDF5 record of a severing run, always complete on disk, with one writer.

    Layout (docs/usage.md): root attrs = every parameter, ``package_version``, ``status``,
    ``stop_reason``; ``network0/`` the initial network (:func:`write_network`);
    ``events`` an extendable chunked table (one row per event, dtype
    :data:`quasistatic.records.RECORD_DTYPE`); ``pruned_bonds`` + ``pruned_offsets`` the
    bonds pruned with each event (ragged, CSR style); ``snapshots/positions`` (S, N, 2),
    ``snapshots/active`` (S, M), ``snapshots/event`` (S,); ``checkpoint/`` positions, active
    mask, RNG state (JSON), t, log_t, event, number of rows.

    Every write goes to ``<path>.<pid>.tmp`` (a copy of the file, edited) and is renamed
    over the original (``os.replace`` is atomic), so a run killed at any moment, SIGKILL
    included, leaves the file of its last write: readable, and resumable to exactly the
    same events.  The file first appears with the event-0 checkpoint in it.  The object
    holds the :class:`WriterLock` of ``path`` from construction to :meth:`close`: a second
    writer is refused at once.
    """

    def __init__(self, path, params, *, resume=False, overwrite=True):
        self.path = check_output_path(path, "out")
        self.params = params
        self.checkpoint = None
        self.rows, self.pruned = [], []
        self.n_written = 0  # rows up to the checkpoint on disk
        self._snap_trim = False
        self._tmp = tmp_name(self.path)
        if not resume and os.path.exists(self.path) and not overwrite:
            raise ValueError(f"out: {self.path!r} exists; resume it or choose another name")
        self._lock = WriterLock(self.path, "out")
        try:
            remove_stale_temporaries(self.path)
            if resume:
                self._load_for_resume()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the writer lock (and remove a temporary of ours, if any)."""
        if os.path.exists(self._tmp):
            os.remove(self._tmp)
        self._lock.release()

    # -- resume -----------------------------------------------------------------------
    def _load_for_resume(self):
        import json

        stored = read_run_params(self.path, "resume", legacy=True)
        mine = self.params.to_dict()
        for k in RESUME_KEYS:
            if k not in stored:
                raise ValueError(f"resume: {self.path!r} does not store the parameter {k}")
            if stored[k] != mine[k]:
                raise ValueError(f"resume: parameter {k} differs from the stored run "
                                 f"({mine[k]!r} given, {stored[k]!r} stored)")
        with open_h5(self.path, "resume") as f:
            if "checkpoint" not in f:
                raise ValueError(f"resume: {self.path!r} has no checkpoint")
            if not upgradable(f["events"].dtype):
                raise ValueError(f"resume: {self.path!r} was written with another record "
                                 f"layout (package {stored.get('package_version')}); it can "
                                 f"be read but not continued by this version")
            ck = f["checkpoint"]
            n = int(ck.attrs["n_rows"])
            ev = f["events"][:n]
            offs = f["pruned_offsets"][: n + 1]
            flat = f["pruned_bonds"][: offs[-1]]
            net = read_network(f["network0"])
            net.active = ck["active"][()].astype(bool)
            net.x = ck["positions"][()]
            if "F" in ck.attrs:  # uniaxial: the relaxed transverse stretch at the checkpoint
                net.F = np.asarray(ck.attrs["F"], dtype=float)
            rng = np.random.default_rng()
            rng.bit_generator.state = json.loads(ck.attrs["rng_state"])
            t = float(ck.attrs["t"])
            self.checkpoint = dict(network=net, rng=rng, t=t, event=int(ck.attrs["event"]),
                                   log_t=float(ck.attrs["log_t"]))
        self.rows = array_to_rows(ev)
        self.pruned = [flat[offs[i]:offs[i + 1]] for i in range(n)]
        self.n_written = n
        self._snap_trim = True

    # -- writing ----------------------------------------------------------------------
    def _init_file(self, f, net):
        attrs = {k: ("" if v is None else v) for k, v in self.params.to_dict().items()}
        f.attrs.update(attrs)
        f.attrs.update(format=RUN_FORMAT, format_version=2, package_version=__version__,
                       environment=environment(), status="running", stop_reason="")
        # the strain tensor: the deformation gradient of the box at the start (uniaxial:
        # F_yy relaxes, per row in the column F_yy)
        f.attrs["F"] = np.asarray(net.F_matrix, dtype=float)
        write_network(f.create_group("network0"), net)
        self._create_events(f, np.zeros(0, dtype=RECORD_DTYPE))
        f.create_dataset("pruned_offsets", data=np.zeros(1, np.int64), maxshape=(None,),
                         chunks=(1024,))
        f.create_dataset("pruned_bonds", shape=(0,), maxshape=(None,), chunks=(1024,),
                         dtype=np.int64)
        g = f.create_group("snapshots")
        N, M = net.lattice.n_nodes, net.lattice.n_bonds
        g.create_dataset("event", shape=(0,), maxshape=(None,), chunks=(64,), dtype=np.int64)
        g.create_dataset("positions", shape=(0, N, 2), maxshape=(None, N, 2),
                         chunks=(1, N, 2), dtype=np.float64, compression="gzip")
        g.create_dataset("active", shape=(0, M), maxshape=(None, M), chunks=(1, M),
                         dtype=bool, compression="gzip")

    @staticmethod
    def _create_events(f, data):
        """The ``events`` dataset of :data:`RECORD_DTYPE` holding ``data``, with self-describing
        columns (as the shear records): JSON maps column -> unit / meaning."""
        from .records import COLUMNS
        ev = f.create_dataset("events", data=data, maxshape=(None,), chunks=(256,))
        ev.attrs["description"] = "the record: one row per event (row 0: the initial state)"
        ev.attrs["units"] = json.dumps({c[0]: c[2] for c in COLUMNS})
        ev.attrs["column_descriptions"] = json.dumps({c[0]: c[3] for c in COLUMNS})
        return ev

    def _widen_events(self, f):
        """Rewrite ``events`` in :data:`RECORD_DTYPE` (a resume checked :func:`upgradable`:
        the same fields in the same order, so the cast keeps every value); it runs inside
        :meth:`_commit`, on the copy, so a crash leaves the old file whole."""
        data = f["events"][()].astype(RECORD_DTYPE)
        del f["events"]
        return self._create_events(f, data)

    def _commit(self, edit, *, fresh_network=None):
        """Copy (or, with ``fresh_network``, create), edit the copy, rename it over the
        original: the file on disk is never half-written."""
        import shutil

        tmp = self._tmp
        if fresh_network is None:
            shutil.copyfile(self.path, tmp)
        try:
            with h5py.File(tmp, "w" if fresh_network is not None else "a") as f:
                if fresh_network is not None:
                    self._init_file(f, fresh_network)
                edit(f)
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        finally:
            if os.path.exists(tmp):
                os.remove(tmp)

    def _append_rows(self, f, rows, pruned):
        ev = f["events"]
        if ev.dtype != RECORD_DTYPE:  # resumed from an older (narrower) layout: widen it
            ev = self._widen_events(f)
        n0 = ev.shape[0]
        if n0 > self.n_written:  # resumed: drop rows written after the checkpoint
            n0 = self.n_written
            ev.resize((n0,))
            offs = f["pruned_offsets"]
            offs.resize((n0 + 1,))
            f["pruned_bonds"].resize((int(offs[-1]),))
        new = rows[n0:]
        if new:
            ev.resize((n0 + len(new),))
            ev[n0:] = records_to_array(new)
            offs = f["pruned_offsets"]
            pb = f["pruned_bonds"]
            start = int(offs[-1])
            lens = np.array([len(x) for x in pruned[n0:]], dtype=np.int64)
            offs.resize((n0 + 1 + len(new),))
            offs[n0 + 1:] = start + np.cumsum(lens)
            if lens.sum():
                pb.resize((start + int(lens.sum()),))
                pb[start:] = np.concatenate([np.asarray(x, np.int64) for x in pruned[n0:]])
        self.n_written = len(rows)

    def _checkpoint_edit(self, rows, pruned, runner):
        import json

        def edit(f):
            # the stop conditions may have changed on resume: the file says what ran
            f.attrs.update({k: ("" if v is None else v)
                            for k, v in self.params.to_dict().items()})
            f.attrs["status"] = "running"
            self._append_rows(f, rows, pruned)
            s = f["snapshots"]
            if self._snap_trim:  # resumed: drop later snapshots
                keep = int(np.sum(s["event"][()] <= runner.event))
                for k in ("event", "positions", "active"):
                    s[k].resize(keep, axis=0)
                self._snap_trim = False
            for ev, x, act in runner.snapshots:
                k = s["event"].shape[0]
                for name in ("event", "positions", "active"):
                    s[name].resize(k + 1, axis=0)
                s["event"][k] = ev
                s["positions"][k] = x
                s["active"][k] = act
            if "checkpoint" in f:
                del f["checkpoint"]
            ck = f.create_group("checkpoint")
            ck["positions"] = runner.net.x
            ck["active"] = runner.net.active
            if runner.net.F is not None:
                ck.attrs["F"] = np.asarray(runner.net.F, dtype=float)
            ck.attrs.update(t=runner.t, log_t=runner.log_t, event=runner.event,
                            n_rows=len(rows),
                            rng_state=json.dumps(runner.rng.bit_generator.state))

        return edit

    def start(self, net0, rows, pruned, runner):
        """Create the file: the initial network and the event-0 checkpoint, in one write."""
        self._commit(self._checkpoint_edit(rows, pruned, runner), fresh_network=net0)
        runner.snapshots.clear()

    def flush(self, rows, pruned, runner):
        """Append the new rows and pending snapshots, write the checkpoint, atomically."""
        self._commit(self._checkpoint_edit(rows, pruned, runner))
        runner.snapshots.clear()

    def _keep_rows(self, rows, pruned, status):
        """Record the rows computed so far with ``status``; the checkpoint (the resume
        point) stays as it was, and the rows past it are recomputed by a resume."""
        def edit(f):
            keep = self.n_written
            self._append_rows(f, rows, pruned)
            self.n_written = keep
            f.attrs["status"] = status

        self._commit(edit)

    def fail(self, rows, pruned, message):
        """Record the rows computed so far and the failure; the checkpoint stays as it was."""
        self._keep_rows(rows, pruned, f"failed: {message}")

    def interrupt(self, rows, pruned, message):
        """Record the rows computed so far after a signal; the checkpoint stays as it was
        (a checkpoint at this event could not be resumed bit for bit: the solver state
        it would need is not stored)."""
        self._keep_rows(rows, pruned, f"interrupted: {message}")

    def finish(self, stop_reason):
        def edit(f):
            f.attrs["status"] = "finished"
            f.attrs["stop_reason"] = stop_reason or ""

        self._commit(edit)


def read_run(path) -> dict:
    """Read a severing run: ``{'params', 'records', 'events', 'pruned', 'n_checkpointed',
    'status', 'stop_reason'}``; ``records`` (also under ``events``, the dataset's name) is the
    structured array that :func:`quasistatic.sever` returns as ``SeverResult.records``, of
    :data:`quasistatic.records.RECORD_DTYPE` (files of format_version 1 lack the ``log_t``
    and ``log_dt`` columns)."""
    with open_h5(path, "path") as f:
        if _plain(f.attrs.get("format")) != RUN_FORMAT:
            raise ValueError(f"path: {os.fspath(path)!r} is not a quasistatic severing run")
        attrs = {k: _plain(v) for k, v in f.attrs.items()}
        n = int(f["checkpoint"].attrs["n_rows"]) if "checkpoint" in f else f["events"].shape[0]
        ev = f["events"][()]
        offs = f["pruned_offsets"][()]
        flat = f["pruned_bonds"][()]
    pruned = [flat[offs[i]:offs[i + 1]] for i in range(len(ev))]
    # 'records' is the name SeverResult uses; 'events' (the dataset's name) stays for
    # existing scripts: the same array under both keys
    return dict(params=attrs, records=ev, events=ev, pruned=pruned, n_checkpointed=n,
                status=attrs.get("status"), stop_reason=attrs.get("stop_reason"))


SHEAR_FORMAT = "quasistatic.shear"


def write_shear(path, result, options: dict) -> None:
    """Write an incremental-shear result: attrs (network parameters, options), ``records``
    (:data:`quasistatic.shear.SHEAR_DTYPE`), ``network/`` (at the last strain)."""
    check_output_path(path, "out")
    net = result.network
    tmp = tmp_name(path)
    general = "strain" in result.records.dtype.names  # a deform() result
    mode = getattr(result, "mode", "shear")
    # the mode and the strain tensor (deformation gradient) at the last step
    attrs = {**options, **dict(format=SHEAR_FORMAT, format_version=1, mode=mode,
                               F=np.asarray(net.F_matrix, dtype=float),
                               package_version=__version__, environment=environment(),
                               W=net.lattice.W, z=net.z,
                               kappa=net.kappa, mu=net.mu, n_refined=result.n_refined,
                               **generation_attrs(net))}
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(attrs)
            ds = f.create_dataset("records", data=result.records, maxshape=(None,),
                                  chunks=True)
            from .shear import MODE_COLUMNS, SHEAR_COLUMNS

            cols = MODE_COLUMNS if general else SHEAR_COLUMNS
            # per column (JSON, as compound columns cannot carry attributes themselves)
            ds.attrs["description"] = ("one row per strain step of the incremental shear"
                                       if not general else "one row per strain step of the "
                                       f"incremental {mode} deformation")
            ds.attrs["units"] = json.dumps({k: v[0] for k, v in cols.items()})
            ds.attrs["column_descriptions"] = json.dumps({k: v[1] for k, v in cols.items()})
            write_network(f.create_group("network"), net)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_shear(path, network: bool = False) -> dict:
    """``{'params', 'records'}`` of a shear / deform protocol file, and with ``network`` its
    ``network`` at the last strain (:func:`read_network`)."""
    with open_h5(path, "path") as f:
        if _plain(f.attrs.get("format")) != SHEAR_FORMAT:
            raise ValueError(f"path: {os.fspath(path)!r} is not a quasistatic shear run")
        out = dict(params=dict(f.attrs), records=f["records"][()])
        if network:
            out["network"] = read_network(f["network"])
        return out
