"""The real `python -m sim_bridge` over the real transports on loopback: python-can on
udp_multicast (own port), LCM (own URL), MAVLink over UDP (own port)."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from common import mit_protocol as mit
from common.bus import Bus
from common.config import BusConfig, load_actuators
from common.frames import Pose, quat_to_rpy
from common.kinematics import feet_body, ik_body
from common.model import load_model, standing_pose
from common.terrain import load_terrain
from lcmtypes import sim_state_t
from sim_bridge.config import MocapConfig
from sim_bridge.mocap import mavlink_module
from tests.conftest import REPO, free_udp_port

pytestmark = pytest.mark.slow
TABLE = load_actuators()


class Sim:
    """The simulator as a subprocess, plus SIM_STATE recording and a CAN client."""

    def __init__(self, can_port, *args):
        self.states = []
        self.lock = threading.Lock()
        self.bus = Bus()
        self.bus.subscribe("SIM_STATE", sim_state_t, self._on_state)
        self.bus.start()
        self.can = BusConfig("test", port=can_port).open()
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--can-port", str(can_port),
                                      *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=dict(os.environ, TRAJLIB_LOG="INFO"))
        deadline = time.monotonic() + 30
        while not self.states:
            assert self.proc.poll() is None, self.proc.stdout.read()
            assert time.monotonic() < deadline, "no SIM_STATE from the simulator"
            time.sleep(0.05)

    def _on_state(self, msg, _ch):
        with self.lock:
            self.states.append(msg)

    def latest(self):
        with self.lock:
            return self.states[-1]

    def send(self, can_id, data):
        import can
        self.can.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def replies(self, timeout=0.05):
        """Replies (id 0) received within timeout; our own frames heard back are skipped."""
        out, end = [], time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            m = self.can.recv(left)
            if m is not None and m.arbitration_id == 0:
                out.append((time.time_ns() // 1000, bytes(m.data)))
        return out

    def close(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.bus.close()
        self.can.shutdown()
        return self.proc.returncode, out


def command_all(sim, q, kp=7.5, kd=0.32, extra=None, skip=()):
    for a in TABLE.actuators:
        if a.joint in skip:
            continue
        t = (extra or {}).get(a.joint, 0.0)
        sim.send(a.can_id, mit.pack_command(a.to_motor(q[a.joint]), 0.0, kp, kd, t, a.ranges))


def test_can_client_commands_reads_replies_and_joint_goes_limp(lcm_url, can_port):
    sim = Sim(can_port, "--terrain", "flat", "--mavlink-out", f"127.0.0.1:{free_udp_port()}")
    try:
        r = TABLE.actuators[0].ranges
        for a in TABLE.actuators:
            sim.send(a.can_id, mit.ENTER_MOTOR_MODE)
        got = sim.replies(0.5)
        assert {d[0] for _, d in got} == set(range(1, 13))      # a reply to every frame
        q_stand = standing_pose()
        pairs = []
        for k in range(100):                                    # 1 s at 100 Hz
            command_all(sim, q_stand, extra={0: 0.2})
            for _, d in sim.replies(0.01):
                if d[0] == 1:
                    _, p, v, tau = mit.unpack_reply(d, r)
                    pairs.append((TABLE.actuators[0].from_motor(p), tau, sim.latest()))
        assert len(pairs) > 50
        with sim.lock:
            states = list(sim.states)
        utimes = np.array([s.utime for s in states])
        q0 = np.array([s.q[0] for s in states])
        for q, tau, s in pairs[20:]:
            # decoded position = SIM_STATE's q around that instant (the two are asynchronous)
            near = q0[np.abs(utimes - s.utime) <= 20_000]
            assert near.min() - 0.005 <= q <= near.max() + 0.005
        assert np.mean([tau for _, tau, _ in pairs[20:]]) == pytest.approx(
            np.mean([s.tau[0] for _, _, s in pairs[20:]]), abs=0.05)
        assert abs(sim.latest().tau[0]) > 0.05                   # torque while commanded
        t_stop = time.time_ns() // 1000
        for k in range(40):                                     # others keep going, joint 0 not
            command_all(sim, q_stand, skip=(0,))
            time.sleep(0.01)
        with sim.lock:
            after = [s for s in sim.states if s.utime > t_stop + 150_000]
        assert after and all(s.tau[0] == 0.0 for s in after)    # limp after the time-out
        assert np.mean([abs(s.tau[1]) > 0 for s in after]) > 0.5  # the others still hold
    finally:
        rc, out = sim.close()
    assert rc == 0, out
    assert re.search(r"timeouts [1-9]", out), out


def test_mocap_packets_at_rate_match_sim_state(lcm_url, can_port):
    port = free_udp_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(0.2)
    noise_pos, noise_rot = 0.001, 0.002
    sim = Sim(can_port, "--terrain", "rocks1", "--mavlink-out", f"127.0.0.1:{port}",
              "--mocap-rate", "50", "--mocap-noise-pos", str(noise_pos), "--mocap-noise-rot",
              str(noise_rot), "--mocap-latency", "0.01")
    mav = mavlink_module().MAVLink(None)
    msgs = []
    try:
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            try:
                data = rx.recv(1024)
            except socket.timeout:
                continue
            for m in mav.parse_buffer(data) or []:
                msgs.append((time.monotonic(), m))
    finally:
        rc, out = sim.close()
        rx.close()
    assert rc == 0, out
    assert all(m.get_type() == "ATT_POS_MOCAP" for _, m in msgs)
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 197 for _, m in msgs)
    ts = [t for t, _ in msgs]
    rate = (len(ts) - 1) / (ts[-1] - ts[0])
    assert rate == pytest.approx(50, rel=0.2)
    frame = MocapConfig().frame                                 # the configured mocap frame
    with sim.lock:
        by_utime = {s.utime: s for s in sim.states}
    matched = 0
    for _, m in msgs:
        s = by_utime.get(m.time_usec)
        if s is None:
            continue
        matched += 1
        w = frame.ned_to_world(Pose(np.array([m.x, m.y, m.z]), np.array(m.q)))
        assert np.allclose(w.pos, s.pos, atol=6 * noise_pos)
        assert np.all(np.abs(quat_to_rpy(w.quat) - quat_to_rpy(s.quat)) < 6 * noise_rot * 2)
        assert np.isnan(m.covariance[0])
    assert matched > 0.8 * len(msgs)


def standing_setpoints(hm, x, y, yaw):
    """Standing pose with the feet on the terrain (body level) and the expected body height:
    0.145 m (FK of the standing pose + foot radius) above the mean terrain under the feet."""
    model = load_model()
    fb = feet_body(standing_pose(), model)
    nominal = Pose.from_xyz_yaw(x, y, 0.0, yaw).apply(fb)
    ground = hm.height(nominal[:, 0], nominal[:, 1])
    h = -fb[:, 2].mean() + model.foot_radius
    body = Pose.from_xyz_yaw(x, y, ground.mean() + h, yaw)
    feet = nominal.copy()
    feet[:, 2] = ground + model.foot_radius
    return ik_body(body.apply_inverse(feet), model), body.pos[2]


@pytest.mark.parametrize("terrain,start", [("flat", None), ("rocks1", None), ("real:B", "0.35,0.3,0")])
def test_stands_ten_seconds_on_can_setpoints(lcm_url, can_port, terrain, start, request):
    args = ["--terrain", terrain, "--mavlink-out", f"127.0.0.1:{free_udp_port()}"]
    terrain_dir = None
    if terrain.startswith("real:"):
        terrain_dir = str(request.getfixturevalue("shared_terrain"))
        args += ["--terrain-dir", terrain_dir]
    hm = load_terrain(terrain, terrain_dir)
    x, y, yaw = (0.3, 0.5 * (hm.extent[2] + hm.extent[3]), 0.0) if start is None else \
        tuple(float(v) for v in start.split(","))
    if start:
        args += ["--start", start]
    # A generous firmware time-out: on the shared 2-core machine this Python client cannot
    # always keep 100 Hz, and this test is about standing, not the time-out (tested above).
    args += ["--can-timeout-ms", "300"]
    q, z_expected = standing_setpoints(hm, x, y, yaw)
    sim = Sim(can_port, *args)
    try:
        for a in TABLE.actuators:
            sim.send(a.can_id, mit.ENTER_MOTOR_MODE)
        t0 = time.monotonic()
        next_t = t0
        # 100 Hz, like the driver, until 10.6 s of sim time have passed (the shared machine
        # may not keep real time; the sim's own time-outs are in sim time).
        while sim.latest().sim_time < 10.6 and time.monotonic() - t0 < 40:
            command_all(sim, q)
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.monotonic()))
            while sim.can.recv(0) is not None:
                pass
        with sim.lock:
            states = list(sim.states)
    finally:
        rc, out = sim.close()
    assert rc == 0, out
    released = [s for s in states if np.any(np.abs(s.tau) > 0)]
    assert released, "the actuators never produced torque"
    t_first = released[0].sim_time
    window = [s for s in states if s.sim_time > t_first + 0.5]
    assert window[-1].sim_time - t_first > 9.0, out              # stood for (about) 10 s
    z = np.array([s.pos[2] for s in window])
    rp = np.array([quat_to_rpy(s.quat)[:2] for s in window])
    assert np.all(np.abs(z - z_expected) < 0.01), (z.min(), z.max(), z_expected)
    assert np.all(np.abs(rp) < 0.05), np.abs(rp).max(axis=0)


def test_batch_bus_speaks_python_cans_udp_multicast(can_port):
    """The simulator's batch bus decodes python-can's udp_multicast datagrams, packs replies
    python-can decodes, and is a python-can bus itself (recv, send, fileno)."""
    import select

    import can
    from sim_bridge.canbus import BatchUdpMulticastBus, open_batch_bus
    a = BusConfig("a", port=can_port).open()
    b = open_batch_bus("main", BusConfig("main", port=can_port))
    try:
        assert isinstance(b, BatchUdpMulticastBus) and isinstance(b, can.BusABC)
        a.send(can.Message(arbitration_id=5, data=bytes(range(8)), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x1234, data=b"\x01", is_extended_id=True))
        a.send(can.Message(arbitration_id=7, is_remote_frame=True, is_extended_id=False))
        b.send_reply(b"\x01\x02\x03\x04\x05\x06")
        assert select.select([b.fileno()], [], [], 2.0)[0]
        time.sleep(0.2)
        got = []
        b.read_frames(got, 100)
        assert got[:3] == [("main", 5, bytes(range(8)), False, False, False),
                           ("main", 0x1234, b"\x01", True, False, False),
                           ("main", 7, b"", False, True, False)]
        assert got[3][:2] == ("main", 0)                       # our own reply heard back
        msgs = [m for m in iter(lambda: a.recv(0.2), None)]
        reply = [m for m in msgs if m.arbitration_id == 0]
        assert len(reply) == 1 and bytes(reply[0].data) == b"\x01\x02\x03\x04\x05\x06"
        assert not reply[0].is_extended_id and reply[0].dlc == 6
        # The python-can message API both ways, and garbage counted as an error frame.
        b.send(can.Message(arbitration_id=9, data=b"\xaa\xbb", is_extended_id=False))
        m = next(m for m in iter(lambda: a.recv(0.5), None) if m.arbitration_id == 9)
        assert bytes(m.data) == b"\xaa\xbb"
        a.send(can.Message(arbitration_id=3, data=b"\x10", is_extended_id=False))
        m = next(m for m in iter(lambda: b.recv(0.5), None) if m.arbitration_id == 3)
        assert bytes(m.data) == b"\x10"
        import socket
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.sendto(b"not msgpack at all", ("239.74.163.2", can_port))
        time.sleep(0.1)
        got = []
        b.read_frames(got, 100)
        assert ("main", -1, b"", False, False, True) in got
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("speed", ["1", "0"])
def test_sigterm_is_prompt_under_a_can_flood(lcm_url, can_port, speed):
    """SIGTERM while a client floods the bus (several threads sending as fast as they can):
    clean exit 0 within a few seconds, paced or unpaced."""
    sim = Sim(can_port, "--terrain", "rocks1", "--speed", speed,
              "--mavlink-out", f"127.0.0.1:{free_udp_port()}")
    stop = threading.Event()

    def flood():
        import can
        bus = BusConfig("flood", port=can_port).open()
        frames = [can.Message(arbitration_id=a.can_id, is_extended_id=False,
                              data=mit.pack_command(0.0, 0.0, 1.0, 0.1, 0.0, a.ranges))
                  for a in TABLE.actuators]
        try:
            while not stop.is_set():
                for f in frames:
                    bus.send(f)
        finally:
            bus.shutdown()
    threads = [threading.Thread(target=flood, daemon=True) for _ in range(3)]
    for t in threads:
        t.start()
    try:
        time.sleep(2.0)
        t0 = time.monotonic()
        sim.proc.send_signal(signal.SIGTERM)
        sim.proc.wait(timeout=20)
        took = time.monotonic() - t0
    finally:
        stop.set()
        rc, out = sim.close()
    assert rc == 0, out
    assert took < 8.0, (took, out)
    assert "sim stopped" in out


def test_a_bus_that_fails_to_open_leaves_nothing_open(lcm_url, can_port, monkeypatch):
    """The second of two CAN buses cannot open: a clear error naming it, and the first bus
    (and the shell's other sockets) closed, not left behind."""
    import types

    import sim_bridge.__main__ as shell_module
    from common.errors import TrajlibError
    from sim_bridge.__main__ import Shell
    from sim_bridge.core import SimCore
    core = SimCore.build("flat")
    opened = []
    real_open = shell_module.open_batch_bus

    def spy(name, bc):
        bus = real_open(name, bc)
        if bus is not None:
            opened.append(bus)
        return bus
    monkeypatch.setattr(shell_module, "open_batch_bus", spy)
    buses = {"main": BusConfig("main", port=can_port),
             "aux": BusConfig("aux", interface="socketcan", channel="nosuchcan0")}
    core.actuators = types.SimpleNamespace(table=types.SimpleNamespace(buses=buses))
    with pytest.raises(TrajlibError, match="CAN bus 'aux'.*channel nosuchcan0"):
        Shell(core, ("127.0.0.1", free_udp_port()))
    assert len(opened) == 1 and opened[0].fileno() == -1      # its socket closed
