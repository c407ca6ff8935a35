"""Robot driver core (robot_driver/driver.py): validation, watchdog, frames, replies, faults.

Pure: time is passed in, frames come back as values; no sockets here.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import mit_protocol as mp
from common.config import load_actuators
from common.model import load_model, standing_pose
from lcmtypes import joint_command_t
from robot_driver.driver import (FAULT_ACTUATOR, FAULT_DISABLED, FAULT_NO_REPLY, FAULT_OUT_OF_RANGE,
                                 Driver, DriverConfig)

TABLE = load_actuators()
MODEL = load_model()
WALL0 = 1_700_000_000_000_000   # wall clock utime at now = 0


def wall(now):
    return WALL0 + int(now * 1e6)


def command(now, mode=joint_command_t.MODE_PD, q=None, kp=7.5, kd=0.3, tau=0.0, seq=0, qd=0.0):
    c = joint_command_t()
    c.utime, c.seq, c.mode = wall(now), seq, mode
    c.q_des = list(standing_pose() if q is None else q)
    c.qd_des = [qd] * 12
    c.kp, c.kd, c.tau_ff = [kp] * 12, [kd] * 12, [tau] * 12
    return c


def started_driver(cfg=DriverConfig(), table=TABLE):
    d = Driver(table, cfg)
    d.enter_frames(0.0)
    for a in table.actuators:
        d.on_frame(a.bus, 0, mp.pack_reply(a.can_id, 0.0, 0.0, 0.0, a.ranges), 0.001)
    d.started = True
    return d


def reply_all(d, now, q=None, skip=()):
    q = np.zeros(12) if q is None else q
    for a in d.acts:
        if a.joint not in skip:
            d.on_frame(a.bus, 0, mp.pack_reply(a.can_id, a.to_motor(q[a.joint]), 0.0, 0.0, a.ranges), now)


def decoded(frames):
    by_id = {a.can_id: a for a in TABLE.actuators}
    return [mp.unpack_command(f.data, by_id[f.can_id].ranges) for f in frames]


def test_enable_requires_reply():
    d = Driver(TABLE)
    frames = d.enter_frames(0.0)
    assert [f.data for f in frames] == [mp.ENTER_MOTOR_MODE] * 12
    assert [f.can_id for f in frames] == list(range(1, 13))
    assert not d.enabled.any()
    a = TABLE.actuators[4]
    d.on_frame(a.bus, 0, mp.pack_reply(a.can_id, 0, 0, 0, a.ranges), 0.002)
    assert d.enabled.tolist() == [i == 4 for i in range(12)]
    # before start-up is complete, commands send nothing
    assert d.on_command(command(0.003), 0.003, wall(0.003)) == []


def test_valid_pd_command_one_frame_per_actuator():
    d = started_driver()
    q = standing_pose()
    frames = d.on_command(command(0.01, q=q, kp=7.5, kd=0.32, tau=0.1), 0.01, wall(0.01))
    assert len(frames) == 12 and sorted(f.can_id for f in frames) == list(range(1, 13))
    for a, (p, v, kp, kd, t) in zip(TABLE.actuators, decoded(frames)):
        assert abs(p - a.to_motor(q[a.joint])) <= mp.quantum(*a.ranges.p, 16)
        assert abs(kp - 7.5) <= mp.quantum(*a.ranges.kp, 12)
        assert abs(kd - 0.32) <= mp.quantum(*a.ranges.kd, 12)
        assert abs(t - 0.1) <= mp.quantum(*a.ranges.t, 12)
    assert d.watchdog == "ok" and d.out_mode == joint_command_t.MODE_PD


def test_limp_and_damp_modes():
    d = started_driver()
    limp = decoded(d.on_command(command(0.01, mode=joint_command_t.MODE_LIMP), 0.01, wall(0.01)))
    for p, v, kp, kd, t in limp:
        assert kp == 0 and kd == 0 and abs(t) < 1e-3 and abs(p) < 1e-3
    damp = decoded(d.on_command(command(0.02, mode=joint_command_t.MODE_DAMP, kp=7.5, kd=0.5), 0.02, wall(0.02)))
    for p, v, kp, kd, t in damp:
        assert kp == 0 and abs(kd - 0.5) < 1e-3 and abs(t) < 1e-3
    # damp with kd 0 uses the driver's damping gain: damping must damp
    damp0 = decoded(d.on_command(command(0.03, mode=joint_command_t.MODE_DAMP, kd=0.0), 0.03, wall(0.03)))
    assert all(abs(kd - 0.3) < 1e-3 and kp == 0 for _, _, kp, kd, _ in damp0)


BAD_FIELDS = [("q_des", 5, math.nan, "non-finite"), ("qd_des", 5, math.inf, "non-finite"),
              ("kp", 5, -math.inf, "non-finite"), ("kd", 5, math.nan, "non-finite"),
              ("tau_ff", 5, math.nan, "non-finite"), ("kp", 5, -1.0, "negative gain"),
              ("kd", 0, -0.1, "negative gain"),
              ("kp", 5, 50.5, "gain out of range"),        # the hip's kp range is 0..50
              ("kd", 7, 2.5, "gain out of range")]         # kd range 0..2


def bad_command(now, field, index=None, value=None):
    c = command(now)
    if index is None:
        setattr(c, field, value)
    else:
        arr = list(getattr(c, field))
        arr[index] = value
        setattr(c, field, arr)
    return c


def assert_treated_as_no_command(d, good_frames, bad, t_bad, reason):
    """The bad command is counted and changes nothing: the last valid command's frames keep
    going out, the watchdog damps and then goes limp as without commands."""
    n = d.c.commands_rejected
    assert d.on_command(bad, t_bad, wall(t_bad)) == []
    assert d.c.commands_rejected == n + 1 and d.c.commands_late == 0
    assert d.last_reject.startswith(reason + ":"), d.last_reject
    assert d.c.reject_reasons[reason] >= 1
    assert d.status(t_bad, wall(t_bad)).last_rejected == d.last_reject
    assert d.watchdog == "ok"
    frames = d.tick(t_bad + 0.005)              # keep-alive: the last valid command
    assert [f.data for f in frames] == [f.data for f in good_frames]
    frames = d.tick(0.01 + d.cfg.command_timeout_s + 0.001)
    assert d.watchdog == "damping" and len(frames) == 12
    for p, v, kp, kd, t in decoded(frames):
        assert kp == 0 and abs(kd - 0.3) < 1e-3
    d.tick(0.01 + d.cfg.limp_timeout_s + 0.001)
    assert d.watchdog == "limp"


@pytest.mark.parametrize("field,index,value,reason", BAD_FIELDS)
def test_bad_values_rejected_as_no_command(field, index, value, reason):
    d = started_driver()
    good = d.on_command(command(0.01), 0.01, wall(0.01))
    assert_treated_as_no_command(d, good, bad_command(0.02, field, index, value), 0.02, reason)
    # the next valid command resumes control
    t = 1.2
    d.on_command(command(t), t, wall(t))
    assert d.watchdog == "ok"


@pytest.mark.parametrize("field,value,reason", [
    ("mode", 7, "mode"), ("mode", -1, "mode"), ("mode", 1.0, "mode"), ("mode", True, "mode"),
    ("utime", -5, "utime"), ("seq", -1, "seq"), ("seq", 2.5, "seq"),
    ("q_des", [0.0] * 11, "shape"), ("kp", [[7.5] * 12], "shape"), ("kd", ["x"] * 12, "type")])
def test_bad_scalars_and_shapes_rejected_as_no_command(field, value, reason):
    d = started_driver()
    good = d.on_command(command(0.01), 0.01, wall(0.01))
    bad = bad_command(0.02, field, None, value)
    if field == "utime":
        assert d.on_command(bad, 0.02, 0) == [] and d.last_reject.startswith("utime:")
        return
    assert_treated_as_no_command(d, good, bad, 0.02, reason)


def test_bad_command_before_any_valid_one_leaves_the_driver_limp():
    d = started_driver()
    assert d.on_command(bad_command(0.01, "kp", 3, math.nan), 0.01, wall(0.01)) == []
    assert d.watchdog == "limp" and d.c.commands_rejected == 1
    for p, v, kp, kd, t in decoded(d.tick(0.02)):
        assert kp == 0 and kd == 0


def test_wrong_mode_rejected():
    d = started_driver()
    d.on_command(command(0.01, mode=7), 0.01, wall(0.01))
    assert d.c.commands_rejected == 1 and d.watchdog != "ok"


def test_late_and_out_of_order_commands():
    d = started_driver()
    cmd = command(0.0)
    d.on_command(cmd, 0.15, wall(0.15))         # stamped 150 ms ago: bound is 100 ms
    assert (d.c.commands_rejected, d.c.commands_late) == (1, 1)
    d.on_command(command(0.2), 0.21, wall(0.21))
    assert d.watchdog == "ok"
    d.on_command(command(0.19), 0.22, wall(0.22))  # older than the last accepted
    assert (d.c.commands_rejected, d.c.commands_late) == (2, 2)
    d.on_command(command(0.5), 0.22, wall(0.22))   # 280 ms in the future: bogus clock
    assert d.c.commands_late == 3


def test_nan_never_packs_anywhere():
    d = started_driver()
    bad = command(0.01)
    bad.q_des = [math.nan] * 12
    frames = d.on_command(bad, 0.01, wall(0.01))
    frames += d.tick(0.02) + d.tick(0.2) + d.tick(2.0)
    assert frames and all(len(f.data) == 8 for f in frames)   # every frame packed from finite values


def test_watchdog_damping_then_limp_then_resume():
    cfg = DriverConfig()
    d = started_driver(cfg)
    d.on_command(command(1.0), 1.0, wall(1.0))
    assert d.next_event(1.0) == pytest.approx(1.0 + cfg.round_s)   # the round's time-out
    d.tick(1.0 + cfg.round_s)
    assert d.next_event(1.0 + cfg.round_s) == pytest.approx(1.0 + cfg.period_s)
    d.tick(1.0 + cfg.period_s)                      # keep-alive round, still PD
    assert d.watchdog == "ok"
    t = 1.0 + cfg.period_s
    while d.watchdog == "ok":
        assert d.next_event(t) <= 1.05 + 1e-9    # the damping transition is an event
        t = d.next_event(t) + 1e-6
        frames = d.tick(t)
    assert 1.05 <= t <= 1.0501
    assert d.watchdog == "damping" and frames
    assert all(kp == 0 and kd > 0 for _, _, kp, kd, _ in decoded(frames))
    d.tick(1.9)
    assert d.watchdog == "damping"
    frames = d.tick(2.001)
    assert d.watchdog == "limp"
    assert all(kp == 0 and kd == 0 for _, _, kp, kd, _ in decoded(frames))
    # a stale command does not resume control; a fresh one does
    d.on_command(command(1.5), 2.1, wall(2.1))
    assert d.watchdog == "limp" and d.c.commands_late == 1
    d.on_command(command(2.2), 2.2, wall(2.2))
    assert d.watchdog == "ok"


def test_keepalive_without_commands():
    d = started_driver()
    sent = []
    t = 0.0
    while t < 0.5:
        sent += [t for f in d.tick(t)[:1]]
        t += 0.001
    gaps = np.diff(sent)
    assert len(sent) > 90 and gaps.max() < 0.05 / 2   # never near the firmware's 50 ms time-out


def test_joint_limit_clamp_before_range_clamp():
    d = started_driver()
    q = np.full(12, 10.0)                       # far outside every joint limit, inside p range +-12.5
    frames = d.on_command(command(0.01, q=q), 0.01, wall(0.01))
    for a, (p, *_rest) in zip(TABLE.actuators, decoded(frames)):
        assert abs(p - a.to_motor(MODEL.q_max[a.joint])) <= mp.quantum(*a.ranges.p, 16)
    frames = d.on_command(command(0.02, tau=50.0, qd=1e3), 0.02, wall(0.02))
    for a, (_p, v, _kp, _kd, t) in zip(TABLE.actuators, decoded(frames)):
        assert t <= MODEL.effort[a.joint] + 1e-3
        assert v <= MODEL.velocity[a.joint] + 0.02


def test_direction_and_zero_offset(tmp_path):
    text = (TABLE.source and open(TABLE.source).read())
    text = text.replace('name = "front_left_knee"\ncan_id = 3\ndirection = 1\nzero_offset = 0.0',
                        'name = "front_left_knee"\ncan_id = 3\ndirection = -1\nzero_offset = 0.25')
    path = tmp_path / "a.toml"
    path.write_text(text)
    table = load_actuators(path)
    a = table.actuators[2]
    assert a.direction == -1
    d = started_driver(table=table)
    frames = d.on_command(command(0.01, q=np.full(12, -1.0), tau=0.2), 0.01, wall(0.01))
    p, v, kp, kd, t = decoded([frames[2]])[0]
    assert abs(p - (-1) * (-1.0 - 0.25)) < 1e-3 and abs(t + 0.2) < 2e-3
    d.on_frame(a.bus, 0, mp.pack_reply(3, 1.25, 0.5, 0.1, a.ranges), 0.012)
    assert d.q[2] == pytest.approx(-1.0, abs=1e-3) and d.qd[2] == pytest.approx(-0.5, abs=0.02)
    assert d.tau[2] == pytest.approx(-0.1, abs=2e-3)


def test_round_closes_when_all_replied_and_state_reports_faults():
    d = started_driver()
    d.on_command(command(0.01), 0.01, wall(0.01))
    assert d.take_state(0.011, wall(0.011)) is None
    q = standing_pose()
    reply_all(d, 0.012, q)
    s = d.take_state(0.012, wall(0.012))
    assert s is not None and np.allclose(s.q, q, atol=1e-3) and s.fault == [0] * 12
    assert d.c.rounds == 1 and d.c.rounds_timed_out == 0


def test_silent_actuator_flagged_and_round_does_not_wait_for_it():
    cfg = DriverConfig()
    d = started_driver(cfg)
    t = 0.01
    faults = None
    while t < 0.2:
        d.on_command(command(t), t, wall(t))
        reply_all(d, t + 0.001, skip=(7,))
        s = d.take_state(t + 0.001, wall(t + 0.001))
        if s is not None and s.fault[7] & FAULT_NO_REPLY and faults is None:
            faults = t
        t += 0.01
    assert faults is not None and faults <= cfg.reply_timeout_s + 0.02
    # once flagged, rounds close as soon as the live 11 replied
    n_timed_out = d.c.rounds_timed_out
    d.on_command(command(0.3), 0.3, wall(0.3))
    reply_all(d, 0.301, skip=(7,))
    assert d.take_state(0.301, wall(0.301)) is not None and d.c.rounds_timed_out == n_timed_out


def test_round_timeout_publishes_partial_state():
    d = started_driver()
    d.on_command(command(0.01), 0.01, wall(0.01))
    reply_all(d, 0.011, skip=(0, 1))
    assert d.take_state(0.011, wall(0.011)) is None
    d.tick(0.01 + d.cfg.round_s + 1e-4)
    assert d.take_state(0.015, wall(0.015)) is not None and d.c.rounds_timed_out == 1


def test_out_of_range_and_pinned_replies():
    d = started_driver()
    a = TABLE.actuators[0]
    d.on_frame(a.bus, 0, mp.pack_reply(1, 1.5, 0, 0, a.ranges), 0.002)   # hip_roll limit 0.6
    assert d.faults(0.002)[0] & FAULT_OUT_OF_RANGE
    d.on_frame(a.bus, 0, mp.pack_reply(1, 99.0, 0, 0, a.ranges), 0.003)  # pinned at the range end
    assert d.faults(0.003)[0] & FAULT_ACTUATOR
    d.on_frame(a.bus, 0, mp.pack_reply(1, 0.1, 0, 0, a.ranges), 0.004)
    assert d.faults(0.004)[0] == 0


def test_disabled_actuator_retried():
    d = Driver(TABLE)
    d.enter_frames(0.0)
    reply_all(d, 0.001, skip=(3,))
    d.started = True
    assert d.faults(0.1)[3] & FAULT_DISABLED and d.faults(0.1)[3] & FAULT_NO_REPLY
    frames = d.tick(0.6)
    assert any(f.data == mp.ENTER_MOTOR_MODE and f.can_id == 4 for f in frames)
    a = TABLE.actuators[3]
    d.on_frame(a.bus, 0, mp.pack_reply(4, 0, 0, 0, a.ranges), 0.601)
    assert d.enabled[3]


def test_garbage_and_own_frames_ignored():
    d = started_driver()
    a = TABLE.actuators[0]
    before = d.q.copy()
    d.on_frame("main", 0, b"\x01\x02\x03", 0.01)                 # short reply
    d.on_frame("main", 0, bytes([99, 0, 0, 0, 0, 0]), 0.01)      # unknown actuator id
    d.on_frame("main", 0x555, b"\x00" * 8, 0.01)                 # nobody's id
    d.on_frame("main", 0, b"\x01" * 6, 0.01, is_extended=True)
    assert d.c.garbage_frames == 4
    d.on_frame("main", 1, mp.pack_command(0, 0, 0, 0, 0, a.ranges), 0.01)   # our own echo
    assert d.c.own_frames == 1 and d.c.garbage_frames == 4
    d.on_frame("main", 0, b"", 0.01, is_error=True)
    assert d.c.can_errors == 1
    assert np.array_equal(d.q, before)


def test_estop_latches_damping():
    d = started_driver()
    d.on_command(command(0.01), 0.01, wall(0.01))
    frames = d.on_estop(True, "test", 0.02)
    assert d.watchdog == "damping" and frames
    d.on_command(command(0.03), 0.03, wall(0.03))
    assert d.watchdog == "damping" and d.c.commands_rejected == 1
    d.on_estop(False, "", 0.04)
    assert d.watchdog == "damping"
    d.on_command(command(0.05), 0.05, wall(0.05))
    assert d.watchdog == "ok"


def test_status_counters():
    d = started_driver()
    d.on_command(command(0.01), 0.01, wall(0.01))
    d.on_sent(12)
    d.on_can_error(2)
    s = d.status(0.02, wall(0.02))
    assert (s.frames_sent, s.can_errors, s.commands_received, s.watchdog) == (12, 2, 1, "ok")
    assert s.enabled == [True] * 12 and s.mode == joint_command_t.MODE_PD


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=12, max_size=12),
       st.floats(-5, 60), st.floats(-1, 5))
def test_any_command_gives_packable_frames_within_limits(q, kp, kd):
    d = started_driver()
    frames = d.on_command(command(0.01, q=q, kp=kp, kd=kd), 0.01, wall(0.01))
    valid = all(math.isfinite(v) for v in q) and 0 <= kp <= 50 and 0 <= kd <= 2
    assert d.c.commands_rejected == (0 if valid else 1)
    assert len(frames) == (12 if valid else 0)
    for a, (p, _v, kp_, kd_, _t) in zip(TABLE.actuators, decoded(frames)):
        qj = a.from_motor(p)
        step = mp.quantum(*a.ranges.p, 16)
        assert MODEL.q_min[a.joint] - step <= qj <= MODEL.q_max[a.joint] + step
        assert a.ranges.kp[0] <= kp_ <= a.ranges.kp[1] and a.ranges.kd[0] <= kd_ <= a.ranges.kd[1]


def test_command_line_defaults_are_the_configs():
    from robot_driver.__main__ import build_parser, config_from_args
    assert config_from_args(build_parser().parse_args([])) == DriverConfig()
    cfg = config_from_args(build_parser().parse_args(["--command-timeout-ms", "80", "--rate", "100",
                                                      "--round-timeout-ms", "4"]))
    assert cfg == DriverConfig(command_timeout_s=0.08, rate_hz=100.0, round_timeout_s=0.004)
    with pytest.raises(ValueError, match="round_timeout_s"):
        config_from_args(build_parser().parse_args(["--round-timeout-ms", "-1"]))
