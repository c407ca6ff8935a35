"""Emulated motion capture: body poses -> ATT_POS_MOCAP packets (pure, socket-free).

`MocapEmulator` samples the body pose at `rate_hz` of sim time, converts it into the NED
frame of the mocap system (common.frames.MocapFrame: the mocap z-up frame's pose in the
world), adds noise, drops frames (drop-outs of `dropout_frames` frames starting with
probability `dropout`), and holds each packet for `latency_s` of sim time before it is due.
`encode_att_pos_mocap` turns a packet into MAVLink 2 bytes with pymavlink.

time_usec of a packet is the stamp of the instant the pose was true: the caller's
`stamp_us` (the shell gives wall-clock microseconds of that sim instant, the same stamp as
the SIM_STATE of that instant; in-process it defaults to sim-time microseconds).
"""

from __future__ import annotations

import copy
import math
import os
from collections import deque
from dataclasses import dataclass

import numpy as np

from common.frames import MocapFrame, Pose, quat_multiply, quat_normalize

from .config import MocapConfig


@dataclass(frozen=True)
class MocapPacket:
    time_usec: int          # when the pose was true (stamp of the sample)
    sample_time: float      # sim time of the sample
    due_time: float         # sim time at which it is sent (sample + latency)
    q: np.ndarray           # (w, x, y, z), NED
    pos: np.ndarray         # x, y, z NED, metres


def small_rotation(rotvec) -> np.ndarray:
    """Quaternion of a rotation vector."""
    rotvec = np.asarray(rotvec, float)
    a = float(np.linalg.norm(rotvec))
    if a < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)])
    return np.array([np.cos(a / 2), *(np.sin(a / 2) * rotvec / a)])


class MocapEmulator:
    def __init__(self, cfg: MocapConfig | None = None, rng: np.random.Generator | None = None):
        self.cfg = cfg or MocapConfig()
        self.frame: MocapFrame = self.cfg.frame
        self.rng = rng or np.random.default_rng(0)
        self.period = 1.0 / self.cfg.rate_hz
        self._k = 0                      # index of the next sample
        self._queue: deque = deque()
        self._drop_left = 0
        self.sampled = self.dropped = self.sent = 0

    def snapshot(self) -> dict:
        """The emulator's state (sample clock, queued packets, drop-out run, RNG, counters) as a
        copy, for `restore`."""
        return copy.deepcopy(self.__dict__, {id(self.cfg): self.cfg, id(self.frame): self.frame})

    def restore(self, snap: dict):
        """Back to the state `snapshot` took (the snapshot stays usable again)."""
        self.__dict__.update(copy.deepcopy(snap, {id(snap["cfg"]): snap["cfg"], id(snap["frame"]): snap["frame"]}))

    def next_due_time(self) -> float:
        """Sim time at which the oldest queued packet is due (inf when none is queued)."""
        return self._queue[0].due_time if self._queue else math.inf

    def next_sample_time(self) -> float:
        return self._k * self.period

    def due(self, t: float, eps: float = 1e-9) -> bool:
        return t + eps >= self._k * self.period

    def sample(self, t: float, body: Pose, stamp_us: int | None = None) -> MocapPacket | None:
        """Take the sample due at (or before) t; returns the packet queued, or None if lost."""
        while self._k * self.period <= t + 1e-9:   # one sample per period, never a burst
            self._k += 1
        self.sampled += 1
        c = self.cfg
        if self._drop_left > 0:
            self._drop_left -= 1
            self.dropped += 1
            return None
        if c.dropout > 0 and self.rng.random() < c.dropout:
            self._drop_left = c.dropout_frames - 1
            self.dropped += 1
            return None
        ned = self.frame.world_to_ned(body)
        pos, q = ned.pos, ned.quat
        if c.noise_pos > 0:
            pos = pos + self.rng.normal(0.0, c.noise_pos, 3)
        if c.noise_rot > 0:
            q = quat_normalize(quat_multiply(q, small_rotation(self.rng.normal(0.0, c.noise_rot, 3))))
        if q[0] < 0:
            q = -q
        stamp = int(round(t * 1e6)) if stamp_us is None else int(stamp_us)
        pkt = MocapPacket(stamp, t, t + c.latency_s, q, pos)
        self._queue.append(pkt)
        return pkt

    def pop_ready(self, t: float) -> list:
        """Packets whose send time has come, oldest first."""
        out = []
        while self._queue and self._queue[0].due_time <= t + 1e-9:
            out.append(self._queue.popleft())
        self.sent += len(out)
        return out

    def to_world(self, pkt: MocapPacket) -> Pose:
        """The world pose a packet says (what a calibrated mocap bridge computes)."""
        return self.frame.ned_to_world(Pose(pkt.pos, pkt.q))


def mavlink_module():
    """pymavlink's MAVLink 2 common dialect (MAVLINK20 set first, or covariance vanishes)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common
    return common


class MavlinkEncoder:
    """ATT_POS_MOCAP packets as MAVLink 2 bytes, with this sender's ids and sequence."""

    def __init__(self, system_id: int = 1, component_id: int = 197):
        mav = mavlink_module()
        self._mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True

    def encode(self, pkt: MocapPacket) -> bytes:
        cov = [float("nan")] + [0.0] * 20      # covariance[0] = NaN: unknown
        msg = self._mav.att_pos_mocap_encode(pkt.time_usec, [float(v) for v in pkt.q],
                                             float(pkt.pos[0]), float(pkt.pos[1]), float(pkt.pos[2]),
                                             cov)
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return buf
