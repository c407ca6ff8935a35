"""Value checks of the messages the executor reads (common/validate.py): every field, a
reason that names the field and the value."""

import math

import numpy as np
import pytest

from common.model import standing_pose
from common.validate import (VALIDATORS, validate_body_pose, validate_estop, validate_executor_command,
                             validate_joint_state, validate_teleop)
from lcmtypes import body_pose_t, estop_t, executor_command_t, joint_state_t, teleop_t


def teleop(vx=0.05, vy=0.0, yaw_rate=0.0, utime=1):
    m = teleop_t()
    m.utime, m.vx, m.vy, m.yaw_rate = utime, vx, vy, yaw_rate
    return m


def joint_state(**kw):
    m = joint_state_t()
    m.utime = 1
    m.q = standing_pose().tolist()
    for k, v in kw.items():
        setattr(m, k, v)
    return m


def body_pose(**kw):
    m = body_pose_t()
    m.utime, m.frame_utime = 2, 1
    m.pos, m.quat, m.valid = [0.3, 0.3, 0.14], [1.0, 0.0, 0.0, 0.0], True
    for k, v in kw.items():
        setattr(m, k, v)
    return m


def test_good_messages_pass():
    assert validate_teleop(teleop()) is None
    assert validate_joint_state(joint_state()) is None
    assert validate_body_pose(body_pose()) is None
    c = executor_command_t()
    c.command = "stand"
    assert validate_executor_command(c) is None
    e = estop_t()
    e.stop, e.reason = True, "operator"
    assert validate_estop(e) is None
    assert set(VALIDATORS) == {"teleop_t", "executor_command_t", "estop_t", "joint_state_t", "body_pose_t",
                               "library_t"}
    c.command = "play"
    assert validate_executor_command(c) is None


@pytest.mark.parametrize("field, value, words", [
    ("vx", math.inf, "TELEOP.vx = inf is not finite"),
    ("vy", math.nan, "TELEOP.vy = nan is not finite"),
    ("yaw_rate", -math.inf, "TELEOP.yaw_rate = -inf is not finite"),
    ("vx", 1e300, "TELEOP.vx = 1e+300 is beyond"),
    ("utime", -5, "TELEOP.utime = -5 is negative"),
])
def test_teleop_reasons_name_the_field_and_value(field, value, words):
    m = teleop()
    setattr(m, field, value)
    assert validate_teleop(m).startswith(words)


def test_joint_state_fields():
    q = standing_pose().tolist()
    q[4] = math.nan
    assert validate_joint_state(joint_state(q=q)) == "JOINT_STATE.q[4] = nan is not finite"
    assert "JOINT_STATE.qd[0]" in validate_joint_state(joint_state(qd=[1e9] + [0.0] * 11))
    assert "JOINT_STATE.tau[11]" in validate_joint_state(joint_state(tau=[0.0] * 11 + [math.inf]))
    assert "JOINT_STATE.fault[2] = 64" in validate_joint_state(joint_state(fault=[0, 0, 64] + [0] * 9))
    assert "JOINT_STATE.fault[0] = -1" in validate_joint_state(joint_state(fault=[-1] + [0] * 11))
    assert validate_joint_state(joint_state(fault=[joint_state_t.FAULT_NO_REPLY | joint_state_t.FAULT_DISABLED] * 12)) is None


def test_body_pose_fields():
    assert validate_body_pose(body_pose(pos=[0.0, math.inf, 0.0])) == "BODY_POSE.pos[1] = inf is not finite"
    assert "not a unit quaternion" in validate_body_pose(body_pose(quat=[0.0, 0.0, 0.0, 0.0]))
    assert "not a unit quaternion" in validate_body_pose(body_pose(quat=[0.5, 0.0, 0.0, 0.0]))
    assert "BODY_POSE.quat[0]" in validate_body_pose(body_pose(quat=[math.nan, 0.0, 0.0, 0.0]))
    assert "BODY_POSE.omega[2]" in validate_body_pose(body_pose(omega=[0.0, 0.0, -1e12]))
    assert "BODY_POSE.age_frames = -3" in validate_body_pose(body_pose(age_frames=-3))
    assert "BODY_POSE.frame_utime" in validate_body_pose(body_pose(frame_utime=-1))
    # A pose marked invalid carries no values by contract (the bridge before its first frame).
    assert validate_body_pose(body_pose(valid=False, pos=[math.nan] * 3)) is None


def test_command_and_estop_fields():
    c = executor_command_t()
    c.command = "jump"
    assert validate_executor_command(c).startswith("EXECUTOR_COMMAND.command = 'jump' is not one of stand")
    e = estop_t()
    e.reason = "a\x00b"
    assert "ESTOP.reason" in validate_estop(e) and "control characters" in validate_estop(e)
    e.reason = "x" * 5000
    assert "5000 characters" in validate_estop(e)


def test_channel_name_in_the_reason():
    assert validate_teleop(teleop(vx=math.inf), "TELEOP_2").startswith("TELEOP_2.vx")


# ------------------------------------------------------------------ PLAN (library_t)

def plan_message():
    from test_playback import standing_steps_library
    lib = standing_steps_library(n=3)
    from common.library import Step
    s = lib.steps[1]
    end = s.start_feet.copy()
    end[1, 0] += 0.03
    lib.steps.append(Step(s.start_feet, s.start_body_pos, s.start_body_quat, s.start_q, [], np.zeros((0, 12)),
                          np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 4), bool), origin="planned",
                          end_feet=end, planned_body=np.r_[s.start_body_pos, 0.0]))
    return lib.to_lcm(utime=5)


def test_a_good_plan_passes():
    from common.validate import validate_library
    assert validate_library(plan_message()) is None


def _set(path, value):
    def change(m):
        *parts, last = path
        obj = m
        for p in parts:
            obj = obj[p] if isinstance(p, int) else getattr(obj, p)
        if isinstance(last, int):
            obj[last] = value
        else:
            setattr(obj, last, value)
    return change


def _steps(i, *path):
    return ("steps", i) + path


@pytest.mark.parametrize("change, words", [
    (_set(("utime",), -1), "PLAN.utime = -1 is negative"),
    (_set(("plan_id",), -3), "PLAN.plan_id = -3 is negative"),
    (_set(("goal", 1), math.nan), "PLAN.goal[1] = nan is not finite"),
    (_set(("goal_tolerance",), -0.1), "PLAN.goal_tolerance = -0.1 is negative"),
    (_set(("meta_json",), "{not json"), "PLAN.meta_json is not JSON"),
    (_set(("meta_json",), "[1, 2]"), "PLAN.meta_json is a JSON list, not an object"),
    (_set(("name",), "a\x00b"), "PLAN.name = 'a\\x00b' has control characters"),
    (_set(("nsteps",), 7), "PLAN.nsteps = 7 but 4 steps are attached"),
    (_set(_steps(2, "index"), 5), "PLAN.steps[2].index = 5, expected 2"),
    (_set(_steps(0, "origin"), "dreamt"), "PLAN.steps[0].origin = 'dreamt' is not one of"),
    (_set(_steps(1, "source_step"), -2), "PLAN.steps[1].source_step = -2 is below -1"),
    (_set(_steps(1, "match_score"), math.inf), "PLAN.steps[1].match_score = inf is not finite"),
    (_set(_steps(0, "start_feet", 2, 1), math.nan), "PLAN.steps[0].start_feet[2][1] = nan is not finite"),
    (_set(_steps(0, "start_body_pos", 0), 1e9), "PLAN.steps[0].start_body_pos[0] = 1000000000.0 is beyond"),
    (_set(_steps(0, "start_body_quat"), [0.5, 0.0, 0.0, 0.0]), "PLAN.steps[0].start_body_quat = [0.5, 0.0, 0.0, 0.0] is not a unit quaternion"),
    (_set(_steps(0, "start_q", 4), math.inf), "PLAN.steps[0].start_q[4] = inf is not finite"),
    (_set(_steps(0, "n"), 19), "PLAN.steps[0].t has shape (20,), expected (19,)"),
    (_set(_steps(1, "t", 3), 0.0), "PLAN.steps[1].t[3] = 0.0 does not come after t[2]"),
    (_set(_steps(1, "q", 3), [math.nan] * 12), "PLAN.steps[1].q[3][0] = nan is not finite"),
    (_set(_steps(1, "body_pos", 2, 2), -math.inf), "PLAN.steps[1].body_pos[2][2] = -inf is not finite"),
    (_set(_steps(1, "body_quat", 4), [1.0, 1.0, 0.0, 0.0]), "PLAN.steps[1].body_quat[4] = [1.0, 1.0, 0.0, 0.0] is not a unit"),
    (_set(_steps(1, "stance", 2), [True, 1, True, True]), "PLAN.steps[1].stance holds values other than true and false"),
    (_set(_steps(3, "end_feet", 1, 0), math.nan), "PLAN.steps[3].end_feet[1][0] = nan is not finite"),
    (_set(_steps(3, "planned_body", 3), math.inf), "PLAN.steps[3].planned_body[3] = inf is not finite"),
    (_set(_steps(3, "has_end_feet"), False), "PLAN.steps[3] has no joint samples (n = 0) and no footholds"),
])
def test_plan_reasons_name_the_field_and_value(change, words):
    from common.validate import validate_library
    m = plan_message()
    change(m)
    why = validate_library(m)
    assert why is not None and why.startswith(words), why
