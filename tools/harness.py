"""In-process evaluation: the executor core on the simulator, as fast as the CPU allows.

The same pieces as the process stack, without sockets or clocks: the simulator core
(MuJoCo and the emulated actuator firmware), the robot driver's core (every command goes
out as packed MIT-mode CAN frames and every joint state comes back from the actuators'
reply frames), the mocap bridge's estimator (fed the simulator's NED mocap samples through
the mocap calibration) and the executor core. Time is simulated time throughout, so a run
is repeatable and its figures (distance, speed, falls) do not depend on machine load.

The executor's input goes through the process's own path: the driver core's JOINT_STATE
messages (`Driver.take_state`), the estimator's BODY_POSE (`BodyEstimate.to_lcm`) and
TELEOP, ESTOP and EXECUTOR_COMMAND messages are handed to executor.inputs.Inputs, which
validates them and builds the TickInput, as in `python -m executor`; the core is warmed up
the same way too. It lives with the tools because it imports the simulator, the driver and
the mocap bridge, which the executor never does.

A library reaches the core as the PLAN message it would get in the process (`load_plan`);
`play` walks it. With `record=True` every tick leaves a planner.segment.Sample (the measured
joints through the driver core, the estimator's body pose, the executor's annotation and
set-points), so that a walk can be cut into a library of recorded steps (`recording`).
"""

from __future__ import annotations

import copy
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from common.frames import quat_to_rpy
from executor.core import ExecutorConfig, ExecutorCore, warm_up
from executor.inputs import Inputs
from lcmtypes import estop_t, executor_command_t, executor_status_t, teleop_t

M = executor_status_t

TICK = 0.01            # executor period, s


def _utime(t: float) -> int:
    return int(round(t * 1e6))


@dataclass(frozen=True)
class Latency:
    """Delays of the real process stack that the in-process loop leaves out by default.

    pose_s: mocap sample to BODY_POSE (the simulator holds each packet this long). Samples
            are taken at 100 Hz on the tick grid and read at the ticks, so any pose_s in
            (0, 10 ms] shows the executor a pose one tick (10 ms) old: the stack's worst
            case (there the pose is 0-10 ms old, by the phase between the two clocks);
    command_s: tick start to the command frames on the bus (compute, LCM, the driver), in
            whole physics steps (2 ms), at most one tick;
    joint state: with a Latency (even all zero) the driver's 200 Hz keep-alive rounds run
            on their own clock, checked every physics step, so JOINT_STATE is a few ms old
            at a tick, as it is in the stack; without one they run at 4 and 10 ms of each tick.
    """
    pose_s: float = 0.0
    command_s: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.pose_s <= 0.1:
            raise ValueError(f"Latency.pose_s {self.pose_s} s: expected 0 to 0.1")
        if not 0.0 <= self.command_s <= TICK:
            raise ValueError(f"Latency.command_s {self.command_s} s: expected 0 to one tick ({TICK} s)")


# Measured in the real-time stack on a 2-core machine (docs/results.md): compute p50
# about 1 ms and p99 3-4.5 ms, LCM and the driver well under 1 ms; mocap at 100 Hz.
STACK_LATENCY = Latency(pose_s=0.005, command_s=0.002)


@dataclass
class RunResult:
    terrain: str
    sim_time: float
    start: np.ndarray
    end: np.ndarray
    fell: bool
    reason: str
    steps: int
    max_tilt: float
    min_height: float
    body_trace: np.ndarray = field(repr=False)      # (n, 4): t, x, y, z
    foot_trace: np.ndarray = field(repr=False)      # (n, 4, 3)
    walk_time: float = 0.0

    @property
    def distance(self) -> float:
        return float(self.end[0] - self.start[0])

    @property
    def speed(self) -> float:
        return self.distance / self.walk_time if self.walk_time > 0 else 0.0


@dataclass
class PlayResult:
    """One playback run: how it ended and where the body got to (ground truth, SIM_STATE)."""
    reason: str                     # the executor's reason when playback ended
    goal_reached: bool
    steps_played: int               # recorded steps played back
    planned_walked: int             # planned steps the crawl walked
    plan_steps: list                # the plan's steps in the order walked
    end: np.ndarray                 # body position at the end
    end_yaw: float
    sim_time: float                 # s of playback
    fell: bool
    compute_ms: np.ndarray = field(repr=False)     # core tick compute time of each playback tick
    compute_cpu_ms: np.ndarray = field(repr=False)  # ... its CPU time
    body_trace: np.ndarray = field(repr=False)     # (n, 4): t, x, y, z


_LOCKS = {type(threading.Lock()): threading.Lock, type(threading.RLock()): threading.RLock}


class CopyableInputs(Inputs):
    """executor.inputs.Inputs that copy.deepcopy can copy: a lock guards the state between
    the bus thread and the loop, it is not state, so a copy gets a fresh one (the harness has
    one thread; executor/inputs.py could give Inputs this __deepcopy__ itself)."""

    def __deepcopy__(self, memo):
        new = type(self).__new__(type(self))
        memo[id(self)] = new
        for k, v in vars(self).items():
            fresh = _LOCKS.get(type(v))
            setattr(new, k, fresh() if fresh is not None else copy.deepcopy(v, memo))
        return new


@dataclass(frozen=True)
class HarnessSnapshot:
    """A saved state of a Harness (Harness.snapshot); restore it with Harness.restore."""
    sim: dict                  # SimCore.snapshot()
    objects: tuple = field(repr=False)   # copies: driver, estimator, inputs, executor core, last input, pose
    seq: int = 0               # JOINT_COMMAND sequence number
    n_samples: int = 0         # samples recorded when it was taken


def fall_reason(out, roll: float, pitch: float, height: float, x: float) -> str:
    """Why a run counts as a fall ("" if it does not): an e-stop, the body rolled or pitched
    past 0.5 rad, or down to 6 cm over the terrain under it."""
    if out.mode == executor_status_t.MODE_ESTOP or abs(roll) > 0.5 or abs(pitch) > 0.5 or height < 0.06:
        return (f"roll {roll:.2f}, pitch {pitch:.2f} rad, body {height:.3f} m over the terrain "
                f"at x = {x:.2f} m (executor: {out.reason})")
    return ""


class Harness:
    """SimCore + driver core + mocap estimator + executor core, stepped together."""

    def __init__(self, terrain="flat", start=(0.25, None, 0.0), terrain_dir=None,
                 executor: ExecutorConfig | None = None, sim_config=None,
                 latency: Latency | None = None, record: bool = False):
        from mocap_bridge.config import load_config as load_mocap_config
        from mocap_bridge.estimator import Estimator
        from robot_driver.driver import Driver, DriverConfig
        from sim_bridge.config import SimConfig, load_sim_config
        from sim_bridge.core import SimCore

        self.latency = latency
        if latency is not None and latency.pose_s > 0:
            if not isinstance(sim_config, SimConfig):
                sim_config = load_sim_config(sim_config) if sim_config else load_sim_config()
            sim_config = sim_config.replace("mocap", latency_s=sim_config.mocap.latency_s + latency.pose_s)
        self.sim = SimCore.build(terrain, start=start, config=sim_config, terrain_dir=terrain_dir,
                                 record_states=False)
        self.terrain = self.sim.terrain
        self.driver = Driver(self.sim.actuators.table, DriverConfig())   # the same actuators.toml
        mc = load_mocap_config()                 # config/mocap_sim.toml: the sim's mocap frame
        self.estimator = Estimator(mc.calibration, mc.body_offset, mc.estimator)
        config = executor or ExecutorConfig()
        warm_up(config, self.terrain)
        self.core = ExecutorCore(config, terrain=self.terrain)
        self.core.plan_in_background()   # planned between ticks (plan_ahead in tick), as in the process
        self.last_plan_compute = 0.0
        self.inputs = CopyableInputs()
        self.last_input = None          # the TickInput of the latest tick
        self.record = record
        self.last_compute = 0.0         # s the core took in the latest tick (wall clock)
        self.last_compute_cpu = 0.0     # ... and its CPU time (the same, less waiting for a core)
        self.samples = []               # planner.segment.Sample per tick, when recording
        self._pose = None
        self._seq = 0
        self._start_driver()

    # -- save and restore ------------------------------------------------------------

    def snapshot(self) -> "HarnessSnapshot":
        """The whole loop's state: the simulator core's (SimCore.snapshot), copies of the
        driver core, the mocap estimator, the executor's input builder and core, and how many
        samples were recorded. `restore` goes back to it, as often as wanted; from there the
        same inputs give the same run bit for bit (the look-ahead demonstrator tries steps
        this way and rolls back the ones that fail)."""
        return HarnessSnapshot(self.sim.snapshot(), self._copies(self.driver, self.estimator, self.inputs,
                                                                 self.core, self.last_input, self._pose),
                               self._seq, len(self.samples))

    def restore(self, snap: "HarnessSnapshot"):
        """Back to `snap` (taken by this harness); samples recorded since are dropped."""
        self.sim.restore(snap.sim)
        (self.driver, self.estimator, self.inputs, self.core, self.last_input,
         self._pose) = self._copies(*snap.objects)
        self._seq = snap.seq
        del self.samples[snap.n_samples:]

    def _copies(self, *objects):
        # The terrain and the robot model are read-only and large: shared, not copied.
        memo = {id(self.terrain): self.terrain, id(self.core.model): self.core.model}
        return copy.deepcopy(objects, memo)

    # -- plumbing ------------------------------------------------------------------

    def _send(self, frames, now):
        for f in frames:
            reply = self.sim.handle_can(f.can_id, f.data, f.bus)
            self.driver.on_sent()
            if reply is not None:
                self.driver.on_frame(f.bus, 0, reply, now)
        # A reply round that closed gives the JOINT_STATE the driver process would publish.
        msg = self.driver.take_state(now, _utime(now))
        if msg is not None:
            self.inputs.receive("JOINT_STATE", msg, now)

    def _start_driver(self):
        now = self.sim.time
        self._send(self.driver.enter_frames(now), now)
        self.driver.started = True

    def _mocap(self, now):
        from mocap_bridge.sources import SourceFrame
        for pkt in self.sim.pop_mocap():
            est = self.estimator.update(SourceFrame(pkt.time_usec, pkt.pos, pkt.q, frame="ned"))
            if est.accepted or self._pose is None:
                self._pose = est
                self.inputs.receive("BODY_POSE", est.to_lcm(_utime(now)), now)

    def _command_msg(self, cmd, now):
        self._seq += 1
        return cmd.to_lcm(_utime(now), self._seq - 1)

    # -- running -------------------------------------------------------------------

    def tick(self, teleop=(0.0, 0.0, 0.0), estop: tuple[bool, str] | None = None,
             request: str | None = None):
        """One executor period: decide, send over 'CAN', step the physics for 10 ms.
        teleop: (vx, vy, yaw_rate), sent as this tick's TELEOP; estop: (stop, reason), an
        ESTOP message; request: an EXECUTOR_COMMAND."""
        now = self.sim.time
        self._mocap(now)
        d = self.driver
        tp = teleop_t()
        tp.utime, (tp.vx, tp.vy, tp.yaw_rate) = _utime(now), teleop
        self.inputs.receive("TELEOP", tp, now)
        if estop is not None:
            m = estop_t()
            m.utime, m.stop, m.reason = _utime(now), bool(estop[0]), estop[1]
            self.inputs.receive("ESTOP", m, now)
        if request is not None:
            m = executor_command_t()
            m.utime, m.command = _utime(now), request
            self.inputs.receive("EXECUTOR_COMMAND", m, now)
        inp = self.last_input = self.inputs.tick_input(now)
        c0, u0 = time.perf_counter(), time.thread_time()
        out = self.core.tick(inp)
        self.last_compute = time.perf_counter() - c0      # the core's own share of the tick
        self.last_compute_cpu = time.thread_time() - u0   # ... on the CPU: without other load
        # Between ticks, as the process's planning thread does: the steps ahead.
        c1 = time.perf_counter()
        self.core.plan_ahead()
        self.last_plan_compute = time.perf_counter() - c1
        if self.record:
            self._sample(now, inp, out)
        n = int(round(TICK / self.sim.dt))
        if self.latency is None:
            self._send(d.on_command(self._command_msg(out.command, now), now, int(round(now * 1e6))), now)
            for part in (n // 2, n - n // 2):        # the driver's 200 Hz keep-alive in between
                self.sim.step(part)
                t = self.sim.time
                self._send(d.tick(t), t)
            return out
        # The command reaches the bus command_s after the tick began (the previous one stays
        # in the actuators until then); the keep-alive rounds keep their own 5 ms clock.
        delay = min(n, int(round(self.latency.command_s / self.sim.dt)))
        msg = self._command_msg(out.command, now)
        for k in range(n + 1):
            t = self.sim.time
            if k == delay:
                self._send(d.on_command(msg, t, int(round(t * 1e6))), t)   # the driver sees its age
            elif k > 0:
                self._send(d.tick(t), t)
            if k < n:
                self.sim.step(1)
        return out

    def _sample(self, now, inp, out):
        from planner.segment import Sample
        if inp.q is None or inp.body is None:
            return                       # before the first state of the robot
        self.samples.append(Sample(
            t=now, q=inp.q, body_pos=inp.body.pos, body_quat=inp.body.quat, stance=out.stance,
            mode=out.mode, step=out.step, q_des=out.command.q_des, joint_age=inp.joint_age,
            pose_age=inp.pose_age, pose_valid=inp.pose_valid))

    def recording(self, **kw):
        """The samples recorded so far cut into a Library of recorded steps (planner.segment):
        (Library, SegmentReport)."""
        from planner.segment import segment
        kw.setdefault("terrain", self.terrain.meta.get("spec", self.terrain.name))
        kw.setdefault("source", "tools.harness recording")
        return segment(self.samples, **kw)

    def load_plan(self, library, plan_id: int | None = None):
        """Hand a Library to the executor as the PLAN message the process would receive."""
        from dataclasses import replace
        if plan_id is not None:
            library = replace(library, plan_id=plan_id)
        now = self.sim.time
        why = self.inputs.receive("PLAN", library.to_lcm(_utime(now)), now)
        if why is not None:
            raise ValueError(f"the executor refused the plan: {why}")

    def stand(self, seconds: float = 3.0):
        """Tick without teleop for `seconds` (the robot rises and holds)."""
        for _ in range(int(round(seconds / TICK))):
            self.tick()

    def play(self, duration: float = 120.0, request: str | None = "play") -> PlayResult:
        """Send `play` and tick until playback ends (the executor leaves PLAYBACK), `duration`
        of simulated time passes, or the robot falls."""
        w = self.sim.world
        pb = self.core.states[M.MODE_PLAYBACK]
        crawl0, played0 = self.core.gait.steps_done, pb.played
        times, cpu, trace, walked = [], [], [], []
        started = fell = False
        out = None
        t0 = self.sim.time
        for k in range(int(round(duration / TICK))):
            out = self.tick(request=request if k == 0 else None)
            if out.mode == M.MODE_PLAYBACK or out.plan_step >= 0:
                started = True
                times.append(self.last_compute)
                cpu.append(self.last_compute_cpu)
                if out.plan_step >= 0 and (not walked or walked[-1] != out.plan_step):
                    walked.append(out.plan_step)
            s = w.state()
            trace.append((self.sim.time, *s.pos))
            roll, pitch, _ = quat_to_rpy(s.quat)
            if out.mode == M.MODE_ESTOP or abs(roll) > 0.5 or abs(pitch) > 0.5:
                fell = True
                break
            if started and out.mode != M.MODE_PLAYBACK:
                break
        pose = w.body_pose()
        return PlayResult(out.reason if out is not None else "", pb.goal_reached, pb.played - played0,
                          self.core.gait.steps_done - crawl0, walked, pose.pos.copy(),
                          float(quat_to_rpy(pose.quat)[2]), self.sim.time - t0, fell,
                          np.array(times) * 1e3, np.array(cpu) * 1e3, np.array(trace))

    def run(self, teleop_script, duration: float, stop_margin: float = 0.15) -> RunResult:
        """Drive with a teleop script (list of (t, vx, vy, yaw_rate)) until `duration`, a fall,
        or the body within `stop_margin` of the far end of the terrain."""
        script = sorted(teleop_script)
        w = self.sim.world
        start = w.body_pose().pos.copy()
        body_trace, foot_trace = [], []
        max_tilt, min_h, walk_time = 0.0, np.inf, 0.0
        fell, reason = False, ""
        xmax = self.terrain.extent[1]
        for k in range(int(round(duration / TICK))):
            t = self.sim.time
            v = (0.0, 0.0, 0.0)
            for ts, vx, vy, wz in script:
                if t >= ts:
                    v = (vx, vy, wz)
            out = self.tick(v)
            s = w.state()
            roll, pitch, _ = quat_to_rpy(s.quat)
            h = s.pos[2] - float(self.terrain.height(s.pos[0], s.pos[1]))
            if out.mode == executor_status_t.MODE_WALK:
                walk_time += TICK
                max_tilt = max(max_tilt, abs(roll), abs(pitch))
                min_h = min(min_h, h)
            body_trace.append((t, *s.pos))
            foot_trace.append(s.foot_pos.copy())
            why = fall_reason(out, roll, pitch, h, s.pos[0])
            if why:
                fell, reason = True, why
                break
            if xmax - s.pos[0] < stop_margin:
                reason = "reached the end of the terrain"
                break
        end = w.body_pose().pos.copy()
        return RunResult(self.terrain.name, self.sim.time, start, end, fell, reason,
                         self.core.gait.steps_done, max_tilt, min_h, np.array(body_trace),
                         np.array(foot_trace), walk_time)

