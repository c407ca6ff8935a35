"""Segmentation of recorded walks into footsteps (paper, sections III and IV).

A recording is a sequence of executor ticks, each with what a real robot has at that tick:
the measured joints (JOINT_STATE), the measured body pose (BODY_POSE), the commanded
set-points (JOINT_COMMAND) and the executor's annotation (EXECUTOR_TICK: mode, footsteps
completed, the stance configuration). `segment` cuts it as section IV says: a step starts
whenever all four feet are on the ground; its start state is the body pose, the joints and
the four feet in terrain coordinates (FK of the measured joints through the measured body
pose) at the last tick before lift-off; its action is the sequence of joint set-points from
lift-off until all four feet are back on the ground (and `settle` longer, for the feet
to be down in fact, not only in the command), one per tick (100 Hz). A step is
dropped, with its reason in the report, when the executor was not walking in it or when
its state was stale (a gap longer than `max_gap` in BODY_POSE, JOINT_STATE or the ticks).

`read_samples` builds the samples from an lcm-logger file with lcm.EventLog; it reads only
channels a real robot has, never SIM_STATE. `segment_log` does both. docs/formats.md says
how the boundaries are placed and why the action holds the set-points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import TrajlibError
from common.frames import Pose, quat_normalize
from common.kinematics import feet_world
from common.library import Library, Step
from lcmtypes import executor_status_t

log = logging.getLogger(__name__)

MODE_WALK = executor_status_t.MODE_WALK
#: Longest tolerated silence of BODY_POSE, JOINT_STATE or the ticks inside a step, s.
MAX_GAP = 0.05
#: How long an action goes on after the annotation says all four feet are down, s: the
#: measured swing foot reaches the ground up to 5 ticks after its set-point does (the
#: crawl's own settle is 0.1 s too).
SETTLE = 0.1
#: The channels a recording needs, and what each gives a sample.
CHANNELS = {
    "EXECUTOR_TICK": "the stance annotation (mode, step, stance) of every executor tick",
    "JOINT_STATE": "the measured joint angles",
    "BODY_POSE": "the measured body pose",
    "JOINT_COMMAND": "the commanded joint set-points",
}


class SegmentError(TrajlibError):
    """A recording that cannot be segmented: unreadable, or without a channel it needs."""


@dataclass
class Sample:
    """One executor tick of a recording: what the robot measured, commanded and said.

    t          seconds (any clock common to the samples; the log reader uses the tick's utime)
    q          (12,) measured joint angles (JOINT_STATE), joint order of common.model
    body_pos   (3,) measured body position, world (terrain) frame (BODY_POSE)
    body_quat  (4,) measured body orientation (w, x, y, z)
    stance     (4,) bool, the executor's stance configuration: True = foot meant to be down
    mode       the executor's mode (executor_status_t.MODE_*); steps count only in MODE_WALK
    step       footsteps the executor had completed at this tick
    q_des      (12,) the joint set-points commanded at this tick (JOINT_COMMAND)
    joint_age  s since the JOINT_STATE in `q` arrived (0 when unknown)
    pose_age   s since the BODY_POSE in `body_*` arrived (0 when unknown)
    pose_valid the mocap bridge's valid flag of that BODY_POSE

    The in-process harness fills one per tick from its TickInput (q, body, joint_age,
    pose_age, pose_valid) and TickOutput (stance, mode, step, command.q_des).
    """

    t: float
    q: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray
    stance: np.ndarray
    mode: int
    step: int
    q_des: np.ndarray
    joint_age: float = 0.0
    pose_age: float = 0.0
    pose_valid: bool = True

    def __post_init__(self):
        self.q = np.asarray(self.q, float).reshape(12)
        self.body_pos = np.asarray(self.body_pos, float).reshape(3)
        self.body_quat = np.asarray(self.body_quat, float).reshape(4)
        self.stance = np.asarray(self.stance, bool).reshape(4)
        self.q_des = np.asarray(self.q_des, float).reshape(12)

    @property
    def all_down(self) -> bool:
        return bool(self.stance.all())

    def body(self) -> Pose:
        return Pose(self.body_pos, quat_normalize(self.body_quat))

    def feet(self) -> np.ndarray:
        """(4, 3) measured foot positions in terrain coordinates: FK through the body pose."""
        return feet_world(self.q, self.body())


@dataclass
class SegmentReport:
    """What segmentation found: every swing, kept (with its library index) or dropped (why)."""

    swings: list = field(default_factory=list)      # dicts: t_liftoff, t_touchdown, legs, ...
    warnings: list = field(default_factory=list)
    samples: int = 0
    duration: float = 0.0                           # s of recording covered by the samples

    @property
    def kept(self) -> list:
        return [s for s in self.swings if s.get("index", -1) >= 0]

    @property
    def dropped(self) -> list:
        return [s for s in self.swings if s.get("index", -1) < 0]

    def as_dict(self) -> dict:
        return {"samples": self.samples, "duration": self.duration, "swings": len(self.swings),
                "kept": len(self.kept), "dropped": len(self.dropped), "warnings": list(self.warnings),
                "steps": list(self.swings)}

    def summary(self) -> str:
        lines = [f"{len(self.swings)} swings in {self.duration:.1f} s ({self.samples} ticks): "
                 f"{len(self.kept)} steps kept, {len(self.dropped)} dropped"]
        lines += [f"  dropped swing at {s['t_liftoff']:.2f} s: {s['reason']}" for s in self.dropped]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _drop_reason(run: list, max_gap: float) -> str:
    """Why the samples of one step (start state through touchdown) cannot make a step, or ''."""
    names = {getattr(executor_status_t, n): n[len("MODE_"):].lower()
             for n in dir(executor_status_t) if n.startswith("MODE_")}
    for s in run:
        if s.mode != MODE_WALK:
            return f"executor not walking at {s.t:.2f} s (mode {names.get(s.mode, s.mode)})"
    for a, b in zip(run, run[1:]):
        if b.t - a.t > max_gap:
            return f"gap of {1e3 * (b.t - a.t):.0f} ms between ticks at {a.t:.2f} s"
    for s in run:
        if s.joint_age > max_gap:
            return f"gap in JOINT_STATE: {1e3 * s.joint_age:.0f} ms old at {s.t:.2f} s"
        if s.pose_age > max_gap:
            return f"gap in BODY_POSE: {1e3 * s.pose_age:.0f} ms old at {s.t:.2f} s"
        if not s.pose_valid:
            return f"BODY_POSE not valid at {s.t:.2f} s"
        if not (np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.q_des))
                and np.all(np.isfinite(s.body_pos)) and np.all(np.isfinite(s.body_quat))):
            return f"missing or non-finite values at {s.t:.2f} s"
    return ""


def make_step(start: Sample, action: list) -> Step:
    """The Step of one swing: start state from `start` (four feet down, just before lift-off),
    action from `action` (lift-off through the first tick with four feet down again)."""
    t0 = action[0].t
    last = action[-1]
    return Step(
        start_feet=start.feet(), start_body_pos=start.body_pos, start_body_quat=quat_normalize(start.body_quat),
        start_q=start.q, t=np.array([s.t - t0 for s in action]), q=np.array([s.q_des for s in action]),
        body_pos=np.array([s.body_pos for s in action]),
        body_quat=np.array([quat_normalize(s.body_quat) for s in action]),
        stance=np.array([s.stance for s in action]), origin="recorded",
        # The measured footholds after the step: the set-points of the last sample would put
        # the feet where the executor aimed (below the surface, with its body correction).
        end_feet=last.feet())


def segment(samples, *, name: str = "", terrain: str = "", source: str = "", meta: dict | None = None,
            max_gap: float = MAX_GAP, settle: float = SETTLE) -> tuple[Library, SegmentReport]:
    """Cut `samples` (Sample, one per executor tick, in time order) into the steps of a Library.

    Every swing (a tick with a foot up after a tick with all four down, through the next
    tick with all four down, plus up to `settle` s more with all four down) is reported; it becomes a step (origin "recorded") unless the
    executor was not walking in it (hold, damp, e-stop, stand), a gap longer than `max_gap`
    (s) in the ticks, JOINT_STATE or BODY_POSE falls inside it, or the recording begins or
    ends during it. Returns (Library, SegmentReport); the library's meta holds the span and
    the executor's step counter of every kept step, under "segments".
    """
    samples = list(samples)
    report = SegmentReport(samples=len(samples),
                           duration=samples[-1].t - samples[0].t if len(samples) > 1 else 0.0)
    steps, spans = [], []
    down = np.array([s.all_down for s in samples], bool)
    if len(down) and not down[0]:
        report.warnings.append("the recording starts during a swing: that swing is left out")
    # Lift-off: the first tick with a foot up after a tick with all four down.
    liftoffs = np.flatnonzero(down[:-1] & ~down[1:]) + 1
    for j in map(int, liftoffs):
        later = np.flatnonzero(down[j:])
        if not len(later):
            report.swings.append({"t_liftoff": samples[j].t, "t_touchdown": None, "legs": [],
                                  "executor_step": int(samples[j].step), "index": -1,
                                  "reason": "the recording ends during this swing (truncated?)"})
            report.warnings.append(f"the recording ends during a swing that began at {samples[j].t:.2f} s; "
                                   f"the {len(steps)} steps before it are kept")
            break
        k = j + int(later[0])                     # touchdown: all four down again
        end = k
        # The commanded touchdown leads the measured one (the swing foot lags its set-point):
        # the action goes on for `settle` with four feet down, unless the walk ends first.
        while (end + 1 < len(samples) and down[end + 1] and samples[end + 1].mode == MODE_WALK
               and samples[end + 1].t - samples[k].t <= settle + 1e-9):
            end += 1
        run = samples[j - 1:end + 1]
        legs = ~np.array([x.stance for x in samples[j:k]]).all(axis=0)
        entry = {"t_liftoff": samples[j].t, "t_touchdown": samples[k].t, "t_end": samples[end].t,
                 "legs": [int(x) for x in np.flatnonzero(legs)], "executor_step": int(samples[j].step),
                 "ticks": end - j + 1}
        reason = _drop_reason(run, max_gap)
        if reason:
            entry.update(index=-1, reason=reason)
        else:
            entry["index"] = len(steps)
            steps.append(make_step(samples[j - 1], samples[j:end + 1]))
            spans.append({"t_start": samples[j - 1].t, "t_liftoff": entry["t_liftoff"],
                          "t_touchdown": entry["t_touchdown"], "t_end": entry["t_end"],
                          "executor_step": entry["executor_step"]})
        report.swings.append(entry)
    for w in report.warnings:
        log.warning("%s", w)
    m = dict(meta or {})
    m["segments"] = spans
    if samples:
        m.setdefault("time_span", [samples[0].t, samples[-1].t])
    m["segmentation"] = {"max_gap": max_gap, "settle": settle, "swings": len(report.swings), "dropped": len(report.dropped)}
    return Library(steps, name=name, terrain=terrain, source=source, meta=m), report


# ---------------------------------------------------------------- the log reader


@dataclass
class LogInfo:
    path: str
    events: dict                     # channel -> count (the channels read)
    t_first: float                   # s, log time of the first and last event read
    t_last: float
    truncated: str = ""              # why reading stopped early, if it did


def read_samples(path, max_events: int | None = None) -> tuple[list, LogInfo]:
    """The samples of an lcm-logger file: one per EXECUTOR_TICK, with the latest JOINT_STATE
    and BODY_POSE logged before it and the JOINT_COMMAND of the same seq.

    Ages are measured on the log's clock (the recorder's receive times). Raises SegmentError
    when the file cannot be opened or a needed channel is absent; a file that ends in the
    middle of an event (the recorder was killed) yields the samples before it, noted in
    LogInfo.truncated.
    """
    import lcm
    from lcmtypes import body_pose_t, executor_tick_t, joint_command_t, joint_state_t

    path = Path(path)
    if not path.is_file():
        raise SegmentError(f"{path}: recording not found")
    try:
        ev_log = lcm.EventLog(str(path), "r")
    except (OSError, ValueError) as e:
        raise SegmentError(f"{path}: not a readable LCM log: {e}") from None
    counts = {c: 0 for c in CHANNELS}
    samples = []
    joint = pose = None              # (log time s, message)
    commands = {}                    # seq -> q_des, of commands not yet paired
    ticks = []                       # (log time, tick msg, joint, pose)
    t_first = t_last = None
    truncated = ""
    decoders = {"JOINT_STATE": joint_state_t, "BODY_POSE": body_pose_t, "JOINT_COMMAND": joint_command_t,
                "EXECUTOR_TICK": executor_tick_t}
    try:
        n = 0
        while True:
            try:
                ev = ev_log.read_next_event()
            except (OSError, ValueError) as e:
                truncated = f"reading stopped after {n} events: {e}"
                break
            if ev is None:
                break
            n += 1
            if max_events is not None and n > max_events:
                break
            dec = decoders.get(ev.channel)
            if dec is None:
                continue
            try:
                msg = dec.decode(ev.data)
            except ValueError:
                continue                 # another type on the channel: not ours to read
            t = ev.timestamp * 1e-6
            t_first = t if t_first is None else t_first
            t_last = t
            counts[ev.channel] += 1
            if ev.channel == "JOINT_STATE":
                joint = (t, msg)
            elif ev.channel == "BODY_POSE":
                pose = (t, msg)
            elif ev.channel == "JOINT_COMMAND":
                commands[msg.seq] = np.asarray(msg.q_des, float)
            else:
                ticks.append((t, msg, joint, pose))
    finally:
        ev_log.close()
    missing = [c for c, k in counts.items() if k == 0]
    if missing:
        raise SegmentError(f"{path}: no {', '.join(missing)} in the recording ("
                           + "; ".join(f"{c}: {CHANNELS[c]}" for c in missing)
                           + "); record the stack with `trajlib record` while the executor runs")
    nan12 = np.full(12, np.nan)
    for t, tick, js, bp in ticks:
        if js is None or bp is None:
            continue                     # before the first state of the robot: no tick to use
        samples.append(Sample(
            t=tick.utime * 1e-6, q=js[1].q, body_pos=bp[1].pos, body_quat=bp[1].quat,
            stance=tick.stance, mode=tick.mode, step=tick.step, q_des=commands.get(tick.seq, nan12),
            joint_age=t - js[0], pose_age=t - bp[0], pose_valid=bool(bp[1].valid)))
    if truncated:
        log.warning("%s: %s", path, truncated)
    return samples, LogInfo(str(path), counts, t_first or 0.0, t_last or 0.0, truncated)


def segment_log(path, *, terrain: str = "", name: str | None = None, max_gap: float = MAX_GAP,
                settle: float = SETTLE, meta: dict | None = None) -> tuple[Library, SegmentReport]:
    """`read_samples` and `segment`: the library of one recording, with its provenance
    (the log's name and time span) in the metadata; a truncated file adds a warning."""
    samples, info = read_samples(path)
    path = Path(path)
    m = {"recording": {"log": path.name, "t_first": info.t_first, "t_last": info.t_last,
                       "events": info.events}}
    m.update(meta or {})
    lib, report = segment(samples, name=name if name is not None else path.stem, terrain=terrain,
                          source=f"recording {path.name}", meta=m, max_gap=max_gap,
                          settle=settle)
    if info.truncated:
        report.warnings.insert(0, f"log truncated: {info.truncated}")
        lib.meta["recording"]["truncated"] = info.truncated
    return lib, report


def write_log(path, samples, skip=None):
    """An LCM log (lcm.EventLog) of `samples` as the stack records them: JOINT_STATE,
    BODY_POSE, JOINT_COMMAND and EXECUTOR_TICK each tick, the first two stamped their ages
    before the tick. For recordings of in-process runs, tests and benchmarks; `skip(channel,
    sample)` True leaves that message out (a spoilt recording)."""
    import lcm
    from lcmtypes import body_pose_t, executor_tick_t, joint_command_t, joint_state_t
    zeros12 = [0.0] * 12
    ev_log = lcm.EventLog(str(path), "w", overwrite=True)
    try:
        for seq, s in enumerate(samples):
            ut = int(round(s.t * 1e6))
            t_js, t_bp = ut - int(round(s.joint_age * 1e6)), ut - int(round(s.pose_age * 1e6))
            js = joint_state_t()
            js.utime, js.q, js.qd, js.tau, js.fault = t_js, s.q.tolist(), zeros12, zeros12, [0] * 12
            bp = body_pose_t()
            bp.utime, bp.frame_utime, bp.pos, bp.quat = t_bp, t_bp, s.body_pos.tolist(), s.body_quat.tolist()
            bp.vel, bp.omega, bp.valid, bp.age_frames = [0.0] * 3, [0.0] * 3, bool(s.pose_valid), 0
            jc = joint_command_t()
            jc.utime, jc.seq, jc.mode = ut, seq, joint_command_t.MODE_PD
            jc.q_des, jc.qd_des, jc.kp, jc.kd, jc.tau_ff = s.q_des.tolist(), zeros12, zeros12, zeros12, zeros12
            tk = executor_tick_t()
            tk.utime, tk.seq, tk.mode, tk.step = ut, seq, int(s.mode), int(s.step)
            tk.stance = [bool(x) for x in s.stance]
            up = np.flatnonzero(~s.stance)
            tk.swing_leg, tk.plan_id, tk.plan_step = int(up[0]) if len(up) == 1 else -1, 0, -1
            for channel, msg, stamp in (("JOINT_STATE", js, t_js), ("BODY_POSE", bp, t_bp),
                                        ("JOINT_COMMAND", jc, ut), ("EXECUTOR_TICK", tk, ut)):
                if skip is None or not skip(channel, s):
                    ev_log.write_event(stamp, channel, msg.encode())
    finally:
        ev_log.close()
    return path
