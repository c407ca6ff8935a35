"""`trajlib faults`: every fault injected into the real process stack while the robot walks.

The stack of config/sim.toml (simulator, driver, mocap bridge, executor, lcm-logger) runs
with its own LCM, CAN and MAVLink ports (tools/stack.py); a teleop script walks the robot
forward; the fault is injected mid-walk; what the robot and the processes did is measured
from the recording (lcm-logger, read with lcm.EventLog) and, where the reaction is on the
CAN bus, from a recording of the bus. One table row per fault (docs/results.md, "Faults"):
the reaction and the time to it against its bound, the distance walked, whether the robot
fell, and whether the log survived intact (read to its end, no message lost before the
fault). tests/test_faults.py runs each row in a shorter form with the same bounds.

Faults are injected as a robot lab would meet them: the simulator's own options for the
hardware (`--can-drop`, `--dead-actuator/--dead-after`), signals for the processes
(SIGSTOP/SIGCONT of the mocap bridge for a drop-out of the pose stream, SIGKILL for a
crash), and SIGKILL of `trajlib launch` itself. The killed process is made optional in the
launch (as `required = false`) so that the launcher does not stop the rest of the stack:
the reaction measured is the other processes', not the launcher's.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.bus import Bus, Latest, now_utime
from common.frames import tilt_of
from lcmtypes import executor_status_t, joint_state_t

from .launch import Launcher
from .supervisor import proc_stats
from .stack import SIM_LAUNCH, Stack
from .teleop import parse_script

COURSE = "flat,flat,flat,flat"
WALK_VX = 0.06                 # m/s asked; the crawl makes about 3 cm/s
MAX_SINK = 0.5                 # m/s downward body speed: above this the robot fell rather than sat down


@dataclass
class Row:
    fault: str
    expected: str
    reaction: str = ""
    time_ms: float = math.nan           # fault -> the safe reaction (or what the row measures)
    bound_ms: float = math.nan
    walked_m: float = math.nan          # body x from the first walking tick to the end
    fell: bool | None = None
    sink_mps: float = math.nan          # peak downward body speed after the fault
    tilt_rad: float = math.nan          # largest roll or pitch after the fault
    log: str = ""
    load: float = math.nan              # the machine's 1-minute load average after the run
    check: "LogCheck | None" = None     # the recording, read back
    ok: bool = False
    details: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Fault:
    """One row: how it is injected and what is checked. `at` and `after` in seconds of walking."""

    name: str
    kind: str
    expected: str
    at: float = 4.0
    after: float = 3.0
    sim_args: tuple = ()
    optional: tuple = ()                # processes that may die without the launcher stopping the rest
    params: dict = field(default_factory=dict)


def faults(short: bool = False) -> list[Fault]:
    """The suite; `short` is the tests' form (shorter walks, the same bounds)."""
    at, after = (3.0, 2.5) if short else (5.0, 4.0)
    rows = [Fault(f"CAN loss {p:g} %", "can_drop", "walks on" if p < 10 else "walks on or stops safely",
                  at=at, after=after, sim_args=("--can-drop", str(p / 100)), params={"p": p})
            for p in (1, 5, 10)]
    dead_after = 8.0 if short else 12.0      # s of simulated time: a few seconds into the walk
    rows.append(Fault("silent actuator (knee FR)", "dead_actuator",
                      "flagged < 100 ms, executor damps, no fall from a height", at=at, after=after + 1.0,
                      sim_args=("--dead-actuator", "5", "--dead-after", str(dead_after)),
                      params={"joint": 5, "sim_after": dead_after}))
    for label, seconds in (("1 frame", 0.01), ("5 frames", 0.05), ("1 s", 1.0)):
        expect = "walks on" if seconds < 0.05 else ("hold" if seconds < 0.3 else "hold, damp, recover")
        rows.append(Fault(f"mocap drop-out {label}", "mocap_dropout", expect, at=at,
                          after=after + seconds + (3.0 if seconds >= 1.0 else 0.0), params={"seconds": seconds}))
    rows.append(Fault("kill -9 executor", "kill_executor", "driver damps < 60 ms, limp < 1.1 s",
                      at=at, after=2.0, optional=("executor",)))
    rows.append(Fault("kill -9 driver", "kill_driver", "actuators' 50 ms time-out zeroes the command",
                      at=at, after=2.0, optional=("driver",)))
    rows.append(Fault("kill -9 mocap bridge", "kill_mocap", "executor holds, then damps",
                      at=at, after=2.0, optional=("mocap",)))
    rows.append(Fault("kill -9 planner", "kill_planner", "walking under teleop goes on (it needs no plan)",
                      at=at, after=2.0, optional=("planner",)))
    rows.append(Fault("kill -9 launcher", "kill_launcher", "no orphan process, robot left safe", at=at))
    return rows


# ---- running one fault ---------------------------------------------------------------------

class FaultStack(Stack):
    """The stack of config/sim.toml with extra simulator flags and some processes optional."""

    def __init__(self, log: Path, sim_args=(), optional=(), course: str = COURSE):
        super().__init__(course, log)
        procs = []
        for p in self.spec.processes:
            if p.name == "sim" and sim_args:
                p = dataclasses.replace(p, command=tuple(p.command) + tuple(sim_args))
            if p.name in optional:
                p = dataclasses.replace(p, required=False, restart="never")
            procs.append(p)
        self.spec = dataclasses.replace(self.spec, processes=tuple(procs))
        self.launcher = Launcher(self.spec, out=self.out, colour=False)


def walk_script(seconds: float):
    return parse_script(f"0 {WALK_VX} 0 0\n{seconds} 0 0 0\n{seconds + 0.5} 0 0 0\n")


def run_fault(fault: Fault, out_dir: Path) -> Row:
    out_dir.mkdir(parents=True, exist_ok=True)
    slug = "".join(c if c.isalnum() else "_" for c in fault.name.lower()).strip("_")
    log = out_dir / f"{slug}.lcmlog"
    if fault.kind == "kill_launcher":
        return run_launcher_kill(fault, log)
    row = Row(fault.name, fault.expected)
    marks = {}
    stack = FaultStack(log, fault.sim_args, fault.optional)
    can = None
    if fault.kind in ("kill_executor", "kill_driver"):
        from .processes import CanRecorder
        can = CanRecorder(stack.ports["CAN_PORT"])
    events = injection(fault, marks)
    # The simulator's clock starts before the robot stands: a fault at a simulated time is
    # certain to come inside a script that long, a few seconds into the walk.
    length = fault.params["sim_after"] + fault.after if fault.kind == "dead_actuator" else fault.at + fault.after
    events.append((length - 0.1, lambda st, bus: marks.update(socket_drops=udp_drops(st.ports["LCM_PORT"]))))
    witness = SeqWitness(stack.url)
    try:
        run = stack.run(walk_script(length), events=events)
    finally:
        frames = can.get() if can is not None else []
        if can is not None:
            can.close()
        witness.close()
    if run.stood_after is None:
        row.reaction = "the stack never stood" + (
            f" before the actuator died at {fault.params['sim_after']:g} s of simulated time (a loaded machine?)"
            if fault.kind == "dead_actuator" else ": " + run.output[-300:].replace("\n", " | "))
        row.load = os.getloadavg()[0]
        return row
    row = measure(fault, row, run.log, marks, frames)
    row.details["socket_drops"] = marks.get("socket_drops")
    row.details["missing_at_second_listener"] = witness.missing(marks.get("fault"))
    if "lost" in row.log and "none lost" not in row.log:
        row.log += f" (a second listener missed {row.details['missing_at_second_listener']})"
    row.load = os.getloadavg()[0]
    return row


class SeqWitness:
    """A second listener to JOINT_COMMAND beside lcm-logger: the sequence numbers it missed
    tell a message lost on the way (both missed it) from one the logger alone lost."""

    def __init__(self, url: str):
        from lcmtypes import joint_command_t
        self.bus = Bus(url)
        self.seen = []
        self.bus.subscribe("JOINT_COMMAND", joint_command_t, lambda m, ch: self.seen.append((now_utime(), m.seq)))
        self.bus.start()

    def missing(self, before_utime: int | None) -> int:
        seqs = np.array([q for t, q in self.seen if before_utime is None or t < before_utime])
        if len(seqs) < 2:
            return 0
        d = np.diff(seqs)
        return int(np.sum(d[d > 1] - 1))

    def close(self) -> None:
        self.bus.close()


def udp_drops(port: int) -> dict:
    """{process: datagrams the kernel dropped at its sockets bound to `port`} (a full receive
    buffer: the process did not read in time). Where a message lost from the log went."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return {}
    drops = {}
    for f in (line.split() for line in lines):
        if int(f[1].split(":")[1], 16) == port:
            drops[f[9]] = int(f[-1])
    owners = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            fds = os.listdir(f"/proc/{entry.name}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{entry.name}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:[") and link[8:-1] in drops:
                owners[link[8:-1]] = proc_name(int(entry.name))
    out = {}
    for inode, n in drops.items():
        name = owners.get(inode, "?")
        out[name] = out.get(name, 0) + n
    return out


#: Faults the robot recovers from (or that end nothing): the tests run them one after the
#: other in one stack, each measured up to the next; kill -9 of the mocap bridge comes last.
SEQUENCE_KINDS = ("mocap_dropout", "kill_planner", "kill_mocap")
SEQUENCE_GAP = 2.0             # s of walking between one fault's end and the next


def run_sequence(seq: list[Fault], out_dir: Path, name: str = "sequence") -> list[Row]:
    """The faults of `seq` in one stack run: fault i `at` seconds after fault i-1's `after`."""
    assert all(f.kind in SEQUENCE_KINDS and not f.sim_args for f in seq), [f.kind for f in seq]
    seq = sorted(seq, key=lambda f: SEQUENCE_KINDS.index(f.kind))    # the mocap bridge's kill last
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / f"{name}.lcmlog"
    optional = tuple({p for f in seq for p in f.optional})
    stack = FaultStack(log, (), optional)
    marks = [{} for _ in seq]
    events, t = [], 0.0
    for i, (f, m) in enumerate(zip(seq, marks)):
        t += f.at if i == 0 else min(f.at, SEQUENCE_GAP)
        events += [(t, action) for _, action in injection(f, m)]
        t += f.after
    events.append((t - 0.1, lambda st, bus: marks[0].update(socket_drops=udp_drops(st.ports["LCM_PORT"]))))
    witness = SeqWitness(stack.url)
    try:
        run = stack.run(walk_script(t), events=events)
    finally:
        witness.close()
    rows = []
    for i, (f, m) in enumerate(zip(seq, marks)):
        row = Row(f.name, f.expected)
        if run.stood_after is None or "fault" not in m:
            row.reaction = "the stack never stood" if run.stood_after is None else "not injected"
            rows.append(row)
            continue
        if i + 1 < len(seq) and "fault" in marks[i + 1]:
            m = {**m, "end": marks[i + 1]["fault"]}
        row = measure(f, row, run.log, m, [])
        row.details["socket_drops"] = marks[0].get("socket_drops")
        row.details["missing_at_second_listener"] = witness.missing(m.get("fault"))
        row.load = os.getloadavg()[0]
        rows.append(row)
    return rows


def injection(fault: Fault, marks: dict) -> list:
    """[(walk time, action(stack, bus))] that inject the fault and mark when (wall utime)."""
    def mark(name):
        marks[name] = now_utime()

    if fault.kind == "mocap_dropout":
        def dropout(stack, bus):
            mark("fault")
            stack.signal("mocap", signal.SIGSTOP)
            time.sleep(fault.params["seconds"])
            stack.signal("mocap", signal.SIGCONT)
            mark("restored")
        return [(fault.at, dropout)]
    if fault.kind.startswith("kill_"):
        name = fault.kind[len("kill_"):]

        def kill(stack, bus):
            mark("fault")
            stack.signal(name, signal.SIGKILL)
        return [(fault.at, kill)]
    return []


# ---- measuring ----------------------------------------------------------------------------

@dataclass
class LogCheck:
    events: int
    readable: bool
    error: str
    lost_before_fault: int            # JOINT_COMMAND seq numbers missing before the fault
    commands_before_fault: int = 0

    def text(self) -> str:
        if not self.readable:
            return f"UNREADABLE after {self.events} events: {self.error}"
        lost = f", {self.lost_before_fault} lost" if self.lost_before_fault else ", none lost"
        return f"{self.events} events, read to the end{lost}"

    @property
    def intact(self) -> bool:
        return self.readable and self.lost_before_fault == 0


def check_log(path: Path, fault_utime: int | None) -> tuple[LogCheck, dict]:
    """Read the whole log with lcm.EventLog; the decoded messages of the known channels."""
    import lcm
    from .runlog import TYPES
    out: dict = {}
    n, error, readable = 0, "", True
    seqs = []
    try:
        log = lcm.EventLog(str(path), "r")
        try:
            last_num = None
            for ev in log:
                n += 1
                if last_num is not None and ev.eventnum != last_num + 1:
                    readable, error = False, f"event {ev.eventnum} after {last_num}"
                last_num = ev.eventnum
                t = TYPES.get(ev.channel)
                if t is None:
                    continue
                try:
                    msg = t.decode(ev.data)
                except Exception as e:
                    readable, error = False, f"{ev.channel} event {ev.eventnum} does not decode: {e}"
                    continue
                out.setdefault(ev.channel, []).append((ev.timestamp, msg))
                if ev.channel == "JOINT_COMMAND" and (fault_utime is None or ev.timestamp < fault_utime):
                    seqs.append(msg.seq)
        finally:
            log.close()
    except Exception as e:         # a damaged file: lcm raises IOError/ValueError part-way
        readable, error = False, f"{type(e).__name__}: {e}"
    lost = 0
    if seqs:
        s = np.array(seqs)
        d = np.diff(s)
        lost = int(np.sum(d[d > 1] - 1)) + int(np.sum(d < 1))   # gaps, and repeats or restarts
    return LogCheck(n, readable, error, lost, len(seqs)), out


def first(events, t0, pred):
    """Log time (utime) of the first event at or after t0 whose message satisfies pred."""
    return next((t for t, m in events if t >= t0 and pred(m)), None)


def ms(a, b):
    return math.nan if a is None or b is None else (a - b) * 1e-3


def body_after(ev, t0):
    """(peak sink speed m/s, max tilt rad, min height m) from SIM_STATE after t0."""
    sim = [(t, m) for t, m in ev.get("SIM_STATE", []) if t >= t0]
    if not sim:
        return math.nan, math.nan, math.nan
    vz = min(m.vel[2] for _, m in sim)
    tilt = max(tilt_of(m.quat) for _, m in sim)
    return max(0.0, -vz), tilt, min(m.pos[2] for _, m in sim)


def judge_body(row: Row, ev, t0) -> None:
    """Sink speed and tilt after t0; fell = came down faster than MAX_SINK (from a height,
    not sat down). A limp robot lying on its side has a large tilt without falling."""
    row.sink_mps, row.tilt_rad, _ = body_after(ev, t0)
    row.fell = bool(row.sink_mps > MAX_SINK)


def walked(ev) -> float:
    status = ev.get("EXECUTOR_STATUS", [])
    t_walk = next((t for t, m in status if m.mode_name == "walk"), None)
    sim = ev.get("SIM_STATE", [])
    if t_walk is None or not sim:
        return 0.0
    xs = [m.pos[0] for t, m in sim if t >= t_walk]
    return float(xs[-1] - xs[0]) if xs else 0.0


def modes_between(ev, a, b=None):
    return [m.mode_name for t, m in ev.get("EXECUTOR_STATUS", []) if t >= a and (b is None or t <= b)]


def measure(fault: Fault, row: Row, log: Path, marks: dict, frames) -> Row:
    fault_t = marks.get("fault")
    if fault.kind == "dead_actuator":
        fault_t = None          # known only from the simulator's clock, below
    check, ev = check_log(log, fault_t)
    row.log, row.check = check.text(), check
    if "end" in marks:          # a fault of a sequence: up to the next one
        ev = {ch: [(t, m) for t, m in lst if t < marks["end"]] for ch, lst in ev.items()}
    row.walked_m = walked(ev)
    status = ev.get("EXECUTOR_STATUS", [])
    t_walk = next((t for t, m in status if m.mode_name == "walk"), None)
    if t_walk is None:
        row.reaction = "never walked"
        return row
    kind = fault.kind
    if kind == "can_drop":
        # The loss runs from the start; the walk is judged from its second second on.
        end = status[-1][0]
        late = [(t, m) for t, m in status if t >= t_walk + 1e6]
        judge_body(row, ev, t_walk)
        holds = spans(late, "hold")
        stopped = sorted({m.mode_name for _, m in late if m.mode_name in ("damp", "estop", "limp")})
        flagged = sum(1 for _, m in ev.get("JOINT_STATE", []) if any(m.fault))
        walking_at_end = any(m.mode_name == "walk" for t, m in late if t >= end - 2.5e6)
        row.details = dict(joint_states_with_faults=flagged, holds=len(holds),
                           hold_ms_max=max(holds, default=0.0))
        if not stopped and walking_at_end:
            row.reaction = (f"walked on; {len(holds)} holds of at most {max(holds, default=0):.0f} ms; "
                            f"{flagged} JOINT_STATE with a fault flag")
            row.ok = row.walked_m > 0.05
        else:
            t_stop = first(late, t_walk, lambda m: m.mode_name in ("damp", "estop", "limp"))
            row.reaction = (f"stopped safely: {', '.join(stopped) or 'hold'} "
                            f"{(t_stop - t_walk) * 1e-6 if t_stop else math.nan:.1f} s into the walk")
            row.ok = fault.params["p"] >= 10
        row.ok = row.ok and not row.fell and check.intact
        return row
    if kind == "dead_actuator":
        j, after = fault.params["joint"], fault.params["sim_after"]
        sim = ev.get("SIM_STATE", [])
        fault_t = next((t for t, m in sim if m.sim_time >= after), None)
        if fault_t is None:
            row.reaction = "the run ended before the actuator died"
            return row
        check, ev = check_log(log, fault_t)
        row.log, row.check = check.text(), check
        flagged = first(ev.get("JOINT_STATE", []), fault_t,
                        lambda m: m.fault[j] & joint_state_t.FAULT_NO_REPLY)
        damped = first(status, fault_t, lambda m: m.mode_name == "damp")
        row.time_ms, row.bound_ms = ms(flagged, fault_t), 100.0
        judge_body(row, ev, fault_t)
        row.reaction = (f"flagged after {ms(flagged, fault_t):.0f} ms, executor damps after "
                        f"{ms(damped, fault_t):.0f} ms" if damped else
                        f"flagged after {ms(flagged, fault_t):.0f} ms; executor never damped")
        row.details = dict(walking_at_fault=bool(fault_t > t_walk), damp_ms=ms(damped, fault_t))
        row.ok = (flagged is not None and row.time_ms < row.bound_ms and damped is not None
                  and not row.fell and check.intact)
        return row
    if kind == "mocap_dropout":
        seconds = fault.params["seconds"]
        t_back = marks["restored"]
        during = modes_between(ev, fault_t, t_back + 0.2e6)
        hold = first(status, fault_t, lambda m: m.mode_name == "hold")
        damp = first(status, fault_t, lambda m: m.mode_name == "damp")
        # Recovered: walking, or standing again (not merely rising and tipping over).
        back = first(status, t_back, lambda m: m.mode_name == "walk" or m.reason == "standing")
        tipped = first(status, t_back, lambda m: m.mode_name == "estop")
        if tipped is not None and (back is None or tipped < back):
            back = None
        judge_body(row, ev, fault_t)
        parts = []
        if hold is not None and hold < t_back + 0.2e6:
            parts.append(f"hold after {ms(hold, fault_t):.0f} ms")
        if damp is not None and damp < t_back + 0.2e6:
            parts.append(f"damp after {ms(damp, fault_t):.0f} ms")
        if back is not None:
            parts.append(f"{'walk' if 'walk' in modes_between(ev, t_back) else 'stand'} again "
                         f"{ms(back, t_back):.0f} ms after the pose returned")
        elif tipped is not None:
            reason = next(m.reason for t, m in status if t == tipped)
            parts.append(f"e-stop {ms(tipped, t_back):.0f} ms after the pose returned ({reason})")
        else:
            parts.append("never recovered")
        row.reaction = ", ".join(parts)
        row.details = dict(modes=sorted(set(during)), hold_ms=ms(hold, fault_t), damp_ms=ms(damp, fault_t),
                           recover_ms=ms(back, t_back))
        if seconds >= 1.0:
            row.time_ms, row.bound_ms = ms(damp, fault_t), 1200.0
            row.ok = (hold is not None and damp is not None and hold < damp and back is not None
                      and row.time_ms < row.bound_ms)
        else:
            row.time_ms, row.bound_ms = ms(back, t_back), 1000.0
            row.ok = "damp" not in during and back is not None
        row.ok = row.ok and not row.fell and check.intact
        return row
    if kind == "kill_executor":
        cmds = ev.get("JOINT_COMMAND", [])
        last_cmd = max((t for t, _ in cmds if t <= fault_t + 50_000), default=None)
        damp_f, limp_f = frame_times(frames, last_cmd)
        judge_body(row, ev, fault_t)
        row.time_ms, row.bound_ms = ms(damp_f, last_cmd), 60.0
        row.reaction = f"driver damps {ms(damp_f, last_cmd):.0f} ms, limp {ms(limp_f, last_cmd):.0f} ms after the last command"
        row.details = dict(limp_ms=ms(limp_f, last_cmd), limp_bound_ms=1100.0)
        # Limp lets the robot down from where damping sat it: reported, not bounded.
        row.ok = (damp_f is not None and row.time_ms < 60.0 and limp_f is not None
                  and ms(limp_f, last_cmd) < 1100.0 and check.intact)
        return row
    if kind == "kill_driver":
        last_frame = max((int(f.timestamp * 1e6) for f in frames if f.arbitration_id != 0
                          and f.timestamp * 1e6 <= fault_t + 50_000), default=None)
        zero = first(ev.get("SIM_STATE", []), last_frame or fault_t,
                     lambda m: max(abs(x) for x in m.tau) < 1e-6)
        hold = first(status, fault_t, lambda m: m.mode_name == "hold")
        damp = first(status, fault_t, lambda m: m.mode_name == "damp")
        judge_body(row, ev, fault_t)
        row.time_ms, row.bound_ms = ms(zero, last_frame), 80.0     # 50 ms + a SIM_STATE period + jitter
        row.reaction = (f"torque zero {ms(zero, last_frame):.0f} ms after the last frame; executor hold "
                        f"{ms(hold, fault_t):.0f} ms, damp {ms(damp, fault_t):.0f} ms")
        row.details = dict(hold_ms=ms(hold, fault_t), damp_ms=ms(damp, fault_t))
        # Limp from standing: LittleDog drops onto its belly from 14 cm; reported, not bounded.
        row.ok = zero is not None and row.time_ms < row.bound_ms and damp is not None and check.intact
        return row
    if kind == "kill_planner":
        after = [(t, m) for t, m in status if t >= fault_t]
        judge_body(row, ev, fault_t)
        stopped = sorted({m.mode_name for _, m in after if m.mode_name in ("damp", "estop", "limp")})
        holds = spans(after, "hold")       # a busy machine's late JOINT_STATE: brief, and counted
        row.details = dict(holds=len(holds), hold_ms_max=max(holds, default=0.0))
        row.reaction = ("walked on" + (f" ({len(holds)} holds of at most {max(holds):.0f} ms)" if holds else "")
                        if not stopped else f"stopped: {', '.join(stopped)}")
        row.ok = not stopped and not row.fell and check.intact
        return row
    if kind == "kill_mocap":
        hold = first(status, fault_t, lambda m: m.mode_name == "hold")
        damp = first(status, fault_t, lambda m: m.mode_name == "damp")
        judge_body(row, ev, fault_t)
        row.time_ms, row.bound_ms = ms(damp, fault_t), 1200.0
        row.reaction = f"hold after {ms(hold, fault_t):.0f} ms, damp after {ms(damp, fault_t):.0f} ms"
        row.details = dict(hold_ms=ms(hold, fault_t), damp_ms=ms(damp, fault_t))
        # Damping lets the robot sit down; how fast (sink) is reported, not bounded.
        row.ok = (hold is not None and damp is not None and hold < damp and row.time_ms < row.bound_ms
                  and check.intact)
        return row
    raise ValueError(f"unknown fault kind {kind!r}")


def spans(status, mode: str) -> list:
    """Durations (ms) of the stretches of EXECUTOR_STATUS in `mode`."""
    out, start = [], None
    for t, m in status:
        if m.mode_name == mode and start is None:
            start = t
        elif m.mode_name != mode and start is not None:
            out.append((t - start) * 1e-3)
            start = None
    return out


def frame_times(frames, since_utime):
    """(first damping frame, first limp frame) wall utime on the bus after since_utime: all 12
    actuators' command frames with kp 0 and kd > 0, or all values 0."""
    from common.config import load_actuators
    from .processes import commands_on_bus
    if since_utime is None:
        return None, None
    table = load_actuators()
    cmds = [(int(t * 1e6), cid, v) for t, cid, v in commands_on_bus(frames, table) if t * 1e6 > since_utime]
    damp = next((t for t, _, v in cmds if v[2] == 0 and v[3] > 0), None)
    # Limp is kp = kd = 0 (p and t are zero up to the encoding's half step).
    limp = next((t for t, _, v in cmds if v[2] == 0 and v[3] == 0), None)
    return damp, limp


# ---- the launcher's own death ----------------------------------------------------------------

def children_of(pid: int) -> list[int]:
    return [child for child, fields in proc_stats() if len(fields) >= 2 and int(fields[1]) == pid]


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return False
    return stat[stat.rfind(b")") + 2:].split()[0] not in (b"Z", b"X")


def proc_name(pid: int) -> str:
    """'trajlib sim', 'lcm-logger': what a process of the stack is, from its command line."""
    try:
        args = [a.decode(errors="replace") for a in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0") if a]
    except OSError:
        return "?"
    if not args:
        return "?"
    if Path(args[0]).name.startswith("python") and len(args) > 1:
        args = args[1:]              # a console script: the interpreter, then the script
    base = Path(args[0]).name
    return f"{base} {args[1]}" if base == "trajlib" and len(args) > 1 else base


def run_launcher_kill(fault: Fault, log: Path) -> Row:
    """`trajlib launch config/sim.toml` as its own process, SIGKILLed mid-walk."""
    from common.bus import free_udp_port
    from lcmtypes import driver_status_t, sim_state_t
    from .teleop import publish
    row = Row(fault.name, fault.expected)
    marks = {}
    ports = dict(LCM_PORT=free_udp_port(), CAN_PORT=free_udp_port(), MAV_PORT=free_udp_port())
    env_args = [f"--env={k}={v}" for k, v in {**ports, "COURSE": COURSE, "LOG": str(log.resolve())}.items()]
    url = f"udpm://239.255.76.67:{ports['LCM_PORT']}?ttl=0"
    launcher = subprocess.Popen([sys.executable, "-m", "tools.launch", str(SIM_LAUNCH), "-q", *env_args],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                env=dict(os.environ, LCM_DEFAULT_URL=url), start_new_session=True)
    bus = Bus(url)
    status = Latest(bus, "EXECUTOR_STATUS", executor_status_t)
    sim = Latest(bus, "SIM_STATE", sim_state_t)
    driver = Latest(bus, "DRIVER_STATUS", driver_status_t)
    bus.start()
    kids = []
    try:
        deadline = time.monotonic() + 60
        while (s := status.get()) is None or s.msg.reason != "standing":
            if time.monotonic() > deadline or launcher.poll() is not None:
                row.reaction = "the stack never stood"
                return row
            time.sleep(0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < fault.at:
            publish(bus, WALK_VX, 0.0, 0.0)
            time.sleep(0.05)
        kids = children_of(launcher.pid)
        marks = {"fault": now_utime()}
        launcher.kill()
        launcher.wait()
        time.sleep(3.0)                 # teleop stops here too: the executor stands if it lives
        left = [p for p in kids if alive(p)]
        names = [proc_name(p) for p in left]
        st = sim.get()
        height = st.msg.pos[2] if st is not None and time.monotonic() - st.recv_monotonic < 1.0 else None
        drv = driver.get()
        drv_age = None if drv is None else time.monotonic() - drv.recv_monotonic
        row.details = dict(children=len(kids), orphans=len(left), orphan_commands=names,
                           body_height=height, driver_status_age_s=drv_age)
        if left:
            row.reaction = (f"{len(left)} of {len(kids)} children left running (orphans: "
                            f"{', '.join(names)}); robot " +
                            ("standing" if height is not None and height > 0.1 else "down"))
        else:
            row.reaction = f"all {len(kids)} children gone"
        row.ok = not left
    finally:
        bus.close()
        for p in kids:          # the ones this run started, by pid: never a broad kill
            if alive(p):
                try:
                    os.killpg(p, signal.SIGINT if proc_name(p) == "lcm-logger" else signal.SIGTERM)
                except (ProcessLookupError, PermissionError):
                    pass
        end = time.monotonic() + 6
        while any(alive(p) for p in kids) and time.monotonic() < end:
            time.sleep(0.1)
        for p in kids:
            if alive(p):
                try:
                    os.killpg(p, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        if launcher.poll() is None:
            launcher.kill()
    check, _ = check_log(log, marks.get("fault")) if log.exists() else (None, None)
    row.log, row.check = (check.text() if check else "no log"), check
    row.load = os.getloadavg()[0]
    return row


# ---- the command ------------------------------------------------------------------------------

def table(rows: list[Row]) -> str:
    lines = ["| fault | expected | reaction (measured) | time (ms) | bound (ms) | walked (m) | fell | "
             "sink (m/s) | tilt (rad) | log | load | ok |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        def num(x, f="{:.0f}"):
            return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f.format(x)
        fell = "-" if r.fell is None else ("yes" if r.fell else "no")
        lines.append(f"| {r.fault} | {r.expected} | {r.reaction} | {num(r.time_ms)} | {num(r.bound_ms)} | "
                     f"{num(r.walked_m, '{:.2f}')} | {fell} | {num(r.sink_mps, '{:.2f}')} | "
                     f"{num(r.tilt_rad, '{:.2f}')} | {r.log} | {num(r.load, '{:.1f}')} | "
                     f"{'yes' if r.ok else 'NO'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    all_faults = faults()
    ap = argparse.ArgumentParser(
        prog="trajlib faults",
        description="Inject every fault into the real process stack on the simulator while the "
                    "robot walks (CAN loss, a silent actuator, mocap drop-outs, kill -9 of each "
                    "process and of the launcher) and print a table: the reaction and the time to "
                    "it against its bound, distance walked, falls, whether the recording survived "
                    "intact. Each run has its own LCM, CAN and MAVLink ports.")
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="run the faults whose name contains TEXT; repeatable "
                         f"(names: {'; '.join(f.name for f in all_faults)})".replace("%", "%%"))
    ap.add_argument("--short", action="store_true", help="the tests' form: shorter walks, the mocap "
                    "drop-outs and the kills of planner and mocap bridge one after the other in one stack")
    ap.add_argument("--out", default="out/faults", help="folder of the recordings (default %(default)s)")
    args = ap.parse_args(argv)
    chosen = [f for f in faults(args.short) if not args.only or any(t in f.name for t in args.only)]
    if not chosen:
        print(f"trajlib faults: no fault matches {args.only}", file=sys.stderr)
        return 2
    rows = []
    if args.short:      # the tests' form: the recoverable faults one after the other in one stack
        seq = [f for f in chosen if f.kind in SEQUENCE_KINDS]
        chosen = [f for f in chosen if f.kind not in SEQUENCE_KINDS]
        if seq:
            print(f"running: {'; '.join(f.name for f in seq)} ...", file=sys.stderr, flush=True)
            rows += run_sequence(seq, Path(args.out))
    for f in chosen:
        print(f"running: {f.name} ...", file=sys.stderr, flush=True)
        rows.append(run_fault(f, Path(args.out)))
        print(f"  {rows[-1].reaction}; {rows[-1].details}", file=sys.stderr, flush=True)
    print(table(rows))
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
