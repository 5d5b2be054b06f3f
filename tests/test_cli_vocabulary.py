"""One vocabulary across the commands: names, -o/--out, defaults, choices and units in the
help, negative numbers in any notation."""
import json
import subprocess
import sys

import pytest

from quasistatic.cli import build_parser, join_negative_numbers, main
from quasistatic.solvers.relax import METHODS, PRECONDITIONERS


def cli(*args):
    return subprocess.run([sys.executable, "-m", "quasistatic.cli", *args],
                          capture_output=True, text=True)


def subparsers():
    p = build_parser()
    sub = next(a for a in p._actions if a.dest == "command")
    return sub.choices


def test_negative_numbers_in_exponent_notation():
    assert join_negative_numbers(["relax", "--kappa", "-1e-5", "--c", "-5e1", "--W", "8"]) == \
        ["relax", "--kappa=-1e-5", "--c=-5e1", "--W", "8"]
    assert join_negative_numbers(["plot", "-o", "d", "--z-c", "-.5"]) == \
        ["plot", "-o", "d", "--z-c=-.5"]
    assert join_negative_numbers(["--quiet", "--x", "-y"]) == ["--quiet", "--x", "-y"]
    a = build_parser().parse_args(join_negative_numbers(["sever", "--c", "-5e1",
                                                         "--sigma-min", "-1E-3"]))
    assert a.c == -50.0 and a.sigma_min == -1e-3


def test_negative_kappa_is_a_range_error_not_a_parse_error(capsys):
    assert main(["relax", "--W", "6", "--kappa", "-1e-5"]) == 2
    err = capsys.readouterr().err
    assert "kappa must" in err and "expected one argument" not in err


def test_one_name_for_z():
    p = build_parser()
    for flag in ("--z", "--z0"):
        assert p.parse_args(["sever", flag, "3.7"]).z0 == 3.7
    assert p.parse_args(["relax", "--z", "3.7"]).z == 3.7
    r = cli("sever", "--z", "7")
    # the parameter is named (z0, the SeverParams field that --z/--z0 set) with its range
    assert r.returncode == 2 and "must lie in (0, 6]" in r.stderr and "z0" in r.stderr


def test_o_is_the_primary_output(tmp_path):
    p = build_parser()
    for cmd in (["sever"], ["shear"], ["plot", "f.h5"], ["relax"], ["sweep", "s.toml"]):
        a = p.parse_args(cmd + ["-o", "X"])
        assert "X" in (getattr(a, "out", None), getattr(a, "json", None))
    out = tmp_path / "obs.json"
    r = cli("relax", "--W", "6", "--z", "4", "--gamma", "0", "-o", str(out))
    assert r.returncode == 0, r.stderr
    text = out.read_text()
    assert "NaN" not in text  # the nonaffinity at gamma = 0 is null, as JSON wants
    obs = json.loads(text)
    assert obs["nonaffinity"] is None and obs["seed"] == 0 and obs["z_target"] == 4.0
    assert obs["package_version"] and obs["units"]["sigma"] == "mu/l0"


@pytest.mark.parametrize("command", ["sever", "relax", "shear", "export", "plot", "info"])
def test_help_shows_choices_defaults_and_units(command):
    sp = subparsers()[command]
    text = sp.format_help()
    for act in sp._actions:
        if not act.option_strings or act.help == "==SUPPRESS==" or act.nargs == 0:
            continue
        if act.dest in ("help",):
            continue
        if act.default is not None and act.default is not False:
            h = sp.formatter_class("x")._get_help_string(act)
            assert "default" in h, (command, act.dest)
        if act.dest == "method":
            assert set(act.choices) == set(METHODS)
        if act.dest == "preconditioner":
            assert set(act.choices) == set(PRECONDITIONERS)
    units = {"sever": ["[1/mu]", "[mu/l0]", "[1/alpha0]", "mu (force)"],
             "relax": ["l0^2", "mu (force)"], "shear": ["mu (force)"]}
    for u in units.get(command, []):
        assert u in text, (command, u)
    assert sp.description, command


def test_shear_hides_the_unused_gamma_and_takes_quiet():
    sp = subparsers()["shear"]
    assert "--gamma GAMMA" not in sp.format_help()
    assert sp.parse_args(["--quiet"]).quiet


def test_same_defaults_where_the_meaning_is_the_same():
    sp = subparsers()
    sever = sp["sever"].parse_args([])
    for cmd in ("relax", "export"):
        a = sp[cmd].parse_args([])
        assert (a.W, a.z, a.gamma, a.kappa, a.mu, a.seed) == \
            (sever.W, sever.z0, sever.gamma, sever.kappa, sever.mu, sever.seed), cmd
        assert a.ftol == sever.ftol
    assert sp["shear"].parse_args([]).W == sever.W
