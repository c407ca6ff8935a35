"""`trajlib demo`: the paper's experiment (section VI) end to end, on the project's own data.

1. The library: the shipped seven demonstrations on two courses (data/libraries), combined;
   their steps carry their height features, so transfer needs no source terrain.
2. Transfer onto one of its own terrains (the paper's Fig. 8): the steps demonstrated there
   come back home, and steps made elsewhere match spuriously where the ground looks alike.
3. Transfer onto a course whose last part was replaced by new rocks (Fig. 9): steps match on
   the unchanged part and none on the changed part.
4. The whole process stack of config/sim.toml on the simulator, with the planner process
   given the shipped library: a GOAL on the changed part becomes a PLAN of library and
   planned steps (Fig. 10, drawn from the PLAN in the recording).
5. The executor plays the plan (`play`) to the goal, in real time (Fig. 11, the walk drawn
   from the recording, which lcm-logplayer replays).

It prints what it is doing as it goes, then a summary; everything lands in --out (default
out/demo). With the real boards at hand, `--terrain-dir DIR --course real:B,real:C
--new-rocks real:D` runs the same story on them. `--no-walk` stops after step 3 and plans
Fig. 10 offline from the simulator's start pose (no processes).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.atomic import atomic_path, write_text_atomic
from common.config import REPO_ROOT
from common.errors import TrajlibError

HOME_POS_TOL = 0.01                      # m: a step "back home" lies within this of where it was made
HOME_YAW_TOL = math.radians(2.0)


@dataclass(frozen=True)
class DemoConfig:
    out: str = "out/demo"
    library: str = "data/libraries"       # a folder of .npz (the shipped set), a file or a glob
    home: str = "rocks3_dense,rocks4_dense"   # one of the library's own courses (Fig. 8)
    # The course whose last part gets new rocks: the logs course, since in the stack the robot
    # sags under the driver's damping before the executor's first command, and rising from
    # that sag on the dense rocks at the simulator's start tipped it (pitch 0.5 rad e-stop).
    course: str = "logs2_stones,logs3_stones"
    new_rocks: str = "rocks2"             # the board the new rocks come from
    changed_fraction: float = 0.3         # the last part of the course that is replaced
    goal_ahead: float = 0.1               # default goal: this far into the changed part, mid-course
    tolerance: float = 0.05               # goal radius, m
    walk_budget_s: float = 150.0          # real time allowed from standing to the end of the walk
    planner_wait_s: float = 90.0          # for the planner to come up and to answer


class DemoError(TrajlibError):
    """The demo cannot go on (no library, a bad course or goal)."""


def say(text: str) -> None:
    print(text, flush=True)


# ---------------------------------------------------------------- 1. the library


@dataclass
class Shipped:
    library: object                       # the combined Library
    files: list
    terrain_of: dict                      # source library name -> terrain spec it was made on


def resolve(spec: str) -> Path:
    """A library folder, file or glob; relative to the repository unless it exists here."""
    p = Path(spec)
    return p if p.is_absolute() or p.exists() else REPO_ROOT / spec


def library_files(spec: str) -> list[Path]:
    """The library files of a folder, a glob or one file."""
    import glob
    p = resolve(spec)
    if p.is_dir():
        files = sorted(p.glob("*.npz"))
    elif glob.has_magic(str(p)):
        files = sorted(Path(f) for f in glob.glob(str(p)))
    else:
        files = [p] if p.is_file() else []
    if not files:
        raise DemoError(f"--library {spec}: no library (.npz) there (`make libraries` records the shipped set)")
    return files


def load_shipped(spec: str) -> Shipped:
    from common.library import Library
    from planner.plan import combine_libraries, has_features
    files = library_files(spec)
    libs = [Library.load(f) for f in files]
    combined = combine_libraries(libs, "shipped")
    if not has_features(combined):
        raise DemoError(f"--library {spec}: some steps carry no stored height feature; the demo transfers "
                        f"the whole set without source terrains (library format 2, docs/formats.md)")
    return Shipped(combined, files, {lib.name: lib.terrain for lib in libs})


# ---------------------------------------------------------------- 2. and 3. transfer


def transfer_home(shipped: Shipped, home_spec: str, home, figure: Path) -> dict:
    """Fig. 8: the whole library matched against one of its source terrains."""
    from common.frames import stance_frame
    from planner.plots import save_transfer_figure
    from planner.transfer import transfer
    res = transfer(shipped.library, None, home)
    own = back = spurious = 0
    for st, entry in zip(shipped.library.steps, res.report["steps"]):
        if shipped.terrain_of.get(st.source_library) == home_spec:
            own += 1
            fr = stance_frame(st.start_feet)
            back += bool(entry["matched"] and math.hypot(entry["x"] - fr.x, entry["y"] - fr.y) < HOME_POS_TOL
                         and abs(math.remainder(entry["yaw"] - fr.yaw, math.tau)) < HOME_YAW_TOL)
        elif entry["matched"]:
            spurious += 1
    n = len(shipped.library)
    save_transfer_figure(figure, res.library, home,
                         title=f"Fig. 8: the library ({n} steps) matched against its source terrain {home_spec}\n"
                               f"{res.report['matched']} matched, {back} of {own} own steps back home")
    return dict(matched=res.report["matched"], of=n, own=own, back=back, spurious=spurious,
                figure=figure, time_s=res.report.get("time_total_s", 0.0))


def modified_course(course, new_rocks, changed_fraction: float):
    """The course with its last part replaced by the new rocks; (terrain, region)."""
    xmin, xmax, ymin, ymax = course.extent
    if not 0.0 < changed_fraction < 1.0:
        raise DemoError(f"changed fraction {changed_fraction}: must lie between 0 and 1")
    x0 = xmax - changed_fraction * (xmax - xmin)
    region = (float(x0), float(xmax), float(ymin), float(ymax))
    from common.terrain import HeightMap
    x_in = (course.x >= x0)
    # The new rocks stand on the ground level of the part they replace, not on the board's own
    # (the logs boards sit 3.6 cm higher than the rocks boards): new rocks, not a drop.
    dz = float(np.median(course.z[:, x_in]) - np.median(new_rocks.z))
    lifted = HeightMap(new_rocks.x, new_rocks.y, new_rocks.z + dz, name=new_rocks.name)
    m = course.replaced_region(*region, lifted)
    # Its own name, so that the simulator, the planner and the figures never call it the original.
    return HeightMap(m.x, m.y, m.z, name=f"{course.name}+{new_rocks.name}", meta=m.meta), region


def transfer_modified(shipped: Shipped, modified, region, label: str, figure: Path) -> dict:
    """Fig. 9: the library matched against the modified course; none should match on the
    changed part."""
    from planner.plots import save_transfer_figure
    from planner.transfer import transfer
    res = transfer(shipped.library, None, modified)
    x0, x1, y0, y1 = region
    inside = sum(1 for e in res.report["steps"] if e["matched"] and x0 <= e["x"] <= x1 and y0 <= e["y"] <= y1)
    n = len(shipped.library)
    save_transfer_figure(figure, res.library, modified, region=region,
                         title=f"Fig. 9: the library matched against {label} (changed part dashed)\n"
                               f"{res.report['matched']} of {n} matched, {inside} on the changed part")
    return dict(matched=res.report["matched"], of=n, inside=inside, figure=figure)


# ---------------------------------------------------------------- 4. and 5. the stack


def sim_start(terrain) -> tuple[float, float, float]:
    """Where the simulator of config/sim.toml puts the robot ([start] of its config)."""
    from sim_bridge.config import load_sim_config
    s = load_sim_config().start
    y = s.y if s.y is not None else 0.5 * (terrain.extent[2] + terrain.extent[3])
    return float(s.x), float(y), float(s.yaw)


def plan_offline(shipped: Shipped, terrain, goal, tolerance: float, figure: Path) -> dict:
    """Fig. 10 without processes: plan from the nominal stance at the simulator's start."""
    from planner.plan import PlanConfig, nominal_stance, plan_from_library
    from planner.plots import save_plan_figure
    x, y, yaw = sim_start(terrain)
    res = plan_from_library(shipped.library, None, terrain, nominal_stance(terrain, x, y, yaw), goal,
                            PlanConfig(tolerance=tolerance))
    r = res.report
    save_plan_figure(figure, res.library, terrain,
                     title=f"Fig. 10 (offline): {r['library_steps']} library steps, {r['planned_steps']} planned")
    return dict(steps=r["steps"], library_steps=r["library_steps"], planned_steps=r["planned_steps"],
                figure=figure, plan_s=sum(r["timings_s"].values()))


TERMINAL = ("goal reached", "plan ", "library done", "stopped", "aborted")


@dataclass
class Walk:
    """What happened in the real-time run, as the demo saw it on the bus."""
    goal: tuple
    tolerance: float
    planner_ready_s: float | None = None
    plan: object | None = None            # the DONE PLANNER_STATUS
    failed: str = ""                      # why the run went nowhere (planner, executor, budget)
    played: bool = False
    last_step: int = -1
    last_status: str = ""                 # the executor's latest mode and reason
    end_reason: str = ""                  # the executor's, once it said how the plan ended
    notes: list = field(default_factory=list)
    t0: float = field(default_factory=time.monotonic)

    def note(self, text: str) -> None:
        self.notes.append(text)
        say(f"  [{time.monotonic() - self.t0:5.1f} s] {text}")


def goal_then_play(walk: Walk, wait_s: float):
    """The operator's part, as an event of tools.stack: wait for the planner, send the GOAL,
    wait for its plan and for the executor to hold it, then `play`."""
    def event(stack, bus):
        from common.bus import Latest, now_utime
        from lcmtypes import executor_command_t, executor_status_t, planner_status_t
        from tools.goal import answers, goal_message
        S = planner_status_t
        planner = Latest(bus, "PLANNER_STATUS", S)
        executor = Latest(bus, "EXECUTOR_STATUS", executor_status_t)
        if planner.wait_for(lambda m: True, wait_s) is None:
            walk.failed = f"the planner process never reported (PLANNER_STATUS) within {wait_s:.0f} s"
            walk.note(walk.failed)
            return
        walk.planner_ready_s = time.monotonic() - walk.t0
        walk.note("planner: the library is on the course; waiting for a goal")
        msg = goal_message(*walk.goal, walk.tolerance)
        bus.publish("GOAL", msg)
        walk.note(f"GOAL ({walk.goal[0]:.2f}, {walk.goal[1]:.2f}) within {walk.tolerance:.2f} m sent")
        s = planner.wait_for(lambda m: answers(m, msg), wait_s)
        if s is None:
            walk.failed = f"no plan for the goal within {wait_s:.0f} s"
            walk.note(walk.failed)
            return
        m = s.msg
        if m.state == S.STATE_FAILED:
            walk.failed = f"the planner failed: {m.reason}"
            walk.note(walk.failed)
            return
        walk.plan = m
        walk.note(f"planner: plan {m.plan_id}: {m.steps} steps ({m.library_steps} from the library, "
                  f"{m.planned_steps} planned) in {m.total_s:.1f} s (graph {m.graph_s:.1f} s, search "
                  f"{m.search_s:.2f} s; the library went onto the course at start-up)")
        if executor.wait_for(lambda e: e.plan_id == walk.plan.plan_id, 10.0) is None:
            walk.failed = f"the executor never reported holding plan {walk.plan.plan_id}"
            walk.note(walk.failed)
            return
        c = executor_command_t()
        c.utime, c.command = now_utime(), "play"
        bus.publish("EXECUTOR_COMMAND", c)
        walk.played = True
        walk.note("executor holds the plan; `play` sent")
    event.__name__ = "goal_then_play"
    return event


def watch(walk: Walk):
    """stop_when for tools.stack: says each step as it is done and ends the run once the
    executor says how the plan ended (or it e-stopped, or planning failed)."""
    def stop_when(status) -> bool:
        if walk.failed:
            return True
        if not walk.played:
            return False
        walk.last_status = f"{status.mode_name}: {status.reason}"
        if status.mode_name == "playback" and status.step != walk.last_step:
            walk.last_step = status.step
            n = walk.plan.steps if walk.plan is not None else "?"
            walk.note(f"executor: step {status.step + 1} of {n} "
                      f"(body at {status.body_pos[0]:.2f}, {status.body_pos[1]:.2f})")
        if status.mode_name in ("estop", "damp", "limp") or status.reason.startswith(TERMINAL):
            walk.end_reason = f"{status.mode_name}: {status.reason}"
            walk.note(f"executor: {walk.end_reason}")
            return True
        return False
    return stop_when


def walk_in_stack(course_file: Path, goal, cfg: DemoConfig, out: Path, terrain_dir=None) -> dict:
    """Steps 4 and 5 in the real process stack; returns what the summary needs."""
    from tools.stack import Stack
    from tools.teleop import parse_script
    log_path = out / "run.lcmlog"
    walk = Walk(tuple(goal), cfg.tolerance)
    # One launch variable names the whole set: the planner expands a folder or a glob.
    library = str(resolve(cfg.library))
    # Absolute: the launch file runs the processes from other folders.
    stack = Stack(str(Path(course_file).resolve()), log_path, terrain_dir=terrain_dir, extra_env={"LIBRARY": library})
    say(f"launching config/sim.toml: simulator, driver, mocap bridge, executor, planner (LIBRARY={library}), "
        f"recorder -> {log_path}")
    ticker = _Ticker(walk)
    ticker.start()
    try:
        run = stack.run(parse_script(f"0 0 0 0\n{cfg.walk_budget_s:g} 0 0 0\n"),
                        events=[(0.5, goal_then_play(walk, cfg.planner_wait_s))], stop_when=watch(walk))
    finally:
        ticker.stop()
    write_text_atomic(out / "stack_output.txt", run.output)
    if run.stood_after is None:
        raise DemoError(f"the executor never stood up ({last_executor_reason(log_path)}); process output in "
                        f"{out / 'stack_output.txt'}")
    say(f"  stood up {run.stood_after:.1f} s after launch; stack stopped (launcher exit {run.exit_code})")
    if walk.played and not walk.end_reason:
        walk.failed = (f"the {cfg.walk_budget_s:g} s walk budget ran out; the executor was at "
                            f"'{walk.last_status or 'no status'}'")
    return dict(walk=walk, run=run, log=log_path)


def last_executor_reason(log_path: Path) -> str:
    """The executor's last mode and reason in the recording, to say why a run went nowhere."""
    from tools.runlog import read_log
    try:
        status = read_log(log_path, ["EXECUTOR_STATUS"]).get("EXECUTOR_STATUS", [])
    except OSError as e:
        return f"no recording: {e}"
    return f"{status[-1][1].mode_name}: {status[-1][1].reason}" if status else "no EXECUTOR_STATUS recorded"


class _Ticker:
    """A line now and then while the stack comes up, so a silent wait is never mistaken for
    a hang."""

    def __init__(self, walk: Walk, every: float = 10.0):
        self.walk, self.every = walk, every
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._t.start()

    def _run(self):
        while not self._stop.wait(self.every):
            if self.walk.planner_ready_s is None and not self.walk.failed:
                say(f"  [{time.monotonic() - self.walk.t0:5.1f} s] waiting for the stack to stand and the "
                    f"planner to put the library on the course ...")

    def stop(self):
        self._stop.set()
        self._t.join(1.0)


def from_recording(log_path: Path, terrain, plan_id: int, goal, tolerance: float, fig10: Path, fig11: Path) -> dict:
    """Figs. 10 and 11 and the walk's figures, all from the recording."""
    from common.library import Library
    from common.plots import plot_walk
    from lcmtypes import executor_status_t as M
    from planner.plots import save_plan_figure
    from tools.runlog import read_log, summarise
    ev = read_log(log_path)
    plans = [m for _, m in ev.get("PLAN", []) if m.plan_id == plan_id]
    plan = Library.from_lcm(plans[-1]) if plans else None
    out = dict(plan=plan)
    if plan is not None:
        rec = sum(1 for s in plan.steps if s.n > 0)
        save_plan_figure(fig10, plan, terrain, title=f"Fig. 10: plan {plan_id} from the planner process "
                         f"(the recorded PLAN)\n{rec} library steps, {len(plan) - rec} planned; goal green")
        out["fig10"] = fig10
    status = ev.get("EXECUTOR_STATUS", [])
    play_t = [ts for ts, m in status if m.mode == M.MODE_PLAYBACK]
    sim = ev.get("SIM_STATE", [])
    if sim and play_t:
        t = np.array([ts for ts, _ in sim])
        body = np.array([m.pos for _, m in sim])
        sel = (t >= min(play_t)) & (t <= max(play_t) + 1e6)       # and the second it settles after
        b = body[sel]
        d = np.hypot(b[:, 0] - goal[0], b[:, 1] - goal[1])
        out.update(walk_s=(max(play_t) - min(play_t)) * 1e-6, path_m=float(np.sum(np.hypot(*np.diff(b[:, :2], axis=0).T))),
                   start_goal_m=float(d[0]), end_goal_m=float(d[-1]), end=b[-1])
    s = summarise(ev, terrain, walk_mode=M.MODE_PLAYBACK)
    out["summary"] = s
    from matplotlib.figure import Figure
    xmin, xmax, ymin, ymax = terrain.extent
    fig = Figure(figsize=(12, max(3.0, 12 * (ymax - ymin) / (xmax - xmin) + 1.2)))
    ax = fig.subplots()
    plot_walk(ax, terrain, s.body, s.feet, s.step_feet)
    from matplotlib.patches import Circle
    ax.add_patch(Circle(tuple(goal), tolerance, fill=False, color="#00c000", lw=2))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_title("Fig. 11: the executor walking the plan in real time (SIM_STATE in the recording)\n"
                 "body black, feet red left / green right")
    fig.tight_layout()
    with atomic_path(fig11) as tmp:
        fig.savefig(tmp, dpi=150)
    out["fig11"] = fig11
    return out


# ---------------------------------------------------------------- the story


def parse_args(argv):
    d = DemoConfig()
    ap = argparse.ArgumentParser(
        prog="trajlib demo",
        description="The paper's experiment on the project's own data: the shipped library, its transfer onto "
                    "one of its terrains (Fig. 8) and onto a course with new rocks (Fig. 9), and in the real "
                    "process stack on the simulator the planner's plan to a goal (Fig. 10) walked by the "
                    "executor (Fig. 11). Prints a summary and where the figures and the log went.")
    ap.add_argument("--out", default=d.out, help="output folder (default %(default)s)")
    ap.add_argument("--library", default=d.library, help="library folder, file or glob (default %(default)s)")
    ap.add_argument("--home", default=d.home, help="one of the library's own terrains, for Fig. 8 (default %(default)s)")
    ap.add_argument("--course", default=d.course,
                    help="the course whose last part gets new rocks; walked in the stack (default %(default)s)")
    ap.add_argument("--new-rocks", default=d.new_rocks, help="board the new rocks come from (default %(default)s)")
    ap.add_argument("--changed-fraction", type=float, default=d.changed_fraction,
                    help="last part of the course replaced (default %(default)s)")
    ap.add_argument("--goal", metavar="X,Y", default=None,
                    help=f"goal on the modified course (default: {d.goal_ahead} m into the changed part, mid-course)")
    ap.add_argument("--tolerance", type=float, default=d.tolerance, help="goal radius, m (default %(default)s)")
    ap.add_argument("--walk-budget", type=float, default=d.walk_budget_s,
                    help="real seconds allowed for planning and walking (default %(default)s)")
    ap.add_argument("--terrain-dir", default=None, help="folder of the real boards, for real:NAME specs")
    ap.add_argument("--no-walk", action="store_true",
                    help="no processes: stop after the transfers and plan Fig. 10 offline")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    cfg = DemoConfig(out=args.out, library=args.library, home=args.home, course=args.course,
                     new_rocks=args.new_rocks, changed_fraction=args.changed_fraction, tolerance=args.tolerance,
                     walk_budget_s=args.walk_budget)
    logging.getLogger("planner").setLevel(logging.WARNING)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    try:
        lines, ok = story(cfg, args, out)
    except TrajlibError as e:
        print(f"trajlib demo: {e}", file=sys.stderr)
        return 2
    lines.append(f"  demo time          {time.monotonic() - t_start:.0f} s")
    write_text_atomic(out / "summary.txt", "\n".join(lines) + "\n")
    say("\n" + "\n".join(lines))
    say(f"  summary            {out / 'summary.txt'}")
    return 0 if ok else 1


def story(cfg: DemoConfig, args, out: Path) -> tuple[list[str], bool]:
    """The five steps; (summary lines, whether the robot reached the goal or was not asked to)."""
    from common.terrain import load_terrain
    tdir = args.terrain_dir

    say(f"1. the library: {cfg.library}")
    shipped = load_shipped(cfg.library)
    terrains = sorted(set(shipped.terrain_of.values()))
    say(f"   {len(shipped.files)} demonstrations, {len(shipped.library)} steps, made on {', '.join(terrains)}; "
        f"every step carries its height feature")

    say(f"2. transfer onto its own terrain {cfg.home} (Fig. 8) ...")
    home = load_terrain(cfg.home, terrain_dir=tdir)
    h = transfer_home(shipped, cfg.home, home, out / "fig08_transfer_home.png")
    say(f"   {h['matched']} of {h['of']} steps matched; {h['back']} of the {h['own']} steps made there back home "
        f"(within {100 * HOME_POS_TOL:.0f} cm, {math.degrees(HOME_YAW_TOL):.0f} deg), {h['spurious']} spurious "
        f"matches of steps made elsewhere")

    course = load_terrain(cfg.course, terrain_dir=tdir)
    new_rocks = load_terrain(cfg.new_rocks, terrain_dir=tdir)
    modified, region = modified_course(course, new_rocks, cfg.changed_fraction)
    label = f"{cfg.course} with x > {region[0]:.2f} m from {cfg.new_rocks}"
    course_file = modified.save(out / "modified_course.npz")
    say(f"3. transfer onto {label} (Fig. 9) ...")
    m = transfer_modified(shipped, modified, region, label, out / "fig09_transfer_modified.png")
    say(f"   {m['matched']} of {m['of']} steps matched, {m['inside']} of them on the changed part")

    if args.goal:
        try:
            goal = tuple(float(v) for v in args.goal.split(","))
        except ValueError:
            goal = ()
        if len(goal) != 2 or not all(map(math.isfinite, goal)):
            raise DemoError(f"--goal {args.goal!r}: expected X,Y in metres")
    else:
        goal = (region[0] + cfg.goal_ahead, 0.5 * (region[2] + region[3]))
    if not bool(modified.contains(*goal)):
        raise DemoError(f"goal {goal} is off the course (extent {modified.extent})")
    x0, y0, _ = sim_start(modified)
    lines = ["", "trajlib demo: summary",
             f"  library            {len(shipped.files)} demonstrations, {len(shipped.library)} steps "
             f"({cfg.library})",
             f"  Fig. 8 (home)      {h['matched']} of {h['of']} matched on {cfg.home}; own steps back home "
             f"{h['back']} of {h['own']}; spurious {h['spurious']}",
             f"  Fig. 9 (modified)  {m['matched']} of {m['of']} matched on {label}; on the changed part "
             f"{m['inside']}",
             f"  goal               ({goal[0]:.2f}, {goal[1]:.2f}) within {cfg.tolerance:.2f} m, "
             f"{math.hypot(goal[0] - x0, goal[1] - y0):.2f} m from the start ({x0:.2f}, {y0:.2f})"]
    figures = [h["figure"], m["figure"]]

    if args.no_walk:
        say("4. (--no-walk) planning offline from the simulator's start pose (Fig. 10) ...")
        p = plan_offline(shipped, modified, goal, cfg.tolerance, out / "fig10_plan.png")
        say(f"   {p['steps']} steps: {p['library_steps']} from the library, {p['planned_steps']} planned "
            f"({p['plan_s']:.1f} s)")
        lines.append(f"  plan (offline)     {p['library_steps']} recorded + {p['planned_steps']} planned steps")
        figures.append(p["figure"])
        lines += ["", "  figures:"] + [f"    {f}" for f in figures] + [f"  course file        {course_file}"]
        return lines, True

    say(f"4. the real process stack on {course_file.name}: GOAL -> planner -> PLAN (Fig. 10); "
        f"5. the executor walks it (Fig. 11) ...")
    r = walk_in_stack(course_file, goal, cfg, out, tdir)
    walk, log_path = r["walk"], r["log"]
    reached = False
    if walk.plan is None:
        lines += [f"  plan               none: {walk.failed}",
                  "  goal reached       NO: there was no plan to walk"]
    else:
        say("   reading the recording for Figs. 10 and 11 ...")
        rec = from_recording(log_path, modified, walk.plan.plan_id, goal, cfg.tolerance,
                             out / "fig10_plan.png", out / "fig11_walk.png")
        figures += [f for f in (rec.get("fig10"), rec.get("fig11")) if f]
        p = walk.plan
        reached = walk.end_reason.split(": ", 1)[-1].startswith("goal reached")
        lines.append(f"  plan               {p.library_steps} recorded + {p.planned_steps} planned steps "
                     f"(planner process, {p.total_s:.1f} s)")
        if reached:
            lines.append(f"  goal reached       yes ({walk.end_reason})")
        else:
            why = f"the executor's reason: {walk.end_reason}" if walk.end_reason else walk.failed
            lines.append(f"  goal reached       NO: {why}; last step played {walk.last_step + 1} of {p.steps}")
        if "walk_s" in rec:
            lines += [f"  time               {rec['walk_s']:.1f} s of playback (real time)",
                      f"  distance           {rec['start_goal_m'] - rec['end_goal_m']:.3f} m towards the goal "
                      f"(body {rec['start_goal_m']:.3f} -> {rec['end_goal_m']:.3f} m from it); body path "
                      f"{rec['path_m']:.2f} m with the crawl's sideways shifts"]
        s = rec.get("summary")
        if s is not None and s.fell:
            lines.append(f"  fell               yes (max roll/pitch {s.max_tilt:.2f} rad)")
        tm = s.timing if s is not None else {}
        if tm:
            lines += [f"  executor timing    {tm['ticks']} ticks ({tm['late_ticks']} late); period error p50 "
                      f"{tm['period_err_p50_ms']:.2f}, p99 {tm['period_err_p99_ms']:.2f}, max "
                      f"{tm['period_err_max_ms']:.2f} ms; compute p50 {tm['compute_p50_ms']:.2f}, p99 "
                      f"{tm['compute_p99_ms']:.2f}, max {tm['compute_max_ms']:.2f} ms"]
    lines += ["", "  figures:"] + [f"    {f}" for f in figures] + [
        f"  log                {log_path}  (replay: lcm-logplayer {log_path})",
        f"  course file        {course_file}",
        f"  process output     {out / 'stack_output.txt'}"]
    return lines, reached


if __name__ == "__main__":
    raise SystemExit(main())
