r"""Export a network to LAMMPS, with the bending energy reproduced exactly, and run it there.

:func:`export_lammps` writes ``PREFIX.data`` (atoms, bonds, angles, triclinic box),
``PREFIX.in`` (an input script that runs as written) and, for the exact bending treatment,
``PREFIX.table`` (an ``angle_style table`` file).  Units are LAMMPS ``lj`` with the package's
units: length ``l0``, energy ``mu*l0``, force ``mu``, mass 1 (irrelevant at a minimum).

The model and its LAMMPS form
-----------------------------
Springs ``mu/2 (l - l0)^2/l0`` are ``bond_style harmonic`` with ``K = mu/(2 l0)`` (LAMMPS has
no factor 1/2).  Bending ``kappa/2 phi^2/lbar`` with ``phi`` the turning angle is, in terms of
LAMMPS's angle ``theta = pi - |phi|``, ``K (theta - pi)^2`` with ``K = kappa/(2 lbar)``: the
energy of ``angle_style harmonic`` with ``theta0 = 180``.  Its *force* is not exact:
LAMMPS computes ``dE/dx = dE/dtheta * dtheta/dcos * dcos/dx`` with
``dtheta/dcos = -1/max(sin theta, 0.001)``, so the force of a triplet bent by
``|phi| < asin(0.001)`` is scaled down by ``sin|phi|/0.001``.  The error,
``2 K |phi| (1 - sin|phi|/0.001)``, is at most ``5e-4 K = 2.5e-4 kappa/lbar`` per triplet
(at ``|phi| = 5e-4``; 2.5e-9 at the default kappa = 1e-5, 2.5e-6 at kappa = 1e-2), and
LAMMPS's own minimiser stops off the package's minimum by that much
(``angle="harmonic"``: documented, not corrected).

``angle="exact"`` (the default) keeps the harmonic style for the energy and adds, on a second
angle of the same three atoms, a tabulated force-only correction (``angle_style table``, zero
energy) that cancels the floor: with LAMMPS's ``a = -dE/dtheta / max(sin theta, 0.001)`` the
correction's ``-dE/dtheta`` column is ``2 K u (0.001/sin u - 1)`` for ``u = pi - theta`` with
``sin u < 0.001`` and 0 elsewhere.  It is smooth except for a kink at ``u* = asin(0.001)``;
the table has :data:`TABLE_POINTS` points, chosen so that a node lies within 2.5e-9 rad of
``u*``: linear interpolation is then exact to ``2K * 2.5e-9`` in the bin of the kink, and
to ``< 1e-9 K h^2`` (``h = pi/15708``) elsewhere.  LAMMPS's ``theta = acos(cos)`` loses
digits near 180 degrees, but where the correction acts the force is
``2K (u/sin u) sin(theta)`` with ``sin(theta)`` carried by the bond vectors themselves, so
the error in ``u`` only enters through ``u/sin u ~ 1``.  Measured (tests/test_lammps.py):
forces to 3e-11 at kappa = 1e-2, energies and stress to rounding.

Other differences: LAMMPS finds bond vectors by the closest image (right while every bond
is shorter than half the box, which holds for lattice bonds at moderate strain), and it
reports the pressure ``p_ab = -sigma_ab`` (2D: divided by the area ``Lx*Ly``).  The tilted
box ``xy = gamma*Ly`` may exceed ``Lx/2``: LAMMPS since 22Dec2022 accepts it (with a warning);
older versions need ``box tilt large`` before ``read_data``, which the script then contains
(checked with LAMMPS 20220106 of Debian 12 and 2025.7.22 of PyPI).

Running LAMMPS from Python
--------------------------
:func:`lammps_evaluate` runs an exported input in LAMMPS (``pip install quasistatic[lammps]``:
the ``lammps`` PyPI wheel and the ``mpich`` library it links to) and returns LAMMPS's energy,
stress and forces, so that they can be compared with the package's (tests/test_lammps.py).
"""
from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from . import __version__
from .network import Network

#: LAMMPS's floor on sin(theta) in angle_style harmonic and angle_style table (SMALL)
LAMMPS_SIN_FLOOR = 1e-3
#: points of the correction table, 0..180 degrees: pi/(TABLE_POINTS-1) * 5 is within
#: 2.5e-9 rad of asin(0.001), so the kink of the correction falls on a node
TABLE_POINTS = 15709
ANGLE_MODES = ("exact", "harmonic")


class LammpsFiles(NamedTuple):
    """Paths written by :func:`export_lammps` (``table`` is None without bending)."""

    data: str
    input: str
    table: str | None


def _fmt(v) -> str:
    """Full-precision plain float text (round-trips exactly)."""
    return repr(float(v))


def correction_table(K: float, n: int = TABLE_POINTS) -> np.ndarray:
    """The force-only correction of ``angle_style table`` for one bending stiffness.

    Parameters
    ----------
    K : harmonic prefactor ``kappa/(2 lbar)`` (energy ``K (theta - pi)^2``, units mu*l0).
    n : number of points, evenly spaced from 0 to 180 degrees.

    Returns
    -------
    (n, 3) array of ``theta`` [degrees], energy (0) and ``-dE/dtheta`` [energy per degree,
    as the table format wants], such that harmonic + correction gives the exact force
    ``2 K (pi - theta)/sin(theta)`` times ``dcos/dx`` despite LAMMPS's floor on sin(theta).
    """
    theta = np.linspace(0.0, np.pi, n)
    u = np.pi - theta
    s = np.sin(u)
    # u/sin(u) -> 1 at u = 0 (straight); the correction acts only where sin < floor and on
    # the straight side (u < pi/2): folded-back triplets (theta ~ 0) are not physical here
    ratio = np.ones_like(u)
    nz = s > 0
    ratio[nz] = u[nz] / s[nz]
    mdu = np.where((s < LAMMPS_SIN_FLOOR) & (u < np.pi / 2),
                   2.0 * K * (LAMMPS_SIN_FLOOR * ratio - u), 0.0)
    return np.stack([np.degrees(theta), np.zeros(n), mdu * np.pi / 180.0], axis=1)


def _check_line(tag: str) -> str:
    """A LAMMPS ``print`` of the package's observables (energies, stress = -virial)."""
    q = [("H", "pe"), ("H_stretch", "ebond"), ("H_bend", "eangle"),
         ("sigma_xx", "-c_vir[1]"), ("sigma_yy", "-c_vir[2]"), ("sigma_xy", "-c_vir[4]"),
         ("fmax", "fmax")]
    return f'print "quasistatic-check {tag}: ' + " ".join(f"{k} = $({v}:%.17g)"
                                                        for k, v in q) + '"'


def _check(net: Network, angle: str, minimize: str, ftol: float):
    if angle not in ANGLE_MODES:
        raise ValueError(f"angle must be one of {', '.join(ANGLE_MODES)}, got angle={angle!r}")
    if minimize not in ("fire", "cg", "none"):
        raise ValueError(f"minimize must be 'fire', 'cg' or 'none', got minimize={minimize!r}")
    if not (np.isfinite(ftol) and ftol > 0):
        raise ValueError(f"ftol must be a finite number > 0, got ftol={ftol!r}")
    if net.n_bonds == 0:
        raise ValueError("network: no bonds left, nothing to export")
    m = net.model()
    if len(m.triplets) and np.any(m.phi0 != 0):
        raise ValueError("network: rest angles phi0 != 0 cannot be written as LAMMPS angles "
                         "(LAMMPS's theta is unsigned)")
    return m


def export_lammps(net: Network, prefix, *, angle: str = "exact", minimize: str = "fire",
                  ftol: float = 1e-10, timestep: float = 0.05) -> LammpsFiles:
    """Write ``prefix.data``, ``prefix.in`` (and ``prefix.table``) for LAMMPS.

    Parameters
    ----------
    net : the network, exported at its current positions ``net.x`` (units l0) and strain.
    prefix : path prefix of the files; the input refers to the others by base name, so run
        LAMMPS in their directory (``lmp -in PREFIX.in``).
    angle : 'exact' (harmonic energy + tabulated force correction, see the module notes)
        or 'harmonic' (stock style; force error up to ``5e-4 K`` per triplet bent by
        less than 1e-3 rad).
    minimize : what the script does after printing the state at the exported positions:
        'fire' (LAMMPS's FIRE 2.0), 'cg' (Polak-Ribiere), or 'none'.
    ftol : force tolerance of LAMMPS's ``minimize`` (units mu), on the largest force
        component (``min_modify norm inf``), the package's own criterion.
    timestep : FIRE's initial time step (units l0 sqrt(m/mu), mass 1); FIRE grows it up to
        10x.  The stiffest mode (a spring, stiffness mu/l0 on up to 6 bonds) is stable below
        ~0.5, so the default 0.05 leaves FIRE room (LAMMPS's lj default 0.005 is slow).

    Returns
    -------
    LammpsFiles(data, input, table)
    """
    m = _check(net, angle, minimize, ftol)
    if not (np.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep must be a finite number > 0, got timestep={timestep!r}")
    prefix = os.fspath(prefix)
    box = m.box
    x = net.x
    used = m.used
    ids = np.full(net.lattice.n_nodes, -1)
    ids[used] = np.arange(1, used.sum() + 1)
    # wrap positions into the triclinic cell with integer image flags (exact unwrapping:
    # LAMMPS's x + ix*a + iy*b is the package's position)
    h = box.h
    if h[1, 0] != 0.0:
        raise ValueError("export_lammps: the box has F_yx != 0, which a LAMMPS triclinic box "
                         "(upper triangular) cannot represent; rotate it or use F_yx = 0")
    frac = x @ np.linalg.inv(h).T
    img = np.floor(frac).astype(int)
    xw = x - img @ h.T
    # a general box (deformation gradient F, F_yx = 0): LAMMPS's lengths are those of h
    xy = box.gamma * box.Ly if not box.general else h[0, 1]
    lx, ly = (box.Lx, box.Ly) if not box.general else (h[0, 0], h[1, 1])
    T = len(m.triplets)
    bK, btype = np.unique(np.stack([m.mu / (2 * m.l0), m.l0], 1), axis=0, return_inverse=True)
    btype = btype.ravel()
    aK, atype = np.unique(m.kappa / (2 * m.lbar), return_inverse=True)
    atype = atype.ravel()
    nK = len(aK)
    exact = angle == "exact" and T > 0
    n_angles = 2 * T if exact else T
    n_atypes = (2 * nK if exact else nK) if T else 0
    lines = [f"LAMMPS data file written by quasistatic {__version__} (units lj: l0, mu*l0)",
             "", f"{used.sum()} atoms", f"{len(m.bonds)} bonds", f"{n_angles} angles", "",
             "1 atom types", f"{len(bK)} bond types", f"{n_atypes} angle types", "",
             f"0.0 {_fmt(lx)} xlo xhi", f"0.0 {_fmt(ly)} ylo yhi", "-0.5 0.5 zlo zhi",
             f"{_fmt(xy)} 0.0 0.0 xy xz yz", "", "Masses", "", "1 1.0", "",
             "Atoms # angle", ""]
    for n in np.flatnonzero(used):
        lines.append(f"{ids[n]} 1 1 {_fmt(xw[n, 0])} {_fmt(xw[n, 1])} 0.0 "
                     f"{img[n, 0]} {img[n, 1]} 0")
    lines += ["", "Bond Coeffs # harmonic", ""]
    lines += [f"{t + 1} {_fmt(K)} {_fmt(l0)}" for t, (K, l0) in enumerate(bK)]
    lines += ["", "Bonds", ""]
    lines += [f"{k + 1} {btype[k] + 1} {ids[i]} {ids[j]}" for k, (i, j) in enumerate(m.bonds)]
    if T:
        lines += ["", "Angles", ""]
        tri = ids[m.triplets]
        lines += [f"{k + 1} {atype[k] + 1} {a} {b} {c}" for k, (a, b, c) in enumerate(tri)]
        if exact:  # the same triplets again, with the correction types nK+1..2nK
            lines += [f"{T + k + 1} {nK + atype[k] + 1} {a} {b} {c}"
                      for k, (a, b, c) in enumerate(tri)]
    data = f"{prefix}.data"
    with open(data, "w") as f:
        f.write("\n".join(lines) + "\n")

    table = None
    if exact:
        table = f"{prefix}.table"
        with open(table, "w") as f:
            f.write(f"# quasistatic {__version__}: force-only corrections of angle_style "
                    f"harmonic near theta = 180 (see quasistatic/lammps.py)\n")
            for t, K in enumerate(aK):
                tab = correction_table(K)
                f.write(f"\nQS_BEND_{t + 1}\nN {len(tab)}\n\n")
                f.write("\n".join(f"{i + 1} {_fmt(a)} 0.0 {_fmt(fo)}"
                                  for i, (a, _, fo) in enumerate(tab)))
                f.write("\n")

    # ghost atoms must reach the far end of every bond and of every triplet (two bonds)
    lmax = float(np.linalg.norm(m.bond_vectors(x), axis=1).max())
    cutoff = max(2.0, 2.0 * lmax + 0.5)
    if T == 0:
        angle_style = "angle_style none"
        angle_coeffs = ""
    elif exact:
        angle_style = f"angle_style hybrid harmonic table linear {TABLE_POINTS}"
        angle_coeffs = "\n".join(
            [f"angle_coeff {t + 1} harmonic {_fmt(K)} 180.0" for t, K in enumerate(aK)]
            + [f"angle_coeff {nK + t + 1} table {os.path.basename(table)} QS_BEND_{t + 1}"
               for t in range(nK)])
    else:
        angle_style = "angle_style harmonic"
        angle_coeffs = "\n".join(f"angle_coeff {t + 1} {_fmt(K)} 180.0"
                                 for t, K in enumerate(aK))
    # |xy| > Lx/2: LAMMPS before 22Dec2022 (e.g. Debian's 20220106) stops with "Triclinic box
    # skew is too large" unless told otherwise; later versions accept the box and only say
    # that the box command is ignored
    tilt = ('# |xy| > Lx/2: needed by LAMMPS before 22Dec2022, ignored (with a message) after\n'
            'box tilt large\n') if abs(xy) > 0.5 * box.Lx else ""
    if minimize == "none":
        mini = ""
    else:
        mini = f"""
# relax in LAMMPS; ftol on the largest force component, like quasistatic's ftol
timestep {_fmt(timestep)}
min_style {minimize}
min_modify norm inf
minimize 0.0 {_fmt(ftol)} 1000000 10000000
{_check_line("minimized")}
"""
    script = f"""# LAMMPS input written by quasistatic {__version__}
# energy: mu/2 (l-l0)^2/l0 per bond + kappa/2 (theta-pi)^2/lbar per triplet
# units lj = the package's units: length l0, energy mu*l0, force mu, stress mu/l0 (2D)
# network: W = {net.lattice.W}, z = {net.z:.6g}, gamma = {net.gamma!r}, kappa = {net.kappa!r}, mu = {net.mu!r}
# bending: angle = {angle!r} (see quasistatic/lammps.py for the force error of stock harmonic)
units lj
dimension 2
boundary p p p
atom_style angle
bond_style harmonic
{angle_style}
{tilt}read_data {os.path.basename(data)}
# expected warnings: "Inconsistent image flags" (the bonds of a network that spans the box
# cross it), "Triclinic box skew is large" (gamma > 0.577), "No fixes with time integration"
{angle_coeffs}
pair_style zero 1.0
pair_coeff * *
comm_modify cutoff {cutoff:.6g}
neighbor 0.3 bin
neigh_modify every 1 delay 0 check yes
fix 2d all enforce2d
# the virial part of the pressure only (no kinetic term): sigma_ab = -c_vir[ab]
compute vir all pressure NULL virial
thermo_style custom step pe ebond eangle c_vir[1] c_vir[2] c_vir[4] fmax fnorm
thermo_modify norm no format float %.17g
run 0
{_check_line("exported")}
{mini}"""
    inp = f"{prefix}.in"
    with open(inp, "w") as f:
        f.write(script)
    return LammpsFiles(data, inp, table)


# ---------------------------------------------------------------------------------------
# running LAMMPS (optional: pip install quasistatic[lammps])
# ---------------------------------------------------------------------------------------
def _preload_mpi():
    """Load the mpich wheel's libmpi before the lammps wheel's library needs it.

    The ``lammps`` wheel links to ``libmpi.so.12`` from the ``mpich`` wheel, which sits in
    the environment's ``lib/`` directory, outside the loader's search path; setting
    LD_LIBRARY_PATH after start-up does not help a ``dlopen`` in the same process.
    """
    import ctypes
    import glob
    import sys

    for d in {sys.prefix, sys.base_prefix}:
        for p in sorted(glob.glob(os.path.join(d, "lib", "libmpi.so.12*"))):
            try:
                ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
                return
            except OSError:
                continue


def open_lammps():
    """A silent ``lammps.lammps`` instance, or ImportError with what to install."""
    try:
        import lammps
    except ImportError as e:
        raise ImportError("LAMMPS's Python module is not installed: "
                          "pip install 'quasistatic[lammps]'") from e
    try:
        return lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except OSError:
        _preload_mpi()
        try:
            return lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        except OSError as e:
            raise ImportError(f"LAMMPS's library cannot be loaded ({e}); "
                              f"pip install mpich (or quasistatic[lammps])") from e


def lammps_evaluate(files: LammpsFiles, *, minimize: bool = False) -> dict:
    """Run an exported input in LAMMPS and return its energy, stress and forces.

    Parameters
    ----------
    files : from :func:`export_lammps`.
    minimize : run the script's ``minimize`` too (otherwise only its ``run 0``, i.e. the
        state at the exported positions).

    Returns
    -------
    dict with H, H_stretch, H_bend (units mu*l0), sigma (2, 2) in mu/l0 (= -LAMMPS's
    virial pressure), forces (n_atoms, 2) in mu, positions (n_atoms, 2) unwrapped in l0,
    both in LAMMPS atom-id order (the package's used nodes in index order), and ``fmax``.
    """
    lmp = open_lammps()
    here = os.getcwd()
    try:
        os.chdir(os.path.dirname(os.path.abspath(files.input)))
        with open(files.input) as f:
            lines = f.read().splitlines()
        if not minimize:
            lines = lines[:next(i for i, ln in enumerate(lines) if ln.startswith("run 0")) + 1]
        lmp.commands_list(lines)
        n = lmp.get_natoms()
        f = np.array(lmp.gather_atoms("f", 1, 3)).reshape(n, 3)[:, :2]
        x = np.array(lmp.gather_atoms("x", 1, 3)).reshape(n, 3)[:, :2]
        im = np.array(lmp.gather_atoms("image", 0, 1))
        # LAMMPS packs the image flags into one integer (IMGBITS bits each, offset IMGMAX)
        bits, imax = lmp.extract_setting("IMGBITS"), lmp.extract_setting("IMGMAX")
        mask = (1 << bits) - 1
        ix = (im & mask) - imax
        iy = ((im >> bits) & mask) - imax
        xy = lmp.extract_box()[2]
        lx = lmp.extract_box()[1][0] - lmp.extract_box()[0][0]
        ly = lmp.extract_box()[1][1] - lmp.extract_box()[0][1]
        x = x + np.stack([ix * lx + iy * xy, iy * ly], axis=1)
        ev = lmp.get_thermo
        out = dict(H=ev("pe"), H_stretch=ev("ebond"), H_bend=ev("eangle"), fmax=ev("fmax"),
                   sigma=-np.array([[lmp.extract_compute("vir", 0, 1)[i] for i in row]
                                    for row in ((0, 3), (3, 1))]),
                   forces=f, positions=x)
    finally:
        os.chdir(here)
        lmp.close()
    return out
