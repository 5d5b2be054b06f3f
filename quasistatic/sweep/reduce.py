"""Ensemble reduction: :func:`bin_realizations` (mean and standard error per bin across
realizations), :func:`reduce_sweep` (``summary.h5``/``summary.csv``), :func:`read_summary`."""
from __future__ import annotations

import csv
import json
import os

import numpy as np

from ..plots import collapse_mask
from .execute import read_manifest
from .protocols import run_status

SUMMARY_FORMAT = "quasistatic.sweep_summary"


def bin_realizations(tables: list[np.ndarray], edges, quantities=("sigma_xy", "bend_fraction",
                     "nonaffinity", "t"), axis: str = "z") -> dict:
    """Mean and standard error per bin across realizations.

    Parameters
    ----------
    tables : one record array per realization (dtype
        :data:`~quasistatic.severing.RECORD_DTYPE` or any with the ``axis``, ``relaxed``
        and ``quantities`` fields); only rows with ``relaxed == 1`` are used, and with
        ``axis == 'z'`` not the record of a collapse (z = 0, nothing spans the box: the
        end of a run, not a state at z = 0; :func:`quasistatic.plots.collapse_mask`).
    edges : (B+1,) increasing bin edges along ``axis``; a bin is ``[e_i, e_{i+1})``, the
        last one closed; rows outside are ignored.
    Returns ``{q: {'mean': (B,), 'sem': (B,), 'n': (B,)}}``.  Each realization contributes
    one value per bin, the mean of its finite rows there (so a realization recorded more
    densely does not weigh more); ``mean`` and ``sem = std(ddof=1)/sqrt(n)`` are over the
    ``n`` realizations with a value; NaN where ``n == 0`` (mean) or ``n < 2`` (sem).
    """
    edges = np.asarray(edges, dtype=float)
    B = len(edges) - 1
    R = len(tables)
    out = {}
    per = {q: np.full((R, B), np.nan) for q in quantities}
    for i, ev in enumerate(tables):
        rel = _binnable(ev, axis)
        x = np.asarray(rel[axis], dtype=float)
        k = np.searchsorted(edges, x, side="right") - 1
        k[x == edges[-1]] = B - 1  # the last bin includes its upper edge
        inside = (k >= 0) & (k < B)
        for q in quantities:
            v = np.asarray(rel[q], dtype=float)
            ok = inside & np.isfinite(v)
            cnt = np.bincount(k[ok], minlength=B)
            s = np.bincount(k[ok], weights=v[ok], minlength=B)
            with np.errstate(invalid="ignore", divide="ignore"):
                per[q][i] = np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan)
    for q in quantities:
        a = per[q]
        n = np.sum(np.isfinite(a), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(n > 0, np.nansum(a, axis=0) / np.maximum(n, 1), np.nan)
            dev = np.where(np.isfinite(a), a - mean, 0.0)
            var = np.sum(dev ** 2, axis=0) / np.maximum(n - 1, 1)
            sem = np.where(n > 1, np.sqrt(var / np.maximum(n, 1)), np.nan)
        out[q] = dict(mean=mean, sem=sem, n=n.astype(np.int64))
    return out


def _has_collapse(table) -> bool:
    return bool(collapse_mask(table).any())


def _binnable(table, axis):
    """The rows :func:`bin_realizations` uses: relaxed, and no collapse on a z axis."""
    r = table[table["relaxed"] == 1]
    return r[~collapse_mask(r)] if axis == "z" else r


def sweep_quantities(sw, runs) -> tuple:
    """The record columns a sweep's summary averages: the protocol's, except that a
    ``sever`` sweep with any run under another deformation mode than simple shear (``mode``
    in its grid or options) averages ``sigma_mode`` -- the stress conjugate to that mode's
    strain, which is ``sigma_xy`` in shear -- in place of ``sigma_xy``, which is ~0 under
    bulk dilation and not the stress of the experiment under pure or uniaxial strain."""
    qs = tuple(sw.info.quantities)
    modes = {str(r.params.get("mode", "shear")) for r in runs}
    if sw.protocol == "sever" and modes - {"shear"} and "sigma_xy" in qs:
        qs = tuple("sigma_mode" if q == "sigma_xy" else q for q in qs)
    return qs


def reduce_sweep(out, *, edges=None, bins: int | None = None) -> dict:
    """Bin every finished run of the sweep in ``out`` and write ``summary.h5``/``.csv``.

    Bins: ``edges``, else ``bins`` equal bins (else the sweep's ``[reduce]`` table, else
    40 bins) between the smallest and largest ``z`` of the relaxed records; the columns
    averaged are :func:`sweep_quantities`.  Runs not
    finished (failed, pending) are left out; ``n_realizations`` per grid point says how
    many went in, ``n_collapsed`` how many of them ended in a collapse (nothing left that
    spans the box; its record is left out of z bins and of the z range).  Returns the
    summary as :func:`read_summary` does.
    """
    import h5py

    from .. import __version__
    from ..io import read_run

    sw, runs = read_manifest(out)
    info = sw.info
    axis, quantities = info.axis, sweep_quantities(sw, runs)
    points = sw.points()
    read = info.read_events or (lambda path: read_run(path)["events"])
    tables: list[list[np.ndarray]] = [[] for _ in points]
    for run in runs:
        path = os.path.join(out, run.name)
        if run_status(path) == "finished":
            tables[run.grid_index].append(read(path))
    if edges is None:
        edges = sw.reduce.get("edges")
    if edges is None:
        nb = bins or sw.reduce.get("bins", 40)
        xs = [_binnable(t, axis)[axis] for ts in tables for t in ts]
        xs = np.concatenate(xs) if xs else np.zeros(0)
        if len(xs) == 0:
            raise ValueError(f"{out!r}: no finished run to reduce")
        lo, hi = float(np.min(xs)), float(np.max(xs))
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, nb + 1)
    edges = np.asarray(edges, dtype=float)
    centers = 0.5 * (edges[1:] + edges[:-1])
    G, B = len(points), len(centers)
    res = {q: {s: np.full((G, B), np.nan) for s in ("mean", "sem")} for q in quantities}
    for q in quantities:
        res[q]["n"] = np.zeros((G, B), np.int64)
    for g, ts in enumerate(tables):
        if ts:
            b = bin_realizations(ts, edges, quantities, axis)
            for q in quantities:
                for s in ("mean", "sem", "n"):
                    res[q][s][g] = b[q][s]
    keys = list(sw.grid)
    grid_dtype = [("grid_index", "i8")] + [(k, "i8" if info.types.get(k) is int else "f8")
                                           for k in keys] + [("n_realizations", "i8"),
                                                             ("n_collapsed", "i8")]
    grid = np.zeros(G, dtype=grid_dtype)
    grid["grid_index"] = np.arange(G)
    for k in keys:
        grid[k] = [p[k] for p in points]
    grid["n_realizations"] = [len(t) for t in tables]
    grid["n_collapsed"] = [sum(_has_collapse(x) for x in t) for t in tables]

    h5 = os.path.join(out, "summary.h5")
    tmp = h5 + ".tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs.update(format=SUMMARY_FORMAT, format_version=1, package_version=__version__,
                       protocol=sw.protocol, axis=axis, quantities=json.dumps(list(quantities)),
                       sweep=json.dumps(sw.to_dict()), n_seeds=sw.n_seeds)
        f["edges"] = edges
        f["centers"] = centers
        f["grid"] = grid
        for q in quantities:
            g = f.create_group(q)
            for s in ("mean", "sem", "n"):
                g[s] = res[q][s]
    os.replace(tmp, h5)

    csv_path = os.path.join(out, "summary.csv")
    with open(csv_path + ".tmp", "w", newline="") as fh:
        w = csv.writer(fh)
        cols = ["grid_index", *keys, "n_realizations", "n_collapsed", f"{axis}_lo",
                f"{axis}_hi", axis]
        for q in quantities:
            cols += [f"{q}_mean", f"{q}_sem", f"{q}_n"]
        w.writerow(cols)
        for g in range(G):
            for b in range(B):
                if not any(res[q]["n"][g, b] for q in quantities):
                    continue
                row = [g, *[points[g][k] for k in keys], int(grid["n_realizations"][g]),
                       int(grid["n_collapsed"][g]),
                       repr(float(edges[b])), repr(float(edges[b + 1])), repr(float(centers[b]))]
                for q in quantities:
                    row += [repr(float(res[q]["mean"][g, b])), repr(float(res[q]["sem"][g, b])),
                            int(res[q]["n"][g, b])]
                w.writerow(row)
    os.replace(csv_path + ".tmp", csv_path)
    return read_summary(h5)


def read_summary(path) -> dict:
    """Read ``summary.h5``: ``{'axis', 'edges', 'centers', 'grid', 'quantities',
    q: {'mean', 'sem', 'n'} (each (G, B)), 'sweep'}``."""
    import h5py

    if os.path.isdir(path):
        path = os.path.join(path, "summary.h5")
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != SUMMARY_FORMAT:
            raise ValueError(f"{os.fspath(path)!r} is not a sweep summary")
        qs = json.loads(f.attrs["quantities"])
        d = dict(axis=str(f.attrs["axis"]), edges=f["edges"][()], centers=f["centers"][()],
                 grid=f["grid"][()], quantities=qs, sweep=json.loads(f.attrs["sweep"]))
        for q in qs:
            d[q] = {s: f[q][s][()] for s in ("mean", "sem", "n")}
    return d
