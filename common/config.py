"""Configuration files: the actuator table shared by the driver and the simulator.

`config/actuators.toml` (schema in docs/protocols.md) gives, per joint, its CAN id, the bus
it is on, the firmware's value ranges, direction and zero offset. Unknown keys are errors:
a typo in a robot's configuration must not pass silently.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ConfigError
from .mit_protocol import ValueRanges
from .model import JOINT_NAMES, N_JOINTS

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "config"
DEFAULT_ACTUATORS = CONFIG_DIR / "actuators.toml"

DEFAULT_CAN_INTERFACE = "udp_multicast"
DEFAULT_CAN_CHANNEL = "239.74.163.2"
DEFAULT_CAN_PORT = 43113

# Where the simulator (or a forwarding mocap PC) sends MAVLink ATT_POS_MOCAP and the mocap
# bridge listens (DESIGN.md, Wire protocols): loopback only.
DEFAULT_MAVLINK_HOST = "127.0.0.1"
DEFAULT_MAVLINK_PORT = 14551
DEFAULT_MAVLINK = f"{DEFAULT_MAVLINK_HOST}:{DEFAULT_MAVLINK_PORT}"


@dataclass(frozen=True)
class BusConfig:
    name: str
    interface: str = DEFAULT_CAN_INTERFACE
    channel: str = DEFAULT_CAN_CHANNEL
    port: int = DEFAULT_CAN_PORT
    bitrate: int = 1_000_000

    def open(self, **overrides):
        """Open the python-can bus; a clear ConfigError when it cannot be opened."""
        import can
        kw = dict(interface=self.interface, channel=self.channel)
        if self.interface == "udp_multicast":
            # ttl 0: frames never leave this machine (DESIGN.md, Network). CAN 2.0 only.
            kw.update(port=self.port, hop_limit=0, fd=False)
        elif self.interface in ("socketcan", "virtual"):
            pass
        else:
            kw.update(bitrate=self.bitrate)
        kw.update(overrides)
        try:
            return can.Bus(**kw)
        except Exception as e:  # python-can raises several types here
            raise ConfigError(f"cannot open CAN bus '{self.name}' (interface {self.interface}, "
                              f"channel {self.channel}): {e}") from e


@dataclass(frozen=True)
class ActuatorConfig:
    joint: int           # joint index (DESIGN.md order)
    name: str
    can_id: int
    bus: str
    ranges: ValueRanges
    direction: int = 1   # +1 or -1: motor position = direction * (q - zero_offset)
    zero_offset: float = 0.0

    def to_motor(self, q: float) -> float:
        return self.direction * (q - self.zero_offset)

    def from_motor(self, p: float) -> float:
        return self.direction * p + self.zero_offset


@dataclass(frozen=True)
class ActuatorTable:
    buses: dict
    actuators: tuple            # ActuatorConfig per joint index
    timeout_ms: float = 50.0    # firmware CAN time-out
    source: str = ""
    by_can_id: dict = field(default_factory=dict)

    def with_bus(self, interface: str | None = None, channel: str | None = None,
                 port: int | None = None) -> "ActuatorTable":
        """The same table with every bus moved (command-line --can-interface/--can-channel)."""
        buses = {}
        for name, b in self.buses.items():
            buses[name] = BusConfig(name, interface or b.interface, channel or b.channel,
                                    port or b.port, b.bitrate)
        return ActuatorTable(buses, self.actuators, self.timeout_ms, self.source, self.by_can_id)


_RANGE_KEYS = ("p", "v", "kp", "kd", "t")
_JOINT_KEYS = {"name", "can_id", "bus", "direction", "zero_offset"} | {f"{k}_range" for k in _RANGE_KEYS}
_BUS_KEYS = {"interface", "channel", "port", "bitrate"}
_TOP_KEYS = {"firmware", "defaults", "bus", "joint"}


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (rates, time-outs, durations)."""
    import argparse
    import math
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def parse_hostport(text: str, what: str, default_host: str | None = None,
                   allow_zero_port: bool = False) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port); ConfigError naming `what` when it is not one.

    An empty host takes `default_host` (an error when None); port 0 ("any free port") only
    where the caller can bind to it."""
    host, sep, port = str(text).rpartition(":")
    lo = 0 if allow_zero_port else 1
    if not sep or not port.isdigit() or not lo <= int(port) < 65536 or not (host or default_host):
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT")
    return host or default_host, int(port)


def read_toml(path, what: str) -> dict:
    """A TOML file as a dict; a ConfigError naming the file and `what` it should have been."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: {what} is not UTF-8 text: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def _check_keys(where: str, table: dict, allowed: set, src: str):
    unknown = set(table) - allowed
    if unknown:
        raise ConfigError(f"{src}: unknown key(s) {sorted(unknown)} in {where}; allowed: {sorted(allowed)}")


def _range(src, where, value):
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, (int, float)) for v in value) or not value[0] < value[1]):
        raise ConfigError(f"{src}: {where} must be [min, max] with min < max, got {value!r}")
    return (float(value[0]), float(value[1]))


def load_actuators(path: str | Path = DEFAULT_ACTUATORS) -> ActuatorTable:
    path = Path(path)
    src = str(path)
    raw = read_toml(path, "actuator table")
    _check_keys("the top level", raw, _TOP_KEYS, src)
    fw = raw.get("firmware", {})
    _check_keys("[firmware]", fw, {"timeout_ms"}, src)
    defaults = raw.get("defaults", {})
    _check_keys("[defaults]", defaults, {f"{k}_range" for k in _RANGE_KEYS} | {"bus"}, src)

    buses = {}
    for name, b in raw.get("bus", {"main": {}}).items():
        _check_keys(f"[bus.{name}]", b, _BUS_KEYS, src)
        buses[name] = BusConfig(name, str(b.get("interface", DEFAULT_CAN_INTERFACE)),
                                str(b.get("channel", DEFAULT_CAN_CHANNEL)),
                                int(b.get("port", DEFAULT_CAN_PORT)), int(b.get("bitrate", 1_000_000)))
    joints = raw.get("joint", [])
    if len(joints) != N_JOINTS:
        raise ConfigError(f"{src}: {len(joints)} [[joint]] entries, expected {N_JOINTS}")
    acts = [None] * N_JOINTS
    ids = {}
    for k, j in enumerate(joints):
        where = f"[[joint]] #{k + 1}"
        _check_keys(where, j, _JOINT_KEYS, src)
        name = j.get("name")
        if name not in JOINT_NAMES:
            raise ConfigError(f"{src}: {where} has name {name!r}, not one of {list(JOINT_NAMES)}")
        idx = JOINT_NAMES.index(name)
        if acts[idx] is not None:
            raise ConfigError(f"{src}: joint {name} listed twice")
        can_id = j.get("can_id", idx + 1)
        if not isinstance(can_id, int) or not 1 <= can_id <= 0x7FF:
            raise ConfigError(f"{src}: joint {name}: can_id {can_id!r} is not a standard CAN id 1..2047")
        bus = j.get("bus", defaults.get("bus", next(iter(buses))))
        if bus not in buses:
            raise ConfigError(f"{src}: joint {name}: bus {bus!r} is not defined; buses: {sorted(buses)}")
        if (bus, can_id) in ids:
            raise ConfigError(f"{src}: joints {ids[(bus, can_id)]} and {name} share CAN id {can_id} on bus {bus}")
        ids[(bus, can_id)] = name
        direction = j.get("direction", 1)
        if direction not in (1, -1):
            raise ConfigError(f"{src}: joint {name}: direction must be 1 or -1, got {direction!r}")
        rng = {}
        for key in _RANGE_KEYS:
            value = j.get(f"{key}_range", defaults.get(f"{key}_range"))
            rng[key] = ValueRanges.__dataclass_fields__[key].default if value is None else \
                _range(src, f"joint {name}: {key}_range", value)
        acts[idx] = ActuatorConfig(idx, name, can_id, bus, ValueRanges(**rng), direction,
                                   float(j.get("zero_offset", 0.0)))
    missing = [JOINT_NAMES[i] for i, a in enumerate(acts) if a is None]
    if missing:
        raise ConfigError(f"{src}: joints missing: {missing}")
    timeout = float(fw.get("timeout_ms", 50.0))
    if timeout <= 0:
        raise ConfigError(f"{src}: firmware.timeout_ms must be positive")
    by_id = {(a.bus, a.can_id): a for a in acts}
    return ActuatorTable(buses, tuple(acts), timeout, src, by_id)
