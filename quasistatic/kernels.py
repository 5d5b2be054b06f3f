r"""Compiled (numba) kernels of the stretching and bending terms: the model's hot paths.

The same physics as the pure numpy functions of :mod:`quasistatic.energy`
(:func:`~quasistatic.energy.stretch_local`, :func:`~quasistatic.energy.bend_local`), which stay
the reference the tests compare these kernels with; here each term is evaluated and scattered
onto the nodes in one pass over the bonds or triplets, without the (M, 2, 2) and (T, 4, 4)
temporaries and the dozens of numpy calls per evaluation (measured at W = 64: the numpy
gradient costs ~1 ms and a Hessian assembly ~3.5 ms, mostly call overhead and temporaries).

Conventions (as in :mod:`quasistatic.energy`):

* ``pos`` (N, 2) float64 positions (units l0); ``bonds`` (M, 2) int64 ``(i, j)``;
  ``shift`` (M, 2) the Lees-Edwards image shift of each bond, so ``d = pos[j] - pos[i] + shift``;
  ``k = mu / l0`` (M,) the spring constants, ``l0`` (M,) rest lengths;
* ``trip`` (T, 3) int64 ``(i, j, k)``, ``tshift`` (T, 2, 2) the image shifts of its bond
  vectors ``e1 = pos[j] - pos[i] + tshift[:, 0]``, ``e2 = pos[k] - pos[j] + tshift[:, 1]``;
  ``phi0`` (T,) rest turning angles, ``kb = kappa / lbar`` (T,);
* gradients are flat (2N,) interleaved; local Hessians are node-space blocks flattened row
  major in the local DOF order ``(i_x, i_y, j_x, j_y[, k_x, k_y])``: 16 values per bond, 36 per
  triplet, scattered by ``slots`` (same shape; an entry < 0 is not stored).

Without numba, :data:`AVAILABLE` is False and the model uses the numpy functions.
"""
from __future__ import annotations

import math

import numpy as np

try:
    import numba as _nb
except ImportError:  # pragma: no cover - numba is a dependency; numpy stays the fallback
    _nb = None

AVAILABLE = _nb is not None


def _jit(f):
    if _nb is None:
        return f
    # cache: compiled once per installation (a few seconds), loaded afterwards
    # error_model="numpy": a zero-length bond gives inf/NaN as in numpy (detected by the
    # callers), not a ZeroDivisionError
    return _nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(f)


@_jit
def _wrap(a):
    # the turning angle difference in (-pi, pi], as (dphi + pi) % (2 pi) - pi in energy.py
    t = (a + math.pi) % (2.0 * math.pi)
    if t < 0.0:
        t += 2.0 * math.pi
    return t - math.pi


# ---------------------------------------------------------------------------------------
# stretching
# ---------------------------------------------------------------------------------------
@_jit
def _bond(pos, bonds, shift, b):
    # nodes and bond vector d = x_j - x_i + shift of bond b
    i, j = bonds[b, 0], bonds[b, 1]
    return i, j, pos[j, 0] - pos[i, 0] + shift[b, 0], pos[j, 1] - pos[i, 1] + shift[b, 1]


@_jit
def stretch_energies(pos, bonds, shift, l0, k, out):
    """Per-bond energies ``k/2 (l - l0)^2`` into ``out`` (M,)."""
    for b in range(bonds.shape[0]):
        i, j, dx, dy = _bond(pos, bonds, shift, b)
        ext = math.sqrt(dx * dx + dy * dy) - l0[b]
        out[b] = 0.5 * k[b] * ext * ext
    return out


@_jit
def stretch_energy_grad(pos, bonds, shift, l0, k, grad):
    """Total stretching energy; its gradient is *added* to ``grad`` (2N,)."""
    e = 0.0
    for b in range(bonds.shape[0]):
        i, j, dx, dy = _bond(pos, bonds, shift, b)
        l = math.sqrt(dx * dx + dy * dy)
        ext = l - l0[b]
        e += 0.5 * k[b] * ext * ext
        c = k[b] * ext / l
        gx, gy = c * dx, c * dy
        grad[2 * i] -= gx
        grad[2 * i + 1] -= gy
        grad[2 * j] += gx
        grad[2 * j + 1] += gy
    return e


@_jit
def stretch_hessian_into(pos, bonds, shift, l0, k, psd, slots, data):
    """Add each bond's (4, 4) node-space Hessian to ``data`` at ``slots`` (M, 16).

    ``H_d = k (n n^T + g (I - n n^T))``, ``g = 1 - l0/l`` (``max(g, 0)`` when ``psd``: the
    negative geometric term of a compressed bond dropped); the node block is
    ``[[H_d, -H_d], [-H_d, H_d]]``.
    """
    h = np.empty(4)
    for b in range(bonds.shape[0]):
        i, j, dx, dy = _bond(pos, bonds, shift, b)
        l = math.sqrt(dx * dx + dy * dy)
        nx, ny = dx / l, dy / l
        g = 1.0 - l0[b] / l
        if psd and g < 0.0:
            g = 0.0
        kb = k[b]
        h[0] = kb * (nx * nx + g * (1.0 - nx * nx))
        h[1] = kb * (nx * ny - g * nx * ny)
        h[2] = h[1]
        h[3] = kb * (ny * ny + g * (1.0 - ny * ny))
        for a in range(4):
            for c in range(4):
                s = slots[b, 4 * a + c]
                if s >= 0:
                    v = h[(a % 2) * 2 + (c % 2)]
                    data[s] += v if (a < 2) == (c < 2) else -v
    return data


@_jit
def stretch_residuals(pos, bonds, shift, l0, k, out):
    """Least-squares residuals ``sqrt(k) (l - l0)`` (energy = sum r^2 / 2) into ``out``."""
    for b in range(bonds.shape[0]):
        i, j, dx, dy = _bond(pos, bonds, shift, b)
        out[b] = math.sqrt(k[b]) * (math.sqrt(dx * dx + dy * dy) - l0[b])
    return out


@_jit
def stretch_residual_jtw(pos, bonds, shift, k, w, out):
    """Add ``J^T w`` of the stretching residuals (the gradient of ``sum w_b r_b``) to ``out``."""
    for b in range(bonds.shape[0]):
        i, j, dx, dy = _bond(pos, bonds, shift, b)
        c = w[b] * math.sqrt(k[b]) / math.sqrt(dx * dx + dy * dy)
        out[2 * i] -= c * dx
        out[2 * i + 1] -= c * dy
        out[2 * j] += c * dx
        out[2 * j + 1] += c * dy
    return out


# ---------------------------------------------------------------------------------------
# bending
# ---------------------------------------------------------------------------------------
@_jit
def _triplet(pos, trip, tshift, t):
    i, j, m = trip[t, 0], trip[t, 1], trip[t, 2]
    e1x = pos[j, 0] - pos[i, 0] + tshift[t, 0, 0]
    e1y = pos[j, 1] - pos[i, 1] + tshift[t, 0, 1]
    e2x = pos[m, 0] - pos[j, 0] + tshift[t, 1, 0]
    e2y = pos[m, 1] - pos[j, 1] + tshift[t, 1, 1]
    return i, j, m, e1x, e1y, e2x, e2y


@_jit
def _dphi(e1x, e1y, e2x, e2y, phi0):
    return _wrap(math.atan2(e1x * e2y - e1y * e2x, e1x * e2x + e1y * e2y) - phi0)


@_jit
def bend_energies(pos, trip, tshift, phi0, kb, out):
    """Per-triplet energies ``kb/2 (phi - phi0)^2`` into ``out`` (T,)."""
    for t in range(trip.shape[0]):
        i, j, m, e1x, e1y, e2x, e2y = _triplet(pos, trip, tshift, t)
        dp = _dphi(e1x, e1y, e2x, e2y, phi0[t])
        out[t] = 0.5 * kb[t] * dp * dp
    return out


@_jit
def _scatter_e(out, i, j, m, c, a1x, a1y, a2x, a2y):
    # d(phi)/d(e1) = -a(e1), d(phi)/d(e2) = a(e2); e1 = x_j - x_i, e2 = x_k - x_j
    out[2 * i] += c * a1x
    out[2 * i + 1] += c * a1y
    out[2 * j] -= c * (a1x + a2x)
    out[2 * j + 1] -= c * (a1y + a2y)
    out[2 * m] += c * a2x
    out[2 * m + 1] += c * a2y


@_jit
def bend_energy_grad(pos, trip, tshift, phi0, kb, grad):
    """Total bending energy; its gradient is *added* to ``grad`` (2N,)."""
    e = 0.0
    for t in range(trip.shape[0]):
        i, j, m, e1x, e1y, e2x, e2y = _triplet(pos, trip, tshift, t)
        dp = _dphi(e1x, e1y, e2x, e2y, phi0[t])
        e += 0.5 * kb[t] * dp * dp
        r1 = e1x * e1x + e1y * e1y
        r2 = e2x * e2x + e2y * e2y
        _scatter_e(grad, i, j, m, kb[t] * dp, -e1y / r1, e1x / r1, -e2y / r2, e2x / r2)
    return e


@_jit
def bend_residuals(pos, trip, tshift, phi0, kb, out):
    """Least-squares residuals ``sqrt(kb) (phi - phi0)`` into ``out`` (T,)."""
    for t in range(trip.shape[0]):
        i, j, m, e1x, e1y, e2x, e2y = _triplet(pos, trip, tshift, t)
        out[t] = math.sqrt(kb[t]) * _dphi(e1x, e1y, e2x, e2y, phi0[t])
    return out


@_jit
def bend_residual_jtw(pos, trip, tshift, kb, w, out):
    """Add ``J^T w`` of the bending residuals to ``out`` (2N,)."""
    for t in range(trip.shape[0]):
        i, j, m, e1x, e1y, e2x, e2y = _triplet(pos, trip, tshift, t)
        r1 = e1x * e1x + e1y * e1y
        r2 = e2x * e2x + e2y * e2y
        _scatter_e(out, i, j, m, w[t] * math.sqrt(kb[t]), -e1y / r1, e1x / r1,
                   -e2y / r2, e2x / r2)
    return out


@_jit
def bend_hessian_into(pos, trip, tshift, phi0, kb, psd, slots, data):
    """Add each triplet's (6, 6) node-space Hessian to ``data`` at ``slots`` (T, 36).

    Over the bond vectors ``(e1, e2)``: ``kb J J^T + kb dphi blockdiag(-A(e1), A(e2))`` with
    ``J = (-a(e1), a(e2))``, ``a(e) = (-e_y, e_x)/|e|^2`` and ``A`` the Hessian of the polar
    angle (the second term dropped when ``psd``); mapped to the nodes by the incidence
    ``e1 = x_j - x_i``, ``e2 = x_k - x_j``.
    """
    J = np.empty(4)
    Hb = np.empty((4, 4))
    C = np.array([[-1.0, 0.0], [1.0, -1.0], [0.0, 1.0]])  # node u's weight in (e1, e2)
    for t in range(trip.shape[0]):
        i, j, m, e1x, e1y, e2x, e2y = _triplet(pos, trip, tshift, t)
        dp = _dphi(e1x, e1y, e2x, e2y, phi0[t])
        r1 = e1x * e1x + e1y * e1y
        r2 = e2x * e2x + e2y * e2y
        J[0], J[1] = e1y / r1, -e1x / r1
        J[2], J[3] = -e2y / r2, e2x / r2
        kt = kb[t]
        for a in range(4):
            for c in range(4):
                Hb[a, c] = kt * J[a] * J[c]
        if not psd:
            w = kt * dp
            q1 = r1 * r1
            q2 = r2 * r2
            a1, b1 = 2.0 * e1x * e1y / q1, (e1y * e1y - e1x * e1x) / q1
            a2, b2 = 2.0 * e2x * e2y / q2, (e2y * e2y - e2x * e2x) / q2
            Hb[0, 0] -= w * a1
            Hb[0, 1] -= w * b1
            Hb[1, 0] -= w * b1
            Hb[1, 1] += w * a1
            Hb[2, 2] += w * a2
            Hb[2, 3] += w * b2
            Hb[3, 2] += w * b2
            Hb[3, 3] -= w * a2
        for u in range(3):
            for v in range(3):
                for p in range(2):
                    for q in range(2):
                        s = slots[t, (2 * u + p) * 6 + 2 * v + q]
                        if s >= 0:
                            val = 0.0
                            for s1 in range(2):
                                cu = C[u, s1]
                                if cu == 0.0:
                                    continue
                                for s2 in range(2):
                                    cv = C[v, s2]
                                    if cv != 0.0:
                                        val += cu * cv * Hb[2 * s1 + p, 2 * s2 + q]
                            data[s] += val
    return data
