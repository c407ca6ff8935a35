"""Read an LCM log of a run (lcm-logger's file) and summarise the walk in it.

Used by the demo, the full-stack tests and anyone looking at a recording: the body and
foot traces come from SIM_STATE (ground truth, simulator runs only) or else BODY_POSE, the
executor's timing from its last EXECUTOR_STATUS.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

import lcmtypes
from common.frames import tilt_of
from common.status import TILT_REASON

TYPES = {
    "SIM_STATE": lcmtypes.sim_state_t, "BODY_POSE": lcmtypes.body_pose_t,
    "JOINT_STATE": lcmtypes.joint_state_t, "JOINT_COMMAND": lcmtypes.joint_command_t,
    "EXECUTOR_STATUS": lcmtypes.executor_status_t, "DRIVER_STATUS": lcmtypes.driver_status_t,
    "MOCAP_STATUS": lcmtypes.mocap_status_t, "TELEOP": lcmtypes.teleop_t, "ESTOP": lcmtypes.estop_t,
    "EXECUTOR_TICK": lcmtypes.executor_tick_t, "EXECUTOR_COMMAND": lcmtypes.executor_command_t,
    "PLAN": lcmtypes.library_t, "GOAL": lcmtypes.goal_t, "PLANNER_STATUS": lcmtypes.planner_status_t,
}


def read_log(path, channels=None) -> dict:
    """{channel: [(utime of the log event, decoded message), ...]} for the known channels."""
    import lcm
    out = defaultdict(list)
    log = lcm.EventLog(str(path), "r")
    try:
        for ev in log:
            if channels is not None and ev.channel not in channels:
                continue
            t = TYPES.get(ev.channel)
            if t is None:
                continue
            try:
                out[ev.channel].append((ev.timestamp, t.decode(ev.data)))
            except ValueError:
                pass
    finally:
        log.close()
    return dict(out)


@dataclass
class WalkSummary:
    duration: float
    walk_time: float
    distance: float
    speed: float
    max_tilt: float
    min_height: float
    fell: bool
    modes: dict
    timing: dict = field(default_factory=dict)
    body: np.ndarray = field(default=None, repr=False)     # (n, 3)
    feet: np.ndarray = field(default=None, repr=False)     # (n, 4, 3)
    step_feet: np.ndarray = field(default=None, repr=False)  # (k, 4, 3): all four feet down
    transitions: list = field(default_factory=list)  # (s from the log's start, mode, reason)


def summarise(events: dict, terrain=None, walk_mode: int = 2) -> WalkSummary:
    sim = events.get("SIM_STATE", [])
    status = events.get("EXECUTOR_STATUS", [])
    if sim:
        t = np.array([e[0] for e in sim]) * 1e-6
        body = np.array([m.pos for _, m in sim])
        feet = np.array([m.foot_pos for _, m in sim])
        tilt = np.array([tilt_of(m.quat) for _, m in sim])
        contact = np.array([m.contact for _, m in sim])
    else:
        poses = events.get("BODY_POSE", [])
        t = np.array([e[0] for e in poses]) * 1e-6
        body = np.array([m.pos for _, m in poses]).reshape(-1, 3)
        feet = np.zeros((len(poses), 4, 3))
        tilt = np.array([tilt_of(m.quat) for _, m in poses])
        contact = np.ones((len(poses), 4), bool)
    modes = defaultdict(float)
    transitions, last = [], None
    for ts, m in status:
        if (m.mode_name, m.reason) != last:
            transitions.append((round((ts - status[0][0]) * 1e-6, 2), m.mode_name, m.reason))
            last = (m.mode_name, m.reason)
    walk_t = np.array([e[0] * 1e-6 for e in status if e[1].mode == walk_mode])
    for (ta, a), (tb, _) in zip(status, status[1:]):
        modes[a.mode_name] += (tb - ta) * 1e-6
    if len(walk_t):
        sel = (t >= walk_t.min()) & (t <= walk_t.max())
    else:
        sel = np.zeros(len(t), bool)
    height = body[:, 2] - (terrain.height(body[:, 0], body[:, 1]) if terrain is not None else 0.0)
    distance = float(body[sel][-1, 0] - body[sel][0, 0]) if sel.any() else 0.0
    walk_time = float(walk_t.max() - walk_t.min()) if len(walk_t) else 0.0
    timing = {}
    if status:
        s = status[-1][1]
        timing = dict(ticks=s.ticks, late_ticks=s.late_ticks, period_mean_ms=s.period_mean_ms,
                      period_p99_ms=s.period_p99_ms, period_err_p50_ms=s.period_err_p50_ms,
                      period_err_p99_ms=s.period_err_p99_ms, period_err_max_ms=s.period_err_max_ms,
                      compute_p50_ms=s.compute_p50_ms, compute_p99_ms=s.compute_p99_ms,
                      compute_max_ms=s.compute_max_ms)
    # Stances with all four feet down, once per step (the paper's crosses in Fig. 7).
    down = contact.all(axis=1) if len(contact) else np.zeros(0, bool)
    starts = np.flatnonzero(down[1:] & ~down[:-1]) + 1 if len(down) > 1 else np.zeros(0, int)
    # A fall that the executor caught (a tilt e-stop) ends the walk before the tilt shows in
    # the walking window: it counts too.
    tilt_estop = any(mode == "estop" and reason.startswith(TILT_REASON) for _, mode, reason in transitions)
    fell = bool(sel.any() and (np.max(tilt[sel]) > 0.5 or np.min(height[sel]) < 0.06)) or tilt_estop
    return WalkSummary(
        duration=float(t[-1] - t[0]) if len(t) else 0.0, walk_time=walk_time, distance=distance,
        speed=distance / walk_time if walk_time > 0 else 0.0,
        max_tilt=float(np.max(tilt[sel])) if sel.any() else 0.0,
        min_height=float(np.min(height[sel])) if sel.any() else 0.0, fell=fell, modes=dict(modes),
        timing=timing, body=body, feet=feet, step_feet=feet[starts] if len(feet) else feet,
        transitions=transitions)
