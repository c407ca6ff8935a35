"""`trajlib driver` / `python -m robot_driver`: the robot driver process (the shell).

Reads LCM JOINT_COMMAND (and ESTOP), sends MIT-mode CAN frames to the 12 actuators of
config/actuators.toml, turns their replies into LCM JOINT_STATE (one per round of replies)
and publishes DRIVER_STATUS at 10 Hz. The decisions live in robot_driver/driver.py; this
file owns LCM, the python-can buses (one receive thread per bus), timing and signals.

Timing: a command's frames go out as soon as it arrives (in the LCM thread); the main loop
sleeps until the core's next event (watchdog transition, round time-out, keep-alive at
--rate) so the 50 ms damping transition is not quantised to a tick.
"""

from __future__ import annotations

import argparse
import logging
import select
import signal
import sys
import threading
import time

import can

from common.auth import load_key
from common.bus import Bus, now_utime
from common.config import DEFAULT_ACTUATORS, load_actuators
from common.errors import TrajlibError
from common.logs import setup_logging
from common.rate import add_rt_priority_option, set_realtime
from lcmtypes import estop_t, joint_command_t

from .driver import Driver, DriverConfig, describe_faults

log = logging.getLogger("robot_driver")

SEND_TIMEOUT_S = 0.002   # a full transmit queue costs at most this, then counts as a CAN error


class DriverError(TrajlibError):
    """The driver cannot start or run (bus, configuration, actuators)."""


DEFAULTS = DriverConfig()

#: (flag, DriverConfig field, flag units per field unit, metavar, help): the command line
#: overrides DriverConfig, whose defaults are the only ones.
CONFIG_FLAGS = (
    ("--rate", "rate_hz", 1.0, "HZ", "rounds at least this often, also without commands (the "
     "firmware goes limp after 50 ms without a frame)"),
    ("--command-timeout-ms", "command_timeout_s", 1e3, "MS", "no valid command -> damping"),
    ("--limp-timeout-s", "limp_timeout_s", 1.0, "S", "no valid command -> limp"),
    ("--max-command-age-ms", "max_command_age_s", 1e3, "MS",
     "reject JOINT_COMMAND stamped longer ago than this (wall clock)"),
    ("--damping-kd", "damping_kd", 1.0, "KD", "kd of damping, N m s/rad"),
    ("--reply-timeout-ms", "reply_timeout_s", 1e3, "MS", "no reply for this long -> FAULT_NO_REPLY"),
    ("--round-timeout-ms", "round_timeout_s", 1e3, "MS",
     "publish JOINT_STATE when not all replies came within this"),
    ("--enable-timeout-ms", "enable_timeout_s", 1e3, "MS",
     "start-up: wait this long for each actuator's reply to enter-motor-mode"),
    ("--shutdown-damp-s", "shutdown_damp_s", 1.0, "S",
     "on SIGINT/SIGTERM send damping for this long before exit motor mode"),
)


def config_from_args(args) -> DriverConfig:
    """DriverConfig with the flags given on the command line (the others keep their default)."""
    given = {}
    for flag, fld, scale, _unit, _text in CONFIG_FLAGS:
        v = getattr(args, flag.lstrip("-").replace("-", "_"))
        if v is not None:
            given[fld] = v / scale
    return DriverConfig(**given)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="trajlib driver",
        description="Robot driver: LCM JOINT_COMMAND -> MIT-mode CAN frames to the 12 actuators; "
                    "actuator replies -> LCM JOINT_STATE (each round of replies), DRIVER_STATUS (10 Hz). "
                    "Watchdog: no valid command for --command-timeout-ms -> damping, for --limp-timeout-s -> "
                    "limp. SIGINT/SIGTERM: damping, then exit motor mode. LCM URL from LCM_DEFAULT_URL. "
                    "Schema and frame layout: docs/protocols.md.")
    ap.add_argument("--actuators", default=str(DEFAULT_ACTUATORS), metavar="PATH",
                    help="actuator table (default: config/actuators.toml)")
    ap.add_argument("--can-interface", help="override the interface of every bus (socketcan, udp_multicast, virtual)")
    ap.add_argument("--can-channel", help="override the channel of every bus (can0, 239.74.163.2, ...)")
    ap.add_argument("--can-port", type=int, help="override the udp_multicast port of every bus")
    ap.add_argument("--key-file", metavar="PATH",
                    help="shared key (hex, mode 600): accept only JOINT_COMMAND signed with it and fresh, "
                         "ESTOP release only when signed; ESTOP stop from anyone (default: no key, "
                         "docs/protocols.md)")
    ap.add_argument("--zero", action="store_true",
                    help="set the actuators' zero at their current position after enabling (never implicit)")
    for flag, fld, scale, unit, text in CONFIG_FLAGS:
        default = getattr(DEFAULTS, fld)
        shown = "0.8 / rate" if default is None else f"{default * scale:g}"
        ap.add_argument(flag, type=float, default=None, metavar=unit,
                        help=f"{text} (default {shown})")
    ap.add_argument("--require-all", action="store_true",
                    help="exit with an error when an actuator does not answer at start-up (default: run, "
                         "report it as FAULT_DISABLED and keep retrying)")
    add_rt_priority_option(ap, "delay the keep-alive")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many seconds (tests)")
    return ap


class DriverProcess:
    def __init__(self, args):
        self.args = args
        table = load_actuators(args.actuators)
        if args.can_interface or args.can_channel or args.can_port:
            table = table.with_bus(args.can_interface, args.can_channel, args.can_port)
        self.table = table
        key = load_key(args.key_file) if args.key_file else None   # "": a launch file's empty variable
        self.core = Driver(table, config_from_args(args), key=key)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.buses = {}       # bus name -> python-can bus (buses on the same wire share one object)
        self._opened = []     # (key, python-can bus, [names])
        self._threads = []
        self._last_send_error_log = -1e9
        self._last_release_log = -1e9

    # ---- CAN -----------------------------------------------------------------------------

    def open_buses(self):
        shared = {}
        for name, b in self.table.buses.items():
            key = (b.interface, b.channel, b.port if b.interface == "udp_multicast" else None)
            if key not in shared:
                try:
                    shared[key] = (b.open(), [])
                except TrajlibError as e:
                    raise DriverError(str(e)) from None
                self._opened.append((key, *shared[key]))
            shared[key][1].append(name)
            self.buses[name] = shared[key][0]
        log.info("CAN: %s", ", ".join(f"{'/'.join(n)} = {k[0]} {k[1]}" + (f" port {k[2]}" if k[2] else "")
                                      for k, _, n in self._opened))

    def send(self, frames):
        if not frames:
            return
        sent = errors = 0
        for f in frames:
            msg = can.Message(arbitration_id=f.can_id, data=f.data, is_extended_id=False)
            try:
                self.buses[f.bus].send(msg, timeout=SEND_TIMEOUT_S)
                sent += 1
            except (can.CanError, OSError) as e:   # full queue, bus off, interface down
                errors += 1
                t = time.monotonic()
                if t - self._last_send_error_log > 5.0:
                    self._last_send_error_log = t
                    log.warning("CAN send to %s (id %d) failed: %s", f.bus, f.can_id, e)
        with self.lock:
            self.core.on_sent(sent)
            if errors:
                self.core.on_can_error(errors)

    def _receive(self, bus, names):
        name = names[0]   # frames on a shared wire are attributed to its first bus name
        while not self.stop.is_set():
            try:
                msg = bus.recv(0.1)
            except (can.CanError, OSError, ValueError) as e:
                with self.lock:
                    self.core.on_can_error(1, garbage="unpack" in str(e))
                log.debug("CAN receive on %s: %s", name, e)
                time.sleep(0.001)
                continue
            if msg is None:
                continue
            now = time.monotonic()
            with self.lock:
                bus_name = name
                if len(names) > 1 and not msg.is_error_frame and len(msg.data) >= 1:
                    bus_name = self._owner(names, msg)
                self.core.on_frame(bus_name, msg.arbitration_id, msg.data, now, msg.is_error_frame,
                                   msg.is_remote_frame, msg.is_extended_id)
                state = self.core.take_state(now, now_utime())
            if state is not None:
                self.lcm.publish("JOINT_STATE", state)

    def _owner(self, names, msg):
        cid = msg.data[0] if msg.arbitration_id == 0 else msg.arbitration_id
        for n in names:
            if (n, cid) in self.core.index:
                return n
        return names[0]

    def start_receivers(self):
        for _key, bus, names in self._opened:
            t = threading.Thread(target=self._receive, args=(bus, names), name=f"can-rx:{names[0]}", daemon=True)
            t.start()
            self._threads.append(t)

    # ---- start-up and shutdown -----------------------------------------------------------

    def enable(self):
        """Enter motor mode actuator by actuator; each must reply within --enable-timeout-ms."""
        core, wait = self.core, self.core.cfg.enable_timeout_s
        for attempt in range(3):
            missing = [i for i in range(len(core.acts)) if not core.enabled[i]]
            for i in missing:
                with self.lock:
                    frames = core.enter_frames(time.monotonic(), [i])
                self.send(frames)
                t_end = time.monotonic() + wait
                while time.monotonic() < t_end and not core.enabled[i]:
                    time.sleep(0.0005)
        missing = [core.acts[i].name for i in range(len(core.acts)) if not core.enabled[i]]
        if missing:
            text = (f"no reply to enter-motor-mode from {len(missing)} actuator(s): {', '.join(missing)} "
                    f"(CAN ids {[core.acts[i].can_id for i in range(len(core.acts)) if not core.enabled[i]]})")
            if self.args.require_all:
                raise DriverError(text + "; check power and wiring, or run without --require-all")
            log.error("%s; running without them (FAULT_DISABLED) and retrying", text)
        else:
            log.info("all %d actuators in motor mode", len(core.acts))

    def zero(self):
        core = self.core
        joints = [i for i in range(len(core.acts)) if core.enabled[i]]
        with self.lock:
            frames = core.zero_frames(time.monotonic(), joints)
        self.send(frames)
        t_end = time.monotonic() + 0.2
        while time.monotonic() < t_end and not all(core.replied_to_zero[i] for i in joints):
            time.sleep(0.001)
        for i in joints:
            a = core.acts[i]
            if not core.replied_to_zero[i]:
                log.error("zero: no reply from %s", a.name)
            else:
                log.info("zero: %s set (reply p = %+.4f rad joint side)", a.name, core.q[i])

    def shutdown(self):
        """Damping for --shutdown-damp-s, then exit motor mode."""
        end = time.monotonic() + self.core.cfg.shutdown_damp_s
        period = self.core.cfg.period_s
        while True:
            with self.lock:   # LCM is no longer dispatched: no command can take over again
                frames = self.core.damping_frames()
            self.send(frames)
            if time.monotonic() >= end:
                break
            time.sleep(period)
        self.send(self.core.exit_frames())
        time.sleep(0.02)
        log.info("exit motor mode sent; frames sent %d, received %d, CAN errors %d, commands %d "
                 "(rejected %d, late %d)", self.core.c.frames_sent, self.core.c.frames_received,
                 self.core.c.can_errors, self.core.c.commands_received, self.core.c.commands_rejected,
                 self.core.c.commands_late)

    # ---- LCM -----------------------------------------------------------------------------

    def on_command(self, msg, _ch):
        now = time.monotonic()
        with self.lock:
            frames = self.core.on_command(msg, now, now_utime())
        self.send(frames)

    def on_estop(self, msg, _ch):
        with self.lock:
            refused = self.core.c.releases_rejected
            frames = self.core.on_estop(msg.stop, msg.reason, time.monotonic(), msg, now_utime())
            refused = self.core.c.releases_rejected > refused
        if frames:
            log.warning("ESTOP %s: %s", "on" if msg.stop else "off", msg.reason)
        if refused and time.monotonic() - self._last_release_log > 5.0:
            self._last_release_log = time.monotonic()   # a flood of forged releases: one line per 5 s
            log.warning("ESTOP release refused (%d so far): %s", self.core.c.releases_rejected,
                        self.core.last_release_reject)
        self.send(frames)

    def run(self) -> int:
        self.lcm = Bus()
        self.open_buses()
        self.start_receivers()
        self.enable()
        if self.args.zero:
            self.zero()
        self.lcm.subscribe("JOINT_COMMAND", joint_command_t, self.on_command)
        self.lcm.subscribe("ESTOP", estop_t, self.on_estop)
        if self.core.command_auth is not None:
            log.info("authentication: JOINT_COMMAND must be signed with the key of %s", self.args.key_file)
        with self.lock:
            self.core.started = True
        log.info("running: rounds at >= %.0f Hz, damping after %.0f ms, limp after %.2f s without "
                 "a valid JOINT_COMMAND", self.core.cfg.rate_hz, self.core.cfg.command_timeout_s * 1e3,
                 self.core.cfg.limp_timeout_s)
        t_stop = None if self.args.duration is None else time.monotonic() + self.args.duration
        next_status = time.monotonic()
        last_faults = None
        last_rejected, next_reject_log, reasons_logged = 0, 0.0, set()
        fd = self.lcm.fileno()
        while not self.stop.is_set():
            now = time.monotonic()
            if t_stop is not None and now >= t_stop:
                break
            with self.lock:
                t_next = self.core.next_event(now)
            timeout = min(max(t_next - now + 0.0002, 0.0), 0.02, max(next_status - now, 0.0))
            ready, _, _ = select.select([fd], [], [], timeout)
            if ready:
                self.lcm.drain(100)
            now = time.monotonic()
            with self.lock:
                before = self.core.watchdog
                frames = self.core.tick(now)
                state = self.core.take_state(now, now_utime())
                after = self.core.watchdog
            self.send(frames)
            if state is not None:
                self.lcm.publish("JOINT_STATE", state)
            if after != before:
                log.info("watchdog: %s -> %s", before, after)
            if now >= next_status:
                next_status = now + 0.1
                with self.lock:
                    self.core.c.decode_errors = sum(self.lcm.decode_errors.values())
                    status = self.core.status(now, now_utime())
                self.lcm.publish("DRIVER_STATUS", status)
                faults = tuple(status.fault)
                if faults != last_faults:
                    bad = [f"{a.name}: {describe_faults(f)}" for a, f in zip(self.core.acts, faults) if f]
                    log.info("faults: %s", "; ".join(bad) if bad else "none")
                    last_faults = faults
                if status.commands_rejected != last_rejected:
                    with self.lock:
                        reasons = dict(self.core.c.reject_reasons)
                    new = sorted(set(reasons) - reasons_logged)
                    if new or now >= next_reject_log:
                        # A reason seen for the first time at once, then one summary per 5 s.
                        log.warning("%d JOINT_COMMAND rejected so far (%s); not acted on; last: %s",
                                    status.commands_rejected,
                                    ", ".join(f"{k} {n}" for k, n in sorted(reasons.items())),
                                    status.last_rejected)
                        reasons_logged.update(new)
                        last_rejected, next_reject_log = status.commands_rejected, now + 5.0
        return 0

    def close(self):
        self.stop.set()
        for t in self._threads:
            t.join(timeout=0.5)
        for _key, bus, _names in self._opened:
            try:
                bus.shutdown()
            except Exception:  # shutting down: nothing left to do about it
                pass


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging()
    set_realtime(args.rt_priority, log)
    try:
        proc = DriverProcess(args)
    except (TrajlibError, ValueError) as e:
        print(f"trajlib driver: {e}", file=sys.stderr)
        return 2

    def on_signal(signum, _frame):
        log.info("%s: shutting down", signal.Signals(signum).name)
        proc.stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        status = proc.run()
    except (TrajlibError, OSError) as e:
        print(f"trajlib driver: {e}", file=sys.stderr)
        status = 1
    finally:
        if proc.buses:
            try:
                proc.shutdown()
            except Exception as e:   # never leave without trying exit motor mode; report why it failed
                log.error("shutdown: %s", e)
        proc.close()
    return status


if __name__ == "__main__":
    raise SystemExit(main())
