"""Tick benchmark: the executor core's CPU time per 10 ms tick while walking, per gait.

In-process and in simulated time (tools/harness.py: the core on the simulator core through
the driver's CAN frames and the mocap estimator), on flat ground ("flat,flat,flat") at a
teleop speed of --vx. Each tick's ExecutorCore.tick is timed on the thread's CPU clock
(time.thread_time: what other processes' load does not add, mostly), from one second after
the walk command on; the steps planned between ticks (plan_ahead) are not in it, as in the
process, where a worker thread plans them.

--against REV|DIR: the same runs with the code of a git revision (extracted with
`git archive` into a temporary folder; the working tree is not touched) or of a folder
holding a copy of the project, side by side with the working tree's, run alternately
(before, after, for each gait) so that the machine's load falls on both alike. Each run is
its own process. Distance and steps show whether the walk itself changed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(gait: str, seconds: float, vx: float) -> dict:
    """Walk `seconds` (simulated) after a 3 s stand; the CPU ms of each walking tick."""
    import logging

    from executor.core import ExecutorConfig
    from executor.gait import GAIT_PRESETS, GaitConfig
    from tools.harness import Harness
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)
    h = Harness("flat,flat,flat", start=(0.25, None, 0.0),
                executor=ExecutorConfig(gait=GaitConfig(**GAIT_PRESETS[gait])))
    times, orig = [], h.core.tick

    def timed(inp):
        u0 = time.thread_time()
        out = orig(inp)
        times.append((inp.t, time.thread_time() - u0))
        return out
    h.core.tick = timed
    r = h.run([(0.0, 0.0, 0.0, 0.0), (3.0, vx, 0.0, 0.0)], 3.0 + seconds)
    t0 = times[0][0]
    ms = [1e3 * c for t, c in times if t - t0 >= 4.0]
    return {"ms": ms, "distance": float(r.distance), "steps": int(r.steps), "fell": bool(r.fell)}


def _run(tree: Path, gait: str, seconds: float, vx: float) -> dict:
    """measure() in a process of its own that imports the project from `tree`."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--raw", gait, "--seconds", str(seconds), "--vx", str(vx)]
    out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"tick benchmark in {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _extract(rev: str, into: Path) -> Path:
    """The project at git revision `rev`, as files in `into`."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench tick", description=__doc__.splitlines()[0])
    ap.add_argument("--gaits", default="flow,crawl", help="GAIT_PRESETS names, comma-separated")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds of walking per run")
    ap.add_argument("--vx", type=float, default=0.1, help="teleop speed, m/s")
    ap.add_argument("--against", metavar="REV|DIR", help="also the code of this git revision or folder, side by side")
    ap.add_argument("--raw", metavar="GAIT", help=argparse.SUPPRESS)     # one run, JSON out (used by --against)
    args = ap.parse_args(argv)
    if args.raw:
        print(json.dumps(measure(args.raw, args.seconds, args.vx)))
        return 0
    gaits = [g for g in args.gaits.split(",") if g]
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"ExecutorCore.tick CPU per tick while walking (in-process, flat,flat,flat, teleop {args.vx:g} m/s, "
          f"{args.seconds:g} s per run), ms")
    hdr = f"{'gait':<7}{'code':<24}{'ticks':>7}{'p50':>8}{'p99':>8}{'max':>8}{'dist m':>9}{'steps':>7}{'fell':>6}"
    print(hdr)
    print("-" * len(hdr))
    with tempfile.TemporaryDirectory() as tmp:
        trees = [("working tree", ROOT)]
        if args.against:
            d = Path(args.against)
            base = d.resolve() if d.is_dir() else _extract(args.against, Path(tmp))
            trees.insert(0, (f"before ({args.against})"[:23], base))
        for gait in gaits:
            for label, tree in trees:
                r = _run(tree, gait, args.seconds, args.vx) if len(trees) > 1 else measure(gait, args.seconds, args.vx)
                ms = np.asarray(r["ms"])
                print(f"{gait:<7}{label:<24}{len(ms):>7}{np.percentile(ms, 50):>8.3f}{np.percentile(ms, 99):>8.3f}"
                      f"{ms.max():>8.3f}{r['distance']:>9.3f}{r['steps']:>7}{'yes' if r['fell'] else 'no':>6}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
