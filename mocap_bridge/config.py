"""Mocap bridge configuration files (config/mocap_*.toml); schema in docs/mocap.md.

    [source]       type = "mavlink" | "vicon" | "optitrack" | "qualisys" | "vrpn" | "mock",
                   and that source's keys (listen, system_id / hostname, body, ...)
    [calibration]  the source's z-up frame in the world: pos = [x, y, z] and
                   quat = [w, x, y, z] or yaw = rad (rms_m, points: information only)
    [body_offset]  the robot's body frame in the tracked rigid body's frame: pos, quat / yaw
    [estimator]    mocap_bridge.estimator.EstimatorConfig fields
    [bridge]       status_hz, retry_s, stamps ("auto" | "wall" | "source"),
                   channel, status_channel

Unknown tables and keys are errors, as elsewhere in trajlib.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from common.config import CONFIG_DIR, DEFAULT_MAVLINK, read_toml
from common.errors import ConfigError
from common.frames import Pose, quat_from_rpy, quat_normalize

from .estimator import EstimatorConfig

DEFAULT_CONFIG = CONFIG_DIR / "mocap_sim.toml"
DEFAULT_SOURCE = "mavlink"
_TABLES = {"source", "calibration", "body_offset", "estimator", "bridge"}
MAVLINK_MESSAGES = ("ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE")
MOTIONCAPTURE_TYPES = ("vicon", "optitrack", "qualisys", "vrpn", "mock")


def _typed(cls, table: dict, where: str, skip=()):
    """`table`'s keys as the field types of dataclass `cls`; ConfigError naming a bad one."""
    kw = {}
    for f in fields(cls):
        if f.name in skip or f.name not in table:
            continue
        v, default = table[f.name], getattr(cls, f.name)
        try:
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise TypeError
            elif isinstance(default, tuple):
                if isinstance(v, str) or not all(isinstance(x, str) for x in v):
                    raise TypeError
                v = tuple(v)
            elif isinstance(default, (int, float)) and isinstance(v, bool):
                raise TypeError
            else:
                v = type(default)(v)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {f.name} = {v!r} is not a {type(default).__name__}") from None
        kw[f.name] = v
    return cls(**kw)


@dataclass(frozen=True)
class MavlinkSourceConfig:
    """[source] type = "mavlink" (mocap_bridge.sources.mavlink)."""

    listen: str = DEFAULT_MAVLINK         # UDP HOST:PORT; port 0 takes a free one (tests)
    system_id: int = 1                    # accept only this MAVLink system id; 0: any
    component_id: int = 0                 # accept only this component id; 0: any
    messages: tuple = MAVLINK_MESSAGES
    body: str = ""                        # name given to the frames (information only)

    @staticmethod
    def from_table(t: dict, where: str = "[source] for mavlink") -> "MavlinkSourceConfig":
        allowed = {f.name for f in fields(MavlinkSourceConfig)} | {"type"}
        unknown = set(t) - allowed
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed - {'type'})}")
        cfg = _typed(MavlinkSourceConfig, t, where)
        bad = set(cfg.messages) - set(MAVLINK_MESSAGES)
        if bad:
            raise ConfigError(f"{where}: messages {sorted(bad)} not supported; use {list(MAVLINK_MESSAGES)}")
        if not (0 <= cfg.system_id <= 255 and 0 <= cfg.component_id <= 255):
            raise ConfigError(f"{where}: system_id and component_id are 0..255 (0: any)")
        return cfg


@dataclass(frozen=True)
class MotionCaptureSourceConfig:
    """[source] type = vicon | optitrack | qualisys | vrpn | mock (the motioncapture package).
    Keys that are not fields here go to motioncapture.connect as strings (`extra`)."""

    kind: str = "mock"
    hostname: str = "localhost"           # the mocap server; not used by mock
    body: str = ""                        # rigid-body name; mock: the first body when empty
    connect_timeout: float = 5.0          # s to wait for the server to answer
    stall_timeout: float = 2.0            # s without any frame before the source has failed
    extra: dict = field(default_factory=dict)

    @staticmethod
    def from_table(kind: str, t: dict) -> "MotionCaptureSourceConfig":
        where = f"[source] for {kind}"
        if kind not in MOTIONCAPTURE_TYPES:
            raise ConfigError(f"motioncapture type {kind!r} unknown; use one of {list(MOTIONCAPTURE_TYPES)}")
        own = {f.name for f in fields(MotionCaptureSourceConfig)} - {"kind", "extra"}
        cfg = _typed(MotionCaptureSourceConfig, t, where, skip=("kind", "extra"))
        extra = {k: v for k, v in t.items() if k not in own | {"type"}}
        hostname = cfg.hostname if "hostname" in t or kind != "mock" else ""
        cfg = MotionCaptureSourceConfig(kind, hostname, cfg.body, cfg.connect_timeout,
                                        cfg.stall_timeout, extra)
        if not cfg.body and kind != "mock":
            raise ConfigError(f"{where}: give the rigid body's name as body = \"...\"")
        if not (cfg.connect_timeout > 0 and cfg.stall_timeout > 0):
            raise ConfigError(f"{where}: connect_timeout and stall_timeout must be > 0")
        return cfg


@dataclass(frozen=True)
class BridgeConfig:
    status_hz: float = 10.0
    retry_s: float = 2.0
    stamps: str = "auto"          # are source stamps wall-clock? auto: when within 60 s of now
    channel: str = "BODY_POSE"
    status_channel: str = "MOCAP_STATUS"


@dataclass
class MocapConfig:
    source: dict = field(default_factory=lambda: {"type": DEFAULT_SOURCE})   # the [source] table
    calibration: Pose = field(default_factory=Pose.identity)
    body_offset: Pose = field(default_factory=Pose.identity)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    path: str = ""


def pose_from_table(t: dict, where: str) -> Pose:
    allowed = {"pos", "quat", "yaw", "rms_m", "points"}
    unknown = set(t) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    pos = np.array(t.get("pos", [0.0, 0.0, 0.0]), float)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise ConfigError(f"{where}: pos must be [x, y, z], got {t.get('pos')!r}")
    if "quat" in t and "yaw" in t:
        raise ConfigError(f"{where}: give quat or yaw, not both")
    if "quat" in t:
        q = np.array(t["quat"], float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-3:
            raise ConfigError(f"{where}: quat must be a unit [w, x, y, z], got {t['quat']!r}")
        q = quat_normalize(q)
    else:
        q = quat_from_rpy(0.0, 0.0, float(t.get("yaw", 0.0)))
    return Pose(pos, q)


def load_config(path: str | Path | None = None) -> MocapConfig:
    path = Path(path or DEFAULT_CONFIG)
    raw = read_toml(path, "mocap configuration")
    unknown = set(raw) - _TABLES
    if unknown:
        raise ConfigError(f"{path}: unknown table(s) {sorted(unknown)}; allowed: {sorted(_TABLES)}")
    src = dict(raw.get("source", {}))
    src.setdefault("type", DEFAULT_SOURCE)
    b = raw.get("bridge", {})
    bad = set(b) - set(BridgeConfig.__dataclass_fields__)
    if bad:
        raise ConfigError(f"{path}: [bridge] unknown key(s) {sorted(bad)}")
    bridge = _typed(BridgeConfig, b, f"{path}: [bridge]")
    if bridge.stamps not in ("auto", "wall", "source"):
        raise ConfigError(f"{path}: [bridge] stamps must be auto, wall or source")
    if not (bridge.status_hz > 0 and bridge.retry_s > 0):
        raise ConfigError(f"{path}: [bridge] status_hz and retry_s must be > 0")
    return MocapConfig(
        source=src,
        calibration=pose_from_table(raw.get("calibration", {}), f"{path}: [calibration]"),
        body_offset=pose_from_table(raw.get("body_offset", {}), f"{path}: [body_offset]"),
        estimator=EstimatorConfig.from_dict(raw.get("estimator", {}), f"{path}: [estimator]"),
        bridge=bridge,
        path=str(path),
    )
