"""The one TickInput builder (executor/inputs.py) and the un-killable tick.

The process shell and the in-process harness hand the core the same input for the same
messages; bad messages are refused, counted and never acted on; a tick that raises damps
with the reason and the robot stands up again afterwards (issue 17: one TELEOP with an
infinite vx made the executor raise out of CrawlGait and exit).
"""

import math
import time

import numpy as np
import pytest

from executor.core import ExecutorCore, TickInput
from executor.inputs import Inputs, build_tick_input, Received
from lcmtypes import (body_pose_t, estop_t, executor_command_t, executor_status_t, joint_command_t,
                      joint_state_t, teleop_t)
from test_executor_core import DT, PerfectRobot, run

M = executor_status_t


def teleop(vx, vy=0.0, yaw_rate=0.0):
    m = teleop_t()
    m.utime, m.vx, m.vy, m.yaw_rate = 1, vx, vy, yaw_rate
    return m


def state_messages(robot, utime=1):
    js = joint_state_t()
    js.utime, js.q, js.qd = utime, robot.q.tolist(), [0.0] * 12
    bp = body_pose_t()
    bp.utime, bp.frame_utime = utime, utime
    bp.pos, bp.quat, bp.valid = robot.body.pos.tolist(), robot.body.quat.tolist(), True
    return js, bp


def feed(inputs, robot, t, tp=None):
    js, bp = state_messages(robot)
    inputs.receive("JOINT_STATE", js, t)
    inputs.receive("BODY_POSE", bp, t)
    if tp is not None:
        inputs.receive("TELEOP", tp, t)


def assert_same_input(a: TickInput, b: TickInput):
    for name in TickInput.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if name == "body":
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x.pos, y.pos)
                np.testing.assert_array_equal(x.quat, y.quat)
        elif name == "plan":
            assert (x is None) == (y is None)
            if x is not None:
                assert x.plan_id == y.plan_id and len(x) == len(y)
                for a_, b_ in zip(x.steps, y.steps):
                    np.testing.assert_array_equal(a_.q, b_.q)
                    np.testing.assert_array_equal(a_.start_feet, b_.start_feet)
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            assert x == y, (name, x, y)


# ------------------------------------------------------------------ the reported bug

def test_infinite_teleop_vx_while_standing_does_not_kill_the_tick():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    assert out.mode == M.MODE_STAND and core.reason == "standing"
    # Straight into the core (no validation in front): a non-finite velocity is no command.
    for k in range(100):
        out = core.tick(robot.input(t + k * DT, teleop=(math.inf, 0.0, 0.0), teleop_age=0.0))
        robot.apply(out)
        assert not out.error, out.error
        assert all(np.all(np.isfinite(a)) for a in (out.command.q_des, out.command.tau_ff))
    assert out.mode == M.MODE_STAND
    t += 100 * DT
    for v in ((math.nan, 0.0, 0.0), (0.0, -math.inf, 0.0)):
        out = core.tick(robot.input(t, teleop=v, teleop_age=0.0))
        t += DT
        assert not out.error and out.mode == M.MODE_STAND
    # Huge finite velocities are clipped to finite bounds before the gait: it walks on them.
    for k in range(300):
        out = core.tick(robot.input(t, teleop=(1e308, -1e308, 1e308), teleop_age=0.0))
        robot.apply(out)
        t += DT
        assert not out.error and np.all(np.isfinite(out.command.q_des))
    assert out.mode == M.MODE_WALK and out.step >= 1
    np.testing.assert_array_equal(core.velocity, [core.cfg.teleop_max_speed, -core.cfg.teleop_max_speed,
                                                  core.cfg.teleop_max_yaw_rate])


def test_infinite_teleop_through_the_inputs_is_refused_and_counted():
    robot = PerfectRobot()
    core = ExecutorCore()
    inputs = Inputs()
    t = 0.0
    for _ in range(300):
        feed(inputs, robot, t)
        robot.apply(core.tick(inputs.tick_input(t)))
        t += DT
    assert core.reason == "standing"
    feed(inputs, robot, t, teleop(0.05))
    assert inputs.receive("TELEOP", teleop(math.inf), t) == "TELEOP.vx = inf is not finite"
    inp = inputs.tick_input(t)
    assert inp.teleop == (0.05, 0.0, 0.0)                # the last good one, not the bad one
    assert inputs.bad["TELEOP"] == 1 and inputs.bad_total == 1
    assert inputs.last_bad == "TELEOP.vx = inf is not finite"
    out = core.tick(inp)
    assert not out.error


# ------------------------------------------------------------------ bad state goes stale

def test_bad_joint_state_is_never_acted_on_so_state_goes_stale():
    robot = PerfectRobot()
    core = ExecutorCore()
    inputs = Inputs()
    t = 0.0
    for _ in range(300):
        feed(inputs, robot, t)
        robot.apply(core.tick(inputs.tick_input(t)))
        t += DT
    good_q = robot.q.copy()
    js, bp = state_messages(robot)
    js.q = [math.nan] + js.q[1:]
    modes = []
    for _ in range(40):
        assert "JOINT_STATE.q[0] = nan" in inputs.receive("JOINT_STATE", js, t)
        inputs.receive("BODY_POSE", bp, t)
        inp = inputs.tick_input(t)
        np.testing.assert_array_equal(inp.q, good_q)      # the old message, ageing
        modes.append(core.tick(inp).mode)
        t += DT
    assert modes[0] == M.MODE_STAND and M.MODE_HOLD in modes and modes[-1] == M.MODE_DAMP
    assert inputs.bad["JOINT_STATE"] == 40


def test_bad_body_pose_and_command_are_refused():
    inputs = Inputs()
    bp = body_pose_t()
    bp.valid, bp.quat = True, [0.0, 0.0, 0.0, 0.0]
    assert "not a unit quaternion" in inputs.receive("BODY_POSE", bp, 0.0)
    c = executor_command_t()
    c.command = "fly"
    assert "EXECUTOR_COMMAND.command = 'fly'" in inputs.receive("EXECUTOR_COMMAND", c, 0.0)
    inp = inputs.tick_input(0.0)
    assert inp.body is None and inp.request is None
    assert inputs.bad == {"BODY_POSE": 1, "EXECUTOR_COMMAND": 1}


def test_estop_stop_is_honoured_even_when_refused_and_a_bad_release_is_not():
    inputs = Inputs()
    e = estop_t()
    e.stop, e.reason = True, "bad\x07reason"
    assert inputs.receive("ESTOP", e, 0.0) is not None
    inp = inputs.tick_input(0.0)
    assert inp.estop and "refused" in inp.estop_reason
    e.stop, e.utime = False, -1                          # a release with a bad stamp
    assert inputs.receive("ESTOP", e, 0.0) is not None
    inp = inputs.tick_input(0.01)
    assert inp.estop and inp.request is None
    e.utime, e.reason = 5, ""
    assert inputs.receive("ESTOP", e, 0.02) is None
    inp = inputs.tick_input(0.02)
    assert not inp.estop and inp.request == "reset"


def test_faulted_joint_state_counts_as_stale():
    js = joint_state_t()
    js.fault = [0] * 11 + [joint_state_t.FAULT_DISABLED]
    inp = build_tick_input(1.0, joint_state=Received(js, 1.0))
    assert inp.joint_age == np.inf
    js.fault = [joint_state_t.FAULT_OUT_OF_RANGE] + [0] * 11
    assert build_tick_input(1.2, joint_state=Received(js, 1.0)).joint_age == pytest.approx(0.2)


# ------------------------------------------------------------------ the un-killable tick

def test_a_tick_that_raises_damps_with_the_reason_and_recovers():
    robot = PerfectRobot()
    core = ExecutorCore()
    out, t = run(core, robot, 0.0, 3.0)
    out, t = run(core, robot, t, 2.0, teleop=(0.05, 0.0, 0.0), teleop_age=0.0)
    assert out.mode == M.MODE_WALK
    update = core.gait.update

    def broken(*a, **kw):
        raise ValueError("quaternion array([nan, nan, nan, nan]) cannot be normalised")
    core.gait.update = broken
    out = core.tick(robot.input(t, teleop=(0.05, 0.0, 0.0), teleop_age=0.0))
    assert out.mode == M.MODE_DAMP and out.command.mode == joint_command_t.MODE_DAMP
    assert "ValueError" in out.reason and "cannot be normalised" in out.reason and out.error == out.reason
    assert core.tick_errors == 1 and "cannot be normalised" in core.last_tick_error
    core.gait.update = update
    out = core.tick(robot.input(t + DT))
    assert out.mode == M.MODE_STAND and out.reason == "rising to the standing pose"
    out, t = run(core, robot, t + 2 * DT, 3.0)
    assert out.mode == M.MODE_STAND and core.reason == "standing"


# ------------------------------------------------------------------ PLAN

def test_a_good_plan_reaches_every_tick_as_a_library_and_a_bad_one_is_refused():
    from test_playback import standing_steps_library
    inputs = Inputs()
    assert inputs.tick_input(0.0).plan is None
    lib = standing_steps_library(n=4)
    lib.plan_id = 11
    assert inputs.receive("PLAN", lib.to_lcm(1), 0.1) is None
    got = inputs.tick_input(0.2).plan
    assert got is inputs.tick_input(0.3).plan               # the same object: no copy per tick
    assert got.plan_id == 11 and len(got) == 4
    np.testing.assert_array_equal(got.steps[2].q, lib.steps[2].q)
    np.testing.assert_allclose(got.goal, lib.goal)
    bad = lib.to_lcm(2)
    bad.plan_id = 12
    bad.steps[1].q[0][0] = math.nan
    why = inputs.receive("PLAN", bad, 0.4)
    assert why == "PLAN.steps[1].q[0][0] = nan is not finite"
    assert inputs.bad["PLAN"] == 1 and inputs.last_bad == why
    assert inputs.tick_input(0.5).plan.plan_id == 11        # the last good plan is kept


# ------------------------------------------------------------------ shell == harness

class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_the_shell_and_the_harness_build_the_same_input(lcm_url):
    """The harness's messages (driver JOINT_STATE, estimator BODY_POSE, TELEOP, an
    EXECUTOR_COMMAND and an ESTOP), published over LCM to the process shell at the same
    times, give the shell the TickInput the harness handed its core."""
    import lcm
    from executor.__main__ import Shell, parse_args
    from tools.harness import Harness

    h = Harness("flat")
    sent = []
    receive = h.inputs.receive

    def spy(channel, msg, t):
        sent.append((channel, msg, t))
        return receive(channel, msg, t)
    h.inputs.receive = spy
    tick_input = h.inputs.tick_input
    upto = []

    def spy_input(t):
        upto.append(len(sent))          # what had arrived when the harness built its input
        return tick_input(t)
    h.inputs.tick_input = spy_input
    for k in range(40):
        h.tick((0.0, 0.0, 0.0) if k < 20 else (0.05, 0.0, 0.1),
               estop=(True, "test stop") if k == 37 else None, request="stand" if k == 39 else None)
    assert {c for c, _, _ in sent} == {"JOINT_STATE", "BODY_POSE", "TELEOP", "ESTOP", "EXECUTOR_COMMAND"}
    want = h.last_input
    sent = sent[:upto[-1]]

    clock = FakeClock()
    shell = Shell(parse_args([]), clock=clock)
    pub = lcm.LCM(lcm_url)
    try:
        for n, (channel, msg, t) in enumerate(sent, 1):
            clock.t = t
            pub.publish(channel, msg.encode())
            deadline = time.monotonic() + 2.0
            while sum(shell.inputs.received.values()) < n and time.monotonic() < deadline:
                shell.bus.handle(0.1)
            assert sum(shell.inputs.received.values()) == n, "a message did not arrive"
        # The harness's last tick took one command from its queue: the shell has it queued
        # too, and its earlier ones were taken by earlier ticks there.
        got = shell.tick_input(want.t)
        assert_same_input(got, want)
        assert got.teleop == (0.05, 0.0, 0.1) and got.estop and got.estop_reason == "test stop"
        assert got.request == "stand" and np.isfinite(got.joint_age) and got.pose_valid
    finally:
        shell.bus.close()


def test_the_shell_step_damps_when_its_input_cannot_be_built(lcm_url):
    from executor.__main__ import Shell, parse_args
    shell = Shell(parse_args([]))
    try:
        def broken(t):
            raise ValueError("bad value")
        shell.inputs.tick_input = broken
        inp, out = shell.step(1.0)
        assert inp is None and out.mode == M.MODE_DAMP and out.command.mode == joint_command_t.MODE_DAMP
        assert out.error == "tick input failed: ValueError: bad value" and shell.core.tick_errors == 1
        shell.publish_status(out, inp)                    # the status goes out without an input
    finally:
        shell.bus.close()


# ------------------------------------------------------------------ the process

class StandingExecutor:
    """`python -m executor` on a private LCM port, fed a standing robot's JOINT_STATE and
    BODY_POSE at 100 Hz; EXECUTOR_STATUS and EXECUTOR_TICK recorded. A context manager: on
    exit the feeding stops and the process's output is in `out`."""

    def __init__(self, lcm_url):
        import os
        import subprocess
        import sys
        import threading
        from pathlib import Path

        from common.bus import Bus
        from lcmtypes import executor_tick_t
        env = dict(os.environ, LCM_DEFAULT_URL=lcm_url, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "executor", "--duration", "30"],
                                     cwd=Path(__file__).resolve().parents[1], env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.bus = Bus(lcm_url)
        self.status, self.ticks = [], []
        self.bus.subscribe("EXECUTOR_STATUS", executor_status_t, lambda m, ch: self.status.append(m))
        self.bus.subscribe("EXECUTOR_TICK", executor_tick_t, lambda m, ch: self.ticks.append(m))
        self.bus.start()
        self._stop = threading.Event()
        self._js, self._bp = state_messages(PerfectRobot())
        self._pub = threading.Thread(target=self._publish_state, daemon=True)
        self._pub.start()
        self.out = ""

    def _publish_state(self):
        while not self._stop.is_set():
            self.bus.publish("JOINT_STATE", self._js)
            self.bus.publish("BODY_POSE", self._bp)
            time.sleep(0.01)

    def wait_for(self, cond, seconds):
        """The newest EXECUTOR_STATUS once cond holds for it, or None after `seconds`."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if self.status and cond(self.status[-1]):
                return self.status[-1]
            time.sleep(0.05)
        return None

    def standing(self):
        st = self.wait_for(lambda m: m.reason == "standing", 20.0)
        assert st is not None, (self.status[-1].reason if self.status else "no EXECUTOR_STATUS", self.proc.poll())
        return st

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._pub.join(1.0)
        self.bus.close()
        if self.proc.poll() is None:
            self.proc.terminate()
        self.out = self.proc.communicate(timeout=10)[0]
        return False


def test_the_executor_process_survives_bad_teleop_while_standing(lcm_url):
    """TELEOP vx = inf is refused and counted in EXECUTOR_STATUS, and the process stands on."""
    with StandingExecutor(lcm_url) as ex:
        ex.standing()
        for _ in range(5):
            ex.bus.publish("TELEOP", teleop(math.inf))
            time.sleep(0.02)
        st = ex.wait_for(lambda m: m.bad_teleop >= 5, 3.0)
        assert st is not None and st.last_bad_message == "TELEOP.vx = inf is not finite"
        assert st.bad_messages == st.bad_teleop and st.tick_errors == 0
        time.sleep(0.3)
        assert ex.proc.poll() is None
        last = ex.status[-1]
        assert last.mode == M.MODE_STAND and last.joints_fresh and last.pose_fresh
    assert "TELEOP refused: TELEOP.vx = inf is not finite" in ex.out
    assert ex.out.count("TELEOP refused") == 1                 # logged once, rate-limited


def test_the_executor_process_plays_a_plan_on_command(lcm_url):
    """The process subscribes PLAN: a plan published by hand is held (its id in
    EXECUTOR_STATUS.plan_id) and `EXECUTOR_COMMAND play` enters playback, whose plan id and
    step go out in EXECUTOR_TICK."""
    from test_playback import standing_steps_library
    with StandingExecutor(lcm_url) as ex:
        st = ex.standing()
        assert st.plan_id == 0
        lib = standing_steps_library(n=6, goal=False)
        lib.plan_id = 77
        ex.bus.publish("PLAN", lib.to_lcm(1))
        st = ex.wait_for(lambda m: m.plan_id == 77, 3.0)
        assert st is not None and st.mode == M.MODE_STAND      # held, not walked without `play`
        cmd = executor_command_t()
        cmd.utime, cmd.command = 2, "play"
        ex.bus.publish("EXECUTOR_COMMAND", cmd)
        st = ex.wait_for(lambda m: m.mode == M.MODE_PLAYBACK, 3.0)
        assert st is not None, ex.status[-1].reason
        assert st.plan_id == 77 and st.bad_messages == 0 and st.tick_errors == 0
        time.sleep(0.2)
        assert any(t.plan_id == 77 and t.plan_step >= 0 for t in ex.ticks)


def test_a_plan_sent_again_is_not_taken_again():
    """The planner sends a PLAN again until EXECUTOR_STATUS reports its id: a copy of the plan
    held keeps the one held (playback's progress through it is not reset); a new id replaces it."""
    from common.library import Library
    from common.terrain import load_terrain
    from executor.inputs import Inputs
    from planner.synthetic import standing_step
    step = standing_step(load_terrain("flat"), 0.3, 0.3, 0.0)
    inputs = Inputs()
    assert inputs.receive("PLAN", Library([step], plan_id=5).to_lcm(), 0.0) is None
    held = inputs.plan
    assert held is not None and held.plan_id == 5
    inputs.receive("PLAN", Library([step], plan_id=5).to_lcm(), 0.5)
    assert inputs.plan is held
    inputs.receive("PLAN", Library([step, step], plan_id=6).to_lcm(), 1.0)
    assert inputs.plan is not held and inputs.plan.plan_id == 6 and len(inputs.plan) == 2
