"""The package's FIRE / FIRE 2.0 against a compiled FIRE on the same network (issue 10, item 4).

Scene: ``make_network(W, z, kappa, gamma, seed)`` relaxed to max |f| < 1e-10, one
load-bearing bond (|tension| >= 10% of the largest) cut with ``Network.remove_bonds``, the
model rebuilt; every run starts from the relaxed positions of the uncut network.

Four FIRE runs, same parameters (the package's defaults) and stop rule:

* ``py``   : ``quasistatic.solvers.fire`` on the package's model (what a user runs: the
  compiled FIRE step when numba is installed, the model's compiled gradient);
* ``py(np)``: the same with ``compiled=False`` (fire()'s numpy loop, the bit-exact reference);
* ``py+cg``: ``fire()`` on a problem whose gradient is the C++ one (called through ctypes):
  its ratio to ``c++`` isolates fire()'s own cost from the model's gradient kernel;
* ``c++``  : validation/cfire/fire.cpp, compiled here with ``g++ -O3 -march=native``.

Also printed: the Python loop alone (the gradient replaced by a copy of a fixed vector),
for the compiled step and for the numpy loop.

Printed per W and variant: CPU time per iteration of each (minimum of ``--repeats`` runs of
``--iters`` steps, interleaved, from one process), the ratios to ``c++`` (taken in the same
run; CPU time, as the machine is shared), the gradient's own time per call, and agreement:
positions after 1 to 100 steps, energies and force measures after the fixed number of
steps.  The trajectory check uses a second build, ``-ffp-contract=off
-DCFIRE_NUMPY_ORDER``, whose gradient follows numpy's rounding: with it both codes take
the same steps to the last bit when the Python FIRE runs on the model's numpy reference
path (``model.fast = False``).
The package's compiled gradient and the timed C++ build (FMA contraction) round
differently, and FIRE amplifies any rounding-level difference by ~1.5x per step once
dt = dtmax: the check prints the same growth between two Python runs from starts 1e-15
apart.  At ``--converge-W`` both run to convergence as well (iterations, energy, fmax by
both criteria).

    OMP_NUM_THREADS=1 python validation/bench_fire.py            # W = 32 and 64
    OMP_NUM_THREADS=1 python validation/bench_fire.py --W 64 --iters 5000 --fnorm node

Needs g++; the C++ code is a benchmark reference, not a dependency of the package.
"""
from __future__ import annotations

import argparse
import copy
import ctypes
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

import quasistatic as qs
from quasistatic.solvers.fire import _gradient_into, fire, force_norm

HERE = pathlib.Path(__file__).resolve().parent
SRC = HERE / "cfire" / "fire.cpp"
VARIANTS = ("fire", "fire2")
STATUS_C = {0: "converged", 1: "maxiter", 2: "stalled", 3: "nonfinite"}

# the package's defaults, read off fire()'s signature so both sides use the same values
_KW = fire.__kwdefaults__
FIRE_PARAMS = {k: _KW[k] for k in ("dt", "dtmax", "dtmin", "maxstep", "f_inc", "f_dec",
                                   "alpha0", "f_alpha", "n_delay", "n_uphill_max",
                                   "initial_delay")}


# --------------------------------------------------------------------------- C++ side
def build_library(flags=("-O3", "-march=native")):
    """Compile fire.cpp (with ``flags``) into a temporary directory and load it."""
    cxx = shutil.which(os.environ.get("CXX", "g++"))
    if cxx is None:
        sys.exit("bench_fire: needs g++ (or $CXX)")
    tmp = tempfile.mkdtemp(prefix="cfire_")
    so = os.path.join(tmp, "libcfire.so")
    cmd = [cxx, *flags, "-shared", "-fPIC", str(SRC), "-o", so]
    subprocess.run(cmd, check=True)
    lib = ctypes.CDLL(so)
    P, I64, D = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    lib.cf_energy_gradient.restype = D
    lib.cf_energy_gradient.argtypes = [I64, I64, P, P, P, D, I64, P, P, P, P, P, P, P]
    lib.cf_context.restype = P
    lib.cf_context.argtypes = [I64, I64, P, P, P, D, I64, P, P, P, P]
    lib.cf_context_free.restype = None
    lib.cf_context_free.argtypes = [P]
    lib.cf_gradient.restype = D
    lib.cf_gradient.argtypes = [P, P, P]
    lib.cf_fire.restype = I64
    lib.cf_fire.argtypes = [I64, P, I64, P, P, P, D, I64, P, P, P, P, P, P, P, P, P]
    return lib, " ".join(cmd[:-3] + ["-shared", "-fPIC"])


class CNetwork:
    """The model's arrays in C layout, the compiled energy/gradient and FIRE on them."""

    def __init__(self, lib, model):
        self.lib = lib
        self.n_dof = model.n_dof
        self.free = np.ascontiguousarray(model.free, dtype=np.uint8)
        self.bonds = np.ascontiguousarray(model.bonds, dtype=np.int64)
        self.shift = np.ascontiguousarray(model.shift, dtype=float)
        self.l0 = np.ascontiguousarray(model.l0, dtype=float)
        self.mu = float(model.mu)
        self.trip = np.ascontiguousarray(model.triplets, dtype=np.int64)
        self.tshift = np.ascontiguousarray(model.trip_shift, dtype=float).reshape(-1, 4)
        self.phi0 = np.ascontiguousarray(model.phi0, dtype=float)
        self.kb = np.ascontiguousarray(np.broadcast_to(model.kb, len(self.trip)), dtype=float)
        self._args = (self.n_dof, len(self.bonds), self.bonds.ctypes.data,
                      self.shift.ctypes.data, self.l0.ctypes.data, self.mu, len(self.trip),
                      self.trip.ctypes.data, self.tshift.ctypes.data, self.phi0.ctypes.data,
                      self.kb.ctypes.data)
        self._scratch = np.empty(self.n_dof)
        self.ctx = lib.cf_context(*self._args)

    def __del__(self):
        if getattr(self, "ctx", None):
            self.lib.cf_context_free(self.ctx)
            self.ctx = None

    def energy_gradient(self, x, out=None):
        x = np.ascontiguousarray(x, dtype=float)
        e = self.lib.cf_energy_gradient(*self._args, x.ctypes.data,
                                        None if out is None else out.ctypes.data,
                                        self._scratch.ctypes.data)
        return e, out

    def fire(self, x0, *, variant="fire2", ftol=1e-10, maxiter=200_000, fnorm="component",
             **params):
        p = dict(FIRE_PARAMS, **params)
        x = np.array(x0, dtype=float, copy=True)
        dpar = np.array([p["dt"], p["dtmax"], p["dtmin"], p["maxstep"], p["f_inc"],
                         p["f_dec"], p["alpha0"], p["f_alpha"], ftol])
        ipar = np.array([maxiter, p["n_delay"], p["n_uphill_max"], int(p["initial_delay"]),
                         int(variant == "fire2"), int(fnorm == "node")], dtype=np.int64)
        out = np.zeros(4)
        status = np.zeros(1, dtype=np.int64)
        t0, c0 = time.perf_counter(), time.process_time()
        it = self.lib.cf_fire(self.n_dof, self.free.ctypes.data, *self._args[1:],
                              x.ctypes.data, dpar.ctypes.data, ipar.ctypes.data,
                              out.ctypes.data, status.ctypes.data)
        t, c = time.perf_counter() - t0, time.process_time() - c0
        return dict(x=x, iters=int(it), status=STATUS_C[int(status[0])], energy=out[0],
                    fmax=out[1], dt=out[2], time=t, cpu=c)


class CompiledGradientProblem:
    """A problem for the package's fire() whose gradient is the compiled one.

    It offers ``gradient_into`` (fire()'s buffer fast path), ``gradient`` and ``energy``:
    timing fire() on it measures the Python FIRE loop with a gradient at compiled speed.
    The data pointers of the (few, reused) buffers fire() passes are cached, since
    ``ndarray.ctypes`` costs microseconds per call.
    """

    def __init__(self, cnet, model):
        self.c = cnet
        self.free = model.free
        self.n_dof = model.n_dof
        self._f = cnet.lib.cf_gradient
        self._ctx = cnet.ctx
        self._ptr = {}

    def _p(self, a):
        hit = self._ptr.get(id(a))
        if hit is None or hit[0] is not a:
            if not (a.flags.c_contiguous and a.dtype == np.float64):
                raise ValueError("gradient_into needs contiguous float64 arrays")
            hit = self._ptr[id(a)] = (a, a.ctypes.data)
        return hit[1]

    def gradient_into(self, x, out):
        self._f(self._ctx, self._p(x), self._p(out))
        return out

    def gradient(self, x):
        return self.gradient_into(np.ascontiguousarray(x, dtype=float), np.empty(self.n_dof))

    def energy(self, x):
        return self.c.energy_gradient(x)[0]


# --------------------------------------------------------------------------- scene
def scene(W, z, kappa, gamma, seed):
    net = qs.make_network(W, z, kappa=kappa, gamma=gamma, seed=seed)
    m = net.model()
    r = qs.relax(m, net.x.ravel(), ftol=1e-10)
    if not r.success:
        raise RuntimeError(f"initial relaxation failed: {r.message}")
    tau = m.tensions(r.x)
    cand = np.flatnonzero(np.abs(tau) >= 0.1 * np.abs(tau).max())
    rng = np.random.default_rng(seed)
    bond_idx = np.flatnonzero(net.active)[rng.choice(cand)]
    net.x[:] = r.x.reshape(-1, 2)
    net.remove_bonds([bond_idx])
    model = net.model()
    x0 = r.x.copy()
    info = dict(N=model.n_nodes, bonds=len(model.bonds), triplets=len(model.triplets),
                free=int(model.free.sum()), cut=int(bond_idx),
                fmax0=force_norm(model.gradient(x0), model.free))
    return model, x0, info


def py_fire(problem, x0, variant, iters, ftol, fnorm, compiled=None):
    c0 = time.process_time()
    r = fire(problem, x0, variant=variant, maxiter=iters, ftol=ftol, fnorm=fnorm,
             compiled=compiled, check_minimum=False)
    return dict(x=r.x, iters=int(r.fire_iters), energy=float(r.energy), fmax=float(r.fmax),
                time=float(r.time["total"]), cpu=time.process_time() - c0,
                status=r.message.split(":")[0])


def per_call(f, n, repeats=3):
    """CPU time per call of ``f`` (min over ``repeats`` loops of ``n`` calls)."""
    f()
    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        for _ in range(n):
            f()
        best = min(best, (time.process_time() - c0) / n)
    return best


def trajectories(pairs, model, x0, variant, fnorm, steps=(1, 10, 30, 60, 100)):
    """max |x_py - x_c++| after k steps from the same start, k in ``steps``.

    ``pairs``: label -> (problem for the Python FIRE, CNetwork).  A last row compares the
    Python FIRE with itself started from x0 moved by 1e-15 (random, free DOFs): how fast
    FIRE itself amplifies a rounding-level difference."""
    rows = {name: [] for name in pairs}
    ctrl = "py vs py(x0 + 1e-15)"
    rows[ctrl] = []
    x1 = x0 + 1e-15 * np.random.default_rng(0).standard_normal(len(x0)) * model.free
    for k in steps:
        for name, (prob, cn) in pairs.items():
            a = py_fire(prob, x0, variant, k, 0.0, fnorm)["x"]
            b = cn.fire(x0, variant=variant, ftol=0.0, maxiter=k, fnorm=fnorm)["x"]
            rows[name].append(float(np.abs(a - b).max()))
        a = py_fire(model, x0, variant, k, 0.0, fnorm)["x"]
        b = py_fire(model, x1, variant, k, 0.0, fnorm)["x"]
        rows[ctrl].append(float(np.abs(a - b).max()))
    return steps, rows


def bench_W(libs, W, args):
    lib, lib_exact = libs
    model, x0, info = scene(W, args.z, args.kappa, args.gamma, args.seed)
    cnet = CNetwork(lib, model)
    cnet_exact = CNetwork(lib_exact, model)
    cprob = CompiledGradientProblem(cnet, model)
    print(f"\n=== W = {W}: N = {info['N']} nodes ({info['free']} free DOFs), "
          f"{info['bonds']} bonds, {info['triplets']} triplets; cut bond {info['cut']}, "
          f"max|f| at start {info['fmax0']:.2e}")

    # the energy and gradient agree between the two codes
    g_py = model.gradient(x0)
    e_py = model.energy(x0)
    for name, cn in (("-O3 -march=native", cnet),
                     ("+ -ffp-contract=off -DCFIRE_NUMPY_ORDER", cnet_exact)):
        e_c, g_c = cn.energy_gradient(x0, np.empty(model.n_dof))
        print(f"C++ {name}: gradient max|g_py - g_c| = {np.abs(g_py - g_c).max():.1e} "
              f"(bit-identical entries {np.mean(g_py == g_c):.4f}), energy rel. diff "
              f"{abs(e_py - e_c) / abs(e_py):.1e}")
    ncall = max(50, 20000 // max(1, W))
    buf = np.empty(model.n_dof)
    fast = _gradient_into(model)  # the path fire() calls
    if fast is not None:
        t_gpy = per_call(lambda: fast(x0, buf), ncall)
        how = "buffered (energy_gradient_into / gradient_into)"
    else:
        t_gpy = per_call(lambda: model.gradient(x0), ncall)
        how = "gradient()"
    t_gc = per_call(lambda: cprob.gradient_into(x0, buf), ncall)
    print(f"gradient per call (CPU), as fire() calls it: package {t_gpy * 1e6:.1f} us "
          f"[{how}], C++ through ctypes {t_gc * 1e6:.1f} us")

    # the Python FIRE loop alone: a problem whose gradient is a copy of a fixed vector
    g_fixed = np.where(model.free, model.gradient(x0), 0.0)

    class Fixed:
        free, n_dof = model.free, model.n_dof

        def gradient_into(self, x, out):
            out[:] = g_fixed
            return out

        def energy(self, x):
            return 0.0

    t_copy = per_call(lambda: Fixed().gradient_into(x0, buf), ncall)
    loop, loop_np = {}, {}
    for variant in VARIANTS:
        for d, comp in ((loop, None), (loop_np, False)):
            d[variant] = min(py_fire(Fixed(), x0, variant, args.iters, 0.0, args.fnorm,
                                     compiled=comp)["cpu"]
                             for _ in range(args.repeats)) / args.iters - t_copy
    print("Python FIRE loop alone (gradient replaced by a copy, copy subtracted): "
          + ", ".join(f"{v} {t * 1e6:.1f} us/iter" for v, t in loop.items())
          + "; numpy loop (compiled=False): "
          + ", ".join(f"{v} {t * 1e6:.1f} us/iter" for v, t in loop_np.items()))

    rows = []
    for variant in VARIANTS:
        pairs = {"package vs c++": (model, cnet)}
        if getattr(model, "fast", False):
            ref = copy.copy(model)
            ref.fast = False  # the model's numpy reference path
            pairs["numpy model vs c++ no-FMA"] = (ref, cnet_exact)
        else:
            pairs["package vs c++ no-FMA"] = (model, cnet_exact)
        steps, traj = trajectories(pairs, model, x0, variant, args.fnorm)
        # per-iteration CPU time: interleaved repeats; the ratios use the minima
        ts = {"py": [], "py(np)": [], "py+cg": [], "c++": []}
        last = {}
        for _ in range(args.repeats):
            last["py"] = py_fire(model, x0, variant, args.iters, args.ftol, args.fnorm)
            last["py(np)"] = py_fire(model, x0, variant, args.iters, args.ftol, args.fnorm,
                                     compiled=False)
            last["py+cg"] = py_fire(cprob, x0, variant, args.iters, args.ftol, args.fnorm)
            last["c++"] = cnet.fire(x0, variant=variant, ftol=args.ftol, maxiter=args.iters,
                                    fnorm=args.fnorm)
            for k, r in last.items():
                ts[k].append(r["cpu"] / max(1, r["iters"]))
        best = {k: float(np.min(v)) for k, v in ts.items()}
        a, c = last["py"], last["c++"]
        print(f"\n-- {variant}, {args.iters} steps (fnorm={args.fnorm}) --")
        print("trajectory: max|x_py - x| after " + "/".join(map(str, steps)) + " steps:")
        for name, d in traj.items():
            print(f"  {name:28s} " + "  ".join(f"{v:.1e}" for v in d))
        for k in ("py", "py(np)", "py+cg", "c++"):
            print(f"  {k:6s} {best[k] * 1e6:8.1f} us/iter   ratio to c++ "
                  f"{best[k] / best['c++']:5.2f}   (CPU us/iter of the runs: "
                  + ", ".join(f"{t * 1e6:.1f}" for t in ts[k]) + ")")
        print(f"  FIRE's own cost per iteration (time/iter - gradient/call): "
              f"py {(best['py'] - t_gpy) * 1e6:.1f} us, py+cg "
              f"{(best['py+cg'] - t_gc) * 1e6:.1f} us, c++ {(best['c++'] - t_gc) * 1e6:.1f} us")
        print(f"  after {a['iters']}/{c['iters']} steps: energy py {a['energy']:.15e} "
              f"c++ {c['energy']:.15e} (rel "
              f"{abs(a['energy'] - c['energy']) / abs(c['energy']):.1e}); fmax py "
              f"{a['fmax']:.3e} c++ {c['fmax']:.3e}; max|dx| {np.abs(a['x'] - c['x']).max():.1e}")
        rows.append(dict(W=W, variant=variant, **{f"t_{k}": v for k, v in best.items()},
                         t_gpy=t_gpy, t_gc=t_gc, t_loop=loop[variant],
                         t_loop_np=loop_np[variant]))

    if W == args.converge_W:
        print(f"\n-- to convergence at W = {W}: fmax < {args.conv_ftol:g} "
              f"({args.fnorm}) --")
        for variant in VARIANTS:
            a = py_fire(model, x0, variant, 500_000, args.conv_ftol, args.fnorm)
            c = cnet.fire(x0, variant=variant, ftol=args.conv_ftol, maxiter=500_000,
                          fnorm=args.fnorm)
            fa = {fn: force_norm(model.gradient(a["x"]), model.free, fn)
                  for fn in ("component", "node")}
            fc = {fn: force_norm(model.gradient(c["x"]), model.free, fn)
                  for fn in ("component", "node")}
            ta, tc = a["cpu"] / a["iters"], c["cpu"] / c["iters"]
            print(f"  {variant}: py {a['status']} in {a['iters']} steps, {a['cpu']:.2f} s CPU "
                  f"({ta * 1e6:.0f} us/iter); c++ {c['status']} in {c['iters']} steps, "
                  f"{c['cpu']:.2f} s ({tc * 1e6:.0f} us/iter); ratio per iteration "
                  f"{ta / tc:.2f}")
            print(f"     energy py {a['energy']:.15e} c++ {c['energy']:.15e} "
                  f"(rel {abs(a['energy'] - c['energy']) / abs(c['energy']):.1e}), "
                  f"max|x_py - x_c++| {np.abs(a['x'] - c['x']).max():.1e}")
            print(f"     final force (package gradient): py component {fa['component']:.2e} "
                  f"node {fa['node']:.2e}; c++ component {fc['component']:.2e} "
                  f"node {fc['node']:.2e}")
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--W", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--z", type=float, default=3.3)
    ap.add_argument("--kappa", type=float, default=1e-5)
    ap.add_argument("--gamma", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--iters", type=int, default=3000, help="steps per timed run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ftol", type=float, default=1e-14,
                    help="stop rule of the timed runs (tiny: they run --iters steps)")
    ap.add_argument("--converge-W", type=int, default=32,
                    help="W at which both also run to convergence (0: none)")
    ap.add_argument("--conv-ftol", type=float, default=1e-10)
    ap.add_argument("--fnorm", choices=("component", "node"), default="component")
    args = ap.parse_args(argv)
    lib, how = build_library()
    lib_exact, _ = build_library(("-O3", "-march=native", "-ffp-contract=off",
                                  "-DCFIRE_NUMPY_ORDER"))
    print(f"quasistatic {qs.__version__}, numpy {np.__version__}, python "
          f"{platform.python_version()}; C++: {how}; OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS', 'unset')}; load average "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    rows = []
    for W in args.W:
        rows += bench_W((lib, lib_exact), W, args)
    print("\n=== summary: CPU time per iteration (us), ratio to the compiled FIRE; gradient "
          "per call (us); the loop without the gradient (us/iter; c++: time - gradient) ===")
    print(f"{'W':>4} {'variant':>7} {'py':>7} {'py(np)':>7} {'py+cg':>7} {'c++':>7} "
          f"{'py/c++':>7} {'np/c++':>7} {'py+cg/c++':>9} {'grad py':>8} {'grad c++':>8} "
          f"{'loop py':>8} {'loop np':>8} {'loop c++':>8}")
    for r in rows:
        c = r["t_c++"]
        print(f"{r['W']:4d} {r['variant']:>7} {r['t_py'] * 1e6:7.1f} {r['t_py(np)'] * 1e6:7.1f} "
              f"{r['t_py+cg'] * 1e6:7.1f} {c * 1e6:7.1f} {r['t_py'] / c:7.2f} "
              f"{r['t_py(np)'] / c:7.2f} {r['t_py+cg'] / c:9.2f} {r['t_gpy'] * 1e6:8.1f} "
              f"{r['t_gc'] * 1e6:8.1f} {r['t_loop'] * 1e6:8.1f} {r['t_loop_np'] * 1e6:8.1f} "
              f"{(c - r['t_gc']) * 1e6:8.1f}")
    print("load average at the end: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
