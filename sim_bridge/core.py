"""SimCore: physics + actuator firmware + motion capture, stepped in-process, no sockets.

The process shell (__main__) and an evaluation harness use the same core:

    core = SimCore.build(terrain="flat", start=(0.3, 0.305, 0.0))
    reply = core.handle_can(1, mit.ENTER_MOTOR_MODE)   # bytes in, reply bytes out
    core.step()                                         # one physics step
    for pkt in core.pop_mocap(): ...                    # ATT_POS_MOCAP packets now due
    state = core.state()                                # ground truth (SIM_STATE fields)

Time stamps (`stamp`, sim time -> int64 microseconds) default to sim time; the shell
passes the wall clock so that SIM_STATE.utime and ATT_POS_MOCAP.time_usec of the same
instant are equal and comparable with receive times.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from common.config import ActuatorTable, load_actuators
from common.errors import ConfigError
from common.model import load_model
from common.terrain import HeightMap, load_terrain

from .actuators import ActuatorBank, ActuatorFaults
from .config import SimConfig, load_sim_config
from .mocap import MocapEmulator, MocapPacket
from .world import StartPose, World, WorldState, standing_start

log = logging.getLogger(__name__)


def sim_time_us(t: float) -> int:
    return int(round(t * 1e6))


@dataclass
class StateSample:
    utime: int
    state: WorldState

    def to_lcm(self, msg=None):
        """The sim_state_t of this sample; fills `msg` (a sim_state_t to reuse) if given."""
        from lcmtypes import sim_state_t
        s = self.state
        m = sim_state_t() if msg is None else msg
        m.utime = self.utime
        m.sim_time = s.time
        m.pos, m.quat, m.vel, m.omega = s.pos.tolist(), s.quat.tolist(), s.vel.tolist(), s.omega.tolist()
        m.q, m.qd, m.tau = s.q.tolist(), s.qd.tolist(), s.tau.tolist()
        m.foot_pos = s.foot_pos.tolist()
        m.foot_force = s.foot_force.tolist()
        m.contact = np.asarray(s.contact, dtype=bool).tolist()
        return m

    def encode(self) -> bytes:
        """The LCM bytes (lcm-gen's sim_state_t.encode of to_lcm())."""
        return self.to_lcm().encode()


class SimCore:
    def __init__(self, terrain: HeightMap, table: ActuatorTable, cfg: SimConfig,
                 start: tuple | None = None, stamp: Callable[[float], int] = sim_time_us,
                 record_states: bool = True):
        self.cfg = cfg
        self.record_states = record_states     # SIM_STATE samples (a harness may read state() itself)
        self.terrain = terrain
        self.robot = load_model()
        x, y, yaw = cfg.start.pose if start is None else start
        if y is None:
            y = 0.5 * (terrain.extent[2] + terrain.extent[3])
        self.start_pose: StartPose = standing_start(terrain, float(x), float(y), float(yaw),
                                                    cfg.start.height_offset, self.robot)
        self.world = World(terrain, cfg.physics, self.robot)
        self.dt = self.world.dt
        pd = cfg.actuators.pd_period
        ratio = pd / self.dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ConfigError(f"{cfg.source}: actuators.pd_period {pd} must be a whole multiple of "
                              f"physics.timestep {self.dt}")
        self.pd_every = int(round(ratio))
        seed = cfg.pacing.seed
        faults = ActuatorFaults(cfg.faults.can_drop, cfg.faults.dead_indices(), cfg.faults.dead_after)
        timeout = None if cfg.actuators.timeout_ms is None else cfg.actuators.timeout_ms / 1000.0
        self.actuators = ActuatorBank(table, self.robot.effort, timeout, faults,
                                      np.random.default_rng([seed, 1]))
        self.mocap = MocapEmulator(cfg.mocap, np.random.default_rng([seed, 2]))
        self.state_period = 1.0 / cfg.sim_state.rate_hz
        self.stamp = stamp
        self.steps = 0
        self._next_state = 0
        self._states: list = []
        self._mocap_out: list = []
        self._next_output = 0.0               # sim time of the next mocap sample, packet or SIM_STATE
        self.world.reset(self.start_pose, hold=cfg.start.hold)
        self._pre_step_outputs()

    @classmethod
    def build(cls, terrain="flat", start=None, actuators=None, config=None,
              terrain_dir=None, **kw) -> "SimCore":
        """Convenience: terrain spec or HeightMap, start (x, y or None, yaw; default the
        config's [start]), actuator table path, config path or object."""
        hm = terrain if isinstance(terrain, HeightMap) else load_terrain(terrain, terrain_dir)
        table = actuators if isinstance(actuators, ActuatorTable) else \
            load_actuators(actuators) if actuators else load_actuators()
        cfg = config if isinstance(config, SimConfig) else load_sim_config(config) if config \
            else load_sim_config()
        return cls(hm, table, cfg, start, **kw)

    # -- time ----------------------------------------------------------------------

    @property
    def time(self) -> float:
        return self.world.time

    # -- CAN -----------------------------------------------------------------------

    def handle_can(self, arb_id: int, data: bytes, bus: str = "main", **flags) -> bytes | None:
        """One frame from the bus at the current sim time; the reply data (to id 0) or None."""
        q, qd = self.world.joint_views()
        reply = self.actuators.handle_frame(bus, arb_id, data, self.world.data.time, q, qd, **flags)
        if self.world.held and self.actuators.counters["commands"] > 0:
            self.world.release()
        return reply

    def handle_frames(self, frames) -> list:
        """Frames that arrived between two physics steps, handled in order at the current
        sim time: an iterable of (bus, arb_id, data, is_extended, is_remote, is_error);
        returns [(bus, reply data)] of the replies due."""
        world, acts = self.world, self.actuators
        q, qd = world.joint_views()
        t = world.data.time
        handle = acts.handle_frame
        out = []
        for bus, arb_id, data, ext, rtr, err in frames:
            reply = handle(bus, arb_id, data, t, q, qd, ext, rtr, err)
            if reply is not None:
                out.append((bus, reply))
        if world.held and acts.counters["commands"] > 0:
            world.release()
        return out

    # -- stepping --------------------------------------------------------------------

    def step(self, n: int = 1):
        """Advance n physics steps; the firmware PD runs every pd_period of sim time."""
        world, acts = self.world, self.actuators
        data = world.data
        q, qd = world.joint_views()
        live = world.views_are_live
        pd_every = self.pd_every
        outputs = self._pre_step_outputs
        for _ in range(n):
            if self.steps % pd_every == 0:
                if not live:
                    q, qd = world.joint_views()
                world.set_torque(acts.update(data.time, q, qd))
            world.step()
            self.steps += 1
            # Cheap test first: a sample or a packet is due only every few steps.
            if data.time + 1e-9 >= self._next_output:
                outputs()

    def _pre_step_outputs(self):
        """Samples due at the current time: mocap and SIM_STATE (one stamp for both)."""
        t = self.world.time
        mocap = self.mocap
        stamp = None
        if mocap.due(t):
            stamp = self.stamp(t)
            mocap.sample(t, self.world.body_pose(), stamp)
        if mocap.next_due_time() <= t + 1e-9:
            self._mocap_out.extend(mocap.pop_ready(t))
        if self.record_states and t + 1e-9 >= self._next_state * self.state_period:
            while self._next_state * self.state_period <= t + 1e-9:
                self._next_state += 1
            self._states.append(StateSample(self.stamp(t) if stamp is None else stamp,
                                            self.world.state()))
        self._next_output = min(mocap.next_sample_time(), mocap.next_due_time(),
                                self._next_state * self.state_period if self.record_states else math.inf)

    # -- save and restore ------------------------------------------------------------

    def snapshot(self) -> dict:
        """The simulator's whole state: the world (MuJoCo's integration state and the contact
        patches), the emulated actuator firmware, the mocap emulator (its queue and RNG), the
        step counter and the outputs not yet taken. `restore` goes back to it, as often as
        wanted; from there the run repeats bit for bit."""
        return dict(world=self.world.save_state(), actuators=self.actuators.snapshot(),
                    mocap=self.mocap.snapshot(), steps=self.steps, next_state=self._next_state,
                    states=list(self._states), mocap_out=list(self._mocap_out),
                    next_output=self._next_output)

    def restore(self, snap: dict):
        """Back to a `snapshot` of this core."""
        self.world.restore_state(snap["world"])
        self.actuators.restore(snap["actuators"])
        self.mocap.restore(snap["mocap"])
        self.steps, self._next_state = snap["steps"], snap["next_state"]
        self._states, self._mocap_out = list(snap["states"]), list(snap["mocap_out"])
        self._next_output = snap["next_output"]

    def pop_mocap(self) -> list:
        out, self._mocap_out = self._mocap_out, []
        return out

    def pop_states(self) -> list:
        out, self._states = self._states, []
        return out

    def state(self) -> WorldState:
        return self.world.state()


__all__ = ["SimCore", "StateSample", "MocapPacket", "sim_time_us"]
