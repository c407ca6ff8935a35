"""One executor tick: state in, joint command out. No sockets, no clocks.

The same core runs inside the 100 Hz process (executor/__main__.py) and inside an
in-process harness that steps the simulator as fast as it can. Each tick starts from a
zeroed (limp) command; the safety layer runs before and after the controller.

Modes: limp, stand (rise by cubic splines to the standing pose, then hold the feet where
they are), walk (teleoperation or a footstep plan through the crawl), playback (the place
for library playback: the nearest-step policy arrives with the planner), hold (state went
stale: keep the last set-points), damp, e-stop (latched until reset).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.frames import Pose, quat_from_rpy, quat_to_rpy
from common.kinematics import feet_world
from common.model import load_model, standing_pose
from lcmtypes import joint_command_t

from .gait import CrawlGait, GaitConfig
from .statics import gravity_torques
from .safety import JointCommand, SafetyConfig, post_check, pre_check, stale_action
from .spline import CubicSpline

LIMP, STAND, WALK, PLAYBACK, DAMP, ESTOP, HOLD = range(7)     # executor_status_t.MODE_*
MODE_NAMES = {LIMP: "limp", STAND: "stand", WALK: "walk", PLAYBACK: "playback", DAMP: "damp",
              ESTOP: "estop", HOLD: "hold"}


@dataclass(frozen=True)
class ExecutorConfig:
    kp: tuple = (20.0, 20.0, 16.0)       # hip_roll, hip_pitch, knee (N m / rad)
    kd: tuple = (0.40, 0.40, 0.30)       # N m s / rad
    gravity_ff: bool = True              # feed-forward torques carrying the weight
    stand_speed: float = 0.8             # peak joint speed while rising, rad/s
    autostand: bool = True
    teleop_timeout: float = 0.5          # TELEOP older than this counts as zero velocity
    body_ki: float = 1.5                 # integral correction of the body pose, 1/s
    body_i_max: float = 0.02             # m (and rad for roll/pitch)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)


@dataclass
class TickInput:
    t: float                              # seconds, monotonic (or simulated)
    q: np.ndarray | None = None           # JOINT_STATE
    qd: np.ndarray | None = None
    joint_age: float = np.inf
    body: Pose | None = None              # BODY_POSE
    pose_valid: bool = False
    pose_age: float = np.inf
    teleop: tuple | None = None           # (vx, vy, yaw_rate) body frame
    teleop_age: float = np.inf
    estop: bool = False
    estop_reason: str = ""
    request: str | None = None            # "stand", "walk", "limp", "reset"


@dataclass
class TickOutput:
    command: JointCommand
    mode: int
    reason: str
    step: int
    stance: np.ndarray
    body_target: Pose | None = None
    feet_target: np.ndarray | None = None
    safety_note: str = ""               # what the post-check changed in the command, if anything


class ExecutorCore:
    def __init__(self, config: ExecutorConfig = ExecutorConfig(), terrain=None):
        self.cfg = config
        self.model = load_model()
        self.terrain = terrain
        self.kp = np.tile(config.kp, 4)
        self.kd = np.tile(config.kd, 4)
        self.mode = LIMP
        self.reason = "waiting for state"
        self.gait = CrawlGait(config.gait, terrain, self.model)
        self._spline = None
        self._spline_t0 = 0.0
        self._holding = False            # stand: risen and holding the feet
        self._last_pd = None             # last PD command, for hold
        self._resume = None              # mode to go back to after a hold
        self._gait_clock = 0.0           # advances only while the gait may move
        self._last_t = None
        self._estop_latched = False
        self._autostand_blocked = False
        self._stale_since = None         # when the state went stale (hold, then damp)
        self._integral = np.zeros(5)     # x, y, z, roll, pitch
        self.ticks = 0
        # Load what the first walking tick needs now, not 100 ms into a 10 ms tick.
        from common.kinematics import pinocchio_model
        pinocchio_model()

    # -------------------------------------------------------- helpers

    def _begin_stand(self, inp: TickInput):
        self.mode = STAND
        self._holding = False
        self._spline = CubicSpline.with_speed(inp.q, standing_pose(), self.cfg.stand_speed)
        self._spline_t0 = inp.t
        self.reason = "rising to the standing pose"

    def _begin_hold_feet(self, inp: TickInput):
        """Standing done: hold the feet where they are now, body over them (walk-ready)."""
        feet = feet_world(inp.q, inp.body, self.model)
        self.gait.start(feet, inp.body, self._gait_clock)
        self._holding = True
        self._integral[:] = 0.0
        self.reason = "standing"

    def _pd(self, q_des, qd_des=None) -> JointCommand:
        c = JointCommand.zero()
        c.mode = joint_command_t.MODE_PD
        c.q_des = np.asarray(q_des, float).copy()
        c.qd_des = np.zeros(12) if qd_des is None else np.asarray(qd_des, float).copy()
        c.kp, c.kd = self.kp.copy(), self.kd.copy()
        return c

    def _corrected_body(self, target: Pose, measured: Pose, dt: float) -> Pose:
        """The paper's idea of an integral correction of the body pose: command the body
        where it must be for the real one to end up at the target."""
        rt, rm = quat_to_rpy(target.quat), quat_to_rpy(measured.quat)
        err = np.r_[target.pos - measured.pos, rt[:2] - rm[:2]]
        self._integral = np.clip(self._integral + self.cfg.body_ki * err * dt,
                                 -self.cfg.body_i_max, self.cfg.body_i_max)
        pos = target.pos + self._integral[:3]
        return Pose(pos, quat_from_rpy(rt[0] + self._integral[3], rt[1] + self._integral[4], rt[2]))

    def _gait_command(self, inp: TickInput, dt: float):
        self.gait.observe_feet(feet_world(inp.q, inp.body, self.model))
        self.gait.observe_body(inp.body)
        out = self.gait.update(self._gait_clock)
        body_cmd = self._corrected_body(out.body, inp.body, dt)
        q = self.gait.joint_targets(out, body_cmd)
        cmd = self._pd(q)
        if self.cfg.gravity_ff:
            cmd.tau_ff = gravity_torques(inp.q, inp.body, out.stance, self.model)
        return cmd, out

    # -------------------------------------------------------- the tick

    def tick(self, inp: TickInput) -> TickOutput:
        self.ticks += 1
        dt = 0.0 if self._last_t is None else max(0.0, inp.t - self._last_t)
        self._last_t = inp.t
        cmd = JointCommand.zero()
        stance = np.ones(4, bool)
        body_target = feet_target = None

        if inp.request == "reset" and not inp.estop:
            # Clears a latched e-stop; the robot starts again from limp (and stands up again
            # when autostand is on).
            self._estop_latched = False
            if self.mode == ESTOP:
                self.mode, self.reason = LIMP, "e-stop reset"
        if inp.request == "limp":
            # Always honoured, even during an e-stop or stale state: the robot stays limp
            # (no autostand) once it may move again. A stand request in those states is not
            # kept: standing after an e-stop takes a new command.
            self._autostand_blocked = True
            self._last_pd = None
        if inp.estop:
            self._estop_latched = True
        verdict = pre_check(self.cfg.safety, inp.joint_age, inp.pose_age, inp.pose_valid,
                            None if inp.body is None else inp.body.quat, self._estop_latched,
                            inp.estop_reason)
        if verdict.action == "estop":
            self._estop_latched = True
            if self.mode != ESTOP:
                self.reason = verdict.reason
            self.mode = ESTOP
            cmd = JointCommand.damping(self.cfg.safety.damp_kd)
            return self._finish(cmd, stance, body_target, feet_target)

        if verdict.action == "stale":
            if self._stale_since is None:
                self._stale_since = inp.t
            action = stale_action(self.cfg.safety, inp.t - self._stale_since)
            if inp.request == "limp":
                self.mode = LIMP
            if self.mode in (LIMP, DAMP):
                pass                                   # nothing to hold
            elif action == "hold" and self._last_pd is not None:
                if self.mode != HOLD:
                    self._resume = self.mode
                self.mode = HOLD
                cmd = self._pd(self._last_pd.q_des)          # the last set-points, at rest
                cmd.tau_ff = self._last_pd.tau_ff.copy()
            else:
                self.mode = DAMP
            if self.mode == DAMP:
                cmd = JointCommand.damping(self.cfg.safety.damp_kd)
            self.reason = verdict.reason if self.mode != LIMP else f"limp; {verdict.reason}"
            return self._finish(cmd, stance, body_target, feet_target)

        # State is fresh from here on.
        if self._stale_since is not None:
            self._spline_t0 += inp.t - self._stale_since   # a rise resumes where it stopped
        self._stale_since = None
        if self.mode == HOLD:
            self.mode, self._resume = self._resume or STAND, None
            self.reason = "state fresh again"
        if self.mode == DAMP:
            self._begin_stand(inp)                     # stand up again from wherever we are
        if inp.request == "limp":
            self.mode, self.reason = LIMP, "limp requested"
            return self._finish(cmd, stance, body_target, feet_target)
        if inp.request in ("stand", "walk"):
            self._autostand_blocked = False
        if self.mode == LIMP and (self.cfg.autostand and not self._autostand_blocked
                                  or inp.request in ("stand", "walk")):
            self._begin_stand(inp)

        v = np.zeros(3)
        if inp.teleop is not None and inp.teleop_age <= self.cfg.teleop_timeout:
            v = np.asarray(inp.teleop, float)

        if self.mode == STAND:
            self._gait_clock += dt
            if not self._holding:
                q, qd = self._spline(inp.t - self._spline_t0)
                cmd = self._pd(q, qd)
                if self._spline.done(inp.t - self._spline_t0):
                    self._begin_hold_feet(inp)
            else:
                self.gait.set_velocity(0.0, 0.0, 0.0)
                cmd, out = self._gait_command(inp, dt)
                body_target, feet_target = out.body, out.feet
                if np.any(np.abs(v) > 1e-4) or self.gait.queue:
                    self.mode, self.reason = WALK, "walking"
        elif self.mode == WALK:
            self._gait_clock += dt
            self.gait.set_velocity(*v)
            cmd, out = self._gait_command(inp, dt)
            stance, body_target, feet_target = out.stance, out.body, out.feet
            if self.gait.idle and not self.gait.wants_to_move():
                self.mode, self.reason = STAND, "standing"
        elif self.mode == PLAYBACK:
            # Library playback (nearest-step policy, integral controller) plugs in here.
            self.mode, self.reason = STAND, "no library loaded"

        return self._finish(cmd, stance, body_target, feet_target)

    def _finish(self, cmd, stance, body_target, feet_target) -> TickOutput:
        cmd, note = post_check(self.cfg.safety, cmd)
        if cmd.mode == joint_command_t.MODE_PD and self.mode != HOLD:
            self._last_pd = cmd
        return TickOutput(cmd, self.mode, self.reason, self.gait.steps_done, stance, body_target,
                          feet_target, note)


def warm_up(config: ExecutorConfig, terrain=None, ticks: int = 60) -> "ExecutorCore":
    """Run a throwaway core through standing and one planned step near the map's start, so that
    the first real ticks do not pay for first calls (lazy imports, LAPACK, caches): in the
    process these cost up to 18 ms in the tick that stood the robot up."""
    import dataclasses
    core = ExecutorCore(dataclasses.replace(config, autostand=True), terrain)   # stands whatever
    q = standing_pose()
    feet = feet_world(q, Pose(np.zeros(3), quat_from_rpy(0.0, 0.0, 0.0)), core.model)
    x0, y0 = (0.0, 0.0)
    if terrain is not None:
        xmin, xmax, ymin, ymax = terrain.extent
        x0, y0 = xmin + 0.3, 0.5 * (ymin + ymax)
    z0 = (0.0 if terrain is None else float(terrain.height(x0, y0))) - float(feet[:, 2].mean())
    body = Pose(np.array([x0, y0, z0]), quat_from_rpy(0.0, 0.0, 0.0))
    for k in range(ticks):
        core.tick(TickInput(t=0.01 * k, q=q.copy(), qd=np.zeros(12), joint_age=0.0, body=body,
                            pose_valid=True, pose_age=0.0, teleop=(0.06, 0.0, 0.0) if k > 2 else None,
                            teleop_age=0.0))
    return core
