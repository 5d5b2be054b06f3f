r"""Deformation modes of the periodic box and their linear response (docs/theory.md, section
"General affine deformation").

The box is ``h = F @ h0`` for a 2x2 deformation gradient ``F``
(:class:`~quasistatic.lattice.Box`).  A *mode* is a one-parameter path ``F(eps)``:

=========== ==================================== ============================ =========
mode        ``F(eps)``                           modulus (at eps = 0, isotropic) name
=========== ==================================== ============================ =========
shear       ``[[1, eps], [0, 1]]``               ``G``                        ``G``
pure        ``diag(1 + eps, 1/(1 + eps))``       ``G``  (area preserving)     ``G``
bulk        ``(1 + eps) I``                      ``B``  (isotropic dilation)  ``B``
uniaxial    ``diag(1 + eps, lam)``, ``lam`` with ``E``  (Young's)             ``E``
            ``sigma_yy = 0`` (transverse relaxed)
=========== ==================================== ============================ =========

The generalized stress of a mode is ``s = (1/A0) dH/deps`` along the relaxed path and its
modulus ``M = ds/deps / n_mode`` with ``n_mode = 1, 4, 4, 1`` (so that it is ``G``, ``G``,
``B``, ``E`` of an isotropic solid at eps = 0; energies per reference area ``A0``).  With the
fixed-node derivatives of :class:`~quasistatic.energy.EnergyModel` (``P = dH/dF``,
``D = d2H/dF dF``, ``Xi = d(grad)/dF``) and ``t = F'``::

    d2H/deps2 = t:C:t + P:F'',     C = D - Xi^T H^+ Xi   (the relaxed 4x4 stiffness)

For ``uniaxial`` the transverse stretch ``lam`` is the extra degree of freedom: ``P_yy = 0``
on the path, so ``d lam/d eps = -C_xx,yy / C_yy,yy`` and
``d2H/deps2 = C_xx,xx - C_xx,yy^2 / C_yy,yy``; the differential Poisson ratio is
``nu = -d ln(lam) / d ln(1 + eps)`` (``-d lam/d eps`` at eps = 0).

Simple shear keeps its own code path (:func:`quasistatic.shear.linear_response`); these
functions are the general one.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

MODES = ("shear", "pure", "bulk", "uniaxial")
#: ``(1/A0) d2H/deps2`` divided by this is the mode's modulus (G, G, B, E when isotropic)
MODE_NORM = dict(shear=1.0, pure=4.0, bulk=4.0, uniaxial=1.0)
MODULUS_NAME = dict(shear="G", pure="G", bulk="B", uniaxial="E")
#: largest |eps| accepted (as GAMMA_MAX for shear); the others also need eps > -1
STRAIN_MAX = 100.0


def check_mode(mode) -> str:
    if not isinstance(mode, str) or mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got mode={mode!r}")
    return mode


def check_strain(mode: str, eps, name: str = "strain") -> float:
    """Validate the strain ``eps`` of ``mode``: finite, ``|eps| <= 100`` and, except for
    shear, ``eps > -1`` (the box must not collapse)."""
    check_mode(mode)
    if isinstance(eps, bool) or not isinstance(eps, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(eps).__name__} {eps!r}")
    eps = float(eps)
    lo = -STRAIN_MAX if mode == "shear" else -1.0
    if not (math.isfinite(eps) and lo < eps <= STRAIN_MAX) or (mode == "shear"
                                                                and eps < -STRAIN_MAX):
        rng = f"[-{STRAIN_MAX:g}, {STRAIN_MAX:g}]" if mode == "shear" else \
            f"(-1, {STRAIN_MAX:g}]"
        raise ValueError(f"{name} of mode {mode!r} must be a finite number in {rng}, "
                         f"got {name}={eps}")
    return eps


def deformation_gradient(mode: str, eps: float, transverse: float = 1.0) -> np.ndarray:
    """``F(eps)`` of ``mode``, shape (2, 2); ``transverse`` is ``lam = F_yy`` of uniaxial."""
    check_mode(mode)
    if mode == "shear":
        return np.array([[1.0, eps], [0.0, 1.0]])
    if mode == "pure":
        return np.array([[1.0 + eps, 0.0], [0.0, 1.0 / (1.0 + eps)]])
    if mode == "bulk":
        return np.array([[1.0 + eps, 0.0], [0.0, 1.0 + eps]])
    if not (math.isfinite(transverse) and transverse > 0):
        raise ValueError(f"transverse stretch must be a finite number > 0, got {transverse}")
    return np.array([[1.0 + eps, 0.0], [0.0, float(transverse)]])


def path_derivatives(mode: str, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(dF/deps, d2F/deps2)`` (2, 2) each of the driven path (uniaxial: the xx part only;
    its transverse stretch is relaxed, see :func:`mode_response`)."""
    check_mode(mode)
    z = np.zeros((2, 2))
    if mode == "shear":
        return np.array([[0.0, 1.0], [0.0, 0.0]]), z
    if mode == "pure":
        a = 1.0 + eps
        return np.diag([1.0, -1.0 / a**2]), np.diag([0.0, 2.0 / a**3])
    if mode == "bulk":
        return np.eye(2), z
    return np.diag([1.0, 0.0]), z


def mode_stress(model, x, mode: str, eps: float) -> float:
    """Generalized stress ``s = (1/A0) dH/deps = (1/A0) P : F'`` (units mu/l0) at fixed x
    (at a force-balanced state: along the relaxed path)."""
    dF, _ = path_derivatives(mode, eps)
    return float(np.sum(model.dH_dF(x) * dF) / model.box.area0)


def strain_response(model, x, directions, *, rtol=1e-10, maxiter=50):
    """Relaxed stiffness along strain directions at a minimum ``x``.

    ``directions`` (k, 2, 2): directions ``T_i`` in the space of ``F``.  Returns
    ``(C, dxde, info)``: ``C`` (k, k) ``= T D T^T - (T Xi)^T H^+ (T Xi)`` (units mu*l0, not
    per area), ``dxde`` (k, 2N) the derivative of the equilibrium positions along each
    direction (zero on frozen DOFs), ``info`` the CG iterations.  The solve is as in
    :func:`quasistatic.shear.linear_response` (factorisation-preconditioned CG on the reduced
    exact Hessian, 1e-13 shift against exact floppy modes), one right-hand side per
    direction, one factorisation.
    """
    from .solvers.minimum import reduced_dofs
    from .solvers.precond import Factor

    T = np.asarray(directions, dtype=float).reshape(-1, 4)
    k = len(T)
    D = model.d2H_dF2(x)
    Xi = model.mixed_gradient_F(x)
    C = T @ D @ T.T
    R = T @ Xi  # (k, 2N)
    dofs, _ = reduced_dofs(model)
    dxde = np.zeros((k, model.n_dof))
    if len(dofs) == 0:
        return C, dxde, dict(cg_iters=0)
    H = model.hessian(x, pad_frozen=False).tocsr()[dofs][:, dofs]
    scale = abs(H).sum(axis=1).max()
    Fct = Factor((H + 1e-13 * scale * sp.eye(len(dofs), format="csr")).tocsc())
    M = sla.LinearOperator(H.shape, matvec=Fct.solve)
    iters = 0
    for i in range(k):
        b = R[i, dofs]
        it = [0]

        def cb(_):
            it[0] += 1

        u, _ = sla.cg(H, b, x0=Fct.solve(b), rtol=rtol, maxiter=maxiter, M=M, callback=cb)
        if not np.all(np.isfinite(u)):
            raise FloatingPointError("strain_response: non-finite solution (singular Hessian?)")
        iters += it[0]
        dxde[i, dofs] = -u
        C[i, :] -= R[:, dofs] @ u
    C = 0.5 * (C + C.T)  # symmetric up to the CG tolerance
    return C, dxde, dict(cg_iters=iters)


def mode_response(model, x, mode: str, eps: float, X, **kw) -> dict:
    """Modulus of ``mode`` and the nonaffine velocity at a minimum ``x`` at strain ``eps``.

    Returns a dict: ``modulus`` (units mu/l0; G, G, B or E, see the module table),
    ``d2H`` (``d2H/deps2`` per reference area, un-normalised), ``poisson`` (uniaxial: the
    differential ``-d ln lam / d ln(1 + eps)``; NaN otherwise), ``dlam`` (uniaxial:
    ``d lam/d eps``), ``dxde`` (2N,) and ``affine_velocity`` (N, 2) (``F' @ X``, with the
    transverse part for uniaxial), ``diff_nonaffinity`` ``<|dx/deps - F'X - mean|^2>`` over
    used nodes, ``cg_iters``.
    """
    check_mode(mode)
    A0 = model.box.area0
    F = model.box.F_matrix
    dF, d2F = path_derivatives(mode, eps)
    out = dict(poisson=math.nan, dlam=math.nan)
    if mode == "uniaxial":
        eyy = np.diag([0.0, 1.0])
        C, dx, info = strain_response(model, x, np.stack([dF, eyy]), **kw)
        if C[1, 1] > 1e-12 * max(abs(C[0, 0]), 1e-300):
            dlam = -C[0, 1] / C[1, 1]
            d2 = C[0, 0] - C[0, 1] ** 2 / C[1, 1]
        else:  # no transverse stiffness (floppy): the transverse size is undetermined
            dlam, d2 = math.nan, C[0, 0]
        lam = F[1, 1]
        out.update(dlam=dlam, poisson=-dlam * (1.0 + eps) / lam)
        w = 0.0 if not math.isfinite(dlam) else dlam
        dxde = dx[0] + w * dx[1]
        tang = dF + w * eyy
    else:
        C, dx, info = strain_response(model, x, dF[None], **kw)
        d2 = C[0, 0] + float(np.sum(model.dH_dF(x) * d2F))
        dxde = dx[0]
        tang = dF
    vaff = X @ tang.T
    v = dxde.reshape(-1, 2) - vaff
    v = v[model.used]
    v = v - v.mean(axis=0) if len(v) else v
    out.update(modulus=float(d2 / A0 / MODE_NORM[mode]), d2H=float(d2 / A0), dxde=dxde,
               affine_velocity=vaff, cg_iters=int(info["cg_iters"]),
               diff_nonaffinity=float(np.mean(np.einsum("ij,ij->i", v, v))) if len(v)
               else math.nan)
    return out


def relax_transverse(net, eps: float, relax_fn, *, stol_rel=1e-8, stol_abs=1e-12,
                     max_outer=25):
    """Uniaxial extension at ``eps``: relax the positions and the transverse stretch
    ``lam = F_yy`` until ``|sigma_yy|`` (as ``(1/A0) dH/dF_yy``) vanishes.

    Outer loop (Newton on ``lam``): relax the nodes at fixed ``lam`` with ``relax_fn(model,
    x0) -> result`` (a :func:`quasistatic.solvers.relax` call), then
    ``lam -= P_yy / C_yy,yy`` with the *relaxed* transverse stiffness ``C_yy,yy`` from
    :func:`strain_response`; the positions follow affinely.  Safeguarded: the signs of
    ``P_yy`` seen so far bracket the root, and a step with ``C_yy,yy <= 0`` or outside the
    bracket bisects it (or walks 5 % towards zero transverse stress until it is bracketed).  Stops when
    ``|P_yy|/A0 <= max(stol_rel*|P_xx|/A0, stol_abs)``.  ``net`` is changed in place (its
    ``F`` and positions); ``net.F`` must be uniaxial-shaped.  Returns ``(result, model,
    n_outer, converged)`` with the last relaxation.
    """
    eyy = np.diag([0.0, 1.0])[None]
    res = m = None
    lo, hi = 0.0, math.inf  # bracket of lam: P_yy < 0 at lo (compressed), > 0 at hi
    for n in range(1, max_outer + 1):
        m = net.model()
        res = relax_fn(m, net.x.ravel())
        net.x = res.x.reshape(-1, 2).copy()
        P = m.dH_dF(res.x) / m.box.area0
        tol = max(stol_rel * abs(P[0, 0]), stol_abs)
        if abs(P[1, 1]) <= tol or not res.success:
            return res, m, n, bool(res.success) and abs(P[1, 1]) <= tol
        F = net.F_matrix.copy()
        lam0 = F[1, 1]
        if P[1, 1] > 0:
            hi = min(hi, lam0)
        else:
            lo = max(lo, lam0)
        Cyy = strain_response(m, res.x, eyy)[0][0, 0] / m.box.area0
        lam = lam0 - P[1, 1] / Cyy if Cyy > 0 else math.nan
        if not (lo < lam < hi):
            # safeguard (no positive transverse stiffness, or a step out of the bracket):
            # bisect the bracket, or walk 5 % towards zero transverse stress until bracketed
            if math.isfinite(hi) and lo > 0:
                lam = 0.5 * (lo + hi)
            else:
                lam = lam0 * (0.95 if P[1, 1] > 0 else 1.05)
        F[1, 1] = lam
        net.set_deformation(F, affine=True)
    return res, m, max_outer, False
