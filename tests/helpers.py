"""Small shared helpers for the tests (independent of the package's own solvers)."""
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def simple_minimize(model, x0, ftol=1e-11, maxiter=400):
    """Damped Newton with a dense-free sparse direct solve on the free DOFs.

    A deliberately plain reference minimiser: regularised Newton step, backtracking on the
    term-by-term energy change.  Good enough for the small networks of the tests.
    """
    x = np.array(x0, dtype=float).ravel()
    free = np.flatnonzero(model.free)
    for it in range(maxiter):
        g = model.gradient(x)
        if np.max(np.abs(g[free])) < ftol:
            return x, it
        p = np.zeros_like(x)
        for psd in (False, True):
            H = model.hessian(x, psd=psd)[free][:, free]
            shift = 1e-12 * H.diagonal().max()
            p[free] = -spla.spsolve((H + shift * sp.identity(len(free))).tocsc(), g[free])
            if np.isfinite(p).all() and p @ g < 0:
                break
        t = 1.0
        while t > 1e-12:
            if model.energy_change(x + t * p, x) < 0 or t * np.abs(p).max() < 1e-14:
                break
            t *= 0.5
        x = x + t * p
    raise RuntimeError("simple_minimize did not converge")
