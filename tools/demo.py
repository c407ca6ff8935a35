"""`trajlib demo`: the main job, on the embedded default (the project's own data).

At this stage it shows what exists: the robot model (from the URDF, through Pinocchio and the
closed-form kinematics) standing on a course of the project's generated boards, as a figure,
and a summary of the model. Later stages grow it into the whole story on the simulator.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from common.atomic import atomic_path
from common.errors import TrajlibError
from common.frames import Pose
from common.kinematics import feet_world, pinocchio_model
from common.model import LEGS, load_model, standing_pose
from common.terrain import load_terrain

log = logging.getLogger("demo")
DEFAULT_COURSE = "flat,rocks1,logs1,steps1"


def leg_chain_world(q, body: Pose, model=None):
    """Points hip_roll -> hip_pitch -> knee -> foot of each leg, world frame: (4, 4, 3)."""
    from common.kinematics import _rx, _ry
    model = model or load_model()
    out = np.empty((4, 4, 3))
    for i, g in enumerate(model.legs):
        r, p, k = q[3 * i:3 * i + 3]
        Rr = _rx(r)
        Rp = Rr @ _ry(p)
        pts = [g.hip, g.hip + Rr @ g.pitch_offset]
        pts.append(pts[-1] + Rp @ g.knee_offset)
        pts.append(pts[-1] + Rp @ _ry(k) @ g.foot_offset)
        out[i] = body.apply(np.array(pts))
    return out


def figure_model_on_course(course, out_png: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tools.plots import plot_heightmap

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
    colours = {"front_left": "red", "back_left": "darkred", "front_right": "lime", "back_right": "darkgreen"}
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib demo", description=
                                 "Run the main job on the project's own data and say where the "
                                 "results went.")
    ap.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    ap.add_argument("--course", default=DEFAULT_COURSE, help=f"terrain course spec (default {DEFAULT_COURSE})")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        course = load_terrain(args.course)
        model = load_model()
        pm = pinocchio_model()
        body = figure_model_on_course(course, out / "model_on_course.png")
        summary = [
            "trajlib demo (foundation stage)",
            f"model: {model.urdf_path.name}, mass {model.total_mass:.4f} kg (Pinocchio {pm.total_mass():.4f})",
            f"course: {course.name}, {course.extent[1] - course.extent[0]:.2f} x "
            f"{course.extent[3] - course.extent[2]:.2f} m, grid {course.shape}",
            f"standing body pose: {np.round(body.pos, 4).tolist()}",
        ]
        with atomic_path(out / "summary.txt") as tmp:
            tmp.write_text("\n".join(summary) + "\n")
    except TrajlibError as e:
        print(f"trajlib demo: {e}", file=sys.stderr)
        return 2
    print("\n".join(summary))
    print(f"figure:  {out / 'model_on_course.png'}")
    print(f"summary: {out / 'summary.txt'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
