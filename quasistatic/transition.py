r"""Estimators of the rigidity transition on a curve, and the ensemble average of them.

Each estimator takes a control variable ``x`` (strain ``gamma`` for incremental shear, or
connectivity ``z`` along a severing run) and an observable ``y`` on it, and returns the
transition point, or NaN when the curve does not show one (with the reason in ``why``).

* :func:`peak_location` -- the maximum of ``y`` (e.g. the differential nonaffinity at small
  kappa), refined by a parabola through the three points around it (in ``log x`` when
  ``log=True``).
* :func:`first_crossing` -- where ``y`` first crosses ``level`` along increasing
  (``direction=+1``) or decreasing (``-1``) ``x``, linear interpolation (in ``log x`` when
  asked); e.g. ``H_bend/H_total = 1/2``.
* :func:`departure` -- where ``y`` first exceeds ``factor`` times its plateau, the median of
  its first ``n_plateau`` points (e.g. ``K/kappa`` leaving its bending plateau, factor 2).
* :func:`stress_drop` -- along decreasing ``z``: where ``sigma`` first falls an order of
  magnitude (``factor``) below its starting plateau (median of the first ``n_plateau``
  points), interpolated in ``log sigma``.
* :func:`transition_z` -- all three along one severing run's records (the relaxed states
  that still hold bonds): the crossover ``H_bend/H_total = 1/2``, the stress drop and the
  nonaffinity peak, each against ``z``.
* :func:`onset_by_bisection` -- for kappa = 0: the smallest strain at which a callable
  ``stress(gamma)`` exceeds a threshold, by bisection in ``log gamma``.

:func:`mean_sem` gives the mean and standard error over realizations, ignoring NaNs.
"""
from __future__ import annotations

import math

import numpy as np


def _xform(x, log):
    x = np.asarray(x, dtype=float)
    return np.log(x) if log else x


def _back(u, log):
    return float(np.exp(u)) if log else float(u)


def peak_location(x, y, *, log=False) -> float:
    """Location of the maximum of ``y(x)`` (parabolic refinement); NaN at an end point."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 3:
        return math.nan
    order = np.argsort(x)
    x, y = x[order], y[order]
    k = int(np.argmax(y))
    if k == 0 or k == len(x) - 1:
        return math.nan  # the maximum is at the edge: no peak inside the range
    u = _xform(x[k - 1:k + 2], log)
    c = np.polyfit(u - u[1], y[k - 1:k + 2], 2)
    if c[0] >= 0:
        return _back(u[1], log)
    u0 = -c[1] / (2 * c[0]) + u[1]
    return _back(np.clip(u0, u[0], u[2]), log)


def first_crossing(x, y, level, *, direction=+1, log=False) -> float:
    """First ``x`` (walking in ``direction``) where ``y - level`` changes sign."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    order = np.argsort(x)[:: (1 if direction > 0 else -1)]
    x, y = x[order], y[order]
    s = y - level
    idx = np.flatnonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)
    exact = np.flatnonzero(s == 0)
    if len(exact) and (not len(idx) or exact[0] <= idx[0]):
        return float(x[exact[0]])
    if not len(idx):
        return math.nan
    i = idx[0]
    u = _xform(x[i:i + 2], log)
    w = s[i] / (s[i] - s[i + 1])
    return _back(u[0] + w * (u[1] - u[0]), log)


def departure(x, y, *, factor=2.0, n_plateau=3, log=True) -> float:
    """First ``x`` (increasing) where ``y`` exceeds ``factor`` x its initial plateau."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    order = np.argsort(x)
    x, y = x[order], y[order]
    if len(y) <= n_plateau:
        return math.nan
    plateau = float(np.median(y[:n_plateau]))
    if not plateau > 0:
        return math.nan
    return first_crossing(x, y, factor * plateau, direction=+1, log=log)


def stress_drop(z, sigma, *, factor=10.0, n_plateau=5) -> float:
    """Connectivity of the stress drop along decreasing ``z``: the first ``z`` at which
    ``sigma`` falls below ``1/factor`` of its starting plateau (median of the first
    ``n_plateau`` relaxed records), interpolated in ``log sigma``.

    A threshold relative to the *start* is used because the end of a run is no floor: once
    the bending-dominated network loses its last load path the stress falls to rounding
    (1e-15), far below the bending plateau, and a midpoint between start and end would
    sit at that second collapse instead of at the stretching-to-bending transition.
    """
    z = np.asarray(z, float)
    s = np.asarray(sigma, float)
    ok = np.isfinite(z) & np.isfinite(s)
    z, s = z[ok], s[ok]
    if len(z) <= n_plateau:
        return math.nan
    order = np.argsort(z)[::-1]
    z, s = z[order], s[order]
    plateau = float(np.median(s[:n_plateau]))
    if not plateau > 0:
        return math.nan
    ls = np.log(np.maximum(s, plateau * 1e-300))
    return first_crossing(z, ls, math.log(plateau / factor), direction=-1)


def transition_z(records, *, stress="sigma_xy") -> dict:
    """The transition connectivity along one severing run by each estimator:
    ``{"crossover", "stress_drop", "peak_nonaffinity"}`` (floats, NaN where the run shows
    none).

    ``records`` is a run's record array (``SeverResult.records`` or ``read_run(...)
    ["events"]``) with fields ``relaxed``, ``n_bonds``, ``z``, ``bend_fraction``,
    ``nonaffinity`` and ``stress`` (default ``"sigma_xy"``; e.g. ``"sigma_mode"`` for another
    deformation mode).  Only rows with ``relaxed == 1`` enter (with ``c = 0`` or
    ``event_ftol > 0`` the events between the record points are not minima at ``ftol``, their
    mechanics NaN or loose), and the collapse record (no bond left) is the end of the run, not
    a state on the curve.  ``crossover`` is the first crossing of ``bend_fraction = 1/2`` along
    decreasing ``z``; ``stress_drop`` and ``peak_nonaffinity`` as :func:`stress_drop` and
    :func:`peak_location`.
    """
    r = np.asarray(records)
    r = r[(r["relaxed"] == 1) & (r["n_bonds"] > 0)]
    return dict(
        crossover=first_crossing(r["z"], r["bend_fraction"], 0.5, direction=-1),
        stress_drop=stress_drop(r["z"], r[stress]),
        peak_nonaffinity=peak_location(r["z"], r["nonaffinity"]),
    )


def onset_by_bisection(stress, gamma_lo, gamma_hi, *, threshold=1e-9, rtol=1e-3,
                       maxiter=40) -> float:
    """Smallest strain in ``[gamma_lo, gamma_hi]`` with ``stress(gamma) > threshold``.

    ``stress`` is a callable (it may keep state between calls, e.g. warm starts). Returns
    NaN when the stress already exceeds the threshold at ``gamma_lo`` or never does.
    """
    if stress(gamma_lo) > threshold:
        return math.nan
    if not stress(gamma_hi) > threshold:
        return math.nan
    lo, hi = math.log(gamma_lo), math.log(gamma_hi)
    for _ in range(maxiter):
        if hi - lo < rtol:
            break
        mid = 0.5 * (lo + hi)
        if stress(math.exp(mid)) > threshold:
            hi = mid
        else:
            lo = mid
    return math.exp(0.5 * (lo + hi))


def mean_sem(values) -> tuple[float, float, int]:
    """Mean, standard error of the mean and count of the finite values."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    n = len(v)
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(v[0]), math.nan, 1
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(n)), n
