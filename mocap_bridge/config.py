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

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.config import CONFIG_DIR, read_toml
from common.errors import ConfigError
from common.frames import Pose, quat_from_rpy, quat_normalize

from .estimator import EstimatorConfig

DEFAULT_CONFIG = CONFIG_DIR / "mocap_sim.toml"
_TABLES = {"source", "calibration", "body_offset", "estimator", "bridge"}


@dataclass(frozen=True)
class BridgeConfig:
    status_hz: float = 10.0
    retry_s: float = 2.0
    stamps: str = "auto"          # are source stamps wall-clock? auto: when within 60 s of now
    channel: str = "BODY_POSE"
    status_channel: str = "MOCAP_STATUS"


@dataclass
class MocapConfig:
    source: dict = field(default_factory=lambda: {"type": "mavlink"})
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
    src = dict(raw.get("source", {"type": "mavlink"}))
    src.setdefault("type", "mavlink")
    b = raw.get("bridge", {})
    bad = set(b) - set(BridgeConfig.__dataclass_fields__)
    if bad:
        raise ConfigError(f"{path}: [bridge] unknown key(s) {sorted(bad)}")
    bridge = BridgeConfig(**b)
    if bridge.stamps not in ("auto", "wall", "source"):
        raise ConfigError(f"{path}: [bridge] stamps must be auto, wall or source")
    return MocapConfig(
        source=src,
        calibration=pose_from_table(raw.get("calibration", {}), f"{path}: [calibration]"),
        body_offset=pose_from_table(raw.get("body_offset", {}), f"{path}: [body_offset]"),
        estimator=EstimatorConfig.from_dict(raw.get("estimator", {}), f"{path}: [estimator]"),
        bridge=bridge,
        path=str(path),
    )
