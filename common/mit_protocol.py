"""MIT-mode actuator CAN protocol (the mini-cheetah motor driver firmware), pure functions.

One module for both sides: the robot driver packs commands and unpacks replies, the
simulator's actuator emulation does the reverse, so the two cannot agree on a wrong format.

Command (host -> actuator id, 8 bytes, big-endian bit packing):
    p_des 16 | v_des 12 | kp 12 | kd 12 | t_ff 12
Reply (actuator -> host id 0, 6 bytes):
    id 8 | p 16 | v 12 | torque 12
Special frames (8 bytes): FF x7 then FC enter motor mode, FD exit motor mode, FE set zero.

Scaling as the firmware does it: u = int((x - min) * (2^bits - 1) / (max - min)) after
clamping x to [min, max] (truncation, not rounding: that is what float_to_uint does), and
x = u * (max - min) / (2^bits - 1) + min back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ENTER_MOTOR_MODE = bytes([0xFF] * 7 + [0xFC])
EXIT_MOTOR_MODE = bytes([0xFF] * 7 + [0xFD])
SET_ZERO = bytes([0xFF] * 7 + [0xFE])
SPECIAL_FRAMES = {ENTER_MOTOR_MODE: "enter", EXIT_MOTOR_MODE: "exit", SET_ZERO: "zero"}

HOST_ID = 0
COMMAND_LEN = 8
REPLY_LEN = 6


class ProtocolError(ValueError):
    """A frame that is not a valid MIT-mode frame, or a value that cannot be packed."""


@dataclass(frozen=True)
class ValueRanges:
    """Value ranges of one actuator, as its firmware is configured."""

    p: tuple = (-12.5, 12.5)
    v: tuple = (-50.0, 50.0)
    kp: tuple = (0.0, 500.0)
    kd: tuple = (0.0, 5.0)
    t: tuple = (-18.0, 18.0)

    def __post_init__(self):
        for name in ("p", "v", "kp", "kd", "t"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ProtocolError(f"range {name} = [{lo}, {hi}] must be finite with min < max")


def float_to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    if not math.isfinite(x):
        raise ProtocolError(f"cannot pack non-finite value {x}")
    x = min(max(x, lo), hi)
    return int((x - lo) * ((1 << bits) - 1) / (hi - lo))


def uint_to_float(u: int, lo: float, hi: float, bits: int) -> float:
    return u * (hi - lo) / ((1 << bits) - 1) + lo


def quantum(lo: float, hi: float, bits: int) -> float:
    """One quantisation step of a field."""
    return (hi - lo) / ((1 << bits) - 1)


def pack_command(p: float, v: float, kp: float, kd: float, t: float, r: ValueRanges) -> bytes:
    pi = float_to_uint(p, *r.p, 16)
    vi = float_to_uint(v, *r.v, 12)
    kpi = float_to_uint(kp, *r.kp, 12)
    kdi = float_to_uint(kd, *r.kd, 12)
    ti = float_to_uint(t, *r.t, 12)
    return bytes([
        pi >> 8, pi & 0xFF,
        vi >> 4, ((vi & 0xF) << 4) | (kpi >> 8), kpi & 0xFF,
        kdi >> 4, ((kdi & 0xF) << 4) | (ti >> 8), ti & 0xFF,
    ])


def unpack_command(data: bytes, r: ValueRanges) -> tuple:
    """(p, v, kp, kd, t) from an 8-byte command frame."""
    if len(data) != COMMAND_LEN:
        raise ProtocolError(f"command frame has {len(data)} bytes, expected {COMMAND_LEN}")
    if bytes(data) in SPECIAL_FRAMES:
        raise ProtocolError("special frame, not a command")
    d = data
    pi = (d[0] << 8) | d[1]
    vi = (d[2] << 4) | (d[3] >> 4)
    kpi = ((d[3] & 0xF) << 8) | d[4]
    kdi = (d[5] << 4) | (d[6] >> 4)
    ti = ((d[6] & 0xF) << 8) | d[7]
    return (uint_to_float(pi, *r.p, 16), uint_to_float(vi, *r.v, 12),
            uint_to_float(kpi, *r.kp, 12), uint_to_float(kdi, *r.kd, 12),
            uint_to_float(ti, *r.t, 12))


def pack_reply(actuator_id: int, p: float, v: float, t: float, r: ValueRanges) -> bytes:
    if not 0 < actuator_id < 256:
        raise ProtocolError(f"actuator id {actuator_id} does not fit in byte 0")
    pi = float_to_uint(p, *r.p, 16)
    vi = float_to_uint(v, *r.v, 12)
    ti = float_to_uint(t, *r.t, 12)
    return bytes([actuator_id, pi >> 8, pi & 0xFF, vi >> 4, ((vi & 0xF) << 4) | (ti >> 8), ti & 0xFF])


def reply_codes(data: bytes) -> tuple:
    """(actuator_id, p, v, torque) of a 6-byte reply as the raw unsigned codes (16, 12, 12 bits)."""
    if len(data) != REPLY_LEN:
        raise ProtocolError(f"reply frame has {len(data)} bytes, expected {REPLY_LEN}")
    d = data
    return d[0], (d[1] << 8) | d[2], (d[3] << 4) | (d[4] >> 4), ((d[4] & 0xF) << 8) | d[5]


def unpack_reply(data: bytes, r: ValueRanges) -> tuple:
    """(actuator_id, p, v, t) from a 6-byte reply frame."""
    aid, pi, vi, ti = reply_codes(data)
    return (aid, uint_to_float(pi, *r.p, 16), uint_to_float(vi, *r.v, 12), uint_to_float(ti, *r.t, 12))


def reply_pinned(data: bytes) -> bool:
    """True when the reply's position or velocity sits at an end of its encoding range: the
    firmware clamps before packing, so such a value is not a measurement (an encoder beyond
    the range, or a fault)."""
    _, pi, vi, _ = reply_codes(data)
    return pi in (0, 0xFFFF) or vi in (0, 0xFFF)


def classify(data: bytes) -> str:
    """'enter', 'exit', 'zero' or 'command' for a frame sent to an actuator."""
    data = bytes(data)
    if data in SPECIAL_FRAMES:
        return SPECIAL_FRAMES[data]
    if len(data) != COMMAND_LEN:
        raise ProtocolError(f"frame of {len(data)} bytes is neither a command nor a special frame")
    return "command"
