"""Playback (executor/playback.py, the core's PLAYBACK mode): the paper's section IV.

Unit tests of the integral controller, the transition spline and the sampling of a step,
the mode's behaviour on a robot that realises its commands exactly, and, in the in-process
harness (simulated time), a library segmented from a recorded crawl walk played back: from
the walk's start, from 3 cm and 0.1 rad off it (with and without the integral controller),
on the course moved by a rigid motion, and with planned gaps that the crawl walks.
"""

import dataclasses

import numpy as np
import pytest

from common.frames import Pose, quat_from_rpy, quat_to_rpy
from common.kinematics import feet_body, feet_world
from common.library import Library, Step
from common.model import load_model, standing_pose
from executor.core import ExecutorConfig, ExecutorCore
from executor.playback import IntegralController, PlaybackConfig, Transition, lerp_pose, sample_at
from lcmtypes import executor_status_t, joint_command_t
from test_executor_core import PerfectRobot

M = executor_status_t
MODEL = load_model()
DT = 0.01


# ---------------------------------------------------------------- the integral controller

def _rigid_fit(local, world):
    """The body pose that best puts body-frame points `local` on world points (Kabsch)."""
    cl, cw = local.mean(axis=0), world.mean(axis=0)
    H = (local - cl).T @ (world - cw)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    from common.frames import matrix_to_quat
    return Pose(cw - R @ cl, matrix_to_quat(R))


def _stand_on_planted_feet(offset, yaw, seconds, cfg=PlaybackConfig()):
    """A robot whose joints follow the set-points exactly and whose feet stay where they are:
    the body goes wherever the commanded body-relative feet put it. The step asks for the
    standing pose at POSE_d; the robot stands at POSE_d moved by `offset` and turned by `yaw`."""
    q_play = standing_pose()
    body_d = Pose(np.array([0.3, 0.3, 0.14]), quat_from_rpy(0.0, 0.0, 0.0))
    body = Pose(body_d.pos + offset, quat_from_rpy(0.0, 0.0, yaw))
    feet = feet_world(q_play, body)                  # planted where the offset stance put them
    ic = IntegralController(cfg, MODEL)
    q = q_play.copy()
    errors = []
    for _ in range(int(round(seconds / DT))):
        ic.update(q, body, body_d, np.ones(4, bool), DT)
        q = ic.command(q_play)
        body = _rigid_fit(feet_body(q), feet)
        x = feet_body(q)
        x_d = body_d.apply_inverse(feet_world(q, body))
        errors.append(np.linalg.norm(x_d - x, axis=1).sum())
    return body, body_d, ic, np.array(errors)


def test_a_constant_body_offset_drives_the_integrators_until_the_feet_are_where_the_ideal_body_has_them():
    body, body_d, ic, err = _stand_on_planted_feet(np.array([0.03, -0.02, 0.0]), 0.1, 4.0)
    # sum over the feet of |x_df - x_f|: the measured feet against where the ideal body has them
    assert err[0] > 0.1
    assert err[-1] < 0.02 * err[0], err[[0, 50, 100, -1]]
    assert np.all(np.diff(err) <= 1e-9), "the error shrinks monotonically"
    assert np.linalg.norm(body.pos - body_d.pos) < 1e-3
    assert abs(quat_to_rpy(body.quat)[2]) < 0.005
    # The integrators hold the offset of the feet from where the step had them.
    assert np.all(np.linalg.norm(ic.I, axis=1) > 0.02)


def test_the_gain_is_the_paper_fraction_of_the_foot_error():
    cfg = PlaybackConfig(integral_rate=2.0)
    ic = IntegralController(cfg, MODEL)
    q = standing_pose()
    body_d = Pose(np.array([0.3, 0.3, 0.14]), np.array([1.0, 0, 0, 0]))
    body = Pose(body_d.pos + [0.01, 0.0, 0.0], body_d.quat)
    ic.update(q, body, body_d, np.ones(4, bool), DT)
    # x_df - x_f = +1 cm along x for every foot; k = 2 /s * 0.01 s
    assert np.allclose(ic.I, [[0.02 * 0.01, 0.0, 0.0]] * 4, atol=1e-12)


def test_a_foot_in_flight_decays_its_integrator_to_zero():
    cfg = PlaybackConfig()
    ic = IntegralController(cfg, MODEL)
    ic.I[:] = 0.02
    q = standing_pose()
    body_d = Pose(np.array([0.3, 0.3, 0.14]), np.array([1.0, 0, 0, 0]))
    body = Pose(body_d.pos + [0.01, 0.0, 0.0], body_d.quat)
    stance = np.array([True, True, True, False])        # back right swings
    for _ in range(32):                                  # a 0.32 s swing
        ic.update(q, body, body_d, stance, DT)
    assert np.linalg.norm(ic.I[3]) < 0.001 * np.linalg.norm([0.02] * 3)
    assert np.all(ic.I[:3, 0] > 0.02)                    # the stance feet kept integrating


def test_command_is_the_ik_of_the_played_back_feet_moved_by_the_integrators():
    ic = IntegralController(PlaybackConfig(), MODEL)
    q = standing_pose()
    assert np.allclose(ic.command(q), q, atol=1e-9)        # I = 0: the recorded angles
    ic.I[:] = [0.01, -0.005, 0.004]
    q2 = ic.command(q)
    assert np.allclose(feet_body(q2), feet_body(q) + ic.I, atol=1e-9)
    assert np.allclose(ic.uncorrected(q2), q, atol=1e-9)   # the transition's starting angles
    off = IntegralController(PlaybackConfig(integral=False), MODEL)
    off.I[:] = 0.01
    assert np.array_equal(off.command(q), q)


def test_integrators_are_bounded():
    cfg = PlaybackConfig(integral_max=0.03)
    body, body_d, ic, _ = _stand_on_planted_feet(np.array([0.08, 0.0, 0.0]), 0.0, 4.0, cfg)
    assert np.all(np.linalg.norm(ic.I, axis=1) <= 0.03 + 1e-12)


# ---------------------------------------------------------------- transition and sampling

def test_transition_is_a_cubic_from_the_current_angles_to_the_steps_first():
    cfg = PlaybackConfig()
    q0, q1 = standing_pose(), standing_pose() + 0.1
    b0 = Pose(np.array([0.3, 0.3, 0.14]), np.array([1.0, 0, 0, 0]))
    b1 = Pose(np.array([0.33, 0.3, 0.14]), quat_from_rpy(0, 0, 0.1))
    tr = Transition(cfg, q0, q1, b0, b0, b1)
    q, b = tr(0.0)
    assert np.allclose(q, q0) and np.allclose(b.pos, b0.pos)
    q, b = tr(tr.duration)
    assert np.allclose(q, q1) and np.allclose(b.pos, b1.pos) and tr.done(tr.duration)
    # zero speed at both ends, monotone in between
    eps = 1e-4
    assert np.allclose(tr(eps)[0], q0, atol=1e-6) and np.allclose(tr(tr.duration - eps)[0], q1, atol=1e-6)
    # the time grows with how far the body is from the step's start, at conservative speeds
    assert tr.duration >= 0.03 / cfg.body_speed - 1e-9 and tr.duration >= 0.1 / cfg.turn_speed - 1e-9
    far = Transition(cfg, q0, q1, Pose(b0.pos - [0.03, 0, 0], b0.quat), b0, b1)
    assert far.duration > tr.duration
    near = Transition(cfg, q0, q0, b1, b1, b1)
    assert near.duration == cfg.min_transition


def test_lerp_pose_takes_the_short_way():
    a = Pose(np.zeros(3), quat_from_rpy(0, 0, 0.2))
    b = Pose(np.ones(3), -quat_from_rpy(0, 0, 0.4))      # the same rotation, other sign
    m = lerp_pose(a, b, 0.5)
    assert np.isclose(quat_to_rpy(m.quat)[2], 0.3, atol=1e-3) and np.allclose(m.pos, 0.5)


def _step(n=5, x=0.3):
    q = np.array([standing_pose() + 0.01 * k for k in range(n)])
    body = np.array([[x + 0.001 * k, 0.3, 0.14] for k in range(n)])
    quat = np.tile([1.0, 0, 0, 0], (n, 1))
    stance = np.ones((n, 4), bool)
    stance[1:-1, 3] = False
    b0 = Pose(body[0], quat[0])
    return Step(feet_world(q[0], b0), body[0], quat[0], q[0], np.arange(n) * DT, q, body, quat, stance)


def test_sample_at_interpolates_between_samples():
    s = _step()
    q, b, st = sample_at(s, 0.015)
    assert np.allclose(q, standing_pose() + 0.015) and np.isclose(b.pos[0], 0.3015)
    assert not st[3]
    q, b, st = sample_at(s, 1.0)                          # past the end: the last sample
    assert np.allclose(q, s.q[-1]) and st.all()


# ---------------------------------------------------------------- the mode, on a perfect robot

def standing_steps_library(n=6, goal=True, stride=0.01):
    """Steps standing in place one after the other a centimetre apart: each ends where the
    next starts (whatever a perfect robot does with them)."""
    steps = []
    for k in range(n):
        body = Pose(np.array([0.3 + stride * k, 0.3, 0.145]), np.array([1.0, 0, 0, 0]))
        q = np.tile(standing_pose(), (20, 1))
        bp = np.tile(body.pos, (20, 1)) + np.linspace(0, stride, 20)[:, None] * [1, 0, 0]
        st = np.ones((20, 4), bool)
        st[3:17, (3, 1, 2, 0)[k % 4]] = False
        steps.append(Step(feet_world(q[0], body), body.pos, body.quat, q[0], np.arange(20) * DT, q, bp,
                          np.tile(body.quat, (20, 1)), st))
    lib = Library(steps, name="test", plan_id=42)
    if goal:
        lib.goal, lib.goal_tolerance = steps[-1].body_pos[-1].copy(), 0.02
    return lib


def _stand(core, robot, t=0.0, seconds=1.5, **kw):
    out = None
    for k in range(int(round(seconds / DT))):
        out = core.tick(robot.input(t + k * DT, **kw))
        robot.apply(out)
    return out, t + seconds


def _play(core, robot, t, seconds, plan=None, first=None, **kw):
    outs = []
    for k in range(int(round(seconds / DT))):
        out = core.tick(robot.input(t + k * DT, plan=plan, request=first if k == 0 else None, **kw))
        robot.apply(out)
        outs.append(out)
    return outs, t + seconds


def test_play_walks_the_library_in_order_to_the_goal_and_stands():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library()
    _, t = _stand(core, robot)
    assert core.mode == M.MODE_STAND and core.plan is None
    outs, t = _play(core, robot, t, 20.0, plan=lib, first="play")
    modes = [o.mode for o in outs]
    assert M.MODE_PLAYBACK in modes and modes[-1] == M.MODE_STAND
    walked = [o.plan_step for o in outs if o.plan_step >= 0]
    assert sorted(set(walked)) == list(range(6))
    assert [walked[0]] + [b for a, b in zip(walked, walked[1:]) if b != a] == list(range(6))   # in order, no repeats
    assert all(o.plan_id == 42 for o in outs if o.plan_step >= 0)
    assert "goal reached" in core.reason and core.states[M.MODE_PLAYBACK].goal_reached
    assert core.plan_id == 42
    # The annotation carries the recorded stance configuration of the sample played.
    swinging = [o for o in outs if o.plan_step == 0 and not o.stance.all()]
    assert swinging and all(list(o.stance) == [True, True, True, False] for o in swinging)
    ann = swinging[0].annotation(1, 1)
    assert ann.swing_leg == 3 and ann.plan_id == 42 and ann.plan_step == 0
    # Footsteps completed count the recorded ones.
    assert outs[-1].step >= 6


def test_playback_commands_pd_with_feed_forward_and_a_continuous_set_point():
    core, robot = ExecutorCore(), PerfectRobot()
    _, t = _stand(core, robot)
    outs, _ = _play(core, robot, t, 3.0, plan=standing_steps_library(), first="play")
    pb = [o for o in outs if o.mode == M.MODE_PLAYBACK]
    assert all(o.command.mode == joint_command_t.MODE_PD for o in pb)
    assert all(np.any(o.command.tau_ff != 0.0) for o in pb)
    jumps = [np.abs(b.command.q_des - a.command.q_des).max() for a, b in zip(outs, outs[1:])]
    assert max(jumps) < 0.02


def test_a_plan_arriving_after_play_starts_playback():
    core, robot = ExecutorCore(), PerfectRobot()
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 0.5, first="play")
    assert all(o.mode == M.MODE_STAND for o in outs)        # nothing to play yet
    outs, t = _play(core, robot, t, 0.5, plan=standing_steps_library())
    assert outs[-1].mode == M.MODE_PLAYBACK


def test_a_plan_without_play_is_held_but_not_walked():
    core, robot = ExecutorCore(), PerfectRobot()
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 1.0, plan=standing_steps_library())
    assert all(o.mode == M.MODE_STAND for o in outs) and core.plan_id == 42


def test_stand_stops_after_the_step_under_way_and_limp_at_once():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library()
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 1.0, plan=lib, first="play")
    assert outs[-1].mode == M.MODE_PLAYBACK
    under_way = outs[-1].plan_step
    outs, t = _play(core, robot, t, 3.0, plan=lib, first="stand")
    assert outs[-1].mode == M.MODE_STAND and "stand requested" in core.reason
    assert max(o.plan_step for o in outs) <= under_way + 1
    assert core.holding                                     # standing: feet held where they are
    outs, t = _play(core, robot, t, 1.0, plan=lib, first="play")
    assert outs[-1].mode == M.MODE_PLAYBACK
    outs, t = _play(core, robot, t, 0.1, plan=lib, first="limp")
    assert outs[0].mode == M.MODE_LIMP and outs[-1].mode == M.MODE_LIMP


def test_estop_and_stale_state_leave_playback_as_they_leave_walking():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library()
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 1.0, plan=lib, first="play")
    step = outs[-1].plan_step
    # Briefly stale: hold, then on where it was.
    outs, t = _play(core, robot, t, 0.1, plan=lib, pose_age=0.1)
    assert outs[-1].mode == M.MODE_HOLD
    outs, t = _play(core, robot, t, 0.05, plan=lib)
    assert outs[-1].mode == M.MODE_PLAYBACK and outs[-1].plan_step == step
    outs, t = _play(core, robot, t, 0.05, plan=lib, estop=True, estop_reason="test")
    assert outs[-1].mode == M.MODE_ESTOP
    assert not core.play_requested                          # playing again takes a new `play`


def test_the_nearest_step_too_far_stops_with_the_reason():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library()
    moved = Library([s.transformed(Pose(np.array([0.5, 0.0, 0.0]), np.array([1.0, 0, 0, 0])))
                     for s in lib.steps], plan_id=5)
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 0.5, plan=moved, first="play")
    assert outs[-1].mode == M.MODE_STAND
    assert "nearest step" in core.reason and "bound" in core.reason


def test_a_step_ending_far_from_its_recorded_end_aborts():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library(goal=False)
    s = lib.steps[0]
    lib.steps[0] = dataclasses.replace(s, body_pos=s.body_pos + np.linspace(0, 0.2, s.n)[:, None] * [1, 0, 0])
    _, t = _stand(core, robot)

    class Lazy(PerfectRobot):                     # its body stays where it stood
        def apply(self, out):
            if out.command.mode == joint_command_t.MODE_PD:
                self.q = out.command.q_des.copy()
    lazy = Lazy(body=robot.body)
    lazy.q = robot.q
    outs, t = _play(core, lazy, t, 3.0, plan=lib, first="play")
    assert outs[-1].mode == M.MODE_STAND and "aborted after step 0" in core.reason


def test_a_newer_plan_takes_over_at_the_next_step():
    core, robot = ExecutorCore(), PerfectRobot()
    a = standing_steps_library()
    b = dataclasses.replace(standing_steps_library(), plan_id=43)
    _, t = _stand(core, robot)
    outs, t = _play(core, robot, t, 0.8, plan=a, first="play")
    assert outs[-1].plan_id == 42
    outs, t = _play(core, robot, t, 8.0, plan=b)
    ids = [o.plan_id for o in outs if o.plan_step >= 0]
    assert ids[0] == 42 and ids[-1] == 43 and core.plan_id == 43


def test_planned_steps_are_walked_by_the_crawl():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = standing_steps_library(n=4)
    # Step 2 replaced by a planned step: the front-right foot 3 cm forward, no samples.
    s = lib.steps[2]
    end = s.start_feet.copy()
    end[1, 0] += 0.03
    lib.steps[2] = Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, [], np.zeros((0, 12)),
                        np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4), bool), origin="planned",
                        end_feet=end, planned_body=np.r_[s.start_body_pos, 0.0])
    lib.goal = None
    _, t = _stand(core, robot)
    crawl0 = core.gait.steps_done
    outs, t = _play(core, robot, t, 15.0, plan=lib, first="play")
    walked = [o.plan_step for o in outs if o.plan_step >= 0]
    assert 2 in walked and core.gait.steps_done == crawl0 + 1
    crawl = [o for o in outs if o.plan_step == 2 and not o.stance.all()]
    assert crawl and all(not o.stance[1] for o in crawl)    # the crawl swung front right
    assert outs[-1].mode == M.MODE_STAND


def _planned_gap_library(dx=0.06):
    """Four standing steps with step 2 a planned one: the front-right foot dx forward."""
    lib = standing_steps_library(n=4)
    s = lib.steps[2]
    end = s.start_feet.copy()
    end[1, 0] += dx
    lib.steps[2] = Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, [], np.zeros((0, 12)),
                        np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4), bool), origin="planned",
                        end_feet=end, planned_body=np.r_[s.start_body_pos, 0.0])
    lib.goal = None
    return lib


class StuckFrontRight(PerfectRobot):
    """The front-right leg's joints stay where they are while `stuck(core)` holds (a swing
    that never gets under way, as an aborted one puts the foot down short)."""

    def __init__(self, robot, core, stuck):
        super().__init__(robot.q, robot.body)
        self.core, self.stuck = core, stuck

    def apply(self, out):
        held = self.q[3:6].copy()
        super().apply(out)
        if self.stuck(self.core):
            self.q[3:6] = held


def test_a_planned_step_whose_foot_came_down_short_is_walked_again():
    core, robot = ExecutorCore(), PerfectRobot()
    lib = _planned_gap_library()
    _, t = _stand(core, robot)
    crawl0 = core.gait.steps_done
    # Stuck until the step is walked again: the foot stays behind the first time.
    robot = StuckFrontRight(robot, core, lambda c: c.states[M.MODE_PLAYBACK].retries == 0)
    outs, t = _play(core, robot, t, 15.0, plan=lib, first="play")
    # Walked twice: the second time it came down on its foothold (else a second retry).
    assert core.gait.steps_done == crawl0 + 2
    again = {o.reason for o in outs if "step 2 again" in o.reason}
    assert len(again) == 1 and "from its foothold" in again.pop()
    assert 3 in [o.plan_step for o in outs] and outs[-1].mode == M.MODE_STAND


def test_a_planned_step_is_walked_again_at_most_planned_retries_times():
    cfg = ExecutorConfig()
    core, robot = ExecutorCore(cfg), PerfectRobot()
    lib = _planned_gap_library()
    _, t = _stand(core, robot)
    crawl0 = core.gait.steps_done
    robot = StuckFrontRight(robot, core, lambda c: True)
    outs, t = _play(core, robot, t, 20.0, plan=lib, first="play")
    assert core.gait.steps_done == crawl0 + 1 + cfg.playback.planned_retries
    assert outs[-1].mode == M.MODE_STAND


# ---------------------------------------------------------------- in the harness: a recorded walk

TERRAIN = "flat,rocks1"              # a shipped board: rocks from x = 0.61 m
WALK_START = (0.25, 0.305, 0.0)      # the walk's start: x, y, yaw


@pytest.fixture(scope="module")
def walk():
    """A crawl walk over the shipped board under teleop, recorded in the harness and cut into
    a library of recorded steps by planner/segment.py; its goal is where the walk ended."""
    from executor.gait import GAIT_PRESETS, GaitConfig
    from tools.harness import Harness
    # Recorded with the crawl, which stops the body for each leg: a start offset then shows
    # in every recorded step, which is what the integral controller is there to correct.
    h = Harness(TERRAIN, start=WALK_START, record=True,
                executor=ExecutorConfig(gait=GaitConfig(**GAIT_PRESETS["crawl"])))
    run = h.run([(0.0, 0.0, 0.0, 0.0), (2.0, 0.06, 0.0, 0.0), (14.0, 0.0, 0.0, 0.0)], 16.0)
    assert not run.fell
    lib, report = h.recording(name="walk")
    assert len(lib) >= 12 and not report.dropped, report.summary()
    lib.goal, lib.goal_tolerance = run.end.copy(), 0.03
    end_yaw = float(quat_to_rpy(h.sim.world.body_pose().quat)[2])
    return lib, run, end_yaw


def _playback(library, terrain=TERRAIN, start=WALK_START, integral=True, plan_id=7):
    from tools.harness import Harness
    cfg = ExecutorConfig(playback=PlaybackConfig(integral=integral))
    h = Harness(terrain, start=start, executor=cfg)
    h.stand(3.0)
    h.load_plan(library, plan_id=plan_id)
    return h.play(60.0)


def test_played_back_from_the_walks_start_it_reaches_the_walks_end(walk):
    lib, run, _ = walk
    res = _playback(lib)
    assert not res.fell and res.goal_reached, res.reason
    assert res.plan_steps == list(range(len(lib)))           # every step once, in order
    assert np.linalg.norm(res.end[:2] - run.end[:2]) < 0.03


def test_started_off_the_start_the_integral_controller_brings_it_to_the_end(walk):
    """Started 3 cm and 0.1 rad off (turned either way): with the integral controller the
    body ends within 1 cm and 0.05 rad of where the walk ended and reaches the goal; without
    it the offset stays (how much of it depends on the walk and on chance in the contacts:
    between 1.6 and 8.5 cm over six recorded walks, so the runs without are compared as a
    mean)."""
    lib, run, end_yaw = walk
    errors = {True: [], False: []}
    for turn in (0.1, -0.1):
        start = (WALK_START[0] + 0.03, WALK_START[1], WALK_START[2] + turn)
        for integral in (True, False):
            res = _playback(lib, start=start, integral=integral)
            assert not res.fell
            e, y = float(np.linalg.norm(res.end[:2] - run.end[:2])), abs(res.end_yaw - end_yaw)
            errors[integral].append((e, y))
            if integral:
                assert res.goal_reached, res.reason
    print("\nbody error at the end, started 3 cm and +-0.1 rad off: with the integral controller "
          + ", ".join(f"{e * 100:.1f} cm {y:.3f} rad" for e, y in errors[True]) + "; without "
          + ", ".join(f"{e * 100:.1f} cm {y:.3f} rad" for e, y in errors[False]))
    on, off = np.array(errors[True]), np.array(errors[False])
    assert np.all(on[:, 0] < 0.01) and np.all(on[:, 1] < 0.05), on
    assert off[:, 0].mean() > 3 * on[:, 0].max(), (on, off)


def test_the_library_transferred_onto_the_moved_course_walks_it_to_the_moved_end():
    """A shipped demonstration (data/libraries: rocks course, lane 0) transferred by its
    height features onto its course moved by a rigid motion, searched from a nominal stance
    near the moved start to the moved end, and played: it reaches the moved end."""
    from pathlib import Path
    from common.terrain import load_terrain
    from planner.plan import nominal_stance, plan_from_library
    from planner.synthetic import moved_terrain
    from tools.harness import Harness
    lib = Library.load(Path(__file__).resolve().parents[1] / "data" / "libraries" / "rocks-lane30-0deg.npz")
    terrain, T = moved_terrain(load_terrain(lib.terrain), dx=0.15, dy=0.1, angle=0.2)
    x, y, _ = T.apply(np.r_[lib.steps[0].start_feet[:, :2].mean(axis=0), 0.0])
    end = T.apply(np.r_[lib.steps[-1].final_feet()[:, :2].mean(axis=0), 0.0])[:2]
    res = plan_from_library(lib, None, terrain, nominal_stance(terrain, x, y, 0.2), end)
    moved = [s for s in res.library.steps if s.origin != "planned"]
    assert len(moved) >= 0.8 * len(lib)                      # the demonstration, moved
    for s in moved:
        src = lib.steps[s.source_step]
        assert np.abs(s.start_feet - T.apply(src.start_feet)).max() < 0.01
    h = Harness(terrain, start=(x, y, 0.2))
    h.stand(3.0)
    h.load_plan(res.library, plan_id=8)
    out = h.play(90.0)
    assert not out.fell and out.goal_reached, out.reason
    assert out.steps_played >= 0.8 * len(lib)


def test_a_plan_with_planned_gaps_switches_between_recorded_and_planned_steps(walk):
    lib, run, _ = walk
    steps = list(lib.steps)
    gap = range(5, 9)                        # one crawl cycle of planned steps, as in Fig. 11
    for k in gap:
        s = steps[k]
        steps[k] = Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, [], np.zeros((0, 12)),
                        np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4), bool), origin="planned",
                        end_feet=s.end_feet, planned_body=np.r_[s.start_body_pos, quat_to_rpy(s.start_body_quat)[2]])
    plan = Library(steps, name="gaps", goal=lib.goal, goal_tolerance=lib.goal_tolerance)
    res = _playback(plan, plan_id=9)
    assert not res.fell and res.goal_reached, res.reason
    assert res.plan_steps == list(range(len(plan)))
    assert res.planned_walked == len(gap) and res.steps_played == len(plan) - len(gap)
    assert np.linalg.norm(res.end[:2] - run.end[:2]) < 0.03


def test_playback_tick_compute_is_a_fraction_of_the_period(walk):
    # A gross bound only; the figures are benchmarks/bench_playback.py's.
    lib, _, _ = walk
    res = _playback(lib)
    assert np.percentile(res.compute_ms, 50) < 5.0
