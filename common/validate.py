"""Value checks of decoded LCM messages: one validator per message type.

A message that decodes can still carry values nobody can act on (an infinite velocity, a
zero quaternion, an unknown command). Each validator returns None for a message whose every
field is usable, or a reason that names the field and its value, for example
"TELEOP.vx = inf is not finite". The receiver then treats the message as if it had not
arrived (state goes stale, so the safety net holds and damps), counts it and logs it.

The bounds are not limits of the robot (the controller clips to those): they separate a
corrupt or hostile message from any measurement or command a working sender could produce.
"""

from __future__ import annotations

import math

# Far beyond anything a LittleDog joint, its motion capture or an operator produces.
MAX_JOINT_ANGLE = 4 * math.pi      # rad: joints turn less than one revolution
MAX_JOINT_SPEED = 1000.0           # rad/s
MAX_JOINT_TORQUE = 1000.0          # N m
MAX_POSITION = 1000.0              # m from the world origin: no capture volume is larger
MAX_SPEED = 100.0                  # m/s, body and teleop
MAX_RATE = 1000.0                  # rad/s, body and teleop
QUAT_NORM_TOL = 0.01               # a unit quaternion, to float32 precision and more
MAX_REASON_LEN = 1000              # characters of an ESTOP reason
EXECUTOR_COMMANDS = ("stand", "walk", "limp", "reset")
# joint_state_t.FAULT_NO_REPLY | FAULT_OUT_OF_RANGE | FAULT_ACTUATOR | FAULT_DISABLED
KNOWN_FAULT_BITS = 1 | 2 | 4 | 8


def _utime(channel: str, name: str, value) -> str | None:
    if value < 0:
        return f"{channel}.{name} = {value} is negative"
    return None


def _number(channel: str, name: str, value, bound: float) -> str | None:
    if not math.isfinite(value):
        return f"{channel}.{name} = {value} is not finite"
    if abs(value) > bound:
        return f"{channel}.{name} = {value} is beyond +-{bound:g}"
    return None


def _numbers(channel: str, name: str, values, bound: float) -> str | None:
    for i, v in enumerate(values):
        why = _number(channel, f"{name}[{i}]", v, bound)
        if why is not None:
            return why
    return None


def _first(*reasons) -> str | None:
    return next((r for r in reasons if r is not None), None)


def validate_teleop(msg, channel: str = "TELEOP") -> str | None:
    """teleop_t: body-frame velocities, finite and within MAX_SPEED / MAX_RATE."""
    return _first(_utime(channel, "utime", msg.utime),
                  _number(channel, "vx", msg.vx, MAX_SPEED),
                  _number(channel, "vy", msg.vy, MAX_SPEED),
                  _number(channel, "yaw_rate", msg.yaw_rate, MAX_RATE))


def validate_executor_command(msg, channel: str = "EXECUTOR_COMMAND") -> str | None:
    """executor_command_t: one of EXECUTOR_COMMANDS."""
    if msg.command not in EXECUTOR_COMMANDS:
        return f"{channel}.command = {msg.command!r} is not one of {', '.join(EXECUTOR_COMMANDS)}"
    return _utime(channel, "utime", msg.utime)


def validate_estop(msg, channel: str = "ESTOP") -> str | None:
    """estop_t: a reason of printable text of bounded length. The receiver honours a stop
    even from a message refused here: refusing to stop is never the safe choice."""
    why = _utime(channel, "utime", msg.utime)
    if why is not None:
        return why
    if len(msg.reason) > MAX_REASON_LEN:
        return f"{channel}.reason is {len(msg.reason)} characters long, more than {MAX_REASON_LEN}"
    if not msg.reason.isprintable():
        return f"{channel}.reason = {msg.reason[:80]!r} has control characters"
    return None


def validate_joint_state(msg, channel: str = "JOINT_STATE") -> str | None:
    """joint_state_t: finite angles, speeds and torques within bounds; known fault bits."""
    why = _first(_utime(channel, "utime", msg.utime),
                 _numbers(channel, "q", msg.q, MAX_JOINT_ANGLE),
                 _numbers(channel, "qd", msg.qd, MAX_JOINT_SPEED),
                 _numbers(channel, "tau", msg.tau, MAX_JOINT_TORQUE))
    if why is not None:
        return why
    for i, f in enumerate(msg.fault):
        if f < 0 or f & ~KNOWN_FAULT_BITS:
            return f"{channel}.fault[{i}] = {f} has bits outside the FAULT_* codes"
    return None


def validate_body_pose(msg, channel: str = "BODY_POSE") -> str | None:
    """body_pose_t: finite pose and velocities within bounds, a unit quaternion, a
    non-negative frame count. A pose marked invalid (valid false: no track yet, or lost)
    carries no usable values by contract, so only its stamps and frame count are checked."""
    why = _first(_utime(channel, "utime", msg.utime),
                 _utime(channel, "frame_utime", msg.frame_utime))
    if why is not None or not msg.valid:
        return why or (f"{channel}.age_frames = {msg.age_frames} is negative" if msg.age_frames < 0 else None)
    why = _first(_numbers(channel, "pos", msg.pos, MAX_POSITION),
                 _numbers(channel, "quat", msg.quat, 1.0 + QUAT_NORM_TOL),
                 _numbers(channel, "vel", msg.vel, MAX_SPEED),
                 _numbers(channel, "omega", msg.omega, MAX_RATE))
    if why is not None:
        return why
    norm = math.sqrt(sum(v * v for v in msg.quat))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        return f"{channel}.quat = {list(msg.quat)} is not a unit quaternion (norm {norm:.3g})"
    if msg.age_frames < 0:
        return f"{channel}.age_frames = {msg.age_frames} is negative"
    return None


# By LCM type name, for receivers that hold a table of channels.
VALIDATORS = {
    "teleop_t": validate_teleop,
    "executor_command_t": validate_executor_command,
    "estop_t": validate_estop,
    "joint_state_t": validate_joint_state,
    "body_pose_t": validate_body_pose,
}


def validate_goal(msg, channel: str = "GOAL") -> str | None:
    """goal_t: a finite position within MAX_POSITION, a finite yaw and a tolerance > 0."""
    why = _first(_utime(channel, "utime", msg.utime),
                 _numbers(channel, "pos", msg.pos, MAX_POSITION),
                 _number(channel, "yaw", msg.yaw, 2 * math.pi * 100),
                 _number(channel, "tolerance", msg.tolerance, MAX_POSITION))
    if why is None and not msg.tolerance > 0:
        why = f"{channel}.tolerance = {msg.tolerance} must be > 0"
    return why
