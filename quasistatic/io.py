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
