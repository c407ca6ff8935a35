"""The planner process (`python -m planner serve`) on the real LCM bus: GOAL in, PLAN and
PLANNER_STATUS out; a second goal replaces the first; bad input fails with a reason and the
process keeps serving."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from common.bus import Bus, now_utime
from common.frames import Pose, quat_from_rpy
from common.kinematics import feet_world
from common.library import Library
from common.model import standing_pose
from common.terrain import HeightMap, load_terrain
from lcmtypes import (body_pose_t, executor_status_t, goal_t, joint_state_t, library_t,
                      planner_status_t)
from planner.synthetic import walking_library
from tools.goal import goal_message
from tools.processes import spawn, stop

pytestmark = pytest.mark.slow

COURSE = "flat,rocks1"
Y = 0.305


class Robot:
    """Publishes a standing robot's JOINT_STATE and BODY_POSE at 50 Hz, records what the
    planner sends, and (optionally) acknowledges plans in EXECUTOR_STATUS."""

    def __init__(self, url, terrain, x=0.25, y=Y, ack=True):
        self.bus = Bus(url)
        q = standing_pose()
        feet = feet_world(q, Pose(np.zeros(3), quat_from_rpy(0, 0, 0)))
        z = float(terrain.height(x, y)) - feet[:, 2].mean() + 0.0103
        self.q, self.body = q, Pose(np.array([x, y, z]), quat_from_rpy(0, 0, 0))
        self.plans, self.status = [], []
        self.ack, self.acked = ack, 0
        self.fresh = True
        self.error = None
        self.bus.subscribe("PLAN", library_t, lambda m, _c: self.plans.append(m))
        self.bus.subscribe("PLANNER_STATUS", planner_status_t, lambda m, _c: self.status.append(m))
        self.bus.start()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        try:
            self._loop()
        except Exception as e:              # a dead publisher must fail the test, not hang it
            self.error = e
            raise

    def _loop(self):
        while not self._stop.wait(0.02):
            if self.fresh:
                js = joint_state_t()
                js.utime, js.q, js.qd, js.tau, js.fault = now_utime(), list(self.q), [0.0] * 12, [0.0] * 12, [0] * 12
                bp = body_pose_t()
                bp.utime = bp.frame_utime = now_utime()
                bp.pos, bp.quat = list(self.body.pos), list(self.body.quat)
                bp.vel, bp.omega, bp.valid, bp.age_frames = [0.0] * 3, [0.0] * 3, True, 0
                self.bus.publish("JOINT_STATE", js)
                self.bus.publish("BODY_POSE", bp)
            if self.ack and self.plans:
                st = executor_status_t()
                st.plan_id = self.plans[-1].plan_id
                self.acked = st.plan_id
                self.bus.publish("EXECUTOR_STATUS", st)

    def wait_status(self, pred, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for m in list(self.status):
                if pred(m):
                    return m
            time.sleep(0.05)
        raise AssertionError(f"no PLANNER_STATUS as expected (robot: {self.error!r}); last: "
                             f"{[(m.state_name, m.reason) for m in self.status[-3:]]}")

    def close(self):
        self._stop.set()
        self._t.join(1.0)
        self.bus.close()


@pytest.fixture(scope="module")
def library_file(tmp_path_factory):
    terrain = load_terrain(COURSE)
    lib = walking_library(terrain, [(0.25, Y, 0.0, 1.0, Y)], name="walk")
    lib.terrain = COURSE
    return lib.save(tmp_path_factory.mktemp("lib") / "walk.npz")


def start_planner(lcm_url, tmp_path, terrain, *extra):
    return spawn(["-m", "planner", "serve", "--terrain", terrain, *extra], lcm_url, tmp_path / "planner.log")


def test_goal_to_plan_over_lcm_and_a_second_goal_replaces_the_first(lcm_url, tmp_path, library_file):
    terrain = load_terrain(COURSE)
    proc = start_planner(lcm_url, tmp_path, COURSE, "--library", str(library_file))
    robot = Robot(lcm_url, terrain)
    try:
        robot.wait_status(lambda m: m.state == planner_status_t.STATE_IDLE, 30)
        t0 = time.monotonic()
        robot.bus.publish("GOAL", goal_message(0.9, Y, 0.05))
        done = robot.wait_status(lambda m: m.state == planner_status_t.STATE_DONE and abs(m.goal[0] - 0.9) < 1e-9)
        answer_s = time.monotonic() - t0
        assert answer_s < 20.0, f"planning took {answer_s:.1f} s"
        assert done.library_steps > 0 and done.steps == done.library_steps + done.planned_steps
        end = time.monotonic() + 10
        while not any(p.plan_id == done.plan_id for p in robot.plans) and time.monotonic() < end:
            time.sleep(0.05)
        plan = Library.from_lcm(next(p for p in robot.plans if p.plan_id == done.plan_id))
        assert len(plan) == done.steps
        assert np.hypot(*(plan.steps[-1].final_feet()[:, :2].mean(axis=0) - (0.9, Y))) <= 0.05 + 1e-6
        # Acknowledged: the planner stops sending it.
        acked = robot.wait_status(lambda m: m.plan_id == done.plan_id and m.plan_acked, 10)
        time.sleep(1.5)
        assert robot.status[-1].plan_sends == acked.plan_sends
        # A second goal replaces the first.
        robot.bus.publish("GOAL", goal_message(0.6, Y, 0.05))
        second = robot.wait_status(lambda m: m.state == planner_status_t.STATE_DONE and abs(m.goal[0] - 0.6) < 1e-9)
        assert second.plan_id != done.plan_id
        assert proc.poll() is None
    finally:
        robot.close()
        stop(proc)


def test_bad_input_fails_with_a_reason_and_the_planner_keeps_serving(lcm_url, tmp_path, library_file):
    # A wall 0.3 m high across the course at x = 0.8: nothing crosses it.
    t = load_terrain(COURSE)
    z = t.z.copy()
    z[:, (t.x > 0.78) & (t.x < 0.84)] = 0.3
    walled = HeightMap(t.x, t.y, z, name="walled")
    path = walled.save(tmp_path / "walled.npz")
    proc = start_planner(lcm_url, tmp_path, str(path))
    robot = Robot(lcm_url, walled, ack=False)
    cases = [
        (goal_message(5.0, Y), "off the map"),
        (goal_message(1.1, Y), "no path to the goal"),
    ]
    bad = goal_t()
    bad.utime, bad.pos, bad.yaw, bad.tolerance = now_utime(), [float("nan"), 0.3, 0.0], 0.0, 0.05
    cases.append((bad, "GOAL.pos[0] = nan is not finite"))
    try:
        robot.wait_status(lambda m: m.state == planner_status_t.STATE_IDLE, 30)
        for msg, why in cases:
            n = len(robot.status)
            robot.bus.publish("GOAL", msg)
            m = robot.wait_status(lambda m: m.state == planner_status_t.STATE_FAILED and why in m.reason
                                  and robot.status.index(m) >= n, 60)
            assert m.reason
        assert robot.status[-1].bad_goals == 1 and "nan" in robot.status[-1].last_bad_goal
        # No fresh state: no start stance.
        robot.fresh = False
        time.sleep(0.8)
        robot.bus.publish("GOAL", goal_message(0.5, Y))
        robot.wait_status(lambda m: m.state == planner_status_t.STATE_FAILED and "no start stance" in m.reason, 20)
        # ... and it still plans once the state is back.
        robot.fresh = True
        time.sleep(0.3)
        robot.bus.publish("GOAL", goal_message(0.6, Y))
        robot.wait_status(lambda m: m.state == planner_status_t.STATE_DONE and abs(m.goal[0] - 0.6) < 1e-9, 60)
        assert not robot.plans or all(p.plan_id == robot.status[-1].plan_id for p in robot.plans)
        assert proc.poll() is None
    finally:
        robot.close()
        stop(proc)


def test_the_stack_walks_a_plan_from_a_goal_to_the_goal_in_real_time(tmp_path):
    """config/sim.toml with the planner and the shipped library, on the logs course two of
    the demonstrations crossed: a GOAL becomes a PLAN, `play` walks it, in real time, and the
    executor stands at the goal; everything checked from the recording."""
    from lcmtypes import executor_command_t
    from tools.runlog import read_log
    from tools.stack import Stack
    from tools.teleop import parse_script

    goal = (0.8, Y)

    def send_goal(stack, bus):
        # As a user would: once the planner says it is waiting for a goal (it transfers its
        # library first, and may come up after the executor stands).
        from common.bus import Latest
        ready = Latest(bus, "PLANNER_STATUS", planner_status_t)
        end = time.monotonic() + 60
        while ready.get() is None and time.monotonic() < end:
            time.sleep(0.05)
        bus.publish("GOAL", goal_message(*goal, 0.05))

    def send_play(stack, bus):
        m = executor_command_t()
        m.utime, m.command = now_utime(), "play"
        bus.publish("EXECUTOR_COMMAND", m)

    stack = Stack("logs2_stones,logs3_stones", tmp_path / "plan.lcmlog")
    run = stack.run(parse_script("0 0 0 0\n60 0 0 0\n"), events=[(0.5, send_goal), (1.0, send_play)],
                    stop_when=lambda status: status.reason.startswith(("goal reached", "plan ")))
    assert run.stood_after is not None, run.output[-3000:]
    ev = read_log(run.log)
    status = [m for _, m in ev["EXECUTOR_STATUS"]]
    import lcm
    planner = [planner_status_t.decode(e.data) for e in lcm.EventLog(str(run.log), "r")
               if e.channel == "PLANNER_STATUS"]
    done = [m for m in planner if m.state == planner_status_t.STATE_DONE]
    assert done, [(m.state_name, m.reason) for m in planner[-5:]]
    reasons = [m.reason for m in status]
    assert any(r.startswith("goal reached") for r in reasons), "\n".join(dict.fromkeys(reasons))
    assert any(m.mode_name == "playback" for m in status)
    assert not any(m.mode_name == "estop" for m in status), sorted(set(reasons))
    end = np.array([m.pos for _, m in ev["BODY_POSE"]][-1])
    assert np.hypot(*(end[:2] - goal)) <= 0.08
    assert status[-1].plan_id == done[-1].plan_id


def test_a_stop_signal_during_the_first_transfer_stops_the_planner_at_once(lcm_url, tmp_path):
    """A launcher's SIGINT that comes while the planner still transfers its library (seconds on
    a loaded machine) stops it then, also when its parent left SIGINT ignored (a shell's
    background job), instead of after the transfer."""
    import signal
    import subprocess
    import sys

    from tools.processes import REPO
    log_path = tmp_path / "planner.log"
    with open(log_path, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "planner", "serve", "--terrain", "flat,flat,flat,flat,flat,flat",
             "--library", "data/libraries"], cwd=REPO, stdout=out, stderr=subprocess.STDOUT,
            env={**__import__("os").environ, "LCM_DEFAULT_URL": lcm_url, "PYTHONUNBUFFERED": "1"},
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        end = time.monotonic() + 60
        while "transferring" not in log_path.read_text():
            assert proc.poll() is None and time.monotonic() < end, log_path.read_text()
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        rc = proc.wait(timeout=10)
        took = time.monotonic() - t0
    finally:
        stop(proc)
    text = log_path.read_text()
    assert rc == 0 and "stopped by SIGINT while loading" in text, text
    assert "serving" not in text and took < 3.0, (took, text)
