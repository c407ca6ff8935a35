"""Benchmark of segmentation: how fast a recording becomes a library, and how big it is.

A walk of the in-process harness over rocks1 and a flat board (simulated time, --seconds)
is written as an LCM log the way the stack records it (planner.segment.write_log), or a
real recording is given with --log, then read and segmented (best of --repeat). Prints the time to read the log and to cut it, the
speed in steps and in seconds of recording per second of wall time, and the library's size
on disk (format 2, with and without the stored features) and as a PLAN message.
`trajlib bench segment` or `python -m benchmarks.bench_segment`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from planner.segment import Sample, read_samples, segment, write_log

COURSE = "rocks1,flat"


def harness_samples(seconds: float, course: str = COURSE):
    from tools.harness import Harness
    h = Harness(course)
    out = []
    for _ in range(int(round(seconds / 0.01))):
        t = h.sim.time
        o = h.tick((0.06, 0.0, 0.0) if t > 1.5 else (0.0, 0.0, 0.0))
        inp = h.last_input
        if inp.q is not None and inp.body is not None:
            out.append(Sample(t, inp.q, inp.body.pos, inp.body.quat, o.stance, o.mode, o.step,
                              o.command.q_des, inp.joint_age, inp.pose_age, inp.pose_valid))
    return out


def _best(fn, repeat):
    best, res = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench segment", description=__doc__.split("\n\n")[1])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds of walking (default %(default)s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--log", type=Path, default=None,
                    help="time this recording of the stack instead (all its channels, SIM_STATE too)")
    ap.add_argument("--terrain", default=COURSE, help="its terrain spec (default %(default)s)")
    args = ap.parse_args(argv)
    from common.terrain import load_terrain
    from planner.features import attach_features
    with tempfile.TemporaryDirectory() as d:
        log = args.log or write_log(Path(d) / "walk.lcmlog", harness_samples(args.seconds))
        t_read, (read, info) = _best(lambda: read_samples(log), args.repeat)
        t_cut, (lib, report) = _best(lambda: segment(read, terrain=args.terrain), args.repeat)
        span = read[-1].t - read[0].t
        plain = lib.save(Path(d) / "plain.npz").stat().st_size
        attach_features(lib, load_terrain(args.terrain))
        with_feat = lib.save(Path(d) / "v2.npz").stat().st_size
        plan = len(lib.to_lcm().encode())
        log_size = log.stat().st_size
    total = t_read + t_cut
    n = len(lib)
    print(f"recording: {span:.1f} s, {len(read)} ticks, {log_size / 1e6:.2f} MB of LCM log, {n} steps "
          f"({report.summary().splitlines()[0]})")
    print(f"{'phase':<26}{'wall s':>10}{'steps/s':>12}{'log s/s':>12}")
    for name, t in (("read log (lcm.EventLog)", t_read), ("segment (cut, FK)", t_cut), ("total", total)):
        print(f"{name:<26}{t:>10.3f}{n / t:>12.0f}{span / t:>12.0f}")
    print(f"\n{'library size':<34}{'bytes':>10}{'per step':>10}")
    for name, b in (("file, format 2, no features", plain), ("file, format 2, with features", with_feat),
                    ("PLAN message (library_t)", plan)):
        print(f"{name:<34}{b:>10}{b / max(n, 1):>10.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
