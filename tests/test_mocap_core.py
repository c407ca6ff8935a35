"""Mocap bridge cores: estimator (frames, outliers, drop-outs, velocity), calibration fit,
MAVLink decoding of bad input, configuration files. No sockets here."""

import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from common.errors import ConfigError
from common.frames import MocapFrame, Pose, quat_from_rpy, quat_multiply
from mocap_bridge.calibrate import CalibrationError, fit_rigid, load_points, write_calibration
from mocap_bridge.config import MavlinkSourceConfig, MotionCaptureSourceConfig, load_config
from mocap_bridge.estimator import Estimator, EstimatorConfig
from mocap_bridge.sources import PoseSource, SourceFrame

REPO = Path(__file__).resolve().parents[1]
SIM_FRAME = Pose.from_xyz_yaw(2.0, 1.0, 0.0, math.pi / 2)


def truth(t, v=(0.1, -0.05, 0.02), w=0.5):
    """A known motion: constant velocity, constant yaw rate, some roll and pitch."""
    return Pose(np.array([1.0, 2.0, 0.15]) + np.asarray(v) * t, quat_from_rpy(0.05, 0.02, 0.3 + w * t))


def ned_frame(pose, stamp_us, frame=MocapFrame(SIM_FRAME)):
    ned = frame.world_to_ned(pose)
    return SourceFrame(stamp_us, ned.pos, ned.quat, frame="ned")


def quat_dist(a, b):
    return 2 * math.acos(min(1.0, abs(float(np.dot(a, b)))))


def test_world_pose_velocity_and_omega_exact_on_known_motion():
    e = Estimator(SIM_FRAME)
    for k in range(20):
        est = e.update(ned_frame(truth(k * 0.01), 1_000_000 + 10_000 * k))
    assert est.valid and est.age_frames == 0
    assert np.allclose(est.pos, truth(0.19).pos, atol=1e-12)
    assert quat_dist(est.quat, truth(0.19).quat) < 1e-9
    assert np.allclose(est.vel, [0.1, -0.05, 0.02], atol=1e-9)
    assert np.allclose(est.omega, [0, 0, 0.5], atol=1e-9)     # world frame
    assert est.frame_utime == 1_000_000 + 10_000 * 19


def test_zup_source_and_body_offset():
    offset = Pose(np.array([0.0, 0.0, -0.03]), quat_from_rpy(0, 0, 0.1))
    e = Estimator(SIM_FRAME, offset)
    rb = Pose(np.array([0.5, -0.2, 0.3]), quat_from_rpy(0.1, 0, 0.4))
    est = e.update(SourceFrame(1, rb.pos, rb.quat, frame="zup"))
    want = SIM_FRAME.compose(rb).compose(offset)
    assert np.allclose(est.pos, want.pos, atol=1e-12) and quat_dist(est.quat, want.quat) < 1e-9


def test_dropouts_set_valid_false_and_recover():
    e = Estimator(SIM_FRAME, config=EstimatorConfig(max_missed=3, recover_frames=2))
    for k in range(5):
        e.update(ned_frame(truth(k * 0.01), 10_000 * k))
    assert e.hold(0.025).valid and e.hold(0.025).age_frames == 2
    assert not e.hold(0.045).valid
    est = e.update(ned_frame(truth(0.15), 150_000))           # after a gap of 10 frames
    assert not est.valid and e.counters.dropouts == 10    # 40 ms -> 150 ms
    est = e.update(ned_frame(truth(0.16), 160_000))
    assert est.valid and est.age_frames == 0
    assert np.allclose(est.vel, [0.1, -0.05, 0.02], atol=1e-9)   # no difference across the gap


def test_nan_outlier_and_stamp_rejected_not_published_as_truth():
    e = Estimator(SIM_FRAME)
    for k in range(5):
        good = e.update(ned_frame(truth(k * 0.01), 10_000 * k))
    bad = ned_frame(truth(0.05), 50_000)
    bad.quat = np.array([np.nan, 0, 0, 0])
    est = e.update(bad)
    assert not est.accepted and est.age_frames == 1 and np.allclose(est.pos, good.pos)
    jump = ned_frame(Pose(truth(0.06).pos + [0.5, 0, 0], truth(0.06).quat), 60_000)
    est = e.update(jump)
    assert not est.accepted and "jump" in est.reason and np.allclose(est.pos, good.pos)
    est = e.update(ned_frame(truth(0.07), 60_000))             # stamp repeats
    assert not est.accepted
    est = e.update(ned_frame(truth(0.07), 70_000))
    assert est.accepted and est.valid and np.allclose(est.pos, truth(0.07).pos)
    assert e.counters.rejected == 3


def test_track_reacquired_after_consistent_jump():
    cfg = EstimatorConfig(reacquire_frames=4)
    e = Estimator(SIM_FRAME, config=cfg)
    for k in range(3):
        e.update(ned_frame(truth(k * 0.01), 10_000 * k))
    moved = [e.update(ned_frame(Pose(truth(0.01 * k).pos + [1.0, 0, 0], truth(0.01 * k).quat),
                                10_000 * k)) for k in range(3, 8)]
    assert [m.accepted for m in moved] == [False, False, False, True, True]
    assert np.allclose(moved[-1].pos, truth(0.07).pos + [1.0, 0, 0])


def test_velocity_filter_reduces_noise_and_ignores_stamp_jitter():
    rng = np.random.default_rng(1)
    e = Estimator(SIM_FRAME, config=EstimatorConfig(vel_window_s=0.1))
    errs = []
    t_us = 0
    for k in range(300):
        t_us += 10_000 + int(rng.integers(-2000, 2000))        # irregular source stamps
        p = truth(t_us * 1e-6)
        noisy = Pose(p.pos + rng.normal(0, 1e-4, 3), p.quat)
        est = e.update(ned_frame(noisy, t_us))
        if k > 20:
            errs.append(np.linalg.norm(est.vel - [0.1, -0.05, 0.02]))
    raw_fd_noise = math.sqrt(2) * 1e-4 / 0.01 * math.sqrt(3)   # finite difference: ~0.024 m/s
    assert np.sqrt(np.mean(np.square(errs))) < raw_fd_noise / 4


@settings(max_examples=60, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-1, 1), st.floats(-math.pi, math.pi),
       st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi))
def test_ned_roundtrip_through_estimator(x, y, z, fyaw, r, p, yaw):
    frame = Pose(np.array([x, -y, z]), quat_from_rpy(0.0, 0.0, fyaw))
    e = Estimator(frame)
    world = Pose(np.array([y, x, 0.2]), quat_from_rpy(r, p, yaw))
    est = e.update(ned_frame(world, 1, MocapFrame(frame)))
    assert np.allclose(est.pos, world.pos, atol=1e-9) and quat_dist(est.quat, world.quat) < 1e-7


# -- calibration ------------------------------------------------------------------------

def test_fit_recovers_transform_and_reports_residual():
    rng = np.random.default_rng(0)
    T = Pose(np.array([2.0, 1.0, 0.05]), quat_multiply(quat_from_rpy(0.01, -0.02, 1.2), [1, 0, 0, 0]))
    M = rng.uniform(-2, 2, (6, 3)) * [1, 1, 0.1]
    fit = fit_rigid(M, T.apply(M))
    assert fit.rms < 1e-12 and np.allclose(fit.transform.pos, T.pos)
    assert quat_dist(fit.transform.quat, T.quat) < 1e-9
    noisy = T.apply(M) + rng.normal(0, 1e-3, M.shape)
    fit = fit_rigid(M, noisy)
    assert 1e-4 < fit.rms < 3e-3 and len(fit.residuals) == 6
    yaw = fit_rigid(M, Pose.from_xyz_yaw(2.0, 1.0, 0.0, 0.7).apply(M), yaw_only=True)
    assert yaw.rms < 1e-12 and quat_dist(yaw.transform.quat, quat_from_rpy(0, 0, 0.7)) < 1e-9


def test_fit_refuses_too_few_or_collinear_points():
    with pytest.raises(CalibrationError, match="at least 3"):
        fit_rigid([[0, 0, 0], [1, 0, 0]], [[0, 0, 0], [1, 0, 0]])
    line = [[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 0.0]]
    with pytest.raises(CalibrationError, match="collinear"):
        fit_rigid(line, line)


def test_calibrate_cli_writes_config_that_the_bridge_reads(tmp_path):
    from mocap_bridge.__main__ import main
    true = Pose.from_xyz_yaw(2.0, 1.0, 0.0, math.pi / 2)
    terrain = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.02], [1.2, 0.6, 0.0], [0.0, 0.6, 0.05]])
    measured_zup = true.apply_inverse(terrain)
    ned = measured_zup * [1, -1, -1]
    pts = tmp_path / "points.toml"
    pts.write_text('frame = "ned"\n' + "".join(
        f'[[point]]\nname = "m{i}"\nmeasured = {list(map(float, m))}\nterrain = {list(map(float, t))}\n'
        for i, (m, t) in enumerate(zip(ned, terrain))))
    out = tmp_path / "mocap_x.toml"
    out.write_text((REPO / "config" / "mocap_vicon.toml").read_text())
    assert main(["calibrate", "--points", str(pts), "--out", str(out)]) == 0
    cfg = load_config(out)
    assert cfg.source["type"] == "vicon" and cfg.estimator.rate_hz == 100.0  # rest kept
    assert np.allclose(cfg.calibration.pos, true.pos, atol=1e-9)
    assert quat_dist(cfg.calibration.quat, true.quat) < 1e-9
    csv = tmp_path / "p.csv"
    csv.write_text("name,mx,my,mz,tx,ty,tz\n" + "".join(
        f"m{i},{m[0]},{m[1]},{m[2]},{t[0]},{t[1]},{t[2]}\n" for i, (m, t) in enumerate(zip(measured_zup, terrain))))
    M, T, names = load_points(csv)
    assert fit_rigid(M, T, yaw_only=True).rms < 1e-9 and names[0] == "m0"
    (tmp_path / "two.csv").write_text("mx,my,mz,tx,ty,tz\n0,0,0,0,0,0\n1,0,0,1,0,0\n")
    assert main(["calibrate", "--points", str(tmp_path / "two.csv")]) == 2


def test_write_calibration_replaces_only_its_table(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[source]\ntype = "mock"\n\n[calibration]\npos = [9, 9, 9]\n\n# keep me\n[bridge]\nstatus_hz = 5.0\n')
    fit = fit_rigid(np.eye(3), np.eye(3) + [1, 0, 0])
    write_calibration(p, fit)
    text = p.read_text()
    assert "# keep me" in text and "[9, 9, 9]" not in text
    raw = tomllib.loads(text)
    assert raw["bridge"]["status_hz"] == 5.0 and np.allclose(raw["calibration"]["pos"], [1, 0, 0])


# -- configuration ----------------------------------------------------------------------

def test_config_files_load():
    for name in ("mocap_sim.toml", "mocap_vicon.toml"):
        load_config(REPO / "config" / name)


def test_sim_calibration_matches_simulator_config():
    sim = REPO / "config" / "sim_bridge.toml"
    if not sim.exists():
        pytest.skip("config/sim_bridge.toml not there yet")
    m = tomllib.loads(sim.read_text())["mocap"]
    cfg = load_config(REPO / "config" / "mocap_sim.toml")
    want = Pose.from_xyz_yaw(*m["frame_pos"], m["frame_yaw"])
    assert np.allclose(cfg.calibration.pos, want.pos, atol=1e-12)
    assert quat_dist(cfg.calibration.quat, want.quat) < 1e-12
    assert cfg.estimator.rate_hz == pytest.approx(m.get("rate_hz", cfg.estimator.rate_hz))


# -- MAVLink decoding of bad input ------------------------------------------------------

def test_mavlink_decode_counts_bad_input():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink2
    from mocap_bridge.sources.mavlink import MavlinkSource
    src = MavlinkSource("mavlink", {"listen": "127.0.0.1:0"})
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    good = mav.att_pos_mocap_encode(5, [1, 0, 0, 0], 1.0, 2.0, 3.0).pack(mav)
    assert len(src.decode_datagram(good)) == 1
    assert src.decode_datagram(good[:-7]) == []
    assert src.decode_datagram(bytes(range(200))) == []
    flipped = bytearray(good)
    flipped[15] ^= 0x55
    assert src.decode_datagram(bytes(flipped)) == []
    other = mavlink2.MAVLink(None, srcSystem=42)
    assert src.decode_datagram(other.att_pos_mocap_encode(5, [1, 0, 0, 0], 1, 2, 3).pack(other)) == []
    assert src.stats.malformed == 3 and src.stats.ignored == 1
    v = src.decode_datagram(mav.vision_position_estimate_encode(7, 1, 2, 3, 0.1, 0.2, 0.3).pack(mav))
    assert np.allclose(v[0].quat, quat_from_rpy(0.1, 0.2, 0.3), atol=1e-7) and v[0].frame == "ned"


def test_mavlink_wrong_ids_and_non_finite_angles_never_raise():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink2
    from mocap_bridge.sources.mavlink import MavlinkSource
    src = MavlinkSource("mavlink", {"listen": "127.0.0.1:0", "component_id": 1})
    for sysid, compid in ((2, 1), (255, 1), (1, 9)):
        other = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        assert src.decode_datagram(other.att_pos_mocap_encode(5, [1, 0, 0, 0], 1, 2, 3).pack(other)) == []
    assert src.stats.ignored == 3 and src.stats.malformed == 0
    assert src.stats.reasons["MAVLink message from another system or component"] == 3   # one category
    assert "system 1" in src.stats.last_reason and "component 9" in src.stats.last_reason
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    for bad in (math.inf, -math.inf, math.nan):
        f = src.decode_datagram(mav.vision_position_estimate_encode(7, 1, 2, 3, bad, 0.2, 0.3).pack(mav))
        assert len(f) == 1 and np.isnan(f[0].quat).all()       # the estimator rejects it
        assert not Estimator().update(f[0]).accepted


def _stream(e, n=5):
    for k in range(n):
        good = e.update(ned_frame(truth(k * 0.01), 10_000 * (k + 1)))
    return good


@pytest.mark.parametrize("what,pos,quat,category", [
    ("NaN position", [math.nan, 0, 0], None, "non-finite pose (NaN or inf)"),
    ("inf position", [0, math.inf, 0], None, "non-finite pose (NaN or inf)"),
    ("NaN quaternion", None, [1, math.nan, 0, 0], "non-finite pose (NaN or inf)"),
    ("inf quaternion", None, [math.inf, 0, 0, 0], "non-finite pose (NaN or inf)"),
    ("zero quaternion", None, [0, 0, 0, 0], "quaternion not of unit length"),
    ("long quaternion", None, [1.2, 0, 0, 0], "quaternion not of unit length"),
    ("1 km away", [1000.5, 0, 0], None, "position out of range"),
    ("huge", [3e38, 3e38, 3e38], None, "position out of range"),
    ("wrong shape", [0, 0], None, "malformed frame"),
])
def test_each_bad_source_frame_is_rejected_and_counted(what, pos, quat, category):
    e = Estimator(SIM_FRAME)
    good = _stream(e)
    f = ned_frame(truth(0.05), 60_000)
    if pos is not None:
        f.pos = np.array(pos, float)
    if quat is not None:
        f.quat = np.array(quat, float)
    est = e.update(f)
    assert not est.accepted and est.reason
    assert np.array_equal(est.pos, good.pos) and np.array_equal(est.quat, good.quat)
    assert e.counters.rejected == 1 and e.counters.reasons == {category: 1}
    assert e.counters.examples[category] == est.reason
    assert e.update(ned_frame(truth(0.06), 70_000)).accepted       # the next good one is taken


def test_range_limit_is_a_setting():
    e = Estimator(config=EstimatorConfig(max_range_m=5.0))
    assert not e.update(SourceFrame(1, np.array([6.0, 0, 0]), np.array([1.0, 0, 0, 0]))).accepted
    assert e.update(SourceFrame(2, np.array([4.0, 0, 0]), np.array([1.0, 0, 0, 0]))).accepted


finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-2, 2))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(-10**6, 10**7), st.lists(finite_or_not, min_size=3, max_size=3),
                          st.lists(finite_or_not, min_size=4, max_size=4)), min_size=1, max_size=30))
def test_no_garbage_ever_becomes_a_published_pose(frames):
    # Whatever arrives, what the bridge would publish (estimates with a frame_utime) is finite
    # and its quaternion is of unit length with w >= 0.
    e = Estimator(SIM_FRAME)
    for stamp, pos, quat in frames:
        est = e.update(SourceFrame(stamp, np.array(pos), np.array(quat), frame="ned"))
        if est.frame_utime:
            m = est.to_lcm(123)
            values = [*m.pos, *m.quat, *m.vel, *m.omega]
            assert all(math.isfinite(v) for v in values)
            assert abs(math.sqrt(sum(q * q for q in m.quat)) - 1) < 1e-9 and m.quat[0] >= 0
    assert e.counters.accepted + e.counters.rejected == len(frames)


class _ListSource(PoseSource):
    kind = "test"

    def __init__(self):
        super().__init__()
        self.connected = True


class _Bus:
    def __init__(self):
        self.sent = []

    def publish(self, channel, msg):
        self.sent.append((channel, msg))


def test_bridge_counts_logs_once_and_reports_the_reason(caplog):
    from mocap_bridge.__main__ import Bridge
    from mocap_bridge.config import MocapConfig
    src, bus = _ListSource(), _Bus()
    bridge = Bridge(src, MocapConfig(calibration=SIM_FRAME), bus)
    bridge.handle_frames([ned_frame(truth(0.0), 10_000)])
    nan = [SourceFrame(20_000 + k, np.array([math.nan, 0, 0]), np.array([1.0, 0, 0, 0]), frame="ned")
           for k in range(200)]
    far = SourceFrame(30_000, np.array([5000.0, 0, 0]), np.array([1.0, 0, 0, 0]), frame="ned")
    with caplog.at_level("WARNING", logger="mocap_bridge"):
        for f in nan:
            bridge.handle_frames([f])
            bridge.log_bad_input(now=0.0)
        bridge.handle_frames([far])
        src.stats.count("ignored", "MAVLink message from another system or component", "from system 7")
        bridge.handle_frames([])
        bridge.log_bad_input(now=0.0)
    lines = [r.getMessage() for r in caplog.records]
    assert sum("non-finite" in t for t in lines) == 1          # 200 NaN frames, one line
    assert sum("out of range" in t for t in lines) == 1 and sum("system 7" in t for t in lines) == 1
    with caplog.at_level("WARNING", logger="mocap_bridge"):
        bridge.log_bad_input(now=10.0)
        bridge.log_bad_input(now=11.0)                          # nothing new: no second summary
    summaries = [r.getMessage() for r in caplog.records if "since the last summary" in r.getMessage()]
    assert len(summaries) == 1 and "201 rejected" in summaries[0] and "1 ignored" in summaries[0]
    bridge.publish_status()
    status = [m for ch, m in bus.sent if ch == "MOCAP_STATUS"][-1]
    assert status.rejected == 201 and status.ignored == 1 and "system 7" in status.last_rejected
    poses = [m for ch, m in bus.sent if ch == "BODY_POSE"]
    assert len(poses) == 202 and all(np.isfinite(m.pos).all() for m in poses)
    assert all(m.pos == poses[0].pos for m in poses)           # the held good pose, never garbage


def test_source_and_estimator_settings_checked():
    assert MavlinkSourceConfig.from_table({}).listen == MavlinkSourceConfig.listen
    with pytest.raises(ConfigError, match="unknown key"):
        MavlinkSourceConfig.from_table({"lisen": "127.0.0.1:1"})
    with pytest.raises(ConfigError, match="system_id"):
        MavlinkSourceConfig.from_table({"system_id": "one"})
    with pytest.raises(ConfigError, match="0..255"):
        MavlinkSourceConfig.from_table({"system_id": 300})
    with pytest.raises(ConfigError, match="body"):
        MotionCaptureSourceConfig.from_table("vicon", {"hostname": "h"})
    c = MotionCaptureSourceConfig.from_table("mock", {"rigid_bodies": "dog(0,0,0,1,0,0,0)"})
    assert c.hostname == "" and c.extra == {"rigid_bodies": "dog(0,0,0,1,0,0,0)"}
    for bad in ({"rate_hz": math.nan}, {"max_missed": 2.5}, {"max_speed": "fast"}, {"max_range_m": 0.0},
                {"recover_frames": True}):
        with pytest.raises(ConfigError, match="estimator"):
            EstimatorConfig.from_dict(bad, "[estimator]")


def test_command_line_defaults_come_from_the_config_dataclasses():
    from common.config import DEFAULT_MAVLINK
    from mocap_bridge.__main__ import build_config
    import argparse
    assert MavlinkSourceConfig.listen == DEFAULT_MAVLINK
    none = dict(source=None, listen=None, system_id=None, hostname=None, body=None, rate=None, max_missed=None)
    vicon = REPO / "config" / "mocap_vicon.toml"
    cfg = build_config(argparse.Namespace(config=str(vicon), **{**none, "source": "mavlink"}))
    assert cfg.source == {"type": "mavlink"} and cfg.estimator.rate_hz == 100.0
    cfg = build_config(argparse.Namespace(config=str(vicon), **{**none, "rate": 50.0}))
    assert cfg.estimator.rate_hz == 50.0 and cfg.estimator.max_missed == 5


def test_a_backlog_after_a_stall_publishes_only_its_newest_pose():
    """A stalled bridge finds a second of frames waiting: the old ones go through the
    estimator but are not published, or the executor would take a 1 s old pose as fresh."""
    from mocap_bridge.__main__ import Bridge
    from mocap_bridge.config import MocapConfig
    src, bus = _ListSource(), _Bus()
    bridge = Bridge(src, MocapConfig(calibration=SIM_FRAME), bus)
    backlog = [ned_frame(truth(0.01 * k), 10_000 * (k + 1)) for k in range(100)]
    bridge.handle_frames(backlog)
    poses = [m for ch, m in bus.sent if ch == "BODY_POSE"]
    assert len(poses) == 1
    newest = truth(0.99)
    np.testing.assert_allclose(poses[0].pos, newest.pos, atol=1e-6)
    assert bridge.est.counters.frames == 100
