"""The LittleDog model: names, joint order, limits, leg geometry, standing pose.

Everything numeric is read from the project's URDF (common/littledog.urdf), the one robot
description that Pinocchio and MuJoCo load too, so that the closed-form kinematics here can
never drift from what the simulator simulates.

Joint order everywhere (DESIGN.md): legs front_left, front_right, back_left, back_right;
within a leg hip_roll, hip_pitch, knee; index = 3 * leg + joint.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).with_name("littledog.urdf")

LEGS = ("front_left", "front_right", "back_left", "back_right")
LEG_JOINTS = ("hip_roll", "hip_pitch", "knee")
JOINT_NAMES = tuple(f"{leg}_{j}" for leg in LEGS for j in LEG_JOINTS)
FOOT_FRAMES = tuple(f"{leg}_foot" for leg in LEGS)
BODY_LINK = "body"
N_LEGS = 4
N_JOINTS = 12

@dataclass(frozen=True)
class LegGeometry:
    """Offsets of one leg, from the URDF, in the body frame at zero joint angles."""

    hip: np.ndarray         # hip_roll joint position in the body frame
    pitch_offset: np.ndarray  # hip_pitch joint from the hip_roll joint
    knee_offset: np.ndarray   # knee from the hip_pitch joint
    foot_offset: np.ndarray   # foot centre from the knee

    @property
    def side(self) -> float:
        """+1 for a left leg, -1 for a right leg."""
        return float(np.sign(self.hip[1]))


@dataclass(frozen=True)
class RobotModel:
    joint_names: tuple
    q_min: np.ndarray
    q_max: np.ndarray
    effort: np.ndarray      # peak torque per joint, N m
    velocity: np.ndarray    # velocity limit per joint, rad/s
    legs: tuple             # LegGeometry per leg
    total_mass: float
    foot_radius: float
    urdf_path: Path

    @property
    def q_stand(self) -> np.ndarray:
        return standing_pose()

    def in_limits(self, q, tol: float = 0.0) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        return (q >= self.q_min - tol) & (q <= self.q_max + tol)


def standing_pose() -> np.ndarray:
    """The standing pose of FACTS.md (used with the MIT model; body about 0.146 m high)."""
    q = np.empty(N_JOINTS)
    for leg, name in enumerate(LEGS):
        left = name.endswith("left")
        front = name.startswith("front")
        q[3 * leg + 0] = 0.1 if left else -0.1
        q[3 * leg + 1] = 1.0 if front else -1.0
        q[3 * leg + 2] = -1.55 if front else 1.55
    return q


def _xyz(el, attr="xyz") -> np.ndarray:
    return np.array([float(v) for v in el.get(attr, "0 0 0").split()])


@lru_cache(maxsize=None)
def load_model(urdf_path: str | Path = URDF_PATH) -> RobotModel:
    root = ET.parse(urdf_path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    links = {link.get("name"): link for link in root.iter("link")}
    q_min, q_max, effort, velocity = (np.empty(N_JOINTS) for _ in range(4))
    for i, name in enumerate(JOINT_NAMES):
        lim = joints[name].find("limit")
        q_min[i], q_max[i] = float(lim.get("lower")), float(lim.get("upper"))
        effort[i], velocity[i] = float(lim.get("effort")), float(lim.get("velocity"))
    legs = []
    for leg in LEGS:
        legs.append(LegGeometry(
            hip=_xyz(joints[f"{leg}_hip_roll"].find("origin")),
            pitch_offset=_xyz(joints[f"{leg}_hip_pitch"].find("origin")),
            knee_offset=_xyz(joints[f"{leg}_knee"].find("origin")),
            foot_offset=_xyz(joints[f"{leg}_foot_fixed"].find("origin")),
        ))
    mass = sum(float(inert.find("mass").get("value"))
               for link in links.values() if (inert := link.find("inertial")) is not None)
    foot_radius = float(links[FOOT_FRAMES[0]].find("collision/geometry/sphere").get("radius"))
    for arr in (q_min, q_max, effort, velocity):
        arr.flags.writeable = False
    return RobotModel(JOINT_NAMES, q_min, q_max, effort, velocity, tuple(legs), mass,
                      foot_radius, Path(urdf_path))
