"""The ``quasistatic`` command line: one subcommand per job, a thin layer on the library.

    quasistatic sever   [--W 32 --z 3.6 --gamma 0.2 --kappa 1e-5 --c 0 ...] -o run.h5
    quasistatic relax   [--W ... | --load net.h5] [--json out.json] [--save relaxed.h5]
    quasistatic export  --lammps PREFIX [--W ... | --load net.h5]
    quasistatic plot    run.h5 [--out DIR]
    quasistatic info    FILE.h5

Every subcommand has ``--help``.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _network_args(p: argparse.ArgumentParser, *, W=16, z=3.6, gamma=0.1, kappa=1e-5):
    g = p.add_argument_group("network (ignored with --load)")
    g.add_argument("--W", type=int, default=W, help=f"lattice width, even >= 4 (default {W})")
    g.add_argument("--z", type=float, default=z, help=f"target connectivity in (0, 6] (default {z})")
    g.add_argument("--gamma", type=float, default=gamma,
                   help=f"applied simple shear strain (default {gamma})")
    g.add_argument("--kappa", type=float, default=kappa,
                   help=f"bending stiffness kappa/(mu l0^2) >= 0 (default {kappa})")
    g.add_argument("--mu", type=float, default=1.0, help="stretching stiffness > 0 (default 1)")
    g.add_argument("--seed", type=int, default=0, help="random seed of the network (default 0)")
    _z_convention_arg(g)
    p.add_argument("--load", metavar="NET.h5", help="read the network from a file instead")


def _z_convention_arg(g):
    g.add_argument("--z-convention", default="pruned", choices=["pruned", "diluted"],
                   help="where the target z is counted: 'pruned' = on the simulated network "
                        "(default), 'diluted' = before pruning, the literature's "
                        "(docs/theory.md)")


def _get_network(args):
    from .io import load_network
    from .network import make_network

    if args.load:
        return load_network(args.load)
    return make_network(args.W, args.z, kappa=args.kappa, mu=args.mu, gamma=args.gamma,
                        seed=args.seed, z_convention=args.z_convention)


def cmd_relax(args) -> int:
    from .io import save_network
    from .solvers import relax
    from .stress import observables

    net = _get_network(args)
    m = net.model()
    res = relax(m, net.x.ravel(), ftol=args.ftol, method=args.method,
                preconditioner=args.preconditioner)
    net.x = res.x.reshape(-1, 2)
    obs = observables(m, res.x, net.lattice.X)
    obs.update(success=bool(res.success), message=str(res.message), nit=int(res.nit),
               method=str(res.method_used), wall_time=float(res.time.get("total", np.nan)),
               W=net.lattice.W, kappa=net.kappa, mu=net.mu)
    from .io import generation_attrs

    obs.update(generation_attrs(net))  # z_convention, z_target, z_diluted, z_pruned
    text = json.dumps(obs, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    if args.save:
        save_network(args.save, net)
    return 0 if res.success else 1


def cmd_export(args) -> int:
    from .io import export_lammps, save_network

    net = _get_network(args)
    if args.lammps:
        data, inp = export_lammps(net, args.lammps)
        print(f"wrote {data} and {inp}")
    if args.h5:
        save_network(args.h5, net)
        print(f"wrote {args.h5}")
    if not (args.lammps or args.h5):
        print("nothing to export: give --lammps PREFIX and/or --h5 FILE", file=sys.stderr)
        return 2
    return 0


def cmd_sever(args) -> int:
    from .plots import plot_run_file
    from .severing import SeverParams, sever

    p = SeverParams(W=args.W, z0=args.z0, gamma=args.gamma, kappa=args.kappa, mu=args.mu,
                    c=args.c, alpha0=args.alpha0, seed=args.seed, z_min=args.z_min,
                    t_max=args.t_max, max_events=args.max_events, sigma_min=args.sigma_min,
                    record_every=args.record_every,
                    record_dz=(args.record_dz if args.record_dz is not None
                               else (args.z0 - args.z_min) / 100 if args.c == 0 else 0.0),
                    ftol=args.ftol, method=args.method, preconditioner=args.preconditioner,
                    on_fail=args.on_fail, snapshot_every=args.snapshot_every,
                    checkpoint_every=args.checkpoint_every,
                    z_convention=args.z_convention).validate()
    import os

    if os.path.exists(args.out) and not (args.resume or args.overwrite):
        raise ValueError(f"out: {args.out!r} exists; use --resume to continue it or "
                         f"--overwrite to start afresh")
    res = sever(p, out=args.out, resume=args.resume, progress=None if not args.quiet else False)
    rel = res.relaxed()
    last = rel[-1]
    print(f"{len(res.records) - 1} events, stop: {res.stop_reason}")
    print(f"final: t={last['t']:.4g}  z={last['z']:.4f}  sigma_xy={last['sigma_xy']:.4g}  "
          f"H_bend/H_total={last['bend_fraction']:.3g}")
    tm = res.timings
    print("time [s]: " + "  ".join(f"{k}={v:.2f}" for k, v in tm.items()))
    print(f"wrote {args.out}")
    if not args.no_plot:
        for f in plot_run_file(args.out, args.figs):
            print(f"wrote {f}")
    return 0


def cmd_shear(args) -> int:
    from .shear import shear, strain_schedule

    net = _get_network(args)
    net.set_gamma(0.0, affine=True)
    gammas = strain_schedule(args.gamma_min, args.gamma_max, args.steps_per_decade)
    res = shear(net, gammas, refine=not args.no_refine, ftol=args.ftol, method=args.method,
                preconditioner=args.preconditioner, out=args.out)
    print(f"{'gamma':>10} {'sigma_xy':>11} {'K':>11} {'Hb/Ht':>7} {'dGamma':>10}")
    for r in res.records:
        print(f"{r['gamma']:10.4g} {r['sigma_xy']:11.4e} {r['K']:11.4e} "
              f"{r['bend_fraction']:7.3f} {r['diff_nonaffinity']:10.4g}")
    print(f"{len(res.records)} steps ({res.n_refined} refinements); wrote {args.out}")
    if not args.no_plot:
        from .plots import plot_shear

        for f in plot_shear(res.records, args.figs or args.out.rsplit(".", 1)[0] + "_figs"):
            print(f"wrote {f}")
    return 0


def cmd_plot(args) -> int:
    from .plots import plot_run_file
    from .sweep import is_sweep_dir, plot_summary

    for path in args.files:
        files = (plot_summary(path, args.out) if is_sweep_dir(path)
                 else plot_run_file(path, args.out, z_c=args.z_c))
        for f in files:
            print(f"wrote {f}")
    return 0


def cmd_info(args) -> int:
    import h5py

    with h5py.File(args.file, "r") as f:
        def show(name, obj):
            if isinstance(obj, h5py.Dataset):
                print(f"  {name:32s} {obj.dtype} {obj.shape}")
        print(f"{args.file}:")
        for k, v in f.attrs.items():
            print(f"  @{k} = {v}")
        f.visititems(show)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(
        prog="quasistatic",
        description="Quasi-static mechanics of 2D fiber networks with force-dependent "
                    "stochastic severing.  Run 'quasistatic sever' for a small demo run.")
    p.add_argument("--version", action="version", version=f"quasistatic {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    r = sub.add_parser("relax", help="relax one sheared network and print its observables",
                       description="Relax one network at fixed shear to its energy minimum and "
                                   "print stress, energies, nonaffinity and z as JSON.")
    _network_args(r)
    r.add_argument("--ftol", type=float, default=1e-10, help="max |force| at convergence (default 1e-10)")
    r.add_argument("--method", default="newton", help="newton | fire | fire2 | lbfgs (default newton)")
    r.add_argument("--preconditioner", default="auto", help="auto | factor | amg | jacobi")
    r.add_argument("--json", metavar="OUT.json", help="also write the observables to a file")
    r.add_argument("--save", metavar="NET.h5", help="write the relaxed network to HDF5")
    r.set_defaults(func=cmd_relax)

    e = sub.add_parser("export", help="write a network for other codes (LAMMPS, HDF5)",
                       description="Write the network as a LAMMPS data file + input script "
                                   "and/or as quasistatic HDF5.")
    _network_args(e)
    e.add_argument("--lammps", metavar="PREFIX", help="write PREFIX.data and PREFIX.in")
    e.add_argument("--h5", metavar="NET.h5", help="write the network as HDF5")
    e.set_defaults(func=cmd_export)

    s = sub.add_parser(
        "sever", help="the main job: stochastic severing at fixed shear (HDF5 + figures)",
        description="Hold a diluted fiber network at fixed shear and sever bonds one at a "
                    "time at rates alpha0*exp(c*tension) (alpha0 under compression), relaxing "
                    "after every event.  Writes an HDF5 record and the paper's figures.  The "
                    "defaults run a small demo (W=32) in about a minute.")
    g = s.add_argument_group("network")
    g.add_argument("--W", type=int, default=32, help="lattice width, even >= 4 (default 32)")
    g.add_argument("--z0", type=float, default=3.6,
                   help="starting connectivity; must lie above the z_c(gamma) of interest "
                        "(default 3.6)")
    g.add_argument("--gamma", type=float, default=0.2, help="applied shear strain (default 0.2)")
    g.add_argument("--kappa", type=float, default=1e-5,
                   help="bending stiffness kappa/(mu l0^2) (default 1e-5)")
    g.add_argument("--mu", type=float, default=1.0, help="stretching stiffness (default 1)")
    g.add_argument("--seed", type=int, default=0, help="seed of network and events (default 0)")
    _z_convention_arg(g)
    k = s.add_argument_group("kinetics")
    k.add_argument("--c", type=float, default=0.0,
                   help="tension feedback: <0 suppresses, >0 enhances severing (default 0)")
    k.add_argument("--alpha0", type=float, default=1.0, help="bare severing rate (default 1)")
    st = s.add_argument_group("stop when any holds")
    st.add_argument("--z-min", type=float, default=2.4, help="z <= z_min (default 2.4)")
    st.add_argument("--t-max", type=float, default=float("inf"), help="t >= t_max")
    st.add_argument("--max-events", type=int, default=10**9, help="number of events")
    st.add_argument("--sigma-min", type=float, default=float("-inf"), help="sigma_xy < sigma_min")
    rec = s.add_argument_group("records and output")
    rec.add_argument("-o", "--out", default="severing.h5", help="HDF5 record (default severing.h5)")
    rec.add_argument("--figs", default=None, help="figure directory (default <out>_figs)")
    rec.add_argument("--no-plot", action="store_true", help="do not write figures")
    rec.add_argument("--record-every", type=int, default=0,
                     help="with c=0: relax and record every k events")
    rec.add_argument("--record-dz", type=float, default=None,
                     help="with c=0: relax and record when z dropped by dz "
                          "(default (z0-z_min)/100, i.e. 100 records)")
    rec.add_argument("--snapshot-every", type=int, default=0, help="positions every k events")
    rec.add_argument("--checkpoint-every", type=int, default=25,
                     help="checkpoint every k events (default 25)")
    rec.add_argument("--resume", action="store_true", help="continue the run in --out")
    rec.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    rec.add_argument("--quiet", action="store_true", help="no progress bar")
    sv = s.add_argument_group("solver")
    sv.add_argument("--ftol", type=float, default=1e-10, help="max |force| (default 1e-10)")
    sv.add_argument("--method", default="newton", help="newton | fire | fire2 (default newton)")
    sv.add_argument("--preconditioner", default="auto", help="auto | factor | amg | jacobi")
    sv.add_argument("--on-fail", default="raise", choices=["raise", "flag"],
                    help="a relaxation that does not converge stops the run (raise) or is "
                         "recorded with converged=0 (flag)")
    s.set_defaults(func=cmd_sever)

    sh = sub.add_parser("shear", help="incremental shear: sigma, K, energies, nonaffinity vs gamma",
                        description="Take one network through a log-spaced strain schedule "
                                    "(refined where the modulus changes fast), relaxing at "
                                    "each step; K = dsigma/dgamma from linear response.")
    _network_args(sh, W=32, z=3.3, gamma=0.0, kappa=1e-5)
    sh.add_argument("--gamma-min", type=float, default=1e-3, help="first strain (default 1e-3)")
    sh.add_argument("--gamma-max", type=float, default=1.0, help="last strain (default 1)")
    sh.add_argument("--steps-per-decade", type=int, default=10, help="default 10")
    sh.add_argument("--no-refine", action="store_true", help="no automatic refinement")
    sh.add_argument("--ftol", type=float, default=1e-10, help="max |force| (default 1e-10)")
    sh.add_argument("--method", default="newton", help="newton | fire | fire2")
    sh.add_argument("--preconditioner", default="auto", help="auto | factor | amg | jacobi")
    sh.add_argument("-o", "--out", default="shear.h5", help="HDF5 output (default shear.h5)")
    sh.add_argument("--figs", default=None, help="figure directory (default <out>_figs)")
    sh.add_argument("--no-plot", action="store_true", help="do not write figures")
    sh.set_defaults(func=cmd_shear)

    pl = sub.add_parser("plot", help="the paper's panels of severing runs as PNG",
                        description="Plot sigma and z against t, and sigma, H_bend/H_total "
                                    "and the nonaffinity against z (z decreasing to the right).")
    pl.add_argument("files", nargs="+", help="severing HDF5 files or sweep directories")
    pl.add_argument("--out", default=None, help="figure directory (default <file>_figs)")
    pl.add_argument("--z-c", type=float, default=None, help="draw z_c as a vertical line")
    pl.set_defaults(func=cmd_plot)

    from .sweep import add_sweep_parser

    add_sweep_parser(sub)

    i = sub.add_parser("info", help="list the attributes and datasets of an HDF5 file")
    i.add_argument("file")
    i.set_defaults(func=cmd_info)

    return p


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    if not getattr(args, "func", None):
        p.print_help()
        return 2
    from .severing import RelaxationError

    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, PermissionError) as exc:
        print(f"quasistatic {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RelaxationError as exc:
        print(f"quasistatic {args.command}: relaxation failed: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
