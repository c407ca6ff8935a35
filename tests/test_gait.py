"""Kinematic checks of the crawl (no simulator): stability margin, reach on flat ground,
reference drift, the closed-form statics against Pinocchio."""

import numpy as np

from common.frames import Pose, quat_from_rpy
from common.kinematics import feet_world, leg_ik, pinocchio_model
from common.model import load_model, standing_pose
from common.terrain import flat_board
from common.frames import stance_frame
from executor.gait import CrawlGait, stability_margin
from executor.statics import gravity_torques, leg_jacobian


def _crawl_on_flat(vx=0.06):
    """A crawl standing on a flat board, commanded to walk at vx from t = 0; and its model."""
    m = load_model()
    g = CrawlGait(terrain=flat_board(), model=m)
    body = Pose.from_xyz_yaw(0.1, 0.305, 0.145, 0.0)
    feet = feet_world(standing_pose(), body, m)
    feet[:, 2] = m.foot_radius
    g.start(feet, body, 0.0)
    g.set_velocity(vx, 0.0, 0.0)
    return g, m


def _walk(seconds=20.0, vx=0.06):
    g, m = _crawl_on_flat(vx)
    outs, t = [], 0.0
    while t < seconds:
        outs.append(g.update(t))
        t += 0.01
    return g, m, outs


def test_margin_and_reach_on_flat():
    g, m, outs = _walk()
    worst = np.inf
    for out in outs:
        local = out.body.apply_inverse(out.feet)
        for i in range(4):
            leg_ik(i, local[i], m)                   # raises when out of reach
        if out.phase == "swing":
            worst = min(worst, stability_margin(out.body.pos[:2], out.feet[out.stance, :2]))
    assert g.steps_done >= 16
    # The swing starts with a quarter of the shift's time left, the body 90 % of the way
    # into the margin region: within 1 cm of the full margin then, never outside it.
    assert g.cfg.margin - 0.01 <= worst < g.cfg.margin


def test_reference_stays_with_the_stance_and_moves():
    g, m, outs = _walk()
    f = stance_frame(g.footholds)
    assert np.hypot(g.ref[0] - f.x, g.ref[1] - f.y) <= g.cfg.ref_slack + 1e-9
    assert f.x - 0.1 > 0.4 * 0.06 * 17.0               # walked forward
    assert abs(f.y - 0.305) < 0.02                     # and straight


def test_statics_match_pinocchio():
    m = load_model()
    rng = np.random.default_rng(0)
    pm = pinocchio_model()
    for _ in range(5):
        q = standing_pose() + 0.2 * rng.standard_normal(12)
        J = pm.foot_jacobians(q)
        for leg in range(4):
            _, Jl = leg_jacobian(leg, q[3 * leg:3 * leg + 3], m)
            assert np.allclose(Jl, J[leg][:, 3 * leg:3 * leg + 3], atol=1e-9)
        body = Pose(np.array([0.3, 0.2, 0.14]), quat_from_rpy(0.1, -0.1, 0.3))
        tau = gravity_torques(q, body, [True, True, False, True], m)
        assert np.all(np.isfinite(tau)) and abs(tau[6:9]).max() == 0.0


def test_unreachable_foot_targets_give_continuous_joint_targets():
    # A swing foot rising beside a body shifted away from it runs into the hip-roll limit;
    # the set-points must stay at the limit, not leap to another pose (a leap of 0.5 rad
    # once drove a swinging foot into the ground and tipped the robot over).
    from common.kinematics import KinematicsError
    from executor.gait import ik_towards
    m = load_model()
    leg = 1                                            # front_right
    g = m.legs[leg]
    foot0 = np.array([g.hip[0], g.hip[1] - 0.02, g.hip[2] - 0.11])
    prev, clipped, out_of_reach = None, 0, 0
    for k in range(2000):                              # 0.2 mm steps outwards, then upwards
        foot = foot0 + ([0.0, -2e-4 * k, 0.0] if k < 1000 else [0.0, -0.2, 2e-4 * (k - 1000)])
        try:
            q = leg_ik(leg, foot, m)
        except KinematicsError as e:
            q = ik_towards(leg, foot, m)
            clipped += "outside" in str(e)
            out_of_reach += "out of reach" in str(e)
        assert np.all(q >= m.q_min[3:6] - 1e-12) and np.all(q <= m.q_max[3:6] + 1e-12)
        if prev is not None:
            assert np.abs(q - prev).max() < 0.1, (k, prev, q)     # the knee at full stretch moves fastest
        prev = q
    assert clipped > 20 and out_of_reach > 20          # both fallbacks were exercised


def _crawl_at_rest():
    from executor.gait import GaitConfig
    m = load_model()
    g = CrawlGait(GaitConfig(plan_between_ticks=True), terrain=flat_board(), model=m)
    body = Pose.from_xyz_yaw(0.1, 0.305, 0.145, 0.0)
    feet = feet_world(standing_pose(), body, m)
    feet[:, 2] = m.foot_radius
    g.start(feet, body, 0.0)
    return g, feet, body


def _same_step(a, b):
    for key in ("leg", "t0", "t_shift", "z_clear"):
        assert a.step[key] == b.step[key], key
    for key in ("start", "target"):
        np.testing.assert_array_equal(a.step[key], b.step[key])
    np.testing.assert_array_equal(a.step["body_to"].pos, b.step["body_to"].pos)
    np.testing.assert_array_equal(a.step["body_to"].quat, b.step["body_to"].quat)
    np.testing.assert_array_equal(a.ref, b.ref)


def test_planned_between_ticks_the_crawl_takes_the_step_the_tick_would_have_planned():
    """Background planning (the executor's planning thread): from rest a tick requests the
    first step, plan_ahead plans it from the stance of that tick, and the tick plan_lead
    later takes it; it is the step a tick planning for itself makes from that stance."""
    g, _, _ = _crawl_at_rest()
    ref, _, _ = _crawl_at_rest()
    for c in (g, ref):
        c.set_velocity(0.06, 0.0, 0.0)
    g.background = True
    assert g.update(0.0).phase == "idle"          # the request
    assert g.plan_ahead() == 1 and g.plan_ahead() == 0 and g.ahead is not None
    assert g.update(0.01).phase == "idle"         # not due yet
    out, want = g.update(0.02), ref.update(0.02)
    assert out.phase == want.phase == "shift" and g.ahead is None
    _same_step(g, ref)


def test_the_step_does_not_depend_on_when_the_thread_plans_it():
    """A walk of several steps is the same, tick for tick, whether the planning thread plans
    every step, some of them or none (the ticks then plan each from the recorded state):
    what the thread's timing decides cannot change the commands (replay relies on it)."""
    walks = []
    for every in (1, 3, None):
        g, feet, _ = _crawl_at_rest()
        g.background = True
        g.set_velocity(0.08, 0.0, 0.0)
        rng = np.random.default_rng(0)
        out_feet, planned = [], 0
        for k in range(900):
            # Measured feet wander a little, as they do: each request records them as they are.
            g.observe_feet(g.footholds + rng.normal(0.0, 0.002, (4, 3)))
            out = g.update(0.01 * k)
            out_feet.append(np.r_[out.feet.ravel(), out.body.pos])
            if every is not None and k % every == 0:
                planned += g.plan_ahead()
        assert g.steps_done >= 7
        assert (planned > 0) == (every is not None)
        walks.append(np.array(out_feet))
    np.testing.assert_array_equal(walks[0], walks[1])
    np.testing.assert_array_equal(walks[0], walks[2])


def test_a_requested_step_is_planned_from_the_feet_measured_at_the_request():
    g, feet, _ = _crawl_at_rest()
    ref, _, _ = _crawl_at_rest()
    g.background = True
    for c in (g, ref):
        c.set_velocity(0.06, 0.0, 0.0)
        c.observe_feet(feet + [0.01, 0.0, 0.0])
    g.update(0.0)
    g.observe_feet(feet)                          # the next ticks measure other feet
    g.update(0.01)
    g.update(0.02)
    ref.update(0.02)
    _same_step(g, ref)


def test_a_requested_step_is_planned_again_when_the_command_or_the_stance_changed():
    g, feet, body = _crawl_at_rest()
    g.background = True
    g.set_velocity(0.06, 0.0, 0.0)
    g.update(0.0)
    assert g.plan_ahead() == 1
    g.set_velocity(0.0, 0.06, 0.0)                # the operator turned the stick meanwhile
    ref, _, _ = _crawl_at_rest()
    ref.set_velocity(0.0, 0.06, 0.0)
    assert g.update(0.02).phase == "shift" and ref.update(0.02).phase == "shift"
    _same_step(g, ref)                            # planned in the tick, with the new command

    g, feet, body = _crawl_at_rest()
    g.background = True
    g.set_velocity(0.06, 0.0, 0.0)
    g.update(0.0)
    g.set_velocity(0.0605, 0.0, 0.0)              # within the tolerance: the request stands
    assert g.plan_ahead() == 1
    plan = g.ahead
    g.update(0.02)
    np.testing.assert_array_equal(g.step["target"], plan["step"]["target"])

    g, feet, body = _crawl_at_rest()
    g.background = True
    g.set_velocity(0.06, 0.0, 0.0)
    g.update(0.0)
    g.start(feet, body, 0.01)                     # the stance was taken again (a stand)
    assert g.ahead is None and g.plan_ahead() == 0
    g.update(0.01)                                # a new request, from the new stance
    assert g.update(0.03).phase == "shift"

    g, feet, body = _crawl_at_rest()
    g.background = True
    g.set_velocity(0.06, 0.0, 0.0)
    g.add_footholds([(1, feet[1] + [0.03, 0.0, 0.0])])
    g.update(0.0)
    assert g.plan_ahead() == 1 and g.ahead["queued"] is not None
    g.queue.clear()                               # a new plan replaced the queue meanwhile
    g.queue.append((1, feet[1] + [0.02, 0.0, 0.0]))
    g.update(0.02)
    np.testing.assert_allclose(g.step["target"], feet[1] + [0.02, 0.0, 0.0])
    assert not g.queue


def _before_step(leg=0, seconds=6.0):
    """A crawl on flat ground after `seconds` of walking, about to plan a step of `leg`
    (0: front left, 3: back right)."""
    g, _ = _crawl_on_flat()
    t = 0.0
    while t < seconds or not (g.idle and g.next_leg() == leg):
        g.update(t)
        t += 0.01
    return g, t


def _steps_without_and_with_the_leg_check(g, t):
    """The next step of crawl g planned with GaitConfig.leg_check off, then on."""
    import dataclasses
    cfg = g.cfg
    g.cfg = dataclasses.replace(cfg, leg_check=False)
    unchecked = g.next_step(t)
    g.cfg = cfg
    return unchecked, g.next_step(t)


def test_the_foothold_is_scored_with_the_lower_leg_where_the_step_puts_it():
    # Reaching out from the body placed for its step, a front leg's shin lies flat, its knee
    # far behind the foot: a rock 5 cm behind the foothold, which the lower leg as it stands
    # clears, is under it. The crawl scores the foothold again with the knee where it will
    # be and moves it; without that check the shin rests on the rock.
    from common.terrain import HeightMap
    g, t = _before_step()
    plan = g.next_step(t)
    target, body = plan["target"], plan["body_to"]
    kr = g.knee_rel_at(0, body, target)
    assert kr[0] < -0.06 and kr[2] < 0.07          # the knee behind the foot and low
    flat = g.terrain
    z = flat.z.copy()
    X, Y = np.meshgrid(flat.x, flat.y)
    rock = (np.abs(X - (target[0] - 0.05)) < 0.012) & (np.abs(Y - target[1]) < 0.02)
    z[rock] = 0.05
    g.terrain = HeightMap(flat.x, flat.y, z, "rock behind")
    standing = g.knee_rel(0)
    assert g.foothold_shin(target, standing) == 0.0          # the standing check passes it
    unchecked, checked = _steps_without_and_with_the_leg_check(g, t)

    def shin(step):
        return g.shin_penetration(0, step["body_to"], [step["target"]])

    def scored(step):          # as the foothold choice scores it (common.footholds probes)
        return g.foothold_shin(step["target"], g.knee_rel_at(0, step["body_to"], step["target"]))
    assert shin(unchecked) > 0.005
    # The choice's own measure. Under the shin's axis (`shin`) the foothold chosen again
    # looks clear; the simulator's capsule still touches the rock's side (docs/executor.md).
    assert scored(checked) < 0.5 * scored(unchecked)
    assert shin(checked) < 0.5 * shin(unchecked)


def test_the_swing_rises_until_the_lower_leg_clears_the_terrain_on_the_way_across():
    g, t = _before_step()
    plan = g.next_step(t)
    start, target, body, z_clear = plan["start"], plan["target"], plan["body_to"], plan["z_clear"]
    # A ridge across the path a little short of the foothold, under the knee (hanging behind
    # and below the foot as it reaches out) but not under the foot's path at its height.
    from common.terrain import HeightMap
    st = dict(start=start, target=target, z_clear=z_clear)
    across = [g.swing_point(st, s) for s in np.linspace(0.3, 0.75, 6)]
    flat = g.terrain
    X, Y = np.meshgrid(flat.x, flat.y)
    # Put the ridge just below where the knee passes at 60 % of the swing.
    kr = g.knee_rel_at(0, body, across[3])
    knee = across[3] + kr
    z = np.where((np.abs(X - knee[0]) < 0.01) & (np.abs(Y - knee[1]) < 0.03), knee[2] - 0.01, 0.0)
    g.terrain = HeightMap(flat.x, flat.y, z, "ridge")
    assert g.shin_penetration(0, body, across) > 0.0
    raised = g.leg_clearance(0, start, target, z_clear, body)
    assert raised > z_clear
    st["z_clear"] = raised
    after = [g.swing_point(st, s) for s in np.linspace(0.3, 0.75, 6)]
    assert g.shin_penetration(0, body, after) < g.shin_penetration(0, body, across)


def test_the_body_is_placed_so_that_no_stance_shin_rests_on_the_ground():
    # A ridge under the back-right shin with the body where the crawl would put it on flat
    # ground: with the lower-leg check the body goes elsewhere and the shin clears it
    # further; without it the body stays and the shin rests on the ridge.
    from common.kinematics import knee_fk
    from common.terrain import HeightMap
    g, t = _before_step()
    body = g.next_step(t)["body_to"]
    foot = g.footholds[3]
    q = leg_ik(3, body.apply_inverse(foot[None])[0], g.model)
    knee = body.apply(knee_fk(3, q, g.model)[None])[0]
    mid = foot + 0.5 * (knee - foot)
    flat = g.terrain
    X, Y = np.meshgrid(flat.x, flat.y)
    z = np.where((np.abs(X - mid[0]) < 0.008) & (np.abs(Y - mid[1]) < 0.02), mid[2] - 0.012 + 0.006, 0.0)
    g.terrain = HeightMap(flat.x, flat.y, z, "ridge under the shin")
    unchecked, checked = _steps_without_and_with_the_leg_check(g, t)

    def shins(step):
        b = step["body_to"]
        qs = np.concatenate([leg_ik(i, b.apply_inverse(g.footholds[i][None])[0], g.model) for i in range(4)])
        return g.shins_into_ground(b, g.footholds, qs)
    assert shins(unchecked) > 0.003
    assert shins(checked) < shins(unchecked) - 0.002


def _margin_of(tri3, body_pos):
    """The distance of body_pos inside the stance triangle tri3 (x y z each corner; negative
    outside) and the body's height over the lowest corner."""
    return stability_margin(body_pos[:2], tri3[:, :2]), body_pos[2] - tri3[:, 2].min()


def _down_a_flight_of_steps(**cfg):
    """Every step (its stance triangle, ccw with heights, and its body target) of a crawl
    walking (kinematically) down four 5 cm steps with 10 cm treads."""
    import dataclasses
    from common.terrain import HeightMap
    from executor.gait import ccw
    g, _ = _crawl_on_flat()
    g.cfg = dataclasses.replace(g.cfg, **cfg)
    flat = g.terrain
    X, _ = np.meshgrid(flat.x, flat.y)
    z = 0.2 - 0.05 * np.clip(np.floor((X - 0.2) / 0.1) + 1, 0, 4)
    g.terrain = HeightMap(flat.x, flat.y, z, "steps down")
    g.footholds[:, 2] += 0.2
    g.body = Pose(g.body.pos + [0, 0, 0.2], g.body.quat)
    out, seen, t = [], None, 0.0
    while t < 40.0:
        g.update(t)
        st = g.step
        if st is not None and st is not seen:
            seen = st
            out.append((ccw(g.footholds[st["stance"]]), st["body_to"].pos))
        t += 0.01
    assert g.footholds[:, 0].min() > 0.2 + 4 * 0.1          # all the way down
    return g.cfg, out


def test_the_margin_grows_where_the_body_stands_tall_over_the_feet_a_step_down():
    # Going down steps a stance foot is a step below the others: the body stands taller over
    # it than its nominal height, and the zero-moment point leaves the centre of mass by
    # a h / g. The crawl keeps the centre of mass further inside the triangle there, in
    # proportion (margin_tall); without that, 3 cm.
    cfg, steps = _down_a_flight_of_steps()
    grown = 0
    for tri3, body in steps:
        d, h = _margin_of(tri3, body)
        want = cfg.margin * np.clip(h / cfg.body_height, 1.0, 1.5)
        assert d >= want - 1e-3, (d, want)
        grown += want > cfg.margin + 0.003
    assert grown >= 5
    _, before = _down_a_flight_of_steps(margin_tall=False)
    closer = 0
    for tri3, body in before:
        d, h = _margin_of(tri3, body)
        closer += d < cfg.margin * np.clip(h / cfg.body_height, 1.0, 1.5) - 0.002
    assert closer >= 2        # without it the body comes nearer than that to the edge
