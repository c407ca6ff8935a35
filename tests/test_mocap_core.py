"""Mocap bridge cores: estimator (frames, outliers, drop-outs, velocity), calibration fit,
MAVLink decoding of bad input, configuration files. No sockets here."""

import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from common.frames import MocapFrame, Pose, quat_from_rpy, quat_multiply
from mocap_bridge.calibrate import CalibrationError, fit_rigid, load_points, write_calibration
from mocap_bridge.config import load_config
from mocap_bridge.estimator import Estimator, EstimatorConfig
from mocap_bridge.sources import SourceFrame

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


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.lists(st.floats(-3.2, 3.2), min_size=3, max_size=3),
       st.lists(st.floats(-3, 3), min_size=3, max_size=3), st.floats(-3.2, 3.2))
def test_estimator_conversion_is_mocapframe_ned_to_world(pos, rpy, cal_pos, cal_yaw):
    # The estimator's scalar fast path and common.frames must never drift apart.
    cal = Pose.from_xyz_yaw(*cal_pos, cal_yaw)
    ned = Pose(np.array(pos), quat_from_rpy(*rpy))
    a = Estimator(cal).to_world(ned.pos, ned.quat, frame="ned")
    b = MocapFrame(cal).ned_to_world(ned)
    np.testing.assert_allclose(a.pos, b.pos, atol=1e-9)
    assert min(np.abs(a.quat - b.quat).max(), np.abs(a.quat + b.quat).max()) < 1e-9
