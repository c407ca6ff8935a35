"""The executor's functional core: modes, safety layer, zeroed commands (no sockets, no clocks)."""

import numpy as np
import pytest

from common.frames import Pose, quat_from_rpy, quat_to_rpy
from common.kinematics import feet_world
from common.model import load_model, standing_pose
from lcmtypes import executor_status_t, joint_command_t
from executor.core import ExecutorConfig, ExecutorCore, TickInput
from executor.safety import JointCommand, SafetyConfig, post_check

DT = 0.01
MODEL = load_model()
M = executor_status_t
LIMP, STAND, WALK, DAMP, ESTOP, HOLD = (M.MODE_LIMP, M.MODE_STAND, M.MODE_WALK, M.MODE_DAMP,
                                        M.MODE_ESTOP, M.MODE_HOLD)


class PerfectRobot:
    """Joints follow the set-points exactly; the body sits where the feet put it."""

    def __init__(self, q=None, body=None):
        self.q = standing_pose() if q is None else np.array(q, float)
        self.body = body or Pose(np.array([0.3, 0.3, 0.145]), np.array([1.0, 0, 0, 0]))

    def input(self, t, **kw):
        args = dict(t=t, q=self.q.copy(), qd=np.zeros(12), joint_age=0.0, body=self.body,
                    pose_valid=True, pose_age=0.0)
        args.update(kw)
        return TickInput(**args)

    def apply(self, out):
        if out.command.mode == joint_command_t.MODE_PD:
            self.q = out.command.q_des.copy()
            if out.body_target is not None:
                self.body = out.body_target


def run(core, robot, t0, seconds, **kw):
    out = None
    for k in range(int(round(seconds / DT))):
        out = core.tick(robot.input(t0 + k * DT, **kw))
        robot.apply(out)
    return out, t0 + seconds


def test_limp_until_state_is_fresh():
    core = ExecutorCore()
    out = core.tick(TickInput(t=0.0))
    assert out.mode == LIMP and out.command.mode == joint_command_t.MODE_LIMP
    assert not np.any(out.command.kp) and not np.any(out.command.tau_ff)


def test_autostand_rises_by_spline_to_the_standing_pose():
    lying = standing_pose() * 0.3                  # some resting pose
    robot = PerfectRobot(lying)
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 0.05)
    assert out.mode == STAND and out.command.mode == joint_command_t.MODE_PD
    # Smooth: no set-point jumps faster than the configured speed allows.
    prev = robot.q.copy()
    steps = []
    for k in range(600):
        out = core.tick(robot.input(t + k * DT))
        steps.append(np.max(np.abs(out.command.q_des - prev)))
        prev = out.command.q_des.copy()
        robot.apply(out)
        if core.reason == "standing":
            break
    assert core.reason == "standing"
    assert max(steps) <= 1.6 * core.cfg.stand_speed * DT
    np.testing.assert_allclose(robot.q, standing_pose(), atol=0.02)


def test_no_autostand_waits_for_a_stand_command():
    robot = PerfectRobot(standing_pose() * 0.3)
    core = ExecutorCore(ExecutorConfig(autostand=False))
    out, t = run(core, robot, 0.0, 0.5)
    assert out.mode == LIMP
    out = core.tick(robot.input(t, request="stand"))
    assert out.mode == STAND


def test_stale_pose_holds_then_damps_then_stands_again():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    assert out.mode == STAND
    held = out.command.q_des.copy()
    out = core.tick(robot.input(t, pose_age=0.08))
    assert out.mode == HOLD and out.command.mode == joint_command_t.MODE_PD
    np.testing.assert_allclose(out.command.q_des, held)
    assert "BODY_POSE" in out.reason
    out, t = run(core, robot, t + DT, 0.5, pose_age=1.0)
    assert out.mode == DAMP and out.command.mode == joint_command_t.MODE_DAMP
    assert np.all(out.command.kp == 0) and np.all(out.command.kd > 0)
    out = core.tick(robot.input(t))
    assert out.mode == STAND


def test_invalid_pose_counts_as_stale():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out = core.tick(robot.input(t, pose_valid=False))
    assert out.mode == HOLD


def test_estop_latches_until_reset():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out = core.tick(robot.input(t, estop=True, estop_reason="operator"))
    assert out.mode == ESTOP and out.command.mode == joint_command_t.MODE_DAMP and out.reason == "operator"
    out, t = run(core, robot, t + DT, 0.5)          # estop message gone: still latched
    assert out.mode == ESTOP
    out = core.tick(robot.input(t, request="reset"))
    assert out.mode in (LIMP, STAND)
    out, t = run(core, robot, t + DT, 0.1)
    assert out.mode == STAND                          # autostand again


def test_tilt_beyond_limit_is_an_estop():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    tilted = Pose(robot.body.pos, quat_from_rpy(0.0, 0.55, 0.0))
    out = core.tick(robot.input(t, body=tilted))
    assert out.mode == ESTOP and "tilt" in out.reason


def test_walking_the_tilt_bound_is_measured_from_the_planned_body():
    """The crawl pitches with steep steps (up to 0.45 rad): walking, the 0.5 rad bound counts
    from the body it planned, whose tilt counts up to max_tilt_ref; standing, from level."""
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out, t = run(core, robot, t, 1.0, teleop=(0.05, 0.0, 0.0), teleop_age=0.0)
    assert out.mode == WALK
    assert core.tilt_ref == pytest.approx(tuple(quat_to_rpy(out.body_target.quat)[:2]))
    walking = dict(teleop=(0.05, 0.0, 0.0), teleop_age=0.0)
    core.tilt_ref = (0.0, 0.4)                       # as up a flight of 5 cm steps
    out = core.tick(robot.input(t, body=Pose(robot.body.pos, quat_from_rpy(0.0, 0.7, 0.0)), **walking))
    assert out.mode == WALK
    core.tilt_ref = (0.0, 0.4)
    out = core.tick(robot.input(t + DT, body=Pose(robot.body.pos, quat_from_rpy(0.0, -0.15, 0.0)), **walking))
    assert out.mode == ESTOP and "from the planned 0.00, 0.40" in out.reason
    # A planned tilt counts up to max_tilt_ref: 0.45 + 0.5 is the furthest the bound goes.
    core = ExecutorCore()
    robot = PerfectRobot()
    out, t = run(core, robot, 0.0, 3.0)
    out, t = run(core, robot, t, 1.0, **walking)
    core.tilt_ref = (0.9, 0.0)
    out = core.tick(robot.input(t, body=Pose(robot.body.pos, quat_from_rpy(0.97, 0.0, 0.0)), **walking))
    assert out.mode == ESTOP and "from the planned 0.45, 0.00" in out.reason
    # A planned tilt that is not finite never switches the bound off: it counts from level.
    core = ExecutorCore()
    robot = PerfectRobot()
    out, t = run(core, robot, 0.0, 3.0)
    out, t = run(core, robot, t, 1.0, **walking)
    core.tilt_ref = (float("nan"), float("nan"))
    out = core.tick(robot.input(t, body=Pose(robot.body.pos, quat_from_rpy(0.0, 0.55, 0.0)), **walking))
    assert out.mode == ESTOP and "beyond 0.50" in out.reason and "planned" not in out.reason


def stood_then_damped(core, robot):
    """Stand for 3 s, then 0.5 s without a fresh pose: damping (what a long drop-out does)."""
    out, t = run(core, robot, 0.0, 3.0)
    return run(core, robot, t, 0.5, pose_age=1.0)


@pytest.fixture
def sat_on_four_feet(monkeypatch):
    """The rise from damp finds the four feet on the ground (how it rises is tested below;
    here only the tilt limit's part): a rise in place that holds the body for 5 s."""
    from executor.rise import RiseInPlace

    def rise(q, body, *_a, **_k):
        feet = feet_world(q, body)
        return RiseInPlace(feet, feet, body, Pose(body.pos, np.array([1.0, 0, 0, 0])), 0.0, 5.0)
    monkeypatch.setattr("executor.core.rise_in_place", rise)


def test_a_rise_from_a_tilted_rest_goes_on_while_it_levels_the_body(sat_on_four_feet):
    """Damping during a 1 s mocap drop-out can sit the robot down beyond the tilt limit; when
    the pose returns it rises from there (no e-stop at the first fresh pose), and the limit
    comes back once the body is level again."""
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = stood_then_damped(core, robot)
    assert out.mode == DAMP
    robot.q = standing_pose() * 0.3                 # sat down: the rise takes a while
    pos = robot.body.pos.copy()
    for k, tilt in enumerate(np.linspace(0.8, 0.45, 40)):
        out = core.tick(robot.input(t + k * DT, body=Pose(pos, quat_from_rpy(tilt, 0.0, 0.0))))
        assert out.mode == STAND and not core.holding, (k, out.reason)
    # Level again: the sway of a rise stays allowed up to the margin, not beyond.
    out = core.tick(robot.input(t + 40 * DT, body=Pose(pos, quat_from_rpy(0.55, 0.0, 0.0))))
    assert out.mode == STAND, out.reason
    out = core.tick(robot.input(t + 41 * DT, body=Pose(pos, quat_from_rpy(0.62, 0.0, 0.0))))
    assert out.mode == ESTOP and "tilt" in out.reason


def test_a_rise_that_tilts_the_body_further_is_an_estop(sat_on_four_feet):
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = stood_then_damped(core, robot)
    pos = robot.body.pos.copy()
    robot.q = standing_pose() * 0.3
    # Rising from 0.7 rad, levelling to 0.65: the bound follows, 0.75; at 0.76 the e-stop.
    for k, (pitch, mode) in enumerate([(0.7, STAND), (0.65, STAND), (0.76, ESTOP)]):
        out = core.tick(robot.input(t + k * DT, body=Pose(pos, quat_from_rpy(0.0, pitch, 0.0))))
        assert out.mode == mode, (pitch, out.reason)
    assert "beyond 0.75" in out.reason


def test_limp_and_tilted_or_damped_on_its_side_it_does_not_rise(sat_on_four_feet):
    """A robot lying or held tilted at start stays e-stopped; one that damping left on its
    side (beyond rise_tilt_max) does not try to rise from there either."""
    robot = PerfectRobot(standing_pose() * 0.3)
    core = ExecutorCore()
    side = Pose(robot.body.pos, quat_from_rpy(0.9, 0.0, 0.0))
    out = core.tick(robot.input(0.0, body=side))
    assert out.mode == ESTOP and "tilt" in out.reason
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = stood_then_damped(core, robot)
    out = core.tick(robot.input(t, body=Pose(robot.body.pos, quat_from_rpy(1.3, 0.0, 0.0))))
    out = core.tick(robot.input(t + DT, body=Pose(robot.body.pos, quat_from_rpy(1.3, 0.0, 0.0))))
    assert out.mode == ESTOP and "tilt" in out.reason


def test_damped_and_tilted_with_a_foot_off_the_ground_it_does_not_rise():
    """No rise in place (no map here to find the feet on): held or lying tilted, the tilt
    limit stops it at the first fresh pose, as ever."""
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = stood_then_damped(core, robot)
    out = core.tick(robot.input(t, body=Pose(robot.body.pos, quat_from_rpy(0.7, 0.0, 0.0))))
    out = core.tick(robot.input(t + DT, body=Pose(robot.body.pos, quat_from_rpy(0.7, 0.0, 0.0))))
    assert core.rise is None and out.mode == ESTOP and "beyond 0.50" in out.reason


def test_the_tilt_limit_holds_again_once_the_rise_has_ended(sat_on_four_feet):
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = stood_then_damped(core, robot)
    pos = robot.body.pos.copy()
    out = core.tick(robot.input(t, body=Pose(pos, quat_from_rpy(0.0, 0.7, 0.0))))
    assert out.mode == STAND
    robot.apply(out)                                # the body where the rise puts it
    out, t = run(core, robot, t + DT, 6.0)          # the rise (5 s) levels it and ends
    assert core.holding and out.mode == STAND
    out = core.tick(robot.input(t, body=Pose(pos, quat_from_rpy(0.0, 0.55, 0.0))))
    assert out.mode == ESTOP and "beyond 0.50" in out.reason


def test_sat_down_by_damping_on_four_feet_it_rises_in_place():
    """After damping has sat the robot down, lower and tilted, with its feet on the ground, it
    rises without moving the feet: the body goes level, over the feet, to standing height."""
    from common.kinematics import ik_world
    from common.terrain import load_terrain
    terrain = load_terrain("flat")
    robot = PerfectRobot()
    z0 = float(terrain.height(0.3, 0.3)) + robot.body.pos[2]
    robot.body = Pose(np.array([0.3, 0.3, z0]), np.array([1.0, 0, 0, 0]))
    core = ExecutorCore(terrain=terrain)
    out, t = stood_then_damped(core, robot)
    assert out.mode == DAMP
    feet = feet_world(robot.q, robot.body)
    sat = Pose(robot.body.pos + [0.02, -0.01, -0.06], quat_from_rpy(0.2, -0.15, 0.05))
    robot.q, robot.body = ik_world(feet, sat), sat
    out = core.tick(robot.input(t))
    assert out.mode == STAND and core.rise is not None and core.spline is None
    for k in range(1, 600):
        np.testing.assert_allclose(feet_world(out.command.q_des, out.body_target), feet, atol=2e-3)
        robot.apply(out)
        out = core.tick(robot.input(t + k * DT))
        if core.holding:
            break
    assert core.holding and out.mode == STAND
    np.testing.assert_allclose(robot.body.pos[:2], feet[:, :2].mean(axis=0), atol=0.01)
    assert abs(robot.body.pos[2] - z0) < 0.03
    assert np.abs(np.array(quat_to_rpy(robot.body.quat)[:2])).max() < 1e-6


def test_teleop_walks_and_zero_returns_to_standing():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    x0 = robot.body.pos[0]
    out, t = run(core, robot, t, 8.0, teleop=(0.05, 0.0, 0.0), teleop_age=0.0)
    assert out.mode == WALK and out.step >= 6
    assert robot.body.pos[0] - x0 > 0.15
    out, t = run(core, robot, t, 2.0, teleop=(0.0, 0.0, 0.0), teleop_age=0.0)
    assert out.mode == STAND
    # Stale teleop counts as zero velocity: no walking on an old command.
    core2 = ExecutorCore()
    r2 = PerfectRobot()
    out, t = run(core2, r2, 0.0, 3.0)
    out, t = run(core2, r2, t, 2.0, teleop=(0.05, 0.0, 0.0), teleop_age=2.0)
    assert out.mode == STAND


def test_each_tick_starts_from_zero():
    # A confused controller must not replay an old command: a limp request gives all zeros
    # right after PD ticks.
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 1.0)
    assert out.command.mode == joint_command_t.MODE_PD
    out = core.tick(robot.input(t, request="limp"))
    c = out.command
    assert c.mode == joint_command_t.MODE_LIMP and not any(np.any(a) for a in (c.q_des, c.kp, c.kd, c.tau_ff))


def test_post_check_damps_non_finite_and_clamps_limits():
    cfg = SafetyConfig()
    c = JointCommand.zero()
    c.mode = joint_command_t.MODE_PD
    c.q_des = standing_pose()
    c.q_des[4] = np.nan
    out, note = post_check(cfg, c)
    assert out.mode == joint_command_t.MODE_DAMP and "non-finite" in note
    c = JointCommand.zero()
    c.mode = joint_command_t.MODE_PD
    c.q_des = MODEL.q_max + 1.0
    c.kp[:] = 1e3
    out, note = post_check(cfg, c)
    assert np.all(out.q_des <= MODEL.q_max) and np.all(out.kp <= cfg.max_kp) and "clamped" in note


def test_gravity_feed_forward_carries_the_weight():
    from common.kinematics import pinocchio_model
    from executor.statics import gravity_torques, stance_forces
    q = standing_pose()
    body = Pose(np.array([0.0, 0.0, 0.145]), np.array([1.0, 0, 0, 0]))
    feet = feet_world(q, body)
    f = stance_forces(body.pos[:2], feet[:, :2], np.ones(4, bool), MODEL.total_mass * 9.81)
    assert f.sum() == pytest.approx(MODEL.total_mass * 9.81)
    three = np.array([True, True, True, False])
    f3 = stance_forces(np.array([0.02, 0.01]), feet[:, :2], three, 10.0)
    assert f3[3] == 0 and f3.sum() == pytest.approx(10.0)
    # No moment about the centre of mass.
    assert np.allclose((feet[:3, :2] - [0.02, 0.01]).T @ f3[:3], 0, atol=1e-9)
    tau = gravity_torques(q, body, np.ones(4, bool), MODEL)
    J = pinocchio_model().foot_jacobians(q)
    for leg in range(4):
        np.testing.assert_allclose(tau[3 * leg:3 * leg + 3], -J[leg][:, 3 * leg:3 * leg + 3].T @ [0, 0, f[leg]], atol=1e-9)


def test_limp_request_while_estopped_or_stale_is_kept():
    # During an e-stop: the e-stop holds (damping); after the reset the robot stays limp.
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out = core.tick(robot.input(t, estop=True, estop_reason="operator"))
    out = core.tick(robot.input(t + DT, estop=True, request="limp"))
    assert out.mode == ESTOP and out.command.mode == joint_command_t.MODE_DAMP
    out = core.tick(robot.input(t + 2 * DT, request="reset"))
    out, t = run(core, robot, t + 3 * DT, 1.0)
    assert out.mode == LIMP and out.command.mode == joint_command_t.MODE_LIMP
    # While the pose is stale: limp at once (no hold), and no standing up when it is back.
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out = core.tick(robot.input(t, pose_age=0.08, request="limp"))
    assert out.mode == LIMP and out.command.mode == joint_command_t.MODE_LIMP
    out, t = run(core, robot, t + DT, 1.0)
    assert out.mode == LIMP
    # A stand request during an e-stop is not kept: after the reset, autostand decides.
    core = ExecutorCore(ExecutorConfig(autostand=False))
    robot = PerfectRobot(standing_pose() * 0.3)
    out, t = run(core, robot, 0.0, 0.2)
    core.tick(robot.input(t, estop=True))
    core.tick(robot.input(t + DT, estop=True, request="stand"))
    core.tick(robot.input(t + 2 * DT, request="reset"))
    out, t = run(core, robot, t + 3 * DT, 0.5)
    assert out.mode == LIMP


def test_warm_up_runs_the_standing_and_step_planning_paths():
    # The process warms these paths before its first real tick; a warm-up that stopped
    # short of planning a step would leave the first step's first calls in a 10 ms tick.
    from common.terrain import load_terrain
    from executor.core import warm_up
    for autostand in (True, False):                     # --no-autostand warms up too
        core = warm_up(ExecutorConfig(autostand=autostand), load_terrain("flat,rocks1"))
        assert core.mode == WALK and core.gait.planned > 0


def test_a_rise_in_place_puts_a_lifted_foot_down_before_it_moves_the_body():
    from common.frames import Pose as P
    from common.model import load_model
    from common.terrain import load_terrain
    from executor.rise import rise_in_place
    terrain, model = load_terrain("flat"), load_model()
    body = P(np.array([0.3, 0.3, 0.10]), quat_from_rpy(0.1, -0.1, 0.0))
    feet = feet_world(standing_pose(), P(np.array([0.3, 0.3, 0.145]), np.array([1.0, 0, 0, 0])))
    feet[1, 2] += 0.02                                  # a swing caught 2 cm above the ground
    from common.kinematics import ik_world
    rise = rise_in_place(ik_world(feet, body), body, terrain, model)
    assert rise is not None and rise.t_down > 0
    for tau in np.linspace(0.0, rise.t_down, 6):
        np.testing.assert_allclose(rise.body_at(tau).pos, body.pos)
    np.testing.assert_allclose(rise.feet_at(rise.t_down)[1, 2], feet[0, 2], atol=1e-3)
    assert not rise.done(rise.t_down + 0.5 * rise.duration) and rise.done(rise.t_down + rise.duration)
    feet[1, 2] += 0.03                                  # 5 cm up: not standing on it
    assert rise_in_place(ik_world(feet, body), body, terrain, model) is None
