"""`trajlib replay LOG`: the executor core in shadow mode over a recording, against its commands.

A regression check without a robot: the recording (lcm-logger's file, read with
lcm.EventLog) holds every tick's EXECUTOR_TICK, which names the tick's time on the
executor's clock and the latest accepted JOINT_STATE, BODY_POSE, TELEOP and PLAN (each
message's utime and when it arrived), the EXECUTOR_COMMAND the tick took and the e-stop
latch. For each tick the shadow core's input is rebuilt from the recorded messages through
executor.inputs.Inputs, the input builder of the process, at the recorded arrival times;
the core ticks, and its command is compared with the recorded JOINT_COMMAND of the same
tick (seq). The same core on the same inputs gives the same commands; a changed core shows
the first tick, field and joint where it differs.

A recording can lose messages (on a loaded machine the kernel drops multicast datagrams in
bursts, for every receiver at once). The shadow core cannot tick a tick the log lost, so
from the first gap on it is no longer in the process's state: the verdict counts the ticks
up to the first gap, and what differs after it is reported apart.

The executor's settings come from the executor's own options after LOG
(`trajlib replay run.lcmlog --terrain rocks1`): the recorded process's settings, or a
changed one to see what a change would have done.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import TrajlibError
from lcmtypes import estop_t, executor_command_t

log = logging.getLogger("replay")

FIELDS = ("mode", "q_des", "qd_des", "kp", "kd", "tau_ff")
SOURCES = ("JOINT_STATE", "BODY_POSE", "TELEOP")     # fed with their recorded arrival times
DEFAULT_TOLERANCE = 1e-9


class ReplayError(TrajlibError):
    """The log cannot be replayed: missing, unreadable, or without executor ticks."""


@dataclass
class Difference:
    seq: int
    t: float                      # s since the first tick, executor clock
    field: str
    joint: int                    # -1 for the mode
    recorded: float
    replayed: float

    def __str__(self):
        where = "" if self.joint < 0 else f"[{self.joint}]"
        return (f"tick {self.seq} ({self.t:.2f} s): {self.field}{where} recorded {self.recorded:.9g}, "
                f"replayed {self.replayed:.9g} (difference {abs(self.recorded - self.replayed):.3g})")


@dataclass
class ReplayReport:
    log: str
    ticks: int = 0                 # EXECUTOR_TICK records replayed
    compared: int = 0              # ... whose JOINT_COMMAND was in the log, before the first gap
    differing: int = 0             # ... with a command different beyond the tolerance
    max_difference: float = 0.0
    first: Difference | None = None
    gap_at: int | None = None      # seq of the first tick the log lost
    compared_after_gap: int = 0    # commands compared after it (the shadow core skipped ticks)
    differing_after_gap: int = 0
    first_after_gap: Difference | None = None
    first_seq: int = 0
    missing_ticks: int = 0         # gaps in the ticks' seq (the logger lost them)
    missing_inputs: int = 0        # ticks naming a message the log does not hold
    notes: list = field(default_factory=list)
    tolerance: float = DEFAULT_TOLERANCE

    @property
    def same(self) -> bool:
        return self.compared > 0 and self.differing == 0

    def lines(self) -> list[str]:
        out = [f"replay of {self.log}: {self.ticks} ticks, {self.compared} commands compared "
               + ("" if self.gap_at is None else f"up to the first gap (tick {self.gap_at}) ")
               + f"(tolerance {self.tolerance:g})"]
        if self.same:
            out.append(f"  the same commands for the same inputs (largest difference {self.max_difference:.3g})")
        else:
            out.append(f"  DIFFERENT: {self.differing} ticks differ, largest difference {self.max_difference:.3g}")
            if self.first is not None:
                out.append(f"  first difference: {self.first}")
        if self.missing_ticks or self.missing_inputs:
            out.append(f"  log gaps: {self.missing_ticks} ticks missing, {self.missing_inputs} ticks "
                       f"naming a message not in the log")
        if self.compared_after_gap:
            out.append(f"  after the first gap (not counted): {self.differing_after_gap} of "
                       f"{self.compared_after_gap} commands differ"
                       + (f", first {self.first_after_gap}" if self.first_after_gap else ""))
        out += [f"  note: {n}" for n in self.notes]
        return out


def read_recording(path) -> dict:
    """{channel: [(log utime, message)]} of what a replay needs."""
    from tools.runlog import read_log
    if not Path(path).is_file():
        raise ReplayError(f"no log at {path}")
    try:
        events = read_log(path, channels={"EXECUTOR_TICK", "JOINT_COMMAND", "PLAN", *SOURCES})
    except (OSError, ValueError) as e:
        raise ReplayError(f"{path} is not a readable LCM log: {e}") from e
    if not events.get("EXECUTOR_TICK"):
        raise ReplayError(f"{path} holds no EXECUTOR_TICK: it does not record an executor run")
    return events


def _by_utime(events) -> dict:
    index = {}
    for _, m in events:
        index.setdefault(int(m.utime), m)
    return index


class _Feeder:
    """Hands an Inputs what the recorded tick names, once each, at its recorded arrival time."""

    def __init__(self, inputs, events):
        self.inputs = inputs
        self.index = {ch: _by_utime(events.get(ch, [])) for ch in (*SOURCES, "PLAN")}
        self.fed = {}
        self.estop = (False, "")
        self.queued = []              # requests the feeder left in the Inputs queue (a reset)

    def feed(self, tick) -> bool:
        """Feed one tick's input; False when the log lacks a message the tick names."""
        ok = True
        for ch in SOURCES:
            name = ch.lower()
            key = (int(getattr(tick, f"{name}_utime")), float(getattr(tick, f"{name}_t")))
            if key[0] and self.fed.get(ch) != key:
                msg = self.index[ch].get(key[0])
                if msg is None:
                    ok = False
                    continue
                self.inputs.receive(ch, msg, key[1])
                self.fed[ch] = key
        u = int(tick.plan_utime)
        if u and self.fed.get("PLAN") != u:
            msg = self.index["PLAN"].get(u)
            if msg is None:
                ok = False
            else:
                self.inputs.receive("PLAN", msg, float(tick.t))
                self.fed["PLAN"] = u
        request = tick.request or None
        state = (bool(tick.estop), tick.estop_reason)
        clears = self.estop[0] and not state[0]
        if state[0] and state != self.estop:
            self._estop(True, tick.estop_reason, tick.t)
        if clears and request == "reset" and not self.queued:
            self._estop(False, "", tick.t)     # the clearing queues the reset this tick takes
            self.queued.append("reset")
            clears = False
        if self.queued:
            if self.queued[0] != request:
                ok = False
            self.queued.pop(0)
        elif request is not None:
            m = executor_command_t()
            m.utime, m.command = max(1, int(tick.utime)), request
            self.inputs.receive("EXECUTOR_COMMAND", m, float(tick.t))
        if clears:                             # its reset comes in a later tick
            self._estop(False, "", tick.t)
            self.queued.append("reset")
        self.estop = state
        return ok

    def _estop(self, stop, reason, t):
        m = estop_t()
        m.utime, m.stop, m.reason = 1, bool(stop), reason
        self.inputs.receive("ESTOP", m, float(t))


def replay(path, config=None, terrain=None, tolerance: float = DEFAULT_TOLERANCE) -> ReplayReport:
    """Run a shadow ExecutorCore (config, terrain: the recorded process's) over the ticks of the
    log at `path` and compare its commands with the recorded JOINT_COMMAND."""
    from executor.core import ExecutorConfig, ExecutorCore, warm_up
    from executor.inputs import Inputs

    events = read_recording(path)
    config = config or ExecutorConfig()
    warm_up(config, terrain)                  # as the process does before its first tick
    core = ExecutorCore(config, terrain=terrain)
    # As the process: steps planned between ticks (the crawl's do not depend on when).
    core.plan_in_background()
    inputs = Inputs()
    feeder = _Feeder(inputs, events)
    ticks = sorted((m for _, m in events["EXECUTOR_TICK"]), key=lambda m: m.seq)
    commands = {}
    for _, m in events.get("JOINT_COMMAND", []):
        commands.setdefault(int(m.seq), m)
    report = ReplayReport(str(path), tolerance=tolerance, first_seq=int(ticks[0].seq))
    if ticks[0].seq != 0:
        report.notes.append(f"the log begins at tick {ticks[0].seq}, not the executor's first: the "
                            "shadow core starts from limp where the process did not")
    t0 = float(ticks[0].t)
    prev = None
    for tick in ticks:
        if prev is not None and tick.seq == prev:
            continue                           # a duplicate in the log
        if prev is not None and tick.seq > prev + 1:
            report.missing_ticks += tick.seq - prev - 1
            if report.gap_at is None:
                report.gap_at = prev + 1
        prev = int(tick.seq)
        if not feeder.feed(tick):
            report.missing_inputs += 1
            if report.gap_at is None:
                report.gap_at = prev
        out = core.tick(inputs.tick_input(float(tick.t)))
        core.plan_ahead()
        report.ticks += 1
        rec = commands.get(int(tick.seq))
        if rec is None:
            continue
        worst, first = 0.0, None
        mine = out.command.to_lcm(0, 0)
        for name in FIELDS:
            a = np.atleast_1d(np.asarray(getattr(rec, name), float))
            b = np.atleast_1d(np.asarray(getattr(mine, name), float))
            d = np.abs(a - b)
            d[np.isnan(d)] = np.inf
            if d.max() > worst:
                worst = float(d.max())
            if first is None and d.max() > tolerance:
                j = int(np.argmax(d))
                first = Difference(int(tick.seq), float(tick.t) - t0, name, j if name != "mode" else -1,
                                   float(a[j]), float(b[j]))
        if report.gap_at is not None:
            report.compared_after_gap += 1
            if first is not None:
                report.differing_after_gap += 1
                report.first_after_gap = report.first_after_gap or first
            continue
        report.compared += 1
        report.max_difference = max(report.max_difference, worst)
        if first is not None:
            report.differing += 1
            report.first = report.first or first
    return report


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="trajlib replay",
        description="Replay a recorded executor run (an lcm-logger file with EXECUTOR_TICK and "
                    "JOINT_COMMAND) through the executor core in shadow mode and compare its "
                    "commands with the recorded ones: the same commands for the same inputs, or "
                    "the first tick, field and joint that differ. Options after LOG that this "
                    "tool does not know are the executor's own (trajlib executor --help), e.g. "
                    "--terrain: give the recorded process's. Exit status 0 same, 1 different, 2 error.")
    ap.add_argument("log", help="the LCM log (lcm-logger's file)")
    ap.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                    help="largest difference counted as equal (default %(default)g)")
    return ap.parse_known_args(argv)


def main(argv=None) -> int:
    from common.terrain import load_terrain
    from executor.__main__ import configs
    from executor.__main__ import parse_args as executor_args

    args, rest = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        shell, config = configs(executor_args(rest))
        terrain = load_terrain(shell.terrain, shell.terrain_dir)
        report = replay(args.log, config, terrain, args.tolerance)
    except TrajlibError as e:
        print(f"trajlib replay: {e}", file=sys.stderr)
        return 2
    print("\n".join(report.lines()))
    return 0 if report.same else 1


if __name__ == "__main__":
    raise SystemExit(main())
