"""Playback of library steps (the paper's section IV, "Action Execution"): the pieces.

- `Transition`: before a step's joint sequence is played back, every joint moves along a
  cubic spline from its current angle to its angle at the start of the step, in a time that
  grows with how far the body is from the step's start pose, at conservative speeds.
- `IntegralController`: the paper's per-foot integral controller. Every foot f has a 3-vector
  integrator I_f (body frame). The played-back angles j_f become x_f = FK_f(j_f),
  x'_f = x_f + I_f, j'_f = IK_f(x'_f). From the measured state, X_f = POSE(FK_f(measured j_f))
  and x_df = POSE_d^-1(X_f), with POSE_d the step's recorded body pose at that sample, the
  integrators of the feet on the ground update as I'_f = I_f + k (x_df - x_f); a foot in
  flight has its integrator decayed to zero, so that it steps into its intended place once
  the stance feet have put the body where it belongs.
- `sample_at`: the step's recorded joints, body pose and stance at a time into its action.

The executor core's PlaybackState (executor/core.py) strings them together with the
nearest-step policy (executor/policy.py) and walks planned steps with the crawl.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.errors import KinematicsError
from common.frames import Pose, quat_normalize, quat_to_rpy
from common.kinematics import leg_fk, leg_ik

from .spline import CubicSpline, cubic


@dataclass(frozen=True)
class PlaybackConfig:
    # The paper's k is a fraction of the foot error added every control cycle; here
    # k = integral_rate * dt, so that the correction does not depend on the tick rate: at
    # 2 /s (k = 0.02 at 100 Hz) a body error halves in about 0.35 s, slower than the legs'
    # PD (about 50 ms) so the loop stays stable, fast enough to act within one step.
    integral: bool = True            # the integral controller on (off: the recorded angles)
    integral_rate: float = 2.0       # 1/s
    # A foot in flight decays its integrator with this rate: 25 /s leaves 0.03 % of it after
    # a 0.32 s swing, so the foot lands where the step put it relative to the body.
    flight_decay: float = 25.0       # 1/s
    # Beyond the paper: each I_f is kept within this length, so that a foot that slips away
    # (an error the legs cannot correct) never winds the set-points out of reach.
    integral_max: float = 0.05       # m
    # Transitions: conservative speeds, below the crawl's shifts (0.15 m/s mean), so the feet
    # do not slip while the body moves over them.
    body_speed: float = 0.06         # m/s, mean, body towards the step's start pose
    turn_speed: float = 0.3          # rad/s, mean, yaw towards it
    joint_speed: float = 0.8         # rad/s, peak joint speed (as standing up)
    min_transition: float = 0.15     # s
    # The nearest step is too far (summed over the four feet) to reach by moving the joints
    # with the feet where they are: stop with the reason instead. 4 x 6 cm: beyond that a
    # foot is more than half a stride from where the step expects it.
    max_start_distance: float = 0.24  # m
    # A planned step's swing foot at most this far from its foothold: the crawl's longest
    # step (0.11 m) and a margin for the feet's drift since the plan.
    max_planned_reach: float = 0.16   # m
    # A planned step whose swing foot came down further than this from its foothold (the
    # crawl aborted the swing, its centre of mass leaving the support triangle) is walked
    # again from where the feet are: the plan's next footholds assume that foot is there.
    planned_landing: float = 0.03     # m
    planned_retries: int = 2          # at most this many times in a row
    # A step that ends with the body further than this from its recorded end, or tilted
    # further than abort_tilt from it, aborts to stand.
    abort_error: float = 0.06        # m
    abort_tilt: float = 0.25         # rad, roll or pitch


def lerp_pose(a: Pose, b: Pose, s: float) -> Pose:
    """Position linear, rotation by normalised linear quaternion interpolation (the two
    are close: a step's start and end)."""
    qa, qb = np.asarray(a.quat, float), np.asarray(b.quat, float)
    if float(qa @ qb) < 0.0:
        qb = -qb
    return Pose(a.pos + s * (b.pos - a.pos), quat_normalize(qa + s * (qb - qa)))


def pose_error(measured: Pose, desired: Pose) -> tuple[float, float, float]:
    """(position error m, yaw error rad, tilt error rad: the larger of roll and pitch)."""
    pos = float(np.linalg.norm(np.asarray(measured.pos) - np.asarray(desired.pos)))
    rm, rd = quat_to_rpy(measured.quat), quat_to_rpy(desired.quat)
    d = (rm - rd + np.pi) % (2 * np.pi) - np.pi
    return pos, abs(float(d[2])), float(max(abs(d[0]), abs(d[1])))


class IntegralController:
    """The paper's per-foot integrators I_f (4, 3), body frame."""

    def __init__(self, config: PlaybackConfig, model):
        self.cfg = config
        self.model = model
        self.I = np.zeros((4, 3))
        self.ik_failures = 0

    def reset(self) -> None:
        self.I[:] = 0.0

    def command(self, q_play) -> np.ndarray:
        """j'_f = IK_f(FK_f(j_f) + I_f) for the played-back angles j (12,)."""
        q_play = np.asarray(q_play, float)
        if not self.cfg.integral:
            return q_play.copy()
        out = np.empty(12)
        for f in range(4):
            j = q_play[3 * f:3 * f + 3]
            x = leg_fk(f, j, self.model) + self.I[f]
            out[3 * f:3 * f + 3] = self._ik(f, x, j)
        return out

    def uncorrected(self, q_cmd) -> np.ndarray:
        """The played-back angles whose command is q_cmd: IK_f(FK_f(q_cmd_f) - I_f). A
        transition starts from these, so the command stays continuous whatever I_f holds."""
        q_cmd = np.asarray(q_cmd, float)
        if not self.cfg.integral:
            return q_cmd.copy()
        out = np.empty(12)
        for f in range(4):
            j = q_cmd[3 * f:3 * f + 3]
            out[3 * f:3 * f + 3] = self._ik(f, leg_fk(f, j, self.model) - self.I[f], j)
        return out

    def _ik(self, f, x, fallback):
        try:
            return leg_ik(f, x, self.model)
        except KinematicsError:
            # Out of reach or past a limit: the angles without the correction, which the
            # step itself reached.
            self.ik_failures += 1
            return np.asarray(fallback, float).copy()

    def update(self, q_measured, body_measured: Pose, body_desired: Pose, stance, dt: float) -> None:
        """I'_f = I_f + k (x_df - x_f) for the feet on the ground; a flight foot decays."""
        if not self.cfg.integral or dt <= 0.0:
            return
        q = np.asarray(q_measured, float)
        x = np.array([leg_fk(f, q[3 * f:3 * f + 3], self.model) for f in range(4)])   # x_f
        X = body_measured.apply(x)                                                   # X_f = POSE(x_f)
        x_d = body_desired.apply_inverse(X)                                          # x_df
        k = self.cfg.integral_rate * dt
        stance = np.asarray(stance, bool)
        self.I[stance] += k * (x_d[stance] - x[stance])
        self.I[~stance] *= math.exp(-self.cfg.flight_decay * dt)
        n = np.linalg.norm(self.I, axis=1)
        over = n > self.cfg.integral_max
        if over.any():
            self.I[over] *= (self.cfg.integral_max / n[over])[:, None]


class Transition:
    """Joints along a cubic spline from q_from to the step's start angles; the body pose the
    integrators aim at moves with the same cubic from body_from to the step's start pose."""

    def __init__(self, config: PlaybackConfig, q_from, q_to, body_now: Pose, body_from: Pose,
                 body_to: Pose):
        dist, dyaw, _ = pose_error(body_now, body_to)
        joints = 1.5 * float(np.max(np.abs(np.asarray(q_to) - np.asarray(q_from))))   # cubic peak / mean
        self.duration = max(config.min_transition, dist / config.body_speed, dyaw / config.turn_speed,
                            joints / config.joint_speed)
        self.spline = CubicSpline(q_from, q_to, self.duration)
        self.body_from, self.body_to = body_from, body_to

    def __call__(self, t: float) -> tuple[np.ndarray, Pose]:
        """(played-back angles, desired body pose) at t since the start."""
        q, _ = self.spline(t)
        return q, lerp_pose(self.body_from, self.body_to, float(cubic(t / self.duration)))

    def done(self, t: float) -> bool:
        return self.spline.done(t)


def sample_at(step, tau: float) -> tuple[np.ndarray, Pose, np.ndarray]:
    """The step's (joints, body pose, stance) at tau seconds into its action, the joints and
    body interpolated between the 100 Hz samples, the stance of the sample before."""
    t = step.t - step.t[0]
    k = int(np.searchsorted(t, tau, side="right")) - 1
    k = min(max(k, 0), step.n - 1)
    if k + 1 < step.n and tau > t[k]:
        s = (tau - t[k]) / (t[k + 1] - t[k])
        q = step.q[k] + s * (step.q[k + 1] - step.q[k])
        a = Pose(step.body_pos[k], step.body_quat[k])
        b = Pose(step.body_pos[k + 1], step.body_quat[k + 1])
        return q, lerp_pose(a, b, s), step.stance[k]
    return step.q[k].copy(), Pose(step.body_pos[k], quat_normalize(step.body_quat[k])), step.stance[k]
