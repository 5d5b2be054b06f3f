"""The feedback-shift study's specification: its grid, the windows of its runs, and the sweep
of one block (:func:`block_spec`), of which ``feedback_shift.py`` runs one per (W, z0, gamma,
kappa) point over c.  Why the windows are what they are: the module docstring of
``feedback_shift.py`` and docs/validation.md section 3b."""
from __future__ import annotations

import os

import numpy as np

SEED = 20261215
GAMMAS = (0.05, 0.1, 0.2, 0.3)
CS = (-50.0, -20.0, 0.0, 20.0, 50.0)
KAPPAS = (1e-5, 1e-4)
#: gamma -> (z0, z_min, sigma_min): start, floor and early stop of the runs at that strain
WINDOW = {0.05: (4.2, 3.3, 2e-6), 0.1: (4.1, 3.2, 4e-6), 0.2: (3.9, 2.9, 8e-6),
          0.3: (3.9, 2.5, 2e-5)}
#: realizations per point at --scale 1: more where the shift is
SEEDS = {0.05: 3, 0.1: 3, 0.2: 4, 0.3: 4}
ESTIMATORS = ("crossover", "stress_drop", "peak_nonaffinity")


def window(gamma: float) -> tuple[float, float, float]:
    """(z0, z_min, sigma_min) of the runs at strain ``gamma`` (linear in between the
    tabulated strains; the table's ends outside)."""
    if gamma in WINDOW:
        return WINDOW[gamma]
    g = np.array(sorted(WINDOW))
    vals = np.array([WINDOW[x] for x in g])
    return tuple(float(np.interp(gamma, g, vals[:, j])) for j in range(3))


def block_spec(W, gamma, kappa, cs, n_seeds, *, z0=None, z_min=None, sigma_min=None):
    """The sweep of one block: grid (W, z0, gamma, kappa) x ``cs``, c paired."""
    wz0, wzmin, wsig = window(gamma)
    z0 = wz0 if z0 is None else z0
    opts = dict(z_min=wzmin if z_min is None else z_min,
                sigma_min=wsig if sigma_min is None else sigma_min,
                on_fail="flag", record_dz=0.01)
    return dict(protocol="sever", seed=SEED, n_seeds=int(n_seeds), paired=["c"],
                grid=dict(W=int(W), z0=float(z0), gamma=float(gamma), kappa=float(kappa),
                          c=[float(c) for c in cs]),
                options=opts)


def block_dir(runs, spec) -> str:
    g = spec["grid"]
    cs = ",".join(f"{c:g}" for c in g["c"])
    # a floor other than the window's gets its own directory (the window's keeps the name
    # it always had, so that committed run directories stay valid)
    zmin = spec["options"]["z_min"]
    tail = "" if zmin == window(g["gamma"])[1] else f"_zmin={zmin:g}"
    return os.path.join(runs, f"W={g['W']}_gamma={g['gamma']:g}_kappa={g['kappa']:g}_"
                              f"z0={g['z0']:g}_c={cs}{tail}")


def plan(a) -> list[dict]:
    """The blocks of this call, in order of priority (kappa = 1e-5 first, then gamma =
    0.2, 0.3, 0.1, 0.05; the smallest W first)."""
    Ws = a.W or ([32] + ([64] if a.scale >= 2 else []) + ([128] if a.scale >= 4 else []))
    gammas = a.gamma or [0.2, 0.3, 0.1, 0.05]
    kappas = a.kappa or list(KAPPAS)
    cs = sorted(set([0.0] + list(a.c or CS)))
    specs = []
    for W in sorted(Ws):
        for k in kappas:
            for g in gammas:
                n = a.seeds if a.seeds else max(1, int(round(SEEDS.get(g, 3) * a.scale)))
                for z0 in a.z0 or [None]:
                    specs.append(block_spec(W, g, k, cs, n, z0=z0, z_min=a.z_min))
    return specs
