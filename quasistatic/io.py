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
    box                   (2, 2) float64   h = [[Lx, gamma*Ly], [0, Ly]]

Everything another code needs to recompute the energy is in the arrays; ``lattice_active``
lets :func:`load_network` rebuild the exact :class:`~quasistatic.network.Network`.
"""
from __future__ import annotations

import os

import h5py
import numpy as np

from . import __version__
from .lattice import triangular_lattice
from .network import Network

NETWORK_FORMAT = "quasistatic.network"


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
        group.create_dataset(k, data=np.asarray(v))
    group.attrs.update(dict(format=NETWORK_FORMAT, format_version=1,
                            package_version=__version__, W=net.lattice.W,
                            Lx=m.box.Lx, Ly=m.box.Ly, gamma=net.gamma, mu=net.mu,
                            kappa=net.kappa, z=net.z, n_bonds=net.n_bonds,
                            n_nodes=net.n_nodes, **generation_attrs(net)))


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
                  kappa=float(a["kappa"]), x=np.asarray(group["positions"][()], dtype=float))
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
    tmp = f"{path}.tmp"
    with h5py.File(tmp, "w") as f:
        write_network(f, net)
    os.replace(tmp, path)


def load_network(path, group: str = "/") -> Network:
    with h5py.File(path, "r") as f:
        return read_network(f[group])


# ---------------------------------------------------------------------------------------
# LAMMPS export
# ---------------------------------------------------------------------------------------
def export_lammps(net: Network, prefix) -> tuple[str, str]:
    """Write ``prefix.data`` and ``prefix.in`` for LAMMPS (units lj, 2D, triclinic box).

    Springs become ``bond_style harmonic`` with ``K = mu/(2 l0)`` (LAMMPS has no 1/2) and
    bending triplets ``angle_style harmonic`` with ``K = kappa/(2 lbar)``, ``theta0 = 180``.
    Where this differs from quasistatic (docs/theory.md, "LAMMPS"): LAMMPS measures the
    angle with ``acos`` (its derivative is singular at 180 degrees; LAMMPS floors
    ``sin(theta)`` at 0.001, so forces of nearly straight triplets are slightly off), it
    finds bond vectors by the minimum-image convention (right only while every bond is
    shorter than half the box), and it reports the pressure ``p_ab = -sigma_ab``.
    Returns the two file names.
    """
    m = net.model()
    box = m.box
    x = net.x
    used = m.used
    ids = np.full(net.lattice.n_nodes, -1)
    ids[used] = np.arange(1, used.sum() + 1)
    # wrap positions into the triclinic cell with integer image flags
    h = box.h
    frac = x @ np.linalg.inv(h).T
    img = np.floor(frac).astype(int)
    xw = (frac - img) @ h.T
    xy = box.gamma * box.Ly
    r = lambda v: repr(float(v))  # noqa: E731  (full precision, plain float text)
    # one bond/angle type per distinct coefficient
    bK, btype = np.unique(np.stack([m.mu / (2 * m.l0), m.l0], 1), axis=0, return_inverse=True)
    aK, atype = np.unique(m.kappa / (2 * m.lbar), return_inverse=True)
    lines = ["LAMMPS data file written by quasistatic " + __version__, "",
             f"{used.sum()} atoms", f"{len(m.bonds)} bonds", f"{len(m.triplets)} angles", "",
             "1 atom types", f"{max(len(bK), 1)} bond types", f"{max(len(aK), 1)} angle types",
             "", f"0.0 {r(box.Lx)} xlo xhi", f"0.0 {r(box.Ly)} ylo yhi", "-0.5 0.5 zlo zhi",
             f"{r(xy)} 0.0 0.0 xy xz yz", "", "Masses", "", "1 1.0", "", "Atoms # angle", ""]
    for n in np.flatnonzero(used):
        lines.append(f"{ids[n]} 1 1 {r(xw[n, 0])} {r(xw[n, 1])} 0.0 {img[n, 0]} {img[n, 1]} 0")
    lines += ["", "Bond Coeffs # harmonic", ""]
    lines += [f"{t + 1} {r(K)} {r(l0)}" for t, (K, l0) in enumerate(bK)]
    lines += ["", "Bonds", ""]
    lines += [f"{k + 1} {btype[k] + 1} {ids[i]} {ids[j]}" for k, (i, j) in enumerate(m.bonds)]
    if len(m.triplets):
        lines += ["", "Angle Coeffs # harmonic", ""]
        lines += [f"{t + 1} {r(K)} 180.0" for t, K in enumerate(aK)]
        lines += ["", "Angles", ""]
        lines += [f"{k + 1} {atype[k] + 1} {ids[i]} {ids[j]} {ids[kk]}"
                  for k, (i, j, kk) in enumerate(m.triplets)]
    data = f"{prefix}.data"
    with open(data, "w") as f:
        f.write("\n".join(lines) + "\n")
    script = f"""# LAMMPS input written by quasistatic {__version__}
# energy: mu/2 (l-l0)^2/l0 + kappa/2 (theta-pi)^2/lbar ; see docs/theory.md for differences
units lj
dimension 2
boundary p p p
atom_style angle
box tilt large
read_data {os.path.basename(data)}
bond_style harmonic
angle_style {"harmonic" if len(m.triplets) else "none"}
pair_style zero 1.0
pair_coeff * *
neighbor 0.3 bin
fix 2d all enforce2d
thermo_style custom step pe pxx pyy pxy fmax
thermo_modify norm no
min_style fire
minimize 0.0 1.0e-10 100000 1000000
# quasistatic's stress: sigma_ab = -p_ab (2D: LAMMPS divides by the area)
print "sigma_xy = $(-pxy)"
"""
    inp = f"{prefix}.in"
    with open(inp, "w") as f:
        f.write(script)
    return data, inp


# ---------------------------------------------------------------------------------------
# severing-run record
# ---------------------------------------------------------------------------------------
RUN_FORMAT = "quasistatic.sever"
#: parameters a resumed run must share with the stored one (stop conditions may change)
RESUME_KEYS = ("W", "z0", "gamma", "kappa", "mu", "c", "alpha0", "seed", "ftol", "method",
               "preconditioner", "record_every", "record_dz", "checkpoint_every",
               "snapshot_every", "z_convention")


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
                # runs recorded before z_convention existed used the "pruned" count
                stored = f.attrs.get(k, "pruned") if k == "z_convention" else f.attrs[k]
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
                               kappa=net.kappa, mu=net.mu, n_refined=result.n_refined,
                               **generation_attrs(net))}
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(attrs)
            f.create_dataset("records", data=result.records, maxshape=(None,), chunks=True)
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
