"""Kill `quasistatic sever` with SIGKILL at random moments and check that the resume gives
exactly the uninterrupted run.

For each configuration (feedback ``c``) one uninterrupted reference run is made; then, per
trial, a fresh run is started and killed by SIGKILL after a random delay, and continued:
with ``--resume`` when the kill left a file, afresh otherwise (a kill before the first
checkpoint leaves nothing).  The finished file is compared with the reference in every
column of the event table except the wall-clock ones (NaN equal to NaN) and in the pruned
bonds.  Kills that come after the run ended are reported and replaced by another trial.
A quarter of the kills aim at the event-0 window (between the first checkpoint, at
event 0, and the second), the rest are uniform over the reference run's wall time.

    python validation/kill_resume.py                   # 20 kills each at c = 0 and c = -50, W = 16
    python validation/kill_resume.py --kills 5 --W 8   # quick

Prints one line per trial and a summary; ``--json FILE`` writes the summary.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from quasistatic.io import read_run
from quasistatic.records import TIMING_COLUMNS

ENV = dict(os.environ, OMP_NUM_THREADS="1")


def sever_cmd(W: int, c: float, out: str, *extra) -> list[str]:
    return [sys.executable, "-m", "quasistatic.cli", "sever", "--W", str(W), "--z0", "3.9",
            "--z-min", "2.6", "--gamma", "0.2", "--kappa", "1e-4", "--c", str(c), "--seed", "7",
            "--checkpoint-every", "10", "--no-plot", "--quiet", "-o", out, *extra]


def differences(ref: str, run: str) -> list[str]:
    a, b = read_run(ref), read_run(run)
    ea, eb = a["events"], b["events"]
    if len(ea) != len(eb):
        return [f"<length {len(ea)} vs {len(eb)}>"]
    bad = [k for k in ea.dtype.names if k not in TIMING_COLUMNS
           and not np.array_equal(ea[k], eb[k], equal_nan=ea.dtype[k].kind == "f")]
    if not all(np.array_equal(x, y) for x, y in zip(a["pruned"], b["pruned"])):
        bad.append("<pruned>")
    if b["status"] != "finished":
        bad.append(f"<status {b['status']}>")
    return bad


def n_checkpointed(path: str) -> int:
    try:
        return read_run(path)["n_checkpointed"]
    except Exception:  # noqa: BLE001  (not there yet)
        return 0


def study(W: int, c: float, kills: int, rng: np.random.Generator, workdir: str,
          verbose: bool = True) -> dict:
    ref = os.path.join(workdir, f"ref_c{c:g}.h5")
    t0 = time.monotonic()
    subprocess.run(sever_cmd(W, c, ref), check=True, capture_output=True, env=ENV)
    t_ref = time.monotonic() - t0
    n_rows = len(read_run(ref)["events"])
    windows = {"no file": 0, "event-0 window": 0, "later": 0, "run had ended": 0}
    differing = []
    k = -1
    # a kill that comes after the run ended killed nothing: it is reported, not counted,
    # and another trial is drawn (at most kills extra)
    while sum(v for w, v in windows.items() if w != "run had ended") < kills and k < 2 * kills:
        k += 1
        path = os.path.join(workdir, f"kill_c{c:g}_{k}.h5")
        proc = subprocess.Popen(sever_cmd(W, c, path), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, env=ENV)
        if k % 4 == 0:  # aim at the event-0 window: after the file appears
            while proc.poll() is None and n_checkpointed(path) < 1:
                time.sleep(0.005)
            time.sleep(rng.uniform(0, 0.3))
        else:
            time.sleep(rng.uniform(0, t_ref))
        ended = proc.poll() is not None
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        n = n_checkpointed(path)
        where = ("run had ended" if ended else "no file" if not os.path.exists(path)
                 else "event-0 window" if n == 1 else "later")
        windows[where] += 1
        cont = sever_cmd(W, c, path, *(["--resume"] if os.path.exists(path) else []))
        r = subprocess.run(cont, capture_output=True, text=True, env=ENV)
        bad = [f"<exit {r.returncode}: {r.stderr.strip()[-200:]}>"] if r.returncode else []
        bad = bad or differences(ref, path)
        if bad:
            differing.append(dict(trial=k, window=where, rows_at_kill=n, columns=bad))
        if verbose:
            print(f"c={c:g} kill {k:2d}: {where:15s} rows kept {n:4d}/{n_rows}  "
                  f"{'DIFFERS ' + ','.join(bad) if bad else 'identical'}", flush=True)
        os.remove(path)
    effective = sum(v for w, v in windows.items() if w != "run had ended")
    return dict(c=c, W=W, kills=effective, trials=k + 1, rows=n_rows,
                reference_wall_s=round(t_ref, 1),
                windows=windows, n_differing=len(differing), differing=differing)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs per configuration")
    ap.add_argument("--W", type=int, default=16, help="lattice width (default 16)")
    ap.add_argument("--c", type=float, nargs="+", default=[0.0, -50.0], help="feedbacks")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    ap.add_argument("--json", default=None, help="write the summary here")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as d:
        results = [study(args.W, c, args.kills, rng, d) for c in args.c]
    for r in results:
        print(f"c={r['c']:g} W={r['W']}: {r['kills']} kills ({r['windows']}), "
              f"{r['n_differing']} differing resumes; {r['rows']} rows, reference "
              f"{r['reference_wall_s']} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0 if all(r["n_differing"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
