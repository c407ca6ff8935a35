"""Safety, as its own small layer around the controller (after Cheetah-Software).

pre_check: decides, before the controller runs, whether it may run at all: e-stop, stale
state (hold, then damp), tilt beyond the limit (e-stop). post_check: looks at what the
controller produced: non-finite values become damping, set-points are clamped into the
joint limits, gains into their bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from common.frames import quat_to_rpy
from common.model import load_model
from common.status import TILT_REASON
from lcmtypes import joint_command_t


@dataclass(frozen=True)
class SafetyConfig:
    stale_after: float = 0.050      # BODY_POSE or JOINT_STATE older than this: hold
    damp_after: float = 0.300       # ... stale this long: damp
    max_tilt: float = 0.5           # roll or pitch beyond this: e-stop
    # Walking, the bound is measured from the body the gait plans (it pitches with steep
    # steps), whose roll and pitch count up to this much.
    max_tilt_ref: float = 0.45
    # A rise from a tilted rest (damping sat the robot down beyond max_tilt) may go on while
    # the tilt stays within this of the least tilt seen since the rise began.
    rise_tilt_margin: float = 0.1
    rise_tilt_max: float = 1.0      # ... and began within this (measured sittings: 0.2-0.9 rad)
    limit_margin: float = 0.01      # keep set-points this far inside the joint limits, rad
    max_kp: float = 50.0
    max_kd: float = 2.0
    damp_kd: float = 0.3


@dataclass
class Verdict:
    action: str          # "run", "stale" (hold, then damp: stale_action), "estop"
    reason: str = ""


def pre_check(cfg: SafetyConfig, joint_age: float, pose_age: float, pose_valid: bool,
              quat, estop: bool, estop_reason: str = "", tilt_limit: float | None = None,
              tilt_ref: tuple[float, float] | None = None) -> Verdict:
    """tilt_limit: the bound on roll and pitch this tick (default cfg.max_tilt; inf: none,
    when the robot is not holding itself up). tilt_ref: the (roll, pitch) the bound is
    measured from (the planned body's, each clipped to cfg.max_tilt_ref; default level)."""
    if estop:
        return Verdict("estop", estop_reason or "e-stop")
    limit = cfg.max_tilt if tilt_limit is None else tilt_limit
    if quat is not None and pose_valid and pose_age <= cfg.stale_after:
        roll, pitch, _ = quat_to_rpy(quat)
        r0 = p0 = 0.0
        if tilt_ref is not None and not all(math.isfinite(a) for a in tilt_ref):
            tilt_ref = None              # a planned body that is not finite: measured from level
        if tilt_ref is not None:
            cap = cfg.max_tilt_ref
            r0, p0 = min(max(tilt_ref[0], -cap), cap), min(max(tilt_ref[1], -cap), cap)
        if abs(roll - r0) > limit or abs(pitch - p0) > limit:
            planned = f" from the planned {r0:.2f}, {p0:.2f}" if tilt_ref is not None else ""
            return Verdict("estop", f"{TILT_REASON}: roll {roll:.2f}, pitch {pitch:.2f} rad beyond {limit:.2f}{planned}")
    stale = []
    if joint_age > cfg.stale_after:
        stale.append(f"JOINT_STATE {joint_age * 1e3:.0f} ms old")
    if pose_age > cfg.stale_after or not pose_valid:
        stale.append(f"BODY_POSE {'invalid' if not pose_valid else f'{pose_age * 1e3:.0f} ms old'}")
    if stale:
        return Verdict("stale", ", ".join(stale))
    return Verdict("run")


def stale_action(cfg: SafetyConfig, stale_for: float) -> str:
    """Hold the last set-points while state has been stale briefly; damp after damp_after."""
    return "damp" if stale_for > cfg.damp_after else "hold"


@dataclass
class JointCommand:
    mode: int
    q_des: np.ndarray
    qd_des: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray

    @staticmethod
    def zero() -> "JointCommand":
        """Every tick starts from this: limp, all zero; a confused controller replays nothing."""
        z = np.zeros(12)
        return JointCommand(joint_command_t.MODE_LIMP, z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def to_lcm(self, utime: int, seq: int):
        """The JOINT_COMMAND message (lcmtypes.joint_command_t) of this command."""
        from lcmtypes import joint_command_t
        m = joint_command_t()
        m.utime, m.seq, m.mode = int(utime), int(seq), int(self.mode)
        m.q_des, m.qd_des = self.q_des.tolist(), self.qd_des.tolist()
        m.kp, m.kd, m.tau_ff = self.kp.tolist(), self.kd.tolist(), self.tau_ff.tolist()
        return m

    @staticmethod
    def damping(kd: float) -> "JointCommand":
        c = JointCommand.zero()
        c.mode = joint_command_t.MODE_DAMP
        c.kd[:] = kd
        return c


@lru_cache(maxsize=8)
def _bounds(cfg: SafetyConfig) -> tuple:
    """post_check's bounds of (q_des, kp, kd, tau_ff) end to end, per config, computed once."""
    m = load_model()
    lo = np.concatenate([m.q_min + cfg.limit_margin, np.zeros(12), np.zeros(12), -m.effort])
    hi = np.concatenate([m.q_max - cfg.limit_margin, np.full(12, cfg.max_kp), np.full(12, cfg.max_kd), m.effort])
    lo.flags.writeable = hi.flags.writeable = False
    return lo, hi


def post_check(cfg: SafetyConfig, cmd: JointCommand) -> tuple[JointCommand, str]:
    """The command made safe to send, and a note when something was changed."""
    # The four clamped arrays end to end: one clamp instead of four (this runs every tick).
    v = np.concatenate((cmd.q_des, cmd.kp, cmd.kd, cmd.tau_ff, cmd.qd_des))
    if not np.isfinite(v).all():
        return JointCommand.damping(cfg.damp_kd), "non-finite command replaced by damping"
    if cmd.mode != joint_command_t.MODE_PD:
        return cmd, ""
    lo, hi = _bounds(cfg)
    # np.clip's values on finite numbers (at most a zero's sign differs), at a fraction of
    # its cost on small arrays.
    c = np.minimum(np.maximum(v[:48], lo), hi)
    note = "set-points clamped to joint limits" if (c[:12] != v[:12]).any() else ""
    cmd.q_des, cmd.kp, cmd.kd, cmd.tau_ff = c[:12], c[12:24], c[24:36], c[36:]
    return cmd, note
