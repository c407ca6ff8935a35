"""The project's URDF as a MuJoCo model with a free-floating base.

MuJoCo reads the URDF directly (the <mujoco> block in it keeps the foot bodies). Here the
base gets a free joint, the lower-leg cylinders become the capsules of FACTS.md (URDF has no
capsule), and joints are mapped by name to the project's order. The simulator adds terrain,
contacts and actuators on top of `robot_spec()`.
"""

from __future__ import annotations

import numpy as np

from .frames import Pose
from .model import FOOT_FRAMES, JOINT_NAMES, URDF_PATH


def robot_spec(urdf_path=URDF_PATH):
    import mujoco
    spec = mujoco.MjSpec.from_file(str(urdf_path))
    body = spec.worldbody.first_body()
    body.add_freejoint(name="root")
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_CYLINDER and g.name.endswith("_leg_col"):
            g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    return spec


class JointMap:
    """Indices of the project's 12 joints in a compiled MjModel (qpos, qvel, dof)."""

    def __init__(self, model):
        import mujoco
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
        if min(ids) < 0:
            missing = [n for n, i in zip(JOINT_NAMES, ids) if i < 0]
            raise ValueError(f"MuJoCo model lacks joints {missing}")
        self.qpos = np.array([model.jnt_qposadr[i] for i in ids])
        self.qvel = np.array([model.jnt_dofadr[i] for i in ids])
        self.foot_bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f)
                                     for f in FOOT_FRAMES])
        root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "root")
        self.root_qpos = model.jnt_qposadr[root]
        self.root_qvel = model.jnt_dofadr[root]

    def set_state(self, data, q, body: Pose):
        a = self.root_qpos
        data.qpos[a:a + 3] = body.pos
        data.qpos[a + 3:a + 7] = body.quat             # MuJoCo is (w, x, y, z) too
        data.qpos[self.qpos] = q

    def feet_world(self, data) -> np.ndarray:
        return data.xpos[self.foot_bodies].copy()
