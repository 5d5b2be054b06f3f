"""What a quasistatic HDF5 file holds, in a few lines (``quasistatic info FILE.h5 [--json]``).

:func:`describe` reads only attributes and small columns (never snapshots or positions), so
it is fast on large runs and safe on a file a running job is writing (it sees the last
checkpoint: the file is replaced atomically).
"""
from __future__ import annotations

import json
import math

import numpy as np


def json_safe(v):
    """A JSON-safe Python value: NaN/inf -> None, bytes -> str, numpy -> builtin."""
    if isinstance(v, bytes):
        return v.decode(errors="replace")
    if isinstance(v, np.ndarray):
        return [json_safe(x) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _record_table(f):
    for name in ("events", "records"):
        if name in f and getattr(f[name].dtype, "names", None):
            return name, f[name]
    return None, None


def _run_summary(f) -> dict:
    a = f.attrs
    name, ds = _record_table(f)
    out = dict(status=json_safe(a.get("status")),
               stop_reason=json_safe(a.get("stop_reason")),
               parameters={k: json_safe(a[k]) for k in ("W", "z0", "gamma", "kappa", "mu", "c",
                                                        "alpha0", "seed", "mode", "F")
                           if k in a})
    if ds is None:
        return out
    cols = [c for c in ("t", "z", "n_bonds", "relaxed", "sigma_xy") if c in ds.dtype.names]
    rec = ds.fields(cols)[()] if cols else None
    n = len(ds)
    out.update(record=name, rows=n, events=max(n - 1, 0))
    if rec is None or n == 0:
        return out
    relaxed = rec["relaxed"] == 1 if "relaxed" in cols else np.ones(n, bool)
    collapsed = ("n_bonds" in cols and "z" in cols
                 and bool(np.any((rec["n_bonds"] == 0) & (rec["z"] == 0))))
    live = rec["z"] > 0 if collapsed else np.ones(n, bool)
    out.update(relaxed_rows=int(relaxed.sum()), collapsed=collapsed,
               t_final=json_safe(float(rec["t"][-1])) if "t" in cols else None,
               z_range=([json_safe(float(rec["z"][live].max())),
                         json_safe(float(rec["z"][live].min()))] if live.any() else None))
    if "sigma_xy" in cols and (relaxed & live).any():
        r = rec[relaxed & live]  # states of a spanning network (not the collapse record)
        out["sigma_xy_first_last"] = [json_safe(float(r["sigma_xy"][0])),
                                      json_safe(float(r["sigma_xy"][-1]))]
    if "checkpoint" in f:
        ck = f["checkpoint"].attrs
        out["checkpoint"] = dict(event=json_safe(ck.get("event")), t=json_safe(ck.get("t")),
                                 rows=json_safe(ck.get("n_rows")))
    if "snapshots" in f and "event" in f["snapshots"]:
        out["snapshots"] = int(f["snapshots"]["event"].shape[0])
    return out


def describe(path) -> dict:
    """A summary of a quasistatic HDF5 file.

    Returns a JSON-safe dict: ``path``, ``format``, ``package_version``, ``summary`` (what
    the format means: for a severing run its status, stop reason, parameters, events,
    relaxed rows, z range, whether it collapsed, checkpoint and snapshots; for a network its
    size and connectivity; for a shear run its strain range), ``attrs`` (every root
    attribute) and ``datasets`` (``{name: {'dtype', 'shape'}}``; a record's dtype lists its
    columns).
    """
    import h5py

    with h5py.File(path, "r") as f:
        a = f.attrs
        fmt = json_safe(a.get("format"))
        if fmt == "quasistatic.sever":
            summary = _run_summary(f)
        elif fmt == "quasistatic.network":
            summary = {k: json_safe(a[k]) for k in ("W", "z", "n_bonds", "n_nodes", "gamma",
                                                    "kappa", "mu") if k in a}
        elif fmt == "quasistatic.shear":
            rec = f["records"]
            # a deform() record (any mode) has the strain of its mode instead of gamma
            col = "strain" if "strain" in rec.dtype.names else "gamma"
            g = rec.fields(col)[()] if len(rec) else np.zeros(0)
            summary = dict(steps=int(len(rec)), n_refined=json_safe(a.get("n_refined")),
                           **{f"{col}_range": ([json_safe(float(g.min())),
                                                json_safe(float(g.max()))] if len(g) else None)},
                           parameters={k: json_safe(a[k]) for k in ("W", "z", "kappa", "mu",
                                                                    "mode", "F") if k in a})
        elif fmt == "quasistatic.sweep_summary":
            grid = f["grid"][()]
            summary = dict(protocol=json_safe(a.get("protocol")), axis=json_safe(a.get("axis")),
                           grid_points=int(len(grid)), bins=int(len(f["centers"])),
                           runs=int(grid["n_realizations"].sum()),
                           collapsed=(int(grid["n_collapsed"].sum())
                                      if "n_collapsed" in grid.dtype.names else None))
        else:
            summary = {}
        datasets = {}

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dt = obj.dtype
                datasets[name] = dict(dtype=(list(dt.names) if dt.names else str(dt)),
                                      shape=list(obj.shape))

        f.visititems(visit)
        return dict(path=str(path), format=fmt, package_version=json_safe(a.get("package_version")),
                    summary=summary, attrs={k: json_safe(v) for k, v in a.items()},
                    datasets=datasets)


def format_text(d: dict) -> str:
    """The human-readable form of :func:`describe`'s dict."""
    lines = [f"{d['path']}: {d['format'] or 'not a quasistatic file'} "
             f"(quasistatic {d['package_version']})"]
    env = d["attrs"].get("environment")
    if env:  # the versions the numbers were computed with (io.environment)
        try:
            env = ", ".join(f"{k} {v}" for k, v in json.loads(env).items())
        except (TypeError, ValueError):
            pass
        lines.append(f"  {'environment':20s} {env}")
    s = d["summary"]
    for k, v in s.items():
        if isinstance(v, dict):
            v = ", ".join(f"{kk}={vv}" for kk, vv in v.items())
        lines.append(f"  {k:20s} {v}")
    lines.append("  datasets:")
    for name, ds in d["datasets"].items():
        dt = ds["dtype"]
        dt = f"record ({len(dt)} columns)" if isinstance(dt, list) else dt
        lines.append(f"    {name:32s} {dt} {tuple(ds['shape'])}")
    lines.append("  attributes:")
    for k, v in d["attrs"].items():
        lines.append(f"    @{k} = {v}")
    return "\n".join(lines)
