"""`trajlib executor` / `python -m executor`: the 100 Hz executor process.

A thin shell around executor.core.ExecutorCore: it subscribes to JOINT_STATE, BODY_POSE,
TELEOP, ESTOP, EXECUTOR_COMMAND and PLAN (the library to play back), runs one core tick every 10 ms on absolute deadlines
(common.rate.RateLoop), publishes JOINT_COMMAND and EXECUTOR_TICK (the stance annotation) each
tick and EXECUTOR_STATUS at 20 Hz.
Every message goes to executor.inputs.Inputs with its arrival time on the monotonic clock;
it validates the message and builds each tick's TickInput, the same path the in-process
harness takes. The core never sees a socket or a clock.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass

from common.auth import Verifier, load_key, signer_from_file
from common.bus import Bus, now_utime
from common.config import positive_float
from common.errors import TrajlibError
from common.rate import RateLoop, add_rt_priority_option, set_realtime
from common.logs import setup_logging
from lcmtypes import (body_pose_t, estop_t, executor_command_t, executor_status_t,
                      joint_state_t, library_t, teleop_t)

from .core import MODE_NAMES, ExecutorConfig, ExecutorCore, TickInput, warm_up
from .gait import GAIT_PRESETS, GaitConfig
from .inputs import Inputs
from .safety import JointCommand

log = logging.getLogger("executor")

SUBSCRIPTIONS = {"JOINT_STATE": joint_state_t, "BODY_POSE": body_pose_t, "TELEOP": teleop_t,
                 "ESTOP": estop_t, "EXECUTOR_COMMAND": executor_command_t, "PLAN": library_t}
# The inputs EXECUTOR_TICK names (message utime, arrival time), so that `trajlib replay` can
# rebuild each tick's input from a recording.
SOURCES = ("JOINT_STATE", "BODY_POSE", "TELEOP", "PLAN")
ERROR_LOG_INTERVAL = 5.0          # s between warnings of repeated tick errors or safety notes
# The planning thread gives way when the next tick is due within YIELD_BEFORE (more than the
# longest stretch between two of the gait's yield points, about 2 ms), until TICK_ALLOWANCE
# after it has started (a tick computes about 0.7 ms).
YIELD_BEFORE = 0.0025             # s
TICK_ALLOWANCE = 0.0015           # s


@dataclass(frozen=True)
class ShellConfig:
    """The process's own settings; the core's are in ExecutorConfig and SafetyConfig."""
    rate: float = 100.0               # tick rate, Hz
    status_rate: float = 20.0         # EXECUTOR_STATUS rate, Hz
    terrain: str = "flat"             # terrain spec of the map the robot walks on
    terrain_dir: str | None = None    # folder of the real LittleDog boards


def parse_args(argv):
    shell, core, safety = ShellConfig(), ExecutorConfig(), ExecutorConfig().safety
    ap = argparse.ArgumentParser(
        prog="trajlib executor",
        description="The 100 Hz executor: stands the robot up, walks it under teleoperation "
                    "(a statically stable crawl with footholds chosen on the terrain map) and "
                    f"keeps it safe (stale state: hold, then damp; ESTOP; tilt beyond {safety.max_tilt:g} rad). "
                    "With EXECUTOR_COMMAND 'play' it walks the newest PLAN library (nearest-step "
                    "policy, spline transitions, the per-foot integral controller; planned steps by the crawl). "
                    "Reads JOINT_STATE, BODY_POSE, TELEOP, ESTOP, EXECUTOR_COMMAND, PLAN (each message's "
                    "values checked; bad ones are counted in EXECUTOR_STATUS and never acted on); "
                    f"publishes JOINT_COMMAND and EXECUTOR_TICK ({shell.rate:g} Hz) and EXECUTOR_STATUS "
                    f"({shell.status_rate:g} Hz). "
                    "LCM URL from LCM_DEFAULT_URL.")
    ap.add_argument("--terrain", default=shell.terrain, help="terrain spec of the map the robot walks on "
                    f"(common.terrain.load_terrain; default {shell.terrain})")
    ap.add_argument("--terrain-dir", default=shell.terrain_dir, help="folder of the real LittleDog boards")
    ap.add_argument("--no-autostand", action="store_true", default=not core.autostand,
                    help="stay limp until an EXECUTOR_COMMAND 'stand' (or 'walk') arrives")
    ap.add_argument("--rate", type=positive_float, default=shell.rate, help=f"tick rate, Hz (default {shell.rate:g})")
    ap.add_argument("--stale-ms", type=positive_float, default=safety.stale_after * 1e3,
                    help=f"BODY_POSE or JOINT_STATE older than this: hold (default {safety.stale_after * 1e3:g})")
    ap.add_argument("--damp-ms", type=positive_float, default=safety.damp_after * 1e3,
                    help=f"... stale this long: damp (default {safety.damp_after * 1e3:g})")
    ap.add_argument("--status-rate", type=positive_float, default=shell.status_rate,
                    help=f"EXECUTOR_STATUS rate, Hz (default {shell.status_rate:g})")
    ap.add_argument("--key-file", metavar="PATH", default=None,
                    help="shared key (hex, mode 600): sign every JOINT_COMMAND for a driver that "
                         "requires it, and clear an e-stop only on a signed ESTOP release "
                         "(docs/protocols.md; default: unsigned)")
    add_rt_priority_option(ap, "delay a tick")
    ap.add_argument("--gait", choices=sorted(GAIT_PRESETS), default="crawl",
                    help="walking controller (executor.gait.GAIT_PRESETS; docs/executor.md): crawl stops the "
                         "body for each leg, flow moves it through the swings (default %(default)s)")
    ap.add_argument("--duration", type=positive_float, default=None, help="exit after this many seconds")
    return ap.parse_args(argv)


def configs(args) -> tuple[ShellConfig, ExecutorConfig]:
    """The shell's and the core's settings from the parsed command line."""
    shell = ShellConfig(rate=args.rate, status_rate=args.status_rate, terrain=args.terrain,
                        terrain_dir=args.terrain_dir)
    base = ExecutorConfig()
    safety = dataclasses.replace(base.safety, stale_after=args.stale_ms / 1e3, damp_after=args.damp_ms / 1e3)
    gait = GaitConfig(**GAIT_PRESETS[getattr(args, "gait", "crawl")])
    return shell, dataclasses.replace(base, autostand=not args.no_autostand, safety=safety, gait=gait)


class Shell:
    def __init__(self, args, clock=time.monotonic):
        from common.terrain import load_terrain
        self.args = args
        self.shell_cfg, config = configs(args)
        terrain = load_terrain(self.shell_cfg.terrain, self.shell_cfg.terrain_dir)
        warm_up(config, terrain)
        self.core = ExecutorCore(config, terrain=terrain)
        self.core.plan_in_background()
        self._planner_ident = None
        self.core.gait.yield_point = self._give_way
        self.planned = threading.Event()   # set after each tick: the planning thread looks ahead
        self._status_due = None            # (output, input) of the tick whose status is due
        self.plan_errors = 0
        self.clock = clock                 # arrival times of messages, on the ticks' clock
        verifier = Verifier(load_key(args.key_file), "ESTOP") if args.key_file else None
        self.inputs = Inputs(release_verifier=verifier)
        self.signer = signer_from_file(args.key_file)   # None: commands go unsigned
        self._lock = threading.Lock()      # a tick's input and the sources it names agree
        self._sources, self.tick_sources = {}, {}
        self.bus = Bus()
        for channel, msg_type in SUBSCRIPTIONS.items():
            self.bus.subscribe(channel, msg_type, self._on_message)
        self.stop = threading.Event()
        self.loop = RateLoop(self.shell_cfg.rate)
        self.seq = 0
        self.notes = 0                   # ticks whose command the safety post-check changed
        self._stats, self._stats_tick = None, 0
        self._last_note_log = -1e9
        self._last_error_log = -1e9

    def _on_message(self, msg, channel):
        t = self.clock()
        if channel == "PLAN":            # decoding a plan takes milliseconds: not under the lock
            if self.inputs.receive(channel, msg, t) is None:
                with self._lock:
                    self._sources[channel] = (msg.utime, t)
            return
        with self._lock:
            if self.inputs.receive(channel, msg, t) is None and channel in SOURCES:
                self._sources[channel] = (msg.utime, t)

    def tick_input(self, t: float) -> TickInput:
        with self._lock:
            self.tick_sources = dict(self._sources)
            return self.inputs.tick_input(t)

    def _publish_command(self, cmd, out=None, inp=None):
        utime = now_utime()
        msg = cmd.to_lcm(utime, self.seq)
        if self.signer is not None:
            self.signer.sign("JOINT_COMMAND", msg)
        self.bus.publish("JOINT_COMMAND", msg)
        if out is not None:
            self.bus.publish("EXECUTOR_TICK", out.annotation(utime, self.seq, inp, self.tick_sources))
        self.seq += 1

    def _refresh_stats(self):
        """The timing percentiles, once a second (about 1 ms of work: the planning thread
        does it, not a tick, where it was the 1 % of ticks at the compute p99)."""
        if self._stats is None or self.loop.ticks - self._stats_tick >= self.shell_cfg.rate:
            self._stats, self._stats_tick = self.loop.stats(), self.loop.ticks

    def publish_status(self, out, inp):
        if self._stats is None:
            self._refresh_stats()
        s = self._stats
        m = executor_status_t()
        m.utime = now_utime()
        m.mode = out.mode
        m.mode_name = MODE_NAMES[out.mode]
        m.reason = out.reason
        m.step = out.step
        m.stance = [bool(x) for x in out.stance]
        m.body_pos = (inp.body.pos.tolist() if inp is not None and inp.body is not None else [0.0] * 3)
        stale_after = self.core.cfg.safety.stale_after
        m.pose_fresh = bool(inp is not None and inp.pose_valid and inp.pose_age <= stale_after)
        m.joints_fresh = bool(inp is not None and inp.joint_age <= stale_after)
        m.ticks, m.late_ticks = s.ticks, s.late_ticks
        m.period_mean_ms, m.period_p99_ms = s.period_mean * 1e3, s.period_p99 * 1e3
        m.period_err_p50_ms, m.period_err_p99_ms = s.period_err_p50 * 1e3, s.period_err_p99 * 1e3
        m.period_err_max_ms = s.period_err_max * 1e3
        m.compute_p50_ms = s.compute_p50 * 1e3
        m.compute_p99_ms, m.compute_max_ms = s.compute_p99 * 1e3, s.compute_max * 1e3
        bad = self.inputs.bad
        m.bad_messages = self.inputs.bad_total
        m.bad_joint_state, m.bad_body_pose, m.bad_teleop = bad["JOINT_STATE"], bad["BODY_POSE"], bad["TELEOP"]
        m.bad_estop, m.bad_command = bad["ESTOP"], bad["EXECUTOR_COMMAND"]
        m.last_bad_message = self.inputs.last_bad
        m.tick_errors, m.last_tick_error = self.core.tick_errors, self.core.last_tick_error
        m.plan_id = self.core.plan_id
        self.bus.publish("EXECUTOR_STATUS", m)

    def _give_way(self):
        """The gait's yield point (executor/gait.py): on the planning thread, when the next
        tick is due within YIELD_BEFORE, sleep until it has run (its compute is well under
        TICK_ALLOWANCE), so that the two never contend for the interpreter in a tick."""
        if threading.get_ident() != self._planner_ident:
            return
        now = time.monotonic()
        due = self.loop.next_start(now) - now
        if due < YIELD_BEFORE:
            time.sleep(max(due, 0.0) + TICK_ALLOWANCE)

    def _planning(self):
        """The planning thread: after each tick, EXECUTOR_STATUS when it is due and the gait's
        next steps (executor/gait.py, executor/flow.py). The tick only samples what is
        planned, so its compute stays well inside the period; a short switch interval gives
        the GIL back to the tick within 0.5 ms."""
        self._planner_ident = threading.get_ident()
        while not self.stop.is_set():
            if not self.planned.wait(0.1):
                continue
            self.planned.clear()
            self._refresh_stats()
            due, self._status_due = self._status_due, None
            if due is not None:
                try:
                    self.publish_status(*due)
                except Exception as e:      # one status lost; the next is due 50 ms later
                    log.error("EXECUTOR_STATUS not published: %s: %s", type(e).__name__, e)
            try:
                self.core.plan_ahead()
            except Exception as e:      # the gait holds on four feet without new steps
                self.plan_errors += 1
                if self.plan_errors == 1 or self.plan_errors % 100 == 0:
                    log.error("planning ahead failed (%d so far): %s: %s", self.plan_errors, type(e).__name__, e)

    def run(self) -> int:
        # Everything built so far lives as long as the process: keep the collector off it,
        # so that its passes stay short enough for a 10 ms tick.
        gc.collect()
        gc.freeze()
        sys.setswitchinterval(0.0005)
        planner = threading.Thread(target=self._planning, name="plan-ahead", daemon=True)
        planner.start()
        self.bus.start()
        every = max(1, int(round(self.shell_cfg.rate / self.shell_cfg.status_rate)))
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        last_mode = None
        while not self.stop.is_set():
            t = self.loop.wait()
            if t_end is not None and t >= t_end:
                break
            inp, out = self.step(t)
            self._publish_command(out.command, out, inp)
            if out.mode != last_mode:
                log.info("mode %s: %s", MODE_NAMES[out.mode], out.reason)
                last_mode = out.mode
            self._report(t, out)
            if self.loop.ticks % every == 0:
                self._status_due = (out, inp)     # published by the planning thread, off the tick
            # Last: the planning thread, woken, would take the interpreter for up to the
            # switch interval in the middle of the tick's own work.
            self.planned.set()
        # The planning thread publishes too (EXECUTOR_STATUS): it ends before the bus closes.
        self.stop.set()
        planner.join(timeout=0.2)
        self._shutdown()
        s = self.loop.stats()
        log.info("stopped after %d ticks: %d late, %d overruns, period error p99 %.2f ms (max %.2f), "
                 "compute p99 %.2f ms (max %.2f)", s.ticks, s.late_ticks, s.overruns,
                 s.period_err_p99 * 1e3, s.period_err_max * 1e3, s.compute_p99 * 1e3, s.compute_max * 1e3)
        return 0

    def step(self, t: float):
        """One tick: the input from the latest messages, the core's output. Never raises: a
        failure outside the core's own guard (building the input) damps the same way."""
        try:
            inp = self.tick_input(t)
        except Exception as e:          # a bad value must not end the loop
            return None, self.core.fail(f"tick input failed: {type(e).__name__}: {e}")
        return inp, self.core.tick(inp)

    def _report(self, t: float, out) -> None:
        if out.error and t - self._last_error_log > ERROR_LOG_INTERVAL:
            log.error("%s (%d ticks so far); damping", out.error, self.core.tick_errors)
            self._last_error_log = t
        if out.safety_note:
            self.notes += 1
            if t - self._last_note_log > ERROR_LOG_INTERVAL:
                log.warning("safety: %s (%d ticks so far)", out.safety_note, self.notes)
                self._last_note_log = t

    def _shutdown(self):
        # Leave the robot damped, not holding a pose nobody watches; the driver's watchdog
        # would get there too, 50 ms later.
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
