"""The flowing crawl (executor/flow.py): the ZMP preview, the body moving through the swings,
planning off the tick, the lift gate and the gait registry."""

import threading
import time

import numpy as np
import pytest

from common.frames import Pose
from executor.core import ExecutorConfig, ExecutorCore
from executor.flow import DT, GAITS, FlowGait, make_gait, preview_gains
from executor.gait import GAIT_PRESETS, CrawlGait, GaitConfig, stability_margin
from test_executor_core import STAND, WALK, PerfectRobot, run


def simulate_preview(ref_of, x0, seconds, height=0.125, horizon=0.6, r=1e-6):
    """The preview controller as FlowGait runs it, on one axis: COM and ZMP per step."""
    A, B, C, K, f = preview_gains(height, horizon, r)
    x = np.array([[x0], [0.0], [0.0]])
    out = []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        ref = ref_of(t + DT * np.arange(1, len(f) + 1))[:, None]
        c = x[0].copy()
        xr = x.copy()
        xr[0] = 0.0
        u = -(K @ xr)[0] + f @ (ref - c)
        x = A @ x + B * u[None, :]
        out.append((t + DT, float(x[0, 0]), float((C @ x)[0, 0])))
    return np.array(out)


def test_preview_tracks_a_constant_reference_without_offset_far_from_the_origin():
    # In absolute coordinates the truncated preview left an offset of about 1 % of the
    # position: 5 cm at 5 m. Relative to the COM it settles on the reference exactly.
    tr = simulate_preview(lambda t: np.full_like(t, 5.0), 4.9, 3.0)
    assert abs(tr[-1, 1] - 5.0) < 1e-4 and abs(tr[-1, 2] - 5.0) < 1e-4


def test_preview_com_leads_a_step_and_the_zmp_follows_it():
    tr = simulate_preview(lambda t: (t >= 1.0) * 0.05, 0.0, 2.5)
    t, com, zmp = tr.T
    # The COM starts moving before the reference does (preview), the ZMP ends on it.
    assert com[np.searchsorted(t, 0.95)] > 0.01
    assert abs(zmp[-1] - 0.05) < 1e-3 and abs(com[-1] - 0.05) < 1e-3
    # ... and never overshoots far: the ZMP stays within 30 % of the step beyond it.
    assert zmp.max() < 0.05 * 1.3 and zmp.min() > -0.05 * 0.7


def test_registry_and_presets():
    assert GAITS["crawl"] is CrawlGait and GAITS["flow"] is FlowGait
    assert type(make_gait(GaitConfig())) is CrawlGait             # the default
    assert type(make_gait(GaitConfig(**GAIT_PRESETS["crawl"]))) is CrawlGait
    assert isinstance(make_gait(GaitConfig(**GAIT_PRESETS["flow"])), FlowGait)
    with pytest.raises(ValueError, match="unknown gait style 'trot'"):
        make_gait(GaitConfig(style="trot"))


def walked(style: str, seconds=10.0, vx=0.12, background=False, plan_thread=False):
    core = ExecutorCore(ExecutorConfig(gait=GaitConfig(**GAIT_PRESETS[style])))
    robot = PerfectRobot()
    out, t = run(core, robot, 0.0, 3.0)
    assert out.mode == STAND
    core.plan_in_background(background)
    stop = threading.Event()
    errors = []

    def planner():
        while not stop.is_set():
            try:
                core.plan_ahead()
            except Exception as e:     # noqa: BLE001 - the test reports it
                errors.append(e)
            stop.wait(0.002)
    th = threading.Thread(target=planner, daemon=True) if plan_thread else None
    if th:
        th.start()
    x0 = robot.body.pos[0]
    n = int(round(seconds / 0.01))
    for k in range(n):
        out = core.tick(robot.input(t + k * 0.01, teleop=(vx, 0.0, 0.0), teleop_age=0.0))
        robot.apply(out)
        if background and not plan_thread:
            core.plan_ahead()
        elif plan_thread:
            time.sleep(0.003)        # ticks with time between them, as in the process (10 ms there)
    stop.set()
    if th:
        th.join(1.0)
    assert not errors, errors
    return core, robot, robot.body.pos[0] - x0, out


def test_flow_walks_faster_than_the_crawl_at_the_same_command():
    _, _, d_crawl, out_c = walked("crawl")
    core, _, d_flow, out_f = walked("flow")
    assert out_c.mode == WALK and out_f.mode == WALK
    assert d_flow > 1.5 * d_crawl, (d_flow, d_crawl)
    assert core.gait.steps_done >= 16


def test_planning_off_the_tick_the_tick_only_samples():
    core = ExecutorCore(ExecutorConfig(gait=GaitConfig(**GAIT_PRESETS["flow"])))
    calls = {"tick": 0, "ahead": 0}
    orig = core.gait.plan_next
    inside = {"ahead": False}

    def counted(*a, **kw):
        calls["ahead" if inside["ahead"] else "tick"] += 1
        return orig(*a, **kw)
    core.gait.plan_next = counted
    robot = PerfectRobot()
    out, t = run(core, robot, 0.0, 3.0)
    core.plan_in_background()
    x0 = robot.body.pos[0]
    for k in range(600):
        out = core.tick(robot.input(t + k * 0.01, teleop=(0.1, 0.0, 0.0), teleop_age=0.0))
        robot.apply(out)
        inside["ahead"] = True
        core.plan_ahead()
        inside["ahead"] = False
    assert calls["tick"] == 0 and calls["ahead"] >= 10
    assert robot.body.pos[0] - x0 > 0.2


def test_planning_in_a_thread_walks_as_well():
    core, robot, d, out = walked("flow", seconds=6.0, background=True, plan_thread=True)
    assert out.mode == WALK and d > 0.2 and core.gait.steps_done >= 8


def test_a_leg_lifts_only_with_the_centre_of_mass_inside_its_triangle():
    g = FlowGait(GaitConfig(**GAIT_PRESETS["flow"]))
    robot = PerfectRobot()
    from common.kinematics import feet_world
    feet = feet_world(robot.q, robot.body, g.model)
    g.start(feet, robot.body, 0.0)
    g.set_velocity(0.1, 0.0, 0.0)
    g.observe_feet(feet)
    g.observe_body(robot.body)
    g.update(0.0)
    st = g.plans[0]
    tri = g.footholds[st["stance"], :2]
    inside = Pose(np.r_[st["zmp_in"], robot.body.pos[2]], robot.body.quat)
    g.preview[0] = st["zmp_in"]
    g.observe_body(inside)
    assert stability_margin(st["zmp_in"], tri) > st["lift_margin"]
    assert g.ready_to_lift(st)
    # The measured body 4 cm towards the leg that would lift: not yet ...
    away = Pose(inside.pos + np.r_[g.footholds[st["leg"], :2] - st["zmp_in"], 0.0] * 0.04 /
                np.linalg.norm(g.footholds[st["leg"], :2] - st["zmp_in"]), inside.quat)
    g.observe_body(away)
    assert not g.ready_to_lift(st)
    # ... nor with the planned COM short of the triangle, however the body is measured ...
    g.observe_body(inside)
    g.preview[0] = st["zmp_from"] if stability_margin(st["zmp_from"], tri) < st["lift_margin"] else away.pos[:2]
    assert not g.ready_to_lift(st)
    # ... until it has waited lift_wait on four feet.
    g.delay(g.cfg.lift_wait)
    assert g.ready_to_lift(st)


def test_zmp_reference_stays_inside_each_swing_triangle():
    core, _, _, _ = walked("flow", seconds=4.0)
    g = core.gait
    for p in list(g.plans):
        tri = p["state_before"]["feet"][p["stance"], :2]
        for key in ("zmp_in", "zmp"):
            assert stability_margin(p[key], tri) >= g.cfg.margin - 1e-6 or \
                np.allclose(p[key], tri.mean(axis=0))


def test_the_flowing_crawl_scores_the_foothold_with_the_lower_leg_where_its_step_puts_it():
    # As the crawl does (tests/test_gait.py): a rock 5 cm behind a front foothold, which the
    # lower leg as it stands clears, lies under the shin of the leg reaching out from the body
    # placed for the step; the step is planned again with the foothold moved off it.
    import dataclasses
    from common.kinematics import feet_world
    from common.model import load_model, standing_pose
    from common.terrain import HeightMap, flat_board
    m = load_model()
    g = FlowGait(GaitConfig(**GAIT_PRESETS["flow"]), terrain=flat_board(), model=m)
    body = Pose.from_xyz_yaw(0.1, 0.305, 0.145, 0.0)
    feet = feet_world(standing_pose(), body, m)
    feet[:, 2] = m.foot_radius
    g.start(feet, body, 0.0)
    g.set_velocity(0.12, 0.0, 0.0)
    t = 0.0
    while not any(p["leg"] == 0 and not p["lifted"] for p in g.plans) or t < 2.0:
        g.update(t)
        g.plan_ahead()
        t += 0.01
    plan = next(p for p in g.plans if p["leg"] == 0 and not p["lifted"])
    pred, t0 = plan["state_before"], plan["t0"]
    target = plan["target"]
    assert g.knee_rel_at(0, plan["body_to"], target)[0] < -0.06       # the knee far behind the foot
    flat = g.terrain
    X, Y = np.meshgrid(flat.x, flat.y)
    rock = (np.abs(X - (target[0] - 0.05)) < 0.012) & (np.abs(Y - target[1]) < 0.02)
    g.terrain = HeightMap(flat.x, flat.y, np.where(rock, 0.05, flat.z), "rock behind")
    assert g.foothold_shin(target, g.knee_rel(0)) == 0.0               # the standing check passes it
    cfg = g.cfg
    g.cfg = dataclasses.replace(cfg, leg_check=False)
    unchecked, _ = g.plan_next(pred, t0, False)
    g.cfg = cfg
    checked, _ = g.plan_next(pred, t0, False)

    def shin(step):
        return g.shin_penetration(0, step["body_to"], [step["target"]])

    def scored(step):          # as the foothold choice scores it (common.footholds probes)
        return g.foothold_shin(step["target"], g.knee_rel_at(0, step["body_to"], step["target"]))
    assert shin(unchecked) > 0.005
    # The choice's own measure. Under the shin's axis (`shin`) the foothold chosen again
    # looks clear; the simulator's capsule still touches the rock's side (docs/executor.md).
    assert scored(checked) < 0.6 * scored(unchecked)
    assert shin(checked) < 0.5 * shin(unchecked)
