"""The schema of a severing run's record: one row per event, its columns, units and meaning.

Both the driver (:mod:`quasistatic.severing`) and the files (:mod:`quasistatic.io`) import
it from here, so the table a run returns and the ``events`` dataset it writes cannot drift
apart.  Units: lengths in ``l0`` (the lattice spacing), stresses in ``mu/l0`` (2D stress:
force per length), energies in ``mu*l0``, time in ``1/alpha0``, tensions in ``mu``.

:data:`COLUMNS` lists ``(name, numpy type, unit, description)``; :data:`RECORD_DTYPE` is the
structured dtype; :data:`MECHANICS` the columns that are NaN where ``relaxed == 0``.
"""
from __future__ import annotations

import numpy as np

#: ``(name, numpy type, unit, one-line description)`` of every column, in table order.
#: ``"1"`` is a pure number, ``""`` a flag, an index or a label.
COLUMNS = [
    ("event", "i8", "", "event number; row 0 is the initial relaxed state"),
    ("t", "f8", "1/alpha0", "time of the event (0 when it underflows, see log_t)"),
    ("dt", "f8", "1/alpha0", "Gillespie waiting time since the previous event (see log_dt)"),
    ("log_alpha_total", "f8", "ln(alpha0)",
     "natural log of the total severing rate the event was drawn from (NaN in row 0)"),
    ("z", "f8", "1", "connectivity 2*n_bonds/n_nodes after the cut and the pruning"),
    ("n_bonds", "i8", "", "bonds left"),
    ("n_nodes", "i8", "", "nodes with at least one bond"),
    ("severed", "i8", "", "lattice index of the severed bond (-1 in row 0)"),
    ("tau_severed", "f8", "mu", "tension of the severed bond before the cut (NaN with c = 0)"),
    ("n_pruned", "i8", "", "bonds pruned with the cut (they no longer carry stress)"),
    ("relaxed", "i1", "", "1 if the network was relaxed and the mechanics columns are set"),
    ("converged", "i1", "",
     "1 if that relaxation met its tolerance: ftol where relaxed = 1; where relaxed = 0 and "
     "solver is set, the event was relaxed only to event_ftol"),
    ("sigma_xx", "f8", "mu/l0", "stress tensor component xx (virial, bonds + bending)"),
    ("sigma_xy", "f8", "mu/l0", "shear stress xy"),
    ("sigma_yx", "f8", "mu/l0", "stress tensor component yx"),
    ("sigma_yy", "f8", "mu/l0", "stress tensor component yy"),
    ("H_stretch", "f8", "mu*l0", "stretching energy"),
    ("H_bend", "f8", "mu*l0", "bending energy"),
    ("H_total", "f8", "mu*l0", "total elastic energy"),
    ("bend_fraction", "f8", "1", "H_bend/H_total"),
    ("nonaffinity", "f8", "1", "nonaffinity Gamma of the relaxed positions"),
    ("fmax", "f8", "mu", "largest force component left by the relaxation"),
    ("solver", "S32", "", "method the relaxation used (up to 32 ASCII characters)"),
    ("nit", "i8", "", "solver iterations"),
    ("cg_iters", "i8", "", "inner conjugate-gradient iterations"),
    ("relax_time", "f8", "s", "wall time of the relaxation (not reproducible)"),
    ("prune_time", "f8", "s", "wall time of the cut and the pruning (not reproducible)"),
    ("log_dt", "f8", "ln(1/alpha0)",
     "natural log of dt, exact also where dt underflows to 0 (-inf in row 0)"),
    ("log_t", "f8", "ln(1/alpha0)",
     "natural log of t, exact also where t underflows to 0 (-inf in row 0)"),
    ("sigma_mode", "f8", "mu/l0",
     "generalized stress (1/A0) dH/deps of the run's mode (shear: sigma_xy)"),
    ("F_yy", "f8", "1",
     "deformation gradient F_yy of the box (uniaxial: the relaxed transverse stretch)"),
]

RECORD_FIELDS = [(name, typ) for name, typ, _, _ in COLUMNS]
RECORD_DTYPE = np.dtype(RECORD_FIELDS)
#: column -> unit, and column -> description (for files and help texts)
UNITS = {name: unit for name, _, unit, _ in COLUMNS}
DESCRIPTIONS = {name: text for name, _, _, text in COLUMNS}
#: bytes of the ``solver`` label; the longest label the solvers compose,
#: ``'fire2+newton+rescue+retry'``, has 25.  Files written before session 16 hold 16 bytes
#: (``'+rescue'`` cut off); :func:`upgradable` says which older layouts a resume widens.
SOLVER_WIDTH = RECORD_DTYPE["solver"].itemsize
#: the columns that hold the mechanics of a relaxed state (NaN where ``relaxed == 0``)
MECHANICS = ["sigma_xx", "sigma_xy", "sigma_yx", "sigma_yy", "H_stretch", "H_bend",
             "H_total", "bend_fraction", "nonaffinity", "fmax", "sigma_mode", "F_yy"]
#: wall-clock columns: they differ between two runs of the same events
TIMING_COLUMNS = ("relax_time", "prune_time")


def records_to_array(rows: list[dict]) -> np.ndarray:
    """The rows (dicts keyed by column name) as a structured array of :data:`RECORD_DTYPE`.

    A missing float column is NaN, a missing integer column 0, a missing ``solver`` empty.
    """
    out = np.zeros(len(rows), dtype=RECORD_DTYPE)
    for name in RECORD_DTYPE.names:
        if name == "solver":
            labels = [str(r.get(name, "")).encode("ascii") for r in rows]
            long = [b for b in labels if len(b) > SOLVER_WIDTH]
            if long:  # numpy would cut it silently; a label that does not fit fails the tests
                raise ValueError(f"solver label {long[0].decode()!r} is longer than the "
                                 f"record's {SOLVER_WIDTH} bytes")
            out[name] = labels
        else:
            out[name] = [r.get(name, np.nan if RECORD_DTYPE[name].kind == "f" else 0)
                         for r in rows]
    return out


def upgradable(dtype: np.dtype) -> bool:
    """True if a file's ``events`` layout ``dtype`` differs from :data:`RECORD_DTYPE` only by
    a narrower ``solver`` column (the 16 bytes of files before session 16), so that a resume
    can rewrite it in the current layout without losing a value."""
    dtype = np.dtype(dtype)
    if dtype == RECORD_DTYPE:
        return True
    if dtype.names != RECORD_DTYPE.names:
        return False
    for name in dtype.names:
        a, b = dtype[name], RECORD_DTYPE[name]
        if name == "solver":
            if not (a.kind == "S" and a.itemsize <= b.itemsize):
                return False
        elif a != b:
            return False
    return True


def array_to_rows(ev: np.ndarray) -> list[dict]:
    """Inverse of :func:`records_to_array`: one dict of plain Python values per row."""
    return [{k: (v.decode() if isinstance(v, bytes) else v.item())
             for k, v in zip(ev.dtype.names, r)} for r in ev]
