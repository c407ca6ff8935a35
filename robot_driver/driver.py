"""The robot driver's functional core: JOINT_COMMAND in, MIT-mode frames out; replies in,
JOINT_STATE and DRIVER_STATUS out. No sockets and no clocks: every call takes `now`
(monotonic seconds) and, where a wall-clock stamp is compared, `wall_utime`.

What it decides (docs/protocols.md, "Robot driver", says why):

- authentication, when a key is configured (common/auth.py): a JOINT_COMMAND must carry a
  valid MAC and a sequence above the last accepted one, else it is rejected and counted
  (unauthenticated, replayed); an ESTOP stop is honoured from anyone, a release only when
  it is authentic and fresh;
- command validation: every field of every JOINT_COMMAND before it is acted on: finite
  numbers, a known mode, gains non-negative and within the actuator's encoding range,
  utime and seq non-negative, a stamp not older than `max_command_age_s` (nor in the future
  by as much, nor older than the last accepted one); a bad command is counted with its
  reason and otherwise treated as no command (the watchdog runs on);
- the watchdog: no valid command for `command_timeout_s` -> damping, for `limp_timeout_s`
  -> limp; one valid, fresh command resumes control;
- frames per actuator: joint limits (position, velocity, effort) clamped on the joint side,
  then direction and zero offset, then the firmware's value ranges (`pack_command` clamps);
- rounds: every batch of frames to all actuators opens a round; it closes when every live
  actuator has replied, or after `round_timeout_s`, or when the next round opens; each
  closed round yields one JOINT_STATE;
- per-joint faults: no reply within `reply_timeout_s`, position outside the joint limits,
  a reply pinned at the end of its encoding range, not in motor mode.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from common import mit_protocol as mp
from common.auth import Verifier
from common.model import N_JOINTS, load_model
from lcmtypes import driver_status_t, joint_command_t, joint_state_t

FAULT_NO_REPLY = joint_state_t.FAULT_NO_REPLY
FAULT_OUT_OF_RANGE = joint_state_t.FAULT_OUT_OF_RANGE
FAULT_ACTUATOR = joint_state_t.FAULT_ACTUATOR
FAULT_DISABLED = joint_state_t.FAULT_DISABLED

MODES = (joint_command_t.MODE_LIMP, joint_command_t.MODE_PD, joint_command_t.MODE_DAMP)
MODE_NAMES = {joint_command_t.MODE_LIMP: "limp", joint_command_t.MODE_PD: "pd", joint_command_t.MODE_DAMP: "damp"}


@dataclass(frozen=True)
class DriverConfig:
    """Every driver setting and its one default (the command line takes them from here)."""

    rate_hz: float = 200.0             # rounds at least this often (keep-alive for the 50 ms firmware time-out)
    command_timeout_s: float = 0.050   # no valid command for this long -> damping
    limp_timeout_s: float = 1.0        # ... for this long -> limp
    max_command_age_s: float = 0.100   # JOINT_COMMAND.utime older than this (wall clock) -> rejected as late
    damping_kd: float = 0.3            # N m s/rad, for damping (watchdog, shutdown, e-stop)
    reply_timeout_s: float = 0.030     # no reply for this long -> FAULT_NO_REPLY
    round_timeout_s: float | None = None   # default 0.8 / rate_hz
    range_tolerance: float = 0.05      # rad beyond the joint limits before FAULT_OUT_OF_RANGE
    enable_retry_s: float = 0.5        # re-send enter-motor-mode to a silent actuator this often
    disable_after_s: float = 1.0       # silent this long -> assume it left motor mode
    enable_timeout_s: float = 0.050    # start-up: wait this long for each actuator's reply to enter-motor-mode
    shutdown_damp_s: float = 0.3       # on SIGINT/SIGTERM: damping this long before exit motor mode

    def __post_init__(self):
        for name in ("rate_hz", "command_timeout_s", "limp_timeout_s", "max_command_age_s",
                     "reply_timeout_s", "enable_retry_s", "disable_after_s", "enable_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        if self.round_timeout_s is not None and not (math.isfinite(self.round_timeout_s)
                                                     and self.round_timeout_s > 0):
            raise ValueError(f"round_timeout_s must be positive, got {self.round_timeout_s}")
        if not (math.isfinite(self.shutdown_damp_s) and self.shutdown_damp_s >= 0):
            raise ValueError(f"shutdown_damp_s must be >= 0, got {self.shutdown_damp_s}")
        if self.limp_timeout_s < self.command_timeout_s:
            raise ValueError("limp_timeout_s must not be shorter than command_timeout_s")
        if not (math.isfinite(self.damping_kd) and self.damping_kd > 0):
            raise ValueError(f"damping_kd must be > 0, got {self.damping_kd}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def round_s(self) -> float:
        return 0.8 / self.rate_hz if self.round_timeout_s is None else self.round_timeout_s


@dataclass(frozen=True)
class Frame:
    """One CAN frame to send: which bus (name in the actuator table), arbitration id, data."""

    bus: str
    can_id: int
    data: bytes


@dataclass
class Counters:
    frames_sent: int = 0
    frames_received: int = 0
    can_errors: int = 0
    commands_received: int = 0
    commands_rejected: int = 0     # every command not applied (includes the late ones)
    commands_late: int = 0         # of which: too old, or older than the last accepted
    garbage_frames: int = 0
    commands_unauthenticated: int = 0   # of commands_rejected: unsigned or a wrong MAC (key configured)
    commands_replayed: int = 0     # of commands_rejected: sequence not above the last accepted
    releases_rejected: int = 0     # ESTOP releases refused as unauthenticated, replayed or stale
    decode_errors: int = 0         # LCM messages that did not decode (counted by the shell)
    own_frames: int = 0            # command/special frames seen on the bus (our own echo)
    rounds: int = 0
    rounds_timed_out: int = 0
    reject_reasons: dict = field(default_factory=dict)


COMMAND_ARRAYS = ("q_des", "qd_des", "kp", "kd", "tau_ff")
RELEASE_MAX_AGE_S = 1.0    # an authenticated ESTOP release stamped longer ago (or ahead) is refused


def validate_command(cmd, wall_utime: int, max_age_s: float, last_utime: int | None,
                     kp_max=None, kd_max=None) -> str | None:
    """None if the command may be applied, else why not, as "reason: detail" (the reason
    is what DRIVER_STATUS counts by; 'late' for stamps). kp_max/kd_max: per-joint upper
    ends of the actuators' gain ranges (None: not checked)."""
    mode = cmd.mode
    if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or mode not in MODES:
        return f"mode: {mode!r} is not 0 (limp), 1 (PD) or 2 (damp)"
    for name in ("utime", "seq"):
        v = getattr(cmd, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            return f"{name}: {v!r} is not a non-negative integer"
    arrays = {}
    for name in COMMAND_ARRAYS:
        try:
            a = np.asarray(getattr(cmd, name), dtype=float)
        except (TypeError, ValueError):
            return f"type: {name} is not an array of numbers"
        if a.shape != (N_JOINTS,):
            return f"shape: {name} has {a.size} values, expected {N_JOINTS}"
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            return f"non-finite: {name}[{bad[0]}] = {a[bad[0]]}"
        arrays[name] = a
    for name, hi in (("kp", kp_max), ("kd", kd_max)):
        a = arrays[name]
        bad = np.flatnonzero(a < 0)
        if bad.size:
            return f"negative gain: {name}[{bad[0]}] = {a[bad[0]]:g}"
        if hi is not None:
            bad = np.flatnonzero(a > hi)
            if bad.size:
                return (f"gain out of range: {name}[{bad[0]}] = {a[bad[0]]:g} "
                        f"(actuator range up to {hi[bad[0]]:g})")
    age = (wall_utime - cmd.utime) * 1e-6
    if age > max_age_s:
        return f"late: stamped {age * 1e3:.0f} ms ago (bound {max_age_s * 1e3:.0f} ms)"
    if age < -max_age_s:
        return f"late: stamped {-age * 1e3:.0f} ms in the future (clock skew?)"
    if last_utime is not None and cmd.utime < last_utime:
        return "late: older than the last accepted command"
    return None


class Driver:
    """State of the driver between calls; see the module docstring."""

    def __init__(self, table, config: DriverConfig = DriverConfig(), model=None, key: bytes | None = None):
        self.table = table
        # One verifier per channel: each has its own senders and sequence numbers.
        self.command_auth = None if key is None else Verifier(key, "JOINT_COMMAND")
        self.estop_auth = None if key is None else Verifier(key, "ESTOP")
        self.last_release_reject = ""
        self.cfg = config
        self.model = model or load_model()
        self.acts = table.actuators
        self.index = {(a.bus, a.can_id): a.joint for a in self.acts}
        self.can_ids = {(a.bus, a.can_id) for a in self.acts}
        self.c = Counters()
        self.enabled = np.zeros(N_JOINTS, bool)
        self.q = np.zeros(N_JOINTS)
        self.qd = np.zeros(N_JOINTS)
        self.tau = np.zeros(N_JOINTS)
        self.raw_fault = np.zeros(N_JOINTS, np.int32)   # FAULT_ACTUATOR from the last reply
        self.last_reply = np.full(N_JOINTS, -math.inf)
        self.first_sent = np.full(N_JOINTS, math.inf)   # first frame sent (for NO_REPLY before any reply)
        self.enter_sent = np.full(N_JOINTS, -math.inf)
        self.zero_sent = np.full(N_JOINTS, -math.inf)
        self.replied_to_zero = np.zeros(N_JOINTS, bool)
        self.estop = False
        self.estop_reason = ""
        self._cmd = None               # last valid command
        self._cmd_frames = None        # its frames, packed once
        self._cmd_time = -math.inf     # monotonic arrival of the last valid command
        self._cmd_utime = None
        self._hold_until_fresh = False # after an e-stop release: damping until the next valid command
        self.last_reject = ""
        self.kp_max = np.array([a.ranges.kp[1] for a in self.acts], float)
        self.kd_max = np.array([a.ranges.kd[1] for a in self.acts], float)
        self.out_mode = joint_command_t.MODE_LIMP
        self.watchdog = "limp"
        self._round_open = False
        self._round_start = -math.inf
        self._round_expected = np.zeros(N_JOINTS, bool)
        self._round_replied = np.zeros(N_JOINTS, bool)
        self._state_ready = False
        self._state_times = deque()
        self.started = False           # set by the shell after start-up: rounds only then

    # ---- frames --------------------------------------------------------------------------

    def clamp_joint(self, i: int, q: float, qd: float, tau: float) -> tuple:
        m = self.model
        return (min(max(q, m.q_min[i]), m.q_max[i]),
                min(max(qd, -m.velocity[i]), m.velocity[i]),
                min(max(tau, -m.effort[i]), m.effort[i]))

    def command_frame(self, i: int, q: float, qd: float, kp: float, kd: float, tau: float) -> Frame:
        """Joint-side values -> the actuator's frame: joint limits, direction/offset, ranges."""
        a = self.acts[i]
        q, qd, tau = self.clamp_joint(i, q, qd, tau)
        return Frame(a.bus, a.can_id, mp.pack_command(a.to_motor(q), a.direction * qd, kp, kd,
                                                      a.direction * tau, a.ranges))

    def limp_frames(self) -> list:
        # All-zero values (not all-zero bytes): kp = kd = t = 0, the actuator exerts nothing.
        return [Frame(a.bus, a.can_id, mp.pack_command(0, 0, 0, 0, 0, a.ranges)) for a in self.acts]

    def damping_frames(self, kd=None) -> list:
        kd = np.full(N_JOINTS, self.cfg.damping_kd) if kd is None else kd
        return [Frame(a.bus, a.can_id, mp.pack_command(0, 0, 0, float(kd[a.joint]), 0, a.ranges))
                for a in self.acts]

    def frames_for(self, cmd) -> list:
        if cmd.mode == joint_command_t.MODE_LIMP:
            return self.limp_frames()
        if cmd.mode == joint_command_t.MODE_DAMP:
            kd = np.where(np.asarray(cmd.kd) > 0, cmd.kd, self.cfg.damping_kd)
            return self.damping_frames(kd)
        return [self.command_frame(i, cmd.q_des[i], cmd.qd_des[i], cmd.kp[i], cmd.kd[i], cmd.tau_ff[i])
                for i in range(N_JOINTS)]

    def special_frames(self, data: bytes, joints=None) -> list:
        joints = range(N_JOINTS) if joints is None else joints
        return [Frame(self.acts[i].bus, self.acts[i].can_id, data) for i in joints]

    def enter_frames(self, now: float, joints=None) -> list:
        joints = list(range(N_JOINTS) if joints is None else joints)
        for i in joints:
            self.enter_sent[i] = now
            self.first_sent[i] = min(self.first_sent[i], now)
        return self.special_frames(mp.ENTER_MOTOR_MODE, joints)

    def zero_frames(self, now: float, joints=None) -> list:
        joints = list(range(N_JOINTS) if joints is None else joints)
        for i in joints:
            self.zero_sent[i] = now
            self.replied_to_zero[i] = False
        return self.special_frames(mp.SET_ZERO, joints)

    def exit_frames(self) -> list:
        return self.special_frames(mp.EXIT_MOTOR_MODE)

    # ---- watchdog and rounds -------------------------------------------------------------

    def _update_watchdog(self, now: float) -> None:
        age = now - self._cmd_time
        if age > self.cfg.limp_timeout_s:
            self.watchdog, self.out_mode = "limp", joint_command_t.MODE_LIMP
        elif self.estop or self._hold_until_fresh or age > self.cfg.command_timeout_s:
            self.watchdog, self.out_mode = "damping", joint_command_t.MODE_DAMP
        else:
            self.watchdog, self.out_mode = "ok", self._cmd.mode

    def _current_frames(self) -> list:
        if self.watchdog == "limp":
            return self.limp_frames()
        if self.watchdog == "damping":
            return self.damping_frames()
        return self._cmd_frames

    def _open_round(self, now: float, frames: list) -> list:
        if self._round_open:
            self._close_round(timed_out=True)
        # Wait for the actuators that answered the last round (or lately): a silent one is
        # flagged, not waited for, so one dead actuator does not delay every JOINT_STATE.
        self._round_expected = self.enabled & ((self.last_reply >= self._round_start)
                                               | (now - self.last_reply <= self.cfg.reply_timeout_s))
        self._round_open = True
        self._round_start = now
        self._round_replied[:] = False
        for i in range(N_JOINTS):
            self.first_sent[i] = min(self.first_sent[i], now)
        return frames

    def _close_round(self, timed_out: bool) -> None:
        self._round_open = False
        self._state_ready = True
        self.c.rounds += 1
        self.c.rounds_timed_out += int(timed_out)

    def _round_complete(self) -> bool:
        exp = self._round_expected
        return bool(exp.any()) and bool(np.all(self._round_replied[exp]))

    def next_event(self, now: float) -> float:
        """Monotonic time of the next thing `tick` has to do (the shell sleeps until then)."""
        t = self._round_start + self.cfg.period_s
        if self._round_open:
            t = min(t, self._round_start + self.cfg.round_s)
        if self.watchdog == "ok":
            t = min(t, self._cmd_time + self.cfg.command_timeout_s)
        elif self.watchdog == "damping" and not self.estop:
            t = min(t, self._cmd_time + self.cfg.limp_timeout_s)
        return t

    # ---- inputs --------------------------------------------------------------------------

    def on_command(self, cmd, now: float, wall_utime: int) -> list:
        """A JOINT_COMMAND arrived: the frames to send now (a new round), [] if none. A
        rejected command is counted and changes nothing else: as if it had not come."""
        self.c.commands_received += 1
        if self.estop:
            why = "e-stop: active"
        else:
            why = None if self.command_auth is None else self.command_auth.check(cmd)
            why = why or validate_command(cmd, wall_utime, self.cfg.max_command_age_s, self._cmd_utime,
                                          self.kp_max, self.kd_max)
        if why is not None:
            self.c.commands_rejected += 1
            key = why.split(":")[0]
            if key == "late":
                self.c.commands_late += 1
            elif key == "unauthenticated":
                self.c.commands_unauthenticated += 1
            elif key == "replayed":
                self.c.commands_replayed += 1
            self.c.reject_reasons[key] = self.c.reject_reasons.get(key, 0) + 1
            self.last_reject = why
            return []
        if self.command_auth is not None:
            self.command_auth.accept(cmd)
        self._cmd = cmd
        self._cmd_frames = self.frames_for(cmd)
        self._cmd_time = now
        self._cmd_utime = cmd.utime
        self._hold_until_fresh = False
        self._update_watchdog(now)
        if not self.started:
            return []
        return self._open_round(now, self._current_frames())

    def on_estop(self, stop: bool, reason: str, now: float, msg=None, wall_utime: int | None = None) -> list:
        """ESTOP: damping, latched until an ESTOP with stop false; commands are rejected meanwhile.
        With a key, a release must be authentic (msg: the estop_t, with its MAC) and stamped
        within RELEASE_MAX_AGE_S of wall_utime; a stop never needs anything."""
        changed = bool(stop) != self.estop
        if not changed:
            if stop:
                self.estop_reason = reason
            return []
        if not stop and self.estop_auth is not None:
            why = self.release_refusal(msg, wall_utime)
            if why is not None:
                self.c.releases_rejected += 1
                self.last_release_reject = why
                return []
        if msg is not None and self.estop_auth is not None and self.estop_auth.check(msg) is None:
            self.estop_auth.accept(msg)
        self.estop, self.estop_reason = bool(stop), reason
        if not stop:
            self._hold_until_fresh = True   # control resumes with the next fresh command, not the held one
        self._update_watchdog(now)
        return self._open_round(now, self._current_frames()) if self.started else []

    def release_refusal(self, msg, wall_utime: int | None) -> str | None:
        """Why an ESTOP release may not be obeyed under a key, or None."""
        if msg is None:
            return "unauthenticated: no message to check"
        why = self.estop_auth.check(msg)
        if why is None and wall_utime is not None and abs(wall_utime - msg.utime) * 1e-6 > RELEASE_MAX_AGE_S:
            why = f"late: release stamped {(wall_utime - msg.utime) * 1e-3:.0f} ms from now"
        return why

    def tick(self, now: float) -> list:
        """Time passes: watchdog transitions, keep-alive rounds, round time-outs, enable retries."""
        frames = []
        before = self.watchdog
        self._update_watchdog(now)
        if self._round_open and now - self._round_start >= self.cfg.round_s - 1e-9:
            self._close_round(timed_out=True)
        silent = now - self.last_reply > self.cfg.disable_after_s
        lost = self.enabled & silent & (now - self.first_sent > self.cfg.disable_after_s)
        self.enabled[lost] = False
        if not self.started:
            return frames
        if self.watchdog != before or now - self._round_start >= self.cfg.period_s - 1e-9:
            frames += self._open_round(now, self._current_frames())
        retry = [i for i in range(N_JOINTS)
                 if not self.enabled[i] and now - self.enter_sent[i] >= self.cfg.enable_retry_s]
        if retry:
            frames += self.enter_frames(now, retry)
        return frames

    def on_frame(self, bus: str, arbitration_id: int, data: bytes, now: float,
                 is_error: bool = False, is_remote: bool = False, is_extended: bool = False) -> None:
        """A frame received on `bus`. Replies update the joints; anything else is counted."""
        self.c.frames_received += 1
        if is_error:
            self.c.can_errors += 1
            return
        data = bytes(data)
        if not is_extended and not is_remote and (bus, arbitration_id) in self.can_ids and \
                len(data) == mp.COMMAND_LEN:
            self.c.own_frames += 1     # a command or special frame: ours, echoed by the bus
            return
        if is_extended or is_remote or arbitration_id != mp.HOST_ID or len(data) != mp.REPLY_LEN:
            self.c.garbage_frames += 1
            return
        i = self.index.get((bus, data[0]))
        if i is None:
            self.c.garbage_frames += 1
            return
        a = self.acts[i]
        _, p, v, t = mp.unpack_reply(data, a.ranges)
        self.raw_fault[i] = FAULT_ACTUATOR if mp.reply_pinned(data) else 0
        self.q[i] = a.from_motor(p)
        self.qd[i] = a.direction * v
        self.tau[i] = a.direction * t
        self.last_reply[i] = now
        if not self.enabled[i] and now - self.enter_sent[i] <= self.cfg.enable_retry_s:
            self.enabled[i] = True
        if now - self.zero_sent[i] <= self.cfg.enable_retry_s:
            self.replied_to_zero[i] = True
        if self._round_open:
            self._round_replied[i] = True
            if self._round_complete():
                self._close_round(timed_out=False)

    def on_can_error(self, n: int = 1, garbage: bool = False) -> None:
        """A send that failed (full queue, bus down) or a receive error; garbage: undecodable data."""
        self.c.can_errors += n
        if garbage:
            self.c.garbage_frames += n

    def on_sent(self, n: int = 1) -> None:
        self.c.frames_sent += n

    # ---- outputs -------------------------------------------------------------------------

    def faults(self, now: float) -> np.ndarray:
        f = self.raw_fault.copy()
        never = ~np.isfinite(self.last_reply)
        silent = np.where(never, now - self.first_sent > self.cfg.reply_timeout_s,
                          now - self.last_reply > self.cfg.reply_timeout_s)
        f[silent] |= FAULT_NO_REPLY
        f[~self.enabled] |= FAULT_DISABLED
        m = self.model
        tol = self.cfg.range_tolerance
        out = ~never & ((self.q < m.q_min - tol) | (self.q > m.q_max + tol))
        f[out] |= FAULT_OUT_OF_RANGE
        return f.astype(np.int32)

    def take_state(self, now: float, wall_utime: int):
        """The JOINT_STATE of a round that just closed, or None."""
        if not self._state_ready:
            return None
        self._state_ready = False
        self._state_times.append(now)
        while self._state_times and now - self._state_times[0] > 1.0:
            self._state_times.popleft()
        msg = joint_state_t()
        msg.utime = wall_utime
        msg.q = self.q.tolist()
        msg.qd = self.qd.tolist()
        msg.tau = self.tau.tolist()
        msg.fault = [int(x) for x in self.faults(now)]
        return msg

    def state_rate(self, now: float) -> float:
        return float(sum(1 for t in self._state_times if now - t <= 1.0))

    def status(self, now: float, wall_utime: int):
        msg = driver_status_t()
        msg.utime = wall_utime
        msg.mode = int(self.out_mode)
        msg.watchdog = self.watchdog
        msg.enabled = [bool(x) for x in self.enabled]
        msg.fault = [int(x) for x in self.faults(now)]
        c = self.c
        msg.frames_sent, msg.frames_received, msg.can_errors = c.frames_sent, c.frames_received, c.can_errors
        msg.commands_received, msg.commands_rejected = c.commands_received, c.commands_rejected
        msg.commands_late, msg.garbage_frames = c.commands_late, c.garbage_frames
        msg.last_rejected = self.last_reject
        msg.auth_required = self.command_auth is not None
        msg.commands_unauthenticated, msg.commands_replayed = c.commands_unauthenticated, c.commands_replayed
        msg.releases_rejected, msg.decode_errors = c.releases_rejected, c.decode_errors
        msg.rate_hz = self.state_rate(now)
        return msg


def describe_faults(fault: int) -> str:
    names = [(FAULT_NO_REPLY, "no-reply"), (FAULT_OUT_OF_RANGE, "out-of-range"),
             (FAULT_ACTUATOR, "actuator"), (FAULT_DISABLED, "disabled")]
    return ",".join(n for bit, n in names if fault & bit) or "ok"
