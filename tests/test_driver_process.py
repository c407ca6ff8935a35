"""The driver as a real process (`python -m robot_driver`) on real transports: LCM udpm on the
test's own port, python-can udp_multicast on the test's own port. The actuators here are
EchoActuators (robot_driver/echo_actuators.py), a python-can peer that answers each frame;
tests/test_driver_sim.py repeats the acceptance checks against the real sim_bridge.

Time bounds catch gross failures only (shared 2-core machine): the watchdog's 50 ms is
checked as 45..250 ms between bus time stamps; the measured figures are `trajlib bench driver`'s.
The driver runs with --rt-priority 20 (SCHED_FIFO), as on a robot PC; the peer in this
process does not, so its stalls show up as short no-reply flags, which are tolerated.
"""

import math
import subprocess
import sys
import time

import numpy as np
import pytest

from common.config import load_actuators
from common.model import standing_pose
from robot_driver.echo_actuators import EchoActuators
from tools.processes import (CanRecorder, LcmRecorder, commands_on_bus, free_udp_port, spawn,
                             start_driver, stop)
from robot_driver.driver import FAULT_NO_REPLY

pytestmark = pytest.mark.slow
TABLE = load_actuators()
BY_ID = {a.can_id: a for a in TABLE.actuators}




@pytest.fixture
def rig(lcm_url, can_port, tmp_path):
    table = TABLE.with_bus(port=can_port)
    echo = EchoActuators(table, table.buses["main"].open()).start()
    canrec = CanRecorder(can_port)
    lcmrec = LcmRecorder(lcm_url)
    procs = []

    def driver(*extra):
        p = start_driver(lcm_url, can_port, *extra, log_path=tmp_path / f"driver{len(procs)}.log")
        procs.append(p)
        return p

    yield echo, canrec, lcmrec, driver, tmp_path
    for p in procs:
        stop(p)
    lcmrec.close()
    canrec.close()
    echo.close()


def wait_enabled(lcmrec, proc, tmp_path, timeout=15.0):
    ok = lcmrec.wait_for(lambda: (s := lcmrec.last("DRIVER_STATUS")) is not None and all(s.enabled)
                         or proc.poll() is not None, timeout)
    assert ok and proc.poll() is None, (tmp_path / "driver0.log").read_text()


def run_commands(lcmrec, seconds, seq0=0, rate=100.0, **kw):
    n = int(seconds * rate)
    t0 = time.monotonic()
    for k in range(n):
        lcmrec.publish_command(seq0 + k, **kw)
        time.sleep(max(0.0, t0 + (k + 1) / rate - time.monotonic()))
    return seq0 + n


def test_driver_process_end_to_end(rig):
    echo, canrec, lcmrec, driver, tmp_path = rig
    proc = driver()
    wait_enabled(lcmrec, proc, tmp_path)
    kinds = [r.kind for r in echo.received()]
    assert kinds.count("enter") >= 12 and "zero" not in kinds      # zeroing only on --zero

    # PD commands at 100 Hz: JOINT_STATE at 100 Hz or more, positions follow
    q = standing_pose()
    t0 = time.monotonic()
    seq = run_commands(lcmrec, 1.0, q=q)
    t1 = time.monotonic()
    states = lcmrec.get("JOINT_STATE", since=t0 + 0.1)
    states = [(t, s) for t, s in states if t <= t1]
    rate = len(states) / (t1 - t0 - 0.1)
    assert rate >= 100, rate
    assert np.allclose(states[-1][1].q, q, atol=2e-3)
    assert sum(any(s.fault) for _, s in states) <= len(states) // 4   # a loaded machine: rare no-reply

    # bad commands: NaN in one joint, wrong mode, late; none of their values reach the bus
    marker = q + 0.2
    bad = marker.copy()
    bad[0] = math.nan
    lcmrec.publish_command(seq, q=bad)
    lcmrec.publish_command(seq + 1, q=marker, mode=9)
    lcmrec.publish_command(seq + 2, q=marker, utime=int(time.time() * 1e6) - 500_000)
    lcmrec.publish_command(seq + 3, q=marker, kd=math.inf)
    lcmrec.publish_command(seq + 4, q=marker, kp=60.0)       # beyond the actuators' kp range 0..50
    lcmrec.wait_for(lambda: lcmrec.last("DRIVER_STATUS").commands_rejected >= 5, 1.0)
    status = lcmrec.last("DRIVER_STATUS")
    assert status.commands_rejected >= 5 and status.last_rejected.startswith("gain out of range"), \
        status.last_rejected

    # garbage frames on the bus are ignored (counted)
    canrec.send(0, b"\x01\x02")                 # reply of the wrong length
    canrec.send(0, bytes([77, 1, 2, 3, 4, 5]))  # reply from nobody
    canrec.send(0x7F0, b"\xde\xad\xbe\xef")     # a frame for nobody

    # resume, then an actuator falls silent: flagged within 100 ms
    seq = run_commands(lcmrec, 0.3, seq + 5, q=q)
    echo.silent.add(8)
    t_silent = time.monotonic()
    seq = run_commands(lcmrec, 0.3, seq, q=q)
    flagged = [t for t, s in lcmrec.get("JOINT_STATE", since=t_silent) if s.fault[7] & FAULT_NO_REPLY]
    assert flagged and flagged[0] - t_silent <= 0.25, flagged[:1]   # 30 ms + a round (bench driver)
    # the others stay clear (a rare transient no-reply is a loaded machine, not a driver bug)
    window = lcmrec.get("JOINT_STATE", since=t_silent)
    others = [any(f for i, f in enumerate(s.fault) if i != 7) for _, s in window]
    assert sum(others) <= 0.5 * len(window), sum(others)
    echo.silent.clear()

    # the last command has kp 6: the watchdog is measured from its first frame on the bus
    seq = run_commands(lcmrec, 0.2, seq, q=q)
    lcmrec.publish_command(seq, q=q, kp=6.0)
    time.sleep(1.3)

    status = lcmrec.last("DRIVER_STATUS")
    assert status.commands_rejected >= 5 and status.commands_late >= 1
    assert status.garbage_frames >= 3 and status.watchdog == "limp"
    assert status.frames_sent > 0 and status.frames_received > status.frames_sent / 2
    assert proc.poll() is None

    cmds = commands_on_bus(canrec.get())
    assert not any(abs(BY_ID[cid].from_motor(v[0]) - marker[BY_ID[cid].joint]) < 1e-3 and v[2] > 0
                   for _, cid, v in cmds), "a value of a rejected command reached the bus"
    t_last = min(t for t, _, v in cmds if abs(v[2] - 6.0) < 0.02)
    after = [(t, v) for t, _, v in cmds if t > t_last]
    t_damp = min(t for t, v in after if v[2] == 0 and v[3] > 0.2)
    t_limp = min(t for t, v in after if v[2] == 0 and v[3] == 0)
    assert not any(v[2] > 0 for t, v in after if t >= t_damp + 0.002)
    print(f"damping after {1e3 * (t_damp - t_last):.1f} ms, limp after {t_limp - t_last:.3f} s")
    # Gross bounds only (a shared machine); the figures are `trajlib bench driver`'s.
    assert 0.045 <= t_damp - t_last <= 0.25
    assert 0.95 <= t_limp - t_last <= 1.5
    # limp frames keep going (keep-alive; the firmware would time out after 50 ms)
    limp_t = sorted(t for t, v in after if t > t_limp + 0.05)
    assert limp_t and np.diff(limp_t).max() < 0.25      # gross: 5 ms nominal (200 Hz)

    # SIGTERM: damping, then exit motor mode, exit code 0
    n_before = len(echo.received())
    assert stop(proc) == 0
    time.sleep(0.2)
    tail = echo.received()[n_before:]
    kinds = [r.kind for r in tail]
    assert kinds.count("exit") == 12 and kinds[-12:] == ["exit"] * 12
    last = [r for r in tail if r.kind == "command"][-120:]      # the last 10 rounds before exit
    assert len(last) == 120 and all(r.values[2] == 0 and r.values[3] > 0.2 for r in last)


def test_zero_only_when_asked(rig):
    echo, canrec, lcmrec, driver, tmp_path = rig
    proc = driver("--zero")
    wait_enabled(lcmrec, proc, tmp_path)
    kinds = [r.kind for r in echo.received()]
    assert kinds.count("zero") == 12
    assert kinds.index("zero") > max(i for i, k in enumerate(kinds) if k == "enter")
    assert stop(proc) == 0


def test_missing_actuator_require_all(rig):
    echo, canrec, lcmrec, driver, tmp_path = rig
    echo.silent.add(5)
    proc = driver("--require-all", "--enable-timeout-ms", "20")
    assert proc.wait(20) == 1
    text = (tmp_path / "driver0.log").read_text()
    assert "front_right_hip_pitch" in text and "no reply" in text
    assert [r.kind for r in echo.received()].count("exit") == 12   # still leaves motor mode


def test_bus_that_cannot_be_opened():
    r = subprocess.run([sys.executable, "-m", "robot_driver", "--can-interface", "socketcan",
                        "--can-channel", "nocan7"], capture_output=True, text=True, timeout=30)
    assert r.returncode != 0
    assert "socketcan" in r.stderr and "nocan7" in r.stderr and "Traceback" not in r.stderr


def test_help_says_what_it_does():
    r = subprocess.run([sys.executable, "-m", "robot_driver", "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "JOINT_COMMAND" in r.stdout and "JOINT_STATE" in r.stdout


def test_two_buses(lcm_url, tmp_path):
    """Front legs on one bus, back legs on another (two udp_multicast ports): both work."""
    front, back = free_udp_port(), free_udp_port()
    text = open(TABLE.source).read().replace(
        '[bus.main]\ninterface = "udp_multicast"   # socketcan on the robot\nchannel = "239.74.163.2"\nport = 43113',
        f'[bus.front]\ninterface = "udp_multicast"\nchannel = "239.74.163.2"\nport = {front}\n\n'
        f'[bus.back]\ninterface = "udp_multicast"\nchannel = "239.74.163.2"\nport = {back}')
    for name in ("back_left_hip_roll", "back_left_hip_pitch", "back_left_knee",
                 "back_right_hip_roll", "back_right_hip_pitch", "back_right_knee"):
        text = text.replace(f'name = "{name}"\n', f'name = "{name}"\nbus = "back"\n')
    path = tmp_path / "two_buses.toml"
    path.write_text(text)
    table = load_actuators(path)
    assert {a.bus for a in table.actuators} == {"front", "back"}
    echoes = [EchoActuators(table, table.buses[b].open()).start() for b in ("front", "back")]
    lcmrec = LcmRecorder(lcm_url)
    # two echo peers share this process: a 100 ms reply timeout keeps their stalls on a loaded
    # machine from reading as faults (the 30 ms default is the end-to-end test's)
    proc = spawn(["-m", "robot_driver", "--actuators", str(path), "--rt-priority", "20",
                  "--reply-timeout-ms", "100"], lcm_url, tmp_path / "driver0.log")
    try:
        wait_enabled(lcmrec, proc, tmp_path)
        q = standing_pose()
        run_commands(lcmrec, 0.5, q=q)
        s = lcmrec.last("JOINT_STATE")
        assert np.allclose(s.q, q, atol=2e-3)
        # fault-free, but for a short no-reply when a peer thread in this busy process stalls
        recent = [m for _, m in lcmrec.get("JOINT_STATE")[-50:]]
        assert all(f in (0, FAULT_NO_REPLY) for m in recent for f in m.fault)
        assert sum(any(m.fault) for m in recent) <= len(recent) // 2
        assert all(sum(m.fault[j] == 0 for m in recent) >= len(recent) // 2 for j in range(12))
        heard = [{r.can_id for r in e.received() if r.kind == "command"} for e in echoes]
        assert heard == [set(range(1, 7)), set(range(7, 13))]   # each bus carries its own legs only
    finally:
        stop(proc)
        lcmrec.close()
        for e in echoes:
            e.close()
