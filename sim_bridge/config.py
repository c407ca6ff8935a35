"""The simulator bridge's configuration: config/sim_bridge.toml as dataclasses.

Every section is a small frozen dataclass whose fields are the allowed keys, so an unknown
key (a typo) is a ConfigError naming the file, the section and the allowed keys. The
command line overrides fields with `SimConfig.replace(section, **values)`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.config import CONFIG_DIR, DEFAULT_MAVLINK_HOST, DEFAULT_MAVLINK_PORT, read_toml
from common.errors import ConfigError
from common.frames import MocapFrame, Pose
from common.model import JOINT_NAMES

DEFAULT_SIM_CONFIG = CONFIG_DIR / "sim_bridge.toml"

#: Fields whose default None means "taken from elsewhere", numbers when set.
_OPTIONAL_NUMBERS = {"timeout_ms", "y"}


@dataclass(frozen=True)
class PhysicsConfig:
    timestep: float = 0.002
    friction: float = 0.9
    condim: int = 3
    contact_timeconst: float = 0.004
    armature_hip: float = 0.0006
    armature_knee: float = 0.0012
    damping: float = 0.02
    frictionloss: float = 0.0
    hfield_resolution: float = 0.005
    patch_cell: float = 0.01
    base_depth: float = 0.05
    body_collides: bool = False

    def check(self, src):
        _positive(src, "physics.timestep", self.timestep, hi=0.002)
        _positive(src, "physics.friction", self.friction)
        if self.condim not in (1, 3, 4, 6):
            raise ConfigError(f"{src}: physics.condim must be 1, 3, 4 or 6, got {self.condim}")
        for k in ("armature_hip", "armature_knee", "damping", "frictionloss"):
            _nonneg(src, f"physics.{k}", getattr(self, k))
        _positive(src, "physics.hfield_resolution", self.hfield_resolution)
        _positive(src, "physics.contact_timeconst", self.contact_timeconst)
        if self.contact_timeconst < 2 * self.timestep:
            raise ConfigError(f"{src}: physics.contact_timeconst {self.contact_timeconst} must be at "
                              f"least twice the timestep {self.timestep}")
        _positive(src, "physics.patch_cell", self.patch_cell, hi=0.01)
        _positive(src, "physics.base_depth", self.base_depth)


@dataclass(frozen=True)
class ActuatorsConfig:
    pd_period: float = 0.002
    timeout_ms: float | None = None     # None: the actuator table's firmware time-out

    def check(self, src):
        _positive(src, "actuators.pd_period", self.pd_period)
        if self.timeout_ms is not None:
            _positive(src, "actuators.timeout_ms", self.timeout_ms)


@dataclass(frozen=True)
class StartConfig:
    x: float = 0.3
    y: float | None = None              # None: the terrain's y centre
    yaw: float = 0.0
    height_offset: float = 0.0
    hold: bool = True

    @property
    def pose(self) -> tuple:
        """(x, y, yaw) as SimCore takes it."""
        return (self.x, self.y, self.yaw)

    def check(self, src):
        _finite(src, "start.x", self.x)
        if self.y is not None:
            _finite(src, "start.y", self.y)
        _finite(src, "start.yaw", self.yaw)
        _finite(src, "start.height_offset", self.height_offset)


@dataclass(frozen=True)
class MocapConfig:
    frame_pos: tuple = (2.0, 1.0, 0.0)
    frame_yaw: float = math.pi / 2
    rate_hz: float = 100.0
    latency_s: float = 0.0
    noise_pos: float = 0.0
    noise_rot: float = 0.0
    dropout: float = 0.0
    dropout_frames: int = 1
    host: str = DEFAULT_MAVLINK_HOST
    port: int = DEFAULT_MAVLINK_PORT
    system_id: int = 1
    component_id: int = 197

    @property
    def frame(self) -> MocapFrame:
        x, y, z = self.frame_pos
        return MocapFrame(Pose.from_xyz_yaw(x, y, z, self.frame_yaw))

    def check(self, src):
        if len(self.frame_pos) != 3 or not all(math.isfinite(v) for v in self.frame_pos):
            raise ConfigError(f"{src}: mocap.frame_pos must be [x, y, z], got {list(self.frame_pos)}")
        _finite(src, "mocap.frame_yaw", self.frame_yaw)
        _positive(src, "mocap.rate_hz", self.rate_hz)
        for k in ("latency_s", "noise_pos", "noise_rot"):
            _nonneg(src, f"mocap.{k}", getattr(self, k))
        _probability(src, "mocap.dropout", self.dropout)
        if self.dropout_frames < 1:
            raise ConfigError(f"{src}: mocap.dropout_frames must be >= 1")
        if not 0 < self.port < 65536:
            raise ConfigError(f"{src}: mocap.port {self.port} is not a UDP port")
        if not 0 < self.system_id < 256 or not 0 < self.component_id < 256:
            raise ConfigError(f"{src}: mocap.system_id and component_id must be 1..255")


@dataclass(frozen=True)
class SimStateConfig:
    rate_hz: float = 200.0

    def check(self, src):
        _positive(src, "sim_state.rate_hz", self.rate_hz)


@dataclass(frozen=True)
class FaultsConfig:
    can_drop: float = 0.0
    dead_actuators: tuple = ()
    dead_after: float = 0.0

    def dead_indices(self) -> tuple:
        return tuple(sorted({actuator_index(a) for a in self.dead_actuators}))

    def check(self, src):
        _probability(src, "faults.can_drop", self.can_drop)
        _nonneg(src, "faults.dead_after", self.dead_after)
        try:
            self.dead_indices()
        except ConfigError as e:
            raise ConfigError(f"{src}: faults.dead_actuators: {e}") from None


@dataclass(frozen=True)
class PacingConfig:
    speed: float = 1.0
    report_interval: float = 5.0
    max_lag: float = 0.1
    seed: int = 0

    def check(self, src):
        _nonneg(src, "pacing.speed", self.speed)
        _positive(src, "pacing.report_interval", self.report_interval)
        _positive(src, "pacing.max_lag", self.max_lag)


@dataclass(frozen=True)
class SimConfig:
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    actuators: ActuatorsConfig = field(default_factory=ActuatorsConfig)
    start: StartConfig = field(default_factory=StartConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    sim_state: SimStateConfig = field(default_factory=SimStateConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    pacing: PacingConfig = field(default_factory=PacingConfig)
    source: str = "<defaults>"

    def replace(self, section: str, **values) -> "SimConfig":
        """A copy with fields of one section changed (None values are left alone)."""
        values = {k: v for k, v in values.items() if v is not None}
        sec = dataclasses.replace(getattr(self, section), **values)
        out = dataclasses.replace(self, **{section: sec})
        out.check()
        return out

    def check(self):
        for f in dataclasses.fields(self):
            if f.name != "source":
                getattr(self, f.name).check(self.source)


_SECTION_TYPES = {"physics": PhysicsConfig, "actuators": ActuatorsConfig, "start": StartConfig,
                  "mocap": MocapConfig, "sim_state": SimStateConfig, "faults": FaultsConfig,
                  "pacing": PacingConfig}


def actuator_index(name_or_index) -> int:
    """Joint index from a joint name, or an index 0..11 (int or digit string)."""
    if isinstance(name_or_index, (int, np.integer)) and not isinstance(name_or_index, bool):
        i = int(name_or_index)
    elif isinstance(name_or_index, str) and name_or_index.strip().isdigit():
        i = int(name_or_index)
    elif isinstance(name_or_index, str) and name_or_index.strip() in JOINT_NAMES:
        return JOINT_NAMES.index(name_or_index.strip())
    else:
        raise ConfigError(f"actuator {name_or_index!r} is neither a joint index 0..11 nor one of "
                          f"{list(JOINT_NAMES)}")
    if not 0 <= i < len(JOINT_NAMES):
        raise ConfigError(f"actuator index {i} is outside 0..{len(JOINT_NAMES) - 1}")
    return i


def _coerce(src, where, f: dataclasses.Field, value):
    default = f.default if f.default is not dataclasses.MISSING else None
    try:
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise TypeError("expected true or false")
            return value
        if isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError("expected an integer")
            return value
        if isinstance(default, float) or (default is None and f.name in _OPTIONAL_NUMBERS):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError("expected a number")
            return float(value)
        if isinstance(default, str):
            if not isinstance(value, str):
                raise TypeError("expected a string")
            return value
        if isinstance(default, tuple):
            if not isinstance(value, list):
                raise TypeError("expected a list")
            return tuple(float(v) if f.name == "frame_pos" else v for v in value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{src}: {where}.{f.name} = {value!r}: {e}") from None
    return value


def load_sim_config(path: str | Path | None = DEFAULT_SIM_CONFIG) -> SimConfig:
    """Read a sim_bridge.toml; missing keys take the defaults above, unknown keys are errors."""
    if path is None:
        cfg = SimConfig()
        cfg.check()
        return cfg
    path = Path(path)
    src = str(path)
    raw = read_toml(path, "simulator configuration")
    unknown = set(raw) - set(_SECTION_TYPES)
    if unknown:
        raise ConfigError(f"{src}: unknown section(s) {sorted(unknown)}; allowed: {sorted(_SECTION_TYPES)}")
    sections = {}
    for name, cls in _SECTION_TYPES.items():
        table = raw.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{src}: [{name}] must be a table")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        bad = set(table) - set(fields)
        if bad:
            raise ConfigError(f"{src}: unknown key(s) {sorted(bad)} in [{name}]; allowed: {sorted(fields)}")
        sections[name] = cls(**{k: _coerce(src, name, fields[k], v) for k, v in table.items()})
    cfg = SimConfig(**sections, source=src)
    cfg.check()
    return cfg


def _finite(src, name, v):
    if not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{src}: {name} must be a finite number, got {v!r}")


def _positive(src, name, v, hi=None):
    _finite(src, name, v)
    if v <= 0 or (hi is not None and v > hi):
        rng = f"in (0, {hi}]" if hi is not None else "positive"
        raise ConfigError(f"{src}: {name} must be {rng}, got {v}")


def _nonneg(src, name, v):
    _finite(src, name, v)
    if v < 0:
        raise ConfigError(f"{src}: {name} must be >= 0, got {v}")


def _probability(src, name, v):
    _finite(src, name, v)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{src}: {name} must be a probability in [0, 1], got {v}")
