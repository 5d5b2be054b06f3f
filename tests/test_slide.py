"""A relaxation that slides along a mechanism for more than 1000 steps reaches its minimum
under the default step cap (docs/performance.md, session 14).

``tests/data/slide_w64.h5`` is a state of a W = 64 study run (kappa = 1e-4, gamma = 0.3,
c = +50, z = 3.51, after its transition; realization 0 of docs/validation.md section 3j):
the minimum of the previous event with the next bond cut.  From there the network slides:
the energy falls by ~1e-12 per step at max |f| ~ 1e-9 for over a thousand LM steps (nodes
move up to 0.76 l0, the reduced Hessian has one negative eigenvalue, -3.5e-8, along the
slide), then it snaps into the minimum.  With the old cap of 1000 steps the relaxation
stopped on the slide (MAXITER, max |f| 9e-9) and the severing driver's retry from the
start left it unconverged; 32 such events cost that run 48 % of its time.
"""
import os

import numpy as np
import pytest

from quasistatic.io import load_network
from quasistatic.solvers import Status, relax
from quasistatic.solvers.relax import NEWTON_MAXITER

DATA = os.path.join(os.path.dirname(__file__), "data", "slide_w64.h5")


def test_the_default_cap_allows_the_long_slide():
    """The cap this file's slide needs (over 1000 steps; the slow test runs the slide)."""
    assert NEWTON_MAXITER > 1000


# ~30-40 s on the 2-core machine: run on purpose (`pytest -m slow tests/test_slide.py`), and
# after any change to the Newton/LM step or its stopping rule
@pytest.mark.slow
def test_a_long_slide_converges_under_the_default_cap():
    net = load_network(DATA)
    m = net.model()
    x0 = net.x.ravel()
    r = relax(m, x0)
    assert r.success and r.status == Status.SUCCESS, r.message
    assert r.fmax < 1e-10
    # the forces of the model itself, and a real descent (not a restart somewhere else)
    assert np.max(np.abs(m.gradient(r.x)[np.asarray(m.free, bool)])) < 1e-10
    assert r.energy < m.energy(x0)
    d = (r.x - x0).reshape(-1, 2)
    assert np.max(np.hypot(d[:, 0], d[:, 1])) < 1.0  # a slide of the nodes, no jump
