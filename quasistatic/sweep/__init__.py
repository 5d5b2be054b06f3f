r"""Parameter sweeps and ensembles: grid expansion, executors, resumable runs, reduction.

A sweep is a grid over network and kinetic parameters times ``n_seeds`` realizations per
grid point.  It is described by a TOML file (read with the stdlib :mod:`tomllib`)::

    protocol = "sever"        # key of PROTOCOLS
    seed = 20240601           # the sweep's seed: every run's seed is derived from it
    n_seeds = 8               # realizations per grid point

    [grid]                    # a scalar or a list per key; the grid is the Cartesian product
    W = [16, 32]
    z0 = 3.6
    gamma = 0.2
    kappa = [1e-5, 1e-4]
    c = [0.0, -20.0, 20.0]
    alpha0 = 1.0

    [options]                 # the protocol's other settings, the same for every run
    z_min = 2.4

    [reduce]                  # binning of the ensemble reduction (both optional)
    bins = 40                 # number of bins between the smallest and largest z recorded
    # edges = [2.4, 2.5, ...] # or explicit bin edges

or by the same content as Python arguments (:class:`Sweep`).  :func:`run_sweep` runs it on
local processes (default) or on a Dask distributed cluster, one HDF5 file per run in the
output directory ``DIR``; :func:`reduce_sweep` bins the relaxed records of every run along
``z`` and averages across realizations into ``DIR/summary.h5`` and ``DIR/summary.csv``;
:func:`plot_summary` draws them.  ``quasistatic sweep sweep.toml --out DIR`` does all three.

Reproducibility: the run of grid point ``g`` (its index in the expanded product, the keys
varying in the order of :data:`GRID_KEYS`, the last fastest) and realization ``r`` gets the
seed ``SeedSequence(entropy=seed, spawn_key=(g, r))``, so the files depend neither on the
executor nor on the number of workers nor on the order in which runs finish.  Changing the
grid renumbers its points (hence their seeds): it is a new sweep and needs a new ``DIR``;
raising ``n_seeds`` keeps every existing run and adds new ones.
With ``paired = ["c", ...]`` (grid keys) realization ``r`` keeps one seed along those keys
(common random numbers: for ``sever``, the same initial network at every ``c``), the seed of
its point's index in the grid without them (:meth:`Sweep.seed_index`).

Resumability: a run whose file has ``attrs['status'] == 'finished'`` is never repeated; a
run whose file holds a checkpoint (killed, or failed earlier) continues from it; anything
else starts afresh.  A run that raises is reported (``DIR/failures.json`` with its
parameters and traceback, and a summary on stdout) and does not stop the others.

The package's modules: :mod:`~quasistatic.sweep.protocols` (the registry and the ``sever``
and ``shear`` protocols), :mod:`~quasistatic.sweep.spec` (the description and its
expansion), :mod:`~quasistatic.sweep.execute` (running), :mod:`~quasistatic.sweep.reduce`
(the reduction), :mod:`~quasistatic.sweep.figures` (figures), :mod:`~quasistatic.sweep.cli`
(the command line).  Every name below is importable from ``quasistatic.sweep`` itself.
"""
from .protocols import (GRID_KEYS, PROTOCOLS, ProtocolInfo, _INFO, register_protocol,
                        run_sever, run_shear, run_status)
from .spec import SPEC_KEYS, Run, Sweep, _cast, _fmt, load_sweep, run_seed
from .execute import (SweepInterrupted, SweepReport, _execute, _mismatch, _write_manifest,
                      is_sweep_dir, read_manifest, run_sweep)
from .reduce import SUMMARY_FORMAT, bin_realizations, read_summary, reduce_sweep
from .figures import plot_summary
from .cli import add_sweep_parser, cmd_sweep, main

__all__ = ["GRID_KEYS", "PROTOCOLS", "ProtocolInfo", "register_protocol", "run_sever",
           "run_shear", "run_status", "SPEC_KEYS", "Run", "Sweep", "load_sweep", "run_seed",
           "SweepReport", "SweepInterrupted", "is_sweep_dir", "read_manifest", "run_sweep",
           "SUMMARY_FORMAT",
           "bin_realizations", "read_summary", "reduce_sweep", "plot_summary",
           "add_sweep_parser", "cmd_sweep", "main"]
