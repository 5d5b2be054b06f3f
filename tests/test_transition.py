"""Transition estimators on synthetic curves with a known transition."""
import math

import numpy as np
import pytest

from quasistatic.transition import (departure, first_crossing, mean_sem, onset_by_bisection,
                                    peak_location, stress_drop)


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
