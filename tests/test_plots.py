"""Collapse handling and the conventions of the figures (floors, labels, titles)."""
import os

import numpy as np

from quasistatic.plots import (LABELS, above_floor, collapse_mask, collapse_point, param_title,
                               plot_runs, plot_shear, spanning, tex_number)
from quasistatic.severing import RECORD_DTYPE
from quasistatic.sweep import bin_realizations


def run_table(z, sigma, t=None, collapse=True):
    """A severing record: relaxed rows at the given z; optionally a final collapse row."""
    n = len(z) + (1 if collapse else 0)
    a = np.zeros(n, dtype=RECORD_DTYPE)
    a["relaxed"] = 1
    a["t"] = np.arange(n) * 0.1 if t is None else t
    a["z"][: len(z)] = z
    a["n_bonds"][: len(z)] = 100
    a["sigma_xy"][: len(z)] = sigma
    a["bend_fraction"][: len(z)] = 0.5
    a["nonaffinity"][: len(z)] = 2.0
    if collapse:  # what sever() records when nothing spans the box any more
        a[-1]["z"], a[-1]["n_bonds"], a[-1]["sigma_xy"] = 0.0, 0, 0.0
        a[-1]["nonaffinity"] = a[-1]["bend_fraction"] = np.nan
    return a


def test_collapse_is_found_and_kept_off_z():
    r = run_table([3.6, 3.0, 2.4], [1e-2, 1e-4, 1e-8])
    assert list(collapse_mask(r)) == [False, False, False, True]
    assert len(spanning(r)) == 3 and spanning(r)["z"].min() == 2.4
    cp = collapse_point(r)
    assert cp == dict(t=0.30000000000000004, z=2.4)
    assert collapse_point(run_table([3.6], [1.0], collapse=False)) is None
    # a table whose n_bonds column is not filled is not a collapse unless z = 0 too
    b = run_table([3.6, 3.0], [1.0, 1.0], collapse=False)
    b["n_bonds"] = 0
    assert not collapse_mask(b).any()


def test_z_bins_leave_the_collapse_out_t_bins_keep_it():
    r1 = run_table([3.6, 3.0, 2.4], [1e-2, 1e-4, 1e-8])
    r2 = run_table([3.7, 3.1], [2e-2, 3e-4], collapse=False)
    edges = np.array([0.0, 2.0, 3.0, 4.0])
    b = bin_realizations([r1, r2], edges)
    # no spurious bin at z = 0: the collapse row is the end of a run, not a state
    assert b["sigma_xy"]["n"][0] == 0 and np.isnan(b["sigma_xy"]["mean"][0])
    np.testing.assert_allclose(b["sigma_xy"]["mean"][1], 1e-8)
    # along t the collapse is a real event: sigma has dropped to 0 at t = 0.3
    bt = bin_realizations([r1], np.array([0.0, 0.25, 0.35]), quantities=("sigma_xy",),
                          axis="t")
    assert bt["sigma_xy"]["mean"][1] == 0.0


def test_rounding_floor_and_labels():
    y = np.array([1e-2, 1e-5, 1e-9, 3e-13, 1e-14, 0.0, -1e-15, np.nan])
    assert list(above_floor(y)) == [True, True, True, False, False, False, False, False]
    assert above_floor(y, top=1e-3)[3] and not above_floor(y, top=1e-3)[4]
    assert tex_number(1e-5) == "10^{-5}" and tex_number(2.5e-6) == r"2.5 \times 10^{-6}"
    assert tex_number(0.2) == "0.2" and tex_number(32) == "32"
    t = param_title(dict(W=32, kappa=1e-5, gamma=0.2, c=-50.0))
    for part in ("$W = 32$", r"$\kappa = 10^{-5}$", r"$\gamma = 0.2$", "$c = -50$", r"1/\mu"):
        assert part in t
    for k in ("sigma_xy", "t", "K"):  # quantities with units say them
        assert "[" in LABELS[k]


def test_figures_of_a_collapsed_run(tmp_path):
    r = run_table(np.linspace(3.8, 2.5, 30), np.logspace(-2, -14, 30))
    files = plot_runs([("c = 0", r)], tmp_path, z_c=3.3, title=param_title(dict(W=8)))
    assert [os.path.basename(f) for f in files] == ["sigma_z_vs_t.png", "vs_z.png"]
    assert all(os.path.getsize(f) > 10_000 for f in files)


def test_shear_figure(tmp_path):
    g = np.logspace(-3, 0, 12)
    rec = np.zeros(12, dtype=[("gamma", "f8"), ("sigma_xy", "f8"), ("K", "f8"),
                              ("bend_fraction", "f8"), ("diff_nonaffinity", "f8")])
    rec["gamma"], rec["sigma_xy"], rec["K"] = g, 1e-3 * g, np.where(g > 0.3, -1.0, 1e-3)
    rec["bend_fraction"], rec["diff_nonaffinity"] = 0.5, 3.0
    f = plot_shear(rec, tmp_path, params=dict(W=8, z=3.8, kappa=1e-4))
    assert os.path.getsize(f[0]) > 10_000
