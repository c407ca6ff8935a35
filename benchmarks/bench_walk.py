"""Walking benchmark: speed over rough boards, and the executor's timing.

Part 1 (in-process, simulated time, repeatable): the executor core walks on the simulator
core through the driver's CAN frames and the mocap estimator (tools/harness.py), on flat
ground and rough courses; distance, speed, falls, and the core's compute time per tick.
--matrix: falls and speed over 18 rough-course runs per setting (--compare adds settings,
--latency adds the real stack's delays to the in-process loop).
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


def harness_row(spec, terrain_dir, vx, duration, start_y=None, gait=None, latency=None):
    from executor.core import ExecutorConfig
    from executor.gait import GaitConfig
    from tools.harness import Harness
    h = Harness(spec, start=(0.25, start_y, 0.0), terrain_dir=terrain_dir,
                executor=ExecutorConfig(gait=GaitConfig(**(gait or {}))), latency=latency)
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


# Robustness: the crawl's outcome on rough boards changes with small changes of where it
# starts and how fast it is driven, so one run says little. The matrix drives each setting
# over several courses, start offsets (y, m; None: the course's centre line) and speeds.
MATRIX_REAL = [("flat,real:B,real:C", None, 0.06), ("flat,real:B,real:C", 0.25, 0.06),
               ("flat,real:B,real:C", 0.27, 0.06), ("flat,real:B,real:C", 0.30, 0.07),
               ("flat,real:B,real:C", 0.32, 0.06), ("flat,real:B,real:C", 0.34, 0.06),
               ("flat,real:B,real:C", 0.36, 0.065), ("flat,real:B,real:C", None, 0.05),
               ("flat,real:B,real:C", None, 0.08), ("flat,real:C,real:B", None, 0.06),
               ("flat,real:E,real:A", None, 0.06), ("flat,real:Y,real:Z", None, 0.06),
               ("flat,real:D,real:W", None, 0.06)]
MATRIX_OWN = [("flat,rocks1,logs1,steps1", None, 0.06), ("flat,rocks2", None, 0.06),
              ("flat,rocks1,rocks2", None, 0.06), ("flat,logs1,steps1", None, 0.06),
              ("flat,flat,flat,flat", 0.28, 0.06)]


def _matrix_run(job):
    (gait, latency), (spec, y0, vx), terrain_dir, duration = job
    r, _, _ = harness_row(spec, terrain_dir, vx, duration, start_y=y0, gait=gait, latency=latency)
    return r.distance, r.fell, r.speed


def parse_setting(text: str, latency=None) -> tuple[dict, object]:
    """'stance_x=0.06,max_stride=0.13' -> (GaitConfig overrides, Latency or None). The keys
    pose_s and command_s set the harness's latency (tools/harness.py Latency); `latency`
    is the one to start from."""
    import dataclasses
    from executor.gait import GaitConfig
    from tools.harness import Latency
    gait, lat = {}, {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is None or key not in GaitConfig.__dataclass_fields__ and key not in Latency.__dataclass_fields__:
            raise SystemExit(f"trajlib bench walk: --compare {item!r}: not KEY=NUMBER of GaitConfig "
                             f"or of the harness latency (pose_s, command_s)")
        (gait if key in GaitConfig.__dataclass_fields__ else lat)[key] = number
    if lat:
        try:
            latency = dataclasses.replace(latency or Latency(), **lat)
        except ValueError as e:
            raise SystemExit(f"trajlib bench walk: --compare {text!r}: {e}")
    return gait, latency


def matrix(settings: list[tuple[str, tuple]], include_real: bool, duration: float):
    """settings: (name, (GaitConfig overrides, Latency or None)) each."""
    from concurrent.futures import ProcessPoolExecutor
    runs = (MATRIX_REAL if include_real and SHARED.is_dir() else []) + MATRIX_OWN
    tdir = str(SHARED) if SHARED.is_dir() else None
    jobs = [(gait, run, tdir, duration) for _, gait in settings for run in runs]
    with ProcessPoolExecutor(os.cpu_count() or 1) as ex:
        results = list(ex.map(_matrix_run, jobs))
    print(f"\nrobustness matrix, {duration:.0f} s simulated per run: distance m (F: fell), speed cm/s")
    for k, (name, _) in enumerate(settings):
        print(f"  [{k + 1}] {name}")
    hdr = f"{'course':<26}{'y0':>6}{'vx':>6}" + "".join(f"{f'[{k + 1}] m':>13}{'cm/s':>9}" for k in range(len(settings)))
    print(hdr)
    print("-" * len(hdr))
    n = len(runs)
    for i, (spec, y0, vx) in enumerate(runs):
        cells = ""
        for k in range(len(settings)):
            d, fell, v = results[k * n + i]
            cells += f"{d:>12.2f}{'F' if fell else ' '}{100 * v:>9.1f}"
        print(f"{spec:<26}{'-' if y0 is None else f'{y0:.2f}':>6}{vx:>6.3g}{cells}")
    print("-" * len(hdr))
    falls = "".join(f"{f'{sum(results[k * n + i][1] for i in range(n))} of {n}':>13}{'':>9}" for k in range(len(settings)))
    speed = "".join(f"{'':>13}{100 * np.mean([results[k * n + i][2] for i in range(n)]):>9.1f}" for k in range(len(settings)))
    print(f"{'falls':<38}{falls}")
    print(f"{'mean speed':<38}{speed}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench walk", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per course")
    ap.add_argument("--vx", type=float, default=0.06, help="commanded speed, m/s")
    ap.add_argument("--no-real", action="store_true", help="skip the real LittleDog boards")
    ap.add_argument("--stack", action="store_true", help="also run the real process stack in real time")
    ap.add_argument("--stack-seconds", type=float, default=30.0)
    ap.add_argument("--matrix", action="store_true",
                    help="robustness matrix: courses x start offsets x speeds, falls counted")
    ap.add_argument("--compare", metavar="KEY=V,...", action="append", default=[],
                    help="with --matrix: also these GaitConfig (or latency) overrides, side by side (repeatable)")
    ap.add_argument("--latency", action="store_true",
                    help="with --matrix: the in-process loop with the real stack's delays "
                         "(tools.harness.STACK_LATENCY)")
    args = ap.parse_args(argv)
    if (args.latency or args.compare) and not args.matrix:
        ap.error("--latency and --compare go with --matrix")
    from tools.harness import STACK_LATENCY
    base = STACK_LATENCY if args.latency else None
    settings = [("defaults" + (" with the stack's latency" if base else ""), ({}, base))] + \
        [(c, parse_setting(c, base)) for c in args.compare]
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
    if args.matrix:
        matrix(settings, not args.no_real, 90.0)
    if args.stack:
        print(f"\nprocess stack (config/sim.toml), real time, {args.stack_seconds:.0f} s walking")
        hdr = (f"{'course':<26}{'dist m':>8}{'cm/s':>7}{'fell':>6}{'ticks':>7}{'late':>6}"
               f"{'err p50':>9}{'err p99':>9}{'err max':>9}{'cmp p99':>9}{'cmp max':>9}")
        print(hdr)
        print("-" * len(hdr))
        real = not args.no_real and SHARED.is_dir()
        # A flat board after the rough ones: the stack does not stop at the end of the map.
        rough = ("flat,real:B,real:C,flat", str(SHARED)) if real else ("flat,rocks1,rocks2,flat", None)
        for spec, tdir in [("flat,flat,flat,flat", None), rough]:
            s = stack_row(spec, tdir, args.stack_seconds)
            t = s.timing
            print(f"{spec:<26}{s.distance:>8.3f}{100 * s.speed:>7.2f}{'yes' if s.fell else 'no':>6}"
                  f"{t['ticks']:>7}{t['late_ticks']:>6}{t['period_err_p50_ms']:>9.2f}{t['period_err_p99_ms']:>9.2f}"
                  f"{t['period_err_max_ms']:>9.2f}{t['compute_p99_ms']:>9.2f}{t['compute_max_ms']:>9.2f}", flush=True)
        print("(ms; err: tick start after its deadline; cmp: compute per tick)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
