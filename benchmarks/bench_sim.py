"""Simulator bridge real-time factor: the in-process core and the real process, unpaced and paced.

    trajlib bench sim [--seconds S] [--quick]

Every row carries the same load: the robot standing on PD set-points that a CAN client
sends at 100 Hz of *sim* time (12 command frames each time, what the driver sends; the
actuators' firmware sees 100 Hz of its own clock whatever the speed), with mocap and
SIM_STATE produced (in-process: dropped; the process: sent over UDP and LCM).

Rows:
- core (in-process): SimCore stepped in this process, frames as bytes, no sockets; on the
  four-board course and, when the real boards are present, on real:B,C,D,W; physics step
  2 ms (the configured one) and 1 ms.
- python -m sim_bridge over udp_multicast: the real process, with this benchmark as its
  CAN client on the other core: it follows the sim time from SIM_STATE (utime, sim_time
  read straight from the LCM bytes) and sends the 12 frames every 10 ms of sim time,
  reading the replies; --speed 0 at 2 ms and 1 ms, --speed 1.

Columns: sim seconds, wall seconds, CPU seconds (the simulator's: process_time of this
process for the core rows, of the sim's main loop for the process rows), real-time factor
by wall clock and by CPU time (sim seconds / CPU seconds: what an unloaded core would give),
the command rate the actuators saw (frames per actuator per second of sim time) and the
1-minute load average when the row ended. The machine is shared: wall-clock factors move
with the load, CPU-time factors much less.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import mit_protocol as mit
from common.bus import free_udp_port
from common.terrain import find_shared_terrain

COURSE = "flat,rocks1,logs1,steps1"
REAL_COURSE = "real:B,real:C,real:D,real:W"
REPO = Path(__file__).resolve().parents[1]
CMD_PERIOD = 0.01          # s of sim time between command rounds (the driver's 100 Hz)



def standing_commands(table, q):
    return [(a.can_id, mit.pack_command(a.to_motor(q[a.joint]), 0, 7.5, 0.32, 0, a.ranges))
            for a in table.actuators]


@dataclasses.dataclass
class Row:
    what: str
    terrain: str
    dt_ms: float
    speed: str
    sim_s: float
    wall_s: float
    cpu_s: float
    cmd_hz: float
    load: float
    note: str = ""

    def cells(self):
        rtf = self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")
        rtf_cpu = self.sim_s / self.cpu_s if self.cpu_s > 0 else float("nan")
        return (self.what, self.terrain, f"{self.dt_ms:g} ms", self.speed, f"{self.sim_s:.1f}",
                f"{self.wall_s:.2f}", f"{self.cpu_s:.2f}", f"{rtf:.1f}" if rtf < 5 else f"{rtf:.0f}",
                f"{rtf_cpu:.1f}" if rtf_cpu < 5 else f"{rtf_cpu:.0f}", f"{self.cmd_hz:.0f}",
                f"{self.load:.1f}", self.note)


HEAD = ("what", "terrain", "dt", "speed", "sim s", "wall s", "CPU s", "RTF wall", "RTF CPU",
        "cmd Hz", "load", "note")


def core_row(terrain, seconds, timestep=None, terrain_dir=None) -> Row:
    from sim_bridge.config import load_sim_config
    from sim_bridge.core import SimCore
    cfg = load_sim_config()
    if timestep is not None:
        cfg = dataclasses.replace(cfg, physics=dataclasses.replace(cfg.physics, timestep=timestep))
    core = SimCore.build(terrain, config=cfg, terrain_dir=terrain_dir)
    st = core.start_pose
    cmds = standing_commands(core.actuators.table, st.q)
    for can_id, _ in cmds:
        core.handle_can(can_id, mit.ENTER_MOTOR_MODE)
    every = max(1, int(round(CMD_PERIOD / core.dt)))
    n = int(round(seconds / core.dt))
    frames = [("main", can_id, data, False, False, False) for can_id, data in cmds]
    c0 = core.actuators.counters["commands"]
    t0, p0 = time.perf_counter(), time.process_time()
    for k in range(n):
        if k % every == 0:
            core.handle_frames(frames)
        core.step()
        core.pop_mocap()
        core.pop_states()
    wall, cpu = time.perf_counter() - t0, time.process_time() - p0
    sim = n * core.dt
    dz = abs(core.state().pos[2] - st.body.pos[2])
    cmd_hz = (core.actuators.counters["commands"] - c0) / 12 / sim
    return Row("core (in-process)", terrain, core.dt * 1e3, "max", sim, wall, cpu, cmd_hz,
               os.getloadavg()[0], "" if dz < 0.01 else f"body moved {dz * 1e3:.0f} mm")


class CanClient:
    """The benchmark's CAN client: 12 command frames every 10 ms of the simulator's time."""

    def __init__(self, port, lcm_url, table):
        import lcm
        from common.config import BusConfig
        from sim_bridge.canbus import open_batch_bus
        self.bus = open_batch_bus("bench", BusConfig("bench", port=port))
        self.lc = lcm.LCM(lcm_url)
        self.lc.subscribe("SIM_STATE", self._on_state)
        self.table = table
        self.sim_time = None
        self.rounds = self.replies = 0
        self._rx: list = []

    def _on_state(self, _channel, data):
        from lcmtypes import sim_state_t
        self.sim_time = sim_state_t.decode(data).sim_time

    def send(self, can_id, data):
        import can
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def _read(self):
        self._rx.clear()
        self.bus.read_frames(self._rx, 10_000)
        self.replies += sum(1 for f in self._rx if f[1] == 0)

    def run(self, proc, q, spin=True):
        cmds = standing_commands(self.table, q)
        next_t = None
        fd = self.lc.fileno()
        import select
        socks = [fd, self.bus.fileno()]
        k = 0
        while True:
            k += 1
            if k % 256 == 0 and proc.poll() is not None:
                break
            # Busy-polling: a client that sleeps in select is woken late on a loaded machine
            # (1 ms of wall time is 20 ms of sim time at a factor 20), and then the firmware
            # time-out (50 ms of sim time) makes the robot limp: a different simulation.
            r, _, _ = select.select(socks, [], [], 0 if spin and self.sim_time is not None else 0.05)
            if fd in r:
                while self.lc.handle_timeout(0) > 0:
                    pass
            self._read()
            t = self.sim_time
            if t is None:
                continue
            if next_t is None:
                for can_id, _ in cmds:
                    self.send(can_id, mit.ENTER_MOTOR_MODE)
                next_t = t
            if t >= next_t:
                for can_id, data in cmds:
                    self.send(can_id, data)
                self.rounds += 1
                # the next round at the next 10 ms of sim time (skipped ones are not sent late)
                next_t += CMD_PERIOD * max(1, math.floor((t - next_t) / CMD_PERIOD) + 1)

    def close(self):
        try:
            self.bus.shutdown()
        except Exception:
            pass


def process_row(terrain, seconds, speed, timestep=None, terrain_dir=None, spin=True) -> Row:
    from common.config import load_actuators
    from sim_bridge.core import SimCore
    lcm_url = f"udpm://239.255.76.67:{free_udp_port()}?ttl=0"
    can_port = free_udp_port()
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url)
    cmd = [sys.executable, "-m", "sim_bridge", "--terrain", terrain, "--speed", str(speed),
           "--duration", str(seconds), "--can-port", str(can_port),
           "--mavlink-out", f"127.0.0.1:{free_udp_port()}",
           # a client late by a few ms of wall time (a loaded machine) is 100 ms of sim time
           # late at a factor 20: keep the robot standing; "cmd Hz" says what was sent
           "--can-timeout-ms", "500"]
    tmp = None
    if timestep is not None:
        from sim_bridge.config import DEFAULT_SIM_CONFIG
        text = re.sub(r"(?m)^timestep\s*=.*$", f"timestep = {timestep}",
                      Path(DEFAULT_SIM_CONFIG).read_text())
        tmp = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
        tmp.write(text)
        tmp.close()
        cmd += ["--config", tmp.name]
    if terrain_dir:
        cmd += ["--terrain-dir", str(terrain_dir)]
    q = SimCore.build(terrain, terrain_dir=terrain_dir).start_pose.q     # the sim's own start
    table = load_actuators()
    client = CanClient(can_port, lcm_url, table)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        c0 = time.process_time()
        client.run(proc, q, spin=(speed == 0 and spin))
        client_cpu = time.process_time() - c0
        out = proc.communicate(timeout=600)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        client.close()
        if tmp:
            os.unlink(tmp.name)
    m = re.search(r"stopped at t=([\d.]+) s after ([\d.]+) s wall, ([\d.]+) s CPU.*?commands (\d+).*?"
                  r"timeouts (\d+)", out)
    if not m:
        return Row("python -m sim_bridge", terrain, (timestep or 0.002) * 1e3, "max" if speed == 0
                   else f"{speed:g}", 0, 0, 0, 0, os.getloadavg()[0], "failed: " + out[-300:])
    sim_end, wall, cpu, commands, timeouts = (float(m.group(i)) for i in range(1, 6))
    sim = float(seconds)
    note = f"client CPU {client_cpu:.2f} s" + (f", firmware time-outs {timeouts:.0f}" if timeouts else "")
    return Row("python -m sim_bridge (udp_multicast)", terrain, (timestep or 0.002) * 1e3,
               "max" if speed == 0 else f"{speed:g}", sim, wall, cpu, commands / 12 / sim,
               os.getloadavg()[0], note)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="trajlib bench sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=5.0, help="sim seconds per row (default 5)")
    ap.add_argument("--quick", action="store_true", help="1 s per row, course only")
    args = ap.parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    shared = find_shared_terrain()
    courses = [(COURSE, None)] + ([(REAL_COURSE, shared)] if shared and not args.quick else [])
    print(f"load average at start: {' '.join(f'{v:.1f}' for v in os.getloadavg())} "
          f"({os.cpu_count()} CPUs)", flush=True)
    rows = []

    def add(row):
        rows.append(row)
        print("  " + "  ".join(row.cells()), flush=True)
    for terrain, tdir in courses:
        for dt in (None, 0.001):
            add(core_row(terrain, secs, dt, tdir))
    for speed, dt in ((0, None), (0, 0.001), (1.0, None)):
        add(process_row(COURSE, secs, speed, dt))
    cells = [r.cells() for r in rows]
    widths = [max(len(str(c[i])) for c in cells + [HEAD]) for i in range(len(HEAD))]
    print()
    print("  ".join(h.ljust(w) for h, w in zip(HEAD, widths)).rstrip())
    print("  ".join("-" * w for w in widths))
    for c in cells:
        print("  ".join(str(v).ljust(w) for v, w in zip(c, widths)).rstrip())
    print(f"\n{secs:g} s of sim time per row; standing PD set-points as CAN frames at 100 Hz of sim "
          f"time; goal: 20 or more unpaced, 1.0 paced.\nload average at end: "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} ({os.cpu_count()} CPUs; shared machine: "
          f"RTF wall moves with the load, RTF CPU is sim s / the simulator's CPU s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
