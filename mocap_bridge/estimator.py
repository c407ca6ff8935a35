"""The mocap bridge's functional core: raw source poses in, body state in the world out.

No sockets and no clocks: everything runs on the source's time stamps, so the same code
gives the same answer live, on a recording and in a test.

Per frame (`Estimator.update`):

1. Frame: a NED pose is turned into the source's z-up frame (rotation of pi about x, as
   `common.frames.MocapFrame`), then the calibrated transform `calibration` (source z-up
   frame -> world) and the marker offset `body_offset` (the robot's body frame in the
   tracked rigid body's frame) give the body pose in the world (terrain) frame:
   T_world_body = T_world_src * T_src_rigidbody * T_rigidbody_body.
2. Checks: non-finite numbers, a quaternion far from unit length (a zero one too), a
   position farther than `max_range_m` from the source's origin, a stamp that does not
   increase, and a jump beyond physical bounds (speed `max_speed` m/s and `max_omega`
   rad/s over the time since the last accepted frame, plus margins for noise) reject the
   frame: it is counted, never published as truth. If `reacquire_frames` rejected jumps in a
   row agree with each other, they are the truth (the body was moved while unseen, or the
   first frame was the outlier) and the track restarts there.
3. Drop-outs: the gap between stamps against the nominal period (`rate_hz`, or measured
   when 0) counts missed frames. `age_frames` = frame periods since the pose in the message
   was measured; `valid` turns false when it exceeds `max_missed` and becomes true again
   after `recover_frames` good frames in a row.
4. Velocity and angular velocity: slopes of least-squares lines over the frames of the
   last `vel_window_s` seconds of source time (rotations as rotation vectors relative to
   the newest frame, so the angular velocity is exact for a constant rate and is expressed
   in the world frame). Using the source's stamps makes arrival jitter irrelevant; the fit
   averages the measurement noise and stamp jitter of the source.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from common.errors import ConfigError
from common.frames import MocapFrame, Pose


@dataclass(frozen=True)
class EstimatorConfig:
    rate_hz: float = 100.0          # nominal source rate; 0: measure it from the stamps
    max_missed: int = 5             # valid false once more frames than this are missing
    recover_frames: int = 2         # good frames in a row before valid again
    max_speed: float = 5.0          # m/s: a jump faster than this is an outlier
    max_omega: float = 30.0         # rad/s
    pos_margin: float = 0.02        # m, added to max_speed * dt (noise)
    rot_margin: float = 0.15        # rad, added to max_omega * dt
    reacquire_frames: int = 10      # consistent rejected jumps in a row that restart the track
    vel_window_s: float = 0.05      # seconds of source time in the velocity fit
    quat_norm_tol: float = 0.05     # | |q| - 1 | beyond this: a bad quaternion
    max_range_m: float = 1000.0     # a source position farther from its origin is garbage

    @staticmethod
    def from_dict(d: dict, where: str = "[estimator]") -> "EstimatorConfig":
        names = set(EstimatorConfig.__dataclass_fields__)
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(names)}")
        kw = {}
        for k, v in d.items():
            kind = type(getattr(EstimatorConfig, k))
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or (kind is int and v != int(v)):
                raise ConfigError(f"{where}: {k} = {v!r} is not a finite {'integer' if kind is int else 'number'}")
            kw[k] = kind(v)
        cfg = EstimatorConfig(**kw)
        if cfg.max_missed < 0 or cfg.recover_frames < 1 or cfg.reacquire_frames < 2:
            raise ConfigError(f"{where}: need max_missed >= 0, recover_frames >= 1, reacquire_frames >= 2")
        if cfg.rate_hz < 0 or cfg.vel_window_s <= 0 or cfg.max_speed <= 0 or cfg.max_omega <= 0:
            raise ConfigError(f"{where}: rate_hz >= 0 and positive vel_window_s, max_speed, max_omega")
        if cfg.max_range_m <= 0 or cfg.quat_norm_tol <= 0 or cfg.pos_margin < 0 or cfg.rot_margin < 0:
            raise ConfigError(f"{where}: positive max_range_m and quat_norm_tol, margins >= 0")
        return cfg


@dataclass
class BodyEstimate:
    """What goes into one BODY_POSE: the last accepted measurement and its derivatives."""

    frame_utime: int
    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    valid: bool
    age_frames: int
    accepted: bool          # this update's frame was accepted
    reason: str = ""        # why not, when not

    def to_lcm(self, utime: int):
        """The BODY_POSE message (lcmtypes.body_pose_t) of this estimate, published at utime:
        what the bridge process sends and what the in-process harness hands the executor."""
        from lcmtypes import body_pose_t
        m = body_pose_t()
        m.utime, m.frame_utime = int(utime), int(self.frame_utime)
        m.pos, m.quat = [float(v) for v in self.pos], [float(v) for v in self.quat]
        m.vel, m.omega = [float(v) for v in self.vel], [float(v) for v in self.omega]
        m.valid, m.age_frames = bool(self.valid), int(self.age_frames)
        return m


@dataclass
class _Sample:
    stamp_us: int           # source time stamp
    pos: np.ndarray
    quat: np.ndarray


@dataclass
class EstimatorCounters:
    frames: int = 0         # frames seen (with or without a usable pose)
    accepted: int = 0
    rejected: int = 0       # NaN, bad quaternion, out of range, stamp, outlier
    dropouts: int = 0       # frames missed: gaps in the stamps, bodies not tracked
    reacquired: int = 0
    reasons: Counter = field(default_factory=Counter)   # per fixed category, bounded
    examples: dict = field(default_factory=dict)         # category -> its first case, for the log

    def note(self, category: str, detail: str = "") -> None:
        self.reasons[category] += 1
        self.examples.setdefault(category, detail or category)


def rotation_angle(qa, qb) -> float:
    d = abs(float(np.dot(qa, qb)))
    return 2.0 * math.acos(min(1.0, d))


def _rotvecs_relative(Q: np.ndarray, qn) -> np.ndarray:
    """Rotation vectors of Q[i] * conj(qn), rows of an (N, 4) array."""
    w, x, y, z = qn
    # Q[i] * (w, -x, -y, -z) is linear in Q[i]: rows of Q @ c
    c = np.array([[w, -x, -y, -z], [x, w, z, -y], [y, -z, w, x], [z, y, -x, w]])
    R = Q @ c
    R[R[:, 0] < 0] *= -1
    s = np.linalg.norm(R[:, 1:], axis=1)
    scale = np.where(s < 1e-12, 2.0, 2.0 * np.arctan2(s, R[:, 0]) / np.maximum(s, 1e-300))
    return R[:, 1:] * scale[:, None]


class Estimator:
    def __init__(self, calibration: Pose | None = None, body_offset: Pose | None = None,
                 config: EstimatorConfig | None = None):
        self.calibration = calibration or Pose.identity()
        self.mocap_frame = MocapFrame(self.calibration)
        self.body_offset = body_offset or Pose.identity()
        self.cfg = config or EstimatorConfig()
        self.counters = EstimatorCounters()
        self.window: deque[_Sample] = deque()
        self.last: _Sample | None = None            # last accepted
        self.last_stamp_us: int | None = None       # last frame with a usable stamp
        self.age = 0
        self.lost = True                            # no good track yet / lost it
        self.good_run = 0
        self._candidates: list[_Sample] = []
        self._deltas: deque[float] = deque(maxlen=51)
        self._vel = np.zeros(3)
        self._omega = np.zeros(3)

    # -- frames ----------------------------------------------------------------------

    def to_world(self, pos, quat, frame: str = "zup") -> Pose:
        """Raw source pose -> body pose in the world frame (calibration and marker offset)."""
        return self.mocap_frame.to_world(pos, quat, frame, self.body_offset)

    @property
    def period(self) -> float:
        """Nominal frame period, s (configured, or the median of recent stamp gaps)."""
        if self.cfg.rate_hz > 0:
            return 1.0 / self.cfg.rate_hz
        if len(self._deltas) >= 3:
            return float(np.median(self._deltas))
        return 0.01

    def update(self, frame) -> BodyEstimate:
        """One source frame (mocap_bridge.sources.SourceFrame) -> the estimate to publish."""
        c = self.counters
        c.frames += 1
        if frame.error:                         # arrived without a pose: a missed frame
            missed = self._count_gap(int(frame.stamp_us)) if self._stamp_ok(frame.stamp_us) else 0
            c.dropouts += 1
            c.note("frame without a pose", frame.error)
            self.age += missed + 1
            return self._estimate(False, frame.error)
        stamp = int(frame.stamp_us)
        pos, quat = np.asarray(frame.pos, float), np.asarray(frame.quat, float)
        if pos.shape != (3,) or quat.shape != (4,):
            return self._reject("malformed frame", stamp,
                                f"frame with pos shape {pos.shape} and quat shape {quat.shape}")
        if not all(map(math.isfinite, (*pos.tolist(), *quat.tolist()))):
            return self._reject("non-finite pose (NaN or inf)", stamp,
                                f"non-finite pose: pos {pos.tolist()}, quat {quat.tolist()}")
        n = math.hypot(*quat.tolist())
        if not abs(n - 1.0) <= self.cfg.quat_norm_tol:
            return self._reject("quaternion not of unit length", stamp, f"quaternion norm {n:.3g} is not 1")
        r = math.hypot(*pos.tolist())
        if not r <= self.cfg.max_range_m:
            return self._reject("position out of range", stamp,
                                f"position {r:.4g} m from the source origin (max_range_m {self.cfg.max_range_m:g})")
        if self.last_stamp_us is not None and stamp <= self.last_stamp_us:
            if self.last_stamp_us - stamp > 10_000_000:   # source restarted its clock
                self._restart_clock()
            else:
                return self._reject("time stamp does not increase", None)
        self.age += self._count_gap(stamp)
        body = self.to_world(pos, quat, frame.frame)
        s = _Sample(stamp, body.pos, body.quat)
        why = self._too_far(self.last, s) if self.last is not None else None
        if why:
            self.age += 1
            return self._outlier(why, s)
        self._accept(s)
        return self._estimate(True, "")

    def hold(self, elapsed_s: float) -> BodyEstimate:
        """No frame for elapsed_s seconds (measured by the shell): the held estimate.

        Does not change the counters (the stamps count the drop-outs when frames come
        back) but can mark the track as lost, so that velocities restart cleanly.
        """
        age = self.age + int(elapsed_s / self.period)
        est = self._estimate(False, "no frame", age=age)
        if age > self.cfg.max_missed:
            self._lose()
        return est

    # -- internals ---------------------------------------------------------------------

    def _stamp_ok(self, stamp) -> bool:
        return self.last_stamp_us is None or int(stamp) > self.last_stamp_us

    def _reject(self, category: str, stamp: int | None, detail: str = "") -> BodyEstimate:
        reason = detail or category
        self.counters.rejected += 1
        self.counters.note(category, reason)
        if stamp is not None:
            self.age += self._count_gap(stamp) + 1
        else:
            self.age += 1
        return self._estimate(False, reason)

    def _outlier(self, why: str, s: _Sample) -> BodyEstimate:
        c = self.counters
        c.rejected += 1
        c.note("jump beyond physical bounds", why)
        if self._candidates and self._too_far(self._candidates[-1], s) is None:
            self._candidates.append(s)
        else:
            self._candidates = [s]
        if len(self._candidates) >= self.cfg.reacquire_frames:
            c.reacquired += 1
            cands, self._candidates = self._candidates, []
            self._lose()
            for k in cands:
                self._accept(k, counted=False)
            c.accepted += 1
            return self._estimate(True, "re-acquired")
        return self._estimate(False, why)

    def _count_gap(self, stamp: int) -> int:
        missed = 0
        if self.last_stamp_us is not None:
            dt = (stamp - self.last_stamp_us) * 1e-6
            if dt > 0:
                if self.cfg.rate_hz <= 0:
                    self._deltas.append(dt)
                # a frame counts as missed from 1.75 periods on: stamps jitter a little
                missed = max(0, int(dt / self.period + 0.25) - 1)
        self.counters.dropouts += missed
        self.last_stamp_us = stamp
        return missed

    def _restart_clock(self):
        self.last_stamp_us = None
        self._lose()
        self.last = None

    def _too_far(self, a: _Sample, b: _Sample) -> str | None:
        dt = max(b.stamp_us - a.stamp_us, 0) * 1e-6
        d = b.pos - a.pos
        dp = math.sqrt(float(d @ d))
        if dp > self.cfg.max_speed * dt + self.cfg.pos_margin:
            return f"position jump of {dp:.3f} m in {dt * 1e3:.0f} ms"
        da = rotation_angle(a.quat, b.quat)
        if da > self.cfg.max_omega * dt + self.cfg.rot_margin:
            return f"rotation jump of {da:.2f} rad in {dt * 1e3:.0f} ms"
        return None

    def _lose(self):
        if not self.lost:
            self.lost = True
        self.good_run = 0
        self.window.clear()
        self._vel = np.zeros(3)
        self._omega = np.zeros(3)

    def _accept(self, s: _Sample, counted: bool = True):
        if counted:
            self.counters.accepted += 1
        if self.age > self.cfg.max_missed:
            self._lose()
        self._candidates = []
        self.last = s
        self.age = 0
        self.good_run += 1
        if self.lost and self.good_run >= self.cfg.recover_frames:
            self.lost = False
        self.window.append(s)
        while len(self.window) > 2 and (s.stamp_us - self.window[0].stamp_us) * 1e-6 > self.cfg.vel_window_s + 1e-9:
            self.window.popleft()
        self._fit()

    def _fit(self):
        w = self.window
        if len(w) < 2:
            self._vel, self._omega = np.zeros(3), np.zeros(3)
            return
        t = np.array([k.stamp_us - w[-1].stamp_us for k in w], float) * 1e-6
        tc = t - t.mean()
        den = float(tc @ tc)
        if den <= 0:
            return
        P = np.array([k.pos for k in w])
        R = _rotvecs_relative(np.array([k.quat for k in w]), w[-1].quat)
        self._vel = tc @ (P - P.mean(axis=0)) / den
        self._omega = tc @ (R - R.mean(axis=0)) / den

    def _estimate(self, accepted: bool, reason: str, age: int | None = None) -> BodyEstimate:
        age = self.age if age is None else age
        last = self.last
        valid = last is not None and not self.lost and age <= self.cfg.max_missed
        if last is None:
            return BodyEstimate(0, np.full(3, np.nan), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                                np.zeros(3), False, age, accepted, reason)
        return BodyEstimate(last.stamp_us, last.pos.copy(), last.quat.copy(),
                            self._vel.copy(), self._omega.copy(), bool(valid), int(age), accepted, reason)
