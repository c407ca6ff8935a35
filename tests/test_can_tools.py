"""`trajlib can decode FILE` (candump .log, .asc, .blf) and `trajlib can monitor` (live bus)."""

import io
import subprocess
import sys
import threading
import time

import can
import pytest

from common import mit_protocol as mp
from common.config import load_actuators
from robot_driver import can_tools

TABLE = load_actuators()
HIP = TABLE.actuators[1].ranges


def sample_frames(t0=1.0):
    return [
        can.Message(timestamp=t0, arbitration_id=2, data=mp.ENTER_MOTOR_MODE, is_extended_id=False, channel="can0"),
        can.Message(timestamp=t0 + 0.001, arbitration_id=2, data=mp.pack_command(1.0, 0, 7.5, 0.32, 0.1, HIP),
                    is_extended_id=False, channel="can0"),
        can.Message(timestamp=t0 + 0.002, arbitration_id=0, data=mp.pack_reply(2, 0.9, 0.1, 0.2, HIP),
                    is_extended_id=False, channel="can0"),
        can.Message(timestamp=t0 + 0.003, arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False, channel="can0"),
        can.Message(timestamp=t0 + 0.004, arbitration_id=12, data=mp.EXIT_MOTOR_MODE, is_extended_id=False, channel="can0"),
    ]


def test_decode_frame_kinds():
    d = can_tools.decode_frame(TABLE, 2, mp.pack_command(1.0, 0, 7.5, 0.32, 0.1, HIP))
    assert d["kind"] == "command" and d["joint"] == "front_left_hip_pitch"
    assert d["p"] == pytest.approx(1.0, abs=1e-3) and d["kp"] == pytest.approx(7.5, abs=0.02)
    assert d["kd"] == pytest.approx(0.32, abs=1e-3) and d["t"] == pytest.approx(0.1, abs=1e-3)
    r = can_tools.decode_frame(TABLE, 0, mp.pack_reply(3, -0.5, 1.0, 0.3, TABLE.actuators[2].ranges))
    assert r["kind"] == "reply" and r["joint"] == "front_left_knee" and r["t"] == pytest.approx(0.3, abs=1e-3)
    assert can_tools.decode_frame(TABLE, 5, mp.SET_ZERO)["kind"] == "zero"
    assert can_tools.decode_frame(TABLE, 0, bytes([99, 0, 0, 0, 0, 0]))["kind"] == "unknown"
    assert can_tools.decode_frame(TABLE, 0x7FF, b"")["kind"] == "unknown"


@pytest.mark.parametrize("ext", ["log", "asc", "blf"])
def test_decode_log_files(tmp_path, ext):
    path = tmp_path / f"bus.{ext}"
    with can.Logger(str(path)) as w:
        for m in sample_frames():
            w.on_message_received(m)
    out = io.StringIO()
    assert can_tools.main(["decode", str(path)], out=out) == 0
    lines = out.getvalue().splitlines()
    assert "ENTER MOTOR MODE  front_left_hip_pitch" in lines[0]
    assert "cmd   front_left_hip_pitch" in lines[1] and "kp=  7.497" in lines[1] and "kd= 0.320" in lines[1]
    assert "reply front_left_hip_pitch" in lines[2] and "p= +0.8997" in lines[2] and "torque=+0.1998" in lines[2]
    assert lines[3].endswith("?") and "01 02" in lines[3]
    assert "EXIT MOTOR MODE  back_right_knee" in lines[4]
    assert lines[-1] == "# 5 frames"


def test_decode_joint_side(tmp_path):
    text = open(TABLE.source).read().replace(
        'name = "front_left_hip_pitch"\ncan_id = 2\ndirection = 1\nzero_offset = 0.0',
        'name = "front_left_hip_pitch"\ncan_id = 2\ndirection = -1\nzero_offset = 0.5')
    (tmp_path / "a.toml").write_text(text)
    path = tmp_path / "bus.log"
    with can.Logger(str(path)) as w:
        for m in sample_frames():
            w.on_message_received(m)
    out = io.StringIO()
    can_tools.main(["decode", "--joint-side", "--actuators", str(tmp_path / "a.toml"), str(path)], out=out)
    assert "p= -0.4997" in out.getvalue().splitlines()[1]   # -1 * 0.9997 + 0.5


def test_decode_missing_file_is_a_clear_error(tmp_path, capsys):
    assert can_tools.main(["decode", str(tmp_path / "nope.log")]) == 2
    assert "nope.log" in capsys.readouterr().err


def test_monitor_live_bus(can_port):
    out = io.StringIO()
    result = {}

    def run():
        result["rc"] = can_tools.main(["monitor", "--can-port", str(can_port), "--duration", "3", "--count", "5"],
                                      out=out)

    t = threading.Thread(target=run)
    t.start()
    time.sleep(0.5)
    bus = TABLE.with_bus(port=can_port).buses["main"].open()
    try:
        for m in sample_frames():
            bus.send(m)
            time.sleep(0.01)
    finally:
        bus.shutdown()
    t.join(5)
    assert result["rc"] == 0
    text = out.getvalue()
    assert "cmd   front_left_hip_pitch" in text and "reply front_left_hip_pitch" in text
    assert "EXIT MOTOR MODE  back_right_knee" in text and text.strip().endswith("# 5 frames")


def test_monitor_bad_bus_names_interface_and_channel():
    r = subprocess.run([sys.executable, "-m", "robot_driver.can_tools", "monitor", "--can-interface", "socketcan",
                        "--can-channel", "nocan3", "--duration", "0.1"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "socketcan" in r.stderr and "nocan3" in r.stderr
