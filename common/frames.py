"""Poses, quaternions (w, x, y, z), the stance's local frame and the NED/world conversion.

Each frame convention of the project is written here once; the simulator's mocap
emulation, the mocap bridge, the planner and the executor import it.

World frame = terrain frame: x along the course, z up. MAVLink poses are NED (x north,
y east, z down) in the mocap system's own frame; `MocapFrame` says where that frame sits in
the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import FrameError


def quat_normalize(q):
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):                       # the common case, without array reductions
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if n == 0 or not math.isfinite(n):
            raise ValueError(f"quaternion {q!r} cannot be normalised")
        return q / n
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0) or not np.all(np.isfinite(n)):
        raise ValueError(f"quaternion {q!r} cannot be normalised")
    return q / n


def quat_multiply(a, b):
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def quat_conjugate(q):
    q = np.asarray(q, float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q):
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        w, x, y, z = _unit4(q)
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(R):
    """Rotation matrix to a unit quaternion with w >= 0 (Shepperd's method, stable)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q if q[0] >= 0 else -q


def quat_from_rpy(roll, pitch, yaw):
    """Z-Y-X (yaw, then pitch, then roll) Euler angles to a quaternion."""
    roll, pitch, yaw = float(roll), float(pitch), float(yaw)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def _unit4(q) -> tuple:
    """quat_normalize(q) of one quaternion as four floats: the same operations in scalar
    arithmetic (so the same bits), without its arrays; this runs several times per tick."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) and q.dtype == np.float64 else [float(v) for v in q]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0 or not math.isfinite(n):
        raise ValueError(f"quaternion {np.asarray(q, dtype=float)!r} cannot be normalised")
    return w / n, x / n, y / n, z / n


def quat_to_rpy(q):
    w, x, y, z = _unit4(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def tilt_of(q) -> float:
    """The larger of |roll| and |pitch| of a quaternion, rad: what a tilt limit bounds."""
    roll, pitch, _ = quat_to_rpy(q)
    return max(abs(roll), abs(pitch))


def rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position (3,) and quaternion (w, x, y, z)."""

    pos: np.ndarray
    quat: np.ndarray

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    @staticmethod
    def from_xyz_yaw(x, y, z, yaw) -> "Pose":
        return Pose(np.array([x, y, z], float), quat_from_rpy(0.0, 0.0, yaw))

    @cached_property
    def R(self) -> np.ndarray:
        return quat_to_matrix(self.quat)

    @cached_property
    def rpy(self) -> np.ndarray:
        """quat_to_rpy(quat), computed once (read-only): a tick asks several times."""
        r = quat_to_rpy(self.quat)
        r.flags.writeable = False
        return r

    @cached_property
    def floats(self) -> tuple:
        """(pos, unit quat) as tuples of floats, for the scalar path (MocapFrame)."""
        return _floats(self.pos, 3, "pose pos"), _qunit(_floats(self.quat, 4, "pose quat"))

    def apply(self, p):
        """Map points (..., 3) from this pose's frame into its parent frame."""
        return np.asarray(p, float) @ self.R.T + self.pos

    def apply_inverse(self, p):
        return (np.asarray(p, float) - self.pos) @ self.R

    def compose(self, other: "Pose") -> "Pose":
        """self * other: first other, then self."""
        return Pose(self.apply(other.pos), quat_normalize(quat_multiply(self.quat, other.quat)))

    def inverse(self) -> "Pose":
        qi = quat_conjugate(self.quat)
        return Pose(-(quat_to_matrix(qi) @ self.pos), qi)


@dataclass(frozen=True)
class LocalFrame:
    """A z-up frame on the terrain: origin (x, y, z) in the world and the yaw of its x axis."""

    x: float
    y: float
    z: float
    yaw: float

    def pose(self) -> Pose:
        return Pose.from_xyz_yaw(self.x, self.y, self.z, self.yaw)


def stance_frame(feet) -> LocalFrame:
    """The paper's local frame of a stance (section V): origin at the centroid of the four
    feet (4, 3), leg order FL, FR, BL, BR; x from the XY centre of the rear feet to that of
    the front feet; z up. The planner's features and the executor's crawl both use it."""
    f = np.asarray(feet, dtype=float).reshape(4, 3)
    fx = 0.5 * (f[0, 0] + f[1, 0] - f[2, 0] - f[3, 0])
    fy = 0.5 * (f[0, 1] + f[1, 1] - f[2, 1] - f[3, 1])
    if not math.hypot(fx, fy) > 1e-9:
        raise FrameError(f"stance {np.round(f, 4).tolist()}: front and rear feet share their "
                         f"XY centre, so the local frame has no x axis")
    return LocalFrame(float(f[:, 0].mean()), float(f[:, 1].mean()), float(f[:, 2].mean()),
                      math.atan2(fy, fx))


# -- the NED convention -------------------------------------------------------------------
# NED axes in the mocap system's z-up frame: x_ned = x, y_ned = -y, z_ned = -z, a rotation of
# pi about x that is its own inverse. It maps a position (x, y, z) and a quaternion's vector
# part alike, so F q F* for F = (0, 1, 0, 0) is (w, x, -y, -z).
NED_AXES = (1.0, -1.0, -1.0)


# Scalar path on tuples of floats: the conversion runs once per mocap frame (the simulator
# and the bridge, 100 Hz and more), where numpy on 3- and 4-vectors costs several times more
# than the arithmetic. The array functions above are the reference (tests/test_frames.py).
def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _qrot(q, v):
    """v rotated by the unit quaternion q."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def _qunit(q, what="quaternion"):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n == 0 or not math.isfinite(n):
        raise ValueError(f"{what} {tuple(q)!r} cannot be normalised")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _floats(v, n, what):
    t = tuple(v.tolist()) if isinstance(v, np.ndarray) else tuple(float(x) for x in v)
    if len(t) != n:
        raise ValueError(f"{what} needs {n} numbers, got {len(t)}")
    return t


def _ned_flip(p, q):
    sx, sy, sz = NED_AXES
    return (p[0] * sx, p[1] * sy, p[2] * sz), (q[0], q[1] * sx, q[2] * sy, q[3] * sz)


def _positive_w(q):
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def ned_points_to_zup(points):
    """Points (..., 3) given in NED -> the same mocap system's z-up frame (and back)."""
    return np.asarray(points, float) * np.array(NED_AXES)


@dataclass(frozen=True)
class MocapFrame:
    """Where the mocap system's z-up frame sits in the world, and its NED convention.

    `origin` is the mocap frame's pose in the world (z-up). A pose reported in NED is
    first turned into the mocap z-up frame (rotate pi about x), then into the world.
    Quaternions come out with w >= 0.
    """

    origin: Pose

    # The inverse as a matrix: the arithmetic the simulator's emulation has always used, so
    # its samples (and the walking figures built on them) repeat bit for bit.
    @cached_property
    def _inverse_floats(self):
        inv = self.origin.inverse()
        return tuple(float(v) for v in inv.R.ravel()), tuple(float(v) for v in inv.pos), \
            tuple(float(v) for v in inv.quat)

    def world_to_ned(self, world_pose: Pose) -> Pose:
        """A body pose in the world -> what the mocap system reports in NED."""
        x, y, z = _floats(world_pose.pos, 3, "pose pos")
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = self._inverse_floats[0]
        px, py, pz = self._inverse_floats[1]
        local = (r0 * x + r1 * y + r2 * z + px, r3 * x + r4 * y + r5 * z + py,
                 r6 * x + r7 * y + r8 * z + pz)
        q = _qunit(_qmul(self._inverse_floats[2], _floats(world_pose.quat, 4, "pose quat")), "body quaternion")
        pos, quat = _ned_flip(local, q)
        return Pose(np.array(pos), np.array(_positive_w(quat)))

    def ned_to_world(self, ned_pose: Pose) -> Pose:
        """A pose the mocap system reports in NED -> the world."""
        return self.to_world(ned_pose.pos, ned_pose.quat, "ned")

    def to_world(self, pos, quat, convention: str = "ned", offset: Pose | None = None) -> Pose:
        """A source pose ('ned', or 'zup' for the mocap system's z-up frame) -> world, then
        `offset` (a frame fixed to the tracked body, e.g. the robot's body in the markers'
        frame): T_world_src * T_src_rigidbody * T_rigidbody_offset."""
        p = _floats(pos, 3, "pose pos")
        q = _qunit(_floats(quat, 4, "pose quat"))
        if convention == "ned":
            p, q = _ned_flip(p, q)
        elif convention != "zup":
            raise ValueError(f"mocap pose convention must be 'ned' or 'zup', got {convention!r}")
        tc, qc = self.origin.floats
        p = _qrot(qc, p)
        p = (p[0] + tc[0], p[1] + tc[1], p[2] + tc[2])
        q = _qmul(qc, q)
        if offset is not None:
            to, qo = offset.floats
            o = _qrot(q, to)
            p = (p[0] + o[0], p[1] + o[1], p[2] + o[2])
            q = _qmul(q, qo)
        return Pose(np.array(p), np.array(_positive_w(_qunit(q))))
