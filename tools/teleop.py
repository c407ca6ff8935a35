"""`trajlib teleop`: TELEOP messages from a gamepad or from a script, for reproducible runs.

The paper's demonstrations were driven "with a joystick together with inverse kinematics";
here the executor does the inverse kinematics and the crawl, and this tool only says how
fast to go: TELEOP (vx, vy, yaw_rate in the body frame) at 20 Hz or more.

A script is a text file of timed commands, one per line, `t vx vy yaw_rate` (seconds from
the start, m/s, m/s, rad/s), `#` starts a comment; each command holds until the next. The
last line's time is when the script ends (give it zero velocities to stop the robot).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from common.auth import signer_from_file
from common.bus import Bus, now_utime
from common.config import positive_float
from common.errors import ConfigError, TrajlibError
from lcmtypes import estop_t, executor_command_t, teleop_t

log = logging.getLogger("teleop")

#: Script velocities beyond these are refused as typing errors (LittleDog crawls at cm/s).
MAX_SCRIPT_SPEED = 0.5      # m/s, |vx| and |vy|
MAX_SCRIPT_YAW_RATE = 2.0   # rad/s


@dataclass(frozen=True)
class TeleopConfig:
    """The settings of `trajlib teleop`; the command line takes its defaults from here."""

    rate: float = 20.0        # TELEOP messages per second (the executor wants 20 Hz or more)
    delay: float = 0.0        # seconds to wait before the script starts
    max_v: float = 0.08       # joystick full-stick speed, m/s (above the crawl's top speed)
    max_yaw: float = 0.4      # joystick full-stick yaw rate, rad/s
    deadzone: float = 0.1     # stick deflection read as zero (worn sticks do not rest at 0)


@dataclass(frozen=True)
class TeleopCommand:
    t: float
    vx: float
    vy: float
    yaw_rate: float


def parse_script(text: str, source: str = "<script>") -> list[TeleopCommand]:
    cmds = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 4:
            raise ConfigError(f"{source}:{n}: expected 't vx vy yaw_rate', got {line!r}")
        try:
            t, vx, vy, wz = (float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"{source}:{n}: not numbers: {line!r}") from None
        if not all(map(lambda v: v == v and abs(v) != float("inf"), (t, vx, vy, wz))):
            raise ConfigError(f"{source}:{n}: NaN or infinite value in {line!r}")
        if cmds and t < cmds[-1].t:
            raise ConfigError(f"{source}:{n}: time {t} goes backwards (previous {cmds[-1].t})")
        if abs(vx) > MAX_SCRIPT_SPEED or abs(vy) > MAX_SCRIPT_SPEED or abs(wz) > MAX_SCRIPT_YAW_RATE:
            raise ConfigError(f"{source}:{n}: velocity beyond |v| {MAX_SCRIPT_SPEED:g} m/s, "
                              f"|yaw rate| {MAX_SCRIPT_YAW_RATE:g} rad/s: {line!r}")
        cmds.append(TeleopCommand(t, vx, vy, wz))
    if not cmds:
        raise ConfigError(f"{source}: no commands")
    return cmds


def load_script(path) -> list[TeleopCommand]:
    path = Path(path)
    try:
        return parse_script(path.read_text(), str(path))
    except FileNotFoundError:
        raise ConfigError(f"{path}: teleop script not found") from None


def command_at(script: list[TeleopCommand], t: float) -> TeleopCommand:
    """The command in force at time t (zero before the first)."""
    cur = TeleopCommand(0.0, 0.0, 0.0, 0.0)
    for c in script:
        if c.t <= t:
            cur = c
        else:
            break
    return cur


def publish(bus: Bus, vx: float, vy: float, wz: float):
    m = teleop_t()
    m.utime = now_utime()
    m.vx, m.vy, m.yaw_rate = float(vx), float(vy), float(wz)
    bus.publish("TELEOP", m)


class Joystick:
    """A gamepad through pygame: left stick forward/sideways, right stick yaw.

    pygame is not a dependency of the project (robot PCs often have no gamepad); install it
    with `.venv/bin/pip install pygame` where you use one.
    """

    def __init__(self, index: int = 0, max_v: float = TeleopConfig.max_v,
                 max_yaw: float = TeleopConfig.max_yaw, deadzone: float = TeleopConfig.deadzone):
        try:
            import os
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
            import pygame
        except ImportError:
            raise ConfigError("--joystick needs pygame: .venv/bin/pip install pygame") from None
        pygame.init()
        pygame.joystick.init()
        if pygame.joystick.get_count() <= index:
            raise ConfigError(f"no gamepad #{index} found ({pygame.joystick.get_count()} connected)")
        self.pg = pygame
        self.js = pygame.joystick.Joystick(index)
        self.js.init()
        self.max_v, self.max_yaw, self.dead = max_v, max_yaw, deadzone

    def read(self) -> tuple[float, float, float]:
        self.pg.event.pump()

        def axis(i):
            a = self.js.get_axis(i) if self.js.get_numaxes() > i else 0.0
            return 0.0 if abs(a) < self.dead else a
        # Stick forward is negative on every common gamepad.
        return (-axis(1) * self.max_v, -axis(0) * self.max_v, -axis(3) * self.max_yaw)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="trajlib teleop",
        description="Publish TELEOP (body-frame velocity commands for the executor) from a "
                    "gamepad or a timed script; or send one ESTOP / EXECUTOR_COMMAND.")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--script", help="timed commands 't vx vy yaw_rate' per line")
    src.add_argument("--joystick", action="store_true", help="a gamepad (needs pygame)")
    src.add_argument("--estop", metavar="REASON", help="send ESTOP stop=true and exit")
    src.add_argument("--release", action="store_true", help="send ESTOP stop=false (reset) and exit")
    src.add_argument("--command", choices=("stand", "walk", "limp", "reset"),
                     help="send one EXECUTOR_COMMAND and exit")
    d = TeleopConfig()
    ap.add_argument("--key-file", metavar="PATH",
                    help="shared key of the driver (hex, mode 600): sign the ESTOP, so that a release "
                         "is obeyed (a stop is obeyed unsigned too); docs/protocols.md")
    ap.add_argument("--rate", type=positive_float, default=d.rate, help="TELEOP rate, Hz (default %(default)s)")
    ap.add_argument("--delay", type=float, default=d.delay,
                    help="seconds to wait before the script starts (default %(default)s)")
    ap.add_argument("--max-v", type=float, default=d.max_v,
                    help="joystick full-stick speed, m/s (default %(default)s)")
    args = ap.parse_args(argv)
    try:
        bus = Bus()
        if args.estop is not None or args.release:
            signer = signer_from_file(args.key_file)
            for _ in range(3):                     # UDP: say it more than once
                m = estop_t()
                m.utime, m.stop, m.reason = now_utime(), args.estop is not None, args.estop or "released"
                if signer is not None:
                    signer.sign("ESTOP", m)         # each copy its own sequence: none is a replay
                bus.publish("ESTOP", m)
                time.sleep(0.02)
            return 0
        if args.command:
            m = executor_command_t()
            m.utime, m.command = now_utime(), args.command
            bus.publish("EXECUTOR_COMMAND", m)
            return 0
        script = load_script(args.script) if args.script else None
        stick = Joystick(max_v=args.max_v) if args.joystick else None
    except TrajlibError as e:
        print(f"trajlib teleop: {e}", file=sys.stderr)
        return 2
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    time.sleep(args.delay)
    period = 1.0 / args.rate
    t0 = time.monotonic()
    k = 0
    last = None
    while not stop["now"]:
        t = time.monotonic() - t0
        if script is not None:
            c = command_at(script, t)
            v = (c.vx, c.vy, c.yaw_rate)
            if t > script[-1].t:
                break
        else:
            v = stick.read()
        if v != last:
            log.info("t=%.1f s: vx %.3f vy %.3f yaw_rate %.3f", t, *v)
            last = v
        publish(bus, *v)
        k += 1
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
    publish(bus, 0.0, 0.0, 0.0)                    # leave the robot told to stand
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
