"""Fuzzing: a bounded run of bad input through every decoder a process reads with.

`trajlib bench fuzz [--inputs N] [--seed S]`. Each decoder gets N inputs drawn from a seeded
generator and passed through the same receiving path its process takes:

- LCM channels (the driver's JOINT_COMMAND and ESTOP, the executor's JOINT_STATE,
  BODY_POSE, TELEOP, ESTOP, EXECUTOR_COMMAND, PLAN): random bytes, truncated, oversized and
  wrong-fingerprint encodings of a good message, and good encodings with NaN, inf, huge
  and negative values in one field (`lcm_payloads`, `bad_values`); decoded with the type's
  `decode` as common.bus.Bus does (a failure is a counted decode error), then the receiver:
  `Driver.on_command` / `on_estop`, `executor.inputs.Inputs.receive` and `tick_input`;
- CAN: random ids, DLCs, flags and data into the driver's `Driver.on_frame` and the
  simulator's `ActuatorBank.handle_frame`;
- MAVLink: random bytes, mutated ATT_POS_MOCAP packets and packets from other system ids
  into `MavlinkSource.decode_datagram`.

The table gives, per decoder, how many inputs were refused (counted by the receiver),
accepted, and raised (must be 0), and the cost per input. The process-level checks (the
process answers afterwards, the count in its status message) are tests/test_fuzz.py's.
"""

from __future__ import annotations

import argparse
import copy
import logging
import math
import os
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from common import mit_protocol as mp  # noqa: E402
from common.config import load_actuators  # noqa: E402
from common.model import load_model, standing_pose  # noqa: E402
from lcmtypes import (body_pose_t, estop_t, executor_command_t, joint_command_t,  # noqa: E402
                      joint_state_t, library_t, teleop_t)

BAD_FLOATS = (math.nan, math.inf, -math.inf, 1e300, -1e300, -1.0)
BAD_INTS = (-1, -(2**31), 2**31 - 1)
BAD_STRINGS = ("\x00\x1b[2J", "x" * 5000, "walk\n", "")


def good_messages() -> dict:
    """channel -> a well-formed message of what that channel carries."""
    q = standing_pose().tolist()
    jc = joint_command_t()
    jc.utime, jc.seq, jc.mode = 1, 1, joint_command_t.MODE_PD
    jc.q_des, jc.qd_des, jc.kp, jc.kd, jc.tau_ff = q, [0.0] * 12, [7.5] * 12, [0.3] * 12, [0.0] * 12
    js = joint_state_t()
    js.utime, js.q = 1, q
    bp = body_pose_t()
    bp.utime, bp.frame_utime, bp.pos, bp.quat, bp.valid = 2, 1, [0.3, 0.3, 0.14], [1.0, 0, 0, 0], True
    tp = teleop_t()
    tp.utime, tp.vx = 1, 0.03
    es = estop_t()
    es.utime, es.stop, es.reason = 1, True, "fuzz"
    ec = executor_command_t()
    ec.utime, ec.command = 1, "stand"
    return {"JOINT_COMMAND": jc, "JOINT_STATE": js, "BODY_POSE": bp, "TELEOP": tp, "ESTOP": es,
            "EXECUTOR_COMMAND": ec, "PLAN": plan_message()}


def plan_message():
    """A PLAN of one short recorded step in the standing pose."""
    from common.kinematics import feet_world
    from common.frames import Pose
    from common.library import Library, Step
    q0 = standing_pose()
    body = Pose(np.array([0.3, 0.3, 0.145]), np.array([1.0, 0.0, 0.0, 0.0]))
    n = 10
    stance = np.ones((n, 4), bool)
    stance[2:8, 0] = False
    step = Step(feet_world(q0, body), body.pos, body.quat, q0, np.arange(n) / 100.0, np.tile(q0, (n, 1)),
                np.tile(body.pos, (n, 1)), np.tile(body.quat, (n, 1)), stance)
    return Library([step], name="fuzz").to_lcm()


def lcm_payloads(good: bytes, rng: np.random.Generator, n: int) -> list:
    """n (kind, bytes) of undecodable or suspicious payloads around one good encoding."""
    out = []
    kinds = ("random", "truncated", "oversized", "fingerprint", "flipped")
    for k in range(n):
        kind = kinds[k % len(kinds)]
        if kind == "random":
            data = rng.bytes(int(rng.integers(0, 2 * len(good) + 1)))
        elif kind == "truncated":
            data = good[:int(rng.integers(0, len(good)))]
        elif kind == "oversized":
            data = good + rng.bytes(int(rng.integers(1, 4096)))
        elif kind == "fingerprint":
            data = rng.bytes(8) + good[8:]
        else:       # one byte changed: a decodable message with one odd value, or not decodable
            b = bytearray(good)
            i = int(rng.integers(0, len(b)))
            b[i] ^= int(rng.integers(1, 256))
            data = bytes(b)
        out.append((kind, data))
    return out


def bad_values(msg) -> list:
    """(field, message) with one field of `msg` set to NaN, inf, huge, negative or odd text,
    for every field: each one still encodes, so it reaches the receiver's value checks."""
    out = []
    for name in msg.__slots__:
        value = getattr(msg, name)
        if isinstance(value, bool) or isinstance(value, bytes):
            continue
        if isinstance(value, float):
            cases = BAD_FLOATS
        elif isinstance(value, int):
            cases = BAD_INTS
        elif isinstance(value, str):
            cases = BAD_STRINGS
        elif isinstance(value, list) and value and isinstance(value[0], float):
            cases = [value[:i] + [v] + value[i + 1:] for i in (0, len(value) - 1) for v in BAD_FLOATS]
        else:
            continue
        for v in cases:
            m = copy.copy(msg)
            setattr(m, name, v)
            try:
                m.encode()
            except Exception:          # an int8 field cannot hold 2**31: not sendable, skip
                continue
            out.append((name, m))
    return out


# ---- the receivers, each on one input -------------------------------------------------

class DriverReceiver:
    """The driver's JOINT_COMMAND, ESTOP and CAN paths (robot_driver.driver.Driver)."""

    def __init__(self):
        from robot_driver.driver import Driver
        self.table = load_actuators()
        self.d = Driver(self.table, model=load_model())
        self.d.enter_frames(0.0)
        for a in self.table.actuators:
            self.d.on_frame(a.bus, 0, mp.pack_reply(a.can_id, 0.0, 0.0, 0.0, a.ranges), 0.001)
        self.d.started = True
        self.now = 1.0

    def command(self, data: bytes) -> str:
        try:
            msg = joint_command_t.decode(data)
        except Exception:
            return "undecodable"
        self.now += 0.001
        before = self.d.c.commands_rejected
        self.d.on_command(msg, self.now, msg.utime if isinstance(msg.utime, int) else 0)
        return "refused" if self.d.c.commands_rejected > before else "accepted"

    def estop(self, data: bytes) -> str:
        try:
            msg = estop_t.decode(data)
        except Exception:
            return "undecodable"
        self.d.on_estop(msg.stop, msg.reason, self.now, msg, msg.utime)
        return "accepted"

    def frame(self, data: bytes) -> str:
        arb = int.from_bytes(data[:2].ljust(2, b"\0"), "big") & 0x7FF
        flags = data[2] if len(data) > 2 else 0
        body = data[3:3 + (flags & 0x0F) % 9]
        before = self.d.c.garbage_frames + self.d.c.can_errors + self.d.c.own_frames
        self.d.on_frame(self.table.actuators[0].bus, arb, body, self.now, is_error=bool(flags & 0x10),
                        is_remote=bool(flags & 0x20), is_extended=bool(flags & 0x40))
        after = self.d.c.garbage_frames + self.d.c.can_errors + self.d.c.own_frames
        return "refused" if after > before else "accepted"


class ExecutorReceiver:
    """The executor's input path (executor.inputs.Inputs) for one channel."""

    TYPES = {"JOINT_STATE": joint_state_t, "BODY_POSE": body_pose_t, "TELEOP": teleop_t,
             "ESTOP": estop_t, "EXECUTOR_COMMAND": executor_command_t, "PLAN": library_t}

    def __init__(self):
        from executor.inputs import Inputs
        self.inputs = Inputs()
        self.t = 0.0

    def receive(self, channel: str, data: bytes) -> str:
        try:
            msg = self.TYPES[channel].decode(data)
        except Exception:
            return "undecodable"
        self.t += 0.001
        why = self.inputs.receive(channel, msg, self.t)
        self.inputs.tick_input(self.t)
        return "accepted" if why is None else "refused"


class SimReceiver:
    """The simulator's actuator firmware emulation (sim_bridge.actuators.ActuatorBank)."""

    def __init__(self):
        from sim_bridge.actuators import ActuatorBank
        self.table = load_actuators()
        self.bank = ActuatorBank(self.table, load_model().effort)
        self.q = np.zeros(len(self.table.actuators))

    def frame(self, data: bytes) -> str:
        arb = int.from_bytes(data[:2].ljust(2, b"\0"), "big") & 0x7FF
        flags = data[2] if len(data) > 2 else 0
        body = data[3:3 + (flags & 0x0F) % 9]
        reply = self.bank.handle_frame(self.table.actuators[0].bus, arb, body, 1.0, self.q, self.q,
                                       is_extended=bool(flags & 0x40), is_remote=bool(flags & 0x20),
                                       is_error=bool(flags & 0x10))
        return "refused" if reply is None else "accepted"


class MavlinkReceiver:
    """The mocap bridge's MAVLink source (mocap_bridge.sources.mavlink.MavlinkSource)."""

    def __init__(self, system_id: int = 1):
        from mocap_bridge.sources.mavlink import MavlinkSource
        self.src = MavlinkSource(cfg={"listen": "127.0.0.1:0", "system_id": system_id})

    def datagram(self, data: bytes) -> str:
        s = self.src.stats
        before = s.malformed + s.ignored
        frames = self.src.decode_datagram(data)
        return "refused" if s.malformed + s.ignored > before else ("accepted" if frames else "empty")


def mavlink_payloads(rng: np.random.Generator, n: int, system_id: int = 1) -> list:
    """Random bytes, mutated and truncated ATT_POS_MOCAP packets, packets of other systems."""
    out = []
    for k in range(n):
        sysid = system_id if k % 4 else int(rng.integers(2, 256))
        mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        good = mav.att_pos_mocap_encode(int(rng.integers(1, 2**62)), [1.0, 0.0, 0.0, 0.0],
                                        *map(float, rng.normal(size=3))).pack(mav)
        kind = k % 4
        if kind == 0:
            data = good                                       # another system id
        elif kind == 1:
            data = rng.bytes(int(rng.integers(0, 300)))
        elif kind == 2:
            data = good[:int(rng.integers(0, len(good)))]
        else:
            b = bytearray(good)
            b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
            data = bytes(b)
        out.append(data)
    return out


def decoders(rng: np.random.Generator, n: int) -> list:
    """(name, receive(bytes) -> outcome, [payloads]) for every decoder."""
    good = good_messages()
    drv, exe, sim, mav = DriverReceiver(), ExecutorReceiver(), SimReceiver(), MavlinkReceiver()

    def lcm(channel):
        bad = [m.encode() for _, m in bad_values(good[channel])]
        return [d for _, d in lcm_payloads(good[channel].encode(), rng, max(0, n - len(bad)))] + bad[:n]

    frames = [rng.bytes(int(rng.integers(0, 12))) for _ in range(n)]
    out = [("driver JOINT_COMMAND", drv.command, lcm("JOINT_COMMAND")),
           ("driver ESTOP", drv.estop, lcm("ESTOP")),
           ("driver CAN replies", drv.frame, frames),
           ("sim CAN commands", sim.frame, frames)]
    for ch in ExecutorReceiver.TYPES:
        out.append((f"executor {ch}", lambda d, ch=ch: exe.receive(ch, d), lcm(ch)))
    out.append(("mocap MAVLink", mav.datagram, mavlink_payloads(rng, n)))
    return out


def run(n: int, seed: int) -> list:
    rows = []
    rng = np.random.default_rng(seed)
    for name, receive, payloads in decoders(rng, n):
        counts = {"undecodable": 0, "refused": 0, "accepted": 0, "empty": 0, "raised": 0}
        t0 = time.perf_counter()
        for data in payloads:
            try:
                counts[receive(data)] += 1
            except Exception:
                counts["raised"] += 1
        dt = time.perf_counter() - t0
        rows.append((name, len(payloads), counts, dt / max(1, len(payloads)) * 1e6))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--inputs", type=int, default=3000, help="inputs per decoder (default %(default)s)")
    ap.add_argument("--seed", type=int, default=17, help="random seed (default %(default)s)")
    args, _ = ap.parse_known_args(argv)
    logging.disable(logging.WARNING)     # the receivers' one-line warnings are not the table
    rows = run(args.inputs, args.seed)
    print("| decoder | inputs | undecodable | refused | accepted | raised | us/input |")
    print("|---|---|---|---|---|---|---|")
    for name, n, c, us in rows:
        print(f"| {name} | {n} | {c['undecodable']} | {c['refused']} | {c['accepted'] + c['empty']} | "
              f"{c['raised']} | {us:.1f} |")
    return 1 if any(c["raised"] for _, _, c, _ in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
