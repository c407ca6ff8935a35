"""The real process stack (config/sim.toml) in real time on the simulator, as a user runs it.

sim_bridge, robot_driver, mocap_bridge, executor and the recorder are started by the
launcher with their own LCM, CAN and MAVLink ports; a teleop script drives; everything is
checked from the LCM log, which must replay with lcm-logplayer.
"""

import signal
import subprocess
import time

import pytest

from common.bus import Bus
from common.terrain import load_terrain
from lcmtypes import executor_status_t
from tools.runlog import read_log, summarise
from tools.stack import Stack, send_estop
from tools.teleop import parse_script

pytestmark = pytest.mark.slow

FLAT = "flat,flat,flat,flat"


def walk_script(seconds, vx=0.06):
    return parse_script(f"0 {vx} 0 0\n{seconds} 0 0 0\n{seconds + 1} 0 0 0\n")


def modes_in(events):
    return [m.mode_name for _, m in events.get("EXECUTOR_STATUS", [])]


def walked_before_estop(ev) -> tuple[float, float | None]:
    """(m along x the body walked from the start of walking to the first e-stop, or to the
    end of the run; how far into the walk that e-stop came, s, or None)."""
    status = ev["EXECUTOR_STATUS"]
    t_walk = next(t for t, m in status if m.mode_name == "walk")
    t_stop = next((t for t, m in status if t > t_walk and m.mode_name == "estop"), None)
    xs = [m.pos[0] for t, m in ev["SIM_STATE"] if t >= t_walk and (t_stop is None or t <= t_stop)]
    return xs[-1] - xs[0], None if t_stop is None else (t_stop - t_walk) * 1e-6


def check_walk(tmp_path, course, terrain_dir=None, seconds=55.0, fall_after=None):
    """Scripted teleop forward in the real-time stack: 1.2 m without falling, timing reported.
    fall_after=D: an e-stop (the tilt limit catching a fall) after D m is reported, not a
    failure (the rough boards: issue 6's bar is 1.2 m without falling; the crawl's falls
    further on are issue 16's, counted in docs/results.md)."""
    stack = Stack(course, tmp_path / "run.lcmlog", terrain_dir=terrain_dir)
    run = stack.run(walk_script(seconds))         # about 1.8 m at the crawl's 3.2 cm/s
    assert run.stood_after is not None, run.output[-3000:]
    assert run.exit_code == 0, run.output[-3000:]
    ev = read_log(run.log)
    s = summarise(ev, load_terrain(course, terrain_dir))
    before, t_estop = walked_before_estop(ev)
    if fall_after is not None and t_estop is not None and before >= fall_after:
        print(f"\n{course}: e-stop after {before:.2f} m ({t_estop:.1f} s into the walk): {s.transitions[-1]}")
    else:
        # The mode changes and their reasons (an e-stop says why) come first in every message.
        assert "estop" not in s.modes, (before, s.transitions, run.output[-3000:])
        assert s.max_tilt < 0.5, (s.transitions, s.max_tilt, run.output[-2000:])
        if fall_after is None:
            # Flat only: on rough boards the height over the map under the body's centre
            # also drops where a rock passes beneath it (a fresh-clone run under 6 cm: 1.75 m,
            # no tilt beyond the limit, standing at the end).
            assert not s.fell and s.min_height > 0.06, (s.transitions, s.max_tilt, s.min_height)
    assert before >= 1.2, (before, s.distance, s.speed, s.transitions)
    # Timing is reported by the executor; only a gross failure is a test failure here (a
    # loop that stalled or ran at the wrong rate): the figures are `trajlib bench walk --stack`'s.
    t = s.timing
    assert t["ticks"] > 3000, t
    assert t["period_mean_ms"] == pytest.approx(10.0, abs=3.0), t
    print(f"\n{course}: {s.distance:.2f} m at {100 * s.speed:.2f} cm/s; timing {t}")


def test_scripted_teleop_walks_1_2_m_without_falling(tmp_path):
    check_walk(tmp_path, FLAT)


def test_scripted_teleop_crosses_rough_boards(tmp_path, maybe_shared_terrain):
    # Boards B and C of the real LittleDog terrain when they are here (a flat board after
    # them: the stack does not stop at the end of the map), the project's own rocks and logs
    # otherwise. 1.2 m from the start is well onto the second rough board.
    course = "flat,real:B,real:C,flat" if maybe_shared_terrain else "flat,rocks1,logs1,steps1"
    check_walk(tmp_path, course, maybe_shared_terrain, fall_after=1.2)


def mode_sequence(ev):
    status = ev["EXECUTOR_STATUS"]
    t_walk = next(t for t, m in status if m.mode_name == "walk")
    return t_walk, [(round((t - t_walk) * 1e-6, 2), m.mode_name) for t, m in status]


def test_stale_pose_mid_walk_holds_then_damps(tmp_path):
    stack = Stack(FLAT, tmp_path / "stale.lcmlog")

    def stop_mocap(st, bus):
        st.signal("mocap", signal.SIGSTOP)       # BODY_POSE stops: the process is frozen

    def resume_mocap(st, bus):
        st.signal("mocap", signal.SIGCONT)

    run = stack.run(walk_script(8.0), events=[(4.0, stop_mocap), (6.0, resume_mocap)])
    assert run.stood_after is not None, run.output[-3000:]
    ev = read_log(run.log)
    t_walk, seq = mode_sequence(ev)
    assert any(name == "walk" for dt, name in seq if 1.0 < dt < 4.0), seq
    after_stop = [name for dt, name in seq if 4.0 < dt < 6.0]
    assert "hold" in after_stop and "damp" in after_stop, seq
    assert after_stop.index("hold") < after_stop.index("damp"), seq
    # Hold keeps PD set-points; damp is kp 0, kd > 0.
    cmds = [(round((t - t_walk) * 1e-6, 2), m) for t, m in ev["JOINT_COMMAND"]]
    t_damp = next(dt for dt, name in seq if dt > 4.0 and name == "damp")
    damp_cmds = [m for dt, m in cmds if t_damp + 0.1 < dt < 5.9]
    assert damp_cmds and all(m.mode == 2 and max(m.kp) == 0 and min(m.kd) > 0 for m in damp_cmds)
    # From the first frame the executor missed to damping: about the configured 50 + 300 ms;
    # the bounds allow for a busy machine and catch only a hold that never ends or is skipped.
    t_hold = next(dt for dt, name in seq if dt > 4.0 and name == "hold")
    assert t_hold - 4.0 < 1.0 and 0.2 < t_damp - t_hold < 1.2, (t_hold, t_damp)


def test_estop_mid_walk_stops_the_robot(tmp_path):
    stack = Stack(FLAT, tmp_path / "estop.lcmlog")
    run = stack.run(walk_script(8.0), events=[(4.0, send_estop)])
    assert run.stood_after is not None, run.output[-3000:]
    ev = read_log(run.log)
    t_walk, seq = mode_sequence(ev)
    assert any(name == "walk" for dt, name in seq if 1.0 < dt < 4.0), seq
    tail = [name for dt, name in seq if dt > 4.3]
    assert tail and all(name == "estop" for name in tail), seq
    reasons = {m.reason for t, m in ev["EXECUTOR_STATUS"] if m.mode_name == "estop"}
    assert "test e-stop" in reasons
    cmds = [m for t, m in ev["JOINT_COMMAND"] if (t - t_walk) * 1e-6 > 4.3]
    assert cmds and all(m.mode == 2 and max(m.kp) == 0 for m in cmds)
    # The driver heard the ESTOP too: damping frames whatever arrives, and after a second
    # without a command it accepts, its watchdog lets the robot go limp; never PD again.
    t_estop = (ev["ESTOP"][0][0] - t_walk) * 1e-6
    drv = [((t - t_walk) * 1e-6, m) for t, m in ev["DRIVER_STATUS"] if (t - t_walk) * 1e-6 > t_estop + 0.15]
    assert drv and all(m.mode in (0, 2) for _, m in drv)
    assert [m.mode for dt, m in drv if dt < t_estop + 0.8] and \
        all(m.mode == 2 for dt, m in drv if dt < t_estop + 0.8)


def test_log_replays_with_lcm_logplayer(tmp_path, lcm_url):
    # A short run makes a log; lcm-logplayer plays it onto another LCM URL where we listen.
    stack = Stack(FLAT, tmp_path / "short.lcmlog")
    run = stack.run(walk_script(2.0))
    recorded = read_log(run.log)
    n_status = len(recorded.get("EXECUTOR_STATUS", []))
    assert n_status > 20
    bus = Bus(lcm_url)
    got = []
    bus.subscribe("EXECUTOR_STATUS", executor_status_t, lambda m, ch: got.append(m))
    bus.start()
    from tools.record import lcm_tool
    player = lcm_tool("lcm-logplayer")
    proc = subprocess.run([player, "--speed=4", f"--lcm-url={lcm_url}", str(run.log)],
                          capture_output=True, text=True, timeout=60)
    time.sleep(0.5)
    bus.close()
    assert proc.returncode == 0, proc.stderr
    assert len(got) >= 0.9 * n_status, (len(got), n_status)
