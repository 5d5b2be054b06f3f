"""Protocols a sweep can run: the registry (:data:`PROTOCOLS`, :func:`register_protocol`),
the ``sever`` and ``shear`` protocols, and :func:`run_status` of a run file."""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Callable

#: keys a sweep's grid may vary, in the order in which the grid is expanded (last fastest)
GRID_KEYS = ("W", "z0", "gamma", "kappa", "c", "alpha0")


@dataclass(frozen=True)
class ProtocolInfo:
    """What the sweep needs to know about a protocol besides how to run it.

    ``grid_keys``: keys its grid may vary; ``option_keys``: its other settings;
    ``types``: the Python type every numeric key is cast to (names and seeds depend on
    exact values, so ``c = 0`` and ``c = 0.0`` must be the same run); ``complete``:
    ``params -> params`` filling protocol defaults that depend on the grid point;
    ``axis``: the record column the reduction bins along; ``quantities``: the record
    columns it averages; ``read_events``: ``path -> structured array`` of one finished
    run's records (default: the ``events`` table of :func:`quasistatic.io.read_run`).
    """

    grid_keys: tuple
    option_keys: tuple
    types: dict
    complete: Callable[[dict], dict] | None = None
    axis: str = "z"
    quantities: tuple = ("sigma_xy", "bend_fraction", "nonaffinity", "t")
    read_events: Callable | None = None


#: protocol name -> ``fn(params: dict, out_path: str) -> dict | None``.  ``fn`` runs one
#: realization with ``params`` (the grid point, the options and ``seed``) and writes its
#: HDF5 file at ``out_path``: the parameters as root attributes and ``attrs['status']``
#: set to ``'finished'`` when done; it resumes by itself from whatever checkpoint the file
#: holds.  It must be a module-level function (it is pickled by reference to the workers).
#: Its optional return value (e.g. ``{'resumed': True}``) is kept in the sweep report.
PROTOCOLS: dict[str, Callable] = {}
_INFO: dict[str, ProtocolInfo] = {}


def register_protocol(name: str, fn: Callable, info: ProtocolInfo) -> None:
    """Make ``fn`` available as ``protocol = name`` (see :data:`PROTOCOLS`)."""
    PROTOCOLS[name] = fn
    _INFO[name] = info


def run_status(path) -> str | None:
    """Status of a run file: ``None`` (no file), ``'finished'``, ``'unreadable'``, or the
    stored ``attrs['status']`` (``'running'``, ``'failed: ...'``)."""
    import h5py

    if not os.path.exists(path):
        return None
    try:
        with h5py.File(path, "r") as f:
            s = f.attrs.get("status", "")
    except OSError:
        return "unreadable"
    return s.decode() if isinstance(s, bytes) else str(s)


def run_sever(params: dict, out_path) -> dict:
    """The ``sever`` protocol: :func:`quasistatic.severing.sever` of one realization.

    Resumes from the checkpoint in ``out_path`` when there is one (a killed or failed
    run), otherwise starts afresh (an unreadable or checkpoint-less file is replaced).
    """
    import h5py

    from ..io import RUN_FORMAT
    from ..severing import SeverParams, sever

    p = SeverParams(**params).validate()  # bad values raise here, before any file is made
    resume = False
    if os.path.exists(out_path):
        try:
            with h5py.File(out_path, "r") as f:
                resume = f.attrs.get("format") == RUN_FORMAT and "checkpoint" in f
        except OSError:  # never half-written by RunFile, but a user may have left junk
            resume = False
    res = sever(p, out=out_path, resume=resume, progress=False)
    return dict(resumed=resume, stop_reason=res.stop_reason, n_events=len(res.records) - 1)


def _complete_sever(params: dict) -> dict:
    # as `quasistatic sever`: without force feedback the event order does not depend on the
    # mechanics, so relax at 100 records along z instead of after every event; with
    # event_ftol the events between those records are relaxed only to that tolerance
    p = dict(params)
    if "record_dz" not in p and "record_every" not in p and (
            p.get("c", 0.0) == 0 or p.get("gamma", 0.2) == 0
            or (isinstance(p.get("event_ftol"), (int, float)) and p["event_ftol"] > 0)):
        from ..severing import SeverParams

        d = SeverParams()
        p["record_dz"] = (p.get("z0", d.z0) - p.get("z_min", d.z_min)) / 100
    return p


def _sever_info() -> ProtocolInfo:
    from ..severing import SeverParams

    fields = {f.name: f for f in dataclasses.fields(SeverParams)}
    types = {k: {"int": int, "float": float, "str": str}.get(str(f.type), float)
             for k, f in fields.items()}
    options = tuple(k for k in fields if k not in GRID_KEYS and k != "seed")
    return ProtocolInfo(grid_keys=GRID_KEYS, option_keys=options, types=types,
                        complete=_complete_sever, axis="z")


register_protocol("sever", run_sever, _sever_info())


def run_shear(params: dict, out_path) -> dict:
    """The ``shear`` protocol: :func:`quasistatic.shear.run_shear_protocol`."""
    from ..shear import run_shear_protocol

    return run_shear_protocol(params, out_path)


def _read_shear(path):
    from ..shear import read_shear_events

    return read_shear_events(path)


def _shear_info() -> ProtocolInfo:
    from ..shear import SHEAR_PROTOCOL_DEFAULTS

    types = {k: type(v) for k, v in SHEAR_PROTOCOL_DEFAULTS.items()}
    types.update(W=int, z0=float, kappa=float)
    return ProtocolInfo(grid_keys=("W", "z0", "kappa"),
                        option_keys=tuple(k for k in SHEAR_PROTOCOL_DEFAULTS
                                          if k not in ("W", "z0", "kappa")),
                        types=types, axis="gamma",
                        quantities=("sigma_xy", "K", "bend_fraction", "diff_nonaffinity"),
                        read_events=_read_shear)


register_protocol("shear", run_shear, _shear_info())
