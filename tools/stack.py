"""Run the process stack of config/sim.toml on the simulator and drive it, from Python.

Used by `trajlib demo`, the full-stack tests and the walking benchmark: starts the launch
file with its own LCM, CAN and MAVLink ports (so that runs never hear each other), waits
until the executor stands, plays a teleop script, lets timed events happen (stop a
process, send an ESTOP), stops everything cleanly (the recorder finishes its log) and
returns where the log is.
"""

from __future__ import annotations

import io
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.bus import Bus, Latest, free_udp_port, now_utime
from common.config import CONFIG_DIR
from lcmtypes import estop_t, executor_status_t

from .launch import Launcher, load_launch_file
from .teleop import TeleopCommand, TeleopConfig, command_at, publish

SIM_LAUNCH = CONFIG_DIR / "sim.toml"


@dataclass
class StackRun:
    log: Path
    exit_code: int
    stood_after: float | None          # seconds from launch until the executor stood
    output: str
    events: list = field(default_factory=list)   # (seconds after walking began, what)


class Stack:
    def __init__(self, course: str, log: Path, terrain_dir: str | None = None,
                 launch_file: Path = SIM_LAUNCH, extra_env: dict | None = None):
        self.ports = dict(LCM_PORT=free_udp_port(), CAN_PORT=free_udp_port(), MAV_PORT=free_udp_port())
        env = {k: str(v) for k, v in self.ports.items()}
        env.update(COURSE=course, LOG=str(Path(log).resolve()))
        if terrain_dir:
            env["TRAJLIB_TERRAIN_DIR"] = str(terrain_dir)
        env.update(extra_env or {})
        self.log = Path(log)
        self.url = f"udpm://239.255.76.67:{self.ports['LCM_PORT']}?ttl=0"
        self.spec = load_launch_file(launch_file, extra_env=env)
        self.out = io.StringIO()
        self.launcher = Launcher(self.spec, out=self.out, colour=False)
        self._rc = None

    def pid(self, name: str) -> int:
        return [p for n, p in self.launcher.started if n == name][-1]

    def signal(self, name: str, sig=signal.SIGSTOP):
        os.killpg(self.pid(name), sig)

    def run(self, script: list[TeleopCommand], stand_timeout: float = 60.0,
            events: list | None = None, rate: float = TeleopConfig.rate, stop_when=None) -> StackRun:
        """Launch, wait until standing, play the script, fire events [(t, callable)], stop.

        Event times and script times count from when the executor first stood; stop_when
        (an EXECUTOR_STATUS message -> bool) ends the script early once it holds."""
        self.log.parent.mkdir(parents=True, exist_ok=True)
        thread = threading.Thread(target=self._launch, daemon=True)
        t_launch = time.monotonic()
        thread.start()
        bus = Bus(self.url)
        status = Latest(bus, "EXECUTOR_STATUS", executor_status_t)
        bus.start()
        stood = None
        fired = []
        try:
            while time.monotonic() - t_launch < stand_timeout and thread.is_alive():
                s = status.get()
                if s is not None and s.msg.mode_name == "stand" and s.msg.reason == "standing":
                    stood = time.monotonic() - t_launch
                    break
                time.sleep(0.05)
            if stood is not None:
                t0 = time.monotonic()
                pending = sorted(events or [], key=lambda e: e[0])
                end = script[-1].t
                k = 0
                while thread.is_alive():
                    t = time.monotonic() - t0
                    if t > end:
                        break
                    c = command_at(script, t)
                    publish(bus, c.vx, c.vy, c.yaw_rate)
                    while pending and pending[0][0] <= t:
                        when, action = pending.pop(0)
                        fired.append((round(t, 2), getattr(action, "__name__", str(action))))
                        action(self, bus)
                    s = status.get()
                    if stop_when is not None and not pending and s is not None and stop_when(s.msg):
                        fired.append((round(t, 2), "stop_when"))
                        time.sleep(0.5)            # the recording gets the last messages
                        break
                    k += 1
                    time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
        finally:
            bus.close()
            self.launcher.stop("script done")
            thread.join(timeout=30)
        return StackRun(self.log, self._rc if self._rc is not None else -1, stood,
                        self.out.getvalue(), fired)

    def _launch(self):
        self._rc = self.launcher.run()


def send_estop(stack: Stack, bus: Bus, reason: str = "test e-stop"):
    m = estop_t()
    m.utime, m.stop, m.reason = now_utime(), True, reason
    for _ in range(3):
        bus.publish("ESTOP", m)
