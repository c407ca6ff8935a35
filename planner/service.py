"""The planner process's core: goals in, plans out. No sockets, no clocks, no threads.

`PlannerService` holds the source library and the terrain, transfers the library once per
terrain (the transfer does not depend on the goal), and turns a goal and the robot's
current stance into a final library (planner.plan). It also decides, from what the
executor reports, whether the PLAN must be sent again: a plan can be a megabyte of UDP
fragments, and LCM over UDP multicast does not retransmit.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from common.errors import TrajlibError
from common.frames import Pose, quat_normalize
from common.library import Library
from common.terrain import HeightMap
from common.validate import validate_body_pose, validate_goal, validate_joint_state
from lcmtypes import planner_status_t

from .plan import PlanConfig, PlanError, plan_transferred, start_stance_from_state

IDLE, PLANNING, DONE, FAILED = (planner_status_t.STATE_IDLE, planner_status_t.STATE_PLANNING,
                                planner_status_t.STATE_DONE, planner_status_t.STATE_FAILED)
STATE_NAMES = {IDLE: "idle", PLANNING: "planning", DONE: "done", FAILED: "failed"}


class Cancelled(TrajlibError):
    """A newer goal arrived while this one was being planned."""


@dataclass(frozen=True)
class ServiceConfig:
    state_timeout: float = 0.5          # JOINT_STATE / BODY_POSE older than this: no start stance, s
    resend_period: float = 0.5          # PLAN again until the executor reports its id, s
    resend_for: float = 30.0            # ... for at most this long, s
    transfer_threshold: float | None = None     # planner.transfer's default when None
    plan: PlanConfig = field(default_factory=PlanConfig)


@dataclass
class Goal:
    pos: np.ndarray
    tolerance: float
    received: float                     # monotonic time


@dataclass
class Outcome:
    state: int
    reason: str
    library: Library | None = None
    report: dict = field(default_factory=dict)


class PlannerService:
    def __init__(self, terrain: HeightMap, library: Library | None = None, source: HeightMap | None = None,
                 config: ServiceConfig = ServiceConfig(), basis=None):
        self.terrain = terrain
        self.library = library
        self.source = source
        self.cfg = config
        self.basis = basis
        self._transferred: dict = {}
        self._anchors = None             # the library as the search matches it (anchors())
        self.transfer_s = 0.0

    # -- inputs

    def goal_from(self, msg, now: float) -> Goal:
        """The goal of a GOAL message; PlanError naming what is wrong with it."""
        why = validate_goal(msg)
        if why is not None:
            raise PlanError(why)
        return Goal(np.asarray(msg.pos, float)[:2].copy(), float(msg.tolerance), now)

    def start_stance(self, joint_state, joint_age: float, body_pose, pose_age: float) -> np.ndarray:
        """The robot's stance from the latest JOINT_STATE and BODY_POSE, or PlanError."""
        if joint_state is None or body_pose is None:
            missing = [n for n, m in (("JOINT_STATE", joint_state), ("BODY_POSE", body_pose)) if m is None]
            raise PlanError(f"no start stance: no {' or '.join(missing)} received")
        limit = self.cfg.state_timeout
        for name, age in (("JOINT_STATE", joint_age), ("BODY_POSE", pose_age)):
            if not age <= limit:
                raise PlanError(f"no start stance: {name} is {age:.2f} s old (more than {limit:g} s)")
        why = validate_joint_state(joint_state) or validate_body_pose(body_pose)
        if why is not None:
            raise PlanError(f"no start stance: {why}")
        if not body_pose.valid:
            raise PlanError("no start stance: BODY_POSE is not valid (motion capture lost the body)")
        body = Pose(np.asarray(body_pose.pos, float), quat_normalize(np.asarray(body_pose.quat, float)))
        return start_stance_from_state(np.asarray(joint_state.q, float), body)

    # -- planning

    @property
    def transfer_done(self) -> bool:
        """The library is on this terrain already (the next plan costs no transfer)."""
        return self.library is None or (self.terrain.name, self.library.name, len(self.library)) in self._transferred

    def transferred(self, progress=None) -> Library:
        """The library on this terrain (transferred once, then cached); an empty library
        when the planner has none (it then plans with the footstep planner alone)."""
        if self.library is None:
            return Library([], name="no library", terrain=self.terrain.name)
        key = (self.terrain.name, self.library.name, len(self.library))
        if key not in self._transferred:
            from .transfer import transfer_library
            t0 = time.perf_counter()
            lib, report = transfer_library(self.library, self.source, self.terrain, self.basis,
                                           threshold=self.cfg.transfer_threshold)
            self.transfer_s = time.perf_counter() - t0
            self._transferred[key] = lib
        return self._transferred[key]

    def anchors(self):
        """The source library as the search matches it where it stands (planner.graph
        anchors_from_library; built once), or None: no library, or matching switched off."""
        if self.library is None or not self.cfg.plan.graph.anchor.enabled:
            return None
        if self._anchors is None:
            from .graph import anchors_from_library
            threshold = self.cfg.plan.graph.anchor.threshold
            self._anchors = anchors_from_library(self.library, self.source, self.basis,
                                                 self.cfg.transfer_threshold if threshold is None else threshold)
        return self._anchors

    def plan(self, goal: Goal, start_feet, cancelled=lambda: False, plan_id: int | None = None) -> Outcome:
        """Plan from start_feet to the goal; Outcome DONE with the library, or FAILED with
        the reason. `cancelled()` is polled between graph nodes: True raises Cancelled."""
        t0 = time.perf_counter()
        cfg = dataclasses.replace(self.cfg.plan, tolerance=goal.tolerance)

        def progress(done, total):
            if cancelled():
                raise Cancelled("a newer goal replaced this one")
        try:
            cached = self.transfer_done
            lib = self.transferred()
            transfer_s = 0.0 if cached else self.transfer_s
            if self.library is not None and len(lib) == 0:
                raise PlanError(f"no step of {self.library.name or 'the library'} ({len(self.library)} steps) "
                                f"matched on {self.terrain.name}: nothing to plan with")
            res = plan_transferred(lib, self.terrain, start_feet, goal.pos, cfg, plan_id, progress,
                                   {"transfer": transfer_s}, self.anchors())
        except Cancelled:
            raise
        except TrajlibError as e:           # PlanError, and what transfer or the graph raise
            return Outcome(FAILED, str(e))
        res.report["timings_s"]["total"] = round(time.perf_counter() - t0, 4)
        return Outcome(DONE, f"plan of {len(res.library)} steps", res.library, res.report)

    # -- delivery

    def must_resend(self, now: float, first_sent: float, last_sent: float, acked: bool) -> bool:
        """Whether to publish the PLAN again now."""
        return (not acked and now - first_sent < self.cfg.resend_for
                and now - last_sent >= self.cfg.resend_period)


def status_message(utime: int, state: int, reason: str, goal: Goal | None, outcome: Outcome | None,
                   counters: dict) -> planner_status_t:
    m = planner_status_t()
    m.utime, m.state, m.state_name, m.reason = int(utime), int(state), STATE_NAMES[state], reason
    if goal is not None:
        m.goal = [float(goal.pos[0]), float(goal.pos[1]), 0.0]
        m.tolerance = float(goal.tolerance)
    else:
        m.goal, m.tolerance = [0.0] * 3, 0.0
    r = outcome.report if outcome is not None else {}
    t = r.get("timings_s", {})
    m.plan_id = int(r.get("plan_id", 0))
    m.steps, m.library_steps, m.planned_steps = (int(r.get(k, 0)) for k in ("steps", "library_steps", "planned_steps"))
    m.transfer_s, m.graph_s, m.search_s, m.total_s = (float(t.get(k, 0.0)) for k in ("transfer", "graph", "search", "total"))
    m.plan_bytes = int(counters.get("plan_bytes", 0))
    m.plan_sends = int(counters.get("plan_sends", 0))
    m.plan_acked = bool(counters.get("plan_acked", False))
    m.goals_received = int(counters.get("goals_received", 0))
    m.bad_goals = int(counters.get("bad_goals", 0))
    m.last_bad_goal = str(counters.get("last_bad_goal", ""))
    return m

