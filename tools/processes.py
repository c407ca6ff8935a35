"""Running the driver and the simulator as real processes, for the process tests and the benchmarks.

Starts `python -m robot_driver` (and, where wanted, `python -m sim_bridge`) on a given LCM
URL and CAN port, records LCM channels and CAN frames with their time stamps, and
publishes JOINT_COMMAND. Test and benchmark scaffolding: no process package imports it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import can

from common.bus import Bus, now_utime
from common.bus import free_udp_port  # noqa: F401  (the tests import it from here)
from common.config import load_actuators
from common.model import standing_pose
from lcmtypes import driver_status_t, joint_command_t, joint_state_t, sim_state_t

REPO = Path(__file__).resolve().parents[1]
SIM_MAIN = REPO / "sim_bridge" / "__main__.py"


def commands_on_bus(frames, table=None):
    """[(timestamp, can_id, (p, v, kp, kd, t))] of the command frames among recorded frames."""
    from common import mit_protocol as mp
    by_id = {a.can_id: a for a in (table or load_actuators()).actuators}
    out = []
    for m in frames:
        if m.arbitration_id in by_id and len(m.data) == 8 and mp.classify(bytes(m.data)) == "command":
            out.append((m.timestamp, m.arbitration_id,
                        mp.unpack_command(bytes(m.data), by_id[m.arbitration_id].ranges)))
    return out


def sim_available() -> bool:
    return SIM_MAIN.exists()


def spawn(args, lcm_url, log_path=None):
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url, PYTHONUNBUFFERED="1")
    out = open(log_path, "w") if log_path else subprocess.DEVNULL
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)


def start_driver(lcm_url, can_port, *extra, log_path=None, rt_priority=20):
    """The driver on udp_multicast; SCHED_FIFO as on a robot PC (warns and runs without if refused)."""
    return spawn(["-m", "robot_driver", "--can-interface", "udp_multicast", "--can-port", str(can_port),
                  "--rt-priority", str(rt_priority), *map(str, extra)], lcm_url, log_path)



def start_sim(lcm_url, can_port, *extra, log_path=None, mavlink_port=None):
    """The simulator on flat ground; its MAVLink goes to a private loopback port."""
    return spawn(["-m", "sim_bridge", "--terrain", "flat", "--can-interface", "udp_multicast",
                   "--can-channel", "239.74.163.2", "--can-port", str(can_port), "--speed", "1",
                   "--mavlink-out", f"127.0.0.1:{mavlink_port or free_udp_port()}",
                   *map(str, extra)], lcm_url, log_path)


def stop(proc, timeout=5.0) -> int:
    """SIGTERM, wait; SIGKILL if it does not go. The exit code (or -9)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return -9
    return proc.returncode


class LcmRecorder:
    """Records JOINT_STATE, DRIVER_STATUS and SIM_STATE with their arrival (monotonic) times."""

    def __init__(self, url):
        self.bus = Bus(url)
        self.lock = threading.Lock()
        self.msgs = {"JOINT_STATE": [], "DRIVER_STATUS": [], "SIM_STATE": []}
        self.listeners = []
        for ch, t in (("JOINT_STATE", joint_state_t), ("DRIVER_STATUS", driver_status_t),
                      ("SIM_STATE", sim_state_t)):
            self.bus.subscribe(ch, t, self._on)
        self.bus.start()

    def _on(self, msg, ch):
        t = time.monotonic()
        with self.lock:
            self.msgs[ch].append((t, msg))
        for f in self.listeners:
            f(ch, t, msg)

    def get(self, ch, since=0.0):
        with self.lock:
            return [(t, m) for t, m in self.msgs[ch] if t >= since]

    def last(self, ch):
        with self.lock:
            return self.msgs[ch][-1][1] if self.msgs[ch] else None

    def wait_for(self, predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def publish_command(self, seq, q=None, kp=7.5, kd=0.3, mode=joint_command_t.MODE_PD, utime=None, tau=0.0):
        c = joint_command_t()
        c.utime = now_utime() if utime is None else utime
        c.seq, c.mode = seq, mode
        c.q_des = list(standing_pose() if q is None else q)
        c.qd_des = [0.0] * 12
        c.kp = [kp] * 12 if not hasattr(kp, "__len__") else list(kp)
        c.kd = [kd] * 12 if not hasattr(kd, "__len__") else list(kd)
        c.tau_ff = [tau] * 12
        self.bus.publish("JOINT_COMMAND", c)
        return c

    def close(self):
        self.bus.close()


class CanRecorder:
    """Every frame on a udp_multicast CAN port, with the kernel's receive time stamp."""

    def __init__(self, can_port, actuators=None):
        self.table = load_actuators(*(actuators,) if actuators else ()).with_bus(port=can_port)
        self.bus = next(iter(self.table.buses.values())).open()
        self.frames = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                m = self.bus.recv(0.05)
            except can.CanError:
                continue
            if m is not None:
                with self.lock:
                    self.frames.append(m)

    def get(self):
        with self.lock:
            return list(self.frames)

    def send(self, arbitration_id, data, **kw):
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **kw))

    def close(self):
        self._stop.set()
        self._t.join(1.0)
        self.bus.shutdown()
