"""The mocap bridge as a real process: pymavlink senders over UDP, motioncapture's mock back
end, a server that is not there; LCM on a private port (lcm_url fixture)."""

import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from common.bus import Bus  # noqa: E402
from common.frames import MocapFrame, Pose, quat_from_rpy  # noqa: E402
from lcmtypes import body_pose_t, mocap_status_t  # noqa: E402
from tests.conftest import free_udp_port  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SIM_FRAME = Pose.from_xyz_yaw(2.0, 1.0, 0.0, math.pi / 2)
V = np.array([0.1, -0.05, 0.02])
W = 0.5
# Tolerances: pose 1e-6 (MAVLink carries float32: ~2e-7 m at these distances); velocity
# 2e-3 m/s and rad/s (float32 quantisation differentiated over 10 ms, averaged by the fit).
POS_TOL, ROT_TOL, VEL_TOL = 1e-6, 1e-6, 2e-3


def truth(t):
    return Pose(np.array([1.0, 2.0, 0.15]) + V * t, quat_from_rpy(0.05, 0.02, 0.3 + W * t))


def quat_dist(a, b):
    return 2 * math.acos(min(1.0, abs(float(np.dot(a, b)))))


class Collector:
    def __init__(self, url):
        self.bus = Bus(url)
        self.poses, self.status = [], []
        self.lock = threading.Lock()
        self.bus.subscribe("BODY_POSE", body_pose_t, lambda m, _: self._add(self.poses, m))
        self.bus.subscribe("MOCAP_STATUS", mocap_status_t, lambda m, _: self._add(self.status, m))
        self.bus.start()

    def _add(self, lst, m):
        with self.lock:
            lst.append(m)

    def wait(self, pred, timeout=10.0):
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self.lock:
                if pred(self):
                    return True
            time.sleep(0.02)
        return False

    def close(self):
        self.bus.close()


def start_bridge(*args, config=None):
    cmd = [sys.executable, "-m", "mocap_bridge", *args]
    if config:
        cmd += ["--config", str(config)]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))


def stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.stdout.read().decode(errors="replace")


@pytest.fixture
def collector(lcm_url):
    c = Collector(lcm_url)
    yield c
    c.close()


class Sender:
    def __init__(self, port, sysid=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def raw(self, data):
        self.sock.sendto(data, self.addr)

    def pose(self, stamp_us, world, frame=MocapFrame(SIM_FRAME)):
        ned = frame.world_to_ned(world)
        msg = self.mav.att_pos_mocap_encode(stamp_us, [float(v) for v in ned.quat], *map(float, ned.pos))
        data = msg.pack(self.mav)
        self.raw(data)
        return data


def test_mavlink_sender_world_pose_velocity_dropouts_and_bad_input(collector):
    port = free_udp_port()
    proc = start_bridge("--source", "mavlink", "--listen", f"127.0.0.1:{port}", "--max-missed", "5")
    try:
        tx = Sender(port)
        t0 = 1_000_000                 # source (sim) time stamps, not wall clock
        k = 0
        # until the bridge listens (first BODY_POSE back), then the known motion
        while not collector.poses and k < 2000:
            tx.pose(t0 + 10_000 * k, truth(0.01 * k))
            k += 1
            time.sleep(0.01)
        assert collector.poses, stop(proc)
        for _ in range(40):
            tx.pose(t0 + 10_000 * k, truth(0.01 * k))
            k += 1
            time.sleep(0.01)
        last_stamp = t0 + 10_000 * (k - 1)
        assert collector.wait(lambda c: c.poses and c.poses[-1].frame_utime == last_stamp, 5)
        with collector.lock:
            m = collector.poses[-1]
        want = truth(0.01 * (k - 1))
        assert m.valid and m.age_frames == 0
        assert np.abs(np.array(m.pos) - want.pos).max() < POS_TOL
        assert quat_dist(m.quat, want.quat) < ROT_TOL
        assert np.abs(np.array(m.vel) - V).max() < VEL_TOL
        assert np.abs(np.array(m.omega) - [0, 0, W]).max() < VEL_TOL
        assert 0 < m.utime - 0 and m.frame_utime == last_stamp

        # bad input: none of it may crash the bridge or reach BODY_POSE as truth
        tx.raw(os.urandom(64))
        good = tx.pose(t0 + 10_000 * k, truth(0.01 * k))
        k += 1
        tx.raw(good[:-6])                                   # truncated
        Sender(port, sysid=7).pose(t0 + 10_000 * k, truth(5.0))   # another system id
        nanq = tx.mav.att_pos_mocap_encode(t0 + 10_000 * k, [math.nan, 0, 0, 0], 1.0, 2.0, -0.1)
        tx.raw(nanq.pack(tx.mav))
        k += 1
        infp = tx.mav.att_pos_mocap_encode(t0 + 10_000 * k, [1, 0, 0, 0], math.inf, 2.0, -0.1)
        tx.raw(infp.pack(tx.mav))
        k += 1
        far = tx.mav.att_pos_mocap_encode(t0 + 10_000 * k, [1, 0, 0, 0], 5000.0, 2.0, -0.1)   # 5 km
        tx.raw(far.pack(tx.mav))
        k += 1
        zero = tx.mav.att_pos_mocap_encode(t0 + 10_000 * k, [0, 0, 0, 0], 1.0, 2.0, -0.1)
        tx.raw(zero.pack(tx.mav))
        k += 1

        # drop-out: 20 frames not sent -> held poses, valid false; then recovery
        time.sleep(0.35)
        k += 20
        for _ in range(5):
            tx.pose(t0 + 10_000 * k, truth(0.01 * k))
            k += 1
            time.sleep(0.01)
        last_stamp = t0 + 10_000 * (k - 1)
        assert collector.wait(lambda c: c.poses[-1].frame_utime == last_stamp and c.poses[-1].valid, 5)
        assert collector.wait(lambda c: c.status and c.status[-1].dropouts >= 20, 3)
        with collector.lock:
            poses, st = list(collector.poses), collector.status[-1]
        held = [p for p in poses if not p.valid and p.age_frames > 5]
        assert held, "no invalid BODY_POSE during the drop-out"
        assert max(p.age_frames for p in poses) >= 15
        assert all(np.abs(np.array(p.pos) - truth(5.0).pos).max() > 0.1 for p in poses)
        assert all(np.all(np.isfinite(p.pos)) for p in poses)
        assert all(np.all(np.isfinite(p.quat)) and abs(np.linalg.norm(p.quat) - 1) < 1e-9 for p in poses)
        assert st.malformed >= 2 and st.ignored >= 1 and st.rejected >= st.malformed + 4 and st.last_rejected
        assert st.connected and "mavlink" in st.source and not st.wall_clock
        assert math.isnan(st.latency_ms)
        m = poses[-1]
        assert np.abs(np.array(m.pos) - truth(0.01 * (k - 1)).pos).max() < POS_TOL
        assert np.abs(np.array(m.vel) - V).max() < VEL_TOL
        assert proc.poll() is None, "bridge died on bad input"
    finally:
        out = stop(proc)
    assert "Traceback" not in out, out


def test_wall_clock_stamps_report_latency(collector):
    port = free_udp_port()
    proc = start_bridge("--listen", f"127.0.0.1:{port}")
    try:
        tx = Sender(port)
        t_end = time.monotonic() + 20
        while not collector.poses and time.monotonic() < t_end:   # until the bridge listens
            tx.pose(time.time_ns() // 1000, truth(0.0))
            time.sleep(0.01)
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:
            tx.pose(time.time_ns() // 1000, truth(0.0))
            time.sleep(0.01)
        assert collector.wait(lambda c: any(s.wall_clock and s.frames > 10 for s in c.status), 3), stop(proc)
        with collector.lock:
            st = [s for s in collector.status if s.wall_clock and not math.isnan(s.latency_ms)]
        # Gross failures only on a shared machine; the figures: benchmarks/bench_mocap.py.
        assert st and 0 <= st[-1].latency_ms < 1000 and st[-1].rate_hz > 5
    finally:
        stop(proc)


def _mock_config(tmp_path, body="dog", extra=""):
    p = tmp_path / "mocap_mock.toml"
    p.write_text(f"""
[source]
type = "mock"
rigid_bodies = "dog(1.5,-0.25,0.125,0.9238795,0,0,0.3826834)"
body = "{body}"
{extra}
[calibration]
pos = [2.0, 1.0, 0.05]
quat = {list(map(float, quat_from_rpy(0.01, -0.02, 1.2)))}

[body_offset]
pos = [0.0, 0.0, -0.03]
yaw = 0.1

[estimator]
rate_hz = 100.0
""")
    return p


def test_motioncapture_mock_end_to_end_through_calibration(collector, tmp_path):
    proc = start_bridge(config=_mock_config(tmp_path))
    try:
        assert collector.wait(lambda c: len([p for p in c.poses if p.valid]) >= 10, 15), stop(proc)
        with collector.lock:
            m = [p for p in collector.poses if p.valid][-1]
            st = collector.status[-1]
        calib = Pose(np.array([2.0, 1.0, 0.05]), quat_from_rpy(0.01, -0.02, 1.2))
        mock = Pose(np.array([1.5, -0.25, 0.125]), np.array([0.9238795, 0, 0, 0.3826834]) / np.linalg.norm([0.9238795, 0.3826834]))
        want = calib.compose(mock).compose(Pose.from_xyz_yaw(0, 0, -0.03, 0.1))
        assert np.abs(np.array(m.pos) - want.pos).max() < POS_TOL
        assert quat_dist(m.quat, want.quat) < ROT_TOL
        assert np.abs(m.vel).max() < 1e-9 and np.abs(m.omega).max() < 1e-9
        assert "mock" in st.source and st.wall_clock
    finally:
        stop(proc)


def test_rigid_body_not_tracked_counted_never_valid(collector, tmp_path):
    proc = start_bridge(config=_mock_config(tmp_path, body="cat"))
    try:
        assert collector.wait(lambda c: c.status and c.status[-1].dropouts > 20, 15), stop(proc)
        with collector.lock:
            st = collector.status[-1]
        assert "not tracked" in st.last_error and "dog" in st.last_error and not st.valid
        assert not any(p.valid for p in collector.poses)
        assert proc.poll() is None
    finally:
        stop(proc)


def test_server_not_there_names_host_and_source_and_retries(collector, tmp_path):
    cfg = tmp_path / "q.toml"
    cfg.write_text('[source]\ntype = "qualisys"\nhostname = "127.0.0.1"\nport = "%d"\nbody = "dog"\n'
                   'connect_timeout = 3.0\n[bridge]\nretry_s = 0.3\n' % free_udp_port())
    log = tmp_path / "bridge.log"
    with open(log, "w") as f:
        proc = subprocess.Popen([sys.executable, "-m", "mocap_bridge", "--config", str(cfg)], cwd=REPO,
                                stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONPATH=str(REPO)))
    try:
        assert collector.wait(lambda c: any("127.0.0.1" in s.last_error for s in c.status), 20), log.read_text()
        with collector.lock:
            st = [s for s in collector.status if s.last_error][-1]
        assert "qualisys" in st.last_error and not st.connected and not st.valid
        t_end = time.monotonic() + 20
        while log.read_text().count("cannot connect") < 2 and time.monotonic() < t_end:
            time.sleep(0.1)
        assert log.read_text().count("cannot connect") >= 2, log.read_text()   # it retried
        assert proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(timeout=5)
    assert "Traceback" not in log.read_text()
