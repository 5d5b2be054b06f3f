r"""Is a severing run's memory in its topology or in its mechanics?

A run relaxes every record warm, from the previous record's minimum, so the state at a record
carries the run's mechanical history; its topology carries the history of the cuts.  This
script rebuilds each record's network from a run file (the starting network from the run's
seed, then every severed and pruned bond in order, checked against the recorded z) and relaxes
it again from the *affine* state by kappa continuation, as a run's cold start is.  Same
topology, no mechanical history: if the crossover of H_bend/H_total = 1/2 moves, the memory is
mechanical; if it stays, it is in the network (docs/validation.md section 3t).

    python validation/replay_history.py RUN.h5 [RUN.h5 ...] --z-range 3.12 3.48

Prints per run the crossover from the run's own records (``warm``: it repeats
:func:`quasistatic.transition.transition_z`) and from the cold relaxations (``cold``), both by
:func:`quasistatic.transition.first_crossing` over the records inside ``--z-range`` (the
window keeps the cost down: every record there is one cold relaxation, ~1-2 s at W = 32),
and the largest difference of H_bend/H_total at one record.  Shear runs only.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

import quasistatic as qs
from quasistatic.severing import initial_network, resume_params
from quasistatic.transition import first_crossing


def topologies(path):
    """First the starting :class:`Network` of the run file ``path``, rebuilt from the run's
    parameters (:func:`quasistatic.severing.initial_network`; positions: the affine state);
    then ``(row, active)`` for every row of the file: the event's record and the lattice
    bonds active after it (bool, one per lattice bond), from the severed and pruned bonds in
    order.  Raises ValueError if the rebuilt start is not the file's."""
    p = resume_params(path)
    if p.mode != "shear":
        raise ValueError(f"{path}: mode {p.mode!r}; only shear runs are replayed")
    run = qs.read_run(path)
    stored = qs.load_network(path, "network0").active
    net0 = initial_network(p)
    if not np.array_equal(net0.active, stored):
        raise ValueError(f"{path}: the network rebuilt from seed {p.seed} is not the run's")
    yield net0
    act = stored.copy()
    for row, gone in zip(run["events"], run["pruned"]):
        if row["severed"] >= 0:
            act[row["severed"]] = False
        act[gone] = False
        yield row, act.copy()


def replay(path, z_lo, z_hi) -> dict:
    """The crossover of one run from its own records (warm) and from cold relaxations of
    the same topologies, over the relaxed records with ``z_lo <= z <= z_hi``."""
    gen = topologies(path)
    net0 = next(gen)
    zs, warm, cold = [], [], []
    for row, active in gen:
        if not row["relaxed"] or not (z_lo <= row["z"] <= z_hi) or row["n_bonds"] == 0:
            continue
        net = net0.copy()
        net.active = active
        if abs(net.z - row["z"]) > 1e-9:
            raise ValueError(f"{path}: event {row['event']}: rebuilt z {net.z} is not the "
                             f"recorded {row['z']}")
        m = net.model()
        res = qs.relax(m, net.x.ravel(), kappa_continuation=net.kappa > 0)
        es, eb = m.energy_terms(res.x)
        tot = float(es.sum() + eb.sum())
        zs.append(float(row["z"]))
        warm.append(float(row["bend_fraction"]))
        cold.append(float(eb.sum()) / tot if tot > 0 else math.nan)
    zs, warm, cold = map(np.array, (zs, warm, cold))
    return dict(file=str(path), records=len(zs),
                warm=first_crossing(zs, warm, 0.5, direction=-1) if len(zs) else math.nan,
                cold=first_crossing(zs, cold, 0.5, direction=-1) if len(zs) else math.nan,
                max_record_diff=float(np.max(np.abs(warm - cold))) if len(zs) else math.nan)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("runs", nargs="+", help="run files (HDF5) of shear severing runs")
    ap.add_argument("--z-range", nargs=2, type=float, default=(0.0, 6.0), metavar=("LO", "HI"),
                    help="only the records with LO <= z <= HI are relaxed again (default all)")
    a = ap.parse_args(argv)
    lo, hi = a.z_range
    if not (0 <= lo < hi <= 6):
        ap.error(f"--z-range must satisfy 0 <= LO < HI <= 6, got {lo} {hi}")
    for p in a.runs:
        try:
            resume_params(p)  # a readable severing run, before any work
        except ValueError as exc:
            ap.error(f"run file: {exc}")
    for p in a.runs:
        print(json.dumps(replay(p, lo, hi)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
