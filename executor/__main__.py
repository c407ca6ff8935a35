"""`trajlib executor` / `python -m executor`: the 100 Hz executor process.

A thin shell around executor.core.ExecutorCore: it subscribes to JOINT_STATE, BODY_POSE,
TELEOP, ESTOP and EXECUTOR_COMMAND, runs one core tick every 10 ms on absolute deadlines
(common.rate.RateLoop), publishes JOINT_COMMAND each tick and EXECUTOR_STATUS at 20 Hz.
Ages of the inputs are measured here, on the monotonic clock, and handed to the core as
numbers; the core never sees a socket or a clock.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading
import time

import numpy as np

from common.bus import Bus, Latest, now_utime
from common.config import positive_float
from common.errors import TrajlibError
from common.frames import Pose, quat_normalize
from common.rate import RateLoop, add_rt_priority_option, set_realtime
from common.logs import setup_logging
from lcmtypes import (body_pose_t, estop_t, executor_command_t, executor_status_t,
                      joint_state_t, teleop_t)

from .core import MODE_NAMES, ExecutorConfig, ExecutorCore, TickInput, warm_up
from .safety import SafetyConfig

log = logging.getLogger("executor")

FAULT_STALE = joint_state_t.FAULT_NO_REPLY | joint_state_t.FAULT_DISABLED
COMMANDS = ("stand", "walk", "limp", "reset")


def parse_args(argv):
    ap = argparse.ArgumentParser(
        prog="trajlib executor",
        description="The 100 Hz executor: stands the robot up, walks it under teleoperation "
                    "(a statically stable crawl with footholds chosen on the terrain map) and "
                    "keeps it safe (stale state: hold, then damp; ESTOP; tilt beyond 0.5 rad). "
                    "Reads JOINT_STATE, BODY_POSE, TELEOP, ESTOP, EXECUTOR_COMMAND; publishes "
                    "JOINT_COMMAND (100 Hz) and EXECUTOR_STATUS (20 Hz). LCM URL from "
                    "LCM_DEFAULT_URL.")
    ap.add_argument("--terrain", default="flat", help="terrain spec of the map the robot walks on "
                    "(common.terrain.load_terrain; default flat)")
    ap.add_argument("--terrain-dir", default=None, help="folder of the real LittleDog boards")
    ap.add_argument("--no-autostand", action="store_true",
                    help="stay limp until an EXECUTOR_COMMAND 'stand' (or 'walk') arrives")
    ap.add_argument("--rate", type=positive_float, default=100.0, help="tick rate, Hz (default 100)")
    ap.add_argument("--stale-ms", type=positive_float, default=50.0,
                    help="BODY_POSE or JOINT_STATE older than this: hold (default 50)")
    ap.add_argument("--damp-ms", type=positive_float, default=300.0,
                    help="... stale this long: damp (default 300)")
    ap.add_argument("--status-rate", type=positive_float, default=20.0, help="EXECUTOR_STATUS rate, Hz")
    add_rt_priority_option(ap, "delay a tick")
    ap.add_argument("--duration", type=positive_float, default=None, help="exit after this many seconds")
    return ap.parse_args(argv)


class Shell:
    def __init__(self, args):
        from common.terrain import load_terrain
        self.args = args
        terrain = load_terrain(args.terrain, args.terrain_dir)
        safety = SafetyConfig(stale_after=args.stale_ms / 1e3, damp_after=args.damp_ms / 1e3)
        config = ExecutorConfig(autostand=not args.no_autostand, safety=safety)
        warm_up(config, terrain)
        self.core = ExecutorCore(config, terrain=terrain)
        self.bus = Bus()
        self.joints = Latest(self.bus, "JOINT_STATE", joint_state_t)
        self.pose = Latest(self.bus, "BODY_POSE", body_pose_t)
        self.teleop = Latest(self.bus, "TELEOP", teleop_t)
        self._lock = threading.Lock()
        self._estop = (False, "")
        self._requests: list[str] = []
        self.bus.subscribe("ESTOP", estop_t, self._on_estop)
        self.bus.subscribe("EXECUTOR_COMMAND", executor_command_t, self._on_command)
        self.stop = threading.Event()
        self.loop = RateLoop(args.rate)
        self.seq = 0
        self.notes = 0                   # ticks whose command the safety post-check changed
        self._stats, self._stats_tick = None, 0
        self._last_note_log = -1e9

    def _on_estop(self, msg, _ch):
        with self._lock:
            if msg.stop:
                self._estop = (True, msg.reason or "ESTOP")
            elif self._estop[0]:
                self._estop = (False, "")
                self._requests.append("reset")

    def _on_command(self, msg, _ch):
        if msg.command not in COMMANDS:
            log.warning("EXECUTOR_COMMAND %r ignored: not one of %s", msg.command, COMMANDS)
            return
        with self._lock:
            self._requests.append(msg.command)

    def _input(self, t: float) -> TickInput:
        inp = TickInput(t=t)
        js = self.joints.get()
        if js is not None:
            m = js.msg
            inp.q, inp.qd = np.array(m.q), np.array(m.qd)
            faulted = any(f & FAULT_STALE for f in m.fault)
            inp.joint_age = np.inf if faulted else t - js.recv_monotonic
        bp = self.pose.get()
        if bp is not None:
            m = bp.msg
            try:
                inp.body = Pose(np.array(m.pos), quat_normalize(np.array(m.quat)))
                inp.pose_valid = bool(m.valid)
            except ValueError:
                inp.pose_valid = False
            inp.pose_age = t - bp.recv_monotonic
        tp = self.teleop.get()
        if tp is not None:
            inp.teleop = (tp.msg.vx, tp.msg.vy, tp.msg.yaw_rate)
            inp.teleop_age = t - tp.recv_monotonic
        with self._lock:
            inp.estop, inp.estop_reason = self._estop
            inp.request = self._requests.pop(0) if self._requests else None
        return inp

    def _publish_command(self, cmd):
        self.bus.publish("JOINT_COMMAND", cmd.to_lcm(now_utime(), self.seq))
        self.seq += 1

    def _publish_status(self, out, inp):
        # The percentiles cost a few milliseconds: once a second, not in every status tick.
        if self._stats is None or self.loop.ticks - self._stats_tick >= self.args.rate:
            self._stats, self._stats_tick = self.loop.stats(), self.loop.ticks
        s = self._stats
        m = executor_status_t()
        m.utime = now_utime()
        m.mode = out.mode
        m.mode_name = MODE_NAMES[out.mode]
        m.reason = out.reason
        m.step = out.step
        m.stance = [bool(x) for x in out.stance]
        m.body_pos = (inp.body.pos.tolist() if inp.body is not None else [0.0] * 3)
        m.pose_fresh = bool(inp.pose_valid and inp.pose_age <= self.core.cfg.safety.stale_after)
        m.joints_fresh = bool(inp.joint_age <= self.core.cfg.safety.stale_after)
        m.ticks, m.late_ticks = s.ticks, s.late_ticks
        m.period_mean_ms, m.period_p99_ms = s.period_mean * 1e3, s.period_p99 * 1e3
        m.period_err_p50_ms, m.period_err_p99_ms = s.period_err_p50 * 1e3, s.period_err_p99 * 1e3
        m.period_err_max_ms = s.period_err_max * 1e3
        m.compute_p50_ms = s.compute_p50 * 1e3
        m.compute_p99_ms, m.compute_max_ms = s.compute_p99 * 1e3, s.compute_max * 1e3
        self.bus.publish("EXECUTOR_STATUS", m)

    def run(self) -> int:
        # Everything built so far lives as long as the process: keep the collector off it,
        # so that its passes stay short enough for a 10 ms tick.
        gc.collect()
        gc.freeze()
        self.bus.start()
        every = max(1, int(round(self.args.rate / self.args.status_rate)))
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        last_mode = None
        while not self.stop.is_set():
            t = self.loop.wait()
            if t_end is not None and t >= t_end:
                break
            inp = self._input(t)
            out = self.core.tick(inp)
            self._publish_command(out.command)
            if out.mode != last_mode:
                log.info("mode %s: %s", MODE_NAMES[out.mode], out.reason)
                last_mode = out.mode
            if out.safety_note:
                self.notes += 1
                if t - self._last_note_log > 5.0:
                    log.warning("safety: %s (%d ticks so far)", out.safety_note, self.notes)
                    self._last_note_log = t
            if self.loop.ticks % every == 0:
                self._publish_status(out, inp)
        self._shutdown()
        s = self.loop.stats()
        log.info("stopped after %d ticks: %d late, %d overruns, period error p99 %.2f ms (max %.2f), "
                 "compute p99 %.2f ms (max %.2f)", s.ticks, s.late_ticks, s.overruns,
                 s.period_err_p99 * 1e3, s.period_err_max * 1e3, s.compute_p99 * 1e3, s.compute_max * 1e3)
        return 0

    def _shutdown(self):
        # Leave the robot damped, not holding a pose nobody watches; the driver's watchdog
        # would get there too, 50 ms later.
        from .safety import JointCommand
        for _ in range(3):
            self._publish_command(JointCommand.damping(self.core.cfg.safety.damp_kd))
            time.sleep(0.01)
        self.bus.close()


def main(argv=None) -> int:
    setup_logging()
    args = parse_args(sys.argv[1:] if argv is None else argv)
    set_realtime(args.rt_priority, log)
    try:
        shell = Shell(args)
    except (TrajlibError, OSError) as e:
        print(f"trajlib executor: {e}", file=sys.stderr)
        return 2

    def on_signal(_signum, _frame):
        shell.stop.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return shell.run()


if __name__ == "__main__":
    raise SystemExit(main())
