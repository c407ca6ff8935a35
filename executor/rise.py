"""Rising in place: from where damping sat the robot down, with four feet on the ground.

The stand's joint-space rise (a spline from the measured angles to the standing pose)
assumes folded legs that are free to move. After damping has sat a walking robot down, its
feet stand on the ground wherever the crawl had put them, often with the centre of mass
near an edge of the support; moving the joints straight to the standing pose drags the
feet and can tip the body over (measured: the 1 s mocap drop-out of `trajlib faults`).
Rising in place puts a foot that is a little above the ground down first, keeps the four
feet where they are and moves the body, by a minimum-jerk path, to a level pose above the
middle of the four feet at standing height (lower where a leg cannot reach that high).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.errors import KinematicsError
from common.frames import Pose, quat_from_rpy, stance_frame, tilt_of
from common.kinematics import feet_body, feet_world, ik_world
from common.model import RobotModel, standing_pose
from common.footholds import terrain_height

from .gait import lerp_pose_rpy
from .spline import min_jerk

ON_GROUND = 0.03        # m: a foot this near the map's ground (plus its radius) stands on it
SPEED = 0.05            # m/s of the body along the path
TURN_RATE = 0.4         # rad/s of roll and pitch back to level
MIN_TIME = 0.5          # s
LIFTED = 0.004          # m: a foot higher than this above the ground is put down first
DOWN_TIME = 0.25        # s to put it down
LOWER_BY = (0.0, 0.01, 0.02, 0.03, 0.04, 0.05)   # m below standing height, tried in turn


@dataclass(frozen=True)
class RiseInPlace:
    feet_from: np.ndarray   # (4, 3) the measured feet, world
    feet: np.ndarray        # (4, 3) the same pressed onto the map's ground, then held there
    start: Pose
    target: Pose
    t_down: float           # s: the feet go down first, the body still
    duration: float         # s: then the body's path

    def _s(self, tau: float, t0: float, length: float) -> float:
        return float(min_jerk(min(max((tau - t0) / length, 0.0), 1.0))) if length > 0 else 1.0

    def feet_at(self, tau: float) -> np.ndarray:
        return self.feet_from + self._s(tau, 0.0, self.t_down) * (self.feet - self.feet_from)

    def body_at(self, tau: float) -> Pose:
        return lerp_pose_rpy(self.start, self.target, self._s(tau, self.t_down, self.duration))

    def done(self, tau: float) -> bool:
        return tau >= self.t_down + self.duration


def _reachable(model: RobotModel, body: Pose, feet) -> bool:
    try:
        ik_world(feet, body, model)
    except KinematicsError:
        return False
    return True


def rise_in_place(q, body: Pose, terrain, model: RobotModel, com_offset=(0.0, 0.0)) -> RiseInPlace | None:
    """The rise from this measured state, or None when it does not apply: a foot off the
    ground (or no map to tell), or no level pose above the feet that every leg reaches."""
    if terrain is None or body is None or q is None:
        return None
    measured = feet_world(q, body, model)
    ground = np.asarray(terrain_height(terrain, measured[:, 0], measured[:, 1]), float) + model.foot_radius
    if not np.all(np.abs(measured[:, 2] - ground) < ON_GROUND):
        return None
    # A foot a little above the ground (damping caught a swing near its end) goes down
    # first: moving the body toward the middle of four feet while the support is three
    # tipped it toward the fourth (measured).
    feet = np.column_stack([measured[:, :2], np.minimum(measured[:, 2], ground)])
    t_down = DOWN_TIME if np.any(measured[:, 2] - ground > LIFTED) else 0.0
    yaw = stance_frame(feet).yaw
    quat = quat_from_rpy(0.0, 0.0, yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    com = np.array([c * com_offset[0] - s * com_offset[1], s * com_offset[0] + c * com_offset[1]])
    xy = feet[:, :2].mean(axis=0) - com
    height = -float(feet_body(standing_pose(), model)[:, 2].mean())
    for dz in LOWER_BY:
        target = Pose(np.array([xy[0], xy[1], feet[:, 2].mean() + height - dz]), quat)
        if _reachable(model, target, feet):
            break
    else:
        return None
    tilt = tilt_of(body.quat)
    duration = max(MIN_TIME, float(np.linalg.norm(target.pos - body.pos)) / SPEED, tilt / TURN_RATE)
    return RiseInPlace(measured, feet, Pose(np.asarray(body.pos, float).copy(), np.asarray(body.quat, float).copy()),
                       target, t_down, duration)
