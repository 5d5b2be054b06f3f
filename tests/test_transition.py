"""Transition estimators on synthetic curves with a known transition."""
import math

import numpy as np
import pytest

from quasistatic.transition import (departure, first_crossing, mean_sem, onset_by_bisection,
                                    peak_location, stress_drop, transition_z)


def test_peak_location_log_gaussian():
    g = np.geomspace(1e-3, 1, 31)
    gc = 0.137
    y = np.exp(-((np.log(g) - np.log(gc)) ** 2) / 0.5)
    assert peak_location(g, y, log=True) == pytest.approx(gc, rel=1e-2)
    assert math.isnan(peak_location(g, g))  # monotone: no peak inside


def test_first_crossing_of_energy_ratio():
    g = np.geomspace(1e-3, 1, 25)
    gc = 0.21
    frac = 1 / (1 + (g / gc) ** 4)  # H_bend/H_total falls through 1/2 at gc
    assert first_crossing(g, frac, 0.5, log=True) == pytest.approx(gc, rel=5e-3)
    # along decreasing z
    z = np.linspace(3.8, 2.6, 50)
    zc = 3.31
    f = 1 / (1 + np.exp((z - zc) / 0.03))
    assert first_crossing(z, f, 0.5, direction=-1) == pytest.approx(zc, abs=5e-3)
    assert math.isnan(first_crossing(z, f, 2.0))


def test_departure_from_plateau():
    g = np.geomspace(1e-3, 1, 40)
    gc = 0.08
    K = 1e-5 * (1 + (g / gc) ** 3)  # plateau then stiffening; K = 2 x plateau at gc
    assert departure(g, K, factor=2.0) == pytest.approx(gc, rel=2e-2)


def test_stress_drop_on_sigmoid():
    z = np.linspace(3.9, 2.5, 141)
    zc = 3.2
    s = np.exp(np.log(1e-2) + (np.log(1e-7) - np.log(1e-2)) / (1 + np.exp((z - zc) / 0.02)))
    # a second collapse to rounding at low z must not move the estimate
    s2 = np.where(z < 2.8, 1e-16, s)
    # sigma = plateau/10 where the logistic reaches log(10)/log(1e5) = 1/5 of its height
    expect = zc + 0.02 * math.log(4.0)
    assert stress_drop(z, s) == pytest.approx(expect, abs=3e-3)
    assert stress_drop(z, s2) == pytest.approx(expect, abs=3e-3)
    assert math.isnan(stress_drop(z, np.full_like(z, 1e-3)))  # flat: no drop


def test_onset_by_bisection():
    gc = 0.0731
    calls = []

    def stress(g):
        calls.append(g)
        return max(g - gc, 0.0) ** 1.5

    est = onset_by_bisection(stress, 1e-3, 1.0, threshold=1e-12, rtol=1e-4)
    assert est == pytest.approx(gc, rel=1e-3)
    assert len(calls) < 30


def test_mean_sem():
    m, s, n = mean_sem([1.0, 2.0, 3.0, np.nan])
    assert (m, n) == (2.0, 3) and s == pytest.approx(1 / math.sqrt(3))
    assert math.isnan(mean_sem([])[0])


def _records(z, frac, sigma, nonaff):
    dt = np.dtype([("z", float), ("relaxed", np.int8), ("n_bonds", np.int64),
                   ("bend_fraction", float), ("sigma_xy", float), ("sigma_mode", float),
                   ("nonaffinity", float)])
    r = np.zeros(len(z), dt)
    r["z"], r["bend_fraction"], r["sigma_xy"], r["nonaffinity"] = z, frac, sigma, nonaff
    r["sigma_mode"] = sigma[::-1]  # another stress column: must be the one read when named
    r["relaxed"], r["n_bonds"] = 1, 1000
    return r


def test_transition_z_on_a_synthetic_run():
    """The three estimators on one run's records, with the rows that are not states on the
    curve (unrelaxed events between records, the collapse record) left out."""
    z = np.linspace(4.0, 2.6, 141)
    zx, zs, zp = 3.31, 3.2, 3.4
    frac = 1 / (1 + np.exp((z - zx) / 0.03))  # H_bend/H_total rises through 1/2 at zx
    sigma = np.exp(np.log(1e-2)
                   + (np.log(1e-7) - np.log(1e-2)) / (1 + np.exp((z - zs) / 0.02)))
    nonaff = np.exp(-((z - zp) / 0.1) ** 2)
    r = _records(z, frac, sigma, nonaff)
    clean = transition_z(r)
    assert clean["crossover"] == pytest.approx(zx, abs=5e-3)
    assert clean["stress_drop"] == pytest.approx(zs + 0.02 * math.log(4.0), abs=3e-3)
    assert clean["peak_nonaffinity"] == pytest.approx(zp, abs=5e-3)
    # rows that would move every estimator if they entered
    bad = r.copy()
    hi = np.abs(z - 3.7) < 0.05  # before any transition
    bad["bend_fraction"][hi], bad["sigma_xy"][hi], bad["nonaffinity"][hi] = 0.9, 1e-12, 5.0
    bad["relaxed"][hi] = 0  # unrelaxed events: their values are not minima
    end = z > 3.95
    bad["n_bonds"][end] = 0  # a "collapse" at the top: not a state
    bad["sigma_xy"][end] = 1e-20
    got = transition_z(bad)
    for k in clean:
        assert got[k] == pytest.approx(clean[k], abs=2e-3), k
    # with the bad rows read the estimators do move: the filter is what keeps them
    bad["relaxed"], bad["n_bonds"] = 1, 1000
    moved = transition_z(bad)
    assert abs(moved["crossover"] - clean["crossover"]) > 0.1
    assert abs(moved["peak_nonaffinity"] - clean["peak_nonaffinity"]) > 0.1
    # another stress column by name: sigma_mode rises along decreasing z, no drop
    other = transition_z(r, stress="sigma_mode")
    assert math.isnan(other["stress_drop"])
    assert other["crossover"] == clean["crossover"]
