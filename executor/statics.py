"""Statics of the stance: how the weight splits over the feet and the joint torques that carry it.

The leg Jacobians are the closed-form derivatives of the leg FK (scalar arithmetic, a few
microseconds a leg): this runs every 10 ms tick and a few dozen times per step plan, where
Pinocchio's Jacobians cost a millisecond or two a call in Python. They agree with
Pinocchio's (tests/test_gait.py).
"""

from __future__ import annotations

import math

import numpy as np

from common.frames import Pose


def stance_forces(com_xy, feet_xy, stance, weight: float) -> np.ndarray:
    """Vertical ground forces (4,) on the stance feet carrying `weight` with no moment about
    the centre of mass: barycentric for three feet, least-norm for four."""
    idx = np.flatnonzero(stance)
    f = np.zeros(4)
    if len(idx) < 3:
        f[idx] = weight / max(len(idx), 1)
        return f
    A = np.vstack([np.ones(len(idx)), feet_xy[idx, 0] - com_xy[0], feet_xy[idx, 1] - com_xy[1]])
    b = np.array([weight, 0.0, 0.0])
    sol = np.linalg.lstsq(A, b, rcond=None)[0]
    f[idx] = np.clip(sol, 0.0, weight)
    return f


def leg_jacobian(leg: int, q_leg, model) -> tuple[np.ndarray, np.ndarray]:
    """Foot position (3,) and d foot / d (roll, pitch, knee) (3, 3), body frame.

    FK: foot = hip + Rx(roll) (P + Ry(pitch) K + Ry(pitch + knee) F), as common.kinematics.
    """
    g = model.legs[leg]
    r, p, k = float(q_leg[0]), float(q_leg[1]), float(q_leg[2])
    P, K, F = g.pitch_offset, g.knee_offset, g.foot_offset
    cp, sp, ck, sk = math.cos(p), math.sin(p), math.cos(p + k), math.sin(p + k)
    a = (K[0] * cp + K[2] * sp, K[1], -K[0] * sp + K[2] * cp)          # Ry(p) K
    b = (F[0] * ck + F[2] * sk, F[1], -F[0] * sk + F[2] * ck)          # Ry(p+k) F
    da = (-K[0] * sp + K[2] * cp, 0.0, -K[0] * cp - K[2] * sp)         # d/dp of Ry(p) K
    db = (-F[0] * sk + F[2] * ck, 0.0, -F[0] * ck - F[2] * sk)
    v = (P[0] + a[0] + b[0], P[1] + a[1] + b[1], P[2] + a[2] + b[2])
    cr, sr = math.cos(r), math.sin(r)
    h = g.hip
    pos = np.array([h[0] + v[0], h[1] + v[1] * cr - v[2] * sr, h[2] + v[1] * sr + v[2] * cr])
    J = np.array([
        [0.0, da[0] + db[0], db[0]],
        [-v[1] * sr - v[2] * cr, -(da[2] + db[2]) * sr, -db[2] * sr],
        [v[1] * cr - v[2] * sr, (da[2] + db[2]) * cr, db[2] * cr]])
    return pos, J


def gravity_torques(q, body: Pose, stance, model, com_xy=None) -> np.ndarray:
    """Joint torques that make the stance feet push the weight into the ground: tau = -J^T f."""
    q = np.asarray(q, float)
    R = body.R
    feet, jac = [], []
    for leg in range(4):
        p, J = leg_jacobian(leg, q[3 * leg:3 * leg + 3], model)
        feet.append(p)
        jac.append(J)
    feet = np.asarray(feet) @ R.T + body.pos
    f_z = stance_forces(body.pos[:2] if com_xy is None else com_xy, feet[:, :2], np.asarray(stance, bool),
                        model.total_mass * 9.81)
    tau = np.zeros(12)
    down = R.T @ np.array([0.0, 0.0, 1.0])       # world up in the body frame
    for leg in range(4):
        if f_z[leg] > 0:
            tau[3 * leg:3 * leg + 3] = -jac[leg].T @ (f_z[leg] * down)
    return tau
