"""Playback benchmark: a library segmented from a recorded crawl walk, played back.

In-process, simulated time (tools/harness.py: the simulator core, the driver core, the
mocap estimator and the executor core), so every figure but the compute times repeats
exactly. A crawl walk over a shipped board is recorded under teleop and cut into recorded
steps (planner/segment.py); the library's goal is where the walk ended. It is then played:
from the walk's start; from 3 cm and 0.1 rad off it, with and without the per-foot integral
controller; on the course moved by a rigid motion (the library moved with it); with a crawl
cycle of planned steps in place of recorded ones. Per run: steps played (recorded, planned),
goal reached, the body's error at the end against the walk's end, and the executor core's
compute time per playback tick (p50, p99, max). Then the nearest-step lookup alone over a
171-step library.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

TERRAIN = "flat,rocks1"
WALK_START = (0.25, 0.305, 0.0)


def record_walk(terrain: str, seconds: float):
    from common.frames import quat_to_rpy
    from tools.harness import Harness
    h = Harness(terrain, start=WALK_START, record=True)
    run = h.run([(0.0, 0.0, 0.0, 0.0), (2.0, 0.06, 0.0, 0.0), (2.0 + seconds, 0.0, 0.0, 0.0)], seconds + 4.0)
    lib, report = h.recording(name="bench-walk")
    lib.goal, lib.goal_tolerance = run.end.copy(), 0.03
    return lib, run, float(quat_to_rpy(h.sim.world.body_pose().quat)[2])


def with_gaps(lib, gap=range(5, 9)):
    from common.frames import quat_to_rpy
    from common.library import Library, Step
    steps = list(lib.steps)
    for k in gap:
        if k >= len(steps) - 1:
            break
        s = steps[k]
        steps[k] = Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, [], np.zeros((0, 12)),
                        np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4), bool), origin="planned",
                        end_feet=s.end_feet, planned_body=np.r_[s.start_body_pos, quat_to_rpy(s.start_body_quat)[2]])
    return Library(steps, name="gaps", goal=lib.goal, goal_tolerance=lib.goal_tolerance)


def play(lib, terrain, start, integral=True):
    from executor.core import ExecutorConfig
    from executor.playback import PlaybackConfig
    from tools.harness import Harness
    h = Harness(terrain, start=start, executor=ExecutorConfig(playback=PlaybackConfig(integral=integral)))
    h.stand(3.0)
    h.load_plan(lib, plan_id=1)
    return h.play(120.0)


def lookup_timing(n: int = 171, repeats: int = 2000):
    from common.terrain import load_terrain
    from executor.policy import NearestStepPolicy
    from planner.synthetic import course_library
    lib = course_library(load_terrain("flat,rocks1,logs1"), n=n)
    policy = NearestStepPolicy(lib.start_feet())
    feet = lib.steps[n // 2].start_feet + 0.01
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        policy.choose(feet)
        times.append(time.perf_counter() - t0)
    return len(lib), np.array(times) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench playback", description=__doc__.splitlines()[0])
    ap.add_argument("--terrain", default=TERRAIN, help=f"course of the recorded walk (default {TERRAIN})")
    ap.add_argument("--walk-seconds", type=float, default=12.0, help="seconds of teleop walking (default 12)")
    args, _ = ap.parse_known_args(argv)
    import logging
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)     # one "released" line per run
    from common.terrain import load_terrain
    from common.library import Library
    from planner.synthetic import moved_terrain

    lib, run, end_yaw = record_walk(args.terrain, args.walk_seconds)
    print(f"recorded walk on {args.terrain}: {len(lib)} steps, from x = {run.start[0]:.3f} to "
          f"({run.end[0]:.3f}, {run.end[1]:.3f}) m; goal tolerance {lib.goal_tolerance:g} m")
    off = (WALK_START[0] + 0.03, WALK_START[1], WALK_START[2] + 0.1)
    terrain, T = moved_terrain(load_terrain(args.terrain), dx=0.15, dy=0.1, angle=0.2)
    moved = Library([s.transformed(T) for s in lib.steps], name="moved", goal=T.apply(lib.goal),
                    goal_tolerance=lib.goal_tolerance)
    mx, my, _ = T.apply(np.array([WALK_START[0], WALK_START[1], 0.0]))
    runs = [
        ("from the start", lib, args.terrain, WALK_START, True, run.end, end_yaw),
        ("3 cm, 0.1 rad off, integral", lib, args.terrain, off, True, run.end, end_yaw),
        ("3 cm, 0.1 rad off, no integral", lib, args.terrain, off, False, run.end, end_yaw),
        ("moved course (15, 10 cm, 0.2 rad)", moved, terrain, (mx, my, WALK_START[2] + 0.2), True,
         T.apply(run.end), end_yaw + 0.2),
        ("planned gap (steps 5-8)", with_gaps(lib), args.terrain, WALK_START, True, run.end, end_yaw),
    ]
    head = (f"{'run':34s} {'recorded':>8s} {'planned':>7s} {'goal':>5s} {'err cm':>7s} {'yaw rad':>8s} "
            f"{'p50 ms':>7s} {'p99 ms':>7s} {'max ms':>7s} {'cpu p99':>7s}")
    print(head)
    print("-" * len(head))
    all_ms, all_cpu = [], []
    for name, L, terr, start, integral, end, yaw in runs:
        r = play(L, terr, start, integral)
        err = float(np.linalg.norm(r.end[:2] - np.asarray(end)[:2]))
        dyaw = abs((r.end_yaw - yaw + np.pi) % (2 * np.pi) - np.pi)
        ms = r.compute_ms
        all_ms.append(ms)
        all_cpu.append(r.compute_cpu_ms)
        print(f"{name:34s} {r.steps_played:8d} {r.planned_walked:7d} {'yes' if r.goal_reached else 'no':>5s} "
              f"{err * 100:7.1f} {dyaw:8.3f} {np.percentile(ms, 50):7.2f} {np.percentile(ms, 99):7.2f} "
              f"{ms.max():7.2f} {np.percentile(r.compute_cpu_ms, 99):7.2f}" + ("" if not r.fell else "  FELL") + ("" if r.goal_reached else f"  ({r.reason})"))
    ms, cpu = np.concatenate(all_ms), np.concatenate(all_cpu)
    print(f"all playback ticks: {len(ms)}, compute p50 {np.percentile(ms, 50):.2f} ms, "
          f"p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms; CPU time p99 "
          f"{np.percentile(cpu, 99):.2f} ms (goal: p99 under 1 ms; wall-clock figures include "
          f"waiting for a core on a loaded machine)")
    n, us = lookup_timing()
    print(f"nearest-step lookup over {n} steps: p50 {np.percentile(us, 50):.0f} us, "
          f"p99 {np.percentile(us, 99):.0f} us, max {us.max():.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
