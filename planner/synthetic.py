"""Steps made from the robot model, for tests, benchmarks and demonstrations of transfer.

A synthetic step is LittleDog's standing stance placed on a terrain at (x, y, yaw): the
standing pose's feet, put at the terrain height under each foot (plus the foot radius),
the body tilted to the plane of the feet and the joint angles from IK. Its action is a
small stepping motion: one leg swings forward by `stride` over a low arc and lands on the
terrain while the body shifts forward a quarter of that, at 100 Hz. Recorded steps are
what the transfer is for; these stand in for them where the pose must be known exactly.

Also here: a library of many such steps walking along a course (the benchmark's 171
steps, like the paper's seven libraries) and a terrain moved by an arbitrary rigid motion
in the plane (to check that steps follow it).
"""

from __future__ import annotations

import logging

import numpy as np

from common.errors import KinematicsError
from common.frames import Pose, matrix_to_quat, quat_from_rpy
from common.kinematics import feet_body, ik_world
from common.library import SAMPLE_RATE, Library, Step
from common.model import load_model, standing_pose
from common.terrain import HeightMap

from .features import GRID, window_inside

log = logging.getLogger(__name__)

#: Legs swing in the crawl order of a forward walk: back right, front right, back left, front left.
CRAWL_ORDER = (3, 1, 2, 0)


def _nominal_feet() -> np.ndarray:
    return feet_body(standing_pose())


def stance_on_terrain(terrain: HeightMap, x: float, y: float, yaw: float):
    """Feet (4, 3) world and body Pose of the standing stance at (x, y, yaw) on the terrain."""
    model = load_model()
    nominal = _nominal_feet()
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    xy = np.array([x, y]) + nominal[:, :2] @ R.T
    feet = np.column_stack([xy, terrain.height(xy[:, 0], xy[:, 1]) + model.foot_radius])
    body = _body_over(feet, nominal, yaw)
    return feet, body


def _body_over(feet, nominal, yaw) -> Pose:
    """Body pose over `feet`: tilted to the feet's plane, heading `yaw`, at standing height."""
    # Plane z = c0 + c1 x + c2 y through the feet (least squares), in the heading frame.
    c, s = np.cos(yaw), np.sin(yaw)
    local = (feet[:, :2] - feet[:, :2].mean(axis=0)) @ np.array([[c, -s], [s, c]])
    A = np.column_stack([np.ones(4), local])
    coef, *_ = np.linalg.lstsq(A, feet[:, 2], rcond=None)
    pitch = -np.arctan(coef[1])
    roll = np.arctan(coef[2])
    quat = quat_from_rpy(roll, pitch, yaw)
    body = Pose(np.zeros(3), quat)
    pos = feet.mean(axis=0) - body.R @ nominal.mean(axis=0)
    return Pose(pos, quat)


def standing_step(terrain: HeightMap, x: float, y: float, yaw: float, swing_leg: int = 3,
                  stride: float = 0.04, clearance: float = 0.03, duration: float = 0.4) -> Step:
    """A step from the standing stance at (x, y, yaw): leg `swing_leg` swings forward by `stride`.

    Raises KinematicsError when a sample needs joint angles outside the limits (terrain too
    steep under the stance).
    """
    feet0, body0 = stance_on_terrain(terrain, x, y, yaw)
    q0 = ik_world(feet0, body0)
    model = load_model()
    n = max(2, int(round(duration * SAMPLE_RATE)))
    t = np.arange(n) / SAMPLE_RATE
    fwd = np.array([np.cos(yaw), np.sin(yaw)])
    land_xy = feet0[swing_leg, :2] + stride * fwd
    land_z = float(terrain.height(land_xy[0], land_xy[1])) + model.foot_radius
    q = np.empty((n, 12))
    body_pos = np.empty((n, 3))
    body_quat = np.empty((n, 4))
    stance = np.ones((n, 4), bool)
    for k in range(n):
        u = k / (n - 1)
        feet = feet0.copy()
        feet[swing_leg, :2] = feet0[swing_leg, :2] + u * stride * fwd
        feet[swing_leg, 2] = (1 - u) * feet0[swing_leg, 2] + u * land_z + clearance * np.sin(np.pi * u)
        body = Pose(body0.pos + np.r_[u * stride / 4 * fwd, 0.0], body0.quat)
        q[k] = ik_world(feet, body)
        body_pos[k], body_quat[k] = body.pos, body.quat
        stance[k, swing_leg] = k == n - 1
    return Step(feet0, body0.pos, body0.quat, q0, t, q, body_pos, body_quat, stance, origin="synthetic")


def standing_library(terrain: HeightMap, poses, name: str = "synthetic", terrain_spec: str | None = None,
                     skip_unreachable: bool = True, **step_kwargs) -> Library:
    """A library of `standing_step`s at poses (x, y, yaw[, swing_leg])."""
    steps = []
    for k, p in enumerate(poses):
        x, y, yaw = p[:3]
        leg = int(p[3]) if len(p) > 3 else CRAWL_ORDER[k % 4]
        try:
            steps.append(standing_step(terrain, x, y, yaw, swing_leg=leg, **step_kwargs))
        except KinematicsError as e:
            if not skip_unreachable:
                raise
            log.debug("no step at (%.3f, %.3f, %.2f): %s", x, y, yaw, e)
    return Library(steps, name=name, terrain=terrain_spec or terrain.meta.get("spec", terrain.name),
                   source="planner.synthetic", meta={"generator": "planner.synthetic.standing_library"})


def random_poses(terrain: HeightMap, n: int, seed: int = 0, max_yaw: float = 0.3, grid=GRID):
    """`n` poses (x, y, yaw) whose feature window lies on the terrain with room to spare."""
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = terrain.extent
    out = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > 1000 * n:
            raise ValueError(f"terrain '{terrain.name}' too small for {n} poses")
        x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        yaw = rng.uniform(-max_yaw, max_yaw)
        # 2 cm of margin, so that the pose's neighbourhood is a candidate too.
        if all(window_inside(terrain, x + dx, y + dy, yaw, grid) for dx in (-0.02, 0.02) for dy in (-0.02, 0.02)):
            out.append((x, y, yaw))
    return out


def course_library(terrain: HeightMap, n: int = 171, walks: int = 7, seed: int = 0,
                   max_yaw: float = 0.25, name: str = "course") -> Library:
    """`n` steps on `walks` straight walks along +x across the terrain (the benchmark library).

    Each walk keeps a lane in y and a heading within `max_yaw` of +x; its stances are
    evenly spaced along the course, with the legs swinging in crawl order. Stances the
    legs cannot reach are replaced by ones slightly further on, so there are `n` steps.
    """
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = terrain.extent
    per_walk = [n // walks + (1 if k < n % walks else 0) for k in range(walks)]
    steps = []
    for w, count in enumerate(per_walk):
        yaw = rng.uniform(-max_yaw, max_yaw)
        lo, hi = ymin + 0.16, ymax - 0.16
        y0 = lo + (hi - lo) * (w + 0.5) / walks
        xmid = (xmin + xmax) / 2
        for made, x0 in enumerate(np.linspace(xmin + 0.22, xmax - 0.22, count)):
            y_walk = y0 + np.tan(yaw) * (x0 - xmid)     # a straight walk at heading yaw
            # An unreachable stance (a foot on a rock top the leg cannot reach): try a
            # little further on, then a little aside.
            for dx, dy in [(d, 0.0) for d in np.arange(6) * 0.01] + [(d, e) for e in (0.02, -0.02, 0.04, -0.04)
                                                                     for d in (0.0, 0.02, 0.04)]:
                if _try_add(steps, terrain, x0 + dx, y_walk + dy, yaw, CRAWL_ORDER[made % 4]):
                    break
    # Still short (very rough terrain): top up with random stances on the course.
    for x, y, yaw in random_poses(terrain, 20 * max(n - len(steps), 0), seed=seed + 1, max_yaw=max_yaw):
        if len(steps) >= n:
            break
        _try_add(steps, terrain, x, y, yaw, CRAWL_ORDER[len(steps) % 4])
    lib = Library(steps, name=name, terrain=terrain.meta.get("spec", terrain.name), source="planner.synthetic",
                  meta={"generator": "planner.synthetic.course_library", "seed": seed, "walks": walks})
    if len(lib) < n:
        log.warning("course_library: only %d of %d steps were reachable on %s", len(lib), n, terrain.name)
    return lib


def _try_add(steps, terrain, x, y, yaw, leg) -> bool:
    if not window_inside(terrain, x, y, yaw):
        return False
    try:
        steps.append(standing_step(terrain, x, y, yaw, swing_leg=leg))
        return True
    except KinematicsError:
        return False


def crawl_steps(planned, clearance: float = 0.035, shift_time: float = 0.3,
                swing_time: float = 0.35) -> list:
    """Steps with joint samples made from footstep-planner steps (planner.footsteps
    PlannedStep, in order): the body moves to the step's placement with four feet down
    (a minimum-jerk shift), then the swing foot travels over an arc `clearance` above the
    higher of its two ends, at 100 Hz, joint angles by IK. They chain: each step starts
    where the one before it ended, as a recorded walk's steps do."""
    if not planned:
        return []
    steps = []
    body_prev, att_prev = None, None
    for p in planned:
        quat = quat_from_rpy(0.0, p.body_pitch, p.body_yaw)
        body = Pose(np.asarray(p.body_pos, float), quat)
        att = np.array([p.body_pitch, p.body_yaw])
        if body_prev is None:
            body_prev, att_prev = body, att
        n_shift = max(1, int(round(shift_time * SAMPLE_RATE)))
        n_swing = max(2, int(round(swing_time * SAMPLE_RATE)))
        a, b = p.start_feet[p.leg], p.end_feet[p.leg]
        top = max(a[2], b[2]) + clearance
        rows = []
        for k in range(n_shift + n_swing):
            feet = p.start_feet.copy()
            if k < n_shift:
                u = k / n_shift
                w = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
                pitch, yaw = att_prev + w * (att - att_prev)
                pose = Pose(body_prev.pos + w * (body.pos - body_prev.pos), quat_from_rpy(0.0, pitch, yaw))
                down = True
            else:
                u = (k - n_shift) / (n_swing - 1)
                feet[p.leg, :2] = a[:2] + u * (b[:2] - a[:2])
                # Up to the apex over the first half, down over the second.
                feet[p.leg, 2] = (a[2] + (top - a[2]) * np.sin(np.pi * u)) if u < 0.5 else \
                    (b[2] + (top - b[2]) * np.sin(np.pi * u))
                pose = body
                down = k == n_shift + n_swing - 1
            if down and k >= n_shift:
                feet[p.leg] = b
            rows.append((feet, pose, down))
        # The planner checked reach at the ends and the top of the swing; between them a
        # target a little past a limit is held at the limit.
        model = load_model()
        q = np.array([np.clip(ik_world(f, pose, check_limits=False), model.q_min, model.q_max)
                      for f, pose, _ in rows])
        stance = np.ones((len(rows), 4), bool)
        stance[:, p.leg] = [d for _, _, d in rows]
        t = np.arange(len(rows)) / SAMPLE_RATE
        steps.append(Step(p.start_feet, body_prev.pos, body_prev.quat, ik_world(p.start_feet, body_prev), t, q,
                          np.array([pose.pos for _, pose, _ in rows]),
                          np.array([pose.quat for _, pose, _ in rows]), stance, origin="synthetic"))
        body_prev, att_prev = body, att
    return steps


def walking_library(terrain: HeightMap, walks, name: str = "walks", tolerance: float = 0.04,
                    skip_failed: bool = False) -> Library:
    """Steps of crawl walks planned by the footstep planner across `terrain`: walks are
    (x0, y0, yaw, x1, y1), from the nominal stance at (x0, y0, yaw) to (x1, y1). A stand-in
    for recorded demonstrations whose steps chain, as a recorded walk's do. A walk the
    planner cannot plan raises FootstepPlanError, or with skip_failed is left out (logged)."""
    from .footsteps import FootstepPlanError, FootstepPlanner
    from .plan import nominal_stance
    planner = FootstepPlanner(terrain)
    steps = []
    for x0, y0, yaw, x1, y1 in walks:
        try:
            plan = planner.plan(nominal_stance(terrain, x0, y0, yaw), goal=(x1, y1), tolerance=tolerance)
        except FootstepPlanError as e:
            if not skip_failed:
                raise
            log.warning("walk (%.2f, %.2f, %.2f) -> (%.2f, %.2f) left out: %s", x0, y0, yaw, x1, y1, e)
            continue
        steps += crawl_steps(plan.steps)
    return Library(steps, name=name, terrain=terrain.meta.get("spec", terrain.name), source="planner.synthetic",
                   meta={"generator": "planner.synthetic.walking_library", "walks": [list(map(float, w)) for w in walks]})


def moved_terrain(hm: HeightMap, dx: float = 0.0, dy: float = 0.0, angle: float = 0.0,
                  center: tuple[float, float] | None = None) -> tuple[HeightMap, Pose]:
    """The terrain turned by `angle` about `center` (default its centre), then shifted.

    Bilinear resampling at the map's own spacing onto the bounding box of the moved map;
    points of the box outside the moved map continue its edge (HeightMap clamping).
    Returns the new map and the motion M (world -> world) that moved it.
    """
    xmin, xmax, ymin, ymax = hm.extent
    cx, cy = center if center is not None else ((xmin + xmax) / 2, (ymin + ymax) / 2)
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    c0 = np.array([cx, cy])
    t = c0 + np.array([dx, dy]) - R @ c0
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmin, ymax], [xmax, ymax]]) @ R.T + t
    res = min(hm.resolution)
    x = np.arange(corners[:, 0].min(), corners[:, 0].max() + res / 2, res)
    y = np.arange(corners[:, 1].min(), corners[:, 1].max() + res / 2, res)
    X, Y = np.meshgrid(x, y)
    P = (np.stack([X.ravel(), Y.ravel()], axis=1) - t) @ R     # inverse motion
    z = hm.height(P[:, 0], P[:, 1]).reshape(X.shape)
    M3 = np.eye(3)
    M3[:2, :2] = R
    motion = Pose(np.array([t[0], t[1], 0.0]), matrix_to_quat(M3))
    meta = dict(hm.meta)
    meta["history"] = list(meta.get("history", [])) + [dict(op="moved", dx=dx, dy=dy, angle=angle,
                                                             center=[float(cx), float(cy)])]
    return HeightMap(x, y, z, name=f"{hm.name}~moved", meta=meta), motion
