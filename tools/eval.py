"""`trajlib eval`: the paper's policy against baselines on courses, in simulated time.

Every run is in-process (tools/harness.py: the simulator core, the driver core, the mocap
estimator and the executor core, stepped in simulated time), so the table repeats exactly
whatever the machine's load. For each course (a terrain spec, a start pose and a goal) the
policies run side by side, each from the robot's measured stance after standing up:

- library:   the source library transferred onto the course, searched to the goal (gaps
             filled by the footstep planner) and played back (the paper: planner.plan);
- footsteps: the footstep planner alone from start to goal, a plan of planned steps only,
             walked by the crawl through the same playback;
- teleop:    the crawl under a straight teleop command towards the goal;
- global:    the source library played as it is, without transfer (section IV's global
             lookup: the nearest step by absolute foot positions).

Per run: reached the goal (the body within the tolerance of it), time, distance covered
towards the goal, mean speed, falls and e-stops, recorded and planned steps walked.
Courses run in parallel, one process each, on as many cores as --jobs allows.

The source library is the shipped one (every file of data/libraries/, combined: the seven
demonstrations on two courses, whose steps carry their height features, so transfer needs
no source terrain) when present, else synthetic crawl walks on SOURCE
(planner.synthetic.walking_library), a stand-in for recorded demonstrations.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from common.errors import TrajlibError

log = logging.getLogger("eval")

REPO = Path(__file__).resolve().parents[1]
LIBRARY_DIR = REPO / "data" / "libraries"
POLICIES = ("library", "footsteps", "teleop", "global")
SOURCE = "flat,rocks1,logs1,flat"        # the synthetic library's terrain
Y = 0.305                                # the middle of a board
SOURCE_WALKS = [(0.25, Y - 0.1, 0.0, 2.2, Y - 0.1), (0.25, Y, 0.1, 2.2, Y), (0.25, Y + 0.1, -0.1, 2.2, Y + 0.1)]
# Three of the project's boards after a flat start board: x0, y0, yaw, goal x, goal y.
DEFAULT_COURSES = ("flat,rocks1:0.25,0.305,0:1.0,0.305", "flat,logs1:0.25,0.305,0:1.0,0.305",
                   "flat,steps1:0.25,0.305,0:1.0,0.305")


def footstep_config():
    """The footstep planner bounded by its expansions alone: its wall-clock budget would make
    the table depend on the machine's load."""
    from dataclasses import replace
    from planner.footsteps import FootstepConfig
    return replace(FootstepConfig(), time_budget=600.0)


def plan_config(tolerance: float):
    """The library's planning with the footstep planner so bounded, on the graph's edges too
    (GraphConfig.edge_time would cut an edge's search short on a loaded machine)."""
    from planner.graph import GraphConfig
    from planner.plan import PlanConfig
    return PlanConfig(tolerance=tolerance, footsteps=footstep_config(), graph=GraphConfig(edge_time=600.0))


class EvalError(TrajlibError):
    """A course or library that cannot be evaluated."""


@dataclass(frozen=True)
class EvalConfig:
    tolerance: float = 0.05          # goal region radius, m
    stand_s: float = 3.0             # rise and settle before each run
    duration_s: float = 90.0         # simulated time allowed per run
    teleop_speed: float = 0.06       # m/s, the straight teleop command
    jobs: int = 2                    # courses in parallel


def _starts_with_number(part: str) -> bool:
    try:
        float(part.split(",")[0])
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class Course:
    spec: str
    start: tuple                     # x, y, yaw
    goal: tuple                      # x, y

    @staticmethod
    def parse(text: str) -> "Course":
        """SPEC[:X0,Y0,YAW:GX,GY]; without a start and goal: from x 0.25 to x 1.0 along the middle.
        The spec itself may hold colons (`flat,real:B`): the start and goal are the trailing
        parts that begin with a number."""
        parts = text.split(":")
        k = len(parts)
        while k > 1 and _starts_with_number(parts[k - 1]):
            k -= 1
        spec, poses = ":".join(parts[:k]), parts[k:]
        try:
            start = tuple(float(v) for v in poses[0].split(",")) if poses else (0.25, Y, 0.0)
            goal = tuple(float(v) for v in poses[1].split(",")) if len(poses) > 1 else (1.0, start[1])
        except ValueError:
            raise EvalError(f"course {text!r}: expected SPEC[:X0,Y0,YAW:GX,GY] with numbers") from None
        if len(poses) > 2 or len(start) != 3 or len(goal) != 2:
            raise EvalError(f"course {text!r}: expected SPEC[:X0,Y0,YAW:GX,GY]")
        return Course(spec, start, goal)

    def __str__(self):
        return self.spec


@dataclass
class Row:
    course: str
    policy: str
    reached: bool
    time_s: float                     # simulated seconds of walking
    distance_m: float                 # covered towards the goal
    speed_cm_s: float
    fell: bool
    estops: int
    recorded_steps: int
    planned_steps: int
    note: str = ""


@dataclass
class SourceLibrary:
    library: object
    terrain_spec: str | None           # where it was recorded; None: every step has its feature
    origin: str                        # where it came from


def source_library(terrain_dir=None) -> SourceLibrary:
    """The shipped library (every file of data/libraries/, combined) if there is one, else
    synthetic walks on SOURCE."""
    from common.library import Library
    from common.terrain import load_terrain
    from planner.plan import PlanError, combine_libraries, has_features
    files = sorted(LIBRARY_DIR.glob("*.npz")) if LIBRARY_DIR.is_dir() else []
    if files:
        libs = [Library.load(f) for f in files]
        try:
            lib = combine_libraries(libs, "shipped")
        except PlanError as e:
            raise EvalError(f"{LIBRARY_DIR}: {e}") from None
        where = f"{LIBRARY_DIR.relative_to(REPO)}/ ({len(files)} files, {len(lib)} steps)"
        if has_features(lib):
            return SourceLibrary(lib, None, where)     # stored features: no source terrain needed
        terrains = {x.terrain for x in libs}
        if len(terrains) != 1 or not lib.terrain:
            raise EvalError(f"{LIBRARY_DIR}: steps without stored features recorded on "
                            f"{sorted(terrains)}: transfer needs one named source terrain")
        return SourceLibrary(lib, lib.terrain, where)
    from planner.synthetic import walking_library
    lib = walking_library(load_terrain(SOURCE, terrain_dir), SOURCE_WALKS, name="walks", skip_failed=True)
    lib.terrain = SOURCE
    return SourceLibrary(lib, SOURCE, f"synthetic crawl walks on {SOURCE} ({len(lib)} steps)")


def _harness(course, terrain_dir):
    from tools.harness import Harness
    return Harness(course.spec, start=course.start, terrain_dir=terrain_dir)


def _goal_distance(pos, goal) -> float:
    return float(math.hypot(pos[0] - goal[0], pos[1] - goal[1]))


def _row(course, policy, trace, cfg, fell, estops, recorded, planned, note="", reached=None) -> Row:
    """A table row from the body trace (n, 4: t, x, y, z) of a run."""
    g = course.goal
    if len(trace) == 0:
        return Row(str(course), policy, False, 0.0, 0.0, 0.0, fell, estops, recorded, planned, note)
    d = np.hypot(trace[:, 1] - g[0], trace[:, 2] - g[1])
    if reached is None:
        reached = bool(d.min() <= cfg.tolerance)
    covered = float(d[0] - d[-1])
    t = float(trace[-1, 0] - trace[0, 0])
    return Row(str(course), policy, bool(reached and not fell), round(t, 2), round(covered, 3),
               round(100 * covered / t, 2) if t > 0 else 0.0, bool(fell), estops, recorded, planned, note)


def _play(course, terrain_dir, cfg, make_plan, policy) -> Row:
    """Stand, make a plan from the measured stance, play it back."""
    from planner.plan import start_stance_from_state
    h = _harness(course, terrain_dir)
    h.stand(cfg.stand_s)
    stance = start_stance_from_state(h.last_input.q, h.last_input.body)
    try:
        plan, note = make_plan(h.terrain, stance)
    except TrajlibError as e:
        return Row(str(course), policy, False, 0.0, 0.0, 0.0, False, 0, 0, 0, f"no plan: {e}")
    h.load_plan(plan, plan_id=1)
    r = h.play(cfg.duration_s)
    from lcmtypes import executor_status_t as M
    estops = int(h.core.mode == M.MODE_ESTOP)
    reached = r.goal_reached or (len(r.body_trace) and _goal_distance(r.end, course.goal) <= cfg.tolerance)
    return _row(course, policy, r.body_trace, cfg, r.fell, estops, r.steps_played, r.planned_walked,
                f"{note}; {r.reason}" if note else r.reason, bool(reached))


def run_library(course, source: SourceLibrary, terrain_dir, cfg) -> Row:
    from common.terrain import load_terrain
    from planner.plan import plan_from_library
    src = load_terrain(source.terrain_spec, terrain_dir) if source.terrain_spec else None

    def make(terrain, stance):
        res = plan_from_library(source.library, src, terrain, stance, course.goal, plan_config(cfg.tolerance))
        rep = res.report
        return res.library, (f"plan: {rep['library_steps']} recorded + {rep['planned_steps']} planned, "
                             f"{rep['transfer']['matched']} of {rep['transfer']['of']} steps matched")
    return _play(course, terrain_dir, cfg, make, "library")


def _aim(tolerance: float) -> float:
    """The goal radius a plan aims at: inside the goal region by PlanConfig.goal_margin, as
    the library's search aims (planner.plan.plan_transferred), since the executor checks the
    full tolerance against the feet it measures. The same for both policies: a fair race."""
    from planner.plan import PlanConfig
    return max(tolerance - PlanConfig().goal_margin, 0.5 * tolerance)


def run_footsteps(course, terrain_dir, cfg) -> Row:
    from common.library import Library
    from planner.footsteps import FootstepPlanError, FootstepPlanner
    from planner.plan import PlanError, planned_step

    def make(terrain, stance):
        try:
            fp = FootstepPlanner(terrain, footstep_config()).plan(stance, goal=course.goal,
                                                                  tolerance=_aim(cfg.tolerance))
        except FootstepPlanError as e:
            raise PlanError(str(e)) from None
        z = float(terrain.height(*course.goal))
        lib = Library([planned_step(p) for p in fp.steps], name="footsteps", terrain=course.spec,
                      goal=np.array([course.goal[0], course.goal[1], z]), goal_tolerance=cfg.tolerance)
        return lib, f"plan: {len(lib)} planned steps"
    return _play(course, terrain_dir, cfg, make, "footsteps")


def run_global(course, source: SourceLibrary, terrain_dir, cfg) -> Row:
    from dataclasses import replace

    def make(terrain, stance):
        z = float(terrain.height(*course.goal))
        lib = replace(source.library, goal=np.array([course.goal[0], course.goal[1], z]),
                      goal_tolerance=cfg.tolerance)
        return lib, f"the {len(lib)} source steps as recorded"
    return _play(course, terrain_dir, cfg, make, "global")


def run_teleop(course, terrain_dir, cfg) -> Row:
    """The crawl under a constant forward command, until the body passes the goal's x (or the
    map's end), falls, or the time is up."""
    from common.frames import quat_to_rpy
    from lcmtypes import executor_status_t as M
    h = _harness(course, terrain_dir)
    h.stand(cfg.stand_s)
    w = h.sim.world
    trace, fell, estops = [], False, 0
    crawl0 = h.core.gait.steps_done
    xmax = h.terrain.extent[1] - 0.15
    for _ in range(int(round(cfg.duration_s / 0.01))):
        out = h.tick((cfg.teleop_speed, 0.0, 0.0))
        s = w.state()
        trace.append((h.sim.time, *s.pos))
        roll, pitch, _ = quat_to_rpy(s.quat)
        if out.mode == M.MODE_ESTOP or abs(roll) > 0.5 or abs(pitch) > 0.5:
            fell, estops = True, int(out.mode == M.MODE_ESTOP)
            break
        if s.pos[0] >= course.goal[0] or s.pos[0] >= xmax:
            break
    return _row(course, "teleop", np.array(trace), cfg, fell, estops, 0, h.core.gait.steps_done - crawl0,
                f"straight at {100 * cfg.teleop_speed:g} cm/s")


def evaluate_course(course: Course, source: SourceLibrary, policies=POLICIES, terrain_dir=None,
                    cfg: EvalConfig = EvalConfig()) -> list[Row]:
    """Every policy on one course."""
    logging.getLogger("sim_bridge").setLevel(logging.WARNING)
    rows = []
    for p in policies:
        t0 = time.perf_counter()
        if p == "library":
            row = run_library(course, source, terrain_dir, cfg)
        elif p == "footsteps":
            row = run_footsteps(course, terrain_dir, cfg)
        elif p == "teleop":
            row = run_teleop(course, terrain_dir, cfg)
        elif p == "global":
            row = run_global(course, source, terrain_dir, cfg)
        else:
            raise EvalError(f"unknown policy {p!r}: one of {', '.join(POLICIES)}")
        log.info("%s %s: %s in %.1f s", course, p, "reached" if row.reached else "not reached",
                 time.perf_counter() - t0)
        rows.append(row)
    return rows


def evaluate(courses, policies=POLICIES, terrain_dir=None, cfg: EvalConfig = EvalConfig(),
             source: SourceLibrary | None = None) -> tuple[list[Row], SourceLibrary]:
    """All courses, in parallel over cfg.jobs processes; rows in course order."""
    for p in policies:
        if p not in POLICIES:
            raise EvalError(f"unknown policy {p!r}: one of {', '.join(POLICIES)}")
    from common.terrain import load_terrain
    for c in courses:
        load_terrain(c.spec, terrain_dir)              # a bad spec fails here, not in a worker
    if source is None and {"library", "global"} & set(policies):
        source = source_library(terrain_dir)
    if cfg.jobs <= 1 or len(courses) == 1:
        return [r for c in courses for r in evaluate_course(c, source, policies, terrain_dir, cfg)], source
    with ProcessPoolExecutor(max_workers=min(cfg.jobs, len(courses))) as pool:
        futures = [pool.submit(evaluate_course, c, source, tuple(policies), terrain_dir, cfg) for c in courses]
        return [r for f in futures for r in f.result()], source


def table(rows: list[Row]) -> str:
    head = (f"{'course':28s} {'policy':9s} {'goal':>4s} {'time s':>7s} {'dist m':>7s} {'cm/s':>5s} "
            f"{'fell':>4s} {'estop':>5s} {'rec':>4s} {'plan':>4s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r.course[:28]:28s} {r.policy:9s} {'yes' if r.reached else 'no':>4s} {r.time_s:7.1f} "
                     f"{r.distance_m:7.3f} {r.speed_cm_s:5.2f} {'yes' if r.fell else 'no':>4s} {r.estops:5d} "
                     f"{r.recorded_steps:4d} {r.planned_steps:4d}")
    lines.append("")
    lines += [f"  {r.course[:28]:28s} {r.policy:9s} {r.note}" for r in rows if r.note]
    lines.append("")
    lines.append("per policy: goal reached / courses")
    for p in dict.fromkeys(r.policy for r in rows):
        sel = [r for r in rows if r.policy == p]
        lines.append(f"  {p:9s} {sum(r.reached for r in sel)} / {len(sel)}, planned steps "
                     f"{sum(r.planned_steps for r in sel)}, recorded steps {sum(r.recorded_steps for r in sel)}")
    return "\n".join(lines)


def parse_args(argv):
    cfg = EvalConfig()
    ap = argparse.ArgumentParser(
        prog="trajlib eval",
        description="Evaluate the policies side by side on courses, in-process in simulated time "
                    "(repeatable): library (transfer + search + playback), footsteps (the footstep "
                    "planner alone), teleop (the crawl under a straight command), global (the library "
                    "without transfer). Prints a table: goal reached, time, distance, mean speed, "
                    "falls and e-stops, recorded and planned steps walked.")
    ap.add_argument("--course", action="append", default=None, metavar="SPEC[:X0,Y0,YAW:GX,GY]",
                    help="a course: terrain spec (docs/terrain.md), start pose and goal; repeat for "
                         f"several (default: {' '.join(DEFAULT_COURSES)})")
    ap.add_argument("--policies", default=",".join(POLICIES), help="comma-separated (default %(default)s)")
    ap.add_argument("--terrain-dir", default=None, help="folder of the real LittleDog boards")
    ap.add_argument("--tolerance", type=float, default=cfg.tolerance, help="goal radius, m (default %(default)g)")
    ap.add_argument("--duration", type=float, default=cfg.duration_s,
                    help="simulated seconds per run (default %(default)g)")
    ap.add_argument("--jobs", type=int, default=min(cfg.jobs, os.cpu_count() or 1),
                    help="courses in parallel (default %(default)s)")
    ap.add_argument("--json", metavar="PATH", default=None, help="also write the table as JSON")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    from common.atomic import atomic_path
    args = parse_args(sys.argv[1:] if argv is None else argv)
    cfg = EvalConfig(tolerance=args.tolerance, duration_s=args.duration, jobs=max(1, args.jobs))
    t0 = time.perf_counter()
    try:
        courses = [Course.parse(c) for c in (args.course or DEFAULT_COURSES)]
        policies = tuple(p.strip() for p in args.policies.split(",") if p.strip())
        rows, source = evaluate(courses, policies, args.terrain_dir, cfg)
    except TrajlibError as e:
        print(f"trajlib eval: {e}", file=sys.stderr)
        return 2
    print(f"source library: {source.origin if source else 'none (not needed)'}")
    print(table(rows))
    print(f"({len(courses)} courses, {time.perf_counter() - t0:.0f} s wall clock, {cfg.jobs} jobs)")
    if args.json:
        doc = {"source_library": source.origin if source else None, "tolerance": cfg.tolerance, "duration_s": cfg.duration_s,
               "courses": [asdict(c) for c in courses], "rows": [asdict(r) for r in rows]}
        with atomic_path(Path(args.json)) as tmp:
            tmp.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"table written to {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
