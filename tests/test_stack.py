"""The real process stack (config/sim.toml) in real time on the simulator, as a user runs it.

sim_bridge, robot_driver, mocap_bridge, executor and the recorder are started by the
launcher with their own LCM, CAN and MAVLink ports; a teleop script drives; everything is
checked from the LCM log, which must replay with lcm-logplayer.
"""

import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from common.bus import Bus
from common.terrain import load_terrain
from lcmtypes import executor_status_t
from tools.runlog import read_log, summarise
from tools.stack import Stack, send_estop
from tools.teleop import parse_script

pytestmark = pytest.mark.slow

FLAT = "flat,flat,flat,flat"
ROUGH_PROJECT = "flat,logs1,steps1,rocks1"


def walk_script(seconds, vx=0.06):
    return parse_script(f"0 {vx} 0 0\n{seconds} 0 0 0\n{seconds + 1} 0 0 0\n")


def modes_in(events):
    return [m.mode_name for _, m in events.get("EXECUTOR_STATUS", [])]


@pytest.mark.parametrize("course", [FLAT, "rough"])
def test_scripted_teleop_walks_1_2_m_without_falling(tmp_path, course, request):
    terrain_dir = None
    if course == "rough":
        shared = request.getfixturevalue("maybe_shared_terrain")
        course = "flat,real:B,real:C" if shared else ROUGH_PROJECT
        terrain_dir = str(shared) if shared else None
    stack = Stack(course, tmp_path / "run.lcmlog", terrain_dir=terrain_dir)
    run = stack.run(walk_script(40.0))
    assert run.stood_after is not None, run.output[-3000:]
    assert run.exit_code == 0, run.output[-3000:]
    ev = read_log(run.log)
    hm = load_terrain(course, terrain_dir)
    s = summarise(ev, hm)
    assert not s.fell, (s.max_tilt, s.min_height, run.output[-2000:])
    assert s.max_tilt < 0.5 and s.min_height > 0.06
    assert s.distance >= 1.2, (s.distance, s.speed, s.modes)
    # Timing is reported by the executor (the figures themselves are the benchmark's).
    t = s.timing
    assert t["ticks"] > 3000
    assert t["late_ticks"] < 0.1 * t["ticks"], t
    assert t["period_mean_ms"] == pytest.approx(10.0, abs=0.5), t
    print(f"\n{course}: {s.distance:.2f} m at {100 * s.speed:.2f} cm/s; timing {t}")


def test_stale_pose_holds_then_damps_and_estop_stops(tmp_path):
    stack = Stack(FLAT, tmp_path / "faults.lcmlog")

    def stop_mocap(st, bus):
        st.signal("mocap", signal.SIGSTOP)

    def resume_mocap(st, bus):
        st.signal("mocap", signal.SIGCONT)

    events = [(4.0, stop_mocap), (6.0, resume_mocap), (12.0, send_estop)]
    run = stack.run(walk_script(15.0), events=events)
    assert run.stood_after is not None, run.output[-3000:]
    ev = read_log(run.log)
    status = ev["EXECUTOR_STATUS"]
    t_walk = next(t for t, m in status if m.mode_name == "walk")
    seq = [(round((t - t_walk) * 1e-6, 2), m.mode_name) for t, m in status]
    after_stop = [name for dt, name in seq if 4.0 < dt < 6.0]
    # Hold first, then damp, while BODY_POSE is missing.
    assert "hold" in after_stop and "damp" in after_stop, seq
    assert after_stop.index("hold") < after_stop.index("damp"), seq
    # Then it stands up and walks again, and the e-stop latches to the end.
    assert any(name in ("stand", "walk") for dt, name in seq if 6.5 < dt < 12.0), seq
    tail = [name for dt, name in seq if dt > 12.5]
    assert tail and all(name == "estop" for name in tail), seq
    cmds = [(t, m) for t, m in ev["JOINT_COMMAND"] if (t - t_walk) * 1e-6 > 12.5]
    assert cmds and all(m.mode == 2 and max(m.kp) == 0 for _, m in cmds)
    # The driver's frames followed: damping on the bus (its status says so).
    drv = [m for t, m in ev["DRIVER_STATUS"] if (t - t_walk) * 1e-6 > 13.0]
    assert drv and all(m.mode == 2 for m in drv)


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
    from tools.record import logger_executable
    player = str(logger_executable()).replace("lcm-logger", "lcm-logplayer")
    proc = subprocess.run([player, "--speed=4", f"--lcm-url={lcm_url}", str(run.log)],
                          capture_output=True, text=True, timeout=60)
    time.sleep(0.5)
    bus.close()
    assert proc.returncode == 0, proc.stderr
    assert len(got) >= 0.9 * n_status, (len(got), n_status)
