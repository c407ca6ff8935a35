"""Unit tests of the simulator bridge's pure cores: actuator firmware, mocap, world, config."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import mit_protocol as mit
from common.config import load_actuators
from common.errors import ConfigError, TerrainError
from common.frames import Pose, quat_from_rpy, quat_to_rpy
from common.model import load_model
from common.terrain import HeightMap, load_terrain
from sim_bridge.actuators import ActuatorBank, ActuatorFaults
from sim_bridge.config import MocapConfig, SimConfig, load_sim_config
from sim_bridge.mocap import MavlinkEncoder, MocapEmulator, mavlink_module
from sim_bridge.world import hfield_from_heightmap, standing_height, standing_start

TABLE = load_actuators()
EFFORT = load_model().effort
Q0 = np.zeros(12)


def bank(**kw):
    return ActuatorBank(TABLE, EFFORT, **kw)


def cmd(j, p=0.0, v=0.0, kp=0.0, kd=0.0, t=0.0):
    return mit.pack_command(p, v, kp, kd, t, TABLE.actuators[j].ranges)


def test_not_in_motor_mode_gives_no_torque_but_replies():
    b = bank()
    reply = b.handle_frame("main", 1, cmd(0, t=0.5), 0.0, Q0, Q0)
    assert reply is not None and mit.unpack_reply(reply, TABLE.actuators[0].ranges)[0] == 1
    assert b.update(0.001, Q0, Q0)[0] == 0.0


def test_motor_mode_pd_and_clamp():
    b = bank()
    b.handle_frame("main", 1, mit.ENTER_MOTOR_MODE, 0.0, Q0, Q0)
    b.handle_frame("main", 1, cmd(0, p=0.1, kp=5.0, kd=0.5, t=0.05), 0.0, Q0, Q0)
    q, qd = Q0.copy(), Q0.copy()
    qd[0] = 0.2
    tau = b.update(0.002, q, qd)
    kp, kd, tff = b.kp[0], b.kd[0], b.t_ff[0]
    assert tau[0] == pytest.approx(kp * (b.p_des[0] - 0) + kd * (b.v_des[0] - 0.2) + tff)
    assert tau[0] == pytest.approx(5.0 * 0.1 - 0.5 * 0.2 + 0.05, abs=0.01)
    b.handle_frame("main", 3, mit.ENTER_MOTOR_MODE, 0.0, Q0, Q0)          # knee: 0.613 N m peak
    b.handle_frame("main", 3, cmd(2, p=3.0, kp=40.0), 0.0, Q0, Q0)
    assert b.update(0.004, q, qd)[2] == pytest.approx(EFFORT[2])
    b.handle_frame("main", 3, mit.EXIT_MOTOR_MODE, 0.0, Q0, Q0)
    assert b.update(0.006, q, qd)[2] == 0.0


def test_timeout_goes_limp_until_next_command():
    b = bank(timeout_s=0.05)
    b.handle_frame("main", 2, mit.ENTER_MOTOR_MODE, 0.0, Q0, Q0)
    b.handle_frame("main", 2, cmd(1, t=0.3), 0.0, Q0, Q0)
    assert b.update(0.04, Q0, Q0)[1] == pytest.approx(0.3, abs=0.002)
    assert b.update(0.052, Q0, Q0)[1] == 0.0
    assert b.counters["timeouts"] == 1
    assert b.update(0.06, Q0, Q0)[1] == 0.0                     # stays limp
    b.handle_frame("main", 2, cmd(1, t=0.3), 0.07, Q0, Q0)
    assert b.update(0.072, Q0, Q0)[1] == pytest.approx(0.3, abs=0.002)


def test_reply_direction_zero_offset_and_set_zero():
    b = bank()
    b.direction[4] = -1
    q = Q0.copy()
    q[4] = 0.7
    r = b.handle_frame("main", 5, mit.SET_ZERO, 0.0, q, Q0)
    _, p, _, _ = mit.unpack_reply(r, TABLE.actuators[4].ranges)
    assert p == pytest.approx(0.0, abs=1e-3)                    # the current position is zero now
    q[4] = 0.8
    _, p, _, _ = mit.unpack_reply(b.reply(4, q, Q0), TABLE.actuators[4].ranges)
    assert p == pytest.approx(-0.1, abs=1e-3)


def test_bad_frames_counted_and_ignored():
    b = bank()
    assert b.handle_frame("main", 1, b"\x01\x02\x03", 0.0, Q0, Q0) is None
    assert b.handle_frame("main", 1, cmd(0), 0.0, Q0, Q0, is_extended=True) is None
    assert b.handle_frame("main", 1, b"", 0.0, Q0, Q0, is_remote=True) is None
    assert b.handle_frame("main", 99, cmd(0), 0.0, Q0, Q0) is None
    assert b.handle_frame("other", 1, cmd(0), 0.0, Q0, Q0) is None
    assert b.handle_frame("main", 0, b"\x01" * 6, 0.0, Q0, Q0) is None   # a reply heard back
    c = b.counters
    assert (c["malformed"], c["unknown_id"], c["host_frames"], c["replies"]) == (3, 2, 1, 0)


def test_faults_drop_and_dead():
    b = bank(faults=ActuatorFaults(can_drop=1.0))
    assert b.handle_frame("main", 1, cmd(0), 0.0, Q0, Q0) is None and b.counters["dropped_in"] == 1
    b = bank(faults=ActuatorFaults(can_drop=0.3), rng=np.random.default_rng(1))
    n = sum(b.handle_frame("main", 1, cmd(0), 0.0, Q0, Q0) is not None for _ in range(2000))
    assert 0.4 < n / 2000 < 0.58                                # 0.7 * 0.7 = 0.49
    b = bank(faults=ActuatorFaults(dead=(3,), dead_after=1.0))
    assert b.handle_frame("main", 4, cmd(3), 0.5, Q0, Q0) is not None
    assert b.handle_frame("main", 4, cmd(3), 1.5, Q0, Q0) is None


# ------------------------------------------------------------------ mocap

def test_mocap_rate_latency_and_round_trip():
    cfg = MocapConfig(rate_hz=100.0, latency_s=0.02)
    m = MocapEmulator(cfg)
    body = Pose(np.array([0.3, 0.2, 0.15]), quat_from_rpy(0.05, -0.02, 0.7))
    sent = []
    for k in range(1001):                                       # 1 s at 1 ms
        t = k * 0.001
        if m.due(t):
            m.sample(t, body)
        sent += [(t, p) for p in m.pop_ready(t)]
    assert len(sent) == 99                                      # 101 samples, 2 still in flight
    for t, p in sent:
        assert t == pytest.approx(p.sample_time + 0.02, abs=1e-6)
        w = m.to_world(p)
        assert np.allclose(w.pos, body.pos, atol=1e-12)
        assert abs(np.dot(w.quat, body.quat)) == pytest.approx(1.0, abs=1e-12)
    ned = sent[0][1]
    assert ned.pos[2] == pytest.approx(-0.15)                   # NED z is down
    assert not np.allclose(ned.pos[:2], body.pos[:2])           # mocap frame is not the world


def test_mocap_noise_and_dropouts():
    m = MocapEmulator(MocapConfig(noise_pos=0.002, noise_rot=0.01, dropout=0.1, dropout_frames=3),
                      np.random.default_rng(3))
    body = Pose(np.array([0.3, 0.2, 0.15]), quat_from_rpy(0.0, 0.0, 0.3))
    errs, rot = [], []
    for k in range(3000):
        p = m.sample(k * 0.01, body)
        if p is not None:
            w = m.to_world(p)
            errs.append(w.pos - body.pos)
            rot.append(quat_to_rpy(w.quat) - quat_to_rpy(body.quat))
    errs = np.array(errs)
    assert np.std(errs) == pytest.approx(0.002, rel=0.15)
    assert np.std(np.array(rot)) == pytest.approx(0.01, rel=0.2)
    lost = 1 - len(errs) / 3000
    assert 0.15 < lost < 0.35                                   # ~0.1 * 3 frames / (1 + 0.2)


@settings(max_examples=50, deadline=None)
@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 1), st.floats(-0.5, 0.5),
       st.floats(-0.5, 0.5), st.floats(-3.1, 3.1), st.floats(-3.1, 3.1))
def test_ned_round_trip(x, y, z, roll, pitch, yaw, frame_yaw):
    m = MocapEmulator(MocapConfig(frame_pos=(1.0, -2.0, 0.1), frame_yaw=frame_yaw))
    body = Pose(np.array([x, y, z]), quat_from_rpy(roll, pitch, yaw))
    w = m.to_world(m.sample(0.0, body))
    assert np.allclose(w.pos, body.pos, atol=1e-9)
    assert abs(np.dot(w.quat, body.quat)) == pytest.approx(1.0, abs=1e-9)


def test_mavlink_encoding_keeps_covariance_and_ids():
    m = MocapEmulator()
    p = m.sample(0.5, Pose(np.array([0.3, 0.2, 0.15]), quat_from_rpy(0, 0, 0.2)), stamp_us=123456)
    buf = MavlinkEncoder(7, 197).encode(p)
    mav = mavlink_module().MAVLink(None)
    msg = mav.parse_char(buf)
    assert msg.get_type() == "ATT_POS_MOCAP" and msg.time_usec == 123456
    assert msg.get_srcSystem() == 7 and msg.get_srcComponent() == 197
    assert math.isnan(msg.covariance[0])
    assert msg.z == pytest.approx(p.pos[2], abs=1e-6)


# ------------------------------------------------------------------ world, config

def test_hfield_layout_matches_heightmap():
    x = np.linspace(0, 0.6, 61)
    y = np.linspace(0, 0.3, 31)
    z = 0.1 * y[:, None] + 0.02 * x[None, :]                   # rises along y faster than x
    hf = hfield_from_heightmap(HeightMap(x, y, z), 0.01, 0.05)
    zs = hf.elevation * hf.size[2] + hf.centre[2]
    assert zs.shape == (31, 61)
    assert np.allclose(zs, z, atol=1e-6)                       # row 0 at -y, column 0 at -x
    assert hf.size[:2] == pytest.approx((0.3, 0.15))
    assert hf.centre[:2] == pytest.approx((0.3, 0.15))


def test_standing_start_and_bad_starts():
    s = standing_start(load_terrain("flat"), 0.3, 0.3, 0.0)
    assert s.body.pos[2] == pytest.approx(0.145, abs=0.002) == standing_height()
    assert np.allclose(s.q, load_model().q_stand, atol=1e-6)
    rocks = standing_start(load_terrain("rocks1"), 0.3, 0.3, 0.5)
    assert rocks.body.pos[2] == pytest.approx(rocks.ground.mean() + standing_height())
    with pytest.raises(TerrainError, match="off terrain"):
        standing_start(load_terrain("flat"), 0.05, 0.3, 0.0)


def test_config_unknown_and_bad_keys(tmp_path):
    assert load_sim_config().mocap.frame_pos == (2.0, 1.0, 0.0)
    bad = tmp_path / "s.toml"
    bad.write_text("[mocap]\nrate = 100\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_sim_config(bad)
    bad.write_text("[mocapp]\n")
    with pytest.raises(ConfigError, match="unknown section"):
        load_sim_config(bad)
    bad.write_text("[faults]\ncan_drop = 2.0\n")
    with pytest.raises(ConfigError, match="probability"):
        load_sim_config(bad)
    bad.write_text("[faults]\ndead_actuators = ['front_left_elbow']\n")
    with pytest.raises(ConfigError, match="front_left_elbow"):
        load_sim_config(bad)
    with pytest.raises(ConfigError):
        SimConfig().replace("physics", timestep=0.01)


def test_simcore_in_process_stands_with_can_bytes():
    from sim_bridge.core import SimCore
    core = SimCore.build("flat")
    s0 = core.start_pose
    for a in TABLE.actuators:
        assert core.handle_can(a.can_id, mit.ENTER_MOTOR_MODE) is not None
    for k in range(500):                                        # 1 s at 100 Hz commands
        if k % 5 == 0:
            for a in TABLE.actuators:
                core.handle_can(a.can_id, mit.pack_command(a.to_motor(s0.q[a.joint]), 0, 7.5, 0.32, 0,
                                                           a.ranges))
        core.step()
    s = core.state()
    assert abs(s.pos[2] - s0.body.pos[2]) < 0.01
    assert s.foot_force[:, 2].sum() == pytest.approx(load_model().total_mass * 9.81, rel=0.05)
    assert s.contact.all()
    assert len(core.pop_mocap()) == 101 and len(core.pop_states()) == 201


def _contact_forces_loop(world):
    """Reference: the force of the terrain on each leg, contact by contact (mj_contactForce)."""
    import mujoco
    m, d = world.model, world.data
    force, contact, f6 = np.zeros((4, 3)), np.zeros(4, bool), np.zeros(6)
    legs = world.leg_of_geom[d.contact.geom] if d.ncon else np.zeros((0, 2), int)
    for i in np.flatnonzero((legs >= 0).any(axis=1)):
        mujoco.mj_contactForce(m, d, int(i), f6)
        f = d.contact.frame[i].reshape(3, 3).T @ f6[:3]     # what geom1 exerts on geom2
        l1, l2 = legs[i]
        if l2 >= 0:
            force[l2] += f
            contact[l2] = True
        if l1 >= 0:
            force[l1] -= f
            contact[l1] = True
    return force, contact


@pytest.mark.parametrize("terrain", ["flat", "steps1"])
def test_fast_paths_match_the_reference_computations(terrain):
    """The per-step and per-sample fast paths compute what the plain versions compute:
    contact forces (cfrc_ext vs a loop over contacts), SIM_STATE bytes, batched frames."""
    from sim_bridge.core import SimCore
    core = SimCore.build(terrain)
    twin = SimCore.build(terrain)
    s0 = core.start_pose
    for c in (core, twin):
        for a in TABLE.actuators:
            c.handle_can(a.can_id, mit.ENTER_MOTOR_MODE)
    for k in range(600):
        if k % 5 == 0:
            kp = 7.5 if k < 400 else 1.0                      # then sag: more contacts
            frames = [("main", a.can_id, mit.pack_command(a.to_motor(s0.q[a.joint]), 0, kp, 0.32, 0,
                                                          a.ranges), False, False, False)
                      for a in TABLE.actuators]
            replies = core.handle_frames(frames)
            assert replies == [("main", twin.handle_can(f[1], f[2])) for f in frames]
        core.step()
        twin.step()
        if k % 13 == 0:
            f_ref, c_ref = _contact_forces_loop(core.world)
            f, c = core.world.contact_forces()
            assert (c == c_ref).all()
            assert np.allclose(f, f_ref, atol=1e-9)
    assert np.array_equal(core.state().q, twin.state().q)         # batched = one by one
    from lcmtypes import sim_state_t
    for s in core.pop_states()[-5:]:
        m = sim_state_t.decode(s.encode())
        assert m.utime == s.utime and m.sim_time == s.state.time
        assert np.array_equal(m.q, s.state.q) and np.array_equal(m.foot_pos, s.state.foot_pos)
        assert list(m.contact) == [bool(c) for c in s.state.contact]


def test_mocap_packets_are_the_frames_ned_conversion():
    rng = np.random.default_rng(3)
    for yaw in (0.0, 1.2, -2.9):
        emu = MocapEmulator(MocapConfig(frame_yaw=yaw, frame_pos=(0.4, -1.0, 0.1)))
        for k in range(50):
            body = Pose(rng.normal(size=3), quat_from_rpy(*rng.uniform(-3, 3, 3)))
            pkt = emu.sample(k * emu.period, body)
            ref = emu.frame.world_to_ned(body)
            assert np.allclose(pkt.pos, ref.pos, atol=1e-12) and np.allclose(pkt.q, ref.quat, atol=1e-12)
            assert pkt.q[0] >= 0
            back = emu.to_world(pkt)
            assert np.allclose(back.pos, body.pos, atol=1e-12)
            assert abs(abs(np.dot(back.quat, body.quat)) - 1) < 1e-12


def test_reply_packing_matches_protocol():
    b = bank()
    rng = np.random.default_rng(4)
    for _ in range(200):
        q, qd = rng.uniform(-15, 15, 12), rng.uniform(-40, 40, 12)
        b.tau = rng.uniform(-3, 3, 12)
        for j, a in enumerate(TABLE.actuators):
            d = b.direction[j]
            assert b.reply(j, q, qd) == mit.pack_reply(a.can_id, d * (q[j] - b.zero_offset[j]),
                                                       d * qd[j], d * b.tau[j], a.ranges)


def test_shipped_config_restates_the_dataclass_defaults():
    """config/sim_bridge.toml documents the defaults; the dataclasses are the only source."""
    import dataclasses
    shipped = load_sim_config()
    assert dataclasses.replace(shipped, source="<defaults>") == SimConfig()


def test_start_pose_from_config(tmp_path):
    from sim_bridge.core import SimCore
    path = tmp_path / "sim.toml"
    path.write_text("[start]\nx = 0.5\ny = 0.25\nyaw = 0.1\n")
    cfg = load_sim_config(path)
    assert cfg.start.pose == (0.5, 0.25, 0.1)
    core = SimCore.build("flat", config=cfg)
    assert np.allclose(core.start_pose.body.pos[:2], [0.5, 0.25], atol=0.02)
    path.write_text("[start]\ny = \"middle\"\n")
    with pytest.raises(ConfigError, match="start.y"):
        load_sim_config(path)
