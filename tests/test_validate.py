"""Value checks of the messages the executor reads (common/validate.py): every field, a
reason that names the field and the value."""

import math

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
    assert set(VALIDATORS) == {"teleop_t", "executor_command_t", "estop_t", "joint_state_t", "body_pose_t"}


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
