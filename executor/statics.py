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
from common.kinematics import leg_constants


def stance_forces(com_xy, feet_xy, stance, weight: float) -> np.ndarray:
    """Vertical ground forces (4,) on the stance feet carrying `weight` with no moment about
    the centre of mass: barycentric for three feet, least-norm for four.

    Closed form (this runs every tick): the least-norm solution lies in the span of the
    constraint rows, f_i = a + b . u_i with u_i the feet about their centroid, which gives
    a = weight / n and a 2 x 2 solve for b. For three feet that is the unique (barycentric)
    solution. It equals np.linalg.lstsq to round-off (tests/test_tick_cost.py); a support
    too thin for that (feet nearly on a line) goes to lstsq as before.
    """
    f = np.zeros(4)
    legs = [i for i in range(4) if stance[i]]
    n = len(legs)
    if n < 3:
        if n:
            f[legs] = weight / n
        return f
    xs = [float(feet_xy[i][0]) for i in legs]
    ys = [float(feet_xy[i][1]) for i in legs]
    mx, my = sum(xs) / n, sum(ys) / n
    ux = [x - mx for x in xs]
    uy = [y - my for y in ys]
    sxx = sum(u * u for u in ux)
    syy = sum(v * v for v in uy)
    sxy = sum(u * v for u, v in zip(ux, uy))
    det = sxx * syy - sxy * sxy
    if not det > 1e-4 * (sxx + syy) ** 2:        # feet nearly on a line: the general solver
        return _stance_forces_lstsq(com_xy, feet_xy, stance, weight)
    ex, ey = mx - float(com_xy[0]), my - float(com_xy[1])
    bx = -weight * (syy * ex - sxy * ey) / det
    by = -weight * (sxx * ey - sxy * ex) / det
    a = weight / n
    for i, u, v in zip(legs, ux, uy):
        fi = a + bx * u + by * v
        f[i] = min(max(fi, 0.0), weight)           # np.clip's value
    return f


def _stance_forces_lstsq(com_xy, feet_xy, stance, weight: float) -> np.ndarray:
    """stance_forces by the general least-squares solver (the formula before the closed form)."""
    com_xy, feet_xy = np.asarray(com_xy, float), np.asarray(feet_xy, float)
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
    pos, J = _leg_jacobian(leg, float(q_leg[0]), float(q_leg[1]), float(q_leg[2]), model)
    return np.array(pos), np.array(J)


def _leg_jacobian(leg: int, r: float, p: float, k: float, model) -> tuple[tuple, tuple]:
    """leg_jacobian as tuples of floats: no small arrays on the tick's path."""
    g = leg_constants(model)[leg]
    P, K, F = g.P, g.K, g.F
    cp, sp, ck, sk = math.cos(p), math.sin(p), math.cos(p + k), math.sin(p + k)
    a = (K[0] * cp + K[2] * sp, K[1], -K[0] * sp + K[2] * cp)          # Ry(p) K
    b = (F[0] * ck + F[2] * sk, F[1], -F[0] * sk + F[2] * ck)          # Ry(p+k) F
    da = (-K[0] * sp + K[2] * cp, 0.0, -K[0] * cp - K[2] * sp)         # d/dp of Ry(p) K
    db = (-F[0] * sk + F[2] * ck, 0.0, -F[0] * ck - F[2] * sk)
    v = (P[0] + a[0] + b[0], P[1] + a[1] + b[1], P[2] + a[2] + b[2])
    cr, sr = math.cos(r), math.sin(r)
    h = g.hip
    pos = (h[0] + v[0], h[1] + v[1] * cr - v[2] * sr, h[2] + v[1] * sr + v[2] * cr)
    J = ((0.0, da[0] + db[0], db[0]),
         (-v[1] * sr - v[2] * cr, -(da[2] + db[2]) * sr, -db[2] * sr),
         (v[1] * cr - v[2] * sr, (da[2] + db[2]) * cr, db[2] * cr))
    return pos, J


def gravity_torques(q, body: Pose, stance, model, com_xy=None) -> np.ndarray:
    """Joint torques that make the stance feet push the weight into the ground: tau = -J^T f.

    Scalar arithmetic per leg (the tick's path): the same products as the matrix form, summed
    in another order, so equal to it to round-off (tests/test_tick_cost.py)."""
    q = np.asarray(q, float).tolist()
    R = body.R.tolist()
    px, py = float(body.pos[0]), float(body.pos[1])
    jac = []
    feet_xy = []
    for leg in range(4):
        p, J = _leg_jacobian(leg, q[3 * leg], q[3 * leg + 1], q[3 * leg + 2], model)
        jac.append(J)
        feet_xy.append((R[0][0] * p[0] + R[0][1] * p[1] + R[0][2] * p[2] + px,
                        R[1][0] * p[0] + R[1][1] * p[1] + R[1][2] * p[2] + py))
    f_z = stance_forces((px, py) if com_xy is None else com_xy, feet_xy, [bool(s) for s in stance],
                        model.total_mass * 9.81).tolist()
    tau = np.zeros(12)
    d0, d1, d2 = R[2]                            # world up in the body frame: R^T e_z
    for leg in range(4):
        fz = f_z[leg]
        if fz > 0:
            J = jac[leg]
            u0, u1, u2 = fz * d0, fz * d1, fz * d2
            for j in range(3):
                tau[3 * leg + j] = -(J[0][j] * u0 + J[1][j] * u1 + J[2][j] * u2)
    return tau
