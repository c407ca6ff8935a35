"""Benchmark of the look-ahead demonstrator (tools/demonstrator.py) against the plain crawl.

On each lane of the shipped demonstrations (tools.demonstrator.SHIPPED_DEMONSTRATIONS, the
project's hard boards in data/boards) the plain crawl walks with the same teleop command
(tools.harness.Harness.run) and the demonstrator walks the same footsteps looking ahead.
Side by side, in simulated time: whether each fell, the distance walked, the footsteps, and
the demonstrator's tries a step (mean, 90th percentile, most), back-ups and wall time.
`trajlib bench demonstrate [--only NAME] [--steps N]` or `python -m benchmarks.bench_demonstrate`.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tools.demonstrator import SHIPPED_DEMONSTRATIONS, Demonstrator
from tools.harness import Harness


def plain_crawl(spec, seconds: float):
    x, y, deg = spec.start
    h = Harness(spec.terrain, start=(x, y, float(np.radians(deg))))
    return h.run([(0.0, 0.0, 0.0, 0.0), (2.0, *spec.command)], seconds)


def look_ahead(spec, steps: int):
    x, y, deg = spec.start
    h = Harness(spec.terrain, start=(x, y, float(np.radians(deg))), record=True)
    start = h.sim.world.body_pose().pos.copy()
    demo = Demonstrator(h).demonstrate(spec.command, max_steps=steps)
    pos = h.sim.world.body_pose().pos
    return demo, float(np.hypot(*(pos[:2] - start[:2])))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench demonstrate", description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", default=[], help="just this lane (repeatable)")
    ap.add_argument("--steps", type=int, default=None, help="footsteps per lane (default: the shipped count)")
    args = ap.parse_args(argv)
    print(f"{'lane':22s} | {'crawl':>6s} {'dist m':>6s} {'steps':>5s} | {'look-ahead':>10s} {'dist m':>6s} "
          f"{'steps':>5s} {'tries':>5s} {'p90':>4s} {'max':>4s} {'backups':>7s} {'sim s':>6s} {'wall s':>6s}")
    all_tries = []
    for spec in SHIPPED_DEMONSTRATIONS:
        if args.only and spec.name not in args.only:
            continue
        steps = args.steps or spec.steps
        t0 = time.perf_counter()
        demo, dist = look_ahead(spec, steps)
        wall = time.perf_counter() - t0
        plain = plain_crawl(spec, 2.0 + demo.sim_time)          # as long as the demonstration took
        plain_dist = float(np.hypot(*(plain.end[:2] - plain.start[:2])))
        tries = demo.tries
        all_tries.extend(tries.tolist())
        print(f"{spec.name:22s} | {'fell' if plain.fell else 'ok':>6s} {plain_dist:6.2f} {plain.steps:5d} | "
              f"{'ok' if demo.reached else 'stopped':>10s} {dist:6.2f} {len(demo.steps):5d} {tries.mean():5.2f} "
              f"{np.percentile(tries, 90):4.0f} {tries.max():4d} {demo.backups:7d} {demo.sim_time:6.1f} {wall:6.1f}",
              flush=True)
    if all_tries:
        t = np.array(all_tries)
        print(f"tries a step over {len(t)} steps: mean {t.mean():.2f}, median {np.median(t):.0f}, "
              f"{(t == 1).mean() * 100:.0f} % the crawl's own step, most {t.max()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
