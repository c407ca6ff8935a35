"""The executor's functional core: modes, safety layer, zeroed commands (no sockets, no clocks)."""

import numpy as np
import pytest

from common.frames import Pose, quat_from_rpy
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
