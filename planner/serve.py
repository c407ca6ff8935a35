"""`trajlib planner serve` / `python -m planner serve`: the planner as one of the stack's processes.

Subscribes GOAL, JOINT_STATE, BODY_POSE and EXECUTOR_STATUS; on a goal it plans from the
robot's current stance (transfer cached per terrain and library, graph, search) in a worker
thread, publishes PLAN and, at 2 Hz and on every change, PLANNER_STATUS. A new goal cancels
the search under way. The PLAN goes again every 0.5 s until EXECUTOR_STATUS reports its id
(LCM over UDP does not retransmit lost fragments). Bad input never stops the process: a
malformed goal, a goal off the map or out of reach, no fresh state: PLANNER_STATUS failed
with the reason, no PLAN, and it keeps serving.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass

from common.bus import Bus, Latest, now_utime
from common.errors import TrajlibError
from lcmtypes import body_pose_t, executor_status_t, goal_t, joint_state_t

from .plan import PlanError
from .service import DONE, FAILED, IDLE, PLANNING, Cancelled, PlannerService, status_message

log = logging.getLogger("planner")


@dataclass(frozen=True)
class ServeConfig:
    status_rate: float = 2.0            # PLANNER_STATUS, Hz


class PlannerShell:
    def __init__(self, service: PlannerService, config: ServeConfig = ServeConfig(), url: str | None = None):
        self.service = service
        self.cfg = config
        self.bus = Bus(url)
        self.joints = Latest(self.bus, "JOINT_STATE", joint_state_t)
        self.pose = Latest(self.bus, "BODY_POSE", body_pose_t)
        self.executor = Latest(self.bus, "EXECUTOR_STATUS", executor_status_t)
        self.bus.subscribe("GOAL", goal_t, self._on_goal)
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._pending = None                # the newest goal not yet taken by the worker
        self._generation = 0                # bumped by every goal: older searches cancel
        self.state, self.reason, self.goal, self.outcome = IDLE, "waiting for a goal", None, None
        self.counters = {"goals_received": 0, "bad_goals": 0, "last_bad_goal": "", "plan_sends": 0,
                         "plan_bytes": 0, "plan_acked": False}
        self._plan_msg = None
        self._first_sent = self._last_sent = 0.0
        self._last_status = 0.0
        self._status_due = True

    # -- inputs (LCM thread)

    def _on_goal(self, msg, _channel):
        now = time.monotonic()
        with self._lock:
            self.counters["goals_received"] += 1
            try:
                goal = self.service.goal_from(msg, now)
            except PlanError as e:
                self.counters["bad_goals"] += 1
                self.counters["last_bad_goal"] = str(e)
                log.warning("GOAL refused: %s", e)
                self._set(FAILED, f"bad goal: {e}", None, self.outcome)   # a held plan is still delivered
                return
            self._generation += 1
            self._pending = (self._generation, goal)
            self._plan_msg = None                 # an older plan is no longer wanted
            self._set(PLANNING, f"goal ({goal.pos[0]:.2f}, {goal.pos[1]:.2f}) within {goal.tolerance:.2f} m",
                      goal)
        self._wake.set()

    def _set(self, state, reason, goal, outcome=None):
        self.state, self.reason = state, reason
        if goal is not None or state == FAILED:
            self.goal = goal if goal is not None else self.goal
        self.outcome = outcome
        self._status_due = True

    # -- the worker thread

    def _worker(self):
        while not self.stop.is_set():
            self._wake.wait(0.2)
            self._wake.clear()
            with self._lock:
                job, self._pending = self._pending, None
            if job is None:
                continue
            generation, goal = job
            try:
                self._plan(generation, goal)
            except Exception as e:              # never a dead worker behind a live process
                log.exception("planning failed")
                with self._lock:
                    if generation == self._generation:
                        self._set(FAILED, f"planning failed: {type(e).__name__}: {e}", goal)

    def _start_stance(self):
        """The robot's stance now; a goal that arrives with the planner's start (or a state
        message late) waits up to the state timeout for fresh state before it fails."""
        end = time.monotonic() + self.service.cfg.state_timeout
        while True:
            now = time.monotonic()
            js, bp = self.joints.get(), self.pose.get()
            try:
                return self.service.start_stance(
                    js and js.msg, now - js.recv_monotonic if js else float("inf"),
                    bp and bp.msg, now - bp.recv_monotonic if bp else float("inf"))
            except PlanError:
                if now >= end or self.stop.is_set():
                    raise
            time.sleep(0.02)

    def _plan(self, generation, goal):
        try:
            start = self._start_stance()
        except PlanError as e:
            with self._lock:
                if generation == self._generation:
                    self._set(FAILED, str(e), goal)
            log.warning("goal not planned: %s", e)
            return
        try:
            outcome = self.service.plan(goal, start, cancelled=lambda: generation != self._generation)
        except Cancelled:
            log.info("search cancelled: a newer goal arrived")
            return
        with self._lock:
            if generation != self._generation:
                return
            if outcome.state == DONE:
                msg = outcome.library.to_lcm(now_utime())
                self._plan_msg = msg.encode()
                self.counters.update(plan_sends=0, plan_bytes=len(self._plan_msg), plan_acked=False)
                self._first_sent = self._last_sent = 0.0
                log.info("plan %d: %d steps (%d from the library, %d planned) in %.2f s", outcome.library.plan_id,
                         len(outcome.library), outcome.report["library_steps"], outcome.report["planned_steps"],
                         outcome.report["timings_s"].get("total", 0.0))
            else:
                log.warning("goal not planned: %s", outcome.reason)
            self._set(outcome.state, outcome.reason, goal, outcome)

    # -- publishing (main thread)

    def _deliver(self, now):
        with self._lock:
            data, outcome = self._plan_msg, self.outcome
            if data is None or outcome is None:
                return
            pid = outcome.library.plan_id
            ex = self.executor.get()
            acked = ex is not None and int(ex.msg.plan_id) == pid
            self.counters["plan_acked"] = acked
            first = self._first_sent or now
            if self.counters["plan_sends"] == 0 or self.service.must_resend(now, first, self._last_sent, acked):
                self.bus.lc.publish("PLAN", data)
                self.counters["plan_sends"] += 1
                self._first_sent, self._last_sent = first, now
                self._status_due = True

    def _publish_status(self, now):
        with self._lock:
            m = status_message(now_utime(), self.state, self.reason, self.goal, self.outcome, self.counters)
            self._status_due = False
        self.bus.publish("PLANNER_STATUS", m)
        self._last_status = now

    def run(self, duration: float | None = None) -> int:
        self._status_due = True
        worker = threading.Thread(target=self._worker, name="planner-worker", daemon=True)
        worker.start()
        self.bus.start()
        t_end = None if duration is None else time.monotonic() + duration
        period = 1.0 / self.cfg.status_rate
        while not self.stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            self._deliver(now)
            if self._status_due or now - self._last_status >= period:
                self._publish_status(now)
            self.stop.wait(0.05)
        self.stop.set()
        with self._lock:
            self._generation += 1                  # cancels a search under way
        worker.join(timeout=5.0)
        self.bus.close()
        return 0


def serve(service: PlannerService, duration: float | None = None, config: ServeConfig = ServeConfig()) -> int:
    try:
        shell = PlannerShell(service, config)
    except (TrajlibError, OSError) as e:
        print(f"trajlib planner serve: {e}")
        return 2

    def on_signal(_signum, _frame):
        shell.stop.set()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    log.info("serving: terrain %s, library %s", service.terrain.name,
             "none (footstep planner alone)" if service.library is None else
             f"{service.library.name} ({len(service.library)} steps)")
    return shell.run(duration)
