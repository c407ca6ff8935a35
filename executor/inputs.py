"""What the executor reads, turned into one tick's input: the one TickInput builder.

`Inputs` keeps the latest good message of each channel the executor subscribes to and when
it arrived; `tick_input(t)` builds the TickInput from them (`build_tick_input`). The process
shell (executor/__main__.py) feeds it the messages LCM delivers, the in-process harness
(tools/harness.py) the same message types made by the driver and mocap cores, so that both
hand the core the same input for the same messages.

Every message is checked by its validator (common/validate.py) first. A bad one is never
acted on: it is dropped as if it had not arrived (state then goes stale and the safety net
holds, then damps), counted per channel, and logged once per channel every few seconds.
An ESTOP that asks to stop stops even when its other fields are bad. A good PLAN is turned
into a Library here, on the receiving thread, not in a tick; the newest one is handed to
every tick.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from dataclasses import dataclass

import numpy as np

from common.errors import LibraryError
from common.frames import Pose, quat_normalize
from common.library import Library
from common.validate import (validate_body_pose, validate_estop, validate_executor_command,
                             validate_joint_state, validate_library, validate_teleop)
from lcmtypes import joint_state_t

from .core import TickInput

log = logging.getLogger("executor")

# A joint that does not answer or is out of motor mode makes the whole JOINT_STATE stale.
STALE_FAULTS = joint_state_t.FAULT_NO_REPLY | joint_state_t.FAULT_DISABLED

VALIDATORS = {
    "JOINT_STATE": validate_joint_state,
    "BODY_POSE": validate_body_pose,
    "TELEOP": validate_teleop,
    "ESTOP": validate_estop,
    "EXECUTOR_COMMAND": validate_executor_command,
    "PLAN": validate_library,
}
CHANNELS = tuple(VALIDATORS)
BAD_LOG_INTERVAL = 5.0           # s between warnings about one channel's bad messages


@dataclass(frozen=True)
class Received:
    msg: object                  # the decoded LCM message
    t: float                     # when it arrived, on the clock of the tick times


def build_tick_input(t: float, joint_state: Received | None = None, body_pose: Received | None = None,
                     teleop: Received | None = None, estop: tuple[bool, str] = (False, ""),
                     request: str | None = None, plan: Library | None = None) -> TickInput:
    """The core's input at time t from the latest JOINT_STATE, BODY_POSE and TELEOP (each
    with its arrival time), the e-stop state, the pending EXECUTOR_COMMAND and the newest
    PLAN (as a Library)."""
    inp = TickInput(t=t, plan=plan)
    if joint_state is not None:
        m = joint_state.msg
        inp.q, inp.qd = np.array(m.q, float), np.array(m.qd, float)
        faulted = any(f & STALE_FAULTS for f in m.fault)
        inp.joint_age = np.inf if faulted else t - joint_state.t
    if body_pose is not None:
        m = body_pose.msg
        try:
            inp.body = Pose(np.array(m.pos, float), quat_normalize(np.array(m.quat, float)))
            inp.pose_valid = bool(m.valid)
        except ValueError:                   # an invalid pose may carry no quaternion
            inp.pose_valid = False
        inp.pose_age = t - body_pose.t
    if teleop is not None:
        m = teleop.msg
        inp.teleop = (float(m.vx), float(m.vy), float(m.yaw_rate))
        inp.teleop_age = t - teleop.t
    inp.estop, inp.estop_reason = estop
    inp.request = request
    return inp


class Inputs:
    """The latest good message per channel, the e-stop latch and the queued commands.

    Thread-safe: LCM handlers call `receive` from the bus thread while the loop calls
    `tick_input`.
    """

    def __init__(self, release_verifier=None):
        # With a shared key (common.auth.Verifier of the ESTOP channel) only a signed, fresh
        # ESTOP release resets the e-stop, as at the driver; a stop is obeyed from anyone.
        self.release_verifier = release_verifier
        self._lock = threading.Lock()
        self._latest: dict[str, Received] = {}
        self._estop = (False, "")
        self._requests: list[str] = []
        self._plan: Library | None = None
        self.received: Counter = Counter()
        self.bad: Counter = Counter()         # per channel
        self.last_bad = ""
        self._bad_logged: dict[str, float] = {}

    @property
    def bad_total(self) -> int:
        return sum(self.bad.values())

    def receive(self, channel: str, msg, t: float) -> str | None:
        """A decoded message on `channel` arrived at t; the reason it was refused, or None."""
        if channel == "PLAN" and msg.plan_id and self._plan is not None and msg.plan_id == self._plan.plan_id:
            with self._lock:                     # the planner sends a plan again until acknowledged
                self.received[channel] += 1
            return None
        why = VALIDATORS[channel](msg, channel)
        plan = None
        if why is None and channel == "PLAN":
            try:
                plan = Library.from_lcm(msg)         # outside the lock: it takes milliseconds
            except (LibraryError, ValueError) as e:
                why = f"{channel} is not a usable library: {e}"
        with self._lock:
            self.received[channel] += 1
            if why is not None:
                self._refuse(channel, why, t)
            if channel == "ESTOP":
                self._on_estop(msg, why, t)
            elif why is None and channel == "EXECUTOR_COMMAND":
                self._requests.append(msg.command)
            elif why is None and channel == "PLAN":
                self._plan = plan
            elif why is None:
                self._latest[channel] = Received(msg, t)
        return why

    def _refuse(self, channel: str, why: str, t: float) -> None:
        self.bad[channel] += 1
        self.last_bad = why
        last = self._bad_logged.get(channel)
        if last is None or t - last >= BAD_LOG_INTERVAL:
            self._bad_logged[channel] = t
            log.warning("%s refused: %s (%d bad on %s so far)", channel, why, self.bad[channel], channel)

    def _on_estop(self, msg, why: str | None, t: float = 0.0) -> None:
        if msg.stop:
            self._estop = (True, (msg.reason or "ESTOP") if why is None else "ESTOP (its reason was refused)")
        elif why is None and self._estop[0]:
            if self.release_verifier is not None:
                refused = self.release_verifier.check(msg)
                if refused is not None:
                    self._refuse("ESTOP", f"ESTOP release refused: {refused}", t)
                    return
                self.release_verifier.accept(msg)
            self._estop = (False, "")
            self._requests.append("reset")

    def tick_input(self, t: float) -> TickInput:
        """The TickInput at t; takes the oldest queued command (one per tick)."""
        with self._lock:
            request = self._requests.pop(0) if self._requests else None
            return build_tick_input(t, self._latest.get("JOINT_STATE"), self._latest.get("BODY_POSE"),
                                    self._latest.get("TELEOP"), self._estop, request, self._plan)

    @property
    def plan(self) -> Library | None:
        """The newest good PLAN received, None before the first."""
        with self._lock:
            return self._plan
