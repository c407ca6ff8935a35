"""Fuzzing every decoder (issue 17, point 2): the receiver never raises, counts the bad input
and never acts on it; the process answers afterwards and its status message has the count.

First the cores with hypothesis (driver commands and CAN replies, the simulator's actuator
firmware, the executor's input path and tick, the MAVLink source), LCM through the real
common.bus.Bus, and corrupt files; then each process fed garbage on its real transports.
The payload generators are benchmarks/bench_fuzz.py's (`trajlib bench fuzz` runs more).
"""

import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.bench_fuzz import (DriverReceiver, MavlinkReceiver, SimReceiver, bad_values,
                                   good_messages, lcm_payloads, mavlink_payloads)
from common import mit_protocol as mp
from common.bus import Bus, Latest, free_udp_port, now_utime
from common.config import CONFIG_DIR, load_actuators
from common.errors import TrajlibError
from executor.core import ExecutorCore
from executor.inputs import Inputs
from lcmtypes import (body_pose_t, estop_t, executor_command_t, executor_status_t, joint_command_t,
                      joint_state_t, library_t, mocap_status_t, teleop_t)
from robot_driver.echo_actuators import EchoActuators
from tools.processes import CanRecorder, LcmRecorder, start_driver, start_sim, stop

REPO = Path(__file__).resolve().parents[1]
TABLE = load_actuators()
EXECUTOR_TYPES = {"JOINT_STATE": joint_state_t, "BODY_POSE": body_pose_t, "TELEOP": teleop_t,
                  "ESTOP": estop_t, "EXECUTOR_COMMAND": executor_command_t, "PLAN": library_t}
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e300, -1e300, 0.0]))
ints64 = st.integers(-(2**63), 2**63 - 1)


def garbage_corpus(channel, n=60, seed=0):
    good = good_messages()[channel]
    rng = np.random.default_rng(seed)
    return [d for _, d in lcm_payloads(good.encode(), rng, n)] + [m.encode() for _, m in bad_values(good)]


# ---- LCM through the real Bus: undecodable payloads counted, never delivered ------------

def test_bus_counts_undecodable_payloads_and_delivers_only_messages(lcm_url):
    bus = Bus(lcm_url)
    sender = Bus(lcm_url)
    got = {}
    for ch, t in {**EXECUTOR_TYPES, "JOINT_COMMAND": joint_command_t}.items():
        bus.subscribe(ch, t, lambda m, c: got.__setitem__(c, got.get(c, 0) + 1))
    expected_bad = {}
    for ch, t in {**EXECUTOR_TYPES, "JOINT_COMMAND": joint_command_t}.items():
        corpus = garbage_corpus(ch, n=40)
        for data in corpus:
            try:
                t.decode(data)
            except Exception:
                expected_bad[ch] = expected_bad.get(ch, 0) + 1
            sender.lc.publish(ch, data)
            bus.handle(0.5)
        bus.drain()
        assert bus.decode_errors[ch] == expected_bad[ch] > 0, ch
        assert got.get(ch, 0) == len(corpus) - expected_bad[ch], ch


# ---- the driver core ---------------------------------------------------------------------

@FUZZ
@given(mode=st.integers(-200, 200), utime=ints64, seq=ints64,
       arrays=st.lists(st.lists(floats, min_size=12, max_size=12), min_size=5, max_size=5))
def test_driver_command_never_raises_and_bad_ones_are_counted(mode, utime, seq, arrays):
    r = DriverReceiver()
    c = joint_command_t()
    c.utime, c.seq, c.mode = utime, seq, mode
    c.q_des, c.qd_des, c.kp, c.kd, c.tau_ff = arrays
    try:
        data = c.encode()
    except Exception:        # an int8 mode out of range cannot be sent
        return
    outcome = r.command(data)
    d = r.d.c
    assert d.commands_received == 1 and d.commands_rejected == (outcome == "refused")
    if outcome == "accepted":
        assert all(np.isfinite(a).all() for a in arrays) and 0 <= mode <= 2


@FUZZ
@given(arb=st.integers(0, 0x7FF), data=st.binary(max_size=8), error=st.booleans(),
       remote=st.booleans(), extended=st.booleans())
def test_driver_can_receive_never_raises_and_counts_garbage(arb, data, error, remote, extended):
    r = DriverReceiver()
    c = r.d.c
    before = (c.garbage_frames, c.can_errors, c.own_frames, r.d.q.copy())
    r.d.on_frame("main", arb, data, 2.0, is_error=error, is_remote=remote, is_extended=extended)
    is_reply = (not (error or remote or extended) and arb == mp.HOST_ID and len(data) == mp.REPLY_LEN
                and ("main", data[0]) in r.d.index)
    counted = (c.garbage_frames, c.can_errors, c.own_frames) != before[:3]
    assert is_reply != counted
    if not is_reply:
        assert np.array_equal(r.d.q, before[3])       # never acted on


@FUZZ
@given(arb=st.integers(0, 0x7FF), data=st.binary(max_size=8), remote=st.booleans(), extended=st.booleans())
def test_sim_actuator_firmware_never_raises_on_any_frame(arb, data, remote, extended):
    r = SimReceiver()
    r.bank.handle_frame("main", arb, data, 1.0, r.q, r.q, is_extended=extended, is_remote=remote)
    assert sum(r.bank.counters.values()) >= 2 or r.bank.counters["frames"] == 1


# ---- the executor's input path and tick -------------------------------------------------

def standing_core():
    from tests.test_executor_core import PerfectRobot, run
    core, robot = ExecutorCore(), PerfectRobot()
    run(core, robot, 0.0, 2.0)
    return core, robot


CORE = None


def message_strategy():
    def build(channel, utime, fl, i32, text, flag):
        m = EXECUTOR_TYPES[channel]()
        m.utime = utime
        if channel == "JOINT_STATE":
            m.q, m.qd, m.tau, m.fault = fl[:12], fl[12:24], fl[24:36], [i32] * 12
        elif channel == "BODY_POSE":
            m.frame_utime, m.pos, m.quat, m.vel, m.omega = utime, fl[:3], fl[3:7], fl[7:10], fl[10:13]
            m.valid, m.age_frames = flag, i32
        elif channel == "TELEOP":
            m.vx, m.vy, m.yaw_rate = fl[:3]
        elif channel == "ESTOP":
            m.stop, m.reason = flag, text
        else:
            m.command = text
        return channel, m
    return st.builds(build, st.sampled_from(sorted(set(EXECUTOR_TYPES) - {"PLAN"})), st.integers(-(2**62), 2**62),
                     st.lists(floats, min_size=36, max_size=36), st.integers(-(2**31), 2**31 - 1),
                     st.one_of(st.text(max_size=30), st.sampled_from(["stand", "walk", "limp", "reset"])),
                     st.booleans())


@FUZZ
@given(msgs=st.lists(message_strategy(), min_size=1, max_size=5))
def test_executor_input_and_tick_never_raise_and_commands_stay_finite(msgs):
    global CORE
    if CORE is None:
        CORE = standing_core()
    core, robot = CORE
    inputs = Inputs()
    t = 100.0
    for channel, m in msgs:
        why = inputs.receive(channel, EXECUTOR_TYPES[channel].decode(m.encode()), t)
        assert (why is None) or inputs.bad[channel] >= 1
    out = core.tick(inputs.tick_input(t))
    c = out.command
    for a in (c.q_des, c.qd_des, c.kp, c.kd, c.tau_ff):
        assert np.isfinite(a).all()
    core.tick(robot.input(t + 0.01))       # and the next good tick goes on


# ---- the MAVLink source ----------------------------------------------------------------

@FUZZ
@given(data=st.binary(max_size=400))
def test_mavlink_random_bytes_never_raise(data):
    r = MavlinkReceiver()
    assert r.datagram(data) in ("refused", "empty", "accepted")


def test_mavlink_other_system_and_mutated_packets_are_counted_not_used():
    r = MavlinkReceiver(system_id=1)
    rng = np.random.default_rng(3)
    payloads = mavlink_payloads(rng, 400)
    outcomes = [r.datagram(p) for p in payloads]
    s = r.src.stats
    assert s.ignored >= 100 and s.malformed >= 100
    assert all(o != "accepted" for o in outcomes[0::4])    # the other system's packets


# ---- corrupt files -----------------------------------------------------------------------

def corruptions(data: bytes, rng, n=25):
    out = [b"", data[:len(data) // 2], data[:-1], rng.bytes(len(data))]
    for _ in range(n):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 6))):
            b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
        out.append(bytes(b))
    return out


def loads_or_clear_error(load, path, data):
    path.write_bytes(data)
    try:
        load(path)
    except TrajlibError as e:
        assert str(e), "an error without a message"


@pytest.mark.parametrize("name,load", [
    ("actuators.toml", lambda p: load_actuators(p)),
    ("sim.toml", lambda p: __import__("tools.launch", fromlist=["x"]).load_launch_file(p)),
    ("mocap_sim.toml", lambda p: __import__("mocap_bridge.config", fromlist=["x"]).load_config(p)),
    ("sim_bridge.toml", lambda p: __import__("sim_bridge.config", fromlist=["x"]).load_sim_config(p)),
])
def test_corrupt_config_files_load_or_fail_with_a_clear_error(tmp_path, name, load):
    rng = np.random.default_rng(len(name))
    data = (CONFIG_DIR / name).read_bytes()
    for k, bad in enumerate(corruptions(data, rng)):
        loads_or_clear_error(load, tmp_path / f"{k}_{name}", bad)


def test_corrupt_library_files_fail_with_a_clear_error(tmp_path):
    from common.library import Library
    from tests.test_library import make_step
    lib_path = Library([make_step(np.random.default_rng(0))], name="fuzz").save(tmp_path / "lib.npz")
    rng = np.random.default_rng(5)
    for k, bad in enumerate(corruptions(lib_path.read_bytes(), rng)):
        loads_or_clear_error(Library.load, tmp_path / f"lib{k}.npz", bad)


def test_corrupt_terrain_files_fail_with_a_clear_error(tmp_path):
    from common.terrain import load_terrain
    rng = np.random.default_rng(5)
    board = REPO / "data" / "boards" / "flat.npz"
    for k, bad in enumerate(corruptions(board.read_bytes(), rng)):
        loads_or_clear_error(lambda p: load_terrain(str(p)), tmp_path / f"board{k}.npz", bad)


def test_truncated_recording_reads_to_the_cut(tmp_path, lcm_url):
    import lcm
    from tools.runlog import read_log
    path = tmp_path / "run.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    good = good_messages()
    for k in range(200):
        log.write_event(now_utime(), "TELEOP", good["TELEOP"].encode())
    log.close()
    data = path.read_bytes()
    rng = np.random.default_rng(9)
    for k, bad in enumerate([data[:len(data) // 2], data[:-3]] + corruptions(data, rng, n=10)[3:]):
        p = tmp_path / f"cut{k}.lcmlog"
        p.write_bytes(bad)
        try:
            ev = read_log(p)
        except (OSError, ValueError) as e:      # lcm.EventLog's own error for a damaged file
            assert str(e)
            continue
        assert len(ev.get("TELEOP", [])) <= 200


# ---- the processes ------------------------------------------------------------------------

def spray(bus: Bus, channels, seed=1, rounds=1):
    n = 0
    for r in range(rounds):
        for ch in channels:
            for data in garbage_corpus(ch, n=50, seed=seed + r):
                bus.lc.publish(ch, data)
                n += 1
                if n % 20 == 0:
                    time.sleep(0.002)     # a flood, not a socket buffer overrun
    return n


@pytest.mark.slow
def test_driver_process_survives_garbage_and_counts_it(lcm_url, can_port, tmp_path):
    table = TABLE.with_bus(port=can_port)
    echo = EchoActuators(table, table.buses["main"].open()).start()
    canrec = CanRecorder(can_port)
    rec = LcmRecorder(lcm_url)
    proc = start_driver(lcm_url, can_port, log_path=tmp_path / "driver.log")
    try:
        assert rec.wait_for(lambda: (s := rec.last("DRIVER_STATUS")) is not None and all(s.enabled), 15)
        spray(rec.bus, ["JOINT_COMMAND"])
        spray(rec.bus, ["ESTOP"], seed=5)    # stops among them latch the e-stop: release after
        rng = np.random.default_rng(2)
        for _ in range(300):
            canrec.send(int(rng.integers(0, 0x7FF)), rng.bytes(int(rng.integers(0, 9))))
        release = estop_t()
        release.utime, release.stop, release.reason = now_utime(), False, "fuzz over"
        rec.bus.publish("ESTOP", release)
        time.sleep(0.5)
        s0 = rec.last("DRIVER_STATUS")
        assert proc.poll() is None
        assert s0.decode_errors >= 50 and s0.commands_rejected >= 10 and s0.garbage_frames >= 100, s0
        # Still answering: a valid command is obeyed.
        for k in range(30):
            rec.publish_command(10_000 + k)
            time.sleep(0.01)
        assert rec.last("DRIVER_STATUS").watchdog == "ok"
        text = (tmp_path / "driver.log").read_text()
        assert text.count("failed to decode") <= 3          # logged once per channel per 5 s
    finally:
        stop(proc)
        rec.close()
        canrec.close()
        echo.close()


@pytest.mark.slow
def test_executor_process_survives_garbage_and_counts_it(lcm_url):
    from tests.test_executor_core import PerfectRobot
    from tests.test_tick_input import state_messages
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "executor", "--duration", "40"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bus = Bus(lcm_url)
    status = Latest(bus, "EXECUTOR_STATUS", executor_status_t)
    bus.start()
    js, bp = state_messages(PerfectRobot())
    stop_pub = threading.Event()

    def publish_state():
        while not stop_pub.is_set():
            bus.publish("JOINT_STATE", js)
            bus.publish("BODY_POSE", bp)
            time.sleep(0.01)
    pub = threading.Thread(target=publish_state, daemon=True)
    pub.start()
    try:
        deadline = time.monotonic() + 30
        while (s := status.get()) is None or s.msg.reason != "standing":
            assert proc.poll() is None and time.monotonic() < deadline, (s.msg.reason if s else None)
            time.sleep(0.05)
        spray(bus, [ch for ch in EXECUTOR_TYPES if ch not in ("ESTOP", "PLAN")])
        time.sleep(0.5)
        s = status.get().msg
        assert proc.poll() is None and time.monotonic() - status.get().recv_monotonic < 0.5
        assert s.bad_joint_state > 0 and s.bad_body_pose > 0 and s.bad_teleop > 0 and s.bad_command > 0, s
        before = s.bad_messages
        spray(bus, ["PLAN"])
        time.sleep(1.0)
        s = status.get().msg
        assert proc.poll() is None and s.bad_messages > before and s.tick_errors == 0, s
        assert s.tick_errors == 0, s.last_tick_error
        # ESTOP garbage last: the executor stops on any decodable stop (never acted on otherwise).
        spray(bus, ["ESTOP"])
        time.sleep(0.5)
        assert proc.poll() is None and status.get().msg.bad_estop > 0
    finally:
        stop_pub.set()
        pub.join()
        bus.close()
        proc.terminate()
        proc.wait(10)


@pytest.mark.slow
def test_mocap_process_survives_garbage_and_counts_it(lcm_url):
    port = free_udp_port()
    env = dict(os.environ, LCM_DEFAULT_URL=lcm_url, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "mocap_bridge", "--listen", f"127.0.0.1:{port}",
                             "--system-id", "1", "--duration", "30"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bus = Bus(lcm_url)
    status = Latest(bus, "MOCAP_STATUS", mocap_status_t)
    pose = Latest(bus, "BODY_POSE", body_pose_t)
    bus.start()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        deadline = time.monotonic() + 20
        while status.get() is None:
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        for data in mavlink_payloads(np.random.default_rng(4), 400):
            sock.sendto(data, ("127.0.0.1", port))
        time.sleep(0.5)
        s = status.get().msg
        assert proc.poll() is None and s.malformed >= 50 and s.ignored >= 50, s
        # Still answering: good poses from system 1 become BODY_POSE.
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink2
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        n0 = pose.count
        for k in range(30):
            sock.sendto(mav.att_pos_mocap_encode(now_utime(), [1.0, 0, 0, 0], 0.1, 0.2, -0.15).pack(mav),
                        ("127.0.0.1", port))
            time.sleep(0.01)
        time.sleep(0.3)
        assert pose.count - n0 >= 20
    finally:
        sock.close()
        bus.close()
        proc.terminate()
        proc.wait(10)


@pytest.mark.slow
def test_sim_process_survives_garbage_frames(lcm_url, can_port, tmp_path):
    rec = LcmRecorder(lcm_url)
    sim = start_sim(lcm_url, can_port, log_path=tmp_path / "sim.log")
    canrec = CanRecorder(can_port)
    try:
        assert rec.wait_for(lambda: rec.last("SIM_STATE") is not None or sim.poll() is not None, 30)
        rng = np.random.default_rng(6)
        for _ in range(500):
            canrec.send(int(rng.integers(0, 0x7FF)), rng.bytes(int(rng.integers(0, 9))))
        time.sleep(0.3)
        assert sim.poll() is None
        n = len(rec.get("SIM_STATE"))
        t = time.time()
        canrec.send(1, mp.ENTER_MOTOR_MODE)       # still answering: a reply to a good frame
        time.sleep(0.3)
        assert len(rec.get("SIM_STATE")) > n
        assert any(m.arbitration_id == 0 and m.timestamp >= t - 0.05 and m.data[0] == 1 for m in canrec.get())
    finally:
        stop(sim)
        canrec.close()
        rec.close()
