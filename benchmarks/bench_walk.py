"""Walking benchmark: speed over rough boards, and the executor's timing.

Part 1 (in-process, simulated time, repeatable): the executor core walks on the simulator
core through the driver's CAN frames and the mocap estimator (tools/harness.py), on flat
ground and rough courses; distance, speed, falls, and the core's compute time per tick.
--matrix: falls and speed over 18 rough-course runs per setting (--compare adds settings,
--latency adds the real stack's delays to the in-process loop).
--boards N --seed S: an evaluation that cannot be tuned to. N boards generated afresh from
seeds drawn from S (common/terrain/boards.py: rocks, logs, steps), spread evenly over the
difficulties of FRESH_LEVELS and the kinds of each, plus every shared real board but D
(SHARED; skipped without the folder or with --no-real), each laid as a course flat, BOARD,
flat (a steps board as flat, steps up, the same steps down, flat). Each course is walked
with the defaults, the crawl (`preset=crawl`, executor.gait.GAIT_PRESETS, read at run time;
left out while it is the defaults) and any --compare settings (`--compare leg_check=0`: the
crawl before its lower-leg check). Outcome of a run: C crossed (the body past the end of the middle board, no fall),
F fell, S stuck (neither). Tables: one row per course, then crossed/fell/stuck, crossed %
and mean speed per difficulty and in total; --json PATH writes them. A new S gives boards no
setting has been tuned on; the seed and the command to repeat the run are printed.
--compare accepts `preset=NAME` (a GAIT_PRESETS entry), alone or with KEY=NUMBER items.
Part 2 (--stack): the real process stack in real time (config/sim.toml); the executor's own
timing figures from EXECUTOR_STATUS. Goals from the issue: at least 4 cm/s over rough
boards (Boston Dynamics' example walker; the best team on the real robot: 11.2 cm/s), p99
period error under 1 ms, no tick later than 5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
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
    is the one to start from. `preset=NAME` stands for the overrides of
    executor.gait.GAIT_PRESETS[NAME] (read now: presets change), in its place among the
    items, so that later KEY=NUMBER items override the preset's values."""
    import dataclasses
    from executor.gait import GAIT_PRESETS, GaitConfig
    from tools.harness import Latency
    gait, lat = {}, {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if key == "preset":
            if value not in GAIT_PRESETS:
                known = ", ".join(sorted(GAIT_PRESETS)) or "none"
                raise SystemExit(f"trajlib bench walk: --compare {item!r}: no gait preset {value!r} "
                                 f"(executor.gait.GAIT_PRESETS); known: {known}")
            gait.update(GAIT_PRESETS[value])
            continue
        try:
            number = float(value)
        except ValueError:
            number = None
        if number is None or key not in GaitConfig.__dataclass_fields__ and key not in Latency.__dataclass_fields__:
            raise SystemExit(f"trajlib bench walk: --compare {item!r}: not KEY=NUMBER of GaitConfig "
                             f"or of the harness latency (pose_s, command_s), nor preset=NAME")
        (gait if key in GaitConfig.__dataclass_fields__ else lat)[key] = number
    if lat:
        try:
            latency = dataclasses.replace(latency or Latency(), **lat)
        except ValueError as e:
            raise SystemExit(f"trajlib bench walk: --compare {text!r}: {e}")
    return gait, latency


# -- fresh boards: an evaluation that cannot be tuned to ---------------------------------

#: Difficulty -> kinds of board and their generator's parameters (common/terrain/boards.py).
#: The hard ones are like the shipped demonstrations' terrains (rocks3_dense, logs2_stones).
FRESH_LEVELS: dict[str, list[tuple[str, dict]]] = {
    "easy": [("rocks", {"n_rocks": 30}), ("logs", {"n_logs": 3, "stones": 0}), ("steps", {"n_steps": 3})],
    "medium": [("rocks", {"n_rocks": 45}), ("logs", {"stones": 30}), ("steps", {"n_steps": 4})],
    "hard": [("rocks", {"n_rocks": 80}), ("logs", {"n_logs": 5, "stones": 60}), ("steps", {"n_steps": 5})],
}
#: Outcome letters of a run.
CROSSED, FELL, STUCK = "C", "F", "S"
REAL_GROUP = "real boards"
CRAWL_PRESET = "preset=crawl"


def fresh_boards(n: int, seed: int) -> list[dict]:
    """n board descriptions (picklable: the generator's name and parameters, not the map),
    spread evenly over the difficulties of FRESH_LEVELS and, within each, its kinds; the
    boards' seeds are drawn from `seed`, so another seed gives boards never seen before.
    Laid as flat, BOARD, flat; a steps board is followed by itself turned round (the same
    steps down again), so that the course does not end in a drop of all its rises."""
    seeds = np.random.SeedSequence(int(seed)).generate_state(max(n, 1), dtype=np.uint32)[:n]
    levels = list(FRESH_LEVELS)
    out = []
    for k in range(n):
        level = levels[k % len(levels)]
        kinds = FRESH_LEVELS[level]
        kind, params = kinds[(k // len(levels)) % len(kinds)]
        out.append(dict(source="fresh", group=level, kind=kind, seed=int(seeds[k]), params=dict(params),
                        name=f"flat,{kind}{int(seeds[k])},flat"))
    return sorted(out, key=lambda c: levels.index(c["group"]))     # stable: by difficulty, then kind


def real_boards(terrain_dir=SHARED, exclude=("D",)) -> list[dict]:
    """Every real board in terrain_dir but `exclude`, as course descriptions flat,real:NAME,flat."""
    from common.terrain.registry import real_board_names
    return [dict(source="real", group=REAL_GROUP, kind="real", name=f"flat,real:{name},flat",
                 terrain_dir=str(terrain_dir)) for name in real_board_names(terrain_dir) if name not in exclude]


def course_map(course: dict):
    """The HeightMap of a course description (fresh_boards / real_boards)."""
    from common.terrain import load_terrain
    from common.terrain.boards import flat_board, logs_board, rocks_board, steps_board
    from common.terrain.compose import compose
    if course["source"] == "real":
        return load_terrain(course["name"], course["terrain_dir"])
    gen = {"rocks": rocks_board, "logs": logs_board, "steps": steps_board}[course["kind"]]
    board = gen(course["seed"], **course["params"])
    boards = [board, board.rotated90(2)] if course["kind"] == "steps" else [board]
    hm = compose([flat_board(), *boards, flat_board()])
    hm.meta["spec"] = course["name"]
    return hm


def classify(r, cross_x: float) -> str:
    """C: the body got past cross_x (the end of the rough board) or to the end of the terrain
    without a fall; F: it fell; S: neither."""
    if r.fell:
        return FELL
    if r.reason == "reached the end of the terrain" or float(r.end[0]) > cross_x:
        return CROSSED
    return STUCK


def _board_run(job):
    (gait, latency), course, vx, duration = job
    hm = course_map(course)
    cross_x = float(hm.meta["parts"][-2]["x1"])          # the end of the last rough board
    r, _, _ = harness_row(hm, None, vx, duration, gait=gait, latency=latency)
    return dict(outcome=classify(r, cross_x), distance=r.distance, speed=r.speed, fell=bool(r.fell),
                reason=r.reason, end_x=float(r.end[0]), cross_x=cross_x, sim_time=float(r.sim_time),
                walk_time=float(r.walk_time), steps=int(r.steps))


def board_settings(compare: list[str], latency=None) -> list[tuple[str, tuple]]:
    """The settings of --boards: the defaults, preset=crawl (unless --compare lists it,
    GAIT_PRESETS has no crawl or the crawl is the defaults) and the --compare ones."""
    from executor.gait import GAIT_PRESETS, GaitConfig
    name = "defaults" + (" with the stack's latency" if latency else "")
    settings = [(name, ({}, latency))]
    given = [",".join(t.strip() for t in c.split(",") if t.strip()) for c in compare]
    if CRAWL_PRESET not in given:
        if "crawl" in GAIT_PRESETS and all(getattr(GaitConfig(), k) == v for k, v in GAIT_PRESETS["crawl"].items()):
            print("note: preset=crawl is the defaults (GaitConfig's style is the crawl): its column is left out")
        elif "crawl" in GAIT_PRESETS:
            settings.append((CRAWL_PRESET, parse_setting(CRAWL_PRESET, latency)))
        else:
            print(f"note: executor.gait.GAIT_PRESETS has no 'crawl' (known: {', '.join(sorted(GAIT_PRESETS))}); "
                  "its column is left out")
    return settings + [(c, parse_setting(c, latency)) for c in compare]


def summarise_boards(courses_: list[dict], settings, results) -> dict:
    """group -> setting name -> counts, crossed % and mean speed; groups in the order of the
    difficulties, then the real boards, then 'total'."""
    groups = [g for g in [*FRESH_LEVELS, REAL_GROUP] if any(c["group"] == g for c in courses_)] + ["total"]
    out = {}
    for g in groups:
        rows = [i for i, c in enumerate(courses_) if g == "total" or c["group"] == g]
        out[g] = {}
        for k, (name, _) in enumerate(settings):
            res = [results[k][i] for i in rows]
            n = len(res)
            cnt = {o: sum(r["outcome"] == o for r in res) for o in (CROSSED, FELL, STUCK)}
            crossed_speed = [r["speed"] for r in res if r["outcome"] == CROSSED]
            out[g][name] = dict(n=n, crossed=cnt[CROSSED], fell=cnt[FELL], stuck=cnt[STUCK],
                                crossed_pct=100.0 * cnt[CROSSED] / n if n else 0.0,
                                mean_speed=float(np.mean([r["speed"] for r in res])) if n else 0.0,
                                mean_speed_crossed=float(np.mean(crossed_speed)) if crossed_speed else None)
    return out


def board_eval(n_boards: int, seed: int, settings, include_real: bool, duration: float, vx: float = 0.06,
               json_path=None, command: str = "", workers: int | None = None) -> dict:
    """Walk n fresh boards (and the real ones) with each setting; print the tables and
    return {"courses", "settings", "results", "summary"} (results[k][i]: setting k, course i)."""
    import dataclasses
    from concurrent.futures import ProcessPoolExecutor
    courses_ = fresh_boards(n_boards, seed)
    if include_real:
        if SHARED.is_dir():
            courses_ += real_boards(SHARED)
        else:
            print(f"note: no real boards ({SHARED} absent): fresh boards only")
    print(f"\nfresh boards, seed {seed}: {n_boards} generated"
          + (f" + {sum(c['source'] == 'real' for c in courses_)} real" if include_real else "")
          + f"; {duration:.0f} s simulated per run, teleop vx {vx:g} m/s")
    print(f"command: {command}", flush=True)
    jobs = [(gait, c, vx, duration) for _, gait in settings for c in courses_]
    with ProcessPoolExecutor(workers or os.cpu_count() or 1) as ex:
        flat = list(ex.map(_board_run, jobs))
    n = len(courses_)
    results = [flat[k * n:(k + 1) * n] for k in range(len(settings))]
    summary = summarise_boards(courses_, settings, results)
    print("outcome C crossed (past the end of the middle board, no fall), F fell, S stuck; distance m, speed cm/s")
    for k, (name, (gait, lat)) in enumerate(settings):
        how = "" if lat is None else f" (latency: pose {1e3 * lat.pose_s:g} ms, command {1e3 * lat.command_s:g} ms)"
        print(f"  [{k + 1}] {name}{how}: {gait or 'GaitConfig defaults'}")
    width = max([26] + [len(c["name"]) + 2 for c in courses_])
    hdr = f"{'course':<{width}}{'difficulty':<12}" + "".join(f"{f'[{k + 1}]':>4}{'m':>7}{'cm/s':>7}"
                                                             for k in range(len(settings)))
    print(hdr)
    print("-" * len(hdr))
    for i, c in enumerate(courses_):
        cells = "".join(f"{results[k][i]['outcome']:>4}{results[k][i]['distance']:>7.2f}"
                        f"{100 * results[k][i]['speed']:>7.1f}" for k in range(len(settings)))
        print(f"{c['name']:<{width}}{c['group']:<12}{cells}")
    print("-" * len(hdr))
    print("\nsummary: crossed/fell/stuck, crossed %, mean speed cm/s over all runs (and over the crossed ones)")
    hdr = f"{'group':<14}{'runs':>5}" + "".join(f"{f'[{k + 1}] C/F/S':>14}{'C %':>6}{'cm/s':>6}{'(C)':>6}"
                                              for k in range(len(settings)))
    print(hdr)
    print("-" * len(hdr))
    for g, per in summary.items():
        cells = ""
        for name, _ in settings:
            s = per[name]
            vc = "-" if s["mean_speed_crossed"] is None else f"{100 * s['mean_speed_crossed']:.1f}"
            cfs = f"{s['crossed']}/{s['fell']}/{s['stuck']}"
            cells += f"{cfs:>14}{s['crossed_pct']:>6.0f}{100 * s['mean_speed']:>6.1f}{vc:>6}"
        print(f"{g:<14}{per[settings[0][0]]['n']:>5}{cells}", flush=True)
    out = dict(seed=int(seed), command=command, duration=duration, vx=vx, courses=courses_,
               settings=[dict(name=name, gait=gait, latency=None if lat is None else dataclasses.asdict(lat))
                         for name, (gait, lat) in settings],
               results=results, summary=summary)
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=1, default=str) + "\n")
        print(f"wrote {json_path}")
    return out


def matrix(settings: list[tuple[str, tuple]], include_real: bool, duration: float, vx_scale: float = 1.0):
    """settings: (name, (GaitConfig overrides, Latency or None)) each."""
    from concurrent.futures import ProcessPoolExecutor
    runs = (MATRIX_REAL if include_real and SHARED.is_dir() else []) + MATRIX_OWN
    tdir = str(SHARED) if SHARED.is_dir() else None
    runs = [(spec, y0, vx * vx_scale) for spec, y0, vx in runs]     # commanded speeds scaled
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
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds per course (default 60; with --boards 90)")
    ap.add_argument("--vx", type=float, default=0.06, help="commanded speed, m/s")
    ap.add_argument("--no-real", action="store_true", help="skip the real LittleDog boards")
    ap.add_argument("--stack", action="store_true", help="also run the real process stack in real time")
    ap.add_argument("--stack-seconds", type=float, default=30.0)
    ap.add_argument("--matrix", action="store_true",
                    help="robustness matrix: courses x start offsets x speeds, falls counted")
    ap.add_argument("--boards", type=int, metavar="N",
                    help="walk N freshly generated boards of graded difficulty (and the real boards but D): "
                         "crossed/fell/stuck per difficulty, the defaults beside preset=crawl")
    ap.add_argument("--seed", type=int, help="with --boards: seed of the fresh boards (default: drawn at random)")
    ap.add_argument("--json", metavar="PATH", help="with --boards: write the runs and the summary as JSON")
    ap.add_argument("--compare", metavar="KEY=V,...", action="append", default=[],
                    help="with --matrix or --boards: also these GaitConfig (or latency) overrides, side by side "
                         "(repeatable); preset=NAME stands for executor.gait.GAIT_PRESETS[NAME]")
    ap.add_argument("--matrix-vx-scale", type=float, default=1.0, metavar="K",
                    help="with --matrix: every run's commanded speed times K (the runs command 0.05-0.08 m/s)")
    ap.add_argument("--latency", action="store_true",
                    help="with --matrix or --boards: the in-process loop with the real stack's delays "
                         "(tools.harness.STACK_LATENCY)")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = ap.parse_args(argv)
    if (args.latency or args.compare) and not (args.matrix or args.boards is not None):
        ap.error("--latency and --compare go with --matrix or --boards")
    if (args.seed is not None or args.json) and args.boards is None:
        ap.error("--seed and --json go with --boards")
    if args.boards is not None and args.boards < 0:
        ap.error("--boards: expected N >= 0")
    from tools.harness import STACK_LATENCY
    base = STACK_LATENCY if args.latency else None
    settings = [("defaults" + (" with the stack's latency" if base else ""), ({}, base))] + \
        [(c, parse_setting(c, base)) for c in args.compare]
    import logging
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)
    print(f"load average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if args.boards is not None:
        seed = args.seed if args.seed is not None else int.from_bytes(os.urandom(4), "little") % 1_000_000
        repeat = argv if args.seed is not None else [*argv, "--seed", str(seed)]
        command = "trajlib bench walk " + shlex.join(repeat)
        if args.seed is None:
            print(f"seed drawn at random: {seed}")
        board_eval(args.boards, seed, board_settings(args.compare, base), not args.no_real,
                   90.0 if args.duration is None else args.duration, args.vx, args.json, command)
    else:
        duration = 60.0 if args.duration is None else args.duration
        print("\nin-process (simulated time): executor core + simulator core + driver core + mocap estimator")
        hdr = (f"{'course':<26}{'dist m':>8}{'cm/s':>7}{'fell':>6}{'steps':>7}{'tilt':>7}{'tick p50 ms':>13}"
               f"{'p99':>7}{'max':>7}{'RTF':>6}")
        print(hdr)
        print("-" * len(hdr))
        for spec, tdir in courses(not args.no_real):
            r, wall, ms = harness_row(spec, tdir, args.vx, duration)
            fell = "yes" if r.fell else "no"
            print(f"{spec:<26}{r.distance:>8.3f}{100 * r.speed:>7.2f}{fell:>6}{r.steps:>7}{r.max_tilt:>7.3f}"
                  f"{np.percentile(ms, 50):>13.3f}{np.percentile(ms, 99):>7.2f}{ms.max():>7.1f}"
                  f"{r.sim_time / wall:>6.2f}", flush=True)
            if r.fell:
                print(f"{'':<26}  fell: {r.reason}")
    if args.matrix:
        matrix(settings, not args.no_real, 90.0, args.matrix_vx_scale)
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
