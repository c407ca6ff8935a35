"""Emulated MIT-mode actuator firmware: CAN frames in, replies out, PD torque per tick.

Pure and socket-free: `ActuatorBank.handle_frame(bus, arb_id, data, t, q, qd)` takes one
received frame (as bytes) and returns the reply bytes (or None); `ActuatorBank.update(t, q,
qd)` runs the onboard PD of all 12 actuators once (every `pd_period` of sim time, 500 Hz)
and returns the joint torques. Packing and unpacking is common.mit_protocol's, the value
ranges, CAN ids, direction and zero offset the actuator table's (config/actuators.toml).

Firmware behaviour emulated (docs/sim.md):
- rest mode at power-up: no torque; FF..FC enters motor mode with zero gains and set-points,
  FF..FD leaves it, FF..FE makes the current position the new zero (zero_offset := q);
- a command frame sets p_des, v_des, kp, kd, t_ff (in motor coordinates);
  tau_motor = kp (p_des - p) + kd (v_des - v) + t_ff, clamped to the joint's peak torque,
  joint torque = direction * tau_motor;
- every frame addressed to an actuator is answered with (id, p, v, torque), to host id 0;
- the firmware's CAN time-out: no command frame for timeout of sim time -> gains and
  torque zero (limp) until the next command frame;
- faults: each frame on the bus (in or out) lost with probability `can_drop`; dead
  actuators neither hear nor reply (so they go limp by their own time-out).
Malformed frames (wrong length, remote, error or extended-id frames) are counted and
ignored; frames for ids not in the table are counted and ignored; frames to the host id 0
(replies, including this simulator's own replies heard back on a multicast bus) are ignored.
"""

from __future__ import annotations

import copy
from collections import Counter
from dataclasses import dataclass

import numpy as np

from common import mit_protocol as mit
from common.config import ActuatorTable
from common.mit_protocol import COMMAND_LEN, HOST_ID, SPECIAL_FRAMES, ProtocolError


@dataclass
class ActuatorFaults:
    can_drop: float = 0.0
    dead: tuple = ()          # joint indices
    dead_after: float = 0.0   # sim time from which the dead actuators are dead


class ActuatorBank:
    """The 12 actuators' firmware state; vectorised PD over all of them."""

    def __init__(self, table: ActuatorTable, effort, timeout_s: float | None = None,
                 faults: ActuatorFaults | None = None, rng: np.random.Generator | None = None):
        self.table = table
        self.n = len(table.actuators)
        self.timeout = float(table.timeout_ms) / 1000.0 if timeout_s is None else float(timeout_s)
        self.faults = faults or ActuatorFaults()
        self.rng = rng or np.random.default_rng(0)
        self.effort = np.asarray(effort, float).copy()
        self.direction = np.array([a.direction for a in table.actuators], float)
        self.zero_offset = np.array([a.zero_offset for a in table.actuators], float)
        self.ranges = [a.ranges for a in table.actuators]
        self.index = {(a.bus, a.can_id): a.joint for a in table.actuators}
        self.motor_mode = np.zeros(self.n, dtype=bool)
        self.p_des = np.zeros(self.n)
        self.v_des = np.zeros(self.n)
        self.kp = np.zeros(self.n)
        self.kd = np.zeros(self.n)
        self.t_ff = np.zeros(self.n)
        self.last_command = np.full(self.n, -np.inf)   # sim time of the last command frame
        self.timed_out = np.zeros(self.n, dtype=bool)
        self.tau = np.zeros(self.n)                     # joint torque of the last PD tick
        self.counters: Counter = Counter()
        self._dead = np.zeros(self.n, dtype=bool)
        self._dead[list(self.faults.dead)] = True
        self._any_dead = bool(self._dead.any())
        self._neg_effort = -self.effort
        self._can_ids = [a.can_id for a in table.actuators]
        for cid in self._can_ids:
            if not 0 < cid < 256:
                raise ProtocolError(f"actuator id {cid} does not fit in byte 0")
        # PD tick state: the oldest command time (NaN: recompute), the active mask as 0/1.
        self._oldest_command = -np.inf
        self._oldest_dirty = False
        self._active = np.zeros(self.n)
        self._active_dirty = True
        self._tmp = np.zeros(self.n)

    # -- save and restore ------------------------------------------------------------

    def snapshot(self) -> dict:
        """The firmware's whole state (set-points, gains, modes, zero offsets, time-outs,
        counters, the fault RNG) as a copy, for `restore`; the table is shared, not copied."""
        return copy.deepcopy(self.__dict__, {id(self.table): self.table})

    def restore(self, snap: dict):
        """Back to the state `snapshot` took (the snapshot stays usable again)."""
        self.__dict__.update(copy.deepcopy(snap, {id(snap["table"]): snap["table"]}))

    # -- helpers -------------------------------------------------------------------

    def is_dead(self, joint: int, t: float) -> bool:
        return bool(self._dead[joint]) and t >= self.faults.dead_after

    def _lost(self) -> bool:
        p = self.faults.can_drop
        return p > 0.0 and self.rng.random() < p

    # -- frames --------------------------------------------------------------------

    def handle_frame(self, bus: str, arb_id: int, data: bytes, t: float, q, qd,
                     is_extended: bool = False, is_remote: bool = False,
                     is_error: bool = False) -> bytes | None:
        """Process one received frame at sim time t; the reply's data bytes, or None.

        The per-frame path (1200 frames a second of sim time): the frame is (un)packed by
        common.mit_protocol, the one protocol module the driver uses too."""
        c = self.counters
        c["frames"] += 1
        if is_error or is_remote or is_extended:
            c["malformed"] += 1
            return None
        if arb_id == HOST_ID:
            c["host_frames"] += 1
            return None
        j = self.index.get((bus, arb_id))
        if j is None:
            c["unknown_id"] += 1
            return None
        if self.faults.can_drop > 0.0 and self._lost():
            c["dropped_in"] += 1
            return None
        if self._any_dead and self.is_dead(j, t):
            c["dead"] += 1
            return None
        if type(data) is not bytes:
            data = bytes(data)
        kind = SPECIAL_FRAMES.get(data)
        if kind is None:
            if len(data) != COMMAND_LEN:
                c["malformed"] += 1
                return None
            (self.p_des[j], self.v_des[j], self.kp[j], self.kd[j],
             self.t_ff[j]) = mit.unpack_command(data, self.ranges[j])
            self.last_command[j] = t
            self._oldest_dirty = True
            if self.timed_out[j]:
                self.timed_out[j] = False
                self._active_dirty = True
            c["commands"] += 1
        elif kind == "enter":
            self.motor_mode[j] = True
            self._zero_command(j)
            self._active_dirty = True
            c["enter"] += 1
        elif kind == "exit":
            self.motor_mode[j] = False
            self._zero_command(j)
            self._active_dirty = True
            c["exit"] += 1
        else:
            self.zero_offset[j] = float(q[j])
            c["zero"] += 1
        if self.faults.can_drop > 0.0 and self._lost():
            c["dropped_out"] += 1
            return None
        c["replies"] += 1
        return self.reply(j, q, qd)

    def reply(self, j: int, q, qd) -> bytes:
        """(id, p, v, torque) of joint j as the firmware packs it (common.mit_protocol)."""
        d = float(self.direction[j])
        return mit.pack_reply(self._can_ids[j], d * (float(q[j]) - float(self.zero_offset[j])),
                              d * float(qd[j]), d * float(self.tau[j]), self.ranges[j])

    def _zero_command(self, j):
        self.p_des[j] = self.v_des[j] = self.kp[j] = self.kd[j] = self.t_ff[j] = 0.0

    # -- onboard PD ----------------------------------------------------------------

    def update(self, t: float, q, qd) -> np.ndarray:
        """One PD tick of every actuator at sim time t; returns the joint torques (a new
        array). Time-outs are looked at only when the oldest command is older than the
        time-out; the active mask is kept until a frame or a time-out changes it."""
        if self._oldest_dirty:
            self._oldest_command = float(self.last_command.min())
            self._oldest_dirty = False
        if t - self._oldest_command > self.timeout:
            stale = (t - self.last_command) > self.timeout
            if (stale & ~self.timed_out).any():
                newly = stale & ~self.timed_out & self.motor_mode & np.isfinite(self.last_command)
                self.counters["timeouts"] += int(newly.sum())
                self.timed_out |= stale
                self._active_dirty = True
        if self._active_dirty:
            self._active[:] = self.motor_mode & ~self.timed_out
            self._active_dirty = False
        active = self._active
        if self._any_dead and t >= self.faults.dead_after:
            active = active * ~self._dead
        d = self.direction
        # kp (p_des - d (q - z)) + kd (v_des - d qd) + t_ff, in motor coordinates.
        tau_m = np.subtract(q, self.zero_offset)
        tau_m *= d
        np.subtract(self.p_des, tau_m, out=tau_m)
        tau_m *= self.kp
        tmp = np.multiply(d, qd, out=self._tmp)
        np.subtract(self.v_des, tmp, out=tmp)
        tmp *= self.kd
        tau_m += tmp
        tau_m += self.t_ff
        np.maximum(tau_m, self._neg_effort, out=tau_m)
        np.minimum(tau_m, self.effort, out=tau_m)
        tau_m *= active
        tau_m *= d
        self.tau = tau_m
        return tau_m
