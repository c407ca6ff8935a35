"""Walking benchmark: speed over rough boards, and the executor's timing.

Part 1 (in-process, simulated time, repeatable): the executor core walks on the simulator
core through the driver's CAN frames and the mocap estimator (executor/harness.py), on flat
ground and rough courses; distance, speed, falls, and the core's compute time per tick.
Part 2 (--stack): the real process stack in real time (config/sim.toml); the executor's own
timing figures from EXECUTOR_STATUS. Goals from the issue: at least 4 cm/s over rough
boards (Boston Dynamics' example walker; the best team on the real robot: 11.2 cm/s), p99
period error under 1 ms, no tick later than 5 ms.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "terrain" / "littledog"


def courses(include_real: bool):
    out = [("flat,flat,flat,flat", None), ("flat,rocks1,logs1,steps1", None), ("flat,rocks2", None)]
    if include_real and SHARED.is_dir():
        out += [("flat,real:B,real:C", str(SHARED)), ("flat,real:D,real:W", str(SHARED))]
    return out


def harness_row(spec, terrain_dir, vx, duration):
    from executor.harness import Harness
    h = Harness(spec, terrain_dir=terrain_dir)
    times = []
    orig = h.core.tick

    def timed(inp):
        t0 = time.perf_counter()
        out = orig(inp)
        times.append(time.perf_counter() - t0)
        return out
    h.core.tick = timed
    t0 = time.perf_counter()
    r = h.run([(0.0, 0.0, 0.0, 0.0), (3.0, vx, 0.0, 0.0)], duration)
    wall = time.perf_counter() - t0
    ms = np.array(times) * 1e3
    return r, wall, ms


def stack_row(spec, terrain_dir, seconds):
    from common.terrain import load_terrain
    from tools.runlog import read_log, summarise
    from tools.stack import Stack
    from tools.teleop import parse_script
    with tempfile.TemporaryDirectory() as d:
        st = Stack(spec, Path(d) / "bench.lcmlog", terrain_dir=terrain_dir)
        run = st.run(parse_script(f"0 0.06 0 0\n{seconds} 0 0 0\n{seconds + 1} 0 0 0\n"))
        s = summarise(read_log(run.log), load_terrain(spec, terrain_dir))
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench walk", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per course")
    ap.add_argument("--vx", type=float, default=0.06, help="commanded speed, m/s")
    ap.add_argument("--no-real", action="store_true", help="skip the real LittleDog boards")
    ap.add_argument("--stack", action="store_true", help="also run the real process stack in real time")
    ap.add_argument("--stack-seconds", type=float, default=30.0)
    args = ap.parse_args(argv)
    import logging
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print("\nin-process (simulated time): executor core + simulator core + driver core + mocap estimator")
    hdr = f"{'course':<26}{'dist m':>8}{'cm/s':>7}{'fell':>6}{'steps':>7}{'tilt':>7}{'tick p50 ms':>13}{'p99':>7}{'max':>7}{'RTF':>6}"
    print(hdr)
    print("-" * len(hdr))
    for spec, tdir in courses(not args.no_real):
        r, wall, ms = harness_row(spec, tdir, args.vx, args.duration)
        fell = "yes" if r.fell else "no"
        print(f"{spec:<26}{r.distance:>8.3f}{100 * r.speed:>7.2f}{fell:>6}{r.steps:>7}{r.max_tilt:>7.3f}"
              f"{np.percentile(ms, 50):>13.3f}{np.percentile(ms, 99):>7.2f}{ms.max():>7.1f}{r.sim_time / wall:>6.2f}",
              flush=True)
        if r.fell:
            print(f"{'':<26}  fell: {r.reason}")
    if args.stack:
        print(f"\nprocess stack (config/sim.toml), real time, {args.stack_seconds:.0f} s walking")
        hdr = (f"{'course':<26}{'dist m':>8}{'cm/s':>7}{'fell':>6}{'ticks':>7}{'late':>6}"
               f"{'err p50':>9}{'err p99':>9}{'err max':>9}{'cmp p99':>9}{'cmp max':>9}")
        print(hdr)
        print("-" * len(hdr))
        for spec, tdir in courses(not args.no_real)[:2]:
            s = stack_row(spec, tdir, args.stack_seconds)
            t = s.timing
            print(f"{spec:<26}{s.distance:>8.3f}{100 * s.speed:>7.2f}{'yes' if s.fell else 'no':>6}"
                  f"{t['ticks']:>7}{t['late_ticks']:>6}{t['period_err_p50_ms']:>9.2f}{t['period_err_p99_ms']:>9.2f}"
                  f"{t['period_err_max_ms']:>9.2f}{t['compute_p99_ms']:>9.2f}{t['compute_max_ms']:>9.2f}", flush=True)
        print("(ms; err: tick start after its deadline; cmp: compute per tick)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
