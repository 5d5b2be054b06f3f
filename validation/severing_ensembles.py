"""Shared by severing_vs_boundary.py and paper_figures.py: run (or reuse) ensembles of
severing runs through the sweep machinery, and read them back.

Runs live in one directory (default ``validation/out/severing_runs``); a finished run is never
repeated, so the two scripts share their work and either can be stopped and restarted.
"""
from __future__ import annotations

import os

import numpy as np

from quasistatic.io import read_run
from quasistatic.sweep import GRID_KEYS, load_sweep, run_status, run_sweep

RUN_DIR = os.path.join("validation", "out", "severing_runs")


def ensure(grid: dict, n_seeds: int, options: dict, out=RUN_DIR, workers=None, seed=2026):
    """Run what is missing of the sweep ``grid`` x ``n_seeds``; return {point: [events]}.

    ``point`` is a tuple of the grid values in the order of ``grid``'s keys.
    """
    full_grid = {**grid, **{k: v for k, v in options.items() if k in GRID_KEYS}}
    options = {k: v for k, v in options.items() if k not in GRID_KEYS}
    spec = dict(protocol="sever", seed=seed, n_seeds=n_seeds, grid=full_grid, options=options)
    # one directory per distinct sweep: identical requests (the defaults of both scripts)
    # share their runs, different ones never clash
    import hashlib
    import json

    tag = hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:10]
    d = os.path.join(out, f"W={grid.get('W')}_n={n_seeds}_{tag}")
    run_sweep(spec, d, workers=workers, verbose=True)
    sw = load_sweep(spec)
    res = {}
    for run in sw.runs():
        path = os.path.join(d, run.name)
        if run_status(path) != "finished":
            continue
        key = tuple(run.params[k] for k in grid)
        res.setdefault(key, []).append(read_run(path)["events"])
    return res


def unconverged(tables) -> int:
    return int(sum(np.sum((t["relaxed"] == 1) & (t["converged"] == 0)) for t in tables))
