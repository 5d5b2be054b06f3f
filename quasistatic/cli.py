"""The ``quasistatic`` command line: one subcommand per job, a thin layer on the library.

    quasistatic sever   [--W 32 --z 3.6 --gamma 0.2 --kappa 1e-5 --c 0 ...] -o run.h5
    quasistatic relax   [--W ... | --load net.h5] [--json out.json] [--save relaxed.h5]
    quasistatic export  --lammps PREFIX [--W ... | --load net.h5]
    quasistatic plot    run.h5 [--out DIR]
    quasistatic info    FILE.h5

Every subcommand has ``--help``.  Exit codes (docs/usage.md): 0 success, 1 relaxation not
converged (``relax``), 2 bad input (refused before any work, nothing written), 3 a relaxation
failed during a run, 5 an I/O error during the work (``sweep``: 1 some runs failed, 4 some
left to do), 130 stopped by SIGINT (Ctrl-C), 143 by SIGTERM (the current event was finished
and the rows saved; the message says how to continue; `shear`: the strain steps done are in
the file, status "interrupted: ...", and `--resume` continues it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import sys

import numpy as np

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT, EXIT_RELAX_FAILED, EXIT_IO = 0, 1, 2, 3, 5
#: SeverParams fields that `quasistatic sever` sets from flags of the same name
SEVER_FIELDS = ("W", "z0", "gamma", "kappa", "mu", "seed", "c", "alpha0", "z_min", "t_max",
                "max_events", "sigma_min", "record_every", "record_dz", "snapshot_every",
                "checkpoint_every", "ftol", "method", "preconditioner", "on_fail", "z_convention",
                "mode", "event_ftol", "threads", "event_check")


def _network_args(p: argparse.ArgumentParser, *, W=32, z=3.6, gamma=0.2, kappa=1e-5):
    # the defaults of `sever` (one network means the same in every command); `shear` keeps
    # z = 3.3, below isostaticity, so that its stiffening transition lies in its schedule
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


def _check_network_args(args):
    """The network flags (or --load) before any work."""
    from .network import check_params, check_seed

    if args.load:
        from .io import open_h5

        open_h5(args.load, "load").close()  # exists, is HDF5: read after the other checks
    else:
        check_params(W=args.W, z=args.z, mu=args.mu, kappa=args.kappa, gamma=args.gamma)
        check_seed(args.seed)


def _check_solver_args(args):
    from .solvers.relax import _validate

    _validate(args.ftol, args.method, args.preconditioner, None)


THREADS_HELP = ("threads of the factorisations: 1 (default) or 2, for one run on an idle "
                "machine (0.84-0.97x the wall time per step at W = 64, 0.86x at W = 128; not "
                "in sweeps, which run a process per core)")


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
    net = make_network(args.W, args.z, kappa=args.kappa, mu=args.mu, gamma=args.gamma,
                       seed=args.seed, z_convention=args.z_convention)
    if net.n_bonds == 0:
        raise ValueError(f"z={args.z:g} leaves no bond after pruning (W={args.W}, seed="
                         f"{args.seed}): every node of a pruned network has >= 2 bonds, so "
                         f"z must be well above 2")
    return net


def _finite_or_none(v):
    """JSON has no NaN/inf: write them as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


#: units of the quantities ``relax`` reports (the package's units, docs/io.md)
RELAX_UNITS = dict(sigma="mu/l0", H="mu*l0", fmax="mu", kappa="mu*l0^2", mu="mu",
                   wall_time="s", gamma="1", z="1", nonaffinity="1", bend_fraction="1")


def cmd_relax(args) -> int:
    from .io import check_output_path, save_network
    from .solvers import relax
    from .stress import observables

    _check_network_args(args)
    _check_solver_args(args)
    if args.json:
        check_output_path(args.json, "json")
    if args.save:
        check_output_path(args.save, "save")
    net = _get_network(args)
    m = net.model()
    res = relax(m, net.x.ravel(), ftol=args.ftol, method=args.method,
                preconditioner=args.preconditioner)
    net.x = res.x.reshape(-1, 2)
    obs = observables(m, res.x, net.lattice.X)
    from . import __version__
    from .info import json_safe

    obs.update(success=bool(res.success), message=str(res.message), nit=int(res.nit),
               method=str(res.method_used), wall_time=float(res.time.get("total", np.nan)),
               W=net.lattice.W, kappa=net.kappa, mu=net.mu,
               seed=None if args.load else args.seed,
               z_target=None if args.load else args.z, load=args.load,
               package_version=__version__, units=RELAX_UNITS)
    from .io import generation_attrs

    obs.update(generation_attrs(net))  # z_convention, z_target, z_diluted, z_pruned
    # strict JSON: NaN (e.g. the nonaffinity at gamma = 0) is written as null
    text = json.dumps({k: json_safe(v) if not isinstance(v, dict) else v for k, v in obs.items()},
                      indent=2, allow_nan=False)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    if args.save:
        save_network(args.save, net)
    return 0 if res.success else 1


def cmd_export(args) -> int:
    from .io import check_output_path, export_lammps, save_network

    _check_network_args(args)
    if args.lammps:
        check_output_path(f"{args.lammps}.data", "lammps")
    if args.h5:
        check_output_path(args.h5, "h5")
    if not (args.lammps or args.h5):
        print("nothing to export: give --lammps PREFIX and/or --h5 FILE", file=sys.stderr)
        return 2
    net = _get_network(args)
    if args.relax:  # export the package's minimum, the state to cross-check in LAMMPS
        from .solvers import relax

        res = relax(net.model(), net.x.ravel(), ftol=args.ftol)
        if not res.success:
            print(f"relax failed: {res.message}", file=sys.stderr)
            return 1
        net.x = res.x.reshape(-1, 2)
    if args.lammps:
        files = export_lammps(net, args.lammps, angle=args.angle, minimize=args.minimize,
                              ftol=args.ftol)
        print("wrote " + " ".join(f for f in files if f))
        if args.check:
            return _check_in_lammps(net, files)
    elif args.check:
        raise ValueError("check: give --lammps PREFIX (the files LAMMPS runs)")
    if args.h5:
        save_network(args.h5, net)
        print(f"wrote {args.h5}")
    if not (args.lammps or args.h5):
        print("nothing to export: give --lammps PREFIX and/or --h5 FILE", file=sys.stderr)
        return 2
    return 0


def _check_in_lammps(net, files) -> int:
    """Run the exported input in LAMMPS (Python module) and compare with the package."""
    from .lammps import lammps_evaluate
    from .stress import stress_tensor

    out = lammps_evaluate(files)
    m = net.model()
    x = net.x.ravel()
    es, eb = m.energy_parts(x)
    f = -m.gradient(x).reshape(-1, 2)[m.used]
    rows = [("H_stretch [mu l0]", es, out["H_stretch"]), ("H_bend [mu l0]", eb, out["H_bend"]),
            ("sigma_xy [mu/l0]", stress_tensor(m, x)[0, 1], out["sigma"][0, 1]),
            ("max|f| [mu]", float(np.abs(f).max()), float(np.abs(out["forces"]).max()))]
    print(f"{'':18s} {'quasistatic':>24s} {'LAMMPS':>24s} {'difference':>10s}")
    for name, a, b in rows:
        print(f"{name:18s} {a:24.17g} {b:24.17g} {b - a:10.2e}")
    dforce = float(np.abs(out["forces"] - f).max())
    print(f"{'max|f_L - f_q|':18s} {dforce:24.3e}")
    scale = max(abs(rows[0][1]) + abs(rows[1][1]), 1e-300)
    ok = (all(abs(b - a) <= 1e-10 * scale for _, a, b in rows[:2])
          and abs(rows[2][2] - rows[2][1]) <= 1e-10 * max(abs(rows[2][1]), 1e-300)
          and dforce <= 1e-10)
    print("agree to 1e-10" if ok else "DIFFER by more than 1e-10")
    return 0 if ok else 1


def _check_figs(args):
    """The figure directory (--figs, default <out>_figs) must be a directory or absent."""
    if args.no_plot:
        return
    figs = args.figs or os.path.splitext(args.out)[0] + "_figs"
    if os.path.exists(figs) and not os.path.isdir(figs):
        raise ValueError(f"figs: {figs!r} exists and is not a directory")
    if os.path.isdir(figs) and not os.access(figs, os.W_OK):
        raise ValueError(f"figs: directory {figs!r} is not writable")


def cmd_sever(args) -> int:
    from .io import check_output_path
    from .plots import plot_run_file
    from .severing import SeverParams, resume_params, sever

    given = {k: getattr(args, k) for k in SEVER_FIELDS if k in args.explicit}
    check_output_path(args.out, "out")
    _check_figs(args)
    if args.resume:
        if args.overwrite:
            raise ValueError("resume: --resume continues --out, --overwrite replaces it: "
                             "give one of them")
        if not os.path.exists(args.out):
            raise ValueError(f"resume: {args.out!r} does not exist (a run stopped before its "
                             f"first checkpoint left nothing: start it again without "
                             f"--resume)")
        resume_params(args.out, given)  # refused here, before the lock and any work
    else:
        d = SeverParams()
        kw = {k: getattr(args, k, getattr(d, k)) for k in SEVER_FIELDS}
        if kw["record_dz"] is None:
            kw["record_dz"] = ((args.z0 - args.z_min) / 100
                               if args.c == 0 or args.event_ftol > 0 else 0.0)
        p = SeverParams(**kw).validate()
        if os.path.exists(args.out) and not args.overwrite:
            raise ValueError(f"out: {args.out!r} exists; use --resume to continue it or "
                             f"--overwrite to start afresh")
    progress = None if not args.quiet else False
    try:
        if args.resume:
            res = sever(out=args.out, resume=True, progress=progress, **given)
        else:
            res = sever(p, out=args.out, progress=progress)
    except KeyboardInterrupt as exc:
        return _report_interrupt(args, exc)
    rel = res.relaxed()
    last = rel[-1]
    print(f"{len(res.records) - 1} events, stop: {res.stop_reason}")
    if res.params.mode == "shear":
        print(f"final: t={last['t']:.4g}  z={last['z']:.4f}  sigma_xy={last['sigma_xy']:.4g}  "
              f"H_bend/H_total={last['bend_fraction']:.3g}")
    else:
        print(f"final ({res.params.mode}): t={last['t']:.4g}  z={last['z']:.4f}  "
              f"sigma_mode={last['sigma_mode']:.4g}  F_yy={last['F_yy']:.6g}  "
              f"H_bend/H_total={last['bend_fraction']:.3g}")
    tm = res.timings
    print("time [s]: " + "  ".join(f"{k}={v:.2f}" for k, v in tm.items()))
    print(f"wrote {args.out}")
    if not args.no_plot:
        for f in plot_run_file(args.out, args.figs):
            print(f"wrote {f}")
    return 0


def _report_interrupt(args, exc) -> int:
    """What a stopped `sever` kept and how to continue it; the exit code 128 + signal."""
    from .severing import RunInterrupted

    cont = ["quasistatic", "sever", "-o", args.out, "--resume"]
    if args.no_plot:
        cont.append("--no-plot")
    if args.figs is not None:
        cont += ["--figs", args.figs]
    if args.quiet:
        cont.append("--quiet")
    cmd = " ".join(shlex.quote(c) for c in cont)
    if isinstance(exc, RunInterrupted):
        kept = (f"{exc.path} holds rows 0-{exc.n_rows - 1} (readable now); it resumes from "
                f"its checkpoint at event {exc.resume_event}")
        if exc.event > exc.resume_event:
            kept += (f" and recomputes events {exc.resume_event + 1}-{exc.event}, bit for bit "
                     f"the same")
        print(f"quasistatic sever: stopped by {exc.signal} after event {exc.event}; {kept}.\n"
              f"continue with: {cmd}", file=sys.stderr)
        return 128 + exc.signum
    # a second Ctrl-C: stopped at once, the file is as at its last checkpoint
    print(f"quasistatic sever: stopped at once by a second SIGINT; {args.out} is as at its "
          f"last checkpoint (if it exists).\ncontinue with: {cmd}", file=sys.stderr)
    return 130


def cmd_shear(args) -> int:
    from .io import WriterLock, check_output_path
    from .network import check_params
    from .shear import strain_schedule

    _check_network_args(args)
    _check_solver_args(args)
    for name in ("gamma_min", "gamma_max"):
        try:
            check_params(gamma=getattr(args, name))
        except ValueError:
            raise ValueError(f"{name} must be a finite number in (0, 100], got "
                             f"{name}={getattr(args, name)}") from None
    gammas = strain_schedule(args.gamma_min, args.gamma_max, args.steps_per_decade)
    check_output_path(args.out, "out")
    _check_figs(args)
    args.attrs = _parse_attrs(args.attr)
    # one writer per file, for the whole protocol (shareable: shear()/deform() take it again)
    with WriterLock(args.out, "out", shareable=True):
        try:
            return _shear_locked(args, gammas)
        except KeyboardInterrupt as exc:
            from .shear import ProtocolInterrupted

            if not isinstance(exc, ProtocolInterrupted):
                raise
            argv = list(getattr(args, "argv", None) or ["shear", "-o", args.out])
            cont = ["quasistatic", *argv] + ([] if args.resume else ["--resume"])
            print(f"quasistatic shear: stopped by {exc.signal} after strain {exc.strain:.6g};"
                  f" {exc.path} holds its {exc.n_rows} steps.\ncontinue with: "
                  f"{' '.join(shlex.quote(c) for c in cont)}", file=sys.stderr)
            return 128 + exc.signum


def _parse_attrs(items) -> dict | None:
    """``--attr KEY=VALUE`` pairs as the ``attrs`` dict of shear()/deform(): a VALUE that
    reads as an int, a float or true/false is stored as one, anything else as text."""
    if not items:
        return None
    out = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key:
            raise ValueError(f"attr must be KEY=VALUE with a non-empty KEY, got {item!r}")
        if val.lower() in ("true", "false"):
            out[key] = val.lower() == "true"
            continue
        for conv in (int, float):
            try:
                out[key] = conv(val)
                break
            except ValueError:
                pass
        else:
            out[key] = val
    return out


def _shear_locked(args, gammas) -> int:
    from .shear import shear

    net = _get_network(args)
    net.set_gamma(0.0, affine=True)
    if args.mode != "shear":
        return _deform_locked(args, net, gammas)
    res = shear(net, gammas, refine=not args.no_refine, ftol=args.ftol, method=args.method,
                preconditioner=args.preconditioner, out=args.out,
                progress=False if args.quiet else None, resume=args.resume,
                attrs=args.attrs)
    print(f"{'gamma':>10} {'sigma_xy':>11} {'K':>11} {'Hb/Ht':>7} {'dGamma':>10}")
    for r in res.records:
        print(f"{r['gamma']:10.4g} {r['sigma_xy']:11.4e} {r['K']:11.4e} "
              f"{r['bend_fraction']:7.3f} {r['diff_nonaffinity']:10.4g}")
    print(f"{len(res.records)} steps ({res.n_refined} refinements); wrote {args.out}")
    if not args.no_plot:
        from .plots import plot_shear

        for f in plot_shear(res.records, args.figs or args.out.rsplit(".", 1)[0] + "_figs",
                            params=dict(W=net.lattice.W, z=round(net.z, 4), kappa=net.kappa)):
            print(f"wrote {f}")
    return 0


def _deform_locked(args, net, strains) -> int:
    from .deformation import MODULUS_NAME, check_strain
    from .shear import deform

    for e in strains:
        check_strain(args.mode, e, "gamma_min/gamma_max")
    res = deform(net, args.mode, strains, refine=not args.no_refine, ftol=args.ftol,
                 method=args.method, preconditioner=args.preconditioner, out=args.out,
                 resume=args.resume, attrs=args.attrs)
    M = MODULUS_NAME[args.mode]
    print(f"mode {args.mode}:")
    print(f"{'strain':>10} {'sigma_mode':>11} {M:>11} {'nu':>7} {'F_yy':>9} {'Hb/Ht':>7} "
          f"{'dGamma':>10}")
    for r in res.records:
        print(f"{r['strain']:10.4g} {r['sigma_mode']:11.4e} {r['modulus']:11.4e} "
              f"{r['poisson']:7.3f} {r['F_yy']:9.6f} {r['bend_fraction']:7.3f} "
              f"{r['diff_nonaffinity']:10.4g}")
    print(f"{len(res.records)} steps ({res.n_refined} refinements); wrote {args.out}")
    if not args.no_plot:
        from .plots import plot_shear

        for f in plot_shear(res.records, args.figs or args.out.rsplit(".", 1)[0] + "_figs",
                            params=dict(W=net.lattice.W, z=round(net.z, 4), kappa=net.kappa,
                                        mode=args.mode)):
            print(f"wrote {f}")
    return 0


def cmd_plot(args) -> int:
    from .io import open_h5, read_run
    from .plots import plot_run_file
    from .sweep import is_sweep_dir, plot_summary

    if args.out is not None and os.path.exists(args.out) and not os.path.isdir(args.out):
        raise ValueError(f"out: {args.out!r} exists and is not a directory")
    for path in args.files:  # every file is checked before the first figure is drawn
        if not is_sweep_dir(path):
            open_h5(path, "files").close()
            read_run(path)  # a severing run?
    for path in args.files:
        files = (plot_summary(path, args.out) if is_sweep_dir(path)
                 else plot_run_file(path, args.out, z_c=args.z_c))
        for f in files:
            print(f"wrote {f}")
    return 0


def cmd_info(args) -> int:
    from .info import describe, format_text

    from .io import open_h5

    with open_h5(args.file, "file"):  # a missing, corrupt or non-HDF5 file: one clear line
        pass
    d = describe(args.file)
    try:
        print(json.dumps(d, indent=1) if args.json else format_text(d))
    except BrokenPipeError:  # `quasistatic info f.h5 | head`: the reader has had enough
        sys.stderr.close()
    return 0


#: units appended to the help of every option that takes a quantity (by argparse dest)
UNITS = {"W": "nodes", "z": "bonds per node", "z0": "bonds per node", "z_min": "bonds per node",
         "gamma": "strain", "gamma_min": "strain", "gamma_max": "strain",
         "kappa": "mu l0^2", "mu": "the unit of force", "c": "1/mu", "alpha0": "1/time",
         "t_max": "1/alpha0", "sigma_min": "mu/l0", "ftol": "mu (force)",
         "record_dz": "bonds per node", "timestep": "l0 sqrt(m/mu)"}


class _HelpFormatter(argparse.HelpFormatter):
    """Help lines with their unit and default (and the choices argparse lists itself),
    added where the line does not already say them."""

    def _get_help_string(self, action):
        h = action.help or ""
        if h == argparse.SUPPRESS or not action.option_strings:
            return h
        unit = UNITS.get(action.dest)
        if unit and "[" not in h and unit not in h:
            h = (h.replace(" (default", f" [{unit}] (default", 1) if "(default" in h
                 else h + f" [{unit}]")
        if ("default" not in h and action.nargs != 0
                and not (action.default is None or action.default is False
                         or action.default == argparse.SUPPRESS)):
            h += " (default: %(default)s)"
        return h


def _finish_parser(sub) -> None:
    """One pass over every subcommand: formatter, full choices, aliases (small and kept
    apart from the argument definitions)."""
    from .solvers.relax import METHODS, PRECONDITIONERS

    described = {"method": "relaxation method", "preconditioner": "preconditioner of Newton's CG"}
    for name, sp in sub.choices.items():
        sp.formatter_class = _HelpFormatter
        for act in sp._actions:
            if act.dest in described and act.option_strings:
                # the full list argparse accepts, shown by argparse itself
                act.choices = act.choices or (METHODS if act.dest == "method"
                                              else PRECONDITIONERS)
                act.help = described[act.dest]
            elif act.dest == "gamma" and name == "shear":
                # the schedule starts from the unsheared network: --gamma is not used
                act.help = argparse.SUPPRESS
        # one vocabulary: --z is the connectivity everywhere (sever's --z0 stays an alias),
        # -o/--out the primary output of every command that writes one
        aliases = {"sever": {"z0": ["--z"]}, "plot": {"out": ["-o"]},
                   "sweep": {"out": ["-o"]}, "relax": {"json": ["-o", "--out"]}}
        for dest, opts in aliases.get(name, {}).items():
            act = next(a for a in sp._actions if a.dest == dest)
            if dest == "z0":
                act.metavar = "Z"
            for o in reversed(opts):
                if o not in sp._option_string_actions:
                    act.option_strings.insert(0, o)
                    sp._option_string_actions[o] = act


_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def join_negative_numbers(argv: list[str]) -> list[str]:
    """``--kappa -1e-5`` -> ``--kappa=-1e-5``: argparse reads a negative number in
    exponent notation as an unknown flag ("expected one argument")."""
    out = []
    for tok in argv:
        if (out and _NUMBER.match(tok) and out[-1].startswith("--") and "=" not in out[-1]):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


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
    r.add_argument("--threads", type=int, default=1, help=THREADS_HELP)
    r.add_argument("--json", metavar="OUT.json", help="also write the observables to a file")
    r.add_argument("--save", metavar="NET.h5", help="write the relaxed network to HDF5")
    r.set_defaults(func=cmd_relax)

    e = sub.add_parser("export", help="write a network for other codes (LAMMPS, HDF5)",
                       description="Write the network as a LAMMPS data file + input script "
                                   "and/or as quasistatic HDF5.")
    _network_args(e)
    e.add_argument("--lammps", metavar="PREFIX",
                   help="write PREFIX.data, PREFIX.in (and PREFIX.table); run in their "
                        "directory with: lmp -in PREFIX.in")
    e.add_argument("--angle", choices=("exact", "harmonic"), default="exact",
                   help="bending in LAMMPS: 'exact' (harmonic energy + a tabulated force "
                        "correction near straight fibers) or stock 'harmonic' (forces off "
                        "by up to 2.5e-4 kappa/lbar [mu] per triplet with |phi| < 1e-3 rad) "
                        "(default exact)")
    e.add_argument("--minimize", choices=("fire", "cg", "none"), default="fire",
                   help="what the LAMMPS script does after printing the exported state "
                        "(default fire)")
    e.add_argument("--relax", action="store_true",
                   help="relax the network with quasistatic first (export its minimum)")
    e.add_argument("--ftol", type=float, default=1e-10,
                   help="force tolerance [mu], max component, of --relax and of LAMMPS's "
                        "minimize (default 1e-10)")
    e.add_argument("--check", action="store_true",
                   help="run the exported input in LAMMPS (pip install quasistatic[lammps]) "
                        "and compare energies, stress and forces with quasistatic's; exit 1 "
                        "if they differ by more than 1e-10")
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
    g.add_argument("--gamma", type=float, default=0.2,
                   help="applied strain of the mode: simple shear gamma, or eps of pure, bulk, "
                        "uniaxial (default 0.2)")
    g.add_argument("--mode", default="shear", choices=["shear", "pure", "bulk", "uniaxial"],
                   help="deformation held fixed: simple shear, pure shear (area preserving), "
                        "bulk dilation, uniaxial extension with zero transverse stress "
                        "(default shear; docs/theory.md)")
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
                     help="with c=0 or --event-ftol: relax and record every k events")
    rec.add_argument("--record-dz", type=float, default=None,
                     help="with c=0 or --event-ftol: relax and record when z dropped by dz "
                          "(default (z0-z_min)/100: up to 100 records; a run that collapses "
                          "before z_min writes fewer)")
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
    sv.add_argument("--event-ftol", type=float, default=0.0,
                    help="with c != 0: relax the events between records only to this max "
                         "|force| (0 or in [ftol, 1e-2]; an approximation of the kinetics, "
                         "measured in docs/performance.md); records use --ftol (default 0: "
                         "every event relaxed to --ftol and recorded)")
    sv.add_argument("--no-event-check", dest="event_check", action="store_const", const=0,
                    default=1,
                    help="with --event-ftol: end the events between records at that max "
                         "|force| without the minimum test (records are always tested; a "
                         "further approximation, measured in docs/performance.md)")
    sv.add_argument("--threads", type=int, default=1, help=THREADS_HELP)
    sv.add_argument("--on-fail", default="raise", choices=["raise", "flag"],
                    help="a relaxation that does not converge stops the run (raise) or is "
                         "recorded with converged=0 (flag)")
    s.set_defaults(func=cmd_sever)

    sh = sub.add_parser("shear", help="incremental shear: sigma, K, energies, nonaffinity vs gamma",
                        description="Take one network through a log-spaced strain schedule "
                                    "(refined where the modulus changes fast), relaxing at "
                                    "each step; K = dsigma/dgamma from linear response.")
    _network_args(sh, W=32, z=3.3, gamma=0.0, kappa=1e-5)
    sh.add_argument("--mode", default="shear", choices=["shear", "pure", "bulk", "uniaxial"],
                    help="deformation: simple shear, pure shear (area preserving), bulk "
                         "dilation, uniaxial extension with zero transverse stress (default "
                         "shear); --gamma-min/--gamma-max are then the strain eps of the mode")
    sh.add_argument("--gamma-min", type=float, default=1e-3, help="first strain (default 1e-3)")
    sh.add_argument("--gamma-max", type=float, default=1.0, help="last strain (default 1)")
    sh.add_argument("--steps-per-decade", type=int, default=10, help="default 10")
    sh.add_argument("--no-refine", action="store_true", help="no automatic refinement")
    sh.add_argument("--ftol", type=float, default=1e-10, help="max |force| (default 1e-10)")
    sh.add_argument("--method", default="newton", help="newton | fire | fire2")
    sh.add_argument("--preconditioner", default="auto", help="auto | factor | amg | jacobi")
    sh.add_argument("--threads", type=int, default=1, help=THREADS_HELP)
    sh.add_argument("-o", "--out", default="shear.h5", help="HDF5 output (default shear.h5)")
    sh.add_argument("--resume", action="store_true",
                    help="continue the stopped protocol in --out after its last step (the "
                         "same network and options as the first call, checked)")
    sh.add_argument("--attr", action="append", metavar="KEY=VALUE",
                    help="an extra root attribute of --out (repeatable; int, float, "
                         "true/false or text), e.g. --attr sample=A3 --attr T=298.15")
    sh.add_argument("--figs", default=None, help="figure directory (default <out>_figs)")
    sh.add_argument("--no-plot", action="store_true", help="do not write figures")
    sh.add_argument("--quiet", action="store_true", help="no progress bar")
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

    i = sub.add_parser("info", help="summarize a quasistatic HDF5 file",
                       description="Summarize a quasistatic HDF5 file: for a severing run its "
                                   "status, stop reason, parameters, events, relaxed rows, z "
                                   "range and collapse, checkpoint and snapshots; for a "
                                   "network, shear run or sweep summary what it holds; then "
                                   "every dataset and root attribute.")
    i.add_argument("file", metavar="FILE.h5")
    i.add_argument("--json", action="store_true",
                   help="print the summary as JSON (NaN as null) instead of text")
    i.set_defaults(func=cmd_info)

    _finish_parser(sub)
    return p


def _explicit_options(argv) -> set:
    """The destinations of the options the user actually typed (not argparse defaults):
    parse ``argv`` again with every default suppressed."""
    p = build_parser()
    stack = [p]
    while stack:
        q = stack.pop()
        for a in q._actions:
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
            elif a.dest not in ("help", "version"):
                a.default = argparse.SUPPRESS
        q._defaults.clear()
    return set(vars(p.parse_args(argv)))


def main(argv=None) -> int:
    p = build_parser()
    argv = join_negative_numbers(sys.argv[1:] if argv is None else list(argv))
    args = p.parse_args(argv)
    if not getattr(args, "func", None):
        p.print_help()
        return 2
    args.explicit = _explicit_options(argv)
    args.argv = argv  # (what a stopped job prints to continue it)
    from .severing import RelaxationError

    try:
        if getattr(args, "threads", None) is None:  # a command that does not relax
            return int(args.func(args) or 0)
        from .solvers import using_threads

        # checked here, before any work (sever also takes it as SeverParams.threads,
        # recorded in its file)
        with using_threads(args.threads):
            return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, PermissionError, IsADirectoryError,
            NotADirectoryError) as exc:  # (a TypeError here would be a bug: not caught)
        print(f"quasistatic {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RelaxationError as exc:
        print(f"quasistatic {args.command}: relaxation failed: {exc}", file=sys.stderr)
        return EXIT_RELAX_FAILED
    except OSError as exc:  # disk full, a file system gone: during the work, not bad input
        print(f"quasistatic {args.command}: I/O error: {exc}", file=sys.stderr)
        return EXIT_IO
    except KeyboardInterrupt:
        print(f"quasistatic {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
