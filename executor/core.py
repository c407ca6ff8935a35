"""One executor tick: state in, joint command out. No sockets, no clocks.

The same core runs inside the 100 Hz process (executor/__main__.py) and inside an
in-process harness that steps the simulator as fast as it can. Each tick starts from a
zeroed (limp) command; the safety layer runs before and after the controller.

Modes (lcmtypes.executor_status_t.MODE_*), one state object each after Cheetah-Software's
FSM_State: limp, stand (rise by cubic splines to the standing pose, then hold the feet where
they are), walk (teleoperation or a footstep plan through the crawl), playback (a PLAN
library walked step by step: the nearest-step policy, cubic-spline transitions, the recorded
set-points with the paper's per-foot integral controller, planned steps by the crawl), hold
(state went stale: keep the last set-points), damp, e-stop (latched until reset). A tick
that raises returns damping with the reason instead of raising out of the loop.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field

import numpy as np

from common.frames import Pose, quat_from_rpy, quat_to_rpy, tilt_of
from common.kinematics import feet_world
from common.model import load_model, standing_pose
from lcmtypes import executor_status_t, joint_command_t

from .flow import make_gait
from .gait import GaitConfig, GaitOutput
from .playback import IntegralController, PlaybackConfig, Transition, pose_error, sample_at
from .policy import Choice, NearestStepPolicy
from .rise import rise_in_place
from .statics import gravity_torques
from .safety import JointCommand, SafetyConfig, post_check, pre_check, stale_action
from .spline import CubicSpline

M = executor_status_t
# "limp", "stand", ... by the contract's MODE_* constants, for EXECUTOR_STATUS.mode_name.
MODE_NAMES = {getattr(M, n): n[len("MODE_"):].lower() for n in dir(M) if n.startswith("MODE_")}


@dataclass(frozen=True)
class ExecutorConfig:
    kp: tuple = (20.0, 20.0, 16.0)       # hip_roll, hip_pitch, knee (N m / rad)
    kd: tuple = (0.40, 0.40, 0.30)       # N m s / rad
    gravity_ff: bool = True              # feed-forward torques carrying the weight
    stand_speed: float = 0.8             # peak joint speed while rising, rad/s
    autostand: bool = True
    teleop_timeout: float = 0.5          # TELEOP older than this counts as zero velocity
    # Teleop velocities are clipped to these before the gait sees them: far above what the
    # crawl makes (the gait limits its stride itself), but finite, so that no product in
    # the step planning overflows.
    teleop_max_speed: float = 0.5        # m/s, vx and vy
    teleop_max_yaw_rate: float = 1.0     # rad/s
    # The crawl's integral correction of the body pose (walking and planned steps); playback
    # of recorded steps uses the paper's per-foot integrators instead (PlaybackConfig).
    body_ki: float = 1.5                 # 1/s
    body_i_max: float = 0.02             # m (and rad for roll/pitch)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)
    playback: PlaybackConfig = field(default_factory=PlaybackConfig)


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
    request: str | None = None            # "stand", "walk", "play", "limp", "reset"
    plan: object | None = None            # the newest good PLAN (common.library.Library)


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
    error: str = ""                     # why the tick failed (and damped), if it did
    plan_id: int = 0                    # the plan being played back, 0 if none
    plan_step: int = -1                 # ... and the index of its step being walked

    def annotation(self, utime: int, seq: int, inp: "TickInput | None" = None, sources: dict | None = None):
        """The EXECUTOR_TICK message (lcmtypes.executor_tick_t) of this tick: the stance
        configuration that segments a recording into footsteps, and what the tick's input was
        made of (inp, and sources: channel -> (message utime, arrival time) of the latest
        accepted JOINT_STATE, BODY_POSE, TELEOP and PLAN), so that a replay can rebuild it."""
        from lcmtypes import executor_tick_t
        m = executor_tick_t()
        m.utime, m.seq, m.mode, m.step = int(utime), int(seq), int(self.mode), int(self.step)
        m.stance = [bool(x) for x in self.stance]
        flight = [i for i in range(4) if not self.stance[i]]
        m.swing_leg = flight[0] if len(flight) == 1 else -1
        m.plan_id, m.plan_step = int(self.plan_id), int(self.plan_step)
        if inp is not None:
            m.t, m.request = float(inp.t), inp.request or ""
            m.estop, m.estop_reason = bool(inp.estop), inp.estop_reason or ""
        for channel, (mu, mt) in (sources or {}).items():
            name = channel.lower()
            setattr(m, f"{name}_utime", int(mu))
            if name != "plan":
                setattr(m, f"{name}_t", float(mt))
        return m


@dataclass
class Control:
    """What a mode's run() produces for one tick, before the safety post-check."""
    command: JointCommand
    stance: np.ndarray = field(default_factory=lambda: np.ones(4, bool))
    body_target: Pose | None = None
    feet_target: np.ndarray | None = None


class ModeState:
    """One mode, in the shape of Cheetah-Software's FSM_State: on_enter, run, check_transition
    (after run, on what it did), on_exit. The core's safety pre-check and operator requests
    choose the mode before run; the safety post-check looks at the command after it."""

    mode = M.MODE_LIMP

    def __init__(self, core: "ExecutorCore"):
        self.core = core

    def on_enter(self, inp: TickInput, prev: int) -> None:
        pass

    def run(self, inp: TickInput, dt: float) -> Control:
        return Control(JointCommand.zero())          # every tick starts from limp

    def check_transition(self, inp: TickInput) -> tuple[int, str] | None:
        return None

    def on_exit(self, inp: TickInput) -> None:
        pass


class LimpState(ModeState):
    mode = M.MODE_LIMP


class StandState(ModeState):
    """Rise by a cubic spline to the standing pose (or, sat down by damping on four feet, in
    place: executor/rise.py), then hold the feet where they are."""

    mode = M.MODE_STAND

    def on_enter(self, inp, prev):
        c = self.core
        if prev in (M.MODE_LIMP, M.MODE_DAMP):       # from the ground: rise; else already up
            c.holding = False
            # Sat down by damping on four feet: rise where it stands (executor/rise.py); else
            # (lying limp, a foot in the air) by a joint spline to the standing pose.
            c.rise = (rise_in_place(inp.q, inp.body, c.terrain, c.model, c.cfg.gait.com_offset)
                      if prev == M.MODE_DAMP else None)
            # Sat down so, maybe beyond the tilt limit: the rise may level it, so the limit
            # follows the least tilt seen since (ExecutorCore._tilt_limit). Not from limp, nor
            # with a foot off the ground (lying or held tilted: e-stop as ever), nor beyond
            # rise_tilt_max (on its side: that is no sitting).
            tilt = tilt_of(inp.body.quat) if inp.body is not None else math.inf
            c.rise_tilt = tilt if c.rise is not None and tilt <= c.cfg.safety.rise_tilt_max else None
            c.spline = (None if c.rise is not None else
                        CubicSpline.with_speed(inp.q, standing_pose(), c.cfg.stand_speed))
            c.spline_t0 = inp.t
        elif prev == M.MODE_PLAYBACK:                # up, somewhere on the course: hold it there
            c.begin_hold_feet(inp)

    walk_ready = False               # this tick held the feet (the rise ended before it)

    def run(self, inp, dt):
        c = self.core
        c.gait_clock += dt
        self.walk_ready = c.holding
        if not c.holding and c.rise is not None:
            tau = inp.t - c.spline_t0
            body, feet = c.rise.body_at(tau), c.rise.feet_at(tau)
            stance = np.ones(4, bool)
            q = c.gait.joint_targets(GaitOutput(feet, body, stance, c.gait.steps_done, "rise", -1))
            cmd = c.pd(q)
            if c.cfg.gravity_ff:
                cmd.tau_ff = gravity_torques(inp.q, inp.body, stance, c.model)
            if c.rise.done(tau):
                c.begin_hold_feet(inp)
            return Control(cmd, body_target=body, feet_target=feet)
        if not c.holding:
            q, qd = c.spline(inp.t - c.spline_t0)
            cmd = c.pd(q, qd)
            if c.spline.done(inp.t - c.spline_t0):
                c.begin_hold_feet(inp)
            return Control(cmd)
        c.gait.set_velocity(0.0, 0.0, 0.0)
        cmd, out = c.gait_command(inp, dt)
        return Control(cmd, body_target=out.body, feet_target=out.feet)

    def check_transition(self, inp):
        c = self.core
        if self.walk_ready and c.play_requested and c.plan is not None and len(c.plan):
            return M.MODE_PLAYBACK, f"playing plan {c.plan.plan_id} ({len(c.plan)} steps)"
        if self.walk_ready and (np.any(np.abs(c.velocity) > 1e-4) or c.gait.queue):
            return M.MODE_WALK, "walking"
        return None


class WalkState(ModeState):
    """The crawl, under teleoperation or a footstep plan."""

    mode = M.MODE_WALK

    def run(self, inp, dt):
        c = self.core
        c.gait_clock += dt
        c.gait.set_velocity(*c.velocity)
        cmd, out = c.gait_command(inp, dt)
        return Control(cmd, out.stance, out.body, out.feet)

    def check_transition(self, inp):
        g = self.core.gait
        if g.idle and not g.wants_to_move():        # the step under way finished first
            return M.MODE_STAND, "standing"
        return None


class PlaybackState(ModeState):
    """A library walked step by step (the paper's section IV).

    Phases: choose (all four feet down: the nearest step not taken yet, by the summed
    distance of its start feet to the measured ones), transition (every joint along a cubic
    spline to the step's first set-points), action (the recorded set-points at 100 Hz
    through the per-foot integral controller, feed-forward torques for the recorded stance),
    crawl (a planned step: its foothold goes to the crawl, which moves the robot; walked
    again when its foot came down short of the foothold), and then choose again. It ends at
    the plan's goal, when no step is left within reach, on a step that ends too far from its
    recorded end, or after the step under way when `stand` is asked for; the reason goes
    into EXECUTOR_STATUS and the robot stands where it is."""

    mode = M.MODE_PLAYBACK

    def __init__(self, core):
        super().__init__(core)
        self.cfg = core.cfg.playback
        self.integral = IntegralController(self.cfg, core.model)
        self.library = None
        self.policy = None
        self.index = -1                  # the library step being walked
        self.phase = "choose"
        self.t = 0.0                     # s into the phase (advances only while playing)
        self.transition = None
        self.body_d = None               # the desired body pose of the latest tick
        self.q_play = None               # ... and its played-back angles
        self.stance = np.ones(4, bool)
        self.crawl_from = 0              # the crawl's step count when a planned step began
        self.played = 0                  # recorded steps played (planned ones: the crawl counts)
        self.retries = 0                 # times the planned step under way was walked again
        self.stop_requested = False
        self.exit = None                 # (mode, reason) once playback is over
        self.goal_reached = False

    # ---------------------------------------------------------------- FSM

    def on_enter(self, inp, prev):
        if prev == M.MODE_HOLD and self.exit is None:
            return                       # state was stale briefly: go on where it stopped
        self._adopt(self.core.plan)
        self.integral.reset()
        self.stop_requested, self.exit, self.goal_reached = False, None, False
        self.body_d = None
        self.phase, self.t = "choose", 0.0

    def run(self, inp, dt):
        self.t += dt
        if self.phase == "transition" and self.transition.done(self.t):
            if self.stop_requested:
                self._finish(M.MODE_STAND, f"stopped before step {self.index} (stand requested)")
            else:
                self.phase, self.t = "action", self.t - self.transition.duration
        step = self.library[self.index] if self.index >= 0 else None
        if self.phase == "action" and self.t > step.duration + 1e-9:
            self._step_done(inp, step)
        if self.phase == "crawl" and self.core.gait.idle and self.core.gait.steps_done > self.crawl_from:
            self._step_done(inp, step)
        if self.phase == "choose":
            if self.stop_requested:
                self._finish(M.MODE_STAND, "stopped after the step under way (stand requested)")
            else:
                self._choose(inp)
        if self.phase == "crawl":
            return self._crawl(inp, dt)
        if self.phase == "transition":
            q, body_d = self.transition(self.t)
            return self._play(inp, q, body_d, np.ones(4, bool), dt)
        if self.phase == "action":
            q, body_d, stance = sample_at(self.library[self.index], self.t)
            return self._play(inp, q, body_d, stance, dt)
        # Over: this tick holds the last played angles; the stand mode takes over next tick.
        if self.q_play is None:
            return self._hold(inp)
        return self._play(inp, self.q_play, self.body_d, np.ones(4, bool), 0.0)

    def check_transition(self, inp):
        return self.exit

    # ---------------------------------------------------------------- phases

    def _adopt(self, library):
        self.library = library
        self.policy = NearestStepPolicy(library.start_feet()) if library is not None else None
        self.index = -1

    def _planned_reach(self, step, feet) -> float:
        """A planned step is walked by the crawl from wherever the feet are: what must be
        near is its swing foot's foothold, within a stride of that foot."""
        leg = int(np.argmax(np.linalg.norm(step.end_feet - step.start_feet, axis=1)))
        return float(np.linalg.norm(step.end_feet[leg, :2] - feet[leg, :2]))

    def _following(self, feet):
        """The step after the one just walked, when it is a planned step within reach: a
        plan's planned steps have no recorded start stance to be nearest by, only their
        place in the search's order (recorded steps are chosen by distance, as the paper's)."""
        k = self.index + 1
        if self.index < 0 or k >= len(self.library) or self.policy.done[k]:
            return None
        step = self.library[k]
        if step.n != 0 or self._planned_reach(step, feet) > self.cfg.max_planned_reach:
            return None
        return Choice(k, float(self.policy.distances(feet)[k]))

    def _choose(self, inp):
        c = self.core
        if c.plan is not self.library:                   # a newer plan: from here on, that one
            self._adopt(c.plan)
        feet = feet_world(inp.q, inp.body, c.model)
        choice = self.policy.choose(feet)
        if choice.index < 0:
            self._finish(M.MODE_STAND, f"library done: all {len(self.library)} steps walked")
            return
        following = self._following(feet)
        if following is not None:
            choice = following
        step = self.library[choice.index]
        if step.n == 0:
            reach = self._planned_reach(step, feet)
            if reach > self.cfg.max_planned_reach:
                self._finish(M.MODE_STAND, f"stopped: the next step ({choice.index}, planned) puts "
                             f"its foot {reach:.3f} m from where it is (bound {self.cfg.max_planned_reach:g} m)")
                return
        elif choice.distance > self.cfg.max_start_distance:
            self._finish(M.MODE_STAND, f"stopped: the nearest step ({choice.index}) starts "
                         f"{choice.distance:.3f} m from the feet (summed over four feet; bound "
                         f"{self.cfg.max_start_distance:g} m)")
            return
        self.policy.mark_done(choice.index)
        self.index, self.retries = choice.index, 0
        step = self.library[self.index]
        self.t = 0.0
        if step.n == 0:
            self._begin_crawl(inp, step)
            return
        q_now = c.last_pd.q_des if c.last_pd is not None else inp.q
        body_from = self.body_d if self.body_d is not None else inp.body
        body_to = Pose(step.start_body_pos, step.start_body_quat)
        # To the first set-point of the action (the start state's angles are measured ones,
        # which differ from the set-points by the PD's sag under the weight).
        self.transition = Transition(self.cfg, self.integral.uncorrected(q_now), step.q[0], inp.body,
                                     body_from, body_to)
        self.phase = "transition"

    def _begin_crawl(self, inp, step):
        """A planned step: its swing foot's foothold to the crawl, from the measured stance."""
        c = self.core
        leg = int(np.argmax(np.linalg.norm(step.end_feet - step.start_feet, axis=1)))
        c.start_crawl(inp)
        c.gait.add_footholds([(leg, step.end_feet[leg])])
        self.crawl_from = c.gait.steps_done
        # The integrators hold offsets from recorded feet; a planned step re-bases the stance.
        self.integral.reset()
        self.body_d, self.q_play = None, None
        self.phase = "crawl"

    def _crawl(self, inp, dt):
        c = self.core
        c.gait_clock += dt
        c.gait.set_velocity(0.0, 0.0, 0.0)
        cmd, out = c.gait_command(inp, dt)
        self.stance = out.stance
        return Control(cmd, out.stance, out.body, out.feet)

    def _step_done(self, inp, step):
        """The step under way ended with four feet down: check it, then choose the next."""
        c = self.core
        if step.n:
            self.played += 1
            end = Pose(step.body_pos[-1], step.body_quat[-1])
            err, _, tilt = pose_error(inp.body, end)
            if err > self.cfg.abort_error or tilt > self.cfg.abort_tilt:
                self._finish(M.MODE_STAND, f"aborted after step {self.index}: body {err:.3f} m and "
                             f"{tilt:.2f} rad tilt from its recorded end (bounds {self.cfg.abort_error:g} m, "
                             f"{self.cfg.abort_tilt:g} rad)")
                return
        elif self.retries < self.cfg.planned_retries:
            missed = self._planned_reach(step, feet_world(inp.q, inp.body, c.model))
            if missed > self.cfg.planned_landing:
                self.retries += 1
                c.reason = (f"playing plan {self.library.plan_id}: step {self.index} again, its foot "
                            f"came down {missed:.3f} m from its foothold")
                self._begin_crawl(inp, step)
                return
        lib = self.library
        if lib.goal is not None and self.index == len(lib) - 1:
            # The planner's goal region holds the stance's centre (the feet), not the body,
            # which the crawl shifts over each support triangle.
            centre = feet_world(inp.q, inp.body, c.model)[:, :2].mean(axis=0)
            d = float(np.hypot(*(centre - np.asarray(lib.goal, float)[:2])))
            if d <= lib.goal_tolerance:
                self.goal_reached = True
                self._finish(M.MODE_STAND, f"goal reached: plan {lib.plan_id}, stance centre {d:.3f} m "
                             f"from the goal")
            else:
                self._finish(M.MODE_STAND, f"plan {lib.plan_id} ended {d:.3f} m from the goal "
                             f"(tolerance {lib.goal_tolerance:g} m)")
            return
        self.phase, self.t = "choose", 0.0
        c.reason = f"playing plan {lib.plan_id}: step {self.index} done"

    def _finish(self, mode, reason):
        self.exit = (mode, reason)
        self.phase = "over"
        self.core.play_requested = False

    # ---------------------------------------------------------------- commands

    def _play(self, inp, q_play, body_d, stance, dt):
        """The played-back angles through the integral controller, with the weight carried."""
        c = self.core
        self.integral.update(inp.q, inp.body, body_d, stance, dt)
        cmd = c.pd(self.integral.command(q_play))
        if c.cfg.gravity_ff:
            cmd.tau_ff = gravity_torques(inp.q, inp.body, stance, c.model)
        self.q_play, self.body_d, self.stance = q_play, body_d, np.asarray(stance, bool)
        return Control(cmd, self.stance.copy(), body_d)

    def _hold(self, inp):
        c = self.core
        last = c.last_pd
        cmd = c.pd(inp.q if last is None else last.q_des)
        if last is not None:
            cmd.tau_ff = last.tau_ff.copy()
        return Control(cmd)


class HoldState(ModeState):
    """State went stale briefly: the last PD set-points, at rest, until it is fresh again."""

    mode = M.MODE_HOLD

    def on_enter(self, inp, prev):
        self.core.resume = prev

    def run(self, inp, dt):
        last = self.core.last_pd
        cmd = self.core.pd(last.q_des)
        cmd.tau_ff = last.tau_ff.copy()
        return Control(cmd)


class DampState(ModeState):
    mode = M.MODE_DAMP

    def run(self, inp, dt):
        return Control(JointCommand.damping(self.core.cfg.safety.damp_kd))


class EstopState(DampState):
    """Damping, latched until a reset."""

    mode = M.MODE_ESTOP


STATES = (LimpState, StandState, WalkState, PlaybackState, HoldState, DampState, EstopState)


class ExecutorCore:
    """One tick: operator requests and the safety pre-check choose the mode, the mode's
    state runs and may hand over to the next, the safety post-check makes the command safe.
    A tick that raises sends damping instead (and the robot stands up again from there)."""

    def __init__(self, config: ExecutorConfig = ExecutorConfig(), terrain=None):
        self.cfg = config
        self.model = load_model()
        self.terrain = terrain
        self.kp = np.tile(config.kp, 4)
        self.kd = np.tile(config.kd, 4)
        self.states = {cls.mode: cls(self) for cls in STATES}
        self.mode = M.MODE_LIMP
        self.reason = "waiting for state"
        self.gait = make_gait(config.gait, terrain, self.model)
        self.velocity = np.zeros(3)      # this tick's teleop velocity, clipped
        self.spline = None               # stand: the rise in joint space ...
        self.rise = None                 # ... or in place, feet held (executor/rise.py)
        self.spline_t0 = 0.0
        self.holding = False             # stand: risen and holding the feet
        self.rise_tilt = None            # stand: least tilt seen since a rise began, rad
        self.last_pd = None              # last PD command, for hold
        self.resume = None               # mode to go back to after a hold
        self.gait_clock = 0.0            # advances only while the gait may move
        self.plan = None                 # the newest good PLAN (Library) the inputs handed over
        self.play_requested = False      # `play` asked for: play the plan once standing
        self._last_t = None
        self._estop_latched = False
        self._autostand_blocked = False
        self._stale_since = None         # when the state went stale (hold, then damp)
        self._integral = np.zeros(5)     # x, y, z, roll, pitch
        self.tilt_ref = None             # (roll, pitch) of the body the gait planned last tick
        self.ticks = 0
        self.tick_errors = 0
        self.last_tick_error = ""
        # Load what the first walking tick needs now, not 100 ms into a 10 ms tick.
        from common.kinematics import pinocchio_model
        pinocchio_model()

    @property
    def state(self) -> ModeState:
        return self.states[self.mode]

    # -------------------------------------------------------- helpers for the states

    def change(self, mode: int, inp: TickInput, reason: str | None = None) -> None:
        if mode in (M.MODE_LIMP, M.MODE_DAMP, M.MODE_ESTOP):
            self.play_requested = False          # playing again takes a new `play`
        if mode != self.mode:
            prev = self.mode
            self.state.on_exit(inp)
            self.mode = mode
            self.state.on_enter(inp, prev)
        if reason is not None:
            self.reason = reason

    def begin_hold_feet(self, inp: TickInput):
        """Standing done: hold the feet where they are now, body over them (walk-ready)."""
        self.start_crawl(inp)
        self.holding = True
        self.rise_tilt = None
        self.reason = "standing"

    def start_crawl(self, inp: TickInput):
        """The crawl starts from the measured stance, its body-pose integral from zero."""
        feet = feet_world(inp.q, inp.body, self.model)
        self.gait.start(feet, inp.body, self.gait_clock)
        self._integral[:] = 0.0

    def plan_ahead(self) -> int:
        """Plan the gait's next steps ahead of the ticks that walk them (footholds, body places,
        timing); the process calls it from a worker thread, the harness between ticks, after
        `plan_in_background()`. Returns how many steps it planned."""
        return self.gait.plan_ahead()

    def plan_in_background(self, on: bool = True) -> None:
        """Somebody calls plan_ahead between ticks: the ticks no longer plan themselves."""
        self.gait.background = on

    @property
    def plan_id(self) -> int:
        """The newest good plan held (EXECUTOR_STATUS.plan_id), 0 if none."""
        return 0 if self.plan is None else int(self.plan.plan_id)

    @property
    def footsteps(self) -> int:
        """Footsteps completed: the crawl's and the recorded ones played back."""
        return self.gait.steps_done + self.states[M.MODE_PLAYBACK].played

    def pd(self, q_des, qd_des=None) -> JointCommand:
        c = JointCommand.zero()
        c.mode = joint_command_t.MODE_PD
        c.q_des = np.asarray(q_des, float).copy()
        c.qd_des = np.zeros(12) if qd_des is None else np.asarray(qd_des, float).copy()
        c.kp, c.kd = self.kp.copy(), self.kd.copy()
        return c

    def _corrected_body(self, target: Pose, measured: Pose, dt: float) -> Pose:
        """The paper's idea of an integral correction of the body pose: command the body
        where it must be for the real one to end up at the target."""
        # In floats, every tick: the arrays' arithmetic element by element (np.clip's values,
        # a zero's sign aside); the measured pose's angles computed once a tick (Pose.rpy).
        rt, rm = quat_to_rpy(target.quat).tolist(), measured.rpy.tolist()
        tp, mp = target.pos.tolist(), measured.pos.tolist()
        err = (tp[0] - mp[0], tp[1] - mp[1], tp[2] - mp[2], rt[0] - rm[0], rt[1] - rm[1])
        ki, lim = self.cfg.body_ki, self.cfg.body_i_max
        i = [min(max(a + ki * e * dt, -lim), lim) for a, e in zip(self._integral.tolist(), err)]
        self._integral = np.array(i)
        return Pose(np.array([tp[0] + i[0], tp[1] + i[1], tp[2] + i[2]]), quat_from_rpy(rt[0] + i[3], rt[1] + i[4], rt[2]))

    def gait_command(self, inp: TickInput, dt: float):
        self.gait.observe_feet(feet_world(inp.q, inp.body, self.model))
        self.gait.observe_body(inp.body)
        out = self.gait.update(self.gait_clock)
        body_cmd = self._corrected_body(out.body, inp.body, dt)
        q = self.gait.joint_targets(out, body_cmd)
        cmd = self.pd(q)
        if self.cfg.gravity_ff:
            cmd.tau_ff = gravity_torques(inp.q, inp.body, out.stance, self.model)
        return cmd, out

    def _teleop_velocity(self, inp: TickInput) -> np.ndarray:
        """The commanded velocity: zero without a fresh TELEOP, clipped to finite bounds."""
        if inp.teleop is None or inp.teleop_age > self.cfg.teleop_timeout:
            return np.zeros(3)
        v = np.asarray(inp.teleop, float)
        if not np.all(np.isfinite(v)):
            return np.zeros(3)
        lim = np.array([self.cfg.teleop_max_speed, self.cfg.teleop_max_speed, self.cfg.teleop_max_yaw_rate])
        return np.clip(v, -lim, lim)

    # -------------------------------------------------------- the tick

    def tick(self, inp: TickInput) -> TickOutput:
        self.ticks += 1
        try:
            return self._step(inp)
        except Exception as e:       # the safety net outlives any bad value in a controller
            return self.fail(f"tick failed: {type(e).__name__}: {e}")

    def _step(self, inp: TickInput) -> TickOutput:
        dt = 0.0 if self._last_t is None else max(0.0, inp.t - self._last_t)
        self._last_t = inp.t
        if inp.plan is not None and inp.plan is not self.plan:
            self.plan = inp.plan             # playback switches to it at its next step
        self._requests(inp)
        verdict = pre_check(self.cfg.safety, inp.joint_age, inp.pose_age, inp.pose_valid,
                            None if inp.body is None else inp.body.quat, self._estop_latched,
                            inp.estop_reason, self._tilt_limit(inp), self._tilt_reference())
        if verdict.action == "estop":
            self._estop_latched = True
            self.change(M.MODE_ESTOP, inp, None if self.mode == M.MODE_ESTOP else verdict.reason)
        elif verdict.action == "stale":
            self._stale(inp, verdict.reason)
        else:
            self._fresh(inp)
        self.velocity = self._teleop_velocity(inp)
        ran = self.state
        control = ran.run(inp, dt)
        nxt = ran.check_transition(inp)
        if nxt is not None:
            self.change(nxt[0], inp, nxt[1])
        return self._finish(control, ran)

    def _tilt_limit(self, inp: TickInput) -> float:
        """The tilt bound of this tick. Damped there is nothing to stop (an e-stop would only
        latch). A rise from damp that began beyond the limit (damping sat the robot down
        tilted) goes on while it levels the body: until the rise ends the bound is the least
        tilt seen since it began plus a margin (never below the limit), so that the body's
        sway as it comes level does not stop it."""
        sc = self.cfg.safety
        if self.mode == M.MODE_DAMP:
            return math.inf
        rising = self.rise_tilt is not None and not self.holding and (
            self.mode == M.MODE_STAND or (self.mode == M.MODE_HOLD and self.resume == M.MODE_STAND))
        if not rising or inp.body is None or not inp.pose_valid:
            return sc.max_tilt
        self.rise_tilt = min(self.rise_tilt, tilt_of(inp.body.quat))
        return max(sc.max_tilt, self.rise_tilt + sc.rise_tilt_margin)

    def _tilt_reference(self) -> tuple[float, float] | None:
        """What the tilt bound is measured from: walking or playing back (and holding on the
        way), the roll and pitch of the body planned last tick (the crawl pitches with steep
        steps, up to GaitConfig.max_pitch_reach); otherwise level."""
        mode = self.resume if self.mode == M.MODE_HOLD else self.mode
        return self.tilt_ref if mode in (M.MODE_WALK, M.MODE_PLAYBACK) else None

    def _requests(self, inp: TickInput) -> None:
        if inp.request == "reset" and not inp.estop:
            # Clears a latched e-stop; the robot starts again from limp (and stands up again
            # when autostand is on).
            self._estop_latched = False
            if self.mode == M.MODE_ESTOP:
                self.change(M.MODE_LIMP, inp, "e-stop reset")
        if inp.request == "limp":
            # Always honoured, even during an e-stop or stale state: the robot stays limp
            # (no autostand) once it may move again. A stand request in those states is not
            # kept: standing after an e-stop takes a new command.
            self._autostand_blocked = True
            self.last_pd = None
        if inp.estop:
            self._estop_latched = True

    def _stale(self, inp: TickInput, reason: str) -> None:
        """Stale state: hold the last set-points, damp once it has been stale too long."""
        if self._stale_since is None:
            self._stale_since = inp.t
        action = stale_action(self.cfg.safety, inp.t - self._stale_since)
        if inp.request == "limp":
            self.change(M.MODE_LIMP, inp)
        if self.mode in (M.MODE_LIMP, M.MODE_DAMP):
            pass                                       # nothing to hold
        elif action == "hold" and self.last_pd is not None:
            self.change(M.MODE_HOLD, inp)
        else:
            self.change(M.MODE_DAMP, inp)
        self.reason = reason if self.mode != M.MODE_LIMP else f"limp; {reason}"

    def _fresh(self, inp: TickInput) -> None:
        """State is fresh: recover from a hold or damp, then the operator's requests."""
        if self._stale_since is not None:
            self.spline_t0 += inp.t - self._stale_since   # a rise resumes where it stopped
        self._stale_since = None
        if self.mode == M.MODE_HOLD:
            self.change(self.resume or M.MODE_STAND, inp, "state fresh again")
            self.resume = None
        if self.mode == M.MODE_DAMP:                       # stand up again from wherever we are
            self.change(M.MODE_STAND, inp, "rising to the standing pose")
        if inp.request == "limp":
            self.change(M.MODE_LIMP, inp, "limp requested")
            return
        if inp.request in ("stand", "walk", "play"):
            self._autostand_blocked = False
        if inp.request == "play":
            self.play_requested = True
        elif inp.request == "stand":
            self.play_requested = False
            if self.mode == M.MODE_PLAYBACK:
                self.state.stop_requested = True       # after the step under way
        if self.mode == M.MODE_LIMP and (self.cfg.autostand and not self._autostand_blocked
                                         or inp.request in ("stand", "walk", "play")):
            self.change(M.MODE_STAND, inp, "rising to the standing pose")

    def _finish(self, control: Control, ran: ModeState) -> TickOutput:
        cmd, note = post_check(self.cfg.safety, control.command)
        if cmd.mode == joint_command_t.MODE_PD and self.mode != M.MODE_HOLD:
            self.last_pd = cmd
        if control.body_target is not None:
            r = control.body_target.rpy
            self.tilt_ref = (float(r[0]), float(r[1]))
        elif self.mode != M.MODE_HOLD:
            self.tilt_ref = None
        out = TickOutput(cmd, self.mode, self.reason, self.footsteps, control.stance,
                         control.body_target, control.feet_target, note)
        if isinstance(ran, PlaybackState) and ran.library is not None:
            out.plan_id, out.plan_step = int(ran.library.plan_id), ran.index
        return out

    def fail(self, reason: str) -> TickOutput:
        """A tick that could not run (it raised, or its input could not be built): damp, with
        the reason, and forget what was being held; fresh state then stands the robot up
        again from where it is."""
        self.tick_errors += 1
        self.last_tick_error = reason
        self.mode, self.reason = M.MODE_DAMP, reason
        self.last_pd, self.resume, self.holding = None, None, False
        self._integral[:] = 0.0
        self.play_requested = False
        return TickOutput(JointCommand.damping(self.cfg.safety.damp_kd), self.mode, self.reason,
                          self.footsteps, np.ones(4, bool), error=reason)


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
