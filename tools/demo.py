"""`trajlib demo`: the main job, on the embedded default (the project's own data).

1. The robot model standing on the default course (a figure).
2. The whole process stack of config/sim.toml on the simulator (sim_bridge, robot_driver,
   mocap_bridge, executor, recorder), driven across the course by a scripted teleop: the
   LCM log of the run, a figure of the body and foot traces over the height map (like the
   paper's Fig. 7) and a summary (distance, speed, executor timing).
3. Library transfer (the paper, section V): steps made on one board matched onto the course
   by their local height features, with a figure like the paper's Figs. 8 and 9.

Everything lands in --out (default out/demo); the log replays with lcm-logplayer.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from common.atomic import atomic_path
from common.errors import TrajlibError
from common.frames import Pose, quat_from_rpy, quat_to_matrix
from common.kinematics import feet_world, pinocchio_model
from common.model import LEGS, load_model, standing_pose
from common.terrain import load_terrain

log = logging.getLogger("demo")
DEFAULT_OUT = "out/demo"
DEFAULT_COURSE = "flat,rocks1,logs1,steps1"
# The walk defaults to flat boards, where every run looks alike; the crawl crosses the rough
# boards too (`--walk-course flat,rocks1,logs1,steps1`, docs/executor.md).
DEFAULT_WALK_COURSE = "flat,flat,flat,flat"
TELEOP_SCRIPT = Path(__file__).resolve().parents[1] / "config" / "teleop" / "forward.txt"


def leg_chain_world(q, body: Pose, model=None):
    """Points hip_roll -> hip_pitch -> knee -> foot of each leg, world frame: (4, 4, 3)."""
    model = model or load_model()
    out = np.empty((4, 4, 3))
    for i, g in enumerate(model.legs):
        r, p, k = q[3 * i:3 * i + 3]
        Rr = quat_to_matrix(quat_from_rpy(r, 0.0, 0.0))
        Rp = Rr @ quat_to_matrix(quat_from_rpy(0.0, p, 0.0))
        pts = [g.hip, g.hip + Rr @ g.pitch_offset]
        pts.append(pts[-1] + Rp @ g.knee_offset)
        pts.append(pts[-1] + Rp @ quat_to_matrix(quat_from_rpy(0.0, k, 0.0)) @ g.foot_offset)
        out[i] = body.apply(np.array(pts))
    return out


def figure_model_on_course(course, out_png: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from common.plots import LEG_COLOURS, plot_heightmap

    model = load_model()
    q = standing_pose()
    feet_b = feet_world(q, Pose.identity())
    x0, y0 = 0.3, float(np.mean(course.extent[2:]))
    ground = float(np.max(course.height(feet_b[:, 0] + x0, feet_b[:, 1] + y0)))
    body = Pose.from_xyz_yaw(x0, y0, ground - feet_b[:, 2].min() + model.foot_radius, 0.0)
    chains = leg_chain_world(q, body, model)

    fig = plt.figure(figsize=(12, 6.5))
    ax = fig.add_subplot(2, 1, 1)
    plot_heightmap(ax, course)
    ax.set_title(f"course '{course.name}' with the standing robot (top view)")
    colours = dict(zip(LEGS, LEG_COLOURS))
    for leg, ch in zip(LEGS, chains):
        ax.plot(ch[:, 0], ch[:, 1], "-", color=colours[leg], lw=2)
        ax.plot(ch[-1, 0], ch[-1, 1], "x", color=colours[leg], ms=8, mew=2)
    ax.plot(*body.pos[:2], "ko")
    ax2 = fig.add_subplot(2, 2, 3)
    ax2.set_title("side view (x-z)")
    ax3 = fig.add_subplot(2, 2, 4)
    ax3.set_title("front view (y-z)")
    xs = np.linspace(body.pos[0] - 0.25, body.pos[0] + 0.25, 200)
    ax2.fill_between(xs, course.height(xs, np.full_like(xs, y0)), -0.01, color="0.8")
    ys = np.linspace(y0 - 0.15, y0 + 0.15, 200)
    ax3.fill_between(ys, course.height(np.full_like(ys, x0), ys), -0.01, color="0.8")
    box = body.apply(np.array([[0.17, 0, 0.03], [-0.17, 0, 0.03], [-0.17, 0, -0.03], [0.17, 0, -0.03], [0.17, 0, 0.03]]))
    ax2.plot(box[:, 0], box[:, 2], "k-")
    for leg, ch in zip(LEGS, chains):
        ax2.plot(ch[:, 0], ch[:, 2], "o-", color=colours[leg])
        ax3.plot(ch[:, 1], ch[:, 2], "o-", color=colours[leg])
    for a in (ax2, ax3):
        a.set_aspect("equal")
        a.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return body


def walk_on_simulator(course_spec: str, course, out: Path, script_path: Path) -> list[str]:
    """Step 2: the process stack on the simulator, driven by a teleop script."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common.plots import plot_walk
    from tools.runlog import read_log, summarise
    from tools.stack import Stack
    from tools.teleop import load_script

    log_path = out / "run.lcmlog"
    stack = Stack(course_spec, log_path)
    print(f"launching the stack (config/sim.toml) on '{course_spec}'; walking by {script_path.name} ...",
          flush=True)
    run = stack.run(load_script(script_path))
    with atomic_path(out / "stack_output.txt") as tmp:
        tmp.write_text(run.output)
    if run.stood_after is None:
        raise TrajlibError(f"the executor never stood up; process output in {out / 'stack_output.txt'}")
    s = summarise(read_log(log_path), course)
    fig, ax = plt.subplots(figsize=(12, 3.8))
    plot_walk(ax, course, s.body, s.feet, s.step_feet,
              title=f"walk over '{course_spec}': body (black), feet (red left, green right; bright front)")
    fig.tight_layout()
    with atomic_path(out / "walk.png") as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tm = s.timing
    lines = [
        "",
        f"walk on the simulator, course {course_spec} (process stack, real time)",
        f"  stood up after      {run.stood_after:6.1f} s from launch",
        f"  walking time        {s.walk_time:6.1f} s",
        f"  distance            {s.distance:6.3f} m",
        f"  speed               {100 * s.speed:6.2f} cm/s",
        f"  max roll/pitch      {s.max_tilt:6.3f} rad     min body height {s.min_height:.3f} m",
        f"  fell                {'yes' if s.fell else 'no'}",
        "  modes (s)           " + ", ".join(f"{k} {v:.1f}" for k, v in sorted(s.modes.items())),
    ]
    if tm:
        lines += [
            f"  executor ticks      {tm['ticks']} ({tm['late_ticks']} late), period mean "
            f"{tm['period_mean_ms']:.2f} ms, p99 {tm['period_p99_ms']:.2f} ms",
            f"  period error        p50 {tm['period_err_p50_ms']:.2f} ms, p99 {tm['period_err_p99_ms']:.2f} ms, "
            f"max {tm['period_err_max_ms']:.2f} ms",
            f"  compute per tick    p50 {tm['compute_p50_ms']:.2f} ms, p99 {tm['compute_p99_ms']:.2f} ms, "
            f"max {tm['compute_max_ms']:.2f} ms",
        ]
    lines += [f"  launcher exit       {run.exit_code}",
              f"  log                 {log_path}  (replay: lcm-logplayer {log_path})"]
    return lines


def transfer_demo(course, out: Path) -> list[str]:
    """Step 3: steps made on one board (standing stances, one leg swinging), transferred
    onto the course by their local height features; they should land on its copy of it."""
    from common.terrain import project_board
    from planner.plots import save_transfer_figure
    from planner.synthetic import random_poses, standing_library
    from planner.transfer import transfer_library

    source = project_board("rocks1")
    lib = standing_library(source, random_poses(source, 24, seed=3), name="rocks1-steps", terrain_spec="rocks1")
    result, report = transfer_library(lib, source, course)
    save_transfer_figure(out / "transfer.png", result, course,
                         title=f"{report['matched']} of {len(lib)} steps made on board rocks1, matched on the course")
    result.save(out / "transferred.npz")
    return ["", f"library transfer: {report['matched']} of {len(lib)} steps made on board rocks1 matched "
                f"on the course in {report['time_total_s']:.1f} s",
            f"  transferred library {out / 'transferred.npz'}, figure {out / 'transfer.png'}"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib demo", description=
                                 "Run the main job on the project's own data and say where the "
                                 "results went: the model, a walk of the whole process stack on "
                                 "the simulator (log, figure, summary) and a library transfer.")
    ap.add_argument("--out", default=DEFAULT_OUT, help="output folder (default %(default)s)")
    ap.add_argument("--course", default=DEFAULT_COURSE, help="terrain course spec (default %(default)s)")
    ap.add_argument("--walk-course", default=DEFAULT_WALK_COURSE,
                    help="terrain of the simulator walk (default %(default)s)")
    ap.add_argument("--script", default=str(TELEOP_SCRIPT), help="teleop script for the walk (default %(default)s)")
    ap.add_argument("--no-walk", action="store_true", help="skip the simulator walk")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        course = load_terrain(args.course)
        model = load_model()
        pm = pinocchio_model()
        body = figure_model_on_course(course, out / "model_on_course.png")
        summary = [
            "trajlib demo",
            f"model: {model.urdf_path.name}, mass {model.total_mass:.4f} kg (Pinocchio {pm.total_mass():.4f})",
            f"course: {course.name}, {course.extent[1] - course.extent[0]:.2f} x "
            f"{course.extent[3] - course.extent[2]:.2f} m, grid {course.shape}",
            f"standing body pose: {np.round(body.pos, 4).tolist()}",
        ]
        print("\n".join(summary), flush=True)
        if not args.no_walk:
            walk_course = course if args.walk_course == args.course else load_terrain(args.walk_course)
            lines = walk_on_simulator(args.walk_course, walk_course, out, Path(args.script))
            print("\n".join(lines), flush=True)
            summary += lines
        lines = transfer_demo(course, out)
        print("\n".join(lines), flush=True)
        summary += lines
        with atomic_path(out / "summary.txt") as tmp:
            tmp.write_text("\n".join(summary) + "\n")
    except TrajlibError as e:
        print(f"trajlib demo: {e}", file=sys.stderr)
        return 2
    print("")
    for name in ("model_on_course.png", "walk.png", "transfer.png", "summary.txt", "run.lcmlog"):
        if (out / name).exists():
            print(f"  {out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
