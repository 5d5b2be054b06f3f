"""HDF5 exchange of networks (and, in :mod:`quasistatic.record`, of severing runs).

Network layout (one HDF5 group, by default the file root; see docs/io.md)::

    attrs   format="quasistatic.network", format_version=1, package_version,
            W, Lx, Ly, gamma, mu, kappa, z, n_bonds, n_nodes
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
    box                   (2, 2) float64   h = [[Lx, gamma*Ly], [0, Ly]]

Everything another code needs to recompute the energy is in the arrays; ``lattice_active``
lets :func:`load_network` rebuild the exact :class:`~quasistatic.network.Network`.
"""
from __future__ import annotations

import json
import os

import h5py
import numpy as np

from . import __version__
from .lattice import triangular_lattice
from .network import Network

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
                            n_nodes=net.n_nodes))


def read_network(group: h5py.Group) -> Network:
    """Rebuild the :class:`Network` stored by :func:`write_network`."""
    a = group.attrs
    if a.get("format") != NETWORK_FORMAT:
        raise ValueError(f"{group.file.filename}:{group.name} is not a quasistatic network "
                         f"(format attribute {a.get('format')!r})")
    lat = triangular_lattice(int(a["W"]))
    active = np.asarray(group["lattice_active"][()], dtype=bool)
    net = Network(lat, active, gamma=float(a["gamma"]), mu=float(a["mu"]),
                  kappa=float(a["kappa"]), x=np.asarray(group["positions"][()], dtype=float))
    if not np.array_equal(net.model().bonds, group["bonds"][()]):
        raise ValueError("stored bonds do not match the lattice mask: file is inconsistent")
    return net


def save_network(path, net: Network) -> None:
    """Write ``net`` to a new HDF5 file at ``path`` (written to a temporary, then renamed)."""
    tmp = f"{path}.tmp"
    with h5py.File(tmp, "w") as f:
        write_network(f, net)
    os.replace(tmp, path)


def load_network(path, group: str = "/") -> Network:
    with h5py.File(path, "r") as f:
        return read_network(f[group])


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
               "snapshot_every")


def _check_writable(path) -> None:
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d):
        raise ValueError(f"out: directory {d!r} does not exist")
    if not os.access(d, os.W_OK):
        raise ValueError(f"out: directory {d!r} is not writable")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ValueError(f"out: file {path!r} is not writable")


class RunFile:
    """The HDF5 record of a severing run, always complete on disk.

    Layout (docs/io.md): root attrs = every parameter, ``package_version``, ``status``,
    ``stop_reason``; ``network0/`` the initial network (:func:`write_network`);
    ``events`` an extendable chunked table (one row per event, dtype
    :data:`quasistatic.severing.RECORD_DTYPE`); ``pruned_bonds`` + ``pruned_offsets`` the
    bonds pruned with each event (ragged, CSR style); ``snapshots/positions`` (S, N, 2),
    ``snapshots/active`` (S, M), ``snapshots/event`` (S,); ``checkpoint/`` positions, active
    mask, RNG state (JSON), t, event, number of rows.

    Every flush copies the file, appends to the copy and renames it over the original
    (``os.replace`` is atomic), so a run killed at any moment, SIGKILL included, leaves the
    file of its last checkpoint: readable, and resumable to exactly the same events.
    """

    def __init__(self, path, params, *, resume=False, overwrite=True):
        self.path = os.fspath(path)
        self.params = params
        self.checkpoint = None
        self.rows, self.pruned = [], []
        self.n_written = 0
        _check_writable(self.path)
        if resume:
            self._load_for_resume()
        elif os.path.exists(self.path) and not overwrite:
            raise ValueError(f"out: {self.path!r} exists; resume it or choose another name")

    # -- resume -----------------------------------------------------------------------
    def _load_for_resume(self):
        import json

        from .severing import RECORD_DTYPE

        if not os.path.exists(self.path):
            raise ValueError(f"resume: {self.path!r} does not exist")
        with h5py.File(self.path, "r") as f:
            if f.attrs.get("format") != RUN_FORMAT:
                raise ValueError(f"resume: {self.path!r} is not a quasistatic severing run")
            mine = self.params.to_dict()
            for k in RESUME_KEYS:
                stored = f.attrs[k]
                stored = stored.decode() if isinstance(stored, bytes) else stored
                if stored != mine[k] and not (isinstance(stored, float) and np.isnan(stored)):
                    raise ValueError(f"resume: parameter {k} differs from the stored run "
                                     f"({mine[k]!r} given, {stored!r} stored)")
            if "checkpoint" not in f:
                raise ValueError(f"resume: {self.path!r} has no checkpoint")
            ck = f["checkpoint"]
            n = int(ck.attrs["n_rows"])
            ev = f["events"][:n]
            offs = f["pruned_offsets"][: n + 1]
            flat = f["pruned_bonds"][: offs[-1]]
            net = read_network(f["network0"])
            net.active = ck["active"][()].astype(bool)
            net.x = ck["positions"][()]
            rng = np.random.default_rng()
            rng.bit_generator.state = json.loads(ck.attrs["rng_state"])
            self.checkpoint = dict(network=net, rng=rng, t=float(ck.attrs["t"]),
                                   event=int(ck.attrs["event"]))
        self.rows = [{k: (v.decode() if isinstance(v, bytes) else v.item())
                      for k, v in zip(RECORD_DTYPE.names, r)} for r in ev]
        self.pruned = [flat[offs[i]:offs[i + 1]] for i in range(n)]
        self.n_written = n
        self._snap_trim = True

    # -- writing ----------------------------------------------------------------------
    def write_initial(self, net):
        tmp = self.path + ".tmp"
        with h5py.File(tmp, "w") as f:
            attrs = {k: ("" if v is None else v) for k, v in self.params.to_dict().items()}
            f.attrs.update(attrs)
            f.attrs.update(format=RUN_FORMAT, format_version=1, package_version=__version__,
                           status="running", stop_reason="")
            write_network(f.create_group("network0"), net)
            from .severing import RECORD_DTYPE

            f.create_dataset("events", shape=(0,), maxshape=(None,), chunks=(256,),
                             dtype=RECORD_DTYPE)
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
        os.replace(tmp, self.path)

    def _commit(self, edit):
        """Copy, edit the copy, rename over the original: the file is never half-written."""
        import shutil

        tmp = self.path + ".tmp"
        shutil.copyfile(self.path, tmp)
        with h5py.File(tmp, "a") as f:
            edit(f)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)

    def _append_rows(self, f, rows, pruned):
        from .severing import records_to_array

        ev = f["events"]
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

    def flush(self, rows, pruned, runner):
        """Append the new rows and pending snapshots, write the checkpoint, atomically."""
        import json

        def edit(f):
            self._append_rows(f, rows, pruned)
            s = f["snapshots"]
            if getattr(self, "_snap_trim", False):  # resumed: drop later snapshots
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
            ck.attrs.update(t=runner.t, event=runner.event, n_rows=len(rows),
                            rng_state=json.dumps(runner.rng.bit_generator.state))

        self._commit(edit)
        runner.snapshots.clear()

    def fail(self, rows, pruned, message):
        """Record the rows computed so far and the failure; the checkpoint stays as it was."""
        def edit(f):
            keep = self.n_written
            self._append_rows(f, rows, pruned)
            self.n_written = keep  # rows past the checkpoint are redone on resume
            f.attrs["status"] = f"failed: {message}"

        self._commit(edit)

    def finish(self, stop_reason):
        def edit(f):
            f.attrs["status"] = "finished"
            f.attrs["stop_reason"] = stop_reason or ""

        self._commit(edit)


def read_run(path) -> dict:
    """Read a severing run: ``{'params', 'events', 'pruned', 'status', 'stop_reason'}``."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != RUN_FORMAT:
            raise ValueError(f"{path!r} is not a quasistatic severing run")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
        n = int(f["checkpoint"].attrs["n_rows"]) if "checkpoint" in f else f["events"].shape[0]
        ev = f["events"][()]
        offs = f["pruned_offsets"][()]
        flat = f["pruned_bonds"][()]
    pruned = [flat[offs[i]:offs[i + 1]] for i in range(len(ev))]
    return dict(params=attrs, events=ev, pruned=pruned, n_checkpointed=n,
                status=attrs.get("status"), stop_reason=attrs.get("stop_reason"))


SHEAR_FORMAT = "quasistatic.shear"


def write_shear(path, result, options: dict) -> None:
    """Write an incremental-shear result: attrs (network parameters, options), ``records``
    (:data:`quasistatic.shear.SHEAR_DTYPE`), ``network/`` (at the last strain)."""
    _check_writable(path)
    net = result.network
    tmp = f"{path}.tmp"
    attrs = {**options, **dict(format=SHEAR_FORMAT, format_version=1,
                               package_version=__version__, W=net.lattice.W, z=net.z,
                               kappa=net.kappa, mu=net.mu, n_refined=result.n_refined)}
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(attrs)
            ds = f.create_dataset("records", data=result.records, maxshape=(None,),
                                  chunks=True)
            from .shear import SHEAR_COLUMNS

            # per column (JSON, as compound columns cannot carry attributes themselves)
            ds.attrs["description"] = "one row per strain step of the incremental shear"
            ds.attrs["units"] = json.dumps({k: v[0] for k, v in SHEAR_COLUMNS.items()})
            ds.attrs["column_descriptions"] = json.dumps({k: v[1]
                                                          for k, v in SHEAR_COLUMNS.items()})
            write_network(f.create_group("network"), net)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_shear(path) -> dict:
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != SHEAR_FORMAT:
            raise ValueError(f"{path!r} is not a quasistatic shear run")
        return dict(params=dict(f.attrs), records=f["records"][()])
