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

import json
import math

import numpy as np

from .library import ORIGINS as STEP_ORIGINS

# Far beyond anything a LittleDog joint, its motion capture or an operator produces.
MAX_JOINT_ANGLE = 4 * math.pi      # rad: joints turn less than one revolution
MAX_JOINT_SPEED = 1000.0           # rad/s
MAX_JOINT_TORQUE = 1000.0          # N m
MAX_POSITION = 1000.0              # m from the world origin: no capture volume is larger
MAX_SPEED = 100.0                  # m/s, body and teleop
MAX_RATE = 1000.0                  # rad/s, body and teleop
QUAT_NORM_TOL = 0.01               # a unit quaternion, to float32 precision and more
MAX_REASON_LEN = 1000              # characters of an ESTOP reason
EXECUTOR_COMMANDS = ("stand", "walk", "play", "limp", "reset")
MAX_STEPS = 100000                 # steps of one PLAN: the paper's libraries hold a few hundred
MAX_SAMPLES = 100000               # samples of one step: over 16 minutes at 100 Hz
MAX_TEXT_LEN = 1000000             # characters of a PLAN's name, terrain, source or metadata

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


def _array(channel: str, name: str, values, shape: tuple, bound: float) -> str | None:
    """An array field of the given shape, finite and within +-bound: the first bad element."""
    a = np.asarray(values, dtype=float)
    if a.shape != shape:
        return f"{channel}.{name} has shape {a.shape}, expected {shape}"
    bad = ~np.isfinite(a) | (np.abs(np.where(np.isfinite(a), a, 0.0)) > bound)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        return _number(channel, name + "".join(f"[{i}]" for i in idx), float(a[idx]), bound)
    return None


def _unit_quats(channel: str, name: str, quats) -> str | None:
    q = np.asarray(quats, float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOL)
    if len(bad):
        i = int(bad[0])
        where = f"{name}[{i}]" if np.ndim(quats) == 2 else name
        return f"{channel}.{where} = {q[i].tolist()} is not a unit quaternion (norm {norm[i]:.3g})"
    return None


def _text(channel: str, name: str, value: str) -> str | None:
    if len(value) > MAX_TEXT_LEN:
        return f"{channel}.{name} is {len(value)} characters long, more than {MAX_TEXT_LEN}"
    if not value.isprintable():
        return f"{channel}.{name} = {value[:80]!r} has control characters"
    return None


def _validate_step(m, where: str) -> str | None:
    """One step_t of a PLAN (`where` is "PLAN.steps[i]")."""
    if m.origin not in STEP_ORIGINS:
        return f"{where}.origin = {m.origin!r} is not one of {', '.join(STEP_ORIGINS)}"
    why = _first(_text(where, "source_library", m.source_library),
                 None if m.source_step >= -1 else f"{where}.source_step = {m.source_step} is below -1",
                 _number(where, "match_score", m.match_score, MAX_POSITION),
                 _array(where, "start_feet", m.start_feet, (4, 3), MAX_POSITION),
                 _array(where, "start_body_pos", m.start_body_pos, (3,), MAX_POSITION),
                 _array(where, "start_body_quat", m.start_body_quat, (4,), 1.0 + QUAT_NORM_TOL),
                 _array(where, "start_q", m.start_q, (12,), MAX_JOINT_ANGLE))
    if why is not None:
        return why
    why = _unit_quats(where, "start_body_quat", m.start_body_quat)
    if why is not None:
        return why
    n = m.n
    if not 0 <= n <= MAX_SAMPLES:
        return f"{where}.n = {n} is not within 0..{MAX_SAMPLES}"
    why = _first(_array(where, "t", m.t, (n,), 1e6),
                 _array(where, "q", m.q, (n, 12) if n else (0,), MAX_JOINT_ANGLE),
                 _array(where, "body_pos", m.body_pos, (n, 3) if n else (0,), MAX_POSITION),
                 _array(where, "body_quat", m.body_quat, (n, 4) if n else (0,), 1.0 + QUAT_NORM_TOL))
    if why is not None:
        return why
    if n:
        why = _unit_quats(where, "body_quat", m.body_quat)
        if why is not None:
            return why
        dt = np.diff(np.asarray(m.t, float))
        if np.any(dt <= 0.0):
            i = int(np.flatnonzero(dt <= 0.0)[0]) + 1
            return f"{where}.t[{i}] = {m.t[i]} does not come after t[{i - 1}] = {m.t[i - 1]}"
        st = np.asarray(m.stance, dtype=object)
        if st.shape != (n, 4):
            return f"{where}.stance has shape {st.shape}, expected {(n, 4)}"
        if not all(isinstance(v, (bool, np.bool_)) for v in st.ravel()):
            return f"{where}.stance holds values other than true and false"
    why = _first(_array(where, "end_feet", m.end_feet, (4, 3), MAX_POSITION),
                 _array(where, "planned_body", m.planned_body, (4,), MAX_POSITION))
    if why is not None:
        return why
    if n == 0 and not m.has_end_feet:
        return f"{where} has no joint samples (n = 0) and no footholds (has_end_feet false): nothing to walk"
    return None


def validate_library(msg, channel: str = "PLAN") -> str | None:
    """library_t (a PLAN): every field of the library and of each of its steps (step_t):
    finite numbers within bounds, unit quaternions, arrays of their declared sizes, sample
    times that increase, a known origin, footholds for a step without samples, metadata that
    is a JSON object."""
    why = _first(_utime(channel, "utime", msg.utime),
                 _text(channel, "name", msg.name), _text(channel, "terrain", msg.terrain),
                 _text(channel, "source", msg.source), _text(channel, "meta_json", msg.meta_json),
                 None if msg.plan_id >= 0 else f"{channel}.plan_id = {msg.plan_id} is negative",
                 _array(channel, "goal", msg.goal, (3,), MAX_POSITION),
                 _number(channel, "goal_tolerance", msg.goal_tolerance, MAX_POSITION))
    if why is not None:
        return why
    if msg.goal_tolerance < 0:
        return f"{channel}.goal_tolerance = {msg.goal_tolerance} is negative"
    if msg.meta_json:
        try:
            meta = json.loads(msg.meta_json)
        except ValueError as e:
            return f"{channel}.meta_json is not JSON: {e}"
        if not isinstance(meta, dict):
            return f"{channel}.meta_json is a JSON {type(meta).__name__}, not an object"
    if not 0 <= msg.nsteps <= MAX_STEPS:
        return f"{channel}.nsteps = {msg.nsteps} is not within 0..{MAX_STEPS}"
    if len(msg.steps) != msg.nsteps:
        return f"{channel}.nsteps = {msg.nsteps} but {len(msg.steps)} steps are attached"
    for i, m in enumerate(msg.steps):
        if m.index != i:
            return f"{channel}.steps[{i}].index = {m.index}, expected {i}"
        why = _validate_step(m, f"{channel}.steps[{i}]")
        if why is not None:
            return why
    return None


# By LCM type name, for receivers that hold a table of channels.
VALIDATORS = {
    "teleop_t": validate_teleop,
    "executor_command_t": validate_executor_command,
    "estop_t": validate_estop,
    "joint_state_t": validate_joint_state,
    "body_pose_t": validate_body_pose,
    "library_t": validate_library,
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
