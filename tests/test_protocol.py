"""MIT-mode CAN protocol: golden vectors from the firmware formula and round trips."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import mit_protocol as mp

MINI_CHEETAH = mp.ValueRanges()   # p +-12.5, v +-50, kp 0..500, kd 0..5, t +-18


def test_zero_command_golden():
    assert mp.pack_command(0, 0, 0, 0, 0, MINI_CHEETAH).hex(" ") == "7f ff 7f f0 00 00 07 ff"


def test_golden_vectors_from_firmware_formula():
    # Computed by hand from u = int((x - min) * (2^bits - 1) / (max - min)).
    # p = 12.5 -> 65535 (ff ff); v = -50 -> 0; kp = 500 -> 4095; kd = 0 -> 0; t = 18 -> 4095.
    assert mp.pack_command(12.5, -50, 500, 0, 18, MINI_CHEETAH).hex(" ") == "ff ff 00 0f ff 00 0f ff"
    # p = -12.5 -> 0; v = 50 -> fff; kp = 0; kd = 5 -> fff; t = -18 -> 0.
    assert mp.pack_command(-12.5, 50, 0, 5, -18, MINI_CHEETAH).hex(" ") == "00 00 ff f0 00 ff f0 00"
    # p = 1.0 -> int(13.5 * 65535 / 25) = 35388 = 0x8a3c; kp = 10 -> int(10 * 4095 / 500) = 81 = 0x051
    assert mp.pack_command(1.0, 0, 10, 0, 0, MINI_CHEETAH).hex(" ") == "8a 3c 7f f0 51 00 07 ff"
    # Reply from actuator 3 at p = 1.0, v = 0, t = 0.
    assert mp.pack_reply(3, 1.0, 0, 0, MINI_CHEETAH).hex(" ") == "03 8a 3c 7f f7 ff"


def test_special_frames():
    assert mp.ENTER_MOTOR_MODE.hex() == "fffffffffffffffc"
    assert mp.classify(mp.EXIT_MOTOR_MODE) == "exit"
    assert mp.classify(mp.SET_ZERO) == "zero"
    assert mp.classify(mp.pack_command(0, 0, 0, 0, 0, MINI_CHEETAH)) == "command"
    with pytest.raises(mp.ProtocolError):
        mp.classify(b"\x01\x02")


def test_clamps_before_packing():
    assert mp.pack_command(99, 0, 0, 0, 0, MINI_CHEETAH) == mp.pack_command(12.5, 0, 0, 0, 0, MINI_CHEETAH)
    assert mp.pack_command(0, 0, -3, 0, 0, MINI_CHEETAH) == mp.pack_command(0, 0, 0, 0, 0, MINI_CHEETAH)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_never_packs(bad):
    with pytest.raises(mp.ProtocolError):
        mp.pack_command(bad, 0, 0, 0, 0, MINI_CHEETAH)
    with pytest.raises(mp.ProtocolError):
        mp.pack_command(0, 0, 0, 0, bad, MINI_CHEETAH)


def within(r):
    return st.floats(r[0], r[1], allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_command_roundtrip_within_one_quantum(data):
    r = MINI_CHEETAH
    x = [data.draw(within(getattr(r, f))) for f in ("p", "v", "kp", "kd", "t")]
    y = mp.unpack_command(mp.pack_command(*x, r), r)
    for f, bits, a, b in zip(("p", "v", "kp", "kd", "t"), (16, 12, 12, 12, 12), x, y):
        assert abs(a - b) <= mp.quantum(*getattr(r, f), bits) * (1 + 1e-9), f


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 255), st.data())
def test_reply_roundtrip_within_one_quantum(aid, data):
    r = mp.ValueRanges(p=(-4.0, 4.0), v=(-30, 30), kp=(0, 50), kd=(0, 2), t=(-2, 2))
    p, v, t = (data.draw(within(getattr(r, f))) for f in ("p", "v", "t"))
    aid2, p2, v2, t2 = mp.unpack_reply(mp.pack_reply(aid, p, v, t, r), r)
    assert aid2 == aid
    assert abs(p - p2) <= mp.quantum(*r.p, 16) * (1 + 1e-9)
    assert abs(v - v2) <= mp.quantum(*r.v, 12) * (1 + 1e-9)
    assert abs(t - t2) <= mp.quantum(*r.t, 12) * (1 + 1e-9)


def test_bad_frames_rejected():
    with pytest.raises(mp.ProtocolError):
        mp.unpack_command(b"\x00" * 7, MINI_CHEETAH)
    with pytest.raises(mp.ProtocolError):
        mp.unpack_command(mp.ENTER_MOTOR_MODE, MINI_CHEETAH)
    with pytest.raises(mp.ProtocolError):
        mp.unpack_reply(b"\x01" * 8, MINI_CHEETAH)
    with pytest.raises(mp.ProtocolError):
        mp.ValueRanges(p=(1.0, -1.0))
