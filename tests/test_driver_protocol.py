"""MIT-mode frames as the driver uses them: golden vectors with the project's own ranges.

Extends tests/test_protocol.py (the mini-cheetah ranges): the values here are computed by
hand from the firmware formula u = int((x - min) * (2^bits - 1) / (max - min)).
"""

import pytest

from common import mit_protocol as mp
from common.config import load_actuators

TABLE = load_actuators()
HIP = TABLE.actuators[1].ranges     # p +-12.5, v +-30, kp 0..50, kd 0..2, t +-2
KNEE = TABLE.actuators[2].ranges    # t +-1.2


def test_project_ranges_are_what_the_vectors_assume():
    assert (HIP.p, HIP.v, HIP.kp, HIP.kd, HIP.t) == ((-12.5, 12.5), (-30, 30), (0, 50), (0, 2), (-2, 2))
    assert KNEE.t == (-1.2, 1.2)


def test_command_golden_bdi_walking_gains():
    # p 1.0 -> int(13.5 * 65535 / 25) = 35388 = 8a3c; v 0 -> int(30 * 4095 / 60) = 2047 = 7ff;
    # kp 7.5 -> int(7.5 * 4095 / 50) = 614 = 266; kd 0.32 -> int(0.32 * 4095 / 2) = 655 = 28f;
    # t 0.1 -> int(2.1 * 4095 / 4) = 2149 = 865.
    assert mp.pack_command(1.0, 0, 7.5, 0.32, 0.1, HIP).hex(" ") == "8a 3c 7f f2 66 28 f8 65"


def test_limp_and_damping_frames_golden():
    # limp: all values zero -> p 7fff, v 7ff, kp 0, kd 0, t 7ff
    assert mp.pack_command(0, 0, 0, 0, 0, HIP).hex(" ") == "7f ff 7f f0 00 00 07 ff"
    # damping kd 0.3 -> int(0.3 * 4095 / 2) = 614 = 266
    assert mp.pack_command(0, 0, 0, 0.3, 0, HIP).hex(" ") == "7f ff 7f f0 00 26 67 ff"


def test_reply_golden_vectors():
    # id 5, p -1.0 -> int(11.5 * 65535 / 25) = 30146 = 75c2; v 2.0 -> int(32 * 4095 / 60) = 2184 = 888;
    # t -0.5 -> int(1.5 * 4095 / 4) = 1535 = 5ff
    frame = mp.pack_reply(5, -1.0, 2.0, -0.5, HIP)
    assert frame.hex(" ") == "05 75 c2 88 85 ff"
    aid, p, v, t = mp.unpack_reply(frame, HIP)
    assert aid == 5
    assert p == pytest.approx(30146 * 25 / 65535 - 12.5)
    assert v == pytest.approx(2184 * 60 / 4095 - 30)
    assert t == pytest.approx(1535 * 4 / 4095 - 2)
    # knee torque range +-1.2: t 0.25 -> int(1.45 * 4095 / 2.4) = 2474 = 9aa
    assert mp.pack_reply(3, 0.0, 0.0, 0.25, KNEE).hex(" ") == "03 7f ff 7f f9 aa"


def test_reply_codes_and_pinned_golden():
    # "05 75 c2 88 85 ff": id 5, p 75c2, v 888, t 5ff (the frame of test_reply_golden_vectors).
    assert mp.reply_codes(bytes.fromhex("0575c28885ff")) == (5, 0x75C2, 0x888, 0x5FF)
    assert not mp.reply_pinned(bytes.fromhex("0575c28885ff"))
    # p beyond +12.5 clamps to ffff; v below -30 clamps to 000: neither is a measurement.
    assert mp.pack_reply(5, 99.0, 0.0, 0.0, HIP).hex(" ") == "05 ff ff 7f f7 ff"
    assert mp.reply_pinned(bytes.fromhex("05ffff7ff7ff"))
    assert mp.pack_reply(5, 0.0, -99.0, 0.0, HIP).hex(" ") == "05 7f ff 00 07 ff"
    assert mp.reply_pinned(bytes.fromhex("057fff0007ff"))
    # A torque at the end of its range is a saturated motor, still a measurement.
    assert not mp.reply_pinned(bytes.fromhex("057fff7fffff"))
    with pytest.raises(mp.ProtocolError):
        mp.reply_codes(b"\x05\x00")
