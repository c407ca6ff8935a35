"""`trajlib sim` / `python -m sim_bridge`: the MuJoCo LittleDog over the real wire protocols.

Stands in for the robot and the motion-capture system: 12 emulated MIT-mode actuators on a
python-can bus (default udp_multicast on loopback), the body pose as MAVLink ATT_POS_MOCAP
over UDP (default: where the mocap bridge listens, common.config.DEFAULT_MAVLINK), and
ground truth SIM_STATE on LCM (tests and tools only). The functional core is
sim_bridge.core.SimCore; this shell owns the sockets, the clock and the signals. See
docs/sim.md.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import math
import os
import queue
import select
import signal
import socket
import sys
import threading
import time

from common.config import DEFAULT_MAVLINK_HOST, REPO_ROOT
from common.errors import TrajlibError
from common.logs import setup_logging
from common.rate import add_rt_priority_option, set_realtime

from .canbus import BatchUdpMulticastBus, open_batch_bus
from .config import DEFAULT_SIM_CONFIG, SimConfig

log = logging.getLogger("sim_bridge")

DESCRIPTION = """\
MuJoCo simulator bridge: a LittleDog on a terrain height map that speaks the robot's and the
motion-capture system's wire protocols, so the driver, the mocap bridge and the executor run
unchanged against it.

Reads:     MIT-mode CAN frames for the actuators in --actuators (enter/exit motor mode, zero,
           PD set-points), on --can-interface/--can-channel (default udp_multicast on loopback).
Sends:     a CAN reply to every frame (to host id 0); MAVLink ATT_POS_MOCAP to --mavlink-out
           (NED frame of the [mocap] frame in --config); LCM SIM_STATE (ground truth, tests
           and tools only) to LCM_DEFAULT_URL.
The robot starts standing at --start, held there until the first command frame
([start] hold). Real time by default (--speed); the achieved real-time factor is logged.
"""


def parse_args(argv):
    # Defaults live in sim_bridge.config (SimConfig, overridden by --config); a flag left out
    # is None and leaves the configured value alone.
    d = SimConfig()
    ap = argparse.ArgumentParser(prog="trajlib sim", description=DESCRIPTION,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--terrain", default="flat", help="terrain spec (docs/terrain.md): a board, "
                    "a course 'flat,rocks1,...', 'real:B' or a .npz/.mat file (default flat)")
    ap.add_argument("--terrain-dir", help="folder of the real boards (default $TRAJLIB_TERRAIN_DIR)")
    ap.add_argument("--start", default=None, metavar="X,Y,YAW",
                    help=f"start pose on the terrain (default {d.start.x:g},<terrain y centre>,"
                         f"{d.start.yaw:g}: [start] of --config)")
    ap.add_argument("--actuators", default=None, help="actuator table (default config/actuators.toml)")
    ap.add_argument("--can-interface", help="python-can interface (udp_multicast, socketcan, virtual)")
    ap.add_argument("--can-channel", help="python-can channel (multicast group, can0, ...)")
    ap.add_argument("--can-port", type=int, help="udp_multicast port")
    ap.add_argument("--can-timeout-ms", type=float, help="firmware CAN time-out (default from the table)")
    ap.add_argument("--mavlink-out", default=None, metavar="HOST:PORT",
                    help=f"where ATT_POS_MOCAP goes (default {d.mocap.host}:{d.mocap.port})")
    ap.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --mavlink-out")
    ap.add_argument("--mocap-rate", type=float, metavar="HZ")
    ap.add_argument("--mocap-latency", type=float, metavar="S")
    ap.add_argument("--mocap-noise-pos", type=float, metavar="M")
    ap.add_argument("--mocap-noise-rot", type=float, metavar="RAD")
    ap.add_argument("--mocap-dropout", type=float, metavar="P")
    ap.add_argument("--mavlink-system-id", type=int)
    ap.add_argument("--can-drop", type=float, metavar="P", help="probability a CAN frame is lost")
    ap.add_argument("--dead-actuator", action="append", default=[], metavar="NAME_OR_INDEX",
                    help="an actuator that neither hears nor replies (repeatable)")
    ap.add_argument("--dead-after", type=float, metavar="S",
                    help="sim time at which the --dead-actuator ones stop "
                         f"(default {d.faults.dead_after:g}: from the start)")
    ap.add_argument("--speed", type=float,
                    help=f"1.0 real time, 0 as fast as possible (default {d.pacing.speed:g})")
    ap.add_argument("--duration", type=float, metavar="S", help="stop after this much sim time")
    ap.add_argument("--sim-state-rate", type=float, metavar="HZ",
                    help=f"SIM_STATE rate (default {d.sim_state.rate_hz:g})")
    ap.add_argument("--no-hold", action="store_true", help="do not hold the robot until the first command")
    ap.add_argument("--seed", type=int, help="seed of noise and faults")
    ap.add_argument("--config", default=None,
                    help=f"simulator configuration (default {DEFAULT_SIM_CONFIG.relative_to(REPO_ROOT)})")
    ap.add_argument("--snapshot", metavar="PNG", help="render the start pose to this PNG and carry on")
    add_rt_priority_option(ap, "slow the simulated robot below real time (hardware never lags)")
    return ap.parse_args(argv)


def mavlink_destination(text: str, allow_remote: bool):
    """Where ATT_POS_MOCAP goes: resolved, and on this machine unless allow_remote."""
    from common.config import parse_hostport
    host, port = parse_hostport(text, "--mavlink-out", default_host=DEFAULT_MAVLINK_HOST)
    try:
        addr = socket.gethostbyname(host)
    except OSError as e:
        raise TrajlibError(f"--mavlink-out {text!r}: cannot resolve {host}: {e}") from None
    if not ipaddress.ip_address(addr).is_loopback and not allow_remote:
        raise TrajlibError(f"--mavlink-out {text!r} is not a loopback address; traffic stays on this "
                           "machine unless --allow-remote is given")
    return addr, port


def build(args):
    """Everything that can fail on bad input, before any socket is opened."""
    from common.config import load_actuators
    from common.terrain import load_terrain

    from .config import actuator_index, load_sim_config
    from .core import SimCore

    cfg = load_sim_config(args.config or DEFAULT_SIM_CONFIG)
    cfg = cfg.replace("mocap", rate_hz=args.mocap_rate, latency_s=args.mocap_latency,
                      noise_pos=args.mocap_noise_pos, noise_rot=args.mocap_noise_rot,
                      dropout=args.mocap_dropout, system_id=args.mavlink_system_id)
    dead = tuple(cfg.faults.dead_actuators) + tuple(actuator_index(a) for a in args.dead_actuator)
    cfg = cfg.replace("faults", can_drop=args.can_drop, dead_actuators=dead, dead_after=args.dead_after)
    cfg = cfg.replace("pacing", speed=args.speed, seed=args.seed)
    cfg = cfg.replace("sim_state", rate_hz=args.sim_state_rate)
    cfg = cfg.replace("actuators", timeout_ms=args.can_timeout_ms)
    if args.no_hold:
        cfg = cfg.replace("start", hold=False)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise TrajlibError(f"--duration must be positive, got {args.duration}")
    host, port = mavlink_destination(args.mavlink_out or f"{cfg.mocap.host}:{cfg.mocap.port}",
                                args.allow_remote)
    table = load_actuators(args.actuators) if args.actuators else load_actuators()
    table = table.with_bus(args.can_interface, args.can_channel, args.can_port)
    terrain = load_terrain(args.terrain, args.terrain_dir)
    if args.start:
        try:
            parts = [float(v) for v in args.start.split(",")]
            if len(parts) != 3 or not all(math.isfinite(v) for v in parts):
                raise ValueError
        except ValueError:
            raise TrajlibError(f"--start {args.start!r}: expected X,Y,YAW (metres, radians)") from None
        x, y, yaw = parts
        cfg = cfg.replace("start", x=x, y=y, yaw=yaw)
    core = SimCore(terrain, table, cfg)
    return core, (host, port)


class Shell:
    #: Frames handled per batch between two physics steps at most, so that a flood of
    #: frames cannot starve the physics or keep the loop from seeing a stop request.
    DRAIN_LIMIT = 2000

    def __init__(self, core, mavlink_addr, duration=None, stop: threading.Event | None = None):
        from common.bus import Bus, now_utime

        from .mocap import MavlinkEncoder
        self.core = core
        self.cfg = core.cfg
        self.duration = duration
        self.stop = stop or threading.Event()
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.lcm = Bus()
        self.now_utime = now_utime
        core.stamp = lambda t: now_utime()
        self.mav_addr = mavlink_addr
        self.mav = MavlinkEncoder(self.cfg.mocap.system_id, self.cfg.mocap.component_id)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.buses = {}
        self.threads = []
        for name, bc in core.actuators.table.buses.items():
            try:
                self.buses[name] = open_batch_bus(name, bc) or bc.open()
            except Exception:
                # Nothing half-open is left behind: the buses opened so far, the MAVLink
                # socket and LCM are closed before the error (which names the bus) goes up.
                self.close()
                raise
        # Batch reads between physics steps where every bus offers them; otherwise python-can's
        # recv in a thread per bus (socketcan, virtual), frames through a queue.
        batch = all(isinstance(b, BatchUdpMulticastBus) for b in self.buses.values())
        self.batch = dict(self.buses) if batch else {}
        self._fds = [b.fileno() for b in self.batch.values()]
        self.threads = [] if batch else [
            threading.Thread(target=self._receive, args=(name, bus), daemon=True, name=f"can:{name}")
            for name, bus in self.buses.items()]
        from lcmtypes import sim_state_t
        self._state_msg = sim_state_t()
        self.sent_mocap = self.sent_states = 0
        self.send_errors = 0

    # -- I/O ----------------------------------------------------------------------

    def _receive(self, name, bus):
        # Daemonic; looks at the stop flag at least every 0.1 s.
        while not self.stop.is_set():
            try:
                msg = bus.recv(timeout=0.1)
            except Exception as e:  # a bus that went away: report, keep the sim running
                if not self.stop.is_set():
                    log.error("CAN bus %s: receive failed: %s", name, e)
                    self.stop.wait(0.5)
                continue
            if msg is not None:
                self.inbox.put((name, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                msg.is_remote_frame, msg.is_error_frame))

    def _send_reply(self, name, data):
        try:
            b = self.batch.get(name)
            if b is not None:
                b.send_reply(data)
            else:
                import can
                self.buses[name].send(can.Message(arbitration_id=0, data=data, is_extended_id=False))
        except Exception as e:
            self.send_errors += 1
            if self.send_errors <= 10 or self.send_errors % 1000 == 0:
                log.warning("CAN bus %s: reply not sent (%d so far): %s", name, self.send_errors, e)

    def _handle(self, frames):
        for name, data in self.core.handle_frames(frames):
            self._send_reply(name, data)

    def _drain(self, limit: int | None = None) -> int:
        """Handle the frames that have arrived (at most `limit`) as one batch at the current
        sim time; the number handled."""
        limit = self.DRAIN_LIMIT if limit is None else limit
        frames: list = []
        if self.batch:
            for b in self.batch.values():
                b.read_frames(frames, limit - len(frames))
        else:
            inbox = self.inbox
            while len(frames) < limit:
                try:
                    frames.append(inbox.get_nowait())
                except queue.Empty:
                    break
        if frames:
            self._handle(frames)
        return len(frames)

    def _wait_frames(self, timeout: float):
        """Block until a frame may have arrived or `timeout` passed (paced mode)."""
        if timeout <= 0:
            return
        if self.batch:
            try:
                select.select(self._fds, [], [], timeout)
            except InterruptedError:
                pass
        else:
            try:
                item = self.inbox.get(timeout=timeout)
            except queue.Empty:
                return
            self._handle([item])

    def _publish(self):
        core = self.core
        for pkt in core.pop_mocap():
            try:
                self.udp.sendto(self.mav.encode(pkt), self.mav_addr)
                self.sent_mocap += 1
            except OSError as e:
                self.send_errors += 1
                log.warning("MAVLink send failed: %s", e)
        for s in core.pop_states():
            self.lcm.publish("SIM_STATE", s.to_lcm(self._state_msg))   # one message, refilled
            self.sent_states += 1

    # -- loop ---------------------------------------------------------------------

    def run(self) -> int:
        core, cfg = self.core, self.cfg.pacing
        for t in self.threads:
            t.start()
        speed = cfg.speed
        dt = core.dt
        stop = self.stop
        log.info("sim running: terrain %s, start %s, dt %.4f s, speed %s, CAN %s%s, MAVLink -> %s:%d, LCM %s",
                 core.terrain.name or "?", core.start_pose.body.pos.round(3).tolist(), dt,
                 speed or "max", ", ".join(f"{b.interface}:{b.channel}:{b.port}"
                                           for b in core.actuators.table.buses.values()),
                 "" if self.batch else " (receive threads)", *self.mav_addr, self.lcm.url)
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        sim0 = core.time
        end_time = None if self.duration is None else sim0 + self.duration - 1e-9
        rep_wall, rep_sim = wall0, sim0
        slips = 0
        self._publish()
        while not stop.is_set():
            if end_time is not None and core.time >= end_time:
                break
            if speed > 0:
                target = wall0 + (core.time + dt - sim0) / speed
                while not stop.is_set():
                    self._drain()
                    remaining = target - time.monotonic()
                    if remaining <= 0:
                        break
                    self._wait_frames(min(remaining, 0.05))
                lag = time.monotonic() - target
                if lag > cfg.max_lag:
                    slips += 1
                    wall0 += lag      # give up catching up; sim time falls behind wall time
                    if slips == 1 or slips % 100 == 0:
                        log.warning("sim cannot keep up with speed %g: %.0f ms behind, re-anchored "
                                    "(%d times)", speed, lag * 1e3, slips)
            else:
                self._drain()
            if stop.is_set():
                break
            core.step()
            self._publish()
            now = time.monotonic()
            if now - rep_wall >= cfg.report_interval:
                rtf = (core.time - rep_sim) / (now - rep_wall)
                level = logging.WARNING if speed > 0 and rtf < 0.9 * speed else logging.INFO
                log.log(level, "sim t=%.1f s, real-time factor %.2f (target %s)%s", core.time, rtf,
                        speed or "max", "" if level == logging.INFO else ": cannot keep up")
                rep_wall, rep_sim = now, core.time
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        c = core.actuators.counters
        log.info("sim stopped at t=%.3f s after %.2f s wall, %.2f s CPU: real-time factor %.2f; CAN "
                 "frames %d (commands %d, replies %d, malformed %d, unknown id %d, dropped %d/%d, "
                 "timeouts %d, own replies heard %d); mocap sent %d dropped %d; SIM_STATE %d; "
                 "send errors %d", core.time, wall, cpu,
                 (core.time - sim0) / max(wall, 1e-9), c["frames"], c["commands"], c["replies"],
                 c["malformed"], c["unknown_id"], c["dropped_in"], c["dropped_out"], c["timeouts"],
                 c["host_frames"], self.sent_mocap, core.mocap.dropped, self.sent_states,
                 self.send_errors)
        return 0

    def close(self):
        self.stop.set()
        deadline = time.monotonic() + 0.5       # daemonic threads: never wait long for them
        for t in self.threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        for bus in self.buses.values():
            try:
                bus.shutdown()
            except Exception:
                pass
        self.udp.close()
        try:
            self.lcm.close()
        except Exception:
            pass


#: After the first SIGINT/SIGTERM the process is out within this many seconds whatever
#: the load: a watchdog ends it (status 0 once the loop has stopped) if teardown hangs.
SHUTDOWN_GRACE = 5.0


def install_signals(stop: threading.Event, state: dict):
    """SIGINT/SIGTERM: set `stop` (every loop of the shell looks at it) and arm a watchdog;
    a second signal exits at once."""
    def watchdog():
        if not stop.is_set():
            return
        log.warning("shutdown took more than %.0f s; exiting now", SHUTDOWN_GRACE)
        logging.shutdown()
        os._exit(0 if state.get("stopped") else 1)

    def on_signal(signum, _frame):
        if stop.is_set():                    # a second signal: out at once
            os._exit(128 + signum)
        stop.set()
        t = threading.Timer(SHUTDOWN_GRACE, watchdog)
        t.daemon = True
        t.start()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def main(argv=None) -> int:
    setup_logging()
    args = parse_args(sys.argv[1:] if argv is None else argv)
    stop, state = threading.Event(), {}
    if threading.current_thread() is threading.main_thread():
        install_signals(stop, state)         # before the (slow) build: a signal then is clean too
    if args.snapshot and "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl"     # headless offscreen GL; must precede importing mujoco
    try:
        core, addr = build(args)
    except TrajlibError as e:
        print(f"trajlib sim: {e}", file=sys.stderr)
        return 2
    if stop.is_set():
        return 0
    if args.snapshot:
        why = core.world.snapshot(args.snapshot)
        if why:
            log.warning("--snapshot %s: not written: %s", args.snapshot, why)
        else:
            log.info("snapshot written to %s", args.snapshot)
    set_realtime(args.rt_priority, log)     # before the shell's threads, which inherit it
    try:
        shell = Shell(core, addr, args.duration, stop=stop)
    except (TrajlibError, OSError) as e:
        print(f"trajlib sim: {e}", file=sys.stderr)
        return 2
    try:
        return shell.run()
    finally:
        state["stopped"] = True
        shell.close()


if __name__ == "__main__":
    raise SystemExit(main())
