"""Statics of the stance: how the weight splits over the feet and the joint torques that carry it."""

from __future__ import annotations

import numpy as np

from common.frames import Pose
from common.kinematics import feet_world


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


def gravity_torques(q, body: Pose, stance, model, com_xy=None) -> np.ndarray:
    """Joint torques that make the stance feet push the weight into the ground: tau = -J^T f."""
    from common.kinematics import pinocchio_model
    pm = pinocchio_model()
    feet = feet_world(q, body, model)
    f_z = stance_forces(body.pos[:2] if com_xy is None else com_xy, feet[:, :2], np.asarray(stance, bool), model.total_mass * 9.81)
    J = pm.foot_jacobians(q)                    # body frame, (4, 3, 12)
    R = body.R
    tau = np.zeros(12)
    for leg in range(4):
        if f_z[leg] > 0:
            grf_body = R.T @ np.array([0.0, 0.0, f_z[leg]])
            tau -= J[leg].T @ grf_body
    return tau
