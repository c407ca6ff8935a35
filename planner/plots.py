"""Figures of transferred libraries: the steps drawn on the height map (paper, Figs. 8 and 9).

Crosses mark the feet at the start of every step; lines trace the body (black) and each
moving foot (red = left side, green = right side; bright = front, dark = back), as in the
paper. Functions draw on a matplotlib Axes and never pick a backend or show a window.
"""

from __future__ import annotations

import numpy as np

from common.frames import Pose, quat_normalize
from common.kinematics import feet_body
from common.plots import LEG_COLOURS, plot_heightmap


def step_traces(step):
    """(body (n, 3), feet (n, 4, 3)) world positions over the step's samples."""
    if step.n == 0:
        return step.start_body_pos[None, :], step.start_feet[None, :, :]
    feet = np.empty((step.n, 4, 3))
    for k in range(step.n):
        pose = Pose(step.body_pos[k], quat_normalize(step.body_quat[k]))
        feet[k] = pose.apply(feet_body(step.q[k]))
    return step.body_pos, feet


def draw_step(ax, st):
    """One step as the paper draws it: the body's trace (black), the moving feet's traces,
    crosses at the four feet where it starts."""
    body, feet = step_traces(st)
    ax.plot(body[:, 0], body[:, 1], "-", color="k", lw=1.0)
    for leg in range(4):
        ax.plot(st.start_feet[leg, 0], st.start_feet[leg, 1], "x", color=LEG_COLOURS[leg], ms=4, mew=1.0)
        if st.n and not st.stance[:, leg].all():
            ax.plot(feet[:, leg, 0], feet[:, leg, 1], "-", color=LEG_COLOURS[leg], lw=1.0)


def plot_steps(ax, library, terrain=None, region=None, label_scores: bool = False):
    """Draw the steps of `library` (over `terrain`'s height map when given) on `ax`.

    `region` (xmin, xmax, ymin, ymax) outlines a rectangle, e.g. the modified part of a
    terrain. Returns the number of steps drawn.
    """
    if terrain is not None:
        plot_heightmap(ax, terrain, colorbar=False)
    for st in library.steps:
        draw_step(ax, st)
        if label_scores and st.origin == "transferred":
            c = st.start_feet.mean(axis=0)
            ax.annotate(f"{st.source_step}", (c[0], c[1]), fontsize=5, color="k")
    if region is not None:
        x0, x1, y0, y1 = region
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "--", color="magenta", lw=1.2)
    return len(library)


def save_transfer_figure(path, library, terrain, title: str | None = None, region=None):
    """Write the figure of `library` on `terrain` to `path` (PNG, PDF, ... by suffix)."""
    # A bare Figure needs no pyplot and no backend, so this is safe in any process.
    from matplotlib.figure import Figure

    from common.atomic import atomic_path

    xmin, xmax, ymin, ymax = terrain.extent
    width = 12.0
    height = max(3.0, width * (ymax - ymin) / (xmax - xmin) + 1.2)
    fig = Figure(figsize=(width, height))
    ax = fig.subplots()
    plot_steps(ax, library, terrain, region=region)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_title(title or f"{library.name}: {len(library)} steps")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150)
    return path


def plot_plan(ax, library, terrain=None, goal=None):
    """The paper's Fig. 10: a final library on the height map. Steps with joint samples
    with their traces (black body, coloured feet) and crosses at the feet where each
    starts; planned steps as crosses at their footholds with their hypothetical body path
    (dashed); the goal as a green spot with its tolerance."""
    if terrain is not None:
        plot_heightmap(ax, terrain, colorbar=False)
    planned_body = []
    for st in library.steps:
        if st.n == 0:
            feet = st.final_feet()
            for leg in range(4):
                ax.plot(feet[leg, 0], feet[leg, 1], "x", color=LEG_COLOURS[leg], ms=4, mew=1.0)
            if st.planned_body is not None:
                planned_body.append(st.planned_body[:2])
            continue
        if planned_body:
            planned_body.append(st.start_body_pos[:2])
            pb = np.array(planned_body)
            ax.plot(pb[:, 0], pb[:, 1], "--", color="k", lw=0.8)
            planned_body = []
        draw_step(ax, st)
    if len(planned_body) > 1:
        pb = np.array(planned_body)
        ax.plot(pb[:, 0], pb[:, 1], "--", color="k", lw=0.8)
    goal = library.goal if goal is None else goal
    if goal is not None:
        from matplotlib.patches import Circle
        ax.add_patch(Circle((goal[0], goal[1]), max(library.goal_tolerance, 0.01), color="#00c000", alpha=0.8))


def save_plan_figure(path, library, terrain, title: str | None = None):
    """Write the figure of a plan (plot_plan) to `path`."""
    from matplotlib.figure import Figure

    from common.atomic import atomic_path

    xmin, xmax, ymin, ymax = terrain.extent
    width = 12.0
    fig = Figure(figsize=(width, max(3.0, width * (ymax - ymin) / (xmax - xmin) + 1.2)))
    ax = fig.subplots()
    plot_plan(ax, library, terrain)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    rec = sum(1 for s in library.steps if s.n > 0)
    ax.set_title(title or f"{library.name}: {rec} library steps, {len(library) - rec} planned")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150)
    return path
