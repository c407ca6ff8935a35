"""Leg kinematics of LittleDog: closed-form FK and IK per leg, Pinocchio FK and Jacobians.

The closed form is what runs in the 100 Hz loop (a few microseconds a leg); Pinocchio is the
reference it is tested against and the source of Jacobians. Both read the same URDF.

Leg chain (URDF): hip_roll about x at `hip`, then `pitch_offset` (lateral), hip_pitch about y,
`knee_offset` (down the upper leg), knee about y, `foot_offset` to the foot centre.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .errors import KinematicsError
from .frames import Pose
from .model import FOOT_FRAMES, JOINT_NAMES, LEGS, N_LEGS, RobotModel, load_model


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _ry_apply(a: float, v) -> tuple:
    c, s = math.cos(a), math.sin(a)
    return (v[0] * c + v[2] * s, v[1], -v[0] * s + v[2] * c)


class _Leg:
    """One leg's geometry and limits as Python floats: arithmetic on NumPy scalars costs
    several times more, and these run several times per 10 ms tick. The same values as
    the model's arrays, so the results are bit for bit those of the arrays."""

    __slots__ = ("F", "K", "L1", "L2", "P", "front", "hi", "hip", "lo", "name", "psi_f")

    def __init__(self, model: RobotModel, leg: int):
        g = model.legs[leg]
        self.hip, self.P = tuple(g.hip.tolist()), tuple(g.pitch_offset.tolist())
        self.K, self.F = tuple(g.knee_offset.tolist()), tuple(g.foot_offset.tolist())
        self.L1 = -self.K[2]
        self.L2 = math.hypot(self.F[0], self.F[2])
        self.psi_f = math.atan2(-self.F[0], -self.F[2])     # lower-leg angle offset to the foot
        i0 = 3 * leg
        self.lo = tuple(model.q_min[i0:i0 + 3].tolist())
        self.hi = tuple(model.q_max[i0:i0 + 3].tolist())
        self.name = LEGS[leg]
        self.front = self.name.startswith("front")


_LEG_CACHE: dict = {}


def leg_constants(model: RobotModel) -> tuple:
    """The four legs of `model` as _Leg (cached per model object)."""
    hit = _LEG_CACHE.get(id(model))
    if hit is None or hit[0] is not model:
        hit = _LEG_CACHE[id(model)] = (model, tuple(_Leg(model, i) for i in range(N_LEGS)))
    return hit[1]


def leg_fk(leg: int, q_leg, model: RobotModel | None = None) -> np.ndarray:
    """Foot centre of one leg in the body frame from its (hip_roll, hip_pitch, knee).

    Scalar arithmetic on purpose: a few microseconds a leg, where NumPy on 3-vectors costs
    tens (this runs several times per 10 ms tick).
    """
    g = leg_constants(model or load_model())[leg]
    return np.array(_foot(g, float(q_leg[0]), float(q_leg[1]), float(q_leg[2])))


def _foot(g: _Leg, r: float, p: float, k: float) -> tuple:
    """leg_fk as a tuple of floats."""
    P = g.P
    a = _ry_apply(p, g.K)
    b = _ry_apply(p + k, g.F)
    vx, vy, vz = P[0] + a[0] + b[0], P[1] + a[1] + b[1], P[2] + a[2] + b[2]
    cr, sr = math.cos(r), math.sin(r)
    h = g.hip
    return (h[0] + vx, h[1] + vy * cr - vz * sr, h[2] + vy * sr + vz * cr)


def knee_fk(leg: int, q_leg, model: RobotModel | None = None) -> np.ndarray:
    """The knee joint of one leg in the body frame from its (hip_roll, hip_pitch, knee)."""
    g = leg_constants(model or load_model())[leg]
    r, p = float(q_leg[0]), float(q_leg[1])
    a = _ry_apply(p, g.K)
    vx, vy, vz = g.P[0] + a[0], g.P[1] + a[1], g.P[2] + a[2]
    cr, sr = math.cos(r), math.sin(r)
    h = g.hip
    return np.array([h[0] + vx, h[1] + vy * cr - vz * sr, h[2] + vy * sr + vz * cr])


def feet_body(q, model: RobotModel | None = None) -> np.ndarray:
    """(4, 3) foot centres in the body frame from the 12 joint angles."""
    legs = leg_constants(model or load_model())
    q = np.asarray(q, float).tolist()
    return np.array([_foot(legs[i], q[3 * i], q[3 * i + 1], q[3 * i + 2]) for i in range(N_LEGS)])


def feet_world(q, body: Pose, model: RobotModel | None = None) -> np.ndarray:
    """(4, 3) foot centres in the world frame from joint angles and the body pose."""
    return body.apply(feet_body(q, model))


def _wrap_into(angle: float, lo: float, hi: float) -> float:
    """Shift angle by multiples of 2 pi into [lo, hi] when possible (limits span > 2 pi)."""
    for k in (0, -1, 1, -2, 2):
        a = angle + 2 * math.pi * k
        if lo - 1e-9 <= a <= hi + 1e-9:
            return a
    return angle


def leg_ik(leg: int, foot, model: RobotModel | None = None, check_limits: bool = True) -> np.ndarray:
    """Joint angles (hip_roll, hip_pitch, knee) that put the foot centre at `foot` (body frame).

    The knee bends the way LittleDog's does: the lower leg folds backwards on the front legs
    and forwards on the back legs. Of the two hip-roll branches (foot below the hip, as in
    every walking pose, or the leg folded up above it) the first within the limits is taken.
    Raises KinematicsError when the target is out of reach or needs angles outside limits.
    """
    g = leg_constants(model or load_model())[leg]
    d = (float(foot[0]) - g.hip[0], float(foot[1]) - g.hip[1], float(foot[2]) - g.hip[2])
    s = g.P[1]                              # lateral offset of the leg plane
    ryz2 = d[1] ** 2 + d[2] ** 2
    if ryz2 < s * s:
        raise KinematicsError(f"{g.name}: foot target {np.round(foot, 4).tolist()} is inside the hip "
                              f"(lateral distance {math.sqrt(ryz2):.4f} m < {abs(s):.4f} m)")
    lo, hi = g.lo, g.hi
    h = math.sqrt(ryz2 - s * s)
    first = None
    for z_l in (-h, h):
        q = _leg_branch(g, d, z_l, foot)
        if lo[0] <= q[0] <= hi[0] and lo[1] <= q[1] <= hi[1] and lo[2] <= q[2] <= hi[2]:
            return np.array(q)
        bad = [(JOINT_NAMES[3 * leg + j], q[j], lo[j], hi[j]) for j in range(3) if not lo[j] <= q[j] <= hi[j]]
        first = first or (q, bad)
    q, bad = first
    if check_limits:
        desc = ", ".join(f"{n} = {v:.3f} outside [{a}, {b}]" for n, v, a, b in bad)
        raise KinematicsError(f"{g.name}: foot target {np.round(foot, 4).tolist()} needs {desc}")
    return np.array(q)


def _leg_branch(g: _Leg, d, z_l, foot) -> list:
    """One IK branch: z_l is the foot's height below (< 0) or above the hip in the leg plane."""
    s = g.P[1]
    L1, L2 = g.L1, g.L2
    # Hip roll: in the y-z plane the leg is the vector (s, z_l) rotated by the roll angle.
    roll = (math.atan2(d[2], d[1]) - math.atan2(z_l, s) + math.pi) % (2 * math.pi) - math.pi

    # Pitch and knee: a planar two-link chain in the rolled leg plane. Angles psi are
    # measured from straight down, positive towards -x (what a positive y rotation does).
    x = d[0]
    r2 = x * x + z_l * z_l
    c = (r2 - L1 * L1 - L2 * L2) / (2 * L1 * L2)
    if c > 1 + 1e-12 or c < -1 - 1e-12:
        raise KinematicsError(f"{g.name}: foot target {np.round(foot, 4).tolist()} is out of reach "
                              f"(distance {math.sqrt(r2):.4f} m from the hip_pitch axis, "
                              f"reach {abs(L1 - L2):.4f}..{L1 + L2:.4f} m)")
    gamma = math.acos(min(1.0, max(-1.0, c)))
    if g.front:
        gamma = -gamma
    psi_t = math.atan2(-x, -z_l)
    pitch = psi_t - math.atan2(L2 * math.sin(gamma), L1 + L2 * math.cos(gamma))
    knee = gamma - g.psi_f

    q = [roll, pitch, knee]
    for j in range(3):
        lo, hi = g.lo[j], g.hi[j]
        a = _wrap_into(q[j], lo, hi) if j else q[j]
        # Angles a rounding error outside a limit are on it.
        if lo - 1e-9 < a < lo:
            a = lo
        elif hi < a < hi + 1e-9:
            a = hi
        q[j] = a
    return q


def ik_body(feet, model: RobotModel | None = None, check_limits: bool = True) -> np.ndarray:
    """12 joint angles putting the four feet at `feet` (4, 3) in the body frame."""
    model = model or load_model()
    feet = np.asarray(feet, float)
    return np.concatenate([leg_ik(i, feet[i], model, check_limits) for i in range(N_LEGS)])


def ik_world(feet_w, body: Pose, model: RobotModel | None = None, check_limits: bool = True):
    return ik_body(body.apply_inverse(feet_w), model, check_limits)


# ---------------------------------------------------------------- Pinocchio

class PinocchioModel:
    """Pinocchio view of the URDF with a free-flyer base, mapped by joint name.

    Pinocchio orders joints its own way; `q_index[i]` is where joint i of the project's
    order sits in Pinocchio's configuration vector.
    """

    def __init__(self, urdf_path=None):
        import pinocchio as pin
        self.pin = pin
        model = load_model() if urdf_path is None else load_model(urdf_path)
        self.model = pin.buildModelFromUrdf(str(model.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self.q_index = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in JOINT_NAMES])
        self.v_index = np.array([self.model.joints[self.model.getJointId(n)].idx_v for n in JOINT_NAMES])
        self.foot_ids = [self.model.getFrameId(f) for f in FOOT_FRAMES]

    def configuration(self, q, body: Pose | None = None) -> np.ndarray:
        body = body or Pose.identity()
        qp = self.pin.neutral(self.model)
        qp[0:3] = body.pos
        w, x, y, z = body.quat
        qp[3:7] = [x, y, z, w]                      # Pinocchio stores (x, y, z, w)
        qp[self.q_index] = q
        return qp

    def feet_world(self, q, body: Pose | None = None) -> np.ndarray:
        pin = self.pin
        pin.framesForwardKinematics(self.model, self.data, self.configuration(q, body))
        return np.array([self.data.oMf[f].translation.copy() for f in self.foot_ids])

    def foot_jacobians(self, q, body: Pose | None = None, frame: str = "body") -> np.ndarray:
        """(4, 3, 12) d foot position / d joint angle (project joint order).

        frame="body": foot velocity in the body frame with the base fixed, the Jacobian that
        maps joint torques to foot forces (tau = J^T f). frame="world": in the world frame.
        """
        pin = self.pin
        qp = self.configuration(q, body)
        pin.computeJointJacobians(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        R = self.data.oMf[self.model.getFrameId("body")].rotation
        out = np.empty((N_LEGS, 3, 12))
        for i, fid in enumerate(self.foot_ids):
            J = pin.getFrameJacobian(self.model, self.data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            Jq = J[:, self.v_index]
            out[i] = R.T @ Jq if frame == "body" else Jq
        return out

    def total_mass(self) -> float:
        return float(self.pin.computeTotalMass(self.model))


@lru_cache(maxsize=1)
def pinocchio_model() -> PinocchioModel:
    return PinocchioModel()
