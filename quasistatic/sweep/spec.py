"""The sweep description: :class:`Sweep` (grid, realizations, options, reduction settings),
its expansion into :class:`Run` s with seeds derived by grid point (:func:`run_seed`), and
:func:`load_sweep`."""
from __future__ import annotations

import itertools
import os
from dataclasses import dataclass, field

import numpy as np

from .protocols import _INFO, GRID_KEYS, PROTOCOLS, ProtocolInfo

__all__ = ["GRID_KEYS", "SPEC_KEYS", "Run", "Sweep", "run_seed", "load_sweep"]

#: top-level keys of a sweep description
SPEC_KEYS = ("protocol", "seed", "n_seeds", "grid", "options", "reduce", "paired")


def _fmt(v) -> str:
    """Exact, short text of a parameter value for file names (repr of a float is exact)."""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _cast(where: str, v, typ):
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    if typ is str:
        if not isinstance(v, str):
            raise ValueError(f"{where} must be a string, got {v!r}")
        return v
    if isinstance(v, str):
        raise ValueError(f"{where} must be a number, got {v!r}")
    out = typ(v)
    if out != v:
        raise ValueError(f"{where} must be an integer, got {v!r}")
    return out


@dataclass(frozen=True)
class Run:
    """One realization: grid point ``grid_index``, realization ``realization``, derived
    ``seed``, full ``params`` given to the protocol, file ``name`` (inside the sweep dir)."""

    grid_index: int
    realization: int
    seed: int
    params: dict
    name: str


@dataclass
class Sweep:
    """A sweep: ``grid`` (key -> value or list of values, keys in :data:`GRID_KEYS`),
    ``n_seeds`` realizations per grid point, the sweep's ``seed``, the ``protocol`` and its
    ``options``, and the ``reduce`` settings (``bins`` or ``edges``).

    ``paired``: grid keys along which a realization keeps its seed (common random numbers).
    By default every run has its own seed (grid point ``g``, realization ``r``); with
    ``paired = ["c"]`` realization ``r`` gets the same seed at every ``c`` of the grid (the
    other keys fixed), hence, for the ``sever`` protocol, the same initial network and the
    same random stream: differences between ``c`` values of one realization are then paired
    differences, with less scatter than those of independent networks.  The seed is that of
    the point's index in the grid without the paired keys.  Empty (the default): the seeds of
    an unpaired sweep.

    Construction validates everything that can be checked without running: unknown keys,
    empty grid or grid lists, duplicate values, wrong types.  Values a run rejects (say
    ``alpha0 = -1``) are not checked here: that run fails and is reported, the others go on.
    """

    grid: dict
    n_seeds: int = 1
    seed: int = 0
    protocol: str = "sever"
    options: dict = field(default_factory=dict)
    reduce: dict = field(default_factory=dict)
    paired: list = field(default_factory=list)

    def __post_init__(self):
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol: unknown protocol {self.protocol!r}; known: "
                             f"{', '.join(sorted(PROTOCOLS))}")
        if self.protocol not in _INFO:
            raise ValueError(f"protocol: {self.protocol!r} is in PROTOCOLS but was not "
                             f"registered with register_protocol(), so its grid and option "
                             f"keys are unknown")
        info = _INFO[self.protocol]
        if isinstance(self.n_seeds, bool) or not isinstance(self.n_seeds, int) or self.n_seeds < 1:
            raise ValueError(f"n_seeds must be an integer >= 1, got n_seeds={self.n_seeds!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got seed={self.seed!r}")
        if not isinstance(self.grid, dict) or not self.grid:
            raise ValueError("grid: empty; give at least one of " + ", ".join(info.grid_keys))
        grid = {}
        for k, v in self.grid.items():
            if k == "seed":
                raise ValueError("grid: key 'seed' is not a grid key; realizations are set by "
                                 "n_seeds and their seeds derived from the sweep's seed")
            if k not in info.grid_keys:
                raise ValueError(f"grid: unknown key {k!r}; the {self.protocol} grid takes "
                                 f"{', '.join(info.grid_keys)}")
            vals = list(v) if isinstance(v, (list, tuple)) else [v]
            if not vals:
                raise ValueError(f"grid.{k} is an empty list")
            vals = [_cast(f"grid.{k}", x, info.types.get(k, float)) for x in vals]
            if len(set(map(_fmt, vals))) != len(vals):
                raise ValueError(f"grid.{k} has duplicate values: {vals}")
            grid[k] = vals
        # expand in the fixed order of grid_keys: the numbering does not depend on the
        # order in which a TOML file or a dict happens to list the keys
        self.grid = {k: grid[k] for k in info.grid_keys if k in grid}
        opts = {}
        for k, v in (self.options or {}).items():
            if k in info.grid_keys:
                raise ValueError(f"options: {k!r} is a grid key; put it in the grid")
            if k == "seed":
                raise ValueError("options: 'seed' is derived per run; set the sweep's seed")
            if k not in info.option_keys:
                raise ValueError(f"options: unknown key {k!r}; the {self.protocol} protocol "
                                 f"takes {', '.join(info.option_keys)}")
            opts[k] = _cast(f"options.{k}", v, info.types.get(k, float))
            if k == "z_convention":  # refuse a bad convention before any run starts
                from ..network import check_params

                check_params(z_convention=opts[k])
        self.options = opts
        red = dict(self.reduce or {})
        for k in red:
            if k not in ("bins", "edges"):
                raise ValueError(f"reduce: unknown key {k!r}; it takes 'bins' or 'edges'")
        if "bins" in red and "edges" in red:
            raise ValueError("reduce: give either 'bins' or 'edges', not both")
        if "bins" in red:
            b = red["bins"]
            if isinstance(b, bool) or not isinstance(b, int) or b < 1:
                raise ValueError(f"reduce.bins must be an integer >= 1, got {b!r}")
        if "edges" in red:
            e = np.asarray(red["edges"], dtype=float)
            if e.ndim != 1 or len(e) < 2 or not np.all(np.diff(e) > 0):
                raise ValueError("reduce.edges must be >= 2 increasing numbers")
            red["edges"] = [float(x) for x in e]
        self.reduce = red
        pk = self.paired
        if isinstance(pk, str) or not isinstance(pk, (list, tuple)):
            raise ValueError(f"paired must be a list of grid keys, got paired={pk!r}")
        for k in pk:
            if k not in info.grid_keys:
                raise ValueError(f"paired: unknown key {k!r}; the {self.protocol} grid takes "
                                 f"{', '.join(info.grid_keys)}")
        if len(set(pk)) != len(pk):
            raise ValueError(f"paired has duplicate keys: {list(pk)}")
        # stored in grid-key order: the same pairing written in another order is the same sweep
        self.paired = [k for k in info.grid_keys if k in pk]

    # -- construction -----------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict) -> "Sweep":
        """From the content of a sweep TOML file (see the module docstring)."""
        for k in d:
            if k not in SPEC_KEYS:
                raise ValueError(f"sweep: unknown key {k!r}; a sweep takes {', '.join(SPEC_KEYS)}")
        if "grid" not in d:
            raise ValueError("grid: missing; a sweep needs a [grid] table")
        return cls(**d)

    @classmethod
    def from_toml(cls, path) -> "Sweep":
        import tomllib

        if not os.path.isfile(path):
            raise ValueError(f"sweep file {os.fspath(path)!r} does not exist")
        with open(path, "rb") as f:
            try:
                d = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise ValueError(f"sweep file {os.fspath(path)!r}: {exc}") from None
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        d = dict(protocol=self.protocol, seed=self.seed, n_seeds=self.n_seeds,
                 grid=self.grid, options=self.options, reduce=self.reduce)
        if self.paired:  # absent when empty: unpaired sweeps keep their manifests as before
            d["paired"] = list(self.paired)
        return d

    @property
    def info(self) -> ProtocolInfo:
        return _INFO[self.protocol]

    # -- expansion --------------------------------------------------------------------
    def points(self) -> list[dict]:
        """The grid points, in order (``grid_index`` = position in this list)."""
        keys = list(self.grid)
        return [dict(zip(keys, vals)) for vals in itertools.product(*self.grid.values())]

    def seed_index(self, point: dict) -> int:
        """Index of ``point`` in the grid without the :attr:`paired` keys (the ``g`` of its
        seeds; the grid index itself when nothing is paired)."""
        g = 0
        for k, vals in self.grid.items():
            if k in self.paired:
                continue
            g = g * len(vals) + [_fmt(v) for v in vals].index(_fmt(point[k]))
        return g

    def runs(self) -> list[Run]:
        """Every realization of every grid point, grid point major."""
        out = []
        complete = self.info.complete or (lambda p: p)
        for g, point in enumerate(self.points()):
            gs = self.seed_index(point)
            for r in range(self.n_seeds):
                seed = run_seed(self.seed, gs, r)
                params = complete({**self.options, **point, "seed": seed})
                name = "_".join(f"{k}={_fmt(v)}" for k, v in point.items())
                out.append(Run(g, r, seed, params, f"{name}_r={r}_seed={seed}.h5"))
        return out


def run_seed(sweep_seed: int, grid_index: int, realization: int) -> int:
    """Seed of one run: 63 bits of ``SeedSequence(sweep_seed, spawn_key=(g, r))``.

    A function of the three integers only, so it cannot depend on the executor; 63 bits
    so it is stored exactly as an int64 HDF5 attribute.
    """
    ss = np.random.SeedSequence(entropy=sweep_seed, spawn_key=(grid_index, realization))
    return int(ss.generate_state(1, dtype=np.uint64)[0]) >> 1


def load_sweep(spec) -> Sweep:
    """A :class:`Sweep` from a Sweep, a dict, or the path of a TOML file."""
    if isinstance(spec, Sweep):
        return spec
    if isinstance(spec, dict):
        return Sweep.from_dict(spec)
    return Sweep.from_toml(spec)
